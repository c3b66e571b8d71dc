"""The CUDA backend's state going out and coming back (CudaBackend inherits it): state() and snapshots
that do not stall stepping (device-to-host copies on a stream of their own), contacts and history
rows, and the checkpoint's raw state and GPU rows for a restart that continues bit for bit."""
from __future__ import annotations

import numpy as np

from ..array_module import array_module, stable_argsort
from ..deferred import Deferred
from ..errors import CapacityError
from .cuda_codes import MODE_CONTACTS, SLOT_MASK, SLOT_TOUCH, is_wall_code, wall_code, wall_of_code


def _dense(ids) -> bool:
    """Ids 0 .. N-1 in some order: the id order is then a scatter (no sort, no host sync). NumPy or CuPy."""
    xp = array_module(ids)
    ids = xp.asarray(ids)
    return bool(ids.size == 0 or (int(ids.min()) == 0 and int(ids.max()) == ids.size - 1
                                  and int(xp.bincount(ids.astype(np.int64), minlength=ids.size).max()) == 1))


class CudaStateIO:
    """State read-back and checkpoint/restore of CudaBackend (the device arrays are CudaBackend's)."""

    _copy_stream = None      # the snapshots' device-to-host copy stream (made at the first snapshot)
    _copies_in_flight = ()   # (event, staging arrays) of snapshots being copied out (CudaBackend's list)

    # ---- reading the state back -----------------------------------------------------------------
    def _host_order(self):
        ids = self.ids.get().astype(np.int64)
        return ids, np.argsort(ids, kind="stable")

    def state(self) -> dict:
        return self._all_rows_state()

    def _all_rows_state(self) -> dict:
        """state() of every particle this backend holds (a subdomain's state() keeps its owned ones)."""
        return self._state_from(self._state_copy())

    def state_deferred(self):
        """A snapshot that does not stall stepping. On the compute stream, in order with the steps:
        the id order (a scatter kernel for ids 0 .. N-1; else cupy.argsort, which waits for the device)
        and gathers of the state into staging arrays (the host then has no sorting to do). On a copy
        stream of its own: device-to-host copies of those into pinned memory, overlapping the steps
        that follow. Returns a function that waits for the copies and finishes the state (the snapshot
        writer's thread calls it; its `wait` only waits). The staging arrays go back to the pool as
        soon as their copies are done (checked at each advance and snapshot), not when the writer gets
        to them. Without room for the staging arrays it falls back to plain copies made now. (A Deferred.)"""
        cp = self.cp
        import cupyx
        self._release_finished_copies()
        staged = self._stage_in_id_order()
        if staged is None:                       # no room even with earlier snapshots' staging freed
            copy = self._state_copy()
            return Deferred(lambda: self._state_from(copy))
        ready = cp.cuda.Event(disable_timing=True)
        ready.record()
        if self._copy_stream is None:
            self._copy_stream = cp.cuda.Stream(non_blocking=True)
        stream = self._copy_stream
        stream.wait_event(ready)
        host = {k: cupyx.empty_pinned(a.shape, a.dtype) for k, a in staged.items()}
        for k, a in staged.items():
            cp.asnumpy(a, stream=stream, out=host[k], blocking=False)
        copied = stream.record()
        self._copies_in_flight.append((copied, staged))
        device = cp.cuda.Device().id

        def wait():
            with cp.cuda.Device(device):
                copied.synchronize()

        def finish():
            wait()
            return self._state_from(host)
        return Deferred(finish, wait)

    def _stage_in_id_order(self):
        """Copies of the state arrays in id order, on the compute stream (None without room for them,
        after waiting for earlier snapshots' copies and freeing their staging arrays). Only the
        project's own kernels run here: CuPy's indexing kernels would be compiled at the first
        snapshot of every run on a machine whose kernel cache is empty."""
        cp = self.cp
        for _ in range(2):                      # a second try after freeing earlier staging
            try:
                if self.dense_ids:
                    order = cp.empty(self.n, np.int32)
                    self.k_id_order(*self._grid(), (self.ids, order, np.int32(self.n)))
                else:
                    order = cp.argsort(self.ids).astype(np.int32)
                staged = {}
                for k, a in self._state_arrays().items():
                    out = cp.empty_like(a)
                    for src, dst in (zip(a, out) if k in ("AP", "ALP") else [(a, out)]):   # AP, ALP: (3, N) rows
                        self._gather_into(src, order, dst)
                    staged[k] = out
                return staged
            except cp.cuda.memory.OutOfMemoryError:
                order = staged = out = src = dst = None      # nothing of this try stays allocated
                for ev, _ in self._copies_in_flight:
                    ev.synchronize()
                self._release_finished_copies()
        return None

    def _release_finished_copies(self):
        """Drop the staging arrays of snapshots whose device-to-host copies are done."""
        pending = self._copies_in_flight
        if pending:
            self._copies_in_flight = [(ev, st) for ev, st in pending if not ev.done]

    def _state_arrays(self) -> dict:
        """The device arrays state() reads, in the device's (sorted) order."""
        c = dict(ids=self.ids, X=self.X[self.cur])
        if self.AP is not None:
            c["VH"], c["AP"] = self.VH, self.AP
        else:
            c["V"] = self.V[self.cur]
        if self.f.polydisperse:
            c["rad"], c["mass"] = self.rad, self.mass
        if self.mat is not None:
            c["mat"] = self.mat
        if self.f.rotation:
            if self.ALP is not None:
                c["WH"], c["ALP"] = self.WH, self.ALP
            else:
                c["W"] = self.W[self.cur]
        return c

    def _state_copy(self) -> dict:
        """Device -> host copies of what state() reports (synchronous)."""
        return {k: a.get() for k, a in self._state_arrays().items()}

    def _state_from(self, c: dict) -> dict:
        """state() from host copies (NumPy only: safe on another thread, even after a CUDA subdomain's
        rows changed: the sizes and constants come from the copies, not from the backend now)."""
        ids = c["ids"].astype(np.int64)
        n = len(ids)
        # already in id order (state_deferred sorts on the device): no host sort, no gathers
        o = slice(None) if bool(np.all(ids[1:] > ids[:-1])) else np.argsort(ids, kind="stable")
        X = c["X"]
        if "AP" in c:                    # as the reference: v(t - dt/2) + dt/2 a(t - dt)
            half = self.rdt(0.5 * self.model.dt)
            vel = c["VH"][:, :3] + half * c["AP"].T
        else:
            V = c["V"]
            vel = np.stack([X[:, 3], V[:, 0], V[:, 1]], 1)
        out = dict(id=ids[o], position=X[o, :3].astype(np.float64), velocity=vel[o].astype(np.float64))
        if "rad" in c:
            out["radius"] = c["rad"][o].astype(np.float64)
            out["mass"] = c["mass"][o].astype(np.float64)
        else:
            out["radius"] = np.full(n, float(self.rdt(self._mono("r"))))
            out["mass"] = np.full(n, float(self.rdt(self._mono("m"))))
        out["material"] = np.array(c["mat"][o]) if "mat" in c else np.zeros(n, np.int32)
        if "WH" in c:
            half = self.rdt(0.5 * self.model.dt)
            out["angular_velocity"] = (c["WH"][:, :3] + half * c["ALP"].T)[o].astype(np.float64)
        elif "W" in c:
            out["angular_velocity"] = c["W"][:, :3][o].astype(np.float64)
        else:
            out["angular_velocity"] = np.zeros_like(out["position"])
        return out

    # the rows kinetic_energy leaves out (a subdomain's ghosts: a uint8 device array), None for none
    _energy_skip = None

    def kinetic_energy(self) -> tuple[float, float]:
        """(translational, rotational) kinetic energy of v(t) and w(t) as state() reports them, summed on
        the device (reduce.cu: a fixed order, the same run to run) without copying the state out."""
        cp, n = self.cp, self.n
        if n == 0:
            return 0.0, 0.0
        block = 256                              # reduce.cu's REDUCE_BLOCK
        grid = (n + block - 1) // block
        out = cp.empty(2 * grid, np.float64)
        skip = self._energy_skip
        c = self.cur
        args = (self.X[c], self.V[c], self.VH, self.AP, self.W[c], self.WH, self.ALP, self.mass, self.rad,
                skip, np.int32(skip is not None), np.int32(n), out)
        self.k_energy((grid,), (block,), tuple(self._null if a is None else a for a in args))
        tr, rot = out.get().reshape(grid, 2).sum(axis=0)
        return float(tr), float(rot)

    def _mono(self, what):
        flag = {"r": "-DP_R=", "m": "-DP_M="}[what]
        return float(next(f for f in self.flags if f.startswith(flag))[len(flag):])

    def _rows(self, on_device: bool = False):
        """(id, partner, xi) of every live contact, each particle's own copy (device arrays `on_device`,
        for a redistribution to carry: none for a frictionless list, which is rebuilt whole)."""
        xp = self.cp if on_device else np
        here = (lambda a: a) if on_device else (lambda a: a.get())
        ids = here(self.ids).astype(np.int64)
        S = self.slots
        if not self._stepped or self.n == 0 or (on_device and not self.f.friction):
            return ids, xp.zeros(0, np.int64), xp.zeros(0, np.int64), xp.zeros((0, 3))
        if self.f.friction:
            cnt = here(self.hcount).astype(np.int64)
            ent = here(self.hidx)
            live = (xp.arange(S)[:, None] < cnt[None, :]) & ((ent & np.uint32(SLOT_TOUCH)) != 0)
            s_idx, p_idx = xp.nonzero(live)
            code = (ent[s_idx, p_idx] & np.uint32(SLOT_MASK)).astype(np.int64)
            wall = is_wall_code(code)
            rpart = xp.where(wall, -1 - wall_of_code(code), ids[xp.where(wall, 0, code)])
            rxi = here(self.hxi)[:, s_idx, p_idx].T.astype(np.float64)   # (xi, then the rolling torque)
            return ids, ids[p_idx], rpart, rxi
        L = S + self.f.walls
        xbuf = self.X[1 - self.cur] if self._stepped == "prev" else self.X[self.cur]
        rid, rpart = [], []
        for first, cnt, part in self._listed_chunks(xbuf, L):
            s_idx, p_idx = np.nonzero(np.arange(L)[:, None] < cnt[None, :])
            rid.append(ids[first + p_idx])
            rpart.append(part[s_idx, p_idx])
        rid, rpart = np.concatenate(rid), np.concatenate(rpart)
        return ids, rid, rpart, np.zeros((len(rid), 3))

    # the listing's chunks hold at least this many particles (fewer: the launches and copies dominate)
    _LIST_CHUNK_MIN = 1 << 16

    def _listed_chunks(self, xbuf, L: int):
        """(first particle, live counts, partner ids (L x chunk)) chunk by chunk of a frictionless build's
        listing: one (L x N) buffer when it fits, else chunks sized to the free memory, so a checkpoint
        of a full card still lists its contacts."""
        cp, n = self.cp, self.n
        per = L * np.dtype(self.idt).itemsize + 1
        least = min(n, self._LIST_CHUNK_MIN)
        free = self._free_bytes()
        rows = n if per * n <= 0.8 * free else max(int(0.5 * free / per), least)
        while True:
            try:
                lpart = cp.zeros((L, rows), self.idt)
                lcount = cp.zeros(rows, np.uint8)
                break
            except cp.cuda.memory.OutOfMemoryError as e:
                if rows > least:                 # (free memory in pieces: the smallest chunk may still fit)
                    rows = least
                    continue
                raise CapacityError(f"listing the contacts of {n} particles (a checkpoint, or a snapshot with "
                                    f"contacts) needs {per * rows / 1e9:.2f} GB more GPU memory than is free, "
                                    f"even {rows} particles at a time; run fewer particles a GPU, or more "
                                    "GPUs") from e
        for first in range(0, n, rows):
            k = min(rows, n - first)
            self._launch(MODE_CONTACTS, self.step, xbuf=xbuf, lpart=lpart, lcount=lcount, first=first, rows=k)
            self._raise_errors()
            yield first, lcount[:k].get().astype(np.int64), lpart.ravel()[:L * k].reshape(L, k).get().astype(np.int64)
        del lpart, lcount

    def history_rows(self, on_device: bool = False) -> dict:
        _, rid, rpart, rxi = self._rows(on_device)
        xp = array_module(rid)
        o = xp.lexsort(xp.stack([rpart, rid])) if len(rid) else xp.zeros(0, np.int64)
        out = dict(id=rid[o], partner=rpart[o], xi=rxi[o, :3])
        if self.hist_width > 3:
            out["roll"] = _roll_of(rxi)[o]
        return out

    def contacts(self) -> dict:
        st = self._all_rows_state()
        _, rid, rpart, rxi = self._rows()
        sid = st["id"]
        pos, r = st["position"], st["radius"]
        m = self.model
        pair = (rpart >= 0) & (rid < rpart)
        i, j, xi = rid[pair], rpart[pair], rxi[pair, :3]
        ii, jj = np.searchsorted(sid, i), np.searchsorted(sid, j)
        d = pos[jj] - pos[ii]
        L = m.hi - m.lo
        for ax in np.flatnonzero(m.periodic):
            d[:, ax] -= L[ax] * np.round(d[:, ax] / L[ax])
        ov = r[ii] + r[jj] - np.linalg.norm(d, axis=1)
        o = np.lexsort((j, i))
        wsel = rpart < 0
        wp, ww, wxi = rid[wsel], (-1 - rpart[wsel]).astype(np.int64), rxi[wsel, :3]
        wi = np.searchsorted(sid, wp)
        wov = np.zeros(len(wi))
        for w in np.unique(ww):
            sel = ww == w
            wov[sel] = m.walls.overlap(int(w), pos[wi[sel]], r[wi[sel]], self.step * m.dt)
        ow = np.lexsort((ww, wp))
        out = dict(i=i[o], j=j[o], overlap=ov[o], xi=xi[o], wall_particle=wp[ow], wall=ww[ow],
                   wall_overlap=wov[ow], wall_xi=wxi[ow])
        if self.hist_width > 3:                  # the elastic-plastic rolling spring torque (i's side)
            out.update(roll=_roll_of(rxi)[pair][o], wall_roll=_roll_of(rxi)[wsel][ow])
        return out

    # ---- checkpoint / restore -------------------------------------------------------------------
    def particle_count(self) -> int:
        return self.n

    def raw_state(self) -> dict:
        ids, o = self._host_order()
        X, V, VH = self.X[self.cur].get(), self.V[self.cur].get(), self.VH.get()
        ve = np.stack([X[:, 3], V[:, 0], V[:, 1]], 1)[o]
        vh = VH[o, :3]
        rdt = self.rdt
        dt, half = rdt(self.model.dt), rdt(0.5 * self.model.dt)
        st = self._all_rows_state()
        out = dict(id=ids[o], x=X[o, :3], v_half=vh, x_ref=X[o, :3],
                   radius=st["radius"].astype(rdt), mass=st["mass"].astype(rdt),
                   material=st["material"], cuda_v_est=ve)
        if self.AP is not None:
            # the kernel keeps a(t - dt) and v_est; a(t - 2dt) follows from v_est = v + dt a1 - dt/2 a2
            ap = self.AP.get().T[o]
            out.update(a_prev=ap, a_prev2=((vh + dt * ap - ve) / half).astype(rdt))
        else:
            out.update(a_prev=((ve - vh) / half).astype(rdt))
        if self.f.rotation:
            W, WH = self.W[self.cur].get()[o, :3], self.WH.get()[o, :3]
            out.update(w_half=WH, cuda_w_est=W)
            if self.ALP is not None:
                alp = self.ALP.get().T[o]
                out.update(alpha_prev=alp, alpha_prev2=((WH + dt * alp - W) / half).astype(rdt))
            else:
                out.update(alpha_prev=((W - WH) / half).astype(rdt))
        out.update({f"history_{k}": v for k, v in self.history_rows().items()})
        return out

    def device_rows(self) -> dict:
        """This backend's own buffers in their (sorted) order, for a restart that continues bit for bit:
        raw_state() is in id order, and loading it re-sorts and rebuilds the list, which changes the
        force summation order. With these the restart holds the same rows, list, history and path as
        the uninterrupted run. (Checkpoints store them; other backends ignore them.)"""
        bufs = dict(id=self.ids, X=self.X[self.cur], V=self.V[self.cur], VH=self.VH, AP=self.AP, W=self.W[self.cur],
                    WH=self.WH, ALP=self.ALP, rad=self.rad, mass=self.mass, mat=self.mat, hcount=self.hcount,
                    hidx=self.hidx, hxi=self.hxi, maxpath=self.maxpath)
        if self._stepped == "prev":             # contacts() of the last step list at the previous positions
            bufs["Xprev"] = self.X[1 - self.cur]
        out = {f"cuda_rows_{k}": v.get() for k, v in bufs.items() if v is not None}
        out["cuda_rows_id"] = out["cuda_rows_id"].astype(np.int64)
        out["cuda_rows_check"] = np.array([self._path_prev, self._since_check, 1.0 if self._stepped else 0.0,
                                           float(self.build_step)])
        return out

    def _load_device_rows(self, raw: dict) -> bool:
        """Load device_rows() when they are this build's (same particles, precision and buffers); False
        when they are not, and the raw arrays are loaded the general way."""
        g = {k[len("cuda_rows_"):]: np.asarray(v) for k, v in raw.items() if k.startswith("cuda_rows_")}
        want = {"X": self.X[0], "V": self.V[0], "VH": self.VH, "AP": self.AP, "W": self.W[0], "WH": self.WH,
                "ALP": self.ALP, "rad": self.rad, "mass": self.mass, "mat": self.mat}
        if "hidx" not in g or len(g["id"]) != self.n:
            return False
        if not np.array_equal(np.sort(g["id"]), np.sort(np.asarray(raw["id"], np.int64))):
            return False
        for k, a in want.items():
            if (a is None) != (k not in g) or (a is not None and (g[k].dtype != a.dtype or g[k].shape != a.shape)):
                return False
        if self.f.friction and ("hxi" not in g or g["hxi"].dtype != np.dtype(self.cdt)
                                or g["hxi"].shape[0] != self.hist_width):
            return False
        cp = self.cp
        self.cur = 0
        pingpong = dict(X=self.X, V=self.V, W=self.W)     # (the image is side 0 of these pairs)
        for k in want:
            if k in g:
                if k in pingpong:
                    pingpong[k][0] = cp.asarray(g[k])
                else:
                    setattr(self, k, cp.asarray(g[k]))
        if "Xprev" in g:
            self.X[1] = cp.asarray(g["Xprev"])
        self.ids = cp.asarray(g["id"].astype(self.idt))
        self.dense_ids = _dense(g["id"])
        if g["hidx"].shape[0] != self.slots:
            self.slots = int(g["hidx"].shape[0])
            self._compile()
        self.hcount, self.hidx = cp.asarray(g["hcount"]), cp.asarray(g["hidx"])
        self.hxi = cp.asarray(g["hxi"]) if self.f.friction else None
        self.maxpath[...] = cp.asarray(g["maxpath"])
        self._path_prev, self._since_check = float(g["check"][0]), int(g["check"][1])
        self._stepped = ("prev" if "Xprev" in g else "cur") if g["check"][2] else False
        if len(g["check"]) > 3:                 # the list build's step (where the walls were then)
            self.build_step = int(g["check"][3])
        self.err.fill(0)
        return True

    def load_raw_state(self, raw: dict):
        """Continue from raw arrays: bit for bit from this backend's device_rows(); else from raw_state()
        of this backend or of NumPy (through v_est), re-sorted and with the list rebuilt."""
        if self._load_device_rows(raw):
            return
        cp = self.cp
        xp = array_module(raw["id"])              # (a GPU subdomain's redistribution: device arrays)
        o = stable_argsort(xp.asarray(raw["id"]))
        ids = xp.asarray(raw["id"]).astype(np.int64)[o]
        if len(ids) != self.n:
            raise ValueError("raw state has a different particle count")
        h = self._buffers_of_raw(raw, o)
        self.cur = 0
        self.X[0], self.V[0], self.VH = cp.asarray(h["X"]), cp.asarray(h["V"]), cp.asarray(h["VH"])
        if "AP" in h:
            self.AP = cp.asarray(h["AP"])
        if self.f.rotation:
            self.W[0], self.WH = cp.asarray(h["W"]), cp.asarray(h["WH"])
            if "ALP" in h:
                self.ALP = cp.asarray(h["ALP"])
        for k in ("rad", "mass", "mat"):
            if k in h:
                setattr(self, k, cp.asarray(h[k]))
        self.ids = cp.asarray(ids.astype(self.idt))
        self.dense_ids = _dense(ids)
        none = xp.zeros(0, np.int64)
        hid, hpart = xp.asarray(raw.get("history_id", none)), xp.asarray(raw.get("history_partner", none))
        hxi = xp.asarray(raw.get("history_xi", xp.zeros((0, 3))))
        self._stepped = "cur" if len(hid) > 0 else False
        if self.f.friction:
            if self.hist_width > 3:              # the rolling torque rides in the slots after xi
                roll = xp.asarray(raw.get("history_roll", xp.zeros((len(hid), 3))))
                hxi = xp.concatenate([hxi.reshape(len(hid), 3), roll.reshape(len(hid), 3)], axis=1)
            self._load_history(ids, hid, hpart, hxi)
        self.err.fill(0)
        self._resort()

    def _buffers_of_raw(self, raw: dict, o) -> dict:
        """The device buffers' images (X, V, VH, AP, W, WH, ALP, rad, mass, mat; those this build has) of
        the raw rows `o`, from raw_state() of this backend or of NumPy (through v_est); in the library of
        the raw arrays (a redistribution's stay on the GPU)."""
        rdt = self.rdt
        xp = array_module(raw["x"])                # (NumPy, or a redistribution's device arrays)
        n = len(o)
        dt, half = rdt(self.model.dt), rdt(0.5 * self.model.dt)
        lin = self.f.extrapolate_linear

        def estimate(vkey, akey):
            """v_est of the next step from the reference's arrays (older checkpoints: a_prev2 = a_prev)."""
            v = xp.asarray(raw[vkey], rdt)[o]
            a1 = xp.asarray(raw[akey], rdt)[o]
            if lin:
                a2 = xp.asarray(raw.get(akey + "2", raw[akey]), rdt)[o]
                return v + dt * a1 - half * a2
            return v + half * a1 if self.f.extrapolate_velocity else v
        vh = xp.asarray(raw["v_half"], rdt)[o]
        ve = xp.asarray(raw["cuda_v_est"], rdt)[o] if "cuda_v_est" in raw else estimate("v_half", "a_prev")
        h = {}
        # (fresh buffers, never views: a view of one row may start mid-row, and the kernels' vector loads
        # need their buffers aligned; ascontiguousarray keeps such a view as it is)
        if lin:
            h["AP"] = xp.array(xp.asarray(raw["a_prev"], rdt)[o].T, order="C")
        x = xp.empty((n, 4), rdt)
        x[:, :3] = xp.asarray(raw["x"], rdt)[o]
        x[:, 3] = ve[:, 0]
        h["X"], h["V"] = x, xp.array(ve[:, 1:], order="C")
        v4 = xp.zeros((n, 4), rdt)
        v4[:, :3] = vh
        h["VH"] = v4
        if self.f.rotation:
            wh = xp.asarray(raw["w_half"], rdt)[o]
            we = xp.asarray(raw["cuda_w_est"], rdt)[o] if "cuda_w_est" in raw else estimate("w_half", "alpha_prev")
            if lin:
                h["ALP"] = xp.array(xp.asarray(raw["alpha_prev"], rdt)[o].T, order="C")
            h["W"], h["WH"] = xp.zeros((n, 4), rdt), xp.zeros((n, 4), rdt)
            h["W"][:, :3], h["WH"][:, :3] = we, wh
        if self.f.polydisperse:
            h["rad"] = xp.asarray(raw["radius"], rdt)[o]
            h["mass"] = xp.asarray(raw["mass"], rdt)[o]
        if self.mat is not None:
            h["mat"] = xp.asarray(raw["material"], np.int32)[o]
        return h

    def _load_history(self, ids, hid, hpart, hxi):
        """History rows (id, partner, xi) as list entries (touching) of the rows in id order `ids`; the
        re-sort's build then carries them."""
        cp = self.cp
        xp = array_module(ids, hid)
        idx = xp.searchsorted(ids, hid)
        counts = xp.bincount(idx, minlength=self.n) if len(idx) else xp.zeros(self.n, np.int64)
        need = int(counts.max()) if len(idx) else 0
        if need > self.slots:
            if self.fixed_slots:
                raise CapacityError(f"a particle has {need} contacts in the restart, more than {self.slots} slots")
            self._resize(need + 2)
        elif self.hidx is None:
            self._resize(max(1, self.slots))
        S = self.slots
        ent = xp.zeros((S, self.n), np.uint32)
        xi = xp.zeros((self.hist_width, S, self.n), self.cdt)
        # a particle's rows fill its slots 0, 1, ... in the order given (vectorised: a restart of 1e8
        # particles has ~1e9 rows)
        by_row = stable_argsort(idx)
        row = idx[by_row]
        slot = xp.arange(len(row)) - xp.searchsorted(row, row, side="left")
        partner = hpart.astype(np.int64)[by_row]
        code = xp.where(partner < 0, wall_code(-1 - partner), xp.searchsorted(ids, partner))
        ent[slot, row] = code.astype(np.uint32) | np.uint32(SLOT_TOUCH)
        xi[:, slot, row] = hxi[by_row].T
        self.hcount = cp.asarray(counts.astype(np.uint8))
        self.hidx = cp.asarray(ent)
        self.hxi = cp.asarray(xi)


def _roll_of(rows) -> np.ndarray:
    """The rolling spring torques of (k, HIST_W) slot histories (xi in columns 0..2); zeros without them."""
    return rows[:, 3:6] if rows.shape[1] > 3 else array_module(rows).zeros((len(rows), 3))
