"""Stiffness matrix assembly (granfail.mechanics.stiffness) against the DEM's own force law.

The finite-difference tests are the reference for everything else: k_tot must
be the central-difference Jacobian -df/du of granfail.dem.kernel.incremental_forces
(frozen statuses, no damping), and k must be -c(x0) dF/du.

The tolerance is the error bound of the central difference with step h
(:func:`fd_bound`), entrywise and absolute: truncation ``h^2 / 6 max|f3|``
(f3 the third derivative of the forces) plus rounding ``2 e_f / (2 h)``, where
e_f is the rounding of one force evaluation. The forces are springs along the
branch vectors, ``f = k delta n`` with ``n = d / |d|``; each derivative of n
costs a factor ~1/l (l the shortest branch, at most 3 terms per order), so
``|f3| <= 15 (k_max / l^2 + F_max / l^3)``. A force is evaluated at the
displaced positions ``x0 + u``, rounded to ``eps |x|``, which the springs turn
into ``e_f <= eps (k_max X + F_max)`` (X the largest coordinate). Where c JF
enters (k = c JF, k_geo = J - c JF) the error of JF goes through c: the bound
times ``1 + max row sum |c|``. Measured errors, for scale: 3e-11 max|k| at
N = 16, 6e-10 at N = 64 with h = 1.4e-7 (a small overlap); the bound is
7e-10 and 2.7e-9 max|k| there (the rounding term dominates).
"""
from functools import lru_cache

import numpy as np
import pytest
import scipy.sparse as sp

from granfail.dem.contacts import FRICTIONLESS, SLIDING_NEG, SLIDING_POS, STICKING, ContactNetwork, contact_network
from granfail.dem.kernel import incremental_forces
from granfail.params import SceneParams
from granfail.dem.protocols import LoadingProtocol, load, prepare
from granfail.mechanics.stiffness import (NoContactsError, assemble, assemble_coo, configuration_matrix,
                                contact_stiffness_matrix, dof_map, equilibrium_matrix, hyperstaticity,
                                row_ownership)

EPS = np.finfo(float).eps


@lru_cache(maxsize=None)
def _prepared(n, seed):
    params = SceneParams(n=n, seed=seed)
    state, _ = prepare(params)
    return params, state


def _static_forces(state, law):
    """Replace the recorded (damped) contact forces by the elastic ones at u = 0."""
    _, fn, ft, fw = incremental_forces(state, law, np.zeros(3 * state.n + 4))
    state.contact_fn, state.contact_ft, state.wall_contact_fn = fn, ft, fw


def mixed_state(n, seed, frac_sliding=0.3, frac_frictionless=0.1):
    """A prepared packing with a share of its contacts set to sliding (F_t = s mu F_n,
    spring on the Coulomb cone) and to frictionless: a legitimate state of the
    frozen-status law, with all three statuses and the wall contacts present."""
    params, state = _prepared(n, seed)
    state = state.copy()
    law = params.contact
    _static_forces(state, law)
    rng = np.random.Generator(np.random.PCG64(1000 + seed))
    m = state.contact_i.size
    order = rng.permutation(m)
    ns, nf = int(round(frac_sliding * m)), int(round(frac_frictionless * m))
    slide, fric = order[:ns], order[ns:ns + nf]
    sign = rng.choice([-1.0, 1.0], size=ns)
    state.contact_status[slide] = np.where(sign > 0, SLIDING_POS, SLIDING_NEG)
    state.contact_ft[slide] = sign * law.mu * state.contact_fn[slide]
    state.contact_xi[slide] = -state.contact_ft[slide] / law.kt
    state.contact_status[fric] = FRICTIONLESS
    state.contact_ft[fric] = 0.0
    state.contact_xi[fric] = 0.0
    _static_forces(state, law)
    return params, state


def _force_vector(fn, ft, fw):
    F = np.zeros(2 * (fn.size + fw.size))
    F[0:2 * fn.size:2] = fn
    F[1:2 * fn.size:2] = ft
    F[2 * fn.size::2] = fw
    return F


def fd_jacobians(state, law, h):
    """Central differences: (-df/du, -dF/du) of the DEM's incremental force law."""
    n = 3 * state.n + 4
    J = np.empty((n, n))
    JF = np.empty((2 * (state.contact_i.size + state.wall_contact_grain.size), n))
    for a in range(n):
        e = np.zeros(n)
        e[a] = h
        fp, *Fp = incremental_forces(state, law, e)
        fm, *Fm = incremental_forces(state, law, -e)
        J[:, a] = -(fp - fm) / (2 * h)
        JF[:, a] = -(_force_vector(*Fp) - _force_vector(*Fm)) / (2 * h)
    return J, JF


