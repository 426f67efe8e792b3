#!/usr/bin/env bash
# Mix-MATE's lag (issue "The whole of Table 1", item 4): Mix-MATE on rware-tiny-2ag, 3M steps,
# seeds 0-2, under the reference profile and under the paper profile with each Mix-specific switch
# flipped alone (mixture_kl, mixer_architecture, mixer_training, recon_reduction). The paper-profile
# Mix-MATE and MAA2C baselines are the 5M runs on record (docs/results/curves/rware.csv; a run's
# first 3M steps do not depend on its budget: constant learning rates, no schedule).
# Runs go seed-major, WORKERS (default: CPU count) at a time; run again to continue: finished runs
# are left alone, interrupted ones resume from their checkpoints. Then summarise.py writes the
# curves (curves-<setting>.csv) and summary.md.
# Usage: docs/results/mix-lag/run.sh [OUT]   (default out/mix-lag)
set -euo pipefail
cd "$(dirname "$0")/../../.."
OUT=${1:-out/mix-lag}
export OUT MATE=${MATE:-.venv/bin/mate}
WORKERS=${WORKERS:-$(nproc)}
SEEDS=${SEEDS:-0 1 2}
SETTINGS="reference mixture_kl mixer_architecture mixer_training recon_reduction"
one() {  # one SETTING SEED
  local name=$1 seed=$2 flags
  case "$name" in
    reference) flags="--profile reference" ;;
    mixture_kl) flags="--mixture-kl per_agent" ;;
    mixer_architecture) flags="--mixer-architecture mlp" ;;
    mixer_training) flags="--mixer-training none" ;;
    recon_reduction) flags="--recon-reduction mean" ;;
    *) echo "unknown setting $name" >&2; return 2 ;;
  esac
  local dir="$OUT/$name/seed$seed"
  if [ -f "$dir/summary.json" ]; then
    echo "$dir: finished"
  elif [ -f "$dir/config.json" ]; then
    "$MATE" train --resume "$dir" --no-progress
  else
    # shellcheck disable=SC2086  # the flags are separate words
    "$MATE" train --task rware-tiny-2ag --algorithm mix-mate --steps 3M --seed "$seed" $flags \
      --eval-interval 500k --log-interval 50k --no-tensorboard --no-progress --run-dir "$dir"
  fi
}
export -f one
for seed in $SEEDS; do
  for name in $SETTINGS; do echo "$name $seed"; done
done | xargs -P "$WORKERS" -L 1 bash -c 'one "$0" "$1"'
