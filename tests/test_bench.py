"""The benchmark suite runs, writes its CSV and plot, and refuses bad input."""

import csv
import re

import numpy as np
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

    def fails(network, n, engine, *args, **kwargs):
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


def test_engines_are_interleaved_repeat_by_repeat(monkeypatch):
    """Repeat r of a case runs the r-th seeded chain with every engine before repeat
    r + 1 starts (a load change falls on both engines); each child times one chain and
    is warmed up unless asked not to; the rows pool the children's relaxations."""
    from openmm_chain import bench

    calls = []

    def child(network, n, engine, dmax, repeats, seed, options, timeout, index=None,
              warmup=False):
        calls.append((n, index, engine, warmup))
        t = 1.0 + index + (0.5 if engine == "openmm" else 0.0)
        return {"network": network, "n": n, "engine": engine, "platform": "numpy",
                "time_s": t, "time_min_s": t, "iterations": 10.0, "peak_rss_mb": 100.0 + index,
                "rss_growth_mb": 1.0, "converged": True, "repeats": 1, "times": [t],
                "iteration_counts": [10 + index]}

    monkeypatch.setattr(bench, "_run_child", child)
    rows = run_benchmark(["ws-p0.7"], sizes=(40, 80), engines=("openmm", "reference"),
                         repeats=3, progress=False)
    assert calls[:6] == [(40, 0, "openmm", True), (40, 0, "reference", True),
                         (40, 1, "openmm", True), (40, 1, "reference", True),
                         (40, 2, "openmm", True), (40, 2, "reference", True)]
    assert len(calls) == 12
    by = {(r.n, r.engine): r for r in rows}
    assert by[40, "openmm"].time_s == 2.5 and by[40, "openmm"].time_min_s == 1.5
    assert by[40, "reference"].time_s == 2.0 and by[40, "openmm"].repeats == 3
    assert by[40, "openmm"].ratio_to_reference == pytest.approx(1.25)
    assert by[40, "openmm"].iterations == 11 and by[40, "openmm"].peak_rss_mb == 102.0
    calls.clear()
    run_benchmark(["ws-p0.7"], sizes=(40,), engines=("reference",), repeats=1,
                  warmup=False, progress=False)
    assert calls == [(40, 0, "reference", False)]


def test_run_case_warms_up_on_a_chain_no_repeat_uses(monkeypatch):
    """With warmup the child relaxes one more seeded chain first, untimed, and then only
    the repeat it was given; the timed chain is the same one as without warmup."""
    import sys

    from openmm_chain.bench import run_case

    relax_module = sys.modules["openmm_chain.relax"]  # the package exports relax()

    seen = []
    real = relax_module.relax

    def counting(chain, **kw):
        seen.append(chain.delta.copy())
        return real(chain, **kw)

    monkeypatch.setattr(relax_module, "relax", counting)
    warm = run_case("ws-p0.7", 40, "reference", repeats=3, index=1, warmup=True)
    assert len(seen) == 2 and warm["repeats"] == 1 and len(warm["times"]) == 1
    warmed, timed = seen[0], seen[1]
    seen.clear()
    run_case("ws-p0.7", 40, "reference", repeats=3)
    assert len(seen) == 3
    np.testing.assert_array_equal(timed, seen[1])  # the same chain as repeat 1
    assert not any(np.array_equal(warmed, d) for d in seen)
