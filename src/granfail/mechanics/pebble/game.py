"""The mechanism count of a disk packing: spins and gear modes exactly, the centres and walls by
the hypergraph game, incremental across status changes (docs/method/pebble.md)."""
from __future__ import annotations

from collections import deque

import numpy as np

from ...dem.contacts import find_rattlers
from .common import _GRAIN_PEBBLES, _L, _WALL_PEBBLES, PebbleCount, bars_from_status
from .hypergraph import HypergraphPebbleGame


_BASIS, _SAME, _HANDCUFF = 0, 1, 2


def _frame_kinds(edges, pi, pj, index):
    """Greedy pass of the frame matroid of the signless incidence over ``edges`` (in order;
    ``index`` maps their grains to 0..k-1): per edge BASIS (raises the rank: joins two
    components not both holding an odd loop, or closes the first odd loop of a component),
    SAME (closes an even walk inside a component) or HANDCUFF (joins two components that both
    hold an odd loop). Returns (kinds, odd), odd telling whether the edges hold an odd loop."""
    k = len(index)
    parent = list(range(k))
    parity = [0] * k          # parity to the parent
    odd = [False] * k
    kinds = []
    append = kinds.append
    any_odd = False
    for c in edges:
        # find with path compression, accumulating parity
        x = index[pi[c]]
        px = 0
        r = x
        while parent[r] != r:
            px ^= parity[r]
            r = parent[r]
        ra, pa = r, px
        while parent[x] != ra:            # compress: point at the root, parity to the root
            nxt = parent[x]
            p_here = px
            px ^= parity[x]
            parent[x], parity[x] = ra, p_here
            x = nxt
        y = index[pj[c]]
        py = 0
        r = y
        while parent[r] != r:
            py ^= parity[r]
            r = parent[r]
        rb, pb = r, py
        while parent[y] != rb:
            nxt = parent[y]
            p_here = py
            py ^= parity[y]
            parent[y], parity[y] = rb, p_here
            y = nxt
        if ra != rb:
            if odd[ra] and odd[rb]:
                append(_HANDCUFF)
                continue
            parent[rb] = ra
            parity[rb] = pa ^ pb ^ 1
            odd[ra] = odd[ra] or odd[rb]
            append(_BASIS)
        elif pa == pb and not odd[ra]:    # an odd loop: the component stops being bipartite
            odd[ra] = True
            any_odd = True
            append(_BASIS)
        else:
            append(_SAME)
    return kinds, any_odd


