"""Tests of openmm_chain.networks: exact structure where it is known, seeded statistics
with stated slack where it is not, and every error path."""

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from openmm_chain import networks
from openmm_chain.networks import (
    NETWORK_NAMES,
    NETWORKS,
    end_hub,
    make_network,
    nearest_neighbour,
    network_kind,
    scale_free,
    validate_graph,
    watts_strogatz,
)


def check_simple_connected(graph, n):
    """Nodes 0..n-1 in order, no self loops, no duplicates, connected; return edges."""
    assert type(graph) is nx.Graph
    assert list(graph.nodes) == list(range(n))
    edges = validate_graph(graph)  # checks labels, self loops, connectivity
    assert edges.dtype == np.int64 and edges.shape == (graph.number_of_edges(), 2)
    assert np.all(edges[:, 0] < edges[:, 1])
    assert len(np.unique(edges, axis=0)) == len(edges)  # a Graph merges duplicates anyway
    return edges


def degrees(graph):
    return np.array([d for _, d in sorted(graph.degree())])


# ---------------------------------------------------------------------------- Watts-Strogatz

@pytest.mark.parametrize("n, k", [(3, 2), (10, 4), (11, 6), (50, 6), (9, 8)])
def test_ws_ring_lattice_exact(n, k):
    graph = watts_strogatz(n, k, 0.0, rng=0)
    edges = check_simple_connected(graph, n)
    assert len(edges) == n * k // 2
    assert np.all(degrees(graph) == k)
    # the lattice itself, wrap-around links included
    expected = {tuple(sorted((u, (u + j) % n))) for u in range(n) for j in range(1, k // 2 + 1)}
    assert set(map(tuple, edges.tolist())) == expected


@pytest.mark.parametrize("p", [0.1, 0.7, 1.0])
@pytest.mark.parametrize("n, k", [(200, 4), (1000, 6)])
def test_ws_rewiring_keeps_link_count(n, k, p):
    graph = watts_strogatz(n, k, p, rng=3)
    check_simple_connected(graph, n)
    assert graph.number_of_edges() == n * k // 2
    # every node keeps the k/2 links it owns (u, u+j): only their far ends move
    assert degrees(graph).min() >= k // 2
    assert graph.graph["network"] == "watts_strogatz" and graph.graph["attempts"] >= 1


def test_ws_rewiring_moves_links():
    lattice = set(watts_strogatz(1000, 6, 0.0).edges())
    rewired = set(watts_strogatz(1000, 6, 0.7, rng=1).edges())
    moved = 1 - len(lattice & rewired) / len(lattice)
    # each link moves with probability p = 0.7 (and rarely lands back on a lattice link)
    assert 0.65 < moved < 0.75


def test_ws_complete_graph_is_not_rewired():
    # n = 5, k = 4 is the complete graph: nobody can be rewired to anyone new
    graph = watts_strogatz(5, 4, 1.0, rng=0)
    np.testing.assert_array_equal(validate_graph(graph), validate_graph(nx.complete_graph(5)))


def test_rewire_new_end_is_uniform_over_non_neighbours(monkeypatch):
    """The new end of (0, 1) is uniform over {3, 4, 5}, the non-neighbours of node 0."""
    edges = np.array([[0, 1], [0, 2]], dtype=np.int64)
    for max_rejections in (64, 0):  # rejection draws, and the explicit list of candidates
        monkeypatch.setattr(networks, "_MAX_REJECTIONS", max_rejections)
        gen = np.random.default_rng(2024)
        reps = 3000
        first = np.array([networks._rewire(edges, 6, 1.0, gen)[0, 1] for _ in range(reps)])
        counts = np.bincount(first, minlength=6)
        assert counts[:3].sum() == 0
        # each count is Binomial(3000, 1/3): sd = 25.8; allow 4 sd
        assert np.all(np.abs(counts[3:] - reps / 3) < 4 * np.sqrt(reps * 2 / 9))


def test_ws_fallback_path_keeps_invariants(monkeypatch):
    monkeypatch.setattr(networks, "_MAX_REJECTIONS", 0)
    graph = watts_strogatz(12, 6, 1.0, rng=5)
    check_simple_connected(graph, 12)
    assert graph.number_of_edges() == 36


def test_ws_no_connected_sample_raises():
    # k = 2, p = 1 gives n random links on n nodes: practically never connected
    with pytest.raises(ValueError, match=r"watts_strogatz: no connected network in tries=3"):
        watts_strogatz(1000, 2, 1.0, rng=0, tries=3)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(5, 40), half_k=st.integers(2, 5), p=st.floats(0.0, 1.0),
       seed=st.integers(0, 2**32 - 1))
def test_ws_property(n, half_k, p, seed):
    k = min(2 * half_k, n - 1 - (n - 1) % 2)  # even, < n
    graph = watts_strogatz(n, k, p, rng=seed)
    assert nx.is_connected(graph)
    assert graph.number_of_edges() == n * k // 2
    assert nx.number_of_selfloops(graph) == 0
    assert list(graph.nodes) == list(range(n))


# ---------------------------------------------------------------------------- End-Hub

def test_end_hub_n8_h1_exact():
    graph = end_hub(8, 1, 0.0)
    assert sorted(graph.edges()) == [(0, 4), (0, 5), (0, 6), (0, 7), (1, 7), (2, 7), (3, 7)]
    check_simple_connected(graph, 8)


@pytest.mark.parametrize("n, hubs", [(8, 2), (13, 3), (1000, 3), (2001, 5)])
def test_end_hub_structure_at_p0(n, hubs):
    graph = end_hub(n, hubs, 0.0)
    edges = check_simple_connected(graph, n)
    assert len(edges) == hubs * n - hubs**2
    half = n // 2
    for h in range(hubs):
        assert set(graph[h]) == set(range(half, n))
        assert set(graph[n - 1 - h]) == set(range(half))
    # ordinary nodes are linked to the H hubs of the far end only
    d = degrees(graph)
    assert np.all(d[hubs:n - hubs] == hubs)


@pytest.mark.parametrize("keep", ["node", "hub"])
@pytest.mark.parametrize("p", [0.05, 0.2, 1.0])
def test_end_hub_rewiring_keeps_link_count(p, keep):
    n, hubs = 1000, 3
    # keep="hub" used to isolate ordinary nodes (probability ~ p**H each): no connected
    # sample in 5 tries at p >= 0.2. The rule that keeps each node's last link fixes it.
    graph = end_hub(n, hubs, p, rng=1, tries=5 if keep == "hub" else 100, keep=keep)
    check_simple_connected(graph, n)
    assert graph.number_of_edges() == hubs * n - hubs**2
    d = degrees(graph)
    if keep == "node":  # every ordinary node keeps its H links
        assert d[hubs:n - hubs].min() >= hubs
    else:  # every hub keeps its own links (a hub-hub link belongs to the left hub)
        assert d[:hubs].min() >= n - n // 2 and d[n - hubs:].min() >= n // 2 - hubs


def test_end_hub_paper_sizes_are_connected():
    for n in (1000, 2000):
        for p in (0.2, 0.5, 1.0):
            graph = end_hub(n, 3, p, rng=11)
            assert nx.is_connected(graph) and graph.number_of_edges() == 3 * n - 9


# ---------------------------------------------------------------------------- nearest neighbour

@pytest.mark.parametrize("n", [2, 3, 17])
def test_nearest_neighbour(n):
    graph = nearest_neighbour(n)
    edges = check_simple_connected(graph, n)
    np.testing.assert_array_equal(edges, np.column_stack([np.arange(n - 1), np.arange(1, n)]))
    assert nx.is_tree(graph)


# ---------------------------------------------------------------------------- scale-free

@pytest.mark.parametrize("n, exponent", [(2, 2.5), (10, 2.1), (300, 3.5), (5000, 2.5)])
def test_scale_free_basic(n, exponent):
    graph = scale_free(n, exponent, mean_degree=min(6.0, (n - 1) / 2), rng=4)
    check_simple_connected(graph, n)
    w = graph.graph["weights"]
    assert w.shape == (n,) and np.all(w > 0)


@pytest.mark.parametrize("exponent", [2.5, 3.0])
@pytest.mark.parametrize("mean_degree", [4.0, 6.0, 10.0])
def test_scale_free_mean_degree(exponent, mean_degree):
    graph = scale_free(5000, exponent, mean_degree=mean_degree, rng=8)
    mean = 2 * graph.number_of_edges() / 5000
    assert abs(mean / mean_degree - 1) < 0.15
    # before the connecting links the expected mean is exact; the sampling sd of the
    # mean degree is about 2 * sqrt(n <k> / 2) / n ~ 0.05, far below the 15 % slack
    added = graph.graph["links_added_for_connectivity"]
    assert abs(2 * (graph.number_of_edges() - added) / 5000 - mean_degree) < 0.25


def test_expected_mean_degree_matches_dense_sum():
    w = np.sort(np.random.default_rng(3).pareto(1.5, 300) + 1.0)
    cumsum = np.concatenate([[0.0], np.cumsum(w)])
    for a in (1e-4, 1e-2, 0.3):
        p = np.minimum(1.0, a * np.outer(w, w))
        np.fill_diagonal(p, 0.0)
        fast = networks._expected_mean_degree(w, cumsum, a)
        assert fast == pytest.approx(p.sum() / w.size, rel=1e-12)


def discrete_power_law_mle(k, k_min):
    """Clauset, Shalizi & Newman (2009) Eq. 3.7, the discrete approximation."""
    tail = k[k >= k_min]
    return 1 + tail.size / np.log(tail / (k_min - 0.5)).sum(), tail.size


@pytest.mark.parametrize("exponent", [2.5, 3.0])
@pytest.mark.parametrize("seed", [0, 1])
def test_scale_free_exponent(exponent, seed):
    graph = scale_free(20000, exponent, rng=seed)
    # hidden weights: continuous MLE; sd (gamma-1)/sqrt(n) ~ 0.011-0.014, the cutoff at
    # w_min n^(1/(gamma-1)) removes a fraction 1/n of the mass: allow 0.05 (about 4 sd)
    w = graph.graph["weights"]
    fit_w = 1 + w.size / np.log(w / w.min()).sum()
    assert abs(fit_w - exponent) < 0.05
    # degrees: tail above k_min = 15 (about 1000-1200 nodes, sd ~ 0.05-0.07). The
    # Poisson smearing of small weights into the tail and the cap p_ij <= 1 on hub pairs
    # bias the estimate up by about 0.1-0.2 at this size: allow 0.3
    fit_k, n_tail = discrete_power_law_mle(degrees(graph), 15)
    assert n_tail > 500
    assert abs(fit_k - exponent) < 0.3


def test_scale_free_hubs_spread_along_line():
    graph = scale_free(20000, 2.5, rng=2)
    d = degrees(graph)
    hubs = np.argsort(d)[-200:]
    # labels of the 200 largest degrees are uniform on 0..n-1: mean n/2, sd ~ 408
    assert abs(hubs.mean() - 10000) < 4 * 20000 / np.sqrt(12 * 200)


def test_scale_free_connectivity_links_attach_to_giant():
    graph = scale_free(2000, 2.5, mean_degree=3.0, rng=6)
    assert nx.is_connected(graph)
    assert graph.graph["links_added_for_connectivity"] > 0  # mean 3: many isolated nodes


def test_sample_hidden_variable_edges_probabilities():
    """Each pair appears with probability min(1, a w_i w_j): check per pair over reps."""
    w = np.array([1.0, 1.5, 3.0, 7.0, 12.0])
    a = 0.02
    gen = np.random.default_rng(99)
    reps = 4000
    counts = np.zeros((5, 5))
    for _ in range(reps):
        e = networks._sample_hidden_variable_edges(w, a, gen)
        i, j = np.sort(e, axis=1).T
        assert np.all(i < j) and len(np.unique(i * 5 + j)) == len(i)  # simple graph
        counts[i, j] += 1
    iu = np.triu_indices(5, 1)
    prob = np.minimum(1.0, a * np.outer(w, w))[iu]
    sd = np.sqrt(reps * prob * (1 - prob)) + 1e-12
    assert np.all(np.abs(counts[iu] - reps * prob) <= 4 * sd + 1e-9)
    assert np.all(np.tril(counts) == 0)


# ---------------------------------------------------------------------------- reproducibility

GENERATORS = [
    lambda rng: watts_strogatz(500, 6, 0.7, rng=rng),
    lambda rng: end_hub(500, 3, 0.4, rng=rng),
    lambda rng: end_hub(500, 3, 0.6, rng=rng, keep="hub"),
    lambda rng: scale_free(2000, 2.5, rng=rng),
    lambda rng: scale_free(2000, 2.5, min_degree=3.0, rng=rng),
]


@pytest.mark.parametrize("make", GENERATORS, ids=["ws", "eh", "eh-hub", "sf", "sf-min"])
def test_seed_reproduces_edges(make):
    a = validate_graph(make(12345))
    b = validate_graph(make(12345))
    c = validate_graph(make(np.random.SeedSequence(12345)))
    d = validate_graph(make(np.random.default_rng(12345)))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)
    np.testing.assert_array_equal(a, d)
    other = validate_graph(make(12346))
    assert other.shape != a.shape or not np.array_equal(a, other)


