"""The pebble-game mechanism count (granfail.pebble) against hand-made networks with known counts,
against the exact kinematic rank of real geometry, and against the SVD null dimension of k on DEM
states.

References used throughout: ``kinematic null`` is the nullity of ``B^T`` (B = the columns of the
configuration matrix c that carry an independent force: normal of every closed contact, tangential
of every sticking one, normal of every wall contact), from a dense numpy SVD with threshold
``1e-10 sigma_max``; ``SVD null`` is the nullity of ``k = c K S c^T`` the same way. The game must
equal the first; the second may only exceed it by friction-induced modes, which
``H_numeric - redundant`` (self-stresses of the mu-coupled equilibrium matrix beyond those of the
kinematic one) bounds from below.

The project's modules are imported by their current path, with the former flat layout as a fallback.
"""
from __future__ import annotations

from functools import cache

import numpy as np
import pytest

import granfail as gf
from granfail.dem import contacts
from granfail.mechanics import modes, stiffness
from granfail.mechanics.pebble import (
    count_network,
    network_arrays,
    WALL_AXIS,
    HypergraphPebbleGame,
    PebbleCount,
    PebbleGame,
    bars_from_status,
    count_mechanisms,
)

OPEN, STICKING, FRICTIONLESS = contacts.OPEN, contacts.STICKING, contacts.FRICTIONLESS
SLIDING_POS, SLIDING_NEG = contacts.SLIDING_POS, contacts.SLIDING_NEG
RTOL = 1e-10
LAW = gf.ContactLaw()


# ---------------------------------------------------------------- references
def nullity(a: np.ndarray) -> int:
    if a.shape[0] == 0:
        return a.shape[1]
    s = np.linalg.svd(a, compute_uv=False)
    return a.shape[1] - int(np.count_nonzero(s > RTOL * s[0])) if s.size and s[0] > 0 else a.shape[1]


def kinematic_matrix(net, dofs, bars=None, wall_bars=None) -> np.ndarray:
    """B: the columns of c that carry an independent force (for the given bars, default the statuses)."""
    c = stiffness.configuration_matrix(net, dofs).toarray()
    mg = dofs.pairs.size
    bars = bars_from_status(np.asarray(net.status)[dofs.pairs]) if bars is None else np.asarray(bars)
    wb = np.ones(dofs.wall_contacts.size, int) if wall_bars is None else np.asarray(wall_bars)
    cols = ([2 * a for a in range(mg) if bars[a] >= 1] + [2 * a + 1 for a in range(mg) if bars[a] == 2]
            + [2 * (mg + b) for b in range(wb.size) if wb[b]])
    return c[:, cols]


def kinematic_null(net, dofs) -> int:
    return nullity(kinematic_matrix(net, dofs).T)


def k_dense(net, dofs) -> np.ndarray:
    k, _ = stiffness.assemble_coo(net, LAW, dofs, geometric=False)
    return k.toarray()


def network(pos, radius, pairs, status, wall_grain=(), wall_id=()) -> gf.ContactNetwork:
    pairs = [tuple(sorted(p)) for p in pairs]
    m, mw = len(pairs), len(wall_grain)
    return gf.ContactNetwork(
        pos=np.asarray(pos, float), radius=np.asarray(radius, float), wall_pos=np.array([0.0, 1.0, 0.0, 1.0]),
        i=np.array([p[0] for p in pairs], np.int64), j=np.array([p[1] for p in pairs], np.int64),
        status=np.asarray(status, np.int8).reshape(m), fn=np.ones(m), ft=np.zeros(m),
        wall_grain=np.asarray(wall_grain, np.int64), wall_id=np.asarray(wall_id, np.int64), wall_fn=np.ones(mw))


def exact_free_count(net) -> int:
    """Kinematic null dimension of a hand-made network without walls: all four walls are kept as
    idle degrees of freedom by dof_map(remove_rattlers=False), so subtract them."""
    dofs = stiffness.dof_map(net, remove_rattlers=False)
    return kinematic_null(net, dofs) - 4


def count_free(pairs, bars, n=None) -> PebbleCount:
    pairs = np.asarray(pairs).reshape(-1, 2)
    return count_mechanisms(int(pairs.max()) + 1 if n is None else n, pairs, bars, n_walls=0)


# ---------------------------------------------------------------- hand-made networks
R = 0.1
JIT = np.random.default_rng(7)


