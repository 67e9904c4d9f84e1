"""`mjx-pursuit`: eval, train, table2, study, render and view from the command line.

Only argument parsing lives here; each command calls a function of `mjx_pursuit.runs`.
Every bad argument or input (a broken scene, a missing or damaged checkpoint, a run of
another task version, an output path that is a file or holds another run, a request this
machine's memory cannot hold) and every failure of the OS or the device (a read-only or
full disk, XLA out of memory) prints one line naming the problem and exits with code 2;
Ctrl-C prints one line and exits with 130.
"""

from __future__ import annotations

import argparse
import errno
import logging
import os
import sys
import types
import warnings
from pathlib import Path

from mjx_pursuit.catalog import DEFAULT_METHOD, METHODS, NETWORKS, PRESETS, PRETRAINING, RULES
from mjx_pursuit.checks import SEED_LIMIT, parse_count_ranges
from mjx_pursuit.checks import OneLineParser as _Parser  # bad arguments are one line

COUNT_LIMIT = 2**31 - 1  # episodes, seeds and devices become int32 array sizes or keys


def _quiet():
    """Keep library chatter off stderr, so that a command's errors are its own one line."""
    # XLA's C++ logging (e.g. a warning per program loaded from the compilation cache);
    # read when jaxlib loads, so set before JAX is imported. An explicit setting wins.
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    # MJX logs when its optional warp backend is missing; orbax logs each failed restore,
    # which the command reports itself.
    logging.getLogger("absl").setLevel(logging.CRITICAL)
    # The same failed restore can leave TensorStore tasks whose exceptions asyncio logs
    # ("Task exception was never retrieved") when they are collected, at a time that varies.
    logging.getLogger("asyncio").setLevel(logging.CRITICAL)
    for name in ("mujoco.mjx", "mujoco.mjx._src.io", "mujoco.mjx.warp"):
        logging.getLogger(name).setLevel(logging.ERROR)
    # A save or restore that failed inside orbax can leave coroutines that were never
    # awaited; Python warns of each when it is collected.
    warnings.filterwarnings("ignore", message=r"coroutine .* was never awaited", category=RuntimeWarning)
    default_hook = sys.unraisablehook

    def hook(unraisable):
        # A failed orbax restore leaves TensorStore reads whose callbacks fire after their
        # event loop closed, and coroutines never awaited: noise after the real error.
        closed_loop = unraisable.exc_type is RuntimeError and "Event loop is closed" in str(unraisable.exc_value)
        if not (closed_loop or isinstance(unraisable.object, types.CoroutineType)):
            default_hook(unraisable)

    sys.unraisablehook = hook


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each option's default, except where there is none to show."""

    def _get_help_string(self, action):
        if action.default is None or action.default is False or action.default == [] or \
                action.default is argparse.SUPPRESS:
            return action.help
        return super()._get_help_string(action)


def _count(text: str, limit: int = COUNT_LIMIT) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if not 1 <= v <= limit:
        raise argparse.ArgumentTypeError(f"expected a positive integer up to {limit}, got {v}")
    return v


