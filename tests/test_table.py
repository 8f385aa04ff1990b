"""granfail table on synthetic summary.json files with known counts and means."""
import json
import math
import os

import pytest
from scipy.stats import norm

from granfail.study import paper_values as PV
from granfail.study import tables as T
from granfail.cli.main import main


def _summary(n, seed, mechanism=None, **kw):
    s = {"n": n, "seed": seed, "failure_detected": mechanism is not None, "wall_time": 1.0}
    if mechanism is not None:
        s["trigger_mechanism"] = mechanism
    s.update(kw)
    return s


# N = 16: 2 instability, 2 null mode, 1 ambushed, 1 unclassified, 1 without a failure
N16 = [
    _summary(16, 0, "instability", t_trigger=100.0, R_trigger=1.0, trigger_kind="sliding",
             circuits={"3": 1, "4": 4, "even": 4, "odd": 1}, null_modes_before=0, null_modes_at=1,
             null_modes_during=1, energy_contributions={"total_fit": {"imbalance": 90.0, "vkv": -20.0},
                                                        "best_fit": None}, beta_theory=0.3),
    _summary(16, 1, "instability", t_trigger=200.0, R_trigger=2.0, trigger_kind="opening",
             circuits={"3": 3, "4": 2, "even": 2, "odd": 3}, null_modes_before=0, null_modes_at=0,
             null_modes_during=2, energy_contributions={"total_fit": {"imbalance": 70.0, "vkv": 10.0}},
             beta_theory=0.5),
    _summary(16, 2, "null_mode", t_trigger=300.0, R_trigger=None, trigger_kind="sliding"),
    _summary(16, 3, "null_mode", t_trigger=float("nan"), trigger_kind="compound"),
    _summary(16, 4, "ambushed", t_trigger=400.0, trigger_kind="sliding", H_initial=True),
    _summary(16, 5, "unclassified"),
    _summary(16, 6),
]
N32 = [_summary(32, s, "ambushed", t_trigger=10.0 * s) for s in range(3)] + [_summary(32, 9, "instability")]


def _write(root, summaries, prefix=""):
    for s in summaries:
        d = root / f"{prefix}seed-{s['seed']:06d}"
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps(s))


@pytest.fixture
def folders(tmp_path):
    _write(tmp_path / "e16", N16)
    _write(tmp_path / "e32", N32)
    return tmp_path


def _wilson(k, n, conf=T.CONFIDENCE):
    """The Wilson score interval written out (independent of scipy's)."""
    z = norm.ppf(0.5 + conf / 2)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return centre - half, centre + half


def _row(rows, name):
    (r,) = [r for r in rows if r.name == name]
    return r


