"""Read a pursuit scene's MJCF and find everything the env needs by name.

Names the env looks for (made by `builder.py`; an edited XML must keep them):

| element | name | kind | what is read |
| --- | --- | --- | --- |
| geom | `arena` | plane | `size[0]`: half the arena's side (walls at +-size[0]) |
| geom | `wall_north`, `wall_south`, `wall_east`, `wall_west` | plane | must lie at +-size[0], facing in |
| body | `pursuer0` .. `pursuer{N-1}` | body | N; numbered without gaps |
| body | `evader`, or `evader0` .. `evader{K-1}` | body | K (one `evader` is K = 1); numbered without gaps |
| joint | `<body>_x`, `<body>_y` | slide, axis x / y | qpos and qvel addresses |
| actuator | `<body>_ax`, `<body>_ay` | on that joint | control address; gear and body mass |
|  |  |  | turn acceleration into control |
| geom | `<body>` | sphere | `size[0]`: the body's radius |
| body | `obstacle0` .. `obstacle{M-1}` | mocap body | M; numbered without gaps; moved per episode |
| geom | `obstacle{k}` | in body `obstacle{k}` | any shape MuJoCo collides: cylinder, capsule, |
|  |  |  | box, sphere, ellipsoid; its footprint radius |
| camera | `top` | camera | used by rendering |

Reading is strict: a name that starts like `pursuer`, `evader`, `obstacle` or `wall` but
does not fit the pattern, `evader` beside numbered evaders, a gap in the numbering, or a
geom that collides with the bodies without being an obstacle or a wall is an error that
names the element. The XML's
`option timestep` is the physics step; the control period is `EnvConfig.control_dt`.

A scene the env accepts is physically the task (each refusal a `SceneError` of one line
naming the file, the element, the attribute and the fix):
- MuJoCo loads it without a warning (a NaN anywhere in the XML is named by its element);
- every length the env reads (the arena's half side, the bodies' radii, each obstacle's
  sizes and footprint) is finite, positive and at most `MAX_LENGTH`;
- each pursuer and evader is a child of the worldbody at x = y = 0, unrotated, its sphere
  at its origin, so its slide joints' qpos is where it is;
- every pursuer and evader geom collides with every wall, every obstacle and every other
  body by MuJoCo's rule (`collides`), no `<contact><exclude>` parts them, and there is no
  explicit `<contact><pair>` (its margin and parameters would bypass the geoms' own, which
  the env sets per episode);
- each body's actuators are plain motors on its own joints (fixed gain, no bias, no
  dynamics) and nothing else drives those joints; `check_actuators` then refuses a
  ctrlrange, forcerange or joint actuatorfrcrange that would clip the configured maximum
  acceleration (it needs the EnvConfig, so the env calls it).
"""

from __future__ import annotations

import atexit
import contextlib
import copy
import dataclasses
import importlib.resources
import math
import numbers
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np


def _packaged_scene(name: str) -> Path:
    """A scene shipped as package data in `mjx_pursuit/models/`, as a file on disk (MuJoCo
    compiles from a path). An installed package is a folder, so this is the file itself; a
    package imported from a zip gets a copy extracted for the life of the process."""
    resource = importlib.resources.files("mjx_pursuit").joinpath("models", name)
    if isinstance(resource, Path):
        return resource
    stack = contextlib.ExitStack()
    atexit.register(stack.close)
    return stack.enter_context(importlib.resources.as_file(resource))


DEFAULT_SCENE = _packaged_scene("pursuit.xml")


class SceneError(ValueError):
    """A scene file that the env cannot use; the message names the element and file."""


MAX_LENGTH = 1e6
"""The largest length (metres) the env accepts for a size it reads: the env computes in
float32, and squares of lengths up to this stay far inside its range."""


