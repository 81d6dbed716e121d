#!/usr/bin/env bash
# The reproduction on a SLURM cluster, as two job arrays and a report: the main jobs first (they save the models
# the others reuse), then the others once every main job succeeded, then the report of whatever finished.
#
#   SCALE        the scale (default paper)
#   OUT          the results folder, on a file system every node shares (default /shared/bcql-paper)
#   EXPERIMENTS  some experiments only, e.g. "main lambda" (default all)
#   SBATCH_FLAGS what each array task asks for (default one GPU, 4 cores, 24 hours)
#   MINARI_DATASETS_PATH  the datasets' root, shared too (default /shared/minari)
set -euo pipefail
SCALE="${SCALE:-paper}"
OUT="${OUT:-/shared/bcql-paper}"
SBATCH_FLAGS="${SBATCH_FLAGS:---gres=gpu:1 --cpus-per-task=4 --time=24:00:00}"
export MINARI_DATASETS_PATH="${MINARI_DATASETS_PATH:-/shared/minari}"
REPRODUCE="python -m sb3_bcql.reproduce --scale $SCALE --out $OUT${EXPERIMENTS:+ --experiments $EXPERIMENTS}"

$REPRODUCE --prepare  # the datasets, built once here before any array task needs them
N=$($REPRODUCE --list | wc -l)
M=$($REPRODUCE --list | cut -f2 | grep -c "^main/" || true)  # the main jobs are listed first
RUN="$REPRODUCE --job \$SLURM_ARRAY_TASK_ID"
AFTER=""
if [ "$M" -gt 0 ]; then
    # shellcheck disable=SC2086  # SBATCH_FLAGS is several flags
    FIRST=$(sbatch --parsable --array=0-$((M - 1)) $SBATCH_FLAGS --wrap "$RUN")
    AFTER="--dependency=afterok:$FIRST"
fi
LAST="${FIRST:-}"
if [ "$N" -gt "$M" ]; then
    # shellcheck disable=SC2086
    LAST=$(sbatch --parsable $AFTER --array=$M-$((N - 1)) $SBATCH_FLAGS --wrap "$RUN")
fi
sbatch --parsable --dependency=afterany:"$LAST" --wrap "$REPRODUCE --report"
