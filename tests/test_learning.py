"""The learning core: GAE, the PPO and BC losses, value normalisation, and BC itself."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pursuit.env.observation import ObsLayout
from mjx_pursuit.learning import losses
from mjx_pursuit.learning.features import feature_size, inverse_distance_features
from mjx_pursuit.learning.networks import make_actor_critic


def test_gae_hand_worked():
    # Two envs, three steps, gamma 0.5, lambda 0.5. Env 0's episode ends at step 1.
    r = jnp.array([[1.0, 0.0], [2.0, 1.0], [0.0, 1.0]])
    v = jnp.array([[0.5, 1.0], [1.0, 1.0], [2.0, 1.0]])
    d = jnp.array([[False, False], [True, False], [False, False]])
    last = jnp.array([4.0, 2.0])
    adv, target = losses.compute_gae(r, v, d, last, gamma=0.5, lam=0.5)
    # Env 0, backwards: t2 delta = 0 + .5*4 - 2 = 0 -> A2 = 0; t1 ends: delta = 2 - 1 = 1 -> A1 = 1;
    # t0: delta = 1 + .5*1 - .5 = 1 -> A0 = 1 + .25*1 = 1.25.
    # Env 1: t2 delta = 1 + .5*2 - 1 = 1 -> A2 = 1; t1 delta = 1 + .5 - 1 = .5 -> A1 = .5 + .25 = .75;
    # t0 delta = 0 + .5 - 1 = -.5 -> A0 = -.5 + .25*.75 = -.3125.
    np.testing.assert_allclose(adv, [[1.25, -0.3125], [1.0, 0.75], [0.0, 1.0]], atol=1e-6)
    np.testing.assert_allclose(target, adv + v, atol=1e-6)


def test_ppo_policy_loss_terms():
    logits = jnp.log(jnp.array([[0.5, 0.25, 0.25], [0.2, 0.6, 0.2]]))
    action = jnp.array([0, 1])
    # Old probabilities 0.25 and 0.6: ratios 2.0 (clipped to 1.2 for a positive advantage) and 1.0.
    old = jnp.log(jnp.array([0.25, 0.6]))
    adv = jnp.array([1.0, -2.0])
    loss, m = losses.ppo_policy_loss(logits, action, old, adv, clip=0.2, ent_coef=0.0)
    assert float(m["policy_loss"]) == pytest.approx(-(1.2 * 1.0 + 1.0 * -2.0) / 2, abs=1e-6)
    assert float(m["clip_fraction"]) == pytest.approx(0.5)
    ent = -(0.5 * np.log(0.5) + 2 * 0.25 * np.log(0.25) + 0.6 * np.log(0.6) + 2 * 0.2 * np.log(0.2)) / 2
    assert float(m["entropy"]) == pytest.approx(ent, abs=1e-5)
    loss_e, _ = losses.ppo_policy_loss(logits, action, old, adv, clip=0.2, ent_coef=0.1)
    assert float(loss_e) == pytest.approx(float(loss) - 0.1 * ent, abs=1e-5)
    # A negative advantage with ratio below 1 - clip takes the unclipped, more pessimistic term.
    loss_n, _ = losses.ppo_policy_loss(logits[:1], action[:1], jnp.log(jnp.array([0.9])), jnp.array([-1.0]),
                                       clip=0.2, ent_coef=0.0)
    assert float(loss_n) == pytest.approx(0.8, abs=1e-6)  # -min(r A, clip(r) A) = -min(-.556, -.8)


def test_value_loss_clipping():
    target = jnp.array([1.0])
    assert float(losses.value_loss(jnp.array([0.0]), None, target, None)) == pytest.approx(0.5)
    # Clipped around old 0.0 with clip 0.2: max((0.9-1)^2, (0.2-1)^2) / 2.
    assert float(losses.value_loss(jnp.array([0.9]), jnp.array([0.0]), target, 0.2)) == pytest.approx(0.32)


def test_value_norm_tracks_mean_and_std():
    vn = losses.ValueNorm.create(beta=0.9)
    rng = np.random.default_rng(0)
    for _ in range(200):
        vn = vn.update(jnp.asarray(rng.normal(5.0, 2.0, 512), jnp.float32))
    mean, std = vn.stats()
    assert float(mean) == pytest.approx(5.0, abs=0.1) and float(std) == pytest.approx(2.0, abs=0.1)
    x = jnp.array([1.0, 7.0])
    np.testing.assert_allclose(vn.denormalize(vn.normalize(x)), x, rtol=1e-5)


def test_bc_loss_and_accuracy():
    logits = jnp.array([[3.0, 0.0, 0.0], [0.0, 0.0, 3.0]])
    loss, acc = losses.bc_loss(logits, jnp.array([0, 1]))
    assert float(acc) == 0.5
    assert float(loss) == pytest.approx(-(jax.nn.log_softmax(logits[0])[0] + jax.nn.log_softmax(logits[1])[1]) / 2)
    # Smoothing 0.3 over 3 actions: target (0.8, 0.1, 0.1) for action 0.
    smooth, _ = losses.bc_loss(logits[:1], jnp.array([0]), smoothing=0.3)
    expected = -(jnp.array([0.8, 0.1, 0.1]) * jax.nn.log_softmax(logits[0])).sum()
    assert float(smooth) == pytest.approx(float(expected), rel=1e-5)


@pytest.mark.slow
def test_behaviour_cloning_learns_the_expert(pass_env):
    """The `default` preset's BC(+TD) pretraining (slow: 2048 x 100 expert steps): the
    actor agrees with APF on more than 90 % of held-out expert states, and the TD critic
    fits its targets. The default run checks pretraining on the smoke run instead."""
    from mjx_pursuit.algorithms import bctd, mappo

    env = pass_env
    cfg = bctd.BCTDConfig(num_envs=2048, rollout_steps=100, heldout_envs=256, sweeps=25, minibatches=200)
    nets = make_actor_critic(env, (100, 100, 100))
    a0, c0 = mappo.init_params(env, nets, jax.random.PRNGKey(0))
    res = jax.jit(lambda a, c, k: bctd.pretrain(env, cfg, nets.actor, nets.critic, a, c, k))(
        a0, c0, jax.random.PRNGKey(1))
    h = jax.device_get(res.history)
    assert h["heldout_accuracy"][-1] > 0.9, h["heldout_accuracy"]
    # The smoothed target's own entropy is the loss's floor; most of the way down to it.
    a, n = cfg.label_smoothing, env.n_actions
    p = np.array([1 - a + a / n] + [a / n] * (n - 1))
    floor = -(p * np.log(p)).sum()
    assert h["bc_loss"][-1] - floor < 0.3 * (h["bc_loss"][0] - floor)
    assert h["value_loss"][-1] < h["value_loss"][0]  # the TD critic fits its targets


def test_raw_observation_actor_still_builds(pass_env):
    """obs_features=False gives the paper's plain input (observation + agent id)."""

    raw = make_actor_critic(pass_env, (8,), obs_features=False)
    feat = make_actor_critic(pass_env, (8,))
    obs = jnp.zeros((pass_env.n_agents, pass_env.obs_size))
    p_raw = jax.eval_shape(raw.actor.init, jax.random.PRNGKey(0), obs)  # shapes are what is checked
    p_feat = jax.eval_shape(feat.actor.init, jax.random.PRNGKey(0), obs)
    k_raw = p_raw["params"]["MLP_0"]["Dense_0"]["kernel"].shape[0]
    k_feat = p_feat["params"]["MLP_0"]["Dense_0"]["kernel"].shape[0]
    assert k_raw == pass_env.obs_size + pass_env.n_agents
    assert k_feat == k_raw + feature_size(pass_env.obs_layout)


