"""Every learner as one record of the same shape. The training loop, evaluation, Table 2
and loading a policy use the record and never branch on an algorithm's name.

Pretraining (none, BC or BCTD from the APF expert) is separate from the learner: any
algorithm whose record has `init_pretrain` can start from the pretrained actor and
critic. `METHODS` (mjx_pursuit/catalog.py) names the combinations the CLI and Table 2
know; `apf_mappo` and `bctd_mappo` are the paper's names for MAPPO after BC and BCTD.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

from mjx_pursuit.algorithms import maddpg, mappo, qmix
from mjx_pursuit.catalog import METHODS, PRETRAINING


class Start(NamedTuple):
    """Where a learner starts: its actor and critic parameters and, after BCTD, the value
    normalisation its critic was trained with (None: a fresh one)."""

    actor_params: Any
    critic_params: Any
    value_norm: Any = None


@dataclasses.dataclass(frozen=True)
class Algorithm:
    """What the training loop and evaluation need of a learner. `cfg` is the algorithm's
    own config (the `TrainConfig` field named `config_field`), `nets` its networks."""

    name: str
    config_field: str
    """The TrainConfig field holding its config."""
    make_networks: Callable  # (env, cfg) -> nets
    init_actor: Callable  # (env, nets, key) -> actor params (the template checkpoints restore into)
    init_train_state: Callable  # (env, cfg, key, start: Start | None) -> TrainState
    make_train_epoch: Callable  # (env, cfg) -> jitted TrainState -> (TrainState, metrics)
    greedy_policy: Callable  # (nets, actor_params) -> (states [B], key) -> actions [B, N]
    init_pretrain: Callable | None = None
    """(env, nets, key) -> (actor, critic) parameters that BC / BCTD start from; None for
    a learner that cannot start from a pretrained actor and value critic."""


def _mappo_state(env, cfg, key, start: Start | None):
    if start is None:
        return mappo.init_train_state(env, cfg, key)
    return mappo.init_train_state(env, cfg, key, start.actor_params, start.critic_params, start.value_norm)


ALGORITHMS: dict[str, Algorithm] = {
    "mappo": Algorithm(
        name="mappo", config_field="ppo", make_networks=mappo.make_networks,
        init_actor=lambda env, nets, k: mappo.init_params(env, nets, k)[0],
        init_train_state=_mappo_state, make_train_epoch=mappo.make_train_epoch,
        greedy_policy=mappo.greedy_policy, init_pretrain=mappo.init_params),
    "qmix": Algorithm(
        name="qmix", config_field="qmix", make_networks=qmix.make_networks,
        init_actor=lambda env, nets, k: qmix.init_params(env, nets, k)["agent"],
        init_train_state=lambda env, cfg, k, start: qmix.init_train_state(env, cfg, k),
        make_train_epoch=qmix.make_train_epoch, greedy_policy=qmix.greedy_policy),
    "maddpg": Algorithm(
        name="maddpg", config_field="maddpg", make_networks=maddpg.make_networks,
        init_actor=lambda env, nets, k: maddpg.init_params(env, nets, k)[0],
        init_train_state=lambda env, cfg, k, start: maddpg.init_train_state(env, cfg, k),
        make_train_epoch=maddpg.make_train_epoch, greedy_policy=maddpg.greedy_policy),
}

assert {algorithm for algorithm, _ in METHODS.values()} <= set(ALGORITHMS), "every method's learner is registered"


def method_name(algorithm: str, pretrain: str) -> str:
    """The name of an (algorithm, pretraining) pair: `bctd_mappo` for MAPPO after BCTD,
    `<pretrain>_<algorithm>` for a pair without one of its own."""
    for name, pair in METHODS.items():
        if pair == (algorithm, pretrain):
            return name
    return f"{pretrain}_{algorithm}"


def check(algorithm: str, pretrain: str) -> None:
    """Raise ValueError unless the pair can be trained."""
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm must be one of {sorted(ALGORITHMS)}, got {algorithm!r}")
    if pretrain not in PRETRAINING:
        raise ValueError(f"pretrain must be one of {PRETRAINING}, got {pretrain!r}")
    if pretrain != "none" and ALGORITHMS[algorithm].init_pretrain is None:
        raise ValueError(f"{algorithm} cannot start from a pretrained actor and critic; use pretrain 'none' "
                         "or a learner that can (mappo)")
