"""Shared, session-scoped envs and one smoke training run: on 2 CPU cores compilation
dominates, so every test that can reuse a compiled function or a trained run does."""

import logging
import os

import pytest

logging.getLogger("absl").setLevel(logging.ERROR)


def smoke_config():
    """The smoke preset on the task itself (MJX with contacts): the end-to-end run that
    must learn, shared by the training and run-machinery tests."""
    from mjx_pursuit.runs.config import PRESETS

    return PRESETS["smoke"]


@pytest.fixture(scope="session", autouse=True)
def _compile_cache_in_tmp(tmp_path_factory):
    # The CLI keeps JAX's compilation cache; in tests it lives in this test run's tmp dir.
    os.environ["MJX_PURSUIT_COMPILE_CACHE"] = str(tmp_path_factory.mktemp("xla_cache"))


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
    """(run directory, summary) of a finished smoke run (`smoke_config()`, seed 0)."""
    from mjx_pursuit.runs.loop import train

    out = tmp_path_factory.mktemp("run") / "bctd"
    return out, train(smoke_config(), out, progress=False)
