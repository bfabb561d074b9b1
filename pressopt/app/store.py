"""The results store: every evaluation and optimisation of a study, in SQLite.

One database file per output folder (``results.sqlite``), opened in WAL mode.
A record is a finished *task* (the baseline evaluation, the optimum, one Pareto
point, one sensitivity re-solve) keyed by the study's hash and a task key such
as ``"optimum"``, ``"pareto/ws/12"`` or ``"sensitivity/stroke_tolerance"``. Each
record is written in one transaction, so a run killed at any moment leaves only
whole records; ``pressopt run --resume`` then reuses every finished task and
computes only the missing ones.

A record holds what a person or a script reads (design vector, metrics, status,
message, iterations, timings, as JSON) and the full result object (the payload:
``SCPResult``, a Pareto front, sensitivity records), so that a resumed run hands
the report exactly what a fresh run would. The payload is data only, never code:
a small tagged JSON encoding (:func:`encode`, :func:`decode`) of the dataclasses
and enums listed in :data:`PAYLOAD_TYPES`, numbers, strings, lists, tuples,
dicts, and numpy arrays and scalars as base64 of their raw little-endian bytes
with dtype and shape, so that floats round-trip bit for bit. Decoding builds
only those types; a store that someone sent you cannot run code.

Each record carries the sha256 of everything it stores (:func:`checksum`). A
record that fails its checksum or its decoding (edited by hand, damaged on disk)
is *damaged*: :meth:`ResultStore.get` reports it (``warn``, ``damaged``) and
returns None, so the task is computed again instead of trusted. A damaged
database file (SQLite finds its pages malformed), a file that is no store, and
the stores of other pressopt versions (schema 1 held pickles, which this
pressopt does not open) raise :class:`~pressopt.errors.StoreError` with what to
do: ``--fresh`` (:func:`set_aside`) or another output folder.
"""

from __future__ import annotations

import base64
import dataclasses
import enum
import hashlib
import importlib
import json
import math
import sqlite3
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import StoreError
from ..jsondata import jsonable

__all__ = [
    "Record",
    "ResultStore",
    "STORE_NAME",
    "PAYLOAD_TYPES",
    "encode",
    "decode",
    "checksum",
    "set_aside",
    "Damaged",
]

