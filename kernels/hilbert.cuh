// hilbert.cuh: 3-D Hilbert key of integer cell coordinates (Skilling's transpose algorithm), the
// device twin of pydem/hilbert.py (same keys bit for bit). Reads/writes no buffers.
#pragma once

__device__ __forceinline__ unsigned long long hilbert_key(unsigned int cx, unsigned int cy, unsigned int cz, int bits)
{
    unsigned int X[3] = {cx, cy, cz};
    unsigned int Q = 1u << (bits - 1);
    while (Q > 1) {
        unsigned int P = Q - 1;
#pragma unroll
        for (int i = 0; i < 3; ++i) {
            if (X[i] & Q) {
                X[0] ^= P;
            } else if (i) {
                unsigned int t = (X[0] ^ X[i]) & P;
                X[0] ^= t;
                X[i] ^= t;
            }
        }
        Q >>= 1;
    }
    X[1] ^= X[0];
    X[2] ^= X[1];
    unsigned int t = 0;
    Q = 1u << (bits - 1);
    while (Q > 1) {
        if (X[2] & Q) t ^= Q - 1;
        Q >>= 1;
    }
    unsigned long long key = 0;
    for (int b = bits - 1; b >= 0; --b) {
#pragma unroll
        for (int i = 0; i < 3; ++i) key = (key << 1) | (((X[i] ^ t) >> b) & 1u);
    }
    return key;
}
