"""The names the command line offers, defined here once and importing nothing, so that
parsing arguments (and refusing bad ones) does not wait for JAX and MuJoCo to load. The
modules that implement them check at import that their tables carry exactly these names;
`algorithms.registry.register` adds a learner's methods here too.
"""

from typing import NamedTuple


class Method(NamedTuple):
    """A method: a learner and the pretraining it starts from, with its row in Table 2."""

    algorithm: str
    pretrain: str
    label: str
    """Its name in Table 2."""
    paper: tuple[str, str, str, str] | None = None
    """The paper's Table 2 for it (success, episode length, reward, training episodes)."""
    overrides: tuple[str, ...] = ()
    """TrainConfig fields it sets on top of the preset, as dotted overrides
    (`runs/overrides`: `ppo.kl_coef=1.0`): a variant of a learner and pretraining pair."""


METHODS: dict[str, Method] = {
    "maddpg": Method("maddpg", "none", "MADDPG", ("0.00 ± 0.0", "50 ± 0", "−2.7 ± 1", "1000k")),
    "qmix": Method("qmix", "none", "QMIX", ("0.72 ± 0.15", "36.2 ± 2.1", "14.6 ± 3.2", "300k")),
    "mappo": Method("mappo", "none", "MAPPO", ("1.00 ± 0.12", "25.2 ± 1.6", "31.3 ± 3.8", "500k")),
    "apf_mappo": Method("mappo", "bc", "APF + MAPPO", ("1.00 ± 0.08", "20.2 ± 0.8", "31.3 ± 3.5", "150k")),
    "bctd_mappo": Method("mappo", "bctd", "BCTD + MAPPO", ("1.00 ± 0.0", "19.6 ± 0.2", "32.4 ± 1.2", "65k")),
    # Not in the paper (docs/demonstrations.md): from the paper's APF, the critic alone
    # pretrained by TD on an eighth of the demonstrations; and BCTD from the improved APF.
    "td_bctd_mappo": Method("mappo", "bctd", "TD critic (APF) + MAPPO",
                            overrides=("bctd.bc_weight=0.0", "bctd.num_envs=256")),
    "slots_bctd_mappo": Method("mappo", "bctd", "BCTD (improved APF) + MAPPO",
                               overrides=("bctd.teacher=apf_slots", "bctd.num_envs=256")),
}
"""The methods by name, in Table 2's order; algorithms/registry.py holds the learners."""

DEFAULT_METHOD = "bctd_mappo"
"""What `mjx-pursuit train` trains unless told: the paper's method."""

PRETRAINING = ("none", "bc", "bctd")
"""Pretraining from the APF expert before the learner: none, behaviour cloning, BC + TD."""

NETWORKS = ("mlp", "entity")
"""MAPPO's actor and critic: the paper's MLPs on fixed-size inputs, or entity networks that
run on any number of pursuers and obstacles (learning/entity.py)."""

COMBINERS = ("pool", "attention")
"""How an entity network combines the rows of one kind: a masked mean and max, or attention."""

RULES = ("apf", "apf_slots", "random", "chase")
"""The scripted policies (runs/evaluate.py): the paper's APF, the improved APF (slots about
the evader, a vortex round obstacles), uniform random, and chase."""

TABLE_RULES = {"chase": "chase (straight at the evader)", "apf": "APF",
               "apf_slots": "improved APF (slots, vortex)"}
"""The scripted policies that are rows of Table 2, first, with their names there."""

PRESETS = ("smoke", "default", "paper")
"""The training presets (runs/config.py)."""
