"""The singular triplets do not depend on the number of ranks (run under mpirun -n 2)."""
import numpy as np
import pytest
import scipy.sparse as sp

from granfail._petsc import PETSc
from granfail.contacts import contact_network
from granfail.params import SceneParams
from granfail.protocols import LoadingProtocol, PreparationProtocol, load, prepare
from granfail.spectrum import smallest_singular_triplets
from granfail.stiffness import assemble_coo, csr_to_petsc, dof_map


def _subspace_gap(X, Y):
    qx, _ = np.linalg.qr(X)
    qy, _ = np.linalg.qr(Y)
    return float(np.linalg.norm(qy - qx @ (qx.T @ qy), 2))


@pytest.fixture(scope="module")
def loaded_k():
    # every rank runs the same deterministic DEM, so every rank holds the same network
    params = SceneParams(n=64, seed=5)
    state, _ = prepare(params, PreparationProtocol(compress_time=6.0, settle_time=6.0))
    load(state, params, LoadingProtocol(t_max=60.0, smooth_time=5.0, snapshot_interval=1e3))
    net = contact_network(state)
    k, kg = assemble_coo(net, params.contact, dof_map(net))
    return sp.csr_matrix(k), sp.csr_matrix(k + kg)


@pytest.mark.mpi
@pytest.mark.parametrize("method", ["cross_sinvert", "lu_pinv"])
@pytest.mark.parametrize("which", [0, 1])
def test_two_ranks_match_one(loaded_k, method, which):
    comm = PETSc.COMM_WORLD
    assert comm.getSize() >= 2
    a = loaded_k[which]
    serial = smallest_singular_triplets(csr_to_petsc(a, PETSc.COMM_SELF), 10, method=method)
    A = csr_to_petsc(a, comm)
    r0, r1 = A.getOwnershipRange()
    assert r1 - r0 < a.shape[0]  # really distributed
    par = smallest_singular_triplets(A, 10, comm=comm, method=method)
    assert par.null_dim == serial.null_dim >= 1
    assert par.null_dim_mumps == serial.null_dim_mumps
    d = par.null_dim
    np.testing.assert_allclose(par.values[d:10], serial.values[d:10], rtol=1e-10)
    assert par.values[:d].max() < 1e-10 * par.sigma_max
    assert _subspace_gap(par.right[:, :d], serial.right[:, :d]) < 1e-8
    assert _subspace_gap(par.left[:, :d], serial.left[:, :d]) < 1e-8
    for i in range(d, 10):
        assert abs(abs(par.right[:, i] @ serial.right[:, i]) - 1) < 1e-8
    # every rank holds the same gathered answer
    mine = np.concatenate([par.values, par.right[:, d]])
    other = comm.tompi4py().bcast(mine, root=0)
    np.testing.assert_array_equal(mine, other)
