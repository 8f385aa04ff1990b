"""Left null vectors of a sparse matrix that live next to its empty columns.

An empty column j of a square A (the rotation of a grain whose contacts all
slide or are open, in the stiffness k) makes e_j a right null vector; the rank
lost there shows on the left as a vector u with ``u^T A = 0``. In k that vector
is local: the torque row of the free grain is a combination of the rows of the
grain and its neighbours (measured on a near-failure N = 1024 packing: for
every empty column, within the rows that share a column with row j). Such a
vector is the left null vector of a small dense block, the rows ``R`` next to
row j against every column they touch, so that ``u^T A = u_R^T A[R, :]``
holds exactly. :func:`local_left_null` finds them for every empty column and
returns an orthonormal basis of their span; what it does not find, the
caller's projector does (``lu_pinv``, step 3).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.linalg.blas import dtrsm

__all__ = ["local_left_null"]


def _block(a_csr: sp.csr_matrix, a_csc: sp.csc_matrix, j: int):
    """(rows, columns) of the block around row j: the rows sharing a column with row j (j itself
    among them), and every column those rows touch."""
    cols = a_csr.indices[a_csr.indptr[j]:a_csr.indptr[j + 1]]
    rows = np.unique(np.concatenate([[j]] + [a_csc.indices[a_csc.indptr[c]:a_csc.indptr[c + 1]] for c in cols]))
    touched = np.unique(np.concatenate([a_csr.indices[a_csr.indptr[r]:a_csr.indptr[r + 1]] for r in rows]))
    return rows, touched


def local_left_null(a_csr: sp.csr_matrix, empty_columns, cut: float, gram_rtol: float = 1e-5):
    """Orthonormal basis Q (n, r), column-major, of the span of the local left null vectors next
    to the ``empty_columns`` of ``a_csr``, and ``|A^T q|`` of its columns.

    The vectors are the unit vectors u supported on the block of :func:`_block` with
    ``|A^T u| < cut``, read from the block's SVD (its left singular vectors of singular value under
    ``cut``, and those beyond its rank when it has more rows than columns). All of them, as the
    columns of a sparse L, are joined through their Gram matrix ``L^T L``: its eigenvectors W
    above ``gram_rtol`` of its largest eigenvalue give ``Q = L W lam^-1/2``, so a vector that two
    columns share counts once, and one Cholesky pass on ``(W lam^-1/2)^T L^T L (W lam^-1/2)`` makes
    Q orthonormal to rounding (where the kept eigenvalues span more than four decades that pass
    is made on Q itself instead). Q is formed once, column by column, from the sparse L; its
    norms ``|A^T q|`` come from the small matrix ``(A^T L)^T (A^T L)``, no dense product with A.
    Every column has ``|A^T q| < cut`` up to that step's rounding; the caller checks the norms."""
    a_csr = sp.csr_matrix(a_csr)
    n = a_csr.shape[0]
    a_csc = a_csr.tocsc()
    ri, ci, vals = [], [], []
    k = 0
    seen = set()
    for j in np.asarray(empty_columns, dtype=np.int64):
        if a_csr.indptr[j] == a_csr.indptr[j + 1]:
            continue  # row j is empty too: e_j is a left null vector of its own (the caller's empty rows)
        rows, cols = _block(a_csr, a_csc, int(j))
        key = rows.tobytes()
        if key in seen:  # a neighbour's empty column gave the same block: the same vectors
            continue
        seen.add(key)
        S = a_csr[rows][:, cols].toarray()
        U, sv, _ = np.linalg.svd(S, full_matrices=True)
        small = np.concatenate([sv, np.zeros(len(rows) - len(sv))]) < cut
        for u in U[:, small].T:
            ri.append(rows)
            ci.append(np.full(len(rows), k))
            vals.append(u)
            k += 1
    if k == 0:
        return np.zeros((n, 0), order="F"), np.zeros(0)
    L = sp.csc_matrix((np.concatenate(vals), (np.concatenate(ri), np.concatenate(ci))), shape=(n, k))
    G = (L.T @ L).toarray()
    lam, W = np.linalg.eigh(G)
    keep = np.flatnonzero(lam > gram_rtol ** 2 * lam[-1])[::-1]
    C = W[:, keep] / np.sqrt(lam[keep])
    well_conditioned = lam[keep[-1]] >= 1e-8 * lam[-1]
    if well_conditioned:
        # the second pass in small arithmetic: its rounding is eps |C|^2 |G|, at most 1e4 eps here
        C = C @ np.linalg.inv(np.linalg.cholesky(C.T @ G @ C).T)
    Q = np.empty((n, C.shape[1]), order="F")
    for c in range(C.shape[1]):
        Q[:, c] = L @ C[:, c]
    if not well_conditioned:
        R = np.linalg.cholesky(Q.T @ Q).T
        Q = dtrsm(1.0, R, Q, side=1, lower=0, overwrite_b=1)
        C = C @ np.linalg.inv(R)
    M = a_csc.T @ L                                  # A^T L, sparse (n, k)
    H = (M.T @ M).toarray()
    norms = np.sqrt(np.maximum(np.einsum("ij,ij->j", C, H @ C), 0.0))
    return Q, norms
