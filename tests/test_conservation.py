"""Momentum in a periodic box without gravity, energy with e = 1 and no friction."""
import numpy as np

from pydem import Domain, Material, Particles, Scene, Simulation
from pydem.generators import random_fill


def gas(n, e, mu, seed=0, L=0.01, speed=0.5, dt_factor=50, precision="float64"):
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.3e-3, 0.5e-3, n)
    x = random_fill(np.zeros(3), np.full(3, L), r, rng)
    v = rng.normal(0, speed, (n, 3))
    w = rng.normal(0, 100.0, (n, 3)) if mu else None
    mat = Material(k=1000.0, restitution=e, kt=(2 / 7 * 1000.0) if mu else 0.0, mu=mu)
    return Scene(particles=Particles(position=x, radius=r, velocity=v, angular_velocity=w), materials=[mat],
                 domain=Domain((0, 0, 0), (L, L, L), (True, True, True)), dt_factor=dt_factor)


def total_momentum(sim):
    b = sim.backend                     # half-step velocities: sum m v changes only by sum F = 0
    return (b.m[:, None] * b.v).sum(0), (b.m[:, None] * np.abs(b.v)).sum(0)


def test_momentum_conserved_with_friction():
    sim = Simulation(gas(250, e=0.5, mu=0.5))
    p0, scale = total_momentum(sim)
    ke0 = sim.kinetic_energy()
    sim.run(steps=3000)
    p1, _ = total_momentum(sim)
    assert sim.backend.n_rebuilds > 1
    assert np.all(np.abs(p1 - p0) < 1e-13 * scale.max())
    assert sim.kinetic_energy() < 0.9 * ke0            # collisions happened (and dissipated)


def energy(sim, k=1000.0):
    s = sim.state()
    ke = 0.5 * np.sum(s["mass"] * np.einsum("ij,ij->i", s["velocity"], s["velocity"]))
    c = sim.contacts()
    return ke + 0.5 * k * np.sum(c["overlap"] ** 2)


def test_elastic_gas_energy_bounded_no_drift():
    sim = Simulation(gas(200, e=1.0, mu=0.0, speed=0.5))
    e0 = energy(sim)
    series = []
    for _ in range(100):
        sim.run(steps=200)
        series.append(energy(sim))
    series = np.array(series) / e0
    assert np.max(np.abs(series - 1)) < 2e-3            # bounded oscillation
    drift = series[-20:].mean() - series[:20].mean()
    assert abs(drift) < 2e-4                            # no drift over 20,000 steps
