"""``granfail study``: one ensemble per N, all described by one TOML study file.

    granfail study STUDY.toml [--out DIR] [--only-n N,...] [--dry-run] [--quiet] [--json PATH|-]
    mpirun -n P granfail study STUDY.toml ...

The study file lists the ensembles (``[[ensemble]]``: ``n``, ``seeds``, and
optionally ``ranks_per_run``, ``group_work`` and configuration overrides), the granfail
configuration they share (``[scene]``, ``[preparation]``, ``[loading]``,
``[loading.failure]``, exactly as ``--config`` files), PETSc solver options
(``[solver]``) and the output folder (``out``). The whole file is checked
before any work: an unknown key, a wrong type, an empty seed range, N < 2, a
repeated N, a seed in the configuration or a bad ``ranks_per_run`` or ``group_work`` is a
one-line error naming the key, and nothing is written; so is an output folder inside a
single run's folder. A ``[solver]`` option that no solver used (misspelt, or not applicable)
is an error once the work is done, as the same option on the command line is, also when
nothing was left to solve.

Each N then runs as ``granfail ensemble`` would (:func:`granfail.study.ensemble.run_ensemble`)
into ``OUT/n<N>/``, in the order of the file, so ``granfail table OUT/n16
OUT/n32`` reads the results and an ensemble folder made by ``granfail
ensemble --n N --seeds ... --set ...`` with the same configuration is
adopted and resumed. ``OUT/study.json`` records, for every N of the study,
how many seeds are done, failed and missing, the wall time of the invocation
that ran it and the ranks it ran on. Rerunning the same command resumes; the
exit status is 0 when every seed of every N is done, 1 otherwise, 128 +
signal after SIGTERM/Ctrl-C (the running seeds checkpoint first and no
further N is started), 2 for a bad study file.
"""
from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
import time
from dataclasses import dataclass, field

__all__ = ["StudyError", "Study", "StudyEnsemble", "EnsembleOutcome", "StudyReport", "read_study",
           "run_study", "plan", "STUDY_FILE"]

STUDY_FILE = "study.json"
FORMAT = "granfail-study"
FORMAT_VERSION = 1
CONFIG_SECTIONS = ("scene", "preparation", "loading")
TOP_KEYS = ("out", "ranks_per_run", "group_work", "solver", "ensemble") + CONFIG_SECTIONS
ENSEMBLE_KEYS = ("n", "seeds", "ranks_per_run", "group_work") + CONFIG_SECTIONS


class StudyError(ValueError):
    """A problem with a study file or its output folder, reported as one line."""


# --------------------------------------------------------------------------- the study file

@dataclass(frozen=True)
class StudyEnsemble:
    """One N of a study: its seeds, ranks per run and configuration (as the
    ``--set`` items of the equivalent ``granfail ensemble`` command)."""

    n: int
    seeds: tuple
    seeds_text: str
    ranks_per_run: int = 1
    sets: tuple = ()
    group_work: str = "probes"

    @property
    def folder(self) -> str:
        return f"n{self.n}"

    def config(self):
        """The :class:`granfail.study.ensemble.EnsembleConfig` of this N."""
        from .ensemble import make_config
        return make_config(self.n, sets=list(self.sets))


@dataclass(frozen=True)
class Study:
    """A checked study file: absolute paths, the ensembles in file order and
    the solver options as (name, value) pairs."""

    path: str
    out: str
    ensembles: tuple
    solver: tuple = ()
    text: str = field(default="", repr=False)  # the file as read, kept in study.json

    def select(self, only_n=None) -> tuple:
        """The ensembles whose N is in ``only_n`` (all when it is empty), in file order."""
        if not only_n:
            return self.ensembles
        have = [e.n for e in self.ensembles]
        for n in only_n:
            if n not in have:
                raise StudyError(f"--only-n {n}: not an N of the study (N = {', '.join(map(str, have))})")
        return tuple(e for e in self.ensembles if e.n in only_n)


