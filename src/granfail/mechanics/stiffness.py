"""The stiffness matrix of a contact network: c, K S, k = c K S c^T, k_geo.

Degrees of freedom (Eqs. 7-8): per kept grain ``(u_x, u_y, r theta)``, whose
conjugate forces are ``(f_x, f_y, tau / r)``, then one coordinate per kept
wall (its position along its normal axis). The order in the full, unreduced
vector is grain-major, ``3 g + (0, 1, 2)``, then ``3 N + w``; a
:class:`DofMap` records which of these survive rattler removal (Sec. III A)
and where each one sits.

Configuration matrix (Eq. 10, with the lever factor of Appendix C). For a
grain pair ``i < j`` with ``X = x_i - x_j``, ``X = |X|``, ``n = X / X``,
``t = (-n_y, n_x)``, ``R = r_i + r_j`` and ``lam = X / R``, the generalised
force of the contact force ``F = (F_n, F_t)`` is

    f_i = F_n n + F_t t,      (tau / r)_i = -lam F_t,
    f_j = -(F_n n + F_t t),   (tau / r)_j = -lam F_t,

so the two columns of c for the contact are ``c_n = (n, 0, -n, 0)`` and
``c_t = (t, -lam, -t, -lam)`` on ``(i_xy, i_r, j_xy, j_r)``. The rotational
entries have the same sign for both grains (convention C2 of the README). ``c^T u`` is
then exactly what the DEM does to the springs: ``(c^T u)_n`` is the increase
of the centre distance (the overlap decreases by it) and ``(c^T u)_t`` the
increment of the tangential spring. For a grain-wall contact with inward
wall normal ``e = sign * e_axis`` the normal column is ``+sign`` on the
grain's axis component and ``-sign`` on the wall coordinate; walls are
frictionless, so the tangential column of a wall contact is empty.

Mechanical stiffness (Eq. 16). With statuses frozen, ``dF = -K S c^T du``
per contact, with ``K S`` equal to ``[[kn, 0], [0, kt]]`` when sticking,
``[[kn, 0], [s mu kn, 0]]`` when sliding with sign ``s`` (the tangential
force follows the normal one, which makes k nonsymmetric) and
``[[kn, 0], [0, 0]]`` for a frictionless or wall contact. Hence
``k = -c dF/du = c K S c^T``.

Geometric stiffness (Eq. 23, Appendix B, sign fixed by definition as in
convention C4 of the README). The total stiffness is ``k_tot = -d(c F)/du`` and
``k_geo = k_tot - k = -(dc/du) F``. Only grain-pair columns of c depend on
the configuration, through ``X`` alone (rotations do not move c, walls have a
constant normal). With ``dn = t (t . dX) / X``, ``dt = -n (t . dX) / X``
(Eqs. B2-B3) and ``dlam = (n . dX) / R`` (the Appendix C term, Eq. C2):

    d f_i        = (F_n t - F_t n)(t . dX) / X = G dX,  G = (F_n t - F_t n) t^T / X
    d (tau/r)_i  = d (tau/r)_j = -F_t (n . dX) / R,

with ``dX = du_i - du_j`` and ``d f_j = -d f_i``. So per contact

    k_geo[i_xy, i_xy] = -G,   k_geo[i_xy, j_xy] = +G,  (and the negatives in the j_xy rows)
    k_geo[i_r, i_xy] = k_geo[j_r, i_xy] = +F_t n^T / R,
    k_geo[i_r, j_xy] = k_geo[j_r, j_xy] = -F_t n^T / R,

all other entries zero. ``v k_geo v = -(F_n / X) (t . V)^2 + (F_t / X)(n . V)(t . V) + ...``,
whose first term is the destabilising one of Eq. B6.

Both k and k_geo are assembled from per-contact 6 x 6 (2 x 2 for walls)
blocks as one COO array, so their sparsity patterns are identical and do not
depend on the statuses; ``k_tot`` is an AXPY on the same pattern.

Forces: k_geo uses the contact forces stored in the network (``fn``, ``ft``,
``wall_fn``), i.e. those of the snapshot's last force evaluation.
"""
from __future__ import annotations

