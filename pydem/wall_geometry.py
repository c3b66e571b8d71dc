"""Exact closest points of the wall shapes (NumPy, float64, vectorised over particle centres).

The host twin of kernels/wall_geometry.cuh: the same row encoding and the same arithmetic in the same
order, so the two agree bit for bit where the device compiler fuses nothing (the CPU emulation builds
with -ffp-contract=off; a GPU's fused multiply-adds move results by rounding only).

A wall is one row of ROW_WIDTH doubles, kind at index 0; every value is finite (kernel_loader writes
rows as C literals, and a literal cannot be inf), so an infinite cylinder end is a code, not a number.

    all kinds    0: kind, 1:4 point (the centre of a plate; z = 0 of an axis), 4:7 unit normal or axis,
                 7:10 e1, 10:13 e2: unit vectors completing it to a right-handed frame (e2 = normal x e1)
    PLANE        - (7:13 unused)
    HOLE_PLATE   13: radius
    SLOT_PLATE   13: half_u, 14: half_v (e1 = u, e2 = v)
    CYLINDER     13: radius, 14: z0, 15: z1 (0 for an infinite end), 16: end code at z0, 17: at z1,
                 18: inside (1 or 0)
    CONE         13: r0, 14: z0, 15: z1, 16: r1 (z0 < z1), 17: 1 / ((r1 - r0)^2 + (z1 - z0)^2)
    unused entries are 0.

The axisymmetric kinds measure a centre in that frame, (e1, e2) across the axis: the direction away
from the axis then lies across it whatever the rounding (a centre on the axis takes e1). End codes:
END_OPEN (a rim), END_CAP (a disc closes the end), END_INFINITE.

`closest(row, x)` -> (dist, normal, point): PLANE and the infinite CYLINDER are one-sided and signed
(the wall's side faces the domain); every shape with an edge or rim gives the exact unsigned distance to
the surface as a point set, the normal (x - point) / dist pointing from the surface toward the centre.
Each axisymmetric shape is solved in the (rho, z) half-plane of the centre: the closest point of a
segment (a ray for the hole plate), in closed form. A centre on the surface (dist 0) gets the surface
normal there: +normal on a plate, away from the axis on a side or cone (a rim: the side's), outward
along the axis on a cap.
"""
from __future__ import annotations

import numpy as np

PLANE, HOLE_PLATE, SLOT_PLATE, CYLINDER, CONE = 0, 1, 2, 3, 4
KIND_NAMES = {PLANE: "plane", HOLE_PLATE: "hole plate", SLOT_PLATE: "slot plate", CYLINDER: "cylinder",
              CONE: "cone"}
ROW_WIDTH = 20
END_OPEN, END_CAP, END_INFINITE = 0, 1, 2

# the -D switch that compiles a kind's code in kernels/wall_geometry.cuh (PLANE is always compiled)
KIND_DEFINES = {HOLE_PLATE: "-DWALL_HOLE_PLATE", SLOT_PLATE: "-DWALL_SLOT_PLATE", CYLINDER: "-DWALL_CYLINDER",
                CONE: "-DWALL_CONE"}

# Below the smallest normal double a squared length is subnormal or zero and no longer gives its vector's
# direction to full precision (that is a length under 1.5e-154): the surface normal stands in there.
TINY2 = float(np.finfo(np.float64).tiny)


# ---- packing: validated inputs -> one row -----------------------------------------------------------
def _vec3(name: str, value) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}") from None
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    return a


def _unit(name: str, value) -> np.ndarray:
    a = _vec3(name, value)
    length = float(np.linalg.norm(a))
    if not length > 0.0:
        raise ValueError(f"{name} must be a nonzero vector, got {value!r}")
    return a / length


