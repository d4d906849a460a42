"""The exact equilibrium against a minimiser that shares nothing with the package.

The energy (springs + shifted-force repulsion on every pair closer than the cutoff) is
written out again here from the model's definition, on the chain's inputs only (x0, links,
rest lengths, gamma, eps, cutoff), and minimised in gap coordinates: scipy's L-BFGS-B in
log-gap coordinates ``g = exp(y)`` (every gap stays positive, so the order holds by
construction), then Newton's method in the gaps with the dense Hessian (the energy is
convex in the ordered region, so the minimum is unique up to a translation). No function
of ``openmm_chain.reference``, ``potentials`` or ``newton`` is used. The dRg^2 it finds
must equal the package's pinned values and its exact solver's result, and the positions
must agree.
"""

import numpy as np
import pytest
from scipy import optimize

from openmm_chain.chain import make_chain
from openmm_chain.networks import make_network

#: The same chains and numbers as the pinned regressions of the reference solver.
PINNED = {
    "ws60": -0.5727391188222917,  # WS N = 60, k = 6, p = 0.7, rng 11; dmax 0.9, rng 12
    "sf80": -0.03059199791948808,  # SF N = 80, exponent 2.5, rng 5; dmax 0.3, rng 6
}


def _chains():
    return {
        "ws60": make_chain(make_network("ws", 60, k=6, p=0.7, rng=11), 0.9, rng=12),
        "sf80": make_chain(make_network("sf", 80, exponent=2.5, rng=5), 0.3, rng=6),
    }


class Energy:
    """E(x) of an ordered 1D chain, its gradient and dense Hessian (x increasing)."""

    def __init__(self, chain):
        self.n = chain.n
        self.i, self.j = chain.edges[:, 0], chain.edges[:, 1]
        self.l = chain.l0 * (1.0 + chain.delta)  # prestrained rest lengths
        self.k = chain.gamma / self.l
        self.eps, self.rc = chain.eps, chain.cutoff
        self.pi, self.pj = np.triu_indices(self.n, 1)  # every pair: the repulsion

    def _pairs(self, x):
        r = x[self.pj] - x[self.pi]
        near = r < self.rc
        return self.pi[near], self.pj[near], r[near]

    def value(self, x):
        s = x[self.j] - x[self.i] - self.l
        pi, pj, r = self._pairs(x)
        rc = self.rc
        rep = self.eps * (0.5 / r**2 - 0.5 / rc**2 + (r - rc) / rc**3)
        return 0.5 * np.sum(self.k * s**2) + np.sum(rep)

    def grad(self, x):
        n = self.n
        f = self.k * (x[self.j] - x[self.i] - self.l)  # dU/dr of each spring
        pi, pj, r = self._pairs(x)
        d = self.eps * (-1.0 / r**3 + 1.0 / self.rc**3)  # dU/dr of each near pair
        return (np.bincount(self.j, f, n) - np.bincount(self.i, f, n)
                + np.bincount(pj, d, n) - np.bincount(pi, d, n))

    def hess(self, x):
        h = np.zeros((self.n, self.n))
        pi, pj, r = self._pairs(x)
        for a, b, c in ((self.i, self.j, self.k), (pi, pj, 3.0 * self.eps / r**4)):
            np.add.at(h, (a, a), c)
            np.add.at(h, (b, b), c)
            np.add.at(h, (a, b), -c)
            np.add.at(h, (b, a), -c)
        return h


def _positions(first, gaps):
    return np.concatenate([[first], first + np.cumsum(gaps)])


def independent_equilibrium(chain):
    """(positions, max |force|): L-BFGS-B in log gaps, then Newton in the gaps."""
    from threadpoolctl import threadpool_limits

    # One BLAS thread: L-BFGS-B's small dense updates ran 30x slower in wall time with a
    # threaded BLAS on a loaded 2-core machine (0.2-0.4 s per chain single-threaded).
    with threadpool_limits(1):
        return _minimise(chain)


def _minimise(chain):
    e = Energy(chain)
    first = chain.x0[0]  # the energy is translation invariant: fix the first mass
    T = np.tril(np.ones((e.n, e.n - 1)), -1)  # dx/dgaps

    def f_y(y):
        g = np.exp(y)
        x = _positions(first, g)
        return e.value(x), (T.T @ e.grad(x)) * g

    y0 = np.log(np.diff(chain.x0))
    res = optimize.minimize(f_y, y0, jac=True, method="L-BFGS-B",
                            options={"maxiter": 20000, "maxfun": 40000, "ftol": 0.0,
                                     "gtol": 1e-10, "maxcor": 30})
    gaps = np.exp(res.x)
    for _ in range(100):  # Newton in the gaps: quadratic convergence near the minimum
        x = _positions(first, gaps)
        grad = T.T @ e.grad(x)
        if np.max(np.abs(e.grad(x))) < 1e-12 * chain.gamma:
            break
        step = np.linalg.solve(T.T @ e.hess(x) @ T, -grad)
        t, e0 = 1.0, e.value(x)
        while np.any(gaps + t * step <= 0) or e.value(_positions(first, gaps + t * step)) > e0:
            t *= 0.5  # keep every gap positive and the energy from rising
            if t < 1e-12:
                break
        gaps = gaps + t * step
    x = _positions(first, gaps)
    return x, float(np.max(np.abs(e.grad(x))))


def _delta_rg2(x0, x):
    return np.var(x) / np.var(x0) - 1.0


@pytest.mark.parametrize("name", sorted(PINNED))
def test_independent_minimiser_reproduces_the_pinned_equilibria(name):
    from openmm_chain.relax import exact_equilibrium

    chain = _chains()[name]
    x, fmax = independent_equilibrium(chain)
    assert fmax < 1e-10 * chain.gamma  # converged in its own right
    assert np.all(np.diff(x) > 0)
    d = _delta_rg2(chain.x0, x)
    # The pinned values are met to round-off (measured 1e-16 and 4e-15); 1e-13 leaves
    # room for the order of summation elsewhere.
    assert abs(d - PINNED[name]) < 1e-13
    # The reference engine stops at max|F| <= 1e-10 gamma <degree>, not at round-off:
    # measured 8e-14 (ws60) and 4e-16 (sf80) in dRg^2, positions 7e-11 and 3e-13 of the
    # spacing after removing the translation (the package recentres).
    state = exact_equilibrium(chain)
    assert abs(d - state.delta_rg2) < 1e-12
    shift = np.mean(state.x - x)
    assert np.max(np.abs(state.x - x - shift)) < 1e-9 * np.mean(np.diff(chain.x0))


def test_independent_energy_is_the_model():
    # the energy written here against hand values: one spring, one near pair
    chain = make_chain(make_network("nn", 2), 0.5, rng=0)
    e = Energy(chain)
    x = np.array([0.0, 3.0])  # r = 3 < cutoff: the repulsion acts
    rest, k = e.l[0], e.k[0]
    rc = chain.cutoff  # half the initial spacing: 10 here
    rep = chain.eps * (0.5 / 9 - 0.5 / rc**2 + (3 - rc) / rc**3)
    assert e.value(x) == pytest.approx(0.5 * k * (3 - rest) ** 2 + rep, rel=1e-14)
    num = [(e.value(x + h) - e.value(x - h)) / 2e-6 for h in np.eye(2) * 1e-6]
    np.testing.assert_allclose(e.grad(x), num, rtol=1e-7)
    assert e.hess(x)[0, 0] == pytest.approx(k + 3 * chain.eps / 81, rel=1e-14)
