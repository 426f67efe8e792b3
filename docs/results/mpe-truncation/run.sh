#!/usr/bin/env bash
# MAA2C on mpe-navigation-pen1, 400k steps, under five settings: the paper profile with time-limit
# truncations bootstrapped (its default on MPE until 2026-12-20); the same without reward
# standardisation; truncations not bootstrapped (the default since); the released return-mask
# offset; the reference profile (seed 0; the first and third also seeds 1 and 2). Then the
# mean training-episode return (sum over agents) per 50k window of each run. About 20 minutes on
# one core. Finished runs are left alone.
# Usage: docs/results/mpe-truncation/run.sh [OUT]   (default out/mpe-truncation)
set -euo pipefail
cd "$(dirname "$0")/../../.."
OUT=${1:-out/mpe-truncation}
MATE=${MATE:-.venv/bin/mate}
declare -A SETTINGS=(
  [bootstrap-truncation]="--bootstrap-truncation"
  [no-standardise]="--no-standardise-rewards --bootstrap-truncation"
  [no-bootstrap-truncation]="--no-bootstrap-truncation"
  [mask-offset-0]="--returns-mask-offset 0 --bootstrap-truncation"
  [reference]="--profile reference"
)
RUNS=(bootstrap-truncation:0 no-standardise:0 no-bootstrap-truncation:0 mask-offset-0:0 reference:0
  bootstrap-truncation:1 bootstrap-truncation:2 no-bootstrap-truncation:1 no-bootstrap-truncation:2)
for run in "${RUNS[@]}"; do
  name=${run%:*} seed=${run#*:}
  dir="$OUT/$name-s$seed"
  if [ ! -f "$dir/summary.json" ]; then
    rm -rf "$dir"
    # shellcheck disable=SC2086  # the settings are separate words
    "$MATE" train --task mpe-navigation-pen1 --algorithm maa2c --steps 400k --seed "$seed" ${SETTINGS[$name]} \
      --eval-interval 0 --no-tensorboard --no-progress --run-dir "$dir"
  fi
done
.venv/bin/python - "$OUT" "${RUNS[@]}" <<'PY'
import csv, sys
from pathlib import Path
out = Path(sys.argv[1])
print("| setting | seed | " + " | ".join(f"{50 * k}–{50 * (k + 1)}k" for k in range(8)) + " |")
print("|---|---:|" + "---:|" * 8)
for run in sys.argv[2:]:
    name, seed = run.split(":")
    windows = [[] for _ in range(8)]
    for row in csv.DictReader(open(out / f"{name}-s{seed}" / "episodes.csv")):
        windows[min((int(row["step"]) - 1) // 50_000, 7)].append(float(row["return"]))
    print(f"| {name} | {seed} | " + " | ".join(f"{sum(w) / len(w):.1f}" for w in windows) + " |")
PY
