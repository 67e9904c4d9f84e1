"""Offscreen OpenGL for MuJoCo's renderer: EGL (a GPU, or Mesa's llvmpipe software driver
on a CPU) or OSMesa. `choose_gl_backend` picks one when MUJOCO_GL is unset, probing each in
a subprocess; the system libraries they need are `SYSTEM_PACKAGES`. Nothing here creates
a GL context at import.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys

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
