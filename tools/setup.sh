#!/usr/bin/env bash
# Creates ./.venv with the pinned Python packages that tools/ needs. Safe to run again: pip skips what
# is already installed. Usage: bash tools/setup.sh
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r tools/requirements.txt
echo "tools: Python environment ready in .venv"
