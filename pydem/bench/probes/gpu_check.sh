#!/bin/bash
# Everything a GPU machine should check, in one device call of at most 10 minutes (device time is
# scarce; each piece has its own time limit, and what matters most goes first): the benchmarks of
# pydem/bench/scenes.py, then the GPU tests in three groups of their own time limit (the backend's parity,
# the rest, then the subdomains), so that a slow group cannot keep the others from running (the limits
# add up to 560 s; on the H200 of 2026-12-17 the one 180 s pytest stopped at the 36th of 48 tests).
# PEER=1 adds DEM-Engine side by side when its bundle is there: it compiles for ~2 minutes, so that
# goes past 10 minutes; run it in a call of its own (`pydem bench --peer-bundle`). The snapshot
# overhead (`pydem bench --snapshot-overhead`) ran on 2026-12-17 and is left out here.
# Usage (from the repository root on the GPU machine):  bash pydem/bench/probes/gpu_check.sh RESULTS_DIR [N_SIDE]
# Writes at most 6 files into RESULTS_DIR (the device tool returns 8).
set -uo pipefail
RES=${1:-gpu-results}; N=${2:-160}
mkdir -p "$RES"; WORK=$(mktemp -d)
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; python -c "import cupy; print('cupy', cupy.__version__)"; } \
  > "$RES/card.txt" 2>&1
b() { local t=$1; shift; timeout "$t" python -m pydem bench --backend cuda "$@" 2>&1 | grep -v Warning; }
{
  b 55 --n 100 "$N" --out "$WORK/f"
  b 55 --n 100 "$N" --frictionless --out "$WORK/nf"
  b 40 --n "$N" --frictionless --all-features --out "$WORK/nfall"
  b 40 --scene pour --n 100 --out "$WORK/pour0"
  b 50 --scene pour --n 100 --after 20000 --out "$WORK/pour20k"
} | tee "$RES/bench.txt"
t() { local lim=$1; shift; PYDEM_REQUIRE_GPU=1 timeout "$lim" python -m pytest -m gpu -v -p no:cacheprovider "$@" \
        >> "$RES/gpu_tests.log" 2>&1; echo "pytest $* -> status $?" | tee -a "$RES/gpu_tests.log"; }
: > "$RES/gpu_tests.log"
t 140 tests/test_cuda_parity.py
t 100 tests --ignore=tests/test_cuda_parity.py --ignore=tests/test_cuda_multidomain.py
t 80 tests/test_cuda_multidomain.py
grep -E "^(FAILED|ERROR)|passed|failed" "$RES/gpu_tests.log" | tail -n 12
python - "$WORK" "$RES/bench.json" <<'PY'
import json, pathlib, sys
out = {str(p.relative_to(sys.argv[1])): json.loads(p.read_text()) for p in pathlib.Path(sys.argv[1]).rglob("*.json")}
pathlib.Path(sys.argv[2]).write_text(json.dumps(out, indent=1))
PY
if [ "${PEER:-0}" = 1 ] && [ -f .peer/deme-site.tar.xz ]; then
  b 240 --n "$N" --peer-bundle .peer/deme-site.tar.xz --out "$WORK/peer" | tee "$RES/peer.txt"
  cp "$WORK/peer/bench.json" "$RES/peer.json" 2>/dev/null
fi
