"""`pydem run`: build or continue a Simulation, write snapshots and checkpoints, handle signals.

Exit statuses (the CLI returns what `execute` returns):
    0   the run reached its end; a final snapshot and checkpoint are on disk
    3   the run went unstable (InstabilityError): one line with the step, particle ids and reason;
        the snapshots on disk are the ones written before, all from checked states (no NaN)
    74  a snapshot or checkpoint could not be written (full disk, quota, permissions): one line
        naming the file and the cause; the files written before it are intact
    75  stopped by SIGTERM or SIGUSR1 (what SLURM sends before a job's time ends): a checkpoint of
        the current step was written and `pydem run --restart CHECKPOINT` continues the run exactly.
        75 is EX_TEMPFAIL of sysexits.h ("try again"), which a job script can test to requeue.

Output folder (spec.output_dir): snap_<step>.h5 (H5MD), run.xdmf (open in ParaView),
checkpoint_<step>.h5. A fresh run writes a snapshot of step 0, one every spec.snapshot_every steps
(or every round(spec.snapshot_interval / dt) steps), and one at the end; checkpoints every
spec.checkpoint_every steps and at the end. A restart runs to the same end step the original run
had (steps count from step 0), so its result is the uninterrupted run's, bit for bit.
"""
from __future__ import annotations

import dataclasses
import math
import signal
import sys
import threading
import time

from .errors import InstabilityError, OutputError

EXIT_OK = 0
EXIT_UNSTABLE = 3
EXIT_SIGNAL = 75
EXIT_OUTPUT = 74          # EX_IOERR of sysexits.h: a snapshot or checkpoint could not be written
SIGNALS = ("SIGTERM", "SIGUSR1")


class _Stop(Exception):
    pass


def _end_step(sim, spec) -> int:
    if spec.steps is not None:
        return int(spec.steps)
    if spec.duration is not None:
        return int(math.ceil(spec.duration / sim.dt - 1e-9))
    return sim.step + 1000


def _snapshot_every(sim, spec) -> int | None:
    if spec.snapshot_every:
        return int(spec.snapshot_every)
    if spec.snapshot_interval:
        return max(1, int(round(spec.snapshot_interval / sim.dt)))
    return None


def execute(scene, spec, restart: str | None = None, progress: bool = True, backend: str | None = None,
            signal_check_every: int = 100, background: bool = True, out=None, output_dir: str | None = None) -> int:
    """Run `scene` as `spec` says (or continue the checkpoint `restart`); returns the exit status."""
    from .decomposition.launch import make_driver
    from .io import clean_stale_temps, read_checkpoint
    from .scene_file import RunSpec
    out = out or sys.stdout
    if restart:
        ck = read_checkpoint(restart, rank=_this_rank())
        spec = spec or ck["spec"] or RunSpec()
        if output_dir:
            spec = dataclasses.replace(spec, output_dir=output_dir)
        sim, ranks = make_driver(ck["scene"], spec, backend or ck["backend"], raw=ck["raw"], step=ck["step"])
        if ranks.root:
            how = ["each rank read its own part"] if "decomposition_part" in ck["raw"] else []
            how += [sim.restored] if sim.restored else []
            print(f"pydem: continuing {restart} at step {sim.step} ({sim.backend_name}, "
                  f"{sim.scene.options.precision}, {ranks.size} rank(s){''.join('; ' + h for h in how)})", file=out)
    else:
        spec = spec or RunSpec()
        sim, ranks = make_driver(scene, spec, backend)
    end = _end_step(sim, spec)
    every = _snapshot_every(sim, spec)
    if ranks.root:
        clean_stale_temps(spec.output_dir)
    writer = _writer(spec, sim, ranks, restart, background)

    caught: list[str] = []

    def on_signal(signum, frame):
        if not caught:
            caught.append(signal.Signals(signum).name)

    def check_signal(s):
        # all ranks stop at the same step: on a signal to any rank, or when any rank's writer failed
        signalled, failed = ranks.any_of([bool(caught), writer.error is not None])
        if failed:
            if writer.error is not None:
                writer.flush()                # this rank's failure raises here (execute reports it, exit 74)
            time.sleep(5)                     # another rank's: let it report its own error first, then stop
            raise OutputError(spec.output_dir, OSError("another rank could not write its files"))
        if signalled:
            if not caught:
                caught.append("a signal to another rank")
            raise _Stop()

    observers = []
    if every:
        observers.append((every, writer.snapshot))
    if spec.checkpoint_every:
        observers.append((int(spec.checkpoint_every), lambda s: writer.checkpoint(s, spec)))
    observers.append((max(1, int(signal_check_every)), check_signal))   # last: this step's files first

    previous = {}
    if threading.current_thread() is threading.main_thread():
        for name in SIGNALS:
            sig = getattr(signal, name, None)
            if sig is not None:
                previous[sig] = signal.signal(sig, on_signal)
    start_step, t0 = sim.step, time.perf_counter()
    try:
        return _steps(sim, spec, writer, observers, restart, end, every, caught, ranks, start_step, t0,
                      progress, out)
    except OutputError as exc:
        print(f"pydem: error: {exc}; stopped at step {sim.step}; the files written before are intact "
              f"(every write is atomic); free space or fix the folder, then `pydem run --restart` the "
              f"newest checkpoint (exit status {EXIT_OUTPUT})", file=sys.stderr, flush=True)
        ranks.abort(EXIT_OUTPUT)
        return EXIT_OUTPUT
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
        if writer.background and writer.thread.is_alive():
            writer.q.put(None)


