#!/usr/bin/env bash
# The README's test command (and CI's): set up, then the default test suite (slow tests
# are skipped; run them with `python -m pytest -m slow`).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh test
. .venv/bin/activate
python -m pytest -q "$@"
