import os

if os.environ.get("PYDEM_FAKE_CUPY") == "1":       # the CUDA backend on the CPU (tests/fake_cupy.py)
    import fake_cupy
    fake_cupy.install()

import numpy as np
import pytest

from pydem import Domain, Material, Options, Particles, Scene, Wall


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def two_body_scene(e=0.5, r1=5e-4, r2=5e-4, speed=1.0, gap=2e-5, dt_factor=200, **opt):
    """Two spheres approaching head-on along x, each at `speed`, no gravity."""
    x1, x2 = -(r1 + gap / 2), r2 + gap / 2
    p = Particles(position=[[x1, 0, 0], [x2, 0, 0]], radius=[r1, r2], velocity=[[speed, 0, 0], [-speed, 0, 0]])
    return Scene(particles=p, materials=[Material(k=1000.0, restitution=e)], domain=Domain((-0.01,) * 3, (0.01,) * 3),
                 dt_factor=dt_factor, options=Options(**opt))


def wall_scene(e=0.5, speed=1.0, gap=2e-5, dt_factor=200, gravity=(0.0, 0.0, 0.0), z=None, velocity=None,
               material=None, **opt):
    r = 5e-4
    z = r + gap if z is None else z
    p = Particles(position=[[0.0, 0.0, z]], radius=r, velocity=[velocity or [0.0, 0.0, -speed]])
    mat = material or Material(k=1000.0, restitution=e)
    return Scene(particles=p, materials=[mat], walls=[Wall((0, 0, 0), (0, 0, 1))],
                 domain=Domain((-0.01, -0.01, 0.0), (0.01, 0.01, 0.05)), gravity=gravity, dt_factor=dt_factor,
                 options=Options(**opt))
