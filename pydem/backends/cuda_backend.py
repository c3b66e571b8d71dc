"""CUDA backend: the physics of numpy_backend.py in hand-written kernels (kernels/*.cu via CuPy).

Device layout (sorted by the Hilbert key of each particle's cell; N particles, S list slots):
  X[2]  (N, 4) real   x, y, z, v_est.x at t         ping-pong: the step reads X[cur], writes X[nxt]
  V[2]  (N, 2) real   v_est.y, v_est.z               ping-pong
  VH    (N, 4) real   v_half (t - dt/2), w = path length since the last list build; the step writes the
                      next one into VHN and the two swap (a partner's is read on a contact's first and
                      ended steps, so none may be written in place)
  AP    (3, N) real   a(t - dt) (velocity estimate extrapolated2 only: v_est = v_half + dt a - dt/2 a_prev)
  W[2], WH, ALP       the same for angular velocity (rotation only)
  rad, mass (N,) real (polydisperse only); mat (N,) int32 and tab (P, M, M) (law parameters; several materials only)
  ids (N,) int32 (int64 when ids need it); cells (NCX*NCY*NCZ, 2) int32 (first, end) per cell
  hcount (N,) uint8, hidx (S, N) uint32, hxi (3, S, N) creal (friction only): the neighbour list
One kernel launch per step (step.cu): gather forces over the particle's neighbour list (no atomics on
forces, so runs are bit-reproducible), walls, gravity, leapfrog. The list (history.cuh) holds every
partner within r_i + r_j + skin (and walls within r + skin when friction keeps their history), built at
each re-sort by nlist.cu, which carries xi by partner from the old rows; S is sized from the build's
count (grown, with a recompile, when a later build needs more; fixed when given).
The estimate of v(t) for the next step is stored in X.w/V (v_est), so neighbours read it directly.
Re-sort (cells.cu, permute.cu, nlist.cu): when the largest path length since the last build exceeds
0.4 skin; the host reads that maximum every few steps, the interval chosen from its growth rate, and
the kernels flag (ERR_STALE) any particle whose path exceeds skin/2 (where the list could miss a
contact), so a late check can never go unnoticed. The sort scratch reuses the dead ping-pong buffers.
Precision: float32 (all float), float64 (all double), mixed (state in double, contact math in
float32 on double differences, as the NumPy reference's "mixed"; docs/gpu.md).
"""
from __future__ import annotations

import math
import os

import numpy as np

from ..errors import CapacityError, InstabilityError
from ..model import Model
from ..neighbors import CellGrid
from . import kernel_loader as kl
from .cuda_state import CudaStateIO, _dense

_REASONS = [(1, "non-finite position or velocity"), (2, "left the domain on axis x"),
            (4, "left the domain on axis y"), (8, "left the domain on axis z"),
            (16, None), (32, None), (64, None)]
BLOCK = 128


def state_buffers(pos, vel, w, rdt) -> dict:
    """Host copies of the step kernels' state buffers at the start (layout in kernels/step.cu): X (N, 4)
    = position and v.x, V (N, 2) = v.y, v.z, VH (N, 4) = v_half (v at the start) and path 0, and with
    spins W (N, 4) = omega and 0, which also starts WH."""
    n = len(pos)
    x = np.empty((n, 4), rdt)
    x[:, :3], x[:, 3] = pos, vel[:, 0]
    vh = np.zeros((n, 4), rdt)
    vh[:, :3] = vel
    out = dict(X=x, V=np.ascontiguousarray(vel[:, 1:], dtype=rdt), VH=vh)
    if w is not None:
        w4 = np.zeros((n, 4), rdt)
        w4[:, :3] = w
        out["W"] = w4
    return out


def contact_table(model, materials: int, cdt):
    """The (P, M, M) table of the law's parameters (its declaration's order, pydem.laws) that step.cu reads
    for M > 1 materials, or None for one material (the law is then compiled in)."""
    if materials <= 1:
        return None
    return model.law.device_table(model.law_table(), materials, cdt)


