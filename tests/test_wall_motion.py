"""Walls that move: a piston, a shutter taken away, a rotating drum, restarts and the wall's torque."""
import math
import warnings

import numpy as np
import pytest

from gpu_util import gpu  # noqa: F401  (fixture)
from pydem import Domain, Material, Options, Particles, Scene, Simulation, Wall
from pydem.config import WallMotion
from pydem.contact_forces import contact_data
from pydem.errors import ConfigError
from pydem.physics import beta_from_restitution, contact_time
from pydem.restart import simulation_from_checkpoint, write_checkpoint

R, K, RHO = 5e-4, 1000.0, 2500.0
M = RHO * 4.0 / 3.0 * math.pi * R ** 3
TC = contact_time(K, 2 * beta_from_restitution(0.5) * math.sqrt(M * K), M)


def _sim(scene, backend="numpy"):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Simulation(scene, backend=backend)


def piston_scene(e=0.5, speed=0.5, count=20, friction=True):
    """Spheres at rest above a plane that rises at `speed`; each first touched at its own phase of a
    step, and from farther than the neighbour skin (the lists must follow the wall)."""
    dt = TC / 50
    phase = (np.arange(count) + 0.5) / count
    gap = 3 * 0.1 * 2 * R + phase * speed * dt                 # three skins, then the phase
    pos = np.column_stack([np.arange(count) * 4 * R, np.zeros(count), R + gap])
    mat = Material(density=RHO, k=K, restitution=e, kt=2 / 7 * K if friction else 0.0, mu=0.5 if friction else 0.0)
    wall = Wall((0, 0, 0), (0, 0, 1), motion=(WallMotion(0.0, (0.0, 0.0, speed)),))
    return Scene(Particles(position=pos, radius=R), materials=[mat], walls=[wall],
                 domain=Domain((-2 * R, -2 * R, 0.0), (count * 4 * R, 2 * R, 0.05)), dt=dt,
                 options=Options(precision="float64"))


@pytest.mark.parametrize("backend", ["numpy", pytest.param("cuda", marks=pytest.mark.gpu)])
def test_piston_throws_resting_spheres_at_one_plus_e_times_its_speed(backend, request):
    """In the wall's frame each sphere meets a fixed plane at the piston's speed U and leaves at e U:
    in the lab it leaves at (1 + e) U, within the law's 0.1% at every phase."""
    if backend == "cuda":
        request.getfixturevalue("gpu")
    e, speed = 0.5, 0.5
    sim = _sim(piston_scene(e, speed), backend)
    sim.run(steps=int(3 * 0.1 * 2 * R / (speed * sim.dt)) + 400)
    vz = sim.state()["velocity"][:, 2]
    assert np.abs(vz / ((1 + e) * speed) - 1).max() <= 1e-3, vz


def test_a_wall_segment_that_stops_leaves_the_wall_where_it_stopped():
    """Piecewise-constant motion: the displacement is the exact integral of the velocity."""
    wall = Wall((0, 0, 0), (0, 0, 1), motion=(WallMotion(0.1, (0.0, 0.0, 0.2)), WallMotion(0.3, (0.0, 0.0, -0.1)),
                                              WallMotion(0.5, (0.0, 0.0, 0.0), angular_velocity=2.0)))
    from pydem.walls import WallSet
    ws = WallSet.from_walls([wall])
    for t, z in [(0.05, 0.0), (0.2, 0.02), (0.3, 0.04), (0.4, 0.03), (0.5, 0.02), (2.0, 0.02)]:
        assert ws.offset(t)[0, 2] == pytest.approx(z, abs=1e-15)
    v, spin = ws.velocity(0.35)
    assert v[0, 2] == -0.1 and spin[0] == 0.0
    assert ws.velocity(0.6)[1][0] == 2.0
    assert ws.travel(0.0, 0.6) == pytest.approx(0.06, abs=1e-15)


@pytest.mark.parametrize("backend", ["numpy", pytest.param("cuda", marks=pytest.mark.gpu)])
def test_a_shutter_taken_away_lets_the_sphere_fall_freely(backend, request):
    """A sphere resting on a plate that is removed at t_open falls as in free flight from then on."""
    if backend == "cuda":
        request.getfixturevalue("gpu")
    g = 9.81
    dt = TC / 50
    z_rest = R - M * g / K
    floor = Wall((0, 0, 0), (0, 0, 1))
    shutter = Wall((0, 0, 0.01), (0, 0, 1), until=2000 * dt)
    mat = Material(density=RHO, k=K, restitution=0.5)
    scene = Scene(Particles(position=[[0.0, 0.0, 0.01 + z_rest]], radius=R), materials=[mat], walls=[floor, shutter],
                  domain=Domain((-0.01, -0.01, 0.0), (0.01, 0.01, 0.02)), gravity=(0, 0, -g), dt=dt,
                  options=Options(precision="float64"))
    sim = _sim(scene, backend)
    sim.run(steps=2000)
    z0 = sim.state()["position"][0, 2]
    assert z0 == pytest.approx(0.01 + z_rest, rel=1e-6)              # still resting at t_open
    sim.run(steps=1000)
    fall = 1000 * dt
    assert sim.state()["position"][0, 2] == pytest.approx(z0 - 0.5 * g * fall ** 2, abs=2 * g * dt * fall)


