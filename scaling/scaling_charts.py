"""The trigger statistics against N: Table II and IV extended, kinds of status
change, R_trigger, t_trigger, beta, localisation and cost per seed, with the
cluster sizing table derived from the measured costs.

Reads only summary.json files (``granfail table``'s reader): the committed
ensembles under scaling/results/ensembles/n<N>/ by default, or any folders
given. Nothing is recomputed, so a re-analysed or extended ensemble is
charted again in seconds.

    .venv/bin/python scaling/scaling_charts.py [FOLDER ...] [--import STUDY_DIR] [--import-keys DIR:KEY,KEY]
                                               [--out scaling/results]
                                               [--json PATH|-] [--page docs/results/scaling.md]

Writes to --out: scaling_tables.md and .json, and the charts (drawn by scaling_figures.py)
scaling_mechanisms.png, scaling_null_modes.png, scaling_kinds.png,
scaling_trigger.png, scaling_localisation.png, scaling_cost.png. With
--page, also the generated blocks of that results page (readme_tables.py).

Error bars: fractions carry the 68.27 % Wilson score interval of
``granfail table``; means carry the standard error (sd / sqrt(n)). Costs
are the per-seed wall times that each run recorded (``wall_time``: the
preparation and the loading; ``trigger_analysis_time``: replay, probes and
spectra) on the machine that ran them, fitted by a power law c N^a over the
N with at least three seeds (least squares in log-log on the medians).
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import statistics
import sys

from readme_tables import APPROACH
from scaling_figures import (MECHANISM_ORDER, RATIO_KEYS, chart_approach, chart_cost, chart_dynamics, chart_kinds,
                             chart_localisation, chart_mechanisms, chart_null_modes, chart_trigger)

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")
ENSEMBLES = os.path.join(RESULTS, "ensembles")

#: the measures of the frozen-status dynamics and of the quasi-static branch at the trigger (summary keys)
DYNAMIC_KEYS = ("growth_over_damping_before", "growth_over_damping_at", "compliance_before", "compliance_at",
                "geometric_cancellation_before", "geometric_cancellation_at", "geometric_cancellation_during",
                # the measures along the loading (granfail.trigger.approach); ratios: medians in the table
                "approach_hill_lost", "approach_hill_negative", "approach_d2w_ratio", "approach_compliance_ratio",
                "approach_avalanche_max_size", "approach_avalanche_max_extent")

#: N of the cluster sizing table
SIZING_N = (16384, 65536, 262144, 1048576)


def _stat(values) -> dict:
    """mean, sd, standard error, median and count of the finite values (granfail.study.tables.sample_stats)."""
    from granfail.study.tables import sample_stats
    return dataclasses.asdict(sample_stats(values))


def _loc(s: dict, key: str):
    loc = s.get("localisation")
    return loc.get(key) if isinstance(loc, dict) else None


def power_fit(ns, ys) -> dict | None:
    """c N^a through (N, y) by least squares on log y; None with fewer than two points."""
    pts = [(n, y) for n, y in zip(ns, ys) if y is not None and y > 0]
    if len(pts) < 2:
        return None
    # the straight line in closed form with exactly rounded sums (math.fsum), not LAPACK: the result
    # is the same to the bit on every BLAS kernel, so regenerating the committed tables changes nothing
    x = [math.log(p[0]) for p in pts]
    y = [math.log(p[1]) for p in pts]
    m = len(pts)
    xm, ym = math.fsum(x) / m, math.fsum(y) / m
    a = math.fsum((xi - xm) * (yi - ym) for xi, yi in zip(x, y)) / math.fsum((xi - xm) ** 2 for xi in x)
    b = ym - a * xm
    return {"exponent": float(a), "prefactor": float(math.exp(b)), "points": len(pts),
            "n_range": [int(min(p[0] for p in pts)), int(max(p[0] for p in pts))]}


def gather(folders) -> dict:
    """Everything the charts and tables need, by N (JSON-ready)."""
    from granfail.study.tables import collect, tabulate, wilson_interval
    rep = tabulate(folders)
    summaries, _ = collect(folders)
    by_n: dict[int, list] = {}
    for s in summaries:
        by_n.setdefault(s["n"], []).append(s)
    groups = []
    for g in rep.groups:
        ss = by_n[g.n]
        row = {"n": g.n, "seeds": len(ss), "failures": g.failures, "analysed": g.analysed,
               "mechanisms": {r.name: {"count": r.count, "total": r.total, "fraction": r.fraction, "low": r.low,
                                       "high": r.high, "paper_count": r.paper_count, "paper_total": r.paper_total}
                              for r in g.mechanisms},
               "kinds": {r.name: {"count": r.count, "total": r.total, "fraction": r.fraction, "low": r.low,
                                  "high": r.high} for r in g.kinds},
               "null_modes": {r.name: {"mean": r.mean, "sd": r.sd, "used": r.used, "paper": r.paper_mean}
                              for r in g.null_modes},
               "dynamic_tested": g.dynamic_tested, "dynamic_by_mechanism": g.dynamic_by_mechanism}
        for key in ("R_trigger", "t_trigger", "beta_total_fit", "beta_best_fit", "beta_theory", "H_initial",
                    *RATIO_KEYS, "cos_v_vth_during"):
            row[key] = _stat(s.get(key) for s in ss)
        # N PR: the number of grains taking part (see granfail.trigger.localisation)
        for key in DYNAMIC_KEYS:
            row[key] = _stat(s.get(key) for s in ss)
        # the share of the packings with a growing mode of each kind just before and after the trigger,
        # among those whose summary records the dynamics
        for key in ("divergent_modes_before", "divergent_modes_at", "flutter_pairs_before", "flutter_pairs_at"):
            vals = [s[key] for s in ss if isinstance(s.get(key), int)]
            k = sum(1 for v in vals if v > 0)
            lo, hi = wilson_interval(k, len(vals)) if vals else (None, None)
            row[f"with_{key}"] = {"count": k, "total": len(vals), "fraction": k / len(vals) if vals else None,
                                  "low": lo, "high": hi}
        row["grains_in_motion"] = _stat((_loc(s, "pr_motion") or math.nan) * s["n"] for s in ss)
        row["grains_in_mode"] = _stat((_loc(s, "pr_mode") or math.nan) * s["n"] for s in ss)
        row["pr_motion"] = _stat(_loc(s, "pr_motion") for s in ss)
        row["pr_mode"] = _stat(_loc(s, "pr_mode") for s in ss)
        row["wall_distance_rel"] = _stat(_loc(s, "wall_distance_rel") for s in ss)
        row["wall_distance"] = _stat(_loc(s, "wall_distance") for s in ss)
        row["cost_dem"] = _stat(s.get("wall_time") for s in ss)
        row["cost_analysis"] = _stat(s.get("trigger_analysis_time") for s in ss)
        row["steps"] = _stat(s.get("steps") for s in ss)
        row["dt"] = _stat(s.get("dt") for s in ss)["median"]
        row["dem_us_per_grain_step"] = _stat(
            1e6 * s["wall_time"] / (s["n"] * s["steps"]) for s in ss
            if isinstance(s.get("wall_time"), (int, float)) and s.get("steps"))
        groups.append(row)
    fit_groups = [g for g in groups if g["seeds"] >= 3]
    fits = {k: power_fit([g["n"] for g in fit_groups], [g[k]["median"] for g in fit_groups])
            for k in ("cost_dem", "cost_analysis", "steps")}
    # folders inside the repository by their path from its root: the file is the same in any checkout
    root = os.path.dirname(HERE)
    names = [os.path.relpath(f, root) if os.path.abspath(f).startswith(root + os.sep) else f for f in folders]
    rows = unclassified_rows(summaries)
    return {"folders": names, "groups": groups, "fits": fits, "sizing": sizing(groups, fits),
            "unclassified": rows, "unclassified_because": because_counts(rows, [g["n"] for g in groups])}


#: (summary key, column head) of the list of unclassified packings
UNCLASSIFIED_COLUMNS = (("unclassified_because", "why"), ("trigger_kind", "kind"),
                        ("null_modes_at", "null modes at"), ("divergent_modes_at", "divergent modes at"),
                        ("flutter_pairs_at", "flutter pairs at"), ("cos_v_vth_during", "cos(v, v_th) +0.2"),
                        ("v_along_vth_during", "v along v_th +0.2"), ("geometric_cancellation_at", "geometric share at"),
                        ("approach_d2w_ratio", "d2W ratio"), ("approach_compliance_ratio", "compliance ratio"))
#: the row of a packing whose summary predates the unclassified_because key
NOT_RECORDED = "not recorded"


def unclassified_rows(summaries) -> list:
    """Every unclassified packing: N, seed and the columns of UNCLASSIFIED_COLUMNS (why it stays:
    the code of granfail.trigger.classify.UNCLASSIFIED_BECAUSE, and what the rules and the
    large-packing test measured)."""
    rows = [{"n": s["n"], "seed": s.get("seed"), **{k: s.get(k) for k, _ in UNCLASSIFIED_COLUMNS}}
            for s in summaries if s.get("trigger_mechanism") == "unclassified"]
    for r in rows:
        r["unclassified_because"] = r["unclassified_because"] or NOT_RECORDED
    return sorted(rows, key=lambda r: (r["n"], r["seed"] if r["seed"] is not None else -1))


def because_counts(rows: list, ns: list) -> dict:
    """{code: {N: count}} of the unclassified rows, the codes in UNCLASSIFIED_BECAUSE's order."""
    from granfail.trigger.classify import UNCLASSIFIED_BECAUSE
    codes = [c for c in (*UNCLASSIFIED_BECAUSE, NOT_RECORDED) if any(r["unclassified_because"] == c for r in rows)]
    codes += sorted({r["unclassified_because"] for r in rows} - set(codes))
    return {c: {n: sum(1 for r in rows if r["n"] == n and r["unclassified_because"] == c) for n in ns}
            for c in codes}


