"""kernels/step.cu, cells.cu and nlist.cu run on the CPU (tests/kernel_emu.py: g++ through a CUDA
shim, a block's threads as fibers), so CI, which has no GPU, checks what the kernels compute:
- against the NumPy reference (an independent implementation of the same physics): the states
  after prime + N steps, and the contact pair sets, under the scenes' own -D flags, with the list
  rebuilt by brute force or by the device's own re-sort pipeline;
- the emulator itself: its shuffles check their masks and its __syncthreads holds a block together.
The GPU runs the same comparisons for real (tests/test_cuda_parity.py); this catches a wrong
kernel before a GPU is lent."""
from __future__ import annotations

import subprocess

import numpy as np
import pytest

from fake_cupy import GXX
from kernel_emu import EMU, contact_sets, emulate, prebuild, touching_sets
from parity_scenes import contact_pairs, dense_frictional, poly_periodic
from parity_scenes import rel as _rel
from pydem import Simulation

pytestmark = pytest.mark.skipif(GXX is None, reason="g++ not on PATH")


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("emu")


def _reference(scene, steps):
    sim = Simulation(scene, backend="numpy")
    sim.run(steps=steps)
    return sim.state(), contact_pairs(sim.contacts())


def _rel_wrapped(a, b, scene):
    """Relative position difference, each particle's taken by the minimum image on periodic axes
    (the two runs wrap positions into the box at different steps)."""
    d = np.asarray(a, float) - np.asarray(b, float)
    box = np.asarray(scene.domain.hi, float) - np.asarray(scene.domain.lo, float)
    for ax, per in enumerate(scene.domain.periodic):
        if per:
            d[:, ax] -= box[ax] * np.round(d[:, ax] / box[ax])
    return float(np.linalg.norm(d) / np.linalg.norm(b))


# scene, steps, steps between list rebuilds (None: one list), position / velocity tolerance (float32
# and mixed: those of the GPU parity tests), whether the reported velocity is comparable (half_step:
# CUDA reports v(t - dt/2), the reference v + dt/2 a)
CASES = {     # float64: the emulator has no FMA and agrees to ~1e-16 in position, so tight tolerances
    "dense-frictional-float64": (lambda: dense_frictional(n=4), 150, None, 1e-13, 1e-10, True),
    "dense-frictional-extrapolated": (lambda: dense_frictional(n=4, estimate="extrapolated"), 100, None, 1e-13, 1e-10,
                                      True),
    "dense-frictional-half-step": (lambda: dense_frictional(n=4, estimate="half_step"), 100, None, 1e-13, 1e-10, False),
    "poly-periodic-materials-float64": (poly_periodic, 300, 10, 1e-13, 1e-10, True),
    "dense-frictional-mixed": (lambda: dense_frictional(n=4, precision="mixed"), 100, None, 1e-7, 1e-4, True),
    "dense-frictionless-float32": (lambda: dense_frictional(n=4, friction=False, precision="float32"), 100, None,
                                   1e-6, 1e-3, True),
}


@pytest.mark.parametrize("case", list(CASES))
def test_emulated_kernels_match_the_reference(case, workdir):
    make, steps, relist, tol_x, tol_v, velocity = CASES[case]
    scene = make()
    out = emulate(scene, steps, workdir, relist_every=relist)
    ref, (pairs, walls) = _reference(scene, steps)
    assert int(out["err"][0]) == 0, f"the kernels raised error flags {int(out['err'][0])}"
    got = out["state"]
    assert np.array_equal(got["id"], ref["id"])
    assert _rel_wrapped(got["position"], ref["position"], scene) < tol_x
    if velocity:
        assert _rel(got["velocity"], ref["velocity"]) < tol_v
        if np.any(ref["angular_velocity"]):
            assert _rel(got["angular_velocity"], ref["angular_velocity"]) < tol_v
    assert pairs and contact_sets(out) == (pairs, walls)
    if scene.materials[0].mu > 0:               # frictional: the touching bits are contacts() too
        assert touching_sets(out) == (pairs, walls)


