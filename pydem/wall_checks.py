"""Validation of a scene's walls: shape fields, orifices, motion (config.validate_scene calls it).

Each rule raises ConfigError naming the field, the value and the rule. Where particles start against
the walls is checked with the wall geometry itself (`placement_overlaps`), so every shape follows one
rule: no particle may start overlapping a wall by more than the overlap tolerance.
"""
from __future__ import annotations

import math

import numpy as np

from .errors import ConfigError
from .field_checks import number, vector3

WALL_SHAPES = ("plane", "cylinder", "cone")


def _z_range(field: str, z) -> tuple:
    if z is None or len(z) != 2 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in z) \
            or not z[0] < z[1]:
        raise ConfigError(field, z, "must be two finite heights z0 < z1 along the axis from point")
    return float(z[0]), float(z[1])


def check_walls(scene) -> None:
    nmat = len(scene.materials)
    planes = []                               # (unit normal, offset) of the plain planes so far
    for i, w in enumerate(scene.walls):
        at = f"walls[{i}]"
        if w.shape not in WALL_SHAPES:
            raise ConfigError(f"{at}.shape", w.shape, f"must be one of {WALL_SHAPES}")
        pt = vector3(f"{at}.point", w.point)
        if not (isinstance(w.material, (int, np.integer)) and 0 <= w.material < nmat):
            raise ConfigError(f"{at}.material", w.material, f"must be a material index in [0, {nmat})")
        if w.shape == "plane":
            unit = _check_plane(scene, i, w, pt)
            if w.hole_radius is None and w.slot is None:
                _check_duplicate(i, w, unit, pt, planes)
                planes.append((unit, float(unit @ pt)))
        else:
            _check_axisymmetric(scene, i, w)
        _check_motion(i, w)


def _check_plane(scene, i: int, w, pt) -> np.ndarray:
    at = f"walls[{i}]"
    n = vector3(f"{at}.normal", w.normal, nonzero=True)
    unit = n / np.linalg.norm(n)
    for key in ("axis", "radius", "radii", "z_range"):
        if getattr(w, key) is not None:
            raise ConfigError(f"{at}.{key}", getattr(w, key), "is a cylinder or cone key; a plane has none")
    for ax in range(3):
        if scene.domain.periodic[ax] and abs(unit[ax]) > 1e-12:
            raise ConfigError(f"{at}.normal", w.normal, f"has a component along the periodic axis "
                              f"{'xyz'[ax]}: a plane tilted across a periodic axis is not periodic (its "
                              f"images do not meet at the boundary); tilt it about that axis instead")
    if w.hole_radius is not None and w.slot is not None:
        raise ConfigError(f"{at}.slot", w.slot, "a plate has one orifice: give hole_radius or slot, not both")
    rim = None
    if w.hole_radius is not None:
        r = number(f"{at}.hole_radius", w.hole_radius)
        u = np.cross(unit, [1.0, 0, 0] if abs(unit[0]) < 0.9 else [0, 1.0, 0])
        u /= np.linalg.norm(u)
        v = np.cross(unit, u)
        ang = np.linspace(0, 2 * np.pi, 64, endpoint=False)
        rim = pt + r * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v)
        field, value = f"{at}.hole_radius", w.hole_radius
    if w.slot is not None:
        if len(w.slot) != 3:
            raise ConfigError(f"{at}.slot", w.slot, "must be (direction, half_length, half_width)")
        u = vector3(f"{at}.slot.direction", w.slot[0], nonzero=True)
        u = u - (u @ unit) * unit
        if np.linalg.norm(u) < 1e-9 * np.linalg.norm(w.slot[0]):
            raise ConfigError(f"{at}.slot.direction", w.slot[0], "must not be along the plate's normal")
        u /= np.linalg.norm(u)
        v = np.cross(unit, u)
        a, b = number(f"{at}.slot.half_length", w.slot[1]), number(f"{at}.slot.half_width", w.slot[2])
        rim = np.array([pt + sa * a * u + sb * b * v for sa in (-1, 1) for sb in (-1, 1)])
        field, value = f"{at}.slot", w.slot
    if rim is not None:
        lo, hi = np.asarray(scene.domain.lo, float), np.asarray(scene.domain.hi, float)
        span = 1e-9 * (hi - lo)
        if np.any(rim < lo - span) or np.any(rim > hi + span):
            raise ConfigError(field, value, "the orifice is larger than its plate: it must lie inside the domain")
    return unit