def drum_scene(omega=10.0, mu=0.5, rd=0.01):
    """One sphere at rest at the bottom of a horizontal drum (axis y) that spins at omega."""
    g = 9.81
    z = -(rd - R + M * g / K)
    wall = Wall((0, 0, 0), None, shape="cylinder", axis=(0, 1, 0), radius=rd,
                motion=(WallMotion(0.0, (0, 0, 0), angular_velocity=omega),))
    mat = Material(density=RHO, k=K, restitution=0.5, kt=2 / 7 * K, mu=mu)
    return Scene(Particles(position=[[0.0, 0.0, z]], radius=R), materials=[mat], walls=[wall],
                 domain=Domain((-1.2 * rd, -2 * R, -1.2 * rd), (1.2 * rd, 2 * R, 1.2 * rd)), gravity=(0, 0, -g),
                 dt=TC / 25, options=Options(precision="float64", rotation=True))


def rigid_drum_climb(omega, mu, rd, g=9.81):
    """The largest angle the sphere climbs, from the rigid-body equations (RK4, fine step): slipping
    under Coulomb friction mu N until the contact point moves with the wall, then rolling without slip,
    u' = -5/7 g sin(phi) (a solid sphere rolling inside the cylinder)."""
    L, U = rd - R, omega * rd
    phi, u, w = 0.0, 0.0, 0.0            # angle from the bottom, centre speed along the wall, spin
    h = 1e-6

    def slip_rates(s):
        phi_, u_, w_ = s
        normal = g * math.cos(phi_) + u_ * u_ / L
        return np.array([u_ / L, mu * normal - g * math.sin(phi_), mu * normal * R / (0.4 * R * R)])
    s = np.array([phi, u, w])
    while (U - (s[1] + R * s[2])) > 0:           # slip: the contact point is slower than the wall
        k1 = slip_rates(s)
        k2 = slip_rates(s + h / 2 * k1)
        k3 = slip_rates(s + h / 2 * k2)
        k4 = slip_rates(s + h * k3)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    phi, u = s[0], s[1]
    # rolling: energy of the reduced pendulum (g' = 5/7 g) gives the top of the climb
    return math.acos(math.cos(phi) - 0.7 * u * u / (g * L))


@pytest.mark.parametrize("backend", ["numpy", pytest.param("cuda", marks=pytest.mark.gpu)])
def test_a_drum_carries_a_sphere_up_by_friction_and_it_rolls_without_slip(backend, request):
    if backend == "cuda":
        request.getfixturevalue("gpu")
    omega, mu, rd = 10.0, 0.5, 0.01
    sim = _sim(drum_scene(omega, mu, rd), backend)
    steps = int(0.08 / sim.dt)
    best, slips = 0.0, []
    for _ in range(steps // 200):
        sim.run(steps=200)
        st = sim.state()
        x, w = st["position"][0], st["angular_velocity"][0]
        phi = math.atan2(-x[0], -x[2])             # the wall's bottom moves toward -x
        best = max(best, phi)
        if sim.time > 0.02:          # past the slip phase: the contact point moves with the wall
            n = x / np.linalg.norm(x)                        # from the axis: toward the wall
            vc = st["velocity"][0] + np.cross(w, R * n)
            wall_v = omega * np.cross([0, 1, 0], rd * n)
            slips.append(np.linalg.norm(vc - wall_v) / (omega * rd))
    want = rigid_drum_climb(omega, mu, rd)
    assert best == pytest.approx(want, rel=0.02), (best, want)
    assert max(slips) < 0.01, max(slips)


@pytest.mark.parametrize("backend", ["numpy", pytest.param("cuda", marks=pytest.mark.gpu)])
def test_restart_with_moving_walls_continues_bit_for_bit(backend, request, tmp_path):
    if backend == "cuda":
        request.getfixturevalue("gpu")
    scene = piston_scene(count=12)
    a = _sim(scene, backend)
    a.run(steps=300)
    write_checkpoint(tmp_path / "ck.h5", a, fsync=False)
    a.run(steps=400)
    b, _ = simulation_from_checkpoint(tmp_path / "ck.h5")
    b.run(steps=400)
    sa, sb = a.state(), b.state()
    for key in ("position", "velocity", "angular_velocity"):
        assert np.array_equal(sa[key], sb[key]), key


def test_torque_on_a_wall_is_about_its_point():
    """A sphere resting on a plane at x = a presses it with m g at (a, 0, 0): torque (0, a m g, 0)."""
    g, a = 9.81, 0.004
    mat = Material(density=RHO, k=K, restitution=0.5)
    scene = Scene(Particles(position=[[a, 0.0, R - M * g / K]], radius=R), materials=[mat],
                  walls=[Wall((0, 0, 0), (0, 0, 1))], domain=Domain((-0.01, -0.01, 0.0), (0.01, 0.01, 0.01)),
                  gravity=(0, 0, -g), options=Options(precision="float64"))
    sim = _sim(scene)
    sim.run(steps=5000)
    c = contact_data(sim)
    np.testing.assert_allclose(c["wall_force"][0], [0, 0, -M * g], rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(c["wall_torque"][0], [0, a * M * g, 0], rtol=1e-6, atol=1e-15)


def test_a_wall_faster_than_half_the_skin_a_step_is_refused():
    scene = piston_scene()
    fast = Wall((0, 0, 0), (0, 0, 1), motion=(WallMotion(0.0, (0.0, 0.0, 1e3)),))
    with pytest.raises(ConfigError, match=r"walls\[0\]\.motion\[0\]\.velocity.*half the neighbour skin"):
        Scene(scene.particles, materials=scene.materials, walls=[fast], domain=scene.domain, dt=scene.dt)
