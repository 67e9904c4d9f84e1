"""A run owns its scene, nothing falls back silently, and every bad input is one line.

Each test reproduces one way a run or a command used to go wrong (a resume onto an
edited scene that restarted the run, a damaged newest checkpoint that was passed over in
silence, a relative scene path, NaN learning rates, tracebacks for bad arguments) and
checks what happens now. Most copy the session's smoke run and damage the copy, so
nothing but the evaluations compiles here."""

import argparse
import dataclasses
import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import smoke_config

from mjx_pursuit.algorithms import bctd, maddpg, mappo, qmix
from mjx_pursuit.cli import build_parser, main
from mjx_pursuit.env.config import TASK_VERSION
from mjx_pursuit.runs import loop as train_mod
from mjx_pursuit.runs.checkpoint import Checkpointer, CheckpointError
from mjx_pursuit.runs.policies import load_policy
from mjx_pursuit.runs.records import read_jsonl, to_json, write_jsonl
from mjx_pursuit.runs.rundir import TASKS, RunError
from mjx_pursuit.scene.layout import DEFAULT_SCENE

SMOKE = smoke_config()


def _files(d: Path) -> dict[str, bytes]:
    return {str(f.relative_to(d)): f.read_bytes() for f in sorted(d.rglob("*")) if f.is_file()}


def _copy(smoke_run, tmp_path, name="run") -> Path:
    copy = tmp_path / name
    shutil.copytree(smoke_run[0], copy)
    return copy


def _truncate_data(step_dir: Path, item: str = "actor") -> None:
    """Cut every array data file of one item of a checkpoint step to 10 bytes, as a
    truncated copy or a full disk would."""
    files = [f for f in (step_dir / item).rglob("*") if f.is_file() and f.parent.name == "d"]
    assert files, f"no array data files under {step_dir / item}"
    for f in files:
        f.write_bytes(f.read_bytes()[:10])


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err and "TensorStore" not in err
    return lines[0]


# ---------------------------------------------------------------------- a run owns its scene
def test_the_run_keeps_its_scene_and_task_version(smoke_run):
    out, _ = smoke_run
    raw = json.loads((out / "config.json").read_text())
    assert raw["task_version"] == TASK_VERSION
    assert (out / "scene.xml").read_bytes() == DEFAULT_SCENE.read_bytes()
    assert raw["scene_sha256"] == hashlib.sha256((out / "scene.xml").read_bytes()).hexdigest()


def test_resume_on_a_changed_scene_is_refused_and_changes_nothing(smoke_run, tmp_path):
    """The run gains an obstacle between kill and resume: refused with what differs; no
    checkpoint, metric or config of the run is touched."""
    run = _copy(smoke_run, tmp_path)
    edited = tmp_path / "edited.xml"
    text = (run / "scene.xml").read_text()
    marker = "</worldbody>"
    assert marker in text
    edited.write_text(text.replace(marker, '  <geom name="extra" type="box" size="0.1 0.1 0.1"/>\n  ' + marker))
    before = _files(run)
    cfg = dataclasses.replace(SMOKE, env=SMOKE.env.replace(scene=str(edited)))
    with pytest.raises(ValueError, match=r"not the scene the run .* trained on .*adds line \d+ '<geom name=\"extra\""):
        train_mod.train(cfg, run, resume=True, progress=False)
    assert _files(run) == before
    # The same scene by content resumes, wherever it lies (here: the run's own copy).
    train_mod.check_out_dir(dataclasses.replace(SMOKE, env=SMOKE.env.replace(scene=str(run / "scene.xml"))),
                            run, resume=True)


def test_resume_with_a_checkpoint_that_does_not_restore_is_refused_and_changes_nothing(smoke_run, tmp_path):
    run = _copy(smoke_run, tmp_path)
    steps = Checkpointer(run / "checkpoints").steps()
    _truncate_data(run / "checkpoints" / str(steps[-1]), "state")
    before = _files(run)
    with pytest.raises(CheckpointError, match=f"step {steps[-1]} .* cannot be restored .*nothing was changed"):
        train_mod.train(SMOKE, run, resume=True, progress=False)
    assert _files(run) == before


