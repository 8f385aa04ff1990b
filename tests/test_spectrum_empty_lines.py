"""``lu_pinv`` on a matrix with empty columns (step 3's exact null vectors).

Near failure most null modes of k are unit vectors: the rotation of a grain
whose contacts all slide or are open enters no force, so its column of k is
empty (the assembly keeps its explicit zeros). ``lu_pinv`` takes those e_j as
they are and projects only for the rest. Matrices: ``known_null_matrix`` of
test_spectrum_methods (exact integer products, null dimension known by
construction) with a few columns outside the supports of its null vectors
emptied, each adding e_j to the right null space; the same with each such row j
made a combination of two other rows, as the torque row of a free grain is of
the rows around it, so that a left null vector lives next to row j
(:mod:`granfail.linalg.local_null`); and the symmetric ``A^T A`` with a few
rows and columns emptied (one basis for both sides).
Reference: LAPACK's SVD of the dense matrix; the bound on the principal angles
is Wedin's (the residual |A Q| over the gap from the cut to the first nonzero
singular value, plus rounding), as in test_spectrum_null_refine.
"""
import numpy as np
import pytest
import scipy.sparse as sp

from granfail.linalg.blocks import empty_lines
from granfail.linalg.local_null import local_left_null
from granfail.spectrum import null_spaces, smallest_singular_triplets
from granfail.spectrum.lu_pinv import LuPinv
from test_spectrum import EPS, subspace_gap, to_mat
from test_spectrum_methods import known_null_matrix

D = 12
CUT = 1e-10     # the default null_rtol


def _emptied(a, lines, rows: bool):
    """``a`` with the columns ``lines`` (and the rows, if ``rows``) set to explicit zeros, structure kept."""
    a = sp.csr_matrix(a + a.T * 0.0)
    r = np.repeat(np.arange(a.shape[0]), np.diff(a.indptr))
    a.data[np.isin(a.indices, lines) | (np.isin(r, lines) if rows else False)] = 0.0
    return a


def _reference(a):
    dense = a.toarray()
    u, sv, vt = np.linalg.svd(dense)
    null = sv < CUT * sv.max()
    return dense, vt[null].T, u[:, null], sv


def _local_rows(a, lines, seed=3):
    """``a`` with each row j of ``lines`` replaced by an integer combination of two rows that share a
    column with it: ``e_j - c1 e_r1 - c2 e_r2`` is then a left null vector next to row j."""
    rng = np.random.default_rng(seed)
    a = a.tolil()
    for j in lines:
        near = np.setdiff1d(np.flatnonzero(a[:, a.rows[j]].toarray().any(axis=1)), lines)
        r1, r2 = rng.choice(near, size=2, replace=False)
        c1, c2 = rng.choice([-2, -1, 1, 2], size=2)
        a[j, :] = c1 * a[r1, :] + c2 * a[r2, :]
    return sp.csr_matrix(a)


@pytest.fixture(scope="module", params=["nonsymmetric", "local_left", "symmetric"])
def case(request):
    a, Z = known_null_matrix(d=D, seed=11)
    free = np.setdiff1d(np.arange(a.shape[0]), np.flatnonzero(np.abs(Z).sum(axis=1)))
    lines = np.sort(np.random.default_rng(5).choice(free, size=6, replace=False))
    sym = request.param == "symmetric"
    if request.param == "local_left":
        a = _local_rows(a, lines)
    a = _emptied(sp.csr_matrix(a.T @ a) if sym else a, lines, rows=sym)
    dense, ZR, ZL, sv = _reference(a)
    assert ZR.shape[1] >= D + len(lines)             # each emptied line adds a null direction (or more)
    return a, dense, lines, request.param, ZR, ZL, sv


def _bound(dense, Q, sv, d, side_t):
    """Wedin: sin of the largest principal angle to the exact null space."""
    r = np.linalg.norm((dense.T if side_t else dense) @ Q, axis=0) + dense.shape[0] * EPS * sv.max()
    return np.sqrt(np.sum(r ** 2)) / (np.sort(sv)[d] - CUT * sv.max()) + dense.shape[0] * EPS


