#!/usr/bin/env bash
# Fresh machine -> lint, type check and the test suite (against the real SAPIEN simulator on the CPU).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
.venv/bin/ruff check core behaviors models sim ur cell tests scripts benchmarks
.venv/bin/mypy
exec .venv/bin/python -m pytest "$@"
