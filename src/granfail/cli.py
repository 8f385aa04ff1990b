"""The ``granfail`` command: ``run``, ``resume``, ``analyze``, ``bench``.

Arguments that start with ``-granfail_`` (or any other single-dash PETSc
option) are left for the PETSc options database, as in the slepc4py demos:
``granfail analyze run.h5 --at trigger -granfail_svd_eps_monitor``.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time

__all__ = ["main"]


class CLIError(Exception):
    """An error to report to the user as one line, with a non-zero exit."""


def _split_petsc_args(argv):
    """Separate PETSc-style options (-name [value]) from argparse ones (--name)."""
    ours, petsc = [], []
    it = list(argv)
    k = 0
    while k < len(it):
        a = it[k]
        if a.startswith("-") and not a.startswith("--") and len(a) > 2 and not _is_number(a):
            petsc.append(a)
            if k + 1 < len(it) and (not it[k + 1].startswith("-") or _is_number(it[k + 1])):
                petsc.append(it[k + 1])
                k += 1
        else:
            ours.append(a)
        k += 1
    return ours, petsc


def _is_number(s):
    try:
        float(s)
        return True
    except ValueError:
        return False


def _parse_value(v: str):
    for conv in (int, float):
        try:
            return conv(v)
        except ValueError:
            pass
    if v.lower() in ("true", "false"):
        return v.lower() == "true"
    if v.lower() in ("none", "null"):
        return None
    return v


def _load_config(path):
    if path is None:
        return {}
    if not os.path.exists(path):
        raise CLIError(f"--config {path}: no such file")
    with open(path, "rb") as fh:
        if path.endswith(".json"):
            return json.load(fh)
        import tomllib
        return tomllib.load(fh)


def _check_out_dir(out: str, overwrite: bool) -> None:
    """Fail before any computation if the output folder cannot take the run."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise CLIError(f"--out {out}: exists and is not a folder")
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as e:
        raise CLIError(f"--out {out}: cannot create the output folder ({e.strerror})") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise CLIError(f"--out {out}: the output folder is not writable")
    for name in ("run.h5", "summary.json"):
        p = os.path.join(out, name)
        if os.path.exists(p) and not overwrite:
            raise CLIError(f"--out {out}: {name} exists already (use --overwrite to replace it)")


def _write_json_atomic(path, obj):
    tmp = path + ".part"
    with open(tmp, "w") as fh:
        json.dump(obj, fh, indent=2, sort_keys=False)
        fh.write("\n")
    os.replace(tmp, path)


def _progress_bar(total, desc, unit):
    """A tqdm bar on a terminal, nothing otherwise."""
    if not sys.stderr.isatty():
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc=desc, unit=unit, leave=False, dynamic_ncols=True,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.0f} {unit} [{elapsed}<{remaining}]")


class _Terminated(Exception):
    pass


