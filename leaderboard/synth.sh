#!/usr/bin/env bash
# Rows of the committed leaderboard on a CalliTraj-synth root (synthetic data), then the tables.
# Run from the repository root:  bash leaderboard/synth.sh ROOT
# ROOT is built by:  callibench data synth --n 1000 --out ROOT --seed 0 --workers 2
# Old rows of the runs made here are removed first, so the results hold one run per line.
set -euo pipefail
ROOT=${1:?usage: bash leaderboard/synth.sh ROOT}
CB=${CB:-callibench}
PY=${PY:-python}
R=leaderboard/results
DS=$(basename "$(cd "$ROOT" && pwd)")
# Only the lines this script makes (the learned methods' lines of the same root are kept).
for m in centerline particle surrogate oracle skeleton; do rm -rf "$R"/"$m"__"$DS"__collected__*; done
# Table I (forward models on collected), with the fidelity summary of the shipped surrogate.
$PY scripts/table1_forward_models.py --data "$ROOT" --out "$R" --summary callibench/assets/surrogate/small/fidelity.json
# Tables II and III.
$CB evaluate --method oracle   --split collected --protocol s --data "$ROOT" --out "$R" --quiet
$CB evaluate --method skeleton --split collected --protocol m --data "$ROOT" --out "$R" --quiet
$CB evaluate --method skeleton --split collected --protocol s --data "$ROOT" --out "$R" --quiet
$CB evaluate --method skeleton --split collected --protocol s --calibration callirewrite --data "$ROOT" --out "$R" --quiet
# Table IV (robot replay on the default subset: the first 20 samples of collected; robot protocol 2
# inks what the arm executed with the sample's calligrapher's world brush, ink and paper).
$CB replay --method oracle   --split collected --data "$ROOT" --subset default --out "$R" --quiet
$CB replay --method skeleton --split collected --data "$ROOT" --subset default --out "$R" --quiet
$CB check-results "$R"/*__"$DS"__collected__{s,m,s__sim,s__callirewrite}.jsonl
bash leaderboard/make.sh
