"""Exact volume of a sphere inside an axis-aligned box, vectorised over spheres.

V(sphere ∩ box) = ∫ A(z) dz, where A(z) is the area of the disk of radius rho(z) = sqrt(R² - z²) inside
the box's xy rectangle. A is closed-form (inclusion–exclusion of four disk–quadrant areas, each an
antiderivative of sqrt(rho² - x²)); the z integral runs over the pieces between A's breakpoints
(where rho(z) equals the distance to a box edge or corner) with 16-point Gauss–Legendre after a
smoothstep substitution that tames the square-root behaviour at the piece ends. Accuracy: ~1e-9 of
the sphere volume (tests/test_analysis.py checks caps, half and eighth spheres against formulas);
spheres wholly inside or outside are exact.
"""
from __future__ import annotations

import numpy as np

_U, _W = np.polynomial.legendre.leggauss(16)
_U = 0.5 * (_U + 1.0)
_W = 0.5 * _W
_S = 3 * _U ** 2 - 2 * _U ** 3           # smoothstep z(u) on [0, 1]
_DS = 6 * _U * (1 - _U) * _W             # dz/du times the weights


def _G(x, rho):
    """∫_0^x sqrt(rho² - t²) dt, x clipped to [-rho, rho]."""
    x = np.clip(x, -rho, rho)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(rho > 0, x / np.where(rho > 0, rho, 1), 0.0)
    return 0.5 * (x * np.sqrt(np.maximum(rho * rho - x * x, 0)) + rho * rho * np.arcsin(np.clip(ratio, -1, 1)))


def _H(u, v, rho):
    return _G(v, rho) - _G(np.minimum(u, v), rho)


def _quadrant(a, b, rho):
    """Area of the disk of radius rho (centre 0) with X >= a and Y >= b."""
    s = np.sqrt(np.maximum(rho * rho - b * b, 0))
    lo_s = np.clip(a, -s, s)
    pos = _H(lo_s, s, rho) - b * (s - lo_s)
    lo_r = np.clip(a, -rho, rho)
    neg = 2 * _H(lo_r, rho, rho) - (_H(lo_s, s, rho) + b * (s - lo_s))
    return np.where(b >= 0, pos, neg)


def disk_rect_area(x1, x2, y1, y2, rho):
    return (_quadrant(x1, y1, rho) - _quadrant(x2, y1, rho) - _quadrant(x1, y2, rho) + _quadrant(x2, y2, rho))


def sphere_box_volume(centre, radius, lo, hi) -> np.ndarray:
    """Volume of each sphere (centre (N, 3), radius (N,)) inside the box [lo, hi] (infinite bounds allowed)."""
    c = np.atleast_2d(np.asarray(centre, float))
    r = np.broadcast_to(np.asarray(radius, float), (len(c),)).copy()
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    rel_lo = np.clip(lo[None, :] - c, -2 * r[:, None], 2 * r[:, None])
    rel_hi = np.clip(hi[None, :] - c, -2 * r[:, None], 2 * r[:, None])
    full = 4.0 / 3.0 * np.pi * r ** 3
    inside = np.all(rel_lo <= -r[:, None], axis=1) & np.all(rel_hi >= r[:, None], axis=1)
    outside = np.any(rel_lo >= r[:, None], axis=1) | np.any(rel_hi <= -r[:, None], axis=1) | np.any(rel_hi <= rel_lo, axis=1)
    vol = np.where(inside, full, 0.0)
    cut = np.flatnonzero(~inside & ~outside)
    if len(cut) == 0:
        return vol
    R = r[cut]
    x1, y1, z1 = rel_lo[cut].T
    x2, y2, z2 = rel_hi[cut].T
    za, zb = np.maximum(z1, -R), np.minimum(z2, R)
    q = np.stack([x1 ** 2, x2 ** 2, y1 ** 2, y2 ** 2, x1 ** 2 + y1 ** 2, x1 ** 2 + y2 ** 2,
                  x2 ** 2 + y1 ** 2, x2 ** 2 + y2 ** 2], 1)
    zq = np.sqrt(np.maximum(R[:, None] ** 2 - q, 0))
    pts = np.concatenate([za[:, None], zb[:, None], zq, -zq], 1)
    pts = np.sort(np.clip(pts, za[:, None], zb[:, None]), axis=1)
    left, right = pts[:, :-1], pts[:, 1:]
    width = right - left                                           # (m, P)
    z = left[..., None] + width[..., None] * _S                    # (m, P, 8)
    rho = np.sqrt(np.maximum(R[:, None, None] ** 2 - z * z, 0))
    def per_slab(a):                    # one value a sphere, broadcast over its slabs and sample points
        return a[:, None, None]
    area = disk_rect_area(per_slab(x1), per_slab(x2), per_slab(y1), per_slab(y2), rho)
    vol[cut] = np.sum(area * width[..., None] * _DS, axis=(1, 2))
    return vol
