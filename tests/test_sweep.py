"""scripts/sweep.py's config overrides (no training: nothing is compiled here)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import sweep  # noqa: E402

from mjx_pursuit.runs.train import PRESETS  # noqa: E402


def test_overrides_replace_nested_fields_and_keep_the_rest():
    base = PRESETS["paper"]
    cfg = sweep.apply_overrides(base, ["bctd.label_smoothing=0.5", "ppo.num_envs=512", "total_env_steps=3e6",
                                       "ppo.hidden=64/64", "method=mappo"])
    assert cfg.bctd.label_smoothing == 0.5 and cfg.ppo.num_envs == 512 and cfg.total_env_steps == 3_000_000
    assert cfg.ppo.hidden == (64, 64) and cfg.method == "mappo"
    assert cfg.bctd.sweeps == base.bctd.sweeps and cfg.ppo.epochs == base.ppo.epochs and cfg.env == base.env


@pytest.mark.parametrize("item,message", [
    ("env.capture_radius=0.3", "frozen"),
    ("bctd.no_such_field=1", "no field 'no_such_field'"),
    ("nosuch.lr=1", "no field 'nosuch'"),
    ("ppo.num_envs=1.5", "integer"),
    ("bctd.label_smoothing", "FIELD=VALUE"),
    ("bctd.label_smoothing=1.5", "label_smoothing"),  # the config's own validation
])
def test_bad_overrides_are_refused_with_the_reason(item, message):
    with pytest.raises(ValueError, match=message):
        sweep.apply_overrides(PRESETS["paper"], [item])


def test_variant_names_are_checked():
    assert sweep.parse_variant("base:") == ("base", [])
    assert sweep.parse_variant("a:ppo.epochs=8,bctd.sweeps=5") == ("a", ["ppo.epochs=8", "bctd.sweeps=5"])
    with pytest.raises(ValueError, match="NAME"):
        sweep.parse_variant("no colon")
    with pytest.raises(ValueError, match="NAME"):
        sweep.parse_variant("bad/name:ppo.epochs=8")
