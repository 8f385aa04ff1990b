"""The frozen-status dynamics of one state: its growing modes, for the large-packing classes.

With every contact's status frozen, the linearised motion about a state obeys

    M x'' + C x' + k_tot x = 0,

``k_tot = k + k_geo`` (Eqs. 16, 23), M the DOF masses (``m, m, I / r^2`` per
grain, the wall masses), C the dashpots of the contact law (``c G S c^T``,
G the dashpot coefficients in place of the springs; ``beta k`` for the
paper's law). A mode grows when one of its exponents s has ``Re s > 0``. Two
kinds do (docs/method/large-n.md, (b)):

* **divergence**: a real negative eigenvalue of ``M^-1 k_tot``, a direction
  in which the total stiffness pushes the grains away (the dynamic form of
  Eq. 24's test, along any direction rather than along v_th alone);
* **flutter**: a complex pair ``a +- i b`` of ``M^-1 k_tot``, whose growth
  ``|Im sqrt(lambda)|`` beats its modal damping (Chattoraj, Gendelman, Pica
  Ciamarra and Procaccia, Phys. Rev. Lett. 123, 098003, 2019).

:func:`dynamic_probe` finds both with :func:`granfail.mechanics.stability.flutter_spectrum`
(dense LAPACK up to ``FLUTTER_LAPACK_MAX_DOFS`` DOFs: every eigenvalue; above,
the ``n_values`` nearest 0 by shift-invert, where a growth can beat the
damping: the ratio of growth to damping falls with the frequency). The
motions with exponent 0 are taken out first: the trivial ones (rigid
translations, free spins) and the gear modes (the bipartite clusters of
sticking contacts, whose grains counter-rotate; null for k and k_geo alike,
Fig. 5). The growing modes are kept as real orthonormal bases in full
coordinates, so that the DEM velocity after the trigger can be compared with
them (:func:`mode_overlap`), as the nontrivial null modes are (Fig. 13).
"""
from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..dem.contacts import contact_network, is_sliding
from ..dem.scene import State
from ..mechanics import stability as st
from ..mechanics.modes import full_velocity, trivial_motions
from ..mechanics.stiffness import assemble_coo, dof_map
from ..params import SceneParams
from ..spectrum import NULL_RTOL

__all__ = ["DynamicProbe", "dynamic_probe", "gear_modes", "mode_overlap", "DYNAMIC_VALUES"]

#: eigenvalues of M^-1 k_tot the sparse path computes (those nearest 0)
DYNAMIC_VALUES = 30


@dataclass
class DynamicProbe:
    """The growing modes of one state's frozen-status dynamics (module docstring).

    ``n_divergent``: real negative eigenvalues of ``M^-1 k_tot`` (each grows,
    damped or not); ``divergence_rate`` the largest damped exponent among them
    (NaN without one). ``n_flutter``: complex pairs whose damped growth is
    positive; ``flutter_rate`` the largest damped growth of any complex pair
    (negative when the damping wins; NaN without a pair);
    ``growth_over_damping`` the largest undamped growth over damping rate of a
    complex pair (0 without one). ``complete``: every eigenvalue was computed
    (dense path); else the ``n_values`` nearest 0. ``divergent_full`` and
    ``flutter_full``: orthonormal real bases (full ``3 N + 4`` coordinates) of
    the divergent modes and of the real and imaginary parts of the flutter
    modes; ``dof_index`` the DOFs of k they live on. ``wall_time`` (seconds)
    is not in :meth:`to_dict`, whose output is the same on any machine.
    """

    time: float
    ok: bool = True
    why: str = ""
    n_dofs: int = 0
    n_removed: int = 0
    n_values: int = 0
    complete: bool = False
    n_complex_pairs: int = 0
    n_divergent: int = 0
    divergence_rate: float = math.nan
    n_flutter: int = 0
    flutter_rate: float = math.nan
    growth_over_damping: float = 0.0
    wall_time: float = 0.0
    divergent_full: np.ndarray | None = field(default=None, repr=False)
    flutter_full: np.ndarray | None = field(default=None, repr=False)
    dof_index: np.ndarray | None = field(default=None, repr=False)

    SCALARS = ("time", "n_dofs", "n_removed", "n_values", "complete", "n_complex_pairs", "n_divergent",
               "divergence_rate", "n_flutter", "flutter_rate", "growth_over_damping")

    def to_dict(self) -> dict:
        out = {"ok": self.ok, "why": self.why}
        for k in self.SCALARS:
            v = getattr(self, k)
            out[k] = None if isinstance(v, float) and not math.isfinite(v) else v
        return out


