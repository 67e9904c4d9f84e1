"""Where the compile time goes: each piece of the env compiled alone, vmapped over --batch
envs of the swarm scene at N pursuers (bench_swarm's scenes; N = 0: the default scene).

Pieces: `reset` (a fresh episode: placement, observation, global state), `place` (the
spawn placement alone), `observe` (every pursuer's observation), `nearest_obstacles_ranks` /
`_top_k` (the nearest-obstacle selection inside `observe`, `observation.nearest`, by
pairwise ranks and by `lax.top_k`),
`global_state`, `substep` (one physics substep) and `step` (one control step; its inputs
come from `reset`, so its process compiles the reset too, untimed). Each piece
compiles in a process of its own under --timeout seconds, so one that XLA takes minutes
over is reported as cut off and the others still run. Prints lower and compile seconds and
the best of 5 calls per piece, and writes JSON.

    python scripts/profile_compile.py [--pursuers 0,32,64] [--batch 64] [--timeout 300]
                                      [--pieces reset,place,...] [--out outputs/profile_compile.json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

PIECES = ("reset", "place", "observe", "nearest_obstacles_ranks", "nearest_obstacles_top_k", "global_state",
          "substep", "step")


def _env(n: int):
    from mjx_pursuit.env.config import EnvConfig
    from mjx_pursuit.env.pursuit import PursuitEnv
    if n == 0:
        return PursuitEnv(EnvConfig())
    from bench_swarm import swarm_env
    return swarm_env(n, Path(tempfile.mkdtemp(prefix="swarm_")), 8, 8, "auto")


def piece_fn(env, piece: str):
    """(function of one env's inputs, example inputs for `batch` envs) for `piece`."""
    import jax
    import jax.numpy as jnp

    from mjx_pursuit.env.observation import nearest, obstacle_features, take_rows

    def all_on(batch):
        """Every body and obstacle in play [batch, N + K + M]."""
        return jnp.ones((batch, env.n_agents + env.n_evaders + env.n_obstacles), bool)

    def starts(batch):
        """Placed bodies and obstacles [batch], moving at random: without `reset`, which
        compiles the pieces timed here."""
        keys, on = jax.random.split(jax.random.PRNGKey(0), batch), all_on(batch)
        pos, obstacles, _ = jax.jit(jax.vmap(env.placement.place))(keys, on)
        vel = jax.random.uniform(jax.random.PRNGKey(2), pos.shape, minval=-1.0, maxval=1.0)
        return SimpleNamespace(pos=pos, vel=vel, obstacles=obstacles, t=jnp.zeros(batch, jnp.int32),
                               captured=jnp.zeros((batch, env.n_evaders), bool), body_on=on[:, :pos.shape[1]])

    def build(batch):
        keys = jax.random.split(jax.random.PRNGKey(1), batch)
        if piece == "reset":
            return env.reset, (keys,)
        if piece == "place":
            return env.placement.place, (keys, all_on(batch))
        s = starts(batch)
        if piece == "observe":
            return (lambda pos, vel, obs, cap, on: env.observe(pos, vel, obs, cap, on)), (
                s.pos, s.vel, s.obstacles, s.captured, s.body_on)
        if piece.startswith("nearest_obstacles"):
            by, k = piece.removeprefix("nearest_obstacles_"), env.obs_layout.k_obstacles
            inputs = jax.vmap(obstacle_features)(s.pos[:, :env.n_agents], s.obstacles)
            return (lambda surface, feat: take_rows(feat, nearest(surface, k, by))), inputs
        if piece == "global_state":
            return (lambda pos, vel, obs, t, cap, on: env.global_state(pos, vel, obs, t, cap, on)), (
                s.pos, s.vel, s.obstacles, s.t, s.captured, s.body_on)
        if piece == "substep":
            d = jax.vmap(env.physics.data)(s.pos, s.vel, s.obstacles)
            return env.physics.substep, (d,)
        if piece == "step":
            return env.step, (jax.vmap(env.reset)(keys), jnp.zeros((batch, env.n_agents), jnp.int32))
        raise ValueError(f"unknown piece {piece!r}; choose from {', '.join(PIECES)}")

    return build


def measure_one(n: int, piece: str, batch: int) -> dict:
    """Lower, compile and run `piece` of the N-pursuer scene's env vmapped over `batch` envs."""
    import jax
    fn, args = piece_fn(_env(n), piece)(batch)
    t0 = time.perf_counter()
    lowered = jax.jit(jax.vmap(fn)).lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    runs = []
    for _ in range(5):
        t3 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t3)
    return {"lower_s": t1 - t0, "compile_s": t2 - t1, "run_ms_best": 1e3 * min(runs)}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pursuers", default="0,32,64", help="swarm sizes N (0: the default scene)")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--pieces", default=",".join(PIECES))
    p.add_argument("--timeout", type=float, default=300,
                   help="seconds the process of one piece may take (building the env, compiling, running)")
    p.add_argument("--out", default="outputs/profile_compile.json")
    p.add_argument("--one", nargs=2, metavar=("N", "PIECE"), help=argparse.SUPPRESS)  # the worker's call
    args = p.parse_args(argv)
    if args.one:
        print(json.dumps(measure_one(int(args.one[0]), args.one[1], args.batch)))
        return {}
    pieces = args.pieces.split(",")
    if unknown := sorted(set(pieces) - set(PIECES)):
        p.error(f"unknown pieces {unknown}; choose from {', '.join(PIECES)}")
    import jax
    rows = []
    for n in (int(v) for v in args.pursuers.split(",")):
        for piece in pieces:
            cmd = [sys.executable, __file__, "--one", str(n), piece, "--batch", str(args.batch)]
            t0 = time.perf_counter()
            try:
                done = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
                lines = [ln for ln in done.stdout.splitlines() if ln.startswith("{")]
                row = json.loads(lines[-1]) if done.returncode == 0 and lines else {
                    "status": "error", "error": done.stderr.strip().splitlines()[-1:]}
                row.setdefault("status", "ok")
            except subprocess.TimeoutExpired:
                row = {"status": "cut off", "after_s": args.timeout}
            row.update(pursuers=n, piece=piece, batch=args.batch, wall_s=time.perf_counter() - t0)
            rows.append(row)
            ok = row["status"] == "ok"
            shown = (f"compile {row['compile_s']:6.1f} s (lower {row['lower_s']:.1f} s), "
                     f"run {row['run_ms_best']:8.2f} ms") if ok else f"{row['status']} {row.get('error', '')}"
            print(f"N={n:<3} {piece:<26} {shown}", flush=True)
            report = {"device": str(jax.devices()[0]), "batch": args.batch, "rows": rows}
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            Path(args.out).write_text(json.dumps(report, indent=2))  # after each row: a cut-off run keeps them
    return report


if __name__ == "__main__":
    main()
