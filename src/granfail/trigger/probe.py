"""Everything the trigger analysis measures on one state: a :class:`Probe`.

A probe assembles k and k_geo (Eqs. 16, 23) on the state's force network
(rattlers removed, walls included), computes v_th (Eq. 19) and the
stability measures of Secs. III E and IV (vkv/vv, v k_tot v/vv,
v_th k v_th / v_th v_th, k_micro, k_macro, Delta), the hyperstaticity
(Eqs. 12-14), and the four terms of Eq. 28 for the energy budget. With
``spectrum=True`` it also finds the null space of k and splits it into
trivial, rotational and nontrivial modes (Sec. V B); the nontrivial basis
is kept, expanded to the full ``3 N + 4`` coordinates, so that velocities
of later states can be compared with it (Fig. 13). Beside the spectrum, the
pebble game (:mod:`granfail.mechanics.pebble`) counts the degrees of freedom
of the generic framework on the same network; the null dimension beyond
that count is the number of friction-induced null modes, which come from
the Coulomb coupling and the force magnitudes rather than from the topology.

Velocities are the DEM's own (``v_x, v_y, r omega`` per grain, then the
wall velocities), restricted to the DOFs of k.

Small systems (at most ``lapack_max_dofs`` DOFs) use LAPACK: the SVD of a
200 x 200 matrix costs less than assembling it in PETSc. Larger ones use
PETSc/SLEPc (:func:`granfail.spectrum.smallest_singular_triplets` or
:func:`~granfail.spectrum.null_spaces`, options under ``-granfail_trigger_svd_``),
with v_th from the same factorisation; only when that has none, or its
residual fails, the bordered pseudoinverse of
:func:`granfail.mechanics.modes.pinv_velocities` (options under ``-granfail_pinv_``).

Eq. 28 with the project's signs (convention: ``k_tot = k + k_geo`` is
``-d(cF)/du``, so ``c_dot F = -k_geo v``)::

    d2 E_kin/dt2 = (m v_dot) m^-1 (m v_dot) + v . f_ext_dot - v k v - v k_geo v
                   [imbalance]               [load]          [vkv]   [geometric]

``m v_dot`` is the total force of the state's last force evaluation (the
kernel's, dashpots included: it is the force imbalance that accelerates the
grains); the equation itself neglects damping, as the paper does.
"""
from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field

import numpy as np

from ..dem.contacts import OPEN, contact_network, is_sliding
from ..mechanics.modes import classify_null_modes, full_velocity, load_rate_vector, stability_measures, velocity_vector
from .dynamics import mode_overlap
from ..params import SceneParams
from ..dem.protocols import LoadingProtocol
from ..dem.scene import State
from ..mechanics.pebble import PebbleTracker, count_network
from ..mechanics.stability import compliance
from ..mechanics.stiffness import NoContactsError, Stiffness, assemble, assemble_coo, dof_map, hyperstaticity

__all__ = ["Probe", "probe_state", "quasistatic_ratio", "uses_solvers", "PROBE_LAPACK_MAX_DOFS", "load_rate_at", "overlap_with",
           "full_velocity"]

#: DOFs up to which a probe uses LAPACK instead of PETSc/SLEPc: a dense probe
#: costs several O(n^3) SVDs (k, its pseudoinverse, the equilibrium matrix),
#: and near this size (N of about 64) both paths cost the same
PROBE_LAPACK_MAX_DOFS = 200


