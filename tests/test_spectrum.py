"""Smallest singular triplets (granfail.spectrum) against LAPACK and known answers."""
import contextlib
import warnings

import numpy as np
import pytest
import scipy.sparse as sp

from granfail._petsc import PETSc
from granfail.contacts import contact_network, is_sliding
from granfail.params import SceneParams
from granfail.protocols import LoadingProtocol, PreparationProtocol, load, prepare
from granfail.spectrum import (NULL_RTOL, METHODS, SpectrumError, dense_singular_triplets,
                               smallest_singular_triplets)
from granfail.stiffness import assemble_coo, csr_to_petsc, dof_map

SHORT_PREP = PreparationProtocol(compress_time=6.0, settle_time=6.0)
ROBUST = ["cross_sinvert", "lu_pinv"]  # the two configurations offered as reliable


@contextlib.contextmanager
def petsc_options(**values):
    """Entries of the PETSc options database for the duration of a test."""
    opts = PETSc.Options()
    for k, v in values.items():
        opts.setValue(k, v)
    try:
        yield
    finally:
        for k in values:
            opts.delValue(k)


def subspace_gap(X, Y):
    """Largest sine of the principal angles between span(X) and span(Y)."""
    qx, _ = np.linalg.qr(X)
    qy, _ = np.linalg.qr(Y)
    # |(I - Qx Qx^T) Qy|_2, not sqrt(1 - cos^2), which cannot resolve angles below 1e-8
    return float(np.linalg.norm(qy - qx @ (qx.T @ qy), 2))


def to_mat(a):
    return csr_to_petsc(sp.csr_matrix(a))


@pytest.fixture(scope="module")
def dem_matrices():
    """k and k_tot of prepared packings (sticking) and of a loaded one (some contacts sliding)."""
    out = {}
    for n, seed in ((64, 3), (256, 4)):
        params = SceneParams(n=n, seed=seed)
        state, _ = prepare(params, SHORT_PREP)
        net = contact_network(state)
        k, kg = assemble_coo(net, params.contact, dof_map(net))
        out[f"k{n}"] = k.tocsr()
        out[f"ktot{n}"] = (k + kg).tocsr()
        if n == 64:
            load(state, params, LoadingProtocol(t_max=60.0, smooth_time=5.0, snapshot_interval=1e3))
            net = contact_network(state)
            assert np.count_nonzero(is_sliding(net.status)) + len(net.wall_grain) > 0
            k, kg = assemble_coo(net, params.contact, dof_map(net))
            out["kload64"] = k.tocsr()
            out["ktotload64"] = (k + kg).tocsr()
    return out


@pytest.mark.parametrize("method", ROBUST)
@pytest.mark.parametrize("name", ["k64", "ktot64", "kload64", "ktotload64", "k256", "ktot256"])
def test_matches_lapack_on_dem_stiffness(dem_matrices, name, method):
    a = dem_matrices[name]
    ref = dense_singular_triplets(a.toarray(), 10)
    res = smallest_singular_triplets(to_mat(a), 10, method=method)
    assert res.null_dim == ref.null_dim >= 1
    assert res.null_dim_mumps == res.null_dim and res.null_dim_agrees
    nz = slice(ref.null_dim, len(ref.values))
    np.testing.assert_allclose(res.values[nz], ref.values[nz], rtol=1e-8)
    assert res.values[:res.null_dim].max() < NULL_RTOL * ref.sigma_max
    # vectors: null subspaces agree, nonzero (simple) ones up to sign
    d = ref.null_dim
    assert subspace_gap(res.right[:, :d], ref.right[:, :d]) < 1e-6
    assert subspace_gap(res.left[:, :d], ref.left[:, :d]) < 1e-6
    for i in range(d, d + 3):
        assert abs(abs(res.right[:, i] @ ref.right[:, i]) - 1) < 1e-6
    # residuals reported and small, left vectors orthonormal
    assert res.residuals.shape == (len(res.values), 2)
    assert res.max_residual < 1e-9 * res.sigma_max
    np.testing.assert_allclose(res.left.T @ res.left, np.eye(len(res.values)), atol=1e-8)
    assert res.converged and res.wall_time > 0 and res.nsv_requested == 10
    assert res.solver.startswith(method) and res.method == method


def test_nonsymmetric_stiffness_is_exercised(dem_matrices):
    # guards the test above: k_tot and a loaded k must use the A A^T path, not the symmetric shortcut
    for name in ("kload64", "ktotload64"):
        a = dem_matrices[name]
        assert abs(a - a.T).max() > 1e-6 * abs(a).max()


