"""Smallest singular triplets of a stiffness matrix, and its null-space dimension.

The stiffness matrix k (Eq. 16) and k_tot (Eq. 23) are square, sparse,
nonsymmetric once a contact slides, and always singular (rigid translations
at least). The null modes and the smallest singular values
``k v_i = sigma_i u_i``, ``k^T u_i = sigma_i v_i`` are what the analysis of
Sec. III needs, at N = 16 in a test and at N = 65536 (192k DOF) under MPI.

Default method (``cross_sinvert``)
----------------------------------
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
3. Rayleigh-Ritz with A itself on the converged invariant subspace ``V``:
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
   ``C = A A^T``, paired with the right ones by a small two-sided
   projection ``U^T A V`` inside that group.
5. Checks: both residuals ``|A v - sigma u|`` and ``|A^T u - sigma v|`` must
   be below ``residual_rtol * sigma_max`` (default 1e-8); the solver's
   converged reason must be positive and it must return as many pairs as
   requested. Otherwise :class:`SpectrumError` is raised.

Null dimension: the number of ``sigma < null_rtol * sigma_max`` with
``null_rtol = 1e-10`` (``-granfail_svd_null_rtol``). Measured on DEM
stiffness matrices (N = 64 ... 65536, see scaling/bench_svd.py): the
computed null values are 1e-17 ... 1e-13 sigma_max, the smallest nonzero
ones 3e-3 (N = 64) down to ~1e-6 (N = 65536) sigma_max; a constructed
matrix with sigma_min = 1e-7 sigma_max (tests) is resolved to 1e-9 relative.
1e-10 sits three decades above the noise and three below the smallest
physical value. When all returned values are null the request grows
(doubling) until the largest returned value is not, so that the null
dimension is never capped by ``nsv``.

Independent cross-check: a MUMPS LU factorisation of A with null-pivot
detection (ICNTL(24) = 1) and the threshold CNTL(3) = ``mumps_null_rtol``
(1e-8) relative to the matrix norm; INFOG(28) is the number of null pivots,
reported as ``null_dim_mumps`` and compared (``null_dim_agrees``).
Disagreement is flagged, not raised: pivoting-based rank detection is a
heuristic.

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

``cross_sinvert`` (default)  as above.
``cyclic_sinvert``  EPS on ``H = [[0, A], [A^T, 0]]`` (eigenvalues
    ``+-sigma``), shift-and-invert at ``-target_rtol sigma_max`` with a MUMPS
    symmetric-indefinite factorisation; no squaring, but a Krylov method on H
    can miss members of a repeated zero eigenvalue.
``svd_cross``, ``svd_cyclic``, ``svd_lanczos``, ``svd_trlanczos``  SLEPc's
    SVD solvers with ``SVD_SMALLEST`` and no spectral transformation (naive).
``svd_cross_sinvert0``  SLEPc's cross solver, explicit matrix,
    shift-and-invert at target 0 (naive: factors a singular matrix).
All methods share the post-processing of steps 3-5, so their failures show
as exceptions, not as silently wrong answers.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ._petsc import SolverOptions

__all__ = ["SpectrumError", "SpectrumResult", "smallest_singular_triplets", "dense_singular_triplets",
           "METHODS", "DEFAULT_METHOD", "NULL_RTOL", "sigma_max_estimate"]

#: default relative null threshold: sigma < NULL_RTOL * sigma_max is null
NULL_RTOL = 1e-10
DEFAULT_METHOD = "cross_sinvert"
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
    method: str = DEFAULT_METHOD
    options: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    grown: bool = False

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
             "grown": self.grown}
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
    "cyclic_sinvert": _EPS_SINVERT_CHOLESKY,  # MUMPS Cholesky on an indefinite matrix = LDL^T (SYM=2)
    "svd_cross": {**_SVD_NAIVE, "svd_type": "cross"},
    "svd_cyclic": {**_SVD_NAIVE, "svd_type": "cyclic"},
    "svd_lanczos": {**_SVD_NAIVE, "svd_type": "lanczos"},
    "svd_trlanczos": {**_SVD_NAIVE, "svd_type": "trlanczos"},
    "svd_cross_sinvert0": {**_SVD_NAIVE, "svd_type": "cross", "svd_cross_explicitmatrix": True,
                           "svd_cross_st_type": "sinvert", "svd_cross_eps_target": 0.0,
                           "svd_cross_st_ksp_type": "preonly", "svd_cross_st_pc_type": "cholesky",
                           "svd_cross_st_pc_factor_mat_solver_type": "mumps"},
}
_KNOBS = {"method": None, "null_rtol": NULL_RTOL, "target_rtol": 1e-6, "residual_rtol": 1e-8,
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


def _mpi(A):
    return A.getComm().tompi4py()


def _gather(vec) -> np.ndarray:
    """A distributed Vec as a full numpy array on every rank (rank order = global order)."""
    comm = vec.getComm().tompi4py()
    local = vec.getArray(readonly=True).copy()
    if comm.Get_size() == 1:
        return local
    return np.concatenate(comm.allgather(local))


def _to_vec(template, full: np.ndarray):
    v = template.duplicate()
    r0, r1 = v.getOwnershipRange()
    v.setArray(full[r0:r1])
    return v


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
    w = M.createVecRight()
    st = eps.getST()
    vals = np.empty(nconv)
    vecs = np.empty((n, nconv))
    for i in range(nconv):
        vals[i] = eps.getEigenpair(i, vr).real
        # one more inverse-iteration step on the existing factorisation: it
        # damps the components along large eigenvalues, which dominate the
        # residual |A^T u - sigma v| of u = A v / sigma, by ~|tau| / lambda_max
        st.apply(vr, w)
        w.normalize()
        vecs[:, i] = _gather(w)
    vr.destroy()
    w.destroy()
    order = np.argsort(vals, kind="stable")
    return vals[order], vecs[:, order], its, eps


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
        return V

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
        return U

    def cleanup():
        for obj in (state["eps"], state["eps_left"], state["C"], B):
            if obj is not None:
                obj.destroy()
    return right, (left if want_left else None), info, cleanup


def _cyclic_sinvert(A, nsv, opts, knobs, smax, timer, want_left):
    """Right and left subspaces from the eigenvectors of H = [[0, A], [A^T, 0]]."""
    PETSc = _PETSc()
    n = A.getSize()[0]
    with timer("form"):
        H = _cyclic_matrix(A)
    target = -knobs["target_rtol"] * smax
    info = {"its": 0}
    state = {"eps": None, "Y": None}

    def solve(nev):
        with timer("eps_right"):
            # each sigma appears as +-sigma, so twice the pairs are needed
            vals, Y, its, state["eps"] = _eps_smallest(H, 2 * nev, target, opts, knobs["time_limit"],
                                                       state["eps"])
        info["its"] += its
        state["Y"] = Y
        return Y

    def right(nev):
        Y = solve(nev)
        return _split_cyclic(Y, n, H)[1]

    def left(nev):
        Y = state["Y"] if state["Y"] is not None else solve(nev)
        return _split_cyclic(Y, n, H)[0]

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
    rank = comm_py.Get_rank()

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
    H._granfail_layout = (starts, sizes, rank)
    At.destroy()
    return H


def _split_cyclic(Y: np.ndarray, n: int, H):
    """Rows of H's eigenvectors -> (u-part, v-part) in A's global numbering."""
    starts, sizes, _ = H._granfail_layout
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
                if knobs["time_limit"] > 0:
                    svd.setStoppingTest(_time_limit_stop(knobs["time_limit"], SLEPc, "svd"))
                state["svd"] = svd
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


_BUILDERS = {"cross_sinvert": _cross_sinvert, "cyclic_sinvert": _cyclic_sinvert}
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
        return int(F.getMumpsInfog(28))
    except PETSc.Error as exc:
        raise SpectrumError(f"MUMPS null-pivot factorisation failed: {exc}") from exc
    finally:
        ksp.destroy()


# --------------------------------------------------------------------------- driver

def _null_count(values: np.ndarray, smax: float, rtol: float) -> int:
    return int(np.count_nonzero(values < rtol * smax))


def smallest_singular_triplets(A, nsv: int = 10, comm=None, options_prefix: str = "granfail_svd_",
                               method: str | None = None, want_left: bool = True,
                               parameters: Mapping[str, Any] | None = None,
                               null_rtol: float | None = None, mumps_check: bool | None = None,
                               time_limit: float | None = None) -> SpectrumResult:
    """The ``nsv`` smallest singular triplets of the square PETSc AIJ Mat ``A``.

    ``A`` may live on any communicator (``comm`` is only checked against it).
    ``parameters`` override the method's default PETSc options (names
    relative to ``options_prefix``); entries in the options database under
    the prefix override both. Raises :class:`SpectrumError` when the solve
    does not converge or fails its residual checks, and ``ValueError`` for an
    unknown method or a bad argument.
    """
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
    base = SolverOptions(options_prefix, {})
    method = method if method is not None else _knob(base, "method", None) or DEFAULT_METHOD
    if method not in METHODS:
        raise ValueError(f"unknown singular-value method {method!r}; choose one of {', '.join(METHODS)}")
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
        pair_tol = 1e-6 * smax
        U = None
        if left is not None:
            U = P.copy()
            small = np.flatnonzero(sig < pair_tol)
            if small.size:
                Ul = left(nev)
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
        raise SpectrumError(f"{method}: PETSc/SLEPc error during the solve: {exc} "
                            + _HINT.format(p=opts.prefix)) from exc
    finally:
        cleanup()

    null_mumps = None
    if knobs["mumps_check"]:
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
        method=method, options=effective, timings=dict(timer.t), grown=grown)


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