@dataclass
class Probe:
    """The measures of one state (times are loading times).

    ``ok`` is False when the state has nothing to analyse (no force-bearing
    contact, or a loaded wall without contact); ``why`` says which, and the
    measures are NaN. ``null_nontrivial``/``null_total``/``null_loops``, ``pebble_dof`` and
    ``friction_null_modes`` are None unless the probe computed the spectrum; ``nontrivial_full`` is then the
    orthonormal nontrivial null basis in full coordinates.
    """

    time: float
    step: int
    ok: bool = True
    why: str = ""
    n_dofs: int = 0
    n_rattlers: int = 0
    n_contacts: int = 0
    n_sliding: int = 0
    sliding_fraction: float = math.nan
    H: float = math.nan
    H_numeric: float = math.nan
    ekin: float = math.nan            # all grains (Eq. 25), as the series
    ekin_dofs: float = math.nan       # v m v / 2 on the DOFs of k (rattlers out, walls in)
    vv: float = math.nan
    vkv_over_vv: float = math.nan
    vktotv_over_vv: float = math.nan
    vthkvth_over_vthvth: float = math.nan
    vthktotvth_over_vthvth: float = math.nan
    k_micro: float = math.nan
    k_macro: float = math.nan
    delta: float = math.nan
    nf_dot_nv: float = math.nan
    v_along_vth: float = math.nan     # (v . v_th) / (v_th . v_th): 1 when the grains move quasi-statically
    cos_v_vth: float = math.nan       # v . v_th / (|v| |v_th|)
    compliance: float = math.nan      # |v_th| / |f_ext_dot|: diverges at a limit point of the quasi-static branch
    imbalance: float = math.nan       # Eq. 28, first term
    load: float = math.nan            # v . f_ext_dot
    vkv: float = math.nan             # enters Eq. 28 as -vkv
    geometric: float = math.nan       # v c_dot F = -v k_geo v
    null_total: int | None = None
    null_nontrivial: int | None = None
    null_loops: int | None = None     # rotation-only mechanisms (Fig. 5's loops), the "rotational" class
    pebble_dof: int | None = None     # DOFs of the generic framework (pebble game), with the spectrum
    friction_null_modes: int | None = None   # null_total - pebble_dof: null modes the topology does not give
    sigma_min: float = math.nan
    nontrivial_full: np.ndarray | None = field(default=None, repr=False)
    vth_full: np.ndarray | None = field(default=None, repr=False)  # v_th (Eq. 19), full layout, with the spectrum
    dof_index: np.ndarray | None = field(default=None, repr=False)
    # wall seconds of this probe's parts: "structure" (network, DOF map, hyperstaticity, velocities),
    # "spectrum" (assembly and the SVD or null spaces; with LAPACK also v_th), "pinv" (v_th),
    # "measures" (Eqs. 19-28), "pebble" (the mechanism count)
    cost: dict = field(default_factory=dict, repr=False)

    @property
    def eq28(self) -> float:
        """The right-hand side of Eq. 28."""
        return self.imbalance + self.load - self.vkv + self.geometric

    SCALARS = ("time", "step", "n_dofs", "n_rattlers", "n_contacts", "n_sliding", "sliding_fraction", "H",
               "H_numeric", "ekin", "ekin_dofs", "vkv_over_vv", "vktotv_over_vv", "vthkvth_over_vthvth",
               "vthktotvth_over_vthvth", "k_micro", "k_macro", "delta", "nf_dot_nv", "v_along_vth", "cos_v_vth",
               "compliance", "imbalance", "load", "vkv", "geometric", "null_total", "null_nontrivial", "null_loops", "pebble_dof",
               "friction_null_modes", "sigma_min")


def load_rate_at(params: SceneParams, protocol: LoadingProtocol, t_loading: float) -> float:
    """d f / dt of the vertical walls at loading time ``t_loading`` (Eq. 6 with its parabolic start)."""
    eps = protocol.loading_rate(params)
    ts = protocol.smooth_time
    if t_loading <= 0:
        return 0.0
    return eps * min(1.0, t_loading / ts) if ts > 0 else eps


def _force_imbalance(state: State, dofs) -> tuple[float, np.ndarray]:
    """(m v_dot) m^-1 (m v_dot) on the DOFs of k, from the last force
    evaluation, and the masses of those DOFs (m, m, I / r^2 per grain)."""
    n = state.n
    f = np.empty(3 * n + 4)
    m = np.empty(3 * n + 4)
    g, gm = f[:3 * n].reshape(n, 3), m[:3 * n].reshape(n, 3)
    g[:, :2] = state.force
    g[:, 2] = state.torque / state.radius          # the DOF is r theta: force conjugate tau / r
    gm[:, 0] = gm[:, 1] = state.mass
    gm[:, 2] = state.inertia / (state.radius * state.radius)
    f[3 * n:] = state.wall_force
    m[3 * n:] = state.wall_mass
    fr, mr = dofs.restrict(f), dofs.restrict(m)
    return float(np.sum(fr * fr / mr)), mr


def quasistatic_ratio(v: np.ndarray, v_th: np.ndarray) -> tuple[float, float]:
    """How the DEM velocity ``v`` compares with the quasi-static one, v_th = k^+ f_ext_dot
    (Eq. 19), on the same DOFs: ``(v . v_th / v_th . v_th, cos(v, v_th))``.

    The first is the speed of the motion along v_th in units of v_th: 1 when the grains follow
    the loading quasi-statically, above 1 when they move along the quasi-static direction faster
    than the loading drives them (a yield that no single contact network's k predicts), near 0
    when the motion is elsewhere. Both are NaN when v_th or v vanishes. Both are dimensionless:
    a faster loading scales v_th and, in a quasi-static state, v alike, so packings of any size
    and rate compare on one scale.
    """
    tt = float(v_th @ v_th)
    vv = float(v @ v)
    if not (tt > 0 and vv > 0 and math.isfinite(tt) and math.isfinite(vv)):
        return math.nan, math.nan
    dot = float(v @ v_th)
    return dot / tt, dot / math.sqrt(tt * vv)


