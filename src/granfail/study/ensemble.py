"""``granfail ensemble``: one run per seed, serially or on every rank of ``mpirun``.

    granfail ensemble --n N --seeds A-B[,C-D,...] --out DIR [--config FILE] [--set SECTION.KEY=VALUE]
                      [--ranks-per-run R] [--group-work probes|solves] [--overwrite] [--quiet]
                      [--json PATH|-]
    mpirun -n P granfail ensemble ...

Each seed S runs (prepare, load until failure, then the trigger analysis when
the installed granfail provides it) in its own folder ``DIR/seed-SSSSSS/``
(six digits), which holds run.h5 and summary.json as ``granfail run`` writes them. ``DIR/ensemble.json``
records the ensemble's configuration and, once it ends, which seeds are done,
which failed and which are missing.

Seeds are handed out dynamically and without a master: every process walks
the seed list in order and takes the next seed that no one has claimed and
that is not finished. A claim is an exclusive, non-blocking ``flock`` on
``DIR/seed-SSSSSS/claim.lock`` held while the seed is worked on, so under
``mpirun -n P`` all P ranks run seeds (a long seed does not hold up the
others), and two ensemble jobs on the same DIR never work on the same seed.
The kernel drops a dead process's lock, so nothing needs cleaning after a
kill.

Rerunning the same command is safe: a seed whose summary.json is written is
skipped; an unfinished one continues from its last checkpoint
(granfail.api.resume_run), so the result equals the uninterrupted one. A seed
that raises (a damaged run file, a trigger analysis that fails: that writes
no result) leaves ``error.json`` (its ``kind``, ``message``, ``stage`` and
traceback) in its folder, is counted as failed, never as done, and the
other seeds go on; a rerun tries it again. The exit status
is 0 when every seed is done, 1 when any failed or is missing, 128 + signal
after SIGTERM/Ctrl-C (each running seed writes its checkpoint first).

With ``--ranks-per-run R`` (P a multiple of R) the ranks form groups of R
consecutive ranks, and each group works on one seed at a time
(:mod:`granfail.parallel`): its first rank claims the seed, runs the DEM and
writes every file, while the others sleep; in the trigger analysis the
group shares out the probes (:mod:`granfail.trigger.group`), with
``--group-work probes`` (the default) whole: each rank probes its share of
each batch of states alone, so the results are bitwise those of one rank;
with ``--group-work solves`` each probe's stiffness matrices and
SLEPc/MUMPS solves are distributed over the group (one probe's factors
spread over the ranks' memory). With R = 1 (the default) every rank is a
group of its own and solves alone, as a serial run does. Progress lines
come from rank 0 alone.

A rerun into DIR with another configuration (``--n``, ``--config`` values,
``--set``) is refused unless ``--overwrite``, which removes the earlier
ensemble's seed folders first; with the same configuration ``--overwrite``
changes nothing, so one command line stays rerun-safe. The seed range may
differ between reruns (an ensemble can be extended).
"""
from __future__ import annotations

import dataclasses
import datetime
import json
import os
import shutil
import socket
import sys
import time
import traceback
from dataclasses import dataclass, field

__all__ = ["parse_seeds", "format_seeds", "EnsembleError", "EnsembleConfig", "SeedResult", "EnsembleReport",
           "make_config", "seed_folder", "seed_state", "read_json", "run_ensemble", "check_ranks_per_run", "ENSEMBLE_FILE", "ERROR_FILE"]

ENSEMBLE_FILE = "ensemble.json"
ERROR_FILE = "error.json"
FORMAT = "granfail-ensemble"
FORMAT_VERSION = 1
#: the most seeds one ensemble takes: a seed list is counted against it before it is expanded
MAX_SEEDS = 1_000_000
_MPI_VARS = ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK", "MPI_LOCALNRANKS")


class EnsembleError(ValueError):
    """A problem with the ensemble's arguments or its folder, reported as one line."""


# --------------------------------------------------------------------------- arguments