def _steps(text: str) -> int:
    try:
        return _count(str(int(float(text))) if "e" in text.lower() else text, limit=10**15)
    except (ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= v < SEED_LIMIT:
        raise argparse.ArgumentTypeError(f"seeds lie in [0, {SEED_LIMIT - 1}], got {v}")
    return v


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return v


def _step(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a checkpoint step (an integer), got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"checkpoint steps are 0 or more, got {v}")
    return v


def build_parser() -> argparse.ArgumentParser:
    methods = ", ".join(METHODS)
    p = _Parser(prog="mjx-pursuit", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    def command(name, help):
        return sub.add_parser(name, help=help.replace("%", "%%"), description=help, formatter_class=_Help)

    e = command("eval", "evaluate APF, random or chase pursuers or a trained checkpoint; prints JSON")
    src = e.add_mutually_exclusive_group(required=True)
    src.add_argument("--method", choices=list(RULES),
                     help="a scripted policy: the APF expert, uniform random actions, or chase (straight "
                          "at the evader, blind to obstacles; a yardstick)")
    src.add_argument("--checkpoint", metavar="DIR", help="a `train --out` directory (or one seed_<s>/ of it)")
    e.add_argument("--step", type=_step, metavar="N",
                   help="the checkpoint step to evaluate (default: the newest that restores; an older one "
                        "is named on stderr)")
    e.add_argument("--episodes", type=_count, default=1000, help="evaluation episodes")
    e.add_argument("--seed", type=_seed, default=0, help="seed of the evaluation episodes")
    e.add_argument("--scene", metavar="PATH",
                   help="MJCF scene (default: the run's own copy for --checkpoint, else the packaged default scene)")
    _cache_flags(e)

    t = command("train", f"train a method ({methods}) into a run directory")
    t.add_argument("--method", choices=list(METHODS), default=DEFAULT_METHOD,
                   help="the learner and its pretraining: " + "; ".join(
                       f"{name}: {m.label}" for name, m in METHODS.items()))
    t.add_argument("--pretrain", choices=PRETRAINING,
                   help="override the method's pretraining (default: the method's own)")
    t.add_argument("--network", choices=NETWORKS,
                   help="the actor and critic, for a learner that chooses: entity (one policy for any number of "
                        "pursuers, evaders and obstacles) or mlp (the paper's fixed-size networks); default: "
                        "entity from scratch, mlp after pretraining, where each learned better")
    t.add_argument("--preset", choices=list(PRESETS), default="default",
                   help="smoke: seconds on a CPU; default: CPU runs of hours; paper: one GPU")
    t.add_argument("--out", required=True, metavar="DIR",
                   help="the run directory: new or empty, or a run to continue with --resume")
    t.add_argument("--seed", type=_seed, default=0, help="the first seed")
    t.add_argument("--seeds", type=_count, default=1,
                   help="train S seeds, --seed and the S - 1 after it, together in one compiled (vmapped) program")
    t.add_argument("--devices", type=_count, default=1,
                   help="shard the env batch over this many devices (data parallel)")
    t.add_argument("--distributed", action="store_true",
                   help="call jax.distributed.initialize() first, for a run spanning several hosts")
    t.add_argument("--scene", metavar="PATH",
                   help="MJCF scene (default: the packaged default scene); the run keeps a copy as DIR/scene.xml")
    t.add_argument("--scene-family", metavar="N,M,K", type=_family,
                   help="train on a scene family: each episode plays lo-hi pursuers, obstacles and evaders "
                        "(e.g. 2-5,0-6,1-2), drawn per episode in one compiled program; the scene is --scene "
                        "or a builder scene of the largest counts")
    t.add_argument("--sense", metavar="P,O,E", type=_sense,
                   help="what a pursuer observes: its P nearest other pursuers, O nearest obstacles and E "
                        "nearest uncaptured evaders, each a count or 'all' (e.g. 8,8,2 for a swarm, whose "
                        "observation then stays the same size whatever N); default: all of each")
    t.add_argument("--init-from", metavar="RUN",
                   help="start the learner (no pretraining) from the actor, critic and value normalisation of "
                        "RUN's newest checkpoint (entity networks): fine-tune a policy on another scene, e.g. a "
                        "swarm from a smaller one")
    t.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its newest checkpoint (same config and scene)")
    t.add_argument("--total-env-steps", type=_steps, metavar="N", help="override the preset's env-step budget")
    t.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a learning field of the preset, e.g. ppo.compute_dtype=float32 or "
                        "ppo.actor_lr=3e-4 (repeatable; the task, env.*, is frozen)")
    t.add_argument("--no-progress", action="store_true", help="print no phase lines and no progress bar")
    _cache_flags(t)

    tb = command("table2", "train and evaluate every method of the paper's Table 2")
    tb.add_argument("--preset", choices=list(PRESETS), default="default",
                    help="smoke: seconds on a CPU; default: CPU runs of hours; paper: one GPU")
    tb.add_argument("--seeds", type=_count, default=3, help="seeds per method")
    tb.add_argument("--seed", type=_seed, default=0, help="the first seed")
    tb.add_argument("--out", required=True, metavar="DIR", help="a new or empty directory")
    tb.add_argument("--total-env-steps", type=_steps, metavar="N",
                    help="override the preset's env-step budget per method")
    tb.add_argument("--methods", metavar="M,M,...",
                    help="the rows to run, in this order (default: every row: chase, apf and each method)")
    tb.add_argument("--network", choices=NETWORKS, default="mlp",
                    help="the MAPPO rows' networks (default: mlp, the paper's)")
    tb.add_argument("--no-progress", action="store_true", help="print no phase lines and no progress bars")
    _cache_flags(tb)

    st = command("study", "train several configs (arms) over the same seeds and compare them: IQM with 95 % "
                          "bootstrap intervals of env steps to success thresholds and of success at the budget")
    st.add_argument("--arm", action="append", default=[], metavar="NAME=METHOD[,FIELD=VALUE...]",
                    help="an arm: its name (a folder of --out), its method and overrides of learning fields, e.g. "
                         "scratch=mappo or slow=mappo,ppo.actor_lr=1e-4 (repeatable)")
    st.add_argument("--preset", choices=list(PRESETS), default="default",
                    help="smoke: seconds on a CPU; default: CPU runs of hours; paper: one GPU")
    st.add_argument("--seeds", type=_count, default=5, help="seeds per arm, trained together in one program")
    st.add_argument("--seed", type=_seed, default=0, help="the first seed")
    st.add_argument("--total-env-steps", type=_steps, metavar="N", help="override the preset's env-step budget")
    st.add_argument("--network", choices=NETWORKS, help="the networks of every arm whose learner chooses")
    st.add_argument("--scene", metavar="PATH", help="MJCF scene of every arm (default: the packaged default scene)")
    st.add_argument("--title", default="", help="a line above the study's table")
    st.add_argument("--out", required=True, metavar="DIR",
                    help="where each arm's run directory and study.json, study.md, curves.png go; an arm already "
                         "trained there is read, not trained again")
    st.add_argument("--no-progress", action="store_true", help="print no phase lines and no progress bars")
    _cache_flags(st)

    r = command("render", "render rollouts to mp4 and a trajectory figure")
    src = r.add_mutually_exclusive_group(required=True)
    src.add_argument("--method", choices=list(RULES), help="a scripted policy")
    src.add_argument("--checkpoint", metavar="DIR", action="append",
                     help="a `train --out` directory; repeat it to compare policies side by side")
    r.add_argument("--with-apf", action="store_true",
                   help="also render APF beside the checkpoints (or beside --method random)")
    r.add_argument("--step", type=_step, metavar="N",
                   help="the checkpoint step of every --checkpoint (default: the newest that restores)")
    r.add_argument("--episodes", type=_count, default=1, help="episodes to render, each its own files")
    r.add_argument("--seed", type=_seed, default=0, help="seed of the evaluation episodes rendered")
    r.add_argument("--scene", metavar="PATH",
                   help="MJCF scene (default: the run's own copy for --checkpoint, else the packaged default scene)")
    r.add_argument("--out", required=True, metavar="DIR", help="where the videos, figures and render.json go")
    _cache_flags(r)

    v = command("view", "play a policy live in MuJoCo's interactive viewer (needs a display)")
    src = v.add_mutually_exclusive_group(required=True)
    src.add_argument("--method", choices=list(RULES), help="a scripted policy")
    src.add_argument("--checkpoint", metavar="DIR", help="a `train --out` directory (or one seed_<s>/ of it)")
    v.add_argument("--step", type=_step, metavar="N",
                   help="the checkpoint step to play (default: the newest that restores)")
    v.add_argument("--scene", metavar="PATH",
                   help="MJCF scene (default: the run's own copy for --checkpoint, else the packaged default scene)")
    v.add_argument("--seed", type=_seed, default=0,
                   help="episode k starts where episode k of `eval` and `render` with this seed starts")
    v.add_argument("--speed", type=_positive, default=1.0, help="playback speed, times real time")
    v.add_argument("--seconds", type=_positive, metavar="S",
                   help="close after S seconds (default: when the window is closed)")
    _cache_flags(v)
    return p


def _cache_flags(p):
    p.add_argument("--compile-cache", metavar="DIR",
                   default=os.environ.get("MJX_PURSUIT_COMPILE_CACHE", "~/.cache/mjx_pursuit/xla"),
                   help="JAX's persistent compilation cache: a later run of the same programs loads them "
                        "instead of compiling (on a CPU, in a subdirectory per CPU model and JAX version; "
                        "the default can be set in $MJX_PURSUIT_COMPILE_CACHE)")
    p.add_argument("--no-compile-cache", action="store_true", help="compile everything afresh")


def _use_compile_cache(args):
    if args.no_compile_cache:
        return
    from mjx_pursuit.runs.compile_cache import enable_compile_cache

    enable_compile_cache(args.compile_cache)


def _family(text: str) -> tuple[tuple[int, int], ...]:
    try:
        return parse_count_ranges(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _sense(text: str) -> tuple[int | None, int | None, int | None]:
    """'8,8,2' -> (8, 8, 2): nearest pursuers, obstacles, evaders observed; 'all' is None."""
    parts = text.split(",")
    try:
        got = tuple(None if p.strip() == "all" else int(p) for p in parts)
    except ValueError:
        got = ()
    if len(got) != 3 or any(v is not None and v < 0 for v in got):
        raise argparse.ArgumentTypeError(
            f"expected three counts P,O,E such as 8,8,2 (pursuers, obstacles, evaders; 'all' for every one), "
            f"got {text!r}")
    return got


def _env(scene):
    from mjx_pursuit.env.config import EnvConfig
    from mjx_pursuit.env.pursuit import PursuitEnv
    from mjx_pursuit.runs.rundir import scene_file

    return PursuitEnv(EnvConfig(scene=str(scene_file(scene))) if scene else EnvConfig())


def _load(args, run_dir):
    """The LoadedPolicy of one --checkpoint, saying on stderr when it is not the newest step."""
    from mjx_pursuit.runs.policies import load_policy
    from mjx_pursuit.runs.rundir import scene_file

    got = load_policy(run_dir, scene=str(scene_file(args.scene)) if args.scene else None, step=args.step)
    if got.note:
        print(f"mjx-pursuit {args.command}: {got.note}", file=sys.stderr)
    return got


def cmd_eval(args) -> dict:
    from mjx_pursuit.runs import evaluate as ev
    from mjx_pursuit.runs.records import to_json

    if args.step is not None and not args.checkpoint:
        raise ValueError("--step picks a checkpoint step; it needs --checkpoint")
    _use_compile_cache(args)
    source = {}
    if args.checkpoint:
        got = _load(args, args.checkpoint)
        env, policy = got.env, got.policy
        source = {"checkpoint": str(Path(args.checkpoint).resolve()), "step": got.step}
    else:
        env = _env(args.scene)
        policy = ev.RULES[args.method](env)
    out = ev.evaluate(env, policy, episodes=args.episodes, seed=args.seed)
    out = {"method": args.method or "checkpoint", **source, "scene": env.layout.path, **out}
    print(to_json(out))
    return out


def cmd_train(args) -> dict:
    import tempfile

    # A builder scene for --scene-family lives here until the run has copied it.
    with tempfile.TemporaryDirectory(prefix="mjx_pursuit_scene_") as scratch:
        return _train(args, Path(scratch))


def _train(args, scratch: Path) -> dict:
    from mjx_pursuit.runs.config import PRESETS
    from mjx_pursuit.runs.loop import train
    from mjx_pursuit.runs.overrides import apply_overrides
    from mjx_pursuit.runs.records import to_json

    cfg = PRESETS[args.preset].with_method(args.method)
    if args.pretrain:
        cfg = cfg.replace(pretrain=args.pretrain)
    if args.network:
        cfg = cfg.with_network(args.network)
    cfg = cfg.replace(seed=args.seed, seeds=args.seeds, devices=args.devices)
    if args.scene:
        cfg = cfg.replace(env=cfg.env.replace(scene=args.scene))
    if args.scene_family:
        cfg = cfg.replace(env=cfg.env.as_family(args.scene_family, scratch))
    if args.init_from:
        cfg = cfg.starting_from(Path(args.init_from).resolve())
    if args.sense:
        p, o, e = args.sense
        cfg = cfg.replace(env=cfg.env.replace(observed_pursuers=p, observed_obstacles=o, observed_evaders=e))
    if args.total_env_steps:
        cfg = cfg.replace(total_env_steps=args.total_env_steps)
    try:
        cfg = apply_overrides(cfg, args.set)
    except ValueError as err:
        raise ValueError(f"--set: {err}") from err
    if args.distributed:
        import jax

        jax.distributed.initialize()  # reads the cluster from the environment (SLURM, etc.)
    _use_compile_cache(args)
    summary = train(cfg, args.out, resume=args.resume, progress=not args.no_progress)
    print(to_json(summary))
    return summary


def cmd_table2(args) -> dict:
    from mjx_pursuit.runs.table2 import run_table2, to_markdown

    _use_compile_cache(args)
    kw = {"methods": [m.strip() for m in args.methods.split(",") if m.strip()]} if args.methods else {}
    doc = run_table2(args.preset, args.seeds, args.out, seed=args.seed, total_env_steps=args.total_env_steps,
                     network=args.network, progress=not args.no_progress, **kw)
    print(to_markdown(doc))
    return doc


def _arm(text: str) -> tuple[str, str, list[str]]:
    """'NAME=METHOD,FIELD=VALUE,...' -> (NAME, METHOD, [overrides])."""
    name, sep, rest = text.partition("=")
    method, *overrides = rest.split(",")
    if not sep or not name or method not in METHODS:
        raise ValueError(f"--arm {text!r}: expected NAME=METHOD[,FIELD=VALUE...] with METHOD one of "
                         f"{', '.join(METHODS)}")
    return name, method, [o for o in overrides if o.strip()]


def cmd_study(args) -> dict:
    from mjx_pursuit.runs.config import PRESETS
    from mjx_pursuit.runs.overrides import apply_overrides
    from mjx_pursuit.runs.study import run_study

    if not args.arm:
        raise ValueError("study: give one --arm or more")
    base = PRESETS[args.preset]
    if args.total_env_steps:
        base = base.replace(total_env_steps=args.total_env_steps)
    if args.scene:
        base = base.replace(env=base.env.replace(scene=args.scene))
    arms = {}
    for text in args.arm:
        name, method, overrides = _arm(text)
        if name in arms:
            raise ValueError(f"--arm {name}: two arms of that name")
        cfg = base.with_method(method)
        if args.network and args.network in cfg.learner.networks:
            cfg = cfg.with_network(args.network)
        try:
            arms[name] = apply_overrides(cfg, overrides)
        except ValueError as err:
            raise ValueError(f"--arm {name}: {err}") from err
    _use_compile_cache(args)
    doc = run_study(arms, args.out, seeds=args.seeds, seed=args.seed, progress=not args.no_progress,
                    title=args.title)
    from mjx_pursuit.runs.study import to_markdown

    print(to_markdown(doc))
    return doc


def cmd_render(args) -> dict:
    from mjx_pursuit.render.job import render_command
    from mjx_pursuit.runs import evaluate as ev
    from mjx_pursuit.runs.records import to_json
    from mjx_pursuit.runs.rundir import check_out

    if args.method == "apf" and args.with_apf:
        raise ValueError("--with-apf renders APF beside --checkpoint policies or --method random; "
                         "--method apf renders APF already")
    if args.step is not None and not args.checkpoint:
        raise ValueError("--step picks a checkpoint step; it needs --checkpoint")
    check_out(Path(args.out), empty=False)
    _use_compile_cache(args)
    policies, sources = {}, {}
    if args.checkpoint:
        env = None
        for d in args.checkpoint:
            got = _load(args, d)
            env = env or got.env
            name = got.method if got.method not in policies else d
            policies[name] = got.policy
            sources[name] = {"checkpoint": str(Path(d).resolve()), "step": got.step}
    else:
        env = _env(args.scene)
        policies[args.method] = ev.RULES[args.method](env)
    if args.with_apf:
        policies = {"apf": ev.apf_policy(env), **policies}
    paths = render_command(env, policies, episodes=args.episodes, seed=args.seed, out_dir=args.out,
                           sources=sources)
    print(to_json({"written": list(paths.values()), "sources": sources}))
    return paths


def cmd_view(args) -> dict:
    from mjx_pursuit.render.viewer import ViewerError, display_problem, view
    from mjx_pursuit.runs import evaluate as ev
    from mjx_pursuit.runs.records import to_json

    if problem := display_problem():  # said before anything is loaded or compiled
        raise ViewerError(problem)
    if args.step is not None and not args.checkpoint:
        raise ValueError("--step picks a checkpoint step; it needs --checkpoint")
    _use_compile_cache(args)
    if args.checkpoint:
        got = _load(args, args.checkpoint)
        env, policy = got.env, got.policy
    else:
        env = _env(args.scene)
        policy = ev.RULES[args.method](env)
    out = view(env, policy, seed=args.seed, seconds=args.seconds, speed=args.speed,
               log=lambda line: print(line, file=sys.stderr))
    print(to_json(out))
    return out


def _os_error_text(e: OSError) -> str:
    """An OSError in words: the path and the system's reason (with its errno name), or the
    message of one raised here with its own words."""
    if e.strerror is None or e.filename is None:
        return e.strerror or str(e)
    name = errno.errorcode.get(e.errno)
    where = f"{e.filename}" + (f" -> {e.filename2}" if e.filename2 else "")
    return f"{where}: {e.strerror}" + (f" ({name})" if name else "")


def _error(args, e: BaseException, text: str) -> int:
    """Print the one line of a failed command: its error and the error's notes (what was
    kept and how to go on, not JAX's note on the frames it hid from a traced error); exit
    code 2."""
    notes = [n for n in getattr(e, "__notes__", ()) if "JAX has removed its internal frames" not in n]
    text = "; ".join([text, *notes])
    print(f"mjx-pursuit {args.command}: error: {' '.join(text.split())}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    _quiet()
    args = build_parser().parse_args(argv)
    from mjx_pursuit.render.viewer import ViewerError
    from mjx_pursuit.runs import resources
    from mjx_pursuit.runs.checkpoint import CheckpointError
    from mjx_pursuit.scene.layout import SceneError

    commands = {"eval": cmd_eval, "train": cmd_train, "table2": cmd_table2, "study": cmd_study, "render": cmd_render,
                "view": cmd_view}
    try:
        commands[args.command](args)
    except (SceneError, CheckpointError, ValueError, ViewerError) as e:
        return _error(args, e, str(e))
    except OSError as e:  # a read-only or full file system, a missing file, no permission
        return _error(args, e, _os_error_text(e))
    except Exception as e:
        if not resources.out_of_memory(e):
            raise
        return _error(args, e, str(resources.out_of_memory_error(e, args.command)))
    except KeyboardInterrupt:
        hint = {"train": f"; the run in {args.out} keeps its last complete checkpoint: continue it with the same "
                         "command and --resume",
                "study": f"; the arms in {args.out} keep what they trained: the same command goes on from there"}
        hint = hint.get(args.command, "")
        print(f"\nmjx-pursuit {args.command}: interrupted{hint}", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
