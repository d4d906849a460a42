"""The model input: shapes, the laws that define rest lengths and stiffnesses, prestrain
laws, seeds, immutability and every bad input."""

import dataclasses

import networkx as nx
import numpy as np
import pytest
from scipy import stats

from openmm_chain.chain import (
    PRESTRAIN_LAWS,
    Chain,
    initial_positions,
    make_chain,
    sample_prestrain,
)
from openmm_chain.networks import make_network, nearest_neighbour


@pytest.fixture
def ws_graph():
    return make_network("ws", 50, k=6, p=0.5, rng=3)


def test_initial_positions():
    x0 = initial_positions(7)
    np.testing.assert_array_equal(x0, np.linspace(-35.0, 35.0, 7))
    assert x0[0] == -35.0 and x0[-1] == 35.0


def test_shapes_and_attributes(ws_graph):
    chain = make_chain(ws_graph, 0.4, gamma=2.0, eps=0.5, cutoff=3.0, rng=1)
    n, m = 50, ws_graph.number_of_edges()
    assert (chain.n, chain.m) == (n, m)
    assert chain.x0.shape == (n,) and chain.edges.shape == (m, 2)
    assert chain.edges.dtype == np.int64
    for name in ("l0", "delta", "rest_length", "stiffness"):
        assert getattr(chain, name).shape == (m,), name
    assert (chain.gamma, chain.eps, chain.cutoff, chain.dmax) == (2.0, 0.5, 3.0, 0.4)
    assert chain.prestrain == "uniform" and chain.seed == 1
    np.testing.assert_array_equal(chain.x0, initial_positions(n))
    assert chain.spacing == pytest.approx(10.0 * n / (n - 1))
    assert chain.degree.sum() == 2 * m
    np.testing.assert_array_equal(chain.degree, [d for _, d in sorted(ws_graph.degree)])


def test_rest_length_and_stiffness(ws_graph):
    chain = make_chain(ws_graph, 0.9, gamma=1.7, rng=2)
    i, j = chain.edges.T
    np.testing.assert_array_equal(chain.l0, chain.x0[j] - chain.x0[i])
    np.testing.assert_array_equal(chain.rest_length, chain.l0 * (1.0 + chain.delta))
    np.testing.assert_array_equal(chain.stiffness, 1.7 / chain.rest_length)
    # k * l0hat = gamma for every spring (the rhs of the linear problem is gamma per link)
    np.testing.assert_allclose(chain.stiffness * chain.rest_length, 1.7, rtol=1e-15)


def test_edges_ordered_left_to_right(ws_graph):
    chain = make_chain(ws_graph, 0.5, rng=3)
    assert np.all(chain.edges[:, 0] < chain.edges[:, 1])
    assert np.all(chain.l0 > 0)
    # the ring's wrap-around links are kept, as springs of length ~ n spacings
    assert chain.l0.max() > 0.8 * (chain.x0[-1] - chain.x0[0])
    # from_edges reorders each row
    c = Chain.from_edges([0.0, 1.0, 3.0], [[1, 0], [2, 1]], [0.0, 0.0])
    np.testing.assert_array_equal(c.edges, [[0, 1], [1, 2]])
    np.testing.assert_array_equal(c.l0, [1.0, 2.0])


def test_default_cutoff_is_half_spacing(ws_graph):
    chain = make_chain(ws_graph, 0.5, rng=3)
    assert chain.cutoff == pytest.approx(0.5 * chain.spacing, rel=1e-12)
    assert make_chain(nearest_neighbour(5), 0.5, rng=1).cutoff == 6.25  # spacing 12.5
    # non-uniform positions: half the smallest spacing (no pair starts inside the cutoff)
    c = Chain.from_edges([0.0, 4.0, 10.0], [[0, 1], [1, 2]], [0.0, 0.0])
    assert c.cutoff == 2.0


def test_paper_spacing_at_large_n():
    chain = make_chain(make_network("ws", 2000, rng=1), 0.9, rng=1)
    assert chain.spacing == pytest.approx(20000.0 / 1999)
    assert chain.cutoff == pytest.approx(0.5 * 20000.0 / 1999)


def test_uniform_prestrain_law():
    m, dmax = 40000, 0.7
    d = sample_prestrain(m, dmax, rng=5)
    assert d.shape == (m,)
    assert np.all(np.abs(d) <= dmax)
    # U[-a, a]: mean 0, variance a^2/3, fourth central moment a^4/5
    var = dmax**2 / 3
    se_mean = np.sqrt(var / m)
    se_var = np.sqrt((dmax**4 / 5 - var**2) / m)
    assert abs(d.mean()) < 4 * se_mean
    assert abs(d.var() - var) < 4 * se_var
    assert d.min() < -0.99 * dmax and d.max() > 0.99 * dmax  # fills the interval


