"""How the null-mode counts of Table IV depend on the choices behind them.

    nice -n 5 .venv/bin/python scaling/null_sensitivity.py --ensembles DIR [DIR ...] \
        --json scaling/results/null_sensitivity.json --md scaling/results/null_sensitivity.md

For every run folder ``DIR/seed-XXXXXX`` of each ensemble (run.h5, summary.json
with ``t_trigger``, trigger.json) the states the trigger analysis probed are
rebuilt bit for bit by replaying the run from its last snapshot before them
(:class:`granfail.trigger.replay.Replay`): Table IV's three times,
``t_trigger - 0.2`` (``before``), just after the trigger (``at``: the step of
its last status change) and ``t_trigger + 0.2`` (``during``), plus the state
just before the trigger's first change (``just_before``), the one the paper's
test "does the number of null modes increase at t_trigger" compares with.
The steps are those of the probes in trigger.json; a rebuilt state must have
the probe's kinetic energy (checked) and, with the project's defaults, its
count of nontrivial null modes (checked, reported).

On each state the null modes are counted with dense LAPACK SVDs
(``numpy.linalg.svd``; N = 16 and 32 give fewer than 110 DOFs), once with the
project's defaults and once per *variant*, each changing exactly one choice:

* ``a``: the null threshold, sigma < r sigma_max with r = 1e-9 ... 1e-5
  instead of 1e-10 (granfail.spectrum.NULL_RTOL);
* ``b``: what is counted: nontrivial plus the rotation-only mechanisms of
  Fig. 5 (granfail.mechanics.modes.classify_null_modes' ``rotational``), or everything
  but the two rigid translations (free spins of grains whose contacts all
  slide counted too);
* ``c``: k_tot = k + k_geo instead of k;
* ``d``: the walls fixed (their coordinates removed from k, their contacts
  kept as springs to immobile walls), or no walls at all (coordinates and
  contacts removed);
* ``e``: the rattler removal: none (``dof_map(remove_rattlers=False)``: every
  grain and all four walls), only grains without any contact, or grains
  with fewer than three contacts (the default is fewer than two, recursively);
* ``f``: the sign of the mu-coupling of a sliding contact in K S flipped
  (dF_t = -s mu dF_n instead of +s mu dF_n), built here as c (K S)' c^T from
  the public c and K S with the (t, n) entry of every grain-pair block negated.

The sign of ``f`` is also tested against the DEM itself: on the ``at`` state
of every packing, the central-difference Jacobian -df/du of the DEM's own
frozen-status force law (:func:`granfail.dem.kernel.incremental_forces`) is
compared with k_tot built with either sign.

Output, per ensemble and variant: the mean count per packing at the three
times (Table IV's rows), the packings whose count at the trigger exceeds the
count at t_trigger - 0.2 and just before the trigger (proxies for Table II's
null-mode triggers), beside the project's default and the paper's values;
per state and variant the smallest singular value above the default threshold
(the gap) and the largest below it (the floor), in units of sigma_max.
"""
from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from provenance import environment  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)

#: the default null threshold and the ones of variant a
DEFAULT_RTOL = 1e-10
THRESHOLDS = (1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5)
#: a finer scan (beyond variant a): where the counts start to depend on the threshold
SCAN = (1e-14, 1e-12, 1e-10, 1e-8, 1e-7, 1e-6, 3e-6, 1e-5, 3e-5, 1e-4)
TIMES = ("before", "at", "during")          # Table IV's columns
STATES = ("before", "just_before", "at", "during")
PROBE_OF = {"before": "table_before", "just_before": "before", "at": "after", "during": "table_during"}

VARIANTS = {
    "default": ("-", "k; sigma < 1e-10 sigma_max; nontrivial only; rattlers (< 2 contacts, recursive) removed; "
                     "walls as one-DOF bodies; dF_t = +s mu dF_n"),
    **{f"a:rtol={r:.0e}": ("a", f"null threshold sigma < {r:.0e} sigma_max") for r in THRESHOLDS[1:]},
    "b:+rotational": ("b", "count nontrivial + rotation-only mechanisms (Fig. 5 loops)"),
    "b:all-but-translations": ("b", "count every null mode except the two rigid translations "
                                    "(rotational loops and free spins included)"),
    "c:k_tot": ("c", "null modes of k_tot = k + k_geo instead of k"),
    "d:walls-fixed": ("d", "wall coordinates removed from k (contacts kept: grains against immobile walls)"),
    "d:no-walls": ("d", "wall coordinates and wall contacts removed"),
    "e:rattlers-kept": ("e", "no rattler removal (every grain, all four walls)"),
    "e:rattlers=no-contact": ("e", "only grains without any contact removed"),
    "e:rattlers<3": ("e", "grains with fewer than 3 contacts removed, recursively"),
    "f:flipped-mu-sign": ("f", "sliding contacts with dF_t = -s mu dF_n in K S"),
}