def gear_modes(net, dofs) -> np.ndarray:
    """Orthonormal basis (dofs.size, g) of the gear modes: one per bipartite cluster of two or
    more kept grains joined by sticking grain contacts, the grains of one side turning by +1 and
    those of the other by -1 (``r theta`` DOFs). A sticking contact's tangential stretch from the
    rotations is ``-lam (r_i theta_i + r_j theta_j)`` (the rotational entries of ``c_t`` have one
    sign for both grains), which such a motion leaves zero; sliding and wall contacts do not resist
    it, and k_geo has no ``r theta`` columns, so it is null for k_tot as for k."""
    ng = dofs.n_grains
    slot = dofs.grain_slot
    status = np.asarray(net.status)[dofs.pairs]
    stick = ~is_sliding(status)
    pi = slot[np.asarray(net.i, np.int64)[dofs.pairs]][stick]
    pj = slot[np.asarray(net.j, np.int64)[dofs.pairs]][stick]
    if ng == 0 or pi.size == 0:
        return np.zeros((dofs.size, 0))
    # the bipartite double cover: grain v as v and v + ng, each sticking contact joining i to j + ng
    # and j to i + ng; a cluster is bipartite exactly when v and v + ng fall in different components
    # of the cover, and which of the two is labelled lower is then a two-colouring
    rows = np.concatenate([pi, pj, pi + ng, pj + ng])
    cols = np.concatenate([pj + ng, pi + ng, pj, pi])
    cover = sp.coo_matrix((np.ones(rows.size), (rows, cols)), shape=(2 * ng, 2 * ng)).tocsr()
    _, cl = connected_components(cover, directed=False)
    adj = sp.coo_matrix((np.ones(pi.size), (pi, pj)), shape=(ng, ng)).tocsr()
    n_comp, label = connected_components(adj, directed=False)
    bipartite = np.ones(n_comp, bool)
    bipartite[label[cl[:ng] == cl[ng:]]] = False
    colour = cl[:ng] < cl[ng:]
    size = np.bincount(label, minlength=n_comp)
    clusters = np.flatnonzero(bipartite & (size >= 2))
    out = np.zeros((dofs.size, clusters.size))
    g = np.flatnonzero(bipartite[label] & (size[label] >= 2))
    out[3 * g + 2, np.searchsorted(clusters, label[g])] = np.where(colour[g], 1.0, -1.0) / np.sqrt(size[label[g]])
    return out


def _damping(k, net, law, dofs):
    """C of the contact law on the DOFs of k: ``beta k`` when the dashpots are proportional to the
    springs, else ``c G S c^T`` assembled like k with the dashpot coefficients in place of the
    springs (None without dashpots). ValueError for one dashpot zero and the other not (not
    proportional, and not a contact law assemble_coo takes)."""
    if law.gamma_n == 0 and law.gamma_t == 0:
        return None
    try:
        return st.stiffness_proportional_damping(k, law.kn, law.kt, law.gamma_n, law.gamma_t)[0]
    except ValueError:
        if law.gamma_n == 0 or law.gamma_t == 0:
            raise ValueError(f"gamma_n = {law.gamma_n:g}, gamma_t = {law.gamma_t:g}: a damping matrix needs "
                             "both dashpots, or dashpots proportional to the springs") from None
        return assemble_coo(net, replace(law, kn=law.gamma_n, kt=law.gamma_t), dofs, geometric=False)[0]


