"""Checkpoints of many ranks without a gather: each rank writes its part, rank 0 the file joining them.

    checkpoint_<step>.rank<r>.h5   rank r's own particles: the H5MD particles (as a snapshot part) and
                                   /checkpoint/raw, its owned rows of raw_state() (with their contact
                                   history) and, on GPUs, its device image (cuda_rank<r>_*)
    checkpoint_<step>.h5           the particles as virtual datasets over the parts (it opens as a
                                   snapshot), /checkpoint (attributes, parts = P, raw/decomposition_*),
                                   /scene and /decomposition, as a gathered checkpoint has them

`read_checkpoint` (pydem/io/checkpoint.py) joins the parts' raw arrays into the gathered layout, so a restart on
the same rank count, on another one or in one process reads it as it would a gathered checkpoint.
Rank 0 writes the joining file once every part is on disk (pydem/io/parallel.py: `wait_for_parts`).
What goes in is plain data: a rank's part (a driver's checkpoint_part(): state, raw, meta) and the
joining file's head (its checkpoint_part_head(spec): checkpoint_head's, the step and the
decomposition's raw arrays).
"""
from __future__ import annotations

from pathlib import Path

from .checkpoint import write_checkpoint_groups, write_raw
from .parallel import write_master, write_part


def write_checkpoint_part(path, rank: int, part: dict, fsync: bool = True, run_id: str | None = None) -> Path:
    """A snapshot part of the rank's particles (write_part) with its raw rows under /checkpoint/raw."""
    def raw(f):
        c = f.create_group("checkpoint")
        c.attrs["rank"] = rank
        write_raw(c.create_group("raw"), part["raw"])
    return write_part(path, rank, part["state"], part["meta"], fsync, run_id=run_id, kind="checkpoint-part",
                      extra=raw)


def write_checkpoint_master(path, counts: list[int], head: dict, fsync: bool = True, run_id: str | None = None) -> Path:
    def groups(f):
        write_checkpoint_groups(f, head, parts=len(counts))
        if run_id is not None:
            f["checkpoint"].attrs["run_id"] = run_id      # read_checkpoint joins only parts of this run
    return write_master(path, counts, head["state"], {**head["meta"], "kind": "checkpoint"}, fsync, extra=groups)
