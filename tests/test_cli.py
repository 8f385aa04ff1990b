"""One CLI grammar and strict input: every bad value is refused before any
work starts, with a one-line message naming it and exit status 2."""
import json
import tomllib

import pytest

import granfail as gf
from granfail.io import config as C
from granfail.cli.main import main
from granfail.params import ContactLaw, ParameterError

QUICK = ["--quiet", "--no-plot", "--set", "preparation.compress_time=3", "--set", "preparation.settle_time=1",
         "--t-max", "2"]


def _err(capsys, *argv, code=2):
    assert main(list(argv)) == code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


# ---------------------------------------------------------------------------- the configuration wins unless contradicted

def test_config_n_and_seed_are_used(tmp_path):
    cfg = _write(tmp_path, "c.toml", "[scene]\nn = 32\nseed = 7\n")
    assert main(["run", "--config", cfg, "--out", str(tmp_path / "r"), *QUICK]) == 0
    s = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert (s["n"], s["seed"]) == (32, 7)


def test_set_scene_n_is_used(tmp_path):
    assert main(["run", "--set", "scene.n=32", "--out", str(tmp_path / "r"), *QUICK]) == 0
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["n"] == 32


def test_a_flag_that_contradicts_the_config_is_refused(tmp_path, capsys):
    cfg = _write(tmp_path, "c.toml", "[scene]\nn = 32\n")
    err = _err(capsys, "run", "--config", cfg, "--n", "16", "--out", str(tmp_path / "r"), *QUICK)
    assert "--n 16 contradicts scene.n = 32" in err
    err = _err(capsys, "run", "--set", "scene.seed=4", "--seed", "5", "--out", str(tmp_path / "r"), *QUICK)
    assert "--seed 5 contradicts --set scene.seed=4" in err
    assert not (tmp_path / "r").exists()


def test_config_sections_by_their_own_names(tmp_path):
    cfg = C.Config()
    C.apply_override(cfg, "loading.failure.ke_factor=50")
    C.apply_override(cfg, "loading.rate=none")
    C.apply_override(cfg, "scene.mu=0.5")
    params, _, load = C.build(cfg)
    assert load.failure.ke_factor == 50.0 and load.rate is None and params.contact.mu == 0.5
    with pytest.raises(C.ConfigError, match="write loading.failure.ke_factor"):
        C.apply_override(cfg, "failure.ke_factor=50")


# ---------------------------------------------------------------------------- types are checked

@pytest.mark.parametrize("toml, msg", [
    ("[scene]\nmu = true\n", "scene.mu: expected a number, got the boolean true"),
    ('[scene]\nmu = "0.3"\n', "scene.mu: expected a number, got the string '0.3'"),
    ("[scene]\nn = 16.0\n", "scene.n: expected an integer, got 16.0"),
    ("[loading]\nstop_at_failure = 1\n", "loading.stop_at_failure: expected true or false, got 1"),
    ("[loading]\nfailure = 5\n", "loading.failure must be a table ([loading.failure]), got 5"),
    ("[loading.failure]\nke_factor = 0.5\n", "ke_factor=0.5: must be > 1"),
    ("[scene]\nfrobnicate = 1\n", "unknown key 'frobnicate' in [scene]"),
    ("[plotting]\nx = 1\n", "unknown section [plotting]"),
    ("[scene\nn = 3\n", "not valid TOML"),
    ("[scene]\nseed = 99999999999999999999\n", "seed=99999999999999999999: the seed must be an integer in [0, "),
])
def test_bad_config_files(tmp_path, capsys, toml, msg):
    cfg = _write(tmp_path, "c.toml", toml)
    assert msg in _err(capsys, "run", "--config", cfg, "--out", str(tmp_path / "r"), *QUICK)
    assert not (tmp_path / "r").exists()


def test_bad_json_config(tmp_path, capsys):
    cfg = _write(tmp_path, "c.json", '{"scene": {"n": 16,}}')
    assert "not valid JSON" in _err(capsys, "run", "--config", cfg, "--out", str(tmp_path / "r"), *QUICK)


@pytest.mark.parametrize("item, msg", [
    ("scene.mu=abc", "--set scene.mu=abc: expected a number"),
    ("scene.n=3.5", "--set scene.n=3.5: expected an integer"),
    ("loading.stop_at_failure=yes", "expected true or false"),
    ("loading.nonsense=3", "unknown key 'nonsense' in [loading]"),
    ("mu=0.3", "unknown section"),
    ("scene.mu", "expected section.key=value"),
])
def test_bad_set_items(tmp_path, capsys, item, msg):
    assert msg in _err(capsys, "run", "--set", item, "--out", str(tmp_path / "r"), *QUICK)


def test_the_api_refuses_bools_as_numbers():
    with pytest.raises(ParameterError, match="mu=True"):
        ContactLaw(mu=True)
    with pytest.raises(ParameterError, match="t_max=True"):
        gf.LoadingProtocol(t_max=True)
    with pytest.raises(ParameterError, match="stop_at_failure"):
        gf.LoadingProtocol(stop_at_failure=1)


def test_too_many_grains_and_too_large_a_seed(tmp_path, capsys):
    err = _err(capsys, "run", "--n", "1000000000", "--out", str(tmp_path / "r"), *QUICK)
    assert "n=1000000000: needs about" in err and "GiB" in err
    assert "seed" in _err(capsys, "run", "--seed", str(2 ** 64), "--out", str(tmp_path / "r"), *QUICK)
    assert not (tmp_path / "r").exists()


# ---------------------------------------------------------------------------- options

