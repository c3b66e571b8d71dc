"""Real MPI ranks: `mpiexec -n 2 python -m pydem.bench.mpi_check`, from pytest by subprocess.

Skips when mpi4py or mpiexec is missing (`pip install mpich mpi4py` provides both).
"""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from io_scenes import pile_toml, wait_for_file

pytestmark = pytest.mark.mpi
ROOT = Path(__file__).resolve().parents[1]


def _mpiexec():
    pytest.importorskip("mpi4py")
    exe = shutil.which("mpiexec") or shutil.which("mpirun")
    if exe is None:
        pytest.skip("mpiexec not found")
    return exe


@pytest.mark.parametrize("ranks, part", [(1, "hilbert"), (2, "hilbert"), (3, "slice"), (4, "hilbert")])
def test_mpi_ranks_match_single_domain(ranks, part):
    exe = _mpiexec()
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [exe, "-n", str(ranks), sys.executable, "-m", "pydem.bench.mpi_check",
           "--steps", "150", "--partitioner", part]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env, cwd=ROOT)
    except subprocess.TimeoutExpired:
        pytest.fail("mpiexec run timed out")
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    assert lines, f"no report (rc {res.returncode}):\n{res.stdout}\n{res.stderr[-3000:]}"
    rep = json.loads(lines[-1])
    assert res.returncode == 0 and rep["ok"], rep
    assert rep["ranks"] == ranks and rep["contacts_equal"] and rep["bit_identical"]      # np.array_equal, every array
    assert sum(rep["owned"]) == 125 and (ranks == 1 or min(rep["ghosts"]) > 0)





@pytest.mark.parametrize("ranks", [2, 3])
def test_ranks_making_their_own_share_of_a_scene_file_match_one_process(tmp_path, ranks):
    """Each rank makes only its chunks of a scene file's lattice (100 particles a chunk here): before the
    first redistribution a rank holds ~N/P rows, the shares join to the one-process scene, and the run
    (the first redistribution migrating most particles to their owners) matches it bit for bit."""
    exe = _mpiexec()
    scene = tmp_path / "pile.toml"
    scene.write_text(pile_toml(steps=400, every=400, counts=(8, 8, 16), periodic_x=True))
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [exe, "-n", str(ranks), sys.executable, "-m", "pydem.bench.mpi_check", "--steps", "400",
           "--scene-file", str(scene), "--chunk", "100"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env, cwd=ROOT)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    assert lines, f"no report (rc {res.returncode}):\n{res.stdout}\n{res.stderr[-3000:]}"
    rep = json.loads(lines[-1])
    assert res.returncode == 0 and rep["ok"], rep
    assert rep["scene_identical"] and rep["bit_identical"] and rep["contacts_equal"]
    n = rep["n"]
    assert n == 1024 and sum(rep["rows_before"]) == n and sum(rep["owned"]) == n
    assert all(abs(r - n / ranks) <= 100 for r in rep["rows_before"]), rep["rows_before"]
    assert rep["migrated"] > n / 3            # (the chunks are slabs in x; the owners' cells are not)
    assert rep["table_as_one_process"] and rep["rebalances_at_start"] == 0     # (from the allreduced counts)


@pytest.mark.parametrize("ranks", [2, 3])
def test_elastic_plastic_rolling_under_mpiexec_gives_the_bits_of_one_process(tmp_path, ranks):
    """The elastic-plastic rolling spring (history carried like xi, 6-wide, its mirror -M on a ghost's side)
    over MPI ranks: a touching 6^3 lattice (periodic in x) thrown at the floor with rolling resistance,
    400 steps, ends with the one-process NumPy run's positions, velocities, spins, contact pairs, xi and
    rolling torques, bit for bit (~570 pairs and 144 wall contacts with loaded rolling springs)."""
    exe = _mpiexec()
    scene = tmp_path / "rolling.toml"
    a = 0.000995
    scene.write_text("\n".join([
        'name = "rolling-pack"', "gravity = [0.0, 0.0, -9.81]", "[domain]", "lo = [0.0, 0.0, 0.0]",
        f"hi = [{6 * a}, {6 * a}, {6 * a}]", "box_walls = true", "periodic = [true, false, false]",
        "[[materials]]", "density = 2500.0", "k = 1000.0", "restitution = 0.5", "kt = 285.7", "mu = 0.5",
        "rolling_friction = 0.2", "[[particles]]", 'generator = "lattice"', "counts = [6, 6, 6]",
        f"spacing = {a}", "origin = [0.0, 0.0, 0.0]", "radius = 0.0005", "velocity = [0.3, 0.0, -0.3]",
        "[time]", "dt = 2e-6", "steps = 400", "[output]", "every = 400",
        "[run]", 'rolling_model = "elastic_plastic"', "rolling_damping = 0.3"]) + "\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [exe, "-n", str(ranks), sys.executable, "-m", "pydem.bench.mpi_check", "--steps", "400",
           "--scene-file", str(scene)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env, cwd=ROOT)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    assert lines, f"no report (rc {res.returncode}):\n{res.stdout}\n{res.stderr[-3000:]}"
    rep = json.loads(lines[-1])
    assert res.returncode == 0 and rep["ok"], rep
    assert rep["bit_identical"] and rep["contacts_equal"] and rep["migrated"] > 0, rep
    assert rep["rolling_torques"] > 0, rep          # (springs loaded: the comparison saw some)


