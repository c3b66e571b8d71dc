"""Smoke test of the work-precision benchmark (quick mode): files written, numbers against analytic bounds."""
import csv

import numpy as np

from pydem.bench.work_precision import run_work_precision


def test_work_precision_quick(tmp_path):
    rows = run_work_precision(tmp_path, backends=("numpy", "cuda"), quick=True, cases=("wall", "slide_roll"),
                              precisions=("float64",), verbose=False)
    assert (tmp_path / "work_precision.csv").exists() and (tmp_path / "work_precision.txt").exists()
    with open(tmp_path / "work_precision.csv") as fh:
        assert len(list(csv.DictReader(fh))) == len(rows) == 2 * 2 * 2     # cases x estimates x dts
    by = {(r["case"], r["velocity_estimate"], r["dt_div"]): r for r in rows}
    # restitution of the unclamped law at t_c/50, mean |error| over start phases (issue 4 goal: 0.1%)
    assert by[("wall", "extrapolated2", 50)]["err_restitution"] < 1e-3
    assert 1e-3 < by[("wall", "extrapolated", 50)]["err_restitution"] < 2e-3
    # at least second order: t_c/10 -> t_c/50 shrinks the error by 25 or more (36 with the dashpot's
    # weight at contact start and end; 25 without it at these whole t_c/dt)
    ratio = by[("wall", "extrapolated", 10)]["err_restitution"] / by[("wall", "extrapolated", 50)]["err_restitution"]
    assert 20 < ratio < 60
    # Coulomb sliding under a constant normal force is integrated exactly by leapfrog
    assert by[("slide_roll", "extrapolated", 50)]["error"] < 1e-9
    assert all(np.isfinite(r["wall_time"]) and r["wall_time"] > 0 for r in rows)
    text = (tmp_path / "work_precision.txt").read_text()
    assert "order of convergence" in text
