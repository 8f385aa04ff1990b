"""The stability measures of granfail.mechanics.stability on every snapshot of a run, from the loading start to failure.

    python scaling/stability_series.py RUN_DIR [--out JSON] [--n-flutter 30] [--gap T] [--link D]
                                       [--after] [--dense-check]

For each snapshot (loading time 0 to the detected failure; ``--after``
keeps the later ones too) it assembles k and k_geo on the force network
(rattlers out, walls in), finds the null space of k and v_th = k^+ f_ext_dot
as the trigger analysis's measures along the loading do
(granfail.trigger.approach.quasistatic_state), and records:

* Hill / second-order work: the smallest eigenvalues of sym(k_tot) and of
  sym(k) on the admissible subspace (trivial motions and the null space of k
  out), the number of negative ones (inertia), the path second-order work
  ``v k_tot v / v v`` along v_th, along the quasi-static velocity of k_tot
  (``k_tot v = f_ext_dot`` with v off the null space of k_tot) and along the
  DEM velocity;
* flutter: the ``--n-flutter`` eigenvalues of ``M^-1 k_tot`` nearest 0
  (trivial motions and rotational loops deflated), undamped growth,
  the damping rate of the contact law (C = beta k, beta = gamma_n / kn) and
  the damped growth;
* compliance ``|v_th| / |f_ext_dot|`` (and of the k_tot velocity);
* non-affine motion of the DEM velocities (kept grains): the non-affine
  fraction, its participation ratio, D2_min over the contact network (mean,
  max, PR);
* the status-change avalanches in the interval since the previous snapshot
  (gap ``--gap``, default the contact time of the lightest grains;
  ``--link`` a space-time linkage distance in mean diameters).

Writes ``RUN_DIR/stability_series.json`` (or ``--out``): the series, the
avalanche statistics over the whole loading up to failure (with the count
as a function of the gap), and the cost of each measure per snapshot.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

from granfail.dem.contacts import OPEN, STICKING, contact_network, is_sliding
from granfail.io.config import loading_protocol_from_dict
from granfail.io.runfile import RunFile
from granfail.mechanics import stability as st
from granfail.mechanics.modes import classify_null_modes, trivial_motions, velocity_vector
from granfail.mechanics.stiffness import assemble_coo, dof_map
from granfail.params import contact_time
from granfail.trigger.approach import quasistatic_state
from provenance import provenance


def _f(x):
    """JSON-safe float."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def measure(state, params, eps, n_flutter=30, dense_check=False) -> tuple[dict, dict]:
    """All measures of one state: (record, seconds per measure)."""
    cost = {}
    t = time.perf_counter()
    net = contact_network(state)
    dofs = dof_map(net)
    law = params.contact
    rec = {"n_dofs": dofs.size, "n_grains_kept": dofs.n_grains}
    closed = state.contact_status != OPEN
    rec["n_contacts"] = int(np.count_nonzero(closed))
    rec["n_sliding"] = int(np.count_nonzero(is_sliding(state.contact_status[closed])))
    q = quasistatic_state(net, dofs, params, eps)
    k, kg, Z, vth, f = q.k, q.k_geo, q.Z, q.vth, q.fdot
    kt = (k + kg).tocsr()
    modes = classify_null_modes(Z, net, dofs)
    T = trivial_motions(net, dofs)
    rec["null"] = modes.counts
    cost["matrices_null_space_vth"] = time.perf_counter() - t

    # (a) Hill's condition and second-order work
    t = time.perf_counter()
    h = st.hill_spectrum(kt, remove=[T, Z], n_values=6)
    hk = st.hill_spectrum(k, remove=[T, Z], n_values=6, inertia=False)
    rec["hill"] = {"lambda_min": _f(h.min_value), "lambda_min_rel": _f(h.min_value / h.scale),
                   "values": [_f(x) for x in h.values], "n_negative": h.n_negative_total,
                   "lambda_min_k": _f(hk.min_value), "scale": _f(h.scale), "max_residual": _f(h.residuals.max()),
                   "lowest_certified": h.lowest_certified, "method": h.method}
    if dense_check and dofs.size <= 4000:
        hd = st.hill_spectrum(kt, remove=[T, Z], n_values=6, method="dense")
        rec["hill"]["dense_lambda_min"] = _f(hd.min_value)
        rec["hill"]["dense_n_negative"] = hd.n_negative_total
    cost["hill"] = time.perf_counter() - t

    t = time.perf_counter()
    v = velocity_vector(state, dofs)
    # null space of k_tot: trivial motions and the rotation-only mechanisms (k_geo has no r-theta columns)
    Zt = np.column_stack([T, st.annihilated_subspace(kt, modes.rotational)[0]]) if modes.rotational.shape[1] else T
    try:
        vtot, res_tot = st.quasistatic_velocity(kt, f, remove=Zt)
    except st.StabilityError:
        vtot, res_tot = None, math.nan
    paths = {"vth": vth, "dem": v}
    if vtot is not None:
        paths["vtot"] = vtot
    rec["d2w"] = {}
    for name, u in paths.items():
        w = st.path_second_order_work(k, kg, u, f)
        rec["d2w"][name] = {key: _f(w[key]) for key in ("d2w_over_vv", "vkv_over_vv", "d2w_load_over_vv", "cos_f_v")}
    rec["d2w"]["vtot_residual"] = _f(res_tot)
    # (c) compliance
    rec["compliance"] = {"vth": {a: _f(b) for a, b in st.compliance(vth, f).items()}}
    if vtot is not None:
        rec["compliance"]["vtot"] = {a: _f(b) for a, b in st.compliance(vtot, f).items()}
    num = float(v @ vth)
    rec["v_along_vth"] = _f(num / float(vth @ vth)) if vth @ vth > 0 else None
    rec["cos_v_vth"] = _f(num / (np.linalg.norm(v) * np.linalg.norm(vth))) if np.linalg.norm(v) > 0 else None
    cost["paths_compliance"] = time.perf_counter() - t

    # (b) flutter
    t = time.perf_counter()
    m = st.dof_masses(state.mass, state.inertia, state.radius, state.wall_mass, dofs.full_index)
    C, beta = st.stiffness_proportional_damping(k, law.kn, law.kt, law.gamma_n, law.gamma_t)
    fl = st.flutter_spectrum(kt, m, damping=C, remove=Zt, n_values=n_flutter, exact=False)
    s = fl.summary()
    s.pop("method", None)
    rec["flutter"] = {a: (_f(b) if isinstance(b, float) else b) for a, b in s.items()}
    rec["flutter"]["beta"] = beta
    rec["flutter"]["lambda_max_found"] = _f(np.abs(fl.lam).max())
    # the same with every sliding grain contact sticking: the stiffness a small oscillation sees once it
    # reverses the slip (the frozen-status k holds only while the slip keeps its direction); its
    # asymmetry is k_geo's alone, the case of Chattoraj et al.
    if rec["n_sliding"]:
        import dataclasses
        stick = dataclasses.replace(net, status=np.where(is_sliding(net.status), np.int8(STICKING), net.status))
        ks, _ = assemble_coo(stick, law, dofs, geometric=False)
        Ts = trivial_motions(stick, dofs)
        kst = (ks + kg).tocsr()
        Zs = np.column_stack([Ts, st.annihilated_subspace(kst, modes.rotational)[0]]) \
            if modes.rotational.shape[1] else Ts
        try:
            fs = st.flutter_spectrum(kst, m, damping=beta * ks, remove=Zs, n_values=n_flutter,
                                     exact=False).summary()
            rec["flutter_sticking"] = {a: (_f(b) if isinstance(b, float) else b) for a, b in fs.items()
                                       if a != "method"}
        except st.StabilityError as e:
            rec["flutter_sticking"] = {"error": str(e)}
    cost["flutter"] = time.perf_counter() - t

    # (e) non-affine motion of the DEM velocities, kept grains
    t = time.perf_counter()
    g = dofs.grains
    pos, vel = state.pos[g], state.vel[g]
    _, info = st.nonaffine_field(pos, vel)
    slot = dofs.grain_slot
    pi = slot[np.asarray(net.i, np.int64)[dofs.pairs]]
    pj = slot[np.asarray(net.j, np.int64)[dofs.pairs]]
    d2 = st.d2min(pos, vel, pairs=np.stack([pi, pj], axis=1))
    fin = np.isfinite(d2["d2min"])
    vv = float(np.sum(vel * vel))
    rec["nonaffine"] = {"fraction": _f(info["fraction"]), "pr": _f(info["pr"]),
                        "strain_rate": [[_f(x) for x in row] for row in info["strain_rate"]],
                        "d2min_mean": _f(d2["mean"]), "d2min_max": _f(d2["d2min"][fin].max()) if fin.any() else None,
                        "d2min_mean_over_vv": _f(d2["mean"] / (vv / len(g))) if vv > 0 else None,
                        "d2min_pr": _f(st.participation_ratio(np.sqrt(np.where(fin, d2["d2min"], 0.0))[:, None]))}
    # the non-affine part of v_th's grain translations (the quasi-static mode)
    vth_g = vth[:3 * dofs.n_grains].reshape(-1, 3)[:, :2]
    _, info_th = st.nonaffine_field(pos, vth_g)
    rec["nonaffine"]["vth_fraction"] = _f(info_th["fraction"])
    rec["nonaffine"]["vth_pr"] = _f(info_th["pr"])
    cost["nonaffine"] = time.perf_counter() - t
    return rec, cost


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run")
    ap.add_argument("--out", default=None)
    ap.add_argument("--n-flutter", type=int, default=30)
    ap.add_argument("--gap", type=float, default=None, help="avalanche gap (default: the contact time)")
    ap.add_argument("--link", type=float, default=None, help="space-time link distance, mean grain diameters")
    ap.add_argument("--after", action="store_true", help="keep the snapshots after the failure")
    ap.add_argument("--dense-check", action="store_true", help="check the sparse Hill path against LAPACK")
    ap.add_argument("--every", type=int, default=1)
    a = ap.parse_args(argv)
    rf = RunFile(a.run)
    params = rf.params
    proto = loading_protocol_from_dict(rf.meta.get("loading", {}))
    eps = proto.loading_rate(params)
    t_fail = rf.failure_time
    times = rf.snapshot_times()
    info = rf.snapshot_info()
    pick = [q for q in range(len(times)) if times[q] >= -1e-9 and (a.after or t_fail is None or times[q] <= t_fail)]
    pick = pick[::a.every] + ([pick[-1]] if pick and pick[-1] not in pick[::a.every] else [])
    ev = rf.events
    et = ev.time - rf.t_start
    gap = a.gap if a.gap is not None else contact_time(params)
    diam = 2.0 * float(np.mean(rf.snapshot(pick[0]).radius)) if pick else 1.0
    link = None if a.link is None else a.link * diam
    series, costs = [], []
    prev_t = 0.0
    for q in pick:
        state = rf.snapshot(q)
        t0 = time.perf_counter()
        rec, cost = measure(state, params, eps, a.n_flutter, a.dense_check)
        rec = {"t": float(times[q]), "label": info[q][3], **rec}
        # avalanches since the previous snapshot
        t1 = time.perf_counter()
        sel = (et > prev_t) & (et <= times[q])
        av = st.avalanches(et[sel], ev.i[sel], ev.j[sel], gap, pos=state.pos, radius=state.radius,
                           link_distance=link)
        stats = st.avalanche_statistics(av, t_span=float(times[q] - prev_t) if times[q] > prev_t else None)
        rec["avalanches"] = {"events": int(sel.sum()), "n": stats["n_avalanches"], "rate": _f(stats.get("rate")),
                             "mean_size": _f(stats.get("mean_size")), "max_size": stats.get("max_size"),
                             "max_rg_over_d": _f(stats.get("max_rg", math.nan) / diam),
                             "max_grains": stats.get("max_grains")}
        cost["avalanches"] = time.perf_counter() - t1
        cost["total"] = time.perf_counter() - t0
        prev_t = float(times[q])
        series.append(rec)
        costs.append(cost)
        fl = rec["flutter"]
        print(f"t={rec['t']:9.3f} dofs={rec['n_dofs']} sliding={rec['n_sliding']:4d} "
              f"hill min={rec['hill']['lambda_min']:.4g} neg={rec['hill']['n_negative']} "
              f"d2w(vth)={rec['d2w']['vth']['d2w_over_vv']:.4g} "
              f"C(vth)={rec['compliance']['vth']['compliance']:.4g} "
              f"flutter g/delta={fl['max_growth_over_damping_complex']:.3g} gd={fl['max_growth_damped']:.3g} "
              f"stick g/delta={rec.get('flutter_sticking', {}).get('max_growth_over_damping_complex', math.nan):.3g} "
              f"na={rec['nonaffine']['fraction']:.3f} aval={rec['avalanches']['n']} "
              f"[{cost['total']:.1f} s]", flush=True)
    # whole-loading avalanche statistics up to failure
    t_end = t_fail if t_fail is not None else float(times.max())
    sel = (et >= 0) & (et <= t_end)
    last = rf.snapshot(pick[-1]) if pick else None
    av = st.avalanches(et[sel], ev.i[sel], ev.j[sel], gap, pos=None if last is None else last.pos,
                       radius=None if last is None else last.radius, link_distance=link)
    whole = st.avalanche_statistics(av, t_span=t_end, s_min=10)
    gaps = (gap * np.logspace(-2, 2, 17)).tolist()
    out = {"run": os.path.abspath(a.run), "n": params.n, "seed": params.seed, "failure_time": t_fail,
           "loading_rate": eps, "gap": gap, "link_distance": link, "mean_diameter": diam,
           "series": series,
           "avalanches_to_failure": {k: (v if not isinstance(v, float) else _f(v)) for k, v in whole.items()},
           "gap_sensitivity": {"gaps": gaps, "counts": st.avalanche_count_vs_gap(et[sel], gaps).tolist()},
           "cost_per_snapshot": {k: float(np.mean([c[k] for c in costs])) for k in costs[0]} if costs else {},
           "cost_max": {k: float(np.max([c[k] for c in costs])) for k in costs[0]} if costs else {}}
    out["provenance"] = provenance("stability_series.py", sys.argv[1:] if argv is None else argv)
    path = a.out or os.path.join(a.run if os.path.isdir(a.run) else os.path.dirname(a.run), "stability_series.json")
    with open(path + ".part", "w") as fh:
        json.dump(out, fh, indent=1)
    os.replace(path + ".part", path)
    print(f"wrote {path}; mean cost per snapshot {out['cost_per_snapshot'].get('total', math.nan):.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
