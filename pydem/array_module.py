"""Which array library an array lives in: a GPU subdomain's packs stay on its GPU (CuPy), a NumPy
subdomain's (and an MPI rank's host-staged ones) are NumPy. Code that moves particles between
subdomains is written once for both, with `xp = array_module(...)`; cupy is never imported here."""
from __future__ import annotations

import sys

import numpy as np


def array_module(*arrays):
    """cupy when any of `arrays` is a CuPy array, else numpy."""
    cp = sys.modules.get("cupy")
    if cp is not None and any(isinstance(a, cp.ndarray) for a in arrays):
        return cp
    return np


def to_host(a):
    """`a` as a NumPy array (a copy from the device for a CuPy array; NumPy arrays as they are)."""
    return a.get() if array_module(a) is not np else a


def pack_to_host(pack: dict) -> dict:
    return {k: to_host(v) for k, v in pack.items()}


def stable_argsort(a):
    """A stable argsort in `a`'s library (CuPy's sort is a stable radix sort and takes no `kind`)."""
    xp = array_module(a)
    return np.argsort(a, kind="stable") if xp is np else xp.argsort(a)
