"""Partitioners, halo lists and pack encoding of pydem.decomposition (no time stepping)."""
import itertools

import numpy as np
import pytest

from pydem.decomposition import HilbertPartitioner, SliceGridPartitioner, contiguous_split, imbalance
from pydem.decomposition.halo import halo_targets, mirrored_rows, migration_targets
from pydem.decomposition.partition import feasible_dims
from pydem.decomposition.transport import decode, encode
from pydem.errors import ConfigError
from pydem.hilbert import bits_for, hilbert_keys

NCELL = np.array([16, 16, 32])


def skewed_cells(rng, n=100_000, kind="exp"):
    """Cells of particles heaped at the bottom (exp), in one corner blob (blob), or in two slabs."""
    if kind == "exp":
        c = np.stack([rng.uniform(0, 16, n), rng.uniform(0, 16, n), np.minimum(rng.exponential(3.0, n), 31.9)], 1)
    elif kind == "blob":
        c = np.clip(rng.normal([3, 3, 5], [2, 2, 3], (n, 3)), 0, NCELL - 0.1)
    else:
        z = np.where(rng.random(n) < 0.7, rng.uniform(0, 4, n), rng.uniform(24, 32, n))
        c = np.stack([rng.uniform(0, 16, n), rng.uniform(0, 16, n), z], 1)
    return c.astype(np.int64)


@pytest.mark.parametrize("kind", ["exp", "blob", "slabs"])
@pytest.mark.parametrize("ranks", [2, 3, 4, 8, 16])
def test_hilbert_balances_skewed_loads(rng, kind, ranks):
    cells = skewed_cells(rng, kind=kind)
    p = HilbertPartitioner(NCELL, ranks)
    counts = p.block_counts(cells)
    before = imbalance(p.loads(counts))
    p.rebalance(counts)
    after = imbalance(p.loads(counts))
    # quantile splits: max - mean <= the heaviest block
    assert after <= 1 + counts.max() * ranks / counts.sum() + 1e-12
    assert after < 1.05 and after <= before
    assert p.loads(counts).sum() == counts.sum()


@pytest.mark.parametrize("kind", ["exp", "blob", "slabs"])
@pytest.mark.parametrize("ranks", [2, 4, 8, 16])
def test_slice_grid_balances_skewed_loads(rng, kind, ranks):
    cells = skewed_cells(rng, kind=kind)
    p = SliceGridPartitioner(NCELL, ranks)
    counts = p.block_counts(cells)
    p.rebalance(counts)
    assert imbalance(p.loads(counts)) < 1.15          # cuboids cut at whole block layers
    assert np.prod(p.dims) == ranks


