"""Configuration: TOML/JSON files and ``--set`` overrides, read strictly.

A configuration has the sections ``[scene]`` (:class:`SceneParams`; the
contact-law fields such as ``mu`` and ``wall_mass_per_length`` sit in it
too), ``[preparation]`` (:class:`PreparationProtocol`), ``[loading]``
(:class:`LoadingProtocol`) and ``[loading.failure]``
(:class:`FailureCriterion`). ``--set section.key=value`` uses the same
names (``--set loading.failure.ke_factor=50``).

Every value is checked against the type of its field before anything runs:
a bool is not a number, ``"0.3"`` (a string) is not a number, ``16.0`` is
not an integer, a section must be a table. Unknown sections and keys are
refused with their names. :func:`defaults_table` lists every key with its
default and meaning (``granfail config --defaults``).
"""
from __future__ import annotations

import dataclasses
import json
import math
import os

from ..dem.failure import FailureCriterion
from ..params import ContactLaw, ParameterError, SceneParams, WallSpec
from ..dem.protocols import LoadingProtocol, PreparationProtocol

__all__ = ["ConfigError", "Config", "read_config_file", "apply_override", "apply_overrides", "build", "defaults_table",
           "defaults_toml", "config_from_mapping", "loading_protocol_from_dict", "preparation_from_dict", "SECTIONS"]


class ConfigError(ParameterError):
    """A configuration file or override is malformed."""


HELP = {
    "scene": {
        "n": "number of grains (the box side is L = sqrt(n / 16))",
        "seed": "seed of the random radii, positions and velocities",
        "r_min": "smallest grain radius", "r_max": "largest grain radius",
        "v_init": "initial velocities are uniform in [-v_init, v_init]",
        "density": "grain density (mass of a disk: density pi r^2)",
        "dt": "time step; none: the contact time of the lightest pair / dt_safety",
        "dt_safety": "time steps per binary contact time when dt is none",
        "skin": "neighbour-list skin; none: 0.1 r_min",
        "placement": "initial positions: random (uniform, non-overlapping) or grid (jittered square grid)",
        "kn": "normal spring stiffness (Eq. 1)", "kt": "tangential spring stiffness (Eq. 3)",
        "gamma_n": "normal dashpot coefficient", "gamma_t": "tangential dashpot coefficient",
        "mu": "Coulomb friction coefficient (Eq. 5); walls are frictionless",
        "wall_mass_per_length": "mass of a wall per unit length (0.01 gives the paper's 0.01 at n = 16)",
    },
    "preparation": {
        "compress_time": "stage 1: walls pushed with f0, centre-of-mass motion damped (Sec. II D)",
        "settle_time": "stage 2: every grain's motion damped",
        "compress_damping_rate": "stage 1: rate c1 of the centre-of-mass damping -c1 m V (not given by the paper)",
        "settle_damping_rate": "stage 2: rate c2 of the grain damping -c2 m v (not given by the paper)",
        "damping_rate": "one rate for both stages instead of c1 and c2; none: use c1 and c2",
        "record_events": "record the status changes of the preparation too",
        "jam_tolerance": "stage 1 is extended while the box area shrinks by more than this per time unit",
        "max_compress_time": "longest stage 1; none: compress_time * max(1, L / 4)",
    },
    "loading": {
        "rate": "loading rate eps of Eq. 6 (force per time); none: 1.28e-3 L",
        "smooth_time": "duration of the parabolic start of the loading force",
        "t_max": "longest loading time",
        "tail": "loading time kept after a detected failure",
        "stop_at_failure": "stop tail after the failure (else at t_max)",
        "record_interval": "time between two samples of the series",
        "snapshot_interval": "time between two periodic snapshots (and checkpoints)",
        "pre_failure_interval": "time between the states kept for the pre-failure snapshots",
        "pre_failure_snapshots": "how many states before the failure are kept as snapshots",
        "record_events": "record every contact status change",
    },
    "loading.failure": {
        "ke_factor": "kinetic energy / baseline that counts as a crossing (> 1)",
        "baseline_window": "window whose median kinetic energy is the baseline",
        "baseline_gap": "the baseline window ends this long before now, refreshed this often",
        "ke_floor": "lowest baseline (a quiet packing must not fail on rounding noise)",
        "strain_jump": "change of the deviatoric strain (Eq. 33) that confirms a crossing",
        "confirm_window": "time after a crossing within which the strain must jump",
    },
}

SECTIONS = tuple(HELP)


def _field_types(cls) -> dict:
    return {f.name: str(f.type) for f in dataclasses.fields(cls)}


