"""Entity networks: the actor is invariant to the order of the entities within a kind,
an absent entity changes nothing whatever its padded values hold, and the parameters do
not depend on the scene's counts."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pursuit.env.observation import ObsLayout, StateLayout
from mjx_pursuit.learning.entity import Combine, EntityActor, EntityCritic, masked_pool
from mjx_pursuit.learning.networks import make_actor_critic

LAYOUT = ObsLayout(n_agents=4, k_obstacles=5, arena_half=1.0)


@pytest.fixture(scope="module", params=["pool", "attention"])
def actor(request):
    net = EntityActor(9, LAYOUT, hidden=(32,), embed=16, combiner=request.param)
    obs = jnp.zeros((LAYOUT.n_agents, LAYOUT.obs_size))
    return jax.jit(net.apply), jax.jit(net.init)(jax.random.PRNGKey(0), obs)  # jitted: one compile each


def _obs(seed: int, absent: int = 0) -> np.ndarray:
    """A random observation [obs_size] in the layout's parts; the last `absent` obstacle
    slots unseen (radius 0)."""
    rng = np.random.default_rng(seed)
    n, k = LAYOUT.n_agents - 1, LAYOUT.k_obstacles
    own = np.concatenate([rng.uniform(-0.8, 0.8, 2), rng.normal(0, 0.3, 2), [0.06, 1.0]])
    others = np.concatenate([rng.uniform(-1, 1, (n, 2)), rng.normal(0, 0.3, (n, 2)), np.full((n, 1), 0.06)], -1)
    obst = np.concatenate([rng.uniform(-1, 1, (k, 2)), rng.uniform(0.05, 0.1, (k, 1))], -1)
    obst[k - absent:] = 0.0
    evader = np.concatenate([rng.uniform(-1, 1, 2), rng.normal(0, 0.3, 2), [0.05]])
    return np.asarray(LAYOUT.join(*(jnp.asarray(x, jnp.float32) for x in (own, others, obst, evader))))


def test_actor_output_ignores_the_order_of_other_pursuers_and_of_obstacles(actor):
    apply, params = actor
    rng = np.random.default_rng(1)
    for seed in range(4):
        obs = _obs(seed)
        own, others, obst, evader = LAYOUT.split(jnp.asarray(obs))
        shuffled = LAYOUT.join(own, others[rng.permutation(len(others))], obst[rng.permutation(len(obst))], evader)
        assert not np.allclose(shuffled, obs)
        np.testing.assert_allclose(apply(params, shuffled), apply(params, jnp.asarray(obs)), atol=1e-5)
    # Not a network that ignores the entities: moving one changes the logits.
    own, others, obst, evader = LAYOUT.split(jnp.asarray(_obs(0)))
    moved = LAYOUT.join(own, others.at[0, :2].add(0.3), obst, evader)
    assert np.abs(apply(params, moved) - apply(params, jnp.asarray(_obs(0)))).max() > 1e-4


def test_an_absent_obstacle_changes_nothing_whatever_its_slot_holds(actor):
    apply, params = actor
    obs = jnp.asarray(_obs(3, absent=2))
    own, others, obst, evader = LAYOUT.split(obs)
    base = apply(params, obs)
    for junk in (1e3, -7.0, 0.5):  # garbage offsets in the unseen slots (radius 0 marks them absent)
        garbage = obst.at[-2:, :2].set(junk)
        np.testing.assert_allclose(apply(params, LAYOUT.join(own, others, garbage, evader)), base, atol=1e-6)
    # And a present obstacle where the slot was empty does change the output.
    filled = obst.at[-1].set(jnp.array([0.1, 0.1, 0.08]))
    assert np.abs(apply(params, LAYOUT.join(own, others, filled, evader)) - base).max() > 1e-4


def test_masked_pool_reads_only_masked_rows():
    h = jnp.array([[1.0, 2.0], [3.0, -4.0], [jnp.nan, jnp.inf]])
    got = masked_pool(h, jnp.array([True, True, False]))
    np.testing.assert_allclose(got, [2.0, -1.0, 3.0, 2.0])
    np.testing.assert_array_equal(masked_pool(h, jnp.zeros(3, bool)), np.zeros(4))


def test_attention_reads_only_masked_rows_and_depends_on_the_query():
    rng = np.random.default_rng(0)
    h, q = jnp.asarray(rng.normal(size=(5, 8)), jnp.float32), jnp.asarray(rng.normal(size=8), jnp.float32)
    mask = jnp.array([True, True, True, False, False])
    net = Combine("attention", heads=2)
    params = net.init(jax.random.PRNGKey(0), h, mask, q)
    base = net.apply(params, h, mask, q)
    junk = h.at[3:].set(1e6)  # absent rows: weight 0, no value
    np.testing.assert_array_equal(net.apply(params, junk, mask, q), base)
    np.testing.assert_allclose(net.apply(params, h[jnp.array([2, 0, 1, 3, 4])], mask, q), base, atol=1e-6)
    np.testing.assert_array_equal(net.apply(params, h, jnp.zeros(5, bool), q), np.zeros(8))
    assert np.abs(net.apply(params, h, mask, -q) - base).max() > 1e-4  # the query steers it
    assert np.abs(net.apply(params, h, mask.at[3].set(True), q) - base).max() > 1e-4


def test_entity_parameters_fit_scenes_of_any_counts():
    """The same parameters apply to envs of other pursuer, obstacle and evader counts,
    actor and critic alike; an MLP's do not."""
    from types import SimpleNamespace

    def env(n, m, k=1):  # what the networks read of an env
        layout = ObsLayout(n_agents=n, k_obstacles=min(m, 3), arena_half=1.0, n_evaders=k)
        state = StateLayout(n, k, m)
        return SimpleNamespace(n_actions=9, obs_layout=layout, obs_size=layout.obs_size, n_agents=n,
                               n_obstacles=m, n_evaders=k, state_layout=state, state_size=state.size)

    def shapes(network, e):
        nets = make_actor_critic(e, (16,), network=network)
        obs, state = jnp.zeros((e.n_agents, e.obs_size)), jnp.zeros(e.state_size)
        key = jax.random.PRNGKey(0)
        return jax.eval_shape(lambda: (nets.actor.init(key, obs), nets.critic.init(key, state)))

    small, large = env(3, 2), env(5, 8)
    assert shapes("entity", small) == shapes("entity", large) == shapes("entity", env(4, 6, k=3))
    assert shapes("mlp", small) != shapes("mlp", large)
    nets = make_actor_critic(large, (16,), network="entity")
    assert isinstance(nets.critic, EntityCritic) and nets.any_counts
    params = jax.jit(nets.critic.init)(jax.random.PRNGKey(0), jnp.zeros(large.state_size))
    # The small scene's state through the large scene's parameters: the critic runs on it.
    small_critic = make_actor_critic(small, (16,), network="entity").critic
    assert np.isfinite(jax.jit(small_critic.apply)(params, jnp.ones(small.state_size)))
