"""The model input: masses in d = 1, 2 or 3 dimensions, springs along the links of a
network, prestrain.

Contract: :func:`make_chain` turns a connected graph and a prestrain law into a frozen
:class:`Chain`; :meth:`Chain.from_edges` does the same from raw arrays. A chain holds every
number that defines the model (positions, links, rest lengths, stiffnesses, repulsion
parameters, the prestrain's seed); engines read it and never change it.

Dimensions: positions of shape (n,) are the paper's chain on a line (d = 1: node labels
are the order on the line, and the positions must increase with them); positions of
shape (n, d), d in {2, 3}, are a network in the plane or in space (no order; distinct
positions). Every law means the same in any d: the rest length of a link is the distance
of its ends at the start, ``l0 = |x0_j - x0_i|``, prestrained to ``l0 (1 + delta)``.

Units (OpenMM's, see the README): lengths in nm, energies in kJ/mol, masses in amu.
The paper's dimensionless lengths and stiffness map one-to-one onto these.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Callable

import networkx as nx
import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from ._validate import check_array, check_choice, check_model, strip_units
from .networks import validate_graph

__all__ = ["Chain", "make_chain", "initial_positions", "sample_prestrain", "PRESTRAIN_LAWS",
           "DIMENSIONS", "check_chain", "recentre"]

PRESTRAIN_LAWS = ("uniform", "truncnorm")
#: Spatial dimensions a chain may have (positions (n,) for 1, (n, d) otherwise).
DIMENSIONS = (1, 2, 3)


def initial_positions(n: int) -> np.ndarray:
    """The paper's equally spaced start, ``linspace(-5 n, 5 n, n)`` (nm)."""
    return np.linspace(-5.0 * n, 5.0 * n, n)


