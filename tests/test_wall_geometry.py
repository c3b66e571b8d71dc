"""pydem/wall_geometry.py against brute force, and kernels/wall_geometry.cuh against it.

Each shape is described a second time here, independently of the row: as parametric patches (a box of
two parameters -> surface points) and a residual (how far a point is off the surface, from the shape's
own equation). The brute force takes the best point of a grid over every patch and refines it by a
compass search in the patch's parameters (a side: height and a periodic angle; a disc, ring or cone:
Cartesian coordinates across the axis; a plate: its own); the closed form must be no farther than any
surface point it finds, its point must be on the surface, and the search must get as close.
The device twin runs through the CPU emulation (g++ with tests/emu/cuda_shim.h, no FMA contraction) and
must agree bit for bit; nvcc builds it to PTX with every kind and with none.
"""
from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from pydem import wall_geometry as wg
from pydem.backends import kernel_loader as kl

NVCC = shutil.which("nvcc")
GXX = shutil.which("g++")
INF = np.inf

# Worst errors allowed, relative to the shape's size plus the centre's distance from it (the rounding
# of coordinates grows with both). The closed form is exact: only its rounding (~1e-16) may put it past
# a surface point the search found, or its point off the surface. The search is only a lower bar: it
# stops after a fixed number of halvings, ~1e-10 short of the optimum at worst (an edge seen from 1e3
# sizes away, a point 1e-9 off a cone), so SEARCH_GAP checks that it got there, not the closed form.
CLOSED_FORM_SLACK = 1e-13
SEARCH_GAP = 1e-9
ON_SURFACE = 1e-13


# ---- the shapes, described independently of pydem.wall_geometry ------------------------------------
def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _frame(axis):
    """Two unit vectors completing `axis` to an orthonormal frame (Gram-Schmidt on x or y)."""
    a = _unit(axis)
    seed = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = _unit(seed - (seed @ a) * a)
    return a, e1, np.cross(a, e1)


def _finite_span(lo, hi, width):
    """[lo, hi] with an infinite end cut to `width` from the other (both infinite: centred on 0)."""
    if lo == -INF and hi == INF:
        return -width / 2, width / 2
    return (hi - width if lo == -INF else lo), (lo + width if hi == INF else hi)


