"""Checkpoints with orbax: the whole TrainState for resume, the actor alone for
evaluation and rendering, and a small JSON of loop metadata.

Orbax writes each step into a temporary directory and renames it when complete, so a
run killed mid-save leaves no half-written step that `latest_step` would report. A save
that fails (a full disk) removes its temporary directory and raises CheckpointError; the
ones a killed run left are removed when the directory is next opened, and a resume goes
on from the last complete step. A step damaged later is never skipped in silence:
resuming refuses it, and restoring an actor says which newer steps it passed over and
why (`ActorRestore.skipped`).
"""

from __future__ import annotations

import errno
import os
import re
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

TMP_SUFFIX = ".orbax-checkpoint-tmp"
"""Orbax writes step <s> into <s><TMP_SUFFIX>... and renames it when complete."""


class CheckpointError(RuntimeError):
    """No usable checkpoint, or one that could not be written; the message names the
    directory and what to do. `errno` is the OS error of a failed write, else None."""

    def __init__(self, message: str, code: int | None = None):
        super().__init__(message)
        self.errno = code


def _without_empty(tree):
    """`tree` with its zero-size arrays as None: orbax cannot write an array of zero size,
    and a scene without obstacles gives the env state some."""
    return jax.tree.map(lambda x: None if np.prod(np.shape(x)) == 0 else x, tree)


def restore_target(abstract):
    """`abstract`'s shapes and dtypes placed on this machine's first device: without a
    sharding orbax restores onto the devices that wrote the checkpoint, so a run trained
    on a CPU would not load on a GPU machine (and the reverse)."""
    here = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=here), abstract)


def _with_empty(restored, abstract):
    """Put back the zero-size arrays of `abstract` that `_without_empty` left out."""
    leaves, treedef = jax.tree.flatten(abstract)
    kept = iter(jax.tree.leaves(restored))
    return treedef.unflatten([jnp.zeros(x.shape, x.dtype) if np.prod(x.shape) == 0 else next(kept)
                              for x in leaves])


