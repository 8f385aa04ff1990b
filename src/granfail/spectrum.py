"""Smallest singular triplets of a stiffness matrix, and its null-space dimension.

The stiffness matrix k (Eq. 16) and k_tot (Eq. 23) are square, sparse,
nonsymmetric once a contact slides, and always singular (rigid translations
at least). The null modes and the smallest singular values
``k v_i = sigma_i u_i``, ``k^T u_i = sigma_i v_i`` are what the analysis of
Sec. III needs, at N = 16 in a test and at N = 65536 (192k DOF) under MPI.

Default (``auto``): ``lu_pinv``, falling back to ``cross_sinvert`` if it fails
its checks. Both give the triplets to ~1e-14 relative on DEM matrices.

``lu_pinv`` (one LU of A, no squaring; see :func:`_lu_pinv`)
------------------------------------------------------------
MUMPS LU of A with null-pivot detection; its inverse G (null pivots fixed)
is a generalised inverse of A (``A G A = A``, checked on a random vector;
false when MUMPS miscounted, and then the method raises). The null spaces
are the ranges of the projectors ``I - G A`` and ``I - G^T A^T`` applied to
random blocks wider than the nullity, so a repeated zero is never partly
missed; the smallest nonzero triplets are the largest of
``A^+ = P_row G P_col`` (thick-restart Lanczos, two triangular solves per
step). Costs one LU plus ~4 solves per wanted triplet; nonsymmetric A costs
the same as symmetric.

``cross_sinvert`` (independent of MUMPS's pivot count)
------------------------------------------------------
1. ``sigma_max`` from a short power iteration on ``A^T A`` (deterministic
   start vector, so the same on any number of ranks). It only sets scales.
2. ``B = A^T A`` formed explicitly (``MatTransposeMatMult``). Its smallest
   eigenvalues ``sigma^2`` are sought by Krylov-Schur (Hermitian problem)
   with shift-and-invert at the small *negative* target
   ``tau = -(target_rtol sigma_max)^2`` (default ``target_rtol = 1e-6``):
   ``B - tau I`` is positive definite even though B is singular, so its
   MUMPS Cholesky factorisation is well posed, while ``1 / (lambda - tau)``
   still separates the zero and tiny eigenvalues (``~1e12 / sigma_max^2``)
   from the rest by orders of magnitude. A shift of exactly 0 would factor a
   singular matrix.
2b. The null/tiny group (:func:`_small_subspace`): the Ritz vectors of the
   EPS vectors with ``sigma < 1e-6 sigma_max`` (eigenvalues of the inverted
   operator within a factor ~2 of its largest, ``1/|tau|``), joined by a
   random block after two inverse-iteration steps, doubled until it adds no
   further null direction: Krylov-Schur, started from one vector, misses
   members of a repeated zero (measured: 9 of 13 on a diagonal matrix).
2c. The rest (:func:`_deflated_subspace`): a second Krylov-Schur solve on
   ``P (B - tau I)^{-1} P`` with ``P`` the orthogonal projector off that
   group (same factorisation, same ``eps_*`` options), then one
   inverse-iteration step with the group projected out. Why (measured on
   ``diag(0, 3, 0, 1, 0, 2, 5, 4, 6 ... 29)``): a Krylov method loses, in
   every Gram-Schmidt step, ~eps times the norm of the operator in every
   direction, and the inverted operator's norm is ``1/|tau| = 1.2e9`` here;
   relative to a wanted eigenvalue ``1/sigma_i^2`` of it that is
   ``eps sigma_i^2 / |tau|`` (4e-6 for sigma = 4). The undeflated EPS
   vectors of sigma = 1 ... 4 had components 1e-8 ... 1.8e-6 outside their
   own coordinate, the size and pattern depending on the BLAS kernel
   (OPENBLAS_CORETYPE Prescott, Sandybridge, Haswell, SkylakeX: worst 8.8e-7,
   1.8e-6, 1.7e-6, 1.3e-6; their orthonormality was 1e-15, so the
   orthonormalisation in numpy was not the cause). After Rayleigh-Ritz the
   residuals were 2.3e-9 ... 3.8e-8 sigma_max, so the check below failed
   or passed depending on the CPU. With the group deflated the Krylov
   vectors are accurate to 1e-12 ... 1e-16 on every kernel. The polishing
   step is needed because the left residual of a nonzero triplet is
   ``|A^T u - sigma v| = |(B - sigma^2) v| / sigma``: a component c_j of v
   along a large sigma_j (what the stopping test, relative to the inverted
   eigenvalue, leaves) costs ``c_j sigma_j^2 / sigma``; the step multiplies
   c_j by ``(sigma^2 - tau) / (sigma_j^2 - tau)``, which brings the term down
   to the rounding of one backward-stable solve, ~eps sigma_max^2 / sigma.
   Measured after the change: 1e-16 sigma_max on the diagonal matrix, 4e-13
   on the loaded N = 64 k_tot and 1e-13 on N = 16 packings, on all four
   kernels (before: up to 1.2e-8 on N = 16, i.e. failing).
3. Rayleigh-Ritz with A itself on that subspace ``V``:
   the thin SVD ``A V = P S Q^T`` gives ``sigma_i = S_i``, ``v_i = V Q_i``
   and, for sigma clearly nonzero, ``u_i = P_i = A v_i / sigma_i``. The
   eigenvectors of the formed ``B`` are individually inaccurate (rounding in
   B is ~eps sigma_max^2, which mixes eigenvalues closer than that, e.g. a
   null vector and a sigma = 1e-7 sigma_max vector), but the subspace they
   span is accurate to ~eps sigma_max^2 / sigma_{k+1}^2 and the projection
   undoes the mixing. So sigma is never the square root of a tiny
   eigenvalue.
4. Left vectors of null or tiny singular values cannot come from
   ``A v / sigma``; they come from the same procedure applied to
   ``C = A A^T`` (skipped when A is symmetric: then they are the right
   ones), paired with the right ones by a small two-sided projection
   ``U^T A V`` inside that group.

Checks (all methods): both residuals ``|A v - sigma u|`` and
``|A^T u - sigma v|`` must be below ``residual_rtol * sigma_max`` (default
1e-8); the solver's converged reason must be positive and it must return as
many pairs as requested. Otherwise :class:`SpectrumError` is raised.

Error bounds (what a returned result guarantees; the tests assert these).
Let ``r1_i = |A v_i - sigma_i u_i|``, ``r2_i = |A^T u_i - sigma_i v_i|``
(unit, orthonormal ``u_i``, ``v_i``), ``rho_i = max(r1_i, r2_i)`` and let
sigma_j denote the exact singular values.

(B1) residual: ``rho_i <= residual_rtol * sigma_max`` (the check above;
     ``sigma_max`` is the power-iteration estimate, a lower bound of the
     true one, so the bound is conservative).
(B2) values: ``y = (u; v) / sqrt(2)`` has residual ``<= rho_i`` for the
     symmetric ``H = [[0, A], [A^T, 0]]`` (eigenvalues ``+-sigma_j``), so a
     singular value lies within ``rho_i`` of sigma_i. Outside the null/tiny
     group (``sigma_i >= SMALL_RTOL sigma_max``) ``u_i = A v_i / sigma_i``, so ``sigma_i = u_i^T A v_i`` is the
     Rayleigh quotient of y and, by the Kato-Temple inequality,
     ``|sigma_i - sigma_j| <= rho_i^2 / delta_i`` with ``delta_i`` the
     distance from sigma_i to the other eigenvalues of H (at least
     ``min(min_{j' != j} |sigma_i - sigma_j'|, sigma_i)``). Computing the
     value adds rounding of ``n eps sigma_max`` (one product with A).
(B3) vectors: for a group G of triplets (the null ones, or one simple
     triplet) Wedin's sin-theta theorem bounds the largest principal
     angle between ``span(v_G)`` and the exact right singular subspace, and
     between ``span(u_G)`` and the left one, by
     ``sqrt(sum_G r1^2 + r2^2) / delta_G``: for the lowest group
     ``delta_G = sigma_next - max_G sigma_i`` (the first exact value above
     the group), for one simple triplet
     ``delta_i = min(min_{j' != j} |sigma_i - sigma_j'|, sigma_i)``.
     With (B1) that is ``sqrt(2 |G|) residual_rtol sigma_max / delta_G``
     at worst.
(B4) null dimension: the values counted as null are below
     ``null_rtol * sigma_max``; by (B2) each lies within ``rho_i`` of an
     exact singular value.
(B5) orthonormality: the right vectors are orthonormal to rounding
     (``~n eps``), and so are the left vectors within each group; between a
     null/tiny left vector u_g and another one ``u_i = A v_i / sigma_i``,
     ``|u_g^T u_i| = |(A^T u_g - sigma_g v_g)^T v_i| / sigma_i <= r2_g / sigma_i``
     (v_g is orthogonal to v_i), plus rounding.
What the methods achieve in practice (measured, not guaranteed):
``rho_i`` ~ 1e-16 ... 1e-13 sigma_max for ``lu_pinv`` and
``cross_sinvert``, ~1e-11 ... 1e-10 sigma_max for ``cyclic_sinvert``, on every
OpenBLAS kernel.

Null dimension: the number of ``sigma < null_rtol * sigma_max`` with
``null_rtol = 1e-10`` (``-granfail_svd_null_rtol``). Measured on the DEM
stiffness matrices of scaling/bench_svd.py (N = 16 ... 65536, both robust
methods): the computed null values are 2e-16 ... 8e-14 sigma_max, the
smallest nonzero ones 3e-3 (N = 64) down to 5.6e-7 (N = 65536, scaling
roughly like 1/N); an under-prepared, still moving N = 65536 packing had
143 null values up to 1.7e-12 and a smallest nonzero one of 2e-8. A
constructed matrix with sigma_min = 1e-7 sigma_max (tests) is resolved to
1e-9 relative. So 1e-10 sits two or more decades above the noise and
two or more below the smallest physical value seen. When all returned
values are null the request grows (doubling) until the largest returned
value is not, so that the null dimension is never capped by ``nsv``.

Cross-check: a MUMPS LU factorisation of A with null-pivot detection
(ICNTL(24) = 1) and the threshold CNTL(3) = ``mumps_null_rtol`` (1e-8,
relative to the matrix norm: measured, scaling A by 1e3 does not change the
count); INFOG(28) is the number of null pivots, reported as
``null_dim_mumps`` and compared (``null_dim_agrees``). Disagreement is
flagged, not raised: pivoting-based rank detection is a heuristic (a matrix
with sigma = 1e-9, 1e-12, 0 times sigma_max gives 2 null pivots at 1e-8).
For ``cross_sinvert`` this is an extra LU, independent of the solve; for
``lu_pinv`` it is the count of its own factorisation, while its null
dimension comes from the rank of ``I - G A`` (they can differ: at CNTL(3) =
1e-18 MUMPS counts 0 and lu_pinv still finds the 2 null modes).

Options (PETSc database, prefix ``granfail_svd_`` by default): the EPS, ST,
KSP and PC of every solve take ``-granfail_svd_eps_*``, ``-granfail_svd_st_*``
(e.g. ``-granfail_svd_eps_monitor``, ``-granfail_svd_eps_converged_reason``,
``-granfail_svd_st_pc_factor_mat_solver_type``); the SLEPc SVD methods take
``-granfail_svd_svd_*``; the cross-check ``-granfail_svd_check_mat_mumps_*``.
Package-level knobs: ``-granfail_svd_method``, ``-granfail_svd_null_rtol``,
``-granfail_svd_target_rtol``, ``-granfail_svd_residual_rtol``,
``-granfail_svd_mumps_check`` (true/false), ``-granfail_svd_mumps_null_rtol``,
``-granfail_svd_time_limit`` (seconds, stops slow iterations).

Methods (``method`` argument or ``-granfail_svd_method``):

``auto`` (default), ``lu_pinv``, ``cross_sinvert``  as above.
``cyclic_sinvert``  EPS on ``H = [[0, A], [A^T, 0]]`` (eigenvalues
    ``+-sigma``), shift-and-invert at ``-target_rtol sigma_max`` with a MUMPS
    symmetric-indefinite factorisation, then one inverse-iteration step on
    the eigenvectors outside the null/tiny group (that group projected out);
    no squaring, but a Krylov method on H can miss members of a repeated zero
    eigenvalue. The step is needed for the same reason as in 2c: without
    it the components the stopping test leaves along large sigma_j gave
    left residuals up to 2.3e-8 sigma_max on the loaded N = 64 k_tot,
    depending on the BLAS kernel (1e-10 or less with it).
``svd_cross``, ``svd_cyclic``, ``svd_lanczos``, ``svd_trlanczos``  SLEPc's
    SVD solvers with ``SVD_SMALLEST`` and no spectral transformation (naive).
``svd_cross_sinvert0``  SLEPc's cross solver, explicit matrix,
    shift-and-invert at target 0 (naive: factors a singular matrix).
All methods share the post-processing (Rayleigh-Ritz with A, left vectors,
checks), so their failures show as exceptions, not as silently wrong
answers. Options of lu_pinv's Lanczos: ``-granfail_svd_pinv_svd_*``, of its
factorisation ``-granfail_svd_pinv_mat_mumps_*``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ._petsc import SolverOptions

__all__ = ["SpectrumError", "SpectrumResult", "smallest_singular_triplets", "dense_singular_triplets",
           "METHODS", "DEFAULT_METHOD", "NULL_RTOL", "RESIDUAL_RTOL", "SMALL_RTOL", "sigma_max_estimate"]

#: default relative null threshold: sigma < NULL_RTOL * sigma_max is null
NULL_RTOL = 1e-10
#: default residual check (B1 of the module docstring): both residuals <= RESIDUAL_RTOL * sigma_max
RESIDUAL_RTOL = 1e-8
DEFAULT_METHOD = "auto"
_HINT = ("(run with -{p}eps_converged_reason -{p}eps_monitor, or -{p}svd_converged_reason for the svd_* "
         "methods, to see the iterations; -{p}eps_max_it / -{p}eps_tol / -{p}eps_ncv change the limits)")


class SpectrumError(RuntimeError):
    """A singular-value solve did not converge or its answer failed the checks."""


@dataclass
class SpectrumResult:
    """Smallest singular triplets ``A v_i = sigma_i u_i``, ascending.

    ``right``/``left`` are ``(n, k)`` arrays, identical on every rank, in the
    global row order of the matrix (``left`` is None if not requested).
    ``residuals`` is ``(k, 2)``: ``|A v - sigma u|`` and ``|A^T u - sigma v|``
    (without left vectors: ``|A^T A v - sigma^2 v| / sigma_max`` and 0).
    ``k >= nsv_requested``; it exceeds it when the null space is larger
    (the request grew until a non-null value was returned).
    """

    values: np.ndarray
    right: np.ndarray
    left: np.ndarray | None
    residuals: np.ndarray
    sigma_max: float
    null_rtol: float
    null_dim: int
    null_dim_mumps: int | None
    converged: bool
    solver: str
    wall_time: float
    nsv_requested: int
    n_iterations: int | None = None
    method: str = "auto"
    options: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    grown: bool = False
    details: dict = field(default_factory=dict)

    @property
    def null_dim_agrees(self) -> bool | None:
        return None if self.null_dim_mumps is None else self.null_dim_mumps == self.null_dim

    @property
    def max_residual(self) -> float:
        return float(self.residuals.max()) if self.residuals.size else 0.0

    @property
    def nonzero_values(self) -> np.ndarray:
        return self.values[self.null_dim:]

    def to_dict(self, vectors: bool = False) -> dict:
        d = {"values": self.values.tolist(), "sigma_max": self.sigma_max, "null_rtol": self.null_rtol,
             "null_dim": self.null_dim, "null_dim_mumps": self.null_dim_mumps,
             "null_dim_agrees": self.null_dim_agrees, "converged": self.converged, "solver": self.solver,
             "method": self.method, "wall_time": self.wall_time, "nsv_requested": self.nsv_requested,
             "n_iterations": self.n_iterations, "max_residual": self.max_residual,
             "relative_residual": self.max_residual / self.sigma_max if self.sigma_max > 0 else 0.0,
             "residuals": self.residuals.tolist(), "options": self.options, "timings": self.timings,
             "grown": self.grown, "details": self.details}
        if vectors:
            d["right"] = self.right.tolist()
            d["left"] = None if self.left is None else self.left.tolist()
        return d


# --------------------------------------------------------------------------- configuration

#: immutable defaults per method, relative to the options prefix
_EPS_SINVERT_CHOLESKY = {
    "eps_type": "krylovschur",
    "eps_tol": 1e-10,
    "eps_max_it": 100,
    "st_type": "sinvert",
    "st_ksp_type": "preonly",
    "st_pc_type": "cholesky",
    "st_pc_factor_mat_solver_type": "mumps",
}
_SVD_NAIVE = {"svd_tol": 1e-10, "svd_max_it": 1000}
METHODS: dict[str, Mapping[str, Any]] = {
    "cross_sinvert": _EPS_SINVERT_CHOLESKY,
    # options of the inner Lanczos on the pseudo-inverse live under <prefix>pinv_
    "lu_pinv": {"pinv_svd_type": "trlanczos", "pinv_svd_tol": 1e-12, "pinv_svd_max_it": 500},
    # MUMPS "Cholesky" of the indefinite H - tau I is LDL^T with 2x2 pivots (SYM=2); the delayed
    # pivots need more workspace than MUMPS's estimate (INFOG(1) = -9 otherwise)
    "cyclic_sinvert": {**_EPS_SINVERT_CHOLESKY, "st_mat_mumps_icntl_14": 200},
    "svd_cross": {**_SVD_NAIVE, "svd_type": "cross"},
    "svd_cyclic": {**_SVD_NAIVE, "svd_type": "cyclic"},
    "svd_lanczos": {**_SVD_NAIVE, "svd_type": "lanczos"},
    "svd_trlanczos": {**_SVD_NAIVE, "svd_type": "trlanczos"},
    "svd_cross_sinvert0": {**_SVD_NAIVE, "svd_type": "cross", "svd_cross_explicitmatrix": True,
                           "svd_cross_st_type": "sinvert", "svd_cross_eps_target": 0.0,
                           "svd_cross_st_ksp_type": "preonly", "svd_cross_st_pc_type": "cholesky",
                           "svd_cross_st_pc_factor_mat_solver_type": "mumps"},
}
_KNOBS = {"method": None, "null_rtol": NULL_RTOL, "target_rtol": 1e-6, "residual_rtol": RESIDUAL_RTOL,
          "mumps_check": True, "mumps_null_rtol": 1e-8, "time_limit": 0.0, "power_its": 40}


def _knob(opts: SolverOptions, name: str, value):
    """A package-level knob: the explicit argument wins over the database, which wins over the default."""
    if value is not None:
        return value
    raw = opts.user_value(name)
    default = _KNOBS[name]
    if raw is None:
        return default
    try:
        if isinstance(default, bool):
            low = raw.strip().lower()
            if low in ("", "1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError(raw)
        if isinstance(default, int):
            return int(raw)
        if isinstance(default, float):
            return float(raw)
    except ValueError:
        raise SpectrumError(f"option -{opts.prefix}{name} {raw!r}: not a valid {type(default).__name__}") from None
    return raw


# --------------------------------------------------------------------------- helpers

def _PETSc():
    from ._petsc import PETSc
    return PETSc


def _SLEPc():
    from ._petsc import SLEPc
    return SLEPc


def _gather(vec) -> np.ndarray:
    """A distributed Vec as a full numpy array on every rank (rank order = global order)."""
    comm = vec.getComm().tompi4py()
    local = vec.getArray(readonly=True).copy()
    if comm.Get_size() == 1:
        return local
    return np.concatenate(comm.allgather(local))


def _apply(A, X: np.ndarray, transpose: bool = False) -> np.ndarray:
    """A @ X (or A^T @ X) for a replicated dense block X, result replicated."""
    x, y = A.createVecs()
    if transpose:
        x, y = y, x
    out = np.empty((A.getSize()[0], X.shape[1]))
    r0, r1 = x.getOwnershipRange()
    for j in range(X.shape[1]):
        x.setArray(X[r0:r1, j])
        (A.multTranspose if transpose else A.mult)(x, y)
        out[:, j] = _gather(y)
    x.destroy()
    y.destroy()
    return out


def sigma_max_estimate(A, its: int = 40) -> float:
    """Largest singular value by power iteration on A^T A (a lower bound, typically within 1%).

    The start vector depends only on the global index, so every rank count
    gives the same iterates up to rounding.
    """
    x, y = A.createVecs()
    r0, r1 = x.getOwnershipRange()
    idx = np.arange(r0, r1)
    x.setArray(1.0 + 0.5 * np.sin(1.0 + 0.7 * idx))
    z = x.duplicate()
    est = 0.0
    nrm = x.norm()
    if nrm == 0:
        return 0.0
    x.scale(1.0 / nrm)
    for _ in range(its):
        A.mult(x, y)
        A.multTranspose(y, z)
        nz = z.norm()
        if nz == 0:
            break
        est = np.sqrt(nz)  # |A^T A x| -> sigma_max^2 for unit x
        z.copy(x)
        x.scale(1.0 / nz)
    for v in (x, y, z):
        v.destroy()
    return float(est)


def _orthonormal(V: np.ndarray) -> np.ndarray:
    """Orthonormal basis of span(V), dropping directions V hardly spans.

    SVD-based so that a rank-deficient V (e.g. the halves of the +-sigma
    eigenvectors of the cyclic matrix, which coincide) loses the duplicate
    instead of gaining a noise vector.
    """
    if V.shape[1] == 0:
        return V
    q, s, _ = np.linalg.svd(V, full_matrices=False)
    return q[:, s > 1e-8 * s[0]]


def _rayleigh_ritz(A, V: np.ndarray, transpose: bool = False):
    """Thin SVD of A V (or A^T V) on the span of V: sigma ascending, rotated V, P = A V Q / sigma."""
    V = _orthonormal(V)
    W = _apply(A, V, transpose)
    P, S, Qt = np.linalg.svd(W, full_matrices=False)
    order = np.argsort(S, kind="stable")
    return S[order], V @ Qt.T[:, order], P[:, order]


class _Timer:
    def __init__(self):
        self.t = {}

    def __call__(self, name):
        timer = self

        class _Ctx:
            def __enter__(self):
                self.t0 = time.perf_counter()

            def __exit__(self, *exc):
                timer.t[name] = timer.t.get(name, 0.0) + time.perf_counter() - self.t0
        return _Ctx()


def _time_limit_stop(limit: float, SLEPc, kind: str):
    """A stopping test that ends the outer iteration after ``limit`` seconds (reason DIVERGED_ITS)."""
    t0 = time.perf_counter()
    cls = SLEPc.EPS if kind == "eps" else SLEPc.SVD

    def stop(solver, its, max_it, nconv, nev, *args):
        if nconv >= nev:
            return cls.ConvergedReason.CONVERGED_TOL
        if its >= max_it or time.perf_counter() - t0 > limit:
            return cls.ConvergedReason.DIVERGED_ITS
        return cls.ConvergedReason.ITERATING
    return stop


# --------------------------------------------------------------------------- EPS on a formed Hermitian operator

def _eps_smallest(M, nev: int, target: float, opts: SolverOptions, time_limit: float, eps=None):
    """Eigenpairs of the Hermitian M nearest ``target`` by Krylov-Schur + sinvert.

    Returns (eigenvalues, replicated eigenvectors (n, nconv), iterations, eps).
    Passing back ``eps`` re-solves with a larger ``nev`` on the same
    factorisation.
    """
    SLEPc = _SLEPc()
    if eps is None:
        eps = SLEPc.EPS().create(M.getComm())
        eps.setOperators(M)
        eps.setProblemType(SLEPc.EPS.ProblemType.HEP)
        eps.setOptionsPrefix(opts.prefix)
        eps.setWhichEigenpairs(SLEPc.EPS.Which.TARGET_MAGNITUDE)
        eps.setTarget(target)
        eps.getST().setType(SLEPc.ST.Type.SINVERT)
        if time_limit > 0:
            eps.setStoppingTest(_time_limit_stop(time_limit, SLEPc, "eps"))
    n = M.getSize()[0]
    eps.setDimensions(nev=min(nev, n), ncv=min(n, max(2 * nev, nev + 15)))
    with opts.inserted():
        eps.setFromOptions()
        eps.solve()
    reason = eps.getConvergedReason()
    nconv = eps.getConverged()
    its = eps.getIterationNumber()
    want = min(nev, n)
    if reason < 0 or nconv < want:
        raise SpectrumError(
            f"EPS (shift-and-invert at target {eps.getTarget():.3e}) stopped with reason {reason} after {its} "
            f"iterations with {nconv} of {want} eigenpairs converged " + _HINT.format(p=opts.prefix))
    vr = M.createVecRight()
    vals = np.empty(nconv)
    vecs = np.empty((n, nconv))
    for i in range(nconv):
        vals[i] = eps.getEigenpair(i, vr).real
        vecs[:, i] = _gather(vr)
    vr.destroy()
    order = np.argsort(vals, kind="stable")
    return vals[order], vecs[:, order], its, eps


def _project_out(a: np.ndarray, Z: np.ndarray | None, comm) -> None:
    """``a -= Z (Z^T a)`` in place, twice (one classical Gram-Schmidt pass loses digits when ``a`` is
    mostly along Z). ``a`` and ``Z`` are the local rows; the inner products are summed over ``comm``."""
    if Z is None:
        return
    for _twice in range(2):
        c = Z.T @ a
        if comm.Get_size() > 1:
            c = comm.allreduce(c)
        a -= Z @ c


def _inverse_steps(eps, X: np.ndarray, steps: int, deflate: np.ndarray | None = None) -> np.ndarray:
    """``steps`` applications of the EPS's ST, (M - tau I)^{-1}, to the columns of X (normalised).

    Reuses the factorisation of the finished EPS solve. ``deflate`` (an
    orthonormal, replicated basis) is projected out before and after every
    step: the step multiplies null components by ~1/|tau|, so a 1e-10 trace
    of them would otherwise dominate the vector and cancellation would cost
    digits.
    """
    st = eps.getST()
    x, y = eps.getOperators()[0].createVecs()
    r0, r1 = x.getOwnershipRange()
    comm = x.getComm().tompi4py()
    Z = None if deflate is None or deflate.shape[1] == 0 else deflate[r0:r1]
    out = np.empty_like(X)
    for j in range(X.shape[1]):
        x.setArray(X[r0:r1, j])
        for _ in range(steps):
            _project_out(x.getArray(), Z, comm)
            st.apply(x, y)
            _project_out(y.getArray(), Z, comm)
            y.normalize()
            y.copy(x)
        out[:, j] = _gather(x)
    x.destroy()
    y.destroy()
    return out


class _DeflatedInverse:
    """Shell operator ``P (M - tau I)^{-1} P`` with ``P = I - Z Z^T``, on a finished EPS's factorisation.

    Its eigenpairs are those of ``(M - tau I)^{-1}`` on the orthogonal
    complement of span(Z) (and 0 on span(Z)): a Krylov method on it never
    sees the huge eigenvalues ``~1/|tau|`` of the null/tiny subspace Z, so
    its rounding errors scale with the largest *remaining* eigenvalue.
    """

    def __init__(self, st, Z: np.ndarray, r0: int, r1: int, comm):
        self.st, self.Z, self.comm = st, (Z[r0:r1] if Z.shape[1] else None), comm
        self.solves = 0

    def mult(self, mat, x, y):
        t = x.copy()
        _project_out(t.getArray(), self.Z, self.comm)
        self.st.apply(t, y)
        _project_out(y.getArray(), self.Z, self.comm)
        t.destroy()
        self.solves += 1


def _eps_deflated(eps, Z: np.ndarray, nev: int, opts: SolverOptions, time_limit: float):
    """The ``nev`` eigenpairs of M nearest the target of ``eps`` orthogonal to span(Z) (orthonormal).

    Krylov-Schur on :class:`_DeflatedInverse` (same factorisation as ``eps``,
    same ``-<prefix>eps_*`` options; the spectral transformation is already
    inside the operator, so the solver itself runs without one). Returns
    (eigenvalues of M ascending, replicated eigenvectors, iterations).

    SLEPc's own deflation space (EPSSetDeflationSpace) is not used: it also
    attaches to the ST's linear solver, as a null space, every deflation vector
    z with ``|(M - tau I) z| < 1e-8`` (an absolute test), which then changes
    later solves on the same factorisation, e.g. the completion steps.
    """
    SLEPc, PETSc = _SLEPc(), _PETSc()
    M = eps.getOperators()[0]
    n = M.getSize()[0]
    room = n - Z.shape[1]
    nev = min(nev, room)
    if nev <= 0:
        return np.empty(0), np.empty((n, 0)), 0
    tau = eps.getTarget().real
    x = M.createVecRight()
    r0, r1 = x.getOwnershipRange()
    comm = x.getComm().tompi4py()
    ctx = _DeflatedInverse(eps.getST(), Z, r0, r1, comm)
    S = PETSc.Mat().createPython(M.getSizes(), ctx, comm=M.getComm())
    S.setOption(PETSc.Mat.Option.SYMMETRIC, True)
    S.setUp()
    ed = SLEPc.EPS().create(M.getComm())
    try:
        ed.setOperators(S)
        ed.setProblemType(SLEPc.EPS.ProblemType.HEP)
        ed.setOptionsPrefix(opts.prefix)
        if time_limit > 0:
            ed.setStoppingTest(_time_limit_stop(time_limit, SLEPc, "eps"))
        ed.setDimensions(nev=nev, ncv=min(room, max(2 * nev, nev + 15)))
        # a start vector orthogonal to Z (the same on any number of ranks)
        x.setArray(_random_block(n, 1, 5)[r0:r1, 0])
        _project_out(x.getArray(), ctx.Z, comm)
        ed.setInitialSpace([x])
        with opts.inserted():
            ed.setFromOptions()
            # the options of the method configure a shift-and-invert ST; the shell operator is
            # the inverse already: theta = 1 / (lambda - tau) > 0, the wanted ones are the largest
            ed.getST().setType(SLEPc.ST.Type.SHIFT)
            ed.getST().setShift(0.0)
            ed.setWhichEigenpairs(SLEPc.EPS.Which.LARGEST_REAL)
            ed.solve()
        reason, nconv, its = ed.getConvergedReason(), ed.getConverged(), ed.getIterationNumber()
        if reason < 0 or nconv < nev:
            raise SpectrumError(
                f"EPS (shift-and-invert at target {tau:.3e}, null/tiny subspace of dimension {Z.shape[1]} "
                f"deflated) stopped with reason {reason} after {its} iterations with {nconv} of {nev} "
                "eigenpairs converged " + _HINT.format(p=opts.prefix))
        theta = np.empty(nconv)
        vecs = np.empty((n, nconv))
        for i in range(nconv):
            theta[i] = ed.getEigenpair(i, x).real
            vecs[:, i] = _gather(x)
    finally:
        ed.destroy()
        S.destroy()
        x.destroy()
    keep = theta > 0
    lam = tau + 1.0 / theta[keep]
    order = np.argsort(lam, kind="stable")
    return lam[order], vecs[:, keep][:, order], its


def _random_block(n: int, p: int, seed: int) -> np.ndarray:
    """The same pseudo-random n x p block on every rank (global row order)."""
    return np.random.default_rng(seed).standard_normal((n, p))


#: singular values below this times sigma_max form the "null/tiny" group: their eigenvalues of the
#: inverted operator are within a factor ~2 of the largest, 1/|tau| (tau = -(target_rtol sigma_max)^2);
#: their left vectors come from A^T, the others' from A v / sigma (so only these are Rayleigh quotients, B2)
SMALL_RTOL = 1e-6


# --------------------------------------------------------------------------- the methods

def _cross_sinvert(A, nsv, opts, knobs, smax, timer, want_left):
    """Right subspace from A^T A (and left from A A^T); see the module docstring."""
    PETSc = _PETSc()
    target = -(knobs["target_rtol"] * smax) ** 2
    with timer("form"):
        B = A.transposeMatMult(A)
        B.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        B.setOption(PETSc.Mat.Option.SPD, True)
    info = {"its": 0}
    state = {"eps": None, "C": None, "eps_left": None}

    def right(nev):
        with timer("eps_right"):
            vals, V, its, state["eps"] = _eps_smallest(B, nev, target, opts, knobs["time_limit"], state["eps"])
        info["its"] += its
        with timer("block_right"):
            Z = _small_subspace(A, state["eps"], V, smax, knobs["null_rtol"], False)
        with timer("eps_right_deflated"):
            # at least one value above the null/tiny group, so that the driver sees where it ends
            Vd, its = _deflated_subspace(state["eps"], Z, max(nev - Z.shape[1], 1), opts, knobs["time_limit"])
        info["its"] += its
        return _orthonormal(np.hstack([Z, Vd]))

    def left(nev):
        with timer("form"):
            if state["C"] is None:
                At = A.transpose(PETSc.Mat())
                C = At.transposeMatMult(At)
                At.destroy()
                C.setOption(PETSc.Mat.Option.SYMMETRIC, True)
                C.setOption(PETSc.Mat.Option.SPD, True)
                state["C"] = C
        with timer("eps_left"):
            vals, U, its, state["eps_left"] = _eps_smallest(state["C"], nev, target, opts, knobs["time_limit"],
                                                            state["eps_left"])
        info["its"] += its
        with timer("block_left"):
            Z = _small_subspace(A, state["eps_left"], U, smax, knobs["null_rtol"], True)
        # the driver asks for the left vectors of the null/tiny group only (the others are A v / sigma)
        Ud, its = _deflated_subspace(state["eps_left"], Z, nev - Z.shape[1], opts, knobs["time_limit"])
        info["its"] += its
        return _orthonormal(np.hstack([Z, Ud]))

    def cleanup():
        for obj in (state["eps"], state["eps_left"], state["C"], B):
            if obj is not None:
                obj.destroy()
    return right, (left if want_left else None), info, cleanup


def _small_subspace(A, eps, V: np.ndarray, smax: float, null_rtol: float, transpose: bool,
                    seed: int = 20090601) -> np.ndarray:
    """Orthonormal basis of the *whole* null/tiny singular subspace (sigma < SMALL_RTOL sigma_max).

    A Krylov method started from one vector finds a repeated eigenvalue one
    member at a time, through rounding errors, and may stop before it has all
    of them (a diagonal matrix with 13 zeros gives 9). So the null/tiny Ritz
    vectors of the EPS vectors are joined by ``p`` random vectors after two
    inverse-iteration steps, which by then lie in the null/tiny subspace up
    to ~(|tau| / sigma_next^2)^2. If the Rayleigh-Ritz projection then finds
    ``p`` more null values than the EPS vectors alone, the random block may
    still be too small: it is doubled until some random direction stays
    non-null. Only the null/tiny Ritz vectors are returned: the random block
    is poorly converged along larger values.
    """
    n = V.shape[0]
    s0, VV, _ = _rayleigh_ritz(A, V, transpose)
    d0 = _null_count(s0, smax, null_rtol)
    Z = VV[:, s0 < SMALL_RTOL * smax]
    p = max(4, V.shape[1] // 2)
    while True:
        p = min(p, n - Z.shape[1])
        if p <= 0:
            return Z
        R = _inverse_steps(eps, _random_block(n, p, seed), 2)
        W = _orthonormal(np.hstack([Z, R]))
        sW, VW, _ = _rayleigh_ritz(A, W, transpose)
        d = _null_count(sW, smax, null_rtol)
        if d - d0 < p or W.shape[1] >= n:
            return VW[:, sW < SMALL_RTOL * smax]
        p *= 2
        seed += 1


def _deflated_subspace(eps, Z: np.ndarray, nev: int, opts, time_limit: float):
    """Eigenvectors for the ``nev`` smallest eigenvalues orthogonal to the null/tiny basis Z, polished.

    :func:`_eps_deflated`, then one inverse-iteration step with Z projected
    out, which scales the component of a wanted vector (eigenvalue lambda_i)
    along an unwanted eigenvalue lambda_j by (lambda_i - tau) / (lambda_j - tau):
    what the Krylov solver's stopping test leaves along the large eigenvalues
    is damped to the rounding level of one backward-stable solve.
    Returns (vectors, iterations).
    """
    vals, Vd, its = _eps_deflated(eps, Z, nev, opts, time_limit)
    if Vd.shape[1] == 0:
        return Vd, its
    return _inverse_steps(eps, Vd, 1, deflate=Z), its


def _cyclic_sinvert(A, nsv, opts, knobs, smax, timer, want_left):
    """Right and left subspaces from the eigenvectors of H = [[0, A], [A^T, 0]]."""
    with timer("form"):
        H, layout = _cyclic_matrix(A)
    target = -knobs["target_rtol"] * smax
    info = {"its": 0}
    state = {"eps": None, "Y": None}

    def solve(nev):
        with timer("eps_right"):
            # each sigma appears as +-sigma, so twice the pairs are needed
            vals, Y, its, state["eps"] = _eps_smallest(H, 2 * nev, target, opts, knobs["time_limit"],
                                                       state["eps"])
        info["its"] += its
        with timer("block_right"):
            # one inverse-iteration step (null/tiny eigenvectors projected out) damps what the
            # stopping test leaves along the large eigenvalues of H, by |lambda_i - tau| / |lambda_j - tau|
            small = np.abs(vals) < SMALL_RTOL * smax
            Zh = _orthonormal(Y[:, small])
            Y = np.hstack([Zh, _inverse_steps(state["eps"], Y[:, ~small], 1, deflate=Zh)])
        state["Y"] = Y
        return Y

    def right(nev):
        Y = solve(nev)
        return _split_cyclic(Y, layout)[1]

    def left(nev):
        Y = state["Y"] if state["Y"] is not None else solve(nev)
        return _split_cyclic(Y, layout)[0]

    def cleanup():
        if state["eps"] is not None:
            state["eps"].destroy()
        H.destroy()
    return right, (left if want_left else None), info, cleanup


def _cyclic_matrix(A):
    """H = [[0, A], [A^T, 0]] as an AIJ Mat with rows split like [A-rows; A^T-rows] per rank."""
    PETSc = _PETSc()
    comm = A.getComm()
    At = A.transpose(PETSc.Mat())
    r0, r1 = A.getOwnershipRange()
    n = A.getSize()[0]
    comm_py = comm.tompi4py()
    # global numbering of H: rank-blocked [u-part of rank p; v-part of rank p], so both halves stay local
    sizes = comm_py.allgather(r1 - r0)
    starts = np.concatenate([[0], np.cumsum(sizes)])

    def hidx(j, part):
        # global index in A's numbering -> H index; part 0 = u (rows of A), 1 = v (columns of A)
        owner = np.searchsorted(starts, j, side="right") - 1
        return 2 * starts[owner] + part * np.asarray(sizes)[owner] + (j - starts[owner])
    m_local = 2 * (r1 - r0)
    ai, aj, av = A.getValuesCSR()
    ti, tj, tv = At.getValuesCSR()
    indptr = np.concatenate([ai, ai[-1] + ti[1:]])
    cols = np.concatenate([hidx(aj, 1), hidx(tj, 0)]).astype(PETSc.IntType)
    vals = np.concatenate([av, tv])
    H = PETSc.Mat().createAIJ(size=((m_local, 2 * n), (m_local, 2 * n)),
                              csr=(indptr.astype(PETSc.IntType), cols, vals), comm=comm)
    H.assemble()
    H.setOption(PETSc.Mat.Option.SYMMETRIC, True)
    At.destroy()
    return H, (starts, sizes)


def _split_cyclic(Y: np.ndarray, layout):
    """Rows of H's eigenvectors -> (u-part, v-part) in A's global numbering."""
    starts, sizes = layout
    uidx = np.concatenate([2 * starts[p] + np.arange(sizes[p]) for p in range(len(sizes))])
    vidx = np.concatenate([2 * starts[p] + sizes[p] + np.arange(sizes[p]) for p in range(len(sizes))])
    return Y[uidx, :], Y[vidx, :]


def _slepc_svd(A, nsv, opts, knobs, smax, timer, want_left):
    """SLEPc's own SVD solver with SVD_SMALLEST (the naive configurations)."""
    SLEPc = _SLEPc()
    info = {"its": 0}
    state = {"svd": None, "U": None}

    def solve(nev):
        with timer("svd"):
            svd = state["svd"]
            if svd is None:
                svd = SLEPc.SVD().create(A.getComm())
                svd.setOperators(A)
                svd.setOptionsPrefix(opts.prefix)
                svd.setWhichSingularTriplets(SLEPc.SVD.Which.SMALLEST)
                state["svd"] = svd
            with opts.inserted():
                svd.setFromOptions()
            if knobs["time_limit"] > 0 and svd.getType() in ("lanczos", "trlanczos"):
                # cross and cyclic run an inner EPS, which refuses a user stopping test
                svd.setStoppingTest(_time_limit_stop(knobs["time_limit"], SLEPc, "svd"))
            n = A.getSize()[0]
            svd.setDimensions(nsv=min(nev, n))
            with opts.inserted():
                svd.setFromOptions()
                svd.solve()
            reason = svd.getConvergedReason()
            nconv = svd.getConverged()
            its = svd.getIterationNumber()
            info["its"] += its
            if reason < 0 or nconv < min(nev, n):
                raise SpectrumError(
                    f"SLEPc SVD ({svd.getType()}, smallest) stopped with reason {reason} after {its} iterations "
                    f"with {nconv} of {min(nev, n)} triplets converged " + _HINT.format(p=opts.prefix))
            u, v = A.createVecs()[::-1]
            V = np.empty((n, nconv))
            U = np.empty((n, nconv))
            vals = np.empty(nconv)
            for i in range(nconv):
                vals[i] = svd.getSingularTriplet(i, u, v)
                V[:, i] = _gather(v)
                U[:, i] = _gather(u)
            order = np.argsort(vals, kind="stable")
            state["U"] = U[:, order]
            return V[:, order]

    def left(nev):
        return state["U"] if state["U"] is not None else None

    def cleanup():
        if state["svd"] is not None:
            state["svd"].destroy()
    return solve, (left if want_left else None), info, cleanup