# ---------------------------------------------------------------- pure counting (tested on hand-made cases)
def threshold_counts(values, rtols=THRESHOLDS) -> dict:
    """Number of singular values below ``r * max(values)`` for each r."""
    s = np.asarray(values, float)
    smax = float(s.max()) if s.size else 0.0
    return {r: int(np.count_nonzero(s < r * smax)) for r in rtols}


def gap_and_floor(values, rtol: float = DEFAULT_RTOL) -> tuple[float | None, float | None]:
    """(smallest value >= rtol * sigma_max, largest value < rtol * sigma_max), both over sigma_max;
    None where there is none."""
    s = np.asarray(values, float)
    if s.size == 0 or s.max() <= 0:
        return None, None
    r = s / s.max()
    above, below = r[r >= rtol], r[r < rtol]
    return (float(above.min()) if above.size else None), (float(below.max()) if below.size else None)


def table_row(counts: list[dict]) -> dict:
    """Means over the packings of the counts at Table IV's times, and how often the count at the
    trigger exceeds the one before. ``counts``: one dict per packing with keys among STATES (None
    where the state could not be analysed). Means are over the packings with a value."""
    out = {}
    for t in TIMES:
        vals = [c[t] for c in counts if c.get(t) is not None]
        out[t] = float(np.mean(vals)) if vals else None
        out[f"{t}_packings"] = len(vals)
    out["at_gt_before"] = sum(1 for c in counts if c.get("at") is not None and c.get("before") is not None
                              and c["at"] > c["before"])
    out["at_gt_just_before"] = sum(1 for c in counts if c.get("at") is not None and c.get("just_before") is not None
                                   and c["at"] > c["just_before"])
    out["packings"] = len(counts)
    return out


def flip_slide_coupling(ks_dense: np.ndarray, n_pairs: int) -> np.ndarray:
    """K S with the (tangential, normal) entry of each of the first ``n_pairs`` 2x2 blocks negated
    (zero unless the pair slides, so only sliding contacts change)."""
    out = np.array(ks_dense, float, copy=True)
    a = np.arange(n_pairs)
    out[2 * a + 1, 2 * a] *= -1.0
    return out


# ---------------------------------------------------------------- the package (public names only)
def _package():
    import granfail  # noqa: F401
    from granfail.study import paper_values
    from granfail.io.config import loading_protocol_from_dict
    from granfail.dem.contacts import OPEN, contact_network, find_rattlers, is_sliding
    from granfail.dem.kernel import incremental_forces
    from granfail.mechanics.modes import ANGLE_TOL, classify_null_modes, trivial_motions
    from granfail.io.runfile import RunFile
    from granfail.spectrum import NULL_RTOL
    from granfail.mechanics.stiffness import (DofMap, assemble_coo, configuration_matrix, contact_stiffness_matrix,
                                    dof_map)
    from granfail.trigger.replay import Replay
    return dict(paper_values=paper_values, loading_protocol_from_dict=loading_protocol_from_dict, OPEN=OPEN,
                contact_network=contact_network, find_rattlers=find_rattlers, is_sliding=is_sliding,
                incremental_forces=incremental_forces, ANGLE_TOL=ANGLE_TOL, classify_null_modes=classify_null_modes,
                trivial_motions=trivial_motions, RunFile=RunFile, NULL_RTOL=NULL_RTOL, DofMap=DofMap,
                assemble_coo=assemble_coo, configuration_matrix=configuration_matrix,
                contact_stiffness_matrix=contact_stiffness_matrix, dof_map=dof_map, Replay=Replay)


G: dict = {}


def custom_dofs(net, rattler: np.ndarray, walls: bool = True):
    """A DofMap like granfail.mechanics.stiffness.dof_map's, for a given rattler mask; ``walls=False``: no wall
    coordinates (the wall contacts stay listed)."""
    n = net.n
    pi, pj = np.asarray(net.i, np.int64), np.asarray(net.j, np.int64)
    wg, ww = np.asarray(net.wall_grain, np.int64), np.asarray(net.wall_id, np.int64)
    grains = np.flatnonzero(~rattler)
    pairs = np.flatnonzero(~(rattler[pi] | rattler[pj])) if pi.size else np.zeros(0, np.int64)
    wall_contacts = np.flatnonzero(~rattler[wg]) if wg.size else np.zeros(0, np.int64)
    wl = np.unique(ww[wall_contacts]).astype(np.int64) if walls else np.zeros(0, np.int64)
    full_index = np.concatenate([(3 * grains[:, None] + np.arange(3)).ravel(), 3 * n + wl]).astype(np.int64)
    return G["DofMap"](n_total=n, grains=grains, rattler=rattler.copy(), walls=wl, full_index=full_index,
                       pairs=pairs.astype(np.int64), wall_contacts=wall_contacts.astype(np.int64))


