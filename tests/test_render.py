"""Rendering: the recorded rollout (evaluation's starts and outcomes, terminal frames
before the auto-reset), frames that show every body where the top camera must see it, the
trajectory figure, the comparison video and the file writing of `render_command`."""

import jax
import numpy as np
import pytest

from mjx_pursuit.env.config import EnvConfig
from mjx_pursuit.env.pursuit import PursuitEnv
from mjx_pursuit.env.rules import surrounded
from mjx_pursuit.render import figures, gl, job, record, video
from mjx_pursuit.runs.evaluate import EVAL_SEED_OFFSET, apf_policy, episode_stats
from mjx_pursuit.scene.builder import BODY_HEIGHT

MAX_STEPS = 34  # APF captures evaluation episode 4 of seed 0 in 33 steps; episodes 0-3 time out
EPISODES = 5
SIZE = 128
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def small_env():
    return PursuitEnv(EnvConfig(max_steps=MAX_STEPS), check_placement=False)


@pytest.fixture(scope="module")
def episodes(small_env):
    return record.rollout_states(small_env, apf_policy(small_env), seed=0, episodes=EPISODES)


@pytest.fixture(scope="module")
def frames(small_env, episodes):
    return video.render_episode(small_env, episodes[0], SIZE, SIZE)


def _pixel(env, xy, size):
    """Where the top camera (straight down, image up = +y) sees world point (x, y) at
    the bodies' height: (column, row) in pixels, and pixels per world unit there."""
    model, cam = env.mj_model, env.layout.camera
    np.testing.assert_allclose(model.cam_quat[cam], [1, 0, 0, 0])  # the formula assumes it
    depth = model.cam_pos[cam, 2] - BODY_HEIGHT
    scale = (size / 2) / np.tan(np.radians(model.cam_fovy[cam]) / 2) / depth
    x, y = np.asarray(xy) - model.cam_pos[cam, :2]
    return size / 2 + scale * x, size / 2 - scale * y, scale


def _colour_distance(frame, u, v, radius, rgb):
    """Smallest RGB distance to rgb [0, 1] among the pixels within radius of (u, v)."""
    rows, cols = np.mgrid[0:frame.shape[0], 0:frame.shape[1]]
    disc = (cols + 0.5 - u) ** 2 + (rows + 0.5 - v) ** 2 <= radius**2
    return np.linalg.norm(frame[disc].astype(float) - 255 * rgb, axis=1).min()


