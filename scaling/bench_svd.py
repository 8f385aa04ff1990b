"""Benchmark: smallest singular triplets of DEM stiffness matrices, method by method.

    .venv/bin/python scaling/bench_svd.py [--n-list 16,256,4096,16384,65536]
        [--kinds prepared,near_failure,many_null] [--methods auto,cross_sinvert] [--repeat 3]
        [--slow-run S] [--json PATH|-] [--chart PNG] [--cache DIR] [--blas CORETYPE]
        [-granfail_svd_... PETSc options]

For each N and each kind of packing (:func:`granfail.study.packings.benchmark_packing`:
``prepared``, every contact sticking, k symmetric; ``near_failure``, a loaded
packing just before failure with many sliding contacts, k nonsymmetric;
``many_null``, the latter with every contact of 12 grains sliding, so the
null dimension exceeds the 10 triplets asked for) it times the ``--nsv``
smallest singular triplets of k with every method of
:mod:`granfail.spectrum`, dense LAPACK where affordable and scipy's svds
peers at small N; beside them one MUMPS LU of the same k (with null-pivot
detection, the reference cost), the assembly, and sigma_max to 1e-10
relative (:func:`granfail.linalg.sigma_max.sigma_max`).

Accuracy: against dense LAPACK where it ran, else against the default
method. A run *fails* when it raises (no convergence, a check of its own),
when its null dimension (values below ``NULL_RTOL sigma_max``) differs from
the reference, when its smallest nonzero values are off by more than
``--fail-rtol`` relative, or when its residual exceeds 1e-6 sigma_max.
Memory: the peak resident set of the process during the run minus the
resident set before it (Linux: the peak is reset through
/proc/self/clear_refs before each run), beside the LU factors' own storage
(MUMPS INFOG(29) entries x 8 bytes) and MUMPS's own memory (INFOG(22)).

Under ``mpirun -n 2`` the matrices are distributed; only the PETSc methods
run, rank 0 writes. ``--compare JSON`` checks the null dimension and the
values of each (N, kind, method) against an earlier (e.g. one-rank) result,
to 1e-10 sigma_max.

Results go to scaling/results/ (svd.json, svd_error_vs_time.png) unless
``--json``/``--chart`` say otherwise. BLAS threads: whatever the
environment says (the Makefile's ``bench`` sets OPENBLAS_NUM_THREADS=1);
``--blas CORETYPE`` re-runs the script with OPENBLAS_CORETYPE set.
"""
from __future__ import annotations

import json
import os
import statistics
import sys
import time
import warnings
from pathlib import Path

from provenance import provenance

HERE = Path(__file__).resolve().parent
DEFAULT_N_LIST = (16, 256, 4096, 16384, 65536)
KINDS = ("prepared", "near_failure", "many_null")
PEERS = ("scipy_arpack", "scipy_lobpcg", "scipy_propack")
DENSE_MAX_DOF = 3200          # dense LAPACK up to N ~ 1024
SCIPY_MAX_DOF = 3200          # the svds peers fail from N ~ 64 on; beyond ~1024 they only burn time
NAIVE_MAX_DOF = 3200          # naive SLEPc methods fail or take the time limit from N ~ 256 on
CYCLIC_MAX_DOF = 60000
NAIVE_TIME_LIMIT = 10.0
SLOW_RUN = 5.0                # seconds; a run slower than this is not repeated
MANY_NULL_MIN_N = 256


# --------------------------------------------------------------------------- memory (Linux)

def _rss_mb(key="VmRSS"):
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def _reset_peak():
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


class _Memory:
    """Peak resident memory of a block, above the resident memory before it."""

    def __enter__(self):
        self.ok = _reset_peak()
        self.before = _rss_mb()
        return self

    def __exit__(self, *exc):
        peak = _rss_mb("VmHWM") if self.ok else None
        self.peak_mb = peak
        self.extra_mb = None if peak is None or self.before is None else max(peak - self.before, 0.0)


# --------------------------------------------------------------------------- one LU, the reference cost

