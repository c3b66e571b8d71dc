// contact_laws.cuh: the force laws as pure __device__ functions of ONE contact (DESIGN.md sec. 1),
// written term by term as pydem/backends/numpy_backend.py `_forces` / `_coulomb` do them.
// Reads/writes no buffers: inputs in, force/history out. Used by step.cu (pairs) and walls.cuh.
#pragma once
#include "common.cuh"

struct Law { creal k, gamma, two_beta, kt, gamma_t, mu; };

#ifdef DAMPING
// gam ddot, except within one step of delta = 0 (delta < |ddot| dt), where the sample is weighted by
// 1/2 + delta / (|ddot| dt), its step's share of the jump's impulse at contact start and end:
// gam (ddot / 2 + sign(ddot) delta / dt), no division (pydem/contact_law.py dashpot says why).
__device__ __forceinline__ creal dashpot(creal gam, creal delta, creal ddot)
{
    if (delta < fabs(ddot) * (creal)P_DT)
        return gam * ((creal)0.5 * ddot + copysign(delta, ddot) * (creal)(1.0 / P_DT));
    return gam * ddot;
}
#endif

// Normal law: fn = k delta + dashpot (gam = gamma + 2 beta sqrt(m_eff k) when some beta > 0).
// Returns fn (unclamped; the Coulomb limit uses max(fn, 0)); the pushing part is fn_push.
__device__ __forceinline__ creal normal_fn(const Law& L, creal delta, creal ddot, creal m_eff)
{
#ifdef DAMPING
#ifdef HAS_BETA
    creal gam = L.gamma + L.two_beta * sqrt(m_eff * L.k);
#else
    creal gam = L.gamma;
#endif
    return L.k * delta + dashpot(gam, delta, ddot);
#else
    return L.k * delta;
#endif
}

__device__ __forceinline__ creal push_part(creal fn)
{
#ifdef CLAMP
    return fn > (creal)0 ? fn : (creal)0;
#else
    return fn;
#endif
}

#ifdef FRICTION
// Cundall-Strack spring with history and the Coulomb limit. vt: tangential relative velocity,
// xi: history (already projected and advanced by vt dt). Returns F_t on i; updates xi in place.
__device__ __forceinline__ c3 coulomb(const Law& L, c3& xi, c3 vt, creal fn)
{
    c3 ft = sub(scale(xi, -L.kt), scale(vt, L.gamma_t));
    creal cap = L.mu * (fn > (creal)0 ? fn : (creal)0);
    creal mag = sqrt(dot(ft, ft));
    if (mag > cap) {
        creal s = cap / (mag > (creal)0 ? mag : (creal)1);
        ft = scale(ft, s);
        if (L.kt > (creal)0) {
            c3 num = add(ft, scale(vt, L.gamma_t));
            xi = scale(num, (creal)-1 / L.kt);           // a constant for one material

        } else {
            xi = mk3(0, 0, 0);
        }
    }
    return ft;
}

// Tangential relative velocity at the contact and the advanced, projected history.
__device__ __forceinline__ c3 tangential_velocity(c3 vc, c3 nrm)
{
    return sub(vc, scale(nrm, dot(vc, nrm)));
}
__device__ __forceinline__ c3 advance_history(c3 xi, c3 vt, c3 nrm)
{
    return add(sub(xi, scale(nrm, dot(xi, nrm))), scale(vt, (creal)P_DT));
}
#endif

// Parameters of the contact between materials a and b (walls: a = wall material, b = particle's).
__device__ __forceinline__ Law law_for(const creal* __restrict__ tab, int a, int b)
{
    Law L;
#if MATERIALS > 1
    const int mm = MATERIALS * MATERIALS, o = a * MATERIALS + b;
    L.k = tab[o]; L.gamma = tab[mm + o]; L.two_beta = tab[2 * mm + o];
    L.kt = tab[3 * mm + o]; L.gamma_t = tab[4 * mm + o]; L.mu = tab[5 * mm + o];
#else
    L.k = (creal)P_K; L.gamma = (creal)P_GAMMA; L.two_beta = (creal)P_2BETA;
    L.kt = (creal)P_KT; L.gamma_t = (creal)P_GAMMAT; L.mu = (creal)P_MU;
#endif
    return L;
}
