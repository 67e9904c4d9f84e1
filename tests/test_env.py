"""The env: kinematics, MJX against C MuJoCo, shapes, capture, collisions, reward,
determinism, scene edits and errors, and the absence of silent recompilation."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_pursuit.env import apf
from mjx_pursuit.env.config import EnvConfig
from mjx_pursuit.env.pursuit import PursuitEnv, closed_form_blocker
from mjx_pursuit.scene.builder import build_xml, write_scene
from mjx_pursuit.scene.layout import SceneError


def _state(env, pos, vel=None, obstacles=None, t=0):
    """A hand-built EnvState: positions [N+1, 2], velocities, obstacles [M, 3]."""
    s = env.reset(jax.random.PRNGKey(0))
    pos = jnp.asarray(pos, jnp.float32)
    vel = jnp.zeros_like(pos) if vel is None else jnp.asarray(vel, jnp.float32)
    obstacles = s.obstacles if obstacles is None else jnp.asarray(obstacles, jnp.float32)
    t = jnp.asarray(t, jnp.int32)
    return s.replace(pos=pos, vel=vel, obstacles=obstacles, t=t, obs=env.observe(pos, vel, obstacles),
                     global_state=env.global_state(pos, vel, obstacles, t))


@pytest.mark.parametrize("physics", ["mjx", "jax"])
def test_constant_acceleration_matches_paper_kinematics(physics):
    env = PursuitEnv(EnvConfig(physics=physics), check_placement=False)
    pos = jnp.array([[0.1, -0.2], [0.3, 0.3], [-0.4, 0.1], [0.0, 0.5]], jnp.float32)
    vel = jnp.array([[0.2, 0.1], [-0.3, 0.0], [0.0, 0.0], [0.1, -0.2]], jnp.float32)
    acc = jnp.array([[2.0, 0.0], [0.0, -2.0], [1.4, 1.4], [-0.5, 0.3]], jnp.float32)
    new_pos, new_vel = jax.jit(env.move)(pos, vel, acc)
    dt = env.dt
    np.testing.assert_allclose(new_pos, pos + vel * dt + 0.5 * acc * dt**2, atol=1e-6)
    np.testing.assert_allclose(new_vel, vel + acc * dt, atol=1e-6)


def test_speed_cap_and_arena_bounds(jax_env):
    env = jax_env
    rng = np.random.default_rng(0)
    pos = jnp.asarray(rng.uniform(-0.9, 0.9, (4, 2)), jnp.float32)
    vel = jnp.zeros((4, 2), jnp.float32)
    move = jax.jit(env.move)
    lim = env.half - np.asarray(env.radius)[:, None]
    for _ in range(60):  # full acceleration towards a corner: speed saturates, walls hold
        pos, vel = move(pos, vel, jnp.full((4, 2), 2.0))
        speed = np.linalg.norm(np.asarray(vel), axis=1)
        assert np.all(speed <= np.asarray(env.max_speed) + 1e-5)
        assert np.all(np.abs(np.asarray(pos)) <= lim + 1e-6)
    np.testing.assert_allclose(pos, np.broadcast_to(lim, (4, 2)), atol=1e-6)


def test_mjx_matches_c_mujoco_over_many_steps(env):
    """The MJX physics as the env steps it (MJX's accelerations, closed-form update) against
    mj_step (RK4 under the acceleration actuators)."""
    lay = env.layout
    model = env.mj_model
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    pos = rng.uniform(-0.3, 0.3, (lay.n_pursuers + 1, 2)).astype(np.float32)
    vel = np.zeros_like(pos)
    data.qpos[lay.qpos_adr] = pos
    integrate = jax.jit(env._integrate)
    p, v = jnp.asarray(pos), jnp.asarray(vel)
    for _ in range(40):
        acc = rng.uniform(-0.5, 0.5, pos.shape).astype(np.float32)
        data.ctrl[lay.ctrl_adr] = acc * lay.ctrl_per_accel
        mujoco.mj_step(model, data)
        p, v = integrate(p, v, jnp.asarray(acc))
        np.testing.assert_allclose(np.asarray(p), data.qpos[lay.qpos_adr], atol=2e-5)
        np.testing.assert_allclose(np.asarray(v), data.qvel[lay.qvel_adr], atol=2e-5)


def test_closed_form_mjx_update_equals_rk4_step(env):
    """The default scene runs MJX's actuation and acceleration stages on position and
    velocity stages computed once, and the closed-form update; it agrees with one
    `mjx.forward` per step (mjx_integration="forward") and with `mjx.step` (RK4) on the same
    inputs, in states far from the reference pose the stages were computed at."""
    assert env.closed_form and env.constant_stages and closed_form_blocker(env.mj_model) is None
    fwd = PursuitEnv(EnvConfig(mjx_integration="forward"), check_placement=False)
    rk4 = PursuitEnv(EnvConfig(mjx_integration="model"), check_placement=False)
    assert fwd.closed_form and not fwd.constant_stages and not rk4.closed_form
    _assert_steps_agree((env, fwd, rk4), np.random.default_rng(3), trials=5, max_accel=2.0, atol=1e-6)


def _assert_steps_agree(envs, rng, trials: int, max_accel: float, atol: float):
    """Every env's `_integrate` gives the first one's positions and velocities, from random
    states (positions up to 3 from the origin) and commands."""
    steps = [jax.jit(e._integrate) for e in envs]
    for _ in range(trials):
        pos, vel, acc = (jnp.asarray(rng.uniform(-s, s, (4, 2)), jnp.float32) for s in (3.0, 1.0, max_accel))
        first, *others = (step(pos, vel, acc) for step in steps)
        for other in others:
            for a, b in zip(first, other, strict=True):
                np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=atol)


def test_constant_stages_keep_a_constant_bias_force(tmp_path):
    """Gravity along the arena's y axis puts a bias force, the same in every state, on the
    y slide joints: computed once, it still gives the accelerations `mjx.step` does (and
    the step is not the commanded one)."""
    xml = build_xml(3, 4).replace('gravity="0 0 0"', 'gravity="0 -2 0"').replace(' gravity="disable"', '')
    assert 'gravity="0 -2 0"' in xml and 'gravity="disable"' not in xml
    path = tmp_path / "gravity.xml"
    path.write_text(xml)
    env = PursuitEnv(EnvConfig(scene=str(path)), check_placement=False)
    rk4 = PursuitEnv(EnvConfig(scene=str(path), mjx_integration="model"), check_placement=False)
    assert env.constant_stages
    pos, vel, acc = jnp.full((4, 2), 0.7), jnp.full((4, 2), 0.3), jnp.full((4, 2), 0.5)
    (p, v), (p_rk4, v_rk4) = jax.jit(env._integrate)(pos, vel, acc), jax.jit(rk4._integrate)(pos, vel, acc)
    np.testing.assert_allclose(np.asarray(v), np.asarray(v_rk4), atol=1e-6)
    np.testing.assert_allclose(np.asarray(p), np.asarray(p_rk4), atol=1e-6)
    assert abs(float(v[0, 1]) - (0.3 + 0.5 * env.dt)) > 0.1  # gravity acted on y


def _coupled_scene(jacobian: str) -> str:
    """The default scene edited so its mass matrix is not diagonal and its stages do
    something: pursuer1 nested inside pursuer0, an extra unactuated slide joint on a skewed
    axis with armature, a heavier evader, a geared and clamped actuator, a force-limited
    joint, and gravity with a component along the arena's slide axes."""
    import re

    xml = build_xml(3, 4)
    inner = re.search(r'    <body name="pursuer1".*?</body>\n', xml, re.S).group(0)
    xml = xml.replace(inner, "")
    anchor = re.search(r'<geom name="pursuer0" [^>]*/>\n', xml).group(0)
    xml = xml.replace(anchor, anchor + "".join("  " + line + "\n" for line in inner.splitlines()), 1)
    edits = [
        ('<joint name="pursuer0_y" type="slide" axis="0 1 0"/>',
         '<joint name="pursuer0_y" type="slide" axis="0 1 0"/>'
         '<joint name="pursuer0_w" type="slide" axis="1 1 0.3" armature="0.7"/>'),
        ('rgba="0.17 0.63 0.17 1" mass="1"', 'rgba="0.17 0.63 0.17 1" mass="3"'),
        ('<general name="pursuer1_ax" joint="pursuer1_x"/>',
         '<general name="pursuer1_ax" joint="pursuer1_x" gear="2.5" ctrllimited="true" ctrlrange="-1 1"/>'),
        ('<joint name="pursuer2_x" type="slide" axis="1 0 0"/>',
         '<joint name="pursuer2_x" type="slide" axis="1 0 0" actuatorfrcrange="-0.5 0.5"/>'),
        ('gravity="0 0 0"', 'gravity="0.3 -2 -9.81"'), (' gravity="disable"', ''),
        ('jacobian="sparse"', f'jacobian="{jacobian}"'),
    ]
    for old, new in edits:
        assert old in xml, old
        xml = xml.replace(old, new)
    return xml


@pytest.mark.parametrize("jacobian", ["sparse", "dense"])
def test_constant_stages_hold_for_a_coupled_mass_matrix(tmp_path, jacobian):
    """With a non-diagonal mass matrix, armature, gears, clamping and gravity, in MJX's
    sparse and dense layouts alike, the stages C MuJoCo computes once give the steps one
    `mjx.forward` per step and `mjx.step` give."""
    path = tmp_path / "coupled.xml"
    path.write_text(_coupled_scene(jacobian))
    envs = [PursuitEnv(EnvConfig(scene=str(path), mjx_integration=m), check_placement=False)
            for m in ("auto", "forward", "model")]
    assert envs[0].constant_stages and envs[1].closed_form and not envs[2].closed_form
    model, data = envs[0].mj_model, mujoco.MjData(envs[0].mj_model)
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    assert np.abs(full - np.diag(np.diag(full))).max() > 0.5  # coupled, not diagonal
    _assert_steps_agree(envs, np.random.default_rng(0), trials=3, max_accel=3.0, atol=1e-5)


def test_scene_with_damping_steps_rk4_and_matches_c_mujoco(tmp_path):
    """An edited scene whose accelerations depend on velocity (joint damping) falls back
    to `mjx.step` and still follows C MuJoCo; the closed form would not."""
    xml = build_xml(3, 4).replace('<joint name="pursuer0_x" type="slide"',
                                  '<joint name="pursuer0_x" type="slide" damping="3"')
    assert 'damping="3"' in xml
    path = tmp_path / "damped.xml"
    path.write_text(xml)
    env = PursuitEnv(EnvConfig(scene=str(path)), check_placement=False)
    assert not env.closed_form and "damping" in closed_form_blocker(env.mj_model)
    lay, model = env.layout, env.mj_model
    data = mujoco.MjData(model)
    vel = np.full((lay.n_pursuers + 1, 2), 0.5)
    acc = np.full_like(vel, 1.0)
    data.qvel[lay.qvel_adr] = vel
    data.ctrl[lay.ctrl_adr] = acc * lay.ctrl_per_accel
    mujoco.mj_step(model, data)
    pos, new_vel = jax.jit(env._integrate)(jnp.zeros(vel.shape), jnp.asarray(vel, jnp.float32),
                                           jnp.asarray(acc, jnp.float32))
    np.testing.assert_allclose(np.asarray(new_vel), data.qvel[lay.qvel_adr], atol=1e-5)
    np.testing.assert_allclose(np.asarray(pos), data.qpos[lay.qpos_adr], atol=1e-5)
    assert abs(float(new_vel[0, 0]) - (0.5 + 1.0 * env.dt)) > 0.05  # damping acted


@pytest.mark.parametrize("edit,why", [
    (('integrator="RK4"', 'integrator="Euler"'), "integrator"),
    (('<joint name="pursuer1_y" type="slide"', '<joint name="pursuer1_y" type="hinge"'), "slide"),
    (('<general name="evader_ax" joint="evader_x"', '<general name="evader_ax" joint="evader_x" biastype="affine"'),
     "bias"),
    (('<general name="evader_ax" joint="evader_x"', '<general name="evader_ax" joint="evader_x" damping="2"'),
     "actuator damping"),
    (('<joint name="pursuer0_x" type="slide"', '<joint name="pursuer0_x" type="slide" damping="0 3"'), "damping"),
])
def test_closed_form_blockers_name_the_edit(edit, why):
    xml = build_xml(3, 4)
    assert edit[0] in xml
    model = mujoco.MjModel.from_xml_string(xml.replace(*edit))
    assert why in closed_form_blocker(model)


def _np_rep(offset, dist, gain, d0):
    d = np.maximum(dist, 1e-2)
    mag = np.where(dist < d0, gain * (1 / d - 1 / d0) / d**2, 0.0)
    unit = offset / np.maximum(np.linalg.norm(offset, axis=-1, keepdims=True), 1e-6)
    return mag[..., None] * unit


def _np_expert(pos, vel, evader, obst, cfg, half):
    """A NumPy reference of SPEC §3, written loop by loop."""
    n = pos.shape[0]
    forces, actions = np.zeros((n, 2)), np.zeros(n, int)
    dirs = np.array(apf.ACTION_DIRECTIONS)
    for i in range(n):
        f = cfg.k_att * (evader - pos[i])
        for o in obst:
            off = pos[i] - o[:2]
            f += _np_rep(off, np.linalg.norm(off) - o[2], cfg.k_rep, cfg.d0)
        for j in range(n):
            if j != i:
                off = pos[i] - pos[j]
                f += _np_rep(off, np.linalg.norm(off), cfg.k_rep, cfg.agent_repulsion_range)
        for axis in range(2):
            for wall, sign in ((-half, 1.0), (half, -1.0)):
                dist = abs(pos[i, axis] - wall)
                d = max(dist, 1e-2)
                if dist < cfg.d0:
                    f[axis] += sign * cfg.k_rep * (1 / d - 1 / cfg.d0) / d**2
        f -= cfg.k_damp * vel[i]
        forces[i] = f
        actions[i] = 0 if np.linalg.norm(f) < cfg.apf_static_force else 1 + int(np.argmax(dirs[1:] @ f))
    return forces, actions


def test_apf_expert_matches_numpy_reference(jax_env):
    env, cfg = jax_env, jax_env.config
    rng = np.random.default_rng(2)
    expert = jax.jit(env.expert_action)
    force_fn = jax.jit(lambda s: apf.expert_force(
        s.pos[:3], s.vel[:3], s.pos[3], s.obstacles, k_att=cfg.k_att, k_rep=cfg.k_rep, d0=cfg.d0,
        k_damp=cfg.k_damp, agent_range=cfg.agent_repulsion_range, half=env.half))
    for _ in range(30):
        pos = rng.uniform(-0.9, 0.9, (4, 2))
        vel = rng.uniform(-0.7, 0.7, (4, 2))
        obst = np.concatenate([rng.uniform(-0.8, 0.8, (4, 2)), rng.uniform(0.05, 0.08, (4, 1))], 1)
        s = _state(env, pos, vel, obst)
        ref_f, ref_a = _np_expert(pos[:3], vel[:3], pos[3], obst, cfg, env.half)
        np.testing.assert_allclose(np.asarray(force_fn(s)), ref_f, rtol=1e-4, atol=1e-3)
        np.testing.assert_array_equal(np.asarray(expert(s)), ref_a)


def test_evader_flees_pursuers(jax_env):
    env = jax_env
    s = _state(env, [[-0.2, 0.0], [-0.2, 0.1], [-0.2, -0.1], [0.0, 0.0]], obstacles=[[0.5, 0.6, 0.05]] * 4)
    a = env.evader_accel(s, jnp.zeros(()))
    assert a[0] > 0.5 * env.config.evader_max_accel  # pushed away from the pursuers at -x
    assert np.linalg.norm(a) <= env.config.evader_max_accel + 1e-5


@pytest.mark.parametrize("n,m", [(2, 0), (3, 0), (5, 0), (2, 6), (3, 6), (5, 6)])
def test_observation_and_state_shapes(tmp_path, n, m):
    scene = write_scene(tmp_path / f"s{n}{m}.xml", n, m)
    env = PursuitEnv(EnvConfig(scene=str(scene), physics="jax"), check_placement=False)
    s = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    assert s.obs.shape == (n, 6 + 5 * (n - 1) + 3 * m + 5) == (n, env.obs_size)
    assert s.global_state.shape == (5 * (n + 1) + 3 * m + 1,) == (env.state_size,)
    s2 = jax.eval_shape(env.step, s, jax.ShapeDtypeStruct((n,), jnp.int32))
    assert jax.tree.map(lambda a: (a.shape, a.dtype), s2) == jax.tree.map(lambda a: (a.shape, a.dtype), s)


def test_obstacles_beyond_sensing_range_are_zero_padded(jax_env):
    env = jax_env
    obst = [[0.0, 0.5, 0.05], [0.9, -0.9, 0.06], [-0.9, 0.9, 0.07], [0.2, 0.0, 0.08]]
    s = _state(env, [[0.0, 0.0], [0.5, 0.5], [-0.5, -0.5], [0.3, 0.3]], obstacles=obst)
    o = np.asarray(s.obs[0, 16:28]).reshape(4, 3)  # pursuer 0's obstacle block
    np.testing.assert_allclose(o[0], [0.2, 0.0, 0.08], atol=1e-6)  # nearest first
    np.testing.assert_allclose(o[1], [0.0, 0.5, 0.05], atol=1e-6)
    # The two far corners are 1.27 - r > sensing range 1.0 from pursuer 0: zeros.
    np.testing.assert_array_equal(o[2:], 0.0)


def test_capture_collisions_and_reward_terms(jax_env):
    env, cfg = jax_env, jax_env.config
    far = [[0.8, 0.8, 0.05]] * 4
    # Pursuers 0.3 from the evader (capture radius 0.35), all still: capture next step.
    ev = np.array([0.0, 0.0])
    pos = [[0.3, 0.0], [-0.3, 0.0], [0.0, 0.3], ev]
    s = _state(env, pos, obstacles=far, t=9)
    nxt = jax.jit(env.step)(s, jnp.zeros(3, jnp.int32))
    i = nxt.info
    assert bool(i.captured) and bool(nxt.done)
    assert float(i.reward_success) == cfg.r_success
    assert float(i.reward_step) == pytest.approx(-cfg.w_step * 3 * 10 / cfg.max_steps)
    assert int(i.collisions) == 0 and float(i.reward_collide) == 0.0
    # The evader moved (it flees); the track term is w_track * sum(d_prev - d_new).
    assert int(nxt.t) == 0  # auto-reset after capture
    # Collisions: two pursuers 0.1 apart (< 2 d_s), one against an obstacle, none at walls.
    pos = [[0.0, 0.0], [0.1, 0.0], [-0.5, -0.5], [0.6, -0.6]]
    obst = [[-0.5, -0.39, 0.08], [0.8, 0.8, 0.05], [0.8, 0.8, 0.05], [0.8, 0.8, 0.05]]
    hits = env.collisions(jnp.asarray(pos, jnp.float32), jnp.asarray(obst, jnp.float32))
    np.testing.assert_array_equal(np.asarray(hits), [True, True, True])
    hits = env.collisions(jnp.asarray([[0.0, 0.0], [0.2, 0.0], [-0.94, 0.3], [0.6, -0.6]], jnp.float32),
                          jnp.asarray(far, jnp.float32))
    np.testing.assert_array_equal(np.asarray(hits), [False, False, True])  # the wall


def test_pooled_auto_reset_takes_a_pool_member(jax_env):
    """With a pool of starts, a finished episode restarts from one of them (a fresh key,
    this step's reward and totals carried); an unfinished one is stepped as without it."""
    env = jax_env
    far = [[0.8, 0.8, 0.05]] * 4
    s = _state(env, [[0.3, 0.0], [-0.3, 0.0], [0.0, 0.3], [0.0, 0.0]], obstacles=far, t=9)
    pool = env.sample_starts(jax.random.PRNGKey(3), 5)
    a = jnp.zeros(3, jnp.int32)
    nxt = jax.jit(lambda s, a, p: env.step(s, a, starts=p))(s, a, pool)
    ref = jax.jit(env.step)(s, a)  # the same step, fresh start built inside
    assert bool(nxt.done) and int(nxt.t) == 0
    member = [k for k in range(5) if np.allclose(np.asarray(pool.pos[k]), np.asarray(nxt.pos))]
    assert len(member) == 1
    np.testing.assert_array_equal(np.asarray(nxt.obstacles), np.asarray(pool.obstacles[member[0]]))
    np.testing.assert_array_equal(np.asarray(nxt.obs), np.asarray(pool.obs[member[0]]))
    assert not np.array_equal(np.asarray(nxt.key), np.asarray(pool.key[member[0]]))
    assert float(nxt.reward) == pytest.approx(float(ref.reward))
    assert float(nxt.info.episode_return) == pytest.approx(float(ref.info.episode_return))
    # Far from capture: identical to the step without a pool.
    s2 = _state(env, [[0.9, 0.9], [-0.9, 0.9], [0.9, -0.9], [0.0, 0.0]], obstacles=far, t=3)
    with_pool = jax.jit(lambda s, a, p: env.step(s, a, starts=p))(s2, a, pool)
    without = jax.jit(env.step)(s2, a)
    assert not bool(with_pool.done)
    np.testing.assert_allclose(np.asarray(with_pool.pos), np.asarray(without.pos), atol=1e-6)


def test_track_reward_hand_worked(jax_env):
    env, cfg = jax_env, jax_env.config
    # Evader far from all pursuers and walls, no force: it only wanders. Pursuer 0 at rest
    # accelerates right (action 4) towards the evader on the x axis.
    pos = [[-0.6, 0.0], [-0.6, 0.7], [-0.6, -0.7], [0.2, 0.0]]
    s = _state(env, pos, obstacles=[[0.8, 0.8, 0.05]] * 4, t=0)
    s = s.replace(heading=jnp.zeros(()))
    cfg0 = cfg.replace(wander_accel=0.0, wander_turn=0.0)
    env0 = PursuitEnv(cfg0, check_placement=False)
    nxt = jax.jit(env0.step)(s, jnp.array([4, 0, 0], jnp.int32))
    dx = 0.5 * cfg.pursuer_max_accel * env.dt**2  # pursuer 0 moves 0.01 right; evader stays
    assert float(nxt.info.reward_track) == pytest.approx(cfg.w_track * dx, rel=1e-3)
    assert float(nxt.reward) == pytest.approx(cfg.w_track * dx - cfg.w_step * 3 / cfg.max_steps, rel=1e-3)


def test_same_seed_same_rollout(jax_env):
    env = jax_env
    from mjx_pursuit.runs.evaluate import apf_policy, episode_stats

    run = jax.jit(lambda k: episode_stats(env, apf_policy(env), k))
    keys = jax.random.split(jax.random.PRNGKey(3), 16)
    a, b = run(keys), run(keys)
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]))
    c = run(jax.random.split(jax.random.PRNGKey(4), 16))
    assert not np.array_equal(np.asarray(a["reward"]), np.asarray(c["reward"]))


