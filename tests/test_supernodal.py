"""The compiled supernodal solve (openmm_chain._supernodal) against CHOLMOD's own solve,
and what it checks of the factor it is handed."""

import numpy as np
import pytest
from scipy import sparse

from openmm_chain import _supernodal
from openmm_chain.factorize import cholesky, fill_reducing_order
from openmm_chain.minimize import laplacian_preconditioner


def _spd(n, seed, density=None):
    """A random sparse symmetric positive definite matrix of ``n`` rows."""
    B = sparse.random(n, n, density=min(1.0, density or 6.0 / n), random_state=seed)
    return (B @ B.T + 0.05 * sparse.identity(n)).tocsc()


def _lattice_laplacian(side, shift):
    """The shifted Laplacian of a ``side^3`` cubic lattice with random stiffnesses: the
    shape of the springs' preconditioner, with large separators (big supernodes)."""
    idx = np.arange(side ** 3).reshape(side, side, side)
    i = np.concatenate([idx[:-1].ravel(), idx[:, :-1].ravel(), idx[:, :, :-1].ravel()])
    j = np.concatenate([idx[1:].ravel(), idx[:, 1:].ravel(), idx[:, :, 1:].ravel()])
    k = np.random.default_rng(side).uniform(0.5, 2.0, i.size)
    n = side ** 3
    W = sparse.csr_matrix((np.concatenate([k, k]), (np.concatenate([i, j]),
                                                     np.concatenate([j, i]))), shape=(n, n))
    return (sparse.diags(np.asarray(W.sum(axis=1)).ravel() + shift) - W).tocsc()


@pytest.mark.parametrize("case", ["random 1", "random 2", "random 7", "random 300",
                                  "dense 40", "lattice 12"])
@pytest.mark.parametrize("k", [None, 1, 2, 3, 4, 7])
def test_the_packed_solve_gives_cholmods_answer_for_any_number_of_columns(case, k):
    kind, size = case.split()
    size = int(size)
    A = (_lattice_laplacian(size, 1e-2) if kind == "lattice"
         else _spd(size, size, density=1.0 if kind == "dense" else None))
    n = A.shape[0]
    order = fill_reducing_order(A)
    cholmod_factor = cholesky(A, order)
    packed = cholesky(A, order, packed=True)
    assert packed.packed is not None and cholmod_factor.packed is None
    b = np.random.default_rng(n).standard_normal(n if k is None else (n, k))
    kept = b.copy()
    x = packed.solve(b)
    np.testing.assert_array_equal(b, kept)  # b is not touched
    assert x.shape == b.shape
    expected = cholmod_factor.solve(b)
    scale = np.max(np.abs(expected))
    assert np.max(np.abs(x - expected)) <= 1e-12 * scale
    residual = A @ x.reshape(n, -1) - b.reshape(n, -1)
    assert np.max(np.abs(residual)) <= 1e-12 * abs(A).max() * scale


def test_the_packed_solve_takes_any_layout_and_dtype_of_b():
    A = _lattice_laplacian(6, 1e-1)
    f = cholesky(A, packed=True)
    b = np.arange(A.shape[0] * 3).reshape(-1, 3) % 7  # integers
    x = f.solve(b)
    np.testing.assert_allclose(f.solve(np.asfortranarray(b.astype(float))), x, rtol=0,
                               atol=0)
    np.testing.assert_allclose(A @ x, b, rtol=0, atol=1e-11 * np.abs(b).max())


def test_supernodes_join_the_columns_whose_rows_below_are_the_same():
    # L of 5 columns: 0 -> {0, 1, 3}, 1 -> {1, 3}, 2 -> {2, 3}, 3 -> {3, 4}, 4 -> {4}
    indices = np.array([0, 1, 3, 1, 3, 2, 3, 3, 4, 4], dtype=np.int32)
    indptr = np.array([0, 3, 5, 7, 9, 10], dtype=np.int64)
    starts = _supernodal.supernodes(indptr, indices)
    # 0 and 1 share {3} below; 2 stands alone ({3} below, but 1 -> 2 is not a chain);
    # 3 and 4 form a chain (3's rows without 3 are {4}, which are 4's rows)
    assert starts.tolist() == [0, 2, 3, 5]
    # a column whose rows differ although their number matches does not join
    indices2 = np.array([0, 1, 3, 1, 2, 2, 3, 3], dtype=np.int32)
    indptr2 = np.array([0, 3, 5, 7, 8], dtype=np.int64)
    assert _supernodal.supernodes(indptr2, indices2).tolist() == [0, 1, 2, 4]


