"""The benchmark suite runs, writes its CSV and plot, and refuses bad input."""

import csv
import re

import pytest

from openmm_chain.bench import fitted_slopes, format_table, run_benchmark, write_csv
from openmm_chain.cli import main
from openmm_chain.errors import BenchmarkError


def test_tiny_benchmark_rows_and_csv(tmp_path):
    rows = run_benchmark(["ws-p0.7"], sizes=(40, 80), engines=("reference",), repeats=1,
                         progress=False)
    assert [(r.network, r.n, r.engine) for r in rows] == [("ws-p0.7", 40, "reference"),
                                                          ("ws-p0.7", 80, "reference")]
    assert all(r.converged and r.time_s > 0 and r.peak_rss_mb > 0 for r in rows)
    assert ("ws-p0.7", "reference") in fitted_slopes(rows)
    assert "ws-p0.7" in format_table(rows)
    path = tmp_path / "b.csv"
    write_csv(rows, path)
    with open(path) as fh:
        read = list(csv.DictReader(fh))
    assert [int(r["n"]) for r in read] == [40, 80]


def test_unknown_network_is_refused():
    with pytest.raises(ValueError, match="networks: expected names"):
        run_benchmark(["ws-p9"], sizes=(40,), engines=("reference",), progress=False)


def test_cli_bench_bad_repeats(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--repeats", "0", "--engines", "reference"])
    assert exc.value.code == 2
    assert "--repeats: expected an integer >= 1, found 0" in capsys.readouterr().err


def test_cli_bench_missing_folder(capsys, tmp_path):
    with pytest.raises(SystemExit):
        main(["bench", "--engines", "reference", "--csv", str(tmp_path / "no" / "b.csv")])
    assert "does not exist" in capsys.readouterr().err


# -- bad input is refused before any child starts and before anything is written ----------

@pytest.fixture
def no_children(monkeypatch):
    """Fail the test if a benchmark child process would start."""
    from openmm_chain import bench

    def started(*args, **kwargs):
        raise AssertionError("a benchmark child started despite bad input")

    monkeypatch.setattr(bench, "_run_child", started)


@pytest.mark.parametrize("dmax, message", [
    ("1.5", r"--dmax: expected a number in \(0, 1\), found 1.5"),
    ("0", r"--dmax: expected a number in \(0, 1\), found 0.0"),
    ("1", r"--dmax: expected a number in \(0, 1\), found 1.0"),
    ("nan", r"--dmax: expected a finite number in \(0, 1\), found nan"),
])
def test_cli_bench_bad_dmax(dmax, message, capsys, tmp_path, no_children):
    out = tmp_path / "b.csv"
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--engines", "reference", "--dmax", dmax, "--csv", str(out),
              "--plot", str(tmp_path / "b.png")])
    assert exc.value.code == 2
    assert re.search(message, capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == []


def test_cli_bench_unknown_platform(capsys, tmp_path, no_children):
    pytest.importorskip("openmm")
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--engines", "openmm", "--platform", "Foo",
              "--csv", str(tmp_path / "b.csv"), "--plot", str(tmp_path / "b.png")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "argument --platform: invalid choice: 'Foo'" in err and "Reference" in err
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_cli_bench_bad_seed(capsys, tmp_path, no_children):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--engines", "reference", "--seed", "-1",
              "--csv", str(tmp_path / "b.csv")])
    assert exc.value.code == 2
    assert "--seed: expected an integer >= 0, found -1" in capsys.readouterr().err


def test_run_benchmark_refuses_bad_arguments(no_children):
    kw = {"sizes": (40,), "engines": ("reference",), "progress": False}
    with pytest.raises(ValueError, match=r"dmax: expected a number in \(0, 1\), found 1.5"):
        run_benchmark(["ws-p0.7"], dmax=1.5, **kw)
    with pytest.raises(ValueError, match="repeats: expected an integer >= 1, found 0"):
        run_benchmark(["ws-p0.7"], repeats=0, **kw)
    with pytest.raises(ValueError, match="engines: expected one of"):
        run_benchmark(["ws-p0.7"], sizes=(40,), engines=("gromacs",), progress=False)
    pytest.importorskip("openmm")
    with pytest.raises(ValueError, match="platform: expected one of .* found 'Foo'"):
        run_benchmark(["ws-p0.7"], sizes=(40,), engines=("openmm",), progress=False,
                      openmm_options={"platform": "Foo"})


def test_failing_child_raises_benchmark_error():
    from openmm_chain.bench import _run_child
    from openmm_chain.errors import BenchmarkError, OpenMMChainError

    with pytest.raises(BenchmarkError,
                       match=r"benchmark case ws-p0.7 N=40 engine=gromacs failed in its "
                             r"child process: ValueError: engine: expected one of") as exc:
        _run_child("ws-p0.7", 40, "gromacs", 0.9, 1, 0, None, 120)
    assert isinstance(exc.value, OpenMMChainError)


def test_cli_bench_failing_case_exits_1_cleanly(capsys, tmp_path, monkeypatch):
    from openmm_chain import bench

    def fails(network, n, engine, *args):
        raise BenchmarkError(f"benchmark case {network} N={n} engine={engine} failed "
                                   "in its child process: ConvergenceError: no")

    monkeypatch.setattr(bench, "_run_child", fails)
    code = main(["bench", "--engines", "reference", "--sizes", "40", "--repeats", "1",
                 "--networks", "ws-p0.7", "--csv", str(tmp_path / "b.csv"),
                 "--plot", str(tmp_path / "b.png")])
    assert code == 1
    err = capsys.readouterr().err
    assert ("openmm-chain bench: BenchmarkError: benchmark case ws-p0.7 N=40 "
            "engine=reference") in err
    assert list(tmp_path.iterdir()) == []


def _fake_rows():
    from openmm_chain.bench import BenchRow

    return [BenchRow("ws-p0.7", n, "reference", "numpy", 1e-5 * n, 1e-5 * n, 10, 100.0, 1.0,
                     True, 1) for n in (40, 80)]


def test_cli_bench_keeps_existing_files_without_overwrite(capsys, tmp_path, monkeypatch):
    from openmm_chain import bench

    monkeypatch.setattr(bench, "run_benchmark", lambda *a, **k: _fake_rows())
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bench.csv").write_text("earlier run\n")
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--engines", "reference", "--sizes", "40", "--repeats", "1",
              "--networks", "ws-p0.7"])
    assert exc.value.code == 2
    assert "--csv: 'bench.csv' exists; expected a new file" in capsys.readouterr().err
    assert (tmp_path / "bench.csv").read_text() == "earlier run\n"
    assert not (tmp_path / "bench.png").exists()
    # --overwrite replaces both
    assert main(["bench", "--engines", "reference", "--sizes", "40", "80", "--repeats", "1",
                 "--networks", "ws-p0.7", "--overwrite"]) == 0
    assert (tmp_path / "bench.csv").read_text().startswith("network,")
    assert (tmp_path / "bench.png").read_bytes().startswith(b"\x89PNG")


def test_plot_scaling_draws_into_given_axes():
    import matplotlib.pyplot as plt

    from openmm_chain.bench import plot_scaling

    fig, ax = plt.subplots()
    assert plot_scaling(_fake_rows(), ax=ax) is fig
    assert len(ax.lines) == 1 and "slope 1.00" in ax.get_legend_handles_labels()[1][0]
    plt.close(fig)