def test_shared_generator_advances():
    gen = np.random.default_rng(0)
    first, second = (validate_graph(watts_strogatz(200, 4, 0.5, rng=gen)) for _ in range(2))
    assert not np.array_equal(first, second)


def test_seeded_regression():
    # pinned numbers: a change here means the random stream changed (old seeds break)
    graph = watts_strogatz(30, 4, 0.5, rng=7)
    assert sorted(graph.edges())[:8] == [(0, 1), (0, 9), (0, 12), (0, 16), (0, 28), (0, 29),
                                         (1, 2), (1, 24)]
    sf = scale_free(2000, 2.5, rng=7)
    assert (sf.number_of_edges(), sf.graph["links_added_for_connectivity"]) == (6057, 88)


# ---------------------------------------------------------------------------- validate_graph

def test_validate_graph_sorts_edges():
    graph = nx.Graph([(3, 1), (0, 2), (2, 1), (0, 3)])
    edges = validate_graph(graph)
    np.testing.assert_array_equal(edges, [[0, 2], [0, 3], [1, 2], [1, 3]])
    assert edges.dtype == np.int64


def test_validate_graph_accepts_numpy_labels():
    graph = nx.relabel_nodes(nx.path_graph(4), {i: np.int64(i) for i in range(4)})
    np.testing.assert_array_equal(validate_graph(graph), [[0, 1], [1, 2], [2, 3]])


