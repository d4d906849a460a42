"""relax(): the one door to both engines, its shared check, and the OpenMM engine against
the reference solver.

Tolerances: both engines hold the same force tolerance (1e-10 gamma <degree>), and their
equilibria agree to round-off: measured max |dx| <= 4e-11 of the spacing and
|dRg2 difference| <= 2.2e-16 over the chains below and at N = 2000 (WS, SF, EH at
dmax 0.3 and 0.9, Reference and CPU platforms). Asserted: 1e-9 of the spacing and 1e-12,
a margin of 25x and more.
"""

import importlib
import os

import numpy as np
import openmm
import pytest

import openmm_chain as oc
from openmm_chain.chain import initial_positions, make_chain
from openmm_chain.errors import ConvergenceError, OrderingError
from openmm_chain.networks import make_network, watts_strogatz
from openmm_chain.newton import DEFAULT_RTOL, tolerance_cap
from openmm_chain.potentials import (
    energy_and_forces,
    force_scale,
    guard_energy,
    pairs_within,
    partner_counts,
    resolve_guard_gap,
)
from openmm_chain.relax import exact_equilibrium, relax, relax_openmm
from openmm_chain.reporters import FrameReporter, ProgressReporter, Reporter

engine_module = importlib.import_module("openmm_chain.openmm_engine")

PLATFORMS = ["Reference", "CPU"]
DX_SPACING = 1e-9  # max |dx| / spacing between the engines (measured <= 4e-11)
DRG2 = 1e-12  # |dRg2 difference| between the engines (measured <= 2.2e-16)


def _agree(chain, state, exact):
    assert state.converged and state.ordered and state.failure is None
    assert np.max(np.abs(state.x - exact.x)) < DX_SPACING * chain.spacing
    assert abs(state.delta_rg2 - exact.delta_rg2) < DRG2
    assert state.info["max_abs_yz"] == 0.0


@pytest.mark.parametrize("platform", PLATFORMS)
def test_equilibrium_equals_exact_on_all_networks(small_chains, platform):
    for chain in small_chains.values():
        exact = exact_equilibrium(chain)
        state = relax(chain, engine="openmm", platform=platform, steps=200)
        assert state.engine == "openmm" and state.platform == platform
        assert state.steps == 200 and state.wall_time > 0
        _agree(chain, state, exact)
        assert state.min_gap > resolve_guard_gap(chain)  # the guard did no work
        assert state.force_tolerance == exact.force_tolerance  # one rule, one default


@pytest.mark.parametrize("name, params", [("ws", {"k": 6, "p": 0.7}),
                                          ("sf", {"exponent": 2.5}),
                                          ("eh", {"hubs": 3, "p": 0.2})])
@pytest.mark.parametrize("dmax", [0.3, 0.9])
def test_equilibrium_equals_exact_n200(name, params, dmax):
    chain = make_chain(make_network(name, 200, rng=7, **params), dmax, rng=8)
    state = relax_openmm(chain, platform="CPU", steps=100)
    _agree(chain, state, exact_equilibrium(chain))


@pytest.mark.slow
@pytest.mark.parametrize("name, params", [("ws", {"k": 6, "p": 0.7}),
                                          ("sf", {"exponent": 2.5}),
                                          ("eh", {"hubs": 3, "p": 0.2})])
@pytest.mark.parametrize("dmax", [0.3, 0.9])
def test_equilibrium_equals_exact_n2000(name, params, dmax):
    chain = make_chain(make_network(name, 2000, rng=1, **params), dmax, rng=2)
    exact = exact_equilibrium(chain)
    state = relax_openmm(chain, platform="CPU", steps=100)
    _agree(chain, state, exact)


@pytest.mark.parametrize("start", ["dynamics", "linear"])
def test_start_rules_reach_the_same_equilibrium(ws_chain, start):
    exact = exact_equilibrium(ws_chain)
    state = relax_openmm(ws_chain, platform="CPU", steps=300, start=start)
    assert state.info["start"] == start
    _agree(ws_chain, state, exact)


