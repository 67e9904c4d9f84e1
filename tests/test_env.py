"""The env: contacts that block (against C MuJoCo, penetration, sliding, long rollouts),
the surround rule, collisions, reward, determinism, scene edits and strict reading."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import assert_steps_as_c_mujoco

from mjx_pursuit.env import apf
from mjx_pursuit.env.config import CALIBRATED_VARIANTS, EnvConfig
from mjx_pursuit.env.observation import ACCELERATOR_RANK_LIMIT, RANK_LIMIT, nearest
from mjx_pursuit.env.pursuit import PursuitEnv, autoreset
from mjx_pursuit.env.rules import surrounded
from mjx_pursuit.scene.builder import build_xml, write_scene
from mjx_pursuit.scene.layout import SceneError

# A quarter of a pursuer's radius: the penetration bound the contact parameters are chosen for.
MAX_PENETRATION = 0.015
# MJX collides spheres with boxes by its convex routine, which reports no distance until the
# shapes overlap, so the contact margin does not act early: up to one substep of travel at
# full speed (1.0 x 0.02).
MAX_PENETRATION_CONVEX = 0.025
FAR = [[0.8, 0.8, 0.1], [0.8, -0.8, 0.1], [-0.8, -0.8, 0.1]]  # the default scene's 3 obstacles, out of the way


_RESETS, _STEPS = {}, {}


def _step(env):
    """One compiled `env.step` per env, shared by the tests of single hand-built states."""
    if id(env) not in _STEPS:
        _STEPS[id(env)] = (env, jax.jit(env.step))
    return _STEPS[id(env)][1]


def _state(env, pos, vel=None, obstacles=None, t=0):
    """A hand-built EnvState: positions [N+1, 2], velocities, obstacles [M, 3]."""
    if id(env) not in _RESETS:  # one compiled reset per env, not an eager placement scan per call
        _RESETS[id(env)] = (env, jax.jit(env.reset)(jax.random.PRNGKey(0)))
    s = _RESETS[id(env)][1]
    pos = jnp.asarray(pos, jnp.float32)
    vel = jnp.zeros_like(pos) if vel is None else jnp.asarray(vel, jnp.float32)
    obstacles = s.obstacles if obstacles is None else jnp.asarray(obstacles, jnp.float32)
    t = jnp.asarray(t, jnp.int32)
    return s.replace(pos=pos, vel=vel, obstacles=obstacles, t=t, obs=env.observe(pos, vel, obstacles, s.captured),
                     global_state=env.global_state(pos, vel, obstacles, t, s.captured))


def _box_scene(tmp_path):
    """The default scene with obstacle0 a box of half sides 0.1 x 0.05, written by hand."""
    xml = build_xml()
    old = '<geom name="obstacle0" size="0.1 0.1" type="cylinder"'
    assert old in xml
    path = tmp_path / "box.xml"
    path.write_text(xml.replace(old, '<geom name="obstacle0" size="0.1 0.05 0.1" type="box"'))
    return str(path)


def _drive(env, start, vel, accel, obstacles, steps):
    """Positions [steps, N + 1, 2] of the bodies under a held command, from `start`."""
    move = jax.jit(lambda p, v: env.physics.move(p, v, accel, obstacles))
    p, v, out = jnp.asarray(start, jnp.float32), jnp.asarray(vel, jnp.float32), []
    for _ in range(steps):
        p, v = move(p, v)
        out.append(np.asarray(p))
    return np.stack(out)


# Pursuer 0 heads right at full acceleration; the others and the evader sit in corners.
_PARKED = [[-0.85, 0.85], [-0.85, -0.85], [0.85, 0.85]]


@pytest.mark.parametrize("shape", ["cylinder", pytest.param("box", marks=pytest.mark.slow)])
def test_pursuer_stops_at_an_obstacle_and_slides_past_it(env, tmp_path, shape):
    """Driven straight at obstacle0 it stops at the surface (the cylinder collides as a
    capsule; the box as MuJoCo collides boxes); driven along a line that grazes it, it
    slides round and goes on."""
    e = env if shape == "cylinder" else PursuitEnv(EnvConfig(scene=_box_scene(tmp_path)), check_placement=False)
    obst = jnp.asarray([[0.3, 0.0, 0.1]] + FAR[1:], jnp.float32)
    half_x = 0.1  # the surface facing the pursuer: the cylinder's radius, the box's half side
    accel = jnp.asarray([[2.0, 0.0], [0, 0], [0, 0], [0, 0]], jnp.float32)
    r = float(e.radius[0])
    for y0 in (0.0, 0.03):  # head on, and slightly off centre (still on a box's flat face)
        traj = _drive(e, [[-0.4, y0], *_PARKED], jnp.zeros((4, 2)), accel, obst, 25)
        if shape == "cylinder":
            gap = np.linalg.norm(traj[:, 0] - np.array([0.3, 0.0]), axis=1) - 0.1 - r  # < 0: penetration
        else:
            gap = (0.3 - half_x) - (traj[:, 0, 0] + r)
        bound = MAX_PENETRATION if shape == "cylinder" else MAX_PENETRATION_CONVEX
        assert gap.min() > -bound, (shape, y0, gap.min())
        if shape == "box" or y0 == 0.0:
            assert gap[-1] < 0.02 and traj[-1, 0, 0] < 0.3  # it got there and stays there, blocked
    # At an angle: the cylinder aimed 0.12 off its centre line (inside its reach 0.1 + r),
    # the box's flat face hit by a drive up and to the right; each slides round and goes on.
    y0, drive = (0.12, [2.0, 0.0]) if shape == "cylinder" else (-0.03, [1.9, 0.6])
    accel = jnp.asarray([drive, [0, 0], [0, 0], [0, 0]], jnp.float32)
    traj = _drive(e, [[-0.4, y0], *_PARKED], jnp.zeros((4, 2)), accel, obst, 25)
    assert traj[-1, 0, 0] > 0.6  # went past the obstacle
    touched = (0.3 - half_x) - (traj[:, 0, 0] + r) < 0.02
    assert touched.any() and traj[:, 0, 1].max() > 0.05 + r  # on its surface, then round it
    if shape == "cylinder":
        dist = np.linalg.norm(traj[:, 0] - np.array([0.3, 0.0]), axis=1) - 0.1 - r
        assert dist.min() > -MAX_PENETRATION


def test_mjx_with_contacts_matches_c_mujoco(env):
    """The env's MJX substeps against C MuJoCo's mj_step on the same model and states,
    control step by control step, with bodies pressed into obstacles, walls and each other."""
    assert_steps_as_c_mujoco(env)


# Slow: the penetration bound is checked for every physics variant in the default set (tests/test_physics.py).
@pytest.mark.slow
def test_long_random_rollout_never_ends_inside_an_obstacle_or_outside_the_arena(env):
    """64 envs, 100 steps of random actions (past the episode's end: `step` never resets):
    after every step no body is deeper than the bound inside an obstacle, a wall or
    another body."""
    from mjx_pursuit.learning.rollout import policy_act, unroll

    batch, steps = 64, 100
    keys = jax.random.split(jax.random.PRNGKey(7), batch)
    act = policy_act(lambda s, k: jax.random.randint(k, (batch, env.n_agents), 0, env.n_actions))
    record = lambda before, a, after: (after.pos, before.obstacles)
    _, (pos, obst) = jax.jit(lambda k0, ks: unroll(jax.vmap(env.step), act, jax.vmap(env.reset)(k0), ks, record))(
        keys, jax.random.split(jax.random.PRNGKey(9), steps))
    pos, obst, r = np.asarray(pos), np.asarray(obst), np.asarray(env.radius)
    to_obst = np.linalg.norm(pos[:, :, :, None] - obst[:, :, None, :, :2], axis=-1) - obst[:, :, None, :, 2]
    assert (to_obst - r[:, None]).min() > -MAX_PENETRATION
    assert (env.half - np.abs(pos) - r[:, None]).min() > -MAX_PENETRATION
    pair = np.linalg.norm(pos[:, :, :, None] - pos[:, :, None], axis=-1) - (r[:, None] + r[None])
    pair[:, :, np.arange(4), np.arange(4)] = np.inf
    assert pair.min() > -2 * MAX_PENETRATION  # two moving bodies close at up to 1.8
    assert (to_obst - r[:, None]).min() < 0.02  # bodies did reach obstacles


def test_speed_is_capped_and_walls_hold(env):
    traj = []
    p, v = jnp.asarray([[0.5, 0.5], [-0.5, 0.5], [0.5, -0.5], [-0.5, -0.5]], jnp.float32), jnp.zeros((4, 2))
    obst = jnp.asarray([[-0.8, -0.8, 0.1]] * env.n_obstacles, jnp.float32)
    move = jax.jit(lambda p, v: env.physics.move(p, v, jnp.full((4, 2), 2.0), obst))
    for _ in range(40):  # full acceleration towards the corner (1, 1)
        p, v = move(p, v)
        assert np.all(np.linalg.norm(np.asarray(v), axis=1) <= np.asarray(env.max_speed) + 1e-4)
        traj.append(np.asarray(p))
    assert (env.half - np.abs(np.stack(traj)) - np.asarray(env.radius)[:, None]).min() > -MAX_PENETRATION
    assert np.asarray(p).min() > 0.5  # all of them pressed into the corner region


@pytest.mark.parametrize("pursuers,obstacles,expect,near", [
    ([[0.2, 0.0], [-0.1, 0.17], [-0.1, -0.17]], [], True, True),  # three at 120 degrees
    ([[0.2, 0.05], [0.2, -0.05], [0.15, 0.1]], [], False, True),  # all on one side
    ([[0.0, 0.2], [0.0, -0.2], [0.1, 0.1]], [], False, True),  # two opposite: a 180-degree gap
    ([[0.2, 0.0], [-0.1, 0.17], [-0.1, -0.17]], [], False, False),  # checked with a small radius below
    ([[0.0, 0.2], [0.0, -0.2], [0.1, 0.1]], [[-0.25, 0.0, 0.1]], True, True),  # an obstacle closes the open side
    ([[0.0, 0.2], [0.0, -0.2], [0.1, 0.1]], [[-0.6, 0.0, 0.1]], False, True),  # too far to close it
])
def test_surround_rule(pursuers, obstacles, expect, near):
    radius = 0.35 if near else 0.1
    evader = jnp.zeros(2)
    obst = jnp.asarray(obstacles or [[5.0, 5.0, 0.1]], jnp.float32)
    assert bool(surrounded(evader, jnp.asarray(pursuers, jnp.float32), obst, 1.0, radius)) is expect


def test_a_wall_closes_the_open_side():
    pursuers = jnp.asarray([[0.8, 0.2], [0.8, -0.2], [0.7, 0.05]], jnp.float32)  # evader 0.1 from the east wall
    evader, far = jnp.asarray([0.9, 0.0]), jnp.asarray([[-5.0, -5.0, 0.1]])
    assert bool(surrounded(evader, pursuers, far, 1.0, 0.35))
    assert not bool(surrounded(evader - jnp.asarray([0.5, 0.0]), pursuers - jnp.asarray([0.5, 0.0]), far, 1.0, 0.35))


def _np_rep(offset, dist, gain, d0):
    d = np.maximum(dist, 1e-2)
    mag = np.where(dist < d0, gain * (1 / d - 1 / d0) / d**2, 0.0)
    unit = offset / np.maximum(np.linalg.norm(offset, axis=-1, keepdims=True), 1e-6)
    return mag[..., None] * unit


def _np_expert(pos, vel, evader, obst, cfg, half):
    """A NumPy reference of the expert of docs/task.md, written loop by loop."""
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


def test_apf_expert_matches_numpy_reference(pass_env):
    env, cfg = pass_env, pass_env.config
    rng = np.random.default_rng(2)
    expert = jax.jit(env.expert_action)
    force_fn = jax.jit(lambda s: apf.expert_force(
        s.pos[:3], s.vel[:3], s.pos[3], s.obstacles, k_att=cfg.k_att, k_rep=cfg.k_rep, d0=cfg.d0,
        k_damp=cfg.k_damp, agent_range=cfg.agent_repulsion_range, half=env.half))
    for _ in range(30):
        pos = rng.uniform(-0.9, 0.9, (4, 2))
        vel = rng.uniform(-0.7, 0.7, (4, 2))
        obst = np.concatenate([rng.uniform(-0.8, 0.8, (3, 2)), rng.uniform(0.05, 0.1, (3, 1))], 1)
        s = _state(env, pos, vel, obst)
        ref_f, ref_a = _np_expert(pos[:3], vel[:3], pos[3], obst, cfg, env.half)
        np.testing.assert_allclose(np.asarray(force_fn(s)), ref_f, rtol=1e-4, atol=1e-3)
        np.testing.assert_array_equal(np.asarray(expert(s)), ref_a)


def test_evader_flees_pursuers(env):
    env = env
    s = _state(env, [[-0.2, 0.0], [-0.2, 0.1], [-0.2, -0.1], [0.0, 0.0]], obstacles=[[0.5, 0.6, 0.05]] * 3)
    a = env.evader_accel(s, jnp.zeros(1))[0]
    assert a[0] > 0.5 * env.config.evader_max_accel  # pushed away from the pursuers at -x
    assert np.linalg.norm(a) <= env.config.evader_max_accel + 1e-5


@pytest.mark.parametrize("n,m", [(2, 0), (3, 0), (5, 0), (2, 6), (3, 6), (5, 6)])
def test_observation_and_state_shapes(tmp_path, n, m):
    scene = write_scene(tmp_path / f"s{n}{m}.xml", n, m)
    env = PursuitEnv(EnvConfig(scene=str(scene), physics="pass_through"), check_placement=False)
    s = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    assert s.obs.shape == (n, 6 + 5 * (n - 1) + 3 * m + 5) == (n, env.obs_size)
    assert s.global_state.shape == (5 * (n + 1) + 3 * m + 1,) == (env.state_size,)
    s2 = jax.eval_shape(env.step, s, jax.ShapeDtypeStruct((n,), jnp.int32))
    assert jax.tree.map(lambda a: (a.shape, a.dtype), s2) == jax.tree.map(lambda a: (a.shape, a.dtype), s)


def test_obstacles_beyond_sensing_range_are_zero_padded(env):
    env = env
    obst = [[0.0, 0.5, 0.05], [-0.9, 0.9, 0.07], [0.2, 0.0, 0.08]]
    s = _state(env, [[0.0, 0.0], [0.5, 0.5], [-0.5, -0.5], [0.3, 0.3]], obstacles=obst)
    o = np.asarray(s.obs[0, 16:25]).reshape(3, 3)  # pursuer 0's obstacle block
    np.testing.assert_allclose(o[0], [0.2, 0.0, 0.08], atol=1e-6)  # nearest first
    np.testing.assert_allclose(o[1], [0.0, 0.5, 0.05], atol=1e-6)
    # The far corner is 1.27 - r > sensing range 1.0 from pursuer 0: zeros.
    np.testing.assert_array_equal(o[2:], 0.0)


@pytest.mark.parametrize("m", [6, RANK_LIMIT + 8])
def test_nearest_by_ranks_and_by_top_k_pick_the_least_keys_ties_by_index(m):
    """Both ways of picking what a pursuer senses nearest give a stable argsort's first k,
    on either side of the limit where the env switches between them."""
    keys = jnp.round(jax.random.uniform(jax.random.PRNGKey(m), (5, m)), 1)  # rounded: many ties
    keys = keys.at[0, :3].set(jnp.inf)  # as for bodies that sit out
    want = np.argsort(np.asarray(keys), axis=1, kind="stable")[:, :4]
    for by in ("ranks", "top_k", None):
        np.testing.assert_array_equal(np.asarray(jax.jit(nearest, static_argnums=(1, 2))(keys, 4, by)), want)


@pytest.mark.parametrize("backend, m, by_top_k", [
    ("cpu", ACCELERATOR_RANK_LIMIT + 1, False), ("cpu", RANK_LIMIT + 1, True),
    ("gpu", ACCELERATOR_RANK_LIMIT, False), ("gpu", ACCELERATOR_RANK_LIMIT + 1, True)])
def test_nearest_ranks_pairwise_up_to_its_backends_limit(monkeypatch, backend, m, by_top_k):
    """Off the CPU, `nearest` ranks pairwise only up to ACCELERATOR_RANK_LIMIT candidates,
    whose reduction XLA's GPU backend compiles slowly beyond; the CPU up to RANK_LIMIT."""
    monkeypatch.setattr(jax, "default_backend", lambda: backend)
    jaxpr = str(jax.make_jaxpr(lambda keys: nearest(keys, 4))(jnp.zeros((5, m))))
    assert ("top_k" in jaxpr) == by_top_k


def test_collision_count_and_penalty_on_hand_built_contact_states(env):
    """Collisions come from MuJoCo's contacts: a pursuer resting on an obstacle, a wall or
    another pursuer (within the contact margin) collides, and so do two pursuers closer than
    2 d_s; the step's penalty is -w_collide per colliding pursuer."""
    cfg, r = env.config, float(env.radius[0])
    obst = jnp.asarray([[-0.5, -0.5 + 0.1 + r + 0.004, 0.1]] + FAR[1:], jnp.float32)  # 0.004 from pursuer 2
    pos = jnp.asarray([[0.0, 0.0], [0.1, 0.0], [-0.5, -0.5], [0.5, 0.3]], jnp.float32)
    geom, dist, margin = jax.jit(env.physics.contacts)(pos, obst)
    assert float(np.min(np.asarray(dist))) < 0.005 and float(np.asarray(margin).max()) > 0.004
    collisions = jax.jit(env.collisions)
    np.testing.assert_array_equal(np.asarray(collisions(pos, obst)), [True, True, True])
    clear = jnp.asarray([[0.0, 0.0], [0.2, 0.0], [-0.2, 0.3], [0.5, 0.3]], jnp.float32)  # all apart
    np.testing.assert_array_equal(np.asarray(collisions(clear, obst)), [False, False, False])
    wall = clear.at[2].set(jnp.asarray([-1.0 + r + 0.003, 0.3]))  # resting on the west wall
    np.testing.assert_array_equal(np.asarray(collisions(wall, obst)), [False, False, True])
    touching = clear.at[1].set(jnp.asarray([0.125, 0.0]))  # in contact, 0.005 apart: not closer than 2 d_s
    np.testing.assert_array_equal(np.asarray(collisions(touching, obst)), [True, True, False])
    # The penalty: pursuers 0 and 1 pushed into each other, pursuer 2 into the obstacle.
    s = _state(env, pos, obstacles=obst, t=3)
    nxt = _step(env)(s, jnp.array([4, 3, 1], jnp.int32))
    assert int(nxt.info.collisions) == 3 and float(nxt.info.reward_collide) == -3 * cfg.w_collide
    assert int(nxt.info.episode_collisions) == 3


def test_capture_by_surround_ends_the_episode_with_its_reward(env):
    cfg = env.config
    pos = [[0.2, 0.0], [-0.1, 0.17], [-0.1, -0.17], [0.0, 0.0]]  # surrounded within d_c
    nxt = _step(env)(_state(env, pos, obstacles=FAR, t=9), jnp.zeros(3, jnp.int32))
    i = nxt.info
    assert bool(i.captured) and bool(i.near) and bool(nxt.done) and int(nxt.t) == 10  # step never resets
    assert float(i.reward_success) == cfg.r_success
    assert float(i.reward_step) == pytest.approx(-cfg.w_step * 3 * 10 / cfg.max_steps)
    one_side = [[0.2, 0.05], [0.2, -0.05], [0.15, 0.12], [0.0, 0.0]]  # near, not surrounding
    nxt = _step(env)(_state(env, one_side, obstacles=FAR, t=9), jnp.zeros(3, jnp.int32))
    assert not bool(nxt.info.captured) and not bool(nxt.done) and bool(nxt.info.episode_near)


def test_track_reward_hand_worked(env):
    """With the evader's wandering off and nothing near it, the track term is w_track times
    the pursuers' summed decrease in distance to the evader (the reward does not depend on
    the physics, so the pass-through reference steps it)."""
    cfg = env.config.replace(wander_accel=0.0, wander_turn=0.0, physics="pass_through")
    env0 = PursuitEnv(cfg, check_placement=False)
    pos = [[-0.6, 0.0], [-0.6, 0.7], [-0.6, -0.7], [0.2, 0.0]]
    s = _state(env0, pos, obstacles=FAR, t=0)
    nxt = _step(env0)(s, jnp.array([4, 0, 0], jnp.int32))
    p = np.asarray(nxt.pos)
    np.testing.assert_allclose(p[3], [0.2, 0.0], atol=1e-6)  # the evader stayed
    moved = p[0, 0] + 0.6  # pursuer 0 moved right; 1 and 2 stayed
    assert moved > 0.009
    assert float(nxt.info.reward_track) == pytest.approx(cfg.w_track * moved, rel=1e-4)
    assert float(nxt.reward) == pytest.approx(cfg.w_track * moved - cfg.w_step * 3 / cfg.max_steps, rel=1e-4)


def test_pass_through_reference_is_the_closed_form_kinematics():
    env = PursuitEnv(EnvConfig(physics="pass_through"), check_placement=False)
    pos = jnp.array([[0.1, -0.2], [0.3, 0.3], [-0.4, 0.1], [0.0, 0.5]], jnp.float32)
    vel = jnp.array([[0.2, 0.1], [-0.3, 0.0], [0.0, 0.0], [0.1, -0.2]], jnp.float32)
    acc = jnp.array([[2.0, 0.0], [0.0, -2.0], [1.4, 1.4], [-0.5, 0.3]], jnp.float32)
    new_pos, new_vel = jax.jit(env.physics.move)(pos, vel, acc, jnp.asarray(FAR, jnp.float32))
    dt = env.dt
    np.testing.assert_allclose(new_pos, pos + vel * dt + 0.5 * acc * dt**2, atol=1e-6)
    np.testing.assert_allclose(new_vel, vel + acc * dt, atol=1e-6)


def test_obstacles_resampled_without_overlap(env):
    states = env.batch_reset(jax.random.split(jax.random.PRNGKey(5), 64))
    o, p = np.asarray(states.obstacles), np.asarray(states.pos)
    assert np.asarray(states.placement_ok).all()
    assert np.unique(o[:, 0, 0]).size == 64  # resampled per episode
    np.testing.assert_allclose(o[:, :, 2], np.broadcast_to(env.layout.obstacle_radius, o[:, :, 2].shape))
    cfg = env.config
    for b in range(64):
        for k in range(env.n_obstacles):
            for j in range(k):
                gap = np.linalg.norm(o[b, k, :2] - o[b, j, :2]) - o[b, k, 2] - o[b, j, 2]
                assert gap >= cfg.obstacle_clearance - 1e-5
            assert (np.linalg.norm(p[b] - o[b, k, :2], axis=1) - o[b, k, 2] >= cfg.obstacle_clearance).all()


def _add_obstacle(xml: str, k: int, geom: dict) -> str:
    spec = mujoco.MjSpec.from_string(xml)
    body = spec.worldbody.add_body(name=f"obstacle{k}", mocap=True, pos=[0, 0, 0.1])
    body.add_geom(name=f"obstacle{k}", contype=2, conaffinity=0, condim=1, **geom)
    spec.compile()
    return spec.to_xml()


def test_an_obstacle_added_to_the_xml_is_read_and_blocks(tmp_path):
    path = tmp_path / "edited.xml"
    path.write_text(_add_obstacle(build_xml(), 3, dict(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.07, 0.1, 0])))
    edited = PursuitEnv(EnvConfig(scene=str(path)))
    default = PursuitEnv(EnvConfig(physics="pass_through"), check_placement=False)
    assert edited.n_obstacles == 4 and edited.obs_size == default.obs_size + 3
    s = edited.reset(jax.random.PRNGKey(0))
    assert s.obstacles.shape == (4, 3) and float(s.obstacles[3, 2]) == pytest.approx(0.07)
    assert np.asarray(edited._geom_blocker)[edited.layout.obstacle_geom[3]]