def fd_bound(state, law, h, kmax):
    """Entrywise absolute error bound of :func:`fd_jacobians` at step h (module docstring)."""
    d = np.linalg.norm(state.pos[state.contact_i] - state.pos[state.contact_j], axis=1)
    branch = min(d.min() if d.size else np.inf, state.radius.min())
    fmax = max(np.abs(state.contact_fn).max(initial=0.0), np.abs(state.contact_ft).max(initial=0.0),
               np.abs(state.wall_contact_fn).max(initial=0.0))
    X = max(np.abs(state.pos).max(), np.abs(state.wall_pos).max())
    truncation = h ** 2 / 6 * 15 * (kmax / branch ** 2 + fmax / branch ** 3)
    rounding = 2 * EPS * (kmax * X + fmax) / (2 * h)
    return truncation + rounding


def _fd_step(state, law):
    """Small against the smallest overlap, so that no contact force reaches its clip at 0."""
    X = np.linalg.norm(state.pos[state.contact_i] - state.pos[state.contact_j], axis=1)
    overlap = state.radius[state.contact_i] + state.radius[state.contact_j] - X
    smallest = min(overlap.min(), (state.wall_contact_fn / law.kn).min())
    return min(1e-6, 0.1 * smallest)


@pytest.mark.parametrize("n,seed", [(16, 3), (64, 1)])
def test_k_and_k_tot_match_finite_differences_of_the_dem(n, seed):
    params, state = mixed_state(n, seed)
    law = params.contact
    st = state.contact_status
    assert np.any(st == STICKING) and np.any(st == SLIDING_POS) and np.any(st == SLIDING_NEG)
    assert np.any(st == FRICTIONLESS) and state.wall_contact_grain.size > 0
    net = contact_network(state)
    dofs = dof_map(net, remove_rattlers=False)   # the full 3N+4 layout of incremental_forces
    assert np.array_equal(dofs.full_index, np.arange(3 * n + 4))
    k, kg = assemble_coo(net, law, dofs)
    h = _fd_step(state, law)
    J, JF = fd_jacobians(state, law, h)
    c = configuration_matrix(net, dofs).toarray()
    scale = np.abs(k).max()
    tol = fd_bound(state, law, h, scale)
    tol_c = tol * (1 + np.abs(c).sum(axis=1).max())
    err_k = np.abs(c @ JF - k.toarray()).max()
    err_tot = np.abs(J - (k + kg).toarray()).max()
    geo_fd = J - c @ JF
    err_geo = np.abs(geo_fd - kg.toarray()).max()
    assert err_k <= tol_c, (err_k, tol_c)
    assert err_tot <= tol, (err_tot, tol)
    assert err_geo <= tol_c, (err_geo, tol_c)
    # the geometric part is what the FD sees beyond k: without it the check fails
    assert np.abs(J - k.toarray()).max() > 100 * tol_c
    # and sliding makes k nonsymmetric
    assert np.abs((k - k.T)).max() > 1e-3 * scale


def test_k_tot_matches_fd_on_a_loaded_dem_state_with_its_own_sliding_contacts():
    # no statuses forced: vertical loading of N = 64 makes the DEM itself slide a few contacts
    params, state = _prepared(64, 3)
    state = state.copy()
    load(state, params, LoadingProtocol(t_max=30.0, stop_at_failure=False, record_events=False))
    law = params.contact
    _static_forces(state, law)
    assert np.count_nonzero((state.contact_status == SLIDING_POS) | (state.contact_status == SLIDING_NEG)) > 0
    net = contact_network(state)
    dofs = dof_map(net, remove_rattlers=False)
    k, kg = assemble_coo(net, law, dofs)
    h = _fd_step(state, law)
    J, _ = fd_jacobians(state, law, h)
    assert np.abs(J - (k + kg).toarray()).max() <= fd_bound(state, law, h, np.abs(k).max())