def test_reset_and_step_have_identical_types(env):
    """A dtype or weak-type difference between reset and step would silently recompile."""
    actions = jnp.zeros(env.n_agents, jnp.int32)
    shapes0 = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    shapes1 = jax.eval_shape(env.step, shapes0, actions)
    sig = lambda s: jax.tree.map(lambda a: (a.shape, a.dtype, a.weak_type), s)
    assert sig(shapes0) == sig(shapes1)
    step = jax.jit(env.step)
    s = step(jax.jit(env.reset)(jax.random.PRNGKey(0)), actions)
    s = step(s, actions)
    assert step._cache_size() == 1


def test_obstacles_resampled_without_overlap(jax_env):
    env = jax_env
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(5), 64))
    o, p = np.asarray(states.obstacles), np.asarray(states.pos)
    assert np.asarray(states.placement_ok).all()
    assert np.unique(o[:, 0, 0]).size == 64  # resampled per episode
    cfg = env.config
    for b in range(64):
        for k in range(env.n_obstacles):
            for j in range(k):
                gap = np.linalg.norm(o[b, k, :2] - o[b, j, :2]) - o[b, k, 2] - o[b, j, 2]
                assert gap >= cfg.obstacle_clearance - 1e-5
            assert (np.linalg.norm(p[b] - o[b, k, :2], axis=1) - o[b, k, 2] >= cfg.obstacle_clearance).all()
        assert cfg.obstacle_min_radius - 1e-6 <= o[b, :, 2].min() and o[b, :, 2].max() <= 0.08 + 1e-6


