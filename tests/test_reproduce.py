"""``openmm-chain reproduce``: choices, the command line's errors, and a tiny end-to-end run
(figure sweeps replaced by N = 30-60 ones) that writes every figure and the claims report."""

import importlib
import re
import sqlite3

import numpy as np
import pytest

from openmm_chain import claims, reproduce
from openmm_chain import sweep as sweep_mod
from openmm_chain.cli import main
from openmm_chain.store import ResultsStore
from openmm_chain.sweep import Sweep
from openmm_chain.theory import expected_delta_rg2

#: Every claim row of the report (ids), measured or not.
CLAIM_IDS = ["1", "2a", "2b", "2c", "2d", "2e", "3a", "3b", "3c", "4", "4b", "4c", "5a", "5b",
             "5c", "5a-hub", "5b-hub", "5c-hub", "5d", "6"]
BEYOND_IDS = ["B1", "B2", "B3"]


def tiny_figure_sweeps(figure, quick=False):
    t = 1 if quick else 2
    if figure == "1":
        return [Sweep.grid("fig1", "ws", [60], [0.5, 0.9], 1, keep_positions=True, k=6, p=0.7)]
    if figure == "2":
        return [Sweep.grid("fig2", "ws", [40, 60], [0.5, 0.9], t, k=[4, 6], p=0.7)]
    if figure == "3":
        return [Sweep.grid("fig3", "ws", [40, 60], [0.9], t + 1, k=6, p=[0.0, 0.1, 1.0])]
    if figure == "4":
        return [Sweep.grid("fig4", "sf", [40], [0.9], t + 1, exponent=[2.5, 3.0],
                           min_degree=3.0),
                Sweep.grid("fig4-mean", "sf", [40], [0.9], t + 1, exponent=[2.5, 3.0])]
    if figure == "5":
        return [Sweep.grid("fig5", "eh", [40, 60], [0.9], t, hubs=3, p=[0.0, 0.1, 1.0]),
                Sweep.grid("fig5-hub", "eh", [40, 60], [0.9], t, hubs=3, p=[0.1, 1.0],
                           keep="hub")]
    if figure == "6":
        return [Sweep.grid("fig6a", "nn", [40], [0.5, 0.9], t),
                Sweep.grid("fig6b", "ws", [40], [0.9], t, k=[4, 6], p=[0.0, 1.0]),
                Sweep.grid("fig6b", "nn", [40], [0.9], t)]
    raise ValueError(figure)


@pytest.fixture
def tiny(monkeypatch):
    monkeypatch.setattr(reproduce, "figure_sweeps", tiny_figure_sweeps)


# -- choices ---------------------------------------------------------------------------------