def _mat_solve(F, X: np.ndarray, r0: int, r1: int, comm, pcomm) -> np.ndarray:
    """F^{-1} X for a factored Mat F and a replicated block X, result replicated."""
    PETSc = _PETSc()
    n, p = X.shape
    B = PETSc.Mat().createDense(size=((r1 - r0, n), (None, p)), array=np.ascontiguousarray(X[r0:r1]), comm=pcomm)
    Y = PETSc.Mat().createDense(size=((r1 - r0, n), (None, p)), comm=pcomm)
    Y.setUp()
    B.assemble()
    Y.assemble()
    try:
        F.matSolve(B, Y)
        local = Y.getDenseArray().copy()
    finally:
        B.destroy()
        Y.destroy()
    if comm.Get_size() == 1:
        return local
    return np.vstack(comm.allgather(local))


class _PseudoInverse:
    """Shell operator A^+ = P_row G P_col for a generalised inverse G (A G A = A).

    For any G with A G A = A, ``A^+ = (A^+ A) G (A A^+)`` and ``A^+ A``,
    ``A A^+`` are the orthogonal projectors onto the complements of the
    right and left null spaces: ``P_row = I - N_R N_R^T``,
    ``P_col = I - N_L N_L^T``. G is the inverse of MUMPS's factorisation of
    A with null pivots fixed, a rank-d modification of A, hence a
    generalised inverse of A (rank additivity) when d is the nullity.
    """

    def __init__(self, ksp, NR: np.ndarray, NL: np.ndarray, r0: int, r1: int, comm):
        self.ksp, self.NR, self.NL = ksp, NR[r0:r1], NL[r0:r1]
        self.comm = comm
        self.solves = 0

    def _project(self, vec, N):
        if N.shape[1] == 0:
            return
        a = vec.getArray()
        c = N.T @ a
        if self.comm.Get_size() > 1:
            c = self.comm.allreduce(c)
        a -= N @ c

    def mult(self, mat, x, y):
        t = x.copy()
        self._project(t, self.NL)
        self.ksp.solve(t, y)
        self._project(y, self.NR)
        t.destroy()
        self.solves += 1

    def multTranspose(self, mat, x, y):
        t = x.copy()
        self._project(t, self.NR)
        self.ksp.solveTranspose(t, y)
        self._project(y, self.NL)
        t.destroy()
        self.solves += 1