@pytest.mark.parametrize("method", ROBUST)
def test_diagonal_with_repeated_zeros(method):
    d = np.array([0.0, 3.0, 0.0, 1.0, 0.0, 2.0, 5.0, 4.0] + list(np.arange(6.0, 30.0)))
    res = smallest_singular_triplets(to_mat(np.diag(d)), 5, method=method)
    assert res.null_dim == 3
    np.testing.assert_allclose(res.values[3:5], [1.0, 2.0], rtol=1e-12)
    null = np.zeros((d.size, 3))
    null[[0, 2, 4], [0, 1, 2]] = 1.0
    assert subspace_gap(res.right[:, :3], null) < 1e-10
    assert subspace_gap(res.left[:, :3], null) < 1e-10


def _known_svd(n, values, seed):
    rng = np.random.default_rng(seed)
    q1, _ = np.linalg.qr(rng.normal(size=(n, n)))
    q2, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (q1 * values) @ q2.T, q1, q2


@pytest.mark.parametrize("method", ROBUST)
def test_nonsymmetric_with_null_space_of_dimension_five(method):
    n = 60
    s = np.concatenate([np.zeros(5), np.geomspace(1e-3, 1.0, n - 5)]) * 7.0
    a, q1, q2 = _known_svd(n, s, 1)
    res = smallest_singular_triplets(to_mat(a), 8, method=method)
    assert res.null_dim == 5
    np.testing.assert_allclose(res.values[5:8], s[5:8], rtol=1e-8)
    assert subspace_gap(res.right[:, :5], q2[:, :5]) < 1e-8
    assert subspace_gap(res.left[:, :5], q1[:, :5]) < 1e-8
    for i in range(5, 8):
        assert abs(abs(res.right[:, i] @ q2[:, i]) - 1) < 1e-8
        assert abs(abs(res.left[:, i] @ q1[:, i]) - 1) < 1e-8


@pytest.mark.parametrize("method", ROBUST)
def test_nearly_singular_is_not_null(method):
    n = 60
    s = np.concatenate([[0.0, 0.0, 1e-7], np.geomspace(1e-3, 1.0, n - 3)]) * 50.0
    a, q1, q2 = _known_svd(n, s, 2)
    res = smallest_singular_triplets(to_mat(a), 6, method=method)
    ref = dense_singular_triplets(a, 6)
    assert res.null_dim == ref.null_dim == 2
    assert res.values[2] == pytest.approx(s[2], rel=1e-6)
    assert abs(abs(res.right[:, 2] @ q2[:, 2]) - 1) < 1e-6


@pytest.mark.parametrize("method", ROBUST)
def test_null_space_larger_than_request_grows(method):
    d = np.concatenate([np.zeros(13), np.arange(1.0, 40.0)])
    res = smallest_singular_triplets(to_mat(np.diag(d[::-1].copy())), 4, method=method)
    # the request (4) is smaller than the null space (13): the answer is not capped by it
    assert res.null_dim == 13
    assert len(res.values) >= 14 and res.values[13] == pytest.approx(1.0, rel=1e-12)