@pytest.mark.parametrize("graph, error, match", [
    ([(0, 1)], TypeError, r"mygraph: expected a networkx.Graph, found list"),
    (nx.MultiGraph([(0, 1), (0, 1)]), TypeError, r"mygraph: expected a simple .*MultiGraph"),
    (nx.DiGraph([(0, 1)]), TypeError, r"mygraph: expected an undirected .*DiGraph"),
    (nx.empty_graph(1), ValueError, r"mygraph: expected at least 2 nodes, found 1"),
    (nx.Graph([("a", "b")]), ValueError, r"mygraph: expected integer node labels 0\.\.1, "
                                        r"found non-integer label\(s\) \['a', 'b'\]"),
    (nx.Graph([(0, 1), (1, 3)]), ValueError, r"mygraph: expected node labels exactly 0\.\.2, "
                                            r"found labels from 0 to 3"),
    (nx.Graph([(1, 2), (2, 3)]), ValueError, r"expected node labels exactly 0\.\.2"),
    (nx.Graph([(0, 1), (1, 1)]), ValueError, r"mygraph: expected no self loops, found 1"),
    (nx.Graph([(0, 1), (2, 3), (4, 5)]), ValueError,
     r"mygraph: expected a connected graph, found 3 connected components"),
])
def test_validate_graph_errors(graph, error, match):
    with pytest.raises(error, match=match):
        validate_graph(graph, name="mygraph")


