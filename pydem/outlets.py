"""Particle outlets: which particles leave, and the log of those that did.

Pure logic, no backend: `select` marks the centres an outlet removes, `gather_removed` turns one step's
removals into `Removal` rows (sorted by id, so every backend writes the same log) and
`concat_removals` joins the logs of several steps or ranks.
"""
from __future__ import annotations

from dataclasses import dataclass
import itertools

import numpy as np

from .errors import ConfigError
from .field_checks import vector3
from .inlets import check_region_keys
from .neighbors import wrap_periodic

REGIONS = ("box", "half_space")
_REGION_KEYS = {"box": ("lo", "hi"), "half_space": ("point", "normal")}


@dataclass(frozen=True)
class Outlet:
    """A sink. The field names are the TOML keys of an [[outlets]] entry.

    region "box": removes centres with lo <= x <= hi on every axis; region "half_space": removes
    centres behind the plane, (x - point) . normal < 0 (the normal points into the kept side, as a
    wall's does)."""
    region: str = "box"
    lo: tuple | None = None
    hi: tuple | None = None
    point: tuple | None = None
    normal: tuple | None = None


def check_outlet(outlet: Outlet, domain, index: int = 0) -> None:
    """Raise ConfigError naming the first bad field (outlets[index].<key>). An outlet that would remove
    every particle of the domain box is refused: it is a sign or bound typed wrong."""
    where = f"outlets[{index}]"
    if outlet.region not in REGIONS:
        raise ConfigError(f"{where}.region", outlet.region, f"must be one of {REGIONS}")
    check_region_keys(where, outlet, _REGION_KEYS)
    corners = np.array(list(itertools.product(*zip(domain.lo, domain.hi))), np.float64)
    if outlet.region == "box":
        lo, hi = vector3(f"{where}.lo", outlet.lo), vector3(f"{where}.hi", outlet.hi)
        if np.any(hi <= lo):
            raise ConfigError(f"{where}.hi", outlet.hi, f"must exceed lo = {outlet.lo} on every axis")
        covers, key = bool(np.all(select(outlet, corners))), "hi"
    else:
        vector3(f"{where}.point", outlet.point)
        vector3(f"{where}.normal", outlet.normal, nonzero=True)
        covers, key = bool(np.all(select(outlet, corners))), "normal"
    if covers:       # (both regions are convex: holding the eight corners, they hold the box)
        raise ConfigError(f"{where}.{key}", getattr(outlet, key), f"the outlet covers the whole domain "
                          f"{tuple(domain.lo)}..{tuple(domain.hi)}: it would remove every particle")


def select(outlet: Outlet, x: np.ndarray, domain=None) -> np.ndarray:
    """(N,) bool: True where the centre x (N, 3) is removed. With `domain`, centres are wrapped into
    the box on its periodic axes first (backends wrap only at their neighbour-list rebuilds)."""
    x = np.asarray(x, np.float64).reshape(-1, 3)
    if domain is not None and any(domain.periodic):
        x = x.copy()
        lo = np.asarray(domain.lo, np.float64)
        wrap_periodic(x, lo, np.asarray(domain.hi, np.float64) - lo, domain.periodic)
    if outlet.region == "box":
        return np.all((x >= np.asarray(outlet.lo, np.float64)) & (x <= np.asarray(outlet.hi, np.float64)), axis=1)
    return (x - np.asarray(outlet.point, np.float64)) @ np.asarray(outlet.normal, np.float64) < 0


def select_any(outlets, x: np.ndarray, domain=None) -> np.ndarray:
    """(N,) int32: the index of the first outlet that removes each centre, -1 where none does."""
    x = np.asarray(x, np.float64).reshape(-1, 3)
    which = np.full(len(x), -1, np.int32)
    for i, outlet in enumerate(outlets):
        which[(which < 0) & select(outlet, x, domain)] = i
    return which


@dataclass(frozen=True, eq=False)
class Removal:
    """Rows of removed particles: id, the step they left at, mass, velocity and which outlet."""
    id: np.ndarray          # (K,) int64
    step: np.ndarray        # (K,) int64
    mass: np.ndarray        # (K,)
    velocity: np.ndarray    # (K, 3)
    outlet: np.ndarray      # (K,) int32

    def __len__(self):
        return len(self.id)

    @classmethod
    def empty(cls) -> "Removal":
        return cls(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)), np.zeros(0, np.int32))

    def to_dict(self) -> dict:
        return {"id": self.id, "step": self.step, "mass": self.mass, "velocity": self.velocity, "outlet": self.outlet}


def gather_removed(outlets, step: int, x, ids, mass, velocity, domain=None):
    """(keep mask (N,), Removal of the others sorted by id). The rows come sorted whatever order the
    caller holds its particles in, so every backend logs the same removals."""
    which = select_any(outlets, x, domain)
    gone = np.flatnonzero(which >= 0)
    gone = gone[np.argsort(np.asarray(ids)[gone], kind="stable")]
    removal = Removal(id=np.asarray(ids, np.int64)[gone], step=np.full(len(gone), step, np.int64),
                      mass=np.asarray(mass, np.float64)[gone],
                      velocity=np.asarray(velocity, np.float64).reshape(-1, 3)[gone], outlet=which[gone])
    return which < 0, removal


def concat_removals(logs) -> Removal:
    """One Removal holding the rows of `logs` in the order given (ranks' logs of one step: sort after,
    e.g. with `sorted_removals`)."""
    logs = list(logs)
    if not logs:
        return Removal.empty()
    return Removal(*(np.concatenate([getattr(log, name) for log in logs])
                     for name in ("id", "step", "mass", "velocity", "outlet")))


def sorted_removals(log: Removal) -> Removal:
    """The rows ordered by (step, id): the same log whichever ranks held the particles."""
    order = np.lexsort((log.id, log.step))
    return Removal(log.id[order], log.step[order], log.mass[order], log.velocity[order], log.outlet[order])