@pytest.mark.slow
def test_eval_checkpoint_works_from_another_working_directory(smoke_run, tmp_path, monkeypatch, capsys):
    """A run started with a relative --scene is evaluated from elsewhere on its own copy."""
    home = tmp_path / "home"
    (home / "scenes").mkdir(parents=True)
    shutil.copyfile(smoke_run[0] / "scene.xml", home / "scenes" / "x.xml")
    monkeypatch.chdir(home)
    cfg = dataclasses.replace(SMOKE, env=SMOKE.env.replace(scene="scenes/x.xml"))
    train_mod.start_out_dir(cfg, Path("run"), train_mod.check_out_dir(cfg, Path("run"), resume=False))
    shutil.copytree(smoke_run[0] / "checkpoints", home / "run" / "checkpoints")
    (home / "scenes" / "x.xml").unlink()  # gone, or only reachable from `home`
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert main(["eval", "--checkpoint", "../home/run", "--episodes", "20"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["scene"] == str((home / "run" / "scene.xml").resolve())
    assert out["step"] == SMOKE.iterations and out["episodes"] == 20


# ---------------------------------------------------------------------- no silent fallback
# Slow: load_policy's fallback by name is in the default set (tests/test_training.py); this is the eval CLI over it.
@pytest.mark.slow
def test_eval_names_the_step_it_uses_when_the_newest_is_corrupt(smoke_run, tmp_path, capsys):
    run = _copy(smoke_run, tmp_path)
    steps = Checkpointer(run / "checkpoints").steps()
    _truncate_data(run / "checkpoints" / str(steps[-1]))
    assert main(["eval", "--checkpoint", str(run), "--episodes", "20"]) == 0
    got = capsys.readouterr()
    note = _one_error_line(got.err)
    assert f"using checkpoint step {steps[-2]}" in note and f"step {steps[-1]} cannot be restored" in note
    assert json.loads(got.out.strip().splitlines()[-1])["step"] == steps[-2]
    # Asked for by number, the damaged step is refused in one line, and the older one is used quietly.
    assert main(["eval", "--checkpoint", str(run), "--episodes", "20", "--step", str(steps[-1])]) == 2
    assert "cannot be restored" in _one_error_line(capsys.readouterr().err)
    assert main(["eval", "--checkpoint", str(run), "--episodes", "20", "--step", "99"]) == 2
    assert f"holds steps {steps}" in _one_error_line(capsys.readouterr().err)


def test_a_fully_corrupt_checkpoint_is_one_line(smoke_run, tmp_path):
    """In a fresh process, so the noise orbax leaves for interpreter shutdown is seen too."""
    run = _copy(smoke_run, tmp_path)
    for step in Checkpointer(run / "checkpoints").steps():
        _truncate_data(run / "checkpoints" / str(step))
    env = {k: v for k, v in os.environ.items() if k != "TF_CPP_MIN_LOG_LEVEL"}  # as JAX set it here
    proc = subprocess.run([sys.executable, "-m", "mjx_pursuit.cli", "eval", "--checkpoint", str(run),
                           "--episodes", "8"], capture_output=True, text=True, timeout=300, check=False, env=env)
    assert proc.returncode == 2, proc.stderr[-3000:]
    line = _one_error_line(proc.stderr)
    assert "could be restored" in line and len(line) < 1000


# ---------------------------------------------------------------------- task version
@pytest.mark.parametrize("version", [None, 1, TASK_VERSION + 1])
def test_a_run_of_another_task_version_is_refused(smoke_run, tmp_path, capsys, version):
    run = _copy(smoke_run, tmp_path)
    raw = json.loads((run / "config.json").read_text())
    del raw["task_version"]
    if version is not None:
        raw["task_version"] = version
    (run / "config.json").write_text(json.dumps(raw))
    before = _files(run)
    with pytest.raises(RunError, match=f"another task \\(task version {version or 1}"):
        load_policy(run)
    with pytest.raises(RunError, match="retrain"):
        train_mod.train(SMOKE, run, resume=True, progress=False)
    assert main(["render", "--checkpoint", str(run), "--out", str(tmp_path / "video")]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert TASKS[1] in line if (version or 1) == 1 else "a task this code does not know" in line
    assert _files(run) == before and not (tmp_path / "video").exists()


# ---------------------------------------------------------------------- config values
NUMERIC_CONFIGS = [mappo.PPOConfig(), bctd.BCTDConfig(), qmix.QMIXConfig(), maddpg.MADDPGConfig(), SMOKE]


def _numeric_fields(cfg):
    return [f.name for f in dataclasses.fields(cfg)
            if isinstance(getattr(cfg, f.name), int | float) and not isinstance(getattr(cfg, f.name), bool)]


@pytest.mark.parametrize("cfg", NUMERIC_CONFIGS, ids=lambda c: type(c).__name__)
def test_every_numeric_learning_field_is_range_checked(cfg):
    names = _numeric_fields(cfg)
    assert len(names) >= 5
    for name in names:
        for bad in (math.nan, math.inf, -1):
            with pytest.raises(ValueError, match=rf"{type(cfg).__name__}\.{name} must be"):
                dataclasses.replace(cfg, **{name: bad})


@pytest.mark.parametrize("item", ["ppo.actor_lr=nan", "ppo.actor_lr=-1", "ppo.critic_lr=inf", "bctd.lr=0",
                                  "qmix.lr=nan", "maddpg.critic_lr=-1e-3", "ppo.gamma=1.5"])
def test_nan_and_negative_learning_rates_are_refused_before_anything_is_written(item, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--preset", "smoke", "--out", str(out), "--set", item]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("mjx-pursuit train: error: --set:") and item.split("=")[0].split(".")[1] in line
    assert not out.exists()


def test_json_output_holds_no_nan(tmp_path):
    assert json.loads(to_json({"a": math.nan, "b": [math.inf, 1.5], "c": -math.inf})) == {
        "a": None, "b": [None, 1.5], "c": None}
    write_jsonl(tmp_path / "m.jsonl", [{"loss": float("nan")}])
    assert "NaN" not in (tmp_path / "m.jsonl").read_text() and read_jsonl(tmp_path / "m.jsonl") == [{"loss": None}]


# ---------------------------------------------------------------------- one line, exit 2
def test_out_as_a_file_and_a_huge_seed_are_one_line(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("mine")
    for argv in (["train", "--preset", "smoke", "--out", str(afile)],
                 ["render", "--method", "random", "--out", str(afile)],
                 ["table2", "--preset", "smoke", "--out", str(afile)]):
        assert main(argv) == 2
        assert "is a file" in _one_error_line(capsys.readouterr().err)
    assert afile.read_text() == "mine"
    for argv in (["eval", "--method", "apf", "--seed", "99999999999999999999"],
                 ["train", "--out", str(tmp_path / "x"), "--seed", "-1"],
                 ["eval", "--method", "apf", "--episodes", "99999999999999999999"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2
        assert "--help" in _one_error_line(capsys.readouterr().err)
    with pytest.raises(ValueError, match=r"TrainConfig\.seed must be"):
        dataclasses.replace(SMOKE, seed=2**31 - 1, seeds=2)
    assert not (tmp_path / "x").exists()


def test_devices_are_checked_before_the_run_directory_exists(tmp_path, capsys):
    import jax

    out = tmp_path / "run"
    n = len(jax.devices()) + 1
    assert main(["train", "--preset", "smoke", "--devices", str(n), "--out", str(out)]) == 2
    assert f"--devices {n}" in _one_error_line(capsys.readouterr().err)
    assert not out.exists()


def test_ctrl_c_during_train_is_one_line_saying_it_can_resume(tmp_path, capsys, monkeypatch):
    def interrupted(cfg, out, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(train_mod, "train", interrupted)
    assert main(["train", "--preset", "smoke", "--out", str(tmp_path / "run")]) == 130
    assert "--resume" in _one_error_line(capsys.readouterr().err)


# ---------------------------------------------------------------------- feedback and help
def test_train_says_what_it_does_from_the_start_and_where_its_outputs_are(smoke_run):
    out, _ = smoke_run  # trained with progress on
    err = (out.parent / "stderr.txt").read_text()
    for phase in ("writing to", "building the env", "pretraining: BCTD", "first evaluation", "final evaluation"):
        assert phase in err, (phase, err)
    assert err.index("pretraining") < err.index("first evaluation") < err.index("final evaluation")
    assert f"outputs in {out}" in err


def test_every_option_has_help_and_its_default_shown():
    parser = build_parser()
    assert "study" in parser.format_help()  # a '%' in a command's help must not break the top-level help
    commands = parser._subparsers._group_actions[0].choices
    assert set(commands) == {"eval", "train", "table2", "study", "render", "view"}
    for name, sub in commands.items():
        text = "".join(sub.format_help().split())  # wrapping may break a long default anywhere
        for action in sub._actions:
            assert action.help, (name, action.option_strings)
            if not (action.default is None or action.default is False or action.default == []
                    or action.default == argparse.SUPPRESS):
                assert f"(default:{action.default})".replace(" ", "") in text, (name, action.dest)


def test_contradictory_or_misdirected_arguments_are_refused(tmp_path, capsys):
    assert main(["render", "--method", "apf", "--with-apf", "--out", str(tmp_path / "r")]) == 2
    assert "--with-apf" in _one_error_line(capsys.readouterr().err)
    assert main(["eval", "--method", "apf", "--step", "3"]) == 2
    assert "--checkpoint" in _one_error_line(capsys.readouterr().err)
    assert main(["eval", "--method", "apf", "--scene", str(tmp_path)]) == 2
    assert "is a directory" in _one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "r").exists()