def test_an_overlap_between_two_ranks_shares_is_refused_as_on_one_process(tmp_path, monkeypatch):
    """The initial overlap rule over pairs split between shares (checked after the first
    redistribution): every rank stops with the one-process ConfigError, the same pair named."""
    from pydem import generators
    from pydem.errors import ConfigError
    from pydem.scene_file import load_scene_file
    exe = _mpiexec()
    monkeypatch.setattr(generators, "CHUNK", 100)              # (the ranks' --chunk: the same scene)
    scene = tmp_path / "tight.toml"
    scene.write_text(pile_toml(steps=10, every=10, counts=(8, 8, 16)).replace("spacing = 0.0015", "spacing = 0.00098"))
    with pytest.raises(ConfigError) as one:
        load_scene_file(scene)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    res = subprocess.run([exe, "-n", "3", sys.executable, "-m", "pydem.bench.mpi_check", "--steps", "10",
                          "--scene-file", str(scene), "--chunk", "100"], capture_output=True, text=True, timeout=240,
                         env=env, cwd=ROOT)
    assert res.returncode != 0
    assert res.stderr.count(f"ConfigError: {one.value}") == 3, (str(one.value), res.stderr[-3000:])


def _snap_positions(path):
    import h5py
    import numpy as np
    with h5py.File(path, "r") as f:
        ids = f["particles/all/id/value"][()].ravel()
        pos = f["particles/all/position/value"][()].reshape(-1, 3)
    o = np.argsort(ids)
    return ids[o], pos[o]


def test_pydem_run_under_mpiexec_matches_one_rank_and_restarts_exactly(tmp_path):
    """`mpiexec -n 3 pydem run` (one subdomain a rank, Hilbert) matches the one-process run; each rank
    writes its part of a snapshot and rank 0 the file joining them (read as one snapshot, listed once,
    in the XDMF); `--restart` of its mid-run checkpoint ends with the same bits."""
    import numpy as np
    exe = _mpiexec()
    scene = tmp_path / "pile.toml"
    scene.write_text(pile_toml(steps=600, every=300, counts=(6, 6, 8), checkpoint_every=300, periodic_x=True))
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    run = lambda args, n: subprocess.run(([exe, "-n", str(n)] if n > 1 else []) + [sys.executable, "-m", "pydem", "run"]
                                         + args + ["--quiet"], capture_output=True, text=True, timeout=300, env=env,
                                         cwd=tmp_path)
    one = run([str(scene), "--out", "one"], 1)
    assert one.returncode == 0, one.stderr
    many = run([str(scene), "--out", "many"], 3)
    assert many.returncode == 0, many.stderr + many.stdout
    assert "on 3 rank(s)" in many.stdout
    ids1, p1 = _snap_positions(tmp_path / "one" / "snap_0000000600.h5")
    ids3, p3 = _snap_positions(tmp_path / "many" / "snap_0000000600.h5")
    assert np.array_equal(ids1, ids3) and len(ids1) == 288
    assert np.array_equal(p1, p3)
    # no gather: each rank wrote its own part, rank 0 the file joining them (what readers open)
    import h5py
    from pydem.io import list_snapshots, read_snapshot
    from pydem.io.parallel import part_name
    master = tmp_path / "many" / "snap_0000000600.h5"
    with h5py.File(master, "r") as f:
        v = f["particles/all/position/value"]
        assert v.is_virtual and {s.file_name for s in v.virtual_sources()} == {part_name(master, r, 3).name for r in range(3)}
    counts = []
    for r in range(3):
        with h5py.File(part_name(master, r, 3), "r") as f:
            counts.append(f["particles/all/id/value"].shape[1])
    assert sum(counts) == 288 and min(counts) > 0
    assert [q.name for q in list_snapshots(tmp_path / "many")] == [f"snap_{k:010d}.h5" for k in (0, 300, 600)]
    snap = read_snapshot(master)
    assert np.array_equal(snap["id"], ids1) and np.array_equal(snap["position"], p3)
    assert (tmp_path / "many" / "run.xdmf").read_text().count("snap_0000000600.h5:/particles") == 7
    # checkpoints too: three parts and the file joining them, which opens as a snapshot
    ck = tmp_path / "many" / "checkpoint_0000000300.h5"
    with h5py.File(ck, "r") as f:
        assert f["checkpoint"].attrs["parts"] == 3 and f["particles/all/id/value"].is_virtual
    assert all(part_name(ck, r).exists() for r in range(3)) and read_snapshot(ck)["n"] == 288
    again = run(["--restart", str(tmp_path / "many" / "checkpoint_0000000300.h5"), "--out", "again"], 3)
    assert again.returncode == 0, again.stderr + again.stdout
    assert "each rank read its own part" in again.stdout          # as many ranks as parts: no join
    _, pr = _snap_positions(tmp_path / "again" / "snap_0000000600.h5")
    assert np.array_equal(pr, p3)
    # the same checkpoint continued on 4 ranks (a job resubmitted on more nodes): a fresh
    # decomposition, the same particles, the same bits
    more = run(["--restart", str(tmp_path / "many" / "checkpoint_0000000300.h5"), "--out", "more"], 4)
    assert more.returncode == 0, more.stderr + more.stdout
    assert "each rank read only its share of the 3 parts" in more.stdout   # 3 parts on 4 ranks: no join
    idsf, pf = _snap_positions(tmp_path / "more" / "snap_0000000600.h5")
    assert np.array_equal(idsf, ids3)
    assert np.array_equal(pf, p3)
    # one rank's part missing: that rank's error ends every rank (the others would wait in a collective)
    import shutil as sh
    sh.copytree(tmp_path / "many", tmp_path / "broken")
    part_name(tmp_path / "broken" / "checkpoint_0000000300.h5", 1).unlink()
    broken = subprocess.run([exe, "-n", "3", sys.executable, "-m", "pydem", "run", "--restart",
                             str(tmp_path / "broken" / "checkpoint_0000000300.h5"), "--out", "b2", "--quiet"],
                            capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path)
    assert broken.returncode != 0 and "rank 1 of 3) is missing" in broken.stderr, broken.stderr


