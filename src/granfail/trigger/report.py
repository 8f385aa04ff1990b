"""The report of the trigger analysis: :class:`TriggerReport`, its summary keys
(:data:`SUMMARY_KEYS`) and JSON form (``to_dict``, the body of trigger.json)."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from ..mechanics.circuits import CircuitCounts
from .approach import ApproachSeries
from .budget import Contributions
from .changes import StatusChange, net_changes
from .dynamics import DynamicProbe
from .energy import BetaFits
from .later import LaterSearch
from .localisation import Localisation
from .onset import Onset
from .probe import Probe

__all__ = ["SUMMARY_KEYS", "TriggerReport", "geometric_cancellation"]

#: the summary keys of the approach to failure (:meth:`.approach.ApproachSeries.summary`)
APPROACH_KEYS = ("approach_points", "approach_hill_lost", "approach_hill_negative", "approach_d2w_ratio",
                 "approach_compliance_ratio", "approach_avalanche_max_size", "approach_avalanche_max_extent")

#: the top-level keys the trigger analysis adds to summary.json
SUMMARY_KEYS = ("t_trigger", "R_trigger", "trigger_mechanism", "trigger_reason", "unclassified_because",
                "trigger_status_change",
                "trigger_kind", "second_status_change", "second_mechanism", "beta_total_fit", "beta_best_fit",
                "beta_theory", "energy_contributions", "H_initial", "H_before", "H_at", "H_after",
                "null_modes_before", "null_modes_at", "null_modes_during", "null_loops_before", "null_loops_at",
                "null_loops_during", "pebble_dof_before", "pebble_dof_at", "pebble_dof_during",
                "friction_null_modes_before", "friction_null_modes_at", "friction_null_modes_during", "circuits", "circuits_initial", "nf_dot_nv",
                "v_along_vth_before", "v_along_vth_at", "v_along_vth_during", "cos_v_vth_during",
                "dynamic_mechanism", "dynamic_reason", "dynamic_overlap",
                *(f"{key}_{when}" for key in ("divergent_modes", "flutter_pairs", "divergence_rate", "flutter_rate",
                                              "growth_over_damping") for when in ("before", "at")),
                "compliance_before", "compliance_at", "compliance_during",
                "geometric_cancellation_before", "geometric_cancellation_at", "geometric_cancellation_during",
                *APPROACH_KEYS, "trigger_analysis_time", "localisation")


@dataclass
class TriggerReport:
    """What :func:`analyze_run` finds (see the module docstring).

    ``status`` is ``"ok"`` or why there is no trigger (``"no-failure"``,
    ``"no-onset: ..."``, ``"no-trigger: ..."``); the mechanism is then
    ``unclassified``. ``series`` holds the probe series around the trigger
    (columns of :data:`Probe.SCALARS` plus ``t_rel = t - t_trigger``),
    ``fine`` the replayed E_kin (``t``, ``ekin``), ``budget`` the probes of
    the fit windows.
    """

    status: str
    mechanism: str = "unclassified"
    reason: str = ""
    # why an unclassified packing stays so, a code of classify.UNCLASSIFIED_BECAUSE ("" when classified)
    unclassified_because: str = "no_trigger"
    t_trigger: float = math.nan
    R_trigger: float = math.nan
    t_failure: float = math.nan
    onset: Onset | None = None
    changes: list = field(default_factory=list)
    kind: str = ""
    second_change: StatusChange | None = None
    second_mechanism: str = ""
    beta_total_fit: float = math.nan
    beta_best_fit: float = math.nan
    fits: BetaFits = field(default_factory=lambda: BetaFits())
    energy: dict[str, Contributions | None] = field(default_factory=dict)   # per fit window: Table V's row
    H_initial: float = math.nan
    before: Probe | None = None
    after: Probe | None = None
    table_before: Probe | None = None    # Table IV's probes at t_trigger - offset and + offset
    table_during: Probe | None = None
    circuits: CircuitCounts | None = None
    circuits_initial: CircuitCounts | None = None
    max_overlap: float = math.nan
    localisation: Localisation | None = None
    dynamics_before: DynamicProbe | None = None   # the frozen-status dynamics just before and after the trigger
    dynamics_after: DynamicProbe | None = None
    dynamic_mechanism: str = ""   # what the large-packing classes' test says (classify.dynamic_rule)
    dynamic_reason: str = ""
    dynamic_overlap: float = math.nan
    later_search: LaterSearch = field(default_factory=LaterSearch)  # what the ambushed rule's search probed
    approach: ApproachSeries | None = None   # the measures along the loading (.approach)
    series: dict = field(default_factory=dict, repr=False)
    fine: dict = field(default_factory=dict, repr=False)
    budget: dict = field(default_factory=dict, repr=False)
    wall_time: float = 0.0
    replay_steps: int = 0
    solver_ranks: int = 1   # ranks of the communicator of the probes' PETSc/SLEPc solves
    group_probes: int = 0   # probes solved together on a group of several ranks (group work "solves")
    group_ranks: int = 1    # ranks of the group that shared out the probes
    helper_probes: int = 0  # probes made whole by the group's other ranks (group work "probes")
    # wall seconds per part of the analysis: probe_structure / _spectrum / _pinv / _measures / _pebble
    # (summed over the probes, wherever they ran), dynamics, approach, replay_and_rest (rank 0's rest)
    costs: dict = field(default_factory=dict)
    state_before: object = field(default=None, repr=False)   # States for figures (not in to_dict)
    state_during: object = field(default=None, repr=False)

    @property
    def beta_theory(self) -> float:
        c = self.energy.get("total_fit")
        return c.beta_theory if c else math.nan

    def summary(self) -> dict:
        """The keys of :data:`SUMMARY_KEYS` (JSON-ready; NaN becomes None)."""
        def num(x):
            return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x

        def count(p, name):
            return None if p is None or getattr(p, name) is None else int(getattr(p, name))

        def nm(p):
            return count(p, "null_nontrivial")

        def loops(p):
            return count(p, "null_loops")
        before, after = self.table_before, self.table_during
        return {
            "t_trigger": num(self.t_trigger), "R_trigger": num(self.R_trigger),
            "trigger_mechanism": self.mechanism, "trigger_reason": self.reason,
            "unclassified_because": (self.unclassified_because or None) if self.mechanism == "unclassified" else None,
            "trigger_status_change": [{"i": c.i, "j": c.j, "old": c.old, "new": c.new, "t": c.t}
                                      for c in net_changes(self.changes)],
            "trigger_kind": self.kind or None,
            "second_status_change": None if self.second_change is None else asdict(self.second_change),
            "second_mechanism": self.second_mechanism or None,
            "beta_total_fit": num(self.beta_total_fit), "beta_best_fit": num(self.beta_best_fit),
            "beta_theory": num(self.beta_theory),
            "energy_contributions": {k: (None if v is None else {kk: num(vv) for kk, vv in v.to_dict().items()})
                                     for k, v in self.energy.items()} or None,
            "H_initial": num(self.H_initial),
            "H_before": num(before.H if before else math.nan), "H_at": num(self.after.H if self.after else math.nan),
            "H_after": num(after.H if after else math.nan),
            "null_modes_before": nm(before), "null_modes_at": nm(self.after), "null_modes_during": nm(after),
            "null_loops_before": loops(before), "null_loops_at": loops(self.after), "null_loops_during": loops(after),
            # the generic framework's DOFs (pebble game) and the null modes beyond them, at Table IV's times
            **{f"{name}_{when}": count(p, name) for name in ("pebble_dof", "friction_null_modes")
               for when, p in (("before", before), ("at", self.after), ("during", after))},
            "circuits": _circuit_counts(self.circuits),
            "circuits_initial": _circuit_counts(self.circuits_initial),
            "nf_dot_nv": num(self.before.nf_dot_nv if self.before else math.nan),
            # the DEM velocity along v_th in units of v_th (probe.quasistatic_ratio) at t_trigger - 0.2,
            # just after the trigger and at + 0.2 (Table IV's times)
            "v_along_vth_before": num(before.v_along_vth if before else math.nan),
            "v_along_vth_at": num(self.after.v_along_vth if self.after else math.nan),
            "v_along_vth_during": num(after.v_along_vth if after else math.nan),
            "cos_v_vth_during": num(after.cos_v_vth if after else math.nan),
            # the large-packing classes' test and the growing modes of the frozen-status dynamics
            "dynamic_mechanism": self.dynamic_mechanism or None, "dynamic_reason": self.dynamic_reason or None,
            "dynamic_overlap": num(self.dynamic_overlap),
            **{f"{key}_{when}": (None if d is None or not d.ok else num(getattr(d, name)))
               for key, name in (("divergent_modes", "n_divergent"), ("flutter_pairs", "n_flutter"),
                                 ("divergence_rate", "divergence_rate"), ("flutter_rate", "flutter_rate"),
                                 ("growth_over_damping", "growth_over_damping"))
               for when, d in (("before", self.dynamics_before), ("at", self.dynamics_after))},
            **{f"compliance_{when}": num(p.compliance if p else math.nan)
               for when, p in (("before", before), ("at", self.after), ("during", after))},
            # how much of the mechanical stiffness along v_th the geometric one cancels (Sec. VI's
            # conjecture for large packings: failure when it cancels all of it)
            **{f"geometric_cancellation_{when}": num(geometric_cancellation(p))
               for when, p in (("before", before), ("at", self.after), ("during", after))},
            **(self.approach.summary() if self.approach is not None else dict.fromkeys(APPROACH_KEYS)),
            "trigger_analysis_time": self.wall_time,
            "localisation": None if self.localisation is None else {
                k: num(v) for k, v in self.localisation.to_dict().items()},
        }


    def to_dict(self) -> dict:
        """Everything, JSON-ready: the summary keys, then the details
        (onset, fits, the probes, the series around the trigger, the budget
        probes and the replayed E_kin)."""
        def probe(p):
            return None if p is None else {k: getattr(p, k) for k in ("ok", "why") + Probe.SCALARS}
        d = {"status": self.status, **self.summary(), "t_failure": self.t_failure,
             "max_overlap": self.max_overlap, "replay_steps": self.replay_steps,
             "solver_ranks": self.solver_ranks, "group_probes": self.group_probes,
             "group_ranks": self.group_ranks, "helper_probes": self.helper_probes, "costs": dict(self.costs),
             "onset": {} if self.onset is None else {k: v for k, v in self.onset.to_dict().items()
                                                     if k != "criterion"},
             "fits": self.fits.to_dict(), "later_search": asdict(self.later_search),
             "changes": [asdict(c) for c in self.changes],
             "probes": {"before": probe(self.before), "after": probe(self.after),
                        **({} if self.table_before is None and self.table_during is None else
                           {"table_before": probe(self.table_before), "table_during": probe(self.table_during)})},
             "dynamics": {when: None if d is None else d.to_dict()
                          for when, d in (("before", self.dynamics_before), ("after", self.dynamics_after))},
             "approach": None if self.approach is None else self.approach.to_dict(),
             "circuits_detail": {} if self.circuits is None else self.circuits.to_dict(), "series": self.series, "budget": self.budget, "fine": self.fine}
        return d


def geometric_cancellation(p: Probe | None) -> float:
    """``-v_th k_geo v_th / v_th k v_th = 1 - (v_th k_tot v_th) / (v_th k v_th)``: the share of the
    mechanical stiffness along the quasi-static velocity that the geometric stiffness cancels (Eqs.
    20, 24); 1 where v_th k_tot v_th vanishes, above 1 where it is negative. NaN without a probe or
    where v_th k v_th is not positive (then the mechanical stiffness is unstable by itself)."""
    if p is None:
        return math.nan
    k, kt = p.vthkvth_over_vthvth, p.vthktotvth_over_vthvth
    if not (math.isfinite(k) and math.isfinite(kt) and k > 0):
        return math.nan
    return 1.0 - kt / k


def _circuit_counts(counts: CircuitCounts | None) -> dict | None:
    c = {} if counts is None else counts.to_dict()
    return {k: v for k, v in c.items() if k in ("3", "4", "5", "6", "7", "8", "9", ">9", "even", "odd", "total")} or None
