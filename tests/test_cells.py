"""Linked cells and the pair list against all pairs (brute force), with periodic axes."""

import numpy as np
import pytest

from pydem import Domain, Material, Particles, Scene, Simulation
from pydem.hilbert import hilbert_keys
from pydem.neighbors import CellGrid, build_pairs, min_image, wrap_periodic


def brute_pairs(x, r, length, periodic, skin):
    n = len(x)
    d = x[None, :, :] - x[:, None, :]
    for ax in range(3):
        if periodic[ax]:
            d[..., ax] -= length[ax] * np.round(d[..., ax] / length[ax])
    dist = np.linalg.norm(d, axis=2)
    reach = r[:, None] + r[None, :] + skin
    i, j = np.nonzero((dist < reach) & np.triu(np.ones((n, n), bool), 1))
    return {(int(a), int(b)) for a, b in zip(i, j)}


@pytest.mark.parametrize("periodic", [(False, False, False), (True, False, False), (True, True, True), (False, True, True)])
@pytest.mark.parametrize("seed", [0, 1])
def test_pairs_match_brute_force(periodic, seed):
    rng = np.random.default_rng(seed)
    n = 600
    lo, hi = np.zeros(3), np.array([0.02, 0.015, 0.018])
    r = rng.uniform(0.1e-3, 1.0e-3, n)                  # polydisperse, ratio 10
    x = rng.uniform(lo, hi, (n, 3))
    skin = 0.2e-3
    grid = CellGrid.build(lo, hi, periodic, 2 * r.max() + skin)
    xs = x.copy()
    wrap_periodic(xs, lo, hi - lo, np.array(periodic))
    cell = grid.cell_coords(xs)
    keys = grid.keys(cell)
    order = np.argsort(keys, kind="stable")
    ids = np.arange(n)[order]
    i, j, shift = build_pairs(grid, xs[order], r[order], ids, keys[order], cell[order], skin)
    got = {(int(min(a, b)), int(max(a, b))) for a, b in zip(ids[i], ids[j])}
    want = brute_pairs(x, r, hi - lo, periodic, skin)
    assert len(got) == len(i)                            # no pair twice
    assert got == want
    # the stored shift is the minimum image
    d = xs[order][j] + shift - xs[order][i]
    assert np.all(np.linalg.norm(d, axis=1) < (r[order][i] + r[order][j] + skin))


def test_hilbert_keys_are_a_unit_step_bijection():
    for bits in (1, 2, 3, 5):
        n = 1 << bits
        c = np.indices((n, n, n)).reshape(3, -1)
        k = hilbert_keys(*c, bits)
        assert np.array_equal(np.sort(k), np.arange(n ** 3))
        path = c[:, np.argsort(k)].T
        assert np.all(np.abs(np.diff(path, axis=0)).sum(1) == 1)


def test_backend_contacts_match_brute_force_after_motion():
    """Contacts found by the stepping backend (pair list with skin, rebuilt on displacement) equal
    brute force at every checked step, on a polydisperse periodic cloud."""
    rng = np.random.default_rng(3)
    n = 300
    L = np.array([0.012, 0.012, 0.012])
    r = rng.uniform(0.2e-3, 0.6e-3, n)
    # start non-overlapping: random sequential placement
    from pydem.generators import random_fill
    x = random_fill(np.zeros(3), L, r, rng)
    v = rng.normal(0, 0.3, (n, 3))
    scene = Scene(particles=Particles(position=x, radius=r, velocity=v),
                  materials=[Material(k=1000.0, restitution=0.7, kt=300.0, mu=0.3)],
                  domain=Domain((0, 0, 0), tuple(L), (True, True, True)), dt_factor=50)
    sim = Simulation(scene)
    for _ in range(6):
        sim.run(steps=150)
        s = sim.state()
        c = sim.contacts()
        got = set(zip(c["i"].tolist(), c["j"].tolist()))
        want = {(int(s["id"][a]), int(s["id"][b])) for a, b in brute_pairs(s["position"], s["radius"], L, (True,) * 3, 0.0)}
        assert got == want
    assert sim.backend.n_rebuilds > 1


def test_no_particles_no_pairs():
    """An empty subdomain (a rank whose region holds nobody) has an empty, well-typed pair list."""
    from pydem.neighbors import CellGrid, build_pairs
    g = CellGrid.build(np.zeros(3), np.full(3, 0.01), (True, False, False), 0.002)
    cell = g.cell_coords(np.zeros((0, 3)))
    i, j, shift = build_pairs(g, np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64), g.keys(cell), cell, 1e-4)
    assert i.shape == j.shape == (0,) and shift.shape == (0, 3)


def test_min_image_by_hand():
    """Box 10 periodic in x and y, not in z: 9 -> -1, -6 -> 4, 5 stays (the tie rounds to even), z untouched."""
    d = np.array([[9.0, -6.0, 9.0], [5.0, 0.4, -9.5]])
    out = min_image(d, np.array([10.0, 10.0, 10.0]), (True, True, False))
    assert np.allclose(out, [[-1.0, 4.0, 9.0], [5.0, 0.4, -9.5]])
    assert d[0, 0] == 9.0                                   # a copy: the input is unchanged
