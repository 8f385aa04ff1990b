"""Run folders under faults: two writers, kills (SIGKILL, SIGTERM, Ctrl-C),
interruption in the tail, resume, overwrite, corruption and a full disk.

Every test compares against an uninterrupted run of the same seed, so a
resume that drifts by one step, or a failure detector that forgets its
history, fails here.
"""
import json
import os
import re
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

import granfail as gf
from granfail.cli.main import main
from granfail.dem.protocols import LoadInterrupted
from granfail.io.recording import RunLock
from granfail.io.runfile import RunFile

PREP = gf.PreparationProtocol(compress_time=6.0, settle_time=4.0)
# fast loading (10x the paper's rate): an N = 16 packing fails within ~100 time units
LOAD = gf.LoadingProtocol(rate=1.28e-2, t_max=400.0, tail=3.0, snapshot_interval=10.0)
PARAMS = gf.SceneParams(n=16, seed=0)
CLI_FAST = ["--n", "16", "--seed", "0", "--set", "preparation.compress_time=6", "--set",
            "preparation.settle_time=4", "--set", "loading.rate=0.0128", "--set", "loading.tail=3",
            "--set", "loading.snapshot_interval=10", "--quiet", "--no-plot"]
VOLATILE = {"wall_time", "resumed", "trigger_analysis_time"}  # the only summary fields a resume may change


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    o = gf.run_to_folder(PARAMS, PREP, LOAD, str(out))
    assert o.summary["failure_detected"], "the reference run must fail for these tests to mean anything"
    return out, o.summary


def _same_run(a, b):
    with RunFile(a) as ra, RunFile(b) as rb:
        assert ra.snapshot_info() == rb.snapshot_info()
        sa, sb = ra.series, rb.series
        assert set(sa) == set(sb) and all(np.array_equal(sa[k], sb[k]) for k in sa)
        ea, eb = ra.events, rb.events
        assert all(np.array_equal(getattr(ea, f), getattr(eb, f)) for f in ea.FIELDS)
        assert ra.snapshot(-1).equal(rb.snapshot(-1))


def _same_summary(s, ref):
    assert set(s) == set(ref)
    diff = {k: (s[k], ref[k]) for k in ref if k not in VOLATILE and s[k] != ref[k]}
    assert not diff


def _complete_segments(seg) -> list:
    """The segments renamed into place; a segment being written has a
    temporary name (``seg-NNNNNN.h5.tmpPID``) and holds no checkpoint yet."""
    seg = os.fspath(seg)
    return [n for n in os.listdir(seg) if re.fullmatch(r"seg-\d{6}\.h5", n)] if os.path.isdir(seg) else []


def _cli(*args, cwd=None, wait=True, **kw):
    cmd = [sys.executable, "-m", "granfail", *args]
    p = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)
    if not wait:
        return p
    out, err = p.communicate(timeout=300)
    return p.returncode, out, err


def _wait_for(cond, timeout=120.0):
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError("timed out waiting")
        time.sleep(0.02)


# ---------------------------------------------------------------------------- interruption and resume

def test_interrupted_in_the_tail_and_resumed_gives_the_same_run(tmp_path, reference):
    """The failure is detected, the run is stopped during its tail, and the
    resumed run reports the same failure (the detector's memory is in the
    checkpoint) and writes the same file."""
    ref_dir, ref = reference
    tf = ref["failure_time"]
    seen = {}

    def progress(p):
        seen["t"] = p.time

    def stop():
        return seen.get("t", 0.0) > tf + 1.0

    with pytest.raises(LoadInterrupted) as e:
        gf.run_to_folder(PARAMS, PREP, LOAD, str(tmp_path), progress=progress, interrupt=stop)
    ck = e.value.checkpoint
    assert ck.detector.failure_time == pytest.approx(tf) and ck.stop_step > ck.state.step
    assert not (tmp_path / "run.h5").exists() and (tmp_path / "run.h5.segments").is_dir()
    o = gf.resume_run(str(tmp_path))
    _same_summary(o.summary, ref)
    assert o.summary["resumed"] == 1
    _same_run(str(tmp_path), str(ref_dir))
    assert json.loads((tmp_path / "summary.json").read_text()) == o.summary