def test_uniform_law_in_chain(ws_graph):
    chain = make_chain(ws_graph, 0.9, rng=4)
    assert np.all(np.abs(chain.delta) <= 0.9)
    np.testing.assert_array_equal(chain.delta, sample_prestrain(chain.m, 0.9, rng=4))


@pytest.mark.parametrize("sigma", [None, 0.1, 2.0])
def test_truncnorm_law(sigma):
    m, dmax = 20000, 0.6
    d = sample_prestrain(m, dmax, "truncnorm", sigma=sigma, rng=6)
    assert d.shape == (m,)
    assert np.all(np.abs(d) <= dmax)
    s = 0.5 * dmax if sigma is None else sigma
    law = stats.truncnorm(-dmax / s, dmax / s, loc=0.0, scale=s)
    # mean and variance within 4 standard errors of the truncated normal's
    assert abs(d.mean()) < 4 * np.sqrt(law.var() / m)
    se_var = np.sqrt((law.moment(4) - law.var() ** 2) / m)
    assert abs(d.var() - law.var()) < 4 * se_var
    # and the whole distribution (fixed seed: deterministic)
    assert stats.kstest(d, law.cdf).pvalue > 1e-3


def test_truncnorm_law_in_chain(ws_graph):
    chain = make_chain(ws_graph, 0.5, prestrain="truncnorm", sigma=0.2, rng=2)
    assert chain.prestrain == "truncnorm"
    assert np.all(np.abs(chain.delta) <= 0.5)


def test_user_callable_law(ws_graph):
    def two_point(rng, m):
        return rng.choice([-0.5, 0.25], size=m)

    chain = make_chain(ws_graph, 0.5, prestrain=two_point, rng=8)
    assert chain.prestrain == "callable"
    assert set(np.unique(chain.delta)) <= {-0.5, 0.25}
    again = make_chain(ws_graph, 0.5, prestrain=two_point, rng=8)
    np.testing.assert_array_equal(chain.delta, again.delta)


def test_callable_out_of_bounds_rejected(ws_graph):
    with pytest.raises(ValueError, match=r"prestrain: expected the callable's values"):
        make_chain(ws_graph, 0.5, prestrain=lambda rng, m: np.full(m, 0.6), rng=1)
    with pytest.raises(ValueError, match=r"prestrain: expected the callable's values"):
        make_chain(ws_graph, 0.5, prestrain=lambda rng, m: np.full(m, -0.51), rng=1)


def test_callable_bad_output_rejected(ws_graph):
    with pytest.raises(ValueError, match=r"prestrain law output: expected an array of shape"):
        make_chain(ws_graph, 0.5, prestrain=lambda rng, m: np.zeros(m + 1), rng=1)
    with pytest.raises(ValueError, match=r"prestrain law output: expected finite values"):
        make_chain(ws_graph, 0.5, prestrain=lambda rng, m: np.full(m, np.nan), rng=1)


def test_seeds_reproduce_bit_for_bit(ws_graph):
    a = make_chain(ws_graph, 0.9, rng=123)
    b = make_chain(ws_graph, 0.9, rng=123)
    np.testing.assert_array_equal(a.delta, b.delta)
    assert a.delta.tobytes() == b.delta.tobytes()
    c = make_chain(ws_graph, 0.9, rng=124)
    assert not np.array_equal(a.delta, c.delta)
    # SeedSequence: recorded, and replayable
    ss = np.random.SeedSequence(99).spawn(2)[1]
    d = make_chain(ws_graph, 0.9, rng=ss)
    assert d.seed == {"entropy": 99, "spawn_key": (1,)}
    replay = np.random.SeedSequence(d.seed["entropy"], spawn_key=d.seed["spawn_key"])
    np.testing.assert_array_equal(d.delta, make_chain(ws_graph, 0.9, rng=replay).delta)
    # whole network + chain from seeds
    g1 = make_network("sf", 60, rng=7)
    g2 = make_network("sf", 60, rng=7)
    np.testing.assert_array_equal(make_chain(g1, 0.3, rng=1).edges,
                                  make_chain(g2, 0.3, rng=1).edges)


def test_generator_seed_is_not_recorded(ws_graph):
    chain = make_chain(ws_graph, 0.5, rng=np.random.default_rng(1))
    assert chain.seed is None