@dataclass(frozen=True, eq=False)
class Chain:
    """A prestrained spring network in d = 1, 2 or 3 dimensions.

    Attributes
    ----------
    x0 : ndarray, shape (n,) or (n, d), nm
        Initial positions: shape (n,) in 1D (strictly increasing with the node label),
        (n, d) with d in {2, 3} otherwise (distinct positions).
    edges : ndarray of int64, shape (m, 2)
        Links ``(i, j)`` with ``i < j`` (in 1D so ``x0[i] < x0[j]``: ordered left to right).
    l0 : ndarray, shape (m,), nm
        Unstrained rest lengths ``|x0[j] - x0[i]|`` (the start is in equilibrium).
    delta : ndarray, shape (m,)
        Prestrain of each link, ``rest_length = l0 (1 + delta)``, ``delta > -1``.
    gamma : float, kJ/mol/nm
        Mechanical stiffness; each spring has ``k = gamma / rest_length``.
    eps : float, kJ/mol nm^2
        Strength of the repulsion ``F(r) = eps (1/r^3 - 1/cutoff^3)``.
    cutoff : float, nm
        Range of the repulsion.
    dmax : float or None
        Half-width of the prestrain law (None for a user-supplied ``delta``).
    prestrain : str
        Name of the prestrain law ("uniform", "truncnorm", "callable", "given").
    seed : object
        The ``rng`` argument the prestrain was drawn with (record of reproducibility).
    """

    x0: np.ndarray
    edges: np.ndarray
    l0: np.ndarray
    delta: np.ndarray
    gamma: float = 1.0
    eps: float = 1.0
    cutoff: float = 5.0
    dmax: float | None = None
    prestrain: str = "given"
    seed: object = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        for name in ("x0", "edges", "l0", "delta"):
            arr = np.array(getattr(self, name), copy=True)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def n(self) -> int:
        """Number of masses."""
        return int(self.x0.shape[0])

    @property
    def dim(self) -> int:
        """Spatial dimension d: 1 for positions of shape (n,), else ``x0.shape[1]``."""
        return 1 if self.x0.ndim == 1 else int(self.x0.shape[1])

    @property
    def m(self) -> int:
        """Number of springs."""
        return int(self.edges.shape[0])

    @property
    def spacing(self) -> float:
        """Initial distance between neighbouring masses (nm).

        1D: ``x0[1] - x0[0]`` (the paper's uniform spacing). 2D/3D: the smallest distance
        between any two masses at the start (the lattice constant of a lattice patch).
        """
        if self.dim == 1:
            return float(self.x0[1] - self.x0[0])
        return _smallest_distance(self.x0)

    @property
    def force_scale(self) -> float:
        """``gamma <degree>`` (kJ/mol/nm): the scale force tolerances are relative to."""
        return float(self.gamma * 2.0 * self.m / self.n)

    @property
    def rest_length(self) -> np.ndarray:
        """Prestrained rest lengths ``l0hat = l0 (1 + delta)`` (nm), shape (m,)."""
        return self.l0 * (1.0 + self.delta)

    @property
    def stiffness(self) -> np.ndarray:
        """Spring constants ``k = gamma / l0hat`` (kJ/mol/nm^2), shape (m,)."""
        return self.gamma / self.rest_length

    @property
    def degree(self) -> np.ndarray:
        """Number of springs at each mass, shape (n,)."""
        return np.bincount(self.edges.ravel(), minlength=self.n)

    @classmethod
    def from_edges(
        cls,
        x0,
        edges,
        delta=None,
        *,
        rest_length=None,
        gamma: float = 1.0,
        eps: float = 1.0,
        cutoff: float | None = None,
        dmax: float | None = None,
        prestrain: str = "given",
        seed: object = None,
    ) -> "Chain":
        """Build a chain from raw arrays (repeated links allowed: springs in parallel).

        Parameters
        ----------
        x0 : array_like, shape (n,) or (n, d) with d in {2, 3}, nm
            Initial positions: in 1D strictly increasing, in 2D/3D distinct.
        edges : array_like of int, shape (m, 2)
            Links; each row is reordered so that its first node has the smaller label
            (in 1D: is on the left).
        delta : array_like, shape (m,), optional
            Prestrain of each link, each > -1: rest length ``l0 (1 + delta)``.
        rest_length : array_like, shape (m,), nm, optional
            The prestrained rest lengths themselves, each > 0, instead of ``delta``
            (then ``delta = rest_length / l0 - 1``). Give exactly one of the two.
        gamma : float or Quantity, kJ/mol/nm
        eps : float or Quantity, kJ/mol nm^2
        cutoff : float or Quantity, nm, optional
            Repulsion range; default half the smallest initial distance between two
            masses (so no pair starts inside it). Plain floats are in the units stated;
            ``openmm.unit`` quantities are converted (as ``x0`` and ``rest_length``).

        Raises
        ------
        ValueError
            If ``x0`` has a shape other than (n,) or (n, 2|3), is not strictly increasing
            (1D) or has two masses at one position (2D/3D), a link is a self loop or
            names a node outside ``0..n-1``, the links leave a mass unconnected (a free
            mass or a separate component has no unique equilibrium), a prestrain is
            <= -1, a rest length is <= 0, both or neither of ``delta`` and
            ``rest_length`` are given, ``gamma`` or ``cutoff`` is not > 0, ``eps`` is < 0,
            or ``dmax`` (when given) is not in (0, 1).
        TypeError
            If ``edges`` does not hold integers.

        Examples
        --------
        >>> tri = Chain.from_edges([[0.0, 0.0], [10.0, 0.0], [5.0, 8.0]],
        ...                        [[0, 1], [1, 2], [0, 2]], rest_length=[9.0, 9.0, 9.0])
        >>> tri.dim, tri.n, round(float(tri.delta[0]), 3)
        (2, 3, -0.1)
        """
        x0 = np.asarray(strip_units("x0", x0, "nm"), dtype=float)
        if x0.ndim == 2 and x0.shape[1] in DIMENSIONS[1:]:
            x0 = check_array("x0", x0, shape=(None, x0.shape[1]))
        elif x0.ndim == 1:
            x0 = check_array("x0", x0, shape=(None,))
        else:
            raise ValueError(f"x0: expected an array of shape (n,) (1D) or (n, 2) or (n, 3), "
                             f"found shape {x0.shape}")
        n = x0.shape[0]
        if n < 2:
            raise ValueError(f"x0: expected at least 2 positions, found {n}")
        if x0.ndim == 1:
            if np.any(np.diff(x0) <= 0):
                raise ValueError("x0: expected strictly increasing positions, found a "
                                 "non-increasing step")
            spacing = float(np.min(np.diff(x0)))
        else:
            spacing = _smallest_distance(x0)
            if spacing == 0.0:
                raise ValueError("x0: expected distinct positions, found two masses at the "
                                 "same point (their repulsion would be infinite)")
        raw = np.asarray(edges)
        # np.asarray(..., dtype=int64) would truncate 0.5 to 0 silently: reject non-integers.
        if raw.size and raw.dtype.kind not in "iu":
            if raw.dtype.kind != "f" or not np.all(np.isfinite(raw) & (raw == np.round(raw))):
                raise TypeError(f"edges: expected integer node indices, found dtype {raw.dtype}"
                                + (" with non-integer values" if raw.dtype.kind == "f" else ""))
        edges = np.sort(check_array("edges", edges, shape=(None, 2), dtype=np.int64), axis=1)
        if edges.shape[0] == 0:
            raise ValueError("edges: expected at least one link, found none")
        if edges.min() < 0 or edges.max() >= n:
            raise ValueError(f"edges: expected node indices in [0, {n - 1}], found "
                             f"[{edges.min()}, {edges.max()}]")
        if np.any(edges[:, 0] == edges[:, 1]):
            raise ValueError("edges: expected no self loops, found a link (i, i)")
        n_comp = csgraph.connected_components(
            sparse.coo_matrix((np.ones(edges.shape[0]), (edges[:, 0], edges[:, 1])),
                              shape=(n, n)), directed=False)[0]
        if n_comp != 1:
            raise ValueError(f"edges: expected links that connect all {n} masses, found "
                             f"{n_comp} connected components (a free mass has no equilibrium)")
        if x0.ndim == 1:
            l0 = x0[edges[:, 1]] - x0[edges[:, 0]]
        else:
            l0 = np.linalg.norm(x0[edges[:, 1]] - x0[edges[:, 0]], axis=1)
        if (delta is None) == (rest_length is None):
            raise ValueError("delta, rest_length: expected exactly one of the two, found "
                             + ("both" if delta is not None else "neither"))
        if rest_length is not None:
            rest = check_array("rest_length", strip_units("rest_length", rest_length, "nm"),
                               shape=(edges.shape[0],))
            if np.any(rest <= 0.0):
                raise ValueError(f"rest_length: expected every rest length > 0, found min "
                                 f"{rest.min():g}")
            delta = rest / l0 - 1.0
        delta = check_array("delta", delta, shape=(edges.shape[0],))
        if np.any(delta <= -1.0):
            raise ValueError(f"delta: expected every prestrain > -1 (positive rest lengths), "
                             f"found min {delta.min():g}")
        gamma = check_model("gamma", strip_units("gamma", gamma, "kJ/mol/nm"))
        eps = check_model("eps", strip_units("eps", eps, "kJ/mol nm^2"))
        dmax = None if dmax is None else check_model("dmax", dmax)
        cutoff = 0.5 * spacing if cutoff is None else strip_units("cutoff", cutoff, "nm")
        cutoff = check_model("cutoff", cutoff)
        return cls(x0=x0, edges=edges, l0=l0, delta=delta, gamma=gamma, eps=eps,
                   cutoff=cutoff, dmax=dmax, prestrain=prestrain, seed=seed)

    def with_delta(self, delta) -> "Chain":
        """The same network and parameters with another prestrain."""
        return Chain.from_edges(self.x0, self.edges, delta, gamma=self.gamma, eps=self.eps,
                                cutoff=self.cutoff, dmax=self.dmax, prestrain="given")


