"""The ``pressopt`` command: from a study file to an answer.

::

    pressopt run studies/paper.toml     # baseline, optimum, Pareto front, sensitivity, report
    pressopt check studies/paper.toml          # validate the study only
    pressopt optimize studies/paper.toml --quiet
    pressopt pareto studies/paper.toml --workers 2 --resume

Every evaluation and optimisation goes into the results store of the output
folder (:mod:`pressopt.app.store`); ``--resume`` reuses each finished task, so an
interrupted run (Ctrl-C, a killed process) loses nothing it finished. Sweeps
(Pareto points, sensitivity re-solves) run on ``--workers N`` local processes or
on a Dask cluster (``--scheduler ADDRESS``) with the same results as a serial run:
every task is deterministic and starts from a point fixed before the sweep.

Exit codes: 0 success; 1 a solve failed (the optimum, or with ``--strict`` any
Pareto point or re-solve); 2 a usage or study error (the message names the file,
the key, the value and what is allowed); 3 the results store cannot be used
(damaged, or of another pressopt version: ``--fresh`` sets it aside); 4 another
pressopt process uses the output folder (``--wait`` waits for it); 130 interrupted
(Ctrl-C); 143 and 129 stopped by SIGTERM and SIGHUP, which are handled as Ctrl-C is
(128 + the signal's number).

The output folder holds one consistent set of result files with a ``manifest.json``
naming them (:mod:`pressopt.app.folder`); a failed run (exit 1) keeps the last complete
set and writes its own into ``failed/``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass, field, is_dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..design.measures import (
    CRANK_SLIDER_VARIABLES,
    LIMITS,
    MEASURES,
    constraint_rows,
    display_values,
)
from ..errors import FolderBusy, PressoptError, StoreError, StudyError
from ..study import Study, load_study
from ..units import UNITS, to_si
from .folder import KNOWN_OUTPUTS, FolderLock, OutputSet, read_manifest, recover
from .store import Record, ResultStore, set_aside

__all__ = ["main", "COMMANDS", "Runner"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
EXIT_STORE = 3  # the results store cannot be used (damaged, another version): --fresh
EXIT_BUSY = 4  # another pressopt process holds the output folder: --wait
#: metrics of the summary table, in order
SUMMARY_METRICS = (
    "stroke",
    "delta_a",
    "delta_v",
    "p_loss",
    "objective",
    "peak_torque",
    "peak_bearing_force",
    "input_work",
    "efficiency",
    "time_ratio",
)


def _version() -> str:
    try:
        from .. import __version__

        return __version__
    except ImportError:  # pragma: no cover
        return "unknown"


# ----- display ------------------------------------------------------------------------
def _unit_scale(unit: str) -> float:
    return UNITS[unit][0] if unit in UNITS else 1.0


def metric_display(name: str, value: float | None) -> tuple[float | None, str]:
    """A metric [SI] in its text unit (:data:`~pressopt.design.measures.MEASURES`; "1" if
    unknown)."""
    m = MEASURES.get(name)
    if m is None:
        return (None if value is None or not np.isfinite(value) else float(value)), "1"
    return m.text(value), m.text_unit


def _key(name: str) -> str:
    """The study-file name of a model field (``speed`` for ``omega``)."""
    return CRANK_SLIDER_VARIABLES[name].key if name in CRANK_SLIDER_VARIABLES else name


def design_units(press) -> dict[str, str]:
    """Study-file name -> display unit of each design value of a press (``r: mm``, ...).

    The crank–slider's ``r, l, e, speed, phi``; a link drive's own variables and
    ``speed, phi``.
    """
    units = press.variable_units
    return {_key(f): units[f] for f in press.design_variables}


def design_display(press) -> dict[str, float]:
    """The drive values of a press in their display units (``r [mm]``, ...), by study-file
    name (:func:`pressopt.design.measures.display_values`)."""
    return {_key(f): v for f, v in display_values(press).items()}


def _fmt(v: float | None) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    a = abs(v)
    if a != 0 and (a >= 1e5 or a < 1e-3):
        return f"{v:.4g}"
    return f"{v:.4f}" if a < 10 else f"{v:.2f}" if a < 1000 else f"{v:.1f}"


class Out:
    """Messages to stdout (results) and stderr (progress, warnings)."""

    def __init__(self, quiet: bool, verbose: bool = False):
        self.quiet = quiet
        self.verbose = verbose and not quiet

    def info(self, msg: str) -> None:
        if not self.quiet:
            print(msg, file=sys.stderr, flush=True)

    def detail(self, msg: str) -> None:
        """Progress in detail (``--verbose``): printed above any progress bar."""
        if self.verbose:
            from tqdm.auto import tqdm

            tqdm.write(msg, file=sys.stderr)

    def warn(self, msg: str) -> None:
        print(f"pressopt: warning: {msg}", file=sys.stderr, flush=True)

    def result(self, msg: str) -> None:
        print(msg, flush=True)

    def bar(self, total: int, desc: str, unit: str = "task"):
        if self.quiet or total <= 0:
            return _NoBar()
        from tqdm.auto import tqdm

        return tqdm(
            total=total, desc=desc, unit=unit, leave=False, file=sys.stderr, dynamic_ncols=True
        )


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass

    def set_postfix_str(self, s: str) -> None:
        pass


# ----- tasks (run in this process, in worker processes or on Dask workers) -------------
_CONTEXT: dict[str, tuple[Study, Any]] = {}


def _context(text: str, path: str | None) -> tuple[Study, Any]:
    """The study and its problem in this process, parsed once per study."""
    import hashlib

    key = hashlib.sha256(text.encode()).hexdigest()
    if key not in _CONTEXT:
        from ..study import parse_study

        study = parse_study(text, path)
        _CONTEXT.clear()
        _CONTEXT[key] = (study, study.problem())
    return _CONTEXT[key]


def _solve_options(study: Study) -> dict:
    s = study.solver
    return {"backend": s.backend, "tol": s.tol, "max_iter": s.max_iter}


def _metrics_or_empty(problem, x) -> tuple[dict, str]:
    try:
        return problem.metrics(np.asarray(x, dtype=float)), ""
    except PressoptError as exc:
        return {}, f"; metrics: {exc}"


def _result_record(key: str, problem, res, wall: float, data: dict | None = None) -> Record:
    metrics, note = _metrics_or_empty(problem, res.x) if np.all(np.isfinite(res.x)) else ({}, "")
    d = {
        "fun": float(res.fun),
        "nfev": int(res.nfev),
        "njev": int(res.njev),
        "max_violation": float(res.max_violation),
        "backend": res.backend,
        "kkt": {
            "stationarity": float(res.kkt.stationarity),
            "feasibility": float(res.kkt.feasibility),
            "complementarity": float(res.kkt.complementarity),
        },
    }
    d.update(data or {})
    return Record(
        key=key,
        kind="optimisation",
        status=res.status.name,
        success=bool(res.success),
        message=res.message + note,
        x=[float(v) for v in res.x],
        metrics=metrics,
        nit=int(res.nit),
        timing={**{k: float(v) for k, v in res.timing.items()}, "wall": wall},
        data=d,
        payload=res,
    )


def run_task(text: str, path: str | None, spec: dict) -> Record:
    """Compute one task of a study (pure: the same spec gives the same record)."""
    from ..scp import solve

    study, problem = _context(text, path)
    kind, key = spec["kind"], spec["key"]
    t0 = time.perf_counter()
    opts = _solve_options(study)
    if kind == "evaluate":
        x = np.asarray(spec["x"], dtype=float)
        metrics = problem.metrics(x)
        return Record(
            key=key,
            kind="evaluation",
            x=x.tolist(),
            metrics=metrics,
            timing={"wall": time.perf_counter() - t0},
            data={
                "constraints": {
                    k: np.atleast_1d(v).tolist() for k, v in problem.constraint_values(x).items()
                },
                "violation": problem.violation(x),
            },
        )
    if kind == "optimise":
        res = solve(
            problem.to_scp(),
            np.asarray(spec["x0"], dtype=float),
            **opts,
            callback=spec.get("callback"),
        )
        return _result_record(key, problem, res, time.perf_counter() - t0)
    if kind == "anchor":  # one objective's anchor; Runner.pareto merges them
        from ..analysis import pareto

        stop = {"callback": _stopper(spec["stop"])} if spec.get("stop") else {}
        try:
            pt = pareto.anchor(
                problem,
                spec["index"],
                spec["objectives"],
                x0=np.asarray(spec["x0"], dtype=float),
                **opts,
                **stop,
            )
        except TaskAbandoned:  # an unused spare: the executor drops this record
            return Record(
                key=key,
                kind="optimisation",
                status="ABANDONED",
                success=False,
                message="stopped: no sweep needs it",
                timing={"wall": time.perf_counter() - t0},
            )
        metrics, note = _metrics_or_empty(problem, pt.x) if pt.ok else ({}, "")
        return Record(
            key=key,
            kind="optimisation",
            status=pt.status.name,
            success=pt.ok,
            message=pt.message + note,
            x=pt.x.tolist(),
            metrics=metrics,
            nit=int(pt.result.nit) if pt.result is not None else 0,
            timing={"wall": time.perf_counter() - t0},
            data={"F": pt.f.tolist(), "nfev": pt.nfev, "njev": pt.njev},
            payload=pt,
        )
    if kind == "front_point":
        from ..analysis import pareto

        obj = pareto.Objectives.from_design(problem, spec["objectives"])
        prob = obj.build(spec["coef"], spec["bounds"])
        attempts, nfev, njev = [], 0, 0
        for x0 in [spec["x0"], *spec.get("retry", [])]:  # starts fixed before the sweep
            res = solve(prob, np.asarray(x0, dtype=float), **opts)
            nfev, njev = nfev + res.nfev, njev + res.njev
            attempts.append(f"{res.status.name} ({res.nit} iterations)")
            if res.success:
                break
        f = (
            np.asarray(obj.values(res.x), dtype=float).tolist()
            if np.all(np.isfinite(res.x))
            else [math.nan] * obj.m
        )
        rec = _result_record(
            key,
            problem,
            res,
            time.perf_counter() - t0,
            {
                "F": f,
                "target": list(spec["target"]),
                "method": spec["method"],
                "attempts": attempts,
            },
        )
        rec.data.update(nfev=nfev, njev=njev)
        return rec
    if kind == "resolve":
        moved = _moved_problem(problem, spec)
        res = solve(moved.to_scp(), np.asarray(spec["x0"], dtype=float), **opts)
        return _result_record(
            key,
            problem,
            res,
            time.perf_counter() - t0,
            {"limit": spec["limit"], "new_bound": spec["new_bound"]},
        )
    if kind == "parameter":
        from ..analysis import sensitivity

        recs = sensitivity.parameter_sensitivity(
            problem,
            spec["result"],
            parameters=[spec["name"]],
            verify=spec["verify"],
            solve_options=opts,
        )
        ok = all(r.resolved_success is not False for r in recs)
        return Record(
            key=key,
            kind="analysis",
            status="OK" if ok else "FAILED",
            success=ok,
            timing={"wall": time.perf_counter() - t0},
            data={"records": [asdict(r) for r in recs]},
            payload=recs,
        )
    if kind == "elasticities":
        from ..analysis import sensitivity

        out = {
            label: sensitivity.elasticities(problem, np.asarray(x, dtype=float))
            for label, x in spec["designs"].items()
        }
        return Record(
            key=key,
            kind="analysis",
            timing={"wall": time.perf_counter() - t0},
            data={k: [asdict(e) for e in v] for k, v in out.items()},
            payload=out,
        )
    if kind == "screening":
        from ..analysis import sensitivity

        recs = sensitivity.morris_screening(
            problem, metrics=spec["metrics"], n_trajectories=spec["trajectories"], seed=spec["seed"]
        )
        return Record(
            key=key,
            kind="analysis",
            timing={"wall": time.perf_counter() - t0},
            data={"records": [asdict(r) for r in recs]},
            payload=recs,
        )
    if kind in ("explore_trace", "explore_check"):  # price curves (pressopt.analysis.explore)
        from ..analysis import explore

        if kind == "explore_trace":
            pts, bnd, timing = explore.run_trace(problem, spec["result"], spec, opts)
            ok = all(p.success for p in pts)
            return Record(
                key=key,
                kind="optimisation",
                status="OK" if ok else "FAILED",
                success=ok,
                nit=int(timing["nit"]),
                timing={**timing, "wall": time.perf_counter() - t0},
                data={
                    "limit": spec["limit"],
                    "bounds": [p.bound for p in pts],
                    "fun": [p.fun for p in pts],
                    "slope": [p.slope for p in pts],
                    "status": [p.status for p in pts],
                    "boundary": None if bnd is None else bnd.bound,
                },
                payload=(pts, bnd, timing),
            )
        out = explore.run_check(problem, spec, opts)
        ok = not out["branch"]["lower"]
        return Record(
            key=key,
            kind="analysis",
            status="OK" if ok else "LOWER_BRANCH",
            success=ok,
            timing={"wall": time.perf_counter() - t0},
            data=_plain(out),
            payload=out,
        )
    if kind in ("map_line", "map_slice"):  # feasibility maps (pressopt.analysis.feasibility)
        from ..analysis import feasibility

        if kind == "map_slice":
            grid = feasibility.grid_of(problem, spec)
            fm = feasibility.slice_map(problem, spec["x"], grid=grid, tol=opts["tol"])
            pts = [p for row in fm.points for p in row]
        else:
            pts = feasibility.run_line(problem, spec["result"], spec, opts, spec.get("seed"))
        return Record(
            key=key,
            kind="optimisation" if kind == "map_line" else "evaluation",
            status="OK" if not any(p.failed for p in pts) else "FAILED",
            success=not any(p.failed for p in pts),
            nit=sum(p.nit for p in pts),
            timing={"wall": time.perf_counter() - t0},
            data={
                "names": spec["names"],
                "feasible": [p.feasible for p in pts],
                "fun": [p.fun for p in pts],
                "status": [p.status for p in pts],
            },
            payload=pts,
        )
    raise StudyError(f"unknown task kind {kind!r}")  # pragma: no cover


class TaskAbandoned(Exception):
    """A spare task that nobody needs any more stopped between two iterations."""


def _stopper(path: str) -> Callable[[Any], None]:
    """An SCP callback that ends the solve once the file ``path`` exists."""

    def check(x) -> None:
        if os.path.exists(path):
            raise TaskAbandoned(path)

    return check


def _moved_problem(problem, spec: dict):
    """The problem with one limit moved (a constraint's bound or a variable's bound)."""
    from ..design.problem import DesignSpace

    if spec["limit"] == "constraint":
        specs = list(problem.constraints)
        i = spec["index"]
        specs[i] = replace(specs[i], bound=spec["new_bound"])
        return problem.with_(constraints=tuple(specs))
    name, side = spec["variable"], spec["side"]
    vs = [
        replace(v, **{side: spec["new_bound"]}) if v.name == name else v
        for v in problem.space.variables
    ]
    return problem.with_(space=DesignSpace(vs))


def _warm(text: str, path: str | None) -> None:
    """Parse the study, import the solver and build its QP once in a worker, before its
    first task (one SCP iteration from the start design; evaluations are pure, so what
    this leaves in the caches changes no result)."""
    try:
        study, problem = _context(text, path)
        from ..scp import solve

        solve(problem.to_scp(), study.start(), **{**_solve_options(study), "max_iter": 1})
    except Exception:  # noqa: BLE001 - pragma: no cover - the first task reports it
        pass


def _worker_init(text: str | None = None, path: str | None = None) -> None:
    # pragma: no cover - runs in worker processes
    # Ctrl-C and a hangup reach the whole process group: the parent's to handle (it stops
    # the workers). SIGTERM keeps its default: it is how the parent stops them.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "SIGHUP"):
        signal.signal(signal.SIGHUP, signal.SIG_IGN)
    if text is not None:
        _warm(text, path)


def _ready() -> bool:  # pragma: no cover - runs in worker processes
    return True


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
                    _warm, text, path, workers=[w], allow_other_workers=False, pure=False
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
                initializer=_worker_init,
                initargs=(text, path),
            )
            # one BLAS thread per worker, as Dask gives its workers: N workers with N
            # BLAS threads each would fight over the cores. The workers (and the fork
            # server) start now, inside this environment; this process keeps its own.
            saved = {k: os.environ.get(k) for k in WORKER_ENV}
            os.environ.update({k: v for k, v in WORKER_ENV.items() if saved[k] is None})
            try:
                for _ in range(self.workers):  # start every worker now (each warms itself)
                    self._pool.submit(_ready)
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
        return self._pool

    def close(self) -> None:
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


def _task_line(rec: Record, how: str) -> str:
    """One task for ``--verbose``: ``pareto/ws/3: CONVERGED, 12 iterations, 0.84 s (computed)``."""
    wall = rec.timing.get("wall") if isinstance(rec.timing, dict) else None
    return (
        f"  {rec.key}: {rec.status}"
        + (f", {rec.nit} iterations" if rec.kind == "optimisation" else "")
        + (f", {wall:.2f} s" if wall is not None else "")
        + f" ({how})"
    )


# ----- the runner ----------------------------------------------------------------------------
@dataclass
class Results:
    """What a run has: records of the baseline, the optimum, the front, the sensitivity."""

    baseline: Record | None = None
    optimum: Record | None = None
    front: Any = None  # pareto.ParetoFront
    front_records: list[Record] = field(default_factory=list)
    sensitivity: list | None = None
    parameters: list | None = None
    elasticities: dict | None = None
    screening: list | None = None
    failures: list[str] = field(default_factory=list)
    label: str = "optimum"  # the second design's name ("design" for evaluate --set)
    validation: dict | None = None  # the [validation] comparison ({"error": ...}: failed)
    explore: list | None = (
        None  # price curves: [(PriceCurve, summary dict)] (pressopt.analysis.explore)
    )
    maps: list | None = None  # feasibility maps: [FeasibilityMap] (pressopt.analysis.feasibility)


class Runner:
    """One study's steps, each task stored as it finishes."""

    def __init__(
        self,
        study: Study,
        output: Path,
        *,
        resume: bool = False,
        fresh: bool = False,
        wait: bool = False,
        workers: int = 1,
        scheduler: str | None = None,
        quiet: bool = False,
        compute: bool = True,
        verbose: bool = False,
    ):
        self.study, self.output = study, output
        self.out = Out(quiet, verbose)
        self.resume = resume
        self.compute = compute
        self.results = Results()
        self.reused = 0
        self.computed = 0
        self._records: dict[str, Record] = {}  # records stored by this run
        self.store: ResultStore | None = None
        self.lock: FolderLock | None = None
        self.executor = Executor(workers, scheduler)  # a wrong address fails before any file
        try:
            # one command per folder, from before the store opens until close()
            self.lock = FolderLock(output, wait=wait, on_wait=self.out.info)
            if recover(output) is not None:  # a command killed while it moved its files
                self.out.info(
                    f"{output}: finished moving the results of an interrupted command into place"
                )
            if fresh:
                old = set_aside(output)
                if old is not None:
                    self.out.info(f"--fresh: the earlier results store is set aside as {old}")
            # a damaged record is computed again; `report` computes nothing: it says so
            self.store = ResultStore(
                output, study.hash, study.name, study.text, warn=self.out.warn if compute else None
            )
            self.problem = study.problem()
            if compute and self.executor.parallel:
                self.executor.start(self.text, self.path)  # workers warm up meanwhile
            if resume and not self.store.keys():
                if self.store.other_versions(study.name):
                    self.out.warn(
                        f"--resume: {self.store.path} holds results of another "
                        f"version of study {study.name!r} (the file changed): "
                        "nothing to reuse, everything is computed again"
                    )
        except BaseException:
            self.close()
            raise

    @property
    def text(self) -> str:
        return self.study.text

    @property
    def path(self) -> str | None:
        return str(self.study.path) if self.study.path else None

    def close(self) -> None:
        self.executor.close()
        if self.store is not None:
            self.store.close()
        if self.lock is not None:
            self.lock.release()

    # ----- task plumbing -------------------------------------------------------------------
    def _cached(self, key: str) -> Record | None:
        if key in self._records:
            return self._records[key]
        if self.resume or not self.compute:
            rec = self.store.get(key)
            if rec is not None:
                self.reused += 1
            elif not self.compute and key in self.store.damaged:
                study = self.study.path or "STUDY.toml"
                raise StoreError(
                    f"{self.store.path}: the record {key!r} is damaged "
                    f"({self.store.damaged[key]}); `pressopt run {study} "
                    f"--resume -o {self.output}` computes it again"
                )
            return rec
        return None

    def one(self, spec: dict, desc: str = "") -> Record | None:
        """Run (or reuse) one task in this process."""
        rec = self._cached(spec["key"])
        if rec is not None or not self.compute:
            if rec is not None:
                self.out.detail(_task_line(rec, "reused"))
            return rec
        bar = None
        if spec["kind"] == "optimise":
            bar = self.out.bar(self.study.solver.max_iter, desc or spec["key"], "iteration")
            spec = {**spec, "callback": lambda x: bar.update()}
        try:
            rec = run_task(self.text, self.path, spec)
        finally:
            if bar is not None:
                bar.close()
        self._put(rec)
        self.out.detail(_task_line(rec, "computed"))
        return rec

    def _put(self, rec: Record, replaces: Iterable[str] = (), computed: bool = True) -> None:
        self.store.put(rec, replaces)
        self._records[rec.key] = rec
        for k in replaces:
            if k != rec.key:
                self._records.pop(k, None)
        self.computed += computed

    def _known(self, key: str) -> bool:
        return key in self._records or (
            (self.resume or not self.compute) and self.store.get(key) is not None
        )

    def many(
        self,
        specs: list[dict],
        desc: str,
        spare: Iterable[dict] = (),
        spare_when: Callable[[Record], bool] | None = None,
    ) -> dict[str, Record]:
        """Run (or reuse) tasks, on the executor; each record is stored as it finishes.

        ``spare``: tasks a later step may need, run ahead on otherwise idle workers
        (parallel only, once ``spare_when`` holds for a record of ``specs``;
        :meth:`Executor.map`); those that finish are stored too.
        """
        out: dict[str, Record] = {}
        todo = []
        for s in specs:
            rec = self._cached(s["key"])
            if rec is not None:
                out[s["key"]] = rec
                self.out.detail(_task_line(rec, "reused"))
            elif self.compute:
                todo.append(s)
        spare = (
            [s for s in spare if not self._known(s["key"])]
            if (todo and self.executor.parallel)
            else []
        )
        if spare_when is not None and any(spare_when(r) for r in out.values()):
            spare_when = None  # a reused record shows the need already
        bar = self.out.bar(len(specs), desc)
        bar.update(len(out))
        want = {s["key"] for s in todo}
        try:
            for rec in self.executor.map(self.text, self.path, todo, spare, spare_when):
                self._put(rec)
                self.out.detail(
                    _task_line(rec, "computed" if rec.key in want else "computed ahead")
                )
                if rec.key in want:
                    out[rec.key] = rec
                    bar.update()
        finally:
            bar.close()
        return out

    # ----- steps -------------------------------------------------------------------------------
    def baseline(self) -> Record:
        if self.results.baseline is None:
            x = self.problem.space.vector(self.problem.base)
            self.results.baseline = self.one(
                {"kind": "evaluate", "key": "baseline", "x": x.tolist()}
            )
            if self.results.baseline is None:
                self.results.baseline = run_task(
                    self.text, self.path, {"kind": "evaluate", "key": "baseline", "x": x.tolist()}
                )
        return self.results.baseline

    def optimum(self) -> Record | None:
        if self.results.optimum is None:
            if self.compute and not self._known("optimum"):  # not when it is reused
                by_field = {f[0]: k for k, f in self.study.drive.variables.items()}
                names = [by_field.get(n, n) for n in self.problem.space.names]  # speed
                self.out.info(
                    f"optimising {len(names)} variables ({', '.join(names)}) from the start design"
                )
            rec = self.one(
                {"kind": "optimise", "key": "optimum", "x0": self.study.start().tolist()}, "optimum"
            )
            self.results.optimum = rec
            if rec is not None and not rec.success:
                self.results.failures.append(f"optimum: {rec.status} ({rec.message})")
        return self.results.optimum

    def _start(self) -> np.ndarray:
        opt = self.results.optimum
        if opt is not None and opt.success:
            return np.asarray(opt.x, dtype=float)
        return self.study.start()

    def pareto(self) -> Any:
        from ..analysis import pareto

        st = self.study.pareto
        names = list(st.objectives)
        m = len(names)
        self.out.info(f"Pareto front over {names} ({st.method}, {st.points} points)")
        x_opt, x_start = self._start(), self.study.start()
        fallback = not np.allclose(x_opt, x_start)
        anc_rec = self._anchors(
            "pareto/anchors",
            names,
            x_opt,
            "pareto/anchors-from-start" if fallback else None,
            x_start,
        )
        if anc_rec is not None and not anc_rec.success and fallback:
            self.out.warn(
                f"the anchors from the optimum failed ({anc_rec.message}); trying "
                "from the start design"
            )
            anc_rec = self._anchors("pareto/anchors-from-start", names, x_start)
        if anc_rec is None:
            return None
        anc = anc_rec.payload
        if not np.all(anc.success):
            self.results.failures.append(f"pareto anchors: {anc_rec.message}")
            self.out.warn(f"the anchor solves of the front failed ({anc_rec.message}): no front")
            return None
        u, nadir = np.asarray(anc.utopia), np.asarray(anc.nadir)
        rng = np.where(nadir - u > 0, nadir - u, np.maximum(np.abs(u), 1.0))
        aug = pareto.AUGMENT
        specs = []
        if st.method == "weighted_sum":
            h = 1
            while math.comb(h + m - 1, m - 1) < st.points:
                h += 1
            W = pareto.simplex_lattice(m, h)
            keys = W[~np.any(W == 1.0, axis=1)]
            akeys = np.eye(m)
            for i, w in enumerate(keys):
                coef = {k: float((w[j] + aug) / rng[j]) for j, k in enumerate(names)}
                specs.append(
                    dict(
                        kind="front_point",
                        key=f"pareto/ws/{i}",
                        objectives=names,
                        coef=coef,
                        bounds={},
                        target=w.tolist(),
                        method="weighted_sum",
                    )
                )
        else:  # epsilon constraint: minimise the first, bound the others
            others = list(range(1, m))
            levels = max(1, round(st.points ** (1.0 / len(others))))
            frac = np.arange(1, levels + 1) / (levels + 1)
            import itertools

            keys = np.array(list(itertools.product(frac, repeat=len(others))))
            akeys = (anc.F[:, others] - u[others]) / rng[others]
            for i, g in enumerate(keys):
                eps = u[others] + g * rng[others]
                coef = {
                    k: float(((1.0 if j == 0 else 0.0) + aug) / rng[j]) for j, k in enumerate(names)
                }
                bounds = {names[j]: float(e) for j, e in zip(others, eps, strict=True)}
                specs.append(
                    dict(
                        kind="front_point",
                        key=f"pareto/eps/{i}",
                        objectives=names,
                        coef=coef,
                        bounds=bounds,
                        target=eps.tolist(),
                        method="epsilon_constraint",
                    )
                )
        # every point starts from its nearest anchor (fixed before the sweep: any order of
        # execution gives the same points)
        # a failed point is tried once more, from the optimum
        for s, k in zip(specs, keys, strict=True):
            j = int(np.argmin(np.linalg.norm(akeys - k, axis=1)))
            s["x0"] = anc.X[j].tolist()
            s["retry"] = [] if np.allclose(anc.X[j], self._start()) else [self._start().tolist()]
        recs = self.many(specs, "pareto")
        if any(s["key"] not in recs for s in specs):
            return None
        points = [recs[s["key"]] for s in specs]
        self.results.front_records = points
        for p in points:
            if not p.success:
                self.results.failures.append(f"{p.key}: {p.status} ({p.message})")
        front = self._front(anc, points, specs, st.method).merged()  # one point a design
        self.results.front = front
        return front

    def _anchors(
        self,
        prefix: str,
        names: list[str],
        x0: np.ndarray,
        spare: str | None = None,
        spare_x0: np.ndarray | None = None,
    ):
        """The anchors from ``x0``, one task per objective (``prefix/<objective>``),
        merged into one record ``prefix`` when all are done (a finished anchor of an
        interrupted run is reused). In parallel, the anchors under ``spare`` (from
        ``spare_x0``, needed if one from ``x0`` fails) start as soon as one fails."""
        from ..analysis import pareto

        rec = self._cached(prefix)
        if rec is not None or not self.compute:
            return rec

        def specs(pre, x):
            return [
                dict(
                    kind="anchor",
                    key=f"{pre}/{k}",
                    objectives=names,
                    index=i,
                    x0=np.asarray(x, dtype=float).tolist(),
                )
                for i, k in enumerate(names)
            ]

        own = specs(prefix, x0)
        extra = specs(spare, spare_x0) if spare is not None else []
        # the spares start once an anchor has failed, on the workers free then, while the
        # others still run: run on a guess, they would take CPU from the anchors on a
        # machine that other sessions load (Linux shares the CPUs between sessions)
        got = self.many(own, "anchors", spare=extra, spare_when=lambda r: not r.success)
        if any(s["key"] not in got for s in own):
            return None
        parts = [got[s["key"]] for s in own]
        front = pareto.anchor_front(self.problem, [p.payload for p in parts], names, metrics=False)
        front.metrics = [p.metrics if p.success else {} for p in parts]
        front.wall_time = float(sum(p.timing.get("wall", 0.0) for p in parts))
        ok = bool(np.all(front.success))
        rec = Record(
            key=prefix,
            kind="optimisation",
            status="OK" if ok else "FAILED",
            success=ok,
            message="; ".join(front.messages),
            x=front.X.tolist(),
            nit=sum(p.nit for p in parts),
            timing={"wall": front.wall_time},
            data={"F": front.F.tolist(), "parts": [p.key for p in parts]},
            payload=front,
        )
        # the parts are merged; the spares are of no use once these anchors succeeded
        gone = [s["key"] for s in own] + ([s["key"] for s in extra] if ok else [])
        self._put(rec, gone, computed=False)
        if ok:
            self.executor.abandon(s["key"] for s in extra)
        return rec

    def _front(self, anc, points: list[Record], specs: list[dict], method: str):
        from ..analysis import pareto
        from ..scp import Status

        n = self.problem.n
        res = list(anc.results) + [p.payload for p in points]
        X = np.vstack([anc.X] + [np.asarray(p.x, dtype=float).reshape(1, n) for p in points])
        F = np.vstack([anc.F] + [np.asarray(p.data["F"], dtype=float)[None, :] for p in points])
        k = max([anc.targets.shape[1]] + [len(s["target"]) for s in specs])
        T = np.full((X.shape[0], k), np.nan)
        T[: len(anc), : anc.targets.shape[1]] = anc.targets
        for i, s in enumerate(specs):
            T[len(anc) + i, : len(s["target"])] = s["target"]
        return pareto.ParetoFront(
            X=X,
            F=F,
            objectives=tuple(anc.objectives),
            method="weighted_sum" if method == "weighted_sum" else "epsilon_constraint",
            results=res,
            status=list(anc.status) + [Status[p.status] for p in points],
            messages=list(anc.messages) + [p.message for p in points],
            metrics=list(anc.metrics) + [p.metrics if p.success else {} for p in points],
            targets=T,
            kinds=list(anc.kinds) + [s["method"] for s in specs],
            utopia=anc.utopia,
            nadir=anc.nadir,
            payoff=anc.payoff,
            nfev=np.concatenate([anc.nfev, [p.data["nfev"] for p in points]]).astype(int),
            njev=np.concatenate([anc.njev, [p.data["njev"] for p in points]]).astype(int),
            wall_time=float(sum(p.timing.get("wall", 0.0) for p in points)) + anc.wall_time,
            variables=tuple(self.problem.space.names),
            x_scale=self.problem.space.scale,
            x_range=self.problem.space.upper - self.problem.space.lower,
        )

    def sensitivity(self) -> None:
        from ..analysis import sensitivity as sens

        st = self.study.sensitivity
        opt = self.results.optimum
        if opt is None or not opt.success:
            self.out.warn(
                "no successful optimum: the constraint and parameter sensitivities are skipped"
            )
        else:
            res = opt.payload
            if st.constraints:
                recs = sens.constraint_sensitivity(self.problem, res, relax=st.relax, verify=False)
                if st.verify:
                    recs = self._verify_limits(recs, res)
                self.results.sensitivity = recs
            names = (
                list(st.parameters)
                if st.parameters is not None
                else [p for p in sens.DEFAULT_PARAMETERS if self._has_parameter(sens, p)]
            )
            if names:
                specs = [
                    dict(
                        kind="parameter",
                        key=f"sensitivity/parameter/{p}",
                        name=p,
                        result=res,
                        verify=st.verify,
                    )
                    for p in names
                ]
                got = self.many(specs, "parameters")
                if all(s["key"] in got for s in specs):
                    self.results.parameters = [r for s in specs for r in got[s["key"]].payload]
                    for s in specs:
                        if not got[s["key"]].success:
                            self.results.failures.append(f"{s['key']}: a re-solve failed")
        designs = {"baseline": self.problem.space.vector(self.problem.base).tolist()}
        if opt is not None and opt.success:
            designs["optimum"] = list(opt.x)
        if st.elasticities:
            rec = self.one(
                {"kind": "elasticities", "key": "sensitivity/elasticities", "designs": designs}
            )
            self.results.elasticities = rec.payload if rec is not None else None
        if st.screening:
            rec = self.one(
                {
                    "kind": "screening",
                    "key": "sensitivity/screening",
                    "metrics": ["delta_a", "delta_v", "p_loss"],
                    "trajectories": st.screening,
                    "seed": st.seed,
                }
            )
            self.results.screening = rec.payload if rec is not None else None

    def explore_limits(self, extra=()) -> list:
        """The limits to explore (``[explore]`` and ``extra``, LimitRange), checked against the
        problem: ``[(LimitRange, Limit, lo, hi, n)]``; the active ones are added later."""
        out = []
        for r in [*self.study.explore.limits, *extra]:
            lim, lo, hi = r.resolve(self.problem)
            out = [o for o in out if o[1].name != lim.name]  # the later range wins
            out.append((r, lim, lo, hi, r.n or self.study.explore.points))
        return out

    def explore(self, extra=()) -> list | None:
        """Price curves of the limits active at the optimum and of those named, two tasks
        per curve (its directions), then the cold checks of every k-th point."""
        from ..analysis import explore as E

        st = self.study.explore
        opt = self.results.optimum
        if opt is None or not opt.success:
            self.out.warn("no successful optimum: no price curves")
            return None
        res = opt.payload
        named = self.explore_limits(extra)
        todo = []
        if st.active:
            for lim in E.default_limits(self.problem, res.x):
                if not any(o[1].name == lim.name for o in named):
                    todo.append((lim, None, None, st.points))
        todo += [(lim, lo, hi, n) for _, lim, lo, hi, n in named]
        self.out.info(f"price curves of {len(todo)} limits: {', '.join(t[0].name for t in todo)}")
        specs, per = [], []
        for lim, lo, hi, n in todo:
            two = [{**s, "result": res} for s in E.curve_tasks(self.problem, lim, lo, hi, n)]
            specs += two
            per.append((lim, two))
        got = self.many(specs, "price curves")
        curves = []
        for lim, two in per:
            if any(s["key"] not in got for s in two):
                return None
            parts = [got[s["key"]].payload for s in two]
            ends = sorted([s["targets"][-1] if s["targets"] else lim.bound for s in two])
            curve = E.merge(self.problem, res, lim, parts, requested=tuple(ends))
            curves.append(curve)
            for s in two:
                if not got[s["key"]].success:
                    self.results.failures.append(f"{s['key']}: a point did not converge")
        starts = [
            self.study.start(),
            self.problem.space.vector(self.problem.base),
            0.5 * (self.problem.space.lower + self.problem.space.upper),
        ]
        checks = []
        for curve in curves:
            idx = E.checked_points(curve, st.check_every)
            base = next(s["key"] for s in specs if s["limit"] == curve.limit.name)
            base = base.rsplit("/", 1)[0]  # explore/<limit>/<range>
            h = 1e-3 * curve.limit.scale
            checks.append(
                [
                    dict(
                        kind="explore_check",
                        key=f"{base}/check/{i}",
                        limit=curve.limit.name,
                        point=curve.points[i],
                        starts=[list(map(float, x)) for x in starts],
                        clean=not curve.near_change(
                            curve.points[i].bound - h, curve.points[i].bound + h
                        ),
                    )
                    for i in idx
                ]
            )
        got = self.many([c for cs in checks for c in cs], "curve checks")
        out = []
        for curve, cs in zip(curves, checks, strict=True):
            done = [got[c["key"]].payload for c in cs if c["key"] in got]
            curve.checks = {
                int(c["key"].rsplit("/", 1)[1]): got[c["key"]].payload
                for c in cs
                if c["key"] in got
            }
            summary = E.summarise(curve, done, self.study.solver.tol)
            if not summary["branch_ok"]:
                self.results.failures.append(
                    f"explore/{curve.limit.name}: a cold start found "
                    "a lower objective than the curve"
                )
            out.append((curve, summary))
        self.results.explore = out
        return out

    def map_ranges(self, extra=()) -> list:
        """The maps to draw (``[explore] maps`` and ``extra``, MapRange), their pairs and
        ranges checked against the problem: ``[(names, ranges, n)]``; a pair named twice
        keeps the later one. The default pair needs the optimum (``x``)."""
        from ..analysis import feasibility as FM

        out = []
        x = self._start()
        for r in [*self.study.explore.maps, *extra]:
            names, rng = r.resolve(self.problem, x)
            out = [o for o in out if o[0] != names]
            out.append((names, rng, r.n or FM.MAP_POINTS))
        return out

    def maps(self, extra=(), mode: str | None = None, stored=None) -> list | None:
        """Feasibility maps (pressopt.analysis.feasibility): a projection is its column through the
        optimum (one task), then one task a row seeded from it; a slice one task."""
        from ..analysis import feasibility as FM

        mode = mode or self.study.explore.map_mode
        want = self.map_ranges(extra) if stored is None else stored
        if not want:
            return None
        opt = self.results.optimum
        if opt is None or not opt.success:
            self.out.warn("no successful optimum: no feasibility maps")
            return None
        res = opt.payload
        grids = [FM.map_grid(self.problem, res.x, names, rng, n) for names, rng, n in want]
        self.out.info(
            f"feasibility maps ({mode}) of "
            + ", ".join(f"{g.names[0]} x {g.names[1]} ({g.u.size} x {g.v.size})" for g in grids)
        )
        tasks = [FM.map_tasks(self.problem, res, g, mode) for g in grids]
        first = [{**t[0], "result": res} for t in tasks]
        got = self.many(first, "map slices" if mode == "slice" else "map columns")
        if any(s["key"] not in got for s in first):
            return None
        kinds = tuple(c.kind for c in self.problem.constraints)
        out = []
        if mode == "slice":
            for g, s in zip(grids, first, strict=True):
                rec = got[s["key"]]
                pts = rec.payload
                rows = [pts[i * g.u.size : (i + 1) * g.u.size] for i in range(g.v.size)]
                out.append(
                    FM.FeasibilityMap(
                        g,
                        "slice",
                        rows,
                        kinds,
                        {"wall": rec.timing.get("wall", 0.0), "nit": 0},
                        tol=self.study.solver.tol,
                    )
                )
            self.results.maps = out
            return out
        rows = []
        for t, s in zip(tasks, first, strict=True):
            column = got[s["key"]].payload
            rows.append([{**r, "result": res, "seed": column[r["k"]]} for r in t[1:]])
        done = self.many([r for rs in rows for r in rs], "map rows")
        for g, s, rs in zip(grids, first, rows, strict=True):
            if any(r["key"] not in done for r in rs):
                return None
            recs = [got[s["key"]]] + [done[r["key"]] for r in rs]
            for rec in recs:
                if not rec.success:
                    self.results.failures.append(f"{rec.key}: a point did not converge")
            timing = {
                "wall": float(sum(r.timing.get("wall", 0.0) for r in recs)),
                "nit": int(sum(r.nit for r in recs)),
            }
            out.append(
                FM.assemble(self.problem, g, recs[0].payload, [r.payload for r in recs[1:]], timing)
            )
        self.results.maps = out
        return out

    def _has_parameter(self, sens, name: str) -> bool:
        try:
            sens.parameter(self.problem, name)
            return True
        except StudyError:
            return False

    def _verify_limits(self, recs: list, res) -> list:
        """Re-solve with each limit moved out (one task per limit)."""
        from ..analysis import sensitivity as sens

        specs, where = [], []
        for i, r in enumerate(recs):
            if r.kind in ("lower_bound", "upper_bound"):
                var = r.name.split(" ")[0]
                side = "lower" if r.kind == "lower_bound" else "upper"
                new = r.bound - r.delta if side == "lower" else r.bound + r.delta
                specs.append(
                    dict(
                        kind="resolve",
                        key=f"sensitivity/bound/{var}/{side}",
                        limit="bound",
                        variable=var,
                        side=side,
                        new_bound=new,
                        x0=list(res.x),
                    )
                )
            else:
                j = [c.kind for c in self.problem.constraints].index(r.kind)
                spec = self.problem.constraints[j]
                new = spec.bound + r.delta if spec.upper else spec.bound - r.delta
                specs.append(
                    dict(
                        kind="resolve",
                        key=f"sensitivity/{r.kind}",
                        limit="constraint",
                        index=j,
                        new_bound=new,
                        x0=list(res.x),
                    )
                )
            where.append(i)
        got = self.many(specs, "sensitivity")
        out = list(recs)
        fstar = float(res.fun)
        for s, i in zip(specs, where, strict=True):
            rec = got.get(s["key"])
            if rec is None:
                continue
            if rec.payload is not None:  # the re-solve with its context (first order?)
                out[i] = sens.first_order_check(
                    self.problem,
                    res,
                    _moved_problem(self.problem, s),
                    rec.payload,
                    out[i],
                    rec.success,
                )
            else:
                d = float(rec.data["fun"]) - fstar
                pred = out[i].predicted
                agree = abs(pred - d) / abs(d) if d != 0 else abs(pred - d)
                out[i] = replace(out[i], resolved=d, resolved_success=rec.success, agreement=agree)
            if not rec.success:
                self.results.failures.append(f"{s['key']}: {rec.status} ({rec.message})")
        return out


