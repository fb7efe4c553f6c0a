#!/usr/bin/env bash
# One leaderboard run as a Slurm job array: array task i of n runs shard i/n of the given
# `callibench evaluate` (or `callibench replay --method`) command into its own results file
# (<out>/<method>__...__shard-i-of-n.jsonl); merge the shards when the array is done.
#
#   sbatch --array=0-15 scripts/slurm_leaderboard.sh OUT_DIR evaluate --method skeleton \
#          --split collected --protocol s --data /data/callitraj-synth-n1000-seed0-v1.0
#   # after the array (e.g. sbatch --dependency=afterok:<jobid> ...), in OUT_DIR:
#   .venv/bin/callibench merge-results OUT_DIR/merged/<name>.jsonl OUT_DIR/<name>__shard-*-of-16.jsonl
#
# Each task is one process with --workers ${CALLIBENCH_TASK_WORKERS:-$SLURM_CPUS_PER_TASK:-1}
# (ask for cores with --cpus-per-task); a task that is requeued or rerun resumes its own file.
# The rows of every shard carry the same settings hashes, so merge-results refuses a mix.
#SBATCH --job-name=callibench-leaderboard
#SBATCH --cpus-per-task=4
#SBATCH --mem=8G
#SBATCH --time=04:00:00
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail

if [ "$#" -lt 2 ]; then
  echo "usage: sbatch --array=0-(N-1) $0 OUT_DIR evaluate|replay ARGS... (no --out, --shard or --workers)" >&2
  exit 2
fi
out_dir=$1; shift
: "${SLURM_ARRAY_TASK_ID:?run this under sbatch --array=0-(N-1)}"
n=${SLURM_ARRAY_TASK_COUNT:?run this under sbatch --array=0-(N-1)}
i=$SLURM_ARRAY_TASK_ID
if [ "${SLURM_ARRAY_TASK_MIN:-0}" != 0 ] || [ "${SLURM_ARRAY_TASK_STEP:-1}" != 1 ]; then
  echo "the array must be --array=0-(N-1) with step 1 (task ids are the shard numbers)" >&2
  exit 2
fi
workers=${CALLIBENCH_TASK_WORKERS:-${SLURM_CPUS_PER_TASK:-1}}
repo=${CALLIBENCH_REPO:-$(cd "$(dirname "$0")/.." && pwd)}
mkdir -p "$out_dir"
exec "$repo/.venv/bin/callibench" "$@" --out "$out_dir" --shard "$i/$n" --workers "$workers" --quiet
