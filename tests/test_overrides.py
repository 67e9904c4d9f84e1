"""Config overrides for sweeps (mjx_pursuit/runs/overrides.py); nothing is compiled here."""

import pytest

from mjx_pursuit.runs.config import PRESETS
from mjx_pursuit.runs.overrides import apply_overrides, parse_variant


def test_overrides_replace_nested_fields_and_keep_the_rest():
    base = PRESETS["paper"]
    cfg = apply_overrides(base, ["bctd.label_smoothing=0.5", "ppo.num_envs=512", "total_env_steps=3e6",
                                 "ppo.hidden=64/64", "pretrain=none", "ppo.value_clip=none", "ppo.value_norm=false"])
    assert cfg.bctd.label_smoothing == 0.5 and cfg.ppo.num_envs == 512 and cfg.total_env_steps == 3_000_000
    assert cfg.ppo.hidden == (64, 64) and cfg.method == "mappo"
    assert cfg.ppo.value_clip is None and cfg.ppo.value_norm is False
    assert cfg.bctd.sweeps == base.bctd.sweeps and cfg.ppo.epochs == base.ppo.epochs and cfg.env == base.env
    assert base.ppo.num_envs == 1024  # the preset itself is untouched


@pytest.mark.parametrize("item,message", [
    ("env.capture_radius=0.3", "frozen"),
    ("env.physics_variant=substeps3", "moves the frozen calibration"),
    ("env.physics_variant=nosuch", "moves the frozen calibration"),
    ("env.mjx_substep=fastest", "mjx_substep"),
    ("bctd.no_such_field=1", "no field 'no_such_field'"),
    ("nosuch.lr=1", "no field 'nosuch'"),
    ("seed.x=1", "no field 'x'"),
    ("ppo=3", "config of its own"),
    ("ppo.num_envs=1.5", "integer"),
    ("ppo.num_envs=inf", "integer"),
    ("ppo.clip=none", "a number"),
    ("ppo.value_norm=maybe", "true or false"),
    ("bctd.label_smoothing", "FIELD=VALUE"),
    ("bctd.label_smoothing=1.5", "label_smoothing"),  # the config's own validation
])
def test_bad_overrides_are_refused_with_the_reason(item, message):
    with pytest.raises(ValueError, match=message):
        apply_overrides(PRESETS["paper"], [item])


def test_how_mjx_steps_the_task_may_be_chosen():
    cfg = apply_overrides(PRESETS["paper"], ["env.physics_variant=contacts12", "env.mjx_substep=rounds"])
    assert (cfg.env.physics_variant, cfg.env.mjx_substep) == ("contacts12", "rounds")
    assert cfg.env.replace(physics_variant="scene", mjx_substep="auto") == PRESETS["paper"].env
    cfg = apply_overrides(PRESETS["paper"], ["env.mjx_impl=warp", "env.warp_envs=65536"])
    assert (cfg.env.mjx_impl, cfg.env.warp_envs) == ("warp", 65536)


def test_variant_names_are_checked():
    assert parse_variant("base:") == ("base", [])
    assert parse_variant("a:ppo.epochs=8,bctd.sweeps=5") == ("a", ["ppo.epochs=8", "bctd.sweeps=5"])
    for bad in ("no colon", "bad/name:ppo.epochs=8", "..:ppo.epochs=8", ":ppo.epochs=8"):
        with pytest.raises(ValueError, match="NAME"):
            parse_variant(bad)


def test_overrides_valid_together_are_accepted_in_either_order():
    """Each alone is refused (512 x 50 steps split into 4 minibatches needs num_envs * 50
    divisible by 4; num_envs=1 breaks it), together they are valid: checked once, after all."""
    base = PRESETS["default"]
    with pytest.raises(ValueError, match="divisible"):
        apply_overrides(base, ["ppo.num_envs=1"])
    for order in (["ppo.num_envs=1", "ppo.minibatches=1"], ["ppo.minibatches=1", "ppo.num_envs=1"]):
        cfg = apply_overrides(base, order)
        assert (cfg.ppo.num_envs, cfg.ppo.minibatches) == (1, 1)
    got = apply_overrides(base, ["ppo.guide_steps=20", "ppo.guide_updates=8"])
    assert (got.ppo.guide_steps, got.ppo.guide_updates) == (20, 8)
