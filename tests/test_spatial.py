"""Tests of openmm_chain.spatial: exact lattice counts, the dilution's coordination and
connectivity, the minimum separation of random points, seeds bit for bit, the elastic
network model of a bundled structure, and every error path."""

import os

import networkx as nx
import numpy as np
import pytest
from scipy.spatial import cKDTree

from openmm_chain import spatial
from openmm_chain.networks import validate_graph
from openmm_chain.spatial import (
    SPATIAL_NETWORKS,
    coordination,
    dilute,
    elastic_network,
    fcc_lattice,
    lattice,
    make_spatial_network,
    poisson_disk,
    positions,
    random_network,
    rewire,
    triangular_lattice,
)


def villin_pdb():
    import openmm.app

    return os.path.join(os.path.dirname(openmm.app.__file__), "data", "test.pdb")


@pytest.fixture(scope="module")
def villin():
    """The bundled villin structure, loaded once (8867 atoms with its water)."""
    import mdtraj as md

    return md.load(villin_pdb())


def check_spatial(graph, n, dim):
    """Nodes 0..n-1 with pos of length dim, simple, connected; return edges, positions."""
    assert type(graph) is nx.Graph
    assert list(graph.nodes) == list(range(n))
    edges = validate_graph(graph)  # labels, self loops, connectivity
    x = positions(graph)
    assert x.shape == (n, dim) and x.dtype == np.float64
    assert graph.graph["dim"] == dim
    return edges, x


def lengths(edges, x):
    return np.linalg.norm(x[edges[:, 1]] - x[edges[:, 0]], axis=1)


def same_graph(g1, g2):
    assert list(g1.edges) == list(g2.edges)
    np.testing.assert_array_equal(positions(g1), positions(g2))  # bit for bit


# --------------------------------------------------------------------------------- lattices

@pytest.mark.parametrize("shape", ["disc", "box"])
@pytest.mark.parametrize("n", [2, 7, 19, 500, 2000])
def test_triangular_patch(n, shape):
    g = triangular_lattice(n, shape=shape)
    edges, x = check_spatial(g, n, 2)
    np.testing.assert_allclose(lengths(edges, x), 10.0, rtol=1e-13)  # nearest neighbours only
    # every pair at distance a is linked: no missing neighbour
    assert len(cKDTree(x).query_pairs(10.0 * (1 + 1e-9))) == len(edges)
    assert np.array_equal(x[0], [0.0, 0.0])
    assert max(d for _, d in g.degree()) <= 6
    c = coordination(g)
    assert c["z"] == pytest.approx(2 * len(edges) / n) == pytest.approx(g.graph["z_full"])
    if n >= 19:
        assert c["z_bulk"] == 6.0


def test_triangular_exact_small_patches():
    # the centre and its first shell: a hexagon, 6 spokes + 6 rim links
    assert triangular_lattice(7).number_of_edges() == 12
    # two shells: 19 nodes, 42 links (3 n - 3 sqrt(12 n - 3) + 3 = 42 for a hexagon)
    assert triangular_lattice(19).number_of_edges() == 42
    # the disc is round: radius ~ a sqrt(n sqrt(3) / (2 pi)) for large n
    g = triangular_lattice(2000)
    assert g.graph["radius"] == pytest.approx(10.0 * np.sqrt(2000 * np.sqrt(3) / (2 * np.pi)),
                                              rel=0.03)
    # full coordination inside: 500 nodes have z = 5.68 < 6 (the free boundary)
    assert coordination(triangular_lattice(500))["z"] == pytest.approx(5.676)


@pytest.mark.parametrize("shape", ["ball", "box"])
@pytest.mark.parametrize("n", [2, 13, 500])
def test_fcc_patch(n, shape):
    g = fcc_lattice(n, shape=shape, spacing=2.5)
    edges, x = check_spatial(g, n, 3)
    np.testing.assert_allclose(lengths(edges, x), 2.5, rtol=1e-13)
    assert len(cKDTree(x).query_pairs(2.5 * (1 + 1e-9))) == len(edges)
    assert max(d for _, d in g.degree()) <= 12
    assert g.graph["spacing"] == 2.5


