"""The model input: masses on a line, springs along the links of a network, prestrain.

Contract: :func:`make_chain` turns a connected graph (nodes 0..n-1 in their order on the
line) and a prestrain law into a frozen :class:`Chain`. A chain holds every number that
defines the model (positions, links, rest lengths, stiffnesses, repulsion parameters,
the prestrain's seed); engines read it and never change it.

Units (OpenMM's, see the README): lengths in nm, energies in kJ/mol, masses in amu.
The paper's dimensionless lengths and stiffness map one-to-one onto these.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from ._validate import check_array, check_choice, check_float
from .networks import validate_graph

__all__ = ["Chain", "make_chain", "initial_positions", "sample_prestrain", "PRESTRAIN_LAWS",
           "check_chain", "recentre"]

PRESTRAIN_LAWS = ("uniform", "truncnorm")


def initial_positions(n: int) -> np.ndarray:
    """The paper's equally spaced start, ``linspace(-5 n, 5 n, n)`` (nm)."""
    return np.linspace(-5.0 * n, 5.0 * n, n)


@dataclass(frozen=True, eq=False)
class Chain:
    """A prestrained 1D spring network.

    Attributes
    ----------
    x0 : ndarray, shape (n,), nm
        Initial positions, strictly increasing with the node label.
    edges : ndarray of int64, shape (m, 2)
        Links ``(i, j)`` with ``i < j`` (so ``x0[i] < x0[j]``: ordered left to right).
    l0 : ndarray, shape (m,), nm
        Unstrained rest lengths ``x0[j] - x0[i]`` (the start is in equilibrium).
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
        return int(self.x0.size)

    @property
    def m(self) -> int:
        """Number of springs."""
        return int(self.edges.shape[0])

    @property
    def spacing(self) -> float:
        """Initial distance between neighbouring masses (nm)."""
        return float(self.x0[1] - self.x0[0])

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
        delta,
        *,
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
        x0 : array_like, shape (n,), nm
            Strictly increasing initial positions.
        edges : array_like of int, shape (m, 2)
            Links; each row is reordered so that its first node is on the left.
        delta : array_like, shape (m,)
            Prestrain of each link, each > -1.

        Raises
        ------
        ValueError
            If ``x0`` is not strictly increasing, a link is a self loop or names a node
            outside ``0..n-1``, the links leave a mass unconnected (a free mass or a
            separate component has no unique equilibrium), or a prestrain is <= -1.
        TypeError
            If ``edges`` does not hold integers.
        """
        x0 = check_array("x0", x0, shape=(None,))
        if x0.size < 2:
            raise ValueError(f"x0: expected at least 2 positions, found {x0.size}")
        if np.any(np.diff(x0) <= 0):
            raise ValueError("x0: expected strictly increasing positions, found a "
                             "non-increasing step")
        raw = np.asarray(edges)
        # np.asarray(..., dtype=int64) would truncate 0.5 to 0 silently: reject non-integers.
        if raw.size and raw.dtype.kind not in "iu":
            if raw.dtype.kind != "f" or not np.all(np.isfinite(raw) & (raw == np.round(raw))):
                raise TypeError(f"edges: expected integer node indices, found dtype {raw.dtype}"
                                + (" with non-integer values" if raw.dtype.kind == "f" else ""))
        edges = np.sort(check_array("edges", edges, shape=(None, 2), dtype=np.int64), axis=1)
        if edges.shape[0] == 0:
            raise ValueError("edges: expected at least one link, found none")
        if edges.min() < 0 or edges.max() >= x0.size:
            raise ValueError(f"edges: expected node indices in [0, {x0.size - 1}], found "
                             f"[{edges.min()}, {edges.max()}]")
        if np.any(edges[:, 0] == edges[:, 1]):
            raise ValueError("edges: expected no self loops, found a link (i, i)")
        n_comp = csgraph.connected_components(
            sparse.coo_matrix((np.ones(edges.shape[0]), (edges[:, 0], edges[:, 1])),
                              shape=(x0.size, x0.size)), directed=False)[0]
        if n_comp != 1:
            raise ValueError(f"edges: expected links that connect all {x0.size} masses, found "
                             f"{n_comp} connected components (a free mass has no equilibrium)")
        delta = check_array("delta", delta, shape=(edges.shape[0],))
        if np.any(delta <= -1.0):
            raise ValueError(f"delta: expected every prestrain > -1 (positive rest lengths), "
                             f"found min {delta.min():g}")
        gamma = check_float("gamma", gamma, low=0.0, low_open=True)
        eps = check_float("eps", eps, low=0.0)
        spacing = float(np.min(np.diff(x0)))
        cutoff = 0.5 * spacing if cutoff is None else cutoff
        cutoff = check_float("cutoff", cutoff, low=0.0, low_open=True)
        l0 = x0[edges[:, 1]] - x0[edges[:, 0]]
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
    dmax = check_float("dmax", dmax, low=0.0, high=1.0, low_open=True, high_open=True)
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
    sigma = 0.5 * dmax if sigma is None else check_float("sigma", sigma, low=0.0, low_open=True)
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
    """Prestrain the springs of a network on a line (the paper's Sec. II).

    Parameters
    ----------
    graph : networkx.Graph
        Connected, nodes 0..n-1 in their order on the line.
    dmax : float
        Prestrain bound in (0, 1): rest lengths become ``l0 (1 + delta)``.
    gamma : float, optional
        Stiffness, ``k = gamma / l0hat`` (kJ/mol/nm). Default 1.
    eps : float, optional
        Repulsion strength (kJ/mol nm^2), ``F = eps (1/r^3 - 1/rc^3)``. Default 1.
    cutoff : float, optional
        Repulsion range rc (nm). Default: half the initial spacing.
    prestrain : {"uniform", "truncnorm"} or callable
        Prestrain law, see :func:`sample_prestrain`.
    sigma : float, optional
        Width of the "truncnorm" law.
    x0 : array_like, optional
        Initial positions; default ``linspace(-5n, 5n, n)``.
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
    """
    edges = validate_graph(graph)
    n = graph.number_of_nodes()
    x0 = initial_positions(n) if x0 is None else check_array("x0", x0, shape=(n,))
    delta = sample_prestrain(edges.shape[0], dmax, prestrain, sigma=sigma, rng=rng)
    law = prestrain if isinstance(prestrain, str) else "callable"
    return Chain.from_edges(x0, edges, delta, gamma=gamma, eps=eps, cutoff=cutoff,
                            dmax=float(dmax), prestrain=law, seed=_seed_record(rng))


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
