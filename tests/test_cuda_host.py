"""The host half of the CUDA backend's state() (runs without a GPU): id order, velocity estimate,
monodisperse radius/mass from the build flags. The device half is plain copies, tested on the GPU."""
import numpy as np

from pydem.backends.cuda_backend import CudaBackend
from pydem.bench.scenes import sc_dense
from pydem.model import Model


def _fake(n, rotation=True):
    be = CudaBackend.__new__(CudaBackend)
    be.model = Model.from_scene(sc_dense(2, friction=rotation, precision="float32", backend="numpy"))
    be.rdt = np.float32
    be.n = n
    be.flags = ["-DP_R=0.0005", "-DP_M=1.3e-06"]
    return be


def test_state_from_host_copies_is_in_id_order_with_the_reference_velocity():
    rng = np.random.default_rng(0)
    n = 50
    be = _fake(n)
    ids = rng.permutation(n).astype(np.int32) + 100
    X = rng.normal(size=(n, 4)).astype(np.float32)
    VH = rng.normal(size=(n, 4)).astype(np.float32)
    AP = rng.normal(size=(3, n)).astype(np.float32)          # a(t - dt), structure of arrays
    WH = rng.normal(size=(n, 4)).astype(np.float32)
    ALP = rng.normal(size=(3, n)).astype(np.float32)
    out = be._state_from(dict(ids=ids, X=X, VH=VH, AP=AP, WH=WH, ALP=ALP))
    o = np.argsort(ids)
    half = np.float32(0.5 * be.model.dt)
    assert np.array_equal(out["id"], np.sort(ids).astype(np.int64))
    assert np.array_equal(out["position"], X[o, :3].astype(np.float64))
    assert np.array_equal(out["velocity"], (VH[o, :3] + half * AP.T[o]).astype(np.float64))
    assert np.array_equal(out["angular_velocity"], (WH[o, :3] + half * ALP.T[o]).astype(np.float64))
    assert np.all(out["radius"] == np.float64(np.float32(5e-4))) and np.all(out["mass"] == np.float64(np.float32(1.3e-6)))
    assert np.all(out["material"] == 0)


def test_state_from_without_stored_acceleration_uses_the_stored_estimate():
    rng = np.random.default_rng(1)
    n = 20
    be = _fake(n, rotation=False)
    ids = np.arange(n, dtype=np.int32)[::-1].copy()
    X = rng.normal(size=(n, 4)).astype(np.float32)          # w holds v_est.x
    V = rng.normal(size=(n, 2)).astype(np.float32)          # v_est.y, v_est.z
    out = be._state_from(dict(ids=ids, X=X, V=V))
    o = np.argsort(ids)
    assert np.array_equal(out["velocity"], np.stack([X[:, 3], V[:, 0], V[:, 1]], 1)[o].astype(np.float64))
    assert np.all(out["angular_velocity"] == 0)


class _PathSim:
    """Stands in for the device in CudaBackend.advance: a path that grows by `rate(step)` per step, the
    kernel's stale check (path > skin/2), and a re-sort that resets the path."""

    def __init__(self, be, rate):
        self.be, self.rate, self.path, self.worst, self.resorts = be, rate, 0.0, 0.0, 0

    def install(self):
        be = self.be
        be._path_max = lambda: self.path
        be._launch = self._launch
        be._swap = lambda: None
        be._resort = self._resort
        be._raise_errors = lambda: None
        be._path_prev, be._since_check, be.step, be.n_rebuilds = 0.0, 0, 0, 0

    def _launch(self, mode, step):
        self.path += self.rate(step)
        self.worst = max(self.worst, self.path)

    def _resort(self):
        self.path = 0.0
        self.resorts += 1
        self.be._path_prev, self.be._since_check = 0.0, 0