def sample_prestrain(
    m: int,
    dmax: float,
    law: str | Callable = "uniform",
    *,
    sigma: float | None = None,
    rng=None,
) -> np.ndarray:
    """Draw ``m`` prestrains.

    Parameters
    ----------
    m : int
        Number of springs.
    dmax : float
        Bound of the prestrain, in (0, 1): every ``|delta| <= dmax``.
    law : {"uniform", "truncnorm"} or callable
        ``"uniform"``: U[-dmax, dmax] (the paper). ``"truncnorm"``: a zero-mean normal of
        standard deviation ``sigma`` (default ``dmax / 2``) truncated to [-dmax, dmax]
        (sampled by rejection). A callable ``law(rng, m) -> ndarray (m,)`` is used as is
        and its values are checked against (-1, inf) and the bound ``dmax``.
    rng : None, int, SeedSequence or Generator
        Seed (SPEC 7).

    Returns
    -------
    ndarray, shape (m,)
    """
    dmax = check_model("dmax", dmax)
    rng = np.random.default_rng(rng)
    if callable(law):
        delta = check_array("prestrain law output", law(rng, m), shape=(m,))
        if np.any(np.abs(delta) > dmax):
            raise ValueError(f"prestrain: expected the callable's values in "
                             f"[-{dmax:g}, {dmax:g}], found range "
                             f"[{delta.min():g}, {delta.max():g}]")
        return delta
    check_choice("prestrain", law, PRESTRAIN_LAWS)
    if law == "uniform":
        return rng.uniform(-dmax, dmax, size=m)
    sigma = 0.5 * dmax if sigma is None else check_model("sigma", sigma)
    out = np.empty(0)
    while out.size < m:
        draw = rng.normal(0.0, sigma, size=2 * (m - out.size) + 16)
        out = np.concatenate([out, draw[np.abs(draw) <= dmax]])
    return out[:m]