def test_guard_does_no_work_and_does_not_change_the_equilibrium(ws_chain):
    with_guard = relax_openmm(ws_chain, platform="Reference", steps=0)
    without = relax_openmm(ws_chain, platform="Reference", steps=0, guard_gap=False)
    g0 = resolve_guard_gap(ws_chain)
    assert with_guard.guard_gap == g0 == 1e-3 * ws_chain.spacing and without.guard_gap is None
    assert float(np.sum(guard_energy(np.diff(with_guard.x), 1e6, g0))) == 0.0
    _, f_guard = energy_and_forces(ws_chain, with_guard.x)
    _, f_free = energy_and_forces(ws_chain, with_guard.x, guard_gap=False)
    assert np.array_equal(f_guard, f_free)
    assert np.max(np.abs(with_guard.x - without.x)) < 1e-6 * ws_chain.spacing


def test_stages_and_frames(ws_chain):
    frames = FrameReporter()
    state = relax_openmm(ws_chain, platform="CPU", threads=1, steps=100, report_interval=25,
                         reporters=[frames])
    stages = state.info["stages"]
    assert set(stages) == {"dynamics", "newton", "minimizer"}
    assert set(state.stage_times) == {"dynamics", "newton", "minimizer"}
    assert all(t >= 0 for t in state.stage_times.values())
    assert state.iterations == sum(stages[k]["iterations"] for k in ("newton", "minimizer"))
    assert stages["dynamics"]["steps"] == 100 and state.method == "damped+newton"
    newton = stages["newton"]["iterations"]
    # start, 4 dynamics frames, the Newton path, the final state
    assert frames.stages == ("start",) + ("dynamics",) * 4 + ("newton",) * newton + ("final",)
    assert frames.positions.shape == (6 + newton, ws_chain.n)
    np.testing.assert_allclose(frames.times[:5], [0.0, 0.25, 0.5, 0.75, 1.0], rtol=1e-12)
    assert np.all(np.diff(frames.times) > 0)
    np.testing.assert_array_equal(frames.positions[-1], state.x)
    np.testing.assert_array_equal(frames.positions[0], ws_chain.x0)


def test_unconverged_is_reported_and_raised(ws_chain):
    state = relax_openmm(ws_chain, platform="Reference", steps=0, max_iterations=2,
                         tolerance=1e-12)
    assert not state.converged and state.max_force > 1e-12
    assert state.failure.startswith("max force")
    with pytest.raises(ConvergenceError, match="max_iterations=4"):
        relax_openmm(ws_chain, platform="Reference", steps=0, max_iterations=2,
                     tolerance=1e-12, raise_on_failure=True)


def test_nan_is_reported_never_returned(ws_chain, monkeypatch):
    real = engine_module.BandEvaluator.__call__

    def poisoned(self, x):
        energy, forces = real(self, x)
        return float("nan"), forces * np.nan

    def nan_minimizer(context, *args):
        context.setPositions(np.full((ws_chain.n, 3), np.nan))

    monkeypatch.setattr(engine_module.BandEvaluator, "__call__", poisoned)
    monkeypatch.setattr(openmm.LocalEnergyMinimizer, "minimize", nan_minimizer)
    state = relax_openmm(ws_chain, platform="Reference", steps=0, max_iterations=5)
    assert not state.converged
    assert state.info["stages"]["newton"]["status"] == "nan"
    assert not state.info["stages"]["minimizer"]["kept"]  # NaN positions were refused
    assert np.all(np.isfinite(state.x))  # the last finite state, never NaN positions
    assert "NaN" in state.failure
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
    ({"max_iterations": 0}, ValueError, "max_iterations"),
    ({"steps": -1}, ValueError, "steps"),
    ({"start": "x0"}, ValueError, "start"),
    ({"threads": 0}, ValueError, "threads"),
    ({"max_substeps": 0}, ValueError, "max_substeps"),
    ({"platform": "Reference", "threads": 2}, ValueError, "threads"),
    ({"platform": 3}, TypeError, "platform"),
    ({"reporters": ["progress"]}, TypeError, "reporters: expected Reporter objects"),
    ({"trajectory": "t.h5"}, TypeError, "unexpected keyword argument 'trajectory'"),
])
def test_bad_input(ws_chain, kwargs, error, match):
    with pytest.raises(error, match=match):
        relax_openmm(ws_chain, **kwargs)


