"""Dense-block linear algebra on distributed PETSc objects: the layer shared by
:mod:`granfail.spectrum` and :mod:`granfail.modes`.

:mod:`granfail._petsc` starts PETSc and merges solver options; this module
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

__all__ = ["gather", "apply", "orthonormal", "rayleigh_ritz", "random_block", "project_out",
           "ProjectedOperator", "mumps_lu", "mumps_null_pivot_detection", "mat_solve"]


def _PETSc():
    from ._petsc import PETSc
    return PETSc


def gather(vec) -> np.ndarray:
    """A distributed Vec as a full numpy array on every rank (rank order = global order)."""
    comm = vec.getComm().tompi4py()
    local = vec.getArray(readonly=True).copy()
    if comm.Get_size() == 1:
        return local
    return np.concatenate(comm.allgather(local))


def apply(A, X: np.ndarray, transpose: bool = False) -> np.ndarray:
    """A @ X (or A^T @ X) for a replicated dense block X (n, p), result replicated."""
    x, y = A.createVecs()
    if transpose:
        x, y = y, x
    out = np.empty((A.getSize()[0], X.shape[1]))
    r0, r1 = x.getOwnershipRange()
    for j in range(X.shape[1]):
        x.setArray(X[r0:r1, j])
        (A.multTranspose if transpose else A.mult)(x, y)
        out[:, j] = gather(y)
    x.destroy()
    y.destroy()
    return out


def orthonormal(V: np.ndarray, rtol: float = 1e-8) -> np.ndarray:
    """Orthonormal basis of span(V), dropping directions with relative singular value below ``rtol``.

    SVD-based so that a rank-deficient V (e.g. the halves of the +-sigma
    eigenvectors of the cyclic matrix, which coincide) loses the duplicate
    instead of gaining a noise vector. An empty or zero V gives ``(n, 0)``.
    """
    if V.size == 0 or V.shape[1] == 0:
        return np.zeros((V.shape[0], 0))
    q, s, _ = np.linalg.svd(V, full_matrices=False)
    if s[0] == 0:
        return np.zeros((V.shape[0], 0))
    return q[:, s > rtol * s[0]]


def rayleigh_ritz(A, V: np.ndarray, transpose: bool = False):
    """Thin SVD of A V (or A^T V) on the span of V: sigma ascending, rotated V, P = A V Q / sigma."""
    V = orthonormal(V)
    W = apply(A, V, transpose)
    P, S, Qt = np.linalg.svd(W, full_matrices=False)
    order = np.argsort(S, kind="stable")
    return S[order], V @ Qt.T[:, order], P[:, order]


def random_block(n: int, p: int, seed: int) -> np.ndarray:
    """The same pseudo-random n x p block on every rank (global row order)."""
    return np.random.default_rng(seed).standard_normal((n, p))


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
    replicated bases (or None); ``passes`` is handed to :func:`project_out`.
    ``solves`` counts the applications.
    """

    def __init__(self, solve, Z_in: np.ndarray | None, Z_out: np.ndarray | None, r0: int, r1: int, comm,
                 solve_t=None, passes: int = 2):
        self.solve, self.solve_t, self.comm, self.passes = solve, solve_t, comm, passes
        self.Z_in = None if Z_in is None or Z_in.shape[1] == 0 else Z_in[r0:r1]
        self.Z_out = None if Z_out is None or Z_out.shape[1] == 0 else Z_out[r0:r1]
        self.solves = 0

    def _apply(self, op, x, y, first, second):
        t = x.copy()
        project_out(t.getArray(), first, self.comm, self.passes)
        op(t, y)
        project_out(y.getArray(), second, self.comm, self.passes)
        t.destroy()
        self.solves += 1

    def mult(self, mat, x, y):
        self._apply(self.solve, x, y, self.Z_in, self.Z_out)

    def multTranspose(self, mat, x, y):
        self._apply(self.solve_t, x, y, self.Z_out, self.Z_in)


def mumps_null_pivot_detection(pc, rtol: float):
    """Switch on MUMPS's null-pivot detection for an LU/Cholesky ``pc`` whose solver type is mumps.

    ICNTL(24) = 1 and CNTL(3) = ``rtol``: MUMPS then treats a pivot as null
    when its row is below ``rtol`` times the norm of the (preprocessed)
    matrix, i.e. relative to the scale of A, which makes the count
    independent of units. Returns the factor Mat; after ``setUp`` its
    INFOG(28) is the number of null pivots.
    """
    pc.setFactorSetUpSolverType()
    F = pc.getFactorMatrix()
    F.setMumpsIcntl(24, 1)
    F.setMumpsCntl(3, rtol)
    return F


def mumps_lu(A, prefix: str, null_rtol: float, opts=None):
    """A KSP (preonly, MUMPS LU of A, null pivots detected) under ``prefix``, configured, not yet set up.

    ``opts`` (a :class:`granfail._petsc.SolverOptions`) is inserted into the
    database while the KSP reads it. Returns (ksp, factor Mat).
    """
    PETSc = _PETSc()
    ksp = PETSc.KSP().create(A.getComm())
    ksp.setOperators(A)
    ksp.setType(PETSc.KSP.Type.PREONLY)
    ksp.setOptionsPrefix(prefix)
    pc = ksp.getPC()
    pc.setType(PETSc.PC.Type.LU)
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
    PETSc = _PETSc()
    if transpose:
        if F.getType() != "mumps":
            raise ValueError("mat_solve(transpose=True) needs a MUMPS factor")
        F.setMumpsIcntl(9, 0)
        try:
            return mat_solve(F, X, r0, r1, comm, pcomm)
        finally:
            F.setMumpsIcntl(9, 1)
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
