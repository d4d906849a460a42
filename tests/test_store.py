"""The SQLite results store: one row per trial, WAL, schema version, clear errors."""

import os
import sqlite3

import numpy as np
import pytest

from openmm_chain.errors import ResultsFileError
from openmm_chain.store import SCHEMA_VERSION, ResultsStore, decode_positions, encode_positions
from openmm_chain.sweep import Sweep, run_trial


@pytest.fixture(scope="module")
def result():
    """One relaxed trial (N = 30) with its positions."""
    (trial,) = Sweep.grid("s", "ws", [30], [0.9], 1, keep_positions=True, k=4, p=0.5).trials(1)
    return run_trial(trial)


def test_write_and_read_back(tmp_path, result):
    with ResultsStore(tmp_path / "r.sqlite") as store:
        assert store.write(result.record(), run_id=None)
        (row,) = store.rows(positions=True)
    t = result.trial
    assert row["trial_key"] == t.key and row["engine"] == "reference"
    assert row["delta_rg2"] == result.delta_rg2 and row["converged"] == 1
    assert row["params"] == {"k": 4, "p": 0.5} and row["n"] == 30 and row["dmax"] == 0.9
    assert int(row["seed_entropy"]) == t.entropy and row["replicate"] == 0
    assert row["iterations"] == result.iterations and row["wall_time_s"] > 0
    assert np.array_equal(row["x"], result.x)


def test_same_trial_twice_is_one_row(tmp_path, result):
    with ResultsStore(tmp_path / "r.sqlite") as store:
        assert store.write(result.record())
        assert not store.write(result.record())
        assert len(store) == 1 and store.duplicates() == 0


def test_missing_positions_are_filled_in(tmp_path, result):
    with ResultsStore(tmp_path / "r.sqlite") as store:
        store.write({**result.record(), "x": None})
        assert not store.rows()[0]["has_positions"]
        assert store.finished(with_positions=True) == set()
        store.write(result.record())
        assert store.finished(with_positions=True) == {(result.trial.key, "reference")}
        assert len(store) == 1


def test_other_engine_is_another_row(tmp_path, result):
    with ResultsStore(tmp_path / "r.sqlite") as store:
        store.write(result.record())
        store.write({**result.record(), "engine": "openmm", "platform": "CPU"})
        assert len(store) == 2 and len(store.rows(engine="openmm")) == 1


def test_schema_version_table_and_wal(tmp_path):
    path = tmp_path / "r.sqlite"
    ResultsStore(path).close()
    con = sqlite3.connect(path)
    assert con.execute("SELECT version FROM schema_version").fetchall() == [(SCHEMA_VERSION,)]
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    con.close()


def test_runs_are_recorded(tmp_path):
    with ResultsStore(tmp_path / "r.sqlite") as store:
        run_id = store.start_run(engine="reference", figures="1", quick=1, workers=2)
        store.finish_run(run_id, trials_computed=3, wall_time_s=1.5)
        (run,) = store.runs()
    assert run["engine"] == "reference" and run["trials_computed"] == 3
    assert run["wall_time_s"] == 1.5 and run["finished_at"]


def test_positions_codec_round_trip():
    x = np.linspace(-5.0, 5.0, 11) ** 3
    assert np.array_equal(decode_positions(encode_positions(x)), x)


# -- bad files -------------------------------------------------------------------------------

def test_random_bytes(tmp_path):
    path = tmp_path / "junk.sqlite"
    path.write_bytes(np.random.default_rng(0).bytes(8192))
    with pytest.raises(ResultsFileError, match="is not a readable openmm_chain results "
                                               "database .*file is not a database"):
        ResultsStore(path)


def test_other_schema_version(tmp_path):
    path = tmp_path / "old.sqlite"
    ResultsStore(path).close()
    con = sqlite3.connect(path)
    con.execute("UPDATE schema_version SET version = 99")
    con.commit()
    con.close()
    with pytest.raises(ResultsFileError, match=f"has schema version 99, but this "
                                               f"openmm_chain .* reads schema version "
                                               f"{SCHEMA_VERSION}"):
        ResultsStore(path)


def test_someone_elses_database(tmp_path):
    path = tmp_path / "other.sqlite"
    con = sqlite3.connect(path)
    con.execute("CREATE TABLE foo (a)")
    con.commit()
    con.close()
    with pytest.raises(ResultsFileError, match="not an openmm_chain results file "
                                               r"\(tables found: foo\)"):
        ResultsStore(path)


