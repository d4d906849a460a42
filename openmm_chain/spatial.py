"""Networks embedded in 2D and 3D space: lattice patches, random points, dilution,
rewiring, and elastic network models of proteins read from structure files.

Contract
--------
* Every generator returns a :class:`networkx.Graph` with nodes exactly ``0 .. n-1`` and
  the node attribute ``"pos"``: a tuple of ``d`` floats (nm), networkx's convention (as in
  :func:`networkx.random_geometric_graph`). :func:`positions` turns it into the
  ``(n, d)`` array that :class:`~openmm_chain.chain.Chain` takes. Each edge is one
  spring; its unstrained rest length is the distance between its ends in these
  positions. There are no self loops or multiple links, and every graph is connected.
* The node attribute ``"bulk"`` (bool) marks the nodes away from the free boundary (see
  :func:`coordination`); ``graph.graph`` records the generator (``"network"``), the
  dimension (``"dim"``), the nearest-neighbour distance (``"spacing"``), the parameters
  and what was done (``"dilution"``, ``"rewiring"``: their counts).
* :data:`SPATIAL_NETWORKS` names three kinds (lattice or Delaunay network, then dilution,
  then rewiring); they are also kinds of :data:`openmm_chain.networks.NETWORKS`, so
  ``make_network``, sweeps and the command line (``--dim``) know them.
* Patches are ordered from the centre out: node 0 is the node nearest the centre (a
  lattice node at the origin), and the ``n`` nodes are the ``n`` nearest the centre in
  the Euclidean norm (``shape="disc"``/``"ball"``) or in the maximum norm
  (``shape="box"``: a square or cube), ties broken by a fixed order of the coordinates,
  so the last shell is filled in part and ``n`` is exactly what was asked for.
* The nearest-neighbour distance is ``a = 10`` nm by default (the 1D chain's spacing);
  random points keep every pair at least ``a`` apart. The chain's default repulsion
  cutoff ``rc = a/2`` therefore starts with no pair in contact.
* Every random function takes a keyword-only ``rng=None`` (an int seed, a
  :class:`numpy.random.SeedSequence` or a :class:`numpy.random.Generator`) and calls
  :func:`numpy.random.default_rng` on it once (SPEC 7); the same seed gives the same
  graph and positions bit for bit.
* Bad input raises ``TypeError`` (wrong type) or ``ValueError`` (bad value), naming the
  argument, what was found and what was expected.
"""

from __future__ import annotations

import os
from pathlib import Path

import networkx as nx
import numpy as np
from scipy import sparse, spatial
from scipy.sparse import csgraph

from ._validate import check_choice, check_float, check_int

__all__ = [
    "DEFAULT_SPACING",
    "SHAPES",
    "SPATIAL_NETWORKS",
    "positions",
    "coordination",
    "triangular_lattice",
    "fcc_lattice",
    "lattice",
    "dilute",
    "poisson_disk",
    "random_network",
    "rewire",
    "elastic_network",
    "make_spatial_network",
    "triangular",
    "fcc",
    "delaunay",
    "DIMENSIONS",
]

#: Nearest-neighbour distance a (nm) of every generator here, as the 1D chain's spacing.
DEFAULT_SPACING = 10.0

#: Coordination of a bulk node in the full lattice.
_FULL_COORDINATION = {"triangular": 6, "fcc": 12}

#: Patch shapes: "disc" and "ball" are one shape (the round one, a 2-ball is a disc), each
#: accepted in either dimension and recorded under the dimension's own name.
SHAPES = ("disc", "ball", "box")
_ROUND = {2: "disc", 3: "ball"}

# Bulk nodes of off-lattice networks are at least this many spacings from the convex hull.
_BULK_DEPTH = 2.0

# Bridson's algorithm: candidates tried around each active point before it retires (the
# value of Bridson 2007), and the density of the filled domain used to size it first
# (measured: 0.61 / a^2 in 2D and 0.575 / a^3 in 3D; a guess too high costs a retry).
_BRIDSON_K = 30
_BRIDSON_DENSITY = 0.55


# ---------------------------------------------------------------------------------------
# reading a spatial graph
# ---------------------------------------------------------------------------------------

def positions(graph) -> np.ndarray:
    """The node positions of a spatial graph as an array.

    Parameters
    ----------
    graph : networkx.Graph
        Nodes ``0 .. n-1``, each with a ``"pos"`` attribute of the same length ``d``.

    Returns
    -------
    ndarray, shape (n, d), nm
        Row ``i`` is the position of node ``i``.

    Raises
    ------
    TypeError
        If ``graph`` is not a networkx.Graph.
    ValueError
        If the nodes are not ``0 .. n-1``, a node has no ``"pos"``, or the positions do
        not all have the same length or are not finite.

    Examples
    --------
    >>> positions(triangular_lattice(3)).round(3)
    array([[ 0.  ,  0.  ],
           [-5.  , -8.66],
           [ 5.  , -8.66]])
    """
    if not isinstance(graph, nx.Graph):
        raise TypeError(f"graph: expected a networkx.Graph, found {type(graph).__name__}")
    n = graph.number_of_nodes()
    if set(graph.nodes) != set(range(n)):
        raise ValueError(f"graph: expected node labels exactly 0..{n - 1}")
    missing = [i for i in range(n) if "pos" not in graph.nodes[i]]
    if missing:
        raise ValueError(f"graph: expected a 'pos' attribute on every node, found none on "
                         f"{len(missing)} node(s), e.g. node {missing[0]}")
    rows = [graph.nodes[i]["pos"] for i in range(n)]
    lengths = {len(np.atleast_1d(p)) for p in rows}
    if len(lengths) != 1:
        raise ValueError(f"graph: expected 'pos' of one length on every node, found lengths "
                         f"{sorted(lengths)}")
    x = np.array(rows, dtype=float).reshape(n, -1)
    if not np.all(np.isfinite(x)):
        raise ValueError("graph: expected finite positions, found NaN or infinity")
    return x


