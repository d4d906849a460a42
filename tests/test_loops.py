"""The compiled loops of the 2D/3D energy (openmm_chain._loops) against the NumPy
expressions they replaced, bit for bit where the module says so."""

import numpy as np
import pytest
from scipy import sparse

from openmm_chain import _loops


def _pairs(n, m, rng):
    """``m`` random pairs ``i != j`` of ``n`` masses, repeats and both orders included."""
    i = rng.integers(0, n, m)
    j = (i + rng.integers(1, n, m)) % n
    return i.astype(np.int64), j.astype(np.int64)


def _norm2(sep):
    """``|s|^2`` in the order the module documents (NumPy's einsum order)."""
    if sep.shape[1] == 3:
        return (sep[:, 0] * sep[:, 0] + sep[:, 2] * sep[:, 2]) + sep[:, 1] * sep[:, 1]
    return sep[:, 0] * sep[:, 0] + sep[:, 1] * sep[:, 1]


@pytest.mark.parametrize("d", [2, 3])
def test_gather_keeps_the_pairs_inside_the_cutoff_in_their_order(d):
    rng = np.random.default_rng(d)
    n = 300
    # positions over six decades of scale, so the sums' order shows in the last bits
    x = rng.standard_normal((n, d)) * np.exp(rng.uniform(-7, 7, (n, 1)))
    i, j = _pairs(n, 5000, rng)
    sep_all = x[j] - x[i]
    r2 = _norm2(sep_all)
    cutoff2 = float(np.median(r2))
    keep, sep, r = _loops.gather(x, i, j, cutoff2)
    expected = np.flatnonzero(r2 < cutoff2)
    assert 1000 < keep.size < 4000
    np.testing.assert_array_equal(keep, expected)
    np.testing.assert_array_equal(sep, sep_all[expected])
    np.testing.assert_array_equal(r, np.sqrt(r2[expected]))
    # and within round-off of einsum's sum whatever order this NumPy sums in
    np.testing.assert_array_max_ulp(
        r, np.sqrt(np.einsum("ij,ij->i", sep_all, sep_all))[expected], maxulp=2)


@pytest.mark.parametrize("d", [2, 3])
def test_gather_without_a_cutoff_keeps_every_pair_even_an_overflowing_one(d):
    x = np.zeros((3, d))
    x[1, 0] = 1e200  # |x_1 - x_0|^2 overflows to inf
    x[2, 1] = 2.0
    i, j = np.array([0, 0, 1], dtype=np.int64), np.array([1, 2, 2], dtype=np.int64)
    keep, sep, r = _loops.gather(x, i, j, np.inf)
    np.testing.assert_array_equal(keep, [0, 1, 2])
    assert r[0] == np.inf and r[1] == 2.0
    np.testing.assert_array_equal(sep, x[j] - x[i])
    keep, sep, r = _loops.gather(x, i, j, 5.0)
    np.testing.assert_array_equal(keep, [1])
    assert sep.shape == (1, d)


def test_gather_and_scatter_of_no_pairs():
    x = np.ones((4, 3))
    none = np.empty(0, dtype=np.int64)
    keep, sep, r = _loops.gather(x, none, none, np.inf)
    assert keep.size == 0 and sep.shape == (0, 3) and r.size == 0
    np.testing.assert_array_equal(_loops.scatter_signed(4, none, none, r, sep),
                                  np.zeros((4, 3)))
    forces = np.arange(12.0).reshape(4, 3)
    _loops.scatter_pairs(forces, none, none, r, sep)
    np.testing.assert_array_equal(forces, np.arange(12.0).reshape(4, 3))


def _incidence(i, j, n):
    """The signed incidence matrix of the pairs (+1 at j, -1 at i), CSR, as NdEnergy
    built it before its loops were compiled."""
    m = len(i)
    return sparse.csr_matrix((np.concatenate([np.ones(m), -np.ones(m)]),
                              (np.tile(np.arange(m), 2), np.concatenate([j, i]))),
                             shape=(m, n))


def _scatter_case(d, seed, n=200, m=3000):
    """Random pairs, factors over 16 decades and separations to scatter."""
    rng = np.random.default_rng(seed)
    i, j = _pairs(n, m, rng)
    coef = rng.standard_normal(m) * np.exp(rng.uniform(-8, 8, m))
    return rng, n, i, j, coef, rng.standard_normal((m, d))


@pytest.mark.parametrize("d", [2, 3])
def test_scatter_signed_is_the_transposed_incidence_product_bit_for_bit(d):
    _, n, i, j, coef, sep = _scatter_case(d, 10 + d)
    expected = _incidence(i, j, n).T.tocsr() @ (coef[:, None] * sep)
    np.testing.assert_array_equal(_loops.scatter_signed(n, i, j, coef, sep), expected)


