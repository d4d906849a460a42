"""Graph generators for the 1D spring networks, and the check for user graphs.

Contract
--------
* Every generator returns a :class:`networkx.Graph` with nodes exactly ``0 .. n-1``,
  added in that order; node ``i`` is the ``i``-th mass from the left on the line, so label
  order is the order on the line. Each edge is one spring. There are no self loops and no
  multiple links, and every graph is connected (a disconnected spring network has a free
  translation mode per component and no unique equilibrium).
* ``graph.graph`` records the generator (``"network"``), its parameters and, for the
  random ones, how many samples were drawn (``"attempts"``).
* Every random generator takes a keyword-only ``rng=None`` (an int seed, a
  :class:`numpy.random.SeedSequence` or a :class:`numpy.random.Generator`) and calls
  :func:`numpy.random.default_rng` on it exactly once (SPEC 7). All randomness comes from
  that Generator; networkx's legacy random generators are never used, so the same seed
  gives the same edges bit for bit.
* Bad input raises ``TypeError`` (wrong type) or ``ValueError`` (bad value) with a
  message naming the argument, what was found and what was expected.
* :func:`validate_graph` is the one entry point for graphs made elsewhere: it turns any
  acceptable graph into the ``(m, 2)`` int64 edge array that the rest of the package uses.

The networks are those of the paper's "Numerical Tests": Watts-Strogatz small worlds
(ring lattice, rewired), scale-free networks from the configuration model with hidden
parameters (Caldarelli et al. 2002), and End-Hub networks (hubs at both ends linked to
the far half of the line, rewired like Watts-Strogatz). The open nearest-neighbour chain
(springs in series, a tree) is the case where the paper's theory does not apply.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from types import MappingProxyType
from typing import Callable

import networkx as nx
import numpy as np
from scipy import optimize, sparse
from scipy.sparse import csgraph

from . import spatial
from ._validate import check_choice, check_float, check_int
from .errors import SamplingError

__all__ = [
    "NETWORK_NAMES",
    "watts_strogatz",
    "scale_free",
    "end_hub",
    "nearest_neighbour",
    "validate_graph",
    "make_network",
    "network_kind",
    "NETWORKS",
    "NetworkKind",
    "Parameter",
]

#: Canonical names accepted by :func:`make_network` (each also has a short alias).
NETWORK_NAMES = ("watts_strogatz", "scale_free", "end_hub", "nearest_neighbour")

_ALIASES = {"ws": "watts_strogatz", "sf": "scale_free", "eh": "end_hub",
            "nn": "nearest_neighbour"}

# After this many rejected candidates for a new endpoint, list the non-neighbours
# explicitly instead of drawing again (only reached when u is linked to almost everyone).
_MAX_REJECTIONS = 64


# ---------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------

def _n_components(n: int, edges: np.ndarray) -> tuple[int, np.ndarray]:
    """Number of connected components and the component label of every node."""
    adj = sparse.coo_matrix((np.ones(len(edges), dtype=np.int32), (edges[:, 0], edges[:, 1])),
                            shape=(n, n))
    return csgraph.connected_components(adj, directed=False)


def _to_graph(n: int, edges: np.ndarray, /, **attrs) -> nx.Graph:
    graph = nx.Graph(**attrs)
    graph.add_nodes_from(range(n))
    graph.add_edges_from(zip(edges[:, 0].tolist(), edges[:, 1].tolist()))
    return graph


def _sorted_edges(edges: np.ndarray) -> np.ndarray:
    """Rows (i, j) with i < j, sorted lexicographically, as int64."""
    edges = np.sort(np.asarray(edges, dtype=np.int64).reshape(-1, 2), axis=1)
    return edges[np.lexsort((edges[:, 1], edges[:, 0]))]


def _rewire(edges: np.ndarray, n: int, p: float, rng: np.random.Generator, *,
            protect: bool = False, counts: dict | None = None) -> np.ndarray:
    """Rewire links one after another in row order, as networkx.watts_strogatz_graph does.

    Link ``(u, v)`` is rewired with probability ``p``: ``u`` is kept and ``v`` is replaced
    by a node ``w`` drawn uniformly among the nodes that are neither ``u`` nor already
    linked to ``u`` (at the moment of the draw); if ``u`` is linked to every other node
    the link is left alone. Each row is visited once and is still present when visited
    (only its own rewiring removes it), so the edge count is preserved and no self loop
    or duplicate is created.

    ``protect=True``: a rewiring that would leave ``v`` with no link (``v`` has degree 1
    when its row is visited) is skipped, and counted in ``counts["skipped"]``. The
    random draws are the same either way (one uniform per row, one candidate per chosen
    row, drawn up front), so a skip changes no other row's outcome.
    """
    out = edges.copy()
    m = len(edges)
    if m == 0 or p == 0.0:
        return out
    chosen = np.flatnonzero(rng.random(m) < p)
    if chosen.size == 0:
        return out
    # One candidate per chosen link, uniform over the n - 1 nodes other than u;
    # rejected candidates are redrawn one at a time below (rare unless u has high degree).
    first = rng.integers(0, n - 1, size=chosen.size)

    lo = np.minimum(edges[:, 0], edges[:, 1])
    hi = np.maximum(edges[:, 0], edges[:, 1])
    present = set((lo * n + hi).tolist())  # an undirected link {a, b}, a < b, as a*n + b
    degree = np.bincount(edges.ravel(), minlength=n).tolist()

    # Keys are inlined below (no helper call): this loop is the cost of large networks.
    rows, news = [], []
    skipped = 0
    for row, u, v, c in zip(chosen.tolist(), edges[chosen, 0].tolist(),
                            edges[chosen, 1].tolist(), first.tolist()):
        if protect and degree[v] <= 1:
            skipped += 1  # v's last link: moving it would isolate v
            continue
        w = c + 1 if c >= u else c
        kw = u * n + w if u < w else w * n + u
        if kw in present:
            if degree[u] >= n - 1:
                continue  # u is linked to everyone: nothing to rewire to
            for _ in range(_MAX_REJECTIONS):
                c = int(rng.integers(0, n - 1))
                w = c + 1 if c >= u else c
                kw = u * n + w if u < w else w * n + u
                if kw not in present:
                    break
            else:
                free = [x for x in range(n)
                        if x != u and (u * n + x if u < x else x * n + u) not in present]
                w = free[int(rng.integers(0, len(free)))]
                kw = u * n + w if u < w else w * n + u
        present.remove(u * n + v if u < v else v * n + u)
        present.add(kw)
        degree[v] -= 1
        degree[w] += 1
        rows.append(row)
        news.append(w)
    out[rows, 1] = news
    if counts is not None:
        counts["skipped"] = counts.get("skipped", 0) + skipped
    return out


def _connected_rewiring(name, n, base, p, rng, tries, /, protect=False, **attrs):
    """Rewire ``base`` until connected, at most ``tries`` times; return the graph.

    With ``protect`` (see :func:`_rewire`) the graph also records
    ``rewirings_skipped`` (in the sample returned) and ``resampled`` (disconnected
    samples thrown away before it, ``attempts - 1``).
    """
    for attempt in range(1, tries + 1):
        counts = {}
        edges = _rewire(base, n, p, rng, protect=protect, counts=counts)
        if _n_components(n, edges)[0] == 1:
            extra = ({"rewirings_skipped": counts.get("skipped", 0), "resampled": attempt - 1}
                     if protect else {})
            return _to_graph(n, edges, network=name, attempts=attempt, **attrs, **extra)
    raise SamplingError(
        f"{name}: no connected network in tries={tries} attempts "
        f"({', '.join(f'{k}={v}' for k, v in attrs.items())}); "
        "expected a connected graph: raise tries, lower p or add links")


# ---------------------------------------------------------------------------------------
# generators
# ---------------------------------------------------------------------------------------

def watts_strogatz(n, k, p, *, rng=None, tries=100) -> nx.Graph:
    """Connected Watts-Strogatz small-world network on the line.

    Parameters
    ----------
    n : int
        Number of nodes (masses), ``n >= 3``.
    k : int
        Degree of the ring lattice: each node is linked to ``k/2`` neighbours on each
        side. Even, ``2 <= k < n``. The mean degree is ``k`` (``rho_av = k/2`` in the
        paper's notation).
    p : float
        Rewiring probability of each link, in ``[0, 1]``.
    rng : None, int, numpy.random.SeedSequence or numpy.random.Generator, optional
        Seed or generator, passed once to :func:`numpy.random.default_rng`.
    tries : int, optional
        Number of independent samples to draw until one is connected (``>= 1``).

    Returns
    -------
    networkx.Graph
        ``n`` nodes, exactly ``n*k/2`` links, connected.

    Raises
    ------
    TypeError
        If an argument has the wrong type.
    ValueError
        If ``n < 3``, ``k`` is odd, ``k < 2`` or ``k >= n``, ``p`` is outside ``[0, 1]``,
        or no connected sample was found in ``tries`` attempts.

    Notes
    -----
    The ring lattice links ``u`` to ``(u + j) mod n`` for ``j = 1 .. k/2``. Its
    wrap-around links (``u + j >= n``) are kept: they are part of the model, and on the
    line they are springs of length about ``n`` spacings. The links are then visited in
    the order of :func:`networkx.watts_strogatz_graph` (for each ``j``, for each ``u``)
    and each is rewired with probability ``p``: ``u`` is kept and ``(u + j) mod n`` is
    replaced by a node drawn uniformly among those that are not ``u`` and not already
    linked to ``u`` (the link is left alone if ``u`` is linked to everyone). Rewiring
    keeps the number of links. Samples that are not connected are thrown away and drawn
    again, as in :func:`networkx.connected_watts_strogatz_graph`, but with the numpy
    Generator, so a seed reproduces the graph exactly.

    Examples
    --------
    >>> g = watts_strogatz(10, 4, 0.0)
    >>> sorted(g.neighbors(0))
    [1, 2, 8, 9]
    >>> g = watts_strogatz(1000, 6, 0.7, rng=1)
    >>> g.number_of_edges()
    3000
    """
    n = check_int("n", n, minimum=3)
    k = check_int("k", k, minimum=2, maximum=n - 1)
    if k % 2:
        raise ValueError(f"k: expected an even integer, found {k}")
    p = check_float("p", p, low=0.0, high=1.0)
    tries = check_int("tries", tries, minimum=1)
    gen = np.random.default_rng(rng)

    half = k // 2
    u = np.tile(np.arange(n, dtype=np.int64), half)
    v = (u + np.repeat(np.arange(1, half + 1, dtype=np.int64), n)) % n
    base = np.column_stack([u, v])
    return _connected_rewiring("watts_strogatz", n, base, p, gen, tries, n=n, k=k, p=p)


def end_hub(n, hubs, p, *, rng=None, tries=100, keep="node") -> nx.Graph:
    """Connected End-Hub network: hubs at both ends linked to the far half of the line.

    Parameters
    ----------
    n : int
        Number of nodes, ``n >= 4``.
    hubs : int
        Number ``H`` of hubs at each end, ``1 <= H <= n // 4`` (i.e. ``2*H <= n//2``:
        at most half of each half of the line are hubs, so most of the nodes a hub reaches
        are ordinary nodes and the hubs of one end are not the whole of that end).
    p : float
        Rewiring probability of each link, in ``[0, 1]``.
    rng : None, int, numpy.random.SeedSequence or numpy.random.Generator, optional
        Seed or generator, passed once to :func:`numpy.random.default_rng`.
    tries : int, optional
        Number of independent samples to draw until one is connected (``>= 1``).
    keep : {"node", "hub"}, optional
        Which end of a link stays when it is rewired: ``"node"`` (default) keeps the
        ordinary node and moves the hub end, ``"hub"`` keeps the hub and moves the
        ordinary end, skipping a rewiring that would take an ordinary node's last link.
        See Notes for the two readings.

    Returns
    -------
    networkx.Graph
        ``n`` nodes, exactly ``H*n - H**2`` links, connected. With ``keep="hub"``,
        ``graph.graph["rewirings_skipped"]`` counts the rewirings skipped to keep a node
        linked and ``graph.graph["resampled"]`` the disconnected samples drawn again.

    Raises
    ------
    TypeError
        If an argument has the wrong type.
    ValueError
        If an argument is out of range, or no connected sample was found in ``tries``
        attempts.

    Notes
    -----
    The left hubs are nodes ``0 .. H-1`` and the right hubs ``n-H .. n-1``; the left half
    is ``0 .. n//2 - 1`` and the right half ``n//2 .. n-1``. Each left hub is linked to
    every node of the right half and each right hub to every node of the left half; a
    left-right hub pair is linked once. So there are ``H*(n - n//2) + H*(n//2) - H**2``
    links, and at ``p = 0`` the springs are the longest possible. For ``n = 8, H = 1``
    node 0 is linked to 4, 5, 6, 7 and node 7 to 0, 1, 2, 3 (the paper's Fig. 5a).

    The links are then rewired as in :func:`watts_strogatz`, one after another in the
    order: left hubs (ascending), then right hubs (ascending), each hub's links in
    ascending order of the other end (a hub-hub link belongs to the left hub). With
    probability ``p`` a link keeps one end (``keep``) and gets a new other end drawn
    uniformly among the nodes that are not the kept end and not already linked to it.
    With ``keep="node"`` the kept end is the end that is not the link's own hub (for a
    hub-hub link, the right hub).

    The paper does not say which end stays, so both readings are offered.
    ``keep="node"`` (default): keeping the ordinary node, as Watts-Strogatz keeps the
    node that owns the link, leaves every node its links; the samples are connected (all
    100 for ``p <= 0.5``, about half at ``p = 1``, so ``tries`` suffices) and at ``p = 1``
    the network is a random graph of mean degree about ``2H``, like Watts-Strogatz at
    ``p = 1`` with ``k = 2H``, which is what the paper reports the two families converge
    to. ``keep="hub"``: the literal reading, the hub keeps its link and the ordinary end
    moves. An ordinary node has only ``H`` links, all to hubs, so without a rule it would
    be isolated with probability about ``p**H`` (at ``H = 3, p = 0.2`` no sample out of
    100 was connected at ``n = 2000``). The rule: a rewiring that would take an ordinary
    node's last link is skipped (counted in ``rewirings_skipped``); every link then
    still touches a hub and every node keeps one, and a sample that is still
    disconnected is drawn again (counted in ``resampled``). At ``p = 1`` each hub is
    linked to about ``n/2`` random nodes: the hubs stay, unlike ``keep="node"``.

    Examples
    --------
    >>> sorted(end_hub(8, 1, 0.0).edges())
    [(0, 4), (0, 5), (0, 6), (0, 7), (1, 7), (2, 7), (3, 7)]
    """
    n = check_int("n", n, minimum=4)
    hubs = check_int("hubs", hubs, minimum=1, maximum=n // 4)
    p = check_float("p", p, low=0.0, high=1.0)
    tries = check_int("tries", tries, minimum=1)
    keep = check_choice("keep", keep, ("node", "hub"))
    gen = np.random.default_rng(rng)

    half = n // 2
    left_hubs = np.arange(hubs, dtype=np.int64)
    right_hubs = np.arange(n - hubs, n, dtype=np.int64)
    right_half = np.arange(half, n, dtype=np.int64)
    left_others = np.arange(hubs, half, dtype=np.int64)  # left hubs already linked above
    base = np.concatenate([
        np.column_stack([np.repeat(left_hubs, right_half.size),
                         np.tile(right_half, hubs)]),
        np.column_stack([np.repeat(right_hubs, left_others.size),
                         np.tile(left_others, hubs)]),
    ])  # column 0: the link's hub
    if keep == "node":
        base = np.ascontiguousarray(base[:, ::-1])  # _rewire keeps column 0
    # keep="hub": the moved end is an ordinary node with few links; never take its last.
    return _connected_rewiring("end_hub", n, base, p, gen, tries, protect=keep == "hub",
                               n=n, hubs=hubs, p=p, keep=keep)


def nearest_neighbour(n) -> nx.Graph:
    """Open nearest-neighbour chain ``0 - 1 - ... - (n-1)``: springs in series.

    Parameters
    ----------
    n : int
        Number of nodes, ``n >= 2``.

    Returns
    -------
    networkx.Graph
        The path graph, ``n - 1`` links (a tree).

    Notes
    -----
    A tree has as many springs as free coordinates (less translation), so every spring
    relaxes to its own rest length: there is no mean shrinkage, and the paper's theory
    (exact for springs in parallel) does not apply. It is the control case.

    Examples
    --------
    >>> list(nearest_neighbour(4).edges())
    [(0, 1), (1, 2), (2, 3)]
    """
    n = check_int("n", n, minimum=2)
    i = np.arange(n - 1, dtype=np.int64)
    return _to_graph(n, np.column_stack([i, i + 1]), network="nearest_neighbour", n=n)


def _expected_mean_degree(w_sorted: np.ndarray, cumsum: np.ndarray, a: float) -> float:
    """Mean over i of sum_{j != i} min(1, a w_i w_j), in O(n log n) (w sorted ascending)."""
    n = w_sorted.size
    # j with a w_i w_j >= 1 contribute 1, the others a w_i w_j.
    idx = np.searchsorted(w_sorted, 1.0 / (a * w_sorted), side="left")
    total = (n - idx) + a * w_sorted * cumsum[idx]
    total -= np.minimum(1.0, a * w_sorted * w_sorted)  # no self loops
    return float(total.mean())


def _sample_hidden_variable_edges(w: np.ndarray, a: float, gen) -> np.ndarray:
    """Each pair i < j independently with probability min(1, a w_i w_j); w >= 1.

    Nodes are grouped into buckets of weights within a factor 2 ([1, 2), [2, 4), ...).
    For a pair of buckets the probability of every pair is at most q = min(1, a wmax wmax'),
    so candidate pairs are drawn as a Bernoulli(q) process over the block (geometric gaps,
    vectorised) and each kept with probability p_ij / q >= 1/4. The result is exactly the
    independent-Bernoulli graph, at a cost proportional to the number of links.
    """
    bucket = np.floor(np.log2(w)).astype(np.int64)
    members = [np.flatnonzero(bucket == b) for b in range(int(bucket.max()) + 1)]
    members = [m for m in members if m.size]
    found = []
    for ia, A in enumerate(members):
        for B in members[ia:]:
            diagonal = A is B
            size = A.size * B.size
            q = min(1.0, a * w[A].max() * w[B].max())
            if q >= 1.0:
                pos = np.arange(size, dtype=np.int64)
            else:
                chunks, last = [], -1
                while last < size - 1:
                    mean = (size - 1 - last) * q
                    draw = int(mean + 6.0 * np.sqrt(mean) + 16)
                    step = last + np.cumsum(gen.geometric(q, size=draw))
                    chunks.append(step)
                    last = int(step[-1])
                pos = np.concatenate(chunks)
                pos = pos[pos < size]
            i, j = A[pos // B.size], B[pos % B.size]
            if diagonal:  # the square block counts each pair twice: keep i < j
                keep = i < j
                i, j = i[keep], j[keep]
            prob = np.minimum(1.0, a * w[i] * w[j])
            keep = gen.random(i.size) * q < prob
            found.append(np.column_stack([i[keep], j[keep]]))
    return np.concatenate(found) if found else np.empty((0, 2), dtype=np.int64)


#: Mean degree of :func:`scale_free` when neither ``mean_degree`` nor ``min_degree`` is
#: given (the paper's rho_av = 3).
SF_DEFAULT_MEAN_DEGREE = 6.0


def scale_free(n, exponent, *, mean_degree=None, min_degree=None, rng=None,
               tries=100) -> nx.Graph:
    """Connected scale-free network from the configuration model with hidden parameters.

    Parameters
    ----------
    n : int
        Number of nodes, ``n >= 2``.
    exponent : float
        Degree exponent ``gamma`` of ``P(k) ~ k**-gamma``, ``> 2`` (finite mean).
    mean_degree : float, optional
        Expected mean degree ``<k>`` of the sampled graph before the connecting links are
        added, in ``(0, n - 1)``: the weights are scaled to it. Default 6 (the paper's
        ``rho_av = 3``) when ``min_degree`` is not given either.
    min_degree : float, optional
        Instead of ``mean_degree``: the lower bound ``w_min`` of the weights, i.e. the
        minimum expected degree (before the cap at one link per pair), in
        ``(0, n - 1)``, as the hidden-variable model of Caldarelli et al. is usually
        written. The mean degree then follows from the exponent: with ``w_min = 3`` it
        falls from about 11 at exponent 2.25 to about 5 at 3.5 (``n = 1000``).
    rng : None, int, numpy.random.SeedSequence or numpy.random.Generator, optional
        Seed or generator, passed once to :func:`numpy.random.default_rng`.
    tries : int, optional
        Accepted and checked (``>= 1``) for the same signature as the other generators;
        unused, because the connecting step below always succeeds with one sample.

    Returns
    -------
    networkx.Graph
        Exactly ``n`` nodes, connected. ``graph.graph["weights"]`` holds the hidden
        weights (float array, index = node label) and
        ``graph.graph["links_added_for_connectivity"]`` the number of links added to
        connect it; ``"min_weight"`` the weight scale ``w_min`` (given or solved for) and
        ``"expected_mean_degree"`` the expected mean degree before the connecting links.

    Raises
    ------
    TypeError
        If an argument has the wrong type.
    ValueError
        If ``n < 2``, ``exponent <= 2``, ``mean_degree`` or ``min_degree`` is outside
        ``(0, n - 1)``, or both are given.

    Notes
    -----
    Hidden-variable model (Caldarelli et al., PRL 89, 258702 (2002); Chung and Lu 2002):

    1. Draw ``w_i`` i.i.d. from the continuous power law ``P(w) ~ w**-exponent`` on
       ``[w_min, w_max)`` with the natural cutoff ``w_max = w_min * n**(1/(exponent-1))``
       (where the untruncated law would leave one node above, on average), by inverting
       its distribution function. The draws are i.i.d., so the weights sit on node labels
       in random order and the hubs are spread along the line.
    2. Link each pair ``i < j`` independently with probability
       ``p_ij = min(1, w_i w_j / sum(w))``. With ``min_degree``, ``w_min`` is that value;
       with ``mean_degree``, ``w_min`` is solved for (Brent's method) so that the
       expected mean degree ``(2/n) sum_{i<j} p_ij`` equals ``mean_degree`` exactly, the
       cap at 1 included. Without the cap the expected degree of ``i`` would
       be ``w_i``, so the degrees follow the weights' power law in the tail. Pairs are
       drawn in time proportional to the number of links (see
       ``_sample_hidden_variable_edges``), never by a loop over the ``n**2`` pairs.
    3. Connectivity: every component other than the largest (ties: the one holding the
       smallest node label) gets one link, from a node drawn uniformly in that component to a
       node of the largest component drawn with probability proportional to its weight.
       These links are recorded in ``graph.graph["links_added_for_connectivity"]``.
       Mostly they attach isolated nodes (``P(k = 0) ~ exp(-w)``), so they add a few per
       cent to the mean degree and give low-degree nodes degree 1, while the power-law
       tail is unchanged. No self loop or multiple link arises.

    Examples
    --------
    >>> g = scale_free(2000, 2.5, rng=7)
    >>> g.number_of_nodes(), nx.is_connected(g)
    (2000, True)
    >>> [round(2 * scale_free(2000, e, min_degree=3.0, rng=7).number_of_edges() / 2000, 1)
    ...  for e in (2.25, 3.5)]
    [10.6, 4.9]
    """
    n = check_int("n", n, minimum=2)
    exponent = check_float("exponent", exponent, low=2.0, low_open=True)
    if mean_degree is not None and min_degree is not None:
        raise ValueError(f"scale_free: expected mean_degree or min_degree, found both "
                         f"(mean_degree={mean_degree!r}, min_degree={min_degree!r}); the "
                         "minimum weight and the exponent fix the mean degree")
    if min_degree is None:
        mean_degree = check_float(
            "mean_degree", SF_DEFAULT_MEAN_DEGREE if mean_degree is None else mean_degree,
            low=0.0, high=float(n - 1), low_open=True, high_open=True)
    else:
        min_degree = check_float("min_degree", min_degree, low=0.0, high=float(n - 1),
                                 low_open=True, high_open=True)
    tries = check_int("tries", tries, minimum=1)
    gen = np.random.default_rng(rng)

    # Weights with w_min = 1; the scale is set below through a = w_min / sum(w).
    u = gen.random(n)
    w = (1.0 - u * (1.0 - 1.0 / n)) ** (-1.0 / (exponent - 1.0))
    w_sorted = np.sort(w)
    cumsum = np.concatenate([[0.0], np.cumsum(w_sorted)])

    # Scaling all weights by c makes p_ij = min(1, c w_i w_j / sum(w)): c is w_min, given
    # or solved for.
    s = float(w.sum())
    if min_degree is not None:
        c = min_degree
    else:
        def excess(log_c):
            return _expected_mean_degree(w_sorted, cumsum, np.exp(log_c) / s) - mean_degree

        hi = np.log(mean_degree / (s / n))  # uncapped guess; the cap only lowers the degree
        while excess(hi) < 0.0:
            hi += 1.0
        lo = hi - 1.0
        while excess(lo) > 0.0:
            lo -= 1.0
        c = float(np.exp(optimize.brentq(excess, lo, hi, xtol=1e-12, rtol=1e-12)))
    a = c / s
    expected = _expected_mean_degree(w_sorted, cumsum, a)

    edges = _sample_hidden_variable_edges(w, a, gen)

    n_comp, label = _n_components(n, edges)
    added = 0
    if n_comp > 1:
        sizes = np.bincount(label, minlength=n_comp)
        giant = int(np.argmax(sizes))
        others = np.delete(np.arange(n_comp), giant)
        by_comp = np.argsort(label, kind="stable")
        starts = np.concatenate([[0], np.cumsum(sizes)])
        sources = by_comp[starts[others] + gen.integers(0, sizes[others])]
        giant_nodes = np.flatnonzero(label == giant)
        prob = w[giant_nodes] / w[giant_nodes].sum()
        targets = giant_nodes[gen.choice(giant_nodes.size, size=others.size, p=prob)]
        edges = np.concatenate([edges, np.column_stack([sources, targets])])
        added = int(others.size)
    return _to_graph(n, _sorted_edges(edges), network="scale_free", n=n, exponent=exponent,
                     mean_degree=mean_degree, min_degree=min_degree, attempts=1,
                     weights=c * w, min_weight=c, expected_mean_degree=expected,
                     links_added_for_connectivity=added)


# ---------------------------------------------------------------------------------------
# user graphs and dispatch
# ---------------------------------------------------------------------------------------

def validate_graph(graph, name="graph") -> np.ndarray:
    """Check a user graph and return its links as an edge array.

    Parameters
    ----------
    graph : networkx.Graph
        Undirected simple graph with nodes exactly ``0 .. n-1`` (label = order on the
        line), ``n >= 2``, no self loops, connected.
    name : str, optional
        Name of the argument, used in error messages.

    Returns
    -------
    numpy.ndarray of int64, shape (m, 2)
        One row ``(i, j)`` per link with ``i < j``, rows sorted lexicographically.

    Raises
    ------
    TypeError
        If ``graph`` is not a ``networkx.Graph``, or is a ``MultiGraph`` or directed.
    ValueError
        If the nodes are not exactly ``0 .. n-1``, ``n < 2``, there is a self loop, or
        the graph is not connected.

    Examples
    --------
    >>> validate_graph(nx.cycle_graph(4))
    array([[0, 1],
           [0, 3],
           [1, 2],
           [2, 3]])
    """
    if not isinstance(graph, nx.Graph):
        raise TypeError(f"{name}: expected a networkx.Graph, found {type(graph).__name__}")
    if graph.is_multigraph():
        raise TypeError(f"{name}: expected a simple networkx.Graph, found "
                        f"{type(graph).__name__} (multiple links between a pair are not "
                        "supported; merge them into one spring first)")
    if graph.is_directed():
        raise TypeError(f"{name}: expected an undirected networkx.Graph, found "
                        f"{type(graph).__name__} (use graph.to_undirected())")
    nodes = list(graph.nodes)
    n = len(nodes)
    if n < 2:
        raise ValueError(f"{name}: expected at least 2 nodes, found {n}")
    bad = [x for x in nodes if isinstance(x, bool) or not isinstance(x, numbers.Integral)]
    if bad:
        raise ValueError(f"{name}: expected integer node labels 0..{n - 1}, found "
                         f"non-integer label(s) {bad[:5]!r}"
                         " (use networkx.convert_node_labels_to_integers in line order)")
    labels = np.array(sorted(int(x) for x in nodes), dtype=np.int64)
    if labels[0] != 0 or labels[-1] != n - 1:
        raise ValueError(f"{name}: expected node labels exactly 0..{n - 1}, found labels "
                         f"from {labels[0]} to {labels[-1]}")
    loops = nx.number_of_selfloops(graph)
    if loops:
        first = next(nx.selfloop_edges(graph))[0]
        raise ValueError(f"{name}: expected no self loops, found {loops} (e.g. at node "
                         f"{first!r})")
    edges = np.array([(int(a), int(b)) for a, b in graph.edges], dtype=np.int64)
    edges = _sorted_edges(edges)
    n_comp = _n_components(n, edges)[0]
    if n_comp != 1:
        raise ValueError(f"{name}: expected a connected graph, found {n_comp} connected "
                         "components")
    return edges


# ---------------------------------------------------------------------------------------
# the registry of network kinds
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Parameter:
    """One generator parameter: type, interval (or choices), default, help.

    ``high`` may be a function of ``n`` (e.g. ``k < n``). ``check`` applies the same
    rule as the generator itself, so a value can be refused before any network is made
    (a sweep checks every point this way before a worker starts).
    """

    name: str
    type: type
    default: object
    help: str
    low: float | None = None
    high: float | Callable[[int], float] | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple | None = None
    even: bool = False

    def upper(self, n: int | None):
        """The upper bound for ``n`` masses (None where it depends on an unknown n)."""
        if callable(self.high):
            return None if n is None else self.high(n)
        return self.high

    def check(self, value, n: int | None = None, *, name: str | None = ""):
        """Return ``value`` if valid (ValueError/TypeError naming ``name``, default the
        parameter's own name; None: no name, for the argument parser)."""
        label = self.name if name == "" else name
        if self.choices is not None:
            return check_choice(label, value, self.choices)
        high = self.upper(n)
        if self.type is int:
            lo = None if self.low is None else int(self.low) + bool(self.low_open)
            hi = None if high is None else int(high) - bool(self.high_open)
            value = check_int(label, value, minimum=lo, maximum=hi)
            if self.even and value % 2:
                raise ValueError(_label(label, f"expected an even integer, found {value}"))
            return value
        return check_float(label, value, low=self.low, high=high, low_open=self.low_open,
                           high_open=self.high_open)

    def describe(self) -> str:
        """The accepted values in words, e.g. ``"a number in [0, 1]"``."""
        if self.choices is not None:
            return "one of " + ", ".join(map(str, self.choices))
        if callable(self.high):
            hi = self.high.__doc__  # the bound as a formula in n, e.g. "n - 1"
        else:
            hi = "inf" if self.high is None else f"{self.high:g}"
        lo = "-inf" if self.low is None else f"{self.low:g}"
        left = "(" if (self.low_open or self.low is None) else "["
        right = ")" if (self.high_open or self.high is None) else "]"
        what = ("an even integer" if self.even else
                "an integer" if self.type is int else "a number")
        return f"{what} in {left}{lo}, {hi}{right}"


def _label(name, text):
    return text if name is None else f"{name}: {text}"


def _n_minus_1(n):
    """n - 1"""
    return n - 1


def _quarter(n):
    """n // 4"""
    return n // 4


_TRIES = Parameter("tries", int, 100, "samples drawn until one is connected", low=1)


def _shape(default):
    return Parameter("shape", str, default, "patch shape: the n nodes nearest the centre "
                     "(disc = ball: round; box: square or cube)", choices=spatial.SHAPES)


_SPACING = Parameter("spacing", float, spatial.DEFAULT_SPACING,
                     "nearest-neighbour distance a, nm", low=0.0, low_open=True)
_Z = Parameter("z", float, None, "target mean coordination 2m/n after random dilution "
               "keeping a random spanning tree (None: every link)", low=2.0)
_SPATIAL_P = Parameter("p", float, 0.0, "rewiring probability (bridges stay)", low=0.0,
                       high=1.0)


@dataclass(frozen=True)
class NetworkKind:
    """A network generator with its parameters: the one description of a kind, used by
    :func:`make_network`, the sweeps, the command line and the benchmark.

    Attributes
    ----------
    name : str
        Short name (``"ws"``).
    long_name : str
        The generator's name (``"watts_strogatz"``).
    generator : callable
        ``generator(n, **params, rng=rng)`` (no ``rng`` if not ``random``).
    parameters : tuple of Parameter
    help : str
    min_n : int
        Smallest number of masses.
    random : bool
        Whether the generator takes ``rng``.
    alternatives : tuple of tuple of str
        Groups of parameters that are alternatives (at most one of a group is given;
        giving one drops the others' defaults), e.g. ``("mean_degree", "min_degree")``.
    """

    name: str
    long_name: str
    generator: Callable
    parameters: tuple
    help: str
    min_n: int = 2
    random: bool = True
    alternatives: tuple = ()

    @property
    def defaults(self) -> dict:
        """``{parameter: default}``."""
        return {p.name: p.default for p in self.parameters}

    def parameter(self, name: str) -> Parameter:
        return next(p for p in self.parameters if p.name == name)

    def check(self, params, n: int | None = None, *, where: str = "make_network",
              names=None) -> dict:
        """Check generator parameters (not filled with defaults) and return them as a dict.

        Unknown names raise TypeError listing the accepted ones; bad values raise
        ValueError/TypeError naming the parameter (``names`` maps a parameter to the name
        the message uses, e.g. ``{"mean_degree": "--mean-degree"}``).
        """
        params = dict(params)
        unknown = sorted(set(params) - {p.name for p in self.parameters})
        if unknown:
            allowed = ", ".join(p.name for p in self.parameters) or "none"
            raise TypeError(f"{where}: unknown parameter(s) {', '.join(unknown)} for "
                            f"network {self.name!r}; expected some of: {allowed}")
        names = names or {}
        for group in self.alternatives:
            given = [names.get(k, k) for k in group if k in params]
            if len(given) > 1:
                raise ValueError(f"{' and '.join(given)}: expected one of them, found both "
                                 f"(network {self.name!r}: they are alternatives)")
        return {k: self.parameter(k).check(v, n, name=names.get(k, k))
                for k, v in params.items()}

    def resolved(self, params) -> dict:
        """``params`` over the defaults, without the defaults of a given parameter's
        alternatives."""
        defaults = self.defaults
        for group in self.alternatives:
            if any(k in params for k in group):
                for k in group:
                    defaults.pop(k, None)
        return {**defaults, **params}

    def make(self, n, *, rng=None, **params) -> nx.Graph:
        """The generator called with the defaults updated by ``params``."""
        self.check(params)
        kwargs = self.resolved(params)
        if self.random:
            kwargs["rng"] = rng
        return self.generator(n, **kwargs)


#: Every network kind by short name (see :class:`NetworkKind`); the long names are
#: accepted by :func:`network_kind` and :func:`make_network` too.
NETWORKS = MappingProxyType({kind.name: kind for kind in (
    NetworkKind("ws", "watts_strogatz", watts_strogatz, (
        Parameter("k", int, 6, "neighbours in the ring lattice (mean degree, 2 rho_av)",
                  low=2, high=_n_minus_1, even=True),
        Parameter("p", float, 0.7, "rewiring probability", low=0.0, high=1.0),
        _TRIES), "Watts-Strogatz small world", min_n=3),
    NetworkKind("sf", "scale_free", scale_free, (
        Parameter("exponent", float, 2.5, "degree exponent of P(k) ~ k^-exponent",
                  low=2.0, low_open=True),
        Parameter("mean_degree", float, 6.0, "expected mean degree (weights scaled to it)",
                  low=0.0, high=_n_minus_1, low_open=True, high_open=True),
        Parameter("min_degree", float, None, "minimum weight (minimum expected degree), "
                  "instead of mean_degree", low=0.0, high=_n_minus_1, low_open=True,
                  high_open=True),
        _TRIES), "scale-free (hidden-variable configuration model)",
        alternatives=(("mean_degree", "min_degree"),)),
    NetworkKind("eh", "end_hub", end_hub, (
        Parameter("hubs", int, 3, "hubs at each end", low=1, high=_quarter),
        Parameter("p", float, 0.2, "rewiring probability", low=0.0, high=1.0),
        Parameter("keep", str, "node", "end of a rewired link that stays",
                  choices=("node", "hub")),
        _TRIES), "End-Hub (hubs at both ends linked to the far half)", min_n=4),
    NetworkKind("nn", "nearest_neighbour", nearest_neighbour, (),
                "open nearest-neighbour chain (springs in series)", random=False),
    # networks in 2D/3D (openmm_chain.spatial): nodes carry positions ("pos")
    NetworkKind("triangular", "triangular", spatial.triangular, (
        _shape("disc"), _SPACING, _Z, _SPATIAL_P),
        "2D triangular lattice patch, diluted to z, rewired with p"),
    NetworkKind("fcc", "fcc", spatial.fcc, (_shape("ball"), _SPACING, _Z, _SPATIAL_P),
                "3D fcc lattice patch, diluted to z, rewired with p"),
    NetworkKind("delaunay", "delaunay", spatial.delaunay, (
        Parameter("dim", int, 2, "dimension of the points", choices=(2, 3)),
        _shape("disc"),
        Parameter("min_distance", float, spatial.DEFAULT_SPACING,
                  "smallest distance between two points, nm", low=0.0, low_open=True),
        _Z, _SPATIAL_P),
        "2D/3D Poisson-disk points joined by their Delaunay triangulation", min_n=5),
)})


def network_kind(name, *, label: str = "network") -> NetworkKind:
    """The :class:`NetworkKind` of a short or long name (ValueError listing the names,
    naming the argument ``label``)."""
    canonical = _ALIASES.get(name, name) if isinstance(name, str) else name
    for kind in NETWORKS.values():
        if canonical == kind.long_name:
            return kind
    check_choice(label, name, tuple(_ALIASES) + NETWORK_NAMES
                 + tuple(spatial.SPATIAL_NETWORKS))  # raises
    raise AssertionError("unreachable")


def make_network(name, n, *, rng=None, **params) -> nx.Graph:
    """Make a network by name, with the paper's defaults.

    Parameters
    ----------
    name : str
        A short or long name of :data:`NETWORKS`: ``"ws"``/``"watts_strogatz"``
        (defaults ``k=6, p=0.7``), ``"sf"``/``"scale_free"`` (``exponent=2.5,
        mean_degree=6``, or ``min_degree`` instead), ``"eh"``/``"end_hub"`` (``hubs=3,
        p=0.2, keep="node"``) or ``"nn"``/``"nearest_neighbour"`` (no parameters).
    n : int
        Number of nodes.
    rng : None, int, numpy.random.SeedSequence or numpy.random.Generator, optional
        Passed to the generator (ignored by the deterministic ``nearest_neighbour``).
    **params
        Parameters of that generator (``tries`` too, where it has one); the rest keep
        their defaults.

    Returns
    -------
    networkx.Graph

    Raises
    ------
    ValueError
        If ``name`` is unknown (the message lists the known names), or a parameter is bad.
    TypeError
        If a parameter is not one of that generator's.

    Examples
    --------
    >>> make_network("ws", 100, rng=0).number_of_edges()
    300
    >>> make_network("eh", 100, p=0.0).number_of_edges()
    291
    """
    return network_kind(name, label="name").make(n, rng=rng, **params)
