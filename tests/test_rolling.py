"""A sphere sliding on a floor goes over to rolling at t = 2 u0 / (7 mu g) with u = 5 u0 / 7."""
import math

import numpy as np
import pytest

from pydem import Material, Simulation
from conftest import wall_scene


@pytest.mark.parametrize("mu,u0", [(0.3, 0.1), (0.5, 0.2)])
def test_slide_to_roll(mu, u0):
    g, r, k = 9.81, 5e-4, 1000.0
    m = 2500 * 4 / 3 * math.pi * r ** 3
    z0 = r - m * g / k                                   # resting overlap
    mat = Material(k=k, restitution=0.3, kt=2 / 7 * k, mu=mu)
    scene = wall_scene(material=mat, z=z0, velocity=[u0, 0.0, 0.0], gravity=(0, 0, -g), dt_factor=100)
    sim = Simulation(scene)
    t_roll = 2 * u0 / (7 * mu * g)
    ts, slip = [], []
    while sim.time < 2 * t_roll:
        sim.run(steps=20)
        s = sim.state()
        ts.append(sim.time)
        slip.append(s["velocity"][0, 0] - r * s["angular_velocity"][0, 1])
    slip = np.array(slip)
    t_meas = ts[int(np.argmax(slip < 1e-3 * u0))]
    assert t_meas == pytest.approx(t_roll, rel=0.02)
    s = sim.state()
    assert s["velocity"][0, 0] == pytest.approx(5 * u0 / 7, rel=0.01)
    assert r * s["angular_velocity"][0, 1] == pytest.approx(5 * u0 / 7, rel=0.01)
