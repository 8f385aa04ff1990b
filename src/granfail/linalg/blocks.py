"""Dense-block linear algebra on distributed PETSc objects: the layer shared by
:mod:`granfail.spectrum` and :mod:`granfail.mechanics.modes`.

:mod:`granfail.linalg.runtime` starts PETSc and merges solver options; this module
holds what the solvers built on it do with the matrices, each written once:

* :func:`gather`, :func:`apply` - a Vec as a replicated numpy array, and
  ``A X`` / ``A^T X`` for a replicated block X;
* :func:`orthonormal`, :func:`rayleigh_ritz` - an orthonormal basis of a
  block, and the thin SVD of ``A V`` on its span (step 3 of the
  ``cross_sinvert`` method in the :mod:`granfail.spectrum` docstring);
* :func:`project_out`, :class:`ProjectedOperator` - ``I - Z Z^T``, and
  shell operators ``P_out S P_in`` built on it (the deflated inverse of
  step 2c, the pseudo-inverse of ``lu_pinv``);
* :func:`mumps_lu`, :func:`mumps_null_pivot_detection`, :func:`mat_solve` - a
  MUMPS LU with null-pivot detection (ICNTL(24) = 1, CNTL(3) relative to
  the matrix norm) and multi-right-hand-side solves with its factor.

Blocks are numpy arrays in the global row order of the matrix and identical on
every rank, so the small dense steps (SVDs of n x p blocks) give the same
answer on any number of processes. PETSc is imported lazily, as everywhere in
the package, so that importing this module does not start it.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["gather", "apply", "orthonormal", "range_basis", "rayleigh_ritz", "random_block", "random_chunks",
           "project_out",
           "ProjectedOperator", "mumps_lu", "mumps_setup", "mumps_null_pivot_detection", "mat_solve", "is_symmetric", "release",
           "fmatmul", "hcat", "empty_lines", "replicated_csr", "GRAM_RTOL"]


def _PETSc():
    from .runtime import PETSc
    return PETSc


def gather(vec) -> np.ndarray:
    """A distributed Vec as a full numpy array on every rank (rank order = global order)."""
    comm = vec.getComm().tompi4py()
    local = vec.getArray(readonly=True).copy()
    if comm.Get_size() == 1:
        return local
    return np.concatenate(comm.allgather(local))


def apply(A, X: np.ndarray, transpose: bool = False) -> np.ndarray:
    """A @ X (or A^T @ X) for a replicated dense block X (n, p), result replicated.

    A block of several columns goes through one sparse-times-dense product
    (MatMatMult: one pass over A for all columns, 2.5x faster than a loop of
    MatMult at p = 250, N = 65536). MatTransposeMatMult measured no faster
    than a loop of MatMultTranspose there, so a wide block (p >= 32) is
    multiplied by an explicit A^T (MatTranspose, 0.1-0.2 s) instead.
    """
    n, p = A.getSize()[0], X.shape[1]
    if transpose and p >= 32:
        At = A.transpose(_PETSc().Mat())
        try:
            return apply(At, X)
        finally:
            At.destroy()
    if p > 1 and not transpose:
        if p > _CHUNK:
            # 64 columns at a time into one result: PETSc's product and its copy then hold 64
            # columns, not two more n x p blocks (360 MB each near failure at N = 65536)
            out = np.empty((n, p), order="F")
            for j0 in range(0, p, _CHUNK):
                out[:, j0:j0 + _CHUNK] = apply(A, X[:, j0:j0 + _CHUNK])
            return out
        r0, r1 = A.getOwnershipRange()
        pcomm = A.getComm()
        B = _dense(X[r0:r1], n, pcomm)
        C = None
        try:
            C = A.matMult(B)
            local = np.array(C.getDenseArray(), order="F")
        finally:
            B.destroy()
            if C is not None:
                C.destroy()
        return _replicate(local, pcomm.tompi4py())
    x, y = A.createVecs()
    if transpose:
        x, y = y, x
    out = np.empty((n, p), order="F")
    r0, r1 = x.getOwnershipRange()
    for j in range(p):
        x.setArray(X[r0:r1, j])
        (A.multTranspose if transpose else A.mult)(x, y)
        out[:, j] = gather(y)
    x.destroy()
    y.destroy()
    return out


#: columns per sparse-times-dense product in :func:`apply`
_CHUNK = 64


def _dense(local: np.ndarray, n: int, pcomm, writable: bool = False):
    """A dense PETSc Mat on the local rows ``local`` (column-major, as PETSc stores it; no copy when
    ``local`` already is), with the global row count n."""
    arr = np.asfortranarray(local)
    M = _PETSc().Mat().createDense(size=((arr.shape[0], n), (None, arr.shape[1])), array=arr, comm=pcomm)
    M.assemble()
    return M


def _replicate(local: np.ndarray, comm) -> np.ndarray:
    """The local row blocks of all ranks stacked (rank order = global order), on every rank."""
    if comm.Get_size() == 1:
        return local
    return np.asfortranarray(np.vstack(comm.allgather(local)))


#: a Gram matrix V^T V carries rounding ~eps |V|^2 in every entry, so it resolves the singular values of V
#: only down to ~sqrt(eps) times the largest; the Gram-based steps below decide nothing about directions
#: whose singular value ratio is below GRAM_RTOL (1e-5, squared 1e-10: 2.5 decades above (n + p) eps for
#: the largest blocks here, n = 191000) and leave such blocks to the SVD
GRAM_RTOL = 1e-5


def orthonormal(V: np.ndarray, rtol: float = 1e-8) -> np.ndarray:
    """Orthonormal basis of span(V), dropping directions with relative singular value below ``rtol``.

    A well-conditioned V (every singular value ratio above :data:`GRAM_RTOL`,
    so no direction is near ``rtol``) goes through its Gram matrix: the
    eigenvectors W, eigenvalues lam of V^T V give the left singular vectors
    ``V W lam^-1/2`` (the same basis as the SVD), then a second pass
    (:func:`_second_pass`). That is two or three BLAS-3 passes over V instead
    of a tall SVD (188653 x 250: 6 s against 21 s measured). Otherwise the
    SVD decides the rank, so that a rank-deficient V (e.g. the halves of the
    +-sigma eigenvectors of the cyclic matrix, which coincide) loses the
    duplicate instead of gaining a noise vector. An empty or zero V gives ``(n, 0)``.
    """
    if V.size == 0 or V.shape[1] == 0:
        return np.zeros((V.shape[0], 0))
    if rtol <= GRAM_RTOL and V.shape[1] <= V.shape[0]:
        lam, W = np.linalg.eigh(V.T @ V)
        if lam[-1] > 0 and lam[0] >= GRAM_RTOL ** 2 * lam[-1]:
            return _second_pass(fmatmul(V, W[:, ::-1] / np.sqrt(lam[::-1])))
    q, s, _ = np.linalg.svd(V, full_matrices=False)
    if s[0] == 0:
        return np.zeros((V.shape[0], 0))
    return q[:, s > rtol * s[0]]


def range_basis(B: np.ndarray, rtol: float = GRAM_RTOL):
    """Split span(B): (Q, R) with Q an orthonormal basis of the directions of B whose singular value
    ratio is above ``rtol`` (>= :data:`GRAM_RTOL`, where the Gram matrix is reliable) and R the
    rest of B (``B W`` for the other eigenvectors W of B^T B), orthogonalised against Q, not normalised.

    Two BLAS-3 passes over B instead of a tall SVD. R's few columns hold the
    directions the Gram matrix cannot rank; the caller examines them
    (``lu_pinv``: an SVD of the thin block, then a test with A), so no
    direction of B is lost because it is small in B.
    """
    if rtol < GRAM_RTOL:
        raise ValueError(f"range_basis: rtol {rtol:g} is below what a Gram matrix resolves ({GRAM_RTOL:g})")
    n = B.shape[0]
    if B.size == 0 or B.shape[1] == 0:
        return np.zeros((n, 0)), np.zeros((n, 0))
    lam, W = np.linalg.eigh(B.T @ B)
    if not lam[-1] > 0:
        return np.zeros((n, 0)), np.zeros((n, 0))
    big = lam > rtol ** 2 * lam[-1]
    keep = np.flatnonzero(big)[::-1]
    Q = _second_pass(fmatmul(B, W[:, keep] / np.sqrt(lam[keep])))
    R = fmatmul(B, W[:, ~big])
    for _ in range(2):  # two classical Gram-Schmidt passes: R lies almost entirely along Q
        R -= Q @ (Q.T @ R)
    return Q, R


def fmatmul(B: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``B @ M`` for a tall B and a small M, column-major like B (numpy's ``@`` returns row-major,
    and a tall row-major block costs a copy before every PETSc or triangular-solve call)."""
    return (M.T @ B.T).T


