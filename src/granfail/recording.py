"""Recording: time series, the event log and state snapshots in one HDF5 run file.

Run-file layout (``format = "granfail-run"``, ``format_version = 1``)::

    /                      attrs: format, format_version, granfail_version, created,
                                  n, seed, scene (JSON of SceneParams), preparation (JSON
                                  report), loading (JSON of LoadingProtocol), t_start,
                                  reference_box (L_x, L_y at the loading start), complete
    /series/<name>         1-D datasets, one entry per recorded sample (see SERIES)
    /events/<field>        step, time, i, j, old, new: one entry per contact status change
                           (j = -(w+1) for wall w; codes in granfail.contacts)
    /snapshots/<NNNNNN>    one group per snapshot: every State array as a dataset,
                           attrs time, step, label ("start", "periodic", "pre_failure",
                           "final"), t_start
    /failure               attrs: detected, time (loading time or NaN), R, stopped_because

The file is written as ``<name>.part`` and renamed when the run completes, so a
file under the final name is always whole. Snapshots restart a run bit for bit
(:func:`granfail.protocols.load` with the snapshot's ``t_start``).
"""
from __future__ import annotations

import datetime
import json
import os

import numpy as np

from .contacts import OPEN, EventLog, find_rattlers, is_sliding
from .kernel import wall_applied_force
from .params import SceneParams, from_mapping
from .scene import BOTTOM, LEFT, RIGHT, TOP, State

__all__ = ["SERIES", "Series", "observables", "RunWriter", "RunFile", "RunFileError"]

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


class RunFileError(RuntimeError):
    """A run file is missing, unreadable or not a granfail run."""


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
    lx, ly = state.box_lengths()
    lx0, ly0 = ref_box
    fx = wall_applied_force(kp, LEFT, state.time)
    fy = wall_applied_force(kp, TOP, state.time)
    closed = state.contact_status != OPEN
    wclosed = state.wall_contact_status != OPEN
    ratt = find_rattlers(state.n, state.contact_i[closed], state.contact_j[closed],
                         state.wall_contact_grain[wclosed])
    sx, sy = (lx - lx0) / lx0, (ly - ly0) / ly0
    return {
        "time": state.time - t_start,
        "ekin": state.kinetic_energy(),
        "ekin_walls": state.wall_kinetic_energy(),
        "wall_left": float(state.wall_pos[LEFT]), "wall_right": float(state.wall_pos[RIGHT]),
        "wall_bottom": float(state.wall_pos[BOTTOM]), "wall_top": float(state.wall_pos[TOP]),
        "force_x": fx, "force_y": fy, "strain_x": sx, "strain_y": sy, "eps_d": sy - sx,
        "sigma_d": fy / lx - fx / ly, "R": (fy - params.f0) / params.f0,
        "n_contacts": int(np.count_nonzero(closed)), "n_wall_contacts": int(np.count_nonzero(wclosed)),
        "n_sliding": int(np.count_nonzero(is_sliding(state.contact_status[closed]))),
        "n_rattlers": int(np.count_nonzero(ratt)),
    }


def _h5py():
    import h5py
    return h5py


def _version() -> str:
    from . import __version__
    return __version__


class RunWriter:
    """Writes one run file incrementally (see the module docstring for the layout)."""

    def __init__(self, path: str, params: SceneParams, flush_every: int = 2000):
        h5py = _h5py()
        self.path = os.fspath(path)
        self.part = self.path + ".part"
        self.params = params
        self._f = h5py.File(self.part, "w")
        a = self._f.attrs
        a["format"] = "granfail-run"
        a["format_version"] = 1
        a["granfail_version"] = _version()
        a["created"] = datetime.datetime.now(datetime.timezone.utc).isoformat()
        a["n"] = params.n
        a["seed"] = params.seed
        a["scene"] = json.dumps(params.to_dict())
        a["complete"] = False
        self._f.create_group("series")
        self._f.create_group("snapshots")
        ev = self._f.create_group("events")
        for name, dt in zip(EventLog.FIELDS, EventLog.DTYPES):
            ev.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dt, chunks=(4096,))
        self._rows = []
        self._flush_every = flush_every
        self._nsnap = 0
        self.reference_box = None

    def set_attrs(self, **attrs) -> None:
        for k, v in attrs.items():
            self._f.attrs[k] = json.dumps(v) if isinstance(v, (dict, list)) else v

    def set_reference(self, t_start: float, box) -> None:
        self.reference_box = tuple(box)
        self._f.attrs["t_start"] = t_start
        self._f.attrs["reference_box"] = np.asarray(box, float)

    def append_series(self, obs: dict) -> None:
        self._rows.append(obs)
        if len(self._rows) >= self._flush_every:
            self.flush()

    def append_events(self, ev: EventLog) -> None:
        g = self._f["events"]
        n0 = g["step"].shape[0]
        for name in EventLog.FIELDS:
            d = g[name]
            d.resize((n0 + len(ev),))
            d[n0:] = getattr(ev, name)

    def write_snapshot(self, state: State, label: str, t_start: float) -> str:
        name = f"{self._nsnap:06d}"
        g = self._f["snapshots"].create_group(name)
        for k in State.ARRAYS:
            g.create_dataset(k, data=getattr(state, k))
        g.attrs["time"] = state.time
        g.attrs["step"] = state.step
        g.attrs["label"] = label
        g.attrs["t_start"] = t_start
        self._nsnap += 1
        self.flush()
        return name

    def write_failure(self, result) -> None:
        g = self._f.require_group("failure")
        g.attrs["detected"] = bool(result.failure_detected)
        g.attrs["time"] = np.nan if result.failure_time is None else result.failure_time
        g.attrs["R"] = np.nan if result.failure_R is None else result.failure_R
        g.attrs["stopped_because"] = result.stopped_because

    def flush(self) -> None:
        if self._rows:
            g = self._f["series"]
            for k in SERIES:
                col = np.array([r[k] for r in self._rows])
                if k not in g:
                    g.create_dataset(k, data=col, maxshape=(None,), chunks=(4096,))
                else:
                    d = g[k]
                    n0 = d.shape[0]
                    d.resize((n0 + col.shape[0],))
                    d[n0:] = col
            self._rows = []
        self._f.flush()

    def close(self, complete: bool = True) -> str:
        """Flush and close; a complete run is renamed to its final name.
        Returns the path of the file left on disk."""
        if self._f is None:
            return self.path if complete else self.part
        self.flush()
        self._f.attrs["complete"] = bool(complete)
        self._f.close()
        self._f = None
        if complete:
            os.replace(self.part, self.path)
            return self.path
        return self.part

    def __enter__(self):
        return self

    def __exit__(self, et, ev, tb):
        self.close(complete=et is None)
        return False


