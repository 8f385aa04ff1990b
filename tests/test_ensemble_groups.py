"""granfail ensemble --ranks-per-run: groups of ranks on one seed.

Under mpirun -n 2 (make test-mpi): an ensemble with ranks_per_run = 2 (one
group: the DEM and the files on rank 0) gives the report and the per-seed
summaries of the same ensemble on one rank, with either work the group
shares out (:mod:`granfail.trigger.group`): whole probes (the default),
made by each rank alone, give every file of the analysis to the bit; each
probe's solves, distributed over both ranks, give the summaries to the bit
but for what comes from the solves, and those agree with the one-rank
analysis within the solvers' documented bounds. In the serial session: the
checks of R before any work.

The seeds are N = 16 packings of the paper study (jobs/studies/paper.toml) that
fail early with the default protocol (loading times about 226 and 285).
``lapack_max_dofs = 0`` sends every probe of these 48-DOF matrices to
PETSc/SLEPc, so that the spectra do run on the group; fewer budget, series
and follow probes keep the analyses short (every ensemble uses the same
options, so they must agree whatever the options are).

A failed assert on one rank must not leave the other waiting in a
collective call: rank 0 compares, and the verdict is broadcast.
"""
import json
import os
import shutil
import signal
import subprocess
import sys
import traceback

import numpy as np
import pytest

from granfail.study import ensemble as E
from granfail.cli.main import main
from granfail.trigger.analysis import TriggerOptions

SEEDS = [2001, 2013]
OPTIONS = TriggerOptions(lapack_max_dofs=0, budget_points=1, series_interval=1.0, follow_interval=0.2)
VOLATILE = {"wall_time", "trigger_analysis_time"}
# probe columns computed from the state and the replicated CSR matrices alone (bitwise the same on any ranks)
EXACT = ("time", "step", "n_dofs", "n_rattlers", "n_contacts", "n_sliding", "sliding_fraction", "H", "ekin",
         "ekin_dofs", "vkv_over_vv", "vktotv_over_vv", "k_micro", "k_macro", "delta", "nf_dot_nv", "imbalance",
         "load", "vkv", "geometric", "null_total", "null_nontrivial")
# ... and those that come from the solves: v_th (the bordered MUMPS solve) and sigma_min (SLEPc/MUMPS)
SOLVED = ("vthkvth_over_vthvth", "vthktotvth_over_vthvth", "sigma_min")


def _read(path):
    with open(path) as fh:
        return json.load(fh)


def _summary(out, seed, exact=False):
    """summary.json without the wall times and, unless ``exact``, without
    the one key that comes from the solves, the triggering mode's
    participation ratio (v_th or the null modes); that one is checked within
    its bound below."""
    s = _read(os.path.join(E.seed_folder(out, seed), "summary.json"))
    if isinstance(s.get("localisation"), dict) and not exact:
        s["localisation"] = {k: v for k, v in s["localisation"].items() if k != "pr_mode"}
    return {k: v for k, v in s.items() if k not in VOLATILE}


#: trigger.json keys that say how the analysis ran (and how long its parts took), not what it found
HOW = VOLATILE | {"solver_ranks", "group_probes", "group_ranks", "helper_probes", "costs"}


def _report(rep):
    d = rep.to_dict()
    for k in ("out", "ranks", "ranks_per_run", "group_work", "started", "finished"):
        d.pop(k)
    for r in d["ran"]:
        r.pop("wall_time")
    return d


def _verdict(comm, check):
    """Rank 0 runs ``check``; every rank asserts its outcome."""
    verdict = None
    if comm.Get_rank() == 0:
        try:
            check()
            verdict = "ok"
        except Exception:  # noqa: BLE001 - reported on every rank
            verdict = traceback.format_exc(limit=4)
    verdict = comm.bcast(verdict, root=0)
    assert verdict == "ok", verdict


@pytest.fixture(scope="module")
def ensembles(tmp_path_factory):
    """The ensemble on rank 0 alone (comm None: its solves on COMM_SELF), then on a group of both ranks
    sharing out whole probes ("group"), then on one sharing out each probe's solves ("solves")."""
    from mpi4py import MPI
    from granfail.linalg import runtime as _petsc
    from granfail.parallel import polite_barrier
    comm = MPI.COMM_WORLD
    _petsc.init()  # PETSc's start is collective: on every rank, before rank 0 solves alone
    base = comm.bcast(str(tmp_path_factory.mktemp("groups")) if comm.Get_rank() == 0 else None, root=0)
    cfg = E.make_config(16)
    one = error = None
    if comm.Get_rank() == 0:
        try:
            one = E.run_ensemble(cfg, SEEDS, os.path.join(base, "one"), trigger_options=OPTIONS)
        except Exception:  # noqa: BLE001 - rank 1 must not wait for a group that never comes
            error = traceback.format_exc(limit=4)
    polite_barrier(comm)
    error = comm.bcast(error, root=0)
    assert error is None, error
    grp = E.run_ensemble(cfg, SEEDS, os.path.join(base, "group"), comm=comm, ranks_per_run=2,
                         trigger_options=OPTIONS)
    solves = E.run_ensemble(cfg, SEEDS, os.path.join(base, "solves"), comm=comm, ranks_per_run=2,
                            trigger_options=OPTIONS, group_work="solves")
    return base, one, grp, solves, comm


