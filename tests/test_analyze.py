"""`granfail analyze` (granfail.mechanics.snapshot) on run files, serial and under mpirun -n 2 (or more)."""
import json
import os

import numpy as np
import pytest

import granfail as gf
from granfail.cli.main import main
from granfail.dem.protocols import LoadingProtocol
from granfail.io.recording import RunWriter
from granfail.io.runfile import RunFile
from granfail.dem.scene import initial_state

LOAD = LoadingProtocol(t_max=40.0, snapshot_interval=10.0, stop_at_failure=False)


def _make_run(path, n, seed=3):
    scene = gf.Scene(n=n, seed=seed)
    scene.prepare()
    scene.load(LOAD, out=str(path))
    return str(path)


@pytest.fixture(scope="module")
def run16(tmp_path_factory):
    return _make_run(tmp_path_factory.mktemp("a16") / "run.h5", 16)


@pytest.fixture(scope="module")
def run64(tmp_path_factory):
    return _make_run(tmp_path_factory.mktemp("a64") / "run.h5", 64)


@pytest.fixture(autouse=True)
def clean_options():
    """The CLI puts -granfail_* options into the process-wide PETSc database; a test
    must not leave them to the next one."""
    yield
    from granfail.linalg import runtime as _petsc
    if _petsc.initialized():
        opts = _petsc.PETSc.Options()
        for name in list(opts.getAll()):
            if name.startswith("granfail_"):
                opts.delValue(name)


def _analyze_json(capsys, *args):
    code = main(["analyze", *args, "--json", "-"])
    out, err = capsys.readouterr()
    assert code == 0, err
    return json.loads(out)


def _fail(capsys, *args):
    code = main(["analyze", *args])
    out, err = capsys.readouterr()
    assert code == 2
    assert out == ""
    return err


def test_dense_report_has_the_required_fields(run16, capsys):
    rep = _analyze_json(capsys, run16, "--at", "35", "--dense")
    c = rep["counts"]
    assert c["dofs"] == 3 * (16 - c["rattlers"]) + 4 and c["nnz"] > c["dofs"]
    assert rep["snapshot_time"] <= 35.0 and rep["snapshot_time"] == pytest.approx(30.0, abs=0.1)
    for name in ("k", "k_tot"):
        e = rep[name]
        assert len(e["sigma"]) >= 10 and e["sigma"] == sorted(e["sigma"])
        assert e["null_dim"] == 2 and e["null_classes"]["trivial"] == 2
        assert "LAPACK" in e["solver"] and e["relative_residual"] < 1e-12
    h = rep["hyperstaticity"]
    assert h["H"] == h["H_numeric"]
    m = rep["measures"]
    assert m["delta"] < 0.05 and m["vkv_over_vv"] > 0 and m["vthkvth_over_vthvth"] > 0
    assert rep["v_th"]["residual"] < 1e-10 and rep["wall_time"] > 0


#: the keys of the JSON report, in order, as written before the report became a dataclass
#: (granfail.mechanics.snapshot.AnalyzeReport): scripts that read the files rely on them
REPORT_KEYS = ["n", "simulation_time", "counts", "sliding", "assembly_time", "hyperstaticity", "k", "k_tot",
               "v_th", "load_rate", "measures", "wall_time", "run", "asked", "trigger_time", "snapshot_time",
               "snapshot", "snapshot_label", "load_rate_nominal", "dense", "ranks"]
HYPERSTATICITY_KEYS = ["M", "M_s", "E_c", "E_p", "S", "H", "H_numeric", "rank", "extra_mechanisms"]
MEASURES_KEYS = ["vv", "vkv", "vkv_over_vv", "vkgeov", "vkgeov_over_vv", "vktotv_over_vv", "delta", "k_micro",
                 "k_micro_nkn", "nf_dot_nv", "k_micro_approx", "sigma_dot_D", "eps_dot_D", "k_macro",
                 "vthkvth_over_vthvth", "vthktotvth_over_vthvth", "null_overlaps", "null_fraction"]
