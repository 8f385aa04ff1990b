"""No fault becomes a result.

* A trigger analysis that fails (damaged input, a solver error, a signal)
  writes nothing: trigger.json and summary.json stay byte for byte as they
  were, the command exits 1 with one line, an ensemble records the seed as
  failed (error.json with the kind and the message) and goes on.
* Every attribute a result depends on carries a checksum: one flipped bit
  in the scene, the failure record, a checkpoint, meta.json or a saved
  state is refused with a RunFileError naming the file and the attribute.
* Every HDF5 file is verified against its whole-file SHA-256 before the
  HDF5 library parses it: damaged HDF5 metadata (which crashes or hangs
  the library) gives a one-line error and exit status 2, and one damaged
  seed does not stop an ensemble.
* A file that is not a run, and a summary.json that is not one, are
  refused before any work.
* SIGTERM and Ctrl-C during the analysis inside ``granfail run`` stop it
  (143, 130), keep the run, and ``granfail trigger`` redoes the analysis
  with the uninterrupted result.
"""
import json
import os
import shutil
import signal
import subprocess
import sys

import h5py
import numpy as np
import pytest

import granfail as gf
from granfail.study import ensemble as E
from granfail.cli.main import main
from granfail.dem.protocols import LoadInterrupted
from granfail.io.recording import load_state, save_state
from granfail.io.runfile import RunFile
from test_runs import CLI_FAST, LOAD, PARAMS, PREP, VOLATILE, _cli, _reseal, _wait_for

ENSEMBLE_FAST = ["preparation.compress_time=6", "preparation.settle_time=4", "loading.snapshot_interval=10",
                 "loading.t_max=60"]
RESULTS = ("trigger.json", "summary.json")


@pytest.fixture(scope="module")
def analysed(tmp_path_factory):
    """A finished N = 16 run that fails, with its trigger analysis."""
    out = tmp_path_factory.mktemp("analysed")
    o = gf.run_to_folder(PARAMS, PREP, LOAD, str(out))
    assert o.summary["failure_detected"] and "trigger_mechanism" in o.summary
    return out


@pytest.fixture(scope="module")
def unfinished(tmp_path_factory):
    """A run stopped before its failure (a checkpoint just after loading time 30): the segments
    that resume reads."""
    out = tmp_path_factory.mktemp("unfinished")
    seen = {}
    with pytest.raises(LoadInterrupted):
        gf.run_to_folder(PARAMS, PREP, LOAD, str(out), progress=lambda p: seen.update(t=p.time),
                         interrupt=lambda: seen.get("t", 0.0) > 30)
    return out


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def _results(folder) -> dict:
    """The bytes of the analysis' files (and the folder's listing: no temporary file left)."""
    return {"files": sorted(os.listdir(folder)),
            **{n: (folder / n).read_bytes() for n in RESULTS if (folder / n).exists()}}


def _untriggered_summary(folder) -> dict:
    """The run's summary without the trigger keys, written back: the analysis is still to do."""
    from granfail.trigger.analysis import SUMMARY_KEYS
    s = json.loads((folder / "summary.json").read_text())
    s = {k: v for k, v in s.items() if k not in SUMMARY_KEYS}
    (folder / "summary.json").write_text(json.dumps(s))
    if (folder / "trigger.json").exists():
        os.unlink(folder / "trigger.json")
    return s


def _flip_data(path, dataset):
    """One byte flipped in a dataset's stored values, the file sealed again (a fault before the
    file was sealed), so that the block's own checksum is what finds it."""
    with h5py.File(path, "r") as f:
        off = f[dataset].id.get_offset()
    with open(path, "r+b") as fh:
        fh.seek(off + 3)
        b = fh.read(1)
        fh.seek(off + 3)
        fh.write(bytes([b[0] ^ 0x10]))
    _reseal(path)


def _one_line(err: str) -> str:
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _break_solver(monkeypatch):
    """Every probe's solve fails as a SLEPc solve that does not converge."""
    import granfail.trigger.analysis as A
    from granfail.spectrum import SpectrumError

    def broken(*a, **k):
        raise SpectrumError("forced: the solve did not converge", "not_converged")
    monkeypatch.setattr(A, "probe_state", broken)


# ---------------------------------------------------------------------------- a failed analysis replaces nothing