STORE_NAME = "results.sqlite"
#: 1: payloads pickled (refused: opening one could run code); 2: tagged JSON + sha256
SCHEMA_VERSION = 2
#: what to do about a store this pressopt cannot use
FRESH_HINT = (
    "rerun with --fresh to set it aside (as {old}) and start a new store, or use another -o folder"
)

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
    payload    TEXT,
    checksum   TEXT NOT NULL,
    created    REAL NOT NULL,
    PRIMARY KEY (study_hash, key)
);
CREATE TABLE IF NOT EXISTS studies (
    study_hash TEXT PRIMARY KEY, name TEXT NOT NULL, text TEXT NOT NULL, created REAL NOT NULL
);
"""
_COLUMNS = (
    "key, kind, status, success, message, x, metrics, nit, timing, data, payload, checksum, created"
)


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
    payload: Any = None  # the result object (SCPResult, ...): PAYLOAD_TYPES, arrays, ...
    created: float = 0.0


def dumps(v: Any) -> str:
    return json.dumps(jsonable(v), allow_nan=False)


# ----- the payload encoding ------------------------------------------------------------
#: the classes a payload may hold ("module:qualname"); decoding builds no other type
PAYLOAD_TYPES = frozenset(
    {
        "pressopt.scp.solver:SCPResult",
        "pressopt.scp.solver:KKT",
        "pressopt.scp.solver:IterationLog",
        "pressopt.scp.solver:Multipliers",
        "pressopt.scp.solver:PeakMultipliers",
        "pressopt.scp.solver:Status",
        "pressopt.analysis.pareto:ParetoFront",
        "pressopt.analysis.pareto:_Point",  # _Point: an anchor's solve
        "pressopt.analysis.sensitivity:ParameterSensitivity",
        "pressopt.analysis.sensitivity:Elasticity",
        "pressopt.analysis.sensitivity:MorrisIndex",
        "pressopt.analysis.sensitivity:ConstraintSensitivity",
        "pressopt.analysis.explore:PriceCurve",
        "pressopt.analysis.explore:CurvePoint",
        "pressopt.analysis.explore:Limit",
        "pressopt.analysis.explore:ActiveSetChange",
        "pressopt.analysis.explore:Boundary",
        "pressopt.analysis.feasibility:FeasibilityMap",
        "pressopt.analysis.feasibility:MapPoint",
        "pressopt.analysis.feasibility:MapGrid",
        "pressopt.analysis.feasibility:MapRange",
    }
)
#: where the classes of stores written before the package's subpackages now live
#: (``pressopt.pareto`` became ``pressopt.analysis.pareto``, ...): such a store is read
MOVED_MODULES = {
    "pressopt.pareto": "pressopt.analysis.pareto",
    "pressopt.sensitivity": "pressopt.analysis.sensitivity",
    "pressopt.explore": "pressopt.analysis.explore",
    "pressopt.feasibility": "pressopt.analysis.feasibility",
}
_NUMERIC = "biufc"  # numpy dtype kinds a payload may hold: bool, int, uint, float, complex
_NONFINITE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}


class Damaged(ValueError):
    """A stored record that fails its checksum or its decoding."""


def _type_name(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def _raw(a: np.ndarray, order: str = "C") -> str:
    """Base64 of the little-endian bytes of ``a``."""
    le = a.astype(a.dtype.newbyteorder("<"), copy=False)
    return base64.b64encode(le.tobytes(order=order)).decode("ascii")


def _dtype(a) -> str:
    dt = np.asarray(a).dtype
    if dt.kind not in _NUMERIC or dt.names is not None or dt.subdtype is not None:
        raise TypeError(f"the results store holds numeric arrays only, not dtype {dt}")
    return dt.newbyteorder("<").str


def encode(v: Any) -> Any:
    """A payload as JSON-able data (tagged objects ``{"$": tag, ...}`` where JSON has no
    type: tuples, non-finite floats, arrays, numpy scalars, enums, dataclasses of
    :data:`PAYLOAD_TYPES`, dicts with other than string keys). Raises TypeError for
    anything else (a function, an object of another class)."""
    t = type(v)
    if v is None or t is bool or t is str or t is int:
        return v
    if t is float:
        if math.isfinite(v):
            return v
        return {"$": "float", "v": "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")}
    if t is complex:
        return {"$": "complex", "v": [encode(v.real), encode(v.imag)]}
    if t is list:
        return [encode(x) for x in v]
    if t is tuple:
        return {"$": "tuple", "v": [encode(x) for x in v]}
    if t is dict:
        if all(type(k) is str for k in v) and "$" not in v:
            return {k: encode(x) for k, x in v.items()}
        return {"$": "dict", "v": [[encode(k), encode(x)] for k, x in v.items()]}
    if t is np.ndarray:
        order = "F" if v.flags.f_contiguous and not v.flags.c_contiguous else "C"
        return {
            "$": "array",
            "dtype": _dtype(v),
            "shape": list(v.shape),
            "order": order,
            "data": _raw(v, order),
        }
    if isinstance(v, np.generic):
        return {"$": "scalar", "dtype": _dtype(v), "data": _raw(np.asarray(v))}
    name = _type_name(t)
    if name not in PAYLOAD_TYPES:
        raise TypeError(
            f"the results store cannot hold a {name} (known: "
            f"{sorted(PAYLOAD_TYPES)}, numbers, strings, arrays)"
        )
    if isinstance(v, enum.Enum):
        return {"$": "enum", "type": name, "name": v.name}
    state = (
        vars(v)
        if hasattr(v, "__dict__")
        else {f.name: getattr(v, f.name) for f in dataclasses.fields(v)}
    )
    return {"$": "object", "type": name, "fields": {k: encode(x) for k, x in state.items()}}


def _payload_type(name: Any) -> type:
    if isinstance(name, str) and ":" in name:
        module, _, qualname = name.partition(":")
        name = f"{MOVED_MODULES.get(module, module)}:{qualname}"
    if name not in PAYLOAD_TYPES:
        raise Damaged(f"unknown type {name!r}")
    module, qualname = name.split(":")
    cls = importlib.import_module(module)
    for part in qualname.split("."):
        cls = getattr(cls, part)
    return cls


def _array(doc: dict, shape: tuple = ()) -> np.ndarray:
    dt = np.dtype(doc["dtype"])
    if dt.kind not in _NUMERIC or dt.names is not None or dt.subdtype is not None:
        raise Damaged(f"dtype {doc['dtype']!r}")
    raw = base64.b64decode(doc["data"], validate=True)
    if len(raw) != math.prod(shape) * dt.itemsize:
        raise Damaged(f"{len(raw)} bytes for shape {list(shape)} of {dt}")
    order = doc.get("order", "C")
    if order not in ("C", "F"):
        raise Damaged(f"array order {order!r}")
    flat = np.frombuffer(raw, dtype=dt)
    return np.array(
        flat.reshape(shape, order=order), dtype=dt.newbyteorder("="), order=order
    )  # a writeable copy in this machine's byte order


def decode(doc: Any) -> Any:
    """The payload :func:`encode` wrote; raises :class:`Damaged` for anything else."""
    t = type(doc)
    if doc is None or t is bool or t is str or t is int or t is float:
        return doc
    if t is list:
        return [decode(x) for x in doc]
    if t is not dict:
        raise Damaged(f"a {t.__name__}")
    tag = doc.get("$")
    if tag is None:
        return {k: decode(x) for k, x in doc.items()}
    try:
        if tag == "float":
            return _NONFINITE[doc["v"]]
        if tag == "complex":
            re, im = (decode(x) for x in doc["v"])
            return complex(float(re), float(im))
        if tag == "tuple":
            return tuple(decode(x) for x in doc["v"])
        if tag == "dict":
            return {decode(k): decode(x) for k, x in doc["v"]}
        if tag == "array":
            shape = doc["shape"]
            if type(shape) is not list or not all(type(n) is int and n >= 0 for n in shape):
                raise Damaged(f"array shape {shape!r}")
            return _array(doc, tuple(shape))
        if tag == "scalar":
            return _array(doc)[()]
        if tag == "enum":
            cls = _payload_type(doc["type"])
            if not issubclass(cls, enum.Enum):
                raise Damaged(f"{doc['type']} is no enum")
            return cls[doc["name"]]
        if tag == "object":
            cls = _payload_type(doc["type"])
            if not dataclasses.is_dataclass(cls) or issubclass(cls, enum.Enum):
                raise Damaged(f"{doc['type']} is no dataclass")
            state = doc["fields"]
            missing = {f.name for f in dataclasses.fields(cls)} - set(state)
            if missing or any(k.startswith("__") for k in state):
                raise Damaged(f"{doc['type']} with fields {sorted(state)}")
            obj = object.__new__(cls)  # restored as pickle restores it: no __init__ run
            for k, x in state.items():
                object.__setattr__(obj, k, decode(x))
            return obj
    except Damaged:
        raise
    except (KeyError, TypeError, ValueError, AttributeError, ImportError) as exc:
        raise Damaged(f"a {tag!r} entry ({type(exc).__name__}: {exc})") from None
    raise Damaged(f"unknown tag {tag!r}")


def checksum(study_hash: str, row: tuple) -> str:
    """sha256 of a record as stored: the study, the key and every column (the JSON
    texts as written), so that a changed number, message or payload is noticed."""
    text = json.dumps([SCHEMA_VERSION, study_hash, *row], separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


# ----- the store ------------------------------------------------------------------------
def _damage(exc: sqlite3.DatabaseError) -> bool:
    """True when SQLite says the file is damaged or no database (not: locked, full)."""
    name = getattr(exc, "sqlite_errorname", "") or ""
    if name.startswith(("SQLITE_CORRUPT", "SQLITE_NOTADB")):
        return True
    return not isinstance(exc, sqlite3.OperationalError) and not name


def set_aside(folder: str | Path) -> Path | None:
    """Move the results store of ``folder`` aside (``results.sqlite.old``, replacing an
    earlier one, with its write-ahead log) for ``--fresh``; the new name, or None when
    there is no store. The caller holds the folder's lock (:mod:`pressopt.app.folder`)."""
    path = Path(folder) / STORE_NAME
    old = path.with_name(STORE_NAME + ".old")
    if not path.exists():
        return None
    for suffix in ("-wal", "-shm"):
        Path(str(old) + suffix).unlink(missing_ok=True)
    path.replace(old)
    wal = Path(str(path) + "-wal")
    if wal.exists():
        wal.replace(str(old) + "-wal")
    Path(str(path) + "-shm").unlink(missing_ok=True)
    return old


