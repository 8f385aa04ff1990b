"""``granfail table``: the paper's tables from an ensemble's summary.json files.

    granfail table DIR [DIR ...] [--json PATH|-]

Reads only the ``summary.json`` files found under the folders (a run folder,
an ensemble folder, or any tree of them; nothing is recomputed, so a
re-analysed ensemble is tabulated again without rerunning it), groups the
packings by N and prints, each beside the value of the paper
(:mod:`granfail.study.paper_values`):

* Table II: how many packings fail through each trigger mechanism, with a
  68.27 % (one sigma) Wilson score interval of the fraction;
* the kinds of status change at the trigger (Sec. V E);
* Table III: mean number of circuits of each length at the trigger, and at
  the loading start (``circuits_initial``);
* Table IV: mean number of nontrivial null modes before, at and during failure;
* Table V: beta and the contributions to the second derivative of E_kin;
* the means and standard deviations of t_trigger, R_trigger, the initial
  hyperstatic number H, beta (observed, Eq. 28, best fit) and n_f.n_v.

Beside each paper value stands the two-sided p-value of a test of "ours and
the paper's are samples of the same population", which, unlike our interval
alone, counts the paper's own sampling error (its ensembles are as small as
ours): Fisher's exact test for a count (Table II, the kinds), Welch's t-test
from the two means and standard deviations where the paper gives a spread
(t_trigger, R_trigger, beta, Table V), and, for a mean number per packing
given without spread (Tables III and IV), the conditional test of two
Poisson rates (our total count is binomial given the sum of both, with
probability n_ours / (n_ours + n_paper)), the paper's total being its mean
times its number of packings, rounded. The paper's numbers of packings are
those of Table II (26, 19, 17). p < 0.05 flags a difference that sampling
alone explains only rarely.

Only packings that failed enter the statistics: a run without a detected
failure (whose trigger analysis leaves ``trigger_mechanism =
"unclassified"``) is not counted in Table II nor anywhere else; it is
counted under "missing" in every statistic, and their number and seeds are
``no_failure`` and ``no_failure_seeds`` of its N (printed under Table II).
A key a failed packing's summary lacks (one not yet analysed) is likewise
left out of that statistic and counted under "missing"; a statistic without
any value reads "n/a". Standard deviations are the sample ones (n - 1 in
the denominator).

Each packing is counted once. A summary.json reached twice (folders that
overlap, links) is read once; and the same packing in two folders (a copied
run, an ensemble tabulated with a copy of it) is recognised by N, its seed
and the values its configuration determines (:data:`IDENTITY_KEYS`: the DEM
is deterministic, so two runs of one configuration and seed agree on all of
them to the bit, and runs of different configurations do not): the first
found, in the order of the folders given, is counted, the others are listed
as ``duplicates`` ({"kept", "duplicate", "n", "seed"}) and printed as
"duplicate: ... counted once".
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import statistics
from dataclasses import dataclass, field

from . import paper_values as PV

__all__ = ["TableError", "TableReport", "GroupTable", "CountRow", "MeanRow", "SampleStats",
           "sample_stats", "collect", "tabulate",
           "wilson_interval", "fisher_p", "welch_p", "poisson_p", "CONFIDENCE", "format_report"]

#: confidence level of the binomial intervals: one standard deviation of a normal
CONFIDENCE = 0.6827
SUMMARY = "summary.json"
KINDS = ("sliding", "opening", "closing", "sticking", "reversal", "compound", "none")
CIRCUIT_KEYS = ("3", "4", "5", "6", "7", "8", "9", ">9", "even", "odd")
ENERGY_KEYS = ("imbalance", "load", "vkv", "geometric", "sum")
#: the summary keys that identify a packing: N, the seed, and what its configuration determines
IDENTITY_KEYS = ("n", "seed", "dt", "box_length", "f0", "loading_rate", "ke_after_compression",
                 "ke_after_settling", "prepared_box", "compress_time_used", "failure_detected", "failure_time",
                 "R_failure", "stopped_because", "events", "steps")
SCALAR_KEYS = ("t_trigger", "R_trigger", "H_initial", "H_before", "H_at", "H_after", "beta_total_fit",
               "beta_theory", "beta_best_fit", "nf_dot_nv", "v_along_vth_before", "v_along_vth_at",
               "v_along_vth_during", "cos_v_vth_during")


class TableError(ValueError):
    """A folder to tabulate that does not exist or holds no summary."""


# --------------------------------------------------------------------------- statistics

def wilson_interval(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The Wilson score interval of a binomial fraction k/n (without continuity
    correction), from scipy.stats.binomtest."""
    from scipy.stats import binomtest
    ci = binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def _number(v) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    v = float(v)
    return v if math.isfinite(v) else None


