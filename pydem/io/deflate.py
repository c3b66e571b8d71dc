"""Compressed datasets written with several cores.

HDF5 runs its filters on the calling thread, one chunk after another, so a 1M-particle snapshot
takes about half a second to deflate, longer than the GPU takes for the 1,000 steps between
snapshots. Here each chunk goes through the same two filters the dataset declares (byte shuffle,
then zlib deflate at the dataset's level) on a thread pool (zlib releases the GIL), and the finished
chunks are handed to HDF5 with `write_direct_chunk`. The file is an ordinary gzip + shuffle dataset:
h5py, ParaView and any HDF5 tool decode it with the filters built into every HDF5 library.

Threads: PYDEM_WRITER_THREADS, else the CPUs this process may run on less two (one for stepping, one
for the writer thread), at most 16, at a lower OS priority than stepping.
"""
from __future__ import annotations

import os
import threading
import zlib
from concurrent.futures import ThreadPoolExecutor
from itertools import product

import numpy as np

_pool: ThreadPoolExecutor | None = None
_lock = threading.Lock()


def writer_threads() -> int:
    env = os.environ.get("PYDEM_WRITER_THREADS")
    if env:
        n = int(env)
        if n < 1:
            raise ValueError(f"PYDEM_WRITER_THREADS = {env}: must be at least 1")
        return n
    try:
        cpus = len(os.sched_getaffinity(0))      # the cores a batch scheduler gave this process
    except AttributeError:                       # pragma: no cover (not Linux)
        cpus = os.cpu_count() or 1
    return max(1, min(16, cpus - 2))            # one core each for stepping and the writer thread


def _background_priority():
    """Deflate threads yield to the stepping thread: a stepping thread that the OS preempts launches
    no kernels, and the GPU idles (Linux sets niceness per thread; elsewhere this does nothing)."""
    try:
        tid = threading.get_native_id()
        # 10 below the thread that starts the pool (a job run under `nice` keeps its order)
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + 10))
    except (AttributeError, OSError):        # pragma: no cover (not Linux, or not permitted)
        pass


def _executor() -> ThreadPoolExecutor:
    global _pool
    with _lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=writer_threads(), thread_name_prefix="pydem-deflate",
                                       initializer=_background_priority)
        return _pool


def shuffle(block: np.ndarray) -> np.ndarray:
    """HDF5's shuffle filter: byte k of every element together, for k = 0 .. itemsize - 1 (a
    contiguous uint8 array, handed to zlib as a buffer without a further copy)."""
    b = np.ascontiguousarray(block).reshape(-1).view(np.uint8).reshape(-1, block.dtype.itemsize)
    return np.ascontiguousarray(b.T)


def encode_chunk(block: np.ndarray, level: int) -> bytes:
    """What HDF5 stores for one chunk of a shuffle + deflate(level) dataset."""
    return zlib.compress(shuffle(block), level)


def _chunk_at(data: np.ndarray, start: tuple, chunks: tuple) -> np.ndarray:
    """The chunk of `data` starting at `start`; an edge chunk is padded with zeros to the full chunk
    shape (HDF5 stores every chunk whole)."""
    sl = tuple(slice(s, min(s + c, n)) for s, c, n in zip(start, chunks, data.shape))
    block = data[sl]
    if block.shape != tuple(chunks):
        full = np.zeros(chunks, data.dtype)
        full[tuple(slice(0, k) for k in block.shape)] = block
        block = full
    return block


def create_deflated(group, name: str, data: np.ndarray, chunks: tuple, level: int = 1):
    """A chunked gzip(level) + shuffle dataset holding `data`, its chunks compressed in parallel."""
    data = np.ascontiguousarray(data)
    dset = group.create_dataset(name, shape=data.shape, dtype=data.dtype, chunks=chunks,
                                compression="gzip", compression_opts=level, shuffle=True)
    starts = list(product(*(range(0, n, c) for n, c in zip(data.shape, chunks))))
    pool = _executor()
    encoded = [pool.submit(lambda at=at: encode_chunk(_chunk_at(data, at, chunks), level)) for at in starts]
    for s, fut in zip(starts, encoded):
        dset.id.write_direct_chunk(s, fut.result())
    return dset
