"""mjx_pursuit: multi-UAV pursuit among obstacles in MuJoCo MJX, with an APF expert, BCTD
pretraining and MAPPO, QMIX and MADDPG learners compiled end to end in JAX.

The Python entry points (`make`, `train`, `evaluate`, `load_policy`, ...) live in
`mjx_pursuit.api` and are imported from here on first use, so `import mjx_pursuit`
itself stays light.
"""

from __future__ import annotations

import importlib

_API = ("ENVS", "PRESETS", "EnvConfig", "PursuitEnv", "TrainConfig", "autoreset", "evaluate", "load_policy",
        "make", "rules", "train")

__all__ = list(_API)


def __getattr__(name: str):
    if name in _API:
        return getattr(importlib.import_module("mjx_pursuit.api"), name)
    raise AttributeError(f"module 'mjx_pursuit' has no attribute {name!r}")
