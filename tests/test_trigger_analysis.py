"""The trigger analysis: replay, classification rules, budget, report and command."""
import dataclasses
import json
import math
import os

import numpy as np
import pytest

from granfail.api import SUMMARY_NAME, TRIGGER_NAME, run_to_folder, trigger_run
from granfail.cli.main import main
from granfail.dem.contacts import OPEN, SLIDING_NEG, SLIDING_POS, STICKING
from granfail.params import SceneParams
from granfail.dem.protocols import LoadingProtocol, PreparationProtocol
from granfail.io.runfile import RunFile
from granfail.io.config import loading_protocol_from_dict
from granfail.trigger.analysis import SUMMARY_KEYS, TriggerOptions, analyze_run, change_kind
from granfail.trigger.budget import contributions
from granfail.trigger.classify import ClassifyCriterion, LaterChange, classify
from granfail.trigger.energy import GrowthFit
from granfail.trigger.onset import OnsetCriterion, failure_crossings
from granfail.trigger.probe import Probe, probe_state
from granfail.trigger.replay import Replay


@pytest.fixture(scope="module")
def failed_run(tmp_path_factory):
    """A finished N = 16 run that failed (the first of a few seeds that fails
    within t_max; the test fails if none does), analysed by run_to_folder."""
    base = tmp_path_factory.mktemp("trig")
    for seed in range(5):
        out = str(base / f"s{seed}")
        o = run_to_folder(SceneParams(n=16, seed=seed), PreparationProtocol(), LoadingProtocol(t_max=3000.0), out)
        if o.summary["failure_detected"]:
            return out, o
    pytest.fail("none of seeds 0-4 failed within t_max = 3000")


def test_replay_is_bitwise(failed_run):
    out, _ = failed_run
    with RunFile(out) as rf:
        info = rf.snapshot_info()
        proto = loading_protocol_from_dict(rf.meta["loading"])
        later = [r for r in info if r[3] in ("pre_failure", "final")]
        start_name = rf.snapshot_before(later[0][1] - rf.t_start - 1.0)[0]
        rp = Replay(rf.snapshot(start_name), rf.params, proto, rf.t_start, anchor_interval=0.3)
        for name, _, step, _ in later:
            assert rp.state_at(step).equal(rf.snapshot(name)), name
        # a fine series samples the same states as the run's coarse one
        ser = rf.series
        t0 = later[0][1] - rf.t_start
        fs = rp.fine_series(t0 - 0.5, t0, every=1)
        k = np.nonzero((ser["time"] > t0 - 0.5) & (ser["time"] <= t0))[0]
        for kk in k:
            j = int(np.argmin(np.abs(fs.time - ser["time"][kk])))
            assert fs.time[j] == ser["time"][kk] and fs.ekin[j] == ser["ekin"][kk]


def test_replay_refuses_steps_before_start(failed_run):
    out, _ = failed_run
    with RunFile(out) as rf:
        proto = loading_protocol_from_dict(rf.meta["loading"])
        st = rf.snapshot(1)
        rp = Replay(st, rf.params, proto, rf.t_start)
        with pytest.raises(ValueError, match="before the replay's start"):
            rp.state_at(st.step - 1)


def test_report_keys_are_finite(failed_run):
    out, o = failed_run
    with open(os.path.join(out, SUMMARY_NAME)) as fh:
        s = json.load(fh)
    for k in SUMMARY_KEYS:
        assert k in s, k
    assert s["trigger_mechanism"] in ("instability", "null_mode", "ambushed", "unclassified")
    assert o.trigger is not None and o.trigger.status == "ok", o.trigger.reason
    for k in ("t_trigger", "R_trigger", "beta_total_fit", "H_initial", "H_before", "H_at", "H_after", "nf_dot_nv"):
        assert isinstance(s[k], (int, float)) and math.isfinite(s[k]), (k, s[k])
    for k in ("null_modes_before", "null_modes_at", "null_modes_during"):
        assert isinstance(s[k], int) and s[k] >= 0
    # the trigger is a status change at or before the failure, with R from Eq. 6
    assert 0 < s["t_trigger"] <= s["failure_time"] + 1e-9
    assert s["trigger_status_change"] and s["trigger_kind"]
    assert s["circuits"]["total"] == sum(s["circuits"][str(k)] for k in range(3, 10)) + s["circuits"][">9"]
    with open(os.path.join(out, TRIGGER_NAME)) as fh:
        full = json.load(fh)  # strict JSON: NaN written as null
    assert full["status"] == "ok" and len(full["fine"]["t"]) == len(full["fine"]["ekin"]) > 100
    # the cost split: every part measured, none negative, together the analysis's wall time
    costs = full["costs"]
    for part in ("probe_structure", "probe_spectrum", "probe_measures", "probe_pebble", "dynamics", "approach",
                 "replay_and_rest"):
        assert costs.get(part, -1) >= 0, (part, costs)
    assert math.isclose(sum(costs.values()), s["trigger_analysis_time"], rel_tol=1e-9, abs_tol=1e-9)


