"""Every method of granfail.spectrum on a nonsymmetric sparse matrix whose null
space is known exactly and is larger than the request, and sigma_max_estimate
against LAPACK.

The matrix is ``A = M C`` in integers: M sparse, nonsymmetric and strictly
diagonally dominant by rows (hence nonsingular), C the identity except that
each of d chosen columns is replaced by an integer combination of two kept
columns. So ``z_j = e_j - c_1 e_a - c_2 e_b`` satisfies ``A z_j = 0`` exactly
(every product is an integer below 2^53, so exact in floating point too), the
z_j are independent (each holds the only e_j of its column j), and rank(A) =
rank(C) = n - d: the null dimension is d by construction. Tolerances are the
bounds B1-B5 of the granfail.spectrum docstring (the helpers of
test_spectrum.py).
"""
import warnings

import numpy as np
import pytest
import scipy.sparse as sp

from granfail.contacts import contact_network
from granfail.params import SceneParams
from granfail.protocols import PreparationProtocol, prepare
from granfail.spectrum import METHODS, SpectrumError, dense_singular_triplets, sigma_max_estimate, \
    smallest_singular_triplets
from granfail.stiffness import assemble_coo, dof_map
from test_spectrum import EPS, Bounds, assert_values, sine, subspace_gap, to_mat

N, D, NSV = 90, 12, 5          # the null dimension D exceeds the request NSV
SLEPC_SVD = [m for m in METHODS if m.startswith("svd_")]


def known_null_matrix(n=N, d=D, seed=7):
    """(A as CSR, exact right null basis (n, d)) for ``A = M C`` of the module docstring."""
    rng = np.random.default_rng(seed)
    off = sp.random(n, n, density=5.0 / n, random_state=seed,
                    data_rvs=lambda k: rng.integers(1, 4, size=k) * rng.choice([-1, 1], size=k)).tocoo()
    offdiag = off.row != off.col
    off = sp.csr_matrix((off.data[offdiag], (off.row[offdiag], off.col[offdiag])), shape=(n, n))
    diag = np.asarray(abs(off).sum(axis=1)).ravel() + 1.0 + rng.integers(0, 3, size=n)
    M = (off + sp.diags(diag)).tocsr()
    dep = np.sort(rng.choice(n, size=d, replace=False))
    keep = np.setdiff1d(np.arange(n), dep)
    C = sp.identity(n, format="lil")
    Z = np.zeros((n, d))
    for col, j in enumerate(dep):
        a, b = rng.choice(keep, size=2, replace=False)
        c1, c2 = rng.choice([-2, -1, 1, 3], size=2)
        C[j, j] = 0.0
        C[a, j], C[b, j] = c1, c2
        Z[[j, a, b], col] = 1.0, -c1, -c2
    A = (M @ C.tocsr()).tocsr()
    assert np.all(A.data == np.round(A.data)) and abs(A).max() < 2 ** 40    # integers: exact products
    return A, Z


@pytest.fixture(scope="module")
def known():
    a, Z = known_null_matrix()
    dense = a.toarray()
    assert np.array_equal(dense @ Z, np.zeros_like(Z))                        # exact null vectors
    assert abs(dense - dense.T).max() > 0                                     # nonsymmetric
    sv = np.linalg.svd(dense, compute_uv=False)
    ref = dense_singular_triplets(dense, NSV)
    # the exact count shows in LAPACK's values: d of them at rounding level, the next far above the
    # threshold, so the test of the null dimension below is a test of the method, not of the threshold
    assert ref.null_dim == D and np.sort(sv)[D] > 1e3 * ref.null_rtol * sv[0]
    return a, Z, sv, ref