def _same_dofs(a, b) -> bool:
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in
               ("grains", "rattler", "walls", "full_index", "pairs", "wall_contacts"))


def analysable(dofs) -> bool:
    """What granfail.trigger.probe requires of a state: contacts, and both loaded walls present."""
    return dofs.n_contacts > 0 and dofs.n_grains > 0 and bool((dofs.wall_slot[[2, 3]] >= 0).all())


def null_analysis(A: np.ndarray, net, dofs, rtols=(DEFAULT_RTOL,)) -> dict:
    """Dense SVD of A; per threshold the null dimension and its trivial / rotational / nontrivial
    split (granfail.mechanics.modes.classify_null_modes), and the translations inside the null space."""
    _, s, vt = np.linalg.svd(A)
    smax = float(s[0])
    gap, floor = gap_and_floor(s, DEFAULT_RTOL)
    ratios = np.sort(s / smax)
    out = {"dofs": int(A.shape[0]), "sigma_max": smax, "gap": gap, "floor": floor,
           "smallest": [float(x) for x in ratios[:12]], "by_rtol": {}}
    trans = G["trivial_motions"](net, dofs)[:, :2]
    for r in rtols:
        null = s < r * smax
        V = vt[null].T
        m = G["classify_null_modes"](V, net, dofs)
        c = m.counts
        # translations lying in the null space: the singular values of V^T T near 1
        if V.shape[1]:
            cosines = np.linalg.svd(V.T @ trans, compute_uv=False)
            ntrans = int(np.count_nonzero(np.sqrt(np.maximum(0.0, 1 - cosines ** 2)) < G["ANGLE_TOL"]))
        else:
            ntrans = 0
        out["by_rtol"][r] = {"total": c["total"], "trivial": c["trivial"], "rotational": c["rotational"],
                             "nontrivial": c["nontrivial"], "translations": ntrans}
    return out


def static_copy(state, law):
    """A copy of ``state`` with its recorded (damped) contact forces replaced by the elastic ones at
    u = 0 (the forces of the frozen-status law the finite differences see)."""
    s = state.copy()
    _, fn, ft, fw = G["incremental_forces"](s, law, np.zeros(3 * s.n + 4))
    s.contact_fn, s.contact_ft, s.wall_contact_fn = fn, ft, fw
    return s


def sign_check(state, law) -> dict:
    """Max |J - k_tot| / max|k| with J = -df/du of the DEM's frozen-status law (central differences),
    for k built with the project's sign and with the flipped one (full 3N + 4 layout)."""
    s = static_copy(state, law)
    net = G["contact_network"](s)
    dofs = G["dof_map"](net, remove_rattlers=False)
    k, kg = G["assemble_coo"](net, law, dofs)
    c = G["configuration_matrix"](net, dofs).toarray()
    ks = G["contact_stiffness_matrix"](net, law, dofs).toarray()
    kflip = c @ flip_slide_coupling(ks, dofs.pairs.size) @ c.T
    X = np.linalg.norm(s.pos[s.contact_i] - s.pos[s.contact_j], axis=1)
    closed = s.contact_status != G["OPEN"]
    overlap = (s.radius[s.contact_i] + s.radius[s.contact_j] - X)[closed]
    smallest = min(overlap.min() if overlap.size else np.inf,
                   (s.wall_contact_fn / law.kn).min() if s.wall_contact_fn.size else np.inf)
    h = float(min(1e-6, 0.1 * smallest))
    n = 3 * s.n + 4
    J = np.empty((n, n))
    for a in range(n):
        e = np.zeros(n)
        e[a] = h
        fp = G["incremental_forces"](s, law, e)[0]
        fm = G["incremental_forces"](s, law, -e)[0]
        J[:, a] = -(fp - fm) / (2 * h)
    scale = float(np.abs(k.toarray()).max())
    kgd = kg.toarray()
    return {"h": h, "sliding_pairs": int(np.count_nonzero(np.isin(np.asarray(net.status), (2, 3)))),
            "err_project_sign": float(np.abs(J - (k.toarray() + kgd)).max()) / scale,
            "err_flipped_sign": float(np.abs(J - (kflip + kgd)).max()) / scale}


