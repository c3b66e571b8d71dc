"""Snapshots: H5MD layout, XDMF, contact data, atomic writes under SIGKILL, per-rank parts joined by a
virtual dataset, background-writer errors, and clear errors for corrupt, truncated and foreign files."""
import copy
import io
import os
from pathlib import Path
import signal
import subprocess
import sys
import textwrap
import time
import types
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest

from pydem import Domain, Material, Particles, Scene, Simulation
from pydem.contact_forces import contact_data
from pydem.io import RunWriter, SnapshotError, list_snapshots, read_checkpoint, read_snapshot, write_snapshot
from pydem.restart import write_checkpoint
from pydem.io.parallel import part_name, write_master, write_part
from pydem.run_loop import execute
from pydem.scene_file import RunSpec

from io_scenes import agitated_box

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sim():
    s = Simulation(agitated_box())
    s.run(steps=120)
    return s


@pytest.fixture
def snap_file(tmp_path, sim):
    st = sim.state()
    return write_snapshot(tmp_path / "snap_0000000120.h5", st, sim.snapshot_meta(), contact_data(sim, st))


def test_layout_is_h5md_and_self_describing(snap_file, sim):
    with h5py.File(snap_file, "r") as f:
        assert tuple(f["h5md"].attrs["version"]) == (1, 1)
        assert f["h5md/creator"].attrs["name"] == "pydem"
        for q in ("position", "velocity", "angular_velocity", "radius", "id", "mass", "material"):
            g = f[f"particles/all/{q}"]
            assert g["step"][0] == 120 and g["time"][0] == pytest.approx(sim.time)
            assert g["value"].shape[:2] == (1, sim.n)
        v = f["particles/all/position/value"]
        assert v.compression == "gzip" and v.shuffle and v.chunks is not None
        p = f["parameters"].attrs
        assert p["n_particles"] == sim.n and p["backend"] == "numpy" and '"materials"' in p["scene"]
        assert list(f["particles/all/box"].attrs["boundary"]) == ["periodic", "none", "none"]
        assert f["observables/wall_force/value"].shape == (1, 4, 3)
        assert "contacts/normal_force" in f


def test_roundtrip_id_order(snap_file, sim):
    st = sim.state()
    snap = read_snapshot(snap_file)
    for k in ("position", "velocity", "angular_velocity", "radius", "mass", "id", "material"):
        assert np.array_equal(snap[k], st[k]), k
    assert snap["step"] == 120 and snap["periodic"] == (True, False, False)
    assert snap["scene"]["n_particles"] == sim.n


def _row_sums(sim, c):
    """Force and torque on each particle (state order) summed from the contact rows `c`."""
    st = sim.state()
    n = sim.n
    pos = {int(i): k for k, i in enumerate(st["id"])}
    F = np.zeros((n, 3))
    T = np.zeros((n, 3))
    r = st["radius"]
    for a, b, fn, ft, d in zip(c["i"], c["j"], c["normal_force"], c["tangential_force"], c["branch"]):
        ia, ib = pos[int(a)], pos[int(b)]
        F[ia] += fn + ft
        F[ib] -= fn + ft
        nrm = d / np.linalg.norm(d)
        T[ia] += r[ia] * np.cross(nrm, ft)
        T[ib] += r[ib] * np.cross(nrm, ft)
    for p, fn, ft, w in zip(c["wall_particle"], c["wall_normal_force"], c["wall_tangential_force"], c["wall"]):
        ip = pos[int(p)]
        F[ip] += fn + ft
        T[ip] += r[ip] * np.cross(-sim.model.walls.axis[w], ft)     # (planes: the axis is the normal)
    return F, T


def _backend_next_forces(sim):
    """The NumPy backend's next force evaluation (on a copy: it commits the touch state), less the ended
    contacts' deferred corrections (no contact row reports them); state order."""
    be = copy.deepcopy(sim.backend)
    Fb, Tb = be._forces(*be.velocity_estimate(), commit=True)
    if be.f_ended is not None:
        Fb = Fb - be.f_ended
    o = np.argsort(be.id)
    return Fb[o], (Tb[o] if Tb is not None else np.zeros_like(Fb))