def test_edited_xml_changes_observation(tmp_path):
    base = build_xml(3, 4)
    spec = mujoco.MjSpec.from_string(base)
    spec.worldbody.add_geom(name="obstacle4", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.07, 0.1, 0],
                            contype=0, conaffinity=0)
    path = tmp_path / "edited.xml"
    spec.compile()
    path.write_text(spec.to_xml())
    edited = PursuitEnv(EnvConfig(scene=str(path), physics="jax"))
    default = PursuitEnv(EnvConfig(physics="jax"), check_placement=False)
    assert edited.n_obstacles == 5 and edited.obs_size == default.obs_size + 3
    s = edited.reset(jax.random.PRNGKey(0))
    assert s.obstacles.shape == (5, 3) and float(s.obstacles[4, 2]) <= 0.07 + 1e-6


@pytest.mark.parametrize("remove,message", [
    ('<body name="evader"', "body named 'evader'"),
    ('<geom name="arena"', "geom named 'arena'"),
    ('<joint name="pursuer1_y"', "'pursuer1_y'"),  # MuJoCo itself names it
    ('<general name="pursuer2_ax"', "actuator named 'pursuer2_ax'"),
])
def test_broken_xml_gives_named_error(tmp_path, remove, message):
    xml = build_xml(3, 4)
    xml = xml.replace(remove, remove.replace('name="', 'name="renamed_'))
    path = tmp_path / "broken.xml"
    path.write_text(xml)
    with pytest.raises(SceneError, match=message) as e:
        PursuitEnv(EnvConfig(scene=str(path)))
    assert str(path) in str(e.value)


