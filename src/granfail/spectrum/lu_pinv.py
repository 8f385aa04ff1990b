"""``lu_pinv``: null spaces and the smallest nonzero singular triplets from ONE
MUMPS LU of A (no ``A^T A``; see the :mod:`granfail.spectrum` docstring).
"""
from __future__ import annotations

import numpy as np

from ..linalg.blocks import (ProjectedOperator, apply, empty_lines, fmatmul, gather, hcat, is_symmetric, mat_solve,
                     mumps_lu, mumps_setup, orthonormal, replicated_csr,
                     random_block, random_chunks, range_basis, rayleigh_ritz, release)
from ..linalg.local_null import local_left_null
from .block_krylov import largest_eigenpairs
from .krylov import configure_and_solve
from .result import SpectrumError, SubspaceMethod, knob


#: step 3's rest of a null block at most this wide goes to a Rayleigh-Ritz step (:meth:`LuPinv._basis`)
RAYLEIGH_RITZ_WIDTH = 16
#: Gram levels of :meth:`LuPinv._basis` before the Rayleigh-Ritz step takes what is left
MAX_LEVELS = 8


def _off(X, parts):
    """X with its components along the (mutually orthonormal) blocks ``parts`` taken out, block by
    block: the same classical Gram-Schmidt pass as against their concatenation, without copying them
    into one."""
    for P in parts:
        X = X - fmatmul(P, P.T @ X)
    return X


def _PETSc():
    from ..linalg.runtime import PETSc
    return PETSc


def _SLEPc():
    from ..linalg.runtime import SLEPc
    return SLEPc