def coordination(graph) -> dict:
    """Mean coordination of a network, over all nodes and over the bulk nodes.

    Parameters
    ----------
    graph : networkx.Graph
        A graph from this module (the ``"bulk"`` node attribute is read where present).

    Returns
    -------
    dict
        ``z``: ``2 m / n`` over all nodes, boundary included (the number every target
        ``z`` in this module refers to); ``z_bulk``: the mean degree of the nodes marked
        ``bulk`` (NaN if there are none); ``n_bulk``: how many there are.

    Notes
    -----
    Boundary nodes have fewer links than bulk ones, so ``z < z_bulk`` for a patch with a
    free boundary: the full triangular disc of 500 nodes has ``z = 5.68`` against 6 in
    the bulk, the fcc ball of 500 nodes ``z = 9.89`` against 12. Lattice patches call a
    node bulk if it has the full lattice coordination before dilution; off-lattice
    networks if it lies at least two spacings inside the convex hull of the nodes.

    Examples
    --------
    >>> c = coordination(triangular_lattice(7))
    >>> c["z"], c["z_bulk"], c["n_bulk"]
    (3.4285714285714284, 6.0, 1)
    """
    n = graph.number_of_nodes()
    degree = np.array([d for _, d in sorted(graph.degree())], dtype=float)
    bulk = np.array([bool(graph.nodes[i].get("bulk", False)) for i in range(n)])
    z_bulk = float(degree[bulk].mean()) if bulk.any() else float("nan")
    return {"z": 2.0 * graph.number_of_edges() / n, "z_bulk": z_bulk, "n_bulk": int(bulk.sum())}


# ---------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------

def _graph(x, edges, bulk, /, **attrs) -> nx.Graph:
    """A Graph with nodes 0..n-1 carrying ``pos`` and ``bulk``, and ``edges``."""
    graph = nx.Graph(**attrs)
    graph.add_nodes_from((i, {"pos": tuple(row), "bulk": bool(b)})
                         for i, (row, b) in enumerate(zip(x.tolist(), bulk.tolist())))
    graph.add_edges_from(zip(edges[:, 0].tolist(), edges[:, 1].tolist()))
    return graph


def _sorted_edges(edges) -> np.ndarray:
    """Rows (i, j) with i < j, sorted lexicographically, without repeats, as int64."""
    edges = np.sort(np.asarray(edges, dtype=np.int64).reshape(-1, 2), axis=1)
    return np.unique(edges, axis=0)


def _n_components(n: int, edges: np.ndarray) -> int:
    adj = sparse.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    return int(csgraph.connected_components(adj, directed=False)[0])


def _nearest(x, n: int, norm: str) -> np.ndarray:
    """Indices of the ``n`` rows of ``x`` nearest the origin, nearest first.

    Distances are rounded to 1e-9 of the largest one so that a lattice shell is one tie,
    broken by the coordinates (last axis first): the order never depends on round-off.
    """
    dist = np.linalg.norm(x, axis=1) if norm == "euclid" else np.max(np.abs(x), axis=1)
    key = np.round(dist / max(float(dist.max()), 1e-300), 9)
    order = np.lexsort(tuple(x[:, k] for k in range(x.shape[1])) + (key,))
    return order[:n]


def _check_spacing(spacing) -> float:
    return check_float("spacing", spacing, low=0.0, low_open=True)


def _check_shape(dim: int, shape) -> str:
    """``shape`` (None: round) under the dimension's own name."""
    if shape is None:
        return _ROUND[dim]
    check_choice("shape", shape, SHAPES)
    return "box" if shape == "box" else _ROUND[dim]


def _neighbour_edges(x, spacing: float) -> np.ndarray:
    """Pairs at the lattice's nearest-neighbour distance (the next shell is >= sqrt(2) a)."""
    return _sorted_edges(spatial.cKDTree(x).query_pairs(1.1 * spacing, output_type="ndarray"))


def _hull_bulk(x, spacing: float) -> np.ndarray:
    """Nodes at least ``_BULK_DEPTH`` spacings inside the convex hull."""
    try:
        hull = spatial.ConvexHull(x)
    except spatial.QhullError:  # flat or too few points: no interior
        return np.zeros(x.shape[0], dtype=bool)
    # facet equations A x + b <= 0 inside, with unit normals A: -(A x + b) is the depth
    depth = -(x @ hull.equations[:, :-1].T + hull.equations[:, -1]).max(axis=1)
    return depth >= _BULK_DEPTH * spacing


