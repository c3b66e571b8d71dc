"""The part of CuPy that pydem's CUDA backend uses, on the CPU, so that CI (no GPU) runs the backend's
own host code (re-sorts, list growth, error records, snapshots' staging) over its own kernels.

Device arrays are NumPy arrays of a subclass with `.get()`; `RawModule` compiles the kernel text with
g++ through tests/emu/cuda_shim.h and tests/emu/launch.h (warps as fibers, real shuffles), and a
launch runs the whole grid before it returns, so events and streams are always done. A launch checks
what it is given against the kernel's parameters: an array for each pointer (C-contiguous), a NumPy
scalar of the parameter's size for each value. Fresh `empty` memory is filled with 0xFF bytes (NaN,
-1), so a read of memory nobody wrote shows. What it cannot show is what only a GPU shows: the
memory model, nvcc's code, speed, and streams that really overlap.

    install()          # sys.modules["cupy"], ["cupyx"] -> this stand-in (tests/conftest.py, PYDEM_FAKE_CUPY=1)
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import types
import weakref
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

EMU = Path(__file__).parent / "emu"
GXX = shutil.which("g++")
_CACHE = Path(os.environ.get("PYDEM_FAKE_CUPY_CACHE") or tempfile.mkdtemp(prefix="fake-cupy-"))


# Stand-in GPUs: PYDEM_FAKE_CUPY_DEVICES of them (default 1). Each array belongs to the device that was
# current when it was made (views: their base's), and a launch refuses an array of another device, as a
# GPU without peer access would fail on it.
DEVICES = int(os.environ.get("PYDEM_FAKE_CUPY_DEVICES", "1"))
_current = [0]


# The memory pool's figures: every buffer that backs a device array counts from the first device array
# over it until it is freed (its last view gone), so `total_bytes` is the high-water mark of a pool that
# reuses every freed byte (CuPy's keeps freed blocks and splits them; it rounds to 512 B, this does not).
_live = [0, 0]                  # bytes held now, the most held since free_all_blocks
# Bytes that crossed between host and device: .get()/asnumpy out, and host arrays handed to asarray or to
# a CuPy function in (a test of what stays on the device reads and resets them)
transfers = {"to_host": 0, "to_device": 0}


def _host_bytes(a) -> int:
    """Bytes of `a` when it is a host array (a list of them: their sum), else 0."""
    if isinstance(a, (list, tuple)):
        return sum(_host_bytes(b) for b in a)
    return a.nbytes if isinstance(a, np.ndarray) and not isinstance(a, ndarray) else 0
_counted: dict = {}


def _root(a):
    while isinstance(getattr(a, "base", None), np.ndarray):
        a = a.base
    return a


def _count(a):
    r = _root(a)
    if id(r) not in _counted and r.nbytes:
        _counted[id(r)] = r.nbytes
        _live[0] += r.nbytes
        _live[1] = max(_live[1], _live[0])
        weakref.finalize(r, _release, id(r))


def _release(key):
    _live[0] -= _counted.pop(key)


class ndarray(np.ndarray):
    """A device array: a NumPy array whose `.get()` gives a host copy."""

    def __array_finalize__(self, obj):
        self._device_id = getattr(obj, "_device_id", _current[0])
        _count(self)

    def sort(self, axis=-1):
        """In place, holding a second buffer of the keys while it sorts (thrust's radix sort does)."""
        scratch = empty(self.shape, self.dtype)
        super().sort(axis=axis, kind="stable")
        del scratch

    @property
    def device(self):
        return Device(self._device_id)

    def __setitem__(self, key, value):
        if isinstance(value, ndarray) and value._device_id != self._device_id:
            raise TypeError(f"a write into an array of device {self._device_id} from one of device "
                            f"{value._device_id} (copy it across first)")
        super().__setitem__(key, value)

    def get(self, stream=None, order="C", out=None, blocking=True):
        return asnumpy(self, stream, order, out, blocking)

    # CuPy refuses a host array beside a device array in arithmetic, comparisons and NumPy functions
    # (TypeError: Unsupported type <class 'numpy.ndarray'>): so does the stand-in, so that code that
    # would mix them on a GPU fails here too (NumPy scalars and 0-d arrays pass, as in CuPy)
    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        outs = kwargs.get("out") or ()
        _refuse_host(ufunc.__name__, inputs + tuple(outs))
        base = lambda x: np.asarray(x).view(np.ndarray) if isinstance(x, ndarray) else x
        if outs:
            kwargs["out"] = tuple(base(x) for x in outs)
        out = getattr(ufunc, method)(*[base(x) for x in inputs], **kwargs)
        if outs:                                   # (written in place: the caller's device arrays)
            return outs[0] if len(outs) == 1 else tuple(outs)

        def on_device(o):
            """A result on this array's device, 0-d ones too (CuPy's reductions give 0-d device arrays)."""
            if not isinstance(o, (np.ndarray, np.generic)):
                return o
            r = np.asarray(o).view(ndarray)
            r._device_id = self._device_id
            return r
        return tuple(on_device(o) for o in out) if isinstance(out, tuple) else on_device(out)

    def __array_function__(self, func, types, args, kwargs):
        _refuse_host(func.__name__, args, kwargs.values())
        return super().__array_function__(func, types, args, kwargs)


def _host_arrays(items):
    for x in items:
        if isinstance(x, (list, tuple)):
            yield from _host_arrays(x)
        elif isinstance(x, np.ndarray) and not isinstance(x, ndarray) and x.ndim:
            yield x


def _refuse_host(name, *groups):
    for g in groups:
        for x in _host_arrays(g):
            raise TypeError(f"{name}: a host array {x.shape} {x.dtype} beside a device array "
                            "(CuPy refuses this: move it with cupy.asarray first)")


def _dev(a) -> ndarray:
    return np.asarray(a).view(ndarray)


def asarray(a, dtype=None, order=None):
    if isinstance(a, ndarray) and (dtype is None or np.dtype(dtype) == a.dtype):
        return a                                   # already on the device: no copy (as CuPy)
    transfers["to_device"] += _host_bytes(a)
    return np.array(np.asarray(a), dtype=dtype, copy=True, order=order or "C").view(ndarray)


def copy(a):
    """A copy on the current device (CuPy copies across devices)."""
    return np.array(np.asarray(a).view(np.ndarray), copy=True, order="C").view(ndarray)


def empty(shape, dtype=float, order="C"):
    out = np.empty(shape, dtype, order).view(ndarray)
    out.view(np.uint8).fill(0xFF)                  # garbage that shows: NaN for floats, -1 for integers
    return out


def empty_like(a, dtype=None):
    return empty(np.shape(a), dtype or a.dtype)


def zeros(shape, dtype=float, order="C"):
    return np.zeros(shape, dtype, order).view(ndarray)


def zeros_like(a, dtype=None):
    return zeros(np.shape(a), dtype or a.dtype)


def arange(*args, **kw):
    return _dev(np.arange(*args, **kw))


def argsort(a, axis=-1, kind=None):
    scratch = empty(np.shape(a), np.asarray(a).dtype), empty(np.shape(a), np.int64)    # (keys and order, twice)
    out = _dev(np.argsort(np.asarray(a), axis=axis, kind="stable"))
    del scratch
    return out


def _wrapped(fn):
    """A NumPy function whose array results are device arrays (CuPy's function of the same name)."""
    def call(*args, **kw):
        transfers["to_device"] += _host_bytes(list(args))
        out = fn(*[np.asarray(a).view(np.ndarray) if isinstance(a, np.ndarray) else a for a in args], **kw)
        if isinstance(out, tuple):               # (unique's index, nonzero's axes: device arrays too)
            return tuple(_dev(o) if isinstance(o, np.ndarray) else o for o in out)
        return _dev(out) if isinstance(out, np.ndarray) else out
    call.__name__ = fn.__name__
    return call


_NUMPY_ALIKES = ("flatnonzero", "isin", "where", "concatenate", "full", "ones", "ascontiguousarray", "cumsum",
                 "array", "stack", "sort", "unique", "lexsort", "searchsorted", "bincount", "nonzero", "mod", "floor",
                 "clip", "all")


def asnumpy(a, stream=None, order="C", out=None, blocking=True):
    transfers["to_host"] += np.asarray(a).nbytes
    host = np.array(np.asarray(a).view(np.ndarray), copy=True, order=order)
    if out is not None:
        out[...] = host
        return out
    return host


# ---- kernels ---------------------------------------------------------------------------------------
class _Function:
    def __init__(self, lib, name):
        self.name = name
        self._launch = getattr(lib, f"emu_launch_{name}")
        self._launch.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_void_p]
        self._launch.restype = None
        sig = getattr(lib, f"emu_signature_{name}")
        sizes, pointers = (ctypes.c_longlong * 64)(), (ctypes.c_int * 64)()
        k = sig(sizes, pointers, 64)
        self.sizes, self.pointers = list(sizes[:k]), [bool(p) for p in pointers[:k]]

    def __call__(self, grid, block, args, shared_mem=0, stream=None):
        grid = grid[0] if isinstance(grid, tuple) else grid
        block = block[0] if isinstance(block, tuple) else block
        if len(args) != len(self.sizes):
            raise TypeError(f"{self.name}: {len(args)} arguments for {len(self.sizes)} parameters")
        keep, ptrs = [], (ctypes.c_void_p * max(1, len(args)))()
        for q, (a, size, is_ptr) in enumerate(zip(args, self.sizes, self.pointers)):
            if is_ptr:
                if not isinstance(a, np.ndarray):
                    raise TypeError(f"{self.name}: argument {q} must be an array (a pointer parameter)")
                if not a.flags.c_contiguous:
                    raise TypeError(f"{self.name}: argument {q} is not contiguous")
                if isinstance(a, ndarray) and a._device_id != _current[0]:
                    raise TypeError(f"{self.name}: argument {q} is on device {a._device_id}, the launch on "
                                    f"device {_current[0]}")
                cell = np.array([a.ctypes.data], np.uintp)
            else:
                if isinstance(a, np.ndarray) or not isinstance(a, np.generic):
                    raise TypeError(f"{self.name}: argument {q} must be a NumPy scalar, got {type(a).__name__}")
                if a.dtype.itemsize != size:
                    raise TypeError(f"{self.name}: argument {q} is {a.dtype} ({a.dtype.itemsize} B) for a "
                                    f"{size}-byte parameter")
                cell = np.array(a)
            keep.append(cell)
            ptrs[q] = cell.ctypes.data
        if grid <= 0 or block <= 0:    # as cuLaunchKernel: an empty grid or block is an invalid value
            raise RuntimeError(f"{self.name}: launch over grid {grid}, block {block}: CUDA_ERROR_INVALID_VALUE")
        self._launch(int(grid), int(block), ptrs)