#: probes of the costliest trigger analysis: 40 later status changes examined
#: one by one (ClassifyCriterion.max_later_changes), counted on an N = 128
#: seed: 86 with the spectrum, 249 without; then the search of the rest
#: (granfail.trigger.later): 8 scan and up to 7 bisection probes with the
#: spectrum (rest ~ 1000 changes), and the change it finds (2 + 5): 103 and
#: 254 (357 in all)
PROBES_WORST = {"spectrum": 103, "plain": 254}
#: loading time the replay covers (fine_before + fine_after, and the 0.2
#: probes around the trigger), in time units
REPLAY_TIME = 6.5


def sizing(groups: list, fits: dict) -> list:
    """Time and memory per seed at the N of SIZING_N, from measured costs.

    * DEM (one rank): the cost per grain-step measured at the largest N of
      the ensembles times N times the median steps to failure (the loading
      time to failure does not grow with N: the rate is proportional to
      the box, Eq. 6).
    * Trigger analysis: the costliest case, PROBES_WORST probes, each at
      the CPU time per probe of scaling/results/probe_cost.json (near-failure
      packings, with and without the spectrum; a power law through the
      measured N beyond them), plus the replay of REPLAY_TIME.
    * Memory: the LU factors of k from scaling/results/svd.json (the largest
      N, extrapolated as N log N) and the solver's peak near failure, which
      the SVD benchmark measured at 11x the factors at N = 65536 (the null
      bases of a few hundred modes).
    """
    if not groups:
        return []
    big = max(groups, key=lambda g: g["n"])
    us = big["dem_us_per_grain_step"]["median"]
    steps = statistics.median([g["steps"]["median"] for g in groups if g["steps"]["median"]])
    dt = statistics.median([g["dt"] for g in groups if g.get("dt")]) if any(g.get("dt") for g in groups) else None
    factor_mb, factor_n = _svd_factor_mb()
    probe = _probe_laws()
    rows = []
    for n in SIZING_N:
        row = {"n": n, "dem_hours": None, "analysis_hours": None, "factor_mb": None, "solver_peak_gb": None,
               "steps": steps, "us_per_grain_step": us, "probe_law": probe}
        if us:
            row["dem_hours"] = us * 1e-6 * n * steps / 3600
        if probe and us and dt:
            sec = sum(PROBES_WORST[k] * probe[k]["prefactor"] * n ** probe[k]["exponent"] for k in PROBES_WORST)
            sec += us * 1e-6 * n * REPLAY_TIME / dt
            row["analysis_hours"] = sec / 3600
        if factor_mb:
            row["factor_mb"] = factor_mb * (n * math.log(n)) / (factor_n * math.log(factor_n))
            row["solver_peak_gb"] = 11 * row["factor_mb"] / 1024
        row["state_mb"] = 200 * n / 2**20
        rows.append(row)
    return rows