import dataclasses
import time as _time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..params import ContactLaw
from ..reports import Record
from ..dem.contacts import SLIDING_NEG, SLIDING_POS, STICKING, ContactNetwork, find_rattlers, is_sliding

__all__ = ["DofMap", "dof_map", "configuration_matrix", "contact_stiffness_matrix", "assemble_coo",
           "Stiffness", "assemble", "hyperstaticity", "Hyperstaticity", "equilibrium_matrix", "row_ownership", "csr_to_petsc",
           "NoContactsError", "StiffnessCounts", "HYPERSTATIC_RTOL", "FORCE_RANK_LAPACK_MAX"]

#: Relative threshold (sigma < rtol * sigma_max) for the rank of the
#: equilibrium matrix in :func:`hyperstaticity`. Its entries are O(1)
#: (unit vectors and lever factors), so rounding errors are ~1e-15.
HYPERSTATIC_RTOL = 1e-10

#: Largest force matrix (DOFs or forces) whose numerical rank :func:`hyperstaticity`
#: takes from a dense SVD; above it H is the count of Eq. 11 alone.
FORCE_RANK_LAPACK_MAX = 6000

_N_WALLS = 4
_WALL_AXIS = np.array([0, 0, 1, 1])
# sign of the inward normal along the wall's axis: +1 LEFT/BOTTOM, -1 RIGHT/TOP
_WALL_SIGN = np.array([1.0, -1.0, 1.0, -1.0])


class NoContactsError(ValueError):
    """The network has no force-bearing contacts: there is no stiffness matrix."""


@dataclass(frozen=True)
class DofMap:
    """Correspondence between the reduced DOFs of k and the full state.

    ``grains``: original ids of the kept grains (increasing); reduced DOFs
    ``3 a + (0, 1, 2)`` belong to ``grains[a]``. ``rattler``: mask over all N
    grains. ``walls``: ids of the kept walls; reduced DOF ``3 len(grains) + b``
    is wall ``walls[b]``. ``full_index[d]``: index of reduced DOF ``d`` in the
    full ``3 N + 4`` vector. ``pairs`` and ``wall_contacts``: indices of the
    network's grain-pair and grain-wall contacts that enter the matrix (the
    column order of c is those pairs, then those wall contacts, two columns
    each).
    """

    n_total: int
    grains: np.ndarray
    rattler: np.ndarray
    walls: np.ndarray
    full_index: np.ndarray
    pairs: np.ndarray
    wall_contacts: np.ndarray

    @property
    def size(self) -> int:
        return int(self.full_index.shape[0])

    @property
    def n_grains(self) -> int:
        return int(self.grains.shape[0])

    @property
    def n_rattlers(self) -> int:
        return int(np.count_nonzero(self.rattler))

    @property
    def n_contacts(self) -> int:
        return int(self.pairs.shape[0] + self.wall_contacts.shape[0])

    @property
    def grain_slot(self) -> np.ndarray:
        """Original grain id -> position among the kept grains (-1 if removed)."""
        slot = np.full(self.n_total, -1, np.int64)
        slot[self.grains] = np.arange(self.n_grains)
        return slot

    @property
    def wall_slot(self) -> np.ndarray:
        """Wall id -> reduced DOF index (-1 if the wall is not a DOF)."""
        slot = np.full(_N_WALLS, -1, np.int64)
        slot[self.walls] = 3 * self.n_grains + np.arange(self.walls.shape[0])
        return slot

    def rotational(self) -> np.ndarray:
        """Reduced indices of the ``r theta`` DOFs."""
        return 3 * np.arange(self.n_grains) + 2

    def restrict(self, full: np.ndarray) -> np.ndarray:
        """A full ``3 N + 4`` vector (or matrix, along axis 0) -> reduced DOFs."""
        full = np.asarray(full)
        if full.shape[0] != 3 * self.n_total + _N_WALLS:
            raise ValueError(f"expected {3 * self.n_total + _N_WALLS} entries along axis 0, got {full.shape[0]}")
        return full[self.full_index]

    def expand(self, reduced: np.ndarray) -> np.ndarray:
        """Reduced DOFs -> full ``3 N + 4`` vector, zero on removed DOFs."""
        reduced = np.asarray(reduced)
        if reduced.shape[0] != self.size:
            raise ValueError(f"expected {self.size} entries along axis 0, got {reduced.shape[0]}")
        out = np.zeros((3 * self.n_total + _N_WALLS,) + reduced.shape[1:], reduced.dtype)
        out[self.full_index] = reduced
        return out


