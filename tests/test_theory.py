"""The mean-field theory: psi against its closed form, series and a 50-digit reference,
psi as the mean of 1/(1 + delta), the derived predictions and the two exact limits."""

from decimal import Decimal, localcontext

import numpy as np
import pytest
from scipy import integrate, stats

from openmm_chain import theory
from openmm_chain.chain import sample_prestrain


def _psi_50_digits(d: float) -> float:
    """ln((1+d)/(1-d)) / (2d) in 60-digit decimal arithmetic from the exact binary value of
    d (no mpmath needed; at d = 1e-8 the logarithm keeps ~50 significant digits)."""
    with localcontext() as ctx:
        ctx.prec = 60
        x = Decimal(d)
        return float(((1 + x) / (1 - x)).ln() / (2 * x))


def _psi_series_50_digits(d: float) -> float:
    """artanh(d)/d = sum_k d^(2k)/(2k+1) in 60-digit arithmetic (for d not close to 1)."""
    with localcontext() as ctx:
        ctx.prec = 60
        x2 = Decimal(d) ** 2
        term, total, k = Decimal(1), Decimal(0), 0
        while term > Decimal(10) ** -58:
            total += term / (2 * k + 1)
            term *= x2
            k += 1
        return float(total)


def test_psi_closed_form_at_09():
    # ln((1+d)/(1-d)) / (2d) = ln(19)/1.8
    assert theory.psi(0.9) == pytest.approx(np.log(19.0) / 1.8, rel=1e-15)
    assert theory.psi(0.9) == pytest.approx(1.6357994328702446, rel=1e-15)


@pytest.mark.parametrize("d", [1e-8, 1e-5, 9.99e-5, 1e-4, 1.0001e-4, 1e-3, 0.01, 0.1, 0.3,
                               0.5, 0.9, 0.99, 0.999999])
def test_psi_against_high_precision(d):
    # within 4 ulp of the correctly rounded value, on both sides of the series switch
    assert theory.psi(d) == pytest.approx(_psi_50_digits(d), rel=4 * np.finfo(float).eps)
    if d < 0.95:  # two independent 50-digit references agree
        assert _psi_series_50_digits(d) == _psi_50_digits(d)


def test_psi_series_near_zero():
    d = 1e-5
    assert theory.psi(d) == pytest.approx(1.0 + d**2 / 3 + d**4 / 5, rel=1e-16)
    assert theory.psi(0.0) == 1.0
    # monotone and continuous across the switch at 1e-4: steps are ~ (2/3) d dd
    d = np.array([1e-4 * (1 - 1e-9), 1e-4, 1e-4 * (1 + 1e-9)])
    values = theory.psi(d)
    assert np.all(np.diff(values) >= 0)
    assert np.max(np.abs(np.diff(values))) < 1e-15


def test_psi_is_vectorised():
    d = np.array([0.0, 0.1, 0.5, 0.9])
    np.testing.assert_allclose(theory.psi(d), [theory.psi(float(v)) for v in d], rtol=1e-16)
    assert isinstance(theory.psi(0.5), float)


@pytest.mark.parametrize("dmax", [0.01, 0.3, 0.9])
def test_psi_is_mean_inverse_prestrain(dmax):
    # psi = E[1/(1+delta)] for delta ~ U[-dmax, dmax], by adaptive quadrature...
    by_quad, _ = integrate.quad(lambda d: 1.0 / (1.0 + d) / (2 * dmax), -dmax, dmax,
                                epsabs=0, epsrel=1e-13)
    assert theory.psi(dmax) == pytest.approx(by_quad, rel=1e-12)
    # ... by psi_of with the uniform density (not normalised on purpose)
    assert theory.psi_of(lambda d: 3.0, bounds=(-dmax, dmax)) == pytest.approx(
        theory.psi(dmax), rel=1e-12)


def test_psi_of_samples():
    s = np.array([-0.5, 0.0, 1.0])
    assert theory.psi_of(samples=s) == pytest.approx((2.0 + 1.0 + 0.5) / 3, rel=1e-15)
    # a large uniform sample: within 4 standard errors of psi
    m, dmax = 100000, 0.9
    d = sample_prestrain(m, dmax, rng=1)
    se = np.std(1 / (1 + d)) / np.sqrt(m)
    assert abs(theory.psi_of(samples=d) - theory.psi(dmax)) < 4 * se


def test_psi_of_truncnorm_density_matches_sampler():
    dmax, sigma = 0.8, 0.3
    law = stats.truncnorm(-dmax / sigma, dmax / sigma, scale=sigma)
    by_pdf = theory.psi_of(law.pdf, bounds=(-dmax, dmax))
    m = 100000
    d = sample_prestrain(m, dmax, "truncnorm", sigma=sigma, rng=2)
    se = np.std(1 / (1 + d)) / np.sqrt(m)
    assert abs(theory.psi_of(samples=d) - by_pdf) < 4 * se
    # a narrower law shrinks less than the uniform one of the same bound
    assert 1.0 < by_pdf < theory.psi(dmax)


