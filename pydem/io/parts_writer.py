"""The run's writer under MPI: every rank writes its own particles, rank 0 joins them (no gather).

`pydem run` on P ranks (pydem/run_loop.py) uses this writer for snapshots without contacts. At each
snapshot every rank copies only the particles it owns (on the GPU, the same deferred device-to-host
copies as one GPU) and its writer thread writes them to `snap_<step>.np<P>.rank<r>.h5`, compressing on
that rank's cores. Rank 0's writer thread then writes `snap_<step>.h5`, whose datasets are virtual datasets
over the P parts (pydem/io/parallel.py), and the XDMF index; readers see the single-writer layout.
The rank count in a part's name keeps a run on another rank count (a restart on more nodes) from
overwriting the parts an existing `snap_<step>.h5` joins; once the new joining file is in place, the
step's parts of other layouts are removed.

No collective runs for a snapshot: rank 0 waits for this run's parts on disk (a part appears by an
atomic rename, so one that exists is whole; every part carries the run's id, so an earlier run's part
is never joined) and reads their particle counts from them. So no rank holds the whole system and no
rank waits on another to step on. A rank that cannot write its part leaves a marker that rank 0
reports at once. The folder must be shared by all ranks (it must be for the parts to be read as one
file anyway). Checkpoints go the same way (pydem/io/checkpoint_parts.py). Runs with contacts gather
instead (run_loop uses RunWriter for them): their forces need partners that other ranks own.
"""
from __future__ import annotations

import time
import uuid

from .checkpoint_parts import write_checkpoint_master, write_checkpoint_part
from .parallel import mark_failed, part_name, remove_other_layouts, wait_for_parts, write_master, write_part
from .writer import RunWriter, _value

PART_WAIT_S = 600.0      # how long rank 0 waits for a part with no sign of progress before the write fails


class PartsWriter(RunWriter):
    def __init__(self, out_dir, rank: int, nranks: int, bcast, max_pending: int = 2, **kw):
        """bcast(obj): rank 0's obj on every rank (a collective, once). It hands out this run's id, which
        every part carries: rank 0 joins only parts of this run, never one an earlier run in the folder
        left (the earlier run's files stay as they were until this run replaces them)."""
        super().__init__(out_dir, write=True, max_pending=2 * max_pending, **kw)  # (rank 0: part + master jobs)
        self.rank, self.nranks = int(rank), int(nranks)
        self.run_id = bcast(uuid.uuid4().hex if self.rank == 0 else None)
        self._writers.update({"part": self._write_part, "master": self._write_master,
                              "checkpoint-part": self._write_checkpoint_part,
                              "checkpoint-master": self._write_checkpoint_master})

    # ---- the jobs: this rank's part, and on rank 0 the file joining the parts ---------------------------
    def _snapshot_jobs(self, sim, path) -> list:
        meta = sim.snapshot_meta()
        jobs = [("part", path, sim.local_state_deferred(), meta)]
        if self.rank == 0:
            jobs.append(("master", path, dict(step=sim.step, time=sim.time, n=sim.n), meta, meta["precision"]))
        return jobs

    def _checkpoint_jobs(self, sim, spec, path) -> list:
        """Each rank writes its part (pydem/io/checkpoint_parts.py), rank 0 the file joining them; no
        collective."""
        jobs = [("checkpoint-part", path, sim.checkpoint_part())]
        if self.rank == 0:
            jobs.append(("checkpoint-master", path, {**sim.checkpoint_part_head(spec), "n": sim.n}))
        return jobs

    def _joined(self, path, n: int, nranks_in_names: bool = False) -> list[int]:
        """The parts' particle counts once all of this run's parts of `path` are on disk."""
        counts = wait_for_parts(path, self.nranks, PART_WAIT_S, run_id=self.run_id, nranks_in_names=nranks_in_names)
        if sum(counts) != n:
            raise OSError(f"the parts of {path.name} hold {sum(counts)} particles, not the run's {n}")
        return counts

    def _own_part(self, path, write, nranks=None):
        """Write this rank's part; on failure leave a marker that rank 0's wait reports at once."""
        try:
            return write()
        except Exception as exc:
            mark_failed(part_name(path, self.rank, nranks), self.run_id, exc)
            raise

    # ---- how each job is written ------------------------------------------------------------------------
    def _write_part(self, job):
        _, path, state, meta = job
        t = time.perf_counter()
        state = _value(state)
        t = self._phase("state", t)
        written = self._own_part(path, lambda: write_part(path, self.rank, state, meta, self.fsync, run_id=self.run_id,
                                                          nranks=self.nranks), nranks=self.nranks)
        self._phase("file", t)
        return written

    def _write_master(self, job):
        _, path, head, meta, precision = job
        counts = self._joined(path, head["n"], nranks_in_names=True)
        t = time.perf_counter()
        written = write_master(path, counts, head, meta, fsync=self.fsync, nranks_in_names=True)
        remove_other_layouts(path, self.nranks)      # (no joining file refers to them any more)
        self._index(path, head["step"], head["time"], sum(counts), precision)
        self._phase("index", t)
        return written

    def _write_checkpoint_part(self, job):
        _, path, part = job
        return self._own_part(path, lambda: write_checkpoint_part(path, self.rank, part, self.fsync,
                                                                  run_id=self.run_id))

    def _write_checkpoint_master(self, job):
        _, path, head = job
        return write_checkpoint_master(path, self._joined(path, head["n"]), head, self.fsync, run_id=self.run_id)
