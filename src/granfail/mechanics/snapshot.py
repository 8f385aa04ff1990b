"""The stiffness analysis of one state (Sec. III D-E, V): what ``granfail analyze`` reports.

:func:`analyze_snapshot` assembles k and k_tot of a state (on a communicator
of any size), computes their smallest singular triplets and null dimensions
(:mod:`granfail.spectrum`), classifies the null modes, computes v_th
(Eq. 19), the hyperstatic numbers (Eqs. 12-14) and the stability measures,
and returns an :class:`AnalyzeReport`; :func:`select_snapshot` and
:func:`snapshot_loading_rate` pick the state and the loading rate from a run
file, :func:`export_k` writes k in PETSc binary format. The command is
:mod:`granfail.cli.analyze`.
"""
from __future__ import annotations

import os
import time
import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..reports import Record

__all__ = ["analyze_snapshot", "AnalyzeError", "AnalyzeReport", "MatrixSpectrum", "PinvSolve", "ReportSource", "REFERENCE_LAPACK_MAX_DOFS", "SVD_PREFIXES",
           "select_snapshot", "snapshot_loading_rate", "export_k", "null_dim_warnings"]

#: options prefix of the singular-triplet solve of each matrix: distinct, so that an option meant for
#: one (e.g. -granfail_svd_ktot_eps_max_it) never changes the other, and an option that reaches
#: neither is reported as unused
SVD_PREFIXES = {"k": "granfail_svd_k_", "k_tot": "granfail_svd_ktot_"}

#: largest number of DOFs the LAPACK reference (``--dense``) accepts: its dense
#: SVDs cost O(n^3) time and 8 n^2 bytes per matrix; beyond it use the sparse path
REFERENCE_LAPACK_MAX_DOFS = 3000


class AnalyzeError(RuntimeError):
    """A problem with the input or the solve, reported as one line."""


@dataclass
class ReportSource:
    """Where an analysed snapshot comes from (set by the command, not by :func:`analyze_snapshot`)."""

    run: str
    asked: Any                 # the --at value as a number, or "trigger"
    trigger_time: float | None
    snapshot_time: float
    snapshot: str
    snapshot_label: str
    load_rate_nominal: float
    dense: bool
    ranks: int


@dataclass(frozen=True)
class MatrixSpectrum(Record):
    """The smallest singular values of one matrix (k or k_tot), its null
    dimension (values below ``null_rtol`` sigma_max) and the MUMPS check of
    it, the classes of its null modes (Sec. V B), the solver and its
    residual; ``null_modes`` (the vectors) only when asked for."""

    _OPTIONAL: ClassVar[frozenset] = frozenset({"null_modes"})

    sigma: list
    sigma_max: float
    null_rtol: float
    null_dim: int
    null_dim_mumps: int | None
    null_dim_agrees: bool | None
    null_classes: dict
    solver: str
    converged: bool
    max_residual: float
    relative_residual: float
    wall_time: float
    null_modes: dict | None = None


@dataclass(frozen=True)
class PinvSolve(Record):
    """How v_th = k^+ f_ext_dot (Eq. 19) was solved, and its residual |k v_th - f|/|f|."""

    method: str
    iterations: int
    residual: float
    converged: bool
    wall_time: float


@dataclass(kw_only=True)
class AnalyzeReport(Record):
    """The report of ``granfail analyze``; ``to_dict()`` is its JSON.

    ``k`` and ``k_tot`` hold, per matrix, the smallest singular values, the
    null dimension and its classes (Sec. V B), the solver and its checks;
    ``v_th`` how Eq. 19 was solved. The fields of ``source`` and
    ``exported`` follow the analysis fields in the dict when they are set.
    """

    _OPTIONAL: ClassVar[frozenset] = frozenset({"source", "exported"})

    n: int
    simulation_time: float
    counts: Any                # granfail.mechanics.stiffness.StiffnessCounts
    sliding: int
    assembly_time: float
    hyperstaticity: Any        # granfail.mechanics.stiffness.Hyperstaticity (Eqs. 11-14)
    k: MatrixSpectrum
    k_tot: MatrixSpectrum
    v_th: PinvSolve
    load_rate: float
    measures: Any              # granfail.mechanics.modes.StabilityMeasures
    wall_time: float
    source: ReportSource | None = None
    exported: str | None = None

    def to_dict(self) -> dict:
        d = super().to_dict()
        d.pop("source", None)
        d.pop("exported", None)
        if self.source is not None:
            d.update(dataclasses.asdict(self.source))
        if self.exported is not None:
            d["exported"] = self.exported
        return d


