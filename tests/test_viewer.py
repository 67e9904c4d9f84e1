"""The live viewer: without a display it says so in one line; under Xvfb it opens MuJoCo's
window, plays the policy (the bodies appear and move) and closes cleanly."""

import contextlib
import json
import os
import shutil
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest


def _cli(*args, env=None, **kw):
    return subprocess.Popen([sys.executable, "-m", "mjx_pursuit.cli", "view", *args], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


def test_view_without_a_display_is_one_line():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    out, err = _cli("--method", "apf", env=env).communicate(timeout=120)
    assert err.strip().count("\n") == 0 and "no display" in err and "mjx-pursuit render" in err, err
    assert out == ""


class _SlowWindow:
    """A stand-in for the viewer's handle whose window thread, like MuJoCo's, is still
    drawing for a moment after the exit is asked for, while is_running() is already False."""

    def __init__(self, model, data, **kw):
        import mujoco

        self.cam, self.exit_asked = mujoco.MjvCamera(), threading.Event()
        self.thread = threading.Thread(target=lambda: (self.exit_asked.wait(), time.sleep(0.5)), daemon=True)
        self.thread.start()

    def is_running(self):
        return not self.exit_asked.is_set()

    def close(self):
        self.exit_asked.set()

    def lock(self):
        return contextlib.nullcontext()

    def set_texts(self, texts):
        pass

    def sync(self):
        pass


def test_view_returns_only_once_the_window_thread_has_ended(pass_env, monkeypatch):
    """Returning earlier lets the process exit under the window thread (glfw.terminate while
    it swaps buffers: an X error that hangs the exit)."""
    import mujoco.viewer

    from mjx_pursuit.render.viewer import view
    from mjx_pursuit.runs.evaluate import random_policy

    windows = []
    monkeypatch.setattr(mujoco.viewer, "launch_passive", lambda *a, **kw: windows.append(_SlowWindow(*a, **kw))
                        or windows[-1])
    monkeypatch.setenv("DISPLAY", ":0")
    played = view(pass_env, random_policy(pass_env), seconds=0.3, log=lambda line: None)
    assert played["steps"] >= 1 and len(windows) == 1
    assert not windows[0].thread.is_alive()


def _screen(fbdir) -> np.ndarray:
    """The Xvfb screen [H, W, 3] (RGB) from its -fbdir XWD file."""
    raw = (fbdir / "Xvfb_screen0").read_bytes()
    header = struct.unpack(">25I", raw[:100])
    size, width, height, bits, line, colours = header[0], header[4], header[5], header[11], header[12], header[19]
    assert bits == 32, bits
    px = np.frombuffer(raw, np.uint8, count=line * height, offset=size + 12 * colours).reshape(height, line)
    return px[:, :width * 4].reshape(height, width, 4)[..., [2, 1, 0]]


def _coloured(screen: np.ndarray) -> np.ndarray:
    """Pixels of a saturated colour: the bodies (the floor, walls and obstacles are grey)."""
    s = screen.astype(np.int16)
    return (s.max(axis=-1) - s.min(axis=-1)) > 80


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("Xvfb") is None, reason="needs Xvfb (scripts/test.sh installs it)")
def test_viewer_opens_plays_and_closes_under_xvfb(tmp_path):
    r, w = os.pipe()
    xvfb = subprocess.Popen(["Xvfb", "-displayfd", str(w), "-screen", "0", "800x600x24", "-fbdir", str(tmp_path),
                             "-nolisten", "tcp"], pass_fds=(w,), stderr=subprocess.DEVNULL)
    os.close(w)
    try:
        display = os.read(r, 16).decode().strip()
        assert display, "Xvfb gave no display number"
        env = os.environ | {"DISPLAY": f":{display}"}
        from mjx_pursuit.scene.builder import write_scene

        scene = write_scene(tmp_path / "two.xml", 2, 1)  # compiles quicker than the default scene
        proc = _cli("--method", "apf", "--scene", str(scene), "--seconds", "4", env=env)
        deadline = time.monotonic() + 240
        said = []  # "viewer: ..." is said once everything is compiled and the window is open
        while not (said and said[-1].startswith("viewer:")) and (line := proc.stderr.readline()):
            said.append(line)  # (JAX may warn first, e.g. on loading from its compilation cache)
        assert said and said[-1].startswith("viewer:"), "".join(said) + proc.stderr.read()
        first = _screen(tmp_path)
        while _coloured(first).sum() < 200 and proc.poll() is None:  # the first frames take a moment
            time.sleep(0.2)
            first = _screen(tmp_path)
        time.sleep(1.0)
        second = _screen(tmp_path)
        out, err = proc.communicate(timeout=max(1.0, deadline - time.monotonic()))
        assert proc.returncode == 0, err
        played = json.loads(out)
        assert played["steps"] >= 20, played  # about 40 at 10 steps a second
        for shot in (first, second):
            assert _coloured(shot).sum() > 200  # the pursuers and the evader are drawn
        assert (_coloured(first) != _coloured(second)).sum() > 20  # and they moved
    finally:
        xvfb.terminate()
        xvfb.wait(timeout=10)
        os.close(r)
