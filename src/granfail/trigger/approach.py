"""The approach to failure: the stability measures of :mod:`granfail.mechanics.stability` on the
run's snapshots from the loading start to just after the trigger.

The probes of :mod:`.probe` look at the trigger; a large packing creeps into
failure through thousands of status changes, and what tells whether it is
nearing a limit of its quasi-static branch is how the measures evolve along
the whole loading (docs/method/large-n.md). At each chosen snapshot
(:func:`approach_points`):

* **Hill's condition and the second-order work** (Nicot and Darve): the
  number of admissible directions of negative second-order work, i.e. the
  negative eigenvalues of ``sym(k_tot)`` on the complement of the trivial
  motions and of the null space of k (Sylvester's law of inertia, no
  eigenvalues needed: :func:`~granfail.mechanics.stability.hill_inertia`),
  and the path second-order work along the quasi-static velocity,
  ``v_th k_tot v_th / v_th v_th`` (Eqs. 19, 23), which vanishes at a limit
  point of the branch;
* the **compliance** ``|v_th| / |f_ext_dot|``, which diverges there;
* the **avalanches** of status changes since the previous point (gap: the
  contact time of the lightest grains), their number, largest size (status
  changes) and largest extent (radius of gyration in mean diameters);
* the **DEM motion**: its cosine with v_th and its non-affine fraction.

Flutter needs an eigenvalue solve per state that costs many times the rest
(the frozen-status dynamics, :mod:`.dynamics`); it is evaluated at the
trigger only. The snapshots are those the run recorded (the default keeps 20
before the failure), at most ``max_points`` of them, always the first and
the last before the trigger.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from ..dem.contacts import OPEN, contact_network, is_sliding
from ..mechanics import stability as st
from ..mechanics.modes import load_rate_vector, pinv_velocities, trivial_motions, velocity_vector
from ..mechanics.stiffness import assemble, assemble_coo, dof_map
from ..params import contact_time
from ..spectrum import dense_spectrum_and_pinv, null_spaces
from .probe import PROBE_LAPACK_MAX_DOFS, quasistatic_ratio

__all__ = ["ApproachPoint", "ApproachSeries", "QuasiStatic", "approach_points", "quasistatic_state", "measure_state",
           "approach_series"]


@dataclass
class ApproachPoint:
    """The measures at one snapshot (module docstring); ``t`` is the loading time."""

    t: float
    n_contacts: int = 0
    n_sliding: int = 0
    null_dim: int = 0
    hill_negative: int | None = None   # admissible directions of negative second-order work
    d2w_vth: float = math.nan          # v_th k_tot v_th / v_th v_th
    compliance: float = math.nan       # |v_th| / |f_ext_dot|
    cos_v_vth: float = math.nan        # cosine of the DEM velocity with v_th
    nonaffine: float = math.nan        # non-affine fraction of the DEM grain velocities
    events: int = 0                    # status changes since the previous point
    avalanches: int = 0
    avalanche_max_size: int = 0
    avalanche_max_extent: float = math.nan   # radius of gyration / mean diameter
    ok: bool = True
    why: str = ""


@dataclass
class ApproachSeries:
    """The measures along the loading (:func:`approach_series`), and what they say at the trigger."""

    points: list = field(default_factory=list)
    t_trigger: float = math.nan
    gap: float = math.nan

    def _before(self) -> list:
        return [p for p in self.points if p.ok and p.t <= self.t_trigger]

    def summary(self) -> dict:
        """Summary keys (JSON-ready): ``approach_points``; ``approach_hill_lost`` the first loading
        time with a direction of negative second-order work as a fraction of t_trigger;
        ``approach_hill_negative`` their number at the last point before the trigger;
        ``approach_d2w_ratio`` and ``approach_compliance_ratio`` the last point before the trigger
        over the first; ``approach_avalanche_max_size`` / ``_extent`` over the points up to the
        trigger (no wall times: the summary of a packing is the same on every machine but for
        ``trigger_analysis_time``)."""
        def num(x):
            return None if x is None or not math.isfinite(x) else float(x)
        pts = self._before()
        first, last = (pts[0], pts[-1]) if pts else (None, None)
        lost = [p.t for p in pts if p.hill_negative]
        ratio = (lambda a, b: num(a / b) if b not in (0.0,) and math.isfinite(b) else None)
        return {
            "approach_points": len(self.points),
            "approach_hill_lost": num(lost[0] / self.t_trigger) if lost and self.t_trigger > 0 else None,
            "approach_hill_negative": None if last is None else last.hill_negative,
            "approach_d2w_ratio": None if last is None else ratio(last.d2w_vth, first.d2w_vth),
            "approach_compliance_ratio": None if last is None else ratio(last.compliance, first.compliance),
            "approach_avalanche_max_size": max((p.avalanche_max_size for p in pts), default=None),
            "approach_avalanche_max_extent": num(max((p.avalanche_max_extent for p in pts
                                                      if math.isfinite(p.avalanche_max_extent)), default=math.nan)),
        }

    def to_dict(self) -> dict:
        return {"t_trigger": self.t_trigger, "gap": self.gap, "points": [asdict(p) for p in self.points]}


def approach_points(times: np.ndarray, t_trigger: float, max_points: int, after: float = 1.0) -> list[int]:
    """Indices of the snapshots to measure: loading times from 0 to ``t_trigger + after``, at most
    ``max_points`` (>= 2) of them spread evenly in time order, always the first and the last before
    the trigger; returned in time order."""
    if max_points < 2:
        raise ValueError(f"max_points={max_points}: must be at least 2 (the loading start and the trigger)")
    # in time order, one snapshot per time (a run stores its snapshots in the order it wrote them)
    pick = []
    for q in sorted(range(len(times)), key=lambda q: (times[q], q)):
        if -1e-9 <= times[q] <= t_trigger + after and not (pick and times[pick[-1]] == times[q]):
            pick.append(q)
    if len(pick) <= max_points:
        return pick
    last = [q for q in pick if times[q] <= t_trigger][-1:]
    others = [q for q in pick if q not in last]
    chosen = {others[int(x)] for x in np.linspace(0, len(others) - 1, max_points - len(last)).round()}
    return sorted(chosen | set(last), key=lambda q: times[q])


@dataclass
class QuasiStatic:
    """A state's force network, its matrices and its quasi-static velocity: k and k_geo (CSR, on
    the DOF map's DOFs), the right null basis ``Z`` of k and ``v_th = k^+ f_ext_dot`` (Eq. 23)."""

    net: object
    dofs: object
    k: object
    k_geo: object
    Z: np.ndarray
    vth: np.ndarray
    fdot: np.ndarray


