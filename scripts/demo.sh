#!/usr/bin/env bash
# Fresh machine -> a simulated cell assembling boards of all five components (the main job).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
.venv/bin/cell run configs/boards/five-components.yaml --boards "${BOARDS:-7}" \
  --initial-error-mm 1.0 --seed "${SEED:-0}" "$@"
.venv/bin/cell status