def _kind(v) -> str:
    """How a TOML value reads in an error ("a table", "the float 16.0")."""
    named = {bool: "a boolean", dict: "a table", list: "an array", str: f"the string {v!r}"}
    return named.get(type(v), f"the {type(v).__name__} {v!r}")


def _int(where: str, v, least: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise StudyError(f"{where}: expected an integer, got {_kind(v)}")
    if v < least:
        raise StudyError(f"{where}: expected an integer >= {least}, got {v}")
    return v


def _group_work(where: str, v) -> str:
    from ..trigger.group import GROUP_WORK
    if v not in GROUP_WORK:
        raise StudyError(f"{where}: expected one of {', '.join(repr(x) for x in GROUP_WORK)}, got {v!r}")
    return v


def _unknown(where: str, table: dict, known) -> None:
    for key in table:
        if key not in known:
            raise StudyError(f"{where}{key}: unknown key; known: {', '.join(known)}")


def _seeds(where: str, v) -> tuple[tuple, str]:
    """``"A-B"`` (any ``--seeds`` text) or ``{first = A, count = C}``."""
    from .ensemble import MAX_SEEDS, EnsembleError, parse_seeds
    from ..params import MAX_SEED
    if isinstance(v, str):
        try:
            seeds = parse_seeds(v)
        except EnsembleError as e:
            raise StudyError(f"{where} = {v!r}: {str(e).removeprefix(f'--seeds {v!r}: ')}") from None
        return tuple(seeds), v
    if isinstance(v, dict):
        _unknown(f"{where}.", v, ("first", "count"))
        for key in ("first", "count"):
            if key not in v:
                raise StudyError(f"{where}.{key}: missing (seeds = {{first = A, count = C}})")
        first = _int(f"{where}.first", v["first"], 0)
        count = _int(f"{where}.count", v["count"], 0)
        if count == 0:
            raise StudyError(f"{where}.count = 0: the seed range is empty")
        if count > MAX_SEEDS:
            raise StudyError(f"{where}.count = {count}: more than the {MAX_SEEDS} seeds an ensemble takes")
        if first + count - 1 > MAX_SEED:
            raise StudyError(f"{where}: the last seed {first + count - 1} is above the largest seed {MAX_SEED}")
        return tuple(range(first, first + count)), f"{first}-{first + count - 1}"
    raise StudyError(f"{where}: expected a range string such as \"0-25\" or {{first = A, count = C}}, "
                     f"got {_kind(v)}")


def _word(v) -> str:
    """A value as the text of ``--set`` or of a PETSc option."""
    if v is None:
        return "none"
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else str(v)


def _solver(where: str, v) -> tuple:
    from ..linalg.runtime import PROJECT_PREFIX
    if not isinstance(v, dict):
        raise StudyError(f"{where}: expected a table, got {_kind(v)}")
    out = []
    for name, value in v.items():
        if name.startswith("-"):
            raise StudyError(f"{where}.{name}: write the option without its dash ({name.lstrip('-')})")
        if not name.startswith(PROJECT_PREFIX):
            raise StudyError(f"{where}.{name}: not a granfail solver option (they start with {PROJECT_PREFIX}, "
                             "e.g. granfail_trigger_svd_method)")
        if not isinstance(value, (str, int, float)):
            raise StudyError(f"{where}.{name}: expected a string, number or boolean, got {_kind(value)}")
        if isinstance(value, str) and any(c.isspace() for c in value):
            raise StudyError(f"{where}.{name} = {value!r}: a PETSc option value is one word")
        out.append((name, _word(value)))
    return tuple(out)


def _config(label: str, table: dict):
    """The configuration sections of ``table``, checked as config.py checks a
    file; ``label`` starts every error."""
    from ..io import config as C
    body = {s: table[s] for s in CONFIG_SECTIONS if s in table}
    try:
        cfg = C.config_from_mapping(body, label)
    except C.ConfigError as e:
        text = str(e)
        raise StudyError(text if text.startswith(label + ":") else f"{label}: {text}") from None
    for forbidden, why in (("seed", "each seed comes from the ensemble's seeds"),
                           ("n", "each [[ensemble]] gives its n")):
        if forbidden in cfg.scene:
            raise StudyError(f"{label}: scene.{forbidden}: not allowed in a study ({why})")
    return cfg


def _sets(*cfgs) -> tuple:
    """The merged configuration (later ones win) as ``section.key=value`` items."""
    from ..io.config import SECTIONS
    merged = {s: {} for s in SECTIONS}
    for cfg in cfgs:
        for s in SECTIONS:
            merged[s].update(cfg.section(s))
    return tuple(f"{s}.{k}={_word(v)}" for s in SECTIONS for k, v in merged[s].items())


def read_study(path: str, out: str | None = None) -> Study:
    """Read and check a study file; ``out`` (relative to the working folder)
    replaces the file's ``out`` (relative to the file's folder)."""
    import tomllib
    from .ensemble import EnsembleError
    from ..params import ParameterError
    if not os.path.isfile(path):
        raise StudyError(f"{path}: no such file")
    try:
        with open(path, "rb") as fh:
            source = fh.read().decode()
        data = tomllib.loads(source)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise StudyError(f"{path}: not valid TOML ({e})") from None
    except OSError as e:
        raise StudyError(f"{path}: cannot read ({e.strerror})") from None
    src = f"{path}: "
    _unknown(src, data, TOP_KEYS)
    home = os.path.dirname(os.path.abspath(path))
    if "out" in data and not isinstance(data["out"], str):
        raise StudyError(f"{src}out: expected a folder name (a string), got {_kind(data['out'])}")
    default_out = os.path.join(home, os.path.splitext(os.path.basename(path))[0])
    folder = os.path.abspath(out) if out else os.path.normpath(os.path.join(home, data.get("out", default_out)))
    ranks = _int(f"{src}ranks_per_run", data.get("ranks_per_run", 1), 1)
    work = _group_work(f"{src}group_work", data.get("group_work", "probes"))
    solver = _solver(f"{src}solver", data.get("solver", {}))
    shared = _config(path, data)
    entries = data.get("ensemble")
    if not isinstance(entries, list) or not entries or not all(isinstance(x, dict) for x in entries):
        raise StudyError(f"{src}ensemble: expected one [[ensemble]] table per N (n = ..., seeds = ...), got "
                         + (_kind(entries) if entries is not None else "none"))
    ensembles, seen = [], {}
    for k, entry in enumerate(entries, 1):
        where = f"{src}ensemble[{k}]"
        _unknown(f"{where}.", entry, ENSEMBLE_KEYS)
        if "n" not in entry:
            raise StudyError(f"{where}.n: missing (the number of grains)")
        n = _int(f"{where}.n", entry["n"], 2)
        where = f"{src}ensemble[{k}] (n = {n})"
        if n in seen:
            raise StudyError(f"{where}.n: N = {n} is given twice (also ensemble[{seen[n]}])")
        seen[n] = k
        if "seeds" not in entry:
            raise StudyError(f"{where}.seeds: missing (a range such as \"0-25\", or {{first = A, count = C}})")
        seeds, text = _seeds(f"{where}.seeds", entry["seeds"])
        r = _int(f"{where}.ranks_per_run", entry.get("ranks_per_run", ranks), 1)
        ens = StudyEnsemble(n=n, seeds=seeds, seeds_text=text, ranks_per_run=r,
                            sets=_sets(shared, _config(where, entry)),
                            group_work=_group_work(f"{where}.group_work", entry.get("group_work", work)))
        try:
            ens.config()  # builds every parameter object once
        except (EnsembleError, ParameterError) as e:
            raise StudyError(f"{where}: {e}") from None
        ensembles.append(ens)
    return Study(path=os.path.abspath(path), out=folder, ensembles=tuple(ensembles), solver=solver, text=source)


# --------------------------------------------------------------------------- the plan and the report

def _tally(folder: str, seeds):
    """The ensemble's done / failed / missing seeds, as on disk now."""
    from .ensemble import EnsembleReport, tally
    rep = EnsembleReport(out=folder, config=None, seeds=list(seeds))
    tally(rep)
    return rep


def _check_folder(study: Study, ens: StudyEnsemble) -> str:
    """Refuse (before any work) an N folder that holds another configuration;
    ``new``, or ``existing`` (same configuration: made by granfail ensemble or an
    earlier run of the study, resumed)."""
    from .ensemble import ENSEMBLE_FILE, read_json
    from ..io.layout import single_run_folder
    folder = os.path.join(study.out, ens.folder)
    for path in (study.out, folder):
        if os.path.exists(path) and not os.path.isdir(path):
            raise StudyError(f"{path}: exists and is not a folder")
    run = single_run_folder(study.out)
    if run is not None:
        raise StudyError(f"{study.out}: inside {run[0]}, the folder of a single run (it holds {run[1]}); "
                         "give the study a folder of its own")
    path = os.path.join(folder, ENSEMBLE_FILE)
    if not os.path.exists(path):
        return "new"
    old = read_json(path)
    if not isinstance(old, dict):
        raise StudyError(f"{path}: unreadable; remove it or choose another --out")
    given = (old.get("config") or {}).get("given")
    if given != ens.config().given:
        raise StudyError(f"{folder}: holds an ensemble of another configuration (see {path}); "
                         "remove it or choose another --out")
    return "existing"


def _check_ranks(study: Study, chosen, processes: int) -> None:
    for ens in chosen:
        if processes % ens.ranks_per_run:
            raise StudyError(f"{study.path}: ensemble n = {ens.n}: ranks_per_run = {ens.ranks_per_run} does not "
                             f"divide the {processes} process(es) of this invocation (run it under mpirun -n "
                             f"a multiple of {ens.ranks_per_run}, or leave it out with --only-n)")


def plan(study: Study, only_n=None, processes: int = 1) -> dict:
    """What a run would do: per N the folder, seeds, ranks, state on disk,
    the equivalent ``granfail ensemble`` command and whether ``processes``
    suit its ranks per run (nothing is written)."""
    rows = []
    for ens in study.select(only_n):
        folder = os.path.join(study.out, ens.folder)
        state = _check_folder(study, ens)
        t = _tally(folder, ens.seeds)
        cmd = ["granfail", "ensemble", "--n", str(ens.n), "--seeds", ens.seeds_text, "--out", folder]
        cmd += [w for s in ens.sets for w in ("--set", s)]
        if ens.ranks_per_run != 1:
            cmd += ["--ranks-per-run", str(ens.ranks_per_run)]
            if ens.group_work != "probes":
                cmd += ["--group-work", ens.group_work]
        rows.append({"n": ens.n, "folder": ens.folder, "seeds": ens.seeds_text, "n_seeds": len(ens.seeds),
                     "ranks_per_run": ens.ranks_per_run, "group_work": ens.group_work,
                     "folder_state": state, "done": len(t.done),
                     "failed": len(t.failed), "missing": len(t.missing), "set": list(ens.sets),
                     "command": cmd, "runnable": processes % ens.ranks_per_run == 0})
    return {"format": FORMAT + "-plan", "study": study.path, "out": study.out, "processes": processes,
            "solver": dict(study.solver), "ensembles": rows}


@dataclass
class EnsembleOutcome:
    """One N in study.json: the counts on disk and this invocation's run of it."""

    n: int
    folder: str  # relative to the study's out
    seeds: str
    n_seeds: int
    ranks_per_run: int
    group_work: str = "probes"
    done: int = 0
    failed: int = 0
    missing: int = 0
    failed_seeds: list = field(default_factory=list)  # {"seed", "error"}
    missing_seeds: str = ""  # ranges
    status: str = "not run"  # done, incomplete, interrupted, not run
    ran: bool = False  # by this invocation
    processes: int | None = None  # of the invocation that last ran it
    wall_time: float | None = None  # seconds, of the invocation that last ran it
    finished: str | None = None  # when that invocation ended it


@dataclass
class StudyReport:
    """The state of a study's folder after an invocation (study.json)."""

    study: str
    out: str
    processes: int
    solver: dict
    ensembles: list  # EnsembleOutcome, one per N of the study
    study_text: str = ""  # the study file as this invocation read it
    unused_solver_options: list = field(default_factory=list)  # [solver] names no solver consulted
    started: str = ""
    finished: str | None = None
    interrupted_by: int | None = None
    format: str = FORMAT
    format_version: int = FORMAT_VERSION

    @property
    def exit_status(self) -> int:
        from .ensemble import exit_status
        return exit_status(self.interrupted_by, complete=all(e.done == e.n_seeds for e in self.ensembles))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["exit_status"] = self.exit_status
        return d


def _outcome(study: Study, ens: StudyEnsemble, old: dict) -> EnsembleOutcome:
    """The N's counts now; the timing of the last invocation that ran it (from the previous study.json)."""
    from .ensemble import format_seeds
    t = _tally(os.path.join(study.out, ens.folder), ens.seeds)
    o = EnsembleOutcome(n=ens.n, folder=ens.folder, seeds=ens.seeds_text, n_seeds=len(ens.seeds),
                        ranks_per_run=ens.ranks_per_run, group_work=ens.group_work, done=len(t.done),
                        failed=len(t.failed),
                        missing=len(t.missing), failed_seeds=t.failed,
                        missing_seeds=format_seeds(t.missing))
    prev = old.get(ens.n) or {}
    if prev.get("seeds") == ens.seeds_text:
        o.processes, o.wall_time, o.finished = prev.get("processes"), prev.get("wall_time"), prev.get("finished")
    if o.processes is not None:
        o.status = "done" if o.done == o.n_seeds else "incomplete"
    return o


def _previous(out: str) -> dict:
    from .ensemble import read_json
    d = read_json(os.path.join(out, STUDY_FILE))
    rows = d.get("ensembles") if isinstance(d, dict) else None
    return {r.get("n"): r for r in rows if isinstance(r, dict)} if isinstance(rows, list) else {}


# --------------------------------------------------------------------------- running

@contextlib.contextmanager
def solver_options(pairs):
    """Make the study's PETSc options visible to every solve of this process:
    through ``PETSC_OPTIONS`` when PETSc is not started yet (the ensemble
    starts it on the communicator it chooses), else straight into the
    running options database; both are undone afterwards."""
    if not pairs:
        yield
        return
    running = sys.modules.get("petsc4py.PETSc")
    old_env = os.environ.get("PETSC_OPTIONS")
    saved = {}
    if running is None:
        words = " ".join(f"-{k} {v}".rstrip() for k, v in pairs)
        os.environ["PETSC_OPTIONS"] = f"{old_env} {words}" if old_env else words
    else:
        saved = _set_options(running, dict(pairs))
    try:
        yield
    finally:
        if running is None:
            if old_env is None:
                del os.environ["PETSC_OPTIONS"]
            else:
                os.environ["PETSC_OPTIONS"] = old_env
            running = sys.modules.get("petsc4py.PETSc")  # started meanwhile: they are in its database
            saved = {k: None for k, _ in pairs}
        if running is not None:
            _set_options(running, saved)


def _set_options(petsc, values: dict) -> dict:
    """Set options of the running PETSc (None: delete); what they were before."""
    opts = petsc.Options()
    before = {k: opts.getString(k) if opts.hasName(k) else None for k in values}
    for k, v in values.items():
        if v is None:
            opts.delValue(k)
        else:
            opts.setValue(k, v)
    return before


def _stop_signal(comm, interrupt):
    """The signal that stopped any rank (all ranks agree), or None."""
    sig = int(getattr(interrupt, "signal", 0) or 15) if interrupt is not None and interrupt() else 0
    if comm is not None:
        from mpi4py import MPI
        sig = comm.allreduce(sig, op=MPI.MAX)
    return sig or None


def run_study(study: Study, only_n=None, comm=None, interrupt=None, quiet: bool = True) -> StudyReport:
    """Run the study's ensembles (those of ``only_n``, or all) in order into
    ``study.out`` (see the module doc); every rank of ``comm`` returns the
    same report, which covers every N of the study. A [solver] option that
    no solver consulted (misspelt, or not applicable to the chosen methods)
    is a StudyError once the report is written, as on the command line."""
    from ..linalg import runtime as _petsc
    from .ensemble import now, run_ensemble
    from ..io.jsonio import write_json_atomic
    rank, size = (comm.Get_rank(), comm.Get_size()) if comm is not None else (0, 1)
    error, chosen = None, ()
    try:
        chosen = study.select(only_n)
        if rank == 0:
            _check_ranks(study, chosen, size)
            for ens in chosen:
                _check_folder(study, ens)
    except StudyError as e:
        error = str(e)
    if comm is not None:
        error = comm.bcast(error, root=0)
    if error is not None:
        raise StudyError(error)
    started, ran, signal_seen = now(), {}, None
    with solver_options(study.solver):
        for ens in chosen:
            signal_seen = _stop_signal(comm, interrupt)
            if signal_seen:
                break
            if rank == 0 and not quiet:
                print(f"granfail study: N = {ens.n}, seeds {ens.seeds_text} ({len(ens.seeds)}), "
                      f"{ens.ranks_per_run} rank(s) per run -> {os.path.join(study.out, ens.folder)}",
                      file=sys.stderr, flush=True)
            t0 = time.perf_counter()
            rep = run_ensemble(ens.config(), list(ens.seeds), os.path.join(study.out, ens.folder), comm=comm,
                               interrupt=interrupt, quiet=quiet, ranks_per_run=ens.ranks_per_run,
                               group_work=ens.group_work)
            ran[ens.n] = (time.perf_counter() - t0, rep.interrupted_by)
            if rep.interrupted_by is not None:
                signal_seen = rep.interrupted_by
                break
        # as on the command line, also when nothing was left to solve; before the options are undone
        unused = _petsc.unused_options([name for name, _ in study.solver], comm) if study.solver else []
    report = None
    if rank == 0:
        old = _previous(study.out)
        rows = []
        for ens in study.ensembles:
            o = _outcome(study, ens, old)
            if ens.n in ran:
                o.ran, o.processes, o.finished = True, size, now()
                o.wall_time = round(ran[ens.n][0], 3)
                o.status = ("interrupted" if ran[ens.n][1] is not None else
                            "done" if o.done == o.n_seeds else "incomplete")
            rows.append(o)
        report = StudyReport(study=study.path, out=study.out, processes=size, solver=dict(study.solver),
                             ensembles=rows, study_text=study.text, started=started, finished=now(),
                             interrupted_by=int(signal_seen) if signal_seen else None,
                             unused_solver_options=unused)
        os.makedirs(study.out, exist_ok=True)
        write_json_atomic(os.path.join(study.out, STUDY_FILE), report.to_dict())
    if comm is not None:
        report = comm.bcast(report, root=0)
    if unused:
        raise StudyError(f"{study.path}: [solver] {', '.join(unused)}: not used by any solver (misspelt, or not "
                         f"applicable with these settings); the results are in {study.out}")
    return report


# --------------------------------------------------------------------------- command
