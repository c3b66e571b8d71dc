"""Particle generators: lattices, random fills of a box, radius distributions, files (CSV / HDF5)."""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .errors import ConfigError


def radii(spec, n: int, rng: np.random.Generator, field: str = "radius") -> np.ndarray:
    """A number, or a table {distribution = "uniform" | "lognormal", ...}."""
    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        return np.full(n, float(spec))
    if not isinstance(spec, dict):
        raise ConfigError(field, spec, "must be a number [m] or a table with a distribution")
    kind = spec.get("distribution")
    if kind == "uniform":
        lo, hi = float(spec["min"]), float(spec["max"])
        if not 0 < lo <= hi:
            raise ConfigError(f"{field}.min", lo, "uniform radii need 0 < min <= max")
        return rng.uniform(lo, hi, n)
    if kind == "lognormal":
        med, sig = float(spec["median"]), float(spec["sigma"])
        lo, hi = float(spec.get("min", med / 10)), float(spec.get("max", med * 10))
        if med <= 0 or sig < 0:
            raise ConfigError(f"{field}.median", med, "lognormal radii need median > 0 and sigma >= 0")
        return np.clip(med * np.exp(sig * rng.standard_normal(n)), lo, hi)
    raise ConfigError(f"{field}.distribution", kind, "must be 'uniform' or 'lognormal'")


def lattice(counts, spacing: float, origin=(0.0, 0.0, 0.0), jitter: float = 0.0, rng=None) -> np.ndarray:
    """Simple cubic lattice, centres at origin + (i + 1/2) spacing, optional uniform jitter +-jitter."""
    counts = [int(c) for c in counts]
    if len(counts) != 3 or min(counts) < 1:
        raise ConfigError("particles.counts", counts, "must be three integers >= 1")
    if not spacing > 0:
        raise ConfigError("particles.spacing", spacing, "must be > 0")
    g = [(np.arange(c) + 0.5) * spacing + o for c, o in zip(counts, origin)]
    pos = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)
    if jitter:
        pos = pos + (rng or np.random.default_rng(1)).uniform(-jitter, jitter, pos.shape)
    return pos


def random_fill(lo, hi, radius: np.ndarray, rng: np.random.Generator, max_tries: int = 200) -> np.ndarray:
    """Place spheres one by one at random non-overlapping spots inside [lo + r, hi - r]."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    order = np.argsort(-radius)                       # big ones first
    rmax = float(radius.max())
    cell = 2 * rmax
    ncell = np.maximum(1, ((hi - lo) / cell).astype(int))
    grid: dict = {}
    pos = np.zeros((len(radius), 3))
    for idx in order:
        r = radius[idx]
        if np.any(hi - lo < 2 * r):
            raise ConfigError("particles.radius", float(r), f"does not fit the fill region {lo.tolist()}..{hi.tolist()}")
        for _ in range(max_tries):
            p = rng.uniform(lo + r, hi - r)
            c = np.minimum(((p - lo) / cell).astype(int), ncell - 1)
            ok = True
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    for dz in (-1, 0, 1):
                        for q in grid.get((c[0] + dx, c[1] + dy, c[2] + dz), ()):
                            if np.sum((pos[q] - p) ** 2) < (radius[q] + r) ** 2:
                                ok = False
                                break
                        if not ok:
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if ok:
                pos[idx] = p
                grid.setdefault(tuple(c), []).append(idx)
                break
        else:
            raise ConfigError("particles.count", len(radius), f"could not place particle {idx} without overlap "
                              f"after {max_tries} tries: the fill region is too full")
    return pos


def from_file(path: str | Path) -> dict:
    """Columns x, y, z, r and optionally vx, vy, vz, wx, wy, wz, material, id (CSV header or HDF5 datasets)."""
    path = Path(path)
    if not path.exists():
        raise ConfigError("particles.file", str(path), "file not found")
    if path.suffix.lower() in (".h5", ".hdf5"):
        import h5py
        with h5py.File(path, "r") as f:
            cols = {k: np.asarray(f[k]) for k in f.keys() if isinstance(f[k], h5py.Dataset)}
    else:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        if not rows:
            raise ConfigError("particles.file", str(path), "has no rows (a header line x,y,z,r is needed)")
        cols = {k.strip(): np.array([float(r[k]) for r in rows]) for k in rows[0]}
    for need in ("x", "y", "z", "r"):
        if need not in cols:
            raise ConfigError("particles.file", str(path), f"has no column '{need}' (need x, y, z, r)")
    out = dict(position=np.stack([cols["x"], cols["y"], cols["z"]], 1), radius=cols["r"])
    if all(k in cols for k in ("vx", "vy", "vz")):
        out["velocity"] = np.stack([cols["vx"], cols["vy"], cols["vz"]], 1)
    if all(k in cols for k in ("wx", "wy", "wz")):
        out["angular_velocity"] = np.stack([cols["wx"], cols["wy"], cols["wz"]], 1)
    if "material" in cols:
        out["material"] = cols["material"].astype(np.int32)
    if "id" in cols:
        out["id"] = cols["id"].astype(np.int64)
    return out