def snapshot_loading_rate(rf, params, t_loading: float) -> tuple[float, float]:
    """(eps, d f_ext/dt at t): the nominal rate and the actual one, which is
    smaller during the parabolic start (Sec. II E)."""
    from ..io.config import loading_protocol_from_dict
    proto = loading_protocol_from_dict(rf.attrs.get("loading") or {})
    eps = proto.loading_rate(params)
    ts = proto.smooth_time
    factor = 1.0 if ts <= 0 else min(1.0, max(t_loading, 0.0) / ts)
    return eps, eps * factor


def select_snapshot(rf, at: str):
    """(state, loading time of the snapshot, what was asked, (name, label))."""
    from ..io.checksums import RunFileError
    if at == "trigger":
        tf = rf.failure_time
        if tf is None:
            raise AnalyzeError(f"{rf.path}: --at trigger: the run has no recorded failure time "
                               "(no failure detected); give a loading time instead")
        t = tf
    else:
        try:
            t = float(at)
        except ValueError:
            raise AnalyzeError(f"--at {at!r}: expected a loading time (a number) or 'trigger'") from None
        try:
            rf.check_loading_time(t, at)
        except RunFileError as e:
            raise AnalyzeError(str(e)) from None
    name, t_snap, label = rf.snapshot_before(t)
    state = rf.snapshot(name)
    return state, t_snap, t, (name, label)


def analyze_snapshot(state, params, eps_rate: float, comm=None, dense: bool = False, nsv: int = 10,
                     vectors: bool = False):
    """The full analysis of one State; returns (:class:`AnalyzeReport`, Stiffness).

    ``eps_rate`` is the magnitude of d f_ext/dt on the vertical walls.
    Raises :class:`AnalyzeError` for input that cannot be analysed and lets
    :class:`granfail.spectrum.SpectrumError` / :class:`granfail.mechanics.modes.PinvError`
    through for solves that fail.
    """
    from ..dem.contacts import contact_network, is_sliding
    from .modes import classify_null_modes, load_rate_vector, pinv_velocities, stability_measures
    from .stiffness import NoContactsError, assemble, hyperstaticity
    from .. import spectrum

    t0 = time.perf_counter()
    law = params.contact
    net = contact_network(state)
    try:
        stf = assemble(net, law, comm=comm)
    except NoContactsError as e:
        raise AnalyzeError(str(e)) from None
    dofs = stf.dofs
    if dense and dofs.size > REFERENCE_LAPACK_MAX_DOFS:
        stf.destroy()
        raise AnalyzeError(f"--dense: the matrix has {dofs.size} DOFs, more than the LAPACK reference's limit {REFERENCE_LAPACK_MAX_DOFS}; "
                           "drop --dense to use the sparse solvers")
    if dofs.walls.size < 4 or not (dofs.wall_slot[[2, 3]] >= 0).all():
        stf.destroy()
        raise AnalyzeError("the loaded walls (bottom and top) have no contact in this snapshot: the load "
                           "is not transmitted, nothing to analyse")
    report = {"n": int(state.n), "simulation_time": float(state.time), "counts": stf.counts(),
              "sliding": int(np.count_nonzero(is_sliding(net.status[dofs.pairs]))),
              "assembly_time": stf.assembly_time}
    report["hyperstaticity"] = hyperstaticity(net, dofs, law)
    spectra = {}
    fdot = load_rate_vector(dofs, eps_rate)
    for name in ("k", "k_tot"):
        if dense:
            mat = stf.k_csr if name == "k" else stf.k_tot_csr()
            res = spectrum.dense_singular_triplets(mat.toarray(), nsv)
        else:
            mat = stf.k if name == "k" else stf.k_tot
            # v_th = k^+ fdot (Eq. 19) from k's own factorisation where its method has one
            res = spectrum.smallest_singular_triplets(mat, nsv=nsv, comm=comm, options_prefix=SVD_PREFIXES[name],
                                                      rhs=fdot if name == "k" else None)
        modes = classify_null_modes(res.right[:, :res.null_dim], net, dofs)
        spectra[name] = (res, modes)
        report[name] = MatrixSpectrum(
            sigma=res.values.tolist(), sigma_max=res.sigma_max, null_rtol=res.null_rtol,
            null_dim=res.null_dim, null_dim_mumps=res.null_dim_mumps, null_dim_agrees=res.null_dim_agrees,
            null_classes=modes.counts, solver=res.solver, converged=res.converged, max_residual=res.max_residual,
            relative_residual=res.max_residual / res.sigma_max if res.sigma_max > 0 else 0.0,
            wall_time=res.wall_time, null_modes=modes.to_dict(vectors=True) if vectors else None)
    res_k, modes_k = spectra["k"]
    Z = res_k.right[:, :res_k.null_dim]
    if dense:
        t1 = time.perf_counter()
        kd = stf.k_csr.toarray()
        vth = np.linalg.pinv(kd, rcond=res_k.null_rtol) @ fdot
        r = np.linalg.norm(kd @ vth - fdot) / np.linalg.norm(fdot)
        report["v_th"] = PinvSolve(method="numpy.linalg.pinv (LAPACK)", iterations=0, residual=float(r),
                                   converged=True, wall_time=time.perf_counter() - t1)
    elif res_k.pinv is not None:
        # P_R G P_L fdot with one refinement step, kept by lu_pinv only under the bordered solve's
        # residual bound (LuPinv.pinv_solve); the residual reported is against the part of fdot in range(k)
        vth = res_k.pinv
        Y = res_k.left[:, :res_k.null_dim]
        fnorm = float(np.linalg.norm(fdot))
        r = np.linalg.norm(stf.k_csr @ vth - (fdot - Y @ (Y.T @ fdot))) / fnorm if fnorm > 0 else 0.0
        report["v_th"] = PinvSolve(method="P_R G P_L from the lu_pinv factorisation of k, one refinement step",
                                   iterations=2, residual=float(r), converged=True,
                                   wall_time=float(res_k.timings.get("pinv_solve", 0.0)))
    else:
        Y = res_k.left[:, :res_k.null_dim] if res_k.left is not None else None
        pv = pinv_velocities(stf, fdot, null_vectors=Z, left_null_vectors=Y, comm=comm)
        vth = pv.v
        report["v_th"] = PinvSolve(method=pv.method, iterations=pv.iterations, residual=pv.residual,
                                   converged=pv.converged, wall_time=pv.wall_time)
    report["load_rate"] = eps_rate
    report["measures"] = stability_measures(stf, state, eps_rate, v_th=vth, nontrivial=modes_k.nontrivial)
    report["wall_time"] = time.perf_counter() - t0
    return AnalyzeReport(**report), stf