def test_counts_intervals_and_means(folders):
    rep = T.tabulate([str(folders / "e16"), str(folders / "e32")])
    assert [g.n for g in rep.groups] == [16, 32]
    g = rep.groups[0]
    assert g.seeds == list(range(7)) and g.failures == 6 and g.analysed == 6
    counts = {r.name: (r.count, r.total) for r in g.mechanisms}
    assert counts == {"ambushed": (1, 6), "null_mode": (2, 6), "instability": (2, 6), "unclassified": (1, 6)}
    for r in g.mechanisms:
        assert (r.low, r.high) == pytest.approx(_wilson(r.count, r.total), abs=1e-9)
        assert r.low < r.fraction < r.high
    ins = _row(g.mechanisms, "instability")
    assert ins.paper_count == 8 and ins.paper_total == 26 and ins.paper_fraction == pytest.approx(8 / 26)
    assert ins.paper_inside is (ins.low <= 8 / 26 <= ins.high)
    assert _row(g.mechanisms, "unclassified").paper_count is None
    # t_trigger: 100, 200, 300, 400 (nan and absent ones missing)
    t = _row(g.scalars, "t_trigger")
    assert (t.mean, t.used, t.missing) == (250.0, 4, 3)
    assert t.sd == pytest.approx(math.sqrt(sum((x - 250.0) ** 2 for x in (100, 200, 300, 400)) / 3))
    assert (t.paper_mean, t.paper_sd) == (734, 436)
    R = _row(g.scalars, "R_trigger")
    assert (R.mean, R.used, R.missing) == (1.5, 2, 5) and R.sd == pytest.approx(math.sqrt(0.5))
    H = _row(g.scalars, "H_initial")  # a bool is not a number
    assert (H.mean, H.sd, H.used, H.missing, H.paper_mean) == (None, None, 0, 7, 6.3)
    kinds = {r.name: r.count for r in g.kinds}
    assert kinds == {"sliding": 3, "opening": 1, "closing": 0, "sticking": 0, "reversal": 0, "compound": 1, "none": 0}
    assert _row(g.kinds, "sliding").total == 5 and _row(g.kinds, "sliding").paper_count == 13
    c3 = _row(g.circuits, "3")
    assert (c3.mean, c3.used, c3.missing, c3.paper_mean) == (2.0, 2, 5, 1.58)
    assert _row(g.circuits, "odd").paper_mean == 3.35 and _row(g.circuits, "9").mean is None
    assert [(r.name, r.mean) for r in g.null_modes] == [("before", 0.0), ("at", 0.5), ("during", 1.5)]
    assert _row(g.null_modes, "at").paper_mean == 0.69
    imb = _row(g.energy_total_fit, "imbalance")
    assert (imb.mean, imb.used, imb.paper_mean, imb.paper_sd) == (80.0, 2, 93, 89)
    assert _row(g.energy_total_fit, "beta").mean == pytest.approx(0.4)
    assert _row(g.energy_best_fit, "imbalance").used == 0
    g32 = rep.groups[1]
    assert {r.name: r.count for r in g32.mechanisms}["ambushed"] == 3
    assert _row(g32.mechanisms, "null_mode").paper_fraction == pytest.approx(1 / 19)
    assert _row(g32.null_modes, "during").paper_mean == 0.32
    assert _row(g32.scalars, "t_trigger").paper_mean is None  # the paper's means are for N = 16


