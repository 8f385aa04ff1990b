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
0 alone, without a message: it has no collective call. In a sparse probe
the ranks agree twice (:class:`_Agreements`): just before the solves, so
that a failure in the local work before them (on any rank, even on one
alone) makes every rank skip them instead of leaving the others waiting
in a collective call, and after the probe. An exception on any rank is
raised on rank 0 (a RuntimeError naming the rank, which
:func:`granfail.api.trigger_run` records as the analysis' error). (An
exception that some ranks raise and others do not inside a solve cannot be
caught this way; the solvers raise alike on every rank because their
checks use replicated data.)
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


class _PeerFailed(Exception):
    """Another rank failed before the solves: this one skips them."""


class _Agreements:
    """The two allgathers of one sparse probe, made by every rank exactly
    once each, in order, whatever fails where: A just before the first
    collective call (:func:`~.probe.probe_state`'s ``before_solves``), B
    after the probe. A failure before the solves (local work: the network,
    the hyperstaticity, the velocities) is reported in A and every rank
    skips the solves, so a rank never enters a collective call that another
    rank will not reach; one in the solves is reported in B."""

    def __init__(self, comm):
        self.comm = comm
        self.first = None  # (rank, one-line error) of the first failure seen elsewhere
        self.a_done = False

    def gather(self, mine) -> None:
        for r, m in enumerate(self.comm.allgather(mine)):
            if m is not None and r != self.comm.Get_rank() and self.first is None:
                self.first = (r, m)

    def before_solves(self) -> None:
        self.a_done = True
        self.gather(None)
        if self.first is not None:
            raise _PeerFailed()


def _probe_together(comm, state, kw) -> Probe:
    """One sparse probe on every rank of ``comm`` (rank 0 and its helpers
    alike); raises this rank's exception, else the first other rank's as a
    RuntimeError naming it."""
    agree = _Agreements(comm)
    err, pr, told = None, None, False
    try:
        pr = probe_state(state, comm=comm, before_solves=agree.before_solves, **kw)
    except _PeerFailed:
        pass
    except Exception as e:  # reported to the others below, then raised
        err = e
    if not agree.a_done:  # this rank failed before the solves: A says so
        agree.a_done = True
        agree.gather(None if err is None else _one_line(err))
        told = err is not None
    agree.gather(None if err is None or told else _one_line(err))  # B
    if err is not None:
        raise err
    if agree.first is not None:
        r, m = agree.first
        raise RuntimeError(f"rank {r} of the group failed in a probe: {m}")
    return pr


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
        pr = _probe_together(self.comm, state, kw)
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
        try:
            _probe_together(comm, state, kw)  # rank 0 keeps the result
        except Exception:  # noqa: BLE001 - rank 0 has been told, through the agreements, and reports it
            pass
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
