"""Offscreen rendering of rollouts: mp4 videos, side-by-side comparisons and the paper's
Fig. 5-style trajectory figure.

Pipeline: `rollout_states` runs the policy in the batched JAX env (one episode per env,
one compiled scan) and brings every frame back to the host as an `Episode` of numpy
arrays; `render_episode` draws an episode with C MuJoCo's offscreen renderer from the
scene's `top` camera, with each body's trail and a text overlay; `trajectory_figure`
plots it with matplotlib. `render_command` does all of it for several policies.

Offscreen OpenGL: EGL (a GPU, or Mesa's llvmpipe software driver on a CPU) or OSMesa.
`choose_gl_backend` picks one when MUJOCO_GL is unset; the system libraries they need are
`SYSTEM_PACKAGES`. Nothing here creates a GL context at import.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import importlib
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path

import jax
import mujoco
import numpy as np

from mjx_pursuit.env.pursuit import PursuitEnv
from mjx_pursuit.runs.evaluate import EVAL_SEED_OFFSET, Policy
from mjx_pursuit.runs.rundir import to_json
from mjx_pursuit.scene.layout import SceneLayout

# Debian 12 packages that offscreen rendering and mp4 writing need: EGL through glvnd
# with Mesa's EGL vendor library and its DRI drivers (llvmpipe on a CPU; without
# libgl1-mesa-dri, EGL finds no device), the libOpenGL/libGL that PyOpenGL loads, OSMesa
# as the fallback, and ffmpeg for mediapy. Checked on a Debian 12 CPU machine: EGL and
# OSMesa each render, and EGL fails with the DRI drivers hidden.
SYSTEM_PACKAGES = [
    "libegl1",
    "libegl-mesa0",
    "libgl1-mesa-dri",
    "libopengl0",
    "libgl1",
    "libosmesa6",
    "ffmpeg",
]
INSTALL_HINT = "apt-get install -y " + " ".join(SYSTEM_PACKAGES)

GL_BACKENDS = ("egl", "osmesa")  # tried in this order when MUJOCO_GL is unset

_TRAIL_Z = 0.01  # trails and start markers lie just above the floor, under the bodies
_TRAIL_LIGHTEN = 0.35  # trails are the body colour blended this far towards white
_HEADLIGHT_AMBIENT, _HEADLIGHT_DIFFUSE = 0.35, 0.15  # MuJoCo's defaults are 0.1, 0.4

_PROBE = """
import mujoco
m = mujoco.MjModel.from_xml_string(
    '<mujoco><worldbody><light pos="0 0 1"/><geom type="sphere" size="0.1"/></worldbody></mujoco>')
d = mujoco.MjData(m)
mujoco.mj_forward(m, d)
with mujoco.Renderer(m, 16, 16) as r:
    r.update_scene(d)
    img = r.render()
