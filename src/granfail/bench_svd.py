"""Benchmark: smallest singular triplets of DEM stiffness matrices, method by method.

For DEM packings of N grains (default N = 16 ... 65536) this times and checks
the smallest ``nsv`` (10) singular triplets of the mechanical stiffness k
(Eq. 16) with every method :mod:`granfail.spectrum` supports, dense LAPACK as
far as it is affordable, and scipy.sparse.linalg.svds (ARPACK, LOBPCG,
PROPACK) as peers; plus the time of one MUMPS LU factorisation of k and of
the assembly. Medians over ``--repeat`` runs are printed as a table and
written to JSON; a chart shows error against time (one marker per method)
and time against N.

Accuracy is judged against a reference: dense LAPACK where it ran, else the
default method's result (itself checked by its residuals). A run *fails*
when it raises, when its null dimension differs from the reference, when its
smallest nonzero values are off by more than ``--fail-rtol`` (1e-6)
relative, or when its residual exceeds 1e-6 sigma_max.

Packings: ``granfail.protocols.prepare`` with a *shortened* preparation
(``compress_time = 6, settle_time = 6`` instead of 10 and 40 up to
N = 16384; above, compression x N/16384 and settling x sqrt(N/16384), i.e.
24 and 12 at N = 65536; see :func:`bench_preparation`), because the full
protocol costs ~2e5 steps, i.e. ~1.5e10 grain-steps at N = 65536. The box
starts near its jammed size, so the network is load-bearing (2-7 % rattlers);
only the residual kinetic energy is higher (5e-4 ... 4e-2 instead of
~1e-20), which does not matter for timing the linear algebra. All contacts
stick right after preparation, so these k are symmetric (the nonsymmetric
case is covered by the tests). Packings are cached in ``scaling/cache/``
(granfail state files, ``.h5``; git-ignored).

Run as ``python scaling/bench_svd.py`` or ``granfail bench svd`` (both call
:func:`main`), e.g. ``--n-list 16,64,256 --repeat 3``. PETSc options after
``--`` go to the options database (``-- -granfail_svd_eps_monitor``).
Threads: BLAS is limited to one thread (``OPENBLAS_NUM_THREADS=1``) when the
variable is unset, so that "one core" means one core.
"""
from __future__ import annotations

import json
import math
import os
import resource
import statistics
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("SCIPY_USE_PROPACK", "1")  # svds(solver='propack') is opt-in

import numpy as np  # noqa: E402

__all__ = ["main", "BENCH_PREPARATION", "bench_preparation", "load_packing", "DEFAULT_N_LIST"]

DEFAULT_N_LIST = (16, 64, 256, 1024, 4096, 16384, 65536)
#: shortened preparation for benchmark packings (documented in the output); see bench_preparation
BENCH_PREPARATION = {"compress_time": 6.0, "settle_time": 6.0, "damping_rate": 1.0}


def bench_preparation(n: int) -> dict:
    """The shortened protocol for N grains; beyond N = 16384 (L = 32) the compression stage grows
    like N and the settling stage like L, because a larger box takes longer to close and to calm
    down. Measured at N = 65536: (6, 6) left a third of the grains as rattlers, (12, 6) a packing
    still moving (kinetic energy 2.7) with 143 floppy modes."""
    prep = dict(BENCH_PREPARATION)
    scale = max(1.0, n / 16384)
    prep["compress_time"] = BENCH_PREPARATION["compress_time"] * scale
    prep["settle_time"] = BENCH_PREPARATION["settle_time"] * math.sqrt(scale)
    return prep
ROOT = Path(__file__).resolve().parents[2]
DENSE_MAX_DOF = 3200          # dense LAPACK up to N = 1024 (~3000 DOF, ~10 s on one core)
SCIPY_MAX_DOF = 3200          # the svds peers fail from N ~ 64 on; beyond ~1024 they only burn time
NAIVE_MAX_DOF = 13000         # naive SLEPc runs are capped by a time limit; beyond N ~ 4096 they cannot win
NAIVE_TIME_LIMIT = 20.0
SLOW_RUN = 5.0                # seconds; a run slower than this is not repeated


