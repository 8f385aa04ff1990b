"""The choices of the trigger analysis (:class:`TriggerOptions`) and its interruption.

Every threshold of :mod:`granfail.trigger.analysis` is a field here or of
the criteria it holds (:class:`~granfail.trigger.onset.OnsetCriterion`,
:class:`~granfail.trigger.classify.ClassifyCriterion`).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

from ..params import ParameterError, check_int, check_real
from ..dem.protocols import Interrupted
from .classify import ClassifyCriterion
from .onset import OnsetCriterion
from .probe import PROBE_LAPACK_MAX_DOFS

__all__ = ["TriggerOptions", "TriggerInterrupted"]


class TriggerInterrupted(Interrupted):
    """The trigger analysis was asked to stop (between two probes); nothing was written, and a rerun
    does it whole (it has no checkpoint: it costs less than the DEM run it analyses)."""


@dataclass(frozen=True)
class TriggerOptions:
    """Every choice of the trigger analysis (module docstring for their roles).

    Times are in time units of the run. ``fine_interval`` is rounded to a
    whole number of steps. ``best_window`` is the number of fine samples of
    the best fit (Sec. V G 1: 15). ``budget_points`` caps the probes per fit
    window (evenly spread over its samples). ``best_from``: the best fit is
    sought from this fraction of the total-fit window on. ``max_delay``: the longest
    time from the last status change to the start of the rise for that
    change to count as the trigger (about ten vibration periods of a
    contact); when the rise starts later, no change triggered it (the
    packing crept into it): ``t_trigger`` is then the onset itself, the kind
    ``none``, and the probes before and after are the state at the onset.
    ``staircase_window``: when E_kin never comes back to its background
    before the confirmed failure (a staircase of bumps keeps the packing
    vibrating), the onset of the largest rise within the strain's
    confirmation window is measured against the median of this many time
    units before it (0: no such second try). ``max_baseline_gap``: when
    that and the slow-flow try find no onset either, the onset's gap is
    doubled up to this (:mod:`.onset`, step 2; a creep into failure longer
    than the gap, as large packings show; 0: no such try). ``burst_window``:
    when that finds no onset either, the same widening is tried once more
    with the background measured over this many time units instead of the
    criterion's ``baseline_window`` (0: no such try). Large packings slip
    in bursts that decay back to rest: in the last 80 time units before
    the failure of an N = 16384 packing (seed 10001) E_kin rose to 1e-3 and
    more in four bursts 8-16 units long, and was at rest (about 5e-6) only
    over the 10 units before the failure rose from there; every 20-unit
    window before it holds part of a burst, and its median lies above the
    level the failure starts from (:meth:`onset_tries`). ``dynamics``: find
    the growing modes of the frozen-status dynamics just before and after the
    trigger (:mod:`.dynamics`), the evidence of the large-packing classes of
    :mod:`.classify` (off: those classes cannot fire and their summary keys
    are null). ``approach_points``: the stability measures along the loading
    on at most this many of the run's snapshots from the loading start to
    just after the trigger (:mod:`.approach`; 0: none, else at least 2).
    """

    onset: OnsetCriterion = field(default_factory=OnsetCriterion)
    rules: ClassifyCriterion = field(default_factory=ClassifyCriterion)
    fine_interval: float = 0.002
    fine_before: float = 4.0
    fine_after: float = 2.0
    follow_interval: float = 0.02
    table_offset: float = 0.2
    series_before: float = 1.0
    series_after: float = 1.0
    series_interval: float = 0.05
    total_start_factor: float = 10.0
    total_duration: float = 1.0
    best_window: int = 15
    budget_points: int = 30
    lapack_max_dofs: int = PROBE_LAPACK_MAX_DOFS
    max_delay: float = 0.5
    staircase_window: float = 5.0
    best_from: float = 0.5
    max_baseline_gap: float = 16.0
    burst_window: float = 5.0
    dynamics: bool = True
    approach_points: int = 12

    def __post_init__(self):
        for k in ("fine_interval", "fine_before", "fine_after", "follow_interval", "table_offset",
                  "series_interval", "total_duration", "max_delay"):
            check_real(k, getattr(self, k), positive=True)
        for k in ("series_before", "series_after", "staircase_window", "best_from", "max_baseline_gap",
                  "burst_window"):
            check_real(k, getattr(self, k), positive=True, allow_zero=True)
        if not self.best_from < 1:
            raise ParameterError(f"best_from={self.best_from!r}: must be in [0, 1)")
        if not isinstance(self.dynamics, bool):
            raise ParameterError(f"dynamics={self.dynamics!r}: must be true or false")
        for k, lo in (("best_window", 3), ("budget_points", 1), ("lapack_max_dofs", 0), ("approach_points", 0)):
            check_int(k, getattr(self, k), minimum=lo)
        if self.approach_points == 1:
            raise ParameterError("approach_points=1: must be 0 (none) or at least 2 (the loading start and the trigger)")

    def onset_tries(self) -> list:
        """The onset criteria tried, in order, on the replayed window when
        the default finds no onset (and neither the staircase nor the
        slow-failure try does): ``[(name, OnsetCriterion)]``: ``"creep"``,
        the gap widened up to ``max_baseline_gap``; ``"bursts"``, the same
        with the background over ``burst_window`` (class docstring). A try
        whose option is 0 is left out."""
        out = []
        if self.max_baseline_gap > self.onset.baseline_gap:
            out.append(("creep", replace(self.onset, max_baseline_gap=self.max_baseline_gap)))
            if 0 < self.burst_window < self.onset.baseline_window:
                out.append(("bursts", replace(self.onset, baseline_window=self.burst_window,
                                              max_baseline_gap=self.max_baseline_gap)))
        return out

