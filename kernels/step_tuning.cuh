// step_tuning.cuh: the step kernel's tuning knobs and its optional ways of staging partner data in
// shared memory (notes/gpu.md has what each measured). Every knob has a default; PYDEM_KERNEL_DEFINES
// sets others (kernel_loader.py reads STEP_BLOCK and STEP_LANES from the flags for its launches).
#pragma once
#include "common.cuh"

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

// STAGE_PARTNERS (a tuning variant, off by default; notes/gpu.md): every listed partner's data is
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
// one asynchronous global -> shared copy of a whole object (its size a multiple of 8 bytes)
template <typename T>
__device__ __forceinline__ void copy_async(T* smem, const T* gmem)
{
    static_assert(sizeof(T) % 8 == 0, "copy_async copies 8- or 16-byte pieces");
#ifdef PYDEM_CPU_EMULATION           // tests/emu: the kernel compiled as C++ on the CPU
    *smem = *gmem;
#else
    const unsigned int dst = (unsigned int)__cvta_generic_to_shared(smem);
    const char* src = reinterpret_cast<const char*>(gmem);
#pragma unroll
    for (int b = 0; b < (int)sizeof(T); b += (sizeof(T) % 16 == 0 ? 16 : 8)) {
        if (sizeof(T) % 16 == 0)
            asm volatile("cp.async.ca.shared.global [%0], [%1], 16;\n" ::"r"(dst + b), "l"(src + b));
        else
            asm volatile("cp.async.ca.shared.global [%0], [%1], 8;\n" ::"r"(dst + b), "l"(src + b));
    }
#endif
}

__device__ __forceinline__ void copy_async_wait_all()
{
#ifndef PYDEM_CPU_EMULATION
    asm volatile("cp.async.commit_group;\ncp.async.wait_group 0;\n" ::: "memory");
#endif
}
#endif

// STAGE_WINDOW=H (a tuning variant, off by default; notes/gpu.md): the block's particles and H more on
// each side (in sorted order) are copied into shared memory with coalesced loads before any slot is
// computed; a listed partner inside that window is read from shared memory, one outside it from
// global memory. Particles are sorted along a Hilbert curve, so most partners are near in the order
// (sc-dense, 128 particles a block: 76% inside the block alone, 82% with H = 32, 84% with H = 64).
// Shared memory: (STEP_BLOCK / STEP_LANES + 2H) x (sizeof real4 + real2 [+ real4 with ROTATION]).
#ifdef STAGE_WINDOW
#ifdef STAGE_PARTNERS
#error "STAGE_WINDOW and STAGE_PARTNERS are two ways of staging partners: build with one of them"
#endif
static_assert(STAGE_WINDOW >= 0, "STAGE_WINDOW is the halo in particles on each side, >= 0");
#define WINDOW_LEN (STEP_BLOCK / STEP_LANES + 2 * STAGE_WINDOW)
#ifdef ROTATION
#define WINDOW_BYTES (WINDOW_LEN * (2 * sizeof(real4) + sizeof(real2)))
#else
#define WINDOW_BYTES (WINDOW_LEN * (sizeof(real4) + sizeof(real2)))
#endif
static_assert(WINDOW_BYTES <= 48 * 1024, "STAGE_WINDOW: the window does not fit 48 KB of static shared memory; "
                                         "use a smaller halo or STEP_BLOCK");
#endif

// A window (STAGE_WINDOW): rows [base, base + WINDOW_LEN) of xc, vc, wc in shared memory (those in
// [0, n)); without STAGE_WINDOW it is empty and every partner is read from global memory.
struct Window {
#ifdef STAGE_WINDOW
    const real4* x; const real2* v; const real4* w; int base;
#endif
};

// The block's window, staged: every thread of the block must call it (it holds a barrier). Call it
// after the thread's own rows' loads are issued, so that they overlap the staging. The listing mode
// (2, one thread per particle, run only for contact output) stages nothing and reads global memory.
template <int mode, int lanes>
__device__ __forceinline__ Window stage_window(const real4* __restrict__ xc, const real2* __restrict__ vc,
                                               const real4* __restrict__ wc, int n)
{
    Window win;
#ifdef STAGE_WINDOW
    __shared__ real4 w_x[mode == 2 ? 1 : WINDOW_LEN];
    __shared__ real2 w_v[mode == 2 ? 1 : WINDOW_LEN];
#ifdef ROTATION
    __shared__ real4 w_w[mode == 2 ? 1 : WINDOW_LEN];
#endif
    win.base = mode == 2 ? -WINDOW_LEN - 1 : (int)blockIdx.x * (STEP_BLOCK / lanes) - STAGE_WINDOW;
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
        copy_async_wait_all();
        __syncthreads();
    }
    win.x = w_x;
    win.v = w_v;
#ifdef ROTATION
    win.w = w_w;
#else
    win.w = nullptr;
#endif
#endif
    return win;
}
