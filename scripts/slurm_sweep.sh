#!/bin/bash
# A gait map too large for one machine as a SLURM job array: each array task solves one shard of
# the grid (qdz sweep --shard I/N) into a library of its own, then one dependent job merges the
# shards into one library (qdz library merge, which refuses shards of another config and points
# solved twice with different results).  Every step is resumable: resubmitting a failed or killed
# task resumes its shard (one writer per library: a second writer is refused, naming the holder).
#
# Submit (N shards, one GPU each; the merge waits for all of them):
#   CONFIG=configs/sweeps/frequency_clearance_64.yaml OUT=/scratch/$USER/fc64 N=8 \
#     bash scripts/slurm_sweep.sh submit
# or by hand:
#   jid=$(sbatch --parsable --array=0-7 --export=ALL,CONFIG=...,OUT=...,N=8 scripts/slurm_sweep.sh)
#   sbatch --dependency=afterok:$jid --export=ALL,CONFIG=...,OUT=...,N=8,STEP=merge \
#     scripts/slurm_sweep.sh
#
# OUT must be on a file system every node sees.  Shard I goes to $OUT/shards/I, the merged
# library to $OUT/merged; `qdz library $OUT/merged` summarises it (and lists failed points).
# Without warm starts each shard takes every N-th point of the grid (the costly points cluster,
# so this balances the tasks), and each point is the same solve as in a one-machine sweep; with
# warm starts a shard is a contiguous part of the grid and N is part of the library's identity.
#
#SBATCH --job-name=qdz-sweep
#SBATCH --gpus=1
#SBATCH --cpus-per-task=8
#SBATCH --time=04:00:00
#SBATCH --output=qdz-sweep-%A_%a.log
set -euo pipefail

CONFIG=${CONFIG:?set CONFIG to a sweep config}
OUT=${OUT:?set OUT to a shared directory}
N=${N:?set N to the number of shards}
QDZ=${QDZ:-qdz}
# One compilation cache for all tasks: the first task to compile a batch program stores it, the
# others read it back (minutes of compile each otherwise).
export QDZ_CACHE_DIR=${QDZ_CACHE_DIR:-$OUT/jax-cache}

case "${1:-${STEP:-shard}}" in
  submit)
    jid=$(sbatch --parsable --array="0-$((N - 1))" --export="ALL,CONFIG=$CONFIG,OUT=$OUT,N=$N" "$0")
    sbatch --dependency="afterok:$jid" --gpus=0 \
      --export="ALL,CONFIG=$CONFIG,OUT=$OUT,N=$N,STEP=merge" "$0"
    ;;
  shard)
    I=${SLURM_ARRAY_TASK_ID:?run as an array task (sbatch --array=0-$((N - 1)))}
    mkdir -p "$OUT/shards"
    "$QDZ" sweep "$CONFIG" --shard "$I/$N" --out "$OUT/shards/$I" --no-progress ${SWEEP_ARGS:-}
    ;;
  merge)
    shards=()
    for ((i = 0; i < N; i++)); do shards+=("$OUT/shards/$i"); done
    "$QDZ" library merge "${shards[@]}" --out "$OUT/merged"
    ;;
  *)
    echo "usage: $0 [submit|shard|merge]" >&2
    exit 2
    ;;
esac
