"""Observables of a packing: one sample of every recorded series.

Pure functions of a :class:`~granfail.dem.scene.State` (and the wall force
program of the stage that produced it); the loading protocol samples them
every recording interval and :mod:`granfail.io.recording` stores them.
"""
from __future__ import annotations

import numpy as np

from .contacts import OPEN, find_rattlers, is_sliding
from .kernel import wall_applied_force
from ..params import SceneParams
from .scene import BOTTOM, LEFT, RIGHT, TOP, State

__all__ = ["SERIES", "Series", "observables", "deviatoric_strain"]

SERIES = {
    "time": "loading time t - t_start",
    "ekin": "kinetic energy of the grains, translation + rotation (Eq. 25)",
    "ekin_walls": "kinetic energy of the walls",
    "wall_left": "position of the left wall", "wall_right": "position of the right wall",
    "wall_bottom": "position of the bottom wall", "wall_top": "position of the top wall",
    "force_x": "applied inward force on each vertical (left/right) wall",
    "force_y": "applied inward force on each horizontal (bottom/top) wall (Eq. 6)",
    "strain_x": "(L_x - L_x0) / L_x0", "strain_y": "(L_y - L_y0) / L_y0",
    "eps_d": "deviatoric strain, Eq. 33, relative to the loading start",
    "sigma_d": "deviatoric stress force_y / L_x - force_x / L_y",
    "R": "dimensionless deviatoric stress (force_y - f0) / f0",
    "n_contacts": "closed grain-grain contacts", "n_wall_contacts": "closed grain-wall contacts",
    "n_sliding": "sliding grain-grain contacts", "n_rattlers": "grains outside the force network",
}


class Series:
    """Samples collected in memory, turned into arrays at the end."""

    def __init__(self):
        self._rows = []

    def append(self, obs: dict) -> None:
        self._rows.append(obs)

    def __len__(self):
        return len(self._rows)

    def as_arrays(self) -> dict:
        if not self._rows:
            return {k: np.zeros(0) for k in SERIES}
        return {k: np.array([r[k] for r in self._rows]) for k in SERIES}


def observables(state: State, params: SceneParams, kp, t_start: float, ref_box) -> dict:
    """One sample of every series in :data:`SERIES` for the current state."""
    fx = wall_applied_force(kp, LEFT, state.time)
    fy = wall_applied_force(kp, TOP, state.time)
    closed = state.contact_status != OPEN
    wclosed = state.wall_contact_status != OPEN
    ratt = find_rattlers(state.n, state.contact_i[closed], state.contact_j[closed],
                         state.wall_contact_grain[wclosed])
    lx, ly = state.box_lengths()
    sx, sy, eps_d = deviatoric_strain(state, ref_box)
    return {
        "time": state.time - t_start,
        "ekin": state.kinetic_energy(),
        "ekin_walls": state.wall_kinetic_energy(),
        "wall_left": float(state.wall_pos[LEFT]), "wall_right": float(state.wall_pos[RIGHT]),
        "wall_bottom": float(state.wall_pos[BOTTOM]), "wall_top": float(state.wall_pos[TOP]),
        "force_x": fx, "force_y": fy, "strain_x": sx, "strain_y": sy, "eps_d": eps_d,
        "sigma_d": fy / lx - fx / ly, "R": (fy - params.f0) / params.f0,
        "n_contacts": int(np.count_nonzero(closed)), "n_wall_contacts": int(np.count_nonzero(wclosed)),
        "n_sliding": int(np.count_nonzero(is_sliding(state.contact_status[closed]))),
        "n_rattlers": int(np.count_nonzero(ratt)),
    }


def deviatoric_strain(state: State, ref_box) -> tuple[float, float, float]:
    """(strain_x, strain_y, eps_d): the wall strains relative to ``ref_box``
    = (L_x0, L_y0) at the loading start, and the deviatoric strain
    eps_d = dL_y/L_y0 - dL_x/L_x0 (Eq. 33). Vertical compression shortens
    L_y and lengthens L_x, so eps_d is negative and grows in magnitude under
    load."""
    lx, ly = state.box_lengths()
    lx0, ly0 = ref_box
    sx, sy = (lx - lx0) / lx0, (ly - ly0) / ly0
    return sx, sy, sy - sx


def rattlers(state: State) -> np.ndarray:
    """Boolean mask of the grains outside the force network (Sec. III A)."""
    closed = state.contact_status != OPEN
    wclosed = state.wall_contact_status != OPEN
    return find_rattlers(state.n, state.contact_i[closed], state.contact_j[closed],
                         state.wall_contact_grain[wclosed])
