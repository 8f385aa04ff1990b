"""The probes of one trigger analysis shared by a group of ranks.

The replay runs on the group's rank 0 alone, and the states it reaches are
sent to the other ranks for the probes; the rest of the analysis (onset,
classification, fits, circuits) is rank 0's too. Replaying on every rank
would also be exact (the kernel is deterministic), but it would run the
same DEM on every core of the group, taking them from whatever else runs
on the machine while the solves are idle, and it relies on every rank
computing bitwise alike (the same binary and CPU kind on every node).

What the ranks share out (``work``, :data:`GROUP_WORK`):

* ``"probes"`` (the default): whole probes. The analysis asks for its
  probes in batches of independent states (Table IV's four, the motion
  followed after a change, the series, the budget;
  :meth:`ProbeGroup.probe_many`), and rank r of R probes the states
  r, r + R, ... of a batch alone, on COMM_SELF, exactly as a serial run
  does; the Probes come back to rank 0. So the report is bitwise that of
  one rank, and R ranks make a batch up to R times faster. Each rank holds
  the factors of its own probe: R times one probe's memory. A probe asked
  for alone (the bisection of the later-change search, whose next state
  depends on the last) is rank 0's.
* ``"solves"``: each probe's solves. Rank 0 sends one state at a time and
  every rank joins its PETSc matrices and SLEPc/MUMPS solves on the group
  communicator, so one probe's factors are spread over the ranks: for
  packings whose factors do not fit one rank's memory. On one machine this
  is slower than one rank (README, "one rank against two"), and the last
  digits of what comes from the solves depend on the ranks.

A state sent is the same bytes on every rank, so every rank takes the same
branch of :func:`~.probe.probe_state` and the same collective calls in it.
Rank 0 keeps a :class:`ProbeGroup` (a context manager) and probes through
it; the other ranks sit in :func:`serve` until it is closed. With
``"solves"``, a probe small enough for LAPACK (:func:`~.probe.uses_solvers`
is False) is done on rank 0 alone, without a message: it has no collective
call; in a sparse probe the ranks agree twice (:class:`_Agreements`): just
before the solves, so that a failure in the local work before them (on any
rank, even on one alone) makes every rank skip them instead of leaving the
others waiting in a collective call, and after the probe. With
``"probes"`` nothing is collective: a helper that fails in a batch answers
with its error instead of its Probes. Either way an exception on any rank
is raised on rank 0 (a :class:`PeerProbeError` naming the rank, for which
:func:`granfail.api.trigger_run` raises AnalysisFailed of kind ``group``
and writes nothing). (An
exception that some ranks raise and others do not inside a distributed
solve cannot be caught this way; the solvers raise alike on every rank
because their checks use replicated data.)
"""
from __future__ import annotations

from ..parallel import POLL, mpi_comm, receive, send_to_helpers
from ..mechanics.pebble import PebbleTracker
from .probe import PROBE_LAPACK_MAX_DOFS, Probe, probe_state, uses_solvers

__all__ = ["ProbeGroup", "PeerProbeError", "serve", "collective", "check_group_work", "spectrum_flags", "GROUP_WORK", "TAG",
           "REPLY_TAG"]

#: message tags of the probe requests and of a batch's answers
TAG = 7201
REPLY_TAG = 7202
#: what the ranks of a group share out (module docstring)
GROUP_WORK = ("probes", "solves")


def spectrum_flags(spectrum, n: int) -> list:
    """One spectrum flag per state of a batch of ``n``: ``spectrum`` is one flag for all, or one per state."""
    flags = list(spectrum) if isinstance(spectrum, (list, tuple)) else [bool(spectrum)] * n
    if len(flags) != n:
        raise ValueError(f"{len(flags)} spectrum flags for {n} states")
    return flags


def check_group_work(work) -> str:
    """``work`` if it is one of :data:`GROUP_WORK`, else ValueError (one line)."""
    if work not in GROUP_WORK:
        raise ValueError(f"group work {work!r}: expected one of {', '.join(GROUP_WORK)}")
    return work


def _one_line(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}: {text}".rstrip(": ")


class PeerProbeError(RuntimeError):
    """Another rank of the group failed in a probe: ``rank``, and ``error``, its one-line message."""

    def __init__(self, rank: int, error: str):
        self.rank, self.error = rank, error
        super().__init__(f"rank {rank} of the group failed in a probe: {error}")

    def __reduce__(self):
        return type(self), (self.rank, self.error)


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


def _probe_together(comm, state, kw, pebbles=None) -> Probe:
    """One sparse probe on every rank of ``comm`` (rank 0 and its helpers
    alike); raises this rank's exception, else the first other rank's as a
    RuntimeError naming it."""
    agree = _Agreements(comm)
    err, pr, told = None, None, False
    try:
        pr = probe_state(state, comm=comm, before_solves=agree.before_solves, pebbles=pebbles, **kw)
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
        raise PeerProbeError(r, m)
    return pr


