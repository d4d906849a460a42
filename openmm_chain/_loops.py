"""Compiled gathers and scatters over pairs of masses: the loops of :class:`NdEnergy`.

Contract: :func:`gather` turns positions and pairs ``(i, j)`` into separations
``x_j - x_i`` and distances (optionally only the pairs closer than a cutoff);
:func:`scatter_signed` and :func:`scatter_pairs` add ``coef * sep`` along each pair to
the forces (``+`` at ``j``, ``-`` at ``i``). No physics here: the laws that give
``coef`` stay in :mod:`openmm_chain.potentials`.

Why compiled (numba). A 2D/3D minimisation evaluates the energy thousands of times, and
NumPy spent most of each evaluation on temporaries: on a relaxed 3D fcc ball of 1e4
nodes (4e4 springs, 1.1e5 listed pairs) an evaluation took 7.1 ms, of which the sparse
products, fancy indexing and ``bincount``s were ~4.5 ms; with these loops it takes
1.8 ms (docs/benchmarks_nd.md).

Every sum is done in the order NumPy did it, so that the compiled evaluation gives the
same bits as the NumPy one it replaced (the minimisations follow the same paths and
reach the same minima; tests/test_loops.py holds the loops to the NumPy expressions):

* ``|s|^2`` in the order in which this project's NumPy builds (2.x on x86-64) sum
  ``np.einsum("ij,ij->i", s, s)``: ``s_x^2 + s_y^2`` in 2D, ``(s_x^2 + s_z^2) + s_y^2``
  in 3D (measured; a NumPy that sums otherwise differs in the last bit, and the tests
  say so);
* :func:`scatter_signed` as the product with the transposed signed incidence matrix
  (``B^T f``, CSR): one sum per mass, from 0, over its pairs in their order;
* :func:`scatter_pairs` as ``np.bincount(j, f) - np.bincount(i, f)``: two sums per
  mass, then their difference, added to what the forces hold.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["gather", "scatter_signed", "scatter_pairs"]


def _jit(f=None, **options):
    """``numba.njit(**options)``, its machine code cached on disk (next to this file, or
    in the user's cache folder) so that a process loads it in ~0.3 s instead of
    compiling for ~1.3 s; where neither folder can be written (a read-only install and
    home), numba refuses to cache and each process compiles once instead. Used bare
    (``@_jit``) or with options (``@_jit(fastmath=...)``)."""
    if f is None:
        return lambda g: _jit(g, **options)
    try:
        return njit(cache=True, nogil=True, **options)(f)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return njit(nogil=True, **options)(f)


@_jit
def _norm2(s0, s1, s2, d):
    if d == 3:
        return (s0 * s0 + s2 * s2) + s1 * s1
    return s0 * s0 + s1 * s1


@_jit
def gather(x, i, j, cutoff2):
    """Separations and distances of the pairs ``(i, j)`` at ``x`` (n, d), d in {2, 3}.

    Parameters
    ----------
    x : ndarray, shape (n, d), float64, C order
    i, j : ndarray, shape (m,), int64
    cutoff2 : float
        Keep only the pairs with ``|x_j - x_i|^2 < cutoff2`` (``inf``: keep all, even
        a distance that overflows).

    Returns
    -------
    keep : ndarray, shape (k,), int64
        Indices of the kept pairs, in their order.
    sep : ndarray, shape (k, d)
        ``x_j - x_i`` of the kept pairs.
    r : ndarray, shape (k,)
        Their distances.
    """
    m = i.shape[0]
    d = x.shape[1]
    every = cutoff2 == np.inf
    keep = np.empty(m, dtype=np.int64)
    sep = np.empty((m, d))
    r = np.empty(m)
    k = 0
    for p in range(m):
        a = i[p]
        b = j[p]
        s0 = x[b, 0] - x[a, 0]
        s1 = x[b, 1] - x[a, 1]
        s2 = x[b, 2] - x[a, 2] if d == 3 else 0.0
        r2 = _norm2(s0, s1, s2, d)
        # written at k whether kept or not, k advanced only if kept: no branch to
        # mispredict (about half the listed pairs are beyond the cutoff)
        keep[k] = p
        sep[k, 0] = s0
        sep[k, 1] = s1
        if d == 3:
            sep[k, 2] = s2
        r[k] = r2
        k += 1 if (every or r2 < cutoff2) else 0
    r = r[:k]
    for q in range(k):
        r[q] = np.sqrt(r[q])
    return keep[:k], sep[:k], r


@_jit
def _scatter(plus, minus, i, j, coef, sep):
    """``plus[j] += coef sep`` and ``minus[i] -= coef sep``, pair by pair in order
    (``plus`` and ``minus`` may be the same array)."""
    d = sep.shape[1]
    for p in range(i.shape[0]):
        a = i[p]
        b = j[p]
        for c in range(d):
            f = coef[p] * sep[p, c]
            plus[b, c] += f
            minus[a, c] -= f


@_jit
def scatter_signed(n, i, j, coef, sep):
    """Forces ``F_j += coef sep``, ``F_i -= coef sep`` over the pairs in order, from 0:
    ``B^T (coef sep)`` for the signed incidence matrix ``B`` of the pairs. Returns
    ``F`` (n, d)."""
    forces = np.zeros((n, sep.shape[1]))
    _scatter(forces, forces, i, j, coef, sep)  # one sum per mass
    return forces


@_jit
def scatter_pairs(forces, i, j, coef, sep):
    """``forces += bincount(j, coef sep) - bincount(i, coef sep)``, in place, per
    component."""
    # bincount's two sums per mass, then their difference: the sum at i is kept negated
    # (-(s + f) = (-s) - f and x - y = x + (-y) exactly), the same bits
    n, d = forces.shape
    at_j = np.zeros((n, d))
    minus_at_i = np.zeros((n, d))
    _scatter(at_j, minus_at_i, i, j, coef, sep)
    for a in range(n):
        for c in range(d):
            forces[a, c] += at_j[a, c] + minus_at_i[a, c]
