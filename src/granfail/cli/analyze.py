"""``granfail analyze``: the stiffness analysis of one snapshot of a run (Sec. III D-E, V).

    granfail analyze RUN --at TIME|trigger [--json PATH|-] [--dense] [--export FILE] [--nsv K]
                     [-granfail_svd_k_... -granfail_svd_ktot_... -granfail_pinv_...]

For the snapshot at (the last one at or before) loading time TIME, or just
before the recorded failure (``trigger``), it assembles k and k_tot on
PETSc's COMM_WORLD, computes their smallest singular triplets and null
dimensions (granfail.spectrum), classifies the null modes, computes
v_th (Eq. 19), the hyperstatic numbers (Eqs. 12-14) and the stability
measures, and prints them (rank 0 only). ``--dense`` uses LAPACK through
numpy instead (small systems only); ``--export FILE`` writes k in PETSc
binary format, once everything else has succeeded. Under ``mpirun -n P``
the answers are those of one process.

Errors (bad snapshot, no contacts, too large for --dense, a solve that does
not converge, an option under ``-granfail_`` that nothing used) print one
line on stderr and exit with status 2; nothing is written.
"""
from __future__ import annotations

import os
import sys
import warnings

from ..io.checksums import RunFileError
from ..io.jsonio import JSONTargetError, check_json_target, emit_json
from ..io.runfile import RunFile
from ..mechanics.modes import PinvError
from ..mechanics.snapshot import (REFERENCE_LAPACK_MAX_DOFS, AnalyzeError, AnalyzeReport, ReportSource, analyze_snapshot, export_k,
                                  null_dim_warnings, select_snapshot, snapshot_loading_rate)
from ..params import ParameterError
from ..spectrum import SpectrumError

__all__ = ["register", "run_analyze"]


def register(subparsers) -> None:
    """Add the ``analyze`` sub-command to an argparse subparsers object."""
    p = subparsers.add_parser(
        "analyze", help="stiffness matrix, null modes and stability of one snapshot of a run",
        description=__doc__.split("\n\n")[2].replace("\n", " "),
        epilog="Solver options go to the PETSc options database: -granfail_svd_k_* and -granfail_svd_ktot_* "
               "(singular triplets of k and of k_tot, see granfail.spectrum), -granfail_pinv_* (the bordered LU "
               "for v_th); an option under -granfail_ "
               "that no solver used is an error.")
    p.add_argument("run", metavar="RUN", help="run folder written by granfail run (or its run.h5)")
    p.add_argument("--at", required=True, metavar="TIME|trigger",
                   help="loading time inside the run (the last snapshot at or before it is taken, and named), "
                        "or 'trigger' for the snapshot just before the recorded failure")
    p.add_argument("--json", metavar="PATH|-", help="write the report as JSON to PATH ('-': stdout, instead of text)")
    p.add_argument("--dense", action="store_true",
                   help=f"LAPACK (numpy) reference instead of SLEPc and the bordered MUMPS solve; at most {REFERENCE_LAPACK_MAX_DOFS} DOFs")
    p.add_argument("--export", metavar="FILE", help="write k in PETSc binary format to FILE")
    p.add_argument("--nsv", type=int, default=10, help="number of smallest singular triplets (default 10)")
    p.add_argument("--vectors", action="store_true", help="with --json: include the null-mode basis vectors")
    p.set_defaults(func=run_analyze)


def _comm():
    from ..linalg import runtime as _petsc
    return _petsc.PETSc.COMM_WORLD


def _rank() -> int:
    return _comm().tompi4py().Get_rank()


def _unused_project_options() -> list[str]:
    from ..linalg import runtime as _petsc
    if not _petsc.initialized():
        return []
    names = [n for n in _petsc.PETSc.Options().getAll() if n.startswith(_petsc.PROJECT_PREFIX)]
    return [n for n in names if _petsc.option_used(n) is False]


def _fmt(x) -> str:
    if isinstance(x, float):
        return f"{x:.6g}"
    return str(x)


