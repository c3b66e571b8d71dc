"""Linked cells and the Verlet pair list of the NumPy reference backend.

Cells are at least `cutoff` = 2 r_max + skin wide, so every pair closer than r_i + r_j + skin sits in
the same or one of the 26 neighbouring cells. Particles are sorted by the Hilbert key of their cell.
The pair list holds each unordered pair once, with the smaller id first, and the periodic image shift
of the second particle; it stays valid until some particle has moved more than skin/2.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .hilbert import bits_for, hilbert_keys

_OFFSETS = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)], dtype=np.int64)


@dataclass(frozen=True)
class CellGrid:
    lo: np.ndarray        # (3,) grid origin
    length: np.ndarray    # (3,) box edge
    ncell: np.ndarray     # (3,) cells per axis
    width: np.ndarray     # (3,) cell width (>= cutoff)
    periodic: np.ndarray  # (3,) bool
    bits: int

    @classmethod
    def build(cls, lo, hi, periodic, cutoff: float) -> "CellGrid":
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        length = hi - lo
        ncell = np.maximum(1, np.floor(length / cutoff)).astype(np.int64)
        per = np.asarray(periodic, bool)
        # a periodic axis needs 3 cells, or one neighbour cell would be visited twice
        ncell = np.where(per & (ncell < 3), 0, ncell)
        if np.any(ncell == 0):
            ax = int(np.flatnonzero(ncell == 0)[0])
            from .errors import ConfigError
            raise ConfigError(f"domain (axis {'xyz'[ax]})", float(length[ax]),
                              f"a periodic axis must be at least 3 cells = {3 * cutoff:.4g} m long "
                              "(cell width = 2 r_max + skin)")
        return cls(lo, length, ncell, length / ncell, per, bits_for(int(ncell.max())))

    def cell_coords(self, x: np.ndarray) -> np.ndarray:
        c = np.floor((x - self.lo) / self.width).astype(np.int64)
        return np.clip(c, 0, self.ncell - 1)

    def keys(self, c: np.ndarray) -> np.ndarray:
        return hilbert_keys(c[:, 0], c[:, 1], c[:, 2], self.bits)


def wrap_periodic(x: np.ndarray, lo, length, periodic) -> None:
    """Wrap positions into [lo, lo + length) on periodic axes, in place."""
    for ax in np.flatnonzero(periodic):
        x[:, ax] = lo[ax] + np.mod(x[:, ax] - lo[ax], length[ax])


def candidate_pairs(grid: CellGrid, x: np.ndarray, sorted_keys: np.ndarray, cell: np.ndarray):
    """All (i, j, image) with j in a cell next to i's; x must be sorted so that keys are ascending."""
    n = len(x)
    nc = cell[:, None, :] + _OFFSETS[None, :, :]                 # (n, 27, 3)
    image = np.zeros_like(nc)
    for ax in range(3):
        if grid.periodic[ax]:
            m = grid.ncell[ax]
            image[..., ax] = np.floor_divide(nc[..., ax], m)
            nc[..., ax] -= image[..., ax] * m
    ok = np.all((nc >= 0) & (nc < grid.ncell), axis=2)
    src = np.broadcast_to(np.arange(n)[:, None], ok.shape)[ok]
    img = image[ok]
    nkeys = grid.keys(nc[ok])
    start = np.searchsorted(sorted_keys, nkeys, "left")
    count = np.searchsorted(sorted_keys, nkeys, "right") - start
    total = int(count.sum())
    rep = np.repeat(np.arange(len(src)), count)
    first = np.cumsum(count) - count
    j = start[rep] + (np.arange(total) - first[rep])
    return src[rep], j, img[rep]


def build_pairs(grid: CellGrid, x, radius, ids, sorted_keys, cell, skin: float):
    """Unordered pairs (i, j) with |x_j + shift - x_i| < r_i + r_j + skin, id_i < id_j."""
    i, j, img = candidate_pairs(grid, x, sorted_keys, cell)
    keep = ids[i] < ids[j]
    i, j, img = i[keep], j[keep], img[keep]
    shift = img * grid.length
    d = x[j] + shift - x[i]
    reach = radius[i] + radius[j] + skin
    close = np.einsum("ij,ij->i", d, d) < reach * reach
    return i[close], j[close], shift[close]


def max_initial_overlap(position, radius, lo, hi, periodic):
    """(largest overlap / smaller radius, i, j) over all pairs; (0, 0, 0) when none overlap."""
    n = len(position)
    if n < 2:
        return 0.0, 0, 0
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    rmax = float(radius.max())
    # the validation grid is coarse where a periodic axis is short; fall back to a closed grid then
    cutoff = 2 * rmax * 1.0001
    length = hi - lo
    per = np.asarray(periodic, bool) & (np.floor(length / cutoff) >= 3)
    grid = CellGrid.build(lo, hi, per, cutoff)
    x = position.copy()
    wrap_periodic(x, lo, length, per)
    cell = grid.cell_coords(x)
    keys = grid.keys(cell)
    order = np.argsort(keys, kind="stable")
    ids = np.arange(n)[order]
    i, j, shift = build_pairs(grid, x[order], radius[order], ids, keys[order], cell[order], 0.0)
    if len(i) == 0:
        return 0.0, 0, 0
    d = np.linalg.norm(x[order][j] + shift - x[order][i], axis=1)
    ri, rj = radius[order][i], radius[order][j]
    frac = (ri + rj - d) / np.minimum(ri, rj)
    k = int(np.argmax(frac))
    return float(frac[k]), int(order[i[k]]), int(order[j[k]])
