"""The files a run leaves in its output folder, by pydem's own names: snap_<step>.h5,
checkpoint_<step>.h5, their per-rank parts (.np<P>.rank<r>.h5 for snapshots, .rank<r>.h5) and a part's .failed marker, and run.xdmf.

A fresh `pydem run` into a folder that holds another run's snapshots or checkpoints would mix the two
runs (readers list every snap_*.h5, job scripts restart from the newest checkpoint_*.h5): run_loop
refuses such a folder unless told to overwrite it, and then removes these files, nothing else."""
from __future__ import annotations

from pathlib import Path
import re

_STEP_FILE = re.compile(r"^(snap|checkpoint)_\d+((\.np\d+)?\.rank\d+)?\.h5(\.failed)?$")
XDMF_NAME = "run.xdmf"


def run_files(directory) -> list[Path]:
    """The snapshot and checkpoint files (and parts) in `directory`, in name order; [] if it is no folder."""
    d = Path(directory)
    if not d.is_dir():
        return []
    return sorted(p for p in d.iterdir() if _STEP_FILE.match(p.name) and p.is_file())


def remove_run_files(directory) -> list[Path]:
    """Remove a run's snapshots, checkpoints, parts and run.xdmf from `directory`; returns what was removed."""
    gone = run_files(directory)
    xdmf = Path(directory) / XDMF_NAME
    if xdmf.is_file():
        gone.append(xdmf)
    for p in gone:
        p.unlink(missing_ok=True)
    return gone