def check_result(a, Z, sv, ref, res):
    """B1-B5 for a result on the known matrix; its null group against the exact basis Z."""
    b, bref = Bounds(a, res, sv), Bounds(a, ref, sv)
    exact = np.sort(sv)
    cut = res.null_rtol * res.sigma_max
    b.check_residuals()                                                       # B1
    # the request grows until the largest returned value is not null: never capped by nsv
    assert len(res.values) >= NSV and res.values[-1] >= cut
    # B2: every value within its bound of an exact one
    for i in range(len(res.values)):
        assert np.abs(exact - res.values[i]).min() <= b.value(i), i
    g = res.null_dim
    # B4: a value counted as null is within its residual of an exact value, and the exact nonzero
    # ones are all above 1e3 times the threshold: it is one of the D exact zeros. When every residual
    # is below the threshold, B2 also keeps each of the D smallest (zero) values below it: the count is exact
    assert g <= D
    if b.rho.max() < cut:
        assert g == D
    # B3 for the computed null group against the exact null space (Wedin: the gap is from the largest
    # value of the group to the first exact nonzero value); the left one against LAPACK's
    delta = exact[D] - res.values[:g].max() - b.fl
    wedin = np.sqrt(np.sum(b.r1[:g] ** 2 + b.r2[:g] ** 2)) / delta + b.angle_fl
    assert subspace_gap(Z, res.right[:, :g]) <= wedin
    assert subspace_gap(ref.left[:, :D], res.left[:, :g]) <= wedin + bref.group(D)
    if g == D:
        # the nonzero triplets are the smallest ones: LAPACK's, value by value (B2) and vector by vector (B3)
        k = min(len(res.values), len(ref.values))
        assert_values(b, bref, range(D, k))
        for i in range(D, k):
            assert sine(res.right[:, i], ref.right[:, i]) <= b.vector(i) + bref.vector(i)
            assert sine(res.left[:, i], ref.left[:, i]) <= b.vector(i) + bref.vector(i)
    # B5: right vectors orthonormal; left ones within each group, up to r2_g / sigma_i across
    m = len(res.values)
    assert np.abs(res.right.T @ res.right - np.eye(m)).max() <= b.angle_fl
    G = np.abs(res.left.T @ res.left - np.eye(m))
    assert G[:g, :g].max() <= b.angle_fl and G[g:, g:].max() <= b.angle_fl
    assert G[:g, g:].max() <= (b.r2[:g, None] / res.values[None, g:]).max() + b.angle_fl


@pytest.mark.parametrize("method", ["auto", "lu_pinv", "cross_sinvert", "cyclic_sinvert"])
def test_method_on_a_nonsymmetric_matrix_with_a_known_null_space(known, method):
    a, Z, sv, ref = known
    res = smallest_singular_triplets(to_mat(a), NSV, method=method)
    assert res.method == ("lu_pinv" if method == "auto" else method) or "fallback" in res.details
    check_result(a, Z, sv, ref, res)


@pytest.mark.parametrize("method", SLEPC_SVD)
def test_slepc_svd_methods_fail_loudly_or_meet_the_bounds(known, method):
    # the naive configurations are not expected to succeed; what the package promises is that their
    # failures show as exceptions: a returned answer meets the bounds like any other (svd_trlanczos,
    # which stops after 2 of the 12 null triplets, is caught by the MUMPS null-pivot comparison)
    a, Z, sv, ref = known
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        try:
            res = smallest_singular_triplets(to_mat(a), NSV, method=method)
        except SpectrumError:
            return
    check_result(a, Z, sv, ref, res)


@pytest.mark.parametrize("n, seed", [(16, 0), (64, 3)])
def test_sigma_max_estimate_against_lapack(n, seed):
    # its docstring: a lower bound, typically within 1 % (here: the stiffness matrices it is used on,
    # and the known matrix above)
    params = SceneParams(n=n, seed=seed)
    state, _ = prepare(params, PreparationProtocol(compress_time=6.0, settle_time=6.0))
    net = contact_network(state)
    k, kg = assemble_coo(net, params.contact, dof_map(net))
    mats = [k.tocsr(), (k + kg).tocsr(), known_null_matrix()[0]]
    for a in mats:
        s = np.linalg.svd(a.toarray(), compute_uv=False)[0]
        est = sigma_max_estimate(to_mat(a))
        assert est <= s * (1 + a.shape[0] * EPS)                              # lower bound, up to rounding
        assert est >= 0.99 * s                                                # within 1 %


def test_mat_solve_transpose_is_the_transposed_block_solve():
    """The block solve with G^T (MUMPS ICNTL(9) for one call) equals A^T X = B
    to the accuracy of the LU (backward stable: residual ~ eps |A| |X|), and
    leaves the factor solving with A afterwards."""

    from granfail.petsc import mat_solve, mumps_lu
    from granfail.stiffness import csr_to_petsc
    n = 120
    a = (sp.random(n, n, density=0.05, random_state=3) + 4 * sp.eye(n)).tocsr()
    A = csr_to_petsc(a)
    ksp, F = mumps_lu(A, "granfail_test_mst_", 1e-12, None)
    ksp.setUp()
    X = np.random.default_rng(5).standard_normal((n, 7))
    comm = A.getComm().tompi4py()
    tol = 100 * np.finfo(float).eps * abs(a).sum(axis=1).max() * n
    Yt = mat_solve(F, X, 0, n, comm, A.getComm(), transpose=True)
    assert np.abs(a.T @ Yt - X).max() <= tol * np.abs(Yt).max()
    Y = mat_solve(F, X, 0, n, comm, A.getComm())
    assert np.abs(a @ Y - X).max() <= tol * np.abs(Y).max()
    ksp.destroy()
    A.destroy()


