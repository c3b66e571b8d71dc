"""The built-in drum's dynamic angle of repose at a given rotation speed (NumPy backend).

    PYTHONPATH=. python pydem/bench/probes/drum_angle.py OMEGA [DURATION]

Runs `drum` with the wall spinning at OMEGA rad/s and, from half the duration on, every 0.05 s fits a
line to the free surface (the highest bead in each of 12 bins across the central 70% of the drum) and
prints the angle's mean and spread; the angle is that of the surface against the horizontal.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import warnings

import numpy as np

from pydem import Simulation
from pydem.config import WallMotion
from pydem.scene_file import load_builtin


def surface_angle(x: np.ndarray, z: np.ndarray, radius: float, bins: int = 12) -> float:
    edges = np.linspace(-0.7 * radius, 0.7 * radius, bins + 1)
    mid, top = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (x >= a) & (x < b)
        if np.any(sel):
            mid.append(0.5 * (a + b))
            top.append(z[sel].max())
    slope = np.polyfit(mid, top, 1)[0]
    return math.degrees(math.atan(abs(slope)))


def main(omega: float, duration: float = 2.0) -> tuple[float, float]:
    scene, _ = load_builtin("drum")
    wall = dataclasses.replace(scene.walls[0], motion=(WallMotion(0.0, (0.0, 0.0, 0.0), omega),))
    scene = dataclasses.replace(scene, walls=(wall,))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulation(scene)
    sim.run(until=0.5 * duration)
    angles = []
    while sim.time < duration - 1e-9:
        sim.run(until=min(duration, sim.time + 0.05))
        st = sim.state()
        angles.append(surface_angle(st["position"][:, 0], st["position"][:, 2], wall.radius))
    mean, spread = float(np.mean(angles)), float(np.std(angles))
    print(f"drum at {omega} rad/s (Froude {omega ** 2 * wall.radius / 9.81:.3g}): dynamic angle {mean:.1f} deg "
          f"+- {spread:.1f} over {len(angles)} surfaces from t = {0.5 * duration} to {duration} s")
    return mean, spread


if __name__ == "__main__":
    main(float(sys.argv[1]), float(sys.argv[2]) if len(sys.argv) > 2 else 2.0)
