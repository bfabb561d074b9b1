"""Executors: tasks in this process, on local worker processes or on a Dask cluster, with
the same results as a serial run."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from ..errors import StudyError
from .store import Record
from .tasks import run_task, warm, worker_init, worker_ready

# ----- executors -------------------------------------------------------------------------
#: environment of local worker processes (unless already set): single-threaded BLAS
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class Executor:
    """Runs task specs serially, on local processes or on a Dask cluster.

    In parallel, at most one task per worker is in flight: tasks start in the order
    given, the next one as soon as a worker is free (no waves), and one not started
    yet can still be dropped. That lets a sweep offer *spare* tasks, which run only on
    a worker that no task of the sweep is waiting for: work a later step may need (the
    anchors from the start design, needed if one from the optimum fails). A task is
    pure, so where and whether it ran ahead changes no result. A spare still running
    when its sweep ends is kept in flight and adopted by a later :meth:`map` of the same
    key, not started again, or :meth:`abandon`-ed: it stops at its next iteration (a
    flag file it checks; local workers and a cluster on this machine) and frees its
    worker for the next sweep.
    """

    def __init__(self, workers: int = 1, scheduler: str | None = None):
        self.workers, self.scheduler = workers, scheduler
        self._pool = None
        self._client = None
        self._flight: dict[str, Any] = {}  # key -> future of a started, uncollected task
        self._done: dict[str, Record] = {}  # finished tasks no map has asked for yet
        self._warming: list = []
        self._stopping: list = []  # futures of abandoned spares, until they end
        self._stop_dir: str | None = None
        if scheduler is not None:  # connect now: a wrong address fails before any work
            try:
                from distributed import Client
            except ImportError:
                raise StudyError(
                    '--scheduler needs Dask: pip install "dask[distributed]"'
                ) from None
            try:
                self._client = Client(scheduler, timeout="5s")
            except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, ValueError
                raise StudyError(
                    f"--scheduler {scheduler}: cannot reach the Dask scheduler "
                    f"({type(exc).__name__}: {exc})"
                ) from None

    @property
    def parallel(self) -> bool:
        """True when tasks run on worker processes or on Dask, not in this process."""
        return self.scheduler is not None or self.workers > 1

    @property
    def slots(self) -> int:
        """Tasks run at once: the workers (Dask: the cluster's worker threads now)."""
        if self._client is not None:
            return max(1, sum(self._client.nthreads().values()))
        return max(1, self.workers)

    def start(self, text: str, path: str | None) -> None:
        """Start the workers now and let each parse the study and import the solver,
        while this process does the steps before the sweeps."""
        if self._client is not None:
            self._warming = [
                self._client.submit(
                    warm, text, path, workers=[w], allow_other_workers=False, pure=False
                )
                for w in self._client.nthreads()
            ]
        elif self.workers > 1:
            self._processes(text, path)

    def map(
        self,
        text: str,
        path: str | None,
        specs: list[dict],
        spare: Iterable[dict] = (),
        spare_when: Callable[[Record], bool] | None = None,
    ) -> Iterator[Record]:
        """Records of ``specs`` in the order they finish.

        ``spare`` tasks (parallel only) start when no task of ``specs`` is left to
        start, and if ``spare_when`` is given, only once it holds for a record of
        ``specs`` (the need is known: no work is spent on a guess, which on a machine
        that other sessions load would slow ``specs`` down). Their records come too when
        they finish before the last of ``specs``.
        """
        if not specs:
            return
        if not self.parallel:
            for s in specs:
                yield run_task(text, path, s)
            return
        want = {s["key"] for s in specs}
        extra = [s for s in spare if s["key"] not in want]
        keys = want | {s["key"] for s in extra}
        got = [k for k in self._done if k in keys]
        for k in got:
            want.discard(k)
            yield self._done.pop(k)
        spares = {s["key"] for s in extra}
        queue = [s for s in specs if s["key"] not in got]
        later = [s for s in extra if s["key"] not in got]
        armed = spare_when is None
        slots = self.slots
        while want:
            while len(self._flight) + len(self._stopping) < slots:
                if queue or (armed and later):
                    s = queue.pop(0) if queue else later.pop(0)
                else:
                    break
                if s["key"] not in self._flight:  # else adopted: it runs already
                    if s["key"] in spares:
                        s = {**s, "stop": self._stop_file(s["key"])}
                    self._flight[s["key"]] = self._submit(text, path, s)
            for key, rec in self._wait():
                if key in keys:
                    want.discard(key)
                    armed = armed or (key not in spares and spare_when(rec))
                    yield rec
                else:  # a spare of an earlier map
                    self._done[key] = rec

    def abandon(self, keys: Iterable[str]) -> None:
        """Spares no sweep will ask for: stop those still running, forget those done."""
        for k in keys:
            self._done.pop(k, None)
            if k in self._flight:
                Path(self._stop_file(k)).touch()
                self._stopping.append(self._flight.pop(k))

    def _stop_file(self, key: str) -> str:
        if self._stop_dir is None:
            import tempfile

            self._stop_dir = tempfile.mkdtemp(prefix="pressopt-spares-")
        return os.path.join(self._stop_dir, key.replace("/", "-"))

    def _submit(self, text, path, spec):
        if self._client is not None:
            key = f"pressopt-{spec['key'].replace('/', '-')}-{time.time_ns()}"
            return self._client.submit(run_task, text, path, spec, pure=False, key=key)
        return self._processes(text, path).submit(run_task, text, path, spec)

    def _wait(self) -> list[tuple[str, Record]]:
        """Wait for one task in flight to finish; the finished ones, by key."""
        futures = [*self._flight.values(), *self._stopping]
        if self._client is not None:
            from distributed import wait
        else:
            from concurrent.futures import wait
        done, _ = wait(futures, return_when="FIRST_COMPLETED")
        self._stopping = [f for f in self._stopping if f not in done]  # results unused
        out = []
        for key, f in list(self._flight.items()):
            if f in done:
                del self._flight[key]
                out.append((key, f.result()))
        return out

    def _processes(self, text, path):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        if self._pool is None:
            ctx = mp.get_context("spawn" if sys.platform == "win32" else "forkserver")
            self._pool = ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=ctx,
                initializer=worker_init,
                initargs=(text, path),
            )
            # one BLAS thread per worker, as Dask gives its workers: N workers with N
            # BLAS threads each would fight over the cores. The workers (and the fork
            # server) start now, inside this environment; this process keeps its own.
            saved = {k: os.environ.get(k) for k in WORKER_ENV}
            os.environ.update({k: v for k, v in WORKER_ENV.items() if saved[k] is None})
            try:
                for _ in range(self.workers):  # start every worker now (each warms itself)
                    self._pool.submit(worker_ready)
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
        return self._pool

    def close(self) -> None:
        """Stop the workers (local ones are terminated, not waited for, while a task still
        runs), disconnect from the cluster and drop every task not collected."""
        running = [f for f in [*self._flight.values(), *self._stopping] if not f.done()]
        self._flight.clear()
        self._stopping.clear()
        self._done.clear()
        if self._stop_dir is not None:
            import shutil

            shutil.rmtree(self._stop_dir, ignore_errors=True)
            self._stop_dir = None
        if self._pool is not None:
            if running:  # spares nobody collects: do not wait for them at exit
                for proc in list(getattr(self._pool, "_processes", {}).values()):
                    proc.terminate()
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
        if self._client is not None:
            for f in running + self._warming:
                f.cancel()
            self._warming = []
            self._client.close()
            self._client = None


def task_line(rec: Record, how: str) -> str:
    """One task for ``--verbose``: ``pareto/ws/3: CONVERGED, 12 iterations, 0.84 s (computed)``."""
    wall = rec.timing.get("wall") if isinstance(rec.timing, dict) else None
    return (
        f"  {rec.key}: {rec.status}"
        + (f", {rec.nit} iterations" if rec.kind == "optimisation" else "")
        + (f", {wall:.2f} s" if wall is not None else "")
        + f" ({how})"
    )
