"""The probes of one trigger analysis shared by a group of ranks.

The replay runs on the group's rank 0 alone, and the states it reaches are
sent to the other ranks for the probes that need PETSc/SLEPc; the rest of
the analysis (onset, classification, fits, circuits) is rank 0's too.
Replaying on every rank would also be exact (the kernel is deterministic),
but it would run the same DEM on every core of the group, taking them from
whatever else runs on the machine while the solves are idle, and it
relies on every rank computing bitwise alike (the same binary and CPU
kind on every node). A state sent is the same bytes on every rank, so
every rank takes the same branch of :func:`~.probe.probe_state` and the
same collective calls in it.

Rank 0 keeps a :class:`ProbeGroup` (a context manager) and probes through
it; the other ranks sit in :func:`serve` until it is closed. A probe small
enough for LAPACK (:func:`~.probe.uses_solvers` is False) is done on rank
0 alone, without a message: it has no collective call. A sparse probe
ends with the ranks agreeing on its outcome (one allgather), so that an
exception on any rank is raised on rank 0 (a RuntimeError naming the rank,
which :func:`granfail.api.trigger_run` records as the analysis' error) and
never leaves the others waiting in a collective call. (An exception that
some ranks raise and others do not, inside a solve, cannot be caught this
way; the solvers raise alike on every rank because their checks use
replicated data.)
"""
from __future__ import annotations

from ..groups import POLL, mpi_comm, receive, send_to_helpers
from .probe import DENSE_LIMIT, Probe, probe_state, uses_solvers

__all__ = ["ProbeGroup", "serve", "collective", "TAG"]

#: message tag of the probe requests
TAG = 7201


def _one_line(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}: {text}".rstrip(": ")


class ProbeGroup:
    """Rank 0's side of a group whose other ranks are in :func:`serve`."""

    def __init__(self, comm):
        self.comm = mpi_comm(comm)
        if self.comm.Get_rank() != 0:
            raise ValueError("a ProbeGroup is held by rank 0 of its communicator; the others serve()")
        self.closed = False
        self.shared = 0  # probes solved on the group

    def probe(self, state, params, protocol, t_start: float, spectrum: bool = False,
              dense_limit: int = DENSE_LIMIT) -> Probe:
        kw = dict(params=params, protocol=protocol, t_start=t_start, spectrum=spectrum, dense_limit=dense_limit)
        if self.comm.Get_size() == 1 or not uses_solvers(state, dense_limit):
            return probe_state(state, **kw)
        send_to_helpers(self.comm, ("probe", state, kw), TAG)
        err, pr = None, None
        try:
            pr = probe_state(state, comm=self.comm, **kw)
        except Exception as e:  # raised after the others know, below
            err = e
        errors = self.comm.allgather(None if err is None else _one_line(err))
        if err is not None:
            raise err
        bad = [(r, m) for r, m in enumerate(errors) if m is not None]
        if bad:
            raise RuntimeError(f"rank {bad[0][0]} of the group failed in a probe: {bad[0][1]}")
        self.shared += 1
        return pr

    def close(self) -> None:
        """Release the other ranks from :func:`serve` (once)."""
        if not self.closed:
            self.closed = True
            send_to_helpers(self.comm, ("stop",), TAG)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def serve(comm, poll: float = POLL) -> int:
    """On a rank other than 0 of ``comm``: join rank 0's sparse probes until
    its :class:`ProbeGroup` is closed; the number of probes joined."""
    comm = mpi_comm(comm)
    done = 0
    while True:
        msg = receive(comm, 0, TAG, poll)
        if msg[0] == "stop":
            return done
        _, state, kw = msg
        err = None
        try:
            probe_state(state, comm=comm, **kw)  # rank 0 keeps the result
        except Exception as e:  # reported to rank 0 through the agreement
            err = _one_line(e)
        comm.allgather(err)
        done += 1


def collective(comm, work):
    """``work(handle)`` on rank 0 of ``comm`` while its other ranks
    :func:`serve`; work's result on rank 0, None on the others. ``handle``
    is what rank 0 probes with: ``comm`` itself when it is None, of one
    rank, or a :class:`ProbeGroup` already (its other ranks serve
    elsewhere), else a ProbeGroup opened for the call and closed after it,
    also when ``work`` raises."""
    if isinstance(comm, ProbeGroup):
        return work(comm)
    comm = mpi_comm(comm)
    if comm is None or comm.Get_size() == 1:
        return work(comm)
    if comm.Get_rank() != 0:
        serve(comm)
        return None
    with ProbeGroup(comm) as group:
        return work(group)
