#!/usr/bin/env bash
# MAA2C on mpe-navigation-pen1, seed 0, 400k steps, under five settings: the default (paper)
# profile; without reward standardisation; time-limit truncations not bootstrapped; the released
# return-mask offset; the reference profile. Then the mean training-episode return (sum over agents)
# per 50k window of each run. About 12 minutes on one core. Finished runs are left alone.
# Usage: docs/results/mpe-truncation/run.sh [OUT]   (default out/mpe-truncation)
set -euo pipefail
cd "$(dirname "$0")/../../.."
OUT=${1:-out/mpe-truncation}
MATE=${MATE:-.venv/bin/mate}
declare -A SETTINGS=(
  [default]=""
  [no-standardise]="--no-standardise-rewards"
  [no-bootstrap-truncation]="--no-bootstrap-truncation"
  [mask-offset-0]="--returns-mask-offset 0"
  [reference]="--profile reference"
)
for name in default no-standardise no-bootstrap-truncation mask-offset-0 reference; do
  dir="$OUT/$name"
  if [ ! -f "$dir/summary.json" ]; then
    rm -rf "$dir"
    # shellcheck disable=SC2086  # the settings are separate words
    "$MATE" train --task mpe-navigation-pen1 --algorithm maa2c --steps 400k --seed 0 ${SETTINGS[$name]} \
      --eval-interval 0 --no-tensorboard --no-progress --run-dir "$dir"
  fi
done
.venv/bin/python - "$OUT" <<'PY'
import csv, sys
from pathlib import Path
out = Path(sys.argv[1])
print("| setting | " + " | ".join(f"{50 * k}–{50 * (k + 1)}k" for k in range(8)) + " |")
print("|---|" + "---:|" * 8)
for name in ("default", "no-standardise", "no-bootstrap-truncation", "mask-offset-0", "reference"):
    windows = [[] for _ in range(8)]
    for row in csv.DictReader(open(out / name / "episodes.csv")):
        windows[min((int(row["step"]) - 1) // 50_000, 7)].append(float(row["return"]))
    print(f"| {name} | " + " | ".join(f"{sum(w) / len(w):.1f}" for w in windows) + " |")
PY
