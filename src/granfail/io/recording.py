"""Recording: time series, the event log, snapshots and checkpoints of a loading run.

A run is written so that no fault loses or corrupts what was already
recorded. For a run file ``DIR/run.h5``:

* ``DIR/run.h5.lock`` is held (``flock``) by the one process writing the run;
  a second writer is refused with the holder's pid, host and command. The
  kernel drops the lock when the holder dies, even by SIGKILL.
* While the run is under way it lives in ``DIR/run.h5.segments/``:
  ``meta.json`` (scene, protocols, preparation report) and one HDF5 file per
  segment, ``seg-NNNNNN.h5``, written every ``snapshot_interval`` and when the
  run is interrupted. Each segment holds the series samples, the events and
  the snapshots recorded since the previous one and ends with a checkpoint
  (:class:`~granfail.dem.protocols.LoadCheckpoint`: state, failure detector,
  stop time). A segment is written under a temporary name, synced and then
  renamed, so it is either whole or absent; ``ring-NNNNNN.h5`` beside it holds
  the states kept for the pre-failure snapshots at that checkpoint.
* When the run completes, the segments are assembled into ``DIR/run.h5``
  (again through a temporary name and a rename) and removed.

Every snapshot and checkpoint state carries a SHA-256 of its arrays, time
and step, every block of series and events (and the failure detector's
history) one of its values, every attribute one of its own value, and every
HDF5 file one of all its bytes, in its user block (:mod:`granfail.io.checksums`:
verified before the HDF5 library parses the file); meta.json carries one of
each key. They are verified whenever the data are read
(:class:`granfail.io.runfile.RunFile`); files of format_version 2, from before
the attribute and whole-file checksums, are read with a warning.
Before each write the free disk space is checked against the size of what
is about to be written, so a full disk gives an error naming the folder and
leaves the last complete segment readable.

Run-file layout (``format = "granfail-run"``, ``format_version = 3``; a
512-byte user block with the whole-file SHA-256 before the HDF5 data; every
group's attrs include ``attr_sha256``, the checksums of the others)::

    /                      attrs: format, format_version, granfail_version, created, n, seed,
                                  scene (JSON of SceneParams), preparation (JSON report),
                                  loading (JSON of LoadingProtocol), t_start, reference_box
                                  (L_x, L_y at the loading start), complete, resumed (count)
    /series/<name>         one entry per recorded sample (granfail.dem.observables.SERIES); attr sha256
    /events/<field>        step, time, i, j, old, new: one row per contact status change
                           (j = -(w+1) for wall w; codes in granfail.dem.contacts); attr sha256
    /snapshots/<NNNNNN>    every State array as a dataset; attrs time, step (simulation time
                           and step), label (start, periodic, pre_failure, final), t_start, sha256
    /failure               attrs: detected, time (loading time or NaN), R, stopped_because
"""
from __future__ import annotations

import datetime
import errno
import fcntl
import json
import os
import shutil
import socket
import sys
import time

import numpy as np

from .._version import __version__
from ..dem.contacts import EventLog
from ..dem.observables import SERIES
from ..dem.protocols import LoadCheckpoint
from ..dem.scene import State
from ..params import SceneParams
from .checksums import RunFileError, open_h5, read_attrs, read_meta, seal_meta, warn_unverified, write_attrs
from .jsonio import write_json_atomic
from .runfile import RunFile
from .runformat import (FORMAT, FORMAT_VERSION, _state_nbytes, block_digest, read_state, ring_files, segment_files,
                        segments_dir, write_block, write_h5_atomic, write_state)

__all__ = ["RunWriter", "RunLockedError", "RunLock", "assemble_run", "save_state", "load_state"]


class RunLockedError(RunFileError):
    """Another process is writing the run."""








# --------------------------------------------------------------------------- checksums











# --------------------------------------------------------------------------- safe files





# --------------------------------------------------------------------------- one writer per run

