"""Wall force programs and the paper's protocols: preparation (Sec. II D) and
slow vertical loading until failure (Sec. II E).

Both protocols advance a :class:`~granfail.dem.scene.State` in place through the
compiled :class:`~granfail.dem.kernel.Stepper`, in chunks of one recording
interval, so that Python work (recording, failure detection, progress) costs
a fixed fraction of the run whatever N is.
"""
from __future__ import annotations

import time as _time
from collections import deque
from dataclasses import asdict, dataclass, field


from .contacts import FRICTIONLESS, STICKING, EventLog
from .failure import DetectorState, FailureCriterion, FailureDetector
from .kernel import DAMP_CENTRE_OF_MASS, DAMP_GRAINS, DAMP_NONE, KernelParams, Stepper
from .observables import Series, observables
from ..params import ParameterError, SceneParams, check_int, check_real, check_type, plain_fields
from .scene import BOTTOM, TOP, State, initial_state

__all__ = ["PreparationProtocol", "PreparationReport", "prepare", "FailureCriterion", "LoadingProtocol",
           "LoadResult", "LoadCheckpoint", "LoadProgress", "Interrupted", "LoadInterrupted", "PreparationInterrupted", "load", "loading_kernel_params",
           "switch_friction_on", "loading_force"]


#: stage 1 and stage 2 damping rates (see PreparationProtocol)
COMPRESS_DAMPING_DEFAULT = 1.0
SETTLE_DAMPING_DEFAULT = 0.02


def _positive(name, v, allow_zero=False):
    check_real(name, v, positive=True, allow_zero=allow_zero)


def _boolean(name, v):
    if not isinstance(v, bool):
        raise ParameterError(f"{name}={v!r}: must be true or false")


@dataclass(frozen=True)
class PreparationProtocol:
    """Sec. II D: frictionless, initially separated grains pressed by a constant
    inward force f0 on every wall; a global viscous damping of the centre-of-mass
    motion for ``compress_time`` (stage 1), then a viscous damping of each
    grain's motion for ``settle_time`` (stage 2); then friction is switched on.

    The damping forces are ``-c1 m V`` in stage 1 (V the centre-of-mass
    velocity, applied to every grain of mass m) and ``-c2 m v`` (and the torque
    ``-c2 I omega``) in stage 2; the paper gives neither rate. ``c1 =
    compress_damping_rate`` and ``c2 = settle_damping_rate``; ``damping_rate``,
    if given, is used for both stages instead. The defaults are calibrated to
    the paper's kinetic energies after each stage for N = 16 (Sec. II D; the
    the preparation page of the documentation, docs/method/preparation.md, gives the numbers):

    * ``c1 = 1``: stage 1 must remove the centre-of-mass motion, which the
      contact dashpots cannot; it decays like exp(-c1 t), so after 10 time
      units its energy is below that of the grains without contacts for
      c1 >= 1, which is where the paper says the remaining energy sits. The
      mean after compression is then close to the paper's 6.9e-8; smaller
      rates leave a drifting packing and more energy, larger ones hardly
      change it (the rattlers are not damped by c1).
    * ``c2 = 0.02``: stage 2 should leave the paper's 3.0e-9 on average; the
      rattlers' collisions with their cages alone already take the mean below
      that (about 1.5e-9 even with c2 = 0), so the paper's value cannot be
      reached and c2 is the largest rate at which the mean stays at that
      level; c2 = 1 would leave about 1e-27.
    """

    compress_time: float = 10.0
    settle_time: float = 40.0
    compress_damping_rate: float = COMPRESS_DAMPING_DEFAULT
    settle_damping_rate: float = SETTLE_DAMPING_DEFAULT
    damping_rate: float | None = None
    record_events: bool = False
    #: The walls of a large box need longer than the paper's 10 time units to
    #: reach the grains and jam them (the compression time grows with the box
    #: side). Stage 1 is therefore extended, one time unit at a time, while the
    #: box area still shrinks by more than ``jam_tolerance`` per time unit, up
    #: to ``max_compress_time`` (default ``compress_time * max(1, L / 4)``, so
    #: N = 16 keeps exactly the paper's 10).
    jam_tolerance: float = 1e-4
    max_compress_time: float | None = None

    def __post_init__(self):
        plain_fields(self)
        _positive("compress_time", self.compress_time)
        _positive("settle_time", self.settle_time, allow_zero=True)
        _positive("compress_damping_rate", self.compress_damping_rate, allow_zero=True)
        _positive("settle_damping_rate", self.settle_damping_rate, allow_zero=True)
        if self.damping_rate is not None:
            _positive("damping_rate", self.damping_rate, allow_zero=True)
        _positive("jam_tolerance", self.jam_tolerance)
        _boolean("record_events", self.record_events)
        if self.max_compress_time is not None:
            _positive("max_compress_time", self.max_compress_time)

    def stage_rates(self) -> tuple[float, float]:
        """(c1, c2): the damping rates of stage 1 and stage 2."""
        if self.damping_rate is not None:
            return self.damping_rate, self.damping_rate
        return self.compress_damping_rate, self.settle_damping_rate

    def compression_limit(self, params: SceneParams) -> float:
        if self.max_compress_time is not None:
            return max(self.compress_time, self.max_compress_time)
        return self.compress_time * max(1.0, params.box_length / 4.0)


