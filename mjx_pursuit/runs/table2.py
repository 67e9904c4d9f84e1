"""The paper's Table 2 by one command: every method trained and evaluated here, by the
same code, on the same env, budget and evaluation.

    mjx-pursuit table2 --preset P --seeds K --out DIR [--methods bctd_mappo,mappo,...]

writes DIR/<method>/ (each a `train` run directory of K seeds; chase and APF are evaluated only),
DIR/table2.json, DIR/table2.md (mean ± std over seeds beside the paper's numbers) and
DIR/curves.png (every method's success and reward against env steps and wall-clock,
like the paper's Fig. 4). Evaluation uses 1000 episodes from seeds no run trained on.
The MAPPO rows train the paper's MLP networks unless `--network entity` is given.
Methods run in the order given (default: the table's) and the table is rewritten after
each, so a run stopped part way keeps the rows it finished.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mjx_pursuit.catalog import METHODS
from mjx_pursuit.env.pursuit import PursuitEnv
from mjx_pursuit.runs.config import PRESETS
from mjx_pursuit.runs.evaluate import FINAL_EVAL_OFFSET, RULES, evaluate
from mjx_pursuit.runs.loop import seed_dirs, train
from mjx_pursuit.runs.records import mean_std, read_jsonl, to_json

# The paper's numbers (success / episode length / reward / training episodes) from its
# Table 2, in its order, None where it gives none (the rules chase and APF are ours).
NAMES = {"chase": "chase (straight at the evader)", "apf": "APF", "maddpg": "MADDPG", "qmix": "QMIX",
         "mappo": "MAPPO", "apf_mappo": "APF + MAPPO",
         "bctd_mappo": "BCTD + MAPPO"}
PAPER = {
    "chase": None,
    "apf": None,
    "maddpg": ("0.00 ± 0.0", "50 ± 0", "−2.7 ± 1", "1000k"),
    "qmix": ("0.72 ± 0.15", "36.2 ± 2.1", "14.6 ± 3.2", "300k"),
    "mappo": ("1.00 ± 0.12", "25.2 ± 1.6", "31.3 ± 3.8", "500k"),
    "apf_mappo": ("1.00 ± 0.08", "20.2 ± 0.8", "31.3 ± 3.5", "150k"),
    "bctd_mappo": ("1.00 ± 0.0", "19.6 ± 0.2", "32.4 ± 1.2", "65k"),
}
ROWS = list(PAPER)
"""The rows: the scripted rules (evaluated without training), then the trained methods."""
assert set(ROWS) == {"chase", "apf"} | set(METHODS), "every method has a row"
METRICS = ("success_rate", "episode_length", "reward", "collisions_per_episode")


def _fmt(ms, digits=2):
    return "—" if ms is None else f"{ms[0]:.{digits}f} ± {ms[1]:.{digits}f}"


def run_table2(preset: str, seeds: int, out: str | Path, *, seed: int = 0, methods=ROWS,
               total_env_steps: int | None = None, network: str = "mlp", progress: bool = True) -> dict:
    unknown = [m for m in methods if m not in ROWS]
    if unknown or not methods:
        raise ValueError(f"table2 methods must be some of {', '.join(ROWS)}; got {', '.join(unknown) or 'none'}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"--out {out} is a file; name a new or empty directory")
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out} exists and is not empty; choose another --out (nothing was changed)")
    out.mkdir(parents=True, exist_ok=True)
    base = PRESETS[preset].replace(seed=seed, seeds=seeds)
    if total_env_steps:
        base = base.replace(total_env_steps=total_env_steps)
    results = {}
    for method in methods:  # the table is rewritten after each row, so a stopped run keeps its rows
        if method in RULES:  # evaluated only
            env = PursuitEnv(base.env)
            finals = [evaluate(env, RULES[method](env), episodes=base.final_eval_episodes,
                               seed=seed + i + FINAL_EVAL_OFFSET) for i in range(seeds)]
            (out / method).mkdir()
            (out / method / "summary.json").write_text(to_json(finals, indent=2))
            results[method] = {"finals": finals, "episodes_to_converge": [None] * seeds}
        else:
            cfg = base.with_method(method)
            if cfg.algorithm == "mappo":  # the paper's MLP unless asked otherwise
                cfg = cfg.with_network(network)
            summary = train(cfg, out / method, progress=progress)
            per_seed = [summary] if seeds == 1 else summary["per_seed"]
            results[method] = {"finals": [s["final_eval"] for s in per_seed],
                               "episodes_to_converge": [s["episodes_to_converge"] for s in per_seed],
                               "env_steps": per_seed[0]["env_steps"], "wall_s": summary["wall_s"]}
        doc = _write_table(out, preset, base, seed, seeds, results)
    plot_all(out, [m for m in methods if m not in RULES], base)
    return doc


def _write_table(out: Path, preset: str, base, seed: int, seeds: int, results: dict) -> dict:
    """table2.json and table2.md of the rows in `results`, in the table's order."""
    table = {}
    for method in (m for m in ROWS if m in results):
        r = results[method]
        row = {name: mean_std([f[name]["mean"] for f in r["finals"]]) for name in METRICS}
        row["episodes_to_converge"] = mean_std(r["episodes_to_converge"])
        row["env_steps"] = r.get("env_steps")
        row["wall_s"] = r.get("wall_s")
        table[method] = row
    doc = {"preset": preset, "total_env_steps": base.total_env_steps, "seeds": list(range(seed, seed + seeds)),
           "rows": table, "paper": {m: PAPER[m] for m in table}}
    (out / "table2.json").write_text(to_json(doc, indent=2))
    (out / "table2.md").write_text(to_markdown(doc) + "\n")
    return doc


