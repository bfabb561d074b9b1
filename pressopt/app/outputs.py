"""The output files of a run (results.json, CSVs, the report) and the terminal's summary
tables."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..design.measures import (
    LIMITS,
    constraint_rows,
)
from ..errors import StudyError
from .console import (
    design_display,
    design_units,
    format_value,
    metric_display,
    plain,
    text_unit_scale,
)
from .runner import Results, Runner, report_validation
from .store import Record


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
    sens_rows = [plain(r) for r in (R.sensitivity or [])]
    if sens_rows:
        _write_csv(
            out / "sensitivity.csv",
            [{k: v for k, v in r.items() if k != "multipliers"} for r in sens_rows],
        )
        written.append(out / "sensitivity.csv")
    doc = {
        "pressopt": pressopt_version(),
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
                "lower": v.lower / text_unit_scale(v.unit),
                "upper": v.upper / text_unit_scale(v.unit),
            }
            for v in study.variables
        ],
        "baseline": _record_json(problem, R.baseline),
        "optimum": _record_json(problem, R.optimum),
        "front": front_json,
        "sensitivity": {
            "constraints": sens_rows or None,
            "parameters": plain(R.parameters),
            "elasticities": plain(R.elasticities),
            "screening": plain(R.screening),
        },
        "reference": paper_figures(runner),
        "failures": R.failures,
    }
    (out / "results.json").write_text(json.dumps(plain(doc), indent=1, allow_nan=False))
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
            computed = rec.metrics[ref.metric] / text_unit_scale(ref.unit)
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
        version=pressopt_version(),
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
        "servo": R.servo,
    }
    ctx = Ctx(**{k: v for k, v in {**ctx_args, **extra}.items() if k in known})
    path = out / "report.html"
    report.write_report(path, ctx)
    return path


# ----- the summary table --------------------------------------------------------------------
def constraint_table(runner: Runner) -> str:
    """The enabled constraints for the terminal: unit, bound, then the value of the baseline
    and of the optimum in text units, each ``ok`` or ``VIOLATED``."""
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
                f"{format_value(r['value'])} {'ok' if r['slack'] >= 0 else 'VIOLATED'}"
            )
    lines = [("constraint", "unit", "bound", *[d[0] for d in designs])]
    for (kind, sense, unit, b), cells in rows.items():
        lines.append((kind, unit, f"{sense} {format_value(b)}", *cells))
    w = [max(len(r[i]) for r in lines) for i in range(len(lines[0]))]
    text = ["  ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in lines]
    text.insert(1, "  ".join("-" * x for x in w))
    return "\n".join(text)


def summary_table(runner: Runner) -> str:
    """The design variables and the summary metrics of the baseline and the optimum, side
    by side in text units, for the terminal."""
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
        lines.append((q, u, format_value(b), format_value(o), ch))
    w = [max(len(h), *(len(r[i]) for r in lines)) for i, h in enumerate(head)]

    def row(r):
        return "  ".join(c.ljust(w[i]) if i < 2 else c.rjust(w[i]) for i, c in enumerate(r))

    title = f"pressopt: {runner.study.name}"
    if opt is not None and R.label == "optimum":
        title += (
            f"  ({_second_label(R)}: {opt.status}, {opt.nit} iterations, "
            f"{opt.timing.get('wall', 0):.1f} s)"
        )
    out = [title, row(head), "  ".join("-" * x for x in w)] + [row(r) for r in lines]
    return "\n".join(out)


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


def pressopt_version() -> str:
    """The installed pressopt's version, ``"unknown"`` if it has none."""
    try:
        from .. import __version__

        return __version__
    except ImportError:  # pragma: no cover
        return "unknown"
