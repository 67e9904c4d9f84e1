"""Behaviour cloning of the APF expert with and without the inverse-distance features.

For each input (the paper's raw observation; raw plus `learning/features.py`) it runs the
BC half of BCTD (`algorithms/bctd.pretrain` with td=False) on the same expert data, from
the same initial weights, and prints the held-out accuracy against APF after every few
sweeps. Writes JSON.

    python scripts/bc_ablation.py [--envs 2048] [--sweeps 25] [--minibatches 200]
                                  [--out outputs/bc_ablation.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402

from mjx_pursuit.algorithms import bctd, mappo  # noqa: E402
from mjx_pursuit.env.config import EnvConfig  # noqa: E402
from mjx_pursuit.env.pursuit import PursuitEnv  # noqa: E402
from mjx_pursuit.learning.networks import make_actor_critic  # noqa: E402


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", type=int, default=2048, help="envs of expert data (100 steps each)")
    p.add_argument("--sweeps", type=int, default=25)
    p.add_argument("--minibatches", type=int, default=200)
    p.add_argument("--physics", default="mjx", choices=["mjx", "pass_through"],
                   help="env physics for the expert data (same kinematics; jax compiles faster)")
    p.add_argument("--out", default="outputs/bc_ablation.json")
    args = p.parse_args(argv)
    env = PursuitEnv(EnvConfig(physics=args.physics), check_placement=False)
    cfg = bctd.BCTDConfig(num_envs=args.envs, rollout_steps=100, heldout_envs=256, sweeps=args.sweeps,
                          minibatches=args.minibatches)
    report = {"device": jax.devices()[0].device_kind, "bctd": dataclasses.asdict(cfg), "runs": {}}
    for features in (False, True):
        nets = make_actor_critic(env, (100, 100, 100), obs_features=features)
        a0, c0 = mappo.init_params(env, nets, jax.random.PRNGKey(0))
        t0 = time.perf_counter()
        res = jax.jit(lambda a, c, k, nets=nets: bctd.pretrain(env, cfg, nets.actor, nets.critic, a, c, k,
                                                               td=False))(a0, c0, jax.random.PRNGKey(1))
        h = jax.device_get(res.history)
        name = "raw + inverse-distance features" if features else "raw observation (paper)"
        report["runs"][name] = {"heldout_accuracy": [float(x) for x in h["heldout_accuracy"]],
                                "train_accuracy": [float(x) for x in h["bc_accuracy"]],
                                "bc_loss": [float(x) for x in h["bc_loss"]],
                                "wall_s": time.perf_counter() - t0}
        print(f"{name:>34}: held-out accuracy {h['heldout_accuracy'][-1]:.3f} "
              f"(train {h['bc_accuracy'][-1]:.3f}, loss {h['bc_loss'][-1]:.3f}) after {args.sweeps} sweeps, "
              f"{time.perf_counter() - t0:.0f}s", flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print(f"wrote {out}")
    return report


if __name__ == "__main__":
    main()