def _real_basis(vectors: np.ndarray, n: int) -> np.ndarray:
    """Orthonormal real basis of the span of the real and imaginary parts of complex columns."""
    if vectors.shape[1] == 0:
        return np.zeros((n, 0))
    return st.constraint_basis([vectors.real, vectors.imag], n)


def dynamic_probe(state: State, params: SceneParams, t_start: float, n_values: int = DYNAMIC_VALUES,
                  lapack_max_dofs: int = st.FLUTTER_LAPACK_MAX_DOFS) -> DynamicProbe:
    """The growing modes of ``state`` (module docstring); never modifies it. Serial (scipy)."""
    t0 = _time.perf_counter()
    dp = DynamicProbe(time=float(state.time - t_start))
    net = contact_network(state)
    dofs = dof_map(net)
    dp.n_dofs = int(dofs.size)
    if dofs.n_contacts == 0 or dofs.n_grains == 0:
        dp.ok, dp.why = False, "no force-bearing contact"
        return dp
    law = params.contact
    k, kg = assemble_coo(net, law, dofs)
    kt = (k + kg).tocsr()
    m = st.dof_masses(state.mass, state.inertia, state.radius, state.wall_mass, dofs.full_index)
    T = trivial_motions(net, dofs)
    gears, _ = st.annihilated_subspace(kt, gear_modes(net, dofs))
    Z = np.column_stack([T, gears])
    try:
        fl = st.flutter_spectrum(kt, m, damping=_damping(k, net, law, dofs), remove=Z, n_values=n_values,
                                 lapack_max_dofs=lapack_max_dofs, exact=False, vectors=True)
    except (st.StabilityError, ValueError, RuntimeError) as e:
        # ARPACK without convergence, a singular bordered matrix (a null motion not taken out)
        dp.ok, dp.why = False, f"the eigenvalues of M^-1 k_tot could not be computed: {e}"
        dp.wall_time = _time.perf_counter() - t0
        return dp
    s = fl.summary()
    cx = fl.is_complex
    # a real eigenvalue counts as negative beyond the null threshold of the spectra (NULL_RTOL of
    # the largest): a motion with exponent 0 left in by rounding is not a divergence
    div = ~cx & (fl.lam.real < -NULL_RTOL * fl.lam_scale) & (fl.growth_damped > 0)
    flut = cx & (fl.growth_damped > 0)
    dp.n_removed, dp.n_values, dp.complete = int(fl.n_removed), int(fl.lam.size), bool(fl.complete)
    dp.n_complex_pairs = int(fl.n_complex_pairs)
    dp.n_divergent = int(np.count_nonzero(div))
    dp.divergence_rate = float(fl.growth_damped[div].max()) if div.any() else math.nan
    dp.n_flutter = int(np.count_nonzero(flut & (fl.lam.imag > 0)))
    dp.flutter_rate = float(s["max_growth_damped_complex"])
    dp.growth_over_damping = float(s["max_growth_over_damping_complex"])
    n = dofs.size
    dp.divergent_full = dofs.expand(_real_basis(fl.vectors[:, div], n))
    dp.flutter_full = dofs.expand(_real_basis(fl.vectors[:, flut], n))
    dp.dof_index = dofs.full_index.copy()
    dp.wall_time = _time.perf_counter() - t0
    return dp


def mode_overlap(basis: np.ndarray | None, dof_index: np.ndarray | None, state: State) -> float:
    """``|P v| / |v|``: the fraction of ``state``'s DEM velocity, on the DOFs ``dof_index``, that
    lies in the span of ``basis`` (orthonormal, full coordinates). NaN without a basis or at rest."""
    if basis is None or basis.shape[1] == 0:
        return math.nan
    v = np.zeros(basis.shape[0])
    v[dof_index] = full_velocity(state)[dof_index]
    nv = float(np.linalg.norm(v))
    if nv == 0:
        return math.nan
    return float(np.linalg.norm(basis.T @ v)) / nv