def _jitter(pos, scale=2e-3):
    """Break the symmetries of a hand-made layout (the counts are generic ones)."""
    return np.asarray(pos, float) + JIT.uniform(-scale, scale, np.shape(pos))


def triangle():
    pos = _jitter([[0, 0], [2 * R, 0], [R, np.sqrt(3) * R]])
    return pos, np.full(3, R), [(0, 1), (1, 2), (0, 2)]


def square():
    pos = _jitter([[0, 0], [2 * R, 0], [2 * R, 2 * R], [0, 2 * R]])
    return pos, np.full(4, R), [(0, 1), (1, 2), (2, 3), (0, 3)]


def test_triangle_of_sticking_disks_is_rigid():
    pos, rad, pairs = triangle()
    c = count_free(pairs, [2, 2, 2])
    assert (c.dof, c.independent, c.redundant, c.free_spins, c.gear_modes) == (3, 6, 0, 0, 0)
    assert exact_free_count(network(pos, rad, pairs, [STICKING] * 3)) == 3
    # all sliding: a rigid triangle of centres (3 bars) and three free spins
    c = count_free(pairs, [1, 1, 1])
    assert (c.dof, c.free_spins, c.translational_dof) == (6, 3, 3)
    assert exact_free_count(network(pos, rad, pairs, [SLIDING_POS] * 3)) == 6


def test_square_of_sticking_disks_has_one_gear_mode():
    pos, rad, pairs = square()
    c = count_free(pairs, [2] * 4)
    # 12 - 8 bars: the 3 rigid motions and the counter-rotation of the even loop (Fig. 5); the
    # shear of the four centres is killed by the loop's cycle constraint
    assert (c.dof, c.gear_modes, c.free_spins, c.translational_dof, c.cycle_constraints) == (4, 1, 0, 3, 1)
    assert exact_free_count(network(pos, rad, pairs, [STICKING] * 4)) == 4
    # one contact sliding: the loop no longer locks the shear; the gear mode became a chain's
    c = count_free(pairs, [2, 2, 2, 1])
    assert (c.dof, c.gear_modes, c.translational_dof) == (5, 1, 4)
    assert exact_free_count(network(pos, rad, pairs, [STICKING] * 3 + [SLIDING_NEG])) == 5


def test_square_pinned_by_a_centre_disk_keeps_its_gear_mode():
    # the square of sticking disks around a small disk that touches all four and slides on them:
    # the centres form a rigid wheel, yet the loop still counter-rotates and the centre disk spins.
    # The plain (3,3) body-bar game says rigid (3 dof); the truth is 5.
    pos, rad, pairs = square()
    centre = pos.mean(axis=0)
    r_c = np.min(np.linalg.norm(pos - centre, axis=1)) - R
    pos = np.vstack([pos, centre])
    rad = np.append(rad, r_c)
    pairs = pairs + [(k, 4) for k in range(4)]
    bars = [2] * 4 + [1] * 4
    c = count_free(pairs, bars)
    assert (c.dof, c.gear_modes, c.free_spins, c.translational_dof, c.redundant) == (5, 1, 1, 3, 2)
    assert exact_free_count(network(pos, rad, pairs, [STICKING] * 4 + [SLIDING_POS] * 4)) == 5
    # the plain (3,3) body-bar game, for the record
    g33 = HypergraphPebbleGame([3] * 5)
    e = 0
    for (a, b), nb in zip(pairs, bars):
        for _ in range(nb):
            g33.add(e, (a, b))
            e += 1
    assert 3 * 5 - g33.rank == 3


def test_chain_of_sticking_disks():
    # a zigzag chain of 5 disks (a tree: bipartite, no loop): 3 n - 2 (n - 1) = n + 2 degrees of freedom,
    # one of them the chain's alternating gear rotation
    n = 5
    pos = _jitter([[2 * R * k * 0.9, (k % 2) * 0.87 * R] for k in range(n)])
    pos[:, 1] *= 1.0
    pairs = [(k, k + 1) for k in range(n - 1)]
    c = count_free(pairs, [2] * (n - 1))
    assert (c.dof, c.gear_modes, c.free_spins, c.translational_dof, c.redundant) == (n + 2, 1, 0, n + 1, 0)
    rad = np.full(n, R)
    assert exact_free_count(network(pos, rad, pairs, [STICKING] * (n - 1))) == n + 2


