"""The multifrontal Cholesky on CHOLMOD's analysis (openmm_chain._multifrontal): the
factor it makes is L L^T of the matrix in CHOLMOD's order, it refuses what is not
positive definite, and factorize.cholesky hands large factorisations to it only where
two threads may run."""

import numpy as np
import pytest
from scipy import sparse

from openmm_chain import _multifrontal as mf
from openmm_chain import factorize


def _spd(n_side=14, dim=3, seed=0):
    """A sparse symmetric positive definite matrix with 3 x 3 node blocks (a grid's
    springs with random stiffnesses and directions, and a small shift)."""
    rng = np.random.default_rng(seed)
    n = n_side ** 2
    idx = np.arange(n).reshape(n_side, n_side)
    pairs = np.concatenate([np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1),
                            np.stack([idx[:-1].ravel(), idx[1:].ravel()], 1),
                            np.stack([idx[:-1, :-1].ravel(), idx[1:, 1:].ravel()], 1)])
    rows, cols, vals = [], [], []
    for a, b in pairs:
        u = rng.standard_normal(dim)
        K = rng.uniform(0.5, 2.0) * np.outer(u, u) / (u @ u) + 0.1 * np.eye(dim)
        for (p, q, s) in ((a, a, 1), (b, b, 1), (a, b, -1), (b, a, -1)):
            r, c = np.meshgrid(np.arange(dim) + dim * p, np.arange(dim) + dim * q,
                               indexing="ij")
            rows.append(r.ravel()), cols.append(c.ravel()), vals.append(s * K.ravel())
    A = sparse.csc_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                  np.concatenate(cols))),
                          shape=(dim * n, dim * n))
    return (A + 1e-3 * sparse.identity(dim * n)).tocsc()


def _dense_factor(F):
    sym = F.symbolic
    L = np.zeros((sym.n, sym.n))
    for s in range(sym.starts.size - 1):
        c0, c1 = sym.starts[s], sym.starts[s + 1]
        r = sym.rows[sym.rptr[s]:sym.rptr[s + 1]]
        L[c0:c1, c0:c1] = F.diag[s]
        L[r[c1 - c0:], c0:c1] = F.below[s]
    return L


@pytest.mark.parametrize("threads", [1, 2])
def test_factor_is_cholesky_in_cholmods_order(threads):
    A = _spd()
    sym = mf.analyse(A, factorize.fill_reducing_order(A, 3))
    F = mf.factorize(A, sym, threads=threads)
    L = _dense_factor(F)
    Ap = A.toarray()[np.ix_(sym.perm, sym.perm)]
    assert np.allclose(np.triu(L, 1), 0.0)
    assert np.max(np.abs(L @ L.T - Ap)) <= 1e-13 * np.max(np.abs(Ap))
    # CHOLMOD's own factor in the same analysis: the same pattern (supernodes), the
    # same values to round-off
    from cvxopt import cholmod, matrix, spmatrix

    low = sparse.tril(A).tocoo()
    As = spmatrix(matrix(np.ascontiguousarray(low.data, dtype=float)),
                  matrix(low.row.astype(np.int64)), matrix(low.col.astype(np.int64)),
                  A.shape)
    order = np.asarray(factorize.fill_reducing_order(A, 3), dtype=np.int64)
    capsule = cholmod.symbolic(As, p=matrix(order), uplo="L")
    cholmod.numeric(As, capsule)
    colptr, rowind, values = cholmod.getfactor(capsule).CCS
    theirs = sparse.csc_matrix((np.array(values).ravel(), np.array(rowind).ravel(),
                                np.array(colptr).ravel()), shape=A.shape).toarray()
    assert F.nonzeros == len(values)
    assert np.max(np.abs(theirs - L)) <= 1e-13 * np.max(np.abs(L))
    assert sym.flops > 0


def test_solve_one_and_many_columns_and_release():
    A = _spd(seed=1)
    F = mf.factorize(A, mf.analyse(A, factorize.fill_reducing_order(A, 3)), threads=2)
    rng = np.random.default_rng(2)
    b = rng.standard_normal(A.shape[0])
    B = rng.standard_normal((A.shape[0], 7))
    x = F.solve(b)
    X = F.solve(B)
    exact = np.linalg.solve(A.toarray(), B)
    assert x.shape == b.shape and X.shape == B.shape
    assert np.max(np.abs(A @ x - b)) <= 1e-11 * np.max(np.abs(b))
    assert np.max(np.abs(X - exact)) <= 1e-11 * np.max(np.abs(exact))
    with pytest.raises(ValueError, match=r"b: expected shape \(588,\) or \(588, k\)"):
        F.solve(np.ones(5))
    F.release()
    with pytest.raises(RuntimeError, match="released"):
        F.solve(b)


