"""granfail.trigger.later: the search for the second change of an ambushed
transition on synthetic probes (which changes are probed, that the
bisection finds the first unstable state, that nothing beyond the deciding
change is probed) and through classify."""
import math

import pytest

from granfail.trigger.classify import ClassifyCriterion, LaterChange, classify
from granfail.trigger.later import LaterSearch, later_changes, unstable
from granfail.trigger.probe import Probe


def P(**kw):
    base = dict(time=0.0, step=0, vthkvth_over_vthvth=1.0, vthktotvth_over_vthvth=0.9, vkv_over_vv=1.0,
                vktotv_over_vv=0.9, null_nontrivial=0, null_total=2)
    base.update(kw)
    return Probe(**base)


STABLE, UNSTABLE = P(), P(vthkvth_over_vthvth=0.5, vthktotvth_over_vthvth=-0.2)


class Packing:
    """Events 0 .. n-1 in time order; the state after event k is unstable where ``bad(k)``."""

    def __init__(self, n, bad):
        self.order, self.bad = list(range(100, 100 + n)), bad
        self.after_probes, self.examined = [], []

    def probe_after(self, k):
        self.after_probes.append(k)
        return UNSTABLE if self.bad(k - 100) else STABLE

    def examine(self, k):
        self.examined.append(k)
        bad = self.bad(k - 100)
        return LaterChange(event=k, before=STABLE, after=UNSTABLE if bad else STABLE,
                           during=[P(vktotv_over_vv=-0.1) if bad else P()] * 5, overlaps=[0.0] * 5, early_rate=1.0)

    def run(self, in_order=3, scan=8):
        rec = LaterSearch()
        out = list(later_changes(self.order, self.examine, self.probe_after, STABLE, in_order, scan, rec))
        return out, rec


@pytest.mark.parametrize("first", [3, 4, 57, 58, 98, 99])
def test_bisection_finds_the_first_unstable_state(first):
    pk = Packing(100, lambda i: i >= first)
    out, rec = pk.run()
    assert [lc.event for lc in out[:3]] == [100, 101, 102]     # the first three one by one
    assert out[-1].event == 100 + first and rec.found == 100 + first
    assert rec.in_order == 3 and rec.rest == 97
    # at most the 8 scan points and a bisection of the gap between two of them
    assert len(pk.after_probes) <= 8 + math.ceil(math.log2(97 / 7)) + 1
    assert all(u == pk.bad(e - 100) for e, u in rec.probed)
    assert "the first after which the state is unstable" in rec.describe()


def test_stable_everywhere_ends_the_search_after_the_scan():
    pk = Packing(100, lambda i: False)
    out, rec = pk.run()
    assert [lc.event for lc in out] == [100, 101, 102] and rec.found == -1
    assert len(pk.after_probes) == 8 and pk.after_probes[-1] == 199    # the last change before failure scanned
    assert "stable at every one" in rec.describe()


def test_few_changes_are_all_examined_in_order_and_nothing_is_searched():
    pk = Packing(5, lambda i: i == 4)
    out, rec = pk.run(in_order=40)
    assert [lc.event for lc in out] == [100, 101, 102, 103, 104] and pk.after_probes == []
    assert rec.rest == 0 and rec.describe() == ""


def test_scan_zero_keeps_the_old_cap():
    pk = Packing(100, lambda i: i >= 50)
    out, rec = pk.run(scan=0)
    assert len(out) == 3 and pk.after_probes == [] and "not searched" in rec.describe()


def test_the_rule_stops_the_search_at_the_change_that_decides():
    """Through classify: the third in-order change decides, so the rest is never probed; and an
    unstable state found by the bisection makes the packing ambushed with that change second."""
    stable_after = P(vthkvth_over_vthvth=0.3, vthktotvth_over_vthvth=0.2)
    pk = Packing(100, lambda i: i >= 2)
    rec = LaterSearch()
    gen = later_changes(pk.order, pk.examine, pk.probe_after, stable_after, 3, 8, rec)
    c = classify(P(), stable_after, [P()], [], gen, exponential_rate=10.0)
    assert c.mechanism == "ambushed" and c.second_event == 102 and pk.after_probes == []
    pk = Packing(300, lambda i: i >= 211)
    rec = LaterSearch()
    gen = later_changes(pk.order, pk.examine, pk.probe_after, stable_after, 40, 8, rec)
    c = classify(P(), stable_after, [P()], [], gen, exponential_rate=10.0)
    assert c.mechanism == "ambushed" and c.second_event == 311 == rec.found
    assert pk.examined == list(range(100, 140)) + [311]


def test_unstable_measures():
    ref = P(null_nontrivial=1)
    assert not unstable(P(null_nontrivial=1), ref) and unstable(P(null_nontrivial=2), ref)
    assert unstable(P(vthkvth_over_vthvth=-1e-3), ref) and unstable(P(vthktotvth_over_vthvth=-1.0), ref)
    assert not unstable(P(vthkvth_over_vthvth=math.nan, vthktotvth_over_vthvth=math.nan), ref)
    assert not unstable(P(ok=False, why="no contacts", vthkvth_over_vthvth=-1.0), ref)


def test_later_scan_is_validated():
    from granfail.params import ParameterError
    with pytest.raises(ParameterError, match="later_scan"):
        ClassifyCriterion(later_scan=-1)
