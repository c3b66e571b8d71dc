// step.cu: one thread per particle (sorted order), gather over the particle's neighbour list: each
// thread sums the forces on its own particle over its listed partners (no atomics on forces:
// bit-reproducible), adds walls and gravity, and integrates its own particle (leapfrog), writing the
// next ping-pong buffers. The list (history.cuh, built by nlist.cu at each re-sort) holds every partner
// within r_i + r_j + skin, so it stays complete while no particle's path exceeds skin/2 (P_STALE).
// Reads:  xc[N] real4 (x, y, z, v_est.x at t), vc[N] real2 (v_est.y, v_est.z),
//         vh[N] real4 (v_half at t - dt/2, w = path length since the last build),
//         hcount[N], hidx[S*N] (the list); ROTATION: wc[N] real4 (omega_est at t), wh[N] real4;
//         POLY: rad[N], mass[N] real; MATERIALS>1: mat[N] int, tab[6*M*M] creal; mode 2: ids[N];
//         EXTRAP2: ap[3N], alp[3N] (a and alpha at t - dt).
// Writes: xn, vn (the other ping-pong buffers: x and v_est at t + dt), vh (in place), EXTRAP2: ap, alp,
//         ROTATION: wn, wh; FRICTION: hxi and the touching bit of hidx (own row only);
//         maxpath[1] (atomicMax of the path length, as float bits), err[32] (common.cuh flags);
//         mode 2 only: lpart[(S+NWALLS)*lrows], lcount[lrows] (partner ids in contact, for contacts(), of
//         particles lfirst .. lfirst + lrows - 1: the host lists in chunks when one buffer of N does not fit).
// Kernels (same arguments; lfirst and lrows are read by the listing only):
// dem_step = mode 0: step; dem_prime = mode 1: prime (forces at v(0), zero history, nothing of the list written, x unchanged,
// v_half = v0 - dt/2 a); dem_contacts = mode 2: list contacts at xc (no state change).
#include "common.cuh"
#include "contact_laws.cuh"
#include "history.cuh"
#include "walls.cuh"
#include "integrate.cuh"
#include "step_tuning.cuh"

#define LSLOTS (SLOTS + NWALLS)   // capacity of the mode-2 contact listing (pairs + walls)

// minimum-image offset on a periodic axis (the list was built within one image shift)
__device__ __forceinline__ real image(real d, real L)
{
    if (d > (real)0.5 * L) return d - L;
    if (d < (real)-0.5 * L) return d + L;
    return d;
}

// What a thread knows of its own particle i.
struct Own { real4 x; real2 v; c3 vel; c3 w; real4 w4; real r; real m; int mat; };

// Partner data of list slot s (a wall slot loads the particle's own row: in cache, never used).
// The slot loop loads the next slot through this before it computes the current one: the kernel is
// bound by load latency (each slot's loads wait on the previous slot's stores otherwise), so two
// slots' loads are kept in flight at once.
struct Partner { real4 x; real2 v; real4 w; c3 xi; };

template <int mode>
__device__ __forceinline__ void fetch_partner(Partner& p, unsigned int e, int s, int i, int n,
                                              const real4* __restrict__ xc, const real2* __restrict__ vc,
                                              const real4* __restrict__ wc, const creal* __restrict__ hxi,
                                              Window& win)
{
    const int j = partner_row(e, i);
#ifdef STAGE_WINDOW
    if (!staged_rows<mode>(p.x, p.v, p.w, j, win))      // from shared memory when the block staged them
#endif
    {
        p.x = xc[j];
        p.v = vc[j];
#ifdef ROTATION
        p.w = wc[j];
#endif
    }
#ifdef FRICTION
    p.xi = (mode != 1 && (e & SLOT_TOUCH)) ? slot_xi<mode>(hxi, s, i, n, win) : mk3(0, 0, 0);   // (prime: zero)
#endif
}