# ----- outputs --------------------------------------------------------------------------------
def _plain(v: Any) -> Any:
    if is_dataclass(v) and not isinstance(v, type):
        return _plain(asdict(v))
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _second_label(R: Results) -> str:
    """The name of the second design: "optimum" only for a solve that succeeded (a failed
    one is the best design found), else the command's label ("design" for --set)."""
    if R.label == "optimum" and R.optimum is not None and not R.optimum.success:
        return "best found"
    return R.label


def _design_row(label: str, problem, rec: Record) -> dict:
    press = problem.press(np.asarray(rec.x, dtype=float))
    row: dict[str, Any] = {"design": label, "status": rec.status, "success": rec.success}
    units = design_units(press)
    for k, v in design_display(press).items():
        row[f"{k} [{units[k]}]"] = v
    for name, value in rec.metrics.items():
        dv, unit = metric_display(name, value)
        row[f"{name} [{unit}]"] = dv
    return row


def _record_json(problem, rec: Record | None) -> dict | None:
    if rec is None:
        return None
    press = problem.press(np.asarray(rec.x, dtype=float)) if rec.x else None
    return {
        "status": rec.status,
        "success": rec.success,
        "message": rec.message,
        "x": rec.x,
        "variables": list(problem.space.names),
        "design": (
            {
                k: {"value": v, "unit": design_units(press)[k]}
                for k, v in design_display(press).items()
            }
            if press
            else None
        ),
        "metrics": {
            k: {"value": metric_display(k, v)[0], "unit": metric_display(k, v)[1], "si": v}
            for k, v in rec.metrics.items()
        },
        "nit": rec.nit,
        "timing": rec.timing,
        **{k: v for k, v in rec.data.items()},
    }