def test_wrong_kind_and_unparsable_xml(tmp_path):
    path = tmp_path / "box.xml"
    path.write_text(build_xml(3, 4).replace('name="obstacle2" size="0.08 0.1" pos="0.5 -0.25 0.1" type="cylinder"',
                                             'name="obstacle2" size="0.08 0.1 0.1" pos="0.5 -0.25 0.1" type="box"'))
    with pytest.raises(SceneError, match="obstacle2' must be a cylinder"):
        PursuitEnv(EnvConfig(scene=str(path)))
    (tmp_path / "bad.xml").write_text("<mujoco><worldbody>")
    with pytest.raises(SceneError, match="could not load"):
        PursuitEnv(EnvConfig(scene=str(tmp_path / "bad.xml")))
    with pytest.raises(SceneError, match="does not exist"):
        PursuitEnv(EnvConfig(scene=str(tmp_path / "missing.xml")))


def test_obstacles_that_cannot_fit_are_refused(tmp_path):
    path = write_scene(tmp_path / "dense.xml", 3, 30, obstacle_radius=0.2)
    with pytest.raises(ValueError, match="cannot fit"):
        PursuitEnv(EnvConfig(scene=str(path)))


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="capture_radius"):
        EnvConfig(capture_radius=-1.0)
    with pytest.raises(ValueError, match="physics"):
        EnvConfig(physics="bullet")


def test_default_scene_file_is_the_builders_output():
    from mjx_pursuit.scene.layout import DEFAULT_SCENE

    assert DEFAULT_SCENE.read_text() == build_xml(3, 4)