@pytest.mark.mpi
def test_a_group_sharing_out_whole_probes_gives_every_result_of_one_rank_to_the_bit(ensembles):
    """Each probe of the group's analysis was made by one rank alone, as the
    serial run makes it: the summaries and the whole trigger.json (every
    probe, series, fit and the localisation) are the one-rank ones, bit for
    bit; and the helper did make probes."""
    base, one, grp, _, comm = ensembles

    def check():
        assert comm.Get_size() == 2, "run under mpirun -n 2"
        assert grp.ranks_per_run == 2 and grp.group_work == "probes" and one.done == SEEDS
        assert _report(grp) == _report(one)
        for seed in SEEDS:
            fa, fb = (E.seed_folder(os.path.join(base, w), seed) for w in ("one", "group"))
            assert _summary(os.path.join(base, "group"), seed, exact=True) == \
                _summary(os.path.join(base, "one"), seed, exact=True), seed
            ta, tb = _read(os.path.join(fa, "trigger.json")), _read(os.path.join(fb, "trigger.json"))
            assert tb["group_ranks"] == 2 and tb["solver_ranks"] == 1 and tb["group_probes"] == 0
            # Table IV's four states and the motion after the trigger form one batch: two of them are the helper's
            assert tb["helper_probes"] >= 2 and ta["helper_probes"] == 0 and ta["group_ranks"] == 1, tb
            assert {k: v for k, v in tb.items() if k not in HOW} == {k: v for k, v in ta.items() if k not in HOW}
    _verdict(comm, check)


@pytest.mark.mpi
def test_a_group_sharing_out_the_solves_gives_the_report_and_summaries_of_one_rank(ensembles):
    base, one, _, grp, comm = ensembles

    def check():
        assert comm.Get_size() == 2, "run under mpirun -n 2"
        assert grp.ranks == 2 and grp.ranks_per_run == 2 and one.ranks_per_run == 1
        assert grp.group_work == "solves"
        assert one.done == SEEDS and one.exit_status == 0
        assert _report(grp) == _report(one)
        assert [r.rank for r in grp.ran] == [0, 0]  # the group's leader runs the seeds
        for seed in SEEDS:
            a, b = _summary(os.path.join(base, "one"), seed), _summary(os.path.join(base, "solves"), seed)
            assert a["failure_detected"] is True and a["trigger_mechanism"] in ("null_mode", "instability"), a
            # the quasi-static ratios, the compliance and the geometric cancellation along v_th are the
            # only summary keys computed from a distributed solve (v_th): their last digits depend on the
            # ranks (the solve is checked to a residual, not to a digit), so they must agree in kind,
            # every other key to the bit
            ratios = ("v_along_vth_before", "v_along_vth_at", "v_along_vth_during", "cos_v_vth_during",
                      *(f"{k}_{w}" for k in ("compliance", "geometric_cancellation")
                        for w in ("before", "at", "during")))
            for k in ratios:
                x, y = a.pop(k), b.pop(k)
                assert (x is None) == (y is None) and (x is None or (x > 0) == (y > 0)), (seed, k, x, y)
            assert b == a, seed
            ta = _read(os.path.join(E.seed_folder(os.path.join(base, "solves"), seed), "trigger.json"))
            tb = _read(os.path.join(E.seed_folder(os.path.join(base, "one"), seed), "trigger.json"))
            # the spectra ran on the group (every probe with a matrix: lapack_max_dofs = 0), not on rank 0 alone
            assert ta["solver_ranks"] == 2 and ta["group_probes"] >= 4, (ta["solver_ranks"], ta["group_probes"])
            assert ta["helper_probes"] == 0
            assert tb["solver_ranks"] == 1 and tb["group_probes"] == 0
        # only rank 0 wrote: one folder per seed, as a serial ensemble has it
        for w in ("group", "solves"):
            assert sorted(os.listdir(os.path.join(base, w))) == sorted(os.listdir(os.path.join(base, "one")))
    _verdict(comm, check)


