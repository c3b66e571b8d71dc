"""The run's writer under MPI: every rank writes its own particles, rank 0 joins them (no gather).

`pydem run` on P ranks (pydem/run_loop.py) uses this writer for snapshots without contacts. At each
snapshot every rank copies only the particles it owns (on the GPU, the same deferred device-to-host
copies as one GPU) and its writer thread writes them to `snap_<step>.rank<r>.h5`, compressing on that
rank's cores. Rank 0's writer thread then writes `snap_<step>.h5`, whose datasets are virtual datasets
over the P parts (pydem/io/parallel.py), and the XDMF index; readers see the single-writer layout.

No collective runs for a snapshot: rank 0 waits for the parts on disk (a part appears by an atomic
rename, so one that exists is whole) and reads their particle counts from them. So no rank holds the
whole system, no rank waits on another to step on, and a rank that fails cannot leave another's writer
stuck in a collective. The folder must be shared by all ranks (it must be for the parts to be read as
one file anyway). Checkpoints go the same way (pydem/io/checkpoint_parts.py). Snapshots with contacts
are still gathered (run_loop uses RunWriter for them): their forces need partners other ranks own.
"""
from __future__ import annotations

import time

from .checkpoint import snapshot_meta
from .checkpoint_parts import capture_head, capture_part, write_checkpoint_master, write_checkpoint_part
from .h5md import value_dtype
from .parallel import part_steps, wait_for_parts, write_master, write_part
from .writer import RunWriter, snapshot_name
from .xdmf import write_xdmf

PART_WAIT_S = 600.0      # how long rank 0 waits for another rank's part before it calls the write failed


class PartsWriter(RunWriter):
    def __init__(self, out_dir, rank: int, nranks: int, barrier, first_step: int = 0, max_pending: int = 2, **kw):
        """barrier(): all ranks, once, after each has removed its parts of steps from `first_step` on
        left by an earlier run in this folder (rank 0 must never join a stale part)."""
        super().__init__(out_dir, write=True, max_pending=2 * max_pending, **kw)  # (rank 0: part + master jobs)
        self.rank, self.nranks = int(rank), int(nranks)
        for prefix in ("snap", "checkpoint"):
            for step, p in part_steps(self.dir, self.rank, prefix).items():
                if step >= first_step:
                    p.unlink()
        barrier()

    def _snapshot(self, sim):
        self._raise()                   # an earlier write failed: stop before taking copies
        state = sim.local_state_deferred()
        precision = sim.scene.options.precision
        meta = {**snapshot_meta(sim), "write_contacts": False}
        path = self.dir / snapshot_name(sim.step)
        self._submit(("part", path, state, meta))
        if self.rank == 0:
            self._submit(("master", path, dict(step=sim.step, time=sim.time), meta, precision))

    def checkpoint(self, sim, spec, name: str | None = None, wait: bool = False):
        """Each rank writes its part (pydem/io/checkpoint_parts.py), rank 0 the file joining them; no
        collective. wait: return once this rank's files are on disk (rank 0: the joining file too)."""
        path = self.dir / (name or f"checkpoint_{sim.step:010d}.h5")
        self._submit(("checkpoint-part", path, capture_part(sim)))
        if self.rank == 0:
            self._submit(("checkpoint-master", path, capture_head(sim, spec)))
        if wait:
            self.flush()
        return path

    def _do(self, job):
        t0 = time.perf_counter()
        if job[0] == "checkpoint-part":
            written = write_checkpoint_part(job[1], self.rank, job[2], fsync=self.fsync)
        elif job[0] == "checkpoint-master":
            written = write_checkpoint_master(job[1], wait_for_parts(job[1], self.nranks, PART_WAIT_S), job[2],
                                              fsync=self.fsync)
        elif job[0] == "part":
            _, path, state, meta = job
            state = state()
            t1 = time.perf_counter()
            written = write_part(path, self.rank, state, meta, fsync=self.fsync)
            self.phase_seconds["state"] += t1 - t0
            self.phase_seconds["file"] += time.perf_counter() - t1
        elif job[0] == "master":
            _, path, head, meta, precision = job
            counts = wait_for_parts(path, self.nranks, PART_WAIT_S)
            t1 = time.perf_counter()
            written = write_master(path, counts, head, meta, fsync=self.fsync)
            self.entries[int(head["step"])] = dict(file=path.name, step=int(head["step"]), time=float(head["time"]),
                                                   n=int(sum(counts)), float_bytes=value_dtype(precision)().itemsize)
            write_xdmf(self.xdmf_path, list(self.entries.values()), fsync=self.fsync)
            self.phase_seconds["index"] += time.perf_counter() - t1
        else:
            return super()._do(job)
        self.written.append(written)
        self.write_seconds += time.perf_counter() - t0

