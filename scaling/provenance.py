"""What made a results file: the command, the commit (and whether the tree had uncommitted changes),
the host, the BLAS kernel and threads, the load and the date, for the scripts of this folder."""
from __future__ import annotations

import ctypes
import datetime
import os
import platform
import socket
import subprocess
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def provenance(script: str, argv) -> dict:
    """The record for ``python scaling/<script> <argv...>`` made now."""
    try:
        commit = subprocess.run(["git", "-C", HERE, "rev-parse", "HEAD"], capture_output=True, text=True,
                                check=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "-C", HERE, "status", "--porcelain", "--untracked-files=no"],
                                    capture_output=True, text=True).stdout.strip())
    except (OSError, subprocess.CalledProcessError):
        commit, dirty = "unknown", None
    return {"command": " ".join(["python", f"scaling/{script}", *argv]), "commit": commit,
            "uncommitted_changes": dirty, "host": socket.gethostname(), "machine": platform.machine(),
            "blas_coretype": os.environ.get("OPENBLAS_CORETYPE", "default"),
            "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default"),
            "load_average_1min": os.getloadavg()[0],
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}


def _git(*args) -> str | None:
    try:
        return subprocess.run(["git", "-C", HERE, *args], capture_output=True, text=True, timeout=30).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None


def blas_info() -> dict:
    """The OpenBLAS that numpy's LAPACK calls and its kernel (openblas_get_corename)."""
    np.linalg.svd(np.eye(3))
    libs = set()
    try:
        with open("/proc/self/maps") as fh:
            for line in fh:
                p = line.split()[-1]
                if "openblas" in os.path.basename(p).lower() and ".so" in p:
                    libs.add(p)
    except OSError:
        pass
    info = {"libraries": sorted(libs), "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
            "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE"), "numpy": np.__version__}
    for p in sorted(libs):
        try:
            lib = ctypes.CDLL(p)
            f = lib.openblas_get_corename
            f.restype = ctypes.c_char_p
            g = lib.openblas_get_config
            g.restype = ctypes.c_char_p
            info["kernel"] = f().decode()
            info["config"] = g().decode()
            break
        except (OSError, AttributeError):
            continue
    return info


def environment(argv) -> dict:
    """A fuller record than :func:`provenance`: the interpreter's command line, the CPU, the
    uncommitted files by name and the BLAS kernel in use."""
    cpu = None
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), None)
    except OSError:
        pass
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    return {"command": " ".join([sys.executable] + list(argv)), "cwd": os.getcwd(),
            "git_commit": _git("rev-parse", "HEAD"),
            "git_dirty_files": dirty.splitlines() if dirty else [],
            "host": socket.gethostname(), "platform": platform.platform(), "cpu": cpu,
            "python": platform.python_version(), "blas": blas_info(),
            "date": datetime.datetime.now().isoformat(timespec="seconds")}
