"""The names the command line offers, defined here once and importing nothing, so that
parsing arguments (and refusing bad ones) does not wait for JAX and MuJoCo to load. The
modules that implement them check at import that their tables carry exactly these names.
"""

METHODS: dict[str, tuple[str, str]] = {
    "mappo": ("mappo", "none"),
    "apf_mappo": ("mappo", "bc"),
    "bctd_mappo": ("mappo", "bctd"),
    "qmix": ("qmix", "none"),
    "maddpg": ("maddpg", "none"),
}
"""Each method's (algorithm, pretraining); algorithms/registry.py holds the algorithms."""

PRETRAINING = ("none", "bc", "bctd")
"""Pretraining from the APF expert before the learner: none, behaviour cloning, BC + TD."""

NETWORKS = ("mlp", "entity")
"""MAPPO's actor and critic: the paper's MLPs on fixed-size inputs, or entity networks that
run on any number of pursuers and obstacles (learning/entity.py)."""

COMBINERS = ("pool", "attention")
"""How an entity network combines the rows of one kind: a masked mean and max, or attention."""

RULES = ("apf", "random", "chase")
"""The scripted policies (runs/evaluate.py)."""

PRESETS = ("smoke", "default", "paper")
"""The training presets (runs/config.py)."""
