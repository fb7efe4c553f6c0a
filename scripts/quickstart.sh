#!/usr/bin/env bash
# Quickstart: prepare the data, evaluate the built-in methods on the small built-in
# CalliTraj-synth configuration (24 synthetic samples, seed 0) and print the leaderboard
# of that run. Run from the repository root:  bash scripts/quickstart.sh
#
# 1. `callibench data prepare`: the stroke data the synthetic calligraphers write from and the
#    script test sets, whose characters CalliTraj-synth keeps out of its pool (fetched and
#    built once, then checksummed; a no-op when present).
# 2. The built-in data root: built on first use under $CALLIBENCH_DATA (default
#    ~/.cache/callibench) as callitraj-synth-n24-seed0-v<generator>; about 5 minutes on
#    2 cores, then cached.
# 3. oracle /s, skeleton /m and skeleton /s on the `collected` and `test` splits into
#    $RUNS (default runs/quickstart; runs/ is git-ignored by the runs/.gitignore written here).
#    A rerun resumes: finished samples are skipped.
# 4. `callibench check-results` and `callibench leaderboard` of that run.
set -euo pipefail
CB=${CB:-callibench}
PY=${PY:-python}
RUNS=${RUNS:-runs/quickstart}
mkdir -p runs "$RUNS"
[[ -f runs/.gitignore ]] || printf '# evaluation runs: never committed\n*\n' > runs/.gitignore
$CB data prepare --quiet
DATA=$($PY -c "from callibench.eval.splits import default_data_root; print(default_data_root())")
echo "data: $DATA"
for split in collected test; do
  $CB evaluate --method oracle   --split "$split" --protocol s --data "$DATA" --out "$RUNS" --quiet
  $CB evaluate --method skeleton --split "$split" --protocol m --data "$DATA" --out "$RUNS" --quiet
  $CB evaluate --method skeleton --split "$split" --protocol s --data "$DATA" --out "$RUNS" --quiet
done
$CB check-results "$RUNS"
$CB leaderboard --results "$RUNS"