def test_frozen(ws_graph):
    chain = make_chain(ws_graph, 0.5, rng=1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        chain.gamma = 2.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        chain.delta = np.zeros(chain.m)
    for name in ("x0", "edges", "l0", "delta"):
        arr = getattr(chain, name)
        assert not arr.flags.writeable, name
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 0


def test_from_edges_copies_its_inputs():
    x0 = np.array([0.0, 10.0, 20.0])
    delta = np.array([0.1, -0.1])
    chain = Chain.from_edges(x0, [[0, 1], [1, 2]], delta)
    x0[0] = -100.0
    delta[0] = 0.5
    assert chain.x0[0] == 0.0 and chain.delta[0] == 0.1


def test_parallel_springs_allowed():
    chain = Chain.from_edges([0.0, 10.0], [[0, 1]] * 5, np.linspace(-0.2, 0.2, 5))
    assert chain.m == 5 and chain.degree.tolist() == [5, 5]


def test_with_delta(ws_graph):
    chain = make_chain(ws_graph, 0.5, gamma=2.0, eps=0.3, rng=1)
    zero = chain.with_delta(np.zeros(chain.m))
    np.testing.assert_array_equal(zero.rest_length, chain.l0)
    assert (zero.gamma, zero.eps, zero.cutoff) == (2.0, 0.3, chain.cutoff)
    assert zero.prestrain == "given"


# ---------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("dmax", [0.0, 1.0, -0.1, 1.5, float("nan"), float("inf")])
def test_bad_dmax(ws_graph, dmax):
    with pytest.raises(ValueError, match=r"dmax: expected a (finite )?number in \(0, 1\)"):
        make_chain(ws_graph, dmax, rng=1)
    with pytest.raises(ValueError, match=r"dmax"):
        sample_prestrain(10, dmax, rng=1)


def test_dmax_wrong_type(ws_graph):
    with pytest.raises(TypeError, match=r"dmax: expected a real number"):
        make_chain(ws_graph, "0.5", rng=1)


@pytest.mark.parametrize("gamma", [0.0, -1.0, float("nan")])
def test_bad_gamma(ws_graph, gamma):
    with pytest.raises(ValueError, match=r"gamma: expected a (finite )?number in \(0, inf\)"):
        make_chain(ws_graph, 0.5, gamma=gamma, rng=1)


def test_bad_eps_and_cutoff(ws_graph):
    with pytest.raises(ValueError, match=r"eps: expected a number in \[0, inf\)"):
        make_chain(ws_graph, 0.5, eps=-1.0, rng=1)
    with pytest.raises(ValueError, match=r"cutoff: expected a number in \(0, inf\)"):
        make_chain(ws_graph, 0.5, cutoff=0.0, rng=1)


def test_bad_sigma(ws_graph):
    with pytest.raises(ValueError, match=r"sigma: expected a number in \(0, inf\)"):
        make_chain(ws_graph, 0.5, prestrain="truncnorm", sigma=0.0, rng=1)


def test_disconnected_graph():
    g = nx.Graph([(0, 1), (2, 3)])
    with pytest.raises(ValueError, match=r"graph: expected a connected graph, found 2"):
        make_chain(g, 0.5, rng=1)


def test_not_a_graph():
    with pytest.raises(TypeError, match=r"graph: expected a networkx.Graph"):
        make_chain([(0, 1)], 0.5, rng=1)


@pytest.mark.parametrize("name", ["Uniform", "normal", "", "gauss"])
def test_bad_prestrain_name(ws_graph, name):
    with pytest.raises(ValueError, match=r"prestrain: expected one of 'uniform', 'truncnorm'"):
        make_chain(ws_graph, 0.5, prestrain=name, rng=1)
    assert PRESTRAIN_LAWS == ("uniform", "truncnorm")


def test_x0_must_match_graph():
    with pytest.raises(ValueError, match=r"x0: expected an array of shape \(5\)"):
        make_chain(nearest_neighbour(5), 0.5, x0=np.arange(6.0), rng=1)


def test_from_edges_bad_input():
    x0 = [0.0, 10.0, 20.0]
    ok = [[0, 1], [1, 2]]
    with pytest.raises(ValueError, match=r"x0: expected at least 2 positions"):
        Chain.from_edges([0.0], [[0, 0]], [0.0])
    with pytest.raises(ValueError, match=r"x0: expected strictly increasing"):
        Chain.from_edges([0.0, 10.0, 10.0], ok, [0.0, 0.0])
    with pytest.raises(ValueError, match=r"edges: expected at least one link"):
        Chain.from_edges(x0, np.empty((0, 2), dtype=int), [])
    with pytest.raises(ValueError, match=r"edges: expected node indices in \[0, 2\]"):
        Chain.from_edges(x0, [[0, 1], [1, 3]], [0.0, 0.0])
    with pytest.raises(ValueError, match=r"edges: expected no self loops"):
        Chain.from_edges(x0, [[0, 1], [1, 1]], [0.0, 0.0])
    with pytest.raises(ValueError, match=r"edges: expected links that connect all 3 masses"):
        Chain.from_edges(x0, [[0, 1]], [0.0])
    with pytest.raises(TypeError, match=r"edges: expected integer node indices"):
        Chain.from_edges(x0, [[0.5, 1.0], [1.0, 2.0]], [0.0, 0.0])
    with pytest.raises(ValueError, match=r"delta: expected an array of shape \(2\)"):
        Chain.from_edges(x0, ok, [0.0])
    with pytest.raises(ValueError, match=r"delta: expected every prestrain > -1"):
        Chain.from_edges(x0, ok, [0.0, -1.0])
    with pytest.raises(ValueError, match=r"delta: expected finite values"):
        Chain.from_edges(x0, ok, [0.0, np.nan])
    # integral floats are fine
    assert Chain.from_edges(x0, [[0.0, 1.0], [1.0, 2.0]], [0.0, 0.0]).m == 2


# ---------------------------------------------------------------------------------------
# 2D and 3D
# ---------------------------------------------------------------------------------------


def _triangle_patch(rows=4, cols=6, a=10.0):
    g = nx.triangular_lattice_graph(rows, cols)
    pos = {v: a * np.asarray(p, dtype=float) for v, p in g.nodes(data="pos")}
    return g, pos


def test_chain_in_2d_from_a_lattice_graph():
    g, pos = _triangle_patch()
    chain = make_chain(g, 0.5, x0=pos, rng=3)
    n = g.number_of_nodes()
    assert chain.dim == 2 and chain.x0.shape == (n, 2) and chain.m == g.number_of_edges()
    assert chain.spacing == pytest.approx(10.0, rel=1e-12)
    assert chain.cutoff == pytest.approx(5.0, rel=1e-12)
    # every lattice link has length a; rest lengths and stiffnesses as in 1D
    np.testing.assert_allclose(chain.l0, 10.0, rtol=1e-12)
    i, j = chain.edges.T
    np.testing.assert_array_equal(chain.l0, np.linalg.norm(chain.x0[j] - chain.x0[i], axis=1))
    np.testing.assert_array_equal(chain.rest_length, chain.l0 * (1.0 + chain.delta))
    np.testing.assert_array_equal(chain.delta, sample_prestrain(chain.m, 0.5, rng=3))
    # row k of x0 is the k-th node of list(g)
    np.testing.assert_array_equal(chain.x0, [pos[v] for v in g])
    assert chain.force_scale == pytest.approx(2.0 * chain.m / n)


def test_chain_in_3d_from_arrays():
    rng = np.random.default_rng(0)
    x0 = rng.uniform(0.0, 30.0, size=(12, 3))
    g = nx.path_graph(12)
    g.add_edges_from([(0, 5), (3, 9), (2, 11)])
    chain = make_chain(g, 0.3, x0=x0, rng=1)
    assert chain.dim == 3 and chain.n == 12
    d = np.linalg.norm(x0[:, None] - x0[None], axis=2)
    assert chain.spacing == pytest.approx(d[np.triu_indices(12, 1)].min(), rel=1e-12)
    assert chain.cutoff == pytest.approx(0.5 * chain.spacing, rel=1e-12)
    np.testing.assert_allclose(chain.l0, d[chain.edges[:, 0], chain.edges[:, 1]], rtol=1e-15)


def test_1d_is_unchanged_by_the_dimension():
    chain = make_chain(nearest_neighbour(5), 0.5, rng=1)
    assert chain.dim == 1 and chain.x0.shape == (5,) and chain.spacing == 12.5


def test_from_edges_with_rest_lengths():
    x0 = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0]]
    edges = [[0, 1], [0, 2], [0, 3], [1, 2], [2, 3]]
    rest = [9.0, 11.0, 10.0, 12.0, 14.0]
    chain = Chain.from_edges(x0, edges, rest_length=rest, eps=0.0)
    np.testing.assert_allclose(chain.rest_length, rest, rtol=1e-15)
    assert chain.dim == 3 and chain.eps == 0.0
    np.testing.assert_allclose(chain.delta[:3], [-0.1, 0.1, 0.0], atol=1e-15)
    # ... and in 1D too
    c1 = Chain.from_edges([0.0, 10.0, 30.0], [[0, 1], [1, 2]], rest_length=[5.0, 30.0])
    np.testing.assert_allclose(c1.delta, [-0.5, 0.5], rtol=1e-15)


