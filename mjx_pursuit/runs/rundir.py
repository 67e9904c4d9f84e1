"""A run directory's identity: `config.json` with the task version and the scene's hash,
and the copy of the scene the run trains on.

A run owns its scene: `scene.xml` in the run directory is a copy of the MJCF it trained
on and `config.json` holds its sha256, so `--resume` can refuse a scene edited since and
evaluation and rendering read the run's own copy, wherever the original has gone.
A run of another task version (`TASK_VERSION`) trained on another task and is refused.
"""

from __future__ import annotations

import difflib
import errno
import hashlib
import json
import os
import shutil
from pathlib import Path

from mjx_pursuit.env.config import TASK_VERSION
from mjx_pursuit.runs.records import to_json
from mjx_pursuit.scene.layout import DEFAULT_SCENE

SCENE_COPY = "scene.xml"
RUN_KEYS = ("task_version", "scene_sha256")
"""The keys of config.json beside the TrainConfig's fields."""

TASKS = {
    1: "obstacles that bodies passed through and capture when all pursuers were near",
    2: "obstacles, walls and bodies that block through MuJoCo contacts and capture by surrounding",
}


class RunError(ValueError):
    """A run directory that cannot be used as asked; the message names it and what to do."""


def check_out(out: Path, empty: bool = True) -> None:
    """Refuse, writing nothing, an output path that is a file, one that cannot be written
    (`check_writable`), or (when `empty`) a directory that holds anything: a run never
    writes over what is there."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"--out {out} is a file; name a directory" + (" (new or empty)" if empty else ""))
    if empty and out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out} exists and is not empty; choose another --out (nothing was changed)")
    check_writable(out)


def check_writable(out: Path) -> None:
    """Refuse, writing nothing, an output directory that could not be written: on a
    read-only file system (OSError EROFS), or where this user may not write (EACCES). The
    first write lands in `out` or, when it does not exist yet, in its nearest existing parent."""
    out = Path(out)
    where = out.absolute()
    while not where.exists() and where != where.parent:
        where = where.parent
    if not where.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, f"--out {out} cannot be made: {where} is a file")
    try:
        read_only = bool(os.statvfs(where).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):
        read_only = False
    if read_only:
        raise OSError(errno.EROFS, f"--out {out} cannot be written: {where} is on a read-only file system; "
                                   "choose another --out (nothing was written)")
    if not os.access(where, os.W_OK | os.X_OK):
        raise PermissionError(errno.EACCES, f"--out {out} cannot be written: no permission to write in {where}; "
                                            "choose another --out (nothing was written)")


# ---------------------------------------------------------------------- scene
def scene_file(scene: str | None) -> Path:
    """The MJCF file an EnvConfig.scene names (the default scene for None), checked to be
    a file: a directory or a missing path is a RunError naming it."""
    path = Path(scene) if scene is not None else DEFAULT_SCENE
    if path.is_dir():
        raise RunError(f"scene {path} is a directory, not an MJCF file")
    if not path.is_file():
        raise RunError(f"scene file {path} does not exist")
    return path


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _clip(text: str, n: int = 90) -> str:
    text = " ".join(text.split())
    return text if len(text) <= n else text[:n - 3] + "..."


def first_difference(a: Path, b: Path) -> str:
    """Where two text files first differ, in a few words: the line number and both lines."""
    x, y = Path(a).read_text().splitlines(), Path(b).read_text().splitlines()
    ops = [op for op in difflib.SequenceMatcher(None, x, y, autojunk=False).get_opcodes() if op[0] != "equal"]
    if not ops:
        return "they differ only in line endings or trailing whitespace"
    tag, i1, i2, j1, j2 = ops[0]
    if tag == "replace":
        where = f"line {i1 + 1} is {_clip(x[i1])!r} in the run's and {_clip(y[j1])!r} in the asked"
    elif tag == "delete":
        where = f"the asked lacks the run's line {i1 + 1} {_clip(x[i1])!r}"
    else:
        where = f"the asked adds line {j1 + 1} {_clip(y[j1])!r}"
    more = sum(max(o[2] - o[1], o[4] - o[3]) for o in ops) - max(i2 - i1, j2 - j1)
    return where + (f" (and {more} more differing lines)" if more > 0 else "")


def run_scene(run_dir: Path, raw: dict) -> Path:
    """The run's own scene copy (an absolute path), checked against the hash in its config.json."""
    path = (Path(run_dir) / SCENE_COPY).resolve()
    if not path.is_file():
        raise RunError(f"{run_dir} has no {SCENE_COPY}, the copy of the scene it trained on; "
                       "pass --scene with that scene")
    if sha256(path) != raw.get("scene_sha256"):
        raise RunError(f"{path} is not the scene the run trained on (its sha256 differs from config.json's "
                       "scene_sha256); restore it or pass --scene with that scene")
    return path


# ---------------------------------------------------------------------- config.json
def write_run_config(out: Path, config: dict, scene: Path) -> None:
    """Write `out/config.json` (the TrainConfig dict, the task version, the scene's hash)
    and the scene's copy `out/scene.xml`."""
    shutil.copyfile(scene, out / SCENE_COPY)
    record = {**config, "task_version": TASK_VERSION, "scene_sha256": sha256(out / SCENE_COPY)}
    (out / "config.json").write_text(to_json(record, indent=2))


def read_run_config(run_dir: str | Path) -> dict:
    """config.json of a `train --out` directory, refused unless it is of this task version."""
    path = Path(run_dir) / "config.json"
    if not path.exists():
        raise RunError(f"{run_dir} is not a training run directory (no config.json); "
                       "pass the --out directory of `mjx-pursuit train`")
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise RunError(f"{path} is not valid JSON ({e}); the run directory is damaged") from e
    version = raw.get("task_version", 1)  # written since version 2
    if version != TASK_VERSION:
        was = TASKS.get(version, "a task this code does not know")
        raise RunError(f"{run_dir} was trained on another task (task version {version}: {was}); this code "
                       f"runs task version {TASK_VERSION} ({TASKS[TASK_VERSION]}): retrain it")
    return raw
