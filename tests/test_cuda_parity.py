"""CUDA backend against the NumPy reference (GPU only; see gpu_util.py for the skip/fail rule).

Independent values: each test compares two backends (or two runs, or a run with the analytic
expectation), never a captured output.
"""
from __future__ import annotations

import numpy as np
import pytest

from gpu_util import gpu  # noqa: F401  (fixture)

import pydem
from pydem import Domain, Options, Particles, Scene, Simulation
from pydem.bench.scenes import sc_dense
from parity_scenes import _box, dense_frictional, poly_periodic
from parity_scenes import contact_pairs as _pairs, rel as _rel, same_bits

pytestmark = pytest.mark.gpu


def _run_both(scene, steps, check_every):
    sn, sc = Simulation(scene, backend="numpy"), Simulation(scene, backend="cuda")
    for _ in range(steps // check_every):
        sn.run(steps=check_every)
        sc.run(steps=check_every)
        pn, wn = _pairs(sn.contacts())
        pc, wc = _pairs(sc.contacts())
        assert pn == pc, f"pair sets differ at step {sn.step}: {len(pn ^ pc)} pairs"
        assert wn == wc, f"wall contact sets differ at step {sn.step}"
    return sn, sc


def test_dense_frictional_float64_parity(gpu):
    sn, sc = _run_both(dense_frictional(), 200, 25)
    a, b = sc.state(), sn.state()
    assert np.array_equal(a["id"], b["id"])
    assert _rel(a["position"], b["position"]) < 1e-9
    assert _rel(a["velocity"], b["velocity"]) < 1e-6
    assert _rel(a["angular_velocity"], b["angular_velocity"]) < 1e-6
    ca, cb = sc.contacts(), sn.contacts()
    assert len(ca["i"]) > 500                         # dense: ~3 pairs per particle
    assert np.allclose(ca["xi"], cb["xi"], rtol=1e-5, atol=1e-12)
    assert np.abs(ca["xi"]).max() > 0
    assert np.allclose(ca["wall_xi"], cb["wall_xi"], rtol=1e-5, atol=1e-12)


@pytest.mark.parametrize("estimate", ["extrapolated2", "extrapolated", "half_step"])
def test_velocity_estimates_parity(gpu, estimate):
    """Each run.velocity_estimate (extrapolated2 is the default) against the reference, float64 dense."""
    scene = dense_frictional(n=5, estimate=estimate)
    assert Simulation(scene, backend="cuda").backend.f.extrapolate_linear == (estimate == "extrapolated2")
    sn, sc = _run_both(scene, 200, 50)
    a, b = sc.state(), sn.state()
    assert _rel(a["position"], b["position"]) < 1e-9
    if estimate != "half_step":          # half_step: CUDA reports v(t - dt/2), the reference v + dt/2 a
        assert _rel(a["velocity"], b["velocity"]) < 1e-6
        assert _rel(a["angular_velocity"], b["angular_velocity"]) < 1e-6
    assert np.allclose(sc.contacts()["xi"], sn.contacts()["xi"], rtol=1e-5, atol=1e-12)


def test_extrapolated2_raw_state_roundtrip_with_reference(gpu):
    """raw_state carries a_prev2 / alpha_prev2: the reference continues a CUDA run and vice versa."""
    scene = dense_frictional(n=4)
    c = Simulation(scene, backend="cuda").run(steps=50)
    raw = c.raw_state()
    for k in ("a_prev", "a_prev2", "alpha_prev", "alpha_prev2"):
        assert k in raw and raw[k].shape == (64, 3)
    n = Simulation(scene, backend="numpy").run(steps=50)
    rn = n.raw_state()
    assert np.allclose(raw["a_prev2"], rn["a_prev2"], rtol=1e-5, atol=1e-6 * np.abs(rn["a_prev2"]).max())
    c2 = Simulation(scene, backend="cuda", _raw=rn, _step=50).run(steps=50)
    n.run(steps=50)
    assert _rel(c2.state()["position"], n.state()["position"]) < 1e-9


def test_poly_periodic_materials_parity(gpu):
    sn, sc = _run_both(poly_periodic(), 200, 50)
    a, b = sc.state(), sn.state()
    assert _rel(a["position"], b["position"]) < 1e-9
    assert _rel(a["velocity"], b["velocity"]) < 1e-6


def test_frictionless_float32_parity(gpu):
    sn, sc = _run_both(dense_frictional(precision="float32", friction=False), 200, 50)
    a, b = sc.state(), sn.state()
    assert _rel(a["position"], b["position"]) < 1e-6


def test_mixed_parity(gpu):
    sn, sc = _run_both(dense_frictional(precision="mixed"), 100, 50)
    assert _rel(sc.state()["position"], sn.state()["position"]) < 1e-7


def test_bit_reproducible(gpu):
    scene = dense_frictional(precision="float32")
    runs = [Simulation(scene, backend="cuda").run(steps=300) for _ in range(2)]
    a, b = runs[0].state(), runs[1].state()
    for k in ("position", "velocity", "angular_velocity"):
        assert np.array_equal(a[k], b[k])
    assert np.array_equal(runs[0].contacts()["xi"], runs[1].contacts()["xi"])


def test_deferred_state_is_the_state_when_taken(gpu):
    """The snapshot copies (device staging, then pinned copies on their own stream) hold the state
    of the step they were taken at, however many steps and re-sorts run before they are read."""
    base = dense_frictional(n=5, precision="float32")
    scene = Scene(base.particles, materials=base.materials, walls=base.walls, domain=base.domain,
                  gravity=base.gravity, dt=base.dt, options=Options(precision="float32", skin=0.002))
    sim = Simulation(scene, backend="cuda").run(steps=40)
    now = sim.state()
    later = sim.state_deferred()
    r0 = sim.backend.n_rebuilds
    sim.run(steps=60)
    assert sim.backend.n_rebuilds > r0                 # the device order changed meanwhile
    got = later()
    assert got["step"] == now["step"] == 40
    for k in ("id", "position", "velocity", "angular_velocity", "radius", "mass"):
        assert np.array_equal(got[k], now[k]), k
    assert not np.array_equal(sim.state()["position"], now["position"])


def test_resort_carries_history(gpu):
    """Force a re-sort every few steps (tiny skin): results equal the reference all the same."""
    base = dense_frictional(n=5)
    scene = Scene(base.particles, materials=base.materials, walls=base.walls, domain=base.domain,
                  gravity=base.gravity, dt=base.dt, options=Options(precision="float64", skin=0.002))     # 2 um: a re-sort every ~10 steps
    sn, sc = _run_both(scene, 100, 20)
    assert sc.backend.n_rebuilds > 5
    assert _rel(sc.state()["position"], sn.state()["position"]) < 1e-9
    assert np.allclose(sc.contacts()["xi"], sn.contacts()["xi"], rtol=1e-5, atol=1e-12)


def test_restart_from_raw_state_continues(gpu):
    """raw_state() alone (id order, as another backend's checkpoint gives): the restart re-sorts and
    rebuilds the list at once, so float32 summation order may differ from the unbroken run."""
    scene = dense_frictional(precision="float32")
    a = Simulation(scene, backend="cuda").run(steps=60)
    raw = a.raw_state()
    b = Simulation(scene, backend="cuda", _raw=raw, _step=60)
    assert np.array_equal(b.state()["position"], a.state()["position"])
    ha, hb = a.backend.history_rows(), b.backend.history_rows()
    assert np.array_equal(ha["partner"], hb["partner"]) and np.array_equal(ha["xi"], hb["xi"])
    a.run(steps=40)
    b.run(steps=40)
    assert _rel(b.state()["position"], a.state()["position"]) < 1e-6


@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_restart_from_checkpoint_is_bit_identical(gpu, tmp_path, precision):
    """A checkpoint file (raw_state + the backend's device_rows) continues bit for bit: 150 more steps
    with re-sorts, the same positions, velocities, spins and contacts as the unbroken run (the fast
    polydisperse frictional scene: periodic axes, walls, two materials)."""
    from pydem.restart import simulation_from_checkpoint, write_checkpoint
    scene = poly_periodic(precision=precision)
    a = Simulation(scene, backend="cuda").run(steps=467)
    assert a.backend.n_rebuilds > 3                   # the order is no longer the first re-sort's
    path = write_checkpoint(tmp_path / "ck.h5", a)
    b, ck = simulation_from_checkpoint(path)
    assert b.step == 467 and "cuda_rows_hidx" in ck["raw"]
    r0 = a.backend.n_rebuilds
    a.run(steps=150)
    b.run(steps=150)
    assert a.backend.n_rebuilds > r0                  # re-sorts happened after the restart
    same_bits(a, b)


def test_instability_names_step_and_ids(gpu):
    base = dense_frictional(n=4)
    vel = base.particles.velocity.copy()
    vel[5] = (0, 0, 400.0)                        # leaves through the top wall in a few steps
    p = Particles(base.particles.position, base.particles.radius, velocity=vel, id=np.arange(64) + 100)
    scene = Scene(p, materials=base.materials, walls=base.walls, domain=base.domain, gravity=base.gravity,
                  dt=base.dt, options=Options(precision="float64", max_overlap=50.0))
    sim = Simulation(scene, backend="cuda")
    with pytest.raises(pydem.InstabilityError) as e:
        sim.run(steps=200)
    assert 105 in e.value.ids


def test_slot_overflow_is_an_error(gpu):
    from pydem.backends.cuda_backend import CudaBackend
    from pydem.model import Model, initial_arrays
    scene = dense_frictional(n=4)
    with pytest.raises(pydem.CapacityError):     # the list build finds more partners than 2 slots
        be = CudaBackend(Model.from_scene(scene), initial_arrays(scene), slots=2)
        be.prime()
        be.advance(2, 0)


def test_out_of_memory_growing_the_list_is_a_capacity_error(gpu, monkeypatch):
    """A list that cannot grow (the old and the new list are held together while its rows are copied)
    stops with a CapacityError saying how many particles fit, and keeps the list it had."""
    cp = gpu
    sim = Simulation(dense_frictional(n=4), backend="cuda")
    sim.run(steps=10)
    be = sim.backend
    s0, idx0 = be.slots, be.hidx
    zeros = cp.zeros

    def no_memory(shape, *a, **k):
        if isinstance(shape, tuple) and be.n in shape and s0 + 3 in shape:
            raise cp.cuda.memory.OutOfMemoryError(0, 0)
        return zeros(shape, *a, **k)
    monkeypatch.setattr(cp, "zeros", no_memory)
    with pytest.raises(pydem.CapacityError, match=f"from {s0} to {s0 + 3} slots.*which fits about"):
        be._resize(s0 + 3, s0 + 1)
    assert be.slots == s0 and be.hidx is idx0
    monkeypatch.setattr(cp, "zeros", zeros)
    with pytest.raises(pydem.CapacityError, match="at most 255"):
        be._resize(300, 256)
    sn = Simulation(dense_frictional(n=4), backend="numpy")
    sn.run(steps=10)
    sim.run(steps=10)
    sn.run(steps=10)
    assert _pairs(sim.contacts()) == _pairs(sn.contacts())


def test_out_of_memory_listing_contacts_without_friction_is_a_capacity_error(gpu, monkeypatch):
    """A frictionless build lists contacts (checkpoint rows, contacts snapshots) through a (slots + walls)
    x N buffer: with no memory for it, a CapacityError that names what needed it."""
    cp = gpu
    sim = Simulation(dense_frictional(n=4, friction=False), backend="cuda")
    sim.run(steps=5)
    be = sim.backend
    assert not be.f.friction
    zeros = cp.zeros

    def no_memory(shape, *a, **k):
        if shape == (be.slots + be.f.walls, be.n):
            raise cp.cuda.memory.OutOfMemoryError(0, 0)
        return zeros(shape, *a, **k)
    monkeypatch.setattr(cp, "zeros", no_memory)
    with pytest.raises(pydem.CapacityError, match="listing the contacts of 64 particles"):
        be.raw_state()


def test_contacts_listed_in_chunks_when_one_buffer_does_not_fit(gpu, monkeypatch):
    """With too little free memory for one (slots + walls) x N listing buffer, a frictionless build lists
    its contacts a chunk of particles at a time (the last chunk shorter): the same pairs and wall
    contacts as the NumPy reference."""
    scene = dense_frictional(n=4, friction=False)
    sim = Simulation(scene, backend="cuda")
    sn = Simulation(scene, backend="numpy")
    sim.run(steps=20)
    sn.run(steps=20)
    be = sim.backend
    whole = be.contacts()
    per = (be.slots + be.f.walls) * np.dtype(be.idt).itemsize + 1
    launches = []
    launch = be._launch

    def counted(mode, step, **k):
        if mode == 2:
            launches.append((k["first"], k["rows"]))
        return launch(mode, step, **k)
    monkeypatch.setattr(be, "_launch", counted)
    monkeypatch.setattr(be, "_free_bytes", lambda: 20 * per)       # room for 10 particles' rows a chunk
    monkeypatch.setattr(be, "_LIST_CHUNK_MIN", 7)
    chunked = be.contacts()
    assert launches == [(f, min(10, be.n - f)) for f in range(0, be.n, 10)]
    assert _pairs(chunked) == _pairs(sn.contacts()) == _pairs(whole)
    assert len(chunked["i"]) > be.n                 # a dense packing: each particle has several contacts
    for k in ("i", "j", "wall_particle", "wall"):
        np.testing.assert_array_equal(chunked[k], whole[k])


@pytest.mark.parametrize("make, precision, estimate, tol", [
    (lambda p, e: dense_frictional(n=4, precision=p, estimate=e), "float32", None, 1e-6),
    (lambda p, e: dense_frictional(n=4, precision=p, estimate=e), "float64", "extrapolated", 1e-12),
    (lambda p, e: dense_frictional(n=4, precision=p, estimate=e, friction=False), "float32", None, 1e-6),
    (lambda p, e: poly_periodic(precision=p), "mixed", None, 1e-12)], ids=["rot32", "ext64", "nofric32", "poly"])
def test_kinetic_energy_summed_on_the_device(gpu, make, precision, estimate, tol):
    """reduce.cu's kinetic energy (translational, rotational) is that of the state() velocities (summed
    in another order: to rounding), the NumPy reference's to the parity tolerance, and the same bits at
    every call."""
    from pydem.physics import kinetic_energy_of
    scene = make(precision, estimate)
    sim, ref = Simulation(scene, backend="cuda"), Simulation(scene, backend="numpy")
    sim.run(steps=30)
    ref.run(steps=30)
    tr, rot = sim.kinetic_energy_parts()
    st_tr, st_rot = kinetic_energy_of(sim.state())
    assert tr > 0 and abs(tr - st_tr) <= tol * st_tr
    assert abs(rot - st_rot) <= tol * max(st_rot, 1e-30)
    assert (rot > 0) == bool(np.any(sim.state()["angular_velocity"]))   # (the dense scenes start spinning)
    ref_tr, ref_rot = ref.kinetic_energy_parts()
    loose = 1e-9 if precision == "float64" else 1e-4
    assert abs(tr - ref_tr) <= loose * ref_tr and abs(rot - ref_rot) <= loose * max(ref_rot, 1e-30)
    assert sim.kinetic_energy_parts() == (tr, rot)
    assert sim.kinetic_energy() == tr + rot


def test_loose_collisional_parity(gpu):
    """A loose, fast packing: contacts are made and broken and lists rebuilt many times; the contact
    sets stay equal to the reference's at every check."""
    base = dense_frictional(n=5)
    pos = base.particles.position * 1.08
    hi = tuple(np.array(base.domain.hi) * 1.08)
    scene = Scene(Particles(pos, base.particles.radius, velocity=base.particles.velocity * 20),
                  materials=base.materials, walls=_box(hi), domain=Domain((0, 0, 0), hi),
                  gravity=(0, 0, -9.81), dt=base.dt, options=Options(precision="float64"))
    sn, sc = _run_both(scene, 400, 50)
    assert sc.backend.n_rebuilds > 2
    assert _rel(sc.state()["position"], sn.state()["position"]) < 1e-9


def test_list_capacity_grows(gpu):
    """Growing the list (what a build that needs more slots does) keeps every row and its xi."""
    scene = dense_frictional(n=4)
    sn, sc = Simulation(scene, backend="numpy"), Simulation(scene, backend="cuda")
    sn.run(steps=30)
    sc.run(steps=30)
    be = sc.backend
    s0 = be.slots
    be._resize(s0 + 3)
    assert be.slots == s0 + 3 and be.hidx.shape[0] == s0 + 3
    for _ in range(2):
        sn.run(steps=30)
        sc.run(steps=30)
        assert _pairs(sn.contacts()) == _pairs(sc.contacts())
    be._resort()
    sn.run(steps=30)
    sc.run(steps=30)
    assert _rel(sc.state()["position"], sn.state()["position"]) < 1e-9
    assert np.allclose(sc.contacts()["xi"], sn.contacts()["xi"], rtol=1e-5, atol=1e-12)


def test_hilbert_kernel_matches_python(gpu):
    cp = gpu
    from pydem.hilbert import hilbert_keys
    from pydem.backends import kernel_loader as kl
    m = dense_frictional(n=4)
    from pydem.model import Model
    mod = kl.module("cells.cu", kl.defines(Model.from_scene(m), 5e-4, 1e-6))
    k = mod.get_function("hilbert_keys_kernel")
    rng = np.random.default_rng(0)
    for bits in (1, 3, 7, 10):
        c = rng.integers(0, 2 ** bits, (5000, 3)).astype(np.int32)
        out = cp.zeros(5000, cp.uint64)
        k(((5000 + 127) // 128,), (128,), (cp.asarray(c), out, np.int32(5000), np.int32(bits)))
        assert np.array_equal(out.get().astype(np.int64), hilbert_keys(c[:, 0], c[:, 1], c[:, 2], bits))


def _long_row(ncx_cells: int) -> Scene:
    """Clusters of a dense frictional packing strung along x over about `ncx_cells` cells, so that the grid's
    Hilbert keys need 3 x bits_for(ncx) bits (33 and more past 1,024 cells an axis)."""
    block = dense_frictional(n=4)
    cut = 1.001e-3                                   # the cell width: 2 r + skin (0.001 of 2 r below)
    length = ncx_cells * cut
    hi = (length, block.domain.hi[1], block.domain.hi[2])
    shifts = np.linspace(0.0, length - block.domain.hi[0], 6)
    p = block.particles
    rep = lambda a: np.concatenate([a] * len(shifts))
    pos = np.concatenate([p.position + (dx, 0.0, 0.0) for dx in shifts])
    return Scene(Particles(pos, rep(p.radius), velocity=rep(p.velocity), angular_velocity=rep(p.angular_velocity)),
                 materials=block.materials, walls=_box(hi), domain=Domain((0, 0, 0), hi), gravity=block.gravity,
                 dt=block.dt, options=Options(precision="float64", skin=0.001))     # a re-sort every few steps


@pytest.mark.parametrize("ncx,bits,shift", [(1100, 11, 31), (2100, 12, 28), (300000, 19, 0)])
def test_resort_orders_by_the_whole_hilbert_key_on_wide_grids(gpu, ncx, bits, shift):
    """Past 1,024 cells an axis the Hilbert key has more than 32 bits: the re-sort still orders particles
    by (whole key, index), packed lower beside the index or, where both don't fit 64 bits, argsorted.
    Checked against pydem.hilbert's keys of the sorted cells and against the NumPy reference."""
    from pydem.backends.cuda_backend import sort_key_shift
    from pydem.hilbert import hilbert_keys
    scene = _long_row(ncx)
    sn, sc = _run_both(scene, 60, 20)
    be = sc.backend
    assert be.grid.bits == bits and sort_key_shift(be.grid.bits, be.n) == shift
    assert be.n_rebuilds > 3
    assert _rel(sc.state()["position"], sn.state()["position"]) < 1e-9
    be._resort()                                     # the order just after a sort (particles move on)
    x = be.X[be.cur].get()[:, :3].astype(np.float64)
    c = be.grid.cell_coords(x)
    keys = hilbert_keys(c[:, 0], c[:, 1], c[:, 2], bits)
    assert keys.max() >= 2 ** 32 or bits < 11          # keys past the low word are there to order
    assert np.all(np.diff(keys.astype(np.int64)) >= 0), "particles not in Hilbert order after the re-sort"


def test_sc_dense_smoke_float32(gpu):
    sim = Simulation(sc_dense(12, friction=True), backend="cuda")
    sim.run(steps=100)
    c = sim.contacts()
    assert len(c["i"]) == 3 * 12 * 12 * 11        # sc lattice: 3 n^2 (n-1) neighbour pairs
    assert len(c["wall_particle"]) == 6 * 12 * 12


def test_list_holds_every_partner_and_bench_counts_its_touching_entries(gpu):
    """The list's partners against a brute-force count over the backend's sorted positions (every pair
    within r_i + r_j + skin, the list's rule), and bench's touching-entry count, whole and in pieces,
    against the list's own bits."""
    from pydem.backends.cuda_backend import CudaBackend
    from pydem.bench.gpu import build, live_contacts
    model, arrays = build("sc-dense", 10, "float64", True)
    be = CudaBackend(model, arrays)
    be.prime()
    x = be.X[be.cur].get()[:, :3]
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=2)
    i, j = np.nonzero((d < 2 * model.r_max + model.skin) & ~np.eye(len(x), dtype=bool))
    assert len(i) == int(be.hcount.get().astype(int).sum() - _wall_entries(be))
    cnt, idx = be.hcount.get().astype(int), be.hidx.get() & 0x7FFFFFFF
    assert {(int(p), int(q)) for p, q in zip(i, j)} == {(p, int(q)) for p in range(be.n) for q in idx[:cnt[p], p]
                                                        if q < be.n}
    be.advance(3, 0)                                   # (the step sets the touching bits; the prime does not)
    raw, cnt = be.hidx.get(), be.hcount.get().astype(int)
    touching = sum(int((raw[:cnt[p], p] >> 31).sum()) for p in range(be.n)) / be.n
    assert touching > 0 and live_contacts(be) == pytest.approx(touching) == live_contacts(be, chunk=77)


def _wall_entries(be):
    """List entries of walls (codes above every particle index) in a frictional list."""
    cnt = be.hcount.get().astype(int)
    idx = be.hidx.get() & 0x7FFFFFFF
    s = np.arange(be.slots)[:, None]
    return int(((s < cnt[None, :]) & (idx >= be.n)).sum())


@pytest.mark.parametrize("friction", [False, True])
def test_peak_memory_is_the_state_the_cells_and_what_a_sort_adds(gpu, friction):
    """The pool's high-water mark over construction, priming, steps and three re-sorts of sc-dense
    (float32, 27,000 spheres): the state's bytes (bytes_per_particle at the list's capacity) and what a
    re-sort allocates beyond them (_sort_scratch_bytes), to within 16 KB of small buffers. The cell
    ranges live in the dead X buffer while the list is built (5.8 B a particle if they had their own).
    Frictionless, the sort's temporary and the permutation sit in the list's memory (the list is let go
    for the sort), so a sort adds nothing; the test fails with the list kept (12 B a particle more).
    On the CPU stand-in the pool counts every buffer from its first device array to its last view."""
    from pydem.backends.cuda_backend import CudaBackend
    from pydem.bench.gpu import build
    cp = gpu
    pool = cp.get_default_memory_pool()
    model, arrays = build("sc-dense", 30, "float32", friction)
    pool.free_all_blocks()
    base = pool.total_bytes()
    be = CudaBackend(model, arrays)
    be.prime()
    be.advance(5, 0)
    for q in range(3):
        be._resort()
        be.advance(2, 5 + 2 * q)
    be.synchronize()
    peak = pool.total_bytes() - base
    n = be.n
    expect = n * (be.bytes_per_particle() + be._sort_scratch_bytes()) + be.cell_table_bytes()
    assert (be._sort_scratch_bytes() == 0) is (not friction)
    assert be.cell_table_bytes() == 0               # (0.74 cells a particle: the ranges fit the dead X buffer)
    assert expect - 16384 <= peak <= expect + 16384, (peak / n, expect / n, be.slots)


def test_a_failed_resort_without_friction_gives_the_list_back(gpu, monkeypatch):
    """A frictionless list is let go for the re-sort's sort. When the re-sort then runs out of memory
    (here: at the permutation), the backend gets a list back and re-sorts before its next step, so a
    caller that frees memory and goes on continues the run: positions to 1e-9 of the NumPy reference."""
    from pydem.errors import CapacityError
    scene = sc_dense(8, friction=False, precision="float64")
    sn, sc = Simulation(scene, backend="numpy"), Simulation(scene, backend="cuda")
    sn.run(steps=40)
    sc.run(steps=40)
    be, cp = sc.backend, gpu
    real_empty = cp.empty

    def oom_at_perm(shape, dtype=float, *a, **k):
        if np.dtype(dtype) == np.int32 and tuple(np.atleast_1d(shape)) == (be.n,):
            raise cp.cuda.memory.OutOfMemoryError(0, 0)
        return real_empty(shape, dtype, *a, **k)
    monkeypatch.setattr(cp, "empty", oom_at_perm)
    with pytest.raises(CapacityError, match="re-sort"):
        be._resort()
    monkeypatch.setattr(cp, "empty", real_empty)
    assert be.hidx is not None and be.hidx.shape == (be.slots, be.n)
    rebuilds = be.n_rebuilds
    sn.run(steps=40)
    sc.run(steps=40)
    assert be.n_rebuilds > rebuilds                       # (it re-sorted before stepping on)
    assert _rel(sc.state()["position"], sn.state()["position"]) < 1e-9