@pytest.mark.parametrize("remove,message", [
    ('<body name="evader"', "body named 'evader'"),
    ('<geom name="arena"', "geom named 'arena'"),
    ('<joint name="pursuer1_y"', "'pursuer1_y'"),  # MuJoCo itself names it
    ('<general name="pursuer2_ax"', "actuator named 'pursuer2_ax'"),
    ('<geom name="wall_east"', "geom named 'wall_east'"),
])
def test_broken_xml_gives_named_error(tmp_path, remove, message):
    xml = build_xml(3, 4)
    assert remove in xml
    xml = xml.replace(remove, remove.replace('name="', 'name="renamed_'))
    path = tmp_path / "broken.xml"
    path.write_text(xml)
    with pytest.raises(SceneError, match=message) as e:
        PursuitEnv(EnvConfig(scene=str(path)))
    assert str(path) in str(e.value)


@pytest.mark.parametrize("old,new,message", [
    ('<body name="obstacle2"', '<body name="obstacle_2"', "'obstacle_2' does not fit"),
    ('<body name="obstacle2"', '<body name="obstacle7"', "'obstacle2' is missing"),
    ('<body name="pursuer1"', '<body name="pursuer5"', "'pursuer1' is missing"),
    ('<body name="evader"', '<body name="evader1"', "'evader0' is missing"),
    ('<body name="evader"', '<body name="evader_1"', "'evader_1' does not fit"),
    ('<body name="obstacle1" pos="0 -0.25 0.1" mocap="true"', '<body name="obstacle1" pos="0 -0.25 0.1"',
     "must be a mocap body"),
    ('<geom name="wall_north_visual" size="1.04 0.02 0.08" pos="0 1.02 0.08" type="box" contype="0"',
     '<geom name="wall_north_visual" size="1.04 0.02 0.08" pos="0 1.02 0.08" type="box" contype="2"',
     "'wall_north_visual' collides"),
    ('<light name="sun"', '<geom name="rock" size="0.1 0.1" pos="0.3 0.3 0.1" type="cylinder"/><light name="sun"',
     "'rock' collides with the bodies but is neither"),
])
def test_scenes_are_read_strictly(tmp_path, old, new, message):
    xml = build_xml(3, 4)
    assert old in xml, old
    path = tmp_path / "edited.xml"
    path.write_text(xml.replace(old, new))
    with pytest.raises(SceneError, match=message):
        PursuitEnv(EnvConfig(scene=str(path)), check_placement=False)


