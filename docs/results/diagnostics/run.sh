#!/usr/bin/env bash
# Embedding diagnostics (docs/training.md, "Embedding diagnostics"): Mix-MATE on RWARE tiny-2ag and corridor-2ag
# (8 layout variants: the linear variant probe) and Ind-MATE on LBF 8x8-2p-2f (KL per dimension,
# active units), default (paper) profile, seed 0. Re-run to continue interrupted runs.
# Usage: docs/results/diagnostics/run.sh [OUT]   (default out/diagnostics)
set -euo pipefail
cd "$(dirname "$0")/../../.."
OUT=${1:-out/diagnostics}
MATE=${MATE:-.venv/bin/mate}
run() {  # task algorithm steps
  dir="$OUT/$1-$2"
  if [ -f "$dir/summary.json" ]; then
    echo "$dir: finished"
  elif [ -d "$dir" ]; then
    "$MATE" train --resume "$dir" --no-progress
  else
    "$MATE" train --task "$1" --algorithm "$2" --steps "$3" --seed 0 --eval-interval 50k --eval-episodes 8 \
      --probe-episodes 32 --log-interval 5k --save-seconds 120 --no-tensorboard --no-progress --run-dir "$dir"
  fi
}
run rware-tiny-2ag mix-mate 200k
run lbf-8x8-2p-2f ind-mate 200k
run rware-corridor-2ag mix-mate 200k
