"""Sparse symmetric factorisations of the 2D/3D engines, in a fill-reducing order.

Contract: :func:`cholesky` factorises a symmetric matrix that should be positive
definite and returns a :class:`Cholesky` (``solve``), or None where it is not;
:func:`factor_symmetric` returns an ``LDL^T`` factorisation of an indefinite one, whose
pivots give its inertia (:func:`negative_pivots`, :func:`inertia`, Sylvester's law);
:func:`fill_reducing_order` is the order both use. ``cholesky(..., packed=True)`` hands the
factor to the compiled solve of :mod:`openmm_chain._supernodal` (all columns of a
right-hand side in one pass; cvxopt solves one column at a time); without it, a block
of columns goes to CHOLMOD's own solve in one call (:mod:`openmm_chain._cholmod`).
Nothing here knows about networks.

Why two (measured on the Hessian of a relaxed 3D fcc ball of 1e4 nodes: 3e4 rows, 1.6e6
nonzeros, METIS order, one thread): CHOLMOD's supernodal Cholesky (through cvxopt)
factorises it in 1.6 s, SuperLU in symmetric mode in 15 s (it forms both triangles, and
its supernodes are smaller); CHOLMOD's simplicial ``LDL^T`` took 57 s and QDLDL 210 s.
A Cholesky factorisation answers "positive definite or not", which is all Newton's
damping and the certificate of a minimum ask. Where a matrix is indefinite and the number
of its negative eigenvalues is wanted (at a saddle), SuperLU's ``LDL^T`` without
pivoting is used: ``U``'s diagonal is ``D``, so its signs give the inertia.

Both rest on the usual backward-error assumption: a factorisation that succeeds in
floating point has the inertia of a matrix within a few ulps of ``A``.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse import linalg as sla

__all__ = ["Cholesky", "cholesky", "positive_ldl", "factor_symmetric", "negative_pivots",
           "inertia",
           "fill_reducing_order", "nested_dissection", "coupled_nodes"]


def fill_reducing_order(A, block: int = 1):
    """A fill-reducing symmetric ordering of the sparse symmetric matrix ``A``: METIS's
    nested dissection (pymetis) of the graph of its ``block x block`` node blocks, each
    node's ``block`` rows kept together. Returns a permutation of ``range(A.shape[0])``.

    Why not SuperLU's own orderings (measured, docs/benchmarks_nd.md): on the Hessian of
    a 3D fcc ball of 1e4 nodes, MMD on A^T + A fills the factors to 7.2e7 nonzeros and
    the factorisation takes 25 s; nested dissection gives 3.0e7 and 3.6 s (2D, 1e5
    nodes: 4.5e7 / 5.2 s against 3.3e7 / 2.1 s). Nested dissection is the asymptotically
    optimal ordering for the meshes of d-dimensional networks; METIS's default seed
    makes it deterministic."""
    return nested_dissection(*coupled_nodes(A, block), A.shape[0] // block, block)


def nested_dissection(i, j, n: int, block: int):
    """:func:`fill_reducing_order` from the coupled node pairs ``i < j`` of ``n`` nodes."""
    import pymetis

    if i.size == 0:
        return np.arange(n * block)
    G = sparse.csr_matrix((np.ones(2 * i.size), (np.concatenate([i, j]),
                                                  np.concatenate([j, i]))), shape=(n, n))
    G.sort_indices()  # METIS's order depends on the adjacency's order: keep it canonical
    adjacency = pymetis.CSRAdjacency(G.indptr.astype(np.int64), G.indices.astype(np.int64))
    perm = np.asarray(pymetis.nested_dissection(adjacency=adjacency)[0], dtype=np.int64)
    return (perm[:, None] * block + np.arange(block)).ravel()


def coupled_nodes(H, d):
    """Pairs of masses the Hessian couples (springs and contacts), ``i < j``."""
    coo = H.tocoo()
    i, j = coo.row // d, coo.col // d
    keep = i < j
    key = np.unique(i[keep].astype(np.int64) * (H.shape[0] // d) + j[keep])
    return key // (H.shape[0] // d), key % (H.shape[0] // d)


class Cholesky:
    """``P A P^T = L L^T`` by CHOLMOD's supernodal Cholesky (cvxopt); ``P`` is the given
    order, postordered, or the order CHOLMOD prefers among those it tries beside it
    (cvxopt's default ``nmethods = 0``: CHOLMOD's AMD and nested dissection too, the one
    with the least fill kept); :meth:`solve` solves ``A x = b``. Made by
    :func:`cholesky`.

    ``packed``: the factor taken out of CHOLMOD into
    :class:`openmm_chain._supernodal.PackedFactor`, whose compiled solve takes all the
    columns of ``b`` in one pass over the factor (cvxopt's solves one column at a time);
    None: CHOLMOD's own solve."""

    def __init__(self, factor, n: int, packed=None):
        self._factor, self.n, self.packed = factor, n, packed

    def release(self):
        """Free the factor now (it may hold GBs), whoever still holds this object;
        :meth:`solve` raises afterwards."""
        self._factor = self.packed = None

    def solve(self, b):
        """``A^-1 b`` for ``b`` of shape (n,) or (n, k): several columns in one CHOLMOD
        solve (:mod:`openmm_chain._cholmod`) where that works here, else column by
        column through cvxopt."""
        if self.packed is not None:
            return self.packed.solve(b)
        if self._factor is None:
            raise RuntimeError("this Cholesky factor was released")
        from cvxopt import cholmod, matrix

        from . import _cholmod

        b = np.asarray(b, dtype=float)
        if b.ndim not in (1, 2) or b.shape[0] != self.n:
            raise ValueError(f"b: expected shape ({self.n},) or ({self.n}, k), found "
                             f"{b.shape}")
        if b.ndim == 2 and b.shape[1] > 1 and _cholmod.available():
            return _cholmod.solve_all(self._factor, b)
        x = matrix(np.asfortranarray(b.reshape(self.n, -1)))
        cholmod.solve(self._factor, x)
        return np.array(x).reshape(b.shape)


def cholesky(A, order=None, *, packed: bool = False) -> Cholesky | None:
    """Cholesky factorisation of the sparse symmetric ``A`` (its lower triangle is read)
    in the symmetric ``order`` (default: CHOLMOD's own); None if ``A`` is not
    (numerically) positive definite: no factorisation, so a matrix with an eigenvalue
    at or below zero is never taken for positive definite.

    ``packed=True``: for a factor solved with many times, with several columns each
    (the L-BFGS preconditioner): the solves run in the compiled loop of
    :mod:`openmm_chain._supernodal`, all columns in one pass over the factor (the
    preconditioner of a 3D fcc ball of 1e4 nodes, three columns: 2.6 ms against
    CHOLMOD's 4.1 ms). Taking the factor out costs about one factorisation's time more,
    and the answers differ from CHOLMOD's in the last bits."""
    from cvxopt import cholmod, matrix, spmatrix

    L = sparse.tril(sparse.csr_matrix(A)).tocoo()
    n = A.shape[0]
    As = spmatrix(matrix(np.ascontiguousarray(L.data, dtype=float)),
                  matrix(L.row.astype(np.int64)), matrix(L.col.astype(np.int64)), (n, n))
    if order is None:
        symbolic = cholmod.symbolic(As, uplo="L")
    else:
        symbolic = cholmod.symbolic(As, p=matrix(np.asarray(order, dtype=np.int64)), uplo="L")
    try:
        cholmod.numeric(As, symbolic)
    except ArithmeticError:  # a pivot <= 0: not positive definite
        return None
    if packed:
        from ._supernodal import PackedFactor

        return Cholesky(None, n, PackedFactor.from_cvxopt(symbolic, n, L.diagonal()))
    return Cholesky(symbolic, n)


def positive_ldl(A, order=None):
    """What :func:`cholesky` answers, with SciPy alone: SuperLU's ``LDL^T`` of ``A`` (in
    the symmetric ``order``), or None unless every pivot is positive (not positive
    definite, singular, or pivoted). 9x slower than :func:`cholesky` on a 3D Hessian of
    1e4 nodes; the package's engines used it before ``cvxopt``, and the benchmark's
    SciPy recipe polishes with it (what a user with SciPy would write)."""
    f = factor_symmetric(A, order)
    return f if negative_pivots(f) == 0 else None


class _LDL:
    """A symmetric factorisation ``P A P^T = L D L^T`` by SuperLU in symmetric mode, in
    a given symmetric ordering ``P`` (:func:`fill_reducing_order`) or SuperLU's MMD."""

    def __init__(self, A, order=None):
        A = sparse.csc_matrix(A)
        self.order = None if order is None else np.asarray(order)
        if self.order is not None:
            A = A[self.order][:, self.order].tocsc()
        self.lu = sla.splu(A, permc_spec="NATURAL" if self.order is not None
                           else "MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})
        # with no row pivoting perm_r == perm_c and diag(U) = D
        self.symmetric = bool(np.array_equal(self.lu.perm_r, self.lu.perm_c))
        self.diagonal = self.lu.U.diagonal()

    @property
    def negative(self) -> int:
        """Number of negative eigenvalues of A (Sylvester's law of inertia)."""
        return int(np.sum(self.diagonal < 0))

    def solve(self, b):
        if self.order is None:
            return self.lu.solve(b)
        out = np.empty_like(b)
        out[self.order] = self.lu.solve(b[self.order])
        return out


def factor_symmetric(A, order=None):
    """Factorise a sparse symmetric matrix as ``L D L^T`` (SuperLU, in the symmetric
    ``order``, if given; ``solve`` and ``negative``); None if it is (numerically)
    singular."""
    try:
        return _LDL(A, order)
    except RuntimeError:  # "Factor is exactly singular"
        return None


def negative_pivots(f) -> int | None:
    """The negative pivots of a :func:`factor_symmetric` factorisation ``f`` (the number
    of negative eigenvalues of its matrix, Sylvester's law), or None if it is singular
    (``f`` None) or had to pivot (then the count is not certain)."""
    if f is None or not f.symmetric:
        return None
    return f.negative


def inertia(A, order=None) -> int | None:
    """Number of negative eigenvalues of a sparse symmetric nonsingular matrix ``A`` (by
    the signs of the pivots of its ``LDL^T`` factorisation, in the symmetric ``order``
    if given), or None if the factorisation is singular or had to pivot
    (:func:`negative_pivots`)."""
    return negative_pivots(factor_symmetric(A, order))