def history_capacity(radius: np.ndarray, walls: int) -> int:
    """First guess of list slots per particle (the first build's count then sets the capacity)."""
    if len(radius) == 0:
        return 12
    q = float(radius.max() / radius.min())
    if q == 1.0:
        return 12
    return int(min(255, math.ceil(12 * ((1 + q) / 2) ** 2) + min(walls, 3)))


def sort_key_shift(bits: int, n: int) -> int:
    """Where cell_keys puts the Hilbert key (3 `bits` bits) above the index in one uint64, so that one
    sort of the packed words orders by (key, index): 32 while the key fits the high word, else as high
    as the index leaves room for; 0 when both do not fit 64 bits (then the key alone, argsorted)."""
    key_bits = 3 * int(bits)
    if key_bits <= 32:
        return 32
    shift = 64 - key_bits
    return shift if n <= (1 << shift) else 0


def fixed_capacity(slots):
    """A capacity the caller fixed (argument or PYDEM_HISTORY_SLOTS): overflow is then an error."""
    env = os.environ.get("PYDEM_HISTORY_SLOTS")
    return slots or (int(env) if env else None)


class _Module:
    """A compiled module whose functions skip a launch over no blocks. CUDA refuses an empty grid
    (CUDA_ERROR_INVALID_VALUE), and a subdomain that owns no particles, and has no ghosts, launches over
    no rows: there every kernel is a no-op."""

    def __init__(self, module):
        self.module = module

    def get_function(self, name):
        fn = self.module.get_function(name)

        def launch(grid, block, args, **kw):
            if min(grid) > 0:
                fn(grid, block, args, **kw)
        return launch


