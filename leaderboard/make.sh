#!/usr/bin/env bash
# Regenerate the committed leaderboard: result rows under leaderboard/results/, the tables
# (README.md, leaderboard.tex, index.html, leaderboard.csv), iou.png and figures/.
# Run from the repository root:  bash leaderboard/make.sh [--rerun]
# Without --rerun only the tables and figures are rebuilt from the committed rows (never
# rerunning methods). --rerun first remakes the runs that need no CalliTraj-synth root: the
# demo root (15 synthetic logs, written on first use to $CALLIBENCH_DATA/demo or
# ~/.cache/callibench/demo) and the simulator-rendered runs on the font script sets, which
# are scans (callibench.data.fontdata.scans; /s under both calibrations on all 200 samples,
# robot replay in the CalliTraj-synth world on the default subset); the font /m runs draw no
# simulator ink and are kept, as are the <script>-clean lines (the clean renders, made before
# the sets became scans). The CalliTraj-synth rows come from leaderboard/synth.sh ROOT.
set -euo pipefail
CB=${CB:-callibench}
PY=${PY:-python}
if [[ "${1:-}" == "--rerun" ]]; then
  DATA=$($PY -c "from callibench.eval.splits import demo_data_root; print(demo_data_root())")
  # The runs made here are removed first, so the results hold one run per line.
  rm -rf leaderboard/results/*__callibench-demo__collected__*
  for s in regular running cursive clerical; do
    rm -rf leaderboard/results/skeleton__fonts__${s}__s__sim.* leaderboard/results/skeleton__fonts__${s}__s__callirewrite.* \
      leaderboard/results/skeleton__fonts__${s}__robot__sim.*
  done
  $CB evaluate --method skeleton --split collected --protocol m --data "$DATA" --out leaderboard/results --quiet
  $CB evaluate --method skeleton --split collected --protocol s --data "$DATA" --out leaderboard/results --quiet
  $CB evaluate --method skeleton --split collected --protocol s --calibration callirewrite --data "$DATA" --out leaderboard/results --quiet
  $CB evaluate --method oracle   --split collected --protocol s --data "$DATA" --out leaderboard/results --quiet
  $CB replay --method oracle   --split collected --data "$DATA" --subset default --out leaderboard/results --quiet
  $CB replay --method skeleton --split collected --data "$DATA" --subset default --out leaderboard/results --quiet
  for s in regular running cursive clerical; do
    $CB evaluate --method skeleton --split $s --protocol s --out leaderboard/results --quiet
    $CB evaluate --method skeleton --split $s --protocol s --calibration callirewrite --out leaderboard/results --quiet
    $CB replay --method skeleton --split $s --subset default --out leaderboard/results --quiet
  done
  R=leaderboard/results
  $CB check-results $R/skeleton__callibench-demo__collected__m.jsonl $R/skeleton__callibench-demo__collected__s__sim.jsonl \
    $R/skeleton__callibench-demo__collected__s__callirewrite.jsonl $R/oracle__callibench-demo__collected__s.jsonl
fi
$CB leaderboard --results leaderboard/results --write leaderboard --plot leaderboard/iou.png --metric iou \
  --figures leaderboard/figures
