#!/usr/bin/env bash
# Idempotent set-up on a fresh machine: system libraries, a virtualenv in .venv, the package with its extras.
# torch is pinned to the CPU build through requirements/cpu-constraints.txt (GPU users: install your own torch
# first and set GSPR_NO_CONSTRAINTS=1).
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3

need_apt=()
ldconfig -p | grep -q 'libusb-1.0.so' || need_apt+=(libusb-1.0-0)   # Open3D 0.20 imports only with libusb
if [ "${1:-}" = test ] && [ "${GSPR_BROWSER_TESTS:-1}" = 1 ] && ! command -v chromium >/dev/null; then need_apt+=(chromium); fi
if [ ${#need_apt[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"
  echo "setup: installing system packages: ${need_apt[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi

[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
constraints=(-c requirements/cpu-constraints.txt)
[ "${GSPR_NO_CONSTRAINTS:-0}" = 1 ] && constraints=()
.venv/bin/python -m pip install -q "${constraints[@]}" -e ".[service,test,postgres,ray]"
.venv/bin/python -c "import torch, open3d; print(f'setup: torch {torch.__version__}, open3d {open3d.__version__}')"