@dataclass(frozen=True)
class SampleStats:
    """Count, mean, sample standard deviation, standard error of the mean
    and median of the finite numbers of a sample (None where undefined)."""

    n: int
    mean: float | None
    sd: float | None
    sem: float | None
    median: float | None


def sample_stats(values) -> SampleStats:
    """:class:`SampleStats` of the finite real numbers among ``values``
    (bools, None, NaN, inf and non-numbers are left out)."""
    xs = [x for x in (_number(v) for v in values) if x is not None]
    if not xs:
        return SampleStats(0, None, None, None, None)
    sd = statistics.stdev(xs) if len(xs) > 1 else None
    return SampleStats(len(xs), statistics.fmean(xs), sd, sd / math.sqrt(len(xs)) if sd is not None else None,
                       statistics.median(xs))


@dataclass
class CountRow:
    """How many packings of a group have one value of a category (a trigger
    mechanism, a kind of status change), among ``total`` that have one."""

    name: str
    count: int
    total: int
    fraction: float | None
    low: float | None  # the 68.27 % Wilson interval of the fraction
    high: float | None
    paper_count: int | None = None
    paper_total: int | None = None
    paper_fraction: float | None = None
    paper_inside: bool | None = None  # the paper's fraction lies in our interval
    p_value: float | None = None  # Fisher's exact test, two-sided, ours against the paper's count


@dataclass
class MeanRow:
    """Mean and sample standard deviation of one quantity over a group."""

    name: str
    mean: float | None
    sd: float | None
    used: int  # packings with a value
    missing: int  # packings without one
    paper_mean: float | None = None
    paper_sd: float | None = None
    paper_source: str = ""
    p_value: float | None = None  # two-sided, ours against the paper's (the test in ``p_test``)
    p_test: str = ""  # "welch" (the paper gives a spread), "poisson" (a count per packing) or ""


@dataclass
class GroupTable:
    """Every table for the packings of one N."""

    n: int
    seeds: list = field(default_factory=list)
    failures: int = 0  # summaries with failure_detected
    analysed: int = 0  # of those, the ones with a trigger_mechanism
    no_failure: int = 0  # summaries without a detected failure: in no statistic, counted as missing
    no_failure_seeds: list = field(default_factory=list)
    mechanisms: list = field(default_factory=list)  # CountRow, Table II
    kinds: list = field(default_factory=list)  # CountRow, Sec. V E
    circuits: list = field(default_factory=list)  # MeanRow, Table III
    circuits_initial: list = field(default_factory=list)  # MeanRow, Table III at the loading start
    null_modes: list = field(default_factory=list)  # MeanRow, Table IV
    null_modes_with_loops: list = field(default_factory=list)  # MeanRow, Table IV counting Fig. 5's loops
    friction_null_modes: list = field(default_factory=list)  # MeanRow, null modes beyond the pebble count
    # what the large-packing classes' test (divergence, flutter, or neither: "none") says of the packings of
    # each mechanism: {mechanism: {verdict: count}}, over the summaries that record the test
    dynamic_by_mechanism: dict = field(default_factory=dict)
    dynamic_tested: int = 0
    energy_total_fit: list = field(default_factory=list)  # MeanRow, Table V
    energy_best_fit: list = field(default_factory=list)
    scalars: list = field(default_factory=list)  # MeanRow


