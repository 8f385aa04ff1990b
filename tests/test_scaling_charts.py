"""scaling/scaling_charts.py: the power-law fit on exact laws, the tables of
fake ensembles (counts, intervals, means) and the import of the small
result files only."""
import json
import math
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir, "scaling"))
import scaling_charts as SC  # noqa: E402

HERE_RESULTS = os.path.join(os.path.dirname(__file__), os.pardir, "scaling", "results")


def test_power_fit_recovers_an_exact_law():
    ns = [16, 64, 256, 1024]
    f = SC.power_fit(ns, [3.0 * n ** 1.5 for n in ns])
    assert f["exponent"] == pytest.approx(1.5, rel=1e-12) and f["prefactor"] == pytest.approx(3.0, rel=1e-10)
    assert SC.power_fit([16], [1.0]) is None  # one point has no slope
    assert SC.power_fit([16, 32], [None, 0.0]) is None  # no positive values


def _summary(n, seed, mech, R, wall, analysis, loc=None):
    return {"n": n, "seed": seed, "failure_detected": True, "trigger_mechanism": mech, "trigger_kind": "sliding",
            "R_trigger": R, "t_trigger": 10.0 * R, "wall_time": wall, "trigger_analysis_time": analysis,
            "steps": 1000, "null_modes_before": 0, "null_modes_at": 1, "null_modes_during": 0, "localisation": loc}


def _write(tmp_path, summaries):
    for s in summaries:
        d = tmp_path / "study" / f"n{s['n']}" / f"seed-{s['seed']:06d}"
        d.mkdir(parents=True, exist_ok=True)
        (d / "summary.json").write_text(json.dumps(s))
        (d / "run.h5").write_bytes(b"not small")


def test_tables_of_fake_ensembles(tmp_path):
    loc = {"pr_motion": 0.5, "pr_mode": 0.25, "wall_distance_rel": 0.2, "wall_distance": 1.0}
    ss = [_summary(16, k, "null_mode" if k < 3 else "instability", 1.0 + k, 2.0, 1.0, loc) for k in range(4)]
    ss += [_summary(64, 10 + k, "ambushed", 2.0, 8.0, 4.0) for k in range(3)]
    _write(tmp_path, ss)
    data = SC.gather([str(tmp_path / "study" / "n16"), str(tmp_path / "study" / "n64")])
    g16, g64 = data["groups"]
    assert (g16["n"], g16["seeds"], g64["seeds"]) == (16, 4, 3)
    m = g16["mechanisms"]
    assert (m["null_mode"]["count"], m["null_mode"]["total"], m["instability"]["count"]) == (3, 4, 1)
    assert m["null_mode"]["low"] < 0.75 < m["null_mode"]["high"]
    assert m["null_mode"]["paper_count"] == 14  # the paper's Table II at N = 16
    assert g16["R_trigger"]["mean"] == pytest.approx(2.5)
    assert g16["R_trigger"]["sem"] == pytest.approx(math.sqrt(5 / 3) / 2)
    assert g16["grains_in_motion"]["mean"] == pytest.approx(8.0)  # N PR = 16 x 0.5
    assert g64["grains_in_motion"]["n"] == 0  # no localisation in these summaries
    # cost laws: 2 s at N = 16 and 8 s at 64 is N^1
    assert data["fits"]["cost_dem"]["exponent"] == pytest.approx(1.0, rel=1e-12)
    md = SC.markdown(data)
    assert "| null_mode | 3/4 (" in md and "| ambushed | 0/4 (" in md and "3/3 (" in md


def test_every_unclassified_packing_is_listed_with_its_code(tmp_path):
    ss = [_summary(16, 1, "unclassified", 1.0, 2.0, 1.0), _summary(16, 2, "null_mode", 1.0, 2.0, 1.0),
          _summary(16, 3, "unclassified", 1.0, 2.0, 1.0), _summary(4096, 9, "unclassified", 1.0, 2.0, 1.0)]
    ss[0]["unclassified_because"] = "no_later_change"
    ss[1]["unclassified_because"] = None           # a classified packing carries none
    ss[3]["unclassified_because"] = "later_rise_fast"
    _write(tmp_path, ss)                            # ss[2] predates the key
    data = SC.gather([str(tmp_path / "study" / "n16"), str(tmp_path / "study" / "n4096")])
    assert [(r["n"], r["seed"], r["unclassified_because"]) for r in data["unclassified"]] == [
        (16, 1, "no_later_change"), (16, 3, SC.NOT_RECORDED), (4096, 9, "later_rise_fast")]
    counts = data["unclassified_because"]
    assert list(counts) == ["later_rise_fast", "no_later_change", SC.NOT_RECORDED]  # UNCLASSIFIED_BECAUSE's order
    assert counts["no_later_change"] == {16: 1, 4096: 0} and counts["later_rise_fast"] == {16: 0, 4096: 1}
    md = SC.markdown(data)
    assert "| no_later_change | 1 | 0 |" in md and "| 4096 | 9 | later_rise_fast | sliding |" in md


def test_import_copies_the_summaries_and_not_the_run_files(tmp_path):
    _write(tmp_path, [_summary(32, 5, "instability", 1.0, 1.0, 1.0)])
    dest = tmp_path / "results"
    assert SC.import_summaries(str(tmp_path / "study"), str(dest)) == 1
    assert json.loads((dest / "n32" / "seed-000005" / "summary.json").read_text())["seed"] == 5
    assert not (dest / "n32" / "seed-000005" / "run.h5").exists()