@pytest.mark.parametrize("fault, kind", [("series", "input"), ("events", "input"), ("solver", "solver")])
def test_a_failed_analysis_leaves_the_previous_results_byte_identical(tmp_path, analysed, monkeypatch, fault, kind):
    from granfail.api import trigger_run
    run = _copy(analysed, tmp_path / "r")
    if fault == "solver":
        _break_solver(monkeypatch)
    else:
        _flip_data(run / "run.h5", f"{fault}/{'ekin' if fault == 'series' else 'time'}")
    before = _results(run)
    with pytest.raises(Exception) as e:
        trigger_run(str(run))
    assert getattr(e.value, "kind", None) == kind, repr(e.value)
    assert str(run / "run.h5") in str(e.value) and "\n" not in str(e.value)
    assert _results(run) == before


def test_an_interrupted_analysis_leaves_the_previous_results_byte_identical(tmp_path, analysed):
    from granfail.api import trigger_run
    from granfail.trigger.analysis import TriggerInterrupted
    run = _copy(analysed, tmp_path / "r")
    before = _results(run)
    with pytest.raises(TriggerInterrupted):
        trigger_run(str(run), interrupt=lambda: True)
    assert _results(run) == before


def test_cli_trigger_on_a_corrupted_block_exits_1_and_keeps_the_results(tmp_path, analysed, capsys):
    run = _copy(analysed, tmp_path / "r")
    _flip_data(run / "run.h5", "series/ekin")
    before = _results(run)
    assert main(["trigger", str(run), "--quiet", "--no-plot"]) == 1
    line = _one_line(capsys.readouterr().err)
    assert "series" in line and "checksum mismatch" in line and "trigger analysis failed" in line
    assert _results(run) == before


def test_a_failed_analysis_in_granfail_run_keeps_the_run_and_exits_1(tmp_path, monkeypatch, capsys):
    _break_solver(monkeypatch)
    out = tmp_path / "r"
    assert main(["run", "--out", str(out), *CLI_FAST]) == 1
    line = _one_line(capsys.readouterr().err)
    assert "trigger analysis failed" in line and "granfail trigger" in line
    s = json.loads((out / "summary.json").read_text())
    assert s["failure_detected"] and "trigger_mechanism" not in s and not (out / "trigger.json").exists()
    with RunFile(str(out)) as rf:
        assert rf.finished


@pytest.mark.parametrize("fault, kind", [("events", "input"), ("solver", "solver")])
def test_an_ensemble_records_a_failed_analysis_goes_on_and_retries_it(tmp_path, analysed, monkeypatch, fault, kind):
    out = tmp_path / "e"
    folder = out / "seed-000005"
    folder.mkdir(parents=True)
    shutil.copy(analysed / "run.h5", folder / "run.h5")
    shutil.copy(analysed / "summary.json", folder / "summary.json")
    _untriggered_summary(folder)
    summary = (folder / "summary.json").read_bytes()
    if fault == "solver":
        _break_solver(monkeypatch)
    else:
        _flip_data(folder / "run.h5", "events/time")
    cfg = E.make_config(16, sets=ENSEMBLE_FAST)
    rep = E.run_ensemble(cfg, [5, 6], str(out))
    assert rep.done == [6] and [f["seed"] for f in rep.failed] == [5] and rep.exit_status == 1
    assert E.seed_state(str(folder)) == "failed"
    err = json.loads((folder / "error.json").read_text())
    assert err["kind"] == kind and err["seed"] == 5 and "\n" not in err["message"]
    assert err["message"] in rep.failed[0]["error"]
    assert (folder / "summary.json").read_bytes() == summary and not (folder / "trigger.json").exists()
    # the rerun tries it again: with the fault gone the analysis is done
    monkeypatch.undo()
    shutil.copy(analysed / "run.h5", folder / "run.h5")
    rep = E.run_ensemble(cfg, [5, 6], str(out))
    assert rep.done == [5, 6] and rep.exit_status == 0 and not (folder / "error.json").exists()
    assert (folder / "trigger.json").exists()
    assert "trigger_mechanism" in json.loads((folder / "summary.json").read_text())


# ---------------------------------------------------------------------------- not a run, not a summary

