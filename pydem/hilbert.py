"""3-D Hilbert keys of integer cell coordinates (Skilling's transpose algorithm, vectorised).

`hilbert_keys(cx, cy, cz, bits)` maps cells of a 2^bits grid one-to-one onto [0, 8^bits) so that
consecutive keys are face-adjacent cells. The CUDA twin is `kernels/hilbert.cuh`; both are tested
against the same properties (bijection, unit steps).
"""
from __future__ import annotations

import numpy as np


def bits_for(ncells_max: int) -> int:
    """Smallest b with 2^b >= ncells_max (at least 1)."""
    return max(1, int(np.ceil(np.log2(max(2, int(ncells_max))))))


def hilbert_keys(cx, cy, cz, bits: int) -> np.ndarray:
    if not 1 <= bits <= 21:
        raise ValueError(f"bits = {bits}: must be in [1, 21] for 63-bit keys")
    X = [np.asarray(c, dtype=np.uint64).copy() for c in (cx, cy, cz)]
    zero = np.uint64(0)
    Q = 1 << (bits - 1)
    while Q > 1:
        P = np.uint64(Q - 1)
        q = np.uint64(Q)
        for i in range(3):
            hit = (X[i] & q) != 0
            X[0] ^= np.where(hit, P, zero)
            if i:
                t = np.where(hit, zero, (X[0] ^ X[i]) & P)
                X[0] ^= t
                X[i] ^= t
        Q >>= 1
    X[1] ^= X[0]
    X[2] ^= X[1]
    t = np.zeros_like(X[0])
    Q = 1 << (bits - 1)
    while Q > 1:
        t ^= np.where((X[2] & np.uint64(Q)) != 0, np.uint64(Q - 1), zero)
        Q >>= 1
    key = np.zeros_like(X[0])
    one = np.uint64(1)
    for b in range(bits - 1, -1, -1):
        for i in range(3):
            key = (key << one) | (((X[i] ^ t) >> np.uint64(b)) & one)
    return key.astype(np.int64)