def state_variants(state, law) -> dict:
    """Every variant's null analysis of one state: {variant: {"count": int, ...}} (None if unanalysable)."""
    net = G["contact_network"](state)
    dofs = G["dof_map"](net)
    if not analysable(dofs):
        return {"analysable": False}
    rattler2 = G["find_rattlers"](net.n, net.i, net.j, net.wall_grain)
    if not _same_dofs(custom_dofs(net, rattler2), dofs):
        raise RuntimeError("custom_dofs does not reproduce granfail.mechanics.stiffness.dof_map")
    k, kg = G["assemble_coo"](net, law, dofs)
    K, KG = k.toarray(), kg.toarray()
    out = {"analysable": True, "grains": dofs.n_grains, "rattlers": dofs.n_rattlers,
           "pairs": int(dofs.pairs.size), "wall_contacts": int(dofs.wall_contacts.size),
           "sliding_pairs": int(np.count_nonzero(np.isin(np.asarray(net.status)[dofs.pairs], (2, 3)))),
           "variants": {}}
    V = out["variants"]

    base = null_analysis(K, net, dofs, sorted(set(THRESHOLDS) | set(SCAN)))
    d0 = base["by_rtol"][DEFAULT_RTOL]
    V["default"] = {"count": d0["nontrivial"], **{k_: base[k_] for k_ in ("dofs", "gap", "floor", "smallest")},
                    "split": base["by_rtol"]}
    out["sigma_max"] = base["sigma_max"]
    out["kgeo_norm_over_sigma_max"] = float(np.linalg.norm(KG, 2) / base["sigma_max"])
    out["rattlers_by_min_contacts"] = {mc: int(np.count_nonzero(
        G["find_rattlers"](net.n, net.i, net.j, net.wall_grain, min_contacts=mc))) for mc in (1, 2, 3)}
    st_ = np.asarray(net.status)
    sl = np.isin(st_, (2, 3))
    if sl.any():
        sgn = np.where(st_[sl] == 2, 1.0, -1.0)
        out["sliding_ft_minus_s_mu_fn"] = float(np.max(np.abs(np.asarray(net.ft)[sl] - sgn * law.mu * np.asarray(net.fn)[sl])
                                                       / (law.mu * np.abs(np.asarray(net.fn)[sl]))))
    for r in THRESHOLDS[1:]:
        V[f"a:rtol={r:.0e}"] = {"count": base["by_rtol"][r]["nontrivial"]}
    V["b:+rotational"] = {"count": d0["nontrivial"] + d0["rotational"]}
    V["b:all-but-translations"] = {"count": d0["total"] - d0["translations"]}

    def plain(name, A, net_, dofs_):
        r = null_analysis(A, net_, dofs_)
        d = r["by_rtol"][DEFAULT_RTOL]
        V[name] = {"count": d["nontrivial"], "dofs": r["dofs"], "gap": r["gap"], "floor": r["floor"],
                   "split": {DEFAULT_RTOL: d}}

    plain("c:k_tot", K + KG, net, dofs)
    # d: walls fixed (their rows and columns out of k; grain DOFs come first in the reduced order)
    ng3 = 3 * dofs.n_grains
    plain("d:walls-fixed", K[:ng3, :ng3], net, custom_dofs(net, dofs.rattler, walls=False))
    empty_i, empty_f = np.zeros(0, np.int64), np.zeros(0, float)
    net_nw = dataclasses.replace(net, wall_grain=empty_i, wall_id=empty_i, wall_fn=empty_f)
    dofs_nw = custom_dofs(net_nw, dofs.rattler, walls=False)
    k_nw, _ = G["assemble_coo"](net_nw, law, dofs_nw, geometric=False)
    plain("d:no-walls", k_nw.toarray(), net_nw, dofs_nw)
    # e: rattlers
    dk = G["dof_map"](net, remove_rattlers=False)
    plain("e:rattlers-kept", G["assemble_coo"](net, law, dk, geometric=False)[0].toarray(), net, dk)
    for name, mc in (("e:rattlers=no-contact", 1), ("e:rattlers<3", 3)):
        dm = custom_dofs(net, G["find_rattlers"](net.n, net.i, net.j, net.wall_grain, min_contacts=mc))
        if dm.n_grains == 0 or dm.n_contacts == 0:
            V[name] = {"count": None}
            continue
        plain(name, G["assemble_coo"](net, law, dm, geometric=False)[0].toarray(), net, dm)
    # f: the sign of the mu-coupling, c (K S)' c^T
    c = G["configuration_matrix"](net, dofs).toarray()
    ks = G["contact_stiffness_matrix"](net, law, dofs).toarray()
    rebuilt = c @ ks @ c.T
    out["c_ks_ct_vs_k"] = float(np.abs(rebuilt - K).max() / np.abs(K).max())
    plain("f:flipped-mu-sign", c @ flip_slide_coupling(ks, dofs.pairs.size) @ c.T, net, dofs)
    return out