def one_lu(A, reps):
    """Median time of a MUMPS LU of A (ICNTL(24) = 1: null pivots allowed; ICNTL(7) the ordering of the
    methods, granfail.linalg.blocks.MUMPS_ORDERING), its factor entries
    (INFOG(29)), MUMPS's memory (INFOG(22), MB, all ranks) and null-pivot count (INFOG(28))."""
    from granfail.linalg import runtime
    from granfail.linalg.blocks import mumps_setup
    PETSc = runtime.PETSc
    times, info = [], {}
    for _ in range(reps):
        ksp = PETSc.KSP().create(A.getComm())
        try:
            ksp.setOperators(A)
            ksp.setType(PETSc.KSP.Type.PREONLY)
            ksp.setOptionsPrefix("granfail_bench_lu_")
            pc = ksp.getPC()
            pc.setType(PETSc.PC.Type.LU)
            pc.setFactorSolverType("mumps")
            pc.setFactorSetUpSolverType()
            F = pc.getFactorMatrix()
            F.setOptionsPrefix("granfail_bench_lu_")
            F.setMumpsIcntl(24, 1)
            F.setMumpsCntl(3, 1e-8)
            ksp.setFromOptions()
            with _Memory() as mem:
                t0 = time.perf_counter()
                mumps_setup(ksp)  # the ordering the methods' own factorisations use
                times.append(time.perf_counter() - t0)
            entries = int(F.getMumpsInfog(29))
            entries = -entries * 1e6 if entries < 0 else entries
            # RINFOG(3): the flops of the elimination, the yardstick for the solver's dense work
            info = {"factor_mb": entries * 8 / 2 ** 20, "mumps_mb": float(F.getMumpsInfog(22)),
                    "lu_gflop": float(F.getMumpsRinfog(3)) / 1e9,
                    "null_pivots": int(F.getMumpsInfog(28)), "lu_extra_rss_mb": mem.extra_mb,
                    "lu_ordering": int(F.getMumpsInfog(7))}
        finally:
            from granfail.linalg.blocks import release
            F = pc = None  # the factor's handles first, then reset and destroy (granfail.linalg.blocks.release)
            release(ksp)
    return {"lu_time": statistics.median(times), "lu_times": times, **info}


# --------------------------------------------------------------------------- the methods

class _quiet_stderr:
    """Silence file descriptor 2 (C/Fortran writes bypass sys.stderr)."""

    def __enter__(self):
        sys.stderr.flush()
        self.saved, self.null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
        os.dup2(self.null, 2)

    def __exit__(self, *exc):
        os.dup2(self.saved, 2)
        os.close(self.saved)
        os.close(self.null)


def _scipy_svds(a_csr, nsv, solver):
    import numpy as np
    import scipy.sparse.linalg as sla

    t0 = time.perf_counter()
    kw = {"maxiter": 2000} if solver in ("arpack", "propack") else {"maxiter": 200}
    with _quiet_stderr():  # PROPACK's wrapper prints a warning per call-back
        u, s, vt = sla.svds(a_csr, k=nsv, which="SM", solver=solver, random_state=np.random.default_rng(0), **kw)
    wall = time.perf_counter() - t0
    order = np.argsort(s)
    s, u, v = s[order], u[:, order], vt.T[:, order]
    res = np.column_stack([np.linalg.norm(a_csr @ v - u * s, axis=0), np.linalg.norm(a_csr.T @ u - v * s, axis=0)])
    return {"values": s, "residual": float(res.max()), "wall_time": wall, "iterations": None,
            "solver": f"scipy.sparse.linalg.svds(which='SM', solver='{solver}')"}


def _in_child(fn, args, limit):
    """fn(*args) in a forked child killed after ``limit`` s (PROPACK can hang); numpy/scipy only, no PETSc."""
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
    if not parent.poll(limit):
        proc.kill()
        proc.join()
        raise TimeoutError(f"stopped after the time limit of {limit:g} s")
    status, payload = parent.recv()
    proc.join()
    if status != "ok":
        raise RuntimeError(payload)
    return payload


def run_method(name, A, a_csr, nsv, time_limit):
    from granfail.spectrum import dense_singular_triplets, smallest_singular_triplets

    if name == "dense":
        r = dense_singular_triplets(a_csr.toarray(), nsv)
    elif name.startswith("scipy_"):
        return _in_child(_scipy_svds, (a_csr, nsv, name[len("scipy_"):]), time_limit)
    else:
        naive = name.startswith("svd_")
        params = {"svd_max_it": 10 ** 6} if name in ("svd_lanczos", "svd_trlanczos") else None
        r = smallest_singular_triplets(A, nsv, method=name, time_limit=time_limit if naive else 0.0,
                                       parameters=params, mumps_check=not naive)
    return {"values": r.values, "residual": r.max_residual, "wall_time": r.wall_time, "iterations": r.n_iterations,
            "solver": r.solver, "own_null_dim": r.null_dim, "timings": r.timings, "grown": r.grown,
            "fallback": r.details.get("fallback") if hasattr(r, "details") else None}


