"""Analysis of a run's HDF5 snapshots (the same files `pydem run` writes; `pydem analyze RUN`).

    from pydem import analysis
    run = analysis.load_run("runs/settle")
    snap = run.read(-1)                                   # last snapshot, arrays ordered by id
    analysis.packing_fraction(snap)                       # region: the box minus 2 diameters at walls
    analysis.packing_fraction(snap, region=((0, 0, 0.002), (0.01, 0.01, 0.006)))
    analysis.kinetic_energy_series(run)                   # translational / rotational over time
    analysis.coordination(snap)["mean"]                   # needs snapshots written with contacts
    analysis.velocity_profile(snap, "z", bins=20); analysis.packing_profile(snap, "z")
    analysis.force_distribution(snap); analysis.stress_tensor(snap)["sigma"]

Conventions (regions, sign of the stress, what counts as a contact) are in pydem/analysis/core.py.
"""
from .core import (Run, box, coordination, default_region, force_distribution, kinetic_energy,
                   kinetic_energy_series, load_run, packing_fraction, packing_profile, stress_tensor,
                   velocity_profile)
from .geometry import sphere_box_volume

__all__ = ["Run", "box", "coordination", "default_region", "force_distribution", "kinetic_energy",
           "kinetic_energy_series", "load_run", "packing_fraction", "packing_profile", "sphere_box_volume",
           "stress_tensor", "velocity_profile"]
