"""Null modes, pseudoinverse velocities and stability measures (Secs. III D-E, V B).

Null-mode classes (Sec. V B, Fig. 5). A right null vector ``k v = 0`` is

* *trivial* if it lies in the span of the motions that are free by
  construction: the two rigid translations of the whole assembly (the walls
  translate with the grains: a shift in x moves LEFT and RIGHT, one in y
  moves BOTTOM and TOP) and the free spin of each grain none of whose
  contacts resists a rotation (all of them sliding, frictionless or walls:
  with frozen statuses, ``dF_t = s mu dF_n`` does not see a spin);
* *rotational* if, once the trivial part of the null space is taken out, it
  moves no grain centre and no wall: only ``r theta`` components, as the
  square-loop rotation of Fig. 5, which does no work under the load;
* *nontrivial* otherwise: it deforms the packing or moves a wall, and only
  such a mode can trigger failure.

Null spaces are often degenerate (several translations, spins and loops at
sigma = 0), so the individual vectors a solver returns are arbitrary
rotations within the null space. The classification therefore works on
subspaces: with an orthonormal basis Q of the null space and T of the
trivial motions, the sines of the principal angles between span(Q) and T
are the singular values of ``(I - T T^T) Q``; those below ``angle_tol``
count the trivial dimensions, and the corresponding right singular vectors
give their basis inside span(Q). The rest of span(Q) is treated the same
way against the rotation-only coordinates (the sines are then the singular
values of its translational and wall rows). Counts come from singular
values of these projections, never from inspecting single vectors.

Pseudoinverse velocities (Eq. 19, Appendix A): ``v_th = k~ f_ext_dot`` is
the minimum-norm least-squares solution of ``k v = f_ext_dot``. Without a
dense SVD it comes from one sparse LU of k bordered by its right and left
null bases (see :func:`pinv_velocities`), or from LSQR started from zero
with the right null vectors projected out of the result. At small N both
equal ``numpy.linalg.pinv(k) @ f_ext_dot``.

Sign convention: the walls are pushed inward, so the external force rate on
the TOP wall coordinate is ``-eps`` and on the BOTTOM one ``+eps``; with
``k = -df/du`` and ``f + f_ext = 0`` in equilibrium, quasistatic motion
satisfies ``f_ext_dot = k v`` (Eq. 17).
"""
from __future__ import annotations

import time as _time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..dem.contacts import ContactNetwork, is_sliding
from ..linalg.blocks import apply as apply_block, gather, mumps_null_pivot_detection, mumps_setup, orthonormal, release
from ..reports import Record
from ..dem.scene import BOTTOM, LEFT, RIGHT, TOP
from .stiffness import DofMap, Stiffness

__all__ = ["ANGLE_TOL", "trivial_motions", "NullModes", "classify_null_modes", "velocity_vector",
           "full_velocity", "load_rate_vector", "PinvResult", "pinv_velocities", "stability_measures", "StabilityMeasures",
           "PinvError"]

#: sine of the principal angle below which a null direction is taken to lie in
#: the trivial (or rotation-only) subspace. Null vectors from the spectrum
#: solver are accurate to ~eps sigma_max / sigma_gap (1e-10 or better on DEM
#: matrices), while a genuine deformation mode sits at an angle of order one.
ANGLE_TOL = 1e-6


class PinvError(RuntimeError):
    """The least-squares solve for v_th did not converge."""


def _as_columns(vectors, n: int) -> np.ndarray:
    """Null vectors as an (n, d) array, from (n, d), (d, n) or a list of 1-D arrays."""
    if isinstance(vectors, (list, tuple)):
        if len(vectors) == 0:
            return np.zeros((n, 0))
        V = np.column_stack([np.asarray(v, float).ravel() for v in vectors])
    else:
        V = np.asarray(vectors, float)
        if V.ndim == 1:
            V = V[:, None]
        if V.shape[0] != n and V.ndim == 2 and V.shape[1] == n:
            V = V.T
    if V.shape[0] != n:
        raise ValueError(f"null vectors have {V.shape[0]} entries, the DOF map has {n}")
    return V