def test_with_delta_keeps_the_dimension():
    g, pos = _triangle_patch(2, 3)
    chain = make_chain(g, 0.5, x0=pos, rng=3)
    zero = chain.with_delta(np.zeros(chain.m))
    assert zero.dim == 2
    np.testing.assert_array_equal(zero.x0, chain.x0)
    np.testing.assert_array_equal(zero.rest_length, chain.l0)


def test_nd_positions_need_no_order():
    # 1D's ordering rule applies to d = 1 only: any order of the nodes in the plane
    x0 = [[5.0, 0.0], [0.0, 0.0], [2.0, 9.0]]
    chain = Chain.from_edges(x0, [[0, 1], [1, 2]], [0.0, 0.1])
    np.testing.assert_allclose(chain.l0, [5.0, np.hypot(2.0, 9.0)])


def test_nd_bad_input():
    ok = [[0, 1], [1, 2]]
    with pytest.raises(ValueError, match=r"x0: expected an array of shape \(n,\) \(1D\) or"):
        Chain.from_edges(np.zeros((3, 4)), ok, [0.0, 0.0])
    with pytest.raises(ValueError, match=r"x0: expected an array of shape \(n,\) \(1D\) or"):
        Chain.from_edges(np.zeros((3, 1)), ok, [0.0, 0.0])
    with pytest.raises(ValueError, match=r"x0: expected distinct positions"):
        Chain.from_edges([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]], ok, [0.0, 0.0])
    with pytest.raises(ValueError, match=r"x0: expected finite values"):
        Chain.from_edges([[0.0, 0.0], [1.0, np.nan], [0.0, 2.0]], ok, [0.0, 0.0])
    with pytest.raises(ValueError, match=r"x0: expected at least 2 positions"):
        Chain.from_edges([[0.0, 0.0]], [[0, 0]], [0.0])
    x0 = [[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]]
    with pytest.raises(ValueError, match=r"delta, rest_length: expected exactly one of the "
                                         r"two, found both"):
        Chain.from_edges(x0, ok, [0.0, 0.0], rest_length=[1.0, 1.0])
    with pytest.raises(ValueError, match=r"found neither"):
        Chain.from_edges(x0, ok)
    with pytest.raises(ValueError, match=r"rest_length: expected every rest length > 0"):
        Chain.from_edges(x0, ok, rest_length=[1.0, 0.0])
    with pytest.raises(ValueError, match=r"rest_length: expected an array of shape \(2\)"):
        Chain.from_edges(x0, ok, rest_length=[1.0])
    with pytest.raises(ValueError, match=r"edges: expected links that connect all 3"):
        Chain.from_edges(x0, [[0, 1]], [0.0])