def cmd_run(args) -> int:
    from .params import ParameterError, from_mapping
    from .protocols import FailureCriterion, LoadingProtocol, PreparationProtocol, load, prepare
    from .recording import RunWriter

    cfg = _load_config(args.config)
    scene_cfg = dict(cfg.get("scene", {}))
    prep_cfg = dict(cfg.get("preparation", {}))
    load_cfg = dict(cfg.get("loading", {}))
    fail_cfg = dict(load_cfg.pop("failure", {}) or {})
    extra = set(cfg) - {"scene", "preparation", "loading"}
    if extra:
        raise CLIError(f"--config: unknown section(s) {', '.join(sorted(extra))} "
                       "(expected scene, preparation, loading)")
    for item in args.set or []:
        if "=" not in item:
            raise CLIError(f"--set {item!r}: expected section.key=value, e.g. loading.t_max=2000")
        key, val = item.split("=", 1)
        section, _, name = key.partition(".")
        target = {"scene": scene_cfg, "preparation": prep_cfg, "loading": load_cfg, "failure": fail_cfg}.get(section)
        if target is None or not name:
            raise CLIError(f"--set {item!r}: the key must start with scene., preparation., loading. or failure.")
        target[name] = _parse_value(val)
    scene_cfg["n"] = args.n
    scene_cfg["seed"] = args.seed
    if args.t_max is not None:
        load_cfg["t_max"] = args.t_max
    if args.tail is not None:
        load_cfg["tail"] = args.tail
    try:
        params = from_mapping(scene_cfg)
        prep_proto = PreparationProtocol(**prep_cfg)
        load_proto = LoadingProtocol(failure=FailureCriterion(**fail_cfg), **load_cfg)
    except TypeError as e:
        raise CLIError(f"unknown configuration key: {e}") from None
    except ParameterError as e:
        raise CLIError(str(e)) from None
    _check_out_dir(args.out, args.overwrite)
    run_path = os.path.join(args.out, "run.h5")
    t_wall = time.perf_counter()

    def on_term(signum, frame):
        raise _Terminated()

    old = signal.signal(signal.SIGTERM, on_term)
    writer = RunWriter(run_path, params)
    complete = False
    try:
        if not args.quiet:
            print(f"granfail run: N={params.n} seed={params.seed} dt={params.time_step:.4g} "
                  f"L={params.box_length:.4g} f0={params.f0:.4g}", file=sys.stderr)
        bar = None if args.quiet else _progress_bar(prep_proto.compress_time + prep_proto.settle_time,
                                                    "prepare", "t")
        dt = params.time_step
        state, report = prepare(params, prep_proto,
                                progress=(lambda k: bar.update(k * dt)) if bar else None)
        if bar:
            bar.close()
        writer.set_attrs(preparation=report.to_dict(), loading=load_proto.to_dict())
        if not args.quiet:
            if not report.jammed:
                print(f"warning: the box was still shrinking after {report.compress_time_used:.1f} time units "
                      "of compression; raise preparation.max_compress_time", file=sys.stderr)
            print(f"prepared: KE after compression {report.ke_after_compression:.3e}, after settling "
                  f"{report.ke_after_settling:.3e}, box {report.box[0]:.4f} x {report.box[1]:.4f}, "
                  f"{report.n_contacts} contacts", file=sys.stderr)
        bar = None if args.quiet else _progress_bar(load_proto.t_max, "load", "t")
        last = [0.0]

        def prog(t):
            bar.update(t - last[0])
            last[0] = t

        result = load(state, params, load_proto, recorder=writer, progress=prog if bar else None)
        if bar:
            bar.close()
        complete = True
    except _Terminated:
        path = writer.close(complete=False)
        print(f"granfail run: terminated; partial run kept in {path}", file=sys.stderr)
        return 143
    finally:
        signal.signal(signal.SIGTERM, old)
        if writer._f is not None:
            writer.close(complete=complete)
    summary = {
        "n": params.n, "seed": params.seed, "dt": params.time_step,
        "box_length": params.box_length, "f0": params.f0,
        "loading_rate": load_proto.loading_rate(params),
        "ke_after_compression": report.ke_after_compression,
        "ke_after_settling": report.ke_after_settling,
        "prepared_box": list(report.box),
        "compress_time_used": report.compress_time_used,
        "jammed": report.jammed,
        "failure_detected": result.failure_detected,
        "failure_time": result.failure_time,
        "R_failure": result.failure_R,
        "stopped_because": result.stopped_because,
        "events": len(result.events),
        "steps": report.steps + result.steps,
        "wall_time": time.perf_counter() - t_wall,
        "run_file": "run.h5",
    }
    _write_json_atomic(os.path.join(args.out, "summary.json"), summary)
    print(json.dumps(summary, indent=2))
    return 0


