#!/usr/bin/env bash
# The README's test command: system packages, the project with its test extra (into the active
# venv or ./.venv), then pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-system-deps.sh
. scripts/venv.sh
python -m pip install -q -e ".[test]"
export SDL_VIDEODRIVER=dummy SDL_AUDIODRIVER=dummy MUJOCO_GL=egl
# two workers at most (on 2 cores more only contend), handing out tests as workers free up;
# `bash scripts/test.sh -n 0` runs serially (a later -n wins)
python -m pytest -q -n auto --maxprocesses 2 --dist worksteal "$@"