# ---------------------------------------------------------------------------------------
# lattice patches
# ---------------------------------------------------------------------------------------

def _lattice_patch(name, dim, n, shape, spacing, points_in_cube):
    n = check_int("n", n, minimum=2)
    spacing = _check_spacing(spacing)
    shape = _check_shape(dim, shape)
    # a cube of lattice indices holding the patch: the round patch reaches index
    # 0.83 n^(1/2) (triangular, along the skewed axis) or 0.78 n^(1/3) (fcc, in units
    # a/sqrt(2)), the box 0.73 n^(1/2) or 0.63 n^(1/3); n^(1/d) + 2 covers all four.
    half = int(np.ceil(n ** (1.0 / dim))) + 2
    x = points_in_cube(half) * spacing
    keep = _nearest(x, n, "euclid" if shape != "box" else "max")
    x = x[keep]
    edges = _neighbour_edges(x, spacing)
    degree = np.bincount(edges.ravel(), minlength=n)
    bulk = degree == _FULL_COORDINATION[name]
    radius = (np.linalg.norm(x, axis=1) if shape != "box" else np.abs(x).max(axis=1)).max()
    return _graph(x, edges, bulk, network=name, dim=dim, n=n, shape=shape, spacing=spacing,
                  radius=float(radius), z_full=2.0 * len(edges) / n)


def _triangular_points(half: int) -> np.ndarray:
    i, j = np.meshgrid(np.arange(-half, half + 1), np.arange(-half, half + 1), indexing="ij")
    i, j = i.ravel(), j.ravel()
    return np.column_stack([i + 0.5 * j, (np.sqrt(3.0) / 2.0) * j])


def _fcc_points(half: int) -> np.ndarray:
    # fcc = integer points with an even coordinate sum, in units of a / sqrt(2)
    r = np.arange(-half, half + 1)
    g = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    g = g[g.sum(axis=1) % 2 == 0]
    return g / np.sqrt(2.0)


def triangular_lattice(n, *, shape=None, spacing=DEFAULT_SPACING) -> nx.Graph:
    """A patch of ``n`` nodes of the 2D triangular lattice, nearest neighbours linked.

    Parameters
    ----------
    n : int
        Number of nodes, >= 2.
    shape : {"disc", "box"}, optional
        The ``n`` lattice nodes nearest the centre (node 0, at the origin) in the
        Euclidean norm (``"disc"``, the default, or its synonym ``"ball"``: a disc of
        radius ``~ a sqrt(n sqrt(3) / (2 pi))``) or in the maximum norm (a square).
    spacing : float, nm
        Nearest-neighbour distance a.

    Returns
    -------
    networkx.Graph
        Bulk coordination 6; ``graph.graph`` has ``radius`` (largest distance of a node
        from the centre, in that norm) and ``z_full`` (``2 m / n``).

    Examples
    --------
    >>> g = triangular_lattice(500)
    >>> g.number_of_edges(), round(g.graph["z_full"], 2)
    (1419, 5.68)
    """
    return _lattice_patch("triangular", 2, n, shape, spacing, _triangular_points)


def fcc_lattice(n, *, shape=None, spacing=DEFAULT_SPACING) -> nx.Graph:
    """A patch of ``n`` nodes of the 3D face-centred cubic lattice, nearest neighbours
    linked (cubic cell side ``a sqrt(2)``).

    Parameters
    ----------
    n : int
        Number of nodes, >= 2.
    shape : {"ball", "box"}, optional
        The ``n`` lattice nodes nearest the centre (node 0, at the origin) in the
        Euclidean norm (``"ball"``, the default, or its synonym ``"disc"``) or in the
        maximum norm (a cube along the cubic axes).
    spacing : float, nm
        Nearest-neighbour distance a.

    Returns
    -------
    networkx.Graph
        Bulk coordination 12; ``graph.graph`` as for :func:`triangular_lattice`.

    Examples
    --------
    >>> g = fcc_lattice(500)
    >>> g.number_of_edges(), round(g.graph["z_full"], 2)
    (2473, 9.89)
    """
    return _lattice_patch("fcc", 3, n, shape, spacing, _fcc_points)


def lattice(n, dim, *, shape=None, spacing=DEFAULT_SPACING) -> nx.Graph:
    """The triangular patch for ``dim = 2``, the fcc patch for ``dim = 3``.

    ``shape`` defaults to the disc or the ball.
    """
    dim = check_int("dim", dim, minimum=2, maximum=3)
    if dim == 2:
        return triangular_lattice(n, shape=shape, spacing=spacing)
    return fcc_lattice(n, shape=shape, spacing=spacing)


# ---------------------------------------------------------------------------------------
# dilution
# ---------------------------------------------------------------------------------------

def _check_spatial(graph, name="graph"):
    """Edges and positions of a spatial graph (connected, nodes 0..n-1 with ``pos``)."""
    # imported here: openmm_chain.networks imports this module for its registry
    from .networks import validate_graph

    edges = validate_graph(graph, name)
    return edges, positions(graph)


def _copy_with_edges(graph, edges, /, **record) -> nx.Graph:
    out = nx.Graph(**graph.graph, **record)
    out.add_nodes_from(graph.nodes(data=True))
    out.add_edges_from(zip(edges[:, 0].tolist(), edges[:, 1].tolist()))
    return out


