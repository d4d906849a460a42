"""The OpenMM engine against the reference solver.

Tolerances: the damped dynamics match the NumPy integrator to 1e-10 nm (Reference
platform: same scheme, same floating-point order; differences are round-off amplified
by collisions). Equilibria: max |dx| < 1e-3 of the spacing and |dRg2 difference| < 1e-7
on every platform tested (the engine's forces are double precision in its convergence
stage on CPU too, so it reaches max |F| ~ 1e-9 kJ/mol/nm and the positions agree to
~1e-8 of the spacing in practice).
"""

import importlib

import numpy as np
import openmm
import pytest

from openmm_chain.chain import make_chain
from openmm_chain.errors import ConvergenceError
from openmm_chain.networks import make_network
from openmm_chain.openmm_system import build_system
from openmm_chain.potentials import default_guard_gap, energy_and_forces, guard_energy
from openmm_chain.reference import damped_dynamics, exact_equilibrium
from openmm_chain.relax import damped_integrator, make_context, relax, relax_openmm

# the module itself: the flat API's relax() shadows the package attribute
relax_module = importlib.import_module("openmm_chain.relax")

PLATFORMS = ["Reference", "CPU"]


def _agree(chain, state, exact):
    assert state.converged and state.ordered
    assert np.max(np.abs(state.x - exact.x)) < 1e-3 * chain.spacing
    assert abs(state.delta_rg2 - exact.delta_rg2) < 1e-7
    assert state.info["max_abs_yz"] == 0.0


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


@pytest.mark.parametrize("platform", PLATFORMS)
def test_equilibrium_equals_exact_on_all_networks(small_chains, platform):
    for chain in small_chains.values():
        exact = exact_equilibrium(chain)
        state = relax(chain, engine="openmm", platform=platform, steps=200)
        assert state.engine == "openmm" and state.platform == platform
        assert state.steps == 200 and state.wall_time > 0
        _agree(chain, state, exact)
        assert state.min_gap > default_guard_gap(chain.spacing)  # the guard did no work


@pytest.mark.parametrize("name, params", [("ws", {"k": 6, "p": 0.7}),
                                          ("sf", {"exponent": 2.5}),
                                          ("eh", {"hubs": 3, "p": 0.2})])
@pytest.mark.parametrize("dmax", [0.3, 0.9])
def test_equilibrium_equals_exact_n200(name, params, dmax):
    chain = make_chain(make_network(name, 200, rng=7, **params), dmax, rng=8)
    state = relax_openmm(chain, platform="CPU", steps=100)
    _agree(chain, state, exact_equilibrium(chain))


@pytest.mark.parametrize("start", ["dynamics", "linear"])
def test_start_rules_reach_the_same_equilibrium(ws_chain, start):
    exact = exact_equilibrium(ws_chain)
    state = relax_openmm(ws_chain, platform="CPU", steps=300, start=start)
    assert state.info["start"] == start
    _agree(ws_chain, state, exact)


def test_guard_does_no_work_and_does_not_change_the_equilibrium(ws_chain):
    with_guard = relax_openmm(ws_chain, platform="Reference", steps=0)
    without = relax_openmm(ws_chain, platform="Reference", steps=0, guard_gap=False)
    g0 = default_guard_gap(ws_chain.spacing)
    assert float(np.sum(guard_energy(np.diff(with_guard.x), 1e6, g0))) == 0.0
    _, f_guard = energy_and_forces(ws_chain, with_guard.x)
    _, f_free = energy_and_forces(ws_chain, with_guard.x, guard_gap=False)
    assert np.array_equal(f_guard, f_free)
    assert np.max(np.abs(with_guard.x - without.x)) < 1e-6 * ws_chain.spacing


def test_info_records_stages(ws_chain):
    state = relax_openmm(ws_chain, platform="CPU", threads=1, steps=100, report_interval=25,
                         keep_frames=True)
    stages = state.info["stages"]
    assert set(stages) == {"dynamics", "newton", "minimizer", "check"}
    assert all(stage["time"] >= 0 for stage in stages.values())
    assert state.iterations == sum(stages[k]["iterations"] for k in ("newton", "minimizer"))
    assert stages["dynamics"]["steps"] == 100 and state.method == "damped+newton"
    assert state.info["frames"].shape == (6, ws_chain.n)  # start, 4 frames, final
    np.testing.assert_array_equal(state.info["frames"][-1], state.x)


def test_unconverged_is_reported_and_raised(ws_chain):
    state = relax_openmm(ws_chain, platform="Reference", steps=0, max_iterations=2,
                         tolerance=1e-12)
    assert not state.converged and state.max_force > 1e-12
    with pytest.raises(ConvergenceError, match="max_iterations"):
        relax_openmm(ws_chain, platform="Reference", steps=0, max_iterations=2,
                     tolerance=1e-12, raise_on_failure=True)


def test_nan_is_reported_never_returned(ws_chain, monkeypatch):
    real = relax_module._PairListEvaluator.__call__

    def poisoned(self, x):
        energy, forces = real(self, x)
        return float("nan"), forces * np.nan

    def nan_minimizer(context, *args):
        context.setPositions(np.full((ws_chain.n, 3), np.nan))

    monkeypatch.setattr(relax_module._PairListEvaluator, "__call__", poisoned)
    monkeypatch.setattr(openmm.LocalEnergyMinimizer, "minimize", nan_minimizer)
    state = relax_openmm(ws_chain, platform="Reference", steps=0, max_iterations=5)
    assert not state.converged
    assert state.info["stages"]["newton"]["status"] == "nan"
    assert not state.info["stages"]["minimizer"]["kept"]  # NaN positions were refused
    assert np.all(np.isfinite(state.x))  # the last finite state, never NaN positions
    with pytest.raises(ConvergenceError):
        relax_openmm(ws_chain, platform="Reference", steps=0, max_iterations=5,
                     tolerance=1e-15, raise_on_failure=True)


