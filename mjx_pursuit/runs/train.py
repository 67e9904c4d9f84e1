"""The training run: pretraining (BC / BCTD), MAPPO epochs, evaluation, checkpoints,
resume, metrics, summary and curves. A thin Python loop around compiled epochs.

Output directory layout:
  config.json      the resolved TrainConfig (env config included), the task version and
                   the scene's sha256
  scene.xml        a copy of the scene the run trains on (evaluation and rendering use it)
  pretrain.jsonl   per BC/BCTD sweep: bc_loss, bc_accuracy, heldout_accuracy, value_loss
  metrics.jsonl    one line per evaluation: env_steps, episodes, wall_s, compile_s (compile
                   time within wall_s so far), success_rate, ...
  checkpoints/     orbax checkpoints (the last few epochs)
  summary.json     final 1000-episode evaluation and the episodes to converge
  curves.png       the curves of both files above
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import math
import shutil
import sys
import time
from pathlib import Path
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from mjx_pursuit.algorithms import bctd, maddpg, mappo, qmix
from mjx_pursuit.env.config import EnvConfig
from mjx_pursuit.env.pursuit import PursuitEnv
from mjx_pursuit.learning import checks
from mjx_pursuit.learning.losses import ValueNorm
from mjx_pursuit.runs import checkpoint, rundir
from mjx_pursuit.runs.evaluate import EVAL_SEED_OFFSET, episode_stats, summarize
from mjx_pursuit.runs.rundir import read_jsonl, to_json, write_jsonl

PPO_METHODS = ("mappo", "apf_mappo", "bctd_mappo")
METHODS = (*PPO_METHODS, "qmix", "maddpg")
CONVERGED = 0.95  # docs/task.md: episodes to converge = first point after which success stays >= this


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    method: Literal["mappo", "apf_mappo", "bctd_mappo", "qmix", "maddpg"] = "bctd_mappo"
    seed: int = 0
    """The first seed, in [0, 2**31 - seeds]."""
    total_env_steps: int = 10_000_000
    """Training env steps, the same budget for every method (expert data for
    pretraining is counted separately)."""
    eval_episodes: int = 500
    """Episodes per evaluation during training."""
    final_eval_episodes: int = 1000
    env: EnvConfig = EnvConfig()
    ppo: mappo.PPOConfig = mappo.PPOConfig()
    bctd: bctd.BCTDConfig = bctd.BCTDConfig()
    qmix: qmix.QMIXConfig = qmix.QMIXConfig()
    maddpg: maddpg.MADDPGConfig = maddpg.MADDPGConfig()
    keep_checkpoints: int = 2
    seeds: int = 1
    """Seeds seed, seed+1, ... trained together in one compiled (vmapped) program."""
    devices: int = 1
    """Devices the env batch is sharded over (data parallel; XLA reduces the gradients).
    Results do not depend on it beyond float rounding."""

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"TrainConfig.method must be one of {METHODS}, got {self.method!r}")
        checks.require_int(self, ["total_env_steps", "eval_episodes", "final_eval_episodes", "keep_checkpoints",
                                  "seeds", "devices"])
        checks.require_seed(self, "seed", self.seeds)

    @property
    def algo(self):
        """The learner's own config: PPOConfig for the MAPPO methods, else QMIX's or MADDPG's."""
        return self.ppo if self.method in PPO_METHODS else getattr(self, self.method)

    @property
    def epochs(self) -> int:
        per_epoch = self.algo.env_steps_per_update * self.algo.updates_per_epoch
        return max(1, math.ceil(self.total_env_steps / per_epoch))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        """The config of a `to_dict` dict or of a run's config.json (its run keys, the
        task version and scene hash, are not config fields)."""
        d = {k: v for k, v in d.items() if k not in rundir.RUN_KEYS}
        ppo = dict(d.pop("ppo"))
        ppo["hidden"] = tuple(ppo["hidden"])
        off = {}
        for name, kind in (("qmix", qmix.QMIXConfig), ("maddpg", maddpg.MADDPGConfig)):
            if name in d:
                fields = dict(d.pop(name))
                fields["hidden"] = tuple(fields["hidden"])
                off[name] = kind(**fields)
        return cls(env=EnvConfig.from_dict(d.pop("env")), ppo=mappo.PPOConfig(**ppo),
                   bctd=bctd.BCTDConfig(**d.pop("bctd")), **off, **d)


