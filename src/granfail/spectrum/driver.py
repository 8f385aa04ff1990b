"""The driver: :func:`smallest_singular_triplets` (any method, the ``auto``
fallback, the post-processing shared by all methods: Rayleigh-Ritz with A,
left vectors, checks B1 of the :mod:`granfail.spectrum` docstring, the MUMPS
cross-check) and the LAPACK reference :func:`dense_singular_triplets`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ..linalg.runtime import SolverOptions
from ..linalg.blocks import apply, is_symmetric, mumps_lu, mumps_setup, orthonormal, rayleigh_ritz, release
from .cross_sinvert import CrossSinvert
from .cyclic_sinvert import CyclicSinvert
from .lu_pinv import LuPinv
from .result import (DEFAULT_METHOD, HINT, METHODS, NULL_RTOL, SMALL_RTOL, Knobs, SpectrumError, SpectrumResult,
                     Timer, knob, null_count)
from .slepc_svd import SlepcSVD


def _PETSc():
    from ..linalg.runtime import PETSc
    return PETSc


#: the class that computes the subspaces for each method name
CLASSES = {name: SlepcSVD for name in METHODS}
CLASSES.update(cross_sinvert=CrossSinvert, cyclic_sinvert=CyclicSinvert, lu_pinv=LuPinv)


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


#: relative accuracy of sigma_max, which sets the null threshold null_rtol * sigma_max
SIGMA_MAX_RTOL = 1e-10


def _sigma_max(A, power_its: int) -> float:
    """sigma_max to SIGMA_MAX_RTOL relative (:func:`granfail.linalg.sigma_max.sigma_max`,
    Lanczos with a checked bound; about 0.1-0.3 of one LU at N >= 4096). If
    it does not converge, the power-iteration lower bound of
    :func:`sigma_max_estimate` (within about 1 %) is used instead: the null
    threshold then moves by that much, which the null gap of DEM matrices
    (orders of magnitude) absorbs."""
    from ..linalg.sigma_max import sigma_max
    try:
        return sigma_max(A, rtol=SIGMA_MAX_RTOL).value
    except RuntimeError:
        return sigma_max_estimate(A, power_its)


def mumps_null_pivots(A, rtol: float, prefix: str, timer=None) -> int:
    """Number of null pivots (INFOG(28)) of a MUMPS LU of A with ICNTL(24) = 1, CNTL(3) = ``rtol``.

    The cross-check of the null dimension (options ``-<prefix>check_*``);
    see :func:`granfail.linalg.blocks.mumps_null_pivot_detection` for the threshold.
    """
    PETSc = _PETSc()
    ksp = F = None
    try:
        ksp, F = mumps_lu(A, prefix + "check_", rtol)
        t0 = time.perf_counter()
        mumps_setup(ksp)
        if timer is not None:
            timer.t["mumps_lu"] = time.perf_counter() - t0
            entries = int(F.getMumpsInfog(29))  # negative: in millions
            timer.t["factor_entries"] = float(-entries * 1e6 if entries < 0 else entries)
        return int(F.getMumpsInfog(28))
    except PETSc.Error as exc:
        raise SpectrumError(f"MUMPS null-pivot factorisation failed: {exc}", "factorisation") from exc
    finally:
        F = None  # the factor's Python handle first (release() says why)
        release(ksp)


def smallest_singular_triplets(A, nsv: int = 10, comm=None, options_prefix: str = "granfail_svd_",
                               method: str | None = None, want_left: bool = True,
                               parameters: Mapping[str, Any] | None = None,
                               null_rtol: float | None = None, mumps_check: bool | None = None,
                               time_limit: float | None = None, rhs=None) -> SpectrumResult:
    """The ``nsv`` smallest singular triplets of the square PETSc AIJ Mat ``A``.

    ``A`` may live on any communicator (``comm`` is only checked against it).
    ``method`` (else ``-<prefix>method``, else ``auto``) is one of
    :data:`METHODS`; ``auto`` runs ``lu_pinv`` and, if that fails its checks,
    ``cross_sinvert`` (the reason is kept in ``details["fallback"]``).
    ``parameters`` override the method's default PETSc options (names
    relative to ``options_prefix``); entries in the options database under
    the prefix override both. Raises :class:`SpectrumError` when the solve
    does not converge or fails its residual checks (B1), and ``ValueError``
    for an unknown method or a bad argument. The result satisfies B1-B5 of
    the :mod:`granfail.spectrum` docstring. ``rhs`` (a replicated vector):
    ``result.pinv`` is then ``A^+ rhs`` from ``lu_pinv``'s factorisation and
    the result's null bases (:meth:`LuPinv.pinv_solve`), or None when
    another method answered or its residual check failed.
    """
    kw = dict(comm=comm, options_prefix=options_prefix, want_left=want_left, parameters=parameters,
              null_rtol=null_rtol, mumps_check=mumps_check, time_limit=time_limit, rhs=rhs)
    if method is None:
        method = knob(SolverOptions(options_prefix, {}), "method", None) or DEFAULT_METHOD
    if method != "auto":
        return _smallest(A, nsv, method=method, **kw)
    t0 = time.perf_counter()
    try:
        return _smallest(A, nsv, method="lu_pinv", **kw)
    except SpectrumError as first:
        try:
            res = _smallest(A, nsv, method="cross_sinvert", **kw)
        except SpectrumError as second:
            raise SpectrumError(f"auto: lu_pinv failed ({first}); cross_sinvert failed too ({second})",
                                second.kind) from second
        res.details["fallback"] = f"lu_pinv failed: {first}"
        res.solver = "auto -> " + res.solver
        res.wall_time = time.perf_counter() - t0
        return res


def _check_arguments(A, nsv, comm, method) -> int:
    """Reject a bad call before any work; returns n."""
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
    return n


def _pair_left(A, solver, sig, Vr, U, small, symmetric: bool, method: str) -> None:
    """Left vectors of the null/tiny group (step 4), written into U, Vr and sig in place.

    They cannot be ``A v / sigma``: the smallest of A^T on the method's left
    block, paired with the right ones by the SVD of ``U_g^T A V_g``. A null basis
    the method handed over (:meth:`~granfail.spectrum.result.SubspaceMethod.null_bases`)
    is already in U and not part of ``small``, nor of the method's left block.
    """
    # a symmetric A has the right vectors as left ones (up to the sign that the
    # pairing below fixes), which saves the A A^T solve
    Ul = Vr[:, small] if symmetric else solver.left(small.size)
    if Ul is None or Ul.shape[1] < small.size:
        raise SpectrumError(f"{method}: the left singular subspace has fewer vectors "
                            f"({0 if Ul is None else Ul.shape[1]}) than there are null or tiny "
                            f"singular values ({small.size})", "degenerate")
    # the left vectors of the null/tiny group: smallest of A^T on span(Ul)
    _, Ug, _ = rayleigh_ritz(A, Ul, transpose=True)
    Ug = Ug[:, :small.size]
    Vg = Vr[:, small]
    # pair the two groups: SVD of the projected block U_g^T A V_g
    M = Ug.T @ apply(A, Vg)
    Pm, Sm, Qmt = np.linalg.svd(M)
    order = np.argsort(Sm, kind="stable")
    Vg = Vg @ Qmt.T[:, order]
    Ug = Ug @ Pm[:, order]
    Vr[:, small] = Vg
    U[:, small] = Ug
    sig[small] = np.linalg.norm(apply(A, Vg), axis=0)


def _ritz(A, V, known):
    """Step 3 on the method's block: (sig, Vr, P, mask of the known null columns), ascending.

    With ``known = (N_R, N_L, s)`` from the method (a verified null basis; V
    then holds only the other columns) the thin SVD runs on V alone; the null
    columns keep ``sigma = s = |A n|`` and take N_L as their left vectors (any
    orthonormal bases of the two null spaces pair up: ``|A n - s u| <= 2 s`` and
    ``|A^T u - s n| <= |A^T u| + s``, both below twice the null threshold). V is
    orthogonal to N_R (the method projects it out), so by Weyl's inequality
    joining the two changes no value by more than ``|A N_R|_2``.
    """
    if known is None:
        sig, Vr, P = rayleigh_ritz(A, V)
        return sig, Vr, P, np.zeros(sig.shape[0], dtype=bool)
    NR, NL, s = known
    d = NR.shape[1]
    # V must lie in the complement of N_R: a block as wide as that complement (a request near the
    # number of DOFs) spans N_R too, and would give each null direction a second time. Two passes of
    # the projection, then the rank of what is left (a column inside N_R leaves only rounding)
    for _ in range(2):
        V = V - NR @ (NR.T @ V)
    V = orthonormal(V)
    s2, V2, P2 = rayleigh_ritz(A, V) if V.shape[1] else (np.zeros(0), V, V)
    sig = np.concatenate([s, s2])
    order = np.argsort(sig, kind="stable")
    mask = np.concatenate([np.ones(d, dtype=bool), np.zeros(s2.shape[0], dtype=bool)])
    # the result blocks are written once, in order, and each null basis is let go as soon as it is
    # copied (near failure each block is 360 MB; the caller hands ``known`` over as a list)
    Vr = np.empty((V.shape[0], sig.shape[0]), order="F")
    for j, i in enumerate(order):
        Vr[:, j] = NR[:, i] if i < d else V2[:, i - d]
    NR = known[0] = None
    P = np.empty_like(Vr)
    for j, i in enumerate(order):
        P[:, j] = NL[:, i] if i < d else P2[:, i - d]
    return sig[order], Vr, P, mask[order]


def _residual_norms(A, X: np.ndarray, Y: np.ndarray, sig: np.ndarray, transpose: bool = False) -> np.ndarray:
    """``|A X_i - sigma_i Y_i|`` (or with A^T), 32 columns at a time: near failure X has 245 columns
    of 188653 rows, and whole-block products would hold three more such blocks at the peak."""
    PETSc = _PETSc()
    At = A.transpose(PETSc.Mat()) if transpose else None
    out = np.empty(X.shape[1])
    try:
        for j0 in range(0, X.shape[1], 32):
            j1 = min(j0 + 32, X.shape[1])
            out[j0:j1] = np.linalg.norm(apply(A if At is None else At, X[:, j0:j1]) - Y[:, j0:j1] * sig[j0:j1], axis=0)
    finally:
        if At is not None:
            At.destroy()
    return out


def _triplets(A, solver, nsv: int, n: int, knobs: Knobs, smax: float, want_left: bool, opts, method):
    """Steps 3-4 and the residual check B1 on the method's subspaces: (sig, V, U, residuals, grown)."""
    limit = solver.request_limit(n)
    nev = min(int(nsv), limit)
    grown = False
    while True:
        V = solver.right(nev)
        known = solver.null_bases()
        known = None if known is None else list(known)
        sig, Vr, P, is_known = _ritz(A, V, known)
        del known, V
        null_dim = null_count(sig, smax, knobs.null_rtol)
        if null_dim < sig.shape[0] or nev >= limit:
            break
        nev = min(2 * nev, limit)  # every returned value is null: the null space may be larger
        grown = True
    k = max(min(int(nsv), limit, sig.shape[0]), min(null_dim + 1, sig.shape[0]))
    sig, Vr, P, is_known = sig[:k], Vr[:, :k], P[:, :k], is_known[:k]
    if sig.shape[0] < min(int(nsv), limit):
        raise SpectrumError(f"{method}: only {sig.shape[0]} of {nsv} singular triplets were obtained "
                            + HINT.format(p=opts.prefix), "not_converged")
    symmetric = solver.symmetric if solver.symmetric is not None else is_symmetric(A, smax)
    U = None
    if want_left:
        U = P
        small = np.flatnonzero((sig < SMALL_RTOL * smax) & ~is_known)
        if small.size:
            _pair_left(A, solver, sig, Vr, U, small, symmetric, method)
        order = np.argsort(sig, kind="stable")
        if (order != np.arange(order.size)).any():
            sig, Vr, U = sig[order], Vr[:, order], U[:, order]
        r1 = _residual_norms(A, Vr, U, sig)
        # A^T = A entry by entry to 1e-14 sigma_max when symmetric: the same residual to that rounding
        r2 = _residual_norms(A, U, Vr, sig, transpose=not symmetric)
    else:
        AV = apply(A, Vr)
        r1 = np.linalg.norm(apply(A, AV, transpose=True) - Vr * sig ** 2, axis=0) / smax
        r2 = np.zeros_like(r1)
    residuals = np.column_stack([r1, r2])
    worst = float(residuals.max())
    if worst > knobs.residual_rtol * smax:
        raise SpectrumError(
            f"{method}: residual {worst:.3e} = {worst / smax:.2e} sigma_max exceeds the tolerance "
            f"{knobs.residual_rtol:.1e} sigma_max; the triplets are not trustworthy "
            + HINT.format(p=opts.prefix), "residual")
    _check_null_decided(sig, residuals, smax, knobs.null_rtol, want_left, method, opts.prefix)
    return sig, Vr, U, residuals, grown


