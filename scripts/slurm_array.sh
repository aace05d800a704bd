#!/usr/bin/env bash
# One shard of a detumble study per task of a Slurm job array.
#
#   sbatch --array=0-(N-1) [--cpus-per-task=T] scripts/slurm_array.sh STUDY.toml RESULTS_DIR [run options]
#
# Task K of N runs `detumble run STUDY --out RESULTS_DIR --shard K/N`: every task
# writes its own runs/shard-K-of-N/ chunks into the same (shared) results folder,
# which then reads as one table and equals a single-machine run. N is the array
# size (SLURM_ARRAY_TASK_COUNT, or MAX - MIN + 1); override with DETUMBLE_SHARDS.
# The array must be 0..N-1. Threads per task: SLURM_CPUS_PER_TASK (default 1).
# The binary: DETUMBLE_BIN (default `detumble` on PATH). Resubmitting the same array
# resumes unfinished shards. Exit code: detumble's (0 ok, 3 = some run not ok, ...).
#SBATCH --job-name=detumble-study
#SBATCH --cpus-per-task=1
set -euo pipefail
if [ $# -lt 2 ]; then
    echo "usage: sbatch --array=0-(N-1) $0 STUDY.toml RESULTS_DIR [detumble run options]" >&2
    exit 2
fi
study=$1
out=$2
shift 2
k=${SLURM_ARRAY_TASK_ID:?SLURM_ARRAY_TASK_ID is not set: submit with sbatch --array=0-(N-1)}
min=${SLURM_ARRAY_TASK_MIN:-0}
max=${SLURM_ARRAY_TASK_MAX:-$k}
n=${DETUMBLE_SHARDS:-${SLURM_ARRAY_TASK_COUNT:-$((max - min + 1))}}
if [ -z "${DETUMBLE_SHARDS:-}" ] && [ "$min" != 0 ]; then
    echo "the array must start at 0 (got --array=$min-$max); or set DETUMBLE_SHARDS" >&2
    exit 2
fi
bin=${DETUMBLE_BIN:-detumble}
threads=${SLURM_CPUS_PER_TASK:-1}
echo "detumble shard $k/$n on $(hostname): $study → $out ($threads threads)" >&2
exec "$bin" run "$study" --out "$out" --shard "$k/$n" --threads "$threads" "$@"
