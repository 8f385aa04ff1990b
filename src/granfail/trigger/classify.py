"""Which mechanism a trigger sets off (Sec. V E, Fig. 18), from probes around it.

The rules work on :class:`~granfail.trigger.probe.Probe` objects only, so
they can be checked on constructed cases without a simulation:

``before``   the state just before the (first) status change of the trigger;
``after``    the state just after its (last) change;
``during``   states through the first ``follow_time`` after the trigger, with
             the overlap of their DEM velocity with the nontrivial null modes
             of ``after`` (``overlaps``, Fig. 13);
``later``    for each later status change during the rise (before failure),
             the probe just after it and the overlaps of the motion that
             follows with its new null modes.

Rules, in this order (every threshold is a field of :class:`ClassifyCriterion`):

1. **null_mode** (Sec. V B): the trigger raises the number of nontrivial
   null modes of k (``after.null_nontrivial > before.null_nontrivial``) and
   the motion follows the new modes: the largest overlap during
   ``follow_time`` reaches ``overlap_min``.
2. **instability** (Sec. V A, Eqs. 20, 24): just after the trigger
   ``v_th k v_th < 0``, or ``v_th k v_th > 0`` but ``v_th k_tot v_th < 0``
   (the geometric stiffness outweighs the mechanical one), and the DEM's
   motion follows: within ``follow_time`` the same form of the actual
   velocity (``vkv/vv``, resp. ``v k_tot v/vv``) becomes negative, or moves
   at least ``follow_fraction`` of the way from its value just after the
   trigger to the quasi-static prediction (the grains have inertia: their
   velocity turns toward the unstable direction over a few vibration
   periods, and later status changes may interrupt it). Also when both
   predictions are positive but the DEM velocity itself has
   ``v k_tot v < 0`` (Eq. 24 read for the actual motion) at a fraction
   ``follow_fraction`` or more of the ``during`` probes: the motion is
   unstable although the quasi-static velocity is not (a vibration of a
   nonsymmetric k makes single probes negative; persistence is asked).
3. **ambushed** (Sec. V C, Fig. 15): the packing is still stable just after
   the trigger (both forms positive, no new nontrivial null mode), the
   kinetic energy starts its rise slower than exponentially (its log-rate
   from the trigger to the second change is below ``slow_rise_factor``
   times the rate of the exponential phase that follows: with the default
   1, simply slower), and a later change during the rise satisfies rule 1
   or 2; that change is reported as the second event. The rate of the
   exponential phase is beta of the total fit (Sec. V G 1); where there is
   none (E_kin does not rise tenfold within 1 after the trigger: slow
   failures of large packings), the log-rate from the second change to the
   end of the rise searched (``LaterChange.late_rate``).
4. otherwise **unclassified**, with the reason, in words
   (:attr:`Classification.reason`) and as one of the codes of
   :data:`UNCLASSIFIED_BECAUSE` (:attr:`Classification.unclassified_because`).

Where a rule cannot be evaluated (a probe without contacts, no spectrum) it
does not fire; the reason lists what was missing.

The paper's own procedure (Sec. V E) is a second rule set on the same
probes, ``ClassifyCriterion.rule_set = "paper"``. Its tests:

* **strong instability**: ``v_th k v_th < 0`` just after the trigger and the
  DEM's ``vkv/vv`` converges to it within ``follow_time`` (it becomes
  negative, or moves ``follow_fraction`` of the way);
* **weak instability**: ``vcF > vkv > 0`` for the DEM velocity (in this
  project's signs ``v k_tot v < 0 < vkv``: the total stiffness is
  negative) at ``follow_fraction`` of the probes within ``follow_time``;
* **null mode**: the SVD count of nontrivial null modes of k rises at the
  trigger, and the mode agrees with the boundary and load conditions:
  ``vkv/vv`` of the DEM velocity and ``v_th k v_th / v_th v_th`` diverge
  (their relative difference reaches ``divergence_min`` within
  ``follow_time``: the grains move along the mode, which costs nothing,
  while v_th, which has no component along it, keeps its finite
  stiffness), or the motion lies along the mode (``v0 . v / |v0| |v| = 1``,
  read as an overlap of at least ``overlap_min``).

Sec. V E names the instability tests first. Taken literally
(``rule_set = "paper_literal"``: strong, weak, then null mode) the weak
test fires on every motion along a new null mode, since such a motion has
``vkv ~ 0`` and the geometric term, always destabilising, is what makes a
null-mode failure rise exponentially (Sec. V B, Fig. 14); the paper's
remark that a null mode followed by a weak instability counts as a null
mode says the same. So ``"paper"`` tests strong instability, then the
null mode, then weak instability. Both then try **ambushed** and leave the
rest **unclassified** as the project's rule set does, with their own tests
applied to the later change.

**Large-packing classes** (``dynamic_classes``, on by default; every rule set):
a packing the rules above leave unclassified is tested against the growing
modes of the frozen-status dynamics just after the trigger
(:mod:`granfail.trigger.dynamics`), divergence first:

5. **divergence**: ``M^-1 k_tot`` has a real negative eigenvalue (trivial
   motions and gear modes out) and the DEM motion follows the divergent
   modes: the largest overlap of its velocity with their span within
   ``follow_time`` reaches ``overlap_min``;
6. **flutter**: a complex pair of ``M^-1 k_tot`` grows faster than its
   damping (damped growth > 0) and the motion follows the span of the real
   and imaginary parts of those modes in the same sense.

The test is the null-mode rule's (the motion lies in the span of the modes
the state gives it), with the same thresholds, so no new number enters.
What the test says is recorded for every packing
(:attr:`Classification.dynamic_mechanism`), also where rules 1-4 decided.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..params import ParameterError, check_int, check_real
from .dynamics import DynamicProbe
from .probe import Probe

__all__ = ["MECHANISMS", "RULE_SETS", "UNCLASSIFIED_BECAUSE", "ClassifyCriterion", "DynamicEvidence", "LaterChange", "Classification",
           "classify", "dynamic_rule"]

MECHANISMS = ("instability", "null_mode", "ambushed", "divergence", "flutter", "unclassified")
#: the rule sets of :func:`classify`: the project's (module docstring, rules 1-4) and the paper's (Sec. V E)
RULE_SETS = ("project", "paper", "paper_literal")
#: why rules 1-4 (and 5-6, where they ran) leave a packing unclassified, one code each:
#: ``not_analysable``: a probe before or after the trigger has no usable state (no contacts, no spectrum);
#: ``unstable_not_followed``: the state just after the trigger is not stable (a new nontrivial null mode,
#: or a negative quasi-static form) but the motion follows none of it;
#: ``later_rise_fast``: stable after the trigger, a later change brings a null mode or an instability, but
#: E_kin does not rise slower than exponentially before it (rule 3's slow first rise fails);
#: ``later_rate_unmeasured``: the same, but the early rise rate could not be measured;
#: ``no_later_change``: stable after the trigger and none of the later changes examined brings a null mode
#: or an instability. The trigger analysis adds ``no_trigger`` for a run whose rise it could not find.
UNCLASSIFIED_BECAUSE = ("not_analysable", "unstable_not_followed", "later_rise_fast", "later_rate_unmeasured",
                        "no_later_change", "no_trigger")


@dataclass(frozen=True)
class ClassifyCriterion:
    """Thresholds of the classification rules (module docstring). ``rule_set``: one of
    :data:`RULE_SETS`; ``divergence_min`` is used by the paper's sets only."""

    follow_time: float = 0.2
    overlap_min: float = 0.9
    follow_fraction: float = 0.5
    slow_rise_factor: float = 1.0
    max_later_changes: int = 40
    later_scan: int = 8
    rule_set: str = "project"
    divergence_min: float = 0.5
    dynamic_classes: bool = True

    def __post_init__(self):
        if self.rule_set not in RULE_SETS:
            raise ParameterError(f"rule_set={self.rule_set!r}: must be one of {', '.join(RULE_SETS)}")
        for k in ("follow_time", "slow_rise_factor", "overlap_min", "follow_fraction", "divergence_min"):
            check_real(k, getattr(self, k), positive=True)
        for k in ("overlap_min", "follow_fraction"):
            if not getattr(self, k) <= 1:
                raise ParameterError(f"{k}={getattr(self, k)!r}: must be in (0, 1]")
        check_int("max_later_changes", self.max_later_changes, minimum=0)
        check_int("later_scan", self.later_scan, minimum=0)
        if not isinstance(self.dynamic_classes, bool):
            raise ParameterError(f"dynamic_classes={self.dynamic_classes!r}: must be true or false")