@pytest.mark.parametrize("engine", ["openmm", "reference"])
def test_a_non_chain_is_a_type_error(ws_chain, engine):
    with pytest.raises(TypeError, match="chain: expected a Chain .*found list"):
        relax(list(ws_chain.x0), engine=engine)
    with pytest.raises(TypeError, match="chain: expected a Chain .*found Graph"):
        oc.build_system(watts_strogatz(20, 4, 0.5, rng=1))


def test_dynamics_only_when_frames_are_wanted(ws_chain):
    plain = relax_openmm(ws_chain, platform="CPU")
    assert plain.steps == 0 and plain.method == "newton" and plain.info["start"] == "x0"
    framed = relax_openmm(ws_chain, platform="CPU", reporters=[FrameReporter()])
    assert framed.steps == engine_module.TRAJECTORY_STEPS
    progress_only = relax_openmm(ws_chain, platform="CPU", reporters=[Reporter()])
    assert progress_only.steps == 0
    assert np.max(np.abs(plain.x - framed.x)) < 1e-6 * ws_chain.spacing


@pytest.mark.parametrize("stride", [7, 60, None])
def test_band_evaluator_holds_every_contact(ws_chain, reference_platform, stride):
    state = relax_openmm(ws_chain, platform="CPU")
    newton = state.info["stages"]["newton"]
    assert newton["status"] == "converged" and newton["iterations"] <= 40
    # made and first evaluated at x0 (no pair within the cutoff there), the band is
    # widened at the equilibrium; stride 7 leaves a part-filled last window (60 = 8*7 + 4)
    evaluate = engine_module.BandEvaluator(ws_chain, reference_platform, {}, None, 1e6,
                                           stride=stride)
    e0, f0 = evaluate(ws_chain.x0)
    assert evaluate.band == 0 and evaluate.window is None
    np.testing.assert_allclose(f0, energy_and_forces(ws_chain, ws_chain.x0)[1], rtol=1e-12,
                               atol=1e-12)
    x = state.x.copy()
    energy, forces = evaluate(x)
    pi, pj = pairs_within(x, ws_chain.cutoff)
    assert pi.size > 0 and evaluate.band_rebuilds == 1
    assert evaluate.band >= int(np.max(pj - pi))
    e_ref, f_ref = energy_and_forces(ws_chain, x)
    assert energy == pytest.approx(e_ref, rel=1e-12)
    assert np.max(np.abs(forces - f_ref)) < 1e-12 * np.max(np.abs(f_ref)) + 1e-12
    # the minimiser gets the pairs of the state last evaluated, and only of that one
    got = evaluate.pairs_at(x)
    np.testing.assert_array_equal(got[0], pi)
    np.testing.assert_array_equal(got[1], pj)
    assert evaluate.pairs_at(x.copy()) is None


