"""How many contacts are active at once, and whether a contact budget moves the calibration.

A physics variant with `max_contacts` C (`PHYSICS_VARIANTS`) has MJX keep only the C
contacts of least distance per physics step, so its solver has C rows instead of one per
candidate pair. That is the scene's own physics for as long as no more than C contacts are
active (distance within margin) at once. This script measures, under the scene's physics
and the calibration's scripted policies (random, chase, APF) on the held-out episodes of
the calibration seed:

- the most contacts active at once, and the most within reach of the collision count
  (`rules.collisions`), at the end of every env step, with their histogram;
- the calibration figures (success, collisions per episode, episode length) under the
  scene's physics and under each --variants entry, with 95 % intervals (normal
  approximation), and whether each variant's mean lies inside the scene's interval.

    python scripts/contact_budget.py [--episodes 1000] [--seed 11]
                                     [--variants contacts8,contacts8_ls1] [--out PATH]

A --variants entry may also be a `bench_env.py` --physics name of MJX (e.g. mjx_fused,
mjx_fused_ls_out, mjx_all_rows): the same physics computed another way, whose calibration
must not move either.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for path in (ROOT, ROOT / "scripts"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

import bench_env  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from mjx_pursuit.env.config import PHYSICS_VARIANTS, EnvConfig  # noqa: E402
from mjx_pursuit.env.pursuit import PursuitEnv  # noqa: E402
from mjx_pursuit.runs.evaluate import RULES, evaluation_keys, unroll_episodes  # noqa: E402
from mjx_pursuit.studies.calibration import CHECKED_POLICIES, figures, outside  # noqa: E402

SHORT = {"success_rate": "success", "collisions_per_episode": "collisions", "episode_length": "length"}


def active_counts(env: PursuitEnv, policy: str, episodes: int, seed: int, batch: int = 1000) -> dict:
    """Histograms of the contacts active at once (distance below margin) and of those
    within the collision count's reach, over every env step of the evaluation episodes
    (an episode's steps after its end included: they are the last state held)."""
    safety = env.config.safety_radius

    def record(before, actions, after):
        c = jax.vmap(env.physics.contacts)(after.pos, after.obstacles, after.body_on)
        reach = jnp.maximum(c.margin, safety - jnp.min(env.radius))
        return {"active": jnp.sum(c.dist < c.margin, -1), "reach": jnp.sum(c.dist < reach, -1)}

    run = jax.jit(lambda keys: unroll_episodes(env, RULES[policy](env), keys, record)[1])
    keys = evaluation_keys(seed, episodes)
    out = {"active": [], "reach": []}
    for i in range(0, episodes, batch):
        got = jax.device_get(run(keys[i:i + batch]))
        for k in out:
            out[k].append(np.ravel(got[k]))
    result = {}
    for k, parts in out.items():
        x = np.concatenate(parts)
        values, counts = np.unique(x, return_counts=True)
        result[k] = {"max": int(x.max()), "histogram": {str(v): int(n) for v, n in zip(values, counts, strict=True)}}
    return result


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--seed", type=int, default=11, help="the calibration seed")
    p.add_argument("--variants", default="contacts8,contacts8_ls1")
    p.add_argument("--out", default="outputs/contact_budget.json")
    args = p.parse_args(argv)
    variants = [v for v in args.variants.split(",") if v]
    unknown = [v for v in variants if v not in PHYSICS_VARIANTS and not bench_env.steps_the_task(v)]
    if unknown:
        p.error(f"unknown physics variant {unknown[0]!r}; choose from {', '.join(PHYSICS_VARIANTS)}, "
                "or a bench_env.py --physics name of MJX (mjx...)")
    t0 = time.perf_counter()
    scene = PursuitEnv(EnvConfig(), check_placement=False)
    report = {"device": jax.devices()[0].device_kind, "backend": jax.default_backend(), "jax": jax.__version__,
              "episodes": args.episodes, "seed": args.seed, "candidate_pairs": scene.physics.contact_pairs,
              "active": {}, "calibration": {}}
    for policy in CHECKED_POLICIES:
        report["active"][policy] = got = active_counts(scene, policy, args.episodes, args.seed)
        print(f"{policy:7s} most active at once {got['active']['max']}, within collision reach {got['reach']['max']}",
              flush=True)
    for name in ["scene"] + variants:
        env = (scene if name == "scene" else bench_env.named_env(name) if bench_env.steps_the_task(name)
               else PursuitEnv(EnvConfig(physics_variant=name), check_placement=False))
        rows = report["calibration"][name] = figures(env, args.episodes, args.seed)
        moved = [] if name == "scene" else outside(report["calibration"]["scene"], rows)
        for policy, row in rows.items():
            for fig, r in row.items():
                if name != "scene":
                    r["inside_scene_interval"] = f"{policy} {fig}" not in moved
            print(f"{name:20s} {policy:7s} " + "  ".join(
                f"{SHORT[f]} {r['mean']:.4f} [{r['low']:.4f}, {r['high']:.4f}]"
                + ("" if "inside_scene_interval" not in r else (" in" if r["inside_scene_interval"] else " OUT"))
                for f, r in row.items()), flush=True)
    report["wall_s"] = time.perf_counter() - t0
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")
    return report


if __name__ == "__main__":
    main()