def hcat(blocks) -> np.ndarray:
    """The blocks side by side, column-major: ``np.hstack`` of column-major blocks returns a row-major
    array, and every later column-major use (PETSc, the triangular solves) copies it once more."""
    blocks = list(blocks)
    n = blocks[0].shape[0]
    out = np.empty((n, sum(b.shape[1] for b in blocks)), order="F")
    j = 0
    for b in blocks:
        out[:, j:j + b.shape[1]] = b
        j += b.shape[1]
    return out


def _second_pass(Q: np.ndarray) -> np.ndarray:
    """Q made orthonormal to n eps (the rounding of B5) by one Cholesky step, unless it already is.

    After the first Gram pass ``|Q^T Q - I| ~ eps cond^2`` of the block it came
    from; ``Q R^-1`` with ``Q^T Q = R^T R`` brings that to rounding (CholeskyQR2).
    """
    from scipy.linalg.blas import dtrsm

    C = Q.T @ Q
    n = Q.shape[0]
    if np.abs(C - np.eye(C.shape[0])).max() <= n * np.finfo(float).eps:
        return Q
    R = np.linalg.cholesky(C).T
    return dtrsm(1.0, R, np.asfortranarray(Q), side=1, lower=0, overwrite_b=1)


def rayleigh_ritz(A, V: np.ndarray, transpose: bool = False):
    """Thin SVD of A V (or A^T V) on the span of V: sigma ascending, rotated V, P = A V Q / sigma."""
    V = orthonormal(V)
    W = apply(A, V, transpose)
    P, S, Qt = np.linalg.svd(W, full_matrices=False)
    order = np.argsort(S, kind="stable")
    return S[order], V @ Qt.T[:, order], P[:, order]


