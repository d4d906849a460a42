"""Observables: hand values, invariances, the exclusion near x0 = 0, the ordering checks."""

import numpy as np
import pytest

from openmm_chain.observables import (
    affine_fit,
    bond_stats,
    contacts_per_node,
    delta_rg2,
    energy_per_bond,
    is_ordered,
    min_gap,
    node_ratios,
    radial_ratios,
    rg2,
)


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
    with pytest.raises(ValueError, match=r"x: expected an array of shape \(n,\) or \(n, d\)"):
        rg2([[[0.0, 1.0]]])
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


# ------------------------------------------------------------------------ d dimensions

def rotation(dim, rng):
    """A random proper rotation (det +1)."""
    q, r = np.linalg.qr(rng.normal(size=(dim, dim)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_rg2_and_delta_rg2_in_d_dimensions(dim):
    rng = np.random.default_rng(dim)
    x0 = rng.normal(size=(200, dim)) * 30.0
    # Rg^2 sums the coordinates' variances
    assert rg2(x0) == pytest.approx(np.sum(np.var(x0, axis=0)), rel=1e-13)
    s = 0.8
    moved = s * x0 @ rotation(dim, rng).T + rng.normal(size=dim) * 100.0
    assert delta_rg2(x0, moved) == pytest.approx(s**2 - 1.0, rel=1e-12)
    # (n,) and (n, 1) are the same thing
    if dim == 1:
        assert rg2(x0[:, 0]) == rg2(x0)
        assert delta_rg2(x0[:, 0], moved[:, 0]) == delta_rg2(x0, moved)


def test_rg2_hand_value_2d():
    square = [[0.0, 0.0], [2.0, 0.0], [0.0, 2.0], [2.0, 2.0]]
    assert rg2(square) == 2.0  # every corner sqrt(2) from the centre
    assert delta_rg2(square, [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]) == -0.75


@pytest.mark.parametrize("dim", [1, 2, 3])
@pytest.mark.parametrize("s", [0.5, 1.0, 1.3])
def test_affine_fit_exact_for_rotated_scaled_copies(dim, s):
    rng = np.random.default_rng(10 + dim)
    x0 = rng.normal(size=(50, dim)) * 20.0
    # a pure dilation about any point
    fit = affine_fit(x0, s * (x0 - 3.0) + 7.0)
    assert fit.scale == pytest.approx(s, rel=1e-13)
    np.testing.assert_allclose(fit.residual, 0.0, atol=1e-11)
    np.testing.assert_allclose(fit.rotation, np.eye(dim), atol=1e-12)
    # rotated and scaled
    rot = rotation(dim, rng)
    fit = affine_fit(x0, s * x0 @ rot.T + rng.normal(size=dim))
    assert fit.scale == pytest.approx(s, rel=1e-12)
    np.testing.assert_allclose(fit.rotation, rot, atol=1e-12)
    np.testing.assert_allclose(fit.residual, 0.0, atol=1e-10)
    assert fit.affine_part == pytest.approx(s**2 - 1.0, rel=1e-12)
    assert fit.nonaffine_part == pytest.approx(0.0, abs=1e-24)


@pytest.mark.parametrize("dim", [2, 3])
def test_affine_fit_splits_delta_rg2_exactly(dim):
    rng = np.random.default_rng(20 + dim)
    x0 = rng.normal(size=(300, dim)) * 20.0
    noise = rng.normal(size=x0.shape) * 3.0
    x = 0.7 * x0 @ rotation(dim, rng).T + noise
    fit = affine_fit(x0, x)
    assert fit.affine_part + fit.nonaffine_part == pytest.approx(delta_rg2(x0, x), rel=1e-12)
    assert fit.nonaffine_part > 0
    # the residual has no affine component left: it is orthogonal to R x0
    a = (x0 - x0.mean(0)) @ fit.rotation.T
    assert abs(np.sum(a * fit.residual)) < 1e-9 * np.sum(a * a)
    assert fit.residual.sum(axis=0) == pytest.approx(np.zeros(dim), abs=1e-9)


def test_affine_fit_refuses_a_mirror_image():
    # a reflection is not a rotation: the fit cannot undo it, the residual keeps it
    x0 = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0], [3.0, 1.0]])
    fit = affine_fit(x0, x0 * [1.0, -1.0])
    assert np.linalg.det(fit.rotation) == pytest.approx(1.0)
    assert fit.nonaffine_part > 0.1