@dataclass
class PreparationReport:
    """Kinetic energies after each stage (the paper: (6.9 +- 0.1)e-8 and
    (3.0 +- 6.1)e-9 for N = 16) and the packing obtained."""

    ke_after_compression: float
    ke_after_settling: float
    compress_time_used: float
    jammed: bool
    steps: int
    wall_time: float
    box: tuple
    n_contacts: int
    n_wall_contacts: int
    events: EventLog = field(default_factory=EventLog.empty, repr=False)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("events")
        return d


def _constant_walls(f0: float) -> dict:
    return dict(wall_f0=(f0,) * 4, wall_rate=(0.0,) * 4, wall_t_start=(0.0,) * 4, wall_t_smooth=(0.0,) * 4)


def switch_friction_on(state: State) -> None:
    """End of preparation: closed frictionless grain contacts become sticking
    with an unstretched tangential spring (walls stay frictionless)."""
    m = state.contact_status == FRICTIONLESS
    state.contact_status[m] = STICKING
    state.contact_xi[m] = 0.0
    state.contact_ft[m] = 0.0


class Interrupted(Exception):
    """A protocol was asked to stop by its ``interrupt`` callable."""


class PreparationInterrupted(Interrupted):
    """The preparation was stopped; it has no checkpoint (it is rerun whole)."""


def _run_for(stepper: Stepper, kp: KernelParams, nsteps: int, chunk: int, progress=None, interrupt=None):
    logs = []
    left = nsteps
    while left > 0:
        done, ev = stepper.advance(kp, min(chunk, left))
        left -= done
        if len(ev):
            logs.append(ev)
        if progress is not None:
            progress(done)
        if interrupt is not None and interrupt():
            raise PreparationInterrupted("preparation interrupted")
    return EventLog.concatenate(logs)


def _box_area(state: State) -> float:
    lx, ly = state.box_lengths()
    return lx * ly