def _replayed(run, probe):
    """The state a probe measured, replayed from the run's snapshots; (state, params, protocol, t_start)."""
    from granfail.io.config import loading_protocol_from_dict
    from granfail.io.runfile import RunFile
    from granfail.trigger.replay import Replay
    with RunFile(run) as rf:
        snap = rf.snapshot_before(probe["time"])
        proto = loading_protocol_from_dict(rf.meta["loading"])
        rp = Replay(rf.snapshot(snap[0]), rf.params, proto, rf.t_start)
        return rp.state_at(probe["step"]), rf.params, proto, rf.t_start


def _exact_k(state, params):
    """k (dense) of a state."""
    from granfail.dem.contacts import contact_network
    from granfail.mechanics.stiffness import assemble_coo, dof_map
    net = contact_network(state)
    return assemble_coo(net, params.contact, dof_map(net))[0].toarray()


def _pr_bound(pr, eta, n):
    """The largest change of a participation ratio PR = S2^2 / (N S4) (per-grain
    |u_i|^2 summed, and |u_i|^4 summed) when its field u moves by at most
    ``eta |u|``: S2^(1/2) = |u| moves by eta relative, S4^(1/4) (a norm below
    |u|, and at least N^(-1/4) |u|) by at most eta N^(1/4) relative."""
    mu = eta * n ** 0.25
    if mu >= 1:
        return np.inf
    return pr * max((1 + eta) ** 4 / (1 - mu) ** 4 - 1, 1 - (1 - eta) ** 4 / (1 + mu) ** 4)


@pytest.mark.mpi
def test_the_group_analysis_agrees_with_one_rank_within_the_solver_bounds(ensembles):
    """Per probe with a spectrum (before and after the trigger, and Table IV's
    pair): the same null counts; the columns that do not depend on the solver
    bitwise equal (also in the series and the budget probes); sigma_min of
    each within B2 (spectrum docstring) of the exact smallest singular value,
    ``RESIDUAL_RTOL sigma_max`` plus LAPACK's ``n eps sigma_max``; the v_th
    forms within the bound of the pseudoinverse's residual check
    (``|k v - P f| <= 1e-8 |f|``: v_th relative error up to
    ``1e-8 sigma_max / sigma_min+``, doubled for a quadratic form), on each
    side: the two differ by at most twice that."""
    base, one, _, grp, comm = ensembles
    from granfail.spectrum import NULL_RTOL, RESIDUAL_RTOL
    eps = np.finfo(float).eps

    def check():
        for seed in SEEDS:
            fa, fb = (E.seed_folder(os.path.join(base, w), seed) for w in ("one", "solves"))
            a, b = _read(os.path.join(fa, "trigger.json")), _read(os.path.join(fb, "trigger.json"))
            assert a["status"] == b["status"] == "ok" and a["trigger_mechanism"] == b["trigger_mechanism"]
            for name in ("before", "after", "table_before", "table_during"):
                pa, pb = a["probes"][name], b["probes"][name]
                assert pa["ok"] and pb["ok"] and pa["null_total"] is not None, (seed, name)
                for k in EXACT:
                    assert pa[k] == pb[k], (seed, name, k, pa[k], pb[k])
                state, params, _, _ = _replayed(os.path.join(fa, "run.h5"), pa)
                kd = _exact_k(state, params)
                sv = np.linalg.svd(kd, compute_uv=False)
                smax, n = sv[0], kd.shape[0]
                for p in (pa, pb):
                    assert abs(p["sigma_min"] - sv[-1]) <= RESIDUAL_RTOL * smax + n * eps * smax, (seed, name)
                rel = 2 * 2 * 1e-8 * smax / sv[sv > NULL_RTOL * smax].min()
                for k in SOLVED[:2]:
                    assert abs(pa[k] - pb[k]) <= rel * abs(pa[k]) + 1e-300, (seed, name, k, pa[k], pb[k])
            _check_pr_mode(os.path.join(fa, "run.h5"), a, b)
            for block in ("series", *[f"budget.{w}" for w in a["budget"]]):
                ca = a["series"] if block == "series" else a["budget"][block.split(".")[1]]
                cb = b["series"] if block == "series" else b["budget"][block.split(".")[1]]
                for k in EXACT:
                    assert np.array_equal(np.array(ca[k], float), np.array(cb[k], float), equal_nan=True), (
                        seed, block, k)
    _verdict(comm, check)


