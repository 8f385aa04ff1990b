"""Onset of the kinetic-energy rise and the trigger events (Sec. IV intro, Sec. V C-E)."""
import dataclasses
import math

import numpy as np
import pytest

from granfail.trigger import Onset, OnsetCriterion, find_onset, trigger_events

DT = 0.01
BG = 1e-10
BETA = 15.0
T_ON = 30.0
C = OnsetCriterion()
# on noisy series the walk back to the start of the rise can end a few samples
# early (background noise has rising steps too): allow 5 samples of lag
NOISY = dataclasses.replace(C, lag=5 * DT)


def background(t, sigma, seed):
    rng = np.random.default_rng(seed)
    # slow quasi-static drift, far below rise_rate
    return BG * (1 + 0.002 * t) * np.exp(sigma * rng.standard_normal(t.size))


def failure_series(sigma=0.1, seed=0, t_on=T_ON, beta=BETA, rise=0.9, t_end=40.0):
    """Background, then exp(beta (t - t_on)) for ``rise``, then a fast decay."""
    t = np.arange(0.0, t_end, DT)
    g = np.where(t < t_on, 0.0, beta * np.minimum(t - t_on, rise) - 30.0 * np.maximum(t - t_on - rise, 0.0))
    return t, background(t, sigma, seed) * np.exp(g)


def test_onset_of_a_clean_rise_is_exact():
    t, e = failure_series(sigma=0.0)
    o = find_onset(t, e)
    assert o.ok and o.t_onset == pytest.approx(T_ON)
    b = BG * (1 + 0.002 * T_ON)
    # background: median of the 20 time units ending 2 before the failure
    assert o.background == pytest.approx(BG * (1 + 0.002 * (o.t_failure - 12.0)), rel=1e-3)
    assert o.t_failure == pytest.approx(T_ON + math.log(100) / BETA, abs=2 * DT)
    assert o.t_cross == pytest.approx(T_ON + math.log(2) / BETA, abs=2 * DT)
    assert o.rise_factor == pytest.approx(math.exp(BETA * 0.9) * b / o.background, rel=1e-2)
    assert o.index_onset < o.index_cross < o.index_failure


def test_onset_with_noise():
    for seed in range(5):
        t, e = failure_series(sigma=0.1, seed=seed)
        o = find_onset(t, e)
        assert o.ok
        # t_cross: the rise passes 2x background ln2/beta after its start (noise: a few samples)
        assert abs(o.t_cross - (T_ON + math.log(2) / BETA)) < 0.05
        # the walk back stops between a few samples before the start and t_cross
        assert T_ON - 0.1 <= o.t_onset <= o.t_cross


def test_bump_that_returns_to_background_is_left_behind():
    t, e = failure_series(sigma=0.05, seed=1)
    t_bump = 25.0
    s = np.clip(t - t_bump, 0, None)
    # a damped oscillation after a stiffness transition: up to ~5x background, gone in ~2 units
    e = e * (1 + 8 * np.exp(-s / 0.4) * np.sin(2 * np.pi * s / 0.3) ** 2 * (t >= t_bump))
    assert e[(t > 25) & (t < 26)].max() > 4 * BG
    o = find_onset(t, e, NOISY)
    assert o.ok and o.t_onset > 27.0 and abs(o.t_onset - T_ON) < 0.1
    ev = np.array([t_bump, T_ON - 0.005])
    tr = trigger_events(o, ev)
    assert tr.status == "ok" and tr.index == 1


def ambushed(dip_to_background: bool, sigma=0.03, seed=2):
    """First change at T1 starts a bounded oscillation; a second at T2 the exponential."""
    t1, t2 = 29.5, 30.0
    t = np.arange(0.0, 40.0, DT)
    e = background(t, sigma, seed)
    s = np.clip(t - t1, 0.0, None)
    osc = (t >= t1) & (t < t2)
    if dip_to_background:
        amp = 1 + 3 * np.sin(2 * np.pi * s / 0.25) ** 2          # minima back at the background
    else:
        # stays >= ~3x background, with a trough at t2 (else the rise would start at the trough before)
        amp = 1 + 4 * (1 - np.exp(-s / 0.03)) * (1 - 0.5 * np.cos(2 * np.pi * s / 0.25))
    e[osc] *= amp[osc]
    late = t >= t2
    level = 1.0 if dip_to_background else 1 + 2 * (1 - math.exp(-0.5 / 0.03))
    g = BETA * np.minimum(t - t2, 0.9) - 30 * np.maximum(t - t2 - 0.9, 0)
    e[late] *= level * np.exp(g[late])
    return t, e, np.array([t1, t2])


