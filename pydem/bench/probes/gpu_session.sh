#!/bin/bash
# One GPU call (<= 10 min) that measures what the open work needs, most wanted first, each part
# time-boxed so a slow one cannot starve the rest; results under RESULTS_DIR.
#   1. sc-dense N = 160^3 float32: this tree against OLD (before the contact phase corrections),
#      frictional and frictionless, alternated so drift shows (MID, before the wall shapes: kept for a
#      later call);
#   2. the silo at ~1M particles against sc-dense at the same N, and its inlet/outlet events' share;
#   3. one subdomain and two sharing the GPU against the plain path (sc-dense N = 100^3); a
#      redistribution and a re-cut against a step at 4.1M on 2 subdomains, this tree and OLD;
#   4. the GPU tests: parity, the subdomains (redistributions on the device), the flow events, the rest.
# Make OLD and MID first:  mkdir .old && git archive 42d107c | tar -x -C .old
#                          mkdir .mid && git archive 7dfb557 | tar -x -C .mid
# and carry them with the call:  bash pydem/bench/probes/gpu_session.sh RESULTS_DIR [OLD] [MID]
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
  b "$OLD" old_f0 --n 160
  b "$NEW" new_nf0 --n 160 --frictionless
  b "$OLD" old_nf0 --n 160 --frictionless
  b "$NEW" new_f1 --n 160
} | tee "$RES/phase_cost.txt"
python - "$WORK" "$RES/phase_cost.json" <<'PY'
import json, pathlib, sys
out = {str(p.relative_to(sys.argv[1])): json.loads(p.read_text()) for p in pathlib.Path(sys.argv[1]).rglob("*.json")}
pathlib.Path(sys.argv[2]).write_text(json.dumps(out, indent=1))
PY
export PYTHONPATH=$NEW
timeout 130 python pydem/bench/probes/silo_speed.py --side 100 --layers 130 --steps 2000 --out "$RES" 2>&1 \
  | grep -v Warning | tail -n 4 | tee "$RES/silo.txt"
timeout 80 python -m pydem bench --backend cuda --n 100 --domains 1 2 --out "$WORK/domains" 2>&1 \
  | grep -v Warning | tail -n 6 | tee "$RES/domains.txt"
# a redistribution and a re-cut against a step, 4.1M on 2 subdomains: this tree (rows stay on the GPU),
# then OLD's packs through the host (the same probe over OLD's code)
timeout 90 python pydem/bench/probes/redistribute_cost.py --n 160 --out "$RES" 2>&1 | grep -v Warning | tail -n 2 \
  | tee "$RES/redistribute.txt"
(PYTHONPATH=$OLD timeout 90 python pydem/bench/probes/redistribute_cost.py --n 160 2>&1 | grep -v Warning | tail -n 2) \
  | sed 's/^/old: /' | tee -a "$RES/redistribute.txt"
t() { local lim=$1; shift; PYDEM_REQUIRE_GPU=1 timeout "$lim" python -m pytest -m gpu -q -p no:cacheprovider "$@" \
        >> "$RES/gpu_tests.log" 2>&1; echo "pytest $* -> status $?" | tee -a "$RES/gpu_tests.log"; }
: > "$RES/gpu_tests.log"
t 100 tests/test_cuda_parity.py
t 90 tests/test_cuda_multidomain.py
t 60 tests/test_flow.py
t 60 tests --ignore=tests/test_cuda_parity.py --ignore=tests/test_flow.py --ignore=tests/test_cuda_multidomain.py
grep -E "^(FAILED|ERROR)|passed|failed" "$RES/gpu_tests.log" | tail -n 14
