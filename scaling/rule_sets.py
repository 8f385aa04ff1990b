"""Table II under both rule sets of the trigger classification: the project's and the paper's (Sec. V E).

    python scaling/rule_sets.py --ensembles runs/n16 runs/n32 runs/n64 \
        --json scaling/results/rule_sets.json --md scaling/results/rule_sets.md

Every run folder (``seed-*/`` with run.h5) of each ensemble is analysed again
by :func:`granfail.trigger.analysis.analyze_run` with
``ClassifyCriterion(rule_set="paper")``; the project's mechanism is that of
the same call with the default rules (so both come from the same code and
probes; nothing is written into the run folders); ``paper_literal`` is the
paper's tests in the order Sec. V E names them (the classify module says
why ``paper`` tests the null mode before the weak instability). Table II
per N under each set with two-sided Fisher p-values against the paper's
counts, and the packings on which the project's and the paper's sets
disagree with both reasons. The paper leaves its thresholds open (how far
``vkv/vv`` and ``v_th k v_th`` must diverge, how persistent an instability of
the motion must be, how close to 1 the overlap); ``--sensitivity`` repeats
the paper's set at other values of each, one at a time.
"""
from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import os
import sys

from granfail.study import paper_values as PV
from granfail.study.tables import fisher_p
from granfail.trigger.analysis import analyze_run
from granfail.trigger.classify import ClassifyCriterion
from granfail.trigger.options import TriggerOptions
from provenance import provenance

MECHANISMS = ("ambushed", "null_mode", "instability", "divergence", "flutter", "unclassified")
#: one threshold of the paper's set changed at a time (--sensitivity)
VARIANTS = {"divergence_min": (0.25, 0.75), "follow_fraction": (0.3, 0.7), "overlap_min": (0.8, 0.95)}


def _runs(folder: str) -> list:
    runs = sorted(glob.glob(os.path.join(folder, "seed-*", "run.h5")))
    if not runs:
        raise SystemExit(f"rule_sets.py: error: {folder}: no seed-*/run.h5")
    return runs


def _classify(run: str, criterion: ClassifyCriterion) -> dict:
    rep = analyze_run(run, TriggerOptions(rules=criterion))
    return {"mechanism": rep.mechanism, "reason": rep.reason}


def analyse(folders, sensitivity: bool, progress=print) -> dict:
    out = {"groups": []}
    sets = {"project": ClassifyCriterion(), "paper": ClassifyCriterion(rule_set="paper"),
            "paper_literal": ClassifyCriterion(rule_set="paper_literal")}
    if sensitivity:
        for name, values in VARIANTS.items():
            for v in values:
                sets[f"paper {name}={v:g}"] = dataclasses.replace(sets["paper"], **{name: v})
    for folder in folders:
        runs = _runs(folder)
        with open(os.path.join(os.path.dirname(runs[0]), "summary.json")) as fh:
            n = int(json.load(fh)["n"])
        packings = []
        for run in runs:
            seed = os.path.basename(os.path.dirname(run))
            entry = {"seed": seed}
            for name, crit in sets.items():
                entry[name] = _classify(run, crit)
            progress(f"N = {n} {seed}: project {entry['project']['mechanism']}, paper {entry['paper']['mechanism']}")
            packings.append(entry)
        paper = PV.MECHANISM_COUNTS.get(n)
        table = {}
        for name in sets:
            counts = {m: sum(1 for p in packings if p[name]["mechanism"] == m) for m in MECHANISMS}
            row = {"counts": counts, "total": len(packings)}
            if paper:
                row["p"] = {m: fisher_p(counts[m], len(packings), paper[m], paper["total"])
                            for m in PV.MECHANISMS}
            table[name] = row
        disagree = [{"seed": p["seed"], "project": p["project"], "paper": p["paper"]}
                    for p in packings if p["project"]["mechanism"] != p["paper"]["mechanism"]]
        out["groups"].append({"n": n, "folder": folder, "paper": paper, "table": table, "disagree": disagree,
                              "packings": packings})
    return out


def markdown(res: dict) -> str:
    lines = ["# Table II under the project's and the paper's rule sets", "",
             f"Made by `{res['provenance']['command']}` at commit {res['provenance']['commit'][:10]}"
             + (" with uncommitted changes" if res["provenance"].get("uncommitted_changes") else "")
             + f" on {res['provenance']['host']} ({res['provenance']['date']}).", ""]
    for g in res["groups"]:
        lines += [f"## N = {g['n']} ({g['table']['project']['total']} packings)", "",
                  "| rule set | " + " | ".join(MECHANISMS) + " |", "|---|" + "---|" * len(MECHANISMS)]
        if g["paper"]:
            lines.append("| paper's Table II | " + " | ".join(
                str(g["paper"].get(m, "-")) for m in MECHANISMS) + " |")
        for name, row in g["table"].items():
            cells = []
            for m in MECHANISMS:
                p = row.get("p", {}).get(m)
                cells.append(f"{row['counts'][m]}" + (f" (p = {p:.2g})" if p is not None else ""))
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines += ["", f"Packings on which the two sets disagree: {len(g['disagree'])}", ""]
        for d in g["disagree"]:
            lines.append(f"- {d['seed']}: project **{d['project']['mechanism']}** ({d['project']['reason']}); "
                         f"paper **{d['paper']['mechanism']}** ({d['paper']['reason']})")
        lines.append("")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ensembles", nargs="+", required=True, help="ensemble folders (seed-*/run.h5)")
    ap.add_argument("--json", required=True, help="results file (JSON)")
    ap.add_argument("--md", required=True, help="results page (Markdown)")
    ap.add_argument("--sensitivity", action="store_true", help="also the paper's set at other thresholds")
    args = ap.parse_args(argv)
    for f in args.ensembles:
        if not os.path.isdir(f):
            ap.error(f"--ensembles {f}: not a folder")
    res = analyse(args.ensembles, args.sensitivity)
    res["provenance"] = provenance("rule_sets.py", argv)
    with open(args.json + ".part", "w") as fh:
        json.dump(res, fh, indent=1)
    os.replace(args.json + ".part", args.json)
    with open(args.md + ".part", "w") as fh:
        fh.write(markdown(res))
    os.replace(args.md + ".part", args.md)
    print(markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