def test_ambushed_with_oscillation_back_to_background_starts_at_second_change():
    t, e, ev = ambushed(dip_to_background=True)
    o = find_onset(t, e, NOISY)
    assert o.ok and abs(o.t_onset - 30.0) < 0.1
    assert trigger_events(o, ev).index == 1


def test_ambushed_with_raised_oscillation_starts_at_first_change():
    # the onset is the start of the oscillation, the paper's t_trigger of Fig. 15
    t, e, ev = ambushed(dip_to_background=False)
    o = find_onset(t, e, NOISY)
    assert o.ok and 29.45 <= o.t_onset < 29.6
    assert trigger_events(o, ev).index == 0
    # with the "back at background" level above the oscillation: the second change
    o = find_onset(t, e, dataclasses.replace(NOISY, background_factor=8.0))
    assert o.ok and abs(o.t_onset - 30.0) < 0.1
    assert trigger_events(o, ev).index == 1


def test_no_failure():
    t, e = failure_series(rise=0.2)       # peaks at exp(3) = 20x only
    o = find_onset(t, e)
    assert o.status == "no-failure" and not o.ok and math.isnan(o.t_onset) and math.isnan(o.t_failure)
    assert 10 < o.rise_factor < 40
    tr = trigger_events(o, [29.0, 30.0])
    assert tr.status == "no-onset" and tr.index == -1 and tr.compound == ()
    # ke_factor is a threshold of the criterion too
    t, e = failure_series()
    assert find_onset(t, e).ok
    assert find_onset(t, e, dataclasses.replace(C, ke_factor=1e9)).status == "no-failure"


def test_slow_rise_never_returns_to_background_within_the_gap():
    # beta = 1: E stays above 2x background for ln(50) ~ 3.9 units before failure
    t, e = failure_series(beta=1.0, rise=8.0, t_end=45.0)
    o = find_onset(t, e)   # by default the gap is not widened
    assert o.status == "no-return" and math.isnan(o.t_onset) and not math.isnan(o.t_failure)
    for crit, gap in ((dataclasses.replace(C, baseline_gap=6.0), 6.0),
                      (dataclasses.replace(C, max_baseline_gap=16.0), 4.0)):
        # a gap of 6 given, or the default 2 doubled once (2 is too short, 4 is not)
        o = find_onset(t, e, crit)
        # the rise is slow (0.01 per sample against noise 0.1): the onset lies near t_cross
        assert o.ok and o.criterion.baseline_gap == gap
        assert T_ON - 0.1 <= o.t_onset <= o.t_cross <= T_ON + math.log(2) + 0.4
    # a rise longer than the widest gap (above 2x background for ln(50) / 0.5 ~ 7.8 units): no-return
    t, e = failure_series(beta=0.5, rise=20.0, t_end=60.0)
    o = find_onset(t, e, dataclasses.replace(C, max_baseline_gap=4.0))
    assert o.status == "no-return" and o.criterion.baseline_gap == 4.0


def test_a_quick_rise_keeps_the_default_gap():
    t, e = failure_series()
    o = find_onset(t, e, dataclasses.replace(C, max_baseline_gap=16.0))
    assert o.ok and o.criterion.baseline_gap == C.baseline_gap


def test_max_baseline_gap_is_validated():
    from granfail.params import ParameterError
    with pytest.raises((ParameterError, ValueError), match="max_baseline_gap"):
        OnsetCriterion(max_baseline_gap=-1.0)


def test_rise_rate_and_failure_hint():
    t, e = failure_series(sigma=0.0)
    o = find_onset(t, e, dataclasses.replace(C, rise_rate=math.inf))
    assert o.t_onset == o.t_cross > T_ON + 0.03
    # a staircase: a second, larger failure later; the hint or t_max picks the first
    t2, e2 = failure_series(sigma=0.0, t_on=36.0, rise=1.2, t_end=45.0)
    both = np.maximum(np.interp(t2, t, e, right=BG), e2)
    assert abs(find_onset(t2, both).t_onset - 36.0) < DT
    assert abs(find_onset(t2, both, t_failure=30.3).t_onset - T_ON) < DT
    assert abs(find_onset(t2, both, t_max=33.0).t_onset - T_ON) < DT


