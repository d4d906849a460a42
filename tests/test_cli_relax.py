"""The ``openmm-chain relax`` subcommand: engine options, trajectory, plot, errors."""

import numpy as np
import pytest

from openmm_chain.cli import main
from openmm_chain.trajectory import read_trajectory

SMALL = ["relax", "--network", "ws", "--n", "60", "--dmax", "0.9", "--seed", "3"]


def test_relax_openmm_writes_trajectory_and_plot(tmp_path, capsys):
    traj, png = tmp_path / "r.h5", tmp_path / "r.png"
    rc = main(SMALL + ["--platform", "CPU", "--steps", "100", "--report-interval", "25",
                       "--trajectory", str(traj), "--plot-relaxation", str(png)])
    out = capsys.readouterr().out
    assert rc == 0
    assert "openmm (CPU, mixed)" in out and "order held   yes" in out
    times, positions = read_trajectory(traj)
    # start, 4 frames of the dynamics, the Newton path (>= 1 step), the final state
    assert positions.shape[0] > 6 and positions.shape[1] == 60
    np.testing.assert_allclose(times[:5], [0.0, 0.25, 0.5, 0.75, 1.0], rtol=1e-6)
    assert "dynamics     100 of 100 steps\n" in out
    assert png.stat().st_size > 0


def test_default_engine_is_openmm(capsys):
    assert main(SMALL + ["--steps", "0"]) == 0
    assert "engine       openmm" in capsys.readouterr().out


def test_reference_engine_and_trials(capsys):
    assert main(SMALL + ["--engine", "reference", "--trials", "2"]) == 0
    assert "trials       2 converged of 2" in capsys.readouterr().out


def test_existing_files_need_overwrite(tmp_path, capsys):
    traj = tmp_path / "r.h5"
    traj.write_bytes(b"old")
    with pytest.raises(SystemExit) as exc:
        main(SMALL + ["--trajectory", str(traj)])
    assert exc.value.code == 2
    assert "--overwrite" in capsys.readouterr().err
    assert traj.read_bytes() == b"old"
    assert main(SMALL + ["--steps", "10", "--report-interval", "5", "--trajectory",
                         str(traj), "--overwrite"]) == 0
    assert read_trajectory(traj)[1].shape[0] > 4


@pytest.mark.parametrize("extra, match", [
    (["--platform", "Reference", "--precision", "single"], "precision"),
    (["--trajectory", "{tmp}/missing/r.h5"], "folder"),
    (["--trajectory", "{tmp}/r.txt"], "--trajectory"),
    (["--plot-relaxation", "{tmp}/missing/r.png"], "--plot-relaxation"),
    (["--engine", "reference", "--trajectory", "{tmp}/r.h5"], "engine openmm"),
    (["--trials", "2", "--trajectory", "{tmp}/r.h5"], "trials 1"),
    (["--threads", "0"], "threads"),
])
def test_bad_input_leaves_nothing(tmp_path, capsys, extra, match):
    extra = [e.format(tmp=tmp_path) for e in extra]
    with pytest.raises(SystemExit) as exc:
        main(SMALL + extra)
    assert exc.value.code == 2
    assert match in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_unknown_platform_is_refused_by_the_parser(capsys):
    with pytest.raises(SystemExit):
        main(SMALL + ["--platform", "Metal"])
    assert "invalid choice" in capsys.readouterr().err


@pytest.mark.parametrize("argv, match", [
    (["--seed", "-1"], "--seed: expected an integer >= 0, found -1"),
    (["--engine", "reference", "--platform", "CPU", "--threads", "2"],
     "--platform, --threads: options of the openmm engine"),
    (["--sigma", "0.1"], "--sigma: only the truncnorm prestrain has a width"),
    (["--precision", "double", "--platform", "CPU"],
     "precision: platform CPU accepts 'mixed', found 'double'"),
])
def test_relax_refuses_inconsistent_options(capsys, argv, match):
    with pytest.raises(SystemExit) as exc:
        main(["relax", "--n", "40", *argv])
    assert exc.value.code == 2
    assert match in capsys.readouterr().err


def test_relax_compares_with_the_theory_of_the_law_used(capsys):
    from openmm_chain.theory import psi_for_law

    code = main(["relax", "--n", "60", "--engine", "reference", "--prestrain", "truncnorm",
                 "--sigma", "0.3", "--dmax", "0.6"])
    out = capsys.readouterr().out
    assert code == 0
    expected = 1.0 / psi_for_law(0.6, "truncnorm", 0.3) ** 2 - 1.0
    assert f"theory       {expected:.6f} (1/psi^2 - 1, truncnorm prestrain)" in out