def parse_seeds(text: str) -> list[int]:
    """``0-25`` -> [0, ..., 25]; ``3`` -> [3]; comma lists of either (``0-9,20-29``): at most
    :data:`MAX_SEEDS` seeds, each at most the largest seed a run file stores, each once."""
    from ..params import MAX_SEED
    seeds: list[int] = []
    items = [x.strip() for x in text.split(",")]
    if not text.strip() or any(not x for x in items):
        raise EnsembleError(f"--seeds {text!r}: expected A-B or comma-separated seeds and ranges, e.g. 0-25")
    for item in items:
        a, sep, b = item.partition("-")
        try:
            lo, hi = int(a), int(b) if sep else int(a)
        except ValueError:
            raise EnsembleError(f"--seeds {text!r}: {item!r} is not a seed or a range A-B of seeds") from None
        if hi < lo:
            raise EnsembleError(f"--seeds {text!r}: the range {item} is empty ({lo} > {hi})")
        if hi > MAX_SEED:
            raise EnsembleError(f"--seeds {text!r}: seed {hi} is above the largest seed {MAX_SEED}")
        if len(seeds) + hi - lo + 1 > MAX_SEEDS:
            raise EnsembleError(f"--seeds {text!r}: {len(seeds) + hi - lo + 1} seeds, more than the {MAX_SEEDS} "
                                "an ensemble takes")
        seeds.extend(range(lo, hi + 1))
    ordered = sorted(seeds)
    dup = next((b for a, b in zip(ordered, ordered[1:]) if a == b), None)
    if dup is not None:
        raise EnsembleError(f"--seeds {text!r}: seed {dup} is given twice")
    return seeds


@dataclass
class EnsembleConfig:
    """What the user asked for. ``given`` (the keys set by --n, the file and
    --set) is the ensemble's identity: a rerun must give the same."""

    n: int
    config_file: str | None = None
    config_text: str | None = None  # the file's contents, as read
    set: list = field(default_factory=list)
    given: dict = field(default_factory=dict)

    def build(self, seed: int):
        """(SceneParams, PreparationProtocol, LoadingProtocol) of one seed."""
        from ..io import config as C
        cfg = C.config_from_mapping(_nest(self.given), "the ensemble configuration")
        cfg.scene["seed"] = seed
        return C.build(cfg)


def _nest(given: dict) -> dict:
    """{"scene": .., "loading.failure": ..} -> the nested form of a file."""
    out = {k: dict(v) for k, v in given.items() if k != "loading.failure" and v}
    if given.get("loading.failure"):
        out.setdefault("loading", {})["failure"] = dict(given["loading.failure"])
    return out


def make_config(n: int, config_file: str | None = None, sets=()) -> EnsembleConfig:
    """The ensemble configuration, checked (every seed's parameters are built
    once) before any work; conflicts are refused."""
    from ..io import config as C
    from ..params import ParameterError, is_integer
    if not is_integer(n) or n < 1:
        raise EnsembleError(f"--n {n}: expected a positive number of grains")
    n = int(n)  # a numpy integer too: the configuration is written as JSON
    cfg = C.read_config_file(config_file) if config_file else C.Config()
    text = None
    if config_file:
        with open(config_file, "rb") as fh:
            text = fh.read().decode(errors="replace")
    C.apply_overrides(cfg, sets)
    if cfg.scene.get("seed") is not None:
        raise EnsembleError("scene.seed is set in the configuration; the ensemble sets each seed (--seeds)")
    if cfg.scene.get("n") not in (None, n):
        raise EnsembleError(f"--n {n} contradicts scene.n = {cfg.scene['n']} in the configuration; give it once")
    cfg.scene["n"] = n
    given = json.loads(json.dumps({s: dict(cfg.section(s)) for s in C.SECTIONS}, sort_keys=True))
    ec = EnsembleConfig(n=n, config_file=config_file, config_text=text, set=list(sets), given=given)
    try:
        ec.build(0)
    except ParameterError as e:
        raise EnsembleError(str(e)) from None
    return ec


# --------------------------------------------------------------------------- one seed

def seed_folder(out: str, seed: int) -> str:
    return os.path.join(out, f"seed-{seed:06d}")


def read_json(path: str):
    """The JSON document at ``path``, or None if it is absent or unreadable (a seed's files are
    judged by what is on disk; an unreadable one counts as not written)."""
    try:
        with open(path) as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return None


