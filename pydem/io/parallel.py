"""Many ranks, one logical snapshot: per-rank part files joined by HDF5 virtual datasets (VDS).

Choice (docs/io.md has the reasoning): each rank writes its own particles, in the same H5MD layout
as a single-writer snapshot, to `NAME.np<P>.rank<r>.h5`, e.g. `snap_0000000300.np00004.rank00003.h5`
(atomically, in parallel, compressing on its own cores); then rank 0 writes `NAME.h5`, whose every
/particles/all/<q>/value is a virtual dataset concatenating the ranks' parts along the particle axis.
The rank count P in a snapshot part's name keeps layouts apart: a run on another rank count (a
restart on more nodes) never overwrites a part that an existing `NAME.h5` joins, so that file stays
readable until the new one replaces it; then the other layouts' parts of NAME are removed. (Parts
written before this naming, `NAME.rank<r>.h5`, are read as before: the joining file names its parts.
Checkpoint parts keep `NAME.rank<r>.h5`: a checkpoint's parts carry its run id, which
read_checkpoint checks.) Readers (h5py, ParaView via XDMF,
`pydem.io.read_snapshot`) see one file with the single-writer layout; particles are in rank order,
and /particles/all/id identifies them (read_snapshot returns id order).

Against gathering to one writer: no rank needs memory for the whole system (16M particles are ~1.5
GB per snapshot), compression runs on every rank's cores instead of one, and no parallel-HDF5 (MPI-IO)
build of h5py is needed. The cost is P files per snapshot, acceptable for the node-scale rank counts
pydem targets; at thousands of ranks one would aggregate per node first (same master layout).

The transport (mpi4py or the in-process rank emulation of the CPU tests) is the caller's: this module
only needs each rank's state part and, on rank 0, the parts' particle counts.
"""
from __future__ import annotations

from pathlib import Path
import re
import time

import h5py
import numpy as np

from .h5md import PARTICLE_QUANTITIES, VECTORS, element_attrs, value_dtype, write_h5md_file

_PART_SUFFIX = re.compile(r"^(\.np\d+)?\.rank\d+\.h5$")


def part_name(path: Path, rank: int, nranks: int | None = None) -> Path:
    """Rank `rank`'s part of `path`: NAME.rank<r>.h5, or NAME.np<P>.rank<r>.h5 with `nranks` = P."""
    layout = "" if nranks is None else f".np{int(nranks):05d}"
    return path.with_name(f"{path.stem}{layout}.rank{rank:05d}{path.suffix}")


def remove_other_layouts(path, nranks: int) -> list[Path]:
    """Once `path` joins the parts of `nranks` ranks: remove its parts of any other layout (another
    rank count, or the older names without one), which no joining file refers to any more."""
    path = Path(path)
    keep = {part_name(path, r, nranks).name for r in range(nranks)}
    gone = []
    for p in path.parent.glob(f"{path.stem}.*rank*{path.suffix}"):
        rest = p.name[len(path.stem):]
        if p.name not in keep and _PART_SUFFIX.match(rest):
            p.unlink(missing_ok=True)
            gone.append(p)
    return gone


def failed_name(part: Path) -> Path:
    """The marker a rank leaves beside a part it could not write (its run id and the error)."""
    return part.with_name(part.name + ".failed")


def mark_failed(part: Path, run_id: str, err: BaseException):
    """Best effort (the disk may be what failed): tell rank 0 at once instead of after its timeout."""
    try:
        failed_name(part).write_text(f"{run_id}\n{type(err).__name__}: {err}\n")
    except OSError:
        pass


def part_info(part: Path) -> tuple:
    """(run id, particle count) of a part file; (None, 0) when it cannot be read or has no run id."""
    try:
        with h5py.File(part, "r") as f:
            v = f["parameters"].attrs.get("run_id")
            n = int(f["particles/all/id/value"].shape[1])
    except (OSError, KeyError):
        return None, 0
    return (v.decode() if isinstance(v, bytes) else (None if v is None else str(v))), n