# --------------------------------------------------------------------------- packings

def _cache_path(cache_dir: Path, n: int, seed: int) -> Path:
    tag = "_".join(f"{k}{v:g}" for k, v in bench_preparation(n).items())
    return cache_dir / f"packing_n{n}_seed{seed}_{tag}.h5"


def load_packing(n: int, seed: int, cache_dir: Path | None, log=print):
    """The benchmark packing of n grains (prepared once, then read from the
    cache; ``cache_dir`` None prepares it every time)."""
    from .params import SceneParams
    from .protocols import PreparationProtocol, prepare
    from .recording import load_state, save_state

    path = _cache_path(cache_dir, n, seed) if cache_dir is not None else None
    params = SceneParams(n=n, seed=seed)
    if path is not None and path.exists():
        state, attrs = load_state(str(path), with_attrs=True)
        return state, params, {"cached": True, "prep_time": float(attrs["prep_time"]), "path": str(path),
                               "protocol": bench_preparation(n), "kinetic_energy": float(attrs["ke"])}
    log(f"# preparing N={n} (seed {seed}, shortened protocol {bench_preparation(n)}) ...")
    t0 = time.perf_counter()
    state, report = prepare(params, PreparationProtocol(**bench_preparation(n)))
    prep = time.perf_counter() - t0
    if path is not None:
        cache_dir.mkdir(parents=True, exist_ok=True)
        save_state(str(path), state, prep_time=prep, ke=report.ke_after_settling)
    log(f"# prepared N={n} in {prep:.1f} s (kinetic energy {report.ke_after_settling:.2e})"
        + (f", cached in {path}" if path is not None else ""))
    return state, params, {"cached": False, "prep_time": prep, "path": str(path) if path else None,
                           "protocol": bench_preparation(n),
                           "kinetic_energy": float(report.ke_after_settling)}


# --------------------------------------------------------------------------- one method on one matrix

def _scipy_svds(a_csr, nsv, solver, smax_ref):
    """scipy.sparse.linalg.svds('SM') as a peer, wrapped into a SpectrumResult-like dict."""
    import scipy.sparse.linalg as sla

    t0 = time.perf_counter()
    kw = {"maxiter": 2000} if solver in ("arpack", "propack") else {"maxiter": 200}
    with _quiet_stderr():  # PROPACK's f2py wrapper prints a warning per call-back
        u, s, vt = sla.svds(a_csr, k=nsv, which="SM", solver=solver, random_state=np.random.default_rng(0), **kw)
    wall = time.perf_counter() - t0
    order = np.argsort(s)
    s, u, v = s[order], u[:, order], vt.T[:, order]
    res = np.column_stack([np.linalg.norm(a_csr @ v - u * s, axis=0), np.linalg.norm(a_csr.T @ u - v * s, axis=0)])
    return {"values": s, "residual": float(res.max()), "wall_time": wall, "iterations": None, "null_dim_mumps": None,
            "solver": f"scipy.sparse.linalg.svds(which='SM', solver='{solver}')"}


class _quiet_stderr:
    """Silence file descriptor 2 (C/Fortran writes bypass sys.stderr)."""

    def __enter__(self):
        sys.stderr.flush()
        self.saved = os.dup(2)
        self.null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(self.null, 2)

    def __exit__(self, *exc):
        os.dup2(self.saved, 2)
        os.close(self.saved)
        os.close(self.null)