@pytest.mark.parametrize("d", [2, 3])
def test_scatter_pairs_adds_the_bincount_difference_bit_for_bit(d):
    rng, n, i, j, coef, sep = _scatter_case(d, 20 + d)
    start = rng.standard_normal((n, d))
    expected = start.copy()
    f = coef[:, None] * sep
    for a in range(d):
        expected[:, a] += np.bincount(j, f[:, a], minlength=n) - np.bincount(
            i, f[:, a], minlength=n)
    forces = start.copy()
    _loops.scatter_pairs(forces, i, j, coef, sep)
    np.testing.assert_array_equal(forces, expected)
    # Newton's third law: what the pairs add sums to zero (to round-off)
    np.testing.assert_allclose((forces - start).sum(axis=0), 0.0,
                               atol=1e-12 * np.abs(f).sum())


def _numpy_energy(ev, x):
    """What NdEnergy computed before its loops were compiled: products with the signed
    incidence matrices, einsum and bincount, on the pairs NdEnergy holds for ``x``."""
    from openmm_chain.potentials import repulsion_derivative, repulsion_energy

    chain = ev.chain
    B = _incidence(chain.edges[:, 0], chain.edges[:, 1], chain.n)
    k = chain.gamma / np.asarray(chain.rest_length, dtype=float)
    sep = B @ x
    r = np.sqrt(np.einsum("ij,ij->i", sep, sep))
    stretch = r - np.asarray(chain.rest_length, dtype=float)
    energy = 0.5 * float(k @ (stretch * stretch))
    forces = B.T.tocsr() @ ((-k * stretch / r)[:, None] * sep)
    repulsion = 0.0  # summed apart, then added to the springs' energy
    groups = [(ev.pairs, _incidence(*ev.pairs, chain.n) @ x)]
    if ev._extra is not None:
        groups.append((ev._extra, x[ev._extra[1]] - x[ev._extra[0]]))
    for (i, j), psep in groups:
        r2 = np.einsum("ij,ij->i", psep, psep)
        close = np.flatnonzero(r2 < chain.cutoff ** 2)
        if close.size == 0:
            continue
        i, j, psep, r = i[close], j[close], psep[close], np.sqrt(r2[close])
        fj = -(repulsion_derivative(r, chain.eps, chain.cutoff) / r)[:, None] * psep
        for a in range(chain.dim):
            forces[:, a] += np.bincount(j, fj[:, a], minlength=chain.n) - np.bincount(
                i, fj[:, a], minlength=chain.n)
        repulsion += float(np.sum(repulsion_energy(r, chain.eps, chain.cutoff)))
    return energy + repulsion, forces


@pytest.mark.parametrize("which", ["tri_chain", "fcc_chain"])
def test_nd_energy_gives_the_bits_of_the_numpy_sums_it_replaced(which, request):
    """Along a seeded path (contraction, jitter, a few masses moved far, a jam), the
    compiled NdEnergy returns exactly the energy and forces of the NumPy expressions
    it replaced: the minimisations, and so the study's minima, are unchanged."""
    from openmm_chain.potentials import NdEnergy

    rng = np.random.default_rng(7)
    s = rng.standard_normal((10000, 3)) * np.exp(rng.uniform(-7, 7, (10000, 1)))
    if not (np.array_equal(np.einsum("ij,ij->i", s, s), _norm2(s))
            and np.array_equal(np.einsum("ij,ij->i", s[:, :2], s[:, :2]), _norm2(s[:, :2]))):
        pytest.skip("this NumPy's einsum sums |s|^2 in another order than _loops")
    chain = request.getfixturevalue(which)
    ev = NdEnergy(chain)
    c = chain.x0.mean(axis=0)
    x = chain.x0.copy()
    extras = 0
    for step in range(40):
        x = c + 0.995 * (x - c) + rng.uniform(-0.05, 0.05, x.shape)
        if step % 7 == 3:  # a mass jumps next to a far one: a pair beside the list
            a, b = rng.choice(chain.n, 2, replace=False)
            u = rng.standard_normal(chain.dim)
            x[a] = x[b] + 0.6 * chain.cutoff * u / np.linalg.norm(u)
        e1, f1 = ev(x)
        extras += ev._extra is not None and ev._extra[0].size > 0
        e2, f2 = _numpy_energy(ev, x)
        assert e1 == e2
        np.testing.assert_array_equal(f1, f2)
    assert extras > 0  # the movers' path was taken


def test_nd_energy_rejects_positions_of_the_wrong_shape(tri_chain):
    from openmm_chain.potentials import NdEnergy

    with pytest.raises(ValueError, match=r"x: expected shape \(\d+, 2\) \(n, d\), found"):
        NdEnergy(tri_chain)(tri_chain.x0[:, :1])


def test_the_loops_compile_where_no_cache_folder_can_be_written():
    """A read-only install with a read-only home: numba cannot cache (it raises at
    decoration), so the loops are compiled in the process instead of failing the
    import."""
    import subprocess
    import sys

    code = (
        "import numba.core.caching as c\n"
        "c.CacheImpl._locator_classes = []  # as if no folder were writable\n"
        "import numpy as np\n"
        "from openmm_chain import _loops\n"
        "x = np.array([[0.0, 0.0], [3.0, 4.0]])\n"
        "keep, sep, r = _loops.gather(x, np.array([0]), np.array([1]), np.inf)\n"
        "assert r.tolist() == [5.0] and not _loops.gather._cache_hits, r\n"
        "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
