"""The physics module: the lean substep equals `mjx.step`, a scene that needs `mjx.step`
gets it, `check_mjx` fails where the installed MJX no longer has a private piece the lean
substep relies on (a stand-in module shows it can), MJX makes no contact pair between two
static geoms, and every physics variant steps as C MuJoCo does within the penetration bound."""

import copy
import functools
import sys
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_steps_as_c_mujoco

from mjx_pursuit.env.config import PHYSICS_VARIANTS, EnvConfig
from mjx_pursuit.env.physics import MJX_INTERNALS, MJXMismatch, check_mjx, constant_stages_blocker
from mjx_pursuit.env.pursuit import PursuitEnv
from mjx_pursuit.scene.builder import build_xml


def test_the_installed_mjx_has_what_the_lean_substep_relies_on(env):
    check_mjx()
    check_mjx({}, env.physics.template)
    assert env.physics.contact_pairs > 0


@pytest.mark.parametrize("change", ["missing", "renamed parameters"])
def test_check_mjx_names_a_piece_the_installed_mjx_lacks(change):
    what, (module, name, params) = next(iter(MJX_INTERNALS.items()))
    if change == "missing":
        stand_in = types.SimpleNamespace()
    else:
        stand_in = types.SimpleNamespace(**{name: lambda model, data: data})
    with pytest.raises(MJXMismatch, match=what.replace(".", r"\.")):
        check_mjx({what: (stand_in, name, params)})
    with pytest.raises(MJXMismatch, match="lacks"):
        check_mjx({}, types.SimpleNamespace(_impl=types.SimpleNamespace(contact=types.SimpleNamespace(geom=1))))


def _contact_states(physics, count=3, seed=3):
    """MJX data of bodies bunched round obstacles with random velocities and controls."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        pos = rng.uniform(-0.9, 0.9, (4, 2)).astype(np.float32)
        obst = np.concatenate([pos[:3] + rng.uniform(-0.12, 0.12, (3, 2)), np.full((3, 1), 0.1)], 1)
        d = physics.data(jnp.asarray(pos), jnp.asarray(rng.uniform(-1, 1, (4, 2)), jnp.float32),
                         jnp.asarray(obst, jnp.float32))
        yield d.replace(ctrl=jnp.asarray(rng.uniform(-2, 2, d.ctrl.shape), jnp.float32))


def test_constant_stages_equal_mjx_step(tmp_path):
    """A substep that skips the stages whose results cannot change equals `mjx.step`, in
    states far from the reference pose those stages were computed at, with contacts: on the
    default scene with its bodies given other masses, so that the inverse mass the substep
    multiplies by is not 1 (the default scene's own steps are checked against C MuJoCo)."""
    from mujoco import mjx

    masses = (0.5, 0.8, 1.0, 0.7)
    xml = (Path(__file__).resolve().parents[1] / "mjx_pursuit" / "models" / "pursuit.xml").read_text()
    assert xml.count('mass="1"') == len(masses), "the default scene's bodies are no longer given mass 1"
    for m in masses:
        xml = xml.replace('mass="1"', f'mass="{m}"', 1)
    (tmp_path / "masses.xml").write_text(xml)
    env = PursuitEnv(EnvConfig(scene=str(tmp_path / "masses.xml")), check_placement=False)
    np.testing.assert_allclose(np.sort(np.diag(np.asarray(env.physics.inverse_mass))),
                               np.sort([1 / m for m in masses for _ in range(2)]), rtol=1e-6)
    assert env.physics.constant_stages and constant_stages_blocker(env.physics.model) is None
    lean, full = jax.jit(env.physics.substep), jax.jit(lambda d: mjx.step(env.physics.mjx_model, d))
    for d in _contact_states(env.physics):
        a, b = lean(d), full(d)
        np.testing.assert_allclose(np.asarray(a.qpos), np.asarray(b.qpos), atol=1e-6)
        np.testing.assert_allclose(np.asarray(a.qvel), np.asarray(b.qvel), atol=1e-5)
        np.testing.assert_allclose(np.asarray(a.qacc_smooth), np.asarray(b.qacc_smooth), rtol=1e-5, atol=1e-5)


def test_frictionless_rows_are_mjx_s_own(env):
    """The lean substep's contact rows (`frictionless_rows`: the normal dotted into the
    Jacobian difference) are the rows MJX's own function builds, with contacts active."""
    from mujoco.mjx._src import collision_driver, constraint, smooth

    from mjx_pursuit.env.physics import frictionless_rows

    m = env.physics.mjx_model
    collide = jax.jit(lambda d: collision_driver.collision(m, smooth.kinematics(m, d)))
    tables = jax.jit(lambda d: frictionless_rows(m, d, env.physics.jacobians))
    ours, mjx_own = (jax.jit(lambda d, f=f: f(m, d)) for f in (frictionless_rows, constraint._efc_contact_frictionless))
    touching = 0
    for d in _contact_states(env.physics):
        d = collide(d)
        a, b, c = ours(d), mjx_own(d), tables(d)
        for x, y, z in zip(jax.tree.leaves(a), jax.tree.leaves(b), jax.tree.leaves(c), strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=1e-6)
            np.testing.assert_array_equal(np.asarray(z), np.asarray(x))
        touching += int(np.sum(np.abs(np.asarray(a.J)).sum(axis=1) > 0))
    assert touching > 0


def test_kinematics_in_closed_form_is_mjx_s(env):
    """`slide_kinematics` (every frame's orientation that of the reference pose, positions
    the reference's plus the slides' travel) gives what MJX's `smooth.kinematics` gives, on
    bodies in contact and obstacles moved; a scene with a body on another's slides, where the
    closed form does not apply, gets None."""
    import mujoco
    from mujoco import mjx
    from mujoco.mjx._src import smooth

    from mjx_pursuit.env.physics import slide_jacobians, slide_kinematics

    physics = env.physics
    m = physics.mjx_model
    closed, mjx_own = (jax.jit(lambda d, f=f: f(m, d)) for f in (physics.slide_kinematics, smooth.kinematics))
    fields = ("qpos", "xanchor", "xaxis", "xpos", "xquat", "xmat", "xipos", "ximat", "geom_xpos", "geom_xmat",
              "site_xpos", "site_xmat")
    for d in _contact_states(physics):
        d = d.replace(mocap_pos=d.mocap_pos + 0.3, qpos=d.qpos + 0.01)
        a, b = closed(d), mjx_own(d)
        assert not np.allclose(np.asarray(a.xpos), np.asarray(physics.template.xpos))
        for f in fields:
            np.testing.assert_allclose(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)), atol=1e-6, err_msg=f)
    nested = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint type="slide" axis="1 0 0"/><geom size=".1"/>'
        '<body pos=".5 0 0"><joint type="slide" axis="0 1 0"/><geom size=".1"/></body></body>'
        '</worldbody></mujoco>')
    data = mjx.put_data(nested, mujoco.MjData(nested))
    assert slide_kinematics(nested, data, jnp.asarray(slide_jacobians(nested, np.asarray(data.cdof)))) is None