@pytest.mark.parametrize("n", [3, 50, 700])
def test_patches_are_whole(n):
    # the patch is the n nodes nearest the centre of the infinite lattice: no shell is
    # missing (the candidate cube was big enough): a bigger patch starts with the same
    # nodes in the same order, and the round patch has the expected radius
    for make in (triangular_lattice, fcc_lattice):
        for shape in ("disc", "box"):
            x = positions(make(n, shape=shape))
            big = positions(make(3 * n + 50, shape=shape))[:n]
            np.testing.assert_array_equal(x, big)  # same nodes, same order
    g = fcc_lattice(3000)
    volume_per_node = 10.0**3 / np.sqrt(2.0)  # fcc: a^3 / sqrt(2)
    r = (3 * 3000 * volume_per_node / (4 * np.pi)) ** (1 / 3)
    assert g.graph["radius"] == pytest.approx(r, rel=0.05)


def test_fcc_exact_small_patches():
    g = fcc_lattice(13)  # the centre and its 12 neighbours (a cuboctahedron)
    assert [d for _, d in g.degree()][0] == 12
    assert g.number_of_edges() == 12 + 24  # spokes + the cuboctahedron's 24 edges
    assert coordination(fcc_lattice(500))["z_bulk"] == 12.0


def test_round_shapes_are_one_shape():
    # "disc" and "ball" name the same round patch in either dimension
    same_graph(triangular_lattice(50, shape="ball"), triangular_lattice(50))
    assert triangular_lattice(50, shape="ball").graph["shape"] == "disc"
    same_graph(fcc_lattice(50, shape="disc"), fcc_lattice(50))
    assert random_network(50, 3, shape="disc", rng=0).graph["shape"] == "ball"
    with pytest.raises(ValueError, match=r"shape: expected one of 'disc', 'ball', 'box'"):
        triangular_lattice(50, shape="hexagon")


def test_lattice_by_dimension():
    assert lattice(50, 2).graph["network"] == "triangular"
    assert lattice(50, 3).graph["network"] == "fcc"
    assert lattice(50, 3, shape="box").graph["shape"] == "box"


# --------------------------------------------------------------------------------- dilution

@pytest.mark.parametrize("make, z", [(lambda: triangular_lattice(500), 2.5),
                                     (lambda: triangular_lattice(500), 4.0),
                                     (lambda: triangular_lattice(2000), 3.3),
                                     (lambda: fcc_lattice(500), 4.0),
                                     (lambda: fcc_lattice(500), 6.0)])
def test_dilute_reaches_z_and_stays_connected(make, z):
    full = make()
    n = full.number_of_nodes()
    for seed in range(5):
        g = dilute(full, z, rng=seed)
        edges, x = check_spatial(g, n, full.graph["dim"])
        assert len(edges) == round(z * n / 2)
        assert abs(coordination(g)["z"] - z) <= 1.0 / n  # rounding of m only
        # a subset of the original links, positions untouched
        assert set(map(tuple, edges.tolist())) <= set(map(tuple, validate_graph(full).tolist()))
        np.testing.assert_array_equal(x, positions(full))
        rec = g.graph["dilution"]
        assert rec["z_target"] == z and rec["removed"] == full.number_of_edges() - len(edges)
        # bulk nodes have more links than the boundary
        assert rec["z_bulk"] > rec["z"]


def test_dilute_to_a_tree_and_to_nothing_removed():
    full = triangular_lattice(300)
    tree = dilute(full, 2 * 299 / 300, rng=1)
    assert nx.is_tree(tree)
    same = dilute(full, full.graph["z_full"], rng=1)
    assert same.number_of_edges() == full.number_of_edges()


def test_dilute_keep_frequencies():
    # every link can go; links at boundary nodes (3 links in the full patch) are kept more
    # often than the mean, because the protected tree must reach those nodes
    full = triangular_lattice(37)
    m = full.number_of_edges()
    degree = dict(full.degree())
    count = np.zeros(m)
    index = {e: k for k, e in enumerate(full.edges)}
    trials = 200
    for seed in range(trials):
        for e in dilute(full, 3.0, rng=seed).edges:
            count[index[tuple(sorted(e))]] += 1
    kept = count / trials
    expected = round(3.0 * 37 / 2) / m
    assert kept.mean() == pytest.approx(expected, rel=1e-12)
    assert kept.max() < 0.9 and kept.min() > 0.4  # no link pinned in or out
    boundary = np.array([min(degree[u], degree[v]) == 3 for u, v in full.edges])
    se = np.sqrt(expected * (1 - expected) / (trials * boundary.sum()))
    assert kept[boundary].mean() > expected + 3 * se


