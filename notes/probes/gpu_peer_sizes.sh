#!/bin/bash
# One GPU call (<= 10 min): DEM-Engine beside pydem on sc-dense at N = 160^3 (4.1M) in the same call,
# then the sweep to the largest frictional lattice that fits and the small sizes. Carry .peer (the
# bundle from ../shared/tools/deme-bundle.sh with deme-run.sh and deme_sc_dense.py beside it).
#   bash notes/probes/gpu_peer_sizes.sh RESULTS_DIR
set -uo pipefail
RES=${1:?results folder}; WORK=$(mktemp -d)
mkdir -p "$RES"
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; python -c "import cupy; print('cupy', cupy.__version__)"; } \
  > "$RES/card.txt" 2>&1
b() { local t=$1; shift; timeout "$t" python -m pydem bench --backend cuda "$@" 2>&1 | grep -v Warning; }
{
  b 270 --n 160 --peer-bundle .peer/deme-site.tar.xz --out "$WORK/peer"
  b 60 --n 47 100 --frictionless --out "$WORK/nf"
  b 40 --n 47 --out "$WORK/fr"
  b 180 --largest --n 47 --steps 200 --warmup 20 --out "$WORK/largest"
} | tee "$RES/peer_sizes.txt"
python - "$WORK" "$RES/peer_sizes.json" <<'PY'
import json, pathlib, sys
out = {str(p.relative_to(sys.argv[1])): json.loads(p.read_text()) for p in pathlib.Path(sys.argv[1]).rglob("*.json")}
pathlib.Path(sys.argv[2]).write_text(json.dumps(out, indent=1))
PY
