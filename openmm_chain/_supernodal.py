"""A compiled solve with a sparse Cholesky factor, all right-hand sides in one pass.

Contract: :class:`PackedFactor` takes CHOLMOD's factor ``P A P^T = L L^T`` out of cvxopt
(:meth:`PackedFactor.from_cvxopt`) and solves ``A x = b`` for ``b`` of shape (n,) or
(n, k) (:meth:`PackedFactor.solve`), to round-off what CHOLMOD's own solve gives. No
physics and no choice of factorisation here: :mod:`openmm_chain.factorize` makes the
factor and decides when to pack it.

Why. cvxopt's ``cholmod.solve`` solves one column at a time, so the ``d`` right-hand
sides of the springs' preconditioner in every L-BFGS iteration (:mod:`openmm_chain.minimize`)
stream the whole factor ``d`` times. Here the columns travel together, in lanes of three
(one or two columns cost what three do), and the factor is read once per lane group
(measured on the preconditioner of a 3D fcc ball of 1e4 nodes, 1.35e6 nonzeros in
``L``: 2.6 ms against CHOLMOD's 4.1 ms for the three columns on the first development
machine, before the loops were vectorised; 1.2 ms now, on another: docs/benchmarks_nd.md).

How. ``L`` comes out of CHOLMOD as compressed columns. Column ``j + 1`` joins column
``j``'s group when its rows are ``j``'s without row ``j`` (CHOLMOD's supernodes;
:func:`supernodes` compares each pattern, so it does not rely on how CHOLMOD built the
factor): the columns of a group share a dense triangle and their rows below it. Each
group is stored as its dense lower-triangular diagonal block, row by row, then its rows
below, column by column (:func:`pack`): the forward solve then updates the rows below by
``axpy``s down the columns, and the backward solve takes the columns' dot products with
the solution gathered at those rows, both over contiguous memory.

Two threads. A large factor (:data:`PARALLEL_VALUES`) is solved with over two threads
where the process may use two cores (:func:`_threads`; ``OPENMM_CHAIN_THREADS=1`` keeps
one). The supernodes are numbered in postorder (CHOLMOD's), so below the chain that
leads from the root to the first supernode with several children, those children's
subtrees are contiguous ranges; :func:`split_in_two` cuts them into two parts with about
the same number of values, and neither part touches the other's columns. Forwards, both
parts run at once, the second recording its updates of the rows above them
(:func:`_forward`'s ``defer_from``), which are applied after the first part's, in the
order they were made (:func:`_replay`): every row receives the same operations in the
same order as in one thread, so the answer has the same bits. Then the chain above, one
thread; backwards, the chain, then both parts at once (each reads only rows above it).
The chain is ~16 % of the values of a 3D network's preconditioner, which bounds the gain:
measured on the springs of a 3D fcc ball of 1e5 nodes (3.3e7 values, three columns,
an AMD EPYC), 59 ms on one thread against 48 ms on two (docs/benchmarks_nd.md): with
the loops vectorised, the solve is bound by reading the factor, which two cores share.

Vectorised. Inside the loops every index runs from 0 over a view (a supernode's part of
``y``, a row or a column of its values): numba tests an index it cannot prove
non-negative for wraparound on every access, and with ``vals[base + cc]`` the loops did
not vectorise (on the same machine the old loops took 140 ms on one thread and 109 ms
on two; for 1e4 nodes, one thread, 7.2 ms, against 1.2 ms now).

Round-off. The loops are compiled with reassociation and fused multiply-adds allowed
(``fastmath={"reassoc", "contract"}``) so that the dot products vectorise: the sums run
in another order than CHOLMOD's, and the last bits depend on the processor's vector
width. A solve is still deterministic on a given machine (fixed order, one thread or
two).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ._loops import _jit

__all__ = ["PackedFactor", "supernodes", "pack", "supernodal_parents", "split_in_two"]

#: What the solve's loops may do with floating point: reassociate (vectorised dot
#: products) and fuse multiply-adds. Never assume finite values (no ``nnan``/``ninf``).
_FASTMATH = {"reassoc", "contract"}


@_jit
def supernodes(indptr, indices):
    """First column of each supernode of the lower-triangular CSC ``L`` (diagonal first
    in each column, rows sorted), and ``n`` at the end: column ``j + 1`` joins column
    ``j``'s supernode when its rows are ``j``'s without row ``j``."""
    n = indptr.size - 1
    if n == 0:  # no columns, no supernodes: only the end
        return np.zeros(1, dtype=np.int64)
    starts = np.empty(n + 1, dtype=np.int64)
    count = 0
    starts[count] = 0
    count += 1
    for j in range(n - 1):
        a0, a1 = indptr[j] + 1, indptr[j + 1]
        b0, b1 = indptr[j + 1], indptr[j + 2]
        same = a1 > a0 and (a1 - a0) == (b1 - b0) and indices[a0] == j + 1
        if same:
            for t in range(a1 - a0):
                if indices[a0 + t] != indices[b0 + t]:
                    same = False
                    break
        if not same:
            starts[count] = j + 1
            count += 1
    starts[count] = n
    return starts[:count + 1].copy()


@_jit
def pack(indptr, indices, data, starts):
    """The supernodes of ``L`` (CSC) in the solve's layout.

    Returns
    -------
    vals : ndarray, float64
        Per supernode of ``ns`` columns and ``nr`` rows (``ns`` on the diagonal): its
        lower-triangular diagonal block row by row (row ``c`` holds ``c + 1`` values),
        then its ``nr - ns`` rows below, column by column.
    vptr : ndarray, int64
        Where each supernode's values start in ``vals`` (and the end).
    rows : ndarray, int32
        Each supernode's rows, the diagonal ones first.
    rptr : ndarray, int64
        Where each supernode's rows start in ``rows`` (and the end).
    """
    nsup = starts.size - 1
    vptr = np.zeros(nsup + 1, dtype=np.int64)
    rptr = np.zeros(nsup + 1, dtype=np.int64)
    for s in range(nsup):
        ns = starts[s + 1] - starts[s]
        nr = indptr[starts[s] + 1] - indptr[starts[s]]
        vptr[s + 1] = vptr[s] + ns * (ns + 1) // 2 + (nr - ns) * ns
        rptr[s + 1] = rptr[s] + nr
    vals = np.empty(vptr[nsup])
    rows = np.empty(rptr[nsup], dtype=np.int32)
    for s in range(nsup):
        c0 = starts[s]
        ns = starts[s + 1] - c0
        p0 = indptr[c0]
        nr = indptr[c0 + 1] - p0
        for r in range(nr):
            rows[rptr[s] + r] = indices[p0 + r]
        below = vptr[s] + ns * (ns + 1) // 2
        for c in range(ns):
            q0 = indptr[c0 + c] - c  # column c0 + c holds rows c..nr-1 of the supernode
            for r in range(c, ns):
                vals[vptr[s] + r * (r + 1) // 2 + c] = data[q0 + r]
            for r in range(ns, nr):
                vals[below + c * (nr - ns) + (r - ns)] = data[q0 + r]
    return vals, vptr, rows, rptr


@_jit(fastmath=_FASTMATH, inline="always")
def _dot3(v, u0, u1, u2, n):
    """The dot products of ``v[:n]`` with ``u0[:n]``, ``u1[:n]`` and ``u2[:n]``, in one
    pass over ``v`` (inlined into the solve's loops, where it vectorises)."""
    a0 = 0.0
    a1 = 0.0
    a2 = 0.0
    for k in range(n):
        w = v[k]
        a0 += w * u0[k]
        a1 += w * u1[k]
        a2 += w * u2[k]
    return a0, a1, a2


@_jit(fastmath=_FASTMATH)
def _forward(vals, vptr, rows, rptr, starts, s0, s1, defer_from, y0, y1, y2, t0, t1, t2,
             di, d0, d1, d2):
    """``L z = y`` over supernodes ``s0 .. s1 - 1`` in order, for three right-hand sides
    ``y0, y1, y2`` (permuted), in place; ``t0, t1, t2``: scratch as long as the longest
    supernode's rows. An update of a row ``>= defer_from`` is not applied but recorded,
    in order, in ``di`` (the row) and ``d0, d1, d2`` (the amounts; :func:`_replay` applies
    them); returns how many were recorded.

    The inner loops index views from 0 (a supernode's part of ``y``, a row or column of
    its values): an index numba cannot prove non-negative gets a wraparound test on
    every access, which kept these loops from vectorising (3D fcc ball of 1e5 nodes:
    the dot products of the diagonal blocks ran at ~4.8 ns a value instead of ~0.6)."""
    p = 0
    for s in range(s0, s1):
        c0 = starts[s]
        ns = starts[s + 1] - c0
        v0 = vptr[s]
        r0 = rptr[s]
        nb = rptr[s + 1] - r0 - ns
        z0 = y0[c0:c0 + ns]
        z1 = y1[c0:c0 + ns]
        z2 = y2[c0:c0 + ns]
        for c in range(ns):
            row = vals[v0 + c * (c + 1) // 2:v0 + (c + 1) * (c + 2) // 2]
            a0, a1, a2 = _dot3(row, z0, z1, z2, c)
            dv = row[c]
            z0[c] = (z0[c] - a0) / dv
            z1[c] = (z1[c] - a1) / dv
            z2[c] = (z2[c] - a2) / dv
        if nb == 0:
            continue
        block = vals[v0 + ns * (ns + 1) // 2:vptr[s + 1]]
        u0 = t0[:nb]
        u1 = t1[:nb]
        u2 = t2[:nb]
        for r in range(nb):
            u0[r] = 0.0
            u1[r] = 0.0
            u2[r] = 0.0
        for c in range(ns):
            col = block[c * nb:(c + 1) * nb]
            x0 = z0[c]
            x1 = z1[c]
            x2 = z2[c]
            for r in range(nb):
                v = col[r]
                u0[r] += v * x0
                u1[r] += v * x1
                u2[r] += v * x2
        below = rows[r0 + ns:r0 + ns + nb]
        for r in range(nb):
            i = below[r]
            if i >= defer_from:
                di[p] = i
                d0[p] = u0[r]
                d1[p] = u1[r]
                d2[p] = u2[r]
                p += 1
            else:
                y0[i] -= u0[r]
                y1[i] -= u1[r]
                y2[i] -= u2[r]
    return p


@_jit
def _replay(count, di, d0, d1, d2, y0, y1, y2):
    """Apply the first ``count`` updates :func:`_forward` recorded, in their order."""
    for p in range(count):
        i = di[p]
        y0[i] -= d0[p]
        y1[i] -= d1[p]
        y2[i] -= d2[p]


@_jit(fastmath=_FASTMATH)
def _backward(vals, vptr, rows, rptr, starts, s1, s0, y0, y1, y2, t0, t1, t2):
    """``L^T x = z`` over supernodes ``s1 - 1`` down to ``s0``, in place (as
    :func:`_forward`, views indexed from 0)."""
    for s in range(s1 - 1, s0 - 1, -1):
        c0 = starts[s]
        ns = starts[s + 1] - c0
        v0 = vptr[s]
        r0 = rptr[s]
        nb = rptr[s + 1] - r0 - ns
        z0 = y0[c0:c0 + ns]
        z1 = y1[c0:c0 + ns]
        z2 = y2[c0:c0 + ns]
        if nb > 0:
            block = vals[v0 + ns * (ns + 1) // 2:vptr[s + 1]]
            u0 = t0[:nb]
            u1 = t1[:nb]
            u2 = t2[:nb]
            below = rows[r0 + ns:r0 + ns + nb]
            for r in range(nb):
                i = below[r]
                u0[r] = y0[i]
                u1[r] = y1[i]
                u2[r] = y2[i]
            for c in range(ns):
                col = block[c * nb:(c + 1) * nb]
                a0, a1, a2 = _dot3(col, u0, u1, u2, nb)
                z0[c] -= a0
                z1[c] -= a1
                z2[c] -= a2
        for c in range(ns - 1, -1, -1):
            row = vals[v0 + c * (c + 1) // 2:v0 + (c + 1) * (c + 2) // 2]
            dv = row[c]
            x0 = z0[c] / dv
            x1 = z1[c] / dv
            x2 = z2[c] / dv
            z0[c] = x0
            z1[c] = x1
            z2[c] = x2
            for cc in range(c):
                v = row[cc]
                z0[cc] -= v * x0
                z1[cc] -= v * x1
                z2[cc] -= v * x2


@_jit
def _permute_in(b, g, perm, y):
    """Lanes ``y[0..2]`` = columns ``g .. g + 2`` of ``b`` in the factor's order
    (``(P b)_i = b_perm[i]``); a lane past ``b``'s last column is zero."""
    n, k = b.shape
    for lane in range(3):
        if g + lane < k:
            for i in range(n):
                y[lane, i] = b[perm[i], g + lane]
        else:
            y[lane, :] = 0.0


@_jit
def _permute_out(y, g, perm, out):
    n, k = out.shape
    for lane in range(min(3, k - g)):
        for i in range(n):
            out[perm[i], g + lane] = y[lane, i]


@_jit
def _solve(vals, vptr, rows, rptr, starts, longest, perm, b):
    """``A^-1 b`` for ``b`` (n, k), C order, in one thread: lanes of three columns,
    permuted in and out. ``longest``: the most rows of a supernode (the scratch's
    length)."""
    n, k = b.shape
    nsup = starts.size - 1
    out = np.empty((n, k))
    y = np.empty((3, n))
    t = np.empty((3, longest))
    di = np.empty(0, dtype=np.int32)
    dd = np.empty((3, 0))
    for g in range(0, k, 3):
        _permute_in(b, g, perm, y)
        _forward(vals, vptr, rows, rptr, starts, 0, nsup, n, y[0], y[1], y[2],
                 t[0], t[1], t[2], di, dd[0], dd[1], dd[2])
        _backward(vals, vptr, rows, rptr, starts, nsup, 0, y[0], y[1], y[2],
                  t[0], t[1], t[2])
        _permute_out(y, g, perm, out)
    return out


@_jit
def supernodal_parents(starts, rows, rptr):
    """Each supernode's parent in the elimination tree (the supernode holding its first
    row below the diagonal block), -1 at a root."""
    nsup = starts.size - 1
    col = np.empty(starts[nsup], dtype=np.int64)
    for s in range(nsup):
        for c in range(starts[s], starts[s + 1]):
            col[c] = s
    parent = np.full(nsup, -1, dtype=np.int64)
    for s in range(nsup):
        ns = starts[s + 1] - starts[s]
        if rptr[s + 1] - rptr[s] > ns:
            parent[s] = col[rows[rptr[s] + ns]]
    return parent


def split_in_two(starts, vptr, rows, rptr):
    """Supernodes ``(m, v)`` that split the solve over two threads: ``[0, m)`` and
    ``[m, v)`` are unions of whole subtrees of the elimination tree, neither holding an
    ancestor of the other, and ``[v, nsup)`` is the chain above them (from a root down
    to the first supernode with several children); chosen so that the larger of the two
    parts holds the fewest values. None where the supernodes are not numbered in
    postorder (each subtree contiguous, parents after children: CHOLMOD's) or there is
    nothing to split."""
    nsup = starts.size - 1
    if nsup < 2:
        return None
    parent = supernodal_parents(starts, rows, rptr)
    index = np.arange(nsup)
    if np.any((parent != -1) & (parent <= index)):
        return None
    work = np.diff(vptr).astype(float)
    subtree = work.copy()
    first = index.copy()  # the first supernode of each subtree
    for s in range(nsup):  # children before parents
        p = parent[s]
        if p >= 0:
            subtree[p] += subtree[s]
            first[p] = min(first[p], first[s])
    roots = np.flatnonzero(parent == -1)
    if roots.size > 1:  # a forest: the roots are the children, nothing above them
        v, children = nsup, roots
    else:
        v = int(roots[0])
        children = np.flatnonzero(parent == v)
        while children.size == 1:
            v = int(children[0])
            children = np.flatnonzero(parent == v)
        if children.size == 0:
            return None
    if (np.any(first[children] != np.concatenate([[0], children[:-1] + 1]))
            or children[-1] + 1 != v):
        return None  # not postordered after all
    below = np.cumsum(subtree[children])
    cut = int(np.argmin(np.maximum(below[:-1], below[-1] - below[:-1])))
    return int(children[cut] + 1), int(v)


#: Values in a factor from which :meth:`PackedFactor.solve` runs over two threads (below,
#: the threads' hand-offs cost more than they save).
PARALLEL_VALUES = 1_000_000


def _threads() -> int:
    """Threads the solve may use: 2 where this process may run on two or more cores,
    unless ``OPENMM_CHAIN_THREADS`` says otherwise (1: one thread)."""
    setting = os.environ.get("OPENMM_CHAIN_THREADS", "").strip()
    if setting:
        try:
            return max(int(setting), 1)
        except ValueError:
            raise ValueError(f"OPENMM_CHAIN_THREADS: expected a whole number of threads, "
                             f"found {setting!r}") from None
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


_POOL = (None, None)  # (the process that made it, the executor)


def _pool():
    """One worker thread for the solve's first part, made once per process (again in a
    forked child, which inherits the executor but not its thread)."""
    global _POOL
    pid, pool = _POOL
    if pool is None or pid != os.getpid():
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="openmm_chain-solve")
        _POOL = (os.getpid(), pool)
    return pool


class PackedFactor:
    """``P A P^T = L L^T`` with ``L`` in the compiled solve's layout (:func:`pack`).
    Made by :meth:`from_cvxopt`; :meth:`solve` solves ``A x = b``."""

    def __init__(self, perm, starts, vals, vptr, rows, rptr):
        self.perm, self.starts = perm, starts
        self.vals, self.vptr, self.rows, self.rptr = vals, vptr, rows, rptr
        self.n = int(perm.size)
        self._longest = int(max(np.max(np.diff(rptr), initial=0), 1))
        _threads()  # a bad OPENMM_CHAIN_THREADS is refused here, whatever the size
        self._split = split_in_two(starts, vptr, rows, rptr)
        self._deferred = 0
        if self._split is not None:
            m, v = self._split
            top = starts[v]  # the first column above the two parts
            self._deferred = int(np.sum(rows[rptr[m]:rptr[v]] >= top))

    @classmethod
    def from_cvxopt(cls, factor, n: int, diagonal):
        """Take ``L`` and ``P`` out of cvxopt's CHOLMOD ``factor`` of an ``n x n`` matrix
        whose diagonal is ``diagonal``. The factor is consumed: cvxopt's
        ``cholmod.getfactor`` turns it into a symbolic one, which cvxopt can no longer
        solve with.

        Raises ``RuntimeError`` if what comes out is not ``L L^T`` of that matrix in
        the order ``P``, as far as its diagonal tells (``sum_j L_ij^2 = A_perm[i],
        perm[i]``: a necessary condition), e.g. ``L D L^T``, which CHOLMOD hands back
        where ``cvxopt.cholmod.options["supernodal"]`` has been set to a simplicial
        factorisation."""
        from cvxopt import cholmod, matrix

        probe = matrix(np.arange(n, dtype=float))
        cholmod.solve(factor, probe, sys=7)  # CHOLMOD_P: x = P b
        perm = np.rint(np.array(probe).ravel()).astype(np.int64)
        colptr, rowind, values = cholmod.getfactor(factor).CCS
        indptr = np.array(colptr, dtype=np.int64).ravel()
        indices = np.array(rowind, dtype=np.int32).ravel()
        data = np.array(values, dtype=float).ravel()
        increasing = np.diff(indices) > 0
        increasing[indptr[1:-1] - 1] = True  # where one column ends and the next begins
        ll = np.bincount(indices, weights=data * data, minlength=n)
        a = np.asarray(diagonal, dtype=float)[perm]
        if not (np.array_equal(indices[indptr[:-1]], np.arange(n)) and np.all(increasing)
                and np.allclose(ll, a, rtol=1e-10, atol=0.0)):
            raise RuntimeError("CHOLMOD's factor: expected L L^T in the order P with the "
                               "diagonal first in each column, found something else")
        starts = supernodes(indptr, indices)
        vals, vptr, rows, rptr = pack(indptr, indices, data, starts)
        return cls(perm, starts, vals, vptr, rows, rptr)

    def solve(self, b):
        """``A^-1 b`` for ``b`` of shape (n,) or (n, k)."""
        b = np.asarray(b, dtype=float)
        if b.ndim not in (1, 2) or b.shape[0] != self.n:
            raise ValueError(f"b: expected shape ({self.n},) or ({self.n}, k), found "
                             f"{b.shape}")
        b2 = np.ascontiguousarray(b[:, None] if b.ndim == 1 else b)
        if self._split is not None and self.vals.size >= PARALLEL_VALUES and _threads() > 1:
            x = self._solve_two(b2)
        else:
            x = _solve(self.vals, self.vptr, self.rows, self.rptr, self.starts,
                       self._longest, self.perm, b2)
        return x.reshape(b.shape)

    def _solve_two(self, b):
        """:func:`_solve` over two threads, the same bits: the two parts of
        :func:`split_in_two` at once, the second's updates of the rows above them
        recorded and applied after the first's (the order of the one-thread solve),
        then the chain above; backwards, the chain, then the two parts at once."""
        n, k = b.shape
        m, v = self._split
        nsup = self.starts.size - 1
        top = int(self.starts[v])
        f = (self.vals, self.vptr, self.rows, self.rptr, self.starts)
        out = np.empty((n, k))
        y = np.empty((3, n))
        ta, tb = np.empty((3, self._longest)), np.empty((3, self._longest))
        di = np.empty(self._deferred, dtype=np.int32)
        dd = np.empty((3, self._deferred))
        none_i, none_d = np.empty(0, dtype=np.int32), np.empty((3, 0))
        pool = _pool()
        for g in range(0, k, 3):
            _permute_in(b, g, self.perm, y)
            first = pool.submit(_forward, *f, 0, m, n, y[0], y[1], y[2], ta[0], ta[1],
                                ta[2], none_i, none_d[0], none_d[1], none_d[2])
            count = _forward(*f, m, v, top, y[0], y[1], y[2], tb[0], tb[1], tb[2],
                             di, dd[0], dd[1], dd[2])
            first.result()
            _replay(count, di, dd[0], dd[1], dd[2], y[0], y[1], y[2])
            _forward(*f, v, nsup, n, y[0], y[1], y[2], tb[0], tb[1], tb[2],
                     none_i, none_d[0], none_d[1], none_d[2])
            _backward(*f, nsup, v, y[0], y[1], y[2], tb[0], tb[1], tb[2])
            first = pool.submit(_backward, *f, m, 0, y[0], y[1], y[2], ta[0], ta[1], ta[2])
            _backward(*f, v, m, y[0], y[1], y[2], tb[0], tb[1], tb[2])
            first.result()
            _permute_out(y, g, self.perm, out)
        return out
