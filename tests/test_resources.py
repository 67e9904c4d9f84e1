"""Hostile requests and a hostile machine: a run, an evaluation or a render that cannot fit
in memory is refused at once, in one line that says what fits, with nothing written; a
read-only directory, a full disk (during a checkpoint or a video) and XLA running out of
memory are one line each and leave nothing behind; a resume goes on from the last complete
checkpoint; a checkpoint cut to zero bytes says "empty file".

The runs here are the session's smoke run (`smoke_run`) or its config through the command
line (`SMOKE_ARGV`), whose compiled trainer the smoke run left cached in this worker. Where
this user may mount a tmpfs (root), the full and read-only file systems are real ones;
elsewhere a stand-in raises the error the OS would."""

import contextlib
import errno
import json
import os
import re
import shutil
import subprocess
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import pytest
from conftest import smoke_config
from test_run_safety import _copy, _one_error_line

from mjx_pursuit.cli import main
from mjx_pursuit.runs import loop as train_mod
from mjx_pursuit.runs import resources, rundir
from mjx_pursuit.runs.checkpoint import TMP_SUFFIX, Checkpointer, CheckpointError
from mjx_pursuit.runs.trainer import Trainer, check_memory, get_trainer

SMOKE = smoke_config()
SMOKE_ARGV = ["--preset", "smoke", "--network", "entity", "--set", "eval_episodes=64", "--set",
              "final_eval_episodes=64", "--no-progress"]
"""`train` arguments whose config is SMOKE's, so the command line reuses the cached trainer."""