class Axisymmetric:
    """A surface of revolution about the line p + z a: generating segments (r_a, z_a, r_b, z_b) of the
    (r, z) half-plane; a z of +-inf (an infinite end, along a constant r) is cut to the centres' reach."""

    def __init__(self, p, axis, segments, size, signed_inside=None):
        self.p = np.asarray(p, float)
        self.a, self.e1, self.e2 = _frame(axis)
        self.segments, self.size, self.signed_inside = segments, size, signed_inside
        self.signed = signed_inside is not None

    def rz(self, q):
        d = q - self.p
        z = d @ self.a
        return np.linalg.norm(np.cross(d, self.a), axis=-1), z

    def surface(self, r, z, phi):
        ring = np.cos(phi)[..., None] * self.e1 + np.sin(phi)[..., None] * self.e2
        return self.p + z[..., None] * self.a + r[..., None] * ring

    def patches(self, x):
        rx, zx = self.rz(x)
        reach = (zx.min() - 2 * self.size, zx.max() + 2 * self.size)
        out = []
        for ra, za, rb, zb in self.segments:
            if ra == rb:                         # a side: (height, angle), an infinite end cut to the centres' reach
                out.append(self._side(ra, max(za, reach[0]), min(zb, reach[1])))
            elif rb == INF:                      # the hole plate's ray: a near patch and one to the centres' reach
                far = max(rx.max(), ra) + 2 * self.size
                out += [self._graph(ra, za, r1, za) for r1 in (ra + 3 * self.size, far)]
            else:
                out.append(self._graph(ra, za, rb, zb))
        return out

    def _side(self, r, za, zb):
        def at(s, phi):
            return self.surface(np.full_like(s, r), za + s * (zb - za), phi), 0.0
        return at, (0.0, 0.0), (1.0, 2 * np.pi), (True, False)      # s clipped to [0, 1], the angle periodic

    def _graph(self, ra, za, rb, zb):
        """A disc, ring or cone side over Cartesian (u, v) across the axis, the radius clipped to
        [ra, rb] (or back): no polar parameter, so no point (a disc's centre, an apex) where the angle
        is lost. Beyond the clip the point stays on the edge; the distance past it is returned too (the
        search adds its square, so no flat stretch holds it there)."""
        lo_r, hi_r = min(ra, rb), max(ra, rb)

        def at(u, v):
            w = np.hypot(u, v)
            r = np.clip(w, lo_r, hi_r)
            safe = np.where(w > 0, w, 1.0)
            cu, cv = np.where(w > 0, u / safe, 1.0), np.where(w > 0, v / safe, 0.0)
            z = za + (r - ra) / (rb - ra) * (zb - za)
            ring = cu[..., None] * self.e1 + cv[..., None] * self.e2
            return self.p + z[..., None] * self.a + r[..., None] * ring, w - r
        return at, (-hi_r, -hi_r), (hi_r, hi_r), (True, True)

    def residual(self, q):
        r, z = self.rz(q)
        best = np.full(len(q), INF)
        for ra, za, rb, zb in self.segments:
            if za == zb:                     # a flat ring or disc (r from ra to rb, maybe infinite)
                off = np.abs(z - za) + np.maximum(0, ra - r) + np.maximum(0, r - rb)
            elif ra == rb:                   # a cylinder's side (z maybe infinite)
                off = np.abs(r - ra) + np.maximum(0, za - z) + np.maximum(0, z - zb)
            else:                            # a cone's side: the point's own segment parameter
                s = np.clip(((r - ra) * (rb - ra) + (z - za) * (zb - za)) / ((rb - ra) ** 2 + (zb - za) ** 2), 0, 1)
                off = np.hypot(r - (ra + s * (rb - ra)), z - (za + s * (zb - za)))
            best = np.minimum(best, off)
        return best

    def side(self, x):
        """+1 where a signed (infinite) cylinder puts the domain, -1 behind it."""
        r, _ = self.rz(x)
        return np.where((r < self.segments[0][0]) == self.signed_inside, 1.0, -1.0)

    def rims(self):
        """(r, z) of every finite segment end: the rims, and an apex or a cap's centre (radius 0)."""
        ends = [(s[0], s[1]) for s in self.segments] + [(s[2], s[3]) for s in self.segments]
        return [(r, z) for r, z in ends if np.isfinite(r) and np.isfinite(z)]

    def features(self, rng, n):
        """n points exactly on the surface and n on its rims (random angles)."""
        seg = rng.integers(len(self.segments), size=n)
        s, phi = rng.uniform(0, 1, n), rng.uniform(0, 2 * np.pi, n)
        r = np.empty(n)
        z = np.empty(n)
        for k, (ra, za, rb, zb) in enumerate(self.segments):
            ra, rb = _finite_span(ra, rb, 3 * self.size)
            za, zb = _finite_span(za, zb, 3 * self.size)
            pick = seg == k
            r[pick], z[pick] = ra + s[pick] * (rb - ra), za + s[pick] * (zb - za)
        rims = self.rims()
        if not rims:                         # (an infinite cylinder has none)
            return self.surface(r, z, phi), self.surface(r, z, phi)
        which = rng.integers(len(rims), size=n)
        rr, rz = np.array([rims[k][0] for k in which]), np.array([rims[k][1] for k in which])
        return self.surface(r, z, phi), self.surface(rr, rz, rng.uniform(0, 2 * np.pi, n))

    def axis_points(self, rng, n):
        zs = [z for seg in self.segments for z in (seg[1], seg[3]) if np.isfinite(z)] or [0.0]
        z = rng.uniform(min(zs) - 2 * self.size, max(zs) + 2 * self.size, n)
        return self.p + z[:, None] * self.a


