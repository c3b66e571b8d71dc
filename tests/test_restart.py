"""Checkpoint and restart: a run continued from a checkpoint is bit-identical to the uninterrupted run
(friction on, rotation, walls, a periodic axis, pair-list rebuilds in between; float64 and float32)."""
import dataclasses
import io

import numpy as np
import pytest

from pydem import Simulation
from pydem.io import read_checkpoint, read_snapshot
from pydem.restart import simulation_from_checkpoint, write_checkpoint
from pydem.run_loop import execute
from pydem.scene_file import RunSpec

from io_scenes import agitated_box


def _same(a: dict, b: dict, keys):
    for k in keys:
        assert a[k].dtype == b[k].dtype, k
        assert np.array_equal(a[k], b[k]), f"{k} differs"


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_restart_bit_identical_through_execute(tmp_path, precision):
    scene = agitated_box(precision=precision)
    full = tmp_path / "full"
    spec = RunSpec(steps=500, output_dir=str(full), snapshot_every=250, checkpoint_every=200, contacts=True)
    assert execute(scene, spec, progress=False, out=io.StringIO()) == 0
    ck = read_checkpoint(full / "checkpoint_0000000200.h5")
    assert ck["step"] == 200 and ck["spec"] == spec
    assert np.any(ck["raw"]["history_partner"] < 0), "wall contacts carry history"
    assert np.any(np.abs(ck["raw"]["history_xi"]) > 0), "tangential history is non-trivial"

    resumed = tmp_path / "resumed"
    spec2 = dataclasses.replace(ck["spec"], output_dir=str(resumed))
    assert execute(None, spec2, restart=str(full / "checkpoint_0000000200.h5"), progress=False,
                   out=io.StringIO()) == 0
    a = read_checkpoint(full / "checkpoint_0000000500.h5")
    b = read_checkpoint(resumed / "checkpoint_0000000500.h5")
    assert a["raw"].keys() == b["raw"].keys()
    _same(a["raw"], b["raw"], a["raw"].keys())
    sa, sb = read_snapshot(full / "snap_0000000500.h5"), read_snapshot(resumed / "snap_0000000500.h5")
    _same(sa, sb, ("position", "velocity", "angular_velocity"))
    _same(sa["contacts"], sb["contacts"], ("i", "j", "overlap", "normal_force", "tangential_force", "xi"))


def test_restart_in_process_matches_uninterrupted(tmp_path):
    scene = agitated_box()
    ref = Simulation(scene).run(steps=400)
    sim = Simulation(scene).run(steps=150)
    write_checkpoint(tmp_path / "c.h5", sim)
    sim2, ck = simulation_from_checkpoint(tmp_path / "c.h5")
    assert sim2.step == 150 and ck["rng_state"] == "none" and ck["decomposition"]["nranks"] == 1
    sim2.run(steps=250)
    assert sim2.backend.n_rebuilds > 1
    ra, rb = ref.raw_state(), sim2.raw_state()
    _same(ra, rb, ra.keys())
    assert sim2.time == ref.time


def test_checkpoint_restores_scene(tmp_path):
    scene = agitated_box()
    sim = Simulation(scene)
    write_checkpoint(tmp_path / "c.h5", sim)
    ck = read_checkpoint(tmp_path / "c.h5")
    s2 = ck["scene"]
    assert s2.dt == scene.dt and s2.domain == scene.domain and s2.walls == scene.walls
    assert s2.materials == scene.materials and s2.options == scene.options and s2.gravity == scene.gravity
    for k in ("position", "radius", "velocity", "angular_velocity", "id", "material"):
        assert np.array_equal(getattr(s2.particles, k), getattr(scene.particles, k))