def test_bfloat16_networks_keep_float32_parameters_and_outputs(pass_env):
    """compute_dtype="bfloat16": the same parameters (float32) give float32 outputs that
    agree with the float32 networks to bfloat16's precision; a bad dtype is refused."""
    from mjx_pursuit.algorithms import mappo

    f32 = make_actor_critic(pass_env, (32, 32))
    bf16 = make_actor_critic(pass_env, (32, 32), compute_dtype="bfloat16")
    s = jax.tree.map(lambda x: x[0], pass_env.batch_reset(jax.random.split(jax.random.PRNGKey(0), 8)))
    a, c = jax.jit(lambda k: mappo.init_params(pass_env, f32, k))(jax.random.PRNGKey(1))
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves((a, c)))
    for net, params, x in ((f32.actor, a, s.obs), (f32.critic, c, s.global_state)):
        other = bf16.actor if net is f32.actor else bf16.critic
        hi, lo = jax.jit(net.apply)(params, x), jax.jit(other.apply)(params, x)
        assert lo.dtype == jnp.float32
        np.testing.assert_allclose(np.asarray(lo), np.asarray(hi), atol=0.05 * float(jnp.abs(hi).max()) + 1e-3)
        assert not np.array_equal(np.asarray(lo), np.asarray(hi))  # it did compute in bfloat16
    with pytest.raises(ValueError, match="compute_dtype"):
        mappo.PPOConfig(compute_dtype="float16")


