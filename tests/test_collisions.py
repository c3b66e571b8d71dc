"""Restitution and contact time against the analytic linear spring-dashpot result (unclamped law)."""
import math

import numpy as np
import pytest

from pydem import Simulation
from pydem.physics import clamped_restitution, contact_time, beta_from_restitution
from conftest import two_body_scene, wall_scene


def _collide(scene, axis, track):
    """Run until the contact has ended; return (post-collision velocities, contact time measured)."""
    sim = Simulation(scene)
    in_contact = 0
    seen = False
    for _ in range(200000):
        sim.run(steps=1)
        c = sim.contacts()
        n = len(c["i"]) + len(c["wall"])
        in_contact += n > 0
        seen |= n > 0
        if seen and n == 0:
            break
    return sim.state()["velocity"][:, axis], in_contact * sim.dt, sim.dt


@pytest.mark.parametrize("e", [0.3, 0.5, 0.8, 1.0])
def test_wall_restitution_and_contact_time(e):
    scene = wall_scene(e=e, dt_factor=400)
    v, tc_meas, dt = _collide(scene, 2, None)
    m = scene.particles.radius[0] ** 3 * 4 / 3 * math.pi * 2500
    gamma = 2 * beta_from_restitution(e) * math.sqrt(m * 1000.0)
    tc = contact_time(1000.0, gamma, m)
    assert v[0] / 1.0 == pytest.approx(e, rel=2e-4)
    assert abs(tc_meas - tc) <= 1.5 * dt


@pytest.mark.parametrize("e,r2", [(0.3, 5e-4), (0.5, 5e-4), (0.8, 3e-4), (1.0, 4e-4)])
def test_pair_restitution_and_contact_time(e, r2):
    scene = two_body_scene(e=e, r2=r2, dt_factor=400)
    v, tc_meas, dt = _collide(scene, 0, None)
    m1, m2 = (np.array([5e-4, r2]) ** 3 * 4 / 3 * math.pi * 2500)
    m_eff = m1 * m2 / (m1 + m2)
    tc = contact_time(1000.0, 2 * beta_from_restitution(e) * math.sqrt(m_eff * 1000.0), m_eff)
    e_meas = (v[1] - v[0]) / 2.0
    assert e_meas == pytest.approx(e, rel=2e-4)
    assert abs(tc_meas - tc) <= 1.5 * dt
    # momentum is exchanged, not created
    assert m1 * v[0] + m2 * v[1] == pytest.approx(m1 * 1.0 - m2 * 1.0, abs=1e-12)


def test_clamped_restitution_formula():
    """F_n >= 0: e = 0.5 becomes 0.550 (Schwager & Poeschel 2007)."""
    assert clamped_restitution(0.5) == pytest.approx(0.550, abs=5e-4)
    scene = wall_scene(e=0.5, dt_factor=400, clamp_normal=True)
    v, _, _ = _collide(scene, 2, None)
    assert v[0] == pytest.approx(clamped_restitution(0.5), rel=2e-3)


def test_extrapolated_velocity_is_second_order():
    """Restitution error falls ~16x when dt falls 4x (the default velocity estimate)."""
    errs = []
    for fac in (25, 100):
        v, _, _ = _collide(wall_scene(e=0.5, dt_factor=fac), 2, None)
        errs.append(abs(v[0] - 0.5))
    assert errs[0] / errs[1] > 8


def test_restitution_is_second_order_when_tc_over_dt_is_not_whole():
    """The dashpot jumps by gamma v at delta = 0; sampled once a step as it is, that leaves an impulse
    error that depends on where in the step the contact begins and ends (1.2% at t_c/50.37 for e = 0.5,
    first order). A contact's first sample and the step after its end take their shares of the step
    window (contact_law.first_sample, ended_sample). Against the analytic e (equal spheres, e = 0.5, 6 start phases): below
    1e-3 at t_c/50.37 and more than 10 times less at 4 times the steps (second order)."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).parent.parent / "pydem" / "bench" / "probes"))
    from restitution_phase import restitution
    err = {div: np.mean(np.abs([restitution(0.5, div, g, "extrapolated2") for g in np.linspace(2e-5, 2.6e-5, 6)]))
           for div in (50.37, 200.37, 800.37)}
    assert err[50.37] < 1e-3
    assert err[200.37] / err[800.37] > 10
