"""The built-in pour's heap angle (NumPy backend).

    PYTHONPATH=. python pydem/bench/probes/heap_angle.py [MU] [DURATION]

Runs `pour` (the beads' friction set to MU, default the scene's 0.5) for DURATION seconds, then fits a
line to the heap's surface (the highest bead in each of 10 rings between 15% and 75% of the table's
radius, below the falling stream) and prints its angle against the horizontal.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import warnings

import numpy as np

from pydem import Simulation
from pydem.scene_file import load_builtin


def heap_angle(x: np.ndarray, table_radius: float, rings: int = 10) -> float:
    rho = np.hypot(x[:, 0], x[:, 1])
    on = x[:, 2] > 0                                    # on the table
    edges = np.linspace(0.15 * table_radius, 0.75 * table_radius, rings + 1)
    mid, top = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = on & (rho >= a) & (rho < b)
        if np.any(sel):
            mid.append(0.5 * (a + b))
            top.append(x[sel, 2].max())
    return math.degrees(math.atan(-np.polyfit(mid, top, 1)[0]))


def main(mu: float | None = None, duration: float = 1.5) -> float:
    scene, _ = load_builtin("pour")
    if mu is not None:
        scene = dataclasses.replace(scene, materials=tuple(dataclasses.replace(m, mu=mu) for m in scene.materials))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulation(scene)
    sim.run(until=duration)
    st = sim.state()
    angle = heap_angle(st["position"], scene.walls[0].radius)
    print(f"pour, mu = {scene.materials[0].mu}: {sim.n} beads at t = {duration} s, heap angle {angle:.1f} deg "
          f"({len(sim.flow.removed)} fell off the table)")
    return angle


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else None, float(sys.argv[2]) if len(sys.argv) > 2 else 1.5)