_TYPES = {
    "scene": {**{k: v for k, v in _field_types(SceneParams).items() if k not in ("contact", "walls")},
              **_field_types(ContactLaw), "wall_mass_per_length": "float"},
    "preparation": _field_types(PreparationProtocol),
    "loading": {k: v for k, v in _field_types(LoadingProtocol).items() if k != "failure"},
    "loading.failure": _field_types(FailureCriterion),
}
assert all(set(_TYPES[s]) == set(HELP[s]) for s in SECTIONS), "every configuration key has a help text"


def _describe(v) -> str:
    if isinstance(v, str):
        return f"the string {v!r}"
    if isinstance(v, bool):
        return f"the boolean {str(v).lower()}"
    if isinstance(v, dict):
        return "a table"
    return repr(v)


def _coerce(key: str, typ: str, v):
    """Check a value read from a file against a field type; returns it (ints
    are accepted for float fields and become floats)."""
    optional = "None" in typ
    base = typ.replace("| None", "").replace("None |", "").strip()
    if v is None:
        if optional:
            return None
        raise ConfigError(f"{key}: a value is required (got none)")
    if base == "bool":
        if isinstance(v, bool):
            return v
        raise ConfigError(f"{key}: expected true or false, got {_describe(v)}")
    if base == "int":
        if isinstance(v, int) and not isinstance(v, bool):
            return v
        raise ConfigError(f"{key}: expected an integer, got {_describe(v)}")
    if base == "float":
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return float(v)
        raise ConfigError(f"{key}: expected a number, got {_describe(v)}")
    if base == "str" and not isinstance(v, str):
        raise ConfigError(f"{key}: expected a string, got {_describe(v)}")
    return v


def _parse_text(key: str, typ: str, text: str):
    """A ``--set`` value, parsed by the field's type."""
    optional = "None" in typ
    base = typ.replace("| None", "").replace("None |", "").strip()
    t = text.strip()
    if optional and t.lower() in ("none", "null"):
        return None
    try:
        if base == "bool":
            if t.lower() not in ("true", "false"):
                raise ValueError
            return t.lower() == "true"
        if base == "int":
            return int(t)
        if base == "float":
            return float(t)
    except ValueError:
        kind = {"bool": "true or false", "int": "an integer", "float": "a number"}[base]
        raise ConfigError(f"--set {key}={text}: expected {kind}" + (" or none" if optional else "")) from None
    return t


@dataclasses.dataclass
class Config:
    """The four sections as plain dicts of checked values (missing keys take
    their defaults in :func:`build`)."""

    scene: dict = dataclasses.field(default_factory=dict)
    preparation: dict = dataclasses.field(default_factory=dict)
    loading: dict = dataclasses.field(default_factory=dict)
    failure: dict = dataclasses.field(default_factory=dict)

    def section(self, name: str) -> dict:
        return self.failure if name == "loading.failure" else getattr(self, name)

    def get(self, key: str):
        section, _, name = key.rpartition(".")
        return self.section(section).get(name)


def _split_key(key: str) -> tuple[str, str]:
    section, _, name = key.rpartition(".")
    if section not in SECTIONS:
        if section == "failure":
            raise ConfigError(f"{key}: the failure criterion is the section loading.failure "
                              f"(write loading.failure.{name})")
        raise ConfigError(f"{key}: unknown section {section or '(none)'!r}; the sections are "
                          + ", ".join(SECTIONS))
    if name not in _TYPES[section]:
        raise ConfigError(f"{key}: unknown key {name!r} in [{section}]; known: "
                          + ", ".join(sorted(_TYPES[section])))
    return section, name


