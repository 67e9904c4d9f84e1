"""Training throughput: MAPPO rollout + PPO update together, in env-steps per second.

    python scripts/bench_train.py [--batches 512,4096] [--repeats 3] [--physics mjx] [--switches _all_rows]
                                  [--compute-dtype float32] [--parts default,bf16act] [--out PATH]

For each batch size it compiles one training iteration (`updates_per_iteration` rollout+update
iterations scanned together, as `mjx-pursuit train` runs them), reports the compile
time, then times `--repeats` iterations. Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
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

from mjx_pursuit.algorithms import mappo  # noqa: E402
from mjx_pursuit.env.config import PHYSICS_VARIANTS  # noqa: E402
from mjx_pursuit.env.pursuit import PursuitEnv  # noqa: E402

ROLLOUT_STEPS = 50  # steps per env per update in every timed config, as in the default and paper presets


def part_config(batch: int, minibatches: int, **ppo) -> mappo.PPOConfig:
    """The PPOConfig this script times: `batch` envs x ROLLOUT_STEPS steps, `minibatches`
    and the `ppo` fields (PPOConfig's checks refuse an impossible one); the paper's MLP
    networks unless `network` is given, as in the figures of docs/performance.md."""
    ppo = {"network": "mlp", **ppo}
    return mappo.PPOConfig(num_envs=batch, rollout_steps=ROLLOUT_STEPS, minibatches=minibatches, **ppo)


def measure(env: PursuitEnv, batch: int, repeats: int, updates: int, minibatches: int,
            compute_dtype: str = "float32", network: str = "mlp") -> dict:
    cfg = part_config(batch, minibatches, epochs=4, updates_per_iteration=updates, compute_dtype=compute_dtype,
                      network=network)
    ts = mappo.init_train_state(env, cfg, jax.random.PRNGKey(0))
    iteration = mappo.make_train_iteration(env, cfg)
    t0 = time.perf_counter()
    compiled = iteration.lower(ts).compile()
    compile_s = time.perf_counter() - t0
    ts, m = jax.block_until_ready(compiled(ts))  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        ts, m = jax.block_until_ready(compiled(ts))
        times.append(time.perf_counter() - t0)
    steps = cfg.env_steps_per_update * updates
    best = min(times)
    return {"batch": batch, "minibatches": minibatches, "updates_per_iteration": updates,
            "compute_dtype": compute_dtype, "env_steps_per_iteration": steps, "compile_s": compile_s,
            "iteration_s": times,
            "env_steps_per_s_best": steps / best, "env_steps_per_s_median": steps / sorted(times)[len(times) // 2],
            "ppo": dataclasses.asdict(cfg)}


def _best_s(fn, args, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return min(times)


def parse_part_variant(variant: str) -> dict:
    """A --parts variant, '+'-joined tokens -> measure_parts keywords: default; bfloat16,
    tensorfloat32, float32 (JAX's default matmul precision); raw (no obs features);
    bf16act (networks compute in bfloat16, PPOConfig.compute_dtype); epochsN."""
    kw = {}
    for token in variant.split("+"):
        if token == "default":
            continue
        if token in ("bfloat16", "tensorfloat32", "float32"):
            if "precision" in kw:
                raise ValueError(f"--parts: two matmul precisions in {variant!r}")
            kw["precision"] = token
        elif token == "raw":
            kw["obs_features"] = False
        elif token == "bf16act":
            kw["compute_dtype"] = "bfloat16"
        elif token.startswith("epochs") and token[6:].isdigit():
            kw["epochs"] = int(token[6:])
        else:
            raise ValueError(f"--parts: unknown token {token!r} in {variant!r} (default, bfloat16, "
                             "tensorfloat32, float32, raw, bf16act, epochsN)")
    return kw


@dataclasses.dataclass(frozen=True)
class CompiledParts:
    """A PPO iteration's two halves compiled apart, with what each takes as input:
    collect(ts), learn(*learn_args) on the data of one collect call (see `compile_parts`)."""

    cfg: mappo.PPOConfig
    collect: object
    learn: object
    ts: mappo.TrainState
    learn_args: tuple
    compile_collect_s: float
    compile_learn_s: float


def compile_parts(env: PursuitEnv, batch: int, minibatches: int, precision: str | None = None,
                  on_compiled=None, **ppo) -> CompiledParts:
    """Compile `mappo.make_update_parts` for `part_config(batch, minibatches, **ppo)`,
    under `precision` as JAX's default matmul precision ("bfloat16", "tensorfloat32",
    "float32"; None: JAX's default); both halves run once (warm-up). `on_compiled(name,
    seconds)` hears of each half as it compiles, so a run cut off in the second keeps the first."""
    on_compiled = on_compiled or (lambda name, seconds: None)
    cfg = part_config(batch, minibatches, **ppo)
    collect, learn = mappo.make_update_parts(env, cfg)
    ts = mappo.init_train_state(env, cfg, jax.random.PRNGKey(0))
    with jax.default_matmul_precision(precision):
        t0 = time.perf_counter()
        collect_c = jax.jit(collect).lower(ts).compile()
        compile_collect = time.perf_counter() - t0
        on_compiled("collect", compile_collect)
        ts, tr, last_v, k = jax.block_until_ready(collect_c(ts))
        t0 = time.perf_counter()
        learn_c = jax.jit(learn).lower(ts, tr, last_v, k).compile()
        compile_learn = time.perf_counter() - t0
        on_compiled("learn", compile_learn)
    jax.block_until_ready(learn_c(ts, tr, last_v, k))  # warm-up
    return CompiledParts(cfg, collect_c, learn_c, ts, (ts, tr, last_v, k), compile_collect, compile_learn)


def measure_parts(env: PursuitEnv, batch: int, minibatches: int, repeats: int = 3,
                  precision: str | None = None, obs_features: bool = True,
                  compute_dtype: str = "float32", epochs: int = 4) -> dict:
    """One PPO iteration split in two, each compiled and timed alone: the rollout
    (policy and env, `collect`) and the update (GAE and `epochs` epochs of gradient steps,
    `learn`) on that rollout's data; `precision` as in `compile_parts`."""
    parts = compile_parts(env, batch, minibatches, precision, epochs=epochs, obs_features=obs_features,
                          compute_dtype=compute_dtype)
    cfg, compile_collect, compile_learn = parts.cfg, parts.compile_collect_s, parts.compile_learn_s
    collect_s = _best_s(lambda t: parts.collect(t)[1].reward, (parts.ts,), repeats)
    learn_s = _best_s(parts.learn, parts.learn_args, repeats)
    steps = cfg.env_steps_per_update
    return {"batch": batch, "minibatches": minibatches, "precision": precision or "default",
            "obs_features": obs_features, "compute_dtype": compute_dtype, "epochs": epochs, "env_steps": steps,
            "compile_collect_s": compile_collect, "compile_learn_s": compile_learn,
            "collect_s": collect_s, "learn_s": learn_s,
            "collect_env_steps_per_s": steps / collect_s, "learn_env_steps_per_s": steps / learn_s,
            "iteration_env_steps_per_s": steps / (collect_s + learn_s)}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    gpu = jax.devices()[0].platform != "cpu"
    p.add_argument("--batches", default="4096,16384,65536" if gpu else "256,512")
    p.add_argument("--repeats", type=int, default=3, help="timed iterations")
    p.add_argument("--updates", type=int, default=5)
    p.add_argument("--minibatches", type=int, default=4)
    p.add_argument("--physics", default="mjx", choices=["mjx", "pass_through"])
    p.add_argument("--physics-variant", default="scene", choices=sorted(PHYSICS_VARIANTS),
                   help="EnvConfig.physics_variant of the env trained on")
    p.add_argument("--mjx-substep", default="auto", choices=("auto", "step", "rounds", "fused"),
                   help="EnvConfig.mjx_substep of the env trained on")
    p.add_argument("--mjx-impl", default="jax", choices=("jax", "warp"),
                   help="EnvConfig.mjx_impl of the env trained on (warp: its pool of contacts sized per batch)")
    p.add_argument("--switches", default="", metavar="ENDINGS",
                   help="Physics switches of the env trained on, as bench_env.py's --physics endings "
                        "(e.g. _all_rows or _all_rows_parts16)")
    p.add_argument("--parts", default=None, metavar="P1,P2",
                   help="instead: time rollout and update apart under these variants, each "
                        "'+'-joined tokens (default; bfloat16, tensorfloat32, float32: matmul precision; "
                        "raw: no obs features; bf16act: bfloat16 networks; epochsN)")
    p.add_argument("--compute-dtype", default="float32", choices=sorted(mappo.COMPUTE_DTYPES),
                   help="PPOConfig.compute_dtype of the timed training")
    p.add_argument("--out", default="outputs/bench_train.json")
    args = p.parse_args()
    named = bench_env.physics_name("mjx" + args.switches)
    if named is None or named[0]["physics"] != "mjx":
        p.error(f"--switches: unknown endings {args.switches!r} (any of {', '.join(bench_env.SWITCHES)}, "
                "and _rounds or _fused, which --mjx-substep other than auto overrides)")
    switches = named[1]
    substep = named[0].get("mjx_substep", "auto") if args.mjx_substep == "auto" else args.mjx_substep

    def env_for(batch: int) -> PursuitEnv:
        warp = {"warp_envs": batch} if args.mjx_impl == "warp" else {}
        return bench_env.named_env("mjx" + args.switches, physics=args.physics, physics_variant=args.physics_variant,
                                   mjx_substep=substep, mjx_impl=args.mjx_impl, **warp)

    env = env_for(max(int(x) for x in args.batches.split(",")))
    if args.parts:
        rows = []
        for b in [int(x) for x in args.batches.split(",")]:
            for variant in args.parts.split(","):
                try:
                    kw = parse_part_variant(variant)
                except ValueError as e:
                    p.error(str(e))
                try:
                    row = measure_parts(env, b, args.minibatches, **kw)
                except jax.errors.JaxRuntimeError as e:
                    row = {"batch": b, "variant": variant, "error": str(e)[:300]}
                row["variant"] = variant
                rows.append(row)
                print(json.dumps(row), flush=True)
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"device": jax.devices()[0].device_kind, "rows": rows}, indent=2))
        print(f"{'batch':>8} {'variant':>14} {'rollout/s':>14} {'update/s':>14} {'iteration/s':>14}")
        for r in rows:
            if "error" not in r:
                print(f"{r['batch']:>8} {r['variant']:>14} {r['collect_env_steps_per_s']:>14,.0f} "
                      f"{r['learn_env_steps_per_s']:>14,.0f} {r['iteration_env_steps_per_s']:>14,.0f}")
        return
    rows = []
    for b in [int(x) for x in args.batches.split(",")]:
        try:
            row = measure(env_for(b) if args.mjx_impl == "warp" else env, b, args.repeats, args.updates,
                          args.minibatches, args.compute_dtype)
        except jax.errors.JaxRuntimeError as e:  # out of memory at large batches
            row = {"batch": b, "error": str(e)[:300]}
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = {"device": jax.devices()[0].device_kind, "platform": jax.devices()[0].platform,
           "jax": jax.__version__, "physics": args.physics, "physics_variant": args.physics_variant,
           "mjx_substep": substep, "mjx_impl": args.mjx_impl, "switches": switches, "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(f"{'batch':>8} {'compile s':>10} {'env-steps/s':>14}  ({out['device']}, {args.physics})")
    for r in rows:
        if "error" not in r:
            print(f"{r['batch']:>8} {r['compile_s']:>10.1f} {r['env_steps_per_s_best']:>14,.0f}")


if __name__ == "__main__":
    main()