def test_text_and_json_output(folders, capsys, tmp_path):
    assert main(["table", str(folders)]) == 0
    text = capsys.readouterr().out
    assert "=== N = 16: 7 packings, 6 with a detected failure, 6 with a trigger mechanism" in text
    assert "=== N = 32: 4 packings" in text and "Wilson" in text
    line = next(x for x in text.splitlines() if x.strip().startswith("t_trigger"))
    assert "250.00 +- 129.10" in line and "734.00 +- 436.00" in line
    assert "n/a" in next(x for x in text.splitlines() if x.strip().startswith("H_initial"))
    assert main(["table", str(folders), "--json", "-"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d == json.loads(json.dumps(T.tabulate([str(folders)]).to_dict()))
    assert d["groups"][0]["mechanisms"][0]["name"] == "ambushed"
    path = tmp_path / "t.json"
    assert main(["table", str(folders), "--json", str(path)]) == 0
    assert json.loads(path.read_text())["groups"][1]["n"] == 32


def test_unreadable_and_duplicate_summaries(folders, capsys):
    bad = folders / "e16" / "seed-000099"
    bad.mkdir()
    (bad / "summary.json").write_text("{not json")
    other = folders / "e16" / "seed-000098"
    other.mkdir()
    (other / "summary.json").write_text(json.dumps({"seed": 98}))
    # the same folder twice, and a folder inside another given one, count once
    rep = T.tabulate([str(folders), str(folders / "e16"), str(folders / "e16" / "seed-000000")])
    assert len(rep.groups[0].seeds) == 7
    assert sorted(os.path.basename(os.path.dirname(p)) for p, _ in rep.unreadable) == ["seed-000098",
                                                                                       "seed-000099"]
    assert main(["table", str(folders)]) == 0
    assert "unreadable:" in capsys.readouterr().out


@pytest.mark.parametrize("make, message", [
    (lambda p: str(p / "nope"), "no such file or folder"),
    (lambda p: (p / "empty").mkdir() or str(p / "empty"), "no readable summary.json"),
])
def test_bad_folders_are_one_line_errors(tmp_path, capsys, make, message):
    assert main(["table", make(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and err[0].startswith("granfail table: error:")


def test_json_target_is_checked_first(folders, capsys):
    assert main(["table", str(folders), "--json", "/nonexistent/dir/t.json"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_wilson_interval_at_the_edges():
    lo, hi = T.wilson_interval(0, 17)
    assert lo == 0.0 and hi == pytest.approx(_wilson(0, 17)[1])
    lo, hi = T.wilson_interval(17, 17)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(_wilson(17, 17)[0])


def test_paper_values_table_ii_totals():
    for n, row in PV.MECHANISM_COUNTS.items():
        assert sum(row[m] for m in PV.MECHANISMS) == row["total"], n
    assert sum(PV.STATUS_CHANGE_KINDS.values()) == PV.MECHANISM_COUNTS[16]["total"]


def _fisher_closed_form(a, b, c, d):
    """Two-sided Fisher p by summing the hypergeometric tables no more likely than the observed one."""
    n1, n2, k = a + b, c + d, a + c

    def prob(x):
        return math.comb(n1, x) * math.comb(n2, k - x) / math.comb(n1 + n2, k)

    p0 = prob(a)
    lo, hi = max(0, k - n2), min(k, n1)
    return sum(prob(x) for x in range(lo, hi + 1) if prob(x) <= p0 * (1 + 1e-7))


@pytest.mark.parametrize("k, n, kp, np_", [(3, 26, 4, 26), (11, 26, 14, 26), (0, 26, 3, 26), (4, 17, 12, 17),
                                           (4, 19, 10, 19), (0, 5, 0, 7)])
def test_fisher_p_against_the_hypergeometric_sum(k, n, kp, np_):
    assert T.fisher_p(k, n, kp, np_) == pytest.approx(_fisher_closed_form(k, n - k, kp, np_ - kp), rel=1e-9)


def test_welch_p_against_the_t_statistic_and_satterthwaite():
    from scipy.stats import t as student
    m1, s1, n1, m2, s2, n2 = 854.42, 667.16, 26, 734.0, 436.0, 26
    v1, v2 = s1 ** 2 / n1, s2 ** 2 / n2
    tt = (m1 - m2) / math.sqrt(v1 + v2)
    df = (v1 + v2) ** 2 / (v1 ** 2 / (n1 - 1) + v2 ** 2 / (n2 - 1))
    assert T.welch_p(m1, s1, n1, m2, s2, n2) == pytest.approx(2 * student.sf(abs(tt), df), rel=1e-9)
    assert T.welch_p(1.0, 0.0, 5, 1.0, 0.0, 5) is None and T.welch_p(1.0, 1.0, 1, 2.0, 1.0, 5) is None


def test_poisson_p_is_the_conditional_binomial_test():
    # 0 modes in 26 packings against 5 in 26: given 5 in all, ours ~ Binomial(5, 1/2)
    assert T.poisson_p(0, 26, 5, 26) == pytest.approx(2 * 0.5 ** 5, rel=1e-12)
    assert T.poisson_p(0, 10, 0, 10) == 1.0
    assert T.poisson_p(10, 20, 10, 20) == pytest.approx(1.0)


def test_rows_carry_the_two_sample_p_values(folders):
    g = T.tabulate([str(folders / "e16")]).groups[0]
    ins = _row(g.mechanisms, "instability")
    assert ins.p_value == pytest.approx(T.fisher_p(ins.count, ins.total, 8, 26))
    assert _row(g.mechanisms, "unclassified").p_value is None  # no paper value
    t = _row(g.scalars, "t_trigger")
    assert t.p_test == "welch" and t.p_value == pytest.approx(T.welch_p(t.mean, t.sd, t.used, 734, 436, 26))
    before = _row(g.null_modes, "before")  # counts per packing, no spread in the paper: Poisson
    assert before.p_test == "poisson"
    assert before.p_value == pytest.approx(T.poisson_p(0, before.used, round(0.19 * 26), 26))
    assert _row(g.scalars, "H_initial").p_value is None  # no values, and no spread in the paper


def test_table_iv_with_the_rotation_loops():
    # the loops of Fig. 5 add to the nontrivial count where a summary records them; a summary without
    # the loop keys is left out of those rows (and the rows are not printed at all when none has them)
    ss = [_summary(16, 0, "null_mode", null_modes_before=0, null_modes_at=1, null_modes_during=1,
                   null_loops_before=1, null_loops_at=1, null_loops_during=0),
          _summary(16, 1, "instability", null_modes_before=0, null_modes_at=0, null_modes_during=2,
                   null_loops_before=0, null_loops_at=2, null_loops_during=0),
          _summary(16, 2, "ambushed", null_modes_before=1, null_modes_at=1, null_modes_during=1)]
    g = T.tabulate_group(16, ss)
    rows = {r.name: r for r in g.null_modes_with_loops}
    assert [rows[k].mean for k in ("before", "at", "during")] == [0.5, 2.0, 1.5]
    assert all(rows[k].used == 2 and rows[k].missing == 1 for k in rows)
    assert rows["at"].paper_mean == PV.NULL_MODES[16]["at"]
    plain = {r.name: r.mean for r in g.null_modes}
    assert plain == {"before": 1 / 3, "at": 2 / 3, "during": 4 / 3}
    rep = T.TableReport(folders=["f"], groups=[g])
    assert "rotation loops" in T.format_report(rep)
    g_old = T.tabulate_group(16, ss[2:])
    assert "rotation loops" not in T.format_report(T.TableReport(folders=["f"], groups=[g_old]))


def test_friction_induced_null_modes_rows():
    # mean over the summaries that record the pebble comparison; the rows appear only when one does
    ss = [_summary(16, 0, "null_mode", friction_null_modes_before=0, friction_null_modes_at=1,
                   friction_null_modes_during=2),
          _summary(16, 1, "instability", friction_null_modes_before=0, friction_null_modes_at=0,
                   friction_null_modes_during=1),
          _summary(16, 2, "ambushed")]
    g = T.tabulate_group(16, ss)
    rows = {r.name: r for r in g.friction_null_modes}
    assert [rows[k].mean for k in ("before", "at", "during")] == [0.0, 0.5, 1.5]
    assert all(rows[k].used == 2 and rows[k].missing == 1 and rows[k].paper_mean is None for k in rows)
    assert "Friction-induced null modes" in T.format_report(T.TableReport(folders=["f"], groups=[g]))
    g_old = T.tabulate_group(16, ss[2:])
    assert "Friction-induced" not in T.format_report(T.TableReport(folders=["f"], groups=[g_old]))


def test_the_dynamic_test_against_the_mechanism(tmp_path):
    # four packings that record the large-packing classes' test, one that predates it
    ss = [_summary(64, 0, "null_mode", dynamic_mechanism="divergence"),
          _summary(64, 1, "instability", dynamic_mechanism="divergence"),
          _summary(64, 2, "divergence", dynamic_mechanism="divergence"),
          _summary(64, 3, "unclassified", dynamic_mechanism=None),
          _summary(64, 4, "ambushed")]
    _write(tmp_path / "e64", ss)
    rep = T.tabulate([str(tmp_path / "e64")])
    g = rep.groups[0]
    assert g.dynamic_tested == 4
    assert g.dynamic_by_mechanism == {"null_mode": {"divergence": 1}, "instability": {"divergence": 1},
                                      "divergence": {"divergence": 1}, "unclassified": {"none": 1}}
    rows = {r.name: r.count for r in g.mechanisms}
    assert rows["divergence"] == 1 and rows["flutter"] == 0 and rows["unclassified"] == 1
    text = T.format_report(rep)
    assert "Growing modes of the frozen-status dynamics" in text and "(4 packings tested)" in text
    # without any summary that records the test there are neither rows nor a cross-table
    _write(tmp_path / "old", [_summary(64, 5, "ambushed")])
    old = T.tabulate([str(tmp_path / "old")]).groups[0]
    assert old.dynamic_tested == 0 and "flutter" not in {r.name for r in old.mechanisms}