class ProbeGroup:
    """Rank 0's side of a group whose other ranks are in :func:`serve`."""

    def __init__(self, comm, work: str = "probes"):
        self.comm = mpi_comm(comm)
        if self.comm.Get_rank() != 0:
            raise ValueError("a ProbeGroup is held by rank 0 of its communicator; the others serve()")
        self.work = check_group_work(work)
        self.closed = False
        self.shared = 0  # probes solved together on the group ("solves")
        self.handed_out = 0  # probes made whole by another rank of the group ("probes")
        self.pebbles = PebbleTracker()  # this rank's mechanism counts, each from the last

    def probe(self, state, params, protocol, t_start: float, spectrum: bool = False,
              lapack_max_dofs: int = PROBE_LAPACK_MAX_DOFS, mechanisms: bool = True) -> Probe:
        """One probe: with ``"solves"`` on the whole group (when it has solves), else on rank 0 alone."""
        kw = dict(params=params, protocol=protocol, t_start=t_start, spectrum=spectrum, lapack_max_dofs=lapack_max_dofs,
                  mechanisms=mechanisms)
        if self.work == "probes" or self.comm.Get_size() == 1 or not uses_solvers(state, lapack_max_dofs):
            return probe_state(state, pebbles=self.pebbles, **kw)
        send_to_helpers(self.comm, ("probe", state, kw), TAG)
        pr = _probe_together(self.comm, state, kw, self.pebbles)
        self.shared += 1
        return pr

    def probe_many(self, states: list, params, protocol, t_start: float, spectrum=False,
                   lapack_max_dofs: int = PROBE_LAPACK_MAX_DOFS) -> list:
        """The Probes of independent ``states``, in their order. ``spectrum``:
        one flag for all, or one per state. With ``"probes"`` rank r of R
        probes states r, r + R, ... alone (module docstring); with
        ``"solves"`` they are probed one after the other on the group."""
        flags = spectrum_flags(spectrum, len(states))
        size = self.comm.Get_size()
        if self.work == "solves" or size == 1 or len(states) < 2:
            return [self.probe(s, params, protocol, t_start, spectrum=f, lapack_max_dofs=lapack_max_dofs)
                    for s, f in zip(states, flags)]
        kw = dict(params=params, protocol=protocol, t_start=t_start, lapack_max_dofs=lapack_max_dofs)
        # each rank's share in time order: its mechanism counts are made each from the last
        share = {r: sorted(range(r, len(states), size), key=lambda k: float(states[k].time)) for r in range(size)}
        helpers = [r for r in range(1, size) if share[r]]
        for r in helpers:  # first the helpers' shares, so that they work while rank 0 does its own
            self.comm.send(("batch", [(states[k], flags[k]) for k in share[r]], kw), dest=r, tag=TAG)
        out: list = [None] * len(states)
        mine = None
        try:
            for k in share[0]:
                out[k] = probe_state(states[k], spectrum=flags[k], pebbles=self.pebbles, **kw)
        except Exception as e:  # raised once every helper has answered: each answers exactly once
            mine = e
        theirs = None
        for r in helpers:
            status, payload = receive(self.comm, r, REPLY_TAG)
            if status == "ok":
                for k, pr in zip(share[r], payload):
                    out[k] = pr
            elif theirs is None:
                theirs = PeerProbeError(r, payload)
        if mine is not None:
            raise mine
        if theirs is not None:
            raise theirs
        self.handed_out += sum(len(share[r]) for r in helpers)
        return out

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
    pebbles = PebbleTracker()
    while True:
        msg = receive(comm, 0, TAG, poll)
        if msg[0] == "stop":
            return done
        if msg[0] == "batch":  # whole probes, on this rank alone: the Probes (or the error) go back
            _, items, kw = msg
            try:
                reply = ("ok", [probe_state(state, spectrum=flag, pebbles=pebbles, **kw) for state, flag in items])
            except Exception as e:  # noqa: BLE001 - rank 0 raises it, naming this rank
                reply = ("error", _one_line(e))
            comm.send(reply, dest=0, tag=REPLY_TAG)
            done += len(items)
            continue
        _, state, kw = msg
        try:
            _probe_together(comm, state, kw, pebbles)  # rank 0 keeps the result
        except Exception:  # noqa: BLE001 - rank 0 has been told, through the agreements, and reports it
            pass
        done += 1


def collective(comm, work, group_work: str = "probes"):
    """``work(handle)`` on rank 0 of ``comm`` while its other ranks
    :func:`serve`; work's result on rank 0, None on the others. ``handle``
    is what rank 0 probes with: ``comm`` itself when it is None, of one
    rank, or a :class:`ProbeGroup` already (its other ranks serve
    elsewhere), else a ProbeGroup sharing out ``group_work`` opened for the
    call and closed after it, also when ``work`` raises."""
    check_group_work(group_work)
    if isinstance(comm, ProbeGroup):
        return work(comm)
    comm = mpi_comm(comm)
    if comm is None or comm.Get_size() == 1:
        return work(comm)
    if comm.Get_rank() != 0:
        serve(comm)
        return None
    with ProbeGroup(comm, group_work) as group:
        return work(group)
