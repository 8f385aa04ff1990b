"""Figures of a trigger analysis (matplotlib, written atomically like the run figures).

:func:`plot_trigger` draws two panels from a
:class:`~granfail.trigger.analysis.TriggerReport` into ``path``, and the
packing into ``<path stem>_packing.png``:

1. log E_kin (the replayed fine series) against ``t - t_trigger`` with the
   trigger, the second change of an ambushed transition and the fit
   windows marked, and on a second axis the stiffness forms of the probe
   series: vkv/vv, v k_tot v/vv and v_th k v_th / v_th v_th (Figs. 9, 11, 15);
2. the four terms of Eq. 28 divided by E_kin on the probes of the total-fit
   window (Fig. 10, Table V);
the packing just before the trigger, the trigger contact(s) highlighted,
   with the motion that follows as arrows and rotation arcs (Figs. 12, 17):
   the first nontrivial null mode of k just after the trigger if there is
   one, else the DEM velocities at ``t_trigger + table_offset``.
"""
from __future__ import annotations

import os

import numpy as np

from .runs import _draw_packing, _figure_class, _save

__all__ = ["plot_trigger", "plot_trigger_file"]


def _rel(series, key, t0):
    return np.asarray(series[key], float) - t0


def plot_trigger(rep, path, dpi=130) -> str:
    """Draw ``rep`` (an analysed report, ``status == "ok"``) to ``path``."""
    if rep.status != "ok":
        raise ValueError(f"no trigger to draw ({rep.reason})")
    Figure = _figure_class()
    fig = Figure(figsize=(10, 4.2))
    a1, a2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    tt = rep.t_trigger
    t, e = _rel(rep.fine, "t", tt), np.asarray(rep.fine["ekin"], float)
    a1.semilogy(t, np.where(e > 0, e, np.nan), color="k", lw=1, label="E_kin")
    a1.axvline(0, color="m", lw=1, label="trigger")
    if rep.second_change is not None:
        a1.axvline(rep.second_change.t - tt, color="m", ls="--", lw=1, label="second change")
    for name, colour in (("total_fit", "tab:green"), ("best_fit", "tab:orange")):
        f = getattr(rep.fits, name)
        if f is not None:
            a1.axvspan(f.t_from - tt, f.t_to - tt, color=colour, alpha=0.15, label=f"{name} (beta {f.beta:.3g})")
    a1.set_xlabel("t - t_trigger")
    a1.set_ylabel("E_kin")
    a1.set_xlim(-1, 1.5)
    a1.set_title(f"{rep.mechanism}: {rep.kind}, R_trigger = {rep.R_trigger:.3f}", fontsize=9)
    b = a1.twinx()
    s = rep.series
    if s:
        for key, colour, lab in (("vkv_over_vv", "tab:blue", "vkv/vv"), ("vktotv_over_vv", "tab:cyan", "v k_tot v/vv"),
                                 ("vthkvth_over_vthvth", "tab:red", "v_th k v_th/v_th v_th")):
            b.plot(s["t_rel"], s[key], ".-", color=colour, ms=3, lw=0.8, label=lab)
        b.axhline(0, color="grey", lw=0.5)
        b.set_ylabel("stiffness forms")
        b.set_yscale("symlog", linthresh=0.1)
    h1, l1 = a1.get_legend_handles_labels()
    h2, l2 = b.get_legend_handles_labels()
    a1.legend(h1 + h2, l1 + l2, fontsize=6, loc="lower right")
    bud = rep.budget.get("total_fit")
    if bud:
        ed = np.asarray(bud["ekin_dofs"], float)
        x = np.asarray(bud["t_rel"], float)
        for key, sign, lab in (("imbalance", 1, "force imbalance"), ("load", 1, "v . f_ext_dot"),
                               ("vkv", -1, "-vkv"), ("geometric", 1, "v c_dot F")):
            a2.plot(x, sign * np.asarray(bud[key], float) / ed, ".-", ms=3, lw=0.8, label=lab)
        a2.axhline(0, color="grey", lw=0.5)
        a2.legend(fontsize=7)
    a2.set_xlabel("t - t_trigger")
    a2.set_ylabel("term of Eq. 28 / E_kin")
    a2.set_title("energy budget over the total-fit window", fontsize=9)
    # the packing: drawn by the run figures' own routine into a third axis
    state = rep.state_before
    if state is not None:
        hl = [(c.i, c.j) for c in rep.changes]
        arrows, what = None, ""
        after = rep.after
        n = state.n
        if after is not None and after.nontrivial_full is not None and after.nontrivial_full.shape[1]:
            arrows, what = after.nontrivial_full[:3 * n, 0].reshape(n, 3), "arrows: nontrivial null mode after the trigger"
        elif rep.state_during is not None:
            d = rep.state_during
            arrows = np.column_stack([d.vel, d.radius * d.omega])
            what = "arrows: DEM velocities 0.2 after the trigger"
        pf = _draw_packing(state, title=f"just before the trigger; {what}", highlight=hl, arrows=arrows)
        # combine: save the packing next to the main figure
        base, ext = os.path.splitext(os.fspath(path))
        _save(pf, f"{base}_packing{ext or '.png'}", dpi)
    fig.tight_layout()
    return _save(fig, path, dpi)


def plot_trigger_file(run_path, rep, path=None) -> str:
    """:func:`plot_trigger` to ``trigger.png`` beside the run (and
    ``trigger_packing.png``); returns the path of the main figure."""
    folder = os.path.dirname(os.path.abspath(os.fspath(run_path)))
    return plot_trigger(rep, path or os.path.join(folder, "trigger.png"))
