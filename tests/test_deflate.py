"""Parallel deflate (pydem/io/deflate.py): the chunks it writes are what HDF5's own shuffle + gzip
filters would store, so any HDF5 reader decodes them. Checked against h5py's filter pipeline and
against an independent decoding of h5py's own chunks (zlib, then un-shuffle by hand)."""
import zlib

import h5py
import numpy as np
import pytest

from pydem.io.deflate import create_deflated, shuffle
from pydem.io.h5md import CHUNK_PARTICLES, read_snapshot, write_snapshot


@pytest.mark.parametrize("dtype,shape,chunks", [(np.float32, (1, 200_003, 3), (1, 65536, 3)),
                                                (np.int64, (1, 150_000), (1, 65536)),
                                                (np.float64, (3, 1000, 3), (2, 300, 3))])
def test_h5py_reads_what_was_written_in_parallel(tmp_path, dtype, shape, chunks):
    rng = np.random.default_rng(1)
    a = rng.integers(-2 ** 40, 2 ** 40, shape) if dtype is np.int64 else rng.normal(size=shape).astype(dtype)
    with h5py.File(tmp_path / "d.h5", "w") as f:
        create_deflated(f, "x", a, chunks)
    with h5py.File(tmp_path / "d.h5") as f:
        x = f["x"]
        assert (x.compression, x.compression_opts, x.shuffle, x.chunks) == ("gzip", 1, True, chunks)
        assert np.array_equal(x[...], a)                       # h5py's own filters decode it
        assert x.id.get_storage_size() < a.nbytes              # and it is compressed


def test_shuffle_is_hdf5s_shuffle(tmp_path):
    """h5py's own chunk, inflated with zlib and un-shuffled by hand, is the data: the filter
    order and byte layout assumed by encode_chunk are HDF5's."""
    a = np.random.default_rng(2).normal(size=(1, 5000, 3)).astype(np.float32)
    with h5py.File(tmp_path / "h.h5", "w") as f:
        f.create_dataset("y", data=a, chunks=a.shape, compression="gzip", compression_opts=1, shuffle=True)
    with h5py.File(tmp_path / "h.h5") as f:
        mask, raw = f["y"].id.read_direct_chunk((0, 0, 0))
    assert mask == 0
    planes = np.frombuffer(zlib.decompress(raw), np.uint8).reshape(4, -1)    # byte k of every element
    assert np.array_equal(planes.T.copy().view(np.float32).reshape(a.shape), a)
    assert shuffle(a).tobytes() == zlib.decompress(raw)


def test_snapshot_of_many_chunks_roundtrips(tmp_path):
    n = 2 * CHUNK_PARTICLES + 17
    rng = np.random.default_rng(3)
    state = dict(step=5, time=1e-3, id=rng.permutation(n).astype(np.int64), position=rng.random((n, 3)),
                 velocity=rng.normal(size=(n, 3)), angular_velocity=rng.normal(size=(n, 3)),
                 radius=np.full(n, 5e-4), mass=np.full(n, 1e-6), material=np.zeros(n, np.int32))
    path = write_snapshot(tmp_path / "s.h5", state, dict(precision="float64"))
    back = read_snapshot(path)
    o = np.argsort(state["id"])
    for k in ("position", "velocity", "angular_velocity"):
        assert np.array_equal(back[k], state[k][o])


@pytest.mark.parametrize("dtype,shape,chunks", [(np.float32, (1, 140_001, 3), (1, 65536, 3)),
                                                (np.int32, (1, 70_000), (1, 65536)),
                                                (np.float64, (5, 70, 3), (2, 32, 3))])
def test_chunks_are_byte_for_byte_h5pys_own(tmp_path, dtype, shape, chunks):
    """Every stored chunk (edge chunks included) is the bytes HDF5's own shuffle + gzip 1 stores for
    the same data: files from the parallel path are indistinguishable from h5py's."""
    from itertools import product
    a = (np.random.default_rng(4).normal(size=shape) * 1000).astype(dtype)
    with h5py.File(tmp_path / "mine.h5", "w") as f:
        create_deflated(f, "x", a, chunks)
    with h5py.File(tmp_path / "theirs.h5", "w") as f:
        f.create_dataset("x", data=a, chunks=chunks, compression="gzip", compression_opts=1, shuffle=True)
    with h5py.File(tmp_path / "mine.h5") as m, h5py.File(tmp_path / "theirs.h5") as t:
        for start in product(*(range(0, n, c) for n, c in zip(shape, chunks))):
            assert m["x"].id.read_direct_chunk(start) == t["x"].id.read_direct_chunk(start), start


def test_deflate_threads_run_ten_below_the_caller(tmp_path):
    """The deflate threads' niceness is the caller's + 10 (at most 19), so they yield to the stepping
    thread even in a job started under `nice`: setting 10 outright would put them above a stepping
    thread at niceness 15."""
    import os
    import subprocess
    import sys
    if not hasattr(os, "getpriority"):
        pytest.skip("no per-thread niceness here")
    code = ("import os, threading; from pydem.io.deflate import _executor; "
            "f = _executor().submit(lambda: os.getpriority(os.PRIO_PROCESS, threading.get_native_id())); "
            "print(os.getpriority(os.PRIO_PROCESS, 0), f.result())")
    out = {}
    for nice in (0, 5, 15):
        r = subprocess.run(["nice", "-n", str(nice), sys.executable, "-c", code], capture_output=True, text=True,
                           env={**os.environ, "PYDEM_WRITER_THREADS": "1"})
        assert r.returncode == 0, r.stderr
        caller, worker = map(int, r.stdout.split())
        out[caller] = worker
    assert all(worker == min(19, caller + 10) for caller, worker in out.items()), out
    assert len(out) == 3 or max(out) == 19, out
