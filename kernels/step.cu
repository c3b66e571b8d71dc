// step.cu: one thread per particle (sorted order), gather: each thread sums the forces on its own
// particle over the 27 cells around it (no atomics on forces: bit-reproducible), adds walls and
// gravity, and integrates its own particle (leapfrog), writing the next ping-pong buffers.
// Reads:  xc[N] real4 (x, y, z, v_est.x at t), vc[N] real2 (v_est.y, v_est.z),
//         vh[N] real4 (v_half at t - dt/2, w = path length since the last sort),
//         cells[NCX*NCY*NCZ] int2 (start, end of each linear cell in sorted order, from cells.cu),
//         ROTATION: wc[N] real4 (omega_est at t), wh[N] real4 (omega_half);
//         POLY: rad[N], mass[N] real; MATERIALS>1: mat[N] int, tab[6*M*M] creal;
//         FRICTION (and mode 2): ids[N]; FRICTION: hcount[N], hpart[S*N], hxi[3*S*N] (history.cuh).
// Writes: xn, vn (the other ping-pong buffers: x and v_est at t + dt), vh (in place),
//         ROTATION: wn, wh; FRICTION: hcount, hpart, hxi (in place, own rows only);
//         maxpath[1] (atomicMax of the path length, as float bits), err[32] (common.cuh flags);
//         mode 2 only: lpart[S*N], lcount[N] (partners in contact, for contacts()).
// mode 0: step; mode 1: prime (forces at v(0), no history, x unchanged, v_half = v0 - dt/2 a);
// mode 2: list contacts at xc (no state change).
#include "common.cuh"
#include "contact_laws.cuh"
#include "history.cuh"
#include "walls.cuh"
#include "integrate.cuh"

extern "C" __global__ void __launch_bounds__(128)
dem_step(const real4* __restrict__ xc, const real2* __restrict__ vc, real4* __restrict__ xn,
         real2* __restrict__ vn, real4* __restrict__ vh,
         const real4* __restrict__ wc, real4* __restrict__ wn, real4* __restrict__ wh,
         const real* __restrict__ rad, const real* __restrict__ mass,
         const int* __restrict__ mat, const creal* __restrict__ tab,
         const int2* __restrict__ cells, const pid_t_* __restrict__ ids,
         unsigned char* __restrict__ hcount, pid_t_* __restrict__ hpart, creal* __restrict__ hxi,
         unsigned int* __restrict__ maxpath, unsigned long long* __restrict__ err,
         pid_t_* __restrict__ lpart, unsigned char* __restrict__ lcount,
         int n, long long step, int mode)
{
    const int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n) return;
    const bool prime = mode == 1;
    const real4 xi4 = xc[i];
    const real2 vi2 = vc[i];
    const c3 v_i = mk3((creal)xi4.w, (creal)vi2.x, (creal)vi2.y);
#ifdef POLY
    const real r_i = rad[i];
    const real m_i = mass[i];
#else
    const real r_i = (real)P_R;
#endif
#if MATERIALS > 1
    const int mat_i = mat[i];
#else
    const int mat_i = 0;
#endif
    c3 w_i = mk3(0, 0, 0);
#ifdef ROTATION
    const real4 wi4 = wc[i];
    w_i = mk3((creal)wi4.x, (creal)wi4.y, (creal)wi4.z);
#endif
#ifdef FRICTION
    Slots S;
    slots_load(S, hcount, hpart, hxi, i, n, prime);
#endif
    int listed = 0;
    bool overflow = false;
    c3 F = mk3(0, 0, 0), T = mk3(0, 0, 0);

#ifdef PERIODIC_X
    const int cx = cell_of(xi4.x, P_LOX, P_CWX, NCX, true);
#else
    const int cx = cell_of(xi4.x, P_LOX, P_CWX, NCX, false);
#endif
#ifdef PERIODIC_Y
    const int cy = cell_of(xi4.y, P_LOY, P_CWY, NCY, true);
#else
    const int cy = cell_of(xi4.y, P_LOY, P_CWY, NCY, false);
#endif
#ifdef PERIODIC_Z
    const int cz = cell_of(xi4.z, P_LOZ, P_CWZ, NCZ, true);
#else
    const int cz = cell_of(xi4.z, P_LOZ, P_CWZ, NCZ, false);
