"""HDF5 I/O: H5MD snapshots, XDMF for ParaView, checkpoints for exact restart, background writing.

    from pydem.io import read_snapshot, list_snapshots, read_checkpoint
    snap = read_snapshot("runs/settle/snap_0000002000.h5")   # arrays ordered by id, step, time, ...

File layout: pydem/io/h5md.py (snapshots), pydem/io/checkpoint.py (checkpoints); design choices in
docs/io.md. This package writes and reads plain data (arrays, dicts, records a driver hands over); a
driver's checkpoint and its continuation are pydem/restart.py, the contact forces a snapshot stores
pydem/contact_forces.py.
"""
from pathlib import Path

from .atomic import atomic_path, clean_stale_temps
from .checkpoint import read_checkpoint, write_checkpoint_data
from .h5md import SnapshotError, read_snapshot, write_snapshot
from .writer import RunWriter, checkpoint_name, snapshot_name
from .xdmf import write_xdmf


def list_snapshots(run_dir) -> list[Path]:
    """A run's snapshot files in step order (checkpoints and temporary files are not listed)."""
    d = Path(run_dir)
    if not d.is_dir():
        raise SnapshotError(d, "no such run folder")
    return sorted(p for p in d.glob("snap_*.h5") if ".rank" not in p.name)


__all__ = ["RunWriter", "SnapshotError", "atomic_path", "checkpoint_name", "clean_stale_temps", "list_snapshots",
           "read_checkpoint", "read_snapshot", "snapshot_name", "write_checkpoint_data", "write_snapshot",
           "write_xdmf"]