def test_k_is_c_ks_ct_and_sliding_blocks():
    params, state = mixed_state(16, 3)
    law = params.contact
    net = contact_network(state)
    dofs = dof_map(net)
    k, kg = assemble_coo(net, law, dofs)
    c = configuration_matrix(net, dofs)
    ks = contact_stiffness_matrix(net, law, dofs).toarray()
    assert np.abs((c @ sp.csr_matrix(ks) @ c.T - k)).max() < 1e-12 * np.abs(k).max()
    # per contact: a sliding contact's tangential row is s mu times its normal row
    m = dofs.pairs.size
    for a in range(m):
        s = net.status[dofs.pairs[a]]
        blk = ks[2 * a:2 * a + 2, 2 * a:2 * a + 2]
        if s == STICKING:
            assert np.allclose(blk, [[law.kn, 0], [0, law.kt]])
        elif s in (SLIDING_POS, SLIDING_NEG):
            sign = 1.0 if s == SLIDING_POS else -1.0
            assert np.allclose(blk, [[law.kn, 0], [sign * law.mu * law.kn, 0]])
        else:
            assert np.allclose(blk, [[law.kn, 0], [0, 0]])
    # same pattern for k and k_geo, so that k_tot is an AXPY on it
    assert np.array_equal(k.indptr, kg.indptr) and np.array_equal(k.indices, kg.indices)


def _touch(state, r, g, overlap):
    """Move grain r (a rattler) against grain g, overlapping by ``overlap``, and add
    that sticking contact to the state's arrays in canonical order."""
    d = state.pos[r] - state.pos[g]
    d /= np.linalg.norm(d)
    state.pos[r] = state.pos[g] + d * (state.radius[r] + state.radius[g] - overlap)
    i, j = min(r, g), max(r, g)
    ci = np.append(state.contact_i, i).astype(state.contact_i.dtype)
    cj = np.append(state.contact_j, j).astype(state.contact_j.dtype)
    order = np.lexsort((cj, ci))
    state.contact_i, state.contact_j = ci[order], cj[order]
    state.contact_xi = np.append(state.contact_xi, 0.0)[order]
    state.contact_status = np.append(state.contact_status, STICKING).astype(np.int8)[order]
    state.contact_fn = np.append(state.contact_fn, 0.0)[order]
    state.contact_ft = np.append(state.contact_ft, 0.0)[order]


def test_rattlers_removed_with_their_contacts_matches_fd_without_them():
    params, state = _prepared(16, 5)
    state = state.copy()
    law = params.contact
    rattlers = np.flatnonzero(dof_map(contact_network(state)).rattler)
    assert rattlers.size > 0, "this packing was chosen because it has rattlers"
    # a rattler that touches one load-bearing grain is the case that matters
    r = int(rattlers[0])
    others = np.setdiff1d(np.arange(state.n), rattlers)
    g = int(others[np.argmin(np.linalg.norm(state.pos[others] - state.pos[r], axis=1))])
    _touch(state, r, g, 5e-5)
    _static_forces(state, law)
    net = contact_network(state)
    dofs = dof_map(net)
    assert dofs.rattler[r] and net.i.size == state.contact_i.size
    assert dofs.pairs.size == net.i.size - 1
    k, kg = assemble_coo(net, law, dofs)
    # the reduced k must be the Jacobian of the network without the rattlers' contacts
    keep = ~(dofs.rattler[state.contact_i] | dofs.rattler[state.contact_j])
    keepw = ~dofs.rattler[state.wall_contact_grain]
    s2 = state.copy()
    for name in ("contact_i", "contact_j", "contact_xi", "contact_status", "contact_fn", "contact_ft"):
        setattr(s2, name, getattr(state, name)[keep])
    for name in ("wall_contact_grain", "wall_contact_wall", "wall_contact_status", "wall_contact_fn"):
        setattr(s2, name, getattr(state, name)[keepw])
    h = _fd_step(s2, law)
    J, _ = fd_jacobians(s2, law, h)
    tol = fd_bound(s2, law, h, np.abs(k).max())
    Jr = J[np.ix_(dofs.full_index, dofs.full_index)]
    assert np.abs(Jr - (k + kg).toarray()).max() <= tol
    # removed rows/columns carry nothing in the reduced network's full Jacobian
    removed = np.setdiff1d(np.arange(3 * state.n + 4), dofs.full_index)
    assert np.abs(J[removed]).max() <= tol
    assert r not in dofs.grains.tolist()
    full = np.arange(3 * state.n + 4, dtype=float)
    assert np.array_equal(dofs.expand(dofs.restrict(full))[dofs.full_index], full[dofs.full_index])


def _chain_network():
    """Grains 0-1-2 in a row, 2 touches 3, 3 touches nothing else: 3 is a rattler, and
    after it goes so does 2 (then only one contact); 0 and 1 sit between the left and
    right walls."""
    pos = np.array([[0.1, 0.5], [0.3, 0.5], [0.5, 0.5], [0.7, 0.5]])
    radius = np.full(4, 0.1 + 1e-4)
    wall_pos = np.array([0.0, 0.4 + 2e-4, 0.0, 1.0])
    return ContactNetwork(pos=pos, radius=radius, wall_pos=wall_pos,
                          i=np.array([0, 1, 2]), j=np.array([1, 2, 3]), status=np.array([STICKING] * 3, np.int8),
                          fn=np.full(3, 0.32), ft=np.zeros(3),
                          wall_grain=np.array([0, 1]), wall_id=np.array([0, 1]), wall_fn=np.full(2, 0.16))


