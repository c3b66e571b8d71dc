"""CI (no GPU, nvcc present): every kernel builds under every -D set the shipped scenes use, plus all
features on and all off, for each precision. Compiles the loader's preprocessed text (what NVRTC
compiles on the GPU), with the scene's -D flags as #define lines (nvcc splits -D values at commas).

The quick suite builds every kernel under QUICK_SETS (the default scene's build, all features on,
all off); the whole matrix, every kernel under every set of _flag_sets(), is marked `full`.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import pytest

from pydem.backends import kernel_loader as kl
from pydem.bench_scenes import pour, sc_dense
from pydem.model import Model

NVCC = shutil.which("nvcc")
TUNED = "-tuned"          # a step-kernel tuning variant: only step.cu reads those knobs, so only it is built


# ---- the compile matrix: every flag set is made here ------------------------------------------------
def _flag_sets():
    sets = {}
    base = Model.from_scene(sc_dense(4))
    for fr in (True, False):
        for prec in ("float32", "float64", "mixed"):
            for name, fn in (("sc-dense", sc_dense), ("pour", pour)):
                m = Model.from_scene(fn(4, friction=fr, precision=prec))
                sets[f"{name}-{'fric' if fr else 'nofric'}-{prec}"] = kl.defines(m, 5e-4, 1.3e-6)
    for p in sorted((Path(kl.__file__).resolve().parents[1] / "scenes").glob("*.toml")):
        from pydem.scene_file import load_scene_file
        m = Model.from_scene(load_scene_file(p)[0])
        sets[f"scene-{p.stem}"] = kl.defines(m, m.r_max, 1.0)
    # the tuning variants of the step kernel (PYDEM_KERNEL_DEFINES, notes/gpu.md): STAGE_PARTNERS
    # only where kernel_loader.build_tuning keeps it (it fits the shared memory), STEP_LANES threads
    # per particle
    variants = {"staged": ["-DSTAGE_PARTNERS", "-DSTEP_BLOCK=64"], "lanes4": ["-DSTEP_LANES=4"],
                "lanes8-staged": ["-DSTAGE_PARTNERS", "-DSTEP_LANES=8"],
                "fast-stream": ["-DFAST_MATH", "-DSTREAM_LOADS", "-DPREFETCH_ALWAYS"],
                "window64": ["-DSTAGE_WINDOW=64"], "window32-lanes4": ["-DSTAGE_WINDOW=32", "-DSTEP_LANES=4"],
                "window64-rest2": ["-DSTAGE_WINDOW=64", "-DSTAGE_REST=2"],
                "window32-rest2-lanes4": ["-DSTAGE_WINDOW=32", "-DSTAGE_REST=2", "-DSTEP_LANES=4"]}
    for fr in (True, False):
        for prec in ("float32", "mixed"):
            m = Model.from_scene(sc_dense(4, friction=fr, precision=prec))
            for vname, extra in variants.items():
                fl = kl.defines(m, 5e-4, 1.3e-6, slots=10) + extra
                if "-DSTAGE_PARTNERS" in extra and kl.stage_bytes(fl) > kl.STATIC_SHARED_BYTES:
                    continue
                if "-DSTAGE_REST=2" in extra and sum(kl.window_bytes(fl)) > kl.STATIC_SHARED_BYTES:
                    continue
                sets[f"sc-dense-{'fric' if fr else 'nofric'}-{prec}-{vname}{TUNED}"] = fl
    on = replace(base.features, friction=True, rotation=True, polydisperse=True, walls=6,
                 periodic=(True, True, True), gravity=True, damping=True, materials=3, clamp_normal=True,
                 extrapolate_velocity=False, extrapolate_linear=True)
    off = replace(base.features, friction=False, rotation=False, polydisperse=False, walls=0,
                  periodic=(False, False, False), gravity=False, damping=False, materials=1,
                  clamp_normal=False, extrapolate_velocity=False, extrapolate_linear=False)
    for prec in ("float32", "float64", "mixed"):
        m = replace(base, precision=prec)
        sets[f"all-on-{prec}"] = kl.defines(m, 5e-4, 1.3e-6, features=on, id64=True, slots=24)
        sets[f"all-on-{prec}-lanes4{TUNED}"] = sets[f"all-on-{prec}"] + ["-DSTEP_LANES=4"]
        sets[f"all-off-{prec}"] = kl.defines(m, 5e-4, 1.3e-6, features=off)
        # the one-step "extrapolated" estimate (the scenes default to "extrapolated2", all-off is "half_step")
        sets[f"all-on-extrapolated-{prec}"] = kl.defines(m, 5e-4, 1.3e-6, id64=True, slots=24,
                                                         features=replace(on, extrapolate_velocity=True,
                                                                          extrapolate_linear=False))
    return sets


def _dedupe(sets):
    """One compile per distinct switch set (constants do not change what must build)."""
    out, seen = {}, set()
    for name, fl in sets.items():
        key = tuple(sorted(f for f in fl if not f.startswith(("-DP_", "-DNC", "-DHBITS", "-DWALLS_INIT"))))
        if key not in seen:
            seen.add(key)
            out[name] = fl
    return out


FLAG_SETS = _dedupe(_flag_sets())
# the quick suite's sets: the build of the default scene (`pydem run` with no scene), all features on,
# all off (the full matrix builds every set in FLAG_SETS)
QUICK_SETS = ("scene-settle", "all-on-float32", "all-off-float64")


def test_flag_sets_cover_the_shipped_scenes():
    names = set(_flag_sets())
    assert {"scene-settle", "scene-collision", "scene-bounce"} <= names
    assert "all-on-float32" in names and "all-off-float32" in names
    assert set(QUICK_SETS) <= set(FLAG_SETS)


NVCC_ARGS = ["-arch=sm_90", "-std=c++17", "-c"]
_built: dict = {}          # the session's results, by the hash of the compiled text and the command


def _compile(args):
    name, fname, flags, tmp = args
    text = kl.defines_header(flags) + kl.source(fname)      # the source with its headers inlined
    key = hashlib.sha256("\0".join([text, NVCC] + NVCC_ARGS).encode()).hexdigest()
    if key not in _built:
        src = Path(tmp) / f"{name}-{fname}"
        src.write_text(text)
        r = subprocess.run([NVCC, *NVCC_ARGS, "-o", str(src) + ".o", str(src)], capture_output=True, text=True)
        _built[key] = (r.returncode, r.stderr[-3000:])
    return (name, fname) + _built[key]


def _compile_all(names, tmp):
    jobs = [(n, f, FLAG_SETS[n], tmp) for n in names for f in kl.kernel_files()
            if f == "step.cu" or not n.endswith(TUNED)]
    with ThreadPoolExecutor(max(8, os.cpu_count() or 1)) as ex:      # nvcc waits on files too: 8 beat 2 on 2 cores
        bad = [(n, f, err) for n, f, rc, err in ex.map(_compile, jobs) if rc != 0]
    assert not bad, "\n".join(f"{n} {f}:\n{e}" for n, f, e in bad[:3])


@pytest.mark.skipif(NVCC is None, reason="nvcc not on PATH")
def test_default_kernels_compile(tmp_path):
    """The quick suite's check: every kernel builds for sm_90 under the QUICK_SETS."""
    _compile_all(QUICK_SETS, tmp_path)


