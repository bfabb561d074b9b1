"""The results store: every evaluation and optimisation of a study, in SQLite.

One database file per output folder (``results.sqlite``), opened in WAL mode.
A record is a finished *task* (the baseline evaluation, the optimum, one Pareto
point, one sensitivity re-solve) keyed by the study's hash and a task key such
as ``"optimum"``, ``"pareto/ws/12"`` or ``"sensitivity/stroke_tolerance"``. Each
record is written in one transaction, so a run killed at any moment leaves only
whole records; ``pressopt run --resume`` then reuses every finished task and
computes only the missing ones.

A record holds what a person or a script reads (design vector, metrics, status,
message, iterations, timings, as JSON) and the full Python result object
(pickled, so that a resumed run hands the report exactly what a fresh run
would). The pickles are only ever read back from the store pressopt wrote in the
user's own output folder.
"""

from __future__ import annotations

import json
import math
import pickle
import sqlite3
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import StudyError

__all__ = ["Record", "ResultStore", "STORE_NAME"]

STORE_NAME = "results.sqlite"
SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS tasks (
    study_hash TEXT NOT NULL,
    key        TEXT NOT NULL,
    kind       TEXT NOT NULL,
    status     TEXT NOT NULL,
    success    INTEGER NOT NULL,
    message    TEXT NOT NULL,
    x          TEXT NOT NULL,
    metrics    TEXT NOT NULL,
    nit        INTEGER NOT NULL,
    timing     TEXT NOT NULL,
    data       TEXT NOT NULL,
    payload    BLOB,
    created    REAL NOT NULL,
    PRIMARY KEY (study_hash, key)
);
CREATE TABLE IF NOT EXISTS studies (
    study_hash TEXT PRIMARY KEY, name TEXT NOT NULL, text TEXT NOT NULL, created REAL NOT NULL
);
"""


@dataclass
class Record:
    """One finished task."""

    key: str
    kind: str  # "evaluation" or "optimisation" (or "analysis")
    status: str = "OK"
    success: bool = True
    message: str = ""
    x: list[float] = field(default_factory=list)
    metrics: dict[str, float] = field(default_factory=dict)
    nit: int = 0
    timing: dict[str, float] = field(default_factory=dict)
    data: dict[str, Any] = field(default_factory=dict)
    payload: Any = None  # the Python result object (SCPResult, ...)
    created: float = 0.0


def _jsonable(v: Any) -> Any:
    """Numbers and arrays to JSON (non-finite floats as None, arrays as lists)."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        return _jsonable(v.item())
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def dumps(v: Any) -> str:
    return json.dumps(_jsonable(v), allow_nan=False)


class ResultStore:
    """The SQLite store of one output folder.

    Parameters
    ----------
    path : str or Path
        The database file, or a folder (then ``folder/results.sqlite``).
    study_hash : str
        Records are read and written for this study only.
    """

    def __init__(self, path: str | Path, study_hash: str, study_name: str = "",
                 study_text: str = ""):
        path = Path(path)
        if path.is_dir() or not path.suffix:
            path.mkdir(parents=True, exist_ok=True)
            path = path / STORE_NAME
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.study_hash = study_hash
        try:
            self.conn = sqlite3.connect(path, timeout=30.0, isolation_level=None)
            self.conn.execute("PRAGMA journal_mode=WAL")
            self.conn.execute("PRAGMA synchronous=NORMAL")
            self.conn.executescript(_SCHEMA)
            with self._tx():
                self.conn.execute("INSERT OR IGNORE INTO meta VALUES ('schema', ?)",
                                  (str(SCHEMA_VERSION),))
                if study_name:
                    self.conn.execute("INSERT OR IGNORE INTO studies VALUES (?, ?, ?, ?)",
                                      (study_hash, study_name, study_text, time.time()))
        except sqlite3.DatabaseError as exc:
            raise StudyError(f"{path}: not a pressopt results store ({exc})") from None
        (version,) = self.conn.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
        if int(version) != SCHEMA_VERSION:
            raise StudyError(f"{path}: results store of schema {version}, this pressopt reads "
                             f"{SCHEMA_VERSION}; use another --output folder")

    # ----- transactions ---------------------------------------------------------------
    class _Tx:
        def __init__(self, conn):
            self.conn = conn

        def __enter__(self):
            self.conn.execute("BEGIN IMMEDIATE")

        def __exit__(self, exc_type, *_):
            self.conn.execute("COMMIT" if exc_type is None else "ROLLBACK")

    def _tx(self):
        return self._Tx(self.conn)

    # ----- records --------------------------------------------------------------------
    def put(self, rec: Record, replaces: Iterable[str] = ()) -> None:
        """Write (or replace) one record atomically.

        ``replaces``: keys of records that ``rec`` merges (the anchors of a front, one
        per objective, become one record), deleted in the same transaction, so the store
        holds either the parts or the whole, never neither.
        """
        payload = None if rec.payload is None else pickle.dumps(rec.payload, protocol=5)
        row = (self.study_hash, rec.key, rec.kind, rec.status, int(bool(rec.success)),
               rec.message, dumps(rec.x), dumps(rec.metrics), int(rec.nit), dumps(rec.timing),
               dumps(rec.data), payload, time.time())
        gone = [(self.study_hash, k) for k in replaces if k != rec.key]
        with self._tx():
            self.conn.execute("INSERT OR REPLACE INTO tasks VALUES "
                              "(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", row)
            if gone:
                self.conn.executemany("DELETE FROM tasks WHERE study_hash = ? AND key = ?",
                                      gone)

    def get(self, key: str) -> Record | None:
        row = self.conn.execute(
            "SELECT key, kind, status, success, message, x, metrics, nit, timing, data, "
            "payload, created FROM tasks WHERE study_hash = ? AND key = ?",
            (self.study_hash, key)).fetchone()
        return None if row is None else self._record(row)

    def __contains__(self, key: str) -> bool:
        return self.conn.execute("SELECT 1 FROM tasks WHERE study_hash = ? AND key = ?",
                                 (self.study_hash, key)).fetchone() is not None

    def keys(self, prefix: str = "") -> list[str]:
        rows = self.conn.execute(
            "SELECT key FROM tasks WHERE study_hash = ? AND key LIKE ? ESCAPE '\\' ORDER BY "
            "created", (self.study_hash, _like(prefix) + "%")).fetchall()
        return [r[0] for r in rows]

    def records(self, prefix: str = "") -> Iterator[Record]:
        rows = self.conn.execute(
            "SELECT key, kind, status, success, message, x, metrics, nit, timing, data, "
            "payload, created FROM tasks WHERE study_hash = ? AND key LIKE ? ESCAPE '\\' "
            "ORDER BY created", (self.study_hash, _like(prefix) + "%")).fetchall()
        return (self._record(r) for r in rows)

    def delete(self, prefix: str = "") -> int:
        """Forget this study's records under a key prefix (all by default)."""
        with self._tx():
            cur = self.conn.execute(
                "DELETE FROM tasks WHERE study_hash = ? AND key LIKE ? ESCAPE '\\'",
                (self.study_hash, _like(prefix) + "%"))
        return cur.rowcount

    @staticmethod
    def _record(row) -> Record:
        key, kind, status, success, message, x, metrics, nit, timing, data, payload, t = row
        return Record(key=key, kind=kind, status=status, success=bool(success),
                      message=message, x=json.loads(x), metrics=json.loads(metrics), nit=nit,
                      timing=json.loads(timing), data=json.loads(data),
                      payload=None if payload is None else pickle.loads(payload), created=t)

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *_):
        self.close()


def _like(prefix: str) -> str:
    return prefix.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_")
