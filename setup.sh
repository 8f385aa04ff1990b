#!/usr/bin/env bash
# Prepare the granfail environment: .venv with petsc4py/slepc4py/mpi4py, the
# compiled kernel, and the Python dependencies. Idempotent and fast (< 5 s)
# when everything is present. Usage: ./setup.sh  (or: make setup)
set -euo pipefail
cd "$(dirname "$0")"
VENV=${GRANFAIL_VENV:-.venv}
DEB_PETSC=/usr/lib/petscdir/petsc3.18/x86_64-linux-gnu-real
DEB_SLEPC=/usr/lib/slepcdir/slepc3.18/x86_64-linux-gnu-real
[ -d "$DEB_PETSC" ] && export PETSC_DIR=${PETSC_DIR:-$DEB_PETSC}
[ -d "$DEB_SLEPC" ] && export SLEPC_DIR=${SLEPC_DIR:-$DEB_SLEPC}

say() { printf 'setup: %s\n' "$*" >&2; }
core_ok() { "$1" -c 'import petsc4py, slepc4py, mpi4py, numpy; from petsc4py import PETSc; from slepc4py import SLEPc' >/dev/null 2>&1; }
stamp_of() { cat pyproject.toml setup.py src/granfail/dem/_dem_kernel.c src/granfail/dem/_dem_kernel.h src/granfail/dem/_dem_internal.h src/granfail/dem/_dem_threads.c src/granfail/dem/_dem.pyx | sha1sum | cut -d' ' -f1; }

# fast path: the venv exists, imports work, and the kernel was built from these sources
if [ -x "$VENV/bin/python" ] && [ -f "$VENV/.granfail-stamp" ] && [ "$(cat "$VENV/.granfail-stamp")" = "$(stamp_of)" ] \
   && "$VENV/bin/python" -c 'import granfail.dem._dem, h5py, tqdm, petsc4py, slepc4py, mpi4py' >/dev/null 2>&1; then
  exit 0
fi

# 1. a Python that already has petsc4py/slepc4py (conda, modules, Debian)
BASE=""
for cand in "${GRANFAIL_PYTHON:-}" "$(command -v python3 || true)" /usr/bin/python3; do
  [ -n "$cand" ] && [ -x "$cand" ] && core_ok "$cand" && { BASE=$cand; break; }
done
# 2. Debian/Ubuntu as root: the packaged PETSc/SLEPc stack
DEB_PKGS="python3-petsc4py python3-slepc4py python3-mpi4py python3-venv python3-dev python3-pip cython3 python3-setuptools python3-h5py python3-tqdm python3-matplotlib python3-scipy python3-pytest"
if [ -z "$BASE" ]; then
  if [ -f /etc/debian_version ] && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    say "installing Debian's PETSc/SLEPc stack: $DEB_PKGS"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends $DEB_PKGS >/dev/null
    export PETSC_DIR=$DEB_PETSC SLEPC_DIR=$DEB_SLEPC
    core_ok /usr/bin/python3 && BASE=/usr/bin/python3
  fi
fi
if [ -z "$BASE" ]; then
  cat >&2 <<MSG
setup: no Python with petsc4py, slepc4py and mpi4py was found.
  Debian/Ubuntu (as root):  apt-get install $DEB_PKGS
  conda:                    conda install -c conda-forge petsc4py slepc4py mpi4py numpy h5py tqdm matplotlib
  then run this script again (GRANFAIL_PYTHON=/path/to/python picks the interpreter).
MSG
  exit 1
fi

if [ ! -x "$VENV/bin/python" ]; then
  say "creating $VENV from $BASE (with its site packages)"
  "$BASE" -m venv --system-site-packages "$VENV"
fi
PY="$VENV/bin/python"
NUMPY=$("$PY" -c 'import numpy; print(numpy.__version__)')
# never let pip move numpy away from the version petsc4py was built against
echo "numpy==$NUMPY" > "$VENV/constraints.txt"
export PIP_CONSTRAINT="$PWD/$VENV/constraints.txt" PIP_DISABLE_PIP_VERSION_CHECK=1
missing=$("$PY" - <<'PYX'
import importlib.util as u
need = {"h5py": "h5py>=3", "scipy": "scipy>=1.8", "tqdm": "tqdm", "pytest": "pytest", "Cython": "Cython>=0.29.30",
        "setuptools": "setuptools>=61", "matplotlib": "matplotlib"}
print(" ".join(v for k, v in need.items() if u.find_spec(k) is None))
PYX
)
if [ -n "$missing" ]; then
  say "pip install $missing"
  "$PY" -m pip install -q $missing
fi
say "building the kernel and installing granfail (editable)"
"$PY" -m pip install -q --no-build-isolation --no-deps -e . >/dev/null
"$PY" setup.py -q build_ext --inplace >/dev/null 2>&1 || "$PY" setup.py build_ext --inplace
"$PY" -c 'import granfail.dem._dem'
stamp_of > "$VENV/.granfail-stamp"
say "ready: $PY"