@pytest.mark.full
@pytest.mark.skipif(NVCC is None, reason="nvcc not on PATH")
def test_every_kernel_compiles(tmp_path):
    _compile_all(FLAG_SETS, tmp_path)


def test_source_inlines_headers_with_line_markers():
    text = kl.source("step.cu")
    assert '#include "' not in text
    assert 'kernels/contact_laws.cuh"' in text and 'kernels/step.cu"' in text
    assert text.count("struct Law {") == 1           # each header once


def test_frictionless_build_has_no_friction_code():
    m = Model.from_scene(sc_dense(4, friction=False))
    fl = kl.defines(m, 5e-4, 1.3e-6)
    assert "-DFRICTION" not in fl and "-DROTATION" not in fl and "-DPOLY" not in fl


def test_kernel_sources_found_in_an_installed_layout(tmp_path):
    """A wheel puts kernels/ at pydem/kernels (no checkout beside it): the loader must find it there."""
    import sys
    root = Path(kl.__file__).resolve().parents[2]
    shutil.copytree(root / "pydem", tmp_path / "pydem", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(root / "kernels", tmp_path / "pydem" / "kernels")
    code = ("from pydem.backends import kernel_loader as kl; import sys; "
            "assert 'kernels' in str(kl.kernel_dir()) and str(kl.kernel_dir()).startswith(sys.argv[1]); "
            "assert 'dem_step' in kl.source('step.cu'); print(kl.kernel_dir())")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=tmp_path, capture_output=True,
                       text=True, env={"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(tmp_path / "pydem" / "kernels")


@pytest.mark.skipif(NVCC is None, reason="nvcc not on PATH")
def test_host_stage_bytes_is_the_kernels(tmp_path):
    """kernel_loader.stage_bytes (which decides whether a build keeps STAGE_PARTNERS) counts what
    step_tuning.cuh's STAGE_BYTES counts: 9 slots x 128 threads x 40 B (float32 with rotation) = 45 KB
    builds, 10 slots (50 KB) hits the kernel's own 48 KB check."""
    m = Model.from_scene(sc_dense(4, friction=True, precision="float32"))
    fits = kl.defines(m, 5e-4, 1.3e-6, slots=9) + ["-DSTAGE_PARTNERS"]
    over = kl.defines(m, 5e-4, 1.3e-6, slots=10) + ["-DSTAGE_PARTNERS"]
    assert kl.stage_bytes(fits) == 9 * 128 * 40 <= kl.STATIC_SHARED_BYTES < kl.stage_bytes(over) == 10 * 128 * 40
    name_ok, _, rc_ok, err_ok = _compile(("fits", "step.cu", fits, tmp_path))
    name_over, _, rc_over, err_over = _compile(("over", "step.cu", over, tmp_path))
    assert rc_ok == 0, err_ok
    assert rc_over != 0 and "too large for 48 KB" in err_over


@pytest.mark.skipif(NVCC is None, reason="nvcc not on PATH")
def test_host_window_bytes_are_the_kernels(tmp_path):
    """kernel_loader.window_bytes (which decides whether a build keeps STAGE_WINDOW and STAGE_REST)
    counts what step_tuning.cuh counts: float32 with rotation and extrapolated2 (40 B a partner row, 56 B
    of own rows), a window of 128 + 2 x 64 rows, 2 partners and the own rows a thread beside 14 slots' xi
    builds (49,152 B: all of the 48 KB); 15 slots (50,688 B) hit the kernel's own 48 KB check."""
    m = Model.from_scene(sc_dense(4, friction=True, precision="float32"))
    flags = ["-DSTAGE_WINDOW=64", "-DSTAGE_REST=2"]
    fits = kl.defines(m, 5e-4, 1.3e-6, slots=14) + flags
    over = kl.defines(m, 5e-4, 1.3e-6, slots=15) + flags
    assert kl.window_bytes(fits) == (256 * 40, 128 * (2 * 40 + 14 * 12 + 2 * (16 + 12)))
    assert sum(kl.window_bytes(fits)) == 49152 == kl.STATIC_SHARED_BYTES < sum(kl.window_bytes(over)) == 50688
    _, _, rc_ok, err_ok = _compile(("fits", "step.cu", fits, tmp_path))
    _, _, rc_over, err_over = _compile(("over", "step.cu", over, tmp_path))
    assert rc_ok == 0, err_ok
    assert rc_over != 0 and "do not fit 48 KB" in err_over
