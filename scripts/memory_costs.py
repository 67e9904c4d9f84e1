"""What the memory check estimates against what the compiled programs need: for each
method, the temporary bytes of its iteration, evaluation and pretraining programs
(`memory_analysis()` of each, compiled from shapes, nothing run) beside
`resources.seed_need`'s estimate, for one seed. The per-env-step costs of the learners'
and pretrainings' `work_bytes` were fitted to these (docs/performance.md "Memory").

    python scripts/memory_costs.py [--preset default] [--methods mappo,qmix,...]
                                   [--network entity|mlp] [--scene PATH] [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402

from mjx_pursuit.runs import resources  # noqa: E402
from mjx_pursuit.runs.config import PRESETS  # noqa: E402
from mjx_pursuit.runs.trainer import Trainer, compiled_memory  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="default", choices=list(PRESETS))
    p.add_argument("--methods", default="mappo,bctd_mappo,qmix,maddpg")
    p.add_argument("--network", choices=["entity", "mlp"], help="the networks of a learner that chooses")
    p.add_argument("--scene", help="MJCF scene (default: the packaged one)")
    p.add_argument("--out", help="also write the rows as JSON here")
    args = p.parse_args()
    rows = []
    for method in args.methods.split(","):
        cfg = PRESETS[args.preset].with_method(method)
        if args.network and args.network in cfg.learner.networks:
            cfg = cfg.with_network(args.network)
        if args.scene:
            cfg = cfg.replace(env=cfg.env.replace(scene=args.scene))
        tr = Trainer(cfg)
        need = resources.seed_need(cfg, tr.env, jax.eval_shape(tr.template))._asdict()
        for program, measured in compiled_memory(tr).items():
            row = {"method": method, "network": getattr(cfg.algo, "network", None), "program": program,
                   "measured": measured, "estimated": need[program], "ratio": need[program] / measured}
            rows.append(row)
            print(f"{method:12} {str(row['network']):7} {program:12} measured {resources.fmt_bytes(measured):>10}  "
                  f"estimated {resources.fmt_bytes(need[program]):>10}  ratio {row['ratio']:.2f}", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps({"preset": args.preset, "scene": args.scene, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
