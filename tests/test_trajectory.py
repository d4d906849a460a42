"""Trajectory round trips (HDF5 default, DCD) and the output-path checks."""

import importlib

import numpy as np
import pytest

from openmm_chain.relax import relax_openmm
from openmm_chain.reporters import TrajectoryReporter
from openmm_chain.trajectory import (
    TrajectoryWriter,
    chain_topology,
    plot_relaxation,
    read_topology,
    read_trajectory,
)


def test_topology_one_atom_per_mass_one_bond_per_spring(ws_chain):
    top = chain_topology(ws_chain)
    assert top.n_atoms == ws_chain.n and top.n_bonds == ws_chain.m
    bonds = sorted((a.index, b.index) for a, b in top.bonds)
    assert bonds == sorted(map(tuple, ws_chain.edges.tolist()))


@pytest.mark.parametrize("ext", [".h5", ".dcd"])
def test_round_trip(tmp_path, ws_chain, ext):
    path = tmp_path / f"traj{ext}"
    rng = np.random.default_rng(0)
    frames = ws_chain.x0 + rng.normal(0, 1, (4, ws_chain.n))
    with TrajectoryWriter(path, ws_chain) as writer:
        for k, x in enumerate(frames):
            writer.write(x, 0.5 * k)
    times, positions = read_trajectory(path)
    assert positions.shape == frames.shape and positions.dtype == np.float64
    # float32 storage: relative 2^-24 (DCD: Angstrom float32, same relative precision)
    np.testing.assert_allclose(positions, frames, rtol=2**-23, atol=1e-6)
    if ext == ".h5":
        np.testing.assert_allclose(times, 0.5 * np.arange(4))
        top = read_topology(path)
        assert top.n_atoms == ws_chain.n and top.n_bonds == ws_chain.m
    else:
        assert np.all(np.isnan(times))
    # no temporary file left; a DCD has its topology file beside it
    expected = [path] if ext == ".h5" else [path.with_suffix(".cif"), path]
    assert sorted(tmp_path.iterdir()) == expected


def test_relaxation_writes_frames_and_final_state(tmp_path, ws_chain):
    path = tmp_path / "relax.h5"
    state = relax_openmm(ws_chain, platform="CPU", steps=200, report_interval=50,
                         reporters=[TrajectoryReporter(path)])
    times, positions = read_trajectory(path)
    newton = state.info["stages"]["newton"]["iterations"]
    # start, 4 frames of the dynamics, the Newton path, the final state
    assert positions.shape == (6 + newton, ws_chain.n)
    # the frames after the dynamics are at placeholder times one interval apart
    np.testing.assert_allclose(times, 0.5 * np.arange(6 + newton), rtol=1e-6)
    np.testing.assert_allclose(positions[0], ws_chain.x0, rtol=2**-23)
    np.testing.assert_allclose(positions[-1], state.x, rtol=2**-23, atol=1e-6)
    assert np.all(np.diff(positions, axis=1) > 0)  # every frame ordered


def test_existing_file_needs_overwrite(tmp_path, ws_chain):
    path = tmp_path / "t.h5"
    path.write_bytes(b"keep me")
    with pytest.raises(ValueError, match="exists"):
        TrajectoryReporter(path)
    assert path.read_bytes() == b"keep me"
    state = relax_openmm(ws_chain, platform="CPU", steps=10, report_interval=5,
                         reporters=[TrajectoryReporter(path, overwrite=True)])
    newton = state.info["stages"]["newton"]["iterations"]
    assert read_trajectory(path)[1].shape == (4 + newton, ws_chain.n)


def test_missing_folder_and_bad_extension(tmp_path, ws_chain):
    with pytest.raises(ValueError, match="folder"):
        TrajectoryReporter(tmp_path / "nope" / "t.h5")
    with pytest.raises(ValueError, match="extension"):
        TrajectoryReporter(tmp_path / "t.xyz")
    assert list(tmp_path.iterdir()) == []


