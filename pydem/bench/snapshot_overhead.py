"""Snapshot overhead: a run writing a snapshot every `every` steps against the same run writing none.

    from pydem.bench.snapshot_overhead import snapshot_overhead_bench
    from pydem.bench.scenes import sc_dense
    from pydem import Simulation
    r = snapshot_overhead_bench(lambda: Simulation(sc_dense(100, backend="cuda")), every=1000, steps=2000)

The run without snapshots goes first and again last; `seconds_without` is their mean and
`baseline_spread` their difference over it, the drift of the machine within the bench, to hold a
stall against. Each run starts from a fresh simulation built by `sim_factory` and takes 200 warm-up steps first
(the timing rule of pydem.bench.scenes); the runs with snapshots also take one snapshot in their warm-up,
whose time on the stepping thread is reported as `first_snapshot_stepping_seconds` (a run pays it
once). Two figures: `stall`, the stepping time added by taking the
snapshots (host copies and queueing on the stepping thread, and any wait for a full queue), and
`overhead`, the time until the last file is on disk as well. Compression: gzip level 1 + shuffle.

A third run takes the same snapshots but writes no file (the writer thread only waits for the
copies and finishes the state): its stall, `copy_only_stall`, is what the copies cost stepping,
so `stall - copy_only_stall` is what compression and file writing cost it (CPU and GIL shared with
the stepping thread). With `stepping_thread_snapshot_seconds` (time inside the snapshot calls) this
says where a stall comes from.
"""
from __future__ import annotations

from pathlib import Path
import shutil
import tempfile
import time

from ..io.writer import RunWriter


def _timed(sim, steps, observers, writer=None):
    """(seconds until stepping is done, seconds until the writer has also finished)"""
    sync = getattr(sim.backend, "synchronize", None)
    t0 = time.perf_counter()
    sim.run(steps=steps, observers=observers)
    if sync:
        sync()
    t_step = time.perf_counter() - t0
    if writer is not None:
        writer.close()
    return t_step, time.perf_counter() - t0


class CopyOnlyWriter(RunWriter):
    """Takes snapshots exactly as RunWriter does, then drops them unwritten."""

    def _do(self, job):
        t0 = time.perf_counter()
        state = job[2]
        if callable(state):
            state()
        self.phase_seconds["state"] += time.perf_counter() - t0
        self.written.append(job[1])


def _ready(sim_factory, warmup, writer_cls=None, out_dir=None) -> tuple:
    """A fresh simulation after its warm-up steps; with a writer class, also one snapshot taken and
    finished (one-time costs: pinned buffers, first kernel launches). (sim, the stepping thread's
    seconds in that first snapshot)"""
    sim = sim_factory()
    sim.run(steps=warmup)
    if writer_cls is None:
        return sim, 0.0
    w = writer_cls(Path(out_dir) / "warmup")
    w.snapshot(sim)
    w.close()
    return sim, w.queue_seconds


def snapshot_overhead_bench(sim_factory, every: int = 1000, steps: int = 2000, warmup: int = 200,
                            contacts: bool = False, out_dir=None) -> dict:
    tmp = out_dir or tempfile.mkdtemp(prefix="pydem-bench-")
    try:
        base, _ = _ready(sim_factory, warmup)
        t_none, _ = _timed(base, steps, [])
        sim, first = _ready(sim_factory, warmup, RunWriter, tmp)
        w = RunWriter(tmp, contacts=contacts)
        t_stepping, t_snap = _timed(sim, steps, [(every, w.snapshot)], w)
        copy_sim, _ = _ready(sim_factory, warmup, CopyOnlyWriter, tmp)
        c = CopyOnlyWriter(Path(tmp) / "copy-only")
        t_copy, _ = _timed(copy_sim, steps, [(every, c.snapshot)], c)
        base2, _ = _ready(sim_factory, warmup)            # the baseline again, last: drift shows
        t_none2, _ = _timed(base2, steps, [])
        baselines = (t_none, t_none2)
        t_none = 0.5 * (t_none + t_none2)
        n = sim.n
        return dict(n=n, steps=steps, every=every, snapshots=len(w.written), seconds_without=t_none,
                    baseline_seconds=baselines, baseline_spread=abs(baselines[1] - baselines[0]) / t_none,
                    seconds_with=t_snap, overhead=t_snap / t_none - 1.0, stepping_with=t_stepping,
                    stall=t_stepping / t_none - 1.0, writer_seconds=w.write_seconds,
                    writer_phase_seconds=dict(w.phase_seconds), stepping_thread_snapshot_seconds=w.queue_seconds,
                    first_snapshot_stepping_seconds=first,
                    copy_only_stepping=t_copy, copy_only_stall=t_copy / t_none - 1.0,
                    copy_only_stepping_thread_seconds=c.queue_seconds,
                    copy_only_state_seconds=c.phase_seconds["state"],
                    particle_steps_per_s_without=n * steps / t_none, particle_steps_per_s_with=n * steps / t_snap,
                    compression="gzip level 1 + shuffle", backend=sim.backend_name)
    finally:
        if out_dir is None:
            shutil.rmtree(tmp, ignore_errors=True)
