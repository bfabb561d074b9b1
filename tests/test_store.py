"""The results store (pressopt.app.store): round trips, isolation by study, atomic records,
payloads as data that cannot run code (bit for bit), checksums, damaged stores."""

import dataclasses
import json
import os
import pickle
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest

from pressopt.app.store import STORE_NAME, Record, ResultStore, decode, encode, set_aside
from pressopt.errors import StoreError


def rec(key, **kw):
    return Record(key=key, kind="optimisation", **kw)


def test_round_trip_keeps_everything(tmp_path):
    payload = {"x": np.array([1.0, 2.0]), "nested": [1, "a"]}
    with ResultStore(tmp_path, "h1", "study", "text") as st:
        st.put(
            rec(
                "optimum",
                status="CONVERGED",
                message="ok",
                x=[0.05, 0.2],
                metrics={"stroke": 0.1, "bad": float("nan")},
                nit=7,
                timing={"wall": 1.5},
                data={"fun": 2.5},
                payload=payload,
            )
        )
        got = st.get("optimum")
    assert (tmp_path / STORE_NAME).exists()
    assert got.status == "CONVERGED" and got.success and got.message == "ok"
    assert got.x == [0.05, 0.2] and got.nit == 7 and got.timing == {"wall": 1.5}
    assert got.metrics == {"stroke": 0.1, "bad": None}  # non-finite numbers as JSON null
    assert got.data == {"fun": 2.5}
    np.testing.assert_array_equal(got.payload["x"], payload["x"])
    assert got.payload["nested"] == [1, "a"]


def test_records_belong_to_one_study_hash(tmp_path):
    with ResultStore(tmp_path, "aaa") as a, ResultStore(tmp_path, "bbb") as b:
        a.put(rec("optimum", x=[1.0]))
        assert "optimum" in a and "optimum" not in b
        assert b.get("optimum") is None
        b.put(rec("optimum", x=[2.0]))
        assert a.get("optimum").x == [1.0] and b.get("optimum").x == [2.0]


def test_prefixes_are_literal(tmp_path):
    with ResultStore(tmp_path, "h") as st:
        for k in ("pareto/ws/0", "pareto/ws/1", "pareto/eps/0", "pareto_x", "optimum"):
            st.put(rec(k))
        assert sorted(st.keys("pareto/")) == ["pareto/eps/0", "pareto/ws/0", "pareto/ws/1"]
        assert st.keys("pareto_") == ["pareto_x"]  # '_' is no LIKE wildcard here
        assert [r.key for r in st.records("pareto/ws/")] == ["pareto/ws/0", "pareto/ws/1"]
        assert st.delete("pareto/") == 3
        assert sorted(st.keys()) == ["optimum", "pareto_x"]


def test_replacing_a_record(tmp_path):
    with ResultStore(tmp_path, "h") as st:
        st.put(rec("optimum", nit=1))
        st.put(rec("optimum", nit=2))
        assert st.get("optimum").nit == 2 and st.keys() == ["optimum"]


def test_wal_mode_and_bad_files(tmp_path):
    with ResultStore(tmp_path, "h") as st:
        mode = st.conn.execute("PRAGMA journal_mode").fetchone()[0]
    assert mode == "wal"
    bad = tmp_path / "junk.sqlite"
    bad.write_bytes(b"this is not a database" * 100)
    with pytest.raises(
        StoreError,
        match=r"junk.sqlite: not a pressopt results store.*"
        r"--fresh.*another -o folder",
    ):
        ResultStore(bad, "h")
    old = tmp_path / "old"
    ResultStore(old, "h").close()
    c = sqlite3.connect(old / STORE_NAME)
    c.execute("UPDATE meta SET value = '99' WHERE key = 'schema'")
    c.commit()
    c.close()
    with pytest.raises(StoreError, match=r"results store of schema 99.*--fresh"):
        ResultStore(old, "h")