def test_ranks_chart_reads_the_benchmarks_and_says_what_is_missing(tmp_path):
    """scaling/ranks_chart.py: medians and ratios of fake 1/2-rank results; a missing input is named."""
    import ranks_chart as RC
    ens = {"n": 64, "seeds": 8, "t_max": 0.0, "load_before": [0.1, 0.2, 0.3],
           "1ranks": {"walls_s": [100.0, 120.0, 80.0]}, "2ranks": {"walls_s": [60.0, 50.0, 70.0]}}
    (tmp_path / "ranks_per_run.json").write_text(json.dumps({"ensemble": ens}))
    data = RC.gather(str(tmp_path))
    t = data["throughput"]
    assert t["median"][1] == pytest.approx(3600 * 8 / 100.0) and t["median"][2] == pytest.approx(3600 * 8 / 60.0)
    md = RC.markdown(data)
    assert "1.67x" in md and "0.1, 0.2, 0.3" in md
    assert "probe_1ranks" in md and "svd_n65536_lu_1rank.json" in md  # named as missing, not left out silently
    svd = {"cases": [{"kind": "prepared", "lu_times": [2.0, 3.0, 2.5],
                      "methods": {"auto": {"status": "ok", "times": [9.0, 8.0, 10.0]}}}]}
    (tmp_path / "svd_n65536_lu_1rank.json").write_text(json.dumps(svd))
    svd["cases"][0]["methods"]["auto"]["times"] = [12.0]
    (tmp_path / "svd_n65536_lu_2ranks.json").write_text(json.dumps(svd))
    data = RC.gather(str(tmp_path))
    (row,) = data["analyses"]
    assert row["s"] == {1: 9.0, 2: 12.0} and row["lu_s"] == {1: 2.5, 2: 2.5}
    assert "0.75x (slower)" in RC.markdown(data)
    assert RC.main(["--results", str(tmp_path), "--out", str(tmp_path)]) == 0
    assert (tmp_path / "scaling_ranks.png").stat().st_size > 0 and (tmp_path / "scaling_ranks.md").exists()


def test_the_page_blocks_are_replaced_between_their_markers_only():
    import readme_tables as R
    with open(os.path.join(HERE_RESULTS, "scaling_tables.md")) as fh:
        md = fh.read()
    blocks = R.page_blocks(md)
    assert "| Table II |" not in blocks["scaling-tables"]  # tables only, not the section titles
    assert blocks["scaling-tables"].startswith("Table II extended") and "| N | DEM on 1 rank (h) |" in blocks["sizing"]
    readme = ("intro\n<!-- scaling-tables:begin -->\nold tables\n<!-- scaling-tables:end -->\nmiddle\n"
              "<!-- sizing:begin -->old sizing<!-- sizing:end -->\nend\n")
    new = R.update_page(readme, blocks)
    assert "old" not in new and new.startswith("intro\n<!-- scaling-tables:begin -->\nTable II extended")
    assert "\n<!-- scaling-tables:end -->\nmiddle\n<!-- sizing:begin -->\n| N | DEM" in new and new.endswith(
        "(the median).\n<!-- sizing:end -->\nend\n")
    assert R.update_page(new, blocks) == new  # rebuilding twice changes nothing
    with pytest.raises(ValueError, match="exactly one <!-- sizing:begin -->"):
        R.update_page(readme.replace("<!-- sizing:end -->", ""), blocks)
    with pytest.raises(ValueError, match="no section '## Mechanisms"):
        R.page_blocks(md.replace("## Mechanisms", "## Mechanismz"))


def test_the_committed_results_page_holds_the_committed_tables():
    """docs/results/scaling.md's generated blocks are what scaling_tables.md gives (rerun
    scaling_charts.py --page docs/results/scaling.md, or docs/generate.py)."""
    import readme_tables as R
    with open(os.path.join(HERE_RESULTS, "scaling_tables.md")) as fh:
        blocks = R.page_blocks(fh.read())
    with open(os.path.join(HERE_RESULTS, "..", "..", R.PAGE)) as fh:
        page = fh.read()
    assert all(f"<!-- {name}:begin -->" in page for name in R.MARKERS)
    assert R.update_page(page, blocks) == page


def test_make_results_gives_the_committed_tables_bit_for_bit(tmp_path, capsys, monkeypatch):
    """`make results` regenerates the committed tables from the committed summaries; the tables and
    the paper's tables then equal the committed files byte for byte (the fits are exactly rounded
    sums, independent of the BLAS kernel)."""
    import pathlib
    from granfail.cli.main import main
    root = pathlib.Path(__file__).resolve().parents[1]
    results = root / "scaling" / "results"
    assert SC.main(["--out", str(tmp_path)]) == 0
    capsys.readouterr()
    for name in ("scaling_tables.md", "scaling_tables.json"):
        assert (tmp_path / name).read_bytes() == (results / name).read_bytes(), name
    ensembles = [f"scaling/results/ensembles/n{n}" for n in (16, 32, 64)]   # as make results names them
    monkeypatch.chdir(root)
    assert main(["table", *ensembles]) == 0
    assert capsys.readouterr().out == (results / "trigger_tables_n16_32_64.txt").read_text()
    assert main(["table", *ensembles, "--json", str(tmp_path / "t.json")]) == 0
    assert (tmp_path / "t.json").read_bytes() == (results / "trigger_tables_n16_32_64.json").read_bytes()
