"""Shared, session-scoped envs: on 2 CPU cores compilation dominates, so every test
that can reuse a compiled function does."""

import logging

import pytest

logging.getLogger("absl").setLevel(logging.ERROR)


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
