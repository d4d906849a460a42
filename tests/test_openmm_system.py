"""The OpenMM System equals the NumPy laws (potentials.energy_and_forces).

Tolerance: relative 1e-10 on the Reference platform (double precision everywhere: the
differences are round-off of sums of ~1e4 terms). The CPU platform's bonded kernels are
double too, so the double-precision contact form of the repulsion matches to 1e-10 there.
"""

import numpy as np
import openmm
import pytest

from openmm_chain.openmm_system import (
    FORCE_GROUPS,
    GLOBAL_PARAMETERS,
    build_system,
    with_contacts,
)
from openmm_chain.potentials import default_guard_gap, energy_and_forces, pairs_within


def _eval(cs, x, platform, groups=None):
    context = openmm.Context(cs.system, openmm.VerletIntegrator(0.001), platform)
    pos = np.zeros((x.size, 3))
    pos[:, 0] = x
    context.setPositions(pos)
    kw = {} if groups is None else {"groups": groups}
    state = context.getState(getEnergy=True, getForces=True, **kw)
    energy = state.getPotentialEnergy().value_in_unit(openmm.unit.kilojoule_per_mole)
    forces = state.getForces(asNumpy=True).value_in_unit(
        openmm.unit.kilojoule_per_mole / openmm.unit.nanometer)
    return energy, np.asarray(forces), context