class PebbleGame:
    """The mechanism count of a disk packing, updated contact by contact.

    ``n_grains`` grains (bodies 0..n_grains-1), ``pairs`` (m, 2) grain
    contacts with ``bars`` (m,) in {0, 1, 2} (open, sliding, sticking),
    ``wall_grain``/``wall_id`` the grain-wall contacts (wall ids
    ``0..n_walls-1``) with ``wall_bars`` in {0, 1}. ``order`` (m,): the key
    by which sticking contacts are processed for the cycle constraints
    (default: the index); a spatial key (e.g. the contact midpoint along a
    sweep) gives the most local ones. The body set is fixed: a grain or wall
    without any contact keeps its degrees of freedom (3 and 1).

    :meth:`set_contact` and :meth:`set_wall_contact` change one contact;
    :meth:`count` returns a :class:`PebbleCount`. The state after any
    sequence of changes equals that of a fresh game on the final network
    (same cycle constraints, same counts). See the module docstring for the
    formulation and the cost.
    """

    def __init__(self, n_grains: int, pairs, bars, wall_grain=(), wall_id=(), wall_bars=None,
                 n_walls: int = 4, order=None, ranks=None):
        self.n = int(n_grains)
        self.n_walls = int(n_walls)
        pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
        m = pairs.shape[0]
        self.m = m
        bars = np.asarray(bars, np.int64).reshape(-1) if m else np.zeros(0, np.int64)
        if bars.shape[0] != m:
            raise ValueError(f"{m} contacts but {bars.shape[0]} bar counts")
        if m and (pairs.min() < 0 or pairs.max() >= self.n):
            raise ValueError("a contact names a grain outside 0..n_grains-1")
        if m and np.any(pairs[:, 0] == pairs[:, 1]):
            raise ValueError("a contact joins a grain to itself")
        if np.any((bars < 0) | (bars > 2)):
            raise ValueError("bars per contact must be 0, 1 or 2")
        wall_grain = np.asarray(wall_grain, np.int64).reshape(-1)
        wall_id = np.asarray(wall_id, np.int64).reshape(-1)
        mw = wall_grain.shape[0]
        self.mw = mw
        if wall_id.shape[0] != mw:
            raise ValueError("wall_grain and wall_id differ in length")
        if mw and (wall_id.min() < 0 or wall_id.max() >= self.n_walls):
            raise ValueError(f"wall ids must be in 0..{self.n_walls - 1}")
        if mw and (wall_grain.min() < 0 or wall_grain.max() >= self.n):
            raise ValueError("a wall contact names a grain outside 0..n_grains-1")
        wbars = np.ones(mw, np.int64) if wall_bars is None else np.asarray(wall_bars, np.int64).reshape(-1)
        if wbars.shape[0] != mw or np.any((wbars < 0) | (wbars > 1)):
            raise ValueError("wall_bars must be 0 or 1 per wall contact")
        if ranks is not None:
            if order is not None:
                raise ValueError("give order or ranks, not both")
            rank = np.asarray(ranks, np.int64).reshape(-1)
            if rank.shape[0] != m or np.unique(rank).shape[0] != m:
                raise ValueError("ranks must be one distinct integer per contact")
            self._rank_l = rank.tolist()
        else:
            key = np.arange(m, dtype=float) if order is None else np.asarray(order, float).reshape(-1)
            if key.shape[0] != m:
                raise ValueError("order needs one key per contact")
            # rank of each contact in the processing order (ties by index): a strict total order
            rank = np.empty(m, np.int64)
            rank[np.lexsort((np.arange(m), key))] = np.arange(m)
            self._rank_l = rank.tolist()
        self._rank_set = set(self._rank_l)
        self._pi = pairs[:, 0].tolist()
        self._pj = pairs[:, 1].tolist()
        self._wg = wall_grain.tolist()
        self._wid = wall_id.tolist()
        self.bars = bars.tolist()
        self.wbars = wbars.tolist()
        # translational game: grains, walls, the extra wall vertex X
        self._x = self.n + self.n_walls
        self.game = HypergraphPebbleGame([_GRAIN_PEBBLES] * self.n + [_WALL_PEBBLES] * self.n_walls + [1], _L)
        # sticking graph: adjacency, components, kinds and cycle walks
        self._sadj: list[dict] = [{} for _ in range(self.n)]
        self._adj_cache: dict[int, list] = {}
        self._comp = [-1] * self.n
        self._comps: dict[int, dict] = {}
        self._next_comp = 0
        self._kind: dict[int, int] = {}
        self._walks: dict[int, tuple] = {}      # g -> (grains of its cycle constraint, BFS depths)
        self._gear = 0
        self._isolated = self.n
        self._n_rows = sum(self.bars) + sum(self.wbars)      # 1 or 2 bars per grain contact, 1 per wall
        stick = [c for c in range(m) if self.bars[c] == 2]
        for c in stick:
            self._sadj[self._pi[c]][c] = None
            self._sadj[self._pj[c]][c] = None
        done = set()
        for c in stick:
            for v in (self._pi[c], self._pj[c]):
                if v not in done:
                    verts = self._component_of(v)
                    done.update(verts)
                    self._register(verts)
        for g, kind in self._kind.items():
            if kind != _BASIS:
                self._walks[g] = self._walk(g, kind)
        # every row into the game. The rank does not depend on the order; this one keeps the
        # searches short (measured): the wall bars first (their grains are still free, so no
        # search), then the normal bars between the least connected grains first (the
        # over-constrained, hyperstatic regions form last and their bars are then rejected
        # inside labelled tight regions), then the cycle constraints, most of them redundant.
        for b in range(mw):
            if self.wbars[b]:
                self.game.add(self._eid_wall(b), self._wall_row(b))
        closed = [c for c in range(m) if self.bars[c] >= 1]
        deg = [0] * self.n
        for c in closed:
            deg[self._pi[c]] += 1
            deg[self._pj[c]] += 1
        for g in self._wg:
            deg[g] += 1
        closed.sort(key=lambda c: (deg[self._pi[c]] + deg[self._pj[c]], self._rank_l[c]))
        for c in closed:
            self.game.add(self._eid_normal(c), (self._pi[c], self._pj[c]))
        for c in sorted(self._walks, key=self._rank_l.__getitem__):
            self.game.add(self._eid_cycle(c), self._walks[c][0])

    # -- ids in the translational game: disjoint for any number of contacts, so that contacts can
    # be added (a normal bar's id is a multiple of 3)
    def _eid_normal(self, c: int) -> int:
        return 3 * c

    def _eid_wall(self, b: int) -> int:
        return 3 * b + 1

    def _eid_cycle(self, g: int) -> int:
        return 3 * g + 2

    def _wall_row(self, b: int) -> tuple:
        return (self._wg[b], self.n + self._wid[b], self._x)

    # -- changes
    def add_contact(self, i: int, j: int, rank: int) -> int:
        """A new, open grain contact between grains i and j, processed at ``rank`` (an integer
        distinct from every other contact's rank, on the scale of the constructor's ``ranks``);
        its index. Close it with :meth:`set_contact`."""
        i, j, rank = int(i), int(j), int(rank)
        if not (0 <= i < self.n and 0 <= j < self.n) or i == j:
            raise ValueError(f"a contact needs two distinct grains of 0..{self.n - 1}, not ({i}, {j})")
        if rank in self._rank_set:
            raise ValueError(f"rank {rank} is another contact's")
        self._rank_set.add(rank)
        self._pi.append(i)
        self._pj.append(j)
        self._rank_l.append(rank)
        self.bars.append(0)
        self.m += 1
        return self.m - 1

    def add_wall_contact(self, grain: int, wall: int) -> int:
        """A new, open contact of ``grain`` with ``wall``; its index. Close it with
        :meth:`set_wall_contact`."""
        grain, wall = int(grain), int(wall)
        if not (0 <= grain < self.n and 0 <= wall < self.n_walls):
            raise ValueError(f"no grain {grain} or wall {wall} in this game")
        self._wg.append(grain)
        self._wid.append(wall)
        self.wbars.append(0)
        self.mw += 1
        return self.mw - 1

    def set_wall_contact(self, b: int, bars: int) -> None:
        """Open (0) or close (1) grain-wall contact ``b``."""
        bars = int(bars)
        if bars not in (0, 1):
            raise ValueError("a wall contact has 0 or 1 bar")
        b = int(b)
        if self.wbars[b] == bars:
            return
        if bars:
            self.game.add(self._eid_wall(b), self._wall_row(b))
        else:
            self.game.remove(self._eid_wall(b))
        self._n_rows += bars - self.wbars[b]
        self.wbars[b] = bars

    def set_contact(self, c: int, bars: int) -> None:
        """Set grain contact ``c`` to ``bars`` (0 open, 1 sliding, 2 sticking) and update the game."""
        bars = int(bars)
        if bars not in (0, 1, 2):
            raise ValueError("a grain contact has 0, 1 or 2 bars")
        c = int(c)
        old = self.bars[c]
        if old == bars:
            return
        self._n_rows += bars - old
        if old == 2:                       # the tangential bar leaves first
            self.bars[c] = bars
            self._sticking_changed(c, False)
        if (old >= 1) != (bars >= 1):
            if bars >= 1:
                self.game.add(self._eid_normal(c), (self._pi[c], self._pj[c]))
            else:
                self.game.remove(self._eid_normal(c))
        self.bars[c] = bars
        if bars == 2:
            self._sticking_changed(c, True)

    def set_status(self, c: int, status: int) -> None:
        """:meth:`set_contact` from a contact status code (see :func:`bars_from_status`)."""
        self.set_contact(c, int(bars_from_status([status])[0]))

    # -- the sticking graph
    def _adj(self, v: int) -> list:
        """Sticking contacts of grain v sorted by processing rank (cached)."""
        a = self._adj_cache.get(v)
        if a is None:
            a = sorted(self._sadj[v], key=self._rank_l.__getitem__)
            self._adj_cache[v] = a
        return a

    def _component_of(self, g: int) -> list:
        seen = {g}
        queue = [g]
        sadj, pi, pj = self._sadj, self._pi, self._pj
        for v in queue:
            for c in sadj[v]:
                u = pj[c] if pi[c] == v else pi[c]
                if u not in seen:
                    seen.add(u)
                    queue.append(u)
        return queue

    def _register(self, verts: list) -> None:
        """A sticking component (>= 2 grains): its id, bipartiteness and the kind of its contacts."""
        cid = self._next_comp
        self._next_comp += 1
        sadj, rank, pi = self._sadj, self._rank_l, self._pi
        edges = [c for v in verts for c in sadj[v] if pi[c] == v]
        edges.sort(key=rank.__getitem__)
        kinds, odd = _frame_kinds(edges, pi, self._pj, {v: i for i, v in enumerate(verts)})
        self._kind.update(zip(edges, kinds))
        comp = self._comp
        for v in verts:
            comp[v] = cid
        self._isolated -= len(verts)
        self._comps[cid] = {"verts": verts, "bipartite": not odd, "edges": edges}
        if not odd:
            self._gear += 1

    def _forget(self, cid: int) -> dict:
        info = self._comps.pop(cid)
        for v in info["verts"]:
            self._comp[v] = -1
        self._isolated += len(info["verts"])
        if info["bipartite"]:
            self._gear -= 1
        return info

    def _ball(self, sources, radius: int) -> dict:
        """Graph distances (sticking contacts) from ``sources``, up to ``radius``."""
        dist = {s: 0 for s in sources}
        frontier = list(dist)
        sadj, pi, pj = self._sadj, self._pi, self._pj
        for d in range(1, radius + 1):
            nxt = []
            for v in frontier:
                for c in sadj[v]:
                    u = pj[c] if pi[c] == v else pi[c]
                    if u not in dist:
                        dist[u] = d
                        nxt.append(u)
            if not nxt:
                break
            frontier = nxt
        return dist

    def _sticking_changed(self, c: int, added: bool) -> None:
        """Sticking contact c appeared or went: re-derive the component(s) involved and update
        the cycle constraints that can change (see the module docstring).

        A contact g's kind depends only on the contacts ranked before it, and its walk is a
        BFS among those: only contacts ranked after c can change, and a walk only if its kind
        changed or its BFS could reach an end of c, i.e. if an end of c lies within (depth - 1)
        of the BFS start in the sticking graph with c (distances there are lower bounds of the
        distances among the earlier contacts, with or without c)."""
        a, b = self._pi[c], self._pj[c]
        rc = self._rank_l[c]
        old_ids = {self._comp[a], self._comp[b]} - {-1}
        old_edges = set()
        radius = 0
        for cid in old_ids:
            info = self._forget(cid)
            old_edges.update(info["edges"])
        for g in old_edges:
            w = self._walks.get(g)
            if w is not None and self._rank_l[g] > rc:
                radius = max(radius, max(w[1]) - 1)
        old_kind = {g: self._kind.pop(g) for g in old_edges}
        if not added:
            dist = self._ball((a, b), radius)           # with c still there
            del self._sadj[a][c]
            del self._sadj[b][c]
        else:
            self._sadj[a][c] = None
            self._sadj[b][c] = None
            dist = self._ball((a, b), radius)
        self._adj_cache.pop(a, None)
        self._adj_cache.pop(b, None)
        done = set()
        for v in (a, b):
            if v not in done:
                verts = self._component_of(v)
                done.update(verts)
                if len(verts) > 1:
                    self._register(verts)
        # which walks to redo
        redo = set()
        new_edges = old_edges | {c} if added else old_edges - {c}
        for g in new_edges:
            k = self._kind[g]
            if k != _BASIS and old_kind.get(g) != k:
                redo.add(g)
        rank, pi, pj, walks = self._rank_l, self._pi, self._pj, self._walks
        for v, d in dist.items():
            for g in self._sadj[v]:
                w = walks.get(g)
                if w is None or g in redo or rank[g] <= rc or self._kind[g] == _BASIS:
                    continue
                depths = w[1]
                if (v == pi[g] and d <= depths[0] - 1) or (len(depths) == 2 and v == pj[g] and d <= depths[1] - 1):
                    redo.add(g)
        # update the walks and the game
        gone = [g for g in old_edges if g in walks and (g not in self._kind or self._kind[g] == _BASIS)]
        for g in gone:
            del walks[g]
            self.game.remove(self._eid_cycle(g))
        if not added and c in walks:             # c itself, if it defined a cycle constraint
            del walks[c]
            self.game.remove(self._eid_cycle(c))
        for g in sorted(redo, key=rank.__getitem__):
            new = self._walk(g, self._kind[g])
            old = walks.get(g)
            walks[g] = new
            if old is None:
                self.game.add(self._eid_cycle(g), new[0])
            elif old[0] != new[0]:
                self.game.remove(self._eid_cycle(g))
                self.game.add(self._eid_cycle(g), new[0])

    def _odd_walk(self, start: tuple, goal: tuple, before: int):
        """Shortest walk from ``start`` to ``goal`` on the parity double cover of the sticking
        contacts ranked below ``before`` (BFS, ties by rank); its contacts, goal back to start."""
        rank, pi, pj, adj = self._rank_l, self._pi, self._pj, self._adj
        prev = {start: None}
        queue = deque([start])
        while queue:
            node = queue.popleft()
            v, p = node
            for c in adj(v):
                if rank[c] >= before:
                    break               # sorted by rank: the rest are later
                u = pj[c] if pi[c] == v else pi[c]
                nxt = (u, p ^ 1)
                if nxt not in prev:
                    prev[nxt] = (node, c)
                    if nxt == goal:
                        walk = []
                        while prev[nxt] is not None:
                            nxt, e = prev[nxt]
                            walk.append(e)
                        return walk
                    queue.append(nxt)
        return None

    def _walk(self, g: int, kind: int) -> tuple:
        """(grains, BFS depths) of the cycle constraint of frame-dependent sticking contact g:
        the shortest even closed walk through g among contacts earlier than g (a -> b by an odd
        walk, then g), or, if g joins two components each with an odd loop, the handcuff: the
        shortest odd closed walk at a, g, the shortest odd closed walk at b, g again."""
        rg = self._rank_l[g]
        a, b = self._pi[g], self._pj[g]
        if kind == _SAME:
            walk = self._odd_walk((a, 0), (b, 1), rg)
            if walk is None:
                raise AssertionError(f"contact {g} closes no even walk")
            seq, depths = [g] + walk, (len(walk),)
        else:
            wa = self._odd_walk((a, 0), (a, 1), rg)
            wb = self._odd_walk((b, 0), (b, 1), rg)
            if wa is None or wb is None:
                raise AssertionError(f"contact {g} joins components without an odd loop")
            seq, depths = wa + [g] + wb + [g], (len(wa), len(wb))
        coef = {}
        sign = 1
        for e in seq:                               # alternating signs along the closed walk
            coef[e] = coef.get(e, 0) + sign
            sign = -sign
        pi, pj = self._pi, self._pj
        support = set()
        for e, k in coef.items():
            if k:
                support.add(pi[e])
                support.add(pj[e])
        return tuple(sorted(support)), depths

    # -- results
    def count(self, idle_grains: int = 0, idle_walls: int = 0) -> PebbleCount:
        """The count, leaving out ``idle_grains`` grains and ``idle_walls`` walls of the game
        that have no contact with a bar (bodies of the game that the framework counted does not
        have, such as rattlers: each would add its 3 or 1 degrees of freedom and nothing else)."""
        n, nw = self.n - int(idle_grains), self.n_walls - int(idle_walls)
        rank_u = self.game.rank
        free_spins = self._isolated - int(idle_grains)
        gear = self._gear
        independent = rank_u + n - free_spins - gear
        rows = self._n_rows
        trans_dof = _GRAIN_PEBBLES * n + nw - rank_u
        dof = 3 * n + nw - independent
        trivial = (2 + free_spins) if n else 0
        return PebbleCount(
            n_grains=n, n_walls=nw, rows=rows, independent=independent, redundant=rows - independent, dof=dof,
            free_spins=free_spins, gear_modes=gear, translational_dof=trans_dof, trivial=trivial,
            rotational=gear, nontrivial=(trans_dof - 2) if n else trans_dof, mechanisms=dof - trivial,
            sticking_components=len(self._comps), cycle_constraints=len(self._walks),
            redundant_translational=self.game.n_redundant)

    def cycle_constraints(self) -> dict:
        """{sticking contact g: grains of the cycle constraint it defines}."""
        return {g: w[0] for g, w in self._walks.items()}

    def gear_clusters(self) -> list:
        """Grains of each bipartite sticking component (one gear mode each)."""
        return [sorted(info["verts"]) for info in self._comps.values() if info["bipartite"]]

    def rigid_clusters(self) -> np.ndarray:
        """Rigid clusters of the translational framework: a label per grain contact (its normal
        bar; -1 for an open contact), equal for bars that keep their relative positions in every
        motion of centres and walls (cycle constraints included), after Jacobs & Hendrickson.
        Bars of one cluster can still carry gear modes and free spins (rotations only). Cost:
        about one pebble search per grain on a cluster border, O(n m) in the worst case."""
        label = np.full(self.m, -1, np.int64)
        nxt = 0
        for c in sorted(range(self.m), key=self._rank_l.__getitem__):
            if self.bars[c] == 0 or label[c] >= 0:
                continue
            members = self.game.rigid_with((self._pi[c], self._pj[c]))
            for v in members:
                if v >= self.n:
                    continue
                for f in self.game.incident[v]:
                    if f % 3 == 0 and label[f // 3] < 0 and self._pi[f // 3] in members and self._pj[f // 3] in members:
                        label[f // 3] = nxt
            nxt += 1
        return label

    def free_spin_grains(self) -> np.ndarray:
        """Grains without a sticking contact (each spins freely)."""
        return np.flatnonzero(np.asarray(self._comp) < 0)


def count_mechanisms(n_bodies: int, pairs, bars_per_contact, wall_grain=(), wall_id=(), wall_bars=None,
                     n_walls: int = 4, keep_idle_walls: bool = False, remove_rattlers: bool = False,
                     order=None) -> PebbleCount:
    """One-shot :class:`PebbleCount` of a contact network given as arrays.

    ``n_bodies`` grains; ``pairs`` (m, 2) grain contacts with
    ``bars_per_contact`` in {0, 1, 2} (see :func:`bars_from_status`);
    ``wall_grain``, ``wall_id`` (wall ids in ``0..n_walls-1``) the grain-wall
    contacts, ``wall_bars`` 0/1 each (default all closed). Walls without a
    closed contact are not degrees of freedom unless ``keep_idle_walls``
    (the rule of the stiffness module's ``dof_map``). With
    ``remove_rattlers`` the grains of :func:`granfail.dem.contacts.find_rattlers` (over the
    contacts with bars) are removed
    with their contacts first; otherwise every grain is a body. ``order``:
    see :class:`PebbleGame`.
    """
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    bars = np.asarray(bars_per_contact, np.int64).reshape(-1)
    wall_grain = np.asarray(wall_grain, np.int64).reshape(-1)
    wall_id = np.asarray(wall_id, np.int64).reshape(-1)
    wbars = np.ones(wall_grain.size, np.int64) if wall_bars is None else np.asarray(wall_bars, np.int64).reshape(-1)
    order = None if order is None else np.asarray(order, float).reshape(-1)
    n = int(n_bodies)
    if remove_rattlers:
        closed = bars > 0
        rattler = find_rattlers(n, pairs[closed, 0], pairs[closed, 1], wall_grain[wbars > 0])
        keep = np.flatnonzero(~rattler)
        slot = np.full(n, -1, np.int64)
        slot[keep] = np.arange(keep.size)
        pk = ~(rattler[pairs[:, 0]] | rattler[pairs[:, 1]]) if pairs.size else np.zeros(0, bool)
        wk = ~rattler[wall_grain] if wall_grain.size else np.zeros(0, bool)
        pairs, bars = slot[pairs[pk]], bars[pk]
        order = None if order is None else order[pk]
        wall_grain, wall_id, wbars = slot[wall_grain[wk]], wall_id[wk], wbars[wk]
        n = int(keep.size)
    if not keep_idle_walls:
        closed = wbars > 0
        used = np.unique(wall_id[closed]) if wall_id.size else np.zeros(0, np.int64)
        wslot = np.full(max(n_walls, 1), -1, np.int64)
        wslot[used] = np.arange(used.size)
        wall_grain, wall_id, wbars = wall_grain[closed], wslot[wall_id[closed]], wbars[closed]
        n_walls = int(used.size)
    game = PebbleGame(n, pairs, bars, wall_grain, wall_id, wbars, n_walls=n_walls, order=order)
    return game.count()