// The kernels' parameters, one list for the body and its three entry points (one body, three
// kernels: the mode is a template constant, so the step kernel carries no code of the prime or listing
// paths: fewer registers, no runtime mode branches).
#define STEP_PARAMS                                                                                  \
    const real4* __restrict__ xc, const real2* __restrict__ vc, real4* __restrict__ xn,            \
    real2* __restrict__ vn, real4* __restrict__ vh,                                                \
    const real4* __restrict__ wc, real4* __restrict__ wn, real4* __restrict__ wh,                  \
    real* __restrict__ ap, real* __restrict__ alp,                                                 \
    const real* __restrict__ rad, const real* __restrict__ mass,                                   \
    const int* __restrict__ mat, const creal* __restrict__ tab, const pid_t_* __restrict__ ids,    \
    const unsigned char* __restrict__ hcount, unsigned int* __restrict__ hidx, creal* __restrict__ hxi, \
    unsigned int* __restrict__ maxpath, unsigned long long* __restrict__ err,                      \
    pid_t_* __restrict__ lpart, unsigned char* __restrict__ lcount, int n, long long step, int lfirst, int lrows
#define STEP_ARGS \
    xc, vc, xn, vn, vh, wc, wn, wh, ap, alp, rad, mass, mat, tab, ids, hcount, hidx, hxi, maxpath, err, lpart, lcount, n, \
    step, lfirst, lrows

// One listed slot s (entry e, partner data `cur`) of particle i: adds the pair's force and torque (in
// frictional builds also a listed wall's) to F, T. Mode 0 keeps the history and the touching bit of
// the slot; mode 2 lists the contact instead (lpart, listed, overflow) and changes nothing.
template <int mode>
__device__ __forceinline__ void slot_contact(const Own& me, const Partner& cur, unsigned int e, int s, int i,
                                             c3& F, c3& T, int& listed, bool& overflow, STEP_PARAMS)
{
    const unsigned int code = e & SLOT_MASK;
#if defined(FRICTION) && NWALLS > 0
    if (IS_WALL(code)) {
        const int w = (int)(SLOT_MASK - code);
        if (mode == 2) {
            const bool touch = ((double)me.r - (((double)me.x.x - WALLS[w][0]) * WALLS[w][3]
                               + ((double)me.x.y - WALLS[w][1]) * WALLS[w][4]
                               + ((double)me.x.z - WALLS[w][2]) * WALLS[w][5])) > 0.0;
            if (touch) {
                if (listed < LSLOTS) lpart[slot_at(listed, i - lfirst, lrows)] = (pid_t_)(-1 - w);
                else overflow = true;
                ++listed;
            }
            return;
        }
        c3 xi = cur.xi;
        creal delta = 0;
        const bool touch = wall_contact(w, tab, me.mat, me.x.x, me.x.y, me.x.z, me.r, (creal)me.m, me.vel, me.w,
                                        F, T, delta, xi, 0);
        if (touch && delta > (creal)((real)P_MAXOV * me.r)) report(err, ERR_OVERLAP, step, i);
        if (mode == 0) {
            if (touch) {
                xi_store(hxi, s, i, n, xi);
                if (!(e & SLOT_TOUCH)) hidx[slot_at(s, i, n)] = e | SLOT_TOUCH;
            } else if (e & SLOT_TOUCH) {
                xi_store(hxi, s, i, n, mk3(0, 0, 0));
                hidx[slot_at(s, i, n)] = code;
            }
        }
        return;
    }
#endif
    const int j = (int)code;
    const real4 xj4 = cur.x;
    real ddx = xj4.x - me.x.x, ddy = xj4.y - me.x.y, ddz = xj4.z - me.x.z;
#ifdef PERIODIC_X
    ddx = image(ddx, (real)P_LX);
#endif
#ifdef PERIODIC_Y
    ddy = image(ddy, (real)P_LY);
#endif
#ifdef PERIODIC_Z
    ddz = image(ddz, (real)P_LZ);
#endif
    const c3 d = mk3((creal)ddx, (creal)ddy, (creal)ddz);
    const creal dist2 = dot(d, d);
#ifdef POLY
    const real r_j = rad[j];
#else
    const real r_j = (real)P_R;
#endif
    const creal rsum = (creal)(me.r + r_j);
    if (!(dist2 < rsum * rsum)) {
#ifdef FRICTION
        if (mode == 0 && (e & SLOT_TOUCH)) {          // contact ended: its history goes
            xi_store(hxi, s, i, n, mk3(0, 0, 0));
            hidx[slot_at(s, i, n)] = code;
        }
#endif
        return;
    }
    if (mode == 2) {
        if (listed < LSLOTS) lpart[slot_at(listed, i - lfirst, lrows)] = ids[j];
        else overflow = true;
        ++listed;
        return;
    }
#ifdef FAST_CONTACT_MATH
    const creal inv_dist = rsqrtf(dist2);
    const creal dist = dist2 * inv_dist;
#else
    const creal dist = sqrt(dist2);
    const creal inv_dist = (creal)1 / dist;          // one division per contact, not three
#endif
    const c3 nrm = scale(d, inv_dist);
    const creal delta = rsum - dist;
    const real rmin = me.r < r_j ? me.r : r_j;
    if (delta > (creal)((real)P_MAXOV * rmin)) report(err, ERR_OVERLAP, step, i);
    const real2 vj2 = cur.v;
    const c3 dv = mk3((creal)(me.x.w - xj4.w), (creal)(me.v.x - vj2.x), (creal)(me.v.y - vj2.y));
    const creal ddot = dot(dv, nrm);
#if MATERIALS > 1
    const Law L = law_for(tab, me.mat, mat[j]);
#else
    const Law L = law_for(tab, 0, 0);
#endif
#ifdef POLY
    const real m_j = mass[j];
    const creal m_eff = (creal)(me.m * m_j / (me.m + m_j));
#else
    const creal m_eff = (creal)P_MEFF;
#endif
    const creal fn = normal_fn(L, delta, ddot, m_eff);
    c3 f = scale(nrm, -push_part(fn));
#ifdef FRICTION
    c3 vcon = dv;
#ifdef ROTATION
    const real4 wj4 = cur.w;
    const c3 w_j = mk3((creal)wj4.x, (creal)wj4.y, (creal)wj4.z);
    vcon = add(dv, cross(add(scale(me.w, (creal)me.r), scale(w_j, (creal)r_j)), nrm));
#endif
    const c3 vt = tangential_velocity(vcon, nrm);
    c3 xi = advance_history(cur.xi, vt, nrm);
    const c3 ft = coulomb(L, xi, vt, fn);
    f = add(f, ft);
#ifdef ROTATION
    T = add(T, scale(cross(nrm, ft), (creal)me.r));
#endif
    if (mode == 0) {
        xi_store(hxi, s, i, n, xi);
        if (!(e & SLOT_TOUCH)) hidx[slot_at(s, i, n)] = e | SLOT_TOUCH;
    }
#endif
    F = add(F, f);
}

