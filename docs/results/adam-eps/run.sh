#!/usr/bin/env bash
# MAA2C on bpush-small-2ag with Adam eps 1e-8 (the published runs) and 1e-3 (the paper's text),
# seeds 0-2, 400k steps each, default (paper) profile otherwise. Re-run to continue: finished runs
# are left alone, interrupted ones resume from their checkpoints.
# Usage: docs/results/adam-eps/run.sh [OUT]   (default out/adam-eps; summary via summarise.py)
set -euo pipefail
cd "$(dirname "$0")/../../.."
OUT=${1:-out/adam-eps}
MATE=${MATE:-.venv/bin/mate}
for eps in 1e-8 1e-3; do
  for seed in 0 1 2; do
    dir="$OUT/eps$eps/seed$seed"
    if [ -f "$dir/summary.json" ]; then
      echo "$dir: finished"
    elif [ -d "$dir" ]; then
      "$MATE" train --resume "$dir" --no-progress
    else
      "$MATE" train --task bpush-small-2ag --algorithm maa2c --steps 400k --seed "$seed" --adam-eps "$eps" \
        --save-seconds 120 --no-tensorboard --no-progress --run-dir "$dir"
    fi
  done
done
