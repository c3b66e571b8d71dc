// reduce.cu: sums over the particles for diagnostics, the same run to run (no atomics): each block adds
// its particles' terms in a fixed tree, and the host adds the blocks' sums in order.
// kinetic_energy: 1/2 m v(t)^2 and 1/2 I w(t)^2 (I = 2/5 m r^2), with v(t) and w(t) as state() reports
// them: EXTRAP2: v_half + dt/2 a(t - dt) (vh, ap), else the stored estimate (x.w, v); the same for w.
// Reads: x, v (the current ping-pong), vh, EXTRAP2: ap[3N]; ROTATION: w (current), wh, EXTRAP2: alp[3N];
//        POLY: mass, rad; skip[N] (1: leave the row out, a subdomain's ghosts) when has_skip.
// Writes: out[2 * gridDim.x] (translational, rotational) a block, in double. Launch with REDUCE_BLOCK.
#include "common.cuh"

#define REDUCE_BLOCK 256

// |u|^2 in double of u = h + dt/2 (a[i], a[n + i], a[2n + i]) (EXTRAP2: v(t) from v_half and a(t - dt))
__device__ __forceinline__ double sq_half_on(real4 h, const real* __restrict__ a, int i, int n)
{
    const real half = (real)P_HALF;
    const double x = (double)(h.x + half * a[i]), y = (double)(h.y + half * a[(size_t)n + i]),
                 z = (double)(h.z + half * a[2 * (size_t)n + i]);
    return x * x + y * y + z * z;
}

__device__ __forceinline__ double sq(real x, real y, real z)
{
    return (double)x * (double)x + (double)y * (double)y + (double)z * (double)z;
}

extern "C" __global__ void __launch_bounds__(REDUCE_BLOCK)
kinetic_energy(const real4* __restrict__ x, const real2* __restrict__ v, const real4* __restrict__ vh,
               const real* __restrict__ ap, const real4* __restrict__ w, const real4* __restrict__ wh,
               const real* __restrict__ alp, const real* __restrict__ mass, const real* __restrict__ rad,
               const unsigned char* __restrict__ skip, int has_skip, int n, double* __restrict__ out)
{
    __shared__ double s_t[REDUCE_BLOCK], s_r[REDUCE_BLOCK];
    const int t = (int)threadIdx.x;
    const int i = (int)blockIdx.x * REDUCE_BLOCK + t;
    double et = 0, er = 0;
    if (i < n && !(has_skip && skip[i])) {
#ifdef POLY
        const double m = (double)mass[i], r = (double)rad[i];
#else
        const double m = (double)(real)P_M, r = (double)(real)P_R;
#endif
        (void)r;                                 // (read with ROTATION only)
#if defined(EXTRAP2)
        et = 0.5 * m * sq_half_on(vh[i], ap, i, n);
#else
        const real4 xi = x[i];
        const real2 vi = v[i];
        et = 0.5 * m * sq(xi.w, vi.x, vi.y);
#endif
#ifdef ROTATION
#if defined(EXTRAP2)
        er = 0.5 * (0.4 * m * r * r) * sq_half_on(wh[i], alp, i, n);
#else
        const real4 g = w[i];
        er = 0.5 * (0.4 * m * r * r) * sq(g.x, g.y, g.z);
#endif
#endif
    }
    s_t[t] = et;
    s_r[t] = er;
    for (int stride = REDUCE_BLOCK / 2; stride > 0; stride >>= 1) {
        __syncthreads();
        if (t < stride) {
            s_t[t] += s_t[t + stride];
            s_r[t] += s_r[t + stride];
        }
    }
    if (t == 0) {
        out[2 * blockIdx.x] = s_t[0];
        out[2 * blockIdx.x + 1] = s_r[0];
    }
}