def test_unparsable_missing_and_contact_free_xml(tmp_path):
    (tmp_path / "bad.xml").write_text("<mujoco><worldbody>")
    with pytest.raises(SceneError, match="could not load"):
        PursuitEnv(EnvConfig(scene=str(tmp_path / "bad.xml")))
    with pytest.raises(SceneError, match="does not exist"):
        PursuitEnv(EnvConfig(scene=str(tmp_path / "missing.xml")))
    off = tmp_path / "off.xml"
    off.write_text(build_xml(3, 4).replace('eulerdamp="disable"', 'eulerdamp="disable" contact="disable"'))
    with pytest.raises(SceneError, match="contacts or constraints are disabled"):
        PursuitEnv(EnvConfig(scene=str(off)))
    odd = tmp_path / "odd.xml"
    odd.write_text(build_xml(3, 4).replace('timestep="0.02"', 'timestep="0.03"'))
    with pytest.raises(SceneError, match="must divide the control period"):
        PursuitEnv(EnvConfig(scene=str(odd)))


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

    assert DEFAULT_SCENE.read_text() == build_xml()


def test_builder_command_line_makes_the_scene_asked_for(tmp_path, capsys):
    from mjx_pursuit.scene.builder import main

    out = tmp_path / "n5m9.xml"
    assert main([str(out), "--pursuers", "5", "--obstacles", "9"]) == 0
    env = PursuitEnv(EnvConfig(scene=str(out), physics="pass_through"), check_placement=False)
    assert (env.n_agents, env.n_obstacles) == (5, 9)
    assert main([str(out), "--pursuers", "5"]) == 2  # exists: refused without --overwrite
    assert "--overwrite" in capsys.readouterr().err
    swarm = tmp_path / "swarm.xml"
    assert main([str(swarm), "--pursuers", "8", "--evaders", "2", "--max-contacts", "auto"]) == 0
    assert '<numeric name="max_contact_points" size="1" data="20"/>' in swarm.read_text()
    assert main([str(tmp_path / "bad.xml"), "--max-contacts", "many"]) == 2
    assert "--max-contacts" in capsys.readouterr().err and not (tmp_path / "bad.xml").exists()
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0 and not (tmp_path / "--help").exists()