@dataclass
class DynamicEvidence:
    """What the large-packing classes test: the growing modes of the state just after the trigger
    (``after``) and the overlaps of the DEM velocity through ``follow_time`` after it with the span
    of its divergent modes and with that of its flutter modes (one per state followed)."""

    after: DynamicProbe
    divergent_overlaps: list = field(default_factory=list)
    flutter_overlaps: list = field(default_factory=list)


@dataclass
class LaterChange:
    """A status change during the rise, as the ambushed rule examines it:
    the probe just before and just after it, and the overlaps of the motion
    in the ``follow_time`` after it with the new nontrivial null modes.
    ``during`` are the probes of that motion (for the instability rule);
    ``early_rate`` the log-rate of E_kin (per time unit) from the trigger to
    this change, ``late_rate`` from this change to the end of the rise
    searched (the failure crossing or the end of the total fit)."""

    event: int
    before: Probe
    after: Probe
    during: list = field(default_factory=list)
    overlaps: list = field(default_factory=list)
    early_rate: float = math.nan
    late_rate: float = math.nan


@dataclass
class Classification:
    """Outcome of :func:`classify`: ``mechanism`` is one of
    :data:`MECHANISMS`; ``reason`` says which rule decided (or why none did);
    ``second_event`` is the index of the later change of an ambushed
    transition (-1 otherwise) and ``second_mechanism`` what it brought.
    ``stable_after``: the packing was stable just after the trigger (both
    quasi-static forms positive, no new nontrivial null mode), so a later
    change may decide (the ambushed rule). ``dynamic_mechanism``,
    ``dynamic_reason``, ``dynamic_overlap``: what rules 5 and 6 say of the
    packing whatever decided (:func:`dynamic_rule`); ``by_dynamics``: they
    decided (rules 1-4 left it unclassified). ``unclassified_because``: for an
    unclassified packing, the code of :data:`UNCLASSIFIED_BECAUSE` that says why
    ("" otherwise)."""

    mechanism: str
    reason: str
    stable_after: bool = False
    second_event: int = -1
    second_mechanism: str = ""
    max_overlap: float = math.nan
    new_null_modes: int = 0
    early_rate: float = math.nan
    exponential_rate: float = math.nan
    dynamic_mechanism: str = ""
    dynamic_reason: str = ""
    dynamic_overlap: float = math.nan
    by_dynamics: bool = False   # the large-packing classes decided (rules 1-4 left it unclassified)
    unclassified_because: str = ""


