"""Flutter: the eigenvalues of M^-1 k_tot with the largest growth rates against the damping
(measure (b) of docs/method/large-n.md)."""
from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .common import (_bordered_lu, _csr, _dense, constraint_basis)

#: DOFs up to which :func:`flutter_spectrum` uses LAPACK (nonsymmetric eig with left vectors)
FLUTTER_LAPACK_MAX_DOFS = 800
#: complex pairs whose undamped growth is below this fraction of their modal damping rate keep the
#: modal (first-order) damped growth: only those near or above the threshold are refined
REFINE_FRACTION = 0.5


def stiffness_proportional_damping(k, kn: float, kt: float, gamma_n: float, gamma_t: float, rtol: float = 1e-12):
    """The damping matrix ``C = c G S c^T`` of the contact law as ``beta k``,
    ``beta = gamma_n / kn``, valid when ``gamma_t / kt`` equals it (the
    paper's law: kn = kt = 1600, gamma_n = gamma_t = 6). Otherwise ValueError:
    assemble C as k with the law ``(kn, kt) -> (gamma_n, gamma_t)`` instead
    (``granfail.stiffness.assemble_coo(net, ContactLaw(kn=gamma_n,
    kt=gamma_t, mu=mu), dofs, geometric=False)``). Returns ``(C, beta)``."""
    beta = gamma_n / kn
    if abs(gamma_t / kt - beta) > rtol * max(abs(beta), 1e-300):
        raise ValueError(f"gamma_t/kt = {gamma_t / kt:.6g} differs from gamma_n/kn = {beta:.6g}: the damping "
                         "is not proportional to k; assemble C = c G S c^T instead")
    return beta * k, beta


def growth_rates(lam) -> tuple[np.ndarray, np.ndarray]:
    """Undamped growth rate ``g = |Im sqrt(lam)|`` and angular frequency
    ``omega = |Re sqrt(lam)|`` of ``M x'' = -k_tot x`` for eigenvalues ``lam``
    of ``M^-1 k_tot`` (``s^2 = -lam``); ``g = sqrt(-lam)`` for a real negative
    lam (divergence), 0 for a real positive one."""
    r = np.sqrt(np.asarray(lam, complex))
    return np.abs(r.imag), np.abs(r.real)


def modal_roots(lam, c_m) -> np.ndarray:
    """The two roots (..., 2) of ``s^2 + c_m s + lam = 0`` (complex, sorted
    by decreasing real part)."""
    lam = np.asarray(lam, complex)
    c = np.broadcast_to(np.asarray(c_m, complex), lam.shape)
    disc = np.sqrt(c * c - 4.0 * lam)
    s = np.stack([(-c + disc) / 2.0, (-c - disc) / 2.0], axis=-1)
    order = np.argsort(-s.real, axis=-1)
    return np.take_along_axis(s, order, axis=-1)