def _probe_laws() -> dict | None:
    """Power laws of the CPU time per probe (plain, spectrum) from probe_cost.json."""
    import json
    try:
        with open(os.path.join(RESULTS, "probe_cost.json")) as fh:
            rows = json.load(fh)["rows"]
    except (OSError, ValueError, KeyError):
        return None
    # the medians of the rounds (a row without rounds holds one measurement)
    laws = {k: power_fit([r["n"] for r in rows], [r.get("median", r).get(f"{k}_cpu_s") for r in rows])
            for k in PROBES_WORST}
    return laws if all(laws.values()) else None


def _svd_factor_mb() -> tuple[float | None, int]:
    import json
    try:
        with open(os.path.join(RESULTS, "svd.json")) as fh:
            cases = json.load(fh)["cases"]
    except (OSError, ValueError, KeyError):
        return None, 1
    best = max((c for c in cases if c.get("factor_mb")), key=lambda c: c["n"], default=None)
    return (best["factor_mb"], best["n"]) if best else (None, 1)


# ------------------------------------------------------------------------------------------ charts

def _fr(c: dict | None) -> str:
    if not c or c.get("fraction") is None:
        return "-"
    return f"{c['count']}/{c['total']} ({c['low']:.2f}-{c['high']:.2f})"


def _ms(s: dict, digits: int = 2) -> str:
    if s["mean"] is None:
        return "-"
    sem = "" if s["sem"] is None else f" +- {s['sem']:.{digits}g}"
    return f"{s['mean']:.{digits}g}{sem} ({s['n']})"