def test_a_factor_that_is_not_l_lt_of_the_matrix_is_refused():
    from cvxopt import cholmod, matrix, spmatrix

    A = _spd(50, 3)
    L = sparse.tril(A).tocoo()
    As = spmatrix(matrix(L.data), matrix(L.row.astype(np.int64)),
                  matrix(L.col.astype(np.int64)), A.shape)
    factor = cholmod.symbolic(As, uplo="L")
    cholmod.numeric(As, factor)
    with pytest.raises(RuntimeError, match="expected L L\\^T"):
        _supernodal.PackedFactor.from_cvxopt(factor, 50, 2.0 * A.diagonal())


def test_the_preconditioner_solves_with_the_shifted_laplacian():
    rng = np.random.default_rng(5)
    n, d = 400, 3
    i = rng.integers(0, n, 2000)
    j = (i + rng.integers(1, n, 2000)) % n
    k = rng.uniform(0.1, 1.0, i.size)
    apply = laplacian_preconditioner(n, d, i, j, k, 1e-2)
    W = sparse.csr_matrix((np.concatenate([k, k]), (np.concatenate([i, j]),
                                                     np.concatenate([j, i]))), shape=(n, n))
    P = sparse.kron(sparse.diags(np.asarray(W.sum(axis=1)).ravel() + 1e-2) - W,
                    sparse.identity(d))
    g = rng.standard_normal(n * d)
    np.testing.assert_allclose(P @ apply(g), g, rtol=0, atol=1e-11)


def test_an_l_d_lt_factor_is_refused_not_solved_with():
    """With cvxopt's global option set to a simplicial factorisation CHOLMOD hands back
    ``L D L^T``: the packed factor refuses it (the unpacked one still solves)."""
    from cvxopt import cholmod

    A = _lattice_laplacian(5, 1e-1)
    saved = dict(cholmod.options)
    cholmod.options["supernodal"] = 0
    try:
        with pytest.raises(RuntimeError, match="expected L L\\^T"):
            cholesky(A, packed=True)
        b = np.ones(A.shape[0])
        np.testing.assert_allclose(A @ cholesky(A).solve(b), b, atol=1e-12)
    finally:
        cholmod.options.clear()
        cholmod.options.update(saved)


def test_an_empty_factor_has_no_supernodes_and_solves_to_nothing():
    indptr, indices = np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int32)
    starts = _supernodal.supernodes(indptr, indices)
    assert starts.tolist() == [0]
    packed = _supernodal.pack(indptr, indices, np.zeros(0), starts)
    f = _supernodal.PackedFactor(np.zeros(0, dtype=np.int64), starts, *packed)
    assert f.solve(np.zeros((0, 3))).shape == (0, 3)


def test_a_right_hand_side_of_the_wrong_length_is_refused():
    f = cholesky(_spd(20, 1), packed=True)
    for bad in (np.ones(40), np.ones((10, 2)), np.ones((20, 2, 2))):
        with pytest.raises(ValueError, match="b: expected shape"):
            f.solve(bad)


def _lattice_laplacian_2d(side, shift):
    """The shifted Laplacian of a ``side^2`` square lattice with random stiffnesses."""
    idx = np.arange(side ** 2).reshape(side, side)
    i = np.concatenate([idx[:-1].ravel(), idx[:, :-1].ravel()])
    j = np.concatenate([idx[1:].ravel(), idx[:, 1:].ravel()])
    k = np.random.default_rng(side).uniform(0.5, 2.0, i.size)
    n = side ** 2
    W = sparse.csr_matrix((np.concatenate([k, k]), (np.concatenate([i, j]),
                                                     np.concatenate([j, i]))), shape=(n, n))
    return (sparse.diags(np.asarray(W.sum(axis=1)).ravel() + shift) - W).tocsc()


def _two_threads(monkeypatch):
    monkeypatch.setattr(_supernodal, "PARALLEL_VALUES", 0)
    monkeypatch.setattr(_supernodal, "_threads", lambda: 2)


