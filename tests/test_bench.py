"""The benchmark scripts of scaling/: refused arguments, and small runs (slow)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _script(name, *args, cwd):
    return subprocess.run([sys.executable, str(ROOT / "scaling" / name), *args], cwd=cwd, capture_output=True,
                          text=True, timeout=600, env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))


@pytest.mark.parametrize("name,args", [
    ("bench_svd.py", ["--n-lsit", "16"]),                 # a typo, refused before the sweep starts
    ("bench_svd.py", ["--n-list", "16", "64"]),            # one list syntax: commas
    ("bench_svd.py", ["--kinds", "relaxed"]),
    ("bench_svd.py", ["--methods", "nope"]),
    ("bench_svd.py", ["-n-list", "16"]),                   # single dash, not a PETSc option
    ("bench_svd.py", ["--compare", "no/such.json"]),
    ("bench_dem.py", ["--n-list", "16 256"]),
    ("bench_dem.py", ["--repeat", "0"]),
    ("bench_dem.py", ["-granfail_svd_eps_monitor"]),       # no PETSc options: the DEM benchmark runs no solver
    ("bench_cores.py", ["--repeat", "0"]),
    ("bench_cores.py", ["--reapeat", "2"]),
])
def test_bad_arguments_exit_2_and_write_nothing(tmp_path, name, args):
    r = _script(name, *args, "--json", str(tmp_path / "out.json"), cwd=tmp_path)
    assert r.returncode == 2 and "error" in r.stderr
    assert not (tmp_path / "out.json").exists() and list(tmp_path.iterdir()) == []


def test_bench_svd_unused_petsc_option_is_an_error(tmp_path):
    r = _script("bench_svd.py", "--n-list", "16", "--kinds", "prepared", "--methods", "dense", "--repeat", "1",
                "--cache", "", "--json", str(tmp_path / "s.json"), "--chart", "none", "-granfail_nothing_here", "1",
                cwd=tmp_path)
    assert r.returncode == 2 and "granfail_nothing_here" in r.stderr


@pytest.mark.slow
def test_bench_svd_small_run(tmp_path):
    out, png = tmp_path / "svd.json", tmp_path / "svd.png"
    r = _script("bench_svd.py", "--n-list", "16", "--repeat", "1", "--kinds", "prepared,near_failure",
                "--methods", "dense,auto,lu_pinv,cross_sinvert,svd_cross_sinvert0", "--cache", str(tmp_path / "c"),
                "--json", str(out), "--chart", str(png), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert [c["kind"] for c in doc["cases"]] == ["prepared", "near_failure"] and png.stat().st_size > 0
    for case in doc["cases"]:
        m = case["methods"]
        assert m["dense"]["reference"] == "self" and case["lu_time"] > 0 and case["sigma_max_bound"] <= 1e-9
        for name in ("auto", "lu_pinv", "cross_sinvert"):
            assert m[name]["status"] == "ok" and m[name]["null_dim"] == m["dense"]["null_dim"]
        # the naive peer factors a singular matrix: never reported ok with a wrong null dimension
        assert m["svd_cross_sinvert0"]["status"] == "ok" or m["svd_cross_sinvert0"]["failure"]
    assert doc["cases"][1]["asymmetry"] > 1e-6 > doc["cases"][0]["asymmetry"]
    # a second run compares with the first (same null dimension and values)
    r = _script("bench_svd.py", "--n-list", "16", "--repeat", "1", "--kinds", "prepared", "--methods", "auto",
                "--cache", str(tmp_path / "c"), "--json", str(tmp_path / "again.json"), "--compare", str(out),
                cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "again.json").read_text())["compare"][0]["ok"] is True


@pytest.mark.slow
def test_bench_dem_small_run(tmp_path):
    out = tmp_path / "dem.json"
    r = _script("bench_dem.py", "--n-list", "16,64", "--repeat", "1", "--block-seconds", "0.05", "--no-full-run",
                "--cache", "", "--json", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    d = json.loads(out.read_text())
    assert [x["n"] for x in d["stepping"]] == [16, 64]
    assert d["stepping"][0]["us_per_step"] > 0 and "us/step" in r.stdout


def test_bench_cores_small_run(tmp_path):
    """One alternation of a short DEM run alone and as a pair: the JSON has both times and the bound."""
    out = tmp_path / "cores.json"
    r = _script("bench_cores.py", "--repeat", "1", "--n", "16", "--t-max", "5", "--json", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert len(doc["alone_s"]) == len(doc["pair_s"]) == 1 and doc["alone_s"][0] > 0
    assert doc["throughput_bound_2_ranks"] == pytest.approx(2 / doc["slowdown_median"])
    assert "two ranks can give at most" in r.stdout
