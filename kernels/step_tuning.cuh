// step_tuning.cuh: the step kernel's tuning knobs and its optional ways of staging partner data in
// shared memory (docs/gpu.md has what each measured). Every knob has a default; PYDEM_KERNEL_DEFINES
// sets others (kernel_loader.py reads STEP_BLOCK and STEP_LANES from the flags for its launches).
#pragma once
#include "common.cuh"
#include "history.cuh"
#include "integrate.cuh"

#ifndef STEP_MINBLOCKS
#ifdef FRICTION
#define STEP_MINBLOCKS 4
#else
#define STEP_MINBLOCKS 8
#endif
#endif

#ifndef STEP_BLOCK
#define STEP_BLOCK 128            // threads per block of the step kernels (the host reads it from the flags)
#endif
#ifndef STEP_LANES
#define STEP_LANES 1              // threads per particle in dem_step / dem_prime (the host reads it too)
#endif
static_assert(STEP_BLOCK % 32 == 0, "STEP_BLOCK must be a multiple of 32 (whole warps)");

// STAGE_PARTNERS (a tuning variant, off by default; docs/gpu.md): every listed partner's data is
// copied into shared memory with cp.async before any slot is computed, so all slots' loads are in
// flight at once without holding registers (the pipelined default keeps two slots in flight).
// Shared memory: SLOTS x STEP_BLOCK x (sizeof real4 + real2 [+ real4 with ROTATION]) per block.
#ifdef STAGE_PARTNERS
#define STAGE_SLOTS ((SLOTS + STEP_LANES - 1) / STEP_LANES)     // slots staged per thread
#ifdef ROTATION
#define STAGE_BYTES (STAGE_SLOTS * STEP_BLOCK * (2 * sizeof(real4) + sizeof(real2)))
#else
#define STAGE_BYTES (STAGE_SLOTS * STEP_BLOCK * (sizeof(real4) + sizeof(real2)))
#endif
// the host (kernel_loader.build_tuning) leaves STAGE_PARTNERS out of builds where this fails
static_assert(STAGE_BYTES <= 48 * 1024, "STAGE_PARTNERS: slots x STEP_BLOCK too large for 48 KB of static "
                                        "shared memory; use a smaller STEP_BLOCK or more STEP_LANES");

#endif

#if defined(STAGE_PARTNERS) || defined(STAGE_WINDOW)
// one asynchronous global -> shared copy of a whole object (its size a multiple of 4 bytes), in the
// widest pieces (16, 8 or 4 bytes) that divide it
template <typename T>
__device__ __forceinline__ void copy_async(T* smem, const T* gmem)
{
    static_assert(sizeof(T) % 4 == 0, "copy_async copies 4-, 8- or 16-byte pieces");
#ifdef PYDEM_CPU_EMULATION           // tests/emu: the kernel compiled as C++ on the CPU
    *smem = *gmem;
#else
    constexpr int piece = sizeof(T) % 16 == 0 ? 16 : (sizeof(T) % 8 == 0 ? 8 : 4);
    const unsigned int dst = (unsigned int)__cvta_generic_to_shared(smem);
    const char* src = reinterpret_cast<const char*>(gmem);
#pragma unroll
    for (int b = 0; b < (int)sizeof(T); b += piece)
        asm volatile("cp.async.ca.shared.global [%0], [%1], %2;\n" ::"r"(dst + b), "l"(src + b), "n"(piece));
#endif
}

__device__ __forceinline__ void copy_async_wait_all()
{
#ifndef PYDEM_CPU_EMULATION
    asm volatile("cp.async.commit_group;\ncp.async.wait_group 0;\n" ::: "memory");
#endif
}
#endif

