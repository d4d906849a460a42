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
``L``: 2.6 ms against CHOLMOD's 4.1 ms for the three columns; docs/benchmarks_nd.md).

How. ``L`` comes out of CHOLMOD as compressed columns. Column ``j + 1`` joins column
``j``'s group when its rows are ``j``'s without row ``j`` (CHOLMOD's supernodes;
:func:`supernodes` compares each pattern, so it does not rely on how CHOLMOD built the
factor): the columns of a group share a dense triangle and their rows below it. Each
group is stored as its dense lower-triangular diagonal block, row by row, then its rows
below, column by column (:func:`pack`): the forward solve then updates the rows below by
``axpy``s down the columns, and the backward solve takes the columns' dot products with
the solution gathered at those rows, both over contiguous memory.

Round-off. The loops are compiled with reassociation and fused multiply-adds allowed
(``fastmath={"reassoc", "contract"}``) so that the dot products vectorise: the sums run
in another order than CHOLMOD's, and the last bits depend on the processor's vector
width. A solve is still deterministic on a given machine (one thread, fixed order).
"""

from __future__ import annotations

import numpy as np

from ._loops import _jit

__all__ = ["PackedFactor", "supernodes", "pack"]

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


@_jit(fastmath=_FASTMATH)
def _solve_lanes(vals, vptr, rows, rptr, starts, y0, y1, y2, t0, t1, t2):
    """``L L^T x = y`` for three right-hand sides ``y0, y1, y2`` (permuted), in place;
    ``t0, t1, t2``: scratch as long as the longest supernode's rows."""
    nsup = starts.size - 1
    for s in range(nsup):  # forward: L z = y
        c0 = starts[s]
        ns = starts[s + 1] - c0
        v0 = vptr[s]
        r0 = rptr[s]
        nb = rptr[s + 1] - r0 - ns
        for c in range(ns):
            base = v0 + c * (c + 1) // 2
            a0 = 0.0
            a1 = 0.0
            a2 = 0.0
            for cc in range(c):
                v = vals[base + cc]
                a0 += v * y0[c0 + cc]
                a1 += v * y1[c0 + cc]
                a2 += v * y2[c0 + cc]
            dv = vals[base + c]
            y0[c0 + c] = (y0[c0 + c] - a0) / dv
            y1[c0 + c] = (y1[c0 + c] - a1) / dv
            y2[c0 + c] = (y2[c0 + c] - a2) / dv
        if nb == 0:
            continue
        below = v0 + ns * (ns + 1) // 2
        for r in range(nb):
            t0[r] = 0.0
            t1[r] = 0.0
            t2[r] = 0.0
        for c in range(ns):
            base = below + c * nb
            x0 = y0[c0 + c]
            x1 = y1[c0 + c]
            x2 = y2[c0 + c]
            for r in range(nb):
                v = vals[base + r]
                t0[r] += v * x0
                t1[r] += v * x1
                t2[r] += v * x2
        for r in range(nb):
            i = rows[r0 + ns + r]
            y0[i] -= t0[r]
            y1[i] -= t1[r]
            y2[i] -= t2[r]
    for s in range(nsup - 1, -1, -1):  # backward: L^T x = z
        c0 = starts[s]
        ns = starts[s + 1] - c0
        v0 = vptr[s]
        r0 = rptr[s]
        nb = rptr[s + 1] - r0 - ns
        below = v0 + ns * (ns + 1) // 2
        for r in range(nb):
            i = rows[r0 + ns + r]
            t0[r] = y0[i]
            t1[r] = y1[i]
            t2[r] = y2[i]
        for c in range(ns):
            base = below + c * nb
            a0 = 0.0
            a1 = 0.0
            a2 = 0.0
            for r in range(nb):
                v = vals[base + r]
                a0 += v * t0[r]
                a1 += v * t1[r]
                a2 += v * t2[r]
            y0[c0 + c] -= a0
            y1[c0 + c] -= a1
            y2[c0 + c] -= a2
        for c in range(ns - 1, -1, -1):
            base = v0 + c * (c + 1) // 2
            dv = vals[base + c]
            x0 = y0[c0 + c] / dv
            x1 = y1[c0 + c] / dv
            x2 = y2[c0 + c] / dv
            y0[c0 + c] = x0
            y1[c0 + c] = x1
            y2[c0 + c] = x2
            for cc in range(c):
                v = vals[base + cc]
                y0[c0 + cc] -= v * x0
                y1[c0 + cc] -= v * x1
                y2[c0 + cc] -= v * x2


@_jit
def _solve(vals, vptr, rows, rptr, starts, longest, perm, b):
    """``A^-1 b`` for ``b`` (n, k), C order: lanes of three columns, permuted in and
    out (``(P b)_i = b_perm[i]``); a lane left over in the last group is zero.
    ``longest``: the most rows of a supernode (the scratch's length)."""
    n, k = b.shape
    out = np.empty((n, k))
    y = np.empty((3, n))
    t = np.empty((3, longest))
    for g in range(0, k, 3):
        for lane in range(3):
            if g + lane < k:
                for i in range(n):
                    y[lane, i] = b[perm[i], g + lane]
            else:
                y[lane, :] = 0.0
        _solve_lanes(vals, vptr, rows, rptr, starts, y[0], y[1], y[2], t[0], t[1], t[2])
        for lane in range(min(3, k - g)):
            for i in range(n):
                out[perm[i], g + lane] = y[lane, i]
    return out


class PackedFactor:
    """``P A P^T = L L^T`` with ``L`` in the compiled solve's layout (:func:`pack`).
    Made by :meth:`from_cvxopt`; :meth:`solve` solves ``A x = b``."""

    def __init__(self, perm, starts, vals, vptr, rows, rptr):
        self.perm, self.starts = perm, starts
        self.vals, self.vptr, self.rows, self.rptr = vals, vptr, rows, rptr
        self.n = int(perm.size)
        self._longest = int(max(np.max(np.diff(rptr), initial=0), 1))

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
        x = _solve(self.vals, self.vptr, self.rows, self.rptr, self.starts, self._longest,
                   self.perm, np.ascontiguousarray(b[:, None] if b.ndim == 1 else b))
        return x.reshape(b.shape)