def _write_csv(path: Path, rows: list[dict]) -> None:
    cols: list[str] = []
    for r in rows:
        cols += [c for c in r if c not in cols]
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({c: ("" if r.get(c) is None else r.get(c)) for c in cols})


def write_outputs(runner: Runner, out: Path) -> list[Path]:
    """results.json and the CSV files (designs, front, sensitivity) in the folder ``out``
    (the set being written aside: :class:`pressopt.app.folder.OutputSet`)."""
    R, problem, study = runner.results, runner.problem, runner.study
    out.mkdir(parents=True, exist_ok=True)
    written = []
    designs = [_design_row("baseline", problem, R.baseline)]
    if R.optimum is not None:
        designs.append(_design_row(_second_label(R), problem, R.optimum))
    _write_csv(out / "designs.csv", designs)
    written.append(out / "designs.csv")
    front_rows = []
    front_json = None
    if R.front is not None:
        f = R.front
        nd, ok = f.nondominated, f.success
        try:
            knee = f.knee()
        except StudyError:
            knee = None
        for i in range(len(f)):
            row: dict[str, Any] = {
                "index": i,
                "kind": f.kinds[i],
                "status": f.status[i].name,
                "success": bool(ok[i]),
                "nondominated": bool(nd[i]),
                "knee": i == knee,
            }
            if np.all(np.isfinite(f.X[i])):
                pi = problem.press(f.X[i])
                units = design_units(pi)
                row.update({f"{k} [{units[k]}]": v for k, v in design_display(pi).items()})
            for j, name in enumerate(f.objectives):
                dv, unit = metric_display(name, f.F[i, j])
                row[f"{name} [{unit}]"] = dv
            for name, value in f.metrics[i].items():
                if name in f.objectives:
                    continue
                dv, unit = metric_display(name, value)
                row[f"{name} [{unit}]"] = dv
            row["solves"] = len(f.members[i])
            row[f.target_label] = f.target_text(i)
            row["message"] = f.messages[i]
            front_rows.append(row)
        _write_csv(out / "front.csv", front_rows)
        written.append(out / "front.csv")
        try:
            hv = f.hypervolume()
        except Exception as exc:  # noqa: BLE001 - quality figures must not lose the front
            hv = None
            runner.out.warn(f"hypervolume not computed: {exc}")
        front_json = {
            "method": f.method,
            "objectives": list(f.objectives),
            "utopia": f.utopia.tolist(),
            "nadir": f.nadir.tolist(),
            "distinct": len(f),
            "solves": f.n_solves,
            "merge_tol": f.info.get("merge_tol"),
            "hypervolume": hv,
            "knee": knee,
            "failed": f.failed,
            "points": f.to_records(),
        }
    sens_rows = [_plain(r) for r in (R.sensitivity or [])]
    if sens_rows:
        _write_csv(
            out / "sensitivity.csv",
            [{k: v for k, v in r.items() if k != "multipliers"} for r in sens_rows],
        )
        written.append(out / "sensitivity.csv")
    doc = {
        "pressopt": _version(),
        "study": {
            "name": study.name,
            "file": str(study.path) if study.path else None,
            "hash": study.hash,
            "description": study.description,
        },
        "variables": [
            {
                "name": v.name,
                "unit": v.unit,
                "fixed": v.fixed,
                "lower": v.lower / _unit_scale(v.unit),
                "upper": v.upper / _unit_scale(v.unit),
            }
            for v in study.variables
        ],
        "baseline": _record_json(problem, R.baseline),
        "optimum": _record_json(problem, R.optimum),
        "front": front_json,
        "sensitivity": {
            "constraints": sens_rows or None,
            "parameters": _plain(R.parameters),
            "elasticities": _plain(R.elasticities),
            "screening": _plain(R.screening),
        },
        "reference": paper_figures(runner),
        "failures": R.failures,
    }
    (out / "results.json").write_text(json.dumps(_plain(doc), indent=1, allow_nan=False))
    written.insert(0, out / "results.json")
    return written


