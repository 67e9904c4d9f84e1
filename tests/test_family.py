"""Scene families: envs of one batch play different counts of one scene in one compiled
program, and what sits out changes nothing for the rest."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pursuit.env.config import EnvConfig
from mjx_pursuit.env.pursuit import PursuitEnv
from mjx_pursuit.learning.networks import make_actor_critic
from mjx_pursuit.scene.builder import write_scene


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    folder = tmp_path_factory.mktemp("family")
    return str(write_scene(folder / "big.xml", 5, 5, n_evaders=2)), str(write_scene(folder / "big1.xml", 5, 5))


def test_what_sits_out_changes_nothing(env, scenes):
    """A family episode that plays 3 of 5 pursuers and 3 of 5 obstacles steps like the
    default scene (the builder's 3 pursuers and 3 obstacles) itself: the same MJX physics
    with contacts, reward, captures, the evader's noise, and the same entity-actor output
    from its padded observation. (Evaders that sit out: the training test below.)"""
    plain = env  # shared with the env tests: its step is compiled once
    fam = PursuitEnv(plain.config.replace(scene=scenes[1], pursuer_counts=(2, 5), obstacle_counts=(0, 5)),
                     check_placement=False)
    assert fam.is_family and not plain.is_family
    s = jax.jit(plain.reset)(jax.random.PRNGKey(3))
    fs = jax.jit(fam.reset)(jax.random.PRNGKey(0))
    # The family state of the same episode: pursuers 3 and 4 parked, obstacles 3 and 4 absent.
    park = fam.placement.park()
    on = jnp.array([True, True, True, False, False, True])
    pos = jnp.asarray(park[:6]).at[:3].set(s.pos[:3]).at[5].set(s.pos[3])
    obst = jnp.concatenate([s.obstacles, jnp.asarray(np.c_[park[6:8], np.zeros(2)], jnp.float32)])
    captured = jnp.array([False])
    fs = fs.replace(pos=pos, vel=jnp.zeros_like(pos), obstacles=obst, captured=captured, body_on=on,
                    heading=s.heading, key=s.key,
                    obs=jax.jit(fam.observe)(pos, jnp.zeros_like(pos), obst, captured, on),
                    global_state=jax.jit(fam.global_state)(pos, jnp.zeros_like(pos), obst, fs.t, captured, on))
    actor = make_actor_critic(plain, (16,), network="entity").actor
    actor_f = make_actor_critic(fam, (16,), network="entity").actor  # the same parameters, a wider input
    params = jax.jit(actor.init)(jax.random.PRNGKey(1), s.obs)
    act, act_f = jax.jit(actor.apply), jax.jit(actor_f.apply)  # compiled once, not op by op
    np.testing.assert_allclose(act_f(params, fs.obs)[:3], act(params, s.obs), atol=1e-5)
    np.testing.assert_array_equal(np.asarray(fs.obs[3:]), 0.0)  # those sitting out see nothing
    step_plain, step_fam = jax.jit(plain.step), jax.jit(fam.step)
    rng = np.random.default_rng(0)
    for _ in range(15):
        a = jnp.asarray(rng.integers(0, 9, 3), jnp.int32)
        s, fs = step_plain(s, a), step_fam(fs, jnp.concatenate([a, jnp.array([4, 4], jnp.int32)]))
        np.testing.assert_allclose(np.asarray(fs.pos[np.array([0, 1, 2, 5])]), np.asarray(s.pos), atol=1e-4)
        np.testing.assert_array_equal(np.asarray(fs.pos[np.array([3, 4])]), park[[3, 4]])  # parked, untouched
        assert float(fs.reward) == pytest.approx(float(s.reward), abs=1e-3)
        assert int(fs.info.collisions) == int(s.info.collisions)
        assert bool(fs.info.captured) == bool(s.info.captured)
        np.testing.assert_allclose(act_f(params, fs.obs)[:3], act(params, s.obs), atol=1e-3)


@pytest.mark.slow
def test_a_family_trains_an_epoch_with_counts_varying_in_one_batch(scenes, tmp_path):
    """MAPPO (entity networks) on a family, pass-through physics: the counts differ
    across the envs of one batch, the epoch runs to finite numbers, and evaluation reports
    success per count. (BC's and PPO's masked losses are tested on their own.)"""
    from mjx_pursuit.algorithms import mappo
    from mjx_pursuit.runs.config import TrainConfig
    from mjx_pursuit.runs.loop import train
    from mjx_pursuit.runs.trainer import get_trainer

    env_cfg = EnvConfig(scene=scenes[0], physics="pass_through", max_steps=20, pursuer_counts=(2, 5),
                        obstacle_counts=(0, 5), evader_counts=(1, 2))
    cfg = TrainConfig(
        pretrain="none", total_env_steps=16 * 5, eval_episodes=32, final_eval_episodes=32, env=env_cfg,
        ppo=mappo.PPOConfig(num_envs=16, rollout_steps=5, epochs=1, minibatches=1, updates_per_iteration=1,
                            hidden=(16,), network="entity"))
    summary = train(cfg, tmp_path / "run", progress=False)
    tr = get_trainer(cfg)
    states = jax.vmap(tr.env.reset)(jax.random.split(jax.random.PRNGKey(0), 16))
    played = np.asarray(states.body_on[:, :5].sum(-1))
    assert len(set(played.tolist())) > 1  # one batch, several counts
    assert summary["env_steps"] == 80 and np.isfinite(summary["final_eval"]["reward"]["mean"])
    by_count = summary["final_eval"]["success_by_count"]
    assert set(by_count) == {"pursuers", "evaders", "obstacles"}
    assert sum(v["episodes"] for v in by_count["pursuers"].values()) == 32


def test_family_config_is_checked(scenes):
    with pytest.raises(ValueError, match="pursuer_counts = \\(2, 6\\) asks for up to 6 pursuers but scene"):
        PursuitEnv(EnvConfig(scene=scenes[0], pursuer_counts=(2, 6)), check_placement=False)
    with pytest.raises(ValueError, match="evader_counts must be None or a pair"):
        EnvConfig(evader_counts=(0, 2))
    from mjx_pursuit.runs.config import TrainConfig

    with pytest.raises(ValueError, match="a scene family trains with a learner whose losses .*mappo.*; qmix does not"):
        TrainConfig(algorithm="qmix", pretrain="none", env=EnvConfig(pursuer_counts=(2, 3)))


def test_train_scene_family_on_the_command_line(tmp_path, capsys, monkeypatch):
    """--scene-family builds a scene of the largest counts, sets the ranges and leaves no
    scene file behind once the run has its copy; a malformed one is refused in one line."""
    from mjx_pursuit import cli

    got = {}

    def train(cfg, out, **kw):
        got.update(cfg=cfg, env=PursuitEnv(cfg.env, check_placement=False))
        return {}

    monkeypatch.setattr("mjx_pursuit.runs.loop.train", train)
    assert cli.main(["train", "--scene-family", "2-4,1-3,1-2", "--out", str(tmp_path / "f")]) == 0
    env, big = got["cfg"].env, got["env"]
    assert (env.pursuer_counts, env.obstacle_counts, env.evader_counts) == ((2, 4), (1, 3), (1, 2))
    assert (big.n_agents, big.n_obstacles, big.n_evaders) == (4, 3, 2)
    assert not Path(env.scene).exists()
    with pytest.raises(SystemExit) as stop:
        cli.main(["train", "--scene-family", "2-4,1-3", "--out", str(tmp_path / "g")])
    assert stop.value.code == 2 and "three count ranges" in capsys.readouterr().err


def test_losses_leave_out_the_agents_that_sit_out():
    """PPO's and BC's means run over the playing pursuers only: what the others hold,
    however wrong, changes nothing; with every pursuer playing they are the plain means."""
    from mjx_pursuit.learning import losses

    rng = np.random.default_rng(0)
    logits = jnp.asarray(rng.normal(size=(6, 4, 9)), jnp.float32)
    action = jnp.asarray(rng.integers(0, 9, (6, 4)), jnp.int32)
    old, adv = jnp.asarray(rng.normal(size=(6, 4)), jnp.float32), jnp.asarray(rng.normal(size=(6, 4)), jnp.float32)
    mask = jnp.asarray(rng.random((6, 4)) < 0.6)
    junk = jnp.where(mask[..., None], logits, 1e3)
    for fn, args in [(losses.ppo_policy_loss, (action, old, adv, 0.2, 0.01)), (losses.bc_loss, (action, 0.1))]:
        masked = jax.tree.leaves(fn(logits, *args, mask=mask))
        np.testing.assert_allclose(jax.tree.leaves(fn(junk, *args, mask=mask)), masked, rtol=1e-6)
        np.testing.assert_allclose(jax.tree.leaves(fn(logits, *args, mask=jnp.ones_like(mask))),
                                   jax.tree.leaves(fn(logits, *args)), rtol=1e-6)
        assert not np.allclose(jax.tree.leaves(fn(logits, *args)), masked)