// Sum of c over the `lanes` threads of a particle's group (a fixed butterfly: every lane gets the same
// bits, run to run).
template <int lanes>
__device__ __forceinline__ c3 group_sum(c3 c, unsigned int mask)
{
#pragma unroll
    for (int o = lanes / 2; o > 0; o /= 2) {
        c.x += __shfl_xor_sync(mask, c.x, o);
        c.y += __shfl_xor_sync(mask, c.y, o);
        c.z += __shfl_xor_sync(mask, c.z, o);
    }
    return c;
}

// The body of the three kernels. `lanes` threads share particle i = thread / lanes: lane l computes
// slots l, l + lanes, l + 2 lanes, ... (so more slots' loads are in flight per particle: the step is
// bound by load latency), the group sums its forces with shuffles, and lane 0 adds the walls and
// integrates. lanes = 1 is one thread per particle. The listing mode (2) runs with lanes = 1 only.
template <int mode, int lanes>
__device__ __forceinline__ void step_body(STEP_PARAMS)
{
    static_assert(lanes == 1 || lanes == 2 || lanes == 4 || lanes == 8 || lanes == 16 || lanes == 32,
                  "STEP_LANES must be a power of two up to 32");
    static_assert(mode != 2 || lanes == 1, "the contact listing runs one thread per particle");
    // n * lanes threads may pass 2^31: the lanes build counts threads in 64 bits
    // the listing runs over particles lfirst .. lfirst + lrows - 1 (a chunk: its buffers are lrows wide)
    const int i_at = lanes == 1 ? (mode == 2 ? lfirst : 0) + (int)(blockIdx.x * blockDim.x + threadIdx.x)
                                : (int)(((long long)blockIdx.x * blockDim.x + threadIdx.x) / lanes);
    const int i_end = mode == 2 ? lfirst + lrows : n;    // (the host keeps lfirst + lrows <= n)
    const int lane = lanes == 1 ? 0 : (int)(threadIdx.x & (lanes - 1));
#ifdef STAGE_WINDOW
    // every thread of the block takes part in staging the window: one past the end loads the last
    // row's data (never used) and leaves after the barrier (a block exists only where n >= 1)
    const bool live = i_at < i_end;
    const int i = live ? i_at : i_end - 1;
#else
    if (i_at >= i_end) return;                       // a group's lanes leave together (STEP_BLOCK % lanes == 0)
    const int i = i_at;
#endif
    constexpr bool prime = mode == 1;
    Own me;
    me.x = xc[i];
    me.v = vc[i];
    me.vel = mk3((creal)me.x.w, (creal)me.v.x, (creal)me.v.y);
#ifdef POLY
    me.r = rad[i];
    me.m = mass[i];
#else
    me.r = (real)P_R;
    me.m = (real)P_M;
#endif
#if MATERIALS > 1
    me.mat = mat[i];
#else
    me.mat = 0;
#endif
    me.w = mk3(0, 0, 0);
#ifdef ROTATION
    me.w4 = wc[i];
    me.w = mk3((creal)me.w4.x, (creal)me.w4.y, (creal)me.w4.z);
#endif
    int listed = 0;
    bool overflow = false;
    c3 F = mk3(0, 0, 0), T = mk3(0, 0, 0);
#ifdef STAGE_WINDOW
    const int cnt = live ? (int)hcount[i] : 0;   // (a thread past the end stages no column of its own)
#else
    const int cnt = hcount[i];
#endif
    constexpr int PER = (SLOTS + lanes - 1) / lanes;      // slots of one lane: k-th is slot lane + k * lanes
    unsigned int ent[PER];
#pragma unroll
    for (int k = 0; k < PER; ++k) {
        const int s = lane + k * lanes;
#ifdef PREFETCH_ALWAYS
        // (the entry is loaded whether or not the slot is listed, in flight with the count: every slot's
        // row exists; an unlisted one reads as 0)
        const unsigned int raw = ld_once(hidx + slot_at(s < SLOTS ? s : SLOTS - 1, i, n));
        ent[k] = (s < cnt) ? raw : 0u;
#else
        ent[k] = (s < cnt) ? ld_once(hidx + slot_at(s, i, n)) : 0u;
#endif
    }
    Window win = stage_window<mode, lanes>(xc, vc, wc, hxi, vh, ap, wh, alp, ent, cnt, lane, i, n);
#ifdef STAGE_WINDOW
    if (!live) return;
#endif

#ifdef STAGE_PARTNERS
    // every slot's partner data goes to shared memory first (all in flight at once); each thread stages
    // and later reads only its own column, so no barrier is needed. The listing (mode 2: one thread
    // per particle, run only for contact output) loads as the default does.
    constexpr bool stage = mode != 2;
    __shared__ real4 s_x[stage ? PER : 1][STEP_BLOCK];
    __shared__ real2 s_v[stage ? PER : 1][STEP_BLOCK];
#ifdef ROTATION
    __shared__ real4 s_w[stage ? PER : 1][STEP_BLOCK];
#endif
    const int t = threadIdx.x;
    if constexpr (stage) {
#pragma unroll
        for (int k = 0; k < PER; ++k) {
            if (lane + k * lanes >= cnt) break;
            const int j = partner_row(ent[k], i);
            copy_async(&s_x[k][t], xc + j);
            copy_async(&s_v[k][t], vc + j);
#ifdef ROTATION
            copy_async(&s_w[k][t], wc + j);
#endif
        }
        copy_async_wait_all();
    }
#else
    constexpr bool stage = false;
#endif
    // the default keeps the next slot's loads in flight while it computes this one; STAGE_REST's slots
    // read shared memory (all staged at once), where that only holds registers (8 more)
#ifdef STAGE_REST
    constexpr bool pipelined = false;
#else
    constexpr bool pipelined = !stage;
#endif
    Partner next;
    if constexpr (pipelined) {
        if (lane < cnt) fetch_partner<mode>(next, ent[0], lane, i, n, xc, vc, wc, hxi, win);
    }
#pragma unroll
    for (int k = 0; k < PER; ++k) {
        const int s = lane + k * lanes;
        if (s >= cnt) break;
        Partner cur;
#ifdef STAGE_PARTNERS
        if constexpr (stage) {
            cur.x = s_x[k][t];
            cur.v = s_v[k][t];
#ifdef ROTATION
            cur.w = s_w[k][t];
#endif
#ifdef FRICTION
            cur.xi = (!prime && (ent[k] & SLOT_TOUCH)) ? xi_load(hxi, s, i, n) : mk3(0, 0, 0);
#endif
        }
#endif
        if constexpr (!stage && !pipelined) fetch_partner<mode>(cur, ent[k], s, i, n, xc, vc, wc, hxi, win);
        if constexpr (pipelined) {
            cur = next;
#ifdef PREFETCH_ALWAYS
            // (tuning variant: the next slot's partner is fetched whether or not that slot is listed; a
            // slot past the count has entry 0, so row 0 is read and never used, and the loads and the
            // copy into `cur` need no predicate: fewer moves and branches a slot)
            if (k + 1 < PER) fetch_partner<mode>(next, ent[k + 1], s + lanes, i, n, xc, vc, wc, hxi, win);
#else
            if (k + 1 < PER && s + lanes < cnt) fetch_partner<mode>(next, ent[k + 1], s + lanes, i, n, xc, vc, wc, hxi, win);
#endif
        }
        slot_contact<mode>(me, cur, ent[k], s, i, F, T, listed, overflow, STEP_ARGS);
    }

    if (lanes > 1) {
        // the group's lanes: `lanes` consecutive lanes of one warp (STEP_BLOCK is a multiple of 32)
        const unsigned int group = (lanes == 32 ? 0xFFFFFFFFu : ((1u << lanes) - 1u))
                                   << ((threadIdx.x & 31) & ~(unsigned)(lanes - 1));
        F = group_sum<lanes>(F, group);
#ifdef ROTATION
        T = group_sum<lanes>(T, group);
#endif
        if (lane != 0) return;
    }

#if NWALLS > 0 && !defined(FRICTION)
    // frictionless builds list no walls: every wall is tested (no history to keep)
#pragma unroll
    for (int w = 0; w < NWALLS; ++w) {
        creal delta = 0;
        const bool touch = (mode == 2) ? (((double)me.r - (((double)me.x.x - WALLS[w][0]) * WALLS[w][3]
                                          + ((double)me.x.y - WALLS[w][1]) * WALLS[w][4]
                                          + ((double)me.x.z - WALLS[w][2]) * WALLS[w][5])) > 0.0)
                                       : wall_contact(w, tab, me.mat, me.x.x, me.x.y, me.x.z, me.r, (creal)me.m,
                                                      me.vel, me.w, F, T, delta, 0);
        if (touch && mode == 2) {
            if (listed < LSLOTS) lpart[slot_at(listed, i - lfirst, lrows)] = (pid_t_)(-1 - w);
            else overflow = true;
            ++listed;
        }
        if (touch && mode != 2 && delta > (creal)((real)P_MAXOV * me.r)) report(err, ERR_OVERLAP, step, i);
    }
#endif

    if (mode == 2) {
        if (overflow) report(err, ERR_SLOTS, step, i);
        lcount[i - lfirst] = (unsigned char)(listed < LSLOTS ? listed : LSLOTS);
        return;
    }

#ifdef POLY
    const real inv_m = (real)1 / me.m;
#else
    const real inv_m = (real)P_INVM;
#endif
    OwnRows own;
    own_rows<mode, 0>(own, i, n, vh, ap, wh, alp, win);
    integrate_particle(i, n, me.x, me.v, F, inv_m, own, xn, vn, vh, ap, prime, maxpath, err, step);
#ifdef ROTATION
#ifdef POLY
    const real inv_I = (real)1 / ((real)0.4 * me.m * me.r * me.r);
#else
    const real inv_I = (real)P_INVI;
#endif
    own_rows<mode, 1>(own, i, n, vh, ap, wh, alp, win);
    integrate_rotation(i, n, me.w4, T, inv_I, own, wn, wh, alp, prime);
#endif
}

// dem_step and dem_prime run STEP_LANES threads per particle (the host launches n * STEP_LANES
// threads for them), dem_contacts one.
extern "C" __global__ void __launch_bounds__(STEP_BLOCK, STEP_MINBLOCKS) dem_step(STEP_PARAMS)
{
    step_body<0, STEP_LANES>(STEP_ARGS);
}
extern "C" __global__ void __launch_bounds__(STEP_BLOCK, STEP_MINBLOCKS) dem_prime(STEP_PARAMS)
{
    step_body<1, STEP_LANES>(STEP_ARGS);
}
extern "C" __global__ void __launch_bounds__(STEP_BLOCK, STEP_MINBLOCKS) dem_contacts(STEP_PARAMS)
{
    step_body<2, 1>(STEP_ARGS);
}