def cmd_resume(args) -> int:
    """Continue the loading of a run (complete or a .part left by a kill) from
    one of its snapshots; the continuation is bitwise the original trajectory."""
    from .protocols import FailureCriterion, LoadingProtocol, load
    from .recording import RunFile, RunFileError, RunWriter

    try:
        rf = RunFile(args.run)
    except RunFileError as e:
        raise CLIError(str(e)) from None
    with rf:
        info = rf.snapshot_info()
        if not info:
            raise CLIError(f"{args.run}: the run has no snapshot to resume from")
        names = [n for n, *_ in info]
        name = names[-1] if args.snapshot == "latest" else args.snapshot
        if name not in names:
            raise CLIError(f"--snapshot {name}: not in {args.run} (has {', '.join(names)})")
        params = rf.params
        attrs = rf.attrs
        lp = json.loads(attrs["loading"])
        lp["failure"] = FailureCriterion(**lp.get("failure", {}))
        proto = LoadingProtocol(**lp)
        state = rf.snapshot(name)
        t_start = rf.t_start
        ref_box = tuple(attrs["reference_box"])
    _check_out_dir(args.out, args.overwrite)
    writer = RunWriter(os.path.join(args.out, "run.h5"), params)
    ok = False
    try:
        writer.set_attrs(preparation=json.loads(attrs.get("preparation", "{}")), loading=proto.to_dict(),
                         resumed_from=f"{os.path.abspath(args.run)}:{name}")
        writer.set_reference(t_start, ref_box)
        result = load(state, params, proto, recorder=writer, t_start=t_start)
        ok = True
    finally:
        writer.close(complete=ok)
    summary = {"n": params.n, "seed": params.seed, "resumed_from": f"{args.run}:{name}",
               "failure_detected": result.failure_detected, "failure_time": result.failure_time,
               "R_failure": result.failure_R, "stopped_because": result.stopped_because,
               "events": len(result.events), "steps": result.steps, "wall_time": result.wall_time,
               "run_file": "run.h5"}
    _write_json_atomic(os.path.join(args.out, "summary.json"), summary)
    print(json.dumps(summary, indent=2))
    return 0


def cmd_bench(args) -> int:
    if args.what == "dem":
        from .bench_dem import main as bench_main
    else:
        try:
            from .bench_svd import main as bench_main
        except ImportError as e:
            raise CLIError(f"bench svd is not available: {e}") from None
    return bench_main(args.rest)


def build_parser():
    p = argparse.ArgumentParser(prog="granfail", description="What triggers failure in frictional granular "
                                "packings: a 2D DEM in a biaxial box, and the stiffness-matrix analysis of its "
                                "packings with PETSc/SLEPc (Welker & McNamara, PRE 79, 061305).")
    from . import __version__
    p.add_argument("--version", action="version", version=f"granfail {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="prepare a packing and load it until failure",
                       description="Prepare (Sec. II D) and load (Sec. II E) one packing; writes DIR/run.h5 "
                                   "and DIR/summary.json.")
    r.add_argument("--n", type=int, default=16, help="number of grains (default 16)")
    r.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    r.add_argument("--out", default="runs/run", help="output folder (default runs/run)")
    r.add_argument("--config", help="TOML or JSON file with [scene], [preparation], [loading], [loading.failure]")
    r.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override one setting, e.g. --set loading.t_max=2000 --set scene.mu=0.5")
    r.add_argument("--t-max", type=float, help="longest loading time")
    r.add_argument("--tail", type=float, help="loading time kept after a detected failure")
    r.add_argument("--overwrite", action="store_true", help="replace an existing run in --out")
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.set_defaults(func=cmd_run)

    rs = sub.add_parser("resume", help="continue a run's loading from one of its snapshots",
                        description=cmd_resume.__doc__)
    rs.add_argument("run", help="run file (run.h5, or run.h5.part of an interrupted run)")
    rs.add_argument("--snapshot", default="latest", help="snapshot name (see the run file), default latest")
    rs.add_argument("--out", required=True, help="output folder of the continuation")
    rs.add_argument("--overwrite", action="store_true")
    rs.set_defaults(func=cmd_resume)

    from . import analyze
    analyze.register(sub)

    b = sub.add_parser("bench", help="benchmarks: dem (stepping speed) or svd (singular triplets)")
    b.add_argument("what", choices=["dem", "svd"])
    b.add_argument("rest", nargs=argparse.REMAINDER, help="options of the benchmark (see granfail bench dem --help)")
    b.set_defaults(func=cmd_bench)
    return p


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "bench":
        ours, petsc = argv, []
    else:
        ours, petsc = _split_petsc_args(argv)
    if petsc:
        from . import _petsc  # noqa: F401  (sets PETSC_DIR; imports petsc4py lazily)
        _petsc.init(["granfail"] + petsc)
    parser = build_parser()
    args = parser.parse_args(ours)
    from .params import ParameterError
    try:
        return int(args.func(args) or 0)
    except CLIError as e:
        print(f"granfail {args.command}: error: {e}", file=sys.stderr)
        return 2
    except ParameterError as e:
        print(f"granfail {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
