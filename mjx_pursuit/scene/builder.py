"""Build pursuit scenes with `mujoco.MjSpec`.

The default scene in `models/pursuit.xml` is this builder's output for N = 3 pursuers
and M = 4 obstacles of radius up to 0.08 (calibrated, SPEC §1a);
`python -m mjx_pursuit.scene.builder models/pursuit.xml` rewrites it.
Every name the env looks for is made here; `layout.py` documents them.

Physics conventions: the plane is x-y, each pursuer and the evader is a unit-mass body
with two slide joints and two motors of gear 1, so a motor's control is the body's
acceleration. Contacts, constraints and gravity are disabled: collisions are detected
from positions and the walls act in the env (see `env/pursuit.py`). The RK4 integrator
makes one MuJoCo step of constant acceleration match the paper's discrete kinematics
`p' = p + v dt + a dt^2 / 2` exactly. The sparse Jacobian setting makes MJX factor the
(diagonal) mass matrix by its tree structure instead of a batched LAPACK/cuSOLVER
Cholesky: the same numbers, measured 1.6x faster per step on the CPU (`scripts/profile_env.py`).
"""

from __future__ import annotations

import sys
from pathlib import Path

import mujoco

# Distinct colours (RGBA): pursuers from a qualitative palette, the evader red.
PURSUER_COLOURS = [
    (0.12, 0.47, 0.71, 1.0),
    (0.17, 0.63, 0.17, 1.0),
    (0.55, 0.34, 0.29, 1.0),
    (0.58, 0.40, 0.74, 1.0),
    (1.00, 0.50, 0.05, 1.0),
    (0.09, 0.75, 0.81, 1.0),
    (0.89, 0.47, 0.76, 1.0),
    (0.74, 0.74, 0.13, 1.0),
]
EVADER_COLOUR = (0.84, 0.15, 0.16, 1.0)
OBSTACLE_COLOUR = (0.25, 0.25, 0.25, 1.0)
WALL_COLOUR = (0.55, 0.55, 0.60, 1.0)

BODY_HEIGHT = 0.05  # z of the moving bodies' centres, above the floor


def build_spec(
    n_pursuers: int = 3,
    n_obstacles: int = 4,
    *,
    arena_half: float = 1.0,
    pursuer_radius: float = 0.06,
    evader_radius: float = 0.04,
    obstacle_radius: float = 0.08,
    dt: float = 0.1,
) -> mujoco.MjSpec:
    """An `MjSpec` of the pursuit scene.

    Args:
      n_pursuers: N, at least 1.
      n_obstacles: M, at least 0. Obstacle positions are placeholders: the env samples
        them every episode.
      arena_half: half the side of the square arena (the paper's side is 2.0).
      pursuer_radius, evader_radius: body radii.
      obstacle_radius: each obstacle's largest radius; the env draws radii in
        [EnvConfig.obstacle_min_radius, this].
      dt: the control period, which is also MuJoCo's timestep.
    """
    if n_pursuers < 1:
        raise ValueError(f"n_pursuers must be at least 1, got {n_pursuers}")
    if n_obstacles < 0:
        raise ValueError(f"n_obstacles must be at least 0, got {n_obstacles}")
    spec = mujoco.MjSpec()
    spec.modelname = f"pursuit_n{n_pursuers}_m{n_obstacles}"
    spec.option.timestep = dt
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    spec.option.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE
    spec.option.gravity = [0.0, 0.0, 0.0]
    spec.option.disableflags = (
        mujoco.mjtDisableBit.mjDSBL_CONTACT
        | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
        | mujoco.mjtDisableBit.mjDSBL_GRAVITY
    )
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 1280
    world = spec.worldbody

    # The arena plane: its half-size is the arena's half side, read back by the env.
    world.add_geom(
        name="arena",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[arena_half, arena_half, 0.05],
        rgba=[0.93, 0.93, 0.90, 1.0],
        contype=0,
        conaffinity=0,
    )
    thick, height = 0.02, 0.08
    for name, pos, size in [
        ("wall_north", [0, arena_half + thick, height], [arena_half + 2 * thick, thick, height]),
        ("wall_south", [0, -arena_half - thick, height], [arena_half + 2 * thick, thick, height]),
        ("wall_east", [arena_half + thick, 0, height], [thick, arena_half, height]),
        ("wall_west", [-arena_half - thick, 0, height], [thick, arena_half, height]),
    ]:
        world.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=pos,
            size=size,
            rgba=list(WALL_COLOUR),
            contype=0,
            conaffinity=0,
        )
    for k in range(n_obstacles):
        # Placeholder ring layout so the XML renders sensibly on its own.
        world.add_geom(
            name=f"obstacle{k}",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            pos=[0.5 * arena_half * ((k % 3) - 1), 0.5 * arena_half * ((k // 3) % 3 - 0.5), 0.1],
            size=[obstacle_radius, 0.1, 0],
            rgba=list(OBSTACLE_COLOUR),
            contype=0,
            conaffinity=0,
        )
    world.add_light(name="sun", pos=[0, 0, 4], dir=[0, 0, -1], diffuse=[0.8, 0.8, 0.8])
    world.add_camera(
        name="top", pos=[0, 0, 2.9 * arena_half], quat=[1, 0, 0, 0], fovy=45.0
    )

    bodies = [(f"pursuer{i}", pursuer_radius, PURSUER_COLOURS[i % len(PURSUER_COLOURS)])
              for i in range(n_pursuers)]
    bodies.append(("evader", evader_radius, EVADER_COLOUR))
    for name, radius, rgba in bodies:
        body = world.add_body(name=name, pos=[0, 0, BODY_HEIGHT])
        for axis_name, axis in (("x", [1, 0, 0]), ("y", [0, 1, 0])):
            body.add_joint(name=f"{name}_{axis_name}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis)
        body.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[radius, 0, 0],
            mass=1.0,
            rgba=list(rgba),
            contype=0,
            conaffinity=0,
        )
        for axis_name in ("x", "y"):
            spec.add_actuator(
                name=f"{name}_a{axis_name}",
                target=f"{name}_{axis_name}",
                trntype=mujoco.mjtTrn.mjTRN_JOINT,
                gear=[1, 0, 0, 0, 0, 0],
            )
    return spec


def build_xml(n_pursuers: int = 3, n_obstacles: int = 4, **kwargs) -> str:
    """The scene of `build_spec` as MJCF text."""
    spec = build_spec(n_pursuers, n_obstacles, **kwargs)
    spec.compile()
    return spec.to_xml()


def write_scene(path: str | Path, n_pursuers: int = 3, n_obstacles: int = 4, *,
                overwrite: bool = False, **kwargs) -> Path:
    """Write a scene to `path`; refuses to overwrite an existing file unless asked."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True (or --overwrite) to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(build_xml(n_pursuers, n_obstacles, **kwargs))
    return path


if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "models/pursuit.xml"
    print(write_scene(out, overwrite=True))
