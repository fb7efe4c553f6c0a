#!/usr/bin/env bash
# CalliRewrite (baselines/callirewrite): train the SAC refinement policy on font strokes of
# non-test characters, export its actor to baselines/callirewrite/policy.safetensors, then
# measure refined vs coarse-only /m IoU on held-out font strokes (paired, bootstrap 95%).
# Needs `callibench data prepare` (stroke data and the script sets, whose characters are
# kept out) and the `callirewrite` extra (pip install -c constraints.txt -e '.[callirewrite]').
# Run from the repository root; MINUTES bounds the training wall time (default 40, niced).
#   bash scripts/train_callirewrite.sh            # 40 min on 2 shared cores here
#   STEPS=1500000 MINUTES=100000 bash scripts/train_callirewrite.sh   # the original's 1.5 M steps
set -euo pipefail
PY=${PY:-.venv/bin/python}
STEPS=${STEPS:-200000}
MINUTES=${MINUTES:-40}
LOG=${LOG:-/tmp/callirewrite_train.log}
nice -n 10 "$PY" -m callibench.baselines.callirewrite.train --steps "$STEPS" --max-minutes "$MINUTES" \
  --chars 300 --held-out 60 --seed 0 --log "$LOG"
nice -n 10 "$PY" -m callibench.baselines.callirewrite.evaluate_refinement --chars 60 \
  --out baselines/callirewrite/refinement_eval.json
