"""What the stability measures share: the bases of the motions to take out and of the admissible
subspace, the masses of the DOFs, the symmetric part, and a bordered LU (docs/method/large-n.md)."""
from __future__ import annotations


import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla


_EPS = np.finfo(float).eps


class StabilityError(RuntimeError):
    """A solve of this package failed (a singular bordered matrix: the
    ``remove`` basis does not cover the null space it must)."""


def _csr(a) -> sp.csr_matrix:
    return a.tocsr() if sp.issparse(a) else sp.csr_matrix(np.asarray(a, float))


def _dense(a) -> np.ndarray:
    return a.toarray() if sp.issparse(a) else np.asarray(a, float)


def _columns(vectors, n: int) -> np.ndarray:
    """(n, d) array from None, an (n, d) or (d, n) array, or a list of vectors."""
    if vectors is None:
        return np.zeros((n, 0))
    if isinstance(vectors, (list, tuple)):
        if len(vectors) == 0:
            return np.zeros((n, 0))
        parts = [np.asarray(v, float).reshape(n, -1) for v in vectors]
        return np.concatenate(parts, axis=1)
    V = np.asarray(vectors, float)
    if V.ndim == 1:
        V = V[:, None]
    if V.shape[0] != n and V.shape[1] == n:
        V = V.T
    if V.shape[0] != n:
        raise ValueError(f"basis has {V.shape[0]} rows, the matrix has {n}")
    return V


def constraint_basis(vectors, n: int | None = None, rtol: float = 1e-8) -> np.ndarray:
    """Orthonormal basis (n, d) of the span of ``vectors`` (an (n, d) array or
    a list of (n,) / (n, d) blocks, e.g. ``[trivial_motions, null_space_of_k]``),
    directions with singular value below ``rtol`` times the largest dropped
    (so overlapping blocks, such as translations that are also null vectors,
    count once)."""
    if n is None:
        if isinstance(vectors, (list, tuple)):
            n = np.asarray(vectors[0]).shape[0]
        else:
            n = np.asarray(vectors).shape[0]
    V = _columns(vectors, n)
    if V.shape[1] == 0:
        return V
    U, s, _ = np.linalg.svd(V, full_matrices=False)
    keep = s > rtol * s[0] if s.size and s[0] > 0 else np.zeros(s.size, bool)
    return U[:, keep]


def admissible_basis(n: int, remove=None, rtol: float = 1e-8) -> np.ndarray:
    """Orthonormal basis Q (n, n - d) of the orthogonal complement of
    span(``remove``): the load-admissible velocities once the trivial motions
    (and, as chosen, the mechanisms) are taken out. Dense: for small systems."""
    Z = constraint_basis(remove, n, rtol)
    d = Z.shape[1]
    if d == 0:
        return np.eye(n)
    Qc, _ = np.linalg.qr(Z, mode="complete")
    return Qc[:, d:]


def dof_masses(mass, inertia, radius, wall_mass, full_index=None) -> np.ndarray:
    """Mass of each DOF, as the DEM integrates it: ``m, m, I / r^2`` per grain
    (the third DOF is ``r theta``, whose conjugate force is ``tau / r``; a disk
    has ``I = m r^2 / 2``, hence ``m / 2``), then the four wall masses, in the
    full ``3 N + 4`` layout; restricted to ``full_index`` (``DofMap.full_index``)
    if given. Equal to the masses of ``granfail.trigger.probe._force_imbalance``."""
    mass = np.asarray(mass, float)
    n = mass.shape[0]
    m = np.empty(3 * n + 4)
    g = m[:3 * n].reshape(n, 3)
    g[:, 0] = g[:, 1] = mass
    g[:, 2] = np.asarray(inertia, float) / np.asarray(radius, float) ** 2
    m[3 * n:] = np.broadcast_to(np.asarray(wall_mass, float), (4,))
    return m if full_index is None else m[np.asarray(full_index)]


