"""The charts of the trigger statistics against N (scaling_charts.py's data): the fraction of each
mechanism and kind of status change, the null modes, R_trigger and t_trigger, the localisation,
the dynamics at the trigger, the approach to failure and the cost per seed, each with its error
bars (see scaling_charts.py)."""
from __future__ import annotations

import math

import numpy as np

#: the DEM velocity along v_th in units of v_th at Table IV's three times (granfail.trigger.probe.quasistatic_ratio)
RATIO_KEYS = ("v_along_vth_before", "v_along_vth_at", "v_along_vth_during")
#: the mechanisms in the order of the charts and tables: the paper's three, the large-packing classes
#: (granfail.trigger.classify, rules 5 and 6), then the rest
MECHANISM_ORDER = ("ambushed", "null_mode", "instability", "divergence", "flutter", "unclassified")


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _legend_or_note(ax):
    """The legend of a panel with curves, else a note that the summaries hold no such measure."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "not in these summaries", ha="center", transform=ax.transAxes)


def _save(plt, fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _fraction_panel(ax, groups, key, names, title, paper=True):
    ns = [g["n"] for g in groups]
    for k, name in enumerate(names):
        f = [g[key].get(name, {}).get("fraction") for g in groups]
        lo = [g[key].get(name, {}).get("low") for g in groups]
        hi = [g[key].get(name, {}).get("high") for g in groups]
        pts = [(n * 1.04 ** (k - 1), y, y - a, b - y) for n, y, a, b in zip(ns, f, lo, hi) if y is not None]
        if not pts:
            continue
        x, y, el, eh = map(np.array, zip(*pts))
        line = ax.errorbar(x, y, yerr=[el, eh], marker="o", capsize=3, label=name)
        if paper:
            pp = [(g["n"], g[key][name]["paper_count"] / g[key][name]["paper_total"]) for g in groups
                  if g[key].get(name, {}).get("paper_count") is not None]
            if pp:
                ax.plot(*zip(*pp), ls="none", marker="s", mfc="none", ms=9, color=line[0].get_color())
    ax.set_xscale("log", base=2)
    ax.set_xlabel("N")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title)
    ax.legend(fontsize=8)


def chart_mechanisms(data, path):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    _fraction_panel(ax, data["groups"], "mechanisms", MECHANISM_ORDER,
                    "Trigger mechanism (Table II extended); squares: paper")
    ax.set_ylabel("fraction of packings (68 % Wilson interval)")
    _save(plt, fig, path)


def chart_kinds(data, path):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    names = sorted({k for g in data["groups"] for k, v in g["kinds"].items() if v["count"]})
    _fraction_panel(ax, data["groups"], "kinds", names, "Kind of status change at the trigger", paper=False)
    ax.set_ylabel("fraction of packings")
    _save(plt, fig, path)


def _mean_panel(ax, groups, key, label, shift=1.0, **kw):
    pts = [(g["n"] * shift, g[key]["mean"], g[key]["sem"] or 0.0) for g in groups if g[key]["mean"] is not None]
    if pts:
        x, y, e = zip(*pts)
        ax.errorbar(x, y, yerr=e, marker="o", capsize=3, label=label, **kw)
    ax.set_xscale("log", base=2)
    ax.set_xlabel("N")


def chart_null_modes(data, path):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for k, when in enumerate(("before", "at", "during")):
        pts = [(g["n"] * 1.04 ** (k - 1), g["null_modes"][when]["mean"],
                (g["null_modes"][when]["sd"] or 0.0) / math.sqrt(max(1, g["null_modes"][when]["used"])))
               for g in data["groups"] if g["null_modes"][when]["mean"] is not None]
        if pts:
            x, y, e = zip(*pts)
            line = ax.errorbar(x, y, yerr=e, marker="o", capsize=3, label=f"{when} (t_trigger {'-+'[k > 1]} 0.2)"
                               if when != "at" else "at t_trigger")
            pp = [(g["n"], g["null_modes"][when]["paper"]) for g in data["groups"]
                  if g["null_modes"][when]["paper"] is not None]
            if pp:
                ax.plot(*zip(*pp), ls="none", marker="s", mfc="none", ms=9, color=line[0].get_color())
    ax.set_xscale("log", base=2)
    ax.set_xlabel("N")
    ax.set_ylabel("nontrivial null modes per packing (+- s.e.)")
    ax.set_title("Table IV extended; squares: paper")
    ax.legend(fontsize=8)
    _save(plt, fig, path)


def chart_trigger(data, path):
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    g = data["groups"]
    _mean_panel(axes[0], g, "R_trigger", "R_trigger")
    axes[0].set_ylabel("R_trigger = (f - f0)/f0 (+- s.e.)")
    _mean_panel(axes[1], g, "t_trigger", "t_trigger")
    axes[1].set_ylabel("t_trigger (loading time, +- s.e.)")
    _mean_panel(axes[2], g, "beta_total_fit", "observed (total fit)")
    _mean_panel(axes[2], g, "beta_theory", "Eq. 28", shift=1.05)
    _mean_panel(axes[2], g, "beta_best_fit", "best fit", shift=0.95)
    axes[2].set_yscale("log")
    axes[2].set_ylabel("beta of E_kin ~ exp(beta t) (+- s.e.)")
    axes[2].legend(fontsize=8)
    paper16 = {"R_trigger": 1.08, "t_trigger": 734}
    for ax, key in zip(axes[:2], ("R_trigger", "t_trigger")):
        ax.plot([16], [paper16[key]], "s", mfc="none", ms=9, color="k", label="paper, N = 16")
        ax.legend(fontsize=8)
    _save(plt, fig, path)


def chart_localisation(data, path):
    plt = _plt()
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(16, 4.2))
    g = [x for x in data["groups"] if x["grains_in_motion"]["n"]]
    _mean_panel(a, g, "grains_in_motion", "motion 0.2 after the trigger")
    _mean_panel(a, g, "grains_in_mode", "triggering mode", shift=1.05)
    if g:
        ns = np.array([x["n"] for x in g], float)
        a.plot(ns, ns, "k:", lw=1, label="N (every grain)")
    a.set_yscale("log")
    a.set_ylabel("grains taking part, N x participation ratio")
    a.legend(fontsize=8)
    _mean_panel(b, g, "wall_distance_rel", "trigger contact")
    b.axhline(1 / 3, color="k", ls=":", lw=1)
    b.set_ylabel("distance to the nearest wall / half box side")
    b.set_ylim(-0.02, 1.02)
    # P(rel > r) = (1 - r)^2 for a point uniform in a square: mean 1/3
    b.set_title("dotted: 1/3, the mean for a point uniform in a square box")
    # the DEM velocity along the quasi-static one (granfail.trigger.probe.quasistatic_ratio)
    q = [x for x in data["groups"] if x.get("v_along_vth_during", {}).get("n")]
    for key, label, sh in zip(RATIO_KEYS, ("t_trigger - 0.2", "just after", "t_trigger + 0.2"), (0.95, 1.0, 1.05)):
        _mean_panel(c, [x for x in q if x[key]["n"]], key, label, shift=sh)
    c.axhline(1.0, color="k", ls=":", lw=1)
    c.set_xscale("log", base=2)
    c.set_xlabel("N")
    means = [x[k]["mean"] for x in q for k in RATIO_KEYS if x[k]["mean"] is not None]
    # a motion against v_th is negative: a log scale only when every mean is positive
    c.set_yscale("log" if means and min(means) > 0 else "symlog")
    for x in q:   # how many summaries have the ratio (it was added after most were analysed)
        c.annotate(f"n={x['v_along_vth_during']['n']}", (x["n"], x["v_along_vth_during"]["mean"]),
                   textcoords="offset points", xytext=(4, 6), fontsize=7)
    c.set_ylabel("(v . v_th) / (v_th . v_th)")
    c.set_title("DEM motion along v_th, units of v_th (dotted: quasi-static)", fontsize=9)
    _legend_or_note(c)
    _save(plt, fig, path)


def chart_dynamics(data, path):
    """The growing modes of the frozen-status dynamics and the quasi-static branch at the trigger against N."""
    plt = _plt()
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(16, 4.2))
    g = [x for x in data["groups"] if x["with_divergent_modes_at"]["total"]]
    for k, (key, label) in enumerate((("with_divergent_modes_at", "a divergent mode, just after"),
                                      ("with_flutter_pairs_at", "a flutter pair, just after"),
                                      ("with_flutter_pairs_before", "a flutter pair, just before"))):
        pts = [(x["n"] * 1.04 ** (k - 1), x[key]["fraction"], x[key]["fraction"] - x[key]["low"],
                x[key]["high"] - x[key]["fraction"]) for x in g]
        if pts:
            xs, ys, el, eh = map(np.array, zip(*pts))
            a.errorbar(xs, ys, yerr=[el, eh], marker="o", capsize=3, label=label)
    a.set_xscale("log", base=2)
    a.set_xlabel("N")
    a.set_ylim(-0.02, 1.02)
    a.set_ylabel("fraction of packings (68 % Wilson interval)")
    a.set_title("Growing modes of M^-1 k_tot at the trigger", fontsize=9)
    _mean_panel(b, g, "growth_over_damping_before", "just before", shift=0.97)
    _mean_panel(b, g, "growth_over_damping_at", "just after", shift=1.03)
    b.axhline(1.0, color="k", ls=":", lw=1)
    b.set_yscale("log")
    b.set_ylabel("largest growth / damping of a complex pair (+- s.e.)")
    b.set_title("dotted: the damping wins below 1", fontsize=9)
    for key, label, sh in (("geometric_cancellation_before", "t_trigger - 0.2", 0.95),
                           ("geometric_cancellation_at", "just after", 1.0),
                           ("geometric_cancellation_during", "t_trigger + 0.2", 1.05)):
        pts = [(x["n"] * sh, x[key]["median"]) for x in data["groups"] if x[key]["median"] is not None]
        if pts:
            c.plot(*zip(*pts), marker="o", label=label)
    c.set_xscale("log", base=2)
    c.set_xlabel("N")
    c.axhline(1.0, color="k", ls=":", lw=1)
    c.set_ylabel("-v_th k_geo v_th / v_th k v_th (median)")
    c.set_title("Geometric share of the stiffness along v_th (dotted: all of it, Sec. VI)", fontsize=9)
    for ax in (a, b, c):
        _legend_or_note(ax)
    _save(plt, fig, path)


def chart_approach(data, path):
    """The measures along the loading (granfail.trigger.approach) against N: mean +- s.e. per N."""
    plt = _plt()
    fig, axes = plt.subplots(1, 4, figsize=(18, 4.2))
    g = [x for x in data["groups"] if x["approach_d2w_ratio"]["n"]]
    for ax, key, label, log in ((axes[0], "approach_hill_lost", "Hill's condition first lost / t_trigger", False),
                                (axes[1], "approach_d2w_ratio", "v_th k_tot v_th / v_th v_th: before trigger / start", True),
                                (axes[2], "approach_compliance_ratio", "compliance: before trigger / start", True),
                                (axes[3], "approach_avalanche_max_size", "largest avalanche up to the trigger", True)):
        _mean_panel(ax, g, key, "mean +- s.e.")
        if log:
            ax.set_yscale("log")
        ax.set_title(label, fontsize=9)
        if not g:
            _legend_or_note(ax)
    _save(plt, fig, path)


def chart_cost(data, path):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    g = data["groups"]
    for key, label in (("cost_dem", "DEM (preparation + loading)"), ("cost_analysis", "trigger analysis")):
        pts = [(x["n"], x[key]["median"]) for x in g if x[key]["median"]]
        if not pts:
            continue
        line, = ax.plot(*zip(*pts), "o-", label=label)
        f = data["fits"].get(key)
        if f:
            ns = np.array([pts[0][0], pts[-1][0]], float)
            ax.plot(ns, f["prefactor"] * ns ** f["exponent"], "--", color=line.get_color(),
                    label=f"fit ~ N^{f['exponent']:.2f}")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("N")
    ax.set_ylabel("wall time per seed, median (s)")
    ax.set_title("Cost per seed (as run: see the tables for the load)")
    ax.legend(fontsize=8)
    _save(plt, fig, path)


# ------------------------------------------------------------------------------------------ tables
