"""A driver's checkpoint, and a Simulation continued from one.

    write_checkpoint("ck.h5", sim, spec)            # Simulation or MultiDomainSimulation (gathered)
    sim, ck = simulation_from_checkpoint("ck.h5")   # continues bit for bit on the same backend

The file layout and the reading are pydem/io/checkpoint.py's; here the driver's record is taken
(`checkpoint_record`) and the run rebuilt from what read_checkpoint returns.
"""
from __future__ import annotations

import json
from pathlib import Path

from .io.checkpoint import read_checkpoint, write_checkpoint_data


def write_checkpoint(path, sim, spec=None, contacts: dict | None = None, fsync: bool = True) -> Path:
    """Everything needed to continue `sim` exactly: raw state, history, step, scene, spec."""
    return write_checkpoint_data(path, sim.checkpoint_record(spec), contacts, fsync)


def simulation_from_checkpoint(path, backend: str | None = None):
    """(Simulation continued exactly from the checkpoint, the checkpoint dict)."""
    from .simulation import Simulation
    ck = read_checkpoint(path)
    sim = Simulation(ck["scene"], backend=backend or ck["backend"], _raw=ck["raw"], _step=ck["step"],
                     _flow=ck.get("flow"))
    if ck["rng_state"] != "none" and sim.rng is not None:
        sim.rng.bit_generator.state = json.loads(ck["rng_state"])
    return sim, ck
