#!/bin/bash
# One GPU call (<= 10 min): Nsight Compute on one dem_step launch (after 30 others) of the default build and
# of -DSTEP_MINBLOCKS=8, sc-dense frictional float32 N = 1M: occupancy, L1TEX waits, DRAM throughput.
# Writes one text report per build.
#   bash pydem/bench/probes/gpu_profile.sh RESULTS_DIR
set -uo pipefail
RES=$(realpath -m "${1:?results folder}"); WORK=$(mktemp -d)
mkdir -p "$RES"
cd "$(dirname "$0")/../../.."     # the repository root (this script is pydem/bench/probes/gpu_profile.sh)
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$RES/card.txt" 2>&1
prof() {   # $1 = name, $2 = variant flags
  echo "== $1: ${2:-default}"
  PYDEM_KERNEL_DEFINES="$2" timeout 130 ncu --clock-control none -k regex:dem_step -s 30 -c 1 \
    --section SpeedOfLight --section Occupancy --section LaunchStats --section WarpStateStats \
    --section MemoryWorkloadAnalysis python -m pydem bench --backend cuda --n 100 --steps 40 --warmup 10 \
    --out "$WORK/$1" > "$RES/ncu_$1.txt" 2>&1
  grep -E "Duration|Achieved Occupancy|L1/TEX Hit Rate|L2 Hit Rate|DRAM Throughput|Registers Per|Stall Long|Warp Cycles Per Issued" \
    "$RES/ncu_$1.txt" | head -n 12
}
{
  prof default ""
  prof minblocks8 "-DSTEP_MINBLOCKS=8"
} | tee "$RES/profile.txt"