def seed_state(folder: str) -> str:
    """``failed`` (error.json), ``done`` (summary with the trigger analysis, or no failure to analyse),
    ``partial``
    (begun: the DEM unfinished, or finished and its trigger analysis not yet
    done or interrupted), or ``absent``."""
    from ..api import SUMMARY_NAME
    if os.path.exists(os.path.join(folder, ERROR_FILE)):
        return "failed"
    s = read_json(os.path.join(folder, SUMMARY_NAME))
    if isinstance(s, dict):
        if "trigger_mechanism" in s or s.get("failure_detected") is False:
            return "done"
        # a finished run whose analysis has not run or was interrupted: the analysis is still to do
        return "partial"
    if os.path.exists(os.path.join(folder, "run.h5")) or os.path.isdir(os.path.join(folder, "run.h5.segments")):
        return "partial"
    return "absent"


@dataclass
class SeedResult:
    """What one process did with one seed in this invocation."""

    seed: int
    status: str  # done, skipped (finished before), failed, busy (claimed by another process), interrupted
    rank: int = 0
    wall_time: float = 0.0
    message: str = ""


def _dem(cfg: EnsembleConfig, seed: int, folder: str, interrupt) -> dict:
    """Run, resume or just read the seed's DEM run; its summary."""
    from ..api import SUMMARY_NAME, resume_run, run_to_folder
    from ..io.runformat import segments_dir
    from ..io.runfile import RunFile
    from ..io.jsonio import write_json_atomic
    run_path = os.path.join(folder, "run.h5")
    summary_path = os.path.join(folder, SUMMARY_NAME)
    summary = read_json(summary_path)
    if isinstance(summary, dict):
        return summary
    resumable = os.path.exists(run_path)
    if os.path.isdir(segments_dir(run_path)):
        with RunFile(run_path, prefer_segments=True) as rf:
            resumable = rf.finished or ("t_start" in rf.meta and rf.n_segments > 0)
    # the trigger analysis is a step of its own (_trigger): a run whose analysis fails keeps its DEM results
    if resumable:
        outcome = resume_run(folder, interrupt=interrupt, trigger=None)
    else:  # nothing there, or stopped during the preparation (which has no checkpoint)
        params, prep, loading = cfg.build(seed)
        outcome = run_to_folder(params, prep, loading, folder, overwrite=True, interrupt=interrupt, trigger=None)
    if not os.path.exists(summary_path):  # resume_run leaves a finished run's files as they are
        write_json_atomic(summary_path, outcome.summary)
    return outcome.summary


def _trigger(folder: str, summary: dict, probes=None, options=None, interrupt=None) -> dict:
    """Add the trigger analysis to the run's summary (:func:`granfail.api.trigger_run`
    rewrites summary.json), unless it is there already. It runs on this process, with the same solvers as a serial run, so that the
    ranks of an MPI ensemble agree with a serial one; with ``probes`` (a
    :class:`granfail.trigger.group.ProbeGroup`) the probes, or their
    PETSc/SLEPc solves, are shared with the other ranks of this process's group.
    ``options``: the analysis' TriggerOptions (None: the defaults).
    ``interrupt``: asked between the analysis' probes (a SIGTERM stops the
    analysis within one probe; it is redone whole on a rerun)."""
    from ..api import SUMMARY_NAME, trigger_run
    if "trigger_mechanism" in summary:
        return summary
    trigger_run(folder, options=options, comm=probes, interrupt=interrupt)
    return read_json(os.path.join(folder, SUMMARY_NAME)) or summary


def _record_error(folder: str, seed: int, rank: int, exc: BaseException, stage: str = "") -> str:
    """Write the seed's error.json: ``kind`` (granfail.trigger.faults.KINDS, from the exception's type),
    ``message`` (its one line), ``stage`` (``dem`` or ``trigger``), ``detail`` (a finer kind or
    null), ``error`` (type and message), the traceback and where it ran."""
    from ..trigger.faults import fault_detail, fault_kind, one_line
    from ..io.jsonio import write_json_atomic
    message = one_line(exc)
    line = f"{type(exc).__name__}: {message}"
    write_json_atomic(os.path.join(folder, ERROR_FILE), {
        "seed": seed, "kind": fault_kind(exc), "message": message, "stage": stage, "detail": fault_detail(exc),
        "error": line, "traceback": traceback.format_exc(), "rank": rank, "host": socket.gethostname(),
        "time": now()})
    return line


