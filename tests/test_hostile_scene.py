"""Hostile input: a scene the env accepts is physically the task, and the scene
builder checks each option as the user typed it. Every refusal is one line on stderr with
exit code 2, and comes before JAX traces or compiles anything, so each case takes
milliseconds."""

import contextlib
import errno
from pathlib import Path

import jax
import jax.monitoring
import mujoco
import numpy as np
import pytest

import mjx_pursuit.env.pursuit  # noqa: F401  (imported here, so that no case pays for it)
import mjx_pursuit.runs.evaluate  # noqa: F401
from mjx_pursuit.cli import main as cli_main
from mjx_pursuit.scene import builder
from mjx_pursuit.scene.layout import DEFAULT_SCENE, check_actuators, collides, load_model, read_layout

BASE = DEFAULT_SCENE.read_text()
OBSTACLE = 'name="obstacle0" size="0.1 0.1" type="cylinder"'
PURSUER = 'name="pursuer0" size="0.06" conaffinity="3"'
EVADER = 'name="evader" size="0.04" conaffinity="3"'
MASS = 'rgba="0.12 0.47 0.71 1" mass="1"'
WALL = 'name="wall_east" size="1 1 0.05" pos="1 0 0.08" quat="0.707107 0 -0.707107 0" type="plane" contype="2"'
MOTOR = '<general name="pursuer0_ax" joint="pursuer0_x"/>'
JOINT = '<joint name="pursuer0_x" type="slide" axis="1 0 0"/>'
EVADER_MOTOR = '<general name="evader_ax" joint="evader_x"/>'
CONTACT = "</actuator>"


@contextlib.contextmanager
def _compiles():
    """The JAX tracing and compiling events inside the block, as a list."""
    compiled = []

    def listen(event, *_, **__):
        if event.startswith("/jax/core/compile"):
            compiled.append(event)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield compiled
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


def test_the_compile_listener_sees_a_fresh_program():
    with _compiles() as compiled:
        jax.jit(lambda x: x * 3 + 1)(np.arange(3.0))
    assert compiled


