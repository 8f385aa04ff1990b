"""Cost of one trigger-analysis probe against N, with and without the spectrum, against the spectrum alone.

A trigger analysis is a replay plus a few hundred probes
(:func:`granfail.trigger.probe.probe_state`): the few that count null modes
(before and after the trigger and each later status change examined, with
the spectrum and the pebble-game mechanism count) and the many that only
measure the motion (without them). On the cached near-failure packings of
:func:`granfail.study.packings.benchmark_packing` (the nonsymmetric, hard
case) this times, in each of ``--repeat`` rounds:

* ``plain``: a probe without the spectrum;
* ``spectrum``: a probe with it, its mechanism count made from that of the
  same packing one status change before (a :class:`PebbleTracker` that
  counted the state with one sticking contact slid): the probes of an
  analysis after its first;
* ``spectrum_fresh``: the same with a fresh game (an analysis's first probe);
* ``svd``: the spectrum alone, as the probe asks for it (assembly and
  ``smallest_singular_triplets(nsv=10)``);

and reports the medians (wall and CPU time of this process) and, per round,
the ratios ``spectrum / svd`` and ``plain / spectrum``; the targets of a
probe at most 1.3 times its spectrum and a probe without the spectrum at
most half of one with it are printed beside them.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python scaling/bench_probe_cost.py [--n-list 1024,4096,16384]
        [--repeat 3] [--json PATH|-]

Writes scaling/results/probe_cost.json, or the ``--json`` path instead (with the command,
commit, host, BLAS and date, and the load average before and after).
"""
from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

from provenance import provenance

HERE = Path(__file__).resolve().parent
RESULT = HERE / "results" / "probe_cost.json"
TARGETS = {"spectrum_over_svd": 1.3, "plain_over_spectrum": 0.5}


def _timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def measure(n: int, repeat: int) -> dict:
    import numpy as np
    from granfail.dem.contacts import STICKING, SLIDING_POS, contact_network
    from granfail.dem.protocols import LoadingProtocol
    from granfail.mechanics.pebble import PebbleTracker
    from granfail.mechanics.stiffness import assemble, dof_map
    from granfail.spectrum import smallest_singular_triplets
    from granfail.study.packings import benchmark_packing
    from granfail.trigger.probe import probe_state
    state, params, rec = benchmark_packing(n, 1, "near_failure", cache_dir=HERE / "cache")
    t_start = float(state.time) - float(rec.get("loading_time", 0.0))
    proto = LoadingProtocol()
    # the state one status change before: one sticking contact of the force network slid
    before = state.copy()
    c = int(np.flatnonzero(before.contact_status == STICKING)[0])
    before.contact_status[c] = SLIDING_POS
    before.contact_ft[c] = params.contact.mu * before.contact_fn[c]

    def svd():
        net = contact_network(state)
        stf = assemble(net, params.contact)
        try:
            return smallest_singular_triplets(stf.k, nsv=10, options_prefix="granfail_trigger_svd_").null_dim, \
                dof_map(net).size
        finally:
            stf.destroy()

    def warm():
        tracker = PebbleTracker()
        net = contact_network(before)
        tracker.count(net, dof_map(net))
        return tracker

    rounds = []
    for r in range(repeat):
        row = {}
        (null_dim, dofs), row["svd_wall_s"], row["svd_cpu_s"] = _timed(svd)
        _, row["plain_wall_s"], row["plain_cpu_s"] = _timed(
            lambda: probe_state(state, params, proto, t_start, spectrum=False))
        tracker = warm()
        pr, row["spectrum_wall_s"], row["spectrum_cpu_s"] = _timed(
            lambda: probe_state(state, params, proto, t_start, spectrum=True, pebbles=tracker))
        if tracker.rebuilds != 1 or tracker.changes != 1:
            raise RuntimeError(f"the warm mechanism count was not one change away ({tracker.rebuilds} games, "
                               f"{tracker.changes} changes)")
        fresh, row["spectrum_fresh_wall_s"], row["spectrum_fresh_cpu_s"] = _timed(
            lambda: probe_state(state, params, proto, t_start, spectrum=True))
        if fresh.pebble_dof != pr.pebble_dof or fresh.null_total != pr.null_total:
            raise RuntimeError("the warm and fresh probes disagree")
        row["spectrum_over_svd"] = row["spectrum_wall_s"] / row["svd_wall_s"]
        row["plain_over_spectrum"] = row["plain_wall_s"] / row["spectrum_wall_s"]
        rounds.append(row)
        print(f"bench_probe_cost: N = {n}, round {r + 1}: svd {row['svd_wall_s']:.2f} s, plain "
              f"{row['plain_wall_s']:.2f} s, spectrum {row['spectrum_wall_s']:.2f} s (fresh game "
              f"{row['spectrum_fresh_wall_s']:.2f} s); spectrum/svd {row['spectrum_over_svd']:.2f}, "
              f"plain/spectrum {row['plain_over_spectrum']:.2f}", file=sys.stderr, flush=True)
    median = {k: statistics.median(x[k] for x in rounds) for k in rounds[0]}
    return {"n": n, "kind": "near_failure", "dofs": dofs, "null_total": pr.null_total, "pebble_dof": pr.pebble_dof,
            "svd_null_dim": null_dim, "rounds": rounds, "median": median, "targets": TARGETS}


def main(argv=None) -> int:
    from granfail.linalg import runtime
    from granfail.cli.grammar import ArgumentParser, int_list
    from granfail.io.jsonio import emit_json, write_json_atomic
    ap = ArgumentParser(prog="scaling/bench_probe_cost.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--n-list", type=int_list, default=[1024, 4096, 16384], metavar="N,N,...",
                    help="packing sizes (default 1024,4096,16384)")
    ap.add_argument("--repeat", type=int, default=3, help="rounds per N (medians are reported)")
    ap.add_argument("--json", metavar="PATH|-", help=f"write the result to PATH ('-': stdout) instead of "
                                                    f"{os.path.relpath(RESULT)}")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat {args.repeat}: expected at least 1")
    runtime.init()
    doc = {"benchmark": "probe_cost", **provenance("bench_probe_cost.py", sys.argv[1:] if argv is None else argv),
           "load_before": list(os.getloadavg()), "host_cpus": os.cpu_count(),
           "rows": [measure(n, args.repeat) for n in args.n_list], "load_after": list(os.getloadavg())}
    # a result elsewhere (a check under load, say) never replaces the committed one
    if args.json:
        emit_json(args.json, doc)
    else:
        write_json_atomic(str(RESULT), doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