def _trivial_parts(net: ContactNetwork, dofs: DofMap) -> tuple[np.ndarray, np.ndarray]:
    """The two unit translations, (dofs.size, 2), and the DOF indices of the free spins."""
    n = dofs.size
    ng = dofs.n_grains
    wslot = dofs.wall_slot
    trans = np.zeros((n, 2))
    for axis, walls in ((0, (LEFT, RIGHT)), (1, (BOTTOM, TOP))):
        trans[3 * np.arange(ng) + axis, axis] = 1.0
        for w in walls:
            if wslot[w] >= 0:
                trans[wslot[w], axis] = 1.0
    trans /= np.linalg.norm(trans, axis=0)
    slot = dofs.grain_slot
    pi = np.asarray(net.i, np.int64)[dofs.pairs]
    pj = np.asarray(net.j, np.int64)[dofs.pairs]
    resisting = ~is_sliding(np.asarray(net.status)[dofs.pairs])
    held = np.zeros(ng, bool)
    held[slot[pi[resisting]]] = True
    held[slot[pj[resisting]]] = True
    return trans, 3 * np.flatnonzero(~held) + 2


def trivial_motions(net: ContactNetwork, dofs: DofMap) -> np.ndarray:
    """Orthonormal basis of the motions free by construction, (dofs.size, 2 + n_free_spins).

    Columns: translation along x (grains and the LEFT/RIGHT walls), along y
    (grains and BOTTOM/TOP), then the spin of every kept grain whose kept
    grain contacts are all sliding or frictionless (or that touches only
    walls).
    """
    trans, spins = _trivial_parts(net, dofs)
    e = np.zeros((dofs.size, spins.size))
    e[spins, np.arange(spins.size)] = 1.0
    return np.column_stack([trans, e])


@dataclass
class NullModes:
    """A null space split into trivial, rotational and nontrivial subspaces.

    Each basis is an orthonormal (dofs.size, count) array inside the given
    null space; together they span it. ``sines_trivial`` are the sines of the
    principal angles between the null space and the trivial motions (ascending),
    ``sines_rotational`` those between the remainder and the rotation-only
    coordinates: the margins of the classification.
    """

    trivial: np.ndarray
    rotational: np.ndarray
    nontrivial: np.ndarray
    sines_trivial: np.ndarray
    sines_rotational: np.ndarray
    angle_tol: float = ANGLE_TOL

    @property
    def counts(self) -> dict:
        return {"trivial": int(self.trivial.shape[1]), "rotational": int(self.rotational.shape[1]),
                "nontrivial": int(self.nontrivial.shape[1]),
                "total": int(self.trivial.shape[1] + self.rotational.shape[1] + self.nontrivial.shape[1])}

    def to_dict(self, vectors: bool = False) -> dict:
        d = dict(self.counts)
        d["angle_tol"] = self.angle_tol
        d["sines_trivial"] = self.sines_trivial.tolist()
        d["sines_rotational"] = self.sines_rotational.tolist()
        if vectors:
            for name in ("trivial", "rotational", "nontrivial"):
                d[name + "_vectors"] = getattr(self, name).T.tolist()
        return d


def _split(Q: np.ndarray, residual_rows: np.ndarray, tol: float):
    """Split span(Q) (orthonormal columns) by the singular values of ``residual_rows``,
    the part of Q outside a subspace: small ones -> inside it."""
    d = Q.shape[1]
    if d == 0:
        return Q, Q, np.zeros(0)
    # the small d x d triangle has the same singular values and right vectors
    r = np.linalg.qr(residual_rows, mode="r") if residual_rows.shape[0] > d else residual_rows
    _, s, wt = np.linalg.svd(r, full_matrices=True)
    sines = np.zeros(d)
    sines[:s.size] = s  # missing singular values (fewer rows than d) are zeros
    order = np.argsort(sines, kind="stable")
    W = wt.T[:, order]
    sines = sines[order]
    inside = sines < tol
    return Q @ W[:, inside], Q @ W[:, ~inside], sines