@dataclasses.dataclass(frozen=True)
class SceneLayout:
    """Indices and sizes read from a compiled scene. Bodies are ordered pursuers, then
    the evaders, so arrays over bodies have shape [N + K, ...]."""

    path: str  # the XML it came from ("<string>" when built in memory)
    n_pursuers: int
    n_obstacles: int
    evader_names: tuple[str, ...]  # ("evader",) or ("evader0", ..., "evader{K-1}")
    physics_dt: float  # MuJoCo's timestep
    arena_half: float
    body_radius: np.ndarray  # [N + K]
    qpos_adr: np.ndarray  # [N + K, 2] int: x, y joint addresses in qpos
    qvel_adr: np.ndarray  # [N + K, 2] int
    ctrl_adr: np.ndarray  # [N + K, 2] int
    ctrl_per_accel: np.ndarray  # [N + K, 2] mass / gear: control giving unit acceleration
    obstacle_body: np.ndarray  # [M] int body ids (mocap bodies)
    obstacle_mocap: np.ndarray  # [M] int rows of mocap_pos
    obstacle_geom: np.ndarray  # [M] int geom ids
    obstacle_radius: np.ndarray  # [M] footprint radius: the largest distance from the body's
    # axis to the geom's outline in the plane (exact for cylinders, capsules and spheres)
    body_geom: np.ndarray  # [N + K] int geom ids of the bodies' spheres
    body_z: np.ndarray  # [N + K] the height the bodies move at
    wall_geom: np.ndarray  # [4] int geom ids of the wall planes
    camera: int  # id of the `top` camera, -1 if absent

    @property
    def n_evaders(self) -> int:
        return len(self.evader_names)

    @property
    def body_names(self) -> list[str]:
        return [f"pursuer{i}" for i in range(self.n_pursuers)] + list(self.evader_names)


def load_model(path: str | Path | None = None) -> tuple[mujoco.MjModel, str]:
    """Compile the MJCF at `path` (the default scene when None) with a clear error."""
    path = Path(path) if path is not None else DEFAULT_SCENE
    if not path.is_file():
        raise SceneError(f"scene file {path} does not exist")
    # MuJoCo's warnings (a NaN in the XML) would go to stderr and MUJOCO_LOG.TXT in the
    # working directory, before and beside the error; they are collected and named instead.
    warnings: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(warnings.append)
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as e:  # MuJoCo's parser and compiler errors
        raise SceneError(f"{path}: MuJoCo could not load it: {e}") from e
    finally:
        mujoco.set_mju_user_warning(previous)
    if warnings:
        nan = _nan_attribute(path) if any("NaN" in w for w in warnings) else None
        if nan is not None:
            raise SceneError(f"{path}: {nan} is not a number (NaN); write a finite number there")
        raise SceneError(f"{path}: MuJoCo warned while loading it: {warnings[0].strip().rstrip('.')}; fix the "
                         "scene so that it loads without a warning")
    return model, str(path)