class RunFile:
    """Read access to a run file written by :class:`RunWriter`."""

    def __init__(self, path: str):
        h5py = _h5py()
        self.path = os.fspath(path)
        if not os.path.exists(self.path):
            raise RunFileError(f"{self.path}: no such run file")
        try:
            self._f = h5py.File(self.path, "r")
        except OSError as e:
            raise RunFileError(f"{self.path}: not an HDF5 file ({e})") from None
        if self._f.attrs.get("format") != "granfail-run":
            self._f.close()
            raise RunFileError(f"{self.path}: not a granfail run file")

    def close(self):
        self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *a):
        self.close()

    @property
    def params(self) -> SceneParams:
        d = json.loads(self._f.attrs["scene"])
        return from_mapping(d)

    @property
    def attrs(self) -> dict:
        return dict(self._f.attrs)

    @property
    def t_start(self) -> float:
        return float(self._f.attrs["t_start"])

    @property
    def failure_time(self) -> float | None:
        g = self._f.get("failure")
        if g is None or not g.attrs.get("detected", False):
            return None
        return float(g.attrs["time"])

    @property
    def series(self) -> dict:
        return {k: self._f["series"][k][()] for k in self._f["series"]}

    @property
    def events(self) -> EventLog:
        g = self._f["events"]
        return EventLog(*(g[k][()] for k in EventLog.FIELDS))

    def snapshot_names(self) -> list:
        return sorted(self._f["snapshots"])

    def snapshot_info(self) -> list:
        """(name, time, step, label) of every snapshot, in time order."""
        out = []
        for name in self.snapshot_names():
            a = self._f["snapshots"][name].attrs
            out.append((name, float(a["time"]), int(a["step"]), str(a["label"])))
        return sorted(out, key=lambda r: (r[2], r[0]))

    def snapshot_times(self) -> np.ndarray:
        """Loading times of the snapshots."""
        return np.array([t for _, t, _, _ in self.snapshot_info()]) - self.t_start

    def snapshot(self, name_or_index) -> State:
        info = self.snapshot_info()
        if isinstance(name_or_index, (int, np.integer)):
            name = info[name_or_index][0]
        else:
            name = name_or_index
        g = self._f["snapshots"][name]
        arrays = {k: g[k][()] for k in State.ARRAYS}
        return State(**arrays, time=float(g.attrs["time"]), step=int(g.attrs["step"]))

    def snapshot_at(self, t_loading: float) -> State:
        """The last snapshot at or before loading time ``t_loading``."""
        info = self.snapshot_info()
        best = None
        for name, t, _, _ in info:
            if t - self.t_start <= t_loading + 1e-12:
                best = name
        if best is None:
            raise RunFileError(f"{self.path}: no snapshot at or before loading time {t_loading}")
        return self.snapshot(best)


def save_state(path: str, state: State, **attrs) -> None:
    """Write one State to a small HDF5 file (atomically), e.g. a cached packing;
    ``attrs`` (numbers, strings) are stored beside it."""
    h5py = _h5py()
    tmp = os.fspath(path) + ".part"
    with h5py.File(tmp, "w") as f:
        for k, v in attrs.items():
            f.attrs[k] = v
        f.attrs["format"] = "granfail-state"
        f.attrs["time"] = state.time
        f.attrs["step"] = state.step
        for k in State.ARRAYS:
            f.create_dataset(k, data=getattr(state, k))
    os.replace(tmp, path)


def load_state(path: str, with_attrs: bool = False):
    """Read a State written by :func:`save_state` (and its attrs, if asked)."""
    h5py = _h5py()
    if not os.path.exists(path):
        raise RunFileError(f"{path}: no such state file")
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != "granfail-state":
            raise RunFileError(f"{path}: not a granfail state file")
        state = State(**{k: f[k][()] for k in State.ARRAYS}, time=float(f.attrs["time"]),
                      step=int(f.attrs["step"]))
        return (state, dict(f.attrs)) if with_attrs else state