def test_host_check_keeps_fast_particles_inside_the_list_limit():
    """The re-sort comes before any particle's path passes skin/2 (the list's limit), for particles
    moving a large part of the skin per step, accelerating ones, and one step per advance() call."""
    be = _fake(10)
    skin = be.model.skin
    cases = {
        "0.13 skin per step": lambda s: 0.13 * skin,
        "accelerating": lambda s: skin * min(0.2, 1e-3 * (1.02 ** s)),
        "slow": lambda s: 1e-4 * skin,
    }
    for name, rate in cases.items():
        for per_call in (1, 100):
            sim = _PathSim(be, rate)
            sim.install()
            for k in range(0, 2000, per_call):
                be.advance(per_call, k)
            assert sim.worst <= 0.5 * skin, (name, per_call, sim.worst / skin)
            assert sim.resorts > 0 or name == "slow"


def test_state_from_copies_already_in_id_order_equals_the_sorting_path():
    """state_deferred hands over copies sorted by id on the device; the host then skips its sort.
    Same result as sorting the device-order copies on the host."""
    rng = np.random.default_rng(4)
    n = 64
    be = _fake(n)
    ids = rng.choice(10 * n, n, replace=False).astype(np.int32)
    c = dict(ids=ids, X=rng.normal(size=(n, 4)).astype(np.float32), VH=rng.normal(size=(n, 4)).astype(np.float32),
             AP=rng.normal(size=(3, n)).astype(np.float32), WH=rng.normal(size=(n, 4)).astype(np.float32),
             ALP=rng.normal(size=(3, n)).astype(np.float32))
    o = np.argsort(ids)
    ordered = {k: (v[:, o] if k in ("AP", "ALP") else v[o]) for k, v in c.items()}
    a, b = be._state_from(c), be._state_from(ordered)
    for k in a:
        assert np.array_equal(a[k], b[k]), k


def test_step_block_size_follows_the_kernel_flags(monkeypatch):
    """The host launches the step kernels with the block size the kernels were built for
    (STEP_BLOCK, 128 unless a launch knob sets it), and refuses tuning input that is not a launch knob."""
    import pytest
    from pydem.backends import kernel_loader as kl
    assert kl.define_value(["-DFRICTION", "-DSLOTS=10"], "STEP_BLOCK", 128) == 128
    monkeypatch.setenv("PYDEM_KERNEL_DEFINES", "-DSTEP_BLOCK=64")
    assert kl.define_value(["-DSLOTS=10"] + list(kl.tuning_defines()), "STEP_BLOCK", 128) == 64
    monkeypatch.setenv("PYDEM_KERNEL_DEFINES", "-O3")
    with pytest.raises(ValueError, match="only -D flags"):
        kl.tuning_defines()
    # the integer knobs need values the launch can use (a bare -DSTEP_BLOCK would build 1-thread blocks);
    # a name no kernel reads is refused rather than passed on to do nothing
    for bad, why in (("-DSTEP_BLOCK", "STEP_BLOCK needs a positive integer"), ("-DSTEP_BLOCK=x", "STEP_BLOCK needs"),
                     ("-DSTEP_BLOCK=48", "multiple of 32"), ("-DSTEP_BLOCK=2048", "at most 1024"),
                     ("-DSTEP_MINBLOCKS=0", "STEP_MINBLOCKS needs"), ("-DSLOTS=32", "set by the scene"),
                     ("-DFRICTION", "set by the scene"), ("-DP_DT=1e-9", "set by the scene"),
                     ("-DSTEP_THREADS=4", "not a tuning knob")):
        monkeypatch.setenv("PYDEM_KERNEL_DEFINES", bad)
        with pytest.raises(ValueError, match=why):
            kl.tuning_defines()
    monkeypatch.setenv("PYDEM_KERNEL_DEFINES", "-DSTEP_MINBLOCKS=6 -DSTEP_BLOCK=256")
    fl = ["-DSLOTS=10"] + list(kl.tuning_defines())
    assert (kl.define_value(fl, "STEP_MINBLOCKS", 4), kl.define_value(fl, "STEP_BLOCK", 128)) == (6, 256)