@pytest.mark.parametrize("cls", [HilbertPartitioner, SliceGridPartitioner])
@pytest.mark.parametrize("ranks", [1, 3, 5, 8])
@pytest.mark.parametrize("block", [1, 3])
def test_every_block_has_exactly_one_owner(rng, cls, ranks, block):
    p = cls(NCELL, ranks, block=block)
    p.rebalance(rng.exponential(1.0, p.owner.size) ** 3)
    assert p.owner.shape == tuple(-(-NCELL // block))
    assert p.owner.min() >= 0 and p.owner.max() < ranks
    assert set(np.unique(p.owner)) == set(range(ranks))     # nobody left without blocks
    cells = np.stack(np.meshgrid(*[np.arange(n) for n in NCELL], indexing="ij"), -1).reshape(-1, 3)
    r = p.assign(cells)
    assert np.array_equal(r, p.cell_owner().ravel())
    assert np.array_equal(r, p.owner[tuple((cells // block).T)])


@pytest.mark.parametrize("ranks", [2, 3, 7, 16])
def test_hilbert_ranges_are_contiguous(rng, ranks):
    p = HilbertPartitioner(NCELL, ranks, block=2)
    p.rebalance(rng.exponential(1.0, p.owner.size))
    nb = p.nblock
    b = np.stack(np.meshgrid(*[np.arange(n) for n in nb], indexing="ij"), -1).reshape(-1, 3)
    keys = hilbert_keys(b[:, 0], b[:, 1], b[:, 2], bits_for(int(nb.max())))
    along = p.owner.ravel()[np.argsort(keys)]
    assert np.all(np.diff(along) >= 0)                        # ranks appear in key order, one run each
    assert np.array_equal(np.unique(along), np.arange(ranks))
    for r in range(ranks):
        own = keys[p.owner.ravel() == r]
        assert own.min() >= p.key_lo[r] and own.max() < p.key_hi[r]


def test_slice_grid_subdomains_are_cuboids(rng):
    p = SliceGridPartitioner(NCELL, 12)
    p.rebalance(p.block_counts(skewed_cells(rng, kind="blob")))
    for r in range(12):
        idx = np.argwhere(p.owner == r)
        lo, hi = idx.min(0), idx.max(0)
        assert len(idx) == np.prod(hi - lo + 1)            # fills its bounding box


def test_slice_grid_fixed_dims_and_cut_order():
    p = SliceGridPartitioner(NCELL, 4, dims=(2, 2, 1), axes=(0, 1, 2))
    assert p.dims == (2, 2, 1)
    p.rebalance(np.ones(p.owner.size))
    assert np.array_equal(np.unique(p.owner[:8, :8]), [0]) and np.array_equal(np.unique(p.owner[8:, 8:]), [3])
    with pytest.raises(ConfigError):
        SliceGridPartitioner(NCELL, 4, dims=(3, 1, 1))
    assert (1, 1, 4) in feasible_dims(NCELL, 4) and (32, 1, 1) not in feasible_dims(NCELL, 32)


def test_needs_rebalance_is_a_load_rule():
    assert not HilbertPartitioner.needs_rebalance([10, 10, 11], 1.1)
    assert HilbertPartitioner.needs_rebalance([10, 10, 20], 1.1)
    assert not HilbertPartitioner.needs_rebalance([0, 0, 0], 1.1)
    assert imbalance([1, 3]) == 1.5


def test_contiguous_split():
    b = contiguous_split([1, 1, 1, 1, 1, 1], 3)
    assert b.tolist() == [0, 2, 4, 6]
    b = contiguous_split([100, 0, 0, 0], 4)              # one heavy block: still every range non-empty
    assert b.tolist() == [0, 1, 2, 3, 4]
    b = contiguous_split(np.zeros(5), 2)                 # no load: split by count
    assert b.tolist() in ([0, 2, 5], [0, 3, 5])
    with pytest.raises(ConfigError):
        HilbertPartitioner((2, 2, 2), 9)


def brute_halo(cells, cell_owner, periodic, me):
    ncell = np.array(cell_owner.shape)
    out = {}
    for i, c in enumerate(cells):
        for off in itertools.product((-1, 0, 1), repeat=3):
            n = c + off
            if any((n[a] < 0 or n[a] >= ncell[a]) and not periodic[a] for a in range(3)):
                continue
            n = np.mod(n, ncell)
            q = int(cell_owner[tuple(n)])
            if q != me:
                out.setdefault(q, set()).add(i)
    return {q: sorted(v) for q, v in out.items()}


@pytest.mark.parametrize("periodic", [(False, False, False), (True, True, False), (True, True, True)])
def test_halo_targets_match_brute_force(rng, periodic):
    ncell = np.array([5, 6, 7])
    p = HilbertPartitioner(ncell, 4)
    p.rebalance(rng.integers(0, 5, p.owner.size))
    co = p.cell_owner()
    cells = rng.integers(0, ncell, (300, 3))
    for me in range(4):
        mine = cells[co[tuple(cells.T)] == me]
        got = halo_targets(mine, co, np.array(periodic), me)
        assert {q: v.tolist() for q, v in got.items()} == brute_halo(mine, co, periodic, me)
    # the periodic wrap: a particle in cell x = 0 is a ghost for the owner of cell x = ncell - 1
    if periodic[0]:
        me = int(co[0, 0, 0])
        far = int(co[-1, 0, 0])
        if far != me:
            assert 0 in halo_targets(np.array([[0, 0, 0]]), co, np.array(periodic), me)[far]


def test_migration_targets_and_mirrored_rows():
    tg = migration_targets(np.array([0, 1, 1, 2, 0]), 0)
    assert {q: v.tolist() for q, v in tg.items()} == {1: [1, 2], 2: [3]}
    rows = dict(id=np.array([1, 1, 2]), partner=np.array([2, 5, -1]), xi=np.array([[1.0, 2, 3], [4, 5, 6], [7, 8, 9]]))
    m = mirrored_rows(rows, np.array([1, 2]))              # 5 is not owned here: its copy is -xi
    assert m["id"].tolist() == [1, 1, 2, 5] and m["partner"].tolist() == [2, 5, -1, 1]
    assert np.array_equal(m["xi"][3], -rows["xi"][1])


def test_pack_encoding_roundtrip(rng):
    pack = dict(id=np.arange(5, dtype=np.int64), x=rng.random((5, 3)), mat=np.zeros(5, np.int32),
                xi=rng.random((0, 3)), f32=rng.random(5).astype(np.float32))
    out = decode(encode(pack))
    assert out.keys() == pack.keys()
    for k in pack:
        assert out[k].dtype == pack[k].dtype and np.array_equal(out[k], pack[k])


def test_whether_mpi_takes_device_buffers_is_asked_not_assumed():
    """cuda_aware(): PYDEM_MPI_CUDA_AWARE=0/1 decides; else the library's MPIX_Query_cuda_support() answers
    (a stand-in library that has it, one that has not: no)."""
    import types
    from pydem.decomposition.transport import cuda_aware
    assert cuda_aware(None, {"PYDEM_MPI_CUDA_AWARE": "1"}) == (True, "PYDEM_MPI_CUDA_AWARE=1")
    assert cuda_aware(None, {"PYDEM_MPI_CUDA_AWARE": "0"})[0] is False
    # a library without the query (libm): no, and the log line says why
    import ctypes.util
    libm = ctypes.util.find_library("m")
    if libm is None:
        pytest.skip("no libm to stand in for an MPI library")
    ok, why = cuda_aware(types.SimpleNamespace(__file__=libm), {})
    assert ok is False and "no MPIX_Query_cuda_support" in why
    mpi = pytest.importorskip("mpi4py.MPI")
    ok, why = cuda_aware(mpi, {})                  # (this machine's MPI is asked, and the answer named)
    assert why in (f"MPIX_Query_cuda_support() = {int(ok)}", "the MPI library has no MPIX_Query_cuda_support")
