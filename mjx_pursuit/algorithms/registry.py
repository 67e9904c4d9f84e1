"""Every learner and every pretraining as one record, each saying what it can do. The
training loop, evaluation, Table 2 and loading a policy read these records and never
branch on a name; a new learner is one `register` call (tests/test_registry.py registers
one from the test file).

A learner's TrainState has `actor_params` (what its greedy policy acts with),
`env_states` [B], `env_steps` and `episodes` (float32 counters). Pretraining (none, BC or
BCTD from the APF expert) is apart from the learner: any learner that `starts_pretrained`
can start from the pretrained actor and critic. `catalog.METHODS` names the combinations
the command line and Table 2 know; `apf_mappo` and `bctd_mappo` are the paper's names for
MAPPO after BC and after BCTD.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

from mjx_pursuit import catalog
from mjx_pursuit.algorithms import bctd, maddpg, mappo, qmix


class Start(NamedTuple):
    """Where a learner starts: its actor and critic parameters and the value normalisation
    its critic was trained with (a fresh one unless pretraining fitted the critic)."""

    actor_params: Any
    critic_params: Any
    value_norm: Any = None


@dataclasses.dataclass(frozen=True)
class Learner:
    """What the training loop and evaluation need of a learner, and what it can do. `cfg`
    is the learner's own config (the `TrainConfig` field named `config_field`), `nets` its
    networks."""

    name: str
    config_field: str
    """The TrainConfig field holding its config."""
    make_networks: Callable  # (env, cfg) -> nets
    init_actor: Callable  # (env, nets, key) -> actor params (the template checkpoints restore into)
    init_train_state: Callable  # (env, cfg, key, start: Start | None) -> TrainState
    make_train_iteration: Callable  # (env, cfg) -> jitted TrainState -> (TrainState, metrics)
    greedy_policy: Callable  # (nets, actor_params) -> (states [B], key) -> actions [B, N]
    init_start: Callable | None = None
    """(env, nets, key) -> (actor, critic) parameters that pretraining starts from and
    `init_train_state` takes in a `Start`; None for a learner that cannot start from a
    pretrained actor and value critic."""
    trains_families: bool = False
    """Whether its losses leave out the pursuers that sit an episode of a scene family out."""
    start_of: Callable | None = None
    """TrainState -> the Start it holds, for another run to start from (`--init-from`);
    None for a learner that cannot fine-tune from a checkpoint."""
    networks: tuple[str, ...] = ()
    """The networks its config can choose (`cfg.network`); empty: it has its own."""
    default_network: str | None = None
    """Its network when neither the config nor the pretraining chooses one."""
    work_bytes: Callable | None = None
    """(cfg, env_bytes) -> bytes that one training iteration of one seed holds beyond its
    TrainState (the rollout, activations), `env_bytes` being one env's state: for the
    memory check made before a run writes anything (`runs.resources`). None: a cost per
    env step of the rollout, the least of the learners here."""

    @property
    def starts_pretrained(self) -> bool:
        return self.init_start is not None

    @property
    def fine_tunes(self) -> bool:
        return self.start_of is not None


class Pretrained(NamedTuple):
    start: Start  # [S] per seed under the trainer's seed map
    history: dict  # per sweep: bc_loss, bc_accuracy, heldout_accuracy, value_loss  [sweeps]
    demo_episodes: Any  # [] expert episodes finished in the demonstrations
    demo_successes: Any  # [] of those, the ones that ended in a capture
    demo_env_steps: Any  # [] env steps the demonstrations took (held-out envs included)


@dataclasses.dataclass(frozen=True)
class Pretraining:
    """How a learner's start is made before it learns from reward."""

    name: str
    label: str
    """Its name in progress lines."""
    config_field: str | None = None
    """The TrainConfig field holding its config; None with no config."""
    fits_critic: bool = False
    """Whether it trains the critic too (then its value normalisation goes with it)."""
    network: str | None = None
    """The network it gives the learner where the config chooses none."""
    run: Callable | None = None
    """(env, cfg, nets, start: Start, key, teacher) -> Pretrained: one seed's pretraining;
    None leaves the start as it is."""
    uses_teacher: bool = False
    """Whether it learns from a teacher's demonstrations: its config then has `teacher` (a
    scripted policy's name or a run directory) and `teacher_epsilon`, and the training loop
    passes `run` that policy ((states [B], key) -> actions [B, N])."""
    work_bytes: Callable | None = None
    """(env, cfg, env_bytes, network) -> bytes its program holds for one seed (the
    demonstrations, activations) with the learner's `network`, for the memory check before
    a run (`runs.resources`); None: nothing to speak of."""