def _check_pr_mode(run, a, b):
    """The triggering mode's participation ratio on one rank and on the group,
    each against the LAPACK probe of the same states (the reference of
    tests/test_trigger_analysis.py::test_probe_sparse_path_agrees_with_lapack),
    within :func:`_pr_bound` of the mode's documented error: for v_th the
    pseudoinverse's ``1e-8 sigma_max / sigma_min+`` relative; for the
    null-mode projection ``P v`` of the motion, the subspace bound B3,
    ``sqrt(2 d) RESIDUAL_RTOL sigma_max / sigma_{d+1}`` (d null values), times
    ``|v| / |P v|``. Both relative to the whole mode; the bound on its grain
    translations is that times ``|mode| / |translations|``."""
    from granfail.spectrum import NULL_RTOL, RESIDUAL_RTOL
    from granfail.mechanics.modes import full_velocity
    from granfail.trigger.localisation import localise
    from granfail.trigger.probe import probe_state
    la, lb = a["localisation"], b["localisation"]
    assert la["mode"] == lb["mode"] and la["mode"] in ("v_th", "null_mode"), (la, lb)
    after, params, proto, t0 = _replayed(run, a["probes"]["after"])
    following, _, _, _ = _replayed(run, a["probes"]["table_during"])
    ref = probe_state(after, params, proto, t0, spectrum=True)  # LAPACK: lapack_max_dofs is the default
    exact = localise(ref, after, following, a["trigger_mechanism"])
    sv = np.linalg.svd(_exact_k(after, params), compute_uv=False)
    smax, n = sv[0], after.n
    if la["mode"] == "v_th":
        mode = ref.vth_full
        eta = 1e-8 * smax / sv[sv > NULL_RTOL * smax].min()
    else:
        basis, v = ref.nontrivial_full, np.zeros(ref.nontrivial_full.shape[0])
        v[ref.dof_index] = full_velocity(following)[ref.dof_index]
        mode = basis @ (basis.T @ v)
        d = int(ref.null_total)
        eta = np.sqrt(2 * d) * RESIDUAL_RTOL * smax / sv[::-1][d] * np.linalg.norm(v) / np.linalg.norm(mode)
    eta *= np.linalg.norm(mode) / np.linalg.norm(mode[:3 * n].reshape(n, 3)[:, :2])
    bound = _pr_bound(exact.pr_mode, eta, n)
    assert np.isfinite(bound) and bound < exact.pr_mode, (bound, exact.pr_mode)  # the check says something
    for side in (la, lb):
        assert abs(side["pr_mode"] - exact.pr_mode) <= bound, (side["pr_mode"], exact.pr_mode, bound)


@pytest.mark.mpi
@pytest.mark.parametrize("work", ["probes", "solves"])
def test_a_probe_that_raises_on_one_rank_fails_the_analysis_on_rank_0_and_hangs_no_one(ensembles, monkeypatch,
                                                                                        work):
    """The helper's probe raises (forced), in a batch of whole probes or in
    a probe whose solves it joins: both ranks return from the collective
    trigger_run, rank 0 raises AnalysisFailed (kind ``group``, naming the
    rank and its error) and writes nothing (the run stays usable), and rank
    1 writes nothing. Then a call that rank 0 refuses before any probe (the
    run is not there): rank 0 raises, rank 1 returns."""
    import granfail.trigger.group as G
    from granfail.api import AnalysisFailed, trigger_run
    base, _, _, _, comm = ensembles
    folder = os.path.join(base, f"raises-{work}")
    if comm.Get_rank() == 0:
        os.makedirs(folder)
        shutil.copy(os.path.join(E.seed_folder(os.path.join(base, "one"), SEEDS[0]), "run.h5"), folder)
    else:
        def broken(*a, **k):
            raise FloatingPointError("forced on the helper")
        monkeypatch.setattr(G, "probe_state", broken)
    comm.Barrier()
    failed = None
    try:
        rep = trigger_run(folder, OPTIONS, comm=comm, group_work=work)
    except AnalysisFailed as e:
        rep, failed = None, e
    missing = None
    try:
        trigger_run(os.path.join(base, "nothing"), OPTIONS, comm=comm, group_work=work)
    except Exception as e:  # noqa: BLE001 - rank 0's refusal
        missing = type(e).__name__
    helper = comm.gather((rep is None, missing), root=0)  # what rank 1 got, for rank 0's check

    def check():
        assert failed is not None and failed.kind == "group", (rep, failed)
        assert "rank 1 of the group failed in a probe: FloatingPointError: forced on the helper" in failed.error
        assert sorted(os.listdir(folder)) == ["run.h5"]
        assert missing is not None and helper[1] == (True, None), (missing, helper)
    _verdict(comm, check)


# ---------------------------------------------------------------------------- serial session: mpirun started here