def test_trigger_selection():
    t, e = failure_series(sigma=0.0)
    o = find_onset(t, e)
    t_r = o.t_rise
    assert t_r == pytest.approx(o.t_onset + DT)
    # single: the last change at or before the first rising sample; later ones are part of the failure
    ev = np.array([12.0, t_r - 0.5, t_r - 0.002, t_r + 0.2, t_r + 0.3])
    tr = trigger_events(o, ev)
    assert tr.status == "ok" and tr.index == 2 and tr.compound == (2,) and not tr.is_compound
    assert tr.delay == pytest.approx(0.002)
    # compound: changes within compound_window before it, in time order; arrays in any order
    ev = np.array([t_r + 0.3, t_r - 0.03, t_r - 0.2, t_r - 0.001, t_r - 0.045])
    tr = trigger_events(o, ev)
    assert tr.index == 3 and tr.compound == (4, 1, 3) and tr.is_compound
    assert trigger_events(o, ev, dataclasses.replace(C, compound_window=0.035)).compound == (1, 3)
    # simultaneous changes (one step): both in the compound, the last logged is the trigger
    tr = trigger_events(o, np.array([t_r - 0.01, t_r - 0.01]))
    assert tr.index == 1 and tr.compound == (0, 1)
    # lag: a change shortly after the first rising sample counts only within the lag
    ev = np.array([t_r - 1.0, t_r + 0.03])
    assert trigger_events(o, ev).index == 0
    assert trigger_events(o, ev, dataclasses.replace(C, lag=0.05)).index == 1
    # nothing before the onset
    tr = trigger_events(o, np.array([t_r + 0.2, t_r + 1.0]))
    assert tr.status == "no-event-before-onset" and tr.index == -1 and math.isnan(tr.t_trigger)
    assert trigger_events(o, np.array([])).status == "no-event-before-onset"


def test_result_types_and_validation():
    t, e = failure_series()
    o = find_onset(t, e)
    assert isinstance(o, Onset) and o.criterion == C
    d = o.to_dict()
    assert d["status"] == "ok" and d["criterion"]["ke_factor"] == 100.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.t_onset = 0.0
    with pytest.raises(ValueError, match="background window"):
        find_onset(t[t > 29], e[t > 29])           # no sample 2 units before the failure
    with pytest.raises(ValueError, match="increasing"):
        find_onset(t[::-1], e)
    with pytest.raises(ValueError, match="non-negative"):
        find_onset(t, -e)
    with pytest.raises(ValueError, match="shapes"):
        find_onset(t, e[:-1])
    for bad in (dict(background_factor=0.5), dict(ke_factor=1.5), dict(lag=-1.0),
                dict(baseline_window=0.0), dict(min_baseline_points=0)):
        with pytest.raises(ValueError):
            dataclasses.replace(C, **bad)


def _bursts_then_failure(quiet=5e-6, rate=0.8, plateau=300):
    """A large packing's last 100 time units (the shape of N = 16384, seed 10001): coarse samples
    every 0.05 up to 96, the replay every 0.002 from there; E_kin at rest (``quiet``) but for two
    bursts to 1e-3 over [60, 68] and [72, 84] that decay within 2; at rest over [86, 93], then a
    creep into failure at ``rate`` per time unit (below the onset's rise_rate) up to ``plateau``
    times the rest level, from 100 on."""
    t = np.concatenate([np.arange(0.0, 96.0, 0.05), np.arange(96.0, 102.0, 0.002)])
    e = np.full(t.size, quiet)
    for a, b in ((60.0, 68.0), (72.0, 84.0)):
        e[(t >= a) & (t < b)] = 1e-3
        tail = (t >= b) & (t < b + 2.0)
        e[tail] = np.maximum(quiet, 1e-3 * np.exp(-(t[tail] - b) * math.log(1e-3 / quiet) / 2.0))
    rise = t >= 93.0
    e[rise] = quiet * np.exp(np.minimum(rate * (t[rise] - 93.0), math.log(plateau)))
    return t, e


