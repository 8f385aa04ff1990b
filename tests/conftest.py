"""Test session set-up shared by the serial and the MPI (mpirun -n 2) runs.

Tests marked ``mpi`` run only when the session has more than one rank; all
others run only in the serial session, so ``make test`` runs each test once.
"""
import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


def _world_size() -> int:
    try:
        from mpi4py import MPI
    except ImportError:  # pragma: no cover - mpi4py is a core dependency
        return 1
    return MPI.COMM_WORLD.Get_size()


def pytest_collection_modifyitems(config, items):
    size = _world_size()
    skip_serial = pytest.mark.skip(reason="MPI test: run under mpirun -n 2 (make test does)")
    skip_parallel = pytest.mark.skip(reason="serial test: skipped in the MPI session")
    for item in items:
        is_mpi = item.get_closest_marker("mpi") is not None
        if is_mpi and size == 1:
            item.add_marker(skip_serial)
        elif not is_mpi and size > 1:
            item.add_marker(skip_parallel)
