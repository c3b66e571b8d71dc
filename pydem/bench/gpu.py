"""GPU part of `pydem bench`.

    run_gpu_bench(scene_name, n_side, precision="float32", friction=True, steps=2000, warmup=200,
                  out_dir=None, all_features=False) -> dict

scene_name: "sc-dense" or "pour"; n_side: particles per lattice edge (N = n^3);
precision: "float32" | "float64" | "mixed"; friction: mu = 0.5 (else the frictionless variant);
steps/warmup: timed and warm-up steps (2000 and 200 by default, re-sorts included);
out_dir: where a JSON record is written (None: not written); all_features: run the same scene
through the all-features build (the cost of not specialising).
Returns: scene, n, precision, friction, card, particle_steps_per_s, seconds, bytes_per_particle
(peak pool bytes while stepping minus before the state, over N), step_kernel_ms (median per step),
resort_ms, n_rebuilds, min_bytes_per_step, achieved_bw (min bytes over time), copy_bw (measured).

Large lattices are built from a small validated scene of the same kind (its Model, materials and
tables), scaled to n_side: the scene validation's O(27 N) overlap scan on the CPU would otherwise
cost minutes of GPU-machine time at N = 16M, and a regular lattice's overlaps do not depend on n.
Run as a script: python -m pydem.bench.gpu --out DIR [--sizes 100,160,...] [--quick].
"""
from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace

import numpy as np

from . import scenes as bench_scenes
from ..model import Model
from ..walls import WallSet
from ..physics import particle_masses


def build(scene_name, n_side, precision, friction):
    fn = {"sc-dense": bench_scenes.sc_dense, "pour": bench_scenes.pour}[scene_name]
    small = fn(4, friction=friction, precision=precision)
    m = Model.from_scene(small)
    pos, hi = bench_scenes.positions(scene_name, n_side)
    hi = np.asarray(hi, float)
    n = len(pos)
    model = replace(m, hi=hi, walls=WallSet.from_walls(bench_scenes._box_walls(tuple(hi))))
    mass = float(particle_masses(small)[0])
    arrays = dict(id=np.arange(n, dtype=np.int64), position=pos, velocity=np.zeros((n, 3)),
                  angular_velocity=np.zeros((n, 3)), radius=np.full(n, 0.5e-3), mass=np.full(n, mass),
                  material=np.zeros(n, np.int32))
    return model, arrays


def card_name() -> str:
    """The current GPU's name, as the driver gives it."""
    import cupy as cp
    return cp.cuda.runtime.getDeviceProperties(cp.cuda.Device().id)["name"].decode()


def copy_bandwidth():
    import cupy as cp
    a = cp.empty(1 << 28, cp.uint8)
    b = cp.empty_like(a)
    b[...] = a
    e0, e1 = cp.cuda.Event(), cp.cuda.Event()
    e0.record()
    for _ in range(10):
        b[...] = a
    e1.record()
    e1.synchronize()
    t = cp.cuda.get_elapsed_time(e0, e1) / 1e3 / 10
    del a, b
    cp.get_default_memory_pool().free_all_blocks()
    return 2 * (1 << 28) / t


CHUNK = 1 << 20      # particles a counting pass takes at a time (a bench at the largest N has little memory to spare)


def listed_slots(be, c0: int = 0, c1: int | None = None):
    """(slots, c1 - c0) mask of the list entries in use of particles c0 .. c1 (slot s of particle i: s < its
    count)."""
    s = be.cp.arange(be.slots, dtype=np.int32)[:, None]
    return s < be.hcount[c0:c1].astype(np.int32)[None, :]


def live_contacts(be, chunk: int = CHUNK) -> float:
    """Mean touching list entries per particle (frictional lists keep the touching bit)."""
    if not be.f.friction or be.hidx is None:
        return 0.0
    live = sum(int((listed_slots(be, c0, c0 + chunk) & ((be.hidx[:, c0:c0 + chunk] >> 31) != 0)).sum().get())
               for c0 in range(0, be.n, chunk))
    return live / be.n


def min_bytes_per_step(be) -> float:
    """Fewest bytes a step of this design must move per particle: own state read and written once
    (neighbours' from cache), the list entries read, xi of touching slots read and written."""
    r = np.dtype(be.rdt).itemsize
    b = 6 * r + 6 * r + 8 * r          # X,V read + written; VH read + written
    if be.AP is not None:
        b += 6 * r                     # a_prev read + written
    if be.f.rotation:
        b += 4 * r * 2 + 4 * r * 2 + (6 * r if be.ALP is not None else 0)
    listed = float(be.hcount.mean().get())
    b += 1 + 4 * listed
    if be.f.friction:
        b += 2 * live_contacts(be) * 3 * np.dtype(be.cdt).itemsize
    return b