assert img.shape == (16, 16, 3) and img.max() > 0, "rendered a black image"
"""

_chosen_backend: str | None = None


# ---------------------------------------------------------------------- GL backend
def _probe_backend(backend: str) -> str | None:
    """Render a tiny scene with `backend` in a subprocess (a failing GL driver may crash
    or leave the process unusable). Returns None on success, else the error's tail."""
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                              text=True, timeout=120)
    except subprocess.TimeoutExpired:
        return "timed out after 120 s"
    if proc.returncode == 0:
        return None
    lines = [ln for ln in (proc.stderr or proc.stdout).strip().splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit status {proc.returncode}"


def _activate_backend(backend: str) -> None:
    """Point this process's MuJoCo at `backend`. `import mujoco` already chose its GL
    context class from MUJOCO_GL (glfw when unset), so the module that holds it is
    reloaded; PyOpenGL reads PYOPENGL_PLATFORM once, when it is first imported."""
    os.environ["MUJOCO_GL"] = backend
    if backend in GL_BACKENDS:
        platform = os.environ.setdefault("PYOPENGL_PLATFORM", backend)
        if platform != backend:
            raise RuntimeError(
                f"MUJOCO_GL={backend} but PYOPENGL_PLATFORM={platform}; set both to the same backend")
        if "OpenGL.platform" in sys.modules and not _gl_platform_is(backend):
            raise RuntimeError(
                f"PyOpenGL was imported before the GL backend was chosen, on another platform; "
                f"set MUJOCO_GL={backend} PYOPENGL_PLATFORM={backend} before starting Python")
    from mujoco.rendering.classic import gl_context

    if getattr(gl_context, "_MUJOCO_GL", None) != backend:
        importlib.reload(gl_context)


def _gl_platform_is(backend: str) -> bool:
    platform = getattr(sys.modules.get("OpenGL.platform"), "PLATFORM", None)
    return backend in type(platform).__module__ if platform is not None else True


def choose_gl_backend() -> str:
    """The offscreen GL backend, chosen once per process and returned by name.

    If MUJOCO_GL is set it is used as given. Otherwise `egl`, then `osmesa`, are each
    tried by rendering a tiny scene in a subprocess, and the first that works is set in
    MUJOCO_GL and PYOPENGL_PLATFORM. Raises RuntimeError naming the system packages to
    install when none works.
    """
    global _chosen_backend
    if _chosen_backend is not None:
        return _chosen_backend
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    if requested:
        _activate_backend(requested)
        _chosen_backend = requested
        return requested
    platform = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    candidates = [platform] if platform in GL_BACKENDS else list(GL_BACKENDS)
    errors = {}
    for backend in candidates:
        err = _probe_backend(backend)
        if err is None:
            _activate_backend(backend)
            _chosen_backend = backend
            return backend
        errors[backend] = err
    tried = "; ".join(f"{b}: {e}" for b, e in errors.items())
    raise RuntimeError(
        "offscreen rendering needs EGL or OSMesa and neither works here "
        f"({tried}). On Debian/Ubuntu install them with: sudo {INSTALL_HINT} "
        "(on a GPU machine the NVIDIA driver's EGL works too), or set MUJOCO_GL yourself.")


# ---------------------------------------------------------------------- rollout
@dataclasses.dataclass(frozen=True)
class Episode:
    """One recorded episode on the host. Frame 0 is the reset, frame t the state after
    step t, the last frame (t = T, the episode length) the terminal state before the
    env's auto-reset. Bodies are pursuers in order, then the evader."""

    index: int  # k: the k-th episode of the seed's evaluation stream
    pos: np.ndarray  # [T + 1, N + 1, 2] float32
    vel: np.ndarray  # [T + 1, N + 1, 2] float32
    obstacles: np.ndarray  # [M, 3] float32: x, y, radius
    captured: np.ndarray  # [T + 1] bool: the capture condition holds at frame t
    collisions: np.ndarray  # [T + 1] int32: pursuers in collision at frame t
    episode_collisions: np.ndarray  # [T + 1] int32: running total (pursuer-steps)
    reward: np.ndarray  # [T + 1] float32: team reward of the step into frame t (0 at t = 0)
    colours: np.ndarray  # [N + 1, 4] float32: rgba of the geoms pursuer{i} and evader
    capture_radius: float
    max_steps: int

    @property
    def length(self) -> int:
        return len(self.pos) - 1

    @property
    def success(self) -> bool:
        return bool(self.captured[-1])

    @property
    def episode_return(self) -> float:
        return float(self.reward.sum())


def body_colours(env: PursuitEnv) -> np.ndarray:
    """rgba [N + 1, 4] of the geoms named like the bodies (pursuer{i}, evader)."""
    ids = [mujoco.mj_name2id(env.mj_model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in env.layout.body_names]
    return env.mj_model.geom_rgba[ids].astype(np.float32)


def _never_ending_twin(env: PursuitEnv) -> PursuitEnv:
    """A copy of `env` whose episodes do not end: no time limit, a capture radius nothing
    reaches, collisions not terminal. Its `step` makes exactly the real env's move from
    the same state (the physics, the evader and the key stream ignore these fields)."""
    twin = copy.copy(env)
    for cached in ("batch_reset", "batch_step"):  # cached jits bound to the original
        twin.__dict__.pop(cached, None)
    twin.config = env.config.replace(max_steps=2**30, capture_radius=1e-30, collision_terminal=False)
    return twin


def _rollout_arrays(env: PursuitEnv, twin: PursuitEnv, policy: Policy, keys: jax.Array):
    """Scan T_max steps of B envs (keys [B]). Returns the reset states and per-step
    arrays [T_max, B, ...]. Keys are drawn as in `evaluate.episode_stats`, so the same
    keys give the same episodes."""
    _, k_act = jax.random.split(keys[0])
    start = jax.vmap(env.reset)(keys)

    def body(states, k):
        actions = policy(states, k)
        nxt = jax.vmap(env.step)(states, actions)
        # At a done step env.step returns the next episode's reset; the twin's step from
        # the same state is the move the real env made and then discarded.
        cont = jax.vmap(twin.step)(states, actions)
        out = {
            "pos": cont.pos, "vel": cont.vel, "twin_done": cont.done, "env_pos": nxt.pos,
            "done": nxt.done, "captured": nxt.info.captured, "collisions": nxt.info.collisions,
            "episode_collisions": nxt.info.episode_collisions, "reward": nxt.reward,
        }
        return nxt, out

    step_keys = jax.random.split(k_act, env.config.max_steps)
    _, traj = jax.lax.scan(body, start, step_keys)
    return start, traj


def rollout_states(env: PursuitEnv, policy: Policy, seed: int = 0, episodes: int = 1) -> list[Episode]:
    """Run `episodes` episodes of `policy` (batched, one compiled scan) and record them.

    Episode k starts from reset key k of the evaluation stream of `seed`, the keys that
    `evaluate.evaluate(env, policy, episodes, seed)` uses, so every policy given the same
    seed plays the same starts and obstacles. Each env is recorded up to its first done;
    the terminal frame is the state before the auto-reset (see `_never_ending_twin`).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    keys = jax.random.split(jax.random.PRNGKey(seed + EVAL_SEED_OFFSET), episodes)
    twin = _never_ending_twin(env)
    start, traj = jax.device_get(jax.jit(functools.partial(_rollout_arrays, env, twin, policy))(keys))
    done = np.asarray(traj["done"])  # [T_max, B]
    # The twin must match the real env wherever the real env did not reset, and never end.
    same = np.abs(traj["pos"] - traj["env_pos"]).max(axis=(2, 3)) <= 1e-5  # [T_max, B]
    if traj["twin_done"].any() or not same[~done].all():
        raise RuntimeError(
            "render: the never-ending copy of the env diverged from env.step; PursuitEnv.step "
            "no longer matches what runs/render.py assumes about its auto-reset")
    colours = body_colours(env)
    out = []
    for b in range(episodes):
        ends = np.flatnonzero(done[:, b])
        if len(ends) == 0:  # cannot happen: every episode ends by T_max
            raise RuntimeError(f"episode {b} did not end within max_steps")
        steps = ends[0] + 1

        def frames(name, first, dtype, b=b, steps=steps):
            return np.concatenate([np.asarray(first)[None], traj[name][:steps, b]]).astype(dtype)

        out.append(Episode(
            index=b,
            pos=frames("pos", start.pos[b], np.float32),
            vel=frames("vel", start.vel[b], np.float32),
            obstacles=np.asarray(start.obstacles[b], np.float32),
            captured=frames("captured", False, bool),
            collisions=frames("collisions", 0, np.int32),
            episode_collisions=frames("episode_collisions", 0, np.int32),
            reward=frames("reward", 0.0, np.float32),
            colours=colours,
            capture_radius=float(env.config.capture_radius),
            max_steps=int(env.config.max_steps),
        ))
    return out


# ---------------------------------------------------------------------- video frames
def _episode_model(env: PursuitEnv, episode: Episode) -> mujoco.MjModel:
    """A copy of the env's MjModel with the obstacle bodies moved to the episode's places
    (mocap bodies start where their body_pos says)."""
    model = copy.copy(env.mj_model)  # MjModel's copy is deep; env.mj_model is untouched
    model.body_pos[env.layout.obstacle_body, :2] = episode.obstacles[:, :2]
    # From straight above, vertical faces (walls' and obstacles' sides) get no diffuse
    # light and render black; more ambient and less diffuse headlight keeps the top
    # faces' brightness and makes the sides grey.
    model.vis.headlight.ambient[:] = _HEADLIGHT_AMBIENT
    model.vis.headlight.diffuse[:] = _HEADLIGHT_DIFFUSE
    return model


def _top_camera(env: PursuitEnv) -> int | mujoco.MjvCamera:
    """The scene's `top` camera, or an equivalent free camera if an edited XML lacks it."""
    if env.layout.camera >= 0:
        return env.layout.camera
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = 0.0
    cam.elevation, cam.azimuth = -90.0, 90.0
    cam.distance = 2.9 * env.layout.arena_half
    return cam


def _add_geom(scene: mujoco.MjvScene) -> mujoco.MjvGeom:
    if scene.ngeom >= scene.maxgeom:
        raise RuntimeError(f"render: the scene is full ({scene.maxgeom} geoms); trails need more")
    geom = scene.geoms[scene.ngeom]
    scene.ngeom += 1
    return geom


def _add_trails(scene: mujoco.MjvScene, episode: Episode, t: int, radius: np.ndarray, width: float) -> None:
    """Draw each body's path up to frame t (capsules) and its start (a flat square)."""
    eye = np.eye(3).ravel()
    for i in range(episode.pos.shape[1]):
        rgb = episode.colours[i, :3]
        rgba = np.append(rgb + _TRAIL_LIGHTEN * (1.0 - rgb), 1.0).astype(np.float32)
        x0, y0 = episode.pos[0, i]
        side = 0.7 * float(radius[i])
        mujoco.mjv_initGeom(_add_geom(scene), mujoco.mjtGeom.mjGEOM_BOX, np.array([side, side, 0.002]),
                            np.array([x0, y0, _TRAIL_Z / 2]), eye, rgba)
        for s in range(1, t + 1):
            a = np.array([*episode.pos[s - 1, i], _TRAIL_Z], np.float64)
            b = np.array([*episode.pos[s, i], _TRAIL_Z], np.float64)
            if np.allclose(a, b):
                continue
            geom = _add_geom(scene)
            mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), eye, rgba)
            mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, width, a, b)


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError):  # Pillow without FreeType: the fixed bitmap font
        return ImageFont.load_default()