@pytest.mark.parametrize("argv, msg", [
    (["run", "-seed", "3"], "unknown option -seed (did you mean --seed?)"),
    (["run", "-out", "X"], "unknown option -out (did you mean --out?)"),
    (["run", "-granfail_svd_eps_monitor"], "PETSc options are accepted only by granfail analyze"),
    (["resume", "x", "-granfail_foo", "1"], "PETSc options are accepted only by"),
    (["analyze", "x", "--at", "1", "-log_view"], "PETSc options must start with -granfail_"),
])
def test_single_dash_words(capsys, argv, msg):
    assert msg in _err(capsys, *argv)


@pytest.mark.parametrize("argv", [
    ["run", "--sed", "3"],                       # a typo is not a PETSc option
    ["run", "--se", "3"],                        # no abbreviations
    ["bench", "svd"],                            # the benchmarks are scripts in scaling/ (tests/test_bench.py)
    ["plot"],
])
def test_argparse_errors_exit_2(capsys, argv):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_json_target_is_checked_before_work(tmp_path, capsys):
    err = _err(capsys, "run", "--json", str(tmp_path / "no" / "s.json"), "--out", str(tmp_path / "r"), *QUICK)
    assert "--json" in err and "does not exist" in err


def test_run_json_to_stdout_and_to_a_file(tmp_path, capsys):
    assert main(["run", "--out", str(tmp_path / "r"), *QUICK, "--json", "-"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s == json.loads((tmp_path / "r" / "summary.json").read_text())
    assert main(["run", "--out", str(tmp_path / "r"), *QUICK, "--overwrite", "--json", str(tmp_path / "s.json")]) == 0
    assert capsys.readouterr().out == ""
    assert json.loads((tmp_path / "s.json").read_text())["n"] == 16


# ---------------------------------------------------------------------------- config --defaults

def test_config_defaults_is_an_editable_toml_of_every_key(capsys):
    assert main(["config", "--defaults"]) == 0
    text = capsys.readouterr().out
    data = tomllib.loads(text)
    cfg = C.config_from_mapping(data, "defaults")
    params, prep, load = C.build(cfg)
    assert params == gf.SceneParams() and prep == gf.PreparationProtocol() and load == gf.LoadingProtocol()
    for section, keys in C.HELP.items():
        for key in keys:
            assert f"{key} = " in text, f"{section}.{key} is missing"


def test_config_defaults_as_json(capsys):
    assert main(["config", "--defaults", "--json", "-"]) == 0
    table = json.loads(capsys.readouterr().out)
    assert table["loading.failure"]["ke_factor"] == {"default": 100.0, "type": "float",
                                                    "help": C.HELP["loading.failure"]["ke_factor"]}
    assert table["scene"]["dt"]["default"] is None and table["scene"]["mu"]["default"] == 0.25


# ---------------------------------------------------------------------------- reading runs

@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("short")
    assert main(["run", "--out", str(out), "--quiet", "--no-plot", "--set", "preparation.compress_time=6",
                 "--set", "preparation.settle_time=4", "--set", "loading.snapshot_interval=10",
                 "--t-max", "30"]) == 0
    return out


def test_analyze_takes_the_run_folder_and_names_the_snapshot(short_run, capsys):
    assert main(["analyze", str(short_run), "--at", "25", "--dense"]) == 0
    out = capsys.readouterr().out
    assert "snapshot 000002 (periodic) at loading time 20" in out and "asked 25" in out


def test_analyze_refuses_times_outside_the_run(short_run, capsys):
    err = _err(capsys, "analyze", str(short_run), "--at", "1e9", "--dense")
    assert "outside the run, whose snapshots span loading times 0 to 29.9" in err  # the last step before 30


def test_plot_the_series_and_the_packing(short_run, tmp_path, capsys):
    assert main(["plot", str(short_run)]) == 0
    assert (short_run / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    png = tmp_path / "p.png"
    assert main(["plot", str(short_run), "--at", "15", "--out", str(png)]) == 0
    assert "snapshot 000001 (periodic) at loading time 10" in capsys.readouterr().err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "outside the run" in _err(capsys, "plot", str(short_run), "--at", "31")
    assert "no run there" in _err(capsys, "plot", str(tmp_path / "nothing"))


def test_the_config_reference_lists_the_current_defaults(capsys):
    """The generated configuration reference holds the output of granfail config --defaults."""
    import pathlib
    page = pathlib.Path(__file__).resolve().parents[1] / "docs" / "reference" / "configuration.md"
    assert main(["config", "--defaults"]) == 0
    assert "```toml\n" + capsys.readouterr().out.rstrip() + "\n```" in page.read_text()


def test_the_trigger_line_names_the_first_changes_of_a_large_compound_trigger():
    """At N = 16384 a compound trigger holds hundreds of changes: the line names four and counts them."""
    from granfail.cli.main import _trigger_line
    from granfail.trigger.analysis import StatusChange, TriggerReport
    rep = TriggerReport(status="ok", kind="compound", t_trigger=1.0, R_trigger=0.5, mechanism="unclassified")
    rep.changes = [StatusChange(i=k, j=k + 1, old="sticking", new="sliding+", t=1.0, step=5, kind="sliding")
                   for k in range(700)]
    line = _trigger_line(rep)
    assert "[0-1 sticking->sliding+, 1-2 sticking->sliding+, 2-3 sticking->sliding+, 3-4 sticking->sliding+, " \
           "... 700 in all]" in line and "4-5" not in line
    rep.changes = rep.changes[:2]
    assert "[0-1 sticking->sliding+, 1-2 sticking->sliding+]" in _trigger_line(rep)
