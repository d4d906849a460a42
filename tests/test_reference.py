"""The reference solver is the ground truth: these tests prove it exact.

* delta = 0 returns x0 (the sign convention of B: K = D - W);
* the residual of the exact solver is at its stated tolerance (1e-10 of gamma <degree>);
* the two exact limits: a tree relaxes every spring to its rest length (no mean
  shrinkage), springs in parallel give the harmonic mean of their rest lengths;
* linear and Newton solvers agree when no contact forms;
* property tests: the equilibrium is ordered, balanced and a minimum;
* seeds reproduce results bit for bit; a few seeded numbers are pinned.
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, reject, settings
from hypothesis import strategies as st

from openmm_chain import newton as N
from openmm_chain import reference as R
from openmm_chain import theory
from openmm_chain.chain import Chain, initial_positions, make_chain
from openmm_chain.errors import ConvergenceError
from openmm_chain.networks import make_network, nearest_neighbour, validate_graph
from openmm_chain.observables import delta_rg2, is_ordered, min_gap
from openmm_chain.potentials import default_guard_gap, energy_and_forces, pairs_within
from openmm_chain.relax import exact_equilibrium, relax

NETWORKS = {"ws": {"k": 6, "p": 0.7}, "sf": {"exponent": 2.5}, "eh": {"hubs": 3, "p": 0.2}}

#: The solver's target: max force <= 1e-10 of the force scale gamma * <degree> (issue 2).
RTOL_FORCE = 1.0e-10


def force_scale(chain):
    """gamma * mean degree (kJ/mol/nm): the force one unit of strain puts on a mass."""
    return chain.gamma * 2.0 * chain.m / chain.n


def check_equilibrium(chain, state):
    """Everything a converged exact state must satisfy, recomputed independently."""
    assert state.converged, (state.max_force, state.force_tolerance, state.iterations)
    assert state.ordered and is_ordered(state.x)
    assert state.engine == "reference"
    energy, forces = energy_and_forces(chain, state.x, guard_gap=False)
    fmax = float(np.max(np.abs(forces)))
    assert state.max_force == pytest.approx(fmax, rel=1e-6, abs=1e-15)
    assert fmax <= state.force_tolerance
    assert state.energy == pytest.approx(energy, rel=1e-12)
    # the order guard is idle at the solution, so the guard cannot have moved it
    assert state.min_gap == min_gap(state.x) > default_guard_gap(chain.spacing)
    assert state.delta_rg2 == pytest.approx(delta_rg2(chain.x0, state.x), rel=1e-14)
    assert state.contacts == pairs_within(state.x, chain.cutoff)[0].size
    # equal masses and pairwise forces: the centre of mass stays where it was
    assert abs(state.x.mean() - chain.x0.mean()) <= 1e-12 * np.max(np.abs(chain.x0))


def zero_prestrain(graph):
    n = graph.number_of_nodes()
    edges = validate_graph(graph)
    return Chain.from_edges(initial_positions(n), edges, np.zeros(edges.shape[0]))


@pytest.fixture(scope="module")
def big_states():
    """N = 2000 networks of the three kinds at dmax = 0.9, solved once for the module."""
    out = {}
    for name, params in NETWORKS.items():
        chain = make_chain(make_network(name, 2000, rng=101, **params), 0.9, rng=1)
        out[name] = chain, exact_equilibrium(chain, linear=True)
    return out


# ---------------------------------------------------------------------------------------
# (1) delta = 0: x0 is the equilibrium (sign convention of B)
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["ws", "sf", "eh", "nn"])
@pytest.mark.parametrize("n", [50, 2000])
def test_zero_prestrain_returns_x0(name, n):
    chain = zero_prestrain(make_network(name, n, rng=4, **NETWORKS.get(name, {})))
    scale = np.max(np.abs(chain.x0))
    # K x0 = b exactly: each spring pulls its right end by +gamma, its left by -gamma
    residual = N.spring_laplacian(chain) @ chain.x0 - N.spring_rhs(chain)
    assert np.max(np.abs(residual)) <= 1e-12 * force_scale(chain) * scale / chain.spacing
    x_lin, ordered = R.linear_equilibrium(chain)
    assert ordered
    assert np.max(np.abs(x_lin - chain.x0)) <= 1e-9 * scale
    state = exact_equilibrium(chain)
    assert state.converged and state.energy == pytest.approx(0.0, abs=1e-18)
    assert np.max(np.abs(state.x - chain.x0)) <= 1e-9 * scale
    assert state.delta_rg2 == pytest.approx(0.0, abs=1e-12)


def test_spring_rhs_sign_by_hand():
    # one spring (0, 1), rest length 11 (delta 0.1), gamma 2: b = (-gamma, +gamma)
    chain = Chain.from_edges([0.0, 10.0], [[0, 1]], [0.1], gamma=2.0)
    np.testing.assert_allclose(N.spring_rhs(chain), [-2.0, 2.0], rtol=1e-15)
    K = N.spring_laplacian(chain).toarray()
    np.testing.assert_allclose(K, 2.0 / 11.0 * np.array([[1.0, -1.0], [-1.0, 1.0]]))
    # K x = b with x1 - x0 = 11: the spring at its rest length
    x, _ = R.linear_equilibrium(chain)
    assert x[1] - x[0] == pytest.approx(11.0, rel=1e-14)
    assert x.mean() == pytest.approx(5.0, rel=1e-14)


def test_spring_laplacian_is_a_laplacian(ws_chain):
    K = N.spring_laplacian(ws_chain)
    np.testing.assert_allclose(K.sum(axis=1), 0.0, atol=1e-15)
    assert (K - K.T).count_nonzero() == 0
    assert np.linalg.eigvalsh(K.toarray())[0] > -1e-14


def test_hessian_is_jacobian_of_minus_forces(ws_chain):
    state = exact_equilibrium(ws_chain)
    assert state.contacts > 10
    x = state.x
    H = N.hessian(ws_chain, x).toarray()
    h = 1e-6
    J = np.empty_like(H)
    for a in range(x.size):
        xp, xm = x.copy(), x.copy()
        xp[a] += h
        xm[a] -= h
        J[:, a] = -(energy_and_forces(ws_chain, xp, guard_gap=False)[1]
                    - energy_and_forces(ws_chain, xm, guard_gap=False)[1]) / (2 * h)
    # central differences of the forces: error ~ h^2 U'''' ~ 1e-9 of the contact curvature
    np.testing.assert_allclose(J, H, rtol=1e-5, atol=1e-6 * np.max(np.abs(H)))


# ---------------------------------------------------------------------------------------
# (2) the exact solver's residual
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(NETWORKS))
def test_exact_residual_n2000(big_states, name):
    chain, state = big_states[name]
    check_equilibrium(chain, state)
    assert state.contacts > 0  # at dmax = 0.9 the repulsion decides
    assert not state.info["linear_ordered"]  # the linear solution swaps masses


def test_exact_residual_small(small_chains):
    for key, chain in small_chains.items():
        state = exact_equilibrium(chain)
        check_equilibrium(chain, state)
        assert state.force_tolerance <= RTOL_FORCE * force_scale(chain) * (1 + 1e-12), key


@pytest.mark.parametrize("name", NETWORKS)
def test_force_tolerance_is_1e10_of_force_scale(big_states, name):
    chain, state = big_states[name]
    assert state.force_tolerance <= RTOL_FORCE * force_scale(chain) * (1 + 1e-12)


def test_exact_independent_of_start(ws_chain):
    """The ordered equilibrium is unique (convex energy): three ordered starts agree."""
    a = exact_equilibrium(ws_chain)
    b = exact_equilibrium(ws_chain, x_init=ws_chain.x0 / theory.psi(0.9))
    rng = np.random.default_rng(0)
    start = np.sort(0.5 * ws_chain.x0 + rng.uniform(-2, 2, ws_chain.n))
    c = exact_equilibrium(ws_chain, x_init=start)
    for s in (a, b, c):
        check_equilibrium(ws_chain, s)
    scale = np.max(np.abs(ws_chain.x0))
    np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(c.x, a.x, rtol=0, atol=1e-9 * scale)


def test_relax_reference_engine(ws_chain):
    state = relax(ws_chain, engine="reference")
    np.testing.assert_array_equal(state.x, exact_equilibrium(ws_chain).x)
    with pytest.raises(ValueError, match="engine: expected one of"):
        relax(ws_chain, engine="lammps")


def test_exact_bad_input(ws_chain):
    with pytest.raises(ValueError, match=r"x_init: expected shape \(60,\)"):
        exact_equilibrium(ws_chain, x_init=np.zeros(3))
    swapped = ws_chain.x0.copy()
    swapped[[3, 4]] = swapped[[4, 3]]
    with pytest.raises(ValueError, match=r"x_init: expected ordered positions"):
        exact_equilibrium(ws_chain, x_init=swapped)
    with pytest.raises(ValueError, match=r"tolerance: expected a number in \(0, inf\)"):
        exact_equilibrium(ws_chain, tolerance=0.0)
    with pytest.raises(ValueError, match=r"max_iterations: expected an integer >= 1"):
        exact_equilibrium(ws_chain, max_iterations=0)
    with pytest.raises(TypeError, match=r"max_iterations: expected an integer"):
        exact_equilibrium(ws_chain, max_iterations=2.5)
    with pytest.raises(TypeError, match=r"unexpected keyword argument 'rtol'"):
        exact_equilibrium(ws_chain, rtol=1e-10)


def test_non_convergence_is_reported(ws_chain):
    state = exact_equilibrium(ws_chain, max_iterations=1)
    assert not state.converged and state.max_force > state.force_tolerance
    assert state.failure.startswith("max force") and "after 1 iterations" in state.failure
    with pytest.raises(ConvergenceError, match=r"try max_iterations=2"):
        exact_equilibrium(ws_chain, max_iterations=1, raise_on_failure=True)


# ---------------------------------------------------------------------------------------
# (3) the tree: springs in series relax to their rest lengths, no mean shrinkage
# ---------------------------------------------------------------------------------------


def test_tree_has_no_mean_shrinkage():
    graph = nearest_neighbour(50)
    values = []
    for seed in range(30):
        chain = make_chain(graph, 0.3, rng=seed)
        # precondition: every rest length >= 0.7 * 10.2 > rc = 5.1, so no contact can form
        assert chain.rest_length.min() > chain.cutoff
        state = exact_equilibrium(chain)
        check_equilibrium(chain, state)
        assert state.contacts == 0
        np.testing.assert_allclose(np.diff(state.x), chain.rest_length, rtol=1e-12)
        length = state.x[-1] - state.x[0]
        assert length / (chain.x0[-1] - chain.x0[0]) == pytest.approx(
            theory.series_ratio(chain.delta), rel=1e-12)
        values.append(state.delta_rg2)
    values = np.array(values)
    mean, se = values.mean(), values.std(ddof=1) / np.sqrt(values.size)
    # E[dRg2] of a random walk of independent gaps is O(var(delta)/n) ~ 1e-3, << 3 SE
    assert abs(mean) < 3 * se, (mean, se)
    # and far from the theory's prediction for this dmax
    assert abs(mean - theory.expected_delta_rg2(0.3)) > 3 * se


# ---------------------------------------------------------------------------------------
# (4) springs in parallel: the harmonic mean, exactly
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("springs", [1, 2, 7, 100, 1000])
@pytest.mark.parametrize("seed", [0, 1])
def test_parallel_springs_harmonic_mean(springs, seed):
    dmax = 0.4  # rest lengths >= 6 nm and so is their harmonic mean: beyond rc = 5
    delta = np.random.default_rng(seed).uniform(-dmax, dmax, springs)
    chain = Chain.from_edges([0.0, 10.0], np.tile([0, 1], (springs, 1)), delta)
    expected = theory.parallel_ratio(delta) * 10.0
    assert expected > chain.cutoff
    state = exact_equilibrium(chain)
    check_equilibrium(chain, state)
    assert state.contacts == 0
    assert state.x[1] - state.x[0] == pytest.approx(expected, rel=1e-12)
    x_lin, ordered = R.linear_equilibrium(chain)
    assert ordered and x_lin[1] - x_lin[0] == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(state.x.mean(), 5.0, rtol=1e-15)


# ---------------------------------------------------------------------------------------
# (5) linear and Newton agree without contacts
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("n, p, seed", [(100, 0.1, 5), (500, 0.1, 5), (2000, 0.0, 5)])
def test_linear_and_newton_agree_without_contacts(n, p, seed):
    chain = make_chain(make_network("ws", n, k=6, p=p, rng=seed), 0.05, rng=seed + 1)
    x_lin, ordered = R.linear_equilibrium(chain)
    # precondition: the springs-only solution is ordered and no gap is inside the cutoff,
    # so the repulsion is zero there and it is also the solution of the full model
    assert ordered and min_gap(x_lin) > chain.cutoff
    residual = N.spring_laplacian(chain) @ x_lin - N.spring_rhs(chain)
    assert np.max(np.abs(residual)) <= RTOL_FORCE * force_scale(chain)
    state = exact_equilibrium(chain, linear=True)
    check_equilibrium(chain, state)
    assert state.contacts == 0 and state.info["linear_ordered"]
    np.testing.assert_allclose(state.x, x_lin, rtol=0, atol=1e-9 * np.max(np.abs(chain.x0)))
    assert state.info["linear_delta_rg2"] == pytest.approx(state.delta_rg2, rel=1e-9)
    assert state.delta_rg2 == pytest.approx(delta_rg2(chain.x0, x_lin), rel=1e-9)


# ---------------------------------------------------------------------------------------
# (6) seeds reproduce results bit for bit
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(NETWORKS))
def test_seeds_reproduce_bit_for_bit(name):
    def run():
        chain = make_chain(make_network(name, 120, rng=31, **NETWORKS[name]), 0.9, rng=32)
        return chain, exact_equilibrium(chain), R.linear_equilibrium(chain)[0]

    (c1, s1, l1), (c2, s2, l2) = run(), run()
    assert c1.delta.tobytes() == c2.delta.tobytes()
    assert s1.x.tobytes() == s2.x.tobytes()
    assert (s1.energy, s1.delta_rg2, s1.iterations) == (s2.energy, s2.delta_rg2, s2.iterations)
    assert l1.tobytes() == l2.tobytes()


# ---------------------------------------------------------------------------------------
# (7) property tests over random small networks
# ---------------------------------------------------------------------------------------


def _assert_is_minimum(chain, state, seed, trials=20):
    """No random ordered perturbation lowers the energy (up to round-off of E)."""
    x = state.x
    e0 = energy_and_forces(chain, x, guard_gap=False)[0]
    rng = np.random.default_rng(seed)
    half_gap = 0.4 * min_gap(x)  # |dx_i| < gap/2 keeps every pair in order
    for _ in range(trials):
        size = half_gap * 10.0 ** rng.uniform(-6, 0)
        dx = size * rng.uniform(-1, 1, x.size)
        if rng.random() < 0.3:  # move a single mass
            dx = np.where(np.arange(x.size) == rng.integers(x.size), dx, 0.0)
        assert is_ordered(x + dx)
        e = energy_and_forces(chain, x + dx, guard_gap=False)[0]
        assert e >= e0 - 1e-9 * abs(e0), (e, e0, size)


def _property_checks(chain, seed):
    state = exact_equilibrium(chain)
    check_equilibrium(chain, state)
    assert state.max_force <= state.force_tolerance
    assert state.force_tolerance <= RTOL_FORCE * force_scale(chain) * (1 + 1e-12)
    _assert_is_minimum(chain, state, seed)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(8, 40),
    k=st.sampled_from([2, 4, 6]),
    p=st.floats(0.0, 1.0),
    dmax=st.floats(0.05, 0.9),
    seed=st.integers(0, 2**32 - 1),
)
def test_exact_equilibrium_properties_ws(n, k, p, dmax, seed):
    try:
        graph = make_network("ws", n, k=k, p=p, rng=seed)
    except ValueError:  # no connected sample (k = 2, large p): not a case of the model
        reject()
    _property_checks(make_chain(graph, dmax, rng=seed + 1), seed)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    name=st.sampled_from(["sf", "eh", "nn"]),
    n=st.integers(12, 40),
    dmax=st.floats(0.05, 0.9),
    prestrain=st.sampled_from(["uniform", "truncnorm"]),
    seed=st.integers(0, 2**32 - 1),
)
def test_exact_equilibrium_properties_other_networks(name, n, dmax, prestrain, seed):
    params = {"sf": {"exponent": 2.5}, "eh": {"hubs": 2, "p": 0.2}, "nn": {}}[name]
    try:
        graph = make_network(name, n, rng=seed, **params)
    except ValueError:
        reject()
    _property_checks(make_chain(graph, dmax, prestrain=prestrain, rng=seed + 1), seed)


# ---------------------------------------------------------------------------------------
# (9) physics: the paper's claim at N = 2000 (slow)
# ---------------------------------------------------------------------------------------


@pytest.mark.slow
def test_paper_watts_strogatz_n2000_dmax09():
    """Same trials as ``openmm-chain relax --network ws --n 2000 --k 6 --p 0.7 --dmax 0.9
    --seed 1 --trials 6``: each trial's network and prestrain from its own child seed."""
    values = []
    for child in np.random.SeedSequence(1).spawn(6):
        net_seed, strain_seed = child.spawn(2)
        chain = make_chain(make_network("ws", 2000, k=6, p=0.7, rng=net_seed), 0.9,
                           rng=strain_seed)
        state = exact_equilibrium(chain)
        check_equilibrium(chain, state)
        values.append(state.delta_rg2)
    values = np.array(values)
    mean, se = values.mean(), values.std(ddof=1) / np.sqrt(values.size)
    expected = theory.expected_delta_rg2(0.9)
    print(f"\nN=2000 WS k=6 p=0.7 dmax=0.9, 6 trials: dRg2 = {mean:.5f} +- {se:.5f} (SE); "
          f"theory {expected:.5f}; deviation {(mean - expected) / abs(expected):+.2%}; "
          f"trials {np.array2string(values, precision=5)}")
    assert abs(mean - expected) <= 3 * se + 0.03 * abs(expected)


# ---------------------------------------------------------------------------------------
# (10) pinned seeded numbers (the equilibrium is unique: any correct solver gives these)
# ---------------------------------------------------------------------------------------


def test_pinned_ws_chain(ws_chain):
    state = exact_equilibrium(ws_chain)
    assert state.delta_rg2 == pytest.approx(PINNED["ws60"], rel=1e-9, abs=1e-12)


def test_pinned_sf_chain(small_chains):
    state = exact_equilibrium(small_chains["sf", 0.3])
    assert state.delta_rg2 == pytest.approx(PINNED["sf80"], rel=1e-9, abs=1e-12)


PINNED = {
    "ws60": -0.5727391188222917,  # ws_chain: WS N = 60, k = 6, p = 0.7, rng 11; dmax 0.9, rng 12
    "sf80": -0.03059199791948808,  # small_chains["sf", 0.3]: SF N = 80, exponent 2.5, rng 5; rng 6
}
