"""The singular triplets do not depend on the number of ranks (run under mpirun -n 2 or more).

Tolerances are the error bounds B1-B3 of the granfail.spectrum docstring on
both sides (the serial and the distributed result are each within their
bound of the exact triplets, so within the sum of the two of each other).

A failed assert on one rank before a collective call would leave the others
waiting in it; so every rank collects its failures, the ranks agree on a
verdict (:func:`agree`) and only then assert, all together.
"""
import traceback

import numpy as np
import pytest
import scipy.sparse as sp

from granfail.linalg.runtime import PETSc
from granfail.dem.contacts import contact_network
from granfail.params import SceneParams
from granfail.dem.protocols import LoadingProtocol, PreparationProtocol, load, prepare
from granfail.linalg.blocks import empty_lines, replicated_csr
from granfail.spectrum import RESIDUAL_RTOL, SMALL_RTOL, null_spaces, smallest_singular_triplets
from granfail.mechanics.stiffness import assemble_coo, csr_to_petsc, dof_map
from test_spectrum_empty_lines import _bound, _emptied, _local_rows, _reference
from test_spectrum_methods import known_null_matrix

EPS = np.finfo(float).eps


def _subspace_gap(X, Y):
    qx, _ = np.linalg.qr(X)
    qy, _ = np.linalg.qr(Y)
    return float(np.linalg.norm(qy - qx @ (qx.T @ qy), 2))


def _sine(x, y):
    return _subspace_gap(x[:, None], y[:, None])


class Checks:
    """Failures found on this rank, as messages; ``agree`` turns them into one verdict of all ranks."""

    def __init__(self):
        self.failures = []

    def __call__(self, ok, message):
        if not ok:
            self.failures.append(str(message))

    def run(self, fn, *args, **kwargs):
        """fn(...), an exception becoming a failure (so that this rank still reaches the verdict)."""
        try:
            return fn(*args, **kwargs)
        except Exception:  # noqa: BLE001 - reported through the verdict
            self.failures.append(traceback.format_exc(limit=3))
            return None


def agree(comm, checks):
    """Collective: every rank learns every rank's failures, and all assert together."""
    everyone = comm.allgather(checks.failures)
    bad = [f"rank {r}: {m}" for r, ms in enumerate(everyone) for m in ms]
    checks.failures = []
    assert not bad, "\n".join(bad)


def _bounds(a, res, sv):
    """Per-triplet residuals (recomputed, plus the rounding n eps sigma_max of one product) and gaps."""
    n = a.shape[0]
    fl = n * EPS * sv[-1]
    r1 = np.linalg.norm(a @ res.right - res.left * res.values, axis=0) + fl
    r2 = np.linalg.norm(a.T @ res.left - res.right * res.values, axis=0) + fl
    rho = np.maximum(r1, r2)
    value, vector = np.empty(len(res.values)), np.empty(len(res.values))
    for i, s in enumerate(res.values):
        others = np.delete(sv, np.argmin(np.abs(sv - s)))
        delta = max(min(np.abs(others - s).min(), s) - fl, 0.0)
        kt = s >= SMALL_RTOL * res.sigma_max and delta > 0
        value[i] = (min(rho[i], rho[i] ** 2 / delta) if kt else rho[i]) + fl           # B2
        vector[i] = np.hypot(r1[i], r2[i]) / delta + n * EPS if delta > 0 else np.inf  # B3, one triplet
    return rho, value, vector, r1, r2


def _group(res, r1, r2, sv, d):
    """B3 for the null group of dimension d."""
    delta = sv[d] - res.values[:d].max() - len(sv) * EPS * sv[-1]
    return np.sqrt(np.sum(r1[:d] ** 2 + r2[:d] ** 2)) / delta + len(sv) * EPS


@pytest.fixture(scope="module")
def loaded_k():
    # every rank runs the same deterministic DEM, so every rank holds the same network
    params = SceneParams(n=64, seed=5)
    state, _ = prepare(params, PreparationProtocol(compress_time=6.0, settle_time=6.0))
    load(state, params, LoadingProtocol(t_max=60.0, smooth_time=5.0, snapshot_interval=1e3))
    net = contact_network(state)
    k, kg = assemble_coo(net, params.contact, dof_map(net))
    return sp.csr_matrix(k), sp.csr_matrix(k + kg)


