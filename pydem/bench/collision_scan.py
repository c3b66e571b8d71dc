"""Many isolated collisions in one run, read off their overlap histories: how the work-precision study
and the phase-scan tests measure restitution, contact time and the largest overlap of each.

    h = overlap_history(sim, overlap, limit)     # (samples, collisions), one sample a step
    restitution, contact_time, peak = read_collisions(h, sim.dt)
"""
from __future__ import annotations

import numpy as np

from ..errors import InstabilityError


def overlap_history(sim, overlap, limit: int) -> np.ndarray:
    """Step `sim` one step at a time until every collision has touched and been apart for three samples;
    overlap(sim) gives each collision's overlap now. More than `limit` samples stops with an error."""
    hist = [overlap(sim)]
    while True:
        sim.run(steps=1)
        hist.append(overlap(sim))
        h = np.array(hist, dtype=np.float64)
        if ((h > 0).any(axis=0) & (h[-3:] < 0).all(axis=0)).all():
            return h
        if len(hist) > limit:
            raise InstabilityError(sim.step, [0], f"a collision did not end within {limit} steps")


def read_collisions(h: np.ndarray, dt: float) -> tuple:
    """(restitution, contact time, largest overlap) of each column of `h`: the contact time from the free
    flights before and after (exact lines through the two samples outside the contact), the largest
    overlap from a parabola through the three samples around the largest."""
    t = np.arange(len(h)) * dt
    cols = np.arange(h.shape[1])
    first = np.argmax(h > 0, axis=0)                           # first sample in contact
    last = len(h) - 1 - np.argmax((h > 0)[::-1], axis=0)       # last sample in contact
    v_in = (h[first - 1, cols] - h[first - 2, cols]) / dt
    t_start = t[first - 1] - h[first - 1, cols] / v_in
    v_out = (h[last + 2, cols] - h[last + 1, cols]) / dt
    t_end = t[last + 1] - h[last + 1, cols] / v_out
    k = np.argmax(h, axis=0)
    y0, y1, y2 = h[k - 1, cols], h[k, cols], h[k + 1, cols]
    return -v_out / v_in, t_end - t_start, y1 + (y2 - y0) ** 2 / (8 * (2 * y1 - y0 - y2))
