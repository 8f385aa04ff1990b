"""The single-run Python API: a scene with prepare and load steps, and the
kill-safe runs into a folder that ``granfail run`` and ``granfail resume`` use."""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field

from .params import ParameterError, SceneParams, estimated_memory, from_mapping
from .protocols import (LoadingProtocol, LoadInterrupted, LoadResult, PreparationProtocol, PreparationReport, load,
                        prepare)
from .recording import RunFileError, RunLock, RunWriter, assemble, segments_dir, write_json_atomic
from .runfile import RunFile, resolve_run_path, run_summary
from .config import loading_protocol_from_dict
from .trigger.analysis import TriggerOptions, TriggerReport, analyse_run
from .trigger.group import collective

__all__ = ["Scene", "RunOutcome", "run_to_folder", "resume_run", "trigger_run", "check_memory", "SUMMARY_NAME",
           "TRIGGER_NAME", "TriggerOptions", "TriggerReport"]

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


def _finish(writer: RunWriter, run_path: str, t_wall: float) -> dict:
    writer.close(complete=True)
    with RunFile(run_path) as rf:
        summary = run_summary(rf, time.perf_counter() - t_wall)
    write_json_atomic(os.path.join(os.path.dirname(os.path.abspath(run_path)), SUMMARY_NAME), summary)
    return summary


def trigger_run(path: str, options: TriggerOptions | None = None, progress=None, comm=None,
                interrupt=None, group_work: str = "probes") -> TriggerReport | None:
    """The trigger analysis (:func:`granfail.trigger.analysis.analyse_run`) of
    the finished run at ``path`` (its folder or run.h5), written next to it:
    the full report as trigger.json, its summary keys merged into
    summary.json (both atomically). A solve that fails (a RuntimeError of
    the spectrum or pseudoinverse) is recorded as ``trigger_mechanism =
    "unclassified"`` with the error as the reason, not raised: the run stays
    usable and the others of an ensemble go on.

    ``comm`` as for analyse_run: on a communicator of several ranks the call
    is collective, its rank 0 alone reads and writes the files and returns
    the report, the other ranks make its probes (``group_work="probes"``,
    whole, each on one rank: the report of one rank) or join its solves
    (``"solves"``: one probe's factors spread over the ranks) and return
    None (:mod:`granfail.trigger.group`).
    ``interrupt``: a callable asked before each probe; when it returns true
    the analysis raises :class:`granfail.trigger.analysis.TriggerInterrupted`
    and writes nothing (the run's files are as they were)."""
    return collective(comm, lambda handle: _trigger_run(path, options, progress, handle, interrupt), group_work)


def _trigger_run(path, options, progress, comm, interrupt=None) -> TriggerReport:
    run_path = resolve_run_path(path)
    folder = os.path.dirname(os.path.abspath(run_path))
    options = TriggerOptions() if options is None else options
    try:
        rep = analyse_run(run_path, options, progress=progress, comm=comm, interrupt=interrupt)
    except RuntimeError as e:
        rep = TriggerReport(status="error", reason=f"the trigger analysis failed: {e}")
    write_json_atomic(os.path.join(folder, TRIGGER_NAME), rep.to_dict())
    summary_path = os.path.join(folder, SUMMARY_NAME)
    if os.path.exists(summary_path):
        with open(summary_path) as fh:
            summary = json.load(fh)
    else:
        with RunFile(run_path) as rf:
            summary = run_summary(rf, 0.0)
    summary.update(rep.summary())
    write_json_atomic(summary_path, summary)
    return rep


def _with_trigger(outcome: "RunOutcome", trigger: TriggerOptions | None, progress=None) -> "RunOutcome":
    if trigger is not None:
        outcome.trigger = trigger_run(outcome.run_path, trigger, progress=progress)
        with open(os.path.join(os.path.dirname(os.path.abspath(outcome.run_path)), SUMMARY_NAME)) as fh:
            outcome.summary = json.load(fh)
    return outcome


def run_to_folder(params: SceneParams, preparation: PreparationProtocol, loading: LoadingProtocol, out: str,
                  overwrite: bool = False, progress=None, prep_progress=None, interrupt=None,
                  trigger: TriggerOptions | None = TriggerOptions(), trigger_progress=None) -> RunOutcome:
    """Prepare and load one packing into ``out/run.h5`` and ``out/summary.json``,
    then (unless ``trigger`` is None) analyse its trigger into
    ``out/trigger.json`` and the summary (:func:`trigger_run`).

    Refuses (before any work) a folder that holds a run unless ``overwrite``,
    and a folder another process is writing to. ``interrupt`` (a callable)
    is asked between chunks whether to stop: the loading then writes a
    checkpoint and :class:`~granfail.protocols.LoadInterrupted` is raised;
    :func:`resume_run` continues it exactly.
    """
    t_wall = time.perf_counter()
    check_memory(params)
    os.makedirs(out, exist_ok=True)
    run_path = os.path.join(out, "run.h5")
    summary_path = os.path.join(out, SUMMARY_NAME)
    writer = RunWriter(run_path, params, overwrite=overwrite)
    complete = False
    try:
        if os.path.exists(summary_path):
            os.unlink(summary_path)  # it described the run just replaced
        state, report = prepare(params, preparation, progress=prep_progress, interrupt=interrupt)
        writer.set_attrs(preparation=report.to_dict(), loading=loading.to_dict())
        result = load(state, params, loading, recorder=writer, progress=progress, interrupt=interrupt)
        complete = True
    finally:
        if not complete:
            writer.close(complete=False)
    summary = _finish(writer, run_path, t_wall)
    return _with_trigger(RunOutcome(run_path=run_path, summary=summary, result=result, preparation=report),
                         trigger, trigger_progress)