def _failure_kind(error):
    """What a raised error says, without the hint the spectrum package appends ("run with ...")."""
    what = error.split("(run with")[0]
    if "residual" in what:
        return "residual check failed"
    if any(s in what for s in ("converged", "No convergence", "time limit", "stopped with reason")):
        return "no convergence"
    return "raised"


def methods_for(dofs, selected, ranks):
    from granfail.spectrum import DEFAULT_METHOD, METHODS

    names = ["dense", DEFAULT_METHOD] + [m for m in METHODS if m != DEFAULT_METHOD] + list(PEERS)
    out = []
    for name in names:
        if selected and name not in selected:
            continue
        if ranks > 1 and (name == "dense" or name.startswith("scipy_")):
            continue
        if (name == "dense" and dofs > DENSE_MAX_DOF) or (name.startswith("scipy_") and dofs > SCIPY_MAX_DOF) \
                or (name.startswith("svd_") and dofs > NAIVE_MAX_DOF) \
                or (name == "cyclic_sinvert" and dofs > CYCLIC_MAX_DOF):
            continue
        out.append(name)
    return out


def assess(out, ref, smax, null_rtol, fail_rtol):
    """Null dimension, max relative error of the smallest nonzero values against the reference, problems."""
    import numpy as np

    vals, ref_vals = np.asarray(out["values"]), np.asarray(ref["values"])
    null = int(np.count_nonzero(vals < null_rtol * smax))
    ref_null = int(np.count_nonzero(ref_vals < null_rtol * smax))
    m = min(len(vals), len(ref_vals))
    err = None
    if null == ref_null and m > ref_null:
        nz = slice(ref_null, m)
        err = float(np.max(np.abs(vals[nz] - ref_vals[nz]) / ref_vals[nz]))
    problems = []
    if null != ref_null:
        problems.append(f"wrong null dimension: {null} != {ref_null}")
    if err is not None and err > fail_rtol:
        problems.append(f"values off by {err:.1e}")
    if out["residual"] > 1e-6 * smax:
        problems.append(f"residual check failed: {out['residual'] / smax:.1e} sigma_max")
    return null, err, problems


# --------------------------------------------------------------------------- driver