def test_make_chain_nd_bad_positions():
    g, pos = _triangle_patch(2, 3)
    n = g.number_of_nodes()
    with pytest.raises(ValueError, match=rf"x0: expected an array of shape \({n}, 2\)"):
        make_chain(g, 0.5, x0=np.zeros((n + 1, 2)), rng=1)
    del pos[next(iter(g))]
    with pytest.raises(ValueError, match=r"x0: expected a position for every node"):
        make_chain(g, 0.5, x0=pos, rng=1)
    with pytest.raises(TypeError, match=r"graph: expected a networkx.Graph"):
        make_chain([(0, 1)], 0.5, x0={0: [0.0, 0.0], 1: [1.0, 0.0]}, rng=1)
    g2 = nx.Graph([("a", "b"), ("c", "d")])
    with pytest.raises(ValueError, match=r"graph: expected a connected graph"):
        make_chain(g2, 0.5, x0=np.eye(4)[:, :2] * 10 + np.arange(4)[:, None], rng=1)


def test_make_chain_reads_pos_attributes():
    from openmm_chain.spatial import fcc_lattice, positions

    g = fcc_lattice(40)
    chain = make_chain(g, 0.5, rng=1)
    assert chain.dim == 3
    np.testing.assert_array_equal(chain.x0, positions(g))
    # a 1D graph without positions keeps the paper's line
    assert make_chain(nearest_neighbour(4), 0.5, rng=1).dim == 1
