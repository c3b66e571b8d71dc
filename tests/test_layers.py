"""The seams between the layers: every backend implements pydem.backends.base's interface, and pydem.io
takes plain data (it imports neither the drivers nor the decomposition)."""
import ast
from pathlib import Path

import numpy as np

from pydem.backends.base import Backend, SubdomainBackend
from pydem.backends.cuda_backend import CudaBackend
from pydem.backends.numpy_backend import NumpyBackend
from pydem.decomposition.cuda_subdomain import CudaSubdomainBackend
from pydem.decomposition.subdomain import NumpySubdomainBackend

PYDEM = Path(__file__).resolve().parents[1] / "pydem"


def test_every_backend_implements_the_interface():
    for cls in (NumpyBackend, CudaBackend):
        assert issubclass(cls, Backend) and not cls.__abstractmethods__, cls
        assert cls.restart_from_raw
    for cls in (NumpySubdomainBackend, CudaSubdomainBackend):
        assert issubclass(cls, SubdomainBackend) and not cls.__abstractmethods__, cls


def test_a_numpy_backend_has_the_defaults(tmp_path):
    from pydem import Simulation
    from io_scenes import agitated_box
    sim = Simulation(agitated_box(n=4))
    sim.run(steps=5)
    b = sim.backend
    assert b.device_rows() == {} and b.rng is None
    b.synchronize()
    b.check_errors()
    later = b.state_deferred()
    now = b.state()
    sim.run(steps=5)                         # the deferred state is the one taken before these steps
    got = later()
    later.wait()
    assert all(np.array_equal(got[k], now[k]) for k in now)


def _imports(path: Path) -> set:
    """The modules `path` imports, as absolute names (relative imports resolved within pydem)."""
    pkg = ".".join(path.relative_to(PYDEM.parent).with_suffix("").parts[:-1])
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = pkg.split(".")[:len(pkg.split(".")) - node.level + 1] if node.level else []
            out.add(".".join(base + ([node.module] if node.module else [])))
    return out


def test_io_imports_no_driver():
    for path in (PYDEM / "io").glob("*.py"):
        if path.name == "bench.py":                # (a benchmark of a Simulation's writer, not io proper)
            continue
        bad = {m for m in _imports(path) if m.startswith(("pydem.decomposition", "pydem.simulation",
                                                          "pydem.run_loop", "pydem.contact_forces"))}
        assert not bad, (path.name, bad)
