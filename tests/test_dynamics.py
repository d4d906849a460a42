"""The damped dynamics (paper Eq. 1): the OpenMM CustomIntegrator against its NumPy twin.

Tolerances: the two schemes match to 1e-10 nm on the Reference platform (same scheme, same
floating-point order; differences are round-off amplified by collisions).
"""

import numpy as np
import pytest

from openmm_chain.chain import make_chain
from openmm_chain.dynamics import damped_dynamics, damped_integrator
from openmm_chain.errors import OpenMMChainError
from openmm_chain.networks import make_network
from openmm_chain.openmm_engine import make_context
from openmm_chain.openmm_system import build_system
from openmm_chain.potentials import energy_and_forces
from openmm_chain.relax import exact_equilibrium, relax_openmm


def test_damped_dynamics_match_numpy_step_for_step(reference_platform):
    chain = make_chain(make_network("ws", 50, k=6, p=0.7, rng=2), 0.5, rng=3)
    cs = build_system(chain)
    integ = damped_integrator(0.01, 1.0, chain.n)
    context = make_context(cs.system, integ, reference_platform, {}, cs.positions)
    x_ref, v_ref = chain.x0.copy(), np.zeros(chain.n)
    for _ in range(10):  # 10 x 100 steps, compared after each block
        integ.step(100)
        state = context.getState(getPositions=True, getVelocities=True)
        pos = state.getPositions(asNumpy=True)._value
        vel = state.getVelocities(asNumpy=True)._value
        x_ref, v_ref, _ = damped_dynamics(chain, x_ref, v_ref, steps=100, dt=0.01, eta=1.0)
        assert np.max(np.abs(pos[:, 0] - x_ref)) < 1e-10
        assert np.max(np.abs(vel[:, 0] - v_ref)) < 1e-10
        assert np.all(pos[:, 1:] == 0) and np.all(vel[:, 1:] == 0)
    assert np.max(np.abs(x_ref - chain.x0)) > 1.0  # the masses did move


def test_adaptive_dynamics_equal_fixed_where_no_substep_is_needed(reference_platform):
    chain = make_chain(make_network("ws", 50, k=6, p=0.7, rng=2), 0.3, rng=3)
    cs = build_system(chain)
    integ = damped_integrator(0.01, 1.0, chain.n, adaptive=True, eps=chain.eps)
    context = make_context(cs.system, integ, reference_platform, {}, cs.positions)
    integ.step(300)
    assert integ.getGlobalVariableByName("substeps") == 300  # the rule never bound
    assert integ.getGlobalVariableByName("elapsed") == pytest.approx(3.0, rel=1e-12)
    pos = context.getState(getPositions=True).getPositions(asNumpy=True)._value
    x_ref, _, _ = damped_dynamics(chain, chain.x0, steps=300, dt=0.01, eta=1.0)
    assert np.max(np.abs(pos[:, 0] - x_ref)) < 1e-10


def test_substep_budget_stops_the_integrator(reference_platform):
    chain = make_chain(make_network("ws", 50, k=6, p=0.7, rng=2), 0.3, rng=3)
    cs = build_system(chain)
    integ = damped_integrator(0.01, 1.0, chain.n, adaptive=True, eps=chain.eps,
                              max_substeps=120)
    context = make_context(cs.system, integ, reference_platform, {}, cs.positions)
    integ.step(300)
    assert integ.getGlobalVariableByName("substeps") == 120
    assert integ.getGlobalVariableByName("elapsed") == pytest.approx(1.2, rel=1e-12)
    pos = context.getState(getPositions=True).getPositions(asNumpy=True)._value
    x_ref, _, _ = damped_dynamics(chain, chain.x0, steps=120, dt=0.01, eta=1.0)
    assert np.max(np.abs(pos[:, 0] - x_ref)) < 1e-10  # stopped where 120 steps end


def test_adaptive_dynamics_resolve_hub_collisions():
    """Scale-free hubs: the fixed scheme needs a dt/4 retry here (measured), the adaptive
    one none."""
    chain = make_chain(make_network("sf", 300, exponent=2.5, rng=1), 0.9, rng=2)
    state = relax_openmm(chain, platform="CPU", steps=200, max_substeps=10**6)
    dyn = state.info["stages"]["dynamics"]
    assert dyn["error"] is None and dyn["refined_chunks"] == 0 and dyn["steps"] == 200
    assert dyn["substeps"] >= 200 and state.converged


# ---------------------------------------------------------------------------------------
# (8) damped dynamics
# ---------------------------------------------------------------------------------------


@pytest.fixture
def small_ws():
    return make_chain(make_network("ws", 20, k=4, p=0.5, rng=2), 0.5, rng=3)


def _total_energy(chain, x, v):
    return energy_and_forces(chain, x)[0] + 0.5 * float(v @ v)