CASES = {
    # Sizes: finite, positive, at most MAX_LENGTH (checked before numpy's float32 cast could overflow).
    "obstacle-half-height-inf": (OBSTACLE, 'name="obstacle0" size="0.1 inf" type="cylinder"',
                                 "geom 'obstacle0' size[1] (half-height)"),
    "box-half-height-inf": (OBSTACLE, 'name="obstacle0" size="0.1 0.1 inf" type="box"',
                            "geom 'obstacle0' size[2] (half-height)"),
    "obstacle-radius-huge": (OBSTACLE, 'name="obstacle0" size="1e300 0.1" type="cylinder"',
                             "geom 'obstacle0' size[0] (radius)"),
    "obstacle-radius-negative": (OBSTACLE, 'name="obstacle0" size="-0.1 0.1" type="cylinder"',
                                 "'obstacle0'"),  # MuJoCo's compiler names it
    "obstacle-pos-inf": (OBSTACLE, 'name="obstacle0" pos="inf 0 0" size="0.1 0.1" type="cylinder"',
                         "geom 'obstacle0' pos"),
    "pursuer-radius-nan": (PURSUER, 'name="pursuer0" size="nan" conaffinity="3"', "'pursuer0'"),  # no NaN warning
    "pursuer-radius-huge": (PURSUER, 'name="pursuer0" size="1e300" conaffinity="3"', "geom 'pursuer0' size[0]"),
    "pursuer-radius-inf": (PURSUER, 'name="pursuer0" size="inf" conaffinity="3"', "geom 'pursuer0' size[0]"),
    "arena-inf": ('name="arena" size="1 1 0.05"', 'name="arena" size="inf 1 0.05"', "geom 'arena' size[0]"),
    "mass-inf": (MASS, 'rgba="0.12 0.47 0.71 1" mass="inf"', "body 'pursuer0' needs a finite positive mass"),
    "pursuer-offset": ('<body name="pursuer1" pos="0 0 0.05">', '<body name="pursuer1" pos="0.3 0 0.05">',
                       "body 'pursuer1'"),
    # Collisions: every body with every wall, obstacle and other body, by MuJoCo's rule.
    "pursuer-collides-with-nothing": (PURSUER, 'name="pursuer0" size="0.06" contype="0" conaffinity="0"',
                                      "geom 'pursuer0' collides with nothing"),
    "pursuer-misses-statics": (PURSUER, 'name="pursuer0" size="0.06" conaffinity="1"',
                               "'pursuer0' (contype 1, conaffinity 1) does not collide with geom 'obstacle0'"),
    "wall-bits-mismatched": (WALL, WALL.replace('contype="2"', 'contype="4"'),
                             "does not collide with geom 'wall_east' (contype 4"),
    "wall-collides-with-nothing": (WALL, WALL.replace('contype="2"', 'contype="0"'),
                                   "geom 'wall_east' does not collide"),
    "evader-misses-pursuers": (EVADER, 'name="evader" size="0.04" contype="0" conaffinity="2"',
                               "geom 'pursuer0' (contype 1, conaffinity 3) does not collide with geom 'evader'"),
    "exclude": (CONTACT, CONTACT + '<contact><exclude body1="pursuer0" body2="obstacle1"/></contact>',
                '<contact><exclude body1="obstacle1" body2="pursuer0">'),
    "pair": (CONTACT, CONTACT + '<contact><pair geom1="pursuer0" geom2="wall_east"/></contact>',
             '<contact><pair geom1="wall_east" geom2="pursuer0">'),
    # Actuators: plain motors that reach the configured maximum acceleration unclipped.
    "ctrlrange-clips-pursuer": (MOTOR, MOTOR.replace("/>", ' ctrllimited="true" ctrlrange="-0.1 0.1"/>'),
                                "actuator 'pursuer0_ax' has ctrlrange=\"-0.1 0.1\""),
    "ctrlrange-clips-evader": (EVADER_MOTOR, EVADER_MOTOR.replace("/>", ' ctrllimited="true" ctrlrange="-5 5"/>'),
                               "actuator 'evader_ax' has ctrlrange=\"-5 5\" (ctrllimited), which clips the "
                               "control 6 that gives EnvConfig.evader_max_accel = 6"),
    "forcerange-clips": (MOTOR, MOTOR.replace("/>", ' forcelimited="true" forcerange="-1 1"/>'),
                         "actuator 'pursuer0_ax' has forcerange"),
    "actuatorfrcrange-clips": (JOINT, JOINT.replace("/>", ' actuatorfrclimited="true" actuatorfrcrange="-1 1"/>'),
                               "joint 'pursuer0_x' has actuatorfrcrange"),
    "position-servo": (MOTOR, '<position name="pursuer0_ax" joint="pursuer0_x" kp="10"/>',
                       "actuator 'pursuer0_ax' must be a plain motor"),
    "extra-actuator": (MOTOR, MOTOR + '<motor name="push" joint="pursuer0_x"/>',
                       "actuator 'push' also acts on body 'pursuer0'"),
    # The timestep (its check is in env/physics.py; a NaN is named instead of MuJoCo's warning).
    "timestep-0": ('timestep="0.02"', 'timestep="0"', "option timestep"),
    "timestep-nan": ('timestep="0.02"', 'timestep="nan"', '<option> attribute timestep="nan"'),
    "timestep-1e-9": ('timestep="0.02"', 'timestep="1e-9"', "option timestep 1e-09"),
    # A NaN where the env reads nothing is still a mistake that MuJoCo only warns of.
    "rgba-nan": ('rgba="0.25 0.25 0.25 1"/>', 'rgba="0.25 nan 0.25 1"/>', '<geom name="obstacle0"> attribute rgba'),
}


@pytest.mark.parametrize("old,new,named", CASES.values(), ids=CASES.keys())
def test_a_mutated_default_scene_is_refused_in_one_line_before_jax_compiles(tmp_path, capsys, monkeypatch, old,
                                                                           new, named):
    assert BASE.count(old) >= 1, old
    scene = tmp_path / "scene.xml"
    scene.write_text(BASE.replace(old, new, 1))
    monkeypatch.chdir(tmp_path)  # where MuJoCo's default warning handler would write MUJOCO_LOG.TXT
    handler = mujoco.get_mju_user_warning()
    with _compiles() as compiled:
        rc = cli_main(["eval", "--method", "apf", "--scene", str(scene), "--episodes", "2", "--no-compile-cache"])
    out, err = capsys.readouterr()
    assert rc == 2 and out == ""
    assert len(err.splitlines()) == 1, err
    assert err.startswith("mjx-pursuit eval: error: ") and str(scene) in err and named in err, err
    assert "Traceback" not in err and "WARNING" not in err
    assert not compiled, f"refused only after JAX traced or compiled: {compiled}"
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert mujoco.get_mju_user_warning() is handler  # the loader puts MuJoCo's handler back


def _layout(xml: str, tmp_path: Path):
    path = tmp_path / "scene.xml"
    path.write_text(xml)
    model, name = load_model(path)
    return model, read_layout(model, name)