def quasistatic_state(net, dofs, params, eps: float, lapack_max_dofs: int = PROBE_LAPACK_MAX_DOFS) -> QuasiStatic:
    """:class:`QuasiStatic` of a force network with contacts: up to ``lapack_max_dofs`` the null
    space and v_th from one SVD (as the probes' dense path), else MUMPS's null spaces and v_th
    from the same factorisation (:func:`~granfail.spectrum.null_spaces`), or the bordered solve."""
    law = params.contact
    f = load_rate_vector(dofs, eps)
    if dofs.size <= lapack_max_dofs:
        k, kg = assemble_coo(net, law, dofs)
        r, vth = dense_spectrum_and_pinv(k, f, 6)
        Z = r.right[:, :r.null_dim]
        return QuasiStatic(net, dofs, k.tocsr(), kg.tocsr(), Z, vth, f)
    stf = assemble(net, law)
    try:
        ns = null_spaces(stf.k, options_prefix="granfail_trigger_svd_", rhs=f)
        vth = ns.pinv if ns.pinv is not None else \
            pinv_velocities(stf, f, null_vectors=ns.right, left_null_vectors=ns.left).v
        return QuasiStatic(net, dofs, stf.k_csr, stf.k_geo_csr, ns.right, vth, f)
    finally:
        stf.destroy()


def measure_state(state, params, eps: float, lapack_max_dofs: int = PROBE_LAPACK_MAX_DOFS) -> ApproachPoint:
    """:class:`ApproachPoint` of one state (no avalanches: they need the events, see
    :func:`approach_series`). A state without enough contacts gives ``ok = False`` with the reason."""
    pt = ApproachPoint(t=math.nan)
    net = contact_network(state)
    dofs = dof_map(net)
    closed = state.contact_status != OPEN
    pt.n_contacts = int(np.count_nonzero(closed))
    pt.n_sliding = int(np.count_nonzero(is_sliding(state.contact_status[closed])))
    if dofs.size == 0 or net.i.size == 0:
        pt.ok, pt.why = False, "no contacts in the force network"
        return pt
    q = quasistatic_state(net, dofs, params, eps, lapack_max_dofs)
    pt.null_dim = int(q.Z.shape[1])
    kt = (q.k + q.k_geo).tocsr()
    pt.hill_negative = st.hill_inertia(kt, remove=[trivial_motions(net, dofs), q.Z])[0]
    w = st.path_second_order_work(q.k, q.k_geo, q.vth, q.fdot)
    pt.d2w_vth = float(w["d2w_over_vv"])
    pt.compliance = float(st.compliance(q.vth, q.fdot)["compliance"])
    pt.cos_v_vth = quasistatic_ratio(velocity_vector(state, dofs), q.vth)[1]
    g = dofs.grains
    pt.nonaffine = float(st.nonaffine_field(state.pos[g], state.vel[g])[1]["fraction"])
    return pt


def approach_series(rf, params, protocol, t_trigger: float, max_points: int = 12, progress=None) -> ApproachSeries:
    """The measures on the snapshots of the finished run ``rf`` (:class:`~granfail.io.runfile.RunFile`)
    chosen by :func:`approach_points`, with the avalanches of the events between consecutive points."""
    eps = protocol.loading_rate(params)
    times = rf.snapshot_times()
    picks = approach_points(times, t_trigger, max_points)
    ev = rf.events
    et = ev.time - rf.t_start
    gap = contact_time(params)
    out = ApproachSeries(t_trigger=float(t_trigger), gap=float(gap))
    prev = 0.0
    for n, q in enumerate(picks):
        if progress is not None:
            progress(f"approach to failure: snapshot {n + 1} of {len(picks)}")
        state = rf.snapshot(int(q))
        t = float(times[q])
        pt = measure_state(state, params, eps)
        pt.t = t
        sel = (et > prev) & (et <= t) if n else (et >= 0) & (et <= t)
        pt.events = int(np.count_nonzero(sel))
        if pt.events:
            av = st.avalanches(et[sel], ev.i[sel], ev.j[sel], gap, pos=state.pos, radius=state.radius)
            stats = st.avalanche_statistics(av)
            diam = 2.0 * float(np.mean(state.radius))
            pt.avalanches = int(stats["n_avalanches"])
            pt.avalanche_max_size = int(stats["max_size"])
            pt.avalanche_max_extent = float(stats.get("max_rg", math.nan)) / diam
        out.points.append(pt)
        prev = t
    return out
