"""The trigger analysis of one finished run: :func:`analyze_run` -> :class:`TriggerReport`.

Pipeline (Secs. IV-V; every threshold is a field of :class:`TriggerOptions`):

1. **Replay.** From the last snapshot at or before ``t_failure -
   fine_before`` the loading is replayed bit for bit (:mod:`.replay`) to
   ``t_failure + fine_after``, sampling E_kin every ``fine_interval``.
2. **Onset and trigger** (:mod:`.onset`): the run's coarse series before the
   replayed window joined to the fine one; the trigger is the last status
   change at or before the start of the rise, with its compound partners.
3. **Probes** (:mod:`.probe`) just before and just after the trigger, at
   ``t_trigger -+ table_offset`` (Table IV), every ``follow_interval``
   through ``follow_time`` after it (the motion that follows), on a grid
   through ``[t_trigger - series_before, t_trigger + series_after]`` for the
   series of Figs. 3, 4, 6, 7, 9, 11, 15, and on the samples of the two fit
   windows for the energy budget. Spectra only where the null-mode counts
   are needed.
4. **Classification** (:mod:`.classify`); for a trigger after which the
   packing is still stable, the later status changes of the rise are
   probed one by one until one brings a null mode or an instability, and
   beyond the first ``max_later_changes`` searched by scan and bisection
   (:mod:`.later`).
5. **Growth rate and budget** (:mod:`.energy`, :mod:`.budget`): total and
   best fits of the fine E_kin, Eq. 28's contributions over each window.
6. **Circuits** (Table III) of the network just before the trigger.

Times in the report are loading times (``t - t_start``) unless named
otherwise. On a communicator of several ranks everything but the probes
runs on its rank 0, the replay included; the probes of each batch of
independent states are shared out over the ranks, whole (the default:
the report is bitwise that of one rank) or by their solves (:mod:`.group`
says why and when).
"""
from __future__ import annotations

import math
import time as _time
from dataclasses import replace

import numpy as np

from ..mechanics.circuits import network_circuits
from ..io.config import loading_protocol_from_dict
from ..dem.contacts import STATUS_NAMES, contact_network, find_rattlers
from ..dem.protocols import loading_force
from ..io.runfile import RunFile
from ..mechanics.pebble import PebbleTracker
from ..mechanics.stiffness import hyperstaticity
from .budget import contributions
from .changes import StatusChange, change_kind, net_changes, trigger_kind
from .classify import DynamicEvidence, LaterChange, classify
from .dynamics import dynamic_probe, mode_overlap
from .energy import BetaFits, best_fit, total_fit
from .later import LaterSearch, later_changes
from .options import TriggerInterrupted, TriggerOptions
from .localisation import localise
from .onset import OnsetCriterion, find_onset, failure_crossings, trigger_events
from ..parallel import mpi_comm
from .group import ProbeGroup, collective, spectrum_flags
from .probe import Probe, overlap_with, probe_state
from .replay import Replay
from .approach import approach_series
from .report import SUMMARY_KEYS, TriggerReport, geometric_cancellation

__all__ = ["TriggerOptions", "TriggerInterrupted", "StatusChange", "TriggerReport", "analyze_run", "geometric_cancellation", "change_kind",
           "net_changes", "trigger_kind", "SUMMARY_KEYS"]


def _probe_series(probes: list, t_trigger: float) -> dict:
    cols = {k: [] for k in Probe.SCALARS}
    for p in probes:
        for k in Probe.SCALARS:
            v = getattr(p, k)
            cols[k].append(math.nan if v is None else float(v))
    out = {k: np.array(v) for k, v in cols.items()}
    out["t_rel"] = out["time"] - t_trigger
    return out


def _log_rate(t, e, t0, t1) -> float:
    """Mean log-rate of E_kin between t0 and t1 (linear interpolation of ln E)."""
    if t1 <= t0:
        return math.nan
    le = np.log(np.maximum(e, 1e-300))
    return float((np.interp(t1, t, le) - np.interp(t0, t, le)) / (t1 - t0))


