"""The tasks of a study: one optimisation, front point, re-solve or curve, computed from the
study's text and a spec (pure: the same spec gives the same record), in this process,
in worker processes or on Dask workers."""

from __future__ import annotations

import math
import os
import signal
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from typing import Any

import numpy as np

from ..errors import PressoptError, StudyError
from ..study import Study
from .console import plain
from .store import Record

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
        moved = moved_problem(problem, spec)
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
            data=plain(out),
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
    if kind == "servo_point":  # a point of a servo study's front (pressopt.app.servo_run)
        from .servo_run import front_point

        point = front_point(study, spec["strokes_per_minute"])
        return Record(
            key=key,
            kind="optimisation",
            status="OK" if point.get("converged") else "FAILED",
            success=bool(point.get("converged")),
            message=str(point.get("message", "")),
            timing={"wall": time.perf_counter() - t0},
            data=point,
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


def moved_problem(problem, spec: dict):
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


def warm(text: str, path: str | None) -> None:
    """Parse the study, import the solver and build its QP once in a worker, before its
    first task (one SCP iteration from the start design; evaluations are pure, so what
    this leaves in the caches changes no result)."""
    try:
        study, problem = _context(text, path)
        from ..scp import solve

        solve(problem.to_scp(), study.start(), **{**_solve_options(study), "max_iter": 1})
    except Exception:  # noqa: BLE001 - pragma: no cover - the first task reports it
        pass


def worker_init(text: str | None = None, path: str | None = None) -> None:
    """Initialiser of a local worker: ignore Ctrl-C and hangups, then :func:`warm` on the
    study's ``text`` if given."""
    # pragma: no cover - runs in worker processes
    # Ctrl-C and a hangup reach the whole process group: the parent's to handle (it stops
    # the workers). SIGTERM keeps its default: it is how the parent stops them.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "SIGHUP"):
        signal.signal(signal.SIGHUP, signal.SIG_IGN)
    if text is not None:
        warm(text, path)


def worker_ready() -> bool:  # pragma: no cover - runs in worker processes
    """A no-op task that makes the pool start a worker; returns True."""
    return True
