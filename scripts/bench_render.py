"""Seconds per rendered frame of `render.video.render_episode`, with shadows off (the
default) and on, on the GL backend `choose_gl_backend` picks (EGL or OSMesa; on a machine
without a GPU a software rasteriser).

One APF episode of the default scene is recorded once, then rendered --repeats times at
each --sizes (square, pixels) each way; the best time per frame is reported.

    python scripts/bench_render.py [--sizes 64,480] [--max-steps 40] [--repeats 3]
                                   [--out outputs/bench_render.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run from a checkout without `pip install -e .`
    sys.path.insert(0, str(ROOT))

import benchlib as bench  # noqa: E402

from mjx_pursuit.env.config import EnvConfig  # noqa: E402
from mjx_pursuit.env.pursuit import PursuitEnv  # noqa: E402
from mjx_pursuit.render.gl import choose_gl_backend  # noqa: E402
from mjx_pursuit.render.record import rollout_states  # noqa: E402
from mjx_pursuit.render.video import render_episode  # noqa: E402
from mjx_pursuit.runs.evaluate import apf_policy  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="64,480", help="frame sizes in pixels, comma-separated")
    p.add_argument("--max-steps", type=int, default=40, help="episode length cap (frames = steps + 1)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default="outputs/bench_render.json")
    args = p.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    if min(sizes) < 1 or args.max_steps < 1 or args.repeats < 1:
        p.error("--sizes, --max-steps and --repeats must be positive")
    backend = choose_gl_backend()
    env = PursuitEnv(EnvConfig(max_steps=args.max_steps))
    episode = rollout_states(env, apf_policy(env), seed=0, episodes=1)[0]
    frames = episode.length + 1
    rows = []
    for size in sizes:
        for shadows in (False, True):
            best = float("inf")
            for _ in range(args.repeats):
                t = time.perf_counter()
                render_episode(env, episode, size, size, shadows=shadows)
                best = min(best, time.perf_counter() - t)
            rows.append({"size": size, "shadows": shadows, "frames": frames, "ms_per_frame": 1e3 * best / frames})
            print(f"{size:>4} px  shadows {'on ' if shadows else 'off'}  {rows[-1]['ms_per_frame']:7.1f} ms/frame")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"gl_backend": backend, "environment": bench.environment_info(), "results": rows},
                              indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
