"""``lu_pinv``: null spaces and the smallest nonzero singular triplets from ONE
MUMPS LU of A (no ``A^T A``; see the :mod:`granfail.spectrum` docstring).
"""
from __future__ import annotations

import numpy as np

from ..petsc import ProjectedOperator, apply, gather, mat_solve, mumps_lu, orthonormal, random_block, rayleigh_ritz
from .krylov import configure_and_solve
from .result import SpectrumError, SubspaceMethod


def _PETSc():
    from .._petsc import PETSc
    return PETSc


def _SLEPc():
    from .._petsc import SLEPc
    return SLEPc


class LuPinv(SubspaceMethod):
    """The steps, on the LU made at construction:

    1. LU of A with null-pivot detection (ICNTL(24) = 1, CNTL(3) =
       ``mumps_null_rtol``, options under ``<prefix>pinv_``): G = inverse of
       the fixed factorisation.
    2. Check ``|A G A x - A x| <= 1e-6 |A x|`` for a random x: G must be a
       generalised inverse, which fails when MUMPS missed a null pivot; then
       the method raises (the default method does not depend on MUMPS's count).
    3. ``N_R = range((I - G A) X)``, ``N_L = range((I - G^T A^T) Y)`` for
       random blocks X, Y (these are oblique projectors onto the null spaces,
       so a block wider than the nullity captures all of it, with no Krylov
       multiplicity problem).
    4. The largest singular triplets of ``A^+ = P_row G P_col`` (SLEPc
       thick-restart Lanczos on a :class:`granfail.petsc.ProjectedOperator`,
       options under ``<prefix>pinv_``) are ``1/sigma`` of the smallest nonzero
       ones of A; the right vectors of A^+ are the left ones of A and vice
       versa. For any G with ``A G A = A``, ``A^+ = (A^+ A) G (A A^+)``, and
       ``A^+ A``, ``A A^+`` are the orthogonal projectors
       ``P_row = I - N_R N_R^T``, ``P_col = I - N_L N_L^T``. G inverts MUMPS's
       factorisation of A with the d null pivots fixed, a rank-d
       modification of A, hence is a generalised inverse of A (rank
       additivity) when d is the nullity.
    The driver's Rayleigh-Ritz with A and residual checks then apply.
    """

    def __init__(self, A, opts, knobs, smax, timer):
        super().__init__(A, opts, knobs, smax, timer)
        self.n = A.getSize()[0]
        self.comm = A.getComm().tompi4py()
        self.V = self.U = None
        self.pinv_solves = None
        self.ksp, self.F = mumps_lu(A, opts.prefix + "pinv_", knobs.mumps_null_rtol, opts)
        with timer("lu"):
            self.ksp.setUp()
        self.null_dim_mumps = int(self.F.getMumpsInfog(28))
        self.x, self.y = A.createVecs()
        self.r0, self.r1 = self.x.getOwnershipRange()

    def _solve_block(self, X, transpose=False):
        """G X (or G^T X) for a replicated block."""
        if X.shape[1] > 1:
            # one multi-right-hand-side MUMPS solve (BLAS-3) instead of a loop of
            # single solves, each a full pass over the factors (also for G^T: the
            # left null space near failure has hundreds of columns)
            try:
                with self.timer("matsolve_t" if transpose else "matsolve"):
                    return mat_solve(self.F, X, self.r0, self.r1, self.comm, self.A.getComm(), transpose=transpose)
            except (_PETSc().Error, ValueError):
                pass
        x, y, r0, r1 = self.x, self.y, self.r0, self.r1
        out = np.empty_like(X)
        for j in range(X.shape[1]):
            x.setArray(X[r0:r1, j])
            (self.ksp.solveTranspose if transpose else self.ksp.solve)(x, y)
            out[:, j] = gather(y)
        return out

    def _check_generalised_inverse(self):
        """Step 2: raise when G is not a generalised inverse (MUMPS's null-pivot count is wrong)."""
        A = self.A
        with self.timer("ginverse_check"):
            z = random_block(self.n, 1, 7)
            az = apply(A, z)
            err = np.linalg.norm(apply(A, self._solve_block(az)) - az) / np.linalg.norm(az)
        if not np.isfinite(err) or err > 1e-6:
            raise SpectrumError(
                f"lu_pinv: the MUMPS factorisation with {self.null_dim_mumps} null pivots is not a generalised "
                f"inverse of the matrix (|A G A x - A x| / |A x| = {err:.1e}); its null-pivot count is wrong. Use "
                f"the default method cross_sinvert, or change -{self.opts.prefix}mumps_null_rtol")

    def _null_spaces(self):
        """Step 3: orthonormal right and left null bases from the two projectors."""
        A, n, cut = self.A, self.n, self.knobs.null_rtol * self.smax
        with self.timer("null_spaces"):
            p = self.null_dim_mumps + 4
            X = random_block(n, p, 11)
            NR = orthonormal(X - self._solve_block(apply(A, X)))
            Y = random_block(n, p, 13)
            NL = orthonormal(Y - self._solve_block(apply(A, Y, transpose=True), transpose=True))
            # keep the directions the projectors really produced (the rest is rounding)
            sR, WR, _ = rayleigh_ritz(A, NR)
            sL, WL, _ = rayleigh_ritz(A, NL, transpose=True)
            return WR[:, sR < cut], WL[:, sL < cut]

    def _largest_of_pinv(self, NR, NL, want):
        """Step 4: (right, left) vectors of A for the ``want`` largest triplets of A^+."""
        PETSc, SLEPc, A, opts = _PETSc(), _SLEPc(), self.A, self.opts
        n = self.n
        with self.timer("lanczos"):
            # one classical Gram-Schmidt pass per projection (bases orthonormal to rounding)
            ctx = ProjectedOperator(self.ksp.solve, NL, NR, self.r0, self.r1, self.comm,
                                    solve_t=self.ksp.solveTranspose, passes=1)
            S = PETSc.Mat().createPython(A.getSizes(), ctx, comm=A.getComm())
            S.setUp()
            svd = SLEPc.SVD().create(A.getComm())
            try:
                svd.setOperators(S)
                svd.setOptionsPrefix(opts.prefix + "pinv_")
                svd.setWhichSingularTriplets(SLEPc.SVD.Which.LARGEST)
                svd.setDimensions(nsv=want)
                reason, nconv, its = configure_and_solve(svd, opts)
                self.its += its
                if reason < 0 or nconv < want:
                    raise SpectrumError(
                        f"lu_pinv: Lanczos on the pseudo-inverse stopped with reason {reason} after {its} "
                        f"iterations, {nconv} of {want} triplets converged (see "
                        f"-{opts.prefix}pinv_svd_converged_reason, -{opts.prefix}pinv_svd_max_it, "
                        f"-{opts.prefix}pinv_svd_ncv)")
                u, v = S.createVecs()
                Ua = np.empty((n, nconv))
                Va = np.empty((n, nconv))
                for i in range(nconv):
                    svd.getSingularTriplet(i, u, v)
                    # A^+ = V S^-1 U^T: its left vectors (u) are the right vectors of A and vice versa
                    Va[:, i] = gather(u)
                    Ua[:, i] = gather(v)
                self.pinv_solves = ctx.solves
            finally:
                svd.destroy()
                S.destroy()
        return Va, Ua

    def right(self, nev):
        self._check_generalised_inverse()
        NR, NL = self._null_spaces()
        want = min(max(1, nev - NR.shape[1]) + 2, self.n - NR.shape[1])
        Va, Ua = self._largest_of_pinv(NR, NL, want)
        self.V = np.hstack([NR, Va])
        self.U = np.hstack([NL, Ua])
        return self.V

    def left(self, nev):
        return self.U

    def details(self):
        out = super().details()
        if self.pinv_solves is not None:
            out["pinv_solves"] = self.pinv_solves
        return out

    def destroy(self):
        self.x.destroy()
        self.y.destroy()
        self.ksp.destroy()
