"""The benchmark suite runs, writes its CSV and plot, and refuses bad input."""

import csv

import pytest

from openmm_chain.bench import fitted_slopes, format_table, run_benchmark, write_csv
from openmm_chain.cli import main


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