@pytest.mark.parametrize("layout", ["plain", "format only", "series only"])
def test_a_file_that_is_not_a_run_is_refused_before_any_work(tmp_path, analysed, monkeypatch, capsys, layout):
    import granfail.api as api
    from granfail.api import trigger_run
    run = _copy(analysed, tmp_path / "r")
    other = run / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = np.arange(3.0)
        if layout != "plain":
            f.attrs["format"] = "granfail-run"
        if layout == "series only":
            f.create_group("series")
    before = _results(run)

    def no_work(*a, **k):
        raise AssertionError("the analysis started")
    monkeypatch.setattr(api, "analyze_run", no_work)
    with pytest.raises(gf.RunFileError, match="other.h5"):
        RunFile(str(other))
    with pytest.raises(gf.RunFileError, match="other.h5"):
        trigger_run(str(other))
    assert _results(run) == before
    assert main(["trigger", str(other), "--quiet", "--no-plot"]) == 2
    assert "other.h5" in _one_line(capsys.readouterr().err)
    assert _results(run) == before


@pytest.mark.parametrize("text", ["{not json", "[1, 2]"])
@pytest.mark.parametrize("command", ["trigger", "resume"])
def test_a_garbage_summary_is_refused_before_any_work(tmp_path, analysed, monkeypatch, capsys, text, command):
    import granfail.api as api
    run = _copy(analysed, tmp_path / "r")
    (run / "summary.json").write_text(text)
    before = _results(run)

    def no_work(*a, **k):
        raise AssertionError("the analysis started")
    monkeypatch.setattr(api, "analyze_run", no_work)
    assert main([command, str(run), "--quiet", "--no-plot"]) == 2
    assert "summary.json" in _one_line(capsys.readouterr().err)
    assert _results(run) == before


# ---------------------------------------------------------------------------- attribute checksums

def _perturbed(value):
    """``value`` with one bit flipped: the lowest bit of a string's last digit (of its last
    character if it has none), of a number's lowest byte, a boolean negated."""
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, str):
        digits = [k for k, c in enumerate(value) if c.isdigit()]
        k = digits[-1] if digits else len(value) - 1
        return value[:k] + chr(ord(value[k]) ^ 1) + value[k + 1:]
    a = np.array(value)
    if a.dtype == np.bool_:
        return np.logical_not(a)
    a = a.copy()
    a.reshape(-1)[:1].view(np.uint8)[0] ^= 1
    return a if a.shape else a[()]


def _perturb_attr(path, obj, name):
    with h5py.File(path, "r+") as f:
        f[obj].attrs[name] = _perturbed(f[obj].attrs[name])
    _reseal(path)


def _read_everything(path):
    with RunFile(str(path)) as rf:
        rf.series
        rf.events
        for k in range(len(rf.snapshot_names())):
            rf.snapshot(k)
        rf.params
        rf.failure_time
        if not rf.finished:
            rf.latest_checkpoint()


RUN_ATTRS = [("/", a) for a in ("format_version", "granfail_version", "created", "n", "seed", "scene", "preparation",
                                "loading", "t_start", "reference_box", "complete", "resumed")] + \
            [("failure", a) for a in ("detected", "time", "R", "stopped_because")] + \
            [("snapshots/000001", a) for a in ("time", "step", "label", "t_start")] + \
            [("series", "sha256"), ("events", "sha256")]


@pytest.mark.parametrize("obj, name", RUN_ATTRS, ids=[f"{o}:{a}" for o, a in RUN_ATTRS])
def test_a_flipped_attribute_of_a_run_file_is_refused(tmp_path, analysed, obj, name):
    path = tmp_path / "run.h5"
    shutil.copy(analysed / "run.h5", path)
    _perturb_attr(path, obj, name)
    with pytest.raises(gf.RunFileError) as e:
        _read_everything(path)
    msg = str(e.value)
    assert str(path) in msg and repr(name) in msg and "checksum mismatch" in msg and "\n" not in msg


SEGMENT_ATTRS = [("/", "final"), ("/", "index"), ("checkpoint", "t_start"), ("checkpoint", "stop_step"),
                 ("checkpoint", "stopped_because"), ("checkpoint", "reference_box"), ("checkpoint", "ring"),
                 ("checkpoint/detector_history", "base"), ("checkpoint/detector_history", "since_base")]


@pytest.mark.parametrize("obj, name", SEGMENT_ATTRS, ids=[f"{o}:{a}" for o, a in SEGMENT_ATTRS])
def test_a_flipped_attribute_of_a_checkpoint_is_refused(tmp_path, unfinished, capsys, obj, name):
    run = _copy(unfinished, tmp_path / "u")
    seg = run / "run.h5.segments"
    last = sorted(n for n in os.listdir(seg) if n.startswith("seg-"))[-1]
    _perturb_attr(seg / last, obj, name)
    with pytest.raises(gf.RunFileError) as e:
        _read_everything(run)
    msg = str(e.value)
    assert last in msg and repr(name) in msg and "checksum mismatch" in msg
    assert main(["resume", str(run), "--quiet", "--no-plot"]) == 2
    assert repr(name) in _one_line(capsys.readouterr().err)
    assert not (run / "run.h5").exists()


