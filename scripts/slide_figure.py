"""A figure of what blocking obstacles do: pursuers driven at full acceleration to the right,
at several offsets from an obstacle's centre line, through the env's MJX physics. Head on
a pursuer stops at the surface; off centre it slides round the obstacle and goes on
(`mjx_pursuit.studies.slide`).

    python scripts/slide_figure.py [--out docs/contact_slide.png] [--steps 14]

writes the PNG.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def main(argv=None) -> Path:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="docs/contact_slide.png")
    p.add_argument("--steps", type=int, default=14, help="control steps (0.1 s each)")
    args = p.parse_args(argv)
    from mjx_pursuit.studies.slide import slide_figure

    path = slide_figure(args.out, args.steps)
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    main()
