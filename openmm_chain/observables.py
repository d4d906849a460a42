"""What is measured on a relaxed chain (paper Eqs. 11-12).

Contract: pure functions of position arrays (nm), double precision in, double out;
compute them from in-memory positions, never from a float32 trajectory file.
"""

from __future__ import annotations

import numpy as np

from ._validate import check_array, check_float

__all__ = ["rg2", "delta_rg2", "node_ratios", "is_ordered", "min_gap"]


def rg2(x) -> float:
    """Squared radius of gyration ``(1/N) sum (x_i - x_m)^2`` (paper Eq. 12), equal masses.

    Examples
    --------
    >>> rg2([-1.0, 1.0])
    1.0
    """
    x = check_array("x", x, shape=(None,))
    if x.size == 0:
        raise ValueError("x: expected at least one position, found an empty array")
    return float(np.mean((x - x.mean()) ** 2))


def delta_rg2(x0, x) -> float:
    """Relative shrinkage ``(Rg_f^2 - Rg_0^2) / Rg_0^2`` (paper, after Eq. 12).

    Examples
    --------
    >>> delta_rg2([-2.0, 2.0], [-1.0, 1.0])
    -0.75
    """
    x0 = check_array("x0", x0, shape=(None,))
    x = check_array("x", x, shape=(x0.size,))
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