def test_pooled_auto_reset_takes_a_pool_member(pass_env):
    """With a pool of starts, a finished episode restarts from one of them (a fresh key,
    this step's reward and totals carried); an unfinished one is stepped as without it.
    (Reset does not depend on the physics: the pass-through reference steps it.)"""
    env = pass_env
    far = FAR
    s = _state(env, [[0.2, 0.0], [-0.1, 0.17], [-0.1, -0.17], [0.0, 0.0]], obstacles=far, t=9)  # surrounded
    pool = jax.jit(env.sample_starts, static_argnums=1)(jax.random.PRNGKey(3), 5)
    a = jnp.zeros(3, jnp.int32)
    pooled = jax.jit(lambda s, a, p: autoreset(env, p)(s, a))
    nxt = pooled(s, a, pool)
    ref = jax.jit(autoreset(env))(s, a)  # the same step, fresh start built inside
    assert bool(nxt.done) and int(nxt.t) == 0 and int(ref.t) == 0
    member = [k for k in range(5) if np.allclose(np.asarray(pool.pos[k]), np.asarray(nxt.pos))]
    assert len(member) == 1
    np.testing.assert_array_equal(np.asarray(nxt.obstacles), np.asarray(pool.obstacles[member[0]]))
    np.testing.assert_array_equal(np.asarray(nxt.obs), np.asarray(pool.obs[member[0]]))
    assert not np.array_equal(np.asarray(nxt.key), np.asarray(pool.key[member[0]]))
    assert float(nxt.reward) == pytest.approx(float(ref.reward))
    assert float(nxt.info.episode_return) == pytest.approx(float(ref.info.episode_return))
    # Far from capture: identical to the step without a pool.
    s2 = _state(env, [[0.9, 0.9], [-0.9, 0.9], [0.9, -0.9], [0.0, 0.0]], obstacles=far, t=3)
    with_pool = pooled(s2, a, pool)
    without = _step(env)(s2, a)
    assert not bool(with_pool.done)
    np.testing.assert_allclose(np.asarray(with_pool.pos), np.asarray(without.pos), atol=1e-6)


