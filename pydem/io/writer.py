"""The run's writer: snapshots and checkpoints go to files on a background thread.

The stepping thread only copies the state to host arrays (state(), raw_state(), contact data) and
queues them; a writer thread compresses and writes the HDF5 files (atomically) and keeps the XDMF
index up to date. The queue is bounded (`max_pending`, default 2): if the disk is slower than the
snapshot cadence the run waits instead of piling up copies in memory. An error in the writer thread
is raised in the stepping thread at the next snapshot or at close(), never swallowed.

Where the time goes, and why it does not stall stepping:
- CUDA: state_deferred() copies the state device-to-device in stream order (microseconds), then
  device-to-host into pinned memory on a copy stream of its own; stepping carries on at once. The
  writer thread waits for those copies, puts the particles in id order and writes.
- Compression: HDF5 deflates on the calling thread, one chunk after another; datasets of several
  chunks are instead deflated on a thread pool (pydem/io/deflate.py, zlib releases the GIL) and
  stored with direct chunk writes, the same gzip level 1 + shuffle format.
- NumPy backend: the copies are plain host copies; the writer thread then shares the CPU with
  stepping, so the overlap is what NumPy's GIL-free kernels leave.
`pydem.bench.snapshot_overhead.snapshot_overhead_bench` (`pydem bench --snapshot-overhead`) measures the cost.

Who writes: here one process writes every file (a run on many ranks with contacts gathers, and rank 0
writes); PartsWriter (pydem/io/parts_writer.py) has each rank write its own part and rank 0 the file
joining them. Both share this class's queue, thread, error and index handling; they differ only in the
jobs a snapshot or checkpoint makes (`_snapshot_jobs`, `_checkpoint_jobs`) and how each kind of job
is written (`_writers`).

What the writers read of the driver they observe (pydem.Simulation, MultiDomainSimulation), all plain
data: `step`, `time`, `n`, `snapshot_meta(kind)`, `state_deferred()` (a Deferred state),
`snapshot_with_contacts()` (the state and a Deferred of its contact arrays), `checkpoint_record(spec)`;
for per-rank parts `local_state_deferred()`, `checkpoint_part()` and `checkpoint_part_head(spec)`.
"""
from __future__ import annotations

from pathlib import Path
import queue
import sys
import threading
import time

from ..deferred import Deferred
from ..errors import OutputError
from .checkpoint import write_checkpoint_data
from .h5md import value_dtype, write_snapshot
from .xdmf import entries_from_run, write_xdmf


def _is_file_error(err: BaseException) -> bool:
    """A file that could not be written: an OSError (full disk, quota, permissions), or the
    RuntimeError h5py raises when it cannot finish a file (a full disk often shows only when HDF5
    flushes at close: "unable to extend file properly")."""
    if isinstance(err, OSError):
        return True
    if isinstance(err, RuntimeError):
        tb = err.__traceback__
        while tb is not None and tb.tb_next is not None:
            tb = tb.tb_next
        return tb is not None and tb.tb_frame.f_globals.get("__name__", "").startswith("h5py")
    return False


def _h5py_release_error(exc_type, exc, tb) -> bool:
    """The RuntimeError h5py reports, from its own code only, for each object of a file whose write
    failed ("file write failed ... No space left on device") as it lets the object go."""
    if exc_type is None or not issubclass(exc_type, RuntimeError) or "file write failed" not in str(exc):
        return False
    modules = []
    while tb is not None:
        modules.append(tb.tb_frame.f_globals.get("__name__", ""))
        tb = tb.tb_next
    return bool(modules) and all(m == "h5py" or m.startswith("h5py.") for m in modules)


def quiet_h5py_release_errors():
    """Leave out h5py's report of each object it fails to release after a failed write: on a full disk
    that was dozens of tracebacks around the run's one-line error, all consequences of it. Every other
    exception still reaches the hooks as before. (Installed once, by the first writer.)"""
    if getattr(sys.excepthook, "_pydem_quiet", False):
        return
    except_hook, unraisable_hook = sys.excepthook, sys.unraisablehook

    def excepthook(t, v, tb):          # (Cython prints a __dealloc__ error through sys.excepthook first)
        if not _h5py_release_error(t, v, tb):
            except_hook(t, v, tb)

    def unraisablehook(u):             # (... then reports it as "Exception ignored in")
        if not _h5py_release_error(u.exc_type, u.exc_value, u.exc_traceback):
            unraisable_hook(u)
    excepthook._pydem_quiet = True
    sys.excepthook, sys.unraisablehook = excepthook, unraisablehook


def _reraise(path, err: BaseException):
    """A file error becomes an OutputError naming the file; anything else is a fault in pydem,
    raised as itself."""
    if _is_file_error(err):
        raise OutputError(path, err) from err
    raise err


def _wait_for_copies(job):
    """A snapshot job that will not be written: wait for its device-to-host copies anyway, so its
    pinned buffers are not handed out again while a copy still fills them."""
    state = job[2] if job[0] in ("snapshot", "part") else None
    if isinstance(state, Deferred):
        state.wait()


def _value(state):
    """A job's state: as it is, or finished now (a Deferred, or any function returning it)."""
    return state() if callable(state) else state


def snapshot_name(step: int) -> str:
    return f"snap_{step:010d}.h5"


def checkpoint_name(step: int) -> str:
    return f"checkpoint_{step:010d}.h5"