PRESETS: dict[str, TrainConfig] = {
    # Seconds on a CPU: for tests and for trying the pipeline.
    "smoke": TrainConfig(
        total_env_steps=64 * 25 * 2 * 3, eval_episodes=100, final_eval_episodes=200,
        ppo=mappo.PPOConfig(num_envs=64, rollout_steps=25, epochs=2, minibatches=2, updates_per_epoch=2),
        bctd=bctd.BCTDConfig(num_envs=64, rollout_steps=50, heldout_envs=32, sweeps=10, minibatches=4),
        qmix=qmix.QMIXConfig(num_envs=64, rollout_steps=10, updates_per_epoch=5, buffer_capacity=10_000,
                             learning_starts=1000, eps_decay_steps=5000),
        maddpg=maddpg.MADDPGConfig(num_envs=64, rollout_steps=10, updates_per_epoch=5, buffer_capacity=10_000,
                                   learning_starts=1000)),
    # The 2-core CPU runs of the README (their budgets are given with --total-env-steps).
    "default": TrainConfig(
        total_env_steps=3_000_000, eval_episodes=500,
        ppo=mappo.PPOConfig(num_envs=512, rollout_steps=50, epochs=4, minibatches=4, updates_per_epoch=5),
        bctd=bctd.BCTDConfig(num_envs=2048, rollout_steps=100, sweeps=25, minibatches=200),
        # Off-policy epochs hold the same 128k env steps as a MAPPO epoch.
        qmix=qmix.QMIXConfig(num_envs=256, rollout_steps=10, updates_per_epoch=50, updates_per_rollout=16),
        maddpg=maddpg.MADDPGConfig(num_envs=256, rollout_steps=10, updates_per_epoch=50, updates_per_rollout=16)),
    # One GPU: large batches.
    "paper": TrainConfig(
        total_env_steps=20_000_000, eval_episodes=1000,
        # 1024 envs, evaluated every 2 updates (102k env steps), actor lr 1e-3, BC on 2048 x 100
        # expert steps: the fewest episodes to converge of the configs compared (README,
        # "Episodes to converge"; scripts/sweep.py); throughput at 65536 envs is what
        # scripts/bench.py measures. bfloat16 networks: on an H100, 1.37x the training
        # throughput, and over four seeds as many episodes to converge as float32 (README,
        # "Performance"); on a CPU they are slower.
        ppo=mappo.PPOConfig(num_envs=1024, rollout_steps=50, epochs=4, minibatches=4, updates_per_epoch=2,
                            actor_lr=1e-3, compute_dtype="bfloat16"),
        bctd=bctd.BCTDConfig(num_envs=2048, rollout_steps=100, sweeps=40, minibatches=100),
        qmix=qmix.QMIXConfig(num_envs=4096, rollout_steps=10, updates_per_epoch=50, updates_per_rollout=32,
                             batch_size=1024, buffer_capacity=1_000_000, eps_decay_steps=2_000_000),
        maddpg=maddpg.MADDPGConfig(num_envs=4096, rollout_steps=10, updates_per_epoch=50, updates_per_rollout=32,
                                   batch_size=1024, buffer_capacity=1_000_000)),
}


def episodes_to_converge(rows: list[dict], threshold: float = CONVERGED) -> float | None:
    """Training episodes at the first evaluation after which success stays >= threshold."""
    found = None
    for row in rows:
        if row["success_rate"] >= threshold:
            found = row["episodes"] if found is None else found
        else:
            found = None
    return found


