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
  rm -rf leaderboard/results leaderboard/figures
  $CB evaluate --method skeleton --split collected --protocol m --data "$DATA" --out leaderboard/results --quiet
  $CB evaluate --method skeleton --split collected --protocol s --data "$DATA" --out leaderboard/results --quiet
  $CB evaluate --method skeleton --split collected --protocol s --calibration callirewrite --data "$DATA" --out leaderboard/results --quiet
  $CB evaluate --method oracle   --split collected --protocol s --data "$DATA" --out leaderboard/results --quiet
  $CB check-results leaderboard/results
fi
$CB leaderboard --results leaderboard/results --write leaderboard --plot leaderboard/iou.png --metric iou \
  --figures leaderboard/figures
