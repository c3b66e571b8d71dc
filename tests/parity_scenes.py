"""Small scenes that exercise every part of the step kernel (friction, rotation, walls, several
materials, polydispersity, periodic axes), and the comparisons made on them; shared by the GPU
parity tests and the CPU emulation of the kernels."""
from __future__ import annotations

import numpy as np

from pydem import Domain, Material, Options, Particles, Scene, Wall


def _box(hi):
    hx, hy, hz = hi
    return (Wall((0, 0, 0), (1, 0, 0)), Wall((hx, 0, 0), (-1, 0, 0)), Wall((0, 0, 0), (0, 1, 0)),
            Wall((0, hy, 0), (0, -1, 0)), Wall((0, 0, 0), (0, 0, 1)), Wall((0, 0, hz), (0, 0, -1)))


def dense_frictional(n=6, precision="float64", seed=3, friction=True, estimate=None):
    """sc lattice, overlapping neighbours and walls, random velocities and spins: friction works."""
    a = 0.995e-3
    i = (np.arange(n) + 0.5) * a
    z, y, x = np.meshgrid(i, i, i, indexing="ij")
    pos = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    rng = np.random.default_rng(seed)
    vel = rng.normal(0, 0.02, pos.shape)
    ang = rng.normal(0, 20.0, pos.shape) if friction else None
    hi = (n * a,) * 3
    mat = Material(density=2500, k=1000, gamma=0.0131, kt=(2 / 7) * 1000 if friction else 0,
                   mu=0.5 if friction else 0)
    return Scene(Particles(pos, np.full(len(pos), 0.5e-3), velocity=vel, angular_velocity=ang),
                 materials=(mat,), walls=_box(hi), domain=Domain((0, 0, 0), hi), gravity=(0, 0, -9.81),
                 dt=1.6e-6, options=Options(precision=precision, **({"velocity_estimate": estimate} if estimate else {})))


def poly_periodic(precision="float64", seed=5):
    """Two materials (restitution), radii 0.3-0.42 mm, fast and colliding, periodic x and y, walls in z."""
    s = 1.0e-3
    n = 6
    i = (np.arange(n) + 0.5) * s
    z, y, x = np.meshgrid(i, i, i, indexing="ij")
    rng = np.random.default_rng(seed)
    pos = np.stack([x.ravel(), y.ravel(), z.ravel()], 1) + rng.uniform(-5e-5, 5e-5, (n ** 3, 3))
    rad = rng.uniform(0.3e-3, 0.42e-3, n ** 3)
    vel = rng.normal(0, 0.5, pos.shape)
    m0 = Material(density=2500, k=1000, restitution=0.5, kt=300, mu=0.4)
    m1 = Material(density=4000, k=2000, restitution=0.7, kt=500, mu=0.2)
    hi = (n * s, n * s, n * s)
    return Scene(Particles(pos, rad, velocity=vel, material=rng.integers(0, 2, n ** 3)),
                 materials=(m0, m1), walls=(Wall((0, 0, 0), (0, 0, 1)), Wall((0, 0, hi[2]), (0, 0, -1))),
                 domain=Domain((0, 0, 0), hi, (True, True, False)), gravity=(0, 0, -9.81), dt=1e-6,
                 options=Options(precision=precision))


def contact_pairs(c) -> tuple[set, set]:
    """(particle pairs, (particle, wall) pairs) of a contacts() result, by id."""
    return set(zip(c["i"].tolist(), c["j"].tolist())), set(zip(c["wall_particle"].tolist(), c["wall"].tolist()))


def rel(a, b) -> float:
    """|a - b| / |b| over whole arrays (0 when both are zero)."""
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300))


def same_bits(a, b):
    """Two runs hold the same bits: positions, velocities, spins, contact pairs and xi (a restart)."""
    sa, sb = a.state(), b.state()
    for k in ("id", "position", "velocity", "angular_velocity"):
        assert np.array_equal(sa[k], sb[k]), k
    ca, cb = a.contacts(), b.contacts()
    for k in ("i", "j", "xi", "wall_particle", "wall_xi"):
        assert np.array_equal(ca[k], cb[k]), k
