// walls.cuh: plane walls (point p, unit normal n into the domain), docs/physics.md, as
// numpy_backend `_wall_forces`: delta = r - (x - p).n in double, N = -n, m_eff = m_i, law from
// the (wall material, particle material) entry, history under partner id -1 - wall.
// Reads/writes no buffers itself (history through history.cuh in the caller's slots).
#pragma once
#include "contact_laws.cuh"

#if NWALLS > 0
__constant__ double WALLS[NWALLS][7] = WALLS_INIT;

// One wall contact of a particle. Returns true when touching; adds force / torque.
__device__ __forceinline__ bool wall_contact(int w, const creal* __restrict__ tab, int pmat,
                                             real px, real py, real pz, real r, creal m,
                                             c3 vi, c3 wi, c3& F, c3& T, creal& delta_out,
#ifdef FRICTION
                                             c3& xi,
#endif
                                             int dummy)
{
    const double dist = ((double)px - WALLS[w][0]) * WALLS[w][3] + ((double)py - WALLS[w][1]) * WALLS[w][4]
                      + ((double)pz - WALLS[w][2]) * WALLS[w][5];
    const double dall = (double)r - dist;
    if (!(dall > 0.0)) return false;
    const creal delta = (creal)dall;
    delta_out = delta;
    const c3 nrm = mk3((creal)-WALLS[w][3], (creal)-WALLS[w][4], (creal)-WALLS[w][5]);
    const Law L = law_for(tab, (int)WALLS[w][6], pmat);
    const creal ddot = dot(vi, nrm);
    const creal fn = normal_fn(L, delta, ddot, m);
    c3 f = scale(nrm, -push_part(fn));
#ifdef FRICTION
    c3 vc = vi;
#ifdef ROTATION
    vc = add(vi, cross(scale(wi, (creal)r), nrm));
#endif
    const c3 vt = tangential_velocity(vc, nrm);
    xi = advance_history(xi, vt, nrm);
    const c3 ft = coulomb(L, xi, vt, fn);
    f = add(f, ft);
#ifdef ROTATION
    T = add(T, scale(cross(nrm, ft), (creal)r));
#endif
#endif
    F = add(F, f);
    return true;
}
#endif
