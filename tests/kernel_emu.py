"""The step kernels of kernels/step.cu run on the CPU: compiled as C++ with g++ through
tests/emu/cuda_shim.h (warps as fibers, real shuffles) and driven by tests/emu/step_driver.h.

CI has no GPU. This lets it check what the kernels compute, against the NumPy reference. It cannot
check what only a GPU shows: the memory model, nvcc's code, speed. The inputs are built as CudaBackend builds them:
particles in id order, the list by brute force (every pair within r_i + r_j + skin; in frictional
builds every wall too), no history, and the scene's own -D flags from kernel_loader.defines.

    out = emulate(scene, steps=100, workdir=tmp_path)      # out["state"] is CudaBackend.state()'s
"""
from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

from pydem.backends import kernel_loader as kl
from pydem.backends.cuda_backend import CudaBackend, contact_table, state_buffers
from pydem.model import Model, initial_arrays

from fake_cupy import EMU, cpu_build, cpu_text

SLOT_MASK = 0x7FFFFFFF
SLOT_TOUCH = 0x80000000


def brute_force_list(pos, rad, skin, lo, hi, periodic, walls: int) -> list[list[int]]:
    """Each particle's list entries: every partner j within r_i + r_j + skin (minimum image on the
    periodic axes), then every wall's code when `walls` > 0 (nlist.cu lists only the walls within
    r + skin; a wall listed but not touching is skipped by the step kernel)."""
    d = pos[None, :, :] - pos[:, None, :]
    box = np.asarray(hi, float) - np.asarray(lo, float)
    for ax in range(3):
        if periodic[ax]:
            d[:, :, ax] -= box[ax] * np.round(d[:, :, ax] / box[ax])
    near = np.linalg.norm(d, axis=2) < rad[:, None] + rad[None, :] + skin
    np.fill_diagonal(near, False)
    return [list(np.flatnonzero(near[i])) + [SLOT_MASK - w for w in range(walls)] for i in range(len(pos))]


def list_arrays(rows, slots, history, cdt):
    """hcount, hidx (slots, n) and hxi (3, slots, n) of a new list, each slot's touching bit and
    history carried from `history` {(i, code): (touching, xi)} (as nlist.cu carries them)."""
    n = len(rows)
    hcount = np.array([len(r) for r in rows], np.uint8)
    hidx = np.zeros((slots, n), np.uint32)
    hxi = np.zeros((3, slots, n), cdt)
    for i, r in enumerate(rows):
        for s_, code in enumerate(r):
            touch, xi = history.get((i, code), (False, None))
            hidx[s_, i] = code | (SLOT_TOUCH if touch else 0)
            if xi is not None:
                hxi[:, s_, i] = xi
    return hcount, hidx, hxi


def history_of(hcount, hidx, hxi) -> dict:
    out = {}
    for i in range(len(hcount)):
        for s_ in range(int(hcount[i])):
            e = int(hidx[s_, i])
            out[(i, e & SLOT_MASK)] = (bool(e & SLOT_TOUCH), hxi[:, s_, i].copy())
    return out


class _HostView:
    """What CudaBackend._state_from reads of a backend (its own code turns the buffers into a state)."""
    _mono = CudaBackend._mono
    _state_from = CudaBackend._state_from

    def __init__(self, model, rdt, n, flags):
        self.model, self.rdt, self.n, self.flags = model, rdt, n, flags


def _kernel_text() -> str:
    """cells.cu, nlist.cu and step.cu as one translation unit, each shared header inlined once."""
    seen: set = set()
    return "".join(kl._expand((kl.kernel_dir() / name).resolve(), seen) for name in ("cells.cu", "nlist.cu", "step.cu"))


def _executable(flags, workdir: Path) -> Path:
    return cpu_build(cpu_text(flags, _kernel_text() + (EMU / "step_driver.h").read_text()), workdir, "emu")


def prebuild(flag_sets, workdir) -> None:
    """Build the executables of several flag sets at once (one g++ a core), so that emulate() finds
    them built; a build that fails raises here."""
    from concurrent.futures import ThreadPoolExecutor
    import os
    with ThreadPoolExecutor(max(2, os.cpu_count() or 1)) as ex:
        list(ex.map(lambda fl: _executable(list(fl), Path(workdir)), flag_sets))


