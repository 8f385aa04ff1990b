"""Building blocks of the trigger analysis (Sec. V of Welker & McNamara 2009).

* :mod:`.energy`: the growth rate beta of the kinetic energy during failure,
  the "total fit" and the "best fit" of Sec. V G 1 (Table V);
* :mod:`.onset`: where the kinetic energy starts its rise to failure, and the
  contact status change(s) that trigger it (Sec. IV intro, Sec. V D-E).
"""
from .energy import GrowthFit, best_fit, fit_exponential, total_fit
from .onset import Onset, OnsetCriterion, TriggerEvents, find_onset, failure_crossings, trigger_events

__all__ = ["GrowthFit", "best_fit", "fit_exponential", "total_fit",
           "Onset", "OnsetCriterion", "TriggerEvents", "find_onset", "failure_crossings", "trigger_events"]
