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
# the `reference` profile (the released code's behaviour) on two LBF rows, where affordable
$MATE grid --rows lbf-8x8-2p-2f/lbf-10x10-2p-2f-coop lbf-8x8-2p-2f/lbf-15x15-2p-4f --profile reference \
  --train-steps 150k --test-steps 150k --out "$OUT/repro-lbf-reference" "${COMMON[@]}"
for block in lbf bpush lbf-reference; do
  $MATE report "$OUT/repro-$block" --out "docs/results/$block" --compare docs/results/paper-table1.csv \
    --bootstrap-samples 100000 --title "Reduced-budget reproduction: $block rows of Table 1"
done
# The embedding analysis (docs/results/analysis/): seed-0 teams trained on lbf-8x8-2p-2f.
cargo build --release -p mate-cli
for m in cen-mate mix-mate; do
  $MATE export "$OUT/repro-lbf/train/lbf-8x8-2p-2f/$m/seed0" --out "$OUT/bundles/lbf2p-$m"
done
TASKS=(lbf-8x8-2p-2f lbf-10x10-2p-2f-coop lbf-15x15-2p-4f lbf-15x15-2p-2f-pen)
FILES=(); TASK_ARGS=()
for t in "${TASKS[@]}"; do
  target/release/mate-rt embed "$OUT/bundles/lbf2p-cen-mate" --task "$t" --episodes 8 --seed 0 --greedy --out "$OUT/analysis/cen-$t.csv"
  FILES+=("$OUT/analysis/cen-$t.csv"); TASK_ARGS+=(--task "$t")
done
$MATE tsne "${FILES[@]}" "${TASK_ARGS[@]}" --per step --out docs/results/analysis --name tsne-cen-mate-lbf
$MATE analyse "$OUT/bundles/lbf2p-mix-mate" --task lbf-15x15-2p-4f --episodes 8 --seed 0 --out "$OUT/analysis/mix"
cp "$OUT/analysis/mix/mixing.png" docs/results/analysis/mixing-mix-mate-lbf-15x15-2p-4f.png
cp "$OUT/analysis/mix/mixing.pdf" docs/results/analysis/mixing-mix-mate-lbf-15x15-2p-4f.pdf
# When does BPUSH start to learn? One longer MAA2C run on the training task (2M steps).
$MATE train --task bpush-small-2ag --algorithm maa2c --steps 2M --seed 0 --lr 3e-4 \
  --run-dir "$OUT/bpush-long/fine-tune/seed0" --no-tensorboard --no-progress --eval-interval 500k