WRITER = """
import sys, numpy as np
from pressopt.app.store import ResultStore, Record
st = ResultStore(sys.argv[1], "h")
i = 0
while True:
    st.put(Record(key=f"task/{i}", kind="evaluation", x=list(np.arange(2000.0) + i),
                  metrics={"i": i}, payload=np.full(20000, float(i))))
    i += 1
    print(i, flush=True)
"""


def test_a_killed_writer_leaves_only_whole_records(tmp_path):
    """SIGKILL at a random moment of a write loop: every stored record is complete."""
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    try:
        for _ in range(30):  # let it write some records
            proc.stdout.readline()
        time.sleep(0.05)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    with ResultStore(tmp_path, "h") as st:
        recs = list(st.records("task/"))
    assert len(recs) >= 30
    for r in recs:
        i = r.metrics["i"]
        assert r.key == f"task/{i}"
        np.testing.assert_array_equal(r.x, np.arange(2000.0) + i)
        np.testing.assert_array_equal(r.payload, np.full(20000, float(i)))
    assert sorted(r.metrics["i"] for r in recs) == list(range(len(recs)))


def test_a_merged_record_replaces_its_parts_in_one_transaction(tmp_path):
    """The anchors of a front are stored one per objective, then merged into one record:
    the store holds the parts or the whole, and a failed write keeps the parts."""
    with ResultStore(tmp_path, "h") as st:
        for k in ("a", "b"):
            st.put(rec(f"pareto/anchors/{k}", x=[1.0]))
        st.put(rec("other", x=[2.0]))
        with pytest.raises(TypeError):  # the record cannot be written: nothing changes
            st.put(
                rec("pareto/anchors", x=[object()]),
                replaces=["pareto/anchors/a", "pareto/anchors/b"],
            )
        assert st.keys("pareto/") == ["pareto/anchors/a", "pareto/anchors/b"]
        st.put(
            rec("pareto/anchors", x=[1.0, 1.0]),
            replaces=["pareto/anchors/a", "pareto/anchors/b", "pareto/anchors"],
        )
        assert st.keys() == ["other", "pareto/anchors"]
        assert st.get("pareto/anchors").x == [1.0, 1.0]


