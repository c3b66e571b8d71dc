"""Transports: how packs of particle state move between subdomains.

One interface, written SPMD over the subdomains a process hosts (`ranks`): every call takes one
item per hosted subdomain and returns one per hosted subdomain.

    exchange(sends, sources=None) -> recvs
        sends[k] = {dest rank: pack} for hosted subdomain k (a pack: dict of NumPy arrays);
        recvs[k] = {source rank: pack}. `sources[k]`, when known (the fixed halo pattern between
        redistributions), lets a transport skip the size handshake.
    allreduce(values, op) -> array   values[k] an array; "sum" | "max" | "min" over all ranks.
    allgather(values) -> list        one object per rank, in rank order, on every rank.
    node_rank(rank) -> int           the rank among those of its node (which GPU of the node is its)
    device_packs                     whether packs may hold device arrays (handed over in one process)

LocalTransport hosts every subdomain in one process and hands packs over by copy (the model of
GPUs of one process, where the copy is a peer-to-peer cudaMemcpyPeerAsync on its own stream).
MPITransport hosts one subdomain per MPI rank (mpi4py, one rank per GPU); packs are staged through
one contiguous host byte buffer per message (a CUDA-aware MPI could take device buffers instead).
"""
from __future__ import annotations

import json

import numpy as np

_OPS = {"sum": np.sum, "max": np.max, "min": np.min}


class Transport:
    ranks: list          # global ranks of the subdomains this process hosts
    size: int            # number of ranks in all
    device_packs = False  # packs travel through host memory (a GPU subdomain stages them as NumPy)

    def exchange(self, sends, sources=None):
        raise NotImplementedError

    def allreduce(self, values, op="sum"):
        raise NotImplementedError

    def allgather(self, values):
        raise NotImplementedError

    def node_rank(self, rank: int) -> int:
        """Subdomain `rank`'s place among the subdomains of its node: here, every one is this process's."""
        return rank


def _handed_over(v):
    """A message's copy of a pack array: NumPy arrays are copied; a device array (CuPy, a fresh gather
    made for this message) is handed over as it is, and the receiver copies it onto its own GPU
    (a copy here would first land on the current device)."""
    return np.array(v, copy=True) if type(v) is np.ndarray else v      # (tests/fake_cupy's device arrays
    #                                                                       subclass np.ndarray: handed over)


class LocalTransport(Transport):
    """All `size` subdomains in this process; messages are copies of the packs."""

    device_packs = True  # a GPU subdomain's pack stays on its GPU; the receiver copies it across

    def __init__(self, size: int):
        self.size = int(size)
        self.ranks = list(range(self.size))
        self.bytes_moved = 0
        self.messages = 0

    def exchange(self, sends, sources=None):
        recvs = [dict() for _ in self.ranks]
        for src, out in zip(self.ranks, sends):
            for dst, pack in out.items():
                if dst == src:
                    raise ValueError(f"rank {src} sends to itself")
                copy = {k: _handed_over(v) for k, v in pack.items()}
                self.bytes_moved += sum(v.nbytes for v in copy.values())
                self.messages += 1
                recvs[dst][src] = copy
        if sources is not None:
            for k, (got, want) in enumerate(zip(recvs, sources)):
                if set(got) != set(want):
                    raise RuntimeError(f"rank {k}: expected messages from {sorted(want)}, got {sorted(got)}")
        return recvs

    def allreduce(self, values, op="sum"):
        return _OPS[op](np.stack([np.asarray(v) for v in values]), axis=0)

    def allgather(self, values):
        return list(values)


def encode(pack: dict) -> np.ndarray:
    """One contiguous byte buffer: 8-byte header length, JSON header (name, dtype, shape), raw data."""
    arrays = [(k, np.ascontiguousarray(v)) for k, v in pack.items()]
    head = json.dumps([(k, a.dtype.str, a.shape) for k, a in arrays]).encode()
    parts = [np.array([len(head)], np.int64).view(np.uint8), np.frombuffer(head, np.uint8)]
    parts += [a.reshape(-1).view(np.uint8) for _, a in arrays]
    return np.concatenate(parts) if parts else np.zeros(0, np.uint8)


def decode(buf: np.ndarray) -> dict:
    n = int(buf[:8].view(np.int64)[0])
    head = json.loads(bytes(buf[8:8 + n]).decode())
    out, pos = {}, 8 + n
    for k, dt, shape in head:
        dt = np.dtype(dt)
        size = int(np.prod(shape)) * dt.itemsize
        out[k] = buf[pos:pos + size].view(dt).reshape(shape).copy()
        pos += size
    return out


class MPITransport(Transport):
    """One subdomain per MPI rank; point-to-point Isend/Recv of staged host buffers."""

    TAG = 7301

    def __init__(self, comm=None):
        from mpi4py import MPI
        self.MPI = MPI
        self.comm = comm if comm is not None else MPI.COMM_WORLD
        self.size = self.comm.Get_size()
        self.ranks = [self.comm.Get_rank()]
        self.bytes_moved = 0
        self.messages = 0

    def exchange(self, sends, sources=None):
        MPI, comm = self.MPI, self.comm
        (out,) = sends
        me = self.ranks[0]
        bufs = {dst: encode(pack) for dst, pack in out.items()}
        if sources is None:                       # who sends to me? one Alltoall of flags
            flags = np.zeros(self.size, np.int64)
            for dst in bufs:
                flags[dst] = 1
            incoming = np.zeros(self.size, np.int64)
            comm.Alltoall(flags, incoming)
            srcs = [int(r) for r in np.flatnonzero(incoming)]
        else:
            srcs = sorted(int(r) for r in sources[0])
        reqs = [comm.Isend(buf, dest=dst, tag=self.TAG) for dst, buf in bufs.items()]
        got = {}
        status = MPI.Status()
        for src in srcs:
            comm.Probe(source=src, tag=self.TAG, status=status)
            buf = np.empty(status.Get_count(MPI.BYTE), np.uint8)
            comm.Recv(buf, source=src, tag=self.TAG)
            got[src] = decode(buf)
        MPI.Request.Waitall(reqs)
        self.bytes_moved += sum(b.nbytes for b in bufs.values())
        self.messages += len(bufs)
        if me in got:
            raise RuntimeError(f"rank {me} received from itself")
        return [got]

    def allreduce(self, values, op="sum"):
        MPI = self.MPI
        (v,) = values
        v = np.ascontiguousarray(v)
        out = np.empty_like(v)
        self.comm.Allreduce(v, out, op={"sum": MPI.SUM, "max": MPI.MAX, "min": MPI.MIN}[op])
        return out

    def allgather(self, values):
        (v,) = values
        return self.comm.allgather(v)

    def node_rank(self, rank: int) -> int:
        """This rank's rank among the ranks of its node (a collective: every rank calls it together)."""
        return self.comm.Split_type(self.MPI.COMM_TYPE_SHARED, key=self.comm.Get_rank()).Get_rank()
