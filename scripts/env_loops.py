"""The loops of the env's control step, and which of them a GPU checks on the host.

XLA runs a loop whose trip count the program fixes (`lax.scan`, a `fori_loop` with constant
bounds) as that many turns, but a `lax.while_loop` (a data-dependent count) on a GPU copies
its condition to the host and waits for it at every turn, so each turn costs a round trip
beside its work. This traces the batched control step (`vmap(env.step)`) of each --physics
name (`bench_env.py`'s names) on --batch envs, with the physics' choices for --backend (the
acting envs' parts are taken from 8,192 envs a part off the CPU), and prints its loops as a
tree: `scan xN` for a fixed count, `while` for a count the data decides, with where in the
source each starts. Nothing is compiled or run.

    python scripts/env_loops.py [--physics mjx,mjx_fused] [--batch 65536] [--backend gpu] [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for path in (ROOT, ROOT / "scripts"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

import bench_env  # noqa: E402
import benchlib  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from jax._src import source_info_util  # noqa: E402


def _where(eqn) -> str:
    """Where in the package (or MuJoCo) this equation was made, innermost frame first. Loops
    traced inside a batching rule (`solve_where_rows_act`'s) carry the rule's call site."""
    frames = source_info_util.user_frames(eqn.source_info.traceback) if eqn.source_info.traceback else []
    at = [f"{Path(f.file_name).name}:{f.start_line}" for f in frames
          if "mjx_pursuit" in f.file_name or "mujoco" in f.file_name]
    return " ".join(at[:2]) or "?"


def _subjaxprs(eqn):
    for value in eqn.params.values():
        for v in value if isinstance(value, (list, tuple)) else [value]:
            if hasattr(v, "jaxpr") and hasattr(v.jaxpr, "eqns"):
                yield v.jaxpr
            elif hasattr(v, "eqns"):
                yield v


def loop_tree(jaxpr) -> list[dict]:
    """The loops of `jaxpr`, each {"kind": "scan" | "while", "length" (scan), "at", "inner"}."""
    loops = []
    for eqn in jaxpr.eqns:
        inner = [loop for sub in _subjaxprs(eqn) for loop in loop_tree(sub)]
        if eqn.primitive.name == "scan":
            loops.append({"kind": "scan", "length": int(eqn.params["length"]), "at": _where(eqn), "inner": inner})
        elif eqn.primitive.name == "while":
            loops.append({"kind": "while", "at": _where(eqn), "inner": inner})
        else:
            loops.extend(inner)
    return loops


def step_loops(name: str, batch: int) -> list[dict]:
    """The loop tree of the batched control step of --physics `name` on `batch` envs."""
    env = bench_env.named_env(name)
    states = jax.eval_shape(lambda k: jax.vmap(env.reset)(jax.random.split(k, batch)), jax.random.PRNGKey(0))
    actions = jax.ShapeDtypeStruct((batch, env.n_agents), jnp.int32)
    return loop_tree(jax.make_jaxpr(lambda s, a: jax.vmap(env.step)(s, a))(states, actions).jaxpr)


def render(loops: list[dict], depth: int = 0) -> list[str]:
    lines = []
    for loop in loops:
        head = f"scan x{loop['length']}" if loop["kind"] == "scan" else "while"
        lines.append(f"{'  ' * depth}{head:10s} {loop['at']}")
        lines.extend(render(loop["inner"], depth + 1))
    return lines


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--physics", default="mjx,mjx_fused")
    p.add_argument("--batch", type=int, default=65536)
    p.add_argument("--backend", default="gpu", help="whose choices the physics makes while traced (cpu or gpu)")
    p.add_argument("--out", default="outputs/env_loops.json")
    args = p.parse_args(argv)
    names = [n for n in args.physics.split(",") if n]
    if unknown := [n for n in names if bench_env.physics_name(n) is None]:
        p.error(f"--physics: unknown {unknown[0]!r} (bench_env.py's names)")
    with benchlib.traced_for(args.backend):
        report = {"batch": args.batch, "backend": args.backend,
                  "physics": {n: step_loops(n, args.batch) for n in names}}
    for name, loops in report["physics"].items():
        print(f"{name} ({args.backend}'s choices, {args.batch} envs):")
        print("\n".join("  " + line for line in render(loops)))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
