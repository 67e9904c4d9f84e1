"""Several evaders (K > 1) and sparse sensing: scene names, the capture rule, what a
capture does to the episode, the reward and the observation, on hand-built states."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import c_mujoco_control_step

from mjx_pursuit.env.config import EnvConfig
from mjx_pursuit.env.pursuit import PursuitEnv
from mjx_pursuit.scene.builder import build_xml, write_scene
from mjx_pursuit.scene.layout import SceneError

FAR = [[0.8, 0.8, 0.1], [0.8, -0.8, 0.1], [-0.8, -0.8, 0.1]]  # out of everyone's way
# Two evaders, each against a wall (north, south) with two pursuers below / above it at
# 30 degrees off the wall: the wall closes the third side, so two pursuers surround it.
S = 0.2 * np.sqrt(3) / 2
AT_WALLS = [[S, 0.75], [-S, 0.75], [S, -0.75], [-S, -0.75], [0.0, 0.85], [0.0, -0.85]]


@pytest.fixture(scope="module")
def env2(tmp_path_factory):
    """4 pursuers, 2 evaders, 3 obstacles; pass-through physics (the rule and the
    bookkeeping do not depend on contacts) and no wandering, so hand-built states stay put."""
    scene = write_scene(tmp_path_factory.mktemp("k2") / "k2.xml", 4, 3, n_evaders=2)
    return PursuitEnv(EnvConfig(scene=str(scene), physics="pass_through", wander_accel=0.0, wander_turn=0.0),
                      check_placement=False)


@pytest.fixture(scope="module")
def step2(env2):
    return jax.jit(env2.step)


def _state(env, pos, captured=(False, False), vel=None, t=0):
    s = jax.jit(env.reset)(jax.random.PRNGKey(0))
    pos = jnp.asarray(pos, jnp.float32)
    vel = jnp.zeros_like(pos) if vel is None else jnp.asarray(vel, jnp.float32)
    obst, cap, t = jnp.asarray(FAR, jnp.float32), jnp.asarray(captured), jnp.asarray(t, jnp.int32)
    return s.replace(pos=pos, vel=vel, obstacles=obst, captured=cap, t=t,
                     obs=env.observe(pos, vel, obst, cap), global_state=env.global_state(pos, vel, obst, t, cap))


def test_scenes_name_one_evader_or_several(env2, tmp_path):
    assert env2.layout.body_names[4:] == ["evader0", "evader1"] and env2.n_evaders == 2
    assert env2.capture_need == 2  # ceil(4 / 2)
    assert env2.obs_size == 6 + 5 * 3 + 3 * 3 + 5 * 2 and env2.state_size == 5 * 6 + 3 * 3 + 1
    s = jax.eval_shape(env2.reset, jax.random.PRNGKey(0))
    assert s.pos.shape == (6, 2) and s.heading.shape == (2,) and s.captured.shape == (2,)
    one = PursuitEnv(EnvConfig(scene=str(write_scene(tmp_path / "k1.xml", 3, 2))), check_placement=False)
    assert one.layout.body_names[3:] == ["evader"] and one.capture_need == 3
    # 'evader' beside numbered evaders is ambiguous; so is a capture group larger than N.
    both = build_xml(3, 2, n_evaders=2).replace('name="evader1"', 'name="evader"', 1)
    (tmp_path / "both.xml").write_text(both)
    with pytest.raises(SceneError, match="beside body 'evader'"):
        PursuitEnv(EnvConfig(scene=str(tmp_path / "both.xml")), check_placement=False)
    with pytest.raises(ValueError, match="capture_pursuers = 5 is more than the scene's 4 pursuers"):
        PursuitEnv(env2.config.replace(capture_pursuers=5), check_placement=False)


def test_each_evader_is_captured_by_its_own_surround(env2):
    caught, near = jax.jit(env2.captures)(jnp.asarray(AT_WALLS, jnp.float32), jnp.asarray(FAR))
    np.testing.assert_array_equal(np.asarray(caught), [True, True])  # two each, the wall closes the side
    np.testing.assert_array_equal(np.asarray(near), [True, True])
    # In the open, two pursuers always leave a side open; three around it close it.
    open_two = np.array([[0.2, 0.0], [-0.2, 0.0], [0.5, 0.5], [-0.5, -0.5], [0.0, 0.0], [0.0, -0.85]])
    caught, near = jax.jit(env2.captures)(jnp.asarray(open_two, jnp.float32), jnp.asarray(FAR))
    np.testing.assert_array_equal(np.asarray(caught), [False, False])
    np.testing.assert_array_equal(np.asarray(near), [True, False])  # enough near evader0, none near evader1
    three = open_two.copy()
    three[:3] = [[0.2, 0.0], [-0.1, 0.17], [-0.1, -0.17]]
    caught, _ = jax.jit(env2.captures)(jnp.asarray(three, jnp.float32), jnp.asarray(FAR))
    np.testing.assert_array_equal(np.asarray(caught), [True, False])
    # A larger capture group: three near evader0 are enough, two at the wall no longer are.
    env3 = PursuitEnv(env2.config.replace(capture_pursuers=3), check_placement=False)
    caught, _ = jax.jit(env3.captures)(jnp.asarray(AT_WALLS, jnp.float32), jnp.asarray(FAR))
    np.testing.assert_array_equal(np.asarray(caught), [False, False])


def test_a_capture_pays_once_stops_the_evader_and_success_needs_every_evader(env2, step2):
    cfg = env2.config
    both = step2(_state(env2, AT_WALLS, t=4), jnp.zeros(4, jnp.int32))
    assert bool(both.done) and bool(both.info.captured) and int(both.info.evaders_captured) == 2
    assert float(both.info.reward_success) == 2 * cfg.r_success  # one bonus per evader
    # Only evader1 surrounded: it is captured, pays one bonus, and the episode goes on.
    apart = np.array(AT_WALLS)
    apart[:2] = [[0.5, 0.3], [-0.5, 0.3]]
    one = step2(_state(env2, apart, t=4), jnp.zeros(4, jnp.int32))
    assert not bool(one.done) and not bool(one.info.captured) and int(one.info.evaders_captured) == 1
    np.testing.assert_array_equal(np.asarray(one.captured), [False, True])
    assert float(one.info.reward_success) == cfg.r_success
    # Already captured, evader1 pays nothing again; it stands still though pursuers are near.
    again = step2(one, jnp.zeros(4, jnp.int32))
    assert float(again.info.reward_success) == 0.0 and not bool(again.done)
    np.testing.assert_allclose(np.asarray(again.pos[5]), np.asarray(one.pos[5]), atol=1e-7)
    assert float(jnp.abs(again.vel[5]).max()) == 0.0
    free = step2(one.replace(captured=jnp.zeros(2, bool)), jnp.zeros(4, jnp.int32))
    assert float(jnp.abs(free.vel[5]).max()) > 0.0  # free, it would have fled
    # Capturing evader0 later ends the episode with success.
    last = step2(_state(env2, AT_WALLS, captured=(False, True), t=8), jnp.zeros(4, jnp.int32))
    assert bool(last.done) and bool(last.info.captured) and float(last.info.reward_success) == cfg.r_success


def test_track_reward_follows_the_nearest_uncaptured_evader(env2, step2):
    cfg = env2.config
    pos = np.array([[0.3, 0.6], [-0.3, -0.6], [0.1, 0.6], [-0.1, -0.6], [0.3, 0.0], [-0.3, 0.0]])
    actions = jnp.array([2, 1, 0, 0], jnp.int32)  # pursuer 0 down, pursuer 1 up, the rest static
    for captured in [(False, False), (True, False)]:
        s = _state(env2, pos, captured=captured)
        nxt = step2(s, actions)
        after = np.asarray(nxt.pos)
        np.testing.assert_allclose(after[4:], pos[4:], atol=1e-6)  # nobody within flee range: evaders stay
        free = [k for k in range(2) if not captured[k]]

        def nearest(p, free=free):
            return np.min(np.linalg.norm(p[:4, None] - p[None, 4:][:, free], axis=-1), axis=1)

        want = cfg.w_track * float(np.sum(nearest(pos) - nearest(after)))
        assert float(nxt.info.reward_track) == pytest.approx(want, rel=1e-4, abs=1e-6)
        assert abs(want) > 0.05


def test_captured_evaders_leave_the_observation_and_the_state(env2):
    s = _state(env2, AT_WALLS, captured=(True, False))
    _, _, _, evaders = env2.obs_layout.split(s.obs)
    np.testing.assert_array_equal(np.asarray(evaders[:, 0]), 0.0)  # a row of zeros: absent
    np.testing.assert_allclose(np.asarray(evaders[:, 1, :2]), np.asarray(s.pos[5] - s.pos[:4]), atol=1e-6)
    radius = np.asarray(s.global_state[4 * 6:5 * 6])
    assert radius[4] == 0.0 and radius[5] > 0.0
    # The expert and chase go for the nearest evader still free.
    np.testing.assert_allclose(np.asarray(env2.targets(s.pos, s.captured)), np.tile(AT_WALLS[5], (4, 1)), atol=1e-6)
    free = np.asarray(env2.targets(s.pos, jnp.zeros(2, bool)))
    np.testing.assert_allclose(free, [AT_WALLS[4]] * 2 + [AT_WALLS[5]] * 2, atol=1e-6)


def test_sparse_sensing_sees_the_nearest_pursuers(tmp_path):
    scene = write_scene(tmp_path / "n6.xml", 6, 0)
    env = PursuitEnv(EnvConfig(scene=str(scene), physics="pass_through", observed_pursuers=2),
                     check_placement=False)
    assert env.obs_layout.n_others == 2 and env.obs_size == 6 + 5 * 2 + 5
    pos = jnp.asarray([[0.0, 0.0], [0.5, 0.0], [0.1, 0.0], [-0.3, 0.0], [0.9, 0.9], [-0.9, 0.9], [0.0, -0.9]])
    obs = env.observe(pos, jnp.zeros_like(pos), jnp.zeros((0, 3)), jnp.zeros(1, bool))
    _, others, _, _ = env.obs_layout.split(obs)
    np.testing.assert_allclose(np.asarray(others[0, :, :2]), [[0.1, 0.0], [-0.3, 0.0]], atol=1e-6)  # nearest first
    np.testing.assert_allclose(np.asarray(others[2, :, :2]), [[-0.1, 0.0], [0.4, 0.0]], atol=1e-6)
    all_seen = PursuitEnv(EnvConfig(scene=str(scene), physics="pass_through", observed_pursuers=9),
                          check_placement=False)
    assert all_seen.obs_layout.n_others == 5  # asking for more than N - 1 sees all, in index order


def test_evaluation_counts_captures_per_episode(env2):
    """`evaders_captured` is the evaders captured per episode (both, where it succeeded),
    not the number of evaders the scene holds."""
    from mjx_pursuit.runs.evaluate import RULES, episode_stats, evaluation_keys, summarize

    stats = jax.device_get(jax.jit(lambda k: episode_stats(env2, RULES["chase"](env2), k))(evaluation_keys(0, 32)))
    captures, success = np.asarray(stats["captures"]), np.asarray(stats["success"])
    assert np.all(captures[success] == 2) and np.all(captures[~success] < 2)
    assert success.any() and (~success).any()
    got = summarize(stats)
    assert got["evaders_captured"]["mean"] == pytest.approx(captures.mean())


def test_sparse_sensing_sees_the_nearest_free_evaders(env2):
    env = PursuitEnv(env2.config.replace(observed_evaders=1), check_placement=False)
    assert env.obs_layout.n_evaders == 1 and env.obs_size == env2.obs_size - 5
    pos = jnp.asarray(AT_WALLS, jnp.float32)  # pursuers 0, 1 near evader0, pursuers 2, 3 near evader1
    for captured, nearest in [((False, False), [4, 4, 5, 5]), ((True, False), [5, 5, 5, 5])]:
        obs = env.observe(pos, jnp.zeros_like(pos), jnp.asarray(FAR), jnp.asarray(captured))
        _, _, _, evaders = env.obs_layout.split(obs)
        np.testing.assert_allclose(np.asarray(evaders[:, 0, :2]), np.asarray(pos[np.array(nearest)] - pos[:4]),
                                   atol=1e-6)
    obs = env.observe(pos, jnp.zeros_like(pos), jnp.asarray(FAR), jnp.ones(2, bool))
    np.testing.assert_array_equal(np.asarray(env.obs_layout.split(obs)[3]), 0.0)  # none left: a zero row


def test_a_swarm_contact_budget_keeps_every_touching_contact(tmp_path):
    """A scene written with `max_contacts` gives MJX's solver that many contact rows in
    place of one per candidate pair, and a crowd of bodies pushed into each other and into
    obstacles moves as C MuJoCo moves it (which keeps every contact it finds)."""
    import mujoco

    from mjx_pursuit.scene.builder import swarm_max_contacts

    n, k, m = 8, 2, 4
    cap = swarm_max_contacts(n, k)
    env = PursuitEnv(EnvConfig(scene=str(write_scene(tmp_path / "swarm.xml", n, m, n_evaders=k, arena_half=0.8,
                                                     max_contacts=cap))), check_placement=False)
    kept = jax.eval_shape(env.physics.contacts, jnp.zeros((n + k, 2)), jnp.zeros((m, 3))).dist.shape
    assert kept == (cap,)  # of 125 pairs
    # Two rows of five bodies driven into each other and into two obstacles between them.
    x = np.linspace(-0.6, 0.6, (n + k) // 2)
    pos = np.concatenate([np.stack([x, np.full_like(x, 0.2)], 1), np.stack([x, np.full_like(x, -0.2)], 1)])
    obstacles = np.asarray([[-0.3, 0.0, 0.1], [0.3, 0.0, 0.1], [2.0, 2.0, 0.1], [-2.0, 2.0, 0.1]], np.float32)
    accel = (np.repeat([[0.0, -2.0], [0.0, 2.0]], (n + k) // 2, axis=0) + 0.5 * np.sin(pos)).astype(np.float32)
    lay, data = env.layout, mujoco.MjData(env.physics.model)
    data.mocap_pos[lay.obstacle_mocap, :2] = obstacles[:, :2]
    data.qpos[lay.qpos_adr] = pos
    move = jax.jit(lambda p, v: env.physics.move(p, v, jnp.asarray(accel), jnp.asarray(obstacles)))
    p, v, touching = jnp.asarray(pos, jnp.float32), jnp.zeros((n + k, 2)), []
    for _ in range(10):
        c_mujoco_control_step(env, data, accel)
        p, v = move(p, v)
        touching.append(data.ncon)
        np.testing.assert_allclose(np.asarray(p), data.qpos[lay.qpos_adr], atol=2e-4)
    assert max(touching) >= 6  # the crowd touches: bodies and obstacles
