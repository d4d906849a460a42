"""At home in OpenMM and mdtraj: the built system's Topology, positions and XML, a plain
``app.Simulation`` with standard reporters, a topology file beside every DCD that mdtraj
loads with it, and ``openmm.unit`` quantities accepted at the door."""

import numpy as np
import pytest

openmm = pytest.importorskip("openmm")
md = pytest.importorskip("mdtraj")
import openmm.app as app  # noqa: E402
import openmm.unit as u  # noqa: E402

from openmm_chain.chain import Chain, make_chain  # noqa: E402
from openmm_chain.networks import make_network, nearest_neighbour  # noqa: E402
from openmm_chain.openmm_system import build_system  # noqa: E402
from openmm_chain.relax import damped_integrator, relax  # noqa: E402
from openmm_chain.trajectory import (  # noqa: E402
    TrajectoryWriter,
    read_trajectory,
    topology_path,
    write_topology,
)


@pytest.fixture
def cs(ws_chain):
    return build_system(ws_chain)


def test_topology_positions_and_xml(cs, ws_chain):
    top = cs.topology
    assert isinstance(top, app.Topology)
    assert top.getNumAtoms() == ws_chain.n
    assert top.getNumBonds() == len({tuple(e) for e in ws_chain.edges.tolist()})
    assert cs.topology is top  # made once
    assert isinstance(cs.mdtraj_topology, md.Topology)
    assert cs.mdtraj_topology.n_atoms == ws_chain.n
    pos = cs.positions
    assert u.is_quantity(pos) and pos.unit == u.nanometer
    np.testing.assert_array_equal(pos.value_in_unit(u.angstrom)[:, 0], 10 * ws_chain.x0)
    back = openmm.XmlSerializer.deserialize(cs.serialize())
    assert back.getNumParticles() == ws_chain.n
    assert back.getNumForces() == cs.system.getNumForces()


def test_plain_simulation_with_standard_reporters(cs, ws_chain, reference_platform, tmp_path):
    # The README's recipe: the package's System in openmm.app, the user's own reporters.
    integrator = damped_integrator(0.01, 1.0, ws_chain.n)
    sim = app.Simulation(cs.topology, cs.system, integrator, reference_platform)
    sim.context.setPositions(cs.positions)
    log, dcd = tmp_path / "log.csv", tmp_path / "run.dcd"
    sim.reporters.append(app.StateDataReporter(str(log), 10, step=True, potentialEnergy=True))
    sim.reporters.append(app.DCDReporter(str(dcd), 10))
    e0 = sim.context.getState(getEnergy=True).getPotentialEnergy()
    sim.step(50)
    sim.reporters.clear()  # closes nothing: DCDReporter flushes per frame
    e1 = sim.context.getState(getEnergy=True).getPotentialEnergy()
    assert e1 < e0  # damped dynamics lowers the energy
    assert len(log.read_text().splitlines()) == 1 + 5
    cif = write_topology(tmp_path / "run.cif", cs)
    traj = md.load(str(dcd), top=str(cif))
    assert traj.n_frames == 5 and traj.n_atoms == ws_chain.n
    x = sim.context.getState(getPositions=True).getPositions(asNumpy=True)
    np.testing.assert_allclose(traj.xyz[-1, :, 0], x.value_in_unit(u.nanometer)[:, 0],
                               rtol=1e-6)


def test_dcd_gets_a_topology_file_mdtraj_loads(tmp_path):
    # N = 2000: positions reach 1e4 nm = 1e5 Angstrom, beyond what PDB can hold.
    chain = make_chain(make_network("ws", 2000, k=4, p=0.5, rng=1), 0.5, rng=2)
    path = tmp_path / "run.dcd"
    with TrajectoryWriter(path, chain) as w:
        w.write(chain.x0, 0.0)
        w.write(0.9 * chain.x0, 1.0)
    cif = topology_path(path)
    assert cif == tmp_path / "run.cif" and cif.is_file()
    traj = md.load(str(path), top=str(cif))
    assert traj.n_atoms == 2000 and traj.n_frames == 2
    assert traj.topology.n_bonds == len({tuple(e) for e in chain.edges.tolist()})
    np.testing.assert_allclose(traj.xyz[1, :, 0], 0.9 * chain.x0, rtol=1e-6)
    # the topology file alone holds the initial positions, unscaled
    first = md.load(str(cif))
    np.testing.assert_allclose(first.xyz[0, :, 0], chain.x0, rtol=1e-6)
    assert np.abs(first.xyz).max() * 10 > 9999.999  # out of PDB's range
    np.testing.assert_allclose(read_trajectory(path)[1][1], 0.9 * chain.x0, rtol=1e-6)