class ResultStore:
    """The SQLite store of one output folder.

    Parameters
    ----------
    path : str or Path
        The database file, or a folder (then ``folder/results.sqlite``).
    study_hash : str
        Records are read and written for this study only.
    study_name, study_text : str
        The study's name and file text, recorded with ``study_hash`` when a name is given
        (:meth:`other_versions` counts the other hashes of a name).
    warn : callable, optional
        Called with one line for each damaged record found (it is then computed again).
    """

    def __init__(
        self,
        path: str | Path,
        study_hash: str,
        study_name: str = "",
        study_text: str = "",
        warn: Callable[[str], None] | None = None,
    ):
        path = Path(path)
        if path.is_dir() or not path.suffix:
            path.mkdir(parents=True, exist_ok=True)
            path = path / STORE_NAME
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.study_hash = study_hash
        self.warn = warn
        #: key -> what is wrong, for each damaged record met (computed again, not trusted)
        self.damaged: dict[str, str] = {}
        existed = path.exists() and path.stat().st_size > 0
        self.conn = None
        try:
            self.conn = sqlite3.connect(path, timeout=30.0, isolation_level=None)
            if existed:
                self._check_file()
            self.conn.execute("PRAGMA journal_mode=WAL")
            self.conn.execute("PRAGMA synchronous=NORMAL")
            self.conn.executescript(_SCHEMA)
            with self._tx():
                self.conn.execute(
                    "INSERT OR IGNORE INTO meta VALUES ('schema', ?)", (str(SCHEMA_VERSION),)
                )
                if study_name:
                    self.conn.execute(
                        "INSERT OR IGNORE INTO studies VALUES (?, ?, ?, ?)",
                        (study_hash, study_name, study_text, time.time()),
                    )
        except sqlite3.DatabaseError as exc:
            self._close_quietly()
            raise self._error(exc) from None
        except StoreError:
            self._close_quietly()
            raise

    def _check_file(self) -> None:
        """A store written before: intact (SQLite's quick_check of every page) and of
        this schema; else StoreError saying what to do. Reads only, writes nothing."""
        hint = FRESH_HINT.format(old=self.path.name + ".old")
        problems = [r[0] for r in self.conn.execute("PRAGMA quick_check(5)").fetchall()]
        if problems != ["ok"]:
            first = " ".join(problems[0].split("\n")[0].split())[:120]
            raise StoreError(
                f"{self.path}: the results store is damaged (SQLite's check: "
                f"{first}{', ...' if len(problems) > 1 else ''}); {hint}"
            )
        tables = {
            r[0] for r in self.conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")
        }
        if "meta" not in tables or "tasks" not in tables:
            raise StoreError(
                f"{self.path}: not a pressopt results store (an SQLite file "
                f"with tables {sorted(tables)}); {hint}"
            )
        row = self.conn.execute("SELECT value FROM meta WHERE key = 'schema'").fetchone()
        version = row[0] if row is not None else "?"
        if version == str(SCHEMA_VERSION):
            return
        if version == "1":
            raise StoreError(
                f"{self.path}: a results store of an earlier pressopt (schema 1, "
                "its results stored as Python pickles, which this pressopt does "
                f"not open: loading a pickle can run any code); {hint}"
            )
        raise StoreError(
            f"{self.path}: a results store of schema {version}, this pressopt "
            f"reads schema {SCHEMA_VERSION}; {hint}"
        )

    def _error(self, exc: sqlite3.DatabaseError) -> StoreError:
        """StoreError of an SQLite error: damage, with what to do, or why it failed."""
        hint = FRESH_HINT.format(old=self.path.name + ".old")
        if getattr(exc, "sqlite_errorname", "").startswith("SQLITE_NOTADB"):
            return StoreError(
                f"{self.path}: not a pressopt results store, or damaged (SQLite: {exc}); {hint}"
            )
        if _damage(exc):
            return StoreError(f"{self.path}: the results store is damaged (SQLite: {exc}); {hint}")
        return StoreError(
            f"{self.path}: the results store cannot be used (SQLite: {exc}); "
            "check that the folder is writable and the disk not full, or use "
            "another -o folder"
        )

    @contextmanager
    def _sql(self):
        try:
            yield
        except sqlite3.DatabaseError as exc:
            raise self._error(exc) from None

    def _close_quietly(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            except sqlite3.Error:  # pragma: no cover - a damaged file; nothing to keep
                pass
            self.conn = None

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
        payload = (
            None
            if rec.payload is None
            else json.dumps(encode(rec.payload), allow_nan=False, separators=(",", ":"))
        )
        cols = (
            rec.key,
            rec.kind,
            rec.status,
            int(bool(rec.success)),
            rec.message,
            dumps(rec.x),
            dumps(rec.metrics),
            int(rec.nit),
            dumps(rec.timing),
            dumps(rec.data),
            payload,
        )
        row = (self.study_hash, *cols, checksum(self.study_hash, cols), time.time())
        gone = [(self.study_hash, k) for k in replaces if k != rec.key]
        with self._sql(), self._tx():
            self.conn.execute(
                "INSERT OR REPLACE INTO tasks VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                row,
            )
            if gone:
                self.conn.executemany("DELETE FROM tasks WHERE study_hash = ? AND key = ?", gone)
        self.damaged.pop(rec.key, None)

    def get(self, key: str) -> Record | None:
        """The record of ``key``; None when there is none or it is damaged (then in
        :attr:`damaged`, with a warning)."""
        with self._sql():
            row = self.conn.execute(
                f"SELECT {_COLUMNS} FROM tasks WHERE study_hash = ? AND key = ?",
                (self.study_hash, key),
            ).fetchone()
        return None if row is None else self._record(row)

    def __contains__(self, key: str) -> bool:
        """Whether a record of ``key`` is stored (intact or not: :meth:`get` tells)."""
        with self._sql():
            return (
                self.conn.execute(
                    "SELECT 1 FROM tasks WHERE study_hash = ? AND key = ?", (self.study_hash, key)
                ).fetchone()
                is not None
            )

    def keys(self, prefix: str = "") -> list[str]:
        """The study's record keys under a key prefix, oldest first."""
        with self._sql():
            rows = self.conn.execute(
                "SELECT key FROM tasks WHERE study_hash = ? AND key LIKE ? ESCAPE '\\' "
                "ORDER BY created",
                (self.study_hash, _like(prefix) + "%"),
            ).fetchall()
        return [r[0] for r in rows]

    def records(self, prefix: str = "") -> Iterator[Record]:
        """The intact records under a key prefix (damaged ones are reported, left out)."""
        with self._sql():
            rows = self.conn.execute(
                f"SELECT {_COLUMNS} FROM tasks WHERE study_hash = ? AND key LIKE ? "
                "ESCAPE '\\' ORDER BY created",
                (self.study_hash, _like(prefix) + "%"),
            ).fetchall()
        return (r for r in map(self._record, rows) if r is not None)

    def delete(self, prefix: str = "") -> int:
        """Forget this study's records under a key prefix (all by default)."""
        with self._sql(), self._tx():
            cur = self.conn.execute(
                "DELETE FROM tasks WHERE study_hash = ? AND key LIKE ? ESCAPE '\\'",
                (self.study_hash, _like(prefix) + "%"),
            )
        return cur.rowcount

    def other_versions(self, name: str) -> int:
        """How many other versions (hashes) of study ``name`` the store holds."""
        with self._sql():
            return self.conn.execute(
                "SELECT COUNT(*) FROM studies WHERE name = ? AND study_hash != ?",
                (name, self.study_hash),
            ).fetchone()[0]

    def _record(self, row) -> Record | None:
        key, *cols, stored, t = row
        try:
            if checksum(self.study_hash, (key, *cols)) != stored:
                raise Damaged("its checksum does not match its contents: edited or damaged")
            kind, status, success, message, x, metrics, nit, timing, data, payload = cols
            try:
                return Record(
                    key=key,
                    kind=kind,
                    status=status,
                    success=bool(success),
                    message=message,
                    x=json.loads(x),
                    metrics=json.loads(metrics),
                    nit=nit,
                    timing=json.loads(timing),
                    data=json.loads(data),
                    payload=None if payload is None else decode(json.loads(payload)),
                    created=t,
                )
            except (TypeError, ValueError, RecursionError) as exc:  # JSONDecodeError, Damaged
                raise Damaged(f"it cannot be decoded ({exc})") from None
        except (Damaged, TypeError, ValueError) as exc:  # a checksum of columns of bad types
            why = str(exc) if isinstance(exc, Damaged) else f"bad columns ({exc})"
            if key not in self.damaged and self.warn is not None:
                self.warn(
                    f"{self.path}: the record {key!r} is damaged ({why}); it is not "
                    "used and is computed again"
                )
            self.damaged[key] = why
            return None

    def close(self) -> None:
        """Close the database; closing twice does nothing."""
        self._close_quietly()

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *_):
        self.close()


def _like(prefix: str) -> str:
    return prefix.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_")
