"""Read a pursuit scene's MJCF and find everything the env needs by name.

Names the env looks for (made by `builder.py`; an edited XML must keep them):

| element | name | kind | what is read |
| --- | --- | --- | --- |
| geom | `arena` | plane | `size[0]`: half the arena's side (walls at +-size[0]) |
| body | `pursuer0` .. `pursuer{N-1}` | body | N is the number of consecutive names found |
| body | `evader` | body | |
| joint | `<body>_x`, `<body>_y` | slide, axis x / y | qpos and qvel addresses |
| actuator | `<body>_ax`, `<body>_ay` | on that joint | control address; gear and body mass |
|  |  |  | turn acceleration into control |
| geom | `<body>` | sphere | `size[0]`: the body's radius |
| geom | `obstacle0` .. `obstacle{M-1}` | cylinder | M is the number found; `size[0]` the largest radius drawn |
| camera | `top` | camera | used by rendering |

The XML's `option timestep` is the control period dt.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np

DEFAULT_SCENE = Path(__file__).resolve().parents[2] / "models" / "pursuit.xml"


class SceneError(ValueError):
    """A scene file that the env cannot use; the message names the element and file."""


@dataclasses.dataclass(frozen=True)
class SceneLayout:
    """Indices and sizes read from a compiled scene. Bodies are ordered pursuers, then
    the evader, so arrays over bodies have shape [N + 1, ...]."""

    path: str  # the XML it came from ("<string>" when built in memory)
    n_pursuers: int
    n_obstacles: int
    dt: float
    arena_half: float
    body_radius: np.ndarray  # [N + 1]
    qpos_adr: np.ndarray  # [N + 1, 2] int: x, y joint addresses in qpos
    qvel_adr: np.ndarray  # [N + 1, 2] int
    ctrl_adr: np.ndarray  # [N + 1, 2] int
    ctrl_per_accel: np.ndarray  # [N + 1, 2] mass / gear: control giving unit acceleration
    obstacle_geom: np.ndarray  # [M] int geom ids
    obstacle_max_radius: np.ndarray  # [M]
    camera: int  # id of the `top` camera, -1 if absent

    @property
    def body_names(self) -> list[str]:
        return [f"pursuer{i}" for i in range(self.n_pursuers)] + ["evader"]


def load_model(path: str | Path | None = None) -> tuple[mujoco.MjModel, str]:
    """Compile the MJCF at `path` (the default scene when None) with a clear error."""
    path = Path(path) if path is not None else DEFAULT_SCENE
    if not path.is_file():
        raise SceneError(f"scene file {path} does not exist")
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as e:  # MuJoCo's parser and compiler errors
        raise SceneError(f"{path}: MuJoCo could not load it: {e}") from e
    return model, str(path)


def _find(model: mujoco.MjModel, obj: mujoco.mjtObj, name: str, what: str, path: str) -> int:
    idx = mujoco.mj_name2id(model, obj, name)
    if idx < 0:
        raise SceneError(
            f"{path}: missing {what} named '{name}'. The env finds scene elements by name; "
            "see mjx_pursuit/scene/layout.py for the names it needs, or rebuild the scene "
            "with `python -m mjx_pursuit.scene.builder`."
        )
    return idx


def read_layout(model: mujoco.MjModel, path: str = "<string>") -> SceneLayout:
    """Find the pursuit scene's elements in `model`, validating kinds and axes."""
    arena = _find(model, mujoco.mjtObj.mjOBJ_GEOM, "arena", "geom", path)
    if model.geom_type[arena] != mujoco.mjtGeom.mjGEOM_PLANE:
        raise SceneError(f"{path}: geom 'arena' must be a plane (its size[0] is the half side)")
    arena_half = float(model.geom_size[arena, 0])
    if arena_half <= 0:
        raise SceneError(f"{path}: geom 'arena' needs a positive size, got {arena_half}")

    n = 0
    while mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"pursuer{n}") >= 0:
        n += 1
    if n == 0:
        raise SceneError(f"{path}: missing body named 'pursuer0' (pursuers are pursuer0, pursuer1, ...)")
    names = [f"pursuer{i}" for i in range(n)] + ["evader"]

    radius, qpos, qvel, ctrl, scale = [], [], [], [], []
    for name in names:
        body = _find(model, mujoco.mjtObj.mjOBJ_BODY, name, "body", path)
        geom = _find(model, mujoco.mjtObj.mjOBJ_GEOM, name, "geom", path)
        if model.geom_type[geom] != mujoco.mjtGeom.mjGEOM_SPHERE:
            raise SceneError(f"{path}: geom '{name}' must be a sphere (its size[0] is the body radius)")
        radius.append(float(model.geom_size[geom, 0]))
        mass = float(model.body_mass[body])
        if mass <= 0:
            raise SceneError(f"{path}: body '{name}' needs a positive mass, got {mass}")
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
            if model.actuator_trnid[act, 0] != joint:
                raise SceneError(f"{path}: actuator '{aname}' must drive joint '{jname}'")
            gear = float(model.actuator_gear[act, 0])
            if gear == 0:
                raise SceneError(f"{path}: actuator '{aname}' has gear 0")
            row_qpos.append(int(model.jnt_qposadr[joint]))
            row_qvel.append(int(model.jnt_dofadr[joint]))
            row_ctrl.append(act)
            row_scale.append(mass / gear)
        qpos.append(row_qpos), qvel.append(row_qvel), ctrl.append(row_ctrl), scale.append(row_scale)

    obstacles = []
    while (g := mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"obstacle{len(obstacles)}")) >= 0:
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_CYLINDER:
            raise SceneError(f"{path}: geom 'obstacle{len(obstacles)}' must be a cylinder")
        obstacles.append(g)
    obstacles = np.array(obstacles, dtype=np.int32)
    camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "top")
    return SceneLayout(
        path=path,
        n_pursuers=n,
        n_obstacles=len(obstacles),
        dt=float(model.opt.timestep),
        arena_half=arena_half,
        body_radius=np.array(radius, np.float32),
        qpos_adr=np.array(qpos, np.int32),
        qvel_adr=np.array(qvel, np.int32),
        ctrl_adr=np.array(ctrl, np.int32),
        ctrl_per_accel=np.array(scale, np.float32),
        obstacle_geom=obstacles,
        obstacle_max_radius=model.geom_size[obstacles, 0].astype(np.float32).reshape(-1),
        camera=int(camera),
    )
