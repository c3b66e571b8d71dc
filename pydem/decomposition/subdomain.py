"""One rank's share of the particles: a NumpyBackend over owned + ghost particles.

`SubdomainBackend` is the NumPy reference backend with an owned mask. It computes forces over
every pair it holds (owned-owned, owned-ghost, ghost-ghost) exactly as the single-domain backend
does, so the force on an owned particle is the same sum of the same pair terms (in another order).
Forces on ghosts are incomplete and meaningless: ghosts are integrated along with everything else
(the base `advance`, untouched) but their state is overwritten by the owner's copy before the next
step, and only owned particles are checked, exported, counted and gathered.

The pair list is rebuilt only when the driver redistributes (the skin criterion, reduced over all
ranks), never on the backend's own test, because a rebuild changes which rows are ghosts.
"""
from __future__ import annotations

import numpy as np

from ..backends.numpy_backend import NumpyBackend
from .halo import DYNAMIC_FIELDS, PARTICLE_FIELDS


IMAGE_PREFIX = "cuda_rank"        # raw keys of a CUDA subdomain's GPU rows: cuda_rank<r:05d>_<buffer>


def rows_of(row_ids, ids) -> np.ndarray:
    """Local rows of the given ids (all must be present) in a backend whose rows hold `row_ids`."""
    o = np.argsort(row_ids, kind="stable")
    return o[np.searchsorted(row_ids[o], ids)]


def owned_raw(raw: dict, own) -> dict:
    """raw_state() rows of the particles `own` (ids), with their own contact rows."""
    keep, hkeep = np.isin(raw["id"], own), np.isin(raw["history_id"], own)
    return {k: (v[hkeep] if k.startswith("history_") else v[keep]) for k, v in raw.items()}


def join_raw(parts: list) -> dict:
    """raw_state() parts of several ranks (owned_raw layout) as one raw_state: particles in id order,
    history rows by (id, partner). Keys that are one rank's own (its GPU image, `cuda_rank<r>_*`) and
    keys every part holds alike are taken from the part that has them."""
    parts = [p for p in parts if p]
    hist = [k for k in parts[0] if k.startswith("history_")]
    per = [k for k in parts[0] if not k.startswith(("history_", IMAGE_PREFIX, "decomposition_"))]
    out = {k: np.concatenate([np.asarray(p[k]) for p in parts]) for k in per + hist}
    o = np.argsort(out["id"], kind="stable")
    for k in per:
        out[k] = out[k][o]
    ho = np.lexsort((out["history_partner"], out["history_id"]))
    for k in hist:
        out[k] = out[k][ho]
    for p in parts:
        out.update({k: v for k, v in p.items() if k.startswith((IMAGE_PREFIX, "decomposition_"))})
    return out


def owned_contacts(c: dict, own) -> dict:
    """The contacts a rank reports: pairs whose smaller id is in `own`, walls of particles in `own`."""
    kp, kw = np.isin(c["i"], own), np.isin(c["wall_particle"], own)
    out = {k: c[k][kp] for k in ("i", "j", "overlap", "xi")}
    out.update({k: c[k][kw] for k in ("wall_particle", "wall", "wall_overlap", "wall_xi")})
    return out


class SubdomainBackend(NumpyBackend):
    name = "numpy-subdomain"

    def __init__(self, model, arrays: dict):
        self.owned = np.ones(len(arrays["id"]), bool)
        super().__init__(model, arrays)

    # ---- hooks into NumpyBackend -----------------------------------------------------------------
    def _permute(self, order):
        super()._permute(order)
        self.owned = self.owned[order]

    def _needs_rebuild(self) -> bool:            # the driver decides, for all ranks at once
        return False

    def _check_finite(self, step):              # owned rows only: a ghost's are its owner's to check
        return super()._check_finite(step, None if self.owned.all() else self.owned)

    def check_errors(self):                     # (advance raised them already)
        return None

    # ---- what the driver reads -----------------------------------------------------------------
    def max_displacement2(self) -> float:
        """Largest squared displacement of an owned particle since the last rebuild."""
        if not self.owned.any():
            return 0.0
        d = self.x[self.owned] - self.x_ref[self.owned]
        return float(np.max(np.einsum("ij,ij->i", d, d)))

    def owned_pack(self) -> dict:
        """Every per-particle array of the owned particles, plus their contact history rows."""
        o = np.flatnonzero(self.owned)
        pack = {k: getattr(self, k)[o].copy() for k in PARTICLE_FIELDS if getattr(self, k, None) is not None}
        rows = self.owned_history_rows()
        pack.update({f"rows_{k}": v for k, v in rows.items()})
        return pack

    def owned_history_rows(self) -> dict:
        rows = self.history_rows()
        keep = np.isin(rows["id"], self.id[self.owned])
        return {k: v[keep] for k, v in rows.items()}

    def load_local(self, owned: dict, ghosts: dict | None, rows: dict, x_ref_field: str | None = None):
        """Replace the particle set with `owned` + `ghosts` packs and rebuild at the current positions
        (or at the packs' `x_ref_field` positions, when continuing from a checkpoint)."""
        parts = [owned] if ghosts is None else [owned, ghosts]
        x_ref = None if x_ref_field is None else np.concatenate([p[x_ref_field] for p in parts])
        for k in PARTICLE_FIELDS:
            if k in owned:
                setattr(self, k, np.ascontiguousarray(np.concatenate([p[k] for p in parts])))
        n_own = len(owned["id"])
        n = len(self.id)
        self.owned = np.zeros(n, bool)
        self.owned[:n_own] = True
        nw = self.model.features.walls
        self.wall_contact = np.zeros((n, nw), bool)
        if self.wall_xi is not None:
            self.wall_xi = np.zeros((n, nw, 3), self.fdtype)
        if hasattr(self, "pi"):
            del self.pi
        self._rebuild(history=rows, x_ref=self.x.copy() if x_ref is None else np.asarray(x_ref, self.dtype))

    def owned_raw_state(self) -> dict:
        """raw_state() of the owned particles only, with their own contact rows."""
        return owned_raw(self.raw_state(), self.id[self.owned])

    def dynamic_rows(self, idx) -> dict:
        """The arrays a ghost refresh sends, at local rows `idx`."""
        return {f: getattr(self, f)[idx] for f in DYNAMIC_FIELDS if getattr(self, f, None) is not None}

    def set_dynamic_rows(self, idx, pack: dict):
        """Write a refresh's arrays (dynamic_rows of the owner) into local rows `idx`."""
        for f, val in pack.items():
            getattr(self, f)[idx] = val

    def local_index(self, ids) -> np.ndarray:
        return rows_of(self.id, ids)

    def state(self) -> dict:
        out = super().state()
        keep = np.isin(out["id"], self.id[self.owned])
        return {k: v[keep] for k, v in out.items()}

    def contacts(self) -> dict:
        """Contacts held by this rank: pairs whose smaller id is owned here, walls of owned particles."""
        return owned_contacts(super().contacts(), self.id[self.owned])
