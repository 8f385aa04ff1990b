"""The frozen-status dynamics of a state (granfail.trigger.dynamics) and the large-packing classes
of granfail.trigger.classify (rules 5 and 6), on hand-made networks and constructed evidence."""
from __future__ import annotations

import math

import numpy as np
import pytest

import granfail as gf
from granfail.dem import contacts
from granfail.mechanics import stiffness
from granfail.mechanics.pebble import count_network
from granfail.trigger.classify import ClassifyCriterion, DynamicEvidence, classify, dynamic_rule
from granfail.trigger.dynamics import DynamicProbe, gear_modes
from granfail.trigger.probe import Probe

STICKING, SLIDING_POS = contacts.STICKING, contacts.SLIDING_POS
LAW = gf.ContactLaw()
R = 0.1


def network(pos, pairs, status) -> gf.ContactNetwork:
    m = len(pairs)
    return gf.ContactNetwork(
        pos=np.asarray(pos, float), radius=np.full(len(pos), R), wall_pos=np.array([0.0, 1.0, 0.0, 1.0]),
        i=np.array([min(p) for p in pairs], np.int64), j=np.array([max(p) for p in pairs], np.int64),
        status=np.asarray(status, np.int8), fn=np.full(m, 0.3), ft=np.full(m, 0.01),
        wall_grain=np.zeros(0, np.int64), wall_id=np.zeros(0, np.int64), wall_fn=np.zeros(0))


def gears(pos, pairs, status):
    net = network(pos, pairs, status)
    dofs = stiffness.dof_map(net, remove_rattlers=False)
    k, kg = stiffness.assemble_coo(net, LAW, dofs)
    return gear_modes(net, dofs), (k + kg).toarray(), net, dofs


SQUARE = ([[0, 0], [2 * R, 0], [2 * R, 2 * R], [0, 2 * R]], [(0, 1), (1, 2), (2, 3), (0, 3)])
TRIANGLE = ([[0, 0], [2 * R, 0], [R, math.sqrt(3) * R]], [(0, 1), (1, 2), (0, 2)])


def test_square_of_sticking_disks_counter_rotates():
    Z, kt, _, _ = gears(*SQUARE, [STICKING] * 4)
    assert Z.shape[1] == 1
    rot = Z[2:12:3, 0]
    # alternating turns of equal size on the r-theta DOFs, nothing on the centres and the walls
    assert np.allclose(np.abs(rot), 0.5) and np.allclose(rot[[0, 2]], -rot[[1, 3]])
    assert np.allclose(Z[0:12:3, 0], 0) and np.allclose(Z[1:12:3, 0], 0) and np.allclose(Z[12:, 0], 0)
    # null for k_tot = k + k_geo, to rounding of |k_tot|
    assert np.linalg.norm(kt @ Z) <= 1e-12 * np.abs(kt).sum(axis=1).max()


def test_odd_loop_has_no_gear_mode_until_a_contact_slides():
    Z, _, _, _ = gears(*TRIANGLE, [STICKING] * 3)
    assert Z.shape[1] == 0
    # one sliding contact opens the loop: a chain of three sticking neighbours turns alternately
    Z, kt, _, _ = gears(*TRIANGLE, [STICKING, STICKING, SLIDING_POS])
    assert Z.shape[1] == 1
    assert np.linalg.norm(kt @ Z) <= 1e-12 * np.abs(kt).sum(axis=1).max()
    # a wrong sign (all turning together) is not null: the negative control of the check above
    wrong = np.abs(Z)
    assert np.linalg.norm(kt @ wrong) > 1e-3 * np.abs(kt).sum(axis=1).max()


def test_gear_modes_agree_with_the_pebble_count_on_random_status_mixes():
    rng = np.random.default_rng(3)
    nx = ny = 5
    pos = np.array([[2 * R * x, 2 * R * y] for y in range(ny) for x in range(nx)], float)
    pos += rng.uniform(-1e-3, 1e-3, pos.shape)
    pairs = [(y * nx + x, y * nx + x + 1) for y in range(ny) for x in range(nx - 1)]
    pairs += [(y * nx + x, (y + 1) * nx + x) for y in range(ny - 1) for x in range(nx)]
    for trial in range(20):
        status = rng.choice([STICKING, SLIDING_POS], size=len(pairs), p=[0.6, 0.4])
        Z, kt, net, dofs = gears(pos, pairs, status)
        assert Z.shape[1] == count_network(net, dofs).gear_modes, trial
        assert np.allclose(Z.T @ Z, np.eye(Z.shape[1]))
        assert np.linalg.norm(kt @ Z) <= 1e-12 * np.abs(kt).sum(axis=1).max()


