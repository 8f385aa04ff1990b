"""Reading runs back: :class:`RunFile` over a finished run file or the
segments of an unfinished one (layout in :mod:`granfail.io.recording`), and
the run summary (``summary.json``).

``RunFile(p)`` accepts the run file ``DIR/run.h5``, the run folder ``DIR``,
or the path of a run file that is still being written (then its segments,
up to the last complete one, are read). Every checksum is verified on read
(:mod:`granfail.io.checksums`): each HDF5 file against its whole-file SHA-256
before the HDF5 library parses it, every attribute (scene, protocols,
preparation report, reference, failure record, snapshot index) and every
key of meta.json when the run is opened, a snapshot, series or event block
when it is read; a mismatch raises :class:`RunFileError` naming the file
(and the attribute). A file that is not a run (another HDF5 file, one
without the groups of a run) is refused with a RunFileError naming it.

Run files of format_version 2 (and their segments) predate the whole-file
and attribute checksums: they are read with an
:class:`~granfail.io.checksums.UnverifiedFileWarning`, their arrays verified
and their metadata not.
"""
from __future__ import annotations

import json
import math
import os
from typing import NamedTuple

import numpy as np

from .checksums import SEALED_SINCE, open_h5, read_attrs, read_meta, warn_unverified
from ..dem.contacts import EventLog
from ..dem.observables import SERIES
from ..params import scene_params_from_mapping, SceneParams
from ..dem.protocols import LoadCheckpoint
from .checksums import RunFileError
from .runformat import (FORMAT, block_digest, read_checkpoint, read_state, ring_files, segment_files,
                        segments_dir)
from ..dem.scene import State

__all__ = ["RunFile", "RunFileError", "SnapshotInfo", "SnapshotRef", "resolve_run_path", "run_summary", "read_summary",
           "SUMMARY_FIELDS"]


class SnapshotInfo(NamedTuple):
    """One snapshot of a run: its name, simulation time, kernel step and label."""

    name: str
    time: float
    step: int
    label: str


class SnapshotRef(NamedTuple):
    """The snapshot chosen for a loading time: its name, its own loading time and its label."""

    name: str
    loading_time: float
    label: str

RUN_FILE_NAME = "run.h5"


def resolve_run_path(path: str) -> str:
    """The run-file path for a folder or a run file (finished or not)."""
    path = os.fspath(path)
    if os.path.isdir(path) and not path.endswith(".segments"):
        return os.path.join(path, RUN_FILE_NAME)
    if path.endswith(".segments"):
        return path[: -len(".segments")]
    return path


#: the groups every run file and segment holds
_GROUPS = ("series", "events", "snapshots")
#: root attributes holding JSON documents
_JSON_ATTRS = ("scene", "preparation", "loading")


def _open_h5(path, legacy: bool):
    """A segment or ring file, verified; one without the whole-file checksum only for a ``legacy`` run."""
    f, sealed = open_h5(path)
    if not (sealed or legacy):
        f.close()
        raise RunFileError(f"{path}: has no whole-file checksum, the file is damaged")
    return f


def _check_layout(f, path, what):
    missing = [g for g in _GROUPS if g not in f]
    if missing:
        raise RunFileError(f"{path}: not a granfail {what} (no /{missing[0]} group)")


def _index(group, path, seg, legacy):
    """The snapshot index rows of a /snapshots group, each snapshot's attributes verified."""
    rows = []
    for name in sorted(group):
        a = read_attrs(group[name], f"{path}: snapshot {name}", legacy)
        try:
            rows.append((name, float(a["time"]), int(a["step"]), str(a["label"]), seg))
        except (KeyError, TypeError, ValueError) as e:
            raise RunFileError(f"{path}: snapshot {name}: unreadable ({e})") from None
    return rows


def _verified_block(group, fields, where, legacy=False):
    a = read_attrs(group, where, legacy)
    try:
        cols = {k: group[k][()] for k in fields if k in group}
        stored = a.get("sha256")
    except (OSError, KeyError) as e:
        raise RunFileError(f"{where}: unreadable ({e})") from None
    if stored is None or block_digest(cols) != stored:
        raise RunFileError(f"{where}: checksum mismatch, the stored data are corrupted")
    return cols


