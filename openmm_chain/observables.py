"""What is measured on a relaxed chain or network (paper Eqs. 11-12), in d = 1, 2, 3.

Contract: pure functions of position arrays (nm), double precision in, double out;
compute them from in-memory positions, never from a float32 trajectory file. Positions
are ``(n,)`` on the line or ``(n, d)`` in space; :func:`rg2`, :func:`delta_rg2`,
:func:`radial_ratios`, :func:`affine_fit` and :func:`contacts_per_node` take either
(``(n,)`` is ``(n, 1)``), :func:`node_ratios`, :func:`is_ordered` and :func:`min_gap` are
about the order on the line and take ``(n,)`` only. Functions of a chain
(:func:`bond_stats`, :func:`energy_per_bond`) read its ``edges``, ``l0``,
``rest_length`` and ``gamma``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validate import check_array, check_float
from .potentials import spring_energy

__all__ = ["rg2", "delta_rg2", "node_ratios", "is_ordered", "min_gap", "radial_ratios",
           "AffineFit", "affine_fit", "BondStats", "bond_stats", "contacts_per_node",
           "energy_per_bond", "kabsch_rmsd"]


def _points(name, x, n=None) -> np.ndarray:
    """``x`` as an ``(n, d)`` array of finite positions; ``(n,)`` becomes ``(n, 1)``."""
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or not 1 <= arr.shape[1] <= 3:
        raise ValueError(f"{name}: expected an array of shape (n,) or (n, d) with d in 1..3, "
                         f"found shape {np.shape(x)}")
    if n is not None and arr.shape[0] != n:
        expected = f"({n})" if np.ndim(x) == 1 else f"({n}, {arr.shape[1]})"
        raise ValueError(f"{name}: expected an array of shape {expected} (one position per "
                         f"node), found shape {np.shape(x)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, found NaN or infinity")
    return arr


def _pair(x0, x):
    x0 = _points("x0", x0)
    x = _points("x", x, x0.shape[0])
    if x.shape != x0.shape:
        raise ValueError(f"x: expected an array of the shape of x0, {np.shape(x0)}, found "
                         f"shape {np.shape(x)}")
    return x0, x


def rg2(x) -> float:
    """Squared radius of gyration ``(1/N) sum |x_i - x_m|^2`` (paper Eq. 12), equal
    masses, about the centre of mass ``x_m``.

    Parameters
    ----------
    x : array_like, shape (n,) or (n, d), nm

    Examples
    --------
    >>> rg2([-1.0, 1.0])
    1.0
    >>> rg2([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0], [2.0, 2.0]])
    2.0
    """
    x = _points("x", x)
    if x.shape[0] == 0:
        raise ValueError("x: expected at least one position, found an empty array")
    return float(np.mean(np.sum((x - x.mean(axis=0)) ** 2, axis=1)))


def delta_rg2(x0, x) -> float:
    """Relative shrinkage ``(Rg_f^2 - Rg_0^2) / Rg_0^2`` (paper, after Eq. 12).

    Parameters
    ----------
    x0, x : array_like, shape (n,) or (n, d), nm
        Initial and final positions, of the same shape.

    Examples
    --------
    >>> delta_rg2([-2.0, 2.0], [-1.0, 1.0])
    -0.75
    """
    x0, x = _pair(x0, x)
    rg0 = rg2(x0)
    if rg0 == 0.0:
        raise ValueError("x0: expected positions that are not all equal (Rg^2 > 0), found "
                         "Rg^2 = 0")
    return rg2(x) / rg0 - 1.0


def node_ratios(x0, x, *, exclude: float = 0.05) -> np.ndarray:
    """Per-node ratios ``x_f / x_0`` (paper Eq. 11, Fig. 1).

    Parameters
    ----------
    x0, x : ndarray, shape (n,)
        Initial and final positions, both centred on the same centre of mass.
    exclude : float
        Nodes with ``|x0| < exclude * max|x0|`` are left out: near x0 = 0 the ratio of
        two small numbers is dominated by noise and diverges. A node at exactly
        ``x0 = 0`` is always left out (its ratio is undefined), even for ``exclude = 0``.

    Returns
    -------
    ndarray, shape (n_kept,)
    """
    x0 = check_array("x0", x0, shape=(None,))
    x = check_array("x", x, shape=(x0.size,))
    exclude = check_float("exclude", exclude, low=0.0, high=1.0, high_open=True)
    if not np.any(x0):
        raise ValueError("x0: expected some nonzero positions, found all zero")
    keep = (np.abs(x0) >= exclude * np.max(np.abs(x0))) & (x0 != 0)
    return x[keep] / x0[keep]


def is_ordered(x) -> bool:
    """True if the masses kept their order on the line (strictly increasing).

    Examples
    --------
    >>> is_ordered([0.0, 1.0, 3.0]), is_ordered([0.0, 1.0, 1.0])
    (True, False)
    """
    return bool(np.all(np.diff(_positions(x)) > 0))


def min_gap(x) -> float:
    """Smallest signed gap ``x_{i+1} - x_i`` (negative if the order was lost).

    Examples
    --------
    >>> min_gap([0.0, 2.0, 1.0])
    -1.0
    """
    return float(np.min(np.diff(_positions(x))))


def _positions(x) -> np.ndarray:
    """``x`` as a 1D array of at least two positions (a gap needs two masses). NaN is let
    through on purpose: a diverged state is then reported as not ordered, not raised."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"x: expected an array of shape (any), found shape {x.shape}")
    if x.size < 2:
        raise ValueError(f"x: expected at least 2 positions, found {x.size}")
    return x


