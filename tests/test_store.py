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
    from openmm_chain.provenance import machine

    assert run["machine"] == machine()  # the processor and libraries that ran it
    with ResultsStore(tmp_path / "r.sqlite") as store:
        store.start_run(engine="reference", scheduler="local")
        store.start_run(engine="reference", scheduler="tcp://10.0.0.2:8786")
        _, local, remote = store.runs()
    assert local["machine"] == machine()
    assert remote["machine"] is None  # the trials ran on the cluster's machines
    with ResultsStore(tmp_path / "r.sqlite") as store:
        given = store.start_run(engine="reference", machine={"cpu": "a cluster node"})
        assert store.runs()[-1]["machine"] == {"cpu": "a cluster node"}
        store._con.execute("UPDATE runs SET machine = '[1, 2]' WHERE run_id = ?", (given,))
        store._con.commit()
        with pytest.raises(ResultsFileError, match=rf"run {given}: column machine: "
                                                   r"expected a JSON object, found '\[1, 2\]'"):
            store.runs()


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


# -- paths, read-only files, foreign files (issue 9, defects 3 and 10) --------------------

@pytest.mark.parametrize("name", ["exp#1.sqlite", "a?mode=ro.sqlite", "b%20c.sqlite",
                                  "d&immutable=1.sqlite", "e f.sqlite"])
def test_path_is_a_name_not_uri_syntax(tmp_path, result, name):
    path = tmp_path / name
    with ResultsStore(path) as store:
        assert store.write(result.record())
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]
    with ResultsStore(path, readonly=True) as store:
        assert len(store) == 1


def test_two_names_that_differ_after_a_hash_are_two_files(tmp_path, result):
    with (ResultsStore(tmp_path / "exp#1.sqlite") as a,
          ResultsStore(tmp_path / "exp#2.sqlite") as b):
        a.write(result.record())
        b.write(result.record())
        assert len(a) == 1 and len(b) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exp#1.sqlite", "exp#2.sqlite"]


def _written(tmp_path, result, name="r.sqlite"):
    path = tmp_path / name
    with ResultsStore(path) as store:
        store.write(result.record())
    return path


def test_reading_creates_no_side_files(tmp_path, result):
    path = _written(tmp_path, result)
    before = path.read_bytes()
    with ResultsStore(path, readonly=True) as store:
        assert len(store) == 1 and store.rows()[0]["converged"] == 1
        assert sorted(p.name for p in tmp_path.iterdir()) == ["r.sqlite"]
    assert path.read_bytes() == before


def test_reading_sees_the_commits_of_a_writer_still_open(tmp_path, result):
    path = tmp_path / "r.sqlite"
    with ResultsStore(path) as writer:
        writer.write(result.record())  # committed to the WAL, not yet to the file
        with ResultsStore(path, readonly=True) as reader:
            assert len(reader) == 1


def test_committed_results_file_is_read_without_side_files():
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "results" / "results.sqlite"
    if not path.is_file():
        pytest.skip("no committed results file in this checkout")
    before = sorted(p.name for p in path.parent.iterdir())
    with ResultsStore(path, readonly=True) as store:
        assert len(store) > 0
        assert sorted(p.name for p in path.parent.iterdir()) == before
    assert sorted(p.name for p in path.parent.iterdir()) == before


def test_gitignore_keeps_the_committed_results_files():
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    if not (root / ".git").exists():
        pytest.skip("not a git checkout")
    for committed in ("results/results.sqlite", "results/openmm/results.sqlite"):
        out = subprocess.run(["git", "check-ignore", "-q", "--no-index", committed], cwd=root)
        assert out.returncode == 1, f"{committed} is ignored by .gitignore"
    for side in ("results/results.sqlite-wal", "results/results.sqlite-shm", "x.sqlite"):
        out = subprocess.run(["git", "check-ignore", "-q", "--no-index", side], cwd=root)
        assert out.returncode == 0, f"{side} is not ignored"


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0,
                    reason="file permissions do not bind root")