def paper_figures(runner: Runner) -> list[dict]:
    """Reported figures beside the computed ones: the study's ``[[reference]]`` rows, and
    with ``report.source_figures`` the source study's (:func:`pressopt.report.paper_figures`)."""
    out = []
    R = runner.results
    for ref in runner.study.reference:
        rec = R.baseline if ref.design == "baseline" else R.optimum
        computed = None
        if (
            rec is not None
            and ref.metric in rec.metrics
            and (ref.design == "baseline" or rec.success)
        ):
            computed = rec.metrics[ref.metric] / _unit_scale(ref.unit)
        reproduced = (
            None
            if computed is None
            else math.isclose(computed, ref.value, rel_tol=0.02, abs_tol=1e-12)
        )
        out.append(
            {
                "quantity": ref.quantity,
                "paper": ref.value,
                "computed": computed,
                "unit": ref.unit,
                "design": ref.design,
                "reproduced": reproduced,
                "note": ref.note,
            }
        )
    if runner.study.source_figures:
        try:
            from ..report import paper_figures as source
        except ImportError:
            runner.out.warn("report.source_figures needs pressopt.report: left out")
            return out
        opt = R.optimum
        out += source(
            runner.problem,
            np.asarray(R.baseline.x, dtype=float),
            np.asarray(opt.x, dtype=float) if opt is not None and opt.success else None,
        )
    return out