def finite(x) -> bool:
    """x is a finite real number (None, NaN and inf are not)."""
    return x is not None and isinstance(x, (int, float, np.floating)) and math.isfinite(x)


def _null_count_change(before: Probe, after: Probe, overlaps):
    """(new nontrivial null modes, the finite overlaps, the largest), or None without a spectrum."""
    if after.null_nontrivial is None or before.null_nontrivial is None:
        return None
    ov = [o for o in overlaps if finite(o)]
    return after.null_nontrivial - before.null_nontrivial, ov, (max(ov) if ov else math.nan)


def _null_mode_rule(before: Probe, after: Probe, overlaps, c: ClassifyCriterion):
    """(fires, new modes, max overlap, why not)"""
    change = _null_count_change(before, after, overlaps)
    if change is None:
        return False, 0, math.nan, "no spectrum at the trigger"
    new, ov, best = change
    if new <= 0:
        return False, new, best, f"no new nontrivial null mode ({before.null_nontrivial} -> {after.null_nontrivial})"
    if not ov or best < c.overlap_min:
        return False, new, best, (f"{new} new nontrivial null mode(s), but the motion does not follow them "
                                  f"(largest overlap {best:.3g} < {c.overlap_min:g})")
    return True, new, best, ""


def _instability_rule(after: Probe, during, c: ClassifyCriterion):
    """(fires, why / what) for rule 2."""
    k, kt = after.vthkvth_over_vthvth, after.vthktotvth_over_vthvth
    if not finite(k):
        return False, "v_th k v_th undefined just after the trigger"
    forms = [p.vktotv_over_vv for p in during if p.ok and finite(p.vktotv_over_vv)]
    neg = sum(1 for x in forms if x < 0)
    if k >= 0 and (not finite(kt) or kt >= 0) and forms and neg / len(forms) >= c.follow_fraction:
        # the quasi-static prediction is stable, but the grains' own motion is not (Eq. 24 for the DEM v)
        return True, (f"v k_tot v < 0 for the DEM velocity at {neg} of {len(forms)} probes within "
                      f"{c.follow_time:g} (v_th k_tot v_th = {kt:.3g} > 0)")
    if k < 0:
        form, label = "vkv_over_vv", "v_th k v_th < 0"
    elif finite(kt) and kt < 0:
        form, label = "vktotv_over_vv", "v_th k v_th > 0 but v_th k_tot v_th < 0 (geometric stiffness)"
    else:
        return False, "stable just after the trigger (v_th k v_th > 0 and v_th k_tot v_th > 0)"
    vals = [getattr(p, form) for p in during if p.ok and finite(getattr(p, form))]
    if not vals:
        return False, f"{label}, but no probe of the motion after it"
    lowest = min(vals)
    target = k if form == "vkv_over_vv" else kt
    start = getattr(after, form)
    if lowest < 0:
        return True, f"{label}; the motion follows ({form.split('_')[0]} < 0 within {c.follow_time:g})"
    moved = (start - lowest) / (start - target) if finite(start) and start > target else 0.0
    if moved >= c.follow_fraction:
        return True, f"{label}; the motion follows ({moved:.0%} of the way to the prediction)"
    return False, f"{label}, but the motion does not follow ({moved:.0%} of the way to the prediction)"


