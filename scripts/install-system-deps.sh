#!/usr/bin/env bash
# System packages reil needs beyond PyPI: EGL/OpenGL for MuJoCo's offscreen renderer
# (MUJOCO_GL=egl, CPU fallback through Mesa's llvmpipe), SDL runtime bits for pygame.
# Idempotent; skips quietly where apt-get is absent or everything is installed.
set -euo pipefail
PKGS="libegl1 libgl1 libopengl0 libgles2 libegl-mesa0 libgl1-mesa-dri"
# --venv: also what `python3 -m venv` needs on a stock Debian/Ubuntu Python (scripts/venv.sh)
if [ "${1:-}" = "--venv" ]; then
  PKGS="$PKGS python$(python3 -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')-venv"
fi
missing=""
for p in $PKGS; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
if [ -z "$missing" ]; then exit 0; fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "install-system-deps: apt-get not found; install these yourself:$missing" >&2; exit 0
fi
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends $missing >/dev/null
