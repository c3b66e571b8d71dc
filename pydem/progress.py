"""Progress of a long run on the terminal (tqdm): steps, simulated time, particle-steps/s, ETA."""
from __future__ import annotations

import sys
import time

from tqdm import tqdm


class ProgressBar:
    def __init__(self, total_steps: int, n_particles: int, dt: float):
        self.n = n_particles
        self.t0 = time.perf_counter()
        self.done = 0
        self.bar = tqdm(total=total_steps, unit="step", file=sys.stderr, dynamic_ncols=True,
                        disable=None, mininterval=0.5)

    def update(self, steps: int, sim_time: float):
        self.done += steps
        rate = self.n * self.done / max(time.perf_counter() - self.t0, 1e-9)
        self.bar.set_postfix_str(f"t={sim_time:.4g} s, {rate:.3g} particle-steps/s", refresh=False)
        self.bar.update(steps)

    def close(self):
        self.bar.close()
