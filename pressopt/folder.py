"""The output folder of a study: one command at a time.

A command that uses an output folder holds the lock file ``.pressopt.lock`` in it
(``flock``; :class:`FolderLock`) from before it opens the results store until it
ends. A second command on the same folder says which process holds it and ends
(:class:`~pressopt.errors.FolderBusy`), or with ``--wait`` waits for it. The
operating system releases the lock when its process ends, however it ends (a crash,
SIGKILL), so a lock file left behind never blocks anybody; the file only tells who
holds the lock now.
"""

from __future__ import annotations

import json
import os
import shlex
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path

from .errors import FolderBusy

__all__ = ["FolderLock", "LOCK_NAME"]

LOCK_NAME = ".pressopt.lock"

try:  # POSIX; elsewhere the folder is not locked
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None


def _command() -> str:
    """The command line of this process, as a person typed it."""
    argv = list(sys.argv)
    if argv and Path(argv[0]).name in ("pressopt", "__main__.py"):
        argv[0] = "pressopt"
    return shlex.join(argv)


class FolderLock:
    """The lock of an output folder (``folder/.pressopt.lock``), held until :meth:`release`.

    Parameters
    ----------
    folder : Path
        Created if need be.
    wait : bool
        Wait for the process holding it; else raise :class:`FolderBusy` at once.
    on_wait : callable, optional
        Told (one line) whom this process waits for.
    """

    def __init__(self, folder: str | Path, wait: bool = False,
                 on_wait: Callable[[str], None] | None = None):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self._fd: int | None = None
        if fcntl is None:  # pragma: no cover - Windows
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = self.holder(fd)
                if not wait:
                    raise FolderBusy(f"{self.folder}: in use by {holder}; wait for it to end "
                                     "(or rerun with --wait to wait for it), or use another "
                                     "-o folder") from None
                if on_wait is not None:
                    on_wait(f"waiting for {holder} to finish with {self.folder} (--wait)")
                fcntl.flock(fd, fcntl.LOCK_EX)
            info = {"pid": os.getpid(), "host": socket.gethostname(), "command": _command(),
                    "since": time.strftime("%Y-%m-%d %H:%M:%S")}
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        except BaseException:
            os.close(fd)  # releases the lock if it was taken
            raise
        self._fd = fd

    @staticmethod
    def holder(fd: int) -> str:
        """Who holds the lock, from what its holder wrote in the lock file."""
        try:
            info = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
            who = f"process {int(info['pid'])}"
            if info.get("host") and info["host"] != socket.gethostname():
                who += f" on {info['host']}"
            return f"{who} (`{info['command']}`, since {info['since']})"
        except (ValueError, KeyError, TypeError, OSError):  # written just now, or by hand
            return "another pressopt process"

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the file releases its lock
            self._fd = None

    def __enter__(self) -> FolderLock:
        return self

    def __exit__(self, *_) -> None:
        self.release()
