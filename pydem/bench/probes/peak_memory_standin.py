"""Peak device memory per particle of sc-dense float32 on the CPU stand-in of CuPy (tests/fake_cupy.py, whose
pool counts every device buffer): construction, priming, 5 steps, then three re-sorts with 2 steps each.
Run from the repository root:  PYTHONPATH=. python pydem/bench/probes/peak_memory_standin.py [N_SIDE]"""
import sys; from pathlib import Path; sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "tests"))
import fake_cupy; fake_cupy.install()
import cupy as cp
from pydem.backends.cuda_backend import CudaBackend
from pydem.bench.gpu import build
for fr in (False, True):
    pool = cp.get_default_memory_pool()
    model, arrays = build("sc-dense", int(sys.argv[1]) if len(sys.argv) > 1 else 30, "float32", fr)
    pool.free_all_blocks(); base = pool.total_bytes()
    be = CudaBackend(model, arrays); be.prime(); be.advance(5, 0)
    for q in range(3):
        be._resort(); be.advance(2, 5 + 2*q)
    print("friction" if fr else "frictionless", be.n, "slots", be.slots, "peak B/particle", round((pool.total_bytes()-base)/be.n, 2),
          "state", be.bytes_per_particle(), "cells if own", round(8*be.ncells/be.n, 2))
    del be
