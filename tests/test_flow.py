"""Inlets and outlets in a run: counts against the rate, the id ledger, the log in the output, restarts."""
import math
import warnings

import numpy as np
import pytest

from gpu_util import gpu  # noqa: F401  (fixture)
from pydem import Domain, Material, Options, Particles, Scene, Simulation, Wall
from pydem.errors import ConfigError
from pydem.inlets import Inlet
from pydem.io.h5md import read_snapshot
from pydem.io.writer import RunWriter
from pydem.outlets import Outlet
from pydem.restart import simulation_from_checkpoint, write_checkpoint

R = 1e-3
MAT = Material(density=2500.0, k=200.0, restitution=0.5)


def rain(rate=2000.0, particles=True, every=20, **opt):
    """Spheres inserted near the top of a tall box fall freely through an outlet at the bottom; with
    `particles`, a few start resting on a shelf that nothing else touches."""
    inlet = Inlet(region="box", lo=(-0.015, -0.015, 0.18), hi=(0.015, 0.015, 0.19), particles_per_s=rate,
                  radius_range=(0.9 * R, 1.1 * R), velocity=(0.0, 0.0, -4.0), seed=3)
    outlet = Outlet(region="half_space", point=(0.0, 0.0, 0.05), normal=(0.0, 0.0, 1.0))
    pos = np.array([[0.03, 0.03, 0.1 + R], [0.033, 0.03, 0.1 + R]]) if particles else np.zeros((0, 3))
    walls = [Wall((0.0, 0.0, 0.1), (0, 0, 1), hole_radius=0.025)]          # the shelf, a hole for the rain
    return Scene(Particles(position=pos, radius=R), materials=[MAT], walls=walls,
                 domain=Domain((-0.04, -0.04, 0.0), (0.04, 0.04, 0.2)), gravity=(0, 0, -9.81),
                 inlets=[inlet], outlets=[outlet], options=Options(precision="float64", flow_every=every, **opt))


def _sim(scene, backend="numpy", **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Simulation(scene, backend=backend, **kw)


def test_an_inlet_keeps_its_rate_and_ids_are_a_ledger():
    """Uncrowded, the count follows floor(rate t) at every event; the id set changes only by the logged
    insertions and removals; inserted ids are new and consecutive."""
    scene = rain()
    sim = _sim(scene)
    start = set(scene.particles.id.tolist())
    for _ in range(60):
        sim.run(steps=5 * sim.flow.every)
        fl = sim.flow
        t_end = sim.step * sim.dt             # the event at this step counts the target at its end
        assert len(fl.inserted["id"]) == math.floor(2000.0 * (t_end + sim.dt) + 1e-9)
        ids = set(sim.state()["id"].tolist())
        assert ids == (start | set(fl.inserted["id"].tolist())) - set(fl.removed.id.tolist())
    assert np.array_equal(fl.inserted["id"], np.arange(2, 2 + len(fl.inserted["id"])))
    assert len(fl.removed) > 0                      # the first ones have fallen through the outlet
    assert np.all(np.isin(fl.removed.id, fl.inserted["id"]))     # (the shelf's two stay)


def test_removals_are_logged_with_step_mass_and_velocity_in_every_snapshot(tmp_path):
    scene = rain()
    sim = _sim(scene)
    writer = RunWriter(tmp_path, background=False, fsync=False)
    sim.run(steps=5000, observers=[(1000, writer.snapshot)])
    writer.close()
    snap = read_snapshot(sorted(tmp_path.glob("snap*.h5"))[-1])
    removed = snap["flow"]["removed"]
    assert len(removed["id"]) == len(sim.flow.removed) > 0
    g, v0 = 9.81, 4.0                 # free fall from the inlet: below z = 0.05 at least this fast
    speed = -removed["velocity"][:, 2]
    assert np.all(speed >= math.sqrt(v0 ** 2 + 2 * g * (0.18 - 0.05)) * 0.98)
    assert np.all(removed["mass"] > 0) and np.all(np.diff(removed["step"]) >= 0)
    mass = MAT.density * 4 / 3 * math.pi * (0.9 * R) ** 3
    assert removed["mass"].min() >= mass * (1 - 1e-12)


@pytest.mark.parametrize("backend", ["numpy", pytest.param("cuda", marks=pytest.mark.gpu)])
def test_restart_with_inlets_and_outlets_continues_bit_for_bit(backend, request, tmp_path):
    if backend == "cuda":
        request.getfixturevalue("gpu")
    a = _sim(rain(), backend)
    a.run(steps=1290)
    write_checkpoint(tmp_path / "ck.h5", a, fsync=False)
    a.run(steps=700)
    b, _ = simulation_from_checkpoint(tmp_path / "ck.h5")
    b.run(steps=700)
    sa, sb = a.state(), b.state()
    for key in ("id", "position", "velocity"):
        assert np.array_equal(sa[key], sb[key]), key
    assert np.array_equal(a.flow.inserted["id"], b.flow.inserted["id"])
    assert np.array_equal(a.flow.removed.id, b.flow.removed.id)


@pytest.mark.gpu
def test_the_cuda_backend_inserts_what_the_numpy_one_does(gpu):
    """The draws depend on the seed and the step alone: uncrowded, both backends insert the same ids at
    the same places."""
    a, b = _sim(rain(), "numpy"), _sim(rain(), "cuda")
    a.run(steps=600)
    b.run(steps=600)
    assert np.array_equal(a.flow.inserted["id"], b.flow.inserted["id"])
    sa, sb = a.state(), b.state()
    assert np.array_equal(sa["id"], sb["id"])
    np.testing.assert_allclose(sa["position"], sb["position"], rtol=0, atol=1e-12)


def test_a_run_may_start_empty_and_fill_from_its_inlet():
    sim = _sim(rain(particles=False))
    sim.run(steps=400)
    assert sim.n == len(sim.flow.inserted["id"]) - len(sim.flow.removed) > 0


def test_an_inlet_inside_a_wall_is_refused():
    base = rain()
    inside = Inlet(region="box", lo=(-0.01, -0.01, 0.095), hi=(0.01, 0.01, 0.105), particles_per_s=10.0,
                   radius=R)
    wall = Wall((0.0, 0.0, 0.1), (0, 0, 1))
    with pytest.raises(ConfigError, match=r"inlets\[0\].*inside wall 0"):
        Scene(base.particles, materials=[MAT], walls=[wall], domain=base.domain, inlets=[inside])


def test_decomposed_runs_refuse_inlets_for_now():
    from pydem.decomposition.driver import MultiDomainSimulation
    with pytest.raises(ConfigError, match="inlets"):
        MultiDomainSimulation(rain(), n_domains=2)