def test_radial_ratios_in_d_dimensions():
    rng = np.random.default_rng(3)
    x0 = rng.normal(size=(100, 3)) * 20.0
    x = 0.6 * x0 @ rotation(3, rng).T + 50.0
    np.testing.assert_allclose(radial_ratios(x0, x), 0.6, rtol=1e-12)
    # the exclusion near the centre, as node_ratios in 1D
    x0 = np.array([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [10.0, 0.0], [-10.0, 0.0]])
    assert radial_ratios(x0, x0).shape == (4,)
    assert radial_ratios(x0, x0, exclude=0.5).shape == (2,)
    # in 1D with the signs kept, the same as node_ratios
    x1 = np.linspace(-10.0, 10.0, 21)
    np.testing.assert_allclose(radial_ratios(x1, 0.5 * x1), node_ratios(x1, 0.5 * x1),
                               rtol=1e-14)


def test_bond_stats_energy_and_contacts():
    from types import SimpleNamespace

    from openmm_chain.potentials import spring_energy

    x0 = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    edges = np.array([[0, 1], [0, 2], [1, 2]])
    l0 = np.array([10.0, 10.0, np.sqrt(200.0)])
    delta = np.array([-0.5, 0.0, 0.2])
    chain = SimpleNamespace(x0=x0, edges=edges, l0=l0, rest_length=l0 * (1 + delta), gamma=2.0)
    x = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 12.0]])
    stats = bond_stats(chain, x)
    r = np.array([5.0, 12.0, 13.0])
    np.testing.assert_allclose(stats.r, r, rtol=1e-15)
    np.testing.assert_allclose(stats.over_rest, r / chain.rest_length, rtol=1e-15)
    np.testing.assert_allclose(stats.over_initial, r / l0, rtol=1e-15)
    assert stats.over_rest[0] == 1.0  # that spring sits at its rest length
    # node 1 moved by (-5, 0), node 2 by (0, 2): for spring 1-2, e0 = (-1, 1)/sqrt(2) and
    # the relative motion (5, 2) splits into -3/sqrt(2) along and 7/sqrt(2) across
    np.testing.assert_allclose(stats.axial, [-5.0, 2.0, -3.0 / np.sqrt(2.0)], rtol=1e-14)
    np.testing.assert_allclose(stats.transverse, [0.0, 0.0, 7.0 / np.sqrt(2.0)],
                               rtol=1e-14, atol=1e-14)
    e = energy_per_bond(chain, x)
    np.testing.assert_allclose(e, spring_energy(r, chain.rest_length, 2.0), rtol=1e-15)
    # by hand: gamma/(2 l) (r - l)^2 with l = 10, r = 12
    assert e[0] == 0.0 and e[1] == pytest.approx(2.0 / 20.0 * 4.0, rel=1e-15)
    # contacts: pairs strictly closer than the cutoff, linked or not
    pts = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 4.0], [20.0, 0.0]])
    np.testing.assert_array_equal(contacts_per_node(pts, 5.0), [2, 1, 1, 0])  # 3-4 is 5
    np.testing.assert_array_equal(contacts_per_node(pts, 5.0 + 1e-9), [2, 2, 2, 0])
    np.testing.assert_array_equal(contacts_per_node([0.0, 1.0, 5.0], 2.0), [1, 1, 0])


def test_errors_in_d_dimensions():
    with pytest.raises(ValueError, match=r"x: expected an array of the shape of x0, \(2, 2\)"):
        delta_rg2([[0.0, 0.0], [1.0, 0.0]], [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"x: expected an array of shape \(2, 2\)"):
        affine_fit([[0.0, 0.0], [1.0, 0.0]], [[0.0, 0.0]])
    with pytest.raises(ValueError, match=r"with d in 1..3, found shape \(2, 4\)"):
        rg2(np.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"x0: expected positions that are not all equal"):
        affine_fit([[1.0, 1.0], [1.0, 1.0]], [[0.0, 0.0], [1.0, 0.0]])
    with pytest.raises(ValueError, match=r"x0: expected positions that are not all equal, "
                       r"found all at the centre"):
        radial_ratios([[1.0, 1.0], [1.0, 1.0]], [[0.0, 0.0], [1.0, 0.0]])
    with pytest.raises(ValueError, match=r"cutoff: expected a number in \(0, inf\)"):
        contacts_per_node([[0.0, 0.0]], 0.0)
    with pytest.raises(ValueError, match=r"x: expected finite values"):
        contacts_per_node([[0.0, np.nan]], 1.0)