def _lu_pinv(A, nsv, opts, knobs, smax, timer, want_left):
    """Null spaces and smallest nonzero triplets from ONE MUMPS LU of A (no A^T A).

    1. LU of A with null-pivot detection (ICNTL(24) = 1, CNTL(3) =
       ``mumps_null_rtol``): G = inverse of the fixed factorisation.
    2. Check ``|A G A x - A x| <= 1e-6 |A x|`` for a random x: G must be a
       generalised inverse, which fails when MUMPS missed a null pivot; then
       the method raises (the default method does not depend on MUMPS's count).
    3. ``N_R = range((I - G A) X)``, ``N_L = range((I - G^T A^T) Y)`` for
       random blocks X, Y (these are oblique projectors onto the null spaces,
       so a block wider than the nullity captures all of it, with no Krylov
       multiplicity problem).
    4. The largest singular triplets of ``A^+`` (SLEPc thick-restart Lanczos
       on the shell operator of :class:`_PseudoInverse`, options under
       ``<prefix>pinv_``) are ``1/sigma`` of the smallest nonzero ones of A;
       the right vectors of A^+ are the left ones of A and vice versa.
    The driver's Rayleigh-Ritz with A and residual checks then apply.
    """
    PETSc, SLEPc = _PETSc(), _SLEPc()
    n = A.getSize()[0]
    comm = A.getComm().tompi4py()
    info = {"its": 0}
    state = {"V": None, "U": None}
    ksp = PETSc.KSP().create(A.getComm())
    ksp.setOperators(A)
    ksp.setType(PETSc.KSP.Type.PREONLY)
    ksp.setOptionsPrefix(opts.prefix + "pinv_")
    pc = ksp.getPC()
    pc.setType(PETSc.PC.Type.LU)
    pc.setFactorSolverType("mumps")
    pc.setFactorSetUpSolverType()
    F = pc.getFactorMatrix()
    F.setMumpsIcntl(24, 1)
    F.setMumpsCntl(3, knobs["mumps_null_rtol"])
    with opts.inserted():
        ksp.setFromOptions()
    with timer("lu"):
        ksp.setUp()
    d_mumps = int(F.getMumpsInfog(28))
    info["null_dim_mumps"] = d_mumps
    x, y = A.createVecs()
    r0, r1 = x.getOwnershipRange()

    def solve_block(X, transpose=False):
        if not transpose and X.shape[1] > 1:
            # one multi-right-hand-side MUMPS solve (BLAS-3) instead of a loop
            try:
                with timer("matsolve"):
                    return _mat_solve(F, X, r0, r1, comm, A.getComm())
            except PETSc.Error:
                pass
        out = np.empty_like(X)
        for j in range(X.shape[1]):
            x.setArray(X[r0:r1, j])
            (ksp.solveTranspose if transpose else ksp.solve)(x, y)
            out[:, j] = _gather(y)
        return out

    def compute(nev):
        with timer("ginverse_check"):
            z = _random_block(n, 1, 7)
            az = _apply(A, z)
            err = np.linalg.norm(_apply(A, solve_block(az)) - az) / np.linalg.norm(az)
        if not np.isfinite(err) or err > 1e-6:
            raise SpectrumError(
                f"lu_pinv: the MUMPS factorisation with {d_mumps} null pivots is not a generalised inverse of "
                f"the matrix (|A G A x - A x| / |A x| = {err:.1e}); its null-pivot count is wrong. Use the "
                f"default method cross_sinvert, or change -{opts.prefix}mumps_null_rtol")
        with timer("null_spaces"):
            p = d_mumps + 4
            X = _random_block(n, p, 11)
            NR = _orthonormal(X - solve_block(_apply(A, X)))
            Y = _random_block(n, p, 13)
            NL = _orthonormal(Y - solve_block(_apply(A, Y, transpose=True), transpose=True))
            # keep the directions the projectors really produced (the rest is rounding)
            sR, WR, _ = _rayleigh_ritz(A, NR)
            sL, WL, _ = _rayleigh_ritz(A, NL, transpose=True)
            NR = WR[:, sR < knobs["null_rtol"] * smax]
            NL = WL[:, sL < knobs["null_rtol"] * smax]
        want = min(max(1, nev - NR.shape[1]) + 2, n - NR.shape[1])
        with timer("lanczos"):
            ctx = _PseudoInverse(ksp, NR, NL, r0, r1, comm)
            S = PETSc.Mat().createPython(A.getSizes(), ctx, comm=A.getComm())
            S.setUp()
            svd = SLEPc.SVD().create(A.getComm())
            svd.setOperators(S)
            svd.setOptionsPrefix(opts.prefix + "pinv_")
            svd.setWhichSingularTriplets(SLEPc.SVD.Which.LARGEST)
            svd.setDimensions(nsv=want)
            with opts.inserted():
                svd.setFromOptions()
                svd.solve()
            reason, nconv, its = svd.getConvergedReason(), svd.getConverged(), svd.getIterationNumber()
            info["its"] += its
            if reason < 0 or nconv < want:
                svd.destroy()
                S.destroy()
                raise SpectrumError(
                    f"lu_pinv: Lanczos on the pseudo-inverse stopped with reason {reason} after {its} iterations, "
                    f"{nconv} of {want} triplets converged (see -{opts.prefix}pinv_svd_converged_reason, "
                    f"-{opts.prefix}pinv_svd_max_it, -{opts.prefix}pinv_svd_ncv)")
            u, v = S.createVecs()
            Ua = np.empty((n, nconv))
            Va = np.empty((n, nconv))
            for i in range(nconv):
                svd.getSingularTriplet(i, u, v)
                # A^+ = V S^-1 U^T: its left vectors (u) are the right vectors of A and vice versa
                Va[:, i] = _gather(u)
                Ua[:, i] = _gather(v)
            info["pinv_solves"] = ctx.solves
            svd.destroy()
            S.destroy()
        state["V"] = np.hstack([NR, Va])
        state["U"] = np.hstack([NL, Ua])

    def right(nev):
        compute(nev)
        return state["V"]

    def left(nev):
        return state["U"]

    def cleanup():
        x.destroy()
        y.destroy()
        ksp.destroy()
    return right, (left if want_left else None), info, cleanup


