"""Where a trigger analysis spends its time, against N: the cost split of trigger.json per part.

    OPENBLAS_NUM_THREADS=1 taskset -c 0 .venv/bin/python scaling/bench_analysis_split.py RUN_DIR [RUN_DIR ...]
        [--repeat 3] [--json PATH|-] [--chart PATH]

Each finished run (a ``granfail run`` or ensemble seed folder with its run.h5) is copied to a
temporary folder and analysed there ``--repeat`` times (the run folder itself is not touched).
The parts are those of ``TriggerReport.costs`` (the replay and the rest of the analysis, the
probes' structure, spectra, pseudoinverse, measures and mechanism counts, the frozen-status
dynamics, the measures along the loading); each is the median over the repeats, and so is the
whole. Beside it stands the DEM's wall time of the run as its summary.json recorded it (the
preparation and the loading, on the machine and under the load of that run: the provenance of
this file says nothing about it), and the ratio of the two (target: at most 0.3). With ``--dem``
the DEM is run again here (the default preparation and the run's loading protocol, into a
temporary folder, once) and the ratio is taken to that time; a DEM that does not reproduce the
run's failure time is refused (the run was made with another preparation).

Writes scaling/results/analysis_split.json (or ``--json``) with the command, commit, host, BLAS
and date, and the chart scaling/results/analysis_split.png (or ``--chart``).
"""
from __future__ import annotations

import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from provenance import provenance

HERE = Path(__file__).resolve().parent
RESULT = HERE / "results" / "analysis_split.json"
CHART = HERE / "results" / "analysis_split.png"
PARTS = ("replay_and_rest", "probe_structure", "probe_spectrum", "probe_pinv", "probe_measures", "probe_pebble",
         "dynamics", "approach")
TARGET = 0.3


def dem_again(run: str, summary: dict) -> float:
    """Wall seconds of the run's DEM made again (the default preparation, the run's loading)."""
    from granfail import PreparationProtocol, run_to_folder
    from granfail.io.config import loading_protocol_from_dict
    from granfail.io.runfile import RunFile
    with RunFile(os.path.join(run, "run.h5")) as rf:
        params, loading = rf.params, loading_protocol_from_dict(rf.meta.get("loading"))
    with tempfile.TemporaryDirectory(prefix="bench_split_dem-") as d:
        t0 = time.perf_counter()
        o = run_to_folder(params, PreparationProtocol(), loading, d, trigger=None)
        wall = time.perf_counter() - t0
    if o.summary.get("failure_time") != summary.get("failure_time"):
        raise SystemExit(f"{run}: the DEM made again fails at {o.summary.get('failure_time')}, the run at "
                         f"{summary.get('failure_time')}: it was not made with the default preparation")
    print(f"bench_analysis_split: N = {summary['n']} seed {summary['seed']}: DEM again {wall:.1f} s", file=sys.stderr,
          flush=True)
    return wall


def measure(run: str, repeat: int, dem: bool = False) -> dict:
    from granfail import analyse_trigger
    with open(os.path.join(run, "summary.json")) as fh:
        summary = json.load(fh)
    dem_here = dem_again(run, summary) if dem else None
    rounds = []
    with tempfile.TemporaryDirectory(prefix="bench_split-") as d:
        shutil.copy(os.path.join(run, "run.h5"), os.path.join(d, "run.h5"))
        for r in range(repeat):
            t0 = time.perf_counter()
            rep = analyse_trigger(d)
            wall = time.perf_counter() - t0
            rounds.append({"wall_s": wall, **{p: rep.costs.get(p, 0.0) for p in PARTS},
                           "mechanism": rep.mechanism, "later_in_order": rep.later_search.in_order,
                           "later_searched": len(rep.later_search.probed)})
            print(f"bench_analysis_split: N = {summary['n']} seed {summary['seed']} round {r + 1}: {wall:.1f} s ("
                  + ", ".join(f"{p} {rep.costs.get(p, 0.0):.1f}" for p in PARTS) + ")", file=sys.stderr, flush=True)
    median = {k: statistics.median(x[k] for x in rounds) for k in ("wall_s", *PARTS)}
    recorded = summary.get("wall_time") or None    # 0: the summary of a re-analysis without the run's DEM time
    dem = dem_here or recorded
    return {"n": summary["n"], "seed": summary["seed"], "run": os.path.abspath(run), "rounds": rounds,
            "median": median, "mechanism": rounds[-1]["mechanism"], "dem_wall_s_as_recorded": recorded,
            "dem_wall_s_here": dem_here, "analysis_over_dem": median["wall_s"] / dem if dem else None,
            "target": TARGET}