# ---------------------------------------------------------------- one run, one ensemble
def _read(path):
    with open(path) as fh:
        return json.load(fh)


def analyze_run(folder: str, fd_check: bool = True) -> dict:
    summ = _read(os.path.join(folder, "summary.json"))
    trig = _read(os.path.join(folder, "trigger.json")) if os.path.exists(os.path.join(folder, "trigger.json")) else {}
    rec = {"folder": folder, "seed": summ.get("seed"), "n": summ.get("n"), "t_trigger": summ.get("t_trigger"),
           "mechanism": summ.get("trigger_mechanism"), "kind": summ.get("trigger_kind"),
           "project": {t: summ.get(f"null_modes_{t}") for t in TIMES}}
    probes = trig.get("probes") or {}
    if summ.get("t_trigger") is None or any(not probes.get(PROBE_OF[s]) for s in STATES):
        rec["skipped"] = f"no trigger probes (status {trig.get('status')!r})"
        return rec
    steps = {s: int(probes[PROBE_OF[s]]["step"]) for s in STATES}
    rec["steps"] = steps
    t0 = time.perf_counter()
    with G["RunFile"](folder) as rf:
        params, t_start = rf.params, rf.t_start
        proto = G["loading_protocol_from_dict"](rf.meta.get("loading", {}))
        dt = params.time_step
        first = min(steps.values())
        snap = rf.snapshot_before(first * dt - t_start - 2 * dt) or (rf.snapshot_names()[0],)
        rp = G["Replay"](rf.snapshot(snap[0]), params, proto, t_start, anchor_interval=0.25)
        net0 = G["contact_network"](rf.snapshot(rf.snapshot_names()[0]))
        rec["rattlers_loading_start"] = {mc: int(np.count_nonzero(G["find_rattlers"](
            net0.n, net0.i, net0.j, net0.wall_grain, min_contacts=mc))) for mc in (1, 2, 3)}
        order = list(STATES)
        states = dict(zip(order, rp.states_at([steps[s] for s in order])))
    rec["replayed_steps"] = int(rp.steps_advanced)
    law = params.contact
    rec["states"] = {}
    for s in STATES:
        st = states[s]
        p = probes[PROBE_OF[s]]
        ek = st.kinetic_energy()
        ok = p.get("ekin") is not None and ek == p["ekin"]
        r = state_variants(st, law)
        r["time"] = float(st.time - t_start)
        r["ekin_bitwise"] = bool(ok)
        r["probe_null_nontrivial"] = p.get("null_nontrivial")
        r["probe_sigma_min"] = p.get("sigma_min")
        rec["states"][s] = r
    if fd_check and rec["states"]["at"].get("analysable"):
        rec["sign_check_at"] = sign_check(states["at"], law)
    rec["wall_time"] = time.perf_counter() - t0
    return rec


def ensemble_n(folder: str, runs: list) -> int | None:
    p = os.path.join(folder, "ensemble.json")
    if os.path.exists(p):
        n = (_read(p).get("config") or {}).get("n")
        if n is not None:
            return int(n)
    ns = {r.get("n") for r in runs if r.get("n") is not None}
    return ns.pop() if len(ns) == 1 else None