def test_rollout_records_each_episode_up_to_its_pre_reset_terminal_state(small_env, episodes):
    env = small_env
    keys = jax.random.split(jax.random.PRNGKey(EVAL_SEED_OFFSET), EPISODES)  # evaluation's keys
    starts = env.batch_reset(keys)
    stats = jax.device_get(jax.jit(lambda k: episode_stats(env, apf_policy(env), k))(keys))
    step_cap = np.asarray(env.max_speed) * env.dt + 1e-5
    assert any(e.success for e in episodes) and not all(e.success for e in episodes)
    for k, e in enumerate(episodes):
        n_frames = e.length + 1
        assert e.pos.shape == (n_frames, env.n_agents + 1, 2) and e.obstacles.shape == (env.n_obstacles, 3)
        # The outcome evaluation reports for the same keys, from the same start.
        assert (e.success, e.length) == (bool(stats["success"][k]), int(stats["length"][k]))
        assert int(e.episode_collisions[-1]) == int(stats["collisions"][k])
        np.testing.assert_allclose(e.episode_return, stats["reward"][k], rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(e.pos[0], starts.pos[k])
        np.testing.assert_allclose(e.obstacles, starts.obstacles[k])
        np.testing.assert_array_equal(np.cumsum(e.collisions), e.episode_collisions)
        # No jump to a fresh episode anywhere, the terminal frame included.
        jumps = np.linalg.norm(np.diff(e.pos, axis=0), axis=-1) > step_cap  # [T, N + 1]
        assert not jumps.any(), f"episode {k} jumps at steps {np.flatnonzero(jumps.any(axis=1)) + 1}"
        surround = jax.vmap(surrounded, in_axes=(0, 0, None, None, None))
        frames_surrounded = surround(e.pos[1:, -1], e.pos[1:, :-1], e.obstacles, env.half, env.config.capture_radius)
        np.testing.assert_array_equal(e.captured[1:], np.asarray(frames_surrounded))
        assert not e.captured[:-1].any() and (e.success or e.length == MAX_STEPS)


def test_frames_show_every_body_where_the_camera_sees_it(small_env, episodes, frames):
    e = episodes[0]
    assert frames.shape == (e.length + 1, SIZE, SIZE, 3) and frames.dtype == np.uint8
    below_text = frames[:, SIZE // 3:].astype(int)
    assert np.all(np.abs(np.diff(below_text, axis=0)).sum(axis=(1, 2, 3)) > 0), "a frame repeats"
    assert frames.mean() > 60, "frames are (nearly) black"
    r = small_env.layout.body_radius
    checked = 0
    for t in range(e.length + 1):
        for i in range(small_env.n_agents + 1):
            # Bodies now touch one another and the obstacles, which stand taller than them:
            # at this resolution a neighbour bleeds into a small disc, or the camera's
            # perspective hides its edge. Check each body where it stands clear.
            others = np.linalg.norm(e.pos[t] - e.pos[t, i], axis=1) - r - r[i]
            others[i] = np.inf
            walls = small_env.half - np.abs(e.pos[t, i]) - r[i]
            surface = np.linalg.norm(e.obstacles[:, :2] - e.pos[t, i], axis=1) - e.obstacles[:, 2] - r[i]
            if min(others.min(), surface.min(), walls.min()) < 0.04:
                continue
            u, v, scale = _pixel(small_env, e.pos[t, i], SIZE)
            if v < SIZE // 3 + 3:  # under the text overlay's rows
                continue
            checked += 1
            radius = max(1.5, small_env.layout.body_radius[i] * scale)
            here = _colour_distance(frames[t], u, v, radius, e.colours[i, :3])
            assert here < 25, f"body {i} not seen at frame {t} (colour distance {here:.0f})"
    assert checked > (e.length + 1) * (small_env.n_agents + 1) // 4  # most frames of most bodies
    # ... and not where it was at the start, once it has moved away (only its lighter
    # trail lies there).
    for i in range(small_env.n_agents + 1):
        if np.linalg.norm(e.pos[-1, i] - e.pos[0, i]) > 4 * small_env.layout.body_radius[i]:
            u, v, scale = _pixel(small_env, e.pos[0, i], SIZE)
            radius = max(1.5, small_env.layout.body_radius[i] * scale)
            assert _colour_distance(frames[-1], u, v, radius, e.colours[i, :3]) > 40


def test_trajectory_figure_is_a_png_of_the_set_size(small_env, episodes, tmp_path):
    from PIL import Image

    path = figures.trajectory_figure(episodes[0], small_env.layout, tmp_path / "traj.png", title="APF")
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    img = np.asarray(Image.open(path).convert("RGB"))
    assert img.shape == (600, 600, 3)
    for rgb in episodes[0].colours[:, :3]:  # every body's path is drawn in its colour
        assert (np.linalg.norm(img - 255 * rgb, axis=-1) < 20).sum() > 100
    with pytest.raises(FileExistsError, match="traj.png"):
        figures.trajectory_figure(episodes[0], small_env.layout, path)


def test_side_by_side_labels_and_pads_panels():
    a = np.full((5, 32, 40, 3), 10, np.uint8)
    b = np.full((3, 32, 24, 3), 200, np.uint8)
    out = video.side_by_side({"APF": a, "BCTD+MAPPO": b}, gap=4)
    header = out.shape[1] - 32
    assert out.shape == (5, 32 + header, 40 + 4 + 24, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out[:, header:, :40], a)
    np.testing.assert_array_equal(out[3:, header:, 44:], np.broadcast_to(b[-1], (2, 32, 24, 3)))
    assert (out[0, :header] < 128).any(), "no label text in the header"


def test_render_command_writes_videos_figures_and_refuses_to_overwrite(small_env, episodes, tmp_path,
                                                                        monkeypatch):
    import mediapy

    # The rollout is tested above; reuse it instead of compiling one per policy.
    monkeypatch.setattr(job, "rollout_states", lambda env, policy, seed, n: episodes[:n])
    policies = {"APF": None, "BCTD+MAPPO": None}
    paths = job.render_command(small_env, policies, episodes=1, out_dir=tmp_path, width=64, height=48)
    assert sorted(paths) == ["apf_ep0.mp4", "apf_ep0.png", "bctd_mappo_ep0.mp4", "bctd_mappo_ep0.png",
                             "comparison_ep0.mp4", "render.json"]
    assert all(p.is_file() and p.parent == tmp_path for p in paths.values())
    video = mediapy.read_video(paths["apf_ep0.mp4"])
    assert video.shape == (episodes[0].length + 1, 48, 64, 3)
    assert mediapy.read_video(paths["comparison_ep0.mp4"]).shape[2] >= 128
    with pytest.raises(FileExistsError, match="apf_ep0"):
        job.render_command(small_env, policies, episodes=1, out_dir=tmp_path, width=64, height=48)
    assert job.render_command(small_env, policies, episodes=1, out_dir=tmp_path, width=64, height=48,
                                 overwrite=True).keys() == paths.keys()


def test_gl_backend_is_chosen_and_kept():
    backend = gl.choose_gl_backend()
    assert backend == gl.choose_gl_backend()
    import os

    assert os.environ["MUJOCO_GL"] == backend
