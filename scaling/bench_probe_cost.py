"""Cost of one trigger-analysis probe against N, with and without the spectrum.

A trigger analysis is a replay plus a few hundred probes
(:func:`granfail.trigger.probe.probe_state`): the few that count null modes
(before and after the trigger and each later status change examined, with
the spectrum) and the many that only measure the motion (without it). This
times both kinds on the cached near-failure packings of
:func:`granfail.study.packings.benchmark_packing` (the nonsymmetric, hard case) and
records the CPU time of this process (the best of ``--repeat``; the machine
may be shared, the CPU time is the least disturbed measure) and the wall
time. ``scaling/scaling_charts.py`` reads the result for the cluster sizing.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python scaling/bench_probe_cost.py [--n-list 1024,4096,16384]
        [--repeat 2] [--json PATH|-]

Writes scaling/results/probe_cost.json.
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULT = HERE / "results" / "probe_cost.json"


def measure(n: int, repeat: int) -> dict:
    from granfail.study.packings import benchmark_packing
    from granfail.dem.protocols import LoadingProtocol
    from granfail.trigger.probe import probe_state
    state, params, rec = benchmark_packing(n, 1, "near_failure", cache_dir=HERE / "cache")
    t_start = float(state.time) - float(rec.get("loading_time", 0.0))
    row = {"n": n, "kind": "near_failure"}
    for spectrum in (False, True):
        cpu, wall = [], []
        for _ in range(repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            pr = probe_state(state, params, LoadingProtocol(), t_start, spectrum=spectrum)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        key = "spectrum" if spectrum else "plain"
        row[f"{key}_cpu_s"], row[f"{key}_wall_s"] = min(cpu), min(wall)
        row["dofs"], row["null_total"] = pr.n_dofs, pr.null_total if spectrum else row.get("null_total")
        print(f"bench_probe_cost: N = {n}, {key}: {min(cpu):.2f} s CPU, {min(wall):.2f} s wall", file=sys.stderr,
              flush=True)
    return row


def main(argv=None) -> int:
    from granfail.linalg import runtime
    from granfail.cli.grammar import ArgumentParser, int_list
    from granfail.io.jsonio import emit_json, write_json_atomic
    ap = ArgumentParser(prog="scaling/bench_probe_cost.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--n-list", type=int_list, default=[1024, 4096, 16384], metavar="N,N,...",
                    help="packing sizes (default 1024,4096,16384)")
    ap.add_argument("--repeat", type=int, default=2, help="repeats per probe kind (the best is kept)")
    ap.add_argument("--json", metavar="PATH|-", help="also write the result to PATH ('-': stdout)")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat {args.repeat}: expected at least 1")
    runtime.init()
    doc = {"benchmark": "probe_cost", "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
           "load_before": list(os.getloadavg()), "host_cpus": os.cpu_count(),
           "rows": [measure(n, args.repeat) for n in args.n_list], "load_after": list(os.getloadavg()),
           "when": time.strftime("%Y-%m-%d %H:%M")}
    write_json_atomic(str(RESULT), doc)
    if args.json:
        emit_json(args.json, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