def _rank_pids(marker: str) -> list[int]:
    """Pids of the python ranks whose command line holds `marker` (under mpiexec's proxy)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if any(marker.encode() in c for c in cmd) and any(b"python" in c for c in cmd[:1]):
                pids.append(int(d.name))
    return pids


def test_signal_to_one_rank_stops_every_rank_at_one_step(tmp_path):
    """SLURM signals every task, but not at the same instant: a SIGTERM that reaches one rank only
    must still stop all ranks at the same step, with one gathered checkpoint, and exit 75."""
    import signal
    import numpy as np
    from pydem.io import read_checkpoint
    exe = _mpiexec()
    if not Path("/proc/self/cmdline").exists():
        pytest.skip("needs /proc to find the rank processes")
    out = tmp_path / "run"
    scene = tmp_path / "long_pile_signal.toml"
    scene.write_text(pile_toml(steps=10_000_000, every=50, counts=(6, 6, 8), checkpoint_every=10_000_000,
                               out=out.as_posix()))
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([exe, "-n", "2", sys.executable, "-m", "pydem", "run", str(scene), "--quiet"],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_file(out / "snap_0000000050.h5", proc)      # stepping has begun
        pids = _rank_pids(scene.name)
        assert len(pids) == 2, pids
        os.kill(max(pids), signal.SIGTERM)                          # one rank only
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 75, stderr + stdout
    cks = sorted(p for p in out.glob("checkpoint_*.h5") if ".rank" not in p.name)
    assert len(cks) == 1
    ck = read_checkpoint(cks[0])           # joins both ranks' parts
    assert ck["step"] % 100 == 0 and len(ck["raw"]["id"]) == 6 * 6 * 8     # every particle, from both ranks
    assert np.array_equal(np.sort(ck["raw"]["id"]), np.arange(6 * 6 * 8))
    assert sorted(p.name for p in out.glob(cks[0].stem + ".rank*.h5")) == \
        [f"{cks[0].stem}.rank{r:05d}.h5" for r in (0, 1)]


def test_inlets_and_outlets_under_mpiexec_match_one_rank_and_restart_exactly(tmp_path):
    """`mpiexec -n 3 pydem run` of a scene whose particle set changes: the same particles, bits and
    insertion / removal log as one process; `--restart` of its mid-run checkpoint ends the same."""
    import numpy as np
    from io_scenes import rain_toml
    from pydem.io import read_snapshot
    exe = _mpiexec()
    (tmp_path / "rain.toml").write_text(rain_toml(steps=1000, every=500, checkpoint_every=500))
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    run = lambda args, n: subprocess.run(([exe, "-n", str(n)] if n > 1 else []) + [sys.executable, "-m", "pydem", "run"]
                                         + args + ["--quiet"], capture_output=True, text=True, timeout=300, env=env,
                                         cwd=tmp_path)
    lines = []
    for args, n in ((["rain.toml", "--out", "one"], 1), (["rain.toml", "--out", "many"], 3),
                    (["--restart", "many/checkpoint_0000000500.h5", "--out", "again"], 3)):
        res = run(args, n)
        assert res.returncode == 0, res.stderr + res.stdout
        lines.append(res.stdout.count("left through the outlets"))
    assert lines[0] == lines[1] > 0                     # the log lines come once, from rank 0
    one, many, again = (read_snapshot(tmp_path / d / "snap_0000001000.h5") for d in ("one", "many", "again"))
    assert len(one["flow"]["removed"]["id"]) > 0 and one["n"] > 30
    for snap in (many, again):
        assert np.array_equal(snap["id"], one["id"]) and np.array_equal(snap["position"], one["position"])
        for log in ("inserted", "removed"):
            assert np.array_equal(snap["flow"][log]["id"], one["flow"][log]["id"]), log