def parse(argv):
    from granfail.cli.grammar import ArgumentParser, int_list, name_list
    from granfail.io.jsonio import check_json_target
    from granfail.spectrum import DEFAULT_METHOD, METHODS

    p = ArgumentParser(prog="scaling/bench_svd.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--n-list", type=int_list, default=list(DEFAULT_N_LIST),
                   help="comma-separated packing sizes N (default " + ",".join(map(str, DEFAULT_N_LIST)) + ")")
    p.add_argument("--kinds", type=name_list, default=list(KINDS),
                   help="comma-separated kinds of packing (default " + ",".join(KINDS) + ")")
    p.add_argument("--methods", type=name_list, default=[], help="comma-separated subset of methods (default: all)")
    p.add_argument("--repeat", type=int, default=3, help="runs per method below N = 16384; medians (default 3)")
    p.add_argument("--repeat-large", type=int, default=1, help="runs per method from N = 16384 on (default 1)")
    p.add_argument("--nsv", type=int, default=10, help="number of smallest triplets (default 10)")
    p.add_argument("--seed", type=int, default=1, help="packing seed (default 1)")
    p.add_argument("--time-limit", type=float, default=NAIVE_TIME_LIMIT,
                   help="seconds after which a naive SLEPc method or a scipy peer is stopped (default %(default)s)")
    p.add_argument("--slow-run", type=float, default=SLOW_RUN,
                   help="seconds; a method run slower than this is not repeated (default %(default)s)")
    p.add_argument("--fail-rtol", type=float, default=1e-6,
                   help="relative error of the smallest nonzero values above which a run fails (default 1e-6)")
    p.add_argument("--json", metavar="PATH|-", default=str(HERE / "results" / "svd.json"),
                   help="results as JSON to PATH ('-': stdout; default scaling/results/svd.json)")
    p.add_argument("--chart", metavar="PNG", default=None,
                   help="error-against-time chart (default: scaling/results/svd_error_vs_time.png with the "
                        "default --json, else none; 'none' for no chart)")
    p.add_argument("--chart-only", action="store_true", help="only redraw --chart from the existing --json file")
    p.add_argument("--append", action="store_true",
                   help="keep the cases of the existing --json file (those of the same N and kind are replaced)")
    p.add_argument("--compare", metavar="JSON", help="check null dimensions and values against this result")
    p.add_argument("--cache", default=str(HERE / "cache"), metavar="DIR",
                   help="cached packings (default scaling/cache; '' makes them every time)")
    p.add_argument("--blas", metavar="CORETYPE", help="re-run with OPENBLAS_CORETYPE=CORETYPE (e.g. Haswell)")
    a = p.parse_args(argv)
    if any(n < 2 for n in a.n_list):
        p.error("--n-list: every N must be >= 2")
    if a.repeat < 1 or a.repeat_large < 1 or a.nsv < 1:
        p.error("--repeat, --repeat-large and --nsv must be >= 1")
    bad = [k for k in a.kinds if k not in KINDS]
    if bad:
        p.error(f"--kinds: unknown {', '.join(bad)}; known: {', '.join(KINDS)}")
    known = {"dense", DEFAULT_METHOD, *METHODS, *PEERS}
    bad = [m for m in a.methods if m not in known]
    if bad:
        p.error(f"--methods: unknown {', '.join(bad)}; known: {', '.join(sorted(known))}")
    if a.chart is None:  # the default chart goes with the default JSON only
        default = a.json == str(HERE / "results" / "svd.json")
        a.chart = str(HERE / "results" / "svd_error_vs_time.png") if default else "none"
    if a.chart_only and (a.chart == "none" or not a.json or a.json == "-"):
        p.error("--chart-only needs a --json file to read and a --chart PNG")
    if a.compare and not os.path.exists(a.compare):
        p.error(f"--compare: {a.compare}: no such file")
    if not a.chart_only:
        check_json_target(a.json)
    return a


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    os.environ.setdefault("SCIPY_USE_PROPACK", "1")  # svds(solver='propack') is opt-in, read when scipy loads
    from granfail.cli.grammar import CLIError, split_petsc_args

    try:
        ours, petsc = split_petsc_args(argv)
    except CLIError as e:
        print(f"scaling/bench_svd.py: error: {e}", file=sys.stderr)
        return 2
    a = parse(ours)
    a.argv = argv
    if a.blas and os.environ.get("OPENBLAS_CORETYPE") != a.blas:
        env = dict(os.environ, OPENBLAS_CORETYPE=a.blas)
        os.execve(sys.executable, [sys.executable, os.path.abspath(__file__), *argv], env)
    if a.chart_only:
        draw(json.loads(Path(a.json).read_text())["cases"], Path(a.chart))
        return 0
    from granfail.linalg import runtime
    try:
        runtime.init(["bench_svd"] + petsc)
    except ValueError as e:
        print(f"scaling/bench_svd.py: error: {e}", file=sys.stderr)
        return 2
    doc = sweep(a, runtime)
    if doc is None:
        return 0
    unused = [n for n in runtime.PETSc.Options().getAll()
              if n.startswith(runtime.PROJECT_PREFIX) and runtime.option_used(n) is False]
    if unused:
        print("scaling/bench_svd.py: error: option(s) " + ", ".join("-" + n for n in unused)
              + " were not used by any solver", file=sys.stderr)
        return 2
    return 0 if not doc.get("compare_failures") else 1


