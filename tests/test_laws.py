"""A contact law's parameters are declared once (pydem.laws): the host table, the device table, the
kernels' struct Law and the -D flags all come from the declaration, in its order."""
from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

from parity_scenes import poly_periodic
from pydem.backends import kernel_loader as kl
from pydem.backends.cuda_backend import contact_table
from pydem.backends.numpy_backend import NumpyBackend
from pydem.bench.scenes import sc_dense
from pydem.contact_law import LINEAR
from pydem.laws import LawDeclaration, Param
from pydem.model import DECLARED_LAWS, Model, initial_arrays

GXX = shutil.which("g++")


def test_every_declared_law_has_its_header_under_its_switch():
    seam = (kl.kernel_dir() / "contact_laws.cuh").read_text()
    for law in DECLARED_LAWS:
        assert (kl.kernel_dir() / law.header).is_file(), law.header
        assert re.search(rf"#\s*(el)?if defined\({law.switch}\)\s*\n#include \"{re.escape(law.header)}\"", seam)
        assert "contact_force(" in (kl.kernel_dir() / law.header).read_text()


def test_the_linear_law_comes_from_the_material_tables():
    """Two materials, damping from restitution (beta > 0): the rows are k, gamma, 2 beta, kt, gamma_t, mu."""
    m = Model.from_scene(poly_periodic())
    t = m.tables
    assert m.law is LINEAR and m.features.materials == 2
    assert LINEAR.names == ("k", "gamma", "two_beta", "kt", "gamma_t", "mu")
    want = np.stack([t.k, t.gamma, 2.0 * t.beta, t.kt, t.gamma_t, t.mu])
    assert np.array_equal(m.law_table(), want) and np.any(t.beta > 0)
    # the device table: the same rows in the contact precision
    for cdt in (np.float32, np.float64):
        tab = contact_table(m, 2, cdt)
        assert tab.dtype == cdt and np.array_equal(tab, want.astype(cdt))
    assert contact_table(m, 1, np.float32) is None
    # the host twin: the same names and values per contact
    be = NumpyBackend(m, initial_arrays(poly_periodic()))
    a, b = np.array([0, 1, 1]), np.array([1, 1, 0])
    L = be._law(a, b)
    assert L._fields == LINEAR.names
    for q, name in enumerate(LINEAR.names):
        assert np.array_equal(getattr(L, name), want[q][a, b].astype(be.fdtype))


def test_the_flags_carry_the_declaration():
    m = Model.from_scene(sc_dense(4))
    fl = kl.defines(m, 5e-4, 1.3e-6)
    assert "-DLAW_LINEAR" in fl
    assert "-DLAW_PARAMS=LAW_P(k)LAW_P(gamma)LAW_P(two_beta)LAW_P(kt)LAW_P(gamma_t)LAW_P(mu)" in fl
    lt = m.law_table()
    cdt = np.float32 if m.precision in ("float32", "mixed") else np.float64
    for q, name in enumerate(LINEAR.names):
        assert f"-DP_LAW_{name}={float(cdt(lt[q].flat[0]))!r}" in fl
    assert ("-DHAS_BETA" in fl) == bool(np.any(m.tables.beta > 0))
    assert "-DHAS_BETA" in kl.defines(Model.from_scene(poly_periodic()), 5e-4, 1e-6)


@pytest.mark.skipif(GXX is None, reason="g++ not on PATH")
def test_struct_law_and_its_table_rows_follow_the_declaration():
    """The preprocessed kernel declares struct Law's members and numbers the table's rows in the
    declaration's order, and a one-material build reads the constants of the same names."""
    m = Model.from_scene(sc_dense(4))
    text = kl.defines_header(kl.defines(m, 5e-4, 1.3e-6)) + kl.source("step.cu")
    out = subprocess.run([GXX, "-E", "-P", "-x", "c++", "-"], input=text, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    pre = re.sub(r"\s+", "", out.stdout)
    assert "structLaw{" + "".join(f"creal{n};" for n in LINEAR.names) + "};" in pre
    rows = re.search(r"enumLawRow\{([^}]*)\}", pre).group(1)
    assert rows.split(",") == [f"LAW_ROW_{n}" for n in LINEAR.names] + ["LAW_NPARAMS"]
    for n in LINEAR.names:
        assert f"L.{n}=(creal)" in pre


def test_a_new_law_is_its_declaration():
    """What a law of other parameters gets from its declaration alone: its table, record, device table
    and flags."""
    toy = LawDeclaration(name="toy", header="law_toy.cuh",
                         params=(Param("stiffness", lambda t: 3.0 * t.k), Param("mu", lambda t: t.mu)),
                         contact_force=lambda *a: None,
                         switches=lambda p: ("TOY_SLIPS",) if np.any(p.mu > 0) else ())
    m = Model.from_scene(poly_periodic())
    lt = toy.table(m.tables)
    assert lt.shape == (2, 2, 2) and np.array_equal(lt[0], 3.0 * m.tables.k)
    assert toy.constants(lt) == (3.0 * m.tables.k.flat[0], m.tables.mu.flat[0])
    assert toy.constants(lt).stiffness == 3.0 * m.tables.k.flat[0]
    assert toy.device_table(lt, 3, np.float32).shape == (2, 3, 3)
    fl = toy.defines(lt, repr)
    assert fl[:2] == ["-DLAW_TOY", "-DLAW_PARAMS=LAW_P(stiffness)LAW_P(mu)"]
    assert f"-DP_LAW_stiffness={3.0 * m.tables.k.flat[0]!r}" in fl and fl[-1] == "-DTOY_SLIPS"