def prepare(params: SceneParams, protocol: PreparationProtocol = PreparationProtocol(),
            state: State | None = None, progress=None, interrupt=None,
            threads: int = 1) -> tuple[State, PreparationReport]:
    """Prepare a packing (Sec. II D) from ``initial_state(params)``.

    Returns the state (friction switched on, ready for :func:`load`) and a
    :class:`PreparationReport`. ``progress``, if given, is called with the
    number of steps done after each chunk; ``interrupt``, if given, is asked
    after each chunk whether to stop (:class:`PreparationInterrupted`).
    ``threads``: threads of the stepping loop (the packing is bitwise the same
    for any number). A wrong type of ``params``, ``protocol`` or ``state`` is a
    :class:`~granfail.params.ParameterTypeError` (a TypeError) naming it.
    """
    check_type("params", params, SceneParams)
    check_type("protocol", protocol, PreparationProtocol)
    check_int("threads", threads, minimum=1)
    if state is not None:
        check_type("state", state, State)
    t0 = _time.perf_counter()
    state = initial_state(params) if state is None else state
    dt = params.time_step
    base = dict(friction=False, record_events=protocol.record_events, threads=threads, **_constant_walls(params.f0))
    c1, c2 = protocol.stage_rates()
    kp1 = KernelParams.from_scene(params, damping_mode=DAMP_CENTRE_OF_MASS, damping_rate=c1, **base)
    kp2 = kp1.replace(damping_mode=DAMP_GRAINS, damping_rate=c2)
    stepper = Stepper(state, kp1)
    chunk = max(1, int(round(1.0 / dt)))
    n1 = int(round(protocol.compress_time / dt))
    n2 = int(round(protocol.settle_time / dt))
    # stage 1, and its extension while the box still shrinks (judged over the last time unit)
    first = max(0, n1 - chunk)
    ev1 = [_run_for(stepper, kp1, first, chunk, progress, interrupt)]
    area_before = _box_area(state)
    ev1.append(_run_for(stepper, kp1, n1 - first, chunk, progress, interrupt))
    limit = int(round(protocol.compression_limit(params) / dt))
    while True:
        area = _box_area(state)
        jammed = abs(area_before - area) <= protocol.jam_tolerance * area
        if jammed or n1 + chunk > limit:
            break
        area_before = area
        ev1.append(_run_for(stepper, kp1, chunk, chunk, progress, interrupt))
        n1 += chunk
    ke1 = state.kinetic_energy()
    ev2 = _run_for(stepper, kp2, n2, chunk, progress, interrupt)
    ke2 = state.kinetic_energy()
    switch_friction_on(state)
    report = PreparationReport(
        ke_after_compression=ke1, ke_after_settling=ke2, compress_time_used=n1 * dt, jammed=bool(jammed),
        steps=n1 + n2,
        wall_time=_time.perf_counter() - t0, box=state.box_lengths(),
        n_contacts=int(state.contact_i.size), n_wall_contacts=int(state.wall_contact_grain.size),
        events=EventLog.concatenate(ev1 + [ev2]))
    return state, report


@dataclass(frozen=True)
class LoadingProtocol:
    """Sec. II E: vertical wall force f0 + eps t (Eq. 6), with a parabolic start
    of ``smooth_time`` so the force is continuously differentiable; horizontal
    walls stay at f0. ``rate=None`` means eps = 1.28e-3 L (the paper's value for
    N = 16, scaled with the box side). Loading stops ``tail`` after a detected
    failure (if ``stop_at_failure``) or at ``t_max`` (loading time)."""

    rate: float | None = None
    smooth_time: float = 10.0
    t_max: float = 5000.0
    tail: float = 5.0
    stop_at_failure: bool = True
    record_interval: float = 0.05
    snapshot_interval: float = 100.0
    # the states of the last 20 time units before the failure is confirmed, one per time unit: the
    # trigger analysis replays from the last of them before its window (the fine series from 4
    # before the failure, an onset up to the creep try's gap earlier, the confirmation up to 5
    # after), instead of from the last periodic snapshot, up to snapshot_interval earlier
    pre_failure_interval: float = 1.0
    pre_failure_snapshots: int = 20
    record_events: bool = True
    failure: FailureCriterion = field(default_factory=FailureCriterion)

    def __post_init__(self):
        plain_fields(self)
        if self.rate is not None:
            _positive("rate", self.rate, allow_zero=True)
        _positive("smooth_time", self.smooth_time, allow_zero=True)
        _positive("t_max", self.t_max)
        _positive("tail", self.tail, allow_zero=True)
        _positive("record_interval", self.record_interval)
        _positive("snapshot_interval", self.snapshot_interval)
        _positive("pre_failure_interval", self.pre_failure_interval)
        check_int("pre_failure_snapshots", self.pre_failure_snapshots, minimum=0)
        _boolean("stop_at_failure", self.stop_at_failure)
        _boolean("record_events", self.record_events)
        if not isinstance(self.failure, FailureCriterion):
            raise ParameterError(f"failure={self.failure!r}: must be a FailureCriterion")

    def loading_rate(self, params: SceneParams) -> float:
        return 1.28e-3 * params.box_length if self.rate is None else self.rate

    def to_dict(self) -> dict:
        return asdict(self)


def loading_kernel_params(params: SceneParams, protocol: LoadingProtocol, t_start: float) -> KernelParams:
    """Kernel parameters of the loading stage that starts at time ``t_start``."""
    eps = protocol.loading_rate(params)
    rates = [0.0] * 4
    rates[BOTTOM] = rates[TOP] = eps
    return KernelParams.from_scene(
        params, friction=True, record_events=protocol.record_events, damping_mode=DAMP_NONE,
        wall_f0=(params.f0,) * 4, wall_rate=tuple(rates), wall_t_start=(t_start,) * 4,
        wall_t_smooth=(protocol.smooth_time,) * 4)