_KERNEL = re.compile(r'extern\s+"C"\s+void\s+(\w+)\s*\(')


def cpu_text(flags, code: str) -> str:
    """Kernel text for the CPU: the CUDA shim, the launcher, the -D flags as #defines, then the code."""
    from pydem.backends import kernel_loader as kl
    return (EMU / "cuda_shim.h").read_text() + '#include "launch.h"\n' + kl.defines_header(flags) + code


def _emu_headers() -> str:
    """Every header the builds can #include from tests/emu (launch.h is included, not inlined)."""
    return "".join(f"//{h.name}\n" + h.read_text() for h in sorted(EMU.glob("*.h")))


def cpu_build(text: str, folder: Path, stem: str, shared: bool = False, append=None) -> Path:
    """`text` built with g++ once per text into folder/stem-HASH (a library when `shared`), with
    `append(text)` added to the source when given: one set of compiler flags for every CPU build of
    the kernels (no FMA contraction, as the shim says). The hash covers the text, the tests/emu
    headers it may include and the compiler command, so a folder shared by several runs (the CPU
    emulation reruns share one a session) never hands back a build of other source or flags."""
    cmd = [GXX, "-std=c++17", "-O1", "-ffp-contract=off", "-w", "-I", str(EMU)] + (["-shared", "-fPIC"] if shared else [])
    tag = hashlib.sha256("\0".join([text, _emu_headers()] + cmd).encode()).hexdigest()[:20]
    out = Path(folder) / (f"{stem}-{tag}" + (".so" if shared else ""))
    if not out.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        src = out.with_name(f"{out.name}.{os.getpid()}.{threading.get_ident()}.cpp")
        src.write_text(text + (append(text) if append else ""))
        tmp = out.with_name(f"{out.name}.{os.getpid()}.{threading.get_ident()}.tmp")
        r = subprocess.run(cmd + ["-o", str(tmp), str(src)], capture_output=True, text=True)
        if r.returncode:
            raise RuntimeError(f"g++ could not build the kernels for the CPU:\n{r.stderr[-3000:]}")
        os.replace(src, out.with_name(out.name + ".cpp"))      # the source beside its build
        os.replace(tmp, out)
    return out