def dilute(graph, z, *, rng=None) -> nx.Graph:
    """Remove random links down to a mean coordination ``z``, keeping the graph connected.

    Parameters
    ----------
    graph : networkx.Graph
        A connected spatial graph (nodes ``0 .. n-1`` with ``"pos"``).
    z : float
        Target mean coordination ``2 m / n`` over all nodes, boundary nodes included,
        between that of a spanning tree, ``2 (n - 1) / n``, and the graph's own.
    rng : None, int, SeedSequence or Generator
        Seed (SPEC 7).

    Returns
    -------
    networkx.Graph
        The same nodes and positions with ``m = round(z n / 2)`` of the links.
        ``graph.graph["dilution"]`` records ``z_target``, ``z`` (reached: ``2 m / n``),
        ``z_bulk`` (over the bulk nodes, see :func:`coordination`), ``z_before``,
        ``removed`` and ``rule``.

    Raises
    ------
    ValueError
        If ``z`` is outside ``[2 (n - 1) / n, z of graph]``, or the graph is not a
        connected spatial graph.

    Notes
    -----
    The rule: draw i.i.d. uniform weights on the links and protect the minimum spanning
    tree under them (Kruskal's random spanning tree: every link can be in it, but it is
    not the uniform spanning tree); then remove links outside that tree uniformly at
    random, without replacement, until ``m`` links are left. Connectivity holds by
    construction, and given the tree every removal among the other links is equally
    likely. Links at weakly linked (boundary) nodes are in the tree more often, so they
    are kept more often than the mean: on the 37-node disc diluted to ``z = 3``, links are
    kept with frequencies 0.53-0.72 against a mean of 0.62.

    Examples
    --------
    >>> g = dilute(triangular_lattice(500), 4.0, rng=1)
    >>> g.number_of_edges(), g.graph["dilution"]["z"]
    (1000, 4.0)
    """
    edges, _ = _check_spatial(graph)
    n = graph.number_of_nodes()
    z_before = 2.0 * len(edges) / n
    z_min = 2.0 * (n - 1) / n
    z = check_float("z", z)
    if not (z_min - 1e-12 <= z <= z_before + 1e-12):
        raise ValueError(f"z: expected a mean coordination in [{z_min:.4g}, {z_before:.4g}] "
                         f"(a spanning tree .. this graph), found {z:g}")
    target = min(max(int(round(z * n / 2.0)), n - 1), len(edges))
    rng = np.random.default_rng(rng)
    weight = 1.0 + rng.random(len(edges))  # > 0: a zero weight would read as no link
    tree = csgraph.minimum_spanning_tree(
        sparse.coo_matrix((weight, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr())
    tree = tree.tocoo()
    tree_keys = np.minimum(tree.row, tree.col).astype(np.int64) * n + np.maximum(tree.row,
                                                                                  tree.col)
    keys = edges[:, 0] * n + edges[:, 1]
    in_tree = np.isin(keys, tree_keys)
    others = np.flatnonzero(~in_tree)
    kept = rng.choice(others, size=target - (n - 1), replace=False)
    keep = np.sort(np.concatenate([np.flatnonzero(in_tree), kept]))
    out = _copy_with_edges(graph, edges[keep])
    c = coordination(out)
    out.graph["dilution"] = {"z_target": z, "z": c["z"], "z_bulk": c["z_bulk"],
                             "z_before": z_before, "removed": int(len(edges) - len(keep)),
                             "rule": "random spanning tree protected, other links removed "
                                     "uniformly at random"}
    return out


# ---------------------------------------------------------------------------------------
# random points
# ---------------------------------------------------------------------------------------

def _bridson(rho, dim, r, shape, gen):
    """Bridson's Poisson-disk sampling (SIGGRAPH 2007 sketch) of the domain of half-width
    ``rho`` (a ball or a cube about the origin): every pair at least ``r`` apart, the
    domain filled until no active point can place a new one in ``_BRIDSON_K`` tries."""
    box = shape == "box"

    def inside(p):
        return np.all(np.abs(p) <= rho, axis=-1) if box else np.sum(p * p, axis=-1) <= rho**2

    # cells of diagonal just under r hold at most one point; a point closer than r to a
    # candidate is then at most 2 cells away along each axis (r / cell = sqrt(d) < 2).
    # The grid is padded by 2 cells on every side, so a neighbour window never leaves it.
    cell = r / np.sqrt(dim) * (1.0 - 1e-9)
    ncell = int(np.ceil(2.0 * rho / cell)) + 5
    strides = ncell ** np.arange(dim - 1, -1, -1)
    grid = np.full(ncell**dim, -1, dtype=np.int64)
    window = np.stack(np.meshgrid(*([np.arange(-2, 3)] * dim), indexing="ij"),
                      axis=-1).reshape(-1, dim) @ strides

    def cell_of(p):
        return np.floor((p + rho) / cell).astype(np.int64) + 2

    cap = 1024
    pts = np.empty((cap, dim))
    while True:  # the first point: uniform in the domain
        p = gen.uniform(-rho, rho, size=dim)
        if inside(p):
            break
    pts[0] = p
    grid[cell_of(p) @ strides] = 0
    count = 1
    active = [0]
    r2 = r * r
    shell = 2.0**dim - 1.0
    while active:
        slot = int(gen.integers(len(active)))
        centre = pts[active[slot]]
        direction = gen.normal(size=(_BRIDSON_K, dim))
        direction /= np.sqrt(np.sum(direction * direction, axis=1))[:, None]
        # radius uniform in the volume of the shell r .. 2r
        radius = r * (1.0 + shell * gen.random(_BRIDSON_K)) ** (1.0 / dim)
        cand = centre + direction * radius[:, None]
        ok = inside(cand)
        tried = np.flatnonzero(ok)  # only candidates inside the domain have a cell
        if tried.size:
            who = grid[(cell_of(cand[tried]) @ strides)[:, None] + window[None, :]]
            which, slot_of = np.nonzero(who >= 0)
            diff = pts[who[which, slot_of]] - cand[tried[which]]
            close = np.sum(diff * diff, axis=1) < r2
            ok[tried[which[close]]] = False
        if ok.any():
            new = cand[int(np.argmax(ok))]
            if count == cap:
                cap *= 2
                pts = np.resize(pts, (cap, dim))
            pts[count] = new
            grid[cell_of(new) @ strides] = count
            active.append(count)
            count += 1
        else:
            active[slot] = active[-1]
            active.pop()
    return pts[:count].copy()


def poisson_disk(n, dim, *, min_distance=DEFAULT_SPACING, shape=None, rng=None):
    """``n`` random points with every pair at least ``min_distance`` apart.

    Parameters
    ----------
    n : int
        Number of points, >= 2.
    dim : {2, 3}
    min_distance : float, nm
        Smallest allowed distance between two points.
    shape : {"disc", "ball", "box"}, optional
        Shape of the patch (default the disc or the ball).
    rng : None, int, SeedSequence or Generator
        Seed (SPEC 7).

    Returns
    -------
    x : ndarray, shape (n, dim), nm
        Ordered from the centre out, as the lattice patches.
    attempts : int
        How many domains were filled (a domain too small for ``n`` points is refilled
        1.25 times wider).

    Notes
    -----
    Bridson's algorithm fills a ball (or cube) about the origin, sized from the density
    it reaches (about 0.61 points per ``min_distance^2`` in 2D, 0.575 per
    ``min_distance^3`` in 3D), to saturation; the ``n`` points nearest the centre are
    kept, so the cut is away from the domain's own edge.
    """
    n = check_int("n", n, minimum=2)
    dim = check_int("dim", dim, minimum=2, maximum=3)
    r = check_float("min_distance", min_distance, low=0.0, low_open=True)
    shape = _check_shape(dim, shape)
    gen = np.random.default_rng(rng)
    unit = {("disc", 2): np.pi, ("ball", 3): 4.0 * np.pi / 3.0}.get((shape, dim), 2.0**dim)
    # room for n points plus a boundary layer of two min_distance
    rho = (n / (_BRIDSON_DENSITY * unit)) ** (1.0 / dim) * r + 2.0 * r
    for attempt in range(1, 21):
        x = _bridson(rho, dim, r, shape, gen)
        norm = np.linalg.norm(x, axis=1) if shape != "box" else np.abs(x).max(axis=1)
        if np.count_nonzero(norm <= rho - 2.0 * r) >= n:
            return x[_nearest(x, n, "euclid" if shape != "box" else "max")], attempt
        rho *= 1.25
    raise RuntimeError("poisson_disk: the domain never held n points")  # not reached


_JOINS = ("delaunay", "knn", "radius")


def random_network(n, dim, *, join="delaunay", k=None, radius=None, max_length=None,
                   min_distance=DEFAULT_SPACING, shape=None, rng=None) -> nx.Graph:
    """Random points with a minimum separation (:func:`poisson_disk`), joined into a
    spring network.

    Parameters
    ----------
    n : int
        Number of nodes, >= 2 (>= dim + 2 for ``"delaunay"``).
    dim : {2, 3}
    join : {"delaunay", "knn", "radius"}
        ``"delaunay"``: the edges of the Delaunay triangulation (scipy.spatial.Delaunay),
        optionally without those longer than ``max_length``; ``"knn"``: each node linked
        to its ``k`` nearest neighbours (a link if either end chose it); ``"radius"``:
        every pair closer than ``radius``.
    k : int, optional
        For ``"knn"``; default 6 in 2D and 12 in 3D (the full lattices' coordination).
    radius : float, nm, optional
        For ``"radius"``; default ``2 min_distance`` (1.5 leaves patches of 2000 nodes
        in pieces).
    max_length : float, nm, optional
        For ``"delaunay"``: leave out links longer than this (the long, thin triangles
        at the convex hull). Default: keep all.
    min_distance : float, nm
        The points' minimum separation, which is also the ``spacing`` recorded.
    shape : {"disc", "ball", "box"}, optional
        Patch shape (default the disc or the ball).
    rng : None, int, SeedSequence or Generator
        Seed (SPEC 7).

    Returns
    -------
    networkx.Graph
        ``graph.graph`` records ``join`` and its parameter, ``min_distance``,
        ``mean_nn_distance`` (the mean distance of a node to its nearest neighbour),
        ``dropped`` (links left out by ``max_length``) and ``attempts``.

    Raises
    ------
    ValueError
        Bad parameters, or a join that leaves the network disconnected (the message says
        to raise ``k``, ``radius`` or ``max_length``).

    Examples
    --------
    >>> g = random_network(200, 2, rng=0)
    >>> g.number_of_nodes(), g.graph["join"], g.graph["min_distance"]
    (200, 'delaunay', 10.0)
    """
    dim = check_int("dim", dim, minimum=2, maximum=3)
    join = check_choice("join", join, _JOINS)
    n = check_int("n", n, minimum=dim + 2 if join == "delaunay" else 2)
    min_distance = check_float("min_distance", min_distance, low=0.0, low_open=True)
    record = {}
    if join == "knn":
        k = check_int("k", {2: 6, 3: 12}[dim] if k is None else k, minimum=1, maximum=n - 1)
        record["k"] = k
    elif k is not None:
        raise ValueError(f"k: applies to join='knn' only, found join={join!r}")
    if join == "radius":
        radius = check_float("radius", 2.0 * min_distance if radius is None else radius,
                             low=min_distance, low_open=True)
        record["radius"] = radius
    elif radius is not None:
        raise ValueError(f"radius: applies to join='radius' only, found join={join!r}")
    if join == "delaunay":
        if max_length is not None:
            max_length = check_float("max_length", max_length, low=min_distance)
        record["max_length"] = max_length
    elif max_length is not None:
        raise ValueError(f"max_length: applies to join='delaunay' only, found join={join!r}")
    x, attempts = poisson_disk(n, dim, min_distance=min_distance, shape=shape, rng=rng)
    tree = spatial.cKDTree(x)
    dropped = 0
    if join == "delaunay":
        simplices = spatial.Delaunay(x).simplices
        pairs = [simplices[:, [a, b]] for a in range(dim + 1) for b in range(a + 1, dim + 1)]
        edges = _sorted_edges(np.concatenate(pairs))
        if max_length is not None:
            length = np.linalg.norm(x[edges[:, 1]] - x[edges[:, 0]], axis=1)
            dropped = int(np.count_nonzero(length > max_length))
            edges = edges[length <= max_length]
    elif join == "knn":
        _, nb = tree.query(x, k=k + 1)
        edges = _sorted_edges(np.column_stack([np.repeat(np.arange(n), k), nb[:, 1:].ravel()]))
    else:
        edges = _sorted_edges(tree.query_pairs(radius, output_type="ndarray"))
    n_comp = _n_components(n, edges) if len(edges) else n
    if n_comp != 1:
        hint = {"knn": "raise k", "radius": "raise radius", "delaunay": "raise max_length"}
        raise ValueError(f"random_network: join={join!r} left {n_comp} connected components; "
                         f"expected a connected network ({hint[join]})")
    nn = tree.query(x, k=2)[0][:, 1]
    return _graph(x, edges, _hull_bulk(x, min_distance), network="random", dim=dim, n=n,
                  shape=_check_shape(dim, shape), spacing=min_distance, join=join, **record,
                  min_distance=min_distance, mean_nn_distance=float(nn.mean()),
                  dropped=dropped, attempts=attempts)


# ---------------------------------------------------------------------------------------
# rewiring
# ---------------------------------------------------------------------------------------

def _is_bridge(adj, u: int, v: int) -> bool:
    """True if the link ``u - v`` is a bridge: no other path joins ``u`` and ``v``.

    A search from both ends at once, expanding the smaller frontier a level at a time:
    it stops when the two searches meet (not a bridge) or one side runs out (a bridge),
    so its cost is that of the smaller side or of the shortest other path, not of the
    whole network.
    """
    seen = ({u}, {v})
    front = ([u], [v])
    while front[0] and front[1]:
        s = 0 if len(front[0]) <= len(front[1]) else 1
        mine, other = seen[s], seen[1 - s]
        nxt = []
        for a in front[s]:
            for b in adj[a]:
                if (a == u and b == v) or (a == v and b == u):
                    continue  # the link itself
                if b in other:
                    return False
                if b not in mine:
                    mine.add(b)
                    nxt.append(b)
        front = (nxt, front[1]) if s == 0 else (front[0], nxt)
    return True


def rewire(graph, p, *, rng=None) -> nx.Graph:
    """Watts-Strogatz rewiring of a spatial network that keeps it connected.

    Parameters
    ----------
    graph : networkx.Graph
        A connected spatial graph.
    p : float
        Probability, in [0, 1], that a link is chosen for rewiring.
    rng : None, int, SeedSequence or Generator
        Seed (SPEC 7).

    Returns
    -------
    networkx.Graph
        Same nodes and positions, same number of links, connected.
        ``graph.graph["rewiring"]`` records ``p``, ``chosen`` (links drawn),
        ``rewired`` (links moved), ``bridges_kept`` (chosen links left in place because
        removing them would split the network) and ``full`` (chosen links whose kept
        end was already linked to every node).

    Raises
    ------
    ValueError
        If ``p`` is outside [0, 1], or the graph is not a connected spatial graph.

    Notes
    -----
    The rule of the 1D Watts-Strogatz networks, made to keep the network connected
    without redrawing it: each link is chosen with probability ``p``; the chosen links
    are visited in random order, and each has one end kept (a fair coin: node labels run
    from the centre out, so keeping the lower label would bias the kept ends towards the
    centre) and the other moved to a node drawn uniformly among those not yet linked to
    the kept end. A chosen link that is a bridge of the network at that moment is left
    in place (counted in ``bridges_kept``): removing a non-bridge and adding a link never
    disconnects, so the result is connected by construction. At a diluted lattice's
    ``z = 3`` most dangling links are bridges, so fewer than ``p m`` links move there. A
    new link may join nodes anywhere in the patch; its unstrained length is their
    distance, as for every link. Cost: each bridge test searches the smaller side or the
    shortest other path, a few seconds for ``p = 0.1`` on 1e5 nodes; near ``p = 1`` the
    network becomes random, other paths grow long, and 1e5 nodes take minutes.

    Examples
    --------
    >>> g = rewire(triangular_lattice(100), 0.1, rng=2)
    >>> g.number_of_edges() == triangular_lattice(100).number_of_edges()
    True
    """
    edges, _ = _check_spatial(graph)
    p = check_float("p", p, low=0.0, high=1.0)
    n = graph.number_of_nodes()
    gen = np.random.default_rng(rng)
    chosen = np.flatnonzero(gen.random(len(edges)) < p)
    gen.shuffle(chosen)
    flip = (gen.random(chosen.size) < 0.5).tolist()
    adj = [set() for _ in range(n)]
    for a, b in edges.tolist():
        adj[a].add(b)
        adj[b].add(a)
    out = edges.copy()
    rewired = bridges = full = 0
    for row, f in zip(chosen.tolist(), flip):
        u, v = (int(out[row, 1]), int(out[row, 0])) if f else (int(out[row, 0]),
                                                               int(out[row, 1]))
        if len(adj[u]) >= n - 1:
            full += 1
            continue
        if _is_bridge(adj, u, v):
            bridges += 1
            continue
        while True:  # uniform among the nodes not linked to u (rejection: u has few links)
            w = int(gen.integers(n))
            if w != u and w not in adj[u]:
                break
        adj[u].remove(v)
        adj[v].remove(u)
        adj[u].add(w)
        adj[w].add(u)
        out[row] = (u, w)
        rewired += 1
    return _copy_with_edges(graph, _sorted_edges(out),
                            rewiring={"p": p, "chosen": int(chosen.size), "rewired": rewired,
                                      "bridges_kept": bridges, "full": full})


# ---------------------------------------------------------------------------------------
# elastic network models
# ---------------------------------------------------------------------------------------

def elastic_network(structure, *, cutoff=1.5, selection="name CA", frame=0,
                    spacing=DEFAULT_SPACING) -> nx.Graph:
    """An anisotropic-network-model graph of a structure: one node per selected atom
    (the C-alpha atoms), a link between every pair closer than ``cutoff``.

    Parameters
    ----------
    structure : path-like or mdtraj.Trajectory
        Any file mdtraj reads (PDB, mmCIF, ...), or a loaded trajectory.
    cutoff : float, nm
        Link range in the structure's own length unit (mdtraj's: nm). The default 1.5 nm
        is ProDy's ANM default of 15 Angstrom.
    selection : str
        mdtraj atom selection of the nodes.
    frame : int
        Frame of the trajectory to use.
    spacing : float, nm
        The positions are rescaled so that the mean nearest-neighbour distance of the
        nodes is this (the package's a); ``None`` keeps mdtraj's nm.

    Returns
    -------
    networkx.Graph
        Node ``i`` is the ``i``-th selected atom, with ``"pos"`` in the package's units
        (``structure nm * scale``) and ``"residue"`` (e.g. ``"LEU1"``). ``graph.graph``
        records ``source``, ``selection``, ``frame``, ``cutoff_nm``, ``scale`` (package nm
        per structure nm) and ``mean_nn_distance_nm``.

    Raises
    ------
    ValueError
        If the file is missing, the selection has fewer than 2 atoms, ``cutoff`` is not
        > 0, ``frame`` is out of range, or the network is not connected at that cutoff.

    Notes
    -----
    C-alpha atoms of neighbouring residues are 0.38 nm apart, and that is nearly always a
    node's nearest neighbour; so ``scale`` is close to ``10 / 0.38 = 26`` and the 1.5 nm
    cutoff becomes about 39 package nm, four spacings. The links are those of ProDy's ANM
    (all pairs within the cutoff, no sequence rule); their stiffness here is the
    package's ``gamma / l0hat``, not ANM's uniform one.

    Examples
    --------
    >>> import os, openmm.app
    >>> pdb = os.path.join(os.path.dirname(openmm.app.__file__), "data", "test.pdb")
    >>> g = elastic_network(pdb)  # villin headpiece, 35 residues
    >>> g.number_of_nodes(), round(g.graph["scale"], 1)
    (35, 26.0)
    """
    import mdtraj as md

    cutoff = check_float("cutoff", cutoff, low=0.0, low_open=True)
    if spacing is not None:
        spacing = _check_spacing(spacing)
    if isinstance(structure, md.Trajectory):
        traj, source = structure, "mdtraj.Trajectory"
    else:
        path = Path(os.fspath(structure))
        if not path.is_file():
            raise ValueError(f"structure: expected an existing structure file, found "
                             f"{str(path)!r}")
        traj, source = md.load(str(path)), path.name
    frame = check_int("frame", frame, minimum=0, maximum=traj.n_frames - 1)
    atoms = traj.topology.select(selection)
    if atoms.size < 2:
        raise ValueError(f"selection: expected at least 2 atoms, found {atoms.size} for "
                         f"{selection!r}")
    x_nm = np.asarray(traj.xyz[frame, atoms], dtype=float)
    tree = spatial.cKDTree(x_nm)
    nn = float(tree.query(x_nm, k=2)[0][:, 1].mean())
    scale = 1.0 if spacing is None else spacing / nn
    edges = _sorted_edges(tree.query_pairs(cutoff, output_type="ndarray"))
    n = atoms.size
    n_comp = _n_components(n, edges) if len(edges) else n
    if n_comp != 1:
        raise ValueError(f"elastic_network: cutoff={cutoff:g} nm leaves {n_comp} connected "
                         "components; expected a connected network (raise cutoff)")
    x = x_nm * scale
    graph = _graph(x, edges, _hull_bulk(x, nn * scale), network="enm", dim=3, n=int(n),
                   spacing=nn * scale, source=source, selection=selection, frame=frame,
                   cutoff_nm=cutoff, scale=scale, mean_nn_distance_nm=nn)
    for i, a in enumerate(atoms.tolist()):
        graph.nodes[i]["residue"] = str(traj.topology.atom(a).residue)
    return graph


# ---------------------------------------------------------------------------------------
# by name
# ---------------------------------------------------------------------------------------

#: Dimensions each kind of :data:`SPATIAL_NETWORKS` can have.
DIMENSIONS = {"triangular": (2,), "fcc": (3,), "delaunay": (2, 3)}


def _diluted_rewired(graph, z, p, gen):
    if z is not None:
        z = check_float("z", z, low=2.0)  # by name: a spanning tree plus loops (z >= 2)
        graph = dilute(graph, z, rng=gen)
    p = check_float("p", p, low=0.0, high=1.0)
    return rewire(graph, p, rng=gen) if p > 0.0 else graph


def triangular(n, *, shape="disc", spacing=DEFAULT_SPACING, z=None, p=0.0,
               rng=None) -> nx.Graph:
    """A triangular patch (:func:`triangular_lattice`), diluted to ``z``
    (:func:`dilute`, ``z >= 2``; None: every link) and rewired with ``p`` (:func:`rewire`),
    in that order, all drawn from one Generator made from ``rng``."""
    gen = np.random.default_rng(rng)
    return _diluted_rewired(triangular_lattice(n, shape=shape, spacing=spacing), z, p, gen)


def fcc(n, *, shape="ball", spacing=DEFAULT_SPACING, z=None, p=0.0, rng=None) -> nx.Graph:
    """An fcc patch (:func:`fcc_lattice`), diluted to ``z`` and rewired with ``p`` as in
    :func:`triangular`."""
    gen = np.random.default_rng(rng)
    return _diluted_rewired(fcc_lattice(n, shape=shape, spacing=spacing), z, p, gen)


def delaunay(n, *, dim=2, shape="disc", min_distance=DEFAULT_SPACING, z=None, p=0.0,
             rng=None) -> nx.Graph:
    """Poisson-disk points joined by their Delaunay triangulation
    (:func:`random_network`), diluted to ``z`` and rewired with ``p`` as in
    :func:`triangular`."""
    gen = np.random.default_rng(rng)
    graph = random_network(n, dim, join="delaunay", min_distance=min_distance, shape=shape,
                           rng=gen)
    return _diluted_rewired(graph, z, p, gen)


#: Spatial network kinds by name: ``name -> generator``; each is also a kind of
#: :data:`openmm_chain.networks.NETWORKS` (with its parameters' intervals and help), so
#: sweeps, the command line and :func:`openmm_chain.networks.make_network` know them.
SPATIAL_NETWORKS = {"triangular": triangular, "fcc": fcc, "delaunay": delaunay}


def make_spatial_network(name, n, *, rng=None, **params) -> nx.Graph:
    """A spatial network by name: ``SPATIAL_NETWORKS[name](n, rng=rng, **params)``.

    Parameters
    ----------
    name : {"triangular", "fcc", "delaunay"}
    n : int
        Number of nodes.
    rng : None, int, SeedSequence or Generator
        One Generator is made from it and used, in turn, by the generator, the dilution
        and the rewiring.
    **params
        ``z`` (target mean coordination, >= 2; None: every link), ``p`` (rewiring
        probability) and the kind's own (``shape``, ``spacing``; ``dim``,
        ``min_distance`` for ``"delaunay"``).

    Raises
    ------
    ValueError
        Unknown name (the message lists them) or a bad parameter.
    TypeError
        A parameter the kind does not have.

    Examples
    --------
    >>> g = make_spatial_network("triangular", 500, z=4.5, rng=0)
    >>> g.graph["dilution"]["z"]
    4.5
    """
    check_choice("name", name, tuple(SPATIAL_NETWORKS))
    return SPATIAL_NETWORKS[name](n, rng=rng, **params)