class LuPinv(SubspaceMethod):
    """The steps, on the LU made at construction:

    1. LU of A with null-pivot detection (ICNTL(24) = 1, CNTL(3) =
       ``mumps_null_rtol``, options under ``<prefix>pinv_``): G = inverse of
       the fixed factorisation. A symmetric A is factored as L D L^T
       (MUMPS SYM = 2; ``<prefix>pinv_ldlt false`` for LU): half the factor
       storage and the same null pivots.
    2. Check ``|A G A X - A X|_F <= 1e-6 |A X|_F`` for the first four columns
       of the random block X of step 3 (a sparse product on that step's
       solve, no solve of its own):
       G must be a generalised inverse, which fails when MUMPS missed a null
       pivot; then the method raises (the default method does not depend on
       MUMPS's count).
    3. ``N_R = range((I - G A) X)``, ``N_L = range((I - G^T A^T) Y)`` for
       random blocks X, Y of d - z + 4 columns (these are oblique projectors onto
       the null spaces, so a block wider than the nullity captures all of it,
       with no Krylov multiplicity problem). The z unit vectors e_j of the
       empty columns j of A (rows, for N_L) are exact null vectors and join the
       basis as they are; the block's rows j are zeroed, so it only has to span
       the rest of the null space. One block solve per side, the
       bases by Gram matrices (:meth:`_null_basis`), N_L = N_R when A is
       symmetric. A side with fewer directions under the cut than MUMPS has
       null pivots is projected a second time (the solve's rounding can lift
       a null direction above the cut); of sides that still differ in size
       the larger keeps as many directions as the smaller has
       (:meth:`_null_spaces`). They go to the driver as verified null bases
       (:meth:`null_bases`).
    4. The largest singular triplets of ``A^+ = P_row G P_col`` are ``1/sigma``
       of the smallest nonzero ones of A; the right vectors of A^+ are the left
       ones of A and vice versa. Nonsymmetric A: SLEPc thick-restart Lanczos on
       a :class:`granfail.linalg.blocks.ProjectedOperator` (options
       ``<prefix>pinv_svd_*``; two single solves per step). Symmetric A:
       ``A^+`` is symmetric and its eigenvectors are A's singular vectors, so
       :func:`~granfail.spectrum.block_krylov.largest_eigenpairs` runs on it,
       one multi-right-hand-side solve per step (``<prefix>pinv_block_size``,
       default 0: half the values wanted, at least 4; ``_tol`` 1e-8
       relative to the eigenvalue of A^+; ``_max_it`` 40 steps, which bounds
       the basis at 41 blocks; ``<prefix>pinv_block false`` for Lanczos
       instead), then one more application of A^+ to the Ritz vectors. Only
       the requested values must converge; the two extra are a guard for
       the Rayleigh-Ritz step. Why half: a MUMPS solve costs per column
       49, 16, 12.5 and 9.5 ms for blocks of 1, 4, 10 and 60 columns
       (N = 16384, 2.3e6 factor entries: the triangular solves on 2D
       fronts run near 1 GFlop/s), while a block of b needs more steps as
       b shrinks; measured at N = 65536 (prepared, 10 values wanted, four
       interleaved repeats): b = 10 in 11 steps, 3.5 times one LU; b = 5
       in 15 steps, 2.8; b = 4 in 16, 2.8; b = 6 in 13, 2.9. Residuals
       1e-11 sigma_max after the last application (tol 1e-8 without it
       gave 1.4e-8 sigma_max at N = 16384, tol 1e-6 with it 5e-9), where
       Lanczos took 302 single solves.
       For any G with ``A G A = A``, ``A^+ = (A^+ A) G (A A^+)``, and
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
        self.U = None
        self.null = None
        self.pinv_solves = None
        self.block_size = None  # of step 4's block Krylov, once it has run
        self.refined = 0  # sides whose null basis took step 3's second projection
        self.trimmed = 0  # directions the larger null basis gave up to match the other side's size
        self.symmetric = is_symmetric(A, smax)
        # step 4 on a symmetric A: block Krylov (one MatMatSolve per step), defaults in the docstring
        self.knobs_block = {"on": knob(opts, "pinv_block", True), "size": knob(opts, "pinv_block_size", 0),
                            "tol": knob(opts, "pinv_block_tol", 1e-8), "max_it": knob(opts, "pinv_block_max_it", 40)}
        if self.knobs_block["size"] < 0 or self.knobs_block["max_it"] < 1 or not self.knobs_block["tol"] > 0:
            raise SpectrumError(f"lu_pinv: -{opts.prefix}pinv_block_size must be >= 0 (0: automatic), "
                                "_max_it >= 1, _tol > 0", "option")
        # a symmetric A is factored as L D L^T (step 1): the same null pivots and generalised inverse,
        # from half the factor storage (measured at N = 65536, prepared: 12.0e6 entries against 23.6e6,
        # factorisation 2.2 s against 2.75 s)
        self.ldlt = knob(opts, "pinv_ldlt", True) and self.symmetric
        self.ksp, self.F = mumps_lu(A, opts.prefix + "pinv_", knobs.mumps_null_rtol, opts, symmetric=self.ldlt)
        with timer("lu"):
            mumps_setup(self.ksp)
        self.null_dim_mumps = int(self.F.getMumpsInfog(28))
        self.ordering = int(self.F.getMumpsInfog(7))  # MUMPS's code of the ordering it used (ICNTL(7))
        self.x, self.y = A.createVecs()
        self.r0, self.r1 = self.x.getOwnershipRange()
        # step 3's exact null vectors: e_j for every empty column j (right) and empty row (left)
        with timer("null_spaces"):
            cols = empty_lines(A)
            self.empty = {False: cols, True: cols if self.symmetric else empty_lines(A, transpose=True)}
        self._local_left = None  # the left null vectors next to the empty columns (_local_left_basis)
        self._local_norms = np.zeros(0)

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

    def _check_generalised_inverse(self, AB: np.ndarray, AX_norm: float):
        """Step 2: raise when G is not a generalised inverse (MUMPS's null-pivot count is wrong).

        ``AB = A (G A X - X) = A G A X - A X`` for (the first columns of) the
        random block X of step 3 (``AX_norm = |A X|_F`` of the same columns):
        the check costs a sparse product, no solve of its own."""
        err = np.linalg.norm(AB) / AX_norm
        if not np.isfinite(err) or err > 1e-6:
            raise SpectrumError(
                f"lu_pinv: the MUMPS factorisation with {self.null_dim_mumps} null pivots is not a generalised "
                f"inverse of the matrix (|A G A x - A x| / |A x| = {err:.1e}); its null-pivot count is wrong. Use "
                f"the default method cross_sinvert, or change -{self.opts.prefix}mumps_null_rtol", "factorisation")

    def _null_basis(self, transpose: bool, seed: int, refine: bool | None = None):
        """Step 3 for one side: (orthonormal basis of null(A) or null(A^T), the norms |A q| of its columns);
        ``refine`` True forces the second projection, False forbids it, None decides by the count;
        the third item says whether it ran.

        ``B = G A X - X`` spans the null space (``A B = A G A X - A X = 0``) and
        rounding. ``I - G A`` is an oblique projector, so B's null directions
        can differ in size by orders of magnitude: none is judged by its size
        in B. :func:`~granfail.linalg.blocks.range_basis` (Gram matrix, two BLAS-3
        passes, no tall SVD) gives a basis Q of the directions above
        :data:`~granfail.linalg.blocks.GRAM_RTOL` and the few remaining directions R;
        if ``|A Q|_F < cut`` every unit vector of span(Q) has ``|A q| < cut``
        (else the thin SVD of A Q keeps those below the cut). R (a handful of
        columns: the 4 surplus ones and any small null direction) is
        orthonormalised by its own SVD and its null directions are those of a
        Rayleigh-Ritz step with A below the cut (joining them to Q changes no
        value by more than ``|A Q|_2``, Weyl). Blocks are freed as soon as they
        are used (each is n x (d - z + 4) doubles, z the unit and local null vectors taken
        out first: at N = 65536 near failure 29 columns on the right and 24 on the left, 44 and
        36 MB, where the whole nullity would be 248 columns, 374 MB).
        """
        A, n = self.A, self.n
        # an empty column j of A (row, for the left side) makes e_j an exact null vector: those join the
        # basis as they are, and the projector only has to find the rest, so the block is as wide as the
        # null pivots beyond them (near failure at N = 65536: 219 of 244 null modes are the rotations of
        # grains whose contacts all slide or are open, and the block shrinks from 248 to 29 columns)
        known = self.empty[transpose]
        # the left null vectors the empty columns leave, found next to them (linalg.local_null)
        local = self._local_left_basis() if transpose else np.zeros((n, 0))
        p = max(self.null_dim_mumps - len(known) - local.shape[1], 0) + 4
        # X is made in slices, once for A X and again for the subtraction, rather than kept through
        # the solve: the peak holds two n x p blocks here (A X and B), not four
        AX = np.empty((n, p), order="F")
        for j0, j1, Xc in random_chunks(n, p, seed, 64):
            AX[:, j0:j1] = apply(A, Xc, transpose=transpose)
        B = self._solve_block(AX, transpose=transpose)
        AX_c_norm = np.linalg.norm(AX[:, :min(4, p)])
        del AX
        for j0, j1, Xc in random_chunks(n, p, seed, 64):
            B[:, j0:j1] -= Xc
        # null(A) = span(e_known) + its part with no component there: B's rows there are dropped
        B[known, :] = 0.0
        for _ in range(2 if local.shape[1] else 0):  # and what lies along the local vectors
            B -= fmatmul(local, local.T @ B)
        if not transpose:
            with self.timer("ginverse_check"):
                # on the first few columns: near failure B has hundreds, and A B costs a sparse product
                # per column (0.64 s at N = 65536 with 248 columns), where four already test G
                c = min(4, p)
                self._check_generalised_inverse(apply(A, B[:, :c]), AX_c_norm)
        N, s = self._basis(B, transpose)
        if len(known) or local.shape[1]:
            z = len(known)
            out = np.zeros((n, z + local.shape[1] + N.shape[1]), order="F")
            out[known, np.arange(z)] = 1.0
            out[:, z:z + local.shape[1]] = local
            out[:, z + local.shape[1]:] = N
            s = np.concatenate([np.zeros(z), self._local_norms if transpose else np.zeros(0), s])
            N = out
            del out
        if refine or (refine is None and N.shape[1] < self.null_dim_mumps):
            # fewer directions under the cut than the factorisation has null pivots: the rounding of
            # the solve G (A X) (about eps |G| |A X|, large once a nonzero sigma is small) can lift a
            # true null direction above the cut (measured on a near-failure N = 4096 k: a null
            # sigma of 4e-13 sigma_max came out at 1.7e-10, the cut 1e-10). Applying the projector
            # once more removes that error: (I - G A)^2 = I - G A exactly, while the new rounding
            # is eps |G| |A B|, with |A B| already at the first pass's error. The directions the
            # first pass found are kept (they are the more accurate) and the second pass adds only
            # what lies off them
            with self.timer("null_refine"):
                B -= self._solve_block(apply(A, B, transpose=transpose), transpose=transpose)
                for _ in range(2):  # two classical Gram-Schmidt passes, as in range_basis
                    B -= fmatmul(N, N.T @ B)
            M = self._basis(B, transpose)[0]
            M = orthonormal(M - fmatmul(N, N.T @ M)) if M.shape[1] else M
            N = hcat([N, M])
            s = np.concatenate([s, np.linalg.norm(apply(A, M, transpose=transpose), axis=0)]) if M.shape[1] else s
            self.refined += 1
            return N, s, True
        return N, s, False

    def _local_left_basis(self) -> np.ndarray:
        """Orthonormal left null vectors next to the empty columns of a nonsymmetric A, off the unit
        vectors of its empty rows, each checked with A (those with ``|A^T q|`` not under the cut
        dropped by a Rayleigh-Ritz step); their norms in ``_local_norms``. Made once per A."""
        if self._local_left is not None:
            return self._local_left
        cut = self.knobs.null_rtol * self.smax
        with self.timer("null_local"):
            if self.symmetric or not len(self.empty[False]):
                Q, s = np.zeros((self.n, 0), order="F"), np.zeros(0)
            else:
                Q, s = local_left_null(replicated_csr(self.A), self.empty[False], cut)
                if len(self.empty[True]) and Q.shape[1]:
                    Q[self.empty[True], :] = 0.0
                    Q = orthonormal(Q)
                    s = np.linalg.norm(apply(self.A, Q, transpose=True), axis=0)
            if not np.sqrt(np.sum(s ** 2)) < cut:
                s, Q, _ = rayleigh_ritz(self.A, Q, transpose=True)
                Q, s = Q[:, s < cut], s[s < cut]
        self._local_left, self._local_norms = Q, s
        return Q

    def _basis(self, B, transpose: bool):
        """Step 3's basis from span(B), level by level: Q, the directions of B's range above
        :data:`~granfail.linalg.blocks.GRAM_RTOL` of its largest, under the cut; then the same for
        the rest R of B, at R's own scale, while R has more than :data:`RAYLEIGH_RITZ_WIDTH`
        columns (at most :data:`MAX_LEVELS` levels); the last rest by a Rayleigh-Ritz step with A.
        Returns (orthonormal basis, |A q| of its columns).

        Why levels: near failure the null directions of B differ in size by up to six decades
        (at N = 65536, 244 null modes: the left block's Gram eigenvalues span 1e-7 to 1e-12 of the
        largest), so one Gram pass leaves a hundred null directions in R, and a Rayleigh-Ritz step
        on them (a thin SVD of a 188653 x 112 block) cost more than the block solve. Each level is
        two BLAS-3 passes over a block that shrinks, and each of its directions is checked with A as
        Q is; only a level whose |A Q|_F is not under the cut, and the last few columns (the 4
        surplus ones of the random block among them), take the Rayleigh-Ritz step."""
        A, cut = self.A, self.knobs.null_rtol * self.smax
        parts, norms = [], []
        rest = B
        for _ in range(MAX_LEVELS):
            with self.timer("null_orthonormalise"):
                Q, R = range_basis(rest)
                if parts and Q.shape[1]:
                    # Q lies in span(rest), which is orthogonal to the earlier levels up to the rounding
                    # of their projections: one more pass against them, then normal again
                    Q = orthonormal(_off(Q, parts))
            s = np.linalg.norm(apply(A, Q, transpose=transpose), axis=0)
            if not np.sqrt(np.sum(s ** 2)) < cut:
                with self.timer("null_rayleigh_ritz"):
                    s, Q, _ = rayleigh_ritz(A, Q, transpose=transpose)
                    Q, s = Q[:, s < cut], s[s < cut]
            parts.append(Q)
            norms.append(s)
            rest = R
            if R.shape[1] <= RAYLEIGH_RITZ_WIDTH or not np.any(R):
                break
        for _ in range(2):  # two classical Gram-Schmidt passes, as in range_basis
            rest = _off(rest, parts)
        with self.timer("null_rayleigh_ritz"):
            sR, QR, _ = rayleigh_ritz(A, rest, transpose=transpose)
        parts.append(QR[:, sR < cut])
        norms.append(sR[sR < cut])
        return hcat(parts), np.concatenate(norms)

    def _null_spaces(self, strict: bool = False):
        """Step 3: orthonormal right and left null bases (one basis when A is symmetric).

        A square A has as many left as right null vectors. Bases of different sizes mean that one
        side lost a direction to rounding, or that MUMPS missed a null pivot and one side still
        caught its direction: the smaller side is projected a second time. If the sizes still
        differ, the method raises (``missed_null``; ``auto`` falls back to ``cross_sinvert``) when
        ``strict`` (the null spaces alone, :func:`~granfail.spectrum.driver.null_spaces`, which
        have nothing else to find a missed direction by) or when the smaller side is below MUMPS's
        count; otherwise the larger side keeps its directions of smallest ``|A q|``, as many as
        the smaller has (``details()["null_trimmed"]``), and step 4 finds what a missed pivot left:
        G inverts that direction, so its tiny singular value is among the largest of A^+ (measured
        on a near-failure N = 16384 k: 42 pivots, 42 right and 43 left directions, and 44 null
        values, two of them at 3e-12 and 5e-12 sigma_max from step 4)."""
        with self.timer("null_spaces"):
            NR, sR, right_refined = self._null_basis(False, 11)
            if self.symmetric:
                return NR, NR, sR
            NL, sL, left_refined = self._null_basis(True, 13)
            if NR.shape[1] < NL.shape[1] and not right_refined:
                NR, sR, _ = self._null_basis(False, 11, refine=True)
            elif NL.shape[1] < NR.shape[1] and not left_refined:
                NL, sL, _ = self._null_basis(True, 13, refine=True)
            d = min(NR.shape[1], NL.shape[1])
            if NR.shape[1] != NL.shape[1] and (strict or d < self.null_dim_mumps):
                raise SpectrumError(
                    f"lu_pinv: {NR.shape[1]} right and {NL.shape[1]} left null vectors under the cut "
                    f"{self.knobs.null_rtol:g} sigma_max ({self.null_dim_mumps} null pivots): a null direction "
                    "of one side is lost in rounding or missed by the pivots", "missed_null")
            if NR.shape[1] != NL.shape[1]:
                self.trimmed = abs(NR.shape[1] - NL.shape[1])
                # a stable sort keeps the unit columns (|A e_j| = 0) first and in order, as step 4's
                # projections expect (ProjectedOperator's units_in / units_out)
                keep_r, keep_l = np.argsort(sR, kind="stable")[:d], np.argsort(sL, kind="stable")[:d]
                NR, sR, NL = NR[:, keep_r], sR[keep_r], NL[:, keep_l]
        self._local_left = None  # copied into NL; not held through step 4 (338 MB at N = 65536)
        return NR, NL, sR

    def _largest_of_pinv_block(self, NR, want, need):
        """Step 4 for a symmetric A: block Krylov (:mod:`~granfail.spectrum.block_krylov`) on
        ``A^+ = P G P``, ``P = I - N_R N_R^T``; returns (right, left) vectors of A (``u = sign(lambda) v``)."""
        knobs, opts = self.knobs_block, self.opts

        def op(X):
            Y = self._solve_block(X - fmatmul(NR, NR.T @ X))
            Y -= fmatmul(NR, NR.T @ Y)
            return Y

        with self.timer("block_krylov"):
            b = knobs["size"] or max(4, -(-want // 2))  # step 4 says why half of want
            X0 = random_block(self.n, b, 17)
            res = largest_eigenpairs(op, X0 - NR @ (NR.T @ X0), want, knobs["tol"], knobs["max_it"], need)
        self.its += res.steps
        self.block_size = b
        self.pinv_solves = res.products + want
        if res.converged < need:
            p = opts.prefix
            raise SpectrumError(
                f"lu_pinv: block Krylov on the pseudo-inverse: {res.converged} of {need} eigenpairs converged "
                f"in {res.steps} steps of block size {b} (see -{p}pinv_block_max_it, -{p}pinv_block_size, "
                f"-{p}pinv_block_tol; -{p}pinv_block false for Lanczos)", "not_converged")
        # one more application of A^+ to the Ritz vectors: a Krylov residual r (|r| <= tol |theta|) may
        # point along A's large singular values, where it costs up to tol sigma_max in A's residual
        # (measured: tol 1e-8 gave 1.4e-8 sigma_max at N = 16384); A^+ scales such a component by
        # sigma_i / sigma_j, which leaves ~tol sigma_i
        with self.timer("block_krylov"):
            Va = orthonormal(op(res.vectors))
        return Va, Va * np.sign(res.values[:Va.shape[1]])

    def _largest_of_pinv(self, NR, NL, want):
        """Step 4: (right, left) vectors of A for the ``want`` largest triplets of A^+."""
        PETSc, SLEPc, A, opts = _PETSc(), _SLEPc(), self.A, self.opts
        n = self.n
        with self.timer("lanczos"):
            # one classical Gram-Schmidt pass per projection (bases orthonormal to rounding)
            ctx = ProjectedOperator(self.ksp.solve, NL, NR, self.r0, self.r1, self.comm,
                                    units_in=self.empty[True], units_out=self.empty[False],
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
                        f"-{opts.prefix}pinv_svd_ncv)", "not_converged")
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
                release(svd)
                S.destroy()
        return Va, Ua

    def right(self, nev):
        NR, NL, sR = self._null_spaces()  # steps 2 and 3
        self.null = (NR, NL, sR)
        want = min(max(1, nev - NR.shape[1]) + 2, self.n - NR.shape[1])
        if self.symmetric and self.knobs_block["on"]:
            # the two beyond the request are a guard for the driver's Rayleigh-Ritz step; only the
            # requested ones must converge
            Va, Ua = self._largest_of_pinv_block(NR, want, max(1, min(nev - NR.shape[1], want)))
        else:
            Va, Ua = self._largest_of_pinv(NR, NL, want)
        # the null bases go to the driver through null_bases() (not copied into this block: near
        # failure each is 360 MB)
        self.U = Ua
        return Va

    def request_limit(self, n):
        # the null bases come from projectors and the rest from A^+, whose rank is n - d: all n
        return n

    def pinv_solve(self, b: np.ndarray, NR: np.ndarray, NL: np.ndarray, residual_rtol: float = 1e-8):
        """``A^+ b = P_R G P_L b`` from the factorisation (G a generalised inverse of A, step 2's
        check; ``P_R = I - NR NR^T``, ``P_L = I - NL NL^T`` with the null bases of step 3): for any
        G with ``A G A = A``, ``P_R G P_L`` satisfies the four Penrose conditions, so it is the
        pseudoinverse (Rao and Mitra, Generalized Inverse of Matrices, 1971). Two solves: the
        second refines by the residual (one step of iterative refinement; measured on a
        near-failure N = 4096 k it brings |A x - P_L b| / |b| from 1e-11 to the bordered solve's
        1e-12, at 0.01 s against 0.08 s). None when the residual still exceeds ``residual_rtol
        |b|`` (the caller's bordered solve then decides)."""
        b = np.asarray(b, float)
        bnorm = float(np.linalg.norm(b))
        y = b - NL @ (NL.T @ b)
        x = np.zeros_like(b)
        r = y
        for _ in range(2):
            dx = self._solve_block(r[:, None])[:, 0]
            x += dx - NR @ (NR.T @ dx)
            r = y - apply(self.A, x[:, None])[:, 0]
            r -= NL @ (NL.T @ r)
        if not (bnorm == 0.0 or np.linalg.norm(r) <= residual_rtol * bnorm):
            return None
        return x

    def null_bases(self):
        # handed over, not kept: the driver builds the result from them and nothing else holds them
        null, self.null = self.null, None
        return null

    def left(self, nev):
        return self.U

    def details(self):
        out = super().details()
        out["factorisation"] = "ldlt" if self.ldlt else "lu"
        out["ordering"] = self.ordering
        if self.pinv_solves is not None:
            out["pinv_solves"] = self.pinv_solves
        if self.block_size is not None:
            out["block_size"] = self.block_size
        if self.refined:
            out["null_refined"] = self.refined
        if self.trimmed:
            out["null_trimmed"] = self.trimmed
        return out

    def destroy(self):
        self.x.destroy()
        self.y.destroy()
        # the factor's Python handle goes first: while it is held, the reset cannot free the factor
        self.F = None
        release(self.ksp)
        self.ksp = None
