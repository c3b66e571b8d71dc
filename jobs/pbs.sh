#!/bin/bash
# PBS job for pydem. Usage:  qsub -v SCENE=scene.toml[,PYDEM_ARGS="--steps 5000 --every 500"] jobs/pbs.sh
#
# One subdomain per MPI process (raise mpiprocs/ncpus; with the CUDA backend, ngpus too: ranks of a
# node take its GPUs round robin). PBS sends SIGTERM at the walltime limit: pydem writes a checkpoint
# and exits 75; this script then resubmits itself, and the new job continues from the newest
# checkpoint, bit for bit (on as many ranks; on another count, to round-off).
#
# Output folder: $PYDEM_OUT, or by default runs/<SCENE's name without .toml> (so different scenes use different
# folders). PYDEM_ARGS: more `pydem run` options (split at spaces). If the folder holds a checkpoint,
# the job continues the newest one: `pydem run --restart CKPT --expect-scene SCENE $PYDEM_ARGS` (e.g. a
# larger --steps extends a finished run; the end counts from step 0), and a checkpoint of another
# scene (another name or particle count) is refused: exit 2 with one line, nothing touched, no
# resubmission. Without a checkpoint the job starts SCENE fresh with --overwrite.
#PBS -N pydem
#PBS -l select=1:ncpus=4:ngpus=1:mpiprocs=1
#PBS -l walltime=02:00:00
set -uo pipefail
cd "${PBS_O_WORKDIR:-.}"
SCENE=${SCENE:?qsub -v SCENE=scene.toml jobs/pbs.sh}
OUT=${PYDEM_OUT:-runs/$(basename "$SCENE" .toml)}
read -r -a EXTRA <<< "${PYDEM_ARGS:-}"
NP=$(wc -l < "${PBS_NODEFILE:-/dev/null}" 2>/dev/null || echo 1)
[ "${NP:-0}" -ge 1 ] || NP=1
# the newest checkpoint (not a rank's part of one, checkpoint_<step>.rank<r>.h5)
CKPT=$(ls -1 "$OUT"/checkpoint_*.h5 2>/dev/null | grep -v '\.rank[0-9]*\.h5$' | sort | tail -n 1)
if [ -n "$CKPT" ]; then
  ARGS=(--restart "$CKPT" --expect-scene "$SCENE" --out "$OUT" "${EXTRA[@]}")   # refused (exit 2) if another scene's
else
  ARGS=("$SCENE" --out "$OUT" --overwrite "${EXTRA[@]}")   # no checkpoint yet: start over (a requeue before the first one)
fi
if [ "$NP" -gt 1 ]; then
  mpirun -np "$NP" pydem run "${ARGS[@]}" --quiet &
else
  pydem run "${ARGS[@]}" --quiet &
fi
RUN=$!
trap 'kill -TERM $RUN 2>/dev/null' TERM
wait $RUN; STATUS=$?
[ $STATUS -gt 128 ] && { wait $RUN; STATUS=$?; }
if [ $STATUS -eq 75 ]; then
  qsub -v SCENE="$SCENE",PYDEM_OUT="$OUT",PYDEM_ARGS="${PYDEM_ARGS:-}" "$0"
fi
exit $STATUS
