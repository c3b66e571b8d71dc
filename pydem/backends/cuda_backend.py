"""CUDA backend: the physics of numpy_backend.py in hand-written kernels (kernels/*.cu via CuPy).

Device layout (sorted by the Hilbert key of each particle's cell; N particles, S history slots):
  X[2]  (N, 4) real   x, y, z, v_est.x at t         ping-pong: the step reads X[cur], writes X[nxt]
  V[2]  (N, 2) real   v_est.y, v_est.z               ping-pong
  VH    (N, 4) real   v_half (t - dt/2), w = path length since the last sort (own thread only)
  W[2], WH            the same for angular velocity (rotation only)
  rad, mass (N,) real (polydisperse only); mat (N,) int32 and tab (6, M, M) (several materials only)
  ids (N,) int32 (int64 when ids need it); cells (NCX*NCY*NCZ, 2) int32 (first, end) per cell
  hcount (N,) uint8, hpart (S, N) ids, hxi (3, S, N) creal   (friction only: per-particle slots)
One kernel launch per step (step.cu): gather forces over 27 cells (no atomics on forces, so runs are
bit-reproducible), walls, gravity, leapfrog. v_est = v_half + dt/2 a_prev is stored (the extrapolated
estimate of DESIGN.md; half_step stores v_half), so a_prev need not be.
Re-sort (cells.cu, permute.cu): when the largest path length since the last sort exceeds skin/2; the
host reads that maximum every few steps, the interval chosen from its growth rate, and the kernels
flag (ERR_STALE) any particle whose path exceeds the full skin (the point where a contact could be
missed: the search is around the particle's current cell), so a late check can never go unnoticed.
Precision: float32 (all float), float64 (all double), mixed (state in double, contact math in
float32 on double differences, as the NumPy reference's "mixed"; notes/gpu.md).
"""
from __future__ import annotations

import math
import os

import numpy as np

from ..errors import CapacityError, InstabilityError
from ..model import Model
from ..neighbors import CellGrid
from . import kernel_loader as kl

_REASONS = [(1, "non-finite position or velocity"), (2, "left the domain on axis x"),
            (4, "left the domain on axis y"), (8, "left the domain on axis z"),
            (16, None), (32, None), (64, None)]
BLOCK = 128


def history_capacity(radius: np.ndarray, walls: int) -> int:
    """Slots per particle: 12 for monodisperse spheres, more for wide size distributions."""
    env = os.environ.get("PYDEM_HISTORY_SLOTS")
    if env:
        return int(env)
    q = float(radius.max() / radius.min())
    if q == 1.0:
        return 12
    return int(min(255, math.ceil(12 * ((1 + q) / 2) ** 2) + min(walls, 3)))