def value_intervals(sig: np.ndarray, residuals: np.ndarray, smax: float, paired: bool):
    """(lower, upper) bounds of the exact singular value near each computed one (B2).

    With left vectors, a singular value lies within ``rho_i = max(r1_i, r2_i)``
    of sigma_i; without them (``residuals[:, 0]`` is ``|A^T A v - sigma^2 v| /
    sigma_max``) an eigenvalue of A^T A lies within ``sigma_max r1_i`` of
    sigma_i^2.
    """
    if paired:
        rho = residuals.max(axis=1)
        return np.maximum(sig - rho, 0.0), sig + rho
    r = smax * residuals[:, 0]
    return np.sqrt(np.maximum(sig ** 2 - r, 0.0)), np.sqrt(sig ** 2 + r)


def _check_null_decided(sig, residuals, smax, null_rtol, paired, method, prefix) -> None:
    """Raise when a value's own bound (B2) reaches across the null threshold (B4 undecided).

    Such a value could be null or not, so the null dimension the result would
    report is not supported by its residuals: a method whose vectors carry
    errors near ``null_rtol sigma_max`` must fail here, not return a count.
    """
    cut = null_rtol * smax
    lo, hi = value_intervals(sig, residuals, smax, paired)
    bad = np.flatnonzero((lo < cut) & (hi >= cut))
    if bad.size:
        i = int(bad[0])
        raise SpectrumError(
            f"{method}: the null dimension is undecided: singular value {sig[i] / smax:.2e} sigma_max has a "
            f"bound [{lo[i] / smax:.2e}, {hi[i] / smax:.2e}] sigma_max across the null threshold "
            f"{null_rtol:.1e} sigma_max ({bad.size} value(s) so; -{prefix}null_rtol moves the threshold)",
            "ambiguous_null")