def test_dof_map_recursive_rattlers_and_walls():
    net = _chain_network()
    dofs = dof_map(net)
    assert dofs.rattler.tolist() == [False, False, True, True]
    assert dofs.grains.tolist() == [0, 1]
    assert dofs.walls.tolist() == [0, 1]           # bottom and top have no contact left
    assert dofs.full_index.tolist() == [0, 1, 2, 3, 4, 5, 12, 13]
    assert dofs.pairs.tolist() == [0] and dofs.wall_contacts.tolist() == [0, 1]
    assert dofs.size == 8 and dofs.n_contacts == 3
    full = dof_map(net, remove_rattlers=False)
    assert full.size == 16 and full.n_rattlers == 0


def test_no_contacts_is_an_error():
    net = _chain_network()
    empty = ContactNetwork(pos=net.pos, radius=net.radius, wall_pos=net.wall_pos,
                           i=np.zeros(0, int), j=np.zeros(0, int), status=np.zeros(0, np.int8),
                           fn=np.zeros(0), ft=np.zeros(0), wall_grain=np.zeros(0, int),
                           wall_id=np.zeros(0, int), wall_fn=np.zeros(0))
    with pytest.raises(NoContactsError, match="no force-bearing contacts"):
        assemble(empty, SceneParams().contact)


def test_petsc_mats_hold_the_csr_and_k_tot_is_the_sum():
    params, state = mixed_state(16, 3)
    net = contact_network(state)
    stf = assemble(net, params.contact)
    k, kg = assemble_coo(net, params.contact, stf.dofs)
    ai, aj, av = stf.k.getValuesCSR()
    assert np.array_equal(ai, k.indptr) and np.array_equal(aj, k.indices) and np.array_equal(av, k.data)
    dense_tot = stf.k_tot.convert("dense").getDenseArray()
    assert np.allclose(dense_tot, (k + kg).toarray(), rtol=0, atol=1e-13 * np.abs(k).max())
    c = stf.counts()
    assert c.dofs == stf.dofs.size == stf.k.getSize()[0]
    assert c.nnz == k.nnz and c.rattlers == stf.dofs.n_rattlers
    stf.destroy()


def test_row_ownership_covers_all_rows_like_petsc():
    for n in (1, 7, 50):
        for size in (1, 2, 3, 8):
            spans = [row_ownership(n, size, r) for r in range(size)]
            assert spans[0][0] == 0 and spans[-1][1] == n
            assert all(spans[r][1] == spans[r + 1][0] for r in range(size - 1))
            lens = [b - a for a, b in spans]
            assert max(lens) - min(lens) <= 1 and lens == sorted(lens, reverse=True)


# ---------------------------------------------------------------- hyperstaticity
@pytest.mark.parametrize("n,seed", [(16, 0), (16, 5), (64, 1)])
def test_hyperstaticity_count_equals_numeric_on_dem_packings(n, seed):
    params, state = mixed_state(n, seed, frac_sliding=0.2, frac_frictionless=0.0)
    net = contact_network(state)
    dofs = dof_map(net)
    h = hyperstaticity(net, dofs, params.contact)
    assert h.E_c == 2 * h.M - h.M_s
    assert h.E_p == 3 * (dofs.n_grains + dofs.walls.size)
    assert h.H == h.E_c - h.E_p + h.S
    assert h.H_numeric == h.H, h


def test_hyperstaticity_sees_a_frictionless_grain_as_an_extra_mechanism():
    # a grain whose contacts are all frictionless can spin against nothing: one
    # more solution direction of Eq. 11 than the count predicts (convention C5, docs/method/conventions.md)
    params, state = _prepared(16, 3)
    state = state.copy()
    net0 = contact_network(state)
    g = dof_map(net0).grains[0]
    sel = (state.contact_i == g) | (state.contact_j == g)
    state.contact_status[sel] = FRICTIONLESS
    state.contact_ft[sel] = 0.0
    net = contact_network(state)
    dofs = dof_map(net)
    h = hyperstaticity(net, dofs, params.contact)
    assert h.extra_mechanisms == 1, h
    # the equilibrium matrix: independent columns per status
    a = equilibrium_matrix(net, dofs, params.contact.mu)
    assert a.shape == (dofs.size, h.E_c)