# ----- payloads are data: no code runs, floats round-trip bit for bit (issue item 8) -------
class _Trap:
    """Unpickling this creates the file ``path``: what a hostile store would do."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _trap_store(folder, marker, schema):
    """A store whose optimum payload, unpickled, would create ``marker``."""
    folder.mkdir()
    c = sqlite3.connect(folder / STORE_NAME)
    c.executescript("""
        CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
        CREATE TABLE tasks (study_hash TEXT NOT NULL, key TEXT NOT NULL, kind TEXT NOT NULL,
            status TEXT NOT NULL, success INTEGER NOT NULL, message TEXT NOT NULL,
            x TEXT NOT NULL, metrics TEXT NOT NULL, nit INTEGER NOT NULL,
            timing TEXT NOT NULL, data TEXT NOT NULL, payload BLOB, created REAL NOT NULL,
            PRIMARY KEY (study_hash, key));
        CREATE TABLE studies (study_hash TEXT PRIMARY KEY, name TEXT NOT NULL,
            text TEXT NOT NULL, created REAL NOT NULL);""")
    c.execute("INSERT INTO meta VALUES ('schema', ?)", (str(schema),))
    c.execute(
        "INSERT INTO tasks VALUES ('h', 'optimum', 'optimisation', 'CONVERGED', 1, '', "
        "'[0.05]', '{}', 3, '{}', '{}', ?, 0.0)",
        (pickle.dumps(_Trap(marker)),),
    )
    c.commit()
    c.close()


def test_an_old_pickle_store_is_refused_unopened(tmp_path):
    """Schema 1 stored pickles: opening one ran whatever it held. It is refused with what
    to do (--fresh), and nothing of it is unpickled."""
    marker = tmp_path / "ran"
    _trap_store(tmp_path / "old", marker, schema=1)
    with pytest.raises(StoreError) as e:
        with ResultStore(tmp_path / "old", "h") as st:
            st.get("optimum")
    msg = str(e.value)
    assert msg.startswith(str(tmp_path / "old" / STORE_NAME))
    assert "earlier pressopt" in msg and "pickle" in msg and "--fresh" in msg
    assert not marker.exists()


def test_a_payload_that_is_code_is_not_run(tmp_path):
    """A pickle put in a current store's payload column: no code runs, the record is
    damaged (not used, reported)."""
    marker = tmp_path / "ran"
    with ResultStore(tmp_path, "h") as st:
        st.put(rec("optimum", x=[0.05], payload={"a": 1}))
    c = sqlite3.connect(tmp_path / STORE_NAME)
    c.execute("UPDATE tasks SET payload = ?", (pickle.dumps(_Trap(marker)),))
    c.commit()
    c.close()
    warned = []
    with ResultStore(tmp_path, "h", warn=warned.append) as st:
        assert st.get("optimum") is None and "optimum" in st.damaged
    assert not marker.exists()
    assert len(warned) == 1 and "'optimum' is damaged" in warned[0]
    assert "computed again" in warned[0]


def test_a_hand_edited_number_is_detected(tmp_path):
    """Issue item 8: an objective edited to 0.001 in the store was reused and reported as
    -100 %. Each record carries a sha256 of what it stores: the edit is found."""
    with ResultStore(tmp_path, "h") as st:
        st.put(rec("optimum", x=[0.05], metrics={"objective": 1.9769}, payload={"f": 1.9769}))
        st.put(rec("baseline", x=[0.05], metrics={"objective": 2.0}))
    for column, old, new in [
        ("metrics", "1.9769", "0.001"),
        ("payload", "1.9769", "0.001"),
        ("x", "0.05", "0.06"),
        ("status", "OK", "CONVERGED"),
    ]:
        c = sqlite3.connect(tmp_path / STORE_NAME)
        c.execute(
            f"UPDATE tasks SET {column} = replace({column}, ?, ?) WHERE key = 'optimum'", (old, new)
        )
        c.commit()
        c.close()
        warned = []
        with ResultStore(tmp_path, "h", warn=warned.append) as st:
            assert st.get("optimum") is None, column
            assert "checksum" in st.damaged["optimum"]
            assert st.get("baseline").metrics == {"objective": 2.0}  # the others are kept
            assert [r.key for r in st.records()] == ["baseline"]
            st.put(
                rec("optimum", x=[0.05], metrics={"objective": 1.9769}, payload={"f": 1.9769})
            )  # computed again: a whole record again
            assert st.get("optimum").metrics == {"objective": 1.9769}
            assert "optimum" not in st.damaged
        assert len(warned) == 1


def _assert_identical(a, b, where="payload"):
    """Same types, same values bit for bit (arrays: dtype, shape, memory order, bytes)."""
    assert type(a) is type(b), where
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, where
        assert a.flags.f_contiguous == b.flags.f_contiguous and b.flags.writeable, where
        assert a.tobytes(order="A") == b.tobytes(order="A"), where
    elif isinstance(a, np.generic):
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), where
    elif isinstance(a, float):
        assert (np.isnan(a) and np.isnan(b)) or np.float64(a).tobytes() == np.float64(
            b
        ).tobytes(), where
    elif isinstance(a, dict):
        assert list(a) == list(b), where
        for k in a:
            _assert_identical(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_identical(x, y, f"{where}[{i}]")
    elif dataclasses.is_dataclass(a):
        assert vars(a).keys() == vars(b).keys(), where
        for k in vars(a):
            _assert_identical(getattr(a, k), getattr(b, k), f"{where}.{k}")
    else:
        assert a == b, where


def _payloads():
    """One object of every kind a store holds, with awkward numbers in it."""
    from pressopt.analysis import pareto, sensitivity
    from pressopt.scp import solver
    from pressopt.scp.solver import SCPResult, Status

    rng = np.random.default_rng(7)
    n, k = 3, 4
    KKT, Multipliers, PeakMultipliers = solver.KKT, solver.Multipliers, solver.PeakMultipliers
    hist = solver.IterationLog(
        *[rng.standard_normal(k) for _ in range(8)],
        rows=np.arange(k, dtype=np.int64),
        x=rng.standard_normal((k, n)),
        accepted=np.array([True, False, True, True]),
    )
    res = SCPResult(
        x=np.array([0.1 + 0.2, -0.0, 5e-324]),
        fun=float(np.nextafter(1.0, 2.0)),
        status=Status.MAX_ITER,
        message="max_iter reached",
        nit=3,
        nfev=9,
        njev=4,
        multipliers=Multipliers(
            [rng.standard_normal(2), np.zeros(0)],
            rng.standard_normal(n),
            [PeakMultipliers("torque", rng.random(5), np.ones(5), rng.random(5))],
        ),
        kkt=KKT(1e-9, float("inf"), float("nan")),
        max_violation=np.float64(1e-12),
        history=hist,
        backend="clarabel",
        timing={"total": 0.5, "qp_solves": 7},
        tol=1e-8,
        hessian=np.asfortranarray(rng.standard_normal((n, n))),
    )
    point = pareto._Point(
        x=res.x,
        f=np.array([1.0, 2.0]),
        result=res,
        status=res.status,
        message="m",
        nfev=9,
        njev=4,
        kind="anchor",
        target=np.eye(2)[0],
    )
    front = pareto.ParetoFront(
        X=rng.standard_normal((2, n)),
        F=rng.standard_normal((2, 2)),
        objectives=("delta_a", "p_loss"),
        method="anchors",
        results=[res, None],
        status=[Status.CONVERGED, Status.EVALUATION_FAILED],
        messages=["a", "b"],
        metrics=[{"stroke": 0.1}, {}],
        targets=np.eye(2),
        kinds=["anchor", "anchor"],
        utopia=np.zeros(2),
        nadir=np.ones(2),
        payoff=np.eye(2),
        nfev=np.array([3, 4]),
        njev=np.array([1, 2]),
        variables=("l", "e"),
        x_scale=None,
        info={1: "int key", "$": "dollar key", (1, 2): [1j, np.int32(-3), np.bool_(True)]},
    )
    psens = sensitivity.ParameterSensitivity(
        "masses.slide", "kg", 12.0, 0.01, 0.06, step=0.012, design_derivative={"l": 1e-3}
    )
    elast = sensitivity.Elasticity("delta_a", "m/s^2", 41.0, {"l": -1.0}, {"l": 0.3}, {"l": 0.2})
    morris = sensitivity.MorrisIndex("delta_a", "l", 0.1, 0.2, 0.3, 0.01, 0.5)
    return {
        "result": res,
        "anchor": point,
        "front": front,
        "parameters": [psens],
        "elasticities": {"baseline": [elast]},
        "screening": [morris],
        "scalars": (np.float32(0.1), np.uint8(255), np.complex128(1 - 2j), 2**70),
    }


def test_payloads_round_trip_bit_for_bit(tmp_path):
    """What a resumed run reads back is what the run computed: every type, every bit
    (so a killed-and-resumed run writes the results.json of an uninterrupted one)."""
    payloads = _payloads()
    with ResultStore(tmp_path, "h") as st:
        for name, p in payloads.items():
            st.put(rec(name, payload=p))
    with ResultStore(tmp_path, "h") as st:
        for name, p in payloads.items():
            got = st.get(name).payload
            _assert_identical(p, got, name)
    front = ResultStore(tmp_path, "h").get("front").payload
    assert front.success.tolist() == [False, False] and len(front) == 2  # methods work
    assert ResultStore(tmp_path, "h").get("result").payload.status.name == "MAX_ITER"
    raw = (
        sqlite3.connect(tmp_path / STORE_NAME)
        .execute("SELECT payload FROM tasks WHERE key = 'result'")
        .fetchone()[0]
    )
    assert isinstance(raw, str) and json.loads(raw)["type"] == "pressopt.scp.solver:SCPResult"


def test_only_known_types_are_stored_or_built(tmp_path):
    with ResultStore(tmp_path, "h") as st:
        for bad in (
            object(),
            lambda: 0,
            np.array([object()]),
            {"f": print},
            np.zeros(2, dtype=[("a", "f8")]),
        ):
            with pytest.raises(TypeError, match="results store"):
                st.put(rec("x", payload=bad))
        assert st.keys() == []
    for doc in [
        {"$": "object", "type": "os:system", "fields": {}},
        {"$": "object", "type": "subprocess:Popen", "fields": {"args": "ls"}},
        {"$": "enum", "type": "pressopt.scp.solver:SCPResult", "name": "x"},
        {"$": "array", "dtype": "|O", "shape": [1], "data": ""},
        {"$": "array", "dtype": "<f8", "shape": [2], "data": "AAAA"},
        {"$": "object", "type": "pressopt.scp.solver:KKT", "fields": {"max": 1}},
        {"$": "pickle", "v": ""},
        {"$": "float", "v": "1e309"},
    ]:
        with pytest.raises(ValueError):
            decode(doc)
    assert decode(encode({"$": 1})) == {"$": 1}


def test_a_store_written_before_the_subpackages_is_read():
    """Payloads name their classes by module; a store written when ``pressopt.feasibility``
    (now ``pressopt.analysis.feasibility``) was a top-level module still decodes."""
    from pressopt.analysis.feasibility import MapRange

    m = MapRange(("r", "l"), (("40 mm", None), (None, None)), 5)
    doc = encode(m)
    assert doc["type"] == "pressopt.analysis.feasibility:MapRange"
    assert decode({**doc, "type": "pressopt.feasibility:MapRange"}) == m
    with pytest.raises(ValueError, match="unknown type"):
        decode({**doc, "type": "pressopt.elsewhere:MapRange"})


# ----- damaged stores (issue item 7) --------------------------------------------------
def test_garbage_in_the_middle_of_the_store_is_named(tmp_path):
    """Issue item 7: garbage in the middle of results.sqlite raised sqlite3.DatabaseError.
    It is a StoreError naming the file, what is wrong and what to do."""
    with ResultStore(tmp_path, "h") as st:
        for i in range(40):
            st.put(rec(f"task/{i}", x=list(np.arange(300.0) + i), payload=np.full(500, i)))
        st.conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    path = tmp_path / STORE_NAME
    size = path.stat().st_size
    with open(path, "r+b") as fh:
        fh.seek(size // 3)
        fh.write(np.random.default_rng(1).bytes(size // 3))
    with pytest.raises(StoreError) as e:
        with ResultStore(tmp_path, "h") as st:
            list(st.records())
    msg = str(e.value)
    assert msg.startswith(f"{path}: the results store is damaged (SQLite")
    assert "--fresh" in msg and "another -o folder" in msg and "\n" not in msg


def test_set_aside_moves_the_store_and_its_log(tmp_path):
    assert set_aside(tmp_path) is None
    st = ResultStore(tmp_path, "h")
    st.put(rec("optimum", x=[1.0]))  # in the write-ahead log, not yet in the file
    old = set_aside(tmp_path)
    st.close()
    assert old == tmp_path / (STORE_NAME + ".old") and not (tmp_path / STORE_NAME).exists()
    with ResultStore(old, "h") as st:  # the old store is whole, its log beside it
        assert st.get("optimum").x == [1.0]
    with ResultStore(tmp_path, "h") as st:
        assert st.keys() == []