def test_band_evaluator_evaluates_only_the_offsets_needed(ws_chain, reference_platform):
    state = relax_openmm(ws_chain, platform="CPU")
    squeezed = np.sort(0.05 * ws_chain.x0)  # a wider band than the equilibrium needs
    engine_module.clear_window_cache()
    evaluate = engine_module.BandEvaluator(ws_chain, reference_platform, {}, None, 1e6,
                                           stride=8)
    evaluate(squeezed)
    wide = evaluate.band
    assert wide > int(partner_counts(squeezed, ws_chain.cutoff).max())  # headroom
    before = evaluate.bonds_evaluated
    energy, forces = evaluate(state.x)
    # the window stays; each window evaluates its own widest offset within the cutoff
    assert evaluate.band == wide and evaluate.band_rebuilds == 1
    count = partner_counts(state.x, ws_chain.cutoff)
    starts = np.arange(0, ws_chain.n, 8)
    assert evaluate.bonds_evaluated - before == 8 * int(np.maximum.reduceat(count,
                                                                            starts).sum())
    assert evaluate.bonds_evaluated - before < 8 * wide * starts.size
    e_ref, f_ref = energy_and_forces(ws_chain, state.x)
    assert energy == pytest.approx(e_ref, rel=1e-12)
    assert np.max(np.abs(forces - f_ref)) < 1e-12 * np.max(np.abs(f_ref)) + 1e-12
    # offsets from 32 on share OpenMM's last force group: a band past it is still whole
    crushed = np.sort(0.002 * ws_chain.x0)
    assert partner_counts(crushed, ws_chain.cutoff).max() > 40
    energy, forces = evaluate(crushed)
    e_ref, f_ref = energy_and_forces(ws_chain, crushed)
    assert energy == pytest.approx(e_ref, rel=1e-12)
    assert np.max(np.abs(forces - f_ref)) < 1e-12 * np.max(np.abs(f_ref)) + 1e-12


def test_band_evaluator_keeps_its_window_for_the_next(ws_chain, reference_platform):
    # the window's bonds depend on stride and band only: a later evaluator of this thread
    # takes the kept Context, with its own eps and cutoff, and a wider window gives the
    # same numbers bit for bit (its extra pairs are beyond the cutoff: exactly 0)
    x = relax_openmm(ws_chain, platform="Reference").x
    engine_module.clear_window_cache()
    first = engine_module.BandEvaluator(ws_chain, reference_platform, {}, None, 1e6,
                                        stride=16)
    energy, forces = first(x)
    forces = forces.copy()
    assert first.windows_built == 1 and first.band_rebuilds == 1
    stiffer = oc.Chain.from_edges(ws_chain.x0, ws_chain.edges,
                                  rest_length=ws_chain.rest_length, gamma=ws_chain.gamma,
                                  eps=3.0 * ws_chain.eps, cutoff=ws_chain.cutoff)
    second = engine_module.BandEvaluator(stiffer, reference_platform, {}, None, 1e6,
                                         stride=16)
    e_stiff, f_stiff = second(x)
    assert second.windows_built == 0 and second.window is first.window
    e_ref, f_ref = energy_and_forces(stiffer, x)
    assert e_stiff == pytest.approx(e_ref, rel=1e-12)
    assert np.max(np.abs(f_stiff - f_ref)) < 1e-12 * np.max(np.abs(f_ref)) + 1e-12
    assert first(x)[0] == energy  # the shared window is set back to the first chain's eps
    wide = engine_module.BandEvaluator(ws_chain, reference_platform, {}, None, 1e6,
                                       stride=16)
    wide._set_band(first.band + 5)
    e_wide, f_wide = wide(x)
    assert wide.band > first.band + 5 and wide.windows_built == 1 and e_wide == energy
    np.testing.assert_array_equal(f_wide, forces)
    engine_module.clear_window_cache()
    fresh = engine_module.BandEvaluator(ws_chain, reference_platform, {}, None, 1e6,
                                        stride=16)
    fresh(x)
    assert fresh.windows_built == 1


