"""Statistics of stored trials, against hand-computed values and scipy/numpy."""

import math

import numpy as np
import pytest

from openmm_chain.stats import Summary, spearman, summarize, weighted_slope


def test_summary_leaves_out_non_converged_trials():
    rows = [{"delta_rg2": -0.6, "converged": 1}, {"delta_rg2": -0.4, "converged": 1},
            {"delta_rg2": 5.0, "converged": 0}]
    s = Summary.of(rows)
    assert (s.count, s.failed) == (2, 1)
    assert s.mean == pytest.approx(-0.5) and s.se == pytest.approx(0.1)
    one = Summary.of(rows[:1])
    assert one.count == 1 and math.isnan(one.se) and math.isnan(one.sd)


def test_summarize_groups_in_order():
    rows = [{"g": g, "delta_rg2": v, "converged": 1} for g, v in
            [(2, 1.0), (1, 2.0), (2, 3.0)]]
    out = summarize(rows, lambda r: r["g"])
    assert list(out) == [1, 2] and out[2].mean == 2.0


def test_spearman():
    assert spearman([1, 2, 3, 4], [10, 20, 25, 40]) == pytest.approx(1.0)
    assert spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    assert math.isnan(spearman([1, 2], [2, 1]))


def test_weighted_slope_matches_the_closed_form():
    x = np.array([2.25, 2.5, 2.75, 3.0])
    y = np.array([1.0, 1.5, 1.7, 2.5])
    se = np.array([0.2, 0.3, 0.25, 0.4])
    w = 1.0 / se**2
    xm = np.sum(w * x) / np.sum(w)
    sxx = np.sum(w * (x - xm) ** 2)
    b = np.sum(w * (x - xm) * (y - np.sum(w * y) / np.sum(w))) / sxx
    got_b, got_e = weighted_slope(x, y, se)
    assert got_b == pytest.approx(b, rel=1e-12) and got_e == pytest.approx(sxx**-0.5, rel=1e-12)
    # missing errors: unit weights
    b1, e1 = weighted_slope(x, y, [math.nan] * 4)
    assert b1 == pytest.approx(np.polyfit(x, y, 1)[0], rel=1e-12)
    assert e1 == pytest.approx(1 / math.sqrt(np.sum((x - x.mean()) ** 2)), rel=1e-12)


def test_weighted_line_recovers_intercept_slope_and_chi2():
    from openmm_chain.stats import weighted_line

    x = np.array([0.1, 0.2, 0.4, 0.8, 1.6])
    se = np.array([0.01, 0.02, 0.01, 0.03, 0.02])
    noise = np.array([1.0, -1.0, 0.5, -0.5, 1.0]) * se
    y = 1.2 - 0.3 * x + noise
    a, sa, b, sb, chi2 = weighted_line(x, y, se)
    # the same numbers from the normal equations
    W = np.diag(1 / se ** 2)
    X = np.column_stack([np.ones_like(x), x])
    cov = np.linalg.inv(X.T @ W @ X)
    want = cov @ X.T @ W @ y
    assert (a, b) == pytest.approx(tuple(want), rel=1e-12)
    assert (sa, sb) == pytest.approx((np.sqrt(cov[0, 0]), np.sqrt(cov[1, 1])), rel=1e-10)
    assert chi2 == pytest.approx(float(np.sum(((y - X @ want) / se) ** 2)), rel=1e-10)
