"""The paper's Fig. 5-style trajectory figure of a recorded episode (matplotlib)."""

from __future__ import annotations

from pathlib import Path

from mjx_pursuit.render.record import Episode
from mjx_pursuit.render.video import check_writable
from mjx_pursuit.scene.layout import SceneLayout

LEGEND_BODIES = 8
"""Scenes with more bodies get one legend entry per kind: a swarm's would not fit."""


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
    check_writable(path, overwrite)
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
        label = f"pursuer {i}" if name.startswith("pursuer") else name.replace("evader", "evader ").strip()
        (line,) = ax.plot(xy[:, 0], xy[:, 1], color=rgba, lw=2.0, zorder=3, label=label)
        ax.plot(*xy[0], marker="s", ms=9, color=rgba, mec="black", mew=0.8, ls="none", zorder=4)
        ax.add_patch(Circle(xy[-1], float(layout.body_radius[i]), fc=rgba, ec="black", lw=0.8, zorder=5))
        handles.append(line)
    n_bodies, n = len(layout.body_names), layout.n_pursuers
    if n_bodies > LEGEND_BODIES:  # a swarm: one entry per kind, not one per body
        handles = [Line2D([], [], color=tuple(episode.colours[0]), lw=2.0, label=f"{n} pursuers"),
                   Line2D([], [], color=tuple(episode.colours[n]), lw=2.0,
                          label=f"{n_bodies - n} evader{'s' if n_bodies - n > 1 else ''}")]
    if episode.success:
        for i in range(layout.n_pursuers, len(layout.body_names)):
            ax.add_patch(Circle(episode.pos[-1, i], episode.capture_radius, fill=False, ls="--", lw=1.0,
                                ec=tuple(episode.colours[i]), zorder=2))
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