class RunWriter:
    def __init__(self, out_dir, contacts: bool = False, background: bool = True, max_pending: int = 2,
                 fsync: bool = True, resume_step: int | None = None, xdmf_name: str = "run.xdmf",
                 write: bool = True):
        self.dir = Path(out_dir)
        self.write = write            # False on MPI ranks other than 0: gather (collectives), write nothing
        quiet_h5py_release_errors()
        if write:
            try:
                self.dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:          # (a file in the way, no permission, a read-only file system)
                raise OutputError(self.dir, exc) from exc
        self.contacts = contacts
        self.fsync = fsync
        self.xdmf_path = self.dir / xdmf_name
        self.entries = {e["step"]: e for e in entries_from_run(self.dir, resume_step)} if resume_step is not None else {}
        self.error: tuple | None = None           # (file, exception) of a failed write
        self.write_seconds = 0.0
        self.phase_seconds = dict(state=0.0, file=0.0, index=0.0)   # where the writer's time goes
        self.queue_seconds = 0.0            # time the stepping thread spent taking and queueing snapshots
        self.written: list[Path] = []
        # how each kind of job is written: job -> the file written (PartsWriter adds its own kinds)
        self._writers = {"snapshot": self._write_snapshot, "checkpoint": self._write_checkpoint}
        self.background = background
        if background:
            self.q: queue.Queue = queue.Queue(maxsize=max_pending)
            self.thread = threading.Thread(target=self._loop, name="pydem-writer", daemon=True)
            self.thread.start()

    # ---- called by the stepping thread --------------------------------------------------------------
    def snapshot(self, sim):
        """Observer: queue a snapshot of `sim` at its current step."""
        t0 = time.perf_counter()
        try:
            self._snapshot(sim)
        finally:
            self.queue_seconds += time.perf_counter() - t0     # the stepping thread's own share

    def _snapshot(self, sim):
        self._raise()                   # an earlier write failed: stop before taking copies
        for job in self._snapshot_jobs(sim, self.dir / snapshot_name(sim.step)):
            self._submit(job)

    def checkpoint(self, sim, spec, name: str | None = None, wait: bool = False) -> Path:
        """Queue a checkpoint of `sim` at its current step; wait: return once its files are on disk."""
        path = self.dir / (name or checkpoint_name(sim.step))
        for job in self._checkpoint_jobs(sim, spec, path):
            self._submit(job)
        if wait:
            self.flush()
        return path

    # ---- the jobs (kind, path, ...) a snapshot or checkpoint makes: one file each here ---------------
    def _snapshot_jobs(self, sim, path) -> list:
        if self.contacts:           # contacts and wall forces (their history reads cost a full pass)
            # the device reads happen here; the contact forces are worked out on the writer thread
            state, contacts = sim.snapshot_with_contacts()
        else:                       # copies now; id order and float64 on the writer thread
            state, contacts = sim.state_deferred(), None
        meta = {**sim.snapshot_meta(), "write_contacts": self.contacts}
        return [("snapshot", path, state, meta, contacts)]

    def _checkpoint_jobs(self, sim, spec, path) -> list:
        return [("checkpoint", path, sim.checkpoint_record(spec))]

    def _submit(self, job):
        if self.error is not None:
            _wait_for_copies(job)       # dropped unwritten: its pinned buffers must be filled first
            self._raise()
        if not self.write:
            return
        if self.background:
            self.q.put(job)
        else:
            try:
                self._do(job)
            except Exception as exc:
                _reraise(job[1], exc)

    def flush(self):
        if self.background:
            self.q.join()
        self._raise()

    def close(self):
        if self.background and self.thread.is_alive():
            self.q.put(None)
            self.thread.join()
        self._raise()

    def _raise(self):
        if self.error is not None:
            (path, err), self.error = self.error, None
            _reraise(path, err)

    # ---- the writer thread ------------------------------------------------------------------------
    def _loop(self):
        while True:
            job = self.q.get()
            try:
                if job is None:
                    return
                if self.error is None:
                    self._do(job)
                else:
                    _wait_for_copies(job)     # dropped unwritten: its pinned buffers must be filled first
            except BaseException as exc:      # reported to the stepping thread (the first error only)
                if self.error is None:
                    self.error = (job[1], exc)
            finally:
                job = None              # let its host buffers (pinned, on the GPU) go back to their pool now
                self.q.task_done()

    def _index(self, path, step, time_, n, precision):
        """The XDMF index, with the snapshot `path` added."""
        self.entries[int(step)] = dict(file=path.name, step=int(step), time=float(time_), n=int(n),
                                       float_bytes=value_dtype(precision)().itemsize)
        try:
            write_xdmf(self.xdmf_path, list(self.entries.values()), fsync=self.fsync)
        except Exception as exc:       # the snapshot is whole by now: the error names the index file
            if not _is_file_error(exc):
                raise
            raise OutputError(self.xdmf_path, exc) from exc

    def _do(self, job):
        t0 = time.perf_counter()
        written = self._writers[job[0]](job)
        self.written.append(written)
        self.write_seconds += time.perf_counter() - t0

    def _phase(self, name: str, since: float) -> float:
        """Add the time since `since` to phase `name`; the time now."""
        now = time.perf_counter()
        self.phase_seconds[name] += now - since
        return now

    def _write_snapshot(self, job) -> Path:
        _, path, state, meta, contacts = job
        t = time.perf_counter()
        state = _value(state)
        t = self._phase("state", t)
        write_snapshot(path, state, meta, None if contacts is None else contacts(), fsync=self.fsync)
        t = self._phase("file", t)
        self._index(path, state["step"], state["time"], len(state["id"]), meta["precision"])
        self._phase("index", t)
        return path

    def _write_checkpoint(self, job) -> Path:
        _, path, data = job
        return write_checkpoint_data(path, data, fsync=self.fsync)