@dataclass
class LoadResult:
    """What :func:`load` returns: the final state, the series, the events and
    the failure (``failure_time`` is loading time, None if none detected).
    ``snapshots`` lists (label, time, State): the States themselves when the
    run had no recorder, None when they went to the run file. A resumed load
    returns the series and events from the resume point on; ``steps`` counts
    the loading steps since the loading start either way."""

    state: State
    series: dict
    events: EventLog
    failure_detected: bool
    failure_time: float | None
    failure_R: float | None
    t_start: float
    steps: int
    wall_time: float
    stopped_because: str
    snapshots: list = field(default_factory=list, repr=False)


@dataclass
class LoadCheckpoint:
    """Everything the outcome of a loading run depends on, at one sample time.

    ``state`` (the dynamics), ``detector`` (the failure detector's memory),
    ``ring`` (the states kept for the pre-failure snapshots), ``stop_step``
    (when the run will stop: the end of the tail once failure is detected)
    and ``stopped_because`` (the reason that goes with it). Passing it as
    ``load(ck.state, ..., resume=ck)`` continues exactly as the uninterrupted
    run would have.
    """

    state: State
    t_start: float
    reference_box: tuple
    detector: DetectorState
    ring: list
    stop_step: int
    stopped_because: str


@dataclass(frozen=True)
class LoadProgress:
    """What a ``progress`` callback of :func:`load` receives after each chunk."""

    time: float            # loading time
    R: float               # (f - f0) / f0 now
    ekin: float
    events: int            # status changes so far in this call
    failure_time: float | None
    stop_time: float       # loading time at which the run will stop (t_max, or failure + tail)


class LoadInterrupted(Interrupted):
    """Raised by :func:`load` when its ``interrupt`` callable asked it to stop;
    ``checkpoint`` (also handed to the recorder) resumes the run exactly."""

    def __init__(self, checkpoint: LoadCheckpoint):
        super().__init__(f"loading interrupted at loading time {checkpoint.state.time - checkpoint.t_start:.6g}")
        self.checkpoint = checkpoint


def loading_force(params: SceneParams, protocol: LoadingProtocol, t_loading: float) -> float:
    """The vertical wall force f(t) of Eq. 6 with the parabolic start."""
    return params.f0 + protocol.loading_rate(params) * _ramp(t_loading, protocol.smooth_time)


