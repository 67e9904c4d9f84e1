#!/usr/bin/env bash
# Set up a fresh Debian 12 machine (Python 3.11) for mjx_pursuit: the system libraries for
# offscreen rendering (EGL with Mesa's software driver, OSMesa as fallback), ffmpeg for mp4
# and, with the `test` extra, Xvfb; then a virtual environment in .venv with the package
# installed. Run as root, or with sudo available. Extra arguments are pip extras, e.g.
# `bash scripts/setup.sh test`.
set -euo pipefail
cd "$(dirname "$0")/.."
SUDO=""
if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
PKGS="python3-venv libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libgl1 libosmesa6 ffmpeg"
case " $* " in *" test "*) PKGS="$PKGS xvfb" ;; esac  # the viewer's test opens its window under Xvfb
missing=""
for p in $PKGS; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
if [ -n "$missing" ]; then
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $missing
fi
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
. .venv/bin/activate
python -m pip install -q --upgrade pip
extras=""
if [ $# -gt 0 ]; then extras="[$(IFS=,; echo "$*")]"; fi
python -m pip install -q -e ".$extras"
