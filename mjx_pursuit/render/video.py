"""Video frames of recorded episodes, drawn by C MuJoCo's offscreen renderer from the
scene's `top` camera with each body's trail and a text overlay; side-by-side comparisons;
mp4 files.
"""

from __future__ import annotations

import copy
import errno
import os
import shutil
from collections.abc import Mapping
from pathlib import Path

import mujoco
import numpy as np

from mjx_pursuit.env.pursuit import PursuitEnv
from mjx_pursuit.render.gl import choose_gl_backend
from mjx_pursuit.render.record import Episode

_TRAIL_Z = 0.01  # trails and start markers lie just above the floor, under the bodies
_TRAIL_LIGHTEN = 0.35  # trails are the body colour blended this far towards white
_HEADLIGHT_AMBIENT, _HEADLIGHT_DIFFUSE = 0.35, 0.15  # MuJoCo's defaults are 0.1, 0.4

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


def top_height(env: PursuitEnv) -> float:
    """The height of the scene's `top` camera, or the builder's (2.9 arena half-sides) where
    an edited XML lacks it."""
    lay = env.layout
    return float(env.mj_model.cam_pos[lay.camera, 2]) if lay.camera >= 0 else 2.9 * lay.arena_half


def look_down(cam: mujoco.MjvCamera, distance: float) -> mujoco.MjvCamera:
    """Make `cam` a free camera looking straight down at the arena's centre from `distance`,
    image up = +y, as the `top` camera sees it."""
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = 0.0
    cam.elevation, cam.azimuth = -90.0, 90.0
    cam.distance = distance
    return cam


def _top_camera(env: PursuitEnv) -> int | mujoco.MjvCamera:
    """The scene's `top` camera, or an equivalent free camera if an edited XML lacks it."""
    if env.layout.camera >= 0:
        return env.layout.camera
    return look_down(mujoco.MjvCamera(), top_height(env))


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
                   trails: bool = True, overlay: bool = True, shadows: bool = False) -> np.ndarray:
    """Frames uint8 [T + 1, height, width, 3] of an episode from the `top` camera: the
    scene with its obstacles, each body's trail and start square, and a text overlay of
    the step, the capture status and the collision count. Shadows are off by default: the
    light is overhead, so they hide under the bodies, and they are most of a software
    renderer's time per frame (scripts/bench_render.py)."""
    choose_gl_backend()
    lay = env.layout
    model = _episode_model(env, episode)
    data = mujoco.MjData(model)
    camera = _top_camera(env)
    cam_z = top_height(env)
    fovy = float(model.cam_fovy[lay.camera]) if lay.camera >= 0 else 45.0
    pixel = 2 * cam_z * np.tan(np.radians(fovy) / 2) / height  # world size of a pixel on the floor
    trail_width = max(0.25 * float(lay.body_radius.min()), 1.0 * pixel)
    frames = np.empty((episode.length + 1, height, width, 3), np.uint8)
    text_size = max(8, round(height / 30))
    with mujoco.Renderer(model, height, width) as renderer:
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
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


def check_writable(path: Path, overwrite: bool) -> None:
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True (or --overwrite) to replace it")


def write_video(frames: np.ndarray, path: str | Path, fps: int = 10, *, overwrite: bool = False) -> Path:
    """Write frames uint8 [T, H, W, 3] as an H.264 mp4 with mediapy (needs ffmpeg). An odd
    width or height is padded by one edge pixel (yuv420p needs even sizes)."""
    import mediapy

    path = Path(path)
    check_writable(path, overwrite)
    if shutil.which("ffmpeg") is None:
        raise RuntimeError("writing mp4 needs ffmpeg on PATH; on Debian/Ubuntu: sudo apt-get install -y ffmpeg")
    frames = np.asarray(frames, np.uint8)
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"frames must be [T, H, W, 3], got shape {frames.shape}")
    pad = ((0, 0), (0, frames.shape[1] % 2), (0, frames.shape[2] % 2), (0, 0))
    frames = np.pad(frames, pad, mode="edge")
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        mediapy.write_video(path, frames, fps=fps)
    except (OSError, RuntimeError) as e:  # ffmpeg's failure (a full disk, say) is its stderr in a RuntimeError
        path.unlink(missing_ok=True)  # no partial video is left
        code = next((c for c in _WRITE_ERRORS if os.strerror(c) in str(e)), getattr(e, "errno", None))
        if code is None:
            raise
        raise OSError(code, os.strerror(code), str(path)) from e
    return path


_WRITE_ERRORS = (errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EDQUOT, errno.EFBIG, errno.EIO)
"""The OS errors ffmpeg may report, by their words, when it cannot write a video."""