// STAGE_WINDOW=H (a tuning variant, off by default; docs/gpu.md): the block's particles and H more on
// each side (in sorted order) are copied into shared memory with coalesced loads before any slot is
// computed; a listed partner inside that window is read from shared memory, one outside it from
// global memory. Particles are sorted along a Hilbert curve, so most partners are near in the order
// (sc-dense, 128 particles a block: 76% inside the block alone, 82% with H = 32, 84% with H = 64).
// Shared memory: (STEP_BLOCK / STEP_LANES + 2H) x ROW_BYTES.
//
// STAGE_REST=K (with STAGE_WINDOW; a tuning variant, off by default): the rest of what a thread reads
// is staged too, into the thread's own column of shared memory, in flight with the window's copies
// (one wait): the history xi of its touching slots, the rows of its first K partners outside the
// window (any later ones are read from global memory), and the own rows integration reads (v_half,
// a(t - dt) and their rotation twins). So neither a slot nor the integration waits on global memory:
// the pipelined default keeps two slots' loads in flight, and each slot's wait is a round trip. (Its
// slots are not pipelined: they read shared memory.)
// Shared memory: STEP_BLOCK x (K x ROW_BYTES + slots a lane x 3 x sizeof(creal) with FRICTION + OWN_BYTES).
#ifdef ROTATION
#define ROW_BYTES (2 * sizeof(real4) + sizeof(real2))      // a partner's staged rows: X, V, W
#else
#define ROW_BYTES (sizeof(real4) + sizeof(real2))
#endif
// a shared array only rotating builds use: one element in others (so its pointer needs no #ifdef)
#ifdef ROTATION
#define ROT_LEN(len) (len)
#else
#define ROT_LEN(len) 1
#endif
#ifdef EXTRAP2
#define OWN_TRANS_BYTES (sizeof(real4) + 3 * sizeof(real))    // v_half, a(t - dt)
#define EX2_LEN(len) (len)                                     // (likewise for arrays of a(t - dt))
#else
#define OWN_TRANS_BYTES (sizeof(real4))
#define EX2_LEN(len) 1
#endif
#ifdef ROTATION
#define OWN_BYTES (2 * OWN_TRANS_BYTES)                        // and omega_half, alpha(t - dt)
#else
#define OWN_BYTES (OWN_TRANS_BYTES)
#endif
#ifdef STAGE_WINDOW
#ifdef STAGE_PARTNERS
#error "STAGE_WINDOW and STAGE_PARTNERS are two ways of staging partners: build with one of them"
#endif
static_assert(STAGE_WINDOW >= 0, "STAGE_WINDOW is the halo in particles on each side, >= 0");
#define WINDOW_LEN (STEP_BLOCK / STEP_LANES + 2 * STAGE_WINDOW)
#define WINDOW_BYTES (WINDOW_LEN * ROW_BYTES)
#ifdef STAGE_REST
static_assert(STAGE_REST >= 1, "STAGE_REST is the number of partners outside the window staged a thread, >= 1");
#define REST_PER ((SLOTS + STEP_LANES - 1) / STEP_LANES)
#ifdef FRICTION
#define REST_BYTES (STEP_BLOCK * (STAGE_REST * ROW_BYTES + REST_PER * 3 * sizeof(creal) + OWN_BYTES))
#else
#define REST_BYTES (STEP_BLOCK * (STAGE_REST * ROW_BYTES + OWN_BYTES))
#endif
#else
#define REST_BYTES 0
#endif
// the host (kernel_loader.build_tuning) leaves the staging flags out of builds where this fails
static_assert(WINDOW_BYTES + REST_BYTES <= 48 * 1024, "STAGE_WINDOW / STAGE_REST: the staged rows do not fit 48 KB "
                                                      "of static shared memory; use a smaller halo, K or STEP_BLOCK");
#elif defined(STAGE_REST)
#error "STAGE_REST stages what lies outside the window: build it with STAGE_WINDOW"
#endif

// A window (STAGE_WINDOW): rows [base, base + WINDOW_LEN) of xc, vc, wc in shared memory (those in
// [0, n)); with STAGE_REST also the thread's column (its first K partners outside the window, counted
// in slot order by `out`, and its slots' xi). Without STAGE_WINDOW it is empty: every partner and
// history row is read from global memory.
struct Window {
#ifdef STAGE_WINDOW
    const real4* x; const real2* v; const real4* w; int base;
#ifdef STAGE_REST
    const real4* ox; const real2* ov; const real4* ow; const creal* xi; int out;   // (steps only)
    const real4* ovh; const real* oap; const real4* owh; const real* oalp;        // own rows (steps only)
#endif
#endif
};

