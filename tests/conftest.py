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
# The package's spatial generators (nearest-neighbour distance a = 10 nm, cutoff a/2).

def triangular_patch(n):
    """Full 2D triangular lattice disc of ``n`` nodes: (graph, positions (n, 2))."""
    from openmm_chain.spatial import positions, triangular_lattice

    g = triangular_lattice(n)
    return g, positions(g)


def fcc_patch(n):
    """Full 3D fcc ball of ``n`` nodes: (graph, positions (n, 3))."""
    from openmm_chain.spatial import fcc_lattice, positions

    g = fcc_lattice(n)
    return g, positions(g)


def diluted(graph, z, *, rng):
    """``graph`` diluted to mean coordination ``z``, connected (spatial.dilute)."""
    from openmm_chain.spatial import dilute

    return dilute(graph, z, rng=rng)


@pytest.fixture
def tri_chain():
    """2D triangular patch, n = 30, dmax = 0.9: contacts form on relaxation."""
    g, pos = triangular_patch(30)
    return make_chain(g, 0.9, x0=pos, rng=21)


@pytest.fixture
def fcc_chain():
    """3D fcc ball, n = 32, dmax = 0.9."""
    g, pos = fcc_patch(32)
    return make_chain(g, 0.9, x0=pos, rng=22)
