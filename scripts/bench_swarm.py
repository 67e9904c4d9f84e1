"""Swarms: env and training throughput against the number of pursuers N, on one device.

Each swarm scene has N pursuers, K = N / 4 evaders (so ceil(N / K) = 4 pursuers capture
one), N obstacles, and an arena scaled to the default scene's density
(`builder.scaled_arena_half`); MJX keeps at most `--max-contacts` contacts per physics
step, the nearest (default `auto`, two per body, `builder.swarm_max_contacts`; `all`
keeps one per candidate pair, and those grow as (N + K + M)^2). A pursuer observes its
`--sense` nearest pursuers and nearest obstacles and its 2 nearest uncaptured evaders
(O(N k) per env step), or with `--all-pursuers` every other pursuer too (O(N^2)), the
growth this script shows beside it. For each N: the env step (MJX with contacts, random
actions, `benchlib.time_env`) and one MAPPO iteration (rollout + update, `bench_train.measure`), in
env-steps/s and agent-steps/s (env-steps times N), and peak memory (the device's
allocator on a GPU, the process's peak RSS on a CPU, which only grows). Each row reports
the candidate pairs and the contacts MJX keeps. To find what a slow compile comes from,
`--rank-limit R` picks what is sensed nearest by `lax.top_k` above R candidates on any
backend, instead of `observation.rank_limit()` (0: always), and `--own-rows` builds the
contact rows by MJX's own function (`Physics.normal_rows` off); both select and step the
same. `--parts` compiles the iteration's rollout and update apart
(`bench_train.compile_parts`), each compile time printed as it ends.

    python scripts/bench_swarm.py [--pursuers 16,32,64] [--batch 4096] [--steps 20]
                                  [--sense 8] [--all-pursuers] [--max-contacts auto|all|C]
                                  [--network entity|mlp] [--dtype float32|bfloat16] [--touching]
                                  [--rank-limit R] [--own-rows] [--parts] [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402

from mjx_pursuit.env import observation  # noqa: E402
from mjx_pursuit.env.config import EnvConfig  # noqa: E402
from mjx_pursuit.env.physics import Physics  # noqa: E402
from mjx_pursuit.env.pursuit import PursuitEnv, autoreset  # noqa: E402
from mjx_pursuit.scene.builder import max_contacts_arg, scaled_arena_half, write_scene  # noqa: E402


def swarm_scene(n: int, path: Path, max_contacts: str = "auto") -> Path:
    """The swarm scene of N pursuers (K = N / 4 evaders, N obstacles, the default density),
    MJX keeping `max_contacts` contacts: 'auto' (two per body), 'all' or a number."""
    k, m = max(1, n // 4), n
    return write_scene(path, n, m, n_evaders=k, overwrite=True, arena_half=scaled_arena_half(n, m, k),
                       max_contacts=max_contacts_arg(max_contacts, n, k))


def swarm_fields(n: int, folder: Path, sense: int | None, obstacles_seen: int = 8,
                 max_contacts: str = "auto") -> dict:
    """The EnvConfig fields of the swarm scene's env (the scene written into `folder`),
    sensing the `sense` nearest pursuers (None: all), `obstacles_seen` obstacles and 2 evaders."""
    scene = swarm_scene(n, folder / f"swarm{n}_{max_contacts}.xml", max_contacts)
    return dict(scene=str(scene), observed_pursuers=sense, observed_obstacles=obstacles_seen, observed_evaders=2)


def swarm_env(n: int, folder: Path, sense: int | None, obstacles_seen: int = 8,
              max_contacts: str = "auto") -> PursuitEnv:
    """The swarm scene's env (`swarm_fields`)."""
    return PursuitEnv(EnvConfig(**swarm_fields(n, folder, sense, obstacles_seen, max_contacts)))


def contact_rows(env: PursuitEnv) -> int:
    """How many contacts MJX's collision driver keeps per physics step (rows of the solver)."""

    return env.physics.contact_pairs


def candidate_pairs(env: PursuitEnv) -> int:
    """How many geom pairs MJX's collision tests per physics step: bodies with bodies,
    bodies with obstacles and walls (the static geoms never meet each other)."""
    bodies = env.n_agents + env.n_evaders
    return bodies * (bodies - 1) // 2 + bodies * (env.n_obstacles + 4)


def most_touching(env: PursuitEnv, batch: int, steps: int = 30) -> int:
    """The most contacts active at once (distance within margin) in any env over `steps`
    APF steps from fresh starts: what a contact budget must leave room for."""
    import jax.numpy as jnp

    def run(key):
        def body(s, _):
            s = jax.vmap(autoreset(env))(s, jax.vmap(env.expert_action)(s))
            _, dist, margin = jax.vmap(env.physics.contacts)(s.pos, s.obstacles)
            return s, jnp.max(jnp.sum(dist < margin, axis=-1))
        return jax.lax.scan(body, jax.vmap(env.reset)(jax.random.split(key, batch)), None, length=steps)[1].max()

    return int(jax.jit(run)(jax.random.PRNGKey(0)))


