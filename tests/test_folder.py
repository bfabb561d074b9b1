"""The output folder (pressopt.folder): its lock (one command at a time, released however
the holder ends)."""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from pressopt import folder as fo
from pressopt.errors import FolderBusy
from pressopt.folder import FolderLock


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
from pressopt.folder import FolderLock
lock = FolderLock(sys.argv[1])
print("held", flush=True)
time.sleep(600)
"""


@pytest.mark.slow
def test_the_lock_of_a_killed_process_is_free(tmp_path):
    """Stale-proof: the system releases a lock when its process ends, even by SIGKILL;
    the lock file left behind blocks nobody."""
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(tmp_path)],
                            stdout=subprocess.PIPE, text=True)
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