def make_chain(
    graph,
    dmax: float,
    *,
    gamma: float = 1.0,
    eps: float = 1.0,
    cutoff: float | None = None,
    prestrain: str | Callable = "uniform",
    sigma: float | None = None,
    x0=None,
    rng=None,
) -> Chain:
    """Prestrain the springs of a network (the paper's Sec. II, in d = 1, 2 or 3).

    Parameters
    ----------
    graph : networkx.Graph
        Connected. 1D (``x0`` of shape (n,) or None): nodes 0..n-1 in their order on
        the line. 2D/3D: any node labels; row k of ``x0`` is the k-th node of
        ``list(graph)``, and the chain's node k is that node.
    dmax : float
        Prestrain bound in (0, 1): rest lengths become ``l0 (1 + delta)``.
    gamma : float or Quantity, kJ/mol/nm, optional
        Stiffness, ``k = gamma / l0hat``. Default 1.
    eps : float or Quantity, kJ/mol nm^2, optional
        Repulsion strength, ``F = eps (1/r^3 - 1/rc^3)``. Default 1.
    cutoff : float or Quantity, nm, optional
        Repulsion range rc. Default: half the initial spacing.
    prestrain : {"uniform", "truncnorm"} or callable
        Prestrain law, see :func:`sample_prestrain`.
    sigma : float, optional
        Width of the "truncnorm" law.
    x0 : array_like, shape (n,) or (n, d), or mapping node -> position, or Quantity, optional
        Initial positions (nm). A mapping (e.g. a networkx layout) is read in the order
        of ``list(graph)``. Default: the nodes' ``"pos"`` attributes if every node has
        one (the spatial networks of :mod:`openmm_chain.spatial`), else
        ``linspace(-5n, 5n, n)`` (1D).
    rng : None, int, SeedSequence or Generator
        Seed of the prestrain.

    Returns
    -------
    Chain

    Raises
    ------
    ValueError
        If ``dmax`` is not in (0, 1), ``gamma`` or ``cutoff`` is not > 0, ``eps`` < 0,
        the prestrain law is unknown or a callable's values leave [-dmax, dmax], ``x0``
        does not have one position per node, or the graph is not connected.
    TypeError
        If an argument has the wrong type (e.g. ``graph`` is not a networkx.Graph).

    Examples
    --------
    >>> from openmm_chain.networks import nearest_neighbour
    >>> chain = make_chain(nearest_neighbour(5), 0.5, rng=1)
    >>> chain.n, chain.m, chain.cutoff
    (5, 4, 6.25)

    OpenMM quantities are converted to the package's units (here 4.184 kJ/mol/nm):

    >>> import openmm.unit as u
    >>> make_chain(nearest_neighbour(5), 0.5, gamma=1.0 * u.kilocalorie_per_mole / u.nanometer,
    ...            rng=1).gamma
    4.184

    A 2D triangular patch (networkx gives lattice constant 1; scale it to 10):

    >>> import networkx as nx
    >>> g = nx.triangular_lattice_graph(3, 4)
    >>> pos = {v: 10.0 * np.asarray(p) for v, p in g.nodes(data="pos")}
    >>> tri = make_chain(g, 0.5, x0=pos, rng=1)
    >>> tri.dim, tri.n, round(tri.spacing, 9), round(tri.cutoff, 9)
    (2, 12, 10.0, 5.0)
    """
    x0 = strip_units("x0", x0, "nm")
    if x0 is None and isinstance(graph, nx.Graph) and len(graph) and all(
            "pos" in data for _, data in graph.nodes(data=True)):
        # a spatial network (openmm_chain.spatial): its node positions
        x0 = dict(graph.nodes(data="pos"))
    if isinstance(x0, Mapping):
        if not hasattr(graph, "nodes"):
            validate_graph(graph)  # raises the TypeError for a non-graph
        missing = [v for v in graph if v not in x0]
        if missing:
            raise ValueError(f"x0: expected a position for every node, found none for "
                             f"{len(missing)} node(s), e.g. {missing[0]!r}")
        x0 = np.array([np.asarray(x0[v], dtype=float) for v in graph])
    if x0 is not None and np.ndim(x0) == 2:
        # 2D/3D: node labels carry no order, so any labels are taken in graph order
        if isinstance(graph, nx.Graph) and set(graph) != set(range(len(graph))):
            graph = nx.convert_node_labels_to_integers(graph, ordering="default")
        edges = validate_graph(graph)
        n = graph.number_of_nodes()
        x0 = np.asarray(x0, dtype=float)
        if x0.shape[0] != n:
            raise ValueError(f"x0: expected an array of shape ({n}, {x0.shape[1]}) (one "
                             f"position per node), found shape {x0.shape}")
    else:
        edges = validate_graph(graph)
        n = graph.number_of_nodes()
        x0 = initial_positions(n) if x0 is None else check_array("x0", x0, shape=(n,))
    delta = sample_prestrain(edges.shape[0], dmax, prestrain, sigma=sigma, rng=rng)
    law = prestrain if isinstance(prestrain, str) else "callable"
    return Chain.from_edges(x0, edges, delta, gamma=gamma, eps=eps, cutoff=cutoff,
                            dmax=float(dmax), prestrain=law, seed=_seed_record(rng))


