"""The threaded DEM kernel: a run is bitwise the same for any number of threads.

Each grain sums its pair forces in the order of the serial loop (dem/_dem_threads.c), so
positions, velocities, springs, statuses, the event log and every recorded series must agree
to the last bit, not to a tolerance, between 1, 2 and 3 threads (3 on a 2-core machine: more
threads than cores, other block boundaries).

Each run is a subprocess with ``OMP_WAIT_POLICY=PASSIVE``: a test machine may have fewer free
cores than threads, and OpenMP threads that spin at each step's barriers would then take the
core from the thread they wait for.
"""
import os
import subprocess
import sys

import numpy as np
import pytest

from granfail.api import check_threads
from granfail.dem.kernel import openmp_kernel
from granfail.params import ParameterError

STATE = ("pos", "vel", "theta", "omega", "force", "torque", "wall_pos", "wall_vel", "wall_force",
         "contact_i", "contact_j", "contact_xi", "contact_status", "contact_fn", "contact_ft",
         "wall_contact_grain", "wall_contact_status", "wall_contact_fn")
EVENTS = ("step", "time", "i", "j", "old", "new")

RUN = """
import sys, numpy as np
from granfail.dem.protocols import LoadingProtocol, load, prepare
from granfail.params import SceneParams
out, threads, n, t_max = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
params = SceneParams(n=n, seed=3)
state, prep = prepare(params, threads=threads)
r = load(state, params, LoadingProtocol() if t_max <= 0 else LoadingProtocol(t_max=t_max), threads=threads)
arrays = {f"state_{k}": getattr(r.state, k) for k in sys.argv[5].split(",")}
arrays.update({f"events_{k}": getattr(r.events, k) for k in sys.argv[6].split(",")})
arrays.update({f"series_{k}": np.asarray(v) for k, v in r.series.items()})
prep = prep.to_dict()
prep.pop("wall_time", None)
arrays["other"] = np.array(repr((sorted(prep.items()), r.state.step, r.state.time, r.failure_time,
                                 r.stopped_because)))
np.savez(out, **arrays)
"""


def _run(tmp_path, threads: int, n: int, t_max: float) -> dict:
    out = tmp_path / f"t{threads}.npz"
    env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE")
    subprocess.run([sys.executable, "-c", RUN, str(out), str(threads), str(n), str(t_max), ",".join(STATE),
                    ",".join(EVENTS)], check=True, env=env, timeout=1800)
    with np.load(out) as z:
        return {k: z[k] for k in z.files}


def _assert_bitwise(ref: dict, other: dict, threads: int):
    assert ref.keys() == other.keys(), threads
    for k in ref:
        a, b = ref[k], other[k]
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), (threads, k)


def test_the_kernel_is_built_with_openmp():
    # without it, threads > 1 would be refused and the tests below would compare the serial loop with itself
    assert openmp_kernel()


@pytest.mark.parametrize("bad", [0, -2, 1.5, "2", True])
def test_a_bad_thread_count_is_refused(bad):
    with pytest.raises(ParameterError, match="threads"):
        check_threads(bad)


def test_threads_give_the_serial_trajectory_bit_for_bit(tmp_path):
    """Preparation and 30 time units of loading of N = 256 (about 360000 steps, with status
    changes): every array, event and series sample equal for 1, 2 and 3 threads."""
    ref = _run(tmp_path, 1, 256, 30.0)
    assert ref["events_step"].size > 50        # the comparison covers status changes
    for threads in (2, 3):
        _assert_bitwise(ref, _run(tmp_path, threads, 256, 30.0), threads)


def test_the_comparison_sees_one_bit(tmp_path):
    """Negative control: the comparison fails when one velocity of the final state differs
    from the reference in its last bit."""
    ref = _run(tmp_path, 1, 64, 10.0)
    other = dict(ref)
    other["state_vel"] = ref["state_vel"].copy()
    other["state_vel"].flat[0] = np.nextafter(other["state_vel"].flat[0], np.inf)
    with pytest.raises(AssertionError):
        _assert_bitwise(ref, other, 1)


@pytest.mark.slow
def test_a_whole_run_to_failure_is_the_same_with_1_2_and_3_threads(tmp_path):
    ref = _run(tmp_path, 1, 256, 0.0)
    assert "failure detected" in str(ref["other"])
    for threads in (2, 3):
        _assert_bitwise(ref, _run(tmp_path, threads, 256, 0.0), threads)