def dof_map(net: ContactNetwork, remove_rattlers: bool = True) -> DofMap:
    """Degrees of freedom of k for ``net``.

    With ``remove_rattlers`` the grains of :func:`granfail.dem.contacts.find_rattlers`
    are dropped with all their contacts, and so is any wall left without a
    contact. Without it every grain and all four walls are kept (the layout
    of :func:`granfail.dem.kernel.incremental_forces`).
    """
    n = net.n
    pi = np.asarray(net.i, np.int64)
    pj = np.asarray(net.j, np.int64)
    wg = np.asarray(net.wall_grain, np.int64)
    ww = np.asarray(net.wall_id, np.int64)
    if remove_rattlers:
        rattler = find_rattlers(n, pi, pj, wg)
    else:
        rattler = np.zeros(n, bool)
    grains = np.flatnonzero(~rattler)
    pairs = np.flatnonzero(~(rattler[pi] | rattler[pj])) if pi.size else np.zeros(0, np.int64)
    wall_contacts = np.flatnonzero(~rattler[wg]) if wg.size else np.zeros(0, np.int64)
    if remove_rattlers:
        walls = np.unique(ww[wall_contacts])
    else:
        walls = np.arange(_N_WALLS)
    full_index = np.concatenate([(3 * grains[:, None] + np.arange(3)).ravel(), 3 * n + walls]).astype(np.int64)
    return DofMap(n_total=n, grains=grains, rattler=rattler, walls=walls.astype(np.int64), full_index=full_index,
                  pairs=pairs.astype(np.int64), wall_contacts=wall_contacts.astype(np.int64))


# ---------------------------------------------------------------- geometry
@dataclass
class _Geometry:
    """Per kept contact: DOF indices and the geometric quantities of c."""

    gi: np.ndarray      # (Mg,) reduced grain slot of i
    gj: np.ndarray
    n: np.ndarray       # (Mg, 2)
    t: np.ndarray
    dist: np.ndarray    # X
    R: np.ndarray
    status: np.ndarray
    fn: np.ndarray
    ft: np.ndarray
    wg: np.ndarray      # (Mw,) reduced grain slot of the wall contact's grain
    wall: np.ndarray    # wall id
    wall_fn: np.ndarray


def _geometry(net: ContactNetwork, dofs: DofMap) -> _Geometry:
    if dofs.n_total != net.n:
        raise ValueError(f"the DOF map is for {dofs.n_total} grains, the network has {net.n}")
    slot = dofs.grain_slot
    a = dofs.pairs
    i = np.asarray(net.i, np.int64)[a]
    j = np.asarray(net.j, np.int64)[a]
    X = net.pos[i] - net.pos[j]
    dist = np.hypot(X[:, 0], X[:, 1])
    if np.any(dist <= 0):
        raise ValueError("two grains in contact have the same centre: the contact normal is undefined")
    n = X / dist[:, None]
    t = np.stack([-n[:, 1], n[:, 0]], axis=1)
    b = dofs.wall_contacts
    return _Geometry(gi=slot[i], gj=slot[j], n=n, t=t, dist=dist, R=net.radius[i] + net.radius[j],
                     status=np.asarray(net.status)[a], fn=np.asarray(net.fn, float)[a],
                     ft=np.asarray(net.ft, float)[a], wg=slot[np.asarray(net.wall_grain, np.int64)[b]],
                     wall=np.asarray(net.wall_id, np.int64)[b], wall_fn=np.asarray(net.wall_fn, float)[b])


