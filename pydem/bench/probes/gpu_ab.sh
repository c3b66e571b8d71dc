#!/bin/bash
# A/B of the step kernels' launch knobs in one GPU call (device time is scarce): for each set of extra -D
# flags (PYDEM_KERNEL_DEFINES), the GPU parity tests (unless PARITY=0) and `pydem bench` on sc-dense;
# the default build runs first and last, so drift within the call shows.
# Usage (repository root, GPU machine):  [PARITY=0] [SCENES="fr nf"] bash pydem/bench/probes/gpu_ab.sh RESULTS_DIR N_SIDE "FLAGS" ...
#   e.g. bash pydem/bench/probes/gpu_ab.sh $OUT 160 "-DSTEP_BLOCK=256" "-DSTEP_MINBLOCKS=8"
set -uo pipefail
RES=${1:?results folder}; N=${2:-160}; shift 2
mkdir -p "$RES"
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$RES/card.txt" 2>&1
run() {   # $1 = variant flags ("" = default build)
  echo "== variant: ${1:-default}"
  if [ "${PARITY:-1}" = 1 ]; then
    PYDEM_KERNEL_DEFINES="$1" PYDEM_REQUIRE_GPU=1 timeout 200 python -m pytest -q -p no:cacheprovider \
      tests/test_cuda_parity.py 2>&1 | tail -n 1
  fi
  for sc in ${SCENES:-fr nf}; do
    fr=""; [ "$sc" = nf ] && fr="--frictionless"
    PYDEM_KERNEL_DEFINES="$1" timeout 120 python -m pydem bench --backend cuda --n "$N" $fr 2>&1 | grep -v Warning | grep -A4 "^cuda"
  done
}
{ run ""; for v in "$@"; do run "$v"; done; run ""; } | tee "$RES/ab.txt"
