"""Scene parameters: the contact law, the walls, and the time step.

Units follow Sec. II B of the reference paper: density, initial box length and
pressure are one, so forces are in units of p L, energies of p L^2, masses of
rho L^2 and times of L sqrt(rho/p).

Every parameter is validated on construction; a bad value raises
:class:`ParameterError` naming the parameter, before anything is written.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field, fields

import numpy as np

__all__ = [
    "ParameterError",
    "ParameterTypeError",
    "ContactLaw",
    "WallSpec",
    "SceneParams",
    "stable_time_step",
    "contact_time",
    "scene_params_from_mapping",
    "check_real",
    "check_int",
    "check_type",
    "is_integer",
    "plain_number",
    "estimated_memory",
    "MAX_SEED",
    "PLACEMENTS",
]

#: seeds are stored as 64-bit integers in run files
MAX_SEED = 2 ** 63 - 1

#: how the initially separated grains are placed (see scene.initial_state)
PLACEMENTS = ("random", "grid")


class ParameterError(ValueError):
    """A parameter of a scene, protocol or analysis is out of its range."""


class ParameterTypeError(ParameterError, TypeError):
    """An argument of the public API is not of the type it must be (a dict
    or a string where a protocol or the parameters are expected)."""


def _a(v) -> str:
    if v is None:
        return "None"
    name = type(v).__name__
    return f"{'an' if name[0].lower() in 'aeiou' else 'a'} {name}"


def check_type(name: str, value, cls: type) -> None:
    """``value`` is a ``cls``, else :class:`ParameterTypeError` naming the argument."""
    if not isinstance(value, cls):
        raise ParameterTypeError(f"{name}: expected a {cls.__name__}, got {_a(value)}")


def is_integer(v) -> bool:
    """An int or a numpy integer; a bool (Python's or numpy's) is not one."""
    return isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))


def plain_number(v):
    """A numpy scalar as the Python bool, int or float it stands for (run
    files and JSON take those); anything else as it is."""
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    return v


def plain_fields(obj) -> None:
    """Replace the numpy scalars among a (frozen) dataclass's fields by
    :func:`plain_number`, before its checks run."""
    for f in fields(obj):
        v = getattr(obj, f.name)
        p = plain_number(v)
        if p is not v:
            object.__setattr__(obj, f.name, p)


def _check(cond: bool, name: str, value, why: str) -> None:
    if not cond:
        raise ParameterError(f"{name}={value!r}: {why}")


def _is_real(v) -> bool:
    # a bool is an int to Python, never a number to a researcher
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def check_real(name: str, v, positive: bool = False, allow_zero: bool = False) -> None:
    """``v`` is a finite real number (not a bool), > 0 if ``positive``
    (>= 0 if ``allow_zero`` too), else any finite value."""
    if not _is_real(v) or not math.isfinite(v):
        raise ParameterError(f"{name}={v!r}: must be a finite number")
    if positive and not (v >= 0 if allow_zero else v > 0):
        raise ParameterError(f"{name}={v!r}: must be {'>= 0' if allow_zero else '> 0'}")


def check_int(name: str, v, minimum: int | None = None, maximum: int | None = None) -> None:
    """``v`` is an int (not a bool) in [minimum, maximum]."""
    ok = is_integer(v)
    if not ok or (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
        lo = "" if minimum is None else f" >= {minimum}"
        hi = "" if maximum is None else f" <= {maximum}"
        raise ParameterError(f"{name}={v!r}: must be an integer{lo}{' and' if lo and hi else ''}{hi}")


@dataclass(frozen=True)
class ContactLaw:
    """Linear spring-dashpot contacts with Coulomb friction (Eqs. 1-5).

    ``kn``/``kt`` are the normal and tangential spring stiffnesses, ``gamma_n``
    and ``gamma_t`` the dashpot coefficients, ``mu`` the Coulomb coefficient.
    Walls are frictionless whatever ``mu`` is (Sec. II C).
    """

    kn: float = 1600.0
    kt: float = 1600.0
    gamma_n: float = 6.0
    gamma_t: float = 6.0
    mu: float = 0.25

    def __post_init__(self):
        plain_fields(self)
        for name in ("kn", "kt"):
            v = getattr(self, name)
            _check(_finite(v) and v > 0, name, v, "a spring stiffness must be a finite number > 0")
        for name in ("gamma_n", "gamma_t"):
            v = getattr(self, name)
            _check(_finite(v) and v >= 0, name, v, "a damping coefficient must be a finite number >= 0")
        _check(_finite(self.mu) and self.mu >= 0, "mu", self.mu, "the friction coefficient must be a finite number >= 0")


@dataclass(frozen=True)
class WallSpec:
    """The four light frictionless walls of the biaxial box (Fig. 1).

    ``mass_per_length`` times the box side gives each wall's mass; with the
    default 0.01 the N = 16 box (L = 1) has the paper's wall mass 0.01.
    Keeping the mass per length fixed as N grows keeps the wall's vibration
    frequency (it touches ~L/d grains) and hence the stable time step
    independent of N.
    """

    mass_per_length: float = 0.01

    def __post_init__(self):
        plain_fields(self)
        v = self.mass_per_length
        _check(_finite(v) and v > 0, "wall_mass_per_length", v, "must be a finite number > 0")


@dataclass(frozen=True)
class SceneParams:
    """Everything that defines a packing before any protocol runs.

    Size convention for N != 16 (Sec. II D fixes only N = 16): grain sizes and
    the confining pressure stay as in the paper, so the box side is
    ``L = sqrt(N / 16)`` and the wall force is ``f0 = 0.8 L``; the loading
    rate is scaled the same way, ``eps = 1.28e-3 L``, so that the stress rate
    is the paper's for every N.

    ``placement`` chooses the initial positions of the separated grains:
    ``"random"`` (uniform, non-overlapping, the paper's "initially
    separated" grains; the default) or ``"grid"`` (one grain per cell of a
    square grid, jittered; kept for comparison).
    """

    n: int = 16
    seed: int = 0
    r_min: float = 0.07
    r_max: float = 0.1
    v_init: float = 0.5
    density: float = 1.0
    contact: ContactLaw = field(default_factory=ContactLaw)
    walls: WallSpec = field(default_factory=WallSpec)
    dt: float | None = None
    dt_safety: float = 50.0
    skin: float | None = None
    placement: str = "random"

    def __post_init__(self):
        plain_fields(self)
        check_type("contact", self.contact, ContactLaw)
        check_type("walls", self.walls, WallSpec)
        _check(is_integer(self.n) and self.n >= 2, "n", self.n,
               "a packing needs at least 2 grains (an integer)")
        _check(is_integer(self.seed) and 0 <= self.seed <= MAX_SEED,
               "seed", self.seed, f"the seed must be an integer in [0, {MAX_SEED}]")
        _check(_finite(self.r_min) and self.r_min > 0, "r_min", self.r_min, "radii must be positive")
        _check(_finite(self.r_max) and self.r_max >= self.r_min, "r_max", self.r_max, "must be >= r_min")
        _check(_finite(self.v_init) and self.v_init >= 0, "v_init", self.v_init, "must be finite and >= 0")
        _check(_finite(self.density) and self.density > 0, "density", self.density, "must be positive")
        _check(_finite(self.dt_safety) and self.dt_safety >= 1, "dt_safety", self.dt_safety,
               "the number of steps per contact time must be >= 1")
        _check(isinstance(self.placement, str) and self.placement in PLACEMENTS, "placement", self.placement,
               "must be one of " + ", ".join(repr(v) for v in PLACEMENTS))
        if self.skin is not None:
            _check(_finite(self.skin) and self.skin > 0, "skin", self.skin, "the neighbour-list skin must be positive")
        limit = stable_time_step(self)
        if self.dt is not None:
            _check(_finite(self.dt) and self.dt > 0, "dt", self.dt, "the time step must be a finite number > 0")
            _check(self.dt <= limit, "dt", self.dt,
                   f"above the stability limit {limit:.4g} of the explicit integrator for this contact law, "
                   "grain sizes and wall mass")

    # Derived quantities: cheap, and never stored twice.
    @property
    def box_length(self) -> float:
        return math.sqrt(self.n / 16.0)

    @property
    def f0(self) -> float:
        return 0.8 * self.box_length

    @property
    def wall_mass(self) -> float:
        return self.walls.mass_per_length * self.box_length

    @property
    def time_step(self) -> float:
        """The step used: ``dt`` if given, else ``contact_time / dt_safety``
        capped at half the stability limit."""
        if self.dt is not None:
            return self.dt
        return min(contact_time(self) / self.dt_safety, 0.5 * stable_time_step(self))

    @property
    def neighbour_skin(self) -> float:
        return self.skin if self.skin is not None else 0.1 * self.r_min

    def replace(self, **changes) -> "SceneParams":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _finite(v) -> bool:
    return _is_real(v) and math.isfinite(v)


#: bytes per grain a loading run needs at most (State arrays, the kernel's
#: neighbour list and cells, the in-memory snapshots before failure; measured
#: peak RSS growth at N = 65536 is about 2.5 kB per grain, this is a bound)
BYTES_PER_GRAIN = 6000
BYTES_BASE = 200 * 2 ** 20


def estimated_memory(n: int) -> int:
    """Upper estimate of the memory (bytes) one run of ``n`` grains needs."""
    return BYTES_BASE + BYTES_PER_GRAIN * int(n)


def _oscillator_limit(k: float, gamma: float, m: float) -> float:
    """Largest stable step of velocity Verlet for m x'' = -k x - gamma x'.

    For the kick-drift-kick scheme with the dashpot evaluated at the half-step
    velocity the amplification matrix stays bounded for
    omega dt <= 2 (sqrt(1 + zeta^2) - zeta), zeta = gamma / (2 sqrt(k m)).
    """
    omega = math.sqrt(k / m)
    zeta = gamma / (2.0 * math.sqrt(k * m))
    return 2.0 / omega * (math.sqrt(1.0 + zeta * zeta) - zeta)


def contact_time(p: SceneParams) -> float:
    """Duration of a head-on damped collision of the two lightest grains."""
    m = p.density * math.pi * p.r_min ** 2
    m_eff = 0.5 * m
    w0sq = p.contact.kn / m_eff
    b = p.contact.gamma_n / (2.0 * m_eff)
    wd2 = w0sq - b * b
    if wd2 <= 0:  # over-damped: the contact ends on the damping time scale
        return 1.0 / b
    return math.pi / math.sqrt(wd2)


def stable_time_step(p: SceneParams) -> float:
    """Stability limit of the explicit step for the stiffest oscillators present.

    Checked: the normal and the tangential (rolling-coupled) mode of two of the
    lightest grains, a light grain against a wall, and a wall pressed by a full
    row of light grains (about L / 2 r_min of them) held fixed.
    """
    c = p.contact
    m = p.density * math.pi * p.r_min ** 2
    mw = p.walls.mass_per_length * p.box_length
    # tangential mode of a disk pair: the contact point moves with v + r omega,
    # I = m r^2 / 2 makes the effective mass a third of the translational one.
    limits = [
        _oscillator_limit(c.kn, c.gamma_n, 0.5 * m),
        _oscillator_limit(c.kt, c.gamma_t, m / 6.0),
        _oscillator_limit(c.kn, c.gamma_n, m * mw / (m + mw)),
    ]
    n_row = max(1.0, p.box_length / (2.0 * p.r_min))
    limits.append(_oscillator_limit(n_row * c.kn, n_row * c.gamma_n, mw))
    return min(limits)


def scene_params_from_mapping(cfg: dict) -> SceneParams:
    """Build :class:`SceneParams` from a flat or nested mapping (a TOML/JSON
    table). Unknown keys raise :class:`ParameterError` naming them."""
    cfg = dict(cfg)
    contact_keys = {f.name for f in fields(ContactLaw)}
    scene_keys = {f.name for f in fields(SceneParams)} - {"contact", "walls"}
    contact = dict(cfg.pop("contact", {}) or {})
    walls = dict(cfg.pop("walls", {}) or {})
    if "wall_mass_per_length" in cfg:
        walls["mass_per_length"] = cfg.pop("wall_mass_per_length")
    for k in list(cfg):
        if k in contact_keys:
            contact[k] = cfg.pop(k)
    unknown = sorted(set(cfg) - scene_keys)
    unknown += sorted(f"contact.{k}" for k in set(contact) - contact_keys)
    unknown += sorted(f"walls.{k}" for k in set(walls) - {"mass_per_length"})
    if unknown:
        raise ParameterError(f"unknown configuration key(s): {', '.join(unknown)}")
    return SceneParams(contact=ContactLaw(**contact), walls=WallSpec(**walls), **cfg)