def classify_null_modes(null_vectors, net: ContactNetwork, dofs: DofMap, angle_tol: float = ANGLE_TOL) -> NullModes:
    """Classify the span of ``null_vectors`` (right null vectors of k or k_tot).

    ``null_vectors``: an (n, d) array, a (d, n) array or a list of vectors
    on the DOFs of ``dofs`` (e.g. ``SpectrumResult.right[:, :null_dim]``).
    """
    Q = orthonormal(_as_columns(null_vectors, dofs.size))
    trans, spins = _trivial_parts(net, dofs)
    # projection onto the trivial span: spins are unit vectors on their own
    # coordinates, orthogonal to the translations
    outside_trivial = Q - trans @ (trans.T @ Q)
    outside_trivial[spins] = 0.0
    triv, rest, s_triv = _split(Q, outside_trivial, angle_tol)
    rot_rows = np.zeros(dofs.size, bool)
    rot_rows[dofs.rotational()] = True
    rot, nontriv, s_rot = _split(rest, rest[~rot_rows], angle_tol)
    return NullModes(trivial=_fix_signs(triv), rotational=_fix_signs(rot), nontrivial=_fix_signs(nontriv),
                     sines_trivial=s_triv, sines_rotational=s_rot, angle_tol=angle_tol)


def _fix_signs(B: np.ndarray) -> np.ndarray:
    """Make the largest component of each basis vector positive (a reproducible sign)."""
    if B.shape[1] == 0:
        return B
    idx = np.argmax(np.abs(B), axis=0)
    return B * np.sign(B[idx, np.arange(B.shape[1])])


# ---------------------------------------------------------------- vectors from a state
def full_velocity(state) -> np.ndarray:
    """Simulation velocities in the full 3 N + 4 layout: (v_x, v_y, r omega)
    per grain, then the four wall velocities."""
    n = state.n
    full = np.empty(3 * n + 4)
    g = full[:3 * n].reshape(n, 3)
    g[:, :2] = state.vel
    g[:, 2] = state.radius * state.omega
    full[3 * n:] = state.wall_vel
    return full


def velocity_vector(state, dofs: DofMap) -> np.ndarray:
    """Simulation velocities on the DOFs of k: (v_x, v_y, r omega) per kept grain,
    then the velocities of the kept walls."""
    return dofs.restrict(full_velocity(state))


def load_rate_vector(dofs: DofMap, eps: float) -> np.ndarray:
    """f_ext_dot of the vertical loading (Eq. 6): ``-eps`` on the TOP wall
    coordinate, ``+eps`` on BOTTOM (inward), zero elsewhere."""
    f = np.zeros(dofs.size)
    slot = dofs.wall_slot
    for w, sign in ((TOP, -1.0), (BOTTOM, 1.0)):
        if slot[w] < 0:
            raise ValueError(f"wall {w} carries the load but has no contact: it is not a degree of freedom")
        f[slot[w]] = sign * eps
    return f


# ---------------------------------------------------------------- pseudoinverse velocities
@dataclass
class PinvResult:
    """v_th of Eq. 19 and how it was obtained."""

    v: np.ndarray
    method: str
    iterations: int
    residual: float          # |k v - f| / |f|
    normal_residual: float   # |k^T (k v - f)| / (|k|_est |k v - f|), LSQR's own measure
    converged: bool
    wall_time: float


def _deflate(v: np.ndarray, Z: np.ndarray) -> np.ndarray:
    return v - Z @ (Z.T @ v) if Z.shape[1] else v