def _or_nan(x) -> float:
    """A measure that was not computed (None) as NaN."""
    return math.nan if x is None else float(x)


def _dense_spectrum(k_csr, net, dofs, null_rtol, fdot):
    """LAPACK path: the null modes and v_th = k^+ fdot from one SVD."""
    from ..spectrum import dense_spectrum_and_pinv
    res, vth = dense_spectrum_and_pinv(k_csr, fdot, nsv=1, null_rtol=null_rtol)
    modes = classify_null_modes(res.right[:, :res.null_dim], net, dofs)
    return res, modes, vth


def _unanalysable(dofs) -> str:
    """Why a state has nothing to analyse ("" when it has)."""
    if dofs.n_contacts == 0 or dofs.n_grains == 0:
        return "no force-bearing contact"
    if not (dofs.wall_slot[[2, 3]] >= 0).all():
        return "a loaded wall (bottom or top) has no contact"
    return ""


def uses_solvers(state: State, lapack_max_dofs: int = PROBE_LAPACK_MAX_DOFS) -> bool:
    """Whether :func:`probe_state` of ``state`` takes the PETSc/SLEPc path
    (the only one with collective calls on its ``comm``) rather than LAPACK
    or an early return."""
    dofs = dof_map(contact_network(state))
    return not _unanalysable(dofs) and dofs.size > lapack_max_dofs