def test_a_flipped_history_of_the_failure_detector_is_refused(tmp_path, unfinished):
    run = _copy(unfinished, tmp_path / "u")
    seg = run / "run.h5.segments"
    last = sorted(n for n in os.listdir(seg) if n.startswith("seg-"))[-1]
    _flip_data(seg / last, "checkpoint/detector_history")
    with pytest.raises(gf.RunFileError, match="detector_history.*checksum mismatch"):
        _read_everything(run)


@pytest.mark.parametrize("key", ["scene", "loading", "preparation", "t_start", "reference_box"])
def test_a_flipped_key_of_meta_json_is_refused(tmp_path, unfinished, capsys, key):
    run = _copy(unfinished, tmp_path / "u")
    meta = run / "run.h5.segments" / "meta.json"
    d = json.loads(meta.read_text())
    d[key] = json.loads(_perturbed(json.dumps(d[key])))
    meta.write_text(json.dumps(d, indent=2))
    with pytest.raises(gf.RunFileError) as e:
        _read_everything(run)
    assert "meta.json" in str(e.value) and repr(key) in str(e.value) and "checksum mismatch" in str(e.value)
    before = sorted(os.listdir(run / "run.h5.segments"))
    assert main(["resume", str(run), "--quiet", "--no-plot"]) == 2
    assert repr(key) in _one_line(capsys.readouterr().err)
    assert sorted(os.listdir(run / "run.h5.segments")) == before


def test_a_flipped_attribute_of_a_saved_state_is_refused(tmp_path, analysed):
    with RunFile(str(analysed)) as rf:
        state = rf.snapshot(1)
    path = tmp_path / "s.h5"
    save_state(str(path), state, make_time=1.25, recipe="prepared")
    assert load_state(str(path), with_attrs=True)[1]["make_time"] == 1.25
    _perturb_attr(path, "/", "make_time")
    with pytest.raises(gf.RunFileError, match=r"s\.h5.*'make_time'.*checksum mismatch"):
        load_state(str(path), with_attrs=True)


def _flip_text(path, old: bytes, new: bytes):
    """Replace the one occurrence of ``old`` in the file by ``new`` (same length: a flipped bit)."""
    data = path.read_bytes()
    assert data.count(old) == 1 and len(old) == len(new)
    path.write_bytes(data.replace(old, new))


def test_friction_flipped_by_one_bit_is_refused_by_trigger_and_analyze(tmp_path, analysed, capsys):
    """mu 0.25 -> 0.35 ('2' -> '3', one bit) in the scene attribute, in a file sealed after the change."""
    run = _copy(analysed, tmp_path / "r")
    _flip_text(run / "run.h5", b'"mu": 0.25', b'"mu": 0.35')
    _reseal(run / "run.h5")
    before = _results(run)
    assert main(["trigger", str(run), "--quiet", "--no-plot"]) == 2
    assert "'scene'" in _one_line(capsys.readouterr().err)
    assert main(["analyze", str(run), "--at", "trigger", "--dense"]) == 2
    assert "'scene'" in _one_line(capsys.readouterr().err)
    assert _results(run) == before


def test_a_failure_time_flipped_by_one_byte_is_refused_by_plot_and_resume(tmp_path, analysed, capsys):
    run = _copy(analysed, tmp_path / "r")
    with RunFile(str(run)) as rf:
        tf = rf.failure_time
    raw = np.float64(tf).tobytes()
    data = bytearray((run / "run.h5").read_bytes())
    p = data.rfind(raw)  # the attribute; the series holds the same time as a sample
    data[p + 7] ^= 0xC0  # the sign and the top of the exponent
    (run / "run.h5").write_bytes(bytes(data))
    with h5py.File(run / "run.h5", "r") as f:
        assert f["failure"].attrs["time"] < 0  # what plot would draw, and resume write
    _reseal(run / "run.h5")
    os.unlink(run / "summary.json")  # resume writes a summary for a finished run that has none
    assert main(["plot", str(run), "--out", str(tmp_path / "p.png")]) == 2
    assert "'time'" in _one_line(capsys.readouterr().err) and not (tmp_path / "p.png").exists()
    assert main(["resume", str(run), "--quiet", "--no-plot", "--no-trigger"]) == 2
    assert "'time'" in _one_line(capsys.readouterr().err) and not (run / "summary.json").exists()