def _elasticity_table(el: dict | None) -> dict | None:
    """``{design: {metric: {variable: elasticity}}}`` from Elasticity records."""
    if el is None:
        return None
    return {label: {e.metric: dict(e.elasticity) for e in recs} for label, recs in el.items()}


def write_report(runner: Runner, out: Path) -> Path | None:
    """The HTML report in the folder ``out``, if this pressopt has :mod:`pressopt.report`."""
    try:
        from .. import report
    except ImportError:
        runner.out.info(
            "the HTML report is not available in this pressopt (no "
            "pressopt.report); JSON and CSV results are written"
        )
        return None
    if not (hasattr(report, "write_report") and hasattr(report, "ReportContext")):
        runner.out.info("pressopt.report has no write_report yet: no HTML report")
        return None
    R = runner.results
    base_x = np.asarray(R.baseline.x, dtype=float)
    front = R.front
    if front is not None and tuple(front.objectives) != ("delta_a", "delta_v", "p_loss"):
        runner.out.info(
            f"the report draws fronts of all three objectives; this front of "
            f"{list(front.objectives)} is in front.csv and results.json only"
        )
        front = None
    ctx_args = dict(
        study_name=runner.study.name,
        study_hash=runner.study.hash,
        version=_version(),
        study_text=runner.study.text,
        problem=runner.problem,
        baseline_x=base_x,
        optimum=R.optimum.payload if R.optimum is not None else None,
        front=front,
        sensitivity=R.sensitivity,
        elasticities=_elasticity_table(R.elasticities),
        screening=R.screening,
        paper_figures=paper_figures(runner),
        output_dir=out,
    )
    import dataclasses
    import inspect

    Ctx = report.ReportContext
    if dataclasses.is_dataclass(Ctx):
        known = {f.name for f in dataclasses.fields(Ctx)}
    else:
        known = set(inspect.signature(Ctx).parameters)
    extra = {
        "parameters": R.parameters,
        "validation": report_validation(runner),
        "explore": R.explore,
        "maps": R.maps,
    }
    ctx = Ctx(**{k: v for k, v in {**ctx_args, **extra}.items() if k in known})
    path = out / "report.html"
    report.write_report(path, ctx)
    return path