def pinv_velocities(k, fdot: np.ndarray, null_vectors=None, left_null_vectors=None, comm=None,
                    method: str = "auto", rtol: float = 1e-12, max_it: int | None = None,
                    residual_rtol: float = 1e-8) -> PinvResult:
    """Minimum-norm least-squares solution of ``k v = fdot`` (Eq. 19).

    ``k``: a :class:`~granfail.mechanics.stiffness.Stiffness` (its mechanical k), a
    PETSc Mat, or a scipy sparse matrix / numpy array. ``null_vectors`` and
    ``left_null_vectors``: orthonormalisable bases Z of the right and Y of
    the left null space of k (``SpectrumResult.right``/``left`` restricted
    to the null dimension).

    Methods:

    ``bordered`` (the default when both Z and Y are given): one sparse LU
    (MUMPS through PETSc on ``comm``, on this process alone without one) of
    ``[[k, Y], [Z^T, 0]]``, which is nonsingular when Z and Y span the
    null spaces. Its solution ``[v, lam]`` has ``lam = Y^T f``,
    ``k v = f - Y Y^T f`` (the part of f in range(k)) and ``Z^T v = 0``:
    v is exactly the pseudoinverse solution. Options: ``-granfail_pinv_*``.

    ``lsqr``: LSQR from zero (PETSc KSPLSQR, ``-granfail_lsqr_*``; scipy's
    lsqr for scipy input), Z projected out of the result. Needs no left
    vectors but its iteration count grows with sigma_max / sigma_min
    (~37000 iterations at N = 4096, where sigma_min ~ 1e-7 sigma_max).

    Either way the answer is checked: ``|k v - P f| / |f| <= residual_rtol``
    with P the projector on range(k) as seen by the method; otherwise
    :class:`PinvError` is raised. The returned vector is replicated.
    """
    t0 = _time.perf_counter()
    fdot = np.asarray(fdot, float)
    n = fdot.shape[0]
    Z = orthonormal(_as_columns(null_vectors, n)) if null_vectors is not None else np.zeros((n, 0))
    Y = orthonormal(_as_columns(left_null_vectors, n)) if left_null_vectors is not None else None
    if method not in ("auto", "bordered", "lsqr"):
        raise ValueError(f"method={method!r}: choose auto, bordered or lsqr")
    if method == "auto":
        method = "bordered" if (Y is not None and null_vectors is not None) else "lsqr"
    if method == "bordered" and (Y is None or Y.shape[1] != Z.shape[1]):
        raise ValueError("the bordered solve needs right and left null bases of the same dimension "
                         f"(got {Z.shape[1]} and {None if Y is None else Y.shape[1]})")
    csr, mat = None, None
    if isinstance(k, Stiffness):
        csr, mat = k.k_csr, k.k
        comm = comm if comm is not None else mat.getComm()
    elif hasattr(k, "getSize"):
        mat = k
        comm = comm if comm is not None else mat.getComm()
    else:
        csr = sp.csr_matrix(k) if not sp.issparse(k) else k.tocsr()
    shape = csr.shape if csr is not None else tuple(mat.getSize())
    if shape != (n, n):
        raise ValueError(f"k is {shape}, f_ext_dot has {n} entries")
    fnorm = float(np.linalg.norm(fdot))
    if fnorm == 0.0:
        return PinvResult(v=np.zeros(n), method="trivial (f = 0)", iterations=0, residual=0.0,
                          normal_residual=0.0, converged=True, wall_time=_time.perf_counter() - t0)
    if csr is not None:
        apply, apply_t = (lambda x: csr @ x), (lambda x: csr.T @ x)
    else:
        apply = lambda x: apply_block(mat, x[:, None])[:, 0]  # noqa: E731
        apply_t = lambda x: apply_block(mat, x[:, None], transpose=True)[:, 0]  # noqa: E731
    target = fdot
    if method == "bordered":
        if csr is None:
            raise ValueError("the bordered solve needs k as a Stiffness or a scipy matrix (its CSR)")
        v, its, converged, how = _bordered_solve(csr, fdot, Z, Y, comm)
        target = fdot - Y @ (Y.T @ fdot)
        hint = "(are the null bases complete? check the null dimension; -granfail_pinv_ksp_view shows the solver)"
    else:
        max_it = max_it if max_it is not None else max(20 * n, 2000)
        if mat is not None:
            v, its, converged, how = _lsqr_petsc(mat, fdot, rtol, max_it, "granfail_lsqr_")
        else:
            out = spla.lsqr(csr, fdot, atol=rtol, btol=rtol, conlim=1e20, iter_lim=max_it)
            v, istop, its = out[0], out[1], int(out[2])
            converged = istop in (1, 2, 4, 5) and its < max_it
            how = f"scipy.sparse.linalg.lsqr (istop={istop})"
        hint = "(raise -granfail_lsqr_ksp_max_it, or check with -granfail_lsqr_ksp_monitor)"
    v = _deflate(v, Z)
    r = apply(v) - fdot
    rn = float(np.linalg.norm(r))
    atr = float(np.linalg.norm(apply_t(r)))
    knorm = max(float(np.linalg.norm(apply_t(fdot))) / fnorm, 1e-300)  # a lower estimate of |k|
    normal = atr / (knorm * rn) if rn > 0 else 0.0
    res = PinvResult(v=v, method=how, iterations=its, residual=rn / fnorm, normal_residual=normal,
                     converged=bool(converged), wall_time=_time.perf_counter() - t0)
    off = float(np.linalg.norm(apply(v) - target)) / fnorm
    if method == "bordered" and off > residual_rtol:
        res.converged = False
    if not res.converged:
        raise PinvError(f"the {method} solve for v_th did not converge ({how}, {its} iterations): "
                        f"|k v - f|/|f| = {res.residual:.2e}, distance from the range part {off:.2e} {hint}")
    return res


