#!/bin/bash
# PBS: one rank per GPU. Usage: qsub -v SCENE=scene.toml jobs/pbs.sh
#PBS -N pydem
#PBS -l select=1:ncpus=16:ngpus=4:mpiprocs=4
#PBS -l walltime=02:00:00
set -euo pipefail
cd "${PBS_O_WORKDIR:-.}"
SCENE=${SCENE:?qsub -v SCENE=scene.toml jobs/pbs.sh}
# PBS sends SIGTERM at the walltime limit: pydem writes a checkpoint and exits
CKPT=$(ls -t runs/*/checkpoint*.h5 2>/dev/null | head -n 1 || true)
if [ -n "${CKPT}" ]; then
  exec mpirun -np 4 pydem run --restart "$CKPT" --quiet
else
  exec mpirun -np 4 pydem run "$SCENE" --backend cuda --quiet
fi