class Flat:
    """A plane through p with normal n (no hole: a plane wall, signed), or a plate with the open
    rectangle |s| < half_u, |t| < half_v cut out (s, t along u and v = n x u)."""

    def __init__(self, p, normal, size, u=None, half_u=None, half_v=None):
        self.p, self.n, self.size = np.asarray(p, float), _unit(normal), size
        self.u = _unit(u) if u is not None else _frame(normal)[1]
        self.v = np.cross(self.n, self.u)
        self.half = None if half_u is None else (half_u, half_v)
        self.signed = self.half is None

    def stu(self, q):
        d = q - self.p
        return d @ self.u, d @ self.v, d @ self.n

    def patches(self, x):
        s, t, _ = self.stu(x)
        far = max(np.abs(s).max(), np.abs(t).max()) + 2 * self.size
        out = []
        for reach in (3 * self.size, far):
            if self.half is None:
                boxes = [((-reach, -reach), (reach, reach))]
            else:
                hu, hv = self.half
                boxes = [((-reach, -reach), (-hu, reach)), ((hu, -reach), (reach, reach)),
                         ((-hu, -reach), (hu, -hv)), ((-hu, hv), (hu, reach))]
            out += [(self._at, lo, hi, (True, True)) for lo, hi in boxes]
        return out

    def _at(self, s, t):
        return self.p + s[..., None] * self.u + t[..., None] * self.v, 0.0

    def residual(self, q):
        s, t, h = self.stu(q)
        if self.half is None:
            return np.abs(h)
        return np.abs(h) + np.maximum(0, np.minimum(self.half[0] - np.abs(s), self.half[1] - np.abs(t)))

    def side(self, x):
        return np.sign(self.stu(x)[2])

    def features(self, rng, n):
        """n points exactly on the surface and n on the rectangle's edges (an eighth at its corners)."""
        s, t = rng.uniform(-3 * self.size, 3 * self.size, (2, n))
        if self.half is None:
            return self._at(s, t)[0], self._at(s, t)[0]
        hu, hv = self.half
        s = np.where((np.abs(s) < hu) & (np.abs(t) < hv), hu, s)      # (one over the hole: onto an edge)
        along = rng.uniform(-1, 1, n)
        along[: n // 8] = np.sign(along[: n // 8])
        on_u_edge = rng.random(n) < 0.5                                # t = +-hv, or s = +-hu
        side = np.where(rng.random(n) < 0.5, -1.0, 1.0)
        es = np.where(on_u_edge, along * hu, side * hu)
        et = np.where(on_u_edge, side * hv, along * hv)
        return self._at(s, t)[0], self._at(es, et)[0]

    def axis_points(self, rng, n):
        return self.p + rng.uniform(-2, 2, n)[:, None] * self.size * self.n


def _shapes():
    """name -> (row, independent description)."""
    c1, t1 = (0.1, -0.2, 0.3), (1.0, 2.0, 2.0)
    c2, t2 = (0.3, 0.1, -0.2), (1.0, -1.0, 0.5)
    z = (0.0, 0.0, 1.0)
    out = {
        "plane": (wg.pack_plane(c1, t1), Flat(c1, t1, 1.0)),
        "hole-plate-z": (wg.pack_hole_plate((0, 0, 0), z, 0.5), Axisymmetric((0, 0, 0), z, [(0.5, 0, INF, 0)], 0.5)),
        "hole-plate-tilted": (wg.pack_hole_plate(c2, t2, 0.25), Axisymmetric(c2, t2, [(0.25, 0, INF, 0)], 0.25)),
        "slot-plate-z": (wg.pack_slot_plate((0, 0, 0), z, (1, 0, 0), 0.4, 0.15),
                         Flat((0, 0, 0), z, 0.4, (1, 0, 0), 0.4, 0.15)),
        "slot-plate-tilted": (wg.pack_slot_plate(c1, (0, 1, 1), (0, 1, -1), 0.3, 0.6),
                              Flat(c1, (0, 1, 1), 0.6, (0, 1, -1), 0.3, 0.6)),
    }
    # cylinders: (point, axis, radius, z0, z1, cap0, cap1, inside); the description's segments: the side, caps
    for name, (p, a, r, z0, z1, cap0, cap1, inside) in {
        "cylinder-infinite-inside": ((0, 0, 0), z, 0.5, -INF, INF, False, False, True),
        "cylinder-infinite-outside": (c2, (1, 1, 1), 0.3, -INF, INF, False, False, False),
        "cylinder-open": (c1, t1, 0.4, -0.5, 0.7, False, False, True),
        "cylinder-cap0": (c2, t2, 0.4, 0.1, 0.9, True, False, True),
        "cylinder-cap1": (c2, (0, 1, 0), 0.6, -0.3, 0.2, False, True, False),
        "cylinder-two-caps": ((0, 0, 0), z, 0.5, -0.25, 0.75, True, True, True),
        "cylinder-half-infinite-cap": (c1, t2, 0.3, -INF, 0.4, False, True, True),
        "cylinder-half-infinite-open": ((0, 0, 0), z, 0.3, 0.2, INF, False, False, True),
    }.items():
        segments = [(r, z0, r, z1)] + ([(0.0, z0, r, z0)] if cap0 else []) + ([(0.0, z1, r, z1)] if cap1 else [])
        signed = inside if np.isinf(z0) and np.isinf(z1) else None
        out[name] = (wg.pack_cylinder(p, a, r, z0, z1, cap0, cap1, inside), Axisymmetric(p, a, segments, r, signed))
    # cones: (point, axis, z0, r0, z1, r1)
    for name, (p, a, z0, r0, z1, r1) in {
        "cone-widening": (c1, t2, -0.2, 0.1, 0.5, 0.6),
        "cone-narrowing": ((0, 0, 0), z, 0.0, 0.5, 0.4, 0.2),
        "cone-apex": (c2, (1, 1, 0), 0.0, 0.0, 0.6, 0.4),
        "cone-upside-down-hopper": ((0, 0, 0), z, 0.8, 0.6, 0.1, 0.05),       # given top first: same surface
    }.items():
        seg = (r0, z0, r1, z1) if z0 < z1 else (r1, z1, r0, z0)
        out[name] = (wg.pack_cone(p, a, z0, r0, z1, r1), Axisymmetric(p, a, [seg], max(r0, r1, abs(z1 - z0))))
    return out


SHAPES = _shapes()


def centres(shape, rng, n=1500):
    """Centres about the shape: in a box around it, near its surface and rims (offsets from 1e-1 to 1e-9
    of its size), exactly on its surface and rims, on its axis, and far away (1e3 sizes)."""
    k = n // 8               # 4k near the surface and rims, k on each, k on the axis, k/2 far, the rest in the box
    surface, rims = shape.features(rng, 2 * k)
    core = np.concatenate([surface, rims])
    lo, hi = core.min(axis=0) - shape.size, core.max(axis=0) + shape.size
    scale = shape.size * 10.0 ** rng.uniform(-9, -1, (4 * k, 1))
    near = core + scale * rng.normal(size=core.shape)
    far = core.mean(axis=0) + 1e3 * shape.size * np.array([_unit(v) for v in rng.normal(size=(k // 2, 3))])
    box = rng.uniform(lo, hi, (n - 7 * k - k // 2, 3))
    return np.concatenate([box, near, surface[:k], rims[:k], shape.axis_points(rng, k), far])


# ---- the brute force ------------------------------------------------------------------------------------
def brute_force(patches, x, grid=32, keep=1, rounds=90):
    """The least distance from each centre to any point of the patches (a grid, then a compass search
    from each centre's `keep` best grid points): a distance to a real surface point, so never below
    the true one. A patch maps (u, v) -> (points, how far (u, v) lies past the patch's clip)."""
    best = np.full(len(x), INF)
    for at, lo, hi, clipped in patches:
        # cell centres: a grid row on an edge of the box may be one point (r = 0 of a disc, a cone's
        # apex) whose every angle ties, and a search from there cannot tell which way to leave it
        us, vs = (lo[k] + (hi[k] - lo[k]) * (np.arange(grid) + 0.5) / grid for k in (0, 1))
        gu, gv = (g.ravel() for g in np.meshgrid(us, vs, indexing="ij"))
        pts, past = at(gu, gv)
        d2 = (x * x).sum(1)[:, None] - 2 * x @ pts.T + ((pts * pts).sum(1) + np.square(past))[None, :]
        start = np.argpartition(d2, keep, axis=1)[:, :keep]
        step = np.array([us[1] - us[0], vs[1] - vs[0]])
        u, v = _compass(at, x, gu[start], gv[start], step, lo, hi, clipped, rounds)
        best = np.minimum(best, np.linalg.norm(x[:, None, :] - at(u, v)[0], axis=2).min(axis=1))
    return best


OFFSETS = np.array([(0, 0)] + [(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1) if (i, j) != (0, 0)], float)


def _compass(at, x, u, v, step, lo, hi, clipped, rounds):
    """Move each (u, v) to the best of its 3 x 3 stencil; halve a stencil whose centre is best."""
    su, sv = np.full(u.shape, step[0]), np.full(u.shape, step[1])
    for _ in range(rounds):
        cu = u[..., None] + su[..., None] * OFFSETS[:, 0]
        cv = v[..., None] + sv[..., None] * OFFSETS[:, 1]
        if clipped[0]:
            cu = np.clip(cu, lo[0], hi[0])
        if clipped[1]:
            cv = np.clip(cv, lo[1], hi[1])
        pts, past = at(cu, cv)
        d2 = ((x[:, None, None, :] - pts) ** 2).sum(-1) + np.square(past)
        j = np.argmin(d2, axis=-1)               # the centre (index 0) wins ties: it then halves
        u = np.take_along_axis(cu, j[..., None], -1)[..., 0]
        v = np.take_along_axis(cv, j[..., None], -1)[..., 0]
        su, sv = np.where(j == 0, su / 2, su), np.where(j == 0, sv / 2, sv)
    return u, v


# ---- host: closed form against brute force ----------------------------------------------------------------
def _errors(row, shape, x):
    """The worst errors (relative to size + distance) of closest() at centres x."""
    dist, normal, point = wg.closest(row, x)
    assert np.all(np.isfinite(dist)) and np.all(np.isfinite(normal)) and np.all(np.isfinite(point))
    unsigned = np.abs(dist)
    scale = shape.size + unsigned
    found = brute_force(shape.patches(x), x)
    errors = {
        "past the brute force": float(((unsigned - found) / scale).max()),
        "brute force short": float(((found - unsigned) / scale).max()),
        "off the surface": float((shape.residual(point) / scale).max()),
        "not unit": float(np.abs(np.linalg.norm(normal, axis=1) - 1).max()),
        "x - point != dist normal": float((np.linalg.norm(x - point - dist[:, None] * normal, axis=1) / scale).max()),
    }
    if shape.signed:
        off = unsigned > 1e-12 * shape.size          # (a centre on the surface has no side)
        errors["wrong side"] = float(np.any(np.sign(dist[off]) != shape.side(x[off])))
    else:
        errors["negative"] = float(np.any(dist < 0))
    return errors


LIMITS = {"past the brute force": CLOSED_FORM_SLACK, "brute force short": SEARCH_GAP, "off the surface": ON_SURFACE,
          "not unit": 1e-15, "x - point != dist normal": ON_SURFACE, "wrong side": 0.0, "negative": 0.0}


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_closest_matches_brute_force(name):
    row, shape = SHAPES[name]
    x = centres(shape, np.random.default_rng(sum(map(ord, name))))
    errors = _errors(row, shape, x)
    print(name, {k: f"{v:.1e}" for k, v in errors.items()})
    bad = {k: v for k, v in errors.items() if v > LIMITS[k]}
    assert not bad, f"{name}: {bad} (limits {LIMITS})"


# ---- host: the degenerate centres, exactly -------------------------------------------------------------
Z = (0.0, 0.0, 1.0)
E1_OF_Z = np.array([0.0, 1.0, 0.0])        # the rows' e1 for the axis z: z x (x, the first least-aligned axis)
DEGENERATE = {   # row, centre, dist, normal (exact: every number here is a sum of representable ones)
    "hole plate, on the axis over the hole": (wg.pack_hole_plate((0, 0, 0), Z, 0.5), (0, 0, 0.3), np.hypot(0.5, 0.3),
                                              (-0.5 * E1_OF_Z + (0, 0, 0.3)) / np.hypot(0.5, 0.3)),
    "hole plate, at the hole's centre": (wg.pack_hole_plate((0, 0, 0), Z, 0.5), (0, 0, 0), 0.5, -E1_OF_Z),
    "hole plate, on the plate": (wg.pack_hole_plate((0, 0, 0), Z, 0.5), (1, 0, 0), 0.0, Z),
    "hole plate, on the rim": (wg.pack_hole_plate((0, 0, 0), Z, 0.5), (0.5, 0, 0), 0.0, Z),
    "slot plate, on an edge": (wg.pack_slot_plate((0, 0, 0), Z, (1, 0, 0), 0.4, 0.15), (0.4, 0.1, 0), 0.0, Z),
    "slot plate, at a corner": (wg.pack_slot_plate((0, 0, 0), Z, (1, 0, 0), 0.4, 0.15), (-0.4, 0.15, 0), 0.0, Z),
    "slot plate, at the hole's centre": (wg.pack_slot_plate((0, 0, 0), Z, (1, 0, 0), 0.4, 0.15), (0, 0, 0), 0.15,
                                         (0, -1, 0)),
    "infinite cylinder inside, on the axis": (wg.pack_cylinder((0, 0, 0), Z, 0.5, -INF, INF), (0, 0, 7), 0.5,
                                              -E1_OF_Z),
    "infinite cylinder outside, on the axis": (wg.pack_cylinder((0, 0, 0), Z, 0.5, -INF, INF, inside=False),
                                               (0, 0, 7), -0.5, E1_OF_Z),
    "infinite cylinder, on the side": (wg.pack_cylinder((0, 0, 0), Z, 0.5, -INF, INF), (0.5, 0, 3), 0.0, (-1, 0, 0)),
    "capped cylinder, on the side": (wg.pack_cylinder((0, 0, 0), Z, 0.5, -0.25, 0.75, True, True), (0.5, 0, 0.25),
                                     0.0, (1, 0, 0)),
    "capped cylinder, on cap0": (wg.pack_cylinder((0, 0, 0), Z, 0.5, -0.25, 0.75, True, True), (0.25, 0, -0.25),
                                 0.0, (0, 0, -1)),
    "capped cylinder, on cap1 and the axis": (wg.pack_cylinder((0, 0, 0), Z, 0.5, -0.25, 0.75, True, True),
                                              (0, 0, 0.75), 0.0, (0, 0, 1)),
    "capped cylinder, on a rim (the side wins the tie)": (wg.pack_cylinder((0, 0, 0), Z, 0.5, -0.25, 0.75, True, True),
                                                          (0.5, 0, 0.75), 0.0, (1, 0, 0)),
    "capped cylinder, at the centre": (wg.pack_cylinder((0, 0, 0), Z, 0.5, -0.5, 0.5, True, True), (0, 0, 0), 0.5,
                                       -E1_OF_Z),
    "open cylinder, on the axis past its end": (wg.pack_cylinder((0, 0, 0), Z, 0.5, -0.25, 0.75), (0, 0, 1.75),
                                                np.hypot(0.5, 1.0), (-0.5 * E1_OF_Z + (0, 0, 1.0)) / np.hypot(0.5, 1.0)),
    "cone, on its rim": (wg.pack_cone((0, 0, 0), Z, 0.0, 0.5, 0.4, 0.2), (0.5, 0, 0), 0.0, (0.8, 0, 0.6)),
    "cone, at its apex": (wg.pack_cone((0, 0, 0), Z, 0.0, 0.0, 0.4, 0.3), (0, 0, 0), 0.0, 0.8 * E1_OF_Z + (0, 0, -0.6)),
    "cone, on the axis inside": (wg.pack_cone((0, 0, 0), Z, 0.0, 0.0, 0.4, 0.3), (0, 0, 0.25), 0.15,
                                 -0.8 * E1_OF_Z + (0, 0, 0.6)),
}


@pytest.mark.parametrize("case", sorted(DEGENERATE))
def test_degenerate_centres(case):
    """On the axis the fixed direction e1 of the row is taken; on the surface (dist 0) the surface
    normal there. Both finite, unit, the same every call."""
    row, x, want_dist, want_normal = DEGENERATE[case]
    dist, normal, point = wg.closest(row, np.array([x], float))
    assert np.all(np.isfinite(dist)) and np.all(np.isfinite(normal)) and np.all(np.isfinite(point))
    np.testing.assert_allclose(dist, [want_dist], rtol=0, atol=1e-15)
    np.testing.assert_allclose(normal[0], want_normal, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.asarray(x) - point[0], dist[0] * normal[0], rtol=0, atol=1e-15)
    again = wg.closest(row, np.array([x], float))
    assert all(np.array_equal(a, b) for a, b in zip(again, (dist, normal, point)))


# ---- host: packing ---------------------------------------------------------------------------------------
def test_rows_are_fixed_width_finite_with_orthonormal_frames():
    for name, (row, _) in SHAPES.items():
        assert row.shape == (wg.ROW_WIDTH,) and np.all(np.isfinite(row)), name
        frame = row[4:13].reshape(3, 3)
        if int(row[0]) == wg.PLANE:
            assert np.linalg.norm(frame[0]) == pytest.approx(1, abs=1e-15) and not frame[1:].any()
        else:
            np.testing.assert_allclose(frame @ frame.T, np.eye(3), atol=1e-15, err_msg=name)
            np.testing.assert_allclose(np.cross(frame[0], frame[1]), frame[2], atol=1e-15, err_msg=name)
    cone = SHAPES["cone-upside-down-hopper"][0]            # given top first, stored lowest first
    assert tuple(cone[13:17]) == (0.05, 0.1, 0.8, 0.6)
    cyl = SHAPES["cylinder-half-infinite-cap"][0]
    assert tuple(cyl[14:19]) == (0.0, 0.4, wg.END_INFINITE, wg.END_CAP, 1.0)


O = (0.0, 0.0, 0.0)
BAD_INPUTS = [     # (the field the message must name, the call)
    ("normal", lambda: wg.pack_plane(O, (0, 0, 0))),
    ("point", lambda: wg.pack_plane((0, 0, np.nan), Z)),
    ("centre", lambda: wg.pack_hole_plate((0, 0), Z, 1.0)),
    ("radius", lambda: wg.pack_hole_plate(O, Z, 0.0)),
    ("u_dir", lambda: wg.pack_slot_plate(O, Z, (1, 0, 0.1), 1.0, 1.0)),
    ("half_u", lambda: wg.pack_slot_plate(O, Z, (1, 0, 0), "wide", 1.0)),
    ("half_v", lambda: wg.pack_slot_plate(O, Z, (1, 0, 0), 1.0, -1.0)),
    ("axis", lambda: wg.pack_cylinder(O, (0, 0, 0), 1.0, 0.0, 1.0)),
    ("cap0", lambda: wg.pack_cylinder(O, Z, 1.0, -INF, 1.0, cap0=True)),
    ("cap1", lambda: wg.pack_cylinder(O, Z, 1.0, 0.0, 1.0, cap1=0.5)),
    ("z1", lambda: wg.pack_cylinder(O, Z, 1.0, 0.0, -INF)),
    ("z1", lambda: wg.pack_cylinder(O, Z, 1.0, 0.0, None)),
    ("z0", lambda: wg.pack_cylinder(O, Z, 1.0, 1.0, 0.5)),
    ("inside", lambda: wg.pack_cylinder(O, Z, 1.0, -INF, INF, inside=2)),
    ("r0", lambda: wg.pack_cone(O, Z, 0.0, -1.0, 1.0, 1.0)),
    ("r1", lambda: wg.pack_cone(O, Z, 0.0, 1.0, 1.0, np.inf)),
    ("z0", lambda: wg.pack_cone(O, Z, np.nan, 1.0, 1.0, 1.0)),
    ("z1", lambda: wg.pack_cone(O, Z, 1.0, 1.0, 1.0, 0.5)),
    ("r0 and r1", lambda: wg.pack_cone(O, Z, 0.0, 0.0, 1.0, 0.0)),
]


@pytest.mark.parametrize("field, call", BAD_INPUTS, ids=[f"{f}-{k}" for k, (f, _) in enumerate(BAD_INPUTS)])
def test_bad_inputs_raise_naming_the_field(field, call):
    with pytest.raises(ValueError, match=rf"\b{field}\b"):
        call()


def test_closest_refuses_what_is_not_a_row_or_centres():
    row = wg.pack_plane(O, Z)
    with pytest.raises(ValueError, match="row"):
        wg.closest(row[:-1], np.zeros((1, 3)))
    with pytest.raises(ValueError, match="kind"):
        wg.closest(np.concatenate([[7.0], row[1:]]), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="centres"):
        wg.closest(row, np.zeros(3))


def test_defines_name_each_kind_present_once():
    rows = [SHAPES[n][0] for n in ("plane", "cone-apex", "hole-plate-z", "cone-widening")]
    assert wg.wall_geometry_defines(rows) == ["-DWALL_HOLE_PLATE", "-DWALL_CONE"]
    assert wg.wall_geometry_defines([SHAPES["plane"][0]]) == []
    assert wg.wall_geometry_defines(row for row, _ in SHAPES.values()) == sorted(wg.KIND_DEFINES.values(),
                                                                                 key=list(wg.KIND_DEFINES.values()).index)
    with pytest.raises(ValueError, match="kind"):
        wg.wall_geometry_defines([np.full(wg.ROW_WIDTH, 9.0)])


# ---- device twin ---------------------------------------------------------------------------------------
KERNEL = r"""
// every centre i against the row of wall wall_of[i]: out[7 i ..] = dist, normal, point
extern "C" __global__ void wall_closest_many(const double* rows, const int* wall_of, const double* x, int n,
                                             double* out)
{
    const int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n) return;
    double* o = out + 7 * i;
    o[0] = wall_closest(rows + WALL_ROW_WIDTH * wall_of[i], x[3 * i], x[3 * i + 1], x[3 * i + 2], o + 1, o + 2, o + 3,
                        o + 4, o + 5, o + 6);
}
"""
ALL_KINDS = sorted(wg.KIND_DEFINES.values())


def _device_text() -> str:
    return kl._expand(kl.kernel_dir() / "wall_geometry.cuh", set()) + KERNEL


def _on_device(flags, rows, wall_of, x):
    """wall_closest over the centres in the CPU emulation (tests/fake_cupy.py), built with `flags`."""
    from fake_cupy import RawModule
    fn = RawModule(_device_text(), options=tuple(flags)).get_function("wall_closest_many")
    out = np.zeros((len(x), 7))
    fn(((len(x) + 127) // 128,), (128,), (np.ascontiguousarray(rows), wall_of.astype(np.int32),
                                          np.ascontiguousarray(x), np.int32(len(x)), out))
    return out


def _all_shapes_and_centres(n):
    names = sorted(SHAPES)
    rows = np.array([SHAPES[k][0] for k in names])
    xs = [centres(SHAPES[k][1], np.random.default_rng(sum(map(ord, k))), n) for k in names]
    return names, rows, np.repeat(np.arange(len(names)), [len(x) for x in xs]), np.concatenate(xs)


@pytest.mark.skipif(GXX is None, reason="g++ not on PATH")
def test_device_twin_agrees_bit_for_bit():
    names, rows, wall_of, x = _all_shapes_and_centres(1500)
    out = _on_device(ALL_KINDS, rows, wall_of, x)
    for w, name in enumerate(names):
        mine = wall_of == w
        dist, normal, point = wg.closest(rows[w], x[mine])
        host = np.column_stack([dist, normal, point])
        assert np.array_equal(out[mine], host), (name, float(np.abs(out[mine] - host).max()))


@pytest.mark.skipif(GXX is None, reason="g++ not on PATH")
def test_a_kind_left_out_of_the_build_gives_nan_not_a_miss():
    rows = np.array([SHAPES["plane"][0], SHAPES["cone-apex"][0]])
    x = np.array([[0.3, 0.2, 0.9], [0.3, 0.2, 0.9]])
    out = _on_device([f for f in ALL_KINDS if f != "-DWALL_CONE"], rows, np.array([0, 1]), x)
    dist, normal, point = wg.closest(rows[0], x[:1])
    assert np.array_equal(out[0], np.concatenate([dist, normal[0], point[0]]))
    assert np.all(np.isnan(out[1]))


FUNCTIONS = {"-DWALL_HOLE_PLATE": "wall_closest_hole_plate", "-DWALL_SLOT_PLATE": "wall_closest_slot_plate",
             "-DWALL_CYLINDER": "wall_closest_cylinder", "-DWALL_CONE": "wall_closest_cone"}


@pytest.mark.skipif(GXX is None, reason="g++ not on PATH")
@pytest.mark.parametrize("flags", [[]] + [[f] for f in ALL_KINDS] + [ALL_KINDS], ids=lambda f: "+".join(f) or "none")
def test_a_build_compiles_only_the_kinds_it_names(flags):
    text = kl.defines_header(flags) + _device_text().replace(KERNEL, "")
    pre = subprocess.run([GXX, "-E", "-P", "-x", "c++", "-"], input=text, capture_output=True, text=True)
    assert pre.returncode == 0, pre.stderr[-2000:]
    for flag, function in FUNCTIONS.items():
        assert (function in pre.stdout) == (flag in flags), (flag, flags)
    axial = {"-DWALL_HOLE_PLATE", "-DWALL_CYLINDER", "-DWALL_CONE"} & set(flags)
    assert ("wall_axial_frame" in pre.stdout) == bool(axial)
    assert "wall_closest_plane" in pre.stdout


@pytest.mark.skipif(NVCC is None, reason="nvcc not on PATH")
@pytest.mark.parametrize("flags", [ALL_KINDS, []], ids=["all-kinds", "no-kinds"])
def test_device_twin_builds_with_nvcc(tmp_path, flags):
    src = tmp_path / "wall_geometry_test.cu"
    src.write_text(kl.defines_header(flags) + _device_text())
    r = subprocess.run([NVCC, "-arch=sm_90", "-std=c++17", "-ptx", "-o", str(tmp_path / "out.ptx"), str(src)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    assert ".entry wall_closest_many" in (tmp_path / "out.ptx").read_text()
