"""The stepping kernel: velocity-Verlet integration of the DEM (Eqs. 1-5).

The compiled part (``_dem_kernel.c``, bound by ``_dem.pyx``) sees arrays only:
the :class:`~granfail.dem.scene.State` arrays are advanced in place, and the
kernel keeps just the derived neighbour list (with the tangential springs
while a run is under way) and the buffer of contact status events.

The integrator is kick-drift-kick velocity Verlet; damping forces and the
tangential spring increments use the half-step velocity. The neighbour list
is a cell-built Verlet list with a skin, rebuilt when any grain or wall has
moved by half the skin, in canonical (i, j) order, so that force sums and
therefore whole trajectories do not depend on when rebuilds happen.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from . import _dem
from .contacts import OPEN, EventLog
from ..params import ContactLaw, SceneParams
from .scene import State

__all__ = ["DAMP_NONE", "DAMP_CENTRE_OF_MASS", "DAMP_GRAINS", "KernelParams", "Stepper", "openmp_kernel",
           "incremental_forces", "wall_applied_force"]

DAMP_NONE, DAMP_CENTRE_OF_MASS, DAMP_GRAINS = 0, 1, 2


@dataclass(frozen=True)
class KernelParams:
    """Everything the compiled step reads, for one stage of a protocol.

    The wall force program gives the inward force on wall w at time t as
    ``wall_f0[w] + wall_rate[w] * ramp(t - wall_t_start[w])``, where ``ramp``
    starts as a parabola of duration ``wall_t_smooth[w]`` (Sec. II E).
    """

    kn: float
    kt: float
    gamma_n: float
    gamma_t: float
    mu: float
    dt: float
    skin: float
    friction: bool = True
    freeze_status: bool = False
    record_events: bool = True
    damping_mode: int = DAMP_NONE
    damping_rate: float = 0.0
    wall_f0: tuple = (0.0, 0.0, 0.0, 0.0)
    wall_rate: tuple = (0.0, 0.0, 0.0, 0.0)
    wall_t_start: tuple = (0.0, 0.0, 0.0, 0.0)
    wall_t_smooth: tuple = (0.0, 0.0, 0.0, 0.0)
    threads: int = 1   # threads of the stepping loop; the trajectory is bitwise the same for any number

    @classmethod
    def from_scene(cls, p: SceneParams, **kw) -> "KernelParams":
        c = p.contact
        return cls(kn=c.kn, kt=c.kt, gamma_n=c.gamma_n, gamma_t=c.gamma_t, mu=c.mu,
                   dt=p.time_step, skin=p.neighbour_skin, **kw)

    def replace(self, **kw) -> "KernelParams":
        return replace(self, **kw)


def openmp_kernel() -> bool:
    """True when the compiled kernel runs ``threads > 1`` in parallel (built with OpenMP)."""
    return _dem.openmp()


def wall_applied_force(kp: KernelParams, wall: int, t: float) -> float:
    """Magnitude of the inward force the program applies to ``wall`` at ``t``."""
    return _dem.wall_applied_force(kp, wall, t)


class Stepper:
    """Advances one :class:`State` in place with the compiled kernel.

    The state's contact arrays (springs, statuses, contact forces) are read
    into the kernel's neighbour list at construction and written back after
    every :meth:`advance`, so the state is always a complete snapshot.
    """

    def __init__(self, state: State, kp: KernelParams):
        self.state = state
        self._nl = _dem.NeighbourList(state.n)
        self._nl.build(self._view(), kp)
        s = state
        if s.contact_i.size:
            self._nl.set_pairs(np.ascontiguousarray(s.contact_i, np.int32), np.ascontiguousarray(s.contact_j, np.int32),
                               np.ascontiguousarray(s.contact_xi, np.float64),
                               np.ascontiguousarray(s.contact_status, np.int8),
                               np.ascontiguousarray(s.contact_fn, np.float64),
                               np.ascontiguousarray(s.contact_ft, np.float64))
        if s.wall_contact_grain.size:
            self._nl.set_walls(np.ascontiguousarray(s.wall_contact_grain, np.int32),
                               np.ascontiguousarray(s.wall_contact_wall, np.int8),
                               np.ascontiguousarray(s.wall_contact_status, np.int8),
                               np.ascontiguousarray(s.wall_contact_fn, np.float64))

    _VIEWED = ("radius", "mass", "inertia", "pos", "vel", "theta", "omega", "wall_pos", "wall_vel", "wall_mass",
               "force", "torque", "wall_force")

    def _view(self):
        """Pointers to the state arrays for the kernel; rebuilt only when an
        array of the state was replaced rather than modified in place."""
        s = self.state
        arrays = tuple(getattr(s, k) for k in self._VIEWED)
        cached = getattr(self, "_cached", None)
        if cached is None or any(a is not b for a, b in zip(arrays, cached[0])):
            self._time = np.array([s.time])
            self._step = np.array([s.step], np.int64)
            self._cached = (arrays, _dem._SysView(s, s.force, s.torque, s.wall_force, self._time, self._step))
        self._time[0] = s.time
        self._step[0] = s.step
        return self._cached[1]

    @property
    def n_builds(self) -> int:
        return self._nl.n_builds

    def advance(self, kp: KernelParams, nsteps: int, max_events: int = 1 << 20) -> tuple[int, EventLog]:
        """Run up to ``nsteps`` steps (fewer only if ``max_events`` events were
        buffered); return the steps done and the events of those steps."""
        view = self._view()
        done = self._nl.run(view, kp, int(nsteps), int(max_events))
        self.state.time = float(self._time[0])
        self.state.step = int(self._step[0])
        self._sync_contacts()
        return done, EventLog(*self._nl.drain_events())

    def evaluate_forces(self, kp: KernelParams) -> EventLog:
        """One force evaluation at the current positions and velocities (no
        step): springs advance by their rate times ``kp.dt``. Returns the
        status changes it caused."""
        self._nl.forces(self._view(), kp)
        self._sync_contacts()
        return EventLog(*self._nl.drain_events())

    def _sync_contacts(self) -> None:
        i, j, xi, st, fn, ft = self._nl.pairs()
        keep = st != OPEN
        s = self.state
        s.contact_i, s.contact_j, s.contact_xi = i[keep], j[keep], xi[keep]
        s.contact_status, s.contact_fn, s.contact_ft = st[keep], fn[keep], ft[keep]
        g, w, wst, wfn = self._nl.walls()
        keep = wst != OPEN
        s.wall_contact_grain, s.wall_contact_wall = g[keep], w[keep]
        s.wall_contact_status, s.wall_contact_fn = wst[keep], wfn[keep]


def incremental_forces(state: State, law: ContactLaw, displacement: np.ndarray, skin: float | None = None):
    """The DEM's own incremental force law with frozen contact statuses.

    ``displacement`` has 3N + 4 entries, ordered as the degrees of freedom of
    the stiffness matrix: per grain (u_x, u_y, r theta), then the four wall
    coordinates. The grains and walls are moved by it, each tangential spring
    is advanced by the kernel's tangential displacement rate times the step
    (the step is one time unit and the velocities are the displacement), with
    no damping and no change of status. Returns ``(f, fn, ft, fn_wall)``: the
    contact forces on the degrees of freedom, ordered like ``displacement``
    (f_x, f_y, tau / r per grain; the force along each wall's coordinate),
    and the contact forces per contact in the order of ``state``'s contact
    arrays (grain pairs, then wall contacts).

    This is what the stiffness matrix linearises: k_tot = -df/du at u = 0,
    and k = -c(x0) dF/du.
    """
    n = state.n
    u = np.asarray(displacement, dtype=np.float64)
    if u.shape != (3 * n + 4,):
        raise ValueError(f"displacement must have 3N+4 = {3 * n + 4} entries, got shape {u.shape}")
    s = state.copy()
    ug = u[: 3 * n].reshape(n, 3)
    s.pos = s.pos + ug[:, :2]
    s.vel = np.ascontiguousarray(ug[:, :2])
    s.omega = ug[:, 2] / s.radius
    s.theta = s.theta + s.omega
    s.wall_pos = s.wall_pos + u[3 * n:]
    s.wall_vel = u[3 * n:].copy()
    s.force = np.zeros((n, 2))
    s.torque = np.zeros(n)
    s.wall_force = np.zeros(4)
    kp = KernelParams(kn=law.kn, kt=law.kt, gamma_n=0.0, gamma_t=0.0, mu=law.mu, dt=1.0,
                      skin=skin if skin is not None else 0.5 * float(s.radius.min()),
                      friction=True, freeze_status=True, record_events=False)
    pairs_before = (state.contact_i.copy(), state.contact_j.copy())
    walls_before = (state.wall_contact_grain.copy(), state.wall_contact_wall.copy())
    stepper = Stepper(s, kp)
    stepper.evaluate_forces(kp)
    f = np.empty(3 * n + 4)
    fg = f[: 3 * n].reshape(n, 3)
    fg[:, :2] = s.force
    fg[:, 2] = s.torque / s.radius
    f[3 * n:] = s.wall_force
    if not (np.array_equal(s.contact_i, pairs_before[0]) and np.array_equal(s.contact_j, pairs_before[1])
            and np.array_equal(s.wall_contact_grain, walls_before[0])
            and np.array_equal(s.wall_contact_wall, walls_before[1])):
        raise RuntimeError("the contact set changed under the displacement; use a smaller one")
    return f, s.contact_fn.copy(), s.contact_ft.copy(), s.wall_contact_fn.copy()