def summarise(folder: str, runs: list) -> dict:
    n = ensemble_n(folder, runs)
    PV = G["paper_values"]
    used = [r for r in runs if "states" in r]

    def counts(variant):
        rows = []
        for r in used:
            row = {}
            for s in STATES:
                st = r["states"][s]
                row[s] = st["variants"][variant]["count"] if st.get("analysable") else None
            rows.append(row)
        return rows

    table = {v: table_row(counts(v)) for v in VARIANTS}
    proj = table_row([{t: r["project"][t] for t in TIMES} for r in used])
    mismatches = []
    for r in used:
        for s in STATES:
            st = r["states"][s]
            mine = st["variants"]["default"]["count"] if st.get("analysable") else None
            if mine != st.get("probe_null_nontrivial"):
                mismatches.append({"seed": r["seed"], "state": s, "rebuilt": mine,
                                   "trigger_json": st.get("probe_null_nontrivial")})
    bitwise = all(r["states"][s]["ekin_bitwise"] for r in used for s in STATES)
    # gap / floor distributions of every variant, per time
    gaps = {}
    for v in VARIANTS:
        if "gap" not in (used[0]["states"]["at"]["variants"].get(v, {}) if used else {}):
            continue
        per = {}
        for s in STATES + ("all",):
            sel = STATES if s == "all" else (s,)
            g = [r["states"][x]["variants"][v].get("gap") for r in used for x in sel if r["states"][x].get("analysable")]
            f = [r["states"][x]["variants"][v].get("floor") for r in used for x in sel
                 if r["states"][x].get("analysable")]
            g = [x for x in g if x is not None]
            f = [x for x in f if x is not None]
            per[s] = {"gap_min": min(g) if g else None,
                      "gap_quantiles_10_50_90": [float(q) for q in np.quantile(g, [0.1, 0.5, 0.9])] if g else None,
                      "gap_below": {f"{r_:.0e}": int(sum(1 for x in g if x < r_)) for r_ in THRESHOLDS[1:]},
                      "floor_max": max(f) if f else None, "states": len(g)}
        gaps[v] = per
    # every singular value of k below 1e-4 sigma_max, by decade (default variant, all states)
    hist = {}
    for r in used:
        for s in STATES:
            st = r["states"][s]
            if not st.get("analysable"):
                continue
            for x in st["variants"]["default"]["smallest"]:
                d = int(np.floor(np.log10(x))) if x > 0 else -99
                if d < -4:
                    key = f"1e{d}" if d > -17 else "<1e-16"
                    hist.setdefault(s, {}).setdefault(key, 0)
                    hist[s][key] += 1
    rotational = {s: float(np.mean([r["states"][s]["variants"]["default"]["split"][DEFAULT_RTOL]["rotational"]
                                    for r in used if r["states"][s].get("analysable")] or [np.nan]))
                  for s in STATES}
    sign = [r["sign_check_at"] for r in used if "sign_check_at" in r]
    scan = {}
    for rt in SCAN:
        rows = [{s: (r["states"][s]["variants"]["default"]["split"][rt]["nontrivial"]
                     if r["states"][s].get("analysable") else None) for s in STATES} for r in used]
        tot = [{s: (r["states"][s]["variants"]["default"]["split"][rt]["total"]
                    if r["states"][s].get("analysable") else None) for s in STATES} for r in used]
        scan[rt] = {"nontrivial": table_row(rows), "total": table_row(tot)}
    ratt = {"loading_start": {mc: float(np.mean([r["rattlers_loading_start"][mc] for r in used]))
                              for mc in (1, 2, 3)}}
    for s in STATES:
        ratt[s] = {mc: float(np.mean([r["states"][s]["rattlers_by_min_contacts"][mc] for r in used
                                      if r["states"][s].get("analysable")])) for mc in (1, 2, 3)}
    an = [r["states"][s] for r in used for s in STATES if r["states"][s].get("analysable")]
    scales = {"sigma_max_median": float(np.median([x["sigma_max"] for x in an])),
              "kgeo_norm_over_sigma_max_median": float(np.median([x["kgeo_norm_over_sigma_max"] for x in an])),
              "kgeo_norm_over_sigma_max_range": [float(min(x["kgeo_norm_over_sigma_max"] for x in an)),
                                                 float(max(x["kgeo_norm_over_sigma_max"] for x in an))],
              "sliding_ft_minus_s_mu_fn_max": max((x.get("sliding_ft_minus_s_mu_fn", 0.0) for x in an), default=None)}
    return {"folder": folder, "n": n, "packings": len(runs), "analysed": len(used),
            "skipped": [{"seed": r["seed"], "why": r["skipped"]} for r in runs if "skipped" in r],
            "mechanisms": {m: sum(1 for r in runs if r.get("mechanism") == m)
                           for m in sorted({r.get("mechanism") for r in runs}, key=str)},
            "paper": {"table_iv": PV.NULL_MODES.get(n), "table_ii": PV.MECHANISM_COUNTS.get(n)},
            "project_summary_json": proj, "table": table, "rebuild_bitwise": bitwise,
            "default_vs_trigger_json_mismatches": mismatches, "gap": gaps, "default_small_values_by_decade": hist,
            "rotational_mean_default": rotational, "threshold_scan": scan, "rattlers_mean": ratt, "scales": scales,
            "sign_check": {"states": len(sign),
                           "max_err_project_sign": max((x["err_project_sign"] for x in sign), default=None),
                           "min_err_flipped_sign_with_sliding": min((x["err_flipped_sign"] for x in sign
                                                                     if x["sliding_pairs"] > 0), default=None),
                           "states_with_sliding": sum(1 for x in sign if x["sliding_pairs"] > 0)},
            "c_ks_ct_vs_k_max": max((r["states"][s].get("c_ks_ct_vs_k", 0.0) for r in used for s in STATES
                                     if r["states"][s].get("analysable")), default=None)}


