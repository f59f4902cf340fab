#!/usr/bin/env bash
# README command 1: install everything, then run the main job.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export OMP_WAIT_POLICY=PASSIVE
exec .venv/bin/gspr demo "$@"
