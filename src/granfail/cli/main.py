"""The ``granfail`` command: ``run``, ``resume``, ``analyze``, ``ensemble``, ``study``, ``table``, ``plot``,
``config``
(the benchmarks are scripts: ``scaling/bench_svd.py``, ``scaling/bench_dem.py``).

One grammar for every subcommand:

* long options only (``--seed 3``); a single-dash word (``-seed``) is refused,
  except PETSc options under the project prefix (``-granfail_svd_eps_monitor``),
  which only the commands that run PETSc solvers accept (``analyze``,
  ``trigger``; also ``scaling/bench_svd.py``) and which must be used by a solver (an unused one is an error);
  the same holds for ``-granfail_`` options in ``PETSC_OPTIONS`` (``run``, ``resume``, ``trigger``,
  ``ensemble``, ``study``) and in a study's ``[solver]``, also when nothing was left to solve;
* an option that takes one value is given once (``--n 16 --n 32`` is refused, so is a
  ``--set`` key or a PETSc option given twice), even with the same value;
* lists are comma-separated in one word: ``--n-list 16,64,256`` (positive integers, each once);
  seed ranges are counted and bounded before they are expanded;
* ``--json PATH`` writes the command's result as JSON to PATH, ``--json -``
  to stdout (then nothing else goes to stdout);
* ``--out DIR`` is the run folder; wherever a run is read, the folder or its
  ``run.h5`` may be given; ``--overwrite`` is needed to replace a run;
* ``--config FILE`` and ``--set section.key=value`` use the configuration's
  own section names (``granfail config --defaults`` lists them all); a
  shorthand flag (``--n``, ``--seed``, ``--t-max``, ``--tail``) that
  contradicts the configuration is refused, never silently preferred;
* errors are one line on stderr and exit status 2, before any work starts (and for an option no
  solver used, found once the work is done); a failure during the work (a figure that cannot be
  written) is one line and exit status 1.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

__all__ = ["main", "build_parser"]

PETSC_COMMANDS = {"analyze", "trigger"}
#: the commands whose work may run PETSc solvers and whose unused options main() reports
#: (analyze reports its own)
SOLVER_COMMANDS = {"trigger", "run", "resume", "ensemble", "study"}


from ..io.jsonio import JSONTargetError, check_json_target, emit_json  # noqa: E402
from . import analyze, ensemble, study, table  # noqa: E402
from .grammar import (ArgumentParser, CLIError, StopRequest, _is_number, add_json, int_list,  # noqa: E402,F401
                      name_list, split_petsc_args)


# --------------------------------------------------------------------------- progress

class LoadBar:
    """Progress of a loading run toward failure: loading time, R, events and
    speed; once failure is detected it says so and counts down the tail."""

    def __init__(self, quiet: bool, desc: str):
        self.quiet, self.desc = quiet, desc
        self.bar = None
        self.announced = False
        self.t = 0.0
        if quiet or not sys.stderr.isatty():
            return
        try:
            from tqdm import tqdm
        except ImportError:
            return
        self.bar = tqdm(total=None, desc=desc, unit="t", leave=False, dynamic_ncols=True,
                        bar_format="{desc}: t = {n:.1f} [{elapsed}, {rate_fmt}] {postfix}")

    def __call__(self, p) -> None:
        if p.failure_time is not None and not self.announced:
            self.announced = True
            msg = (f"{self.desc}: failure detected at loading time {p.failure_time:.3f}; "
                   f"running the tail to {p.stop_time:.1f}")
            if self.bar is not None:
                self.bar.write(msg, file=sys.stderr)
                self.bar.total = p.stop_time
                self.bar.bar_format = "{desc}: {percentage:3.0f}%|{bar}| t = {n:.1f}/{total:.1f} {postfix}"
            elif not self.quiet:
                print(msg, file=sys.stderr)
        if self.bar is not None:
            self.bar.update(p.time - self.t)
            self.bar.set_postfix_str(f"R = {p.R:.3f}, {p.events} events, E_kin = {p.ekin:.2e}", refresh=False)
        self.t = p.time

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _prep_bar(quiet: bool, total: float, dt: float):
    if quiet or not sys.stderr.isatty():
        return None, None
    try:
        from tqdm import tqdm
    except ImportError:
        return None, None
    bar = tqdm(total=total, desc="prepare", unit="t", leave=False, dynamic_ncols=True,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| t = {n:.1f}/{total:.0f} [{elapsed}<{remaining}]")
    return bar, (lambda k: bar.update(k * dt))


def _say(args, msg: str) -> None:
    if not getattr(args, "quiet", False):
        print(msg, file=sys.stderr)


# --------------------------------------------------------------------------- run and resume

SHORTHANDS = {"n": "scene.n", "seed": "scene.seed", "t_max": "loading.t_max", "tail": "loading.tail"}


def build_config(args):
    """The checked configuration of ``run``: file, then ``--set``, then the
    shorthand flags, each conflict refused."""
    from ..io import config as C
    cfg = C.read_config_file(args.config) if args.config else C.Config()
    set_keys = C.apply_overrides(cfg, args.set or [])
    for flag, key in SHORTHANDS.items():
        value = getattr(args, flag)
        if value is None:
            continue
        section, _, name = key.rpartition(".")
        current = cfg.section(section).get(name)
        if current is not None and current != value:
            source = f"--set {set_keys[key]}" if key in set_keys else f"{key} = {current!r} in {args.config}"
            raise CLIError(f"--{flag.replace('_', '-')} {value} contradicts {source}; give it once")
        cfg.section(section)[name] = float(value) if flag in ("t_max", "tail") else value
    return C.build(cfg)


def _outputs(args, outcome, wall):
    from ..io.checksums import RunFileError
    s = outcome.summary
    if not args.no_plot:
        try:
            from ..figures.runs import plot_run_file
            png = plot_run_file(outcome.run_path)
            _say(args, f"figure: {png}")
        except (ImportError, RunFileError, OSError, ValueError) as e:
            _say(args, f"warning: run.png not drawn ({e})")
    if s["failure_detected"]:
        _say(args, f"failure at loading time {s['failure_time']:.4f}, R = {s['R_failure']:.4f}; "
                   f"{s['events']} events, {s['steps']} steps, {wall:.1f} s")
    else:
        _say(args, f"no failure detected ({s['stopped_because']}); {s['events']} events, {wall:.1f} s")
    if outcome.trigger is not None:
        _say(args, _trigger_line(outcome.trigger))
        if not args.no_plot and outcome.trigger.status == "ok":
            _draw_trigger(args, outcome.run_path, outcome.trigger)
    _say(args, f"wrote {outcome.run_path} and {os.path.join(os.path.dirname(outcome.run_path), 'summary.json')}")
    emit_json(args.json, s)


def _trigger_line(rep) -> str:
    if rep.status != "ok":
        return f"trigger: none ({rep.reason})"
    def one(c):
        return f"{c.i}-{c.j if c.j >= 0 else 'wall' + str(-c.j - 1)} {c.old}->{c.new}"
    # a compound trigger of a large packing holds hundreds of changes (trigger.json has them all)
    ch = ", ".join(one(c) for c in rep.changes[:4]) + (
        f", ... {len(rep.changes)} in all" if len(rep.changes) > 4 else "")
    return (f"trigger at loading time {rep.t_trigger:.4f} (R = {rep.R_trigger:.4f}): {rep.kind} [{ch}]; "
            f"mechanism {rep.mechanism} ({rep.reason}); beta = {rep.beta_total_fit:.3g} (total fit), "
            f"{rep.beta_theory:.3g} (Eq. 28); {rep.wall_time:.1f} s")


def _draw_trigger(args, run_path, rep) -> None:
    from ..figures.runs import FigureWriteError, MatplotlibMissing
    try:
        from ..figures.trigger import plot_trigger_file
        _say(args, f"figure: {plot_trigger_file(run_path, rep)}")
    except (MatplotlibMissing, FigureWriteError, OSError, ValueError) as e:
        _say(args, f"warning: trigger.png not drawn ({e})")


def _trigger_options(args):
    from ..api import TriggerOptions
    return None if getattr(args, "no_trigger", False) else TriggerOptions()


def cmd_trigger(args) -> int:
    """(Re)do the trigger analysis of finished runs without rerunning the
    DEM: replay the failure window from a snapshot, find and classify the
    trigger, the Eq. 28 budget; writes trigger.json and the trigger keys of
    summary.json beside each run, and trigger.png unless --no-plot. With
    several runs, --json gets a list (one summary per run, in order).

    Every run, and its summary.json, is checked before any work (exit 2). An
    analysis that fails writes nothing for its run (its earlier files stay
    as they were) and is one line on stderr; the other runs go on, and the
    exit status is 1 (no --json then). SIGTERM or Ctrl-C stops the analysis
    under way, which writes nothing: exit 128 + the signal."""
    from ..api import TriggerOptions, check_trigger_target, trigger_run
    from ..trigger.faults import AnalysisFailed
    from ..dem.protocols import Interrupted
    check_json_target(args.json)
    paths = [check_trigger_target(run)[0] for run in args.run]  # every run checked before any work
    out, failed = [], 0
    with StopRequest() as stop:
        for run_path in paths:
            try:
                rep = trigger_run(run_path, TriggerOptions(), interrupt=stop,
                                  progress=None if args.quiet else (lambda m: _say(args, m)))
            except AnalysisFailed as e:
                print(f"granfail trigger: error: {e}", file=sys.stderr)
                failed += 1
                continue
            except Interrupted:
                print(f"granfail trigger: stopped by signal {stop.signal} during the analysis of {run_path}; "
                      "nothing of it was written", file=sys.stderr)
                return 128 + int(stop.signal or 15)
            _say(args, f"{run_path}: {_trigger_line(rep)}")
            if not args.no_plot and rep.status == "ok":
                _draw_trigger(args, run_path, rep)
            out.append(rep.summary())
    if failed:
        return 1
    emit_json(args.json, out[0] if len(out) == 1 else out)
    return 0


def _analysis_stopped(command: str, run: str, e: Exception, stop) -> int:
    """The exit status (and the line) of ``run`` or ``resume`` whose run is complete and
    written but whose trigger analysis failed (``e``: AnalysisFailed) or was interrupted."""
    from ..trigger.faults import AnalysisFailed
    if isinstance(e, AnalysisFailed):
        print(f"granfail {command}: error: {e}; the run is kept: granfail trigger {run} redoes the analysis",
              file=sys.stderr)
        return 1
    print(f"granfail {command}: stopped by signal {stop.signal} during the trigger analysis; the run is kept "
          f"(run.h5, summary.json); redo the analysis with: granfail trigger {run}", file=sys.stderr)
    return 128 + int(stop.signal or 15)


def cmd_run(args) -> int:
    from ..api import check_memory, check_threads, run_to_folder
    from ..trigger.faults import AnalysisFailed
    from ..dem.protocols import Interrupted, LoadInterrupted
    from ..trigger.options import TriggerInterrupted
    params, prep, loading = build_config(args)
    check_threads(args.threads)
    check_memory(params)
    check_json_target(args.json)
    out = args.out
    if os.path.exists(out) and not os.path.isdir(out):
        raise CLIError(f"--out {out}: exists and is not a folder")
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as e:
        raise CLIError(f"--out {out}: cannot create the output folder ({e.strerror})") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise CLIError(f"--out {out}: the output folder is not writable")
    _say(args, f"granfail run: N={params.n} seed={params.seed} dt={params.time_step:.4g} "
               f"L={params.box_length:.4g} f0={params.f0:.4g} -> {out}")
    t0 = time.perf_counter()
    bar = LoadBar(args.quiet, "load")
    pbar, pprog = _prep_bar(args.quiet, prep.compress_time + prep.settle_time, params.time_step)
    with StopRequest() as stop:
        try:
            outcome = run_to_folder(params, prep, loading, out, overwrite=args.overwrite,
                                    progress=bar, prep_progress=pprog, interrupt=stop,
                                    trigger=_trigger_options(args), threads=args.threads)
        except LoadInterrupted as e:
            bar.close()
            print(f"granfail run: stopped by signal {stop.signal}; checkpoint at loading time "
                  f"{e.checkpoint.state.time - e.checkpoint.t_start:.3f} written; continue with: "
                  f"granfail resume {out}", file=sys.stderr)
            return 128 + int(stop.signal or 15)
        except (AnalysisFailed, TriggerInterrupted) as e:  # after the run was complete and written
            return _analysis_stopped("run", out, e, stop)
        except Interrupted:
            print(f"granfail run: stopped by signal {stop.signal} during the preparation; nothing to resume",
                  file=sys.stderr)
            return 128 + int(stop.signal or 15)
        finally:
            bar.close()
            if pbar is not None:
                pbar.close()
    _outputs(args, outcome, time.perf_counter() - t0)
    return 0


def cmd_resume(args) -> int:
    """Continue an unfinished run (killed, or stopped by SIGTERM or Ctrl-C) in
    place, from its last checkpoint; the result is the uninterrupted run's. A
    finished run is reported as finished and left as it is."""
    from ..api import check_threads, resume_run
    from ..trigger.faults import AnalysisFailed
    from ..dem.protocols import LoadInterrupted
    from ..trigger.options import TriggerInterrupted
    check_threads(args.threads)
    check_json_target(args.json)
    t0 = time.perf_counter()
    bar = LoadBar(args.quiet, "resume")
    with StopRequest() as stop:
        try:
            outcome = resume_run(args.run, progress=bar, interrupt=stop, trigger=_trigger_options(args),
                                 threads=args.threads)
        except LoadInterrupted as e:
            bar.close()
            print(f"granfail resume: stopped by signal {stop.signal}; checkpoint at loading time "
                  f"{e.checkpoint.state.time - e.checkpoint.t_start:.3f} written; resume again to continue",
                  file=sys.stderr)
            return 128 + int(stop.signal or 15)
        except (AnalysisFailed, TriggerInterrupted) as e:  # after the run was complete and written
            return _analysis_stopped("resume", args.run, e, stop)
        finally:
            bar.close()
    if outcome.was_finished:
        _say(args, f"granfail resume: {outcome.run_path} is finished already "
                   f"({outcome.summary['stopped_because']}); nothing to do")
        args.no_plot = True
    _outputs(args, outcome, time.perf_counter() - t0)
    return 0


# --------------------------------------------------------------------------- plot and config

def cmd_plot(args) -> int:
    """Draw a run: its series (E_kin, R, eps_d, sliding contacts against
    loading time; the default) or, with --at, the packing of one snapshot."""
    from ..figures.runs import FigureTargetError, check_figure_path, plot_packing_file, plot_run_file
    from ..io.runfile import RunFile, resolve_run_path
    if args.out is not None:
        try:
            check_figure_path(args.out)
        except FigureTargetError as e:
            raise CLIError(f"--out {e}") from None
    run_path = resolve_run_path(args.run)
    with RunFile(run_path) as rf:
        if args.at is not None:
            t = _parse_time(args.at, rf)
            snap = rf.snapshot_before(t)
    if args.at is None:
        path = plot_run_file(run_path, args.out)
        print(path)
        return 0
    path, t_snap = plot_packing_file(run_path, t, args.out)
    print(f"{path}: snapshot {snap.name} ({snap.label}) at loading time {t_snap:.6g}", file=sys.stderr)
    print(path)
    return 0


def _parse_time(text: str, rf) -> float:
    """A loading time inside the run ('failure' for the failure time)."""
    if text in ("failure", "trigger"):
        if rf.failure_time is None:
            raise CLIError(f"--at {text}: the run has no detected failure")
        return rf.failure_time
    try:
        t = float(text)
    except ValueError:
        raise CLIError(f"--at {text!r}: expected a loading time or 'failure'") from None
    return rf.check_loading_time(t, text)


def cmd_config(args) -> int:
    from ..io.config import defaults_table, defaults_toml
    if args.json is not None:
        check_json_target(args.json)
        emit_json(args.json, defaults_table())
    else:
        sys.stdout.write(defaults_toml())
    return 0


# --------------------------------------------------------------------------- the parser

def build_parser():
    from .._version import __version__
    p = ArgumentParser(prog="granfail", description="What triggers failure in frictional granular packings: a 2D DEM "
                "in a biaxial box, and the stiffness-matrix analysis of its packings with PETSc/SLEPc "
                "(Welker & McNamara, PRE 79, 061305).", epilog=__doc__.split("\n\n")[1])
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.add_argument("--version", action="version", version=f"granfail {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)

    r = sub.add_parser("run", help="prepare a packing and load it until failure",
                       description="Prepare (Sec. II D) and load (Sec. II E) one packing into DIR: run.h5, "
                                   "summary.json and run.png.")
    r.add_argument("--n", type=int, help="number of grains (shorthand for --set scene.n=N; default 16)")
    r.add_argument("--seed", type=int, help="random seed (shorthand for --set scene.seed=S; default 0)")
    r.add_argument("--out", default=os.path.join("runs", "run"), metavar="DIR",
                   help="run folder (default runs/run)")
    r.add_argument("--config", metavar="FILE", help="TOML or JSON file with [scene], [preparation], [loading], "
                                                    "[loading.failure] (granfail config --defaults lists the keys)")
    r.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="set one key, e.g. --set loading.t_max=2000 --set loading.failure.ke_factor=50")
    r.add_argument("--t-max", type=float, help="longest loading time (shorthand for --set loading.t_max=T)")
    r.add_argument("--tail", type=float, help="loading time kept after a failure (--set loading.tail=T)")
    r.add_argument("--overwrite", action="store_true", help="replace a run (finished or not) in --out")
    r.add_argument("--threads", type=int, default=1, metavar="T",
                   help="threads of the DEM (default 1; the run is bitwise the same for any number)")
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.add_argument("--no-plot", action="store_true", help="do not draw run.png")
    r.add_argument("--no-trigger", action="store_true", help="skip the trigger analysis (granfail trigger does "
                                                              "it later)")
    add_json(r, "the summary")
    r.set_defaults(func=cmd_run)

    rs = sub.add_parser("resume", help="continue an interrupted run from its last checkpoint",
                        description=cmd_resume.__doc__)
    rs.add_argument("run", metavar="RUN", help="run folder (or its run.h5)")
    rs.add_argument("--threads", type=int, default=1, metavar="T",
                    help="threads of the DEM (default 1; the run is bitwise the same for any number)")
    rs.add_argument("--quiet", action="store_true", help="no progress output")
    rs.add_argument("--no-plot", action="store_true", help="do not draw run.png")
    rs.add_argument("--no-trigger", action="store_true", help="skip the trigger analysis")
    add_json(rs, "the summary")
    rs.set_defaults(func=cmd_resume)

    tr = sub.add_parser("trigger", help="find and classify the trigger of a finished run (no DEM rerun)",
                        description=cmd_trigger.__doc__)
    tr.add_argument("run", metavar="RUN", nargs="+", help="run folder(s) (or their run.h5)")
    tr.add_argument("--quiet", action="store_true", help="no progress output")
    tr.add_argument("--no-plot", action="store_true", help="do not draw trigger.png")
    add_json(tr, "the trigger keys of the summary")
    tr.set_defaults(func=cmd_trigger)

    for group in (analyze, ensemble, study, table):
        group.register(sub)

    pl = sub.add_parser("plot", help="draw a run's series, or the packing of one snapshot",
                        description=cmd_plot.__doc__)
    pl.add_argument("run", metavar="RUN", help="run folder (or its run.h5)")
    pl.add_argument("--at", metavar="TIME|failure", help="draw the packing of the snapshot at or before this "
                                                         "loading time")
    pl.add_argument("--out", metavar="PNG", help="figure path (default: beside the run file)")
    pl.set_defaults(func=cmd_plot)

    c = sub.add_parser("config", help="list every configuration key with its default and meaning",
                       description="Print every configuration key with its default, type and meaning, as a "
                                   "TOML file to start from (or as JSON with --json).")
    c.add_argument("--defaults", action="store_true", required=True, help="print the defaults")
    add_json(c, "the table of keys")
    c.set_defaults(func=cmd_config)

    return p


def _command_key(argv) -> object:
    words = [a for a in argv if not a.startswith("-")]
    return words[0] if words else None


def _unused_options(key, petsc: list) -> list[str]:
    """The project's options, from the command line (``petsc``) and
    PETSC_OPTIONS, that no solver of this invocation used (also when none
    ran). An ensemble's or a study's ranks judge together: an option is
    unused when no rank used it."""
    from ..linalg import runtime as _petsc
    names = [a[1:] for a in petsc if a.startswith("-") and not _is_number(a)]
    names += [n for n in _petsc.environment_project_options() if n not in names]
    comm = None
    if names and key in ("ensemble", "study"):  # every rank has the same options, so all of them come here
        from ..study.ensemble import world_comm
        comm = world_comm()
    return _petsc.unused_options(names, comm) if names else []


class _warnings_as_lines:
    """Within it, a file read unverified (granfail.io.checksums.UnverifiedFileWarning) is one
    ``PROG: warning: ...`` line on stderr instead of Python's two-line warning."""

    def __init__(self, prog: str):
        import warnings
        self.prog, self._catch = prog, warnings.catch_warnings()

    def __enter__(self):
        import warnings
        from ..io.checksums import UnverifiedFileWarning
        self._catch.__enter__()
        show = warnings.showwarning

        def one_line(message, category, *a, **k):
            if issubclass(category, UnverifiedFileWarning):
                print(f"{self.prog}: warning: {message}", file=sys.stderr)
            else:
                show(message, category, *a, **k)
        warnings.showwarning = one_line
        return self

    def __exit__(self, *exc):
        return self._catch.__exit__(*exc)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    from ..trigger.faults import AnalysisFailed
    from ..figures.runs import FigureWriteError, MatplotlibMissing
    from ..params import ParameterError
    from ..io.checksums import RunFileError
    prog = "granfail"
    key = _command_key(argv)
    prog = f"granfail {key}" if key else prog
    try:
        ours, petsc = split_petsc_args(argv)
        if petsc and key not in PETSC_COMMANDS:
            raise CLIError(f"{petsc[0]}: PETSc options are accepted only by granfail analyze and trigger "
                           "(and scaling/bench_svd.py)")
        if petsc:
            from ..linalg import runtime as _petsc
            try:
                _petsc.init(["granfail"] + petsc)
            except ValueError as e:
                raise CLIError(str(e)) from None
        args = build_parser().parse_args(ours)
        with _warnings_as_lines(prog):
            rc = int(args.func(args) or 0)
        # after a failed or interrupted command an option may be unused only because its solve never ran
        unused = _unused_options(key, petsc) if key in SOLVER_COMMANDS and rc == 0 else []
        if unused:
            raise CLIError("option(s) " + ", ".join("-" + n for n in unused) + " were not used by any solver")
        return rc
    except (CLIError, ParameterError, RunFileError, JSONTargetError, MatplotlibMissing) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except (FigureWriteError, AnalysisFailed) as e:  # the checks before the work passed: the work failed
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
