"""Where does pretraining from APF help? MAPPO against BCTD + MAPPO as obstacles get denser.

For each obstacle count, a builder scene with that many obstacles (the default scene's
radii, cycled) and otherwise the frozen task; on it MAPPO and BCTD + MAPPO are two arms of
one `runs.study.run_study`, each training its seeds vmapped in one program into
OUT/m<count>_<method>/. Per count it reports both arms' study results (success at the
budget; total env steps to each success threshold, the demonstrations' included; IQM over
seeds with 95 % intervals) and BCTD's speed-up: MAPPO's IQM env steps to the threshold over
BCTD + MAPPO's.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mjx_pursuit.runs.config import TrainConfig
from mjx_pursuit.runs.records import THRESHOLDS

METHODS = ("mappo", "bctd_mappo")
"""The arms at each count: without and with pretraining from the APF expert."""
LABELS = {"mappo": "MAPPO", "bctd_mappo": "BCTD + MAPPO"}


def default_counts() -> list[int]:
    """Half the default scene's obstacle count (at least 1), the count, and double."""
    from mjx_pursuit.env.pursuit import PursuitEnv

    m = PursuitEnv(check_placement=False).n_obstacles
    return [max(1, m // 2), m, 2 * m]


def arm_name(count: int, method: str) -> str:
    return f"m{count}_{method}"


def density_arms(base: TrainConfig, counts: Sequence[int], scenes: str | Path,
                 network: str = "mlp") -> dict[str, TrainConfig]:
    """The study's arms, `arm_name(count, method)` for each count and METHODS: `base` for
    that method and `network` on a builder scene of `count` obstacles written (over any
    old one) into `scenes`."""
    from mjx_pursuit.scene.builder import write_scene

    arms = {}
    for m in counts:
        scene = write_scene(Path(scenes) / f"scene_m{m}.xml", n_obstacles=m, overwrite=True).resolve()
        for method in METHODS:
            cfg = base.with_method(method).with_network(network)
            arms[arm_name(m, method)] = cfg.replace(env=cfg.env.replace(scene=str(scene)))
    return arms


def speedup(row: dict, threshold: float) -> tuple[float | None, bool]:
    """(MAPPO's IQM env steps to `threshold` over BCTD + MAPPO's, whether that is a lower
    bound). None when a BCTD + MAPPO seed never reached it; a lower bound when only MAPPO
    seeds missed (they count at the budget)."""
    seeds = len(row["mappo"]["seeds"])
    mappo, bctd = (row[k][f"steps_to_{threshold}_iqm"][0] for k in METHODS)
    if row["bctd_mappo"][f"reached_{threshold}"] < seeds or not bctd:
        return None, False
    return float(mappo / bctd), row["mappo"][f"reached_{threshold}"] < seeds


def run_density(base: TrainConfig, counts: Sequence[int], out: str | Path, *, seeds: int = 3, seed: int = 0,
                network: str = "mlp", threshold: float = THRESHOLDS[-1], progress: bool = True) -> dict:
    """Train every arm (`density_arms`) through `run_study` into `out` (its study.json,
    study.md and curves.png; arms already done are read), then write and return
    OUT/density.json, the rows per count, and plot OUT/density.png."""
    from mjx_pursuit.runs.study import run_study

    out = Path(out)
    arms = density_arms(base, counts, out, network)
    doc = run_study(arms, out, seeds=seeds, seed=seed, progress=progress,
                    title="MAPPO against BCTD + MAPPO by obstacle count")
    report = {"network": network, "seeds": doc["seeds"], "total_env_steps": base.total_env_steps,
              "threshold": threshold, "rows": []}
    for m in counts:
        row = {"obstacles": m, **{k: doc["arms"][arm_name(m, k)] for k in METHODS}}
        row["speedup"], row["speedup_is_lower_bound"] = speedup(row, threshold)
        report["rows"].append(row)
    (out / "density.json").write_text(json.dumps(report, indent=2))
    plot_density(report, out / "density.png")
    return report


def plot_density(report: dict, path: str | Path) -> Path:
    """Left: each method's IQM env steps to the threshold (95 % interval as error bars)
    against the obstacle count; right: BCTD's speed-up."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = report["threshold"]
    counts = np.array([r["obstacles"] for r in report["rows"]])
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 4))
    for method in METHODS:
        est = np.array([r[method][f"steps_to_{t}_iqm"] for r in report["rows"]]) / 1e3  # [counts, 3]
        ax0.errorbar(counts, est[:, 0], yerr=[est[:, 0] - est[:, 1], est[:, 2] - est[:, 0]], fmt="o-",
                     capsize=3, label=LABELS[method])
    ax0.set(xlabel="obstacles", ylabel="env steps (thousands, IQM over seeds)", title=f"env steps to {t} success")
    ax0.legend()
    speed = [np.nan if r["speedup"] is None else r["speedup"] for r in report["rows"]]
    ax1.plot(counts, speed, "o-", color="black")
    ax1.axhline(1.0, color="grey", ls="--", lw=1)
    ax1.set(xlabel="obstacles", ylabel="MAPPO env steps / BCTD + MAPPO env steps",
            title="BCTD's speed-up (above 1: pretraining helps)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return Path(path)
