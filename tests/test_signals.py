"""SIGTERM / SIGUSR1 (what SLURM sends before a job's time ends) make `pydem run` write a checkpoint
and exit with status 75; the checkpoint continues the run."""
import dataclasses
import io
import os
from pathlib import Path
import signal
import subprocess
import sys

import numpy as np
import pytest

from pydem.io import list_snapshots, read_checkpoint, read_snapshot
from pydem.run_loop import EXIT_SIGNAL, execute

from io_scenes import pile_toml, wait_for_file

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGUSR1"])
def test_signal_writes_checkpoint_and_exits_75(tmp_path, signame):
    out = tmp_path / "run"
    scene = tmp_path / "agitated.toml"
    scene.write_text(pile_toml(steps=10_000_000, every=20, checkpoint_every=10_000_000, out=out.as_posix()))
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-m", "pydem", "run", str(scene), "--quiet"], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_file(out / "snap_0000000020.h5", proc)      # stepping has begun
        proc.send_signal(getattr(signal, signame))
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == EXIT_SIGNAL == 75, stderr
    cks = sorted(out.glob("checkpoint_*.h5"))
    assert len(cks) == 1 and signame in stdout and str(cks[0].name) in stdout
    ck = read_checkpoint(cks[0])
    assert ck["step"] > 0 and ck["step"] % 100 == 0          # stopped at a signal check (every 100 steps)
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
    last = read_snapshot(list_snapshots(out)[-1])
    assert last["step"] <= ck["step"] and np.all(np.isfinite(last["position"]))
    # the checkpoint alone continues the run (a few steps here)
    spec = dataclasses.replace(ck["spec"], steps=ck["step"] + 20, output_dir=str(tmp_path / "resumed"))
    assert execute(None, spec, restart=str(cks[0]), progress=False, out=io.StringIO()) == 0
    assert read_checkpoint(tmp_path / "resumed" / f"checkpoint_{ck['step'] + 20:010d}.h5")["step"] == ck["step"] + 20
