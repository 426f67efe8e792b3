#!/usr/bin/env bash
# Why fine-tuning transfers on bpush-small-2ag -> bpush-medium-2ag here and less so in the paper:
# the fine-tune baseline's testing phase (fine-tuning seed 0 unless named) under changes to the default (`paper` profile:
# target critics restored, Adam started fresh, entropy 1e-4 as published for the BPUSH fine-tune runs):
#   released-loading              target critics left random and the MAA2C Adam state restored, as the
#                                 released code does (2M steps)
#   entropy-0.01                  the entropy coefficient of the MATE runs (0.01) instead of 1e-4 (2M)
#   released-loading-entropy-0.01 both, as the released code fine-tunes the MATE runs (1M)
#   random-targets                only the target critics left random (1M)
#   restored-adam                 only the Adam state restored (1M)
#   released-loading-s1/-s2, default-s1/-s2   the first and the default again with fine-tuning seeds 1
#                                 and 2 (same source), to see how often the collapse comes (1M each)
#   src1-entropy-0.01, src1-default-s3, src1-entropy-0.01-s3   from the seed-1 source, whose Table-1
#                                 fine-tune run (seed 1, entropy 1e-4) breaks down after 4M steps: the same
#                                 run with entropy 0.01, and fine-tuning seed 3 with 1e-4 and with 0.01 (10M each)
#   src2-default-s3               the seed-2 source (its Table-1 run holds) with fine-tuning seed 3 (10M)
# The source is the MAA2C training run of the `bpush` block, seed 0 unless named (runs/paper/curves/...
# when it exists, else trained here: 5M steps, 12-25 minutes on one core; it matches the record bit for
# bit). Then 100k-step windows of each probe beside the default's testing phase from ../curves/bpush.csv
# (the 10M probes: 1M-step windows, beside the Table-1 run of their source's seed, and their policy entropy
# per 1M-step window from each run's metrics.csv where the run folder is on this machine).
# About 5-8 minutes per 1M steps on one core. Finished runs are left alone.
# Usage: docs/results/bpush-finetune-loading/run.sh [OUT]   (default out/bpush-finetune-loading)
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
cd "$HERE/../../.."
OUT=${1:-out/bpush-finetune-loading}
MATE=${MATE:-.venv/bin/mate}
source_run() {  # source_run SEED: the MAA2C training run of the `bpush` block at SEED (trained here if missing)
  local src=runs/paper/curves/train/bpush-small-2ag/fine-tune/seed$1
  if [ ! -f "$src/summary.json" ]; then
    src="$OUT/source/train/bpush-small-2ag/fine-tune/seed$1"
    [ -f "$src/summary.json" ] || "$MATE" grid --rows bpush-small-2ag/bpush-medium-2ag --methods fine-tune --phases train \
      --train-steps 5M --out "$OUT/source" --seed-list "$1" --workers 1 --no-tensorboard --no-progress \
      --eval-interval 500k --log-interval 50k >&2
  fi
  echo "$src"
}
RELEASED="--no-finetune-load-targets --finetune-load-optimiser"
declare -A SETTINGS=(
  [released-loading]="--entropy-coef 1e-4 $RELEASED"
  [entropy-0.01]="--entropy-coef 0.01"
  [released-loading-entropy-0.01]="--entropy-coef 0.01 $RELEASED"
  [random-targets]="--entropy-coef 1e-4 --no-finetune-load-targets"
  [restored-adam]="--entropy-coef 1e-4 --finetune-load-optimiser"
  [default]="--entropy-coef 1e-4"
)
# name:setting:steps:seed[:source seed, default 0]
RUNS=(released-loading:released-loading:2M:0 entropy-0.01:entropy-0.01:2M:0
  released-loading-entropy-0.01:released-loading-entropy-0.01:1M:0 random-targets:random-targets:1M:0
  restored-adam:restored-adam:1M:0 released-loading-s1:released-loading:1M:1 default-s1:default:1M:1
  released-loading-s2:released-loading:1M:2 default-s2:default:1M:2
  src1-entropy-0.01:entropy-0.01:10M:1:1 src1-default-s3:default:10M:3:1 src1-entropy-0.01-s3:entropy-0.01:10M:3:1
  src2-default-s3:default:10M:3:2)
NAMES=()
for run in "${RUNS[@]}"; do
  IFS=: read -r name setting steps seed src <<<"$run"
  NAMES+=("$name")
  dir="$OUT/$name"
  if [ ! -f "$dir/summary.json" ]; then
    rm -rf "$dir"
    # shellcheck disable=SC2086  # the settings are separate words
    "$MATE" fine-tune --from "$(source_run "${src:-0}")" --task bpush-medium-2ag --steps "$steps" --seed "$seed" ${SETTINGS[$setting]} \
      --eval-interval 500k --log-interval 50k --no-tensorboard --no-progress --run-dir "$dir"
  fi
  "$MATE" curves "$dir" --points "${steps%M}0" --out "$OUT/$name.csv" >/dev/null  # 100k-step windows (committed in curves/)
done
.venv/bin/python - "$OUT" "$HERE/../curves/bpush.csv" "${NAMES[@]}" <<'PY'
import csv, sys
from pathlib import Path
out, record = Path(sys.argv[1]), sys.argv[2]
def windows(path, **match):
    rows = [r for r in csv.DictReader(open(path)) if all(r[k] == v for k, v in match.items())]
    return {int(r["step"]): float(r["return"]) for r in rows}
def table(runs, steps, label):
    print("| run | " + " | ".join(label(s) for s in steps) + " |")
    print("|---|" + "---:|" * len(steps))
    for name, w in runs.items():
        print(f"| {name} | " + " | ".join(f"{w[s]:.2f}" if s in w else "" for s in steps) + " |")
on_record = lambda seed: windows(record, phase="finetuning", method="fine-tune", seed=seed, test_task="bpush-medium-2ag")
short = {"default (on record)": on_record("0")}
long = {f"Table-1 fine-tune, seed {seed} (on record)": on_record(seed) for seed in ("1", "2")}
for name in sys.argv[3:]:
    w = windows(out / f"{name}.csv")
    (long if max(w, default=0) > 2_000_000 else short)[name] = w
table(short, [100_000 * k for k in range(1, 21)], lambda s: f"{s // 1000}k")
print()
table(long, [1_000_000 * k for k in range(1, 11)], lambda s: f"{s // 1_000_000}M")
def entropy(run_dir):  # mean of the agents' logged policy entropy in each 1M-step window (metrics.csv, not committed)
    path = Path(run_dir) / "metrics.csv"
    if not path.exists():
        return None
    sums = {}
    for r in csv.DictReader(open(path)):
        if r["key"].endswith("/entropy"):
            end = ((int(float(r["step"])) - 1) // 1_000_000 + 1) * 1_000_000
            total, n = sums.get(end, (0.0, 0))
            sums[end] = (total + float(r["value"]), n + 1)
    return {end: total / n for end, (total, n) in sums.items()}
table_runs = Path("runs/paper/curves/test/bpush-small-2ag--bpush-medium-2ag/fine-tune")
entropies = {f"Table-1 fine-tune, seed {seed}": entropy(table_runs / f"seed{seed}") for seed in ("1", "2")}
entropies.update({name: entropy(out / name) for name in long if not name.startswith("Table-1")})
print("\npolicy entropy, mean of the agents in the 1M-step window ending at each column (nats):")
table({k: v for k, v in entropies.items() if v is not None}, [1_000_000 * k for k in range(1, 11)], lambda s: f"{s // 1_000_000}M")
PY