@pytest.mark.parametrize("case,every", [("dense-frictional-float64", 25), ("poly-periodic-materials-float64", 10),
                                        ("dense-frictional-mixed", 20), ("dense-frictionless-float32", 25)])
def test_emulated_resort_pipeline_matches_the_reference(case, every, workdir):
    """The device keeps its own list: cells.cu (Hilbert keys, cell ranges), the sort of the packed
    keys, every row carried through the permutation, nlist.cu (the list from the 27 cells, the
    history matched through the permutation), re-sorts every `every` steps, as CudaBackend._resort."""
    make, steps, _, tol_x, tol_v, velocity = CASES[case]
    scene = make()
    out = emulate(scene, steps, workdir, relist_every=every, device_resort=True)
    ref, (pairs, walls) = _reference(scene, steps)
    assert int(out["err"][0]) == 0, f"the kernels raised error flags {int(out['err'][0])}"
    assert not np.all(np.diff(out["ids"]) > 0)          # the particles were re-sorted (Hilbert order)
    got = out["state"]
    assert _rel_wrapped(got["position"], ref["position"], scene) < tol_x
    if velocity:
        assert _rel(got["velocity"], ref["velocity"]) < tol_v
    assert pairs and contact_sets(out) == (pairs, walls)
    if scene.materials[0].mu > 0:
        assert touching_sets(out) == (pairs, walls)


def test_the_emulator_catches_a_wrong_shuffle_mask(tmp_path):
    """The shim's shuffles check their masks, so a kernel with a wrong mask fails under emulation
    instead of passing by luck."""
    src = tmp_path / "bad.cpp"
    src.write_text((EMU / "cuda_shim.h").read_text() + """
#include <functional>
static std::function<void()> emu_kernel;
int main() {
    // lane 0 shuffles with a mask that leaves out its partner lane 1
    blockIdx = {0, 0, 0};
    emu_lane = 0;
    emu_fibers[0].tid = {0, 0, 0};
    __shfl_xor_sync(0x1u, 1.0f, 1);
    return 0;
}
""")
    exe = tmp_path / "bad"
    subprocess.run([GXX, "-std=c++17", "-w", "-o", str(exe), str(src)], check=True)
    r = subprocess.run([str(exe)], capture_output=True, text=True)
    assert r.returncode == 3 and "EMU FAIL: the source lane is not in the mask" in r.stderr


BARRIER_PROBE = """
#include "launch.h"
#include <cstdio>
// each thread writes its slot of a shared row, then reads its neighbour's (across warps: thread 31
// reads thread 32's, which runs in another warp); LEAVE makes thread 5 return before the barrier
static int out[128];
static void probe(int leave)
{
    __shared__ int row[128];
    const int t = (int)threadIdx.x;
    row[t] = 1000 + t;
    if (leave && t == 5) return;
    __syncthreads();
    out[t] = row[(t + 1) % 128];
}
int main(int argc, char** argv)
{
    const int leave = argc > 1;
    emu_launch(1, 128, [&]() { probe(leave); });
    for (int t = 0; t < 128; ++t)
        if (out[t] != 1000 + (t + 1) % 128) { printf("thread %d read %d\\n", t, out[t]); return 1; }
    return 0;
}
"""


def test_the_emulator_runs_a_block_with_syncthreads(tmp_path):
    """A thread may read what other warps of its block wrote before a __syncthreads: the shim runs a
    block's threads together and holds each at the barrier until all have reached it, and fails a
    block in which a thread leaves without reaching it."""
    src = tmp_path / "barrier.cpp"
    src.write_text(f'#include "{EMU / "cuda_shim.h"}"\n' + BARRIER_PROBE)
    exe = tmp_path / "barrier"
    subprocess.run([GXX, "-std=c++17", "-w", "-I", str(EMU), "-o", str(exe), str(src)], check=True)
    ok = subprocess.run([str(exe)], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    bad = subprocess.run([str(exe), "leave"], capture_output=True, text=True)
    assert bad.returncode == 3 and "EMU FAIL: a thread left the block before a __syncthreads" in bad.stderr