def test_dilute_seeds_bit_for_bit():
    full = fcc_lattice(300)
    same_graph(dilute(full, 5.0, rng=3), dilute(full, 5.0, rng=3))
    assert list(dilute(full, 5.0, rng=3).edges) != list(dilute(full, 5.0, rng=4).edges)
    seq = np.random.SeedSequence(7)
    same_graph(dilute(full, 5.0, rng=seq), dilute(full, 5.0, rng=np.random.SeedSequence(7)))


def test_dilute_errors():
    full = triangular_lattice(100)
    with pytest.raises(ValueError, match=r"z: expected a mean coordination in \[1.98, 5"):
        dilute(full, 1.5)
    with pytest.raises(ValueError, match=r"z: expected a mean coordination in .*found 6"):
        dilute(full, 6.0)
    with pytest.raises(TypeError, match=r"z: expected a real number"):
        dilute(full, "4")
    with pytest.raises(ValueError, match=r"z: expected a finite number"):
        dilute(full, float("nan"))
    bare = nx.path_graph(5)
    with pytest.raises(ValueError, match=r"graph: expected a 'pos' attribute on every node"):
        dilute(bare, 2.0)
    broken = full.copy()
    broken.remove_edges_from(list(broken.edges(0)))
    with pytest.raises(ValueError, match=r"graph: expected a connected graph"):
        dilute(broken, 3.0)


# ---------------------------------------------------------------------------- random points

@pytest.mark.parametrize("dim, shape", [(2, "disc"), (2, "box"), (3, "ball"), (3, "box")])
def test_poisson_disk_minimum_separation(dim, shape):
    x, attempts = poisson_disk(400, dim, min_distance=10.0, shape=shape, rng=2)
    assert x.shape == (400, dim) and attempts >= 1
    nn = cKDTree(x).query(x, k=2)[0][:, 1]
    assert nn.min() >= 10.0 * (1 - 1e-12)
    # Bridson's disks are close to saturated: nobody is far from its nearest neighbour
    assert nn.max() < 2.0 * 10.0
    assert np.mean(nn) < 1.3 * 10.0


def test_poisson_disk_seeds_bit_for_bit():
    a, _ = poisson_disk(300, 2, rng=5)
    b, _ = poisson_disk(300, 2, rng=5)
    np.testing.assert_array_equal(a, b)
    c, _ = poisson_disk(300, 2, rng=6)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("join, extra", [("delaunay", {}), ("delaunay", {"max_length": 25.0}),
                                         ("knn", {}), ("knn", {"k": 4}),
                                         ("radius", {"radius": 18.0}), ("radius", {})])
def test_random_network_joins(dim, join, extra):
    n = 300 if dim == 2 else 150
    g = random_network(n, dim, join=join, rng=11, **extra)
    edges, x = check_spatial(g, n, dim)
    r = lengths(edges, x)
    assert r.min() >= 10.0 * (1 - 1e-12)  # min separation holds for linked pairs too
    assert g.graph["join"] == join and g.graph["spacing"] == 10.0
    assert 10.0 <= g.graph["mean_nn_distance"] < 13.0
    if join == "radius":
        radius = extra.get("radius", 20.0)
        assert g.graph["radius"] == radius and r.max() <= radius
        assert len(edges) == len(cKDTree(x).query_pairs(radius))
    if join == "knn":
        k = extra.get("k", {2: 6, 3: 12}[dim])
        degree = np.bincount(edges.ravel(), minlength=n)
        assert degree.min() >= k  # each node keeps its own k choices
    if "max_length" in extra:
        assert r.max() <= 25.0
    if join == "delaunay" and dim == 2 and not extra:
        # planar triangulation of the disc: m = 3 n - 3 - (hull vertices)
        from scipy.spatial import ConvexHull

        h = len(ConvexHull(x).vertices)
        assert len(edges) == 3 * 300 - 3 - h
    same_graph(g, random_network(n, dim, join=join, rng=11, **extra))