_PINV_DEFAULTS = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}


#: a pivot of the bordered LU below this times max|B| means the bordered
#: matrix is singular, i.e. the null bases given were incomplete. Legitimate
#: small singular values of DEM stiffness matrices are ~1e-7 sigma_max and
#: above (N <= 65536, see granfail.spectrum), rounding-level ones ~1e-16.
BORDER_PIVOT_RTOL = 1e-12


def _bordered_solve(k: sp.csr_matrix, f: np.ndarray, Z: np.ndarray, Y: np.ndarray, comm):
    """Solve [[k, Y], [Z^T, 0]] [v; lam] = [f; 0]; returns (v, 1, ok, description).

    A singular bordered matrix (null bases incomplete) raises PinvError: its
    LU would still return a solution of the consistent system, with an
    arbitrary component along the missing null vector.
    """
    n, d = k.shape[0], Z.shape[1]
    B = sp.bmat([[k, sp.csr_matrix(Y)], [sp.csr_matrix(Z.T), None]], format="csr")
    rhs = np.concatenate([f, np.zeros(d)])
    singular = ("the bordered matrix [[k, Y], [Z^T, 0]] is singular: the null bases given ({} vectors) do not "
                "span the null space of k (is the null dimension right?)")
    from ..linalg import runtime as _petsc
    from .stiffness import csr_to_petsc
    PETSc = _petsc.PETSc
    opts = _petsc.SolverOptions("granfail_pinv_", _PINV_DEFAULTS)
    # MUMPS even for one process: the border's d dense rows and columns defeat SuperLU's orderings
    # (measured on an N = 4096 k with d = 9: 6.5 to 460 s for the factorisation, against about a second)
    A = csr_to_petsc(B, comm if comm is not None else PETSc.COMM_SELF)
    x, b = A.createVecs()
    r0, r1 = b.getOwnershipRange()
    b.setArray(rhs[r0:r1])
    ksp = PETSc.KSP().create(comm=A.getComm())
    try:
        with opts.inserted():
            ksp.setOptionsPrefix("granfail_pinv_")
            ksp.setOperators(A)
            ksp.setFromOptions()
            pc = ksp.getPC()
            checked = pc.getType() == "lu" and pc.getFactorSolverType() == "mumps"
            if checked:
                # MUMPS null-pivot detection, relative to the norm of the matrix
                mumps_null_pivot_detection(pc, BORDER_PIVOT_RTOL)
                mumps_setup(ksp)
            else:
                ksp.setUp()
            if checked and pc.getFactorMatrix().getMumpsInfog(28) > 0:
                raise PinvError(singular.format(d))
            ksp.solve(b, x)
        reason = ksp.getConvergedReason()
        how = (f"bordered LU, border {d} (PETSc KSP {ksp.getType()}, PC {pc.getType()} "
               f"{pc.getFactorSolverType() if pc.getType() in ('lu', 'cholesky') else ''}; reason {reason}"
               + ("" if checked else "; no singularity check: not MUMPS LU") + ")")
        xs = gather(x)
    except PETSc.Error as e:
        raise PinvError(f"the bordered LU for v_th failed: {e}") from e
    finally:
        release(ksp)
        x.destroy()
        b.destroy()
        A.destroy()
    opts.warn_unused()
    return xs[:n], 1, reason > 0 and bool(np.all(np.isfinite(xs))), how