def test_empty_lines_are_found():
    a = sp.csr_matrix(np.array([[1.0, 0.0, 2.0], [0.0, 0.0, 0.0], [3.0, 0.0, -1.0]]))
    A = to_mat(a)
    assert empty_lines(A).tolist() == [1]
    assert empty_lines(A, transpose=True).tolist() == [1]
    # an explicitly stored zero is empty too; a single nonzero entry is not
    b = sp.csr_matrix((np.array([0.0, 1.0, 2.0]), (np.array([0, 1, 2]), np.array([0, 1, 1]))), shape=(3, 3))
    assert empty_lines(to_mat(b)).tolist() == [0, 2]
    assert empty_lines(to_mat(b), transpose=True).tolist() == [0]
    full = to_mat(sp.csr_matrix(np.eye(3)))          # no empty line at all: empty answers
    assert empty_lines(full).tolist() == [] and empty_lines(full, transpose=True).tolist() == []


def test_local_left_null_vectors_of_a_small_matrix():
    # column 1 empty; row 1 = 2 row 0 + row 2 on the columns they touch: u = (2, -1, 1) / sqrt(6)
    a = sp.csr_matrix(np.array([[1.0, 0.0, 2.0, 0.0], [3.0, 0.0, 3.0, 0.0], [1.0, 0.0, -1.0, 0.0],
                                [0.0, 0.0, 0.0, 5.0]]))
    a = sp.csr_matrix(a + sp.csr_matrix((np.zeros(1), ([1], [1])), shape=(4, 4)))   # an explicit zero
    Q, norms = local_left_null(a, [1], 1e-12)
    assert Q.shape == (4, 1) and Q.flags["F_CONTIGUOUS"]
    u = np.array([2.0, -1.0, 1.0, 0.0]) / np.sqrt(6.0)
    assert abs(abs(Q[:, 0] @ u) - 1.0) <= 4 * EPS and norms[0] <= 10 * EPS * 5.0
    # an empty column whose row is empty as well gives no local vector (e_j is an empty row's)
    c = sp.csr_matrix(np.diag([1.0, 0.0, 2.0]))
    c.eliminate_zeros()
    Q, norms = local_left_null(c, [1], 1e-12)
    assert Q.shape == (3, 0) and norms.shape == (0,)


def test_null_bases_with_empty_columns(case, monkeypatch):
    a, dense, lines, kind, ZR, ZL, sv = case
    d = ZR.shape[1]
    widths = {False: [], True: []}
    orig = LuPinv._solve_block

    def solve(self, X, transpose=False):
        widths[transpose].append(X.shape[1])
        return orig(self, X, transpose=transpose)

    monkeypatch.setattr(LuPinv, "_solve_block", solve)
    ns = null_spaces(to_mat(a))
    assert ns.method == "lu_pinv null bases" and ns.dim == d
    # the blocks left out the empty lines' directions: the right one (and the only one, when
    # symmetric) is narrower by them; the left one by the local left null vectors, where there are
    assert widths[False][0] == d - len(lines) + 4
    if kind == "symmetric":
        assert widths[True] == []
    else:
        cut = CUT * sv.max()
        local, norms = local_left_null(a, lines, cut)
        assert local.shape[1] == (len(lines) if kind == "local_left" else 0)
        assert np.all(np.abs(local.T @ local - np.eye(local.shape[1])) <= 10 * a.shape[0] * EPS)
        # the norms from the small Gram matrix against the direct product: both at rounding, far below the cut
        direct = np.linalg.norm(a.T @ local, axis=0)
        assert np.all(norms < 1e-3 * cut) and np.all(direct < 1e-3 * cut)
        assert widths[True] == [d - local.shape[1] + 4]
    for j in lines:                                  # the unit vectors are in the basis exactly
        assert np.linalg.norm(ns.right[j]) == pytest.approx(1.0, abs=1e-14)
    assert np.abs(ns.right.T @ ns.right - np.eye(d)).max() <= 10 * d * EPS
    assert subspace_gap(ZR, ns.right) <= _bound(dense, ns.right, sv, d, False)
    assert subspace_gap(ZL, ns.left) <= _bound(dense, ns.left, sv, d, True) + _bound(dense, ZL, sv, d, True)


def test_the_smallest_triplets_beside_empty_columns(case):
    a, dense, lines, kind, ZR, ZL, sv = case
    d = ZR.shape[1]
    res = smallest_singular_triplets(to_mat(a), nsv=d + 3, method="lu_pinv")
    assert res.null_dim == d
    ref = np.sort(sv)[d:d + 3]
    got = np.sort(res.values)[d:d + 3]
    # backward-stable singular values: within n eps sigma_max of LAPACK's
    assert np.abs(got - ref).max() <= 2 * dense.shape[0] * EPS * sv.max()