# ---------------------------------------------------------------------------- make_network

@pytest.mark.parametrize("name, edges", [
    ("ws", 300), ("watts_strogatz", 300), ("eh", 291), ("end_hub", 291),
    ("nn", 99), ("nearest_neighbour", 99),
])
def test_make_network_defaults(name, edges):
    graph = make_network(name, 100, rng=1)
    check_simple_connected(graph, 100)
    assert graph.number_of_edges() == edges


def test_make_network_scale_free_and_params():
    graph = make_network("sf", 3000, rng=2, exponent=3.0, mean_degree=4.0)
    assert graph.graph["exponent"] == 3.0 and graph.graph["mean_degree"] == 4.0
    assert validate_graph(graph).shape[0] == graph.number_of_edges()
    np.testing.assert_array_equal(
        validate_graph(make_network("ws", 200, rng=5, k=4, p=0.3)),
        validate_graph(watts_strogatz(200, 4, 0.3, rng=5)))
    assert make_network("eh", 100, p=0.0, hubs=2).number_of_edges() == 2 * 100 - 4
    assert set(NETWORK_NAMES) == {"watts_strogatz", "scale_free", "end_hub",
                                  "nearest_neighbour"}


# ---------------------------------------------------------------------------- bad input

@pytest.mark.parametrize("call, error, match", [
    (lambda: watts_strogatz(10, 3, 0.5), ValueError, r"k: expected an even integer, found 3"),
    (lambda: watts_strogatz(10, 10, 0.5), ValueError, r"k: expected an integer <= 9, found 10"),
    (lambda: watts_strogatz(10, 12, 0.5), ValueError, r"k: expected an integer <= 9"),
    (lambda: watts_strogatz(10, 0, 0.5), ValueError, r"k: expected an integer >= 2, found 0"),
    (lambda: watts_strogatz(10, 4, 1.5), ValueError, r"p: expected a number in \[0, 1\]"),
    (lambda: watts_strogatz(10, 4, -0.1), ValueError, r"p: expected a number in \[0, 1\]"),
    (lambda: watts_strogatz(10, 4, float("nan")), ValueError, r"p: expected a finite"),
    (lambda: watts_strogatz(2, 2, 0.5), ValueError, r"n: expected an integer >= 3, found 2"),
    (lambda: watts_strogatz(10.0, 4, 0.5), TypeError, r"n: expected an integer, found float"),
    (lambda: watts_strogatz(10, 4, "0.5"), TypeError, r"p: expected a real number"),
    (lambda: watts_strogatz(10, 4, 0.5, tries=0), ValueError, r"tries: expected an integer >= 1"),
    (lambda: scale_free(100, 2.0), ValueError, r"exponent: expected a number in \(2, inf\), "
                                               r"found 2\.0"),
    (lambda: scale_free(100, 1.5), ValueError, r"exponent: expected a number in \(2, inf\)"),
    (lambda: scale_free(1, 2.5), ValueError, r"n: expected an integer >= 2, found 1"),
    (lambda: scale_free(100, 2.5, mean_degree=0.0), ValueError,
     r"mean_degree: expected a number in \(0, 99\), found 0\.0"),
    (lambda: scale_free(10, 2.5, mean_degree=9.0), ValueError,
     r"mean_degree: expected a number in \(0, 9\), found 9\.0"),
    (lambda: scale_free(100, 2.5, mean_degree=6.0, min_degree=3.0), ValueError,
     r"scale_free: expected mean_degree or min_degree, found both"),
    (lambda: scale_free(100, 2.5, min_degree=0.0), ValueError,
     r"min_degree: expected a number in \(0, 99\), found 0\.0"),
    (lambda: scale_free(100, 2.5, min_degree="3"), TypeError, r"min_degree: expected a real"),
    (lambda: make_network("sf", 100, mean_degree=6.0, min_degree=3.0), ValueError,
     r"mean_degree and min_degree: expected one of them, found both \(network 'sf'"),
    (lambda: end_hub(3, 1, 0.1), ValueError, r"n: expected an integer >= 4, found 3"),
    (lambda: end_hub(8, 0, 0.1), ValueError, r"hubs: expected an integer >= 1, found 0"),
    (lambda: end_hub(8, 3, 0.1), ValueError, r"hubs: expected an integer <= 2, found 3"),
    (lambda: end_hub(8, 1, 2.0), ValueError, r"p: expected a number in \[0, 1\], found 2\.0"),
    (lambda: end_hub(8, 1, 0.1, keep="both"), ValueError,
     r"keep: expected one of 'node', 'hub', found 'both'"),
    (lambda: nearest_neighbour(1), ValueError, r"n: expected an integer >= 2, found 1"),
    (lambda: make_network("er", 10), ValueError,
     r"name: expected one of 'ws', 'sf', 'eh', 'nn', 'watts_strogatz', 'scale_free', "
     r"'end_hub', 'nearest_neighbour', 'triangular', 'fcc', 'delaunay', found 'er'"),
    (lambda: make_network("ws", 10, q=0.1), TypeError,
     r"make_network: unknown parameter\(s\) q for network 'ws'; expected some of: k, p, tries"),
    (lambda: make_network("nn", 10, k=4), TypeError,
     r"unknown parameter\(s\) k for network 'nn'; expected some of: none"),
    (lambda: make_network("sf", 10, hubs=2, zeta=1), TypeError,
     r"unknown parameter\(s\) hubs, zeta for network 'sf'"),
])
def test_bad_input(call, error, match):
    with pytest.raises(error, match=match):
        call()


