"""The paper's mean-field theory of prestrain-induced contraction, and its exact limits.

Contract: pure functions of the prestrain law, no simulation. With ``psi = E[1/(1+delta)]``
(paper Eq. 9 for the uniform law) the theory predicts ``<x_f/x_0> = 1/psi`` (Eq. 11) and
``<dRg^2> = 1/psi^2 - 1`` (Eq. 14). The prediction replaces <L(delta) X> by <L><X>
(Eq. 7): it is exact for springs in parallel (two masses joined by many springs: the
length is the harmonic mean of the rest lengths, ratio ``1 / mean(1/(1+delta))``) and
wrong for springs in series (a tree: every spring relaxes to its rest length, mean ratio
``E[1+delta] = 1``, no mean shrinkage). Random networks lie in between, close to the
parallel limit (the figure beyond the paper, ``openmm-chain reproduce --figure 6``).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy import integrate

from ._validate import check_float

__all__ = [
    "psi",
    "expected_ratio",
    "expected_delta_rg2",
    "psi_of",
    "psi_for_law",
    "parallel_ratio",
    "series_ratio",
]


def psi(dmax):
    """Shrinkage factor of the uniform prestrain U[-dmax, dmax] (paper Eq. 9).

    ``psi = ln((1 + d) / (1 - d)) / (2 d) = artanh(d) / d = E[1/(1 + delta)]``.

    Parameters
    ----------
    dmax : float or array_like, each in [0, 1)

    Returns
    -------
    float or ndarray
        ``psi >= 1``; ``psi(0) = 1``.

    Notes
    -----
    Evaluated as ``artanh(d)/d``; below d = 1e-4 the series ``1 + d^2/3 + d^4/5`` is used
    (its truncation error d^6/7 is below 1e-24), so psi is smooth and exact as d -> 0.

    Examples
    --------
    >>> round(float(psi(0.9)), 6)
    1.635799
    >>> float(psi(0.0))
    1.0
    """
    d = np.asarray(dmax, dtype=float)
    if np.any(~np.isfinite(d)) or np.any(d < 0) or np.any(d >= 1):
        raise ValueError(f"dmax: expected values in [0, 1), found {dmax!r}")
    small = d < 1e-4
    safe = np.where(small, 0.5, d)
    out = np.where(small, 1.0 + d**2 / 3.0 + d**4 / 5.0, np.arctanh(safe) / safe)
    return float(out) if out.ndim == 0 else out


def expected_ratio(dmax):
    """``<x_f / x_0> = 1/psi`` (paper Eq. 11)."""
    return 1.0 / psi(dmax)


def expected_delta_rg2(dmax):
    """``<dRg^2> = 1/psi^2 - 1`` (paper Eq. 14); negative: the chain shrinks."""
    return 1.0 / psi(dmax) ** 2 - 1.0


def psi_of(pdf: Callable | None = None, bounds=(-0.9, 0.9), *, samples=None) -> float:
    """``psi = E[1/(1+delta)]`` for any prestrain law.

    Parameters
    ----------
    pdf : callable, optional
        Probability density of delta on ``bounds`` (need not be normalised: it is).
    bounds : (float, float)
        Support, inside (-1, inf).
    samples : array_like, optional
        Instead of a density: the sample mean of ``1/(1+delta)``.

    Returns
    -------
    float
        Then ``expected_ratio = 1/psi`` and ``expected_delta_rg2 = 1/psi^2 - 1`` hold as for
        the uniform law.
    """
    if samples is not None:
        s = np.asarray(samples, dtype=float)
        if s.size == 0 or not np.all(np.isfinite(s)):
            raise ValueError(f"samples: expected a non-empty array of finite prestrains, found "
                             f"{s.size} values" + ("" if s.size == 0 else " with NaN/inf"))
        if np.any(s <= -1):
            raise ValueError("samples: expected prestrains > -1, found one <= -1")
        return float(np.mean(1.0 / (1.0 + s)))
    if pdf is None:
        raise TypeError("psi_of: expected a pdf or samples, found neither")
    lo, hi = bounds
    check_float("bounds[0]", lo, low=-1.0, low_open=True)
    check_float("bounds[1]", hi, low=lo, low_open=True)
    norm, _ = integrate.quad(pdf, lo, hi)
    mean_inv, _ = integrate.quad(lambda d: pdf(d) / (1.0 + d), lo, hi)
    return mean_inv / norm


def psi_for_law(dmax, law: str = "uniform", sigma=None) -> float:
    """``psi = E[1/(1+delta)]`` of a prestrain law named as in ``chain.sample_prestrain``.

    ``"uniform"``: Eq. 9. ``"truncnorm"``: a zero-mean normal of standard deviation
    ``sigma`` (default ``dmax/2``, as the sampler) truncated to [-dmax, dmax], by quadrature.

    Examples
    --------
    >>> psi_for_law(0.9) == psi(0.9)
    True
    """
    dmax = check_float("dmax", dmax, low=0.0, high=1.0, low_open=True, high_open=True)
    if law == "uniform":
        return psi(dmax)
    if law != "truncnorm":
        raise ValueError(f"law: expected 'uniform' or 'truncnorm', found {law!r}")
    sigma = 0.5 * dmax if sigma is None else check_float("sigma", sigma, low=0.0,
                                                         low_open=True)
    return psi_of(lambda d: np.exp(-0.5 * (d / sigma) ** 2), bounds=(-dmax, dmax))


def parallel_ratio(delta) -> float:
    """Exact length ratio of two masses joined by springs in parallel.

    Force balance ``sum_s gamma/l_s (L - l_s) = 0`` gives ``L = n / sum(1/l_s)``: with all
    ``l_s = l0 (1 + delta_s)``, ``L / l0 = 1 / mean(1/(1+delta))``, whose expectation
    approaches ``1/psi``: the theory's limit of exactness.
    """
    d = np.asarray(delta, dtype=float)
    return float(1.0 / np.mean(1.0 / (1.0 + d)))


def series_ratio(delta) -> float:
    """Exact length ratio of springs in series (a path): ``mean(1 + delta)``.

    Without contacts each spring of a tree relaxes to its own rest length, so the total
    length is the sum of rest lengths: no shrinkage on average (``E[1+delta] = 1``).
    """
    d = np.asarray(delta, dtype=float)
    return float(np.mean(1.0 + d))
