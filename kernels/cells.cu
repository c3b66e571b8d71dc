// cells.cu: linked cells in Hilbert order.
// cell_keys   reads x[N] real4 (wraps periodic axes in place: writes x), writes packed[N] uint64 =
//             (Hilbert key of the particle's cell << shift) | current index, for one cupy sort; the
//             host picks shift (cuda_backend.sort_key_shift) so that the key's 3 HBITS bits and the index
//             both fit 64 bits, or passes 0 for the key alone (then it sorts with cupy.argsort).
// cell_ranges reads x[N] (already permuted into the sorted order), writes cells[NCX*NCY*NCZ] int2
//             = (first, one past last) sorted position of each linear cell (zeroed by the host first).
#include "common.cuh"
#include "hilbert.cuh"

__device__ __forceinline__ double wrap_axis(double x, double lo, double L)
{
    double m = fmod(x - lo, L);
    if (m < 0) m += L;
    return lo + m;
}

__device__ __forceinline__ int3 cell3(const real4& p)
{
    return make_int3(cell_of(p.x, P_LOX, P_CWX, NCX, false), cell_of(p.y, P_LOY, P_CWY, NCY, false),
                     cell_of(p.z, P_LOZ, P_CWZ, NCZ, false));
}

extern "C" __global__ void cell_keys(real4* __restrict__ x, unsigned long long* __restrict__ packed, int n, int shift)
{
    const int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n) return;
    real4 p = x[i];
#if defined(PERIODIC_X) || defined(PERIODIC_Y) || defined(PERIODIC_Z)
#ifdef PERIODIC_X
    p.x = (real)wrap_axis(p.x, P_LOX, P_LX);
#endif
#ifdef PERIODIC_Y
    p.y = (real)wrap_axis(p.y, P_LOY, P_LY);
#endif
#ifdef PERIODIC_Z
    p.z = (real)wrap_axis(p.z, P_LOZ, P_LZ);
#endif
    x[i] = p;
#endif
    const int3 c = cell3(p);
    const unsigned long long key = hilbert_key((unsigned)c.x, (unsigned)c.y, (unsigned)c.z, HBITS);
    packed[i] = shift ? (key << shift) | (unsigned long long)(unsigned)i : key;
}

extern "C" __global__ void cell_ranges(const real4* __restrict__ x, int2* __restrict__ cells, int n)
{
    const int p = blockIdx.x * blockDim.x + threadIdx.x;
    if (p >= n) return;
    // sorted by (Hilbert key of the cell, index): a cell's particles are one run; compare neighbours' cells
    const int3 c = cell3(x[p]);
    int3 a = c, b = c;
    if (p > 0) a = cell3(x[p - 1]);
    if (p < n - 1) b = cell3(x[p + 1]);
    const bool first = p == 0 || a.x != c.x || a.y != c.y || a.z != c.z;
    const bool last = p == n - 1 || b.x != c.x || b.y != c.y || b.z != c.z;
    if (!(first || last)) return;
    int2* cell = cells + ((size_t)c.z * NCY + c.y) * NCX + c.x;
    if (first) cell->x = p;
    if (last) cell->y = p + 1;
}

// Hilbert keys of given cells (tests compare them with pydem/hilbert.py).
extern "C" __global__ void hilbert_keys_kernel(const int* __restrict__ c, unsigned long long* __restrict__ out,
                                               int n, int bits)
{
    const int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n) return;
    out[i] = hilbert_key((unsigned)c[3 * i], (unsigned)c[3 * i + 1], (unsigned)c[3 * i + 2], bits);
}
