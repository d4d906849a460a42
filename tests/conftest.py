"""Shared fixtures: small seeded networks and chains, the OpenMM Reference platform.

Slow checks are marked ``@pytest.mark.slow`` and run only with ``--runslow``; GPU checks
are marked ``@pytest.mark.gpu`` and skip themselves when no CUDA/OpenCL platform exists.
"""

import pytest

from openmm_chain.chain import make_chain
from openmm_chain.networks import make_network


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False,
                     help="also run the tests marked slow (long physics checks)")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def ws_chain():
    """Watts-Strogatz N = 60, k = 6, p = 0.7, dmax = 0.9: contacts form."""
    return make_chain(make_network("ws", 60, k=6, p=0.7, rng=11), 0.9, rng=12)


@pytest.fixture
def small_chains():
    """One chain of each network kind, N = 80, at dmax = 0.3 and 0.9."""
    chains = {}
    for name, params in (("ws", {"k": 6, "p": 0.7}), ("sf", {"exponent": 2.5}),
                         ("eh", {"hubs": 3, "p": 0.2})):
        graph = make_network(name, 80, rng=5, **params)
        for dmax in (0.3, 0.9):
            chains[name, dmax] = make_chain(graph, dmax, rng=6)
    return chains


@pytest.fixture(scope="session")
def reference_platform():
    import openmm

    return openmm.Platform.getPlatformByName("Reference")


# ------------------------------------------------------------------ 2D / 3D test networks
# Built here from networkx and NumPy until the package's spatial generators land; lattice
# constant a = 10 nm, cutoff a/2, as the package's defaults.

def triangular_patch(rows, cols, a=10.0):
    """Full 2D triangular lattice patch: (graph with nodes 0..n-1, positions (n, 2))."""
    import networkx as nx
    import numpy as np

    g = nx.triangular_lattice_graph(rows, cols)
    pos = np.array([a * np.asarray(p, dtype=float) for _, p in g.nodes(data="pos")])
    return nx.convert_node_labels_to_integers(g, ordering="default"), pos


def fcc_patch(cells, a=10.0):
    """Full 3D fcc box of ``cells^3`` conventional cells, nearest-neighbour distance a:
    (graph joining every pair at distance a, positions (n, 3))."""
    import networkx as nx
    import numpy as np
    from scipy.spatial import cKDTree

    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    grid = np.stack(np.meshgrid(*[np.arange(cells)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pos = (grid[:, None, :] + basis[None]).reshape(-1, 3) * a * np.sqrt(2.0)
    pairs = cKDTree(pos).query_pairs(a * 1.01, output_type="ndarray")
    g = nx.Graph()
    g.add_nodes_from(range(len(pos)))
    g.add_edges_from(pairs.tolist())
    return g, pos


def diluted(graph, z, *, rng):
    """Remove random links down to mean coordination ``z``, keeping a random spanning
    tree (so the network stays connected)."""
    import networkx as nx
    import numpy as np

    rng = np.random.default_rng(rng)
    g = nx.Graph(graph)
    for u, v in g.edges:
        g[u][v]["w"] = rng.random()
    tree = set(map(frozenset, nx.minimum_spanning_edges(g, weight="w", data=False)))
    extra = [e for e in g.edges if frozenset(e) not in tree]
    keep = int(round(z * g.number_of_nodes() / 2)) - len(tree)
    rng.shuffle(extra)
    out = nx.Graph()
    out.add_nodes_from(g)
    out.add_edges_from(list(tree) + extra[:max(keep, 0)])
    return out


@pytest.fixture
def tri_chain():
    """2D triangular patch, n = 30, dmax = 0.9: contacts form on relaxation."""
    g, pos = triangular_patch(4, 10)
    return make_chain(g, 0.9, x0=pos, rng=21)


@pytest.fixture
def fcc_chain():
    """3D fcc box 2^3 cells (n = 32), dmax = 0.9."""
    g, pos = fcc_patch(2)
    return make_chain(g, 0.9, x0=pos, rng=22)
