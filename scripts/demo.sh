#!/usr/bin/env bash
# Fresh machine -> a simulated cell inserting every component by spiral search (the main job).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
for component in ph led c1 dsub c2; do
  .venv/bin/cell run "configs/components/${component}.yaml" --insertions "${INSERTIONS:-10}" \
    --initial-error-mm 1.0 --seed "${SEED:-0}" --frames "$@"
done