def test_contact_forces_sum_to_backend_forces():
    s = Simulation(agitated_box())
    s.run(steps=60)
    while s.backend._needs_rebuild():
        s.run(steps=1)
    c = contact_data(s)
    F, T = _row_sums(s, c)
    Fb, Tb = _backend_next_forces(s)
    scale = np.abs(Fb).max()
    assert len(c["i"]) > 2 * s.n and np.any(np.linalg.norm(c["tangential_force"], axis=1) > 0)
    np.testing.assert_allclose(F, Fb, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(T, Tb, rtol=0, atol=1e-10 * np.abs(Tb).max())
    assert np.allclose(c["wall_force"].sum(0), -(F.sum(0) - 0), atol=1e-9 * scale)


@pytest.mark.parametrize("clamp", [False, True], ids=["unclamped", "clamped"])
@pytest.mark.parametrize("kind", ["pair", "wall-friction"])
def test_contact_forces_take_the_phase_corrections(kind, clamp):
    """At every step of 40 collisions (each starting at its own phase of the step), the snapshot's contact
    forces are the backend's: first samples take their share of the step window (and, with friction,
    their stretched history), the clamped law its kink's share. (They were plain samples: a first sample
    then differs by gamma ddot (u - 1/2) + k (delta - delta_prev) (u - 1/2)^2 / 2.)"""
    from dataclasses import replace
    from test_accuracy_phase import pair_scene, phases, wall_scene
    scene = pair_scene(0.5, 50, phases(40)) if kind == "pair" else wall_scene(0.5, 50, phases(40), 0.1, 0.5)
    s = Simulation(replace(scene, options=replace(scene.options, clamp_normal=clamp)))
    firsts = 0
    for _ in range(60):
        c = contact_data(s)
        F, T = _row_sums(s, c)
        Fb, Tb = _backend_next_forces(s)
        scale = max(np.abs(Fb).max(), 1e-30)
        np.testing.assert_allclose(F, Fb, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(T, Tb, rtol=0, atol=1e-12 * max(np.abs(Tb).max(), 1e-30))
        firsts += int(s.step == 2) * (len(c["i"]) + len(c["wall_particle"]))
        s.run(steps=1)
    assert firsts == 40                       # every collision's first sample was compared


def test_run_folder_and_xdmf(tmp_path):
    out = tmp_path / "run"
    spec = RunSpec(steps=60, output_dir=str(out), snapshot_every=20, contacts=True)
    assert execute(agitated_box(n=4), spec, progress=False, out=io.StringIO()) == 0
    snaps = list_snapshots(out)
    assert [read_snapshot(p)["step"] for p in snaps] == [0, 20, 40, 60]
    root = ET.parse(out / "run.xdmf").getroot()
    grids = root.findall("./Domain/Grid/Grid")
    times = [float(g.find("Time").get("Value")) for g in grids]
    assert len(grids) == 4 and times == sorted(times)
    for g in grids:
        for item in g.iter("DataItem"):
            if item.get("Format") == "HDF":
                fname, dset = item.text.strip().split(":")
                with h5py.File(out / fname, "r") as f:
                    assert f[dset].shape == tuple(int(x) for x in item.get("Dimensions").split())
    assert (out / "checkpoint_0000000060.h5").exists()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_sigkill_during_write_leaves_previous_snapshot_intact(tmp_path):
    target = tmp_path / "snap.h5"
    code = textwrap.dedent(f"""
        import numpy as np, sys
        from pydem.io import write_snapshot
        n = 400_000
        rng = np.random.default_rng(0)
        st = dict(position=rng.random((n, 3)), velocity=rng.random((n, 3)), angular_velocity=rng.random((n, 3)),
                  radius=rng.random(n), mass=rng.random(n), id=np.arange(n), material=np.zeros(n, np.int32))
        step = 0
        while True:
            st["step"], st["time"] = step, step * 1e-3
            write_snapshot({str(target)!r}, st, dict(precision="float64"))
            print(step, flush=True)
            step += 1
    """)
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout.readline().strip() == "0"       # one complete snapshot on disk
        tmp = target.with_name(f".{target.name}.tmp{proc.pid}")
        deadline = time.time() + 60
        while not tmp.exists() or tmp.stat().st_size < 1_000_000:   # the next write is under way
            assert time.time() < deadline and proc.poll() is None
            time.sleep(0.002)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    done = [int(x) for x in proc.stdout.read().split()]
    snap = read_snapshot(target)
    assert snap["step"] in ([0] + done)[-2:]                # the last complete write, never a torn one
    assert snap["n"] == 400_000 and np.all(np.isfinite(snap["position"]))
    assert tmp.exists()                                     # what the killed writer left: the temp file


def test_per_rank_parts_joined_by_virtual_dataset(tmp_path, sim, monkeypatch):
    st = sim.state()
    st["step"], st["time"] = sim.step, sim.time
    meta = sim.snapshot_meta()
    owner = (st["position"][:, 0] > np.median(st["position"][:, 0])).astype(int)   # two "ranks" by space
    counts = []
    for rank in (0, 1):
        sel = np.flatnonzero(owner == rank)[::-1]          # a rank's own order, not id order
        part = {k: st[k][sel] for k in ("position", "velocity", "angular_velocity", "radius", "mass", "id",
                                         "material")}
        part.update(step=st["step"], time=st["time"])
        write_part(tmp_path / "snap_0000000120.h5", rank, part, meta)
        counts.append(len(sel))
    master = write_master(tmp_path / "snap_0000000120.h5", counts, st, meta)
    assert part_name(master, 1).exists()
    monkeypatch.chdir(tmp_path.parent)                     # sources resolve relative to the master file
    snap = read_snapshot(master)
    for k in ("position", "velocity", "angular_velocity", "radius", "mass", "id", "material"):
        assert np.array_equal(snap[k], st[k]), k
    with h5py.File(master, "r") as f:
        assert f["particles/all/position/value"].is_virtual


def test_a_missing_part_is_a_clear_error(tmp_path, sim):
    """A joined snapshot whose part file is gone would read that rank's particles as zeros: an error."""
    st = sim.state()
    st["step"], st["time"] = sim.step, sim.time
    meta = sim.snapshot_meta()
    half = np.arange(sim.n) < sim.n // 2
    for rank, sel in enumerate((half, ~half)):
        write_part(tmp_path / "snap_0000000120.h5", rank, {**{k: st[k][sel] for k in
                   ("position", "velocity", "angular_velocity", "radius", "mass", "id", "material")},
                   "step": st["step"], "time": st["time"]}, meta)
    master = write_master(tmp_path / "snap_0000000120.h5", [int(half.sum()), int((~half).sum())], st, meta)
    assert read_snapshot(master)["n"] == sim.n
    with h5py.File(master, "r") as f:       # what the joining file says of the parts' data
        assert f["parameters"].attrs["compression"].startswith("gzip level 1 + shuffle")
    with h5py.File(part_name(master, 1), "r") as f:
        assert f["particles/all/position/value"].compression == "gzip"
    part_name(master, 1).unlink()
    with pytest.raises(SnapshotError, match=r"snap_0000000120\.rank00001\.h5 is missing"):
        read_snapshot(master)
    with h5py.File(master, "r") as f:       # plain h5py sees the gap: ids -1 and NaN, not zeros
        ids, r = f["particles/all/id/value"][0], f["particles/all/radius/value"][0]
        mat = f["particles/all/material/value"][0]
    gap = int((~half).sum())
    assert np.sum(ids == -1) == gap and np.sum(np.isnan(r)) == gap and np.sum(mat == -1) == gap
    assert np.array_equal(np.sort(ids[ids >= 0]), np.sort(st["id"][half]))


class _RankView:
    """One of two emulated ranks of `sim`: it owns the particles of one half of the box."""

    def __init__(self, sim, rank):
        self._sim, self._rank = sim, rank

    def __getattr__(self, name):
        return getattr(self._sim, name)

    def local_state_deferred(self):
        st = self._sim.state()
        mine = (st["position"][:, 0] > np.median(st["position"][:, 0])) == bool(self._rank)
        part = {k: v[mine][::-1] for k, v in st.items() if isinstance(v, np.ndarray)}   # (no set order)
        part["step"], part["time"] = st["step"], st["time"]
        return lambda: part


def _two_ranks(tmp_path, sim, monkeypatch, rank1_part):
    """Two ranks' PartsWriters on threads (MPI ranks in a run), each taking one snapshot of `sim` and
    closing. `rank1_part(write, rank0_looked)` stands in for rank 1 writing its part (`write()` writes it;
    `rank0_looked` is set once rank 0 has looked whether the joining file exists, 0.3 s after its
    snapshot). Returns (writers, exceptions by rank, [whether rank 0 saw the joining file then])."""
    import threading
    from pydem.io import parts_writer
    from pydem.io.parts_writer import PartsWriter
    gate, shared, looked = threading.Barrier(2), {}, threading.Event()

    def bcast(obj):                             # rank 0's obj on both, as comm.bcast
        if obj is not None:
            shared["v"] = obj
        gate.wait()
        return shared["v"]
    orig = parts_writer.write_part

    def write_part_(path, rank, *a, **k):
        if rank == 1:
            return rank1_part(lambda: orig(path, rank, *a, **k), looked)
        return orig(path, rank, *a, **k)
    monkeypatch.setattr(parts_writer, "write_part", write_part_)
    writers, errors, early = {}, {}, []

    def rank(r):
        try:
            w = writers[r] = PartsWriter(tmp_path, r, 2, bcast)
            w.snapshot(_RankView(sim, r))
            if r == 0:
                time.sleep(0.3)
                early.append((tmp_path / "snap_0000000120.h5").exists())
                looked.set()
            w.close()
        except BaseException as exc:
            errors[r] = exc
            looked.set()
    threads = [threading.Thread(target=rank, args=(r,)) for r in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert not any(t.is_alive() for t in threads)
    return writers, errors, early


def test_parts_writer_joins_every_ranks_part(tmp_path, sim, monkeypatch):
    """Each rank writes its own particles, rank 0 joins them once both parts of this run are on disk:
    not before rank 1's part comes, and never the part an earlier run left in the folder. The joined
    file reads as the whole state; the run folder lists it once, the XDMF indexes it."""
    stale = part_name(tmp_path / "snap_0000000120.h5", 1, 2)
    write_part(tmp_path / "snap_0000000120.h5", 1, {**{k: v[:3] for k, v in sim.state().items()
                                                       if isinstance(v, np.ndarray)}, "step": 120, "time": 0.0},
               sim.snapshot_meta(), nranks=2)        # an earlier run's part of the same step, 3 particles

    def late(write, rank0_looked):                  # rank 1's part comes late: rank 0 must wait for it
        rank0_looked.wait(10)
        return write()
    writers, errors, early = _two_ranks(tmp_path, sim, monkeypatch, late)
    assert not errors and early == [False]
    master = tmp_path / "snap_0000000120.h5"
    snap, st = read_snapshot(master), sim.state()
    for k in ("id", "position", "velocity", "angular_velocity", "radius"):
        assert np.array_equal(snap[k], st[k]), k
    assert list_snapshots(tmp_path) == [master]
    topo = ET.parse(tmp_path / "run.xdmf").getroot().find(".//Topology")
    assert topo.get("NumberOfElements") == str(sim.n)
    assert writers[1].written == [stale] and writers[0].written[-1] == master


def test_a_run_on_another_rank_count_never_breaks_an_existing_joining_file(tmp_path, sim, monkeypatch):
    """snap_120.h5 joins two ranks' parts (a first attempt). A restart on three ranks writes its parts of
    the same step and is killed before its joining file: the old file must still read as the whole state
    (the parts used to share the name snap_<step>.rank<r>.h5, and a 3-rank part overwrote a 2-rank one).
    Once the 3-rank joining file is written, it reads right and the 2-rank parts are gone."""
    from pydem.io.parts_writer import PartsWriter
    writers, errors, _ = _two_ranks(tmp_path, sim, monkeypatch, lambda write, looked: write())
    assert not errors
    master, st = tmp_path / "snap_0000000120.h5", sim.state()
    meta = sim.snapshot_meta()
    thirds = np.array_split(np.arange(sim.n), 3)
    three = [PartsWriter(tmp_path, r, 3, lambda obj: "second-run", background=False) for r in range(3)]
    for r in (0, 1):                                 # ranks 0 and 1 of 3 wrote their parts, then the kill
        part = {**{k: st[k][thirds[r]] for k in ("position", "velocity", "angular_velocity", "radius", "mass",
                                                  "id", "material")}, "step": sim.step, "time": sim.time}
        three[r]._do(("part", master, lambda part=part: part, meta))
    snap = read_snapshot(master)
    for k in ("id", "position", "velocity", "radius"):
        assert np.array_equal(snap[k], st[k]), k
    part = {**{k: st[k][thirds[2]] for k in ("position", "velocity", "angular_velocity", "radius", "mass",
                                              "id", "material")}, "step": sim.step, "time": sim.time}
    three[2]._do(("part", master, lambda: part, meta))
    three[0]._do(("master", master, dict(step=sim.step, time=sim.time, n=sim.n), meta, "float64"))
    snap = read_snapshot(master)
    for k in ("id", "position", "velocity", "radius"):
        assert np.array_equal(snap[k], st[k]), k
    with h5py.File(master, "r") as f:
        assert f["parameters"].attrs["nranks"] == 3
    assert sorted(p.name for p in tmp_path.glob("snap_0000000120.*rank*")) == \
        [part_name(master, r, 3).name for r in range(3)]
    assert list_snapshots(tmp_path) == [master]


def test_a_rank_that_cannot_write_its_part_stops_rank_0_at_once(tmp_path, sim, monkeypatch):
    """Rank 1's part fails (a full disk): rank 0 does not wait out its timeout for it, it reports rank 1's
    error, naming the part, as a file error; no joining file is written."""
    from pydem.errors import OutputError

    def full(write, rank0_looked):
        raise OSError(28, "No space left on device")
    t0 = time.monotonic()
    writers, errors, _ = _two_ranks(tmp_path, sim, monkeypatch, full)
    assert time.monotonic() - t0 < 20
    assert isinstance(errors.get(1), OutputError) and isinstance(errors.get(0), OutputError)
    assert "rank 1 could not write snap_0000000120.np00002.rank00001.h5" in str(errors[0]) and "No space left" in str(errors[0])
    assert not (tmp_path / "snap_0000000120.h5").exists()


def test_writer_error_is_raised_not_swallowed(tmp_path, sim):
    w = RunWriter(tmp_path)
    (tmp_path / "snap_0000000120.h5").mkdir()              # the rename onto it fails
    w.snapshot(sim)
    with pytest.raises(RuntimeError, match="snapshot writer failed"):
        w.close()


def test_unstable_run_stops_with_status_3_and_clean_snapshots(tmp_path, capsys):
    p = Particles(position=[[-6e-4, 0, 0], [6e-4, 0, 0]], radius=5e-4, velocity=[[40.0, 0, 0], [-40.0, 0, 0]])
    scene = Scene(particles=p, materials=[Material(k=1000.0, restitution=0.9)],
                  domain=Domain((-0.01,) * 3, (0.01,) * 3), dt=2e-7)
    out = tmp_path / "bad"
    rc = execute(scene, RunSpec(steps=2000, output_dir=str(out), snapshot_every=1), progress=False, out=io.StringIO())
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 3 and len(err) == 1 and "unstable at step" in err[0] and "ids [0, 1]" in err[0]
    snaps = list_snapshots(out)
    assert snaps
    for s in snaps:
        d = read_snapshot(s)
        assert all(np.all(np.isfinite(d[k])) for k in ("position", "velocity", "angular_velocity"))


def _enospc_at_call(monkeypatch, module, name, k) -> list:
    """module.name raises ENOSPC at its k-th call and runs as it is otherwise; -> the files of the calls
    (each call's first argument, or its file name when that is an open HDF5 file)."""
    import errno
    real, calls = getattr(module, name), []

    def failing(first, *a, **kw):
        calls.append(getattr(first, "filename", first))
        if len(calls) == k:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(first, *a, **kw)
    monkeypatch.setattr(module, name, failing)
    return calls


def test_full_disk_stops_with_status_74_and_earlier_files_intact(tmp_path, capsys, monkeypatch):
    """A write that fails (here: ENOSPC on the third snapshot) stops the run with one line naming the
    file and the cause, exit status 74; the snapshots written before still read."""
    from pydem.io import h5md
    calls = _enospc_at_call(monkeypatch, h5md, "write_h5md", 3)   # inside the real write: the temporary exists
    out = tmp_path / "full"
    rc = execute(agitated_box(), RunSpec(steps=400, output_dir=str(out), snapshot_every=50), progress=False,
                 out=io.StringIO())
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 74
    assert len(err) == 1 and "No space left on device" in err[0] and "snap_0000000100.h5" in err[0]
    snaps = list_snapshots(out)
    assert [s.name for s in snaps] == ["snap_0000000000.h5", "snap_0000000050.h5"]
    for s in snaps:
        assert np.all(np.isfinite(read_snapshot(s)["position"]))
    assert len(calls) == 3 and ".snap_0000000100.h5.tmp" in calls[2]    # the failure hit a temporary file
    assert not [p for p in out.iterdir() if p.name.startswith(".")]      # ... and it was cleaned up


def test_a_full_disk_at_the_xdmf_index_names_the_index(tmp_path, capsys, monkeypatch):
    """The disk fills after a snapshot is in place, while the XDMF index is rewritten: the one line
    names run.xdmf, not the snapshot, which is whole and reads (found on a 2 MB tmpfs, where the error
    blamed snap_0000003000.h5, a complete file)."""
    from pydem.io import writer
    _enospc_at_call(monkeypatch, writer, "write_xdmf", 2)
    out = tmp_path / "full"
    rc = execute(agitated_box(), RunSpec(steps=400, output_dir=str(out), snapshot_every=50), progress=False,
                 out=io.StringIO())
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 74 and len(err) == 1 and "No space left on device" in err[0]
    assert "run.xdmf" in err[0] and "snap_0000000050.h5" not in err[0], err[0]
    snaps = list_snapshots(out)
    assert [s.name for s in snaps] == ["snap_0000000000.h5", "snap_0000000050.h5"]
    assert read_snapshot(snaps[-1])["step"] == 50


def _tmpfs(path, size):
    """Mount a tmpfs of `size` at `path` (root and a mount(8) that may: else skip)."""
    import shutil
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small tmpfs needs root")
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    if r.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")


@pytest.mark.parametrize("size", ["1500k", "1700k"])
def test_pydem_run_on_a_full_tmpfs_ends_with_74_and_one_line(tmp_path, size):
    """`pydem run settle` into a tmpfs too small for its snapshots, as a job would meet a full disk:
    status 74 and one error line, no traceback, no temporary left, the earlier snapshots whole. On
    1700k the disk filled inside an HDF5 file: h5py printed 18 tracebacks while letting the file's
    objects go, and HDF5 2.0 crashed at interpreter shutdown (exit 139)."""
    mnt = tmp_path / "small"
    _tmpfs(mnt, size)
    try:
        r = subprocess.run([sys.executable, "-m", "pydem", "run", "settle", "--out", str(mnt / "run"), "--steps",
                            "3000", "--every", "200", "--quiet"], capture_output=True, text=True, timeout=600)
        assert r.returncode == 74, r.stderr[-3000:]
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("pydem: error:") and "No space left" in lines[0], r.stderr[-3000:]
        files = sorted(p.name for p in (mnt / "run").iterdir())
        assert not [f for f in files if f.startswith(".")], files
        snaps = list_snapshots(mnt / "run")
        assert len(snaps) >= 3
        for s in snaps:
            assert read_snapshot(s)["position"].shape == (2000, 3)
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def test_h5py_release_errors_are_left_out_and_others_kept(monkeypatch):
    """The hooks drop only the RuntimeError h5py's own code raises for a failed write's objects."""
    from pydem.io import writer
    seen = []
    monkeypatch.setattr(sys, "excepthook", lambda t, v, tb: seen.append(v))
    monkeypatch.setattr(sys, "unraisablehook", lambda u: seen.append(u.exc_value))
    writer.quiet_h5py_release_errors()
    report = textwrap.dedent("""
        import sys, types
        def release():
            raise RuntimeError("Can't decrement id ref count (file write failed: errno = 28, "
                               "error message = 'No space left on device')")
        def dealloc(release=release):          # as Cython reports an error in __dealloc__
            try:
                release()
            except RuntimeError as exc:
                sys.excepthook(type(exc), exc, exc.__traceback__)
                sys.unraisablehook(types.SimpleNamespace(exc_type=type(exc), exc_value=exc,
                                                         exc_traceback=exc.__traceback__))
        """)
    h5py_like, ours = {"__name__": "h5py._objects"}, {"__name__": __name__}
    exec(compile(report, "h5py/_objects.pyx", "exec"), h5py_like)
    exec(compile(report, __file__, "exec"), ours)

    def pydem_fault():
        raise RuntimeError("file write failed, but in pydem")
    h5py_like["dealloc"]()
    ours["dealloc"](pydem_fault)
    assert [str(v) for v in seen] == ["file write failed, but in pydem"] * 2


def test_h5pys_runtime_error_at_close_is_a_file_error():
    """h5py reports a full disk found while closing a file as a RuntimeError raised in h5py's own
    code ("unable to extend file properly"): that is a file error (exit 74); a RuntimeError raised
    anywhere else is not."""
    from pydem.io.writer import _is_file_error
    h5py_like = {"__name__": "h5py._objects"}
    exec("def close():\n    raise RuntimeError('Can\\'t decrement id ref count (unable to extend file properly)')",
         h5py_like)
    for fn, expected in ((h5py_like["close"], True), (lambda: 1 / 0, False)):
        try:
            fn()
        except Exception as exc:
            assert _is_file_error(exc) is expected
    def ours():
        raise RuntimeError("a fault in pydem")
    try:
        ours()
    except RuntimeError as exc:
        assert not _is_file_error(exc)
    assert _is_file_error(OSError(28, "No space left on device"))


def test_writer_fault_that_is_not_a_file_error_is_raised_as_itself(tmp_path, monkeypatch):
    """Only a file that can't be written is exit 74 ("free space or fix the folder"); a fault in the
    writer's own code surfaces as itself, with its traceback."""
    from pydem.errors import OutputError
    from pydem.io import h5md

    def broken(*a, **k):
        raise ZeroDivisionError("a bug in the writer")
    monkeypatch.setattr(h5md, "write_h5md", broken)
    with pytest.raises(ZeroDivisionError, match="a bug in the writer") as info:
        execute(agitated_box(), RunSpec(steps=100, output_dir=str(tmp_path / "bug"), snapshot_every=50),
                progress=False, out=io.StringIO())
    assert not isinstance(info.value, OutputError)


# ---- clear errors -------------------------------------------------------------------------------
def test_missing_and_not_hdf5(tmp_path):
    with pytest.raises(SnapshotError, match="no such file"):
        read_snapshot(tmp_path / "nope.h5")
    bad = tmp_path / "text.h5"
    bad.write_text("hello\n" * 100)
    with pytest.raises(SnapshotError, match=r"text\.h5: not an HDF5 file"):
        read_snapshot(bad)


def test_truncated(snap_file, tmp_path):
    data = snap_file.read_bytes()
    cut = tmp_path / "cut.h5"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(SnapshotError, match=r"cut\.h5: .*truncated or corrupt"):
        read_snapshot(cut)


def test_corrupt_chunk(snap_file):
    with h5py.File(snap_file, "r") as f:
        info = f["particles/all/velocity/value"].id.get_chunk_info(0)
    with open(snap_file, "r+b") as fh:
        fh.seek(info.byte_offset + 16)
        fh.write(b"\xff" * 64)
    with pytest.raises(SnapshotError, match=r"/particles/all/velocity/value cannot be read"):
        read_snapshot(snap_file)


def test_foreign_and_incomplete(tmp_path, snap_file):
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["data"] = np.arange(10)
    with pytest.raises(SnapshotError, match=r"foreign\.h5: foreign HDF5 file: no /h5md group"):
        read_snapshot(foreign)
    with h5py.File(snap_file, "a") as f:
        del f["particles/all/velocity"]
    with pytest.raises(SnapshotError, match=r"missing /particles/all/velocity/value"):
        read_snapshot(snap_file)


def test_snapshot_is_not_a_checkpoint(snap_file, tmp_path, sim):
    with pytest.raises(SnapshotError, match="not a checkpoint"):
        read_checkpoint(snap_file)
    ck = write_checkpoint(tmp_path / "c.h5", sim)
    with h5py.File(ck, "a") as f:
        del f["checkpoint/raw/history_xi"]
    with pytest.raises(SnapshotError, match=r"missing /checkpoint/raw/history_xi"):
        read_checkpoint(ck)


def test_units_are_where_h5md_readers_look(snap_file, tmp_path, sim):
    """H5MD's units module (and readers following it, MDAnalysis's H5MD reader) read `unit` from the
    `value` and `time` datasets; the contact datasets carry their own units; the element groups keep
    theirs. A joining file's virtual `value` datasets carry them too."""
    units = dict(position="m", velocity="m s-1", angular_velocity="s-1", radius="m", mass="kg")
    with h5py.File(snap_file, "r") as f:
        for q, u in units.items():
            g = f[f"particles/all/{q}"]
            assert g["value"].attrs["unit"] == u and g.attrs["unit"] == u, q
        for q in ("position", "velocity", "angular_velocity", "radius", "mass", "id", "material"):
            assert f[f"particles/all/{q}/time"].attrs["unit"] == "s", q
        for q in ("id", "material"):
            assert "unit" not in f[f"particles/all/{q}/value"].attrs and f[f"particles/all/{q}/value"].attrs["description"]
        c = f["contacts"]
        for k, u in dict(overlap="m", normal_force="N", tangential_force="N", xi="m", branch="m", wall_overlap="m",
                         wall_normal_force="N", wall_tangential_force="N", wall_xi="m").items():
            assert c[k].attrs["unit"] == u, k
        for k in ("i", "j", "wall_particle", "wall"):
            assert "unit" not in c[k].attrs and c[k].attrs["description"], k
        w = f["observables/wall_force"]
        assert w["value"].attrs["unit"] == "N" and w["time"].attrs["unit"] == "s" and w.attrs["unit"] == "N"
    st = sim.state()
    st["step"], st["time"] = sim.step, sim.time
    meta = sim.snapshot_meta()
    write_part(tmp_path / "j" / "snap_0000000120.h5", 0, st, meta)
    master = write_master(tmp_path / "j" / "snap_0000000120.h5", [sim.n], st, meta)
    with h5py.File(master, "r") as f:
        assert f["particles/all/position/value"].is_virtual
        for q, u in units.items():
            assert f[f"particles/all/{q}/value"].attrs["unit"] == u, q
        assert f["particles/all/position/time"].attrs["unit"] == "s"