MATRIX_KEYS = ["sigma", "sigma_max", "null_rtol", "null_dim", "null_dim_mumps", "null_dim_agrees", "null_classes",
               "solver", "converged", "max_residual", "relative_residual", "wall_time"]


@pytest.mark.parametrize("dense", [True, False])
def test_json_report_keeps_its_keys(run16, capsys, tmp_path, dense):
    export = tmp_path / "k.bin"
    rep = _analyze_json(capsys, run16, "--at", "35", "--export", str(export), *(["--dense"] if dense else []))
    assert list(rep) == REPORT_KEYS + ["exported"]
    assert list(rep["hyperstaticity"]) == HYPERSTATICITY_KEYS
    assert list(rep["measures"]) == MEASURES_KEYS
    assert list(rep["k"]) == list(rep["k_tot"]) == MATRIX_KEYS
    assert list(rep["v_th"]) == ["method", "iterations", "residual", "converged", "wall_time"]


def test_k_and_k_tot_solves_have_their_own_options_prefix(run16, capsys):
    rep = _analyze_json(capsys, run16, "--at", "35", "-granfail_svd_k_method", "cross_sinvert",
                        "-granfail_svd_ktot_null_rtol", "1e-11")
    assert rep["k"]["solver"].startswith("cross_sinvert: -granfail_svd_k_")
    assert rep["k_tot"]["solver"].startswith("lu_pinv: -granfail_svd_ktot_")     # the default, auto
    assert rep["k"]["null_rtol"] == 1e-10 and rep["k_tot"]["null_rtol"] == 1e-11
    # an option under the former shared prefix reaches neither solve, and says so
    err = _fail(capsys, run16, "--at", "35", "-granfail_svd_eps_max_it", "5")
    assert "-granfail_svd_eps_max_it" in err and "not used" in err


