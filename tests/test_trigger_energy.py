"""Growth-rate fits of the kinetic energy during failure (Sec. V G 1, Table V).

Accuracy bounds: ln E is a straight line plus independent Gaussian noise of
known standard deviation SIGMA, so the least-squares slope on samples t_k has
standard error SIGMA / sqrt(sum (t_k - mean t)^2). The fits must land within
5 such standard errors (computed from the times of the window each fit
returns, not from the fit's own residuals). Choosing the window by the size
of its residuals (best fit) does not bias the slope, because for Gaussian
noise the residuals of a line fit are independent of its slope; the windows
of the total fit are picked by single threshold crossings, which moves an
end point by one sample at most.
"""
import math

import numpy as np
import pytest

from granfail.trigger import GrowthFit, best_fit, fit_exponential, total_fit

DT = 0.01
SIGMA = 0.05
BETA = 12.0
T0 = 20.0          # trigger time: the exponential rise starts here
BG = 1e-10


def series(rise=1.5, after="plateau", sigma=SIGMA, seed=0, beta=BETA, t_end=25.0):
    """Slowly drifting quasi-static background, exponential rise from T0 for
    ``rise`` time units, then a plateau or a fast decay; log-normal noise."""
    t = np.arange(0.0, t_end, DT)
    base = BG * (1 + 0.01 * t)                    # the quasi-static background drifts slowly
    b0 = BG * (1 + 0.01 * T0)
    ln = np.log(base)
    up = (t >= T0) & (t <= T0 + rise)
    ln[up] = math.log(b0) + beta * (t[up] - T0)
    top = math.log(b0) + beta * rise
    late = t > T0 + rise
    ln[late] = top if after == "plateau" else top - 60.0 * (t[late] - T0 - rise)
    rng = np.random.default_rng(seed)
    return t, np.exp(ln + sigma * rng.standard_normal(t.size))


def bound(fit: GrowthFit, t, sigma=SIGMA, n_se=5.0):
    tt = t[(t >= fit.t_from) & (t <= fit.t_to)]
    assert tt.size == fit.n_points
    return n_se * sigma / math.sqrt(np.sum((tt - tt.mean()) ** 2))


def test_total_fit_ends_at_trigger_plus_one_on_a_long_rise():
    t, e = series(rise=1.5)
    fit = total_fit(t, e, T0, drop_factor=math.exp(-8 * SIGMA))
    assert fit.method == "total"
    # starts where E has grown tenfold: ln 10 / beta after the trigger (noise: a few samples)
    assert abs(fit.t_from - (T0 + math.log(10) / BETA)) < 0.05
    assert abs(fit.t_to - (T0 + 1.0)) <= DT
    assert abs(fit.beta - BETA) < bound(fit, t)
    assert fit.r2 > 0.99 and 0.5 * SIGMA < fit.rms_residual < 1.5 * SIGMA


def test_total_fit_stops_at_the_first_decrease():
    t, e = series(rise=0.6, after="decay")
    fit = total_fit(t, e, T0, drop_factor=math.exp(-8 * SIGMA))
    assert abs(fit.t_to - (T0 + 0.6)) <= 3 * DT
    assert abs(fit.beta - BETA) < bound(fit, t)
    # literal rule on noise-free data: the window ends exactly at the peak
    t, e = series(rise=0.6, after="decay", sigma=0.0)
    fit = total_fit(t, e, T0)
    assert fit.t_to == pytest.approx(t[np.argmax(e)])
    assert fit.beta == pytest.approx(BETA, rel=1e-9) and fit.r2 == pytest.approx(1.0)


def test_literal_decrease_rule_is_cut_short_by_noise():
    # why drop_factor exists: with noise, the first decrease comes almost at once
    t, e = series(rise=1.5)
    literal = total_fit(t, e, T0)
    tolerant = total_fit(t, e, T0, drop_factor=math.exp(-8 * SIGMA))
    assert literal.n_points < tolerant.n_points / 2