def _widen_in_child(chain):
    platform = openmm.Platform.getPlatformByName("Reference")
    evaluate = engine_module.BandEvaluator(chain, platform, {}, None, 1e6, stride=16)
    evaluate(np.sort(0.01 * chain.x0))  # wider than the window kept by the parent


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_a_forked_child_does_not_destroy_the_windows_it_inherits(ws_chain,
                                                                 reference_platform):
    # destroying an inherited Reference Context joins ThreadPool threads the child does
    # not have: without the at-fork hook the child hangs here
    import multiprocessing

    x = relax_openmm(ws_chain, platform="Reference").x
    engine_module.BandEvaluator(ws_chain, reference_platform, {}, None, 1e6, stride=16)(x)
    child = multiprocessing.get_context("fork").Process(target=_widen_in_child,
                                                        args=(ws_chain,))
    child.start()
    child.join(60)
    if child.is_alive():
        child.kill()
    assert child.exitcode == 0


def test_band_evaluator_adds_the_guard_where_a_gap_is_below_it(ws_chain, reference_platform):
    g0 = 0.5 * float(np.min(np.diff(ws_chain.x0)))
    evaluate = engine_module.BandEvaluator(ws_chain, reference_platform, {}, g0, 1e6,
                                           stride=16)
    x = ws_chain.x0.copy()
    x[1] = x[0] + 0.25 * g0  # one gap below the guard gap
    energy, forces = evaluate(x)
    assert evaluate.guard is not None
    e_ref, f_ref = energy_and_forces(ws_chain, x, guard_gap=g0, guard_k=1e6)
    assert energy == pytest.approx(e_ref, rel=1e-12)
    np.testing.assert_allclose(forces, f_ref, rtol=1e-11, atol=1e-9)
    assert evaluate(ws_chain.x0)[0] == pytest.approx(energy_and_forces(ws_chain,
                                                                       ws_chain.x0)[0])


def test_cpu_runs_the_bonded_custom_forces_with_the_reference_kernels(ws_chain):
    # BandEvaluator puts its Contexts on Reference when CPU is asked for, because the CPU
    # platform has no kernels of its own for these forces: pin that it is the same
    # arithmetic, bit for bit (threads included), for springs, guard and contacts
    x = np.sort(0.3 * ws_chain.x0 + np.random.default_rng(3).normal(0.0, 0.05, ws_chain.n))
    pi, pj = pairs_within(x, 1.2 * ws_chain.cutoff)
    cs = oc.build_system(ws_chain, nonbonded=False, contact_pairs=np.c_[pi, pj],
                         guard_gap=0.5 * float(np.min(np.diff(x))) + 1e-3)
    pos = np.zeros((ws_chain.n, 3))
    pos[:, 0] = x
    results = []
    for name, props in [("Reference", {}), ("CPU", {"Threads": "1"}), ("CPU", {"Threads": "2"})]:
        context = openmm.Context(cs.system, openmm.VerletIntegrator(0.001),
                                 openmm.Platform.getPlatformByName(name), props)
        context.setPositions(pos)
        for group in cs.present:
            state = context.getState(getEnergy=True, getForces=True,
                                     groups={cs.groups[group]})
            results.append((name, group, state.getPotentialEnergy()._value,
                            state.getForces(asNumpy=True)._value))
    assert {r[1] for r in results} == {"springs", "guard", "contacts"}
    reference = {group: (e, f) for name, group, e, f in results if name == "Reference"}
    for _name, group, energy, forces in results:
        assert energy == reference[group][0]
        np.testing.assert_array_equal(forces, reference[group][1])
    evaluate = engine_module.BandEvaluator(ws_chain, openmm.Platform.getPlatformByName("CPU"),
                                           {"Threads": "1"}, None, 1e6)
    assert evaluate.platform.getName() == "Reference"
    # its springs are the native HarmonicBondForce (the same numbers, test_openmm_system)
    assert isinstance(evaluate.system.getForce(0), openmm.HarmonicBondForce)


def test_band_evaluator_refuses_a_bad_stride(ws_chain, reference_platform):
    with pytest.raises(ValueError, match="stride"):
        engine_module.BandEvaluator(ws_chain, reference_platform, {}, None, 1e6, stride=0)