class AheadOfTime:
    """A jitted function compiled ahead of its first call for each input signature, so
    compile time is measured apart from run time (`seconds`, summed over signatures).
    With the persistent compilation cache on, a cache hit counts its loading time."""

    def __init__(self, jitted):
        self.jitted, self.compiled, self.seconds = jitted, {}, 0.0

    def __call__(self, *args):
        leaves, tree = jax.tree.flatten(args)
        sig = (tree, tuple((x.shape, x.dtype, getattr(x, "sharding", None)) for x in leaves))
        if sig not in self.compiled:
            t0 = time.perf_counter()
            self.compiled[sig] = self.jitted.lower(*args).compile()
            self.seconds += time.perf_counter() - t0
        return self.compiled[sig](*args)


class Trainer:
    """The compiled pieces of a run (env, epoch, evaluation, pretraining), each vmapped
    over a leading seed axis [K]. `get_trainer` caches them per config, so runs of one
    config in one process compile once; `compile_s` is the compile time spent so far."""

    def __init__(self, cfg: TrainConfig):
        self.cfg = cfg
        self.env = PursuitEnv(cfg.env)
        env = self.env
        self.nets, greedy, _ = policy_parts(cfg, env)
        nets = self.nets
        module = mappo if cfg.method in PPO_METHODS else {"qmix": qmix, "maddpg": maddpg}[cfg.method]
        self.epoch_fn = AheadOfTime(jax.jit(jax.vmap(module.make_train_epoch(env, cfg.algo)), donate_argnums=0))
        # Parameters are an argument, not a closure, so evaluation compiles once per run.
        self.eval_fn = AheadOfTime(jax.jit(jax.vmap(
            lambda params, keys: episode_stats(env, greedy(nets, params), keys))))
        self.mesh = None
        if cfg.devices > 1:
            check_devices(cfg)
            self.mesh = Mesh(np.array(jax.devices()[:cfg.devices]), ("data",))
        if cfg.method not in PPO_METHODS:  # off-policy learners start from scratch
            self._fresh_fn = jax.jit(jax.vmap(lambda k: module.init_train_state(env, cfg.algo, k)))
            return
        td = cfg.method == "bctd_mappo"
        self._pretrain_fn = AheadOfTime(jax.jit(jax.vmap(lambda a, c, k: bctd.pretrain(
            env, cfg.bctd, nets.actor, nets.critic, a, c, k, td=td))))
        self._init_fn = jax.jit(jax.vmap(lambda k: mappo.init_params(env, nets, k)))
        self._state_fn = jax.jit(jax.vmap(lambda k, a, c, vn: mappo.init_train_state(
            env, cfg.ppo, k, a, c, vn if td else None)))

    def place(self, ts: mappo.TrainState) -> mappo.TrainState:
        """Shard the env batch (axis 1, after the seed axis) over the mesh and replicate
        everything else; the jitted epoch then runs data-parallel (GSPMD)."""
        if self.mesh is None:
            return ts
        data, replicated = NamedSharding(self.mesh, P(None, "data")), NamedSharding(self.mesh, P())
        shardings = ts.replace(**{f.name: jax.tree.map(lambda _: replicated, getattr(ts, f.name))
                                  for f in dataclasses.fields(ts) if f.name != "env_states"},
                               env_states=jax.tree.map(lambda _: data, ts.env_states))
        return jax.device_put(ts, shardings)

    @property
    def compile_s(self) -> float:
        """Seconds spent compiling the epoch, evaluation and pretraining programs."""
        fns = [self.epoch_fn, self.eval_fn, getattr(self, "_pretrain_fn", None)]
        return sum(getattr(f, "seconds", 0.0) for f in fns)  # tests may swap in plain functions

    @property
    def seeds(self) -> list[int]:
        return [self.cfg.seed + i for i in range(self.cfg.seeds)]

    def template(self) -> mappo.TrainState:
        """A TrainState [K] of the right structure, for restoring checkpoints."""
        keys = jax.random.split(jax.random.PRNGKey(0), self.cfg.seeds)
        if self.cfg.method not in PPO_METHODS:
            return self._fresh_fn(keys)
        a, c = self._init_fn(keys)
        vn = jax.vmap(lambda _: ValueNorm.create())(keys)
        return self._state_fn(keys, a, c, vn)

    def evaluate(self, actor_params, episodes: int, seed_offset: int = 0) -> list[dict]:
        """Greedy evaluation of each seed's actor on its own evaluation episodes."""
        keys = jnp.stack([jax.random.split(jax.random.PRNGKey(s + EVAL_SEED_OFFSET + seed_offset), episodes)
                          for s in self.seeds])
        stats = jax.device_get(self.eval_fn(actor_params, keys))
        return [summarize({k: v[i] for k, v in stats.items()}) for i in range(self.cfg.seeds)]

    def pretrain(self) -> tuple[mappo.TrainState, list[list[dict]]]:
        """Fresh TrainStates [K] after BC / BCTD (or none, for mappo), and each seed's
        pretraining history."""
        cfg = self.cfg
        keys = jnp.stack([jax.random.split(jax.random.PRNGKey(s), 3) for s in self.seeds])  # [K, 3, 2]
        if cfg.method not in PPO_METHODS:
            return self._fresh_fn(keys[:, 2]), [[] for _ in self.seeds]
        a0, c0 = self._init_fn(keys[:, 0])
        vn = jax.vmap(lambda _: ValueNorm.create())(keys[:, 0])
        if cfg.method == "mappo":
            return self._state_fn(keys[:, 2], a0, c0, vn), [[] for _ in self.seeds]
        res = self._pretrain_fn(a0, c0, keys[:, 1])
        hist, expert_episodes = jax.device_get((res.history, res.expert_episodes))
        rows = [[{k: float(v[i, j]) for k, v in hist.items()}
                 | {"sweep": j + 1, "expert_episodes": float(expert_episodes[i])} for j in range(cfg.bctd.sweeps)]
                for i in range(cfg.seeds)]
        return self._state_fn(keys[:, 2], res.actor_params, res.critic_params, res.value_norm), rows


