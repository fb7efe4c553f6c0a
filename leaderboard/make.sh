#!/usr/bin/env bash
# Regenerate the committed leaderboard: result rows under leaderboard/results/ and the tables.
# Run from the repository root:  bash leaderboard/make.sh [--rerun]
# Without --rerun only the tables are rebuilt from the committed rows (never rerunning methods).
# Data: the built-in data (for now the demo root, synthetic), written on first use to
# $CALLIBENCH_DATA/demo or ~/.cache/callibench/demo.
set -euo pipefail
CB=${CB:-callibench}
if [[ "${1:-}" == "--rerun" ]]; then
  rm -rf leaderboard/results
  $CB evaluate --method skeleton --split collected --protocol m --out leaderboard/results --quiet
  $CB evaluate --method skeleton --split collected --protocol s --out leaderboard/results --quiet
  $CB evaluate --method oracle   --split collected --protocol s --out leaderboard/results --quiet
fi
$CB leaderboard leaderboard/results --format md   --out leaderboard/README.md
$CB leaderboard leaderboard/results --format tex  --out leaderboard/leaderboard.tex
$CB leaderboard leaderboard/results --format html --out leaderboard/index.html
$CB leaderboard leaderboard/results --format csv  --out leaderboard/leaderboard.csv --plot leaderboard/iou.png --metric iou
