#!/usr/bin/env bash
# The README's main command: install (into the active venv or ./.venv), then a short ReIL
# CartPole run with the simulated supervisor.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-system-deps.sh
. scripts/venv.sh
python -m pip install -q -e .
exec reil train cartpole --algo reil --seed 0 --budget "${REIL_QUICKSTART_BUDGET:-3000}" "$@"
