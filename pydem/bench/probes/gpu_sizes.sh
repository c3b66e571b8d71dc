#!/bin/bash
# One GPU call (<= 10 min) of the size sweep and the subdomain cost, written as text and one
# merged JSON (the device tool returns at most 8 files):
#   bash pydem/bench/probes/gpu_sizes.sh RESULTS_DIR
# sc-dense frictional and frictionless over N = 47^3 (1.0e5) .. 160^3 (4.1M), frictionless through
# the all-features build, pour at 1M, the largest frictional lattice (sc-dense, then pour) that fits (200 timed steps after 20: at
# ~3e8 particles the timing rule's count of 2000 would take minutes), and --domains 2 4 at 1M.
set -uo pipefail
RES=$(realpath -m "${1:?results folder}"); WORK=$(mktemp -d)
mkdir -p "$RES"
cd "$(dirname "$0")/../../.."     # the repository root (this script is pydem/bench/probes/gpu_sizes.sh)
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
b() { local t=$1; shift; timeout "$t" python -m pydem bench --backend cuda "$@" 2>&1 | grep -v Warning; }
{
  b 60 --n 100 --domains 2 4 --steps 500 --warmup 50 --out "$WORK/domains"
  b 90 --n 47 100 --out "$WORK/fr"
  b 100 --n 47 100 160 --frictionless --out "$WORK/nf"
  b 50 --n 160 --frictionless --all-features --out "$WORK/nfall"
  b 50 --scene pour --n 100 --out "$WORK/pour"
  b 190 --largest --n 47 --steps 200 --warmup 20 --out "$WORK/largest"
  b 150 --scene pour --largest --n 47 --steps 200 --warmup 20 --out "$WORK/pour-largest"
} | tee "$RES/sizes.txt"
python - "$WORK" "$RES/sizes.json" <<'PY'
import json, pathlib, sys
out = {str(p.relative_to(sys.argv[1])): json.loads(p.read_text()) for p in pathlib.Path(sys.argv[1]).rglob("*.json")}
pathlib.Path(sys.argv[2]).write_text(json.dumps(out, indent=1))
PY