# ----- the summary table --------------------------------------------------------------------
def constraint_table(runner: Runner) -> str:
    R, problem = runner.results, runner.problem
    designs = [("baseline", R.baseline)]
    if R.optimum is not None and R.optimum.x:
        designs.append((R.label, R.optimum))
    if not problem.constraints:
        return "constraints: none enabled"
    rows = {}
    for _, rec in designs:
        for r in constraint_rows(problem, rec.x, text=True):
            if r["kind"] not in LIMITS:  # a variable at its bound
                continue
            sense = LIMITS[r["kind"]].sense  # ok: within rounding (1e-9) of the bound
            rows.setdefault((r["kind"], sense, r["unit"], r["bound"]), []).append(
                f"{_fmt(r['value'])} {'ok' if r['slack'] >= 0 else 'VIOLATED'}"
            )
    lines = [("constraint", "unit", "bound", *[d[0] for d in designs])]
    for (kind, sense, unit, b), cells in rows.items():
        lines.append((kind, unit, f"{sense} {_fmt(b)}", *cells))
    w = [max(len(r[i]) for r in lines) for i in range(len(lines[0]))]
    text = ["  ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in lines]
    text.insert(1, "  ".join("-" * x for x in w))
    return "\n".join(text)


def summary_table(runner: Runner) -> str:
    R, problem = runner.results, runner.problem
    base = R.baseline
    opt = R.optimum if (R.optimum is not None and R.optimum.x) else None
    bp = problem.press(np.asarray(base.x, dtype=float))
    rows = []
    bd = design_display(bp)
    od = design_display(problem.press(np.asarray(opt.x, dtype=float))) if opt else {}
    for k, unit in design_units(bp).items():
        rows.append((k, unit, bd[k], od.get(k)))
    for name in SUMMARY_METRICS:
        if name not in base.metrics:
            continue
        b, unit = metric_display(name, base.metrics[name])
        o = metric_display(name, opt.metrics.get(name))[0] if opt else None
        rows.append((name, unit, b, o))
    head = ("quantity", "unit", "baseline", _second_label(R) if opt else R.label, "change")
    lines = []
    for q, u, b, o in rows:
        if o is None or b is None:
            ch = "-"
        elif b == 0:
            ch = "-" if o == 0 else "new"
        else:
            ch = f"{100 * (o - b) / abs(b):+.1f} %"
        lines.append((q, u, _fmt(b), _fmt(o), ch))
    w = [max(len(h), *(len(r[i]) for r in lines)) for i, h in enumerate(head)]

    def fmt(r):
        return "  ".join(c.ljust(w[i]) if i < 2 else c.rjust(w[i]) for i, c in enumerate(r))

    title = f"pressopt: {runner.study.name}"
    if opt is not None and R.label == "optimum":
        title += (
            f"  ({_second_label(R)}: {opt.status}, {opt.nit} iterations, "
            f"{opt.timing.get('wall', 0):.1f} s)"
        )
    out = [title, fmt(head), "  ".join("-" * x for x in w)] + [fmt(r) for r in lines]
    return "\n".join(out)


# ----- commands ----------------------------------------------------------------------------------
def _common(p: argparse.ArgumentParser, sweeps: bool = True, fresh: bool = True) -> None:
    p.add_argument("study", metavar="STUDY.toml", help="the study file (schema: studies/README.md)")
    p.add_argument(
        "-o",
        "--output",
        metavar="DIR",
        help="output folder (default: the study's output.folder, else reports/<study name>)",
    )
    p.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        help="no progress bars or messages, only the summary and errors",
    )
    p.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="more detail in the progress messages: the study's variables and "
        "checks, and each task as it finishes (status, iterations, seconds; "
        "computed or reused)",
    )
    again = p.add_mutually_exclusive_group()
    again.add_argument(
        "--resume",
        action="store_true",
        help="reuse the finished tasks in DIR/results.sqlite (same study "
        "file) and compute only the missing ones (and damaged ones)",
    )
    if fresh:
        again.add_argument(
            "--fresh",
            action="store_true",
            help="set DIR/results.sqlite aside (as results.sqlite.old) and "
            "start a new store: for a damaged store or one of another "
            "pressopt version",
        )
    p.add_argument(
        "--wait",
        action="store_true",
        help="if another pressopt process uses DIR, wait for it to end (without "
        "--wait: say which process it is and exit 4)",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="a value outside the plausible range of a press (pressopt."
        "plausibility) is a study error (exit 2), not a warning; and exit 1 "
        "if any solve failed (Pareto points, re-solves), not only the optimum",
    )
    if sweeps:
        p.add_argument(
            "-j",
            "--workers",
            type=_workers,
            default=1,
            metavar="N",
            help="local processes for the sweeps (Pareto points, sensitivity "
            "re-solves); 0 = one per CPU; default 1",
        )
        p.add_argument(
            "--scheduler",
            metavar="ADDRESS",
            help="run the sweeps on a Dask distributed cluster "
            "(e.g. tcp://10.0.0.5:8786; needs dask[distributed])",
        )


