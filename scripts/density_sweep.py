"""Where does pretraining from APF help? MAPPO against BCTD + MAPPO as obstacles get denser.

For each obstacle count (default: half the default scene's, the default, and double), a
builder scene with that many obstacles (the default scene's radii, cycled) and otherwise the
frozen task; on it MAPPO and BCTD + MAPPO train --seeds seeds each, vmapped in one program.
Reports episodes to converge (expert episodes included for BCTD), final success, and BCTD's
speed-up (MAPPO's episodes over BCTD's), and plots the speed-up against density.

    python scripts/density_sweep.py --preset paper --seeds 3 --out outputs/density \\
        [--obstacles 2,4,8] [--total-env-steps N]

writes OUT/density.json, OUT/density.png and a run directory per (count, method).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

METHODS = ("mappo", "bctd_mappo")


def run(preset: str, seeds: int, counts: list[int], out: Path, total_env_steps: int | None,
        network: str = "mlp") -> dict:
    import numpy as np

    from mjx_pursuit.runs.config import PRESETS
    from mjx_pursuit.runs.loop import train
    from mjx_pursuit.scene.builder import write_scene

    base = dataclasses.replace(PRESETS[preset], seeds=seeds)
    if total_env_steps:
        base = dataclasses.replace(base, total_env_steps=total_env_steps)
    report = {"preset": preset, "network": network, "seeds": seeds, "total_env_steps": base.total_env_steps, "rows": []}
    for m in counts:
        scene = write_scene(out / f"scene_m{m}.xml", n_obstacles=m, overwrite=True)
        row = {"obstacles": m}
        for method in METHODS:
            cfg = base.with_method(method).with_network(network)
            cfg = cfg.replace(env=base.env.replace(scene=str(scene.resolve())))
            print(f"== {m} obstacles, {method}", flush=True)
            summary = train(cfg, out / f"m{m}_{method}", progress=False)
            per_seed = summary.get("per_seed", [summary])
            row[method] = {
                "episodes_to_converge": [s["episodes_to_converge"] for s in per_seed],
                "final_success_rate": [s["final_eval"]["success_rate"]["mean"] for s in per_seed],
                "wall_s_to_0.95": [s.get("wall_s_to_0.95") for s in per_seed],
            }
        eps = {k: [e for e in row[k]["episodes_to_converge"] if e is not None] for k in METHODS}
        row["speedup"] = (float(np.mean(eps["mappo"]) / np.mean(eps["bctd_mappo"]))
                          if eps["mappo"] and eps["bctd_mappo"] else None)
        report["rows"].append(row)
        (out / "density.json").write_text(json.dumps(report, indent=2))
        print(json.dumps(row), flush=True)
    plot(report, out / "density.png")
    return report


def plot(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 4))
    counts = [r["obstacles"] for r in report["rows"]]
    for method, label in (("mappo", "MAPPO"), ("bctd_mappo", "BCTD + MAPPO")):
        eps = [r[method]["episodes_to_converge"] for r in report["rows"]]
        mean = [np.mean([e for e in es if e is not None]) if any(e is not None for e in es) else np.nan for es in eps]
        ax0.plot(counts, np.asarray(mean) / 1000, "o-", label=label)
        for c, es in zip(counts, eps, strict=True):
            ax0.scatter([c] * sum(e is not None for e in es), [e / 1000 for e in es if e is not None], s=10, alpha=0.5)
    ax0.set(xlabel="obstacles", ylabel="episodes to converge (thousands)", title="episodes to 0.95 success")
    ax0.legend()
    speed = [r["speedup"] if r["speedup"] is not None else np.nan for r in report["rows"]]
    ax1.plot(counts, speed, "o-", color="black")
    ax1.axhline(1.0, color="grey", ls="--", lw=1)
    ax1.set(xlabel="obstacles", ylabel="MAPPO episodes / BCTD + MAPPO episodes",
            title="BCTD's speed-up (above 1: pretraining helps)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="paper", choices=["smoke", "default", "paper"])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--obstacles", default=None, help="comma-separated counts (default: half, default, double)")
    p.add_argument("--total-env-steps", type=float, default=None)
    p.add_argument("--network", choices=["mlp", "entity"], default="mlp", help="MAPPO's networks (the paper's MLP)")
    p.add_argument("--compile-cache", metavar="DIR", default=None, help="persistent XLA cache")
    p.add_argument("--out", default="outputs/density")
    args = p.parse_args(argv)
    from mjx_pursuit.env.pursuit import PursuitEnv
    from mjx_pursuit.runs.compile_cache import enable_compile_cache

    if args.compile_cache:
        enable_compile_cache(args.compile_cache)
    default_m = PursuitEnv(check_placement=False).n_obstacles
    counts = ([max(1, default_m // 2), default_m, 2 * default_m] if args.obstacles is None
              else [int(c) for c in args.obstacles.split(",")])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    return run(args.preset, args.seeds, counts, out,
               int(args.total_env_steps) if args.total_env_steps else None, args.network)


if __name__ == "__main__":
    main()