@dataclass
class FlutterResult:
    """Eigenvalues of ``M^-1 k_tot`` and what they imply for the dynamics
    (see :func:`flutter_spectrum`), sorted by decreasing damped growth.

    Per eigenvalue: ``lam``; ``growth`` (undamped, ``|Im sqrt lam|``),
    ``omega``; ``c_m`` (modal damping coefficient, 0 without damping),
    ``damping_rate = Re(c_m) / 2``; ``growth_damped = max Re s`` of ``s^2 +
    c_m s + lam = 0``, replaced by the exact exponent of the damped problem
    where ``refined`` (complex pairs and negative real values, with damping and
    ``refine``); ``is_complex`` (``|Im lam| > complex_rtol |lam|_max``).
    ``exact_growth_damped``: the largest real part of the full damped problem
    (dense path with ``exact=True``; None otherwise). ``complete``: all
    eigenvalues were computed (dense path).
    """

    lam: np.ndarray
    growth: np.ndarray
    omega: np.ndarray
    c_m: np.ndarray
    damping_rate: np.ndarray
    growth_damped: np.ndarray
    is_complex: np.ndarray
    refined: np.ndarray | None = None
    vectors: np.ndarray | None = field(default=None, repr=False)
    complete: bool = True
    n_removed: int = 0
    method: str = ""
    exact_growth_damped: float | None = None
    exact_exponents: np.ndarray | None = field(default=None, repr=False)
    lam_scale: float = math.nan
    wall_time: float = 0.0

    @property
    def n_complex_pairs(self) -> int:
        return int(np.count_nonzero(self.is_complex & (self.lam.imag > 0)))

    @property
    def flutter(self) -> bool:
        """A complex pair whose undamped growth beats its damping (damped growth > 0)."""
        return bool(np.any(self.is_complex & (self.growth_damped > 0)))

    @property
    def divergence(self) -> bool:
        """A real negative eigenvalue (a static instability of k_tot on the dynamics)."""
        return bool(np.any(~self.is_complex & (self.lam.real < 0) & (self.growth_damped > 0)))

    def summary(self) -> dict:
        """Scalars for a series (max over complex pairs, and over all)."""
        cx = self.is_complex
        ratio = np.where(self.damping_rate > 0, self.growth / np.where(self.damping_rate > 0, self.damping_rate, 1.0),
                         np.where(self.growth > 0, np.inf, 0.0))
        out = {"n_values": int(self.lam.size), "complete": self.complete, "n_complex_pairs": self.n_complex_pairs,
               "flutter": self.flutter, "divergence": self.divergence,
               "max_growth_complex": float(self.growth[cx].max()) if cx.any() else 0.0,
               "max_growth_damped_complex": float(self.growth_damped[cx].max()) if cx.any() else math.nan,
               "max_growth_over_damping_complex": float(ratio[cx].max()) if cx.any() else 0.0,
               "max_growth_damped": float(self.growth_damped.max()) if self.lam.size else math.nan,
               "min_lambda_real": float(self.lam.real.min()) if self.lam.size else math.nan,
               "max_im_over_re": float(np.max(np.abs(self.lam.imag[cx]) / np.abs(self.lam.real[cx])))
               if cx.any() else 0.0,
               "exact_growth_damped": self.exact_growth_damped, "method": self.method, "wall_time": self.wall_time}
        if cx.any():
            a = int(np.flatnonzero(cx)[np.argmax(self.growth_damped[cx])])
            out["worst_pair"] = {"lam_re": float(self.lam[a].real), "lam_im": float(abs(self.lam[a].imag)),
                                 "growth": float(self.growth[a]), "omega": float(self.omega[a]),
                                 "damping_rate": float(self.damping_rate[a]),
                                 "growth_damped": float(self.growth_damped[a])}
        return out