# ---------------------------------------------------------------------------- damaged HDF5 metadata

def _damage_metadata(path, text: str):
    """Flip the high byte of the length of the global-heap object that holds the string attribute
    ``text``: HDF5 then reads far past its buffer (a segmentation fault) or loops."""
    data = bytearray(path.read_bytes())
    p = data.rfind(text.encode())
    assert p > 0
    data[p - 3] ^= 0xFF
    path.write_bytes(bytes(data))


def _hdf5_crashes_on(path) -> bool:
    """Whether h5py alone, in a child process, fails on the file (crash, error or hang)."""
    code = f"import h5py\nf = h5py.File({str(path)!r}, 'r')\nprint(dict(f['failure'].attrs), dict(f.attrs))"
    try:
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=30)
    except subprocess.TimeoutExpired:
        return True
    return p.returncode != 0


@pytest.fixture(scope="module")
def damaged(analysed, tmp_path_factory):
    run = _copy(analysed, tmp_path_factory.mktemp("damaged") / "r")
    with RunFile(str(run)) as rf:
        stopped = rf.failure_attrs["stopped_because"]
    _damage_metadata(run / "run.h5", stopped)
    assert _hdf5_crashes_on(run / "run.h5"), "the damage must matter to HDF5 for this test to mean anything"
    return run


@pytest.mark.parametrize("args", [["plot"], ["trigger", "--quiet", "--no-plot"], ["resume", "--quiet", "--no-plot"],
                                  ["analyze", "--at", "trigger", "--dense"]], ids=lambda a: a[0])
def test_damaged_hdf5_metadata_is_refused_before_hdf5_reads_it(damaged, args):
    before = _results(damaged)
    rc, _, err = _cli(args[0], str(damaged), *args[1:])
    assert rc == 2, (rc, err[-2000:])
    line = _one_line(err)
    assert "run.h5" in line and "checksum mismatch" in line
    assert _results(damaged) == before


def test_a_damaged_segment_is_refused_by_resume(tmp_path, unfinished):
    run = _copy(unfinished, tmp_path / "u")
    seg = run / "run.h5.segments"
    last = sorted(n for n in os.listdir(seg) if n.startswith("seg-"))[-1]
    path = seg / last
    data = bytearray(path.read_bytes())
    data[len(data) - 200] ^= 0xFF
    path.write_bytes(bytes(data))
    rc, _, err = _cli("resume", str(run), "--quiet", "--no-plot")
    assert rc == 2, err[-2000:]
    line = _one_line(err)
    assert last in line and "checksum mismatch" in line


def test_a_damaged_saved_state_is_refused(tmp_path, analysed):
    with RunFile(str(analysed)) as rf:
        state = rf.snapshot(1)
    path = tmp_path / "s.h5"
    save_state(str(path), state, recipe="the prepared packing, loaded")
    _damage_metadata(path, "the prepared packing, loaded")
    code = f"import granfail.io.recording as R\nR.load_state({str(path)!r}, with_attrs=True)"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 1 and "RunFileError" in p.stderr and "checksum mismatch" in p.stderr, p.stderr[-2000:]


def test_a_damaged_seed_is_recorded_and_the_ensemble_goes_on(tmp_path, damaged):
    out = tmp_path / "e"
    folder = out / "seed-000001"
    folder.mkdir(parents=True)
    shutil.copy(damaged / "run.h5", folder / "run.h5")
    sets = [w for s in ENSEMBLE_FAST for w in ("--set", s)]
    rc, _, err = _cli("ensemble", "--n", "16", "--seeds", "0-2", "--out", str(out), "--quiet", *sets)
    assert rc == 1, (rc, err[-2000:])
    d = json.loads((out / "ensemble.json").read_text())
    assert d["done"] == [0, 2] and [f["seed"] for f in d["failed"]] == [1] and d["missing"] == []
    e = json.loads((folder / "error.json").read_text())
    assert e["kind"] == "input" and "run.h5" in e["message"] and "checksum mismatch" in e["message"]
    assert not (folder / "summary.json").exists()


# ---------------------------------------------------------------------------- signals during run's analysis