class NeedsSlots(Exception):
    """The device list build found more partners than the build's SLOTS."""


def _run(exe, workdir, n, inputs, steps, prime, step0, resort=0):
    run_in, run_out = workdir / "emu-in.bin", workdir / "emu-out.bin"
    with open(run_in, "wb") as fh:
        fh.write(np.int64(n).tobytes())
        for arr in inputs:
            b = np.ascontiguousarray(arr).tobytes()
            fh.write(np.uint64(len(b)).tobytes() + b)
    r = subprocess.run([str(exe), str(run_in), str(run_out), str(steps), str(int(prime)), str(step0), str(resort)],
                       capture_output=True, text=True)
    if r.returncode == 4 and r.stderr.startswith("NEED"):
        raise NeedsSlots(int(r.stderr.split()[1]))
    if r.returncode:
        raise RuntimeError(f"emulated kernels failed: {r.stderr[-2000:]}")
    return run_out.read_bytes()


def emulate(scene, steps: int, workdir, extra_flags=(), relist_every: int | None = None,
            device_resort: bool = False) -> dict:
    """Prime + `steps` steps + the contact listing of `scene` through the emulated kernels. With
    `relist_every`, the list is rebuilt (history carried, periodic positions wrapped, path reset)
    after every that many steps, as a re-sort would: by brute force in Python, particles keeping
    their id order, or with `device_resort` by the kernels' own pipeline (cells.cu, nlist.cu: Hilbert
    order, the list from the cells, history carried through the permutation)."""
    if device_resort:
        if not relist_every:
            raise ValueError("device_resort needs relist_every")
        extra = 4
        while True:
            try:
                return _emulate(scene, steps, workdir, extra_flags, relist_every, True, extra)
            except NeedsSlots as e:
                extra = e.args[0] + 4
    return _emulate(scene, steps, workdir, extra_flags, relist_every, False, 4)


