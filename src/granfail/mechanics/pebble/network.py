"""A contact network and its DOF map as the arrays of :func:`~.game.count_mechanisms`, and the
mechanism count of successive states of one packing (:class:`PebbleTracker`).

Duck-typed on :class:`granfail.dem.contacts.ContactNetwork` and
:class:`granfail.mechanics.stiffness.DofMap` (their fields, not their
classes), so the pebble package needs neither class.
"""
from __future__ import annotations

import numpy as np

from .common import _N_WALLS, PebbleCount, bars_from_status
from .game import PebbleGame

__all__ = ["network_arrays", "count_network", "PebbleTracker"]


def network_arrays(net, dofs) -> dict:
    """The DOF map's bodies (grains in slot order, kept walls in slot order) and contacts as the
    arrays of count_mechanisms, with a spatial processing order (a sweep along y, which keeps the
    pebble searches short)."""
    slot = dofs.grain_slot
    i = np.asarray(net.i, np.int64)[dofs.pairs]
    j = np.asarray(net.j, np.int64)[dofs.pairs]
    wslot = np.full(4, -1, np.int64)
    wslot[dofs.walls] = np.arange(dofs.walls.size)
    mid = 0.5 * (net.pos[i] + net.pos[j])
    d = 2 * float(np.mean(net.radius))
    return {"n_bodies": dofs.n_grains, "pairs": np.stack([slot[i], slot[j]], axis=1),
            "bars_per_contact": bars_from_status(np.asarray(net.status)[dofs.pairs]),
            "wall_grain": slot[np.asarray(net.wall_grain, np.int64)[dofs.wall_contacts]],
            "wall_id": wslot[np.asarray(net.wall_id, np.int64)[dofs.wall_contacts]],
            "n_walls": int(dofs.walls.size), "order": np.floor(mid[:, 1] / d) * 1e6 + mid[:, 0]}


def count_network(net, dofs) -> PebbleCount:
    """The mechanism count of a contact network on the bodies of its DOF map (idle walls kept, as
    the DOF map keeps them): a fresh :class:`PebbleTracker`'s count."""
    return PebbleTracker().count(net, dofs)


class PebbleTracker:
    """The mechanism count of a sequence of states of one packing, each game made from the last
    one by the contacts that changed (:meth:`PebbleGame.set_contact`), not replayed.

    The game holds every grain and wall of the packing; a contact enters the first time it
    carries a bar and stays (open) after. Contacts are processed in the order of their grain
    ids (smaller, then larger id), a rank that does not depend on the states seen before, so
    the count of a state equals that of a fresh tracker (:func:`count_network`) whatever came
    before it. The DOF map's rattlers and left-out walls keep no bar in the game and are left
    out of the count (:meth:`PebbleGame.count`).

    A change of one contact costs a local re-derivation and a few pebble searches; a fresh game
    costs a search per row. When the contacts that changed since the last state are more than
    ``rebuild_fraction`` of the contacts with a bar in either state (states far apart along the
    loading), the game is made afresh instead (1: never): the count is the same either way. The
    default, 1/256 (about m/128 changes for m contacts), lies at or below where the two cost the
    same near failure: measured 20 ms a change against 1.5 s afresh at N = 4096 (75 changes,
    m = 11000) and 0.1 s against 50 s at N = 16384 (500 changes, m = 45000).
    """

    def __init__(self, rebuild_fraction: float = 1 / 256):
        if not 0 <= rebuild_fraction <= 1:
            raise ValueError(f"rebuild_fraction must be in [0, 1], not {rebuild_fraction}")
        self.rebuild_fraction = float(rebuild_fraction)
        self.game: PebbleGame | None = None
        self._n = -1
        self._contact: dict[int, int] = {}   # grain-pair key -> contact index in the game
        self._wall: dict[int, int] = {}      # 4 grain + wall -> wall-contact index
        self._barred = 0                     # contacts with a bar in the last state
        self.rebuilds = 0
        self.changes = 0

    @staticmethod
    def _bars(net, dofs, n: int):
        """The contacts with a bar: their keys ``n lo + hi`` (grain ids lo < hi, also their ranks),
        bars, and the wall contacts' keys ``4 grain + wall``."""
        i = np.asarray(net.i, np.int64)[dofs.pairs]
        j = np.asarray(net.j, np.int64)[dofs.pairs]
        bars = bars_from_status(np.asarray(net.status)[dofs.pairs]).astype(np.int64)
        keep = bars > 0
        keys = (np.minimum(i, j) * n + np.maximum(i, j))[keep]
        wg = np.asarray(net.wall_grain, np.int64)[dofs.wall_contacts]
        ww = np.asarray(net.wall_id, np.int64)[dofs.wall_contacts]
        return keys, bars[keep], _N_WALLS * wg + ww

    def _fresh(self, n: int, keys, bars, wkeys) -> None:
        self.game = PebbleGame(n, np.stack([keys // n, keys % n], axis=1), bars, wkeys // _N_WALLS,
                               wkeys % _N_WALLS, None, n_walls=_N_WALLS, ranks=keys)
        self._n = n
        self._contact = dict(zip(keys.tolist(), range(keys.size)))
        self._wall = dict(zip(wkeys.tolist(), range(wkeys.size)))
        self.rebuilds += 1

    def count(self, net, dofs) -> PebbleCount:
        """The count of ``net`` on the bodies of its DOF map ``dofs``."""
        n = int(dofs.n_total)
        keys, bars, wkeys = self._bars(net, dofs, n)
        if self.game is None or n != self._n:
            self._fresh(n, keys, bars, wkeys)
        else:
            want = dict(zip(keys.tolist(), bars.tolist()))
            want_w = set(wkeys.tolist())
            g = self.game
            gb, gw = g.bars, g.wbars
            diff = [(key, 0) for key, c in self._contact.items() if gb[c] and key not in want]
            diff += [(key, b) for key, b in want.items() if key not in self._contact or gb[self._contact[key]] != b]
            diff_w = [(key, 0) for key, b in self._wall.items() if gw[b] and key not in want_w]
            diff_w += [(key, 1) for key in want_w if key not in self._wall or not gw[self._wall[key]]]
            if len(diff) + len(diff_w) > self.rebuild_fraction * (self._barred + len(want) + len(want_w)):
                self._fresh(n, keys, bars, wkeys)
            else:
                # openings first: a bar that leaves frees pebbles the new ones may take
                diff.sort(key=lambda kb: kb[1])
                for key, b in diff:
                    c = self._contact.get(key)
                    if c is None:
                        c = self._contact[key] = g.add_contact(key // n, key % n, key)
                    g.set_contact(c, b)
                for key, b in diff_w:
                    k = self._wall.get(key)
                    if k is None:
                        k = self._wall[key] = g.add_wall_contact(key // _N_WALLS, key % _N_WALLS)
                    g.set_wall_contact(k, b)
                self.changes += len(diff) + len(diff_w)
        self._barred = int(bars.size + wkeys.size)
        idle = np.flatnonzero(dofs.rattler)
        idle_walls = np.setdiff1d(np.arange(_N_WALLS), dofs.walls)
        g = self.game
        if any(g.game.incident[int(v)] for v in idle) or any(g.game.incident[n + int(w)] for w in idle_walls):
            raise AssertionError("a body left out of the DOF map has a bar in the pebble game")
        return g.count(idle_grains=idle.size, idle_walls=idle_walls.size)