#endif

    for (int dz = -1; dz <= 1; ++dz) {
        int z = cz + dz;
        real sz = 0;
#ifdef PERIODIC_Z
        { int im = (z >= 0) ? z / NCZ : -((-z + NCZ - 1) / NCZ); z -= im * NCZ; sz = (real)im * (real)P_LZ; }
#else
        if (z < 0 || z >= NCZ) continue;
#endif
        for (int dy = -1; dy <= 1; ++dy) {
            int y = cy + dy;
            real sy = 0;
#ifdef PERIODIC_Y
            { int im = (y >= 0) ? y / NCY : -((-y + NCY - 1) / NCY); y -= im * NCY; sy = (real)im * (real)P_LY; }
#else
            if (y < 0 || y >= NCY) continue;
#endif
            for (int dx = -1; dx <= 1; ++dx) {
                int x = cx + dx;
                real sx = 0;
#ifdef PERIODIC_X
                { int im = (x >= 0) ? x / NCX : -((-x + NCX - 1) / NCX); x -= im * NCX; sx = (real)im * (real)P_LX; }
#else
                if (x < 0 || x >= NCX) continue;
#endif
                const int2 cr = cells[(z * NCY + y) * NCX + x];
                for (int j = cr.x; j < cr.y; ++j) {
                    if (j == i) continue;
                    const real4 xj4 = xc[j];
                    // d = x_j - x_i (+ image shift) in the state precision, then contact precision
                    const c3 d = mk3((creal)((xj4.x - xi4.x) + sx), (creal)((xj4.y - xi4.y) + sy),
                                     (creal)((xj4.z - xi4.z) + sz));
                    const creal dist2 = dot(d, d);
#ifdef POLY
                    const real r_j = rad[j];
#else
                    const real r_j = (real)P_R;
#endif
                    const creal rsum = (creal)(r_i + r_j);
                    if (!(dist2 < rsum * rsum)) continue;
                    if (mode == 2) {
                        if (listed < SLOTS) lpart[(size_t)listed * n + i] = ids[j];
                        else overflow = true;
                        ++listed;
                        continue;
                    }
                    const creal dist = sqrt(dist2);
                    const c3 nrm = mk3(d.x / dist, d.y / dist, d.z / dist);
                    const creal delta = rsum - dist;
                    const real rmin = r_i < r_j ? r_i : r_j;
                    if (delta > (creal)((real)P_MAXOV * rmin)) report(err, ERR_OVERLAP, step, i);
                    const real2 vj2 = vc[j];
                    const c3 dv = mk3((creal)(xi4.w - xj4.w), (creal)(vi2.x - vj2.x), (creal)(vi2.y - vj2.y));
                    const creal ddot = dot(dv, nrm);
#if MATERIALS > 1
                    const Law L = law_for(tab, mat_i, mat[j]);
#else
                    const Law L = law_for(tab, 0, 0);
#endif
#ifdef POLY
                    const real m_j = mass[j];
                    const creal m_eff = (creal)(m_i * m_j / (m_i + m_j));
#else
                    const creal m_eff = (creal)P_MEFF;
#endif
                    const creal fn = normal_fn(L, delta, ddot, m_eff);
                    c3 f = scale(nrm, -push_part(fn));
#ifdef FRICTION
                    c3 vcon = dv;
#ifdef ROTATION
                    const real4 wj4 = wc[j];
                    const c3 w_j = mk3((creal)wj4.x, (creal)wj4.y, (creal)wj4.z);
                    vcon = add(dv, cross(add(scale(w_i, (creal)r_i), scale(w_j, (creal)r_j)), nrm));
#endif
                    const c3 vt = tangential_velocity(vcon, nrm);
                    const pid_t_ pj = ids[j];
                    c3 xi = advance_history(slots_find(S, pj), vt, nrm);
                    const c3 ft = coulomb(L, xi, vt, fn);
                    f = add(f, ft);
#ifdef ROTATION
                    T = add(T, scale(cross(nrm, ft), (creal)r_i));
#endif
                    if (!prime && !slots_put(S, hpart, hxi, i, n, pj, xi)) overflow = true;
#endif
                    F = add(F, f);
                }
            }
        }
    }

#if NWALLS > 0
#ifdef POLY
    const creal m_w = (creal)m_i;
#else
    const creal m_w = (creal)(real)P_M;
#endif
#pragma unroll
    for (int w = 0; w < NWALLS; ++w) {
        creal delta = 0;
#ifdef FRICTION
        const pid_t_ pw = (pid_t_)(-1 - w);
        c3 xi = slots_find(S, pw);
        const bool touch = wall_contact(w, tab, mat_i, xi4.x, xi4.y, xi4.z, r_i, m_w, v_i, w_i, F, T, delta, xi, 0);
        if (touch && !prime && mode == 0 && !slots_put(S, hpart, hxi, i, n, pw, xi)) overflow = true;
#else
        const bool touch = (mode == 2) ? (((double)r_i - (((double)xi4.x - WALLS[w][0]) * WALLS[w][3]
                                          + ((double)xi4.y - WALLS[w][1]) * WALLS[w][4]
                                          + ((double)xi4.z - WALLS[w][2]) * WALLS[w][5])) > 0.0)
                                       : wall_contact(w, tab, mat_i, xi4.x, xi4.y, xi4.z, r_i, m_w, v_i, w_i, F, T, delta, 0);
#endif
        if (touch && mode == 2) {
            if (listed < SLOTS) lpart[(size_t)listed * n + i] = (pid_t_)(-1 - w);
            else overflow = true;
            ++listed;
        }
        if (touch && mode != 2 && delta > (creal)((real)P_MAXOV * r_i)) report(err, ERR_OVERLAP, step, i);
    }
#endif

    if (overflow) report(err, ERR_SLOTS, step, i);
    if (mode == 2) {
        lcount[i] = (unsigned char)(listed < SLOTS ? listed : SLOTS);
        return;
    }
#ifdef FRICTION
    if (!prime) hcount[i] = (unsigned char)S.out;
#endif

#ifdef POLY
    const real inv_m = (real)1 / m_i;
#else
    const real inv_m = (real)P_INVM;
#endif
    integrate_particle(i, xi4, vi2, F, inv_m, xn, vn, vh, prime, maxpath, err, step);
#ifdef ROTATION
#ifdef POLY
    const real inv_I = (real)1 / ((real)0.4 * m_i * r_i * r_i);
#else
    const real inv_I = (real)P_INVI;
#endif
    integrate_rotation(i, wi4, T, inv_I, wn, wh, prime);
#endif
}
