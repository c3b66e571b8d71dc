#!/bin/bash
# Everything a GPU machine should check, in one device call of at most 10 minutes (device time is
# scarce; each piece has its own time limit, and what matters most goes first): the snapshot
# overhead (issue 5), the GPU tests, the benchmarks of DESIGN.md section 6 (the limits add up to 590 s;
# on an H200 on 2026-12-17 the snapshot overhead and the benches took about 135 s together). PEER=1 adds DEM-Engine side by side when its bundle is there: it compiles for ~2 minutes, so
# that goes past 10 minutes; run it in a call of its own (`pydem bench --peer-bundle`).
# Usage (from the repository root on the GPU machine):  bash jobs/gpu_check.sh RESULTS_DIR [N_SIDE]
# Writes at most 6 files into RESULTS_DIR (the device tool returns 8).
set -uo pipefail
RES=${1:-gpu-results}; N=${2:-160}
mkdir -p "$RES"; WORK=$(mktemp -d)
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; python -c "import cupy; print('cupy', cupy.__version__)"; } \
  > "$RES/card.txt" 2>&1
b() { local t=$1; shift; timeout "$t" python -m pydem bench --backend cuda "$@" 2>&1 | grep -v Warning; }
b 100 --snapshot-overhead --n 100 --steps 10000 --out "$WORK/snap" | tee "$RES/bench.txt"
PYDEM_REQUIRE_GPU=1 timeout 260 python -m pytest -m gpu -v -p no:cacheprovider tests > "$RES/gpu_tests.log" 2>&1
tail -n 3 "$RES/gpu_tests.log"
{
  b 50 --n 100 "$N" --out "$WORK/f"
  b 50 --n 100 "$N" --frictionless --out "$WORK/nf"
  b 40 --n "$N" --frictionless --all-features --out "$WORK/nfall"
  b 40 --scene pour --n 100 --out "$WORK/pour0"
  b 50 --scene pour --n 100 --after 20000 --out "$WORK/pour20k"
} | tee -a "$RES/bench.txt"
python - "$WORK" "$RES/bench.json" <<'PY'
import json, pathlib, sys
out = {str(p.relative_to(sys.argv[1])): json.loads(p.read_text()) for p in pathlib.Path(sys.argv[1]).rglob("*.json")}
pathlib.Path(sys.argv[2]).write_text(json.dumps(out, indent=1))
PY
if [ "${PEER:-0}" = 1 ] && [ -f .peer/deme-site.tar.xz ]; then
  b 240 --n "$N" --peer-bundle .peer/deme-site.tar.xz --out "$WORK/peer" | tee "$RES/peer.txt"
  cp "$WORK/peer/bench.json" "$RES/peer.json" 2>/dev/null
fi
