// wall_geometry.cuh: exact closest points of the wall shapes, the device twin of pydem/wall_geometry.py
// (same rows, same arithmetic in the same order: the CPU emulation, built without FMA contraction,
// agrees with NumPy bit for bit; nvcc's fused multiply-adds move results by rounding only).
// Reads/writes no buffers and needs nothing from common.cuh.
//
// A wall is a row of WALL_ROW_WIDTH doubles, kind at row[0] (the row layout: pydem/wall_geometry.py).
//   wall_closest(row, x, y, z, &nx, &ny, &nz, &cx, &cy, &cz) -> dist: (cx, cy, cz) the closest surface
//   point, (nx, ny, nz) the unit normal from it toward the centre. PLANE and the infinite CYLINDER are
//   one-sided and signed; every shape with a rim or edge gives the exact unsigned distance.
// Compile-time switches (pydem.wall_geometry.wall_geometry_defines gives a scene's): WALL_HOLE_PLATE
// WALL_SLOT_PLATE WALL_CYLINDER WALL_CONE; PLANE is always compiled. A row of a kind this build left
// out gives NaN in every output; a test `dist < r` is false for NaN and would miss that wall quietly,
// so build with the scene's switches (the host's list of rows gives them).
#pragma once

#define WALL_KIND_PLANE      0
#define WALL_KIND_HOLE_PLATE 1
#define WALL_KIND_SLOT_PLATE 2
#define WALL_KIND_CYLINDER   3
#define WALL_KIND_CONE       4
#define WALL_ROW_WIDTH       20
#define WALL_END_OPEN        0
#define WALL_END_CAP         1
#define WALL_END_INFINITE    2
// the smallest normal double: a squared length below it no longer gives its vector's direction to full
// precision (a length under 1.5e-154), so the surface normal stands in there
#define WALL_TINY2 2.2250738585072014e-308

__device__ __forceinline__ double wall_closest_plane(const double* row, double x, double y, double z, double* nx,
                                                     double* ny, double* nz, double* cx, double* cy, double* cz)
{
    const double dist = (x - row[1]) * row[4] + (y - row[2]) * row[5] + (z - row[3]) * row[6];
    *nx = row[4]; *ny = row[5]; *nz = row[6];
    *cx = x - dist * row[4]; *cy = y - dist * row[5]; *cz = z - dist * row[6];
    return dist;
}

#if defined(WALL_HOLE_PLATE) || defined(WALL_CYLINDER) || defined(WALL_CONE)
// height *h along the axis row[4:7] from row[1:4], distance *rho from the axis and the unit e_rho away
// from it, built from the frame's e1 = row[7:10], e2 = row[10:13] (e1 for a centre on the axis)
__device__ __forceinline__ void wall_axial_frame(const double* row, double x, double y, double z, double* h,
                                                 double* rho, double* ex, double* ey, double* ez)
{
    const double dx = x - row[1], dy = y - row[2], dz = z - row[3];
    *h = dx * row[4] + dy * row[5] + dz * row[6];
    const double r1 = dx * row[7] + dy * row[8] + dz * row[9];
    const double r2 = dx * row[10] + dy * row[11] + dz * row[12];
    const double rho2 = r1 * r1 + r2 * r2;
    *rho = sqrt(rho2);
    double c = 1.0, s = 0.0;
    if (rho2 >= WALL_TINY2) { c = r1 / *rho; s = r2 / *rho; }
    *ex = c * row[7] + s * row[10]; *ey = c * row[8] + s * row[11]; *ez = c * row[9] + s * row[12];
}

