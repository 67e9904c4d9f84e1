"""Zero-shot generalisation: one entity policy trained on a scene family, evaluated without
retraining on held-out scenes, against APF and a specialist trained on each scene alone.

The family plays lo-hi pursuers, obstacles and evaders per episode on a builder scene of
the largest counts (`EnvConfig.as_family`). The held-out scenes: the packaged default
scene; a builder scene of counts inside the family's range that it never trained on as a
scene; one outside it; and the default scene with its obstacles edited into boxes by hand
(`scenes.box_scene`). Every policy is MAPPO with entity networks on one preset, with the
same budget and combiner, trained as an arm of `runs.study.run_study` (one seed each:
OUT/family/, OUT/specialist_<i>/), and evaluated on episodes from seeds no run trained on.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from mjx_pursuit.runs.config import TrainConfig

Counts = tuple[int, int, int]
"""Pursuers, obstacles, evaders."""
EVAL_KEYS = ("success_rate", "episode_length", "reward", "collisions_per_episode", "evaders_captured")
"""The evaluation means kept per policy and scene."""


def held_out_scenes(folder: str | Path, inside: Counts, outside: Counts) -> dict[str, Path]:
    """The held-out scenes by label, the builder's and hand-edited ones written into `folder`."""
    from mjx_pursuit.scene.builder import write_scene
    from mjx_pursuit.scene.layout import DEFAULT_SCENE
    from mjx_pursuit.studies.scenes import box_scene

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return {
        "default scene": DEFAULT_SCENE,
        "inside the range": write_scene(folder / "inside.xml", inside[0], inside[1], n_evaders=inside[2],
                                        overwrite=True),
        "outside the range": write_scene(folder / "outside.xml", outside[0], outside[1], n_evaders=outside[2],
                                         overwrite=True),
        "box obstacles (hand-edited XML)": box_scene(folder / "boxes.xml"),
    }


def base_config(total_env_steps: int, combiner: str = "pool", preset: str = "default") -> TrainConfig:
    """Every policy's config: MAPPO with entity networks combining by `combiner`."""
    from mjx_pursuit.runs.config import PRESETS

    base = PRESETS[preset].with_method("mappo").with_network("entity").replace(total_env_steps=total_env_steps)
    return base.replace(ppo=base.ppo.replace(combiner=combiner))


def zero_shot_arms(base: TrainConfig, family, held: dict[str, Path], folder: str | Path,
                   specialists: bool = True) -> dict[str, TrainConfig]:
    """'family' on the family of count ranges `family` (`checks.parse_count_ranges`; its
    builder scene written into `folder`) and, with `specialists`, 'specialist_<i>' on the
    i-th held-out scene alone."""
    arms = {"family": base.replace(env=base.env.as_family(family, folder))}
    if specialists:
        for i, scene in enumerate(held.values()):
            arms[f"specialist_{i}"] = base.replace(env=base.env.replace(scene=str(scene)))
    return arms


def run_zero_shot(out: str | Path, family, inside: Counts = (4, 5, 2), outside: Counts = (8, 10, 3), *,
                  total_env_steps: int = 640_000, episodes: int = 1000, combiner: str = "pool",
                  specialists: bool = True, preset: str = "default", progress: bool = True) -> dict:
    """Train the arms (`zero_shot_arms`; arms already done are read) through `run_study`,
    then evaluate the family policy, each specialist and APF on every held-out scene for
    `episodes` episodes. Writes and returns OUT/zero_shot.json, and OUT/zero_shot.md."""
    from mjx_pursuit.env.pursuit import PursuitEnv
    from mjx_pursuit.runs.evaluate import FINAL_EVAL_OFFSET, RULES, evaluate
    from mjx_pursuit.runs.policies import load_policy
    from mjx_pursuit.runs.study import run_study

    out = Path(out)
    held = held_out_scenes(out / "scenes", inside, outside)
    base = base_config(total_env_steps, combiner, preset)
    with tempfile.TemporaryDirectory(prefix="mjx_pursuit_family_") as scratch:  # each run keeps its scene's copy
        arms = zero_shot_arms(base, family, held, scratch, specialists)
        run_study(arms, out, seeds=1, seed=base.seed, progress=progress, title="zero-shot: the policies' training")
    (n, m, k) = family
    report = {"family": {"pursuers": n, "obstacles": m, "evaders": k}, "total_env_steps": total_env_steps,
              "preset": preset, "combiner": combiner, "episodes": episodes,
              "family_eval": json.loads((out / "family" / "summary.json").read_text())["final_eval"], "rows": []}
    for i, (label, scene) in enumerate(held.items()):
        env = PursuitEnv(base.env.replace(scene=str(scene)))
        row = {"scene": label, "path": str(scene), "pursuers": env.n_agents, "obstacles": env.n_obstacles,
               "evaders": env.n_evaders}
        fam = load_policy(out / "family", scene=str(scene))
        players = [("family", fam.env, fam.policy), ("apf", env, RULES["apf"](env))]
        if specialists:
            spec = load_policy(out / f"specialist_{i}")
            players.insert(1, ("specialist", spec.env, spec.policy))
        for name, e, policy in players:
            got = evaluate(e, policy, episodes=episodes, seed=FINAL_EVAL_OFFSET)
            row[name] = {key: got[key]["mean"] for key in EVAL_KEYS}
        print(json.dumps(row), flush=True)
        report["rows"].append(row)
        (out / "zero_shot.json").write_text(json.dumps(report, indent=2))
    (out / "zero_shot.md").write_text(to_markdown(report) + "\n")
    return report


def to_markdown(report: dict) -> str:
    """The table: success per held-out scene of the family policy, the specialist and APF."""
    f = report["family"]
    span = ", ".join(f"{lo}–{hi} {kind}" for kind, (lo, hi) in f.items())
    lines = [f"One entity policy trained on a family of {span}; each policy trained "
             f"{report['total_env_steps']:,} env steps (MAPPO, `{report.get('preset', 'default')}` preset); success on "
             f"{report['episodes']} evaluation episodes.", "",
             "| held-out scene | N, M, K | family policy | specialist | APF |", "|---|---|---|---|---|"]
    for r in report["rows"]:
        spec = f"{r['specialist']['success_rate']:.3f}" if "specialist" in r else "—"
        lines.append(f"| {r['scene']} | {r['pursuers']}, {r['obstacles']}, {r['evaders']} | "
                     f"{r['family']['success_rate']:.3f} | {spec} | {r['apf']['success_rate']:.3f} |")
    return "\n".join(lines)
