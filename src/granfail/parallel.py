"""Groups of MPI ranks that work on one packing together (``granfail ensemble --ranks-per-run R``).

The world communicator is split into groups of R consecutive ranks. In each
group, rank 0 (the *leader*) does everything that touches files or runs the
DEM: it claims seeds, prepares and loads the packings, replays the failure
window and classifies it. The other ranks (the *helpers*) only lend
themselves to the collective part of the trigger analysis, the PETSc
matrices and SLEPc/MUMPS solves of each probe (:mod:`granfail.trigger.group`,
which uses the messages of this module; it sits below the trigger analysis
and the ensemble in the pipeline and imports neither):
the leader sends them the state to probe and they join the solves on the
group communicator. So files have one writer, and a helper never needs the
seed, the run file or the replay.

Waiting is never a spin: OpenMPI's blocking receive, barrier and broadcast
busy-poll, which on a machine with as many cores as ranks would take the
core of the rank that is working (the leader's DEM, or a background job).
Helpers and early finishers therefore test a nonblocking request (or probe
for a message) and sleep between tests (:func:`receive`,
:func:`polite_barrier`); the time lost is at most one polling interval per
message.
"""
from __future__ import annotations

import time

__all__ = ["POLL", "split", "receive", "send_to_helpers", "polite_barrier", "mpi_comm", "start_petsc"]

#: seconds between two tests of a pending message or barrier
POLL = 0.05


def mpi_comm(comm):
    """An mpi4py communicator for an mpi4py or petsc4py one (None stays None)."""
    return comm.tompi4py() if hasattr(comm, "tompi4py") else comm


def split(world, ranks_per_run: int):
    """The group communicator of this rank: ranks ``R g .. R g + R - 1`` of
    ``world`` form group g, ordered as in ``world`` (so world rank 0 leads
    group 0). With R = 1 every rank is its own group: COMM_SELF."""
    from mpi4py import MPI
    if ranks_per_run == 1:
        return MPI.COMM_SELF
    return world.Split(color=world.Get_rank() // ranks_per_run, key=world.Get_rank())


def receive(comm, source: int, tag: int, poll: float = POLL):
    """The next pickled message from ``source``, waiting by probing and
    sleeping (a blocking recv would spin). The sleeps grow from 1 ms to
    ``poll``: messages that come in quick succession (the probes of one
    analysis) wait little, a long wait (a DEM run) costs a wake-up every
    ``poll`` seconds. Once the probe has seen the message the receive
    itself does not wait."""
    nap = min(1e-3, poll)
    while not comm.Iprobe(source=source, tag=tag):
        time.sleep(nap)
        nap = min(2 * nap, poll)
    return comm.recv(source=source, tag=tag)


def send_to_helpers(comm, message, tag: int) -> None:
    """``message`` from rank 0 of ``comm`` to each of its other ranks."""
    for r in range(1, comm.Get_size()):
        comm.send(message, dest=r, tag=tag)


def polite_barrier(comm, poll: float = POLL) -> None:
    """A barrier that sleeps while it waits (MPI_Ibarrier tested every ``poll`` seconds)."""
    if comm is None or comm.Get_size() == 1:
        return
    req = comm.Ibarrier()
    while not req.Test():
        time.sleep(poll)


def start_petsc(group) -> None:
    """Start PETSc on ``group`` (this rank's group communicator) unless it
    is running already: its matrices and solves then live on the group, and
    PETSc's own world (the default communicator of any object, and the
    PetscFinalize at exit) is the group, not all ranks. With one rank per
    run that is COMM_SELF: every rank solves alone, exactly as a serial run."""
    import sys
    if "petsc4py.PETSc" in sys.modules:
        return
    import importlib
    from .linalg import runtime as _petsc
    _petsc.locate()
    import petsc4py
    petsc4py.init(["granfail"], comm=group)
    importlib.import_module("petsc4py.PETSc")
    _petsc.init(["granfail"])  # adopts the running PETSc (and starts SLEPc on it)
