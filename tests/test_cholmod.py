"""CHOLMOD's own many-column solve (openmm_chain._cholmod) against cvxopt's column loop,
and how factorize.Cholesky routes a block of columns to it."""

import numpy as np
import pytest
from scipy import sparse
from test_supernodal import _lattice_laplacian, _spd

from openmm_chain import _cholmod
from openmm_chain.factorize import cholesky, fill_reducing_order


def _column_loop(f, b):
    """What cvxopt's solve answers: one column at a time."""
    return np.column_stack([f.solve(b[:, c]) for c in range(b.shape[1])])


def test_the_library_is_found_and_passes_its_check():
    assert _cholmod.available()


@pytest.mark.parametrize("case", ["random 1", "random 5", "random 400", "dense 50",
                                  "lattice 10"])
@pytest.mark.parametrize("k", [2, 3, 8, 23])
def test_all_columns_at_once_give_the_column_loops_answer(case, k):
    """Any matrix, given order or CHOLMOD's own, any number of columns, C or Fortran
    order: the answer of the column-by-column solve to round-off, and the residual of a
    solve."""
    kind, size = case.split()
    size = int(size)
    A = (_lattice_laplacian(size, 1e-2) if kind == "lattice"
         else _spd(size, size, density=1.0 if kind == "dense" else None))
    n = A.shape[0]
    rng = np.random.default_rng(k)
    for order in (None, fill_reducing_order(A)):
        f = cholesky(A, order)
        b = rng.standard_normal((n, k))
        for layout in (b, np.asfortranarray(b), b[:, ::-1]):
            x = f.solve(layout)
            assert x.shape == (n, k)
            ref = _column_loop(f, layout)
            assert np.allclose(x, ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())
            assert np.abs(A @ x - layout).max() <= 1e-9 * max(1.0, np.abs(layout).max())


def test_one_column_and_the_fallback_are_cvxopts_solve_bit_for_bit(monkeypatch):
    """A single column still goes through cvxopt (Newton's step: its bits unchanged);
    where the library is not available, a block goes column by column."""
    A = _lattice_laplacian(8, 1e-2)
    f = cholesky(A, fill_reducing_order(A))
    b = np.random.default_rng(0).standard_normal((A.shape[0], 4))
    fast = f.solve(b)
    monkeypatch.setattr(_cholmod, "available", lambda: False)
    slow = f.solve(b)
    assert np.array_equal(slow, _column_loop(f, b))
    assert np.allclose(fast, slow, rtol=1e-12, atol=1e-14 * np.abs(slow).max())
    assert np.array_equal(f.solve(b[:, :1]), f.solve(b[:, 0])[:, None])


def test_wrong_inputs_are_refused_by_name():
    A = _spd(30, 3)
    f = cholesky(A)
    with pytest.raises(ValueError, match="b: expected shape"):
        f.solve(np.ones((29, 3)))
    with pytest.raises(ValueError, match="b: expected shape"):
        f.solve(np.ones((30, 3, 1)))
    with pytest.raises(TypeError, match="factor: expected cvxopt's CHOLMOD factor"):
        _cholmod.solve_all(object(), np.ones((30, 2)))
    from cvxopt import cholmod, spmatrix

    # a simplicial L D L^T factor: CHOLMOD's solve takes it too
    L = sparse.tril(A).tocoo()
    As = spmatrix(L.data.tolist(), L.row.tolist(), L.col.tolist(), (30, 30))
    saved = dict(cholmod.options)
    try:
        cholmod.options["supernodal"] = 0
        F = cholmod.symbolic(As, uplo="L")
        cholmod.numeric(As, F)
    finally:
        cholmod.options.clear()
        cholmod.options.update(saved)
    b = np.random.default_rng(1).standard_normal((30, 3))
    assert np.abs(A @ _cholmod.solve_all(F, b) - b).max() < 1e-10
    # a complex matrix's factor is refused
    Z = spmatrix([2.0 + 0j, 3.0 + 0j], [0, 1], [0, 1], (2, 2))
    FZ = cholmod.symbolic(Z, uplo="L")
    cholmod.numeric(Z, FZ)
    with pytest.raises(ValueError, match="factor: expected cvxopt's CHOLMOD factor"):
        _cholmod.solve_all(FZ, np.ones((2, 2)))


def test_a_released_factor_refuses_to_solve():
    A = _spd(20, 4)
    f = cholesky(A)
    assert f.solve(np.ones(20)).shape == (20,)
    f.release()
    with pytest.raises(RuntimeError, match="released"):
        f.solve(np.ones(20))