def markdown(data: dict) -> str:
    g = data["groups"]
    head = "| N | " + " | ".join(str(x["n"]) for x in g) + " |\n|---|" + "---|" * len(g)
    out = ["# Trigger statistics against N", "",
           "Generated by `scaling/scaling_charts.py` from the summary.json files under "
           + ", ".join(f"`{f}`" for f in data["folders"]) + ". "
           "Fractions: count/total (68 % Wilson interval); means: mean +- standard error (number of packings).",
           "", "## Mechanisms (Table II extended)", "", head]
    for name in MECHANISM_ORDER:
        if name in ("divergence", "flutter") and not any(x["dynamic_tested"] for x in g):
            continue
        out.append(f"| {name} | " + " | ".join(_fr(x["mechanisms"].get(name)) for x in g) + " |")
    if any(x["dynamic_tested"] for x in g):
        out.append("| tested for divergence and flutter | " + " | ".join(
            f"{x['dynamic_tested']}/{x['analysed']}" for x in g) + " |")
    out.append("| paper | " + " | ".join(
        ", ".join(f"{k[:4]} {v['paper_count']}/{v['paper_total']}" for k, v in x["mechanisms"].items()
                  if v.get("paper_count") is not None) or "-" for x in g) + " |")
    out += ["", "## Nontrivial null modes (Table IV extended)", "", head]
    for when in ("before", "at", "during"):
        out.append(f"| {when} | " + " | ".join(
            "-" if x["null_modes"][when]["mean"] is None else
            f"{x['null_modes'][when]['mean']:.2f}" + (f" (paper {x['null_modes'][when]['paper']:.2f})"
                                                      if x["null_modes"][when]["paper"] is not None else "")
            for x in g) + " |")
    out += ["", "## Kinds of status change at the trigger", "", head]
    for name in sorted({k for x in g for k, v in x["kinds"].items() if v["count"]}):
        out.append(f"| {name} | " + " | ".join(_fr(x["kinds"].get(name)) for x in g) + " |")
    out += ["", "## Trigger, growth rate, localisation", "", head]
    for key, label in (("R_trigger", "R_trigger"), ("t_trigger", "t_trigger"), ("beta_total_fit", "beta (total fit)"),
                       ("beta_theory", "beta (Eq. 28)"), ("H_initial", "H at the loading start"),
                       ("grains_in_motion", "grains in motion (N PR)"), ("grains_in_mode", "grains in mode (N PR)"),
                       ("wall_distance_rel", "wall distance / half side"),
                       ("v_along_vth_before", "v along v_th / v_th, t_trigger - 0.2"),
                       ("v_along_vth_at", "v along v_th / v_th, just after"),
                       ("v_along_vth_during", "v along v_th / v_th, t_trigger + 0.2"),
                       ("cos_v_vth_during", "cos(v, v_th), t_trigger + 0.2")):
        out.append(f"| {label} | " + " | ".join(_ms(x[key], 3) for x in g) + " |")
    if any(x["with_divergent_modes_at"]["total"] for x in g):
        out += ["", "## The frozen-status dynamics and the quasi-static branch at the trigger", "", head]
        for key, label in (("with_divergent_modes_before", "with a divergent mode, just before"),
                           ("with_divergent_modes_at", "with a divergent mode, just after"),
                           ("with_flutter_pairs_before", "with a flutter pair, just before"),
                           ("with_flutter_pairs_at", "with a flutter pair, just after")):
            out.append(f"| {label} | " + " | ".join(_fr(x[key]) for x in g) + " |")
        for key, label in (("growth_over_damping_at", "growth / damping of a complex pair, just after"),
                           ("compliance_before", "compliance, norm of v_th over norm of f_ext_dot, t_trigger - 0.2"),
                           ("compliance_at", "compliance, just after"),
                           ):
            out.append(f"| {label} | " + " | ".join(_ms(x[key], 3) for x in g) + " |")
        # a ratio whose denominator v_th k v_th can come near 0: medians, not means
        for key, label in (("geometric_cancellation_before", "-v_th k_geo v_th / v_th k v_th, t_trigger - 0.2, median"),
                           ("geometric_cancellation_at", "the same, just after, median"),
                           ("geometric_cancellation_during", "the same, t_trigger + 0.2, median")):
            out.append(f"| {label} | " + " | ".join(
                "-" if x[key]["median"] is None else f"{x[key]['median']:.3g} ({x[key]['n']})" for x in g) + " |")
    if any(x["approach_d2w_ratio"]["n"] for x in g):
        out += ["", "## " + APPROACH, "", head]
        for key, label in (("approach_hill_lost", "Hill's condition first lost, fraction of t_trigger"),
                           ("approach_hill_negative", "directions of negative second-order work before the trigger"),
                           ("approach_d2w_ratio", "v_th k_tot v_th / v_th v_th, before the trigger over the start"),
                           ("approach_compliance_ratio", "compliance, before the trigger over the start"),
                           ("approach_avalanche_max_size", "largest avalanche up to the trigger, status changes"),
                           ("approach_avalanche_max_extent", "its extent, radius of gyration / diameter")):
            out.append(f"| {label} | " + " | ".join(
                "-" if x[key]["median"] is None else f"{x[key]['median']:.3g} ({x[key]['n']})" for x in g) + " |")
    if data.get("unclassified"):
        out += ["", "## Why the unclassified packings stay so (packings per code)", "", head]
        for code, by_n in data["unclassified_because"].items():
            out.append(f"| {code} | " + " | ".join(str(by_n.get(x["n"], 0)) for x in g) + " |")
        out += ["", "## Unclassified packings", "",
                "| N | seed | " + " | ".join(h for _, h in UNCLASSIFIED_COLUMNS) + " |",
                "|---|---|" + "---|" * len(UNCLASSIFIED_COLUMNS)]
        for r in data["unclassified"]:
            cells = [("-" if r[k] is None else f"{r[k]:.3g}" if isinstance(r[k], float) else str(r[k]))
                     for k, _ in UNCLASSIFIED_COLUMNS]
            out.append(f"| {r['n']} | {r['seed']} | " + " | ".join(cells) + " |")
    out += ["", "## Cost per seed (median wall time, s, as run)", "", head]
    for key, label in (("cost_dem", "DEM"), ("cost_analysis", "trigger analysis"), ("steps", "steps")):
        out.append(f"| {label} | " + " | ".join(
            "-" if x[key]["median"] is None else f"{x[key]['median']:.4g}" for x in g) + " |")
    out.append("")
    for key, f in data["fits"].items():
        if f:
            out.append(f"- {key}: ~ N^{f['exponent']:.2f} (N = {f['n_range'][0]}-{f['n_range'][1]}, "
                       f"{f['points']} sizes)")
    out += ["", "## Sizing for a cluster (per seed, extrapolated)", "",
            "| N | DEM on 1 rank (h) | trigger analysis, costliest (h) | LU factors of k (MB) | "
            "solver peak near failure (GB) | one state (MB) |",
            "|---|---|---|---|---|---|"]
    for r in data["sizing"]:
        def h(v):
            return "-" if v is None else f"{v:.3g}"
        out.append(f"| {r['n']} | {h(r['dem_hours'])} | {h(r['analysis_hours'])} | {h(r['factor_mb'])} | "
                   f"{h(r['solver_peak_gb'])} | {r['state_mb']:.3g} |")
    if data["sizing"]:
        r = data["sizing"][0]
        out += ["", f"From {r['us_per_grain_step']:.3g} us per grain-step (the largest N measured) and "
                f"{r['steps']:.3g} steps per seed (the median)." if r["us_per_grain_step"] else ""]
    return "\n".join(out) + "\n"