def test_request_above_half_the_dofs_matches_lapack(run16, capsys):
    # a request near or above the number of DOFs: each value once, the dense null dimension, and the
    # count agreeing with the MUMPS cross-check
    dense = _analyze_json(capsys, run16, "--at", "35", "--dense", "--nsv", "1000")
    dofs = dense["counts"]["dofs"]
    for nsv in (dofs // 2 + 1, dofs - 1, 1000):
        rep = _analyze_json(capsys, run16, "--at", "35", "--nsv", str(nsv))
        for name in ("k", "k_tot"):
            e = rep[name]
            assert len(e["sigma"]) == min(nsv, dofs), (nsv, name)
            assert e["null_dim"] == dense[name]["null_dim"] == e["null_dim_mumps"], (nsv, name)
            assert e["null_dim_agrees"] is True


def test_null_dimension_that_disagrees_with_mumps_is_loud(run16, capsys):
    # with a pivot threshold below rounding MUMPS counts no null pivot: the singular values are right,
    # the two counts differ, and the report says so in its field, its text and on stderr
    code = main(["analyze", run16, "--at", "35", "-granfail_svd_k_mumps_null_rtol", "1e-18"])
    out, err = capsys.readouterr()
    assert code == 0
    assert "DISAGREES" in out and "warning: k:" in err and "null pivots" in err
    assert len(err.strip().splitlines()) == 1                      # k only: k_tot's counts agree
    rep = _analyze_json(capsys, run16, "--at", "35", "-granfail_svd_k_mumps_null_rtol", "1e-18")
    assert rep["k"]["null_dim_agrees"] is False and rep["k"]["null_dim_mumps"] == 0
    assert rep["k_tot"]["null_dim_agrees"] is True


def test_text_output_names_every_quantity(run16, capsys):
    assert main(["analyze", run16, "--at", "35", "--dense"]) == 0
    out = capsys.readouterr().out
    for word in ("dofs:", "nnz:", "rattlers:", "sigma", "null dim", "trivial", "rotational", "nontrivial",
                 "H (Eqs. 12-14)", "H numeric", "vkv/vv", "v_th k v_th / v_th v_th", "Delta", "solver",
                 "converged", "residual", "wall time"):
        assert word in out, word


def test_slepc_agrees_with_lapack(run64, capsys):
    dense = _analyze_json(capsys, run64, "--at", "25", "--dense")
    sparse = _analyze_json(capsys, run64, "--at", "25")
    for name in ("k", "k_tot"):
        d, s = dense[name], sparse[name]
        assert s["null_dim"] == d["null_dim"] and s["null_classes"] == d["null_classes"]
        nd = d["null_dim"]
        np.testing.assert_allclose(s["sigma"][nd:10], d["sigma"][nd:10], rtol=1e-8)
    # v_th from the spectrum's own factorisation, within the bordered solve's residual bound
    assert "lu_pinv factorisation" in sparse["v_th"]["method"] and sparse["v_th"]["residual"] <= 1e-8
    for key in ("vkv_over_vv", "vthkvth_over_vthvth", "delta", "k_macro"):
        assert sparse["measures"][key] == pytest.approx(dense["measures"][key], rel=1e-8)


def test_export_writes_k_in_petsc_binary(run16, tmp_path, capsys):
    path = tmp_path / "k.petsc"
    rep = _analyze_json(capsys, run16, "--at", "35", "--dense", "--export", str(path))
    assert rep["exported"] == str(path) and path.exists()
    assert not [p for p in os.listdir(tmp_path) if ".part" in p]
    from granfail.linalg import runtime as _petsc
    from granfail.dem.contacts import contact_network
    from granfail.mechanics.stiffness import assemble_coo
    PETSc = _petsc.PETSc
    viewer = PETSc.Viewer().createBinary(str(path), mode=PETSc.Viewer.Mode.READ, comm=PETSc.COMM_SELF)
    mat = PETSc.Mat().load(viewer)
    with RunFile(run16) as rf:
        state = rf.snapshot_at(35.0)
        law = rf.params.contact
    k, _ = assemble_coo(contact_network(state), law)
    ai, aj, av = mat.getValuesCSR()
    assert np.array_equal(ai, k.indptr) and np.array_equal(aj, k.indices) and np.array_equal(av, k.data)
    mat.destroy()
    viewer.destroy()


def test_trigger_uses_the_recorded_failure_time(tmp_path, capsys):
    # a run whose file records a failure at loading time 25: --at trigger analyses the
    # last snapshot before it
    params = gf.SceneParams(n=16, seed=3)
    state, _ = gf.prepare(params)
    path = tmp_path / "run.h5"

    class _Failure:
        failure_detected, failure_time, failure_R, stopped_because = True, 25.0, 0.1, "test"

    with RunWriter(str(path), params) as w:
        w.set_attrs(loading=LOAD.to_dict())
        w.set_reference(state.time, state.box_lengths())
        gf.load(state, params, LoadingProtocol(t_max=30.0, snapshot_interval=10.0, stop_at_failure=False),
                recorder=w)
        w.write_failure(_Failure())
    rep = _analyze_json(capsys, str(path), "--at", "trigger", "--dense")
    assert rep["trigger_time"] == 25.0 and rep["snapshot_time"] == pytest.approx(20.0, abs=0.1)


# ---------------------------------------------------------------- bad input
def test_trigger_without_failure_is_an_error(run16, capsys):
    err = _fail(capsys, run16, "--at", "trigger")
    assert "no recorded failure" in err


@pytest.mark.parametrize("at, msg", [("soon", "expected a loading time"), ("-5", "outside the run"),
                                     ("inf", "outside the run"), ("1e9", "outside the run")])
def test_bad_time_is_an_error(run16, capsys, at, msg):
    assert msg in _fail(capsys, run16, "--at", at, "--dense")


def test_missing_run_file(tmp_path, capsys):
    assert "no run there" in _fail(capsys, str(tmp_path / "none.h5"), "--at", "1")


def test_snapshot_without_contacts_is_an_error(tmp_path, capsys):
    params = gf.SceneParams(n=16, seed=1)
    state = initial_state(params)          # separated grains: nothing touches
    path = tmp_path / "run.h5"
    with RunWriter(str(path), params) as w:
        w.set_reference(0.0, state.box_lengths())
        w.write_snapshot(state, "start", t_start=0.0)
    export = tmp_path / "k.bin"
    err = _fail(capsys, str(path), "--at", "0", "--export", str(export))
    assert "no force-bearing contacts" in err
    assert not export.exists() and not [p for p in os.listdir(tmp_path) if p.startswith("k.bin")]


def test_too_large_for_dense(run64, capsys, monkeypatch, tmp_path):
    import granfail.mechanics.snapshot as an
    monkeypatch.setattr(an, "REFERENCE_LAPACK_MAX_DOFS", 100)
    export = tmp_path / "k.bin"
    err = _fail(capsys, run64, "--at", "25", "--dense", "--export", str(export))
    assert "LAPACK reference's limit 100" in err and not export.exists()


def test_unused_solver_option_is_an_error(run16, capsys, tmp_path):
    export = tmp_path / "k.bin"
    err = _fail(capsys, run16, "--at", "35", "--dense", "--export", str(export), "-granfail_svd_frobnicate", "3")
    assert "-granfail_svd_frobnicate" in err and not export.exists()


def test_solve_that_fails_is_an_error(run16, capsys, tmp_path):
    export = tmp_path / "k.bin"
    err = _fail(capsys, run16, "--at", "35", "--export", str(export), "-granfail_svd_k_residual_rtol", "1e-30")
    assert "SpectrumError" in err and not export.exists()


def test_export_into_missing_folder_fails_first(run16, capsys, tmp_path):
    err = _fail(capsys, run16, "--at", "35", "--dense", "--export", str(tmp_path / "no" / "k.bin"))
    assert "does not exist" in err


def test_unknown_cli_option_exits_nonzero(run16, capsys):
    with pytest.raises(SystemExit) as e:
        main(["analyze", run16, "--at", "35", "--frobnicate"])
    assert e.value.code != 0
    assert "--frobnicate" in capsys.readouterr().err


# ---------------------------------------------------------------- MPI
# A failing assert on one rank before a collective call leaves the other ranks waiting in it. So the
# MPI tests collect their failures per rank, agree on a verdict (_agree, collective) and only then
# assert, all ranks together.
def _agree(comm, failures):
    """Collective: every rank learns every rank's failures, and all assert together."""
    everyone = comm.allgather(list(failures))
    failures.clear()
    bad = [f"rank {r}: {m}" for r, ms in enumerate(everyone) for m in ms]
    assert not bad, "\n".join(bad)


def _attempt(failures, fn, *args):
    """fn(*args); an exception becomes a failure so that this rank still reaches the verdict."""
    try:
        return fn(*args)
    except Exception as exc:  # noqa: BLE001 - reported through the verdict
        failures.append(f"{type(exc).__name__}: {exc}")
        return None


@pytest.fixture(scope="module")
def shared_run64(tmp_path_factory):
    """One run file for all ranks, written by rank 0."""
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    failures = []
    path = _attempt(failures, _make_run, tmp_path_factory.mktemp("mpi") / "run.h5", 64) if comm.rank == 0 else None
    _agree(comm, failures)
    return comm.bcast(path, root=0)


def _compare(a, b, path=""):
    """Same answer: integers and strings equal, floats to 1e-8 relative; timings and
    the per-iteration details of the solvers are not part of the answer."""
    skip = {"wall_time", "assembly_time", "timings", "ranks", "iterations", "max_residual", "relative_residual",
            "residual", "residuals", "null_dim_mumps", "solver", "method", "options", "n_iterations"}
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            if k not in skip:
                _compare(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _compare(x, y, f"{path}[{i}]")
    elif isinstance(a, float):
        assert b == pytest.approx(a, rel=1e-8, abs=1e-300), path
    else:
        assert a == b, path


@pytest.mark.mpi
def test_distributed_assembly_equals_the_serial_csr(shared_run64):
    from mpi4py import MPI
    from granfail.dem.contacts import contact_network
    from granfail.mechanics.stiffness import assemble, assemble_coo
    comm = MPI.COMM_WORLD
    failures = []
    if comm.size < 2:
        failures.append(f"needs 2 or more ranks, has {comm.size}")
    path = shared_run64

    def read():
        with RunFile(path) as rf:
            return contact_network(rf.snapshot_at(25.0)), rf.params.contact
    net, law = _attempt(failures, read) or (None, None)
    _agree(comm, failures)
    from granfail.linalg import runtime as _petsc
    stf = assemble(net, law, comm=_petsc.PETSc.COMM_WORLD)
    k, kg = assemble_coo(net, law, stf.dofs)
    gathered = []
    for mat, ref in ((stf.k, k), (stf.k_geo, kg), (stf.k_tot, k + kg)):
        r0, r1 = mat.getOwnershipRange()
        ai, aj, av = mat.getValuesCSR()
        gathered.append((comm.allgather((r0, r1, ai, aj, av)), ref))
    stf.destroy()

    def check():
        for rows, ref in gathered:
            assert rows[0][0] == 0 and rows[-1][1] == ref.shape[0], "rows do not cover the matrix"
            assert all(rows[p][1] == rows[p + 1][0] for p in range(len(rows) - 1)), "row blocks not contiguous"
            dense = np.zeros(ref.shape)
            for a, b, ip, jj, vv in rows:
                for r in range(a, b):
                    dense[r, jj[ip[r - a]:ip[r - a + 1]]] += vv[ip[r - a]:ip[r - a + 1]]
            assert np.abs(dense - ref.toarray()).max() <= 1e-14 * abs(ref).max(), "entries differ"
    _attempt(failures, check)
    _agree(comm, failures)


@pytest.mark.mpi
def test_analyze_gives_the_same_answer_on_two_ranks(shared_run64, capsys):
    from mpi4py import MPI
    from granfail.linalg import runtime as _petsc
    from granfail.mechanics.snapshot import analyze_snapshot, snapshot_loading_rate
    comm = MPI.COMM_WORLD
    path = shared_run64
    failures = []
    code = main(["analyze", path, "--at", "25", "--json", "-"])
    out = capsys.readouterr().out
    if code != 0:
        failures.append(f"exit code {code}")
    if (out != "") != (comm.rank == 0):
        failures.append("only rank 0 prints")
    parallel = _attempt(failures, json.loads, out) if comm.rank == 0 else None
    _agree(comm, failures)
    parallel = comm.bcast(parallel, root=0)

    def check():
        assert parallel["ranks"] == comm.size
        # the same analysis on one process (each rank on its own)
        with RunFile(path) as rf:
            state = rf.snapshot_at(25.0)
            params = rf.params
            _, rate = snapshot_loading_rate(rf, params, state.time - rf.t_start)
        serial, stf = analyze_snapshot(state, params, rate, comm=_petsc.PETSc.COMM_SELF)
        stf.destroy()
        serial = json.loads(json.dumps(serial.to_dict(), default=float))
        # the null singular values are rounding noise (~1e-16 sigma_max) on any number of ranks
        for name in ("k", "k_tot"):
            nd = serial[name]["null_dim"]
            assert parallel[name]["null_dim"] == nd
            assert max(parallel[name]["sigma"][:nd]) < 1e-10 * parallel[name]["sigma_max"]
            serial[name]["sigma"] = serial[name]["sigma"][nd:]
            parallel[name]["sigma"] = parallel[name]["sigma"][nd:]
        common = {k: parallel[k] for k in serial}
        _compare(serial, common)
    _attempt(failures, check)
    _agree(comm, failures)
