#!/usr/bin/env bash
# Fresh machine -> the test suite, against the real SAPIEN simulator on the CPU.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
exec .venv/bin/python -m pytest "$@"
