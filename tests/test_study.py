"""granfail study: a TOML study file is checked whole before any work, each
N runs as granfail ensemble into OUT/n<N>/, study.json counts every N, a
rerun skips what is finished, and jobs/study.sh under its own mpirun -n 2
gives the serial study's results.

The runs are the short N = 16 packings of tests/test_ensemble.py (FAST):
they stop at t_max before failing, so no trigger analysis runs.
"""
import json
import os
import shutil
import signal
import subprocess
import sys

import pytest

from granfail.study import ensemble as E
from granfail.study import studyfile as S
from granfail.cli.main import main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FAST = ["preparation.compress_time=6", "preparation.settle_time=4", "loading.snapshot_interval=10",
        "loading.t_max=60"]
FAST_TOML = """
[preparation]
compress_time = 6
settle_time = 4
[loading]
snapshot_interval = 10
t_max = 60
"""
TINY = FAST_TOML + """
[[ensemble]]
n = 16
seeds = "0-1"
"""
VOLATILE = {"wall_time", "resumed", "trigger_analysis_time"}
TIMING = {"wall_time", "finished", "processes"}  # what a study.json row may differ in between invocations


def _write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def _summaries(folder, seeds=(0, 1)):
    res = {}
    for s in seeds:
        with open(os.path.join(E.seed_folder(str(folder), s), "summary.json")) as fh:
            res[s] = {k: v for k, v in json.load(fh).items() if k not in VOLATILE}
    return res


def _rows(study_json):
    with open(study_json) as fh:
        d = json.load(fh)
    return [{k: v for k, v in r.items() if k not in TIMING} for r in d["ensembles"]]


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    """The tiny study run once, serially, through the command line."""
    home = tmp_path_factory.mktemp("study")
    path = _write(home, TINY, "tiny.toml")
    rc = main(["study", path, "--quiet"])
    assert rc == 0
    return home / "tiny"


# ---------------------------------------------------------------------------- refused before any work

BAD = [
    ("frobnicate = 1\n" + TINY, "frobnicate: unknown key"),
    (TINY + "colour = 'red'\n", "ensemble[1].colour: unknown key; known: n, seeds"),
    (TINY.replace('seeds = "0-1"', "seeds = {first = 0, cnt = 2}"), "seeds.cnt: unknown key"),
    (TINY.replace("t_max = 60", "t_mox = 60"), "loading.t_mox: unknown key 't_mox'"),
    (TINY + "[ensemble.loading]\ntail = 'long'\n", "ensemble[1] (n = 16): loading.tail: expected a number"),
    (TINY.replace("n = 16", "n = 16.0"), "ensemble[1].n: expected an integer, got the float 16.0"),
    (TINY.replace('seeds = "0-1"', "seeds = 5"), "seeds: expected a range string"),
    ("ranks_per_run = '2'\n" + TINY, "ranks_per_run: expected an integer, got the string '2'"),
    ("out = 3\n" + TINY, "out: expected a folder name"),
    (TINY.replace('seeds = "0-1"', 'seeds = "5-3"'), "seeds = '5-3': the range 5-3 is empty"),
    (TINY.replace('seeds = "0-1"', "seeds = {first = 4, count = 0}"), "seeds.count = 0: the seed range is empty"),
    (TINY.replace("n = 16", "n = 1"), "ensemble[1].n: expected an integer >= 2, got 1"),
    (TINY + '[[ensemble]]\nn = 16\nseeds = "4-5"\n', "ensemble[2] (n = 16).n: N = 16 is given twice"),
    (TINY + "ranks_per_run = 0\n", "ranks_per_run: expected an integer >= 1, got 0"),
    (TINY + "ranks_per_run = true\n", "ranks_per_run: expected an integer, got a boolean"),
    ("group_work = 3\n" + TINY, "group_work: expected one of 'probes', 'solves', got 3"),
    (TINY + "group_work = 'both'\n", "ensemble[1] (n = 16).group_work: expected one of 'probes', 'solves', "
                                     "got 'both'"),
    ("[scene]\nseed = 3\n" + TINY, "scene.seed: not allowed in a study"),
    (TINY + "[ensemble.scene]\nseed = 3\n", "ensemble[1] (n = 16): scene.seed: not allowed"),
    (TINY + "[ensemble.scene]\nn = 32\n", "scene.n: not allowed in a study"),
    ("[solver]\nksp_type = 'cg'\n" + TINY, "solver.ksp_type: not a granfail solver option"),
    ("[solver]\ngranfail_trigger_svd_method = ['a']\n" + TINY, "expected a string, number or boolean"),
    ("[scene]\nr_min = 0.2\n" + TINY, "ensemble[1] (n = 16): "),  # r_min > r_max, found by building it
    ("ensemble = 3\n", "ensemble: expected one [[ensemble]] table per N"),
    ("[loading\n", "not valid TOML"),
]