def test_documented_choices():
    assert reproduce.FIG2_RHO_AV == (2, 3, 4, 5)
    assert reproduce.DMAX_GRID == (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
    assert reproduce.P_GRID == tuple(round(0.1 * i, 10) for i in range(11))
    assert reproduce.FIG4_EXPONENTS[0] == 2.25 and reproduce.FIG4_EXPONENTS[-1] == 3.5
    for name in ("DMAX_GRID", "FIG2_RHO_AV", "P_GRID", "FIG4_EXPONENTS", "QUICK"):
        assert f"``{name}``" in reproduce.__doc__


def test_paper_trial_counts():
    counts = {f: sum(sw.n_trials for sw in reproduce.figure_sweeps(f)) for f in "12345"}
    # Figs. 4 and 5 in two readings of the generator each
    # (Fig. 5's second reading shares the p = 0 trials: nothing is rewired there)
    assert counts == {"1": 9, "2": 3 * 4 * 9 * 6, "3": 2 * 11 * 50, "4": 2 * 2 * 6 * 50,
                      "5": (11 + 10) * (35 + 16)}
    for fig5 in reproduce.figure_sweeps("5"):
        assert {pt.n: t for pt, t in fig5.entries} == {1000: 35, 2000: 16}


def test_figs_4_and_5_run_both_readings_of_the_generators():
    fig4 = reproduce.figure_sweeps("4")
    assert [sw.name for sw in fig4] == ["fig4", "fig4-mean"]
    assert {pt.get("min_degree") for pt, _ in fig4[0].entries} == {reproduce.FIG4_MIN_DEGREE}
    assert {pt.get("mean_degree") for pt, _ in fig4[1].entries} == {reproduce.FIG4_MEAN_DEGREE}
    assert reproduce.FIG4_MIN_DEGREE == 3.0 and reproduce.FIG4_MEAN_DEGREE == 6.0
    fig5 = reproduce.figure_sweeps("5")
    assert [sw.name for sw in fig5] == ["fig5", "fig5-hub"]
    # keep="node" is the default and not in the parameters: its trials keep their seeds
    assert all("keep" not in pt.param_dict for pt, _ in fig5[0].entries)
    assert {pt.get("keep") for pt, _ in fig5[1].entries} == {"hub"}
    assert min(pt.get("p") for pt, _ in fig5[1].entries) == 0.1  # p = 0 is shared
    for name in ("FIG4_MIN_DEGREE", "FIG4_MEAN_DEGREE", "FIG5_KEEP"):
        assert f"``{name}``" in reproduce.__doc__


def test_quick_trials_are_the_first_trials_of_the_full_run():
    for f in reproduce.FIGURES:
        full = {t.key for sw in reproduce.figure_sweeps(f) for t in sw.trials(1)}
        quick = {t.key for sw in reproduce.figure_sweeps(f, quick=True) for t in sw.trials(1)}
        assert quick <= full and len(quick) < len(full) or f == "1"


@pytest.mark.parametrize("text, expected", [
    ("all", ("1", "2", "3", "4", "5", "6")), ("3", ("3",)), ("2,3", ("2", "3")),
    ("beyond", ("6",)), (" 5 , 5", ("5",)),
])
def test_parse_figures(text, expected):
    assert reproduce.parse_figures(text) == expected


@pytest.mark.parametrize("bad", ["7", "0", "fig2", "", "1,x"])
def test_parse_figures_rejects(bad):
    # a library error, not argparse's: the command line turns it into a usage error
    with pytest.raises(ValueError, match="expected 1, 2, 3, 4, 5, 6"):
        reproduce.parse_figures(bad)


# -- command-line errors -------------------------------------------------------------------

@pytest.mark.parametrize("argv, message", [
    (["--figure", "7"], "argument --figure: expected 1, 2, 3, 4, 5, 6 .* found '7'"),
    (["--figure", "six"], "argument --figure: .* found 'six'"),
    (["--workers", "0"], "argument --workers: expected an integer >= 1, found 0"),
    (["--workers", "-1"], "argument --workers: expected an integer >= 1, found -1"),
    (["--workers", "two"], "argument --workers: expected an integer >= 1, found 'two'"),
    (["--engine", "gromacs"], "argument --engine: invalid choice"),
])
def test_cli_usage_errors(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--out", str(tmp_path), *argv])
    assert exc.value.code == 2
    assert re.search(message, capsys.readouterr().err)


def test_cli_corrupt_results_file(capsys, tmp_path):
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(np.random.default_rng(3).bytes(4096))
    code = main(["reproduce", "--engine", "reference", "--results", str(junk),
                 "--out", str(tmp_path)])
    assert code == 1
    assert "ResultsFileError: results file" in capsys.readouterr().err


def test_cli_other_schema_version(capsys, tmp_path):
    path = tmp_path / "old.sqlite"
    ResultsStore(path).close()
    con = sqlite3.connect(path)
    con.execute("UPDATE schema_version SET version = 0")
    con.commit()
    con.close()
    code = main(["reproduce", "--engine", "reference", "--results", str(path),
                 "--out", str(tmp_path)])
    assert code == 1
    assert "has schema version 0" in capsys.readouterr().err


def test_cli_unreachable_scheduler(capsys, monkeypatch, tmp_path, tiny):
    pytest.importorskip("distributed")
    monkeypatch.setattr(sweep_mod, "CONNECT_TIMEOUT_S", 1.0)
    code = main(["reproduce", "--engine", "reference", "--scheduler", "tcp://127.0.0.1:1",
                 "--out", str(tmp_path)])
    assert code == 1
    assert "could not reach the Dask scheduler at 'tcp://127.0.0.1:1'" in capsys.readouterr().err


def test_cli_engine_not_available(capsys, monkeypatch, tmp_path, tiny):
    # The package re-exports the function relax, which shadows the module name.
    engine_module = importlib.import_module("openmm_chain.openmm_engine")

    def missing(chain, **options):
        raise NotImplementedError("engine='openmm' is not implemented yet")

    monkeypatch.setattr(engine_module, "run_openmm", missing)
    # One trial runs in this process (no pool), so the patch applies.
    monkeypatch.setattr(reproduce, "figure_sweeps", lambda f, quick=False: [
        Sweep.grid("fig1", "ws", [30], [0.9], 1, k=4, p=0.5)] if f == "1" else [])
    code = main(["reproduce", "--engine", "openmm", "--figure", "1", "--workers", "1",
                 "--out", str(tmp_path)])
    assert code == 1
    assert "engine 'openmm' is not available" in capsys.readouterr().err


def _tree(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def test_cli_out_is_a_file(capsys, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    for out in (afile, afile / "sub"):
        with pytest.raises(SystemExit) as exc:
            main(["reproduce", "--engine", "reference", "--out", str(out)])
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert "--out: expected a folder (existing or new)" in err and str(afile) in err
        assert "Traceback" not in err
    assert _tree(tmp_path) == ["afile"] and afile.read_text() == "not a folder"


@pytest.mark.parametrize("seed", ["-1", "-20190404"])
def test_cli_negative_seed_is_refused_before_anything_is_created(seed, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--engine", "reference", "--seed", seed,
              "--out", str(tmp_path / "new")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"--seed: expected an integer >= 0, found {seed}" in err and "root_seed" not in err
    assert _tree(tmp_path) == []


def test_cli_results_in_missing_folder(capsys, tmp_path):
    missing = tmp_path / "missing" / "dir" / "r.sqlite"
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--engine", "reference", "--results", str(missing),
              "--out", str(tmp_path / "new")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--results: expected a path in an existing folder" in err
    assert str(missing.parent) in err and "does not exist" in err
    assert _tree(tmp_path) == []


def test_cli_results_is_a_folder(capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--engine", "reference", "--results", str(tmp_path),
              "--out", str(tmp_path / "new")])
    assert exc.value.code == 2
    assert "--results: expected an SQLite file path" in capsys.readouterr().err
    assert _tree(tmp_path) == []


def test_reproduce_rejects_bad_destination_before_creating_anything(tmp_path):
    with pytest.raises(ValueError, match="seed: expected an integer >= 0, found -1"):
        reproduce.reproduce(figures=["1"], engine="reference", seed=-1, out=tmp_path / "o")
    with pytest.raises(TypeError, match="seed: expected an integer"):
        reproduce.reproduce(figures=["1"], engine="reference", seed=1.5, out=tmp_path / "o")
    (tmp_path / "f").write_text("")
    with pytest.raises(ValueError, match="out: expected a folder"):
        reproduce.reproduce(figures=["1"], engine="reference", out=tmp_path / "f")
    with pytest.raises(ValueError, match="results: expected a path in an existing folder"):
        reproduce.reproduce(figures=["1"], engine="reference", out=tmp_path / "o",
                            results=tmp_path / "no" / "r.sqlite")
    assert _tree(tmp_path) == ["f"]


def test_new_out_folder_holds_the_default_results_file(tmp_path, monkeypatch):
    # --out (with missing parents) is created; the results file defaults to OUT/results.sqlite
    # or may be named inside that new folder.
    monkeypatch.setattr(reproduce, "figure_sweeps", lambda f, quick=False: [
        Sweep.grid("fig1", "ws", [30], [0.9], 1, k=4, p=0.5)] if f == "1" else [])
    out = tmp_path / "a" / "b"
    assert main(["reproduce", "--engine", "reference", "--figure", "1", "--workers", "1",
                 "--no-progress", "--out", str(out)]) == 0
    assert (out / "results.sqlite").is_file() and (out / "claims.md").is_file()
    other = tmp_path / "c"
    assert main(["reproduce", "--engine", "reference", "--figure", "1", "--workers", "1",
                 "--no-progress", "--out", str(other),
                 "--results", str(other / "mine.sqlite")]) == 0
    assert (other / "mine.sqlite").is_file() and not (other / "results.sqlite").exists()


# -- end to end --------------------------------------------------------------------------

def test_reproduce_end_to_end(tiny, tmp_path, capsys):
    code = main(["reproduce", "--engine", "reference", "--workers", "2", "--no-progress",
                 "--out", str(tmp_path)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "computed" in printed and "claims.md" in printed
    from openmm_chain.plots import FIGURE_FILES

    for name in FIGURE_FILES.values():
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000
        assert (tmp_path / f"{name}.pdf").stat().st_size > 5_000
    md = (tmp_path / "claims.md").read_text()
    rows = [line.split("|")[1].strip() for line in md.splitlines()
            if line.startswith("| ") and not line.startswith("| #")]
    for cid in CLAIM_IDS + BEYOND_IDS:
        assert cid in rows, f"claim {cid} missing from the report"
    assert "engine: **reference**" in md and "wall time" in md and "not converged" in md
    from openmm_chain.provenance import describe, machine

    assert f"- machine: {describe(machine())}" in md  # the machine that made the trials

    # Run again: everything is reused, nothing duplicated, the run is recorded.
    summary = reproduce.reproduce(engine="reference", workers=1, out=tmp_path)
    assert summary["report"].computed == 0 and summary["report"].reused > 0
    with ResultsStore(tmp_path / "results.sqlite") as store:
        assert store.duplicates() == 0 and len(store.runs()) == 2


def test_reproduce_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="figure: expected one of"):
        reproduce.reproduce(figures=["9"], out=tmp_path)
    with pytest.raises(ValueError, match="workers: expected an integer >= 1, found 0"):
        reproduce.reproduce(figures=["1"], workers=0, engine="reference", out=tmp_path)
    with pytest.raises(ValueError, match="engine: expected one of"):
        reproduce.reproduce(figures=["1"], engine="lammps", out=tmp_path)


# -- claims logic on made-up numbers -----------------------------------------------------

def _rows(network, n, params, dmax, values, **extra):
    return [{"network": network, "n": n, "params": params, "dmax": dmax, "delta_rg2": v,
             "converged": 1, "trial_id": hash((network, n, str(params), dmax, i)),
             "point_key": f"{network}|{n}|{params}|{dmax}", "platform": None,
             "wall_time_s": 0.1, **extra} for i, v in enumerate(values)]


def test_claims_verdicts_on_known_numbers():
    t = expected_delta_rg2(0.9)
    spread = np.array([-0.002, 0.0, 0.002])
    fig2 = (_rows("ws", 4000, {"k": 6, "p": 0.7}, 0.9, t * 0.98 + spread)
            + _rows("ws", 500, {"k": 6, "p": 0.7}, 0.9, t * 0.95 + spread)
            + _rows("ws", 2000, {"k": 6, "p": 0.7}, 0.9, t * 0.97 + spread))
    fig3 = (_rows("ws", 1000, {"k": 6, "p": 0.1}, 0.9, t * 0.93 + 5 * spread)
            + _rows("ws", 1000, {"k": 6, "p": 1.0}, 0.9, t * 0.98 + spread))
    fig5 = (_rows("eh", 1000, {"hubs": 3, "p": 0.0}, 0.9, t * 1.03 + spread)
            + _rows("eh", 1000, {"hubs": 3, "p": 1.0}, 0.9, t * 0.98 + spread))
    paper, _ = claims.evaluate({"2": fig2, "3": fig3, "5": fig5})
    by_id = {}
    for c in paper:
        by_id.setdefault(c.id, []).append(c)
    assert by_id["2a"][0].verdict == claims.REPRODUCED and "+2.0" in by_id["2a"][0].measured
    assert by_id["2b"][0].verdict == claims.REPRODUCED and "+5.0" in by_id["2b"][0].measured
    assert by_id["2c"][0].verdict == claims.REPRODUCED
    assert by_id["3a"][0].verdict == claims.REPRODUCED and "+7.0" in by_id["3a"][0].measured
    assert by_id["3b"][0].verdict == claims.REPRODUCED
    assert by_id["5a"][0].verdict == claims.REPRODUCED
    assert by_id["5b"][0].verdict == claims.REPRODUCED
    assert by_id["5c"][0].verdict == claims.REPRODUCED  # same value as WS at p = 1
    assert by_id["1"][0].verdict == claims.NOT_MEASURED
    assert by_id["4"][0].verdict == claims.NOT_MEASURED


def test_claims_flag_a_wrong_sign():
    t = expected_delta_rg2(0.9)
    fig3 = _rows("ws", 1000, {"k": 6, "p": 0.1}, 0.9, t * 1.07 + np.array([-1e-3, 0, 1e-3]))
    paper, _ = claims.evaluate({"3": fig3})
    (c,) = [c for c in paper if c.id == "3a"]
    assert c.verdict == claims.NOT_REPRODUCED and "-7.0" in c.measured


def test_claims_report_lists_every_claim_even_without_data():
    md = claims.report({}, engine="reference")
    for cid in CLAIM_IDS + BEYOND_IDS:
        assert f"| {cid} |" in md
    assert md.count(claims.NOT_MEASURED) >= len(CLAIM_IDS + BEYOND_IDS)


def test_refused_results_file_leaves_no_new_out_folder(tmp_path, capsys):
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(np.random.default_rng(3).bytes(4096))
    out = tmp_path / "new" / "out"
    code = main(["reproduce", "--engine", "reference", "--results", str(junk),
                 "--out", str(out)])
    assert code == 1
    assert "ResultsFileError: results file" in capsys.readouterr().err
    assert _tree(tmp_path) == ["junk.sqlite"]
    (tmp_path / "kept").mkdir()  # an existing --out folder is kept, even if empty
    with pytest.raises(Exception, match="not a readable openmm_chain results"):
        reproduce.reproduce(figures=["1"], engine="reference", results=junk,
                            out=tmp_path / "kept")
    assert _tree(tmp_path) == ["junk.sqlite", "kept"]


def test_claims_report_both_generator_readings_of_figs_4_and_5(tmp_path):
    import re

    from openmm_chain.sweep import run_trial

    sweeps = [
        Sweep.grid("fig4", "sf", [80], [0.9], 3, exponent=[2.25, 3.5], min_degree=3.0),
        Sweep.grid("fig4-mean", "sf", [80], [0.9], 3, exponent=[2.25, 3.5], mean_degree=6.0),
        Sweep.grid("fig5", "eh", [60], [0.9], 2, hubs=3, p=[0.0, 0.5, 1.0]),
        Sweep.grid("fig5-hub", "eh", [60], [0.9], 2, hubs=3, p=[0.5, 1.0], keep="hub"),
        Sweep.grid("fig3", "ws", [60], [0.9], 2, k=6, p=[1.0]),
    ]
    with ResultsStore(tmp_path / "r.sqlite") as store:
        for sw in sweeps:
            for t in sw.trials(1):
                store.write(run_trial(t).record())
        rows = store.rows()
    data = {"3": [r for r in rows if r["network"] == "ws"],
            "4": [r for r in rows if r["network"] == "sf"],
            "5": [r for r in rows if r["network"] == "eh"]}
    paper, _ = claims.evaluate(data)
    by_id = {c.id: c for c in paper}
    for cid in ("4", "4b", "4c", "5a", "5b", "5c", "5a-hub", "5b-hub", "5c-hub", "5d"):
        assert by_id[cid].verdict != claims.NOT_MEASURED, cid
    assert "(minimum weight 3)" in by_id["4"].paper
    assert "(control: mean degree held at 6)" in by_id["4b"].paper
    # the measured mean degrees: falling with the exponent at fixed minimum weight, held
    # at about 6 (plus the connecting links) in the control
    k = [float(x) for x in re.findall(r"mean degree ([0-9.]+)\)", by_id["4"].measured)]
    k_ctl = [float(x) for x in re.findall(r"mean degree ([0-9.]+)\)", by_id["4b"].measured)]
    assert len(k) == 2 and k[0] > k[1] + 1.0
    assert len(k_ctl) == 2 and all(5.5 < x < 7.0 for x in k_ctl)
    assert "the trend is" in by_id["4c"].measured
    assert "rewiring keeps the ordinary node" in by_id["5a"].paper
    assert "rewiring keeps the hub" in by_id["5a-hub"].paper
    assert re.search(r"p = 0\.5: [+-][0-9.]+ ± [0-9.]+ % / [+-][0-9.]+ ± [0-9.]+ %",
                     by_id["5d"].measured)
    assert re.search(r"[0-9]+ rewirings skipped per network at p = 1 \(of 171 links\), 0 "
                     r"disconnected samples drawn again", by_id["5d"].measured)
    md = claims.report(data, engine="reference")
    for cid in ("4b", "4c", "5a-hub", "5d"):
        assert f"| {cid} |" in md


def test_regenerated_networks_are_the_networks_the_trials_relaxed(tmp_path):
    # claims rebuilds networks from stored seeds; it must follow Trial.build_chain's recipe
    from openmm_chain.sweep import run_trial

    sweeps = [Sweep.grid("a", "sf", [50], [0.9], 2, exponent=2.5, min_degree=3.0),
              Sweep.grid("b", "eh", [40], [0.9], 2, hubs=3, p=0.5, keep="hub")]
    trials = [t for sw in sweeps for t in sw.trials(3)]
    with ResultsStore(tmp_path / "r.sqlite") as store:
        for t in trials:
            store.write(run_trial(t).record())
        rows = store.rows()
    graphs = claims.regenerated_networks(rows)
    for t in trials:
        g = graphs[t.point.key][t.replicate]
        edges = np.array(sorted(tuple(sorted(e)) for e in g.edges()))
        np.testing.assert_array_equal(edges, t.build_chain().edges)


def test_claims_report_of_an_interrupted_run_prints_no_none():
    runs = [{"run_id": 1, "started_at": "2026-01-01T00:00:00+00:00", "engine": "reference",
             "figures": "1", "quick": 0, "trials_computed": None, "trials_reused": None,
             "trials_not_converged": None, "wall_time_s": None, "scheduler": None,
             "workers": None, "host": "h", "cpu_count": 2}]
    md = claims.report({}, runs=runs, engine="reference", run_id=1)
    assert "None" not in md
    assert "wall time —" in md and "not recorded (the run was stopped" in md
    assert "- machine: not recorded" in md  # a run from before machines were recorded


def test_claims_judge_the_grid_that_reproduce_runs():
    assert claims.D9 == reproduce.FIG_DMAX
    assert (claims.N_SMALL, claims.N_LARGE) == (min(reproduce.FIG2_N), max(reproduce.FIG2_N))
    assert claims.P_LOW in reproduce.P_GRID and set(claims.P_HIGH) <= set(reproduce.P_GRID)


# -- a quick run never replaces a full one -----------------------------------------------------

def test_quick_run_defaults_to_its_own_folder(tmp_path, monkeypatch, tiny, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["reproduce", "--quick", "--figure", "3", "--engine", "reference",
                 "--workers", "1", "--no-progress"]) == 0
    assert (tmp_path / reproduce.QUICK_OUT / "claims.md").is_file()
    assert (tmp_path / reproduce.QUICK_OUT / "results.sqlite").is_file()
    assert not (tmp_path / reproduce.DEFAULT_OUT).exists()


def test_quick_run_into_a_full_run_is_refused(tmp_path, tiny, capsys):
    full = tmp_path / "full"
    assert main(["reproduce", "--figure", "3", "--engine", "reference", "--workers", "1",
                 "--no-progress", "--out", str(full)]) == 0
    before = {p.name: p.read_bytes() for p in full.iterdir()}
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--quick", "--figure", "3", "--engine", "reference",
              "--no-progress", "--out", str(full)])
    assert exc.value.code == 2
    assert "holds the figures and claims.md of a full run" in capsys.readouterr().err
    # the results file alone, with the figures going elsewhere
    with pytest.raises(ValueError, match=r"quick: the results file .* holds a full run; a "
                                         r"--quick run would mix"):
        reproduce.reproduce(figures=["3"], quick=True, engine="reference", workers=1,
                            progress=False, out=tmp_path / "preview",
                            results=full / "results.sqlite")
    assert {p.name: p.read_bytes() for p in full.iterdir()} == before
    assert not (tmp_path / "preview").exists()