def _configurations(chain, rng):
    """Ordered configurations with contacts inside the cutoff, and one with the guard
    active (one gap below the guard gap)."""
    n = chain.n
    out = []
    for scale in (0.9, 0.5, 0.05):  # 0.05: gaps ~0.5 nm, many pairs within rc = 5
        gaps = chain.spacing * scale * rng.uniform(0.2, 1.8, n - 1)
        out.append(np.concatenate([[0.0], np.cumsum(gaps)]) + chain.x0[0])
    x = out[-1].copy()
    g0 = default_guard_gap(chain.spacing)
    x[n // 2 + 1:] -= (x[n // 2 + 1] - x[n // 2]) - 0.3 * g0  # guard active at n // 2
    out.append(x)
    return out


def test_energy_and_forces_match_numpy(ws_chain, reference_platform):
    rng = np.random.default_rng(3)
    cs = build_system(ws_chain)
    for x in _configurations(ws_chain, rng):
        energy, forces, _ = _eval(cs, x, reference_platform)
        e_ref, f_ref = energy_and_forces(ws_chain, x)
        assert energy == pytest.approx(e_ref, rel=1e-10)
        np.testing.assert_allclose(forces[:, 0], f_ref, rtol=0,
                                   atol=1e-10 * np.max(np.abs(f_ref)))
        assert np.all(forces[:, 1:] == 0.0)  # 1D: y and z forces exactly 0
        assert abs(forces[:, 0].sum()) <= 1e-9 * np.max(np.abs(f_ref))
    assert pairs_within(x, ws_chain.cutoff)[0].size > ws_chain.n  # contacts were tested


def test_guard_active_configuration_is_tested(ws_chain):
    x = _configurations(ws_chain, np.random.default_rng(3))[-1]
    g0 = default_guard_gap(ws_chain.spacing)
    assert np.min(np.diff(x)) < g0
    e_guard, _ = energy_and_forces(ws_chain, x)
    e_free, _ = energy_and_forces(ws_chain, x, guard_gap=False)
    assert e_guard > e_free


@pytest.mark.parametrize("platform_name", ["Reference", "CPU"])
def test_contact_pairs_form_is_the_same_function(ws_chain, platform_name):
    """Pairs moved into the double-precision CustomBondForce (and out of the nonbonded
    force, or with no nonbonded force at all) give the same energy and forces."""
    platform = openmm.Platform.getPlatformByName(platform_name)
    x = _configurations(ws_chain, np.random.default_rng(4))[2]
    pi, pj = pairs_within(x, 1.2 * ws_chain.cutoff)
    e_ref, f_ref = energy_and_forces(ws_chain, x)
    for nonbonded in (True, False):
        cs = build_system(ws_chain, contact_pairs=np.c_[pi, pj], nonbonded=nonbonded)
        energy, forces, _ = _eval(cs, x, platform)
        assert energy == pytest.approx(e_ref, rel=1e-10)
        np.testing.assert_allclose(forces[:, 0], f_ref, rtol=0,
                                   atol=1e-10 * np.max(np.abs(f_ref)))


def test_force_groups_and_global_parameters(ws_chain, reference_platform):
    x = _configurations(ws_chain, np.random.default_rng(5))[3]
    cs = build_system(ws_chain)
    assert dict(cs.groups) == dict(FORCE_GROUPS)
    assert cs.xyz.shape == (ws_chain.n, 3) and np.all(cs.xyz[:, 1:] == 0)
    total, _, context = _eval(cs, x, reference_platform)
    parts = sum(context.getState(getEnergy=True, groups={g}).getPotentialEnergy()._value
                for g in cs.group_set())
    assert parts == pytest.approx(total, rel=1e-12)
    names = {context.getParameters().keys()[i] for i in range(len(context.getParameters()))}
    assert set(GLOBAL_PARAMETERS) <= names
    # a sweep changes gamma and eps without rebuilding
    context.setParameter("chain_gamma", 2.0 * ws_chain.gamma)
    context.setParameter("chain_eps", 3.0 * ws_chain.eps)
    energy = context.getState(getEnergy=True).getPotentialEnergy()._value
    from dataclasses import replace

    changed = replace(ws_chain, gamma=2.0 * ws_chain.gamma, eps=3.0 * ws_chain.eps)
    assert energy == pytest.approx(energy_and_forces(changed, x)[0], rel=1e-10)


def test_no_guard_and_masses(ws_chain):
    cs = build_system(ws_chain, guard_gap=False, masses=2.5)
    assert cs.guard_gap is None and "guard" not in cs.present
    assert cs.system.getParticleMass(0)._value == 2.5


@pytest.mark.parametrize("kwargs, match", [
    ({"guard_gap": -1.0}, "guard_gap"),
    ({"guard_k": 0.0}, "guard_k"),
    ({"masses": -1.0}, "masses"),
    ({"masses": [1.0, 2.0]}, "masses"),
    ({"contact_pairs": [[0, 0]]}, "contact_pairs"),
    ({"contact_pairs": [[0, 10_000]]}, "contact_pairs"),
])
def test_bad_input(ws_chain, kwargs, match):
    with pytest.raises(ValueError, match=match):
        build_system(ws_chain, **kwargs)


@pytest.mark.parametrize("platform_name", ["Reference", "CPU"])
def test_with_contacts_grows_the_list_in_place(ws_chain, platform_name):
    """Pairs added in two batches (as the Newton stage does) give the model's energy and
    forces; the System is extended in place, older Contexts keep their forces."""
    platform = openmm.Platform.getPlatformByName(platform_name)
    x = _configurations(ws_chain, np.random.default_rng(4))[2]
    pi, pj = pairs_within(x, 1.2 * ws_chain.cutoff)
    pairs = np.c_[pi, pj]
    cs = build_system(ws_chain, nonbonded=False)
    e_springs, _, old = _eval(cs, x, platform)
    half = pairs.shape[0] // 2
    cs = with_contacts(with_contacts(cs, pairs[:half]), pairs[half:])
    assert cs.contact_pairs.shape == pairs.shape and "contacts" in cs.present
    energy, forces, _ = _eval(cs, x, platform)
    e_ref, f_ref = energy_and_forces(ws_chain, x)
    assert energy == pytest.approx(e_ref, rel=1e-10)
    np.testing.assert_allclose(forces[:, 0], f_ref, rtol=0, atol=1e-10 * np.max(np.abs(f_ref)))
    assert old.getState(getEnergy=True).getPotentialEnergy()._value == pytest.approx(
        e_springs, rel=1e-12)
    with pytest.raises(ValueError, match="pairs"):
        with_contacts(cs, [[3, 2]])


def test_contact_band_holds_each_offset_once_per_left_mass():
    from openmm_chain.openmm_system import contact_band

    system = contact_band(5, 3, 1.0, 2.0)
    assert system.getNumParticles() == 8 and system.getNumForces() == 3
    for offset in (1, 2, 3):  # one force per offset, in force group offset - 1
        contacts = system.getForce(offset - 1)
        assert contacts.getName() == "contacts" and contacts.getForceGroup() == offset - 1
        pairs = [tuple(contacts.getBondParameters(b)[:2])
                 for b in range(contacts.getNumBonds())]
        assert pairs == [(p, p + offset) for p in range(5)]
    # from offset 32 on, one group holds them all (OpenMM has 32)
    wide = contact_band(1, 34, 1.0, 2.0)
    assert [wide.getForce(k).getForceGroup() for k in (0, 30, 31, 32, 33)] == \
        [0, 30, 31, 31, 31]
    with pytest.raises(ValueError, match="stride, band: expected integers >= 1"):
        contact_band(0, 3, 1.0, 2.0)


@pytest.mark.parametrize("gamma", [1.0, 0.37, 2.9])
def test_harmonic_springs_are_the_custom_springs_bit_for_bit(reference_platform, gamma):
    # HarmonicBondForce with k = gamma / l: 0.5 k = (0.5 gamma) / l and k (r - l) =
    # (0.5 gamma / l) (2 (r - l)) exactly, so the same energies and forces to the last bit
    from openmm_chain.chain import Chain
    from openmm_chain.openmm_system import (
        harmonic_spring_force,
        spring_force,
        unit_mass_system,
    )

    rng = np.random.default_rng(5)
    n = 300
    x0 = np.cumsum(rng.uniform(0.5, 15.0, n))
    ring = np.c_[np.arange(n - 1), np.arange(1, n)]  # connected, plus random long links
    edges = np.unique(np.sort(np.r_[ring, rng.integers(0, n, (900, 2))], axis=1), axis=0)
    edges = edges[edges[:, 0] < edges[:, 1]]
    chain = Chain.from_edges(x0, edges, rest_length=rng.uniform(0.3, 2.0, len(edges))
                             * (x0[edges[:, 1]] - x0[edges[:, 0]]), gamma=gamma)
    states = (x0, 0.3 * x0, np.sort(rng.normal(0.0, 5.0 * n, n)), rng.normal(0.0, 50.0, n))
    results = []
    for make in (spring_force, harmonic_spring_force):
        system = unit_mass_system(n)
        system.addForce(make(chain))
        assert system.getForce(0).getName() == "springs"
        context = openmm.Context(system, openmm.VerletIntegrator(0.001), reference_platform)
        for x in states:
            pos = np.zeros((n, 3))
            pos[:, 0] = x
            context.setPositions(pos)
            state = context.getState(getEnergy=True, getForces=True)
            results.append((state.getPotentialEnergy()._value,
                            state.getForces(asNumpy=True)._value))
    custom, harmonic = results[:4], results[4:]
    for (e_c, f_c), (e_h, f_h) in zip(custom, harmonic):
        assert e_h == e_c
        np.testing.assert_array_equal(f_h, f_c)


def test_bonds_are_added_through_the_swig_object_or_the_proxy():
    from openmm_chain.openmm_system import _add_bonds, _swig_self

    force = openmm.HarmonicBondForce()
    assert _swig_self(force) is force.this
    plain = object()
    assert _swig_self(plain) is plain  # no SWIG object: the proxy itself
    _add_bonds(force, [0, 2], [1, 3], [1.5, 2.5], [10.0, 20.0])
    assert force.getNumBonds() == 2
    p1, p2, length, k = force.getBondParameters(1)
    assert (p1, p2, length._value, k._value) == (2, 3, 2.5, 20.0)


def test_unit_mass_systems_are_independent_copies(reference_platform):
    from openmm_chain.openmm_system import unit_mass_system

    first = unit_mass_system(7)
    first.addForce(openmm.CustomBondForce("r"))
    second = unit_mass_system(7)  # a copy of the same kept template
    assert second.getNumForces() == 0 and first.getNumForces() == 1
    assert second.getNumParticles() == 7
    assert second.getParticleMass(6).value_in_unit(openmm.unit.amu) == 1.0
    del first  # the template and the other copy live on
    context = openmm.Context(second, openmm.VerletIntegrator(0.001), reference_platform)
    context.setPositions(np.zeros((7, 3)))
    assert context.getState(getEnergy=True).getPotentialEnergy()._value == 0.0
