// cuda_shim.h: just enough of CUDA to compile kernels/step.cu (with cells.cu and nlist.cu) as C++
// and run it on the CPU
// (tests/kernel_emu.py; CI has no GPU). A block's threads are fibers (ucontext), so the warp shuffles
// are real exchanges: a shuffle waits until every lane of its mask has posted its value, and the run
// stops with "EMU FAIL" when a lane calls with a mask it is not in, when the lanes of a mask disagree
// on it, or when a lane of the mask has already left. __syncthreads waits for every thread of the
// block, and fails when one has left without reaching it. Atomics
// are plain read-modify-writes (one fiber runs at a time). Floating point is the host's, with no
// fused multiply-add (g++ -ffp-contract=off): results match a GPU's to rounding, not bit for bit.
#pragma once
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ucontext.h>
using std::floor;
using std::isfinite;
using std::sqrt;

#define PYDEM_CPU_EMULATION 1
#define __device__
#define __global__
#define __host__
#define __forceinline__ inline
#define __constant__
#define __shared__ static
#define __launch_bounds__(...)
#define __align__(n) alignas(n)

struct alignas(16) float4 { float x, y, z, w; };
struct alignas(8) float2 { float x, y; };
struct alignas(8) int2 { int x, y; };
struct alignas(16) uint4 { unsigned x, y, z, w; };
struct int3 { int x, y, z; };
static inline int3 make_int3(int x, int y, int z) { return {x, y, z}; }
struct emu_dim3 { unsigned x, y, z; };

constexpr int EMU_MAX_SHUFFLES = 1024;     // per thread and kernel launch
constexpr int EMU_MAX_BLOCK = 1024;        // threads of a block
struct EmuFiber {
    ucontext_t ctx;
    emu_dim3 tid;
    bool done;
    int seq;                               // shuffles this thread has made
    int bars;                              // __syncthreads this thread has reached
    double posted[EMU_MAX_SHUFFLES];       // the value it offered at each (float and double fit)
    unsigned mask[EMU_MAX_SHUFFLES];
};
static EmuFiber emu_fibers[EMU_MAX_BLOCK];
static int emu_nthreads = 32;           // threads of the running block
static ucontext_t emu_scheduler;
static int emu_lane;
static emu_dim3 blockIdx, blockDim;
#define threadIdx (emu_fibers[emu_lane].tid)

static void emu_fail(const char* why)
{
    fprintf(stderr, "EMU FAIL: %s (block %u, thread %u)\n", why, blockIdx.x, threadIdx.x);
    exit(3);
}

template <class T>
T __shfl_xor_sync(unsigned mask, T v, int offset)
{
    EmuFiber* me = &emu_fibers[emu_lane];
    const int lane = emu_lane & 31, warp = emu_lane - lane, s = me->seq++;
    EmuFiber* w = emu_fibers + warp;       // this thread's warp
    if (s >= EMU_MAX_SHUFFLES) emu_fail("too many shuffles");
    if (!(mask >> lane & 1u)) emu_fail("a lane shuffles with a mask it is not in");
    if (!(mask >> (lane ^ offset) & 1u)) emu_fail("the source lane is not in the mask");
    me->posted[s] = (double)v;
    me->mask[s] = mask;
    for (;;) {                             // wait until every lane of the mask has posted shuffle s
        bool all = true;
        for (int l = 0; l < 32; ++l) {
            if (!(mask >> l & 1u)) continue;
            if (w[l].seq <= s) {
                all = false;
                if (w[l].done) emu_fail("a lane of the mask left before the shuffle");
            } else if (w[l].mask[s] != mask) {
                emu_fail("the lanes of a shuffle disagree on its mask");
            }
        }
        if (all) break;
        swapcontext(&me->ctx, &emu_scheduler);
    }
    return (T)w[lane ^ offset].posted[s];
}
static inline void __syncthreads()
{
    EmuFiber* me = &emu_fibers[emu_lane];
    const int b = ++me->bars;
    for (;;) {                             // wait until every thread of the block has reached barrier b
        bool all = true;
        for (int t = 0; t < emu_nthreads; ++t) {
            if (emu_fibers[t].bars >= b) continue;
            if (emu_fibers[t].done) emu_fail("a thread left the block before a __syncthreads");
            all = false;
        }
        if (all) break;
        swapcontext(&me->ctx, &emu_scheduler);
    }
}
static inline unsigned __activemask() { return 1u << (threadIdx.x & 31u); }   // each lane alone
static inline unsigned __reduce_max_sync(unsigned, unsigned v) { return v; }
static inline int __ffs(unsigned x) { return __builtin_ffs(x); }
static inline unsigned __float_as_uint(float f) { unsigned u; memcpy(&u, &f, 4); return u; }
template <class T> static inline T __ldg(const T* p) { return *p; }
static inline float rsqrtf(float x) { return 1.0f / std::sqrt(x); }
static inline unsigned long long atomicOr(unsigned long long* p, unsigned long long v) { auto o = *p; *p |= v; return o; }
static inline unsigned long long atomicAdd(unsigned long long* p, unsigned long long v) { auto o = *p; *p += v; return o; }
static inline unsigned atomicMax(unsigned* p, unsigned v) { auto o = *p; if (v > o) *p = v; return o; }