def test_the_planar_collision_is_mjx_s(env):
    """`planar_collision` with `planar_colliders` (each contact one of discs and lines in
    the plane) gives what MJX's collision gives, with the contact budget's nearest kept too:
    the same contacts in the same order, the distances, margins, contact points and normals
    in the plane, on bodies in and out of contact. (Out of
    it, MJX's capsule normals lean by about 4e-4 at most, from the 1e-6 its closest point on
    the segment adds to a denominator; a row reads only the normal's x and y.) A scene
    whose capsule leans, whose body slides up, or whose contacts have friction gets None."""
    import mujoco
    from mujoco import mjx

    from mjx_pursuit.env.physics import planar_colliders

    for physics in (env.physics, env.physics.with_options(max_contacts=12)):
        assert physics.planar is not None
        def collide(d, planar, physics=physics):
            m, physics = physics.mjx_model, copy.copy(physics)
            physics.planar_collision = planar
            c = physics.collision(m, physics.kinematics(m, d))._impl.contact
            return c.dist, c.pos[:, :2], c.frame[:, 0, :2], c.geom, c.includemargin

        ours, mjx_own = (jax.jit(functools.partial(collide, planar=p)) for p in (True, False))
        touching = 0
        for d in _contact_states(physics, count=4):
            a, b = ours(d), mjx_own(d)
            touching += int(np.sum(np.asarray(b[0]) < 0))
            for x, y, what in zip(a, b, ("dist", "pos", "normal", "geom", "margin"), strict=True):
                np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=2e-6, err_msg=what)
        assert touching > 0
    for joint, tilt, condim, planar in (('axis="1 0 0"', "0", 1, True), ('axis="1 0 0"', "0.3", 1, False),
                                        ('axis="0 0 1"', "0", 1, False), ('axis="1 0 0"', "0", 3, False)):
        other = mujoco.MjModel.from_xml_string(
            f'<mujoco><default><geom condim="{condim}"/></default><worldbody>'
            f'<geom type="capsule" size=".1 .1" pos="0 0 .1" euler="{tilt} 0 0"/><body pos=".3 0 .05">'
            f'<joint type="slide" {joint}/><geom size=".05"/></body></worldbody></mujoco>')
        data = mujoco.MjData(other)
        mujoco.mj_forward(other, data)
        got = planar_colliders(other, mjx.put_model(other), mjx.put_data(other, data))
        assert (got is not None) == planar, (joint, tilt, condim)


@pytest.mark.parametrize("solver,written_out,line_search_out", [
    ("newton", False, False), ("newton", True, False),
    pytest.param("newton", True, True, marks=pytest.mark.slow),
    pytest.param("cg", False, False, marks=pytest.mark.slow)])