def probe_state(state: State, params: SceneParams, protocol: LoadingProtocol, t_start: float,
                spectrum: bool = False, lapack_max_dofs: int = PROBE_LAPACK_MAX_DOFS, comm=None,
                before_solves=None, pebbles: PebbleTracker | None = None, mechanisms: bool = True) -> Probe:
    """Measure ``state`` (see the module docstring); never modifies it.
    ``comm``: the communicator of the PETSc path's matrices and solves
    (None: this process alone); every rank of it calls with the same state.
    ``before_solves``, if given, is called just before the first collective
    call (the ranks agree there that none failed in the local work before).
    ``pebbles``: the tracker that counts the mechanisms of the probes of one
    packing, each from the last (the count is that of a fresh game; None:
    a fresh game, which near failure at large N costs more than the spectrum).
    ``mechanisms`` False leaves out that count (``pebble_dof`` and
    ``friction_null_modes`` stay None) from a probe with the spectrum whose
    question is the null modes or the stability alone."""
    from ..spectrum import NULL_RTOL
    t = float(state.time - t_start)
    clock = _time.perf_counter()
    pr = Probe(time=t, step=int(state.step), ekin=state.kinetic_energy())
    net = contact_network(state)
    dofs = dof_map(net)
    closed = state.contact_status != OPEN
    pr.n_contacts = int(np.count_nonzero(closed))
    pr.n_sliding = int(np.count_nonzero(is_sliding(state.contact_status[closed])))
    pr.sliding_fraction = pr.n_sliding / pr.n_contacts if pr.n_contacts else math.nan
    pr.n_rattlers = dofs.n_rattlers
    pr.n_dofs = dofs.size
    why = _unanalysable(dofs)
    if why:
        pr.ok, pr.why = False, why
        return pr
    law = params.contact
    # the measures and v_th use the full rate (they scale with it); the load
    # term of Eq. 28 the rate at this time
    eps = protocol.loading_rate(params)
    fdot = load_rate_vector(dofs, eps)
    dense = dofs.size <= lapack_max_dofs
    h = hyperstaticity(net, dofs, law, lapack_max=lapack_max_dofs if dense else 0)
    pr.H = float(h.H)
    pr.H_numeric = _or_nan(h.H_numeric)
    v = velocity_vector(state, dofs)
    pr.vv = float(v @ v)
    pr.imbalance, mass = _force_imbalance(state, dofs)
    pr.ekin_dofs = 0.5 * float(np.sum(mass * v * v))
    pr.load = float(v @ load_rate_vector(dofs, load_rate_at(params, protocol, t)))
    clock = _lap(pr, "structure", clock)
    if dense:
        k, kg = assemble_coo(net, law, dofs)
        stf = Stiffness(k=None, k_geo=None, dofs=dofs, k_csr=k, k_geo_csr=kg)
        res, modes, vth = _dense_spectrum(k, net, dofs, NULL_RTOL, fdot)
        clock = _lap(pr, "spectrum", clock)
    else:
        if before_solves is not None:
            before_solves()
        try:
            stf = assemble(net, law, comm=comm)
        except NoContactsError as e:  # pragma: no cover - excluded above
            pr.ok, pr.why = False, str(e)
            return pr
        from ..mechanics.modes import pinv_velocities
        from ..spectrum import null_spaces, smallest_singular_triplets
        try:
            if spectrum:
                res = smallest_singular_triplets(stf.k, nsv=10, comm=comm, options_prefix="granfail_trigger_svd_",
                                                 rhs=fdot)
                vth = res.pinv
                modes = classify_null_modes(res.right[:, :res.null_dim], net, dofs)
                Z = res.right[:, :res.null_dim]
                Y = res.left[:, :res.null_dim] if res.left is not None else None
                smallest = res.values[0] if res.values.size else math.nan
            else:
                # v_th needs the null spaces only: no smallest nonzero triplets, no null-mode classes
                ns = null_spaces(stf.k, comm=comm, options_prefix="granfail_trigger_svd_", rhs=fdot)
                Z, Y, vth = ns.right, ns.left, ns.pinv
                smallest = float(ns.norms.min()) if ns.dim else math.nan
            clock = _lap(pr, "spectrum", clock)
            if vth is None:
                # v_th from the spectrum's own factorisation (Eq. 19, P_R G P_L f) when it had one and
                # its residual passed; else the bordered solve
                vth = pinv_velocities(stf, fdot, null_vectors=Z, left_null_vectors=Y, comm=comm).v
                clock = _lap(pr, "pinv", clock)
        finally:
            stf.destroy()
    m = stability_measures(stf, state, eps, v_th=vth, nontrivial=None)
    pr.vkv = float(m.vkv)
    pr.vkv_over_vv = float(m.vkv_over_vv)
    pr.vktotv_over_vv = _or_nan(m.vktotv_over_vv)
    pr.geometric = -_or_nan(m.vkgeov)
    pr.vthkvth_over_vthvth = _or_nan(m.vthkvth_over_vthvth)
    pr.vthktotvth_over_vthvth = _or_nan(m.vthktotvth_over_vthvth)
    pr.k_micro = float(m.k_micro)
    pr.k_macro = float(m.k_macro)
    pr.delta = float(m.delta)
    pr.nf_dot_nv = _or_nan(m.nf_dot_nv)
    pr.v_along_vth, pr.cos_v_vth = quasistatic_ratio(v, vth)
    pr.compliance = compliance(vth, fdot)["compliance"]
    if dense:
        smallest = res.values[0] if res.values.size else math.nan
    pr.sigma_min = float(smallest)
    clock = _lap(pr, "measures", clock)
    if spectrum:
        c = modes.counts
        pr.null_total, pr.null_nontrivial = int(c["total"]), int(c["nontrivial"])
        pr.null_loops = int(c["rotational"])
        pr.nontrivial_full = dofs.expand(modes.nontrivial)
        pr.vth_full = dofs.expand(np.asarray(vth, dtype=float))
        pr.dof_index = dofs.full_index.copy()
        if mechanisms:
            clock = _lap(pr, "measures", clock)
            pr.pebble_dof = int((pebbles.count(net, dofs) if pebbles is not None else count_network(net, dofs)).dof)
            pr.friction_null_modes = pr.null_total - pr.pebble_dof
            _lap(pr, "pebble", clock)
    return pr


def _lap(pr: Probe, part: str, since: float) -> float:
    """Add the wall seconds since ``since`` to ``pr.cost[part]``; the time now."""
    now = _time.perf_counter()
    pr.cost[part] = pr.cost.get(part, 0.0) + now - since
    return now


def overlap_with(reference: Probe, state: State) -> float:
    """``|P v| / |v|``: the fraction of ``state``'s velocity, on the DOFs of
    the ``reference`` probe's matrix, that lies in the span of its nontrivial
    null modes (Fig. 13's ``v . v0 / |v| |v0|`` when the span is one
    vector). NaN without a spectrum, without nontrivial modes, or at rest."""
    return mode_overlap(reference.nontrivial_full, reference.dof_index, state)