def _unstable(before: Probe, after: Probe, during, overlaps, c):
    """Rule 1, else rule 2: (mechanism or '', reason, new, best overlap)."""
    nm, new, best, why_nm = _null_mode_rule(before, after, overlaps, c)
    if nm:
        return "null_mode", f"{new} new nontrivial null mode(s), the motion follows (overlap {best:.3f})", new, best
    ins, why_ins = _instability_rule(after, during, c)
    if ins:
        return "instability", why_ins, new, best
    return "", f"{why_nm}; {why_ins}", new, best


def classify(before: Probe, after: Probe, during: list, overlaps: list, later: list,
             exponential_rate: float = math.nan,
             criterion: ClassifyCriterion = ClassifyCriterion(),
             dynamics: DynamicEvidence | None = None) -> Classification:
    """Apply the rules of the module docstring.

    ``exponential_rate``: beta of the exponential phase (the total fit);
    ``later``: :class:`LaterChange` objects in time order (any iterable;
    it is consumed only as far as the rules need); ``dynamics``: the
    evidence of the large-packing classes (None: they cannot fire).
    """
    out = _classify(before, after, during, overlaps, later, exponential_rate, criterion)
    mech, why, best = dynamic_rule(dynamics, criterion)
    out.dynamic_mechanism, out.dynamic_reason, out.dynamic_overlap = mech, why, best
    if mech and criterion.dynamic_classes and out.mechanism == "unclassified" and before.ok and after.ok:
        out.reason = f"{why} (rules 1-4: {out.reason})"
        out.mechanism, out.by_dynamics, out.unclassified_because = mech, True, ""
    return out