def _pair_columns(g: _Geometry) -> np.ndarray:
    """c_n and c_t of every kept pair on its 6 DOFs (i_x, i_y, i_r, j_x, j_y, j_r): (Mg, 6, 2)."""
    m = g.gi.shape[0]
    lam = g.dist / g.R
    cols = np.zeros((m, 6, 2))
    cols[:, 0:2, 0] = g.n
    cols[:, 3:5, 0] = -g.n
    cols[:, 0:2, 1] = g.t
    cols[:, 3:5, 1] = -g.t
    cols[:, 2, 1] = -lam
    cols[:, 5, 1] = -lam
    return cols


def _pair_dofs(g: _Geometry) -> np.ndarray:
    return np.concatenate([3 * g.gi[:, None] + np.arange(3), 3 * g.gj[:, None] + np.arange(3)], axis=1)


def _wall_columns(g: _Geometry, dofs: DofMap) -> tuple[np.ndarray, np.ndarray]:
    """DOFs (grain axis component, wall coordinate) and normal column of each wall contact: (Mw, 2) each."""
    sign = _WALL_SIGN[g.wall]
    rows = np.stack([3 * g.wg + _WALL_AXIS[g.wall], dofs.wall_slot[g.wall]], axis=1)
    vals = np.stack([sign, -sign], axis=1)
    return rows, vals


def _slide_sign(status: np.ndarray) -> np.ndarray:
    return np.where(status == SLIDING_POS, 1.0, np.where(status == SLIDING_NEG, -1.0, 0.0))


def _ks_blocks(status: np.ndarray, law) -> np.ndarray:
    """K S per grain pair, (Mg, 2, 2): dF = -K S c^T du with frozen statuses."""
    ks = np.zeros((status.shape[0], 2, 2))
    ks[:, 0, 0] = law.kn
    stick = status == STICKING
    ks[stick, 1, 1] = law.kt
    ks[:, 1, 0] = _slide_sign(status) * law.mu * law.kn
    return ks


def configuration_matrix(net: ContactNetwork, dofs: DofMap) -> sp.csr_matrix:
    """c of Eq. 10 on the reduced DOFs: (dofs.size, 2 * dofs.n_contacts).

    Columns ``2 a, 2 a + 1`` are (normal, tangential) of the a-th kept
    contact, kept pairs first, then kept wall contacts (whose tangential
    column is empty: frictionless walls).
    """
    g = _geometry(net, dofs)
    mg, mw = g.gi.shape[0], g.wg.shape[0]
    cols = _pair_columns(g)
    pr = np.repeat(_pair_dofs(g)[:, :, None], 2, axis=2)
    pc = np.broadcast_to(2 * np.arange(mg)[:, None, None] + np.arange(2), (mg, 6, 2))
    wr, wv = _wall_columns(g, dofs)
    wc = np.repeat(2 * (mg + np.arange(mw))[:, None], 2, axis=1)
    rows = np.concatenate([pr.ravel(), wr.ravel()])
    colx = np.concatenate([pc.ravel(), wc.ravel()])
    vals = np.concatenate([cols.ravel(), wv.ravel()])
    return sp.csr_matrix((vals, (rows, colx)), shape=(dofs.size, 2 * (mg + mw)))


def contact_stiffness_matrix(net: ContactNetwork, law, dofs: DofMap) -> sp.csr_matrix:
    """K S of Eq. 16 as a block-diagonal (2M, 2M) matrix, column order of c."""
    g = _geometry(net, dofs)
    mw = g.wg.shape[0]
    wall = np.zeros((mw, 2, 2))
    wall[:, 0, 0] = law.kn
    blocks = np.concatenate([_ks_blocks(g.status, law), wall])
    m = blocks.shape[0]
    base = 2 * np.arange(m)[:, None, None]
    rows = np.broadcast_to(base + np.arange(2)[None, :, None], (m, 2, 2))
    cols = np.broadcast_to(base + np.arange(2)[None, None, :], (m, 2, 2))
    return sp.csr_matrix((blocks.ravel(), (rows.ravel(), cols.ravel())), shape=(2 * m, 2 * m))


