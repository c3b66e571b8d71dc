// walls.cuh: plane walls (point p, unit normal n into the domain), as numpy_backend `_wall_forces`:
// overlap r - (x - p).n in double, contact normal -n, m_eff = m_i, law from the (wall material,
// particle material) entry; history under partner id -1 - wall (in the caller's list slots).
// Reads/writes no buffers.
#pragma once
#include "contact_laws.cuh"

#if NWALLS > 0
__constant__ double WALLS[NWALLS][7] = WALLS_INIT;

// r - (x - p).n of wall w: the particle touches it where this is > 0 (the one wall test: the step,
// the contact listing and the list build all use it).
__device__ __forceinline__ double wall_overlap(int w, real px, real py, real pz, real r)
{
    const double dist = ((double)px - WALLS[w][0]) * WALLS[w][3] + ((double)py - WALLS[w][1]) * WALLS[w][4]
                      + ((double)pz - WALLS[w][2]) * WALLS[w][5];
    return (double)r - dist;
}

// The contact of a particle (velocity vi, spin wi, radius r, mass m, material pmat) with wall w at
// overlap `overlap` > 0 (the wall does not move).
__device__ __forceinline__ Contact wall_contact(int w, double overlap, const creal* __restrict__ tab, int pmat,
                                                c3 vi, c3 wi, real r, real m)
{
    Contact c;
    c.delta = (creal)overlap;
    c.nrm = mk3((creal)-WALLS[w][3], (creal)-WALLS[w][4], (creal)-WALLS[w][5]);
    c.L = law_for(tab, (int)WALLS[w][6], pmat);
    c.ddot = dot(vi, c.nrm);
    c.vc = vi;
#ifdef ROTATION
    c.vc = add(vi, cross(scale(wi, (creal)r), c.nrm));
#else
    (void)wi;
#endif
    c.m_eff = (creal)m;
    c.rmin = r;
    return c;
}
#endif