_LSQR_DEFAULTS = {"ksp_type": "lsqr", "pc_type": "none", "ksp_atol": 0.0}


def _lsqr_petsc(A, f: np.ndarray, rtol: float, max_it: int, prefix: str):
    """KSPLSQR from x = 0 on A's communicator; returns (x, iterations, converged, description)."""
    from ..linalg import runtime as _petsc
    PETSc = _petsc.PETSc
    opts = _petsc.SolverOptions(prefix, {**_LSQR_DEFAULTS, "ksp_rtol": rtol, "ksp_max_it": max_it})
    x, b = A.createVecs()
    r0, r1 = b.getOwnershipRange()
    b.setArray(f[r0:r1])
    x.set(0.0)
    ksp = PETSc.KSP().create(comm=A.getComm())
    try:
        with opts.inserted():
            ksp.setOptionsPrefix(prefix)
            ksp.setOperators(A)
            ksp.setInitialGuessNonzero(False)
            ksp.setFromOptions()
            ksp.solve(b, x)
        reason = ksp.getConvergedReason()
        its = ksp.getIterationNumber()
        method = f"PETSc KSP {ksp.getType()} (reason {reason})"
        v = gather(x)
    finally:
        release(ksp)
        x.destroy()
        b.destroy()
    opts.warn_unused()
    return v, int(its), reason > 0, method


# ---------------------------------------------------------------- Eqs. 18, 20-24, 34-36
@dataclass(kw_only=True)
class StabilityMeasures(Record):
    """The stability measures of one snapshot (see :func:`stability_measures` for each).

    A field is None (and absent from ``to_dict()``) when
    its input is missing: the k_geo forms without k_geo, the forms of the
    directions n_f, n_v when v or f_ext_dot is zero, the v_th forms without
    v_th, the overlaps without nontrivial null modes.
    """

    _OPTIONAL: ClassVar[frozenset] = frozenset({
        "vkgeov", "vkgeov_over_vv", "vktotv_over_vv", "k_micro_nkn", "nf_dot_nv", "k_micro_approx",
        "vthkvth_over_vthvth", "vthktotvth_over_vthvth", "null_overlaps", "null_fraction"})

    vv: float
    vkv: float
    vkv_over_vv: float
    vkgeov: float | None = None
    vkgeov_over_vv: float | None = None
    vktotv_over_vv: float | None = None
    delta: float                       # Eq. 18
    k_micro: float                     # Eq. 35
    k_micro_nkn: float | None = None   # Eq. 36, n_f . k n_v
    nf_dot_nv: float | None = None
    k_micro_approx: float | None = None  # Eq. 36, (v k v / v v) / (n_f . n_v)
    sigma_dot_D: float                 # Eq. 32
    eps_dot_D: float                   # Eq. 33
    k_macro: float                     # Eq. 34
    vthkvth_over_vthvth: float | None = None
    vthktotvth_over_vthvth: float | None = None
    null_overlaps: list | None = None
    null_fraction: float | None = None


def _quad(a: sp.spmatrix, x: np.ndarray, y: np.ndarray) -> float:
    return float(x @ (a @ y))


