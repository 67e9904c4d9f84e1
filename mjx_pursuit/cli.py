"""`mjx-pursuit`: eval, train and render from the command line.

Only argument parsing lives here; each command calls a function of `mjx_pursuit.runs`.
Bad arguments and bad inputs (a broken scene, a missing checkpoint, an output directory
that holds another run) print one clear line and exit with code 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys


def _quiet_imports():
    # MJX tries to import its optional warp backend and logs when it is missing.
    logging.getLogger("absl").setLevel(logging.ERROR)
    for name in ("mujoco.mjx", "mujoco.mjx._src.io", "mujoco.mjx.warp"):
        logging.getLogger(name).setLevel(logging.ERROR)


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mjx-pursuit", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    e = sub.add_parser("eval", help="evaluate APF, random pursuers or a trained checkpoint; prints JSON")
    src = e.add_mutually_exclusive_group(required=True)
    src.add_argument("--method", choices=["apf", "random", "chase"],
                     help="chase: straight at the evader, blind to obstacles (a yardstick)")
    src.add_argument("--checkpoint", metavar="DIR", help="a `train --out` directory")
    e.add_argument("--episodes", type=_positive, default=1000)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--scene", metavar="PATH", help="MJCF scene (default: models/pursuit.xml)")

    t = sub.add_parser("train", help="train mappo, apf_mappo, bctd_mappo, qmix or maddpg")
    t.add_argument("--method", choices=["mappo", "apf_mappo", "bctd_mappo", "qmix", "maddpg"], default="bctd_mappo")
    t.add_argument("--preset", choices=["smoke", "default", "paper"], default="default")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--seeds", type=_positive, default=1,
                   help="train seeds S..S+K-1 together in one compiled (vmapped) program")
    t.add_argument("--devices", type=_positive, default=1,
                   help="shard the env batch over this many devices (data parallel)")
    t.add_argument("--distributed", action="store_true",
                   help="call jax.distributed.initialize() first, for a run spanning several hosts")
    t.add_argument("--out", required=True, metavar="DIR")
    t.add_argument("--scene", metavar="PATH")
    t.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    t.add_argument("--total-env-steps", type=_positive, help="override the preset's MAPPO env-step budget")
    t.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a learning field of the preset, e.g. ppo.compute_dtype=float32 or "
                        "ppo.actor_lr=3e-4 (repeatable; the task, env.*, is frozen)")
    t.add_argument("--no-progress", action="store_true")
    _cache_flags(t)

    tb = sub.add_parser("table2", help="train and evaluate every method of the paper's Table 2")
    tb.add_argument("--preset", choices=["smoke", "default", "paper"], default="default")
    tb.add_argument("--seeds", type=_positive, default=3)
    tb.add_argument("--seed", type=int, default=0)
    tb.add_argument("--out", required=True, metavar="DIR")
    tb.add_argument("--total-env-steps", type=_positive, help="override the preset's env-step budget per method")
    tb.add_argument("--no-progress", action="store_true")
    _cache_flags(tb)

    r = sub.add_parser("render", help="render rollouts to mp4 and a trajectory figure")
    src = r.add_mutually_exclusive_group(required=True)
    src.add_argument("--method", choices=["apf", "random"])
    src.add_argument("--checkpoint", metavar="DIR", action="append",
                     help="a `train --out` directory; repeat it to compare policies side by side")
    r.add_argument("--with-apf", action="store_true", help="also render APF beside the checkpoints")
    r.add_argument("--episodes", type=_positive, default=1)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--scene", metavar="PATH")
    r.add_argument("--out", required=True, metavar="DIR")
    return p


DEFAULT_COMPILE_CACHE = "~/.cache/mjx_pursuit/xla"


def _cache_flags(p):
    p.add_argument("--compile-cache", metavar="DIR", default=None,
                   help="JAX's persistent compilation cache: a second run of the same config loads "
                        f"its programs instead of compiling them (default on a GPU: {DEFAULT_COMPILE_CACHE}; "
                        "off on the CPU, where XLA warns about reloading CPU programs, unless DIR is given)")
    p.add_argument("--no-compile-cache", action="store_true", help="compile everything afresh")


def _use_compile_cache(args):
    import jax

    if args.no_compile_cache or (args.compile_cache is None and jax.default_backend() == "cpu"):
        return
    from mjx_pursuit.runs.train import enable_compile_cache

    enable_compile_cache(args.compile_cache or DEFAULT_COMPILE_CACHE)


def _env(scene, base=None):
    from mjx_pursuit.env.config import EnvConfig
    from mjx_pursuit.env.pursuit import PursuitEnv

    cfg = base or EnvConfig()
    return PursuitEnv(cfg.replace(scene=scene) if scene else cfg)


def cmd_eval(args) -> dict:
    from mjx_pursuit.runs import evaluate as ev
    from mjx_pursuit.runs.policies import load_policy

    if args.checkpoint:
        env, policy, _ = load_policy(args.checkpoint, scene=args.scene)
    else:
        env = _env(args.scene)
        policy = {"apf": ev.apf_policy, "random": ev.random_policy, "chase": ev.chase_policy}[args.method](env)
    out = ev.evaluate(env, policy, episodes=args.episodes, seed=args.seed)
    out = {"method": args.method or "checkpoint", "scene": env.layout.path, **out}
    print(json.dumps(out))
    return out


def cmd_train(args) -> dict:
    import dataclasses

    from mjx_pursuit.runs.overrides import apply_overrides
    from mjx_pursuit.runs.train import PRESETS, train

    if args.distributed:
        import jax

        jax.distributed.initialize()  # reads the cluster from the environment (SLURM, etc.)
    _use_compile_cache(args)
    cfg = dataclasses.replace(PRESETS[args.preset], method=args.method, seed=args.seed, seeds=args.seeds,
                              devices=args.devices)
    if args.scene:
        cfg = dataclasses.replace(cfg, env=cfg.env.replace(scene=args.scene))
    if args.total_env_steps:
        cfg = dataclasses.replace(cfg, total_env_steps=args.total_env_steps)
    try:
        cfg = apply_overrides(cfg, args.set)
    except ValueError as err:
        raise ValueError(f"--set: {err}") from err
    summary = train(cfg, args.out, resume=args.resume, progress=not args.no_progress)
    print(json.dumps(summary))
    return summary


def cmd_table2(args) -> dict:
    from mjx_pursuit.runs.table2 import run_table2, to_markdown

    _use_compile_cache(args)
    doc = run_table2(args.preset, args.seeds, args.out, seed=args.seed, total_env_steps=args.total_env_steps,
                     progress=not args.no_progress)
    print(to_markdown(doc))
    return doc


def cmd_render(args) -> dict:
    from mjx_pursuit.runs import evaluate as ev
    from mjx_pursuit.runs.policies import load_policy
    from mjx_pursuit.runs.render import render_command

    policies = {}
    if args.checkpoint:
        env = None
        for d in args.checkpoint:
            env_d, pol, cfg = load_policy(d, scene=args.scene)
            env = env or env_d
            policies[cfg["method"] if cfg["method"] not in policies else d] = pol
        if args.with_apf:
            policies = {"apf": ev.apf_policy(env), **policies}
    else:
        env = _env(args.scene)
        policies[args.method] = ev.apf_policy(env) if args.method == "apf" else ev.random_policy(env)
    paths = render_command(env, policies, episodes=args.episodes, seed=args.seed, out_dir=args.out)
    print(json.dumps({"written": [str(p) for p in paths]} if isinstance(paths, list) else paths, default=str))
    return paths


def main(argv: list[str] | None = None) -> int:
    _quiet_imports()
    args = build_parser().parse_args(argv)
    from mjx_pursuit.runs.checkpoint import CheckpointError
    from mjx_pursuit.scene.layout import SceneError

    try:
        {"eval": cmd_eval, "train": cmd_train, "table2": cmd_table2, "render": cmd_render}[args.command](args)
    except (SceneError, CheckpointError, FileExistsError, FileNotFoundError, ValueError) as e:
        print(f"mjx-pursuit {args.command}: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
