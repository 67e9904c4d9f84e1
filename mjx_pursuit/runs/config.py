"""The training config: which learner, which pretraining, the budget and seeds, and each
algorithm's own config; and the presets (smoke, default, paper).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from mjx_pursuit import catalog, checks
from mjx_pursuit.algorithms import bctd, maddpg, mappo, qmix, registry
from mjx_pursuit.env.config import EnvConfig
from mjx_pursuit.runs.rundir import RUN_KEYS


@dataclasses.dataclass(frozen=True)
class TrainConfig(checks.Config):
    algorithm: Literal["mappo", "qmix", "maddpg"] = "mappo"
    """The learner (algorithms/registry.py)."""
    pretrain: Literal["none", "bc", "bctd"] = "bctd"
    """Pretraining from the APF expert before the learner starts: behaviour cloning
    ('bc'), BC with TD value pretraining of the critic ('bctd'), or none."""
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
    init_from: str | None = None
    """A run directory whose newest checkpoint starts this run: its actor, critic and
    value normalisation (MAPPO with entity networks, no pretraining). Fine-tuning on
    another scene, such as a swarm from a policy trained on a smaller one. It is read
    again on --resume, so keep it until the run is done."""

    def __post_init__(self):
        registry.check(self.algorithm, self.pretrain)
        if self.init_from is not None and (self.algorithm, self.pretrain) != ("mappo", "none"):
            raise ValueError(f"init_from starts MAPPO from a trained run's networks, so it needs method mappo "
                             f"without pretraining; got {self.method}")
        checks.require_int(self, ["total_env_steps", "eval_episodes", "final_eval_episodes", "keep_checkpoints",
                                  "seeds", "devices"])
        checks.require_seed(self, "seed", self.seeds)
        family = any(r is not None for r in (self.env.pursuer_counts, self.env.obstacle_counts,
                                             self.env.evader_counts))
        if family and self.algorithm != "mappo":
            raise ValueError(f"a scene family trains with MAPPO, whose losses leave out the pursuers that sit "
                             f"an episode out; {self.algorithm} does not")

    @property
    def method(self) -> str:
        """The method's name: the algorithm, or `apf_mappo` / `bctd_mappo` after pretraining."""
        return registry.method_name(self.algorithm, self.pretrain)

    @property
    def learner(self) -> registry.Algorithm:
        return registry.ALGORITHMS[self.algorithm]

    @property
    def algo(self):
        """The learner's own config (PPOConfig for MAPPO, else QMIX's or MADDPG's). MAPPO's
        networks, where the config leaves them to the method: MLPs after pretraining from
        APF, entity networks from scratch (where each learned better, docs/performance.md)."""
        algo = getattr(self, self.learner.config_field)
        if self.algorithm == "mappo" and algo.network is None:
            algo = algo.replace(network="mlp" if self.pretrain != "none" else "entity")
        return algo

    @property
    def epochs(self) -> int:
        per_epoch = self.algo.env_steps_per_update * self.algo.updates_per_epoch
        return max(1, math.ceil(self.total_env_steps / per_epoch))

    def with_method(self, name: str) -> TrainConfig:
        """This config for method `name` (catalog.METHODS: an algorithm and its pretraining)."""
        if name not in catalog.METHODS:
            raise ValueError(f"method must be one of {list(catalog.METHODS)}, got {name!r}")
        algorithm, pretrain = catalog.METHODS[name]
        return self.replace(algorithm=algorithm, pretrain=pretrain)

    def with_network(self, name: str) -> TrainConfig:
        """This config with MAPPO's networks `name` (catalog.NETWORKS); an error for a
        learner that has its own (QMIX, MADDPG)."""
        if self.algorithm != "mappo":
            raise ValueError(f"--network chooses MAPPO's networks; {self.algorithm} has its own")
        return self.replace(ppo=self.ppo.replace(network=name))

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        """The config of a `to_dict` dict or of a run's config.json (its run keys, the task
        version and scene hash, are not config fields; a `method` name is read as its
        algorithm and pretraining; MAPPO networks it does not name are the MLPs it was
        written with)."""
        d = {k: v for k, v in d.items() if k not in RUN_KEYS}
        if isinstance(d.get("ppo"), dict) and "network" not in d["ppo"]:
            d["ppo"] = {**d["ppo"], "network": "mlp"}
        if "method" in d:
            name = d.pop("method")
            if name not in catalog.METHODS:
                raise ValueError(f"unknown method {name!r}")
            d["algorithm"], d["pretrain"] = catalog.METHODS[name]
        return checks.from_dict(cls, d)


PRESETS: dict[str, TrainConfig] = {
    # Seconds on a CPU: for tests and for trying the pipeline.
    "smoke": TrainConfig(
        total_env_steps=64 * 25 * 2 * 3, eval_episodes=128, final_eval_episodes=128,  # one evaluation program
        ppo=mappo.PPOConfig(num_envs=64, rollout_steps=25, epochs=2, minibatches=2, updates_per_epoch=2),
        bctd=bctd.BCTDConfig(num_envs=64, rollout_steps=50, heldout_envs=32, sweeps=10, minibatches=4),
        qmix=qmix.QMIXConfig(num_envs=64, rollout_steps=10, updates_per_epoch=5, buffer_capacity=10_000,
                             learning_starts=1000, eps_decay_steps=5000),
        maddpg=maddpg.MADDPGConfig(num_envs=64, rollout_steps=10, updates_per_epoch=5, buffer_capacity=10_000,
                                   learning_starts=1000)),
    # CPU runs of a few hours at most (the README's budgets are given with --total-env-steps).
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
        # 1024 envs evaluated every 2 updates, actor lr 1e-3 and bfloat16 networks: chosen by
        # scripts/sweep.py for the fewest episodes to converge (docs/performance.md).
        ppo=mappo.PPOConfig(num_envs=1024, rollout_steps=50, epochs=4, minibatches=4, updates_per_epoch=2,
                            actor_lr=1e-3, compute_dtype="bfloat16"),
        bctd=bctd.BCTDConfig(num_envs=2048, rollout_steps=100, sweeps=40, minibatches=100),
        qmix=qmix.QMIXConfig(num_envs=4096, rollout_steps=10, updates_per_epoch=50, updates_per_rollout=32,
                             batch_size=1024, buffer_capacity=1_000_000, eps_decay_steps=2_000_000),
        maddpg=maddpg.MADDPGConfig(num_envs=4096, rollout_steps=10, updates_per_epoch=50, updates_per_rollout=32,
                                   batch_size=1024, buffer_capacity=1_000_000)),
}
assert tuple(PRESETS) == catalog.PRESETS