def annihilated_subspace(a, vectors, rtol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Split span(``vectors``) into the part ``a`` maps to (nearly) zero and the
    rest: ``(N0, rest)``, orthonormal bases, N0 the right singular directions of
    ``a Z`` (Z orthonormal) with singular value ``<= rtol |a|`` (|a| the max row
    sum). Picks the exact null motions out of a basis that mixes them with
    others (e.g. the rotational mechanisms of k that remain null for k_tot)."""
    n = a.shape[0]
    Z = constraint_basis(vectors, n)
    if Z.shape[1] == 0:
        return Z, Z
    scale = float(abs(a).sum(axis=1).max()) if sp.issparse(a) else float(np.abs(a).sum(axis=1).max())
    aZ = np.asarray(a @ Z)
    # the thin SVD: all of Z's directions are in vt while n >= d (the full one's left factor is n x n,
    # 17 GB for an N = 16384 packing)
    _, sv, vt = np.linalg.svd(aZ, full_matrices=aZ.shape[0] < aZ.shape[1])
    svf = np.zeros(Z.shape[1])
    svf[:sv.size] = sv
    null = svf <= rtol * scale
    W = vt.T
    return Z @ W[:, null], Z @ W[:, ~null]


def symmetric_part(a):
    """``(a + a^T) / 2``, sparse (CSR) for sparse input, dense otherwise."""
    if sp.issparse(a):
        a = a.tocsr()
        return ((a + a.T) * 0.5).tocsr()
    a = np.asarray(a, float)
    return 0.5 * (a + a.T)


class _SchurSolve:
    """Solves of ``[[A, L], [R^T, C]]`` by block elimination on a sparse LU of A alone:
    ``x = A^-1 (b - L y)`` with ``(C - R^T A^-1 L) y = c - R^T A^-1 b``. The border's d dense
    columns and rows then cost d solves and a d x d factorisation instead of fill in the LU (SuperLU
    on the bordered matrix of an N = 16384 packing's flutter problem, d of order 10, took over
    20 GB; on an N = 4096 k with d = 9 it took 6 to 460 s by ordering, against under a second)."""

    def __init__(self, lu, L, R, S_lu, AiL):
        self.lu, self.L, self.R, self.S_lu, self.AiL = lu, L, R, S_lu, AiL

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        from scipy.linalg import lu_solve
        n = self.L.shape[0]
        b, c = rhs[:n], rhs[n:]
        Aib = self.lu.solve(np.ascontiguousarray(b))
        y = lu_solve(self.S_lu, c - self.R.T @ Aib)
        return np.concatenate([Aib - self.AiL @ y, y], axis=0)


class _MumpsSolve:
    """A MUMPS LU (petsc4py, this process alone) with a ``solve(rhs)`` for vectors and blocks;
    raises StabilityError when MUMPS finds a null pivot, one whose row is below ``null_rtol`` times
    the matrix's norm (:func:`granfail.linalg.blocks.mumps_null_pivot_detection`: a singular matrix)."""

    def __init__(self, B: sp.csr_matrix, null_rtol: float, what: str):
        from ...linalg.blocks import mumps_null_pivot_detection
        from ...linalg.runtime import PETSc
        self.n = B.shape[0]
        self.A = PETSc.Mat().createAIJ(size=B.shape, csr=(B.indptr.astype(PETSc.IntType),
                                                         B.indices.astype(PETSc.IntType), B.data),
                                       comm=PETSc.COMM_SELF)
        self.ksp = PETSc.KSP().create(PETSc.COMM_SELF)
        self.ksp.setOperators(self.A)
        self.ksp.setType(PETSc.KSP.Type.PREONLY)
        pc = self.ksp.getPC()
        pc.setType(PETSc.PC.Type.LU)
        pc.setFactorSolverType("mumps")
        F = mumps_null_pivot_detection(pc, null_rtol)
        self.ksp.setUp()
        if F.getMumpsInfog(28) > 0:
            self.destroy()
            raise StabilityError(f"{what}: the bordered matrix is singular ({F.getMumpsInfog(28)} null pivots "
                                 f"below {null_rtol:g} of its norm); does the removed basis span the null space?")
        self.x, self.b = self.A.createVecs()

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        r = np.asarray(rhs, float)
        cols = r.reshape(self.n, -1)
        out = np.empty_like(cols)
        for j in range(cols.shape[1]):
            self.b.setArray(cols[:, j])
            self.ksp.solve(self.b, self.x)
            out[:, j] = self.x.getArray()
        return out.reshape(r.shape)

    def destroy(self):
        for obj in ("ksp", "A", "x", "b"):
            if getattr(self, obj, None) is not None:
                getattr(self, obj).destroy()
                setattr(self, obj, None)

    def __del__(self):
        try:
            self.destroy()
        except Exception:  # interpreter shutdown: PETSc may be gone already
            pass


def _bordered_lu(A: sp.spmatrix, left: np.ndarray, right: np.ndarray, corner: np.ndarray, what: str):
    """A factorisation of ``B = [[A, left], [right^T, corner]]`` with a ``solve(rhs)``; raises
    StabilityError if B is singular to 1e-13 of max|B| (the border does not make it nonsingular).

    When A's own sparse LU has no pivot below that (a shifted problem away from the removed
    motions: Hill), the border is eliminated (:class:`_SchurSolve`); otherwise (A singular, the
    border needed to make B nonsingular: flutter's shift near 0, the quasi-static velocity) the
    whole of B is factored by MUMPS (:class:`_MumpsSolve`). Without a border: SuperLU of A."""
    from scipy.linalg import lu_factor
    n, d = A.shape[0], left.shape[1]
    Ac = sp.csc_matrix(A)
    amax = float(abs(Ac).max()) if Ac.nnz else 1.0
    bmax = max(amax, float(np.abs(left).max()) if d else 0.0, float(np.abs(right).max()) if d else 0.0,
               float(np.abs(corner).max()) if d else 0.0)
    if d:
        try:
            lu = spla.splu(Ac)
        except RuntimeError:
            lu = None
        if lu is not None and np.abs(lu.U.diagonal()).min() > 1e-13 * bmax:
            AiL = lu.solve(np.asfortranarray(left))
            S = np.asarray(corner, float) - right.T @ AiL
            S_lu = lu_factor(S)
            if np.abs(np.diag(S_lu[0])).min() <= 1e-13 * max(float(np.abs(S).max()), bmax):
                raise StabilityError(f"{what}: the bordered matrix is singular (its Schur complement on the "
                                     "border is); does the removed basis span the null space?")
            return _SchurSolve(lu, left, right, S_lu, AiL), n, d
        B = sp.bmat([[Ac, sp.csr_matrix(left)],
                     [sp.csr_matrix(right.T), sp.csr_matrix(corner)]], format="csr")
        # a singular A needs its border inside the factorisation: MUMPS, whose orderings cope with
        # the d dense rows and columns that defeat SuperLU's
        return _MumpsSolve(B, 1e-13, what), n, d
    B = Ac
    try:
        lu = spla.splu(B)
    except RuntimeError as e:  # "Factor is exactly singular"
        raise StabilityError(f"{what}: the bordered matrix is singular ({e}); does the removed basis "
                             "span the null space?") from e
    piv = np.abs(lu.U.diagonal())
    if piv.min() <= 1e-13 * bmax:
        raise StabilityError(f"{what}: the bordered matrix is singular (pivot {piv.min():.2e} of "
                             f"max {bmax:.2e}); does the removed basis span the null space?")
    return lu, n, d