class Checkpointer:
    def __init__(self, directory: str | Path, keep: int = 2):
        self.directory = Path(directory).resolve()
        self._keep = keep
        self._manager = None

    @property
    def manager(self) -> ocp.CheckpointManager:
        if self._manager is None:
            # cleanup_tmp_directories: the partial steps of a killed run go when it resumes.
            options = ocp.CheckpointManagerOptions(max_to_keep=self._keep, create=True,
                                                   enable_async_checkpointing=False,
                                                   cleanup_tmp_directories=True)
            self._manager = ocp.CheckpointManager(self.directory, options=options)
        return self._manager

    def save(self, step: int, train_state, meta: dict):
        """Save `train_state` (its actor also on its own) and `meta` as step `step`. The
        architecture needs no saving: it is in config.json beside the checkpoints. A save
        that fails (a full disk, a read-only directory) leaves no partial step behind and
        raises CheckpointError with the OS's reason; the complete steps stay as they were."""
        try:
            self.manager.save(step, args=ocp.args.Composite(
                state=ocp.args.StandardSave(_without_empty(train_state)),
                actor=ocp.args.StandardSave(_without_empty(train_state.actor_params)),
                meta=ocp.args.JsonSave(meta)))
        except Exception as e:
            self._close()  # opened afresh next time, from what is on disk
            self.remove_partial(step)
            code = os_error_code(e)
            why = os.strerror(code) if code is not None else short_reason(e)
            raise CheckpointError(f"checkpoint step {step} could not be written to {self.directory}: {why} "
                                  "(no partial step is left)", code) from e

    def remove_partial(self, step: int | None = None) -> None:
        """Remove orbax's temporary directories of `step` (of every step for None): what a
        save that failed or was killed leaves behind."""
        if not self.directory.is_dir():
            return
        pattern = f"{'*' if step is None else step}{TMP_SUFFIX}*"
        for tmp in self.directory.glob(pattern):
            shutil.rmtree(tmp, ignore_errors=True)

    def reopen(self):
        """Open the directory afresh at the next use (after it is deleted or written to by
        other means)."""
        self._close()

    def _close(self):
        manager, self._manager = self._manager, None
        if manager is not None:
            try:
                manager.close()
            except Exception:  # a manager whose save failed may not close cleanly; it is dropped anyway
                pass

    def wait(self):
        if self._manager is not None:
            self._manager.wait_until_finished()

    def steps(self) -> list[int]:
        if not self.directory.exists():
            return []
        return sorted(self.manager.all_steps())

    def complete_steps(self) -> list[int]:
        """The steps on disk that are complete, read from the directory's names alone (orbax
        renames a step's temporary directory to its number when the step is complete), so
        it holds when orbax cannot open the directory."""
        if not self.directory.is_dir():
            return []
        return sorted(int(p.name) for p in self.directory.iterdir() if p.name.isdigit() and p.is_dir())

    def restore_latest(self, template: Callable[[], object]):
        """(train_state, meta) of the newest step, or None if there is no step. A newest
        step that does not restore raises CheckpointError and nothing is changed: resuming
        from an older one would silently drop the iterations after it. `template` builds a
        TrainState of the right structure (only shapes are used)."""
        steps = self.steps()
        if not steps:
            return None
        abstract = jax.eval_shape(template)
        try:
            got = self.manager.restore(steps[-1], args=ocp.args.Composite(
                state=ocp.args.StandardRestore(restore_target(_without_empty(abstract))),
                meta=ocp.args.JsonRestore()))
        except Exception as e:
            older = (f"; to resume from step {steps[-2]}, move {self.directory / str(steps[-1])} out of the way"
                     if len(steps) > 1 else "")
            raise CheckpointError(f"checkpoint step {steps[-1]} in {self.directory} cannot be restored "
                                  f"({self._reason(steps[-1], e)}); nothing was changed{older}") from e
        return _with_empty(got["state"], abstract), dict(got["meta"])

    def restore_actor(self, template_params, step: int | None = None) -> ActorRestore:
        """The actor parameters of `step`, or of the newest step that restores when None
        (structure from `template_params`), with the newer steps passed over and why."""
        steps = self.steps()
        if not steps:
            raise CheckpointError(f"no checkpoint found in {self.directory}; train first with "
                                  "`mjx-pursuit train --out DIR` and pass that DIR")
        if step is not None and step not in steps:
            raise CheckpointError(f"--step {step}: {self.directory} holds steps {steps}")
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, template_params)
        skipped = []
        for s in reversed(steps if step is None else [step]):
            try:
                got = self.manager.restore(s, args=ocp.args.Composite(
                    actor=ocp.args.StandardRestore(restore_target(_without_empty(abstract)))))
                return ActorRestore(_with_empty(got["actor"], abstract), s, skipped)
            except Exception as e:
                skipped.append((s, self._reason(s, e)))
        if step is not None:
            raise CheckpointError(f"checkpoint step {step} in {self.directory} cannot be restored "
                                  f"({skipped[0][1]})")
        raise CheckpointError(f"no checkpoint in {self.directory} could be restored (corrupt, or from a "
                              f"different network or scene): " + "; ".join(f"step {s}: {r}" for s, r in skipped))

    def _reason(self, step: int, e: BaseException) -> str:
        """Why step `step` did not restore: its empty files where it has any (a copy or
        a disk that truncated them), else the error's own short reason."""
        root = self.directory / str(step)
        empty = sorted(str(f.relative_to(root)) for f in root.rglob("*") if f.is_file() and f.stat().st_size == 0)
        if empty:
            more = f" and {len(empty) - 1} more" if len(empty) > 1 else ""
            return f"empty file {empty[0]}{more}: truncated, or written to a full disk"
        return short_reason(e)


class ActorRestore(NamedTuple):
    params: dict
    step: int
    """The step restored."""
    skipped: list[tuple[int, str]]
    """(step, why) of each newer step that did not restore, newest first."""


def short_reason(e: BaseException, limit: int = 200) -> str:
    """Why a restore failed, in one short line: the innermost cause's first line, without
    the TensorStore spec that orbax's own message embeds. A context that the error
    suppressed (`raise ... from None`, as json's decoder does over its StopIteration) is
    not a cause."""
    while (inner := e.__cause__ or (None if e.__suppress_context__ else e.__context__)) is not None:
        e = inner
    text = (str(e).strip().splitlines() or [""])[0]
    for cut in (" See full TensorStore details", " [source locations="):
        text = text.split(cut)[0]
    text = text.strip() or type(e).__name__
    return text if len(text) <= limit else text[:limit - 3] + "..."


def os_error_code(e: BaseException) -> int | None:
    """The errno behind `e` or its causes: an OSError's own, or the one that TensorStore
    writes into its message (`[os_error_code='28']`); None if there is none."""
    while e is not None:
        if isinstance(e, OSError) and e.errno:
            return e.errno
        if m := re.search(r"os_error_code='?(\d+)", str(e)):
            return int(m.group(1))
        if "No space left on device" in str(e):
            return errno.ENOSPC
        e = e.__cause__ or e.__context__
    return None