def config_from_mapping(data, source: str) -> Config:
    """A :class:`Config` from a nested mapping (a parsed TOML/JSON file)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: the top level must be a table with sections {', '.join(SECTIONS[:3])}")
    cfg = Config()
    for sec, body in data.items():
        if sec not in ("scene", "preparation", "loading"):
            raise ConfigError(f"{source}: unknown section [{sec}]; the sections are " + ", ".join(SECTIONS))
        if not isinstance(body, dict):
            raise ConfigError(f"{source}: [{sec}] must be a table, got {_describe(body)}")
        for name, v in body.items():
            if sec == "loading" and name == "failure":
                if not isinstance(v, dict):
                    raise ConfigError(f"{source}: loading.failure must be a table ([loading.failure]), "
                                      f"got {_describe(v)}")
                for fname, fv in v.items():
                    s, n = _split_key(f"loading.failure.{fname}")
                    cfg.failure[n] = _coerce(f"loading.failure.{fname}", _TYPES[s][n], fv)
                continue
            s, n = _split_key(f"{sec}.{name}")
            cfg.section(s)[n] = _coerce(f"{sec}.{name}", _TYPES[s][n], v)
    return cfg


def read_config_file(path: str) -> Config:
    """Read a ``.toml`` or ``.json`` configuration; errors name the file and the problem."""
    if not os.path.exists(path):
        raise ConfigError(f"--config {path}: no such file")
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as e:
        raise ConfigError(f"--config {path}: cannot read ({e.strerror})") from None
    if path.endswith(".json"):
        try:
            data = json.loads(raw.decode())
        except (ValueError, UnicodeDecodeError) as e:
            raise ConfigError(f"--config {path}: not valid JSON ({e})") from None
    else:
        import tomllib
        try:
            data = tomllib.loads(raw.decode())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise ConfigError(f"--config {path}: not valid TOML ({e})") from None
    return config_from_mapping(data, f"--config {path}")


def apply_override(cfg: Config, item: str) -> str:
    """Apply one ``section.key=value``; returns the full key."""
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected section.key=value, e.g. loading.t_max=2000")
    key, text = item.split("=", 1)
    key = key.strip()
    section, name = _split_key(key)
    cfg.section(section)[name] = _parse_text(key, _TYPES[section][name], text)
    return key


def apply_overrides(cfg: Config, items) -> dict:
    """Apply ``section.key=value`` items in order; {key: item}. A key set
    twice is refused, even with the same value: no item may be overridden
    by a later one without a word."""
    given: dict = {}
    for item in items:
        key = apply_override(cfg, item)
        if key in given:
            raise ConfigError(f"--set {item}: {key} is set twice (also --set {given[key]}); give it once")
        given[key] = item
    return given


def build(cfg: Config) -> tuple[SceneParams, PreparationProtocol, LoadingProtocol]:
    """The parameter objects (each validates its values)."""
    scene = dict(cfg.scene)
    contact = {k: scene.pop(k) for k in list(scene) if k in _field_types(ContactLaw)}
    walls = {"mass_per_length": scene.pop("wall_mass_per_length")} if "wall_mass_per_length" in scene else {}
    params = SceneParams(contact=ContactLaw(**contact), walls=WallSpec(**walls), **scene)
    prep = PreparationProtocol(**cfg.preparation)
    load = LoadingProtocol(failure=FailureCriterion(**cfg.failure), **cfg.loading)
    return params, prep, load


def loading_protocol_from_dict(d: dict) -> LoadingProtocol:
    """The protocol stored in a run file (``LoadingProtocol.to_dict()``)."""
    d = dict(d or {})
    fail = d.pop("failure", {}) or {}
    return LoadingProtocol(failure=FailureCriterion(**fail), **d)


def preparation_from_dict(d: dict) -> PreparationProtocol:
    return PreparationProtocol(**dict(d or {}))


def _defaults() -> dict:
    p = SceneParams()
    scene = {k: getattr(p, k) for k in _TYPES["scene"] if hasattr(p, k)}
    scene.update(dataclasses.asdict(p.contact))
    scene["wall_mass_per_length"] = p.walls.mass_per_length
    return {"scene": scene, "preparation": dataclasses.asdict(PreparationProtocol()),
            "loading": {k: v for k, v in dataclasses.asdict(LoadingProtocol()).items() if k != "failure"},
            "loading.failure": dataclasses.asdict(FailureCriterion())}


def defaults_table() -> dict:
    """{section: {key: {"default", "type", "help"}}} for every configuration key."""
    d = _defaults()
    return {s: {k: {"default": d[s][k], "type": _TYPES[s][k].replace(" ", ""), "help": HELP[s][k]}
                for k in HELP[s]} for s in SECTIONS}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float) and math.isfinite(v):
        return repr(v)
    return json.dumps(v)


def defaults_toml() -> str:
    """Every key with its default and meaning, as a TOML file one can edit
    (keys whose default is derived are commented out)."""
    lines = ["# granfail configuration: every key with its default (granfail config --defaults)", ""]
    for s, rows in defaults_table().items():
        lines.append(f"[{s}]")
        for k, r in rows.items():
            text = f"{k} = {_toml_value(r['default'])}" if r["default"] is not None else f"# {k} = (derived)"
            lines.append(f"{text:<34} # {r['help']} [{r['type']}]")
        lines.append("")
    return "\n".join(lines)