@pytest.mark.parametrize("kwargs, error, match", [
    ({"platform": "Metal"}, ValueError, "platform"),
    ({"platform": "CPU", "precision": "single"}, ValueError, "precision"),
    ({"platform": "Reference", "precision": "mixed"}, ValueError, "precision"),
    ({"dt": 0.0}, ValueError, "dt"),
    ({"dt": -0.01}, ValueError, "dt"),
    ({"tolerance": 0.0}, ValueError, "tolerance"),
    ({"tolerance": -1.0}, ValueError, "tolerance"),
    ({"steps": -1}, ValueError, "steps"),
    ({"start": "x0"}, ValueError, "start"),
    ({"threads": 0}, ValueError, "threads"),
    ({"platform": "Reference", "threads": 2}, ValueError, "threads"),
    ({"platform": 3}, TypeError, "platform"),
])
def test_bad_input(ws_chain, kwargs, error, match):
    with pytest.raises(error, match=match):
        relax_openmm(ws_chain, **kwargs)


@pytest.mark.slow
# Hub-driven collisions defeat the unit-mass dynamics at N = 2000 (see relax_openmm
# Notes); the equilibrium must still be exact.
@pytest.mark.filterwarnings("ignore:relax_openmm. the damped dynamics failed")
@pytest.mark.parametrize("name, params", [("ws", {"k": 6, "p": 0.7}),
                                          ("sf", {"exponent": 2.5}),
                                          ("eh", {"hubs": 3, "p": 0.2})])
@pytest.mark.parametrize("dmax", [0.3, 0.9])
def test_equilibrium_equals_exact_n2000(name, params, dmax):
    chain = make_chain(make_network(name, 2000, rng=1, **params), dmax, rng=2)
    exact = exact_equilibrium(chain)
    state = relax_openmm(chain, platform="CPU", steps=100)
    _agree(chain, state, exact)


def test_dynamics_only_when_frames_are_wanted(ws_chain):
    plain = relax_openmm(ws_chain, platform="CPU")
    assert plain.steps == 0 and plain.method == "newton" and plain.info["start"] == "x0"
    framed = relax_openmm(ws_chain, platform="CPU", keep_frames=True)
    assert framed.steps == relax_module.TRAJECTORY_STEPS
    assert np.max(np.abs(plain.x - framed.x)) < 1e-6 * ws_chain.spacing


def test_pair_list_holds_every_contact(ws_chain, reference_platform):
    state = relax_openmm(ws_chain, platform="CPU")
    newton = state.info["stages"]["newton"]
    assert newton["status"] == "converged" and newton["iterations"] <= 40
    # a list made at x0 (no pair within the cutoff there) is extended at the equilibrium
    evaluate = relax_module._PairListEvaluator(ws_chain, ws_chain.x0, reference_platform,
                                               {}, None, 1e6, None, 1.0)
    assert evaluate.cs.contact_pairs.shape[0] == 0
    energy, forces = evaluate(state.x)
    assert evaluate.rebuilds == 1
    pi, pj = relax_module.pairs_within(state.x, ws_chain.cutoff)
    listed = set(map(tuple, evaluate.cs.contact_pairs.tolist()))
    assert pi.size > 0 and set(zip(pi.tolist(), pj.tolist(), strict=True)) <= listed
    e_ref, f_ref = energy_and_forces(ws_chain, state.x)
    assert energy == pytest.approx(e_ref, rel=1e-12)
    assert np.max(np.abs(forces - f_ref)) < 1e-12 * np.max(np.abs(f_ref)) + 1e-12


def test_adaptive_dynamics_equal_fixed_where_no_substep_is_needed(reference_platform):
    chain = make_chain(make_network("ws", 50, k=6, p=0.7, rng=2), 0.3, rng=3)
    cs = build_system(chain)
    integ = damped_integrator(0.01, 1.0, chain.n, adaptive=True, eps=chain.eps)
    context = make_context(cs.system, integ, reference_platform, {}, cs.positions)
    integ.step(300)
    assert integ.getGlobalVariableByName("substeps") == 300  # the rule never bound
    pos = context.getState(getPositions=True).getPositions(asNumpy=True)._value
    x_ref, _, _ = damped_dynamics(chain, chain.x0, steps=300, dt=0.01, eta=1.0)
    assert np.max(np.abs(pos[:, 0] - x_ref)) < 1e-10


def test_adaptive_dynamics_resolve_hub_collisions():
    """Scale-free hubs: the fixed scheme needs a dt/4 retry here (measured), the adaptive
    one none."""
    chain = make_chain(make_network("sf", 300, exponent=2.5, rng=1), 0.9, rng=2)
    state = relax_openmm(chain, platform="CPU", steps=200)
    dyn = state.info["stages"]["dynamics"]
    assert dyn["error"] is None and dyn["refined_chunks"] == 0 and dyn["steps"] == 200
    assert dyn["substeps"] >= 200 and state.converged