# --------------------------------------------------------------------------- the rules on constructed evidence

def P(**kw):
    base = dict(time=0.0, step=0, vthkvth_over_vthvth=1.0, vthktotvth_over_vthvth=0.9, vkv_over_vv=1.0,
                vktotv_over_vv=0.9, null_nontrivial=0, null_total=2)
    base.update(kw)
    return Probe(**base)


def D(**kw):
    base = dict(time=0.0, n_divergent=0, n_flutter=0, n_complex_pairs=0)
    base.update(kw)
    return DynamicProbe(**base)


def test_divergence_needs_the_motion_to_follow():
    c = ClassifyCriterion()
    ev = DynamicEvidence(D(n_divergent=1, divergence_rate=0.4), [0.3, 0.95], [])
    assert dynamic_rule(ev, c)[0] == "divergence"
    ev = DynamicEvidence(D(n_divergent=1, divergence_rate=0.4), [0.3, 0.5], [])
    mech, why, _ = dynamic_rule(ev, c)
    assert mech == "" and "does not follow" in why


def test_flutter_after_divergence_and_nothing_without_a_growing_mode():
    c = ClassifyCriterion()
    both = D(n_divergent=1, divergence_rate=0.1, n_flutter=2, flutter_rate=0.2, n_complex_pairs=3)
    assert dynamic_rule(DynamicEvidence(both, [0.95], [0.99]), c)[0] == "divergence"
    assert dynamic_rule(DynamicEvidence(both, [0.2], [0.99]), c)[0] == "flutter"
    damped = D(n_complex_pairs=4, flutter_rate=-0.3)
    mech, why, _ = dynamic_rule(DynamicEvidence(damped, [], []), c)
    assert mech == "" and "-0.3" in why
    assert dynamic_rule(None, c)[0] == ""
    assert dynamic_rule(DynamicEvidence(D(ok=False, why="no force-bearing contact")), c)[0] == ""


def test_the_large_packing_classes_decide_only_what_the_rules_leave():
    ev = DynamicEvidence(D(n_divergent=1, divergence_rate=0.4), [0.97], [])
    # a stable trigger with no later change: rules 1-4 leave it unclassified, rule 5 decides
    c = classify(P(), P(), [P()] * 3, [], [], dynamics=ev)
    assert c.mechanism == "divergence" and c.dynamic_mechanism == "divergence" and "rules 1-4" in c.reason
    assert classify(P(), P(), [P()] * 3, [], [], dynamics=ev,
                    criterion=ClassifyCriterion(dynamic_classes=False)).mechanism == "unclassified"
    # a null-mode trigger stays one; what the dynamic test says is recorded beside it
    c = classify(P(), P(null_nontrivial=1), [P()] * 3, [0.95], [], dynamics=ev)
    assert c.mechanism == "null_mode" and c.dynamic_mechanism == "divergence"
    # a state that cannot be analysed is not classified by the dynamics either
    c = classify(P(ok=False, why="no force-bearing contact"), P(), [], [], [], dynamics=ev)
    assert c.mechanism == "unclassified"


def test_criterion_refuses_a_non_boolean_switch():
    with pytest.raises(gf.ParameterError, match="dynamic_classes"):
        ClassifyCriterion(dynamic_classes=1)


def test_an_ambushed_transition_is_not_taken_over_by_the_dynamics():
    from granfail.trigger.classify import LaterChange
    stable = P(vthkvth_over_vthvth=0.3, vthktotvth_over_vthvth=0.2)
    second = LaterChange(event=7, before=P(), after=P(vthkvth_over_vthvth=-1.0, vthktotvth_over_vthvth=-1.0),
                         during=[P(vkv_over_vv=-0.5)], overlaps=[], early_rate=1.0)
    ev = DynamicEvidence(D(n_flutter=1, flutter_rate=0.5, n_complex_pairs=1), [], [0.99])
    c = classify(P(), stable, [P()], [], [second], exponential_rate=10.0, dynamics=ev)
    assert c.mechanism == "ambushed" and not c.by_dynamics and c.dynamic_mechanism == "flutter"
    # the same packing with no later change that decides: rule 6 does
    c = classify(P(), stable, [P()], [], [], exponential_rate=10.0, dynamics=ev)
    assert c.mechanism == "flutter" and c.by_dynamics and c.stable_after
