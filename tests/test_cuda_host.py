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
    (STEP_BLOCK, 128 unless a tuning flag sets it), and refuses tuning input that is not -D."""
    import pytest
    from pydem.backends import kernel_loader as kl
    assert kl.define_value(["-DFRICTION", "-DSLOTS=10"], "STEP_BLOCK", 128) == 128
    monkeypatch.setenv("PYDEM_KERNEL_DEFINES", "-DSTAGE_PARTNERS -DSTEP_BLOCK=64")
    assert kl.define_value(["-DSLOTS=10"] + list(kl.tuning_defines()), "STEP_BLOCK", 128) == 64
    monkeypatch.setenv("PYDEM_KERNEL_DEFINES", "-O3")
    with pytest.raises(ValueError, match="only -D flags"):
        kl.tuning_defines()
    # the integer knobs need values the launch can use (a bare -DSTEP_BLOCK would build 1-thread blocks)
    for bad, why in (("-DSTEP_BLOCK", "STEP_BLOCK needs a positive integer"), ("-DSTEP_LANES=x", "STEP_LANES needs"),
                     ("-DSTEP_BLOCK=48", "multiple of 32"), ("-DSTEP_LANES=3", "power of two"),
                     ("-DSTEP_MINBLOCKS=0", "STEP_MINBLOCKS needs"), ("-DSLOTS=32", "set by the scene"),
                     ("-DFRICTION", "set by the scene"), ("-DP_DT=1e-9", "set by the scene")):
        monkeypatch.setenv("PYDEM_KERNEL_DEFINES", bad)
        with pytest.raises(ValueError, match=why):
            kl.tuning_defines()
    monkeypatch.setenv("PYDEM_KERNEL_DEFINES", "-DSTEP_LANES=4 -DSTEP_BLOCK=256")
    fl = ["-DSLOTS=10"] + list(kl.tuning_defines())
    assert (kl.define_value(fl, "STEP_LANES", 1), kl.define_value(fl, "STEP_BLOCK", 128)) == (4, 256)


def test_stage_partners_is_left_out_where_the_build_cannot_take_it(monkeypatch):
    """STAGE_PARTNERS stays where it fits 48 KB of shared memory on sm_80 or newer; elsewhere the
    build goes on without it and says why (a mixed-precision run with rotation and 12 slots, or
    history slots grown during a run, would otherwise stop with a compile error)."""
    import pytest
    from pydem.backends import kernel_loader as kl
    monkeypatch.setenv("PYDEM_KERNEL_DEFINES", "-DSTAGE_PARTNERS -DSTEP_BLOCK=64")
    f32 = ["-DFRICTION", "-DROTATION", "-DSLOTS=10"]                   # 10 x 64 x 40 B = 25.6 KB
    assert "-DSTAGE_PARTNERS" in kl.build_tuning(f32, 90)
    with pytest.warns(RuntimeWarning, match="no cp.async"):
        assert "-DSTAGE_PARTNERS" not in kl.build_tuning(f32, 75)
    f64 = ["-DFRICTION", "-DROTATION", "-DREAL_DOUBLE", "-DSLOTS=12"]   # 12 x 64 x 80 B = 61 KB
    assert kl.stage_bytes(f64 + ["-DSTEP_BLOCK=64"]) == 12 * 64 * 80
    with pytest.warns(RuntimeWarning, match="61440 B of shared memory"):
        kept = kl.build_tuning(f64, 90)
    assert "-DSTAGE_PARTNERS" not in kept and "-DSTEP_BLOCK=64" in kept
    monkeypatch.setenv("PYDEM_KERNEL_DEFINES", "-DSTAGE_PARTNERS -DSTEP_BLOCK=64 -DSTEP_LANES=4")
    assert "-DSTAGE_PARTNERS" in kl.build_tuning(f64, 90)               # 3 slots a lane: 15 KB


def test_window_columns_are_left_out_where_the_build_cannot_take_them(monkeypatch):
    """STAGE_REST goes first (the window stays) when the window and the columns pass 48 KB of shared
    memory; both go on a GPU without cp.async. Each time the build says why."""
    import pytest
    from pydem.backends import kernel_loader as kl
    monkeypatch.setenv("PYDEM_KERNEL_DEFINES", "-DSTAGE_WINDOW=64 -DSTAGE_REST=2")
    f32 = ["-DFRICTION", "-DROTATION", "-DSLOTS=12"]                    # 10,240 + 128 x (80 + 144 + 32) B
    assert set(kl.build_tuning(f32, 90)) == {"-DSTAGE_WINDOW=64", "-DSTAGE_REST=2"}
    with pytest.warns(RuntimeWarning, match="no cp.async"):
        assert kl.build_tuning(f32, 75) == ()
    f64 = ["-DFRICTION", "-DROTATION", "-DREAL_DOUBLE", "-DCREAL_DOUBLE", "-DSLOTS=12"]   # 20 KB + 32 KB
    assert kl.window_bytes(f64 + ["-DSTAGE_WINDOW=64", "-DSTAGE_REST=2"]) == (256 * 80, 128 * (160 + 12 * 24 + 64))
    with pytest.warns(RuntimeWarning, match="STAGE_REST left out of this build: the window and columns"):
        assert kl.build_tuning(f64, 90) == ("-DSTAGE_WINDOW=64",)


def test_default_tuning_is_overridden_flag_by_flag(monkeypatch):
    """A build takes DEFAULT_TUNING for its kind (frictional or not) unless PYDEM_KERNEL_DEFINES sets the
    same name, names another staging flag (the staging flags are one choice), or says -DNO_DEFAULT_TUNING;
    the defaults pass the same shared-memory checks as the variables' flags."""
    import pytest
    from pydem.backends import kernel_loader as kl
    monkeypatch.setattr(kl, "DEFAULT_TUNING", {"frictional": ("-DSTAGE_WINDOW=64", "-DSTAGE_REST=2"),
                                               "frictionless": ("-DSTEP_MINBLOCKS=12",)})
    fr, nf = ["-DFRICTION", "-DROTATION", "-DSLOTS=7"], ["-DSLOTS=7"]
    for env, want_fr, want_nf in (
            ("", ("-DSTAGE_WINDOW=64", "-DSTAGE_REST=2"), ("-DSTEP_MINBLOCKS=12",)),
            ("-DFAST_MATH", ("-DSTAGE_WINDOW=64", "-DSTAGE_REST=2", "-DFAST_MATH"), ("-DSTEP_MINBLOCKS=12", "-DFAST_MATH")),
            ("-DSTAGE_WINDOW=32", ("-DSTAGE_WINDOW=32",), ("-DSTEP_MINBLOCKS=12", "-DSTAGE_WINDOW=32")),
            ("-DSTAGE_PARTNERS -DSTEP_MINBLOCKS=6", ("-DSTAGE_PARTNERS", "-DSTEP_MINBLOCKS=6"),
             ("-DSTAGE_PARTNERS", "-DSTEP_MINBLOCKS=6")),
            ("-DNO_DEFAULT_TUNING", (), ()),
            ("-DNO_DEFAULT_TUNING -DSTEP_LANES=4", ("-DSTEP_LANES=4",), ("-DSTEP_LANES=4",))):
        monkeypatch.setenv("PYDEM_KERNEL_DEFINES", env)
        assert kl.build_tuning(fr, 90) == want_fr, env
        assert kl.build_tuning(nf, 90) == want_nf, env
    # a default this build can't take goes quietly (the build's own choice); the same flag set by the
    # user warns with the reason
    import warnings
    monkeypatch.setenv("PYDEM_KERNEL_DEFINES", "")
    big = ["-DFRICTION", "-DROTATION", "-DREAL_DOUBLE", "-DCREAL_DOUBLE", "-DSLOTS=12"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert kl.build_tuning(big, 90) == ("-DSTAGE_WINDOW=64",)
        assert kl.build_tuning(fr, 75) == ()
    monkeypatch.setenv("PYDEM_KERNEL_DEFINES", "-DSTAGE_WINDOW=64 -DSTAGE_REST=2")
    with pytest.warns(RuntimeWarning, match="STAGE_REST left out of this build"):
        assert kl.build_tuning(big, 90) == ("-DSTAGE_WINDOW=64",)