class RunLock:
    """An exclusive ``flock`` on ``<run>.lock``, with the holder described inside."""

    def __init__(self, run_path: str):
        self.run_path = os.fspath(run_path)
        self.path = self.run_path + ".lock"
        self._fd = None

    def acquire(self) -> "RunLock":
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise RunFileError(f"{self.path}: cannot create the lock file ({e.strerror})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                holder = os.pread(fd, 4096, 0).decode(errors="replace").strip() or "unknown process"
                os.close(fd)
                if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise RunLockedError(f"{self.run_path}: another granfail process is writing this run "
                                         f"({holder}); wait for it or choose another --out") from None
                raise RunFileError(f"{self.path}: cannot lock ({e.strerror})") from None
            # the previous holder may have removed the file between our open and flock
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        info = (f"pid {os.getpid()} on {socket.gethostname()}, since "
                f"{datetime.datetime.now().isoformat(timespec='seconds')}: {' '.join(sys.argv)[:300]}")
        os.ftruncate(fd, 0)
        os.pwrite(fd, info.encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            os.unlink(self.path)
        except OSError:
            pass
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
        return False


# --------------------------------------------------------------------------- the writer

def _series_block(rows: list) -> dict:
    return {k: np.array([r[k] for r in rows]) for k in SERIES} if rows else {}


class RunWriter:
    """Writes one run (``path`` = the final run file) in checkpointed segments.

    Create it, give it the run's attributes (:meth:`set_attrs`), hand it to
    :func:`granfail.dem.protocols.load` as the recorder, and :meth:`close` it
    (``complete=True`` assembles the run file). ``overwrite`` removes an
    earlier run at ``path``; without it an existing run (finished or not) is
    refused. ``resume`` continues a run whose segments are on disk: new
    segments are appended after the last complete one. ``wall_start``: the
    ``time.perf_counter()`` at which this session's work began (default:
    now); :meth:`wall_seconds` adds it to the earlier sessions' time, which
    every segment records in meta.json (``wall_seconds``), so that a resumed
    run's wall time is that of all its sessions up to their last segments.
    """

    def __init__(self, path: str, params: SceneParams, overwrite: bool = False, resume: bool = False,
                 wall_start: float | None = None):
        self.path = os.fspath(path)
        self.params = params
        self._wall_start = time.perf_counter() if wall_start is None else float(wall_start)
        self._wall_before = 0.0
        self.seg_dir = segments_dir(self.path)
        folder = os.path.dirname(os.path.abspath(self.path))
        if not os.path.isdir(folder):
            raise RunFileError(f"{folder}: no such folder")
        self._lock = RunLock(self.path).acquire()
        try:
            self._open(overwrite, resume)
        except BaseException:
            self._lock.release()
            raise

    def _open(self, overwrite: bool, resume: bool) -> None:
        exists = os.path.exists(self.path)
        partial = os.path.isdir(self.seg_dir)
        if resume:
            if not partial:
                raise RunFileError(f"{self.path}: no unfinished run to resume")
            self.meta = read_meta(os.path.join(self.seg_dir, "meta.json"))
            self._next = len(segment_files(self.seg_dir))
            self.reference_box = tuple(self.meta["reference_box"])
            self.meta["resumed"] = int(self.meta.get("resumed", 0)) + 1
            self._wall_before = float(self.meta.get("wall_seconds", 0.0))
        else:
            if (exists or partial) and not overwrite:
                what = "a finished run" if exists else "an unfinished run (granfail resume continues it)"
                raise RunFileError(f"{self.path}: {what} is there already; use --overwrite to replace it")
            if exists:
                os.unlink(self.path)
            if partial:
                shutil.rmtree(self.seg_dir)
            os.makedirs(self.seg_dir)
            p = self.params
            self.meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "granfail_version": __version__,
                         "created": datetime.datetime.now(datetime.timezone.utc).isoformat(),
                         "n": p.n, "seed": p.seed, "scene": p.to_dict(), "resumed": 0}
            self._next = 0
            self.reference_box = None
        # the segments are read (and verified) before meta.json is written: a damaged one changes nothing
        self._n_snap = sum(_segment_counts(self.seg_dir)) if resume else 0
        self._write_meta()
        self._rows, self._events, self._snaps = [], [], []
        self._failure = None
        self._closed = False

    def wall_seconds(self) -> float:
        """Wall seconds of this run's work: the earlier sessions' (to their last segment) and this one's."""
        return self._wall_before + time.perf_counter() - self._wall_start

    def _write_meta(self) -> None:
        write_json_atomic(os.path.join(self.seg_dir, "meta.json"), seal_meta(self.meta))

    # ---- what load() calls
    def set_attrs(self, **attrs) -> None:
        """Run attributes (JSON-able values): preparation, loading, ..."""
        self.meta.update(attrs)
        self._write_meta()

    def set_reference(self, t_start: float, box) -> None:
        self.reference_box = tuple(float(b) for b in box)
        self.meta["t_start"] = float(t_start)
        self.meta["reference_box"] = list(self.reference_box)
        self._write_meta()

    def append_series(self, obs: dict) -> None:
        self._rows.append(obs)

    def append_events(self, ev: EventLog) -> None:
        self._events.append(ev)

    def write_snapshot(self, state: State, label: str, t_start: float) -> str:
        name = f"{self._n_snap:06d}"
        self._snaps.append((name, state.copy(), label, float(t_start)))
        self._n_snap += 1
        return name

    def write_failure(self, result) -> None:
        self._failure = {"detected": bool(result.failure_detected),
                         "time": np.nan if result.failure_time is None else float(result.failure_time),
                         "R": np.nan if result.failure_R is None else float(result.failure_R),
                         "stopped_because": result.stopped_because}

    def checkpoint(self, ck: LoadCheckpoint) -> None:
        """End the current segment with a checkpoint that resumes the run."""
        k = self._next
        if ck.ring:
            ring_path = os.path.join(self.seg_dir, f"ring-{k:06d}.h5")

            def fill_ring(f):
                for r, st in enumerate(ck.ring):
                    write_state(f.create_group(f"{r:03d}"), st)
            write_h5_atomic(ring_path, fill_ring, sum(_state_nbytes(s) for s in ck.ring), "the pre-failure states")
        self._write_segment(ck, final=False)
        for old in ring_files(self.seg_dir):
            if old != f"ring-{k:06d}.h5":
                os.unlink(os.path.join(self.seg_dir, old))

    def _write_segment(self, ck: LoadCheckpoint | None, final: bool) -> None:
        k = self._next
        series = _series_block(self._rows)
        events = EventLog.concatenate(self._events)
        ev_cols = {f: getattr(events, f) for f in EventLog.FIELDS}
        snaps = list(self._snaps)
        nbytes = sum(a.nbytes for a in series.values()) + sum(a.nbytes for a in ev_cols.values())
        nbytes += sum(_state_nbytes(s) for _, s, _, _ in snaps) + (_state_nbytes(ck.state) if ck else 0)

        def fill(f):
            write_attrs(f, {"format": "granfail-segment", "index": k, "final": bool(final)})
            write_block(f, "series", series)
            write_block(f, "events", ev_cols)
            g = f.create_group("snapshots")
            for name, st, label, t_start in snaps:
                write_state(g.create_group(name), st, label=label, t_start=t_start)
            if ck is not None:
                c = f.create_group("checkpoint")
                write_state(c, ck.state, t_start=ck.t_start, reference_box=np.asarray(ck.reference_box),
                            stop_step=int(ck.stop_step), stopped_because=ck.stopped_because,
                            ring=len(ck.ring))
                d = c.create_dataset("detector_history", data=ck.detector.history)
                write_attrs(d, {**ck.detector.to_attrs(), "sha256": block_digest({"history": d[()]})})
            if self._failure is not None:
                write_attrs(f.create_group("failure"), self._failure)

        write_h5_atomic(os.path.join(self.seg_dir, f"seg-{k:06d}.h5"), fill, nbytes, f"segment {k}")
        self.meta["wall_seconds"] = self.wall_seconds()
        self._write_meta()
        self._next += 1
        self._rows, self._events, self._snaps = [], [], []

    def close(self, complete: bool = True) -> str:
        """Finish: a complete run is written as the final segment and assembled
        into the run file. An incomplete one keeps its segments (resume
        continues from the last checkpoint). Returns what is on disk."""
        if self._closed:
            return self.path if complete else self.seg_dir
        self._closed = True
        try:
            if complete:
                self._write_segment(None, final=True)
                assemble_run(self.path)
                return self.path
            return self.seg_dir
        finally:
            self._lock.release()

    def __enter__(self):
        return self

    def __exit__(self, et, ev, tb):
        self.close(complete=et is None)
        return False








def _segment_counts(seg_dir: str) -> list:
    out = []
    for n in segment_files(seg_dir):
        path = os.path.join(seg_dir, n)
        f, _ = open_h5(path)
        with f:
            if "snapshots" not in f:
                raise RunFileError(f"{path}: not a granfail segment (no /snapshots)")
            out.append(len(f["snapshots"]))
    return out


def assemble_run(run_path: str) -> None:
    """Join the segments of a finished run into the run file and remove them."""
    seg_dir = segments_dir(run_path)
    with RunFile(run_path, prefer_segments=True) as rf:
        if not rf.complete:
            raise RunFileError(f"{run_path}: the run is not finished, nothing to assemble")
        series, events, info = rf.series, rf.events, rf.snapshot_info()
        ev_cols = {f: getattr(events, f) for f in EventLog.FIELDS}
        states = [(name, rf.snapshot(name), label) for name, _, _, label in info]
        meta, failure = rf.meta, rf.failure_attrs
    nbytes = sum(a.nbytes for a in series.values()) + sum(_state_nbytes(s) for _, s, _ in states)

    def fill(f):
        attrs = {key: json.dumps(v) if isinstance(v, (dict, list)) and key != "reference_box" else v
                 for key, v in meta.items()}
        # the layout written here is this version's, whichever version began the run
        attrs.update(format_version=FORMAT_VERSION, complete=True,
                     reference_box=np.asarray(meta.get("reference_box", (np.nan, np.nan)), float))
        write_attrs(f, attrs)
        write_block(f, "series", series)
        write_block(f, "events", ev_cols)
        g = f.create_group("snapshots")
        for name, st, label in states:
            write_state(g.create_group(name), st, label=label, t_start=float(meta["t_start"]))
        write_attrs(f.create_group("failure"), failure)

    write_h5_atomic(run_path, fill, nbytes, "the run file")
    shutil.rmtree(seg_dir)


def save_state(path: str, state: State, **attrs) -> None:
    """Write one State to a small HDF5 file (atomically, with its checksum),
    e.g. a cached packing; ``attrs`` (numbers, strings) are stored beside it."""
    def fill(f):
        write_attrs(f, {**attrs, "format": "granfail-state"})
        write_state(f, state)
    write_h5_atomic(os.fspath(path), fill, _state_nbytes(state), "the state")


def load_state(path: str, with_attrs: bool = False):
    """Read a State written by :func:`save_state` (and its attrs, if asked),
    the file and every attribute verified (a file saved before the
    checksums: with a warning)."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise RunFileError(f"{path}: no such state file")
    f, sealed = open_h5(path)
    with f:
        if f.attrs.get("format") != "granfail-state":
            raise RunFileError(f"{path}: not a granfail state file")
        if not sealed:
            warn_unverified(path)
        attrs = read_attrs(f, path, legacy=not sealed)
        state = read_state(f, path, legacy=not sealed)
        return (state, attrs) if with_attrs else state