@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_during_the_analysis_of_granfail_run_stops_it(tmp_path, analysed, sig, code):
    """The DEM is done (summary.json written) and the analysis under way: the signal stops the
    analysis, the run is kept, and granfail trigger gives the uninterrupted result."""
    out = tmp_path / "s"
    p = _cli("run", "--out", str(out), *CLI_FAST, wait=False)
    _wait_for(lambda: (out / "summary.json").exists() or p.poll() is not None)
    if p.poll() is not None or (out / "trigger.json").exists():
        p.communicate()
        pytest.skip("the run and its analysis finished before the signal could be sent")
    p.send_signal(sig)
    _, err = p.communicate(timeout=120)
    assert p.returncode == code, err
    assert "trigger analysis" in err and f"granfail trigger {out}" in err
    assert not (out / "trigger.json").exists()
    s = json.loads((out / "summary.json").read_text())
    assert s["failure_detected"] and "trigger_mechanism" not in s
    assert main(["trigger", str(out), "--quiet", "--no-plot"]) == 0
    ref = json.loads((analysed / "summary.json").read_text())
    s = json.loads((out / "summary.json").read_text())
    assert {k: v for k, v in s.items() if k not in VOLATILE} == {k: v for k, v in ref.items() if k not in VOLATILE}


# ---------------------------------------------------------------------------- files from before the checksums

def _as_format_2(src, dst, version=2):
    """A copy of an HDF5 file as granfail wrote it before the attribute and whole-file checksums:
    no user block, no ``attr_sha256``, no checksum of the detector's history, ``format_version``
    ``version`` (for a run file)."""
    with h5py.File(src, "r") as a, h5py.File(dst, "w") as b:
        for k, v in a.attrs.items():
            if k != "attr_sha256":
                b.attrs[k] = v
        if "format_version" in a.attrs:
            b.attrs["format_version"] = version
        for name in a:
            a.copy(a[name], b, name=name)

        def strip(name, obj):
            for k in ("attr_sha256",) + (("sha256",) if name.endswith("detector_history") else ()):
                if k in obj.attrs:
                    del obj.attrs[k]
        b.visititems(strip)


def test_a_run_file_from_before_the_checksums_is_read_with_a_warning(tmp_path, analysed, capsys):
    from granfail.io.checksums import UnverifiedFileWarning
    run = tmp_path / "old"
    run.mkdir()
    _as_format_2(analysed / "run.h5", run / "run.h5")
    with pytest.warns(UnverifiedFileWarning, match="run.h5"):
        with RunFile(str(run)) as old, RunFile(str(analysed)) as new:
            assert old.meta["format_version"] == 2 and old.params == new.params
            assert old.snapshot_info() == new.snapshot_info() and old.failure_time == new.failure_time
            assert np.array_equal(old.series["ekin"], new.series["ekin"]) and old.snapshot(-1).equal(new.snapshot(-1))
    png = tmp_path / "p.png"
    assert main(["plot", str(run), "--out", str(png)]) == 0 and png.exists()
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("granfail plot: warning: ") and "read unverified" in line


def test_a_file_of_the_current_format_without_its_checksums_is_refused(tmp_path, analysed):
    path = tmp_path / "run.h5"
    _as_format_2(analysed / "run.h5", path, version=3)
    with pytest.raises(gf.RunFileError, match="run.h5: has no whole-file checksum"):
        RunFile(str(path))


def test_an_unfinished_run_from_before_the_checksums_resumes_to_the_same_run(tmp_path, unfinished, analysed):
    from granfail.io.checksums import DIGESTS, UnverifiedFileWarning
    run = _copy(unfinished, tmp_path / "u")
    seg = run / "run.h5.segments"
    for name in os.listdir(seg):
        if name.endswith(".h5"):
            _as_format_2(seg / name, seg / (name + ".old"))
            os.replace(seg / (name + ".old"), seg / name)
    meta = json.loads((seg / "meta.json").read_text())
    meta.pop(DIGESTS)
    meta["format_version"] = 2
    (seg / "meta.json").write_text(json.dumps(meta))
    with pytest.warns(UnverifiedFileWarning):
        o = gf.resume_run(str(run), trigger=None)
    ref = json.loads((analysed / "summary.json").read_text())
    assert {k: o.summary[k] for k in ("failure_time", "R_failure", "events", "steps", "snapshots")} == \
        {k: ref[k] for k in ("failure_time", "R_failure", "events", "steps", "snapshots")}
    with RunFile(str(run)) as rf, RunFile(str(analysed)) as rr:
        assert rf.meta["format_version"] == 3  # assembled in the current layout, verified from here on
        assert np.array_equal(rf.series["ekin"], rr.series["ekin"]) and rf.snapshot(-1).equal(rr.snapshot(-1))
