"""Trained policies from run directories, for evaluation and rendering."""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import jax

from mjx_pursuit.env.pursuit import PursuitEnv
from mjx_pursuit.runs.checkpoint import Checkpointer, CheckpointError
from mjx_pursuit.runs.config import TrainConfig
from mjx_pursuit.runs.evaluate import Policy
from mjx_pursuit.runs.rundir import read_run_config, run_scene


class LoadedPolicy(NamedTuple):
    env: PursuitEnv
    policy: Policy
    config: dict
    """The run's config.json."""
    method: str
    """The method's name (`TrainConfig.method`)."""
    step: int
    """The checkpoint step the policy comes from."""
    note: str | None
    """Why it is not the newest step, when it is not and no step was asked for."""


def load_policy(run_dir: str | Path, scene: str | None = None, step: int | None = None) -> LoadedPolicy:
    """The greedy policy of checkpoint `step` (the newest that restores when None) in
    `run_dir`: a `train --out` directory, or one seed's `seed_<s>/` inside a several-seed
    run.

    The env is the run's own config on the run's own copy of its scene, or on `scene` when
    given (all of it: a scene family's counts apply to the run's own scene only). On a
    scene with other numbers of pursuers, evaders or observed obstacles, an entity
    network's policy runs unchanged and a fixed-size (MLP) one is refused by name."""
    run_dir = Path(run_dir)
    index = 0
    member = run_dir / "member.json"
    if member.exists():  # one seed of a group: the checkpoints are the group's, stacked
        info = json.loads(member.read_text())
        run_dir, index = (run_dir / info["group"]).resolve(), info["index"]
    raw = read_run_config(run_dir)
    cfg = TrainConfig.from_dict(raw)
    if cfg.seeds > 1 and not member.exists():
        raise CheckpointError(f"{run_dir} trained {cfg.seeds} seeds together; pass one of its seed_<s>/ "
                              "directories to choose a policy")
    trained_cfg = cfg.env.replace(scene=str(run_scene(run_dir, raw)))
    whole = dict(pursuer_counts=None, obstacle_counts=None, evader_counts=None)  # another scene plays whole
    env = PursuitEnv(trained_cfg.replace(scene=scene, **whole) if scene else trained_cfg, check_placement=False)
    trained_env = env if not scene else PursuitEnv(trained_cfg, check_placement=False)
    algo = cfg.learner
    nets = algo.make_networks(trained_env, cfg.algo)
    same = _input_counts(env) == _input_counts(trained_env)
    if same or getattr(nets, "any_counts", False):
        env.check_placement()  # a scene that cannot be played is refused after one that cannot be read
    else:
        raise CheckpointError(
            f"the policy in {run_dir} has fixed-size networks for {_counts(trained_env)} ({trained_env.layout.path}); "
            f"scene {env.layout.path} has {_counts(env)}. Evaluate it on a scene with the same counts, or train "
            "with --network entity for a policy that runs on any")
    keys = jax.random.split(jax.random.PRNGKey(0), cfg.seeds)
    # Shapes only (nothing initialised or compiled): the checkpoint's structure [S, ...] (S seeds).
    template = jax.eval_shape(jax.vmap(lambda k: algo.init_actor(trained_env, nets, k)), keys)
    got = Checkpointer(run_dir / "checkpoints").restore_actor(template, step)
    params = jax.tree.map(lambda x: x[index], got.params)
    note = None
    if got.skipped:
        why = "; ".join(f"step {s} cannot be restored ({r})" for s, r in got.skipped)
        note = f"using checkpoint step {got.step} of {run_dir}, not the newest: {why}"
    if not same:  # entity networks: the same parameters, taking the other scene's inputs apart
        nets = algo.make_networks(env, cfg.algo)
    return LoadedPolicy(env, algo.greedy_policy(nets, params), raw, cfg.method, got.step, note)


def _input_counts(env: PursuitEnv) -> tuple[int, int, int, int]:
    """What a fixed-size network's input is built for: pursuers, other-pursuer slots,
    evader slots, observed obstacle slots."""
    lay = env.obs_layout
    return env.n_agents, lay.n_others, lay.n_evaders, lay.k_obstacles


def _counts(env: PursuitEnv) -> str:
    """`_input_counts` in words."""
    n, others, evaders, obstacles = _input_counts(env)
    return (f"{n} pursuers ({others} other-pursuer slots, {evaders} "
            f"evader{'s' if evaders > 1 else ''}, {obstacles} observed obstacle slots)")
