"""Training curves of a run directory: evaluation success, reward and episode length
against env steps and wall-clock, the MAPPO losses, and the BC/BCTD pretraining curves
(the paper's Fig. 2)."""

from __future__ import annotations

from pathlib import Path

from mjx_pursuit.runs.records import read_jsonl


def plot_curves(run_dir: str | Path, path: str | Path | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    rows, pre = read_jsonl(run_dir / "metrics.jsonl"), read_jsonl(run_dir / "pretrain.jsonl")
    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    steps = [r["env_steps"] for r in rows]
    wall = [r["wall_s"] for r in rows]
    ax = axes[0, 0]
    ax.plot(steps, [r["success_rate"] for r in rows], marker=".")
    ax.axhline(0.95, ls="--", c="grey", lw=0.8)
    ax.set(xlabel="env steps", ylabel="eval success rate", ylim=(-0.02, 1.02), title="success")
    ax = axes[0, 1]
    ax.plot(wall, [r["success_rate"] for r in rows], marker=".")
    ax.axhline(0.95, ls="--", c="grey", lw=0.8)
    ax.set(xlabel="wall-clock (s)", ylabel="eval success rate", ylim=(-0.02, 1.02), title="success vs time")
    ax = axes[0, 2]
    ax.plot(steps, [r["reward"] for r in rows], label="eval reward")
    ax2 = ax.twinx()
    ax2.plot(steps, [r["episode_length"] for r in rows], c="tab:orange", label="episode length")
    ax.set(xlabel="env steps", ylabel="episode reward", title="reward and length")
    ax2.set_ylabel("episode length")
    ax = axes[1, 0]
    for key in ("policy_loss", "value_loss", "entropy"):
        pts = [(r["env_steps"], r[key]) for r in rows if key in r]
        if pts:
            ax.plot(*zip(*pts, strict=True), label=key)
    ax.set(xlabel="env steps", title="MAPPO losses")
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    ax = axes[1, 1]
    if pre:
        sweeps = [r["sweep"] for r in pre]
        ax.plot(sweeps, [r["bc_loss"] for r in pre], label="BC cross-entropy")
        if any(r["value_loss"] for r in pre):
            ax.plot(sweeps, [r["value_loss"] for r in pre], label="TD value MSE")
        ax.set(xlabel="pretraining sweep", title="BC / BCTD losses (Fig. 2)")
        ax.legend()
    else:
        ax.set_axis_off()
    ax = axes[1, 2]
    if pre:
        ax.plot(sweeps, [r["heldout_accuracy"] for r in pre], label="held-out")
        ax.plot(sweeps, [r["bc_accuracy"] for r in pre], label="train")
        ax.set(xlabel="pretraining sweep", ylabel="accuracy vs APF", ylim=(0, 1), title="BC accuracy")
        ax.legend()
    else:
        ax.set_axis_off()
    fig.suptitle(run_dir.name)
    fig.tight_layout()
    path = Path(path) if path is not None else run_dir / "curves.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
