"""Onset of the kinetic-energy rise to failure, and the status change(s) behind it.

The paper identifies each trigger by inspecting the data where the kinetic
energy begins to rise (Sec. V E, first paragraph; by Sec. IV intro a single
contact status change, at t_trigger, always precedes failure). This module
makes that step mechanical. Every threshold is a field of
:class:`OnsetCriterion`.

Onset (:func:`find_onset`), on a finely sampled series ``(t, E_kin)``:

1. *Failure and background.* The background is the median of E_kin over
   ``baseline_window`` time units ending ``baseline_gap`` before the
   failure time ``t_failure``; ``t_failure`` is the first sample after that
   window with ``E_kin > ke_factor * background``. The fields carry the
   names of the loading protocol's
   :class:`~granfail.dem.failure.FailureCriterion` and its defaults: the
   same factor and window, and twice its ``baseline_gap``, because the
   streaming detector refreshes its baseline every ``baseline_gap``, so at a
   crossing its window ends between one and two gaps earlier; the search
   after the run takes the earlier end.
   The two depend on each other, so they are found as a fixed point: start
   from a reference time (the ``t_failure`` hint if given, else the time of
   the largest E_kin), take the background before it, find the first
   crossing, and repeat with the window placed before that crossing until it
   no longer moves. No crossing -> status ``"no-failure"``.
2. *Back to the background.* Walking back from ``t_failure``, ``t_cross`` is
   the last sample with ``E_kin <= background_factor * background``: the rise
   after it is uninterrupted, so a bump that came back to the background
   earlier (a stiffness transition, Sec. IV E, Fig. 8) is left behind. The
   walk does not go further back than the end of the background window; if
   E_kin stays above the level over the whole gap, status ``"no-return"``;
   with ``max_baseline_gap`` set (0: not), the gap is then doubled (the
   background window moves back with it) and steps 1-2 are redone, up to
   that gap: a large packing creeps into failure over several time units,
   its E_kin rising slowly and unevenly before the exponential phase
   (N = 512: from about 1e-8 to 1e-6 over 4 time units), so the rise to
   failure starts before the default gap. The gap is widened the same way
   when step 1 finds no crossing ("no-failure") because the creep has
   raised the background itself (N = 4096: a background of 2e-4 from the
   last 2 time units of the window, where E_kin was already rising, against
   1.7e-5 before them; no sample reached 100 times it). The gap used is the
   ``baseline_gap`` of the Onset's criterion.
3. *Start of the rise.* From ``t_cross`` the walk continues back over the
   samples that still rise at a logarithmic rate of at least ``rise_rate``
   per time unit; where the rise stops is ``t_onset``. On smooth simulation
   data this is the last quiet sample before the triggering change (the
   quasi-static background drifts far slower than ``rise_rate``); on noisy
   data it lands anywhere from a few samples before the true start (noise
   has rising steps too) up to ``t_cross``. ``rise_rate=inf``
   disables the step (``t_onset = t_cross``).

An ambushed transition (Sec. V C, Fig. 15) starts with a slow, oscillating
rise after a first status change, and a second change starts the
exponential growth. Which one the onset finds depends on the oscillation: if
its minima come back to ``background_factor * background``, the onset is at
the second change; if it stays above that level, the onset is at the start
of the oscillation, i.e. the first change, which is what the paper calls
t_trigger in Fig. 15. Raising ``background_factor`` above the oscillation
moves the onset to the second change.

Trigger (:func:`trigger_events`): the last status change at or before
``t_rise + lag``, where ``t_rise`` is the first rising sample after
``t_onset``. E_kin cannot respond before the change that starts the rise,
so on smooth data the trigger lies before ``t_rise`` and ``lag = 0``
(default) is right; changes after ``t_rise`` belong to the failure itself
(in a run of the project, N = 32, a contact sliding 0.04 after the start of
the rise would otherwise be taken). On noisy data the walk of step 3 may
stop a few samples early; a ``lag`` of a few sampling intervals allows for
that. The compound trigger (Sec. V D, Fig. 17) is every change
within ``compound_window`` before the trigger, the trigger included. Event
times must be on the clock of the series (the event log of a run counts
from the start of the simulation, the loading series from the start of
loading: subtract the loading start time).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from ..dem.failure import FailureCriterion
from ..params import ParameterError, check_int, check_real

__all__ = ["OnsetCriterion", "Onset", "TriggerEvents", "find_onset", "trigger_events", "failure_crossings"]


@dataclass(frozen=True)
class OnsetCriterion:
    """All thresholds of the onset and trigger search (module docstring).

    Times are in the units of the series. The defaults suit the project's
    runs (t-hat units, E_kin rising ~e^(10..20 t) at failure, samples every
    0.01-0.05).
    """

    ke_factor: float = FailureCriterion.ke_factor
    baseline_window: float = FailureCriterion.baseline_window
    baseline_gap: float = 2 * FailureCriterion.baseline_gap
    background_factor: float = 2.0
    rise_rate: float = 2.0
    min_baseline_points: int = 5
    max_baseline_gap: float = 0.0
    lag: float = 0.0
    compound_window: float = 0.05
    max_iterations: int = 20

    def __post_init__(self):
        for k in ("baseline_window", "baseline_gap"):
            check_real(k, getattr(self, k), positive=True)
        # rise_rate may be inf (no walk back over the rise, module docstring)
        if not (isinstance(self.rise_rate, (int, float)) and not isinstance(self.rise_rate, bool)
                and self.rise_rate > 0):
            raise ParameterError(f"rise_rate={self.rise_rate!r}: must be a positive number (inf allowed)")
        for k in ("lag", "compound_window"):
            check_real(k, getattr(self, k), positive=True, allow_zero=True)
        if not self.background_factor >= 1:
            raise ValueError(f"background_factor={self.background_factor!r}: must be >= 1")
        if not (math.isfinite(self.ke_factor) and self.ke_factor > self.background_factor):
            raise ValueError(f"ke_factor={self.ke_factor!r}: must be finite and > background_factor")
        for k in ("min_baseline_points", "max_iterations"):
            check_int(k, getattr(self, k), minimum=1)
        check_real("max_baseline_gap", self.max_baseline_gap, positive=True, allow_zero=True)


@dataclass(frozen=True)
class Onset:
    """Result of :func:`find_onset`.

    ``status`` is ``"ok"``, ``"no-failure"`` (E_kin never exceeds
    ``ke_factor`` times the background; ``t_failure``, ``t_cross`` and
    ``t_onset`` are NaN) or ``"no-return"`` (the rise does not come back to
    the background within ``baseline_gap`` before ``t_failure``;
    ``t_cross``, ``t_onset`` and ``t_rise`` are NaN). ``t_rise`` is the
    sample just after ``t_onset``, the first of the rise. ``rise_factor`` is the largest
    E_kin over the background, ``t_peak`` its time; ``index_*`` are sample
    indices (-1 when undefined).
    """

    status: str
    t_onset: float
    t_rise: float
    t_cross: float
    t_failure: float
    background: float
    rise_factor: float
    t_peak: float
    index_onset: int
    index_rise: int
    index_cross: int
    index_failure: int
    criterion: OnsetCriterion = field(repr=False)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_dict(self) -> dict:
        """Plain dict, the criterion as a nested dict."""
        return asdict(self)


@dataclass(frozen=True)
class TriggerEvents:
    """Result of :func:`trigger_events`; indices refer to the event arrays.

    ``status`` is ``"ok"``, ``"no-onset"`` (the onset itself was not found)
    or ``"no-event-before-onset"``. ``index`` is the trigger (-1 if none),
    ``compound`` the changes within ``compound_window`` before it, in time
    order, the trigger last; ``delay = t_rise - t_trigger`` (>= -lag), the
    time from the trigger to the first rising sample: a delay of many
    sampling intervals means no change came right before the rise, a case to
    inspect by hand.
    """

    status: str
    index: int
    t_trigger: float
    compound: tuple
    delay: float

    @property
    def is_compound(self) -> bool:
        return len(self.compound) > 1


def _series(t, ekin):
    t = np.asarray(t, float)
    e = np.asarray(ekin, float)
    if t.ndim != 1 or e.shape != t.shape:
        raise ValueError(f"t and ekin must be 1-d arrays of one length, got shapes {t.shape} and {e.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(e))):
        raise ValueError("t and ekin must be finite")
    if np.any(np.diff(t) <= 0):
        raise ValueError("t must be strictly increasing")
    if np.any(e < 0):
        raise ValueError("E_kin must be non-negative")
    return t, e


def _background(t, e, t_ref, c: OnsetCriterion):
    """(median, index of the first sample after the window) for a window ending gap before t_ref.

    The median is over samples: where the trigger analysis joins a replay 25 times denser (from
    4 before failure) to the run's series, the last stretch of the window weighs most, so the
    background is the level E_kin has just before the gap. That is what a rise to failure starts
    from after a small bump that has not quite decayed (N = 16); a creep that is itself the
    start of failure raises it too, which the widening of the gap (module docstring, step 2)
    takes care of."""
    hi = t_ref - c.baseline_gap
    sel = np.nonzero((t >= hi - c.baseline_window) & (t <= hi))[0]
    if sel.size < c.min_baseline_points:
        raise ValueError(f"only {sel.size} sample(s) in the background window "
                         f"[{hi - c.baseline_window:g}, {hi:g}]; need {c.min_baseline_points} "
                         "(series too short before the failure, or window too small)")
    return float(np.median(e[sel])), int(sel[-1]) + 1


def find_onset(t, ekin, criterion: OnsetCriterion = OnsetCriterion(), t_failure: float | None = None,
               t_max: float | None = None) -> Onset:
    """Onset of the kinetic-energy rise to failure (algorithm in the module docstring).

    ``t_failure``: optional hint where failure is (e.g. the loading
    protocol's failure time); without it the largest E_kin marks it.
    ``t_max``: ignore samples after this time (later failures of a
    staircase, Sec. V H). Raises ``ValueError`` only for malformed input or
    a series too short to measure a background.
    """
    t, e = _series(t, ekin)
    if t_max is not None:
        keep = t <= t_max
        t, e = t[keep], e[keep]
    if t.size == 0:
        raise ValueError("empty series")
    c = criterion
    while True:  # step 2's widening of the gap
        o = _onset(t, e, c, t_failure)
        wider = 2 * c.baseline_gap
        if o.status not in ("no-return", "no-failure") or wider > criterion.max_baseline_gap:
            return o
        c = replace(c, baseline_gap=wider)


def _onset(t, e, c: OnsetCriterion, t_failure: float | None) -> Onset:
    """Steps 1-3 of the module docstring for one background gap."""
    k_peak = int(np.argmax(e))
    t_ref = float(t_failure) if t_failure is not None else float(t[k_peak])
    nan = float("nan")

    def result(status, bg, k_on=-1, k_cross=-1, k_f=-1):
        tt = lambda k: float(t[k]) if k >= 0 else nan  # noqa: E731
        k_rise = k_on + 1 if k_on >= 0 else -1
        return Onset(status=status, t_onset=tt(k_on), t_rise=tt(k_rise), t_cross=tt(k_cross), t_failure=tt(k_f),
                     background=bg, rise_factor=float(e[k_peak] / bg) if bg > 0 else math.inf,
                     t_peak=float(t[k_peak]), index_onset=k_on, index_rise=k_rise, index_cross=k_cross,
                     index_failure=k_f, criterion=c)

    # 1. fixed point of (background before t_failure, first crossing after that background)
    k_f = -1
    for _ in range(c.max_iterations):
        bg, k_after = _background(t, e, t_ref, c)
        above = np.nonzero(e[k_after:] > c.ke_factor * bg)[0]
        if above.size == 0:
            return result("no-failure", bg)
        k_new = k_after + int(above[0])
        if k_new == k_f:
            break
        k_f, t_ref = k_new, float(t[k_new])
    # 2. last sample back at the background, not before the background window
    quiet = np.nonzero(e[k_after:k_f] <= c.background_factor * bg)[0]
    if quiet.size == 0:
        return result("no-return", bg, k_f=k_f)
    k_cross = k_after + int(quiet[-1])
    # 3. back over the steps that still rise at rate >= rise_rate
    k_on = k_cross
    while k_on > k_after and e[k_on] > e[k_on - 1] * math.exp(min(c.rise_rate * (t[k_on] - t[k_on - 1]), 700.0)):
        k_on -= 1
    return result("ok", bg, k_on=k_on, k_cross=k_cross, k_f=k_f)


def trigger_events(onset: Onset, event_times, criterion: OnsetCriterion | None = None) -> TriggerEvents:
    """The triggering status change of ``onset`` and its compound (module
    docstring). ``event_times``: the times of all status changes (any order,
    on the clock of the series); ``criterion`` defaults to the onset's own.
    """
    c = onset.criterion if criterion is None else criterion
    te = np.asarray(event_times, float).reshape(-1)
    if not np.all(np.isfinite(te)):
        raise ValueError("event_times must be finite")
    nan = float("nan")
    if not onset.ok:
        return TriggerEvents(status="no-onset", index=-1, t_trigger=nan, compound=(), delay=nan)
    cand = np.nonzero(te <= onset.t_rise + c.lag)[0]
    if cand.size == 0:
        return TriggerEvents(status="no-event-before-onset", index=-1, t_trigger=nan, compound=(), delay=nan)
    # the latest candidate; among simultaneous ones the last logged
    t_trig = float(te[cand].max())
    index = int(cand[te[cand] == t_trig][-1])
    comp = np.nonzero((te >= t_trig - c.compound_window) & (te <= t_trig))[0]
    comp = comp[comp != index]
    comp = comp[np.lexsort((comp, te[comp]))]
    return TriggerEvents(status="ok", index=index, t_trigger=t_trig, compound=tuple(int(k) for k in comp) + (index,),
                         delay=onset.t_rise - t_trig)


def failure_crossings(t, ekin, criterion: OnsetCriterion = OnsetCriterion()) -> np.ndarray:
    """Indices of the samples at which E_kin exceeds ``ke_factor`` times
    the median over the background window before them (``baseline_window``
    ending ``baseline_gap`` earlier), in time order. This is the crossing
    of step 1 of :func:`find_onset` found from the past rather than from a
    hint: a failure that starts with a staircase of bumps raises the later
    background, and a fixed point started from a late hint can then miss the
    first crossing. Meant for the run's coarse series.
    """
    c = criterion
    t, e = _series(t, ekin)
    # every sample's window [t_k - gap - window, t_k - gap] as index ranges
    lo = np.searchsorted(t, t - c.baseline_gap - c.baseline_window, side="left")
    hi = np.searchsorted(t, t - c.baseline_gap, side="right")
    ok = (hi - lo) >= c.min_baseline_points
    # the window's median is at least the smallest E_kin before it, so only
    # samples above ke_factor times that running minimum can cross
    ok &= e > c.ke_factor * np.minimum.accumulate(e)
    hits = [k for k in np.nonzero(ok)[0] if e[k] > c.ke_factor * float(np.median(e[lo[k]:hi[k]]))]
    return np.array(hits, dtype=np.int64)