def test_bursts_closer_than_the_baseline_window_are_tried_with_a_shorter_one():
    """Every background window of 20 before the failure holds part of a burst or the replay's dense
    creep, so neither the default nor the creep try (the gap widened to 16) finds a failure 100
    times above it. The third try of the analysis (TriggerOptions.onset_tries: the same widening
    against the median of burst_window = 5) measures the rest level and finds the onset where the
    creep leaves it (E_kin twice the rest level at 93 + ln 2 / 0.8 = 93.87)."""
    from granfail.trigger.options import TriggerOptions
    t, e = _bursts_then_failure()
    tries = TriggerOptions().onset_tries()
    assert [name for name, _ in tries] == ["creep", "bursts"]
    assert find_onset(t, e, TriggerOptions().onset, t_failure=100.0).status == "no-failure"
    creep = find_onset(t, e, tries[0][1], t_failure=100.0)
    assert not creep.ok and creep.criterion.baseline_gap == 16.0
    o = find_onset(t, e, tries[1][1], t_failure=100.0)
    assert o.ok and o.background == 5e-6 and o.criterion.baseline_window == 5.0, o
    assert 93.8 <= o.t_onset <= 93.9, o.t_onset
    # without the option the try is not made; a series that never fails stays "no-failure"
    assert [name for name, _ in TriggerOptions(burst_window=0.0).onset_tries()] == ["creep"]
    assert TriggerOptions(max_baseline_gap=0.0).onset_tries() == []
    flat = np.where(t >= 93.0, 5e-6, e)
    assert find_onset(t, flat, tries[1][1], t_failure=100.0).status == "no-failure"


def test_a_creep_that_raises_the_background_widens_the_gap():
    """The analysis joins the run's coarse series (every 0.05) to a replay 25 times denser from 4
    before failure. A creep above the quiet level there (10x, from 96 to 98) dominates the median
    of the default window [78, 98]: no sample reaches 100 times it. With max_baseline_gap, the
    gap is doubled as for a rise that does not come back, and the onset is found against the
    quiet level; without it, "no-failure" as before."""
    coarse = np.arange(0.0, 96.0, 0.05)
    fine = np.arange(96.0, 102.0, 0.002)
    t = np.concatenate([coarse, fine])
    e = np.full(t.size, 1e-6)
    e[(t >= 96.0) & (t < 98.0)] = 1e-5
    rise = t >= 99.0
    e[rise] = 1e-6 * np.exp(np.minimum(t[rise] - 99.0, 1.0) * math.log(500.0))   # up to 500x the quiet level
    window = (t >= 78.0) & (t <= 98.0)
    assert np.median(e[window]) == 1e-5                      # 1000 of the 1400 samples are the creep's
    o = find_onset(t, e, t_failure=100.0)
    assert o.status == "no-failure" and o.background == 1e-5
    o = find_onset(t, e, dataclasses.replace(C, max_baseline_gap=16.0), t_failure=100.0)
    assert o.ok and o.background == 1e-6 and o.criterion.baseline_gap == 4.0
    assert 98.9 <= o.t_onset <= 99.0 + 0.002
    # a series without a failure stays "no-failure" at every gap
    t2, e2 = failure_series(rise=0.2)
    o = find_onset(t2, e2, dataclasses.replace(C, max_baseline_gap=16.0))
    assert o.status == "no-failure" and o.criterion.baseline_gap == 16.0


def test_onset_criterion_shares_the_failure_criterion_names_and_defaults():
    """The search after the run and the streaming detector define failure alike:
    the same field names, factor and window, and twice the detector's gap (its
    baseline is refreshed every gap, so its window ends one to two gaps back)."""
    from granfail.dem.failure import FailureCriterion
    det, post = FailureCriterion(), OnsetCriterion()
    assert post.ke_factor == det.ke_factor
    assert post.baseline_window == det.baseline_window
    assert post.baseline_gap == 2 * det.baseline_gap
    shared = ({f.name for f in dataclasses.fields(FailureCriterion)}
              & {f.name for f in dataclasses.fields(OnsetCriterion)})
    assert shared == {"ke_factor", "baseline_window", "baseline_gap"}