@dataclass
class TableReport:
    """What ``granfail table`` prints (``--json`` writes :meth:`to_dict`)."""

    folders: list
    confidence: float = CONFIDENCE
    interval: str = "Wilson score interval (scipy.stats.binomtest, method='wilson')"
    groups: list = field(default_factory=list)  # GroupTable, by N
    unreadable: list = field(default_factory=list)  # [path, reason]
    duplicates: list = field(default_factory=list)  # {"kept", "duplicate", "n", "seed"}: counted once

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _count_rows(values: list, names, paper: dict | None, extra_names=()) -> list:
    """CountRows of the categories ``names`` (plus any other value seen)."""
    total = len(values)
    seen = list(names) + [x for x in extra_names if x not in names]
    seen += sorted({v for v in values if v not in seen})
    paper_total = None
    if paper is not None:
        paper_total = paper.get("total", sum(v for k, v in paper.items() if k != "total"))
    rows = []
    for name in seen:
        k = sum(1 for v in values if v == name)
        lo, hi = wilson_interval(k, total) if total else (None, None)
        row = CountRow(name=name, count=k, total=total, fraction=k / total if total else None, low=lo, high=hi)
        if paper is not None and name in paper:
            row.paper_count, row.paper_total = paper[name], paper_total
            row.paper_fraction = paper[name] / paper_total
            if lo is not None:
                row.paper_inside = bool(lo <= row.paper_fraction <= hi)
                row.p_value = fisher_p(k, total, row.paper_count, paper_total)
        rows.append(row)
    return rows


def fisher_p(k: int, n: int, k_paper: int, n_paper: int) -> float:
    """Two-sided p-value of Fisher's exact test that k/n and k_paper/n_paper are one binomial fraction."""
    from scipy.stats import fisher_exact
    return float(fisher_exact([[k, n - k], [k_paper, n_paper - k_paper]]).pvalue)


def welch_p(mean: float, sd: float, n: int, mean_paper: float, sd_paper: float, n_paper: int) -> float | None:
    """Two-sided p-value of Welch's t-test from two means, sample standard deviations and sizes."""
    from scipy.stats import ttest_ind_from_stats
    if n < 2 or n_paper < 2 or (sd == 0 and sd_paper == 0):
        return None
    return float(ttest_ind_from_stats(mean, sd, n, mean_paper, sd_paper, n_paper, equal_var=False).pvalue)


def poisson_p(total: int, n: int, total_paper: int, n_paper: int) -> float | None:
    """Two-sided p-value that two Poisson counts, summed over n and n_paper packings, have one rate:
    given their sum, ours is binomial with probability n / (n + n_paper)."""
    from scipy.stats import binomtest
    if total + total_paper == 0:
        return 1.0
    return float(binomtest(total, total + total_paper, n / (n + n_paper)).pvalue)


def _mean_row(name: str, values: list, size: int, paper: PV.Stat | None = None, paper_n: int | None = None,
              counts: bool = False) -> MeanRow:
    """Mean and sample sd of the numbers among ``values``; beside the paper's ``paper`` (over
    ``paper_n`` packings), the p-value of Welch's test where the paper gives a spread, else, for
    ``counts`` (integers per packing), of the Poisson rate test."""
    xs = [x for x in (_number(v) for v in values) if x is not None]
    st = sample_stats(xs)
    mean, sd = st.mean, st.sd
    row = MeanRow(name=name, mean=mean, sd=sd, used=st.n, missing=size - st.n)
    if paper is not None:
        row.paper_mean, row.paper_sd, row.paper_source = paper.mean, paper.sd, paper.source
        if paper_n and xs:
            if paper.sd is not None and sd is not None:
                row.p_value, row.p_test = welch_p(mean, sd, len(xs), paper.mean, paper.sd, paper_n), "welch"
            elif paper.sd is None and counts and all(x == int(x) and x >= 0 for x in xs):
                row.p_value = poisson_p(int(sum(xs)), len(xs), int(round(paper.mean * paper_n)), paper_n)
                row.p_test = "poisson"
    return row


def _sub(summary: dict, *keys):
    """summary[k1][k2]... or None where any level is missing."""
    v = summary
    for k in keys:
        if not isinstance(v, dict):
            return None
        v = v.get(k)
    return v


