#!/bin/bash
# One GPU call (<= 10 min): what the contact phase corrections and the wall shapes cost in speed, and
# whether today's kernels pass on a GPU. sc-dense float32 N = 160^3 (4.1M), this tree against OLD (a
# plain copy of the tree before the phase corrections) and MID (after them, before the wall shapes),
# carried in ignored folders, alternated so drift shows; then the GPU tests in time-boxed groups
# (parity, the phase scan, the walls, the rest); then DEM-Engine if its bundle (.peer) is there.
# Make them first:  mkdir .old && git archive 42d107c | tar -x -C .old   (before the corrections)
#                   mkdir .mid && git archive 7dfb557 | tar -x -C .mid   (before the wall shapes)
# and carry .old, .mid (and .peer) with the call:
#   bash pydem/bench/probes/gpu_phase_cost.sh RESULTS_DIR [OLD_TREE] [MID_TREE]
set -uo pipefail
RES=$(realpath -m "${1:?results folder}"); OLD=$(realpath -m "${2:-.old}"); MID=$(realpath -m "${3:-.mid}"); WORK=$(mktemp -d)
mkdir -p "$RES"
cd "$(dirname "$0")/../../.."
NEW=$PWD; export PYTHONUNBUFFERED=1
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; python -c "import cupy; print('cupy', cupy.__version__)"; } \
  > "$RES/card.txt" 2>&1
b() {   # $1 = tree, $2 = out name, rest = bench args
  local tree=$1 o=$2; shift 2
  echo "== $o ($tree) $*"
  (cd "$tree" && PYTHONPATH=$tree timeout 45 python -m pydem bench --backend cuda "$@" --out "$WORK/$o" 2>&1 \
     | grep -v Warning | grep -A4 "^cuda")
}
{
  b "$NEW" new_f0 --n 160
  b "$MID" mid_f0 --n 160
  b "$OLD" old_f0 --n 160
  b "$NEW" new_f1 --n 160              # (drift: the first against the last)
  b "$NEW" new_nf0 --n 160 --frictionless
  b "$MID" mid_nf0 --n 160 --frictionless
  b "$OLD" old_nf0 --n 160 --frictionless
} | tee "$RES/phase_cost.txt"
python - "$WORK" "$RES/phase_cost.json" <<'PY'
import json, pathlib, sys
out = {str(p.relative_to(sys.argv[1])): json.loads(p.read_text()) for p in pathlib.Path(sys.argv[1]).rglob("*.json")}
pathlib.Path(sys.argv[2]).write_text(json.dumps(out, indent=1))
for k, v in sorted(out.items()):
    if isinstance(v, dict) and "particle_steps_per_s" in v:
        print(k, v.get("friction"), f"{v['particle_steps_per_s']:.4e}")
PY
export PYTHONPATH=$NEW
t() { local lim=$1; shift; PYDEM_REQUIRE_GPU=1 timeout "$lim" python -m pytest -m gpu -q -p no:cacheprovider "$@" \
        >> "$RES/gpu_tests.log" 2>&1; echo "pytest $* -> status $?" | tee -a "$RES/gpu_tests.log"; }
: > "$RES/gpu_tests.log"
t 110 tests/test_cuda_parity.py
t 50 tests/test_accuracy_phase.py tests/test_wall_motion.py tests/test_wall_shapes_physics.py
t 90 tests --ignore=tests/test_cuda_parity.py --ignore=tests/test_accuracy_phase.py --ignore=tests/test_cuda_multidomain.py \
  --ignore=tests/test_wall_motion.py --ignore=tests/test_wall_shapes_physics.py
grep -E "^(FAILED|ERROR)|passed|failed" "$RES/gpu_tests.log" | tail -n 14
if [ -f .peer/deme-site.tar.xz ]; then
  timeout 200 python -m pydem bench --backend cuda --n 160 --peer-bundle .peer/deme-site.tar.xz --out "$WORK/peer" 2>&1 \
    | grep -v Warning | tail -n 12 | tee "$RES/peer.txt"
fi
