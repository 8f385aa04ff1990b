"""``lu_pinv``'s null bases when the solve ``G (A X)`` of step 3 carries an error.

The error is injected: the solve's output gains a block ``E`` that lies off
the exact null space of that side, ``delta`` times the output's largest column
(``delta = 1e-7``, so ``|A q|`` of the contaminated directions is about
``1e-7 sigma_max``, three decades above the cut). That is what rounding does
on a near-failure stiffness matrix whose smallest nonzero singular value is
small (``eps |G| |A X|``), made large enough to be certain on every CPU. With
the error in the first solve only, the second projection of step 3 must give
back the exact null space; with an error in every solve of one side, the two
sides disagree and ``lu_pinv`` must refuse (``auto`` then answers with
``cross_sinvert``). Matrices: ``known_null_matrix`` of test_spectrum_methods
(null dimension known by construction). Bounds as there: B3's Wedin bound with
the gap to the first exact nonzero value.
"""
import numpy as np
import pytest

from granfail.spectrum import (SpectrumError, dense_singular_triplets, dense_spectrum_and_pinv, null_spaces,
                               smallest_singular_triplets)
from granfail.spectrum.lu_pinv import LuPinv
from test_spectrum import EPS, subspace_gap, to_mat
from test_spectrum_methods import known_null_matrix

D = 12
DELTA = 1e-7


@pytest.fixture(scope="module")
def case():
    a, Z = known_null_matrix(d=D)
    dense = a.toarray()
    ref = dense_singular_triplets(dense, 5)
    sv = np.linalg.svd(dense, compute_uv=False)
    assert ref.null_dim == D
    return a, dense, Z, ref.left[:, :D], sv


def _inject(monkeypatch, bases, sides, calls):
    """Make LuPinv's block solves of ``sides`` (False: G, True: G^T) add an error off that side's
    null space; ``calls``: how many solves of each side get it (None: all)."""
    orig = LuPinv._solve_block
    seen = {False: 0, True: 0}
    rng = np.random.default_rng(3)

    def solve(self, X, transpose=False):
        out = orig(self, X, transpose=transpose)
        if transpose in sides and (calls is None or seen[transpose] < calls):
            Zs = bases[transpose]
            E = rng.standard_normal(out.shape)
            E -= Zs @ np.linalg.lstsq(Zs, E, rcond=None)[0]
            E *= DELTA * np.linalg.norm(out, axis=0).max() / np.linalg.norm(E, axis=0).max()
            out = out + E
        seen[transpose] += 1
        return out

    monkeypatch.setattr(LuPinv, "_solve_block", solve)
    return seen


def _wedin(dense, Q, sv, side_t):
    r = np.linalg.norm((dense.T if side_t else dense) @ Q, axis=0) + dense.shape[0] * EPS * sv.max()
    return np.sqrt(np.sum(r ** 2)) / (np.sort(sv)[D] - 1e-10 * sv.max()) + dense.shape[0] * EPS


def test_a_null_space_lost_in_the_first_solve_is_recovered_by_the_second_projection(case, monkeypatch):
    a, dense, Z, L, sv = case
    seen = _inject(monkeypatch, {False: Z, True: L}, sides=(False, True), calls=1)
    ns = null_spaces(to_mat(a))
    assert ns.method == "lu_pinv null bases"         # no fallback: the method itself recovered
    assert seen[False] == 2 and seen[True] == 2      # each side projected twice
    assert ns.dim == D
    assert subspace_gap(Z, ns.right) <= _wedin(dense, ns.right, sv, False)
    assert subspace_gap(L, ns.left) <= _wedin(dense, ns.left, sv, True) + 1e-9  # L: LAPACK's, to B3 of its own


def test_the_whole_spectrum_reports_the_second_projection(case, monkeypatch):
    a, dense, Z, L, sv = case
    _inject(monkeypatch, {False: Z, True: L}, sides=(False,), calls=1)
    res = smallest_singular_triplets(to_mat(a), nsv=5, method="lu_pinv")
    assert res.null_dim == D and res.null_dim_agrees
    assert res.details.get("null_refined") == 1


def test_sides_that_still_disagree_are_refused_and_auto_falls_back(case, monkeypatch):
    a, dense, Z, L, sv = case
    _inject(monkeypatch, {False: Z, True: L}, sides=(True,), calls=None)
    with pytest.raises(SpectrumError) as err:
        smallest_singular_triplets(to_mat(a), nsv=5, method="lu_pinv")
    assert err.value.kind == "missed_null"
    res = smallest_singular_triplets(to_mat(a), nsv=5)  # auto
    assert res.method == "cross_sinvert" and "lu_pinv failed" in res.details["fallback"]
    assert res.null_dim == D
    ns = null_spaces(to_mat(a))                         # the null spaces alone fall back the same way
    assert ns.method.startswith("the null part of") and ns.dim == D
    assert subspace_gap(Z, ns.right) <= _wedin(dense, ns.right, sv, False)


