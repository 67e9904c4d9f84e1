"""Checkpoints with orbax: the whole TrainState for resume, the actor alone for
evaluation and rendering, and a small JSON of loop metadata.

Orbax writes each step into a temporary directory and renames it when complete, so a
run killed mid-save leaves no half-written step that `latest_step` would report.
A step that still fails to restore (corrupted later) is skipped for the one before it.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path

import jax
import orbax.checkpoint as ocp

log = logging.getLogger(__name__)


class CheckpointError(RuntimeError):
    """No usable checkpoint; the message names the directory and what to do."""


class Checkpointer:
    def __init__(self, directory: str | Path, keep: int = 2):
        self.directory = Path(directory).resolve()
        self._keep = keep
        self._manager = None

    @property
    def manager(self) -> ocp.CheckpointManager:
        if self._manager is None:
            options = ocp.CheckpointManagerOptions(max_to_keep=self._keep, create=True,
                                                   enable_async_checkpointing=False)
            self._manager = ocp.CheckpointManager(self.directory, options=options)
        return self._manager

    def save(self, step: int, train_state, meta: dict):
        """Save `train_state` (its actor also on its own) and `meta` as step `step`. The
        architecture needs no saving: it is in config.json beside the checkpoints."""
        self.manager.save(step, args=ocp.args.Composite(
            state=ocp.args.StandardSave(train_state),
            actor=ocp.args.StandardSave(train_state.actor_params),
            meta=ocp.args.JsonSave(meta)))

    def wait(self):
        if self._manager is not None:
            self._manager.wait_until_finished()

    def steps(self) -> list[int]:
        if not self.directory.exists():
            return []
        return sorted(self.manager.all_steps())

    def restore_latest(self, template: Callable[[], object]):
        """(train_state, meta) of the newest step that restores, or None if there is none.
        `template` builds a TrainState of the right structure (only shapes are used)."""
        abstract = jax.eval_shape(template)
        for step in reversed(self.steps()):
            try:
                got = self.manager.restore(step, args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(abstract), meta=ocp.args.JsonRestore()))
                return got["state"], dict(got["meta"])
            except Exception as e:  # corrupt or partial: fall back to the previous step
                log.warning("checkpoint step %s in %s could not be restored (%s); trying an older one",
                            step, self.directory, e)
        return None

    def restore_actor(self, template_params) -> tuple[dict, int]:
        """The newest step's actor parameters (structure from `template_params`)."""
        steps = self.steps()
        if not steps:
            raise CheckpointError(f"no checkpoint found in {self.directory}; train first with "
                                  "`mjx-pursuit train --out DIR` and pass that DIR")
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, template_params)
        errors = []
        for step in reversed(steps):
            try:
                got = self.manager.restore(step, args=ocp.args.Composite(actor=ocp.args.StandardRestore(abstract)))
                return got["actor"], step
            except Exception as e:
                errors.append(f"step {step}: {e}")
        raise CheckpointError(f"no checkpoint in {self.directory} could be restored "
                              f"(corrupt, or from a different network or scene): {'; '.join(errors)[:800]}")


def read_run_config(run_dir: str | Path) -> dict:
    path = Path(run_dir) / "config.json"
    if not path.exists():
        raise CheckpointError(f"{run_dir} is not a training run directory (no config.json); "
                              "pass the --out directory of `mjx-pursuit train`")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path} is not valid JSON ({e}); the run directory is damaged") from e
