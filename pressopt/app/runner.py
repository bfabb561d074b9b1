"""The runner of a study: the results store, the executor, and each job (optimum, Pareto
front, sensitivity, explorer, validation) as tasks reused from the store or computed."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import PressoptError, StoreError, StudyError
from ..study import Study
from .console import Out
from .executor import Executor, task_line
from .folder import FolderLock, recover
from .store import Record, ResultStore, set_aside
from .tasks import moved_problem, run_task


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
    servo: dict | None = None  # the servo profile's summary (pressopt.app.servo_run.summary)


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
        """The study file's text (what the workers parse)."""
        return self.study.text

    @property
    def path(self) -> str | None:
        """The study file's path, ``None`` for a study not read from a file."""
        return str(self.study.path) if self.study.path else None

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Stop the workers, close the store and release the folder's lock."""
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
                self.out.detail(task_line(rec, "reused"))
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
        self.out.detail(task_line(rec, "computed"))
        return rec

    def reuse(self, key: str) -> Record | None:
        """The stored record of ``key`` when this run may reuse it (``--resume``, or a
        command that computes nothing), else None."""
        return self._cached(key)

    def keep(self, rec: Record) -> None:
        """Store a record computed outside the task functions (the servo profile)."""
        self._put(rec)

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
                self.out.detail(task_line(rec, "reused"))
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
                self.out.detail(task_line(rec, "computed" if rec.key in want else "computed ahead"))
                if rec.key in want:
                    out[rec.key] = rec
                    bar.update()
        finally:
            bar.close()
        return out

    # ----- steps -------------------------------------------------------------------------------
    def baseline(self) -> Record:
        """The evaluation of the study's baseline design (reused if stored; computed here
        even when nothing else may be)."""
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
        """The optimisation from the start design (reused if stored), ``None`` if it is
        neither stored nor to be computed; a failed one is listed in ``failures``."""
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
        """The Pareto front of ``[pareto]``, one point a design, or ``None`` without one.

        Anchors from the optimum (from the start design if those fail), then one
        weighted-sum or epsilon-constraint solve a point, each from its nearest anchor.
        """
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
        """The steps of ``[sensitivity]``, into ``results``: constraint and parameter
        sensitivities at a successful optimum, elasticities, screening."""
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
        opts = {"backend": self.study.solver.backend, "tol": self.study.solver.tol}
        grids = [
            FM.map_grid(self.problem, res.x, names, rng, n, options=opts) for names, rng, n in want
        ]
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
                    moved_problem(self.problem, s),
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


def validation_first(study: Study, out: Out) -> tuple[dict | None, str | None]:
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


def report_validation(runner: Runner) -> dict | None:
    """The study's ``[validation]`` recording against the baseline, for the report."""
    if runner.results.validation is None:
        runner.results.validation, failure = validation_first(runner.study, runner.out)
        if failure is not None:
            runner.results.failures.append(failure)
    return runner.results.validation
