#!/bin/bash
# One GPU call (<= 10 min): a bench-only A/B of the STAGE_WINDOW (+ STAGE_REST) / STEP_LANES / STAGE_PARTNERS / FAST_MATH / PREFETCH_ALWAYS / STREAM_LOADS step-kernel variants (default first
# and last) at N = 160^3 (4.1M); the CUDA parity tests under the fastest of them; DEM-Engine beside pydem on
# sc-dense at the same N in the same call; the staging under compute-sanitizer; the parity tests under a combination; 2 and 4 subdomains on the one GPU at 1M; then the sweep from N = 1e5 to the largest frictional lattice
# that fits. Carry .peer (the bundle pydem/bench/peers/deme-bundle.sh makes; `pydem bench --peer-bundle` runs it
# with pydem/bench/peers/deme-run.sh and deme_sc_dense.py).
# The pieces run in the order they matter (the call's 10-minute limit may cut the last ones; what was
# printed comes back).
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
    if "DASHPOT_SAMPLED" in v:          # a cost probe, not a candidate default
        continue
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
  ab "-DDASHPOT_SAMPLED" dps --n 160          # the weighted dashpot's cost (bench only: not the reference's law)
  ab "-DSTAGE_WINDOW=64" w64 --n 160
  ab "-DSTAGE_WINDOW=64 -DSTAGE_REST=2" w64r2 --n 160
  ab "-DSTAGE_WINDOW=32 -DSTAGE_REST=1" w32r1 --n 160
  ab "-DSTAGE_WINDOW=32 -DSTAGE_REST=2 -DPREFETCH_ALWAYS" w32r2p --n 160
  ab "-DSTAGE_PARTNERS -DSTEP_LANES=4" sp4 --n 160
  ab "-DSTEP_LANES=4" l4 --n 160
  ab "-DSTAGE_WINDOW=32 -DSTAGE_REST=1 -DFAST_MATH" w32r1f --n 160
  ab "" ab3 --n 160
  parity "$(best)"          # the fastest frictional build's parity, before anything else (adoption needs both)
  b 270 --n 160 --peer-bundle .peer/deme-site.tar.xz --out "$WORK/peer"
  # the staging variants' shared-memory reads and barriers under the sanitizer (a small window, so both
  # the staged and the global paths run on 512 particles)
  for tool in memcheck racecheck; do
    echo "== compute-sanitizer --tool $tool, -DSTAGE_WINDOW=8 -DSTEP_BLOCK=32 -DSTAGE_REST=1 -DPREFETCH_ALWAYS, sc-dense n=8"
    PYDEM_KERNEL_DEFINES="-DSTAGE_WINDOW=8 -DSTEP_BLOCK=32 -DSTAGE_REST=1 -DPREFETCH_ALWAYS" timeout 90 \
      compute-sanitizer --tool "$tool" --print-limit 5 python -m pydem bench --backend cuda --n 8 --steps 20 --warmup 5 \
      --out "$WORK/san_$tool" 2>&1 | grep -E "ERROR SUMMARY|RACECHECK SUMMARY|Invalid|hazard|particle-steps" | head -n 8
  done
  ab "-DFAST_MATH -DPREFETCH_ALWAYS -DSTREAM_LOADS" ab2 --n 160
  b 170 --largest --n 47 --steps 200 --warmup 20 --out "$WORK/largest"
  ab "" nf0 --n 160 --frictionless
  ab "-DDASHPOT_SAMPLED" nfdps --n 160 --frictionless
  ab "-DSTAGE_WINDOW=64" nfw64 --n 160 --frictionless
  ab "-DSTAGE_WINDOW=64 -DSTAGE_REST=2" nfw64r2 --n 160 --frictionless
  ab "-DFAST_MATH -DPREFETCH_ALWAYS" nf1 --n 160 --frictionless
  parity "-DSTAGE_WINDOW=32 -DSTAGE_REST=1 -DPREFETCH_ALWAYS"
  ab "-DPREFETCH_ALWAYS" ab4 --n 160
  ab "-DSTREAM_LOADS" ab5 --n 160
  ab "" ab6 --n 160
  b 50 --n 100 --domains 2 4 --steps 500 --warmup 50 --out "$WORK/domains"
} | tee "$RES/peer_sizes.txt"
python - "$WORK" "$RES/peer_sizes.json" <<'PY'
import json, pathlib, sys
out = {str(p.relative_to(sys.argv[1])): json.loads(p.read_text()) for p in pathlib.Path(sys.argv[1]).rglob("*.json")}
pathlib.Path(sys.argv[2]).write_text(json.dumps(out, indent=1))
PY