# ------------------------------------------------------- the paper's readings (issue 9)

def test_scale_free_default_is_still_mean_degree_six():
    # the fixed-mean reading is unchanged bit for bit (pinned above, seed 7), and is the
    # default when neither mean_degree nor min_degree is given
    a = validate_graph(scale_free(2000, 2.5, rng=7))
    b = validate_graph(scale_free(2000, 2.5, mean_degree=6.0, rng=7))
    np.testing.assert_array_equal(a, b)
    assert scale_free(500, 2.5, rng=1).graph["mean_degree"] == 6.0


@pytest.mark.parametrize("n", [1000, 2000])
def test_scale_free_min_degree_mean_falls_with_the_exponent(n):
    # The hidden-variable model with a fixed minimum weight w_min = 3: expected degree of
    # node i ~ w_i, so <k> ~ w_min (g-1)/(g-2) truncated at the natural cutoff:
    # about 11 at exponent 2.25 and 5 at 3.5. 20 networks each, slack 3 SE + 5 %.
    means = {}
    for e in (2.25, 2.75, 3.5):
        d = np.array([2 * scale_free(n, e, min_degree=3.0, rng=s).number_of_edges() / n
                      for s in range(20)])
        means[e] = (d.mean(), d.std(ddof=1) / np.sqrt(d.size))
    assert means[2.25][0] > means[2.75][0] > means[3.5][0]
    for e, target in ((2.25, 10.75), (3.5, 5.0)):
        m, se = means[e]
        assert abs(m - target) < 3 * se + 0.05 * target, (e, m, se)