def test_budget_closes(failed_run):
    """Eq. 28 summed over its terms explains the observed curvature beta^2 E
    to within the damping the equation leaves out: the sum lies well inside
    (50 %, 150 %) (it is about 100 % for the project's runs; a sign error in
    a term moves it by twice that term's share, tens of percent)."""
    _, o = failed_run
    c = o.trigger.energy.get("total_fit")
    if c is None:
        pytest.skip(f"no total fit for this run: {o.trigger.fits}")
    assert 50 < c.sum < 150
    assert math.isfinite(c.beta_theory) and 0.5 < c.beta_theory / c.beta_observed < 1.5


def test_analysis_is_deterministic(failed_run):
    out, o = failed_run
    again = analyze_run(out)
    a, b = again.summary(), o.trigger.summary()
    a.pop("trigger_analysis_time"), b.pop("trigger_analysis_time")
    assert a == b


def test_trigger_command(failed_run, tmp_path, capsys):
    out, _ = failed_run
    assert main(["trigger", out, "--quiet", "--no-plot", "--json", "-"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert set(SUMMARY_KEYS) <= set(d)
    assert main(["trigger", str(tmp_path / "nothing")]) == 2
    with pytest.raises(SystemExit) as e:
        main(["trigger", out, "--bogus"])
    assert e.value.code == 2


def test_trigger_run_on_a_run_without_failure(tmp_path):
    out = str(tmp_path / "short")
    o = run_to_folder(SceneParams(n=16, seed=1), PreparationProtocol(), LoadingProtocol(t_max=5.0), out)
    assert not o.summary["failure_detected"]
    assert o.trigger.status == "no-failure" and o.summary["trigger_mechanism"] == "unclassified"
    assert o.summary["unclassified_because"] == "no_trigger"
    rep = trigger_run(out)
    assert rep.status == "no-failure"


def test_options_validated():
    with pytest.raises(ValueError, match="fine_interval"):
        TriggerOptions(fine_interval=0.0)
    with pytest.raises(ValueError, match="best_window"):
        TriggerOptions(best_window=2)
    with pytest.raises(ValueError, match="burst_window"):
        TriggerOptions(burst_window=-5.0)
    with pytest.raises(ValueError, match="overlap_min"):
        ClassifyCriterion(overlap_min=1.5)


@pytest.mark.parametrize("old,new,kind", [(OPEN, STICKING, "closing"), (STICKING, OPEN, "opening"),
                                          (SLIDING_POS, OPEN, "opening"), (STICKING, SLIDING_NEG, "sliding"),
                                          (SLIDING_POS, STICKING, "sticking"), (SLIDING_POS, SLIDING_NEG, "reversal")])
def test_change_kind(old, new, kind):
    assert change_kind(old, new) == kind


# --------------------------------------------------------------------------- classification on constructed probes

def P(**kw):
    base = dict(time=0.0, step=0, vthkvth_over_vthvth=1.0, vthktotvth_over_vthvth=0.9, vkv_over_vv=1.0,
                vktotv_over_vv=0.9, null_nontrivial=0, null_total=2)
    base.update(kw)
    return Probe(**base)


def test_null_mode_rule():
    c = classify(P(), P(null_nontrivial=1), [P()] * 3, [0.5, 0.95, 0.99], [])
    assert c.mechanism == "null_mode" and c.new_null_modes == 1
    # a new mode the motion does not follow is not a null-mode trigger
    c = classify(P(), P(null_nontrivial=1), [P()] * 3, [0.2, 0.3, 0.4], [])
    assert c.mechanism == "unclassified" and "does not follow" in c.reason
    assert c.unclassified_because == "unstable_not_followed"


def test_instability_rule():
    after = P(vthkvth_over_vthvth=-0.5, vthktotvth_over_vthvth=-0.7, vkv_over_vv=0.8)
    c = classify(P(), after, [P(vkv_over_vv=0.5), P(vkv_over_vv=-0.1)], [], [])
    assert c.mechanism == "instability"
    # the geometric stiffness outweighing a positive mechanical one
    after = P(vthkvth_over_vthvth=0.2, vthktotvth_over_vthvth=-0.3, vktotv_over_vv=1.0)
    c = classify(P(), after, [P(vktotv_over_vv=0.6), P(vktotv_over_vv=0.2)], [], [])
    assert c.mechanism == "instability" and "geometric" in c.reason
    # unstable prediction, but the motion stays where it was
    c = classify(P(), after, [P(vktotv_over_vv=0.99), P(vktotv_over_vv=0.98)], [], [])
    assert c.mechanism == "unclassified" and c.unclassified_because == "unstable_not_followed"
    # a classified packing carries no code; a state that cannot be analysed has its own
    assert classify(P(), after, [P(vktotv_over_vv=-0.1)], [], []).unclassified_because == ""
    c = classify(P(), P(ok=False, why="no contacts"), [], [], [])
    assert c.mechanism == "unclassified" and c.unclassified_because == "not_analysable"


def test_ambushed_rule():
    stable = P(vthkvth_over_vthvth=0.3, vthktotvth_over_vthvth=0.2)
    second = LaterChange(event=7, before=P(), after=P(vthkvth_over_vthvth=-1.0, vthktotvth_over_vthvth=-1.0),
                         during=[P(vkv_over_vv=-0.5)], overlaps=[], early_rate=1.0)
    c = classify(P(), stable, [P()], [], [second], exponential_rate=10.0)
    assert c.mechanism == "ambushed" and c.second_event == 7 and c.second_mechanism == "instability"
    # no slow first rise: not an ambushed transition
    fast = LaterChange(event=7, before=second.before, after=second.after, during=second.during, early_rate=12.0)
    c = classify(P(), stable, [P()], [], [fast], exponential_rate=10.0)
    assert c.mechanism == "unclassified" and "not slower" in c.reason
    assert c.unclassified_because == "later_rise_fast"
    # stable and nothing later makes it unstable
    c = classify(P(), stable, [P()], [], [], exponential_rate=10.0)
    assert c.mechanism == "unclassified" and "stable after the trigger" in c.reason
    assert c.unclassified_because == "no_later_change"
    # a later change that brings nothing either
    calm = dataclasses.replace(second, after=P(), during=[P()])
    c = classify(P(), stable, [P()], [], [calm], exponential_rate=10.0)
    assert c.unclassified_because == "no_later_change" and "none of the 1 later change" in c.reason
    # no total fit (a slow rise): the rise after the second change is the exponential phase
    slow = dataclasses.replace(second, late_rate=4.0)
    c = classify(P(), stable, [P()], [], [slow], exponential_rate=math.nan)
    assert c.mechanism == "ambushed" and c.exponential_rate == 4.0 and "the rise after it" in c.reason
    c = classify(P(), stable, [P()], [], [dataclasses.replace(slow, early_rate=5.0)], exponential_rate=math.nan)
    assert c.mechanism == "unclassified" and "not slower" in c.reason and "the rise after it" in c.reason
    c = classify(P(), stable, [P()], [], [second], exponential_rate=math.nan)     # neither rate
    assert c.mechanism == "unclassified" and "could not be measured" in c.reason
    assert c.unclassified_because == "later_rate_unmeasured"
    # where the total fit exists it decides, whatever the rise after the change
    c = classify(P(), stable, [P()], [], [dataclasses.replace(second, late_rate=0.5)], exponential_rate=10.0)
    assert c.mechanism == "ambushed" and c.exponential_rate == 10.0


def test_instability_of_the_motion_itself():
    """Both predictions stable, but the DEM velocity has v k_tot v < 0 at
    half of the probes or more: unstable (Eq. 24 for the actual motion);
    an occasional negative probe (a vibration) is not enough."""
    after = P(vthkvth_over_vthvth=0.3, vthktotvth_over_vthvth=0.05)
    c = classify(P(), after, [P(vktotv_over_vv=-0.1), P(vktotv_over_vv=0.2), P(vktotv_over_vv=-0.3)], [], [])
    assert c.mechanism == "instability" and "DEM velocity" in c.reason
    c = classify(P(), after, [P(vktotv_over_vv=-0.1), P(vktotv_over_vv=0.2), P(vktotv_over_vv=0.3)], [], [])
    assert c.mechanism == "unclassified"


PAPER = ClassifyCriterion(rule_set="paper")


def test_paper_rules_test_instability_before_the_null_mode():
    # a new null mode and v_th k v_th < 0 with vkv/vv following it: the project's order says null mode,
    # the paper's (Sec. V E) instability
    after = P(null_nontrivial=1, vthkvth_over_vthvth=-0.5, vthktotvth_over_vthvth=-0.7, vkv_over_vv=0.8)
    during = [P(vkv_over_vv=0.3), P(vkv_over_vv=-0.2)]
    assert classify(P(), after, during, [0.95], []).mechanism == "null_mode"
    c = classify(P(), after, during, [0.95], [], criterion=PAPER)
    assert c.mechanism == "instability" and "v_th k v_th < 0" in c.reason and c.new_null_modes == 1


def test_paper_null_mode_by_divergence_or_by_the_motion():
    # the count rises; vkv/vv falls towards 0 while v_th k v_th / v_th v_th stays at 1: they diverge
    after = P(null_nontrivial=1, vthkvth_over_vthvth=1.0, vkv_over_vv=0.9)
    c = classify(P(), after, [P(vkv_over_vv=0.6), P(vkv_over_vv=0.3)], [0.2], [], criterion=PAPER)
    assert c.mechanism == "null_mode" and "diverge" in c.reason
    # no divergence, but the motion lies along the mode (v0 . v / |v0| |v| = 1)
    c = classify(P(), after, [P(vkv_over_vv=0.95)], [0.99], [], criterion=PAPER)
    assert c.mechanism == "null_mode" and "along" in c.reason
    # neither: not a null-mode trigger; and no rise of the count: no null mode whatever the motion
    c = classify(P(), after, [P(vkv_over_vv=0.95)], [0.3], [], criterion=PAPER)
    assert c.mechanism == "unclassified" and "do not diverge" in c.reason
    c = classify(P(null_nontrivial=1), after, [P(vkv_over_vv=0.1)], [0.99], [], criterion=PAPER)
    assert c.mechanism == "unclassified" and c.new_null_modes == 0 and c.stable_after


def test_paper_weak_instability_and_the_null_mode():
    # vcF > vkv > 0 for the DEM velocity (v k_tot v < 0 < vkv) at every probe, no new null mode: an instability
    after = P(vthkvth_over_vthvth=1.0, vthktotvth_over_vthvth=0.8, vkv_over_vv=0.9)
    weak = [P(vkv_over_vv=0.95, vktotv_over_vv=-0.1), P(vkv_over_vv=0.9, vktotv_over_vv=-0.2)]
    for rules in ("paper", "paper_literal"):
        c = classify(P(), after, weak, [0.3], [], criterion=ClassifyCriterion(rule_set=rules))
        assert c.mechanism == "instability" and "vcF > vkv > 0" in c.reason
    # the motion along a new null mode: vkv ~ 0 below the geometric term, so the weak test fires too;
    # the paper's reading tests the null mode first, its literal order the weak instability
    along = [P(vkv_over_vv=0.05, vktotv_over_vv=-0.1), P(vkv_over_vv=0.01, vktotv_over_vv=-0.2)]
    after_nm = dataclasses.replace(after, null_nontrivial=1)
    c = classify(P(), after_nm, along, [0.99], [], criterion=PAPER)
    assert c.mechanism == "null_mode" and "diverge" in c.reason
    c = classify(P(), after_nm, along, [0.99], [], criterion=ClassifyCriterion(rule_set="paper_literal"))
    assert c.mechanism == "instability" and "vcF > vkv > 0" in c.reason


def test_paper_ambushed_and_the_stable_flag():
    stable = P(vthkvth_over_vthvth=0.3, vthktotvth_over_vthvth=0.2)
    second = LaterChange(event=3, before=P(), after=P(vthkvth_over_vthvth=-1.0, vthktotvth_over_vthvth=-1.0),
                         during=[P(vkv_over_vv=-0.5)], overlaps=[], early_rate=1.0)
    for crit in (ClassifyCriterion(), PAPER, ClassifyCriterion(rule_set="paper_literal")):
        c = classify(P(), stable, [P()], [], [second], exponential_rate=10.0, criterion=crit)
        assert c.mechanism == "ambushed" and c.second_mechanism == "instability" and c.stable_after
        c = classify(P(), stable, [P()], [], [], exponential_rate=10.0, criterion=crit)
        assert c.mechanism == "unclassified" and c.stable_after
        c = classify(P(), P(vthkvth_over_vthvth=0.3, vthktotvth_over_vthvth=-0.2), [P()], [], [], criterion=crit)
        assert not c.stable_after
    with pytest.raises(ValueError, match="rule_set"):
        ClassifyCriterion(rule_set="eye")


def test_unanalysable_probe_is_unclassified():
    c = classify(P(), P(ok=False, why="no force-bearing contact"), [], [], [])
    assert c.mechanism == "unclassified" and "no force-bearing contact" in c.reason


# --------------------------------------------------------------------------- budget and crossings on synthetic data

def test_contributions_on_an_exact_exponential():
    beta = 4.0
    fit = GrowthFit(beta=beta, t_from=0.0, t_to=1.0, n_points=11, r2=1.0, method="total", beta_stderr=0.0,
                    log_amplitude=0.0, rms_residual=0.0)
    probes = []
    for t in np.linspace(0, 1, 11):
        e = math.exp(beta * t)
        # shares of beta^2 E: imbalance 70 %, -vkv 10 %, geometric 20 %, load 0
        probes.append(Probe(time=float(t), step=0, ekin_dofs=e, imbalance=0.7 * beta ** 2 * e, load=0.0,
                            vkv=-0.1 * beta ** 2 * e, geometric=0.2 * beta ** 2 * e))
    c = contributions(probes, fit)
    assert c.imbalance == pytest.approx(70) and c.vkv == pytest.approx(10) and c.geometric == pytest.approx(20)
    assert c.sum == pytest.approx(100) and c.beta_theory == pytest.approx(beta)
    assert contributions(probes, None) is None


def test_failure_crossings_finds_the_first_bump():
    t = np.arange(0, 100, 0.05)
    e = np.full(t.size, 1e-10)
    e[(t > 60) & (t < 61)] = 1e-7      # a first bump, 1000 x the background
    e[t > 80] = 1e-9 * np.exp(t[t > 80] - 80)
    hits = failure_crossings(t, e, OnsetCriterion())
    assert hits.size and 60 < t[hits[0]] < 61
    assert failure_crossings(t, np.full(t.size, 1e-10)).size == 0


def test_net_changes_and_kind():
    from granfail.trigger.analysis import StatusChange, net_changes, trigger_kind

    def ch(i, j, old, new, t):
        return StatusChange(i=i, j=j, old=old, new=new, t=t, step=int(t * 1000), kind="")
    # a grain slides, then loses both contacts within the window: it opened them
    seq = [ch(1, 2, "sticking", "sliding-", 0.0), ch(1, 2, "sliding-", "open", 0.003),
           ch(1, -1, "frictionless", "open", 0.003)]
    net = net_changes(seq)
    assert [(c.i, c.j, c.old, c.new) for c in net] == [(1, 2, "sticking", "open"), (1, -1, "frictionless", "open")]
    assert trigger_kind(seq) == "opening"
    # two different kinds at once: compound (Fig. 17)
    assert trigger_kind([ch(1, 2, "sliding+", "sticking", 0.0), ch(3, 4, "sliding-", "open", 0.0)]) == "compound"
    # a contact that comes back where it was drops out
    assert trigger_kind([ch(1, 2, "sticking", "sliding+", 0.0), ch(1, 2, "sliding+", "sticking", 0.01),
                         ch(5, 6, "open", "sticking", 0.01)]) == "closing"


def test_scene_trigger(tmp_path):
    import granfail as gf
    scene = gf.Scene(n=16, seed=2)
    with pytest.raises(ValueError, match="load\\(out=PATH\\) first"):
        scene.trigger()
    scene.load(gf.LoadingProtocol(t_max=5.0), out=str(tmp_path / "run.h5"))
    rep = scene.trigger()
    assert isinstance(rep, gf.TriggerReport) and rep.status == "no-failure"
    assert not (tmp_path / "trigger.json").exists()  # the API call writes nothing



def _first_pre_failure(out):
    """(state, t_start, params, loading protocol) of a run's first pre-failure snapshot."""
    with RunFile(out) as rf:
        proto = loading_protocol_from_dict(rf.meta["loading"])
        name = [r[0] for r in rf.snapshot_info() if r[3] == "pre_failure"][0]
        return rf.snapshot(name), rf.t_start, rf.params, proto


def test_probe_sparse_path_agrees_with_lapack(failed_run):
    """The PETSc/SLEPc path of a probe (forced with lapack_max_dofs=0) against
    LAPACK on the same state: the same null-mode counts, the same quadratic
    forms of the DEM velocity (same k), and v_th forms within the bound of
    the pseudoinverse's residual check: |k v - P f| <= 1e-8 |f| gives a
    relative error of v_th up to 1e-8 sigma_max / sigma_min+ (the smallest
    nonzero singular value), and the forms are quadratic in it."""
    from granfail.spectrum import NULL_RTOL
    from granfail.mechanics.stiffness import assemble_coo, dof_map
    from granfail.dem.contacts import contact_network
    out, o = failed_run
    state, t0, params, proto = _first_pre_failure(out)
    dense = probe_state(state, params, proto, t0, spectrum=True)
    sparse = probe_state(state, params, proto, t0, spectrum=True, lapack_max_dofs=0)
    assert (dense.null_total, dense.null_nontrivial) == (sparse.null_total, sparse.null_nontrivial)
    for k in ("vkv_over_vv", "vktotv_over_vv", "imbalance", "load", "vkv", "geometric", "H"):
        assert getattr(sparse, k) == pytest.approx(getattr(dense, k), rel=1e-12, abs=1e-300), k
    net = contact_network(state)
    kd = assemble_coo(net, params.contact, dof_map(net))[0].toarray()
    sv = np.linalg.svd(kd, compute_uv=False)
    nonzero = sv[sv > NULL_RTOL * sv[0]]
    bound = 4 * 1e-8 * sv[0] / nonzero.min()
    for k in ("vthkvth_over_vthvth", "vthktotvth_over_vthvth"):
        assert abs(getattr(sparse, k) - getattr(dense, k)) <= bound * abs(getattr(dense, k)) + 1e-300, k


def test_probe_counts_the_null_modes_beyond_the_pebble_game(failed_run):
    """With the spectrum, a probe carries the pebble game's count of the generic framework on
    its network and the null modes beyond it; the generic rank is the largest rank any
    realisation of the network can have, so the null dimension is never below the count.
    Without the spectrum both are None."""
    from granfail.mechanics.pebble import count_network
    from granfail.mechanics.stiffness import dof_map
    from granfail.dem.contacts import contact_network
    out, o = failed_run
    with RunFile(out) as rf:
        proto = loading_protocol_from_dict(rf.meta["loading"])
        names = [r[0] for r in rf.snapshot_info() if r[3] == "pre_failure"]
        states, t0, params = [rf.snapshot(n) for n in names], rf.t_start, rf.params
    checked = 0
    for state in states:
        p = probe_state(state, params, proto, t0, spectrum=True)
        if not p.ok:
            continue
        net = contact_network(state)
        assert p.pebble_dof == count_network(net, dof_map(net)).dof
        assert p.friction_null_modes == p.null_total - p.pebble_dof >= 0
        checked += 1
    assert checked >= 10, checked
    plain = probe_state(states[0], params, proto, t0, spectrum=False)
    assert plain.pebble_dof is None and plain.friction_null_modes is None
    # a probe with the spectrum that asks for no mechanism count: the null modes, no pebble game
    bare = probe_state(states[-1], params, proto, t0, spectrum=True, mechanisms=False)
    assert bare.null_total is not None and bare.pebble_dof is None and bare.friction_null_modes is None
    assert "pebble" not in bare.cost and bare.cost["spectrum"] >= 0


def test_a_probe_of_the_motion_alone_solves_for_the_null_spaces_only(failed_run, monkeypatch):
    """probe_state(spectrum=False) on the PETSc path asks for the null spaces alone (no smallest
    nonzero triplets: smallest_singular_triplets is never called), and its v_th forms agree with
    the probe with the spectrum within the pseudoinverse's bound of the test above; the forms of the
    DEM velocity do not depend on v_th and agree to rounding."""
    import granfail.spectrum as spectrum
    from granfail.spectrum import NULL_RTOL
    from granfail.mechanics.stiffness import assemble_coo, dof_map
    from granfail.dem.contacts import contact_network
    out, o = failed_run
    state, t0, params, proto = _first_pre_failure(out)
    full = probe_state(state, params, proto, t0, spectrum=True, lapack_max_dofs=0)

    def refuse(*a, **kw):
        raise AssertionError("smallest_singular_triplets called by a probe without the spectrum")

    monkeypatch.setattr(spectrum, "smallest_singular_triplets", refuse)
    plain = probe_state(state, params, proto, t0, spectrum=False, lapack_max_dofs=0)
    assert plain.null_total is None and plain.nontrivial_full is None
    for k in ("vkv_over_vv", "vktotv_over_vv", "imbalance", "load", "vkv", "geometric", "H"):
        assert getattr(plain, k) == pytest.approx(getattr(full, k), rel=1e-12, abs=1e-300), k
    assert plain.sigma_min == full.sigma_min               # the same null basis, its smallest |k q|
    net = contact_network(state)
    kd = assemble_coo(net, params.contact, dof_map(net))[0].toarray()
    sv = np.linalg.svd(kd, compute_uv=False)
    bound = 4 * 1e-8 * sv[0] / sv[sv > NULL_RTOL * sv[0]].min()
    for k in ("vthkvth_over_vthvth", "vthktotvth_over_vthvth", "v_along_vth"):
        assert abs(getattr(plain, k) - getattr(full, k)) <= bound * abs(getattr(full, k)) + 1e-300, k


def test_quasistatic_ratio_of_a_probe(failed_run):
    """probe.v_along_vth measures the DEM velocity along v_th in units of v_th: a state given
    exactly 3 v_th (k does not depend on the velocities, so v_th is unchanged) gives 3 and cosine
    1; a velocity orthogonal to v_th gives 0; a state at rest gives NaN."""
    from granfail.trigger.probe import quasistatic_ratio
    out, o = failed_run
    state, t0, params, proto = _first_pre_failure(out)
    ref = probe_state(state, params, proto, t0, spectrum=True)

    def moving(full):
        n = state.n
        g = full[:3 * n].reshape(n, 3)
        return dataclasses.replace(state, vel=g[:, :2].copy(), omega=g[:, 2] / state.radius,
                                   wall_vel=full[3 * n:].copy())
    vth = ref.vth_full
    p3 = probe_state(moving(3.0 * vth), params, proto, t0)
    eps = np.finfo(float).eps
    assert abs(p3.v_along_vth - 3.0) <= 100 * vth.size * eps * 3.0       # dot products of length n
    assert abs(p3.cos_v_vth - 1.0) <= 100 * vth.size * eps
    other = np.zeros_like(vth)
    other[ref.dof_index] = np.random.default_rng(3).normal(size=ref.dof_index.size)
    other -= (other @ vth) / (vth @ vth) * vth                            # orthogonal to v_th
    p0 = probe_state(moving(other), params, proto, t0)
    assert abs(p0.v_along_vth) <= 100 * vth.size * eps * np.linalg.norm(other) / np.linalg.norm(vth)
    rest = probe_state(moving(np.zeros_like(vth)), params, proto, t0)
    assert np.isnan(rest.v_along_vth) and np.isnan(rest.cos_v_vth)
    assert quasistatic_ratio(np.ones(3), np.zeros(3)) == pytest.approx((np.nan, np.nan), nan_ok=True)
    assert quasistatic_ratio(np.array([2.0, 0.0]), np.array([1.0, 1.0])) == pytest.approx((1.0, 2 ** -0.5))


def test_an_interrupted_analysis_writes_nothing_and_the_ensemble_redoes_it(failed_run, tmp_path):
    """SIGTERM during the trigger analysis (a batch job's wall time): the analysis stops at the next
    probe, the run's files are as they were, the seed counts as unfinished, and a rerun of the
    ensemble does the analysis whole, equal to an uninterrupted one."""
    import shutil
    from granfail.study import ensemble as E
    from granfail.trigger.analysis import TriggerInterrupted
    out, o = failed_run
    seed = o.summary["seed"]
    folder = E.seed_folder(str(tmp_path), seed)
    shutil.copytree(out, folder)
    with open(os.path.join(folder, SUMMARY_NAME)) as fh:
        analysed = json.load(fh)
    dem_only = {k: v for k, v in analysed.items() if k not in SUMMARY_KEYS}
    with open(os.path.join(folder, SUMMARY_NAME), "w") as fh:
        json.dump(dem_only, fh)
    os.unlink(os.path.join(folder, TRIGGER_NAME))
    asked = []

    def after_three():  # lets three probes through, then asks to stop
        asked.append(1)
        return len(asked) > 3

    with pytest.raises(TriggerInterrupted, match="after 3 probe"):
        trigger_run(folder, interrupt=after_three)
    assert not os.path.exists(os.path.join(folder, TRIGGER_NAME))
    with open(os.path.join(folder, SUMMARY_NAME)) as fh:
        assert json.load(fh) == dem_only
    assert E.seed_state(folder) == "partial"
    cfg = E.make_config(16)
    asked.clear()
    r = E.process_seed(cfg, str(tmp_path), seed, interrupt=after_three)
    assert r.status == "interrupted" and E.seed_state(folder) == "partial"
    r = E.process_seed(cfg, str(tmp_path), seed)
    assert r.status == "done" and E.seed_state(folder) == "done"
    with open(os.path.join(folder, SUMMARY_NAME)) as fh:
        again = json.load(fh)
    volatile = {"trigger_analysis_time", "wall_time"}
    assert {k: v for k, v in again.items() if k not in volatile} == \
        {k: v for k, v in analysed.items() if k not in volatile}


def test_dynamic_probe_counts_the_growing_modes_of_the_whole_matrix(failed_run):
    """dynamic_probe on a DEM state against numpy's eigenvalues of M^-1 k_tot on the same DOFs with
    nothing deflated: the motions it takes out (translations, free spins, gear modes) have eigenvalue
    0 and Wielandt deflation leaves every other eigenvalue unchanged, so the real negative ones and
    the complex pairs must be the same in number. The zero eigenvalue may be defective, and rounding
    splits a Jordan block of it by about sqrt(eps) |A| (into a tiny complex pair or a tiny negative
    value): eigenvalues below 1e-6 max|lambda| are that cluster and are not counted."""
    from granfail.dem.contacts import contact_network
    from granfail.mechanics import stability as st
    from granfail.mechanics.stiffness import assemble_coo, dof_map
    from granfail.trigger.dynamics import dynamic_probe
    out, _ = failed_run
    with RunFile(out) as rf:
        names = [r[0] for r in rf.snapshot_info() if r[3] == "pre_failure"]
        states, t0, params = [rf.snapshot(nm) for nm in names[-3:]], rf.t_start, rf.params
    for state in states:
        d = dynamic_probe(state, params, t0)
        assert d.ok and d.complete, d.why
        net = contact_network(state)
        dofs = dof_map(net)
        k, kg = assemble_coo(net, params.contact, dofs)
        m = st.dof_masses(state.mass, state.inertia, state.radius, state.wall_mass, dofs.full_index)
        lam = np.linalg.eigvals((k + kg).toarray() / m[:, None])
        big = np.abs(lam) > 1e-6 * np.abs(lam).max()
        cx = big & (np.abs(lam.imag) > 1e-9 * np.abs(lam).max())
        assert d.n_complex_pairs == np.count_nonzero(cx & (lam.imag > 0))
        assert d.n_divergent == np.count_nonzero(big & ~cx & (lam.real < 0))
        for basis, count in ((d.divergent_full, d.n_divergent), (d.flutter_full, 2 * d.n_flutter)):
            assert basis.shape[1] == count and np.allclose(basis.T @ basis, np.eye(count))


def test_the_approach_series_covers_the_loading_and_its_events(failed_run):
    # the measures along the loading: from the start to the trigger, every status change of that span
    # counted once in the avalanches between consecutive snapshots
    out, o = failed_run
    with open(os.path.join(out, TRIGGER_NAME)) as fh:
        d = json.load(fh)
    ap = d["approach"]
    pts = ap["points"]
    assert 2 <= len(pts) <= TriggerOptions().approach_points == d["approach_points"]
    assert pts[0]["t"] == 0.0 and all(p["ok"] for p in pts)
    assert [p["t"] for p in pts] == sorted(p["t"] for p in pts)
    assert max(p["t"] for p in pts if p["t"] <= d["t_trigger"]) >= d["t_trigger"] - 25.0
    with RunFile(out) as rf:
        et = rf.events.time - rf.t_start
    assert sum(p["events"] for p in pts) == int(np.count_nonzero((et >= 0) & (et <= pts[-1]["t"])))
    assert all(p["avalanche_max_size"] <= p["events"] for p in pts)
    assert d["approach_d2w_ratio"] is not None and d["approach_compliance_ratio"] > 0