def test_write_protected_file_reads_and_refuses_writing(tmp_path, result):
    path = _written(tmp_path, result)
    path.chmod(0o444)
    with ResultsStore(path, readonly=True) as store:
        assert len(store) == 1
    with pytest.raises(ResultsFileError, match="is read-only .*readonly=True"):
        ResultsStore(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.sqlite"]


def test_unwritable_file_is_refused_as_read_only_not_damaged(tmp_path, result, monkeypatch):
    # As root permissions do not bind; make os.access say what it says to other users.
    path = _written(tmp_path, result)
    real = os.access
    monkeypatch.setattr("openmm_chain.store.os.access",
                        lambda p, mode: False if mode == os.W_OK and str(p) == str(path)
                        else real(p, mode))
    with pytest.raises(ResultsFileError, match="is read-only \\(no write permission\\)"):
        ResultsStore(path)
    monkeypatch.setattr("openmm_chain.store.os.access",
                        lambda p, mode: False if mode == os.W_OK else real(p, mode))
    with pytest.raises(ResultsFileError, match="is in a read-only folder"):
        ResultsStore(tmp_path / "new.sqlite")
    with ResultsStore(path, readonly=True) as store:  # reading needs no write access
        assert len(store) == 1


def test_readonly_error_from_sqlite_is_not_called_damage(tmp_path):
    store = ResultsStore(tmp_path / "r.sqlite")
    err = store._corrupt(sqlite3.OperationalError("attempt to write a readonly database"))
    store.close()
    assert "cannot be written" in str(err) and "damaged" not in str(err)


def _foreign(path, *statements):
    con = sqlite3.connect(path)
    for s in statements:
        con.execute(s)
    con.commit()
    con.close()
    return path.read_bytes()


@pytest.mark.parametrize("statements", [
    ("CREATE TABLE foo (a)",),
    ("CREATE VIEW v AS SELECT 1",),
    ("CREATE TABLE schema_version (version INTEGER)", "CREATE TABLE trials (a)",
     "INSERT INTO schema_version VALUES (99)"),
])
def test_refused_file_is_left_as_it_was(tmp_path, statements):
    path = tmp_path / "theirs.sqlite"
    before = _foreign(path, *statements)
    with pytest.raises(ResultsFileError, match="not an openmm_chain results file|schema "
                                               "version 99"):
        ResultsStore(path)
    assert path.read_bytes() == before
    con = sqlite3.connect(path)
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "delete"
    con.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["theirs.sqlite"]


# -- data out (issue 12) ----------------------------------------------------------------

def _mixed_store(tmp_path, result):
    path = tmp_path / "r.sqlite"
    base = result.record()
    store = ResultsStore(path)
    store.write(dict(base, trial_key="a", params_json='{"k": 4, "p": 0.5}'))
    store.write(dict(base, trial_key="b", network="sf", x=None,
                     params_json='{"exponent": 2.5, "min_degree": 3.0}'))
    return store


def test_to_dataframe_expands_the_parameters(tmp_path, result):
    with _mixed_store(tmp_path, result) as store:
        df = store.to_dataframe()
        assert list(df.index) == [1, 2] and "params_json" not in df.columns
        assert df.loc[1, "k"] == 4 and df.loc[1, "p"] == 0.5
        assert df.loc[2, "exponent"] == 2.5 and df.loc[2, "min_degree"] == 3.0
        assert np.isnan(df.loc[1, "exponent"]) and np.isnan(df.loc[2, "k"])
        assert df.loc[1, "delta_rg2"] == result.delta_rg2 and bool(df.loc[1, "converged"])
        assert list(df["has_positions"]) == [True, False] and "x" not in df.columns
        cols = list(df.columns)
        assert cols.index("n") < cols.index("exponent") < cols.index("dmax")
        narrow = store.to_dataframe(expand_params=False, positions=True)
        assert narrow.loc[2, "params"] == {"exponent": 2.5, "min_degree": 3.0}
        assert np.array_equal(narrow.loc[1, "x"], result.x) and narrow.loc[2, "x"] is None
        assert len(store.to_dataframe(engine="openmm")) == 0


def test_parameter_named_like_a_column_gets_a_prefix(tmp_path, result):
    with ResultsStore(tmp_path / "r.sqlite") as store:
        store.write(dict(result.record(), params_json='{"n": 7, "k": 4}'))
        df = store.to_dataframe()
        assert df.iloc[0]["param_n"] == 7 and df.iloc[0]["n"] == 30
        con = sqlite3.connect(tmp_path / "r.sqlite")
        assert con.execute("SELECT n, param_n, k FROM trials_wide").fetchall() == [(30, 7, 4)]
        con.close()


def test_to_dataframe_without_pandas_says_what_to_install(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pandas", None)
    with ResultsStore(tmp_path / "r.sqlite") as store:
        with pytest.raises(ImportError, match=r"needs pandas.*pip install pandas"):
            store.to_dataframe()


def test_wide_view_has_the_parameters_as_columns(tmp_path, result):
    _mixed_store(tmp_path, result).close()
    con = sqlite3.connect(tmp_path / "r.sqlite")
    con.row_factory = sqlite3.Row
    rows = [dict(r) for r in con.execute("SELECT * FROM trials_wide ORDER BY trial_id")]
    con.close()
    assert (rows[0]["k"], rows[0]["p"], rows[0]["exponent"]) == (4, 0.5, None)
    assert (rows[1]["exponent"], rows[1]["min_degree"], rows[1]["k"]) == (2.5, 3.0, None)
    assert [r["has_positions"] for r in rows] == [1, 0]
    assert "params_json" not in rows[0] and "x_blob" not in rows[0]
    assert rows[0]["delta_rg2"] == result.delta_rg2


def test_wide_view_is_added_to_an_older_file_and_follows_new_parameters(tmp_path, result):
    path = _written(tmp_path, result)
    con = sqlite3.connect(path)
    con.execute("DROP VIEW trials_wide")  # a file written before the view existed
    con.commit()
    con.close()
    with ResultsStore(path) as store:
        store.write(dict(result.record(), trial_key="new", params_json='{"hubs": 3}'))
    con = sqlite3.connect(path)
    got = con.execute("SELECT k, p, hubs FROM trials_wide ORDER BY trial_id").fetchall()
    con.close()
    assert got == [(4, 0.5, None), (None, None, 3)]


def test_a_version_1_file_reads_and_is_migrated_when_written(tmp_path):
    """Files written before platform/precision/tolerance were recorded (schema 1, e.g. the
    committed results file) still read, and gain the columns when opened to write."""
    import sqlite3

    from openmm_chain import store as store_mod

    path = tmp_path / "v1.sqlite"
    with ResultsStore(path):
        pass
    con = sqlite3.connect(path)  # turn it back into a version-1 file
    con.execute("DROP VIEW trials_wide")  # (version 1 had no view; it names new columns)
    for table, added in (("trials", store_mod._ADDED_COLUMNS),
                         ("runs", store_mod._ADDED_RUN_COLUMNS)):
        for columns in added.values():
            for name, _ in columns:
                con.execute(f"ALTER TABLE {table} DROP COLUMN {name}")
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
    assert con.execute("SELECT version FROM schema_version").fetchall() == [(SCHEMA_VERSION,)]
    assert con.execute("SELECT precision FROM trials_wide").fetchall() == [(None,)]
    con.close()


def test_a_version_2_file_gains_the_runs_machine(tmp_path):
    """A file from before machines were recorded (schema 2, e.g. the committed study
    file): its runs read machine None, read-only and after the migration, and a new run
    records this machine beside them."""
    path = tmp_path / "v2.sqlite"
    with ResultsStore(path) as store:
        store.start_run(engine="reference")
    con = sqlite3.connect(path)
    con.execute("ALTER TABLE runs DROP COLUMN machine")
    con.execute("UPDATE schema_version SET version = 2")
    con.commit()
    con.close()
    with ResultsStore(path, readonly=True) as store:
        (run,) = store.runs()
        assert run["machine"] is None and run["engine"] == "reference"
    with ResultsStore(path) as store:
        store.start_run(engine="openmm")
        old, new = store.runs()
    assert old["machine"] is None and new["machine"]["cpu"]
    con = sqlite3.connect(path)
    assert con.execute("SELECT version FROM schema_version").fetchall() == [(3,)]
    con.close()
