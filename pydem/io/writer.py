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
"""
from __future__ import annotations

from pathlib import Path
import queue
import sys
import threading
import time

import numpy as np

from ..errors import OutputError
from .checkpoint import capture_checkpoint, snapshot_meta, write_checkpoint_data
from .forces import contact_data, needs_raw_state
from .h5md import value_dtype, write_snapshot
from .xdmf import entries_from_run, write_xdmf


class _Frozen:
    """What `contact_data` reads from a simulation, copied to the host at one step."""

    def __init__(self, sim, state):
        f = sim.model.features
        self.model = sim.model
        self._state = state
        self._contacts = sim.contacts()
        self._raw = {k: np.array(v) for k, v in sim.raw_state().items()} if needs_raw_state(f) else None

    def state(self):
        return self._state

    def contacts(self):
        return self._contacts

    def raw_state(self):
        return self._raw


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
    wait = getattr(state, "wait", None)
    if wait is not None:
        wait()


def snapshot_name(step: int) -> str:
    return f"snap_{step:010d}.h5"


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
        frozen = None
        if self.contacts:           # contacts and wall forces (their history reads cost a full pass)
            state = sim.state()
            state["step"], state["time"] = sim.step, sim.time
            # the device reads happen here; the contact forces are worked out on the writer thread
            frozen = _Frozen(sim, state)
        else:                       # copies now; id order and float64 on the writer thread
            state = sim.state_deferred()
        meta = {**snapshot_meta(sim), "write_contacts": self.contacts}
        path = self.dir / snapshot_name(sim.step)
        self._submit(("snapshot", path, state, meta, frozen, sim.scene.options.precision))

    def checkpoint(self, sim, spec, name: str | None = None, wait: bool = False) -> Path:
        path = self.dir / (name or f"checkpoint_{sim.step:010d}.h5")
        self._submit(("checkpoint", path, capture_checkpoint(sim, spec)))
        if wait:
            self.flush()
        return path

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
        if job[0] == "snapshot":
            _, path, state, meta, frozen, precision = job
            if callable(state):
                state = state()
            t1 = time.perf_counter()
            cdata = None if frozen is None else contact_data(frozen, state, pairs=self.contacts)
            write_snapshot(path, state, meta, cdata, fsync=self.fsync)
            t2 = time.perf_counter()
            self._index(path, state["step"], state["time"], len(state["id"]), precision)
            for k, dt in (("state", t1 - t0), ("file", t2 - t1), ("index", time.perf_counter() - t2)):
                self.phase_seconds[k] += dt
        else:
            _, path, data = job
            write_checkpoint_data(path, data, fsync=self.fsync)
        self.written.append(path)
        self.write_seconds += time.perf_counter() - t0
