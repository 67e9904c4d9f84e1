"""Trained policies from run directories, for evaluation and rendering."""

from __future__ import annotations

from pathlib import Path

import jax

from mjx_pursuit.algorithms import mappo
from mjx_pursuit.env.pursuit import PursuitEnv
from mjx_pursuit.runs.checkpoint import Checkpointer, CheckpointError, read_run_config


def load_policy(run_dir: str | Path, scene: str | None = None):
    """(env, greedy policy, run config dict) of the newest checkpoint in `run_dir`.

    The env is the run's own config, on `scene` when given. A scene whose observation
    or agent count differs from what the actor was trained on is refused by name."""
    from mjx_pursuit.runs.train import TrainConfig

    raw = read_run_config(run_dir)
    cfg = TrainConfig.from_dict(raw)
    env_cfg = cfg.env.replace(scene=scene) if scene else cfg.env
    env = PursuitEnv(env_cfg)
    trained_env = env if not scene else PursuitEnv(cfg.env, check_placement=False)
    nets = mappo.make_networks(trained_env, cfg.ppo.hidden)
    template, _ = mappo.init_params(trained_env, nets, jax.random.PRNGKey(0))
    if (env.n_agents, env.obs_size) != (trained_env.n_agents, trained_env.obs_size):
        raise CheckpointError(
            f"the policy in {run_dir} was trained on {trained_env.n_agents} pursuers with observations of "
            f"size {trained_env.obs_size} ({trained_env.layout.path}); scene {env.layout.path} gives "
            f"{env.n_agents} pursuers and size {env.obs_size}. Evaluate it on a scene with the same "
            "number of pursuers and observed obstacles (EnvConfig.observed_obstacles), or retrain")
    params, _ = Checkpointer(Path(run_dir) / "checkpoints").restore_actor(template)
    nets = mappo.make_networks(env, cfg.ppo.hidden)
    return env, mappo.greedy_policy(nets, params), raw