// dist, normal and point of the closest point (rc, zc) of the (rho, h) half-plane; (surface_r,
// surface_z) is the surface normal there, the normal of a centre on the surface
__device__ __forceinline__ double wall_from_half_plane(const double* row, double h, double rho, double ex, double ey,
                                                       double ez, double rc, double zc, double surface_r,
                                                       double surface_z, double* nx, double* ny, double* nz,
                                                       double* cx, double* cy, double* cz)
{
    const double dr = rho - rc, dz = h - zc;
    const double d2 = dr * dr + dz * dz;
    const double dist = sqrt(d2);
    double nr = surface_r, nh = surface_z;
    if (d2 >= WALL_TINY2) { nr = dr / dist; nh = dz / dist; }
    *nx = nr * ex + nh * row[4]; *ny = nr * ey + nh * row[5]; *nz = nr * ez + nh * row[6];
    *cx = row[1] + rc * ex + zc * row[4]; *cy = row[2] + rc * ey + zc * row[5]; *cz = row[3] + rc * ez + zc * row[6];
    return dist;
}
#endif

#if defined(WALL_HOLE_PLATE)
// (rho, h) = (distance from the hole's axis, height over the plate): the ray rho >= radius at h = 0
__device__ __forceinline__ double wall_closest_hole_plate(const double* row, double x, double y, double z, double* nx,
                                                          double* ny, double* nz, double* cx, double* cy, double* cz)
{
    double h, rho, ex, ey, ez;
    wall_axial_frame(row, x, y, z, &h, &rho, &ex, &ey, &ez);
    const double rc = rho > row[13] ? rho : row[13];
    return wall_from_half_plane(row, h, rho, ex, ey, ez, rc, 0.0, 0.0, 1.0, nx, ny, nz, cx, cy, cz);
}
#endif

#if defined(WALL_SLOT_PLATE)
__device__ __forceinline__ double wall_closest_slot_plate(const double* row, double x, double y, double z, double* nx,
                                                          double* ny, double* nz, double* cx, double* cy, double* cz)
{
    const double dx = x - row[1], dy = y - row[2], dz = z - row[3];
    const double h = dx * row[4] + dy * row[5] + dz * row[6];
    const double s = dx * row[7] + dy * row[8] + dz * row[9];
    const double t = dx * row[10] + dy * row[11] + dz * row[12];
    const double half_u = row[13], half_v = row[14];
    double sc = s, tc = t;
    // over the hole (the open rectangle) the plate's nearest in-plane point is on the nearer side's edge
    if (fabs(s) < half_u && fabs(t) < half_v) {
        if (half_u - fabs(s) <= half_v - fabs(t)) sc = s >= 0.0 ? half_u : -half_u;
        else tc = t >= 0.0 ? half_v : -half_v;
    }
    const double ds = s - sc, dt = t - tc;
    const double d2 = ds * ds + dt * dt + h * h;
    const double dist = sqrt(d2);
    double nu = 0.0, nv = 0.0, nh = 1.0;
    if (d2 >= WALL_TINY2) { nu = ds / dist; nv = dt / dist; nh = h / dist; }
    *nx = nu * row[7] + nv * row[10] + nh * row[4];
    *ny = nu * row[8] + nv * row[11] + nh * row[5];
    *nz = nu * row[9] + nv * row[12] + nh * row[6];
    *cx = row[1] + sc * row[7] + tc * row[10]; *cy = row[2] + sc * row[8] + tc * row[11];
    *cz = row[3] + sc * row[9] + tc * row[12];
    return dist;
}
#endif

