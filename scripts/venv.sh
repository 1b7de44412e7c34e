#!/usr/bin/env bash
# Sourced by quickstart.sh and test.sh: use the active virtual environment, or create and use
# `.venv` in the checkout. Debian and Ubuntu refuse system-wide pip installs (PEP 668,
# "externally-managed-environment"), so outside a venv the scripts never pip-install into the
# system Python. Activate it for the other commands with `. .venv/bin/activate`.
if [ -z "${VIRTUAL_ENV:-}" ]; then
  if [ ! -x .venv/bin/python ]; then
    # a stock Debian Python has venv without ensurepip until python3-venv is installed
    python3 -m venv .venv 2>/dev/null || { rm -rf .venv; bash scripts/install-system-deps.sh --venv && python3 -m venv .venv; }
  fi
  # shellcheck disable=SC1091
  . .venv/bin/activate
fi
python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
