"""Every energy law: hand values, smoothness, finite differences, and OpenMM's evaluation
of the expression strings that encode the same laws."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from openmm_chain import potentials as P
from openmm_chain.chain import Chain

# ---------------------------------------------------------------------------------------
# hand-computed values
# ---------------------------------------------------------------------------------------


def test_spring_hand_values():
    # gamma = 2, rest length 10: stretched to 12 and compressed to 8 by the same 2 nm.
    # U = gamma/(2 l) (r - l)^2 = 2/20 * 4 = 0.4; dU/dr = gamma (r - l)/l = +-0.4.
    assert P.spring_energy(12.0, 10.0, 2.0) == pytest.approx(0.4, rel=1e-15)
    assert P.spring_energy(8.0, 10.0, 2.0) == pytest.approx(0.4, rel=1e-15)
    assert P.spring_derivative(12.0, 10.0, 2.0) == pytest.approx(0.4, rel=1e-15)
    assert P.spring_derivative(8.0, 10.0, 2.0) == pytest.approx(-0.4, rel=1e-15)
    assert P.spring_energy(10.0, 10.0, 2.0) == 0.0
    assert P.spring_derivative(10.0, 10.0, 2.0) == 0.0


def test_repulsion_hand_values_at_half_cutoff():
    eps, rc, r = 2.0, 5.0, 2.5
    # U = eps (1/(2 r^2) - 1/(2 rc^2) + (r - rc)/rc^3)
    #   = 2 (1/12.5 - 1/50 - 2.5/125) = 2 (0.08 - 0.02 - 0.02) = 0.08
    assert float(P.repulsion_energy(r, eps, rc)) == pytest.approx(0.08, rel=1e-14)
    # dU/dr = -eps (1/r^3 - 1/rc^3) = -2 (1/15.625 - 1/125) = -2 (0.064 - 0.008) = -0.112
    assert float(P.repulsion_derivative(r, eps, rc)) == pytest.approx(-0.112, rel=1e-14)
    # d2U/dr2 = 3 eps / r^4 = 6 / 39.0625 = 0.1536
    assert float(P.repulsion_curvature(r, eps, rc)) == pytest.approx(0.1536, rel=1e-14)
    # the force -dU/dr = eps/r^3 - eps/rc^3 pushes apart
    assert -float(P.repulsion_derivative(r, eps, rc)) > 0


def test_repulsion_zero_beyond_cutoff():
    r = np.array([5.0, 5.0 + 1e-12, 6.0, 1e3])
    for law in (P.repulsion_energy, P.repulsion_derivative, P.repulsion_curvature):
        np.testing.assert_array_equal(law(r, 2.0, 5.0), 0.0)


def test_guard_hand_values():
    k, g0 = 1.0e6, 0.01
    # g = 0.005 < g0: U = k/2 (g0 - g)^2 = 5e5 * 2.5e-5 = 12.5; dU/dg = -k (g0 - g) = -5000
    assert float(P.guard_energy(0.005, k, g0)) == pytest.approx(12.5, rel=1e-12)
    assert float(P.guard_derivative(0.005, k, g0)) == pytest.approx(-5000.0, rel=1e-12)
    # a swap (g < 0) costs more: g = -1: U = 5e5 * 1.01^2
    assert float(P.guard_energy(-1.0, k, g0)) == pytest.approx(5e5 * 1.01**2, rel=1e-12)
    for g in (0.01, 0.02, 10.0):
        assert float(P.guard_energy(g, k, g0)) == 0.0
        assert float(P.guard_derivative(g, k, g0)) == 0.0


def test_default_guard_gap_is_far_below_contact_gaps(ws_chain):
    # 1e-3 of the spacing: 0.01 nm for the paper's spacing 10, contact gaps are ~0.35 nm
    assert P.default_guard_gap(10.0) == pytest.approx(0.01)
    assert P.contact_gap(ws_chain) == pytest.approx(0.347, abs=2e-3)
    # the paper's parameters: the spacing rule decides, the guard gap is unchanged
    assert P.resolve_guard_gap(ws_chain) == 1e-3 * ws_chain.spacing
    assert P.resolve_guard_gap(ws_chain, False) is None
    assert P.resolve_guard_gap(ws_chain, 0.5) == 0.5
    with pytest.raises(ValueError, match=r"guard_gap: expected a number in \(0, inf\)"):
        P.resolve_guard_gap(ws_chain, 0.0)


@pytest.mark.parametrize("kwargs", [{"gamma": 1e6}, {"eps": 1e-6}, {"cutoff": 1e-3}])
def test_guard_gap_follows_the_contact_gaps(kwargs):
    """Stiff springs, a weak or a short repulsion put contact gaps below 1e-3 of the
    spacing (before: the guard did work at a valid equilibrium); the guard follows."""
    from openmm_chain.chain import make_chain
    from openmm_chain.networks import make_network

    chain = make_chain(make_network("ws", 60, k=6, p=0.7, rng=11), 0.9, rng=12, **kwargs)
    g_c = P.contact_gap(chain)
    assert g_c < 1e-2 * chain.spacing
    assert P.resolve_guard_gap(chain) == pytest.approx(P.GUARD_CONTACT_FRACTION * g_c)


def test_energy_and_forces_refuse_a_wrong_shape(ws_chain):
    for x in (np.zeros(3), np.zeros((ws_chain.n, 2)), 1.0):
        with pytest.raises(ValueError, match=rf"x: expected an array of shape "
                                             rf"\({ws_chain.n},\), found shape"):
            P.energy_and_forces(ws_chain, x)


# ---------------------------------------------------------------------------------------
# smoothness and derivatives by finite differences
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("eps, rc", [(1.0, 5.0), (2.0, 5.0), (0.3, 1.7)])
def test_repulsion_continuous_at_cutoff(eps, rc):
    # Shifted force: U and dU/dr vanish at rc from below (U = O(h^2), U' = O(h)).
    for h in (1e-3, 1e-5, 1e-7):
        r = rc - h
        assert abs(float(P.repulsion_energy(r, eps, rc))) <= 3.0 * eps / rc**4 * h**2
        assert abs(float(P.repulsion_derivative(r, eps, rc))) <= 3.1 * eps / rc**4 * h
    assert float(P.repulsion_energy(rc, eps, rc)) == 0.0
    assert float(P.repulsion_derivative(rc, eps, rc)) == 0.0


@pytest.mark.parametrize("r", [0.3, 0.5, 1.0, 2.5, 4.0, 4.9])
def test_repulsion_derivatives_are_finite_differences(r):
    eps, rc = 1.3, 5.0
    h = 1e-6 * r
    fd_first = (P.repulsion_energy(r + h, eps, rc) - P.repulsion_energy(r - h, eps, rc)) / (2 * h)
    fd_second = (P.repulsion_derivative(r + h, eps, rc)
                 - P.repulsion_derivative(r - h, eps, rc)) / (2 * h)
    # central differences: truncation ~ h^2 U''' ~ 1e-12 relative, round-off ~ 1e-16/1e-6
    assert float(fd_first) == pytest.approx(float(P.repulsion_derivative(r, eps, rc)), rel=1e-7)
    assert float(fd_second) == pytest.approx(float(P.repulsion_curvature(r, eps, rc)), rel=1e-7)


@pytest.mark.parametrize("r", [3.0, 9.9, 10.0, 10.1, 25.0])
def test_spring_derivative_is_finite_difference(r):
    rest, gamma = 10.0, 1.7
    h = 1e-5
    fd = (P.spring_energy(r + h, rest, gamma) - P.spring_energy(r - h, rest, gamma)) / (2 * h)
    # U is quadratic: the central difference is exact up to round-off (~1e-16 U / h)
    assert fd == pytest.approx(P.spring_derivative(r, rest, gamma), rel=1e-8, abs=1e-10)


@pytest.mark.parametrize("g", [-0.5, 0.0, 0.004, 0.0099])
def test_guard_derivative_is_finite_difference(g):
    k, g0 = 1e6, 0.01
    h = 1e-9
    fd = (P.guard_energy(g + h, k, g0) - P.guard_energy(g - h, k, g0)) / (2 * h)
    assert float(fd) == pytest.approx(float(P.guard_derivative(g, k, g0)), rel=1e-6)


# ---------------------------------------------------------------------------------------
# pairs_within
# ---------------------------------------------------------------------------------------


def _brute_pairs(x, rc):
    n = len(x)
    return {(i, j) for i in range(n) for j in range(i + 1, n) if abs(x[i] - x[j]) < rc}


@settings(max_examples=150, deadline=None)
@given(
    x=st.lists(st.floats(-100, 100, allow_nan=False, allow_infinity=False), min_size=0,
               max_size=30)
    | st.lists(st.integers(-5, 5).map(float), min_size=0, max_size=30),  # many exact ties
    rc=st.floats(1e-3, 50.0),
)
def test_pairs_within_matches_brute_force(x, rc):
    x = np.array(x, dtype=float)
    i, j = P.pairs_within(x, rc)
    assert i.dtype == np.int64 and j.dtype == np.int64
    assert np.all(i < j)
    got = list(zip(i.tolist(), j.tolist()))
    assert len(got) == len(set(got)), "a pair was listed twice"
    assert set(got) == _brute_pairs(x.tolist(), rc)


def test_pairs_within_empty():
    i, j = P.pairs_within(np.array([0.0, 10.0, 20.0]), 5.0)
    assert i.size == 0 and j.size == 0 and i.dtype == np.int64


# ---------------------------------------------------------------------------------------
# energy_and_forces: the NumPy twin of the OpenMM System
# ---------------------------------------------------------------------------------------


def _jammed_configuration(chain, seed, squeeze=0.45):
    """An ordered configuration with many pairs inside the cutoff: the start squeezed
    towards the centre plus noise, gaps kept above 0.05 nm (and off the cutoff)."""
    rng = np.random.default_rng(seed)
    gaps = np.diff(chain.x0) * squeeze * rng.uniform(0.05, 2.0, chain.n - 1)
    gaps = np.maximum(gaps, 0.05)
    x = np.concatenate([[0.0], np.cumsum(gaps)])
    return x - x.mean()


def _numerical_forces(chain, x, h, **kw):
    f = np.empty_like(x)
    for a in range(x.size):
        xp, xm = x.copy(), x.copy()
        xp[a] += h
        xm[a] -= h
        f[a] = -(P.energy_and_forces(chain, xp, **kw)[0]
                 - P.energy_and_forces(chain, xm, **kw)[0]) / (2 * h)
    return f


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_forces_are_minus_gradient(ws_chain, seed):
    x = _jammed_configuration(ws_chain, seed)
    pi, _ = P.pairs_within(x, ws_chain.cutoff)
    assert pi.size >= 10, "the configuration should have contacts"
    assert np.all(np.diff(x) > P.default_guard_gap(ws_chain.spacing))
    energy, forces = P.energy_and_forces(ws_chain, x)
    fd = _numerical_forces(ws_chain, x, h=1e-6)
    # Tolerance: central differences with h = 1e-6 nm; truncation h^2 U''' <~ 1e-9 at the
    # closest gap 0.05 nm, round-off ~ 1e-16 |E| / h. Stated as 1e-6 of the largest force.
    scale = np.max(np.abs(forces))
    np.testing.assert_allclose(fd, forces, rtol=1e-6, atol=1e-6 * scale)


def test_guard_forces_are_minus_gradient(ws_chain):
    # gaps below the guard threshold and one swapped pair: the guard is active
    x = _jammed_configuration(ws_chain, 3)
    x[10] = x[11] + 0.002  # swapped pair (10, 11), guard and repulsion both act
    x[20] = x[21] - 0.004  # gap 0.004 < 0.01: guard acts
    energy, forces = P.energy_and_forces(ws_chain, x)
    _, no_guard = P.energy_and_forces(ws_chain, x, guard_gap=False)
    assert np.max(np.abs(forces - no_guard)) > 1e3  # the guard (k = 1e6) is at work
    fd = _numerical_forces(ws_chain, x, h=1e-7)
    scale = np.max(np.abs(forces))
    np.testing.assert_allclose(fd, forces, rtol=1e-5, atol=1e-7 * scale)


@pytest.mark.parametrize("guard_gap", [None, False, 0.5])
def test_forces_sum_to_zero(small_chains, guard_gap):
    for chain in small_chains.values():
        x = _jammed_configuration(chain, 7, squeeze=0.3)
        _, forces = P.energy_and_forces(chain, x, guard_gap=guard_gap)
        assert abs(forces.sum()) <= 1e-12 * np.sum(np.abs(forces))


def test_energy_is_sum_of_laws_by_hand():
    # three masses, springs (0,1) and (0,2), one contact pair (1,2) inside rc = 5
    chain = Chain.from_edges([0.0, 10.0, 20.0], [[0, 1], [0, 2]], [0.1, -0.2], gamma=2.0,
                             eps=3.0, cutoff=5.0)
    x = np.array([0.0, 9.0, 12.0])
    # springs: rest 11 and 16; r = 9 and 12
    spring = 2.0 / 22 * 4.0 + 2.0 / 32 * 16.0
    rep = 3.0 * (0.5 / 9 - 0.5 / 25 + (3.0 - 5.0) / 125)
    energy, forces = P.energy_and_forces(chain, x, guard_gap=False)
    assert energy == pytest.approx(spring + rep, rel=1e-14)
    # tensions: (9 - 11)/11 * 2 (compressed: pushes 1 right), (12 - 16)/16 * 2
    t01, t02 = 2.0 * (9 - 11) / 11, 2.0 * (12 - 16) / 16
    frep = 3.0 * (1 / 27 - 1 / 125)
    expected = np.array([t01 + t02, -t01 - frep, -t02 + frep])
    np.testing.assert_allclose(forces, expected, rtol=1e-14, atol=1e-15)
    # eps = 0: no repulsion
    chain0 = Chain.from_edges([0.0, 10.0, 20.0], [[0, 1], [0, 2]], [0.1, -0.2], gamma=2.0,
                              eps=0.0, cutoff=5.0)
    assert P.energy_and_forces(chain0, x, guard_gap=False)[0] == pytest.approx(spring)


def test_guard_is_zero_above_its_gap(ws_chain):
    x = _jammed_configuration(ws_chain, 4)
    assert np.min(np.diff(x)) > P.default_guard_gap(ws_chain.spacing)
    e1, f1 = P.energy_and_forces(ws_chain, x)
    e2, f2 = P.energy_and_forces(ws_chain, x, guard_gap=False)
    assert e1 == e2
    np.testing.assert_array_equal(f1, f2)


# ---------------------------------------------------------------------------------------
# the OpenMM expression strings encode the same laws (Reference platform: double)
# ---------------------------------------------------------------------------------------


def _openmm_eval(force, positions_x, platform):
    import openmm

    system = openmm.System()
    for _ in positions_x:
        system.addParticle(1.0)
    system.addForce(force)
    context = openmm.Context(system, openmm.VerletIntegrator(0.001), platform)
    context.setPositions([openmm.Vec3(float(x), 0.0, 0.0) for x in positions_x])
    state = context.getState(getEnergy=True, getForces=True)
    energy = state.getPotentialEnergy().value_in_unit(openmm.unit.kilojoule_per_mole)
    forces = state.getForces(asNumpy=True).value_in_unit(
        openmm.unit.kilojoule_per_mole / openmm.unit.nanometer)
    return energy, np.asarray(forces)[:, 0]


@pytest.mark.parametrize("r", [3.0, 10.0, 14.5])
def test_spring_expressions_match_numpy(reference_platform, r):
    import openmm

    rest, gamma = 11.0, 1.7
    bond = openmm.CustomBondForce(P.SPRING_EXPRESSION)
    bond.addGlobalParameter("chain_gamma", gamma)
    bond.addPerBondParameter("l")
    bond.addBond(0, 1, [rest])
    e, f = _openmm_eval(bond, [1.0, 1.0 + r], reference_platform)
    assert e == pytest.approx(P.spring_energy(r, rest, gamma), rel=1e-12, abs=1e-14)
    assert f[1] == pytest.approx(-P.spring_derivative(r, rest, gamma), rel=1e-12, abs=1e-14)

    signed = openmm.CustomCompoundBondForce(2, P.SIGNED_SPRING_EXPRESSION)
    signed.addGlobalParameter("chain_gamma", gamma)
    signed.addPerBondParameter("l")
    signed.addBond([0, 1], [rest])
    e, f = _openmm_eval(signed, [1.0, 1.0 + r], reference_platform)
    assert e == pytest.approx(P.spring_energy(r, rest, gamma), rel=1e-12, abs=1e-14)
    assert f[1] == pytest.approx(-P.spring_derivative(r, rest, gamma), rel=1e-12, abs=1e-14)


@pytest.mark.parametrize("r", [0.4, 2.5, 4.99, 5.0, 7.0])
def test_repulsion_expression_matches_numpy(reference_platform, r):
    import openmm

    eps, rc = 2.0, 5.0
    nb = openmm.CustomNonbondedForce(P.REPULSION_EXPRESSION)
    nb.addGlobalParameter("chain_eps", eps)
    nb.addGlobalParameter("chain_rc", rc)
    nb.addParticle([])
    nb.addParticle([])
    e, f = _openmm_eval(nb, [0.0, r], reference_platform)
    assert e == pytest.approx(float(P.repulsion_energy(r, eps, rc)), rel=1e-12, abs=1e-14)
    assert f[1] == pytest.approx(-float(P.repulsion_derivative(r, eps, rc)), rel=1e-12,
                                 abs=1e-14)
    assert f[0] == pytest.approx(-f[1], rel=1e-14, abs=1e-14)


@pytest.mark.parametrize("g", [-0.3, 0.004, 0.02])
def test_guard_expression_matches_numpy(reference_platform, g):
    import openmm

    k, g0 = 1e6, 0.01
    guard = openmm.CustomCompoundBondForce(2, P.GUARD_EXPRESSION)
    guard.addGlobalParameter("chain_guard_k", k)
    guard.addGlobalParameter("chain_guard_gap", g0)
    guard.addBond([0, 1], [])
    e, f = _openmm_eval(guard, [3.0, 3.0 + g], reference_platform)
    assert e == pytest.approx(float(P.guard_energy(g, k, g0)), rel=1e-9, abs=1e-12)
    assert f[1] == pytest.approx(-float(P.guard_derivative(g, k, g0)), rel=1e-9, abs=1e-9)
