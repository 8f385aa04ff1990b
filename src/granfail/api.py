"""The single-run Python API: a scene with prepare and load steps, and the
kill-safe runs into a folder that ``granfail run`` and ``granfail resume`` use."""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

from .params import ParameterError, SceneParams, check_int, check_type, estimated_memory, scene_params_from_mapping
from .dem.protocols import (Interrupted, LoadingProtocol, LoadInterrupted, LoadResult, PreparationProtocol,
                        PreparationReport, load, prepare)
from .dem.kernel import openmp_kernel
from .trigger.faults import AnalysisFailed
from .io.jsonio import JSONTargetError
from .io.checksums import RunFileError
from .io.jsonio import write_json_atomic
from .io.recording import RunLock, RunWriter, assemble_run
from .io.runformat import segments_dir
from .io.runfile import RunFile, read_summary, resolve_run_path, run_summary
from .io.config import loading_protocol_from_dict
from .trigger.analysis import TriggerOptions, TriggerReport, analyze_run
from .trigger.group import collective

__all__ = ["Scene", "RunOutcome", "check_threads", "run_to_folder", "resume_run", "trigger_run", "check_trigger_target",
           "check_memory", "SUMMARY_NAME", "TRIGGER_NAME", "TriggerOptions", "TriggerReport", "AnalysisFailed"]

SUMMARY_NAME = "summary.json"
TRIGGER_NAME = "trigger.json"