def wait_for_parts(path, nranks: int, timeout: float, run_id: str | None = None, poll: float = 0.005,
                   nranks_in_names: bool = False) -> list[int]:
    """Wait until every rank's part of `path` written by this run (`run_id`) is on disk; their particle
    counts, in rank order. A part appears by an atomic rename, so one that exists is whole; one of
    another run (an earlier run in the folder) is waited past, never joined. OSError at once when a rank
    left a failure marker for this run, or after `timeout` seconds without progress (a part whose
    temporary file is being written counts as progress)."""
    path = Path(path)
    t_end = time.monotonic() + timeout
    missing = list(range(nranks))
    counts = [0] * nranks
    while missing:
        still = []
        for r in missing:
            part = part_name(path, r, nranks if nranks_in_names else None)
            if part.exists():
                theirs, counts[r] = part_info(part)
                if run_id is None or theirs == run_id:
                    continue
            mark = failed_name(part)
            if run_id is not None and mark.exists():
                lines = mark.read_text().splitlines()
                if lines and lines[0] == run_id:
                    raise OSError(f"rank {r} could not write {part.name}: {' '.join(lines[1:])}")
            if any(part.parent.glob(f".{part.name}.tmp*")):
                t_end = max(t_end, time.monotonic() + timeout)      # being written: not stuck
            still.append(r)
        missing = still
        if not missing:
            break
        if time.monotonic() > t_end:
            raise OSError(f"the parts of {path.name} from ranks {missing} did not appear within {timeout:.0f} s "
                          f"(a rank stopped, or the folder is not shared by all ranks)")
        time.sleep(poll)
        poll = min(2 * poll, 0.2)
    return counts


def write_part(path, rank: int, state_part: dict, meta: dict, fsync: bool = True, run_id: str | None = None,
               kind: str = "snapshot-part", extra=None, nranks: int | None = None) -> Path:
    """Rank `rank` writes its particles of snapshot `path` (same layout, its own particles only);
    `extra(f)` adds more to the open file (a checkpoint part's raw rows); `nranks`: the rank count goes
    into the part's name (part_name)."""
    def whose(f):
        f["parameters"].attrs["rank"] = rank
        if run_id is not None:
            f["parameters"].attrs["run_id"] = run_id
        if extra is not None:
            extra(f)
    return write_h5md_file(part_name(Path(path), rank, nranks), state_part,
                           {**meta, "kind": kind, "write_contacts": False}, None, compress=True, fsync=fsync,
                           extra=whose)


def write_master(path, counts: list[int], state_head: dict, meta: dict, fsync: bool = True, extra=None,
                 nranks_in_names: bool = False) -> Path:
    """Rank 0, after all parts are on disk: the virtual snapshot joining them (the common layout);
    `extra(f)` adds more to the open file (a checkpoint's groups); `nranks_in_names`: the parts were
    written with the rank count in their names."""
    path = Path(path)
    n = int(sum(counts))
    fdt = value_dtype(meta.get("precision", "float64"))
    layout_ranks = len(counts) if nranks_in_names else None

    def joined(f):
        for q in PARTICLE_QUANTITIES:
            comps = (3,) if q in VECTORS else ()
            dtype = {"id": np.int64, "material": np.int32}.get(q, fdt)
            layout = h5py.VirtualLayout(shape=(1, n) + comps, dtype=dtype)
            start = 0
            for rank, c in enumerate(counts):
                if c == 0:
                    continue
                src = h5py.VirtualSource(part_name(path, rank, layout_ranks).name, f"particles/all/{q}/value",
                                         shape=(1, c) + comps, dtype=dtype)
                layout[:, start:start + c] = src
                start += c
            g = f[f"particles/all/{q}"]
            del g["value"]
            # a missing part reads as this (plain h5py; read_snapshot refuses): ids -1, NaN, not 0
            fill = -1 if q in ("id", "material") else np.nan
            g.create_virtual_dataset("value", layout, fillvalue=fill)
            element_attrs(g, q)           # (the unit on the new value dataset too)
        f["parameters"].attrs["n_particles"] = n
        f["parameters"].attrs["nranks"] = len(counts)
        f["parameters"].attrs["layout"] = "virtual datasets over per-rank part files"
        # (the skeleton is uncompressed; the particle data in the parts is not)
        f["parameters"].attrs["compression"] = "gzip level 1 + shuffle (in the per-rank part files)"
        if extra is not None:
            extra(f)
    # a small skeleton (h5md, box, step/time, parameters) from a zero-particle state, then VDS values
    empty = {q: np.zeros((0, 3) if q in VECTORS else (0,)) for q in PARTICLE_QUANTITIES}
    empty.update(id=np.zeros(0, np.int64), material=np.zeros(0, np.int32), step=state_head["step"],
                 time=state_head["time"])
    return write_h5md_file(path, empty, {"kind": "snapshot", **meta}, None, compress=False, fsync=fsync, extra=joined,
                           libver=("v110", "latest"))
