"""Shared, session-scoped envs and one smoke training run: on 2 CPU cores compilation
dominates, so every test that can reuse a compiled function or a trained run does."""

import logging
import os

import pytest

logging.getLogger("absl").setLevel(logging.ERROR)

# Compiling dominates the suite and XLA's CPU backend at optimisation level 0 compiles
# about a third faster; the programs are the same, only their machine code is less tuned.
# Read when JAX starts its backend, here and in every subprocess a test starts.
os.environ["XLA_FLAGS"] = " ".join(filter(None, [os.environ.get("XLA_FLAGS"), "--xla_backend_optimization_level=0"]))


def smoke_config():
    """The smoke preset on the task itself (MJX with contacts), with entity networks: the
    end-to-end run that must learn (BCTD, then MAPPO), shared by the training and
    run-machinery tests. The MLP networks train in the registry test. Its evaluations
    hold 64 episodes, half the preset's: evaluation is most of the run's time after
    compiling, and 64 tell a learned policy from a random one."""
    from mjx_pursuit.runs.config import PRESETS

    return PRESETS["smoke"].with_network("entity").replace(eval_episodes=64, final_eval_episodes=64)


def c_mujoco_control_step(env, data, accel):
    """One control step of C MuJoCo's `mj_step` on `env.physics.model` with the env's own
    control law (the commanded accelerations [N + K, 2], the speed capped per substep):
    the reference the env's MJX physics is checked against. Steps `data` in place. Like the
    env, which builds each control step's MJX data afresh, the solver's warm start begins
    every control step at the reference pose's (zero) acceleration."""
    import mujoco
    import numpy as np

    lay, h, max_speed = env.layout, env.physics.physics_dt, np.asarray(env.max_speed)
    data.qacc_warmstart[:] = np.asarray(env.physics.template.qacc_warmstart)
    for _ in range(env.physics.n_substeps):
        vel = data.qvel[lay.qvel_adr]
        target = vel + accel * h
        norm = np.linalg.norm(target, axis=1, keepdims=True)
        target = target * np.minimum(1.0, max_speed[:, None] / np.maximum(norm, 1e-9))
        data.ctrl[lay.ctrl_adr] = (target - vel) / h * lay.ctrl_per_accel
        mujoco.mj_step(env.physics.model, data)


def assert_steps_as_c_mujoco(env):
    """The env's MJX substeps against C MuJoCo's mj_step on the same model and states,
    control step by control step, with bodies pressed into obstacles, walls and each other
    (the push test): positions within 2e-4, velocities within 2e-3."""
    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np

    lay, model = env.layout, env.physics.model
    data = mujoco.MjData(model)
    obst = np.array([[0.3, 0.0, 0.1], [-0.5, 0.5, 0.1], [0.5, -0.6, 0.1]], np.float32)
    data.mocap_pos[lay.obstacle_mocap, :2] = obst[:, :2]
    pos = np.array([[0.1, 0.02], [-0.3, 0.45], [0.85, -0.85], [0.55, -0.35]], np.float32)
    data.qpos[lay.qpos_adr] = pos
    rng = np.random.default_rng(1)
    move = jax.jit(lambda p, v, a: env.physics.move(p, v, a, jnp.asarray(obst)))
    p, v = jnp.asarray(pos), jnp.zeros((4, 2), jnp.float32)
    towards = np.array([[2.0, 0.0], [-1.4, 1.4], [2.0, -2.0], [0.0, -1.2]], np.float32)
    for step in range(30):
        accel = towards if step < 20 else rng.uniform(-2, 2, (4, 2)).astype(np.float32)
        c_mujoco_control_step(env, data, accel)
        p, v = move(p, v, jnp.asarray(accel))
        np.testing.assert_allclose(np.asarray(p), data.qpos[lay.qpos_adr], atol=2e-4)
        np.testing.assert_allclose(np.asarray(v), data.qvel[lay.qvel_adr], atol=2e-3)
    assert data.ncon > 0  # the states were in contact


@pytest.fixture(scope="session", autouse=True)
def _compile_cache_in_tmp(tmp_path_factory):
    """One JAX compilation cache for the whole test run, in its tmp dir: both xdist workers,
    the tests in process and the CLI's subprocesses load a program that another compiled."""
    from mjx_pursuit.runs.compile_cache import enable_compile_cache

    root = tmp_path_factory.getbasetemp()
    path = (root.parent if os.environ.get("PYTEST_XDIST_WORKER") else root) / "xla_cache"
    os.environ["MJX_PURSUIT_COMPILE_CACHE"] = str(path)
    enable_compile_cache(path)


@pytest.fixture(scope="session")
def env():
    from mjx_pursuit.env.config import EnvConfig
    from mjx_pursuit.env.pursuit import PursuitEnv

    return PursuitEnv(EnvConfig())


@pytest.fixture(scope="session")
def pass_env():
    """The pass-through reference (no contacts): for tests of shapes, networks and buffers,
    where the physics does not matter and a cheaper compile does."""
    from mjx_pursuit.env.config import EnvConfig
    from mjx_pursuit.env.pursuit import PursuitEnv

    return PursuitEnv(EnvConfig(physics="pass_through"))


@pytest.fixture(scope="session")
def batch_step(env):
    return env.batch_step


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory):
    """(run directory, summary) of a finished smoke run (`smoke_config()`, seed 0). What it
    said on stderr, phases and progress bar, is kept beside it in `stderr.txt`."""
    import contextlib
    import io

    from mjx_pursuit.runs.loop import train

    out = tmp_path_factory.mktemp("run") / "bctd"
    said = io.StringIO()
    with contextlib.redirect_stderr(said):
        summary = train(smoke_config(), out, progress=True)
    (out.parent / "stderr.txt").write_text(said.getvalue())
    return out, summary


# Tests that read the smoke run: one worker runs them all (pytest -n 2 --dist loadgroup),
# so the run is made once.
def pytest_collection_modifyitems(items):
    for item in items:
        if "smoke_run" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.xdist_group("smoke_run"))
