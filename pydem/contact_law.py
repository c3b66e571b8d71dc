"""The linear spring-dashpot law with Cundall-Strack friction, as vectorised pure functions of many
contacts at once, and its declaration (LINEAR, at the end).

The NumPy backend's force loop (through `contact_force`) and the snapshot's contact-force output
(`pydem.contact_forces`) both call these, so the host has one copy of the law; kernels/law_linear.cuh is
its CUDA twin, with the same names. Parameters may be scalars (one material) or per-contact arrays.
"""
from __future__ import annotations

import numpy as np

from .laws import LawDeclaration, Param


def _col(a):
    return a if np.ndim(a) == 0 else np.asarray(a)[:, None]


def dot_rows(a, b):
    return np.einsum("ij,ij->i", a, b)


def velocity_estimate(features, v_half, a_prev, a_prev2, dt, half):
    """v(t) the damping and friction terms use (run.velocity_estimate), from the leapfrog state:
    extrapolated2  v(t-dt/2) + dt/2 (2 a(t-dt) - a(t-2dt))   (default; second order, smallest error)
    extrapolated   v(t-dt/2) + dt/2 a(t-dt)                   (second order)
    half_step      v(t-dt/2)                                  (first order)
    dt and half = dt/2 are passed in the caller's precision."""
    if features.extrapolate_linear:
        return v_half + dt * a_prev - half * a_prev2
    return v_half + half * a_prev if features.extrapolate_velocity else v_half


def cross_rows(a, b):
    """Row-wise a x b of (n, 3) arrays (np.cross without its axis handling)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), np.result_type(a, b))
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def damping_coefficient(gamma, beta, m_eff, k):
    """gamma_ij + 2 beta_ij sqrt(m_eff k): a pair gives either gamma or beta (from e). From the material
    tables' beta; the law's own parameter is two_beta (`law_damping`)."""
    return law_damping(gamma, 2.0 * beta, m_eff, k)


def law_damping(gamma, two_beta, m_eff, k):
    """gamma + two_beta sqrt(m_eff k), as the device's damping_coefficient(L, m_eff)."""
    return gamma + two_beta * np.sqrt(m_eff * k) if np.any(two_beta) else gamma


def normal_magnitude(k, delta, gamma_eff=None, ddot=None, dt=None):
    """k delta + the dashpot (`dashpot`, which needs the step dt): the repulsive magnitude (force on i is
    -N times this)."""
    if gamma_eff is None:
        return k * delta
    return k * delta + dashpot(gamma_eff, delta, ddot, dt)


def dashpot(gamma_eff, delta, ddot, dt: float):
    """gamma ddot, except within one step of delta = 0.

    The dashpot jumps by gamma ddot where a contact begins and where it ends, and one force sample a step
    stands for the impulse of its whole step: sampled as it is, the jump leaves an impulse error of up to
    gamma ddot dt/2 (restitution first order in dt unless t_c/dt is whole). A sample with delta < |ddot| dt
    (the contact began, or ends, delta/|ddot| away) is weighted by 1/2 + delta/(|ddot| dt), the share of
    its step and of the step before (or after) spent in contact: gamma (ddot/2 + sign(ddot) delta/dt), so
    the sampled impulse is the jump's integral to second order. dt is the step in double (1/dt is taken
    there, then cast, as kernels/contact_laws.cuh does)."""
    full = gamma_eff * ddot
    real = np.asarray(delta).dtype.type
    near = delta < np.abs(ddot) * real(dt)
    if not np.any(near):
        return full
    return np.where(near, gamma_eff * (real(0.5) * ddot + np.copysign(delta, ddot) * real(1.0 / dt)), full)


def normal_force(nrm, fn, clamp: bool):
    """Force on i from the magnitude; clamp keeps F_n >= 0 (no tensile dashpot tail)."""
    return -nrm * (np.maximum(fn, 0) if clamp else fn)[:, None]


def tangential_velocity(vc, nrm):
    return vc - dot_rows(vc, nrm)[:, None] * nrm


def advance_history(xi, vt, nrm, dt):
    """Project xi onto the current tangent plane (contacts rotate), then add v_t dt."""
    return xi - dot_rows(xi, nrm)[:, None] * nrm + vt * dt


def coulomb(xi, vt, kt, gamma_t, mu, fn):
    """F_t = -kt xi - gamma_t v_t, capped at mu max(fn, 0); on slip xi = -(F_t + gamma_t v_t)/kt.
    Returns (F_t on i, updated xi)."""
    ft = -_col(kt) * xi - _col(gamma_t) * vt
    mag = np.sqrt(dot_rows(ft, ft))
    cap = mu * np.maximum(fn, 0)
    slip = mag > cap
    if np.any(slip):
        ft = ft * np.where(slip, cap / np.where(mag > 0, mag, 1), 1)[:, None]
        safe_kt = np.where(np.asarray(kt) > 0, kt, np.inf)          # kt = 0 (no friction here): xi = 0
        xi = np.where(slip[:, None], -(ft + _col(gamma_t) * vt) / _col(safe_kt), xi).astype(xi.dtype)
    return ft, xi


def contact_force(L, delta, nrm, ddot, vc, m_eff, xi, dt, features):
    """The law's force on i from touching contacts (rows), as kernels/law_linear.cuh contact_force.

    L: the parameters (LINEAR.record of scalars or per-contact arrays); delta > 0 the overlaps; nrm the
    unit normals from i towards the partner; ddot = (v_i - v_j).nrm (read with damping); vc the relative
    velocities of the contact points and xi the histories (read with friction); m_eff the effective
    masses; dt the step. Returns (force on i, n x F_t (i's torque per unit of its radius; None without
    rotation or friction), the updated xi)."""
    if features.damping:
        fn = normal_magnitude(L.k, delta, law_damping(L.gamma, L.two_beta, m_eff, L.k), ddot, dt)
    else:
        fn = normal_magnitude(L.k, delta)
    force = normal_force(nrm, fn, features.clamp_normal)
    if not features.friction:
        return force, None, xi
    vt = tangential_velocity(vc, nrm)
    xi = advance_history(xi, vt, nrm, np.asarray(delta).dtype.type(dt))
    ft, xi = coulomb(xi, vt, L.kt, L.gamma_t, L.mu, fn)
    return force + ft, (cross_rows(nrm, ft) if features.rotation else None), xi


# The law's parameters, from the material tables (physics.ContactTables), in the order of the kernels'
# table; the kernels use the damping's beta term only where some pair has one (HAS_BETA).
LINEAR = LawDeclaration(
    name="linear", header="law_linear.cuh",
    params=(Param("k", lambda t: t.k), Param("gamma", lambda t: t.gamma), Param("two_beta", lambda t: 2.0 * t.beta),
            Param("kt", lambda t: t.kt), Param("gamma_t", lambda t: t.gamma_t), Param("mu", lambda t: t.mu)),
    contact_force=contact_force,
    switches=lambda p: ("HAS_BETA",) if np.any(p.two_beta > 0) else ())
