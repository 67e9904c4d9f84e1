#!/usr/bin/env bash
# The README's test command (and CI's): set up, then the default test suite on two worker
# processes (pytest-xdist; the tests of the shared smoke run stay on one). Slow tests are
# skipped; run them with `python -m pytest -m slow`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh test jaxmarl pettingzoo study  # the adapters' and the study's extras are tested too
. .venv/bin/activate
python -m pytest -q -n 2 --dist loadgroup "$@"