def test_the_solver_in_fixed_rounds_finds_what_its_loop_finds(env, solver, written_out, line_search_out):
    """`solve_in_rounds` (mjx_substep='rounds'; 'fused', Newton's Hessian built and
    factorised in plain JAX; and the line search's loop written out too) gives MJX's solve:
    the same accelerations and constraint forces, with contacts active, for Newton and CG."""
    from mujoco.mjx._src import collision_driver, constraint, forward, smooth
    from mujoco.mjx._src import solver as mjx_solver

    from mjx_pursuit.env.physics import ROUNDS_INTERNALS, solve_in_rounds

    check_mjx(ROUNDS_INTERNALS)
    physics = env.physics.with_options(solver=solver)
    m = physics.mjx_model
    prepare = jax.jit(lambda d: forward.fwd_acceleration(m, forward.fwd_actuation(m, constraint.make_constraint(
        m, collision_driver.collision(m, smooth.kinematics(m, d))))))
    loop = jax.jit(lambda d: mjx_solver.solve(m, d))
    rounds = jax.jit(lambda d: solve_in_rounds(m, d, written_out_factor=written_out,
                                               written_out_line_search=line_search_out))
    active = 0
    for d in _contact_states(physics):
        d = prepare(d)
        active += int(np.sum(np.asarray(d._impl.contact.dist) < np.asarray(d._impl.contact.includemargin)))
        a, b = loop(d), rounds(d)
        np.testing.assert_allclose(np.asarray(b.qacc), np.asarray(a.qacc), rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(np.asarray(b._impl.efc_force), np.asarray(a._impl.efc_force), rtol=1e-5, atol=1e-4)
    assert active > 0


def test_the_written_out_loop_stops_where_mjx_s_loop_stops():
    """`written_out_loop` (the line search's loop in rounds) gives what MJX's
    `_while_loop_scan` gives, for envs that stop after different numbers of steps, one
    whose condition fails from the start and one that runs out of steps."""
    from mujoco.mjx._src import solver as mjx_solver

    from mjx_pursuit.env.physics import written_out_loop

    def cond(c):
        return c["x"] < c["stop"]

    def body(c):
        return {"x": c["x"] * 1.5 + 1.0, "stop": c["stop"], "n": c["n"] + 1}

    start = {"x": jnp.asarray([0.0, 0.0, 5.0, 0.0]), "stop": jnp.asarray([2.0, 4.0, 1.0, 1e9]),
             "n": jnp.zeros(4, jnp.int32)}
    want = jax.jit(jax.vmap(lambda c: mjx_solver._while_loop_scan(cond, body, c, 4)))(start)
    got = jax.jit(jax.vmap(lambda c: written_out_loop(cond, body, c, 4)))(start)
    np.testing.assert_array_equal(np.asarray(got["n"]), [2, 3, 0, 4])
    for k in want:
        np.testing.assert_array_equal(np.asarray(got[k]), np.asarray(want[k]))


def test_the_written_out_cholesky_solves_as_lapack_does():
    from mjx_pursuit.env.physics import cholesky_solve

    rng = np.random.default_rng(0)
    for n in (1, 8, 20):
        a = rng.normal(size=(n, n))
        h, g = jnp.asarray(a @ a.T + np.eye(n), jnp.float32), jnp.asarray(rng.normal(size=n), jnp.float32)
        want = jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(h), g)
        np.testing.assert_allclose(np.asarray(jax.jit(cholesky_solve)(h, g)), np.asarray(want), rtol=1e-4, atol=1e-5)


def test_the_nearest_by_rank_are_top_k_s():
    """`top_k_by_rank` picks what `jax.lax.top_k` picks, in its order, ties to the lower index."""
    from mjx_pursuit.env.physics import top_k_by_rank

    x = jnp.asarray(np.random.default_rng(0).integers(0, 6, (64, 34)), jnp.float32)  # many ties
    (value, index), (want_value, want_index) = jax.jit(top_k_by_rank, static_argnums=1)(x, 12), jax.lax.top_k(x, 12)
    np.testing.assert_array_equal(np.asarray(index), np.asarray(want_index))
    np.testing.assert_array_equal(np.asarray(value), np.asarray(want_value))


def test_the_impedance_with_constant_parameters_is_mjx_s(env):
    """`constant_impedance` gives MJX's stiffness, damping and impedance over penetrations
    through the impedance's width (where its two powers act) and beyond, and
    `uniform_solimp` takes the parameters as constants only where every row shares them."""
    import copy

    from mujoco.mjx._src import constraint

    from mjx_pursuit.env.physics import constant_impedance, uniform_solimp

    physics = env.physics
    m, solimp = physics.mjx_model, physics.solimp
    assert solimp is not None
    solref = jnp.asarray(physics.model.geom_solref[0])
    pos = jnp.linspace(-2.0, 2.0, 81) * solimp[2]
    want = jax.vmap(lambda x: constraint._kbi(m, solref, jnp.asarray(solimp), x))(pos)
    got = jax.vmap(lambda x: constant_impedance(solimp)(m, solref, None, x))(pos)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6)
    other = copy.copy(physics.model)
    other.geom_solimp[physics.layout.body_geom[0], 1] = 0.99
    assert uniform_solimp(other) is None