def sweep(a, runtime):
    from granfail.dem.contacts import contact_network
    from granfail.io.jsonio import emit_json, json_default
    from granfail.study.packings import benchmark_packing
    from granfail.linalg.sigma_max import sigma_max
    from granfail.spectrum import DEFAULT_METHOD, NULL_RTOL, SpectrumError, sigma_max_estimate
    from granfail.mechanics.stiffness import assemble

    PETSc = runtime.PETSc
    comm = PETSc.COMM_WORLD
    ranks, rank = comm.getSize(), comm.getRank()
    out = sys.stderr if a.json == "-" else sys.stdout

    def log(*x):
        if rank == 0:
            print(*x, flush=True, file=out)

    cache = a.cache or None
    log(f"# bench svd: {a.nsv} smallest singular triplets of k, {ranks} rank(s), seed {a.seed}, "
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}, "
        f"OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE')}")
    cases = []
    for n in a.n_list:
        for kind in a.kinds:
            if kind == "many_null" and n < MANY_NULL_MIN_N:
                continue
            state, params, prec = benchmark_packing(n, a.seed, kind, cache, log=log)
            prec = {k: v for k, v in prec.items() if k != "slid_grains"}
            reps = a.repeat if n < 16384 else a.repeat_large
            net = contact_network(state)
            t_asm = []
            for i in range(reps):
                stiff = assemble(net, params.contact, comm=comm, geometric=False)
                t_asm.append(stiff.assembly_time)
                if i < reps - 1:
                    stiff.destroy()
            A, a_csr = stiff.k, stiff.k_csr
            dofs = A.getSize()[0]
            lu = one_lu(A, reps)
            sm = sigma_max(A, rtol=1e-10)
            t0 = time.perf_counter()
            est = sigma_max_estimate(A, 40)
            t_est = time.perf_counter() - t0
            smax = sm.value
            asym = A.transpose(PETSc.Mat())
            asym.axpy(-1.0, A)
            asym_rel = asym.norm(PETSc.NormType.FROBENIUS) / A.norm(PETSc.NormType.FROBENIUS)
            asym.destroy()
            case = {"n": n, "kind": kind, "dofs": dofs, "nnz": int(a_csr.nnz), "rattlers": int(stiff.n_rattlers),
                    "asymmetry": float(asym_rel), "packing": prec, "assembly_time": statistics.median(t_asm),
                    **lu, "sigma_max": smax, "sigma_max_bound": sm.bound, "sigma_max_time": sm.wall_time,
                    "sigma_max_power40": est, "sigma_max_power40_time": t_est,
                    "sigma_max_power40_rel_error": (smax - est) / smax, "methods": {}}
            log(f"# N={n} {kind}: {dofs} DOF, |k-k^T|/|k| {asym_rel:.1e}, sliding {prec['sliding_fraction']:.1%}; "
                f"packing made in {prec['make_time']:.1f} s (+{prec['base_make_time']:.1f} s for its base"
                f"{', cached' if prec['cached'] else ''}); one LU {lu['lu_time']:.3g} s ({lu['factor_mb']:.0f} MB "
                f"factors); sigma_max {smax:.10g} (bound {sm.bound:.1e}) in {sm.wall_time:.3g} s, power-40 "
                f"{(smax - est) / smax:.1e} low")
            results = {}
            for name in methods_for(dofs, a.methods, ranks):
                runs, error, t_fail, mem = [], None, None, None
                for _ in range(reps):
                    t_try = time.perf_counter()
                    try:
                        with warnings.catch_warnings(), _Memory() as m:
                            warnings.simplefilter("ignore")  # the svds peers warn on every non-convergence
                            runs.append(run_method(name, A, a_csr, a.nsv, a.time_limit))
                        mem = m if mem is None or (m.extra_mb or 0) > (mem.extra_mb or 0) else mem
                        if runs[-1]["wall_time"] > a.slow_run:
                            break
                    except (SpectrumError, Exception) as exc:  # a failing method is a result, not a crash
                        error = f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}"
                        t_fail = time.perf_counter() - t_try
                        break
                if not runs:
                    results[name] = {"status": "FAIL", "error": error, "time_to_failure": t_fail,
                                     "failure": _failure_kind(error)}
                    continue
                med = sorted(runs, key=lambda r: r["wall_time"])[len(runs) // 2]
                med["time"] = statistics.median(r["wall_time"] for r in runs)
                med["times"] = [r["wall_time"] for r in runs]
                med["peak_rss_mb"], med["extra_rss_mb"] = mem.peak_mb, mem.extra_mb
                results[name] = med
            ref_name = next((m for m in ("dense", DEFAULT_METHOD, "lu_pinv", "cross_sinvert")
                             if "values" in results.get(m, {})), None)
            for name, r in results.items():
                rec = {"method": name}
                if "values" not in r:
                    rec.update(r, time=None, null_dim=None, error_rel=None)
                else:
                    null, err, problems = (assess(r, results[ref_name], smax, NULL_RTOL, a.fail_rtol) if ref_name
                                           else (None, None, ["no reference"]))
                    failure = None
                    if problems:
                        failure = ("wrong null dimension" if problems[0].startswith("wrong") else
                                   "residual check failed" if problems[0].startswith("residual") else "values off")
                    rec.update(time=r["time"], times=r["times"], ratio_to_lu=r["time"] / lu["lu_time"],
                               null_dim=null, own_null_dim=r.get("own_null_dim"), error_rel=err,
                               residual_rel=r["residual"] / smax, iterations=r.get("iterations"),
                               solver=r["solver"], timings=r.get("timings"), grown=r.get("grown"),
                               fallback=r.get("fallback"), values=[float(x) for x in r["values"]],
                               peak_rss_mb=r["peak_rss_mb"], extra_rss_mb=r["extra_rss_mb"],
                               memory_ratio_to_factors=(r["extra_rss_mb"] / lu["factor_mb"]
                                                        if r["extra_rss_mb"] is not None else None),
                               status="ok" if not problems else "FAIL", failure=failure, problems=problems,
                               reference="self" if name == ref_name else ref_name)
                case["methods"][name] = rec
            cases.append(case)
            print_case(case, log)
            stiff.destroy()
    doc = {"benchmark": "svd", **provenance("bench_svd.py", a.argv), "ranks": ranks, "nsv": a.nsv, "seed": a.seed, "null_rtol": NULL_RTOL,
           "fail_rtol": a.fail_rtol, "repeat": a.repeat, "repeat_large": a.repeat_large,
           "petsc": ".".join(map(str, PETSc.Sys.getVersion())), "host_cpus": os.cpu_count(),
           "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS"), "blas_coretype": os.environ.get("OPENBLAS_CORETYPE"),
           "petsc_options": {k: v for k, v in PETSc.Options().getAll().items()
                             if k.startswith(runtime.PROJECT_PREFIX)}, "cases": cases}
    if a.append and a.json and a.json != "-" and os.path.exists(a.json):
        new = {(c["n"], c["kind"]) for c in cases}
        old = [c for c in json.loads(Path(a.json).read_text())["cases"] if (c["n"], c["kind"]) not in new]
        cases[:0] = old
        cases.sort(key=lambda c: (c["n"], KINDS.index(c["kind"])))
    if a.compare:
        doc["compare"], doc["compare_failures"] = compare(doc, json.loads(Path(a.compare).read_text()), log)
    if rank != 0:
        return doc
    if a.json:
        emit_json(a.json, json.loads(json.dumps(doc, default=json_default)))
        if a.json != "-":
            log(f"# JSON written to {a.json}")
    if a.chart != "none":
        draw(cases, Path(a.chart))
        log(f"# chart written to {a.chart}")
    return doc