def test_error_mid_run_leaves_nothing(tmp_path, ws_chain, monkeypatch):
    engine_module = importlib.import_module("openmm_chain.openmm_engine")

    path = tmp_path / "t.h5"

    def boom(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(engine_module, "minimize", boom)  # after the frames of stage (a)
    with pytest.raises(RuntimeError, match="boom"):
        relax_openmm(ws_chain, platform="CPU", steps=20, report_interval=5,
                     reporters=[TrajectoryReporter(path)])
    assert list(tmp_path.iterdir()) == []


def test_read_missing_file(tmp_path):
    with pytest.raises(ValueError, match="existing"):
        read_trajectory(tmp_path / "missing.h5")


def test_plot_relaxation(tmp_path):
    positions = np.cumsum(np.ones((6, 30)), axis=1)
    out = tmp_path / "p.png"
    fig = plot_relaxation(np.arange(6.0), positions, out, masses=5)
    assert out.stat().st_size > 0 and len(fig.axes[0].lines) == 5
    with pytest.raises(ValueError, match="exists"):
        plot_relaxation(np.arange(6.0), positions, out)
    # into the caller's axes, no file
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    assert plot_relaxation(np.arange(6.0), positions, ax=ax, masses=3) is fig
    assert len(ax.lines) == 3
    plt.close(fig)


# -- damaged files (issue 9, defect 9) ----------------------------------------------------

def _written(tmp_path, chain, ext, frames=10):
    path = tmp_path / f"t{ext}"
    with TrajectoryWriter(path, chain) as writer:
        for k in range(frames):
            writer.write(chain.x0 + k, 0.1 * k)
    return path


@pytest.mark.parametrize("keep", [0.5, 0.97])
def test_truncated_dcd_is_refused_not_read_short(tmp_path, ws_chain, keep):
    from openmm_chain.errors import TrajectoryFileError

    data = _written(tmp_path, ws_chain, ".dcd").read_bytes()
    cut = tmp_path / "cut.dcd"
    cut.write_bytes(data[:int(keep * len(data))])
    with pytest.raises(TrajectoryFileError, match=r"trajectory '.*cut\.dcd' is truncated: its "
                                                  r"DCD header counts 10 frames but the file "
                                                  r"holds [0-9] complete frame"):
        read_trajectory(cut)


@pytest.mark.parametrize("damage", ["truncate", "overwrite", "junk"])
@pytest.mark.parametrize("ext", [".h5", ".dcd"])
def test_damaged_trajectory_gives_a_package_error(tmp_path, ws_chain, ext, damage):
    from openmm_chain import OpenMMChainError

    data = bytearray(_written(tmp_path, ws_chain, ext).read_bytes())
    bad = tmp_path / f"bad{ext}"
    if damage == "truncate":
        data = data[: 60 if ext == ".dcd" else len(data) // 2]
    elif damage == "overwrite":
        start = 0 if ext == ".h5" else 4  # the HDF5 superblock, the DCD header tag
        data[start:start + 64] = np.random.default_rng(1).bytes(64)
    else:
        data = b"not a trajectory\n" * 50
    bad.write_bytes(bytes(data))
    with pytest.raises(OpenMMChainError, match=rf"trajectory '.*bad\{ext}' is not a readable "
                                               r"(HDF5|DCD) trajectory \(damaged, truncated"):
        read_trajectory(bad)
    if ext == ".h5":
        with pytest.raises(OpenMMChainError, match="is not a readable HDF5 trajectory"):
            read_topology(bad)


def test_complete_dcd_still_reads_every_frame(tmp_path, ws_chain):
    times, positions = read_trajectory(_written(tmp_path, ws_chain, ".dcd"))
    assert positions.shape == (10, ws_chain.n)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("ext", [".h5", ".dcd"])
def test_round_trip_in_d_dimensions(tmp_path, dim, ext):
    import mdtraj as md

    from openmm_chain.chain import make_chain
    from openmm_chain.spatial import lattice, positions

    graph = lattice(40, dim)
    chain = make_chain(graph, 0.5, x0=positions(graph), rng=1)
    rng = np.random.default_rng(dim)
    frames = chain.x0 + rng.normal(0, 1, (3, chain.n, dim))
    path = tmp_path / f"traj{ext}"
    with TrajectoryWriter(path, chain) as writer:
        for k, x in enumerate(frames):
            writer.write(x, 1.0 * k)
    times, xyz = read_trajectory(path, dim=dim)
    assert xyz.shape == frames.shape
    np.testing.assert_allclose(xyz, frames, rtol=2**-23, atol=1e-5)
    full = read_trajectory(path, dim=3)[1]
    if dim == 2:
        assert np.all(full[:, :, 2] == 0.0)  # the plane is z = 0 exactly
    if ext == ".h5":
        traj = md.load(str(path))
        assert traj.n_atoms == chain.n and traj.topology.n_bonds == chain.m
        bonds = sorted((a.index, b.index) for a, b in traj.topology.bonds)
        assert bonds == sorted(map(tuple, chain.edges.tolist()))
    else:  # the DCD's topology file: the pair loads in mdtraj, in d dimensions too
        traj = md.load(str(path), top=str(path.with_suffix(".cif")))
        np.testing.assert_allclose(traj.xyz[:, :, :dim], frames, rtol=2**-23, atol=1e-5)
        assert traj.topology.n_bonds == chain.m
    with pytest.raises(ValueError, match=r"x: expected an array of shape \(40,\) or \(40, d\)"):
        TrajectoryWriter(tmp_path / "bad.h5", chain).write(frames[0][:10], 0.0)
    with pytest.raises(ValueError, match=r"dim: expected an integer <= 3"):
        read_trajectory(path, dim=4)


def test_a_failed_topology_write_leaves_no_half_made_output(tmp_path, ws_chain, monkeypatch):
    """The DCD's topology file cannot be written: the error reaches the caller and no
    temporary trajectory, DCD or .cif is left behind (it once left the temporary DCD)."""
    import openmm_chain.trajectory as trajectory_module

    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(trajectory_module, "write_topology", fail)
    path = tmp_path / "run.dcd"
    with pytest.raises(OSError, match="disk full"):
        with TrajectoryWriter(path, ws_chain) as writer:
            writer.write(ws_chain.x0, 0.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == []
