"""Benchmark of the stepping kernel: microseconds per step and particle-steps
per second for several N, plus the wall time of one whole N = 16 run
(preparation and loading to failure). Used by ``granfail bench dem`` and
``scaling/bench_dem.py``; prints a table, optionally JSON.

Each N is measured on a dense packing with friction on (a shortened
preparation, cached under ``--cache``), stepping under the loading protocol,
so the contact count per grain is the one of the real runs. Figures are
medians over ``--repeat`` timed blocks after a warm-up block.
"""
from __future__ import annotations

import builtins
import functools
import math
import os
import platform
import statistics
import sys
import time

from .kernel import Stepper
from .params import SceneParams
from .protocols import LoadingProtocol, PreparationProtocol, load, loading_kernel_params, prepare
from .recording import load_state, save_state
from .scene import tile_state

TARGETS = {16: ("us_per_step", 1.5, "<="), 4096: ("particle_steps_per_s", 1.5e7, ">="),
           65536: ("particle_steps_per_s", 1.3e7, ">=")}
BENCH_PREP = PreparationProtocol(compress_time=10.0, settle_time=5.0)
RELAX_TILED = PreparationProtocol(compress_time=2.0, settle_time=1.0)
TILE_BASE = 1024


def bench_packing(n: int, seed: int, cache: str | None):
    """A dense packing of n grains with friction on.

    Up to 1024 grains: the preparation of Sec. II D, shortened to 10 + 5 time
    units. Larger n = 1024 k^2: a 1024-grain packing tiled k x k and relaxed
    for 3 time units under the walls (walls far from the grains would need a
    compression time growing with the box side)."""
    params = SceneParams(n=n, seed=seed)
    path = os.path.join(cache, f"dem_n{n}_s{seed}_p2.h5") if cache else None  # p2: packing recipe version
    if path and os.path.exists(path):
        return params, load_state(path)
    k = int(round(math.sqrt(n / TILE_BASE)))
    if n > TILE_BASE and k * k * TILE_BASE == n:
        _, base = bench_packing(TILE_BASE, seed, cache)
        state, _ = prepare(params, RELAX_TILED, state=tile_state(base, k, k))
    else:
        state, _ = prepare(params, BENCH_PREP)
    if path:
        os.makedirs(cache, exist_ok=True)
        save_state(path, state)
    return params, state


def time_stepping(n: int, seed: int = 0, repeat: int = 5, block_seconds: float = 0.5, cache: str | None = None):
    params, state = bench_packing(n, seed, cache)
    kp = loading_kernel_params(params, LoadingProtocol(), state.time)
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
    }


def time_full_run(seed: int = 0, repeat: int = 1):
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
    from .cli import _Parser, int_list
    from .jsonio import check_json_target, emit_json
    ap = _Parser(prog="granfail bench dem", description=__doc__.splitlines()[0])
    ap.add_argument("--n-list", type=int_list, default=[16, 256, 4096, 65536],
                    help="comma-separated packing sizes (default 16,256,4096,65536)")
    ap.add_argument("--repeat", type=int, default=5, help="timed blocks per N; the median is reported (default 5)")
    ap.add_argument("--block-seconds", type=float, default=0.5, help="length of one timed block (default 0.5)")
    ap.add_argument("--seed", type=int, default=0, help="packing seed (default 0)")
    ap.add_argument("--cache", default=os.path.join("scaling", "cache"),
                    help="folder for prepared packings (default scaling/cache; '' disables)")
    ap.add_argument("--no-full-run", action="store_true", help="skip the whole N = 16 run")
    ap.add_argument("--json", metavar="PATH|-", help="write the results as JSON to PATH ('-': stdout)")
    a = ap.parse_args(argv)
    if a.repeat < 1 or any(n < 2 for n in a.n_list):
        ap.error("--repeat must be >= 1 and every N >= 2")
    check_json_target(a.json)
    out_stream = sys.stderr if a.json == "-" else sys.stdout
    print = functools.partial(builtins.print, file=out_stream)  # noqa: A001 - the table follows --json's choice
    rows = []
    print(f"{'N':>7} {'us/step':>10} {'particle-steps/s':>17} {'contacts/grain':>15} {'target':>24}")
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
              f"{r['contacts_per_grain']:>15.2f} {verdict:>24}", flush=True)
    out = {"machine": platform.processor() or platform.machine(), "python": sys.version.split()[0],
           "stepping": rows}
    if not a.no_full_run:
        full = time_full_run(a.seed)
        full["target"] = {"quantity": "wall_time_s", "op": "<=", "value": 15.0, "met": full["wall_time_s"] <= 15.0}
        out["full_run_n16"] = full
        print(f"N=16 seed {a.seed} prepared and loaded to failure: {full['wall_time_s']:.2f} s "
              f"(target <= 15 s: {'met' if full['target']['met'] else 'MISSED'}), failure at t={full['failure_time']}, "
              f"R={full['R']}")
    emit_json(a.json, out)
    return 0
