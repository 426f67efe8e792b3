#!/usr/bin/env bash
# The reproduction at the paper's budgets (issue: "Reproduction at the paper's budgets").
# Every block is a resumable `mate grid`: run the same command again to continue after an
# interruption; finished runs are skipped. Then `mate curves` rebuilds docs/results/curves/*.csv
# from whatever has run so far (unfinished runs contribute their rows so far).
#   docs/results/paper-budget.sh curves        training-phase curves, 5M steps, 3 seeds, default profile:
#                                              MAA2C (the fine-tune method's training phase) and the three
#                                              MATE variants on lbf-8x8-2p-2f, lbf-8x8-4p-4f, bpush-small-2ag,
#                                              mpe-navigation-pen1, rware-tiny-2ag
#   docs/results/paper-budget.sh reference     MAA2C under --profile reference on the same tasks, 5M, 3 seeds
#   docs/results/paper-budget.sh bpush         Table 1 BPUSH small -> medium, five methods, N_train 5M, N_test 10M
#   docs/results/paper-budget.sh rware         Table 1 RWARE tiny-2ag -> small-2ag, five methods, 5M / 5M
#   docs/results/paper-budget.sh table1-lbf    Table 1, the six LBF rows, five methods, N_train 5M, N_test 5M (the paper's)
#   docs/results/paper-budget.sh table1-bpush  Table 1, the four BPUSH rows, N_train 5M (the paper's), N_test 10M (paper: 20M)
#   docs/results/paper-budget.sh table1-mpe    Table 1, the two MPE rows, N_train 10M, N_test 10M (the paper's N_test: 25M)
#   docs/results/paper-budget.sh table1-rware  Table 1, the six RWARE rows, N_train 10M, N_test 10M (paper: 25M/50M and 25M/50M)
#                                              (the table1-* blocks: issue "The whole of Table 1"; LBF and BPUSH share the
#                                              `curves` grid folder, whose training runs they reuse; MPE and RWARE at 10M
#                                              share $OUT/table1-10M)
#   docs/results/paper-budget.sh all           all four, one seed at a time (seed 0 of every block first: curves,
#                                              reference, bpush, rware), exporting after each seed: the one
#                                              command to continue the reproduction (a grid that fails or is
#                                              stopped stops it; run it again to continue)
#   docs/results/paper-budget.sh export        write docs/results/curves/<domain>.csv (and <domain>-diagnostics.csv)
#                                              from the runs so far, and write each run's record (`mate record`:
#                                              config.json, summary.json, eval.csv; a training run's source.pt)
#                                              to docs/results/runs/
#   docs/results/paper-budget.sh report        docs/results/paper-budget/<domain>/ (report.md, figures, results.json)
#                                              and docs/results/paper-budget/table1/ (all domains: the whole table)
#                                              from the committed curve files alone (no run folders needed)
# WORKERS (default: CPU count) sets the parallel runs; OUT (default runs/paper) the output root; SEEDS
# (default "0 1 2") the seeds.
# Every grid passes --on-record docs/results/runs/<grid>: runs finished on record (committed by `export`) are
# not run again on a new machine. A training run a fine-tuning phase still needs runs again unless its
# trained weights (source.pt, committed by `export` since 2026-12-25) are on record: then the grid restores them.
# curves, bpush and rware share one grid folder ($OUT/curves): the Table-1 rows' training phases are
# the curves' training runs (same task, method, seed, budget and settings), so each runs once; the
# rows bring their own N_test (grid.json records it per row).
set -euo pipefail
SELF="$(cd "$(dirname "$0")" && pwd)/$(basename "$0")"
cd "$(dirname "$0")/../.."
MATE="${MATE:-.venv/bin/mate}"
OUT="${OUT:-runs/paper}"
WORKERS="${WORKERS:-$(nproc)}"
SEEDS="${SEEDS:-0 1 2}"  # the seeds of every block (`all` takes them one at a time)
COMMON=(--workers "$WORKERS" --no-tensorboard --no-progress --eval-interval 500k --log-interval 50k)
# the grid runs seed-major and in this row order: each domain's first seed before the second LBF task
ROWS=(lbf-8x8-2p-2f/lbf-10x10-2p-2f-coop bpush-small-2ag/bpush-medium-2ag mpe-navigation-pen1/mpe-navigation-pen5
  rware-tiny-2ag/rware-small-2ag lbf-8x8-4p-4f/lbf-10x10-4p-2f-coop)