class RunFile:
    """Read access to a run (see the module docstring for what ``path`` may be)."""

    def __init__(self, path: str, prefer_segments: bool = False):
        self.path = resolve_run_path(path)
        seg_dir = segments_dir(self.path)
        if os.path.isdir(seg_dir) and (prefer_segments or not os.path.exists(self.path)):
            self._open_segments(seg_dir)
        elif os.path.exists(self.path):
            self._open_file()
        else:
            raise RunFileError(f"{path}: no run there (no {RUN_FILE_NAME} and no unfinished run)")

    # ---- the two sources
    def _open_file(self):
        self._segments = None
        self._f = None
        f, sealed = open_h5(self.path)
        try:
            self._read_file(f, sealed)
        except (OSError, KeyError) as e:
            f.close()
            raise RunFileError(f"{self.path}: unreadable ({e})") from None
        except BaseException:
            f.close()
            raise
        self._f = f

    def _read_file(self, f, sealed: bool):
        path = self.path
        if f.attrs.get("format") != FORMAT:
            raise RunFileError(f"{path}: not a granfail run file")
        version = f.attrs.get("format_version")
        self._legacy = not sealed
        if not sealed:
            if not isinstance(version, (int, np.integer)) or version >= SEALED_SINCE:
                raise RunFileError(f"{path}: has no whole-file checksum, the file is damaged")
            warn_unverified(path)
        _check_layout(f, path, "run file")
        meta = read_attrs(f, path, self._legacy)
        for k in _JSON_ATTRS:
            if isinstance(meta.get(k), str):
                try:
                    meta[k] = json.loads(meta[k])
                except ValueError:
                    raise RunFileError(f"{path}: attribute {k!r} unreadable (not JSON)") from None
        self.meta = meta
        self.complete = bool(meta.get("complete", False))
        self.failure_attrs = read_attrs(f["failure"], f"{path}:/failure", self._legacy) if "failure" in f else {}
        self._index = _index(f["snapshots"], path, None, self._legacy)

    def _open_segments(self, seg_dir):
        self._f = None
        self.meta = read_meta(os.path.join(seg_dir, "meta.json"))
        version = self.meta.get("format_version")
        self._legacy = isinstance(version, int) and version < SEALED_SINCE
        self._segments = [os.path.join(seg_dir, n) for n in segment_files(seg_dir)]
        self._seg_dir = seg_dir
        self.complete = False
        self.failure_attrs = {}
        self._index = []
        for k, p in enumerate(self._segments):
            with _open_h5(p, self._legacy) as f:
                _check_layout(f, p, "segment")
                a = read_attrs(f, p, self._legacy)
                self._index += _index(f["snapshots"], p, k, self._legacy)
                if a.get("final", False):
                    self.complete = True
                    self.failure_attrs = read_attrs(f["failure"], f"{p}:/failure", self._legacy) \
                        if "failure" in f else {}
        self._index.sort(key=lambda r: (r[2], r[0]))

    def close(self):
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self):
        return self

    def __exit__(self, *a):
        self.close()

    # ---- attributes
    @property
    def finished(self) -> bool:
        """True for a run that reached its end (not only a checkpoint)."""
        return self.complete

    @property
    def params(self) -> SceneParams:
        return scene_params_from_mapping(self.meta["scene"])

    @property
    def attrs(self) -> dict:
        """The run's attributes, JSON values decoded."""
        return dict(self.meta)

    @property
    def t_start(self) -> float:
        if "t_start" not in self.meta:
            raise RunFileError(f"{self.path}: the loading has not started")
        return float(self.meta["t_start"])

    @property
    def failure_time(self) -> float | None:
        if not self.failure_attrs.get("detected", False):
            return None
        return float(self.failure_attrs["time"])

    # ---- data
    def _blocks(self, group_name, fields):
        where = f"{self.path}:/{group_name}"
        if self._segments is None:
            return [_verified_block(self._f[group_name], fields, where, self._legacy)]
        out = []
        for p in self._segments:
            with _open_h5(p, self._legacy) as f:
                out.append(_verified_block(f[group_name], fields, f"{p}:/{group_name}", self._legacy))
        return out

    @property
    def series(self) -> dict:
        blocks = [b for b in self._blocks("series", SERIES) if b]
        if not blocks:
            return {k: np.zeros(0) for k in SERIES}
        return {k: np.concatenate([b[k] for b in blocks]) for k in blocks[0]}

    @property
    def events(self) -> EventLog:
        blocks = self._blocks("events", EventLog.FIELDS)
        return EventLog.concatenate(EventLog(*(b[k] for k in EventLog.FIELDS)) for b in blocks)

    def snapshot_names(self) -> list:
        return [r[0] for r in self._index]

    def snapshot_info(self) -> list[SnapshotInfo]:
        """Every snapshot, in time order."""
        return [SnapshotInfo(*r[:4]) for r in self._index]

    def snapshot_times(self) -> np.ndarray:
        """Loading times of the snapshots."""
        return np.array([r[1] for r in self._index]) - self.t_start

    def snapshot(self, name_or_index) -> State:
        if isinstance(name_or_index, (int, np.integer)):
            row = self._index[name_or_index]
        else:
            rows = [r for r in self._index if r[0] == name_or_index]
            if not rows:
                raise RunFileError(f"{self.path}: no snapshot {name_or_index!r}")
            row = rows[0]
        name, seg = row[0], row[4]
        if seg is None:
            return read_state(self._f["snapshots"][name], f"{self.path}: snapshot {name}", self._legacy)
        p = self._segments[seg]
        with _open_h5(p, self._legacy) as f:
            return read_state(f["snapshots"][name], f"{p}: snapshot {name}", self._legacy)

    def check_loading_time(self, t: float, asked: str) -> float:
        """``t`` if it lies within the span of the run's snapshots, else a
        RunFileError naming that span (``asked``: how the user wrote it)."""
        times = self.snapshot_times()
        if not math.isfinite(t) or t < times.min() - 1e-9 or t > times.max() + 1e-9:
            raise RunFileError(f"--at {asked}: outside the run, whose snapshots span loading times "
                               f"{times.min():.6g} to {times.max():.6g}")
        return t

    def snapshot_before(self, t_loading: float) -> SnapshotRef | None:
        """The last snapshot at or before loading time ``t_loading``, or None."""
        best = None
        for name, t, _, label, _ in self._index:
            if t - self.t_start <= t_loading + 1e-9:
                best = SnapshotRef(name, t - self.t_start, label)
        return best

    def first_snapshot(self) -> SnapshotRef:
        """The first snapshot (the loading start)."""
        name, t, _, label, _ = self._index[0]
        return SnapshotRef(name, t - self.t_start, label)

    def snapshot_at(self, t_loading: float) -> State:
        """The last snapshot at or before loading time ``t_loading``."""
        best = self.snapshot_before(t_loading)
        if best is None:
            raise RunFileError(f"{self.path}: no snapshot at or before loading time {t_loading}")
        return self.snapshot(best.name)

    def latest_checkpoint(self) -> LoadCheckpoint:
        """The checkpoint of the last complete segment of an unfinished run."""
        if self._segments is None or not self._segments:
            raise RunFileError(f"{self.path}: no checkpoint to resume from")
        last = self._segments[-1]
        k = len(self._segments) - 1
        ring = os.path.join(self._seg_dir, f"ring-{k:06d}.h5")
        return read_checkpoint(last, ring if f"ring-{k:06d}.h5" in ring_files(self._seg_dir) else None,
                               legacy=self._legacy)

    @property
    def n_segments(self) -> int:
        return 0 if self._segments is None else len(self._segments)


