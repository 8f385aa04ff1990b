"""Hill's condition and the second-order work along the quasi-static path, and the compliance
(measures (a) and (c) of docs/method/large-n.md)."""
from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .common import (_EPS, _bordered_lu, _csr, _dense, admissible_basis,
                     annihilated_subspace, constraint_basis, symmetric_part)

#: DOFs up to which :func:`hill_spectrum` uses LAPACK (the compression and eigh cost O(n^3))
HILL_LAPACK_MAX_DOFS = 1200


@dataclass
class HillResult:
    """The smallest eigenvalues of the symmetric part of a stiffness on the
    admissible subspace (see :func:`hill_spectrum`).

    ``values`` ascending; ``vectors`` (n, m) their unit eigenvectors in the
    full DOF space (orthogonal to the removed basis); ``residuals`` the
    relative residuals ``|P(S x - lam x)| / |S|_est``; ``dim`` the dimension
    of the admissible subspace (n minus the removed dimension ``n_removed``);
    ``n_negative`` the number of negative values found (all of them on the
    dense path, ``complete``; among the values found on the sparse path);
    ``n_negative_total`` the number of negative eigenvalues of the whole
    compression (dense path: counted; sparse path: from the inertia of
    :func:`hill_inertia`, None when that factorisation is not reliable);
    ``lowest_certified`` (sparse paths with ``inertia``): no eigenvalue lies
    below the shift (inertia of ``S - sigma I``), so the values returned
    are the algebraically smallest ones (dense path: True);
    ``scale`` an estimate of ``|S|`` (max row sum) to make values relative.
    """

    values: np.ndarray
    vectors: np.ndarray = field(repr=False)
    residuals: np.ndarray
    dim: int
    n_removed: int
    n_negative: int
    complete: bool
    scale: float
    method: str
    sigma: float | None = None
    n_negative_total: int | None = None
    lowest_certified: bool | None = None
    wall_time: float = 0.0

    @property
    def min_value(self) -> float:
        return float(self.values[0]) if self.values.size else math.nan

    @property
    def hill_stable(self) -> bool:
        """True when the smallest value is positive (no direction with d2W <= 0)."""
        return bool(self.values.size and self.values[0] > 0)

    def summary(self) -> dict:
        return {"lambda_min": self.min_value, "lambda_min_rel": self.min_value / self.scale if self.scale else math.nan,
                "n_negative": self.n_negative, "n_negative_total": self.n_negative_total,
                "lowest_certified": self.lowest_certified, "complete": self.complete, "hill_stable": self.hill_stable,
                "dim": self.dim, "n_removed": self.n_removed, "method": self.method,
                "max_residual": float(self.residuals.max()) if self.residuals.size else math.nan,
                "wall_time": self.wall_time}


def _neg_tol(scale: float, n: int) -> float:
    return 10.0 * n * _EPS * scale