def _in_child(fn, args, limit):
    """fn(*args) in a forked child, killed after ``limit`` seconds (PROPACK can hang for minutes).

    Only for pure numpy/scipy work: the child never touches PETSc or MPI.
    """
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)

    def target():
        try:
            child.send(("ok", fn(*args)))
        except BaseException as exc:  # noqa: BLE001 - reported to the parent
            child.send(("error", f"{type(exc).__name__}: {exc}"))
        finally:
            os._exit(0)

    proc = ctx.Process(target=target)
    proc.start()
    ready = parent.poll(limit)
    if not ready:
        proc.kill()
        proc.join()
        raise TimeoutError(f"stopped after the time limit of {limit:g} s")
    status, payload = parent.recv()
    proc.join()
    if status != "ok":
        raise RuntimeError(payload)
    return payload


def _run_method(name, A, a_csr, nsv, time_limit):
    from .spectrum import dense_singular_triplets, smallest_singular_triplets

    if name == "dense":
        r = dense_singular_triplets(a_csr.toarray(), nsv)
    elif name.startswith("scipy_"):
        return _in_child(_scipy_svds, (a_csr, nsv, name[len("scipy_"):], None), time_limit)
    else:
        # naive iterative methods: a generous iteration cap, stopped by the time limit where SLEPc allows
        naive = name.startswith("svd_")
        params = {"svd_max_it": 10 ** 6} if name in ("svd_lanczos", "svd_trlanczos") else None
        r = smallest_singular_triplets(A, nsv, method=name, time_limit=time_limit if naive else 0.0,
                                       parameters=params, mumps_check=not naive)
    return {"values": r.values, "residual": r.max_residual, "wall_time": r.wall_time, "iterations": r.n_iterations,
            "null_dim_mumps": r.null_dim_mumps, "solver": r.solver, "timings": r.timings, "grown": r.grown}


def _assess(out, ref, smax, null_rtol, fail_rtol):
    """Null dimension, relative error of the smallest nonzero values vs the reference, and a verdict."""
    vals = np.asarray(out["values"])
    null = int(np.count_nonzero(vals < null_rtol * smax))
    ref_vals = np.asarray(ref["values"])
    ref_null = int(np.count_nonzero(ref_vals < null_rtol * smax))
    m = min(len(vals), len(ref_vals))
    nz = slice(ref_null, m)
    err = float(np.max(np.abs(vals[nz] - ref_vals[nz]) / ref_vals[nz])) if m > ref_null and null == ref_null else None
    problems = []
    if null != ref_null:
        problems.append(f"null {null} != {ref_null}")
    if err is not None and err > fail_rtol:
        problems.append(f"values off by {err:.1e}")
    if out["residual"] > 1e-6 * smax:
        problems.append(f"residual {out['residual'] / smax:.1e} sigma_max")
    return null, err, problems


# --------------------------------------------------------------------------- driver

def _methods_for(dofs: int, selected):
    from .spectrum import METHODS

    names = ["dense"] + list(METHODS) + ["scipy_arpack", "scipy_lobpcg", "scipy_propack"]
    out = []
    for name in names:
        if selected and name not in selected:
            continue
        if name == "dense" and dofs > DENSE_MAX_DOF:
            continue
        if name.startswith("scipy_") and dofs > SCIPY_MAX_DOF:
            continue
        if (name.startswith("svd_")) and dofs > NAIVE_MAX_DOF:
            continue
        if name == "cyclic_sinvert" and dofs > 60000:
            continue
        out.append(name)
    return out