def _bctd(td: bool):
    def run(env, cfg, nets, start: Start, key, teacher) -> Pretrained:
        res = bctd.pretrain(env, cfg, nets.actor, nets.critic, start.actor_params, start.critic_params, key, td=td,
                            teacher=teacher)
        norm = res.value_norm if td else start.value_norm
        return Pretrained(Start(res.actor_params, res.critic_params, norm), res.history, res.expert_episodes,
                          res.expert_successes, res.demo_env_steps)
    return run


def _mappo_state(env, cfg, key, start: Start | None):
    if start is None:
        return mappo.init_train_state(env, cfg, key)
    return mappo.init_train_state(env, cfg, key, start.actor_params, start.critic_params, start.value_norm)


def _own_start(init_train_state):
    return lambda env, cfg, key, start: init_train_state(env, cfg, key)


LEARNERS: dict[str, Learner] = {}
PRETRAININGS: dict[str, Pretraining] = {}


def register(learner: Learner | None = None, methods: dict[str, catalog.Method] | None = None,
             pretraining: Pretraining | None = None) -> None:
    """Make a learner, a pretraining and methods (`catalog.Method` by name) known to the
    loop, evaluation, loading and Table 2."""
    if learner is not None:
        LEARNERS[learner.name] = learner
    if pretraining is not None:
        PRETRAININGS[pretraining.name] = pretraining
    for name, method in (methods or {}).items():
        if method.algorithm not in LEARNERS or method.pretrain not in PRETRAININGS:
            raise ValueError(f"method {name!r}: register learner {method.algorithm!r} and pretraining "
                             f"{method.pretrain!r} first")
        catalog.METHODS[name] = method


register(Learner(
    name="mappo", config_field="ppo", make_networks=mappo.make_networks,
    init_actor=lambda env, nets, k: mappo.init_params(env, nets, k)[0],
    init_train_state=_mappo_state, make_train_iteration=mappo.make_train_iteration,
    greedy_policy=mappo.greedy_policy, init_start=mappo.init_params, trains_families=True,
    start_of=lambda ts: Start(ts.actor.params, ts.critic.params, ts.value_norm),
    networks=catalog.NETWORKS, default_network="entity", work_bytes=mappo.work_bytes))
register(Learner(
    name="qmix", config_field="qmix", make_networks=qmix.make_networks,
    init_actor=lambda env, nets, k: qmix.init_params(env, nets, k)["agent"],
    init_train_state=_own_start(qmix.init_train_state), make_train_iteration=qmix.make_train_iteration,
    greedy_policy=qmix.greedy_policy))
register(Learner(
    name="maddpg", config_field="maddpg", make_networks=maddpg.make_networks,
    init_actor=lambda env, nets, k: maddpg.init_params(env, nets, k)[0],
    init_train_state=_own_start(maddpg.init_train_state), make_train_iteration=maddpg.make_train_iteration,
    greedy_policy=maddpg.greedy_policy))
# The clones start from MLPs, where they learned better than entity networks (docs/performance.md).
register(pretraining=Pretraining("none", "none"))
register(pretraining=Pretraining("bc", "BC of the expert", "bctd", network="mlp", run=_bctd(td=False),
                                 uses_teacher=True, work_bytes=bctd.work_bytes))
register(pretraining=Pretraining("bctd", "BCTD of the expert", "bctd", fits_critic=True, network="mlp",
                                 run=_bctd(td=True), uses_teacher=True, work_bytes=bctd.work_bytes))
assert tuple(PRETRAININGS) == catalog.PRETRAINING
assert all(m.algorithm in LEARNERS and m.pretrain in PRETRAININGS for m in catalog.METHODS.values())


def method_name(algorithm: str, pretrain: str) -> str:
    """The name of an (algorithm, pretraining) pair: `bctd_mappo` for MAPPO after BCTD,
    `<pretrain>_<algorithm>` for a pair without one of its own."""
    for name, m in catalog.METHODS.items():
        if (m.algorithm, m.pretrain) == (algorithm, pretrain):
            return name
    return algorithm if pretrain == PRETRAININGS_NONE else f"{pretrain}_{algorithm}"


PRETRAININGS_NONE = catalog.PRETRAINING[0]
"""The pretraining that leaves a learner's start as it is."""


def check(algorithm: str, pretrain: str) -> None:
    """Raise ValueError unless the pair can be trained."""
    if algorithm not in LEARNERS:
        raise ValueError(f"algorithm must be one of {sorted(LEARNERS)}, got {algorithm!r}")
    if pretrain not in PRETRAININGS:
        raise ValueError(f"pretrain must be one of {tuple(PRETRAININGS)}, got {pretrain!r}")
    if PRETRAININGS[pretrain].run is not None and not LEARNERS[algorithm].starts_pretrained:
        able = sorted(n for n, lr in LEARNERS.items() if lr.starts_pretrained)
        raise ValueError(f"{algorithm} cannot start from a pretrained actor and critic; use pretrain "
                         f"{PRETRAININGS_NONE!r} or a learner that can ({', '.join(able)})")