def test_null_threshold_from_options_database():
    d = np.array([0.0, 1e-6, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    a = to_mat(np.diag(d))
    assert smallest_singular_triplets(a, 3).null_dim == 1
    with petsc_options(granfail_svd_null_rtol="1e-5"):
        assert smallest_singular_triplets(a, 3).null_dim == 2


def test_non_convergence_raises(dem_matrices):
    a = to_mat(dem_matrices["k256"])
    eps_limits = dict(granfail_svd_eps_max_it="1", granfail_svd_eps_tol="1e-16", granfail_svd_eps_ncv="12")
    with petsc_options(**eps_limits):
        with pytest.raises(SpectrumError, match="eps_converged_reason"):
            smallest_singular_triplets(a, 10, method="cross_sinvert")
    with petsc_options(granfail_svd_pinv_svd_max_it="1", granfail_svd_pinv_svd_ncv="12"):
        with pytest.raises(SpectrumError, match="pinv_svd_converged_reason"):
            smallest_singular_triplets(a, 10, method="lu_pinv")
        # the default falls back to cross_sinvert, and raises only when that fails too
        res = smallest_singular_triplets(a, 10)
        assert res.method == "cross_sinvert" and "lu_pinv failed" in res.details["fallback"]
        with petsc_options(**eps_limits):
            with pytest.raises(SpectrumError, match="cross_sinvert failed too"):
                smallest_singular_triplets(a, 10)
    with petsc_options(granfail_svd_svd_max_it="3"):
        with pytest.raises(SpectrumError, match="converged"):
            smallest_singular_triplets(a, 10, method="svd_trlanczos")


def test_unknown_method_is_a_clear_error(dem_matrices):
    a = to_mat(dem_matrices["k64"])
    with pytest.raises(ValueError, match="unknown singular-value method 'nope'.*cross_sinvert"):
        smallest_singular_triplets(a, 4, method="nope")
    with petsc_options(granfail_svd_method="bogus"):
        with pytest.raises(ValueError, match="'bogus'"):
            smallest_singular_triplets(a, 4)


def test_unused_option_warns():
    a = to_mat(np.diag(np.arange(0.0, 10.0)))
    with petsc_options(granfail_svd_eps_tolerance_typo="1"):
        with pytest.warns(RuntimeWarning, match="granfail_svd_eps_tolerance_typo"):
            smallest_singular_triplets(a, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        smallest_singular_triplets(a, 3)


def test_user_option_reaches_the_solver():
    # MUMPS is the default factorisation; the user can select PETSc's own Cholesky
    a = to_mat(np.diag(np.arange(0.0, 12.0)))
    with petsc_options(granfail_svd_st_pc_factor_mat_solver_type="petsc"):
        res = smallest_singular_triplets(a, 3, mumps_check=False, method="cross_sinvert")
    assert res.options["st_pc_factor_mat_solver_type"] == "petsc"
    assert res.null_dim == 1 and res.null_dim_mumps is None


def test_cyclic_method_on_dem(dem_matrices):
    a = dem_matrices["ktotload64"]
    ref = dense_singular_triplets(a.toarray(), 6)
    res = smallest_singular_triplets(to_mat(a), 6, method="cyclic_sinvert")
    assert res.null_dim == ref.null_dim
    np.testing.assert_allclose(res.values[ref.null_dim:6], ref.values[ref.null_dim:6], rtol=1e-8)


def test_shift_zero_naive_method_is_not_silently_returned(dem_matrices):
    # SLEPc's cross solver with sinvert at target 0 factors a singular matrix: whatever
    # happens, it must either raise or agree with LAPACK, never return a wrong null count
    a = dem_matrices["k64"]
    ref = dense_singular_triplets(a.toarray(), 6)
    try:
        res = smallest_singular_triplets(to_mat(a), 6, method="svd_cross_sinvert0")
    except SpectrumError:
        return
    assert res.null_dim == ref.null_dim


def test_dense_reference_shape_and_errors():
    a = np.diag([0.0, 2.0, 1.0])
    res = dense_singular_triplets(a, 2)
    np.testing.assert_allclose(res.values, [0.0, 1.0])
    assert res.null_dim == 1 and res.right.shape == (3, 2)
    with pytest.raises(ValueError, match="square"):
        dense_singular_triplets(np.ones((2, 3)), 1)
    with pytest.raises(ValueError, match="nsv"):
        smallest_singular_triplets(to_mat(a), 0)


def test_lu_pinv_refuses_a_wrong_null_pivot_count():
    # a pivot threshold far above sigma_min / sigma_max makes MUMPS fix a non-null pivot;
    # the factorisation is then no generalised inverse, which must be detected, not returned
    n = 60
    s = np.concatenate([[0.0, 0.0, 1e-7], np.geomspace(1e-3, 1.0, n - 3)]) * 50.0
    a, _, _ = _known_svd(n, s, 2)
    with petsc_options(granfail_svd_mumps_null_rtol="1e-4"):
        with pytest.raises(SpectrumError, match="not a generalised inverse"):
            smallest_singular_triplets(to_mat(a), 6, method="lu_pinv")


def test_mumps_disagreement_is_flagged_not_hidden(dem_matrices):
    # with a threshold below rounding, MUMPS counts no null pivots: the result says so
    a = to_mat(dem_matrices["k64"])
    with petsc_options(granfail_svd_mumps_null_rtol="1e-18"):
        res = smallest_singular_triplets(a, 6)
    assert res.null_dim >= 1 and res.null_dim_mumps == 0 and res.null_dim_agrees is False


def test_all_methods_listed():
    assert {"cross_sinvert", "lu_pinv", "cyclic_sinvert", "svd_cross", "svd_trlanczos"} <= set(METHODS)


def test_bench_svd_small_run_and_bad_input(tmp_path, capsys):
    import json

    from granfail.bench_svd import main

    out = tmp_path / "svd.json"
    rc = main(["--n-list", "16", "--repeat", "1", "--methods", "dense,lu_pinv,cross_sinvert,svd_cross_sinvert0",
               "--out", str(out), "--cache-dir", str(tmp_path / "cache"), "--no-chart"])
    assert rc == 0
    doc = json.loads(out.read_text())
    (size,) = doc["sizes"]
    methods = size["methods"]
    assert methods["dense"]["reference"] == "self"
    for name in ("lu_pinv", "cross_sinvert"):
        assert methods[name]["status"] == "ok" and methods[name]["null_dim"] == methods["dense"]["null_dim"]
    assert methods["svd_cross_sinvert0"]["status"] == "FAIL"  # factors a singular matrix
    assert size["lu_time"] > 0 and size["assembly_time"] > 0
    assert "lu_pinv" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["--n-list", "sixteen", "--out", str(tmp_path / "bad.json")])
    with pytest.raises(SystemExit):
        main(["--methods", "nope", "--out", str(tmp_path / "bad.json")])
    assert not (tmp_path / "bad.json").exists()
