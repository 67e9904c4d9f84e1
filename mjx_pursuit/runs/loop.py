"""The training run: pretraining (BC / BCTD), the learner's iterations, evaluation,
checkpoints, resume, metrics, summary and curves. A thin Python loop around the compiled
iterations of `runs.trainer`: each iteration runs `updates_per_iteration` learner updates,
then the loop evaluates, logs and checkpoints.

Output directory layout:
  config.json      the resolved TrainConfig (env config included), the task version and
                   the scene's sha256
  scene.xml        a copy of the scene the run trains on (evaluation and rendering use it)
  pretrain.jsonl   per BC/BCTD sweep: bc_loss, bc_accuracy, heldout_accuracy, value_loss
  metrics.jsonl    one line per evaluation (after each iteration of the loop): iteration,
                   env_steps, episodes, wall_s, compile_s (compile time within wall_s so
                   far), success_rate, ...; the first line also the demonstrations' cost
  checkpoints/     orbax checkpoints (the last few iterations)
  summary.json     final evaluation and the episodes to converge
  curves.png       the curves of both files above
"""

from __future__ import annotations

import contextlib
import json
import shutil
import sys
import time
from pathlib import Path

import jax

from mjx_pursuit.runs import checkpoint, records, resources, rundir
from mjx_pursuit.runs.config import TrainConfig
from mjx_pursuit.runs.curves import plot_curves
from mjx_pursuit.runs.evaluate import FINAL_EVAL_OFFSET
from mjx_pursuit.runs.records import read_jsonl, to_json, write_jsonl
from mjx_pursuit.runs.trainer import check_devices, get_trainer


def config_differences(a: dict, b: dict, prefix: str = "") -> list[tuple[str, object, object]]:
    """The dotted fields where two config dicts (`TrainConfig.to_dict`) differ, with both values."""
    out = []
    for k in sorted(set(a) | set(b)):
        x, y = a.get(k), b.get(k)
        if isinstance(x, dict) and isinstance(y, dict):
            out += config_differences(x, y, f"{prefix}{k}.")
        elif x != y:
            out.append((f"{prefix}{k}", x, y))
    return out


def check_out_dir(cfg: TrainConfig, out: Path, resume: bool) -> Path:
    """Check, writing nothing, that `out` can take this run: new or empty, or for --resume
    a run of this task version with the same config and the same scene (by content).
    Returns the scene file the run trains on."""
    scene = rundir.scene_file(cfg.env.scene)
    config_path = out / "config.json"
    if not resume:
        try:
            rundir.check_out(out)
        except FileExistsError as err:
            raise FileExistsError(f"{err}; or pass --resume to continue the run there") from None
        return scene
    rundir.check_out(out, empty=False)
    if not config_path.exists():
        raise FileNotFoundError(f"--resume: {out} holds no run (no config.json); start it without --resume")
    raw = rundir.read_run_config(out)
    try:  # through from_dict, so fields added since the run started take their defaults
        saved = json.loads(to_json(TrainConfig.from_dict(raw).to_dict()))
    except (ValueError, KeyError, TypeError) as err:
        raise ValueError(f"--resume: {config_path} is not a config this version can read ({err}); "
                         "use another --out") from err
    asked = json.loads(to_json(cfg.to_dict()))
    for d in (saved, asked):
        d.pop("devices", None)  # a run may resume on other devices
        d["env"].pop("scene", None)  # the scene is compared by content below, wherever it lies
    if saved != asked:
        diff = ", ".join(f"{k} (run: {a!r}, asked: {b!r})" for k, a, b in config_differences(saved, asked))
        raise ValueError(f"--resume: the config of the run in {out} differs from the one asked for in {diff}; "
                         "resume with the same --method/--preset/--seed/--scene, ask for the run's "
                         "values with `train --set FIELD=VALUE` (a preset may have changed since the "
                         "run started), or use another --out")
    copy = rundir.run_scene(out, raw)
    if rundir.sha256(scene) != raw["scene_sha256"]:
        raise ValueError(f"--resume: scene {scene} is not the scene the run in {out} trained on (kept as {copy}): "
                         f"{rundir.first_difference(copy, scene)}; resume with --scene {copy}, or train the "
                         "changed scene into another --out (nothing was changed)")
    return scene


def start_out_dir(cfg: TrainConfig, out: Path, scene: Path) -> None:
    """Create `out` with the run's config.json and its copy of the scene."""
    out.mkdir(parents=True, exist_ok=True)
    rundir.write_run_config(out, cfg.to_dict(), scene)


def seed_dirs(cfg: TrainConfig, out: Path) -> list[Path]:
    """Where each seed's metrics, summary and curves go: `out` itself for one seed,
    `out/seed_<s>/` for several (their checkpoints are stacked in `out/checkpoints`)."""
    if cfg.seeds == 1:
        return [out]
    return [out / f"seed_{cfg.seed + i}" for i in range(cfg.seeds)]