def test_scale_free_min_degree_is_the_weight_floor():
    graph = scale_free(3000, 3.0, min_degree=3.0, rng=5)
    w = graph.graph["weights"]
    assert graph.graph["min_weight"] == 3.0 and graph.graph["min_degree"] == 3.0
    assert graph.graph["mean_degree"] is None
    assert w.min() >= 3.0 and w.min() < 3.01
    # expected mean degree (before the connecting links) vs the sample: 3 SE slack
    added = graph.graph["links_added_for_connectivity"]
    sampled = 2 * (graph.number_of_edges() - added) / 3000
    assert abs(sampled - graph.graph["expected_mean_degree"]) < 0.1
    check_simple_connected(graph, 3000)


def test_scale_free_min_degree_through_make_network():
    g = make_network("sf", 1000, rng=3, exponent=3.0, min_degree=3.0)
    h = scale_free(1000, 3.0, min_degree=3.0, rng=3)
    np.testing.assert_array_equal(validate_graph(g), validate_graph(h))


@pytest.mark.parametrize("n, p", [(1000, 0.2), (1000, 1.0), (2000, 0.5)])
def test_end_hub_keep_hub_is_connected_and_counts_its_rule(n, p):
    hubs = 3
    for seed in range(3):
        graph = end_hub(n, hubs, p, rng=seed, keep="hub")
        check_simple_connected(graph, n)
        assert graph.number_of_edges() == hubs * n - hubs**2
        d = degrees(graph)
        assert d.min() >= 1
        # every link still touches a hub: the hub end never moves
        hub_set = set(range(hubs)) | set(range(n - hubs, n))
        assert all(a in hub_set or b in hub_set for a, b in graph.edges())
        skipped = graph.graph["rewirings_skipped"]
        assert skipped > 0 and graph.graph["resampled"] == graph.graph["attempts"] - 1
    # the skips grow with p: at p = 1 about n/4 of the ordinary nodes keep one link
    if p == 1.0:
        assert 0.15 * n < skipped < 0.35 * n