def check_devices(cfg: TrainConfig) -> None:
    """Raise ValueError unless `cfg.devices` devices are visible and divide the env batch."""
    available = jax.devices()
    if cfg.devices > len(available):
        raise ValueError(f"--devices {cfg.devices}: only {len(available)} {available[0].platform} "
                         "device(s) are visible")
    if cfg.algo.num_envs % cfg.devices:
        raise ValueError(f"--devices {cfg.devices} must divide num_envs = {cfg.algo.num_envs}")


def policy_parts(cfg: TrainConfig, env: PursuitEnv):
    """(networks, greedy(nets, params) -> policy, actor_template(key) -> params) of the
    method: what evaluation, rendering and checkpoint loading need of a learner."""
    if cfg.method == "qmix":
        nets = qmix.make_networks(env, cfg.qmix)
        return nets, qmix.greedy_policy, lambda k: qmix.init_params(env, nets, k)["agent"]
    if cfg.method == "maddpg":
        nets = maddpg.make_networks(env, cfg.maddpg)
        return nets, maddpg.greedy_policy, lambda k: maddpg.init_params(env, nets, k)[0]
    nets = mappo.make_networks(env, cfg.ppo.hidden, cfg.ppo.obs_features, cfg.ppo.compute_dtype)
    return nets, mappo.greedy_policy, lambda k: mappo.init_params(env, nets, k)[0]


@functools.lru_cache(maxsize=4)
def get_trainer(cfg: TrainConfig) -> Trainer:
    return Trainer(cfg)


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
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"--out {out} is a file; name a directory (new or empty, or a run with --resume)")
    config_path = out / "config.json"
    if not resume:
        if out.exists() and any(out.iterdir()):
            raise FileExistsError(f"{out} exists and is not empty; pass --resume to continue that run, "
                                  "or choose another --out (nothing was changed)")
        return scene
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


