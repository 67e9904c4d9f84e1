"""Shared, session-scoped envs and one smoke training run: on 2 CPU cores compilation
dominates, so every test that can reuse a compiled function or a trained run does."""

import dataclasses
import logging
import os

import pytest

logging.getLogger("absl").setLevel(logging.ERROR)


def smoke_config():
    """The smoke preset on the pass-through physics (plain JAX, no contacts): the same
    pipeline with a cheaper compile, for tests of the training and run machinery (the
    task's MJX physics is checked in test_env.py)."""
    from mjx_pursuit.env.config import EnvConfig
    from mjx_pursuit.runs.train import PRESETS

    return dataclasses.replace(PRESETS["smoke"], env=EnvConfig(physics="pass_through"))


@pytest.fixture(scope="session", autouse=True)
def _compile_cache_in_tmp(tmp_path_factory):
    # The CLI keeps JAX's compilation cache; in tests it lives in this session's tmp dir.
    os.environ["MJX_PURSUIT_COMPILE_CACHE"] = str(tmp_path_factory.mktemp("xla_cache"))


@pytest.fixture(scope="session")
def env():
    from mjx_pursuit.env.config import EnvConfig
    from mjx_pursuit.env.pursuit import PursuitEnv

    return PursuitEnv(EnvConfig())


@pytest.fixture(scope="session")
def jax_env():
    from mjx_pursuit.env.config import EnvConfig
    from mjx_pursuit.env.pursuit import PursuitEnv

    return PursuitEnv(EnvConfig(physics="jax"))


@pytest.fixture(scope="session")
def batch_step(env):
    return env.batch_step


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory):
    """(run directory, summary) of a finished smoke run (`smoke_config()`, seed 0)."""
    from mjx_pursuit.runs.train import train

    out = tmp_path_factory.mktemp("run") / "bctd"
    return out, train(smoke_config(), out, progress=False)