def tabulate_group(n: int, summaries: list) -> GroupTable:
    """The tables of one N from its summaries; only the packings that failed
    are counted, the others are missing from every statistic."""
    size = len(summaries)
    g = GroupTable(n=n, seeds=sorted(s.get("seed") for s in summaries if isinstance(s.get("seed"), int)))
    failed = [s for s in summaries if s.get("failure_detected") is True]
    g.failures, g.no_failure = len(failed), size - len(failed)
    g.no_failure_seeds = sorted(s.get("seed") for s in summaries
                                if s.get("failure_detected") is not True and isinstance(s.get("seed"), int))
    summaries = failed
    mech = [s["trigger_mechanism"] for s in summaries if isinstance(s.get("trigger_mechanism"), str)]
    g.analysed = len(mech)
    # the large-packing classes get rows (zeros included) where some summary records their test
    dyn = ("divergence", "flutter") if any("dynamic_mechanism" in s for s in summaries) else ()
    g.mechanisms = _count_rows(mech, PV.MECHANISMS, PV.MECHANISM_COUNTS.get(n), extra_names=dyn + ("unclassified",))
    kinds = [s["trigger_kind"] for s in summaries if isinstance(s.get("trigger_kind"), str)]
    g.kinds = _count_rows(kinds, KINDS, PV.STATUS_CHANGE_KINDS if n == 16 else None)
    paper_n = PV.MECHANISM_COUNTS.get(n, {}).get("total")
    paper_c = {k: PV.Stat(v, None, PV.CIRCUITS_SOURCE) for k, v in PV.CIRCUITS.get(n, {}).items()}
    paper_c.update({k: PV.Stat(v, None, PV.CIRCUIT_PARITY_SOURCE) for k, v in PV.CIRCUIT_PARITY.get(n, {}).items()})
    g.circuits = [_mean_row(k, [_sub(s, "circuits", k) for s in summaries], size, paper_c.get(k), paper_n, True)
                  for k in CIRCUIT_KEYS]
    g.circuits_initial = [_mean_row(k, [_sub(s, "circuits_initial", k) for s in summaries], size, paper_c.get(k),
                                    paper_n, True) for k in CIRCUIT_KEYS]
    paper_nm = PV.NULL_MODES.get(n, {})
    g.null_modes = [_mean_row(k, [s.get(f"null_modes_{k}") for s in summaries], size,
                              PV.Stat(paper_nm[k], None, PV.NULL_MODES_SOURCE) if k in paper_nm else None,
                              paper_n, True)
                    for k in ("before", "at", "during")]
    # the same with the rotation-only mechanisms (Fig. 5's loops) counted: the paper calls such a loop "a
    # null mode that does not cause failure", so its Table IV most plausibly includes them; summaries
    # from before the loops were recorded have no value here and are left out of these rows
    g.null_modes_with_loops = [
        _mean_row(k, [None if s.get(f"null_modes_{k}") is None or s.get(f"null_loops_{k}") is None
                      else s[f"null_modes_{k}"] + s[f"null_loops_{k}"] for s in summaries], size,
                  PV.Stat(paper_nm[k], None, PV.NULL_MODES_SOURCE) if k in paper_nm else None, paper_n, True)
        for k in ("before", "at", "during")]
    # the null modes the topology does not give (null dimension of k minus the pebble game's count) at
    # Table IV's times; summaries made without the pebble count have no value here
    g.friction_null_modes = [_mean_row(k, [s.get(f"friction_null_modes_{k}") for s in summaries], size)
                             for k in ("before", "at", "during")]
    tested = [s for s in summaries if "dynamic_mechanism" in s and isinstance(s.get("trigger_mechanism"), str)]
    g.dynamic_tested = len(tested)
    for s in tested:
        row = g.dynamic_by_mechanism.setdefault(s["trigger_mechanism"], {})
        verdict = s["dynamic_mechanism"] or "none"
        row[verdict] = row.get(verdict, 0) + 1
    beta_key = {"total_fit": "beta_theory", "best_fit": "beta_best_fit"}
    for fit in ("total_fit", "best_fit"):
        paper = PV.ENERGY_CONTRIBUTIONS[fit] if n == 16 else {}
        rows = [_mean_row("beta", [s.get(beta_key[fit]) for s in summaries], size, paper.get("beta"), paper_n)]
        rows += [_mean_row(k, [_sub(s, "energy_contributions", fit, k) for s in summaries], size, paper.get(k),
                           paper_n) for k in ENERGY_KEYS]
        setattr(g, f"energy_{fit}", rows)
    g.scalars = [_mean_row(k, [s.get(k) for s in summaries], size, PV.SCALARS.get(k) if n == 16 else None, paper_n)
                 for k in SCALAR_KEYS]
    return g