def _draw_text(frame: np.ndarray, parts: list[tuple[str, tuple[int, int, int]]], size: int) -> np.ndarray:
    """Text parts (text, rgb) at the top left of frame [H, W, 3] on a translucent dark
    band: on one line when it fits the width (it then stays in the margin outside the
    walls), else one part per line."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(frame).convert("RGBA")
    band = Image.new("RGBA", img.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(band)
    font = _font(size)
    pad = max(1, size // 4)
    sep = "   "
    widths = [draw.textlength(text, font=font) for text, _ in parts]
    line_h = draw.textbbox((0, 0), "Sg0/", font=font)[3]
    one_line = sum(widths) + draw.textlength(sep, font=font) * (len(parts) - 1) + 2 * pad <= img.width
    if one_line:
        xs, ys = [pad], [pad]
        for w in widths[:-1]:
            xs.append(xs[-1] + w + draw.textlength(sep, font=font))
            ys.append(pad)
        box = (0, 0, xs[-1] + widths[-1] + pad, line_h + 2 * pad)
    else:
        xs = [pad] * len(parts)
        ys = [pad + k * (line_h + pad) for k in range(len(parts))]
        box = (0, 0, max(widths) + 2 * pad, ys[-1] + line_h + pad)
    draw.rectangle(box, fill=(0, 0, 0, 150))
    for (text, rgb), x, y in zip(parts, xs, ys, strict=True):
        draw.text((x, y), text, fill=(*rgb, 255), font=font)
    return np.asarray(Image.alpha_composite(img, band).convert("RGB"))


def _overlay_lines(episode: Episode, t: int) -> list[tuple[str, tuple[int, int, int]]]:
    white, green, red, amber = (255, 255, 255), (90, 230, 90), (255, 90, 90), (255, 200, 80)
    if episode.captured[t]:
        status = ("captured", green)
    elif t == episode.length:
        status = ("not captured", amber)
    else:
        status = ("pursuing", white)
    now = int(episode.collisions[t])
    coll = f"collisions {int(episode.episode_collisions[t])}" + (f" (+{now})" if now else "")
    return [(f"step {t}/{episode.max_steps}", white), status, (coll, red if now else white)]


def render_episode(env: PursuitEnv, episode: Episode, width: int = 480, height: int = 480, *,
                   trails: bool = True, overlay: bool = True) -> np.ndarray:
    """Frames uint8 [T + 1, height, width, 3] of an episode from the `top` camera: the
    scene with its obstacles, each body's trail and start square, and a text overlay of
    the step, the capture status and the collision count."""
    choose_gl_backend()
    lay = env.layout
    model = _episode_model(env, episode)
    data = mujoco.MjData(model)
    camera = _top_camera(env)
    cam_z = float(model.cam_pos[lay.camera, 2]) if lay.camera >= 0 else 2.9 * lay.arena_half
    fovy = float(model.cam_fovy[lay.camera]) if lay.camera >= 0 else 45.0
    pixel = 2 * cam_z * np.tan(np.radians(fovy) / 2) / height  # world size of a pixel on the floor
    trail_width = max(0.25 * float(lay.body_radius.min()), 1.0 * pixel)
    frames = np.empty((episode.length + 1, height, width, 3), np.uint8)
    text_size = max(8, round(height / 30))
    with mujoco.Renderer(model, height, width) as renderer:
        for t in range(episode.length + 1):
            data.qpos[lay.qpos_adr] = episode.pos[t]
            data.qvel[lay.qvel_adr] = episode.vel[t]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera)
            if trails:
                _add_trails(renderer.scene, episode, t, lay.body_radius, trail_width)
            frames[t] = renderer.render()
            if overlay:
                frames[t] = _draw_text(frames[t], _overlay_lines(episode, t), text_size)
    return frames


def side_by_side(videos: Mapping[str, np.ndarray], gap: int = 4) -> np.ndarray:
    """Panels [T_k, H, W_k, 3] side by side, each under a header with its name. Shorter
    videos hold their last frame. Returns uint8 [max T_k, H + header, sum W_k + gaps, 3]."""
    from PIL import Image, ImageDraw

    if not videos:
        raise ValueError("side_by_side needs at least one video")
    heights = {name: v.shape[1] for name, v in videos.items()}
    if len(set(heights.values())) != 1:
        raise ValueError(f"side_by_side needs videos of one height, got {heights}")
    height = next(iter(heights.values()))
    n_frames = max(len(v) for v in videos.values())
    header = max(12, round(height / 14))
    font = _font(round(header * 0.7))
    panels = []
    for name, video in videos.items():
        video = np.asarray(video, np.uint8)
        pad = np.repeat(video[-1:], n_frames - len(video), axis=0)
        label = Image.new("RGB", (video.shape[2], header), (255, 255, 255))
        draw = ImageDraw.Draw(label)
        left, top, right, bottom = draw.textbbox((0, 0), name, font=font)
        draw.text(((video.shape[2] - (right - left)) / 2 - left, (header - (bottom - top)) / 2 - top),
                  name, fill=(0, 0, 0), font=font)
        label = np.broadcast_to(np.asarray(label), (n_frames, header, video.shape[2], 3))
        panels.append(np.concatenate([label, np.concatenate([video, pad])], axis=1))
    sep = np.full((n_frames, height + header, gap, 3), 255, np.uint8)
    parts = [p for panel in panels for p in (panel, sep)][:-1]
    return np.ascontiguousarray(np.concatenate(parts, axis=2))


def _check_writable(path: Path, overwrite: bool) -> None:
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True (or --overwrite) to replace it")


def write_video(frames: np.ndarray, path: str | Path, fps: int = 10, *, overwrite: bool = False) -> Path:
    """Write frames uint8 [T, H, W, 3] as an H.264 mp4 with mediapy (needs ffmpeg). An odd
    width or height is padded by one edge pixel (yuv420p needs even sizes)."""
    import mediapy

    path = Path(path)
    _check_writable(path, overwrite)
    if shutil.which("ffmpeg") is None:
        raise RuntimeError("writing mp4 needs ffmpeg on PATH; on Debian/Ubuntu: sudo apt-get install -y ffmpeg")
    frames = np.asarray(frames, np.uint8)
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"frames must be [T, H, W, 3], got shape {frames.shape}")
    pad = ((0, 0), (0, frames.shape[1] % 2), (0, frames.shape[2] % 2), (0, 0))
    frames = np.pad(frames, pad, mode="edge")
    path.parent.mkdir(parents=True, exist_ok=True)
    mediapy.write_video(path, frames, fps=fps)
    return path


# ---------------------------------------------------------------------- figure
def trajectory_figure(episode: Episode, layout: SceneLayout, path: str | Path, *, title: str | None = None,
                      size_in: float = 6.0, dpi: int = 100, overwrite: bool = False) -> Path:
    """A PNG of the episode in the style of the paper's Fig. 5: the arena, obstacles as
    black circles, each body's path in its scene colour, square markers at the starts,
    the final positions (and the capture radius around the evader on success), a legend.
    The image is size_in * dpi pixels square (600 x 600 by default)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Rectangle

    path = Path(path)
    _check_writable(path, overwrite)
    half = layout.arena_half
    fig = Figure(figsize=(size_in, size_in), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.1, 0.17, 0.85, 0.75))
    ax.add_patch(Rectangle((-half, -half), 2 * half, 2 * half, fill=False, lw=2.0, ec="0.35", zorder=1))
    for x, y, r in episode.obstacles:
        ax.add_patch(Circle((x, y), r, color="black", zorder=2))
    handles = []
    for i, name in enumerate(layout.body_names):
        rgba = tuple(episode.colours[i])
        xy = episode.pos[:, i]
        label = f"pursuer {i}" if name != "evader" else "evader"
        (line,) = ax.plot(xy[:, 0], xy[:, 1], color=rgba, lw=2.0, zorder=3, label=label)
        ax.plot(*xy[0], marker="s", ms=9, color=rgba, mec="black", mew=0.8, ls="none", zorder=4)
        ax.add_patch(Circle(xy[-1], float(layout.body_radius[i]), fc=rgba, ec="black", lw=0.8, zorder=5))
        handles.append(line)
    if episode.success:
        ax.add_patch(Circle(episode.pos[-1, -1], episode.capture_radius, fill=False, ls="--", lw=1.0,
                            ec=tuple(episode.colours[-1]), zorder=2))
        handles.append(Line2D([], [], color=tuple(episode.colours[-1]), ls="--", lw=1.0, label="capture radius"))
    handles += [
        Line2D([], [], marker="s", ms=8, color="0.6", mec="black", ls="none", label="start"),
        Line2D([], [], marker="o", ms=8, color="0.6", mec="black", ls="none", label="end"),
        Line2D([], [], marker="o", ms=10, color="black", ls="none", label="obstacle"),
    ]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=4, frameon=False,
              fontsize=9)
    margin = 0.05 * half
    ax.set_xlim(-half - margin, half + margin)
    ax.set_ylim(-half - margin, half + margin)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y", labelpad=-2)
    outcome = f"captured in {episode.length} steps" if episode.success else f"not captured in {episode.length} steps"
    ax.set_title(f"{title + ': ' if title else ''}episode {episode.index}, {outcome}", fontsize=11)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, format="png")
    return path