def test_a_near_failure_stiffness_whose_null_space_the_first_projection_lost():
    # k of an N = 4096 packing in the search of later changes (seed 9006 of the scaling study,
    # 11521 DOFs): 9 null singular values (the largest about 4e-13 sigma_max), the next 6.8e-7
    # sigma_max. One projection lifted the ninth above the cut on an AMD EPYC under OpenBLAS's
    # default kernel, so the right basis had 8 vectors, the left 9, and the bordered solve for v_th
    # was singular. Whatever path a CPU takes, the bases must have that dimension and border k.
    import scipy.sparse as sp

    from granfail.mechanics.modes import pinv_velocities

    k = sp.load_npz(__file__.rsplit("/", 1)[0] + "/data/k_near_failure_n4096.npz").tocsr()
    # 9 orthonormal vectors under the cut on each side make the null dimension at least 9; the
    # bordered matrix on them being nonsingular (its solve checks its pivots) makes it at most 9.
    # (The whole spectrum may refuse the ninth value on some kernels: after the second projection
    # its residual bound can reach across the cut, as under Core2, which is the driver's check.)
    ns = null_spaces(to_mat(k))
    assert ns.dim == 9
    cut = ns.null_rtol * ns.sigma_max
    assert np.linalg.norm(k @ ns.right, axis=0).max() < cut
    assert np.linalg.norm(k.T @ ns.left, axis=0).max() < cut
    f = np.random.default_rng(5).standard_normal(k.shape[0])
    res = pinv_velocities(k, f, null_vectors=ns.right, left_null_vectors=ns.left, method="bordered")
    assert res.converged


def test_the_pseudoinverse_from_the_null_spaces_factorisation(case):
    # A^+ f = P_R G P_L f from the factorisation that found the null spaces (G a generalised
    # inverse). Against LAPACK's pseudoinverse x_ref on the known-null matrix: both are accepted
    # at residuals r and r_ref; x lies off the computed right null basis N, x_ref off the exact
    # one, so |x - x_ref| <= (|r| + |r_ref|) / sigma_r + sin(N, Z) |x|, sigma_r the smallest
    # nonzero singular value.
    a, dense, Z, L, sv = case
    f = np.random.default_rng(7).standard_normal(a.shape[0])
    _, x_ref = dense_spectrum_and_pinv(dense, f, 5)
    y = f - L @ (L.T @ f)
    r_ref = np.linalg.norm(dense @ x_ref - y)
    sigma_r = sv[-D - 1]
    ns = null_spaces(to_mat(a), rhs=f)
    res = smallest_singular_triplets(to_mat(a), nsv=5, rhs=f)
    for x, N in ((ns.pinv, ns.right), (res.pinv, res.right[:, :res.null_dim])):
        assert x is not None
        r = np.linalg.norm(dense @ x - y)
        assert r <= 1e-8 * np.linalg.norm(f)                       # the acceptance bound
        assert np.linalg.norm(N.T @ x) <= 10 * EPS * D * np.linalg.norm(x)
        assert np.linalg.norm(x - x_ref) <= (r + r_ref) / sigma_r + subspace_gap(N, Z) * np.linalg.norm(x)
    with pytest.raises(ValueError, match="rhs has shape"):
        null_spaces(to_mat(a), rhs=f[:-1])


def test_the_pseudoinverse_of_a_near_failure_k_from_its_factorisation():
    # on the near-failure N = 4096 k (11521 DOFs, 9 null values): the residual within the
    # acceptance bound and the solution off the right null space, as the bordered solve's
    import scipy.sparse as sp

    k = sp.load_npz(__file__.rsplit("/", 1)[0] + "/data/k_near_failure_n4096.npz").tocsr()
    f = np.random.default_rng(7).standard_normal(k.shape[0])
    ns = null_spaces(to_mat(k), rhs=f)
    assert ns.pinv is not None and ns.dim == 9
    y = f - ns.left @ (ns.left.T @ f)
    assert np.linalg.norm(k @ ns.pinv - y) <= 1e-8 * np.linalg.norm(f)
    assert np.linalg.norm(ns.right.T @ ns.pinv) <= 10 * EPS * ns.dim * np.linalg.norm(ns.pinv)


def test_an_extra_direction_on_one_side_beyond_the_pivots(case, monkeypatch):
    # one side reports a direction more than the other and than MUMPS's count: a singular value at
    # the cut, or a pivot MUMPS missed. The null spaces alone cannot tell and fall back; the whole
    # spectrum keeps the smaller side's count, the larger side giving up its direction of largest
    # |A^T q|, and the result is still the exact null space (in the case the patch makes, the extra
    # direction is off the null space)
    a, dense, Z, L, sv = case
    orig = LuPinv._null_basis

    def extra_left(self, transpose, seed, refine=None):
        N, s, refined = orig(self, transpose, seed, refine)
        if not transpose:
            return N, s, refined
        w = np.random.default_rng(9).standard_normal(N.shape[0])
        w -= N @ (N.T @ w)
        return (np.column_stack([N, w / np.linalg.norm(w)]), np.append(s, 0.99 * self.knobs.null_rtol * self.smax),
                refined)

    monkeypatch.setattr(LuPinv, "_null_basis", extra_left)
    res = smallest_singular_triplets(to_mat(a), nsv=5, method="lu_pinv")
    assert res.details.get("null_trimmed") == 1 and res.null_dim == D
    assert subspace_gap(L, res.left[:, :D]) <= _wedin(dense, res.left[:, :D], sv, True) + 1e-9
    ns = null_spaces(to_mat(a))   # strict: refuses, and answers with the whole spectrum's null part
    assert ns.method == "the null part of lu_pinv" and ns.dim == D
    assert subspace_gap(L, ns.left) <= _wedin(dense, ns.left, sv, True) + 1e-9