def hill_spectrum(k_tot, remove=None, n_values: int = 6, method: str = "auto",
                  lapack_max_dofs: int = HILL_LAPACK_MAX_DOFS, sigma: float | None = None, tol: float = 1e-10,
                  symmetric: bool = False, inertia: bool = True) -> HillResult:
    """Smallest eigenvalues of ``S = (k_tot + k_tot^T) / 2`` on the complement
    of span(``remove``) (module docstring, (a)): Hill's condition holds when
    the smallest is positive.

    ``k_tot``: (n, n) scipy sparse or dense; ``symmetric=True`` says it is S
    already. ``remove``: basis (n, d) or list of blocks of the motions taken
    out (trivial motions and the right null space of k; orthonormalised here).

    Methods: ``dense`` (LAPACK eigh of ``Q^T S Q``, all values: ``complete``,
    ``n_negative`` exact); ``shift-invert`` (ARPACK eigsh on the compressed
    operator ``P S P`` with the inverse applied by one sparse LU of the
    bordered matrix ``[[S - sigma I, Z], [Z^T, 0]]``, which solves
    ``P (S - sigma) P x = P b`` for ``x perp Z``); ``lobpcg`` (scipy LOBPCG
    with ``Z`` as constraints, the bordered solve at ``sigma`` as
    preconditioner). ``auto``: dense up to ``lapack_max_dofs`` DOFs, else
    shift-invert.

    ``sigma`` (sparse paths): the shift. None chooses it below the spectrum
    so that shift-invert returns the algebraically smallest values: a
    Lanczos estimate ``theta`` of the smallest eigenvalue of the compressed
    operator (eigsh ``which='SA'``, a Ritz value, hence ``theta >=
    lambda_min``) and ``sigma = min(0, theta - 0.2 |theta|) - 1e-9 |S|``. The
    result is flagged not ``complete`` (only the ``n_values`` nearest sigma
    are known). ``inertia`` (sparse paths) adds ``n_negative_total`` from
    :func:`hill_inertia` and certifies the shift: the inertia of ``S - sigma
    I`` must show no eigenvalue below sigma (``lowest_certified``); when it
    does, an automatic sigma is lowered (``2 sigma``, up to three times).
    """
    t0 = _time.perf_counter()
    S = symmetric_part(k_tot) if not symmetric else (k_tot.tocsr() if sp.issparse(k_tot) else np.asarray(k_tot, float))
    n = S.shape[0]
    Z = constraint_basis(remove, n)
    d = Z.shape[1]
    dim = n - d
    scale = float(abs(S).sum(axis=1).max()) if sp.issparse(S) else float(np.abs(S).sum(axis=1).max())
    if method == "auto":
        method = "dense" if n <= lapack_max_dofs else "shift-invert"
    if method not in ("dense", "shift-invert", "lobpcg"):
        raise ValueError(f"method={method!r}: choose auto, dense, shift-invert or lobpcg")
    m = min(n_values, dim)
    if method == "dense" or dim <= n_values + 1:
        Q = admissible_basis(n, Z)
        Sd = _dense(S)
        A = Q.T @ (Sd @ Q)
        A = 0.5 * (A + A.T)
        w, W = np.linalg.eigh(A)
        X = Q @ W[:, :m]
        vals = w[:m]
        res = _hill_residuals(S, Z, X, vals, scale)
        neg = int(np.count_nonzero(w < -_neg_tol(scale, n)))
        return HillResult(values=vals, vectors=X, residuals=res, dim=dim, n_removed=d, n_negative=neg,
                          n_negative_total=neg, lowest_certified=True, complete=True, scale=scale, method="dense (LAPACK eigh of Q^T S Q)",
                          wall_time=_time.perf_counter() - t0)
    S = _csr(S)

    def proj(x):
        return x - Z @ (Z.T @ x) if d else x

    def compressed(x):
        x = np.asarray(x).reshape(n, -1)
        return proj(S @ proj(x))

    est = None
    if sigma is None:
        # Lanczos estimate of the smallest eigenvalue of P S P + 2|S| (I - P): the removed
        # directions are lifted above the spectrum so they are never the smallest
        lift = 2.0 * scale
        op = spla.LinearOperator((n, n), matvec=lambda x: (compressed(x) + lift * (x.reshape(n, -1) - proj(x.reshape(n, -1)))).ravel(),
                                 matmat=lambda X: compressed(X) + lift * (X - proj(X)), dtype=float)
        try:
            theta = spla.eigsh(op, k=1, which="SA", tol=1e-3, ncv=min(n, 40), maxiter=max(200, n // 4),
                               return_eigenvectors=False)
            est = float(theta[0])
        except spla.ArpackNoConvergence as e:
            est = float(np.min(e.eigenvalues)) if len(e.eigenvalues) else 0.0
        sigma = min(0.0, est - 0.2 * abs(est)) - 1e-9 * scale
    auto_sigma = est is not None
    below = None
    for attempt in range(4):
        if inertia:
            below = hill_inertia(S, Z, symmetric=True, shift=sigma)[0]
            if auto_sigma and below and attempt < 3:
                sigma = 2.0 * sigma - 1e-6 * scale     # the Lanczos estimate missed the bottom: go lower
                continue
        break
    lu, _, _ = _bordered_lu(S - sigma * sp.identity(n, format="csr"), Z, Z, np.zeros((d, d)), "hill_spectrum")

    def solve(b):
        b = np.asarray(b, float).reshape(n, -1)
        rhs = np.vstack([proj(b), np.zeros((d, b.shape[1]))])
        x = lu.solve(rhs)[:n]
        return proj(x)

    if method == "shift-invert":
        opinv = spla.LinearOperator((n, n), matvec=lambda b: solve(b).ravel(), matmat=solve, dtype=float)
        A = spla.LinearOperator((n, n), matvec=lambda x: compressed(x).ravel(), matmat=compressed, dtype=float)
        vals, X = spla.eigsh(A, k=m, sigma=sigma, which="LM", OPinv=opinv, tol=tol,
                             ncv=min(n, max(2 * m + 1, 20)))
        how = f"shift-invert eigsh, bordered SuperLU at sigma={sigma:.4g}"
    else:
        A = spla.LinearOperator((n, n), matvec=lambda x: compressed(x).ravel(), matmat=compressed, dtype=float)
        prec = spla.LinearOperator((n, n), matvec=lambda b: solve(b).ravel(), matmat=solve, dtype=float)
        rng = np.random.Generator(np.random.PCG64(0))
        X0 = proj(rng.standard_normal((n, m)))
        vals, X = spla.lobpcg(A, X0, M=prec, Y=Z if d else None, largest=False, tol=max(tol, 1e-8) * scale,
                              maxiter=500)
        how = f"LOBPCG, bordered SuperLU preconditioner at sigma={sigma:.4g}"
    X = proj(X)
    X /= np.linalg.norm(X, axis=0)
    vals = np.einsum("ij,ij->j", X, S @ X)        # Rayleigh quotients of the unit vectors
    order = np.argsort(vals)
    vals, X = vals[order], X[:, order]
    res = _hill_residuals(S, Z, X, vals, scale)
    if est is not None:
        how += f" (Lanczos estimate {est:.4g})"
    total = hill_inertia(S, Z, symmetric=True)[0] if inertia else None
    return HillResult(values=vals, vectors=X, residuals=res, dim=dim, n_removed=d,
                      n_negative=int(np.count_nonzero(vals < -_neg_tol(scale, n))), complete=False, scale=scale,
                      method=how, sigma=float(sigma), n_negative_total=total,
                      lowest_certified=None if below is None else below == 0, wall_time=_time.perf_counter() - t0)


def hill_inertia(k_tot, remove=None, symmetric: bool = False, tau_rtol: float = 1e-9,
                 null_rtol: float = 1e-9, shift: float = 0.0) -> tuple[int | None, dict]:
    """Number of negative eigenvalues of ``S = (k_tot + k_tot^T) / 2`` on the
    complement of span(``remove``), from Sylvester's law of inertia, without
    computing eigenvalues (sparse; the count of independent directions of
    negative second-order work, the dimension of the set of "unstable
    directions" of Nicot and Darve in the DOF space).

    The removed span is split (:func:`annihilated_subspace`) into the part N0
    that S annihilates (rigid translations: ``S N0 = 0``, an invariant
    subspace) and the rest Zm (mechanisms of k, which S does not leave
    invariant). With ``A = S + tau I``, ``tau = tau_rtol |S|`` (N0 then counts
    as positive), the bordered matrix ``B = [[A, Zm], [Zm^T, 0]]`` has

        In(B) = In(Q^T A Q) + (dm, dm, 0)          (Q a basis of Zm^perp)

    (the inertia theorem for bordered matrices; Chabrillac and Crouzeix,
    Linear Algebra Appl. 63, 283 (1984)) and, by Haynsworth's inertia
    additivity, ``In(B) = In(A) + In(-Zm^T A^-1 Zm)``. Hence

        n_neg(Q^T A Q) = n_neg(A) + n_pos(Zm^T A^-1 Zm) - dm.

    ``n_neg(A)`` is read off the pivots of an ``L D L^T``, obtained as
    SuperLU's LU with a symmetric ordering and diagonal pivoting (``U = D
    L^T``); when SuperLU had to pivot off the diagonal (row and column
    permutations differ) the pivots do not give the inertia and None is
    returned. Eigenvalues in ``(-tau, 0)`` count as positive. With ``shift``
    the count is of the eigenvalues below ``shift`` (S replaced by ``S - shift
    I``; N0 is still left out). Returns ``(count, info)``.
    """
    S = _csr(k_tot if symmetric else symmetric_part(_csr(k_tot)))
    n = S.shape[0]
    Z = constraint_basis(remove, n)
    scale = float(abs(S).sum(axis=1).max())
    tau = tau_rtol * scale
    info = {"tau": tau}
    N0, Zm = annihilated_subspace(S, Z, null_rtol)
    info["n_invariant"] = int(N0.shape[1])
    dm = Zm.shape[1]
    info["n_border"] = dm
    A = (S + (tau - shift) * sp.identity(n, format="csr")).tocsc()
    try:
        lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    except RuntimeError as e:
        info["why"] = f"singular: {e}"
        return None, info
    if not np.array_equal(lu.perm_r, lu.perm_c):
        info["why"] = "SuperLU pivoted off the diagonal: no LDL^T"
        return None, info
    piv = lu.U.diagonal()
    info["min_abs_pivot"] = float(np.abs(piv).min())
    neg = int(np.count_nonzero(piv < 0))
    if tau - shift < 0:
        neg -= int(N0.shape[1])          # N0 (eigenvalue tau - shift of A) is removed, not counted
    if dm:
        G = Zm.T @ lu.solve(Zm)
        g = np.linalg.eigvalsh(0.5 * (G + G.T))
        neg += int(np.count_nonzero(g > 0)) - dm
        info["schur_eigenvalues"] = g.tolist()
    return neg, info


def _hill_residuals(S, Z, X, vals, scale):
    R = S @ X - X * vals
    if Z.shape[1]:
        R = R - Z @ (Z.T @ R)
    return np.linalg.norm(R, axis=0) / (scale if scale > 0 else 1.0)


def path_second_order_work(k, k_geo, v, fdot=None) -> dict:
    """Second-order work along a velocity ``v`` (e.g. v_th = k^+ f_ext_dot, or
    the quasi-static velocity of k_tot, :func:`quasistatic_velocity`).

    Returns ``vv``; ``vkv``, ``vkgeov`` and ``d2w = v k_tot v`` (their sum;
    ``vkgeov`` is 0 without k_geo); ``d2w_over_vv``, the second-order work per
    unit velocity squared, which is the quantity that vanishes at a limit point
    of the quasi-static branch (module docstring); with ``fdot``: ``d2w_load
    = f_ext_dot . v`` (the work of the load increment; equal to ``v k v`` for
    v_th when f_ext_dot lies in the range of k), ``d2w_load_over_vv`` and
    ``cos_f_v``.
    """
    v = np.asarray(v, float)
    vv = float(v @ v)
    vkv = float(v @ (k @ v))
    vgv = float(v @ (k_geo @ v)) if k_geo is not None else 0.0
    out = {"vv": vv, "vkv": vkv, "vkgeov": vgv, "d2w": vkv + vgv,
           "d2w_over_vv": (vkv + vgv) / vv if vv > 0 else math.nan,
           "vkv_over_vv": vkv / vv if vv > 0 else math.nan}
    if fdot is not None:
        f = np.asarray(fdot, float)
        fv = float(f @ v)
        fn = float(np.linalg.norm(f))
        out["d2w_load"] = fv
        out["d2w_load_over_vv"] = fv / vv if vv > 0 else math.nan
        out["cos_f_v"] = fv / (fn * math.sqrt(vv)) if fn > 0 and vv > 0 else math.nan
    return out


def quasistatic_velocity(kmat, fdot, remove=None) -> tuple[np.ndarray, float]:
    """Solve ``kmat v = fdot`` for ``v perp span(remove)`` with one sparse LU of
    ``[[kmat, Z], [Z^T, 0]]`` (Z: orthonormalised ``remove``, the right null
    space of kmat): ``kmat v + Z y = f``, ``Z^T v = 0``. When f lies in the
    range of kmat (``y = 0``) this is ``kmat^+ f``: with ``kmat = k`` and Z its
    null basis it is v_th of Eq. 19; with ``kmat = k_tot`` the quasi-static
    velocity that includes the geometric stiffness. Returns ``(v, residual)``,
    ``residual = |kmat v - f| / |f|`` (nonzero when f has a part outside the
    range, which the border then absorbs)."""
    f = np.asarray(fdot, float)
    n = f.shape[0]
    Z = constraint_basis(remove, n)
    d = Z.shape[1]
    K = _csr(kmat)
    lu, _, _ = _bordered_lu(K, Z, Z, np.zeros((d, d)), "quasistatic_velocity")
    x = lu.solve(np.concatenate([f, np.zeros(d)]))
    v = x[:n]
    fn = float(np.linalg.norm(f))
    res = float(np.linalg.norm(K @ v - f)) / fn if fn > 0 else 0.0
    return v, res


def compliance(v, fdot) -> dict:
    """``|v| / |f_ext_dot|`` (``compliance``), ``f_ext_dot . v / |f_ext_dot|^2``
    (``compliance_along_load``) and their ratio ``cos_f_v``. For v = v_th =
    k^+ f_ext_dot these are the inverse of a stiffness seen by the load; the
    compliance diverges at a limit point (module docstring)."""
    v = np.asarray(v, float)
    f = np.asarray(fdot, float)
    fn = float(np.linalg.norm(f))
    vn = float(np.linalg.norm(v))
    if fn == 0:
        return {"compliance": math.nan, "compliance_along_load": math.nan, "cos_f_v": math.nan}
    fv = float(f @ v)
    return {"compliance": vn / fn, "compliance_along_load": fv / (fn * fn),
            "cos_f_v": fv / (fn * vn) if vn > 0 else math.nan}