def _nan_attribute(path: Path) -> str | None:
    """The first element attribute in the XML at `path` holding a NaN, as
    '<tag name="..."> attribute A="..."' (None if none is found, e.g. in an included file)."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError):
        return None
    for element in root.iter():
        for attr, value in element.attrib.items():
            if attr in ("name", "class", "childclass"):
                continue
            try:
                numbers = [float(v) for v in value.split()]
            except ValueError:
                continue
            if any(math.isnan(v) for v in numbers):
                name = f' name="{element.get("name")}"' if element.get("name") else ""
                return f'<{element.tag}{name}> attribute {attr}="{value}"'
    return None


def physics_model(model: mujoco.MjModel, layout: SceneLayout) -> mujoco.MjModel:
    """The model MJX steps: `model` with each cylinder obstacle colliding as a capsule of
    the same radius and half-height. MJX's JAX backend collides cylinders only
    approximately; a capsule's side is the same cylinder, and the bodies touch nothing
    else (checked: their centres lie within its straight part). The model as written
    stays for rendering."""
    physics = copy.copy(model)  # MjModel's copy is deep
    for k, g in enumerate(layout.obstacle_geom):
        size = model.geom_size[g]
        z = model.body_pos[layout.obstacle_body[k], 2] + model.geom_pos[g, 2]
        kind = mujoco.mjtGeom(model.geom_type[g])
        if kind in (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_BOX):
            half = size[2] if kind == mujoco.mjtGeom.mjGEOM_BOX else size[1]
            if np.any(np.abs(layout.body_z - z) > half):
                raise SceneError(f"{layout.path}: obstacle{k} spans z {z - half:.3g}..{z + half:.3g} but the bodies "
                                 f"move at z {sorted(set(np.round(layout.body_z, 4).tolist()))}; make it reach them")
        elif np.any(np.abs(layout.body_z - z) > 1e-6):
            raise SceneError(f"{layout.path}: obstacle{k} (a sphere or ellipsoid) must be centred at the bodies' "
                             f"height z = {float(layout.body_z[0]):g}, got {z:g}")
        if not np.allclose(model.geom_quat[g], [1, 0, 0, 0]) or not np.allclose(
                model.body_quat[layout.obstacle_body[k]], [1, 0, 0, 0]):
            raise SceneError(f"{layout.path}: obstacle{k} must stand upright (no quat on its body or geom)")
        if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
            physics.geom_type[g] = mujoco.mjtGeom.mjGEOM_CAPSULE
            physics.geom_rbound[g] = size[0] + size[1]
    return physics


def _find(model: mujoco.MjModel, obj: mujoco.mjtObj, name: str, what: str, path: str) -> int:
    idx = mujoco.mj_name2id(model, obj, name)
    if idx < 0:
        raise SceneError(
            f"{path}: missing {what} named '{name}'. The env finds scene elements by name; "
            "see mjx_pursuit/scene/layout.py for the names it needs, or rebuild the scene "
            "with `python -m mjx_pursuit.scene.builder`."
        )
    return idx


WALLS = ("wall_north", "wall_south", "wall_east", "wall_west")
_WALL_NORMALS = {"wall_north": (0, -1), "wall_south": (0, 1), "wall_east": (-1, 0), "wall_west": (1, 0)}
_NUMBERED = {prefix: re.compile(prefix + r"(0|[1-9][0-9]*)") for prefix in ("pursuer", "evader", "obstacle")}


def _names(model: mujoco.MjModel, obj: mujoco.mjtObj, count: int) -> list[str]:
    return [mujoco.mj_id2name(model, obj, i) or "" for i in range(count)]


def _numbered(names: list[str], prefix: str, what: str, path: str) -> int:
    """How many of `prefix`0, 1, ... there are; an error for a misfit or a gap."""
    found = set()
    for name in names:
        if name.startswith(prefix):
            m = _NUMBERED[prefix].fullmatch(name)
            if m is None:
                raise SceneError(f"{path}: {what} '{name}' does not fit the pattern {prefix}0, {prefix}1, ...; "
                                 "rename it or remove the prefix")
            found.add(int(m.group(1)))
    count = len(found)
    missing = sorted(set(range(count)) - found)
    if missing:
        raise SceneError(f"{path}: {what}s named {prefix}<k> must be numbered 0..{count - 1} without gaps, "
                         f"but '{prefix}{missing[0]}' is missing")
    return count


def footprint_radius(model: mujoco.MjModel, geom: int) -> float:
    """The largest distance from the geom's body origin to its outline in the x-y plane:
    exact for vertical cylinders and capsules, spheres and vertical ellipsoids, the
    bounding circle for a box."""
    size, kind = model.geom_size[geom], mujoco.mjtGeom(model.geom_type[geom])
    offset = float(np.linalg.norm(model.geom_pos[geom, :2]))
    if kind in (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE):
        extent = size[0]
    elif kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        extent = max(size[0], size[1])
    else:  # box
        extent = float(np.hypot(size[0], size[1]))
    return offset + float(extent)


_SIZE_NAMES = {
    mujoco.mjtGeom.mjGEOM_SPHERE: ("radius",),
    mujoco.mjtGeom.mjGEOM_CYLINDER: ("radius", "half-height"),
    mujoco.mjtGeom.mjGEOM_CAPSULE: ("radius", "half-height"),
    mujoco.mjtGeom.mjGEOM_BOX: ("half-length x", "half-length y", "half-height"),
    mujoco.mjtGeom.mjGEOM_ELLIPSOID: ("semi-axis x", "semi-axis y", "semi-axis z"),
}
"""The sizes the env reads of each geom kind it accepts, by what they mean."""


def is_length(value) -> bool:
    """Whether `value` is a length the env accepts: a finite real number in (0, MAX_LENGTH]."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value) \
        and 0 < value <= MAX_LENGTH