RECORD=docs/results/runs  # what `export` commits of each finished run, in the grids' layout
record() {  # record GRID_DIR: the --on-record option of a grid into $OUT/GRID_DIR (none while nothing is on record)
  if [ -d "$RECORD/$1" ]; then echo "--on-record $RECORD/$1"; fi
}
block() {  # block NAME SEED...
  local name=$1; shift
  local seeds=(--seed-list "$@")
  case "$name" in
    curves)
      "$MATE" grid --rows "${ROWS[@]}" --methods fine-tune ind-mate cen-mate mix-mate --phases train --train-steps 5M \
        --out "$OUT/curves" $(record curves) "${seeds[@]}" "${COMMON[@]}" ;;
    reference)
      "$MATE" grid --rows "${ROWS[@]}" --methods fine-tune --phases train --train-steps 5M --profile reference \
        --out "$OUT/curves-reference" $(record curves-reference) "${seeds[@]}" "${COMMON[@]}" ;;
    bpush)
      "$MATE" grid --rows bpush-small-2ag/bpush-medium-2ag --train-steps 5M --test-steps 10M --out "$OUT/curves" \
        $(record curves) "${seeds[@]}" "${COMMON[@]}" ;;
    rware)
      "$MATE" grid --rows rware-tiny-2ag/rware-small-2ag --train-steps 5M --test-steps 5M --out "$OUT/curves" \
        $(record curves) "${seeds[@]}" "${COMMON[@]}" ;;
    table1-lbf)
      "$MATE" grid --rows lbf --train-steps 5M --test-steps 5M --out "$OUT/curves" $(record curves) "${seeds[@]}" "${COMMON[@]}" ;;
    table1-bpush)
      "$MATE" grid --rows bpush --train-steps 5M --test-steps 10M --out "$OUT/curves" $(record curves) "${seeds[@]}" "${COMMON[@]}" ;;
    table1-mpe | table1-rware)
      "$MATE" grid --rows "${name#table1-}" --train-steps 10M --test-steps 10M --out "$OUT/table1-10M" $(record table1-10M) \
        "${seeds[@]}" "${COMMON[@]}" ;;
  esac
}
case "${1:-}" in
  curves | reference | bpush | rware | table1-lbf | table1-bpush | table1-mpe | table1-rware)
    # shellcheck disable=SC2086  # SEEDS is a list
    block "$1" $SEEDS ;;
  all)
    # every block, one seed at a time: a whole first seed of everything is on record before the second starts
    for seed in $SEEDS; do
      for name in curves reference bpush rware; do
        block "$name" "$seed"
      done
      "$SELF" export
    done ;;
  export)
    for domain in lbf bpush mpe rware; do
      runs=()
      for d in "$OUT"/curves/train/"$domain"-* "$OUT"/curves/test/"$domain"-* "$OUT"/curves-reference/train/"$domain"-* \
        "$OUT"/table1-10M/train/"$domain"-* "$OUT"/table1-10M/test/"$domain"-*; do
        [ -d "$d" ] && runs+=("$d")
      done
      if [ ${#runs[@]} -gt 0 ]; then
        # --merge: what the files record of runs not here (a new machine) or not as far along (a rerun) stays
        "$MATE" curves "${runs[@]}" --merge --out "docs/results/curves/$domain.csv" \
          --diagnostics "docs/results/curves/$domain-diagnostics.csv"
      fi
    done
    # each run's record (settings, summary, evaluations; a training run's trained weights), in the grid's layout:
    # `mate record` is its one writer (`mate grid --on-record` its reader)
    for grid_dir in curves curves-reference table1-10M; do
      if [ -d "$OUT/$grid_dir" ]; then "$MATE" record "$OUT/$grid_dir" --to "$RECORD/$grid_dir" | tail -n 1; fi
    done
    ;;
  report)
    for domain in lbf bpush mpe rware; do
      curves="docs/results/curves/$domain.csv"
      [ -f "$curves" ] || continue
      if "$MATE" report "$curves" "docs/results/curves/$domain-diagnostics.csv" --out "docs/results/paper-budget/$domain" \
        --compare docs/results/paper-table1.csv --bootstrap-samples 100000 --title "$domain at the paper's budgets (runs so far)" >/dev/null; then
        echo "wrote docs/results/paper-budget/$domain"
      else
        echo "no report for $domain yet (see the error above)"
      fi
    done
    # the whole of Table 1 in one report: every domain's rows against the paper's, the rows not run yet listed
    files=()
    for domain in lbf bpush mpe rware; do
      for f in "docs/results/curves/$domain.csv" "docs/results/curves/$domain-diagnostics.csv"; do [ -f "$f" ] && files+=("$f"); done
    done
    "$MATE" report "${files[@]}" --out docs/results/paper-budget/table1 --compare docs/results/paper-table1.csv \
      --bootstrap-samples 100000 --title "Table 1 at the paper's budgets (runs so far)" >/dev/null
    echo "wrote docs/results/paper-budget/table1" ;;
  *)
    sed -n '2,35p' "$SELF"; exit 2 ;;
esac