def test_not_positive_definite_is_none():
    A = _spd(seed=3)
    sym = mf.analyse(A, factorize.fill_reducing_order(A, 3))
    lowest = np.linalg.eigvalsh(A.toarray())[0]
    assert mf.factorize((A - 0.5 * lowest * sparse.identity(A.shape[0])).tocsc(),
                        sym) is not None
    indefinite = (A - (lowest + 1e-2) * sparse.identity(A.shape[0])).tocsc()
    assert mf.factorize(indefinite, sym, threads=2) is None
    singular = A.tolil()
    singular[5, :] = 0.0
    singular[:, 5] = 0.0
    assert mf.factorize(singular.tocsc(), sym) is None


def test_read_analysis_refuses_what_it_cannot_read():
    assert mf.read_analysis(object()) is None
    from cvxopt import cholmod, matrix, spmatrix

    A = _spd(n_side=5)
    L = sparse.tril(A).tocoo()
    As = spmatrix(matrix(np.ascontiguousarray(L.data, dtype=float)),
                  matrix(L.row.astype(np.int64)),
                  matrix(L.col.astype(np.int64)), A.shape)
    capsule = cholmod.symbolic(As, uplo="L")
    sym = mf.read_analysis(capsule)
    assert sym is not None and sym.n == A.shape[0]
    assert mf.read_analysis(capsule, min_flops=10 * sym.flops) is None


def test_cholesky_hands_large_factorisations_over_on_two_threads(monkeypatch):
    A = _spd(seed=4)
    order = factorize.fill_reducing_order(A, 3)
    b = np.random.default_rng(5).standard_normal((A.shape[0], 3))
    by_cholmod = factorize.cholesky(A, order)
    assert by_cholmod.packed is None  # small: CHOLMOD's, as before
    monkeypatch.setattr(factorize, "MULTIFRONTAL_FLOPS", 0.0)
    monkeypatch.setenv("OPENMM_CHAIN_THREADS", "2")
    big = factorize.cholesky(A, order)
    assert isinstance(big.packed, mf.SupernodalFactor)
    assert np.max(np.abs(big.solve(b) - by_cholmod.solve(b))) <= 1e-12 * np.max(
        np.abs(by_cholmod.solve(b)))
    assert factorize.cholesky(A - 10 * sparse.identity(A.shape[0]), order) is None
    big.release()
    with pytest.raises(RuntimeError, match="released"):
        big.solve(b)
    monkeypatch.setenv("OPENMM_CHAIN_THREADS", "1")
    assert factorize.cholesky(A, order).packed is None  # one thread: CHOLMOD's


def test_a_relaxation_certified_through_it_matches_cholmods(monkeypatch):
    """Newton's step, the certificate's near-null search (Newton's factor as the
    solver) and its interlacing factorisation, all multifrontal: the same certified
    minimum as with CHOLMOD (a rigid patch at small prestrain: the minimum is unique)."""
    from openmm_chain import make_chain, make_spatial_network, relax

    chain = make_chain(make_spatial_network("triangular", 300, z=5.0, rng=3), 0.2, rng=4)
    ref = relax(chain, engine="reference")
    monkeypatch.setattr(factorize, "MULTIFRONTAL_FLOPS", 0.0)
    monkeypatch.setenv("OPENMM_CHAIN_THREADS", "2")
    calls = []
    real = mf.factorize
    monkeypatch.setattr(mf, "factorize", lambda *a, **k: calls.append(1) or real(*a, **k))
    got = relax(chain, engine="reference")
    assert calls  # it ran
    assert got.converged and got.certificate.kind == "minimum"
    assert got.certificate.zero_modes == ref.certificate.zero_modes
    assert abs(got.delta_rg2 - ref.delta_rg2) <= 1e-12
    assert abs(got.energy - ref.energy) <= 1e-10 * abs(ref.energy)