def test_relax_states_the_true_reason_of_a_failure(capsys):
    code = main(["relax", "--n", "60", "--engine", "reference", "--cutoff", "0.001"])
    out = capsys.readouterr().out
    assert code == 1
    assert "trials       0 converged of 1" in out
    assert "failure      " in out


def test_progress_is_logged_when_not_on_a_terminal(capsys):
    assert main(SMALL + ["--steps", "20", "--report-interval", "10"]) == 0
    err = capsys.readouterr().err
    assert "relax: dynamics 10/20" in err and "relax: done in" in err


# ------------------------------------------------------------------------- 2D and 3D

def test_relax_in_2d_with_dilution_and_trials(capsys):
    argv = ["relax", "--dim", "2", "--network", "triangular", "--z", "4.5", "--n", "200",
            "--dmax", "0.9", "--trials", "2", "--engine", "reference"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "network      triangular n=200" in out and "'z': 4.5" in out
    assert "trials       2 converged of 2" in out
    assert "certified    yes" in out and "order held" not in out
    # f = <dRg2> / (1/psi^2 - 1), printed with its standard error
    line = next(x for x in out.splitlines() if x.startswith("f  "))
    mean = float(next(x for x in out.splitlines() if x.startswith("dRg2")).split()[1])
    theory = float(next(x for x in out.splitlines() if x.startswith("theory")).split()[1])
    assert float(line.split()[1]) == pytest.approx(mean / theory, abs=1e-4)
    assert "+-" in line


def test_dim_picks_the_network_and_the_network_its_dim(capsys):
    assert main(["relax", "--dim", "3", "--n", "60", "--engine", "reference"]) == 0
    assert "network      fcc n=60" in capsys.readouterr().out
    assert main(["relax", "--network", "delaunay", "--dim", "3", "--n", "60", "--z", "6",
                 "--engine", "reference"]) == 0
    assert "'dim': 3" in capsys.readouterr().out
    assert main(["relax", "--dim", "1", "--n", "60", "--engine", "reference"]) == 0
    assert "network      ws n=60" in capsys.readouterr().out


@pytest.mark.parametrize("ext", [".h5", ".dcd"])
def test_relax_in_2d_writes_the_minimiser_path(tmp_path, capsys, ext):
    """2D goes through the reporters like 1D: the trajectory holds the start, every
    iteration of the minimiser and the certified minimum."""
    traj = tmp_path / f"r{ext}"
    assert main(["relax", "--dim", "2", "--n", "100", "--trajectory", str(traj)]) == 0
    assert f"trajectory   {traj}" in capsys.readouterr().out
    times, xyz = read_trajectory(traj, dim=3)
    assert xyz.shape[0] > 2 and xyz.shape[1:] == (100, 3)
    assert ext == ".dcd" or (times[0] == 0.0 and np.all(np.diff(times) > 0))
    assert xyz[:, :, 2].max() == 0.0  # a 2D network stays in the plane z = 0
    assert abs(xyz[-1, :, :2]).max() < abs(xyz[0, :, :2]).max()  # it contracted


@pytest.mark.parametrize("argv, match", [
    (["--dim", "3", "--network", "triangular"], r"--dim: expected 2 for --network "
                                                r"triangular \(a 2D network\), found --dim 3"),
    (["--dim", "2", "--network", "ws"], r"--dim: expected 1 for --network ws"),
    (["--network", "ws", "--z", "4"], r"--z: not a parameter of --network ws"),
    (["--dim", "2", "--z", "1.5"], r"--z: expected a number in \[2, inf\), found 1.5"),
    (["--dim", "2", "--shape", "hexagon"], r"argument --shape: invalid choice"),
    (["--dim", "2", "--plot-relaxation", "{tmp}/r.png"], r"expected --dim 1, found --dim 2"),
    (["--dim", "2", "--trials", "2", "--trajectory", "{tmp}/r.h5"], r"trials 1"),
])
def test_bad_input_in_2d_3d(tmp_path, capsys, argv, match):
    import re

    argv = [a.format(tmp=tmp_path) for a in argv]
    with pytest.raises(SystemExit) as exc:
        main(["relax", "--n", "60"] + argv)
    assert exc.value.code == 2
    assert re.search(match, capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == []


def test_scale_free_min_degree_is_shown_without_the_mean_degree_default(capsys):
    assert main(["relax", "--network", "sf", "--n", "200", "--min-degree", "3",
                 "--engine", "reference"]) == 0
    line = next(s for s in capsys.readouterr().out.splitlines() if s.startswith("network"))
    assert "'min_degree': 3.0" in line and "mean_degree" not in line
