#!/usr/bin/env bash
# The README's main command: set up, then a short CPU training run of BCTD + MAPPO on the
# default scene that ends with metrics, curves and videos in outputs/quickstart-<time>/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
run="outputs/quickstart-$(date +%Y%m%d-%H%M%S)"
mjx-pursuit eval --method apf --episodes 1000
mjx-pursuit train --method bctd_mappo --preset default --total-env-steps 640000 --out "$run"
mjx-pursuit render --checkpoint "$run" --with-apf --episodes 2 --out "$run/video"
echo "metrics: $run/metrics.jsonl  summary: $run/summary.json  curves: $run/curves.png  videos: $run/video/"