def load(state: State, params: SceneParams, protocol: LoadingProtocol = LoadingProtocol(),
         recorder=None, progress=None, t_start: float | None = None, resume: LoadCheckpoint | None = None,
         interrupt=None, threads: int = 1) -> LoadResult:
    """Load a prepared packing (Sec. II E) until failure plus ``tail``, or ``t_max``.

    ``state`` is advanced in place. ``recorder`` (a
    :class:`~granfail.io.recording.RunWriter`) receives the series, the events,
    the snapshots and, every ``snapshot_interval``, a :class:`LoadCheckpoint`;
    without one they are kept in memory only. ``t_start`` is the time loading
    began (default: now), which a restart from a plain snapshot passes on so
    the force program continues where it was; ``resume`` continues from a
    checkpoint instead (``state`` must be its state), failure detector
    included. ``progress`` is called with a :class:`LoadProgress` after each
    chunk. ``interrupt``, a callable, is asked after each chunk whether to
    stop: then a checkpoint is written and :class:`LoadInterrupted` raised.
    ``threads``: threads of the stepping loop (the run is bitwise the same for
    any number). A wrong type of ``state``, ``params`` or ``protocol`` is a
    :class:`~granfail.params.ParameterTypeError` (a TypeError) naming it.
    """
    check_type("state", state, State)
    check_type("params", params, SceneParams)
    check_type("protocol", protocol, LoadingProtocol)
    check_int("threads", threads, minimum=1)
    t_wall = _time.perf_counter()
    dt = params.time_step
    if resume is not None:
        if resume.state is not state:
            raise ValueError("load(resume=ck) must be given ck.state as the state")
        t_start = resume.t_start
    t0 = state.time if t_start is None else float(t_start)
    kp = loading_kernel_params(params, protocol, t0).replace(threads=threads)
    stepper = Stepper(state, kp)
    rec_every = max(1, int(round(protocol.record_interval / dt)))
    snap_every = max(rec_every, int(round(protocol.snapshot_interval / dt / rec_every)) * rec_every)
    ring_every = max(rec_every, int(round(protocol.pre_failure_interval / dt / rec_every)) * rec_every)
    step0 = int(round(t0 / dt))
    last_step = step0 + int(round(protocol.t_max / dt))
    series = Series()
    if resume is not None:
        ref = tuple(resume.reference_box)
    elif recorder is not None and recorder.reference_box is not None:
        ref = recorder.reference_box
    else:
        ref = state.box_lengths()
    if recorder is not None and recorder.reference_box is None:
        recorder.set_reference(t0, ref)
    detector = FailureDetector(protocol.failure, rec_every * dt, resume.detector if resume else None)
    ring = deque((s.copy() for s in (resume.ring if resume else ())), maxlen=protocol.pre_failure_snapshots)
    logs, snapshots = [], []
    stop_step, why = (resume.stop_step, resume.stopped_because) if resume else (last_step, "t_max reached")
    n_events = 0

    def sample():
        obs = observables(state, params, kp, t0, ref)
        series.append(obs)
        if recorder is not None:
            recorder.append_series(obs)
        return obs

    def keep(label, st):
        # on disk with a recorder; in memory (the result's snapshots) without
        if recorder is not None:
            recorder.write_snapshot(st, label, t_start=t0)
            snapshots.append((label, st.time, None))
        else:
            snapshots.append((label, st.time, st.copy()))

    def checkpoint():
        return LoadCheckpoint(state=state.copy(), t_start=t0, reference_box=tuple(ref),
                              detector=detector.snapshot(), ring=[s.copy() for s in ring],
                              stop_step=stop_step, stopped_because=why)

    if resume is None and state.step == step0:
        sample()
        keep("start", state)
    while state.step < stop_step:
        # chunks end on the recording grid counted from the loading start, so a
        # run restarted from a snapshot samples at the same times
        nxt = min(stop_step, step0 + ((state.step - step0) // rec_every + 1) * rec_every)
        done, ev = stepper.advance(kp, nxt - state.step)
        if len(ev):
            logs.append(ev)
            n_events += len(ev)
            if recorder is not None:
                recorder.append_events(ev)
        if state.step != nxt:
            continue  # stopped early to drain a full event buffer
        obs = sample()
        k = state.step - step0
        if k % ring_every == 0 and ring.maxlen:
            ring.append(state.copy())
        if k % snap_every == 0:
            keep("periodic", state)
        already = detector.failure_time is not None
        if detector.update(obs["time"], obs["ekin"], obs["eps_d"]) and not already:
            tf = detector.failure_time
            if protocol.stop_at_failure:
                # the tail counts from the failure time, not from its confirmation
                stop_step = min(last_step, max(state.step, step0 + int(round((tf + protocol.tail) / dt))))
                why = "failure detected, tail done"
            else:
                why = "failure detected, t_max reached"
            for s in ring:  # the states just before failure, for the stiffness analysis
                if s.time - t0 <= tf + 1e-12:
                    keep("pre_failure", s)
        # a checkpoint after the sample is fully processed, so that resuming
        # from it repeats nothing and misses nothing
        if recorder is not None and k % snap_every == 0 and state.step < stop_step:
            recorder.checkpoint(checkpoint())
        if progress is not None:
            progress(LoadProgress(time=obs["time"], R=obs["R"], ekin=obs["ekin"], events=n_events,
                                  failure_time=detector.failure_time, stop_time=(stop_step - step0) * dt))
        if interrupt is not None and state.step < stop_step and interrupt():
            ck = checkpoint()
            if recorder is not None:
                recorder.checkpoint(ck)
            raise LoadInterrupted(ck)
    keep("final", state)
    tf = detector.failure_time
    R = None if tf is None else (loading_force(params, protocol, tf) - params.f0) / params.f0
    events = EventLog.concatenate(logs)
    result = LoadResult(state=state, series=series.as_arrays(), events=events,
                        failure_detected=tf is not None, failure_time=tf, failure_R=R, t_start=t0,
                        steps=state.step - step0, wall_time=_time.perf_counter() - t_wall, stopped_because=why,
                        snapshots=snapshots)
    if recorder is not None:
        recorder.write_failure(result)
    return result


def _ramp(s: float, ts: float) -> float:
    if s <= 0:
        return 0.0
    if s < ts:
        return 0.5 * s * s / ts
    return s - 0.5 * ts
