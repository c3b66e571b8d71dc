"""The benchmark scenes (shared with the peer comparisons of pydem.bench.peers), built through the public API.

    sc_dense(n_side, friction=True, precision="float32", backend="cuda") -> Scene
    pour(n_side, friction=True, precision="float32", backend="cuda", seed=1) -> Scene

sc-dense: n^3 spheres d = 1 mm, rho = 2500 kg/m^3, simple cubic lattice of spacing a = 0.995 d with
centres at (i + 1/2) a, six closed walls at 0 and n a, gravity 9.81 m/s^2 along -z, k = 1000 N/m,
gamma = 0.0131 kg/s, kt = 2/7 k, gamma_t = 0, mu = 0.5 (frictionless variant: mu = 0, kt = 0, no
rotation), dt = 1.6 us.
pour: the same spheres and material on a lattice of spacing 1.1 d with uniform jitter +-0.05 d
(seed 1), in a closed box n 1.1 d wide and 2 n 1.1 d high; the lattice fills the lower half. Timed
twice: steps 0-2,000, and 2,000 steps after step 20,000 (`pydem bench --scene pour --after 20000`).

Timing rule, for pydem and the peers alike: 200 warm-up steps, then 2,000 timed steps, re-sorts and
re-binning included; particle-steps per second = N x 2,000 / wall time. GPU memory per particle = peak
device memory while stepping, minus the memory in use before the state was allocated, over N.
"""
from __future__ import annotations

import numpy as np

from ..config import Domain, Material, Options, Particles, Scene, Wall

D = 1e-3
RHO = 2500.0
K = 1000.0
GAMMA = 0.0131
DT = 1.6e-6


def _material(friction: bool) -> Material:
    return Material(name="glass", density=RHO, k=K, gamma=GAMMA,
                    kt=(2.0 / 7.0) * K if friction else 0.0, gamma_t=0.0, mu=0.5 if friction else 0.0)


def _box_walls(hi) -> tuple:
    hx, hy, hz = hi
    return (Wall((0, 0, 0), (1, 0, 0)), Wall((hx, 0, 0), (-1, 0, 0)),
            Wall((0, 0, 0), (0, 1, 0)), Wall((0, hy, 0), (0, -1, 0)),
            Wall((0, 0, 0), (0, 0, 1)), Wall((0, 0, hz), (0, 0, -1)))


def _lattice(n_side: int, spacing: float) -> np.ndarray:
    i = (np.arange(n_side) + 0.5) * spacing
    z, y, x = np.meshgrid(i, i, i, indexing="ij")          # id order: x fastest
    return np.stack([x.ravel(), y.ravel(), z.ravel()], 1)


def _options(precision, backend, **kw) -> Options:
    return Options(backend=backend, precision=precision, **kw)


def positions(scene_name: str, n_side: int, seed: int = 1):
    """(positions, box hi) of a benchmark scene: sc-dense's touching lattice or pour's loose, jittered one."""
    if scene_name == "sc-dense":
        a = 0.995 * D
        return _lattice(n_side, a), (n_side * a,) * 3
    s = 1.1 * D
    rng = np.random.default_rng(seed)
    pos = _lattice(n_side, s) + rng.uniform(-0.05 * D, 0.05 * D, size=(n_side ** 3, 3))
    return pos, (n_side * s, n_side * s, 2 * n_side * s)


def sc_dense(n_side: int, friction: bool = True, precision: str = "float32", backend: str = "cuda",
             **options) -> Scene:
    pos, hi = positions("sc-dense", n_side)
    return Scene(particles=Particles(position=pos, radius=np.full(len(pos), 0.5 * D)),
                 materials=(_material(friction),), walls=_box_walls(hi),
                 domain=Domain((0.0, 0.0, 0.0), hi), gravity=(0.0, 0.0, -9.81), dt=DT,
                 options=_options(precision, backend, **options),
                 name=f"sc-dense{'' if friction else '-frictionless'}-{n_side}")


def pour(n_side: int, friction: bool = True, precision: str = "float32", backend: str = "cuda",
         seed: int = 1, **options) -> Scene:
    pos, hi = positions("pour", n_side, seed)
    return Scene(particles=Particles(position=pos, radius=np.full(len(pos), 0.5 * D)),
                 materials=(_material(friction),), walls=_box_walls(hi),
                 domain=Domain((0.0, 0.0, 0.0), hi), gravity=(0.0, 0.0, -9.81), dt=DT,
                 options=_options(precision, backend, **options),
                 name=f"pour{'' if friction else '-frictionless'}-{n_side}")
