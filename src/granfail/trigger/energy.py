"""Growth rate of the kinetic energy during failure, E_kin ~ exp(beta t).

Sec. III F (Eq. 28, Table I) argues that failure is driven by terms of
d^2 E_kin/dt^2 proportional to E_kin, so the kinetic energy rises
exponentially; Sec. V G 1 measures the exponent beta in two ways (both rows
of Table V). Both fits here are ordinary least squares of ``ln E_kin``
against ``t`` on a window of consecutive samples, ``ln E = a + beta t``.

Total fit (Sec. V G 1, first paragraph; Table V, upper row)
    The window starts at the first sample at or after ``t_trigger`` where
    ``E_kin >= start_factor * E_kin(t_trigger)`` (the paper: 10) and ends at
    ``t_trigger + duration`` (the paper: 1 time unit) or where ``E_kin`` starts
    to decrease, whichever comes first. ``E_kin(t_trigger)`` is interpolated
    (linearly in ``ln E``) between the samples around ``t_trigger``. "Starts
    to decrease" is made precise as: the first sample ``k`` after the start
    with ``E[k] < drop_factor * max(E[start:k])``; the window then ends at
    that running maximum, the last point of the rise. ``drop_factor = 1``
    (default) is the paper's literal rule and suits simulation data, which
    are smooth; for noisy data choose ``drop_factor < 1`` (e.g.
    ``exp(-6 sigma)`` for a log-noise level sigma) so that noise does not end
    the window.

Best fit (Sec. V G 1, second paragraph; Table V, lower row)
    The paper fits 15 consecutive samples in the more regular late part of
    the rise, where the contributions to d^2 E_kin/dt^2 are almost constant.
    With only E_kin at hand, "almost constant" is taken to mean that
    ``ln E_kin`` is closest to a straight line: among all windows of
    ``window`` consecutive samples (default 15) inside a search region (by
    default the total-fit window), the best fit is the one with the smallest
    root-mean-square residual of its line; on a tie the later window wins
    (the paper looks toward the end of failure). The search must stay inside
    the exponential region: a plateau is a perfect straight line too.

Both return a :class:`GrowthFit`. Times and beta are in the units of the
series (the project's time unit is the paper's t-hat). Note that the number
of points of the best fit is a number of samples: its duration depends on
the sampling interval of the series.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["GrowthFit", "BetaFits", "total_fit", "best_fit", "fit_exponential"]

_MIN_POINTS = 3  # a line plus at least one degree of freedom for its error


@dataclass(frozen=True)
class GrowthFit:
    """An exponential fit ``E_kin = exp(log_amplitude + beta (t - t_from))``.

    ``n_points`` samples in ``[t_from, t_to]``; ``r2`` is the coefficient of
    determination of the fit of ``ln E_kin``; ``beta_stderr`` the usual
    least-squares standard error of the slope; ``rms_residual`` the
    root-mean-square residual in ``ln E_kin``; ``method`` is ``"total"``,
    ``"best"`` or ``"window"``.
    """

    beta: float
    t_from: float
    t_to: float
    n_points: int
    r2: float
    method: str
    beta_stderr: float
    log_amplitude: float
    rms_residual: float


@dataclass(frozen=True)
class BetaFits:
    """The total and the best fit of a failure's E_kin (Sec. V G 1), or why
    each could not be made (``*_error``); a fit neither made nor tried is
    None with an empty error."""

    total_fit: GrowthFit | None = None
    best_fit: GrowthFit | None = None
    total_error: str = ""
    best_error: str = ""

    def beta(self, name: str) -> float:
        """beta of ``"total_fit"`` or ``"best_fit"``; NaN without that fit."""
        fit = getattr(self, name)
        return math.nan if fit is None else fit.beta

    def to_dict(self) -> dict:
        """Each fit as its fields, or ``{"error": why}``; fits not tried are left out."""
        out = {}
        for name, error in (("total_fit", self.total_error), ("best_fit", self.best_error)):
            fit = getattr(self, name)
            if fit is not None:
                out[name] = asdict(fit)
            elif error:
                out[name] = {"error": error}
        return out


def _series(t, ekin):
    t = np.asarray(t, float)
    e = np.asarray(ekin, float)
    if t.ndim != 1 or e.shape != t.shape:
        raise ValueError(f"t and ekin must be 1-d arrays of one length, got shapes {t.shape} and {e.shape}")
    if t.size < _MIN_POINTS:
        raise ValueError(f"need at least {_MIN_POINTS} samples, got {t.size}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(e))):
        raise ValueError("t and ekin must be finite")
    if np.any(np.diff(t) <= 0):
        raise ValueError("t must be strictly increasing")
    return t, e


def _positive(e, where: str):
    if np.any(e <= 0):
        raise ValueError(f"E_kin must be positive {where} (ln E_kin is fitted); found {e.min():g}")


def _line(t, y):
    """OLS of y on t: (slope, intercept at t[0], slope stderr, r2, rms residual)."""
    n = t.size
    x = t - t[0]
    xm, ym = x.mean(), y.mean()
    sxx = float(np.sum((x - xm) ** 2))
    slope = float(np.sum((x - xm) * (y - ym)) / sxx)
    icpt = ym - slope * xm
    res = y - (icpt + slope * x)
    ssr = float(np.sum(res ** 2))
    sst = float(np.sum((y - ym) ** 2))
    r2 = 1.0 - ssr / sst if sst > 0 else 1.0
    return slope, float(icpt), math.sqrt(ssr / (n - 2) / sxx), r2, math.sqrt(ssr / n)


def _fit(t, e, method) -> GrowthFit:
    if t.size < _MIN_POINTS:
        raise ValueError(f"{method} fit: only {t.size} sample(s) in the window, need at least {_MIN_POINTS}")
    _positive(e, "in the fit window")
    beta, a, se, r2, rms = _line(t, np.log(e))
    return GrowthFit(beta=beta, t_from=float(t[0]), t_to=float(t[-1]), n_points=int(t.size), r2=r2,
                     method=method, beta_stderr=se, log_amplitude=a, rms_residual=rms)


def fit_exponential(t, ekin, t_from: float = -np.inf, t_to: float = np.inf) -> GrowthFit:
    """Plain fit of ``ln E_kin`` on the samples with ``t_from <= t <= t_to``."""
    t, e = _series(t, ekin)
    m = (t >= t_from) & (t <= t_to)
    return _fit(t[m], e[m], "window")


def _total_window(t, e, t_trigger, start_factor, duration, drop_factor):
    """Indices (first, last) of the total-fit window, see the module docstring."""
    if not (start_factor >= 1 and duration > 0 and 0 < drop_factor <= 1):
        raise ValueError(f"need start_factor >= 1, duration > 0, 0 < drop_factor <= 1; got "
                         f"{start_factor}, {duration}, {drop_factor}")
    if not t[0] <= t_trigger <= t[-1]:
        raise ValueError(f"t_trigger={t_trigger} is outside the series [{t[0]}, {t[-1]}]")
    k0 = int(np.searchsorted(t, t_trigger, side="right")) - 1     # sample at or before t_trigger
    k_end = int(np.searchsorted(t, t_trigger + duration, side="right")) - 1
    _positive(e[k0:k_end + 1], "between t_trigger and t_trigger + duration")
    if k0 + 1 < t.size and t[k0] < t_trigger:
        w = (t_trigger - t[k0]) / (t[k0 + 1] - t[k0])
        _positive(e[k0 + 1:k0 + 2], "just after t_trigger")
        e_trig = math.exp((1 - w) * math.log(e[k0]) + w * math.log(e[k0 + 1]))
    else:
        e_trig = float(e[k0])
    after = np.nonzero((t >= t_trigger) & (e >= start_factor * e_trig))[0]
    after = after[after <= k_end]
    if after.size == 0:
        raise ValueError(f"E_kin never reaches {start_factor:g} x E_kin(t_trigger) = {start_factor * e_trig:.3g} "
                         f"within {duration:g} after t_trigger")
    k1 = int(after[0])
    seg = e[k1:k_end + 1]
    runmax = np.maximum.accumulate(seg)
    drops = np.nonzero(seg[1:] < drop_factor * runmax[:-1])[0]
    if drops.size:
        # end at the running maximum just before the first drop: the top of the rise
        k_stop = k1 + int(np.argmax(seg[:drops[0] + 1]))
    else:
        k_stop = k_end
    return k1, k_stop


def total_fit(t, ekin, t_trigger: float, start_factor: float = 10.0, duration: float = 1.0,
              drop_factor: float = 1.0) -> GrowthFit:
    """The paper's "total fit" of Sec. V G 1 (rule in the module docstring).

    ``t``, ``ekin``: the sampled series (strictly increasing times);
    ``t_trigger``: the time of the triggering status change, in the same
    clock as ``t``. Raises ``ValueError`` for malformed series, a
    non-positive E_kin in the window, a rise that never reaches
    ``start_factor`` times E_kin(t_trigger) within ``duration``, or fewer
    than 3 samples in the window.
    """
    t, e = _series(t, ekin)
    k1, k2 = _total_window(t, e, float(t_trigger), start_factor, duration, drop_factor)
    return _fit(t[k1:k2 + 1], e[k1:k2 + 1], "total")


def best_fit(t, ekin, t_trigger: float | None = None, window: int = 15, region: tuple | None = None,
             start_factor: float = 10.0, duration: float = 1.0, drop_factor: float = 1.0) -> GrowthFit:
    """The "best fit" of Sec. V G 1 / Table V: the ``window`` consecutive
    samples whose ``ln E_kin`` is straightest (smallest RMS residual; ties to
    the later window), searched within ``region = (t_from, t_to)`` or, if
    ``region`` is None, within the total-fit window of ``t_trigger`` (the
    remaining arguments are those of :func:`total_fit`).
    """
    t, e = _series(t, ekin)
    if not (isinstance(window, (int, np.integer)) and window >= _MIN_POINTS):
        raise ValueError(f"window={window!r}: must be an integer >= {_MIN_POINTS}")
    if region is None:
        if t_trigger is None:
            raise ValueError("best_fit needs either t_trigger (to search the total-fit window) or region")
        k1, k2 = _total_window(t, e, float(t_trigger), start_factor, duration, drop_factor)
    else:
        lo, hi = region
        idx = np.nonzero((t >= lo) & (t <= hi))[0]
        if idx.size == 0:
            raise ValueError(f"region {region} contains no sample")
        k1, k2 = int(idx[0]), int(idx[-1])
    n = k2 - k1 + 1
    if n < window:
        raise ValueError(f"best fit: the search region holds {n} samples, fewer than window={window}")
    ts, es = t[k1:k2 + 1], e[k1:k2 + 1]
    _positive(es, "in the search region")
    # centred data keep the window sums below free of cancellation
    x, y = ts - ts.mean(), np.log(es)
    y = y - y.mean()

    def wsum(a):  # sums over every run of `window` consecutive samples
        c = np.concatenate([[0.0], np.cumsum(a)])
        return c[window:] - c[:-window]
    sx, sy, sxx, sxy, syy = wsum(x), wsum(y), wsum(x * x), wsum(x * y), wsum(y * y)
    vxx = sxx - sx * sx / window
    vxy = sxy - sx * sy / window
    vyy = syy - sy * sy / window
    ssr = np.maximum(vyy - vxy * vxy / vxx, 0.0)
    # the later of (numerically) equal windows: the paper looks toward the end of the rise
    best = int(np.nonzero(ssr <= ssr.min() * (1 + 1e-9) + 1e-300)[0][-1])
    return _fit(ts[best:best + window], es[best:best + window], "best")