@pytest.mark.mpi
@pytest.mark.parametrize("method", ["cross_sinvert", "lu_pinv"])
@pytest.mark.parametrize("which", [0, 1])
def test_ranks_match_one(loaded_k, method, which):
    comm = PETSc.COMM_WORLD
    mpi = comm.tompi4py()
    check = Checks()
    check(comm.getSize() >= 2, f"needs 2 or more ranks, has {comm.getSize()}")
    a = loaded_k[which]
    # rank-local: the serial answer and the exact spectrum
    serial = check.run(smallest_singular_triplets, csr_to_petsc(a, PETSc.COMM_SELF), 10, method=method)
    sv = np.sort(np.linalg.svd(a.toarray(), compute_uv=False))
    agree(mpi, check)
    # collective: the distributed answer (it raises on every rank alike: its checks use replicated data)
    A = csr_to_petsc(a, comm)
    r0, r1 = A.getOwnershipRange()
    par = smallest_singular_triplets(A, 10, comm=comm, method=method)
    mine = np.concatenate([par.values, par.right[:, par.null_dim]])
    other = mpi.bcast(mine, root=0)
    A.destroy()

    def compare():
        check(r1 - r0 < a.shape[0], "the matrix is not distributed")
        d = par.null_dim
        check(par.null_dim == serial.null_dim >= 1, (par.null_dim, serial.null_dim))
        check(par.null_dim_mumps == serial.null_dim_mumps, (par.null_dim_mumps, serial.null_dim_mumps))
        bp, bs = _bounds(a.toarray(), par, sv), _bounds(a.toarray(), serial, sv)
        check(bp[0].max() <= RESIDUAL_RTOL * par.sigma_max + a.shape[0] * EPS * sv[-1], "B1")
        for i in range(d, 10):
            err = abs(par.values[i] - serial.values[i])
            check(err <= bp[1][i] + bs[1][i], f"B2 value {i}: {err:.2e} > {bp[1][i] + bs[1][i]:.2e}")
            ang = _sine(par.right[:, i], serial.right[:, i])
            check(ang <= bp[2][i] + bs[2][i], f"B3 vector {i}: {ang:.2e} > {bp[2][i] + bs[2][i]:.2e}")
        # B4: the null values are within their residual of the exact null values
        check(all(np.abs(sv - par.values[i]).min() <= bp[1][i] for i in range(d)), "B4")
        gap_bound = _group(par, bp[3], bp[4], sv, d) + _group(serial, bs[3], bs[4], sv, d)
        for side in ("right", "left"):
            g = _subspace_gap(getattr(par, side)[:, :d], getattr(serial, side)[:, :d])
            check(g <= gap_bound, f"B3 null {side} subspaces: {g:.2e} > {gap_bound:.2e}")
        # every rank holds the same gathered answer (replicated, computed alike)
        check(np.array_equal(mine, other), "the ranks hold different answers")
    check.run(compare)
    agree(mpi, check)


@pytest.mark.mpi
def test_empty_lines_and_local_left_null_vectors_on_ranks():
    """The exact null vectors of lu_pinv's step 3 are found alike on one rank and on several:
    empty_lines and replicated_csr of a distributed matrix against the serial ones, and the null
    spaces of a matrix with empty columns and local left null vectors (test_spectrum_empty_lines)."""
    comm = PETSc.COMM_WORLD
    mpi = comm.tompi4py()
    check = Checks()
    a, Z = known_null_matrix(d=12, seed=11)
    free = np.setdiff1d(np.arange(a.shape[0]), np.flatnonzero(np.abs(Z).sum(axis=1)))
    lines = np.sort(np.random.default_rng(5).choice(free, size=6, replace=False))
    a = _emptied(_local_rows(a, lines), lines, rows=False)
    dense, _, _, sv = _reference(a)
    serial = check.run(null_spaces, csr_to_petsc(a, PETSc.COMM_SELF))
    agree(mpi, check)
    A = csr_to_petsc(a, comm)
    cols, rows, whole = empty_lines(A), empty_lines(A, transpose=True), replicated_csr(A)
    par = null_spaces(A, comm=comm)
    A.destroy()

    def compare():
        check(cols.tolist() == lines.tolist(), (cols, lines))
        check(rows.size == 0, rows)
        check((whole != a).nnz == 0 and whole.shape == a.shape, "replicated_csr differs from the matrix")
        check(par.method == serial.method == "lu_pinv null bases", (par.method, serial.method))
        check(par.dim == serial.dim, (par.dim, serial.dim))
        d = par.dim
        for side, t in (("right", False), ("left", True)):
            g = _subspace_gap(getattr(par, side), getattr(serial, side))
            # each within Wedin's bound of the exact null space, so within the sum of each other
            b = _bound(dense, getattr(par, side), sv, d, t) + _bound(dense, getattr(serial, side), sv, d, t)
            check(g <= b, f"{side} null spaces of 1 and {comm.getSize()} ranks: gap {g:.2e} > {b:.2e}")
    check.run(compare)
    agree(mpi, check)
