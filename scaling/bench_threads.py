"""Throughput of the threaded DEM kernel against independent single-thread runs.

    .venv/bin/python scaling/bench_threads.py [--n-list 16384,65536] [--threads 2] [--repeat 3]
        [--block-seconds 1.0] [--cache DIR] [--json PATH|-]

For each N, on the cached prepared benchmark packing (granfail.study.packings, the
packings of bench_dem.py) stepping under the loading protocol, three configurations
are timed, each in fresh processes:

* ``single``: one process, one thread;
* ``threaded``: one process with T threads (``--threads``, default: every core);
* ``independent``: T one-thread processes side by side, each timing its own blocks
  (what a node gives when each core runs its own packing).

A process steps a warm-up block, then ``--repeat`` timed blocks of about
``--block-seconds``; its figure is the median grain-steps per second. The three
configurations are repeated in turn ``--repeat`` times and the medians reported,
with the ratios within one run: ``threaded / single`` (the speed-up) and
``threaded / independent`` (the share of the node's throughput a threaded run
keeps; target 0.9 at N >= 16384 on two cores). Writes
scaling/results/threads.json unless ``--json`` says otherwise; the record holds
the command, commit, host, BLAS, load and date.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from provenance import provenance  # noqa: E402


def worker(n: int, threads: int, repeat: int, block_seconds: float, cache: str) -> dict:
    """One process: grain-steps per second of ``threads`` threads on the N-grain packing (the
    median of ``repeat`` blocks, bench_dem.py's timing)."""
    from bench_dem import time_stepping
    r = time_stepping(n, 1, repeat, block_seconds, cache, threads=threads)
    return {"n": n, "threads": threads, "steps_per_block": r["steps_per_block"],
            "grain_steps_per_s": r["particle_steps_per_s"]}


def _spawn(n, threads, repeat, block_seconds, cache):
    code = (f"import sys, json; sys.path.insert(0, {str(HERE)!r}); import bench_threads as b; "
            f"print(json.dumps(b.worker({n}, {threads}, {repeat}, {block_seconds}, {cache!r})))")
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)


def _collect(procs) -> list[dict]:
    out = []
    for p in procs:
        text, _ = p.communicate(timeout=3600)
        if p.returncode != 0:
            raise RuntimeError(f"a benchmark process failed (exit {p.returncode})")
        out.append(json.loads(text.strip().splitlines()[-1]))
    return out


def measure(n: int, threads: int, repeat: int, block_seconds: float, cache: str) -> dict:
    from granfail.study.packings import benchmark_packing
    benchmark_packing(n, 1, "prepared", cache, log=lambda m: print(m, file=sys.stderr))  # made once, cached
    rounds = []
    for r in range(repeat):
        single = _collect([_spawn(n, 1, repeat, block_seconds, cache)])[0]["grain_steps_per_s"]
        threaded = _collect([_spawn(n, threads, repeat, block_seconds, cache)])[0]["grain_steps_per_s"]
        indep = sum(w["grain_steps_per_s"] for w in
                    _collect([_spawn(n, 1, repeat, block_seconds, cache) for _ in range(threads)]))
        rounds.append({"single": single, "threaded": threaded, "independent": indep,
                       "speedup": threaded / single, "threaded_over_independent": threaded / indep})
        print(f"bench_threads: N={n} round {r + 1}: single {single:.3g}, {threads} threads {threaded:.3g}, "
              f"{threads} independent {indep:.3g} grain-steps/s", file=sys.stderr)
    med = {k: statistics.median(x[k] for x in rounds) for k in rounds[0]}
    return {"n": n, "threads": threads, "rounds": rounds, "median": med,
            "target_threaded_over_independent": 0.9}


def main(argv=None) -> int:
    from granfail.cli.grammar import ArgumentParser, int_list
    from granfail.io.jsonio import emit_json
    ap = ArgumentParser(prog="scaling/bench_threads.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--n-list", type=int_list, default=[16384, 65536], help="packing sizes (default 16384,65536)")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 2, help="threads (default: every core)")
    ap.add_argument("--repeat", type=int, default=3, help="rounds, and timed blocks per process (default 3)")
    ap.add_argument("--block-seconds", type=float, default=1.0, help="length of one timed block (default 1.0)")
    ap.add_argument("--cache", default=str(HERE / "cache"), metavar="DIR", help="benchmark packings (default "
                                                                                 "scaling/cache)")
    ap.add_argument("--json", metavar="PATH|-", default=str(HERE / "results" / "threads.json"))
    a = ap.parse_args(argv)
    if a.threads < 2 or a.repeat < 1 or a.block_seconds <= 0:
        ap.error("--threads must be >= 2, --repeat >= 1 and --block-seconds > 0")
    from granfail.dem.kernel import openmp_kernel
    if not openmp_kernel():
        ap.error("the DEM kernel was built without OpenMP")
    doc = {**provenance("bench_threads.py", argv if argv is not None else sys.argv[1:]), "cores": os.cpu_count()}
    doc["results"] = [measure(n, a.threads, a.repeat, a.block_seconds, a.cache) for n in a.n_list]
    doc["load_average_1min_end"] = os.getloadavg()[0]
    emit_json(a.json, doc)
    for r in doc["results"]:
        m = r["median"]
        print(f"N = {r['n']}: {r['threads']} threads {m['speedup']:.2f}x one thread, "
              f"{m['threaded_over_independent']:.2f} of {r['threads']} independent runs (target >= 0.9)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