_BUILDERS = {"cross_sinvert": _cross_sinvert, "cyclic_sinvert": _cyclic_sinvert, "lu_pinv": _lu_pinv}
for _m in METHODS:
    _BUILDERS.setdefault(_m, _slepc_svd)


# --------------------------------------------------------------------------- MUMPS cross-check

def mumps_null_pivots(A, rtol: float, prefix: str, timer=None) -> int:
    """Number of null pivots (INFOG(28)) of a MUMPS LU of A with ICNTL(24) = 1.

    CNTL(3) = ``rtol``: MUMPS then treats a pivot as null when its row is
    below ``rtol`` times the norm of the (preprocessed) matrix, i.e. relative
    to the scale of A, which is what makes the count independent of units.
    """
    PETSc = _PETSc()
    ksp = PETSc.KSP().create(A.getComm())
    try:
        ksp.setOperators(A)
        ksp.setType(PETSc.KSP.Type.PREONLY)
        ksp.setOptionsPrefix(prefix + "check_")
        pc = ksp.getPC()
        pc.setType(PETSc.PC.Type.LU)
        pc.setFactorSolverType("mumps")
        pc.setFactorSetUpSolverType()
        F = pc.getFactorMatrix()
        F.setMumpsIcntl(24, 1)
        F.setMumpsCntl(3, rtol)
        ksp.setFromOptions()
        t0 = time.perf_counter()
        ksp.setUp()
        if timer is not None:
            timer.t["mumps_lu"] = time.perf_counter() - t0
            entries = int(F.getMumpsInfog(29))  # negative: in millions
            timer.t["factor_entries"] = float(-entries * 1e6 if entries < 0 else entries)
        return int(F.getMumpsInfog(28))
    except PETSc.Error as exc:
        raise SpectrumError(f"MUMPS null-pivot factorisation failed: {exc}") from exc
    finally:
        ksp.destroy()