def test_disk_with_only_sliding_contacts_spins_freely():
    # three mutually touching sticking disks and the small disk in their gap, sliding on all three:
    # its centre is pinned by two of its normal bars (the third is redundant) and it spins freely
    outer = np.array([[0, 0], [2 * R, 0], [R, np.sqrt(3) * R]])
    inner = outer.mean(axis=0)
    r_in = np.linalg.norm(outer[0] - inner) - R
    pos = _jitter(np.vstack([outer, inner]), 1e-3)
    rad = np.array([R, R, R, r_in])
    pairs = [(0, 1), (1, 2), (0, 2), (0, 3), (1, 3), (2, 3)]
    c = count_free(pairs, [2, 2, 2, 1, 1, 1])
    assert (c.dof, c.free_spins, c.gear_modes, c.redundant) == (4, 1, 0, 1)
    assert exact_free_count(network(pos, rad, pairs, [STICKING] * 3 + [SLIDING_POS] * 3)) == 4
    # everything sliding (K4 of centres): 3 rigid motions and 4 spins; (3,3) plus spins would say 10
    c = count_free(pairs, [1] * 6)
    assert (c.dof, c.free_spins, c.translational_dof, c.redundant) == (7, 4, 3, 1)
    assert exact_free_count(network(pos, rad, pairs, [SLIDING_NEG] * 6)) == 7


def test_hyperstatic_cluster_counts_its_redundant_bars():
    # a hexagonal patch: a centre disk and six around, all 12 contacts sticking: rigid (3 dof) with
    # 24 rows of rank 18, i.e. 6 states of self-stress (1 in the bars, 5 among the tangential rows)
    ang = np.arange(6) * np.pi / 3
    pos = _jitter(np.vstack([[0, 0], 2 * R * np.stack([np.cos(ang), np.sin(ang)], axis=1)]))
    pairs = [(0, k) for k in range(1, 7)] + [(k, k % 6 + 1) for k in range(1, 7)]
    c = count_free(pairs, [2] * 12)
    assert (c.dof, c.rows, c.independent, c.redundant, c.gear_modes, c.free_spins) == (3, 24, 18, 6, 0, 0)
    net = network(pos, np.full(7, R), pairs, [STICKING] * 12)
    dofs = stiffness.dof_map(net, remove_rattlers=False)
    b = kinematic_matrix(net, dofs)
    assert b.shape[1] - (b.shape[0] - kinematic_null(net, dofs)) == 6     # self-stresses of the real frame
    assert exact_free_count(net) == 3


def test_walls_one_coordinate_each_and_two_trivial_translations():
    # one disk between LEFT and BOTTOM: 3 + 2 - 2 = 3 (two translations and its spin)
    c = count_mechanisms(1, np.zeros((0, 2), int), [], wall_grain=[0, 0], wall_id=[0, 2])
    assert (c.dof, c.n_walls, c.trivial, c.nontrivial, c.free_spins) == (3, 2, 3, 0, 1)
    # grain 0 on LEFT and BOTTOM, grain 1 on RIGHT and BOTTOM, sticking to each other:
    # 6 + 3 - (2 + 4) = 3: the two translations and the pair's counter-rotation (the walls kill
    # the pair's rotation)
    c = count_mechanisms(2, [[0, 1]], [2], wall_grain=[0, 0, 1, 1], wall_id=[0, 2, 1, 2])
    assert (c.dof, c.n_walls, c.gear_modes, c.nontrivial) == (3, 3, 1, 0)
    net = network(_jitter([[0.1, 0.1], [0.3, 0.12]]), [R, R], [(0, 1)], [STICKING], [0, 0, 1, 1], [0, 2, 1, 2])
    assert kinematic_null(net, stiffness.dof_map(net)) == 3
    # idle walls are not bodies unless asked (dof_map's rule)
    c2 = count_mechanisms(2, [[0, 1]], [2], wall_grain=[0, 0, 1, 1], wall_id=[0, 2, 1, 2], keep_idle_walls=True)
    assert c2.dof == c.dof + 1 and c2.n_walls == 4
    # a rigid cluster pressed on one wall by three grains: the three wall bars are 2 independent rows
    # (the common x translation and the rotation), so 9 + 1 - 8 = 2, the two translations
    pos, _rad, pairs = triangle()
    c = count_mechanisms(3, pairs, [2, 2, 2], wall_grain=[0, 1, 2], wall_id=[0, 0, 0])
    assert (c.dof, c.redundant, c.n_walls, c.nontrivial) == (2, 1, 1, 0)
    net = network(pos, np.full(3, R), pairs, [STICKING] * 3, [0, 1, 2], [0, 0, 0])
    dofs = stiffness.dof_map(net)
    assert dofs.walls.tolist() == [0] and kinematic_null(net, dofs) == 2 == count_network(net, dofs).dof
    assert WALL_AXIS == (0, 0, 1, 1)