def test_the_minimiser_stage_runs_only_when_newton_did_not_converge(ws_chain):
    done = relax_openmm(ws_chain, platform="CPU")
    assert done.info["stages"]["minimizer"]["skipped"]
    assert done.info["stages"]["minimizer"]["iterations"] == 0
    short = relax_openmm(ws_chain, platform="Reference", max_iterations=2)
    assert not short.info["stages"]["minimizer"]["skipped"]
    assert short.info["stages"]["minimizer"]["iterations"] > 0


# --------------------------------------------------------------------- one vocabulary


@pytest.mark.parametrize("engine", ["openmm", "reference"])
def test_one_absolute_tolerance_for_both_engines(ws_chain, engine):
    default = relax(ws_chain, engine=engine)
    assert default.force_tolerance == pytest.approx(DEFAULT_RTOL * force_scale(ws_chain))
    loose = relax(ws_chain, engine=engine, tolerance=1e-3)
    assert loose.converged and loose.force_tolerance == 1e-3 and loose.max_force <= 1e-3
    assert loose.iterations < default.iterations


def test_state_repr_and_to_dict(ws_chain):
    state = relax(ws_chain, engine="reference")
    text = repr(state)
    assert text.startswith("RelaxedState(n=60, reference, converged") and len(text) < 200
    d = state.to_dict()
    assert d["converged"] is True and d["failure"] is None and d["n"] == 60
    assert d["max_force_kj_mol_nm"] == state.max_force and "x_nm" not in d
    assert len(state.to_dict(positions=True)["x_nm"]) == 60


def test_progress_reporter_logs_when_not_on_a_terminal(ws_chain, tmp_path):
    log = tmp_path / "log.txt"
    with open(log, "w") as f:
        relax(ws_chain, engine="openmm", steps=100, report_interval=25,
              reporters=[ProgressReporter(f, interval=0.0)])
    lines = log.read_text().splitlines()
    assert lines[0].startswith("relax: dynamics 25/100")
    assert any(line.startswith("relax: newton") for line in lines)
    assert lines[-1].startswith("relax: done in") and "converged" in lines[-1]


