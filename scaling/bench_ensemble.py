"""What the ensemble harness costs: ``mpirun -n 2 granfail ensemble`` against two independent
one-rank ensembles of the halves of the same seeds, side by side.

    .venv/bin/python scaling/bench_ensemble.py [--cases 16:2000-2009,32:3000-3009,64:4000-4005]
        [--repeat 3] [--json PATH|-]

For each case (N and seeds) the two configurations run in turn, ``--repeat`` times, each into
fresh folders (a seed already done would be skipped): A, the ensemble on two MPI ranks sharing
the seeds; B, two one-rank ensembles of the first and the second half of the seeds at once.
Wall times are of the whole processes (start-up, MPI and PETSc included); the ratio A/B is
taken pair by pair and its median reported (target: at most 1.05). From the wall time of each
seed that ensemble.json records, each round also gives the busiest rank's time in its seeds: their
ratio (``schedule_ratio``) is what the order of the claims alone makes of the pair of walls (the
halves are a fixed schedule, the claims a greedy one), and the rest of each wall time
(``outside_*``) is what the processes spend outside the seeds: start-up, MPI and PETSc, the claim
protocol, the wait for the last seed. Writes
scaling/results/ensemble_harness.json unless ``--json`` says otherwise, with the command,
commit, host, BLAS, load and date.
"""
from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from provenance import provenance  # noqa: E402

GRANFAIL = [sys.executable, "-m", "granfail"]
MPI_ENV = {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1", "OPENBLAS_NUM_THREADS": "1"}


def _wait(procs, what: str) -> None:
    for p in procs:
        if p.wait(timeout=3600) != 0:
            raise RuntimeError(f"{what}: exit {p.returncode}")


def _timed(commands, what: str) -> float:
    env = dict(os.environ, **MPI_ENV)
    t = time.perf_counter()
    _wait([subprocess.Popen(c, env=env, stdout=subprocess.DEVNULL) for c in commands], what)
    return time.perf_counter() - t


def _busy(outs) -> list:
    """Seconds each rank spent in its seeds (the wall times ensemble.json records per seed), per rank
    of each ensemble in ``outs``."""
    busy = []
    for out in outs:
        with open(os.path.join(out, "ensemble.json")) as fh:
            ran = json.load(fh)["ran"]
        per = {}
        for r in ran:
            per[r["rank"]] = per.get(r["rank"], 0.0) + float(r["wall_time"])
        busy += [per[k] for k in sorted(per)]
    return busy


def measure(n: int, first: int, last: int, repeat: int, work: str) -> dict:
    half = first + (last - first + 1) // 2 - 1
    rounds = []
    for r in range(repeat):
        a_out, b1, b2 = (os.path.join(work, f"{k}-{n}-{r}") for k in ("A", "B1", "B2"))
        a = _timed([["timeout", "1800", "mpirun", "-n", "2", *GRANFAIL, "ensemble", "--n", str(n), "--seeds",
                     f"{first}-{last}", "--out", a_out, "--quiet"]], "mpirun -n 2 ensemble")
        b = _timed([[*GRANFAIL, "ensemble", "--n", str(n), "--seeds", f"{first}-{half}", "--out", b1, "--quiet"],
                    [*GRANFAIL, "ensemble", "--n", str(n), "--seeds", f"{half + 1}-{last}", "--out", b2,
                     "--quiet"]], "two one-rank ensembles")
        busy_a = _busy([a_out])
        busy_b = _busy([b1, b2])
        work_a, work_b = max(busy_a), max(busy_b)
        rounds.append({"mpirun_2": a, "independent_pair": b, "ratio": a / b,
                       # the seeds' own times per rank (ensemble.json): the schedule's makespan, and
                       # what the processes spent outside the seeds (start-up, claims, the tail)
                       "busy_mpirun_2": busy_a, "busy_independent_pair": busy_b,
                       "schedule_ratio": work_a / work_b, "outside_mpirun_2": a - work_a,
                       "outside_independent_pair": b - work_b})
        print(f"bench_ensemble: N={n} round {r + 1}: mpirun -n 2 {a:.1f} s, independent pair {b:.1f} s, "
              f"ratio {a / b:.3f}; busiest rank {work_a:.1f} s against {work_b:.1f} s (schedule ratio "
              f"{work_a / work_b:.3f}); outside the seeds {a - work_a:.1f} s against {b - work_b:.1f} s",
              file=sys.stderr)
        for d in (a_out, b1, b2):
            shutil.rmtree(d, ignore_errors=True)
    med = {k: statistics.median(x[k] for x in rounds) for k in rounds[0] if not k.startswith("busy")}
    return {"n": n, "seeds": f"{first}-{last}", "rounds": rounds, "median": med, "target_ratio": 1.05}


def main(argv=None) -> int:
    from granfail.cli.grammar import ArgumentParser
    from granfail.io.jsonio import emit_json
    ap = ArgumentParser(prog="scaling/bench_ensemble.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="16:2000-2009,32:3000-3009,64:4000-4005", metavar="N:A-B,...",
                    help="the ensembles (default 16:2000-2009,32:3000-3009,64:4000-4005)")
    ap.add_argument("--repeat", type=int, default=3, help="pairs of runs per case (default 3)")
    ap.add_argument("--json", metavar="PATH|-", default=str(HERE / "results" / "ensemble_harness.json"))
    a = ap.parse_args(argv)
    cases = []
    try:
        for c in a.cases.split(","):
            n, seeds = c.split(":")
            lo, hi = (int(x) for x in seeds.split("-"))
            if hi <= lo:
                raise ValueError(c)
            cases.append((int(n), lo, hi))
    except ValueError:
        ap.error(f"--cases {a.cases}: expected N:A-B[,N:A-B...] with B > A")
    if a.repeat < 1:
        ap.error("--repeat must be >= 1")
    doc = {**provenance("bench_ensemble.py", argv if argv is not None else sys.argv[1:]), "cores": os.cpu_count()}
    with tempfile.TemporaryDirectory(prefix="bench_ensemble-") as work:
        doc["results"] = [measure(n, lo, hi, a.repeat, work) for n, lo, hi in cases]
    doc["load_average_1min_end"] = os.getloadavg()[0]
    emit_json(a.json, doc)
    for r in doc["results"]:
        m = r["median"]
        print(f"N = {r['n']} (seeds {r['seeds']}): mpirun -n 2 {m['mpirun_2']:.1f} s, independent pair "
              f"{m['independent_pair']:.1f} s, ratio {m['ratio']:.3f} (target <= 1.05); schedule ratio "
              f"{m['schedule_ratio']:.3f}, outside the seeds {m['outside_mpirun_2']:.1f} s against "
              f"{m['outside_independent_pair']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
