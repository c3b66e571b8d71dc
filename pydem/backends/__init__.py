"""Backends: the same public methods on NumPy (reference) and CUDA (CuPy RawModule kernels)."""


def backend_class(name: str):
    if name == "numpy":
        from .numpy_backend import NumpyBackend
        return NumpyBackend
    if name == "cuda":
        from .cuda_backend import CudaBackend
        return CudaBackend
    from ..errors import ConfigError
    raise ConfigError("run.backend", name, "must be 'numpy' or 'cuda'")
