"""The command line as a whole: parser errors, help text, options that do not apply, and
every output checked before any work starts."""

import importlib
import re

import pytest

from openmm_chain import reproduce
from openmm_chain.cli import build_parser, main
from openmm_chain.store import ResultsStore
from openmm_chain.sweep import Sweep


def _usage_error(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


@pytest.fixture
def no_relax(monkeypatch):
    """Fail the test if a relaxation would start."""
    relax_module = importlib.import_module("openmm_chain.relax")

    def started(*args, **kwargs):
        raise AssertionError("a relaxation started despite bad input")

    monkeypatch.setattr(relax_module, "relax", started)


@pytest.fixture
def no_children(monkeypatch):
    from openmm_chain import bench

    def started(*args, **kwargs):
        raise AssertionError("a benchmark child started despite bad input")

    monkeypatch.setattr(bench, "_run_child", started)


# -- the parser ------------------------------------------------------------------------------

def test_unknown_option_is_named_not_a_missing_command(capsys):
    err = _usage_error(["--bogus"], capsys)
    assert "unrecognized arguments: --bogus" in err and "required" not in err


def test_no_command(capsys):
    assert "expected a command: relax, reproduce, bench" in _usage_error([], capsys)


@pytest.mark.parametrize("command", ["relax", "reproduce", "bench"])
def test_help_shows_defaults_units_description_and_examples(command, capsys):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    out = capsys.readouterr().out
    assert "examples:" in out and f"openmm-chain {command}" in out.split("examples:")[1]
    sub = build_parser()._subparsers._group_actions[0].choices[command]
    assert sub.description
    for action in sub._actions:  # every option has help
        assert action.help, f"{command} {action.option_strings} has no help"
    if command in ("relax", "reproduce"):
        assert "--precision {double,mixed}" in out
        assert "kJ/mol/nm" in out
    if command == "relax":
        assert re.search(r"--dmax DMAX\s+prestrain bound, in \(0, 1\).*\(default: 0\.9\)",
                         " ".join(out.split()))
        assert "(default 0.7 for ws, 0.2 for eh)" in " ".join(out.split())


# -- relax: options that do not apply ---------------------------------------------------------

@pytest.mark.parametrize("argv, message", [
    (["--network", "sf", "--p", "0.3"],
     "--p: not a parameter of --network sf (scale-free"),
    (["--network", "nn", "--k", "4", "--hubs", "2"],
     "--k, --hubs: not a parameter of --network nn"),
    (["--network", "ws", "--exponent", "3"], "--exponent: not a parameter of --network ws"),
    (["--n", "10", "--k", "12"], "--k: expected an integer <= 9, found 12"),
    (["--network", "eh", "--n", "3"], "--n: expected an integer >= 4 for --network eh"),
    (["--k", "5"], "argument --k: expected an even integer, found 5"),
    (["--p", "1.5"], r"argument --p: expected a number in [0, 1], found 1.5"),
    (["--eps", "-1"], r"argument --eps: expected a number in [0, inf), found -1.0"),
    (["--keep", "both"], "argument --keep: invalid choice: 'both'"),
])
def test_relax_refuses_parameters_that_do_not_apply(argv, message, capsys, no_relax):
    assert message in _usage_error(["relax", *argv], capsys)


def test_relax_accepts_eps_zero(capsys):
    # no repulsion: a valid model (at small dmax the springs alone keep the order)
    assert main(["relax", "--n", "40", "--engine", "reference", "--eps", "0",
                 "--dmax", "0.1"]) == 0
    assert "network      ws n=40 {'k': 6, 'p': 0.7, 'tries': 100}" in capsys.readouterr().out


# -- every output checked before the work -------------------------------------------------

@pytest.mark.parametrize("option, value, message", [
    ("--trajectory", "{file}/t.h5", "is a file, not a folder"),
    ("--plot-relaxation", "{file}/p.png", "is a file, not a folder"),
    ("--trajectory", "{dir}", "expected a file path, found the folder"),
    ("--plot-relaxation", "{tmp}/p.xyz", "--plot-relaxation: expected a file ending in one"),
])
def test_relax_outputs_are_checked_before_the_work(option, value, message, tmp_path, capsys,
                                                    no_relax):
    (tmp_path / "afile").write_text("x")
    (tmp_path / "d.h5").mkdir()
    value = value.format(file=tmp_path / "afile", dir=tmp_path / "d.h5", tmp=tmp_path)
    err = _usage_error(["relax", "--n", "40", option, value, "--overwrite"], capsys)
    assert message in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "d.h5"]


@pytest.mark.parametrize("argv, message", [
    (["--csv", "{file}/b.csv"], "--csv: expected a path in an existing folder"),
    (["--csv", "{dir}"], "--csv: expected a file path, found the folder"),
    (["--plot", "{tmp}/b.xyz"], "--plot: expected a file ending in one of"),
    (["--plot", "{file}/b.png"], "is a file, not a folder"),
])
def test_bench_outputs_are_checked_before_the_work(argv, message, tmp_path, capsys,
                                                   no_children):
    (tmp_path / "afile").write_text("x")
    (tmp_path / "d.csv").mkdir()
    argv = [a.format(file=tmp_path / "afile", tmp=tmp_path, dir=tmp_path / "d.csv")
            for a in argv]
    err = _usage_error(["bench", "--engines", "reference", "--csv", str(tmp_path / "b.csv"),
                        "--plot", str(tmp_path / "b.png"), *argv], capsys)
    assert message in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "d.csv"]  # no .tmp


def test_write_csv_leaves_no_temporary_file(tmp_path):
    from openmm_chain.bench import BenchRow, write_csv

    row = BenchRow("ws-p0.7", 40, "reference", "numpy", 0.1, 0.1, 3, 80, 1, True, 1)
    (tmp_path / "b.csv").mkdir()  # os.replace onto a folder fails
    with pytest.raises(OSError):
        write_csv([row], tmp_path / "b.csv")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.csv"]


# -- reproduce ------------------------------------------------------------------------------

def test_reproduce_workers_are_capped(capsys):
    err = _usage_error(["reproduce", "--workers", "100000"], capsys)
    assert "argument --workers: expected at most" in err and "per core" in err


def test_reproduce_openmm_options_need_the_openmm_engine(capsys, tmp_path):
    err = _usage_error(["reproduce", "--engine", "reference", "--platform", "CPU",
                        "--out", str(tmp_path / "o")], capsys)
    assert "--platform: options of the openmm engine, found with --engine reference" in err
    assert list(tmp_path.iterdir()) == []


def test_reproduce_on_a_named_platform_records_it(monkeypatch, tmp_path, capsys):
    pytest.importorskip("openmm")
    monkeypatch.setattr(reproduce, "figure_sweeps", lambda f, quick=False: [
        Sweep.grid("fig1", "ws", [30], [0.9], 1, k=4, p=0.5)] if f == "1" else [])
    assert main(["reproduce", "--engine", "openmm", "--platform", "Reference", "--figure",
                 "1", "--workers", "1", "--no-progress", "--out", str(tmp_path)]) == 0
    assert "engine       openmm (Reference)" in capsys.readouterr().out
    with ResultsStore(tmp_path / "results.sqlite") as store:
        (row,) = store.rows()
        (run,) = store.runs()
    assert (row["platform"], row["precision"]) == ("Reference", "double")
    assert run["platform"] == "Reference"


def test_relax_prints_the_parameters_used(capsys):
    assert main(["relax", "--network", "sf", "--min-degree", "3", "--n", "200",
                 "--engine", "reference"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("network"))
    assert "'min_degree': 3.0" in line and "mean_degree" not in line