# --------------------------------------------------------------------------- reading

def _summary_paths(folder: str):
    if os.path.isfile(folder):
        yield folder
        return
    for root, dirs, files in os.walk(folder):
        dirs[:] = sorted(d for d in dirs if not d.endswith(".segments"))
        if SUMMARY in files:
            yield os.path.join(root, SUMMARY)


def packing_key(summary: dict) -> str:
    """What identifies a summary's packing (:data:`IDENTITY_KEYS`), as one string."""
    return json.dumps([summary.get(k) for k in IDENTITY_KEYS])


def collect(folders, duplicates: list | None = None) -> tuple[list, list]:
    """(summaries, unreadable [path, reason]) of every summary.json under the
    folders: each file once, and each packing once (:func:`packing_key`); a
    packing found again is left out and, if ``duplicates`` is a list,
    recorded in it as {"kept", "duplicate", "n", "seed"} (paths)."""
    seen, summaries, bad = set(), [], []
    packings: dict[str, str] = {}  # packing_key -> the path counted
    for folder in folders:
        if not os.path.exists(folder):
            raise TableError(f"{folder}: no such file or folder")
        for path in _summary_paths(folder):
            real = os.path.realpath(path)
            if real in seen:
                continue
            seen.add(real)
            try:
                with open(path) as fh:
                    s = json.load(fh)
            except (OSError, ValueError, UnicodeDecodeError) as e:
                bad.append([path, str(getattr(e, "strerror", None) or e).splitlines()[0]])
                continue
            if not isinstance(s, dict) or not isinstance(s.get("n"), int) or isinstance(s.get("n"), bool):
                bad.append([path, "not a run summary (no integer 'n')"])
                continue
            key = packing_key(s)
            if key in packings:
                if duplicates is not None:
                    duplicates.append({"kept": packings[key], "duplicate": path, "n": s["n"], "seed": s.get("seed")})
                continue
            packings[key] = path
            summaries.append(s)
    return summaries, bad


def tabulate(folders) -> TableReport:
    """The report of every summary under ``folders``."""
    folders = list(folders)
    duplicates: list = []
    summaries, bad = collect(folders, duplicates)
    if not summaries:
        raise TableError(f"{', '.join(folders)}: no readable summary.json found"
                         + (f" ({len(bad)} unreadable)" if bad else ""))
    by_n: dict[int, list] = {}
    for s in summaries:
        by_n.setdefault(s["n"], []).append(s)
    return TableReport(folders=folders, groups=[tabulate_group(n, by_n[n]) for n in sorted(by_n)], unreadable=bad,
                       duplicates=duplicates)


# --------------------------------------------------------------------------- text

def _f(x, digits=2) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def _pm(mean, sd, digits=2) -> str:
    if mean is None:
        return "n/a"
    return _f(mean, digits) if sd is None else f"{_f(mean, digits)} +- {_f(sd, digits)}"


def _p(p: float | None) -> str:
    return "-" if p is None else (f"{p:.3f}" if p >= 0.001 else f"{p:.0e}")


def _count_lines(title: str, rows: list, source: str) -> list:
    out = [title, f"  {'':<14}{'ours':>8}  {'fraction [68% interval]':<26}{'paper':>8}  {'fraction':>8}  inside"
                  f"  p (Fisher)"]
    for r in rows:
        ours = f"{r.count}/{r.total}"
        frac = "n/a" if r.fraction is None else f"{r.fraction:.2f} [{r.low:.2f}, {r.high:.2f}]"
        paper = "-" if r.paper_count is None else f"{r.paper_count}/{r.paper_total}"
        pf = "-" if r.paper_fraction is None else f"{r.paper_fraction:.2f}"
        inside = "-" if r.paper_inside is None else ("yes" if r.paper_inside else "no")
        out.append(f"  {r.name:<14}{ours:>8}  {frac:<26}{paper:>8}  {pf:>8}  {inside:<6}  {_p(r.p_value)}")
    if source:
        out.append(f"  (paper: {source})")
    return out