def resume_run(path: str, progress=None, interrupt=None, trigger: TriggerOptions | None = TriggerOptions(),
               trigger_progress=None) -> RunOutcome:
    """Continue an unfinished run (its folder or run file) from its last
    checkpoint, in place; the outcome is the uninterrupted run's, trigger
    analysis included (unless ``trigger`` is None). A finished run is left
    as it is (``result`` None); if it was never analysed, its trigger is."""
    t_wall = time.perf_counter()
    run_path = resolve_run_path(path)
    seg = segments_dir(run_path)
    if not os.path.isdir(seg):
        if os.path.exists(run_path):
            summary_path = os.path.join(os.path.dirname(os.path.abspath(run_path)), SUMMARY_NAME)
            with RunFile(run_path) as rf:
                summary = run_summary(rf, 0.0)
            if os.path.exists(summary_path):  # keep the original's wall time and analysis
                with open(summary_path) as fh:
                    old = json.load(fh)
                summary["wall_time"] = old.get("wall_time", 0.0)
                summary.update({k: v for k, v in old.items() if k not in summary})
            done = RunOutcome(run_path=run_path, summary=summary, was_finished=True)
            if "trigger_mechanism" in summary or trigger is None:
                return done
            write_json_atomic(summary_path, summary)
            return _with_trigger(done, trigger, trigger_progress)
        raise RunFileError(f"{path}: no run there to resume")
    with RunFile(run_path, prefer_segments=True) as rf:
        finished = rf.finished
        started = "t_start" in rf.meta and rf.n_segments > 0
    if finished:  # killed while the finished run was being assembled
        with RunLock(run_path):
            assemble(run_path)
        with RunFile(run_path) as rf:
            summary = run_summary(rf, time.perf_counter() - t_wall)
        write_json_atomic(os.path.join(os.path.dirname(os.path.abspath(run_path)), SUMMARY_NAME), summary)
        return _with_trigger(RunOutcome(run_path=run_path, summary=summary), trigger, trigger_progress)
    if not started:
        raise RunFileError(f"{path}: the run was stopped before its first checkpoint (during the preparation); "
                           "there is nothing to resume: run it again with --overwrite")
    with RunFile(run_path, prefer_segments=True) as rf0:
        params = rf0.params
    writer = RunWriter(run_path, params, resume=True)
    complete = False
    try:
        with RunFile(run_path, prefer_segments=True) as rf:
            ck = rf.latest_checkpoint()
            proto = loading_protocol_from_dict(rf.meta.get("loading"))
        result = load(ck.state, params, proto, recorder=writer, progress=progress, interrupt=interrupt, resume=ck)
        complete = True
    finally:
        if not complete:
            writer.close(complete=False)
    summary = _finish(writer, run_path, t_wall)
    return _with_trigger(RunOutcome(run_path=run_path, summary=summary, result=result), trigger, trigger_progress)


class Scene:
    """One packing: its parameters, its state and the protocols applied to it.

    ``Scene(n=16, seed=0)`` or ``Scene(params=SceneParams(...))``; keyword
    arguments are the fields of :class:`~granfail.params.SceneParams`
    (contact-law fields such as ``mu`` are accepted at the top level).
    """

    def __init__(self, params: SceneParams | None = None, **kw):
        if params is not None and kw:
            raise ParameterError("give either params or keyword parameters, not both")
        self.params = params if params is not None else from_mapping(kw)
        self.state = None
        self.preparation: PreparationReport | None = None
        self.run_path: str | None = None

    def prepare(self, protocol: PreparationProtocol = PreparationProtocol(), progress=None) -> PreparationReport:
        """Run the preparation of Sec. II D from a fresh initial state."""
        check_memory(self.params)
        self.state, self.preparation = prepare(self.params, protocol, progress=progress)
        return self.preparation

    def load(self, protocol: LoadingProtocol = LoadingProtocol(), out: str | os.PathLike | None = None,
             progress=None, overwrite: bool = False) -> LoadResult:
        """Load until failure (Sec. II E). With ``out`` (a run-file path), the
        run is written there (see :mod:`granfail.recording`); an existing run
        at ``out`` is refused unless ``overwrite``. The result is returned
        either way."""
        if self.state is None:
            self.prepare()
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
        """The trigger analysis (:func:`granfail.trigger.analysis.analyse_run`)
        of the run this scene wrote with ``load(out=...)``; nothing is written."""
        if self.run_path is None:
            raise ValueError("Scene.trigger needs a run file: load(out=PATH) first (the analysis replays "
                             "the failure window from the run's snapshots)")
        return analyse_run(self.run_path, options or TriggerOptions(), progress=progress)


__all__ += ["LoadInterrupted"]