def test_dcd_topology_file_is_not_overwritten(tmp_path, ws_chain):
    (tmp_path / "run.cif").write_text("mine")
    with pytest.raises(ValueError, match=r"trajectory topology: .*run.cif' exists"):
        TrajectoryWriter(tmp_path / "run.dcd", ws_chain)
    assert (tmp_path / "run.cif").read_text() == "mine"


def test_write_topology_positions_and_checks(tmp_path, ws_chain):
    path = write_topology(tmp_path / "a.cif", ws_chain, positions=2 * ws_chain.x0 * u.nanometer)
    np.testing.assert_allclose(md.load(str(path)).xyz[0, :, 0], 2 * ws_chain.x0, rtol=1e-6)
    with pytest.raises(ValueError, match="exists"):
        write_topology(path, ws_chain)
    with pytest.raises(ValueError,
                       match=r"positions: expected an array of shape \(60,\) or \(60, d\)"):
        write_topology(path, ws_chain, positions=np.zeros((3, 3)), overwrite=True)


# -- openmm.unit quantities at the door ----------------------------------------------------

KJ_NM = u.kilojoule_per_mole / u.nanometer


def test_make_chain_accepts_quantities():
    graph = nearest_neighbour(6)
    plain = make_chain(graph, 0.5, gamma=2.0, eps=0.5, cutoff=4.0, rng=1)
    quant = make_chain(graph, 0.5, gamma=2.0 * KJ_NM, eps=0.5 * u.kilojoule_per_mole
                       * u.nanometer ** 2, cutoff=40.0 * u.angstrom, rng=1)
    assert (quant.gamma, quant.eps, quant.cutoff) == (plain.gamma, plain.eps, plain.cutoff)
    kcal = make_chain(graph, 0.5, gamma=1.0 * u.kilocalorie_per_mole / u.angstrom, rng=1)
    assert kcal.gamma == pytest.approx(41.84)
    x0 = np.linspace(0.0, 50.0, 6)
    assert make_chain(graph, 0.5, x0=x0 * u.nanometer, rng=1).x0.tolist() == x0.tolist()


def test_from_edges_accepts_quantities():
    x0, edges, delta = np.arange(4.0) * 10, [(0, 1), (1, 2), (2, 3)], np.zeros(3)
    chain = Chain.from_edges(x0 * u.nanometer, edges, delta, gamma=1.0 * KJ_NM,
                             cutoff=0.5 * u.nanometer)
    assert chain.gamma == 1.0 and chain.cutoff == 0.5 and chain.x0.tolist() == x0.tolist()


def test_build_system_accepts_quantities(ws_chain):
    cs = build_system(ws_chain, guard_gap=1.0 * u.angstrom, masses=2.0 * u.dalton,
                      guard_k=10.0 * u.kilojoule_per_mole / u.nanometer ** 2)
    assert cs.guard_gap == pytest.approx(0.1) and cs.guard_k == 10.0
    assert cs.system.getParticleMass(0).value_in_unit(u.dalton) == 2.0


def test_relax_tolerance_accepts_quantities(ws_chain):
    tol = 1e-6 * u.kilocalorie_per_mole / u.angstrom  # 4.184e-5 kJ/mol/nm
    state = relax(ws_chain, engine="openmm", platform="Reference", tolerance=tol)
    assert state.force_tolerance == pytest.approx(4.184e-5)
    assert state.converged and state.max_force <= 4.184e-5


@pytest.mark.parametrize("call, message", [
    (lambda: make_chain(nearest_neighbour(4), 0.5, gamma=1.0 * u.nanometer),
     r"gamma: expected a quantity in kJ/mol/nm \(or a plain number in kJ/mol/nm\), found "
     r"one in nm"),
    (lambda: make_chain(nearest_neighbour(4), 0.5, cutoff=1.0 * u.picosecond),
     "cutoff: expected a quantity in nm"),
    (lambda: relax(make_chain(nearest_neighbour(4), 0.5, rng=1), engine="openmm",
                   tolerance=1.0 * u.kilojoule_per_mole),
     "tolerance: expected a quantity in kJ/mol/nm"),
])
def test_quantity_in_the_wrong_unit_is_refused(call, message):
    with pytest.raises(TypeError, match=message):
        call()


def test_cli_dcd_trajectory_comes_with_its_topology_file(tmp_path, capsys):
    from openmm_chain.cli import main

    dcd = tmp_path / "run.dcd"
    assert main(["relax", "--n", "60", "--engine", "openmm", "--platform", "Reference",
                 "--steps", "10", "--report-interval", "5", "--trajectory", str(dcd)]) == 0
    assert f"topology     {tmp_path / 'run.cif'}" in capsys.readouterr().out
    traj = md.load(str(dcd), top=str(tmp_path / "run.cif"))
    # start, 2 frames of the dynamics, the Newton path, the final state
    assert traj.n_atoms == 60 and traj.n_frames > 4