def _check_rhs(rhs, n: int) -> None:
    if rhs is not None and np.shape(rhs) != (n,):
        raise ValueError(f"rhs has shape {np.shape(rhs)}, the matrix {n} rows: one vector of {n} entries")


def _details(solver, nsv: int, n: int) -> dict:
    """The method's details, and ``request_capped`` (the most it can return) when ``nsv`` exceeds that."""
    out = solver.details()
    limit = solver.request_limit(n)
    if nsv > limit:
        out["request_capped"] = limit
    return out


def _smallest(A, nsv, comm, options_prefix, method, want_left, parameters, null_rtol, mumps_check,
              time_limit, rhs=None) -> SpectrumResult:
    t_start = time.perf_counter()
    PETSc = _PETSc()
    n = _check_arguments(A, nsv, comm, method)
    _check_rhs(rhs, n)
    opts = SolverOptions(options_prefix, METHODS[method], parameters)
    knobs = Knobs.from_options(opts, null_rtol=null_rtol, mumps_check=mumps_check, time_limit=time_limit)
    timer = Timer()

    with timer("sigma_max"):
        smax = _sigma_max(A, knobs.power_its)
    if smax == 0.0:
        raise SpectrumError("the matrix is zero: no singular values to resolve", "degenerate")

    solver = CLASSES[method](A, opts, knobs, smax, timer)
    pinv = None
    try:
        sig, Vr, U, residuals, grown = _triplets(A, solver, nsv, n, knobs, smax, want_left, opts, method)
        if rhs is not None and isinstance(solver, LuPinv) and U is not None:
            d = null_count(sig, smax, knobs.null_rtol)
            with timer("pinv_solve"):
                pinv = solver.pinv_solve(np.asarray(rhs, float), Vr[:, :d], U[:, :d])
    except PETSc.Error as exc:
        lines = [ln.strip("[0123456789] ") for ln in str(exc).splitlines()]
        what = next((ln for ln in reversed(lines) if ln and " at ./" not in ln and "() at " not in ln), "")
        raise SpectrumError(f"{method}: PETSc/SLEPc error {exc.ierr} during the solve: {what} "
                            + HINT.format(p=opts.prefix), "petsc") from exc
    finally:
        solver.destroy()

    null_dim = null_count(sig, smax, knobs.null_rtol)
    null_mumps = solver.null_dim_mumps  # lu_pinv factors A with null-pivot detection anyway
    if knobs.mumps_check and null_mumps is None:
        with timer("mumps_check"):
            null_mumps = mumps_null_pivots(A, knobs.mumps_null_rtol, options_prefix, timer)
    if isinstance(solver, SlepcSVD) and null_mumps is not None and null_mumps > null_dim:
        # a single-vector Krylov solver can stop after some members of a repeated zero and
        # return accurate triplets that are not the smallest; its checks cannot see that,
        # the independent pivot count can (the robust methods do not rely on MUMPS's count)
        raise SpectrumError(f"{method}: {null_dim} null singular values found where MUMPS's factorisation "
                            f"has {null_mumps} null pivots: the solver missed members of the null space "
                            "(use lu_pinv or cross_sinvert)", "missed_null")
    opts.warn_unused(ignore=())
    effective = opts.effective()
    solver_text = (f"{method}: " + " ".join(f"-{opts.prefix}{k} {v}".rstrip() for k, v in sorted(effective.items()))
                   + f" (target_rtol={knobs.target_rtol:g}, null_rtol={knobs.null_rtol:g})")
    return SpectrumResult(
        values=sig, right=Vr, left=U, residuals=residuals, sigma_max=smax, null_rtol=knobs.null_rtol,
        null_dim=null_dim, null_dim_mumps=null_mumps, converged=True, solver=solver_text,
        wall_time=time.perf_counter() - t_start, nsv_requested=int(nsv), n_iterations=solver.its,
        method=method, options=effective, timings=dict(timer.t), grown=grown, details=_details(solver, nsv, n),
        pinv=pinv)


