"""The off-policy baselines' pieces: the replay buffer, QMIX's mixer and TD target, and
MADDPG's Gumbel-softmax gradient (their training epochs run in test_registry.py)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pursuit.algorithms import maddpg, qmix
from mjx_pursuit.learning import replay

TINY = dict(num_envs=8, rollout_steps=4, buffer_capacity=256, batch_size=32, updates_per_rollout=2,
            learning_starts=32, hidden=(32,), updates_per_iteration=3)


@functools.partial(jax.jit, static_argnums=(0, 1))  # jit: eager dispatch of many small ops is slower
def _sample(env, b, key):
    """b random transitions of `env`'s shapes."""
    n, o, s = env.n_agents, env.obs_size, env.state_size
    k = jax.random.split(key, 6)
    return replay.Sample(
        obs=jax.random.normal(k[0], (b, n, o)), global_state=jax.random.normal(k[1], (b, s)),
        action=jax.random.randint(k[2], (b, n), 0, env.n_actions), reward=jax.random.normal(k[3], (b,)),
        done=jax.random.bernoulli(k[4], 0.2, (b,)), next_obs=jax.random.normal(k[5], (b, n, o)),
        next_global_state=jax.random.normal(k[1], (b, s)))


def test_mixer_is_monotonic(pass_env):
    env = pass_env
    mixer = qmix.Mixer(env.n_agents, 8)
    params = jax.jit(mixer.init)(jax.random.PRNGKey(0), jnp.zeros(env.n_agents), jnp.zeros(env.state_size))
    k_q, k_s = jax.random.split(jax.random.PRNGKey(1))
    q = 5.0 * jax.random.normal(k_q, (256, env.n_agents))
    s = 3.0 * jax.random.normal(k_s, (256, env.state_size))
    grad = jax.jit(jax.vmap(jax.grad(lambda q, s: qmix.mix(mixer, params, q, s))))(q, s)
    assert grad.shape == q.shape
    assert float(grad.min()) >= 0.0 and float(grad.max()) > 0.0


def test_td_target_hand_worked():
    # Two agents, three actions. Online argmax: agent 0 -> action 2, agent 1 -> action 0;
    # the target net's values there are 4 and -1 (not its own maxima 9 and 7).
    q_online = jnp.array([[[0.0, 1.0, 3.0], [2.0, 1.0, 0.0]]])
    q_target = jnp.array([[[9.0, 0.0, 4.0], [-1.0, 7.0, 0.0]]])
    np.testing.assert_allclose(qmix.double_q_next(q_online, q_target), [[4.0, -1.0]])
    # r + gamma (1 - done) Q_tot': 1 + .5 * 3 = 2.5 and, ending the episode, just -2.
    y = qmix.td_target(jnp.array([1.0, -2.0]), jnp.array([False, True]), jnp.array([3.0, 100.0]), 0.5)
    np.testing.assert_allclose(y, [2.5, -2.0])
    assert float(jax.grad(lambda v: qmix.td_target(jnp.ones(1), jnp.zeros(1, bool), v, 0.9).sum())(
        jnp.ones(1))[0]) == 0.0  # a target: no gradient into it


def test_replay_insert_sample_and_wrap_around(pass_env):
    env = pass_env
    buf = replay.init_for_env(env, 10)
    assert buf.capacity == 10 and int(buf.count) == 0
    insert = jax.jit(replay.insert)
    # Tag each transition by its insertion order in the reward: 0..11.
    batches = [_sample(env, 4, jax.random.PRNGKey(i))._replace(reward=jnp.arange(4.0) + 4 * i) for i in range(3)]
    buf = insert(buf, batches[0])
    assert (int(buf.count), int(buf.pointer)) == (4, 4)
    buf = insert(insert(buf, batches[1]), batches[2])  # 12 > 10: the two oldest are overwritten
    assert (int(buf.count), int(buf.pointer)) == (10, 2)
    # Transitions 8..11 went to slots 8, 9, 0, 1: 0..1 (the oldest) are gone.
    np.testing.assert_array_equal(buf.data.reward, [10, 11, 2, 3, 4, 5, 6, 7, 8, 9])
    np.testing.assert_array_equal(buf.data.obs[0], batches[2].obs[2])  # slot 0 holds transition 10
    np.testing.assert_array_equal(buf.data.action[8], batches[2].action[0])
    s = jax.jit(replay.sample, static_argnums=2)(buf, jax.random.PRNGKey(0), 64)
    assert s.obs.shape == (64, env.n_agents, env.obs_size) and s.next_global_state.shape == (64, env.state_size)
    assert s.action.shape == (64, env.n_agents) and s.action.dtype == jnp.int32 and s.done.dtype == jnp.bool_
    assert set(np.asarray(s.reward).tolist()) <= {2, 3, 4, 5, 6, 7, 8, 9, 10, 11}
    # A partly filled buffer samples only what it holds.
    part = insert(replay.init_for_env(env, 10), batches[0])
    assert float(replay.sample(part, jax.random.PRNGKey(1), 64).reward.max()) <= 3
    with pytest.raises(ValueError, match="capacity"):
        replay.insert(buf, _sample(env, 11, jax.random.PRNGKey(0)))


def test_from_rollout_next_observation(pass_env):
    from types import SimpleNamespace

    from mjx_pursuit.learning.rollout import Transition

    env, t, b = pass_env, 2, 3
    n, o, s = env.n_agents, env.obs_size, env.state_size
    obs = jnp.arange(t * b * n * o, dtype=jnp.float32).reshape(t, b, n, o)
    gs = -jnp.arange(t * b * s, dtype=jnp.float32).reshape(t, b, s)
    z = jnp.zeros((t, b))
    tr = Transition(obs=obs, global_state=gs, action=jnp.zeros((t, b, n), jnp.int32),
                    reward=z, done=z.astype(bool), success=z.astype(bool), episode_return=z,
                    episode_length=z.astype(jnp.int32))
    last = SimpleNamespace(obs=obs[0] + 1e6, global_state=gs[0] - 1e6)  # only these two are read
    out = replay.from_rollout(tr, last)
    assert out.obs.shape == (t * b, n, o) and out.action.shape == (t * b, n)
    np.testing.assert_array_equal(out.obs[b:], obs[1])  # [T, B] flattened time-major
    np.testing.assert_array_equal(out.next_obs[:b], obs[1])
    np.testing.assert_array_equal(out.next_obs[b:], last.obs)
    np.testing.assert_array_equal(out.next_global_state[b:], last.global_state)


def test_maddpg_gumbel_softmax_passes_a_gradient():
    # Straight-through is one-hot forward, and both variants pass a gradient (the training
    # epoch's own actor gradient is checked in test_registry.py).
    logits, w = jnp.array([[0.5, -1.0, 2.0]]), jnp.array([1.0, 2.0, 3.0])
    relax = lambda z, st: maddpg.gumbel_softmax(jax.random.PRNGKey(3), z, 0.5, st)
    for straight_through in (True, False):
        g = jax.grad(lambda z, st: (relax(z, st) * w).sum())(logits, straight_through)
        assert float(jnp.abs(g).sum()) > 0.0, straight_through
        y = relax(logits, straight_through)
        np.testing.assert_allclose(y.sum(-1), 1.0, rtol=1e-6)
        if straight_through:
            assert sorted(np.asarray(y)[0].tolist()) == [0.0, 0.0, 1.0]
