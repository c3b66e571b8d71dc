#!/bin/bash
# SLURM: one rank per GPU. Usage: sbatch jobs/slurm.sh SCENE.toml
#SBATCH --job-name=pydem
#SBATCH --nodes=1
#SBATCH --ntasks-per-node=4
#SBATCH --gpus-per-task=1
#SBATCH --time=02:00:00
#SBATCH --signal=B:USR1@300          # 5 min before the end: pydem writes a checkpoint and exits
set -euo pipefail
SCENE=${1:?usage: sbatch jobs/slurm.sh SCENE.toml [extra pydem args]}
shift
CKPT=$(ls -t runs/*/checkpoint*.h5 2>/dev/null | head -n 1 || true)
if [ -n "${CKPT}" ]; then
  exec srun pydem run --restart "$CKPT" --quiet "$@"
else
  exec srun pydem run "$SCENE" --backend cuda --quiet "$@"
fi
