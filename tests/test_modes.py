"""Null-mode classification, pseudoinverse velocities and stability measures (granfail.mechanics.modes).

Tolerances are bounds, not measured values: the null vectors come from
LAPACK (granfail.spectrum.dense_singular_triplets), whose null subspace is
within the sin-theta bound B3 of the granfail.spectrum docstring of the exact
one (:func:`null_bound`); a product of m terms is exact up to
``m eps sum|terms|`` (the standard dot-product bound, :func:`dot_bound`);
the pseudoinverse solution is compared through the bound of
:func:`pinv_bound`.
"""
from functools import lru_cache

import numpy as np
import pytest
import scipy.sparse as sp

from granfail.dem.contacts import FRICTIONLESS, SLIDING_POS, STICKING, ContactNetwork, contact_network
from granfail.dem.kernel import DAMP_CENTRE_OF_MASS, DAMP_GRAINS, KernelParams, Stepper
from granfail.mechanics.modes import (PinvError, classify_null_modes, load_rate_vector, pinv_velocities,
                            stability_measures, trivial_motions, velocity_vector)
from granfail.params import ContactLaw, SceneParams
from granfail.dem.protocols import LoadingProtocol, load, prepare
from granfail.dem.scene import BOTTOM, LEFT, RIGHT, TOP, initial_state
from granfail.spectrum import NULL_RTOL, dense_singular_triplets, smallest_singular_triplets
from granfail.mechanics.stiffness import assemble, assemble_coo, dof_map, hyperstaticity