def test_damaged_database(tmp_path, result):
    path = tmp_path / "damaged.sqlite"
    with ResultsStore(path) as store:
        for r in range(40):  # a few pages, so that the damage hits data, not the header
            store.write({**result.record(), "trial_key": f"k{r}", "x": np.arange(2000.0)})
    size = os.path.getsize(path)
    with open(path, "r+b") as fh:
        fh.seek(size // 2)
        fh.write(np.random.default_rng(1).bytes(size // 3))
    with pytest.raises(ResultsFileError, match="not a readable openmm_chain results database"):
        with ResultsStore(path) as store:
            store.rows(positions=True)


def test_directory_and_missing_file(tmp_path):
    with pytest.raises(ResultsFileError, match="is a directory"):
        ResultsStore(tmp_path)
    with pytest.raises(ResultsFileError, match="does not exist"):
        ResultsStore(tmp_path / "nope.sqlite", readonly=True)


def test_get_unknown_trial(tmp_path):
    with ResultsStore(tmp_path / "r.sqlite") as store:
        with pytest.raises(KeyError, match="trial_id 5 is not in"):
            store.get(5)


def test_missing_folder_is_refused_not_created(tmp_path):
    path = tmp_path / "missing" / "dir" / "r.sqlite"
    with pytest.raises(ValueError, match="path: expected a path in an existing folder"):
        ResultsStore(path)
    assert list(tmp_path.iterdir()) == []


# -- scripts/compare_engines.py ------------------------------------------------------------

def _compare_main():
    import importlib.util
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "compare_engines.py"
    spec = importlib.util.spec_from_file_location("compare_engines", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def test_compare_engines_skips_trials_not_converged_in_both(tmp_path, result, capsys):
    import json

    trials = Sweep.grid("s", "ws", [30], [0.9], 3, k=4, p=0.5).trials(1)
    base = result.record()
    a, b = tmp_path / "a.sqlite", tmp_path / "b.sqlite"
    with ResultsStore(a) as sa, ResultsStore(b) as sb:
        for i, t in enumerate(trials):
            rec = dict(base, trial_key=t.key, replicate=t.replicate,
                       spawn_key=json.dumps(list(t.spawn_key)), x=None)
            sa.write(dict(rec, delta_rg2=1.0 + i))
            bad = i == 2  # the last trial did not converge in b: NaN, left out
            sb.write(dict(rec, delta_rg2=float("nan") if bad else 1.0 + i + 1e-9 * (i + 1),
                          converged=0 if bad else 1, engine="reference"))
    before = sorted(p.name for p in tmp_path.iterdir())
    assert _compare_main()([str(a), str(b)]) == 0
    out = capsys.readouterr().out
    assert "common trials      3 (2 converged in both, 1 excluded" in out
    assert "nan" not in out.lower()
    assert "max |dRg2 diff|    2.000e-09" in out
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # read-only, immutable


def test_compare_engines_missing_file(tmp_path, capsys):
    main = _compare_main()
    with pytest.raises(SystemExit) as exc:
        main([str(tmp_path / "nope.sqlite"), str(tmp_path / "nope2.sqlite")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "first: expected an existing results file, found nothing at" in err
    assert "nope.sqlite" in err
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"x" * 4096)
    with pytest.raises(SystemExit) as exc:
        main([str(junk), str(junk)])
    assert exc.value.code == 2
    assert "first: expected an openmm_chain results file" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["junk.sqlite"]


def test_a_version_1_file_reads_and_is_migrated_when_written(tmp_path):
    """Files written before platform/precision/tolerance were recorded (schema 1, e.g. the
    committed results file) still read, and gain the columns when opened to write."""
    import sqlite3

    from openmm_chain import store as store_mod

    path = tmp_path / "v1.sqlite"
    with ResultsStore(path):
        pass
    con = sqlite3.connect(path)  # turn it back into a version-1 file
    for columns in store_mod._ADDED_COLUMNS.values():
        for name, _ in columns:
            con.execute(f"ALTER TABLE trials DROP COLUMN {name}")
    con.execute("UPDATE schema_version SET version = 1")
    con.execute("INSERT INTO trials (trial_key, engine, point_key, network, n, params_json, "
                "dmax, gamma, eps, prestrain, replicate, seed_entropy, spawn_key, converged, "
                "ordered, finished_at) VALUES ('t', 'reference', 'p', 'ws', 40, '{}', 0.9, "
                "1, 1, 'uniform', 0, '1', '[]', 1, 1, 'now')")
    con.commit()
    con.close()
    with ResultsStore(path, readonly=True) as store:
        (row,) = store.rows()
        assert row["precision"] is None and row["tolerance_kj_mol_nm"] is None
    with ResultsStore(path) as store:
        (row,) = store.rows()
        assert row["trial_key"] == "t" and row["sigma"] is None
    con = sqlite3.connect(path)
    assert con.execute("SELECT version FROM schema_version").fetchall() == [(2,)]
    con.close()