def _square_lattice(nx, ny, status):
    """nx x ny equal disks on a square grid touching their neighbours and the walls (Fig. 5)."""
    step = 2 * R - 1e-4
    idx = np.arange(nx * ny).reshape(ny, nx)
    pos = np.stack([R + step * (idx % nx).ravel(), R + step * (idx // nx).ravel()], axis=1)
    pairs = sorted([(idx[a, b], idx[a, b + 1]) for a in range(ny) for b in range(nx - 1)]
                   + [(idx[a, b], idx[a + 1, b]) for a in range(ny - 1) for b in range(nx)])
    wg, ww = [], []
    for g in range(nx * ny):
        col, row = g % nx, g // nx
        for cond, w in ((col == 0, 0), (col == nx - 1, 1), (row == 0, 2), (row == ny - 1, 3)):
            if cond:
                wg.append(g)
                ww.append(w)
    return network(pos, np.full(nx * ny, R), pairs, [status] * len(pairs), wg, ww)


@pytest.mark.parametrize("status,expected", [(STICKING, {"trivial": 2, "rotational": 1, "nontrivial": 0}),
                                             (FRICTIONLESS, {"trivial": 18, "rotational": 0, "nontrivial": 0})])
def test_square_lattice_of_fig5_gear_mode_and_classes(status, expected):
    net = _square_lattice(4, 4, status)
    dofs = stiffness.dof_map(net)
    c = count_network(net, dofs)
    assert {"trivial": c.trivial, "rotational": c.rotational, "nontrivial": c.nontrivial} == expected
    k = k_dense(net, dofs)
    assert nullity(k) == kinematic_null(net, dofs) == c.dof


# ---------------------------------------------------------------- the generic engine
def test_hypergraph_game_is_laman_on_random_graphs():
    # (2,3) with bars only is Laman's count: the rank of the rigidity matrix at random positions
    rng = np.random.default_rng(3)
    for trial in range(30):
        n = int(rng.integers(4, 9))
        pairs = [(a, b) for a in range(n) for b in range(a + 1, n) if rng.random() < 0.5]
        if not pairs:
            continue
        x = rng.random((n, 2))
        rig = np.zeros((len(pairs), 2 * n))
        for r, (a, b) in enumerate(pairs):
            d = x[a] - x[b]
            rig[r, 2 * a:2 * a + 2], rig[r, 2 * b:2 * b + 2] = d, -d
        game = HypergraphPebbleGame([2] * n)
        for e, p in enumerate(pairs):
            game.add(e, p)
        game.check()
        assert game.rank == np.linalg.matrix_rank(rig), (n, pairs)
        # removing independent edges one by one keeps the game a basis of what is left
        for e in rng.permutation(len(pairs))[: len(pairs) // 2]:
            game.remove(int(e))
            game.check()
            left = [r for r in range(len(pairs)) if r in game]
            assert game.rank == (np.linalg.matrix_rank(rig[left]) if left else 0)


def test_hypergraph_game_on_a_multigraph_and_hyperedges():
    # a doubled bar is redundant, with or without a search (its ends may hold one bar or more)
    g = HypergraphPebbleGame([2, 2, 2])
    assert g.add(0, (0, 1)) and not g.add(1, (0, 1))
    assert g.add(2, (1, 2)) and not g.add(3, (1, 2)) and g.add(4, (0, 2)) and not g.add(5, (0, 2))
    g.check()
    assert g.rank == 3 and g.n_redundant == 3
    # a hyperedge inside a rigid triangle is redundant; on a fourth free vertex it is not
    g.add(6, (0, 1, 2))
    h = HypergraphPebbleGame([2, 2, 2, 2])
    for e, p in enumerate([(0, 1), (1, 2), (0, 2)]):
        h.add(e, p)
    assert not h.add(3, (0, 1, 2)) and h.add(4, (0, 1, 3)) and h.add(5, (1, 2, 3)) and not h.add(6, (0, 2, 3))
    assert g.rank == 3 and h.rank == 5
    # removing an independent bar of the triangle: a redundant one takes its place
    h.remove(0)
    h.check()
    assert h.rank == 5


def test_hypergraph_game_refuses_underweight_and_duplicate_hyperedges():
    g = HypergraphPebbleGame([2, 1, 1])
    with pytest.raises(ValueError):
        g.add(0, (1, 2))          # 1 + 1 pebbles < l + 1
    g.add(0, (0, 1, 2))
    with pytest.raises(KeyError):
        g.add(0, (0, 1))


# ---------------------------------------------------------------- inputs and helpers
def test_bars_from_status_follows_the_contact_codes():
    status = np.array([OPEN, STICKING, SLIDING_POS, SLIDING_NEG, FRICTIONLESS])
    assert bars_from_status(status).tolist() == [0, 2, 1, 1, 1]
    closed = status != OPEN
    assert np.array_equal(bars_from_status(status) == 1, contacts.is_sliding(status) & closed)
    with pytest.raises(ValueError):
        bars_from_status([7])


def test_bad_input_is_refused():
    with pytest.raises(ValueError):
        count_mechanisms(2, [[0, 1]], [3])
    with pytest.raises(ValueError):
        count_mechanisms(2, [[0, 0]], [1])
    with pytest.raises(ValueError):
        count_mechanisms(2, [[0, 2]], [1])
    with pytest.raises(ValueError):
        count_mechanisms(2, [[0, 1]], [1, 1])
    with pytest.raises(ValueError):
        count_mechanisms(2, [[0, 1]], [1], wall_grain=[0], wall_id=[4], keep_idle_walls=True)
    with pytest.raises(ValueError):
        PebbleGame(2, [[0, 1]], [1]).set_contact(0, 5)


# ---------------------------------------------------------------- DEM states
@cache
def prepared(n: int, seed: int):
    params = gf.SceneParams(n=n, seed=seed)
    state, _ = gf.prepare(params)
    return params, state


@cache
def loaded_snapshots(n: int, seed: int) -> tuple:
    """States of a fast vertical loading through its first failure: the pre-failure snapshots (real
    sliding contacts, the DEM's own statuses) and the final state."""
    params, state = prepared(n, seed)
    eps = 1.28e-3 * params.box_length
    res = gf.load(state.copy(), params, gf.LoadingProtocol(
        rate=10 * eps, t_max=400.0, tail=3.0, record_events=False, pre_failure_interval=0.5,
        pre_failure_snapshots=6, snapshot_interval=1e9))
    return tuple(s for _, _, s in res.snapshots if s is not None) + (res.state,)


def forced_statuses(state, rng, p_slide, p_open, whole_grains=0):
    """A copy with a share of the closed contacts opened and slid (F_t = s mu F_n), and every
    contact of ``whole_grains`` grains slid (each such grain spins freely)."""
    s = state.copy()
    closed = np.flatnonzero(s.contact_status != OPEN)
    u = rng.random(closed.size)
    s.contact_status[closed[u < p_open]] = OPEN
    slide = closed[(u >= p_open) & (u < p_open + p_slide)]
    if whole_grains:
        for g in rng.choice(s.n, whole_grains, replace=False):
            sel = closed[(s.contact_i[closed] == g) | (s.contact_j[closed] == g)]
            slide = np.union1d(slide, sel[s.contact_status[sel] != OPEN])
    sign = rng.choice([-1.0, 1.0], slide.size)
    s.contact_status[slide] = np.where(sign > 0, SLIDING_POS, SLIDING_NEG)
    s.contact_ft[slide] = sign * LAW.mu * s.contact_fn[slide]
    return s


def _states(n, seed):
    _, base = prepared(n, seed)
    rng = np.random.default_rng(1000 + seed)
    out = [("prepared", base)]
    out += [(f"loaded {k}", s) for k, s in enumerate(loaded_snapshots(n, seed))]
    out.append(("whole grains slid", forced_statuses(base, rng, 0.0, 0.0, whole_grains=max(2, n // 8))))
    for k, (ps, po) in enumerate([(0.3, 0.0), (0.5, 0.1), (0.2, 0.25), (0.8, 0.1)]):
        out.append((f"forced {ps}/{po}", forced_statuses(base, rng, ps, po)))
    return out


@pytest.mark.parametrize("n,seed", [(16, 0), (16, 1), (64, 0), (64, 1)])
def test_pebble_count_equals_the_svd_null_dimension_on_dem_states(n, seed):
    seen_nontrivial = seen_rotational = 0
    for name, state in _states(n, seed):
        net = gf.contact_network(state)
        dofs = stiffness.dof_map(net)
        if dofs.n_contacts == 0:
            continue
        c = count_network(net, dofs)
        kin = kinematic_null(net, dofs)
        k = k_dense(net, dofs)
        _, sv, vt = np.linalg.svd(k)
        null = k.shape[0] - int(np.count_nonzero(sv > RTOL * sv[0]))
        assert c.dof == kin, (name, c, kin)
        # no friction-induced mode on these states; its lower bound, the self-stresses of the
        # mu-coupled equilibrium matrix beyond the kinematic ones, agrees
        h = stiffness.hyperstaticity(net, dofs, LAW)
        assert null == c.dof, (name, null, c)
        assert h.H_numeric <= c.redundant, (name, h, c)
        cls = modes.classify_null_modes(vt[k.shape[0] - null:].T, net, dofs).counts
        assert (cls["trivial"], cls["rotational"], cls["nontrivial"]) == (c.trivial, c.rotational, c.nontrivial), \
            (name, cls, c)
        seen_nontrivial += c.nontrivial > 0
        seen_rotational += c.rotational > 0
    assert seen_nontrivial and seen_rotational      # the states do exercise every class


def test_remove_rattlers_matches_dof_map():
    for name, state in _states(64, 0)[:6]:
        net = gf.contact_network(state)
        bars = bars_from_status(net.status)
        dofs = stiffness.dof_map(net)
        direct = count_mechanisms(net.n, np.stack([net.i, net.j], axis=1), bars, net.wall_grain, net.wall_id,
                                  remove_rattlers=True)
        assert direct == count_network(net, dofs), name


def _coulomb_chord_network(s1, s2):
    """A disk g held by two sliding contacts whose Coulomb-cone edges lie on one chord (the two
    contact forces can balance each other, with no torque) between disks A and B of a rigid
    sticking chain A-C-B pinned by the walls."""
    mu = LAW.mu
    rho, r, r_c, ov = 0.1, 0.08, 0.09, 1e-6
    half = (np.pi - 2 * np.arctan(mu)) / 2
    A = np.array([0.3, 0.3])
    d = 2 * (r + rho - ov) * np.sin(half)
    B = A + [d, 0.0]
    M = (A + B) / 2
    g = M + [0.0, (r + rho - ov) * np.cos(half)]
    C = M - [0.0, np.sqrt((rho + r_c - ov) ** 2 - (d / 2) ** 2)]
    return network([A, B, C, g], [rho, rho, r_c, r], [(0, 2), (1, 2), (0, 3), (1, 3)],
                   [STICKING, STICKING, s1, s2], wall_grain=[0, 1, 2, 0, 1], wall_id=[0, 1, 2, 2, 2])


def test_friction_induced_null_mode_is_what_the_svd_adds_to_the_count():
    # on the chord the mu-coupled equilibrium matrix has one self-stress the kinematic matrix has
    # not: k gets one null mode the game cannot see; off the chord (other signs) none
    net = _coulomb_chord_network(SLIDING_NEG, SLIDING_POS)
    dofs = stiffness.dof_map(net)
    c = count_network(net, dofs)
    assert c.dof == kinematic_null(net, dofs)
    h = stiffness.hyperstaticity(net, dofs, LAW)
    assert nullity(k_dense(net, dofs)) - c.dof == 1 == h.H_numeric - c.redundant
    net = _coulomb_chord_network(SLIDING_POS, SLIDING_POS)
    dofs = stiffness.dof_map(net)
    c = count_network(net, dofs)
    assert nullity(k_dense(net, dofs)) == c.dof == kinematic_null(net, dofs)
    assert stiffness.hyperstaticity(net, dofs, LAW).H_numeric == c.redundant


# ---------------------------------------------------------------- incremental updates
@pytest.mark.parametrize("n,seed", [(64, 0), (64, 1)])
def test_incremental_updates_equal_a_fresh_game(n, seed):
    _, state = prepared(n, seed)
    state = loaded_snapshots(n, seed)[0]
    net = gf.contact_network(state)
    dofs = stiffness.dof_map(net)
    arr = network_arrays(net, dofs)
    bars = arr["bars_per_contact"].astype(int).copy()
    wbars = np.ones(arr["wall_grain"].size, int)
    kw = {"wall_grain": arr["wall_grain"], "wall_id": arr["wall_id"], "n_walls": arr["n_walls"], "order": arr["order"]}
    game = PebbleGame(arr["n_bodies"], arr["pairs"], bars, wall_bars=wbars, **kw)
    rng = np.random.default_rng(seed)
    for step in range(160):
        if rng.random() < 0.9:
            c = int(rng.integers(bars.size))
            bars[c] = rng.choice(3, p=[0.2, 0.35, 0.45])     # sticking <-> sliding <-> open, any way
            game.set_contact(c, bars[c])
        else:
            b = int(rng.integers(wbars.size))
            wbars[b] = int(rng.random() < 0.6)
            game.set_wall_contact(b, wbars[b])
        game.game.check()
        fresh = PebbleGame(arr["n_bodies"], arr["pairs"], bars, wall_bars=wbars, **kw)
        assert game.count() == fresh.count(), step
        assert game.cycle_constraints() == fresh.cycle_constraints(), step
        if step % 20 == 0:
            # and the count is the kinematic null dimension of the changed network (same bodies)
            assert game.count().dof == nullity(kinematic_matrix(net, dofs, bars, wbars).T), step


def test_set_status_and_returning_to_the_start():
    state = loaded_snapshots(16, 0)[0]
    net = gf.contact_network(state)
    dofs = stiffness.dof_map(net)
    arr = network_arrays(net, dofs)
    game = PebbleGame(arr["n_bodies"], arr["pairs"], arr["bars_per_contact"], arr["wall_grain"], arr["wall_id"],
                      n_walls=arr["n_walls"], order=arr["order"])
    start = game.count()
    status = np.asarray(net.status)[dofs.pairs]
    for c in range(status.size):
        game.set_status(c, SLIDING_POS)
    assert game.count().free_spins == dofs.n_grains and game.count().gear_modes == 0
    for c in range(status.size):
        game.set_status(c, int(status[c]))
    assert game.count() == start


# ---------------------------------------------------------------- rigid clusters
def _moves_rigidly(Z, pts, idx) -> bool:
    rig = np.zeros((2 * len(idx), 3))
    rig[0::2, 0] = rig[1::2, 1] = 1.0
    rig[0::2, 2], rig[1::2, 2] = -pts[idx, 1], pts[idx, 0]
    q, _ = np.linalg.qr(rig)
    rows = np.ravel([[3 * v, 3 * v + 1] for v in idx])
    zs = Z[rows]
    return float(np.abs(zs - q @ (q.T @ zs)).max(initial=0.0)) < 1e-8


def test_rigid_clusters_match_the_null_space():
    _, base = prepared(64, 0)
    state = forced_statuses(base, np.random.default_rng(5), 0.4, 0.2)
    net = gf.contact_network(state)
    dofs = stiffness.dof_map(net)
    arr = network_arrays(net, dofs)
    game = PebbleGame(arr["n_bodies"], arr["pairs"], arr["bars_per_contact"], arr["wall_grain"], arr["wall_id"],
                      n_walls=arr["n_walls"], order=arr["order"])
    assert game.count().dof == kinematic_null(net, dofs)
    label = game.rigid_clusters()
    game.game.check()
    closed = arr["bars_per_contact"] > 0
    assert np.all(label[closed] >= 0) and np.all(label[~closed] == -1)
    b = kinematic_matrix(net, dofs)
    _, sv, vt = np.linalg.svd(b.T)
    Z = vt[int(np.count_nonzero(sv > RTOL * sv[0])):].T
    pts = net.pos[dofs.grains]
    pairs = arr["pairs"]
    for lab in np.unique(label[closed]):
        members = np.unique(pairs[label == lab].ravel())
        assert _moves_rigidly(Z, pts, members), lab
    # bars meeting at a grain but in different clusters hinge there
    sizes = np.bincount(label[closed])
    assert sizes.max() > 3 and np.count_nonzero(sizes == 1) > 0
    for c in np.flatnonzero(closed):
        for d in np.flatnonzero(closed & (label != label[c])):
            shared = set(pairs[c]) & set(pairs[d])
            if shared and d > c:
                assert not _moves_rigidly(Z, pts, np.unique(np.r_[pairs[c], pairs[d]])), (c, d)
