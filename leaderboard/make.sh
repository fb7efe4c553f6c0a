#!/usr/bin/env bash
# Regenerate the committed leaderboard: result rows under leaderboard/results/, the tables
# (README.md, leaderboard.tex, index.html, leaderboard.csv), iou.png and figures/.
# Run from the repository root:  bash leaderboard/make.sh [--rerun]
# Without --rerun only the tables and figures are rebuilt from the committed rows (never
# rerunning methods). Data: the 15-log demo root (synthetic), written on first use to
# $CALLIBENCH_DATA/demo or ~/.cache/callibench/demo.
set -euo pipefail
CB=${CB:-callibench}
PY=${PY:-python}
if [[ "${1:-}" == "--rerun" ]]; then
  DATA=$($PY -c "from callibench.evaluate import demo_data_root; print(demo_data_root())")
  # Only the runs made here: rows written by others (Table I forward rows, Table IV robot rows) stay.
  for run in skeleton__callibench-demo__collected__m skeleton__callibench-demo__collected__s__sim \
             skeleton__callibench-demo__collected__s__callirewrite oracle__callibench-demo__collected__s; do
    rm -rf "leaderboard/results/$run.jsonl" "leaderboard/results/$run.predictions"
  done
  $CB evaluate --method skeleton --split collected --protocol m --data "$DATA" --out leaderboard/results --quiet
  $CB evaluate --method skeleton --split collected --protocol s --data "$DATA" --out leaderboard/results --quiet
  $CB evaluate --method skeleton --split collected --protocol s --calibration callirewrite --data "$DATA" --out leaderboard/results --quiet
  $CB evaluate --method oracle   --split collected --protocol s --data "$DATA" --out leaderboard/results --quiet
  R=leaderboard/results
  $CB check-results $R/skeleton__callibench-demo__collected__m.jsonl $R/skeleton__callibench-demo__collected__s__sim.jsonl \
    $R/skeleton__callibench-demo__collected__s__callirewrite.jsonl $R/oracle__callibench-demo__collected__s.jsonl
fi
$CB leaderboard --results leaderboard/results --write leaderboard --plot leaderboard/iou.png --metric iou \
  --figures leaderboard/figures