def test_random_network_errors():
    with pytest.raises(ValueError, match=r"join: expected one of 'delaunay', 'knn', 'radius'"):
        random_network(50, 2, join="gabriel")
    with pytest.raises(ValueError, match=r"dim: expected an integer <= 3"):
        random_network(50, 4)
    with pytest.raises(ValueError, match=r"k: applies to join='knn' only"):
        random_network(50, 2, k=3)
    with pytest.raises(ValueError, match=r"radius: applies to join='radius' only"):
        random_network(50, 2, join="knn", radius=20.0)
    with pytest.raises(ValueError, match=r"max_length: applies to join='delaunay' only"):
        random_network(50, 2, join="knn", max_length=20.0)
    with pytest.raises(ValueError, match=r"radius: expected a number in \(10, inf\)"):
        random_network(50, 2, join="radius", radius=5.0)
    with pytest.raises(ValueError, match=r"left \d+ connected components.*raise radius"):
        random_network(200, 2, join="radius", radius=10.5, rng=0)
    with pytest.raises(ValueError, match=r"left \d+ connected components.*raise k"):
        random_network(400, 2, join="knn", k=1, rng=0)
    with pytest.raises(ValueError, match=r"n: expected an integer >= 4"):
        random_network(3, 2)
    with pytest.raises(ValueError, match=r"shape: expected one of 'disc', 'ball', 'box'"):
        poisson_disk(50, 3, shape="square")
    with pytest.raises(ValueError, match=r"min_distance: expected a number in \(0, inf\)"):
        poisson_disk(50, 2, min_distance=0.0)


# -------------------------------------------------------------------------------- rewiring

@pytest.mark.parametrize("p", [0.0, 0.05, 0.3, 1.0])
@pytest.mark.parametrize("z", [2.5, 4.5])
def test_rewire_keeps_count_positions_and_connectivity(p, z):
    base = dilute(triangular_lattice(400), z, rng=1)
    g = rewire(base, p, rng=8)
    edges, x = check_spatial(g, 400, 2)  # connected, always
    m = len(edges)
    assert m == base.number_of_edges()
    np.testing.assert_array_equal(x, positions(base))
    rec = g.graph["rewiring"]
    assert rec["p"] == p
    assert rec["chosen"] == rec["rewired"] + rec["bridges_kept"] + rec["full"]
    old = set(base.edges)
    moved = sum(1 for e in g.edges if e not in old)
    assert moved <= rec["rewired"]  # a link can move back onto an old place
    if p == 0.0:
        assert rec["chosen"] == 0 and moved == 0
    else:
        # about p m links chosen: 5 binomial SE of slack
        assert abs(rec["chosen"] - p * m) <= 5 * np.sqrt(m * p * (1 - p)) + 1
        assert moved >= 0.5 * rec["rewired"]
    if z == 2.5 and p > 0:
        assert rec["bridges_kept"] > 0  # dangling links are bridges and stay
    assert g.graph["dilution"] == base.graph["dilution"]  # the history is kept


def test_rewire_a_tree_stays_a_tree():
    tree = dilute(triangular_lattice(200), 2 * 199 / 200, rng=0)
    g = rewire(tree, 0.9, rng=0)
    assert nx.is_tree(g)
    rec = g.graph["rewiring"]
    # a tree link is a bridge until an earlier rewiring closes a loop through it: none here
    assert rec["rewired"] == 0 and rec["bridges_kept"] == rec["chosen"] > 0


def test_rewire_moves_one_end_and_keeps_the_other():
    base = fcc_lattice(200)
    g = rewire(base, 0.2, rng=4)
    old = {frozenset(e) for e in base.edges}
    new = [frozenset(e) for e in g.edges if frozenset(e) not in old]
    assert new
    degree_old = dict(base.degree())
    # the kept ends keep their degree: the total is the same and nothing is lost
    assert sum(dict(g.degree()).values()) == sum(degree_old.values())
    # new links are long-range: most join nodes farther apart than a lattice neighbour
    x = positions(g)
    length = np.array([np.linalg.norm(x[a] - x[b]) for a, b in map(tuple, new)])
    assert np.mean(length > 10.0 * (1 + 1e-9)) > 0.9


