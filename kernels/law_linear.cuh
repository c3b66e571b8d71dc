// law_linear.cuh: the linear spring-dashpot law with Cundall-Strack friction, as pure __device__
// functions of ONE contact, written term by term as its host twin pydem/contact_law.py (same names).
// Reads/writes no buffers: the contact in, force, torque and history out. Parameters (struct Law): k,
// gamma, two_beta (2 beta), kt, gamma_t, mu. Included by contact_laws.cuh.
#pragma once
#include "common.cuh"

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

// gamma + 2 beta sqrt(m_eff k) (a pair gives either gamma or beta; HAS_BETA: some pair gives beta)
__device__ __forceinline__ creal damping_coefficient(const Law& L, creal m_eff)
{
#ifdef HAS_BETA
    return L.gamma + L.two_beta * sqrt(m_eff * L.k);
#else
    (void)m_eff;
    return L.gamma;
#endif
}
#endif

// fn = k delta + the dashpot, unclamped (the Coulomb limit uses max(fn, 0)).
__device__ __forceinline__ creal normal_magnitude(const Law& L, creal delta, creal ddot, creal m_eff)
{
#ifdef DAMPING
    return L.k * delta + dashpot(damping_coefficient(L, m_eff), delta, ddot);
#else
    (void)ddot; (void)m_eff;
    return L.k * delta;
#endif
}

// The normal force on i from the magnitude; CLAMP keeps F_n >= 0 (no tensile dashpot tail).
__device__ __forceinline__ c3 normal_force(c3 nrm, creal fn)
{
#ifdef CLAMP
    return scale(nrm, -(fn > (creal)0 ? fn : (creal)0));
#else
    return scale(nrm, -fn);
#endif
}

#ifdef FRICTION
// Tangential relative velocity at the contact.
__device__ __forceinline__ c3 tangential_velocity(c3 vc, c3 nrm)
{
    return sub(vc, scale(nrm, dot(vc, nrm)));
}

// xi projected onto the current tangent plane (contacts rotate), then advanced by vt dt.
__device__ __forceinline__ c3 advance_history(c3 xi, c3 vt, c3 nrm)
{
    return add(sub(xi, scale(nrm, dot(xi, nrm))), scale(vt, (creal)P_DT));
}

// Cundall-Strack spring with history and the Coulomb limit. vt: tangential relative velocity,
// xi: history (already advanced). Returns F_t on i; on slip xi = -(F_t + gamma_t vt) / kt.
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
#endif

// Force and torque on i (radius r) from one touching contact (the terms are Contact's, contact_laws.cuh);
// xi: the history in, advanced and limited out.
__device__ __forceinline__ ContactForce contact_force(const Law& L, creal delta, c3 nrm, creal ddot, c3 vc,
                                                     creal m_eff, creal r, c3& xi)
{
    const creal fn = normal_magnitude(L, delta, ddot, m_eff);
    ContactForce out;
    out.f = normal_force(nrm, fn);
    out.t = mk3(0, 0, 0);
#ifdef FRICTION
    const c3 vt = tangential_velocity(vc, nrm);
    xi = advance_history(xi, vt, nrm);
    const c3 ft = coulomb(L, xi, vt, fn);
    out.f = add(out.f, ft);
#ifdef ROTATION
    out.t = scale(cross(nrm, ft), r);
#endif
#else
    (void)vc; (void)r; (void)xi;
#endif
    return out;
}