def prepare_out_dir(cfg: TrainConfig, out: Path, resume: bool) -> None:
    """Create `out` or check it for --resume; never overwrite a finished or foreign run."""
    scene = check_out_dir(cfg, out, resume)
    if not resume:
        start_out_dir(cfg, out, scene)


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


@contextlib.contextmanager
def _phase(on: bool, what: str):
    """Say on stderr that `what` runs, and after how many seconds it is done."""
    if not on:
        yield
        return
    print(f"{what} ...", end="", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    yield
    print(f" {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)


def _say(on: bool, text: str) -> None:
    if on:
        print(text, file=sys.stderr, flush=True)


def _pretrain_phase(cfg: TrainConfig) -> str:
    if cfg.method in ("apf_mappo", "bctd_mappo"):
        b = cfg.bctd
        kind = "BCTD" if cfg.method == "bctd_mappo" else "BC"
        return (f"pretraining: {kind}, {b.sweeps} sweeps over {b.num_envs} x {b.rollout_steps} expert steps "
                "(compiled first)")
    return "initialising the networks"


def train(cfg: TrainConfig, out: str | Path, *, resume: bool = False, progress: bool = True) -> dict:
    """Train `cfg.seeds` seeds together, evaluate and write everything listed in the
    module docstring. Returns the summary dict (with per-seed summaries for K > 1).

    Everything that can be checked is checked before anything is written: the devices,
    the output directory (for --resume: the run's task version, config and scene), the
    scene. A resume whose newest checkpoint does not restore is refused and changes
    nothing. With `progress`, each phase is a line on stderr and the epochs a bar."""
    from tqdm.auto import tqdm

    out = Path(out)
    check_devices(cfg)
    scene = check_out_dir(cfg, out, resume)
    per_epoch = cfg.algo.env_steps_per_update * cfg.algo.updates_per_epoch
    seeds = f"seed{'s' if cfg.seeds > 1 else ''} {', '.join(str(cfg.seed + i) for i in range(cfg.seeds))}"
    _say(progress, f"train: {cfg.method}, {seeds}, {cfg.epochs} epochs of {per_epoch:,} env steps, "
                   f"{'resuming the run in' if resume else 'writing to'} {out}")
    t_start = time.perf_counter()
    with _phase(progress, "building the env"):
        tr = get_trainer(cfg)
    if not resume:
        start_out_dir(cfg, out, scene)
    compile_start = tr.compile_s  # a cached trainer may have compiled for an earlier run
    dirs = seed_dirs(cfg, out)
    for i, d in enumerate(dirs):
        if d != out and not (d / "member.json").exists():
            d.mkdir(exist_ok=True)
            (d / "member.json").write_text(to_json({"group": "..", "index": i, "seed": cfg.seed + i}))
    ckpt = checkpoint.Checkpointer(out / "checkpoints", keep=cfg.keep_checkpoints)
    metrics_paths = [d / "metrics.jsonl" for d in dirs]
    pre_paths = [d / "pretrain.jsonl" for d in dirs]

    restored = None
    if resume:
        with _phase(progress, "restoring the newest checkpoint"):
            restored = ckpt.restore_latest(tr.template)  # refuses a newest step that does not restore
    if restored is not None:
        ts, meta = restored
        ts = tr.place(ts)
        epoch0, wall0, compile0 = meta["epoch"], meta["wall_s"], meta.get("compile_s", 0.0)
        _say(progress, f"resumed at epoch {epoch0} of {cfg.epochs}")
        rows = []
        for path in metrics_paths:
            rows.append([r for r in read_jsonl(path) if r["epoch"] <= epoch0])
            write_jsonl(path, rows[-1])  # drop lines written after the last complete checkpoint
    else:
        # A fresh run, or a resume of a run killed before its first checkpoint was complete
        # (its checkpoint directory holds no step, only orbax's temporary directories).
        for stale in metrics_paths + pre_paths:
            stale.unlink(missing_ok=True)
        if ckpt.directory.exists():
            shutil.rmtree(ckpt.directory)
        ckpt = checkpoint.Checkpointer(out / "checkpoints", keep=cfg.keep_checkpoints)
        with _phase(progress, _pretrain_phase(cfg)):
            ts, pre_rows = tr.pretrain()
            jax.block_until_ready(ts)
        ts = tr.place(ts)
        epoch0, wall0, compile0 = 0, 0.0, 0.0
        with _phase(progress, f"first evaluation: {cfg.eval_episodes} episodes (compiled first)"):
            first = tr.evaluate(ts.actor_params, cfg.eval_episodes)
        wall, comp = time.perf_counter() - t_start, tr.compile_s - compile_start
        rows = []
        for i in range(cfg.seeds):
            write_jsonl(pre_paths[i], pre_rows[i])
            rows.append([_metrics_row(0, _select(ts, i), first[i], {}, wall, comp, pre_rows[i])])
            write_jsonl(metrics_paths[i], rows[i])
        ckpt.save(0, ts, {"epoch": 0, "wall_s": wall, "compile_s": comp})
    if epoch0 < cfg.epochs:
        _say(progress, "training (the first epoch compiles the epoch program)")

    bar = tqdm(total=cfg.epochs, initial=epoch0, unit="epoch", disable=not progress,
               desc=f"{cfg.method} seed{'s' if cfg.seeds > 1 else ''} {', '.join(map(str, tr.seeds))}")
    for epoch in range(epoch0 + 1, cfg.epochs + 1):
        ts, m = tr.epoch_fn(ts)
        res = tr.evaluate(ts.actor_params, cfg.eval_episodes)
        m = jax.device_get(m)
        wall = wall0 + time.perf_counter() - t_start
        comp = compile0 + tr.compile_s - compile_start
        for i in range(cfg.seeds):
            row = _metrics_row(epoch, _select(ts, i), res[i], _select(m, i), wall, comp, None)
            rows[i].append(row)
            with metrics_paths[i].open("a") as f:
                f.write(to_json(row) + "\n")
        ckpt.save(epoch, ts, {"epoch": epoch, "wall_s": wall, "compile_s": comp})
        success = [r[-1]["success_rate"] for r in rows]
        bar.set_postfix(success=f"{min(success):.3f}" if cfg.seeds == 1 else f"{min(success):.3f}-{max(success):.3f}",
                        steps=f"{rows[0][-1]['env_steps']:.2e}")
        bar.update(1)
    bar.close()
    ckpt.wait()

    with _phase(progress, f"final evaluation: {cfg.final_eval_episodes} episodes"):
        finals = tr.evaluate(ts.actor_params, cfg.final_eval_episodes, seed_offset=7919)
    wall = wall0 + time.perf_counter() - t_start
    comp = compile0 + tr.compile_s - compile_start
    summaries = [_summary(cfg, cfg.seed + i, rows[i], finals[i], wall, comp) for i in range(cfg.seeds)]
    from mjx_pursuit.runs.figures import plot_curves

    for d, summ in zip(dirs, summaries, strict=True):
        (d / "summary.json").write_text(to_json(summ, indent=2))
        plot_curves(d)
    _say(progress, f"outputs in {out}: config.json, scene.xml, metrics.jsonl, pretrain.jsonl, summary.json, "
                   f"curves.png, checkpoints/{' (per seed in seed_<s>/)' if cfg.seeds > 1 else ''}")
    if cfg.seeds == 1:
        return summaries[0]
    group = {"method": cfg.method, "seeds": tr.seeds, "per_seed": summaries, "wall_s": wall,
             **{f"{name}_mean_std": mean_std([s["final_eval"][name]["mean"] for s in summaries])
                for name in ("success_rate", "episode_length", "reward", "collisions_per_episode")},
             "episodes_to_converge_mean_std": mean_std([s["episodes_to_converge"] for s in summaries])}
    (out / "summary.json").write_text(to_json(group, indent=2))
    return group


def mean_std(values) -> list[float] | None:
    """[mean, std] over seeds, or None when there are none or one is None (never converged)."""
    if not values or any(v is None for v in values):
        return None
    return [float(np.mean(values)), float(np.std(values))]


def pretrain_expert_episodes(first_row: dict, bctd_num_envs: int, rollout_steps: int, max_steps: int) -> int:
    """The expert's finished episodes as the run's first metrics row counts them; for runs
    written before they were counted, the estimate those runs used (every expert episode
    run to T_max)."""
    counted = first_row.get("pretrain_expert_episodes")
    return int(counted) if counted is not None else int(bctd_num_envs * rollout_steps / max_steps)


def _summary(cfg: TrainConfig, seed: int, rows: list[dict], final: dict, wall: float, compile_s: float) -> dict:
    pretrain_episodes = 0
    if cfg.method in ("apf_mappo", "bctd_mappo"):
        pretrain_episodes = pretrain_expert_episodes(rows[0], cfg.bctd.num_envs, cfg.bctd.rollout_steps,
                                                     cfg.env.max_steps)
    conv = episodes_to_converge(rows)
    return {
        "method": cfg.method,
        "seed": seed,
        "final_eval": final,
        "rl_episodes_to_converge": conv,
        "pretrain_expert_episodes": pretrain_episodes,
        "episodes_to_converge": None if conv is None else conv + pretrain_episodes,
        "env_steps": rows[-1]["env_steps"],
        "wall_s": wall,
        "compile_s": compile_s,
        "wall_s_to_0.95": _first_wall(rows, 0.95),
        "wall_s_to_0.99": _first_wall(rows, 0.99),
        "wall_s_to_0.95_excl_compile": _first_wall(rows, 0.95, exclude_compile=True),
        "wall_s_to_0.99_excl_compile": _first_wall(rows, 0.99, exclude_compile=True),
        "train_env_steps_per_s": _throughput(rows),
        "device": str(jax.devices()[0].device_kind),
        "seeds_trained_together": cfg.seeds,
    }


def _first_wall(rows, threshold, exclude_compile=False):
    """Wall seconds at the first evaluation reaching `threshold` (less the compile time
    spent by then when exclude_compile)."""
    for r in rows:
        if r["success_rate"] >= threshold:
            return r["wall_s"] - (r.get("compile_s", 0.0) if exclude_compile else 0.0)
    return None


def _throughput(rows):
    if len(rows) < 3:
        return None
    # Skip the first epoch, which includes compilation.
    steps = rows[-1]["env_steps"] - rows[1]["env_steps"]
    wall = rows[-1]["wall_s"] - rows[1]["wall_s"]
    return steps / wall if wall > 0 else None


def _metrics_row(epoch, ts, res, m, wall, compile_s, pre_rows) -> dict:
    row = {
        "epoch": epoch,
        "env_steps": float(ts.env_steps),
        "episodes": float(ts.episodes),
        "wall_s": wall,
        "compile_s": compile_s,
        "success_rate": res["success_rate"]["mean"],
        "episode_length": res["episode_length"]["mean"],
        "reward": res["reward"]["mean"],
        "collisions_per_episode": res["collisions_per_episode"]["mean"],
    }
    # The epoch's own episode count is "epoch_episodes"; "episodes" stays the running total.
    row.update({("epoch_episodes" if k == "episodes" else k): float(v) for k, v in m.items()})
    if pre_rows:
        row["pretrain_expert_episodes"] = pre_rows[-1]["expert_episodes"]
        row["pretrain_bc_loss"] = pre_rows[-1]["bc_loss"]
        row["pretrain_heldout_accuracy"] = pre_rows[-1]["heldout_accuracy"]
    return row
