"""The benchmark machinery: the GPU bench's fast scene build is the validated scene, and `pydem bench`
runs the timing rule and records what it measured."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pydem.bench_gpu import build
from pydem.bench_scenes import pour, sc_dense
from pydem.model import Model

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name, fn", [("sc-dense", sc_dense), ("pour", pour)])
def test_gpu_bench_build_equals_the_validated_scene(name, fn):
    model, arrays = build(name, 6, "float32", True)
    scene = fn(6, backend="numpy")
    ref = Model.from_scene(scene)
    assert np.array_equal(arrays["position"], scene.particles.position)
    assert np.array_equal(model.hi, ref.hi) and np.array_equal(model.walls_point, ref.walls_point)
    assert np.array_equal(model.walls_normal, ref.walls_normal) and model.features == ref.features
    assert model.dt == ref.dt and model.skin == ref.skin


def test_pydem_bench_numpy_records_the_run(tmp_path):
    res = subprocess.run([sys.executable, "-m", "pydem", "bench", "--n", "6", "--steps", "40", "--warmup", "5",
                          "--out", str(tmp_path)], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert res.returncode == 0, res.stderr
    (rec,) = json.loads((tmp_path / "bench.json").read_text())
    assert rec["n"] == 216 and rec["steps"] == 40 and rec["friction"] is True
    assert rec["particle_steps_per_s"] == pytest.approx(216 * 40 / rec["wall_s"])
    assert "particle-steps/s" in res.stdout