def test_a_control_step_handing_on_the_state_alone_steps_as_one_handing_on_all_data(env):
    """Substeps that pass each other only positions, velocities and the solver's warm start
    (`Physics.state_carry`) step exactly as substeps that pass all of MJX's data: nothing
    else that one substep writes is read by the next."""
    physics = env.physics
    # pursuer 0 pressed into obstacle 0, pursuers 1 and 2 into each other, the evader into a wall
    pos = jnp.array([[0.165, 0.0], [-0.5, 0.5], [-0.385, 0.5], [0.955, -0.5]], jnp.float32)
    obstacles = jnp.array([[0.0, 0.0, 0.1], [0.5, 0.6, 0.1], [-0.5, -0.6, 0.1]], jnp.float32)
    vel = jnp.array([[-1.0, 0.2], [1.0, 0.0], [-1.0, 0.1], [0.8, 0.0]], jnp.float32)
    accel = jnp.array([[-2.0, 0.5], [2.0, 0.0], [-2.0, -0.5], [2.0, 0.3]], jnp.float32)
    moved = {}
    for carry in (True, False):
        physics.state_carry = carry
        try:
            moved[carry] = jax.jit(physics.move)(pos, vel, accel, obstacles)
        finally:
            del physics.state_carry  # back to the class's default
    for lean, full in zip(moved[True], moved[False], strict=True):
        np.testing.assert_array_equal(np.asarray(lean), np.asarray(full))


def test_the_envs_whose_rows_cannot_act_take_the_unconstrained_acceleration(env):
    """Under `vmap` the solve runs only in the envs with a constraint row that can act
    (`physics.solve_where_rows_act`), in parts of the batch gathered to the front; the
    others take qacc_smooth and no force, the solve's minimum where no row can act. With a
    stand-in solve that marks each env by its own numbers, a batch with acting envs spread
    through it, and one where all act, comes out as the stand-in's where rows can act and
    unconstrained elsewhere, in one map and in two; a batch whose parts would hold fewer
    than `min_part` envs is solved whole. (The env's own batched steps, with MJX's
    solve, are pinned by the calibration test and checked against C MuJoCo's.)"""
    from mjx_pursuit.env.physics import solve_where_rows_act

    template = env.physics.template
    rows, nv = template._impl.efc_J.shape

    def stand_in(d):
        force = d._impl.efc_D * jnp.sum(d._impl.efc_J, axis=1) + d._impl.efc_aref
        return d.tree_replace({"qacc": d.qacc_smooth + jnp.sum(force) + d.qacc_warmstart,
                               "qfrc_constraint": d._impl.efc_J.T @ force, "_impl.efc_force": force})

    rng = np.random.default_rng(0)
    for acts in (np.isin(np.arange(20), [1, 2, 6, 7, 11, 17, 19]), np.ones(20, bool)):
        j = rng.normal(size=(20, rows, nv)) * acts[:, None, None]
        aref = rng.normal(size=(20, rows)) * acts[:, None]
        j[3], aref[3], acts = 0.0, 0.0, acts & (np.arange(20) != 3)  # a free env, among all others acting too
        if not acts[4]:
            aref[4, 0], acts = 1.5, acts | (np.arange(20) == 4)  # a reference acceleration alone acts
        f32 = lambda x: jnp.asarray(x, jnp.float32)
        batch = jax.vmap(lambda j, aref, smooth, warm, d_: template.tree_replace({
            "_impl.efc_J": j, "_impl.efc_aref": aref, "qacc_smooth": smooth, "qacc_warmstart": warm,
            "_impl.efc_D": d_}))(f32(j), f32(aref), f32(rng.normal(size=(20, nv))), f32(rng.normal(size=(20, nv))),
                                 f32(rng.uniform(1, 2, (20, rows))))
        every = jax.vmap(stand_in)(batch)
        confined = lambda d: solve_where_rows_act(stand_in, template, d)
        once = jax.jit(jax.vmap(confined))(batch)
        halves = jax.tree_util.tree_map(lambda x: x.reshape((4, 5) + x.shape[1:]), batch)
        twice = jax.jit(jax.vmap(jax.vmap(confined)))(halves)
        twice = jax.tree_util.tree_map(lambda x: x.reshape((20,) + x.shape[2:]), twice)
        for got in (once, twice):
            np.testing.assert_allclose(got.qacc[acts], every.qacc[acts], rtol=1e-6)
            np.testing.assert_allclose(got._impl.efc_force[acts], every._impl.efc_force[acts], rtol=1e-6)
            np.testing.assert_array_equal(got.qacc[~acts], batch.qacc_smooth[~acts])
            np.testing.assert_array_equal(got.qfrc_constraint[~acts], 0.0)
            np.testing.assert_array_equal(got._impl.efc_force[~acts], 0.0)
    whole = jax.jit(jax.vmap(lambda d: solve_where_rows_act(stand_in, template, d, min_part=4)))(batch)
    np.testing.assert_allclose(whole.qacc, every.qacc, rtol=1e-6)  # parts of 3 < min_part: all solved


