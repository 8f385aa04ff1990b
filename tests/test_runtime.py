"""Finding PETSc: importing the runtime changes neither the environment nor sys.path;
starting PETSc finds Debian's bindings without PETSC_DIR; a binding of the wrong version is
refused with one line."""
import os
import subprocess
import sys

import pytest

from granfail.linalg import runtime


def test_import_changes_nothing_and_petsc_starts_without_petsc_dir():
    env = {k: v for k, v in os.environ.items() if k not in ("PETSC_DIR", "SLEPC_DIR")}
    code = ("import os, sys; before = (dict(os.environ), list(sys.path)); "
            "import granfail.linalg.runtime as r; "
            "assert (dict(os.environ), list(sys.path)) == before, 'import changed the environment'; "
            "print(r.PETSc.Sys.getVersion()[:2] >= r.MIN_VERSION, r.SLEPc.Sys.getVersion()[:2] >= r.MIN_VERSION, "
            "'PETSC_DIR' in os.environ)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "True", "False"]


@pytest.mark.parametrize("petsc, slepc", [("3.17.4", "3.17.1"), ("3.18.5", "3.19.0")])
def test_wrong_binding_version_is_one_line(monkeypatch, petsc, slepc):
    runtime.locate()  # makes the bindings importable
    import petsc4py
    import slepc4py
    monkeypatch.setattr(petsc4py, "__version__", petsc)
    monkeypatch.setattr(slepc4py, "__version__", slepc)
    with pytest.raises(ImportError, match=r"^petsc4py .* and slepc4py .*: need one version, at least 3\.18$"):
        runtime.locate()