def compare(doc, other, log):
    """Same null dimension and values within 1e-10 sigma_max as ``other`` for every common case."""
    import numpy as np

    theirs = {(c["n"], c["kind"], m): r for c in other["cases"] for m, r in c["methods"].items()}
    rows, failures = [], 0
    for c in doc["cases"]:
        for m, r in c["methods"].items():
            o = theirs.get((c["n"], c["kind"], m))
            if o is None or "values" not in r or "values" not in o:
                continue
            k = min(len(r["values"]), len(o["values"]))
            diff = float(np.max(np.abs(np.subtract(r["values"][:k], o["values"][:k])))) / c["sigma_max"]
            ok = r["null_dim"] == o["null_dim"] and diff <= 1e-10
            failures += not ok
            rows.append({"n": c["n"], "kind": c["kind"], "method": m, "ranks": doc["ranks"], "time": r["time"],
                         "other_ranks": other.get("ranks", 1), "other_time": o["time"], "null_dim": r["null_dim"],
                         "other_null_dim": o["null_dim"], "max_value_diff_rel_sigma_max": diff, "ok": ok})
            log(f"# compare N={c['n']} {c['kind']} {m}: {doc['ranks']} ranks {r['time']:.3g} s vs "
                f"{other.get('ranks', 1)} {o['time']:.3g} s; null {r['null_dim']} vs {o['null_dim']}; values "
                f"differ by {diff:.1e} sigma_max: {'ok' if ok else 'MISMATCH'}")
    return rows, failures