class CudaBackend(CudaStateIO):
    name = "cuda"
    slots_floor = 0          # the first list's least capacity (a subdomain keeps its capacity when rebuilt)
    _kept_slots = 0          # the capacity of a frictionless list let go for a re-sort (rebuilt at it)

    def __init__(self, model: Model, arrays: dict, features=None, slots: int | None = None, sort: bool = True):
        """sort=False leaves the rows unsorted and unlisted: for a caller that calls load_raw_state next
        (which sorts and builds the list), so that the state is not sorted twice."""
        import cupy as cp
        self.cp = cp
        self.model = model
        f = self.f = features or model.features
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
        if n and not f.polydisperse and (np.any(rad != rad[0]) or np.any(mass != mass[0])):
            raise ValueError("a monodisperse build needs one radius and one mass")
        self.id64 = bool(n and (ids.min() < -(2 ** 31) + 64 or ids.max() >= 2 ** 31 - 1))
        self.idt = np.int64 if self.id64 else np.int32
        self.fixed_slots = fixed_capacity(slots)
        self.slots = self.fixed_slots or history_capacity(rad, f.walls)
        if self.slots > 255:
            raise CapacityError(f"{self.slots} list slots: at most 255")
        self.grid = CellGrid.build(model.lo, model.hi, model.periodic, model.cutoff)
        self.ncells = int(np.prod(self.grid.ncell))
        # the monodisperse build's constants (a subdomain that holds no rows: the scene's, which a
        # monodisperse pack that arrives later leaves out)
        self._r0, self._m0 = (float(rad[0]), float(mass[0])) if n else \
            (float(self.rdt(model.r_max)), float(self.rdt(model.mass0)))
        self._compile()
        self._check_memory()
        try:
            self._allocate(pos, vel, host("angular_velocity", self.rdt), rad, mass, host("material", np.int32), ids)
        except cp.cuda.memory.OutOfMemoryError as e:
            raise CapacityError(self._oom_message()) from e
        self.n_rebuilds = 0
        self.phase_events = None                  # a list to time the re-sort's phases into (pydem bench)
        self.step = 0
        self._stepped = False
        if sort:
            self._resort()

    def _compile(self):
        """Kernels for the current list capacity (memoised per flag set by the loader)."""
        self.flags = kl.defines(self.model, self._r0, self._m0, self.slots, self.id64, self.f)
        built = self.flags + list(kl.tuning_defines())     # the scene's flags + the launch knobs
        self.built_flags = built
        step_mod = _Module(kl.module("step.cu", built))
        cells_mod = _Module(kl.module("cells.cu", built))
        perm_mod = _Module(kl.module("permute.cu", built))
        self.k_step = {m: step_mod.get_function(k) for m, k in enumerate(("dem_step", "dem_prime", "dem_contacts"))}
        self.step_block = kl.define_value(built, "STEP_BLOCK", BLOCK)
        self.k_build = _Module(kl.module("nlist.cu", built)).get_function("build_list")
        self.k_keys = cells_mod.get_function("cell_keys")
        self.k_ranges = cells_mod.get_function("cell_ranges")
        self.k_gather = {s: perm_mod.get_function(f"gather_{s}") for s in (1, 4, 8, 16, 32)}
        self.k_gather_rows = {s: perm_mod.get_function(f"gather_rows_{s}") for s in (4, 8)}
        self.k_id_order = perm_mod.get_function("id_order")
        self.k_energy = _Module(kl.module("reduce.cu", built)).get_function("kinetic_energy")

    # ---- memory ---------------------------------------------------------------------------------
    def bytes_per_particle(self, slots: int | None = None) -> int:
        """Bytes of device state per particle (without cell ranges and sort scratch), with this list
        capacity or `slots`."""
        r, c, i = np.dtype(self.rdt).itemsize, np.dtype(self.cdt).itemsize, np.dtype(self.idt).itemsize
        f = self.f
        lin = 3 * r if f.extrapolate_linear else 0
        b = 4 * r * 2 + 2 * r * 2 + 4 * r * 2 + i + lin          # X, V, VH: ping-pong pairs
        if f.rotation:
            b += 4 * r * 3 + lin
        if f.polydisperse:
            b += 2 * r
        if f.materials > 1:
            b += 4
        b += 1 + (slots or self.slots) * (4 + (3 * c if f.friction else 0))
        return b

    def _sort_scratch_bytes(self, slots: int | None = None) -> int:
        """A re-sort's own allocations a particle beyond the state: the permutation and the sort's
        temporary (12 B); the argsort of a key too wide to share 64 bits with the index also holds a copy
        of the keys and an int64 order (36 B). A frictionless build lets its list go for the sort (it is
        rebuilt whole), so these take the list's memory first (with this capacity or `slots`)."""
        own = 12 if sort_key_shift(self.grid.bits, self.n) else 36
        return own if self.f.friction else max(0, own - 4 * (slots or self.slots))

    def _cells_fit_spare(self) -> bool:
        """Whether the cell ranges (8 B a cell) fit the dead X buffer a re-sort builds the list beside."""
        return 8 * self.ncells <= self.n * 4 * np.dtype(self.rdt).itemsize

    def cell_table_bytes(self) -> int:
        """The cell ranges' own memory: none where they fit the dead X buffer, else 8 B a cell (allocated
        for each re-sort's list build)."""
        return 0 if self._cells_fit_spare() else 8 * self.ncells

    def _free_bytes(self) -> int:
        """Free GPU memory, counting what CuPy's pool holds unused."""
        cp = self.cp
        free, _ = cp.cuda.runtime.memGetInfo()
        return free + cp.get_default_memory_pool().free_bytes()

    def _oom_message(self, slots: int | None = None):
        """How many particles fit, with this list capacity or `slots`."""
        free = self._free_bytes()
        per = self.bytes_per_particle(slots) + self._sort_scratch_bytes(slots)
        table = self.cell_table_bytes()          # the cell ranges: fixed by the domain, not by N
        fits = max(0, int((free / 1.05 - table) / per))
        return (f"N = {self.n} particles with {slots or self.slots} list slots need about {(per * self.n + table) / 1e9:.2f} GB "
                f"of GPU memory ({per:.0f} B per particle with this scene's features, plus {table / 1e9:.2f} GB of "
                f"cell ranges); {free / 1e9:.2f} GB is free, which fits about {fits:,} particles")

    def _check_memory(self):
        per = self.bytes_per_particle() + self._sort_scratch_bytes()
        need = per * self.n + self.cell_table_bytes()
        if need * 1.05 > self._free_bytes():
            raise CapacityError(self._oom_message())

    def _allocate(self, pos, vel, w, rad, mass, mat, ids):
        cp, n, f, rdt = self.cp, self.n, self.f, self.rdt
        h = state_buffers(pos, vel, w if f.rotation else None, rdt)
        self.X = [cp.asarray(h["X"]), cp.empty((n, 4), rdt)]
        self.V = [cp.asarray(h["V"]), cp.empty((n, 2), rdt)]
        self.VH = cp.asarray(h["VH"])
        self.cur = 0
        if f.rotation:
            self.W = [cp.asarray(h["W"]), cp.empty((n, 4), rdt)]
            self.WH = cp.asarray(h["W"])
        else:
            self.W, self.WH = [None, None], None
        del h
        lin = f.extrapolate_linear
        self.AP = cp.zeros((3, n), rdt) if lin else None
        self.ALP = cp.zeros((3, n), rdt) if (lin and f.rotation) else None
        self.rad = cp.asarray(rad) if f.polydisperse else None
        self.mass = cp.asarray(mass) if f.polydisperse else None
        self.mat = cp.asarray(mat) if f.materials > 1 else None
        tab = contact_table(self.model, f.materials, self.cdt)
        self.tab = None if tab is None else cp.asarray(tab)
        self.ids = cp.asarray(ids.astype(self.idt))
        self.host_ids = ids
        self.dense_ids = _dense(ids)
        self._copies_in_flight = []               # (event, staging arrays) of snapshots being copied out
        self.hcount = cp.zeros(n, np.uint8)
        self.hidx = None                          # allocated at the first build, sized by its count
        self.hxi = None
        self.need = cp.zeros(1, np.uint32)
        # the error record (32 words) and the path maximum (the low half of word 32) share one buffer, so
        # that one copy reads both at a check (each read waits for the device)
        self._flags = cp.zeros(33, np.uint64)
        self.err = self._flags[:32]
        self.maxpath = self._flags[32:].view(np.uint32)[:1]
        self._null = cp.zeros(8, np.uint64)        # stands for buffers a build does not use

    # ---- re-sort --------------------------------------------------------------------------------
    def _grid(self):
        return ((self.n + BLOCK - 1) // BLOCK,), (BLOCK,)

    def _gather_into(self, a, perm, out):
        per = a.itemsize * int(np.prod(a.shape[1:]))       # bytes a row
        self.k_gather[per](*self._grid(), (a, perm, out, np.int32(self.n)))
        return out

    def _gather_row(self, a, perm, scratch):
        """a[:] = a[perm] through a byte scratch (no allocation)."""
        tmp = scratch[:a.nbytes].view(a.dtype)
        self._gather_into(a, perm, tmp)
        a[...] = tmp

    def _gather_table(self, table, perm, scratch):
        """Every row of a [..., n] table (the list entries, the history) through the permutation, as
        many rows a launch as the byte scratch holds."""
        n = self.n
        assert table.flags.c_contiguous, "a list table must be C-contiguous (its rows are gathered in place)"
        rows = table.reshape(-1, n)
        fit = max(1, scratch.nbytes // max(1, n * rows.itemsize))
        for q in range(0, rows.shape[0], fit):
            m = min(fit, rows.shape[0] - q)
            tmp = scratch[:m * n * rows.itemsize].view(rows.dtype).reshape(m, n)
            self.k_gather_rows[rows.itemsize](*self._grid(), (rows[q:q + m], perm, tmp, np.int32(n), np.int32(m)))
            rows[q:q + m] = tmp

    def _mark(self, phase):
        """An event at the end of a re-sort phase, when a caller collects them (the bench's breakdown)."""
        if self.phase_events is not None:
            ev = self.cp.cuda.Event()
            ev.record()
            self.phase_events.append((phase, ev))

    def _resort(self):
        """_sort_and_list, with out of memory (the sort's temporary, a grown list) as a clear error."""
        try:
            self._sort_and_list()
        except BaseException as e:
            self._list_back()
            if isinstance(e, self.cp.cuda.memory.OutOfMemoryError):
                raise CapacityError(f"re-sort at step {self.step}: {self._oom_message()}") from e
            raise

    def _list_back(self):
        """After a failed re-sort: a frictionless list let go for the sort gets its memory back (as far as
        it fits), empty, and the path is set past the limit, so that the next step re-sorts first instead
        of stepping with no list."""
        if self.hidx is not None or not self._kept_slots:
            return
        try:
            self.hidx = self.cp.zeros((self._kept_slots, self.n), np.uint32)
        except self.cp.cuda.memory.OutOfMemoryError:
            return                               # (the error raised says how many particles fit)
        self.hcount.fill(0)
        self.maxpath[...] = np.float32(np.inf).view(np.uint32)

    def _sort_and_list(self):
        """Wrap periodic axes, sort by (Hilbert key of cell, index), carry every row, rebuild ranges and
        the neighbour list. Scratch: the sort keys live in the dead X[nxt] buffer, the (N, 4) arrays
        rotate through the dead ping-pong buffers, 1-D rows gather through a dead buffer; only the
        permutation (4 B) and the sort's own temporary are allocated."""
        cp, n, f = self.cp, self.n, self.f
        c, nx = self.cur, 1 - self.cur
        self._mark("start")
        if n == 0:                     # (a subdomain that holds no rows: nothing to carry, an empty list)
            return self._listed(None, self._null)
        # cell ranges that do not fit the dead X buffer get their own buffer before the list goes, so
        # that the list comes back into the memory it left (a pool would not fit it beside the ranges)
        cells = None if self._cells_fit_spare() else cp.empty((self.ncells, 2), np.int32)
        if not f.friction and self.hidx is not None:
            # a frictionless list carries nothing through a re-sort (it is rebuilt whole): let it go, so
            # that its memory holds the sort's temporary and the permutation instead of the peak growing
            self._kept_slots, self.hidx = self.slots, None
        packed = self.X[nx].view(np.uint8).ravel()[:8 * n].view(np.uint64)
        shift = sort_key_shift(self.grid.bits, n)
        self.k_keys(*self._grid(), (self.X[c], packed, np.int32(n), np.int32(shift)))
        self._mark("cell keys")
        perm = cp.empty(n, np.int32)
        if shift:
            packed.sort()
            if shift < 32:                                       # the key's low bits share the low word
                packed &= np.uint64((1 << shift) - 1)
            perm[...] = packed.view(np.uint32)[0::2]             # low word: the old index
        else:                                                    # the key alone: a stable argsort
            perm[...] = cp.argsort(packed)
        self._mark("sort")
        del packed
        spare = [self.X[nx]] + ([self.W[nx]] if f.rotation else [])

        def rot(a, order):
            dst = spare.pop()
            self._gather_into(a, order, dst)
            spare.append(a)
            return dst
        self.X[c] = rot(self.X[c], perm)
        self.VH = rot(self.VH, perm)
        if f.rotation:
            self.W[c] = rot(self.W[c], perm)
            self.WH = rot(self.WH, perm)
        self.X[nx] = spare.pop()
        if f.rotation:
            self.W[nx] = spare.pop()
        self._gather_into(self.V[c], perm, self.V[nx])
        self.V[c], self.V[nx] = self.V[nx], self.V[c]
        scratch = self.X[nx].view(np.uint8).ravel()               # dead until the next step writes it
        for name in ("rad", "mass", "mat", "ids"):
            a = getattr(self, name)
            if a is not None:
                self._gather_row(a, perm, scratch)
        for a in (self.AP, self.ALP):
            if a is not None:
                self._gather_table(a, perm, scratch)
        if f.friction and self.hidx is not None:
            self._gather_row(self.hcount, perm, scratch)
            self._gather_table(self.hidx, perm, scratch)
            self._gather_table(self.hxi, perm, scratch)
        self._mark("carry rows")
        if not f.friction:
            perm = None                # (the frictionless list build reads no old rows: free it first)
        self._listed(perm, cells)

    def _listed(self, perm, cells=None):
        """The re-sort's end: cell ranges and the list for the rows in their new order. The ranges are
        read only here, so they live in the dead X[nxt] buffer where they fit (`cells` None; the next
        step writes that buffer), else in the re-sort's own buffer `cells`."""
        if cells is None:
            spare = self.X[1 - self.cur].view(np.uint8).ravel()
            cells = spare[:8 * self.ncells].view(np.int32).reshape(self.ncells, 2)
        cells.fill(0)
        self.k_ranges(*self._grid(), (self.X[self.cur], cells, np.int32(self.n)))
        self._mark("cell ranges")
        self._build(perm, cells)
        del cells
        self._mark("list build")
        self.VH[:, 3] = 0
        self.maxpath.fill(0)
        self.n_rebuilds += 1
        self._path_prev, self._since_check = 0.0, 0

    def _build_args(self, perm, cells, mode):
        return (self.X[self.cur], self.VH, self.rad, cells, perm, self.hcount, self.hidx, self.hxi, self.need,
                self.err, np.int32(self.n), np.int32(mode))

    def _build(self, perm, cells):
        """Count the list, size it (first build) or grow it (later builds; an error when fixed), write it."""
        self.need.fill(0)
        self.k_build(*self._grid(), tuple(self._null if a is None else a for a in self._build_args(perm, cells, 0)))
        need = int(self.need.get()[0])
        if self.hidx is None:
            if self.fixed_slots and need > self.fixed_slots:
                raise CapacityError(self._overflow_message(need))
            # the list is written only here, at a re-sort, after this count: it can hold exactly what the
            # build needs (a later build that needs more grows it by the rule below)
            cap = self.fixed_slots or max(1, need)
            # a list rebuilt (a subdomain's, a frictionless one let go for the sort) keeps its capacity;
            # so does one over no rows (its build needs nothing: no kernels for a capacity no row uses)
            keep = self.slots_floor or self._kept_slots or (self.slots if self.n == 0 else 0)
            if keep and not self.fixed_slots:
                cap = keep if need <= keep else max(need + 2, int(math.ceil(keep * 1.25)))
            self._resize(cap, need)
        elif need > self.slots:
            if self.fixed_slots:
                raise CapacityError(self._overflow_message(need))
            self._resize(max(need + 2, int(math.ceil(self.slots * 1.25))), need)
        self.k_build(*self._grid(), tuple(self._null if a is None else a for a in self._build_args(perm, cells, 1)))

    def _overflow_message(self, need):
        return (f"neighbour list overflow: a particle has {need} partners within the contact distance plus "
                f"skin, more than the {self.fixed_slots} slots given; set PYDEM_HISTORY_SLOTS to a larger capacity")

    def _resize(self, cap, need: int | None = None):
        """(Re)allocate the list with `cap` slots (at most 255; `need`: the slots a particle needs now),
        keeping the rows already there; recompile for it. Out of memory (the old and the new list are
        held together while the rows are copied) stops with how many particles fit."""
        cp, n = self.cp, self.n
        if (need or cap) > 255:
            raise CapacityError(f"neighbour list needs {need or cap} slots per particle: at most 255")
        cap = min(cap, 255)
        old_idx, old_xi, old = self.hidx, self.hxi, self.slots if self.hidx is not None else 0
        try:
            self.hidx = cp.zeros((cap, n), np.uint32)
            if old_idx is not None:
                self.hidx[:old] = old_idx
            if self.f.friction:
                self.hxi = cp.zeros((3, cap, n), self.cdt)
                if old_xi is not None:
                    self.hxi[:, :old] = old_xi
        except cp.cuda.memory.OutOfMemoryError as e:
            self.hidx, self.hxi = old_idx, old_xi
            raise CapacityError(f"growing the neighbour list from {old} to {cap} slots a particle: "
                                f"{self._oom_message(cap)}") from e
        del old_idx, old_xi
        if cap != self.slots:
            self.slots = cap
            self._compile()

    # ---- the step kernel ------------------------------------------------------------------------
    def _launch(self, mode: int, step: int, xbuf=None, lpart=None, lcount=None, first: int = 0,
                rows: int | None = None):
        """One step-kernel launch; the listing (mode 2) covers particles first .. first + rows - 1, its
        lpart/lcount buffers `rows` wide."""
        c, nx = self.cur, 1 - self.cur
        X = self.X[c] if xbuf is None else xbuf
        rows = self.n if rows is None else rows
        vhn = getattr(self, "VHN", None)
        if mode != 2 and (vhn is None or vhn.shape != self.VH.shape or vhn.dtype != self.VH.dtype):
            vhn = self.VHN = self.cp.empty_like(self.VH)
        args = (X, self.V[c], self.X[nx], self.V[nx], self.VH, self.VH if mode == 2 else vhn,
                self.W[c], self.W[nx], self.WH, self.AP, self.ALP, self.rad, self.mass, self.mat, self.tab,
                self.ids, self.hcount, self.hidx, self.hxi, self.maxpath, self.err,
                lpart, lcount, np.int32(self.n), np.int64(step), np.int32(first), np.int32(rows))
        b = self.step_block
        threads = rows if mode == 2 else self.n                          # one thread per particle
        self.k_step[mode](((threads + b - 1) // b,), (b,), tuple(self._null if a is None else a for a in args))
        if mode != 2:                                                    # (the listing writes no v_half)
            self.VH, self.VHN = vhn, self.VH

    def _swap(self):
        self.cur = 1 - self.cur

    def prime(self):
        """v(0) -> v(-dt/2) with a(0), as the NumPy reference (no history written). A fresh start: no
        contact touched at a previous step (a frictionless list build set the touching bits from x - v0 dt)."""
        if not self.f.friction and self.hidx is not None:
            self.hidx &= np.uint32(0x7FFFFFFF)
        self._launch(1, self.step)
        self._swap()
        self._stepped = False
        self._raise_errors()

    def synchronize(self):
        """Wait for the device (timings)."""
        self.cp.cuda.Device().synchronize()

    def _read_flags(self):
        """(the error record on the host, the path maximum since the last build): one device read."""
        h = self._flags.get()
        return h[:32], float(h[32:].view(np.uint32)[:1].view(np.float32)[0])

    def _path_max(self) -> float:
        """The path maximum; errors the kernels recorded by now are raised first (the same read)."""
        e, p = self._read_flags()
        self._raise_errors(e)
        return p

    def advance(self, nsteps: int, step0: int):
        self._release_finished_copies()
        half_skin = 0.4 * self.model.skin      # re-sort trigger; the list holds up to skin/2 (ERR_STALE)
        s = 0
        interval = 1
        while s < nsteps:
            p = self._path_max()
            # re-sort at 0.4 skin, or sooner when the next check could already find the path past the list's
            # limit (skin/2): fast particles move a good part of the skin in one step
            step_rate = (p - self._path_prev) / self._since_check if self._since_check else 0.0
            if p > half_skin or p + 2.0 * max(step_rate, 0.0) * max(interval, 1) > 0.5 * self.model.skin:
                # (_path_max raised what was recorded: its row indices are in the order before this re-sort)
                self._resort()
                p = 0.0
                interval = 1
            else:
                k = self._since_check
                rate = (p - self._path_prev) / k if k else 0.0
                # the path may speed up (collisions, gravity): a 4x margin on its recent rate, and never
                # more than 16 steps unchecked (8 when nothing moved, which says little about the next steps)
                if k and rate > 0:
                    interval = int(max(1, min(16, (half_skin - p) / (4.0 * rate))))
                elif k:
                    interval = 8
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

    def _raise_errors(self, e=None):
        """Raise what the kernels recorded (`e`: the record, already read by _read_flags)."""
        e = self.err.get() if e is None else e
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
            raise CapacityError(f"contact list overflow at step {step}: particle ids {ids} have more than "
                                f"{self.slots} partners; set PYDEM_HISTORY_SLOTS to a larger capacity")
        if flag == 64:
            raise InstabilityError(step, ids, f"moved more than half the skin ({self.model.skin:.3g} m) between "
                                   "neighbour checks (contacts could be missed)")
        if flag == 16:
            raise InstabilityError(step, ids, f"overlap beyond {self.model.max_overlap} of the smaller radius")
        reason = dict((a, b) for a, b in _REASONS if b)[flag]
        raise InstabilityError(step, ids, reason)