def test_a_resumed_run_counts_the_wall_time_of_every_session(tmp_path, reference):
    """The summary's wall_time of a resumed run is its sessions' together: every segment records the
    time so far in meta.json, and the resumed session adds its own to that (not only its own)."""
    from granfail.io.checksums import read_meta
    seen = {}
    t0 = time.perf_counter()
    with pytest.raises(LoadInterrupted):
        gf.run_to_folder(PARAMS, PREP, LOAD, str(tmp_path), progress=lambda p: seen.update(t=p.time),
                         interrupt=lambda: seen.get("t", 0.0) > 20.0)
    first = time.perf_counter() - t0
    before = read_meta(str(tmp_path / "run.h5.segments" / "meta.json"))["wall_seconds"]
    assert 0 < before <= first
    t1 = time.perf_counter()
    o = gf.resume_run(str(tmp_path))
    second = time.perf_counter() - t1
    assert before < o.summary["wall_time"] <= before + second


def test_interrupted_just_before_failure_keeps_the_pre_failure_snapshots(tmp_path, reference):
    ref_dir, ref = reference
    tf = ref["failure_time"]
    seen = {}
    with pytest.raises(LoadInterrupted):
        gf.run_to_folder(PARAMS, PREP, LOAD, str(tmp_path), progress=lambda p: seen.update(t=p.time),
                         interrupt=lambda: seen.get("t", 0.0) > tf - 1.0)
    gf.resume_run(str(tmp_path))
    _same_run(str(tmp_path), str(ref_dir))


def test_resume_of_a_finished_run_says_so_and_changes_nothing(tmp_path, reference, capsys):
    ref_dir, ref = reference
    o = gf.resume_run(str(ref_dir))
    assert o.was_finished and o.result is None
    _same_summary(o.summary, ref)
    mtime = os.stat(ref_dir / "run.h5").st_mtime_ns
    assert main(["resume", str(ref_dir), "--quiet", "--no-plot", "--json", "-"]) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out)["failure_time"] == ref["failure_time"]
    assert os.stat(ref_dir / "run.h5").st_mtime_ns == mtime


def test_sigkill_then_resume_gives_the_uninterrupted_run(tmp_path, reference):
    ref_dir, ref = reference
    out = tmp_path / "k"
    p = _cli("run", "--out", str(out), *CLI_FAST, wait=False)
    seg = out / "run.h5.segments"
    _wait_for(lambda: len(_complete_segments(seg)) >= 3 or p.poll() is not None)
    p.kill()
    p.wait()
    if (out / "run.h5").exists():
        pytest.skip("the run finished before it could be killed (machine too fast for this test)")
    rc, _, err = _cli("resume", str(out), "--quiet", "--no-plot")
    assert rc == 0, err
    _same_summary(json.loads((out / "summary.json").read_text()), ref)
    _same_run(str(out), str(ref_dir))


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_sigterm_and_ctrl_c_write_a_checkpoint(tmp_path, reference, sig, code):
    """A batch system's SIGTERM (or Ctrl-C) stops at the next chunk with a
    checkpoint at that moment: nothing since the last periodic one is lost."""
    ref_dir, ref = reference
    out = tmp_path / "t"
    p = _cli("run", "--out", str(out), *CLI_FAST, wait=False)
    seg = out / "run.h5.segments"
    _wait_for(lambda: _complete_segments(seg) or p.poll() is not None)
    p.send_signal(sig)
    _, err = p.communicate(timeout=120)
    if p.returncode == 0:
        pytest.skip("the run finished before the signal arrived")
    assert p.returncode == code, err
    assert "checkpoint at loading time" in err and "granfail resume" in err
    with RunFile(str(out)) as rf:
        assert not rf.finished
        ck = rf.latest_checkpoint()
    assert ck.state.step % int(round(LOAD.snapshot_interval / PARAMS.time_step)) != 0, \
        "the last checkpoint is the one written at the signal, not a periodic one"
    assert main(["resume", str(out), "--quiet", "--no-plot"]) == 0
    _same_summary(json.loads((out / "summary.json").read_text()), ref)
    _same_run(str(out), str(ref_dir))