def import_summaries(source: str, dest: str = ENSEMBLES) -> int:
    """Copy the small result files of a study or ensemble folder (its
    n<N>/ensemble.json and n<N>/seed-S/summary.json; not the run files) into
    ``dest`` under the same names, each written atomically. Returns the
    number of summaries copied."""
    from granfail.io.jsonio import write_bytes_atomic
    copied = 0
    for nd in sorted(os.listdir(source)):
        src_n = os.path.join(source, nd)
        if not (nd.startswith("n") and nd[1:].isdigit() and os.path.isdir(src_n)):
            continue
        for root, dirs, files in os.walk(src_n):
            dirs[:] = [d for d in dirs if not d.endswith(".segments")]
            for name in ("summary.json", "ensemble.json"):
                if name in files:
                    rel = os.path.relpath(os.path.join(root, name), source)
                    target = os.path.join(dest, rel)
                    os.makedirs(os.path.dirname(target), exist_ok=True)
                    with open(os.path.join(root, name), "rb") as fh:
                        write_bytes_atomic(target, fh.read())
                    copied += name == "summary.json"
    return copied


def import_keys(source: str, keys: list[str], dest: str = ENSEMBLES) -> int:
    """Merge the trigger keys ``keys`` of the re-analysed summaries of a study or ensemble folder
    into the committed summaries of the same seeds under ``dest``, every other key kept as it is
    (a re-analysis that adds a measure changes only that measure). A key is placed where the
    source has it. Refuses (ValueError) a seed whose trigger mechanism or nontrivial null-mode
    counts differ between the two, since its other keys would then be stale. Returns the number
    of summaries updated."""
    from granfail.io.jsonio import write_json_atomic
    same = ("trigger_mechanism", "null_modes_before", "null_modes_at", "null_modes_during")
    updated = 0
    for nd in sorted(os.listdir(source)):
        src_n = os.path.join(source, nd)
        if not (nd.startswith("n") and nd[1:].isdigit() and os.path.isdir(os.path.join(dest, nd))):
            continue
        for seed in sorted(os.listdir(src_n)):
            src, target = os.path.join(src_n, seed, "summary.json"), os.path.join(dest, nd, seed, "summary.json")
            if not (os.path.isfile(src) and os.path.isfile(target)):
                continue
            with open(src) as fh:
                new = json.load(fh)
            with open(target) as fh:
                old = json.load(fh)
            if "trigger_mechanism" not in old:
                continue
            if any(new.get(k) != old.get(k) for k in same):
                raise ValueError(f"{nd}/{seed}: the re-analysis changes "
                                 + ", ".join(k for k in same if new.get(k) != old.get(k)))
            merged = {}
            for k in new:
                if k in keys:
                    merged[k] = new[k]
                elif k in old:
                    merged[k] = old[k]
            merged.update({k: v for k, v in old.items() if k not in merged})
            write_json_atomic(target, merged)
            updated += 1
    return updated


