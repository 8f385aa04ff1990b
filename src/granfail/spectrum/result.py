"""What a singular-value solve returns and how it is configured: constants, the
result and error types, the per-method PETSc defaults and the package-level knobs.

The error bounds B1-B5 that a :class:`SpectrumResult` guarantees are stated in
the :mod:`granfail.spectrum` package docstring.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

import numpy as np

from ..linalg.runtime import SolverOptions, option_string

#: default relative null threshold: sigma < NULL_RTOL * sigma_max is null (B4)
NULL_RTOL = 1e-10
#: default residual check (B1 of the package docstring): both residuals <= RESIDUAL_RTOL * sigma_max
RESIDUAL_RTOL = 1e-8
#: singular values below this times sigma_max form the "null/tiny" group: their eigenvalues of the
#: inverted operator are within a factor ~2 of the largest, 1/|tau| (tau = -(target_rtol sigma_max)^2);
#: their left vectors come from A^T, the others' from A v / sigma (so only these are Rayleigh quotients, B2)
SMALL_RTOL = 1e-6
DEFAULT_METHOD = "auto"
HINT = ("(run with -{p}eps_converged_reason -{p}eps_monitor, or -{p}svd_converged_reason for the svd_* "
        "methods, to see the iterations; -{p}eps_max_it / -{p}eps_tol / -{p}eps_ncv change the limits)")


#: what went wrong, as :attr:`SpectrumError.kind` (callers branch on it, never on the message)
ERROR_KINDS = (
    "not_converged",     # an outer iteration stopped before the wanted pairs converged
    "residual",          # the triplets fail the residual check B1
    "ambiguous_null",    # a value lies within its own residual of the null threshold (B4 undecided)
    "missed_null",       # fewer null values than MUMPS's null pivots, for a method that can miss some
    "factorisation",     # MUMPS failed, or its null-pivot count is not that of a generalised inverse
    "petsc",             # any other PETSc/SLEPc error during the solve
    "option",            # an option of the solve has a value it cannot take
    "degenerate",        # nothing to solve (a zero matrix), or too few vectors to pair
)


class SpectrumError(RuntimeError):
    """A singular-value solve did not converge or its answer failed the checks.

    ``kind`` is one of :data:`ERROR_KINDS`.
    """

    def __init__(self, message: str, kind: str):
        if kind not in ERROR_KINDS:
            raise ValueError(f"unknown SpectrumError kind {kind!r}")
        super().__init__(message)
        self.kind = kind

    def __reduce__(self):
        # pickled across MPI ranks: both arguments, not the message alone
        return type(self), (str(self), self.kind)


@dataclass
class SpectrumResult:
    """Smallest singular triplets ``A v_i = sigma_i u_i``, ascending.

    ``right``/``left`` are ``(n, k)`` arrays, identical on every rank, in the
    global row order of the matrix (``left`` is None if not requested).
    ``residuals`` is ``(k, 2)``: ``|A v - sigma u|`` and ``|A^T u - sigma v|``
    (without left vectors: ``|A^T A v - sigma^2 v| / sigma_max`` and 0).
    ``k >= nsv_requested``; it exceeds it when the null space is larger
    (the request grew until a non-null value was returned). ``pinv``:
    ``A^+ rhs`` for the ``rhs`` of the call, from the method's own
    factorisation (``lu_pinv``), else None.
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
    pinv: np.ndarray | None = field(default=None, repr=False)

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


def null_count(values: np.ndarray, smax: float, rtol: float) -> int:
    """How many values are null: below ``rtol * sigma_max`` (B4)."""
    return int(np.count_nonzero(values < rtol * smax))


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
    # options of the inner Lanczos on the pseudo-inverse live under <prefix>pinv_. Its tolerance: a
    # Ritz pair of A^+ with |A^+ v - theta u| <= tol theta gives |A u - sigma v| <= tol sigma_max for
    # A (apply A and divide by theta = 1/sigma), so 1e-10 keeps the subspace two decades inside
    # RESIDUAL_RTOL before the driver's Rayleigh-Ritz step with A (near failure at N = 16384: 20
    # solves instead of 28 for 1e-12, the same residuals, 1.6e-14 sigma_max, values 4e-14 apart)
    "lu_pinv": {"pinv_svd_type": "trlanczos", "pinv_svd_tol": 1e-10, "pinv_svd_max_it": 500},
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


