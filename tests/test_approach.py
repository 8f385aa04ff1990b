"""The measures along the loading (granfail.trigger.approach): the choice of snapshots, and each
measure of one DEM state against an independent computation of it."""
import numpy as np
import pytest

from granfail.dem.contacts import OPEN, SLIDING_POS, contact_network
from granfail.dem.protocols import LoadingProtocol, load, prepare
from granfail.mechanics import stability as st
from granfail.mechanics.modes import trivial_motions
from granfail.mechanics.stiffness import assemble_coo, dof_map
from granfail.params import SceneParams
from granfail.spectrum import dense_singular_triplets
from granfail.trigger.approach import ApproachPoint, ApproachSeries, approach_points, measure_state
from granfail.trigger.options import TriggerOptions
from granfail.trigger.probe import probe_state
from granfail.params import ParameterError


def test_points_keep_the_start_and_the_last_before_the_trigger():
    times = np.array([-5.0, 0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 51.0, 52.0, 53.0, 60.0])
    assert approach_points(times, 52.5, 20) == [1, 2, 3, 4, 5, 6, 7, 8, 9]   # to t_trigger + 1, none before 0
    for m in range(2, 9):
        pick = approach_points(times, 52.5, m)
        assert len(pick) <= m and pick[0] == 1 and 8 in pick, (m, pick)
        assert pick == sorted(set(pick))
    # snapshots stored out of time order, one time twice: measured in time order, once
    shuffled = np.array([0.0, 50.0, 10.0, 52.0, 30.0, 10.0, -1.0])
    assert approach_points(shuffled, 51.0, 20) == [0, 2, 4, 1, 3]
    assert approach_points(shuffled, 51.0, 3) == [0, 1, 3]   # the start, the last before, the last
    with pytest.raises(ValueError, match="at least 2"):
        approach_points(times, 52.5, 1)
    for bad in (1, -1, 2.5):
        with pytest.raises(ParameterError):
            TriggerOptions(approach_points=bad)


def test_summary_of_a_constructed_series():
    pts = [ApproachPoint(t=0.0, hill_negative=0, d2w_vth=10.0, compliance=0.01, avalanche_max_size=0),
           ApproachPoint(t=40.0, hill_negative=3, d2w_vth=2.0, compliance=0.05, avalanche_max_size=7,
                         avalanche_max_extent=2.5),
           ApproachPoint(t=80.0, hill_negative=9, d2w_vth=0.5, compliance=0.2, avalanche_max_size=30,
                         avalanche_max_extent=4.0),
           ApproachPoint(t=101.0, hill_negative=50, d2w_vth=-1.0, compliance=9.0, avalanche_max_size=900,
                         avalanche_max_extent=40.0)]   # after the trigger: not in the summary
    s = ApproachSeries(points=pts, t_trigger=100.0).summary()
    assert s["approach_points"] == 4
    assert s["approach_hill_lost"] == pytest.approx(0.4)
    assert s["approach_hill_negative"] == 9
    assert s["approach_d2w_ratio"] == pytest.approx(0.05)
    assert s["approach_compliance_ratio"] == pytest.approx(20.0)
    assert s["approach_avalanche_max_size"] == 30 and s["approach_avalanche_max_extent"] == pytest.approx(4.0)
    never = ApproachSeries(points=pts[:1], t_trigger=100.0).summary()
    assert never["approach_hill_lost"] is None and never["approach_d2w_ratio"] == pytest.approx(1.0)


@pytest.fixture(scope="module")
def loaded_state():
    """An N = 32 packing loaded to t = 40, every third contact made sliding (a nonsymmetric k, and
    directions of negative second-order work)."""
    params = SceneParams(n=32, seed=3)
    state, _ = prepare(params)
    res = load(state, params, LoadingProtocol(t_max=40.0, stop_at_failure=False))
    s = res.state.copy()
    law = params.contact
    for a in range(0, s.contact_i.size, 3):
        if s.contact_status[a] != OPEN:
            s.contact_status[a] = SLIDING_POS
            s.contact_ft[a] = law.mu * s.contact_fn[a]
            s.contact_xi[a] = -s.contact_ft[a] / law.kt
    return s, params, res.t_start


def test_one_state_against_the_probe_and_the_eigenvalues(loaded_state):
    state, params, t_start = loaded_state
    proto = LoadingProtocol()
    eps = proto.loading_rate(params)
    pt = measure_state(state, params, eps)
    assert pt.ok and pt.n_sliding > 0
    # the path second-order work and the compliance: the probe's own v_th and arithmetic
    pr = probe_state(state, params, proto, t_start, spectrum=True)
    assert pt.d2w_vth == pytest.approx(pr.vthktotvth_over_vthvth, rel=1e-8)
    assert pt.compliance == pytest.approx(pr.compliance, rel=1e-8)
    # Sylvester's count against LAPACK's eigenvalues of sym(k_tot) on the admissible subspace
    net = contact_network(state)
    dofs = dof_map(net)
    k, kg = assemble_coo(net, params.contact, dofs)
    r = dense_singular_triplets(k.toarray(), 6)
    h = st.hill_spectrum((k + kg).tocsr(), remove=[trivial_motions(net, dofs), r.right[:, :r.null_dim]],
                         method="dense")
    assert pt.hill_negative == h.n_negative_total and h.complete
    assert pt.hill_negative > 0     # the case tests a count, not only its absence
    assert pt.null_dim == r.null_dim
