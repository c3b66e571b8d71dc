"""Real MPI ranks: `mpiexec -n 2 python -m pydem.decomposition.mpi_check`, from pytest by subprocess.

Skips when mpi4py or mpiexec is missing (`pip install mpich mpi4py` provides both).
"""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.mpi
ROOT = Path(__file__).resolve().parents[1]


def _mpiexec():
    pytest.importorskip("mpi4py")
    exe = shutil.which("mpiexec") or shutil.which("mpirun")
    if exe is None:
        pytest.skip("mpiexec not found")
    return exe


@pytest.mark.parametrize("ranks, part", [(2, "hilbert"), (3, "slice")])
def test_mpi_ranks_match_single_domain(ranks, part):
    exe = _mpiexec()
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [exe, "-n", str(ranks), sys.executable, "-m", "pydem.decomposition.mpi_check",
           "--steps", "150", "--partitioner", part]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env, cwd=ROOT)
    except subprocess.TimeoutExpired:
        pytest.fail("mpiexec run timed out")
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    assert lines, f"no report (rc {res.returncode}):\n{res.stdout}\n{res.stderr[-3000:]}"
    rep = json.loads(lines[-1])
    assert res.returncode == 0 and rep["ok"], rep
    assert rep["ranks"] == ranks and rep["contacts_equal"] and rep["rel_position_error"] <= 1e-9
    assert sum(rep["owned"]) == 125 and min(rep["ghosts"]) > 0