@dataclass(frozen=True)
class Knobs:
    """The package-level settings of one solve (``-<prefix><name>`` in the options database).

    Defaults: the null threshold (B4), the shift ``tau`` of the
    shift-and-invert methods in units of sigma_max, the residual check (B1),
    the MUMPS cross-check and its pivot threshold, a wall-clock limit for the
    outer iterations (0: none) and the power iterations of sigma_max.
    """

    null_rtol: float = NULL_RTOL
    target_rtol: float = 1e-6
    residual_rtol: float = RESIDUAL_RTOL
    mumps_check: bool = True
    mumps_null_rtol: float = 1e-8
    time_limit: float = 0.0
    power_its: int = 40

    @classmethod
    def from_options(cls, opts: SolverOptions, **explicit) -> "Knobs":
        """Each knob from ``explicit`` (when not None), else the database, else the default.

        The database is read even when an explicit value wins, so that the
        option counts as used (no unused-option warning for it).
        """
        values = {}
        for f in fields(cls):
            values[f.name] = knob(opts, f.name, f.default)
            given = explicit.get(f.name)
            if given is not None:
                values[f.name] = type(f.default)(given)
        return cls(**values)


def knob(opts: SolverOptions, name: str, default):
    """A knob from the options database (``-<prefix><name>``, marked used), else from the caller's
    ``parameters``, else ``default``."""
    raw = opts.get(name)
    if raw is None:
        return default
    raw = option_string(raw)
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
        raise SpectrumError(f"option -{opts.prefix}{name} {raw!r}: not a valid {type(default).__name__}",
                            "option") from None
    return raw


class Timer:
    """Wall-clock seconds per named phase, summed over repeated entries (``with timer("lu"): ...``)."""

    def __init__(self):
        self.t: dict[str, float] = {}

    def __call__(self, name):
        timer = self

        class _Ctx:
            def __enter__(self):
                self.t0 = time.perf_counter()

            def __exit__(self, *exc):
                timer.t[name] = timer.t.get(name, 0.0) + time.perf_counter() - self.t0
        return _Ctx()


class SubspaceMethod:
    """What the driver needs from a method: right (and left) singular subspaces of A.

    ``right(nev)`` returns a replicated block whose span contains the ``nev``
    smallest right singular vectors (the driver's Rayleigh-Ritz with A,
    step 3, extracts them); ``left(nev)`` a block spanning the left vectors
    of the ``nev`` null/tiny values (step 4), or None if the method cannot
    give one. ``its`` counts the outer iterations, ``null_dim_mumps`` is the
    null-pivot count of a factorisation of A when the method makes one, and
    ``details()`` what else goes into :attr:`SpectrumResult.details`.
    ``symmetric`` is whether A == A^T, when the method found out (else None).
    ``null_bases()``, after each ``right``: None, or ``(N_R, N_L, s)``,
    orthonormal bases of the two null spaces whose columns satisfy
    ``|A n_i| = s_i`` below the null threshold (checked by the method), handed
    over once; then ``right`` and ``left`` return only the other columns
    (orthogonal to N_R, N_L) and the driver runs its Rayleigh-Ritz step on
    those only, which near failure (d = 244, N = 65536) saves the tall SVDs.
    Construct, use, then ``destroy()`` (the PETSc objects it holds).
    """

    def __init__(self, A, opts: SolverOptions, knobs: Knobs, smax: float, timer: Timer):
        self.A, self.opts, self.knobs, self.smax, self.timer = A, opts, knobs, smax, timer
        self.its = 0
        self.null_dim_mumps: int | None = None
        self.symmetric: bool | None = None

    def null_bases(self):
        return None

    def request_limit(self, n: int) -> int:
        """The most triplets the method can return for an n x n matrix: a Krylov solve needs a basis
        of at least one vector more than it is asked for, so n - 1 (lu_pinv: n)."""
        return max(n - 1, 1)

    def right(self, nev: int) -> np.ndarray:
        raise NotImplementedError

    def left(self, nev: int) -> np.ndarray | None:
        return None

    def details(self) -> dict:
        return {} if self.null_dim_mumps is None else {"null_dim_mumps": self.null_dim_mumps}

    def destroy(self) -> None:
        pass
