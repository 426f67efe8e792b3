#!/usr/bin/env bash
# The reduced-budget reproduction of the BPUSH and LBF blocks of Table 1 (docs/results/README.md).
# Run from the repository root after `make setup`; resumable: run it again to continue.
#   LBF:   N_train = N_test = 150k (paper: 5M / 5M)
#   BPUSH: N_train = 150k, N_test = 450k (paper: 5M / 20M)
# Five methods x 3 seeds, profile `paper`, 2 local workers.
set -euo pipefail
MATE="${MATE:-.venv/bin/python -m mate}"
OUT="${OUT:-runs}"
COMMON=(--seeds 3 --workers 2 --no-tensorboard --no-progress --eval-interval 50k --save-interval 50k)
$MATE grid --rows lbf --train-steps 150k --test-steps 150k --out "$OUT/repro-lbf" "${COMMON[@]}"
$MATE grid --rows bpush --train-steps 150k --test-steps 450k --out "$OUT/repro-bpush" "${COMMON[@]}"
for block in lbf bpush; do
  $MATE report "$OUT/repro-$block" --out "docs/results/$block" --compare docs/results/paper-table1.csv \
    --bootstrap-samples 100000 --title "Reduced-budget reproduction: ${block^^} block of Table 1"
done
