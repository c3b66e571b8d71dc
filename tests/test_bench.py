"""The benchmark machinery: the GPU bench's fast scene build is the validated scene, and `pydem bench`
runs the timing rule and records what it measured."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pydem.bench.gpu import build
from pydem.bench.scenes import pour, sc_dense
from pydem.model import Model

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name, fn", [("sc-dense", sc_dense), ("pour", pour)])
def test_gpu_bench_build_equals_the_validated_scene(name, fn):
    model, arrays = build(name, 6, "float32", True)
    scene = fn(6, backend="numpy")
    ref = Model.from_scene(scene)
    assert np.array_equal(arrays["position"], scene.particles.position)
    assert np.array_equal(model.hi, ref.hi) and np.array_equal(model.walls.rows, ref.walls.rows)
    assert model.features == ref.features
    assert model.dt == ref.dt and model.skin == ref.skin


def test_pydem_bench_numpy_records_the_run(tmp_path):
    res = subprocess.run([sys.executable, "-m", "pydem", "bench", "--n", "6", "--steps", "40", "--warmup", "5",
                          "--out", str(tmp_path)], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert res.returncode == 0, res.stderr
    (rec,) = json.loads((tmp_path / "bench.json").read_text())
    assert rec["n"] == 216 and rec["steps"] == 40 and rec["friction"] is True
    assert rec["particle_steps_per_s"] == pytest.approx(216 * 40 / rec["wall_s"])
    assert "particle-steps/s" in res.stdout


def test_snapshot_overhead_bench_takes_and_writes_what_it_reports(tmp_path):
    """The three runs of the snapshot-overhead bench: snapshots written and readable where files are
    written, none in the copy-only run, one untimed warm-up snapshot each, and figures that add up."""
    from pydem import Simulation
    from pydem.io import read_snapshot
    from pydem.bench.snapshot_overhead import snapshot_overhead_bench
    r = snapshot_overhead_bench(lambda: Simulation(sc_dense(4, backend="numpy")), every=40, steps=120, warmup=10,
                                out_dir=str(tmp_path))
    written = sorted(tmp_path.glob("snap_*.h5"))
    assert r["snapshots"] == 3 and len(written) == 3              # at steps 40, 80, 120 (10 warm-up steps first)
    assert [read_snapshot(p)["step"] for p in written] == [40, 80, 120]
    assert not list((tmp_path / "copy-only").glob("snap_*.h5"))    # the copy-only run writes no snapshot
    assert len(list((tmp_path / "warmup").glob("snap_*.h5"))) == 1  # the snapshot run's warm-up snapshot
    assert r["seconds_with"] >= r["stepping_with"] > 0 and r["seconds_without"] > 0
    assert r["stall"] == pytest.approx(r["stepping_with"] / r["seconds_without"] - 1)
    a, b = r["baseline_seconds"]                                    # the baseline run first and last
    assert r["seconds_without"] == pytest.approx(0.5 * (a + b)) and r["baseline_spread"] == pytest.approx(abs(b - a) / (0.5 * (a + b)))
    assert r["first_snapshot_stepping_seconds"] > 0 and r["copy_only_stepping"] > 0


def test_cuda_bench_description_splits_the_step_time():
    """The printed breakdown: per step = wall / steps; re-sorts' share = rebuilds x re-sort / steps; the
    rest is what neither kernel accounts for; bandwidth as a share of the measured copy bandwidth."""
    from pydem.bench.gpu import describe
    r = dict(card="X", particle_steps_per_s=2.0e9, n=1000, steps=2000, warmup=200, velocity_estimate="extrapolated2",
             bytes_per_particle=123.4, state_bytes_per_particle=109, mean_listed=6.0, slots=7, seconds=4.0,
             step_kernel_ms=1.5, resort_ms=10.0, n_rebuilds=40, resort_phases_ms={"sort": 6.0, "list build": 4.0},
             achieved_bw=1.5e12, min_bytes_per_step=300, roofline_bw=0.6e12, roofline_bytes=120, copy_bw=3.0e12,
             tuning=["-DSTEP_BLOCK=256", "-DSTEP_MINBLOCKS=8"])
    text = describe(r)
    # 4 s / 2000 = 2 ms a step; 40 x 10 ms / 2000 = 0.2 ms of re-sorts; 2 - 1.5 - 0.2 = 0.3 ms left
    assert "per step 2.000 ms: step kernel 1.500 ms, re-sorts 0.200 ms" in text
    assert "the rest 0.300 ms" in text and "sort 6.00, list build 4.00 ms" in text
    assert "= 50% of the card's copy bandwidth (3.00 TB/s)" in text and "= 20% of" in text
    assert "123 B per particle at the peak" in text
    assert "extrapolated2, tuning -DSTEP_BLOCK=256 -DSTEP_MINBLOCKS=8\n" in text
    assert "list 6.0 partners of 7 slots)\n" in text


def test_largest_needs_the_cuda_backend(tmp_path):
    p = subprocess.run([sys.executable, "-m", "pydem", "bench", "--largest", "--out", str(tmp_path)],
                       capture_output=True, text=True)
    assert p.returncode == 2 and "--largest" in p.stderr and "cuda" in p.stderr


def test_domains_bench_times_subdomains_against_one_domain(tmp_path):
    """`pydem bench --domains`: every particle on the subdomains (ghosts on each), the ratio is the two
    measured walls, and the one-domain reference is a plain Simulation."""
    from pydem.bench.domains import domains_bench
    rows = domains_bench(sc_dense(6, backend="numpy"), [2, 3], "numpy", steps=20, warmup=5)
    assert [r["domains"] for r in rows] == [0, 2, 3]
    for r in rows:
        assert r["n"] == 216 and r["particle_steps_per_s"] == pytest.approx(216 * 20 / r["wall_s"])
    for r in rows[1:]:
        assert r["ghosts"] > 0 and r["ratio_to_single"] == pytest.approx(rows[0]["wall_s"] / r["wall_s"])
    res = subprocess.run([sys.executable, "-m", "pydem", "bench", "--domains", "0", "--out", str(tmp_path)],
                         cwd=ROOT, capture_output=True, text=True)
    assert res.returncode != 0 and "--domains" in res.stderr


def test_peer_scripts_ship_in_the_package(tmp_path):
    """The peers' scripts are the package's own (pydem/bench/peers/), and `--peer-bundle` runs that
    folder's deme-run.sh: a bundle that is not there is an error naming it, not a search elsewhere."""
    from pydem.bench import peers
    for f in ("deme-bundle.sh", "deme-run.sh", "deme_sc_dense.py", "lammps_sc_dense.in", "lammps_sc_dense.py"):
        assert (peers.HERE / f).is_file(), f
    assert peers.DEME_RUN == peers.HERE / "deme-run.sh"
    r = peers.run_deme(str(tmp_path / "none.tar.xz"), 4, steps=10)
    assert r["peer"] == "DEM-Engine" and "none.tar.xz" in r["error"]


def test_product_modules_do_not_import_the_benchmarks():
    """Only pydem/cli.py (which dispatches `pydem bench`) imports pydem.bench; the rest of the product
    stands without it."""
    import ast
    pkg = ROOT / "pydem"
    offenders = []
    for path in pkg.rglob("*.py"):
        rel = path.relative_to(pkg)
        if rel.parts[0] == "bench" or rel == Path("cli.py"):
            continue
        package = ["pydem", *rel.parts[:-1]]            # the package a relative import starts from
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(package[:len(package) - node.level + 1] + ([base] if base else []))
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            if any(n == "pydem.bench" or n.startswith("pydem.bench.") for n in names):
                offenders.append(f"{rel}:{node.lineno}")
    assert not offenders
