"""The live viewer: MuJoCo's interactive window (`mujoco.viewer.launch_passive`) playing a
policy in real time, one env at a time, starting the next episode when one ends.

The JAX env steps the episode (one compiled step of a batch of one) and the viewer shows
each state through a host `MjData` of the scene's own model: the pursuers' and the
evader's joints, and the obstacles' mocap bodies moved to the episode's places. Episode k
of a seed starts where episode k of `eval` and `render` with that seed starts.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the CLI imports ViewerError before it knows a viewer is wanted
    import mujoco

    from mjx_pursuit.env.pursuit import EnvState, PursuitEnv
    from mjx_pursuit.runs.evaluate import Policy

HOLD_S = 1.0  # how long an episode's last state stays on screen before the next begins


class ViewerError(RuntimeError):
    """The viewer cannot open a window here."""


def display_problem() -> str | None:
    """Why no window can open on this machine, or None where one may."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return ("no display to open a window on (DISPLAY is not set): run it on a desktop or under Xvfb, "
                "or write videos with `mjx-pursuit render`")
    return None


def episode_program(env: PursuitEnv, policy: Policy) -> tuple[Callable, Callable]:
    """(reset, step), compiled for a batch of one: reset(key) -> states [1];
    step(states, key) -> the states after one control step, without auto-reset."""
    import jax

    reset = jax.jit(lambda key: jax.vmap(env.reset)(key[None]))
    step = jax.jit(lambda states, key: jax.vmap(env.step)(states, policy(states, key)))
    return reset, step


def show_state(env: PursuitEnv, model: mujoco.MjModel, data: mujoco.MjData, state: EnvState) -> None:
    """Write env state [1] into `data`: body positions and velocities, obstacle places."""
    import jax
    import mujoco
    import numpy as np

    lay = env.layout
    host = jax.device_get((state.pos[0], state.vel[0], state.obstacles[0]))
    pos, vel, obstacles = (np.asarray(x, np.float64) for x in host)
    data.qpos[lay.qpos_adr] = pos
    data.qvel[lay.qvel_adr] = vel
    data.mocap_pos[lay.obstacle_mocap, :2] = obstacles[:, :2]
    mujoco.mj_forward(model, data)


def _status(k: int, state: EnvState, max_steps: int) -> str:
    t, captured = int(state.t[0]), bool(state.info.captured[0])
    outcome = "captured" if captured else ("not captured" if bool(state.done[0]) else "pursuing")
    return f"episode {k}   step {t}/{max_steps}   {outcome}   collisions {int(state.episode_collisions[0])}"


def view(env: PursuitEnv, policy: Policy, seed: int = 0, seconds: float | None = None,
         speed: float = 1.0, log: Callable[[str], None] = print) -> dict:
    """Play `policy` in MuJoCo's viewer until its window is closed (or for `seconds`),
    at `speed` times real time (one control step per control_dt / speed seconds).
    Returns the episodes finished and captured, and the steps played."""
    if problem := display_problem():
        raise ViewerError(problem)
    if speed <= 0 or (seconds is not None and seconds <= 0):
        raise ValueError(f"speed and seconds must be positive, got speed={speed}, seconds={seconds}")
    import jax
    import mujoco
    import mujoco.viewer

    from mjx_pursuit.render.video import look_down, top_height
    from mjx_pursuit.runs.evaluate import evaluation_keys

    reset, step = episode_program(env, policy)
    model = env.mj_model
    data = mujoco.MjData(model)
    k, finished, captured, steps = 0, 0, 0, 0
    state = reset(evaluation_keys(seed, 1)[0])
    step(state, jax.random.PRNGKey(0))  # compiled before the window opens
    act_key = jax.random.PRNGKey(seed)
    show_state(env, model, data, state)
    period = env.config.control_dt / speed
    before = set(threading.enumerate())
    try:
        handle = mujoco.viewer.launch_passive(model, data, show_left_ui=False, show_right_ui=False)
    except Exception as err:  # GLFW or GL could not make a window
        raise ViewerError(f"could not open the viewer window ({' '.join(str(err).split())})") from err
    window_threads = [t for t in threading.enumerate() if t not in before]  # the viewer's own threads
    log(f"viewer: {env.layout.path}, {period:.3g} s per step; close the window or press Ctrl-C to stop")
    start = time.perf_counter()
    tick = start
    try:
        look_down(handle.cam, 1.1 * top_height(env))  # the top camera's view, a margin round the walls
        while handle.is_running() and (seconds is None or time.perf_counter() - start < seconds):
            with handle.lock():
                show_state(env, model, data, state)
            handle.set_texts((None, None, _status(k, state, env.config.max_steps), None))  # takes the lock itself
            handle.sync()
            done = bool(state.done[0])
            tick += period + (HOLD_S / speed if done else 0.0)
            if done:
                finished += 1
                captured += bool(state.info.captured[0])
                k += 1
                state = reset(evaluation_keys(seed, k + 1)[k])
            else:
                act_key, k_step = jax.random.split(act_key)
                state = step(state, k_step)
                steps += 1
            time.sleep(max(0.0, tick - time.perf_counter()))
    except KeyboardInterrupt:
        pass
    finally:
        stopped = time.perf_counter()
        handle.close()
        # is_running() is False as soon as the exit is asked for, while the window thread may still
        # be drawing: wait for it to destroy its window, or glfw.terminate at exit pulls the window
        # from under its last buffer swap, and the X error's handler exits a process already
        # exiting, which can hang it.
        for thread in window_threads:
            thread.join(timeout=60.0)
    seconds_played = round(stopped - start, 1)
    return {"episodes": finished, "captured": captured, "steps": steps, "seconds": seconds_played}