def _workers(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {n}")
    return n if n > 0 else (os.cpu_count() or 1)


def _runner(args, compute: bool = True, validation: bool = False) -> Runner:
    """The study's runner; with ``validation`` (commands that write the report) the
    ``[validation]`` comparison comes first, so that a recording that cannot be used
    stops the command before anything is computed or written."""
    study = load_study(args.study)
    from ..study import check_parameters

    _plausible(study, Out(args.quiet, getattr(args, "verbose", False)), args.strict)
    checked, failure = _validation_first(study, Out(args.quiet)) if validation else (None, None)
    out = study.output_dir(args.output)
    runner = Runner(
        study,
        out,
        resume=getattr(args, "resume", False),
        fresh=getattr(args, "fresh", False),
        wait=args.wait,
        workers=getattr(args, "workers", 1),
        scheduler=getattr(args, "scheduler", None),
        quiet=args.quiet,
        compute=compute,
        verbose=getattr(args, "verbose", False),
    )
    try:
        runner.results.validation = checked
        if failure is not None:
            runner.results.failures.append(failure)
        check_parameters(study, runner.problem)
    except BaseException:
        runner.close()
        raise
    return runner


def _plausible(study: Study, out: Out, strict: bool) -> None:
    """Warn about values no press has (:mod:`pressopt.design.plausibility`); ``--strict``: a
    study error."""
    from ..design.plausibility import check

    found = check(study, strict)
    for msg in found:
        out.warn(f"{msg} [--strict: an error]")
    free = [v for v in study.variables if not v.fixed]
    out.detail(
        f"study {study.name!r} (sha256 {study.hash[:12]}): {len(free)} free variables "
        + ", ".join(
            f"{v.name} in [{v.lower / _unit_scale(v.unit):.6g}, "
            f"{v.upper / _unit_scale(v.unit):.6g}] {v.unit}"
            for v in free
        )
        + (
            "; plausibility: "
            + (f"{len(found)} value(s) outside" if found else "every value inside")
            + " the ranges of a press "
            "(pressopt.design.plausibility)"
        )
    )


def _validation_first(study: Study, out: Out) -> tuple[dict | None, str | None]:
    """The baseline against the study's ``[validation]`` recording, and a failure note.

    A recording that cannot be read or compared is a study error (exit 2), unless the
    study says ``optional = true`` in ``[validation]``: then a warning, and the report
    says why it has no validation section.
    """
    cfg = getattr(study, "validation", None)
    if cfg is None:
        return None, None
    if cfg.recording is None:  # the table holds a sensor's settings for `pressopt validate`
        out.warn(
            f"{study.path or '<study>'}: [validation] names no recording: the report has "
            f'no validation section (name one with recording = "bench.csv", or compare '
            f"one with pressopt validate STUDY.toml RECORDING)"
        )
        return None, None
    from ..validation import study_validation

    try:
        return study_validation(study), None
    except (PressoptError, ValueError, np.linalg.LinAlgError) as exc:
        msg = str(exc)
        if cfg.recording.name not in msg:
            msg = f"{cfg.recording}: {msg}"
        if not cfg.optional:
            raise StudyError(
                f"{study.path or '<study>'}: [validation]: {msg} (to run "
                f"without the validation, set optional = true in "
                f"[validation])"
            ) from None
        out.warn(f"validation against {cfg.recording} (optional, left out): {msg}")
        return {"error": msg}, f"validation: {msg}"


def _finish(runner: Runner, args, report: bool = True, need_front: bool = False) -> int:
    """Write the command's result set (aside, then into place together: a run that
    failed leaves the last complete set and puts its own in ``failed/``), print the
    summary, and return the exit code."""
    R = runner.results
    outputs = OutputSet(runner.output)
    try:
        written: list[Path] = []
        report_failed = False
        if report:
            try:
                path = write_report(runner, outputs.dir)
            except Exception as exc:  # noqa: BLE001 - the results are written; say what failed
                runner.out.warn(
                    f"the HTML report failed ({type(exc).__name__}: {exc}); the "
                    "JSON and CSV results are written"
                )
                R.failures.append(f"report: {type(exc).__name__}: {exc}")
                report_failed, path = True, None
            if path is not None:
                written.append(path)
        written += write_outputs(runner, outputs.dir)
        failed = (R.optimum is not None and not R.optimum.success) or report_failed
        if args.strict and R.failures:
            failed = True
        if need_front and (R.front is None or not np.any(R.front.success)):
            failed = True
        code = EXIT_FAILED if failed else EXIT_OK
        study = runner.study
        done = outputs.commit(
            complete=not failed,
            pressopt=_version(),
            command=f"pressopt {args.command}",
            study={
                "name": study.name,
                "file": str(study.path) if study.path else None,
                "hash": study.hash,
            },
            exit=code,
            failures=list(R.failures),
        )
    except BaseException:
        outputs.discard()
        raise
    runner.out.result(summary_table(runner))
    runner.out.result("")
    runner.out.result(constraint_table(runner))
    if R.front is not None:
        f = R.front
        ok = sum(len(m) for m, good in zip(f.members, f.success, strict=True) if good)
        msg = (
            f"Pareto front: {len(f)} distinct points from {f.n_solves} solves "
            f"({ok} converged), {int(np.sum(f.nondominated))} non-dominated"
        )
        try:
            msg += f", hypervolume {f.hypervolume():.4f} (normalised)"
        except Exception:  # noqa: BLE001
            pass
        runner.out.result(msg)
    active = [s for s in R.sensitivity or [] if s.active]
    if active:
        runner.out.result("active limits at the optimum (first-order prediction; re-solve):")
    for s in active:
        check = ""
        if getattr(s, "check", ""):  # the slope beside the curve's value at the move
            check = f"; {s.check}"
        elif s.resolved is not None:
            check = (
                f"; re-solve {s.resolved:+.4g}"
                + (f", agreement {100 * s.agreement:.2g} %" if s.agreement is not None else "")
                + ("" if s.resolved_success else " (re-solve failed)")
            )
        runner.out.result(f"  {s.sentence}{check}")
    for fl in R.failures:
        runner.out.warn(f"failed: {fl}")
    runner.out.result(
        f"tasks: {runner.computed} computed, {runner.reused} reused from {runner.store.path}"
    )
    names = [p.name for p in written]
    runner.out.result("wrote " + ", ".join(str(done.folder / n) for n in names))
    if done.removed:
        runner.out.result(
            f"removed {', '.join(done.removed)} of the earlier results in "
            f"{done.folder} (not written by this command; `pressopt run "
            f"{study.path or 'STUDY.toml'} --resume -o {runner.output}` writes "
            "them again from the store)"
        )
    if failed:
        runner.out.warn(
            f"the run failed: its results are in {done.folder}{os.sep} "
            f"({', '.join(names)}); {_kept(runner.output)}"
        )
    return code


def _kept(folder: Path) -> str:
    """What a failed run left in place in ``folder``."""
    m = read_manifest(folder)
    if m is not None and m.get("complete"):
        return (
            f"{folder} keeps the last complete results (`{m.get('command', 'pressopt')}`, "
            f"finished {m.get('finished', '?')})"
        )
    if any((folder / n).exists() for n in KNOWN_OUTPUTS):
        return f"{folder} keeps its earlier results"
    return f"{folder} holds no complete results yet"


def cmd_check(args) -> int:
    study = load_study(args.study)
    _plausible(study, Out(args.quiet), args.strict)
    problem = study.problem()
    from ..study import check_parameters

    check_parameters(study, problem)
    if not args.quiet:
        free = [v for v in study.variables if not v.fixed]
        print(
            f"{args.study}: ok: study {study.name!r} (sha256 {study.hash[:12]}), "
            f"{len(study.stations)} station(s), {len(free)} free variable(s) "
            f"{[v.name for v in free]}, {len(problem.constraints)} enabled constraint(s) "
            f"{[c.kind for c in problem.constraints]}; output: {study.output_dir(None)}"
        )
    return EXIT_OK


def _parse_set(items: list[str] | None, study: Study, problem) -> np.ndarray | None:
    if not items:
        return None
    x = problem.space.vector(problem.base).copy()
    names = list(problem.space.names)
    known = study.drive.variables
    free = [k for k, f in known.items() if f[0] in names]
    ex, unit = free[0], known[free[0]][2]  # the example: a free variable at the baseline
    example = f'--set "{ex}={x[names.index(known[ex][0])] / _unit_scale(unit):.6g} {unit}"'
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in known:
            raise StudyError(
                f"--set {item!r}: expected NAME=QUANTITY with NAME in {list(known)}, e.g. {example}"
            )
        fieldname = known[key][0]
        if fieldname not in names:
            raise StudyError(
                f"--set {item!r}: {key} is not a free design variable of the "
                f"study (free: {free}), e.g. {example}"
            )
        try:
            x[names.index(fieldname)] = to_si(value.strip(), known[key][1])
        except StudyError as exc:
            raise StudyError(f"--set {item!r}: {exc}") from None
    problem.space.check(x)
    return x


def cmd_evaluate(args) -> int:
    runner = _runner(args)
    try:
        runner.baseline()
        x = _parse_set(args.set, runner.study, runner.problem)
        if x is not None:
            rec = run_task(
                runner.text, runner.path, {"kind": "evaluate", "key": "design", "x": x.tolist()}
            )
            runner.store.put(rec)
            runner.results.optimum = rec
            runner.results.label = "design"
        return _finish(runner, args, report=False)
    finally:
        runner.close()


def cmd_optimize(args) -> int:
    runner = _runner(args)
    try:
        runner.baseline()
        runner.optimum()
        return _finish(runner, args, report=False)
    finally:
        runner.close()


def cmd_pareto(args) -> int:
    runner = _runner(args)
    try:
        runner.baseline()
        runner.optimum()
        runner.pareto()
        return _finish(runner, args, report=False, need_front=True)
    finally:
        runner.close()


def cmd_sensitivity(args) -> int:
    runner = _runner(args)
    try:
        runner.baseline()
        runner.optimum()
        runner.sensitivity()
        return _finish(runner, args, report=False)
    finally:
        runner.close()


def cmd_run(args) -> int:
    runner = _runner(args, validation=True)
    try:
        study = runner.study
        servo = None
        if study.servo is not None:  # a servo drive: checked before anything is computed
            from .servo_run import prepare

            servo = prepare(study)
        runner.baseline()
        runner.optimum()
        if study.pareto.enabled:
            runner.pareto()
        if study.sensitivity.enabled:
            runner.sensitivity()
        code = _finish(runner, args, report=True)
        if servo is not None:  # the motion profile (pressopt.app.servo_run)
            from .servo_run import run_servo

            code = max(code, run_servo(servo, runner.output, runner.out))
        return code
    finally:
        runner.close()


def cmd_report(args) -> int:
    """The report and result files from the store only (nothing is computed)."""
    runner = _runner(args, compute=False, validation=True)
    try:
        if "baseline" not in runner.store:
            raise StudyError(
                f"{runner.store.path}: no results of this study file (sha256 "
                f"{runner.study.hash[:12]}); run `pressopt run {args.study}` "
                "first"
            )
        runner.baseline()
        runner.optimum()
        st = runner.study
        if st.pareto.enabled and "pareto/anchors" in runner.store:
            runner.pareto()
        if st.sensitivity.enabled:
            runner.sensitivity()
        if any(k.startswith("explore/") for k in runner.store.keys()):
            runner.explore()  # the price curves of an earlier `pressopt explore`
        for mode, want in _stored_maps(runner).items():  # an earlier `explore --map`
            maps = runner.results.maps or []
            runner.results.maps = maps + (runner.maps(mode=mode, stored=want) or [])
        return _finish(runner, args, report=True)
    finally:
        runner.close()


def _stored_maps(runner: Runner) -> dict[str, list]:
    """The maps in the store, from their keys ``map/<u>,<v>/<mode>/<grid tag>/...``:
    ``{mode: [(names, ranges [SI], n)]}``."""
    out: dict[str, list] = {}
    for key in runner.store.keys():
        parts = key.split("/")
        if parts[0] != "map" or len(parts) < 5 or parts[4] not in ("column", "slice"):
            continue
        try:
            names = tuple(parts[1].split(","))
            tu, tv = parts[3].split("x")
            (u0, u1, n), (v0, v1, _) = tu.split(":"), tv.split(":")
            item = (names, [(float(u0), float(u1)), (float(v0), float(v1))], int(n))
        except ValueError:
            continue
        out.setdefault(parts[2], []).append(item)
    return out


def cmd_explore(args) -> int:
    """The whole study as ``run``, then the price curves of its limits (pressopt.analysis.explore)
    and the feasibility maps asked for (pressopt.analysis.feasibility)."""
    from ..analysis import explore as E
    from ..analysis import feasibility as FM

    runner = _runner(args, validation=True)
    try:
        extra = [E.LimitRange.parse(t) for t in args.limit or []]
        if args.points is not None:
            extra = [e if e.n else replace(e, n=args.points) for e in extra]
            runner.study = replace(
                runner.study, explore=replace(runner.study.explore, points=args.points)
            )
        if args.check_every is not None:
            runner.study = replace(
                runner.study, explore=replace(runner.study.explore, check_every=args.check_every)
            )
        runner.explore_limits(extra)  # a wrong name or range stops here, before any work
        maps = [FM.MapRange.parse(t) for t in args.map or []]
        if args.slice:
            runner.study = replace(
                runner.study, explore=replace(runner.study.explore, map_mode="slice")
            )
        for m in [*runner.study.explore.maps, *maps]:  # checked before any work too
            if m.names is not None:
                m.resolve(runner.problem, runner.study.start())
        study = runner.study
        runner.baseline()
        runner.optimum()
        if study.pareto.enabled and not args.curves_only:
            runner.pareto()
        if study.sensitivity.enabled and not args.curves_only:
            runner.sensitivity()
        runner.explore(extra)
        runner.maps(maps)
        code = _finish(runner, args, report=True)
        return _explore_finish(runner, code)
    finally:
        runner.close()


def _explore_finish(runner: Runner, code: int) -> int:
    from ..analysis import explore as E

    R = runner.results
    if not R.explore and not R.maps:
        return EXIT_FAILED
    files = []
    if R.explore:  # a run of maps alone ([explore] active = false) has no curves
        files += E.write_outputs(runner.output, runner.problem, R.explore)
        runner.out.result("price curves (pressopt explore):")
        for curve, summary in R.explore:
            for line in E.summary_lines(curve, summary, R.optimum.nit):
                runner.out.result(line)
    if R.maps:
        from ..analysis import feasibility as FM

        files += FM.write_outputs(runner.output, runner.problem, R.maps)
        runner.out.result("feasibility maps (pressopt explore --map):")
        for fm in R.maps:
            for line in FM.summary_lines(runner.problem, fm):
                runner.out.result(line)
    runner.out.result("wrote " + ", ".join(str(p) for p in files))
    return code


def _add_explore(p):
    _common(p)
    p.add_argument(
        "--limit",
        action="append",
        metavar="NAME=LO:HI:N",
        help="explore this limit too, or over this range (repeatable): a "
        "constraint kind or <variable>_min/_max, the range in units "
        "(default half to twice the limit), e.g. "
        '--limit "stroke_tolerance=0.5 %%:3 %%:21" --limit omega_max',
    )
    p.add_argument(
        "--points",
        type=int,
        metavar="N",
        help="points of each curve (default [explore] points, 21)",
    )
    p.add_argument(
        "--check-every",
        type=int,
        metavar="K",
        dest="check_every",
        help="cold re-solves from three starts at every K-th point (0: none; "
        "default [explore] check_every, 5)",
    )
    p.add_argument(
        "--curves-only",
        action="store_true",
        dest="curves_only",
        help="skip the Pareto front and the sensitivities (the curves and the report only)",
    )
    p.add_argument(
        "--map",
        action="append",
        nargs="?",
        const="auto",
        metavar="U,V[:N]",
        help="a feasibility map of two design variables (repeatable): f*, the "
        "feasible region and every limit's boundary over a grid through the "
        "optimum, the other variables re-optimised at each point; each "
        "variable optionally U=LO:HI (default its bounds), N points a "
        "variable (default 15); --map alone: the two with the largest "
        "effect at the optimum, e.g. --map r,omega:11 "
        '--map "l=200 mm:400 mm,phi"',
    )
    p.add_argument(
        "--slice",
        action="store_true",
        help="maps as slices: the other variables kept at the optimum (one "
        "evaluation a point, no solves)",
    )


def _add_evaluate(p):
    _common(p, sweeps=False)
    p.add_argument(
        "--set",
        action="append",
        metavar="NAME=QUANTITY",
        help="evaluate this design too, beside the baseline (repeatable), "
        'e.g. --set "r=48 mm" --set "phi=10 deg"',
    )


def _add_validate(p):
    from .validate_command import cli_arguments

    cli_arguments(p)


def cmd_validate(args) -> int:
    from .validate_command import cli_run

    return cli_run(args)


def report_validation(runner: Runner) -> dict | None:
    """The study's ``[validation]`` recording against the baseline, for the report."""
    if runner.results.validation is None:
        runner.results.validation, failure = _validation_first(runner.study, runner.out)
        if failure is not None:
            runner.results.failures.append(failure)
    return runner.results.validation


def _add_check(p):
    p.add_argument("study", metavar="STUDY.toml", help="the study file")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing when it is valid")
    p.add_argument(
        "--strict",
        action="store_true",
        help="a value outside the plausible range of a press is an error (exit 2)",
    )


#: sub-command -> (add_args, run, help)   (STYLE.md 6)
COMMANDS: dict[str, tuple[Callable, Callable[[argparse.Namespace], int], str]] = {
    "run": (
        _common,
        cmd_run,
        "the whole study: baseline, optimum, Pareto front, sensitivity, report",
    ),
    "evaluate": (
        _add_evaluate,
        cmd_evaluate,
        "evaluate the baseline (and designs given with --set)",
    ),
    "optimize": (
        lambda p: _common(p, sweeps=False),
        cmd_optimize,
        "optimise from the start design",
    ),
    "pareto": (_common, cmd_pareto, "optimum, then the Pareto front"),
    "sensitivity": (
        _common,
        cmd_sensitivity,
        "optimum, then constraint and parameter sensitivities, elasticities, screening",
    ),
    "report": (
        lambda p: _common(p, sweeps=False, fresh=False),
        cmd_report,
        "write the report and result files from stored results (computes nothing)",
    ),
    "explore": (
        _add_explore,
        cmd_explore,
        "the whole study, then the price curves of its limits (constraint explorer)",
    ),
    "check": (_add_check, cmd_check, "validate a study file and exit"),
    "validate": (
        _add_validate,
        cmd_validate,
        "compare a bench recording (.csv, .lvm) with the study's baseline drive",
    ),
}

EPILOG = """\
exit codes:
  0    success
  1    a solve failed (the optimum; with --strict also any Pareto point or re-solve),
       or the HTML report failed: this run's files are in DIR/failed/, and DIR keeps
       the last complete results
  2    usage or study error (the message names the file, key, value and what is allowed)
  3    the results store cannot be used: damaged, not a store, or of another pressopt
       version (rerun with --fresh to set it aside, or use another -o folder)
  4    another pressopt process uses the output folder (the message names it; --wait)
  130  interrupted (finished tasks are kept: rerun with --resume)
  143  stopped by SIGTERM (129: SIGHUP), as by Ctrl-C

examples:
  pressopt check studies/paper.toml
  pressopt run studies/paper.toml                # writes reports/paper/report.html
  pressopt run studies/paper.toml --workers 2 --resume
  pressopt evaluate studies/paper.toml --set "r=48 mm" --set "l=240 mm"
"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # usage errors: exit 2 with the usage line
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"pressopt: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="pressopt",
        description="Design optimisation of mechanical press drives from a TOML study file:\n"
        "baseline evaluation, optimisation, Pareto front, sensitivity and an HTML\n"
        "report, with a results store that resumes. Study schema: "
        "studies/README.md.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"pressopt {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (add_args, run, help_) in COMMANDS.items():
        p = sub.add_parser(
            name,
            help=help_,
            description=help_[0].upper() + help_[1:] + ".",
            epilog=EPILOG,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        add_args(p)
        p.set_defaults(run=run)
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised in the main thread: handled exactly like Ctrl-C (a
    KeyboardInterrupt passes every ``except Exception``), so the workers stop and the
    store keeps what finished."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


#: signals that end a run cleanly, as Ctrl-C does
STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGTERM", "SIGHUP") if hasattr(signal, n))


def _on_stop_signal(signum, frame):
    for s in STOP_SIGNALS:  # once: a repeated signal must not break off the cleanup
        signal.signal(s, signal.SIG_IGN)
    raise Terminated(signum)


def _catch_stop_signals() -> dict:
    """Handle SIGTERM and SIGHUP like Ctrl-C; the previous handlers, to restore."""
    saved = {}
    try:
        for s in STOP_SIGNALS:
            saved[s] = signal.signal(s, _on_stop_signal)
    except ValueError:  # not the main thread (main() called from a thread): leave them
        pass
    return saved


def main(argv: Iterable[str] | None = None) -> int:
    """Entry point of the ``pressopt`` command; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(None if argv is None else list(argv))
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    saved = _catch_stop_signals()
    try:
        return _main(args)
    finally:
        for s, handler in saved.items():
            signal.signal(s, handler)


def _main(args) -> int:
    try:
        code = args.run(args)
        sys.stdout.flush()  # a closed pipe shows here, not at the interpreter's exit
        return code
    except BrokenPipeError:  # `pressopt ... | head`: the reader has what it wanted
        _quiet_stdout()
        return EXIT_OK
    except StudyError as exc:
        print(f"pressopt: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except StoreError as exc:
        print(f"pressopt: error: {exc}", file=sys.stderr)
        return EXIT_STORE
    except FolderBusy as exc:
        print(f"pressopt: error: {exc}", file=sys.stderr)
        return EXIT_BUSY
    except PressoptError as exc:
        print(f"pressopt: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:  # an output folder that cannot be written, a full disk
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"pressopt: error: cannot write{where}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    except Terminated as exc:
        name = signal.Signals(exc.signum).name
        print(
            f"\npressopt: stopped by {name}; the finished tasks are stored: rerun with "
            "--resume to continue",
            file=sys.stderr,
        )
        return 128 + exc.signum
    except KeyboardInterrupt:
        print(
            "\npressopt: interrupted; the finished tasks are stored: rerun with --resume "
            "to continue",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED


def _quiet_stdout() -> None:
    """Point stdout at the null device after its reader went away (the recipe of the
    Python docs, "Note on SIGPIPE"), so the interpreter's final flush of what is still
    buffered does not fail again with "Exception ignored ... BrokenPipeError"."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # stdout is no file (captured, closed)
        pass


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