def _blocks(net: ContactNetwork, law, dofs: DofMap, geometric: bool = True):
    """COO triplets (rows, cols, k values, k_geo values) of the contact blocks."""
    g = _geometry(net, dofs)
    mg = g.gi.shape[0]
    cols = _pair_columns(g)                                    # (Mg, 6, 2)
    ks = _ks_blocks(g.status, law)                            # (Mg, 2, 2)
    kb = (cols @ ks) @ cols.transpose(0, 2, 1)               # c K S c^T per contact
    pd = _pair_dofs(g)
    prow = np.repeat(pd[:, :, None], 6, axis=2)
    pcol = np.repeat(pd[:, None, :], 6, axis=1)
    wr, wv = _wall_columns(g, dofs)
    wk = law.kn * wv[:, :, None] * wv[:, None, :]
    wrow = np.repeat(wr[:, :, None], 2, axis=2)
    wcol = np.repeat(wr[:, None, :], 2, axis=1)
    rows = np.concatenate([prow.ravel(), wrow.ravel()])
    colx = np.concatenate([pcol.ravel(), wcol.ravel()])
    kval = np.concatenate([kb.ravel(), wk.ravel()])
    gval = None
    if geometric:
        gb = np.zeros((mg, 6, 6))
        G = (g.fn[:, None] * g.t - g.ft[:, None] * g.n)[:, :, None] * g.t[:, None, :] / g.dist[:, None, None]
        gb[:, 0:2, 0:2] = -G
        gb[:, 0:2, 3:5] = G
        gb[:, 3:5, 0:2] = G
        gb[:, 3:5, 3:5] = -G
        rot = (g.ft / g.R)[:, None] * g.n                     # F_t n^T / R
        for r in (2, 5):
            gb[:, r, 0:2] = rot
            gb[:, r, 3:5] = -rot
        gval = np.concatenate([gb.ravel(), np.zeros(wk.size)])
    return rows, colx, kval, gval


def assemble_coo(net: ContactNetwork, law, dofs: DofMap | None = None,
                 geometric: bool = True) -> tuple[sp.csr_matrix, sp.csr_matrix | None]:
    """(k, k_geo) as scipy CSR matrices on the reduced DOFs (serial users).

    Both have the same sparsity pattern (explicit zeros kept), sorted
    indices and summed duplicates. ``k_geo`` is None if not ``geometric``.
    """
    if dofs is None:
        dofs = dof_map(net)
    rows, cols, kval, gval = _blocks(net, law, dofs, geometric)
    shape = (dofs.size, dofs.size)
    # one pattern for both: assemble k, then reuse its structure for k_geo
    k = sp.csr_matrix((kval, (rows, cols)), shape=shape)
    k.sum_duplicates()
    k.sort_indices()
    kg = None
    if geometric:
        # the same (rows, cols) give the same CSR structure
        kg = sp.csr_matrix((gval, (rows, cols)), shape=shape)
        kg.sum_duplicates()
        kg.sort_indices()
        if not (np.array_equal(k.indptr, kg.indptr) and np.array_equal(k.indices, kg.indices)):
            raise RuntimeError("k and k_geo came out with different sparsity patterns")
    return k, kg


# ---------------------------------------------------------------- PETSc
def _petsc():
    from ..linalg import runtime as _petsc  # the one place that finds and starts PETSc
    return _petsc.PETSc


def row_ownership(n: int, size: int, rank: int) -> tuple[int, int]:
    """PETSc's default split of n rows over size ranks: (start, end) of rank."""
    base, extra = divmod(n, size)
    start = rank * base + min(rank, extra)
    return start, start + base + (1 if rank < extra else 0)


def csr_to_petsc(a: sp.csr_matrix, comm=None):
    """A replicated scipy CSR -> PETSc AIJ Mat on ``comm``, each rank setting its own row block."""
    PETSc = _petsc()
    comm = PETSc.COMM_SELF if comm is None else comm
    comm = comm.tompi4py() if hasattr(comm, "tompi4py") else comm
    size, rank = comm.Get_size(), comm.Get_rank()
    nr, nc = a.shape
    r0, r1 = row_ownership(nr, size, rank)
    c0, c1 = row_ownership(nc, size, rank)
    ip = a.indptr[r0:r1 + 1]
    local = (np.ascontiguousarray(ip - ip[0], dtype=PETSc.IntType),
             np.ascontiguousarray(a.indices[ip[0]:ip[-1]], dtype=PETSc.IntType),
             np.ascontiguousarray(a.data[ip[0]:ip[-1]], dtype=PETSc.ScalarType))
    m = PETSc.Mat().createAIJ(size=((r1 - r0, nr), (c1 - c0, nc)), csr=local, comm=comm)
    m.assemble()
    return m