#ifdef STAGE_WINDOW
// x, v (and w with ROTATION) = row `at` of three staged arrays
__device__ __forceinline__ void staged_row(real4& x, real2& v, real4& w, const real4* xs, const real2* vs,
                                           const real4* ws, int at)
{
    x = xs[at];
    v = vs[at];
#ifdef ROTATION
    w = ws[at];
#endif
}

// Partner j's rows from shared memory when the block staged them (false: read them from global memory).
// Called for a thread's slots in slot order, as stage_window staged them. The listing (mode 2) stages none.
template <int mode>
__device__ __forceinline__ bool staged_rows(real4& x, real2& v, real4& w, int j, Window& win)
{
    if (mode == 2) return false;
    const unsigned int at = (unsigned int)(j - win.base);
    if (at < (unsigned int)WINDOW_LEN) {
        staged_row(x, v, w, win.x, win.v, win.w, (int)at);
        return true;
    }
#ifdef STAGE_REST
    const int o = win.out++;                      // the o-th partner outside the window
    if (o < STAGE_REST) {
        staged_row(x, v, w, win.ox, win.ov, win.ow, o * STEP_BLOCK + (int)threadIdx.x);
        return true;
    }
#endif
    return false;
}
#endif

#ifdef FRICTION
// xi of slot s of particle i: staged by the step (STAGE_REST) or from global memory.
template <int mode>
__device__ __forceinline__ c3 slot_xi(const creal* __restrict__ hxi, int s, int i, int n, const Window& win)
{
#ifdef STAGE_REST
    if (mode == 0) {
        const int c = (s / STEP_LANES) * 3 * STEP_BLOCK + (int)threadIdx.x;
        return mk3(win.xi[c], win.xi[c + STEP_BLOCK], win.xi[c + 2 * STEP_BLOCK]);
    }
#endif
    return xi_load(hxi, s, i, n);
}
#endif

// The own rows integration reads (part 0: translation, 1: rotation): staged by the step (STAGE_REST)
// or from global memory.
template <int mode, int part>
__device__ __forceinline__ void own_rows(OwnRows& o, int i, int n, const real4* __restrict__ vh,
                                         const real* __restrict__ ap, const real4* __restrict__ wh,
                                         const real* __restrict__ alp, const Window& win)
{
#ifdef STAGE_REST
    if (mode == 0) {
        const int t = (int)threadIdx.x;
        real4& r = part == 0 ? o.vh : o.wh;
        real* p = part == 0 ? o.ap : o.alp;
        const real* prev = part == 0 ? win.oap : win.oalp;
        r = part == 0 ? win.ovh[t] : win.owh[t];
#ifdef EXTRAP2
        p[0] = prev[t]; p[1] = prev[t + STEP_BLOCK]; p[2] = prev[t + 2 * STEP_BLOCK];
#endif
        return;
    }
#endif
    load_own_rows<part>(o, i, n, mode == 1, vh, ap, wh, alp);
}

#ifdef STAGE_REST
// Copy particle i's row (v_half or omega_half) and, with EXTRAP2, its three a(t - dt) components (SoA) into
// the thread's column of the staged arrays.
__device__ __forceinline__ void stage_own_rows(real4* row_col, real* prev_col, const real4* __restrict__ row,
                                               const real* __restrict__ prev, int i, int n)
{
    const int t = (int)threadIdx.x;
    copy_async(&row_col[t], row + i);
#ifdef EXTRAP2
#pragma unroll
    for (int c = 0; c < 3; ++c) copy_async(&prev_col[c * STEP_BLOCK + t], prev + (size_t)c * n + i);
#endif
}
#endif