def main(argv=None) -> int:
    from granfail.cli.grammar import ArgumentParser
    from granfail.io.jsonio import emit_json, write_bytes_atomic, write_json_atomic
    ap = ArgumentParser(prog="scaling/scaling_charts.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="*", metavar="FOLDER", help=f"ensemble folders (default: every n*/ in "
                                                                 f"{os.path.relpath(ENSEMBLES)})")
    ap.add_argument("--out", default=RESULTS, metavar="DIR", help="where the tables and charts go")
    ap.add_argument("--json", metavar="PATH|-", help="also write the data as JSON to PATH ('-': stdout)")
    ap.add_argument("--import", dest="imports", action="append", default=[], metavar="DIR",
                    help="first copy the summaries of the study or ensemble folder DIR (its n<N>/...) into "
                         f"{os.path.relpath(ENSEMBLES)}")
    ap.add_argument("--import-keys", metavar="DIR:KEY,KEY", action="append", default=[],
                    help="first merge these trigger keys of the re-analysed summaries of DIR into the committed "
                         "summaries of the same seeds, every other key unchanged")
    ap.add_argument("--page", metavar="PATH", help="also rebuild the scaling tables and the sizing table of "
                                                  "this page (between its markers; readme_tables.py), e.g. "
                                                  "docs/results/scaling.md")
    args = ap.parse_args(argv)
    if args.page and not os.path.isfile(args.page):
        ap.error(f"--page {args.page}: no such file")
    for src in args.imports:
        if not os.path.isdir(src):
            ap.error(f"--import {src}: no such folder")
        print(f"scaling_charts: {import_summaries(src)} summaries from {src}", file=sys.stderr)
    for spec in args.import_keys:
        src, _, keys = spec.rpartition(":")
        if not os.path.isdir(src) or not keys:
            ap.error(f"--import-keys {spec}: expected DIR:KEY,KEY with an existing DIR")
        try:
            n = import_keys(src, keys.split(","))
        except ValueError as e:
            ap.error(f"--import-keys {spec}: {e}")
        print(f"scaling_charts: {keys} merged into {n} summaries from {src}", file=sys.stderr)
    folders = args.folders or sorted((os.path.join(ENSEMBLES, d) for d in os.listdir(ENSEMBLES)
                                      if d.startswith("n") and d[1:].isdigit()), key=lambda p: int(p.rsplit("n", 1)[1]))
    data = gather(folders)
    os.makedirs(args.out, exist_ok=True)
    write_json_atomic(os.path.join(args.out, "scaling_tables.json"), data)
    md = markdown(data)
    write_bytes_atomic(os.path.join(args.out, "scaling_tables.md"), md.encode())
    if args.page:
        from readme_tables import page_blocks, update_page
        with open(args.page) as fh:
            text = fh.read()
        write_bytes_atomic(args.page, update_page(text, page_blocks(md)).encode())
    for name, fn in (("mechanisms", chart_mechanisms), ("null_modes", chart_null_modes), ("kinds", chart_kinds),
                     ("trigger", chart_trigger), ("localisation", chart_localisation), ("cost", chart_cost),
                     ("dynamics", chart_dynamics), ("approach", chart_approach)):
        fn(data, os.path.join(args.out, f"scaling_{name}.png"))
    if args.json:
        emit_json(args.json, data)
    print(f"scaling_charts: {len(data['groups'])} N from {len(folders)} folder(s) -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
