"""Do demonstrations pay? Scratch against pretraining from a teacher, with the remedies
for fine-tuning a clone, as arms of one study per teacher (`mjx_pursuit.studies.demonstrations`).

    python scripts/demonstrations.py --out outputs/demos --stage screen --seeds 2 \\
        [--teachers apf,apf_slots] [--arms scratch,bctd,kl+warmup] [--preset default] \\
        [--total-env-steps 640000] [--scene FILE] [--set ppo.updates_per_iteration=2 ...]
    python scripts/demonstrations.py --out outputs/demos --stage diagnose --seeds 5

`screen` trains the remedies one by one (`SCREEN`), `final` the arms given by --arms
(scratch, the paper's BCTD and the best variant); each writes OUT/<teacher>/study.json,
study.md and curves.png, and OUT/demonstrations.json. `diagnose` writes
OUT/diagnosis_<teacher>.json: the clones right after pretraining against their teacher.
--set overrides every arm's config (dotted fields, as `mjx-pursuit study`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mjx_pursuit.catalog import NETWORKS, PRESETS  # noqa: E402  (imports nothing)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--stage", choices=("screen", "final", "diagnose"), default="screen")
    p.add_argument("--preset", choices=PRESETS, default="default")
    p.add_argument("--total-env-steps", type=float, default=640_000)
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--teachers", default="apf", help="comma-separated: a rule (apf, apf_slots) or a run directory")
    p.add_argument("--arms", default=None, help="comma-separated arms (default: the screen's); A+B joins two")
    p.add_argument("--network", choices=NETWORKS, default="mlp")
    p.add_argument("--scene", default=None, help="an MJCF scene of the task (default: the packaged one)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="an override of every arm")
    p.add_argument("--train-only", action="store_true",
                   help="train the arms and stop: the comparison needs the `study` extra, and the same command "
                        "without this flag makes it from the run directories")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    from mjx_pursuit.runs.config import PRESETS as CONFIGS
    from mjx_pursuit.studies import demonstrations as demos

    base = CONFIGS[args.preset].replace(total_env_steps=int(args.total_env_steps))
    if args.scene:
        base = base.replace(env=base.env.replace(scene=args.scene))
    teachers = args.teachers.split(",")
    if args.stage == "diagnose":
        for t in teachers:
            cfg = demos.arm_config(base, "bctd", t, args.network, args.set).replace(seed=args.seed, seeds=args.seeds)
            print(demos.diagnose(cfg, Path(args.out) / f"diagnosis_{demos.teacher_name(t)}")["mean"])
        return
    arms = args.arms.split(",") if args.arms else list(demos.SCREEN)
    docs = demos.run_demonstrations(base, args.out, arms, teachers, seeds=args.seeds, seed=args.seed,
                                    network=args.network, extra=args.set, progress=not args.no_progress,
                                    compare=not args.train_only)
    from mjx_pursuit.runs.study import to_markdown

    for doc in docs.values():
        print(to_markdown(doc))


if __name__ == "__main__":
    main()