def _check_sizes(model: mujoco.MjModel, geom: int, name: str, path: str) -> None:
    """Each size the env reads of `geom` is a finite positive length of at most MAX_LENGTH."""
    for i, label in enumerate(_SIZE_NAMES[mujoco.mjtGeom(model.geom_type[geom])]):
        value = float(model.geom_size[geom, i])
        if not is_length(value):
            raise SceneError(f"{path}: geom '{name}' size[{i}] ({label}) must be a finite positive length of at "
                             f"most {MAX_LENGTH:g} m, got {value:g}; write its {label} in metres there")


def _check_position(path: str, what: str, value) -> None:
    value = np.asarray(value, float)
    if not np.all(np.isfinite(value)) or np.any(np.abs(value) > MAX_LENGTH):
        raise SceneError(f"{path}: {what} must be finite, within {MAX_LENGTH:g} m, got {value.tolist()}; "
                         "write its position in metres there")


def collides(model: mujoco.MjModel, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether MuJoCo makes contacts between geoms a and b (broadcast arrays of geom ids)
    by their bits: one's contype shares a bit with the other's conaffinity."""
    ct, ca = model.geom_contype, model.geom_conaffinity
    return ((ct[a] & ca[b]) | (ct[b] & ca[a])) != 0


_BUILDER_BITS = ('the builder gives bodies contype="1" conaffinity="3" and walls and obstacles contype="2" '
                 'conaffinity="0"')


def _check_collisions(model: mujoco.MjModel, path: str, body_geom: list[int], static_geom: list[int],
                      static_body: set[int], geom_names: list[str], body_names: list[str]) -> None:
    """Every body geom collides with every other, every obstacle and every wall: by the
    bits, unparted by an exclude, and with no explicit contact pair anywhere."""
    ct, ca = model.geom_contype, model.geom_conaffinity
    for g in body_geom:
        if not (ct[g] or ca[g]):
            raise SceneError(f"{path}: geom '{geom_names[g]}' collides with nothing (contype and conaffinity are "
                             "0), so it would pass through walls, obstacles and the other bodies; give it "
                             'contype="1" conaffinity="3" as the builder does')
    bodies, statics = np.asarray(body_geom), np.asarray(static_geom, int)
    pairs = [(a, b) for i, a in enumerate(bodies) for b in bodies[i + 1:]]
    pairs = np.array(pairs + [(a, b) for a in bodies for b in statics], int).reshape(-1, 2)
    apart = pairs[~collides(model, pairs[:, 0], pairs[:, 1])] if len(pairs) else pairs
    if len(apart):
        a, b = (int(x) for x in apart[0])
        raise SceneError(f"{path}: geom '{geom_names[a]}' (contype {ct[a]}, conaffinity {ca[a]}) does not collide "
                         f"with geom '{geom_names[b]}' (contype {ct[b]}, conaffinity {ca[b]}): MuJoCo collides two "
                         "geoms only where one's contype shares a bit with the other's conaffinity; set their "
                         f"contype and conaffinity so that they do ({_BUILDER_BITS})")
    moving = {int(model.geom_bodyid[g]) for g in body_geom}
    for sig in np.asarray(model.exclude_signature, np.int64).reshape(-1):
        b1, b2 = int(sig >> 16), int(sig & 0xFFFF)
        if (b1 in moving and b2 in moving | static_body) or (b2 in moving and b1 in moving | static_body):
            raise SceneError(f"{path}: <contact><exclude body1=\"{body_names[b1] or 'world'}\" "
                             f"body2=\"{body_names[b2] or 'world'}\"> stops contacts the task needs (bodies, "
                             "obstacles and walls all block); remove it")
    if model.npair:
        g1, g2 = int(model.pair_geom1[0]), int(model.pair_geom2[0])
        raise SceneError(f"{path}: <contact><pair geom1=\"{geom_names[g1] or g1}\" geom2=\"{geom_names[g2] or g2}\"> "
                         "is not supported: the env collides geoms by their contype and conaffinity and sets "
                         "their margins per episode, which a pair would bypass; remove the <pair> elements")


def check_actuators(model: mujoco.MjModel, layout: SceneLayout, max_accel) -> None:
    """Refuse a limit that clips the acceleration the env commands: max_accel [N + K] is
    each body's largest commanded acceleration (EnvConfig.pursuer_max_accel for the
    pursuers, evader_max_accel for the evaders). A body's commanded acceleration has at
    most that norm, so each axis needs the control +-max_accel * mass / (gear * gain)
    unclipped by the actuator's ctrlrange (where ctrllimited and clamping is on), its
    force +-max_accel * mass / gear unclipped by its forcerange, and the joint's actuator
    force +-max_accel * mass unclipped by the joint's actuatorfrcrange. (The speed cap's
    braking stays within the same bound while a body moves within its max speed.)"""
    path = layout.path
    fields = ["pursuer_max_accel"] * layout.n_pursuers + ["evader_max_accel"] * layout.n_evaders
    clamp = not (model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL)
    joint_limited = getattr(model, "jnt_actfrclimited", None)
    for i in range(len(layout.body_names)):
        accel = float(max_accel[i])
        for axis in range(2):
            act = int(layout.ctrl_adr[i, axis])
            aname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, act)
            gain, gear = float(model.actuator_gainprm[act, 0]), float(model.actuator_gear[act, 0])
            limits = []
            if clamp and model.actuator_ctrllimited[act]:
                limits.append(("ctrlrange", "ctrllimited", "control", model.actuator_ctrlrange[act],
                               accel * abs(float(layout.ctrl_per_accel[i, axis]))))
            if model.actuator_forcelimited[act]:
                limits.append(("forcerange", "forcelimited", "force", model.actuator_forcerange[act],
                               accel * abs(float(layout.ctrl_per_accel[i, axis]) * gain)))
            for attr, flag, what, (lo, hi), need in limits:
                if lo > -need * (1 - 1e-6) or hi < need * (1 - 1e-6):
                    raise SceneError(f"{path}: actuator '{aname}' has {attr}=\"{lo:g} {hi:g}\" ({flag}), which "
                                     f"clips the {what} {need:g} that gives EnvConfig.{fields[i]} = {accel:g}; widen "
                                     f"it to at least \"{-need:g} {need:g}\" or turn {flag} off")
            joint = int(model.actuator_trnid[act, 0])
            if joint_limited is not None and joint_limited[joint]:
                lo, hi = model.jnt_actfrcrange[joint]
                need = accel * abs(float(layout.ctrl_per_accel[i, axis]) * gain * gear)
                if lo > -need * (1 - 1e-6) or hi < need * (1 - 1e-6):
                    jname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
                    raise SceneError(f"{path}: joint '{jname}' has actuatorfrcrange=\"{lo:g} {hi:g}\", which clips "
                                     f"the force {need:g} that gives EnvConfig.{fields[i]} = {accel:g}; widen it to "
                                     f"at least \"{-need:g} {need:g}\" or turn actuatorfrclimited off")


def read_layout(model: mujoco.MjModel, path: str = "<string>") -> SceneLayout:
    """Find the pursuit scene's elements in `model`, validating kinds, axes and names."""
    arena = _find(model, mujoco.mjtObj.mjOBJ_GEOM, "arena", "geom", path)
    if model.geom_type[arena] != mujoco.mjtGeom.mjGEOM_PLANE:
        raise SceneError(f"{path}: geom 'arena' must be a plane (its size[0] is the half side)")
    arena_half = float(model.geom_size[arena, 0])
    if not is_length(arena_half):
        raise SceneError(f"{path}: geom 'arena' size[0] (half the arena's side) must be a finite positive length "
                         f"of at most {MAX_LENGTH:g} m, got {arena_half:g}; write the half side in metres there")
    if model.geom_contype[arena] or model.geom_conaffinity[arena]:
        raise SceneError(f"{path}: geom 'arena' (the floor) must not collide: set contype=\"0\" conaffinity=\"0\"")

    body_names = _names(model, mujoco.mjtObj.mjOBJ_BODY, model.nbody)
    geom_names = _names(model, mujoco.mjtObj.mjOBJ_GEOM, model.ngeom)
    n = _numbered(body_names, "pursuer", "body", path)
    if n == 0:
        raise SceneError(f"{path}: missing body named 'pursuer0' (pursuers are pursuer0, pursuer1, ...)")
    if "evader" in body_names:
        others = [b for b in body_names if b.startswith("evader") and b != "evader"]
        if others:
            raise SceneError(f"{path}: body '{others[0]}' beside body 'evader': name one evader 'evader', or "
                             "several evader0, evader1, ...")
        evaders = ("evader",)
    else:
        k = _numbered([b for b in body_names if b != "evader"], "evader", "body", path)
        if k == 0:
            raise SceneError(f"{path}: missing body named 'evader' (or evader0, evader1, ... for several)")
        evaders = tuple(f"evader{i}" for i in range(k))
    names = [f"pursuer{i}" for i in range(n)] + list(evaders)

    radius, qpos, qvel, ctrl, scale, body_geom = [], [], [], [], [], []
    for name in names:
        body = _find(model, mujoco.mjtObj.mjOBJ_BODY, name, "body", path)
        geom = _find(model, mujoco.mjtObj.mjOBJ_GEOM, name, "geom", path)
        if model.geom_type[geom] != mujoco.mjtGeom.mjGEOM_SPHERE:
            raise SceneError(f"{path}: geom '{name}' must be a sphere (its size[0] is the body radius)")
        if model.geom_bodyid[geom] != body:
            raise SceneError(f"{path}: geom '{name}' must belong to body '{name}'")
        _check_sizes(model, geom, name, path)
        # The env reads and writes a body's position as its slide joints' qpos.
        _check_position(path, f"body '{name}' pos", model.body_pos[body])
        if model.body_parentid[body] != 0 or np.any(model.body_pos[body, :2] != 0) or not np.allclose(
                model.body_quat[body], [1, 0, 0, 0]) or np.any(model.geom_pos[geom] != 0):
            raise SceneError(f"{path}: body '{name}' must be a child of the worldbody at pos=\"0 0 z\" with no "
                             f"rotation, and geom '{name}' at its origin: the env takes the body's x, y to be its "
                             "slide joints' positions")
        radius.append(float(model.geom_size[geom, 0]))
        body_geom.append(geom)
        mass = float(model.body_mass[body])
        if not (math.isfinite(mass) and mass > 0):
            raise SceneError(f"{path}: body '{name}' needs a finite positive mass, got {mass:g}; set mass=... on "
                             f"geom '{name}'")
        row_qpos, row_qvel, row_ctrl, row_scale = [], [], [], []
        for axis_i, axis in enumerate("xy"):
            jname = f"{name}_{axis}"
            joint = _find(model, mujoco.mjtObj.mjOBJ_JOINT, jname, "joint", path)
            if model.jnt_type[joint] != mujoco.mjtJoint.mjJNT_SLIDE:
                raise SceneError(f"{path}: joint '{jname}' must be a slide joint")
            want = np.eye(3)[axis_i]
            if not np.allclose(model.jnt_axis[joint], want):
                raise SceneError(f"{path}: joint '{jname}' must slide along {axis} (axis {want.tolist()})")
            if model.jnt_bodyid[joint] != body:
                raise SceneError(f"{path}: joint '{jname}' must belong to body '{name}'")
            aname = f"{name}_a{axis}"
            act = _find(model, mujoco.mjtObj.mjOBJ_ACTUATOR, aname, "actuator", path)
            if model.actuator_trntype[act] != mujoco.mjtTrn.mjTRN_JOINT or model.actuator_trnid[act, 0] != joint:
                raise SceneError(f"{path}: actuator '{aname}' must drive joint '{jname}'")
            if (model.actuator_dyntype[act] != mujoco.mjtDyn.mjDYN_NONE
                    or model.actuator_gaintype[act] != mujoco.mjtGain.mjGAIN_FIXED
                    or model.actuator_biastype[act] != mujoco.mjtBias.mjBIAS_NONE):
                raise SceneError(f"{path}: actuator '{aname}' must be a plain motor (<motor>, or <general> with a "
                                 "fixed gain, no bias and no dynamics): the env sets its control to the force "
                                 "that gives the commanded acceleration")
            gear, gain = float(model.actuator_gear[act, 0]), float(model.actuator_gainprm[act, 0])
            for attr, value in (("gear", gear), ("gainprm[0]", gain)):
                if not math.isfinite(value) or value == 0:
                    raise SceneError(f"{path}: actuator '{aname}' has {attr} {value:g}; give it a finite nonzero "
                                     f"{attr} (the builder's is 1)")
            row_qpos.append(int(model.jnt_qposadr[joint]))
            row_qvel.append(int(model.jnt_dofadr[joint]))
            row_ctrl.append(act)
            row_scale.append(mass / (gear * gain))
        qpos.append(row_qpos), qvel.append(row_qvel), ctrl.append(row_ctrl), scale.append(row_scale)

    # Nothing but a body's own two motors may push it.
    moving = {int(model.geom_bodyid[g]) for g in body_geom}
    own = {a for row in ctrl for a in row}
    for act in range(model.nu):
        kind, target = mujoco.mjtTrn(model.actuator_trntype[act]), int(model.actuator_trnid[act, 0])
        body = (int(model.jnt_bodyid[target]) if kind in (mujoco.mjtTrn.mjTRN_JOINT, mujoco.mjtTrn.mjTRN_JOINTINPARENT)
                else int(model.site_bodyid[target]) if kind == mujoco.mjtTrn.mjTRN_SITE
                else target if kind == mujoco.mjtTrn.mjTRN_BODY else -1)
        if act not in own and body in moving:
            aname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, act) or f"#{act} (unnamed)"
            bname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body)
            raise SceneError(f"{path}: actuator '{aname}' also acts on body '{bname}', which only its motors "
                             f"{bname}_ax and {bname}_ay may move; remove it")

    m = _numbered(body_names, "obstacle", "body", path)
    n_geom_obstacles = _numbered(geom_names, "obstacle", "geom", path)
    if n_geom_obstacles != m:
        raise SceneError(f"{path}: {n_geom_obstacles} geoms but {m} bodies are named obstacle<k>; each obstacle "
                         "is a mocap body obstacle<k> holding one geom obstacle<k>")
    obst_body, obst_mocap, obst_geom = [], [], []
    allowed = (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_BOX,
               mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_ELLIPSOID)
    for k in range(m):
        name = f"obstacle{k}"
        body = _find(model, mujoco.mjtObj.mjOBJ_BODY, name, "body", path)
        geom = _find(model, mujoco.mjtObj.mjOBJ_GEOM, name, "geom", path)
        if model.body_mocapid[body] < 0:
            raise SceneError(f"{path}: body '{name}' must be a mocap body (mocap=\"true\"): the env moves "
                             "obstacles every episode")
        if model.geom_bodyid[geom] != body:
            raise SceneError(f"{path}: geom '{name}' must belong to body '{name}'")
        if mujoco.mjtGeom(model.geom_type[geom]) not in allowed:
            raise SceneError(f"{path}: geom '{name}' must be a cylinder, capsule, box, sphere or ellipsoid")
        if not (model.geom_contype[geom] or model.geom_conaffinity[geom]):
            raise SceneError(f"{path}: geom '{name}' does not collide (contype and conaffinity are 0), "
                             "so bodies would pass through it")
        _check_sizes(model, geom, name, path)
        _check_position(path, f"body '{name}' pos", model.body_pos[body])
        _check_position(path, f"geom '{name}' pos", model.geom_pos[geom])
        reach = footprint_radius(model, geom)
        if not is_length(reach):
            raise SceneError(f"{path}: geom '{name}' reaches {reach:g} m from its body's axis (its pos and size), "
                             f"more than {MAX_LENGTH:g} m; make it smaller")
        obst_body.append(body), obst_mocap.append(int(model.body_mocapid[body])), obst_geom.append(geom)

    walls = []
    for name in WALLS:
        geom = _find(model, mujoco.mjtObj.mjOBJ_GEOM, name, "geom", path)
        if model.geom_type[geom] != mujoco.mjtGeom.mjGEOM_PLANE or model.geom_bodyid[geom] != 0:
            raise SceneError(f"{path}: geom '{name}' must be a plane in the worldbody")
        if not (model.geom_contype[geom] or model.geom_conaffinity[geom]):
            raise SceneError(f"{path}: geom '{name}' does not collide (contype and conaffinity are 0), so bodies "
                             f"would pass through it; {_BUILDER_BITS}")
        normal = np.asarray(model.geom_quat[geom])
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, normal)
        inward = np.asarray(_WALL_NORMALS[name], float)
        offset = float(np.dot(model.geom_pos[geom, :2], -inward))
        if not np.allclose(mat.reshape(3, 3)[:2, 2], inward, atol=1e-6) or abs(offset - arena_half) > 1e-6:
            raise SceneError(f"{path}: geom '{name}' must be a plane at distance {arena_half} (the arena's half "
                             f"side) from the centre, facing in along {inward.tolist()}")
        walls.append(geom)

    # Anything else that collides with the bodies would block them unseen by the env.
    known = set(body_geom) | set(obst_geom) | set(walls)
    for g in range(model.ngeom):
        if g in known or not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        name = geom_names[g] or f"#{g} (unnamed)"
        if name.startswith("wall"):
            raise SceneError(f"{path}: geom '{name}' collides but is not one of the walls {', '.join(WALLS)}; "
                             "set contype=\"0\" conaffinity=\"0\" to draw it only")
        raise SceneError(f"{path}: geom '{name}' collides with the bodies but is neither an obstacle nor a wall; "
                         "make it a mocap body obstacle<k> with geom obstacle<k>, or set contype=\"0\" "
                         "conaffinity=\"0\"")

    _check_collisions(model, path, body_geom, obst_geom + walls, {0, *obst_body}, geom_names, body_names)

    camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "top")
    return SceneLayout(
        path=path,
        n_pursuers=n,
        n_obstacles=m,
        evader_names=evaders,
        physics_dt=float(model.opt.timestep),
        arena_half=arena_half,
        body_radius=np.array(radius, np.float32),
        qpos_adr=np.array(qpos, np.int32),
        qvel_adr=np.array(qvel, np.int32),
        ctrl_adr=np.array(ctrl, np.int32),
        ctrl_per_accel=np.array(scale, np.float32),
        obstacle_body=np.array(obst_body, np.int32),
        obstacle_mocap=np.array(obst_mocap, np.int32),
        obstacle_geom=np.array(obst_geom, np.int32),
        obstacle_radius=np.array([footprint_radius(model, g) for g in obst_geom], np.float32).reshape(-1),
        body_geom=np.array(body_geom, np.int32),
        body_z=np.array([model.body_pos[model.geom_bodyid[g], 2] for g in body_geom], np.float32),
        wall_geom=np.array(walls, np.int32),
        camera=int(camera),
    )
