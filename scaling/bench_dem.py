"""Benchmark of the DEM stepping kernel: microseconds per step and particle-steps
per second for several N, plus the wall time of one whole N = 16 run
(preparation and loading to failure).

    .venv/bin/python scaling/bench_dem.py [--n-list 16,256,4096,65536] [--repeat 5] [--json PATH|-]
        [--cache DIR] [--blas CORETYPE]

Each N is measured on the cached benchmark packing of
:func:`granfail.study.packings.benchmark_packing` (kind ``prepared``, the same
packings as scaling/bench_svd.py; its preparation time is reported
separately), stepping under the loading protocol, so the contact count per
grain is the one of the real runs. Figures are medians over ``--repeat``
timed blocks after a warm-up block. Writes scaling/results/dem.json unless
``--json`` says otherwise.
"""
from __future__ import annotations

import builtins
import functools
import os
import platform
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
TARGETS = {16: ("us_per_step", 1.5, "<="), 4096: ("particle_steps_per_s", 1.5e7, ">="),
           65536: ("particle_steps_per_s", 1.3e7, ">=")}


def time_stepping(n: int, seed: int = 1, repeat: int = 5, block_seconds: float = 0.5, cache: str | None = None,
                  threads: int = 1):
    from granfail.dem.kernel import Stepper
    from granfail.study.packings import benchmark_packing
    from granfail.dem.protocols import LoadingProtocol, loading_kernel_params

    state, params, prec = benchmark_packing(n, seed, "prepared", cache)
    kp = loading_kernel_params(params, LoadingProtocol(), state.time).replace(threads=threads)
    stepper = Stepper(state, kp)
    # calibrate the block length so each timed block lasts about block_seconds
    t = time.perf_counter()
    stepper.advance(kp, 50)
    per = (time.perf_counter() - t) / 50
    nsteps = max(100, int(block_seconds / max(per, 1e-9)))
    stepper.advance(kp, nsteps // 4)  # warm-up
    times = []
    builds0 = stepper.n_builds
    for _ in range(repeat):
        t = time.perf_counter()
        stepper.advance(kp, nsteps)
        times.append(time.perf_counter() - t)
    med = statistics.median(times)
    return {
        "n": n, "steps_per_block": nsteps, "repeat": repeat,
        "us_per_step": med / nsteps * 1e6,
        "us_per_step_min": min(times) / nsteps * 1e6,
        "particle_steps_per_s": n * nsteps / med,
        "contacts_per_grain": 2.0 * state.contact_i.size / n,
        "neighbour_rebuilds": stepper.n_builds - builds0,
        "packing": {k: v for k, v in prec.items() if k != "slid_grains"},
    }


def time_full_run(seed: int = 0, repeat: int = 1):
    from granfail.params import SceneParams
    from granfail.dem.protocols import LoadingProtocol, load, prepare

    times, info = [], None
    for _ in range(repeat):
        params = SceneParams(n=16, seed=seed)
        t = time.perf_counter()
        state, rep = prepare(params)
        res = load(state, params, LoadingProtocol())
        times.append(time.perf_counter() - t)
        info = {"failure_time": res.failure_time, "R": res.failure_R, "steps": rep.steps + res.steps}
    return {"n": 16, "seed": seed, "wall_time_s": statistics.median(times), "repeat": repeat, **info}


def main(argv=None) -> int:
    from granfail.cli.grammar import ArgumentParser, int_list
    from granfail.io.jsonio import check_json_target, emit_json
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = ArgumentParser(prog="scaling/bench_dem.py", description=__doc__.splitlines()[0])
    ap.add_argument("--n-list", type=int_list, default=[16, 256, 4096, 65536],
                    help="comma-separated packing sizes (default 16,256,4096,65536)")
    ap.add_argument("--repeat", type=int, default=5, help="timed blocks per N; the median is reported (default 5)")
    ap.add_argument("--block-seconds", type=float, default=0.5, help="length of one timed block (default 0.5)")
    ap.add_argument("--seed", type=int, default=1, help="packing seed (default 1, as scaling/bench_svd.py)")
    ap.add_argument("--full-run-seed", type=int, default=0, help="seed of the whole N = 16 run (default 0)")
    ap.add_argument("--cache", default=str(HERE / "cache"), metavar="DIR",
                    help="folder for the cached packings (default scaling/cache; '' makes them every time)")
    ap.add_argument("--blas", metavar="CORETYPE", help="re-run with OPENBLAS_CORETYPE=CORETYPE")
    ap.add_argument("--no-full-run", action="store_true", help="skip the whole N = 16 run")
    ap.add_argument("--json", metavar="PATH|-", default=str(HERE / "results" / "dem.json"),
                    help="results as JSON to PATH ('-': stdout; default scaling/results/dem.json)")
    a = ap.parse_args(argv)
    if a.blas and os.environ.get("OPENBLAS_CORETYPE") != a.blas:
        os.execve(sys.executable, [sys.executable, os.path.abspath(__file__), *argv],
                  dict(os.environ, OPENBLAS_CORETYPE=a.blas))
    if a.repeat < 1 or any(n < 2 for n in a.n_list):
        ap.error("--repeat must be >= 1 and every N >= 2")
    check_json_target(a.json)
    out_stream = sys.stderr if a.json == "-" else sys.stdout
    print = functools.partial(builtins.print, file=out_stream)  # noqa: A001 - the table follows --json's choice
    rows = []
    print(f"{'N':>7} {'us/step':>10} {'particle-steps/s':>17} {'contacts/grain':>15} {'target':>24}"
          "   packing made in (s)")
    for n in a.n_list:
        r = time_stepping(n, a.seed, a.repeat, a.block_seconds, a.cache or None)
        tgt = TARGETS.get(n)
        verdict = ""
        if tgt:
            key, val, op = tgt
            ok = r[key] <= val if op == "<=" else r[key] >= val
            verdict = f"{key.split('_')[0]} {op} {val:g}: {'met' if ok else 'MISSED'}"
            r["target"] = {"quantity": key, "op": op, "value": val, "met": ok}
        rows.append(r)
        print(f"{n:>7} {r['us_per_step']:>10.3f} {r['particle_steps_per_s']:>17.3e} "
              f"{r['contacts_per_grain']:>15.2f} {verdict:>24}   {r['packing']['make_time']:.1f}"
              f"{' (cached)' if r['packing']['cached'] else ''}", flush=True)
    out = {"machine": platform.processor() or platform.machine(), "python": sys.version.split()[0],
           "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS"), "stepping": rows}
    if not a.no_full_run:
        full = time_full_run(a.full_run_seed)
        full["target"] = {"quantity": "wall_time_s", "op": "<=", "value": 15.0, "met": full["wall_time_s"] <= 15.0}
        out["full_run_n16"] = full
        print(f"N=16 seed {a.full_run_seed} prepared and loaded to failure: {full['wall_time_s']:.2f} s "
              f"(target <= 15 s: {'met' if full['target']['met'] else 'MISSED'}), failure at t={full['failure_time']}, "
              f"R={full['R']}")
    if a.json:
        emit_json(a.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