def test_limits_that_reach_the_maximum_acceleration_pass_and_a_gain_is_honoured(tmp_path):
    just = BASE.replace(MOTOR, '<general name="pursuer0_ax" joint="pursuer0_x" ctrllimited="true" ctrlrange="-2 2"/>')
    model, lay = _layout(just, tmp_path)
    check_actuators(model, lay, [2.0] * 3 + [6.0])
    with pytest.raises(ValueError, match=r"pursuer0_ax.*clips the control 2.5 .*pursuer_max_accel = 2.5"):
        check_actuators(model, lay, [2.5] * 3 + [6.0])
    geared = BASE.replace(MOTOR, '<general name="pursuer0_ax" joint="pursuer0_x" gainprm="2" ctrllimited="true" '
                                 'ctrlrange="-1 1"/>')
    model, lay = _layout(geared, tmp_path)
    check_actuators(model, lay, [2.0] * 3 + [6.0])
    assert lay.ctrl_per_accel[0].tolist() == [0.5, 1.0]  # force = gain * ctrl: half the control per unit


def test_collides_is_mujocos_own_rule():
    """`collides` against the contacts C MuJoCo makes for two touching spheres, over every
    pair of 2-bit contype and conaffinity values."""
    model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><freejoint/><geom name="a" size="0.1"/></body>'
        '<body pos="0.15 0 0"><freejoint/><geom name="b" size="0.1"/></body></worldbody></mujoco>')
    data = mujoco.MjData(model)
    for bits in np.ndindex(4, 4, 4, 4):
        model.geom_contype[:], model.geom_conaffinity[:] = bits[:2], bits[2:]
        mujoco.mj_forward(model, data)
        assert (data.ncon > 0) == bool(collides(model, np.array(0), np.array(1))), bits


def test_builder_scenes_of_every_kind_pass_the_checks():
    for kwargs in [dict(), dict(n_pursuers=1, n_obstacles=0), dict(n_pursuers=8, n_obstacles=8, n_evaders=2,
                                                                   max_contacts=20),
                   dict(n_pursuers=2, n_obstacles=2, obstacle_radius=[0.05, 0.2], arena_half=1.5)]:
        model = mujoco.MjModel.from_xml_string(builder.build_xml(**kwargs))
        lay = read_layout(model)
        check_actuators(model, lay, [2.0] * lay.n_pursuers + [6.0] * lay.n_evaders)


def _builder(argv) -> int:
    try:
        return builder.main(argv)
    except SystemExit as e:  # argparse's errors
        return e.code


@pytest.mark.parametrize("args,option", [
    (["--arena-half", "inf"], "--arena-half"),
    (["--arena-half", "0"], "--arena-half"),
    (["--arena-half", "-1"], "--arena-half"),
    (["--arena-half", "nan"], "--arena-half"),
    (["--arena-half", "wide"], "--arena-half"),
    (["--obstacle-radius", "inf"], "--obstacle-radius"),
    (["--obstacle-radius", "0"], "--obstacle-radius"),
    (["--obstacle-radius", "nan"], "--obstacle-radius"),
    (["--obstacle-radius", "0.1", "0.2", "--obstacles", "3"], "--obstacle-radius"),
    (["--obstacle-radius", "2"], "--arena-half"),  # an obstacle wider than the arena
    (["--pursuers", "2.5"], "--pursuers"),
    (["--pursuers", "0"], "--pursuers"),
    (["--pursuers", "1000000"], "--pursuers"),
    (["--evaders", "x"], "--evaders"),
    (["--obstacles", "-1"], "--obstacles"),
    (["--max-contacts", "0"], "--max-contacts"),
    (["--max-contacts", "many"], "--max-contacts"),
])
def test_a_bad_builder_option_is_one_line_naming_it_and_keeps_the_file(tmp_path, capsys, args, option):
    out = tmp_path / "scene.xml"
    out.write_text("keep")
    assert _builder([str(out), *args, "--overwrite"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and len(captured.err.splitlines()) == 1, captured.err
    assert option in captured.err and "usage:" not in captured.err and "Traceback" not in captured.err
    assert out.read_text() == "keep" and sorted(p.name for p in tmp_path.iterdir()) == ["scene.xml"]


def test_the_builder_refuses_a_directory_or_a_file_as_its_folder_in_one_line(tmp_path, capsys):
    (tmp_path / "a_file").write_text("keep")
    for target, says in [(tmp_path, "is a directory"), (tmp_path / "a_file" / "scene.xml", "is a file")]:
        assert _builder([str(target), "--overwrite"]) == 2
        err = capsys.readouterr().err
        assert len(err.splitlines()) == 1 and says in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]
    assert (tmp_path / "a_file").read_text() == "keep"


def test_a_failed_write_is_one_line_and_leaves_the_old_scene(tmp_path, capsys, monkeypatch):
    out = tmp_path / "scene.xml"
    out.write_text("keep")

    def full(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(self))

    monkeypatch.setattr(Path, "write_text", full)
    assert _builder([str(out), "--overwrite"]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and f"cannot write {out}: No space left on device" in err, err
    monkeypatch.undo()
    assert out.read_text() == "keep" and sorted(p.name for p in tmp_path.iterdir()) == ["scene.xml"]
