"""The host half of the CUDA backend's state() (runs without a GPU): id order, velocity estimate,
monodisperse radius/mass from the build flags. The device half is plain copies, tested on the GPU."""
import numpy as np

from pydem.backends.cuda_backend import CudaBackend
from pydem.bench_scenes import sc_dense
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