#if defined(WALL_CYLINDER)
__device__ __forceinline__ double wall_closest_cylinder(const double* row, double x, double y, double z, double* nx,
                                                        double* ny, double* nz, double* cx, double* cy, double* cz)
{
    double h, rho, ex, ey, ez;
    wall_axial_frame(row, x, y, z, &h, &rho, &ex, &ey, &ez);
    const double radius = row[13], z0 = row[14], z1 = row[15];
    const int end0 = (int)row[16], end1 = (int)row[17];
    if (end0 == WALL_END_INFINITE && end1 == WALL_END_INFINITE) {     // signed, one-sided by `inside`
        const bool inside = row[18] != 0.0;
        const double dist = inside ? radius - rho : rho - radius;
        *nx = inside ? -ex : ex; *ny = inside ? -ey : ey; *nz = inside ? -ez : ez;
        *cx = row[1] + radius * ex + h * row[4]; *cy = row[2] + radius * ey + h * row[5];
        *cz = row[3] + radius * ez + h * row[6];
        return dist;
    }
    // the side's segment (rho = radius), then each cap's (h = z0 or z1, rho <= radius); first nearest wins
    double zc = h;
    if (end0 != WALL_END_INFINITE && zc < z0) zc = z0;
    if (end1 != WALL_END_INFINITE && zc > z1) zc = z1;
    double rc = radius, surface_r = 1.0, surface_z = 0.0;
    double dr = rho - radius, dz = h - zc;
    double best = dr * dr + dz * dz;
    const double r_cap = rho < radius ? rho : radius;
    for (int end = 0; end < 2; ++end) {
        if ((end == 0 ? end0 : end1) != WALL_END_CAP) continue;
        const double z_end = end == 0 ? z0 : z1;
        dr = rho - r_cap; dz = h - z_end;
        const double d2 = dr * dr + dz * dz;
        if (d2 < best) { best = d2; rc = r_cap; zc = z_end; surface_r = 0.0; surface_z = end == 0 ? -1.0 : 1.0; }
    }
    return wall_from_half_plane(row, h, rho, ex, ey, ez, rc, zc, surface_r, surface_z, nx, ny, nz, cx, cy, cz);
}
#endif

#if defined(WALL_CONE)
__device__ __forceinline__ double wall_closest_cone(const double* row, double x, double y, double z, double* nx,
                                                    double* ny, double* nz, double* cx, double* cy, double* cz)
{
    double h, rho, ex, ey, ez;
    wall_axial_frame(row, x, y, z, &h, &rho, &ex, &ey, &ez);
    const double r0 = row[13], z0 = row[14], z1 = row[15], r1 = row[16], inv_len2 = row[17];
    const double dr_end = r1 - r0, dz_end = z1 - z0;
    // the closest point of the generating segment (r0, z0)-(r1, z1), exact at both ends
    double t = ((rho - r0) * dr_end + (h - z0) * dz_end) * inv_len2;
    t = t > 0.0 ? t : 0.0;
    t = t < 1.0 ? t : 1.0;
    const double rc = (1.0 - t) * r0 + t * r1, zc = (1.0 - t) * z0 + t * z1;
    const double inv_len = sqrt(inv_len2);
    return wall_from_half_plane(row, h, rho, ex, ey, ez, rc, zc, dz_end * inv_len, -dr_end * inv_len, nx, ny, nz,
                                cx, cy, cz);
}
#endif

// the closest point of wall `row` to the centre (x, y, z): returns dist, writes the normal and point
__device__ __forceinline__ double wall_closest(const double* row, double x, double y, double z, double* nx,
                                               double* ny, double* nz, double* cx, double* cy, double* cz)
{
    switch ((int)row[0]) {
    case WALL_KIND_PLANE: return wall_closest_plane(row, x, y, z, nx, ny, nz, cx, cy, cz);
#if defined(WALL_HOLE_PLATE)
    case WALL_KIND_HOLE_PLATE: return wall_closest_hole_plate(row, x, y, z, nx, ny, nz, cx, cy, cz);
#endif
#if defined(WALL_SLOT_PLATE)
    case WALL_KIND_SLOT_PLATE: return wall_closest_slot_plate(row, x, y, z, nx, ny, nz, cx, cy, cz);
#endif
#if defined(WALL_CYLINDER)
    case WALL_KIND_CYLINDER: return wall_closest_cylinder(row, x, y, z, nx, ny, nz, cx, cy, cz);
#endif
#if defined(WALL_CONE)
    case WALL_KIND_CONE: return wall_closest_cone(row, x, y, z, nx, ny, nz, cx, cy, cz);
#endif
    default: {                         // a kind this build did not compile: NaN everywhere, never a silent miss
        const double nan_ = sqrt(-1.0);
        *nx = *ny = *nz = *cx = *cy = *cz = nan_;
        return nan_;
    }
    }
}
