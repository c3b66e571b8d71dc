// history.cuh: per-particle contact-history slots (partner id, xi), DESIGN.md section 2.
// Buffers (slot-major so a warp's accesses coalesce; N particles, S = SLOTS):
//   hcount[N] (uint8, live slots), hpart[S*N] (partner id; walls: -1 - wall index),
//   hxi[3*S*N] (xi components x, y, z of slot s at [(c*S + s)*N + i]).
// The old slots are held in registers (compile-time-unrolled, so no local memory), looked up by
// partner id, and the new ones are written compactly in the order the gather loop meets contacts.
#pragma once
#include "common.cuh"

#ifdef FRICTION
struct Slots {
    pid_t_ part[SLOTS];
    creal xi[SLOTS][3];
    int cnt;       // old live slots
    int out;       // new slots written so far
};

__device__ __forceinline__ void slots_load(Slots& S, const unsigned char* __restrict__ hcount,
                                           const pid_t_* __restrict__ hpart, const creal* __restrict__ hxi,
                                           int i, int n, bool prime)
{
    S.cnt = prime ? 0 : (int)hcount[i];
    S.out = 0;
#pragma unroll
    for (int s = 0; s < SLOTS; ++s) {
        if (s < S.cnt) {
            S.part[s] = hpart[(size_t)s * n + i];
            S.xi[s][0] = hxi[((size_t)0 * SLOTS + s) * n + i];
            S.xi[s][1] = hxi[((size_t)1 * SLOTS + s) * n + i];
            S.xi[s][2] = hxi[((size_t)2 * SLOTS + s) * n + i];
        } else {
            S.part[s] = 0; S.xi[s][0] = S.xi[s][1] = S.xi[s][2] = 0;
        }
    }
}

// xi of the contact with `partner` (zero for a new contact)
__device__ __forceinline__ c3 slots_find(const Slots& S, pid_t_ partner)
{
    c3 r = mk3(0, 0, 0);
#pragma unroll
    for (int s = 0; s < SLOTS; ++s)
        if (s < S.cnt && S.part[s] == partner) r = mk3(S.xi[s][0], S.xi[s][1], S.xi[s][2]);
    return r;
}

// Write one live contact; false on overflow (the caller raises ERR_SLOTS: never a silent drop).
__device__ __forceinline__ bool slots_put(Slots& S, pid_t_* __restrict__ hpart, creal* __restrict__ hxi,
                                          int i, int n, pid_t_ partner, c3 xi)
{
    if (S.out >= SLOTS) return false;
    const int s = S.out++;
    hpart[(size_t)s * n + i] = partner;
    hxi[((size_t)0 * SLOTS + s) * n + i] = xi.x;
    hxi[((size_t)1 * SLOTS + s) * n + i] = xi.y;
    hxi[((size_t)2 * SLOTS + s) * n + i] = xi.z;
    return true;
}
#endif