def radial_ratios(x0, x, *, exclude: float = 0.05) -> np.ndarray:
    """Per-node radial ratios ``|x_f - c_f| / |x_0 - c_0|``, each about its own centre of
    mass (the d-dimensional reading of paper Eq. 11).

    Parameters
    ----------
    x0, x : array_like, shape (n,) or (n, d), nm
    exclude : float
        Nodes with ``|x_0 - c_0| < exclude * max |x_0 - c_0|`` are left out (near the
        centre the ratio of two small numbers is noise), and a node at the centre always.

    Returns
    -------
    ndarray, shape (n_kept,)

    Examples
    --------
    >>> radial_ratios([[-2.0, 0.0], [2.0, 0.0]], [[0.0, -1.0], [0.0, 1.0]])
    array([0.5, 0.5])
    """
    x0, x = _pair(x0, x)
    exclude = check_float("exclude", exclude, low=0.0, high=1.0, high_open=True)
    r0 = np.linalg.norm(x0 - x0.mean(axis=0), axis=1)
    r = np.linalg.norm(x - x.mean(axis=0), axis=1)
    if not np.any(r0):
        raise ValueError("x0: expected positions that are not all equal, found all at the "
                         "centre of mass")
    keep = (r0 >= exclude * r0.max()) & (r0 > 0)
    return r[keep] / r0[keep]


@dataclass(frozen=True)
class AffineFit:
    """The best similarity map ``x ~ scale R (x0 - c0) + c`` and what it leaves over.

    Attributes
    ----------
    scale : float
        Best-fit affine scale lambda (isotropic; < 1 for a contraction).
    rotation : ndarray, shape (d, d)
        Proper rotation R (det +1) of the fit.
    residual : ndarray, shape (n, d), nm
        Non-affine displacement field ``(x_i - c) - scale R (x0_i - c0)``.
    affine_part : float
        ``scale^2 - 1``.
    nonaffine_part : float
        ``sum |residual|^2 / (n Rg_0^2)``; ``affine_part + nonaffine_part`` is exactly
        :func:`delta_rg2`.
    """

    scale: float
    rotation: np.ndarray
    residual: np.ndarray
    affine_part: float
    nonaffine_part: float


def affine_fit(x0, x) -> AffineFit:
    """Best-fit scale after removing translation and rotation (Kabsch-Umeyama).

    Parameters
    ----------
    x0, x : array_like, shape (n,) or (n, d), nm
        Initial and final positions.

    Returns
    -------
    AffineFit

    Notes
    -----
    With centred positions ``X0``, ``X`` and the SVD ``X0^T X = U S V^T``, the rotation
    minimising ``sum |X_i - lambda R X0_i|^2`` is ``R = V D U^T``, ``D = diag(1, .., 1,
    det(V U^T))`` (Kabsch 1976; D excludes reflections), and the best scale is
    ``lambda = tr(S D) / sum |X0_i|^2`` (Umeyama 1991). At that lambda the residual is
    orthogonal to the affine part, so ``Rg_f^2 / Rg_0^2 = lambda^2 + sum |u_i|^2 /
    (n Rg_0^2)``: dRg^2 splits exactly into an affine and a non-affine part. In 1D the
    rotation is 1 and lambda the least-squares slope (negative for a mirrored chain).

    Examples
    --------
    >>> fit = affine_fit([[0.0, 0.0], [2.0, 0.0], [0.0, 1.0]],
    ...                  [[0.0, 0.0], [0.0, 1.0], [-0.5, 0.0]])
    >>> round(fit.scale, 12), round(fit.nonaffine_part, 12)
    (0.5, 0.0)
    """
    x0, x = _pair(x0, x)
    a = x0 - x0.mean(axis=0)
    b = x - x.mean(axis=0)
    norm0 = float(np.sum(a * a))
    if norm0 == 0.0:
        raise ValueError("x0: expected positions that are not all equal (Rg^2 > 0), found "
                         "Rg^2 = 0")
    u, sing, vt = np.linalg.svd(a.T @ b)
    d = np.ones(a.shape[1])
    d[-1] = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rotation = (vt.T * d) @ u.T
    scale = float(np.sum(sing * d) / norm0)
    residual = b - scale * a @ rotation.T
    nonaffine = float(np.sum(residual * residual) / norm0)
    return AffineFit(scale=scale, rotation=rotation, residual=residual,
                     affine_part=scale**2 - 1.0, nonaffine_part=nonaffine)


