"""Partitioners: which rank owns which block of linked cells.

A *block* is a cube of `block` x `block` x `block` linked cells (the last block on an axis may be
smaller); `block=1` makes every cell a block. Every partitioner keeps one table `owner[bx, by, bz] ->
rank`, replicated on every rank, so any rank can say who owns any cell without asking.

    part = HilbertPartitioner(grid.ncell, n_ranks)     # or SliceGridPartitioner(...)
    part.rebalance(counts)                             # counts: particles per block (global sum)
    rank = part.assign(cell_coords)                    # (N, 3) int cell coordinates -> (N,) rank
    if part.needs_rebalance(part.loads(counts), 1.2): part.rebalance(counts)

HilbertPartitioner orders the blocks along a 3-D Hilbert curve (`pydem.hilbert.hilbert_keys`) and
gives each rank one contiguous key range; the split points are the quantiles of the cumulative
particle count along the curve, so each rank gets an equal share (max/mean <= 1 + w_max/mean, w_max
the heaviest block). SliceGridPartitioner is the proposal's slice grid: a px x py x pz grid of ranks;
the cuts along the first axis balance whole slabs, then each slab is cut along the second axis on
its own, then each column along the third; every subdomain is a cuboid of blocks.

Rebalancing is decided by load, not by a clock: `needs_rebalance(loads, threshold)` is true when
max/mean of the per-rank loads exceeds `threshold`. The loads and block counts are global sums (an
allreduce in the driver), so every rank takes the same decision and computes the same new table.
"""
from __future__ import annotations


import numpy as np

from ..array_module import array_module
from ..errors import ConfigError
from ..hilbert import bits_for, hilbert_keys


def imbalance(loads) -> float:
    """max/mean of per-rank loads (1.0 is perfect; 1.0 when there is no load at all)."""
    loads = np.asarray(loads, float)
    mean = loads.mean() if len(loads) else 0.0
    return float(loads.max() / mean) if mean > 0 else 1.0


def contiguous_split(weights, parts: int) -> np.ndarray:
    """Boundaries b (len parts + 1, b[0] = 0, b[-1] = len(weights)) cutting a sequence into `parts`
    contiguous ranges of near-equal weight: b[k] is the block boundary nearest the k/parts quantile
    of the cumulative weight. When there are at least `parts` items every range gets one or more."""
    w = np.asarray(weights, float)
    n = len(w)
    if parts < 1:
        raise ValueError("parts must be >= 1")
    if w.sum() <= 0:
        w = np.ones(n)
    pre = np.concatenate([[0.0], np.cumsum(w)])
    targets = pre[-1] * np.arange(1, parts) / parts
    hi = np.clip(np.searchsorted(pre, targets, "left"), 1, n)
    lo = hi - 1
    b = np.where(np.abs(pre[lo] - targets) <= np.abs(pre[hi] - targets), lo, hi)
    b = np.concatenate([[0], b, [n]]).astype(np.int64)
    if n >= parts:                        # no empty range: push boundaries apart, keep them in [k, n - parts + k]
        for k in range(1, parts):
            b[k] = max(b[k], b[k - 1] + 1)
        for k in range(parts - 1, 0, -1):
            b[k] = min(b[k], b[k + 1] - 1)
    return b


