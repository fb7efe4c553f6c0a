#!/usr/bin/env bash
# CalliMaster's stroke predictor g_phi: Stage II + Stage III (small config, CPU), then the
# per-stage evaluation on held-out strokes. Run from the repository root:
#
#   ROOT=/work/data/synth-n1000-v1 bash scripts/train_callimaster_stroke.sh
#
# ROOT: a CalliTraj-synth root (CalliTraj-synth is synthetic). PLANNED_N: set to the root's
# --n while it is still being built (its split is then computed from the seed's plan).
# RUNS: resumable training state (default runs/callimaster-stroke; not committed).
# The weights land in baselines/callimaster/weights/stage{2,3}-$CONFIG/, the evaluation in
# baselines/callimaster/results/. A rerun resumes a killed stage from its last checkpoint.
set -euo pipefail
PY=${PY:-python}
ROOT=${ROOT:?set ROOT to a CalliTraj-synth root}
CONFIG=${CONFIG:-small}
RUNS=${RUNS:-runs/callimaster-stroke}
DEVICE=${DEVICE:-cpu}
PLAN=()
if [[ -n "${PLANNED_N:-}" ]]; then PLAN=(--planned-n "$PLANNED_N"); fi
mkdir -p "$RUNS"
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
nice -n 10 "$PY" -m callibench.baselines.callimaster.train --config "$CONFIG" --root "$ROOT" "${PLAN[@]}" \
    --run-dir "$RUNS" --device "$DEVICE" --log "$RUNS/train.log"
nice -n 10 "$PY" -m callibench.baselines.callimaster.eval_stroke --config "$CONFIG" --root "$ROOT" "${PLAN[@]}" \
    --n-synth "${N_SYNTH:-60}" --n-font "${N_FONT:-100}"