def test_total_fit_parameters_move_the_window():
    t, e = series(rise=1.5)
    ref = total_fit(t, e, T0, drop_factor=math.exp(-8 * SIGMA))
    later = total_fit(t, e, T0, start_factor=100.0, drop_factor=math.exp(-8 * SIGMA))
    assert later.t_from - ref.t_from == pytest.approx(math.log(10) / BETA, abs=0.05)
    shorter = total_fit(t, e, T0, duration=0.5, drop_factor=math.exp(-8 * SIGMA))
    assert abs(shorter.t_to - (T0 + 0.5)) <= DT


def test_best_fit_finds_the_regular_part():
    # noise shrinks toward the end of the rise, as in the paper's late failure
    t, e = series(rise=1.5, sigma=0.0)
    rng = np.random.default_rng(1)
    sig = np.where(t < T0 + 0.7, 0.2, 0.01)
    e = e * np.exp(sig * rng.standard_normal(t.size))
    fit = best_fit(t, e, T0, drop_factor=math.exp(-8 * 0.2))
    assert fit.method == "best" and fit.n_points == 15
    assert fit.t_from >= T0 + 0.7 - 1e-9
    assert abs(fit.beta - BETA) < bound(fit, t, sigma=0.01)


def test_best_fit_on_uniform_noise_and_window_size():
    t, e = series(rise=1.5)
    for window in (15, 40):
        fit = best_fit(t, e, T0, window=window, drop_factor=math.exp(-8 * SIGMA))
        assert fit.n_points == window
        assert abs(fit.beta - BETA) < bound(fit, t)
        assert T0 <= fit.t_from and fit.t_to <= T0 + 1.0 + DT


def test_best_fit_region_must_exclude_the_plateau():
    t, e = series(rise=1.5, sigma=0.0)
    # a region reaching into the plateau: both a rising and a flat window are
    # perfect lines; the later (flat) one wins, which is why the default
    # region is the total-fit window
    fit = best_fit(t, e, region=(T0 + 1.0, T0 + 3.0))
    assert abs(fit.beta) < 1e-9
    fit = best_fit(t, e, T0)
    assert fit.beta == pytest.approx(BETA, rel=1e-9)
    # a window spanning the kink is not a straight line
    kink = fit_exponential(t, e, T0 + 1.4, T0 + 1.6)
    assert kink.r2 < 0.95


def test_fit_exponential_exact():
    t = np.linspace(0, 1, 11)
    fit = fit_exponential(t, 3.0 * np.exp(2.5 * t))
    assert fit.beta == pytest.approx(2.5) and fit.log_amplitude == pytest.approx(math.log(3.0))
    assert fit.beta_stderr == pytest.approx(0.0, abs=1e-9) and fit.n_points == 11
    with pytest.raises(Exception):
        fit.beta = 1.0  # frozen


def test_errors():
    t, e = series(rise=1.5)
    with pytest.raises(ValueError, match="positive"):
        total_fit(t, np.where(t > T0 + 0.5, 0.0, e), T0)
    with pytest.raises(ValueError, match="positive"):
        fit_exponential(t, -e)
    with pytest.raises(ValueError, match="never reaches"):
        total_fit(t, e, T0, start_factor=1e9)
    with pytest.raises(ValueError, match="outside"):
        total_fit(t, e, t[-1] + 1)
    with pytest.raises(ValueError, match="sample"):
        # the rise reaches 10x just before the window closes: too few points
        t0, e0 = series(rise=1.5, sigma=0.0)
        total_fit(t0, e0, T0, duration=math.log(10) / BETA + 1.5 * DT)
    with pytest.raises(ValueError, match="window"):
        best_fit(t, e, T0, window=500)
    with pytest.raises(ValueError, match="window"):
        best_fit(t, e, T0, window=2)
    with pytest.raises(ValueError, match="t_trigger"):
        best_fit(t, e)
    with pytest.raises(ValueError, match="increasing"):
        total_fit(t[::-1], e, T0)
    with pytest.raises(ValueError, match="shapes"):
        total_fit(t, e[:-1], T0)
    with pytest.raises(ValueError, match="drop_factor"):
        total_fit(t, e, T0, drop_factor=1.5)