def null_dim_warnings(rep: dict) -> list[str]:
    """One line for each matrix whose null dimension differs from its MUMPS null-pivot count.

    The count of null pivots is a heuristic (pivoting-based rank detection),
    so a difference is not an error of the singular values; but a reader
    must see it, since one of the two numbers is wrong for this matrix.
    """
    out = []
    for name in ("k", "k_tot"):
        e = rep.get(name) or {}
        if e.get("null_dim_agrees") is False:
            out.append(f"{name}: {e['null_dim']} singular values below {e['null_rtol']:g} sigma_max but "
                       f"{e['null_dim_mumps']} null pivots in MUMPS's factorisation: the null dimension is "
                       "uncertain (compare with --dense, or change -granfail_svd_" + ("k" if name == "k" else "ktot")
                       + "_null_rtol / _mumps_null_rtol)")
    return out


def export_k(stf, path: str, comm) -> None:
    """k in PETSc binary format, written under a temporary name and renamed."""
    from ..linalg import runtime as _petsc
    PETSc = _petsc.PETSc
    tmp = f"{path}.part{os.getpid() if comm.tompi4py().Get_rank() == 0 else ''}"
    tmp = comm.tompi4py().bcast(tmp, root=0)
    viewer = PETSc.Viewer().createBinary(tmp, mode=PETSc.Viewer.Mode.WRITE, comm=comm)
    stf.k.view(viewer)
    viewer.destroy()
    comm.tompi4py().Barrier()
    if comm.tompi4py().Get_rank() == 0:
        os.replace(tmp, path)
        if os.path.exists(tmp + ".info"):
            os.replace(tmp + ".info", path + ".info")
    comm.tompi4py().Barrier()


