"""The state of a biaxial packing as plain arrays, and the initial scene.

Conventions used everywhere in granfail (and by the stiffness matrix):

* grain ``i`` has centre ``pos[i]``, velocity ``vel[i]``, angle ``theta[i]``
  and angular velocity ``omega[i]`` (counter-clockwise positive);
* the four walls are numbered ``LEFT=0, RIGHT=1, BOTTOM=2, TOP=3``; each has
  one coordinate, its position along its normal axis (x for LEFT/RIGHT, y for
  BOTTOM/TOP), ``wall_pos[w]``, and a velocity ``wall_vel[w]``;
* a grain-grain contact is stored once, as the pair ``i < j``; its tangential
  spring length is ``xi`` (Eq. 3, ``F_t = -k_t xi`` for a sticking contact)
  measured along ``t = e_z x n`` with ``n = (x_i - x_j)/|x_i - x_j|``.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .params import SceneParams

__all__ = ["LEFT", "RIGHT", "BOTTOM", "TOP", "WALL_NAMES", "State", "initial_state", "make_state", "tile_state", "grain_masses"]

LEFT, RIGHT, BOTTOM, TOP = 0, 1, 2, 3
WALL_NAMES = ("left", "right", "bottom", "top")


@dataclass
class State:
    """Complete dynamical state; a snapshot of it restarts a run bit for bit.

    ``contact_i, contact_j, contact_xi, contact_status`` list the grain pairs
    that carry a tangential spring or a non-open status (sorted by (i, j));
    ``wall_contact_grain, wall_contact_wall, wall_contact_status`` the closed
    grain-wall contacts; ``contact_fn``/``contact_ft``/``wall_contact_fn`` the
    contact forces (F_n, F_t of Eq. 9) of the last force evaluation. Statuses
    are the codes of :mod:`granfail.contacts`. ``force``, ``torque`` and
    ``wall_force`` are the total forces of the last evaluation, which the
    velocity-Verlet step needs for its first half kick.
    """

    radius: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    wall_pos: np.ndarray
    wall_vel: np.ndarray
    wall_mass: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    wall_force: np.ndarray
    time: float = 0.0
    step: int = 0
    contact_i: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int32))
    contact_j: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int32))
    contact_xi: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    contact_status: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int8))
    contact_fn: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    contact_ft: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    wall_contact_grain: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int32))
    wall_contact_wall: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int8))
    wall_contact_status: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int8))
    wall_contact_fn: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))

    ARRAYS = ("radius", "mass", "inertia", "pos", "vel", "theta", "omega", "wall_pos", "wall_vel",
              "wall_mass", "force", "torque", "wall_force",
              "contact_i", "contact_j", "contact_xi", "contact_status", "contact_fn", "contact_ft",
              "wall_contact_grain", "wall_contact_wall", "wall_contact_status", "wall_contact_fn")

    @property
    def n(self) -> int:
        return self.radius.shape[0]

    def copy(self) -> "State":
        return State(**{k: getattr(self, k).copy() for k in self.ARRAYS}, time=self.time, step=self.step)

    def kinetic_energy(self) -> float:
        """Translational plus rotational kinetic energy of the grains (Eq. 25)."""
        v2 = np.einsum("ij,ij->i", self.vel, self.vel)
        return float(0.5 * (self.mass @ v2) + 0.5 * (self.inertia @ (self.omega * self.omega)))

    def wall_kinetic_energy(self) -> float:
        return float(0.5 * self.wall_mass @ (self.wall_vel * self.wall_vel))

    def box_lengths(self) -> tuple[float, float]:
        """(L_x, L_y): distances between opposite walls."""
        return (float(self.wall_pos[RIGHT] - self.wall_pos[LEFT]),
                float(self.wall_pos[TOP] - self.wall_pos[BOTTOM]))

    def equal(self, other: "State") -> bool:
        """Bitwise equality of every array, the time and the step."""
        if self.step != other.step or self.time != other.time:
            return False
        return all(np.array_equal(getattr(self, k), getattr(other, k)) for k in self.ARRAYS)


def grain_masses(radius: np.ndarray, density: float) -> tuple[np.ndarray, np.ndarray]:
    """2D disks: m = rho pi r^2, I = m r^2 / 2."""
    mass = density * np.pi * radius * radius
    return mass, 0.5 * mass * radius * radius


def initial_state(p: SceneParams) -> State:
    """Initially separated grains for the preparation of Sec. II D.

    Radii uniform in [r_min, r_max] and velocities uniform in
    [-v_init, v_init] are drawn from one PCG64 stream seeded by ``p.seed``.
    Grains sit in a square grid of cells (row by row, so grain index follows
    space, which keeps memory access local in the kernel), jittered inside
    their cell without overlap. The box starts at side L, enlarged only if the
    grid would not fit the largest grains.
    """
    rng = np.random.Generator(np.random.PCG64(p.seed))
    n = p.n
    radius = rng.uniform(p.r_min, p.r_max, n)
    vel = rng.uniform(-p.v_init, p.v_init, (n, 2))
    ncol = int(np.ceil(np.sqrt(n)))
    nrow = int(np.ceil(n / ncol))
    cell = max(p.box_length / ncol, 2.05 * p.r_max)
    side_x, side_y = cell * ncol, cell * nrow
    side = max(side_x, side_y)
    idx = np.arange(n)
    centre = np.stack([(idx % ncol + 0.5) * cell, (idx // ncol + 0.5) * cell], axis=1)
    centre += 0.5 * (side - np.array([side_x, side_y]))
    room = 0.5 * cell - radius  # each grain stays inside its own cell
    jitter = rng.uniform(-1.0, 1.0, (n, 2)) * (0.9 * room)[:, None]
    pos = centre + jitter
    mass, inertia = grain_masses(radius, p.density)
    mw = p.wall_mass
    return State(
        radius=radius, mass=mass, inertia=inertia, pos=pos, vel=vel,
        theta=np.zeros(n), omega=np.zeros(n),
        wall_pos=np.array([0.0, side, 0.0, side]), wall_vel=np.zeros(4),
        wall_mass=np.full(4, mw),
        force=np.zeros((n, 2)), torque=np.zeros(n), wall_force=np.zeros(4),
    )


def make_state(pos, radius, vel=None, omega=None, walls=(0.0, 1.0, 0.0, 1.0), density: float = 1.0,
               wall_mass: float = 0.01, mass=None, inertia=None) -> State:
    """A hand-built state (constructed test cases, custom geometries).

    ``walls`` are the positions (left x, right x, bottom y, top y). Masses and
    moments of inertia default to those of uniform disks of ``density``.
    """
    pos = np.array(pos, dtype=np.float64).reshape(-1, 2)
    n = pos.shape[0]
    radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,)).copy()
    if np.any(radius <= 0):
        raise ValueError("radius: every radius must be positive")
    m, inert = grain_masses(radius, density)
    if mass is not None:
        m = np.broadcast_to(np.asarray(mass, np.float64), (n,)).copy()
    if inertia is not None:
        inert = np.broadcast_to(np.asarray(inertia, np.float64), (n,)).copy()
    vel = np.zeros((n, 2)) if vel is None else np.array(vel, dtype=np.float64).reshape(n, 2)
    omega = np.zeros(n) if omega is None else np.array(omega, dtype=np.float64).reshape(n)
    return State(radius=radius, mass=m, inertia=inert, pos=pos, vel=vel, theta=np.zeros(n), omega=omega,
                 wall_pos=np.array(walls, dtype=np.float64), wall_vel=np.zeros(4),
                 wall_mass=np.full(4, float(wall_mass)), force=np.zeros((n, 2)), torque=np.zeros(n),
                 wall_force=np.zeros(4))


def tile_state(state: State, nx: int, ny: int) -> State:
    """Copies of a packing side by side, nx by ny, in one box of nx x ny times
    the size (for building large dense packings quickly; relax the result).

    Grain-grain contacts are copied with their springs and statuses; wall
    contacts are kept only on the outer walls; interior seams are where the
    copies' walls were, so grains that touched those walls now face the
    neighbouring copy. Wall masses scale with the wall lengths. The forces of
    the last evaluation are cleared (the seams change them).
    """
    if nx < 1 or ny < 1:
        raise ValueError("nx and ny must be >= 1")
    lx, ly = state.box_lengths()
    n, k = state.n, nx * ny
    tiles = [(ix, iy) for iy in range(ny) for ix in range(nx)]
    shift = np.array([[ix * lx, iy * ly] for ix, iy in tiles])
    rep = lambda a: np.concatenate([a] * k)  # noqa: E731
    pos = np.concatenate([state.pos + s for s in shift])
    off = np.repeat(np.arange(k) * n, state.contact_i.size).astype(np.int32)
    wg, ww, ws, wf = [], [], [], []
    for t, (ix, iy) in enumerate(tiles):
        w = state.wall_contact_wall
        outer = ((w == LEFT) & (ix == 0)) | ((w == RIGHT) & (ix == nx - 1)) | \
                ((w == BOTTOM) & (iy == 0)) | ((w == TOP) & (iy == ny - 1))
        wg.append(state.wall_contact_grain[outer] + t * n)
        ww.append(w[outer])
        ws.append(state.wall_contact_status[outer])
        wf.append(state.wall_contact_fn[outer])
    x0, y0 = state.wall_pos[LEFT], state.wall_pos[BOTTOM]
    wall_mass = state.wall_mass * np.array([ny, ny, nx, nx], float)
    return State(
        radius=rep(state.radius), mass=rep(state.mass), inertia=rep(state.inertia), pos=pos,
        vel=rep(state.vel), theta=rep(state.theta), omega=rep(state.omega),
        wall_pos=np.array([x0, x0 + nx * lx, y0, y0 + ny * ly]), wall_vel=np.zeros(4), wall_mass=wall_mass,
        force=np.zeros((n * k, 2)), torque=np.zeros(n * k), wall_force=np.zeros(4),
        time=state.time, step=state.step,
        contact_i=(rep(state.contact_i) + off).astype(np.int32), contact_j=(rep(state.contact_j) + off).astype(np.int32),
        contact_xi=rep(state.contact_xi), contact_status=rep(state.contact_status),
        contact_fn=rep(state.contact_fn), contact_ft=rep(state.contact_ft),
        wall_contact_grain=np.concatenate(wg).astype(np.int32), wall_contact_wall=np.concatenate(ww).astype(np.int8),
        wall_contact_status=np.concatenate(ws).astype(np.int8), wall_contact_fn=np.concatenate(wf),
    )