def process_seed(cfg: EnsembleConfig, out: str, seed: int, rank: int = 0, interrupt=None,
                 probes=None, trigger_options=None) -> SeedResult:
    """Claim one seed and bring it to done (or record why not); ``probes``
    and ``trigger_options`` as for :func:`_trigger`."""
    from ..dem.protocols import Interrupted
    from ..io.recording import RunLock, RunLockedError
    folder = seed_folder(out, seed)
    os.makedirs(folder, exist_ok=True)
    try:
        claim = RunLock(os.path.join(folder, "claim")).acquire()
    except RunLockedError:
        return SeedResult(seed, "busy", rank)
    t0 = time.perf_counter()
    try:
        if seed_state(folder) == "done":
            return SeedResult(seed, "skipped", rank)
        err = os.path.join(folder, ERROR_FILE)
        if os.path.exists(err):
            os.unlink(err)  # tried again now
        stage = "dem"
        try:
            summary = _dem(cfg, seed, folder, interrupt)
            stage = "trigger"
            summary = _trigger(folder, summary, probes, trigger_options, interrupt)
        except Interrupted as e:
            return SeedResult(seed, "interrupted", rank, time.perf_counter() - t0, str(e))
        except Exception as e:  # one seed's failure (a damaged run file too) must not stop the others
            return SeedResult(seed, "failed", rank, time.perf_counter() - t0,
                              _record_error(folder, seed, rank, e, stage))
        return SeedResult(seed, "done", rank, time.perf_counter() - t0, _describe(summary))
    finally:
        claim.release()


def _describe(s: dict) -> str:
    if not s.get("failure_detected"):
        return f"no failure detected ({s.get('stopped_because', '')})"
    t, R = s.get("failure_time"), s.get("R_failure")
    text = "failure" + (f" at loading time {t:.2f}" if isinstance(t, (int, float)) else "")
    text += f", R = {R:.3f}" if isinstance(R, (int, float)) else ""
    if s.get("trigger_mechanism"):
        text += f", trigger: {s['trigger_mechanism']}"
    return text


# --------------------------------------------------------------------------- the ensemble

@dataclass
class EnsembleReport:
    """The state of an ensemble folder after an invocation (ensemble.json)."""

    out: str
    config: EnsembleConfig
    seeds: list  # requested by this invocation
    layout: str = "seed-SSSSSS/ (six digits): run.h5 and summary.json; error.json if the seed raised"
    done: list = field(default_factory=list)
    failed: list = field(default_factory=list)  # {"seed", "error"}
    missing: list = field(default_factory=list)  # neither done nor failed (busy elsewhere, stopped, not reached)
    ran: list = field(default_factory=list)  # SeedResult of this invocation
    ranks: int = 1
    ranks_per_run: int = 1  # ranks working on one seed together (the DEM on the first of them)
    group_work: str = "probes"  # what a group of ranks shares out in the trigger analysis
    started: str = ""
    finished: str | None = None
    interrupted_by: int | None = None  # signal number
    format: str = FORMAT
    format_version: int = FORMAT_VERSION

    @property
    def exit_status(self) -> int:
        return exit_status(self.interrupted_by, complete=not (self.failed or self.missing))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["exit_status"] = self.exit_status
        return d


def exit_status(interrupted_by: int | None, complete: bool) -> int:
    """The process status of an ensemble or a study: 128 + the signal that stopped it (the shell's
    convention, so a batch system sees the wall-time kill), else 0 when every seed is done, else 1."""
    if interrupted_by is not None:
        return 128 + int(interrupted_by)
    return 0 if complete else 1


def now() -> str:
    """Local time to the second, ISO 8601, for the reports' started / finished fields."""
    return datetime.datetime.now().isoformat(timespec="seconds")


def tally(rep: EnsembleReport) -> None:
    """Fill ``rep``'s done / failed / missing from what is on disk now."""
    rep.done, rep.failed, rep.missing = [], [], []
    for seed in rep.seeds:
        folder = seed_folder(rep.out, seed)
        state = seed_state(folder)
        if state == "done":
            rep.done.append(seed)
        elif state == "failed":
            e = read_json(os.path.join(folder, ERROR_FILE)) or {}
            rep.failed.append({"seed": seed, "error": str(e.get("error", "see error.json"))})
        else:
            rep.missing.append(seed)