@pytest.fixture(scope="module")
def known_symmetric(known):
    """``A^T A`` of the known matrix: symmetric, semi-definite, integer (exact), the same null space Z."""
    a, Z, _, _ = known
    s = (a.T @ a).tocsr()
    dense = s.toarray()
    assert np.array_equal(dense, dense.T) and abs(dense).max() < 2 ** 52
    assert np.array_equal(dense @ Z, np.zeros_like(Z))
    sv = np.linalg.svd(dense, compute_uv=False)
    ref = dense_singular_triplets(dense, NSV)
    assert ref.null_dim == D and np.sort(sv)[D] > 1e3 * ref.null_rtol * sv[0]
    return s, Z, sv, ref


@pytest.mark.parametrize("ldlt", ["true", "false"])
def test_lu_pinv_on_a_symmetric_matrix_factored_as_ldlt_or_lu(known_symmetric, ldlt):
    """A symmetric A is factored as L D L^T by default (half the factor storage), or as LU on request;
    either meets the same bounds, and a nonsymmetric A is factored as LU whatever the option says."""
    from test_spectrum import petsc_options
    a, Z, sv, ref = known_symmetric
    with petsc_options(granfail_svd_pinv_ldlt=ldlt):
        res = smallest_singular_triplets(to_mat(a), NSV, method="lu_pinv")
    assert res.details["factorisation"] == ("ldlt" if ldlt == "true" else "lu")
    check_result(a, Z, sv, ref, res)


@pytest.mark.parametrize("order", [None, "0"])
def test_lu_pinv_mumps_ordering_default_and_override(known, order):
    """The factorisation uses MUMPS's AMF ordering (MUMPS_ORDERING) unless the options database asks
    for another (here AMD, ICNTL(7) = 0); either meets the bounds."""
    from test_spectrum import petsc_options
    from granfail.petsc import MUMPS_ORDERING
    a, Z, sv, ref = known
    with petsc_options(**({} if order is None else {"granfail_svd_pinv_mat_mumps_icntl_7": order})):
        res = smallest_singular_triplets(to_mat(a), NSV, method="lu_pinv")
    assert res.details["ordering"] == (MUMPS_ORDERING if order is None else int(order))
    check_result(a, Z, sv, ref, res)


@pytest.mark.parametrize("block", [0, 1, 3, 12])
def test_lu_pinv_block_krylov_of_any_width(known_symmetric, block):
    """Step 4's block Krylov meets the bounds with a block narrower than the values wanted (1 and 3:
    block Lanczos still converges to every extreme eigenvalue), the automatic width (0: half of them,
    at least 4) and a wider one; the width comes from the caller's ``parameters``."""
    a, Z, sv, ref = known_symmetric
    res = smallest_singular_triplets(to_mat(a), NSV, method="lu_pinv", parameters={"pinv_block_size": block})
    want = NSV - D + 2
    assert res.details["block_size"] == (block or max(4, -(-want // 2)))
    check_result(a, Z, sv, ref, res)


def test_lu_pinv_factors_a_nonsymmetric_matrix_as_lu(known):
    from test_spectrum import petsc_options
    a, Z, sv, ref = known
    with petsc_options(granfail_svd_pinv_ldlt="true"):
        res = smallest_singular_triplets(to_mat(a), NSV, method="lu_pinv")
    assert res.details["factorisation"] == "lu"


def test_mumps_setup_applies_the_ordering_and_leaves_the_database_clean():
    """On a 2D Laplacian of 14400 unknowns MUMPS's automatic choice is PORD with this build; the
    factorisations here use MUMPS_ORDERING (AMF), through an options entry that exists only during
    the set-up, and a user's entry under the prefix wins."""
    import scipy.sparse as sps
    from granfail._petsc import PETSc
    from granfail.petsc import MUMPS_ORDERING, mumps_lu, mumps_setup, release
    from granfail.stiffness import csr_to_petsc
    m = 120
    t = sps.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(m, m))
    lap = (sps.kron(t, sps.eye(m)) + sps.kron(sps.eye(m), t)).tocsr()
    A = csr_to_petsc(lap, PETSc.COMM_WORLD)
    db = PETSc.Options()
    for user, want in ((None, MUMPS_ORDERING), ("0", 0)):
        if user is not None:
            db.setValue("granfail_t_mat_mumps_icntl_7", user)
        try:
            ksp, F = mumps_lu(A, "granfail_t_", 1e-8)
            mumps_setup(ksp)
            assert F.getMumpsInfog(7) == want
            F = None
            release(ksp)
        finally:
            if user is not None:
                db.delValue("granfail_t_mat_mumps_icntl_7")
        assert not db.hasName("granfail_t_mat_mumps_icntl_7")
