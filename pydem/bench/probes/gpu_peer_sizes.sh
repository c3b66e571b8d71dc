#!/bin/bash
# One GPU call (<= 10 min), pieces in the order they matter (the call's limit may cut the last; what was
# printed comes back): sc-dense frictional at N = 160^3 (4.1M) with the launch knobs A/B'd against the
# default (default first and last), the CUDA parity tests under the fastest, DEM-Engine beside pydem at the
# same N, frictionless at 4.1M, 2 and 4 subdomains on the one GPU at 1M, then the sweep to the largest
# frictional lattice that fits. Carry .peer (the bundle pydem/bench/peers/deme-bundle.sh makes).
#   bash pydem/bench/probes/gpu_peer_sizes.sh RESULTS_DIR
set -uo pipefail
RES=$(realpath -m "${1:?results folder}"); WORK=$(mktemp -d)
mkdir -p "$RES"
cd "$(dirname "$0")/../../.."     # the repository root (this script is pydem/bench/probes/gpu_peer_sizes.sh)
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; python -c "import cupy; print('cupy', cupy.__version__)"; } \
  > "$RES/card.txt" 2>&1
b() { local t=$1; shift; timeout "$t" python -m pydem bench --backend cuda "$@" 2>&1 | grep -v Warning; }
ab() {   # $1 = variant flags, $2 = out name, rest = bench args
  local v=$1 o=$2; shift 2
  echo "== variant: ${v:-default} $*"
  echo "$o|$v" >> "$WORK/variants.txt"
  PYDEM_KERNEL_DEFINES="$v" b 60 "$@" --out "$WORK/$o" | grep -A4 "^cuda"
}
best() {   # the flags of the fastest variant run so far (the default's "" if none beat it)
  python - "$WORK" <<'PY'
import json, pathlib, sys
work = pathlib.Path(sys.argv[1]); best, flags = 0.0, ""
for line in (work / "variants.txt").read_text().splitlines():
    name, v = line.split("|", 1)
    for f in (work / name).glob("bench-*.json"):
        r = json.loads(f.read_text())
        if r.get("friction") and r["particle_steps_per_s"] > best:
            best, flags = r["particle_steps_per_s"], v
print(flags)
PY
}
parity() {   # $1 = variant flags
  echo "== parity under ${1:-default}"
  PYDEM_KERNEL_DEFINES="$1" PYDEM_REQUIRE_GPU=1 timeout 150 python -m pytest -q -p no:cacheprovider \
    tests/test_cuda_parity.py 2>&1 | tail -n 3
}
{
  ab "" ab0 --n 160
  ab "-DSTEP_MINBLOCKS=8" mb8 --n 160
  ab "-DSTEP_BLOCK=256" b256 --n 160
  ab "-DSTEP_BLOCK=64" b64 --n 160
  ab "" ab1 --n 160
  parity "$(best)"          # the fastest frictional build's parity (adoption needs both)
  b 270 --n 160 --peer-bundle .peer/deme-site.tar.xz --out "$WORK/peer"
  ab "" nf0 --n 160 --frictionless
  ab "-DSTEP_MINBLOCKS=8" nfmb8 --n 160 --frictionless
  b 50 --n 100 --domains 2 4 --steps 500 --warmup 50 --out "$WORK/domains"
  b 170 --largest --n 47 --steps 200 --warmup 20 --out "$WORK/largest"
} | tee "$RES/peer_sizes.txt"
python - "$WORK" "$RES/peer_sizes.json" <<'PY'
import json, pathlib, sys
out = {str(p.relative_to(sys.argv[1])): json.loads(p.read_text()) for p in pathlib.Path(sys.argv[1]).rglob("*.json")}
pathlib.Path(sys.argv[2]).write_text(json.dumps(out, indent=1))
PY
