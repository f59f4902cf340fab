#!/usr/bin/env bash
# README command 2: install everything, then run the default test suite (about 15 minutes or less on 2 cores).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh test
export OMP_WAIT_POLICY=PASSIVE  # idle OpenMP threads sleep: spinning slows torch 2-8x on two busy cores
exec .venv/bin/python -m pytest "$@"
