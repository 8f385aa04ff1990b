"""scaling/accuracy.py: the comparison tables built from fake seed folders, the variant ladders, the CLI."""
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def acc():
    spec = importlib.util.spec_from_file_location("accuracy_script", ROOT / "scaling" / "accuracy.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _seed(folder, seed, **summary):
    d = folder / f"seed-{seed:06d}"
    d.mkdir(parents=True)
    name = "error.json" if "error" in summary else "summary.json"
    (d / name).write_text(json.dumps(summary))


def _done(R_f, R_t, mech, wall=10.0, trig=2.0):
    return dict(failure_detected=True, R_failure=R_f, R_trigger=R_t, trigger_mechanism=mech,
                wall_time=wall, trigger_analysis_time=trig)


def test_errors_agreement_cost_and_failures(acc, tmp_path):
    ref, var = tmp_path / "ref", tmp_path / "var"
    for s, (rf, rt, m) in enumerate([(1.5, 1.4, "null_mode"), (0.9, 0.8, "ambushed"), (2.0, None, "unclassified")]):
        _seed(ref, s, **_done(rf, rt, m))
    _seed(var, 0, **_done(1.6, 1.1, "null_mode", wall=20.0))
    _seed(var, 1, **_done(0.8, 0.7, "instability", wall=30.0, trig=4.0))
    _seed(var, 2, **_done(2.0, 1.9, "unclassified", wall=40.0))
    seeds = [0, 1, 2]
    r = acc.compare(acc.seed_records(str(var), seeds), acc.seed_records(str(ref), seeds))
    assert r["status"] == "ok" and r["seeds_finished"] == 3
    assert r["R_trigger_error"]["n"] == 2  # seed 2 has no R_trigger in the reference
    assert r["R_trigger_error"]["max"] == pytest.approx(0.3)
    assert r["R_trigger_error"]["mean"] == pytest.approx(0.2)
    assert r["R_failure_error"]["mean"] == pytest.approx(0.2 / 3)
    assert r["mechanism_agreement"] == {"n": 3, "agree": 2, "fraction": pytest.approx(2 / 3)}
    assert r["median_cost_s"] == pytest.approx(34.0)  # DEM + trigger analysis, median over seeds
    # a seed that raised, one that did not fail, and a missing one
    bad = tmp_path / "bad"
    _seed(bad, 0, error="ValueError: boom")
    _seed(bad, 1, failure_detected=False, stopped_because="t_max reached", wall_time=5.0)
    r = acc.compare(acc.seed_records(str(bad), seeds), acc.seed_records(str(ref), seeds))
    assert r["status"] == "failed" and r["seeds_finished"] == 2
    assert any("boom" in x for x in r["reasons"]) and any("no failure" in x for x in r["reasons"])
    # tabulated with the reference row and the variants that did not run
    variants = [{"name": "ref", "sets": []}, {"name": "var", "sets": ["scene.dt=1"]},
                {"name": "no", "sets": ["scene.dt=2"], "refused": "dt=2: above the stability limit"}]
    records = {"ref": acc.seed_records(str(ref), seeds), "var": acc.seed_records(str(var), seeds)}
    rows = acc.tabulate(variants, records, "ref")
    assert rows[0]["reference"] and rows[0]["R_trigger_error"]["max"] == 0
    assert rows[2]["status"] == "failed" and "refused" in rows[2]["reasons"][0]
    doc = {"study": "dt", "chart": "x.png", "context": {"load_average_1min": 3.0, "commit": "abc"},
           "ensembles": [{"n": 16, "seeds": seeds, "stability_limit": 1.0, "rows": rows}]}
    md = acc.study_markdown(doc)
    assert "ref *ref*" in md and "2/3" in md and "refused" in md


def test_dt_ladder_follows_the_parameter_checks(acc):
    from granfail.params import SceneParams, stable_time_step
    limit = stable_time_step(SceneParams(n=16))
    vs = acc.dt_variants(16, [100, 50, 1], [0.9, 1.5])
    by = {v["name"]: v for v in vs}
    assert by["default"]["dt"] == SceneParams(n=16).time_step
    # dt_safety = 1 is capped at half the limit, like the default: the same run, not repeated
    assert by["dt_safety=1"].get("same_as") == "default"
    assert "refused" not in by["dt=0.9x limit"] and by["dt=0.9x limit"]["dt"] == pytest.approx(0.9 * limit)
    assert "stability limit" in by["dt=1.5x limit"]["refused"]
    rates = acc.rate_variants(64, [0.5, 1])
    assert rates[1]["sets"] == [] and rates[0]["t_max"] == 2 * rates[1]["t_max"]
    assert rates[0]["rate"] == pytest.approx(0.5 * 1.28e-3 * 2.0)


@pytest.mark.parametrize("args", [["--bogus"], ["--stud", "dt"], ["--study", "speed"], ["--factors", "0,1"],
                                  ["--dt-ensemble", "16"]])
def test_refused_arguments(args, tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "scaling" / "accuracy.py"), *args, "--no-run",
                        "--results", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "error" in r.stderr
    assert not list(tmp_path.iterdir())


def test_quasistatic_pairs_seeds_with_the_reference(acc, tmp_path):
    ref_root, scratch = tmp_path / "study", tmp_path / "scratch"
    _seed(ref_root / "n64", 1, **_done(1.00, 0.98, "null_mode"), trigger_reason="because")
    _seed(ref_root / "n64", 2, **_done(2.00, 1.90, "ambushed"))
    halved = Path(acc.folder_of(str(scratch), 64, acc.rate_variants(64, [0.5])[0]["sets"]))
    _seed(halved, 1, **_done(1.01, 0.99, "instability"), trigger_reason="other")
    _seed(halved, 2, **_done(2.00, 1.95, "ambushed"))
    doc = acc.quasistatic([(64, [1, 2, 3])], 0.5, str(ref_root), str(scratch), False, lambda: False)
    rows = doc["ensembles"][0]["rows"]
    assert rows[0]["mechanism_agrees"] is False and rows[0]["dR_trigger"] == pytest.approx(0.01)
    assert rows[1]["mechanism_agrees"] is True and rows[1]["dR_trigger"] == pytest.approx(0.05)
    assert "mechanism_agrees" not in rows[2]  # neither run exists
    doc["context"] = {"commit": "abc", "load_average_1min": 1.0}
    md = acc.quasistatic_markdown(doc)
    assert "unchanged on 1 of 2 seeds compared (3 asked)" in md and "because" in md and "other" in md
