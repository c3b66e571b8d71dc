"""Head-on impacts on every wall shape against the analytic linear spring-dashpot.

A sphere that meets a surface along the surface's normal keeps that normal through the contact (planes,
cylinders from inside and outside, cones, a cap, an orifice's rim or edge), so restitution, contact time
and the largest overlap are those of a plane: e, pi / omega_d, the damped peak. Each scene holds many
impacts at different places on the surface, each starting at its own phase of the step, and the worst
is asserted (the law's goal at t_c/50: 0.1% restitution, 0.2% contact time and overlap).
"""
import math

import numpy as np
import pytest

from gpu_util import gpu  # noqa: F401  (fixture)
from pydem import Domain, Material, Options, Particles, Scene, Wall
from pydem.physics import beta_from_restitution, contact_time
from test_accuracy_phase import analytic, collide as phase_scan_collide

R, K, RHO, V, E = 5e-4, 1000.0, 2500.0, 1.0, 0.5
M = RHO * 4.0 / 3.0 * math.pi * R ** 3
COUNT = 40


def _ring(n_angles, levels, spacing):
    """(angle, level height) of COUNT impacts: n_angles around, stacked `spacing` apart (the callers keep
    neighbouring spheres more than a diameter apart through their impacts)."""
    k = np.arange(COUNT)
    return 2 * np.pi * (k % n_angles) / n_angles, (k // n_angles) * spacing


def _radial(theta):
    return np.column_stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)])


def _targets(shape):
    """(wall, contact points (COUNT, 3), unit normals toward the spheres' side (COUNT, 3), domain)."""
    up = np.array([0.0, 0.0, 1.0])
    if shape in ("cylinder_inside", "cylinder_outside"):
        inside = shape == "cylinder_inside"
        rc = 0.01 if inside else 0.003
        theta, z = _ring(8, 5, 6 * R)
        c = rc * _radial(theta) + z[:, None] * up
        n = -_radial(theta) if inside else _radial(theta)
        wall = Wall((0, 0, 0), None, shape="cylinder", axis=(0, 0, 1), radius=rc, inside=inside)
        return wall, c, n, Domain((-0.012, -0.012, -4 * R), (0.012, 0.012, 0.02))
    if shape == "can_cap":                        # a closed can hit on its lid from inside
        theta, _ = _ring(10, 4, 0)
        ring = 0.002 * (1 + np.arange(COUNT) // 10)
        c = ring[:, None] * _radial(theta) + 0.01 * up
        n = np.tile(-up, (COUNT, 1))
        wall = Wall((0, 0, 0), None, shape="cylinder", axis=(0, 0, 1), radius=0.01, z_range=(0.0, 0.01),
                    caps=(True, True))
        return wall, c, n, Domain((-0.012, -0.012, -0.002), (0.012, 0.012, 0.012))
    if shape == "cylinder_rim":                   # the edge of an open finite tube, from outside, at 45 degrees
        theta, _ = _ring(COUNT, 1, 0)
        c = 0.012 * _radial(theta) + 0.004 * up
        n = (_radial(theta) + up) / math.sqrt(2)
        wall = Wall((0, 0, 0), None, shape="cylinder", axis=(0, 0, 1), radius=0.012, z_range=(0.0, 0.004))
        return wall, c, n, Domain((-0.014, -0.014, -0.002), (0.014, 0.014, 0.008))
    if shape == "cone":                           # a hopper's inner surface
        z0, r0, z1, r1 = 0.0, 0.002, 0.012, 0.008
        theta, _ = _ring(8, 5, 0)
        s = 0.2 + 0.15 * (np.arange(COUNT) // 8)
        rho, z = r0 + s * (r1 - r0), z0 + s * (z1 - z0)
        length = math.hypot(r1 - r0, z1 - z0)
        c = rho[:, None] * _radial(theta) + z[:, None] * up
        n = (-(z1 - z0) * _radial(theta) + (r1 - r0) * up) / length
        wall = Wall((0, 0, 0), None, shape="cone", axis=(0, 0, 1), radii=(r0, r1), z_range=(z0, z1))
        return wall, c, n, Domain((-0.01, -0.01, -0.002), (0.01, 0.01, 0.016))
    if shape == "hole_rim":                       # an orifice's rim, from above and inside the hole
        theta, _ = _ring(COUNT, 1, 0)
        c = 0.012 * _radial(theta) + 0.002 * up
        n = (-_radial(theta) + up) / math.sqrt(2)
        wall = Wall((0, 0, 0.002), (0, 0, 1), hole_radius=0.012)
        return wall, c, n, Domain((-0.014, -0.014, -0.004), (0.014, 0.014, 0.008))
    if shape == "slot_edge":                      # a slot's long edge
        x = np.linspace(-0.03, 0.03, COUNT)
        c = np.column_stack([x, np.full(COUNT, 0.002), np.zeros(COUNT)])
        n = np.tile(np.array([0.0, -1.0, 1.0]) / math.sqrt(2), (COUNT, 1))
        wall = Wall((0, 0, 0), (0, 0, 1), slot=((1, 0, 0), 0.035, 0.002))
        return wall, c, n, Domain((-0.04, -0.006, -0.004), (0.04, 0.006, 0.006))
    raise ValueError(shape)


def impact_scene(shape, div=50):
    """Spheres along the surface normals, each first touching at its own phase of a step."""
    wall, c, n, domain = _targets(shape)
    dt = contact_time(K, 2 * beta_from_restitution(E) * math.sqrt(M * K), M) / div
    phase = (np.arange(COUNT) + 0.5) / COUNT
    pos = c + n * (R + (1.0 + phase) * V * dt)[:, None]
    mat = Material(density=RHO, k=K, restitution=E)
    return Scene(Particles(position=pos, radius=R, velocity=-V * n), materials=[mat], walls=[wall], domain=domain,
                 dt=dt, options=Options(precision="float64"))


def collide(scene, backend="numpy"):
    """(restitution, contact time, largest overlap) of each impact, read as the phase scans read them."""
    def wall_overlap(sim):
        st = sim.state()
        return sim.model.walls.overlap(0, st["position"], st["radius"], st["time"])
    return phase_scan_collide(scene, False, backend, wall_overlap)[:3]


SHAPES = ["cylinder_inside", "cylinder_outside", "can_cap", "cylinder_rim", "cone", "hole_rim", "slot_edge"]


def _check(rest, tc, peak):
    tc0, peak0 = analytic(E, M, V)
    assert np.abs(rest / E - 1).max() <= 1e-3, np.abs(rest / E - 1).max()
    assert np.abs(tc / tc0 - 1).max() <= 2e-3, np.abs(tc / tc0 - 1).max()
    assert np.abs(peak / peak0 - 1).max() <= 2e-3, np.abs(peak / peak0 - 1).max()


@pytest.mark.parametrize("shape", SHAPES)
def test_head_on_impact_on_each_shape(shape):
    _check(*collide(impact_scene(shape)))


@pytest.mark.gpu
@pytest.mark.parametrize("shape", ["cylinder_inside", "cone", "hole_rim", "slot_edge"])
def test_head_on_impact_on_each_shape_cuda(gpu, shape):
    """The kernels' wall geometry (on the CPU stand-in where PYDEM_FAKE_CUPY=1) gives the same impacts."""
    _check(*collide(impact_scene(shape), backend="cuda"))