# ---------------------------------------------------------------------- command
def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_")


def render_command(env: PursuitEnv, policies: Mapping[str, Policy], episodes: int = 1, seed: int = 0,
                   out_dir: str | Path = "outputs/render", *, width: int = 480, height: int = 480,
                   fps: int = 10, overwrite: bool = False,
                   sources: Mapping[str, dict] | None = None) -> dict[str, Path]:
    """For each policy and episode k write `<name>_ep<k>.mp4` and `<name>_ep<k>.png`
    (name lower-cased, runs of other characters as `_`: "BCTD+MAPPO" -> bctd_mappo);
    with several policies also `comparison_ep<k>.mp4`, the policies side by side on the
    same episode. `render.json` records the settings, each episode's outcome and, from
    `sources`, where each policy came from (a run's directory and checkpoint step). Every
    target is checked before anything is written: an existing file raises
    FileExistsError unless overwrite. Returns {file name: path}."""
    if not policies:
        raise ValueError("render_command needs at least one policy")
    slugs = {name: _slug(name) for name in policies}
    bad = [n for n, s in slugs.items() if not s or s == "comparison"]
    if bad or len(set(slugs.values())) != len(slugs):
        raise ValueError(f"policy names must give distinct file names (not 'comparison'): {slugs}")
    out_dir = Path(out_dir)
    names = [f"{slugs[p]}_ep{k}.{ext}" for k in range(episodes) for p in policies for ext in ("mp4", "png")]
    if len(policies) > 1:
        names += [f"comparison_ep{k}.mp4" for k in range(episodes)]
    names.append("render.json")
    for name in names:
        _check_writable(out_dir / name, overwrite)
    out_dir.mkdir(parents=True, exist_ok=True)

    rollouts = {name: rollout_states(env, policy, seed, episodes) for name, policy in policies.items()}
    written: dict[str, Path] = {}
    for k in range(episodes):
        videos = {}
        for name, eps in rollouts.items():
            stem = f"{slugs[name]}_ep{k}"
            videos[name] = render_episode(env, eps[k], width, height)
            written[f"{stem}.mp4"] = write_video(videos[name], out_dir / f"{stem}.mp4", fps, overwrite=overwrite)
            written[f"{stem}.png"] = trajectory_figure(eps[k], env.layout, out_dir / f"{stem}.png", title=name,
                                                       overwrite=overwrite)
        if len(videos) > 1:
            name = f"comparison_ep{k}.mp4"
            written[name] = write_video(side_by_side(videos), out_dir / name, fps, overwrite=overwrite)
    summary = {
        "seed": seed, "episodes": episodes, "width": width, "height": height, "fps": fps,
        "gl_backend": choose_gl_backend(), "env": env.config.to_dict(),
        "outcomes": {name: [{"episode": e.index, "success": e.success, "length": e.length,
                             "reward": e.episode_return, "collisions": int(e.episode_collisions[-1])}
                            for e in eps] for name, eps in rollouts.items()},
        "sources": dict(sources or {}),
    }
    path = out_dir / "render.json"
    path.write_text(to_json(summary, indent=2))
    written["render.json"] = path
    return written