@contextlib.contextmanager
def _tmpfs(path: Path, size: str, read_only: bool = False):
    """A tmpfs of `size` mounted at `path`, or None where this user may not mount one."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0 or shutil.which("mount") is None:
        yield None
        return
    options = f"size={size}" + (",ro" if read_only else "")
    if subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True,
                      check=False).returncode:
        yield None
        return
    try:
        yield path
    finally:
        if subprocess.run(["umount", str(path)], capture_output=True, check=False).returncode:
            subprocess.run(["umount", "-l", str(path)], capture_output=True, check=False)


def _fill(disk: Path) -> Path:
    """Fill the file system of `disk` to the last byte; returns the filler to remove."""
    filler = disk / "filler"
    with filler.open("wb", buffering=0) as f:  # unbuffered: nothing is left to fail at close
        for size in (1 << 20, 4096, 1):
            with contextlib.suppress(OSError):
                while f.write(b"\0" * size):
                    pass
    return filler


# ---------------------------------------------------------------------- memory
@pytest.mark.parametrize("argv", [
    ["train", "--preset", "smoke", "--seeds", "2147483647"],
    ["train", "--preset", "smoke", "--set", "ppo.num_envs=1e12"],
    ["render", "--method", "random", "--episodes", "2147483647"],
    ["eval", "--method", "apf", "--episodes", "2147483647"],
], ids=["seeds", "envs", "render-episodes", "eval-episodes"])
def test_a_request_the_machine_cannot_hold_is_refused_at_once_writing_nothing(argv, tmp_path, capsys):
    out = tmp_path / "out"
    if argv[0] != "eval":
        out.mkdir()  # an empty --out stays empty
        argv = [*argv, "--out", str(out)]
    t0 = time.perf_counter()
    assert main(argv) == 2
    seconds = time.perf_counter() - t0
    line = _one_error_line(capsys.readouterr().err)
    assert "of memory" in line and re.search(r"(at most|up to) \d+", line), line
    assert seconds < 60, seconds  # the env is built; nothing is compiled or allocated for the request
    assert not out.exists() or not any(out.iterdir())


def test_the_memory_guard_names_the_largest_request_that_fits(env, monkeypatch):
    monkeypatch.setattr(resources, "available", lambda devices=None: (8 * 2**30, "host memory"))
    with pytest.raises(resources.ResourceError, match=r"100000 seeds .* at most (\d+) seeds fit") as e:
        check_memory(SMOKE.replace(seeds=100000), env)
    most = int(re.search(r"at most (\d+) seeds", str(e.value)).group(1))
    check_memory(SMOKE.replace(seeds=most), env)
    with pytest.raises(resources.ResourceError):
        check_memory(SMOKE.replace(seeds=most + 1), env)
    with pytest.raises(resources.ResourceError, match=r"at most (\d+) episodes fit") as e:
        resources.check_eval(env, 2**31 - 1, 1000)
    most = int(re.search(r"at most (\d+) episodes", str(e.value)).group(1))
    resources.check_eval(env, most, 1000)
    with pytest.raises(resources.ResourceError):
        resources.check_eval(env, most + 1, 1000)
    with pytest.raises(resources.ResourceError, match="video frames of one episode"):
        resources.check_render(env, 1, 1, 100_000, 100_000)


def test_the_memory_estimate_is_near_the_compiled_programs_memory_analysis(smoke_run):
    """The costs per env step were measured once; the smoke run's own compiled programs
    (cached in this worker) check them: each estimate within a factor of two."""
    tr = get_trainer(SMOKE)
    one = resources.seed_need(SMOKE, tr.env, jax.eval_shape(tr.template))  # the smoke run has one seed

    def temp(fn) -> int:  # of its first input signature (a resumed run may have added another)
        return next(iter(fn.compiled.values())).memory_analysis().temp_size_in_bytes

    for name, estimate, fn in [("iteration", one.iteration, tr.iteration_fn),
                               ("evaluation", one.evaluation, tr.eval_fn),
                               ("pretraining", one.pretraining, tr._pretrain_fn)]:
        assert 0.5 <= estimate / temp(fn) <= 2.0, (name, estimate, temp(fn))


# ---------------------------------------------------------------------- read-only
@pytest.mark.skipif(os.geteuid() == 0, reason="root writes in a directory of mode 0o555 regardless")
def test_an_out_without_write_permission_is_one_line(tmp_path, capsys):
    parent = tmp_path / "locked"
    parent.mkdir()
    parent.chmod(0o555)
    try:
        for argv in (["train", "--preset", "smoke"], ["render", "--method", "random"]):
            assert main([*argv, "--out", str(parent / "out")]) == 2
            assert "no permission to write" in _one_error_line(capsys.readouterr().err)
        assert not any(parent.iterdir())
    finally:
        parent.chmod(0o755)


def test_a_read_only_out_is_one_line(tmp_path, capsys, monkeypatch):
    with _tmpfs(tmp_path / "ro", "1m", read_only=True) as disk:
        if disk is None:  # a stand-in: the file system says it is read-only
            real = os.statvfs
            fake = type("StatVFS", (), {"f_flag": os.ST_RDONLY})
            monkeypatch.setattr(rundir.os, "statvfs", lambda p: fake() if str(p).startswith(str(tmp_path)) else real(p))
        where = disk or tmp_path / "ro"
        for argv in (["train", "--preset", "smoke"], ["render", "--method", "random"]):
            assert main([*argv, "--out", str(where / "out")]) == 2
            assert "read-only file system" in _one_error_line(capsys.readouterr().err)
        assert not (where / "out").exists()


def test_a_write_refused_by_the_os_after_the_checks_leaves_nothing(tmp_path, capsys, monkeypatch):
    """The checks passed, then the file system refused the first write (a read-only remount):
    one line naming the path and the reason, and the run directory it made is gone."""
    out = tmp_path / "run"

    def refused(run_dir, config, scene):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(run_dir / "config.json"))

    monkeypatch.setattr(rundir, "write_run_config", refused)
    assert main(["train", *SMOKE_ARGV, "--out", str(out)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert f"{out / 'config.json'}: Read-only file system (EROFS)" in line and "nothing of the run was kept" in line
    assert not out.exists()


# ---------------------------------------------------------------------- full disk, out of memory
@pytest.mark.slow
def test_a_full_disk_during_a_checkpoint_is_one_line_and_resume_goes_on(smoke_run, tmp_path, capsys, monkeypatch):
    """A copy of the smoke run, its last step gone, resumes, and the disk fills as that step
    is saved again: one line saying so, no partial step left, the step before kept; once
    space is freed, --resume goes on from that step to the end."""
    real_save = ocp.CheckpointManager.save
    last = SMOKE.iterations
    with _tmpfs(tmp_path / "disk", "64m") as disk:
        run = _copy(smoke_run, disk or tmp_path)
        shutil.rmtree(run / "checkpoints" / str(last))
        filler = []

        def save(self, step, *args, **kw):
            if step == last and not filler:
                if disk is not None:
                    filler.append(_fill(disk))  # the real save then fails in TensorStore
                else:  # a stand-in: what orbax leaves and raises when the disk is full
                    filler.append(None)
                    (Path(self.directory) / f"{step}{TMP_SUFFIX}" / "state").mkdir(parents=True)
                    raise ValueError('RESOURCE_EXHAUSTED: Error writing "x" in OCDBT database: Failed to write '
                                     "65536 bytes to file 8: No space left on device [os_error_code='28']")
            return real_save(self, step, *args, **kw)

        monkeypatch.setattr(ocp.CheckpointManager, "save", save)
        assert main(["train", *SMOKE_ARGV, "--out", str(run), "--resume"]) == 2
        assert filler, "the save of the last step was not reached"
        line = _one_error_line(capsys.readouterr().err)
        assert f"checkpoint step {last} could not be written" in line and "No space left on device" in line, line
        assert f"keeps its checkpoint step {last - 1}" in line and "--resume" in line, line
        assert not list((run / "checkpoints").glob(f"*{TMP_SUFFIX}*"))
        assert Checkpointer(run / "checkpoints").steps() == [last - 1]

        if filler[0] is not None:
            filler[0].unlink()  # space freed
        assert main(["train", *SMOKE_ARGV, "--out", str(run), "--resume"]) == 0
        assert Checkpointer(run / "checkpoints").steps() == [last - 1, last]
        rows = [json.loads(r) for r in (run / "metrics.jsonl").read_text().splitlines()]
        assert [r["iteration"] for r in rows] == list(range(last + 1))


def test_xla_out_of_memory_is_one_line_and_leaves_nothing(tmp_path, capsys, monkeypatch):
    def pretrain(self):  # XLA's own error: an allocation no machine has
        return jnp.zeros((10**13,), jnp.float32).block_until_ready()

    monkeypatch.setattr(Trainer, "pretrain", pretrain)
    out = tmp_path / "run"
    assert main(["train", *SMOKE_ARGV, "--out", str(out)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "out of memory (RESOURCE_EXHAUSTED" in line and "fewer seeds (--seeds) or envs" in line, line
    assert "nothing of the run was kept" in line and not out.exists()


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="writing mp4 needs ffmpeg")
def test_a_full_disk_during_a_video_leaves_no_partial_file(tmp_path, monkeypatch):
    from mjx_pursuit.render.video import write_video

    frames = np.random.default_rng(0).integers(0, 255, (20, 240, 240, 3), dtype=np.uint8)  # noise: no compression
    with _tmpfs(tmp_path / "disk", "64k") as disk:
        if disk is None:  # a stand-in: ffmpeg's report of a full disk, after part of the file
            import mediapy

            def full(path, images, **kw):
                Path(path).write_bytes(b"\0" * 100)
                raise RuntimeError(f"Error writing '{path}': av_interleaved_write_frame(): No space left on device")

            monkeypatch.setattr(mediapy, "write_video", full)
        path = (disk or tmp_path) / "a.mp4"
        with pytest.raises(OSError) as e:
            write_video(frames, path)
        assert e.value.errno == errno.ENOSPC and e.value.filename == str(path)
        assert not path.exists()


# ---------------------------------------------------------------------- messages
def test_a_checkpoint_cut_to_zero_bytes_says_empty_file(smoke_run, tmp_path, capsys):
    run = _copy(smoke_run, tmp_path)
    steps = Checkpointer(run / "checkpoints").steps()
    for step in steps:
        for f in (run / "checkpoints" / str(step)).rglob("*"):
            if f.is_file():
                f.write_bytes(b"")
    assert main(["eval", "--checkpoint", str(run), "--episodes", "8"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert all(f"step {s}: empty file" in line for s in steps) and not re.search(r"step \d+: 0\b", line), line
    with pytest.raises(CheckpointError, match=rf"step {steps[-1]} .*cannot be restored \(empty file"):
        train_mod.train(SMOKE, run, resume=True, progress=False)
