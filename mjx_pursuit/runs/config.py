"""The training config: which learner, which pretraining, the budget and seeds, and each
algorithm's own config; and the presets (smoke, default, paper).
"""

from __future__ import annotations

import dataclasses
import math

from mjx_pursuit import catalog, checks
from mjx_pursuit.algorithms import bctd, maddpg, mappo, qmix, registry
from mjx_pursuit.env.config import EnvConfig
from mjx_pursuit.runs.overrides import apply_overrides, holds
from mjx_pursuit.runs.rundir import RUN_KEYS


@dataclasses.dataclass(frozen=True)
class TrainConfig(checks.Config):
    algorithm: str = catalog.METHODS[catalog.DEFAULT_METHOD].algorithm
    """The learner (algorithms/registry.py: `LEARNERS`); the default method's by default."""
    pretrain: str = catalog.METHODS[catalog.DEFAULT_METHOD].pretrain
    """How the learner's start is made before it learns from reward (`PRETRAININGS`):
    behaviour cloning of the APF expert, BC with TD value pretraining of the critic, or
    none (catalog.PRETRAINING)."""
    seed: int = 0
    """The first seed, in [0, 2**31 - seeds]."""
    total_env_steps: int = 10_000_000
    """Training env steps, the same budget for every method (the demonstrations that
    pretraining rolls out are counted apart, `demo_env_steps` in each summary)."""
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
    value normalisation (a learner that `fine_tunes`, networks that run on any counts, no
    pretraining). Fine-tuning on another scene, such as a swarm from a policy trained on a
    smaller one. It is read again on --resume, so keep it until the run is done."""

    def __post_init__(self):
        registry.check(self.algorithm, self.pretrain)
        if self.init_from is not None and (not self.learner.fine_tunes or self.pretraining.run is not None):
            able = sorted(n for n, lr in registry.LEARNERS.items() if lr.fine_tunes)
            raise ValueError(f"init_from starts a learner from a trained run's networks, so it needs one that "
                             f"fine-tunes ({', '.join(able)}) without pretraining; got {self.method}")
        checks.require_int(self, ["total_env_steps", "eval_episodes", "final_eval_episodes", "keep_checkpoints",
                                  "seeds", "devices"])
        checks.require_seed(self, "seed", self.seeds)
        family = any(r is not None for r in (self.env.pursuer_counts, self.env.obstacle_counts,
                                             self.env.evader_counts))
        if family and not self.learner.trains_families:
            able = sorted(n for n, lr in registry.LEARNERS.items() if lr.trains_families)
            raise ValueError(f"a scene family trains with a learner whose losses leave out the pursuers that sit "
                             f"an episode out ({', '.join(able)}); {self.algorithm} does not")
        if self.algo.env_steps_per_update * self.algo.updates_per_iteration <= 0:
            raise ValueError("an iteration must take env steps")
        if self.devices > 1 and self.algo.num_envs % self.devices:
            raise ValueError(f"--devices {self.devices} must divide num_envs = {self.algo.num_envs}")

    @property
    def method(self) -> str:
        """The method's name (catalog.METHODS): of the methods of this learner and pretraining
        whose overrides this config holds, the one with the most; `<pretrain>_<algorithm>` for
        a pair without one."""
        held = [(len(m.overrides), name) for name, m in catalog.METHODS.items()
                if (m.algorithm, m.pretrain) == (self.algorithm, self.pretrain)
                and holds(self, list(m.overrides))]
        return max(held)[1] if held else registry.method_name(self.algorithm, self.pretrain)

    @property
    def learner(self) -> registry.Learner:
        return registry.LEARNERS[self.algorithm]

    @property
    def pretraining(self) -> registry.Pretraining:
        return registry.PRETRAININGS[self.pretrain]

    @property
    def pretrain_config(self):
        """The pretraining's own config, or None."""
        field = self.pretraining.config_field
        return None if field is None else getattr(self, field)

    @property
    def algo(self):
        """The learner's own config, its network resolved where it chooses one: the
        config's, else the pretraining's, else the learner's default."""
        algo = getattr(self, self.learner.config_field)
        if self.learner.networks and algo.network is None:
            algo = algo.replace(network=self.pretraining.network or self.learner.default_network)
        return algo

    @property
    def env_steps_per_iteration(self) -> int:
        return self.algo.env_steps_per_update * self.algo.updates_per_iteration

    @property
    def iterations(self) -> int:
        """Iterations of the training loop: each runs `updates_per_iteration` learner
        updates, then evaluates and checkpoints."""
        return max(1, math.ceil(self.total_env_steps / self.env_steps_per_iteration))

    def with_method(self, name: str) -> TrainConfig:
        """This config for method `name` (catalog.METHODS: an algorithm and its pretraining)."""
        if name not in catalog.METHODS:
            raise ValueError(f"method must be one of {list(catalog.METHODS)}, got {name!r}")
        m = catalog.METHODS[name]
        return apply_overrides(self.replace(algorithm=m.algorithm, pretrain=m.pretrain), list(m.overrides))

    def with_network(self, name: str) -> TrainConfig:
        """This config with the learner's networks `name`; an error for a learner that has
        its own."""
        if name not in self.learner.networks:
            have = self.learner.networks
            raise ValueError(f"--network {name}: {self.algorithm} " + (
                f"chooses among {', '.join(have)}" if have else "has its own networks"))
        field = self.learner.config_field
        return self.replace(**{field: getattr(self, field).replace(network=name)})

    def starting_from(self, run) -> TrainConfig:
        """This config fine-tuning from run directory `run` (`init_from`), without pretraining."""
        return self.replace(init_from=str(run), pretrain=registry.PRETRAININGS_NONE)

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        """The config of a `to_dict` dict or of a run's config.json (its run keys, the task
        version and scene hash, are not config fields)."""
        return checks.from_dict(cls, {k: v for k, v in d.items() if k not in RUN_KEYS})