def test_same_seed_same_rollout(pass_env):
    env = pass_env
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
    step = _step(env)
    s = step(jax.jit(env.reset)(jax.random.PRNGKey(0)), actions)
    s = step(s, actions)
    assert step._cache_size() == 1


def test_a_used_env_copies_and_pickles_without_its_jitted_functions(pass_env):
    """`reset` and `step` are jitted once per env and bound to it: a copy or an unpickled
    env must make its own, not call the original's (nor fail to pickle them)."""
    import copy
    import pickle

    pass_env.reset(jax.random.PRNGKey(0))
    assert any(k.startswith("_jitted_") for k in vars(pass_env))
    for other in (copy.copy(pass_env), pickle.loads(pickle.dumps(pass_env))):
        assert not any(k.startswith("_jitted_") or k.startswith("batch_") for k in vars(other))
        assert other.n_agents == pass_env.n_agents and other.obs_size == pass_env.obs_size


@pytest.mark.slow
def test_improved_apf_beats_the_papers_apf(env):
    """On the same 64 held-out episodes of the default scene, the slot expert captures far
    more often than the paper's APF (1000 episodes at seed 11: 0.99 against 0.17)."""
    from mjx_pursuit.runs.evaluate import apf_policy, apf_slots_policy, evaluate

    paper = evaluate(env, apf_policy(env), episodes=64, seed=5)["success_rate"]["mean"]
    slots = evaluate(env, apf_slots_policy(env), episodes=64, seed=5)["success_rate"]["mean"]
    assert slots >= 0.8 and slots > paper + 0.4, (slots, paper)


