"""GPU test gate: skip without a GPU/cupy, FAIL instead when PYDEM_REQUIRE_GPU=1."""
from __future__ import annotations

import os

import pytest


def gpu_available() -> tuple[bool, str]:
    try:
        import cupy
        n = cupy.cuda.runtime.getDeviceCount()
        return (n > 0, f"{n} CUDA devices")
    except Exception as e:          # no cupy, no driver, no device
        return False, f"{type(e).__name__}: {e}"


def require_gpu():
    ok, why = gpu_available()
    if ok:
        return
    if os.environ.get("PYDEM_REQUIRE_GPU") == "1":
        pytest.fail(f"PYDEM_REQUIRE_GPU=1 but no usable GPU ({why})")
    pytest.skip(f"no GPU ({why})")


@pytest.fixture
def gpu():
    require_gpu()
    import cupy
    return cupy