// The block's window, staged: every thread of the block must call it (it holds a barrier). Call it
// after the thread's own rows and its list entries ent[] (cnt listed) are loaded, so that those
// loads overlap the staging. The listing mode (2, one thread per particle, run only for contact
// output) stages nothing and reads global memory.
template <int mode, int lanes>
__device__ __forceinline__ Window stage_window(const real4* __restrict__ xc, const real2* __restrict__ vc,
                                               const real4* __restrict__ wc, const creal* __restrict__ hxi,
                                               const real4* __restrict__ vh, const real* __restrict__ ap,
                                               const real4* __restrict__ wh, const real* __restrict__ alp,
                                               const unsigned int* ent, int cnt, int lane, int i, int n)
{
    Window win;
#ifdef STAGE_WINDOW
    __shared__ real4 w_x[mode == 2 ? 1 : WINDOW_LEN];
    __shared__ real2 w_v[mode == 2 ? 1 : WINDOW_LEN];
    __shared__ real4 w_w[ROT_LEN(mode == 2 ? 1 : WINDOW_LEN)];
    win.base = (int)blockIdx.x * (STEP_BLOCK / lanes) - STAGE_WINDOW;
    if (mode != 2) {
        // every copy of the thread in flight at once (cp.async: no registers held), then one wait
#pragma unroll
        for (int r = 0; r < (WINDOW_LEN + STEP_BLOCK - 1) / STEP_BLOCK; ++r) {
            const int t = (int)threadIdx.x + r * STEP_BLOCK;
            const int j = win.base + t;
            if (t < WINDOW_LEN && j >= 0 && j < n) {
                copy_async(&w_x[t], xc + j);
                copy_async(&w_v[t], vc + j);
#ifdef ROTATION
                copy_async(&w_w[t], wc + j);
#endif
            }
        }
    }
#ifdef STAGE_REST
    constexpr int PER = (SLOTS + lanes - 1) / lanes;
    constexpr int COL = mode == 2 ? 1 : STEP_BLOCK;
    __shared__ real4 r_x[STAGE_REST * COL];
    __shared__ real2 r_v[STAGE_REST * COL];
    __shared__ real4 r_w[ROT_LEN(STAGE_REST * COL)];
#ifdef FRICTION
    __shared__ creal r_xi[mode == 0 ? PER * 3 * STEP_BLOCK : 1];
#endif
    constexpr int OWN = mode == 0 ? STEP_BLOCK : 1;
    __shared__ real4 r_vh[OWN];
    __shared__ real r_ap[EX2_LEN(3 * OWN)];
    __shared__ real4 r_wh[ROT_LEN(OWN)];
    __shared__ real r_alp[ROT_LEN(EX2_LEN(3 * OWN))];
    if (mode == 0 && lane == 0) {                 // (lane 0 integrates)
        stage_own_rows(r_vh, r_ap, vh, ap, i, n);
#ifdef ROTATION
        stage_own_rows(r_wh, r_alp, wh, alp, i, n);
#endif
    }
    win.ovh = r_vh;
    win.oap = r_ap;
    win.owh = r_wh;
    win.oalp = r_alp;
    if (mode != 2) {
        const int t = (int)threadIdx.x;
        int o = 0;
#pragma unroll
        for (int k = 0; k < PER; ++k) {
            const int s = lane + k * lanes;
            if (s >= cnt) break;
            const int j = partner_row(ent[k], i);
#ifdef FRICTION
            if (mode == 0 && (ent[k] & SLOT_TOUCH)) {
#pragma unroll
                for (int c = 0; c < 3; ++c)
                    copy_async(&r_xi[(k * 3 + c) * STEP_BLOCK + t], hxi + xi_at(c, s, i, n));
            }
#endif
            if ((unsigned int)(j - win.base) >= (unsigned int)WINDOW_LEN && o < STAGE_REST) {
                copy_async(&r_x[o * STEP_BLOCK + t], xc + j);
                copy_async(&r_v[o * STEP_BLOCK + t], vc + j);
#ifdef ROTATION
                copy_async(&r_w[o * STEP_BLOCK + t], wc + j);
#endif
                ++o;
            }
        }
    }
    win.ox = r_x;
    win.ov = r_v;
    win.ow = r_w;
#ifdef FRICTION
    win.xi = r_xi;                               // (the step's only: the prime's history is zero)
#else
    win.xi = nullptr;
#endif
    win.out = 0;
#endif
    if (mode != 2) {
        copy_async_wait_all();
        __syncthreads();
    }
    win.x = w_x;
    win.v = w_v;
    win.w = w_w;
#endif
    return win;
}