class CudaBackend:
    name = "cuda"

    def __init__(self, model: Model, arrays: dict, features=None, slots: int | None = None):
        import cupy as cp
        self.cp = cp
        self.model = model
        f = self.f = features or model.features
        if f.extrapolate_linear:
            from ..errors import ConfigError
            raise ConfigError("run.velocity_estimate", "extrapolated2", "not implemented on the CUDA backend yet; "
                              "use 'extrapolated' there")
        prec = model.precision
        self.rdt = np.float32 if prec == "float32" else np.float64
        self.cdt = np.float32 if prec in ("float32", "mixed") else np.float64
        order = np.argsort(np.asarray(arrays["id"]), kind="stable")
        host = lambda k, dt: np.ascontiguousarray(np.asarray(arrays[k])[order], dtype=dt)
        ids = host("id", np.int64)
        n = self.n = len(ids)
        if n >= 2 ** 31 - 1:
            raise CapacityError(f"N = {n}: at most 2^31 - 2 particles per GPU")
        pos, vel = host("position", self.rdt), host("velocity", self.rdt)
        rad, mass = host("radius", self.rdt), host("mass", self.rdt)
        if not f.polydisperse and (np.any(rad != rad[0]) or np.any(mass != mass[0])):
            raise ValueError("a monodisperse build needs one radius and one mass")
        self.id64 = bool(ids.min() < -(2 ** 31) + 64 or ids.max() >= 2 ** 31 - 1)
        self.idt = np.int64 if self.id64 else np.int32
        self.slots = slots or history_capacity(rad, f.walls)
        self.grid = CellGrid.build(model.lo, model.hi, model.periodic, model.cutoff)
        self.ncells = int(np.prod(self.grid.ncell))
        self.flags = kl.defines(model, float(rad[0]), float(mass[0]), self.slots, self.id64, f)
        self._check_memory()
        step_mod = kl.module("step.cu", self.flags)
        cells_mod = kl.module("cells.cu", self.flags)
        perm_mod = kl.module("permute.cu", self.flags)
        self.k_step = step_mod.get_function("dem_step")
        self.k_keys = cells_mod.get_function("cell_keys")
        self.k_ranges = cells_mod.get_function("cell_ranges")
        self.k_gather = {s: perm_mod.get_function(f"gather_{s}") for s in (1, 4, 8, 16, 32)}
        try:
            self._allocate(pos, vel, host("angular_velocity", self.rdt), rad, mass, host("material", np.int32), ids)
        except cp.cuda.memory.OutOfMemoryError as e:
            raise CapacityError(self._oom_message()) from e
        self.n_rebuilds = 0
        self.step = 0
        self._stepped = False
        self._resort()

    # ---- memory ---------------------------------------------------------------------------------
    def bytes_per_particle(self) -> int:
        """Bytes of device state per particle (without cell ranges and sort scratch)."""
        r, c, i = np.dtype(self.rdt).itemsize, np.dtype(self.cdt).itemsize, np.dtype(self.idt).itemsize
        f = self.f
        b = 4 * r * 2 + 2 * r * 2 + 4 * r + i
        if f.rotation:
            b += 4 * r * 3
        if f.polydisperse:
            b += 2 * r
        if f.materials > 1:
            b += 4
        if f.friction:
            b += 1 + self.slots * (i + 3 * c)
        return b

    def _oom_message(self):
        cp = self.cp
        free, _ = cp.cuda.runtime.memGetInfo()
        free += cp.get_default_memory_pool().free_bytes()
        per = self.bytes_per_particle() + 8 * self.ncells / max(1, self.n) + 12
        return (f"N = {self.n} particles need about {per * self.n / 1e9:.2f} GB of GPU memory "
                f"({per:.0f} B per particle with this scene's features); {free / 1e9:.2f} GB is free, "
                f"which fits about {int(free / per / 1.05):,} particles")

    def _check_memory(self):
        cp = self.cp
        free, _ = cp.cuda.runtime.memGetInfo()
        free += cp.get_default_memory_pool().free_bytes()
        per = self.bytes_per_particle() + 12
        need = per * self.n + 8 * self.ncells
        if need * 1.05 > free:
            raise CapacityError(self._oom_message())

    def _allocate(self, pos, vel, w, rad, mass, mat, ids):
        cp, n, f, rdt = self.cp, self.n, self.f, self.rdt
        x = np.empty((n, 4), rdt)
        x[:, :3] = pos
        x[:, 3] = vel[:, 0]
        self.X = [cp.asarray(x), cp.empty((n, 4), rdt)]
        self.V = [cp.asarray(np.ascontiguousarray(vel[:, 1:])), cp.empty((n, 2), rdt)]
        vh = np.zeros((n, 4), rdt)
        vh[:, :3] = vel
        self.VH = cp.asarray(vh)
        del x, vh
        self.cur = 0
        if f.rotation:
            w4 = np.zeros((n, 4), rdt)
            w4[:, :3] = w
            self.W = [cp.asarray(w4), cp.empty((n, 4), rdt)]
            self.WH = cp.asarray(w4)
        else:
            self.W, self.WH = [None, None], None
        self.rad = cp.asarray(rad) if f.polydisperse else None
        self.mass = cp.asarray(mass) if f.polydisperse else None
        self.mat = cp.asarray(mat) if f.materials > 1 else None
        if f.materials > 1:
            t = self.model.tables
            m = t.k.shape[0]
            tab = np.zeros((6, max(m, f.materials), max(m, f.materials)), self.cdt)
            for q, a in enumerate((t.k, t.gamma, 2.0 * t.beta, t.kt, t.gamma_t, t.mu)):
                tab[q, :m, :m] = a
            self.tab = cp.asarray(tab[:, :f.materials, :f.materials].copy())
        else:
            self.tab = None
        self.ids = cp.asarray(ids.astype(self.idt))
        self.host_ids = ids
        if f.friction:
            self.hcount = cp.zeros(n, np.uint8)
            self.hpart = cp.zeros((self.slots, n), self.idt)
            self.hxi = cp.zeros((3, self.slots, n), self.cdt)
        else:
            self.hcount = self.hpart = self.hxi = None
        self.cells = cp.zeros((self.ncells, 2), np.int32)
        self.maxpath = cp.zeros(1, np.uint32)
        self._null = cp.zeros(8, np.uint64)        # stands for buffers a build does not use
        self.err = cp.zeros(32, np.uint64)

    # ---- re-sort --------------------------------------------------------------------------------
    def _grid(self):
        return ((self.n + BLOCK - 1) // BLOCK,), (BLOCK,)

    def _gather(self, a, perm):
        cp = self.cp
        out = cp.empty_like(a)
        per = a.nbytes // self.n
        self.k_gather[per](*self._grid(), (a, perm, out, np.int32(self.n)))
        return out

    def _resort(self):
        """Wrap periodic axes, sort by (Hilbert key of cell, index), carry every row, rebuild ranges."""
        cp, n = self.cp, self.n
        packed = cp.empty(n, np.uint64)
        X = self.X[self.cur]
        self.k_keys(*self._grid(), (X, packed, np.int32(n)))
        packed.sort()
        perm = packed.view(np.uint32)[0::2].astype(np.int32)      # low word: the old index
        c = self.cur
        self.X[c] = self._gather(self.X[c], perm)
        self.V[c] = self._gather(self.V[c], perm)
        self.VH = self._gather(self.VH, perm)
        if self.f.rotation:
            self.W[c] = self._gather(self.W[c], perm)
            self.WH = self._gather(self.WH, perm)
        for name in ("rad", "mass", "mat", "ids", "hcount"):
            a = getattr(self, name)
            if a is not None:
                setattr(self, name, self._gather(a, perm))
        if self.f.friction:
            for s in range(self.slots):
                self.hpart[s] = self._gather(self.hpart[s], perm)
                for comp in range(3):
                    self.hxi[comp, s] = self._gather(self.hxi[comp, s], perm)
        self.cells.fill(0)
        self.k_ranges(*self._grid(), (packed, self.X[c], self.cells, np.int32(n)))
        del packed
        self.VH[:, 3] = 0
        self.maxpath.fill(0)
        self.n_rebuilds += 1
        self._path_prev, self._since_check = 0.0, 0

    # ---- the step kernel ------------------------------------------------------------------------
    def _launch(self, mode: int, step: int, xbuf=None, lpart=None, lcount=None):
        c, nx = self.cur, 1 - self.cur
        X = self.X[c] if xbuf is None else xbuf
        args = (X, self.V[c], self.X[nx], self.V[nx], self.VH,
                self.W[c], self.W[nx], self.WH, self.rad, self.mass, self.mat, self.tab,
                self.cells, self.ids, self.hcount, self.hpart, self.hxi, self.maxpath, self.err,
                lpart, lcount, np.int32(self.n), np.int64(step), np.int32(mode))
        self.k_step(*self._grid(), tuple(self._null if a is None else a for a in args))

    def _swap(self):
        self.cur = 1 - self.cur

    def prime(self):
        """v(0) -> v(-dt/2) with a(0), as the NumPy reference (no history written)."""
        self._launch(1, self.step)
        self._swap()
        self._stepped = False
        self._raise_errors()

    def _path_max(self) -> float:
        return float(self.maxpath.get().view(np.float32)[0])

    def advance(self, nsteps: int, step0: int):
        half_skin = 0.5 * self.model.skin
        s = 0
        interval = 1
        while s < nsteps:
            p = self._path_max()
            if p > half_skin:
                self._raise_errors()      # before the re-sort: recorded indices are in the old order
                self._resort()
                p = 0.0
                interval = 1
            else:
                k = self._since_check
                rate = (p - self._path_prev) / k if k else 0.0
                if k and rate > 0:
                    interval = int(max(1, min(64, (half_skin - p) / (2.0 * rate))))
                elif k:
                    interval = 64
                self._path_prev, self._since_check = p, 0
            todo = min(interval, nsteps - s)
            for q in range(todo):
                self.step = step0 + s + q
                self._launch(0, self.step)
                self._swap()
            self._since_check += todo
            s += todo
        self.step = step0 + nsteps
        self._stepped = "prev"     # contacts of the last step are those at the previous X buffer
        self._raise_errors()

    def _raise_errors(self):
        e = self.err.get()
        if e[0] == 0:
            return
        k = int(min(e[1], 14))
        rec = [(int(e[2 + 2 * q]) >> 8, int(e[2 + 2 * q]) & 0xFF, int(e[3 + 2 * q])) for q in range(k)]
        step = min(r[0] for r in rec)
        first = [r for r in rec if r[0] == step]
        flag = first[0][1]
        ids_now = self.ids.get().astype(np.int64)
        ids = sorted({int(ids_now[r[2]]) for r in first if r[1] == flag})
        if flag == 32:
            raise CapacityError(f"contact history overflow at step {step}: particle ids {ids} have more than "
                                f"{self.slots} contacts; set PYDEM_HISTORY_SLOTS to a larger capacity")
        if flag == 64:
            raise InstabilityError(step, ids, f"moved more than the skin ({self.model.skin:.3g} m) between "
                                   "neighbour checks (contacts could be missed)")
        if flag == 16:
            raise InstabilityError(step, ids, f"overlap beyond {self.model.max_overlap} of the smaller radius")
        reason = dict((a, b) for a, b in _REASONS if b)[flag]
        raise InstabilityError(step, ids, reason)

    # ---- reading the state back -----------------------------------------------------------------
    def _host_order(self):
        ids = self.ids.get().astype(np.int64)
        return ids, np.argsort(ids, kind="stable")

    def state(self) -> dict:
        ids, o = self._host_order()
        X = self.X[self.cur].get()
        V = self.V[self.cur].get()
        vel = np.stack([X[:, 3], V[:, 0], V[:, 1]], 1)
        out = dict(id=ids[o], position=X[o, :3].astype(np.float64), velocity=vel[o].astype(np.float64))
        if self.f.polydisperse:
            out["radius"] = self.rad.get()[o].astype(np.float64)
            out["mass"] = self.mass.get()[o].astype(np.float64)
        else:
            out["radius"] = np.full(self.n, float(self.rdt(self._mono("r"))))
            out["mass"] = np.full(self.n, float(self.rdt(self._mono("m"))))
        out["material"] = self.mat.get()[o] if self.mat is not None else np.zeros(self.n, np.int32)
        if self.f.rotation:
            out["angular_velocity"] = self.W[self.cur].get()[o, :3].astype(np.float64)
        else:
            out["angular_velocity"] = np.zeros_like(out["position"])
        return out

    def _mono(self, what):
        flag = {"r": "-DP_R=", "m": "-DP_M="}[what]
        return float(next(f for f in self.flags if f.startswith(flag))[len(flag):])

    def _rows(self):
        """(id, partner, xi) of every live contact, each particle's own copy."""
        ids = self.ids.get().astype(np.int64)
        n, S = self.n, self.slots
        if not self._stepped:
            return ids, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
        if self.f.friction:
            cnt = self.hcount.get().astype(np.int64)
            part = self.hpart.get().astype(np.int64)
            xi = self.hxi.get().astype(np.float64)
        else:
            cp = self.cp
            lpart = cp.zeros((S, n), self.idt)
            lcount = cp.zeros(n, np.uint8)
            xbuf = self.X[1 - self.cur] if self._stepped == "prev" else self.X[self.cur]
            self._launch(2, self.step, xbuf=xbuf, lpart=lpart, lcount=lcount)
            self._raise_errors()
            cnt, part, xi = lcount.get().astype(np.int64), lpart.get().astype(np.int64), None
        live = np.arange(S)[:, None] < cnt[None, :]
        s_idx, p_idx = np.nonzero(live)
        rid, rpart = ids[p_idx], part[s_idx, p_idx]
        rxi = xi[:, s_idx, p_idx].T if xi is not None else np.zeros((len(rid), 3))
        return ids, rid, rpart, rxi

    def history_rows(self) -> dict:
        _, rid, rpart, rxi = self._rows()
        o = np.lexsort((rpart, rid))
        return dict(id=rid[o], partner=rpart[o], xi=rxi[o])

    def contacts(self) -> dict:
        st = self.state()
        _, rid, rpart, rxi = self._rows()
        sid = st["id"]
        pos, r = st["position"], st["radius"]
        m = self.model
        pair = (rpart >= 0) & (rid < rpart)
        i, j, xi = rid[pair], rpart[pair], rxi[pair]
        ii, jj = np.searchsorted(sid, i), np.searchsorted(sid, j)
        d = pos[jj] - pos[ii]
        L = m.hi - m.lo
        for ax in np.flatnonzero(m.periodic):
            d[:, ax] -= L[ax] * np.round(d[:, ax] / L[ax])
        ov = r[ii] + r[jj] - np.linalg.norm(d, axis=1)
        o = np.lexsort((j, i))
        wsel = rpart < 0
        wp, ww, wxi = rid[wsel], (-1 - rpart[wsel]).astype(np.int64), rxi[wsel]
        wi = np.searchsorted(sid, wp)
        wov = np.array([r[a] - (pos[a] - m.walls_point[w]) @ m.walls_normal[w] for a, w in zip(wi, ww)],
                       dtype=np.float64).reshape(-1)
        ow = np.lexsort((ww, wp))
        return dict(i=i[o], j=j[o], overlap=ov[o], xi=xi[o], wall_particle=wp[ow], wall=ww[ow],
                    wall_overlap=wov[ow], wall_xi=wxi[ow])

    # ---- checkpoint / restore -------------------------------------------------------------------
    def raw_state(self) -> dict:
        ids, o = self._host_order()
        X, V, VH = self.X[self.cur].get(), self.V[self.cur].get(), self.VH.get()
        ve = np.stack([X[:, 3], V[:, 0], V[:, 1]], 1)[o]
        vh = VH[o, :3]
        half = self.rdt(0.5 * self.model.dt)
        st = self.state()
        out = dict(id=ids[o], x=X[o, :3], v_half=vh, a_prev=((ve - vh) / half).astype(self.rdt), x_ref=X[o, :3],
                   radius=st["radius"].astype(self.rdt), mass=st["mass"].astype(self.rdt),
                   material=st["material"], cuda_v_est=ve)
        if self.f.rotation:
            W, WH = self.W[self.cur].get()[o, :3], self.WH.get()[o, :3]
            out.update(w_half=WH, alpha_prev=((W - WH) / half).astype(self.rdt), cuda_w_est=W)
        out.update({f"history_{k}": v for k, v in self.history_rows().items()})
        return out

    def load_raw_state(self, raw: dict):
        """Continue from raw arrays (from this backend exactly; from NumPy's through v_est)."""
        cp, rdt = self.cp, self.rdt
        o = np.argsort(np.asarray(raw["id"]), kind="stable")
        ids = np.asarray(raw["id"], np.int64)[o]
        if len(ids) != self.n:
            raise ValueError("raw state has a different particle count")
        half = rdt(0.5 * self.model.dt)
        vh = np.asarray(raw["v_half"], rdt)[o]
        ve = np.asarray(raw["cuda_v_est"], rdt)[o] if "cuda_v_est" in raw else \
            (vh + half * np.asarray(raw["a_prev"], rdt)[o] if self.f.extrapolate_velocity else vh)
        x = np.empty((self.n, 4), rdt)
        x[:, :3] = np.asarray(raw["x"], rdt)[o]
        x[:, 3] = ve[:, 0]
        self.cur = 0
        self.X[0] = cp.asarray(x)
        self.V[0] = cp.asarray(np.ascontiguousarray(ve[:, 1:]))
        v4 = np.zeros((self.n, 4), rdt)
        v4[:, :3] = vh
        self.VH = cp.asarray(v4)
        if self.f.rotation:
            wh = np.asarray(raw["w_half"], rdt)[o]
            we = np.asarray(raw["cuda_w_est"], rdt)[o] if "cuda_w_est" in raw else \
                (wh + half * np.asarray(raw["alpha_prev"], rdt)[o] if self.f.extrapolate_velocity else wh)
            w4 = np.zeros((self.n, 4), rdt)
            w4[:, :3] = we
            self.W[0] = cp.asarray(w4)
            w4[:, :3] = wh
            self.WH = cp.asarray(w4)
        if self.f.polydisperse:
            self.rad = cp.asarray(np.asarray(raw["radius"], rdt)[o])
            self.mass = cp.asarray(np.asarray(raw["mass"], rdt)[o])
        if self.mat is not None:
            self.mat = cp.asarray(np.asarray(raw["material"], np.int32)[o])
        self.ids = cp.asarray(ids.astype(self.idt))
        hid, hpart = np.asarray(raw.get("history_id", [])), np.asarray(raw.get("history_partner", []))
        hxi = np.asarray(raw.get("history_xi", np.zeros((0, 3))))
        self._stepped = "cur" if len(hid) > 0 else False
        if self.f.friction:
            cnt = np.zeros(self.n, np.int64)
            part = np.zeros((self.slots, self.n), self.idt)
            xi = np.zeros((3, self.slots, self.n), self.cdt)
            idx = np.searchsorted(ids, hid)
            for a, p, v in zip(idx, hpart, hxi):
                if cnt[a] >= self.slots:
                    raise CapacityError(f"particle id {ids[a]} has more than {self.slots} contacts in the restart")
                part[cnt[a], a] = p
                xi[:, cnt[a], a] = v
                cnt[a] += 1
            self.hcount = cp.asarray(cnt.astype(np.uint8))
            self.hpart = cp.asarray(part)
            self.hxi = cp.asarray(xi)
        self.err.fill(0)
        self._resort()
