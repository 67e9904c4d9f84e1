"""The Python entry points: `make` an env, `train` a config, `evaluate` a policy, and
`load_policy` from a run directory. `import mjx_pursuit` re-exports them.

    import jax, mjx_pursuit
    env = mjx_pursuit.make("pursuit", max_steps=60)           # PursuitEnv, default scene
    states = env.batch_reset(jax.random.split(jax.random.PRNGKey(0), 256))
    print(mjx_pursuit.evaluate(env, mjx_pursuit.rules["apf"](env), episodes=256))
"""

from __future__ import annotations

from pathlib import Path

from mjx_pursuit.env.config import EnvConfig
from mjx_pursuit.env.pursuit import PursuitEnv, autoreset
from mjx_pursuit.runs.config import PRESETS, TrainConfig
from mjx_pursuit.runs.evaluate import RULES as rules
from mjx_pursuit.runs.evaluate import evaluate
from mjx_pursuit.runs.loop import train
from mjx_pursuit.runs.policies import load_policy

ENVS = ("pursuit",)

__all__ = ["ENVS", "PRESETS", "EnvConfig", "PursuitEnv", "TrainConfig", "autoreset", "evaluate", "load_policy",
           "make", "rules", "train"]


def make(name: str = "pursuit", scene: str | Path | None = None, **overrides) -> PursuitEnv:
    """The batched env `name` on `scene` (an MJCF path; None: the packaged default scene),
    with EnvConfig fields overridden by keyword (e.g. `max_steps=60`). Its functions are
    pure JAX on one env's `EnvState`: `reset(key)`, `step(state, actions)` without reset,
    `autoreset(env, starts)` for training; `batch_reset` / `batch_step` are jitted and
    vmapped."""
    if name not in ENVS:
        raise ValueError(f"unknown env {name!r}; the envs are {ENVS}")
    return PursuitEnv(EnvConfig(scene=None if scene is None else str(scene), **overrides))