@dataclass
class Stiffness:
    """k and k_geo as PETSc AIJ Mats (same pattern), with their DOF map.

    ``k_csr``/``k_geo_csr`` are the replicated scipy matrices the Mats were
    made from (every rank holds the network anyway).
    """

    k: object
    k_geo: object | None
    dofs: DofMap
    k_csr: sp.csr_matrix
    k_geo_csr: sp.csr_matrix | None
    assembly_time: float = 0.0
    _k_tot: object | None = field(default=None, repr=False)

    @property
    def n_dofs(self) -> int:
        return self.dofs.size

    @property
    def nnz(self) -> int:
        return int(self.k_csr.nnz)

    @property
    def n_rattlers(self) -> int:
        return self.dofs.n_rattlers

    @property
    def k_tot(self):
        """k + k_geo, a new Mat (AXPY on the shared pattern), made once."""
        if self.k_geo is None:
            raise ValueError("assembled without the geometric stiffness (geometric=False)")
        if self._k_tot is None:
            PETSc = _petsc()
            m = self.k.duplicate(copy=True)
            m.axpy(1.0, self.k_geo, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
            self._k_tot = m
        return self._k_tot

    def k_tot_csr(self) -> sp.csr_matrix:
        return self.k_csr + self.k_geo_csr

    def counts(self) -> "StiffnessCounts":
        return StiffnessCounts(dofs=self.n_dofs, nnz=self.nnz, rattlers=self.n_rattlers,
                               grains=self.dofs.n_grains, walls=int(self.dofs.walls.shape[0]),
                               contacts=self.dofs.n_contacts)

    def destroy(self) -> None:
        for m in (self.k, self.k_geo, self._k_tot):
            if m is not None:
                m.destroy()
        self._k_tot = None


@dataclass(frozen=True)
class StiffnessCounts(Record):
    """The sizes of an assembled k: its DOFs and nonzeros, the rattlers left
    out, the grains, walls and contacts it is built on."""

    dofs: int
    nnz: int
    rattlers: int
    grains: int
    walls: int
    contacts: int


def assemble(net: ContactNetwork, law, comm=None, geometric: bool = True,
             remove_rattlers: bool = True, dofs: DofMap | None = None) -> Stiffness:
    """k (Eq. 16) and k_geo (Eq. 23) of ``net`` as PETSc Mats on ``comm``.

    The network is replicated: every rank builds the same CSR (vectorised)
    and passes its own row block to PETSc. Raises :class:`NoContactsError`
    when nothing bears load.
    """
    t0 = _time.perf_counter()
    if dofs is None:
        dofs = dof_map(net, remove_rattlers=remove_rattlers)
    if dofs.n_contacts == 0 or dofs.n_grains == 0:
        raise NoContactsError("the snapshot has no force-bearing contacts (all grains are rattlers): "
                              "there is no stiffness matrix to analyse")
    k, kg = assemble_coo(net, law, dofs, geometric)
    mk = csr_to_petsc(k, comm)
    mg = csr_to_petsc(kg, comm) if geometric else None
    return Stiffness(k=mk, k_geo=mg, dofs=dofs, k_csr=k, k_geo_csr=kg, assembly_time=_time.perf_counter() - t0)


# ---------------------------------------------------------------- Eqs. 12-14
def equilibrium_matrix(net: ContactNetwork, dofs: DofMap, mu: float) -> np.ndarray:
    """c B, dense: c restricted to the E_c independent contact forces (Eqs. 11, 13).

    Columns: per kept pair its normal force, which for a sliding contact of
    sign s carries the slaved tangential force (column c_n + s mu c_t);
    then one tangential column per sticking pair; then the normal column of
    each kept wall contact.
    """
    c = configuration_matrix(net, dofs).toarray()
    g = _geometry(net, dofs)
    mg, mw = g.gi.shape[0], g.wg.shape[0]
    cn = c[:, 0:2 * mg:2]
    ct = c[:, 1:2 * mg:2]
    stick = g.status == STICKING
    s = _slide_sign(g.status)
    parts = [cn + ct * (s * mu)[None, :],          # every pair: its normal force (with slaved F_t if sliding)
             ct[:, stick],                          # sticking: an independent tangential force
             c[:, 2 * mg::2]]                       # wall contacts: normal only
    return np.concatenate(parts, axis=1) if mg + mw else np.zeros((dofs.size, 0))


@dataclass(frozen=True)
class Hyperstaticity(Record):
    """Degree of hyperstaticity of a contact network (Eqs. 12-14) and its numerical check (Eq. 11).

    ``M`` kept contacts, ``M_s`` sliding ones, ``E_c = 2 M - M_s``,
    ``E_p = 3 (N~ + N_walls)``, ``S = 2 + 2 N_walls``, ``H = E_c - E_p + S``;
    ``H_numeric`` (the nullity of ``c B``), its ``rank`` and
    ``extra_mechanisms = H_numeric - H`` are None when the dense part was
    skipped. ``to_dict()`` is its JSON view.
    """

    M: int
    M_s: int
    E_c: int
    E_p: int
    S: int
    H: int
    H_numeric: int | None = None
    rank: int | None = None
    extra_mechanisms: int | None = None


def hyperstaticity(net: ContactNetwork, dofs: DofMap | None = None, law=None,
                   rtol: float = HYPERSTATIC_RTOL, lapack_max: int = FORCE_RANK_LAPACK_MAX) -> Hyperstaticity:
    """Degree of hyperstaticity by counting (Eqs. 12-14) and numerically.

    Counts: ``M`` kept contacts (walls included), ``M_s`` sliding ones
    (FRICTIONLESS grain contacts and all wall contacts count as sliding),
    ``E_c = 2 M - M_s``, ``E_p = 3 (N~ + N_walls)``, ``S = 2 + 2 N_walls``
    (no net force on the set of walls, no tangential force or torque on
    any wall), ``H = E_c - E_p + S``.

    ``H_numeric`` is the dimension of the solution space of Eq. 11, i.e. of
    the null space of the equilibrium matrix ``c B`` (``B`` maps the E_c
    independent contact forces to F: ``(1, s mu)`` for a sliding contact),
    from a dense SVD with rank threshold ``rtol * sigma_max``. The two
    differ by the mechanisms beyond the two translations (convention C5, docs/method/conventions.md):
    ``extra_mechanisms = H_numeric - H``. ``law`` supplies mu (default: the
    paper's 0.25); above ``lapack_max`` DOFs or forces the numerical part is
    skipped and reported as None. Returns a :class:`Hyperstaticity`.
    """
    if dofs is None:
        dofs = dof_map(net)
    g = _geometry(net, dofs)
    mg, mw = g.gi.shape[0], g.wg.shape[0]
    m_total = mg + mw
    m_s = int(np.count_nonzero(is_sliding(g.status))) + mw
    e_c = 2 * m_total - m_s
    n_walls = int(dofs.walls.shape[0])
    e_p = 3 * (dofs.n_grains + n_walls)
    s_triv = 2 + 2 * n_walls
    h = e_c - e_p + s_triv
    counted = Hyperstaticity(M=m_total, M_s=m_s, E_c=e_c, E_p=e_p, S=s_triv, H=h)
    if max(dofs.size, e_c) > lapack_max:
        return counted
    mu = (ContactLaw() if law is None else law).mu
    a = equilibrium_matrix(net, dofs, mu)
    if a.shape[1] == 0:
        rank = 0
    else:
        sv = np.linalg.svd(a, compute_uv=False)
        rank = int(np.count_nonzero(sv > rtol * sv[0])) if sv.size and sv[0] > 0 else 0
    return dataclasses.replace(counted, rank=rank, H_numeric=e_c - rank, extra_mechanisms=e_c - rank - h)