def _launch_wrappers(text: str) -> str:
    """extern "C" launch and signature functions for every kernel the preprocessed text defines."""
    pre = subprocess.run([GXX, "-std=c++17", "-E", "-P", "-I", str(EMU), "-x", "c++", "-"], input=text,
                         capture_output=True, text=True)
    if pre.returncode:
        raise RuntimeError(f"g++ could not preprocess the kernels:\n{pre.stderr[-3000:]}")
    return "\n" + "".join(
        f'extern "C" void emu_launch_{k}(int g, int b, void** a) {{ emu_launch_args({k}, g, b, a); }}\n'
        f'extern "C" int emu_signature_{k}(long long* s, int* p, int c) {{ return emu_signature({k}, s, p, c); }}\n'
        for k in sorted(set(_KERNEL.findall(pre.stdout))))


# g++ builds run beside the caller: CudaBackend makes its step, cells and permute modules before it
# asks any for a function, so those compile together (one job a core)
_BUILDS = ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 1), thread_name_prefix="fake-cupy-g++")


class RawModule:
    """kernels/*.cu text compiled with g++ for the CPU (cached by the text and flags). The build
    starts when the module is made and is waited for by the first get_function (CuPy also compiles
    lazily), so a compile error is raised there."""

    def __init__(self, code, options=(), name_expressions=None):
        text = cpu_text([o for o in options if o.startswith("-D")], code)
        self._build = _BUILDS.submit(cpu_build, text, _CACHE, "mod", True, _launch_wrappers)
        self._lib = None

    def get_function(self, name):
        if self._lib is None:
            self._lib = ctypes.CDLL(str(self._build.result()))
        return _Function(self._lib, name)