PRESETS: dict[str, TrainConfig] = {
    # Seconds on a CPU: for tests and for trying the pipeline.
    "smoke": TrainConfig(
        total_env_steps=64 * 25 * 2 * 3, eval_episodes=128, final_eval_episodes=128,  # one evaluation program
        ppo=mappo.PPOConfig(num_envs=64, rollout_steps=25, epochs=2, minibatches=2, updates_per_iteration=2),
        bctd=bctd.BCTDConfig(num_envs=64, rollout_steps=50, heldout_envs=32, sweeps=10, minibatches=4),
        qmix=qmix.QMIXConfig(num_envs=64, rollout_steps=10, updates_per_iteration=5, buffer_capacity=10_000,
                             learning_starts=1000, eps_decay_steps=5000),
        maddpg=maddpg.MADDPGConfig(num_envs=64, rollout_steps=10, updates_per_iteration=5, buffer_capacity=10_000,
                                   learning_starts=1000)),
    # CPU runs of a few hours at most (the README's budgets are given with --total-env-steps).
    "default": TrainConfig(
        total_env_steps=3_000_000, eval_episodes=500,
        ppo=mappo.PPOConfig(num_envs=512, rollout_steps=50, epochs=4, minibatches=4, updates_per_iteration=5),
        bctd=bctd.BCTDConfig(num_envs=2048, rollout_steps=100, sweeps=25, minibatches=200),
        # Off-policy iterations hold the same 128k env steps as a MAPPO iteration.
        qmix=qmix.QMIXConfig(num_envs=256, rollout_steps=10, updates_per_iteration=50, updates_per_rollout=16),
        maddpg=maddpg.MADDPGConfig(num_envs=256, rollout_steps=10, updates_per_iteration=50, updates_per_rollout=16)),
    # One GPU: large batches.
    "paper": TrainConfig(
        total_env_steps=20_000_000, eval_episodes=1000,
        # 1024 envs evaluated every 2 updates, actor lr 1e-3 and bfloat16 networks: chosen by a
        # sweep (now `mjx-pursuit study`) for the fewest episodes to converge.
        ppo=mappo.PPOConfig(num_envs=1024, rollout_steps=50, epochs=4, minibatches=4, updates_per_iteration=2,
                            actor_lr=1e-3, compute_dtype="bfloat16"),
        bctd=bctd.BCTDConfig(num_envs=2048, rollout_steps=100, sweeps=40, minibatches=100),
        qmix=qmix.QMIXConfig(num_envs=4096, rollout_steps=10, updates_per_iteration=50, updates_per_rollout=32,
                             batch_size=1024, buffer_capacity=1_000_000, eps_decay_steps=2_000_000),
        maddpg=maddpg.MADDPGConfig(num_envs=4096, rollout_steps=10, updates_per_iteration=50, updates_per_rollout=32,
                                   batch_size=1024, buffer_capacity=1_000_000)),
}
assert tuple(PRESETS) == catalog.PRESETS
