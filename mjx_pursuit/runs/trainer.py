"""The compiled pieces of a run: the env, the learner's iteration, evaluation and pretraining,
each mapped over a leading seed axis [S] (`over_seeds`) and compiled ahead of their first
call so that compile time is measured apart from run time.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from mjx_pursuit.algorithms.registry import Start
from mjx_pursuit.env.pursuit import PursuitEnv
from mjx_pursuit.learning.losses import ValueNorm
from mjx_pursuit.runs import resources
from mjx_pursuit.runs.config import TrainConfig
from mjx_pursuit.runs.evaluate import RULES, episode_stats, evaluation_keys, summarize
from mjx_pursuit.runs.policies import load_policy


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


def over_seeds(f, seeds: int):
    """`jax.vmap(f)` over the leading seed axis [S]. For one seed, `f` itself on the inputs'
    only row: the same computation, traced without vmap's second pass over every operation
    of the body (about half the tracing time of a run's programs)."""
    if seeds > 1:
        return jax.vmap(f)

    def one(*args):
        return jax.tree.map(lambda x: x[None], f(*jax.tree.map(lambda x: x[0], args)))
    return one


class Trainer:
    """The compiled pieces of a run of `cfg`, through its learner's and its pretraining's
    registry records. `get_trainer` caches them per config, so runs of one config in one
    process compile once; `compile_s` is the compile time spent so far."""

    def __init__(self, cfg: TrainConfig):
        self.cfg = cfg
        self.env = env = PursuitEnv(cfg.env)
        learner, pretraining = self.learner, self.pretraining = cfg.learner, cfg.pretraining
        self.nets = nets = learner.make_networks(env, cfg.algo)
        check_memory(cfg, env, nets)  # before anything is allocated for S seeds, or read for them
        self.iteration_fn = AheadOfTime(jax.jit(over_seeds(learner.make_train_iteration(env, cfg.algo), cfg.seeds),
                                                donate_argnums=0))
        # Parameters are an argument, not a closure, so evaluation compiles once per run.
        self.eval_fn = AheadOfTime(jax.jit(over_seeds(
            lambda params, keys: episode_stats(env, learner.greedy_policy(nets, params), keys), cfg.seeds)))
        self.mesh = None
        if cfg.devices > 1:  # `train` has checked that they are there (`check_devices`)
            assert len(jax.devices()) >= cfg.devices, "check_devices(cfg) first"
            self.mesh = Mesh(np.array(jax.devices()[:cfg.devices]), ("data",))
        self._state_fn = jax.jit(over_seeds(_seed_state(cfg, env), cfg.seeds))
        self._start_fn = self._pretrain_fn = None
        if learner.starts_pretrained:
            self._start_fn = jax.jit(over_seeds(_seed_start(cfg, env, nets), cfg.seeds))
        # Read now, before the run writes anything: a run that cannot start leaves no trace.
        self._warm = warm_start(cfg, jax.eval_shape(self._start, self._keys())) if cfg.init_from else None
        if pretraining.run is not None:
            pcfg = cfg.pretrain_config
            teacher = teacher_policy(env, pcfg.teacher) if pretraining.uses_teacher else None
            self._pretrain_fn = AheadOfTime(jax.jit(over_seeds(
                lambda start, k: pretraining.run(env, pcfg, nets, start, k, teacher), cfg.seeds)))

    def place(self, ts):
        """Shard the env batch (axis 1, after the seed axis) over the mesh and replicate
        everything else, empty env-state arrays included; the jitted iteration then runs
        data-parallel (GSPMD)."""
        if self.mesh is None:
            return ts
        data, replicated = NamedSharding(self.mesh, P(None, "data")), NamedSharding(self.mesh, P())
        # An empty array (a scene without obstacles) comes out of the iteration replicated;
        # placed so from the start, the second iteration reuses the first one's program.
        shardings = ts.replace(**{f.name: jax.tree.map(lambda _: replicated, getattr(ts, f.name))
                                  for f in dataclasses.fields(ts) if f.name != "env_states"},
                               env_states=jax.tree.map(lambda x: data if x.size else replicated, ts.env_states))
        return jax.device_put(ts, shardings)

    @property
    def compile_s(self) -> float:
        """Seconds spent compiling the iteration, evaluation and pretraining programs."""
        fns = [self.iteration_fn, self.eval_fn, self._pretrain_fn]
        return sum(getattr(f, "seconds", 0.0) for f in fns)  # tests may swap in plain functions

    @property
    def seeds(self) -> list[int]:
        return [self.cfg.seed + i for i in range(self.cfg.seeds)]

    def _keys(self) -> jax.Array:
        """Per seed: the keys of the initial parameters, of pretraining and of the
        TrainState (its envs and its own stream). [S, 3, 2]"""
        return jnp.stack([jax.random.split(jax.random.PRNGKey(s), 3) for s in self.seeds])

    def _start(self, keys: jax.Array) -> Start | None:
        return None if self._start_fn is None else self._start_fn(keys[:, 0])

    def template(self):
        """A TrainState [S] of the right structure, for restoring checkpoints."""
        keys = jax.random.split(jax.random.PRNGKey(0), self.cfg.seeds)
        return self._state_fn(keys, self._start(jnp.stack([keys] * 3, axis=1)))

    def evaluate(self, actor_params, episodes: int, seed_offset: int = 0) -> list[dict]:
        """Greedy evaluation of each seed's actor on its own evaluation episodes."""
        keys = jnp.stack([evaluation_keys(s + seed_offset, episodes) for s in self.seeds])
        stats = jax.device_get(self.eval_fn(actor_params, keys))
        return [summarize({k: v[i] for k, v in stats.items()}) for i in range(self.cfg.seeds)]

    def pretrain(self) -> tuple[object, list[list[dict]], list[dict]]:
        """Fresh TrainStates [S] (after pretraining, or from `init_from`), each seed's
        pretraining history (empty without pretraining) and what its demonstrations cost
        (`demo_episodes`, `demo_env_steps`; zeros without)."""
        keys = self._keys()
        none = [{"demo_episodes": 0.0, "demo_env_steps": 0.0} for _ in self.seeds]  # no demo_success_rate
        if self._warm is not None:
            return self._state_fn(keys[:, 2], self._warm), [[] for _ in self.seeds], none
        start = self._start(keys)
        if self._pretrain_fn is None:
            return self._state_fn(keys[:, 2], start), [[] for _ in self.seeds], none
        res = self._pretrain_fn(start, keys[:, 1])
        hist, episodes, wins, steps = jax.device_get((res.history, res.demo_episodes, res.demo_successes,
                                                      res.demo_env_steps))
        sweeps = len(next(iter(hist.values()))[0]) if hist else 0
        rows = [[{k: float(v[i, j]) for k, v in hist.items()} | {"sweep": j + 1} for j in range(sweeps)]
                for i in range(self.cfg.seeds)]
        demo = [{"demo_episodes": float(episodes[i]), "demo_env_steps": float(steps[i]),
                 "demo_success_rate": float(wins[i] / max(episodes[i], 1))} for i in range(self.cfg.seeds)]
        return self._state_fn(keys[:, 2], res.start), rows, demo


def _seed_state(cfg: TrainConfig, env: PursuitEnv):
    """One seed's TrainState from its key and its start (None, or what pretraining set off from)."""
    return lambda k, start: cfg.learner.init_train_state(env, cfg.algo, k, start)


def _seed_start(cfg: TrainConfig, env: PursuitEnv, nets):
    """One seed's Start (the networks pretraining sets off from) from its key."""
    return lambda k: Start(*cfg.learner.init_start(env, nets, k), ValueNorm.create())


def one_seed_state(cfg: TrainConfig, env: PursuitEnv, nets=None):
    """The TrainState of one seed of `cfg`, abstract (shapes and dtypes, from tracing alone)."""
    nets = cfg.learner.make_networks(env, cfg.algo) if nets is None else nets
    key = jax.ShapeDtypeStruct((2,), jnp.uint32)
    start = jax.eval_shape(_seed_start(cfg, env, nets), key) if cfg.learner.starts_pretrained else None
    return jax.eval_shape(_seed_state(cfg, env), key, start)


def check_memory(cfg: TrainConfig, env: PursuitEnv, nets=None) -> None:
    """Raise ResourceError unless a run of `cfg` fits this machine's memory
    (`resources.check_train`); shapes only, so it takes a fraction of a second."""
    resources.check_train(cfg, env, one_seed_state(cfg, env, nets))


def compiled_memory(tr: Trainer) -> dict[str, int]:
    """Temporary bytes (`memory_analysis().temp_size_in_bytes`) of a trainer's programs,
    compiled here from shapes: the iteration, the larger evaluation, the pretraining (if
    any). What `resources.seed_need` estimates, for `scripts/memory_costs.py`."""
    cfg, u32 = tr.cfg, jnp.uint32
    ts = jax.eval_shape(tr.template)

    def temp(fn, *args) -> int:
        return fn.jitted.lower(*args).compile().memory_analysis().temp_size_in_bytes

    episodes = max(cfg.eval_episodes, cfg.final_eval_episodes)
    out = {"iteration": temp(tr.iteration_fn, ts),
           "evaluation": temp(tr.eval_fn, ts.actor_params, jax.ShapeDtypeStruct((cfg.seeds, episodes, 2), u32))}
    if tr._pretrain_fn is not None:
        keys = jax.ShapeDtypeStruct((cfg.seeds, 3, 2), u32)
        out["pretraining"] = temp(tr._pretrain_fn, jax.eval_shape(tr._start, keys),
                                  jax.ShapeDtypeStruct((cfg.seeds, 2), u32))
    return out


def teacher_policy(env: PursuitEnv, teacher: str):
    """The demonstrating policy named `teacher`: a scripted one (`evaluate.RULES`) or the
    greedy policy of a training run's directory, on this env's scene."""
    if teacher in RULES:
        return RULES[teacher](env)
    if not Path(teacher).is_dir():
        raise ValueError(f"teacher {teacher!r} is neither a scripted policy ({', '.join(RULES)}) nor a run "
                         "directory; pass bctd.teacher=<rule> or the --out of a finished training run")
    # On this env's scene: load_policy refuses a fixed-size network trained on other counts.
    return load_policy(teacher, scene=str(env.layout.path)).policy


def warm_start(cfg: TrainConfig, expected: Start) -> Start:
    """The Start [S] of `cfg.init_from`: the actor, critic and value normalisation of that
    run's newest checkpoint, one seed's for every seed (or seed by seed when both runs
    train as many). `expected` is the Start this run would make (shapes only): an entity
    network's parameters do not depend on the counts, so a run on another scene fits."""
    from mjx_pursuit.runs import checkpoint
    from mjx_pursuit.runs.rundir import read_run_config, run_scene

    run = Path(cfg.init_from)
    raw = read_run_config(run)
    src = TrainConfig.from_dict(raw)
    if not src.learner.fine_tunes:
        raise ValueError(f"--init-from {run}: that run trained {src.method}, whose networks do not start another run")
    if src.seeds not in (1, cfg.seeds):
        raise ValueError(f"--init-from {run}: that run trained {src.seeds} seeds together; pass one of its "
                         f"seed_<s>/ directories, or train {src.seeds} seeds")
    src = src.replace(env=src.env.replace(scene=str(run_scene(run, raw))), devices=1, init_from=None)
    source = Trainer(src)
    if not source.nets.any_counts:
        raise ValueError(f"--init-from {run}: that run trained {src.method} with {src.algo.network} networks, "
                         "which fit one scene's counts; a warm start takes networks that run on any (train it with "
                         "--network entity)")
    got = checkpoint.Checkpointer(run / "checkpoints").restore_latest(source.template)
    if got is None:
        raise checkpoint.CheckpointError(f"--init-from {run}: no checkpoint found in {run / 'checkpoints'}")
    start = src.learner.start_of(got[0])
    start = jax.tree.map(lambda x: jnp.broadcast_to(x, (cfg.seeds,) + x.shape[1:]), start)
    shapes = lambda tree: jax.tree.map(lambda x: (x.shape, x.dtype), tree)  # noqa: E731
    if jax.tree.structure(start) != jax.tree.structure(expected) or shapes(start) != shapes(expected):
        raise ValueError(f"--init-from {run}: its networks do not fit this run's (another network size, "
                         "combiner, compute dtype or observation features); train with the same network fields, "
                         "or without --init-from")
    return start


def check_devices(cfg: TrainConfig) -> None:
    """Raise ValueError unless `cfg.devices` devices are visible (the config checks that
    they divide the env batch)."""
    available = jax.devices()
    if cfg.devices > len(available):
        raise ValueError(f"--devices {cfg.devices}: only {len(available)} {available[0].platform} "
                         "device(s) are visible")


@functools.lru_cache(maxsize=4)
def get_trainer(cfg: TrainConfig) -> Trainer:
    return Trainer(cfg)
