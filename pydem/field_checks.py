"""Field validators the scene's parts share (walls, inlets, outlets): each raises ConfigError naming
the field, the value and the rule."""
from __future__ import annotations

import math

import numpy as np

from .errors import ConfigError


def number(name, value, positive=True, allow_inf=False):
    """A finite number (> 0 where `positive`; +inf where `allow_inf`) as a float."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    ok = ok and (math.isfinite(value) or (allow_inf and value == math.inf))
    if not ok or (positive and value <= 0):
        raise ConfigError(name, value, "must be a finite number" + (" > 0" if positive else ""))
    return float(value)


def vector3(name, value, nonzero=False) -> np.ndarray:
    """Three finite numbers (not all zero where `nonzero`) as an array."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ConfigError(name, value, "must be three finite numbers")
    if nonzero and not np.any(arr != 0):
        raise ConfigError(name, value, "must be a non-zero 3-vector")
    return arr