def test_rewire_seeds_and_errors():
    base = fcc_lattice(200)
    same_graph(rewire(base, 0.2, rng=1), rewire(base, 0.2, rng=1))
    assert list(rewire(base, 0.2, rng=1).edges) != list(rewire(base, 0.2, rng=2).edges)
    with pytest.raises(ValueError, match=r"p: expected a number in \[0, 1\]"):
        rewire(base, 1.5)
    with pytest.raises(ValueError, match=r"graph: expected a 'pos' attribute"):
        rewire(nx.cycle_graph(5), 0.5)


def test_is_bridge():
    adj = {0: {1}, 1: {0, 2, 3}, 2: {1, 3}, 3: {1, 2}}  # a triangle 1-2-3 and a tail 0-1
    assert spatial._is_bridge(adj, 0, 1) and spatial._is_bridge(adj, 1, 0)
    assert not spatial._is_bridge(adj, 1, 2) and not spatial._is_bridge(adj, 3, 2)


# ------------------------------------------------------------------- elastic network model

def test_elastic_network_villin(villin):
    g = elastic_network(villin_pdb())  # villin headpiece HP35 with water: 35 C-alpha atoms
    edges, x = check_spatial(g, 35, 3)
    rec = g.graph
    assert rec["network"] == "enm" and rec["cutoff_nm"] == 1.5 and rec["source"] == "test.pdb"
    # consecutive C-alpha atoms are 0.38 nm apart: the scale maps that to a = 10
    assert rec["mean_nn_distance_nm"] == pytest.approx(0.385, abs=0.005)
    assert rec["scale"] == pytest.approx(10.0 / rec["mean_nn_distance_nm"], rel=1e-14)
    nn = cKDTree(x).query(x, k=2)[0][:, 1]
    assert nn.mean() == pytest.approx(10.0, rel=1e-12)
    # links are exactly the pairs within the cutoff, in the structure's nm
    r_nm = lengths(edges, x) / rec["scale"]
    assert r_nm.max() <= 1.5
    assert len(edges) == len(cKDTree(x / rec["scale"]).query_pairs(1.5))
    # the backbone is in: every residue linked to the next
    assert all(g.has_edge(i, i + 1) for i in range(34))
    assert g.nodes[0]["residue"] == "LEU1"
    # no pair starts inside the default repulsion range a/2
    assert nn.min() > 5.0
    # a shorter cutoff keeps fewer links; the raw nm positions on request
    assert elastic_network(villin, cutoff=0.8).number_of_edges() < len(edges)
    raw = elastic_network(villin, spacing=None)
    assert raw.graph["scale"] == 1.0
    np.testing.assert_allclose(positions(raw) * rec["scale"], x, rtol=1e-14)


def test_elastic_network_relaxes_to_a_certified_minimum(villin):
    from openmm_chain.chain import make_chain
    from openmm_chain.relax import relax

    chain = make_chain(elastic_network(villin, cutoff=1.0), 0.9, rng=3)
    assert chain.dim == 3 and chain.n == 35
    # every pair within the cutoff is linked, so the closest pair is a link: rc is half it
    assert chain.cutoff == pytest.approx(0.5 * min(lengths(chain.edges, chain.x0)),
                                         rel=1e-12)
    state = relax(chain, engine="reference")
    assert state.converged and state.x.shape == (35, 3)
    assert state.delta_rg2 < 0  # it contracts


def test_elastic_network_from_a_trajectory_and_errors(tmp_path, villin):
    traj = villin
    assert elastic_network(traj).graph["source"] == "mdtraj.Trajectory"
    with pytest.raises(ValueError, match=r"structure: expected an existing structure file"):
        elastic_network(tmp_path / "missing.pdb")
    with pytest.raises(ValueError, match=r"selection: expected at least 2 atoms, found 0"):
        elastic_network(traj, selection="name XYZ")
    with pytest.raises(ValueError, match=r"cutoff=0.2 nm leaves \d+ connected components"):
        elastic_network(traj, cutoff=0.2)
    with pytest.raises(ValueError, match=r"cutoff: expected a number in \(0, inf\)"):
        elastic_network(traj, cutoff=-1.0)
    with pytest.raises(ValueError, match=r"frame: expected an integer <= 0"):
        elastic_network(traj, frame=1)


# ------------------------------------------------------------------------ reading, by name