CALIBRATION_PIN = {"apf": (23, 5.6953125, 45.65625), "chase": (60, 16.609375, 39.421875)}
"""The default physics' calibration figures on 128 held-out episodes at the calibration seed
11, as the suite compiles them: captures, collisions per episode, episode length. A change
that moves them by float rounding alone (episodes of contacts carry it on and flip a few
captures) is re-pinned once 1000 episodes keep every figure inside the calibration's 95 %
intervals (`scripts/contact_budget.py`; the slow test below)."""


@pytest.mark.parametrize("method", ["apf", pytest.param("chase", marks=pytest.mark.slow)])
def test_the_default_physics_keeps_the_calibration_figures(env, method):
    """A physics change that moves the calibrated experts' figures fails here: captures
    within one episode, collisions and episode length within 1 %."""
    from mjx_pursuit.runs.evaluate import RULES, evaluate

    got = evaluate(env, RULES[method](env), episodes=128, seed=11)
    captures, collisions, length = CALIBRATION_PIN[method]
    assert abs(got["success_rate"]["mean"] * 128 - captures) <= 1, got["success_rate"]
    assert got["collisions_per_episode"]["mean"] == pytest.approx(collisions, rel=0.01)
    assert got["episode_length"]["mean"] == pytest.approx(length, rel=0.01)