class Partitioner:
    """Common part: blocks of cells, the owner table, assignment, loads, the rebalance rule."""

    kind = "base"

    def __init__(self, ncell, n_ranks: int, block: int = 1):
        self.ncell = np.asarray(ncell, np.int64).reshape(3)
        self.n_ranks = int(n_ranks)
        if self.n_ranks < 1:
            raise ConfigError("decomposition.n_domains", n_ranks, "must be >= 1")
        self.block = int(block)
        if self.block < 1:
            raise ConfigError("decomposition.block", block, "must be >= 1 cell")
        self.nblock = -(-self.ncell // self.block)
        if int(np.prod(self.nblock)) < self.n_ranks:
            raise ConfigError("decomposition.n_domains", n_ranks,
                              f"at most one rank per block: the grid has {int(np.prod(self.nblock))} blocks "
                              f"({self.nblock.tolist()} of {self.block}^3 cells)")
        self.owner = np.zeros(tuple(self.nblock), np.int32)
        self.version = 0                  # bumped by every rebalance
        self._cell_owner = None

    # ---- mapping ---------------------------------------------------------------------------------
    def block_of(self, cell_coords) -> np.ndarray:
        xp = array_module(cell_coords)
        return xp.asarray(cell_coords, np.int64).reshape(-1, 3) // self.block

    def block_index(self, cell_coords) -> np.ndarray:
        """Flat block index (C order over nblock) of each cell (NumPy or CuPy, as `cell_coords`)."""
        b = self.block_of(cell_coords)
        ny, nz = int(self.nblock[1]), int(self.nblock[2])
        return (b[:, 0] * ny + b[:, 1]) * nz + b[:, 2]

    def assign(self, cell_coords) -> np.ndarray:
        """Rank owning each cell: (N, 3) integer cell coordinates -> (N,) int32 (on the GPU for CuPy
        coordinates: the owner table goes there, once per table)."""
        return self.owner_in(array_module(cell_coords)).ravel()[self.block_index(cell_coords)]

    def owner_in(self, xp, cells: bool = False):
        """The owner table (or, with `cells`, the table expanded to cells) in library `xp`; a copy on each
        GPU (the current one) is kept until the table changes."""
        table = self.cell_owner() if cells else self.owner
        if xp is np:
            return table
        key = (self.version, cells, xp.cuda.Device().id)
        kept = {k: v for k, v in getattr(self, "_device_tables", {}).items() if k[0] == self.version}
        if key not in kept:
            kept[key] = xp.asarray(table)
        self._device_tables = kept
        return kept[key]

    def cell_owner(self) -> np.ndarray:
        """The owner table expanded to cells, shape ncell (cached until the next rebalance; read only: with
        blocks of one cell it is the owner table itself)."""
        if self.block == 1 and tuple(self.owner.shape) == tuple(self.ncell):
            return self.owner
        if self._cell_owner is None or self._cell_owner[0] != self.version:
            idx = [np.arange(n) // self.block for n in self.ncell]
            self._cell_owner = (self.version, self.owner[np.ix_(*idx)])
        return self._cell_owner[1]

    def block_counts(self, cell_coords) -> np.ndarray:
        """Particles per block (flat), from the cells of this rank's particles: reduce it to get the load."""
        idx = self.block_index(cell_coords)
        return array_module(idx).bincount(idx, minlength=int(np.prod(self.nblock))).astype(np.int64)

    def loads(self, counts_per_block) -> np.ndarray:
        """Per-rank load under the current table."""
        c = np.asarray(counts_per_block, float).ravel()
        return np.bincount(self.owner.ravel(), c, minlength=self.n_ranks)

    @staticmethod
    def needs_rebalance(loads, threshold: float = 1.2) -> bool:
        """The rule: rebalance when max/mean of the per-rank loads exceeds `threshold`."""
        return imbalance(loads) > threshold

    def rebalance(self, counts_per_block) -> None:
        c = np.asarray(counts_per_block, float)
        if c.size != int(np.prod(self.nblock)):
            raise ValueError(f"counts_per_block has {c.size} entries, the grid has {int(np.prod(self.nblock))} blocks")
        self._rebalance(c.reshape(tuple(self.nblock)))
        self.version += 1

    def _rebalance(self, counts):
        raise NotImplementedError

    def describe(self) -> str:
        return f"{self.kind}: {self.n_ranks} ranks over {self.nblock.tolist()} blocks of {self.block}^3 cells"


class HilbertPartitioner(Partitioner):
    """Blocks ordered along the 3-D Hilbert curve; rank r owns keys [key_lo[r], key_hi[r])."""

    kind = "hilbert"

    def __init__(self, ncell, n_ranks: int, block: int = 1, counts=None):
        super().__init__(ncell, n_ranks, block)
        bx, by, bz = np.meshgrid(*[np.arange(n) for n in self.nblock], indexing="ij")
        self.keys = hilbert_keys(bx.ravel(), by.ravel(), bz.ravel(), bits_for(int(self.nblock.max())))
        order = np.argsort(self.keys, kind="stable")          # flat block indices along the curve
        self.order = order.astype(np.int32) if len(order) < 2 ** 31 else order
        self.rebalance(np.ones(self.owner.size) if counts is None else counts)

    def _rebalance(self, counts):
        w = counts.ravel()[self.order]
        b = contiguous_split(w, self.n_ranks)
        rank_along = np.repeat(np.arange(self.n_ranks, dtype=np.int32), np.diff(b))
        flat = self.owner.ravel().copy()
        flat[self.order] = rank_along
        self.owner = flat.reshape(self.owner.shape)
        skeys = self.keys[self.order]
        ends = np.concatenate([skeys, [skeys[-1] + 1]])
        self.key_lo, self.key_hi = ends[b[:-1]], ends[b[1:]]    # empty range when key_lo == key_hi


def feasible_dims(nblock, n_ranks: int):
    """Every (px, py, pz) with px * py * pz = n_ranks and p_a <= nblock_a."""
    out = []
    for px in range(1, n_ranks + 1):
        for py in range(1, n_ranks // px + 1):
            if n_ranks % (px * py) == 0 and all(p <= n for p, n in zip((px, py, n_ranks // px // py), nblock)):
                out.append((px, py, n_ranks // px // py))
    return out


def surface(nblock, dims) -> float:
    s = np.asarray(nblock, float) / np.asarray(dims, float)
    return float(s[0] * s[1] + s[1] * s[2] + s[0] * s[2])


def choose_dims(nblock, n_ranks: int) -> tuple:
    """px * py * pz = n_ranks with p_a <= nblock_a, minimising the surface of a subdomain."""
    nb = np.asarray(nblock, float)
    best = None
    for px in range(1, n_ranks + 1):
        if n_ranks % px:
            continue
        for py in range(1, n_ranks // px + 1):
            if (n_ranks // px) % py:
                continue
            p = np.array([px, py, n_ranks // px // py], float)
            if np.any(p > nb):
                continue
            s = nb / p
            surf = s[0] * s[1] + s[1] * s[2] + s[0] * s[2]
            if best is None or surf < best[0] - 1e-12:
                best = (surf, tuple(int(v) for v in p))
    if best is None:
        raise ConfigError("decomposition.n_domains", n_ranks, f"no px*py*pz grid fits {np.asarray(nblock).tolist()} blocks")
    return best[1]


class SliceGridPartitioner(Partitioner):
    """Per-axis cuts, one dimension after another (the proposal's slice grid).

    `dims` = (px, py, pz) ranks per axis; left as None, every rebalance picks among all feasible
    grids the one with the lowest max/mean for the given counts (ties: the smallest subdomain
    surface), since a fixed grid cannot balance a load concentrated along one axis finer than one
    block layer. `axes` is the order in which the axes are cut (default: most ranks first). Rank = (i0 * p1 + i1) * p2 + i2 in
    the cut order. `cuts[0]` holds the p0 + 1 block boundaries of the first axis, `cuts[1][i0]` those
    of the second axis inside slab i0, `cuts[2][i0][i1]` those of the third inside column (i0, i1).
    """

    kind = "slice"

    def __init__(self, ncell, n_ranks: int, block: int = 1, dims=None, axes=None, counts=None):
        super().__init__(ncell, n_ranks, block)
        self.adaptive = dims is None
        self.fixed_axes = axes
        self.dims = tuple(int(d) for d in (dims or choose_dims(self.nblock, self.n_ranks)))
        if int(np.prod(self.dims)) != self.n_ranks or any(d > n for d, n in zip(self.dims, self.nblock)):
            raise ConfigError("decomposition.dims", self.dims,
                              f"product must be {self.n_ranks} with at most {self.nblock.tolist()} per axis")
        self.axes = tuple(axes) if axes is not None else tuple(sorted(range(3), key=lambda axis: -self.dims[axis]))
        if sorted(self.axes) != [0, 1, 2]:
            raise ConfigError("decomposition.axes", axes, "must be a permutation of (0, 1, 2)")
        self.rebalance(np.ones(self.owner.size) if counts is None else counts)

    def _rebalance(self, counts):
        if not self.adaptive:
            return self._cut(counts)
        best = None
        for dims in feasible_dims(self.nblock, self.n_ranks):
            self.dims = dims
            self.axes = tuple(self.fixed_axes) if self.fixed_axes is not None else \
                tuple(sorted(range(3), key=lambda axis: -dims[axis]))
            self._cut(counts)
            score = (round(imbalance(self.loads(counts)), 9), surface(self.nblock, dims))
            if best is None or score < best[0]:
                best = (score, dims, self.axes, self.cuts, self.owner)
        _, self.dims, self.axes, self.cuts, self.owner = best

    def _cut(self, counts):
        p0, p1, p2 = (self.dims[a] for a in self.axes)
        c = np.transpose(counts, self.axes)                      # axes in cut order
        own = np.zeros(c.shape, np.int32)
        c0 = contiguous_split(c.sum(axis=(1, 2)), p0)
        cuts1, cuts2 = [], []
        for i in range(p0):
            slab = c[c0[i]:c0[i + 1]]
            c1 = contiguous_split(slab.sum(axis=(0, 2)), p1)
            cuts1.append(c1)
            row = []
            for j in range(p1):
                col = slab[:, c1[j]:c1[j + 1]]
                c2 = contiguous_split(col.sum(axis=(0, 1)), p2)
                row.append(c2)
                for k in range(p2):
                    own[c0[i]:c0[i + 1], c1[j]:c1[j + 1], c2[k]:c2[k + 1]] = (i * p1 + j) * p2 + k
            cuts2.append(row)
        self.cuts = (c0, cuts1, cuts2)
        self.owner = np.ascontiguousarray(np.transpose(own, np.argsort(self.axes)))


PARTITIONERS = {"hilbert": HilbertPartitioner, "slice": SliceGridPartitioner}


def make_partitioner(kind, ncell, n_ranks: int, **kw) -> Partitioner:
    if isinstance(kind, Partitioner):
        return kind
    if kind not in PARTITIONERS:
        raise ConfigError("decomposition.partitioner", kind, f"must be one of {tuple(PARTITIONERS)}")
    return PARTITIONERS[kind](ncell, n_ranks, **kw)