def test_an_acting_env_is_solved_with_the_rows_that_can_act(env):
    """`solve_where_rows_act` with `rows_kept`: an env with at most that many rows that can
    act is solved on those rows alone (filled with rows that cannot), its forces put back in
    their rows; an env with more, on all its rows. A stand-in solve that adds the row count
    to the acceleration shows which (MJX's own solve: the slow test below)."""
    from mjx_pursuit.env.physics import solve_where_rows_act

    template = env.physics.template
    rows, nv = template._impl.efc_J.shape

    def stand_in(d):
        force = d._impl.efc_D * jnp.sum(d._impl.efc_J, axis=1) + d._impl.efc_aref
        return d.tree_replace({"qacc": d.qacc_smooth + jnp.sum(force) + d._impl.efc_J.shape[0],
                               "qfrc_constraint": d._impl.efc_J.T @ force, "_impl.efc_force": force})

    rng = np.random.default_rng(1)
    counts = np.array([0, 1, 2, 3, 4, 6, 1, 3, 0, 5, 2, 1])
    acting = np.zeros((12, rows), bool)
    for i, c in enumerate(counts):
        acting[i, rng.choice(rows, c, replace=False)] = True
    j = rng.normal(size=(12, rows, nv)) * acting[:, :, None]
    aref = rng.normal(size=(12, rows)) * acting
    j[2, np.nonzero(acting[2])[0][0]] = 0.0  # a row acting by its reference acceleration alone
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    batch = jax.vmap(lambda j, aref, smooth, d_: template.tree_replace({
        "_impl.efc_J": j, "_impl.efc_aref": aref, "qacc_smooth": smooth, "_impl.efc_D": d_}))(
        f32(j), f32(aref), f32(rng.normal(size=(12, nv))), f32(rng.uniform(1, 2, (12, rows))))
    got = jax.jit(jax.vmap(lambda d: solve_where_rows_act(stand_in, template, d, part=0.25, rows_kept=3)))(batch)
    every = jax.vmap(stand_in)(batch)
    count = np.where(counts > 3, rows, 3)[:, None]
    on = counts > 0
    np.testing.assert_allclose(got.qacc[on], every.qacc[on] - rows + count[on], rtol=1e-5)
    np.testing.assert_allclose(got._impl.efc_force[on], every._impl.efc_force[on], rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(got.qacc[~on], batch.qacc_smooth[~on])


def test_an_env_with_one_acting_row_is_solved_in_closed_form_as_mjx_solves_it(env):
    """`one_row_solve` (through `solve_where_rows_act` with the inverse mass) gives MJX's
    solve, accelerations, forces and constraint forces, in envs with one row that can act:
    bodies in contact, and a body touching a wall's margin while it moves away, whose row
    can act but takes no force; envs with more rows or none keep their own solves."""
    from mujoco.mjx._src import collision_driver, constraint, forward, smooth

    from mjx_pursuit.env.physics import solve_where_rows_act

    physics = env.physics
    template, m = physics.template, physics.mjx_model
    prepare = jax.jit(lambda d: forward.fwd_acceleration(m, forward.fwd_actuation(m, constraint.make_constraint(
        m, collision_driver.collision(m, smooth.kinematics(m, d))))))
    obstacles = jnp.array([[-0.5, -0.5, 0.1], [0.0, -0.5, 0.1], [0.5, -0.5, 0.1]])
    alone = lambda x, y, vx: physics.data(jnp.array([[x, y], [-0.5, 0.5], [0.0, 0.5], [0.5, 0.5]]),
                                          jnp.array([[vx, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]), obstacles)
    into, away = alone(-0.343, -0.5, -1.0), alone(0.93, 0.0, -1.0)  # into an obstacle; off the east wall
    states = [prepare(d) for d in [*_contact_states(physics, count=3), into, away]]
    states = jax.tree.map(lambda *x: jnp.stack(x), *states)
    acting = np.sum(np.any(np.asarray(states._impl.efc_J) != 0, axis=2), axis=1)
    assert acting[-2] == acting[-1] == 1 and np.any(acting > 1), acting
    solve = lambda d: physics._solve(m, d)
    full = jax.jit(jax.vmap(solve))(states)
    got = jax.jit(jax.vmap(lambda d: solve_where_rows_act(solve, template, d, 0.5,
                                                          inverse_mass=physics.inverse_mass)))(states)
    for field in ("qacc", "qfrc_constraint"):
        np.testing.assert_allclose(getattr(got, field), getattr(full, field), rtol=1e-5, atol=1e-4, err_msg=field)
    np.testing.assert_allclose(got._impl.efc_force, full._impl.efc_force, rtol=1e-5, atol=1e-4)
    assert np.all(np.asarray(got._impl.efc_force[-1]) == 0) and np.any(np.asarray(got._impl.efc_force[-2]) > 0)


@pytest.mark.slow
def test_an_acting_env_on_its_acting_rows_is_solved_as_on_all_rows(env):
    """`solve_where_rows_act`'s `rows_kept` with MJX's own solve, on bodies in contact with
    3 or 4 rows that can act, 3 kept: the full solve's accelerations and forces. (The
    default tests pin the env's calibration figures, which the solve on kept rows steps.)"""
    from mjx_pursuit.env.physics import solve_where_rows_act

    template = env.physics.template
    m = env.physics.mjx_model
    from mujoco.mjx._src import collision_driver, constraint, forward, smooth
    prepare = jax.jit(lambda d: forward.fwd_acceleration(m, forward.fwd_actuation(m, constraint.make_constraint(
        m, collision_driver.collision(m, smooth.kinematics(m, d))))))
    states = jax.tree.map(lambda *x: jnp.stack(x), *[prepare(d) for d in _contact_states(env.physics, count=6)])
    acting_rows = np.sum(np.any(np.asarray(states._impl.efc_J) != 0, axis=2), axis=1)
    assert np.any(acting_rows == 3) and np.any(acting_rows > 3), acting_rows  # kept, and solved on all rows
    solve = lambda d: env.physics._solve(m, d)
    full = jax.jit(jax.vmap(solve))(states)
    few = jax.jit(jax.vmap(lambda d: solve_where_rows_act(solve, template, d, 0.5, rows_kept=3)))(states)
    np.testing.assert_allclose(few.qacc, full.qacc, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(few._impl.efc_force, full._impl.efc_force, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("backend, off_cpu, kept, min_part", [
    ("cpu", False, 4, 1), ("gpu", False, None, 8192), ("gpu", True, 4, 8192)])
def test_acting_envs_are_solved_on_kept_rows_on_the_cpu_alone_unless_asked(env, monkeypatch, backend, off_cpu,
                                                                            kept, min_part):
    """A GPU pays a whole part's solve however few envs fill it, so the kept rows' second loop
    of parts is the CPU's alone by default (`Physics.acting_rows_kept_off_cpu`), and off the
    CPU the acting envs are solved in parts only where a part holds `ACCELERATOR_MIN_PART`."""
    from mjx_pursuit.env import physics as physics_module

    seen = []
    monkeypatch.setattr(physics_module, "solve_where_rows_act",
                        lambda solve, template, d, part, min_part, kept, *rest: seen.append((min_part, kept)) or d)
    monkeypatch.setattr(jax, "default_backend", lambda: backend)
    monkeypatch.setattr(env.physics, "acting_rows_kept_off_cpu", off_cpu)
    env.physics.solve(env.physics.mjx_model, env.physics.template)
    assert seen == [(min_part, kept)]


def test_a_body_that_sits_out_takes_no_kept_contact():
    """Under a contact budget MJX keeps the contacts of least distance; a body parked outside
    the arena lies behind a wall's plane, at a negative distance, and must not take the place
    of a playing body's contact."""
    env = PursuitEnv(EnvConfig(physics_variant="contacts8", pursuer_counts=(1, 1)), check_placement=False)
    physics = env.physics.with_options(max_contacts=2)
    assert physics.budget == 2 and physics.contact_pairs == 2
    body_on = jnp.asarray([True, False, False, True])
    pos = jnp.asarray([[0.94 - 1e-3, 0.0], [3.3, 3.0], [3.6, 3.0], [-0.5, 0.5]], jnp.float32)
    c = jax.jit(physics.contacts)(pos, jnp.asarray([[0.0, -0.5, 0.1]] * 3, jnp.float32), body_on)
    lay = env.layout
    on_geoms = set(np.asarray(lay.body_geom)[np.asarray(body_on)].tolist())
    sat_out = set(np.asarray(lay.body_geom).tolist()) - on_geoms
    assert not sat_out & set(np.asarray(c.geom).ravel().tolist()), np.asarray(c.geom)
    touching = np.asarray(c.dist) < np.asarray(c.margin)
    assert touching.sum() == 1 and int(lay.body_geom[0]) in np.asarray(c.geom)[touching]


def test_a_scene_with_damping_steps_with_mjx_step(tmp_path):
    xml = build_xml(3, 4).replace('<joint name="pursuer0_x" type="slide"',
                                  '<joint name="pursuer0_x" type="slide" damping="3"')
    assert 'damping="3"' in xml
    path = tmp_path / "damped.xml"
    path.write_text(xml)
    env = PursuitEnv(EnvConfig(scene=str(path)), check_placement=False)
    assert not env.physics.constant_stages and "damping" in constant_stages_blocker(env.physics.model)




@pytest.mark.parametrize("dt", [0.0, -0.02, float("nan"), float("inf"), 1e-9])
def test_a_timestep_that_is_not_finite_positive_or_bounded_is_one_named_error(dt):
    from mjx_pursuit.env.physics import MAX_SUBSTEPS, substeps
    from mjx_pursuit.scene.layout import SceneError

    with pytest.raises(SceneError, match="scene.xml: option timestep") as e:
        substeps(0.1, dt, "scene.xml")
    assert "\n" not in str(e.value)
    if dt == 1e-9:
        assert str(MAX_SUBSTEPS) in str(e.value)
    assert substeps(0.1, 0.02, "scene.xml") == 5


def test_the_builder_refuses_a_directory_as_its_file(tmp_path):
    from mjx_pursuit.scene.builder import main

    assert main([str(tmp_path), "--overwrite"]) == 2


def test_no_contact_pair_joins_two_static_geoms(env):
    """Walls and obstacles never touch one another, so MJX is asked for none of their pairs:
    on the default scene the 34 candidates are the 6 body pairs, 4 x 4 body-wall and 4 x 3
    body-obstacle pairs."""
    lay = env.layout
    moving = np.zeros(env.physics.model.ngeom, bool)
    moving[np.asarray(lay.body_geom)] = True
    pos = jnp.asarray([[-0.5, 0.5], [0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]], jnp.float32)
    pairs = np.asarray(jax.jit(env.physics.contacts)(pos, jnp.asarray([[0.0, 0.0, 0.1]] * 3, jnp.float32)).geom)
    assert moving[pairs].any(axis=1).all()
    assert env.physics.contact_pairs == 6 + 4 * 4 + 4 * 3


@pytest.fixture(scope="module", params=[v for v in PHYSICS_VARIANTS if v != "scene"])
def variant_env(request):
    """The default scene under each physics variant (the scene's own: tests/test_env.py)."""
    return PursuitEnv(EnvConfig(physics_variant=request.param), check_placement=False)


def test_each_physics_variant_steps_as_c_mujoco_does(variant_env):
    settings = PHYSICS_VARIANTS[variant_env.config.physics_variant]
    model = variant_env.physics.model
    assert model.opt.iterations == settings.get("iterations", 3)
    assert variant_env.physics.n_substeps == settings.get("substeps", 5)
    assert variant_env.physics.budget == settings.get("max_contacts")
    assert_steps_as_c_mujoco(variant_env)


@pytest.mark.slow
def test_each_physics_variant_keeps_penetration_within_the_bound(variant_env):
    """Driven at full speed into an obstacle, a wall and each other (every phase of a
    substep), no body goes deeper than a quarter of a pursuer's radius."""
    from mjx_pursuit.studies.penetration import measure

    report = measure(variant_env, box=False, steps=12)
    assert max(r["max_penetration"] for r in report.values()) < 0.015, report


@pytest.mark.parametrize("fields,named", [({"mjx_substep": "rounds"}, "mjx_substep"),
                                          ({"physics_variant": "contacts12"}, "physics_variant"),
                                          ({"warp_envs": 0}, "warp_envs")])
def test_what_mujoco_warp_cannot_step_is_refused_by_name(fields, named):
    with pytest.raises(ValueError, match=f"EnvConfig.{named}"):
        EnvConfig(mjx_impl="warp", **fields)


def test_mujoco_warp_without_warp_lang_is_one_named_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "warp", None)  # import warp fails
    with pytest.raises(ValueError, match=r"warp-lang.*mjx_pursuit\[warp\]"):
        PursuitEnv(EnvConfig(mjx_impl="warp"), check_placement=False)


def test_a_step_mapped_over_more_envs_than_allowed_is_refused_when_traced():
    from mjx_pursuit.env.physics import at_most

    guarded = lambda x: at_most(6, "the limit")(x) + 1
    assert jax.vmap(jax.vmap(guarded))(jnp.zeros((2, 3))).shape == (2, 3)
    assert float(guarded(jnp.zeros(()))) == 1.0
    with pytest.raises(ValueError, match="over 8 envs at once, more than the limit = 6"):
        jax.vmap(jax.vmap(guarded))(jnp.zeros((2, 4)))
    with pytest.raises(ValueError, match="over 7 envs"):
        jax.jit(jax.vmap(guarded))(jnp.zeros(7))


@pytest.mark.slow
def test_mujoco_warp_steps_as_c_mujoco_and_as_mjx_in_jax_does():
    """On MuJoCo Warp (its CPU backend here) the env passes the push test against C MuJoCo,
    moves a batch of bodies pressed into obstacles and each other as MJX in JAX does, and
    refuses a batch larger than its pool of contacts."""
    pytest.importorskip("warp")
    batch = 8
    warp = PursuitEnv(EnvConfig(mjx_impl="warp", warp_envs=batch), check_placement=False)
    assert not warp.physics.constant_stages and warp.physics.step_model.impl.value == "warp"
    assert_steps_as_c_mujoco(warp)
    starts = jax.vmap(warp.reset)(jax.random.split(jax.random.PRNGKey(0), batch))
    obstacles = starts.obstacles
    n = warp.layout.n_pursuers + warp.layout.n_evaders
    pos = obstacles[:, jnp.arange(n) % obstacles.shape[1], :2] + jnp.array([0.13, 0.0])  # touching, side by side
    pos = pos.at[:, -1].set(pos[:, 0] + jnp.array([0.0, 0.11]))  # the evader against pursuer 0
    push = jnp.broadcast_to(jnp.array([-2.0, 0.0]), pos.shape).at[:, -1].set(jnp.array([0.0, -2.0]))
    paths = {}
    for name, physics in (("warp", warp.physics), ("jax", PursuitEnv(EnvConfig(), check_placement=False).physics)):
        def roll(p, v, physics=physics):
            step = lambda c, _: (jax.vmap(physics.move)(c[0], c[1], push, obstacles), c[0])
            return jax.lax.scan(step, (p, v), None, length=10)[1]
        paths[name] = np.asarray(jax.jit(roll)(pos, jnp.zeros_like(pos)))
    np.testing.assert_allclose(paths["warp"], paths["jax"], atol=5e-4)  # two implementations, pressed hard
    contacts = jax.vmap(warp.physics.contacts)(jnp.asarray(paths["jax"][-1]), obstacles)
    assert np.all(np.sum(np.asarray(contacts.dist) < np.asarray(contacts.margin), axis=1) >= 2)  # pressed in every env
    with pytest.raises(ValueError, match="warp_envs"):
        jax.jit(jax.vmap(warp.physics.move)).lower(*(jnp.concatenate([x, x[:1]]) for x in (pos, pos, push, obstacles)))


@pytest.mark.parametrize("substep", ["auto", "fused"])
def test_newton_s_factor_is_written_out_only_in_scenes_of_few_dofs(tmp_path, monkeypatch, substep):
    """Newton's written-out factor (`_newton_gradient`) takes ops that grow as the cube of the
    dofs: 'auto' and 'fused' use it in the default scene's 8 dofs and leave a 20-dof swarm
    to MJX's factorisation, so the swarm's program stays small."""
    from mjx_pursuit.env import physics as physics_module

    calls = []
    original = physics_module._newton_gradient
    monkeypatch.setattr(physics_module, "_newton_gradient", lambda *a, **k: calls.append(1) or original(*a, **k))
    swarm = tmp_path / "swarm.xml"
    swarm.write_text(build_xml(9, 4))
    for fields, nv, written_out in (({}, 8, True), ({"scene": str(swarm)}, 20, False)):
        physics = PursuitEnv(EnvConfig(mjx_substep=substep, **fields), check_placement=False).physics
        m = physics.mjx_model
        assert m.nv == nv
        calls.clear()
        jax.eval_shape(functools.partial(physics._solve, m), physics.template)
        assert bool(calls) == written_out, (fields, calls)


def test_auto_solves_fused_with_its_line_search_written_out_off_the_cpu_in_scenes_of_few_dofs(tmp_path,
                                                                                            monkeypatch):
    """mjx_substep 'auto' keeps MJX's loops on the CPU; off it, in the default scene's 8 dofs,
    it solves as 'fused' with the line search written out (no loop left in the solve), and
    leaves a 20-dof swarm, and a physics with `fused_off_cpu` off, in MJX's loop."""
    swarm = tmp_path / "swarm.xml"
    swarm.write_text(build_xml(9, 4))
    scene = PursuitEnv(EnvConfig(), check_placement=False).physics
    others = (PursuitEnv(EnvConfig(scene=str(swarm)), check_placement=False).physics,
              PursuitEnv(EnvConfig(), check_placement=False).physics)
    others[1].fused_off_cpu = False
    looped = lambda physics: "while" in str(jax.make_jaxpr(functools.partial(physics._solve, physics.mjx_model))(
        physics.template))
    assert not scene.auto_fused and looped(scene)
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")  # read when the solve is traced
    assert scene.auto_fused and not looped(scene)
    for physics in others:
        assert not physics.auto_fused and looped(physics)


def test_the_contact_budget_ranks_pairwise_only_up_to_rank_max():
    """Under a contact budget the nearest contacts are ranked pairwise (`top_k_by_rank`) among
    at most `Physics.rank_max` candidates and by `lax.top_k` beyond: `contacts12` on the
    default scene has 34 candidates."""
    physics = PursuitEnv(EnvConfig(physics_variant="contacts12"), check_placement=False).physics
    m = physics.mjx_model
    seen = {}
    for most in (34, 33):
        physics.rank_max = most  # an instance's, read when the collision is traced
        seen[most] = "top_k" in str(jax.make_jaxpr(functools.partial(physics.collision, m))(physics.template))
    assert seen == {34: False, 33: True}