def random_block(n: int, p: int, seed: int) -> np.ndarray:
    """The same pseudo-random n x p block on every rank (global row order), entries uniform in [-1, 1).

    Independent continuous entries put the block's span in general position
    with probability one, which is all the methods ask of it; uniform numbers
    cost a third of normal ones (1.3 s for 188653 x 248 normals, measured).
    Column-major, the layout PETSc's dense matrices use, so a block solve
    takes it without a copy.
    """
    if p == 0:
        return np.zeros((n, 0), order="F")
    return next(random_chunks(n, p, seed, p))[2]


def random_chunks(n: int, p: int, seed: int, width: int):
    """The columns of ``random_block(n, p, seed)``, ``width`` at a time: (j0, j1, block[:, j0:j1]).

    The generator fills the (p, n) transpose row by row, so consecutive calls
    give the same numbers as one call, and the whole block never has to exist.
    """
    rng = np.random.default_rng(seed)
    for j0 in range(0, p, width):
        j1 = min(j0 + width, p)
        x = rng.random((j1 - j0, n))
        x *= 2.0
        x -= 1.0
        yield j0, j1, x.T


def project_out(a: np.ndarray, Z: np.ndarray | None, comm, passes: int = 2) -> None:
    """``a -= Z (Z^T a)`` in place, ``passes`` times; ``a`` and ``Z`` are the local rows.

    The inner products are summed over ``comm``. Two classical Gram-Schmidt
    passes by default, because one loses digits when ``a`` lies mostly along Z.
    """
    if Z is None or Z.shape[1] == 0:
        return
    for _ in range(passes):
        c = Z.T @ a
        if comm.Get_size() > 1:
            c = comm.allreduce(c)
        a -= Z @ c


