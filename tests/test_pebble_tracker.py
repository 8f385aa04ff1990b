"""The mechanism count of successive states of one packing (PebbleTracker) and the contacts a
PebbleGame takes after it is made: each count equals that of a fresh game on the state alone."""
from __future__ import annotations

from functools import cache

import numpy as np
import pytest

import granfail as gf
from granfail.dem import contacts
from granfail.mechanics import stiffness
from granfail.mechanics.pebble import PebbleGame, PebbleTracker, count_mechanisms, count_network, network_arrays

OPEN, SLIDING_POS, SLIDING_NEG = contacts.OPEN, contacts.SLIDING_POS, contacts.SLIDING_NEG
MU = gf.ContactLaw().mu


@cache
def loaded(n: int, seed: int):
    """A state of a fast vertical loading shortly before its first failure (the DEM's own
    sliding contacts)."""
    params = gf.SceneParams(n=n, seed=seed)
    state, _ = gf.prepare(params)
    eps = 1.28e-3 * params.box_length
    res = gf.load(state.copy(), params, gf.LoadingProtocol(
        rate=10 * eps, t_max=400.0, tail=3.0, record_events=False, pre_failure_interval=0.5,
        pre_failure_snapshots=2, snapshot_interval=1e9))
    return [s for _, _, s in res.snapshots if s is not None][0]


def changed(state, rng, p_slide, p_open):
    """A copy with a share of the closed contacts opened and a share slid (F_t = s mu F_n)."""
    s = state.copy()
    closed = np.flatnonzero(s.contact_status != OPEN)
    u = rng.random(closed.size)
    s.contact_status[closed[u < p_open]] = OPEN
    slide = closed[(u >= p_open) & (u < p_open + p_slide)]
    sign = rng.choice([-1.0, 1.0], slide.size)
    s.contact_status[slide] = np.where(sign > 0, SLIDING_POS, SLIDING_NEG)
    s.contact_ft[slide] = sign * MU * s.contact_fn[slide]
    return s


def _count(tracker, state):
    net = gf.contact_network(state)
    dofs = stiffness.dof_map(net)
    return tracker.count(net, dofs), net, dofs


@pytest.mark.parametrize("n,seed", [(64, 0), (128, 1)])
def test_tracker_counts_equal_fresh_games_along_a_sequence(n, seed):
    base = loaded(n, seed)
    rng = np.random.default_rng(seed)
    # states that open contacts (rattlers appear), close them again (contacts the game has not
    # seen with a bar enter it), slide and re-stick: each from the last by many contacts
    sequence = [base, changed(base, rng, 0.2, 0.3), base, changed(base, rng, 0.5, 0.05),
                changed(base, rng, 0.0, 0.45), changed(base, rng, 0.8, 0.0), base]
    tracker = PebbleTracker(rebuild_fraction=1.0)     # never made afresh: every change applied
    rattlers = set()
    for k, state in enumerate(sequence):
        c, net, dofs = _count(tracker, state)
        fresh = count_network(net, dofs)
        assert c == fresh, k
        # the same count as the game on the DOF map's bodies alone, in a spatial order
        assert c == count_mechanisms(**network_arrays(net, dofs), keep_idle_walls=True), k
        tracker.game.game.check()
        rattlers.add(dofs.n_rattlers)
    assert tracker.rebuilds == 1 and tracker.changes > 0
    assert len(rattlers) > 1                         # the body set did change along the sequence


def test_tracker_makes_the_game_afresh_for_far_states_and_other_packings():
    a, b = loaded(64, 0), loaded(128, 1)
    tracker = PebbleTracker(rebuild_fraction=0.0)    # any change: afresh
    _count(tracker, a)
    _count(tracker, a)
    assert tracker.rebuilds == 1                     # nothing changed: the game is kept
    c, net, dofs = _count(tracker, changed(a, np.random.default_rng(3), 0.3, 0.1))
    assert tracker.rebuilds == 2 and tracker.changes == 0
    assert c == count_network(net, dofs)
    c, net, dofs = _count(tracker, b)                # another packing (another N)
    assert tracker.rebuilds == 3 and c == count_network(net, dofs)


def test_contacts_added_to_a_game_equal_a_fresh_game():
    state = loaded(64, 0)
    net = gf.contact_network(state)
    dofs = stiffness.dof_map(net)
    arr = network_arrays(net, dofs)
    pairs, bars = arr["pairs"], arr["bars_per_contact"].astype(int)
    ranks = np.random.default_rng(0).permutation(pairs.shape[0]) * 7 + 3
    wkw = {"wall_grain": arr["wall_grain"], "wall_id": arr["wall_id"], "n_walls": arr["n_walls"]}
    fresh = PebbleGame(arr["n_bodies"], pairs, bars, ranks=ranks, **wkw)
    first = np.arange(pairs.shape[0]) % 3 == 0
    game = PebbleGame(arr["n_bodies"], pairs[first], bars[first], ranks=ranks[first], **wkw)
    for c in np.flatnonzero(~first):
        new = game.add_contact(pairs[c, 0], pairs[c, 1], ranks[c])
        assert game.count().rows == sum(game.bars) + sum(game.wbars)    # an added contact is open
        game.set_contact(new, bars[c])
    game.game.check()
    assert game.count() == fresh.count()
    # cycle constraints are named by contact index, which differ: compare their grain sets
    assert sorted(game.cycle_constraints().values()) == sorted(fresh.cycle_constraints().values())


def test_added_wall_contact_closes_like_a_given_one():
    # two grains in a sticking contact, one against wall 0 from the start, one added
    given = PebbleGame(2, [[0, 1]], [2], wall_grain=[0, 1], wall_id=[0, 0], n_walls=1)
    game = PebbleGame(2, [[0, 1]], [2], wall_grain=[0], wall_id=[0], n_walls=1)
    b = game.add_wall_contact(1, 0)
    assert b == 1 and game.count().rows == given.count().rows - 1
    game.set_wall_contact(b, 1)
    assert game.count() == given.count()


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="distinct integer"):
        PebbleGame(3, [[0, 1], [1, 2]], [2, 2], ranks=[4, 4])
    with pytest.raises(ValueError, match="order or ranks"):
        PebbleGame(3, [[0, 1]], [2], order=[0.0], ranks=[1])
    game = PebbleGame(3, [[0, 1]], [2], ranks=[5])
    with pytest.raises(ValueError, match="rank 5"):
        game.add_contact(1, 2, 5)
    with pytest.raises(ValueError, match="two distinct grains"):
        game.add_contact(2, 2, 6)
    with pytest.raises(ValueError, match="no grain"):
        game.add_wall_contact(0, 4)
    with pytest.raises(ValueError, match="rebuild_fraction"):
        PebbleTracker(rebuild_fraction=2)