class _Analysis:
    """One run's analysis; the steps of the module docstring as methods."""

    def __init__(self, rf: RunFile, opts: TriggerOptions, comm=None, progress=None, group: ProbeGroup | None = None,
                 interrupt=None):
        self.rf, self.o, self.comm, self.progress = rf, opts, comm, progress or (lambda msg: None)
        self.group, self.interrupt, self.probes_made = group, interrupt, 0
        self.windows = {}  # failure time -> (Replay, FineSeries, joined t, joined E_kin) of onset_near
        self.params = rf.params
        self.proto = loading_protocol_from_dict(rf.meta.get("loading", {}))
        self.t_start = rf.t_start
        self.dt = self.params.time_step
        self.pebbles = PebbleTracker()  # the probes made here; a ProbeGroup counts with its own
        self.costs: dict[str, float] = {}  # wall seconds per part of the work (TriggerReport.costs)

    def probe(self, state, spectrum=False, mechanisms=True) -> Probe:
        if self.interrupt is not None and self.interrupt():
            raise TriggerInterrupted(f"trigger analysis interrupted after {self.probes_made} probe(s)")
        self.probes_made += 1
        if self.group is not None:
            pr = self.group.probe(state, self.params, self.proto, self.t_start, spectrum=spectrum,
                                  lapack_max_dofs=self.o.lapack_max_dofs, mechanisms=mechanisms)
        else:
            pr = probe_state(state, self.params, self.proto, self.t_start, spectrum=spectrum,
                             lapack_max_dofs=self.o.lapack_max_dofs, comm=self.comm, pebbles=self.pebbles,
                             mechanisms=mechanisms)
        return self.count_cost(pr)

    def count_cost(self, pr: Probe) -> Probe:
        for part, sec in pr.cost.items():
            self.costs[f"probe_{part}"] = self.costs.get(f"probe_{part}", 0.0) + sec
        return pr

    def timed(self, part: str, fn):
        """fn(), its wall seconds added to ``costs[part]``."""
        t0 = _time.perf_counter()
        try:
            return fn()
        finally:
            self.costs[part] = self.costs.get(part, 0.0) + _time.perf_counter() - t0

    def probe_many(self, states: list, spectrum=False) -> list:
        """The probes of independent states (one ``spectrum`` flag, or one per
        state): on a group that shares out whole probes, spread over its
        ranks (:meth:`.group.ProbeGroup.probe_many`), else one by one."""
        flags = spectrum_flags(spectrum, len(states))
        if self.group is None or self.group.work != "probes":
            # in time order, so that each mechanism count is made from the nearest state before it
            out: list = [None] * len(states)
            for k in sorted(range(len(states)), key=lambda k: float(states[k].time)):
                out[k] = self.probe(states[k], spectrum=flags[k])
            return out
        if self.interrupt is not None and self.interrupt():
            raise TriggerInterrupted(f"trigger analysis interrupted after {self.probes_made} probe(s)")
        self.probes_made += len(states)
        return [self.count_cost(pr) for pr in self.group.probe_many(states, self.params, self.proto, self.t_start,
                                                                     spectrum=flags,
                                                                     lapack_max_dofs=self.o.lapack_max_dofs)]

    def change(self, ev, k) -> StatusChange:
        return StatusChange(i=int(ev.i[k]), j=int(ev.j[k]), old=STATUS_NAMES[int(ev.old[k])],
                            new=STATUS_NAMES[int(ev.new[k])], t=float(ev.time[k] - self.t_start),
                            step=int(ev.step[k]), kind=change_kind(int(ev.old[k]), int(ev.new[k])))

    def run(self) -> TriggerReport:
        o, rf = self.o, self.rf
        tf = rf.failure_time
        if tf is None:
            return TriggerReport(status="no-failure", reason="no failure detected in the run")
        ser = rf.series
        tf = min(tf, self.first_failure(ser))
        onset, fs = self.onset_near(ser, tf)
        staircase = ""
        if not onset.ok and o.staircase_window > 0:
            # a staircase of bumps before the confirmed failure leaves the packing vibrating
            # above its quiet background, so E_kin never returns to it: measure the failure's
            # own rise, the largest within the confirmation window, against the level of
            # the last staircase_window before it
            win = (ser["time"] >= tf) & (ser["time"] <= tf + self.proto.failure.confirm_window)
            if np.any(win):
                peak = float(ser["time"][win][np.argmax(ser["ekin"][win])])
                crit = replace(o.onset, baseline_window=o.staircase_window,
                               baseline_gap=min(o.onset.baseline_gap, 0.1 * o.staircase_window))
                o2, fs2 = self.onset_near(ser, peak, crit)
                if o2.ok:
                    staircase = (f"staircase: failure confirmed at {tf:.6g} after bumps that keep E_kin above "
                                 f"its background; onset against the last {o.staircase_window:g}; ")
                    onset, fs, tf = o2, fs2, o2.t_failure
        if not onset.ok:
            # no rise stands out of the raised level either (a slow flow, E_kin never
            # far above the level it jumped to): the failure began at the first crossing
            # after which E_kin stays above its background up to the confirmed failure
            first = self.flow_start(ser, tf)
            if first is not None:
                o2, fs2 = self.onset_near(ser, first)
                if o2.ok:
                    staircase = (f"slow failure: confirmed at {tf:.6g}; E_kin stays above its background from "
                                 f"the crossing at {first:.6g} on; ")
                    onset, fs, tf = o2, fs2, first
        for name, crit in o.onset_tries() if not onset.ok else ():
            # a creep into failure longer than the gap (large packings): widen the gap; then the
            # same against a shorter background, for bursts closer together than its window
            o2, fs2 = self.onset_near(ser, tf, crit)
            if o2.ok:
                staircase = (f"creep: E_kin above its background through the last "
                             f"{o2.criterion.baseline_gap / 2:g} before failure, onset with a gap of "
                             f"{o2.criterion.baseline_gap:g}"
                             + (f" against the median of the {crit.baseline_window:g} before it (bursts "
                                "closer together than the background window)" if name == "bursts" else "")
                             + "; ")
                onset, fs = o2, fs2
                break
        rep = TriggerReport(status="ok", t_failure=tf, fine={"t": fs.time, "ekin": fs.ekin}, reason=staircase)
        rep.onset = onset
        rp = self.replay
        ev = rf.events
        te = ev.time - self.t_start
        trig = trigger_events(onset, te)
        if not onset.ok or trig.status != "ok":
            rep.status = f"no-onset: {onset.status}" if not onset.ok else f"no-trigger: {trig.status}"
            rep.reason = rep.reason + rep.status
            return rep
        if trig.delay <= o.max_delay:
            comp = list(trig.compound)
            rep.changes = [self.change(ev, k) for k in comp]
            rep.kind = trigger_kind(rep.changes)
            rep.t_trigger = trig.t_trigger
            first_step = min(c.step for c in rep.changes)
            last_step = max(c.step for c in rep.changes)
        else:
            # no status change starts the rise: the packing creeps into it (gradual loss of stability)
            comp, rep.kind = [], "none"
            rep.t_trigger = onset.t_onset
            first_step = last_step = rp.step_of(onset.t_onset) + 1
            rep.reason += f"the last status change is {trig.delay:.3g} before the rise; "
        tt = rep.t_trigger
        rep.R_trigger = (loading_force(self.params, self.proto, tt) - self.params.f0) / self.params.f0
        need = min([c.t for c in rep.changes] + [tt]) - max(o.table_offset, o.series_before) - 2 * self.dt
        if rp.step_of(need) < rp.start_step:  # the rise began before the replayed window: start earlier
            snap = rf.snapshot_before(need) or rf.first_snapshot()  # else the loading start
            self.replay = rp = Replay(rf.snapshot(snap.name), self.params, self.proto, self.t_start,
                                      anchor_interval=0.25)
        self.progress("probing the trigger")
        before_state = rp.state_at(first_step - 1)
        after_state = rp.state_at(last_step)
        s_m, s_p = rp.states_at([rp.step_of(tt - o.table_offset), rp.step_of(tt + o.table_offset)])
        following = self.following(last_step)
        # one batch: Table IV's four states with their spectra and the motion followed after the trigger
        probes = self.probe_many([before_state, after_state, s_m, s_p] + following,
                                 spectrum=[True] * 4 + [False] * len(following))
        rep.before, rep.after = probes[0], probes[1]
        rep.table_before, rep.table_during = probes[2], probes[3]
        rep.state_during = s_p
        during, overlaps = probes[4:], [overlap_with(rep.after, s) for s in following]
        dyn = self.dynamics(rep, before_state, after_state, following)
        self.fit(rep)
        # rules 1-4 first: the ambushed rule's search of the later changes runs only for a packing stable
        # after its trigger, and the large-packing classes decide only what that leaves (classify)
        m = classify(rep.before, rep.after, during, overlaps, [], exponential_rate=rep.beta_total_fit,
                     criterion=o.rules)
        later, searched = [], m.mechanism == "unclassified" and m.stable_after
        if searched:
            # the rise goes on past the 100x crossing: look for the second change up to its end
            fit_end = onset.t_failure if rep.fits.total_fit is None else rep.fits.total_fit.t_to
            later = self.later_changes(ev, te, comp, tt, max(onset.t_failure, fit_end), rep.after, rep.later_search)
        m = classify(rep.before, rep.after, during, overlaps, later, exponential_rate=rep.beta_total_fit,
                     criterion=o.rules, dynamics=dyn)
        if searched and (m.mechanism == "unclassified" or m.by_dynamics or rep.later_search.found >= 0):
            m.reason += rep.later_search.describe()
        rep.mechanism, rep.reason, rep.max_overlap = m.mechanism, rep.reason + m.reason, m.max_overlap
        rep.unclassified_because = m.unclassified_because
        rep.dynamic_mechanism, rep.dynamic_reason, rep.dynamic_overlap = (m.dynamic_mechanism, m.dynamic_reason,
                                                                          m.dynamic_overlap)
        rep.localisation = localise(rep.after, after_state, s_p, rep.mechanism, rep.changes[0] if rep.changes else None)
        if m.second_event >= 0:
            rep.second_change, rep.second_mechanism = self.change(ev, m.second_event), m.second_mechanism
        self.progress("energy budget and series")
        self.budget(rep)
        grid = np.arange(tt - o.series_before, tt + o.series_after + 1e-9, o.series_interval)
        grid = grid[grid >= rp.loading_time(rp.start_step)]
        rep.series = _probe_series(self.probe_many(rp.states_at([rp.step_of(x) for x in grid])), tt)
        rep.state_before = before_state
        net = contact_network(before_state)
        rep.circuits = network_circuits(net, rattlers=find_rattlers(net.n, net.i, net.j, net.wall_grain))
        start = rf.snapshot(rf.first_snapshot().name)
        net0 = contact_network(start)
        rep.H_initial = float(hyperstaticity(net0, law=self.params.contact, lapack_max=0).H)
        rep.circuits_initial = network_circuits(net0, rattlers=find_rattlers(net0.n, net0.i, net0.j,
                                                                             net0.wall_grain))
        if o.approach_points:
            rep.approach = self.timed("approach", lambda: approach_series(rf, self.params, self.proto, tt,
                                                                          o.approach_points, self.progress))
        rep.replay_steps = rp.steps_advanced
        rep.costs = self.costs
        return rep

    def dynamics(self, rep: TriggerReport, before_state, after_state, following) -> DynamicEvidence | None:
        """The frozen-status dynamics just before and after the trigger, and the overlaps of the motion
        that follows with the growing modes of the state after (the evidence of the large-packing
        classes; serial work of rank 0). None when ``TriggerOptions.dynamics`` is off."""
        if not self.o.dynamics:
            return None
        self.progress("growing modes of the frozen-status dynamics")
        rep.dynamics_before = self.timed("dynamics", lambda: dynamic_probe(before_state, self.params, self.t_start))
        d = rep.dynamics_after = self.timed("dynamics", lambda: dynamic_probe(after_state, self.params, self.t_start))
        return DynamicEvidence(d, [mode_overlap(d.divergent_full, d.dof_index, s) for s in following],
                               [mode_overlap(d.flutter_full, d.dof_index, s) for s in following])

    def onset_near(self, ser, tf: float, criterion: OnsetCriterion | None = None):
        """Replay around ``tf`` (fine E_kin), join it to the coarse series
        and find the onset with ``tf`` as the hint: (Onset, FineSeries). A
        window already replayed is reused (the creep try searches the first
        try's window again, with another criterion)."""
        o, rf = self.o, self.rf
        if tf not in self.windows:
            snap = rf.snapshot_before(tf - o.fine_before) or rf.snapshot_before(tf)
            rp = Replay(rf.snapshot(snap.name), self.params, self.proto, self.t_start, anchor_interval=0.25)
            self.progress(f"replaying from loading time {snap.loading_time:.6g}")
            every = max(1, int(round(o.fine_interval / self.dt)))
            fs = rp.fine_series(tf - o.fine_before, tf + o.fine_after, every)
            keep = ser["time"] < fs.time[0] - 1e-12
            self.windows[tf] = (rp, fs, np.concatenate([ser["time"][keep], fs.time]),
                                np.concatenate([ser["ekin"][keep], fs.ekin]))
        self.replay, fs, self.t, self.e = self.windows[tf]
        return find_onset(self.t, self.e, criterion or o.onset, t_failure=tf), fs

    def flow_start(self, ser, tf: float) -> float | None:
        """The earliest crossing of the onset criterion within two background
        windows before ``tf`` after which E_kin never comes back to
        ``background_factor`` times the background before that crossing."""
        c = self.o.onset
        t, e = ser["time"], ser["ekin"]
        for k in failure_crossings(t, e, c):
            if not (tf - 2 * c.baseline_window <= t[k] < tf):
                continue
            sel = (t >= t[k] - c.baseline_gap - c.baseline_window) & (t <= t[k] - c.baseline_gap)
            bg = float(np.median(e[sel]))
            if np.min(e[(t >= t[k]) & (t <= tf)]) > c.background_factor * bg:
                return float(t[k])
        return None

    def first_failure(self, ser) -> float:
        """The first crossing of the onset criterion in the coarse series that
        the deviatoric strain confirms as the loading protocol does (a jump of
        more than ``strain_jump`` within ``confirm_window``). The protocol's
        detector measures its background differently and may confirm a
        failure that starts as a staircase of bumps only at a later bump."""
        crit = self.proto.failure
        t, eps = ser["time"], ser["eps_d"]
        for k in failure_crossings(t, ser["ekin"], self.o.onset):
            win = (t >= t[k]) & (t <= t[k] + crit.confirm_window)
            if np.max(np.abs(eps[win] - eps[k])) > crit.strain_jump:
                return float(t[k])
        return math.inf

    def following(self, step: int, points: int | None = None) -> list:
        """The states of the motion through follow_time after ``step``
        (``points`` of them, default one per follow_interval)."""
        o = self.o
        n = points or max(1, int(round(o.rules.follow_time / o.follow_interval)))
        steps = [step + max(1, int(round(k * o.rules.follow_time / n / self.dt))) for k in range(1, n + 1)]
        return self.replay.states_at(steps)

    def later_changes(self, ev, te, comp, t_trigger, t_failure, reference: Probe, search: LaterSearch):
        """The status changes after the trigger up to failure for the ambushed rule, as the rule asks
        for them (a generator, :func:`.later.later_changes`: the first ``max_later_changes`` one by
        one, then the search of the rest; the rule stops at the first that decides)."""
        o = self.o
        idx = [k for k in np.nonzero((te > t_trigger) & (te <= t_failure))[0] if k not in comp]

        def examine(k):
            step = int(ev.step[k])
            around = [self.replay.state_at(step - 1), self.replay.state_at(step)]
            following = self.following(step, points=5)
            before, after, *during = self.probe_many(around + following,
                                                     spectrum=[True, True] + [False] * len(following))
            overlaps = [overlap_with(after, s) for s in following]
            return LaterChange(event=int(k), before=before, after=after, during=during, overlaps=overlaps,
                               early_rate=_log_rate(self.t, self.e, t_trigger, float(te[k])),
                               late_rate=_log_rate(self.t, self.e, float(te[k]), t_failure))

        def probe_after(k):
            # the scan asks for the null modes and the stability only: no mechanism count (states
            # far apart, each a fresh pebble game, 50 s near failure at N = 16384)
            return self.probe(self.replay.state_at(int(ev.step[k])), spectrum=True, mechanisms=False)

        return later_changes(sorted(idx, key=lambda k: (int(ev.step[k]), k)), examine, probe_after, reference,
                             o.rules.max_later_changes, o.rules.later_scan, search)

    def fit(self, rep: TriggerReport) -> None:
        """Total fit, then the best fit searched in the later part of the
        total-fit window (Sec. V G 1: "toward the end of failure"; from
        ``best_from`` of its length on, the whole window if that part is too
        short for ``best_window`` samples)."""
        o = self.o
        ft, fe = self.t, self.e  # coarse before the replayed window, fine in it
        try:
            g = total_fit(ft, fe, rep.t_trigger, o.total_start_factor, o.total_duration)
        except ValueError as err:
            rep.fits = BetaFits(total_error=str(err), best_error=f"no total-fit window ({err})")
        else:
            lo = g.t_from + o.best_from * (g.t_to - g.t_from)
            region = (lo, g.t_to) if np.count_nonzero((ft >= lo) & (ft <= g.t_to)) >= o.best_window \
                else (g.t_from, g.t_to)
            try:
                rep.fits = BetaFits(total_fit=g, best_fit=best_fit(ft, fe, window=o.best_window, region=region))
            except ValueError as err:
                rep.fits = BetaFits(total_fit=g, best_error=str(err))
        rep.beta_total_fit = rep.fits.beta("total_fit")
        rep.beta_best_fit = rep.fits.beta("best_fit")

    def budget(self, rep: TriggerReport) -> None:
        ft = rep.fine["t"]
        for name in ("total_fit", "best_fit"):
            g = getattr(rep.fits, name)
            if g is None:
                rep.energy[name] = None
                continue
            sel = np.nonzero((ft >= g.t_from - 1e-12) & (ft <= g.t_to + 1e-12))[0]
            if sel.size > self.o.budget_points:
                sel = sel[np.linspace(0, sel.size - 1, self.o.budget_points).round().astype(int)]
            steps = [self.replay.step_of(ft[k]) for k in sel]
            probes = self.probe_many(self.replay.states_at(steps))
            c = contributions(probes, g)
            rep.energy[name] = c
            rep.budget[name] = _probe_series(probes, rep.t_trigger)