def _check_duplicate(i: int, w, unit, pt, planes) -> None:
    for j, (u, off) in enumerate(planes):
        if np.allclose(u, unit, rtol=0, atol=1e-12) and math.isclose(off, unit @ pt, rel_tol=1e-12, abs_tol=1e-15):
            raise ConfigError(f"walls[{i}]", (tuple(w.point), tuple(w.normal)), f"is the plane of walls[{j}] "
                              "again (a domain.box_walls wall and a [[walls]] entry?): two walls there would "
                              "double the contact stiffness")


def _check_axisymmetric(scene, i: int, w) -> None:
    at = f"walls[{i}]"
    vector3(f"{at}.axis", w.axis, nonzero=True)
    if w.hole_radius is not None or w.slot is not None:
        raise ConfigError(f"{at}.hole_radius" if w.hole_radius is not None else f"{at}.slot",
                          w.hole_radius if w.hole_radius is not None else w.slot, "an orifice is a plane's key")
    if w.shape == "cylinder":
        number(f"{at}.radius", w.radius)
        if w.radii is not None:
            raise ConfigError(f"{at}.radii", w.radii, "is a cone key; a cylinder has one radius")
        if w.z_range is not None:
            _z_range(f"{at}.z_range", w.z_range)
        if len(w.caps) != 2 or not all(isinstance(c, (bool, np.bool_)) for c in w.caps):
            raise ConfigError(f"{at}.caps", w.caps, "must be two booleans (an end disc at z0, at z1)")
        if any(w.caps) and w.z_range is None:
            raise ConfigError(f"{at}.caps", w.caps, "end discs need a finite cylinder (z_range)")
        if not isinstance(w.inside, (bool, np.bool_)):
            raise ConfigError(f"{at}.inside", w.inside, "must be a boolean")
    else:
        if w.radius is not None:
            raise ConfigError(f"{at}.radius", w.radius, "a cone takes radii = [r0, r1] at z_range = [z0, z1]")
        _z_range(f"{at}.z_range", w.z_range)
        r = w.radii
        if r is None or len(r) != 2 or not all(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in r) \
                or max(r) <= 0:
            raise ConfigError(f"{at}.radii", r, "must be two finite radii >= 0, not both 0")


def _check_motion(i: int, w) -> None:
    at = f"walls[{i}]"
    prev = -math.inf
    for k, seg in enumerate(w.motion):
        s = seg.start
        if not (isinstance(s, (int, float)) and math.isfinite(s) and s >= 0 and s > prev):
            raise ConfigError(f"{at}.motion[{k}].start", s, "must be a finite time >= 0, later than the segment before")
        prev = s
        vector3(f"{at}.motion[{k}].velocity", seg.velocity)
        om = seg.angular_velocity
        if not (isinstance(om, (int, float)) and math.isfinite(om)):
            raise ConfigError(f"{at}.motion[{k}].angular_velocity", om, "must be a finite number [rad/s]")
        if om != 0 and w.slot is not None:
            raise ConfigError(f"{at}.motion[{k}].angular_velocity", om, "a plate with a slot cannot spin (a spin "
                              "about the normal would turn the slot; only round walls spin in place)")
    if w.until is not None and not (isinstance(w.until, (int, float)) and math.isfinite(w.until) and w.until > 0):
        raise ConfigError(f"{at}.until", w.until, "must be a finite time > 0 (when the wall is taken away)")


def check_wall_speeds(scene, skin: float) -> None:
    """A wall that moves more than half the skin in one step could pass particles the list does not
    hold (the same limit as a particle's path between neighbour checks)."""
    for i, w in enumerate(scene.walls):
        for k, seg in enumerate(w.motion):
            travel = float(np.linalg.norm(seg.velocity)) * scene.dt
            if travel > 0.5 * skin:
                raise ConfigError(f"walls[{i}].motion[{k}].velocity", seg.velocity,
                                  f"moves the wall {travel:.3g} m a step (dt = {scene.dt:.3g} s), more than half "
                                  f"the neighbour skin ({skin:.3g} m); use a smaller dt or a larger run.skin")
