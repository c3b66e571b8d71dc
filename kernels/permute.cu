// permute.cu: carry particle data through a re-sort: out[k] = in[perm[k]] for elements of 1, 4, 8,
// 16 and 32 bytes. History slots (hcount, hidx rows, hxi rows) move with their particle row by row;
// their partner indices stay OLD indices, which nlist.cu matches through perm when it rebuilds the list.
// Reads: in[N] (gather_rows_*: in[rows*N]), perm[N] (int). Writes: out[N] (out[rows*N]).
// Also id_order: the id order of a state whose ids are 0 .. N-1 (snapshots: no sort needed).
#include "common.cuh"

#define GATHER(name, T)                                                                              \
    extern "C" __global__ void name(const T* __restrict__ in, const int* __restrict__ perm,          \
                                    T* __restrict__ out, int n)                                      \
    {                                                                                                \
        const int k = blockIdx.x * blockDim.x + threadIdx.x;                                         \
        if (k < n) out[k] = in[perm[k]];                                                             \
    }

struct __align__(32) b32 { uint4 a, b; };
GATHER(gather_1, unsigned char)
GATHER(gather_4, unsigned int)
GATHER(gather_8, unsigned long long)
GATHER(gather_16, uint4)
GATHER(gather_32, b32)

// Rows 0 .. nrows-1 of a row-major [rows, N] table: out[r*N + k] = in[r*N + perm[k]], the permutation
// read once for all of them (the re-sort carries the list entries and the history several rows a
// launch; launches, not bytes, were most of that phase's time).
#define GATHER_ROWS(name, T)                                                                         \
    extern "C" __global__ void name(const T* __restrict__ in, const int* __restrict__ perm,          \
                                    T* __restrict__ out, int n, int nrows)                           \
    {                                                                                                \
        const int k = blockIdx.x * blockDim.x + threadIdx.x;                                         \
        if (k >= n) return;                                                                          \
        const int p = perm[k];                                                                       \
        for (int r = 0; r < nrows; ++r) out[(size_t)r * n + k] = in[(size_t)r * n + p];              \
    }

GATHER_ROWS(gather_rows_4, unsigned int)
GATHER_ROWS(gather_rows_8, unsigned long long)

// order[ids[k]] = k for ids 0 .. N-1 (each written once): state[order] is then in id order
extern "C" __global__ void id_order(const pid_t_* __restrict__ ids, int* __restrict__ order, int n)
{
    const int k = blockIdx.x * blockDim.x + threadIdx.x;
    if (k < n) order[(int)ids[k]] = k;
}
