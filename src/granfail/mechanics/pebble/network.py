"""A contact network and its DOF map as the arrays of :func:`~.game.count_mechanisms`.

Duck-typed on :class:`granfail.dem.contacts.ContactNetwork` and
:class:`granfail.mechanics.stiffness.DofMap` (their fields, not their
classes), so the pebble package needs neither class.
"""
from __future__ import annotations

import numpy as np

from .common import PebbleCount, bars_from_status
from .game import count_mechanisms

__all__ = ["network_arrays", "count_network"]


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
    the DOF map keeps them)."""
    return count_mechanisms(**network_arrays(net, dofs), keep_idle_walls=True)
