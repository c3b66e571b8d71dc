#!/bin/bash
# SLURM job for pydem. Usage:  sbatch jobs/slurm.sh SCENE.toml          (resubmits itself until done)
#
# One subdomain per task over MPI (raise --ntasks; the scene picks `[decomposition] method`). With the
# CUDA backend each task runs its subdomain on its own GPU (--gpus-per-task=1; ranks that share a
# node's GPUs take them round robin). Five minutes before the time limit SLURM sends SIGUSR1: pydem
# writes a checkpoint and exits 75, and this script requeues the job, which continues from the newest
# checkpoint, bit for bit (on as many ranks; on another count, to round-off).
#
# Output folder: $PYDEM_OUT, or by default runs/<SCENE's name without .toml> (so different scenes use different
# folders). If it holds a checkpoint, the job continues the newest one: `pydem run --restart CKPT
# --expect-scene SCENE` with the same options (e.g. a larger --steps extends a finished run; the end
# counts from step 0), and a checkpoint of another scene (another name or particle count) is refused:
# exit 2 with one line, nothing touched, no requeue. Without a checkpoint the job starts SCENE fresh
# with --overwrite (a requeue before the first checkpoint replaces that attempt's snapshots).
#SBATCH --job-name=pydem
#SBATCH --ntasks=1
#SBATCH --gpus-per-task=1
#SBATCH --cpus-per-task=4
#SBATCH --time=02:00:00
#SBATCH --signal=B:USR1@300
#SBATCH --requeue
#SBATCH --open-mode=append
set -uo pipefail
SCENE=${1:?usage: sbatch jobs/slurm.sh SCENE.toml [pydem run options]}
shift
OUT=${PYDEM_OUT:-runs/$(basename "$SCENE" .toml)}
# the newest checkpoint (not a rank's part of one, checkpoint_<step>.rank<r>.h5)
CKPT=$(ls -1 "$OUT"/checkpoint_*.h5 2>/dev/null | grep -v '\.rank[0-9]*\.h5$' | sort | tail -n 1)
if [ -n "$CKPT" ]; then
  ARGS=(--restart "$CKPT" --expect-scene "$SCENE" --out "$OUT" "$@")   # refused (exit 2) if another scene's
else
  ARGS=("$SCENE" --out "$OUT" --overwrite "$@")   # no checkpoint yet: start over (a requeue before the first one)
fi
# the batch shell forwards SIGUSR1 to the job step, then waits for it to write its checkpoint
srun --kill-on-bad-exit=1 pydem run "${ARGS[@]}" --quiet &
STEP=$!
trap 'kill -USR1 $STEP 2>/dev/null' USR1
wait $STEP; STATUS=$?
[ $STATUS -gt 128 ] && { wait $STEP; STATUS=$?; }     # woken by the trap: wait for the step itself
if [ $STATUS -eq 75 ]; then
  scontrol requeue "$SLURM_JOB_ID"
fi
exit $STATUS