def analyze_run(path, options: TriggerOptions = TriggerOptions(), comm=None,
                progress=None, interrupt=None, group_work: str = "probes") -> TriggerReport | None:
    """The trigger analysis (module docstring) of the finished run at ``path``
    (a run folder or its run.h5). ``progress``, if given, receives short
    messages as the steps start.

    ``comm``: where the probes' PETSc/SLEPc solves run. None or one rank:
    this process does everything. A communicator of several ranks: the call
    is collective on it; its rank 0 reads the run, replays and classifies,
    and returns the report, the other ranks make rank 0's probes or join
    their solves (``group_work``, :mod:`.group`) and return None. A
    :class:`~.group.ProbeGroup`: this is rank 0 of a group whose other ranks
    are already in :func:`~.group.serve` (an ensemble keeps them there
    across seeds; its own work then counts, not ``group_work``).
    ``interrupt``: a callable asked before each probe; true raises
    :class:`TriggerInterrupted` (a batch job's SIGTERM)."""
    return collective(comm, lambda handle: _analyse(path, options, handle, progress, interrupt), group_work)


def _analyse(path, options, handle, progress, interrupt=None) -> TriggerReport:
    group = handle if isinstance(handle, ProbeGroup) else None
    comm = None if group is not None else handle
    t0 = _time.perf_counter()
    with RunFile(str(path)) as rf:
        if not rf.finished:
            raise ValueError(f"{path}: the run is not finished (granfail resume continues it)")
        shared, handed = (group.shared, group.handed_out) if group is not None else (0, 0)
        rep = _Analysis(rf, options, comm=comm, progress=progress, group=group, interrupt=interrupt).run()
    rep.wall_time = _time.perf_counter() - t0
    if group is not None:
        rep.group_ranks = group.comm.Get_size()
        rep.solver_ranks = rep.group_ranks if group.work == "solves" else 1
        rep.group_probes, rep.helper_probes = group.shared - shared, group.handed_out - handed
    elif comm is not None:
        rep.solver_ranks = mpi_comm(comm).Get_size()
    if not (rep.group_probes or rep.helper_probes):
        # the rest of rank 0's wall time: the replay, onset, classification, circuits (with probes
        # made elsewhere the parts add up to more than this rank's wall time, and there is no rest)
        rep.costs["replay_and_rest"] = rep.wall_time - sum(rep.costs.values())
    return rep