class ProjectedOperator:
    """Python context of a shell Mat ``P_out S P_in`` with ``P = I - Z Z^T`` (``Z`` orthonormal).

    ``solve(x, y)`` applies S and ``solve_t(x, y)`` its transpose (the
    transpose of the shell is ``P_in S^T P_out``). ``Z_in``/``Z_out`` are
    replicated bases (or None); ``passes`` is handed to :func:`project_out`;
    ``units_in``/``units_out``: the global indices j of the first columns of a basis that are the
    unit vectors e_j (see ``_split``). ``solves`` counts the applications.
    """

    def __init__(self, solve, Z_in: np.ndarray | None, Z_out: np.ndarray | None, r0: int, r1: int, comm,
                 solve_t=None, passes: int = 2, units_in=None, units_out=None):
        self.solve, self.solve_t, self.comm, self.passes = solve, solve_t, comm, passes
        self.Z_in, self.units_in = self._split(Z_in, units_in, r0, r1)
        self.Z_out, self.units_out = self._split(Z_out, units_out, r0, r1)
        self.solves = 0

    @staticmethod
    def _split(Z, units, r0, r1):
        """(local rows of Z's other columns or None, local indices of its unit columns): ``units`` are
        the global indices j of Z's first columns, each e_j, projected out by zeroing entry j (near
        failure most of the right null basis is such columns; a product with them is wasted work)."""
        units = np.zeros(0, dtype=np.int64) if units is None else np.asarray(units, dtype=np.int64)
        rest = None if Z is None or Z.shape[1] <= len(units) else Z[r0:r1, len(units):]
        local = units[(units >= r0) & (units < r1)] - r0
        return rest, local

    def _project(self, a, Z, units):
        a[units] = 0.0
        project_out(a, Z, self.comm, self.passes)

    def _apply(self, op, x, y, first, second):
        t = x.copy()
        self._project(t.getArray(), *first)
        op(t, y)
        self._project(y.getArray(), *second)
        t.destroy()
        self.solves += 1

    def mult(self, mat, x, y):
        self._apply(self.solve, x, y, (self.Z_in, self.units_in), (self.Z_out, self.units_out))

    def multTranspose(self, mat, x, y):
        self._apply(self.solve_t, x, y, (self.Z_out, self.units_out), (self.Z_in, self.units_in))


#: MUMPS's fill-reducing ordering for every factorisation here (ICNTL(7) = 2, approximate minimum fill;
#: :func:`mumps_setup` applies it). The default (7, automatic) picks PORD from N ~ 4096 on with this
#: MUMPS build (no METIS or SCOTCH inside it: asking for them gives PORD too), and AMF factored faster
#: with fewer entries on every stiffness matrix measured, the same null pivots: N = 65536 prepared
#: L D L^T 1.05 s against 1.8-1.95 s (11.4 M entries against 12.0 M), LU 1.78 s against 2.43 s, near
#: failure LU 1.47 s against 2.02 s; N = 4096 0.04-0.06 s against 0.08-0.10 s (medians of 3, nothing
#: else running). ``-<prefix>mat_mumps_icntl_7`` overrides it.
MUMPS_ORDERING = 2


def mumps_setup(ksp) -> None:
    """``ksp.setUp()`` (the MUMPS factorisation of a KSP from :func:`mumps_lu`) with the ordering
    :data:`MUMPS_ORDERING`, unless the options database sets one under the PC's prefix.

    The ordering goes through the database for the duration of the set-up
    only: PETSc 3.18 resets ICNTL(7) to its default when it reads the MUMPS
    options at the factorisation, so MatMumpsSetIcntl before it is lost
    (ICNTL(24) set the same way is kept). The PC's prefix must be one of
    the project's (``granfail_...``)."""
    from .runtime import SolverOptions
    with SolverOptions(ksp.getPC().getOptionsPrefix() or "", {"mat_mumps_icntl_7": MUMPS_ORDERING}).inserted():
        ksp.setUp()