# ---------------------------------------------------------------------------- one writer, no silent overwrite

def test_second_writer_is_refused_and_the_first_run_is_intact(tmp_path, reference, capsys):
    ref_dir, ref = reference
    out = tmp_path / "c"
    first = _cli("run", "--out", str(out), *CLI_FAST, wait=False)
    _wait_for(lambda: (out / "run.h5.lock").exists() or first.poll() is not None)
    # the second writer runs in this process: a subprocess's start-up on a
    # loaded machine can outlast the first run
    rc = main(["run", "--out", str(out), *CLI_FAST])
    err = capsys.readouterr().err
    rc_over = main(["run", "--out", str(out), *CLI_FAST, "--overwrite"])
    err_over = capsys.readouterr().err
    first_was_running = first.poll() is None
    _, err1 = first.communicate(timeout=300)
    assert first.returncode == 0, err1
    if not first_was_running and "another granfail process" not in err:
        pytest.skip("the first run finished before the second started")
    assert rc == 2 and "another granfail process is writing" in err and "pid" in err
    assert rc_over == 2 and "another granfail process" in err_over, "--overwrite does not break a lock"
    _same_summary(json.loads((out / "summary.json").read_text()), ref)
    _same_run(str(out), str(ref_dir))


def test_a_held_lock_is_named_in_process(tmp_path, capsys):
    with RunLock(str(tmp_path / "run.h5")):
        assert main(["run", "--out", str(tmp_path), "--quiet"]) == 2
    assert "another granfail process is writing this run (pid" in capsys.readouterr().err


def test_an_unfinished_run_is_not_overwritten_without_asking(tmp_path, capsys):
    seen = {}
    with pytest.raises(LoadInterrupted):
        gf.run_to_folder(PARAMS, PREP, LOAD, str(tmp_path), progress=lambda p: seen.update(t=p.time),
                         interrupt=lambda: seen.get("t", 0) > 15)
    before = sorted(os.listdir(tmp_path / "run.h5.segments"))
    assert main(["run", "--out", str(tmp_path), *CLI_FAST]) == 2
    err = capsys.readouterr().err
    assert "unfinished run" in err and "resume" in err and "--overwrite" in err
    assert sorted(os.listdir(tmp_path / "run.h5.segments")) == before
    assert main(["run", "--out", str(tmp_path), *CLI_FAST, "--overwrite", "--t-max", "5"]) == 0
    assert not (tmp_path / "run.h5.segments").exists()
    with RunFile(str(tmp_path)) as rf:
        assert rf.finished and rf.series["time"][-1] == pytest.approx(5.0, abs=PARAMS.time_step)


def test_scene_load_refuses_an_existing_run(tmp_path):
    sc = gf.Scene(n=16, seed=1)
    sc.prepare(PREP)
    proto = gf.LoadingProtocol(t_max=2.0)
    sc.load(proto, out=str(tmp_path / "run.h5"))
    with pytest.raises(gf.RunFileError, match="finished run is there already"):
        sc.load(proto, out=str(tmp_path / "run.h5"))
    sc.load(proto, out=str(tmp_path / "run.h5"), overwrite=True)


def test_make_demo_twice_is_allowed_with_overwrite(tmp_path):
    args = ["run", "--out", str(tmp_path), *CLI_FAST, "--t-max", "3"]
    assert main(args) == 0
    assert main(args + ["--overwrite"]) == 0


# ---------------------------------------------------------------------------- corruption and full disk

def _reseal(path):
    """Seal a file again after a deliberate change, as if the fault had come before it was sealed
    (in memory): the checks behind the whole-file checksum are then the ones tested. A file
    without the checksum block (granfail.io.checksums) is left as it is."""
    try:
        from granfail.io.checksums import seal_file
    except ImportError:
        return
    seal_file(str(path))


