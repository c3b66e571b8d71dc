"""Does the snapshot writer thread hold the GIL in long stretches? (docs/io.md)

A stand-in for the stepping thread (a little Python per "launch", then a GIL-free 0.5 ms wait, as
a thread waiting on the GPU) runs while 1M-particle snapshots in the CUDA backend's host layout
(float32, rotation, extrapolated2) are finished (`CudaBackend._state_from`) and written
(`write_snapshot`) on another thread. Printed: the stand-in's iteration periods (0.5 ms wait + taking the
GIL back + its Python), without and with the writer. Periods far over the 5 ms switch interval
would mean the writer kept the GIL.

    PYDEM_WRITER_THREADS=1 python pydem/bench/probes/writer_gil.py [N]
"""
import os
import sys
import tempfile
import threading
import time

import numpy as np

from pydem.backends.cuda_backend import CudaBackend
from pydem.io.h5md import write_snapshot

N = int(sys.argv[1]) if len(sys.argv) > 1 else 1_000_000
rng = np.random.default_rng(0)


class HostLayout:                     # what _state_from reads of the backend
    rdt = np.float32
    n = N

    class model:
        dt = 1e-5

    def _mono(self, what):
        return 1e-3


def host_copies():
    f = lambda *shape: rng.random(shape, dtype=np.float32)
    return dict(ids=np.arange(N, dtype=np.int32), X=f(N, 4), VH=f(N, 4), AP=f(3, N), WH=f(N, 4), ALP=f(3, N))


META = dict(precision="float32", lo=(0, 0, 0), hi=(1, 1, 1), periodic=(False,) * 3, dt=1e-5, kind="snapshot")
OUT = tempfile.mkdtemp()


def write_one(k, took):
    c = host_copies()
    t0 = time.perf_counter()
    st = CudaBackend._state_from(HostLayout(), c)
    st["step"], st["time"] = k, 0.0
    write_snapshot(os.path.join(OUT, f"s{k}.h5"), st, META)
    took.append(time.perf_counter() - t0)


def stepping_stand_in(stop, gaps):
    """gaps: each iteration's whole period (wait, taking the GIL back, the Python work)"""
    last = time.perf_counter()
    while not stop.is_set():
        time.sleep(0.0005)
        for _ in range(10):
            sum(range(50))
        now = time.perf_counter()
        gaps.append(now - last)
        last = now


def run(with_writer, snapshots=4):
    stop, gaps, took = threading.Event(), [], []
    t = threading.Thread(target=stepping_stand_in, args=(stop, gaps))
    t.start()
    time.sleep(0.2)
    if with_writer:
        for k in range(snapshots):
            w = threading.Thread(target=write_one, args=(k, took))
            w.start()
            w.join()
    else:
        time.sleep(2.0)
    stop.set()
    t.join()
    g = np.array(gaps[10:]) * 1e3
    what = f"{len(took)} snapshots of {N} particles, {np.mean(took):.2f} s each" if with_writer else "no writer"
    print(f"{what}: stand-in iterations {len(g)}, period median {np.median(g):.3f} ms, p99 {np.percentile(g, 99):.2f} ms, "
          f"max {g.max():.1f} ms, over 5 ms: {int(np.sum(g > 5))}")


if __name__ == "__main__":
    run(False)
    run(True)