def roofline_bytes(be) -> float:
    """The byte roofline: own state read and written, six history slots read and written (friction)."""
    r = np.dtype(be.rdt).itemsize
    b = 2 * (6 * r) + 2 * (3 * r) + 2 * r  # x, v_est read + written, v_half read + written, path
    if be.f.friction:
        b += 2 * (6 * r) + 2 * 6 * 16
    return b


def run_gpu_bench(scene_name, n_side, precision="float32", friction=True, steps=2000, warmup=200,
                  out_dir=None, all_features=False, pre_steps=0) -> dict:
    import cupy as cp
    from ..backends.cuda_backend import CudaBackend
    from ..backends.kernel_loader import all_on_features
    pool = cp.get_default_memory_pool()
    pool.free_all_blocks()
    model, arrays = build(scene_name, n_side, precision, friction)
    n = len(arrays["id"])
    base = pool.total_bytes()
    feats = all_on_features(model) if all_features else None
    be = CudaBackend(model, arrays, features=feats)
    del arrays
    be.prime()
    step = 0
    if pre_steps:
        be.advance(pre_steps, 0)
        step = pre_steps
    be.advance(warmup, step)
    step += warmup
    cp.cuda.Device().synchronize()
    # per-kernel split: time one step kernel alone, and a re-sort alone (events)
    e0, e1 = cp.cuda.Event(), cp.cuda.Event()
    reb0 = be.n_rebuilds
    t0 = time.perf_counter()
    e0.record()
    be.advance(steps, step)
    e1.record()
    e1.synchronize()
    wall = time.perf_counter() - t0
    ev = cp.cuda.get_elapsed_time(e0, e1) / 1e3
    step += steps
    rebuilds = be.n_rebuilds - reb0
    peak = pool.total_bytes() - base
    ks = []
    for _ in range(20):
        a, b = cp.cuda.Event(), cp.cuda.Event()
        a.record()
        be._launch(0, step)
        be._swap()
        b.record()
        b.synchronize()
        ks.append(cp.cuda.get_elapsed_time(a, b))
        step += 1
    be._raise_errors()                 # (before the re-sort below reorders the rows its ids are read from)
    be.phase_events = []
    be._resort()
    marks = be.phase_events
    be.phase_events = None
    marks[-1][1].synchronize()
    phases = {name: cp.cuda.get_elapsed_time(t0_ev, ev) for (_, t0_ev), (name, ev) in zip(marks, marks[1:])}
    resort_ms = cp.cuda.get_elapsed_time(marks[0][1], marks[-1][1])
    be._raise_errors()
    mb = min_bytes_per_step(be)
    res = dict(scene=scene_name, n=n, n_side=n_side, precision=precision, friction=friction,
               all_features=all_features, pre_steps=pre_steps,
               card=card_name(), steps=steps, warmup=warmup,
               seconds=wall, seconds_events=ev, particle_steps_per_s=n * steps / wall,
               bytes_per_particle=peak / n, state_bytes_per_particle=be.bytes_per_particle(),
               step_kernel_ms=float(np.median(ks)), resort_ms=resort_ms, resort_phases_ms=phases,
               n_rebuilds=rebuilds,
               slots=be.slots,
               mean_listed=float(be.hcount.mean().get()), mean_live_slots=live_contacts(be),
               tuning=[f for f in be.built_flags if f not in be.flags],
               min_bytes_per_step=mb, achieved_bw=mb * n * steps / wall,
               roofline_bytes=roofline_bytes(be), roofline_bw=roofline_bytes(be) * n * steps / wall,
               velocity_estimate=model.features.extrapolate_linear and "extrapolated2" or
               ("extrapolated" if model.features.extrapolate_velocity else "half_step"))
    del be
    pool.free_all_blocks()
    if out_dir:
        os.makedirs(out_dir, exist_ok=True)
        tag = f"{scene_name}-{n_side}-{precision}-{'fric' if friction else 'nofric'}{'-allon' if all_features else ''}"
        with open(os.path.join(out_dir, f"bench-{tag}.json"), "w") as fh:
            json.dump(res, fh, indent=1)
    return res


