"""Build pursuit scenes with `mujoco.MjSpec`.

The default scene in `models/pursuit.xml` is this builder's output with its default
arguments (the obstacle count and radii calibrated, docs/task.md);
`python -m mjx_pursuit.scene.builder models/pursuit.xml --overwrite` rewrites it.
Every name the env looks for is made here; `layout.py` documents them.

Physics conventions: the plane is x-y. Each pursuer and the evader is a unit-mass sphere
body with two slide joints and two motors of gear 1, so a motor's control is the body's
acceleration. Obstacles are mocap bodies, so the env moves them per episode through the
batched `mocap_pos`. Bodies, obstacles and four wall planes collide through MuJoCo's
contacts (frictionless, condim 1: a body stops at a surface and slides along it); the
floor does not collide. `option timestep` is the physics step, a fraction of the control
period (EnvConfig.control_dt), and the semi-implicit Euler integrator advances it.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import mujoco

from mjx_pursuit.checks import OneLineParser
from mjx_pursuit.scene.layout import MAX_LENGTH, is_length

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
EVADER_COLOURS = [EVADER_COLOUR, (0.60, 0.05, 0.20, 1.0), (0.95, 0.40, 0.35, 1.0), (0.70, 0.25, 0.05, 1.0)]
OBSTACLE_COLOUR = (0.25, 0.25, 0.25, 1.0)
WALL_COLOUR = (0.55, 0.55, 0.60, 1.0)

BODY_HEIGHT = 0.05  # z of the moving bodies' centres, above the floor


# Contact parameters (calibrated with the physics timestep, docs/task.md): frictionless
# contacts, MuJoCo's default soft-constraint reference, and a margin per geom.
PHYSICS_DT = 0.02
CONTACT_MARGIN = 0.005
CONTACT_SOLREF = (0.02, 1.0)
CONTACT_SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)
SOLVER_ITERATIONS = 3
SOLVER_LS_ITERATIONS = 3
OBSTACLE_HALF_HEIGHT = 0.1
DEFAULT_OBSTACLE_RADII = (0.1,) * 3


# Collision bits: moving bodies collide with each other and with static geoms (obstacles,
# walls); static geoms never with each other, so MJX makes no candidate pair for them.
BODY_BITS = dict(contype=1, conaffinity=3)
STATIC_BITS = dict(contype=2, conaffinity=0)


def _collider(bits: dict, **kwargs) -> dict:
    """Geom attributes shared by everything that collides."""
    return dict(condim=1, margin=CONTACT_MARGIN, solref=list(CONTACT_SOLREF), solimp=list(CONTACT_SOLIMP),
                **bits, **kwargs)


def build_spec(
    n_pursuers: int = 3,
    n_obstacles: int | None = None,
    *,
    n_evaders: int = 1,
    arena_half: float = 1.0,
    pursuer_radius: float = 0.06,
    evader_radius: float = 0.04,
    obstacle_radius: float | Sequence[float] | None = None,
    physics_dt: float = PHYSICS_DT,
    max_contacts: int | None = None,
) -> mujoco.MjSpec:
    """An `MjSpec` of the pursuit scene.

    Args:
      n_pursuers: N, at least 1.
      n_obstacles: M, at least 0; None is the default scene's count. Obstacle positions
        are placeholders: the env samples them every episode.
      n_evaders: K, at least 1. One evader is named `evader`, as in the default scene;
        several are `evader0` .. `evader{K-1}`.
      arena_half: half the side of the square arena (the paper's side is 2.0).
      pursuer_radius, evader_radius: body radii.
      obstacle_radius: each obstacle's radius, one number for all or one per obstacle;
        None cycles through the default scene's radii.
      physics_dt: MuJoCo's timestep; the control period must be a whole multiple of it.
      max_contacts: None, or how many contacts MJX keeps per physics step, those of least
        distance (MuJoCo's `max_contact_points` custom numeric). MJX's collision makes one
        contact per candidate pair, (N + K + M)^2 / 2 of them, and its solver pays for
        each; a swarm has far fewer touching at once (`swarm_max_contacts`).
    """
    radii = _obstacle_radii(n_obstacles, obstacle_radius)
    n_obstacles = len(radii)
    for name, value in (("arena_half", arena_half), ("pursuer_radius", pursuer_radius),
                        ("evader_radius", evader_radius), ("physics_dt", physics_dt)):
        if not is_length(value):
            raise ValueError(f"{name} must be a finite positive number of at most {MAX_LENGTH:g}, got {value!r}")
    if n_pursuers < 1:
        raise ValueError(f"n_pursuers must be at least 1, got {n_pursuers}")
    if n_evaders < 1:
        raise ValueError(f"n_evaders must be at least 1, got {n_evaders}")
    if max_contacts is not None and (not isinstance(max_contacts, int) or max_contacts < 1):
        raise ValueError(f"max_contacts must be a positive integer or None, got {max_contacts!r}")
    spec = mujoco.MjSpec()
    if max_contacts is not None:
        spec.add_numeric(name="max_contact_points", data=[max_contacts])
    spec.modelname = f"pursuit_n{n_pursuers}_m{n_obstacles}" + (f"_k{n_evaders}" if n_evaders > 1 else "")
    spec.option.timestep = physics_dt
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.iterations = SOLVER_ITERATIONS
    spec.option.ls_iterations = SOLVER_LS_ITERATIONS
    spec.option.gravity = [0.0, 0.0, 0.0]
    # No gravity (a plane seen from above), and no implicit damping pass: nothing is damped.
    spec.option.disableflags = mujoco.mjtDisableBit.mjDSBL_GRAVITY | mujoco.mjtDisableBit.mjDSBL_EULERDAMP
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
    # Walls: a collision plane each at +-arena_half facing inwards (exact in MJX), and a
    # box beside it that is only drawn.
    thick, height = 0.02, 0.08
    s = 0.5 ** 0.5
    for name, pos, size, normal_quat in [
        ("wall_north", [0, arena_half + thick, height], [arena_half + 2 * thick, thick, height], [s, s, 0, 0]),
        ("wall_south", [0, -arena_half - thick, height], [arena_half + 2 * thick, thick, height], [s, -s, 0, 0]),
        ("wall_east", [arena_half + thick, 0, height], [thick, arena_half, height], [s, 0, -s, 0]),
        ("wall_west", [-arena_half - thick, 0, height], [thick, arena_half, height], [s, 0, s, 0]),
    ]:
        on_wall = [p if abs(p) < arena_half else (arena_half if p > 0 else -arena_half) for p in pos[:2]]
        world.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_PLANE, pos=[*on_wall, height],
                       quat=normal_quat, size=[arena_half, arena_half, 0.05], rgba=[0, 0, 0, 0],
                       **_collider(STATIC_BITS))
        world.add_geom(name=f"{name}_visual", type=mujoco.mjtGeom.mjGEOM_BOX, pos=pos, size=size,
                       rgba=list(WALL_COLOUR), contype=0, conaffinity=0)
    for k, radius in enumerate(radii):
        # Placeholder grid layout so the XML renders sensibly on its own.
        pos = [0.5 * arena_half * ((k % 3) - 1), 0.5 * arena_half * ((k // 3) % 3 - 0.5), OBSTACLE_HALF_HEIGHT]
        body = world.add_body(name=f"obstacle{k}", pos=pos, mocap=True)
        body.add_geom(name=f"obstacle{k}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                      size=[radius, OBSTACLE_HALF_HEIGHT, 0], rgba=list(OBSTACLE_COLOUR), **_collider(STATIC_BITS))
    world.add_light(name="sun", pos=[0, 0, 4], dir=[0, 0, -1], diffuse=[0.8, 0.8, 0.8])
    world.add_camera(
        name="top", pos=[0, 0, 2.9 * arena_half], quat=[1, 0, 0, 0], fovy=45.0
    )

    bodies = [(f"pursuer{i}", pursuer_radius, PURSUER_COLOURS[i % len(PURSUER_COLOURS)])
              for i in range(n_pursuers)]
    names = ["evader"] if n_evaders == 1 else [f"evader{k}" for k in range(n_evaders)]
    bodies += [(name, evader_radius, EVADER_COLOURS[k % len(EVADER_COLOURS)]) for k, name in enumerate(names)]
    for name, radius, rgba in bodies:
        body = world.add_body(name=name, pos=[0, 0, BODY_HEIGHT])
        for axis_name, axis in (("x", [1, 0, 0]), ("y", [0, 1, 0])):
            body.add_joint(name=f"{name}_{axis_name}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis)
        body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0], mass=1.0,
                      rgba=list(rgba), **_collider(BODY_BITS))
        for axis_name in ("x", "y"):
            spec.add_actuator(
                name=f"{name}_a{axis_name}",
                target=f"{name}_{axis_name}",
                trntype=mujoco.mjtTrn.mjTRN_JOINT,
                gear=[1, 0, 0, 0, 0, 0],
            )
    return spec


DEFAULT_DENSITY = (3 + 1 + len(DEFAULT_OBSTACLE_RADII)) / 4.0
"""Bodies and obstacles per unit area in the default scene (3 pursuers, 1 evader and its
obstacles in a 2 x 2 arena)."""


def scaled_arena_half(n_pursuers: int, n_obstacles: int, n_evaders: int = 1) -> float:
    """Half the side of the arena that holds these counts at the default scene's density
    of bodies and obstacles: for swarms, so that crowding stays comparable as N grows."""
    return round(0.5 * ((n_pursuers + n_obstacles + n_evaders) / DEFAULT_DENSITY) ** 0.5, 3)


def swarm_max_contacts(n_pursuers: int, n_evaders: int = 1) -> int:
    """A contact budget for a swarm scene: two per body, well above the most that touch at
    once in its rollouts (docs/performance.md), so no active contact is dropped."""
    return 2 * (n_pursuers + n_evaders)


def _obstacle_radii(n_obstacles: int | None, radius: float | Sequence[float] | None) -> list[float]:
    if radius is not None and not isinstance(radius, (int, float)):
        radii = [float(r) for r in radius]
        if n_obstacles is not None and n_obstacles != len(radii):
            raise ValueError(f"{len(radii)} obstacle radii given for {n_obstacles} obstacles")
    else:
        n = len(DEFAULT_OBSTACLE_RADII) if n_obstacles is None else n_obstacles
        if n < 0:
            raise ValueError(f"n_obstacles must be at least 0, got {n}")
        cycle = DEFAULT_OBSTACLE_RADII if radius is None else (float(radius),)
        radii = [cycle[k % len(cycle)] for k in range(n)]
    bad = [r for r in radii if not is_length(r)]
    if bad:
        raise ValueError(f"obstacle radii must be finite positive numbers of at most {MAX_LENGTH:g}, got {bad[0]}")
    return radii


def build_xml(n_pursuers: int = 3, n_obstacles: int | None = None, **kwargs) -> str:
    """The scene of `build_spec` as MJCF text."""
    spec = build_spec(n_pursuers, n_obstacles, **kwargs)
    spec.compile()
    return spec.to_xml()


def write_scene(path: str | Path, n_pursuers: int = 3, n_obstacles: int | None = None, *,
                overwrite: bool = False, **kwargs) -> Path:
    """Write a scene to `path`; refuses to overwrite an existing file unless asked. The
    scene is built before anything is written, and written to a temporary file that then
    replaces `path`, so a failure leaves an existing file as it was."""
    path = Path(path)
    if path.is_dir():
        raise FileExistsError(f"{path} is a directory; give the path of the XML file to write "
                              f"(e.g. {path / 'scene.xml'})")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True (--overwrite on the command line) to replace it")
    folder = next((p for p in path.parents if p.exists()), None)
    if folder is not None and not folder.is_dir():
        raise FileExistsError(f"{folder} is a file, so {path} cannot be written under it; give another path")
    xml = build_xml(n_pursuers, n_obstacles, **kwargs)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(xml)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def max_contacts_arg(text: str | None, n_pursuers: int, n_evaders: int = 1) -> int | None:
    """A `--max-contacts` value as `build_spec`'s max_contacts: None or 'all' keeps every
    candidate pair, 'auto' is `swarm_max_contacts`, else a whole number."""
    if text is None or text == "all":
        return None
    if text == "auto":
        return swarm_max_contacts(n_pursuers, n_evaders)
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise ValueError(f"--max-contacts expects a whole number of at least 1, 'auto' or 'all', got {text!r}")
    return value


MAX_COUNT = 1000
"""The most pursuers, evaders or obstacles the command line builds: building grows about
as the square of the count (5000 pursuers take seconds), and MJX collides every pair."""


def _count(low: int):
    """An argparse type: a whole number from `low` to MAX_COUNT."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number from {low} to {MAX_COUNT}, got {text!r}") \
                from None
        if not low <= value <= MAX_COUNT:
            raise argparse.ArgumentTypeError(f"expected a whole number from {low} to {MAX_COUNT}, got {value}")
        return value
    return parse


def _length(text: str) -> float:
    """An argparse type: a finite positive length of at most MAX_LENGTH."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not is_length(value):
        raise argparse.ArgumentTypeError(f"expected a finite positive length of at most {MAX_LENGTH:g}, got {text}")
    return value


def _arena_half(text: str) -> float | str:
    return text if text == "scaled" else _length(text)


def main(argv: list[str] | None = None) -> int:
    """The command line. A bad option is one line on stderr naming it, with exit code 2
    (argparse's own errors exit through SystemExit(2), the rest return 2); nothing is
    written unless every option is good."""
    prog = "python -m mjx_pursuit.scene.builder"
    parser = OneLineParser(
        prog=prog,
        description="Write a pursuit scene (MJCF) with N pursuers, K evaders and M obstacles.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("out", help="the XML file to write")
    parser.add_argument("--pursuers", type=_count(1), default=3, help="N, the number of pursuers")
    parser.add_argument("--obstacles", type=_count(0), default=None,
                        help="M, the number of obstacles (default: the default scene's)")
    parser.add_argument("--evaders", type=_count(1), default=1, help="K, the number of evaders")
    parser.add_argument("--obstacle-radius", type=_length, nargs="+", default=None,
                        help="one radius for all obstacles, or one per obstacle (default: the default scene's)")
    parser.add_argument("--arena-half", type=_arena_half, default="1.0",
                        help="half the arena's side, or 'scaled': the default scene's density for these counts")
    parser.add_argument("--max-contacts", default=None,
                        help="how many contacts MJX keeps per physics step (the nearest), 'auto': two per "
                             "body, for swarms, or 'all' (default: all, one per candidate pair)")
    parser.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    args = parser.parse_args(argv)
    radius = args.obstacle_radius
    if radius is not None and len(radius) == 1:
        radius = radius[0]
    try:
        if isinstance(radius, list) and args.obstacles is not None and len(radius) != args.obstacles:
            raise ValueError(f"--obstacle-radius gives {len(radius)} radii for --obstacles {args.obstacles}; give "
                             "one radius for all obstacles or one per obstacle")
        radii = _obstacle_radii(args.obstacles, radius)
        half = (scaled_arena_half(args.pursuers, len(radii), args.evaders) if args.arena_half == "scaled"
                else args.arena_half)
        if radii and max(radii) >= half:
            raise ValueError(f"--obstacle-radius {max(radii):g} does not fit in an arena of half side {half:g} "
                             "(--arena-half); give radii below the half side")
        cap = max_contacts_arg(args.max_contacts, args.pursuers, args.evaders)
        path = write_scene(args.out, args.pursuers, args.obstacles, n_evaders=args.evaders, obstacle_radius=radius,
                           arena_half=half, max_contacts=cap, overwrite=args.overwrite)
    except (ValueError, OSError) as e:
        if isinstance(e, OSError) and e.errno is not None:  # read-only or full file system, a parent that is a file
            e = f"cannot write {args.out}: {e.strerror}"
        print(f"{prog}: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
