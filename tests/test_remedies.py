"""The fine-tuning remedies and the teachers: each changes what it claims to change."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pursuit.algorithms import bctd, mappo
from mjx_pursuit.learning.rollout import Transition, unroll

SMALL = dict(num_envs=8, rollout_steps=5, epochs=1, minibatches=1, updates_per_iteration=1, network="mlp",
             hidden=(16,))


def _leaves_equal(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b),
                                                                           strict=True))


@pytest.mark.slow
def test_critic_warmup_leaves_the_actor_untouched_then_lets_it_learn(pass_env):
    cfg = mappo.PPOConfig(**SMALL, critic_warmup_updates=2)
    ts = mappo.init_train_state(pass_env, cfg, jax.random.PRNGKey(0))
    actor0, critic0 = jax.tree.map(np.asarray, (ts.actor.params, ts.critic.params))
    update = jax.jit(mappo.make_update(pass_env, cfg))
    for _ in range(2):
        ts, _ = update(ts, None)
    assert _leaves_equal(ts.actor.params, actor0)
    assert not _leaves_equal(ts.critic.params, critic0)
    ts, _ = update(ts, None)  # the warm-up is over
    assert not _leaves_equal(ts.actor.params, actor0)


def test_actor_learning_rate_ramps_after_the_warmup():
    cfg = mappo.PPOConfig(**SMALL, critic_warmup_updates=2, actor_ramp_updates=4, actor_lr=1e-3)
    actor_tx, _ = mappo.make_optimizers(cfg)
    grads = {"w": jnp.ones(3)}
    state = actor_tx.init(grads)
    steps = []
    for _ in range(8):
        upd, state = actor_tx.update(grads, state)
        steps.append(float(jnp.abs(upd["w"][0])))
    assert steps[:3] == [0.0, 0.0, 0.0]  # two warm-up updates, then the ramp's first step at rate 0
    assert steps[3] < steps[4] < steps[5] < steps[6]
    np.testing.assert_allclose(steps[7], 1e-3, rtol=1e-3)


@pytest.mark.slow
def test_kl_weight_follows_its_schedule_and_holds_the_policy_near_its_start(pass_env):
    """kl_coef * kl_decay**k at update k; with a heavy weight the policy stays closer to the
    actor it started from than the same updates without the term."""
    drift = {}
    for coef in (0.0, 50.0):
        cfg = mappo.PPOConfig(**SMALL, kl_coef=coef, kl_decay=0.8, actor_lr=3e-3, ent_coef=0.0)
        ts = mappo.init_train_state(pass_env, cfg, jax.random.PRNGKey(2))
        update = jax.jit(mappo.make_update(pass_env, cfg))
        weights = []
        for _ in range(6):
            ts, m = update(ts, None)
            weights.append(float(m["kl_weight"]))
        np.testing.assert_allclose(weights, [coef * 0.8**k for k in range(6)], rtol=1e-6)
        drift[coef] = float(m["kl_to_start"])
    assert float(m["kl_loss"]) >= 0.0
    assert drift[50.0] < 0.5 * drift[0.0], drift


def test_guide_horizon_shrinks_linearly():
    cfg = mappo.PPOConfig(**SMALL, guide_steps=10, guide_updates=5)
    assert [int(mappo.guide_horizon(cfg, jnp.asarray(k))) for k in range(7)] == [10, 8, 6, 4, 2, 0, 0]
    assert int(mappo.guide_horizon(mappo.PPOConfig(**SMALL), jnp.asarray(0))) == 0


def test_guide_acts_for_exactly_h_steps(pass_env):
    """From fresh starts, the start actor chooses the actions of each episode's first h
    steps (its greedy ones), and the policy every step after."""
    env, h = pass_env, 3
    cfg = mappo.PPOConfig(**SMALL)
    nets = mappo.make_networks(env, cfg)
    actor, critic = mappo.init_params(env, nets, jax.random.PRNGKey(3))
    guide, _ = mappo.init_params(env, nets, jax.random.PRNGKey(4))
    from mjx_pursuit.learning.losses import ValueNorm

    act = mappo.sample_act(nets, actor, critic, ValueNorm.create(), True, guide, h)
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(5), 8))

    def record(before, a, after):
        greedy = jnp.argmax(nets.actor.apply(guide, before.obs), -1)
        return a.extras.guided, before.t, jnp.all(a.action == greedy, axis=-1)

    _, (guided, t, is_greedy) = jax.jit(lambda s: unroll(jax.vmap(env.step), act, s,
                                                         jax.random.split(jax.random.PRNGKey(6), 8), record))(states)
    np.testing.assert_array_equal(np.asarray(guided), np.asarray(t) < h)
    assert np.asarray(guided).sum(axis=0).tolist() == [h] * 8
    assert np.asarray(is_greedy)[np.asarray(guided)].all()


def test_guided_steps_are_left_out_of_the_policy_loss(pass_env):
    """With every step guided, neither the surrogate nor the entropy bonus sees a step: the
    actor does not move."""
    cfg = mappo.PPOConfig(**SMALL, guide_steps=1000, guide_updates=1000)
    ts = mappo.init_train_state(pass_env, cfg, jax.random.PRNGKey(7))
    actor0 = jax.tree.map(np.asarray, ts.actor.params)
    ts, m = jax.jit(mappo.make_update(pass_env, cfg))(ts, None)
    assert float(m["guided_fraction"]) == 1.0
    assert _leaves_equal(ts.actor.params, actor0)


def test_entropy_target_raises_the_weight_below_it_and_lowers_it_above():
    cfg = mappo.PPOConfig(**SMALL, ent_target=1.0, ent_coef=0.01)
    coef = jnp.asarray(0.01)
    assert float(mappo.adapt_ent_coef(cfg, coef, jnp.asarray(0.5))) > 0.01
    assert float(mappo.adapt_ent_coef(cfg, coef, jnp.asarray(1.5))) < 0.01
    fixed = mappo.PPOConfig(**SMALL)
    assert float(mappo.adapt_ent_coef(fixed, coef, jnp.asarray(0.5))) == pytest.approx(0.01)


def test_successful_episodes_marks_only_the_steps_of_captures():
    # One env, 7 steps: an episode that fails (steps 0-1), one that captures (2-4), one cut
    # off by the rollout's end (5-6).
    done = jnp.array([0, 1, 0, 0, 1, 0, 0], bool)[:, None]
    success = jnp.array([0, 0, 0, 0, 1, 0, 0], bool)[:, None]
    z = jnp.zeros((7, 1))
    tr = Transition(obs=z, global_state=z, action=z, reward=z, done=done, success=success, episode_return=z,
                    episode_length=z)
    np.testing.assert_array_equal(np.asarray(bctd.successful_episodes(tr))[:, 0], [0, 0, 1, 1, 1, 0, 0])


def test_filtered_demonstrations_hold_only_successful_episodes(pass_env):
    """Cloning with filter_success learns from no step of a failed episode: a teacher that
    never captures leaves the actor as it started."""
    env = pass_env
    cfg = bctd.BCTDConfig(num_envs=8, rollout_steps=10, heldout_envs=4, sweeps=2, minibatches=2, filter_success=True)
    nets = mappo.make_networks(env, mappo.PPOConfig(**SMALL))
    a0, c0 = mappo.init_params(env, nets, jax.random.PRNGKey(8))
    still = lambda states, key: jnp.zeros(states.obs.shape[:2], jnp.int32)  # static: never captures
    res = jax.jit(lambda k: bctd.pretrain(env, cfg, nets.actor, nets.critic, a0, c0, k, teacher=still))(
        jax.random.PRNGKey(9))
    assert int(res.expert_successes) == 0
    assert _leaves_equal(res.actor_params, a0)  # unfiltered, the static teacher's actions would be cloned
    assert not _leaves_equal(res.critic_params, c0)  # the critic still fits every step


def test_epsilon_degrades_the_teacher_to_uniform(pass_env):
    env = pass_env
    still = lambda states, key: jnp.zeros(states.obs.shape[:2], jnp.int32)
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(10), 256))
    same = bctd.with_epsilon(still, 0.0, env.n_actions)(states, jax.random.PRNGKey(0))
    assert (np.asarray(same) == 0).all()
    noisy = np.asarray(bctd.with_epsilon(still, 0.5, env.n_actions)(states, jax.random.PRNGKey(0)))
    # Half the agent-steps random: 1/2 + 1/18 of them still the static action.
    assert abs((noisy == 0).mean() - (0.5 + 0.5 / 9)) < 0.05
    assert set(np.unique(noisy)) == set(range(env.n_actions))


def test_teacher_names_a_rule_or_a_run(pass_env, tmp_path):
    from mjx_pursuit.runs.trainer import teacher_policy

    assert callable(teacher_policy(pass_env, "apf_slots"))
    with pytest.raises(ValueError, match="neither a scripted policy"):
        teacher_policy(pass_env, str(tmp_path / "no_such_run"))


def test_bc_weight_zero_pretrains_the_critic_alone(pass_env):
    env = pass_env
    cfg = bctd.BCTDConfig(num_envs=8, rollout_steps=10, heldout_envs=4, sweeps=2, minibatches=2, bc_weight=0.0)
    nets = mappo.make_networks(env, mappo.PPOConfig(**SMALL))
    a0, c0 = mappo.init_params(env, nets, jax.random.PRNGKey(11))
    res = jax.jit(lambda k: bctd.pretrain(env, cfg, nets.actor, nets.critic, a0, c0, k))(jax.random.PRNGKey(12))
    assert _leaves_equal(res.actor_params, a0)
    assert not _leaves_equal(res.critic_params, c0)