def _this_rank():
    """(rank, ranks) under an MPI launcher with several ranks, else None (mpi4py is imported only then)."""
    from .decomposition.launch import launched_ranks
    if launched_ranks() <= 1:
        return None
    from mpi4py import MPI
    return MPI.COMM_WORLD.Get_rank(), MPI.COMM_WORLD.Get_size()


def _writer(spec, sim, ranks, restart, background):
    """One process: RunWriter. Several ranks: each writes its own particles of a snapshot and rank 0 joins
    the parts (PartsWriter); with contacts, every rank gathers what a file holds and rank 0 writes it."""
    from .io import RunWriter
    resume = sim.step if (restart and ranks.root) else None
    if ranks.size > 1 and not spec.contacts:
        from .io.parts_writer import PartsWriter
        return PartsWriter(spec.output_dir, ranks.rank, ranks.size, ranks.bcast, background=background,
                           resume_step=resume)
    return RunWriter(spec.output_dir, contacts=spec.contacts, background=background, resume_step=resume,
                     write=ranks.root)


def _steps(sim, spec, writer, observers, restart, end, every, caught, ranks, start_step, t0, progress, out) -> int:
    """The run proper: snapshots, stepping, the last files; the exit status."""
    if not restart:
        writer.snapshot(sim)
    try:
        if end > sim.step:
            sim.run(steps=end - sim.step, observers=observers, progress=progress)
    except _Stop:
        path = writer.checkpoint(sim, spec, wait=True)
        writer.close()
        if ranks.root:
            print(f"pydem: {caught[0]} at step {sim.step}: checkpoint written to {path}; "
                  f"continue with `pydem run --restart {path}` (exit status {EXIT_SIGNAL})", file=out, flush=True)
        return EXIT_SIGNAL
    except InstabilityError as exc:
        print(f"pydem: {exc}", file=sys.stderr, flush=True)
        try:
            writer.close()              # the snapshots before the blow-up still go to disk
        except OutputError as out_exc:  # reported too, but the run's status stays "unstable"
            print(f"pydem: error: {out_exc}", file=sys.stderr, flush=True)
        ranks.abort(EXIT_UNSTABLE)          # under MPI the other ranks cannot go on alone
        return EXIT_UNSTABLE
    except OutputError:
        raise                               # execute() reports it (all ranks stop)
    except Exception:
        if ranks.size > 1:                  # a failure on one rank would leave the others waiting
            import traceback
            traceback.print_exc()
            ranks.abort(1)
        raise
    if not (every and sim.step % every == 0) or sim.step == start_step:
        writer.snapshot(sim)
    if not (spec.checkpoint_every and sim.step % int(spec.checkpoint_every) == 0 and sim.step != start_step):
        writer.checkpoint(sim, spec)
    writer.close()
    wall = time.perf_counter() - t0
    steps = sim.step - start_step
    rate = sim.n * steps / sim.wall_time if sim.wall_time > 0 else float("nan")
    if not ranks.root:
        return EXIT_OK
    print(f"pydem: {steps} steps ({start_step} -> {sim.step}, t = {sim.time:.6g} s), N = {sim.n}, "
          f"wall {wall:.2f} s (stepping {sim.wall_time:.2f} s, writing {writer.write_seconds:.2f} s in the "
          f"background), {rate:.3g} particle-steps/s on {ranks.size} rank(s); output in {spec.output_dir}",
          file=out, flush=True)
    return EXIT_OK