def _emulate(scene, steps, workdir, extra_flags, relist_every, device_resort, margin):
    workdir = Path(workdir)
    model = Model.from_scene(scene)
    f = model.features
    rdt = np.float32 if model.precision == "float32" else np.float64
    cdt = np.float32 if model.precision in ("float32", "mixed") else np.float64
    a = initial_arrays(scene)
    o = np.argsort(a["id"], kind="stable")
    pos, vel, w = (np.asarray(a[k], float)[o] for k in ("position", "velocity", "angular_velocity"))
    rad, mass, mat = np.asarray(a["radius"], float)[o], np.asarray(a["mass"], float)[o], np.asarray(a["material"])[o]
    ids = np.asarray(a["id"])[o].astype(np.int32)
    n = len(ids)
    tab = contact_table(model, f.materials, cdt)
    if tab is None:
        tab = np.zeros((len(model.law.params), 1, 1), cdt)   # one material: the law is compiled in, nothing read
    h = state_buffers(pos, vel, w if f.rotation else np.zeros_like(w), rdt)
    state = dict(X=h["X"], V=h["V"], VH=h["VH"], W=h["W"], WH=h["W"].copy(), AP=np.zeros((3, n), rdt),
                 ALP=np.zeros((3, n), rdt))
    lo, hi = np.asarray(model.lo, float), np.asarray(model.hi, float)
    history, slots, done, out = {}, 0, 0, None
    chunk = relist_every or max(steps, 1)
    while out is None or done < steps:
        if out is not None:                        # a re-sort's list rebuild: wrap, reset the path
            for ax in range(3):
                if model.periodic[ax]:
                    state["X"][:, ax] = lo[ax] + np.mod(state["X"][:, ax] - lo[ax], hi[ax] - lo[ax])
            state["VH"][:, 3] = 0
        rows = brute_force_list(state["X"][:, :3].astype(float), rad, model.skin, lo, hi, model.periodic,
                                f.walls if f.friction else 0)
        need = max(1, max(len(r) for r in rows))
        if need > slots:
            slots = max(need + 4, margin)           # room to grow, as the backend's capacity
        hcount, hidx, hxi = list_arrays(rows, slots, history, cdt)
        flags = kl.defines(model, float(rdt(rad[0])), float(rdt(mass[0])), slots, False, f) + list(extra_flags)
        if device_resort:                           # the device pipeline builds its own list
            hcount[:] = 0
            hidx[:] = 0
            k = steps
        else:
            k = min(chunk, steps - done)
        inputs = [state["X"], state["V"], state["VH"], state["W"], state["WH"], state["AP"], state["ALP"],
                  rad.astype(rdt), mass.astype(rdt), mat.astype(np.int32), tab, ids, hcount, hidx, hxi]
        raw = _run(_executable(flags, workdir), workdir, n, inputs, k, out is None, done,
                   relist_every if device_resort else 0)
        shapes = [("X", rdt, (n, 4)), ("V", rdt, (n, 2)), ("VH", rdt, (n, 4)), ("W", rdt, (n, 4)),
                  ("WH", rdt, (n, 4)), ("AP", rdt, (3, n)), ("ALP", rdt, (3, n)), ("hidx", np.uint32, (slots, n)),
                  ("hxi", cdt, (3, slots, n)), ("err", np.uint64, (32,)), ("maxpath", np.uint32, (1,)),
                  ("lcount", np.uint8, (n,)), ("lpart", np.int32, (slots + f.walls, n)), ("ids", np.int32, (n,)),
                  ("rad", rdt, (n,)), ("mass", rdt, (n,)), ("mat", np.int32, (n,)), ("hcount", np.uint8, (n,))]
        out, p = {}, 8
        for name, dt, shape in shapes:
            size = int(np.frombuffer(raw[p:p + 8], np.uint64)[0])
            out[name] = np.frombuffer(raw[p + 8:p + 8 + size], dt).reshape(shape).copy()
            p += 8 + size
        if int(out["err"][0]):
            break                                   # the caller sees the flags
        state = {key: out[key] for key in ("X", "V", "VH", "W", "WH", "AP", "ALP")}
        history = history_of(out["hcount"], out["hidx"], out["hxi"])
        done += k
    c = dict(ids=out["ids"], X=out["X"])            # in the device's order (Hilbert order after re-sorts)
    if f.extrapolate_linear:
        c["VH"], c["AP"] = out["VH"], out["AP"]
    else:
        c["V"] = out["V"]
    if f.polydisperse:
        c["rad"], c["mass"] = out["rad"], out["mass"]
    if f.materials > 1:
        c["mat"] = out["mat"]
    if f.rotation:
        if f.extrapolate_linear:
            c["WH"], c["ALP"] = out["WH"], out["ALP"]
        else:
            c["W"] = out["W"]
    out["state"] = _HostView(model, rdt, n, flags)._state_from(c)
    out["flags"] = flags
    return out


def contact_sets(out) -> tuple[set, set]:
    """(particle pairs by id (smaller first), (particle id, wall) pairs) from the emulated listing."""
    ids, lcount, lpart = out["ids"], out["lcount"], out["lpart"]
    pairs, walls = set(), set()
    for i in range(len(ids)):
        for s in range(int(lcount[i])):
            p = int(lpart[s, i])
            if p < 0:
                walls.add((int(ids[i]), -1 - p))
            else:
                pairs.add((min(int(ids[i]), p), max(int(ids[i]), p)))
    return pairs, walls


def touching_sets(out) -> tuple[set, set]:
    """(pairs by id, (particle id, wall)) whose slots carry the touching bit after the last step:
    what CudaBackend.contacts() reports in frictional builds."""
    ids, hcount, hidx = out["ids"], out["hcount"], out["hidx"]
    pairs, walls = set(), set()
    for i in range(len(ids)):
        for s_ in range(int(hcount[i])):
            e = int(hidx[s_, i])
            if not e & SLOT_TOUCH:
                continue
            code = e & SLOT_MASK
            if code > SLOT_MASK - 64:
                walls.add((int(ids[i]), SLOT_MASK - code))
            else:
                a, b = int(ids[i]), int(ids[code])
                pairs.add((min(a, b), max(a, b)))
    return pairs, walls