def kabsch_rmsd(a, b) -> float:
    """RMSD of positions ``b`` onto ``a`` (both (n, d), nm) after removing the
    translation and the best proper rotation (Kabsch; no scaling): how far apart two
    minima of the same network are.

    Examples
    --------
    >>> a = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    >>> b = a @ np.array([[0.0, -1.0], [1.0, 0.0]]) + 5.0  # rotated and moved
    >>> kabsch_rmsd(a, b) < 1e-12
    True
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    a = a - a.mean(axis=0)
    b = b - b.mean(axis=0)
    u, _, vt = np.linalg.svd(b.T @ a)
    s = np.eye(a.shape[1])
    s[-1, -1] = np.sign(np.linalg.det(u @ vt))
    return float(np.sqrt(np.mean(np.sum((b @ (u @ s @ vt) - a) ** 2, axis=1))))


@dataclass(frozen=True)
class BondStats:
    """Lengths of the springs at a state and their ratios to the rest lengths.

    Attributes
    ----------
    r : ndarray, shape (m,), nm
        Length of each spring.
    over_rest : ndarray, shape (m,)
        ``r / l0hat``: 1 for a spring at its prestrained rest length.
    over_initial : ndarray, shape (m,)
        ``r / l0``: the spring's length against the start.
    axial : ndarray, shape (m,), nm
        Relative displacement of the ends along the spring's initial direction,
        ``(u_j - u_i) . e0`` with ``u = x - x0`` and ``e0 = (x0_j - x0_i) / l0``.
    transverse : ndarray, shape (m,), nm
        Length of the rest of it, perpendicular to ``e0`` (0 in 1D): the sideways
        motion that shortens a spring's span without changing its length.
    """

    r: np.ndarray
    over_rest: np.ndarray
    over_initial: np.ndarray
    axial: np.ndarray
    transverse: np.ndarray


def _bond_vectors(chain, x):
    """Spring vectors at ``x`` and at the start, each (m, d)."""
    x0 = _points("chain.x0", chain.x0)
    x = _points("x", x, x0.shape[0])
    i, j = chain.edges[:, 0], chain.edges[:, 1]
    return x[j] - x[i], x0[j] - x0[i]


def bond_stats(chain, x) -> BondStats:
    """Spring lengths, their ratios to the rest lengths, and how the ends moved relative
    to each other (along and across the spring's initial direction).

    Parameters
    ----------
    chain : Chain
    x : array_like, shape of ``chain.x0``, nm

    Examples
    --------
    >>> from types import SimpleNamespace
    >>> c = SimpleNamespace(x0=[[0.0, 0.0], [10.0, 0.0]], edges=np.array([[0, 1]]),
    ...                     l0=np.array([10.0]), rest_length=np.array([10.0]))
    >>> s = bond_stats(c, [[0.0, 0.0], [8.0, 6.0]])
    >>> s.over_rest, s.axial, s.transverse
    (array([1.]), array([-2.]), array([6.]))
    """
    vec, vec0 = _bond_vectors(chain, x)
    r = np.linalg.norm(vec, axis=1)
    e0 = vec0 / np.linalg.norm(vec0, axis=1)[:, None]
    rel = vec - vec0
    axial = np.sum(rel * e0, axis=1)
    transverse = np.linalg.norm(rel - axial[:, None] * e0, axis=1)
    return BondStats(r=r, over_rest=r / chain.rest_length, over_initial=r / chain.l0,
                     axial=axial, transverse=transverse)


def energy_per_bond(chain, x) -> np.ndarray:
    """Spring energy of each link ``gamma / (2 l0hat) (r - l0hat)^2`` (kJ/mol), shape (m,).

    The repulsion is not included (it acts on pairs, not on links).
    """
    vec, _ = _bond_vectors(chain, x)
    return spring_energy(np.linalg.norm(vec, axis=1), chain.rest_length, chain.gamma)


def contacts_per_node(x, cutoff) -> np.ndarray:
    """How many other nodes each node has closer than ``cutoff`` (the repulsion's range).

    Parameters
    ----------
    x : array_like, shape (n,) or (n, d), nm
    cutoff : float, nm
        Pairs with ``r < cutoff`` count, linked by a spring or not (the repulsion acts on
        every such pair).

    Returns
    -------
    ndarray of int64, shape (n,)

    Examples
    --------
    >>> contacts_per_node([[0.0, 0.0], [1.0, 0.0], [5.0, 0.0]], 2.0)
    array([1, 1, 0])
    """
    from scipy.spatial import cKDTree

    x = _points("x", x)
    cutoff = check_float("cutoff", cutoff, low=0.0, low_open=True)
    pairs = cKDTree(x).query_pairs(cutoff, output_type="ndarray")
    if pairs.size:
        # query_pairs counts r <= cutoff; the repulsion acts for r < cutoff only
        d = np.linalg.norm(x[pairs[:, 1]] - x[pairs[:, 0]], axis=1)
        pairs = pairs[d < cutoff]
    return np.bincount(pairs.ravel(), minlength=x.shape[0]).astype(np.int64)