@pytest.mark.parametrize("case", ["lattice3d", "lattice2d", "forest", "random"])
@pytest.mark.parametrize("k", [1, 2, 3, 4, 7])
def test_two_threads_give_the_bits_of_one(monkeypatch, case, k):
    A = {"lattice3d": lambda: _lattice_laplacian(11, 1e-2),
         "lattice2d": lambda: _lattice_laplacian_2d(40, 1e-2),
         # two disconnected blocks: the elimination tree is a forest of two roots
         "forest": lambda: sparse.block_diag([_lattice_laplacian(8, 1e-2),
                                              _lattice_laplacian_2d(30, 1e-1)]).tocsc(),
         "random": lambda: _spd(400, 3)}[case]()
    f = cholesky(A, fill_reducing_order(A), packed=True).packed
    assert f._split is not None
    b = np.random.default_rng(k).standard_normal((A.shape[0], k))
    one = f.solve(b)
    _two_threads(monkeypatch)
    two = f.solve(b)
    np.testing.assert_array_equal(two, one)  # the same bits, not merely close
    np.testing.assert_array_equal(f.solve(b), two)  # and again, deterministic
    scale = np.max(np.abs(one))
    assert np.max(np.abs(A @ two - b)) <= 1e-12 * abs(A).max() * scale


@pytest.mark.parametrize("case", ["lattice3d", "forest"])
def test_the_split_is_two_parts_of_whole_subtrees_under_a_chain(case):
    A = (_lattice_laplacian(10, 1e-2) if case == "lattice3d" else
         sparse.block_diag([_lattice_laplacian(6, 1e-2), _lattice_laplacian(7, 1e-2),
                            _lattice_laplacian_2d(20, 1e-2)]).tocsc())
    f = cholesky(A, fill_reducing_order(A), packed=True).packed
    m, v = _supernodal.split_in_two(f.starts, f.vptr, f.rows, f.rptr)
    parent = _supernodal.supernodal_parents(f.starts, f.rows, f.rptr)
    nsup = parent.size
    assert 0 < m < v <= nsup

    def part(s):
        return 0 if s < m else 1 if s < v else 2

    for s in range(nsup):  # a part's parents are in that part or above both
        if parent[s] >= 0:
            assert part(parent[s]) in (part(s), 2)
        else:
            assert part(s) == 2 or case == "forest"
    above = [s for s in range(v, nsup)]
    assert all(parent[s] in above or parent[s] == -1 for s in above)
    if case == "forest":
        assert v == nsup  # the roots are the children: nothing above them
    work = np.diff(f.vptr)  # neither part is empty
    assert work[:m].sum() > 0 and work[m:v].sum() > 0


def test_nothing_to_split_in_one_supernode_or_in_an_order_that_is_not_a_postorder():
    dense = cholesky(_spd(30, 1, density=1.0), packed=True).packed
    assert dense.starts.size - 1 == 1 and dense._split is None
    # a chain of supernodes 0 <- 1 <- 2 numbered backwards: parents before children
    starts = np.array([0, 1, 2, 3])
    rows = np.array([0, 1, 1, 2, 2], dtype=np.int32)  # supernode 0 rows {0, 1}, ...
    rptr = np.array([0, 2, 4, 5])
    vptr = np.array([0, 2, 4, 5])
    assert _supernodal.split_in_two(starts, vptr, rows, rptr) is None  # a chain only
    rows = np.array([0, 2, 1, 2, 2], dtype=np.int32)  # 0 and 1 both children of 2
    assert _supernodal.split_in_two(starts, vptr, rows, rptr) == (1, 2)
    rows = np.array([0, 1, 1, 2, 2, 0], dtype=np.int32)[[0, 1, 2, 5, 4]]
    assert _supernodal.split_in_two(starts, vptr, rows, rptr) is None  # parent 0 < 1


def test_the_thread_count_follows_openmm_chain_threads(monkeypatch):
    monkeypatch.setenv("OPENMM_CHAIN_THREADS", "1")
    assert _supernodal._threads() == 1
    monkeypatch.setenv("OPENMM_CHAIN_THREADS", "2")
    assert _supernodal._threads() == 2
    monkeypatch.delenv("OPENMM_CHAIN_THREADS")
    assert _supernodal._threads() >= 1
    monkeypatch.setenv("OPENMM_CHAIN_THREADS", "two")
    with pytest.raises(ValueError, match="OPENMM_CHAIN_THREADS.*'two'"):
        _supernodal._threads()


def test_a_forked_process_makes_its_own_worker_thread(monkeypatch):
    pool = _supernodal._pool()
    assert _supernodal._pool() is pool  # made once per process
    monkeypatch.setattr(_supernodal, "_POOL", (-1, pool))  # as a forked child sees it
    assert _supernodal._pool() is not pool