def _mean_lines(title: str, rows: list, digits: int = 2) -> list:
    out = [title, f"  {'':<16}{'ours (mean +- sd)':>22}  {'used':>5} {'missing':>7}  {'paper':>16}  "
                  f"{'p (test)':<16}  source"]
    for r in rows:
        paper = "-" if r.paper_mean is None else _pm(r.paper_mean, r.paper_sd, digits)
        p = "-" if r.p_value is None else f"{_p(r.p_value)} ({r.p_test})"
        out.append(f"  {r.name:<16}{_pm(r.mean, r.sd, digits):>22}  {r.used:>5} {r.missing:>7}  {paper:>16}  "
                   f"{p:<16}  {r.paper_source or '-'}")
    return out


def _seed_list(seeds: list) -> str:
    return ("seed " if len(seeds) == 1 else "seeds ") + ", ".join(map(str, seeds))


def _missing_lines(g: GroupTable) -> list:
    """The packings Table II leaves out, and why."""
    out = []
    if g.no_failure:
        out.append(f"  missing from Table II: {g.no_failure} packing{'s' if g.no_failure > 1 else ''} without a "
                   f"detected failure ({_seed_list(g.no_failure_seeds)})")
    if g.failures > g.analysed:
        k = g.failures - g.analysed
        out.append(f"  missing from Table II: {k} failed packing{'s' if k > 1 else ''} without the trigger analysis")
    return out


def _dynamic_lines(g: GroupTable) -> list:
    """The large-packing classes' test against the mechanism (its rows only where summaries record it)."""
    if not g.dynamic_tested:
        return []
    verdicts = ("divergence", "flutter", "none")
    out = [f"Growing modes of the frozen-status dynamics followed by the motion, by mechanism "
           f"({g.dynamic_tested} packings tested)",
           f"  {'':<16}" + "".join(f"{v:>12}" for v in verdicts)]
    for mech, row in sorted(g.dynamic_by_mechanism.items()):
        out.append(f"  {mech:<16}" + "".join(f"{row.get(v, 0):>12}" for v in verdicts))
    return out


def format_report(rep: TableReport) -> str:
    lines = [f"granfail table: {', '.join(rep.folders)}",
             f"binomial intervals: {rep.interval} at {100 * rep.confidence:.2f} %"]
    for path, reason in rep.unreadable:
        lines.append(f"unreadable: {path} ({reason})")
    for d in rep.duplicates:
        lines.append(f"duplicate: {d['duplicate']} is the packing of {d['kept']} (N = {d['n']}, seed {d['seed']}); "
                     "counted once")
    for g in rep.groups:
        lines += ["", f"=== N = {g.n}: {len(g.seeds)} packings, {g.failures} with a detected failure, "
                      f"{g.analysed} with a trigger mechanism"]
        lines += _count_lines("Table II: trigger mechanisms", g.mechanisms,
                              PV.MECHANISM_SOURCE if g.n in PV.MECHANISM_COUNTS else "")
        lines += _missing_lines(g)
        lines += _count_lines("Kinds of status change at the trigger", g.kinds,
                              PV.STATUS_CHANGE_SOURCE if g.n == 16 else "")
        lines += _mean_lines("Table III: circuits per packing at the trigger", g.circuits)
        lines += _mean_lines("Table III: circuits per packing at the loading start", g.circuits_initial)
        lines += _mean_lines("Table IV: nontrivial null modes (t_trigger - 0.2, t_trigger, t_trigger + 0.2)",
                             g.null_modes)
        if any(r.used for r in g.null_modes_with_loops):
            lines += _mean_lines("Table IV with the rotation loops of Fig. 5 counted", g.null_modes_with_loops)
        if any(r.used for r in g.friction_null_modes):
            lines += _mean_lines("Friction-induced null modes per packing (null dimension of k minus the pebble "
                                 "game's count)", g.friction_null_modes)
        lines += _dynamic_lines(g)
        lines += _mean_lines("Table V, total fit: beta (Eq. 28) and contributions to d2E_kin/dt2 (%)",
                             g.energy_total_fit)
        lines += _mean_lines("Table V, best fit: beta and contributions (%)", g.energy_best_fit)
        lines += _mean_lines("Means", g.scalars)
    return "\n".join(lines) + "\n"