def _select(tree, i: int):
    return jax.tree.map(lambda x: x[i], tree)


def _counters(ts, i: int) -> tuple[float, float]:
    """Seed i's env steps and episodes so far (fetched whole: indexing every leaf of the
    TrainState on the device would compile a gather per leaf shape)."""
    steps, episodes = jax.device_get((ts.env_steps, ts.episodes))
    return float(steps[i]), float(episodes[i])


@contextlib.contextmanager
def _phase(on: bool, what: str):
    """Say on stderr that `what` runs, and after how many seconds it is done."""
    if not on:
        yield
        return
    print(f"{what} ...", end="", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    try:
        yield
    except BaseException:
        print(file=sys.stderr, flush=True)  # the error that follows is a line of its own
        raise
    print(f" {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)


def _say(on: bool, text: str) -> None:
    if on:
        print(text, file=sys.stderr, flush=True)


def _pretrain_phase(tr) -> str:
    pre, cfg = tr.pretraining, tr.cfg.pretrain_config
    if pre.run is None:
        return "initialising the networks"
    sizes = f", {cfg.sweeps} sweeps over {cfg.num_envs} x {cfg.rollout_steps} expert steps" if hasattr(
        cfg, "sweeps") else ""
    return f"pretraining: {pre.label}{sizes} (compiled first)"


def _seeds_text(cfg: TrainConfig) -> str:
    """'seed 3', 'seeds 0, 1, 2' or, for more, 'seeds 0-99'."""
    if cfg.seeds > 3:
        return f"seeds {cfg.seed}-{cfg.seed + cfg.seeds - 1}"
    return f"seed{'s' if cfg.seeds > 1 else ''} {', '.join(str(cfg.seed + i) for i in range(cfg.seeds))}"


def train(cfg: TrainConfig, out: str | Path, *, resume: bool = False, progress: bool = True) -> dict:
    """Train `cfg.seeds` seeds together, evaluate and write everything listed in the
    module docstring. Returns the summary dict (with per-seed summaries for several seeds).

    Everything that can be checked is checked before anything is written: the output
    directory (for --resume: the run's task version, config and scene), the scene, the
    devices, and that the run fits this machine's memory (`resources.check_train`, when
    the trainer is built). A resume whose newest checkpoint does not restore is refused
    and changes nothing. A fresh run that fails before its first checkpoint is complete
    (out of memory or disk, a read-only directory) removes what it wrote, so the same
    command can run again; one that fails later keeps its complete checkpoints, and the
    error says that --resume goes on from the last. With `progress`, each phase is a line
    on stderr and the iterations a bar."""
    out = Path(out)
    scene = check_out_dir(cfg, out, resume)
    check_devices(cfg)
    t_start = time.perf_counter()
    # Refuses, before a line is printed, a run that cannot fit this machine's memory (or whose
    # teacher or --init-from run does not load).
    tr = get_trainer(cfg)
    doing = "resuming the run in" if resume else "writing to"
    _say(progress, f"train: {cfg.method}, {_seeds_text(cfg)}, {cfg.iterations} iterations of "
                   f"{cfg.env_steps_per_iteration:,} env steps, {doing} {out}")
    _say(progress, f"building the env ... {time.perf_counter() - t_start:.1f} s")
    ckpt = checkpoint.Checkpointer(out / "checkpoints", keep=cfg.keep_checkpoints)
    restored = None
    if resume:  # read before anything is written: a refused resume changes nothing
        with _phase(progress, "restoring the newest checkpoint"):
            restored = ckpt.restore_latest(tr.template)  # refuses a newest step that does not restore
    created = not out.exists()
    try:
        return _run(cfg, tr, out, scene, ckpt, restored, resume, progress, t_start)
    except Exception as e:
        try:
            steps = ckpt.complete_steps()
        except OSError:  # unreadable: then nothing is removed
            steps = None
        if steps:
            e.add_note(f"the run in {out} keeps its checkpoint step {steps[-1]}: once the cause is fixed, "
                       "continue it with the same command and --resume")
        elif steps is not None and not resume:  # a fresh run with nothing to go on from: leave no trace
            _remove_run(out, created)
            e.add_note(f"nothing of the run was kept in {out}: once the cause is fixed, run the same command again")
        if resources.out_of_memory(e):
            raise resources.out_of_memory_error(e, "train") from e
        raise


def _remove_run(out: Path, created: bool) -> None:
    """Remove what a fresh run wrote in `out`: `out` itself if the run created it, else
    its contents (it was empty when the run started)."""
    if created:
        shutil.rmtree(out, ignore_errors=True)
    elif out.is_dir():
        for child in out.iterdir():
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child, ignore_errors=True)
            else:
                child.unlink(missing_ok=True)


def _run(cfg: TrainConfig, tr, out: Path, scene: Path, ckpt: checkpoint.Checkpointer, restored, resume: bool,
         progress: bool, t_start: float) -> dict:
    """`train` from its first write on: `restored` is the (TrainState, meta) resumed from, or None."""
    from tqdm.auto import tqdm

    if not resume:
        start_out_dir(cfg, out, scene)
    compile_start = tr.compile_s  # a cached trainer may have compiled for an earlier run
    dirs = seed_dirs(cfg, out)
    for i, d in enumerate(dirs):
        if d != out and not (d / "member.json").exists():
            d.mkdir(exist_ok=True)
            (d / "member.json").write_text(to_json({"group": "..", "index": i, "seed": cfg.seed + i}))
    metrics_paths = [d / "metrics.jsonl" for d in dirs]
    pre_paths = [d / "pretrain.jsonl" for d in dirs]

    if restored is not None:
        ts, meta = restored
        ts = tr.place(ts)
        it0, wall0, compile0 = meta["iteration"], meta["wall_s"], meta.get("compile_s", 0.0)
        _say(progress, f"resumed at iteration {it0} of {cfg.iterations}")
        rows = []
        for path in metrics_paths:
            rows.append([r for r in read_jsonl(path) if r["iteration"] <= it0])
            write_jsonl(path, rows[-1])  # drop lines written after the last complete checkpoint
    else:
        # A fresh run, or a resume of a run killed before its first checkpoint was complete
        # (its checkpoint directory holds no step, only orbax's temporary directories).
        for stale in metrics_paths + pre_paths:
            stale.unlink(missing_ok=True)
        if ckpt.directory.exists():
            shutil.rmtree(ckpt.directory)
        ckpt.reopen()
        with _phase(progress, _pretrain_phase(tr)):
            ts, pre_rows, demos = tr.pretrain()
            jax.block_until_ready(ts)
        ts = tr.place(ts)
        it0, wall0, compile0 = 0, 0.0, 0.0
        with _phase(progress, f"first evaluation: {cfg.eval_episodes} episodes (compiled first)"):
            first = tr.evaluate(ts.actor_params, cfg.eval_episodes)
        wall, comp = time.perf_counter() - t_start, tr.compile_s - compile_start
        rows = []
        for i in range(cfg.seeds):
            write_jsonl(pre_paths[i], pre_rows[i])
            rows.append([records.metrics_row(0, _counters(ts, i), first[i], {}, wall, comp, pre_rows[i], demos[i])])
            write_jsonl(metrics_paths[i], rows[i])
        ckpt.save(0, ts, {"iteration": 0, "wall_s": wall, "compile_s": comp})
    if it0 < cfg.iterations:
        _say(progress, "training (the first iteration compiles the iteration program)")

    bar = tqdm(total=cfg.iterations, initial=it0, unit="it", disable=not progress,
               desc=f"{cfg.method} {_seeds_text(cfg)}")
    try:  # closed before an error propagates, so the error's line is a line of its own
        for it in range(it0 + 1, cfg.iterations + 1):
            ts, m = tr.iteration_fn(ts)
            res = tr.evaluate(ts.actor_params, cfg.eval_episodes)
            m = jax.device_get(m)
            wall = wall0 + time.perf_counter() - t_start
            comp = compile0 + tr.compile_s - compile_start
            for i in range(cfg.seeds):
                row = records.metrics_row(it, _counters(ts, i), res[i], _select(m, i), wall, comp)
                rows[i].append(row)
                with metrics_paths[i].open("a") as f:
                    f.write(to_json(row) + "\n")
            ckpt.save(it, ts, {"iteration": it, "wall_s": wall, "compile_s": comp})
            success = [r[-1]["success_rate"] for r in rows]
            spread = f"{min(success):.3f}" if cfg.seeds == 1 else f"{min(success):.3f}-{max(success):.3f}"
            bar.set_postfix(success=spread, steps=f"{rows[0][-1]['env_steps']:.2e}")
            bar.update(1)
    finally:
        bar.close()
    ckpt.wait()

    with _phase(progress, f"final evaluation: {cfg.final_eval_episodes} episodes"):
        finals = tr.evaluate(ts.actor_params, cfg.final_eval_episodes, seed_offset=FINAL_EVAL_OFFSET)
    wall = wall0 + time.perf_counter() - t_start
    comp = compile0 + tr.compile_s - compile_start
    summaries = [records.summary(cfg.method, s, rows[i], finals[i], wall, comp, cfg.seeds)
                 for i, s in enumerate(tr.seeds)]
    for d, summ in zip(dirs, summaries, strict=True):
        (d / "summary.json").write_text(to_json(summ, indent=2))
        plot_curves(d)
    _say(progress, f"outputs in {out}: config.json, scene.xml, metrics.jsonl, pretrain.jsonl, summary.json, "
                   f"curves.png, checkpoints/{' (per seed in seed_<s>/)' if cfg.seeds > 1 else ''}")
    if cfg.seeds == 1:
        return summaries[0]
    group = records.group_summary(cfg.method, tr.seeds, summaries, wall)
    (out / "summary.json").write_text(to_json(group, indent=2))
    return group
