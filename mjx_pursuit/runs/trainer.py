"""The compiled pieces of a run: the env, the learner's epoch, evaluation and pretraining,
each mapped over a leading seed axis [K] (`over_seeds`) and compiled ahead of their first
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

from mjx_pursuit.algorithms import bctd
from mjx_pursuit.algorithms.registry import Start
from mjx_pursuit.env.pursuit import PursuitEnv
from mjx_pursuit.learning.losses import ValueNorm
from mjx_pursuit.runs.config import TrainConfig
from mjx_pursuit.runs.evaluate import episode_stats, evaluation_keys, summarize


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
    """`jax.vmap(f)` over the leading seed axis [K]. For one seed, `f` itself on the inputs'
    only row: the same computation, traced without vmap's second pass over every operation
    of the body (about half the tracing time of a run's programs)."""
    if seeds > 1:
        return jax.vmap(f)

    def one(*args):
        return jax.tree.map(lambda x: x[None], f(*jax.tree.map(lambda x: x[0], args)))
    return one


class Trainer:
    """The compiled pieces of a run of `cfg`, through the learner's registry record
    (`cfg.learner`). `get_trainer` caches them per config, so runs of one config in one
    process compile once; `compile_s` is the compile time spent so far."""

    def __init__(self, cfg: TrainConfig):
        self.cfg = cfg
        self.env = env = PursuitEnv(cfg.env)
        algo = self.algorithm = cfg.learner
        self.nets = nets = algo.make_networks(env, cfg.algo)
        self.epoch_fn = AheadOfTime(jax.jit(over_seeds(algo.make_train_epoch(env, cfg.algo), cfg.seeds),
                                            donate_argnums=0))
        # Parameters are an argument, not a closure, so evaluation compiles once per run.
        self.eval_fn = AheadOfTime(jax.jit(over_seeds(
            lambda params, keys: episode_stats(env, algo.greedy_policy(nets, params), keys), cfg.seeds)))
        self.mesh = None
        if cfg.devices > 1:
            check_devices(cfg)
            self.mesh = Mesh(np.array(jax.devices()[:cfg.devices]), ("data",))
        self._state_fn = jax.jit(over_seeds(lambda k, start: algo.init_train_state(env, cfg.algo, k, start),
                                             cfg.seeds))
        self._start_fn = self._pretrain_fn = None
        if algo.init_pretrain is not None:
            self._start_fn = jax.jit(over_seeds(lambda k: Start(*algo.init_pretrain(env, nets, k)), cfg.seeds))
        # Read now, before the run writes anything: a run that cannot start leaves no trace.
        self._warm = warm_start(cfg, jax.eval_shape(self._start, self._keys())) if cfg.init_from else None
        if cfg.pretrain != "none":
            td = cfg.pretrain == "bctd"
            self._pretrain_fn = AheadOfTime(jax.jit(over_seeds(lambda a, c, k: bctd.pretrain(
                env, cfg.bctd, nets.actor, nets.critic, a, c, k, td=td), cfg.seeds)))

    def place(self, ts):
        """Shard the env batch (axis 1, after the seed axis) over the mesh and replicate
        everything else, empty env-state arrays included; the jitted epoch then runs
        data-parallel (GSPMD)."""
        if self.mesh is None:
            return ts
        data, replicated = NamedSharding(self.mesh, P(None, "data")), NamedSharding(self.mesh, P())
        # An empty array (a scene without obstacles) comes out of the epoch replicated;
        # placed so from the start, the second epoch reuses the first one's program.
        shardings = ts.replace(**{f.name: jax.tree.map(lambda _: replicated, getattr(ts, f.name))
                                  for f in dataclasses.fields(ts) if f.name != "env_states"},
                               env_states=jax.tree.map(lambda x: data if x.size else replicated, ts.env_states))
        return jax.device_put(ts, shardings)

    @property
    def compile_s(self) -> float:
        """Seconds spent compiling the epoch, evaluation and pretraining programs."""
        fns = [self.epoch_fn, self.eval_fn, self._pretrain_fn]
        return sum(getattr(f, "seconds", 0.0) for f in fns)  # tests may swap in plain functions

    @property
    def seeds(self) -> list[int]:
        return [self.cfg.seed + i for i in range(self.cfg.seeds)]

    def _keys(self) -> jax.Array:
        """Per seed: the keys of the initial parameters, of pretraining and of the
        TrainState (its envs and its own stream). [K, 3, 2]"""
        return jnp.stack([jax.random.split(jax.random.PRNGKey(s), 3) for s in self.seeds])

    def _start(self, keys: jax.Array) -> Start | None:
        if self._start_fn is None:
            return None
        start = self._start_fn(keys[:, 0])
        return start._replace(value_norm=jax.vmap(lambda _: ValueNorm.create())(keys[:, 0]))

    def template(self):
        """A TrainState [K] of the right structure, for restoring checkpoints."""
        keys = jax.random.split(jax.random.PRNGKey(0), self.cfg.seeds)
        return self._state_fn(keys, self._start(jnp.stack([keys] * 3, axis=1)))

    def evaluate(self, actor_params, episodes: int, seed_offset: int = 0) -> list[dict]:
        """Greedy evaluation of each seed's actor on its own evaluation episodes."""
        keys = jnp.stack([evaluation_keys(s + seed_offset, episodes) for s in self.seeds])
        stats = jax.device_get(self.eval_fn(actor_params, keys))
        return [summarize({k: v[i] for k, v in stats.items()}) for i in range(self.cfg.seeds)]

    def pretrain(self) -> tuple[object, list[list[dict]]]:
        """Fresh TrainStates [K], after BC / BCTD where the config asks for it, and each
        seed's pretraining history (empty without pretraining)."""
        cfg, keys = self.cfg, self._keys()
        if self._warm is not None:
            return self._state_fn(keys[:, 2], self._warm), [[] for _ in self.seeds]
        start = self._start(keys)
        if self._pretrain_fn is None:
            return self._state_fn(keys[:, 2], start), [[] for _ in self.seeds]
        res = self._pretrain_fn(start.actor_params, start.critic_params, keys[:, 1])
        hist, expert_episodes = jax.device_get((res.history, res.expert_episodes))
        rows = [[{k: float(v[i, j]) for k, v in hist.items()}
                 | {"sweep": j + 1, "expert_episodes": float(expert_episodes[i])} for j in range(cfg.bctd.sweeps)]
                for i in range(cfg.seeds)]
        value_norm = res.value_norm if cfg.pretrain == "bctd" else start.value_norm
        return self._state_fn(keys[:, 2], Start(res.actor_params, res.critic_params, value_norm)), rows


def warm_start(cfg: TrainConfig, expected: Start) -> Start:
    """The Start [K] of `cfg.init_from`: the actor, critic and value normalisation of that
    run's newest checkpoint, one seed's for every seed (or seed by seed when both runs
    train as many). `expected` is the Start this run would make (shapes only): an entity
    network's parameters do not depend on the counts, so a run on another scene fits."""
    from mjx_pursuit.runs import checkpoint
    from mjx_pursuit.runs.rundir import read_run_config, run_scene

    run = Path(cfg.init_from)
    raw = read_run_config(run)
    src = TrainConfig.from_dict(raw)
    if src.algorithm != "mappo" or src.algo.network != "entity":
        raise ValueError(f"--init-from {run}: that run trained {src.method} with {src.algo.network or 'its own'} "
                         "networks; a warm start takes MAPPO's entity networks (train it with --network entity)")
    if src.seeds not in (1, cfg.seeds):
        raise ValueError(f"--init-from {run}: that run trained {src.seeds} seeds together; pass one of its "
                         f"seed_<s>/ directories, or train {src.seeds} seeds")
    src = src.replace(env=src.env.replace(scene=str(run_scene(run, raw))), devices=1, init_from=None)
    source = Trainer(src)
    got = checkpoint.Checkpointer(run / "checkpoints").restore_latest(source.template)
    if got is None:
        raise checkpoint.CheckpointError(f"--init-from {run}: no checkpoint found in {run / 'checkpoints'}")
    ts = got[0]
    start = Start(ts.actor_params, ts.critic_params, ts.value_norm)
    start = jax.tree.map(lambda x: jnp.broadcast_to(x, (cfg.seeds,) + x.shape[1:]), start)
    shapes = lambda tree: jax.tree.map(lambda x: (x.shape, x.dtype), tree)  # noqa: E731
    if jax.tree.structure(start) != jax.tree.structure(expected) or shapes(start) != shapes(expected):
        raise ValueError(f"--init-from {run}: its networks do not fit this run's (another network size, "
                         "combiner, compute dtype or observation features); train with the same ppo.hidden, "
                         "ppo.combiner and ppo.obs_features, or without --init-from")
    return start


def check_devices(cfg: TrainConfig) -> None:
    """Raise ValueError unless `cfg.devices` devices are visible and divide the env batch."""
    available = jax.devices()
    if cfg.devices > len(available):
        raise ValueError(f"--devices {cfg.devices}: only {len(available)} {available[0].platform} "
                         "device(s) are visible")
    if cfg.algo.num_envs % cfg.devices:
        raise ValueError(f"--devices {cfg.devices} must divide num_envs = {cfg.algo.num_envs}")


@functools.lru_cache(maxsize=4)
def get_trainer(cfg: TrainConfig) -> Trainer:
    return Trainer(cfg)
