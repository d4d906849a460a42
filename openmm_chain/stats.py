"""Statistics of stored trials: summaries, group-by, rank correlation, weighted slopes.

Contract: plain functions of rows (mappings with ``delta_rg2`` and ``converged``) and
arrays. A trial that did not converge is never averaged in: :class:`Summary` leaves it
out and counts it in ``failed``. Standard errors are ``sd / sqrt(n)`` with the sample
standard deviation (``ddof = 1``); a group of one has no standard error (NaN).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import stats as _scipy_stats

__all__ = ["Summary", "summarize", "spearman", "weighted_slope"]


@dataclass(frozen=True)
class Summary:
    """Mean and standard error of the converged trials of a group.

    ``values`` holds the converged values; ``failed`` counts the trials left out.

    Examples
    --------
    >>> s = Summary.of([{"delta_rg2": -0.6, "converged": 1},
    ...                 {"delta_rg2": -0.4, "converged": 1},
    ...                 {"delta_rg2": 9.0, "converged": 0}])
    >>> round(s.mean, 12), round(s.se, 12), s.count, s.failed
    (-0.5, 0.1, 2, 1)
    """

    mean: float
    se: float
    sd: float
    count: int
    failed: int
    values: np.ndarray

    @classmethod
    def of(cls, rows) -> "Summary":
        vals = np.array([r["delta_rg2"] for r in rows if r["converged"]], dtype=float)
        failed = sum(1 for r in rows if not r["converged"])
        n = vals.size
        mean = float(vals.mean()) if n else math.nan
        sd = float(vals.std(ddof=1)) if n > 1 else math.nan
        se = sd / math.sqrt(n) if n > 1 else math.nan
        return cls(mean, se, sd, n, failed, vals)


def summarize(rows, by: Callable[[dict], object]) -> dict:
    """Group rows by ``by(row)`` and summarise each group (sorted by group).

    Examples
    --------
    >>> rows = [{"n": 40, "delta_rg2": -0.5, "converged": 1},
    ...         {"n": 60, "delta_rg2": -0.4, "converged": 1}]
    >>> {g: s.count for g, s in summarize(rows, lambda r: r["n"]).items()}
    {40: 1, 60: 1}
    """
    groups: dict = {}
    for r in rows:
        groups.setdefault(by(r), []).append(r)
    return {g: Summary.of(groups[g]) for g in sorted(groups)}


def spearman(x, y) -> float:
    """Spearman rank correlation of ``x`` and ``y`` (``scipy.stats.spearmanr``); NaN for
    fewer than 3 pairs, where a rank correlation says nothing."""
    if len(x) < 3:
        return math.nan
    return float(_scipy_stats.spearmanr(x, y).statistic)


def weighted_slope(x, y, se) -> tuple[float, float]:
    """Slope of the least-squares line through ``(x, y)`` and its standard error.

    Weighted by ``1/se^2`` (``numpy.polyfit(w=1/se, cov="unscaled")``: the standard
    errors are taken as known, not rescaled by the scatter); unweighted (unit errors) if
    any ``se`` is missing or not positive.

    Examples
    --------
    >>> b, e = weighted_slope([0, 1, 2], [1.0, 2.0, 3.0], [0.5, 0.5, 0.5])
    >>> round(b, 12), round(e, 12)
    (1.0, 0.353553390593)
    """
    x, y, se = (np.asarray(a, dtype=float) for a in (x, y, se))
    w = 1.0 / se if np.all(np.isfinite(se)) and np.all(se > 0) else None
    coef, cov = np.polyfit(x, y, 1, w=w, cov="unscaled")
    return float(coef[0]), float(math.sqrt(cov[0, 0]))


def weighted_line(x, y, se) -> tuple[float, float, float, float, float]:
    """The weighted least-squares line ``y = a + b x`` (weights ``1/se^2``, errors taken
    as known, as :func:`weighted_slope`): ``(a, se_a, b, se_b, chi2)``, ``chi2`` the
    weighted sum of squared residuals (``len(x) - 2`` degrees of freedom).

    Examples
    --------
    >>> a, sa, b, sb, chi2 = weighted_line([0, 1, 2], [1.0, 2.0, 3.0], [0.5, 0.5, 0.5])
    >>> round(a, 12), round(b, 12), round(chi2, 12)
    (1.0, 1.0, 0.0)
    """
    x, y, se = (np.asarray(v, dtype=float) for v in (x, y, se))
    coef, cov = np.polyfit(x, y, 1, w=1.0 / se, cov="unscaled")
    chi2 = float(np.sum(((y - np.polyval(coef, x)) / se) ** 2))
    return (float(coef[1]), float(math.sqrt(cov[1, 1])), float(coef[0]),
            float(math.sqrt(cov[0, 0])), chi2)

