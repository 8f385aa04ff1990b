"""The status codes, bar counts and the count a pebble game reports (docs/method/pebble.md)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


#: axis of the normal of each wall (LEFT, RIGHT, BOTTOM, TOP): x, x, y, y
WALL_AXIS = (0, 0, 1, 1)
_N_WALLS = len(WALL_AXIS)

_OPEN, _STICKING, _SLIDING_POS, _SLIDING_NEG, _FRICTIONLESS = 0, 1, 2, 3, 4
_L = 3              # rigid motions of the plane: the l of the (k, l) count
_GRAIN_PEBBLES = 2  # translational pebbles of a grain (its spin is handled exactly, apart)
_WALL_PEBBLES = 1


def bars_from_status(status) -> np.ndarray:
    """Bars of each contact from its status code (those of the contacts module): open 0,
    sticking 2, sliding or frictionless 1."""
    s = np.asarray(status)
    bars = np.where(s == _STICKING, 2, np.where(s == _OPEN, 0, 1)).astype(np.int8)
    bad = ~np.isin(s, (_OPEN, _STICKING, _SLIDING_POS, _SLIDING_NEG, _FRICTIONLESS))
    if bad.any():
        raise ValueError(f"unknown contact status {s[bad][0]!r}")
    return bars


@dataclass(frozen=True)
class PebbleCount:
    """Outcome of the game: degrees of freedom of the generic kinematic framework.

    ``dof = 3 n_grains + n_walls - independent`` splits into ``free_spins``
    (grains with no sticking contact), ``gear_modes`` (bipartite clusters of
    sticking contacts: one counter-rotation each, no centre moving) and
    ``translational_dof`` (the motions of centres and walls, spins following),
    which contains the 2 rigid translations. In the classes of the modes
    module's ``classify_null_modes``: ``trivial = 2 + free_spins``,
    ``rotational = gear_modes``, ``nontrivial = translational_dof - 2``;
    ``mechanisms = dof - trivial = rotational + nontrivial``.
    ``rows`` is the number of constraints (bars), ``redundant = rows -
    independent`` the states of self-stress of the kinematic system;
    ``cycle_constraints`` how many even closed walks of sticking contacts
    constrain the centres, ``redundant_translational`` how many rows of the
    translational game were redundant.
    """

    n_grains: int
    n_walls: int
    rows: int
    independent: int
    redundant: int
    dof: int
    free_spins: int
    gear_modes: int
    translational_dof: int
    trivial: int
    rotational: int
    nontrivial: int
    mechanisms: int
    sticking_components: int
    cycle_constraints: int
    redundant_translational: int

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}
