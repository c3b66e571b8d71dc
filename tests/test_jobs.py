"""The SLURM script end to end with stand-in srun/scontrol: SIGUSR1 -> checkpoint, exit 75, requeue;
the requeued job continues from the checkpoint to the end."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from io_scenes import pile_toml

ROOT = Path(__file__).resolve().parents[1]




def _bin(tmp_path):
    b = tmp_path / "bin"
    b.mkdir()
    (b / "pydem").write_text(f"#!/bin/bash\nexec {sys.executable} -m pydem \"$@\"\n")
    (b / "srun").write_text("#!/bin/bash\nwhile [[ $1 == --* ]]; do shift; done\nexec \"$@\"\n")
    (b / "scontrol").write_text(f"#!/bin/bash\necho \"$@\" >> {tmp_path}/requeued\n")
    for f in b.iterdir():
        f.chmod(0o755)
    return b


@pytest.mark.skipif(sys.platform != "linux", reason="bash job script")
def test_slurm_script_checkpoints_requeues_and_continues(tmp_path):
    (tmp_path / "scene.toml").write_text(pile_toml(steps=40000, every=20000, counts=(6, 6, 10)))
    env = dict(os.environ, PATH=f"{_bin(tmp_path)}:{os.environ['PATH']}", SLURM_JOB_ID="42", PYDEM_OUT="out",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    job = subprocess.Popen(["bash", str(ROOT / "jobs" / "slurm.sh"), "scene.toml"], cwd=tmp_path, env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (tmp_path / "out" / "snap_0000000000.h5").exists() and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(1.0)
    job.send_signal(signal.SIGUSR1)                 # what `#SBATCH --signal=B:USR1@300` sends
    out, err = job.communicate(timeout=120)
    assert job.returncode == 75, out + err
    assert (tmp_path / "requeued").read_text().split() == ["requeue", "42"]
    ckpts = sorted((tmp_path / "out").glob("checkpoint_*.h5"))
    assert len(ckpts) == 1
    step = int(ckpts[0].stem.split("_")[1])
    assert 0 < step < 40000
    # the requeued job finds the checkpoint and runs to the end
    again = subprocess.run(["bash", str(ROOT / "jobs" / "slurm.sh"), "scene.toml"], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stdout + again.stderr
    assert (tmp_path / "out" / "checkpoint_0000040000.h5").exists()
    assert (tmp_path / "requeued").read_text().split() == ["requeue", "42"]     # not requeued again


@pytest.mark.skipif(sys.platform != "linux", reason="bash job script")
def test_fresh_start_replaces_a_requeued_runs_files(tmp_path):
    """A job requeued before its first checkpoint starts over: the fresh-start branch passes --overwrite,
    so the earlier attempt's snapshots in the folder do not stop it (nor mix with the new run's)."""
    (tmp_path / "scene.toml").write_text(pile_toml(steps=20, every=10, counts=(2, 2, 2)))
    (tmp_path / "out").mkdir()
    stale = tmp_path / "out" / "snap_0000000030.h5"
    stale.write_bytes(b"an earlier attempt's snapshot")
    env = dict(os.environ, PATH=f"{_bin(tmp_path)}:{os.environ['PATH']}", SLURM_JOB_ID="7", PYDEM_OUT="out",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    res = subprocess.run(["bash", str(ROOT / "jobs" / "slurm.sh"), "scene.toml"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert not stale.exists() and (tmp_path / "out" / "checkpoint_0000000020.h5").exists()
    assert "--overwrite" in (ROOT / "jobs" / "pbs.sh").read_text().split("else", 1)[1].split("fi", 1)[0]
