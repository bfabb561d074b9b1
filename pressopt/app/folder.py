"""The output folder of a study: one command at a time, one consistent set of results.

**The lock.** A command that uses an output folder holds the lock file
``.pressopt.lock`` in it (``flock``; :class:`FolderLock`) from before it opens the
results store until it ends. A second command on the same folder says which process
holds it and ends (:class:`~pressopt.errors.FolderBusy`), or with ``--wait`` waits
for it. The operating system releases the lock when its process ends, however it
ends (a crash, SIGKILL), so a lock file left behind never blocks anybody; the file
only tells who holds the lock now.

**The result set.** The files a command writes (``report.html``, ``results.json``,
``designs.csv``, ``front.csv``, ``sensitivity.csv``) are one set, written aside in
``.pressopt-next/`` with a ``manifest.json`` that names each file of the set with its
sha256, the command, the study and whether the run succeeded (:class:`OutputSet`).
The finished set becomes ``.pressopt-commit/`` in one rename, and is then moved into
place: the files of the set replace those of the earlier set, files of the earlier
set that the new one does not have are removed, the manifest comes last. A command
killed while it moves the files leaves ``.pressopt-commit/``, which the next command
on the folder moves into place first (:func:`recover`), so the folder always ends up
holding one whole set. A run that failed (exit 1) leaves the last complete set in the
folder as it is and puts its own set in ``failed/``; a complete set removes an earlier
``failed/``.
"""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path

from ..errors import FolderBusy

__all__ = [
    "FolderLock",
    "OutputSet",
    "Committed",
    "recover",
    "read_manifest",
    "LOCK_NAME",
    "MANIFEST_NAME",
    "FAILED_DIR",
]

LOCK_NAME = ".pressopt.lock"
MANIFEST_NAME = "manifest.json"
FAILED_DIR = "failed"
STAGING_DIR = ".pressopt-next"  # a set being written (incomplete: removed when found)
COMMIT_DIR = ".pressopt-commit"  # a complete set being moved into place (finished when found)
#: the files pressopt wrote before folders had manifests (replaced, or removed, by a set)
KNOWN_OUTPUTS = ("report.html", "results.json", "designs.csv", "front.csv", "sensitivity.csv")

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

    def __init__(
        self, folder: str | Path, wait: bool = False, on_wait: Callable[[str], None] | None = None
    ):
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
                    raise FolderBusy(
                        f"{self.folder}: in use by {holder}; wait for it to end "
                        "(or rerun with --wait to wait for it), or use another "
                        "-o folder"
                    ) from None
                if on_wait is not None:
                    on_wait(f"waiting for {holder} to finish with {self.folder} (--wait)")
                fcntl.flock(fd, fcntl.LOCK_EX)
            info = {
                "pid": os.getpid(),
                "host": socket.gethostname(),
                "command": _command(),
                "since": time.strftime("%Y-%m-%d %H:%M:%S"),
            }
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
        """Release the lock (closing its file); releasing twice does nothing."""
        if self._fd is not None:
            os.close(self._fd)  # closing the file releases its lock
            self._fd = None

    def __enter__(self) -> FolderLock:
        return self

    def __exit__(self, *_) -> None:
        self.release()


# ----- the result set ----------------------------------------------------------------
def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _fsync(path: Path) -> None:
    """Flush a file (or a folder's entries) to the disk, so a rename after it is whole."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - a folder cannot be opened (Windows)
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - file systems that cannot sync folders
        pass
    finally:
        os.close(fd)


def read_manifest(folder: str | Path) -> dict | None:
    """The manifest of the set in ``folder`` (None without one, or unreadable)."""
    try:
        doc = json.loads((Path(folder) / MANIFEST_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) and isinstance(doc.get("files"), dict) else None


def _members(folder: Path) -> set[str]:
    """The files of the set in ``folder``: its manifest's, else those pressopt writes."""
    m = read_manifest(folder)
    names = set(m["files"]) if m is not None else set(KNOWN_OUTPUTS)
    return {n for n in names if "/" not in n and n not in ("", ".", "..", MANIFEST_NAME)}


class Committed:
    """Where a set went: its folder, its files, and those of the earlier set removed."""

    def __init__(self, folder: Path, files: list[Path], removed: list[str]):
        self.folder, self.files, self.removed = folder, files, removed


def _apply(folder: Path) -> Committed:
    """Move the complete set of ``folder/.pressopt-commit`` into place (again, if a
    command was killed while it did: each step can be repeated)."""
    journal = folder / COMMIT_DIR
    m = json.loads((journal / MANIFEST_NAME).read_text(encoding="utf-8"))
    target = folder / FAILED_DIR if m.get("folder") == FAILED_DIR else folder
    target.mkdir(exist_ok=True)
    old = _members(target)
    (target / MANIFEST_NAME).unlink(missing_ok=True)  # no manifest names a set half moved
    new = list(m["files"])
    for name in new:
        src = journal / name
        if src.exists():
            os.replace(src, target / name)
    removed = sorted(n for n in old - set(new) if (target / n).exists())
    for name in removed:
        (target / name).unlink()
    if target == folder and m.get("complete"):  # a complete set ends an earlier failure
        failed = folder / FAILED_DIR
        if failed.is_dir():
            for name in _members(failed) | {MANIFEST_NAME}:
                (failed / name).unlink(missing_ok=True)
            try:
                failed.rmdir()
            except OSError:  # something else is in it: left as it is
                pass
    os.replace(journal / MANIFEST_NAME, target / MANIFEST_NAME)
    _fsync(target)
    journal.rmdir()
    return Committed(target, [target / n for n in new], removed)


def recover(folder: str | Path) -> Committed | None:
    """Finish what a killed command left in ``folder``: a complete set is moved into
    place, an incomplete one removed. The caller holds the folder's lock."""
    import shutil

    folder = Path(folder)
    done = None
    journal = folder / COMMIT_DIR
    if (journal / MANIFEST_NAME).exists():
        done = _apply(folder)
    elif journal.exists():  # pragma: no cover - the manifest is written before the rename
        shutil.rmtree(journal, ignore_errors=True)
    shutil.rmtree(folder / STAGING_DIR, ignore_errors=True)
    return done


class OutputSet:
    """The files of one command, written in :attr:`dir` and moved into the folder
    together by :meth:`commit`. The caller holds the folder's lock."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        recover(self.folder)
        self.dir = self.folder / STAGING_DIR
        self.dir.mkdir(parents=True)

    def commit(self, *, complete: bool, **info) -> Committed:
        """Name every file written in :attr:`dir` in the manifest (with ``info``), then
        move the set into the folder (``complete``) or into ``failed/``."""
        files = {}
        for p in sorted(self.dir.iterdir()):
            if p.name != MANIFEST_NAME and p.is_file():
                _fsync(p)
                files[p.name] = {"sha256": _sha256(p), "bytes": p.stat().st_size}
        doc = {
            **info,
            "complete": bool(complete),
            "folder": "." if complete else FAILED_DIR,
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "files": files,
        }
        (self.dir / MANIFEST_NAME).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
        _fsync(self.dir / MANIFEST_NAME)
        _fsync(self.dir)
        os.replace(self.dir, self.folder / COMMIT_DIR)  # from here on the set is whole
        return _apply(self.folder)

    def discard(self) -> None:
        """Drop the set: delete :attr:`dir` with what was written in it, nothing else."""
        import shutil

        shutil.rmtree(self.dir, ignore_errors=True)