# ---- device, streams, events, memory ---------------------------------------------------------------
class OutOfMemoryError(MemoryError):
    pass


class Event:
    done = True

    def __init__(self, block=False, disable_timing=False, interprocess=False):
        self.t = time.perf_counter()

    def record(self, stream=None):
        self.t = time.perf_counter()             # launches are synchronous: the host's clock is the device's

    def synchronize(self):
        return None


class _Synchronous:
    """A stream or device whose work is always done (launches run to the end before they return)."""

    def synchronize(self):
        return None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


class Stream(_Synchronous):
    def __init__(self, null=False, non_blocking=False, ptds=False):
        pass

    def record(self, event=None):
        event = event or Event()
        event.record()
        return event

    def wait_event(self, event):
        return None


class Device(_Synchronous):
    def __init__(self, device=None):
        self.id = _current[0] if device is None else int(device)
        if not 0 <= self.id < DEVICES:
            raise RuntimeError(f"invalid device ordinal {self.id} ({DEVICES} stand-in devices)")
        self.compute_capability = "90"
        self._outer = []

    def __enter__(self):
        self._outer.append(_current[0])
        _current[0] = self.id
        return self

    def __exit__(self, *exc):
        _current[0] = self._outer.pop()
        return False

    def use(self):
        _current[0] = self.id


class _Pool:
    """CuPy's default pool as `_live` counts it: total = the most ever held since free_all_blocks."""

    def free_bytes(self):
        return _live[1] - _live[0]

    def used_bytes(self):
        return _live[0]

    def total_bytes(self):
        return _live[1]

    def free_all_blocks(self):
        _live[1] = _live[0]


_POOL = _Pool()


def get_default_memory_pool():
    return _POOL


def get_elapsed_time(start, end):
    return (end.t - start.t) * 1e3


def _runtime():
    rt = types.ModuleType("cupy.cuda.runtime")
    rt.getDeviceCount = lambda: DEVICES
    # stand-in GPUs reach each other peer to peer, except where PYDEM_FAKE_CUPY_NO_PEER lists a pair "a-b"
    no_peer = {tuple(sorted(map(int, q.split("-")))) for q in os.environ.get("PYDEM_FAKE_CUPY_NO_PEER", "").split(",") if q}
    rt.deviceCanAccessPeer = lambda a, b: int(tuple(sorted((a, b))) not in no_peer)
    rt.memGetInfo = lambda: (16 << 30, 16 << 30)
    rt.getDeviceProperties = lambda d: {"name": b"CPU emulation (tests/fake_cupy.py)", "major": 9, "minor": 0}
    return rt


def _modules():
    cp = types.ModuleType("cupy")
    for k in ("ndarray", "asarray", "copy", "empty", "empty_like", "zeros", "zeros_like", "arange", "argsort", "asnumpy",
              "RawModule", "get_default_memory_pool"):
        setattr(cp, k, globals()[k])
    for k in _NUMPY_ALIKES:
        setattr(cp, k, _wrapped(getattr(np, k)))
    for k in ("uint8", "int32", "uint32", "int64", "uint64", "float32", "float64", "dtype"):
        setattr(cp, k, getattr(np, k))
    cp.__version__ = "fake (tests/fake_cupy.py)"
    cuda = types.ModuleType("cupy.cuda")
    cuda.Event, cuda.Stream, cuda.Device, cuda.get_elapsed_time = Event, Stream, Device, get_elapsed_time
    cuda.get_current_stream = lambda device=None: Stream()
    cuda.runtime = _runtime()
    cuda.memory = types.ModuleType("cupy.cuda.memory")
    cuda.memory.OutOfMemoryError = OutOfMemoryError
    cp.cuda = cuda
    cpx = types.ModuleType("cupyx")
    cpx.empty_pinned = lambda shape, dtype=float: np.empty(shape, dtype)
    return {"cupy": cp, "cupy.cuda": cuda, "cupy.cuda.runtime": cuda.runtime, "cupy.cuda.memory": cuda.memory,
            "cupyx": cpx}


def install():
    """Make `import cupy` and `import cupyx` give this stand-in (for the rest of the process)."""
    if GXX is None:
        raise RuntimeError("tests/fake_cupy.py needs g++")
    sys.modules.update(_modules())