def dynamic_rule(ev: DynamicEvidence | None, c: ClassifyCriterion) -> tuple[str, str, float]:
    """Rules 5 and 6: ``(mechanism or "", why, the deciding largest overlap)``."""
    if ev is None:
        return "", "no dynamic spectrum just after the trigger", math.nan
    d = ev.after
    if not d.ok:
        return "", f"no dynamic spectrum just after the trigger: {d.why}", math.nan
    why = []
    for name, count, rate, ov in (("divergence", d.n_divergent, d.divergence_rate, ev.divergent_overlaps),
                                  ("flutter", d.n_flutter, d.flutter_rate, ev.flutter_overlaps)):
        what = "real negative eigenvalue(s)" if name == "divergence" else "complex pair(s) beating the damping"
        if count <= 0:
            why.append(f"no {what} of M^-1 k_tot")
            continue
        fin = [o for o in ov if finite(o)]
        best = max(fin) if fin else math.nan
        if fin and best >= c.overlap_min:
            return name, (f"{name}: {count} {what} of M^-1 k_tot just after the trigger (damped growth "
                          f"{rate:.3g}), the motion follows (overlap {best:.3f})"), best
        why.append(f"{count} {what} (damped growth {rate:.3g}), but the motion does not follow them "
                   f"(largest overlap {best:.3g} < {c.overlap_min:g})")
    pairs = (f"; the largest damped growth of a complex pair is {d.flutter_rate:.3g}"
             if d.n_flutter == 0 and finite(d.flutter_rate) else "")
    return "", "; ".join(why) + pairs, math.nan


def _classify(before, after, during, overlaps, later, exponential_rate, criterion) -> Classification:
    """Rules 1-4 of the rule set chosen."""
    c = criterion
    if not (before.ok and after.ok):
        bad = before if not before.ok else after
        return Classification("unclassified", f"cannot analyse the state {'before' if bad is before else 'after'} "
                              f"the trigger: {bad.why}", unclassified_because="not_analysable")
    decide = {"project": _unstable, "paper": _paper_decide, "paper_literal": _paper_literal_decide}[c.rule_set]
    mech, why, new, best = decide(before, after, during, overlaps, c)
    out = Classification(mech or "unclassified", why, max_overlap=best, new_null_modes=new,
                         exponential_rate=exponential_rate)
    if mech:
        return out
    stable = (finite(after.vthkvth_over_vthvth) and after.vthkvth_over_vthvth > 0
              and (not finite(after.vthktotvth_over_vthvth) or after.vthktotvth_over_vthvth > 0) and new <= 0)
    if not stable:
        out.reason, out.unclassified_because = f"neither rule decides: {why}", "unstable_not_followed"
        return out
    out.stable_after = True
    return _ambushed(out, after, later, exponential_rate, decide, c, best, new)


def _ambushed(out: Classification, after: Probe, later, exponential_rate: float, decide, c, best, new):
    """Rule 3 on a packing stable after its trigger: the first later change that ``decide`` classifies."""
    examined, last = 0, None
    for lc in later:  # may be a generator: examined in order, stopping at the first that decides
        examined += 1
        m2, why2, _, _ = decide(lc.before, lc.after, lc.during, lc.overlaps, c)
        if not m2:
            last = (lc.event, why2)
            continue
        early_rate = lc.early_rate
        out.early_rate = early_rate
        rate, of = exponential_rate, ""
        if not (finite(rate) and rate > 0):
            # no total fit (a slow rise): the exponential phase is the rise after the second change
            rate, of = lc.late_rate, ", the rise after it"
        if not (finite(early_rate) and finite(rate) and rate > 0):
            out.reason = (f"stable after the trigger; a later change brings {m2}, but the early rise rate "
                          "could not be measured")
            out.unclassified_because = "later_rate_unmeasured"
            return out
        out.exponential_rate = rate
        if early_rate >= c.slow_rise_factor * rate:
            out.reason = (f"stable after the trigger; a later change brings {m2}, but the rise is not slower "
                          f"than exponential at first (rate {early_rate:.3g} vs {rate:.3g}{of})")
            out.unclassified_because = "later_rise_fast"
            return out
        return Classification("ambushed", f"stable after the trigger, slow first rise (rate {early_rate:.3g} vs "
                              f"{rate:.3g}{of}); the later change brings {m2}: {why2}",
                              second_event=lc.event, second_mechanism=m2, max_overlap=best, new_null_modes=new,
                              early_rate=early_rate, exponential_rate=rate, stable_after=True)
    out.reason = (f"stable after the trigger (v_th k v_th = {after.vthkvth_over_vthvth:.3g}, v_th k_tot v_th = "
                  f"{after.vthktotvth_over_vthvth:.3g}) and none of the {examined} later change(s) examined brings "
                  "a null mode or an instability")
    out.unclassified_because = "no_later_change"
    if last is not None:
        # the last one examined is the one the search of the rest found unstable, when it found one:
        # why rules 1 and 2 still do not fire there is what a reader of a large packing needs
        out.reason += f" (the last examined, event {last[0]}: {last[1]})"
    return out


