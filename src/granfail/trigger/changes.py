"""The status changes of a trigger (Sec. V E): one change as a record, the net change per contact
of a compound trigger, and the kinds of change and of trigger."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..dem.contacts import OPEN, STATUS_NAMES, STICKING, is_sliding

__all__ = ["StatusChange", "change_kind", "net_changes", "trigger_kind"]


def change_kind(old: int, new: int) -> str:
    """Sec. V E's kinds of status change: ``closing`` (open -> touching),
    ``opening`` (-> open), ``sliding`` (sticking -> sliding), ``sticking``
    (sliding -> sticking), ``reversal`` (sliding the other way)."""
    if old == OPEN:
        return "closing"
    if new == OPEN:
        return "opening"
    if old == STICKING and is_sliding(np.array([new]))[0]:
        return "sliding"
    if new == STICKING:
        return "sticking"
    return "reversal"


_STATUS_CODES = {name: code for code, name in STATUS_NAMES.items()}


def net_changes(changes: list) -> list:
    """One change per contact: the first old status and the last new one of
    each contact among ``changes`` (time order kept by first appearance);
    contacts that come back to where they were drop out. A grain that slides
    and then loses its contacts within the compound window has opened them."""
    first: dict = {}
    for c in changes:
        key = (c.i, c.j)
        if key not in first:
            first[key] = [c, c]
        else:
            first[key][1] = c
    out = []
    for a, b in first.values():
        if a.old == b.new and a is not b:
            continue
        out.append(StatusChange(i=a.i, j=a.j, old=a.old, new=b.new, t=b.t, step=b.step,
                                kind=change_kind(_STATUS_CODES[a.old], _STATUS_CODES[b.new])))
    return out


def trigger_kind(changes: list) -> str:
    """Sec. V E's classes of a trigger: the kind of its net changes when
    they all share one (``opening`` also when several contacts open), else
    ``compound`` (different kinds at once, as in Fig. 17)."""
    kinds = {c.kind for c in net_changes(changes)}
    if not kinds:
        return "none"
    return kinds.pop() if len(kinds) == 1 else "compound"


@dataclass(frozen=True)
class StatusChange:
    """One contact status change: grains ``i`` and ``j`` (``j = -(w + 1)``
    for wall ``w``), statuses by name, loading time ``t``, kernel ``step``."""

    i: int
    j: int
    old: str
    new: str
    t: float
    step: int
    kind: str