def _mpirun(*args):
    """``mpirun -n 2 granfail ...`` started from this (serial) test session."""
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    return subprocess.Popen(["mpirun", "-n", "2", sys.executable, "-m", "granfail", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _children(pid):
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as fh:
            return [int(x) for x in fh.read().split()]
    except OSError:
        return []


@pytest.mark.skipif(shutil.which("mpirun") is None, reason="needs mpirun")
def test_sigterm_to_a_group_checkpoints_exits_143_and_the_rerun_equals_one_rank(tmp_path):
    """SIGTERM to the ranks of ``mpirun -n 2 granfail ensemble --ranks-per-run 2``
    (as jobs/study.sh hands it to them: mpirun itself would kill them a
    second later, before their checkpoint): the leader checkpoints its seed,
    the helper leaves its wait, the ensemble exits 143; the rerun finishes
    with the summaries of one rank. (Short N = 16 runs that stop at t_max:
    no failure, so this is the DEM's path through the group.)"""
    from test_ensemble import CLI_FAST, FAST, _has_checkpoint
    from test_runs import _wait_for
    out = tmp_path / "g"
    args = ["ensemble", "--seeds", "0-1", "--out", str(out), "--ranks-per-run", "2", *CLI_FAST]
    p = _mpirun(*args)
    try:
        _wait_for(lambda: _has_checkpoint(out, 0) or p.poll() is not None, timeout=240)
        ranks = _children(p.pid)
        assert len(ranks) == 2 and p.poll() is None, (ranks, p.poll())
        for pid in ranks:
            os.kill(pid, signal.SIGTERM)
        _, err = p.communicate(timeout=240)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 143, err
    d = _read(out / "ensemble.json")
    assert d["interrupted_by"] == 15 and 0 in d["missing"] and d["ranks_per_run"] == 2
    assert E.seed_state(str(out / "seed-000000")) == "partial"
    p = _mpirun(*args)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    ref = tmp_path / "one"
    E.run_ensemble(E.make_config(16, sets=FAST), [0, 1], str(ref))
    for seed in (0, 1):
        got, want = _summary(str(out), seed), _summary(str(ref), seed)
        got.pop("resumed", None), want.pop("resumed", None)
        assert got == want, seed


# ---------------------------------------------------------------------------- serial: R checked first

@pytest.mark.parametrize("r, message", [
    ("2", "the 1 rank of this job cannot be split into groups of 2"),
    ("0", "--ranks-per-run 0: expected a positive number of ranks per seed"),
    ("-1", "--ranks-per-run -1: expected a positive number"),
])
def test_ranks_per_run_is_checked_before_any_work(tmp_path, capsys, r, message):
    out = tmp_path / "e"
    assert main(["ensemble", "--n", "16", "--seeds", "0-1", "--out", str(out), "--ranks-per-run", r,
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not out.exists()


def test_run_ensemble_checks_ranks_per_run(tmp_path):
    cfg = E.make_config(16)
    with pytest.raises(E.EnsembleError, match="groups of 3"):
        E.run_ensemble(cfg, [0], str(tmp_path / "e"), ranks_per_run=3)
    with pytest.raises(E.EnsembleError, match="positive number"):
        E.run_ensemble(cfg, [0], str(tmp_path / "e"), ranks_per_run=True)
    assert not (tmp_path / "e").exists()


def test_the_group_work_is_checked_before_any_work(tmp_path, capsys):
    from granfail.trigger.group import ProbeGroup, check_group_work, collective
    from mpi4py import MPI
    assert check_group_work("probes") == "probes" and check_group_work("solves") == "solves"
    with pytest.raises(ValueError, match="group work 'both': expected one of probes, solves"):
        ProbeGroup(MPI.COMM_SELF, "both")
    with pytest.raises(ValueError, match="group work 'all'"):
        collective(None, lambda handle: 1, group_work="all")
    with pytest.raises(ValueError, match="group work 'x'"):
        E.run_ensemble(E.make_config(16), [0], str(tmp_path / "e"), group_work="x")
    assert not (tmp_path / "e").exists()
    out = tmp_path / "c"
    with pytest.raises(SystemExit):
        main(["ensemble", "--n", "16", "--seeds", "0", "--out", str(out), "--group-work", "both"])
    assert "--group-work: invalid choice: 'both'" in capsys.readouterr().err and not out.exists()
    # a group of one rank probes a batch one state after the other, whatever it shares out
    group = ProbeGroup(MPI.COMM_SELF)
    with pytest.raises(ValueError, match="2 spectrum flags for 1 states"):
        group.probe_many([object()], None, None, 0.0, spectrum=[True, False])