def _flip_bytes_in(path, dataset):
    with h5py.File(path, "r") as f:
        off = f[dataset].id.get_offset()
        assert off is not None
    with open(path, "r+b") as fh:
        fh.seek(off + 8)
        b = fh.read(4)
        fh.seek(off + 8)
        fh.write(bytes(x ^ 0x5A for x in b))
    _reseal(path)


def test_a_corrupted_snapshot_is_refused(tmp_path, reference, capsys):
    ref_dir, _ = reference
    bad = tmp_path / "run.h5"
    bad.write_bytes((ref_dir / "run.h5").read_bytes())
    with RunFile(str(bad)) as rf:
        name = rf.snapshot_info()[1][0]
        t = rf.snapshot_times()[1]
    _flip_bytes_in(str(bad), f"snapshots/{name}/pos")
    with RunFile(str(bad)) as rf:
        rf.snapshot(0)  # the others still read
        with pytest.raises(gf.RunFileError, match="checksum mismatch"):
            rf.snapshot(name)
    assert main(["analyze", str(tmp_path), "--at", f"{t}", "--dense"]) == 2
    assert "checksum mismatch" in capsys.readouterr().err


def test_corrupted_series_are_refused(tmp_path, reference):
    ref_dir, _ = reference
    bad = tmp_path / "run.h5"
    bad.write_bytes((ref_dir / "run.h5").read_bytes())
    _flip_bytes_in(str(bad), "series/ekin")
    with RunFile(str(bad)) as rf, pytest.raises(gf.RunFileError, match="checksum mismatch"):
        rf.series


def test_full_disk_stops_with_an_error_and_keeps_the_last_checkpoint(tmp_path, monkeypatch, capsys):
    """The disk fills after a few segments: the run stops with one line naming
    the folder, and what was written before is whole and resumable."""
    import shutil
    from granfail.io import recording
    real = shutil.disk_usage
    writes = {"n": 0}

    def usage(path):
        writes["n"] += 1
        u = real(path)
        return u._replace(free=0) if writes["n"] > 6 else u

    monkeypatch.setattr(recording.shutil, "disk_usage", usage)
    assert main(["run", "--out", str(tmp_path), *CLI_FAST]) == 2
    err = capsys.readouterr().err
    assert "disk full" in err and str(tmp_path) in err and "Traceback" not in err
    assert not any(".tmp" in n for n in os.listdir(tmp_path / "run.h5.segments"))
    monkeypatch.setattr(recording.shutil, "disk_usage", real)
    with RunFile(str(tmp_path)) as rf:
        ck = rf.latest_checkpoint()
        assert ck.state.time > 0 and len(rf.series["time"]) > 0
    assert main(["resume", str(tmp_path), "--quiet", "--no-plot"]) == 0


@pytest.mark.skipif(os.geteuid() != 0, reason="mounting a small tmpfs needs root")
@pytest.mark.parametrize("precheck, size", [(True, "1600k"), (False, "300k")])
def test_a_really_full_disk(tmp_path, monkeypatch, capsys, precheck, size):
    """On a small file system the run stops with one line; with the free-space
    check disabled, the write itself fails (ENOSPC) and is reported the same
    way: HDF5 never writes to the disk itself, so it cannot crash on it."""
    from granfail.io import runformat
    mnt = tmp_path / "small"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    if not precheck:
        monkeypatch.setattr(runformat, "check_free_space", lambda *a: None)
    try:
        # a --set key is given once: the run's own snapshot interval replaces CLI_FAST's
        argv = [w.replace("loading.snapshot_interval=10", "loading.snapshot_interval=2") for w in CLI_FAST]
        rc = main(["run", "--out", str(mnt / "r"), *argv])
        err = capsys.readouterr().err
        assert rc == 2, err
        assert ("disk full" if precheck else "No space left on device") in err
        with RunFile(str(mnt / "r")) as rf:
            assert rf.latest_checkpoint().state.time > 0
    finally:
        subprocess.run(["umount", str(mnt)])
