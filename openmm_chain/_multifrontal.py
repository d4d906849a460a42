"""A supernodal Cholesky factorisation whose dense work runs in threaded BLAS.

Contract: :func:`factorize` takes a sparse symmetric matrix and a symmetric order and
returns a :class:`SupernodalFactor` (``P A P^T = L L^T``; :meth:`SupernodalFactor.solve`
solves ``A x = b`` for one or many columns), or None where ``A`` is not numerically
positive definite (a pivot fails). :func:`analyse` is its symbolic half: CHOLMOD's own
supernodal analysis (through cvxopt), so the supernodes, the fill and the order are
CHOLMOD's. Nothing here knows about networks; :mod:`openmm_chain.factorize` decides when
to use it.

Why. cvxopt's CHOLMOD calls the OpenBLAS its wheel bundles, which is built single
threaded, so a factorisation uses one core of two. On the large 3D Hessians the work is
in a few dense blocks (the relaxed fcc ball of 1e5 nodes: 7.2e12 flops, half of them in
3 of its 13,459 supernodes, 90 % in 29), exactly where a threaded BLAS pays. Here the
numeric factorisation is redone multifrontally (Duff and Reid, ACM TOMS 9, 302 (1983);
Liu, SIAM Rev. 34, 82 (1992)) on CHOLMOD's supernodes: each supernode's front is
assembled from ``A`` and its children's update matrices (compiled loops), then
``potrf``, ``trsm`` and ``syrk`` from SciPy's LAPACK/BLAS, threaded (``threads``).

Round-off. Another order of the same sums than CHOLMOD's: the factor agrees with
CHOLMOD's to round-off, not to the bit; it is deterministic for a given number of
threads on a given machine (OpenBLAS splits a product between threads by blocks of its
result, each entry summed by one thread in a fixed order).
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

import numpy as np
from scipy import sparse

from ._loops import _jit

__all__ = ["Symbolic", "SupernodalFactor", "analyse", "read_analysis", "factorize"]


class _Factor(ctypes.Structure):
    """``cholmod_factor`` (cholmod_core.h, CHOLMOD 2-4), as far as the supernodal
    analysis needs it."""

    _p, _s, _i = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int
    _fields_ = [("n", _s), ("minor", _s), ("Perm", _p), ("ColCount", _p), ("IPerm", _p),
                ("nzmax", _s), ("p", _p), ("i", _p), ("x", _p), ("z", _p), ("nz", _p),
                ("next", _p), ("prev", _p), ("nsuper", _s), ("ssize", _s), ("xsize", _s),
                ("maxcsize", _s), ("maxesize", _s), ("super", _p), ("pi", _p),
                ("px", _p), ("s", _p), ("ordering", _i), ("is_ll", _i), ("is_super", _i),
                ("is_monotonic", _i), ("itype", _i), ("xtype", _i), ("dtype", _i),
                ("useGPU", _i)]


#: ``itype`` of a CHOLMOD object with 64-bit integers (CHOLMOD_LONG).
_CHOLMOD_LONG = 2


@dataclass(frozen=True, eq=False)
class Symbolic:
    """CHOLMOD's supernodal analysis of a matrix: ``perm`` (``L L^T = A[perm][:, perm]``),
    ``starts`` (first column of each supernode, and ``n``), ``rows`` and ``rptr`` (each
    supernode's rows, its own columns first, sorted), ``parent`` (-1 at a root) and
    ``flops`` (of the numeric factorisation)."""

    perm: np.ndarray
    starts: np.ndarray
    rows: np.ndarray
    rptr: np.ndarray
    parent: np.ndarray
    flops: float

    @property
    def n(self) -> int:
        return int(self.perm.size)


def _int64(address, count: int) -> np.ndarray:
    pointer = ctypes.cast(address, ctypes.POINTER(ctypes.c_int64))
    return np.ctypeslib.as_array(pointer, shape=(count,)).copy()


def analyse(A, order) -> Symbolic:
    """CHOLMOD's supernodal symbolic analysis of the sparse symmetric ``A`` (its lower
    triangle is read) in the symmetric ``order`` (CHOLMOD keeps it or one of its own
    with less fill, and postorders it). Raises ``RuntimeError`` where what CHOLMOD hands
    back is not a supernodal analysis with 64-bit indices (a cvxopt built against
    another CHOLMOD layout)."""
    from cvxopt import cholmod, matrix, spmatrix

    L = sparse.tril(sparse.csr_matrix(A)).tocoo()
    n = A.shape[0]
    As = spmatrix(matrix(np.ascontiguousarray(L.data, dtype=float)),
                  matrix(L.row.astype(np.int64)), matrix(L.col.astype(np.int64)), (n, n))
    capsule = cholmod.symbolic(As, p=matrix(np.asarray(order, dtype=np.int64)), uplo="L")
    analysis = read_analysis(capsule)
    if analysis is None:
        raise RuntimeError(f"CHOLMOD's analysis: expected a supernodal one with 64-bit "
                           f"indices of {n} columns, found another")
    return analysis


def read_analysis(capsule, min_flops: float = 0.0) -> Symbolic | None:
    """:class:`Symbolic` out of cvxopt's CHOLMOD factor ``capsule`` (a symbolic one, of
    ``cvxopt.cholmod.symbolic``), copied; None where it is not a supernodal analysis with
    64-bit indices, or its supernodes are inconsistent (a cvxopt built against a CHOLMOD
    whose ``cholmod_factor`` has another layout), or its numeric factorisation takes
    fewer than ``min_flops`` (then nothing but the supernodes' sizes is read)."""
    name = ctypes.pythonapi.PyCapsule_GetName
    name.restype, name.argtypes = ctypes.c_char_p, [ctypes.py_object]
    pointer = ctypes.pythonapi.PyCapsule_GetPointer
    pointer.restype, pointer.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
    if type(capsule).__name__ != "PyCapsule" or name(capsule) != b"CHOLMOD FACTOR D L":
        return None
    f = _Factor.from_address(pointer(capsule, name(capsule)))
    n = int(f.n)
    if not (f.is_super == 1 and f.itype == _CHOLMOD_LONG and 0 < f.nsuper <= n):
        return None
    ns = int(f.nsuper)
    starts = _int64(f.super, ns + 1)
    rptr = _int64(f.pi, ns + 1)
    if not (starts[0] == 0 and starts[-1] == n and rptr[0] == 0
            and rptr[-1] == f.ssize):
        return None
    k = np.diff(starts).astype(float)
    m = np.diff(rptr).astype(float)
    if not (np.all(k > 0) and np.all(m >= k)):
        return None
    flops = float(np.sum(k ** 3 / 3.0 + (m - k) * k * k + (m - k) ** 2 * k))
    if flops < min_flops:
        return None
    rows = _int64(f.s, int(rptr[-1]))
    perm = _int64(f.Perm, n)
    if not (np.array_equal(np.sort(perm), np.arange(n))
            and np.all((rows >= 0) & (rows < n))):
        return None
    parent = _parents(starts, rows, rptr)
    return Symbolic(perm, starts, rows, rptr, parent, flops)


@_jit
def _parents(starts, rows, rptr):
    """Each supernode's parent: the one that holds its first row below its own columns
    (-1 at a root)."""
    ns = starts.size - 1
    owner = np.empty(starts[ns], dtype=np.int64)
    for s in range(ns):
        for c in range(starts[s], starts[s + 1]):
            owner[c] = s
    parent = np.full(ns, -1, dtype=np.int64)
    for s in range(ns):
        k = starts[s + 1] - starts[s]
        if rptr[s + 1] - rptr[s] > k:
            parent[s] = owner[rows[rptr[s] + k]]
    return parent


@_jit
def _assemble(front, c0, k, indptr, indices, data, pos):
    """Add the columns ``c0 .. c0 + k - 1`` of the permuted lower triangle of ``A``
    (CSC) into the supernode's columns ``front`` (m x k; ``pos``: global row -> row of
    the front)."""
    for c in range(k):
        for q in range(indptr[c0 + c], indptr[c0 + c + 1]):
            front[pos[indices[q]], c] += data[q]


@_jit
def _extend_add(front, update, U, rel, k, j0, j1):
    """Add columns ``j0 .. j1 - 1`` of a child's update matrix ``U`` (its lower
    triangle) into the parent: a column whose row ``rel`` in the parent is one of the
    parent's own ``k`` columns goes into ``front`` (m x k), the others into ``update``
    (the parent's update matrix, rows and columns from ``k``). ``rel`` is increasing, so
    the lower triangle maps into the lower triangle."""
    mu = rel.size
    for j in range(j0, j1):
        cj = rel[j]
        if cj < k:
            for i in range(j, mu):
                front[rel[i], cj] += U[i, j]
        else:
            for i in range(j, mu):
                update[rel[i] - k, cj - k] += U[i, j]


class SupernodalFactor:
    """``P A P^T = L L^T`` by supernodes: ``diag[s]`` (the lower-triangular ``k x k``
    block of supernode ``s``) and ``below[s]`` (its rows below, ``(m - k) x k``). Made
    by :func:`factorize`; :meth:`solve` solves ``A x = b``."""

    def __init__(self, symbolic: Symbolic, diag, below, threads: int):
        self.symbolic, self.diag, self.below = symbolic, diag, below
        self.n = symbolic.n
        self.threads = threads

    @property
    def nonzeros(self) -> int:
        """Entries of ``L`` (the lower triangles of the diagonal blocks and the rows
        below)."""
        return int(sum(d.shape[0] * (d.shape[0] + 1) // 2 + b.size
                       for d, b in zip(self.diag, self.below)))

    def release(self):
        """Free the factor now; :meth:`solve` raises afterwards."""
        self.diag = self.below = None

    def solve(self, b):
        """``A^-1 b`` for ``b`` of shape (n,) or (n, k): forwards then backwards by
        supernodes, each a ``trsm`` and a ``gemm`` over all the columns at once."""
        from scipy.linalg.blas import dgemm, dtrsm
        from threadpoolctl import threadpool_limits

        if self.diag is None:
            raise RuntimeError("this Cholesky factor was released")
        b = np.asarray(b, dtype=float)
        if b.ndim not in (1, 2) or b.shape[0] != self.n:
            raise ValueError(f"b: expected shape ({self.n},) or ({self.n}, k), found "
                             f"{b.shape}")
        sym = self.symbolic
        y = np.asfortranarray(b.reshape(self.n, -1)[sym.perm])
        starts, rows, rptr = sym.starts, sym.rows, sym.rptr
        ns = starts.size - 1
        with threadpool_limits(limits=self.threads, user_api="blas"):
            for s in range(ns):
                c0, c1 = starts[s], starts[s + 1]
                z = dtrsm(1.0, self.diag[s], y[c0:c1], lower=1)
                y[c0:c1] = z
                if self.below[s].size:
                    r = rows[rptr[s] + (c1 - c0):rptr[s + 1]]
                    y[r] -= dgemm(1.0, self.below[s], z)
            for s in range(ns - 1, -1, -1):
                c0, c1 = starts[s], starts[s + 1]
                z = y[c0:c1]
                if self.below[s].size:
                    r = rows[rptr[s] + (c1 - c0):rptr[s + 1]]
                    z = z - dgemm(1.0, self.below[s], y[r], trans_a=1)
                y[c0:c1] = dtrsm(1.0, self.diag[s], z, lower=1, trans_a=1)
        x = np.empty_like(y)
        x[sym.perm] = y
        return x.reshape(b.shape)


def factorize(A, symbolic: Symbolic, threads: int = 1) -> SupernodalFactor | None:
    """The numeric factorisation of the sparse symmetric ``A`` (its lower triangle is
    read) on ``symbolic`` (:func:`analyse` of a matrix with ``A``'s pattern), the dense
    work on ``threads`` BLAS threads; None where a pivot is not positive (``A`` is not
    numerically positive definite)."""
    from scipy.linalg.blas import dsyrk, dtrsm
    from scipy.linalg.lapack import dpotrf
    from threadpoolctl import threadpool_limits

    sym = symbolic
    perm = sym.perm
    Ap = sparse.tril(sparse.csc_matrix(A)[perm][:, perm], format="csc")
    Ap.sort_indices()
    indptr = Ap.indptr.astype(np.int64)
    indices = Ap.indices.astype(np.int64)
    data = Ap.data.astype(float)
    starts, rows, rptr, parent = sym.starts, sym.rows, sym.rptr, sym.parent
    ns = starts.size - 1
    pos = np.zeros(sym.n, dtype=np.int64)
    updates = {}  # supernode -> (its update matrix, its rows below), until the parent
    children = [[] for _ in range(ns)]
    for s in range(ns):
        if parent[s] >= 0:
            children[parent[s]].append(s)
    diag, below = [None] * ns, [None] * ns
    with threadpool_limits(limits=threads, user_api="blas"):
        for s in range(ns):
            c0, c1 = int(starts[s]), int(starts[s + 1])
            k = c1 - c0
            r = rows[rptr[s]:rptr[s + 1]]
            m = r.size
            pos[r] = np.arange(m)
            front = np.zeros((m, k), order="F")
            _assemble(front, c0, k, indptr, indices, data, pos)
            update = np.empty((m - k, m - k), order="F")
            mine = [updates.pop(c) for c in children[s]]
            rels = [pos[cr] for _, cr in mine]
            parts = []
            for (U, _), rel in zip(mine, rels):
                split = int(np.searchsorted(rel, k))
                parts.append(split)
                if split:  # the columns that land in this supernode's own columns
                    _extend_add(front, update, U, rel, k, 0, split)
            L11, info = dpotrf(front[:k], lower=1, clean=1, overwrite_a=0)
            if info != 0:
                return None
            B = np.asfortranarray(front[k:])
            if m > k:
                B = dtrsm(1.0, L11, B, side=1, lower=1, trans_a=1, overwrite_b=1)
                update = dsyrk(-1.0, B, beta=0.0, c=update, lower=1, overwrite_c=1)
            for (U, _), rel, split in zip(mine, rels, parts):
                if split < rel.size:  # the rest, once syrk has written update
                    _extend_add(front, update, U, rel, k, split, rel.size)
            del mine, rels
            diag[s], below[s] = L11, B
            if parent[s] >= 0:
                updates[s] = (update, r[k:])
    return SupernodalFactor(sym, diag, below, threads)