def test_reporters_see_an_abort(ws_chain, monkeypatch):
    calls = []

    class Spy(Reporter):
        def start(self, chain):
            calls.append("start")

        def finish(self, state):
            calls.append("finish")

        def abort(self):
            calls.append("abort")

    def boom(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(engine_module, "minimize", boom)
    with pytest.raises(RuntimeError, match="boom"):
        relax(ws_chain, engine="openmm", reporters=[Spy()])
    assert calls == ["start", "abort"]


# ------------------------------------------------------- issue 9: trust in the verdict


def _touching_chain(gap):
    """The issue's reproducer: two masses ``gap`` nm apart at the start."""
    x0 = initial_positions(200)
    x0[1] = x0[0] + gap
    return make_chain(watts_strogatz(200, 6, 0.7, rng=1), 0.9, x0=x0, cutoff=5.0, rng=2)


@pytest.mark.parametrize("engine", ["reference", "openmm"])
def test_a_near_touching_start_is_never_a_converged_garbage_state(engine):
    """Before the fix both engines returned converged=True, max_force 9.3e35 and
    dRg2 = 0: the round-off floor of the touching pair (~1e36) set the tolerance. Now
    the tolerance is capped, so the engines step on (~150 Newton steps: a gap grows by
    4/3 per step) to the true equilibrium."""
    chain = _touching_chain(1e-12)
    state = relax(chain, engine=engine)
    assert state.force_tolerance <= tolerance_cap(chain)
    assert state.converged and state.max_force <= state.force_tolerance
    assert state.delta_rg2 == pytest.approx(-0.5595, abs=1e-3)
    assert abs(state.delta_rg2 - exact_equilibrium(chain).delta_rg2) < DRG2


def test_a_near_touching_x_init_is_never_a_converged_garbage_state(ws_chain):
    x = ws_chain.x0.copy()
    x[1] = x[0] + 1e-13
    state = exact_equilibrium(ws_chain, x_init=x, max_iterations=5)
    assert not state.converged and state.max_force > tolerance_cap(ws_chain)
    assert state.failure.startswith("max force")
    full = exact_equilibrium(ws_chain, x_init=x)
    assert full.converged
    assert abs(full.delta_rg2 - exact_equilibrium(ws_chain).delta_rg2) < 1e-10


def test_tolerance_cap_bounds_the_round_off_rule():
    from openmm_chain.newton import force_tolerance

    chain = _touching_chain(1.0)
    nominal = DEFAULT_RTOL * force_scale(chain)
    cap = tolerance_cap(chain)
    assert cap == pytest.approx(1e-6 * force_scale(chain))
    assert force_tolerance(chain, 0.0) == nominal  # no floor: the nominal tolerance
    assert force_tolerance(chain, nominal / 16) == nominal  # a small floor changes nothing
    assert force_tolerance(chain, cap / 80) == pytest.approx(cap / 10)  # 8 x the floor
    assert force_tolerance(chain, 1e36) == cap  # a huge floor: never above the cap
    assert force_tolerance(chain, 1e36, tolerance=1.0) == 1.0  # the user's own bound
    # the bound follows the spring scale, not the repulsion's (eps / rc^3 = 1e9 here)
    stiff = make_chain(watts_strogatz(50, 4, 0.5, rng=1), 0.5, gamma=1e3, cutoff=1e-3, rng=2)
    assert tolerance_cap(stiff) == pytest.approx(1e-6 * force_scale(stiff))


def test_floor_tolerance_above_nominal_still_converges():
    """Stiff contacts far from the origin (|x| ~ 1e6 nm; at N = 2e4 |x| ~ 1e5 nm) put the round-off
    floor above the nominal tolerance: the state is held to the floor, well below the
    cap (measured at N = 2e4 with the paper's spacing: 9.5e-8 kJ/mol/nm, cap 6e-6)."""
    x0 = np.linspace(-1e6, 1e6, 1000)
    chain = make_chain(watts_strogatz(1000, 6, 0.7, rng=3), 0.9, x0=x0, cutoff=5.0, rng=4)
    nominal = DEFAULT_RTOL * force_scale(chain)
    state = exact_equilibrium(chain)
    assert state.converged and state.contacts > 0
    assert nominal < state.force_tolerance < 0.1 * tolerance_cap(chain)


def test_stiff_contacts_give_a_package_error_not_linalgerror():
    """``relax --n 500 --engine reference --cutoff 0.001`` raised numpy's LinAlgError
    ("leading minor not positive definite") before the fix."""
    chain = make_chain(make_network("ws", 500, k=6, p=0.7, rng=1), 0.9, cutoff=0.001, rng=2)
    state = exact_equilibrium(chain, max_iterations=40)
    assert not state.converged and state.ordered
    assert state.failure.startswith(("the banded Cholesky", "max force"))
    with pytest.raises(ConvergenceError, match="relax: "):
        exact_equilibrium(chain, max_iterations=40, raise_on_failure=True)


def test_a_failed_factorisation_is_a_numerical_failure(ws_chain, monkeypatch):
    from openmm_chain import newton

    real, calls = newton.BandedHessian.set_pairs, []

    def fails_later(self, W):
        calls.append(1)
        if len(calls) > 3:
            raise np.linalg.LinAlgError("7-th leading minor not positive definite")
        return real(self, W)

    monkeypatch.setattr(newton.BandedHessian, "set_pairs", fails_later)
    state = exact_equilibrium(ws_chain)
    assert not state.converged and np.all(np.isfinite(state.x))
    assert state.failure.startswith("the banded Cholesky factorisation of the Hessian "
                                    "failed in floating point (7-th leading minor")
    calls.clear()
    with pytest.raises(ConvergenceError, match="relax: the banded Cholesky"):
        exact_equilibrium(ws_chain, raise_on_failure=True)


def test_stiff_springs_keep_the_guard_below_the_contacts():
    """gamma = 1e6 puts contact gaps (~5e-3 nm) below the old guard gap (1e-3 of the
    spacing = 1e-2 nm): the OpenMM engine rejected a valid equilibrium as "max force
    8.95e-04 > tolerance 3.37e-02", a false reason."""
    chain = make_chain(make_network("ws", 500, k=6, p=0.7, rng=1), 0.9, gamma=1e6, rng=2)
    exact = exact_equilibrium(chain)
    state = relax_openmm(chain)
    assert exact.converged and state.converged, state.failure
    assert state.guard_gap < exact.min_gap < 1e-3 * chain.spacing
    assert abs(state.delta_rg2 - exact.delta_rg2) < 1e-9


def test_the_failure_reason_is_true(ws_chain):
    # a guard set above the contact gaps: the reason names the guard, not the force
    state = relax_openmm(ws_chain, platform="Reference", guard_gap=1.0, max_iterations=20)
    assert not state.converged
    assert state.failure.startswith("the order guard is active")
    with pytest.raises(OrderingError, match="try a smaller guard_gap"):
        relax_openmm(ws_chain, platform="Reference", guard_gap=1.0, max_iterations=20,
                     raise_on_failure=True)


def test_substep_budget_hands_over_to_newton():
    """A spent substep budget stops the dynamics; the Newton path shows the rest."""
    chain = make_chain(make_network("eh", 300, hubs=3, p=0.0, rng=1), 0.99, rng=2)
    frames = FrameReporter()
    state = relax_openmm(chain, steps=500, report_interval=10, max_substeps=600,
                         reporters=[frames])
    dyn = state.info["stages"]["dynamics"]
    assert state.converged
    assert dyn["substeps"] == 600 and dyn["stopped"] == "substep budget"
    assert 0 < state.steps < 500 and state.steps == dyn["steps"]
    assert frames.stages.count("newton") == state.info["stages"]["newton"]["iterations"] > 0
    assert frames.stages[-1] == "final" and np.all(np.diff(frames.times) > 0)
    assert frames.times[frames.stages.index("newton") - 1] == pytest.approx(dyn["time_ps"])


@pytest.mark.slow
def test_end_hub_trajectory_costs_seconds_not_minutes(tmp_path):
    """``relax --network eh --trajectory eh.h5`` (N = 2000, 500 steps) took 203 s: End-Hub
    chains needed ~140 substeps per step. With the default budget: a few seconds."""
    from openmm_chain.dynamics import substep_budget
    from openmm_chain.reporters import TrajectoryReporter
    from openmm_chain.trajectory import read_trajectory

    chain = make_chain(make_network("eh", 2000, hubs=3, p=0.2, rng=1), 0.9, rng=2)
    path = tmp_path / "eh.h5"
    state = relax_openmm(chain, reporters=[TrajectoryReporter(path)])
    dyn = state.info["stages"]["dynamics"]
    assert state.converged and dyn["substeps"] <= substep_budget(500, 2000) == 2000
    times, positions = read_trajectory(path)
    assert positions.shape[0] > 10 and np.all(np.diff(times) > 0)


def test_no_repulsion_with_dynamics_relaxes_to_the_exact_equilibrium():
    """eps = 0 is a valid chain (issue 8): the adaptive dynamics then substep by the
    velocity rule alone, and no check complains about an eps the user never passed."""
    chain = make_chain(watts_strogatz(40, 4, 0.5, rng=3), 0.1, eps=0.0, rng=4)
    state = relax(chain, engine="openmm", steps=20)
    exact = relax(chain, engine="reference")
    assert state.converged and exact.converged
    assert state.steps == 20
    assert abs(state.delta_rg2 - exact.delta_rg2) < 1e-12
