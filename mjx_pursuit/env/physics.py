"""The bodies' motion: MuJoCo's contacts and constraint solver stepped by MJX, or the
pass-through reference without contacts.

One control step of `control_dt` is a `lax.scan` of substeps of the scene's timestep.
Obstacles are mocap bodies: each env's obstacle positions go into its `mocap_pos`. Speed
caps act through the control: in every substep the commanded acceleration is cut so the
velocity at the substep's end is within the body's max speed. Bodies and obstacles that
sit an episode out (`playing`) touch nothing: their geoms' contact margin is set so far
below zero in that env's model that no contact of theirs is ever active. Where the scene
or the physics variant sets a contact budget (MJX keeps only the nearest contacts), their
radius is set so far below zero too, so their contacts are never among the nearest.
Contacts in a scene that lies in one plane are computed as discs and lines
(`planar_colliders`, `planar_collision`). Under `vmap` the constraint solve runs only in the
envs whose rows can act, an env with one such row in closed form (`solve_where_rows_act`,
`one_row_solve`; by default on the CPU, and on large batches elsewhere), and MuJoCo Warp
can step the substeps in place of MJX in JAX (`EnvConfig.mjx_impl`).

Every use of MJX's internals (`mujoco.mjx._src`, `Data._impl`) in the package is in this
module, and `check_mjx` says whether the installed MJX still has each piece it relies on.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import inspect
import io
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

with contextlib.redirect_stdout(io.StringIO()):  # MJX prints when its optional warp backend is absent
    from mujoco import mjx
    from mujoco.mjx._src import collision_driver, constraint, forward, smooth, solver, support

from mjx_pursuit.env.config import PHYSICS_VARIANTS, EnvConfig
from mjx_pursuit.scene.layout import SceneError, SceneLayout, physics_model

OFF_MARGIN = -1e4
"""A sitting-out geom's contact margin: its contacts' distance minus their margin stays
positive, so none is ever active (MJX's contact rows are active where that is negative)."""
OFF_RADIUS = -1e4
"""A sitting-out body's geom radius where MJX keeps only the nearest contacts: its contacts'
distances become huge, so none takes a kept place (parked outside the arena, the body lies
behind a wall's plane, at a negative distance that would otherwise be among the nearest)."""
BUDGET = "max_contact_points"
"""The custom numeric by which a scene tells MJX how many contacts to keep per physics step."""

MJX_INTERNALS = {
    "smooth.kinematics": (smooth, "kinematics", ("m", "d")),
    "collision_driver.collision": (collision_driver, "collision", ("m", "d")),
    "constraint.make_constraint": (constraint, "make_constraint", ("m", "d")),
    "forward.fwd_actuation": (forward, "fwd_actuation", ("m", "d")),
    "forward.fwd_acceleration": (forward, "fwd_acceleration", ("m", "d")),
    "solver.solve": (solver, "solve", ("m", "d")),
    "forward.euler": (forward, "euler", ("m", "d")),
}
"""The private MJX functions the lean substep calls: (module, name, leading parameters)."""
ROWS_INTERNALS = {
    "constraint._efc_contact_frictionless": (constraint, "_efc_contact_frictionless", ("m", "d")),
    "constraint._row": (constraint, "_row", ("j",)),
    "support.jac": (support, "jac", ("m", "d", "point", "body_id")),
    "constraint._kbi": (constraint, "_kbi", ("m", "solref", "solimp", "pos")),
    "solver._update_gradient": (solver, "_update_gradient", ("m", "d", "ctx")),
    "collision_driver._geom_groups": (collision_driver, "_geom_groups", ("m",)),
    "collision_driver._contact_groups": (collision_driver, "_contact_groups", ("m", "d")),
    "collision_driver._numeric": (collision_driver, "_numeric", ("m", "name")),
}
"""What `frictionless_rows`, `planar_colliders` and `planar_collision` call, and the MJX
functions that `frictionless_rows`, `constant_impedance` and `_newton_gradient` stand in
for."""
ROUNDS_INTERNALS = {
    "solver.Context.create": (solver.Context, "create", ("m", "d", "grad")),
    "solver._linesearch": (solver, "_linesearch", ("m", "d", "ctx")),
    "solver._update_constraint": (solver, "_update_constraint", ("m", "d", "ctx")),
    "solver._rescale": (solver, "_rescale", ("m", "d", "value")),
    "support.full_m": (support, "full_m", ("m", "d")),
    "solver._while_loop_scan": (solver, "_while_loop_scan", ("cond_fun", "body_fun", "init_val", "max_iter")),
}
"""What `solve_in_rounds` calls of MJX's solver besides those, and the loop of the line
search that it writes out (`written_out_loop`)."""
CONTACT_FIELDS = ("geom", "dist", "includemargin")
"""What `contacts` reads of `Data._impl.contact`."""


class MJXMismatch(RuntimeError):
    """The installed MJX lacks a private piece this module relies on."""


def check_mjx(internals=MJX_INTERNALS, data: mjx.Data | None = None) -> None:
    """Raise MJXMismatch naming the first private function (and its leading parameters)
    or contact field that the installed MJX no longer has. `data`: MJX data whose
    contacts to check (None checks the functions only)."""
    version = getattr(mujoco, "__version__", "?")
    for what, (module, name, params) in internals.items():
        fn = getattr(module, name, None)
        if not callable(fn):
            raise MJXMismatch(f"MJX {version} has no mujoco.mjx._src.{what}; set EnvConfig.mjx_substep='step' "
                              "or install mujoco-mjx 3.17.0")
        got = tuple(inspect.signature(fn).parameters)[:len(params)]
        if got != params:
            raise MJXMismatch(f"MJX {version}: mujoco.mjx._src.{what} takes {got}, expected {params}; set "
                              "EnvConfig.mjx_substep='step' or install mujoco-mjx 3.17.0")
    if data is not None:
        contact = getattr(getattr(data, "_impl", None), "contact", None)
        missing = [f for f in CONTACT_FIELDS if not hasattr(contact, f)]
        if missing:
            raise MJXMismatch(f"MJX {version}: Data._impl.contact lacks {missing}; install mujoco-mjx 3.17.0")


def dense_mass(model: mujoco.MjModel) -> np.ndarray:
    """The mass matrix [nv, nv] of `model` at its reference pose, by C MuJoCo."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    dense = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, dense)
    return dense


def constant_stages_blocker(model: mujoco.MjModel) -> str | None:
    """Why some of MJX's per-step stages could change with the state in `model`, or None.
    With slide joints only, bodies translate without turning, so the mass matrix and its
    factorisation, the com-based quantities, bias and passive forces and actuator moments
    are the same in every state, provided nothing else makes forces depend on position or
    velocity: no springs or damping, fluid forces, tendons, flexes or plugins, and fixed-gain
    actuators without bias or dynamics on joints. Then a substep runs only kinematics,
    collision, constraints, actuation, acceleration, the solver and Euler (`Physics.substep`)."""
    checks = [
        (model.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER, "the scene's integrator is not Euler"),
        (np.any(model.jnt_type != mujoco.mjtJoint.mjJNT_SLIDE), "a joint other than slide"),
        (any(np.any(getattr(model, f, 0)) for f in (
            "jnt_stiffness", "jnt_stiffnesspoly", "dof_damping", "dof_dampingpoly")), "joint springs or damping"),
        (any(np.any(getattr(model, f, 0)) for f in ("actuator_damping", "actuator_dampingpoly")),
         "actuator damping"),
        (model.opt.density > 0 or model.opt.viscosity > 0, "fluid forces (density or viscosity)"),
        (model.ntendon > 0 or model.nflex > 0 or model.nplugin > 0, "tendons, flexes or plugins"),
        (np.any(model.actuator_dyntype != mujoco.mjtDyn.mjDYN_NONE), "actuator dynamics"),
        (np.any(model.actuator_gaintype != mujoco.mjtGain.mjGAIN_FIXED), "a non-fixed actuator gain"),
        (np.any(model.actuator_biastype != mujoco.mjtBias.mjBIAS_NONE), "an actuator bias"),
        (np.any(model.actuator_trntype != mujoco.mjtTrn.mjTRN_JOINT), "a non-joint transmission"),
    ]
    return next((why for bad, why in checks if bad), None)


def slide_jacobians(model: mujoco.MjModel, cdof: np.ndarray) -> np.ndarray:
    """The point Jacobians [nbody, nv, 3] of a scene whose joints all slide, `cdof` [nv, 6]
    its motion axes: MJX's `support.jac` of any point on body b is each dof's axis where the
    dof moves b or an ancestor of b, since a slide's motion has no rotational part, so the
    point's offset from the com drops out; the same in every state, where MJX computes it
    per contact with a scan over the body tree."""
    moves = np.zeros((model.nbody, model.nbody), bool)  # [b, a]: a is b or an ancestor of b
    for b in range(model.nbody):
        a = b
        while True:
            moves[b, a] = True
            if a == 0:
                break
            a = model.body_parentid[a]
    return np.asarray(cdof, np.float32)[None, :, 3:] * moves[:, model.dof_bodyid][:, :, None]


def slide_kinematics(model: mujoco.MjModel, template: mjx.Data, jacobians: jax.Array):
    """MJX's `smooth.kinematics`, (m, d) -> d, for a scene whose joints all slide on bodies
    that are children of the world, and whose mocap bodies have no children, or None: then
    nothing turns, every frame keeps the orientation it has at the reference pose
    (`template`, C MuJoCo's forward pass there), and every position is that pose's plus
    each slide's axis times its travel, or a mocap body's position: a few multiply-adds,
    where MJX walks the body tree. `jacobians`: the scene's `slide_jacobians`, the axes
    each body moves along."""
    child_of = model.body_parentid
    mocap = np.nonzero(model.body_mocapid >= 0)[0]
    if (np.any(model.jnt_type != mujoco.mjtJoint.mjJNT_SLIDE) or np.any(child_of[model.jnt_bodyid] != 0)
            or np.any(np.isin(child_of[1:], mocap))):
        return None
    cdof = np.asarray(template.cdof, np.float32)
    dof_qpos = model.jnt_qposadr[model.dof_jntid]
    # a joint's anchor moves with the slides before it on its body (MJX's order)
    before = (model.dof_bodyid[None, :] == model.dof_bodyid[:, None]) & (np.arange(model.nv)[None, :] <
                                                                         np.arange(model.nv)[:, None])
    xpos0 = template.xpos
    return functools.partial(_slide_kinematics, SlideFrames(
        jacobians, jnp.asarray(cdof[None, :, 3:] * before[:, :, None]),
        jnp.asarray(dof_qpos), jnp.asarray(model.qpos0[dof_qpos], jnp.float32), xpos0, template.xanchor,
        template.xipos - xpos0, jnp.asarray(model.geom_bodyid), template.geom_xpos - xpos0[model.geom_bodyid],
        jnp.asarray(model.site_bodyid), template.site_xpos - xpos0[model.site_bodyid],
        jnp.asarray(mocap), jnp.asarray(model.body_mocapid[mocap])))


class SlideFrames(NamedTuple):
    """What `slide_kinematics` reads: the slides' axes per body [nbody, nv, 3] and per
    joint's anchor [njnt, nv, 3], each dof's qpos address and reference value, and the
    reference pose's positions and offsets; where the mocap bodies are and their slots."""
    axes: jax.Array
    anchor_axes: jax.Array
    dof_qpos: jax.Array
    qpos0: jax.Array
    xpos0: jax.Array
    xanchor0: jax.Array
    ipos: jax.Array
    geom_body: jax.Array
    geom_pos: jax.Array
    site_body: jax.Array
    site_pos: jax.Array
    mocap_body: jax.Array
    mocap_slot: jax.Array


def _slide_kinematics(f: SlideFrames, m: mjx.Model, d: mjx.Data) -> mjx.Data:
    travel = d.qpos[f.dof_qpos] - f.qpos0  # [nv]
    xpos = f.xpos0 + jnp.sum(f.axes * travel[None, :, None], axis=1)
    xpos = xpos.at[f.mocap_body].set(d.mocap_pos[f.mocap_slot])
    return d.replace(xpos=xpos, xipos=xpos + f.ipos, geom_xpos=xpos[f.geom_body] + f.geom_pos,
                     site_xpos=xpos[f.site_body] + f.site_pos,
                     xanchor=f.xanchor0 + jnp.sum(f.anchor_axes * travel[None, :, None], axis=1))


PLANE, SPHERE, CAPSULE = (int(t) for t in (mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_SPHERE,
                                            mujoco.mjtGeom.mjGEOM_CAPSULE))


def planar_colliders(model: mujoco.MjModel, mjx_model: mjx.Model, template: mjx.Data):
    """Collision functions ((m, d, key, geom) -> (dist, pos, normal), as MJX's
    `collision_driver._COLLISION_FUNC` but with the normal for the frame) for a scene in
    which everything that collides lies in one plane and touches without friction (condim
    1): spheres that slide in x and y at one height, upright capsules that span that height,
    and upright planes. Then each contact is one between two discs or a disc and a line,
    computed from x and y alone: the same numbers to float rounding, where MJX's work in
    three dimensions, find the closest point on each capsule's segment and normalise the
    normal twice, each time checking it for zero. -> a dict of the scene's pair types for
    `planar_collision`, or None where the scene is not of this kind (or MJX culls pairs in a
    broad phase, `max_geom_pairs`)."""
    if collision_driver._numeric(mjx_model, "max_geom_pairs") > -1:
        return None
    groups = collision_driver._geom_groups(mjx_model)
    kinds = {tuple(int(t) for t in key.types) for key in groups}
    if not kinds or not kinds <= set(_PLANAR) or any(int(key.condim) != 1 for key in groups):
        return None
    pairs = np.array([g[:2] for ids in groups.values() for g in ids])
    types = model.geom_type[pairs]
    xpos, xmat = np.asarray(template.geom_xpos), np.asarray(template.geom_xmat)
    spheres = np.unique(pairs[types == SPHERE])
    axis_z = np.asarray(template.cdof)[:, 5]
    moving = np.isin(model.geom_bodyid, np.append(model.dof_bodyid, np.nonzero(model.body_mocapid >= 0)[0]))
    height = xpos[spheres, 2]
    capsule_pairs = pairs[types[:, 1] == CAPSULE]
    sphere_z, (cap_z, half) = xpos[capsule_pairs[:, 0], 2], (xpos[capsule_pairs[:, 1], 2],
                                                           model.geom_size[capsule_pairs[:, 1], 1])
    planes = np.unique(pairs[types == PLANE])
    if (np.any(axis_z != 0) or np.any(height != height[0]) or np.any(np.abs(xmat[capsule_pairs[:, 1], 2, 2]) != 1)
            or np.any(np.abs(sphere_z - cap_z) > half) or np.any(xmat[planes, 2, 2] != 0) or np.any(moving[planes])):
        return None
    return dict(_PLANAR)


def planar_collision(m: mjx.Model, d: mjx.Data, functions: dict) -> mjx.Data:
    """MJX's `collision_driver.collision` with `planar_colliders`' `functions`: the same
    contacts in the same order, the contact budget's nearest kept (by `jax.lax.top_k`, as
    MJX), but each contact's normal carried in place of its frame until every group is
    joined and the budget applied, and the frames then built from the normals at once, so
    the tangents' zeros are never gathered or joined and XLA drops them where a row reads
    only the normal."""
    if d._impl.ncon == 0:
        return d
    joined = []
    for key, contact in collision_driver._contact_groups(m, d).items():
        dist, pos, normal = functions[key.types](m, d, key, contact.geom)
        joined.append(contact.replace(dist=dist, pos=pos, frame=normal))
    contact = jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *joined)  # condim 1 alone: one group
    budget = collision_driver._numeric(m, "max_contact_points")
    if -1 < budget < contact.dist.shape[0]:
        _, idx = jax.lax.top_k(-contact.dist, k=budget)
        contact = jax.tree_util.tree_map(lambda x: x[idx], contact)
    return d.tree_replace({"_impl.contact": contact.replace(frame=_frames(contact.frame))})


def _frames(n: jax.Array) -> jax.Array:
    """Contact frames [P, 3, 3] of unit normals n [P, 3]: the normal, then zero rows where
    MJX's `math.make_frame` has the tangents, which a frictionless contact's row never reads
    (MJX keeps the first row of the frame's product) and which cost more than the contact."""
    return jnp.concatenate([n[:, None], jnp.zeros(n.shape[:1] + (2, 3), n.dtype)], axis=1)


def _discs(x1, y1, r1, x2, y2, r2, z):
    """The contact of discs (x1, y1, r1) and (x2, y2, r2) [P] at height z: MJX's
    `_sphere_sphere` in the plane, the normal from the first to the second."""
    dx, dy = x2 - x1, y2 - y1
    norm = jnp.where((jnp.abs(dx) <= 1e-8) & (jnp.abs(dy) <= 1e-8), 0.0, jnp.sqrt(dx * dx + dy * dy))
    nx, ny = dx / (norm + 1e-6 * (norm == 0.0)), dy / (norm + 1e-6 * (norm == 0.0))
    nx = jnp.where(norm == 0.0, 1.0, nx)
    dist = norm - (r1 + r2)
    n = jnp.stack([nx, ny, jnp.zeros_like(nx)], axis=-1)
    pos = jnp.stack([x1 + nx * (r1 + 0.5 * dist), y1 + ny * (r1 + 0.5 * dist), z], axis=-1)
    return dist, pos, n


def _planar_sphere_disc(m: mjx.Model, d: mjx.Data, _key, geom: jax.Array):
    """A sphere's contact with a sphere, or with an upright capsule, whose closest point to
    the sphere is on its axis at the sphere's height."""
    g1, g2 = geom.T
    p1, p2 = d.geom_xpos[g1], d.geom_xpos[g2]
    return _discs(p1[:, 0], p1[:, 1], m.geom_size[g1, 0], p2[:, 0], p2[:, 1], m.geom_size[g2, 0], p1[:, 2])


def _planar_plane_sphere(m: mjx.Model, d: mjx.Data, _key, geom: jax.Array):
    g1, g2 = geom.T
    n, q, p, r = d.geom_xmat[g1, :, 2], d.geom_xpos[g1], d.geom_xpos[g2], m.geom_size[g2, 0]
    dist = (p[:, 0] - q[:, 0]) * n[:, 0] + (p[:, 1] - q[:, 1]) * n[:, 1] - r
    pos = p - n * (r + 0.5 * dist)[:, None]
    return dist, pos, n


_PLANAR = {(PLANE, SPHERE): _planar_plane_sphere, (SPHERE, SPHERE): _planar_sphere_disc,
           (SPHERE, CAPSULE): _planar_sphere_disc}


def frictionless_rows(m: mjx.Model, d: mjx.Data, jacobians: jax.Array | None = None):
    """The constraint rows of the frictionless contacts, as MJX's own
    (`constraint._efc_contact_frictionless`) with each row's Jacobian written as the contact
    normal dotted into the difference of the two bodies' point Jacobians, by multiply and
    sum. MJX multiplies the whole 3 x 3 contact frame into that difference and keeps the
    first row: the same numbers, but on XLA's CPU backend a small matrix product per
    contact, the costliest op of a substep (docs/performance.md, "On the 2-core CPU").
    `jacobians` [nbody, nv, 3]: the point Jacobians where they are the same for every point
    and state (`slide_jacobians`), read per body, a row then the normal's components along
    the axes some body moves along (a planar scene's normal has no part that could act)
    times the constant difference, summed; None: by MJX's `support.jac`."""
    contact = d._impl.contact
    ids = np.nonzero(contact.dim == 1)[0]
    if ids.size == 0:
        return None
    c = contact if ids.size == contact.dim.size else jax.tree_util.tree_map(lambda x: x[ids], contact)
    bodies = jnp.asarray(m.geom_bodyid)[c.geom]  # [C, 2]
    normal, depth = c.frame[:, 0], c.dist - c.includemargin
    touching = depth < 0
    if jacobians is None:
        jac = jax.vmap(lambda p, b: support.jac(m, d, p, b)[0])
        apart = jac(c.pos, bodies[:, 1]) - jac(c.pos, bodies[:, 0])  # [C, nv, 3]
        j = jnp.sum(apart * normal[:, None], axis=2)
    else:
        apart = jacobians[bodies[:, 1]] - jacobians[bodies[:, 0]]
        axes = [k for k in range(3) if np.any(np.asarray(jacobians)[..., k])]
        j = sum((normal[:, k, None] * apart[:, :, k] for k in axes), jnp.zeros(apart.shape[:2], apart.dtype))
    invweight = m.body_invweight0[bodies[:, 0], 0] + m.body_invweight0[bodies[:, 1], 0]
    return jax.vmap(constraint._row)(j * touching[:, None], depth * touching, depth, invweight, c.solref, c.solimp,
                                     c.includemargin, jnp.zeros_like(depth))


def uniform_solimp(model: mujoco.MjModel) -> np.ndarray | None:
    """The impedance parameters (solimp) that every constraint row of `model` has, or None:
    where the only rows are contacts between colliding geoms that all have the same solimp
    (no explicit contact pairs, equality constraints, joint limits or friction loss)."""
    colliding = (model.geom_contype | model.geom_conaffinity) > 0
    if model.npair or model.neq or np.any(model.jnt_limited) or np.any(model.dof_frictionloss) or not colliding.any():
        return None
    solimp = np.unique(model.geom_solimp[colliding], axis=0)
    return solimp[0] if len(solimp) == 1 else None


def constant_impedance(solimp: np.ndarray):
    """MJX's `constraint._kbi` (each row's stiffness, damping and impedance) for rows that
    all have the impedance parameters `solimp`, taken as constants: MJX reads them per row,
    and under a contact budget they are gathered per env, so its two powers with the
    exponent read at run time are `exp(log)` pairs per row, where a constant integer
    exponent is a product."""
    dmin, dmax, width, mid, power = (float(v) for v in solimp)
    dmin, dmax, mid = (float(np.clip(v, mujoco.mjMINIMP, mujoco.mjMAXIMP)) for v in (dmin, dmax, mid))
    width, power = max(mujoco.mjMINVAL, width), max(1.0, power)
    power = int(power) if power.is_integer() else power
    low, high = 1.0 / mid ** (power - 1), 1.0 / (1 - mid) ** (power - 1)

    def kbi(m, solref, _solimp, pos):
        timeconst, dampratio = solref
        if not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_REFSAFE:
            timeconst = jnp.maximum(timeconst, 2 * m.opt.timestep)
        k = 1 / (dmax * dmax * timeconst * timeconst * dampratio * dampratio)
        b = 2 / (dmax * timeconst)
        k = jnp.where(solref[0] <= 0, -solref[0] / (dmax * dmax), k)
        b = jnp.where(solref[1] <= 0, -solref[1] / dmax, b)
        x = jnp.abs(pos) / width
        y = jnp.where(x < mid, low * x**power, 1 - high * (1 - x) ** power)
        imp = jnp.clip(dmin + y * (dmax - dmin), dmin, dmax)
        return k, b, jnp.where(x > 1.0, dmax, imp)

    return kbi


@contextlib.contextmanager
def _standing_in(module, name: str, replacement, when: bool = True):
    """MJX's `module.name` replaced by `replacement` while the block runs (where `when`;
    otherwise nothing changes): MJX looks its functions up when it calls them, i.e. while
    the caller is traced."""
    if not when:
        yield
        return
    own = getattr(module, name)
    setattr(module, name, replacement)
    try:
        yield
    finally:
        setattr(module, name, own)


def top_k_by_rank(x: jax.Array, k: int, block: int = 16) -> tuple[jax.Array, jax.Array]:
    """`jax.lax.top_k` of x [..., n]: the k largest, in descending order, ties to the lower
    index, found by counting for each entry those that come before it and picking each
    rank's entry by a one-hot sum. For the few contacts of a substep it is a handful of
    fused compares, where XLA's CPU backend calls a sort routine per env. The counts run
    over the second-to-last axis, which the CPU code vectorises along the last, in blocks of
    `block` entries, each a fused compare and sum (as in `_newton_gradient`)."""
    i = jnp.arange(x.shape[-1])
    first, then = x[..., :, None], x[..., None, :]
    before = lambda a, b: (first[..., a:b, :] > then) | ((first[..., a:b, :] == then) & (i[a:b, None] < i[None, :]))
    rank = sum((jnp.sum(before(a, a + block), axis=-2) for a in range(0, x.shape[-1], block)), 0)  # [..., n]
    pick = rank[..., :, None] == jnp.arange(k)  # [..., n, k]
    return jnp.sum(jnp.where(pick, first, 0), axis=-2), jnp.sum(jnp.where(pick, i[:, None], 0), axis=-2)


def _top_k_few(x: jax.Array, k: int, most: int, own=jax.lax.top_k):
    """`top_k_by_rank` over at most `most` candidates, else `own` (`jax.lax.top_k`)."""
    return top_k_by_rank(x, k) if x.shape[-1] <= most else own(x, k)


def at_most(count: int, name: str, so_far: int = 1):
    """The identity on an array, refused where it is traced under `vmap` over more than
    `count` entries, all levels together (`name`: what sets count, for the error; `so_far`:
    the entries of the levels already counted)."""

    @jax.custom_batching.custom_vmap
    def same(x):
        return x

    @same.def_vmap
    def mapped(axis_size, in_batched, x):
        total = so_far * axis_size
        if total > count:
            raise ValueError(f"the physics is stepped over {total} envs at once, more than {name} = {count}; "
                             f"set {name} to at least {total}")
        return at_most(count, name, total)(x), in_batched[0]

    return same


SOLVER_READS = ("qacc_smooth", "qacc_warmstart", "qfrc_smooth", "_impl.efc_J", "_impl.efc_D", "_impl.efc_aref",
                "_impl.efc_frictionloss")
"""What MJX's constraint solve reads of the data that changes from state to state (besides
what the constant stages hold: the mass matrix)."""
SOLVER_WRITES = ("qacc", "qfrc_constraint", "_impl.efc_force")
"""What it writes that the substep keeps."""


def _field(d, path: str):
    return functools.reduce(getattr, path.split("."), d)


def _mapped_all(axis_size: int, in_batched, reads: dict) -> dict:
    return {k: v if in_batched[0][k] else jnp.broadcast_to(v, (axis_size,) + v.shape) for k, v in reads.items()}


ROW_FIELDS = ("efc_type", "efc_J", "efc_pos", "efc_margin", "efc_frictionloss", "efc_D", "efc_aref", "efc_force")
"""MJX data's fields of one entry per constraint row (`Data._impl`)."""


def solve_where_rows_act(solve, template: mjx.Data, d: mjx.Data, part: float = 0.125, min_part: int = 1,
                         rows_kept: int | None = None, kept_min_part: int = 1,
                         inverse_mass: jax.Array | None = None) -> mjx.Data:
    """`solve(d)` (MJX's constraint solve, the scene's model fixed), where under `vmap` only
    the envs with a constraint row that can act are solved: in an env whose every row has a
    zero Jacobian and a zero reference acceleration, no force can act, and the solve's
    minimum is the unconstrained acceleration qacc_smooth, with no force (MJX reaches it up
    to rounding, at the full cost). The acting envs are gathered to the front and solved in
    parts of `part` of the batch, as many as they fill, by a loop on the batch, not per env;
    nested maps are solved as one batch; a batch whose part would hold fewer than
    `min_part` envs is solved whole. `rows_kept`: an acting env with at most that many rows
    that can act is solved with those rows alone (and others that cannot, to fill), which
    is the same solve, since a row that cannot act adds nothing to its cost, gradient,
    Hessian or line search; the others with all rows; only where a part holds at least
    `kept_min_part` envs, since it compiles a second solve. `inverse_mass` [nv, nv]: where
    the mass matrix is the same in every state, an env with one row that can act, most
    acting envs, is solved in closed form (`one_row_solve`), over the batch, where the parts
    are solved. Only where every row is a contact's (no equality or friction-loss rows,
    which MJX keeps first and always active).
    `template`: unbatched data that supplies everything else the solve reads (the constant
    stages)."""
    rows = int(template._impl.efc_J.shape[0])
    if rows_kept is not None and (rows_kept >= rows or template._impl.ne or template._impl.nf):
        rows_kept = None

    def solved(reads: dict) -> dict:
        out = solve(template.tree_replace(reads))
        return {k: _field(out, k) for k in SOLVER_WRITES}

    def solved_on_kept_rows(reads: dict) -> dict:
        """`solved` on the `rows_kept` rows that can act first (`reads["rows acting"]`),
        then ones that cannot."""
        reads = dict(reads)
        acts = reads.pop("rows acting")
        full = template.tree_replace(reads)
        # the rows that can act first, then the others, each in order (a stable sort, by scatter)
        slot = jnp.where(acts, jnp.cumsum(acts), jnp.sum(acts) + jnp.cumsum(~acts)) - 1
        keep = jnp.zeros(rows_kept, jnp.int32).at[slot].set(jnp.arange(rows, dtype=jnp.int32), mode="drop")
        impl = full._impl.replace(nefc=rows_kept, **{f: getattr(full._impl, f)[keep] for f in ROW_FIELDS})
        out = solve(full.replace(_impl=impl))
        force = jnp.zeros(rows, out._impl.efc_force.dtype).at[keep].set(out._impl.efc_force)
        return {"qacc": out.qacc, "qfrc_constraint": out.qfrc_constraint, "_impl.efc_force": force}

    def over_batch(reads: dict) -> dict:
        """The solve of a batch [B, ...] of every field."""
        size = reads["qacc_smooth"].shape[0]
        k = max(1, math.ceil(size * part))
        if k >= size or k < min_part:  # the whole batch at once: no gathering
            return jax.vmap(solved)(reads)
        rows_acting = jax.vmap(_rows_acting)(reads["_impl.efc_J"], reads["_impl.efc_aref"])  # [B, rows]
        acting = jnp.sum(rows_acting, axis=1)
        out = {"qacc": reads["qacc_smooth"], "qfrc_constraint": jnp.zeros_like(reads["qacc_smooth"]),
               "_impl.efc_force": jnp.zeros_like(reads["_impl.efc_aref"])}
        if inverse_mass is not None:
            once = jax.vmap(functools.partial(one_row_solve, inverse_mass))(reads, rows_acting)
            out = jax.tree_util.tree_map(lambda o, x: jnp.where(_lead(acting == 1, x), x, o), out, once)
            acting = jnp.where(acting == 1, 0, acting)
        if rows_kept is None or k < kept_min_part:
            return _in_parts(solved, acting > 0, reads, out, k)
        out = _in_parts(solved_on_kept_rows, (acting > 0) & (acting <= rows_kept),
                        reads | {"rows acting": rows_acting}, out, k)
        return _in_parts(solved, acting > rows_kept, reads, out, k)

    @jax.custom_batching.custom_vmap
    def flat(reads):  # every field [B, ...]
        return over_batch(reads)

    @flat.def_vmap
    def flat_mapped(axis_size, in_batched, reads):  # mapped again: one batch of both levels
        full = _mapped_all(axis_size, in_batched, reads)
        out = flat({k: v.reshape((-1,) + v.shape[2:]) for k, v in full.items()})
        lead = full["qacc_smooth"].shape[:2]
        return {k: v.reshape(lead + v.shape[1:]) for k, v in out.items()}, {k: True for k in SOLVER_WRITES}

    @jax.custom_batching.custom_vmap
    def one(reads):  # a single env
        return solved(reads)

    @one.def_vmap
    def one_mapped(axis_size, in_batched, reads):
        return flat(_mapped_all(axis_size, in_batched, reads)), {k: True for k in SOLVER_WRITES}

    return d.tree_replace(one({k: _field(d, k) for k in SOLVER_READS}))


def one_row_solve(inverse_mass: jax.Array, reads: dict, rows_acting: jax.Array) -> dict:
    """MJX's constraint solve (SOLVER_READS -> SOLVER_WRITES) of an env whose one row that
    can act is the one `rows_acting` [rows] marks, the mass matrix's inverse [nv, nv]
    constant: the minimum of Gauss's cost plus the row's, in closed form. With j the row's
    Jacobian, D its stiffness and aref its reference acceleration, the row acts where the
    unconstrained acceleration a0 would have j a0 < aref, with the force f = D (aref - j a0)
    / (1 + D j M⁻¹ jᵀ), and a = a0 + M⁻¹ jᵀ f: the point MJX's Newton iterations reach (on
    one row they land on it once its side is known), to float rounding."""
    row = jnp.argmax(rows_acting)
    j, d, aref = (reads[f"_impl.efc_{f}"][row] for f in ("J", "D", "aref"))
    a0 = reads["qacc_smooth"]
    moved = jnp.sum(inverse_mass * j[None, :], axis=1)  # M⁻¹ jᵀ
    short = aref - jnp.sum(j * a0)
    force = jnp.where(short > 0, d * short / (1 + d * jnp.sum(j * moved)), 0.0)
    return {"qacc": a0 + moved * force, "qfrc_constraint": j * force,
            "_impl.efc_force": jnp.where(rows_acting, force, 0.0)}


def _lead(mask: jax.Array, x: jax.Array) -> jax.Array:
    """mask [n] shaped to broadcast against x [n, ...]."""
    return mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim))