def _parse(argv):
    from .cli import _Parser, int_list, name_list
    p = _Parser(prog="granfail bench svd", description=__doc__.split("\n\n")[0])
    p.add_argument("--n-list", type=int_list, default=list(DEFAULT_N_LIST),
                   help="comma-separated packing sizes N (default " + ",".join(map(str, DEFAULT_N_LIST)) + ")")
    p.add_argument("--repeat", type=int, default=3, help="runs per method and N; medians are reported (default 3)")
    p.add_argument("--repeat-large", type=int, default=1,
                   help="runs per method for N >= 16384 (default 1: keeps the shared machine free)")
    p.add_argument("--nsv", type=int, default=10, help="number of smallest triplets (default 10)")
    p.add_argument("--seed", type=int, default=1, help="packing seed (default 1)")
    p.add_argument("--methods", type=name_list, default=[], help="comma-separated subset of methods (default: all)")
    p.add_argument("--time-limit", type=float, default=NAIVE_TIME_LIMIT,
                   help="seconds after which an iterative SLEPc method is stopped (default %(default)s)")
    p.add_argument("--fail-rtol", type=float, default=1e-6,
                   help="relative error of the smallest nonzero values above which a run fails")
    p.add_argument("--json", metavar="PATH|-", help="write the results as JSON to PATH ('-': stdout)")
    p.add_argument("--chart", metavar="PNG", help="draw the error-against-time chart to PNG")
    p.add_argument("--chart-only", metavar="JSON", help="only redraw the chart (--chart) from an existing JSON file")
    p.add_argument("--cache-dir", default=os.path.join("scaling", "cache"),
                   help="prepared packings cache (default scaling/cache; '' disables)")
    args = p.parse_args(argv)
    if any(n < 2 for n in args.n_list):
        p.error("--n-list: every N must be >= 2")
    if args.repeat < 1 or args.repeat_large < 1 or args.nsv < 1:
        p.error("--repeat, --repeat-large and --nsv must be >= 1")
    if args.chart_only and not args.chart:
        p.error("--chart-only needs --chart PNG")
    from .spectrum import METHODS

    known = {"dense", *METHODS, "scipy_arpack", "scipy_lobpcg", "scipy_propack"}
    bad = [m for m in args.methods if m not in known]
    if bad:
        p.error(f"--methods: unknown {', '.join(bad)}; known: {', '.join(sorted(known))}")
    from .jsonio import check_json_target
    check_json_target(args.json)
    return args