def stability_measures(stiff: Stiffness, state, eps: float, v_th: np.ndarray | None = None,
                       nontrivial: np.ndarray | None = None) -> StabilityMeasures:
    """Stability measures of a snapshot, as a :class:`StabilityMeasures`.

    ``state`` gives the simulation velocities v (DOF order of
    :func:`velocity_vector`) and the box; ``eps`` is the loading rate, so
    ``f_ext_dot`` is :func:`load_rate_vector`. Returns the quadratic forms
    ``vkv/vv``, ``v k_tot v / vv``, ``v k_geo v`` (and per vv), ``v_th k v_th /
    v_th v_th`` (if ``v_th`` is given), ``k_micro`` of Eq. 35 and both forms of
    Eq. 36, ``k_macro`` of Eq. 34, ``Delta`` of Eq. 18, and the overlaps
    ``|v . v0| / (|v| |v0|)`` with each column of ``nontrivial`` (Fig. 13)
    plus the fraction ``|P v| / |v|`` of v inside their span.

    k_macro: ``sigma_dot_D = eps / L_x`` (Eq. 32, compression counted
    positive) over ``-eps_dot_D`` with ``eps_dot_D = (dL_y/dt)/L_y - (dL_x/dt)/L_x``
    (Eq. 33) from the wall velocities; the sign makes a packing that yields
    to the increasing vertical load (L_y shrinking) stiff and positive.
    """
    dofs = stiff.dofs
    k = stiff.k_csr
    kg = stiff.k_geo_csr
    v = velocity_vector(state, dofs)
    fdot = load_rate_vector(dofs, eps)
    vv = float(v @ v)
    out = {}
    kv = k @ v
    fn = float(np.linalg.norm(fdot))
    out["vv"] = vv
    out["vkv"] = float(v @ kv)
    out["vkv_over_vv"] = out["vkv"] / vv if vv > 0 else float("nan")
    if kg is not None:
        out["vkgeov"] = _quad(kg, v, v)
        out["vkgeov_over_vv"] = out["vkgeov"] / vv if vv > 0 else float("nan")
        out["vktotv_over_vv"] = (out["vkv"] + out["vkgeov"]) / vv if vv > 0 else float("nan")
    out["delta"] = float(np.linalg.norm(fdot - kv)) / fn if fn > 0 else float("nan")
    vn = np.sqrt(vv)
    out["k_micro"] = fn / vn if vn > 0 else float("inf")
    if vn > 0 and fn > 0:
        nf, nv = fdot / fn, v / vn
        out["k_micro_nkn"] = float(nf @ (k @ nv))
        cos = float(nf @ nv)
        out["nf_dot_nv"] = cos
        out["k_micro_approx"] = out["vkv_over_vv"] / cos if cos != 0 else float("inf")
    lx = float(state.wall_pos[RIGHT] - state.wall_pos[LEFT])
    ly = float(state.wall_pos[TOP] - state.wall_pos[BOTTOM])
    wv = state.wall_vel
    eps_dot_d = (wv[TOP] - wv[BOTTOM]) / ly - (wv[RIGHT] - wv[LEFT]) / lx
    sigma_dot_d = eps / lx
    out["sigma_dot_D"] = sigma_dot_d
    out["eps_dot_D"] = float(eps_dot_d)
    out["k_macro"] = float(-sigma_dot_d / eps_dot_d) if eps_dot_d != 0 else float("inf")
    if v_th is not None:
        tt = float(v_th @ v_th)
        out["vthkvth_over_vthvth"] = _quad(k, v_th, v_th) / tt if tt > 0 else float("nan")
        if kg is not None:
            out["vthktotvth_over_vthvth"] = (_quad(k, v_th, v_th) + _quad(kg, v_th, v_th)) / tt if tt > 0 \
                else float("nan")
    if nontrivial is not None:
        B = np.asarray(nontrivial, float).reshape(dofs.size, -1)
        ov = []
        for a in range(B.shape[1]):
            b = B[:, a]
            nb = np.linalg.norm(b)
            ov.append(abs(float(v @ b)) / (vn * nb) if vn > 0 and nb > 0 else float("nan"))
        out["null_overlaps"] = ov
        Qb = orthonormal(B) if B.shape[1] else B
        out["null_fraction"] = float(np.linalg.norm(Qb.T @ v)) / vn if vn > 0 and Qb.shape[1] else 0.0
    return StabilityMeasures(**out)
