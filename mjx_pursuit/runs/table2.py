"""The paper's Table 2 by one command: every method trained and evaluated here, by the
same code, on the same env, budget and evaluation.

    mjx-pursuit table2 --preset P --seeds S --out DIR [--methods M,M,...]

writes DIR/<method>/ (each a `train` run directory of S seeds; chase and APF are evaluated only),
DIR/table2.json, DIR/table2.md (mean ± std over seeds beside the paper's numbers) and
DIR/curves.png (every method's success and reward against env steps and wall-clock,
like the paper's Fig. 4). Evaluation uses 1000 episodes from seeds no run trained on.
The rows whose learner chooses its networks train the paper's MLPs unless `--network
entity` is given.
Methods run in the order given (default: the table's) and the table is rewritten after
each, so a run stopped part way keeps the rows it finished.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mjx_pursuit.catalog import METHODS, TABLE_RULES
from mjx_pursuit.env.pursuit import PursuitEnv
from mjx_pursuit.runs import rundir
from mjx_pursuit.runs.config import PRESETS, TrainConfig
from mjx_pursuit.runs.evaluate import EVAL_BATCH, FINAL_EVAL_OFFSET, RULES, evaluate
from mjx_pursuit.runs.loop import seed_dirs, train
from mjx_pursuit.runs.records import mean_std, read_jsonl, to_json
from mjx_pursuit.runs.resources import ResourceError, check_eval
from mjx_pursuit.runs.trainer import check_memory

METRICS = ("success_rate", "episode_length", "reward", "collisions_per_episode")


def rows() -> list[str]:
    """The table's rows: the scripted rules (evaluated without training), then every
    method `catalog.METHODS` knows, a registered one included."""
    return list(TABLE_RULES) + list(METHODS)


def label(row: str) -> str:
    return TABLE_RULES.get(row) or METHODS[row].label


def _fmt(ms, digits=2):
    return "—" if ms is None else f"{ms[0]:.{digits}f} ± {ms[1]:.{digits}f}"


def run_table2(preset: str | TrainConfig, seeds: int, out: str | Path, *, seed: int = 0, methods=None,
               total_env_steps: int | None = None, network: str = "mlp", progress: bool = True) -> dict:
    """Train and evaluate each of `methods` (default: every row) from `preset` (a preset's
    name, or a TrainConfig whose learner and pretraining each method replaces) with
    `seeds` seeds, into `out`; returns the table2.json document."""
    methods = rows() if methods is None else list(methods)
    unknown = [m for m in methods if m not in rows()]
    if unknown or not methods:
        raise ValueError(f"table2 methods must be some of {', '.join(rows())}; got {', '.join(unknown) or 'none'}")
    out = Path(out)
    rundir.check_out(out)
    base = (PRESETS[preset] if isinstance(preset, str) else preset).replace(seed=seed, seeds=seeds)
    preset = preset if isinstance(preset, str) else "custom"
    if total_env_steps:
        base = base.replace(total_env_steps=total_env_steps)
    env = PursuitEnv(base.env)
    configs = {}
    for method in methods:  # every row fits this machine's memory, checked before anything is written
        if method in TABLE_RULES:
            check_eval(env, base.final_eval_episodes, EVAL_BATCH)
            continue
        cfg = base.with_method(method)
        if network in cfg.learner.networks:  # the paper's MLP unless asked otherwise
            cfg = cfg.with_network(network)
        try:
            check_memory(cfg, env)
        except ResourceError as e:
            raise ResourceError(f"the {method} row: {e}") from None
        configs[method] = cfg
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    for method in methods:  # the table is rewritten after each row, so a stopped run keeps its rows
        if method in TABLE_RULES:  # evaluated only
            finals = [evaluate(env, RULES[method](env), episodes=base.final_eval_episodes,
                               seed=seed + i + FINAL_EVAL_OFFSET) for i in range(seeds)]
            (out / method).mkdir()
            (out / method / "summary.json").write_text(to_json(finals, indent=2))
            results[method] = {"finals": finals, "episodes_to_converge": [None] * seeds}
        else:
            summary = train(configs[method], out / method, progress=progress)
            per_seed = [summary] if seeds == 1 else summary["per_seed"]
            results[method] = {"finals": [s["final_eval"] for s in per_seed],
                               "episodes_to_converge": [s["episodes_to_converge"] for s in per_seed],
                               "env_steps": per_seed[0]["env_steps"], "wall_s": summary["wall_s"]}
        doc = _write_table(out, preset, base, seed, seeds, results)
    plot_all(out, [m for m in methods if m not in TABLE_RULES], base)
    return doc


def _write_table(out: Path, preset: str, base, seed: int, seeds: int, results: dict) -> dict:
    """table2.json and table2.md of the rows in `results`, in the table's order."""
    table = {}
    for method in (m for m in rows() if m in results):
        r = results[method]
        row = {name: mean_std([f[name]["mean"] for f in r["finals"]]) for name in METRICS}
        row["episodes_to_converge"] = mean_std(r["episodes_to_converge"])
        row["env_steps"] = r.get("env_steps")
        row["wall_s"] = r.get("wall_s")
        table[method] = row
    doc = {"preset": preset, "total_env_steps": base.total_env_steps, "seeds": list(range(seed, seed + seeds)),
           "rows": table, "paper": {m: None if m in TABLE_RULES else METHODS[m].paper for m in table}}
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
        conv_s = "not converged" if conv is None and m not in TABLE_RULES else ("—" if conv is None else
                                                                         f"{conv[0]:,.0f} ± {conv[1]:,.0f}")
        lines.append(f"| {label(m)} | {_fmt(row['success_rate'])} | {_fmt(row['episode_length'], 1)} | "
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
                ax.plot(x, y.mean(0), label=label(m))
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
