"""Bad input: a clear error naming the parameter, and nothing written."""
import json
import os

import pytest

from granfail import ParameterError, SceneParams
from granfail.cli.main import main
from granfail.params import ContactLaw, scene_params_from_mapping
from granfail.dem.protocols import LoadingProtocol


@pytest.mark.parametrize("kw, name", [
    (dict(n=1), "n"), (dict(n=0), "n"), (dict(r_min=0.0), "r_min"), (dict(r_min=-0.1), "r_min"),
    (dict(r_min=0.1, r_max=0.05), "r_max"), (dict(dt=1.0), "dt"), (dict(dt=-1e-4), "dt"),
    (dict(seed=-3), "seed"),
])
def test_scene_parameters_are_checked(kw, name):
    with pytest.raises(ParameterError, match=rf"^{name}="):
        SceneParams(**kw)


@pytest.mark.parametrize("kw, name", [
    (dict(kn=0.0), "kn"), (dict(kt=-1.0), "kt"), (dict(mu=-0.1), "mu"),
    (dict(gamma_n=-1.0), "gamma_n"), (dict(gamma_t=float("nan")), "gamma_t"),
])
def test_contact_law_is_checked(kw, name):
    with pytest.raises(ParameterError, match=rf"^{name}="):
        ContactLaw(**kw)


def test_time_step_above_stability_limit_is_refused():
    p = SceneParams()
    from granfail.params import stable_time_step
    lim = stable_time_step(p)
    SceneParams(dt=0.99 * lim)
    with pytest.raises(ParameterError, match="stability limit"):
        SceneParams(dt=1.01 * lim)


def test_unknown_configuration_keys_are_named():
    with pytest.raises(ParameterError, match="frobnicate"):
        scene_params_from_mapping({"n": 16, "frobnicate": 1})
    with pytest.raises(ParameterError, match="contact.kz"):
        scene_params_from_mapping({"contact": {"kz": 1}})


def test_loading_protocol_is_checked():
    with pytest.raises(ParameterError, match="t_max"):
        LoadingProtocol(t_max=0)


def test_cli_bad_n_writes_nothing(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", "--n", "1", "--out", str(out), "--quiet"]) == 2
    assert "n=1" in capsys.readouterr().err
    assert not out.exists() or not os.listdir(out)


def test_cli_unknown_set_key(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", "--out", str(out), "--set", "loading.nonsense=3", "--quiet"]) == 2
    assert "nonsense" in capsys.readouterr().err
    assert not out.exists() or not os.listdir(out)


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write anywhere; checked through a file in the way")
def test_cli_unwritable_folder(tmp_path, capsys):
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o500)
    assert main(["run", "--out", str(out), "--quiet"]) == 2
    assert "not writable" in capsys.readouterr().err


def test_cli_output_path_blocked_by_a_file(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["run", "--out", str(blocker / "sub"), "--quiet"]) == 2
    assert "cannot create" in capsys.readouterr().err
    assert blocker.read_text() == "x"


def test_cli_run_writes_summary(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["run", "--n", "16", "--seed", "3", "--out", str(out), "--quiet", "--t-max", "20",
               "--set", "preparation.settle_time=5"])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    for key in ("n", "seed", "ke_after_compression", "ke_after_settling", "failure_detected", "failure_time",
                "R_failure", "steps", "wall_time"):
        assert key in s
    assert s["n"] == 16 and s["seed"] == 3 and s["failure_detected"] is False
    assert (out / "run.h5").exists() and not (out / "run.h5.part").exists()
    # a second run into the same folder is refused, the first is kept
    assert main(["run", "--n", "16", "--out", str(out), "--quiet"]) == 2
    assert json.loads((out / "summary.json").read_text()) == s


def test_atomic_writer_leaves_a_special_file_in_place(tmp_path):
    """--json /dev/null (or a FIFO) is written to, not replaced: a rename onto
    it would turn the device into a regular file (as root, /dev/null itself)."""
    import stat
    import threading
    from granfail.io.jsonio import write_bytes_atomic
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(open(fifo, "rb").read()))
    reader.start()
    write_bytes_atomic(str(fifo), b'{"a": 1}')
    reader.join(timeout=30)
    assert got == [b'{"a": 1}']
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    assert os.listdir(tmp_path) == ["pipe"]  # no temporary file left beside it