# --------------------------------------------------------------------------- driver

def _is_symmetric(A, smax: float) -> bool:
    """A == A^T up to rounding (k is symmetric while no contact slides)."""
    PETSc = _PETSc()
    At = A.transpose(PETSc.Mat())
    try:
        At.axpy(-1.0, A)
        return At.norm(PETSc.NormType.FROBENIUS) <= 1e-14 * smax * math.sqrt(A.getSize()[0])
    finally:
        At.destroy()


def _null_count(values: np.ndarray, smax: float, rtol: float) -> int:
    return int(np.count_nonzero(values < rtol * smax))


def smallest_singular_triplets(A, nsv: int = 10, comm=None, options_prefix: str = "granfail_svd_",
                               method: str | None = None, want_left: bool = True,
                               parameters: Mapping[str, Any] | None = None,
                               null_rtol: float | None = None, mumps_check: bool | None = None,
                               time_limit: float | None = None) -> SpectrumResult:
    """The ``nsv`` smallest singular triplets of the square PETSc AIJ Mat ``A``.

    ``A`` may live on any communicator (``comm`` is only checked against it).
    ``method`` (else ``-<prefix>method``, else ``auto``) is one of
    :data:`METHODS`; ``auto`` runs ``lu_pinv`` and, if that fails its checks,
    ``cross_sinvert`` (the reason is kept in ``details["fallback"]``).
    ``parameters`` override the method's default PETSc options (names
    relative to ``options_prefix``); entries in the options database under
    the prefix override both. Raises :class:`SpectrumError` when the solve
    does not converge or fails its residual checks, and ``ValueError`` for an
    unknown method or a bad argument.
    """
    kw = dict(comm=comm, options_prefix=options_prefix, want_left=want_left, parameters=parameters,
              null_rtol=null_rtol, mumps_check=mumps_check, time_limit=time_limit)
    if method is None:
        method = _knob(SolverOptions(options_prefix, {}), "method", None) or DEFAULT_METHOD
    if method != "auto":
        return _smallest(A, nsv, method=method, **kw)
    t0 = time.perf_counter()
    try:
        return _smallest(A, nsv, method="lu_pinv", **kw)
    except SpectrumError as first:
        try:
            res = _smallest(A, nsv, method="cross_sinvert", **kw)
        except SpectrumError as second:
            raise SpectrumError(f"auto: lu_pinv failed ({first}); cross_sinvert failed too ({second})") from second
        res.details["fallback"] = f"lu_pinv failed: {first}"
        res.solver = "auto -> " + res.solver
        res.wall_time = time.perf_counter() - t0
        return res