# ---------------------------------------------------------------- report
def _fmt(x, nd=2):
    return "-" if x is None else (f"{x:.{nd}f}" if isinstance(x, float) else str(x))


def markdown_tables(summaries: list) -> str:
    """The measured tables (the discussion is written by hand around them)."""
    lines = []
    for e in summaries:
        n, paper = e["n"], e["paper"]
        t4, t2 = paper.get("table_iv") or {}, paper.get("table_ii") or {}
        lines.append(f"### N = {n}: {e['analysed']} of {e['packings']} packings ({e['folder']})\n")
        lines.append("| variant | before | at | during | at > before | at > just before |")
        lines.append("|---|---|---|---|---|---|")
        lines.append(f"| paper (Tables IV, II) | {_fmt(t4.get('before'))} | {_fmt(t4.get('at'))} | "
                     f"{_fmt(t4.get('during'))} | null-mode triggers {t2.get('null_mode', '-')}/{t2.get('total', '-')} | |")
        p = e["project_summary_json"]
        lines.append(f"| project (summary.json; null_mode mechanism {e['mechanisms'].get('null_mode', 0)}/"
                     f"{e['packings']}) | {_fmt(p['before'])} | {_fmt(p['at'])} | {_fmt(p['during'])} | "
                     f"{p['at_gt_before']} | |")
        for v, (_, desc) in VARIANTS.items():
            r = e["table"][v]
            lines.append(f"| `{v}` | {_fmt(r['before'])} | {_fmt(r['at'])} | {_fmt(r['during'])} | "
                         f"{r['at_gt_before']} | {r['at_gt_just_before']} |")
        lines.append("")
        lines.append("Gap (smallest sigma >= 1e-10 sigma_max) and floor (largest sigma below it), over sigma_max, "
                     "pooled over the four states of every packing (per state in the JSON):\n")
        lines.append("| variant | min gap | gap 10 / 50 / 90 % | states with gap < 1e-8 / 1e-6 / 1e-5 | max floor |")
        lines.append("|---|---|---|---|---|")
        for v, per in e["gap"].items():
            g = per["all"]
            q = g["gap_quantiles_10_50_90"]
            gmin = "-" if g["gap_min"] is None else f"{g['gap_min']:.1e}"
            lines.append(f"| `{v}` | {gmin} | "
                         + (" / ".join(f"{x:.1e}" for x in q) if q else "-")
                         + f" | {g['gap_below']['1e-08']} / {g['gap_below']['1e-06']} / {g['gap_below']['1e-05']}"
                         f" of {g['states']} | "
                         + (f"{g['floor_max']:.1e}" if g["floor_max"] is not None else "-") + " |")
        lines.append("")
        lines.append("Threshold scan (project defaults otherwise): mean nontrivial null modes per packing, "
                     "and in brackets all null modes (trivial ones included), before / at / during:\n")
        lines.append("| sigma < r sigma_max, r = | before | at | during | at > before | at > just before |")
        lines.append("|---|---|---|---|---|---|")
        for rt, row in e["threshold_scan"].items():
            a_, t_ = row["nontrivial"], row["total"]
            lines.append(f"| {rt:.0e} | {_fmt(a_['before'])} ({_fmt(t_['before'])}) | {_fmt(a_['at'])} "
                         f"({_fmt(t_['at'])}) | {_fmt(a_['during'])} ({_fmt(t_['during'])}) | {a_['at_gt_before']} | "
                         f"{a_['at_gt_just_before']} |")
        lines.append("")
        ra = e["rattlers_mean"]
        lines.append("Mean rattlers per packing by criterion (fewer than 1 / 2 (default) / 3 contacts, recursive): "
                     + "; ".join(f"{k_} {ra[k_][1]:.2f} / {ra[k_][2]:.2f} / {ra[k_][3]:.2f}"
                                 for k_ in ("loading_start",) + STATES) + ".\n")
        sc, sg = e["scales"], e["sign_check"]
        lines.append(f"Scales: median sigma_max(k) = {sc['sigma_max_median']:.4g}; |k_geo|_2 / sigma_max(k) median "
                     f"{sc['kgeo_norm_over_sigma_max_median']:.2e} (range {sc['kgeo_norm_over_sigma_max_range'][0]:.2e}"
                     f" - {sc['kgeo_norm_over_sigma_max_range'][1]:.2e}). Stored sliding forces: max |F_t - s mu F_n| "
                     f"/ (mu F_n) = {sc['sliding_ft_minus_s_mu_fn_max']:.1e}. Finite-difference Jacobian of the DEM's "
                     f"frozen-status law against k_tot on the {sg['states']} states at the trigger: max error "
                     f"{sg['max_err_project_sign']:.1e} max|k| with the project's sign, at least "
                     f"{sg['min_err_flipped_sign_with_sliding']:.2f} max|k| with the flipped one "
                     f"({sg['states_with_sliding']} states with sliding contacts). c K S c^T = k to "
                     f"{e['c_ks_ct_vs_k_max']:.1e}.\n")
    return "\n".join(lines)