def available_memory() -> int | None:
    """MemAvailable of /proc/meminfo in bytes (None where unknown)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def check_memory(params: SceneParams) -> None:
    """Refuse a packing that cannot fit in memory, before allocating anything."""
    need, have = estimated_memory(params.n), available_memory()
    if have is not None and need > have:
        raise ParameterError(f"n={params.n}: needs about {need / 2**30:.1f} GiB of memory, "
                             f"{have / 2**30:.1f} GiB are available")


@dataclass
class RunOutcome:
    """What :func:`run_to_folder` and :func:`resume_run` return."""

    run_path: str
    summary: dict
    result: LoadResult | None = field(default=None, repr=False)  # None: the run was finished already
    preparation: PreparationReport | None = field(default=None, repr=False)
    was_finished: bool = False  # resume_run found the run finished and left it as it was
    trigger: TriggerReport | None = field(default=None, repr=False)  # None: not analysed


def _finish(writer: RunWriter, run_path: str) -> dict:
    writer.close(complete=True)
    with RunFile(run_path) as rf:
        summary = run_summary(rf, writer.wall_seconds())
    write_json_atomic(os.path.join(os.path.dirname(os.path.abspath(run_path)), SUMMARY_NAME), summary)
    return summary


def trigger_run(path: str, options: TriggerOptions | None = None, progress=None, comm=None,
                interrupt=None, group_work: str = "probes") -> TriggerReport | None:
    """The trigger analysis (:func:`granfail.trigger.analysis.analyze_run`) of
    the finished run at ``path`` (its folder or run.h5), written next to it
    once it has succeeded: the full report as trigger.json, then its summary
    keys merged into summary.json (each atomically).

    Only a finished analysis is a result; nothing else is written, and an
    earlier trigger.json and summary.json stay byte for byte as they were:

    * before any work, a path that is not a finished run (another HDF5
      file, a damaged run file) and a summary.json that is not a summary
      raise :class:`~granfail.io.recording.RunFileError` (one line, naming the
      file; :func:`check_trigger_target`);
    * an analysis that fails raises :class:`~granfail.trigger.faults.AnalysisFailed`,
      whose ``kind`` says why: ``input`` (data found damaged as they are
      read), ``solver`` (a SpectrumError or PinvError of a probe: the
      analysis cannot go on without that probe, so there is no report to
      give), ``group`` (another rank failed in a probe), ``output`` (the
      files could not be written), ``error`` (anything else);
    * an interrupted one raises
      :class:`~granfail.trigger.analysis.TriggerInterrupted` (below).

    The run itself stays usable: a later call redoes the analysis whole.

    ``comm`` as for analyze_run: on a communicator of several ranks the call
    is collective, its rank 0 alone reads and writes the files and returns
    the report, the other ranks make its probes (``group_work="probes"``,
    whole, each on one rank: the report of one rank) or join its solves
    (``"solves"``: one probe's factors spread over the ranks) and return
    None (:mod:`granfail.trigger.group`).
    ``interrupt``: a callable asked before each probe; when it returns true
    the analysis raises :class:`granfail.trigger.analysis.TriggerInterrupted`
    and writes nothing (the run's files are as they were)."""
    return collective(comm, lambda handle: _trigger_run(path, options, progress, handle, interrupt), group_work)


def check_trigger_target(path: str) -> tuple[str, str, dict]:
    """(run file, folder, the summary the analysis will update) of the finished
    run at ``path``; RunFileError (one line, naming the file) for anything
    else, before any work: a path that is not a run, a damaged run file, an
    unfinished run, a summary.json that is not a summary."""
    run_path = resolve_run_path(path)
    folder = os.path.dirname(os.path.abspath(run_path))
    summary_path = os.path.join(folder, SUMMARY_NAME)
    with RunFile(run_path) as rf:
        if not rf.finished:
            raise RunFileError(f"{path}: the run is not finished (granfail resume {path} continues it)")
        summary = read_summary(summary_path) if os.path.exists(summary_path) else run_summary(rf, 0.0)
    return run_path, folder, summary


def _trigger_run(path, options, progress, comm, interrupt=None) -> TriggerReport:
    run_path, folder, summary = check_trigger_target(path)
    options = TriggerOptions() if options is None else options
    try:
        rep = analyze_run(run_path, options, progress=progress, comm=comm, interrupt=interrupt)
    except Interrupted:
        raise
    except Exception as e:  # whatever stopped it, an unfinished analysis is no result
        raise AnalysisFailed.of(run_path, e) from e
    summary.update(rep.summary())
    try:
        # trigger.json first: the trigger keys of summary.json are what marks the analysis done
        write_json_atomic(os.path.join(folder, TRIGGER_NAME), rep.to_dict())
        write_json_atomic(os.path.join(folder, SUMMARY_NAME), summary)
    except JSONTargetError as e:
        raise AnalysisFailed.of(run_path, e) from e
    return rep


def _with_trigger(outcome: "RunOutcome", trigger: TriggerOptions | None, progress=None,
                  interrupt=None) -> "RunOutcome":
    if trigger is not None:
        outcome.trigger = trigger_run(outcome.run_path, trigger, progress=progress, interrupt=interrupt)
        outcome.summary = read_summary(os.path.join(os.path.dirname(os.path.abspath(outcome.run_path)),
                                                    SUMMARY_NAME))
    return outcome


def check_threads(threads) -> None:
    """Refuse, with one line, a thread count that is not a positive integer, or
    several threads in a kernel built without OpenMP."""
    check_int("threads", threads, minimum=1)
    if threads > 1 and not openmp_kernel():
        raise ParameterError(f"threads={threads}: the DEM kernel was built without OpenMP (one thread only)")


def run_to_folder(params: SceneParams, preparation: PreparationProtocol, loading: LoadingProtocol, out: str,
                  overwrite: bool = False, progress=None, prep_progress=None, interrupt=None,
                  trigger: TriggerOptions | None = TriggerOptions(), trigger_progress=None,
                  threads: int = 1) -> RunOutcome:
    """Prepare and load one packing into ``out/run.h5`` and ``out/summary.json``,
    then (unless ``trigger`` is None) analyse its trigger into
    ``out/trigger.json`` and the summary (:func:`trigger_run`).

    Refuses (before any work) a folder that holds a run unless ``overwrite``,
    and a folder another process is writing to. ``interrupt`` (a callable)
    is asked between chunks whether to stop: the loading then writes a
    checkpoint and :class:`~granfail.dem.protocols.LoadInterrupted` is raised;
    :func:`resume_run` continues it exactly. ``interrupt`` is asked before
    each probe of the trigger analysis too: an analysis that is interrupted
    or fails raises TriggerInterrupted or AnalysisFailed once the run is
    complete and written (run.h5 and summary.json are kept;
    :func:`trigger_run` redoes the analysis). ``threads``: threads of the DEM's
    stepping loop (:func:`check_threads`; the run is bitwise the same for any number).
    """
    check_type("params", params, SceneParams)
    check_type("preparation", preparation, PreparationProtocol)
    check_type("loading", loading, LoadingProtocol)
    check_threads(threads)
    t_wall = time.perf_counter()
    check_memory(params)
    os.makedirs(out, exist_ok=True)
    run_path = os.path.join(out, "run.h5")
    summary_path = os.path.join(out, SUMMARY_NAME)
    writer = RunWriter(run_path, params, overwrite=overwrite, wall_start=t_wall)
    complete = False
    try:
        if os.path.exists(summary_path):
            os.unlink(summary_path)  # it described the run just replaced
        state, report = prepare(params, preparation, progress=prep_progress, interrupt=interrupt, threads=threads)
        writer.set_attrs(preparation=report.to_dict(), loading=loading.to_dict())
        result = load(state, params, loading, recorder=writer, progress=progress, interrupt=interrupt,
                      threads=threads)
        complete = True
    finally:
        if not complete:
            writer.close(complete=False)
    summary = _finish(writer, run_path)
    return _with_trigger(RunOutcome(run_path=run_path, summary=summary, result=result, preparation=report),
                         trigger, trigger_progress, interrupt)


def resume_run(path: str, progress=None, interrupt=None, trigger: TriggerOptions | None = TriggerOptions(),
               trigger_progress=None, threads: int = 1) -> RunOutcome:
    """Continue an unfinished run (its folder or run file) from its last
    checkpoint, in place; the outcome is the uninterrupted run's, trigger
    analysis included (unless ``trigger`` is None). A finished run is left
    as it is (``result`` None); if it was never analysed, its trigger is. A
    summary.json that is not a summary, a damaged run file or checkpoint
    are refused (RunFileError) before any work; the analysis is
    interrupted or fails as in :func:`run_to_folder`; ``threads`` as there."""
    check_threads(threads)
    t_wall = time.perf_counter()
    run_path = resolve_run_path(path)
    seg = segments_dir(run_path)
    if not os.path.isdir(seg):
        if os.path.exists(run_path):
            summary_path = os.path.join(os.path.dirname(os.path.abspath(run_path)), SUMMARY_NAME)
            with RunFile(run_path) as rf:
                summary = run_summary(rf, 0.0)
            if os.path.exists(summary_path):  # keep the original's wall time and analysis
                old = read_summary(summary_path)
                summary["wall_time"] = old.get("wall_time", 0.0)
                summary.update({k: v for k, v in old.items() if k not in summary})
            done = RunOutcome(run_path=run_path, summary=summary, was_finished=True)
            if "trigger_mechanism" in summary or trigger is None:
                return done
            write_json_atomic(summary_path, summary)
            return _with_trigger(done, trigger, trigger_progress, interrupt)
        raise RunFileError(f"{path}: no run there to resume")
    with RunFile(run_path, prefer_segments=True) as rf:
        finished = rf.finished
        started = "t_start" in rf.meta and rf.n_segments > 0
    if finished:  # killed while the finished run was being assembled
        with RunLock(run_path):
            assemble_run(run_path)
        with RunFile(run_path) as rf:
            summary = run_summary(rf, float(rf.meta.get("wall_seconds", 0.0)) + time.perf_counter() - t_wall)
        write_json_atomic(os.path.join(os.path.dirname(os.path.abspath(run_path)), SUMMARY_NAME), summary)
        return _with_trigger(RunOutcome(run_path=run_path, summary=summary), trigger, trigger_progress, interrupt)
    if not started:
        raise RunFileError(f"{path}: the run was stopped before its first checkpoint (during the preparation); "
                           "there is nothing to resume: run it again with --overwrite")
    with RunFile(run_path, prefer_segments=True) as rf0:
        params = rf0.params
        rf0.latest_checkpoint()  # a damaged checkpoint is refused before anything is written
    writer = RunWriter(run_path, params, resume=True, wall_start=t_wall)
    complete = False
    try:
        with RunFile(run_path, prefer_segments=True) as rf:
            ck = rf.latest_checkpoint()
            proto = loading_protocol_from_dict(rf.meta.get("loading"))
        result = load(ck.state, params, proto, recorder=writer, progress=progress, interrupt=interrupt, resume=ck,
                      threads=threads)
        complete = True
    finally:
        if not complete:
            writer.close(complete=False)
    summary = _finish(writer, run_path)
    return _with_trigger(RunOutcome(run_path=run_path, summary=summary, result=result), trigger, trigger_progress,
                         interrupt)


class Scene:
    """One packing: its parameters, its state and the protocols applied to it.

    ``Scene(n=16, seed=0)`` or ``Scene(params=SceneParams(...))``; keyword
    arguments are the fields of :class:`~granfail.params.SceneParams`
    (contact-law fields such as ``mu`` are accepted at the top level).

    Every :meth:`load` starts from the packing as prepared (or as assigned
    to ``state``): a second call loads that same packing again, not the one
    the first call left failed, so each run file holds the loading of the
    packing its preparation report describes. The scene keeps a copy of the
    start state for this.
    """

    def __init__(self, params: SceneParams | None = None, **kw):
        if params is not None and kw:
            raise ParameterError("give either params or keyword parameters, not both")
        if params is not None:
            check_type("params", params, SceneParams)
        self.params = params if params is not None else scene_params_from_mapping(kw)
        self.state = None
        self.preparation: PreparationReport | None = None
        self.run_path: str | None = None
        self._start = None  # (the state a load began with, a copy of it before the load)

    def prepare(self, protocol: PreparationProtocol = PreparationProtocol(), progress=None) -> PreparationReport:
        """Run the preparation of Sec. II D from a fresh initial state."""
        check_memory(self.params)
        self.state, self.preparation = prepare(self.params, protocol, progress=progress)
        return self.preparation

    def load(self, protocol: LoadingProtocol = LoadingProtocol(), out: str | os.PathLike | None = None,
             progress=None, overwrite: bool = False) -> LoadResult:
        """Load until failure (Sec. II E). With ``out`` (a run-file path), the
        run is written there (see :mod:`granfail.io.recording`); an existing run
        at ``out`` is refused unless ``overwrite``. The result is returned
        either way. Each call starts from the same packing (see the class)."""
        check_type("protocol", protocol, LoadingProtocol)
        if self.state is None:
            self.prepare()
        if self._start is not None and self.state is self._start[0]:
            self.state = self._start[1].copy()  # the previous load advanced this state in place
        self._start = (self.state, self.state.copy())
        if out is None:
            return load(self.state, self.params, protocol, progress=progress)
        writer = RunWriter(os.fspath(out), self.params, overwrite=overwrite)
        ok = False
        try:
            writer.set_attrs(preparation=self.preparation.to_dict() if self.preparation else {},
                             loading=protocol.to_dict())
            result = load(self.state, self.params, protocol, recorder=writer, progress=progress)
            ok = True
            return result
        finally:
            writer.close(complete=ok)
            if ok:
                self.run_path = os.fspath(out)

    def trigger(self, options: TriggerOptions | None = None, progress=None) -> TriggerReport:
        """The trigger analysis (:func:`granfail.trigger.analysis.analyze_run`)
        of the run this scene wrote with ``load(out=...)``; nothing is written."""
        if self.run_path is None:
            raise ValueError("Scene.trigger needs a run file: load(out=PATH) first (the analysis replays "
                             "the failure window from the run's snapshots)")
        return analyze_run(self.run_path, options or TriggerOptions(), progress=progress)


__all__ += ["LoadInterrupted"]