@dataclass
class NullSpaces:
    """Orthonormal bases of the right and left null spaces of A, (n, d) each, identical on every
    rank; ``norms`` are ``|A q|`` of the right columns (each below ``null_rtol * sigma_max``)."""

    right: np.ndarray
    left: np.ndarray
    norms: np.ndarray
    sigma_max: float
    null_rtol: float
    method: str
    pinv: np.ndarray | None = field(default=None, repr=False)   # A^+ rhs when asked for (null_spaces)

    @property
    def dim(self) -> int:
        return int(self.right.shape[1])


def null_spaces(A, comm=None, options_prefix: str = "granfail_svd_", null_rtol: float | None = None,
                rhs=None) -> NullSpaces:
    """The null spaces of A alone, without its smallest nonzero triplets: steps 1-3 of ``lu_pinv``
    (one LU with null pivots, the generalised-inverse check, the bases from the two oblique
    projectors), which is what a pseudoinverse needs and a small part of a whole spectrum's cost.

    When the factorisation is no generalised inverse (MUMPS miscounted its null pivots), the right
    and left bases differ in size (a direction lost in rounding or missed by the pivots) or a PETSc
    error occurs, the null part of :func:`smallest_singular_triplets` (``auto``) is returned
    instead; its checks then apply. Options as for :func:`smallest_singular_triplets` under
    ``options_prefix`` (the ``lu_pinv`` ones). ``rhs``: ``pinv`` is then ``A^+ rhs`` from the
    same factorisation (:meth:`LuPinv.pinv_solve`), or None (the fallback, or a failed residual check).
    """
    PETSc = _PETSc()
    _check_rhs(rhs, _check_arguments(A, 1, comm, "lu_pinv"))
    opts = SolverOptions(options_prefix, METHODS["lu_pinv"], None)
    knobs = Knobs.from_options(opts, null_rtol=null_rtol)
    smax = _sigma_max(A, knobs.power_its)
    if smax == 0.0:
        raise SpectrumError("the matrix is zero: no singular values to resolve", "degenerate")
    try:
        solver = LuPinv(A, opts, knobs, smax, Timer())
        try:
            NR, NL, s = solver._null_spaces(strict=True)
            x = None if rhs is None else solver.pinv_solve(np.asarray(rhs, float), NR, NL)
        finally:
            solver.destroy()
        return NullSpaces(NR, NL, np.asarray(s), smax, knobs.null_rtol, "lu_pinv null bases", pinv=x)
    except (SpectrumError, PETSc.Error):
        res = smallest_singular_triplets(A, nsv=10, comm=comm, options_prefix=options_prefix, null_rtol=null_rtol,
                                         rhs=rhs)
        d = res.null_dim
        return NullSpaces(res.right[:, :d], res.left[:, :d], res.values[:d], res.sigma_max, res.null_rtol,
                          f"the null part of {res.method}", pinv=res.pinv)


