"""Numerical stability under stress (issue 4): every test runs on the NumPy backend (CI) and, marked
`gpu`, on the CUDA backend on a GPU machine (the `backend` fixture).

Every test asserts a number against an independent value (analytic, brute force, a conservation law).
Tests marked slow have a reduced CI variant with the same assertions over fewer steps.
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from pydem.config import Domain, Material, Options, Particles, Scene, Wall
from pydem.errors import ConfigError, InstabilityError
from pydem.physics import beta_from_restitution, contact_time
from pydem.simulation import Simulation
from gpu_util import require_gpu

R = 5e-4
RHO = 2500.0
K = 1000.0
M = RHO * 4.0 / 3.0 * math.pi * R ** 3
G = 9.81


@pytest.fixture(params=["numpy", pytest.param("cuda", marks=pytest.mark.gpu)])
def backend(request):
    if request.param == "cuda":
        require_gpu()
    return request.param


def _quiet():
    warnings.simplefilter("ignore")


def _sc(n, spacing, lo=0.0):
    i = (np.arange(n) + 0.5) * spacing + lo
    z, y, x = np.meshgrid(i, i, i, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), z.ravel()], 1)


# ---- time step past the stability limit -----------------------------------------------------------
def _lattice_scene(dt=None, allow=False, e=1.0):
    a = 0.998 * 2 * R                         # every neighbour overlaps: the contact network stays closed
    n = 4                                     # even: the zone-boundary (alternating) mode fits the box
    pos = _sc(n, a)
    rng = np.random.default_rng(0)
    vel = rng.normal(0, 1e-3, pos.shape)
    return Scene(Particles(position=pos, radius=R, velocity=vel),
                 materials=(Material(density=RHO, k=K, restitution=e),),
                 domain=Domain((0, 0, 0), (n * a,) * 3, (True, True, True)), dt=dt, allow_large_dt=allow)


def test_guard_refuses_dt_past_tc_over_5():
    _quiet()
    tc = math.pi * math.sqrt((M / 2) / K)           # undamped pair contact (e = 1)
    Scene_ok = _lattice_scene(dt=tc / 5 * 0.999)
    assert Scene_ok.dt == pytest.approx(tc / 5 * 0.999)
    with pytest.raises(ConfigError) as exc:
        _lattice_scene(dt=tc / 5 * 1.001)
    assert "t_c/5" in str(exc.value) and f"{tc:.4g}" in str(exc.value)


@pytest.mark.parametrize("factor, stable", [(0.5, True), (0.9, True), (1.3, False), (2.0, False)])
def test_dt_sweep_past_limit_detects_blowup(factor, stable, backend):
    """dt = factor * 2/omega_max, leapfrog's limit for the lattice's top mode (undamped, e = 1).

    A periodic simple cubic lattice with central nearest-neighbour springs separates into 1-D chains
    along each axis, whose top (alternating) mode is 2 sqrt(k/m) = sqrt(2) omega0, omega0 = sqrt(k/m_eff).
    """
    _quiet()
    w0 = math.sqrt(K / (M / 2))
    w_max = math.sqrt(2.0) * w0
    dt = factor * 2.0 / w_max
    scene = _lattice_scene(dt=dt, allow=True)
    sim = Simulation(scene, backend=backend)

    def energy(s):
        st = s.state()
        return 0.5 * np.sum(st["mass"] * np.einsum("ij,ij->i", st["velocity"], st["velocity"])) + \
            0.5 * K * np.sum(s.contacts()["overlap"] ** 2)

    seen = []
    obs = [(1, lambda s: seen.append(energy(s)))]
    if stable:
        sim.run(steps=400, observers=obs)
        # e = 1: leapfrog keeps a shadow energy; the true energy stays within 1/(1 - (w_max dt/2)^2) of it
        assert max(seen) / seen[0] < 2.0 / (1.0 - factor ** 2)
    else:
        with pytest.raises(InstabilityError) as exc:
            sim.run(steps=2000, observers=obs)
        err = exc.value
        assert 0 < err.step < 2000 and len(err.ids) > 0
        # a blow-up shows as an overlap, a NaN, or (CUDA, whose neighbour list is built at re-sorts) a particle
        # outrunning its list between two checks
        assert "overlap" in err.reason or "non-finite" in err.reason or "half the skin" in err.reason
        assert np.all(np.isfinite(seen))          # every state an observer saw was finite ...
        if seen:                                  # ... and within a modest factor of the start
            assert max(seen) < 1e6 * seen[0]


# ---- elastic gas in a periodic box --------------------------------------------------------------------
def _gas(steps, backend):
    _quiet()
    L = 4.4e-3
    pos = _sc(3, L / 3)
    rng = np.random.default_rng(3)
    vel = rng.normal(0, 0.5, pos.shape)
    vel -= vel.mean(0)
    scene = Scene(Particles(position=pos, radius=R, velocity=vel), materials=(Material(density=RHO, k=K, restitution=1.0),),
                  domain=Domain((0, 0, 0), (L, L, L), (True, True, True)))
    sim = Simulation(scene, backend=backend)

    def energy():
        s = sim.state()
        ke = 0.5 * np.sum(s["mass"] * np.einsum("ij,ij->i", s["velocity"], s["velocity"]))
        pe = 0.5 * K * np.sum(sim.contacts()["overlap"] ** 2)
        return ke + pe, (s["mass"][:, None] * s["velocity"]).sum(0)

    sim.run(steps=1)
    e0, p0 = energy()
    es, ps = [], []
    every = 100
    for _ in range(steps // every):
        sim.run(steps=every)
        e, p = energy()
        es.append(e), ps.append(p)
    es = np.array(es) / e0 - 1
    p_scale = np.sum(M * np.linalg.norm(vel, axis=1))
    dp = np.max(np.abs(np.array(ps) - p0)) / p_scale
    q = max(1, len(es) // 10)
    drift = abs(np.mean(es[-q:]) - np.mean(es[:q]))
    return np.max(np.abs(es)), drift, dp, sim


def _check_gas(steps, backend):
    """The gas is chaotic: which contacts are open when the energy is sampled is chance, so the bounds
    come from an ensemble, 1e5 steps on NumPy with the start scaled by 1 + {0, 1e-12, -1e-12, 3e-12}
    and one run of the CUDA kernels on the CPU: oscillation 0.8e-3 to 2.4e-3 of E0; drift 0.6e-3 to
    1.3e-3 (the NumPy runs). The bounds are about twice the ensemble's largest; an energy-injecting or unstable
    integrator grows far past them, and momentum is held to round-off."""
    amp, drift, dp, sim = _gas(steps, backend)
    assert amp < 5e-3, f"energy oscillation {amp:.3g} of E0"        # bounded (leapfrog at t_c/50)
    assert drift < 3e-3, f"energy drift {drift:.3g} of E0 between first and last tenth"
    assert dp < 1e-13, f"momentum change {dp:.3g} of sum m|v|"        # round-off
    assert sim.n == 27


def test_elastic_gas_energy_and_momentum_ci(backend):
    _check_gas(20_000, backend)


@pytest.mark.slow
@pytest.mark.full                # the quick suite checks the same bounds over 20,000 steps (above)
def test_elastic_gas_energy_and_momentum_1e5_steps(backend):
    _check_gas(100_000, backend)


# ---- a pile at rest under gravity -------------------------------------------------------------------
def _column(steps, backend, n=5):
    _quiet()
    e = 0.5
    pos = np.array([[0.0, 0.0, R + 2 * R * j] for j in range(n)])
    scene = Scene(Particles(position=pos, radius=R), materials=(Material(density=RHO, k=K, restitution=e),),
                  walls=(Wall((0, 0, 0), (0, 0, 1)),), domain=Domain((-0.01, -0.01, 0), (0.01, 0.01, 0.02)),
                  gravity=(0, 0, -G))
    sim = Simulation(scene, backend=backend)
    kes = []
    chunk = steps // 20
    for _ in range(20):
        sim.run(steps=chunk)
        kes.append(sim.kinetic_energy())
    return sim, np.array(kes)


@pytest.mark.parametrize("steps", [40_000])
def test_column_at_rest_decays_and_matches_static_overlaps(steps, backend):
    n = 5
    sim, kes = _column(steps, backend, n)
    scale = n * M * G * (M * G / K)            # gravitational energy over one static overlap
    assert kes[-1] < 1e-10 * scale
    assert np.all(kes[-5:] <= kes[-6] * (1 + 1e-9) + 1e-30)     # stays down, no growing jitter
    c = sim.contacts()
    # static: the wall holds n m g, the contact above layer j holds (n - 1 - j) m g
    assert c["wall_overlap"][0] == pytest.approx(n * M * G / K, rel=1e-6)
    order = np.argsort(c["i"])
    expect = np.array([(n - 1 - j) * M * G / K for j in range(n - 1)])
    np.testing.assert_allclose(c["overlap"][order], expect, rtol=1e-6)


# ---- hard cases ------------------------------------------------------------------------------------
def test_impact_50_m_s_overlap_under_5_percent(backend):
    _quiet()
    v0, e = 50.0, 0.5
    # stiffness so that the analytic maximum overlap is 4% of the radius
    zeta = beta_from_restitution(e)
    wd_t = math.atan(math.sqrt(1 - zeta ** 2) / zeta)           # omega_d * t_peak
    peak = math.exp(-zeta / math.sqrt(1 - zeta ** 2) * wd_t) * math.sin(wd_t)  # delta_max * omega_d / v0
    k = M * (v0 * peak / (0.04 * R)) ** 2 / (1 - zeta ** 2)
    scene = Scene(Particles(position=[[0, 0, R + 2e-5]], radius=R, velocity=[[0, 0, -v0]]),
                  materials=(Material(density=RHO, k=k, restitution=e),), walls=(Wall((0, 0, 0), (0, 0, 1)),),
                  domain=Domain((-0.01, -0.01, 0), (0.01, 0.01, 0.1)))
    sim = Simulation(scene, backend=backend)
    tc = contact_time(k, 2 * zeta * math.sqrt(M * k), M)
    peak_ov = 0.0
    for _ in range(int(1.5 * tc / scene.dt) + 20):
        sim.run(steps=1)
        ov = sim.contacts()["wall_overlap"]
        if len(ov):
            peak_ov = max(peak_ov, float(ov.max()))
    vz = sim.state()["velocity"][0, 2]
    assert peak_ov < 0.05 * R
    assert peak_ov == pytest.approx(0.04 * R, rel=0.02)
    assert vz / v0 == pytest.approx(e, rel=3e-3)


def test_mass_ratio_1000_guard_uses_lightest_contact(backend):
    _quiet()
    mat = Material(density=RHO, k=K, restitution=0.5)
    heavy, light = 1000 * M, M
    pos = [[0, 0, 0], [3 * R, 0, 0], [-3 * R, 0, 0]]
    parts = Particles(position=pos, radius=R, mass=[heavy, light, light], velocity=[[0, 0, 0], [-1, 0, 0], [0, 0, 0]])
    scene = Scene(parts, materials=(mat,), domain=Domain((-0.01,) * 3, (0.01,) * 3))
    m_light = light / 2                              # light-light is the lightest contact the scene can form
    tc_light = contact_time(K, 2 * beta_from_restitution(0.5) * math.sqrt(m_light * K), m_light)
    assert scene.dt == pytest.approx(tc_light / 50, rel=1e-12)
    m_hl = heavy * light / (heavy + light)
    tc_hl = contact_time(K, 2 * beta_from_restitution(0.5) * math.sqrt(m_hl * K), m_hl)
    assert tc_hl / tc_light == pytest.approx(math.sqrt(2 * 1000 / 1001), rel=1e-9)
    # a dt fine for the heavy-light contact but past t_c/5 of the lightest is refused
    with pytest.raises(ConfigError):
        Scene(parts, materials=(mat,), domain=Domain((-0.01,) * 3, (0.01,) * 3), dt=tc_hl / 5)
    # the light particle rebounds off the heavy one with e relative to m_eff, momentum conserved
    # (at dt = t_c(heavy-light)/50; see docs/accuracy.md for a start phase with a larger error)
    scene = Scene(parts, materials=(mat,), domain=Domain((-0.01,) * 3, (0.01,) * 3), dt=tc_hl / 50)
    sim = Simulation(scene, backend=backend)
    sim.run(until=R / 1.0 + 2 * tc_hl)
    s = sim.state()
    v_rel = s["velocity"][1, 0] - s["velocity"][0, 0]
    assert v_rel / 1.0 == pytest.approx(0.5, rel=3e-3)
    p = (s["mass"][:, None] * s["velocity"]).sum(0)
    assert np.abs(p - np.array([-light, 0, 0])).max() < 1e-15


def test_radius_ratio_10_no_missed_contact_vs_brute_force(backend):
    _quiet()
    rng = np.random.default_rng(7)
    big, small = 10 * R / 4, R / 4                # ratio 10
    L = 8 * big
    pos = [[L / 2, L / 2, L / 2]]
    radii = [big]
    while len(pos) < 60:                          # small spheres around and near the big one
        u = rng.normal(size=3)
        p = L / 2 + u / np.linalg.norm(u) * (big + small * rng.uniform(1.0005, 1.1))
        d = np.linalg.norm(np.array(pos) - p, axis=1)
        if np.all(d > (np.array(radii) + small) * 0.999):
            pos.append(p.tolist()), radii.append(small)
    pos, radii = np.array(pos), np.array(radii)
    vel = (L / 2 - pos) / np.linalg.norm(L / 2 - pos + 1e-30, axis=1)[:, None] * 1.0  # falls onto the big one
    vel[0] = 0
    scene = Scene(Particles(position=pos, radius=radii, velocity=vel), materials=(Material(density=RHO, k=K, restitution=0.5),),
                  domain=Domain((0, 0, 0), (L, L, L), (True, True, True)))
    sim = Simulation(scene, backend=backend)
    assert sim.model.cutoff >= 2 * big + sim.model.skin     # cells are at least this wide on every backend
    total, missed, extra = 0, 0, 0
    for _ in range(30):
        sim.run(steps=10)
        s = sim.state()
        x, r = s["position"], s["radius"]
        d = x[None, :, :] - x[:, None, :]
        d -= L * np.round(d / L)                    # periodic minimum image
        dist = np.linalg.norm(d, axis=2)
        touch = (dist < r[:, None] + r[None, :]) & np.triu(np.ones_like(dist, bool), 1)
        brute = {(int(s["id"][i]), int(s["id"][j])) for i, j in zip(*np.nonzero(touch))}
        sim.run(steps=1)                          # contacts() holds the pairs the last step's forces saw,
        c = sim.contacts()                        # i.e. those at the positions brute-forced above
        got = {(int(i), int(j)) for i, j in zip(c["i"], c["j"])}
        total += len(brute)
        missed += len(brute - got)
        extra += len(got - brute)
    assert total > 50                             # many contacts, big-small ones among them
    assert missed == 0 and extra == 0


def _far_pair_acceleration(precision, offset, backend, delta0=5e-6):
    """Two spheres at rest overlapping by delta0 near `offset` [m]: acceleration after one step / k delta0/m."""
    lo = np.array([offset, offset, offset])
    c = lo + 0.01
    pos = [c - [R - delta0 / 2, 0, 0], c + [R - delta0 / 2, 0, 0]]
    scene = Scene(Particles(position=pos, radius=R), materials=(Material(density=RHO, k=K, restitution=1.0),),
                  domain=Domain(tuple(lo), tuple(lo + 0.02)), options=Options(precision=precision))
    sim = Simulation(scene, backend=backend)
    sim.run(steps=1)
    v = sim.state()["velocity"][1, 0]             # = dt a(0) + O(dt^2) from rest (state's estimate at t = dt)
    return v / sim.dt / (K * delta0 / M)


def test_far_from_origin_float32_loses_overlap_mixed_keeps_it(backend):
    _quiet()
    ulp = float(np.spacing(np.float32(1000.01)))
    assert ulp == pytest.approx(6.1035e-5, rel=1e-4)      # 12 times the 5e-6 m overlap
    a32 = _far_pair_acceleration("float32", 1000.0, backend)
    a_mixed = _far_pair_acceleration("mixed", 1000.0, backend)
    a64 = _far_pair_acceleration("float64", 1000.0, backend)
    a32_near = _far_pair_acceleration("float32", 0.0, backend)
    assert abs(a32 - 1) > 0.5                  # float32 at 1e3 m: the contact force is wrong by > 50%
    assert abs(a_mixed - 1) < 1e-3             # mixed keeps it (float64 positions, float32 offsets)
    assert abs(a64 - 1) < 1e-3
    assert abs(a32_near - 1) < 1e-3            # float32 near the origin is fine


@pytest.mark.parametrize("what, value", [("x", np.nan), ("v", np.inf), ("v", np.nan)])
def test_nan_injected_stops_within_one_step(what, value, backend):
    _quiet()
    scene = _lattice_scene(e=0.5)
    sim = Simulation(scene, backend=backend)
    sim.run(steps=10)
    raw = {k: np.array(v) for k, v in sim.raw_state().items()}     # id order
    k = 5
    victim = int(raw["id"][k])
    raw["x" if what == "x" else "v_half"][k, 1] = value
    sim.backend.load_raw_state(raw)
    seen = []
    with pytest.raises(InstabilityError) as exc:
        sim.run(steps=50, observers=[(1, lambda s: seen.append(np.isfinite(s.state()["position"]).all()))])
    assert exc.value.step == 11                 # the first step after the injection
    assert victim in exc.value.ids
    assert seen == []                           # no observer (snapshot writer) saw the bad state
    assert "step 11" in str(exc.value) and str(victim) in str(exc.value)


def test_finite_check_finds_a_bad_spin_and_lets_an_overflowed_sum_pass():
    """The NumPy backend clears an array by its sum and looks at rows only when the sum is not finite:
    a NaN spin is still found by id, and finite values whose sum overflows are no error."""
    _quiet()
    base = _lattice_scene(e=0.5)
    scene = Scene(base.particles, materials=(Material(density=RHO, k=K, restitution=0.5, kt=0.3 * K, mu=0.5),),
                  domain=base.domain)
    sim = Simulation(scene, backend="numpy")
    sim.run(steps=3)
    be = sim.backend
    assert be.w is not None
    be.v[[2, 9], 0] = 1e308                     # finite; their sum is inf
    be._check_finite(7)
    be.w[4, 2] = np.nan
    with pytest.raises(InstabilityError) as exc:
        be._check_finite(7)
    assert exc.value.step == 7 and exc.value.ids == [int(be.id[4])]


def _rolling_on_floor(dt, allow):
    """A sphere resting on a floor (kt = k, mu large: sticking) given a 1 mm/s push."""
    g, k, r = 9.81, 1000.0, 5e-4
    m = RHO * 4 / 3 * math.pi * r ** 3
    return Scene(Particles(position=[[0, 0, r - m * g / k]], radius=r, velocity=[[1e-3, 0, 0]]),
                 materials=(Material(density=RHO, k=k, restitution=0.9, kt=k, mu=10.0),),
                 walls=(Wall((0, 0, 0), (0, 0, 1)),), domain=Domain((-0.02, -0.02, 0), (0.02, 0.02, 0.05)),
                 gravity=(0, 0, -g), dt=dt, allow_large_dt=allow)


def test_guard_counts_the_tangential_spring():
    """The history xi is kept at the half step and advanced by the velocity estimate, so a tangential
    spring is stable only for omega_t dt < 2/sqrt(3) under extrapolated2 (omega_t = sqrt(3.5 kt / m) with
    rotation; it was 1 when xi was advanced before the force). With kt = k that is
    tighter than t_c/5: the guard refuses t_c/5, and the sticking contact blows up just past the
    single-contact limit and keeps its energy bounded just inside it (NumPy backend, 1,000 steps)."""
    from pydem.physics import stable_step_limit
    _quiet()
    k, m = 1000.0, RHO * 4 / 3 * math.pi * (5e-4) ** 3
    tc = contact_time(k, 2 * beta_from_restitution(0.9) * math.sqrt(m * k), m)
    with pytest.raises(ConfigError) as exc:
        _rolling_on_floor(tc / 5, False)
    assert "tangential" in str(exc.value)
    omega_t = math.sqrt(3.5 * k / m)
    single = stable_step_limit(0.0, "extrapolated2", history=True) / omega_t    # gamma_t = 0
    assert single == pytest.approx(2.0 / math.sqrt(3.0) / omega_t, rel=1e-6)
    energies = {}
    for factor in (0.9, 1.1):
        sim = Simulation(_rolling_on_floor(factor * single, True))
        ke0 = sum(sim.kinetic_energy_parts())
        try:
            sim.run(steps=1000)
            energies[factor] = sum(sim.kinetic_energy_parts()) / ke0
        except InstabilityError:
            energies[factor] = math.inf
    assert energies[0.9] == pytest.approx(5 / 7, rel=1e-3)    # rolls: v = 5/7 v0, KE = 7/10 m v^2
    assert energies[1.1] > 10.0                 # the spring pumps energy in