def print_case(c, log):
    def f(x, fmt):
        return "-" if x is None else format(x, fmt)

    log(f"{'N':>6} {'kind':<12} {'method':<19} {'time/s':>8} {'x LU':>6} {'null':>5} {'err(rel)':>8} "
        f"{'resid':>8} {'mem/MB':>7} {'x fact':>6}  status")
    for name, r in c["methods"].items():
        t = f(r.get("time"), ".3g") if r.get("time") is not None else f"({f(r.get('time_to_failure'), '.3g')})"
        why = r.get("error") or "; ".join(r.get("problems", []))
        log(f"{c['n']:>6} {c['kind']:<12} {name:<19} {t:>8} {f(r.get('ratio_to_lu'), '.2f'):>6} "
            f"{f(r.get('null_dim'), 'd'):>5} {f(r.get('error_rel'), '.1e'):>8} {f(r.get('residual_rel'), '.1e'):>8} "
            f"{f(r.get('extra_rss_mb'), '.0f'):>7} {f(r.get('memory_ratio_to_factors'), '.1f'):>6}  {r['status']}"
            + (f" ({why})" if why else ""))


FAILURE_MARKS = {"wrong null dimension": ("x", "red"), "no convergence": ("+", "black"),
                 "raised": ("+", "black"), "residual check failed": ("1", "darkorange"), "values off": ("*", "purple")}
KIND_MARKERS = {"prepared": "o", "near_failure": "s", "many_null": "D"}


def draw(cases, path: Path):
    """Left: error against time, every (N, kind, method) run; filled markers for symmetric k (prepared),
    hollow for nonsymmetric k; a failure is drawn at error 1 (or its error) and overlaid with a mark of its
    kind (x wrong null dimension, + no convergence / raised, tri residual check failed). Right: time
    against N of the passing runs, with one LU of k dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(14, 5.6))
    names = sorted({m for c in cases for m in c["methods"]})
    colours = {m: plt.cm.tab20(i % 20) for i, m in enumerate(names)}
    floor = 1e-16
    for c in cases:
        mk = KIND_MARKERS[c["kind"]]
        for name, r in c["methods"].items():
            if r.get("reference") == "self":
                continue
            t = r.get("time") if r.get("time") is not None else r.get("time_to_failure")
            if t is None:
                continue
            e = max(r["error_rel"], floor) if r.get("error_rel") is not None else (floor if r["status"] == "ok"
                                                                                   else 1.0)
            face = colours[name] if c["kind"] == "prepared" else "none"
            ax1.scatter([t], [e], marker=mk, facecolors=face, edgecolors=colours[name], s=30)
            if r["status"] != "ok":
                fm, fc = FAILURE_MARKS.get(r.get("failure") or "raised", ("+", "black"))
                ax1.scatter([t], [e], marker=fm, color=fc, s=70, linewidths=1.5)
    for name in names:
        for kind, ls in (("prepared", "-"), ("near_failure", "--"), ("many_null", ":")):
            pts = [(c["n"], c["methods"][name]["time"]) for c in cases if c["kind"] == kind
                   and name in c["methods"] and c["methods"][name]["status"] == "ok"]
            if pts:
                ax2.plot(*zip(*pts), ls=ls, marker=KIND_MARKERS[kind], color=colours[name], ms=4)
    for kind, ls in (("prepared", "-"), ("near_failure", "--")):
        pts = [(c["n"], c["lu_time"]) for c in cases if c["kind"] == kind]
        if pts:
            ax2.plot(*zip(*pts), ls=ls, color="k", lw=2)
    handles = [Line2D([], [], color=colours[m], marker="o", ls="", label=m) for m in names]
    handles += [Line2D([], [], color="grey", marker=KIND_MARKERS[k], ls="", mfc="grey" if k == "prepared" else "none",
                       label=f"{k} ({'symmetric' if k == 'prepared' else 'nonsymmetric'} k)") for k in KIND_MARKERS]
    handles += [Line2D([], [], color=col, marker=m, ls="", label=f"failed: {what}")
                for what, (m, col) in FAILURE_MARKS.items() if what != "raised"]
    handles += [Line2D([], [], color="k", lw=2, label="one MUMPS LU of k")]
    ax1.set(xscale="log", yscale="log", xlabel="wall time / s", ylabel="max rel. error of smallest nonzero sigma",
            title="speed vs accuracy, all N and kinds (failures at 1 when no value to compare;\n"
                  "exact agreement at 1e-16; the reference itself left out)")
    ax2.set(xscale="log", yscale="log", xlabel="N (grains)", ylabel="wall time / s",
            title="time vs N, passing runs\n(solid: prepared, dashed: near failure, dotted: many null)")
    ax1.legend(handles=handles, fontsize=6.5, ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