def chart(rows: list, path) -> None:
    """Stacked shares of each part in each analysis's wall time, one bar per run, labelled with the
    whole and its ratio to the DEM."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = sorted(rows, key=lambda r: (r["n"], r["seed"]))
    fig, ax = plt.subplots(figsize=(10, 1.8 + 0.45 * len(rows)))
    y = list(range(len(rows)))
    left = [0.0] * len(rows)
    for p in PARTS:
        w = [r["median"][p] / r["median"]["wall_s"] for r in rows]
        ax.barh(y, w, left=left, label=p.replace("probe_", "probes: "))
        left = [a + b for a, b in zip(left, w)]
    for k, r in enumerate(rows):
        ratio = r["analysis_over_dem"]
        where = "" if r["dem_wall_s_here"] is not None else " as recorded"
        ax.text(1.01, k, f"{r['median']['wall_s']:.3g} s" + ("" if ratio is None else f", {ratio:.2f} x DEM{where}"),
                va="center", fontsize=8)
    ax.set_yticks(y, [f"N = {r['n']}, seed {r['seed']}" for r in rows], fontsize=8)
    ax.set_xlim(0, 1.25)
    ax.set_xlabel("share of the analysis's wall time (medians of the repeats)")
    ax.set_title(f"Trigger analysis: where the time goes (target: at most {TARGET} x the DEM)", fontsize=10)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    from granfail.cli.grammar import ArgumentParser
    from granfail.io.jsonio import emit_json
    from granfail.linalg import runtime
    ap = ArgumentParser(prog="scaling/bench_analysis_split.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", metavar="RUN_DIR", help="finished run folders (run.h5 and summary.json)")
    ap.add_argument("--repeat", type=int, default=3, help="analyses per run (medians are reported)")
    ap.add_argument("--json", metavar="PATH|-", default=str(RESULT))
    ap.add_argument("--chart", metavar="PATH", default=str(CHART))
    ap.add_argument("--dem", action="store_true", help="run each DEM again here and take the ratio to that time")
    a = ap.parse_args(argv)
    if a.repeat < 1:
        ap.error(f"--repeat {a.repeat}: expected at least 1")
    for r in a.runs:
        for name in ("run.h5", "summary.json"):
            if not os.path.isfile(os.path.join(r, name)):
                ap.error(f"{r}: no {name}")
    runtime.init()
    doc = {"benchmark": "analysis_split", **provenance("bench_analysis_split.py", sys.argv[1:] if argv is None else argv),
           "load_before": list(os.getloadavg()), "cpus": sorted(os.sched_getaffinity(0))}
    doc["rows"] = [measure(r, a.repeat, a.dem) for r in a.runs]
    doc["load_after"] = list(os.getloadavg())
    emit_json(a.json, doc)
    chart(doc["rows"], a.chart)
    for r in doc["rows"]:
        m = r["median"]
        here = r["dem_wall_s_here"] is not None
        dem, ratio = r["dem_wall_s_here"] if here else r["dem_wall_s_as_recorded"], r["analysis_over_dem"]
        vs = "DEM time not recorded" if dem is None else \
            f"DEM {dem:.1f} s {'here' if here else 'as recorded'}, ratio {ratio:.3f} (target <= {TARGET})"
        print(f"N = {r['n']:>6} seed {r['seed']}: analysis {m['wall_s']:.1f} s, {vs}; "
              + ", ".join(f"{p} {m[p]:.1f}" for p in PARTS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