def test_positions_errors():
    with pytest.raises(TypeError, match=r"graph: expected a networkx.Graph"):
        positions([[0.0, 1.0]])
    g = nx.Graph()
    g.add_node(0, pos=(0.0, 0.0))
    g.add_node(1, pos=(1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"expected 'pos' of one length on every node"):
        positions(g)
    g = nx.Graph()
    g.add_node(1, pos=(0.0, 0.0))
    with pytest.raises(ValueError, match=r"expected node labels exactly 0..0"):
        positions(g)
    g = nx.Graph()
    g.add_node(0, pos=(np.nan, 0.0))
    with pytest.raises(ValueError, match=r"expected finite positions"):
        positions(g)
    # networkx's own geometric graphs read as they are
    geo = nx.random_geometric_graph(20, 0.5, seed=1)
    assert positions(geo).shape == (20, 2)


def test_make_spatial_network_by_name():
    g = make_spatial_network("triangular", 500, z=4.5, p=0.1, rng=3)
    check_spatial(g, 500, 2)
    assert g.graph["dilution"]["z"] == pytest.approx(4.5, abs=1 / 500)
    assert g.graph["rewiring"]["p"] == 0.1
    same_graph(g, make_spatial_network("triangular", 500, z=4.5, p=0.1, rng=3))
    # one Generator, in turn: the same as doing the three steps by hand
    gen = np.random.default_rng(3)
    by_hand = rewire(dilute(triangular_lattice(500), 4.5, rng=gen), 0.1, rng=gen)
    same_graph(g, by_hand)
    g = make_spatial_network("delaunay", 200, dim=3, z=6.0, rng=0)
    check_spatial(g, 200, 3)
    assert g.graph["join"] == "delaunay" and g.graph["dilution"]["z"] == 6.0
    assert make_spatial_network("fcc", 100).graph["network"] == "fcc"
    assert set(SPATIAL_NETWORKS) == {"triangular", "fcc", "delaunay"}
    assert spatial.DIMENSIONS == {"triangular": (2,), "fcc": (3,), "delaunay": (2, 3)}
    with pytest.raises(ValueError, match=r"name: expected one of 'triangular', 'fcc'"):
        make_spatial_network("square", 100)
    with pytest.raises(TypeError, match=r"unexpected keyword argument 'join'"):
        make_spatial_network("fcc", 100, join="knn")
    with pytest.raises(ValueError, match=r"p: expected a number in \[0, 1\]"):
        make_spatial_network("fcc", 100, p=-0.1)
    with pytest.raises(ValueError, match=r"z: expected a number in \[2, inf\), found 1.99"):
        make_spatial_network("fcc", 100, z=1.99)


def test_spatial_kinds_in_the_network_registry():
    from openmm_chain.chain import make_chain
    from openmm_chain.networks import NETWORKS, make_network, network_kind

    for name in ("triangular", "fcc", "delaunay"):
        kind = NETWORKS[name]
        assert network_kind(name) is kind and kind.generator is SPATIAL_NETWORKS[name]
    g = make_network("triangular", 300, z=4.0, rng=5)
    same_graph(g, make_spatial_network("triangular", 300, z=4.0, rng=5))
    # a chain reads the positions from the nodes
    chain = make_chain(g, 0.5, rng=1)
    assert chain.dim == 2 and np.array_equal(chain.x0, positions(g))
    assert chain.cutoff == pytest.approx(5.0)  # a/2
    with pytest.raises(ValueError, match=r"z: expected a number in \[2, inf\)"):
        NETWORKS["fcc"].check({"z": 1.5}, 100)
    with pytest.raises(ValueError, match=r"dim: expected one of 2, 3, found 4"):
        NETWORKS["delaunay"].check({"dim": 4}, 100)


def test_module_constants():
    assert spatial.DEFAULT_SPACING == 10.0


def test_the_documented_example_runs():
    # docs/spatial.md opens with a runnable example: run it as written
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "docs" / "spatial.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    scope = {}
    exec(compile(code, "docs/spatial.md", "exec"), scope)
    assert scope["state"].converged and scope["chain"].dim == 2
    fit = scope["fit"]
    assert fit.affine_part + fit.nonaffine_part == pytest.approx(scope["state"].delta_rg2,
                                                                 rel=1e-10)