def _m_orthonormal(Z: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Z with ``Z^T M Z = I`` (M = diag(m)), same span."""
    if Z.shape[1] == 0:
        return Z
    sq = np.sqrt(m)
    Q, _ = np.linalg.qr(sq[:, None] * Z)
    return Q / sq[:, None]


def _lam_scale(K, m) -> float:
    """An upper estimate of |lambda| of M^-1 K: max row sum of |K| / m."""
    a = abs(K).sum(axis=1)
    a = np.asarray(a).ravel()
    return float(np.max(a / m)) if a.size else 1.0


def _finish_flutter(lam, X, W, K, C, m, complex_rtol, scale):
    """growth, damping and modal roots from eigenvalues, right X and left W vectors (pencil sense:
    W^H K = lam W^H M)."""
    g, om = growth_rates(lam)
    if C is not None and W is not None:
        CX = C @ X
        num = np.einsum("ij,ij->j", W.conj(), CX)
        den = np.einsum("ij,ij->j", W.conj(), m[:, None] * X)
        c_m = num / den
    else:
        c_m = np.zeros(lam.shape, complex)
    s = modal_roots(lam, c_m)
    gd = s[..., 0].real
    is_c = np.abs(lam.imag) > complex_rtol * scale
    # a real eigenvalue's roots: use the exact real part (no spurious imaginary noise)
    return g, om, c_m, c_m.real / 2.0, gd, is_c


def _refine_exponent(K, C, m, s, x, w, its: int = 6, rtol: float = 1e-13):
    """Two-sided Rayleigh-quotient iteration for ``(s^2 M + s C + K) x = 0``
    from the modal estimate: x <- Q(s)^-1 Q'(s) x, w <- Q(s)^-H Q'(s)^H w, then s
    the root nearest s of ``w^H Q(s) x = 0`` (locally cubic convergence).
    Returns ``(s, converged)``."""
    M = sp.diags(m.astype(complex), format="csc")
    Kc = sp.csc_matrix(K, dtype=complex)
    Cc = sp.csc_matrix(C, dtype=complex)
    for _ in range(its):
        Q = (s * s) * M + s * Cc + Kc
        try:
            lu = spla.splu(Q.tocsc())
        except RuntimeError:        # exactly singular: s is an exponent
            return s, True
        dQ = 2.0 * s * M + Cc
        x = lu.solve(dQ @ x)
        x /= np.linalg.norm(x)
        w = lu.solve(dQ.conj().T @ w, trans="H")
        w /= np.linalg.norm(w)
        a = np.vdot(w, M @ x)
        b = np.vdot(w, Cc @ x)
        c = np.vdot(w, Kc @ x)
        disc = np.sqrt(b * b - 4 * a * c)
        roots = np.array([(-b + disc) / (2 * a), (-b - disc) / (2 * a)])
        s_new = roots[np.argmin(np.abs(roots - s))]
        done = abs(s_new - s) <= rtol * abs(s_new)
        s = s_new
        if done:
            return s, True
    return s, False


def _refine_all(lam, X, W, K, C, m, gd, is_c, growth):
    """Exact damped growth of the modes that can grow: one member of each complex pair, and the real
    negative eigenvalues; ``gd`` updated in place, returns the mask of refined values."""
    refined = np.zeros(lam.shape, bool)
    Cs = _csr(C)
    Ks = _csr(K)
    for a in np.flatnonzero((is_c & (lam.imag > 0)) | (~is_c & (lam.real < 0))):
        c_m = np.vdot(W[:, a], Cs @ X[:, a]) / np.vdot(W[:, a], m * X[:, a])
        if is_c[a] and growth[a] < REFINE_FRACTION * c_m.real / 2.0:
            continue            # far below the damping: stable either way, the modal estimate stands
        s0 = modal_roots(lam[a], c_m)[0]
        s, ok = _refine_exponent(Ks, Cs, m, complex(s0), X[:, a].astype(complex), W[:, a].astype(complex))
        if ok and np.isfinite(s):
            gd[a] = s.real
            refined[a] = True
            if is_c[a]:      # the conjugate partner grows alike
                b = np.flatnonzero(is_c & (np.abs(lam - np.conj(lam[a])) <= 1e-9 * max(abs(lam[a]), 1e-300)))
                gd[b] = s.real
                refined[b] = True
    return refined


def damped_exponents(K, m, C=None, remove=None) -> np.ndarray:
    """All exponents s of ``(s^2 M + s C + K) x = 0`` (dense, companion
    linearisation, 2n of them) with the ``2 d`` exponents of the removed motions
    (null for K and C, deflated to ``s = +- i sqrt(rho)``) dropped. O((2n)^3)."""
    Kd = _dense(K)
    n = Kd.shape[0]
    m = np.asarray(m, float)
    Z = _m_orthonormal(constraint_basis(remove, n), m)
    d = Z.shape[1]
    rho = 10.0 * _lam_scale(Kd, m)
    if d:
        MZ = m[:, None] * Z
        Kd = Kd + rho * MZ @ MZ.T
    Cd = np.zeros((n, n)) if C is None else _dense(C)
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -Kd / m[:, None]
    A[n:, n:] = -Cd / m[:, None]
    s = np.linalg.eigvals(A)
    if d:
        drop = np.argsort(np.abs(s * s + rho))[:2 * d]
        s = np.delete(s, drop)
    return s[np.argsort(-s.real)]


def flutter_spectrum(k_tot, masses, damping=None, remove=None, n_values: int = 20, sigma: float = 0.0,
                     method: str = "auto", lapack_max_dofs: int = FLUTTER_LAPACK_MAX_DOFS, complex_rtol: float = 1e-9,
                     exact: bool | None = None, tol: float = 0.0, vectors: bool = False,
                     null_rtol: float = 1e-8, refine: bool = True) -> FlutterResult:
    """Eigenvalues of ``M^-1 k_tot`` with growth rates and the damping
    comparison (module docstring, (b)).

    ``k_tot`` (n, n) sparse or dense; ``masses`` (n,) the DOF masses
    (:func:`dof_masses`); ``damping``: None, or the damping matrix C (n, n)
    (e.g. ``beta k`` from :func:`stiffness_proportional_damping`);
    ``remove``: right null vectors of k_tot to deflate (the trivial motions:
    translations, free spins, rotational loops, whose exponents are 0); they
    are moved to ``rho = 10 max|lambda|`` by ``K' = K + rho M Z Z^T M`` (Z
    M-orthonormal), which leaves every other eigenvalue unchanged (Wielandt
    deflation), and dropped.

    Paths: ``dense`` (LAPACK eig with left and right vectors: all
    eigenvalues, ``complete``; with ``exact`` (default: n <= 400) also the
    full damped problem, :func:`damped_exponents`); ``sparse`` (ARPACK eigs
    of the pencil (K', M) in shift-invert mode at ``sigma``, the inverse by
    one sparse LU of ``[[K - sigma M, M Z], [Z^T M, -I / rho]]``; the
    ``n_values`` eigenvalues nearest sigma, whose left vectors come from one
    step of inverse iteration with a complex LU of ``(K - lam M)^H`` each).
    ``auto``: dense up to ``lapack_max_dofs`` DOFs.

    ``refine`` (with damping): the modes that can grow (one member of each
    complex pair whose undamped growth is at least ``REFINE_FRACTION`` of its
    damping rate, the negative real eigenvalues) get their exact damped
    exponent by a two-sided Rayleigh-quotient iteration on the quadratic
    problem, started from the modal root (one complex sparse LU of ``s^2 M +
    s C + K`` per step, 2-4 steps): the modal formula is only first-order
    accurate when C is not modal (C = beta k is not modal for k_tot = k +
    k_geo), and the flutter flag must be right near ``g = delta``.

    A pair counts as complex when ``|Im lam| > complex_rtol * max|lam|``
    (LAPACK returns exactly real values for real eigenvalues of a real
    matrix; the threshold only guards against split degenerate values).
    """
    t0 = _time.perf_counter()
    m = np.asarray(masses, float)
    n = m.shape[0]
    if k_tot.shape != (n, n):
        raise ValueError(f"k_tot is {k_tot.shape}, masses has {n} entries")
    Z = _m_orthonormal(constraint_basis(remove, n), m)
    d = Z.shape[1]
    scale = _lam_scale(k_tot, m)
    rho = 10.0 * scale
    if d:
        kz = np.linalg.norm(np.asarray(k_tot @ Z) / m[:, None], axis=0) / np.linalg.norm(Z, axis=0)
        if kz.max() > null_rtol * scale:
            raise ValueError(f"flutter_spectrum: the removed vectors must be right null vectors of k_tot "
                             f"(|M^-1 k_tot z| / |z| up to {kz.max():.3g}, above {null_rtol:.0e} max|lambda|); "
                             "use annihilated_subspace to pick them")
    C = None if damping is None else (damping.tocsr() if sp.issparse(damping) else np.asarray(damping, float))
    if method == "auto":
        method = "dense" if n <= lapack_max_dofs else "sparse"
    if method not in ("dense", "sparse"):
        raise ValueError(f"method={method!r}: choose auto, dense or sparse")
    MZ = m[:, None] * Z
    if method == "dense" or n - d <= n_values + 2:
        Kd = _dense(k_tot)
        Kp = Kd + rho * MZ @ MZ.T if d else Kd
        A = Kp / m[:, None]
        lam, U, X = sla.eig(A, left=True, right=True)
        # left vectors of A: u^H A = lam u^H; of the pencil (K, M): w = M^-1 u
        W = U / m[:, None]
        if d:
            keep = np.ones(n, bool)
            keep[np.argsort(np.abs(lam - rho))[:d]] = False
            lam, X, W = lam[keep], X[:, keep], W[:, keep]
        Cd = None if C is None else _dense(C)
        g, om, c_m, rate, gd, is_c = _finish_flutter(lam, X, W, Kd, Cd, m, complex_rtol, scale)
        ref = _refine_all(lam, X, W, Kd, Cd, m, gd, is_c, g) if (refine and C is not None) \
            else np.zeros(lam.shape, bool)
        if exact is None:
            exact = n <= 400
        ex, exs = None, None
        if exact:
            exs = damped_exponents(Kd, m, Cd, Z)
            ex = float(exs.real.max()) if exs.size else math.nan
        order = np.lexsort((-g, -gd))
        return FlutterResult(lam=lam[order], growth=g[order], omega=om[order], c_m=c_m[order],
                             damping_rate=rate[order], growth_damped=gd[order], is_complex=is_c[order],
                             refined=ref[order],
                             vectors=X[:, order] if vectors else None, complete=True, n_removed=d,
                             method="dense (LAPACK eig, left and right vectors)", exact_growth_damped=ex,
                             exact_exponents=exs, lam_scale=scale, wall_time=_time.perf_counter() - t0)
    K = _csr(k_tot)
    Mm = sp.diags(m, format="csr")
    lu, _, _ = _bordered_lu(K - sigma * Mm, MZ, MZ, -np.eye(d) / rho, "flutter_spectrum")

    def opinv(b):
        b = np.asarray(b).reshape(n, -1)
        dt = np.result_type(b.dtype, float)
        rhs = np.vstack([b, np.zeros((d, b.shape[1]), dt)])
        if np.iscomplexobj(rhs):
            x = lu.solve(np.ascontiguousarray(rhs.real)) + 1j * lu.solve(np.ascontiguousarray(rhs.imag))
        else:
            x = lu.solve(rhs)
        return x[:n]

    def kprime(x):
        x = np.asarray(x).reshape(n, -1)
        out = K @ x
        return out + rho * MZ @ (MZ.T @ x) if d else out

    Aop = spla.LinearOperator((n, n), matvec=lambda x: kprime(x).ravel(), matmat=kprime, dtype=float)
    Op = spla.LinearOperator((n, n), matvec=lambda b: opinv(b).ravel(), matmat=opinv, dtype=float)
    k_ev = min(n_values, n - d - 2)
    lam, X = spla.eigs(Aop, k=k_ev, M=Mm, sigma=sigma, OPinv=Op, which="LM", tol=tol,
                       ncv=min(n, max(2 * k_ev + 1, 40)))
    # left vectors: two inverse-iteration steps with (K - lam M)^H = K^T - conj(lam) M, once per
    # conjugate pair (the partner's left vector is the complex conjugate: K and M are real)
    W = np.zeros_like(X)
    rng = np.random.Generator(np.random.PCG64(1))
    for a, la in enumerate(lam):
        partner = [b for b in range(a) if abs(lam[b] - np.conj(la)) <= 1e-10 * scale and la.imag != 0
                   and np.sign(lam[b].imag) != np.sign(la.imag)]
        if partner:
            W[:, a] = W[:, partner[0]].conj()
            continue
        try:
            luh = spla.splu((K.T - np.conj(la) * Mm).tocsc().astype(complex))
            w = rng.standard_normal(n) + 0j
            for _ in range(2):
                w = luh.solve(w)
                w /= np.linalg.norm(w)
        except RuntimeError:  # exactly singular at lam
            w = np.full(n, np.nan, complex)
        W[:, a] = w
    Cs = None if C is None else C
    g, om, c_m, rate, gd, is_c = _finish_flutter(lam, X, W, K, Cs, m, complex_rtol, scale)
    ref = _refine_all(lam, X, W, K, Cs, m, gd, is_c, g) if (refine and C is not None) else np.zeros(lam.shape, bool)
    order = np.lexsort((-g, -gd))
    return FlutterResult(lam=lam[order], growth=g[order], omega=om[order], c_m=c_m[order], damping_rate=rate[order],
                         growth_damped=gd[order], is_complex=is_c[order], refined=ref[order],
                         vectors=X[:, order] if vectors else None,
                         complete=False, n_removed=d,
                         method=f"shift-invert eigs at sigma={sigma:.4g}, bordered SuperLU; {k_ev} values",
                         lam_scale=scale, wall_time=_time.perf_counter() - t0)
