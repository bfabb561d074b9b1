"""The results store (pressopt.store): round trips, isolation by study, atomic records."""

import os
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest

from pressopt.errors import StudyError
from pressopt.store import STORE_NAME, Record, ResultStore


def rec(key, **kw):
    return Record(key=key, kind="optimisation", **kw)


def test_round_trip_keeps_everything(tmp_path):
    payload = {"x": np.array([1.0, 2.0]), "nested": [1, "a"]}
    with ResultStore(tmp_path, "h1", "study", "text") as st:
        st.put(rec("optimum", status="CONVERGED", message="ok", x=[0.05, 0.2],
                   metrics={"stroke": 0.1, "bad": float("nan")}, nit=7,
                   timing={"wall": 1.5}, data={"fun": 2.5}, payload=payload))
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
    with pytest.raises(StudyError, match=r"junk.sqlite: not a pressopt results store"):
        ResultStore(bad, "h")
    old = tmp_path / "old"
    ResultStore(old, "h").close()
    c = sqlite3.connect(old / STORE_NAME)
    c.execute("UPDATE meta SET value = '99' WHERE key = 'schema'")
    c.commit()
    c.close()
    with pytest.raises(StudyError, match=r"results store of schema 99"):
        ResultStore(old, "h")


WRITER = """
import sys, numpy as np
from pressopt.store import ResultStore, Record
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
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path)],
                            stdout=subprocess.PIPE, text=True)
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
            st.put(rec("pareto/anchors", x=[object()]),
                   replaces=["pareto/anchors/a", "pareto/anchors/b"])
        assert st.keys("pareto/") == ["pareto/anchors/a", "pareto/anchors/b"]
        st.put(rec("pareto/anchors", x=[1.0, 1.0]),
               replaces=["pareto/anchors/a", "pareto/anchors/b", "pareto/anchors"])
        assert st.keys() == ["other", "pareto/anchors"]
        assert st.get("pareto/anchors").x == [1.0, 1.0]