def test_damped_dynamics_lowers_energy(small_ws):
    x, v = small_ws.x0.copy(), np.zeros(small_ws.n)
    energies = [_total_energy(small_ws, x, v)]
    for _ in range(200):  # per step
        x, v, _ = damped_dynamics(small_ws, x, v, steps=1, dt=0.05, eta=0.5)
        energies.append(_total_energy(small_ws, x, v))
    for _ in range(200):  # every 10 steps
        x, v, _ = damped_dynamics(small_ws, x, v, steps=10, dt=0.05, eta=0.5)
        energies.append(_total_energy(small_ws, x, v))
    energies = np.array(energies)
    assert np.all(np.diff(energies) <= 1e-12 * energies[0])
    # ... towards the exact minimum (a frustrated network keeps energy at equilibrium)
    e_min = exact_equilibrium(small_ws).energy
    assert energies[-1] >= e_min - 1e-12 * e_min
    assert energies[-1] - e_min < 1e-3 * (energies[0] - e_min)
    assert abs(x.mean() - small_ws.x0.mean()) <= 1e-10 * np.max(np.abs(small_ws.x0))


def test_damped_dynamics_reaches_exact_equilibrium():
    chain = make_chain(make_network("ws", 8, k=4, p=0.3, rng=2), 0.3, rng=3)
    exact = exact_equilibrium(chain)
    x, v, _ = damped_dynamics(chain, chain.x0, steps=5000, dt=0.1, eta=0.5)
    np.testing.assert_allclose(x, exact.x, rtol=0, atol=1e-9)
    assert np.max(np.abs(v)) < 1e-10


def test_damped_dynamics_one_step_by_hand(ws_chain):
    """The documented middle scheme, step by step (the OpenMM engine must match it)."""
    rng = np.random.default_rng(1)
    x = ws_chain.x0 * 0.9
    v = rng.normal(0, 0.1, ws_chain.n)
    masses = rng.uniform(0.5, 2.0, ws_chain.n)
    dt, eta = 0.02, 0.7
    _, f = energy_and_forces(ws_chain, x)
    v1 = v + dt * f / masses
    x1 = x + 0.5 * dt * v1
    v1 = np.exp(-eta * dt) * v1
    x1 = x1 + 0.5 * dt * v1
    xs, vs, _ = damped_dynamics(ws_chain, x, v, steps=1, dt=dt, eta=eta, masses=masses)
    np.testing.assert_array_equal(xs, x1)
    np.testing.assert_array_equal(vs, v1)


def test_damped_dynamics_frames(small_ws):
    x20, v20, frames = damped_dynamics(small_ws, small_ws.x0, steps=25, dt=0.05, eta=0.5,
                                         report_interval=10)
    assert frames.shape == (2, small_ws.n)
    x_at_20, _, _ = damped_dynamics(small_ws, small_ws.x0, steps=20, dt=0.05, eta=0.5)
    np.testing.assert_array_equal(frames[1], x_at_20)
    # split runs continue exactly
    x10, v10, _ = damped_dynamics(small_ws, small_ws.x0, steps=10, dt=0.05, eta=0.5)
    np.testing.assert_array_equal(frames[0], x10)
    xb, _, _ = damped_dynamics(small_ws, x10, v10, steps=10, dt=0.05, eta=0.5)
    np.testing.assert_array_equal(xb, x_at_20)
    _, _, none = damped_dynamics(small_ws, small_ws.x0, steps=25, dt=0.05, eta=0.5)
    assert none.shape == (0, small_ws.n)
    x0, v0, empty = damped_dynamics(small_ws, small_ws.x0, steps=0, dt=0.05, eta=0.5,
                                      report_interval=10)
    assert empty.shape == (0, small_ws.n)
    np.testing.assert_array_equal(x0, small_ws.x0)
    np.testing.assert_array_equal(v0, 0.0)


def test_damped_dynamics_does_not_touch_its_input(small_ws):
    x = small_ws.x0.copy()
    v = np.zeros(small_ws.n)
    damped_dynamics(small_ws, x, v, steps=5, dt=0.05, eta=0.5)
    np.testing.assert_array_equal(x, small_ws.x0)
    np.testing.assert_array_equal(v, 0.0)


@pytest.mark.parametrize("kwargs, error, match", [
    ({"dt": 0.0}, ValueError, r"dt: expected a number in \(0, inf\)"),
    ({"dt": -0.1}, ValueError, r"dt: expected a number in \(0, inf\)"),
    ({"dt": float("nan")}, ValueError, r"dt: expected a finite number"),
    ({"steps": -1}, ValueError, r"steps: expected an integer >= 0"),
    ({"steps": 1.5}, TypeError, r"steps: expected an integer"),
    ({"eta": -1.0}, ValueError, r"eta: expected a number in \[0, inf\)"),
])
def test_damped_dynamics_bad_input(small_ws, kwargs, error, match):
    args = {"steps": 10, "dt": 0.05, "eta": 0.5, **kwargs}
    with pytest.raises(error, match=match):
        damped_dynamics(small_ws, small_ws.x0, **args)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_damped_dynamics_reports_blow_up(ws_chain):
    with pytest.raises(OpenMMChainError, match="dt"):
        x, _, _ = damped_dynamics(ws_chain, ws_chain.x0, steps=200, dt=0.5, eta=0.5)
        assert np.all(np.isfinite(x))