def _smallest(A, nsv, comm, options_prefix, method, want_left, parameters, null_rtol, mumps_check,
              time_limit) -> SpectrumResult:
    t_start = time.perf_counter()
    PETSc = _PETSc()
    if comm is not None:
        mine = A.getComm().tompi4py()
        theirs = comm.tompi4py() if hasattr(comm, "tompi4py") else comm
        if mine.Get_size() != theirs.Get_size():
            raise ValueError("comm does not match the communicator of the matrix")
    m, n = A.getSize()
    if m != n:
        raise ValueError(f"the matrix must be square, got {m} x {n}")
    if not (isinstance(nsv, (int, np.integer)) and nsv >= 1):
        raise ValueError(f"nsv={nsv!r}: must be a positive integer")
    if method not in METHODS:
        raise ValueError(f"unknown singular-value method {method!r}; choose one of auto, {', '.join(METHODS)}")
    opts = SolverOptions(options_prefix, METHODS[method], parameters)
    knobs = {name: _knob(opts, name, None) for name in _KNOBS if name != "method"}
    if null_rtol is not None:
        knobs["null_rtol"] = float(null_rtol)
    if mumps_check is not None:
        knobs["mumps_check"] = bool(mumps_check)
    if time_limit is not None:
        knobs["time_limit"] = float(time_limit)
    timer = _Timer()

    with timer("sigma_max"):
        smax = sigma_max_estimate(A, knobs["power_its"])
    if smax == 0.0:
        raise SpectrumError("the matrix is zero: no singular values to resolve")

    right, left, info, cleanup = _BUILDERS[method](A, nsv, opts, knobs, smax, timer, want_left)
    nev = min(int(nsv), n)
    grown = False
    try:
        while True:
            V = right(nev)
            sig, Vr, P = _rayleigh_ritz(A, V)
            null_dim = _null_count(sig, smax, knobs["null_rtol"])
            if null_dim < sig.shape[0] or nev >= n:
                break
            nev = min(2 * nev, n)  # every returned value is null: the null space may be larger
            grown = True
        k = max(min(int(nsv), sig.shape[0]), min(null_dim + 1, sig.shape[0]))
        sig, Vr, P = sig[:k], Vr[:, :k], P[:, :k]
        if sig.shape[0] < min(int(nsv), n):
            raise SpectrumError(f"{method}: only {sig.shape[0]} of {nsv} singular triplets were obtained "
                                + _HINT.format(p=opts.prefix))
        pair_tol = SMALL_RTOL * smax
        U = None
        if left is not None:
            U = P.copy()
            small = np.flatnonzero(sig < pair_tol)
            if small.size:
                # a symmetric A has the right vectors as left ones (up to the sign that the
                # pairing below fixes), which saves the A A^T solve
                Ul = Vr[:, small] if _is_symmetric(A, smax) else left(small.size)
                if Ul is None or Ul.shape[1] < small.size:
                    raise SpectrumError(f"{method}: the left singular subspace has fewer vectors "
                                        f"({0 if Ul is None else Ul.shape[1]}) than there are null or tiny "
                                        f"singular values ({small.size})")
                # the left vectors of the null/tiny group: smallest of A^T on span(Ul)
                _, Ug, _ = _rayleigh_ritz(A, Ul, transpose=True)
                Ug = Ug[:, :small.size]
                Vg = Vr[:, small]
                # pair the two groups: SVD of the projected block U_g^T A V_g
                M = Ug.T @ _apply(A, Vg)
                Pm, Sm, Qmt = np.linalg.svd(M)
                order = np.argsort(Sm, kind="stable")
                Vg = Vg @ Qmt.T[:, order]
                Ug = Ug @ Pm[:, order]
                sig_g = np.linalg.norm(_apply(A, Vg), axis=0)
                Vr[:, small] = Vg
                U[:, small] = Ug
                sig[small] = sig_g
            order = np.argsort(sig, kind="stable")
            sig, Vr, U = sig[order], Vr[:, order], U[:, order]
            r1 = np.linalg.norm(_apply(A, Vr) - U * sig, axis=0)
            r2 = np.linalg.norm(_apply(A, U, transpose=True) - Vr * sig, axis=0)
        else:
            AV = _apply(A, Vr)
            r1 = np.linalg.norm(_apply(A, AV, transpose=True) - Vr * sig ** 2, axis=0) / smax
            r2 = np.zeros_like(r1)
        residuals = np.column_stack([r1, r2])
        null_dim = _null_count(sig, smax, knobs["null_rtol"])
        worst = float(residuals.max())
        if worst > knobs["residual_rtol"] * smax:
            raise SpectrumError(
                f"{method}: residual {worst:.3e} = {worst / smax:.2e} sigma_max exceeds the tolerance "
                f"{knobs['residual_rtol']:.1e} sigma_max; the triplets are not trustworthy "
                + _HINT.format(p=opts.prefix))
    except PETSc.Error as exc:
        lines = [ln.strip("[0123456789] ") for ln in str(exc).splitlines()]
        what = next((ln for ln in reversed(lines) if ln and " at ./" not in ln and "() at " not in ln), "")
        raise SpectrumError(f"{method}: PETSc/SLEPc error {exc.ierr} during the solve: {what} "
                            + _HINT.format(p=opts.prefix)) from exc
    finally:
        cleanup()

    null_mumps = info.get("null_dim_mumps")  # lu_pinv factors A with null-pivot detection anyway
    if knobs["mumps_check"] and null_mumps is None:
        with timer("mumps_check"):
            null_mumps = mumps_null_pivots(A, knobs["mumps_null_rtol"], options_prefix, timer)
    opts.warn_unused(ignore=())
    effective = opts.effective()
    solver = (f"{method}: " + " ".join(f"-{opts.prefix}{k} {v}".rstrip() for k, v in sorted(effective.items()))
              + f" (target_rtol={knobs['target_rtol']:g}, null_rtol={knobs['null_rtol']:g})")
    return SpectrumResult(
        values=sig, right=Vr, left=U, residuals=residuals, sigma_max=smax, null_rtol=knobs["null_rtol"],
        null_dim=null_dim, null_dim_mumps=null_mumps, converged=True, solver=solver,
        wall_time=time.perf_counter() - t_start, nsv_requested=int(nsv), n_iterations=info["its"],
        method=method, options=effective, timings=dict(timer.t), grown=grown,
        details={k: v for k, v in info.items() if k != "its"})