def describe(r: dict) -> str:
    """The lines `pydem bench` prints for one CUDA result: speed, memory, the time of a step split into
    the step kernel, the re-sorts (each phase) and the rest (host checks, launches), and bandwidth."""
    per_step = r["seconds"] / r["steps"] * 1e3
    sort_share = r["resort_ms"] * r["n_rebuilds"] / r["steps"]
    rest = per_step - r["step_kernel_ms"] - sort_share
    phases = ", ".join(f"{k} {v:.2f}" for k, v in r.get("resort_phases_ms", {}).items())
    bw = r.get("copy_bw")
    pct = (lambda x: f" = {x / bw * 100:.0f}% of the card's copy bandwidth ({bw / 1e12:.2f} TB/s)") if bw else (lambda x: "")
    return "\n".join([
        f"  {r['card']}: {r['particle_steps_per_s']:.3e} particle-steps/s, N = {r['n']:,}, {r['steps']} steps "
        f"after {r['warmup']} warm-up, {r['velocity_estimate']}, tuning {' '.join(r.get('tuning') or ['none'])}",
        f"  memory: {r['bytes_per_particle']:.0f} B per particle at the peak while stepping "
        f"(state {r['state_bytes_per_particle']:.0f} B; list {r['mean_listed']:.1f} partners of "
        f"{r['slots']} slots)",
        f"  per step {per_step:.3f} ms: step kernel {r['step_kernel_ms']:.3f} ms, re-sorts {sort_share:.3f} ms "
        f"({r['n_rebuilds']} of {r['resort_ms']:.2f} ms: {phases} ms), the rest {max(rest, 0.0):.3f} ms",
        f"  bandwidth: {r['achieved_bw'] / 1e12:.2f} TB/s of this design's {r['min_bytes_per_step']:.0f} B per "
        f"particle-step{pct(r['achieved_bw'])}; {r['roofline_bw'] / 1e12:.2f} TB/s of the roofline's "
        f"{r['roofline_bytes']:.0f} B{pct(r['roofline_bw'])}",
    ])


def largest_side(scene_name: str, precision: str, friction: bool, margin: float = 0.9) -> int:
    """The largest lattice edge whose N fits this GPU's free memory, from the state's bytes per particle
    (a small probe build of the same scene) plus the re-sort's scratch and the cells, with a margin."""
    import cupy as cp
    from ..backends.cuda_backend import CudaBackend, history_capacity
    model, arrays = build(scene_name, 8, precision, friction)
    probe = CudaBackend(model, arrays)
    stepping = probe.bytes_per_particle() + probe._sort_scratch_bytes() + 4    # (+ the permutation, the sort)
    first = history_capacity(np.asarray(arrays["radius"]), probe.f.walls)
    # what the backend's own check asks before its first list
    starting = 1.05 * (probe.bytes_per_particle(first) + probe._sort_scratch_bytes(first))
    per = max(stepping, starting)
    cells_per = probe.cell_table_bytes() / probe.n   # (0 where the ranges fit the dead X buffer)
    del probe
    pool = cp.get_default_memory_pool()
    pool.free_all_blocks()
    free, _ = cp.cuda.runtime.memGetInfo()
    n = int((margin * free / (per + cells_per)) ** (1 / 3))
    host = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
    n_host = int((0.6 * host / 240) ** (1 / 3))      # the host's generation and copies: ~240 B a particle
    return max(2, min(n, n_host))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None)
    ap.add_argument("--sizes", default="48,100,160,200")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--scenes", default="sc-dense")
    ap.add_argument("--precisions", default="float32")
    ap.add_argument("--allon", action="store_true")
    a = ap.parse_args(argv)
    bw = copy_bandwidth()
    print(f"copy bandwidth {bw / 1e12:.2f} TB/s", flush=True)
    rows = []
    for scene in a.scenes.split(","):
        for prec in a.precisions.split(","):
            for ns in [int(s) for s in a.sizes.split(",")]:
                for fr in (False, True):
                    variants = [False, True] if (a.allon and not fr) else [False]
                    for allon in variants:
                        try:
                            r = run_gpu_bench(scene, ns, prec, fr, a.steps, a.warmup, None, all_features=allon)
                        except Exception as e:
                            print(f"{scene} n={ns} {prec} fric={fr}: {type(e).__name__}: {e}", flush=True)
                            continue
                        r["copy_bw"] = bw
                        rows.append(r)
                        print(f"{scene} {prec} fric={int(fr)} allon={int(allon)}", flush=True)
                        print(describe(r), flush=True)
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        with open(os.path.join(a.out, "bench_gpu.json"), "w") as fh:
            json.dump(rows, fh, indent=1)
    return rows


if __name__ == "__main__":
    main()
