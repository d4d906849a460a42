"""Observables: hand values, invariances, the exclusion near x0 = 0, the ordering checks."""

import numpy as np
import pytest

from openmm_chain.observables import delta_rg2, is_ordered, min_gap, node_ratios, rg2


def test_rg2_hand_values():
    assert rg2([-1.0, 1.0]) == 1.0
    assert rg2([0.0, 1.0, 2.0]) == pytest.approx(2.0 / 3.0, rel=1e-15)
    assert rg2([5.0, 5.0, 5.0]) == 0.0
    # equally spaced n points, spacing a: Rg^2 = a^2 (n^2 - 1) / 12
    n, a = 101, 10.0
    assert rg2(np.arange(n) * a) == pytest.approx(a**2 * (n**2 - 1) / 12, rel=1e-14)


def test_delta_rg2_hand_values():
    assert delta_rg2([-2.0, 2.0], [-1.0, 1.0]) == -0.75
    assert delta_rg2([-1.0, 0.0, 1.0], [-0.5, 0.0, 0.5]) == pytest.approx(-0.75, rel=1e-15)
    assert delta_rg2([-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]) == 0.0
    # a uniform contraction by 1/psi gives 1/psi^2 - 1 (the theory's Eq. 14 from Eq. 11)
    x0 = np.linspace(-500.0, 500.0, 101)
    assert delta_rg2(x0, 0.8 * x0) == pytest.approx(0.64 - 1.0, rel=1e-14)


def test_translation_and_scale_invariance():
    rng = np.random.default_rng(0)
    x = np.sort(rng.uniform(-1e3, 1e3, 200))
    assert rg2(x + 1234.5) == pytest.approx(rg2(x), rel=1e-12)
    assert rg2(3.0 * x) == pytest.approx(9.0 * rg2(x), rel=1e-14)
    x0 = np.linspace(-1e3, 1e3, 200)
    assert delta_rg2(x0, x + 77.0) == pytest.approx(delta_rg2(x0, x), rel=1e-12)
    assert delta_rg2(x0 - 10.0, x) == pytest.approx(delta_rg2(x0, x), rel=1e-12)
    # order of the masses does not enter Rg
    assert rg2(x[::-1]) == pytest.approx(rg2(x), rel=1e-14)


def test_node_ratios_excludes_nodes_near_zero():
    x0 = np.linspace(-10.0, 10.0, 21)  # ..., -1, 0, 1, ...
    x = 0.5 * x0 + 0.01
    r = node_ratios(x0, x)  # exclude |x0| < 0.05 * 10 = 0.5: only the node at 0
    assert r.shape == (20,)
    keep = x0 != 0
    np.testing.assert_allclose(r, x[keep] / x0[keep], rtol=1e-15)
    r = node_ratios(x0, x, exclude=0.25)  # |x0| < 2.5: -2, -1, 0, 1, 2 left out
    assert r.shape == (16,)
    assert np.all(np.isfinite(r))
    assert node_ratios(x0, x, exclude=0.0).shape == (20,)  # x0 = 0 itself always left out
    assert node_ratios(x0[11:], x[11:], exclude=0.0).shape == (10,)
    np.testing.assert_allclose(node_ratios(x0, 0.7 * x0), 0.7, rtol=1e-15)


def test_is_ordered_and_min_gap():
    assert is_ordered([0.0, 1.0, 2.0])
    assert not is_ordered([0.0, 1.0, 1.0])  # a tie is a lost order
    assert not is_ordered([1.0, 0.0])
    assert not is_ordered([0.0, np.nan, 1.0])  # a diverged state is not ordered
    assert min_gap([0.0, 1.0, 3.0]) == 1.0
    assert min_gap([0.0, 2.0, 1.0]) == -1.0
    assert min_gap(np.linspace(0, 10, 11)) == pytest.approx(1.0)


def test_bad_input():
    with pytest.raises(ValueError, match=r"x: expected an array of shape \(any\)"):
        rg2([[0.0, 1.0]])
    with pytest.raises(ValueError, match=r"x: expected finite values"):
        rg2([0.0, np.nan])
    with pytest.raises(ValueError, match=r"x: expected an array of shape \(3\)"):
        delta_rg2([0.0, 1.0, 2.0], [0.0, 1.0])
    with pytest.raises(ValueError, match=r"x0: expected positions that are not all equal"):
        delta_rg2([1.0, 1.0], [0.0, 1.0])
    with pytest.raises(ValueError, match=r"x: expected an array of shape \(3\)"):
        node_ratios([0.0, 1.0, 2.0], [0.0, 1.0])
    with pytest.raises(ValueError, match=r"exclude: expected a number in \[0, 1\)"):
        node_ratios([0.0, 1.0], [0.0, 1.0], exclude=-0.1)
    with pytest.raises(ValueError, match=r"x0: expected some nonzero positions"):
        node_ratios([0.0, 0.0], [0.0, 1.0])
    for f in (is_ordered, min_gap):
        with pytest.raises(ValueError, match=r"x: expected at least 2 positions"):
            f([1.0])
        with pytest.raises(ValueError, match=r"x: expected an array of shape"):
            f([[0.0, 1.0]])


def test_rg2_of_no_positions_is_refused():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning on the way to the error
        with pytest.raises(ValueError, match="x: expected at least one position, found an "
                                             "empty array"):
            rg2([])
        with pytest.raises(ValueError, match="expected at least one position"):
            delta_rg2([], [])
