"""The search for the second status change of an ambushed transition (Sec. V C).

When the packing is still stable just after the trigger, the rule for an
ambushed transition asks for a later change during the rise that brings a
null mode or an instability (:mod:`.classify`, rule 3). Small packings have
a handful of such changes and the first ``in_order`` (``max_later_changes``)
are examined one by one, in time order, each with its probes before and
after and the motion that follows (seven probes a change). Large packings
fail through a cascade of hundreds of changes, most of which leave the
packing stable; examining them all would cost thousands of probes.

So after the first ``in_order``, the rest are searched (``later_scan``
points):

1. **scan**: the state just after ``scan`` changes spread evenly over the
   rest, in time order (the last change before failure included), is
   probed until one is *unstable* by the Sec. V E measures
   (:func:`unstable`): a nontrivial null mode more than just after the
   trigger, or ``v_th k v_th < 0``, or ``v_th k_tot v_th < 0``;
2. **bisection** between that change and the last scanned stable one (or
   the start of the rest) for the first change after which the state is
   unstable: each step probes the state after the middle change;
3. that change is examined like the first ones (a :class:`LaterChange`),
   and the rule decides as for any other.

k changes by steps at status changes (and only slowly with the geometry
between them), so between a stable and an unstable state there is a change
after which the state turns unstable. When the states are stable up to
some change and unstable after it, the bisection finds that first one;
otherwise it finds some change at which the state turns unstable, which is
what the rule needs. A stable state at every scanned point ends the
search, and the reason says so: an unstable interval shorter than the
scan spacing can be missed.
Cost: at most ``scan + log2(rest / scan) + 8`` probes instead of seven
per change. What the search probed is kept in a :class:`LaterSearch`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .classify import finite
from .probe import Probe

__all__ = ["LaterSearch", "unstable", "later_changes"]


@dataclass
class LaterSearch:
    """What the search for the second change probed.

    ``in_order``: changes examined one by one; ``rest``: the later changes
    beyond them (up to failure); ``probed``: ``[event, unstable]`` of each
    scan or bisection probe, in the order they were made; ``found``: the
    event of the change the search handed to the rule (-1: none).
    """

    in_order: int = 0
    rest: int = 0
    probed: list = field(default_factory=list)
    found: int = -1

    def describe(self) -> str:
        """A clause for the classification's reason (empty when nothing beyond the first was searched)."""
        if not self.rest:
            return ""
        if not self.probed:
            return f"; {self.rest} later change(s) beyond those not searched"
        if self.found < 0:
            return (f"; of the {self.rest} later change(s) beyond those, the state after {len(self.probed)} "
                    "spread over them is stable at every one")
        return (f"; of the {self.rest} later change(s) beyond those, {len(self.probed)} probed (scan and "
                f"bisection) to event {self.found}, the first after which the state is unstable")


def unstable(p: Probe, reference: Probe) -> bool:
    """The state of ``p`` is unstable by the measures of Sec. V E: more nontrivial null modes than
    ``reference`` (the state just after the trigger), or ``v_th k v_th < 0`` (Eq. 20), or
    ``v_th k_tot v_th < 0`` (Eq. 24). A probe that could not be analysed is not unstable."""
    if not p.ok:
        return False
    if p.null_nontrivial is not None and reference.null_nontrivial is not None \
            and p.null_nontrivial > reference.null_nontrivial:
        return True
    return any(finite(x) and x < 0 for x in (p.vthkvth_over_vthvth, p.vthktotvth_over_vthvth))


def later_changes(order: list, examine, probe_after, reference: Probe, in_order: int, scan: int,
                  record: LaterSearch):
    """Generator of :class:`~granfail.trigger.classify.LaterChange` for the ambushed rule (module docstring).

    ``order``: the later events in time order; ``examine(k)``: the
    LaterChange of event k; ``probe_after(k)``: the Probe (with spectrum)
    of the state just after event k; ``reference``: the probe just after the
    trigger. ``record`` receives what was searched. The rule consumes the
    generator only until a change decides, so nothing beyond is probed.
    """
    record.in_order = min(in_order, len(order))
    for k in order[:in_order]:
        yield examine(k)
    rest = list(order[in_order:])
    record.rest = len(rest)
    if not rest or scan <= 0:
        return
    cache = {}

    def is_unstable(i):
        if i not in cache:
            cache[i] = unstable(probe_after(rest[i]), reference)
            record.probed.append([int(rest[i]), bool(cache[i])])
        return cache[i]

    lo, hi = -1, None
    for i in sorted({int(x) for x in np.linspace(0, len(rest) - 1, min(scan, len(rest))).round()}):
        if is_unstable(i):
            hi = i
            break
        lo = i
    if hi is None:
        return
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if is_unstable(mid):
            hi = mid
        else:
            lo = mid
    record.found = int(rest[hi])
    yield examine(rest[hi])

