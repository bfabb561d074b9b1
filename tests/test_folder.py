"""The output folder (pressopt.app.folder): its lock (one command at a time, released however
the holder ends) and its one consistent set of result files (written aside, moved into
place together, finished by the next command when a commit was killed half-way)."""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from pressopt.app import folder as fo
from pressopt.app.folder import FAILED_DIR, MANIFEST_NAME, FolderLock, OutputSet, recover
from pressopt.errors import FolderBusy


# ----- the lock (issue item 2) ----------------------------------------------------------
def test_a_held_folder_names_its_holder(tmp_path):
    with FolderLock(tmp_path / "out"):
        with pytest.raises(FolderBusy) as e:
            FolderLock(tmp_path / "out")
    msg = str(e.value)
    assert msg.startswith(f"{tmp_path / 'out'}: in use by process {os.getpid()} (`")
    assert "--wait" in msg and "another -o folder" in msg
    FolderLock(tmp_path / "out").release()  # released: free again


def test_wait_waits_for_the_holder(tmp_path):
    held = FolderLock(tmp_path)
    timer = threading.Timer(0.5, held.release)
    told = []
    t0 = time.monotonic()
    timer.start()
    try:
        with FolderLock(tmp_path, wait=True, on_wait=told.append):
            assert time.monotonic() - t0 >= 0.4
    finally:
        timer.cancel()
        held.release()
    assert len(told) == 1 and told[0].startswith(f"waiting for process {os.getpid()}")


HOLDER = """
import sys, time
from pressopt.app.folder import FolderLock
lock = FolderLock(sys.argv[1])
print("held", flush=True)
time.sleep(600)
"""


@pytest.mark.slow
def test_the_lock_of_a_killed_process_is_free(tmp_path):
    """Stale-proof: the system releases a lock when its process ends, even by SIGKILL;
    the lock file left behind blocks nobody."""
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout.readline().strip() == "held"
        with pytest.raises(FolderBusy, match=f"in use by process {proc.pid} "):
            FolderLock(tmp_path)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert (tmp_path / fo.LOCK_NAME).exists()
    with FolderLock(tmp_path) as lock:
        info = json.loads((tmp_path / fo.LOCK_NAME).read_text())
        assert info["pid"] == os.getpid() and lock.path == tmp_path / fo.LOCK_NAME


# ----- the result set (issue item 1) -----------------------------------------------------
def _set(folder, complete=True, **files):
    s = OutputSet(folder)
    for name, text in files.items():
        (s.dir / name.replace("_", ".")).write_text(text)
    return s.commit(complete=complete, command="test")


def _files(folder):
    return {p.name: p.read_text() for p in folder.iterdir() if p.is_file()}


def test_a_set_replaces_the_set_before_it(tmp_path):
    _set(tmp_path, results_json="1", front_csv="1")
    done = _set(tmp_path, results_json="2")
    assert done.removed == ["front.csv"] and done.files == [tmp_path / "results.json"]
    files = _files(tmp_path)
    assert set(files) == {"results.json", MANIFEST_NAME} and files["results.json"] == "2"
    assert set(json.loads(files[MANIFEST_NAME])["files"]) == {"results.json"}


def test_a_failed_set_goes_aside_and_a_complete_one_ends_it(tmp_path):
    _set(tmp_path, results_json="good", report_html="good")
    done = _set(tmp_path, complete=False, results_json="bad")
    assert done.folder == tmp_path / FAILED_DIR
    assert _files(tmp_path)["results.json"] == "good" and "report.html" in _files(tmp_path)
    assert _files(tmp_path / FAILED_DIR)["results.json"] == "bad"
    assert json.loads(_files(tmp_path)[MANIFEST_NAME])["complete"] is True
    _set(tmp_path, results_json="better", report_html="better")
    assert not (tmp_path / FAILED_DIR).exists()


def test_a_commit_killed_half_way_is_finished_by_the_next_command(tmp_path, monkeypatch):
    """The set is whole once it is renamed to .pressopt-commit: a command killed while it
    moves the files into place leaves that folder, and the next one finishes the move."""
    _set(tmp_path, results_json="old", designs_csv="old", front_csv="old")
    moved = []
    replace = os.replace

    def dies_after_one(src, dst):
        if moved and str(src).endswith((".csv", ".json")):
            raise KeyboardInterrupt  # as a kill between two renames
        moved.append(src)
        return replace(src, dst)

    monkeypatch.setattr(fo.os, "replace", dies_after_one)
    with pytest.raises(KeyboardInterrupt):
        _set(tmp_path, results_json="new", designs_csv="new")
    monkeypatch.setattr(fo.os, "replace", replace)
    assert (tmp_path / fo.COMMIT_DIR).is_dir() and not (tmp_path / MANIFEST_NAME).exists()
    done = recover(tmp_path)
    assert done is not None and done.removed == ["front.csv"]
    files = _files(tmp_path)
    assert files["results.json"] == files["designs.csv"] == "new" and "front.csv" not in files
    assert not (tmp_path / fo.COMMIT_DIR).exists()


def test_an_unfinished_set_is_dropped(tmp_path):
    _set(tmp_path, results_json="old")
    s = OutputSet(tmp_path)
    (s.dir / "results.json").write_text("half")  # then the command was killed
    assert recover(tmp_path) is None
    assert not s.dir.exists() and _files(tmp_path)["results.json"] == "old"
