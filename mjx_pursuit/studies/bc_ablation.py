"""Behaviour cloning of the APF expert with and without the inverse-distance features.

For each input (the paper's raw observation; raw plus `learning/features.py`) the BC half
of BCTD (`algorithms/bctd.pretrain` with td=False) runs on the same expert data from the
same initial weights, and its held-out accuracy against APF is kept after every sweep.
It compares pretraining alone, not trained runs, so it does not go through
`runs.study.run_study` (which compares evaluation success over training).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

INPUTS = {False: "raw observation (paper)", True: "raw + inverse-distance features"}
"""The actor's inputs compared, by `obs_features`."""


def bc_ablation(envs: int = 2048, sweeps: int = 25, minibatches: int = 200, physics: str = "mjx",
                hidden=(100, 100, 100)) -> dict:
    """BC of the APF expert from `envs` envs of 100 steps each (256 more held out) for
    `sweeps` sweeps of `minibatches` minibatches, once per input of INPUTS. Returns the
    device, the BCTD config and per input its held-out and train accuracy and BC loss
    after each sweep, and its wall seconds (compiling included)."""
    import jax

    from mjx_pursuit.algorithms import bctd, mappo
    from mjx_pursuit.env.config import EnvConfig
    from mjx_pursuit.env.pursuit import PursuitEnv
    from mjx_pursuit.learning.networks import make_actor_critic

    env = PursuitEnv(EnvConfig(physics=physics), check_placement=False)
    cfg = bctd.BCTDConfig(num_envs=envs, rollout_steps=100, heldout_envs=256, sweeps=sweeps, minibatches=minibatches)
    report = {"device": jax.devices()[0].device_kind, "physics": physics, "bctd": dataclasses.asdict(cfg), "runs": {}}
    for features, name in INPUTS.items():
        nets = make_actor_critic(env, hidden, obs_features=features)
        a0, c0 = mappo.init_params(env, nets, jax.random.PRNGKey(0))
        t0 = time.perf_counter()
        res = jax.jit(lambda a, c, k, nets=nets: bctd.pretrain(env, cfg, nets.actor, nets.critic, a, c, k,
                                                               td=False))(a0, c0, jax.random.PRNGKey(1))
        h = jax.device_get(res.history)
        report["runs"][name] = {"heldout_accuracy": [float(x) for x in h["heldout_accuracy"]],
                                "train_accuracy": [float(x) for x in h["bc_accuracy"]],
                                "bc_loss": [float(x) for x in h["bc_loss"]],
                                "wall_s": time.perf_counter() - t0}
        print(f"{name:>34}: held-out accuracy {h['heldout_accuracy'][-1]:.3f} "
              f"(train {h['bc_accuracy'][-1]:.3f}, loss {h['bc_loss'][-1]:.3f}) after {sweeps} sweeps, "
              f"{time.perf_counter() - t0:.0f}s", flush=True)
    return report


def run_bc_ablation(out: str | Path, **kwargs) -> dict:
    """`bc_ablation(**kwargs)`, written as JSON to `out`."""
    report = bc_ablation(**kwargs)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    return report