@pytest.mark.slow
def test_each_calibrated_physics_variant_keeps_the_calibration_inside_its_intervals(env):
    """The variants an override may choose (`CALIBRATED_VARIANTS`) leave random, chase and
    APF on 1000 episodes at the calibration seed inside the scene's 95 % intervals, and a
    variant with wider margins (`substeps3`) does not."""
    from mjx_pursuit.studies.calibration import figures, outside

    reference = figures(env)
    for variant in [v for v in CALIBRATED_VARIANTS if v != "scene"] + ["substeps3"]:
        moved = outside(reference, figures(PursuitEnv(EnvConfig(physics_variant=variant), check_placement=False)))
        assert bool(moved) == (variant == "substeps3"), (variant, moved)


def test_slot_expert_spreads_pursuers_round_the_evader():
    """Four pursuers bunched on one side of an evader in the open get slots a quarter turn
    apart, and each is sent toward its own slot."""
    from mjx_pursuit.env import apf

    bearing = jnp.array([0.1, 0.2, -0.1, 0.0])
    target = jnp.zeros((4, 2))
    slots = np.asarray(apf.encircle_slots(bearing, target, 1.0, wall_reach=0.24, wall_min_angle=0.3))
    gaps = np.sort(np.mod(slots - slots.min(), 2 * np.pi))
    np.testing.assert_allclose(np.diff(gaps), np.pi / 2, atol=1e-5)
    # Each pursuer keeps its place in the cyclic order: the ranks of bearings and slots agree.
    order = lambda a: np.argsort(np.mod(np.asarray(a) - np.asarray(a)[3], 2 * np.pi))
    np.testing.assert_array_equal(order(bearing), order(slots))