@pytest.mark.parametrize("dmax", [1e-6, 0.2, 0.9])
def test_expected_ratio_and_delta_rg2(dmax):
    p = theory.psi(dmax)
    assert theory.expected_ratio(dmax) == pytest.approx(1.0 / p, rel=1e-15)
    assert theory.expected_delta_rg2(dmax) == pytest.approx(1.0 / p**2 - 1.0, rel=1e-14,
                                                            abs=1e-16)
    # Rg scales as the positions: 1 + dRg2 = ratio^2
    assert 1.0 + theory.expected_delta_rg2(dmax) == pytest.approx(
        theory.expected_ratio(dmax) ** 2, rel=1e-14)
    assert theory.expected_delta_rg2(dmax) < 0  # the network shrinks


def test_expected_delta_rg2_at_09():
    assert theory.expected_delta_rg2(0.9) == pytest.approx(1.8**2 / np.log(19.0) ** 2 - 1,
                                                           rel=1e-14)
    assert theory.expected_delta_rg2(0.9) == pytest.approx(-0.626286, abs=1e-6)


@pytest.mark.parametrize("dmax", [1.0, 1.5, -0.1, float("nan"), float("inf")])
def test_bad_dmax(dmax):
    for f in (theory.psi, theory.expected_ratio, theory.expected_delta_rg2):
        with pytest.raises(ValueError, match=r"dmax: expected values in \[0, 1\)"):
            f(dmax)
    with pytest.raises(ValueError, match="dmax"):
        theory.psi(np.array([0.5, dmax]))


def test_psi_of_bad_input():
    with pytest.raises(TypeError, match="psi_of: expected a pdf or samples"):
        theory.psi_of()
    with pytest.raises(ValueError, match=r"samples: expected prestrains > -1"):
        theory.psi_of(samples=[0.0, -1.0])
    with pytest.raises(ValueError, match=r"samples: expected a non-empty array"):
        theory.psi_of(samples=[])
    with pytest.raises(ValueError, match=r"samples: expected a non-empty array of finite"):
        theory.psi_of(samples=[0.0, np.nan])
    with pytest.raises(ValueError, match=r"bounds\[0\]"):
        theory.psi_of(lambda d: 1.0, bounds=(-1.0, 0.5))
    with pytest.raises(ValueError, match=r"bounds\[1\]"):
        theory.psi_of(lambda d: 1.0, bounds=(0.5, 0.5))


def test_parallel_ratio_is_harmonic_mean():
    # 1/(1+d) = 2 and 2/3: mean 4/3, ratio 3/4
    assert theory.parallel_ratio([-0.5, 0.5]) == pytest.approx(0.75, rel=1e-15)
    rng = np.random.default_rng(3)
    d = rng.uniform(-0.9, 0.9, 50)
    assert theory.parallel_ratio(d) == pytest.approx(stats.hmean(1.0 + d), rel=1e-14)
    assert theory.parallel_ratio([0.3]) == pytest.approx(1.3)
    # the mean of many parallel springs approaches 1/psi (the theory's exact limit)
    d = sample_prestrain(200000, 0.9, rng=4)
    assert theory.parallel_ratio(d) == pytest.approx(theory.expected_ratio(0.9), rel=3e-3)


def test_series_ratio():
    assert theory.series_ratio([-0.5, 0.5]) == 1.0
    assert theory.series_ratio([0.1, 0.3]) == pytest.approx(1.2)
    # no mean shrinkage in series: E[1 + delta] = 1
    d = sample_prestrain(100000, 0.9, rng=5)
    assert abs(theory.series_ratio(d) - 1.0) < 4 * np.std(d) / np.sqrt(d.size)
    # harmonic mean <= arithmetic mean: parallel springs shrink, series do not
    assert theory.parallel_ratio(d) < theory.series_ratio(d)


def test_psi_for_law_truncnorm_matches_the_sampler():
    """psi of the truncated normal by quadrature = mean of 1/(1+delta) over its samples."""
    from openmm_chain.chain import sample_prestrain
    from openmm_chain.theory import psi_for_law

    delta = sample_prestrain(400_000, 0.9, "truncnorm", sigma=0.4, rng=3)
    mc = np.mean(1.0 / (1.0 + delta))
    se = np.std(1.0 / (1.0 + delta)) / np.sqrt(delta.size)
    assert abs(psi_for_law(0.9, "truncnorm", 0.4) - mc) < 4 * se
    assert psi_for_law(0.9) == theory.psi(0.9)
    with pytest.raises(ValueError, match="law: expected 'uniform' or 'truncnorm'"):
        psi_for_law(0.5, "lognormal")
