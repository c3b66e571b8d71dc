"""The Python API: build in code, run steps or to a time, read back arrays ordered by id; determinism."""
import numpy as np
import pytest

import pydem
from pydem import Domain, Material, Particles, Scene, Simulation, Wall
from pydem.scene_file import load_builtin


def small_pile(seed=0, n=120):
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.4e-3, 0.6e-3, n)
    from pydem.generators import random_fill
    x = random_fill(np.zeros(3), np.array([0.01, 0.01, 0.02]), r, rng)
    ids = (rng.permutation(n) * 7919 + 2 ** 40).astype(np.int64)     # large, unordered int64 ids
    return Scene(particles=Particles(position=x, radius=r, id=ids, velocity=rng.normal(0, 0.1, (n, 3))),
                 materials=[Material(k=1000.0, restitution=0.6, kt=285.0, mu=0.4)],
                 walls=[Wall((0, 0, 0), (0, 0, 1)), Wall((0, 0, 0), (1, 0, 0)), Wall((0.01, 0, 0), (-1, 0, 0))],
                 domain=Domain((0, 0, 0), (0.01, 0.01, 0.03), (False, True, False)), gravity=(0, 0, -9.81))


def test_state_ordered_by_id_with_step_and_time():
    scene = small_pile()
    sim = Simulation(scene)
    sim.run(steps=100)
    sim.run(until=sim.time + 50 * sim.dt)
    s = sim.state()
    assert s["step"] == 150 and s["time"] == pytest.approx(150 * sim.dt)
    assert s["id"].dtype == np.int64 and np.all(np.diff(s["id"]) > 0)
    assert np.array_equal(np.sort(scene.particles.id), s["id"])
    # radius follows its particle through the re-sorts
    want = dict(zip(scene.particles.id.tolist(), scene.particles.radius.tolist()))
    assert all(want[i] == r for i, r in zip(s["id"].tolist(), s["radius"].tolist()))
    c = sim.contacts()
    assert np.all(c["i"] < c["j"]) and np.all(c["overlap"] > 0)
    assert set(c) >= {"i", "j", "overlap", "xi", "wall_particle", "wall", "wall_overlap", "wall_xi"}


def test_bit_deterministic():
    a, b = Simulation(small_pile()), Simulation(small_pile())
    a.run(steps=400)
    b.run(steps=400)
    sa, sb = a.state(), b.state()
    for k in ("position", "velocity", "angular_velocity"):
        assert np.array_equal(sa[k], sb[k])


def test_free_fall_is_exact_for_leapfrog():
    """Constant acceleration: leapfrog (started with v(-dt/2) = v0 - dt/2 g) integrates it exactly."""
    p = Particles(position=[[0.0, 0.0, 0.04]], radius=5e-4, velocity=[[0.2, 0.0, 0.5]])
    scene = Scene(particles=p, domain=Domain((-0.05, -0.05, 0.0), (0.05, 0.05, 0.05)), gravity=(0, 0, -9.81),
                  dt=1e-5)
    sim = Simulation(scene)
    sim.run(steps=2000)
    t = sim.time
    s = sim.state()
    assert s["position"][0, 2] == pytest.approx(0.04 + 0.5 * t - 0.5 * 9.81 * t * t, rel=1e-12)
    assert s["position"][0, 0] == pytest.approx(0.2 * t, rel=1e-12)
    assert s["velocity"][0, 2] == pytest.approx(0.5 - 9.81 * t, rel=1e-12)


def test_dt_cannot_be_derived_without_contacts():
    p = Particles(position=[[0.0, 0.0, 0.04]], radius=5e-4)
    with pytest.raises(pydem.ConfigError, match="time.dt"):
        Scene(particles=p, domain=Domain((-0.05, -0.05, 0.0), (0.05, 0.05, 0.05)))


def test_builtin_scenes_load_and_step():
    for name in ("settle", "collision", "bounce", "silo", "hopper", "drum", "pour"):
        scene, spec = load_builtin(name)
        sim = Simulation(scene)
        sim.run(steps=120)                  # (past two inlet / outlet events)
        assert np.all(np.isfinite(sim.state()["position"])), name
        assert name != "pour" or sim.n > 0


def test_leaving_the_domain_stops_with_ids():
    p = Particles(position=[[0.0, 0.0, 0.001], [0.003, 0.0, 0.01]], radius=5e-4, velocity=[[0, 0, -3.0], [0, 0, 0]],
                  id=[11, 22])
    scene = Scene(particles=p, domain=Domain((-0.01, -0.01, 0.0), (0.01, 0.01, 0.02)))
    sim = Simulation(scene)
    with pytest.raises(pydem.InstabilityError) as err:
        sim.run(steps=5000)
    assert err.value.ids == [11] and "left the domain on axis z" in str(err.value)