# --------------------------------------------------------------------------- the paper's rule set (Sec. V E)

def _converges(after: Probe, during, c):
    """The paper's strong instability: ``(fires, why)`` for v_th k v_th < 0 with the DEM's vkv/vv
    following it (the project's rule 2 on that branch: the same convergence test)."""
    k = after.vthkvth_over_vthvth
    if not finite(k):
        return False, "v_th k v_th undefined just after the trigger"
    if k >= 0:
        return False, f"v_th k v_th = {k:.3g} >= 0 just after the trigger"
    return _instability_rule(after, during, c)


def _total_negative(during, c):
    """The paper's weak instability: ``(fires, why)`` for vcF > vkv > 0 of the DEM velocity."""
    forms = [p for p in during if p.ok and finite(p.vkv_over_vv) and finite(p.vktotv_over_vv)]
    hits = sum(1 for p in forms if p.vkv_over_vv > 0 > p.vktotv_over_vv)
    if forms and hits / len(forms) >= c.follow_fraction:
        return True, (f"vcF > vkv > 0 (v k_tot v < 0 < vkv) for the DEM velocity at {hits} of "
                      f"{len(forms)} probes within {c.follow_time:g}")
    return False, f"vcF > vkv > 0 at {hits} of {len(forms)} probes after the trigger"


def _paper_null_mode(before: Probe, after: Probe, during, overlaps, c):
    """The paper's null-mode test: ``(fires, new modes, best overlap, why)``."""
    change = _null_count_change(before, after, overlaps)
    if change is None:
        return False, 0, math.nan, "no spectrum at the trigger"
    new, ov, best = change
    if new <= 0:
        return False, new, best, f"the SVD count does not rise ({before.null_nontrivial} -> {after.null_nontrivial})"
    ref = after.vthkvth_over_vthvth
    gaps = [abs(p.vkv_over_vv - ref) / abs(ref) for p in during
            if p.ok and finite(p.vkv_over_vv) and finite(ref) and ref != 0]
    widest = max(gaps) if gaps else math.nan
    if gaps and widest >= c.divergence_min:
        return True, new, best, (f"{new} new nontrivial null mode(s); vkv/vv and v_th k v_th / v_th v_th diverge "
                                 f"(relative difference {widest:.3g})")
    if ov and best >= c.overlap_min:
        return True, new, best, f"{new} new nontrivial null mode(s); the motion lies along them (overlap {best:.3f})"
    return False, new, best, (f"{new} new nontrivial null mode(s), but vkv/vv and v_th k v_th do not diverge "
                              f"(largest relative difference {widest:.3g} < {c.divergence_min:g}) and the "
                              f"motion does not follow them (largest overlap {best:.3g} < {c.overlap_min:g})")


def _paper_decide(before: Probe, after: Probe, during, overlaps, c):
    """The paper's tests, null mode before weak instability: ``(mechanism or "", reason, new, best)``."""
    strong, why_strong = _converges(after, during, c)
    nm, new, best, why_nm = _paper_null_mode(before, after, during, overlaps, c)
    if strong:
        return "instability", why_strong, new, best
    if nm:
        return "null_mode", why_nm, new, best
    weak, why_weak = _total_negative(during, c)
    if weak:
        return "instability", why_weak, new, best
    return "", f"{why_strong}; {why_nm}; {why_weak}", new, best


def _paper_literal_decide(before: Probe, after: Probe, during, overlaps, c):
    """The paper's tests in the order Sec. V E names them (instability first)."""
    strong, why_strong = _converges(after, during, c)
    nm, new, best, why_nm = _paper_null_mode(before, after, during, overlaps, c)
    if strong:
        return "instability", why_strong, new, best
    weak, why_weak = _total_negative(during, c)
    if weak:
        return "instability", why_weak, new, best
    if nm:
        return "null_mode", why_nm, new, best
    return "", f"{why_strong}; {why_weak}; {why_nm}", new, best