def mumps_null_pivot_detection(pc, rtol: float):
    """Switch on MUMPS's null-pivot detection for an LU/Cholesky ``pc`` whose solver type is mumps.

    ICNTL(24) = 1 and CNTL(3) = ``rtol``: MUMPS then treats a pivot as null
    when its row is below ``rtol`` times the norm of the (preprocessed)
    matrix, i.e. relative to the scale of A, which makes the count
    independent of units. Returns the factor Mat; after ``setUp`` its
    INFOG(28) is the number of null pivots and INFOG(7) the ordering used.
    The options database (``-<prefix>mat_mumps_icntl_*``, read when PETSc
    factors) wins over these settings.
    """
    pc.setFactorSetUpSolverType()
    F = pc.getFactorMatrix()
    # the factor made this early has no options prefix of its own, and PETSc reads the MUMPS options
    # under the factor's prefix: without this line -<prefix>mat_mumps_* never reached MUMPS
    F.setOptionsPrefix(pc.getOptionsPrefix())
    F.setMumpsIcntl(24, 1)
    F.setMumpsCntl(3, rtol)
    return F


def mumps_lu(A, prefix: str, null_rtol: float, opts=None, symmetric: bool = False):
    """A KSP (preonly, MUMPS LU of A, null pivots detected) under ``prefix``, configured, not yet set up.

    ``symmetric``: A is symmetric (the caller has checked it, e.g. with
    :func:`is_symmetric`), and MUMPS factors it as L D L^T instead (PETSc's
    Cholesky with MUMPS on an AIJ matrix is MUMPS's SYM = 2, symmetric
    indefinite with pivoting, from A's upper triangle): half the factor
    storage, so half the memory traffic of every solve, and no numerical
    requirement beyond symmetry (k is only semi-definite: it has null pivots).
    ``opts`` (a :class:`granfail.linalg.runtime.SolverOptions`) is inserted into the
    database while the KSP reads it. Returns (ksp, factor Mat).
    """
    PETSc = _PETSc()
    ksp = PETSc.KSP().create(A.getComm())
    ksp.setOperators(A)
    ksp.setType(PETSc.KSP.Type.PREONLY)
    ksp.setOptionsPrefix(prefix)
    pc = ksp.getPC()
    pc.setType(PETSc.PC.Type.CHOLESKY if symmetric else PETSc.PC.Type.LU)
    pc.setFactorSolverType("mumps")
    F = mumps_null_pivot_detection(pc, null_rtol)
    if opts is None:
        ksp.setFromOptions()
    else:
        with opts.inserted():
            ksp.setFromOptions()
    return ksp, F


def mat_solve(F, X: np.ndarray, r0: int, r1: int, comm, pcomm, transpose: bool = False) -> np.ndarray:
    """F^{-1} X (or F^{-T} X) for a factored Mat F and a replicated block X,
    result replicated (one BLAS-3 solve).

    petsc4py 3.18 has no MatMatSolveTranspose; for a MUMPS factor the
    transposed block solve is MUMPS's own: ICNTL(9) != 1 makes its solve
    phase use A^T (what PETSc's MatSolveTranspose_MUMPS does for one
    vector), set for this call only. ``transpose`` with another solver
    raises ValueError."""
    if transpose:
        if F.getType() != "mumps":
            raise ValueError("mat_solve(transpose=True) needs a MUMPS factor")
        F.setMumpsIcntl(9, 0)
        try:
            return mat_solve(F, X, r0, r1, comm, pcomm)
        finally:
            F.setMumpsIcntl(9, 1)
    n, p = X.shape
    B = _dense(X[r0:r1], n, pcomm)
    # the solution is written straight into ``out`` (PETSc keeps a column-major array's storage): no
    # copy of the n x p result, which near failure is 360 MB
    out = np.empty((r1 - r0, p), order="F")
    Y = _dense(out, n, pcomm)
    try:
        F.matSolve(B, Y)
    finally:
        B.destroy()
        Y.destroy()
    return _replicate(out, comm)