def peak_memory() -> dict:
    stats = jax.devices()[0].memory_stats() or {}
    if "peak_bytes_in_use" in stats:
        return {"device_peak_bytes": int(stats["peak_bytes_in_use"])}
    return {"process_peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pursuers", default="16,32,64")
    p.add_argument("--batch", type=int, default=4096)
    p.add_argument("--steps", type=int, default=20, help="env steps per timed env call")
    p.add_argument("--train-batch", type=int, default=None, help="envs of the MAPPO iteration (default: --batch)")
    p.add_argument("--sense", type=int, default=8, help="nearest pursuers (and obstacles) a pursuer observes")
    p.add_argument("--all-pursuers", action="store_true", help="also time sensing every other pursuer")
    p.add_argument("--max-contacts", default="auto",
                   help="contacts MJX keeps per physics step: auto (two per body), all (every candidate pair) or C")
    p.add_argument("--network", default="entity", choices=("entity", "mlp"), help="MAPPO's networks in the iteration")
    p.add_argument("--dtype", default="float32", choices=("float32", "bfloat16"),
                   help="the networks' compute dtype in the iteration")
    p.add_argument("--no-train", action="store_true", help="time the env only")
    p.add_argument("--touching", action="store_true",
                   help="also report the most contacts active at once in 30 APF steps (one more compile per row)")
    p.add_argument("--rank-limit", type=int, default=None,
                   help=f"rank by pairwise comparison up to R candidates, top_k above (default "
                        f"{observation.RANK_LIMIT} on the CPU, {observation.ACCELERATOR_RANK_LIMIT} elsewhere; "
                        f"0: always top_k)")
    p.add_argument("--own-rows", action="store_true", help="contact rows by MJX's own function")
    p.add_argument("--parts", action="store_true",
                   help="compile the MAPPO iteration's rollout and update apart, each timed, instead of the iteration")
    p.add_argument("--out", default="outputs/bench_swarm.json")
    args = p.parse_args(argv)
    if args.rank_limit is not None:
        if args.rank_limit < 0:
            p.error("--rank-limit must be >= 0")
        observation.rank_limit = lambda: args.rank_limit  # read when the observation is traced
    Physics.normal_rows = not args.own_rows
    import benchlib
    from bench_train import compile_parts, measure

    rows = []
    folder = Path(tempfile.mkdtemp(prefix="swarm_"))
    for n in (int(v) for v in args.pursuers.split(",")):
        for sense in [args.sense] + ([None] if args.all_pursuers else []):
            env = swarm_env(n, folder, sense, args.sense, args.max_contacts)
            row = {"pursuers": n, "evaders": env.n_evaders, "obstacles": env.n_obstacles,
                   "arena_half": env.half, "observed_pursuers": env.obs_layout.n_others, "obs_size": env.obs_size,
                   "candidate_pairs": candidate_pairs(env), "contacts": contact_rows(env),
                   "max_contacts": args.max_contacts}
            if args.touching:
                row["most_touching"] = most_touching(env, args.batch)
            got = benchlib.safe_time_env(env, args.batch, args.steps, 2)
            row["env"] = {k: got.get(k) for k in ("status", "compile_s", "best_s", "env_steps_per_s_best",
                                                  "agent_steps_per_s_best", "error")}
            print(json.dumps({"pursuers": n, "env": row["env"]}), flush=True)  # before the iteration compiles
            if not args.no_train and got["status"] == "ok" and args.parts:
                row["train_parts"] = {"network": args.network, "dtype": args.dtype}
                def heard(name, seconds, n=n, parts=row["train_parts"]):
                    parts[f"compile_{name}_s"] = seconds
                    print(json.dumps({"pursuers": n, f"compile_{name}_s": seconds}), flush=True)
                try:
                    compile_parts(env, args.train_batch or args.batch, 4, on_compiled=heard, epochs=4,
                                  network=args.network, compute_dtype=args.dtype)
                except benchlib.XLA_ERRORS as err:
                    row["train_parts"].update(status="oom" if benchlib.is_oom(err) else "error", error=str(err)[:500])
            elif not args.no_train and got["status"] == "ok":
                try:
                    t = measure(env, args.train_batch or args.batch, repeats=2, updates=2, minibatches=4,
                                network=args.network, compute_dtype=args.dtype)
                    row["train"] = {"network": args.network, "dtype": args.dtype, "compile_s": t["compile_s"],
                                    "env_steps_per_s_best": t["env_steps_per_s_best"],
                                    "agent_steps_per_s_best": t["env_steps_per_s_best"] * n}
                except benchlib.XLA_ERRORS as err:
                    row["train"] = {"status": "oom" if benchlib.is_oom(err) else "error", "error": str(err)[:500]}
            row.update(peak_memory())
            rows.append(row)
            print(json.dumps(row), flush=True)
            report = {"device": str(jax.devices()[0]), "batch": args.batch, "steps": args.steps,
                      "rank_limit": observation.rank_limit(), "own_rows": args.own_rows, "rows": rows,
                      **benchlib.environment_info()}
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            Path(args.out).write_text(json.dumps(report, indent=2))  # after each row: a cut-off run keeps them
    print(f"{'N':>4} {'seen':>5} {'obs':>5} {'pairs':>6} {'contacts':>8} {'env-steps/s':>12} {'agent-steps/s':>14} "
          f"{'train agent-steps/s':>20}")
    for r in rows:
        tr = r.get("train", {}).get("agent_steps_per_s_best")
        print(f"{r['pursuers']:>4} {r['observed_pursuers']:>5} {r['obs_size']:>5} {r['candidate_pairs']:>6} "
              f"{r['contacts']:>8} "
              f"{(r['env']['env_steps_per_s_best'] or 0):>12,.0f} {(r['env']['agent_steps_per_s_best'] or 0):>14,.0f} "
              f"{(tr or 0):>20,.0f}")
    return report


if __name__ == "__main__":
    main()
