"""Benchmark: groups of ranks (``granfail ensemble --ranks-per-run``) and the ensemble's throughput.

    .venv/bin/python scaling/bench_ranks_per_run.py probe [--n 16384] [--kind near_failure] [--repeat 3]
    timeout 3600 mpirun -n 2 .venv/bin/python scaling/bench_ranks_per_run.py probe [...] [--batch 4 --work probes]
    .venv/bin/python scaling/bench_ranks_per_run.py ensemble [--n 64] [--seeds 8] [--t-max 0] [--repeat 3]
    .venv/bin/python scaling/bench_ranks_per_run.py analysis --run RUN [--work probes] [--repeat 3]

``probe``: the unit of the trigger analysis of a large packing, one probe
with its spectrum (:func:`granfail.trigger.probe.probe_state`: k and k_geo
assembled, the smallest singular triplets, the bordered pseudoinverse, the
stability measures) of a cached benchmark packing
(:func:`granfail.study.packings.benchmark_packing`), on one rank, or under
``mpirun -n P`` on a group of P ranks exactly as the analysis does it
(:class:`granfail.trigger.group.ProbeGroup` with group work ``solves``:
rank 0 sends the state, the others join the solves). A trigger analysis is about a hundred such probes
(Table IV's, the follow-ups, the series and the budget), so its time scales
with this one. The null counts, sigma_min and the v_th forms are kept, to
compare the ranks. ``--batch B --work probes``: B probes of the state as
one batch (the analysis asks for Table IV's four at once), shared out whole
over the group's ranks, each probe on one rank alone
(:meth:`granfail.trigger.group.ProbeGroup.probe_many`).

``ensemble``: the throughput (seeds per hour) of ``granfail ensemble`` on one
process and under ``mpirun -n 2`` (one rank per seed, handed out as the
ranks free up): by default on whole seeds (preparation, loading to failure,
trigger analysis and figures, as a study runs them), or on short seeds that
stop at ``--t-max`` (no failure, so no trigger analysis: the DEM alone).
The two rank counts alternate within each repeat.

``analysis``: the whole trigger analysis of one finished run
(:func:`granfail.api.trigger_run` on a fresh copy of its run.h5: replay,
onset, every probe, classification, budget and series) on one process and
under ``mpirun -n 2`` as a group of two (``--work``: what the group shares
out, whole probes or each probe's solves; :mod:`granfail.trigger.group`),
alternating. Besides the times it records the probes each rank made and
whether the two summaries are the same (to the bit with ``probes``; in kind
with ``solves``, whose solves give other last digits on two ranks), so the
speed-up is measured on identical work.

Each repeat's wall time, the median, the CPU time of the processes, and the
load average before and after (the machine may be shared) go to
scaling/results/ranks_per_run.json (``--json`` elsewhere), merged with what
the file holds: the key is ``probe_<P>ranks`` or ``ensemble`` (plus ``--tag``),
with the OMPI_MCA_* variables of the probe runs.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DEFAULT_JSON = HERE / "results" / "ranks_per_run.json"


def _merge(path: Path, key: str, value: dict) -> None:
    old = json.loads(path.read_text()) if path.exists() else {}
    old[key] = value
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(old, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, path)


def _load() -> list:
    return [round(x, 2) for x in os.getloadavg()]


def bench_probe(args) -> None:
    from mpi4py import MPI
    from granfail.linalg import runtime
    from granfail.study.packings import benchmark_packing
    from granfail.dem.protocols import LoadingProtocol
    from granfail.trigger.group import ProbeGroup, serve
    from granfail.trigger.probe import probe_state
    world = MPI.COMM_WORLD
    rank, size = world.Get_rank(), world.Get_size()
    runtime.init()  # on every rank: PETSc's start is collective
    if rank != 0:
        serve(world)
        return
    state, params, rec = benchmark_packing(args.n, args.seed, args.kind, cache_dir=HERE / "cache")
    proto = LoadingProtocol()
    t_start = float(state.time) - float(rec.get("loading_time", 0.0))
    times, cpu, load_before = [], [], _load()
    group = ProbeGroup(world, args.work) if size > 1 else None
    try:
        for _ in range(args.repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            if group is None:
                prs = [probe_state(state, params, proto, t_start, spectrum=True) for _ in range(args.batch)]
            else:
                prs = group.probe_many([state] * args.batch, params, proto, t_start, spectrum=True)
            pr = prs[0]
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            print(f"{args.batch} probe(s) N = {args.n} on {size} rank(s): {times[-1]:.1f} s", file=sys.stderr,
                  flush=True)
    finally:
        if group is not None:
            group.close()
    if any(p.null_total != pr.null_total or p.sigma_min != pr.sigma_min for p in prs):
        raise SystemExit("the probes of one state differ")  # the same state, each probe alone: to the bit
    out = {"n": args.n, "kind": args.kind, "seed": args.seed, "dofs": pr.n_dofs, "ranks": size,
           "batch": args.batch, "work": args.work if size > 1 else None,
           "times_s": times, "median_s": statistics.median(times), "rank0_cpu_s": cpu,
           "null_total": pr.null_total, "null_nontrivial": pr.null_nontrivial, "sigma_min": pr.sigma_min,
           "vthkvth_over_vthvth": pr.vthkvth_over_vthvth, "vkv_over_vv": pr.vkv_over_vv,
           "load_before": load_before, "load_after": _load(), "host_cpus": os.cpu_count(),
           "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS"), "when": time.strftime("%Y-%m-%d %H:%M")}
    out["ompi_mca"] = {k: v for k, v in os.environ.items() if k.startswith("OMPI_MCA_")}
    batch = f"_batch{args.batch}" if args.batch > 1 else ""
    _merge(Path(args.json), f"probe_{size}ranks{batch}{args.tag}", out)


def _ensemble_once(ranks: int, args, base: str) -> tuple[float, float]:
    out = os.path.join(base, f"r{ranks}")
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "granfail", "ensemble", "--n", str(args.n), "--seeds", f"0-{args.seeds - 1}",
           "--out", out, "--quiet"]
    if args.t_max > 0:  # short seeds: the DEM alone; 0: whole seeds, to failure and through the trigger analysis
        cmd += ["--set", f"loading.t_max={args.t_max}"]
    if ranks > 1:
        cmd = ["mpirun", "-n", str(ranks)] + cmd
    # one BLAS thread per process, as the job scripts set it: two threads per rank on two cores oversubscribe
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OPENBLAS_NUM_THREADS="1")
    c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, cwd=ROOT, timeout=3600)
    wall = time.perf_counter() - t0
    c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)


def bench_ensemble(args) -> None:
    base = tempfile.mkdtemp(prefix="bench_rpr_")
    res = {"n": args.n, "seeds": args.seeds, "t_max": args.t_max, "load_before": _load(),
           "host_cpus": os.cpu_count(), "when": time.strftime("%Y-%m-%d %H:%M")}
    walls: dict = {1: [], 2: []}
    cpus: dict = {1: [], 2: []}
    try:
        # 1 and 2 ranks alternate, so that a change of the machine's load falls on both alike
        for _ in range(args.repeat):
            for ranks in (1, 2):
                w, c = _ensemble_once(ranks, args, base)
                walls[ranks].append(w)
                cpus[ranks].append(c)
                print(f"ensemble N = {args.n}, {args.seeds} seeds on {ranks} rank(s): {w:.1f} s", file=sys.stderr,
                      flush=True)
        for ranks in (1, 2):
            med = statistics.median(walls[ranks])
            res[f"{ranks}ranks"] = {"walls_s": walls[ranks], "median_s": med, "cpu_s": cpus[ranks],
                                    "seeds_per_hour": 3600 * args.seeds / med}
    finally:
        shutil.rmtree(base, ignore_errors=True)
    res["speedup"] = res["1ranks"]["median_s"] / res["2ranks"]["median_s"]
    res["load_after"] = _load()
    _merge(Path(args.json), f"ensemble{args.tag}", res)


#: summary keys that differ between two analyses of the same run only by when and where they ran
_VOLATILE = ("trigger_analysis_time", "wall_time")


def analysis_once(args) -> None:
    """One trigger analysis of a copy of ``--run`` on this process, or on a
    group of every rank of mpirun; rank 0 prints one JSON line to stdout."""
    from mpi4py import MPI
    from granfail.linalg import runtime
    from granfail.api import trigger_run
    world = MPI.COMM_WORLD
    rank, size = world.Get_rank(), world.Get_size()
    runtime.init()
    base = tempfile.mkdtemp(prefix="bench_analysis_") if rank == 0 else None
    try:
        if rank == 0:
            src = Path(args.run)
            src = src if src.suffix == ".h5" else src / "run.h5"
            shutil.copy(src, os.path.join(base, "run.h5"))
            if (src.parent / "summary.json").exists():  # the DEM's summary, whose trigger keys the analysis replaces
                shutil.copy(src.parent / "summary.json", os.path.join(base, "summary.json"))
        base = world.bcast(base, root=0)
        world.Barrier()
        t0, c0 = time.perf_counter(), time.process_time()
        rep = trigger_run(base, comm=world if size > 1 else None, group_work=args.work)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        cpus = world.gather(cpu, root=0)
        if rank == 0:
            summary = {k: v for k, v in rep.summary().items() if k not in _VOLATILE}
            with open(os.path.join(base, "summary.json")) as fh:
                n = json.load(fh).get("n")
            print(json.dumps({"n": n, "wall_s": wall, "rank_cpu_s": cpus, "status": rep.status,
                              "mechanism": rep.mechanism, "replay_steps": rep.replay_steps,
                              "group_ranks": rep.group_ranks, "solver_ranks": rep.solver_ranks,
                              "helper_probes": rep.helper_probes, "group_probes": rep.group_probes,
                              "summary": summary}), flush=True)
    finally:
        if rank == 0:
            shutil.rmtree(base, ignore_errors=True)


def _same_in_kind(a, b) -> bool:
    """Equal, or both numbers of the same sign, or both None (recursively)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same_in_kind(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same_in_kind(x, y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return a == b or (a > 0) == (b > 0)
    return a == b


def bench_analysis(args) -> None:
    me = [sys.executable, str(Path(__file__).resolve()), "analysis-once", "--run", args.run, "--work", args.work]
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OPENBLAS_NUM_THREADS="1")
    res = {"run": os.path.abspath(args.run), "work": args.work, "load_before": _load(), "host_cpus": os.cpu_count(),
           "when": time.strftime("%Y-%m-%d %H:%M")}
    got: dict = {1: [], 2: []}
    for _ in range(args.repeat):
        for ranks in (1, 2):  # alternating, so that a change of the machine's load falls on both alike
            cmd = me if ranks == 1 else ["mpirun", "-n", "2"] + me
            out = subprocess.run(cmd, check=True, env=env, cwd=ROOT, timeout=4 * 3600, capture_output=True,
                                 text=True).stdout
            got[ranks].append(json.loads(out.strip().splitlines()[-1]))
            print(f"trigger analysis of {args.run} on {ranks} rank(s) ({args.work}): {got[ranks][-1]['wall_s']:.1f} s",
                  file=sys.stderr, flush=True)
    for ranks in (1, 2):
        walls = [g["wall_s"] for g in got[ranks]]
        last = got[ranks][-1]
        res[f"{ranks}ranks"] = {"walls_s": walls, "median_s": statistics.median(walls),
                                "rank_cpu_s": [g["rank_cpu_s"] for g in got[ranks]],
                                **{k: last[k] for k in ("status", "mechanism", "replay_steps", "group_ranks",
                                                         "solver_ranks", "helper_probes", "group_probes")}}
    one, two = got[1][0]["summary"], got[2][0]["summary"]
    res["n"] = got[1][0]["n"]
    res["summaries_identical"] = all(g["summary"] == one for g in got[1] + got[2])
    res["summaries_same_in_kind"] = all(_same_in_kind(g["summary"], one) for g in got[2])
    res["differing_keys"] = sorted(k for k in one if two.get(k) != one[k])
    res["speedup"] = res["1ranks"]["median_s"] / res["2ranks"]["median_s"]
    res["load_after"] = _load()
    _merge(Path(args.json), f"analysis_{args.work}{args.tag}", res)
    print(f"speed-up on 2 ranks: {res['speedup']:.2f}x; summaries identical: {res['summaries_identical']}",
          file=sys.stderr)


def main(argv=None) -> int:
    from granfail.trigger.group import GROUP_WORK
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    a = sub.add_parser("probe", help="one probe of a cached packing, on 1 rank or a group of mpirun's ranks")
    a.add_argument("--n", type=int, default=16384)
    a.add_argument("--kind", default="near_failure")
    a.add_argument("--seed", type=int, default=1)
    a.add_argument("--repeat", type=int, default=3)
    a.add_argument("--batch", type=int, default=1,
                   help="probes of the state per repeat, as one batch (Table IV's four: --batch 4)")
    a.add_argument("--work", default="solves", choices=GROUP_WORK,
                   help="what a group of ranks shares out (default solves: one probe on all ranks)")
    b = sub.add_parser("ensemble", help="granfail ensemble on 1 process and on mpirun -n 2")
    b.add_argument("--n", type=int, default=64)
    b.add_argument("--seeds", type=int, default=8)
    b.add_argument("--t-max", type=float, default=0.0,
                   help="stop each seed's loading at this time (the DEM alone); 0 (default): whole seeds, to "
                        "failure and through the trigger analysis, as a study runs them")
    b.add_argument("--repeat", type=int, default=3)
    c = sub.add_parser("analysis", help="the trigger analysis of one finished run on 1 process and on mpirun -n 2")
    c1 = sub.add_parser("analysis-once", help=argparse.SUPPRESS)
    for q in (c, c1):
        q.add_argument("--run", required=True, metavar="RUN", help="a finished run's folder or its run.h5")
        q.add_argument("--work", default="probes", choices=GROUP_WORK,
                       help="what the group of two shares out (default probes)")
    c.add_argument("--repeat", type=int, default=3)
    for q in (a, b, c):
        q.add_argument("--json", default=str(DEFAULT_JSON), metavar="PATH")
        q.add_argument("--tag", default="", help="appended to the result's key (e.g. _yield for a run with "
                                                 "OMPI_MCA_mpi_yield_when_idle=1)")
    args = p.parse_args(argv)
    if args.what in ("analysis", "analysis-once") and not Path(args.run).exists():
        p.error(f"--run {args.run}: no such run")
    {"probe": bench_probe, "ensemble": bench_ensemble, "analysis": bench_analysis,
     "analysis-once": analysis_once}[args.what](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