def square_lattice(nx=4, ny=4, r=0.1, overlap=1e-4, kn=1600.0, status=STICKING):
    """nx x ny equal disks on a square grid, each overlapping its neighbours and the
    walls by ``overlap`` (so every normal force is kn * overlap and the packing is in
    equilibrium), grain contacts with ``status``, frictionless walls (Fig. 5)."""
    step = 2 * r - overlap
    x0 = r - overlap
    idx = np.arange(nx * ny).reshape(ny, nx)
    pos = np.stack([x0 + step * (idx % nx).ravel(), x0 + step * (idx // nx).ravel()], axis=1)
    pairs = [(idx[a, b], idx[a, b + 1]) for a in range(ny) for b in range(nx - 1)]
    pairs += [(idx[a, b], idx[a + 1, b]) for a in range(ny - 1) for b in range(nx)]
    pairs = sorted(pairs)
    wg, ww = [], []
    for g in range(nx * ny):
        col, row = g % nx, g // nx
        for cond, w in ((col == 0, LEFT), (col == nx - 1, RIGHT), (row == 0, BOTTOM), (row == ny - 1, TOP)):
            if cond:
                wg.append(g)
                ww.append(w)
    m = len(pairs)
    return ContactNetwork(
        pos=pos, radius=np.full(nx * ny, r),
        wall_pos=np.array([0.0, x0 + step * (nx - 1) + r - overlap, 0.0, x0 + step * (ny - 1) + r - overlap]),
        i=np.array([p[0] for p in pairs]), j=np.array([p[1] for p in pairs]), status=np.full(m, status, np.int8),
        fn=np.full(m, kn * overlap), ft=np.zeros(m), wall_grain=np.array(wg), wall_id=np.array(ww),
        wall_fn=np.full(len(wg), kn * overlap))


def _dense_null(k):
    r = dense_singular_triplets(k.toarray(), 6)
    return r, r.right[:, :r.null_dim]


EPS = np.finfo(float).eps


def null_bound(k, r):
    """B3 (granfail.spectrum) for the null group of the dense result r of k: the largest sine between
    the computed and the exact null spaces, plus ``n eps`` for the rounding of what is derived from them
    (orthonormalisation, projections)."""
    kd = k.toarray() if hasattr(k, "toarray") else np.asarray(k)
    n, d = kd.shape[0], r.null_dim
    fl = n * EPS * r.sigma_max
    V, U, s = r.right[:, :d], r.left[:, :d], r.values[:d]
    r1 = np.linalg.norm(kd @ V - U * s, axis=0) + fl
    r2 = np.linalg.norm(kd.T @ U - V * s, axis=0) + fl
    delta = r.values[d] - s.max() - fl     # LAPACK's first nonzero value, itself accurate to fl
    return float(np.sqrt(np.sum(r1 ** 2 + r2 ** 2)) / delta) + n * EPS


def dot_bound(A, x):
    """Entrywise bound on the rounding of A @ x (sparse or dense): (m + 1) eps (|A| |x|), m the largest
    number of terms in a row; the + 1 covers the rounding of the entries of A themselves."""
    A = sp.csr_matrix(A)
    m = int(np.diff(A.indptr).max()) if A.nnz else 0
    return (m + 1) * EPS * (abs(A) @ np.abs(x))


def pinv_bound(kd, v, ref, f, Z, Y, sigma_d):
    """|v - ref| for two approximations of k^+ f: both are (nearly) in the row space of k, where
    ``|x| <= |k x| / sigma_d`` (sigma_d the smallest nonzero singular value), and k x - P f with
    ``P f = f - Y Y^T f`` is each one's own residual; their null parts are added as they are."""
    pf = f - Y @ (Y.T @ f)
    res_v, res_ref = np.linalg.norm(kd @ v - pf), np.linalg.norm(kd @ ref - pf)
    null = np.linalg.norm(Z.T @ v) + np.linalg.norm(Z.T @ ref)
    return (res_v + res_ref) / sigma_d + null + kd.shape[0] * EPS * np.linalg.norm(ref)


def test_square_lattice_rotation_mechanism_is_rotational():
    law = ContactLaw()
    net = square_lattice()
    dofs = dof_map(net)
    k, _ = assemble_coo(net, law, dofs)
    r, Z = _dense_null(k)
    assert r.null_dim == 3
    modes = classify_null_modes(Z, net, dofs)
    assert modes.counts == {"trivial": 2, "rotational": 1, "nontrivial": 0, "total": 3}
    rot = modes.rotational[:, 0]
    tol = null_bound(k, r)
    # Fig. 5: only r theta moves, with equal magnitude and alternating sign (a checkerboard)
    assert np.abs(np.delete(rot, dofs.rotational())).max() <= tol
    spins = rot[dofs.rotational()].reshape(4, 4)
    assert np.allclose(np.abs(spins), 0.25, rtol=0, atol=tol)
    assert np.all(spins[:, :-1] * spins[:, 1:] < 0) and np.all(spins[:-1, :] * spins[1:, :] < 0)
    # the count of Eqs. 12-14 misses it, the numerical solution space does not (convention C5, docs/method/conventions.md)
    h = hyperstaticity(net, dofs, law)
    assert h.extra_mechanisms == 1


def test_classification_is_by_subspace_not_by_vector():
    net = square_lattice()
    dofs = dof_map(net)
    k, _ = assemble_coo(net, ContactLaw(), dofs)
    r, Z = _dense_null(k)
    rng = np.random.Generator(np.random.PCG64(7))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    mixed = Z @ q                      # every vector now mixes translations and the rotation
    assert np.all(np.abs(mixed[dofs.rotational()]).max(axis=0) > 1e-3)
    assert np.all(np.abs(np.delete(mixed, dofs.rotational(), axis=0)).max(axis=0) > 1e-3)
    modes = classify_null_modes(list(mixed.T), net, dofs)
    assert modes.counts["trivial"] == 2 and modes.counts["rotational"] == 1
    T = trivial_motions(net, dofs)
    # the trivial basis found is the span of the two translations
    sines = np.linalg.svd(modes.trivial - T[:, :2] @ (T[:, :2].T @ modes.trivial), compute_uv=False)
    assert sines.max() <= null_bound(k, r)


def test_translation_moves_the_walls_with_the_grains():
    net = square_lattice()
    dofs = dof_map(net)
    T = trivial_motions(net, dofs)
    k, kg = assemble_coo(net, ContactLaw(), dofs)
    assert T.shape[1] == 2                   # all grain contacts sticking: no free spin
    # exactly null: what is left is the rounding of the entries and of the product
    assert np.all(np.abs(k @ T) <= dot_bound(k, T))
    assert np.all(np.abs(kg @ T) <= dot_bound(kg, T))
    slot = dofs.wall_slot
    assert T[slot[LEFT], 0] == T[slot[RIGHT], 0] == T[0, 0] and T[slot[TOP], 0] == 0
    assert T[slot[BOTTOM], 1] == T[slot[TOP], 1] == T[1, 1] and T[slot[LEFT], 1] == 0


def test_free_spins_are_trivial():
    # frictionless grain contacts: every grain spins freely; no rotational class is left
    net = square_lattice(status=FRICTIONLESS)
    dofs = dof_map(net)
    k, _ = assemble_coo(net, ContactLaw(), dofs)
    r, Z = _dense_null(k)
    modes = classify_null_modes(Z, net, dofs)
    assert modes.counts["trivial"] == 2 + 16
    assert modes.counts["rotational"] == 0
    assert modes.counts["total"] == r.null_dim


def test_nearly_singular_is_not_null():
    # kt = 1e-6 kn makes the shear modes of the lattice soft: sigma_min / sigma_max ~ 1e-7
    law = ContactLaw(kt=1600.0e-6)
    net = square_lattice()
    stf = assemble(net, law)
    dense = dense_singular_triplets(stf.k_csr.toarray(), 6)
    smallest = dense.values[dense.null_dim] / dense.sigma_max
    assert 1e-8 < smallest < 1e-6
    assert dense.null_dim == 3
    sparse = smallest_singular_triplets(stf.k, nsv=6)
    assert sparse.null_dim == 3 and sparse.null_rtol == NULL_RTOL
    # B2 (granfail.spectrum) on both sides: a 1e-7 sigma_max value is in the tiny group, so each value
    # is within its residual rho = max(|k v - s u|, |k^T u - s v|) (+ rounding) of the exact one
    kd = stf.k_csr.toarray()

    fl = kd.shape[0] * EPS * dense.sigma_max

    def rho(r, i):
        v, u, s = r.right[:, i], r.left[:, i], r.values[i]
        return max(np.linalg.norm(kd @ v - s * u), np.linalg.norm(kd.T @ u - s * v)) + 2 * fl
    assert abs(sparse.values[3] - dense.values[3]) <= rho(sparse, 3) + rho(dense, 3)
    modes = classify_null_modes(sparse.right[:, :sparse.null_dim], net, stf.dofs)
    assert modes.counts == {"trivial": 2, "rotational": 1, "nontrivial": 0, "total": 3}
    # handing the soft vector to the classifier along with the null ones does not make
    # it trivial: it is at an angle of order one from the translations
    with_soft = classify_null_modes(sparse.right[:, :4], net, stf.dofs)
    assert with_soft.counts["trivial"] == 2 and with_soft.counts["total"] == 4
    stf.destroy()


# ---------------------------------------------------------------- the null-mode trigger
@lru_cache(maxsize=None)
def frictional_packing(n, seed):
    """A packing compressed with friction on from the start (the DEM's own protocol
    stages, but frictional), so it is held by friction: fewer contacts than a
    frictionless packing, and sliding can unlock it."""
    p = SceneParams(n=n, seed=seed)
    s = initial_state(p)
    walls = dict(wall_f0=(p.f0,) * 4, wall_rate=(0.0,) * 4, wall_t_start=(0.0,) * 4, wall_t_smooth=(0.0,) * 4)
    kp = KernelParams.from_scene(p, friction=True, record_events=False, damping_mode=DAMP_CENTRE_OF_MASS,
                                 damping_rate=1.0, **walls)
    stepper = Stepper(s, kp)
    stepper.advance(kp, int(round(10.0 / p.time_step)))
    stepper.advance(kp.replace(damping_mode=DAMP_GRAINS), int(round(40.0 / p.time_step)))
    return p, s


def _classes(state, law):
    net = contact_network(state)
    dofs = dof_map(net)
    k, _ = assemble_coo(net, law, dofs, geometric=False)
    r, Z = _dense_null(k)
    return classify_null_modes(Z, net, dofs).counts, r


def _slide(state, a, law):
    state.contact_status[a] = SLIDING_POS
    state.contact_ft[a] = law.mu * state.contact_fn[a]
    state.contact_xi[a] = -state.contact_ft[a] / law.kt


def _rigid_with_most_sliding(params, state):
    """Let contacts slide, in index order, as long as the packing keeps its
    rigidity (no nontrivial null mode); return the state and the contacts
    still sticking (each of which, sliding too, must unlock it)."""
    law = params.contact
    for a in range(state.contact_i.size):
        if state.contact_status[a] != STICKING:
            continue
        trial = state.copy()
        _slide(trial, a, law)
        if _classes(trial, law)[0]["nontrivial"] == 0:
            state = trial
    return state, np.flatnonzero(state.contact_status == STICKING)


@pytest.mark.parametrize("seeds", [(0, 1, 2), (3, 4, 5)])
def test_one_more_sliding_contact_adds_one_nontrivial_null_mode(seeds):
    """A packing can stay rigid with every contact sliding (when it is
    hyperstatic enough): such seeds say nothing and are passed over, but at
    least one of each group must leave sticking contacts to test."""
    tested = 0
    for seed in seeds:
        params, state = frictional_packing(16, seed)
        start, _ = _classes(state, params.contact)
        assert start["nontrivial"] == 0
        state, remaining = _rigid_with_most_sliding(params, state.copy())
        if remaining.size:
            _check_each_unlocks(params, state, remaining)
            tested += 1
    assert tested, f"seeds {seeds}: every packing stays rigid with all its contacts sliding"


def _check_each_unlocks(params, state, remaining):
    law = params.contact
    base, rb = _classes(state, law)
    assert base["nontrivial"] == 0
    for a in remaining:
        trial = state.copy()
        _slide(trial, a, law)
        counts, r = _classes(trial, law)
        assert r.null_dim == rb.null_dim + 1
        assert counts["nontrivial"] == 1
        assert counts["trivial"] == base["trivial"] and counts["rotational"] == base["rotational"]


# ---------------------------------------------------------------- v_th and the measures
@lru_cache(maxsize=None)
def loaded_state():
    params = SceneParams(n=16, seed=3)
    state, _ = prepare(params)
    result = load(state, params, LoadingProtocol(t_max=40.0, stop_at_failure=False))
    return params, result.state


def _with_sliding(state, law, every=4):
    s = state.copy()
    for a in range(0, s.contact_i.size, every):
        _slide(s, a, law)
    return s


@pytest.mark.parametrize("method", ["bordered", "lsqr"])
@pytest.mark.parametrize("backend", ["scipy", "petsc"])
def test_pinv_velocities_equal_numpy_pinv(backend, method):
    params, state = loaded_state()
    law = params.contact
    state = _with_sliding(state, law)          # nonsymmetric k
    net = contact_network(state)
    stf = assemble(net, law)
    kd = stf.k_csr.toarray()
    assert np.abs(kd - kd.T).max() > 1e-3 * np.abs(kd).max()
    r = dense_singular_triplets(kd, 6)
    Z, Y = r.right[:, :r.null_dim], r.left[:, :r.null_dim]
    eps = LoadingProtocol().loading_rate(params)
    f = load_rate_vector(stf.dofs, eps)
    ref = np.linalg.pinv(kd, rcond=NULL_RTOL) @ f
    k = stf if backend == "petsc" else stf.k_csr
    res = pinv_velocities(k, f, null_vectors=Z, left_null_vectors=Y if method == "bordered" else None)
    assert method in res.method.lower()      # (it raises when it does not converge)
    assert np.linalg.norm(res.v - ref) <= pinv_bound(kd, res.v, ref, f, Z, Y, r.values[r.null_dim])
    # Z is projected out of the result: one projection leaves the rounding n eps |v| (twice: the input's)
    assert np.abs(Z.T @ res.v).max() <= 2 * kd.shape[0] * EPS * np.linalg.norm(res.v)
    stf.destroy()


def test_pinv_with_a_force_outside_the_range():
    # a load with a net vertical force has a component along the left null space:
    # the pseudoinverse drops it, and so does the bordered solve
    params, state = loaded_state()
    stf = assemble(contact_network(state), params.contact)
    kd = stf.k_csr.toarray()
    r = dense_singular_triplets(kd, 6)
    Z, Y = r.right[:, :r.null_dim], r.left[:, :r.null_dim]
    f = load_rate_vector(stf.dofs, 1e-3)
    f[stf.dofs.wall_slot[TOP]] = 0.0
    assert np.linalg.norm(Y.T @ f) > 0.1 * np.linalg.norm(f)
    ref = np.linalg.pinv(kd, rcond=NULL_RTOL) @ f
    res = pinv_velocities(stf, f, null_vectors=Z, left_null_vectors=Y)
    assert np.linalg.norm(res.v - ref) <= pinv_bound(kd, res.v, ref, f, Z, Y, r.values[r.null_dim])
    stf.destroy()


def test_pinv_reports_non_convergence():
    params, state = loaded_state()
    net = contact_network(state)
    stf = assemble(net, params.contact)
    f = load_rate_vector(stf.dofs, 1e-3)
    with pytest.raises(PinvError, match="did not converge"):
        pinv_velocities(stf.k, f, max_it=3)
    with pytest.raises(PinvError, match="did not converge"):
        pinv_velocities(stf.k_csr, f, max_it=3)
    # an incomplete null basis leaves the bordered matrix singular: refused, not returned
    r = dense_singular_triplets(stf.k_csr.toarray(), 6)
    assert r.null_dim == 2
    with pytest.raises(PinvError):
        pinv_velocities(stf, f, null_vectors=r.right[:, :1], left_null_vectors=r.left[:, :1])
    with pytest.raises(ValueError, match="same dimension"):
        pinv_velocities(stf, f, null_vectors=r.right[:, :2], left_null_vectors=r.left[:, :1])
    stf.destroy()


def test_load_rate_sign_gives_quasistatic_equilibrium():
    # a slowly loaded DEM packing moves with f_ext_dot = k v (Eq. 17): small Delta with
    # our sign convention, and about 2 if the sign of the load rate were flipped
    params, state = loaded_state()
    law = params.contact
    eps = LoadingProtocol().loading_rate(params)
    net = contact_network(state)
    stf = assemble(net, law)
    m = stability_measures(stf, state, eps)
    assert m.delta < 0.05, m.delta
    v = velocity_vector(state, stf.dofs)
    f = load_rate_vector(stf.dofs, eps)
    assert np.linalg.norm(-f - stf.k_csr @ v) / np.linalg.norm(f) > 1.5
    assert m.vkv_over_vv > 0 and m.k_macro > 0
    # the geometric stiffness destabilises (Appendix B) and is small here
    assert m.vkgeov < 0 and abs(m.vkgeov) < 1e-2 * m.vkv
    stf.destroy()


def test_measures_of_a_state_moving_with_v_th():
    params, state = loaded_state()
    law = params.contact
    eps = LoadingProtocol().loading_rate(params)
    net = contact_network(state)
    stf = assemble(net, law)
    r = dense_singular_triplets(stf.k_csr.toarray(), 6)
    Z = r.right[:, :r.null_dim]
    f = load_rate_vector(stf.dofs, eps)
    pv = pinv_velocities(stf.k_csr, f, null_vectors=Z)
    vth = pv.v
    # put v_th into the state's velocities (in full DOF order)
    s = state.copy()
    full = stf.dofs.expand(vth)
    n = s.n
    s.vel = full[:3 * n].reshape(n, 3)[:, :2].copy()
    s.omega = full[:3 * n].reshape(n, 3)[:, 2] / s.radius
    s.wall_vel = full[3 * n:].copy()
    v = velocity_vector(s, stf.dofs)
    assert np.all(np.abs(v - vth) <= 2 * EPS * np.abs(vth))   # r (omega / r): two roundings
    # a made-up nontrivial mode: v_th itself and something orthogonal to it
    other = np.roll(vth, 3)
    other -= vth * (vth @ other) / (vth @ vth)
    m = stability_measures(stf, s, eps, v_th=vth, nontrivial=np.column_stack([vth, other]))
    kd = stf.k_csr.toarray()
    kt = (stf.k_csr + stf.k_geo_csr).toarray()
    n_dof, fn, vn = kd.shape[0], np.linalg.norm(f), np.linalg.norm(vth)
    # Delta is the relative residual |f - k v| / |f| of v = v_th, which pinv_velocities reported (and
    # checked) for the same vector: equal up to the rounding of k v and of the two roundings of v
    round_kv = np.linalg.norm(dot_bound(kd, v) + 2 * EPS * (np.abs(kd) @ np.abs(v))) / fn
    assert abs(m.delta - pv.residual) <= round_kv

    def quad(K, x, y):
        """Rounding of x^T K y (two products): dot_bound twice, with the two roundings of v above."""
        return 2 * float(np.abs(x) @ dot_bound(K, y)) + 4 * EPS * float(np.abs(x) @ (np.abs(K) @ np.abs(y)))
    assert abs(m.vkv_over_vv - m.vthkvth_over_vthvth) <= 2 * quad(kd, vth, vth) / (vth @ vth)
    assert abs(m.vktotv_over_vv - vth @ kt @ vth / (vth @ vth)) <= 2 * quad(kt, vth, vth) / (vth @ vth)
    # norms and normalised products: n eps per norm, relative
    assert m.k_micro == pytest.approx(fn / vn, rel=2 * n_dof * EPS)
    nf, nv = f / fn, vth / vn
    assert abs(m.k_micro_nkn - nf @ kd @ nv) <= 2 * quad(kd, nf, nv) + 4 * n_dof * EPS * abs(nf @ kd @ nv)
    assert m.null_overlaps[0] == pytest.approx(1.0, abs=2 * n_dof * EPS)
    assert m.null_overlaps[1] <= 2 * n_dof * EPS      # other is vth's complement (one projection)
    assert m.null_fraction == pytest.approx(1.0, abs=2 * n_dof * EPS)
    lx, ly = s.box_lengths()
    eps_dot = (s.wall_vel[TOP] - s.wall_vel[BOTTOM]) / ly - (s.wall_vel[RIGHT] - s.wall_vel[LEFT]) / lx
    assert m.k_macro == pytest.approx(-(eps / lx) / eps_dot, rel=16 * EPS)   # the same few operations
    stf.destroy()


def test_classify_rejects_wrong_length():
    net = square_lattice()
    dofs = dof_map(net)
    with pytest.raises(ValueError, match="entries"):
        classify_null_modes(np.zeros((dofs.size + 1, 2)), net, dofs)


def test_a_sliding_contact_that_opens_a_null_mode_is_classified_null_mode():
    """The classifier on a constructed physical case: a rigid packing with
    many sliding contacts; one more contact starts to slide and opens a
    nontrivial null mode; the grains moving along that mode are a null-mode
    trigger, and at rest (no motion along it) they are not."""
    from granfail.trigger.classify import classify
    from granfail.trigger.probe import overlap_with, probe_state
    for seed in range(6):
        params, state = frictional_packing(16, seed)
        rigid, remaining = _rigid_with_most_sliding(params, state.copy())
        if remaining.size:
            break
    else:
        pytest.fail("no packing of seeds 0-5 leaves a contact to unlock")
    proto = LoadingProtocol()
    t0 = rigid.time - 20.0  # any loading start before the state: the ramp is over
    unlocked = rigid.copy()
    _slide(unlocked, remaining[0], params.contact)
    before = probe_state(rigid, params, proto, t0, spectrum=True)
    after = probe_state(unlocked, params, proto, t0, spectrum=True)
    assert before.null_nontrivial == 0 and after.null_nontrivial == 1
    moving = unlocked.copy()
    mode = after.nontrivial_full[:, 0]
    n = moving.n
    g = mode[:3 * n].reshape(n, 3)
    moving.vel, moving.omega, moving.wall_vel = g[:, :2].copy(), g[:, 2] / moving.radius, mode[3 * n:].copy()
    ov = overlap_with(after, moving)
    assert ov == pytest.approx(1.0, abs=1e-12)
    c = classify(before, after, [after], [ov], [])
    assert c.mechanism == "null_mode" and c.new_null_modes == 1
    still = unlocked.copy()
    still.vel[:] = 0.0
    still.vel[:, 0] = 1.0  # a rigid translation: no part along the new mode
    c = classify(before, after, [after], [overlap_with(after, still)], [])
    assert c.mechanism != "null_mode"