def main(argv=None) -> int:
    """Run the benchmark; ``argv`` are its options (PETSc options, under
    -granfail_, were taken by ``granfail bench svd`` and put in the database)."""
    args = _parse(sys.argv[1:] if argv is None else list(argv))
    if args.chart_only:
        doc = json.loads(Path(args.chart_only).read_text())
        _chart(doc["sizes"], Path(args.chart))
        print(f"# chart written to {args.chart}")
        return 0
    from . import _petsc
    PETSc = _petsc.PETSc
    petsc_args = {k: v for k, v in PETSc.Options().getAll().items() if k.startswith(_petsc.PROJECT_PREFIX)}
    from .contacts import contact_network
    from .spectrum import DEFAULT_METHOD, NULL_RTOL, SpectrumError, mumps_null_pivots, sigma_max_estimate
    from .stiffness import assemble

    cache = Path(args.cache_dir) if args.cache_dir else None
    rows, per_n = [], []
    log = lambda *a: print(*a, flush=True, file=sys.stderr if args.json == "-" else sys.stdout)  # noqa: E731
    log(f"# bench svd: smallest {args.nsv} singular triplets of k; packings prepared with "
        f"PreparationProtocol({', '.join(f'{k}={v:g}' for k, v in BENCH_PREPARATION.items())}) (shortened; "
        f"above N=16384 compress_time x N/16384, settle_time x sqrt(N/16384)), "
        f"seed {args.seed}; BLAS threads {os.environ.get('OPENBLAS_NUM_THREADS')}")
    for n in args.n_list:
        state, params, pinfo = load_packing(n, args.seed, cache, log)
        net = contact_network(state)
        reps = args.repeat if n < 16384 else args.repeat_large
        t_asm = []
        for _ in range(reps):
            stiff = assemble(net, params.contact, comm=PETSc.COMM_SELF, geometric=False)
            t_asm.append(stiff.assembly_time)
            if len(t_asm) < reps:
                stiff.destroy()
        A, a_csr = stiff.k, stiff.k_csr
        dofs = a_csr.shape[0]
        t_lu = []
        for _ in range(reps):
            timer = type("T", (), {"t": {}})()
            null_lu = mumps_null_pivots(A, 1e-8, "granfail_svd_", timer)
            t_lu.append(timer.t["mumps_lu"])
        factor_mb = timer.t["factor_entries"] * 8 / 2 ** 20
        smax = sigma_max_estimate(A, 60)
        entry = {"n": n, "dofs": dofs, "nnz": int(a_csr.nnz), "rattlers": stiff.n_rattlers,
                 "assembly_time": statistics.median(t_asm), "lu_time": statistics.median(t_lu),
                 "mumps_null_pivots": null_lu, "sigma_max": smax, "preparation": pinfo, "methods": {}}
        log(f"# N={n}: {dofs} DOF, nnz {a_csr.nnz}, {stiff.n_rattlers} rattlers; assembly "
            f"{entry['assembly_time']:.3g} s, one MUMPS LU of k {entry['lu_time']:.3g} s "
            f"({factor_mb:.0f} MB of factors)")
        results = {}
        for name in _methods_for(dofs, args.methods):
            runs, error, t_fail = [], None, None
            for _ in range(reps):
                t_try = time.perf_counter()
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")  # the svds peers warn on every non-convergence
                        runs.append(_run_method(name, A, a_csr, args.nsv, args.time_limit))
                    if runs[-1]["wall_time"] > SLOW_RUN:
                        break  # slow runs are not repeated (the machine is shared)
                except (SpectrumError, Exception) as exc:  # a failing peer is a result, not a crash
                    error = f"{type(exc).__name__}: {str(exc).splitlines()[0][:160]}"
                    t_fail = time.perf_counter() - t_try
                    break
            if error is not None and not runs:
                results[name] = {"status": "error", "error": error, "time_to_failure": t_fail}
                continue
            med = sorted(runs, key=lambda r: r["wall_time"])[len(runs) // 2]
            med["wall_time_median"] = statistics.median(r["wall_time"] for r in runs)
            results[name] = med
        # reference: LAPACK where it ran, else the default method (checked by its residuals), else lu_pinv
        ref_name = next((m for m in ("dense", DEFAULT_METHOD, "lu_pinv", "cross_sinvert")
                         if "values" in results.get(m, {})), "dense")
        ref = results.get(ref_name, {})
        for name, r in results.items():
            rec = {"method": name, "n": n, "dofs": dofs}
            if "values" not in r:
                rec.update(status="FAIL", error=r["error"], time=None, time_to_failure=r["time_to_failure"],
                           null_dim=None, error_rel=None)
            else:
                null, err, problems = _assess(r, ref, smax, NULL_RTOL, args.fail_rtol) if "values" in ref \
                    else (None, None, ["no reference"])
                rec.update(time=r["wall_time_median"], null_dim=null, error_rel=err,
                           residual_rel=r["residual"] / smax, iterations=r.get("iterations"),
                           null_dim_mumps=r.get("null_dim_mumps"), solver=r["solver"],
                           timings=r.get("timings"), grown=r.get("grown"),
                           values=[float(x) for x in r["values"]],
                           status="ok" if not problems else "FAIL", problems=problems,
                           reference=ref_name if name != ref_name else "self")
            rows.append(rec)
            entry["methods"][name] = rec
        entry["lu_factor_mb"] = factor_mb
        entry["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # process peak so far
        per_n.append(entry)
        _print_rows([rw for rw in rows if rw["n"] == n], log)
        log(f"# peak memory of the process so far: {entry['peak_rss_mb']:.0f} MB")
        stiff.destroy()
    doc = {"benchmark": "svd", "nsv": args.nsv, "seed": args.seed, "preparation": dict(BENCH_PREPARATION),
           "null_rtol": NULL_RTOL, "fail_rtol": args.fail_rtol, "repeat": args.repeat,
           "repeat_large": args.repeat_large, "petsc": ".".join(map(str, PETSc.Sys.getVersion())),
           "threads": os.environ.get("OPENBLAS_NUM_THREADS"), "host_cpus": os.cpu_count(),
           "petsc_options": petsc_args, "sizes": per_n}
    if args.json:
        from .jsonio import emit_json
        emit_json(args.json, json.loads(json.dumps(doc, default=_jsonable)))
        if args.json != "-":
            log(f"# JSON written to {args.json}")
    if args.chart:
        _chart(per_n, Path(args.chart))
        log(f"# chart written to {args.chart}")
    return 0


def _jsonable(x):
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def _print_rows(rows, log):
    log(f"{'N':>6} {'DOF':>7} {'method':<20} {'time/s':>9} {'null':>5} {'err(rel)':>9} {'resid':>9}  status"
        "   [time in () = until the failure]")
    for r in rows:
        t = f"{r['time']:.3g}" if r.get("time") is not None else (
            f"({r['time_to_failure']:.3g})" if r.get("time_to_failure") is not None else "-")
        nd = "-" if r.get("null_dim") is None else str(r["null_dim"])
        er = "-" if r.get("error_rel") is None else f"{r['error_rel']:.1e}"
        rs = "-" if r.get("residual_rel") is None else f"{r['residual_rel']:.1e}"
        why = r.get("error") or "; ".join(r.get("problems", []))
        log(f"{r['n']:>6} {r['dofs']:>7} {r['method']:<20} {t:>9} {nd:>5} {er:>9} {rs:>9}  {r['status']}"
            + (f" ({why})" if why else ""))


def _chart(per_n, path: Path):
    """Left: error vs time, one marker per method, all N (failed runs hollow, placed at error 1 and
    at their time to failure; the reference itself is left out). Right: time vs N."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 5.2))
    names = sorted({m for e in per_n for m in e["methods"]})
    markers = dict(zip(names, "osD^v<>pP*Xhd8"))
    colours = {m: plt.cm.tab20(i % 20) for i, m in enumerate(names)}
    floor = 1e-16
    for name in names:
        ok_t, ok_e, bad_t, bad_e, tn, tt = [], [], [], [], [], []
        for e in per_n:
            r = e["methods"].get(name)
            if r is None:
                continue
            if r["status"] == "ok":
                tn.append(e["n"])
                tt.append(r["time"])
                if r.get("reference") != "self":
                    ok_t.append(r["time"])
                    ok_e.append(max(r["error_rel"] or 0.0, floor))
            else:
                t = r.get("time") if r.get("time") is not None else r.get("time_to_failure")
                if t is not None:
                    bad_t.append(t)
                    bad_e.append(1.0 if r.get("error_rel") is None else max(r["error_rel"], floor))
        mk, col = markers.get(name, "o"), colours[name]
        ax1.scatter(ok_t, ok_e, marker=mk, color=col, label=name)
        ax1.scatter(bad_t, bad_e, marker=mk, facecolors="none", edgecolors=col)
        if tn:
            ax2.plot(tn, tt, marker=mk, color=col, label=name)
    ns = [e["n"] for e in per_n]
    ax2.plot(ns, [e["lu_time"] for e in per_n], "k--", label="one MUMPS LU of k")
    ax2.plot(ns, [e["assembly_time"] for e in per_n], "k:", label="assembly of k")
    ax1.set(xscale="log", yscale="log", xlabel="wall time / s", ylabel="max rel. error of smallest nonzero sigma",
            title="speed vs accuracy, all N (hollow: failed, at 1 if no answer or wrong null count;\n"
                  "exact agreement plotted at 1e-16)")
    ax2.set(xscale="log", yscale="log", xlabel="N (grains)", ylabel="wall time / s", title="time vs N (runs that passed)")
    ax1.legend(fontsize=7)
    ax2.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