def test_end_hub_keep_hub_resamples_and_counts_it(monkeypatch):
    # With the rule every node keeps a link to a hub, and the hubs share neighbours: no
    # disconnected sample was met in 1200 draws (N = 8 ... 20, p = 0.5, 1). The resampling
    # is still there and counted: make the first two samples look disconnected.
    real, calls = networks._n_components, []

    def first_two_disconnected(n, edges):
        calls.append(1)
        k, label = real(n, edges)
        return (2 if len(calls) <= 2 else k), label

    monkeypatch.setattr(networks, "_n_components", first_two_disconnected)
    g = end_hub(100, 3, 0.5, rng=4, keep="hub")
    assert g.graph["attempts"] == 3 and g.graph["resampled"] == 2
    monkeypatch.setattr(networks, "_n_components", real)
    # the graph is the third sample of its stream
    gen = np.random.default_rng(4)
    for _ in range(3):
        h = end_hub(100, 3, 0.5, rng=gen, keep="hub", tries=1)
    np.testing.assert_array_equal(validate_graph(g), validate_graph(h))
    assert g.graph["rewirings_skipped"] == h.graph["rewirings_skipped"]


@pytest.mark.parametrize("make, crc", [
    (lambda: end_hub(500, 3, 0.4, rng=12345), 3539333895),
    (lambda: end_hub(1000, 3, 1.0, rng=3), 1352254222),
    (lambda: watts_strogatz(500, 6, 0.7, rng=1), 2353818733),
    (lambda: scale_free(1000, 3.0, mean_degree=6.0, rng=2), 874892209),
], ids=["eh-0.4", "eh-1", "ws", "sf-mean"])
def test_existing_readings_are_unchanged(make, crc):
    # pinned CRC32 of every edge, from before min_degree and the keep="hub" rule existed:
    # the stored trials of the other figures keep their networks
    import zlib

    g = make()
    assert zlib.crc32(validate_graph(g).tobytes()) == crc
    assert "rewirings_skipped" not in g.graph


def test_rewire_protect_skips_only_the_last_link():
    # a star 0-1, 0-2 plus 1-2: rewiring keeps column 0; node 3 has one link
    edges = np.array([[0, 3], [1, 2], [0, 2]])
    counts = {}
    out = networks._rewire(edges, 5, 1.0, np.random.default_rng(0), protect=True,
                           counts=counts)
    assert out[0].tolist() == [0, 3] and counts["skipped"] >= 1


# -- the registry ------------------------------------------------------------------------


def _values_at_the_edges(par, n):
    """(value, accepted) pairs just inside and outside the parameter's interval."""
    if par.choices is not None:
        return [(c, True) for c in par.choices] + [("bogus", False)]
    hi = par.upper(n)
    if par.type is int:
        lo = int(par.low) + bool(par.low_open)
        out = [(lo, True), (lo - 1, False)]
        if hi is not None:
            top = int(hi) - bool(par.high_open)
            out += [(top - (top % 2 if par.even else 0), True), (top + 1, False)]
        return out
    out = [(par.low + (1e-9 if par.low_open else 0.0), True),
           (par.low - (0.0 if par.low_open else 1e-9), False)]
    if hi is not None:
        out += [(hi - (1e-9 if par.high_open else 0.0), True),
                (hi + (0.0 if par.high_open else 1e-9), False)]
    return out


@pytest.mark.parametrize("name", list(NETWORKS))
def test_registry_intervals_agree_with_the_generators(name):
    """What the registry refuses at the door, the generator refuses too, and the other
    way round (so a sweep's check before any worker starts cannot disagree with the
    worker)."""
    kind, n = NETWORKS[name], 41
    for par in kind.parameters:
        for value, accepted in _values_at_the_edges(par, n):
            params = {par.name: value}
            if par.name == "k" and value % 2 == 0 and value >= n - 2:
                params["p"] = 0.0  # a dense ring: keep it quick
            try:
                kind.check(params, n)
                door = True
            except (ValueError, TypeError):
                door = False
            try:
                kind.make(n, rng=1, **params)
                made = True
            except (ValueError, TypeError):
                made = False
            assert door == made == accepted, (name, par.name, value, door, made)


def test_registry_defaults_are_the_generators_defaults():
    import inspect

    for kind in NETWORKS.values():
        sig = inspect.signature(kind.generator)
        alternative = {k for group in kind.alternatives for k in group}
        for par in kind.parameters:
            default = sig.parameters[par.name].default
            if par.name in alternative and default is None:
                continue  # the generator resolves alternatives (None: the other is used)
            if default is not inspect.Parameter.empty:
                assert par.default == default, (kind.name, par.name)
    assert network_kind("watts_strogatz") is NETWORKS["ws"]
