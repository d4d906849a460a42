"""The results database: one SQLite file, one committed row per finished trial.

Contract
--------
* :class:`ResultsStore` opens (or creates) a results file. Every trial is written with
  its parameters, its seed (root entropy and spawn key: enough to re-run it alone),
  engine, platform, dRg^2, converged flag, iterations, wall time and, when asked, its
  final positions as a zlib-compressed little-endian float64 blob (nm).
* One row per ``(trial_key, engine)`` (a UNIQUE constraint): two runs of the same sweep
  never duplicate a trial; writing a trial that is already there is a no-op, except that
  positions missing from the stored row are filled in.
* Each row is committed on its own in WAL mode, so a process killed at any moment
  (kill -9 included) leaves every committed trial intact and the file consistent.
  ``synchronous=NORMAL``: a power cut may drop the last few commits, never corrupt.
* A file that is not an SQLite database, is damaged, holds someone else's tables or
  was written by another schema version raises
  :class:`~openmm_chain.errors.ResultsFileError` with what was found and what to do,
  never a bare ``sqlite3`` traceback and never silent mixing.
* The ``runs`` table records every invocation (engine, platform, workers, trial counts,
  wall time) for the claims report, and the machine it ran on (``machine``, JSON of
  :func:`openmm_chain.provenance.machine`; None in runs from before schema 3).
* ``readonly=True`` reads a file without changing anything beside it: a file with no
  ``-wal`` beside it (a committed or closed file) is opened immutable, so no ``-wal`` or
  ``-shm`` file is created, and a write-protected file or folder is fine. A file that
  cannot be written is refused for writing with that reason, not as damaged.
* The path is percent-encoded into the SQLite URI, so ``#``, ``?``, ``%`` and ``&`` in a
  file name are just characters of the name.
* Data out: :meth:`ResultsStore.to_dataframe` (pandas, one row per trial, the network
  parameters as columns) and the SQL view ``trials_wide`` (the same columns, for any
  SQLite client), kept up to date as trials with new parameter names are written.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform as _platform
import sqlite3
import zlib
from pathlib import Path

import numpy as np

from ._version import __version__
from .errors import ResultsFileError

__all__ = ["ResultsStore", "SCHEMA_VERSION", "WIDE_VIEW", "encode_positions",
           "decode_positions"]

#: Version of the table layout below; a file with another version is refused, except
#: the versions of :data:`_MIGRATIONS`, which are brought up to date when opened for
#: writing (and read as they are when opened read-only).
SCHEMA_VERSION = 3

#: Columns of ``trials`` added since version 1 (``ALTER TABLE ... ADD COLUMN``: old rows
#: read NULL, i.e. "not recorded": the engine's default tolerance, the platform's
#: default precision).
_ADDED_COLUMNS = {
    2: (("sigma", "REAL"), ("precision", "TEXT"), ("tolerance_kj_mol_nm", "REAL"),
        ("force_tolerance_kj_mol_nm", "REAL")),
    3: (),
}
#: Columns of ``runs`` added since version 1: ``machine`` (version 3), the processor and
#: numerical libraries of the run (:func:`openmm_chain.provenance.machine`, as JSON;
#: NULL in a run from before: not recorded).
_ADDED_RUN_COLUMNS = {2: (), 3: (("machine", "TEXT"),)}
_MIGRATIONS = {1: 2, 2: 3}

_SCHEMA = """
CREATE TABLE schema_version (version INTEGER NOT NULL);
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT);
CREATE TABLE runs (
    run_id          INTEGER PRIMARY KEY,
    started_at      TEXT NOT NULL,
    finished_at     TEXT,
    command         TEXT,
    figures         TEXT,
    quick           INTEGER,
    engine          TEXT,
    platform        TEXT,
    workers         INTEGER,
    scheduler       TEXT,
    trials_requested INTEGER,
    trials_reused   INTEGER,
    trials_computed INTEGER,
    trials_not_converged INTEGER,
    wall_time_s     REAL,
    host            TEXT,
    cpu_count       INTEGER,
    package_version TEXT,
    machine         TEXT              -- JSON: processor and numerical libraries
);
CREATE TABLE trials (
    trial_id     INTEGER PRIMARY KEY,
    trial_key    TEXT NOT NULL,
    engine       TEXT NOT NULL,
    point_key    TEXT NOT NULL,
    network      TEXT NOT NULL,
    n            INTEGER NOT NULL,
    params_json  TEXT NOT NULL,
    dmax         REAL NOT NULL,
    gamma        REAL NOT NULL,
    eps          REAL NOT NULL,
    cutoff       REAL,
    prestrain    TEXT NOT NULL,
    sigma        REAL,            -- truncnorm prestrain width (NULL: dmax/2 or no width)
    replicate    INTEGER NOT NULL,
    seed_entropy TEXT NOT NULL,   -- decimal: root entropy may exceed 64 bits
    spawn_key    TEXT NOT NULL,   -- JSON list of ints
    platform     TEXT,
    precision    TEXT,
    tolerance_kj_mol_nm REAL,     -- requested force tolerance (NULL: the engine default)
    force_tolerance_kj_mol_nm REAL,  -- the tolerance the relaxation applied
    method       TEXT,
    delta_rg2    REAL,
    converged    INTEGER NOT NULL,
    ordered      INTEGER NOT NULL,
    iterations   INTEGER,
    max_force    REAL,            -- kJ/mol/nm
    min_gap      REAL,            -- nm
    wall_time_s  REAL,
    error        TEXT,
    x_blob       BLOB,            -- zlib(float64 little-endian final positions, nm)
    run_id       INTEGER REFERENCES runs(run_id),
    finished_at  TEXT NOT NULL,
    package_version TEXT,
    UNIQUE (trial_key, engine)
);
CREATE INDEX trials_by_point ON trials (point_key, engine);
"""

#: Name of the SQL view with one column per network parameter (see :meth:`ResultsStore.
#: to_dataframe` for the column names).
WIDE_VIEW = "trials_wide"

_TRIAL_COLUMNS = (
    "trial_key", "engine", "point_key", "network", "n", "params_json", "dmax", "gamma",
    "eps", "cutoff", "prestrain", "sigma", "replicate", "seed_entropy", "spawn_key",
    "platform", "precision", "tolerance_kj_mol_nm", "force_tolerance_kj_mol_nm",
    "method", "delta_rg2", "converged", "ordered", "iterations", "max_force", "min_gap",
    "wall_time_s", "error",
)


def encode_positions(x) -> bytes:
    """Positions (nm) as zlib-compressed little-endian float64."""
    return zlib.compress(np.ascontiguousarray(x, dtype="<f8").tobytes(), 6)


def decode_positions(blob: bytes) -> np.ndarray:
    return np.frombuffer(zlib.decompress(blob), dtype="<f8").copy()


def _param_columns(names, taken) -> dict:
    """``{parameter name: column name}``: the name itself, or ``param_NAME`` where the
    name is already a column of the trials table (``n``, ``dmax``, ...)."""
    return {k: (f"param_{k}" if k in taken else k) for k in sorted(names)}


def _quote_ident(name: str) -> str:
    return '"' + str(name).replace('"', '""') + '"'


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


class ResultsStore:
    """An open results file.

    Parameters
    ----------
    path : str or Path
        The SQLite file; created if it does not exist (its folder must exist).
    readonly : bool
        Open an existing file for reading only. Nothing is created or changed beside it
        (no ``-wal``/``-shm`` files: a file without a ``-wal`` is opened immutable), so a
        write-protected file, a read-only folder and a committed file in a repository
        are all fine.

    Raises
    ------
    ValueError
        If the file's folder does not exist (nothing is created).
    ResultsFileError
        If the file cannot be opened, is not an SQLite database, is damaged, is not an
        openmm_chain results file, or has another schema version; or, unless
        ``readonly``, if the file or its folder cannot be written.

    Examples
    --------
    >>> import tempfile, os
    >>> with ResultsStore(os.path.join(tempfile.mkdtemp(), "r.sqlite")) as store:
    ...     len(store)
    0
    """

    def __init__(self, path, *, readonly: bool = False):
        self.path = Path(path)
        self.readonly = bool(readonly)
        if readonly and not self.path.is_file():
            raise ResultsFileError(f"results file {str(self.path)!r} does not exist")
        if self.path.is_dir():
            raise ResultsFileError(f"results file {str(self.path)!r} is a directory; "
                                   "expected an SQLite file path (e.g. results/results.sqlite)")
        if not readonly:
            from ._validate import check_output_path

            # No folders are created: a mistyped path is refused, not built.
            if self.path.parent.is_dir():
                self._check_writable()  # the store's own advice first (readonly=True)
            check_output_path("path", self.path, overwrite=True)
        try:
            self._con = sqlite3.connect(self._uri(readonly), uri=True, timeout=30.0)
        except sqlite3.Error as exc:
            raise ResultsFileError(f"cannot open results file {str(self.path)!r}: {exc}") from None
        self._con.row_factory = sqlite3.Row
        self._params_in_view = None  # parameter names of the wide view, once known
        try:
            self._check_or_create(readonly)
        except sqlite3.DatabaseError as exc:
            self._con.close()
            raise self._corrupt(exc) from None
        except ResultsFileError:
            self._con.close()
            raise

    # -- opening ---------------------------------------------------------------------

    def _uri(self, readonly: bool) -> str:
        """The SQLite URI of :attr:`path`, percent-encoded (``as_uri``): ``#``, ``?``,
        ``%`` and ``&`` in a name never reach SQLite as URI syntax."""
        uri = self.path.absolute().as_uri()
        if not readonly:
            return uri + "?mode=rwc"
        wal = Path(f"{self.path}-wal")
        if wal.is_file() and wal.stat().st_size > 0:
            # A writer is running (or was killed): its commits live in the WAL, which an
            # immutable open would ignore. Read through it (this needs FILE-shm).
            return uri + "?mode=ro"
        # A committed or cleanly closed file: immutable, so SQLite creates no -wal/-shm
        # beside it and takes no lock (a read-only folder is fine).
        return uri + "?mode=ro&immutable=1"

    def _check_writable(self) -> None:
        """Refuse a file (or folder) this process cannot write, with that reason."""
        folder = self.path.parent if str(self.path.parent) else Path(".")
        if self.path.exists() and not os.access(self.path, os.W_OK):
            raise ResultsFileError(
                f"results file {str(self.path)!r} is read-only (no write permission); "
                "expected a writable file to add trials to. Open it with "
                "ResultsStore(path, readonly=True) to read it, or pass another path with "
                "--results.")
        if not os.access(folder, os.W_OK):
            raise ResultsFileError(
                f"results file {str(self.path)!r} is in a read-only folder (SQLite keeps "
                "its write-ahead log beside the file); expected a writable folder. Open "
                "it with ResultsStore(path, readonly=True) to read it, or pass another "
                "path with --results.")

    def _corrupt(self, exc) -> ResultsFileError:
        if "readonly" in str(exc) or getattr(exc, "sqlite_errorname", "") == "SQLITE_READONLY":
            return ResultsFileError(
                f"results file {str(self.path)!r} cannot be written (SQLite: {exc}); "
                "expected a writable file and folder. Read it with "
                "ResultsStore(path, readonly=True), or pass another path with --results.")
        return ResultsFileError(
            f"results file {str(self.path)!r} is not a readable openmm_chain results "
            f"database (SQLite: {exc}). It may be damaged or another kind of file: move it "
            "away, or pass another path with --results.")

    def _check_or_create(self, readonly: bool) -> None:
        con = self._con
        objects = {r[0]: r[1] for r in con.execute(
            "SELECT name, type FROM sqlite_master")}
        tables = {name for name, kind in objects.items() if kind == "table"}
        if not objects:
            if readonly:
                raise ResultsFileError(f"results file {str(self.path)!r} is empty")
            with con:
                con.executescript(_SCHEMA)
                con.execute("INSERT INTO schema_version (version) VALUES (?)", (SCHEMA_VERSION,))
                con.executemany("INSERT INTO meta (key, value) VALUES (?, ?)", [
                    ("created_at", _now()), ("created_by", f"openmm_chain {__version__}"),
                    ("positions_encoding", "zlib(float64 little-endian), nm")])
        elif "schema_version" not in tables or "trials" not in tables:
            found = ", ".join(sorted(tables)) or (
                "none; other objects: " + ", ".join(sorted(objects)))
            raise ResultsFileError(
                f"results file {str(self.path)!r} is an SQLite database but not an "
                f"openmm_chain results file (tables found: {found}); "
                "expected tables schema_version, meta, runs, trials. Pass another path "
                "with --results.")
        else:
            rows = con.execute("SELECT version FROM schema_version").fetchall()
            found = [r[0] for r in rows]
            if len(found) == 1 and found[0] in _MIGRATIONS and not readonly:
                self._migrate(found[0])
                found = [SCHEMA_VERSION]
            elif len(found) == 1 and found[0] in _MIGRATIONS:
                found = [SCHEMA_VERSION]  # read as it is: the added columns read None
            if found != [SCHEMA_VERSION]:
                raise ResultsFileError(
                    f"results file {str(self.path)!r} has schema version "
                    f"{found[0] if len(found) == 1 else found}, but this openmm_chain "
                    f"({__version__}) reads schema version {SCHEMA_VERSION}. Use the "
                    "openmm_chain version that wrote it, or start a new file with --results.")
            ok = con.execute("PRAGMA quick_check").fetchone()[0]
            if ok != "ok":
                raise self._corrupt(f"integrity check failed: {ok}")
        if readonly:
            return
        # Only a file that passed every check above (or was just created) is switched to
        # WAL: a refused file is left exactly as it was found.
        con.execute("PRAGMA journal_mode = WAL")
        con.execute("PRAGMA synchronous = NORMAL")
        con.execute("PRAGMA foreign_keys = ON")
        self._update_view()

    # -- the wide view ---------------------------------------------------------------

    def _stored_param_names(self) -> set:
        return {r[0] for r in self._con.execute(
            "SELECT DISTINCT j.key FROM trials, json_each(trials.params_json) AS j")}

    def _view_sql(self, names) -> str:
        columns = _param_columns(names, set(_TRIAL_COLUMNS) | {"trial_id"})
        at = _TRIAL_COLUMNS.index("params_json")
        extracted = [f"json_extract(params_json, '$.\"{k}\"') AS {_quote_ident(col)}"
                     for k, col in columns.items()]
        select = ", ".join(["trial_id", *_TRIAL_COLUMNS[:at], *extracted,
                            *_TRIAL_COLUMNS[at + 1:], "x_blob IS NOT NULL AS has_positions",
                            "run_id", "finished_at", "package_version"])
        return f"CREATE VIEW {WIDE_VIEW} AS SELECT {select} FROM trials"

    def _update_view(self, names=None) -> None:
        """Create or update :data:`WIDE_VIEW`: at opening (``names`` None) from every
        stored parameter name and the current columns (a file from before the view, or
        migrated since, gets it); after a write, when ``names`` has a name it lacks."""
        if self._params_in_view is None:
            wanted = self._stored_param_names()
            row = self._con.execute("SELECT sql FROM sqlite_master WHERE type = 'view' "
                                    "AND name = ?", (WIDE_VIEW,)).fetchone()
            current = None if row is None else row[0]
        else:
            wanted = self._params_in_view | set(names or ())
            if wanted == self._params_in_view:
                return
            current = None
        sql = self._view_sql(wanted)
        if sql != current:
            with self._con:
                self._con.execute(f"DROP VIEW IF EXISTS {WIDE_VIEW}")
                self._con.execute(sql)
        self._params_in_view = set(wanted)

    def _migrate(self, version: int) -> None:
        """Bring a file of an older schema version up to :data:`SCHEMA_VERSION` in one
        transaction (added columns only: every stored trial stays as it is)."""
        with self._con:
            while version != SCHEMA_VERSION:
                target = _MIGRATIONS[version]
                for name, kind in _ADDED_COLUMNS[target]:
                    self._con.execute(f"ALTER TABLE trials ADD COLUMN {name} {kind}")
                for name, kind in _ADDED_RUN_COLUMNS[target]:
                    self._con.execute(f"ALTER TABLE runs ADD COLUMN {name} {kind}")
                self._con.execute("UPDATE schema_version SET version = ?", (target,))
                version = target

    def close(self) -> None:
        if self._con is not None:
            self._con.close()
            self._con = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _sql(self, query, args=()):
        try:
            return self._con.execute(query, args)
        except sqlite3.DatabaseError as exc:
            raise self._corrupt(exc) from None

    # -- writing ---------------------------------------------------------------------

    def write(self, record: dict, *, run_id: int | None = None) -> bool:
        """Commit one trial; True if a row was added (False: it was already there).

        ``record`` has the columns of the ``trials`` table (see
        :meth:`openmm_chain.sweep.TrialResult.record`) and optionally ``x``, the final
        positions, stored as a blob.
        """
        values = [record[c] for c in _TRIAL_COLUMNS]
        x = record.get("x")
        blob = None if x is None else encode_positions(x)
        cols = ", ".join(_TRIAL_COLUMNS)
        marks = ", ".join("?" * len(_TRIAL_COLUMNS))
        try:
            with self._con:
                cur = self._con.execute(
                    f"INSERT INTO trials ({cols}, x_blob, run_id, finished_at, package_version) "
                    f"VALUES ({marks}, ?, ?, ?, ?) ON CONFLICT (trial_key, engine) DO UPDATE "
                    "SET x_blob = excluded.x_blob "
                    "WHERE trials.x_blob IS NULL AND excluded.x_blob IS NOT NULL",
                    (*values, blob, run_id, _now(), __version__))
        except sqlite3.IntegrityError:
            raise  # a missing column value: a bug in the caller, not a damaged file
        except sqlite3.DatabaseError as exc:
            raise self._corrupt(exc) from None
        names = json.loads(record["params_json"])
        if not set(names) <= self._params_in_view:
            self._update_view(names)
        return cur.rowcount > 0

    def start_run(self, **info) -> int:
        """Record the start of an invocation; returns its ``run_id``.

        ``machine`` (a dict, or None: not recorded) defaults to this machine
        (:func:`openmm_chain.provenance.machine`) where the trials run here (local
        workers, or ``scheduler="local"``); with the address of a Dask scheduler they
        run on its workers' machines, which this process cannot see, and it is left
        None."""
        from .provenance import machine

        here = info.get("scheduler") in (None, "local")
        if "machine" not in info:
            info["machine"] = machine() if here else None
        if isinstance(info["machine"], dict):
            info["machine"] = json.dumps(info["machine"])
        info = {"started_at": _now(), "host": _platform.node(), "cpu_count": os.cpu_count(),
                "package_version": __version__, **info}
        cols = ", ".join(info)
        try:
            with self._con:
                cur = self._con.execute(
                    f"INSERT INTO runs ({cols}) VALUES ({', '.join('?' * len(info))})",
                    tuple(info.values()))
        except sqlite3.DatabaseError as exc:
            raise self._corrupt(exc) from None
        return int(cur.lastrowid)

    def finish_run(self, run_id: int, **info) -> None:
        """Fill in the end of a run (counts, wall time, platform)."""
        info = {"finished_at": _now(), **info}
        sets = ", ".join(f"{k} = ?" for k in info)
        try:
            with self._con:
                self._con.execute(f"UPDATE runs SET {sets} WHERE run_id = ?",
                                  (*info.values(), run_id))
        except sqlite3.DatabaseError as exc:
            raise self._corrupt(exc) from None

    # -- reading ---------------------------------------------------------------------

    def __len__(self) -> int:
        return int(self._sql("SELECT COUNT(*) FROM trials").fetchone()[0])

    def finished(self, *, with_positions: bool = False) -> set:
        """``{(trial_key, engine)}`` of the stored trials (only those with positions if
        ``with_positions``)."""
        q = "SELECT trial_key, engine FROM trials"
        if with_positions:
            q += " WHERE x_blob IS NOT NULL"
        return {(r[0], r[1]) for r in self._sql(q)}

    @staticmethod
    def _row(r, positions: bool) -> dict:
        d = dict(r)
        blob = d.pop("x_blob", None)
        d["x"] = decode_positions(blob) if (positions and blob is not None) else None
        d["has_positions"] = blob is not None
        d["params"] = json.loads(d["params_json"])
        for columns in _ADDED_COLUMNS.values():  # an older file opened read-only
            for name, _ in columns:
                d.setdefault(name, None)
        return d

    def get(self, trial_id: int) -> dict:
        """One stored trial by ``trial_id`` (positions decoded into ``x`` if stored)."""
        r = self._sql("SELECT * FROM trials WHERE trial_id = ?", (int(trial_id),)).fetchone()
        if r is None:
            raise KeyError(f"trial_id {trial_id} is not in {str(self.path)!r}")
        return self._row(r, True)

    def rows(self, *, engine: str | None = None, keys=None, positions: bool = False) -> list:
        """Stored trials as dicts (``params`` decoded; ``x`` decoded if ``positions``).

        ``keys``: only these trial keys; ``engine``: only this engine.
        """
        q, args = "SELECT * FROM trials", []
        if engine is not None:
            q += " WHERE engine = ?"
            args.append(engine)
        out = [self._row(r, positions) for r in self._sql(q + " ORDER BY trial_id", args)]
        if keys is not None:
            keys = set(keys)
            out = [d for d in out if d["trial_key"] in keys]
        return out

    def runs(self) -> list:
        """Every recorded invocation, oldest first; ``machine`` decoded (a dict, or None
        where not recorded)."""
        out = []
        for r in self._sql("SELECT * FROM runs ORDER BY run_id"):
            d = dict(r)
            d["machine"] = self._machine(d["run_id"], d.get("machine"))
            out.append(d)
        return out

    def _machine(self, run_id, text):
        """A run's ``machine`` column decoded: a dict, or None where not recorded."""
        if not text:
            return None
        try:
            m = json.loads(text)
        except ValueError:
            m = None
        if not isinstance(m, dict):
            raise ResultsFileError(
                f"results file {str(self.path)!r}: run {run_id}: column machine: expected "
                f"a JSON object, found {str(text)[:80]!r}")
        return m

    def duplicates(self) -> int:
        """Number of surplus rows per ``(trial_key, engine)`` (0 by construction)."""
        return int(self._sql(
            "SELECT COUNT(*) - COUNT(DISTINCT trial_key || '|' || engine) FROM trials"
        ).fetchone()[0])

    def to_dataframe(self, *, expand_params: bool = True, positions: bool = False,
                     engine: str | None = None):
        """The stored trials as a :class:`pandas.DataFrame`, one row per trial.

        Parameters
        ----------
        expand_params : bool
            One column per network parameter (``k``, ``p``, ``exponent``, ...; missing
            where a network has no such parameter). A parameter whose name is already a
            column (``n``, ``dmax``, ...) gets the column ``param_NAME``. ``False``: one
            ``params`` column of dicts instead.
        positions : bool
            Add an ``x`` column with the final positions (float64 arrays, nm; ``None``
            where none were stored). Off by default: they are the bulk of the file.
        engine : str, optional
            Only the trials of this engine.

        Returns
        -------
        pandas.DataFrame
            The columns of the ``trials`` table (units in :mod:`openmm_chain.store`),
            with ``params_json`` decoded and ``x_blob`` replaced by ``has_positions``
            (and ``x``); index ``trial_id``.

        Raises
        ------
        ImportError
            If pandas is not installed (``pip install "openmm_chain[pandas]"``).

        Examples
        --------
        >>> import tempfile, os
        >>> with ResultsStore(os.path.join(tempfile.mkdtemp(), "r.sqlite")) as store:
        ...     store.to_dataframe().shape[0]
        0
        """
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("ResultsStore.to_dataframe needs pandas, which is not "
                              "installed: pip install pandas (or the extra: "
                              "pip install \"openmm_chain[pandas]\")") from None
        rows = self.rows(engine=engine, positions=positions)
        base = ["trial_id", *_TRIAL_COLUMNS, "has_positions", "run_id", "finished_at",
                "package_version"]
        names = sorted({k for r in rows for k in r["params"]})
        columns = _param_columns(names, set(base))
        records = []
        for r in rows:
            rec = {c: r[c] for c in base}
            rec["has_positions"] = bool(rec["has_positions"])
            for c in ("converged", "ordered"):
                rec[c] = bool(rec[c])
            if expand_params:
                rec.update({col: r["params"].get(k) for k, col in columns.items()})
            else:
                rec["params"] = r["params"]
            if positions:
                rec["x"] = r["x"]
            records.append(rec)
        at = base.index("params_json")
        order = base[:at] + (list(columns.values()) if expand_params else ["params"])
        order += base[at + 1:] + (["x"] if positions else [])
        frame = pd.DataFrame.from_records(records, columns=order)
        return frame.set_index("trial_id")
