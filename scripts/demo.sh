#!/usr/bin/env bash
# README command 1: install everything, then run the main job.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/gspr info "${GSPR_SHARED_DATA:-../shared/data}/nuscenes_mini_frame"
