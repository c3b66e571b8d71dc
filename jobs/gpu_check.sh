#!/bin/bash
# Everything a GPU machine should check, in one call (device time is scarce): the GPU tests, the
# benchmarks of DESIGN.md section 6, DEM-Engine side by side, the snapshot overhead.
# Usage (from the repository root on the GPU machine):  bash jobs/gpu_check.sh RESULTS_DIR [N_SIDE]
set -uo pipefail
RES=${1:-gpu-results}; N=${2:-160}
mkdir -p "$RES"; WORK=$(mktemp -d)
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; python -c "import cupy; print('cupy', cupy.__version__)"; } \
  > "$RES/card.txt" 2>&1
PYDEM_REQUIRE_GPU=1 timeout 300 python -m pytest -m gpu -q -p no:cacheprovider tests > "$RES/gpu_tests.log" 2>&1
tail -n 3 "$RES/gpu_tests.log"
b() { python -m pydem bench --backend cuda "$@" 2>&1 | grep -v Warning; }
{
  b --n 100 "$N" --out "$WORK/f"
  b --n 100 "$N" --frictionless --out "$WORK/nf"
  b --n "$N" --frictionless --all-features --out "$WORK/nfall"
  b --scene pour --n 100 --out "$WORK/pour0"
  b --scene pour --n 100 --after 20000 --out "$WORK/pour20k"
  b --snapshot-overhead --n 100 --steps 10000 --out "$WORK/snap"
} | tee "$RES/bench.txt"
python - "$WORK" "$RES/bench.json" <<'PY'
import json, pathlib, sys
out = {str(p.relative_to(sys.argv[1])): json.loads(p.read_text()) for p in pathlib.Path(sys.argv[1]).rglob("*.json")}
pathlib.Path(sys.argv[2]).write_text(json.dumps(out, indent=1))
PY
if [ "${PEER:-1}" = 1 ] && [ -f .peer/deme-site.tar.xz ]; then
  b --n "$N" --peer-bundle .peer/deme-site.tar.xz --out "$WORK/peer" | tee "$RES/peer.txt"
  cp "$WORK/peer/bench.json" "$RES/peer.json" 2>/dev/null
fi