def dense_singular_triplets(A_dense, nsv: int = 10, null_rtol: float = NULL_RTOL) -> SpectrumResult:
    """LAPACK reference (numpy.linalg.svd) with the same result type.

    Returns the ``nsv`` smallest triplets, more if the null space is larger
    (as the sparse driver does). ``A_dense`` is a numpy array or anything
    with ``toarray()``.
    """
    t0 = time.perf_counter()
    a = np.asarray(A_dense.toarray() if hasattr(A_dense, "toarray") else A_dense, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"the matrix must be square, got shape {a.shape}")
    if not (isinstance(nsv, (int, np.integer)) and nsv >= 1):
        raise ValueError(f"nsv={nsv!r}: must be a positive integer")
    u, s, vt = np.linalg.svd(a)
    smax = float(s[0]) if s.size else 0.0
    order = np.argsort(s, kind="stable")
    s, u, v = s[order], u[:, order], vt.T[:, order]
    null_all = _null_count(s, smax, null_rtol)
    k = min(s.shape[0], max(int(nsv), null_all + 1))
    s, u, v = s[:k], u[:, :k], v[:, :k]
    res = np.column_stack([np.linalg.norm(a @ v - u * s, axis=0), np.linalg.norm(a.T @ u - v * s, axis=0)])
    return SpectrumResult(values=s, right=v, left=u, residuals=res, sigma_max=smax, null_rtol=null_rtol,
                          null_dim=_null_count(s, smax, null_rtol), null_dim_mumps=None, converged=True,
                          solver="dense LAPACK gesdd (numpy.linalg.svd)", wall_time=time.perf_counter() - t0,
                          nsv_requested=int(nsv), method="dense", grown=k > nsv)