def _rows_acting(j: jax.Array, aref: jax.Array) -> jax.Array:
    """Which of an env's constraint rows (Jacobian j [rows, nv], reference acceleration aref
    [rows]) can act: those with either nonzero."""
    return jnp.any(j != 0, axis=1) | (aref != 0)


def _in_parts(fn, which: jax.Array, reads: dict, out: dict, k: int) -> dict:
    """`out` [B, ...] with the envs `which` [B] replaced by vmap(fn) of their `reads`: those
    envs gathered to the front and mapped k at a time, in a loop of as many parts as they
    fill."""
    size = which.shape[0]
    slots = -(-size // k) * k  # their ids first, then `size` (no env): another env's slot is past the end
    order = jnp.full(slots, size).at[jnp.where(which, jnp.cumsum(which) - 1, slots)].set(jnp.arange(size),
                                                                                     mode="drop")

    def one_part(i, out):
        ids = jax.lax.dynamic_slice_in_dim(order, i * k, k)
        got = jax.vmap(fn)(jax.tree_util.tree_map(lambda x: jnp.take(x, ids, axis=0, mode="clip"), reads))
        return jax.tree_util.tree_map(lambda full, x: full.at[ids].set(x, mode="drop"), out, got)

    return jax.lax.fori_loop(0, -(-jnp.sum(which) // k), one_part, out)


def written_out_loop(cond_fun, body_fun, init_val, max_iter: int):
    """MJX's `solver._while_loop_scan` (body_fun at most max_iter times, while cond_fun
    holds), the line search's loop, written out: each step computed and kept where the
    condition holds, as the loop's `lax.cond` computes it under `vmap` (both branches,
    then a select), but with no loop whose condition a GPU checks on the host."""
    val, going = init_val, cond_fun(init_val)
    for _ in range(max_iter):
        step = body_fun(val)
        val = jax.tree_util.tree_map(functools.partial(jnp.where, going), step, val)
        going = going & cond_fun(step)
    return val


def cholesky_solve(h: jax.Array, g: jax.Array) -> jax.Array:
    """x with h x = g, for a small symmetric positive definite h [n, n] and g [n], by a
    Cholesky factor written out entry by entry in plain JAX: under `vmap` every step is an
    elementwise op on the batch, so XLA fuses the whole solve into a few loops, where a
    LAPACK or cuSOLVER call per env, or a small product per column, does not fuse."""
    n = g.shape[0]
    low = {}
    for j in range(n):
        pivot = h[j, j] - sum((low[j, k] * low[j, k] for k in range(j)), 0.0)
        low[j, j] = jnp.sqrt(pivot)
        for i in range(j + 1, n):
            low[i, j] = (h[i, j] - sum((low[i, k] * low[j, k] for k in range(j)), 0.0)) / low[j, j]
    y = []
    for i in range(n):
        y.append((g[i] - sum((low[i, k] * y[k] for k in range(i)), 0.0)) / low[i, i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum((low[k, i] * x[k] for k in range(i + 1, n)), 0.0)) / low[i, i]
    return jnp.stack(x)


def newton_pyramidal(m: mjx.Model) -> bool:
    """Whether m's solver is Newton with pyramidal friction cones: `_newton_gradient`'s case."""
    return m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON and m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL


def _newton_gradient(m: mjx.Model, d: mjx.Data, ctx, block: int = 16):
    """MJX's `solver._update_gradient` for Newton with pyramidal cones, the Hessian
    M + J' D J built by multiply and sum over blocks of `block` constraint rows and solved
    by `cholesky_solve`. A small matrix product per env does not fuse with the factor, and
    over more rows than a block XLA's CPU backend writes the whole product out and sums it
    by a windowed reduction, where over a block it fuses product and sum."""
    grad = ctx.Ma - d.qfrc_smooth - ctx.qfrc_constraint
    jac, weight = d._impl.efc_J, d._impl.efc_D * ctx.active  # [rows, nv], [rows]
    h = support.full_m(m, d)
    for start in range(0, jac.shape[0], block):
        j, w = jac[start:start + block], weight[start:start + block]
        h = h + jnp.sum(j[:, :, None] * w[:, None, None] * j[:, None, :], axis=0)
    return ctx.replace(grad=grad, Mgrad=cholesky_solve(0.5 * (h + h.T), grad))


def solve_in_rounds(m: mjx.Model, d: mjx.Data, written_out_factor: bool = False,
                    written_out_line_search: bool = False) -> mjx.Data:
    """MJX's constraint solve (`solver.solve`, Newton or CG) with its convergence loop run
    as `m.opt.iterations` fixed rounds, in each of which an env that has converged keeps
    its state: the iterates of the loop, which on a GPU checks its condition on the host
    every iteration and closes the fusions around its body. `written_out_factor`: Newton
    with pyramidal cones solves with its Hessian by `cholesky_solve` (others as MJX).
    `written_out_line_search`: the line search's own loop is written out too
    (`written_out_loop`), so nothing is left to loop over."""
    newton = m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    gradient = _newton_gradient if written_out_factor and newton_pyramidal(m) else solver._update_gradient

    def converged(ctx):
        improvement = solver._rescale(m, d, ctx.prev_cost - ctx.cost)
        slope = solver._rescale(m, d, jnp.linalg.norm(ctx.grad))
        return (improvement < m.opt.tolerance) | (slope < m.opt.tolerance)

    def iterate(ctx):
        with _standing_in(solver, "_while_loop_scan", written_out_loop, when=written_out_line_search):
            ctx = solver._linesearch(m, d, ctx)
        grad, mgrad = ctx.grad, ctx.Mgrad
        ctx = gradient(m, d, solver._update_constraint(m, d, ctx))
        if newton:
            search = -ctx.Mgrad
        else:  # Polak-Ribiere, as MJX
            beta = jnp.dot(ctx.grad, ctx.Mgrad - mgrad) / jnp.maximum(mujoco.mjMINVAL, jnp.dot(grad, mgrad))
            search = -ctx.Mgrad + jnp.maximum(0.0, beta) * ctx.search
        return ctx.replace(search=search, solver_niter=ctx.solver_niter + 1)

    qacc = d.qacc_smooth
    if not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_WARMSTART:
        warm = solver.Context.create(m, d.replace(qacc=d.qacc_warmstart), grad=False)
        smooth_ = solver.Context.create(m, d.replace(qacc=d.qacc_smooth), grad=False)
        qacc = jnp.where(warm.cost < smooth_.cost, d.qacc_warmstart, d.qacc_smooth)
    d = d.replace(qacc=qacc)
    ctx = gradient(m, d, solver.Context.create(m, d, grad=False))
    ctx = ctx.replace(search=-ctx.Mgrad)  # as MJX: start from the preconditioned gradient
    for _ in range(m.opt.iterations):
        step = iterate(ctx)
        if m.opt.iterations > 1:  # MJX's loop checks before each iteration; a single one always runs
            step = jax.tree_util.tree_map(functools.partial(jnp.where, converged(ctx)), ctx, step)
        ctx = step
    return d.tree_replace({"qfrc_constraint": ctx.qfrc_constraint, "qacc": ctx.qacc,
                           "_impl.efc_force": ctx.efc_force})


def cap_norm(v: jax.Array, cap: jax.Array) -> jax.Array:
    """Scale each row of v [..., 2] down to norm at most cap [...]."""
    norm = jnp.linalg.norm(v, axis=-1, keepdims=True)
    return v * jnp.minimum(1.0, cap[..., None] / jnp.maximum(norm, 1e-9))


ACCELERATOR_MIN_PART = 8192
"""The fewest envs a part of the batch holds where the acting envs' solve is on by default
off the CPU (`Physics.acting_rows_only`)."""

MAX_SUBSTEPS = 1000
"""The most physics steps one control step may take: a timestep finer than control_dt /
MAX_SUBSTEPS is refused, since every env step would pay that many MJX steps."""


def substeps(control_dt: float, physics_dt: float, path: str) -> int:
    """How many physics steps make one control step; an error unless the timestep is
    finite, positive, divides the control period and gives at most MAX_SUBSTEPS of them."""
    if not math.isfinite(physics_dt) or physics_dt <= 0:
        raise SceneError(f"{path}: option timestep must be a finite positive number of seconds, got {physics_dt:g}; "
                         f"set <option timestep=...> to a divisor of the control period {control_dt:g}")
    if control_dt / physics_dt > MAX_SUBSTEPS + 0.5:
        raise SceneError(f"{path}: option timestep {physics_dt:g} would take {control_dt / physics_dt:,.0f} physics "
                         f"steps per control step, more than {MAX_SUBSTEPS}; use a timestep of at least "
                         f"{control_dt / MAX_SUBSTEPS:g}")
    k = round(control_dt / physics_dt)
    if k < 1 or abs(k * physics_dt - control_dt) > 1e-9 * control_dt:
        raise SceneError(f"{path}: option timestep {physics_dt:g} must divide the control period "
                         f"EnvConfig.control_dt = {control_dt:g}")
    return k


def _budget_slot(model: mujoco.MjModel) -> int | None:
    """Where in `numeric_data` the model's BUDGET numeric lies, or None without one."""
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, BUDGET)
    return None if i < 0 else int(model.numeric_adr[i])


def contact_budget(model: mujoco.MjModel) -> int | None:
    """How many contacts MJX keeps per physics step of `model` (its BUDGET numeric, those
    of least distance), or None where it keeps one per candidate pair."""
    slot = _budget_slot(model)
    value = -1 if slot is None else int(model.numeric_data[slot])
    return None if value < 0 else value


def with_contact_budget(model: mujoco.MjModel, path, count: int) -> mujoco.MjModel:
    """`model` with MJX keeping its `count` nearest contacts per physics step: its own BUDGET
    numeric set to count, or, where it has none, the scene at `path` compiled again with
    one added (a compiled model cannot grow a numeric)."""
    slot = _budget_slot(model)
    if slot is not None:
        model = copy.copy(model)
        model.numeric_data[slot] = count
        return model
    spec = mujoco.MjSpec.from_file(str(path))
    spec.add_numeric(name=BUDGET, data=[count])
    budgeted = spec.compile()
    sizes = ("nq", "nv", "nu", "nbody", "ngeom", "nmocap")
    if any(getattr(budgeted, f) != getattr(model, f) for f in sizes):
        raise SceneError(f"{path}: compiled again with a contact budget, it is not the scene the env read; "
                         "add <custom><numeric name=\"max_contact_points\" data=\"-1\"/></custom> to it")
    return budgeted


SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}


def with_settings(model: mujoco.MjModel, settings: dict, control_dt: float) -> mujoco.MjModel:
    """A copy of `model` with the settings of a PHYSICS_VARIANTS entry (or `condim`, for
    every colliding geom) in place of its own; `max_contacts` is left to
    `with_contact_budget`, which must see the scene before `physics_model` does."""
    model = copy.copy(model)
    colliding = model.geom_contype + model.geom_conaffinity > 0
    for name, value in settings.items():
        if name == "max_contacts":
            continue
        if name == "condim":
            model.geom_condim[colliding] = value
        elif name == "margin":
            model.geom_margin[colliding] = value
        elif name == "substeps":
            model.opt.timestep = control_dt / value
        elif name == "solver":
            model.opt.solver = SOLVERS[value]
        else:
            setattr(model.opt, name, value)
    return model


class Contacts(NamedTuple):
    """MuJoCo's contact candidates, one per candidate pair in the order MJX's collision
    driver makes them: geom [C, 2] int, dist [C] surface to surface, margin [C]."""

    geom: jax.Array
    dist: jax.Array
    margin: jax.Array


class Physics:
    """The motion of the N + K bodies among M obstacles in one scene (module docstring).
    Bodies are `[N + K, ...]` (pursuers, then evaders), obstacles `[M, 3]` (x, y, radius;
    radius 0 is an obstacle that sits out)."""

    normal_rows = True
    """Whether a lean substep builds its frictionless contact rows by `frictionless_rows`
    (False: by MJX's own function, the same numbers; `scripts/bench_env.py` times both)."""
    constant_jacobians = True
    """Whether those rows read each body's point Jacobian from `slide_jacobians`, computed
    once (False: by MJX's `support.jac` per contact, the same numbers)."""
    closed_kinematics = True
    """Whether a lean substep computes kinematics by `slide_kinematics` where the scene
    allows it (False, or where it does not: by MJX's `smooth.kinematics`; the same numbers
    to float rounding)."""
    planar_collision = True
    """Whether a lean substep collides by `planar_collision` where the scene allows it
    (False, or where it does not: by MJX's own driver and functions; the same numbers to
    float rounding)."""
    constant_mass = True
    """Whether a lean substep computes qacc_smooth by the constant inverse mass
    (`smooth_acceleration`; False: by MJX's `forward.fwd_acceleration`, the same numbers)."""
    written_out_line_search = False
    """Whether a substep whose solver runs in rounds writes the line search's loop out too
    (`solve_in_rounds`): the same numbers; on the CPU slower (docs/performance.md)."""
    constant_solimp = True
    """Whether a lean substep computes the rows' impedance with the impedance parameters as
    constants (`constant_impedance`), where every row has the same (`uniform_solimp`;
    False: by MJX's `constraint._kbi`, the same numbers to float rounding)."""
    loop_gradient = True
    """Whether MJX's own solver loop (mjx_substep 'auto') takes Newton's step by
    `_newton_gradient`, the Hessian by multiply and sum and its factor written out (False:
    by MJX's `solver._update_gradient`, the same numbers to float rounding), in scenes of at
    most `loop_gradient_max_dofs` dofs."""
    fused_off_cpu = True
    """Whether mjx_substep 'auto', off the CPU and in scenes of at most
    `loop_gradient_max_dofs` dofs, solves as 'fused' with the line search written out too
    (`auto_fused`; False: in MJX's own loop, as on the CPU): the same steps, with no loop in
    the solve for a GPU to read back, at a longer compile (docs/performance.md)."""
    loop_gradient_max_dofs = 16
    """The most dofs a scene has where `loop_gradient` (or mjx_substep 'fused') writes
    Newton's factor out: its ops grow as the cube of the dofs, and a swarm's program of
    thousands of them compiles for minutes (docs/performance.md)."""
    rank_selection = True
    """Whether a lean substep under a contact budget picks the nearest contacts by
    `top_k_by_rank` (False: by `jax.lax.top_k`, as MJX; the same contacts, in the same order)."""
    rank_max = 128
    """The most candidates `rank_selection` ranks pairwise (as many compares as their
    square); beyond, the contact budget's nearest are picked by `jax.lax.top_k`. Set where
    the pairwise ranks stop paying on the CPU (`scripts/bench_rank.py`, docs/performance.md)."""
    acting_rows_only: bool | None = None
    """Whether, under `vmap`, a lean substep solves for the constraint forces only in the
    envs with a row that can act, the others taking the unconstrained acceleration
    (`solve_where_rows_act`; False: every env solved; the same numbers to rounding). None:
    where JAX's default backend is the CPU, whose time goes by the work, at any batch;
    elsewhere where a part of the batch (`acting_part`) holds at least `ACCELERATOR_MIN_PART`
    envs, since on a GPU small parts fill it less well than the whole batch
    (docs/performance.md)."""
    acting_rows_kept: int | None = 4
    """How many rows an acting env is solved with where no more can act, where
    `acting_rows_only` (`solve_where_rows_act`'s `rows_kept`; None: all rows); an env with
    more is solved with all its rows (docs/performance.md counts how many act at once).
    Only where a part of the batch holds at least `acting_rows_kept_min_part` envs, and only
    where JAX's default backend is the CPU unless `acting_rows_kept_off_cpu`."""
    acting_rows_kept_off_cpu = False
    """Whether `acting_rows_kept` holds off the CPU too. It does not by default: the kept rows
    are solved in parts of their own, and a GPU pays a whole part's solve however few envs
    fill it and reads each loop's condition back every turn, so the second loop of parts
    costs more than the smaller rows save (docs/performance.md)."""
    acting_rows_kept_min_part = 128
    """The fewest envs a part holds where acting envs are solved on their kept rows: that
    solve is a second one in the program, whose compile (a few seconds on the CPU) small
    batches, short runs and tests above all, would not win back."""
    one_row_closed_form = True
    """Whether, where `acting_rows_only`, an acting env with one row that can act is solved in
    closed form (`one_row_solve`; False: by MJX's solve, which reaches the same point to
    float rounding)."""
    acting_part = 0.125
    """The part of the batch whose acting envs are solved at a time where `acting_rows_only`
    (`solve_where_rows_act`): the loop runs as many parts as the acting envs fill."""
    state_carry = True
    """Whether the substeps of a control step hand each other only the state they read of
    the step before (positions, velocities, the solver's warm start) and rebuild the rest
    from the step's first data, not all of MJX's data (False: all of it; the same numbers)."""

    def __init__(self, mj_model: mujoco.MjModel, layout: SceneLayout, config: EnvConfig):
        self.layout, self.config, self.source = layout, config, mj_model
        model = self._model(PHYSICS_VARIANTS[config.physics_variant])
        if model.opt.disableflags & (mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT):
            raise SceneError(f"{layout.path}: contacts or constraints are disabled in <option><flag>; obstacles, "
                             "walls and bodies block only through them")
        self._use(model)
        n, k = layout.n_pursuers, layout.n_evaders
        self.max_speed = jnp.array([config.pursuer_max_speed] * n + [config.evader_max_speed] * k, jnp.float32)
        self.radius = jnp.asarray(layout.body_radius)  # [N + K]
        self._build()

    def _model(self, settings: dict) -> mujoco.MjModel:
        """The model MJX steps: the scene as read, under `settings` (a PHYSICS_VARIANTS entry)."""
        source = self.source
        if "max_contacts" in settings:
            source = with_contact_budget(source, self.layout.path, settings["max_contacts"])
        return with_settings(physics_model(source, self.layout), settings, self.config.control_dt)

    def _use(self, model: mujoco.MjModel) -> None:
        """Step `model` (cylinder obstacles colliding as capsules, the variant's settings in
        place), `n_substeps` of its timestep per control step."""
        self.model = model
        self.budget = contact_budget(model)
        """How many contacts MJX keeps per physics step (None: one per candidate pair)."""
        self.n_substeps = substeps(self.config.control_dt, model.opt.timestep, self.layout.path)

    @property
    def auto_fused(self) -> bool:
        """Whether mjx_substep 'auto' runs here as 'fused' with the line search written out
        (`fused_off_cpu`): read where the substep is traced, off the CPU, in a scene of few
        dofs whose constant stages are computed once."""
        return (self.config.mjx_substep == "auto" and self.fused_off_cpu and self.constant_stages
                and jax.default_backend() != "cpu" and self.model.nv <= self.loop_gradient_max_dofs)

    @property
    def written_out(self) -> bool:
        """Whether a control step writes its substeps and solver iterations out (mjx_substep
        'rounds' or 'fused'; the line search keeps its loop unless `written_out_line_search`).
        Under `auto_fused` the solver's iterations are written out, the substeps not."""
        return self.config.mjx_substep in ("rounds", "fused")

    @property
    def physics_dt(self) -> float:
        """The physics substep in seconds: the control period over `n_substeps`."""
        return self.config.control_dt / self.n_substeps

    def _build(self):
        self.mjx_model = mjx.put_model(self.model)
        warp = self.config.mjx_impl == "warp"
        self.constant_stages = (not warp and self.config.mjx_substep != "step"
                                and constant_stages_blocker(self.model) is None)
        """Whether a substep skips the stages whose results cannot change (else `mjx.step`)."""
        if self.constant_stages:
            rounds = self.written_out or self.auto_fused
            check_mjx(MJX_INTERNALS | ROWS_INTERNALS | (ROUNDS_INTERNALS if rounds else {}))
        self.template = self._stages_once() if self.constant_stages else mjx.make_data(self.mjx_model)
        """MJX data the states are written into (`data`)."""
        self.planar = None
        """`planar_colliders` of the scene, or None where they do not apply."""
        if self.constant_stages:
            self.inverse_mass = jnp.asarray(np.linalg.inv(dense_mass(self.model)), jnp.float32)
            """The mass matrix's inverse [nv, nv], the same in every state (`smooth_acceleration`)."""
            self.jacobians = jnp.asarray(slide_jacobians(self.model, np.asarray(self.template.cdof)))
            """Every body's point Jacobian [nbody, nv, 3], the same for every point and state."""
            self.slide_kinematics = slide_kinematics(self.model, self.template, self.jacobians)
            """`slide_kinematics` of the scene, or None where it does not apply."""
            self.planar = planar_colliders(self.model, self.mjx_model, self.template)
        self.solimp = uniform_solimp(self.model)
        """The impedance parameters every constraint row has, or None (`constant_impedance`)."""
        check_mjx({}, self.template)
        self.step_model, self.step_template = self._warp() if warp else (self.mjx_model, self.template)
        """The model and data the substeps step: MJX's in JAX, or MuJoCo Warp's (`_warp`)."""

    def _warp(self) -> tuple[mjx.Model, mjx.Data]:
        """MuJoCo Warp's model and data of the scene (EnvConfig.mjx_impl 'warp'): its one pool
        of contacts holds as many per env as MJX's JAX collision makes (one or more per
        candidate pair), for `EnvConfig.warp_envs` envs, and each env as many rows."""
        if self.budget is not None:
            raise SceneError(f"{self.layout.path}: the scene keeps only its {self.budget} nearest contacts per "
                             f"step ({BUDGET}), which MuJoCo Warp does not apply; set EnvConfig.mjx_impl='jax'")
        try:
            import warp  # noqa: F401
        except ImportError:
            raise ValueError("EnvConfig.mjx_impl 'warp' needs warp-lang: pip install 'mjx_pursuit[warp]', "
                             "or set mjx_impl='jax'") from None
        from mujoco.mjx.third_party.mujoco_warp import OverflowType

        rows = int(self.template._impl.efc_J.shape[0])  # MJX's own data: Warp's substeps are mjx.step's
        with contextlib.redirect_stdout(io.StringIO()):  # Warp prints its devices when it starts
            model = mjx.put_model(self.model, impl="warp")
            data = mjx.make_data(self.model, impl="warp", naconmax=self.contact_pairs * self.config.warp_envs,
                                 njmax=max(rows, 1))
        # the scene's solver stops at its iteration limits by design, as C MuJoCo's does, silently
        warn = OverflowType(model.opt._impl.warn_overflow) & ~(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS)
        return model.tree_replace({"opt._impl.warn_overflow": int(warn)}), data

    def with_options(self, **options) -> Physics:
        """A copy whose model has other solver or contact settings, as a PHYSICS_VARIANTS
        entry names them (or `condim` of every colliding geom)."""
        other = copy.copy(self)
        other._use(self._model(PHYSICS_VARIANTS[self.config.physics_variant] | options))
        other._build()
        return other

    def _stages_once(self) -> mjx.Data:
        """MJX data holding what the skipped stages compute, from C MuJoCo's forward pass at
        the reference pose (contacts off there: the substeps collide for themselves)."""
        quiet = copy.copy(self.model)
        quiet.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        data = mujoco.MjData(quiet)
        mujoco.mj_forward(quiet, data)
        return mjx.put_data(self.model, data)

    def smooth_acceleration(self, d: mjx.Data) -> mjx.Data:
        """MJX's `forward.fwd_acceleration` where the mass matrix is constant and no
        Cartesian force is applied (the env applies none): qacc_smooth is the inverse mass,
        computed once, times qfrc_smooth, by multiply and sum, where MJX solves with the
        factor by two triangular solves per env, LAPACK or cuBLAS calls that XLA does not
        fuse with the ops around them."""
        qfrc_smooth = d.qfrc_passive - d.qfrc_bias + d.qfrc_actuator + d.qfrc_applied
        qacc_smooth = jnp.sum(self.inverse_mass * qfrc_smooth[None, :], axis=1)
        return d.replace(qfrc_smooth=qfrc_smooth, qacc_smooth=qacc_smooth)

    def stages(self) -> dict[str, object]:
        """The pieces of a lean substep by name, each (m, d) -> d, as the substep runs them,
        for profiling."""
        pieces = {name: getattr(module, fn) for name, (module, fn, _) in MJX_INTERNALS.items()}
        return pieces | {"smooth.kinematics": self.kinematics, "collision_driver.collision": self.collision,
                         "constraint.make_constraint": self.constraints,
                         "forward.fwd_acceleration": self.acceleration, "solver.solve": self.solve}

    def kinematics(self, m: mjx.Model, d: mjx.Data) -> mjx.Data:
        """MJX's kinematics, by `slide_kinematics` where `closed_kinematics` and the scene
        allows it."""
        closed = self.closed_kinematics and self.slide_kinematics is not None
        return (self.slide_kinematics if closed else smooth.kinematics)(m, d)

    def collision(self, m: mjx.Model, d: mjx.Data) -> mjx.Data:
        """MJX's collision, by `planar_collision` where `planar_collision` and the scene
        allows it, the contact budget's nearest contacts by `top_k_by_rank` where
        `rank_selection` and there are at most `rank_max` candidates."""
        planar = self.planar_collision and self.planar is not None  # None wherever the stages are not constant
        few = functools.partial(_top_k_few, most=self.rank_max)
        with _standing_in(jax.lax, "top_k", few, when=self.rank_selection and self.budget is not None):
            return planar_collision(m, d, self.planar) if planar else collision_driver.collision(m, d)

    def constraints(self, m: mjx.Model, d: mjx.Data) -> mjx.Data:
        """MJX's constraint assembly, the frictionless contacts' rows by `frictionless_rows`
        where `normal_rows`, their impedance by `constant_impedance` where `constant_solimp`
        and every row has the same impedance parameters."""
        uniform = self.constant_solimp and self.solimp is not None
        rows = functools.partial(frictionless_rows, jacobians=self.jacobians if self.constant_jacobians else None)
        with (_standing_in(constraint, "_efc_contact_frictionless", rows, when=self.normal_rows),
              _standing_in(constraint, "_kbi", constant_impedance(self.solimp) if uniform else None, when=uniform)):
            return constraint.make_constraint(m, d)

    def acceleration(self, m: mjx.Model, d: mjx.Data) -> mjx.Data:
        """The smooth acceleration: by `smooth_acceleration` where `constant_mass`, else by
        MJX's `forward.fwd_acceleration`."""
        return self.smooth_acceleration(d) if self.constant_mass else forward.fwd_acceleration(m, d)

    def solve(self, m: mjx.Model, d: mjx.Data) -> mjx.Data:
        """The constraint solve as `EnvConfig.mjx_substep` asks: MJX's loop ('auto'; Newton's
        step by `_newton_gradient` where `loop_gradient`) or `solve_in_rounds`; under `vmap`,
        of the envs whose rows can act alone where `acting_rows_only`
        (`solve_where_rows_act`, with the scene's model: the solve reads none of what
        `model_for` changes per env), an env with one such row in closed form where
        `one_row_closed_form` (`one_row_solve`)."""
        only = self.acting_rows_only
        if only is False:
            return self._solve(m, d)
        cpu = jax.default_backend() == "cpu"
        min_part = 1 if only or cpu else ACCELERATOR_MIN_PART
        pyramidal = self.model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL  # elliptic cones group rows per contact
        kept = self.acting_rows_kept if pyramidal and (cpu or self.acting_rows_kept_off_cpu) else None
        return solve_where_rows_act(lambda d: self._solve(self.mjx_model, d), self.template, d, self.acting_part,
                                    min_part, kept, self.acting_rows_kept_min_part,
                                    self.inverse_mass if self.one_row_closed_form and pyramidal else None)

    def _solve(self, m: mjx.Model, d: mjx.Data) -> mjx.Data:
        how, few_dofs, auto_fused = self.config.mjx_substep, m.nv <= self.loop_gradient_max_dofs, self.auto_fused
        if how != "auto" or auto_fused:
            return solve_in_rounds(m, d, written_out_factor=(how == "fused" or auto_fused) and few_dofs,
                                   written_out_line_search=self.written_out_line_search or auto_fused)
        written_out = self.loop_gradient and newton_pyramidal(m) and few_dofs
        with _standing_in(solver, "_update_gradient", _newton_gradient, when=written_out):
            return solver.solve(m, d)

    def data(self, pos: jax.Array, vel: jax.Array, obstacles: jax.Array, template: mjx.Data | None = None) -> mjx.Data:
        """MJX data (`template`'s, default MJX's in JAX) holding bodies at pos, vel [N + K, 2]
        and obstacles [M, 3]."""
        lay, d = self.layout, self.template if template is None else template
        return d.replace(
            qpos=d.qpos.at[lay.qpos_adr].set(pos),
            qvel=d.qvel.at[lay.qvel_adr].set(vel),
            mocap_pos=d.mocap_pos.at[lay.obstacle_mocap, :2].set(obstacles[:, :2]),
        )

    def _playing(self, body_on: jax.Array | None) -> jax.Array:
        return jnp.ones(self.radius.shape, bool) if body_on is None else body_on

    def model_for(self, body_on: jax.Array | None, obstacles: jax.Array, model: mjx.Model | None = None) -> mjx.Model:
        """The MJX model (`model`, default MJX's in JAX) of one env: the scene's, where the
        geoms of the bodies not `body_on` [N + K] and of the absent obstacles (radius 0)
        never touch."""
        model = self.mjx_model if model is None else model
        lay, margin, playing = self.layout, model.geom_margin, self._playing(body_on)
        margin = margin.at[lay.body_geom].set(jnp.where(playing, margin[lay.body_geom], OFF_MARGIN))
        margin = margin.at[lay.obstacle_geom].set(
            jnp.where(obstacles[:, 2] > 0, margin[lay.obstacle_geom], OFF_MARGIN))
        if self.budget is None:
            return model.replace(geom_margin=margin)
        size = model.geom_size
        size = size.at[lay.body_geom, 0].set(jnp.where(playing, size[lay.body_geom, 0], OFF_RADIUS))
        return model.replace(geom_margin=margin, geom_size=size)

    def substep(self, d: mjx.Data, m: mjx.Model | None = None) -> mjx.Data:
        """One physics step of model m (default: the scene's): `mjx.step`, or, where the
        constant stages hold, the stages of it that can change: kinematics, collision,
        constraints (the frictionless contacts' rows by `frictionless_rows`, their impedance
        by `constant_impedance`), actuation, acceleration (by the constant inverse mass,
        `smooth_acceleration`), the constraint solver (Newton's step by `_newton_gradient`)
        and the Euler update (tests/test_physics.py: equal to `mjx.step`)."""
        m = self.mjx_model if m is None else m
        if not self.constant_stages:
            return mjx.step(m, d)
        d = self.constraints(m, self.collision(m, self.kinematics(m, d)))
        d = self.acceleration(m, forward.fwd_actuation(m, d))
        return forward.euler(m, self.solve(m, d))

    def move(self, pos, vel, accel, obstacles, max_speed=None, body_on=None):
        """One control step of the bodies under commanded accelerations, all [N + K, 2],
        among obstacles [M, 3]: `n_substeps` MJX steps with contacts, the speed capped in
        each at max_speed [N + K] (default: each body's own; 0 holds a body still). Bodies
        not `body_on` [N + K] (default: all play) touch nothing. -> (pos, vel)."""
        cap = self.max_speed if max_speed is None else max_speed
        if self.config.physics == "pass_through":
            return self.pass_through(pos, vel, accel, cap, body_on)
        lay, h = self.layout, self.physics_dt
        per_accel = jnp.asarray(lay.ctrl_per_accel)
        if self.config.mjx_impl == "warp":  # its pool of contacts holds warp_envs envs
            pos = at_most(self.config.warp_envs, "EnvConfig.warp_envs")(pos)
        m = self.model_for(body_on, obstacles, self.step_model)

        first = self.data(pos, vel, obstacles, self.step_template)
        lean = self.state_carry and self.constant_stages

        def substep(d, _):
            if lean:
                d = first.replace(qpos=d[0], qvel=d[1], qacc_warmstart=d[2])
            v = d.qvel[lay.qvel_adr]
            a = (cap_norm(v + accel * h, cap) - v) / h
            d = self.substep(d.replace(ctrl=d.ctrl.at[lay.ctrl_adr].set(a * per_accel)), m)
            return ((d.qpos, d.qvel, d.qacc_warmstart) if lean else d), None

        start = (first.qpos, first.qvel, first.qacc_warmstart) if lean else first
        d, _ = jax.lax.scan(substep, start, None, length=self.n_substeps, unroll=self.written_out)
        qpos, qvel = d[:2] if lean else (d.qpos, d.qvel)
        return qpos[lay.qpos_adr], qvel[lay.qvel_adr]

    def pass_through(self, pos, vel, accel, cap, body_on=None):
        """The reference without contacts: closed-form point-mass kinematics over the
        control period, speed capped, walls clamping (bodies that sit out stay parked);
        bodies pass through obstacles."""
        dt, before = self.config.control_dt, pos
        accel = (cap_norm(vel + accel * dt, cap) - vel) / dt
        pos, vel = pos + vel * dt + 0.5 * accel * dt**2, vel + accel * dt
        lim = self.layout.arena_half - self.radius[:, None]
        hit_low, hit_high = pos <= -lim, pos >= lim
        pos = jnp.clip(pos, -lim, lim)
        vel = jnp.where((hit_low & (vel < 0)) | (hit_high & (vel > 0)), 0.0, vel)
        return jnp.where(self._playing(body_on)[:, None], pos, before), vel

    def contacts(self, pos: jax.Array, obstacles: jax.Array, body_on: jax.Array | None = None) -> Contacts:
        """MuJoCo's contact candidates for bodies at pos [N + K, 2] among obstacles [M, 3], by
        the lean substep's kinematics and collision where the constant stages hold (else MJX's)."""
        m = self.model_for(body_on, obstacles)
        d = self.data(pos, jnp.zeros_like(pos), obstacles)
        lean = self.constant_stages
        d = (self.collision if lean else mjx.collision)(m, (self.kinematics if lean else mjx.kinematics)(m, d))
        c = d._impl.contact
        return Contacts(c.geom, c.dist, c.includemargin)

    @property
    def contact_pairs(self) -> int:
        """How many contacts MJX's collision hands the solver per physics step: one per
        candidate pair of the scene, or its `budget`."""
        return int(self.template._impl.contact.dist.shape[0])