def main(argv=None):
    cmd = list(sys.argv) if argv is None else ["scaling/null_sensitivity.py"] + list(argv)
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ensembles", nargs="+", required=True, metavar="DIR")
    ap.add_argument("--json", required=True, metavar="PATH")
    ap.add_argument("--md", required=True, metavar="PATH",
                    help="the measured tables (the discussion above them, if the file has a line "
                         "'<!-- tables -->', is kept and the tables below it are replaced)")
    ap.add_argument("--no-fd", action="store_true", help="skip the finite-difference sign check")
    a = ap.parse_args(argv)
    G.update(_package())
    env = environment(cmd)
    print(f"null_sensitivity: git {env['git_commit']}, BLAS {env['blas'].get('kernel')}, "
          f"{env['blas'].get('OPENBLAS_NUM_THREADS')} thread(s)", flush=True)
    doc = {**env, "default_rtol": DEFAULT_RTOL, "package_null_rtol": G["NULL_RTOL"], "thresholds": list(THRESHOLDS),
           "variants": {k: {"candidate": c, "description": d} for k, (c, d) in VARIANTS.items()},
           "ensembles": []}
    summaries = []
    t0 = time.perf_counter()
    for folder in a.ensembles:
        runs = []
        seeds = sorted(d for d in glob.glob(os.path.join(folder, "seed-*")) if os.path.isdir(d))
        for k, d in enumerate(seeds):
            r = analyze_run(d, fd_check=not a.no_fd)
            runs.append(r)
            if "skipped" in r:
                print(f"  {d}: skipped ({r['skipped']})", flush=True)
                continue
            v = {s: r["states"][s]["variants"]["default"]["count"] if r["states"][s].get("analysable") else None
                 for s in STATES}
            print(f"  [{k + 1}/{len(seeds)}] {os.path.basename(d)} {r['mechanism']}: default before/just/at/during "
                  f"{v['before']}/{v['just_before']}/{v['at']}/{v['during']} (project {r['project']['before']}/"
                  f"{r['project']['at']}/{r['project']['during']}); {r['replayed_steps']} steps replayed, "
                  f"{r['wall_time']:.1f} s", flush=True)
        s = summarise(folder, runs)
        summaries.append(s)
        doc["ensembles"].append({"summary": s, "runs": runs})
        print(f"{folder}: N = {s['n']}, {s['analysed']} packings; rebuilt bitwise: {s['rebuild_bitwise']}; "
              f"default vs trigger.json mismatches: {len(s['default_vs_trigger_json_mismatches'])}", flush=True)
    doc["wall_time"] = time.perf_counter() - t0
    os.makedirs(os.path.dirname(os.path.abspath(a.json)) or ".", exist_ok=True)

    def clean(o):
        if isinstance(o, dict):
            return {(f"{k:.0e}" if isinstance(k, float) else k): clean(v) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [clean(v) for v in o]
        if isinstance(o, (np.integer,)):
            return int(o)
        if isinstance(o, (np.floating, float)):
            return None if not np.isfinite(o) else float(o)
        if isinstance(o, np.bool_):
            return bool(o)
        return o

    with open(a.json, "w") as fh:
        json.dump(clean(doc), fh, indent=1)
    tables = markdown_tables(summaries)
    head = ""
    marker = "<!-- tables -->"
    if os.path.exists(a.md):
        with open(a.md) as fh:
            old = fh.read()
        if marker in old:
            head = old.split(marker)[0]
    with open(a.md, "w") as fh:
        fh.write(head + marker + "\n\n" + f"Generated by `{env['command']}` at git {env['git_commit']} on "
                 f"{env['host']} ({env['date']}, OpenBLAS kernel {env['blas'].get('kernel')}).\n\n" + tables)
    print(f"wrote {a.json} and {a.md} ({doc['wall_time']:.0f} s)", flush=True)
    return doc


if __name__ == "__main__":
    main()
