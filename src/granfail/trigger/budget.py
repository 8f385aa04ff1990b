"""The energy budget of failure: Eq. 28 over the exponential rise (Sec. V G, Table V).

Each :class:`~granfail.trigger.probe.Probe` carries the four terms of
Eq. 28 at its state. Over the window of a fit of E_kin ~ exp(beta t)
(:mod:`.energy`), the observed second derivative is ``beta^2 E_kin``; the
relative contribution of a term is its value over ``beta_obs^2 E`` in
percent, averaged over the probes in the window (Table V; the "Sum" column
is the sum of the four, which is 100 only if Eq. 28 explains the observed
curvature exactly). ``E`` is the kinetic energy on the DOFs of k (rattlers
excluded, walls included), the energy the theory speaks of.

The theoretical growth rate (Sec. V G 1, "a prediction of beta can be
obtained from Eq. (28)"): for ``E ~ exp(beta t)``, ``d2E/dt2 = beta^2 E``,
so ``beta_theory = sqrt(<Eq. 28 / E>)`` over the same window (NaN when the
mean is not positive).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .energy import GrowthFit

__all__ = ["Contributions", "contributions", "TERMS"]

#: the four terms of Eq. 28, with the sign they enter it
TERMS = ("imbalance", "load", "vkv", "geometric")


@dataclass(frozen=True)
class Contributions:
    """Mean relative contributions (percent) of the terms of Eq. 28 over one
    fit window; ``vkv`` is the contribution of ``-vkv``. ``beta_theory`` is
    from Eq. 28 over the same probes; ``n_probes`` how many states entered."""

    imbalance: float
    load: float
    vkv: float
    geometric: float
    sum: float
    beta_theory: float
    beta_observed: float
    n_probes: int

    def to_dict(self) -> dict:
        return asdict(self)


def _term(p, name: str) -> float:
    return -p.vkv if name == "vkv" else getattr(p, name)


def contributions(probes: list, fit: GrowthFit | None) -> Contributions | None:
    """Table V's row for one fit window; None without a fit or a usable probe."""
    if fit is None or not math.isfinite(fit.beta):
        return None
    sel = [p for p in probes if p.ok and fit.t_from - 1e-12 <= p.time <= fit.t_to + 1e-12
           and math.isfinite(p.eq28) and p.ekin_dofs > 0]
    if not sel:
        return None
    b2 = fit.beta * fit.beta
    rel = {k: float(np.mean([_term(p, k) / (b2 * p.ekin_dofs) for p in sel])) * 100.0 for k in TERMS}
    ratio = float(np.mean([p.eq28 / p.ekin_dofs for p in sel]))
    return Contributions(**rel, sum=float(sum(rel.values())),
                         beta_theory=math.sqrt(ratio) if ratio > 0 else math.nan,
                         beta_observed=float(fit.beta), n_probes=len(sel))