def test_actor_on_its_prebuilt_input_is_the_actor(pass_env):
    """The update and BC build the actor's input once and pass it with built=True: in
    both compute dtypes the logits are exactly those of the MLP on the float32 input built
    per call (the actor before the change), the parameters keep their names (checkpoints
    still load), and the stored input is observation, features and id, in the compute
    dtype (bfloat16 halves what an update gathers)."""
    from mjx_pursuit.algorithms import mappo
    from mjx_pursuit.learning.networks import MLP, agent_input

    obs = pass_env.batch_reset(jax.random.split(jax.random.PRNGKey(0), 8)).obs  # [8, N, O]
    n, o = obs.shape[-2:]
    for dtype in ("float32", "bfloat16"):
        actor = make_actor_critic(pass_env, (16, 16), compute_dtype=dtype).actor
        params = actor.init(jax.random.PRNGKey(1), obs[0])
        assert set(params["params"]) == {"MLP_0"}
        x = actor.input(obs)
        assert x.dtype == mappo.COMPUTE_DTYPES[dtype]
        assert x.shape == obs.shape[:-1] + (o + feature_size(pass_env.obs_layout) + n,)
        per_call = MLP((16, 16), pass_env.n_actions, out_scale=0.01, dtype=actor.dtype).apply(
            {"params": params["params"]["MLP_0"]}, agent_input(obs, pass_env.obs_layout))
        for logits in (actor.apply(params, x, built=True), actor.apply(params, obs)):
            np.testing.assert_array_equal(np.asarray(logits), np.asarray(per_call))


def test_inverse_distance_features_hand_worked():
    """One pursuer alone (N = 1, no obstacles) at (0.5, 0) in a half-side-1 arena: the
    east wall is 0.5 away (unit +x), the west wall 1.5 (unit -x); the evader at offset
    (0, 2.04) with radius 0.04 has its surface 2 away (unit +y). With radius 0 it is absent."""
    layout = ObsLayout(n_agents=1, k_obstacles=0, arena_half=1.0)
    obs = jnp.array([0.5, 0.0, 0.0, 0.0, 0.06, 1.0, 0.0, 2.04, 0.0, 0.0, 0.04])
    f = np.asarray(inverse_distance_features(obs, layout)).reshape(layout.n_entities, 3, 2)
    c = lambda x: np.sign(x) * np.log1p(np.abs(x))  # noqa: E731
    evader, west, east = f[0], f[1], f[2]
    np.testing.assert_allclose(evader[:, 1], c(np.array([2.0, 4.0, 8.0]) ** -1), rtol=1e-5)
    np.testing.assert_allclose(evader[:, 0], 0.0, atol=1e-7)
    np.testing.assert_allclose(east[:, 0], c(np.array([0.5, 0.25, 0.125]) ** -1), rtol=1e-5)
    np.testing.assert_allclose(west[:, 0], -c(np.array([1.5, 1.5**2, 1.5**3]) ** -1), rtol=1e-5)
    gone = np.asarray(inverse_distance_features(obs.at[-1].set(0.0), layout)).reshape(layout.n_entities, 3, 2)
    np.testing.assert_array_equal(gone[0], 0.0)
    np.testing.assert_array_equal(gone[1:], f[1:])


def test_fresh_train_state_can_be_donated(pass_env):
    """The compiled epoch donates its TrainState; two leaves sharing one buffer would fail
    at the first epoch of `mappo` from scratch (seen: 'donate the same buffer twice')."""
    from mjx_pursuit.algorithms import mappo

    ts = mappo.init_train_state(pass_env, mappo.PPOConfig(num_envs=4), jax.random.PRNGKey(0))
    leaves = jax.tree.leaves(ts)
    pointers = [x.unsafe_buffer_pointer() for x in leaves]
    assert len(set(pointers)) == len(pointers)


def test_over_seeds_is_vmap_and_one_seed_is_the_function_itself():
    """A run's programs map over the seed axis [K]; one seed skips vmap but must compute the
    same rows, through a scan and a random draw, and pass an absent input (None) through."""
    from mjx_pursuit.runs.trainer import over_seeds

    def f(x, key, nothing):
        total, ys = jax.lax.scan(lambda c, v: (c + v, c * v), 0.0, x)
        return {"y": ys + jax.random.normal(key, x.shape), "total": total, "nothing": nothing}

    x = jnp.arange(6.0).reshape(2, 3)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    both = jax.jit(over_seeds(f, 2))(x, keys, None)
    assert both["total"].shape == (2,) and both["nothing"] is None
    for i in range(2):
        one = jax.jit(over_seeds(f, 1))(x[i:i + 1], keys[i:i + 1], None)
        assert one["total"].shape == (1,) and one["nothing"] is None
        for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(both), strict=True):
            np.testing.assert_allclose(a, b[i:i + 1], rtol=1e-6)