def dense_singular_triplets(A_dense, nsv: int = 10, null_rtol: float = NULL_RTOL) -> SpectrumResult:
    """LAPACK reference (numpy.linalg.svd) with the same result type.

    Returns the ``nsv`` smallest triplets, more if the null space is larger
    (as the sparse driver does). ``A_dense`` is a numpy array or anything
    with ``toarray()``.
    """
    return dense_spectrum_and_pinv(A_dense, None, nsv, null_rtol)[0]


def dense_spectrum_and_pinv(A_dense, rhs, nsv: int = 10, null_rtol: float = NULL_RTOL):
    """:func:`dense_singular_triplets` and ``A^+ rhs`` from the same SVD.

    The pseudo-inverse inverts exactly the singular values the result does
    not count as null (``sigma >= null_rtol * sigma_max``), so the velocity
    it gives and the null space reported are complementary by construction
    (numpy.linalg.pinv would cost a second SVD and cut at ``>`` instead).
    ``rhs`` None: the second item is None.
    """
    t0 = time.perf_counter()
    a = np.asarray(A_dense.toarray() if hasattr(A_dense, "toarray") else A_dense, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"the matrix must be square, got shape {a.shape}")
    if not (isinstance(nsv, (int, np.integer)) and nsv >= 1):
        raise ValueError(f"nsv={nsv!r}: must be a positive integer")
    if rhs is not None:
        rhs = np.asarray(rhs, dtype=float)
        if rhs.shape[0] != a.shape[0]:
            raise ValueError(f"rhs has {rhs.shape[0]} rows, the matrix {a.shape[0]}")
    u, s, vt = np.linalg.svd(a)
    smax = float(s[0]) if s.size else 0.0
    x = None
    if rhs is not None:
        keep = s >= null_rtol * smax          # the complement of null_count's set
        x = vt[keep].T @ ((u[:, keep].T @ rhs) / (s[keep] if rhs.ndim == 1 else s[keep, None]))
    order = np.argsort(s, kind="stable")
    s, u, v = s[order], u[:, order], vt.T[:, order]
    null_all = null_count(s, smax, null_rtol)
    k = min(s.shape[0], max(int(nsv), null_all + 1))
    s, u, v = s[:k], u[:, :k], v[:, :k]
    res = np.column_stack([np.linalg.norm(a @ v - u * s, axis=0), np.linalg.norm(a.T @ u - v * s, axis=0)])
    return SpectrumResult(values=s, right=v, left=u, residuals=res, sigma_max=smax, null_rtol=null_rtol,
                          null_dim=null_count(s, smax, null_rtol), null_dim_mumps=None, converged=True,
                          solver="dense LAPACK gesdd (numpy.linalg.svd)", wall_time=time.perf_counter() - t0,
                          nsv_requested=int(nsv), method="dense", grown=k > nsv), x