#: the fields of summary.json, in order
SUMMARY_FIELDS = ("n", "seed", "dt", "box_length", "f0", "loading_rate", "ke_after_compression",
                  "ke_after_settling", "prepared_box", "compress_time_used", "jammed", "failure_detected",
                  "failure_time", "R_failure", "stopped_because", "events", "steps", "snapshots", "resumed",
                  "wall_time", "run_file")


def read_summary(path: str) -> dict:
    """A run's summary.json (a JSON object), or a one-line RunFileError naming it."""
    try:
        with open(path, "rb") as fh:
            s = json.loads(fh.read().decode())
    except (OSError, ValueError) as e:
        raise RunFileError(f"{path}: not a readable run summary ({e}); remove it and run granfail resume "
                           "to write it again from the run file") from None
    if not isinstance(s, dict):
        raise RunFileError(f"{path}: not a readable run summary (not a JSON object); remove it and run "
                           "granfail resume to write it again from the run file")
    return s


def _num(v):
    v = float(v)
    return None if math.isnan(v) else v


def run_summary(rf: RunFile, wall_time: float) -> dict:
    """summary.json of a finished run, from its run file alone (so a resumed run
    has the same fields, and values, as the uninterrupted one)."""
    from ..dem.protocols import LoadingProtocol
    from .config import loading_protocol_from_dict
    params = rf.params
    prep = rf.meta.get("preparation", {}) or {}
    proto: LoadingProtocol = loading_protocol_from_dict(rf.meta.get("loading", {}))
    fa = rf.failure_attrs
    info = rf.snapshot_info()
    step0 = int(round(rf.t_start / params.time_step))
    last_step = info[-1][2] if info else step0
    return {
        "n": params.n, "seed": params.seed, "dt": params.time_step, "box_length": params.box_length,
        "f0": params.f0, "loading_rate": proto.loading_rate(params),
        "ke_after_compression": prep.get("ke_after_compression"), "ke_after_settling": prep.get("ke_after_settling"),
        "prepared_box": list(prep.get("box", [])), "compress_time_used": prep.get("compress_time_used"),
        "jammed": prep.get("jammed"),
        "failure_detected": bool(fa.get("detected", False)), "failure_time": _num(fa.get("time", math.nan)),
        "R_failure": _num(fa.get("R", math.nan)), "stopped_because": str(fa.get("stopped_because", "")),
        "events": len(rf.events), "steps": int(prep.get("steps", 0)) + (last_step - step0),
        "snapshots": len(info), "resumed": int(rf.meta.get("resumed", 0)),
        "wall_time": wall_time, "run_file": os.path.basename(rf.path),
    }