@pytest.mark.parametrize("text, message", BAD, ids=[m for _, m in BAD])
def test_a_bad_study_file_is_refused_with_one_line_before_any_work(tmp_path, capsys, text, message):
    path = _write(tmp_path, text)
    assert main(["study", path, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("granfail study: error: ") and message in err[0], err
    assert path in err[0] or "not valid TOML" not in message
    assert sorted(os.listdir(tmp_path)) == ["s.toml"]


def test_refusals_name_the_file_and_nothing_else_is_needed(tmp_path, capsys):
    assert main(["study", str(tmp_path / "none.toml")]) == 2
    assert "none.toml: no such file" in capsys.readouterr().err
    path = _write(tmp_path, TINY)
    assert main(["study", path, "--only-n", "32"]) == 2
    assert "--only-n 32: not an N of the study (N = 16)" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["study", path, "--frobnicate"])
    assert e.value.code == 2 and "unrecognized arguments: --frobnicate" in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == ["s.toml"]


def test_an_out_that_is_a_file_is_refused(tmp_path, capsys):
    path = _write(tmp_path, TINY)
    (tmp_path / "out").write_text("x")
    assert main(["study", path, "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err.strip() == f"granfail study: error: {tmp_path / 'out'}: exists and is not a folder"
    assert (tmp_path / "out").read_text() == "x"


def test_ranks_per_run_that_does_not_divide_the_processes_is_refused(tmp_path, capsys):
    path = _write(tmp_path, TINY + "ranks_per_run = 2\n")
    assert main(["study", path]) == 2
    err = capsys.readouterr().err
    assert "ranks_per_run = 2 does not divide the 1 process(es)" in err and "n = 16" in err
    assert sorted(os.listdir(tmp_path)) == ["s.toml"]


def test_a_folder_of_another_configuration_is_refused_before_any_work(tmp_path, capsys):
    out = tmp_path / "out"
    E.run_ensemble(E.make_config(16, sets=FAST[:3] + ["loading.t_max=10"]), [0], str(out / "n16"))
    before = sorted(os.listdir(out / "n16"))
    path = _write(tmp_path, TINY + '[[ensemble]]\nn = 32\nseeds = "0"\n')
    assert main(["study", path, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "n16: holds an ensemble of another configuration" in err[0]
    assert sorted(os.listdir(out)) == ["n16"] and sorted(os.listdir(out / "n16")) == before


# ---------------------------------------------------------------------------- the parsed study

def test_the_study_is_a_frozen_dataclass_with_the_ensemble_configuration(tmp_path):
    path = _write(tmp_path, "ranks_per_run = 1\n[solver]\ngranfail_trigger_svd_eps_tol = 1e-10\n" + TINY
                  + "[ensemble.loading]\nt_max = 80\n"
                  + '[[ensemble]]\nn = 32\nseeds = {first = 7, count = 3}\nranks_per_run = 2\n'
                  + 'group_work = "solves"\n')
    st = S.read_study(path)
    assert st.out == str(tmp_path / "s") and st.path == path
    assert [(e.n, e.seeds, e.seeds_text, e.ranks_per_run, e.group_work) for e in st.ensembles] == [
        (16, (0, 1), "0-1", 1, "probes"), (32, (7, 8, 9), "7-9", 2, "solves")]
    plan = S.plan(st, processes=2)["ensembles"]
    assert [r["command"][-4:] for r in plan][1] == ["--ranks-per-run", "2", "--group-work", "solves"]
    assert st.solver == (("granfail_trigger_svd_eps_tol", "1e-10"),)
    # the shared configuration, with the per-N override on top of it for N = 16 only
    assert st.ensembles[0].config().given == E.make_config(16, sets=FAST[:3] + ["loading.t_max=80"]).given
    assert st.ensembles[1].config().given == E.make_config(32, sets=FAST).given
    with pytest.raises(AttributeError):
        st.out = "elsewhere"
    assert [e.n for e in st.select([32])] == [32]
    assert S.read_study(path, out="o").out == os.path.abspath("o")


def test_out_in_the_file_is_relative_to_the_file(tmp_path):
    assert S.read_study(_write(tmp_path, 'out = "../runs/x"\n' + TINY)).out == str(tmp_path.parent / "runs" / "x")


@pytest.mark.parametrize("name, first, count", [("paper", [2000, 3000, 4000], [26, 19, 17])])
def test_the_paper_study_file(name, first, count):
    st = S.read_study(os.path.join(ROOT, "jobs", "studies", f"{name}.toml"))
    assert [e.n for e in st.ensembles] == [16, 32, 64]
    assert [e.seeds[0] for e in st.ensembles] == first and [len(e.seeds) for e in st.ensembles] == count
    assert st.out == os.path.join(ROOT, "runs", "paper")  # the paper study's folders
    assert all(e.config().given == E.make_config(e.n).given for e in st.ensembles)


def test_the_scaling_study_adopts_the_folders_of_granfail_ensemble_with_the_defaults():
    """The background study runs `granfail ensemble --n N --seeds A-B` (no
    --set) into runs/n<N>: each N's configuration must be that one exactly,
    or the study would refuse those folders as another configuration."""
    st = S.read_study(os.path.join(ROOT, "jobs", "studies", "scaling.toml"))
    expect = {128: (5000, 20, 1), 256: (6000, 20, 1), 512: (7000, 20, 1), 1024: (8000, 20, 1),
              4096: (9000, 8, 1), 16384: (10000, 2, 1)}
    assert {e.n: (e.seeds[0], len(e.seeds), e.ranks_per_run) for e in st.ensembles} == expect
    for e in st.ensembles:
        assert e.seeds == tuple(range(e.seeds[0], e.seeds[0] + len(e.seeds)))
        assert e.config().given == E.make_config(e.n, None, []).given, e.n
        assert e.sets == () and st.solver == ()


def test_the_cluster_study_file():
    st = S.read_study(os.path.join(ROOT, "jobs", "studies", "cluster_n65536.toml"))
    (e,) = st.ensembles
    assert e.n == 65536 and len(e.seeds) == 100 and e.ranks_per_run >= 1


class _FakeOptions:
    """The part of petsc4py's options database that solver_options uses."""
    db = {}

    def hasName(self, k):
        return k in self.db

    def getString(self, k):
        return self.db[k]

    def setValue(self, k, v):
        self.db[k] = v

    def delValue(self, k):
        self.db.pop(k, None)


def test_solver_options_go_through_petsc_options_before_petsc_starts(monkeypatch):
    monkeypatch.delitem(sys.modules, "petsc4py.PETSc", raising=False)
    monkeypatch.setenv("PETSC_OPTIONS", "-log_view")
    with S.solver_options([("granfail_trigger_svd_method", "lu_pinv"), ("granfail_x_monitor", "")]):
        assert os.environ["PETSC_OPTIONS"] == "-log_view -granfail_trigger_svd_method lu_pinv -granfail_x_monitor"
    assert os.environ["PETSC_OPTIONS"] == "-log_view"
    monkeypatch.delenv("PETSC_OPTIONS")
    with S.solver_options([("granfail_a", "1")]):
        assert os.environ["PETSC_OPTIONS"] == "-granfail_a 1"
    assert "PETSC_OPTIONS" not in os.environ


def test_solver_options_go_into_a_running_petsc_and_are_undone(monkeypatch):
    fake = type("FakePETSc", (), {"Options": _FakeOptions})
    monkeypatch.setitem(sys.modules, "petsc4py.PETSc", fake)
    monkeypatch.setattr(_FakeOptions, "db", {"granfail_a": "old"})
    with S.solver_options([("granfail_a", "1"), ("granfail_b", "2")]):
        assert _FakeOptions.db == {"granfail_a": "1", "granfail_b": "2"}
    assert _FakeOptions.db == {"granfail_a": "old"}


# ---------------------------------------------------------------------------- running

def test_a_tiny_study_runs_each_n_as_an_ensemble_and_writes_study_json(serial):
    out = serial
    assert sorted(os.listdir(out)) == ["n16", "study.json"]
    d = json.loads((out / "study.json").read_text())
    assert d["format"] == "granfail-study" and d["exit_status"] == 0 and d["interrupted_by"] is None
    assert d["out"] == str(out) and d["processes"] == 1 and d["solver"] == {} and d["study_text"] == TINY
    (row,) = d["ensembles"]
    assert {k: row[k] for k in ("n", "folder", "seeds", "n_seeds", "ranks_per_run", "done", "failed", "missing",
                                "status", "ran", "processes")} == {
        "n": 16, "folder": "n16", "seeds": "0-1", "n_seeds": 2, "ranks_per_run": 1, "done": 2, "failed": 0,
        "missing": 0, "status": "done", "ran": True, "processes": 1}
    assert isinstance(row["wall_time"], float) and row["wall_time"] > 0
    ens = json.loads((out / "n16" / "ensemble.json").read_text())
    assert ens["done"] == [0, 1] and ens["config"]["given"] == E.make_config(16, sets=FAST).given
    # the study's folder is an ensemble folder as granfail ensemble makes it, and granfail table reads it
    assert E.seed_state(E.seed_folder(str(out / "n16"), 1)) == "done"
    assert main(["table", str(out / "n16"), "--json", os.devnull]) == 0


def test_a_rerun_skips_and_extends(serial, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(serial, out)
    stamps = {s: os.stat(E.seed_folder(str(out / "n16"), s) + "/run.h5").st_mtime_ns for s in (0, 1)}
    path = _write(tmp_path, TINY + '[[ensemble]]\nn = 32\nseeds = "0"\n')
    rc = main(["study", path, "--out", str(out), "--only-n", "16", "--json", "-", "--quiet"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 1  # N = 32 is part of the study and has not run
    assert [(r["n"], r["status"], r["ran"], r["done"], r["missing"]) for r in d["ensembles"]] == [
        (16, "done", True, 2, 0), (32, "not run", False, 0, 1)]
    ens = json.loads((out / "n16" / "ensemble.json").read_text())
    assert [r["status"] for r in ens["ran"]] == ["skipped", "skipped"]
    assert stamps == {s: os.stat(E.seed_folder(str(out / "n16"), s) + "/run.h5").st_mtime_ns for s in (0, 1)}
    assert not (out / "n32").exists()


def test_a_seed_that_raises_is_counted_failed_and_the_exit_status_is_1(serial, tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    shutil.copytree(serial, out)
    shutil.rmtree(E.seed_folder(str(out / "n16"), 1))

    def broken(cfg, seed, folder, interrupt):
        raise RuntimeError(f"forced failure of seed {seed}")

    monkeypatch.setattr(E, "_dem", broken)
    path = _write(tmp_path, TINY)
    assert main(["study", path, "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "N = 16: 1 done, 1 failed, 0 missing of 2" in err and "seed 1 failed: RuntimeError: forced failure" in err
    (row,) = json.loads((out / "study.json").read_text())["ensembles"]
    assert (row["done"], row["failed"], row["status"]) == (1, 1, "incomplete")
    assert row["failed_seeds"] == [{"seed": 1, "error": "RuntimeError: forced failure of seed 1"}]


def test_an_ensemble_folder_of_granfail_ensemble_is_adopted(tmp_path, serial):
    out = tmp_path / "out"
    rc = main(["ensemble", "--n", "16", "--seeds", "0", "--out", str(out / "n16"), "--quiet",
               *[w for s in FAST for w in ("--set", s)]])
    assert rc == 0
    path = _write(tmp_path, TINY)
    assert main(["study", path, "--out", str(out), "--quiet"]) == 0
    ens = json.loads((out / "n16" / "ensemble.json").read_text())
    assert {r["seed"]: r["status"] for r in ens["ran"]} == {0: "skipped", 1: "done"}
    assert _summaries(out / "n16") == _summaries(serial / "n16")


def test_dry_run_prints_the_plan_and_runs_nothing(tmp_path, capsys, serial):
    path = _write(tmp_path, TINY + '[[ensemble]]\nn = 32\nseeds = "3-4"\nranks_per_run = 2\n')
    assert main(["study", path, "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "N = 16: seeds 0-1 (2)" in text and "needs a multiple of 2 processes" in text
    assert f"granfail ensemble --n 16 --seeds 0-1 --out {tmp_path / 's' / 'n16'} --set" in text
    assert sorted(os.listdir(tmp_path)) == ["s.toml"]
    assert main(["study", path, "--dry-run", "--out", str(serial), "--json", "-"]) == 0
    p = json.loads(capsys.readouterr().out)
    assert [(r["n"], r["folder_state"], r["done"], r["missing"], r["runnable"]) for r in p["ensembles"]] == [
        (16, "existing", 2, 0, True), (32, "new", 0, 2, False)]
    assert sorted(os.listdir(serial)) == ["n16", "study.json"]


def test_a_signal_stops_the_study_before_the_next_n(tmp_path):
    path = _write(tmp_path, TINY + '[[ensemble]]\nn = 32\nseeds = "0"\n')

    class Stopped:
        signal = 15

        def __call__(self):
            return True

    rep = S.run_study(S.read_study(path), interrupt=Stopped())
    assert rep.interrupted_by == 15 and rep.exit_status == 143
    assert [e.status for e in rep.ensembles] == ["not run", "not run"]
    assert json.loads((tmp_path / "s" / "study.json").read_text())["exit_status"] == 143
    assert sorted(os.listdir(tmp_path / "s")) == ["study.json"]


# ---------------------------------------------------------------------------- the workstation script

def _script_env():
    env = dict(os.environ, OMPI_MCA_rmaps_base_oversubscribe="1")
    for var in [v for v in env if v.startswith(("OMPI_COMM_WORLD", "PMIX_", "PMI_"))]:
        del env[var]  # a launcher's variables (if pytest runs under one) must not reach the script's mpirun
    return env


needs_mpirun = pytest.mark.skipif(shutil.which("mpirun") is None, reason="needs mpirun")


@needs_mpirun
def test_jobs_study_sh_under_mpirun_2_equals_the_serial_study(tmp_path, serial):
    """jobs/study.sh runs its own mpirun -n 2 (so this test runs in the serial
    session, not under make test-mpi's mpirun); both ranks share the seeds."""
    path = _write(tmp_path, TINY, "tiny.toml")
    p = subprocess.run(["timeout", "240", os.path.join(ROOT, "jobs", "study.sh"), path, "2", "--quiet"],
                       cwd=str(tmp_path), env=_script_env(), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    out = tmp_path / "tiny"
    d = json.loads((out / "study.json").read_text())
    assert d["processes"] == 2 and d["ensembles"][0]["processes"] == 2
    assert _rows(out / "study.json") == _rows(serial / "study.json")
    assert _summaries(out / "n16") == _summaries(serial / "n16")
    assert (out / "tables.txt").read_text().startswith(f"granfail table: {out / 'n16'}\n")


def test_jobs_study_sh_refuses_a_bad_study_file_before_starting_mpirun(tmp_path):
    path = _write(tmp_path, TINY.replace('seeds = "0-1"', 'seeds = "1-0"'))
    p = subprocess.run([os.path.join(ROOT, "jobs", "study.sh"), path, "2"], cwd=str(tmp_path), env=_script_env(),
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.strip().splitlines()[-1].endswith("the range 1-0 is empty (1 > 0)")
    assert "mpirun" not in p.stderr and sorted(os.listdir(tmp_path)) == ["s.toml"]


@needs_mpirun
def test_sigterm_to_jobs_study_sh_checkpoints_every_rank_and_stops_the_study(tmp_path):
    """SIGTERM (a batch time limit) to the script reaches both ranks, which
    checkpoint; the study starts no further N, records the signal and exits
    143; no tables are written for an interrupted study."""
    from test_runs import _complete_segments, _wait_for
    text = TINY.replace("t_max = 60", "t_max = 2000") + '[[ensemble]]\nn = 32\nseeds = "0"\n'
    path = _write(tmp_path, text, "long.toml")
    out = tmp_path / "long"
    p = subprocess.Popen([os.path.join(ROOT, "jobs", "study.sh"), path, "2", "--quiet"], cwd=str(tmp_path),
                         env=_script_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: all(_complete_segments(os.path.join(E.seed_folder(str(out / "n16"), s),
                                                              "run.h5.segments")) for s in (0, 1))
                  or p.poll() is not None, timeout=180)
    finally:
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=180)
    assert p.returncode == 143, err[-3000:]
    d = json.loads((out / "study.json").read_text())
    assert d["interrupted_by"] == 15 and d["processes"] == 2 and d["exit_status"] == 143
    assert [(r["n"], r["status"], r["done"]) for r in d["ensembles"]] == [(16, "interrupted", 0), (32, "not run", 0)]
    assert all(E.seed_state(E.seed_folder(str(out / "n16"), s)) == "partial" for s in (0, 1))
    assert not (out / "n32").exists() and not (out / "tables.txt").exists()