def _prepare_folder(cfg: EnsembleConfig, out: str, overwrite: bool) -> None:
    """Refuse a single run's folder or a folder inside one, and a folder of
    another configuration (or remove its seeds with ``overwrite``); write
    the configuration."""
    from ..io.jsonio import JSONTargetError, write_json_atomic
    from ..io.layout import single_run_folder
    from ..io.recording import RunLock, RunLockedError
    run = single_run_folder(out)
    if run is not None:  # its seed folders would be tabulated with the run itself
        raise EnsembleError(f"--out {out}: {run[0]} is the folder of a single run (it holds {run[1]}); "
                            "give the ensemble a folder of its own")
    try:  # a folder that cannot be written is refused when ensemble.json is written, below
        os.makedirs(out, exist_ok=True)
    except OSError as e:
        raise EnsembleError(f"--out {out}: cannot create the folder ({e.strerror})") from None
    path = os.path.join(out, ENSEMBLE_FILE)
    old = read_json(path) if os.path.exists(path) else None
    if os.path.exists(path) and not isinstance(old, dict):
        raise EnsembleError(f"{path}: unreadable; remove it or choose another --out")
    if old is not None and (old.get("config") or {}).get("given") != cfg.given:
        if not overwrite:
            raise EnsembleError(f"--out {out}: holds an ensemble of another configuration "
                                f"(n = {old.get('config', {}).get('n')}, see {ENSEMBLE_FILE}); "
                                "use --overwrite to replace it or choose another --out")
        for name in sorted(os.listdir(out)):
            folder = os.path.join(out, name)
            if not (name.startswith("seed-") and os.path.isdir(folder)):
                continue
            try:
                with RunLock(os.path.join(folder, "claim")):
                    shutil.rmtree(folder)
            except RunLockedError:
                raise EnsembleError(f"--out {out}: another process is working on {name}; "
                                    "cannot --overwrite while it runs") from None
    try:
        write_json_atomic(path, {"format": FORMAT, "format_version": FORMAT_VERSION,
                                 "config": dataclasses.asdict(cfg), "started": now()})
    except JSONTargetError as e:
        raise EnsembleError(f"--out {out}: {e}") from None


def world_comm():
    """COMM_WORLD when this process is one of several MPI ranks, else None
    (mpi4py is imported only under an MPI launcher)."""
    if not any(v in os.environ for v in _MPI_VARS):
        return None
    from mpi4py import MPI
    return MPI.COMM_WORLD if MPI.COMM_WORLD.Get_size() > 1 else None


class _Progress:
    """Rank 0's account: a line per seed it finishes, with the ensemble's
    count (from the folders) and the estimated time left."""

    def __init__(self, rep: EnsembleReport, quiet: bool):
        self.rep, self.quiet = rep, quiet
        self.t0 = time.perf_counter()
        self.start = self._finished()

    def _finished(self) -> int:
        return sum(1 for s in self.rep.seeds if seed_state(seed_folder(self.rep.out, s)) in ("done",
                                                                                             "failed"))

    def __call__(self, r: SeedResult) -> None:
        if self.quiet or r.status in ("skipped", "busy"):
            return
        finished = self._finished()
        total = len(self.rep.seeds)
        rate = (finished - self.start) / max(time.perf_counter() - self.t0, 1e-9)
        left = f", about {_duration((total - finished) / rate)} left" if rate > 0 and finished < total else ""
        print(f"granfail ensemble: seed {r.seed} {r.status} ({r.message}; {r.wall_time:.1f} s); "
              f"{finished}/{total} seeds finished{left}", file=sys.stderr, flush=True)


