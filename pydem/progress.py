"""Progress of a long run: steps done/total, simulated time, particle-steps/s, ETA.

On a terminal (stderr is a TTY) a tqdm bar. Elsewhere (a batch job's log, a pipe) a plain line on
stderr every PYDEM_PROGRESS_INTERVAL seconds (default 10; 0: at every update, which comes every 100
steps or fewer), for example

    pydem: steps 1200/5000 (24%), t = 0.00192 s, 3.1e+06 particle-steps/s, ETA 0:00:12

`pydem run --quiet` shows neither.
"""
from __future__ import annotations

import math
import os
import sys
import time

INTERVAL_ENV = "PYDEM_PROGRESS_INTERVAL"
DEFAULT_INTERVAL = 10.0


def interval_from_env() -> float:
    """Seconds between plain progress lines: PYDEM_PROGRESS_INTERVAL, else the default (a bad value
    says so in one line and the default holds: a batch job should not fail on its log's schedule)."""
    text = os.environ.get(INTERVAL_ENV)
    if text is None or not text.strip():
        return DEFAULT_INTERVAL
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and value >= 0):
        print(f"pydem: warning: {INTERVAL_ENV} = {text!r}: must be a number of seconds >= 0; "
              f"using {DEFAULT_INTERVAL:g}", file=sys.stderr, flush=True)
        return DEFAULT_INTERVAL
    return value


def _clock(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class ProgressBar:
    """update(steps, sim_time) after each chunk of steps; close() at the end. `terminal` (default:
    whether stderr is a TTY) picks the tqdm bar; `interval` (default: interval_from_env()) spaces the
    plain lines."""

    def __init__(self, total_steps: int, n_particles: int, dt: float, terminal: bool | None = None,
                 interval: float | None = None, stream=None):
        self.n = n_particles
        self.total = int(total_steps)
        self.t0 = time.perf_counter()
        self.done = 0
        self.stream = stream if stream is not None else sys.stderr
        if terminal is None:
            isatty = getattr(self.stream, "isatty", None)
            terminal = bool(isatty and isatty())
        self.bar = None
        if terminal:
            from tqdm import tqdm
            self.bar = tqdm(total=total_steps, unit="step", file=self.stream, dynamic_ncols=True,
                            mininterval=0.5)
        self.interval = interval if interval is not None else (0.0 if terminal else interval_from_env())
        self.last_line = self.t0

    def update(self, steps: int, sim_time: float):
        self.done += steps
        now = time.perf_counter()
        elapsed = max(now - self.t0, 1e-9)
        rate = self.n * self.done / elapsed
        if self.bar is not None:
            self.bar.set_postfix_str(f"t={sim_time:.4g} s, {rate:.3g} particle-steps/s", refresh=False)
            self.bar.update(steps)
            return
        if now - self.last_line >= self.interval:
            self.last_line = now
            self.stream.write(self.line(sim_time, elapsed) + "\n")
            self.stream.flush()

    def line(self, sim_time: float, elapsed: float) -> str:
        """The plain progress line after `elapsed` seconds, at simulated time `sim_time`."""
        rate = self.n * self.done / max(elapsed, 1e-9)
        share = f" ({100 * self.done / self.total:.0f}%)" if self.total > 0 else ""
        left = (self.total - self.done) * elapsed / self.done if self.done else float("inf")
        return (f"pydem: steps {self.done}/{self.total}{share}, t = {sim_time:.6g} s, {rate:.3g} particle-steps/s, "
                f"ETA {_clock(left)}")

    def close(self):
        if self.bar is not None:
            self.bar.close()