def _number(name: str, value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None


def _positive(name: str, value) -> float:
    v = _number(name, value)
    if not (np.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return v


def _flag(name: str, value) -> float:
    if value not in (0, 1):            # (True and False compare equal to 1 and 0)
        raise ValueError(f"{name} must be a boolean, got {value!r}")
    return 1.0 if value else 0.0


def _frame(axis: np.ndarray) -> np.ndarray:
    """e1, e2 (6 numbers) completing the unit `axis` to a right-handed orthonormal frame: e1 = axis x
    (the coordinate axis least along it), normalised; e2 = axis x e1."""
    e = np.zeros(3)
    e[int(np.argmin(np.abs(axis)))] = 1.0
    e1 = np.cross(axis, e)
    e1 = e1 / np.linalg.norm(e1)
    return np.concatenate([e1, np.cross(axis, e1)])


def _row(kind: int, point, direction, frame=None, params=()) -> np.ndarray:
    row = np.zeros(ROW_WIDTH)
    row[0], row[1:4], row[4:7] = kind, point, direction
    if frame is not None:
        row[7:13] = frame
    row[13:13 + len(params)] = params
    return row


def pack_plane(point, normal) -> np.ndarray:
    """An infinite plane through `point`, `normal` pointing into the domain (signed distance)."""
    return _row(PLANE, _vec3("point", point), _unit("normal", normal))


def pack_hole_plate(centre, normal, radius) -> np.ndarray:
    """An infinite plate (both faces) through `centre` with a circular hole of `radius` around it."""
    n = _unit("normal", normal)
    return _row(HOLE_PLATE, _vec3("centre", centre), n, _frame(n), [_positive("radius", radius)])


def pack_slot_plate(centre, normal, u_dir, half_u, half_v) -> np.ndarray:
    """An infinite plate (both faces) through `centre` with a rectangular hole |s| <= half_u along
    u_dir, |t| <= half_v along v = normal x u_dir. u_dir must be perpendicular to normal (to 1e-9: its
    rounding residue is projected out, a real tilt is an error)."""
    n = _unit("normal", normal)
    u = _unit("u_dir", u_dir)
    if abs(float(u @ n)) > 1e-9:
        raise ValueError(f"u_dir must be perpendicular to normal, got u_dir={u_dir!r}, normal={normal!r}")
    u = u - (u @ n) * n
    u = u / np.linalg.norm(u)
    return _row(SLOT_PLATE, _vec3("centre", centre), n, np.concatenate([u, np.cross(n, u)]),
                [_positive("half_u", half_u), _positive("half_v", half_v)])


def _cylinder_end(name: str, z, cap, cap_name: str, infinite: float) -> tuple[float, float]:
    """(stored z, end code) of one cylinder end: z = `infinite` (-inf or +inf) leaves it open for ever."""
    z, capped = _number(name, z), _flag(cap_name, cap)
    if z == infinite:
        if capped:
            raise ValueError(f"{cap_name} must be false: {name} is infinite, and only a finite end has a cap")
        return 0.0, float(END_INFINITE)
    if not np.isfinite(z):
        raise ValueError(f"{name} must be finite or {infinite}, got {z!r}")
    return z, float(END_CAP if capped else END_OPEN)


def pack_cylinder(point, axis, radius, z0, z1, cap0=False, cap1=False, inside=True) -> np.ndarray:
    """A cylinder of `radius` about the line through `point` along `axis`, between heights z0 < z1
    along the unit axis (z0 = -inf, z1 = +inf allowed), a cap disc on each finite end asked for.
    `inside` (the infinite cylinder only: it is signed) puts the domain inside."""
    a = _unit("axis", axis)
    lo, end0 = _cylinder_end("z0", z0, cap0, "cap0", -np.inf)
    hi, end1 = _cylinder_end("z1", z1, cap1, "cap1", np.inf)
    if end0 != END_INFINITE and end1 != END_INFINITE and not lo < hi:
        raise ValueError(f"z0 must be below z1, got z0={z0!r}, z1={z1!r}")
    return _row(CYLINDER, _vec3("point", point), a, _frame(a),
                [_positive("radius", radius), lo, hi, end0, end1, _flag("inside", inside)])


def pack_cone(point, axis, z0, r0, z1, r1) -> np.ndarray:
    """The lateral surface of a frustum about the line through `point` along `axis`: the circle of
    radius r0 at height z0 to that of r1 at z1 (a radius 0 is an apex; no caps). The ends are stored
    lowest first, so the surface normal of the row points away from the axis."""
    a = _unit("axis", axis)
    z0, z1, r0, r1 = _number("z0", z0), _number("z1", z1), _number("r0", r0), _number("r1", r1)
    for name, value in (("z0", z0), ("z1", z1)):
        if not np.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value!r}")
    for name, value in (("r0", r0), ("r1", r1)):
        if not (np.isfinite(value) and value >= 0.0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    if z0 == z1:
        raise ValueError(f"z1 must differ from z0 (a frustum, not a flat ring), got {z0!r} for both")
    if r0 == 0.0 and r1 == 0.0:
        raise ValueError("r0 and r1 are both 0: the cone would be a line")
    if z0 > z1:
        z0, r0, z1, r1 = z1, r1, z0, r0
    inv_len2 = 1.0 / ((r1 - r0) * (r1 - r0) + (z1 - z0) * (z1 - z0))
    return _row(CONE, _vec3("point", point), a, _frame(a), [r0, z0, z1, r1, inv_len2])


def wall_geometry_defines(rows) -> list[str]:
    """The -D switches kernels/wall_geometry.cuh needs to handle every row in `rows`."""
    kinds = set()
    for row in rows:
        kind = int(row[0])
        if kind not in KIND_NAMES:
            raise ValueError(f"unknown wall kind {row[0]!r}")
        kinds.add(kind)
    return [KIND_DEFINES[k] for k in sorted(kinds) if k in KIND_DEFINES]


# ---- closest points -----------------------------------------------------------------------------------
def _axial_frame(row, x):
    """Height z along the axis row[4:7] from row[1:4], distance rho from the axis, and the unit e_rho
    (N,3) away from it, built from the frame's e1, e2 (e1 for a centre on the axis)."""
    dx, dy, dz = x[:, 0] - row[1], x[:, 1] - row[2], x[:, 2] - row[3]
    z = dx * row[4] + dy * row[5] + dz * row[6]
    r1 = dx * row[7] + dy * row[8] + dz * row[9]
    r2 = dx * row[10] + dy * row[11] + dz * row[12]
    rho2 = r1 * r1 + r2 * r2
    rho = np.sqrt(rho2)
    off_axis = rho2 >= TINY2
    c = np.where(off_axis, r1 / np.where(off_axis, rho, 1.0), 1.0)
    s = np.where(off_axis, r2 / np.where(off_axis, rho, 1.0), 0.0)
    e_rho = np.stack([c * row[7 + i] + s * row[10 + i] for i in range(3)], axis=1)
    return z, rho, e_rho


def _from_half_plane(row, z, rho, e_rho, rc, zc, surface_r, surface_z):
    """dist, normal, point of the closest point (rc, zc) of the (rho, z) half-plane; (surface_r,
    surface_z) is the surface normal there, the normal of a centre on the surface."""
    dr, dz = rho - rc, z - zc
    d2 = dr * dr + dz * dz
    dist = np.sqrt(d2)
    off = d2 >= TINY2
    safe = np.where(off, dist, 1.0)
    nr, nz = np.where(off, dr / safe, surface_r), np.where(off, dz / safe, surface_z)
    normal = np.stack([nr * e_rho[:, i] + nz * row[4 + i] for i in range(3)], axis=1)
    point = np.stack([row[1 + i] + rc * e_rho[:, i] + zc * row[4 + i] for i in range(3)], axis=1)
    return dist, normal, point


def _plane(row, x):
    dist = (x[:, 0] - row[1]) * row[4] + (x[:, 1] - row[2]) * row[5] + (x[:, 2] - row[3]) * row[6]
    normal = np.broadcast_to(row[4:7], x.shape).copy()
    point = np.stack([x[:, i] - dist * row[4 + i] for i in range(3)], axis=1)
    return dist, normal, point


def _hole_plate(row, x):
    # (rho, z) = (distance from the hole's axis, height over the plate): the ray rho >= radius at z = 0
    z, rho, e_rho = _axial_frame(row, x)
    return _from_half_plane(row, z, rho, e_rho, np.maximum(rho, row[13]), np.zeros_like(z), 0.0, 1.0)


def _slot_plate(row, x):
    dx, dy, dz = x[:, 0] - row[1], x[:, 1] - row[2], x[:, 2] - row[3]
    h = dx * row[4] + dy * row[5] + dz * row[6]
    s = dx * row[7] + dy * row[8] + dz * row[9]
    t = dx * row[10] + dy * row[11] + dz * row[12]
    half_u, half_v = row[13], row[14]
    # over the hole (the open rectangle) the plate's nearest in-plane point is on the nearer side's edge
    over_hole = (np.abs(s) < half_u) & (np.abs(t) < half_v)
    to_u_edge = half_u - np.abs(s) <= half_v - np.abs(t)
    sc = np.where(over_hole & to_u_edge, np.where(s >= 0.0, half_u, -half_u), s)
    tc = np.where(over_hole & ~to_u_edge, np.where(t >= 0.0, half_v, -half_v), t)
    ds, dt = s - sc, t - tc
    d2 = ds * ds + dt * dt + h * h
    dist = np.sqrt(d2)
    off = d2 >= TINY2
    safe = np.where(off, dist, 1.0)
    nu, nv, nh = np.where(off, ds / safe, 0.0), np.where(off, dt / safe, 0.0), np.where(off, h / safe, 1.0)
    normal = np.stack([nu * row[7 + i] + nv * row[10 + i] + nh * row[4 + i] for i in range(3)], axis=1)
    point = np.stack([row[1 + i] + sc * row[7 + i] + tc * row[10 + i] for i in range(3)], axis=1)
    return dist, normal, point


def _infinite_cylinder(row, x):
    z, rho, e_rho = _axial_frame(row, x)
    radius = row[13]
    inside = row[18] != 0.0
    dist = radius - rho if inside else rho - radius
    normal = -e_rho if inside else e_rho.copy()
    point = np.stack([row[1 + i] + radius * e_rho[:, i] + z * row[4 + i] for i in range(3)], axis=1)
    return dist, normal, point


def _cylinder(row, x):
    end0, end1 = int(row[16]), int(row[17])
    if end0 == END_INFINITE and end1 == END_INFINITE:
        return _infinite_cylinder(row, x)
    z, rho, e_rho = _axial_frame(row, x)
    radius, z0, z1 = row[13], row[14], row[15]
    # the side's segment (rho = radius), then each cap's (z = z0 or z1, rho <= radius); first nearest wins
    zc = z
    if end0 != END_INFINITE:
        zc = np.maximum(zc, z0)
    if end1 != END_INFINITE:
        zc = np.minimum(zc, z1)
    rc = np.full_like(z, radius)
    dr, dz = rho - radius, z - zc
    best = dr * dr + dz * dz
    surface_r, surface_z = np.ones_like(z), np.zeros_like(z)
    for end, z_end, outward in ((end0, z0, -1.0), (end1, z1, 1.0)):
        if end != END_CAP:
            continue
        r_cap = np.minimum(rho, radius)
        dr, dz = rho - r_cap, z - z_end
        d2 = dr * dr + dz * dz
        nearer = d2 < best
        best = np.where(nearer, d2, best)
        rc, zc = np.where(nearer, r_cap, rc), np.where(nearer, z_end, zc)
        surface_r, surface_z = np.where(nearer, 0.0, surface_r), np.where(nearer, outward, surface_z)
    return _from_half_plane(row, z, rho, e_rho, rc, zc, surface_r, surface_z)


def _cone(row, x):
    z, rho, e_rho = _axial_frame(row, x)
    r0, z0, z1, r1, inv_len2 = row[13], row[14], row[15], row[16], row[17]
    dr_end, dz_end = r1 - r0, z1 - z0
    # the closest point of the generating segment (r0, z0)-(r1, z1), exact at both ends
    t = ((rho - r0) * dr_end + (z - z0) * dz_end) * inv_len2
    t = np.minimum(np.maximum(t, 0.0), 1.0)
    rc, zc = (1.0 - t) * r0 + t * r1, (1.0 - t) * z0 + t * z1
    inv_len = np.sqrt(inv_len2)
    return _from_half_plane(row, z, rho, e_rho, rc, zc, dz_end * inv_len, -dr_end * inv_len)


_CLOSEST = {PLANE: _plane, HOLE_PLATE: _hole_plate, SLOT_PLATE: _slot_plate, CYLINDER: _cylinder, CONE: _cone}


def closest(row, x):
    """(dist (N,), normal (N,3), point (N,3)) of wall `row` for centres x (N,3): the closest surface
    point, the unit normal from it toward the centre and the distance (signed for PLANE and the
    infinite CYLINDER, exact unsigned Euclidean for every other shape)."""
    row = np.asarray(row, dtype=np.float64)
    if row.shape != (ROW_WIDTH,):
        raise ValueError(f"row must hold {ROW_WIDTH} numbers, got shape {row.shape}")
    kind = int(row[0])
    if kind not in _CLOSEST or row[0] != kind:
        raise ValueError(f"unknown wall kind {row[0]!r}")
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"x must be (N, 3) centres, got shape {x.shape}")
    return _CLOSEST[kind](row, x)