def _smallest_distance(x) -> float:
    """Smallest distance between two of the positions ``x`` (n, d) (a k-d tree query)."""
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(x).query(x, k=2)
    return float(dist[:, 1].min())


def _seed_record(rng):
    """A printable record of the seed (Generators are recorded as None: not replayable)."""
    if rng is None or isinstance(rng, (int, np.integer)):
        return None if rng is None else int(rng)
    if isinstance(rng, np.random.SeedSequence):
        return {"entropy": rng.entropy, "spawn_key": tuple(rng.spawn_key)}
    return None


def check_chain(chain, name: str = "chain") -> Chain:
    """Return ``chain`` if it is a :class:`Chain`, else TypeError naming the argument."""
    if not isinstance(chain, Chain):
        raise TypeError(f"{name}: expected a Chain (see make_chain), found "
                        f"{type(chain).__name__}")
    return chain


def recentre(x, x0) -> np.ndarray:
    """``x`` shifted so that its centre of mass (equal masses) is that of ``x0``.

    Works on positions of shape (n,) or (n, d) (the mean is over the masses). Equal masses
    and pairwise forces conserve the centre of mass, so every engine returns its state
    recentred on the start's.
    """
    x = np.asarray(x, dtype=float)
    return x + (np.asarray(x0, dtype=float).mean(axis=0) - x.mean(axis=0))