def _duration(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else (f"{s / 60:.0f} min" if s < 7200 else f"{s / 3600:.1f} h")


def _one_per_seed(results: list) -> list:
    """One result per seed, by seed: the process that worked on it rather than
    one that came later and found it finished (or found it claimed)."""
    rank_of = {"busy": 0, "skipped": 1}
    best: dict[int, SeedResult] = {}
    for r in results:
        if r.seed not in best or rank_of.get(r.status, 2) > rank_of.get(best[r.seed].status, 2):
            best[r.seed] = r
    return [best[s] for s in sorted(best) if best[s].status != "busy"]


def check_ranks_per_run(ranks_per_run, size: int) -> int:
    """``ranks_per_run`` checked against the number of ranks (EnsembleError, one line)."""
    r = ranks_per_run
    if isinstance(r, bool) or not isinstance(r, int) or r < 1:
        raise EnsembleError(f"--ranks-per-run {r!r}: expected a positive number of ranks per seed")
    if size % r:
        raise EnsembleError(f"--ranks-per-run {r}: the {size} rank{'s' if size > 1 else ''} of this job "
                            f"cannot be split into groups of {r} (the number of ranks must be a multiple of it)")
    return r


def run_ensemble(cfg: EnsembleConfig, seeds, out: str, overwrite: bool = False, comm=None, interrupt=None,
                 quiet: bool = True, ranks_per_run: int = 1, trigger_options=None,
                 group_work: str = "probes") -> EnsembleReport:
    """Bring every seed of ``seeds`` to done in ``out`` (see the module doc).
    ``comm``: an mpi4py communicator whose ranks share the work (None: this
    process alone). ``ranks_per_run``: the size of the groups of consecutive
    ranks that work on one seed together; ``group_work``: what they share
    out in the trigger analysis, whole probes or each probe's solves
    (:mod:`granfail.trigger.group`). ``trigger_options``: the
    TriggerOptions of every seed's analysis (None: the defaults). Every rank
    returns the same report."""
    import contextlib
    from .. import parallel as groups
    from ..trigger.group import ProbeGroup, check_group_work, serve
    rank, size = (comm.Get_rank(), comm.Get_size()) if comm is not None else (0, 1)
    check_ranks_per_run(ranks_per_run, size)
    check_group_work(group_work)
    rep = EnsembleReport(out=out, config=cfg, seeds=list(seeds), ranks=size, ranks_per_run=ranks_per_run,
                         group_work=group_work,
                         started=now())
    error = None
    if rank == 0:
        try:
            _prepare_folder(cfg, out, overwrite)
        except EnsembleError as e:
            error = str(e)
    if comm is not None:
        groups.polite_barrier(comm)  # the others sleep while rank 0 prepares the folder
        error = comm.bcast(error, root=0)
    if error is not None:
        raise EnsembleError(error)
    group = groups.split(comm, ranks_per_run) if comm is not None else None
    if group is not None:
        groups.start_petsc(group)
    progress = _Progress(rep, quiet) if rank == 0 else None
    mine: list[SeedResult] = []
    if ranks_per_run > 1 and group.Get_rank() != 0:
        # a helper: no DEM and no file, only the PETSc/SLEPc solves of the leader's
        # analyses, seed after seed, until the leader closes its ProbeGroup
        serve(group)
    else:
        # with one rank per run each rank solves alone, as a serial run
        with (ProbeGroup(group, group_work) if ranks_per_run > 1 else contextlib.nullcontext()) as probes:
            for seed in rep.seeds:
                if interrupt is not None and interrupt():
                    break
                r = process_seed(cfg, out, seed, rank, interrupt, probes, trigger_options)
                mine.append(r)
                if progress is not None:
                    progress(r)
                if r.status == "interrupted":
                    break
    signal_seen = getattr(interrupt, "signal", None) if interrupt is not None and interrupt() else None
    if comm is not None:  # every rank has finished its seeds once this returns
        groups.polite_barrier(comm)  # the first to finish sleep until the last is done
        gathered = comm.gather((mine, signal_seen), root=0)
        if rank == 0:
            mine = [r for rs, _ in gathered for r in rs]
            signal_seen = next((s for _, s in gathered if s is not None), None)
    if rank == 0:
        rep.ran = _one_per_seed(mine)
        rep.interrupted_by = int(signal_seen) if signal_seen is not None else None
        tally(rep)
        rep.finished = now()
        from ..io.jsonio import write_json_atomic
        write_json_atomic(os.path.join(out, ENSEMBLE_FILE), rep.to_dict())
    if comm is not None:
        groups.polite_barrier(comm)
        rep = comm.bcast(rep, root=0)
    return rep


def format_seeds(seeds: list) -> str:
    """Sorted seeds as ranges, the inverse of :func:`parse_seeds` (``[1, 2, 3, 7]`` -> ``"1-3,7"``)."""
    out, k = [], 0
    while k < len(seeds):
        j = k
        while j + 1 < len(seeds) and seeds[j + 1] == seeds[j] + 1:
            j += 1
        out.append(str(seeds[k]) if j == k else f"{seeds[k]}-{seeds[j]}")
        k = j + 1
    return ",".join(out)