def _text(rep: dict) -> str:
    """The printed report, from :meth:`AnalyzeReport.to_dict`."""
    c = rep["counts"]
    h = rep["hyperstaticity"]
    m = rep["measures"]
    lines = [f"run: {rep['run']}  snapshot {rep['snapshot']} ({rep['snapshot_label']}) at loading time "
             f"{rep['snapshot_time']:.6g} (asked {rep['asked']}: the last snapshot at or before it)",
             f"dofs: {c['dofs']}  nnz: {c['nnz']}  rattlers: {c['rattlers']}  grains: {c['grains']}  "
             f"contacts: {c['contacts']} (sliding grain contacts: {rep['sliding']})",
             f"H (Eqs. 12-14): {h['H']}  H numeric (Eq. 11): {_fmt(h['H_numeric'])}  "
             f"extra mechanisms: {_fmt(h['extra_mechanisms'])}  [E_c={h['E_c']} E_p={h['E_p']} S={h['S']}]"]
    for name in ("k", "k_tot"):
        e = rep[name]
        cl = e["null_classes"]
        lines += [f"{name}: sigma (smallest, / sigma_max = {e['sigma_max']:.6g}): "
                  + " ".join(f"{s / e['sigma_max']:.3e}" for s in e["sigma"]),
                  f"{name}: null dim {e['null_dim']} (MUMPS check {_fmt(e['null_dim_mumps'])}"
                  f"{', DISAGREES' if e.get('null_dim_agrees') is False else ''}): trivial "
                  f"{cl['trivial']}, rotational {cl['rotational']}, nontrivial {cl['nontrivial']}",
                  f"{name}: solver {e['solver']}",
                  f"{name}: converged {e['converged']}  residual {e['relative_residual']:.2e} sigma_max  "
                  f"wall time {e['wall_time']:.3f} s"]
    v = rep["v_th"]
    lines += [f"v_th: {v['method']}, {v['iterations']} iterations, |k v_th - f|/|f| = {v['residual']:.2e}, "
              f"converged {v['converged']}",
              f"vkv/vv: {_fmt(m['vkv_over_vv'])}  vk_tot v/vv: {_fmt(m.get('vktotv_over_vv'))}  "
              f"vk_geo v: {_fmt(m.get('vkgeov'))}",
              f"v_th k v_th / v_th v_th: {_fmt(m.get('vthkvth_over_vthvth'))}",
              f"Delta (Eq. 18): {_fmt(m['delta'])}  k_micro (35): {_fmt(m['k_micro'])}  "
              f"k_micro (36): {_fmt(m.get('k_micro_nkn'))}  k_macro (34): {_fmt(m['k_macro'])}",
              "overlap of v with nontrivial null modes: "
              + (" ".join(f"{o:.3f}" for o in m["null_overlaps"]) if m.get("null_overlaps") else "none"),
              f"wall time: {rep['wall_time']:.3f} s on {rep['ranks']} rank(s)"]
    return "\n".join(lines)


def _check_export_target(path: str) -> None:
    d = os.path.dirname(os.path.abspath(path)) or "."
    if not os.path.isdir(d):
        raise AnalyzeError(f"--export {path}: the folder {d} does not exist")
    if not os.access(d, os.W_OK):
        raise AnalyzeError(f"--export {path}: the folder {d} is not writable")
    if os.path.isdir(path):
        raise AnalyzeError(f"--export {path}: is a folder")


def run_analyze(args) -> int:
    """Entry point of ``granfail analyze`` (``args`` from the parser of :func:`register`)."""
    rank = 0
    try:
        rank = _rank()
        rep = _run(args)
    except AnalyzeError as e:
        if rank == 0:
            print(f"granfail analyze: error: {e}", file=sys.stderr)
        return 2
    except Exception as e:  # noqa: BLE001 - solver failures and unreadable files end the command cleanly
        if isinstance(e, (PinvError, RunFileError, SpectrumError, ParameterError, ValueError)):
            if rank == 0:
                print(f"granfail analyze: error: {type(e).__name__}: {e}", file=sys.stderr)
            return 2
        raise
    if rank == 0:
        out = rep.to_dict()
        for line in null_dim_warnings(out):
            print(f"granfail analyze: warning: {line}", file=sys.stderr)
        if args.json:
            emit_json(args.json, out)
        if args.json != "-":
            print(_text(out))
        sys.stdout.flush()
    return 0


def _run(args) -> AnalyzeReport:
    if args.nsv < 1:
        raise AnalyzeError(f"--nsv {args.nsv}: must be a positive integer")
    if args.export:
        _check_export_target(args.export)
    if args.json not in (None, "-"):
        try:
            check_json_target(args.json)
        except JSONTargetError as e:
            raise AnalyzeError(str(e)) from None
    comm = _comm()
    with RunFile(args.run) as rf:
        params = rf.params
        state, t_snap, asked, (snap_name, snap_label) = select_snapshot(rf, args.at)
        eps, rate = snapshot_loading_rate(rf, params, t_snap)
    with warnings.catch_warnings():
        # unused options are turned into an error below, once, with all their names
        warnings.filterwarnings("ignore", message="PETSc option .* was not used")
        rep, stf = analyze_snapshot(state, params, rate, comm=comm, dense=args.dense, nsv=args.nsv,
                                    vectors=args.vectors)
    try:
        unused = _unused_project_options()
        if unused:
            raise AnalyzeError("option(s) " + ", ".join("-" + n for n in unused) + " were not used by any "
                               "solver of this analysis (misspelt, or not applicable with these settings)")
        rep.source = ReportSource(
            run=os.fspath(args.run), asked=asked if args.at != "trigger" else "trigger",
            trigger_time=asked if args.at == "trigger" else None, snapshot_time=t_snap,
            snapshot=snap_name, snapshot_label=snap_label, load_rate_nominal=eps, dense=bool(args.dense),
            ranks=comm.tompi4py().Get_size())
        if args.export:
            export_k(stf, args.export, comm)
            rep.exported = os.fspath(args.export)
    finally:
        stf.destroy()
    return rep
