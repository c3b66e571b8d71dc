// contact_laws.cuh: what the kernels and a contact law share. The step kernel finds each touching
// contact of a particle (a Contact: pairs in step.cu, walls in walls.cuh) and asks the law for its
// force with one call, pairs and walls alike:
//   ContactForce contact_force(const Law& L, creal delta, c3 nrm, creal ddot, c3 vc, creal m_eff,
//                              creal r, c3& xi)        (r: i's radius, xi: the history in and out)
// which the law's own header defines. Reads/writes no buffers.
#pragma once
#include "common.cuh"

struct Law { creal k, gamma, two_beta, kt, gamma_t, mu; };

// A touching contact of particle i as the law sees it: delta > 0 the overlap, nrm the unit normal from i
// towards the partner, ddot = (v_i - v_j).nrm, vc the relative velocity of the contact points (with the
// spins' part), m_eff the effective mass; rmin the smaller radius (the overlap check's scale).
struct Contact { Law L; creal delta; c3 nrm; creal ddot; c3 vc; creal m_eff; real rmin; };

// Force and torque on particle i from one contact.
struct ContactForce { c3 f; c3 t; };

// Parameters of the contact between materials a and b (walls: a = wall material, b = particle's).
__device__ __forceinline__ Law law_for(const creal* __restrict__ tab, int a, int b)
{
    Law L;
#if MATERIALS > 1
    const int mm = MATERIALS * MATERIALS, o = a * MATERIALS + b;
    L.k = tab[o]; L.gamma = tab[mm + o]; L.two_beta = tab[2 * mm + o];
    L.kt = tab[3 * mm + o]; L.gamma_t = tab[4 * mm + o]; L.mu = tab[5 * mm + o];
#else
    (void)tab; (void)a; (void)b;
    L.k = (creal)P_K; L.gamma = (creal)P_GAMMA; L.two_beta = (creal)P_2BETA;
    L.kt = (creal)P_KT; L.gamma_t = (creal)P_GAMMAT; L.mu = (creal)P_MU;
#endif
    return L;
}

#include "law_linear.cuh"