def to_markdown(doc: dict) -> str:
    lines = [f"Preset `{doc['preset']}`, {doc['total_env_steps']:,} training env steps per method, seeds "
             f"{doc['seeds']}: mean ± std over seeds (here) | the paper's Table 2.",
             "",
             "| method | success | episode length | reward | collisions / ep. | episodes to converge "
             "| paper: success | length | reward | training |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for m, row in doc["rows"].items():
        paper = doc["paper"][m] or ("—",) * 4
        conv = row["episodes_to_converge"]
        conv_s = "not converged" if conv is None and m not in RULES else ("—" if conv is None else
                                                                         f"{conv[0]:,.0f} ± {conv[1]:,.0f}")
        lines.append(f"| {NAMES[m]} | {_fmt(row['success_rate'])} | {_fmt(row['episode_length'], 1)} | "
                     f"{_fmt(row['reward'], 1)} | {_fmt(row['collisions_per_episode'], 1)} | {conv_s} | "
                     + " | ".join(paper) + " |")
    return "\n".join(lines)


def plot_all(out: Path, methods: list[str], base) -> Path:
    """Every method's evaluation success and reward against env steps and wall-clock."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    for m in methods:
        curves = []
        for d in seed_dirs(base, out / m):  # the seeds are the table's, whatever the method
            rows = read_jsonl(d / "metrics.jsonl")
            curves.append(rows)
        n = min(len(c) for c in curves)
        steps = np.array([r["env_steps"] for r in curves[0][:n]])
        wall = np.array([r["wall_s"] for r in curves[0][:n]])
        for j, key in enumerate(("success_rate", "reward")):
            y = np.array([[r[key] for r in c[:n]] for c in curves])
            for ax, x in ((axes[j, 0], steps), (axes[j, 1], wall)):
                ax.plot(x, y.mean(0), label=NAMES[m])
                ax.fill_between(x, y.min(0), y.max(0), alpha=0.2)
    for j, key in enumerate(("eval success rate", "eval episode reward")):
        axes[j, 0].set(xlabel="env steps", ylabel=key)
        axes[j, 1].set(xlabel="wall-clock (s, training and evaluation)", ylabel=key)
    axes[0, 0].legend()
    fig.tight_layout()
    path = out / "curves.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
