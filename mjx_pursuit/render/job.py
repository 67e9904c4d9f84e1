"""`render_command`: record, draw and write every file of `mjx-pursuit render` for several
policies on the same episodes.
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Mapping
from pathlib import Path

from mjx_pursuit.env.pursuit import PursuitEnv
from mjx_pursuit.render.figures import trajectory_figure
from mjx_pursuit.render.gl import choose_gl_backend
from mjx_pursuit.render.record import rollout_states
from mjx_pursuit.render.video import check_writable, render_episode, side_by_side, write_video
from mjx_pursuit.runs.evaluate import Policy
from mjx_pursuit.runs.records import to_json
from mjx_pursuit.runs.resources import check_render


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
    FileExistsError unless overwrite, and more episodes or frames than this machine can hold
    ResourceError (`resources.check_render`). A write that fails (a full disk) removes the
    files this call wrote, so the same command can run again. Returns {file name: path}."""
    if not policies:
        raise ValueError("render_command needs at least one policy")
    check_render(env, episodes, len(policies), width, height)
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
        check_writable(out_dir / name, overwrite)
    before = {name for name in names if (out_dir / name).exists()}  # kept if a write fails
    created = not out_dir.exists()
    try:
        return _render(env, policies, episodes, seed, out_dir, width, height, fps, overwrite, sources, slugs)
    except Exception:
        for name in names:
            if name not in before:
                (out_dir / name).unlink(missing_ok=True)
        if created:
            shutil.rmtree(out_dir, ignore_errors=True)
        raise


def _render(env, policies, episodes, seed, out_dir, width, height, fps, overwrite, sources, slugs) -> dict[str, Path]:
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
