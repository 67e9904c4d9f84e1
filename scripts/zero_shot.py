"""Zero-shot generalisation: one entity policy trained on a scene family, evaluated without
retraining on held-out scenes, against APF and a specialist trained on each scene alone.

The family plays lo-hi pursuers, obstacles and evaders per episode (--family, default
2-5,0-6,1-2) on a builder scene of the largest counts. The held-out scenes: the packaged
default scene; a builder scene of counts inside the family's range that it never trained
on as a scene (--inside, default 4,5,2: pursuers, obstacles, evaders); one outside it
(--outside, default 8,10,3); and the default scene with its obstacles edited into boxes by
hand. Every policy is MAPPO with entity networks on the `default` preset, with the same
--total-env-steps and --combiner; each is evaluated on --episodes episodes from seeds no
run trained on.

    python scripts/zero_shot.py --out outputs/zero_shot [--total-env-steps 640000]

writes OUT/zero_shot.json and OUT/zero_shot.md, with a run directory per policy; a run
directory that already holds a summary.json is reused, so a stopped sweep goes on.
--no-specialists trains the family policy alone and compares it with APF only.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mjx_pursuit.catalog import COMBINERS  # noqa: E402  (imports nothing)


def _counts(text: str) -> tuple[int, int, int]:
    n, m, k = (int(v) for v in text.split(","))
    return n, m, k


def box_scene(path: Path) -> Path:
    """The default scene with every obstacle a box of half sides 0.1 x 0.05, by hand."""
    from mjx_pursuit.scene.builder import build_xml

    xml = build_xml()
    old = '<geom name="obstacle{k}" size="0.1 0.1" type="cylinder"'
    for k in range(3):
        assert old.format(k=k) in xml, "the builder's obstacle geoms changed; update box_scene"
        xml = xml.replace(old.format(k=k), f'<geom name="obstacle{k}" size="0.1 0.05 0.1" type="box"')
    path.write_text(xml)
    return path


def run(out: Path, family, inside, outside, steps: int, episodes: int, combiner: str = "pool",
        specialists: bool = True) -> dict:
    from mjx_pursuit.env.pursuit import PursuitEnv
    from mjx_pursuit.runs.config import PRESETS
    from mjx_pursuit.runs.evaluate import FINAL_EVAL_OFFSET, RULES, evaluate
    from mjx_pursuit.runs.loop import train
    from mjx_pursuit.runs.policies import load_policy
    from mjx_pursuit.scene.builder import write_scene
    from mjx_pursuit.scene.layout import DEFAULT_SCENE

    (scenes := out / "scenes").mkdir(parents=True, exist_ok=True)
    big = write_scene(scenes / "family.xml", family[0][1], family[1][1], n_evaders=family[2][1], overwrite=True)
    held = {
        "default scene": DEFAULT_SCENE,
        "inside the range": write_scene(scenes / "inside.xml", inside[0], inside[1], n_evaders=inside[2],
                                        overwrite=True),
        "outside the range": write_scene(scenes / "outside.xml", outside[0], outside[1], n_evaders=outside[2],
                                         overwrite=True),
        "box obstacles (hand-edited XML)": box_scene(scenes / "boxes.xml"),
    }
    base = PRESETS["default"].with_method("mappo").with_network("entity").replace(total_env_steps=steps)
    base = base.replace(ppo=base.ppo.replace(combiner=combiner))

    def trained(name: str, env_cfg) -> Path:
        run_dir = out / name
        if not (run_dir / "summary.json").exists():
            print(f"== training {name}", flush=True)
            train(base.replace(env=env_cfg), run_dir, progress=False)
        return run_dir

    (n, m, k) = family
    fam_dir = trained("family", base.env.replace(scene=str(big), pursuer_counts=n, obstacle_counts=m,
                                                 evader_counts=k))
    report = {"family": {"pursuers": n, "obstacles": m, "evaders": k}, "total_env_steps": steps, "combiner": combiner,
              "episodes": episodes, "family_eval": json.loads((fam_dir / "summary.json").read_text())["final_eval"],
              "rows": []}
    seed = FINAL_EVAL_OFFSET
    for i, (label, scene) in enumerate(held.items()):
        env = PursuitEnv(base.env.replace(scene=str(scene)))
        row = {"scene": label, "path": str(scene), "pursuers": env.n_agents, "obstacles": env.n_obstacles,
               "evaders": env.n_evaders}
        fam = load_policy(fam_dir, scene=str(scene))
        players = [("family", fam.env, fam.policy), ("apf", env, RULES["apf"](env))]
        if specialists:
            spec = load_policy(trained(f"specialist_{i}", env.config))
            players.insert(1, ("specialist", spec.env, spec.policy))
        for name, e, policy in players:
            got = evaluate(e, policy, episodes=episodes, seed=seed)
            row[name] = {key: got[key]["mean"] for key in ("success_rate", "episode_length", "reward",
                                                             "collisions_per_episode", "evaders_captured")}
        print(json.dumps(row), flush=True)
        report["rows"].append(row)
        (out / "zero_shot.json").write_text(json.dumps(report, indent=2))
    (out / "zero_shot.md").write_text(to_markdown(report) + "\n")
    return report


def to_markdown(report: dict) -> str:
    f = report["family"]
    span = ", ".join(f"{lo}–{hi} {kind}" for kind, (lo, hi) in f.items())
    lines = [f"One entity policy trained on a family of {span}; each policy trained "
             f"{report['total_env_steps']:,} env steps (MAPPO, `default` preset); success on "
             f"{report['episodes']} evaluation episodes.", "",
             "| held-out scene | N, M, K | family policy | specialist | APF |", "|---|---|---|---|---|"]
    for r in report["rows"]:
        spec = f"{r['specialist']['success_rate']:.3f}" if "specialist" in r else "—"
        lines.append(f"| {r['scene']} | {r['pursuers']}, {r['obstacles']}, {r['evaders']} | "
                     f"{r['family']['success_rate']:.3f} | {spec} | {r['apf']['success_rate']:.3f} |")
    return "\n".join(lines)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--family", default="2-5,0-6,1-2", help="pursuers, obstacles, evaders: lo-hi each")
    p.add_argument("--inside", type=_counts, default=(4, 5, 2), help="held-out N,M,K inside the range")
    p.add_argument("--outside", type=_counts, default=(8, 10, 3), help="held-out N,M,K outside the range")
    p.add_argument("--total-env-steps", type=float, default=640_000)
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--combiner", choices=COMBINERS, default="pool",
                   help="how every policy's entity networks combine each kind's rows (ppo.combiner)")
    p.add_argument("--no-specialists", action="store_true",
                   help="evaluate the family policy and APF only, training no specialist")
    p.add_argument("--compile-cache", metavar="DIR", default=None, help="persistent XLA cache")
    p.add_argument("--out", default="outputs/zero_shot")
    args = p.parse_args(argv)
    from mjx_pursuit.cli import _family
    from mjx_pursuit.runs.compile_cache import enable_compile_cache

    if args.compile_cache:
        enable_compile_cache(args.compile_cache)
    report = run(Path(args.out), _family(args.family), args.inside, args.outside, int(args.total_env_steps),
                 args.episodes, args.combiner, not args.no_specialists)
    print(to_markdown(report))
    return report


if __name__ == "__main__":
    main()