def release(*solvers) -> None:
    """Reset, then destroy, PETSc/SLEPc solver objects (KSP, EPS, SVD; None is skipped).

    Destroying a KSP whose PC was fetched from Python (``ksp.getPC()``, as
    every factorisation here does) left the PC's factor allocated in
    petsc4py 3.18: measured about the factor's size per factorisation (250 to
    340 kB at 346 DOFs), so a trigger analysis of some 300 probes grew by
    240 MB at N = 128 and about 1 GB at N = 1024, and a long study ran out of
    memory. A reset first (KSPReset -> PCReset; EPSReset and SVDReset reset
    their ST and its KSP) frees the factor: 11 kB per factorisation, once
    no Python handle of the factor (``pc.getFactorMatrix()``) is held any
    more: drop those first."""
    for obj in solvers:
        if obj is None:
            continue
        reset = getattr(obj, "reset", None)
        if reset is not None:
            reset()
        obj.destroy()


def is_symmetric(A, scale: float) -> bool:
    """A == A^T up to rounding: ``|a_ij - a_ji| <= 1e-14 scale`` for every entry (``scale`` ~ |A|_2).

    PETSc's MatIsSymmetric compares the stored entries pairwise, with no
    transposed copy (0.035 s at N = 65536 against 0.39 s for A^T - A and its
    norm). An entry stored on one side only counts as asymmetric, so a
    symmetric matrix with a one-sided explicit zero takes the nonsymmetric
    paths: slower, not wrong (the stiffness assembly stores both sides of
    every contact's blocks)."""
    return bool(A.isSymmetric(1e-14 * scale))


def empty_lines(A, transpose: bool = False) -> np.ndarray:
    """Global indices of the columns of A holding no nonzero entry (``transpose``: of its rows),
    the same on every rank. Each such column j makes the unit vector e_j an exact null vector of
    A (of A^T for a row); near failure most null modes of k are of this kind (a grain whose
    contacts all slide or are open spins freely: its rotation column is empty). Rows: PETSc's
    MatFindZeroRows; columns (PETSc has no twin for them): one pass over the local CSR arrays."""
    comm = A.getComm().tompi4py()
    if transpose:
        zero = A.findZeroRows()   # a NULL IS (false) when no local row is zero
        # a copy: getIndices is a view of the IS's own memory, which destroy frees
        empty = np.array(zero.getIndices() if zero else [], dtype=np.int64, copy=True)
        if zero:
            zero.destroy()
        return np.concatenate(comm.allgather(empty)) if comm.Get_size() > 1 else empty
    _, aj, av = A.getValuesCSR()
    weight = np.bincount(aj, weights=np.abs(av), minlength=A.getSize()[1])
    if comm.Get_size() > 1:
        weight = comm.allreduce(weight)   # numpy arrays: summed entry by entry
    return np.flatnonzero(weight == 0)


def replicated_csr(A):
    """The whole of A as a scipy CSR matrix on every rank (the stiffness is small beside its factors:
    3.5e6 entries at N = 65536)."""
    ai, aj, av = A.getValuesCSR()
    comm = A.getComm().tompi4py()
    if comm.Get_size() > 1:
        parts = comm.allgather((ai, aj, av))
        offsets = np.cumsum([0] + [p[0][-1] for p in parts[:-1]])
        ai = np.concatenate([parts[0][0]] + [p[0][1:] + o for p, o in zip(parts[1:], offsets[1:])])
        aj = np.concatenate([p[1] for p in parts])
        av = np.concatenate([p[2] for p in parts])
    return sp.csr_matrix((av, aj, ai), shape=A.getSize())
