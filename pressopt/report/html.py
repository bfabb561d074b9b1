"""One self-contained HTML page per study: tables, plotly figures, the front explorer.

The page works offline: plotly.js is embedded once in the head (the bundle of
``static/`` with only the trace types the report draws, :data:`BUNDLED_TRACES`),
every figure is a ``<div>`` with a ``Plotly.newPlot`` call, and nothing is fetched
(no CDN, no web fonts, no MathJax). The Pareto front's points carry their
precomputed curves in a JSON blob (``<script type="application/json"
id="pressopt-front-data">``); a click on a point swaps them into the detail figures
with ``Plotly.react`` and fills the tables of its design and its active
constraints, all in the browser.

Curves travel as base64 float32 arrays (``{"dtype": "f4", "bdata": ...}``, which
plotly.js reads since 2.28): seven significant digits, for display only (every
number in a table is computed in double precision). The figures' common template
is written once.
"""

from __future__ import annotations

import base64
import datetime as _dt
import functools
import html as _html
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._typing import Array
from . import figures as F
from .figures import field

__all__ = ["ReportContext", "write_report", "render"]

FRONT_BLOB_ID = "pressopt-front-data"
STATIC = Path(__file__).with_name("static")
#: the plotly.js bundle of the report and the trace types it has (static/README.md)
PLOTLY_BUNDLE = STATIC / "plotly-pressopt.min.js"
BUNDLED_TRACES = ("scatter", "bar", "contour", "heatmap", "scatter3d", "parcoords")
PLOTLY_CONFIG = {
    "displaylogo": False,
    "responsive": True,
    "toImageButtonOptions": {"format": "png", "scale": 2},
}
SELECTED_STYLE = {"color": F.SELECTED_COLOR, "dash": "solid", "width": 2.5}


@dataclass
class ReportContext:
    """Everything the report shows; optional parts are ``None`` and their sections are left out.

    Parameters
    ----------
    study_name : str
    study_hash : str
        Hash of the study file (e.g. its SHA-256 hex digest).
    version : str
        The pressopt version that computed the results.
    study_text : str, optional
        The study file (TOML), shown at the end of the page.
    problem : DesignProblem
    baseline_x : ndarray, shape (n_free,)
        The baseline design [SI].
    optimum : SCPResult, optional
        The optimum (``x``, ``fun``, ``status``, ``history`` ... read duck-typed).
    front : ParetoFront-like, optional
        ``X`` (n, n_free) [SI], ``F`` (n, n_obj) [SI] of ``objectives`` (default delta_a
        [m/s^2], delta_v [1], p_loss [J]); optionally ``status``, ``results``, ``knee()``,
        ``hypervolume()``.
    sensitivity : list of records, optional
        Constraint sensitivities: ``name, active, multiplier, sentence, predicted, resolved``.
    elasticities : dict or list of records, optional
        ``{metric: {variable: value}}``, ``{label: {metric: {variable: value}}}`` or records
        ``variable, metric, value`` (optionally ``at``, the design they belong to).
    screening : list of records, optional
        Morris screening: ``variable, metric, mu_star, sigma``.
    parameters : list of records, optional
        Post-optimal sensitivity to model parameters: ``name, unit, value, derivative,
        elasticity`` and optionally ``resolved, agreement``.
    paper_figures : list of dict, optional
        The source study's figures: ``quantity, paper, computed, unit, note``
        (:func:`pressopt.report.paper_figures` builds them).
    torque_capacity : float, optional
        The drive's torque capacity [N m] for the allowable force curve (default: the
        one of a ``load_under_curve`` or ``rated_force_min`` constraint).
    output_dir : str or Path, optional
        Where :func:`write_report` writes ``report.html`` when given no file.
    explore : list, optional
        Price curves (:class:`pressopt.analysis.explore.PriceCurve`, or ``(curve, summary)``
        pairs): a section with one slider per curve.
    maps : list, optional
        Feasibility maps (:class:`pressopt.analysis.feasibility.FeasibilityMap`): a section with
        one figure per map.
    validation : dict, optional
        The baseline against a bench recording: the result of
        :func:`pressopt.validation.validate` (or ``study_validation``), or ``{"error":
        message}`` when the recording could not be used.    servo : dict, optional
        The servo motion profile of a ``[servo]`` study (what ``servo.json`` holds,
        :func:`pressopt.app.servo_run.summary`): a section with its figures beside constant
        speed, its active limits and front, and links to ``servo.html`` and the cam table.
    """

    study_name: str
    study_hash: str
    version: str
    problem: Any
    baseline_x: Array
    study_text: str | None = None
    optimum: Any = None
    front: Any = None
    sensitivity: Sequence[Any] | None = None
    elasticities: Any = None
    screening: Sequence[Any] | None = None
    parameters: Sequence[Any] | None = None
    paper_figures: Sequence[Mapping[str, Any]] | None = None
    torque_capacity: float | None = None
    output_dir: str | Path | None = None
    validation: Mapping[str, Any] | None = None
    explore: Sequence[Any] | None = None
    maps: Sequence[Any] | None = None
    servo: Mapping[str, Any] | None = None


def write_report(path: str | Path | None, context: ReportContext) -> Path:
    """Write the study's report as one self-contained HTML file and return its path.

    ``path`` is a file, or a folder (the file is ``report.html`` in it); ``None``
    means ``context.output_dir``.
    """
    if path is None:
        if context.output_dir is None:
            raise ValueError("write_report needs a path or a context.output_dir")
        path = Path(context.output_dir)
    path = Path(path)
    if path.suffix.lower() not in (".html", ".htm"):
        path = path / "report.html"
    path.parent.mkdir(parents=True, exist_ok=True)
    text = render(context)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    return path


# ----- small formatting helpers --------------------------------------------------------
def esc(text: Any) -> str:
    return _html.escape(str(text), quote=True)


def num(v: Any, digits: int = 4) -> str:
    """A number for a table: ``digits`` significant figures, no exponent in [1e-3, 1e6)."""
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, str):
        return v
    if isinstance(v, int | np.integer):
        return f"{int(v)}".replace("-", "−")
    try:
        v = float(v)
    except (TypeError, ValueError):
        return str(v)
    if not math.isfinite(v):
        return "—" if math.isnan(v) else ("∞" if v > 0 else "−∞")
    a = abs(v)
    if a == 0:
        return "0"
    if 1e-3 <= a < 1e6:
        dec = max(0, digits - 1 - math.floor(math.log10(a)))
        return f"{v:.{dec}f}".replace("-", "−")
    return f"{v:.{digits - 1}e}".replace("-", "−")


def pct(new: float, old: float) -> str:
    """Relative change [%] of ``new`` from ``old``; ``—`` where ``old`` is zero."""
    if old is None or new is None or not math.isfinite(old) or abs(old) < 1e-300:
        return "—"
    return f"{100.0 * (new - old) / abs(old):+.1f}".replace("-", "−")


def table(
    head: Sequence[str],
    rows: Sequence[Sequence[str]],
    cls: str = "",
    numeric: Sequence[int] = (),
    raw: bool = False,
    row_cls: Sequence[str] | None = None,
    tbody_id: str | None = None,
) -> str:
    """An HTML table; cells are escaped unless ``raw``; ``numeric`` columns align right."""
    th = "".join(f"<th>{esc(h)}</th>" for h in head)
    body = []
    for k, r in enumerate(rows):
        num_cls = ' class="num"'
        tds = "".join(
            f"<td{num_cls if i in numeric else ''}>{c if raw else esc(c)}</td>"
            for i, c in enumerate(r)
        )
        rc = f' class="{row_cls[k]}"' if row_cls and row_cls[k] else ""
        body.append(f"<tr{rc}>{tds}</tr>")
    tb = f' id="{tbody_id}"' if tbody_id else ""
    return (
        f'<table class="{cls}"><thead><tr>{th}</tr></thead>'
        f"<tbody{tb}>{''.join(body)}</tbody></table>"
    )


def json_for_script(obj: Any) -> str:
    """JSON that is safe inside a ``<script>`` element (no ``</``, no NaN)."""
    return (
        json.dumps(obj, allow_nan=False, separators=(",", ":"), ensure_ascii=False)
        .replace("</", "<\\/")
        .replace("<!--", "<\\!--")
    )


@functools.cache
def plotly_js(traces: frozenset[str] = frozenset()) -> str:
    """The plotly.js the page embeds: the report's bundle (:data:`PLOTLY_BUNDLE`) when it is
    of the major version the installed plotly package writes figures for and holds every
    trace type of ``traces`` (the page's), else the full bundle that package ships."""
    import plotly.offline

    if not traces <= set(BUNDLED_TRACES):
        return plotly.offline.get_plotlyjs()
    ours = PLOTLY_BUNDLE.read_text(encoding="utf-8") if PLOTLY_BUNDLE.is_file() else ""
    m = re.search(r"plotly\.js \([^)]*\) v(\d+)\.", ours[:400])
    if m and m.group(1) == plotly.offline.get_plotlyjs_version().split(".")[0]:
        return ours
    return plotly.offline.get_plotlyjs()


def _f4(a: Array) -> dict[str, str]:
    """A float array as plotly.js's base64 typed array, float32 (for display only)."""
    return {
        "dtype": "f4",
        "bdata": base64.b64encode(np.asarray(a, dtype="<f4").tobytes()).decode("ascii"),
    }


def _display_arrays(obj: Any) -> Any:
    """``obj`` (a figure's JSON) with its float64 typed arrays as float32 ones."""
    if isinstance(obj, dict):
        if obj.get("dtype") == "f8" and isinstance(obj.get("bdata"), str):
            a = np.frombuffer(base64.b64decode(obj["bdata"]), dtype="<f8")
            return {**obj, **_f4(a)}
        return {k: _display_arrays(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_display_arrays(v) for v in obj]
    return obj


def _clean(v: Any, sig: int = 6) -> Any:
    """JSON-ready copy: numbers rounded to ``sig`` significant digits, NaN to None, float
    arrays of more than 8 numbers to base64 float32 (:func:`_f4`)."""
    if isinstance(v, Mapping):
        return {str(k): _clean(x, sig) for k, x in v.items()}
    if isinstance(v, np.ndarray):
        if v.ndim == 1 and v.size > 8 and v.dtype.kind == "f" and np.all(np.isfinite(v)):
            return _f4(v)
        return [_clean(x, sig) for x in v.tolist()]
    if isinstance(v, list | tuple):
        return [_clean(x, sig) for x in v]
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        v = float(v)
        return float(f"{v:.{sig}g}") if math.isfinite(v) else None
    return v


class _Figures:
    """Collects the page's figures, each a div with its ``Plotly.newPlot`` call.

    The template of the first figure is written once (:meth:`template_script`); a figure
    with that template leaves it out and takes it from there (``pressoptLayout``).
    """

    def __init__(self) -> None:
        self.ids: list[str] = []
        self.template: str | None = None
        self.traces: set[str] = set()  # the trace types drawn

    def __call__(self, fig, fig_id: str, caption: str | None = None) -> str:
        if fig_id in self.ids:
            raise ValueError(f"duplicate figure id {fig_id!r}")
        self.ids.append(fig_id)
        height = fig.layout.height or 450
        d = _display_arrays(json.loads(fig.to_json()))
        self.traces.update(t.get("type", "scatter") for t in d.get("data", ()))
        template = d.get("layout", {}).get("template")
        if template is not None:
            text = json.dumps(template, sort_keys=True, separators=(",", ":"))
            if self.template is None:
                self.template = text
            if text == self.template:
                del d["layout"]["template"]
        spec = json_for_script(d)
        cap = f"<figcaption>{esc(caption)}</figcaption>" if caption else ""
        config = json.dumps(PLOTLY_CONFIG)
        if "frames" in d:  # an animation (the drive's slider): the frames go to plotly.js too
            call = (
                f"Plotly.newPlot({json.dumps(fig_id)},{{data:s.data,layout:"
                f"pressoptLayout(s.layout),frames:s.frames,config:{config}}});"
            )
        else:
            call = f"Plotly.newPlot({json.dumps(fig_id)},s.data,pressoptLayout(s.layout),{config});"
        return (
            f'<figure class="plot"><div id="{fig_id}" class="plotly-graph-div pressopt-figure" '
            f'style="height:{int(height)}px;width:100%"></div>{cap}</figure>\n'
            f"<script>(function(){{var s={spec};{call}}})();</script>\n"
        )

    def template_script(self) -> str:
        """The shared template and ``pressoptLayout`` (a fresh copy of it per figure)."""
        t = "null" if self.template is None else self.template.replace("</", "<\\/")
        return (
            "<script>var PRESSOPT_TEMPLATE=" + t + ";function pressoptLayout(l){"
            "if(PRESSOPT_TEMPLATE&&!('template' in l)){"
            "l.template=JSON.parse(JSON.stringify(PRESSOPT_TEMPLATE));}return l;}</script>"
        )


# ----- the page ----------------------------------------------------------------------
def render(ctx: ReportContext) -> str:
    """The report page as a string (see :func:`write_report`)."""
    page = _Page(ctx)
    with F.report_template():
        body = page.body()
    nav = "".join(f'<li><a href="#{sid}">{esc(title)}</a></li>' for sid, title in page.toc)
    generated = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta name="generator" content="pressopt {esc(ctx.version)}">
<meta name="pressopt-study-hash" content="{esc(ctx.study_hash)}">
<title>pressopt report: {esc(ctx.study_name)}</title>
<style>{CSS}</style>
<script id="plotly-js">{plotly_js(frozenset(page.fig.traces))}</script>
{page.fig.template_script()}
</head>
<body data-figures="{len(page.fig.ids)}">
<header>
<h1>pressopt report: {esc(ctx.study_name)}</h1>
<p class="meta">pressopt {esc(ctx.version)} · study file SHA-256 <code>{esc(ctx.study_hash)}</code>
 · generated {generated}</p>
<p class="meta">Units: lengths in mm, crank speed in rpm, angles in deg, forces in kN,
torque in N·m, energy in J. Crank angles are measured from TDC of station 0.</p>
</header>
<nav><ol>{nav}</ol></nav>
<main>
{body}
</main>
<footer><p>pressopt {esc(ctx.version)} · study {esc(ctx.study_name)} · SHA-256
<code>{esc(ctx.study_hash)}</code></p></footer>
{page.scripts()}
</body>
</html>
"""


class _Page:
    def __init__(self, ctx: ReportContext) -> None:
        self.ctx = ctx
        self.prob = ctx.problem
        self.fig = _Figures()
        self.toc: list[tuple[str, str]] = []
        self.blob: dict[str, Any] | None = None
        self.x0 = np.asarray(ctx.baseline_x, dtype=float)
        opt = ctx.optimum
        self.x1 = (
            None
            if opt is None or field(opt, "x") is None
            else np.asarray(field(opt, "x"), dtype=float)
        )
        self.free = [
            (v.name, *F.variable_label(v.name, self.prob.base)) for v in self.prob.space.free
        ]
        self.m0 = self.prob.metrics(self.x0)
        self.m1 = None if self.x1 is None else self.prob.metrics(self.x1)
        self.c0 = F.design_curves(self.prob, self.x0, *F.STEP["figure"])
        self.c1 = (
            None if self.x1 is None else F.design_curves(self.prob, self.x1, *F.STEP["figure"])
        )
        self.violated = (
            []
            if self.x1 is None
            else [r for r in F.constraint_rows(self.prob, self.x1) if r["violated"]]
        )
        self.label1 = self.result_label()

    def result_label(self) -> str:
        """What the result is: ``optimum`` only when the solver verified it; ``best found
        (infeasible)`` when it breaks a limit, ``best found (not converged)`` otherwise."""
        opt = self.ctx.optimum
        status = str(getattr(field(opt, "status"), "name", field(opt, "status")))
        if self.violated or status.upper() == "INFEASIBLE":
            return "best found (infeasible)"
        return "best found (not converged)" if field(opt, "success") is False else "optimum"

    # ----- helpers
    def section(self, sid: str, title: str, content: str, intro: str = "") -> str:
        self.toc.append((sid, title))
        p = f'<p class="intro">{intro}</p>' if intro else ""
        return f'<section id="{sid}"><h2>{esc(title)}</h2>{p}{content}</section>\n'

    def designs(self):
        out = [("baseline", self.c0, F.BASE_STYLE)]
        if self.c1 is not None:
            out.append((self.label1, self.c1, F.OPT_STYLE))
        return out

    def torque_capacity(self) -> float | None:
        if self.ctx.torque_capacity:
            return float(self.ctx.torque_capacity)
        for spec in self.prob.constraints:
            if getattr(spec, "torque_capacity", None):
                return float(spec.torque_capacity)
        return None

    # ----- the sections
    def body(self) -> str:
        parts = [
            self.summary(),
            self.design(),
            self.motion(),
            self.torque(),
            self.forces(),
            self.loads(),
            self.energy(),
        ]
        if self.ctx.optimum is not None and field(self.ctx.optimum, "history") is not None:
            parts.append(self.convergence())
        if self.ctx.front is not None and len(np.atleast_2d(field(self.ctx.front, "F"))):
            parts.append(self.pareto())
        if any(
            v
            for v in (
                self.ctx.sensitivity,
                self.ctx.elasticities,
                self.ctx.screening,
                self.ctx.parameters,
            )
        ):
            parts.append(self.sensitivity())
        if self.ctx.validation:
            parts.append(self.validation())
        if self.ctx.explore:  # price curves and what-if sliders (report/explore.py)
            from .explore import explore_section

            parts.append(explore_section(self))
        if self.ctx.maps:  # feasibility maps of pairs of variables (report/explore.py)
            from .explore import maps_section

            parts.append(maps_section(self))
        if self.ctx.servo:  # the servo motion profile (report/servo.py)
            from .servo import servo_section

            parts.append(servo_section(self))
        if self.ctx.paper_figures:
            parts.append(self.paper())
        parts.append(self.provenance())
        return "".join(parts)

    #: the objectives and peaks in a designer's words: metric -> (name, display unit, factor)
    PLAIN = (
        ("delta_a", "peak slide acceleration", "m/s²", 1.0),
        ("delta_v", "velocity non-uniformity in the working window", "", 1.0),
        ("p_loss", "energy loss per cycle (friction and flywheel demand)", "J", 1.0),
        ("peak_torque", "peak crank torque", "N·m", 1.0),
        ("peak_bearing_force", "peak main-bearing force", "kN", 1e-3),
    )

    def _changes(self, keys: Sequence[str]) -> str:
        """``lowers the peak slide acceleration by 17.9 % (42.85 to 35.16 m/s²) and ...``."""
        parts, last = [], None
        for key, name, unit, k in self.PLAIN:
            if key not in keys or key not in self.m0 or key not in self.m1:
                continue
            a, b = self.m0[key] * k, self.m1[key] * k
            u = f" {unit}" if unit else ""
            change = pct(b, a).lstrip("+−")
            if change in ("—", "0.0"):
                verb, text = "keeps", f"the {name} at {num(b)}{u}"
            else:
                verb = "lowers" if b < a else "raises"
                text = f"the {name} by {change} % ({num(a)} to {num(b)}{u})"
            parts.append(text if verb == last else f"{verb} {text}")
            last = verb
        if len(parts) < 2:
            return "".join(parts)
        return ", ".join(parts[:-1]) + " and " + parts[-1]

    def verdict(self) -> str:
        """The summary's first line: what the result achieves against the baseline."""
        w = getattr(self.prob, "weights", {}) or dict.fromkeys(F.OBJECTIVES, 1.0)
        goals = self._changes([k for k in F.OBJECTIVES if w.get(k, 0) > 0])
        peaks = self._changes(["peak_torque", "peak_bearing_force"])
        tail = f" It {peaks}." if peaks else ""
        if self.violated:

            def u(r):
                return "" if r["unit"] == "1" else " " + esc(r["unit"])

            broken = "; ".join(
                f"{esc(r['name'])} {num(r['bound'])}{u(r)} by <b>{num(-r['slack'])}{u(r)}</b> "
                f"(it is {num(r['value'])}{u(r)})"
                for r in self.violated
            )
            return (
                f"<b>No design found that keeps to every limit:</b> the best found "
                f"violates {broken}. Against the baseline it {goals}.{tail} It is not a "
                f"design to build while a limit is violated."
            )
        if self.label1 != "optimum":
            return (
                f"<b>The solver could not verify an optimum.</b> The best found keeps to "
                f"every limit and, against the baseline, {goals}.{tail}"
            )
        return (
            f"<b>The optimised design</b> {goals} against the baseline, and keeps to "
            f"every limit.{tail}"
        )

    def summary(self) -> str:
        opt = self.ctx.optimum
        items = []
        if opt is None:
            lead = "No optimisation result: the page shows the baseline design."
        else:
            lead = self.verdict()
            status = getattr(field(opt, "status"), "name", field(opt, "status"))
            ok = field(opt, "success")
            items.append(
                f"Solver: status <b>{esc(status)}</b>"
                f"{'' if ok is None else (' (success)' if ok else ' (not a verified optimum)')}"
                f", {esc(field(opt, 'message', ''))}; objective f = {num(self.m1['objective'])}"
                f" [1] against {num(self.m0['objective'])} [1] at the baseline "
                f"({pct(self.m1['objective'], self.m0['objective'])} %)."
            )
        w = getattr(self.prob, "weights", {})
        items.append(
            "Objective f = "
            + " + ".join(
                f"{num(w.get(k, 0), 3)} · {k}/{num((self.prob.normalisation or {}).get(k), 4)}"
                for k in F.OBJECTIVES
            )
            + " (each term divided by its normalisation, SI units)."
        )
        cons = [F.CONSTRAINT_LABELS.get(c.kind, (c.kind, "", 1.0)) for c in self.prob.constraints]
        if cons:
            items.append(
                "Constraints: "
                + "; ".join(
                    f"{esc(lab)} {num(c.bound * k)}{'' if u == '1' else ' ' + esc(u)}"
                    for (lab, u, k), c in zip(cons, self.prob.constraints, strict=True)
                )
                + "."
            )
        return self.section(
            "summary",
            "Summary",
            f'<p class="lead">{lead}</p><ul>' + "".join(f"<li>{i}</li>" for i in items) + "</ul>",
        )

    def design(self) -> str:
        v0 = F.design_values(self.prob, self.x0)
        v1 = None if self.x1 is None else F.design_values(self.prob, self.x1)
        rows = []
        for v in self.prob.space.variables:
            label, unit = F.variable_label(v.name, self.prob.base)
            lo, hi = num(v.display(v.lower)), num(v.display(v.upper))
            bounds = "fixed" if v.fixed else f"{lo} to {hi}"
            row = [label, unit, num(v0[v.name])]
            if v1 is not None:
                change = pct(v1[v.name], v0[v.name])
                if change == "—":
                    change = f"{v1[v.name] - v0[v.name]:+.4g} {unit}".replace("-", "−")
                row += [num(v1[v.name]), change]
            rows.append(row + [bounds])
        head = (
            ["parameter", "unit", "baseline"]
            + ([self.label1, "change [%]"] if v1 is not None else [])
            + ["bounds [unit]"]
        )
        t1 = table(head, rows, "data", numeric=range(2, len(head) - 1))
        mrows = []
        for key, (label, unit, k) in F.METRICS.items():
            if key not in self.m0:
                continue
            row = [label, unit, num(self.m0[key] * k)]
            if self.m1 is not None and key in self.m1:
                row += [num(self.m1[key] * k), pct(self.m1[key], self.m0[key])]
            mrows.append(row)
        mhead = ["measure", "unit", "baseline"] + (
            [self.label1, "change [%]"] if self.m1 is not None else []
        )
        t2 = table(mhead, mrows, "data", numeric=range(2, len(mhead)))
        crow, ccls = [], []
        for name, x in (("baseline", self.x0), (self.label1, self.x1)):
            if x is None:
                continue
            for r in F.constraint_rows(self.prob, x):
                crow.append(
                    [
                        name,
                        r["name"],
                        num(r["value"]),
                        num(r["bound"]),
                        r["unit"],
                        num(r["slack"]),
                        "violated" if r["violated"] else ("active" if r["active"] else "inactive"),
                    ]
                )
                ccls.append("violated" if r["violated"] else ("active" if r["active"] else ""))
        t3 = (
            table(
                ["design", "constraint or bound", "value", "limit", "unit", "slack", "state"],
                crow,
                "data",
                numeric=(2, 3, 5),
                row_cls=ccls,
            )
            if crow
            else ""
        )
        designs = [("baseline", self.x0, F.BASE_STYLE)]
        if self.x1 is not None:
            designs.append((self.label1, self.x1, F.OPT_STYLE))
        drawing = self.fig(
            F.mechanism_figure(
                self.prob, designs, title="The drive to scale (drag the slider or press turn)"
            ),
            "fig-drive",
        )
        content = (
            "<h3>Design variables (the study's Table 1)</h3>"
            + t1
            + "<h3>The drive</h3>"
            + drawing
            + "<h3>Performance measures (the study's Table 2)</h3>"
            + t2
            + ("<h3>Constraints</h3>" + t3 if t3 else "")
        )
        title = "Design: baseline" + ("" if self.x1 is None else f" and {self.label1}")
        return self.section("design", title, content)

    def motion(self) -> str:
        f = F.motion_figure(
            self.designs(), title=f"Slide motion of station 0, baseline against {self.label1}"
        )
        return self.section(
            "motion", "Slide motion s, v, a, j (the study's Figures 1-3)", self.fig(f, "fig-motion")
        )

    def torque(self) -> str:
        f = F.torque_figure(self.designs(), title="Input torque at constant crank speed")
        return self.section(
            "torque",
            "Crank torque (the study's Figure 4)",
            self.fig(f, "fig-torque"),
            "Torque at the crank, positive in the direction of rotation, with "
            "the inertia of every link, gravity, friction and the process "
            "loads of all stations.",
        )

    def forces(self) -> str:
        f = F.forces_figure(self.designs(), title="Forces and bearing reactions")
        return self.section(
            "forces",
            "Forces and bearing reactions",
            self.fig(f, "fig-forces"),
            "Main-bearing load (all stations), axial rod force and slide "
            "guide force of each station.",
        )

    def loads(self) -> str:
        M = self.torque_capacity()
        designs = [("baseline", self.x0, F.BASE_STYLE)]
        if self.x1 is not None:
            designs.append((self.label1, self.x1, F.OPT_STYLE))
        f = F.allowable_figure(self.prob, designs, M)
        rows = []
        if M:
            for name, x in (("baseline", self.x0), (self.label1, self.x1)):
                if x is None:
                    continue
                p = self.prob.press(x)
                margin = np.atleast_1d(np.real(p.load_margin(M)))
                for k, st in enumerate(F.station_names(p)):
                    rows.append(
                        [
                            name,
                            st,
                            num(margin[k]),
                            "under the curve" if margin[k] >= 1 else "EXCEEDS the curve",
                        ]
                    )
        t = (
            table(
                ["design", "station", "smallest allowable / load [1]", "verdict"],
                rows,
                "data",
                numeric=(2,),
            )
            if rows
            else ""
        )
        intro = (
            "The allowable force M / |ds/dψ| of the drive's torque capacity M rises "
            "toward BDC; every station's load must stay under it where it acts."
        )
        return self.section(
            "loads",
            "Process loads and the allowable force curve",
            self.fig(f, "fig-loads") + t,
            intro,
        )

    def energy(self) -> str:
        mets = [("baseline", self.m0, F.BASE_STYLE)]
        if self.m1 is not None:
            mets.append((self.label1, self.m1, F.OPT_STYLE))
        f = F.energy_figure(mets)
        rows = []
        for key, label in F.ENERGY + (("efficiency", "mechanical efficiency"),):
            unit = "1" if key == "efficiency" else "J"
            row = [label, unit, num(self.m0[key])]
            if self.m1 is not None:
                row += [num(self.m1[key]), pct(self.m1[key], self.m0[key])]
            rows.append(row)
        head = ["quantity", "unit", "baseline"] + (
            [self.label1, "change [%]"] if self.m1 is not None else []
        )
        return self.section(
            "energy",
            "Energy per cycle",
            self.fig(f, "fig-energy") + table(head, rows, "data", numeric=range(2, len(head))),
            "Input work = process work + friction work; the motor work counts "
            "only positive torque (no regeneration); the flywheel energy is the "
            "peak-to-peak of the cumulative integral of T − T_mean.",
        )

    def convergence(self) -> str:
        opt = self.ctx.optimum
        f = F.convergence_figure(field(opt, "history"))
        kkt = field(opt, "kkt")
        timing = field(opt, "timing") or {}
        rows = [
            ["status", str(getattr(field(opt, "status"), "name", field(opt, "status")))],
            ["message", str(field(opt, "message", ""))],
            ["iterations", num(field(opt, "nit"))],
            [
                "function / gradient evaluations",
                f"{num(field(opt, 'nfev'))} / {num(field(opt, 'njev'))}",
            ],
            ["QP back end", str(field(opt, "backend", "—"))],
            ["max constraint violation [1]", num(field(opt, "max_violation"))],
        ]
        if kkt is not None:
            rows.append(
                [
                    "KKT stationarity / feasibility / complementarity [1]",
                    " / ".join(
                        num(field(kkt, k))
                        for k in ("stationarity", "feasibility", "complementarity")
                    ),
                ]
            )
        from pressopt.scp.solver import TIMING_COUNTS

        times = {k: v for k, v in timing.items() if k not in TIMING_COUNTS}
        counts = {k: v for k, v in timing.items() if k in TIMING_COUNTS}
        if times:
            rows.append(["time [s]", ", ".join(f"{k} {num(v, 3)}" for k, v in times.items())])
        if counts:
            rows.append(
                ["counts", ", ".join(f"{k} {num(int(round(float(v))))}" for k, v in counts.items())]
            )
        return self.section(
            "convergence",
            "Solver convergence",
            self.fig(f, "fig-convergence") + table(["", "value"], rows, "kv"),
        )

    # ----- the front
    def _front_points(self) -> tuple[list[dict], int | None, int | None]:
        front = self.ctx.front
        X = np.atleast_2d(np.asarray(field(front, "X"), dtype=float))
        Fv = np.atleast_2d(np.asarray(field(front, "F"), dtype=float))
        names = field(front, "objectives")
        self.objectives = (
            tuple(names)
            if names is not None and len(names) == Fv.shape[1]
            else F.OBJECTIVES[: Fv.shape[1]]
        )
        results = field(front, "results")
        status = field(front, "status")
        kinds = field(front, "kinds")
        points = []
        for i in range(len(Fv)):
            res = results[i] if results is not None and i < len(results) else None
            st = status[i] if status is not None and i < len(status) else field(res, "status")
            st_name = str(getattr(st, "name", st)) if st is not None else "—"
            ok = field(res, "success")
            if ok is None:
                ok = st is None or st_name.lower() in ("converged", "ok", "success", "optimal", "0")
            finite = bool(np.all(np.isfinite(Fv[i])))
            label = f"front point {i}"
            if kinds is not None and i < len(kinds) and kinds[i] == "anchor":
                label += " (anchor)"
            points.append(
                self._point(label, "front", X[i], Fv[i], bool(ok) and finite, st_name, finite)
            )
            if hasattr(front, "target_text"):  # every weight (target) that led to the design
                points[-1]["targets"] = front.target_text(i)
                points[-1]["solves"] = len(front.members[i])
        knee = None
        if hasattr(front, "knee"):
            try:
                k = front.knee()
                knee = None if k is None else int(k)
            except Exception:  # noqa: BLE001  (a front too small for a knee)
                knee = None
        chosen = None
        if self.x1 is not None:
            for i in range(len(X)):
                if np.allclose(X[i], self.x1, rtol=1e-7, atol=1e-12):
                    chosen = i
                    break
            else:
                f1 = np.array([self.m1.get(k, np.nan) for k in self.objectives])
                points.append(
                    self._point(
                        f"chosen design ({self.label1})",
                        "chosen",
                        self.x1,
                        f1,
                        True,
                        str(getattr(field(self.ctx.optimum, "status"), "name", "—")),
                        True,
                    )
                )
                chosen = len(points) - 1
        return points, knee, chosen

    def _point(self, label, kind, x, f, ok, status, finite) -> dict:
        p = {
            "label": label,
            "kind": kind,
            "ok": ok,
            "status": status,
            "finite": finite,
            "objectives": {
                k: (float(v) * F.objective_axis(k)[2] if math.isfinite(v) else None)
                for k, v in zip(self.objectives, f, strict=True)
            },
            "design": {},
            "constraints": [],
            "curves": None,
        }
        try:
            p["design"] = {n: float(v) for n, v in F.design_values(self.prob, x).items()}
            p["constraints"] = [
                r for r in F.constraint_rows(self.prob, x) if r["active"] or r["violated"]
            ]
            c = F.design_curves(self.prob, x, *F.STEP["front"])
            p["curves"] = {k: v for k, v in c.items() if k not in ("stations", "process")}
        except Exception as exc:  # noqa: BLE001  (a failed point is reported, not dropped)
            p["error"] = f"{type(exc).__name__}: {exc}"
        return p

    def pareto(self) -> str:
        front = self.ctx.front
        points, knee, chosen = self._front_points()
        plotted = [i for i, p in enumerate(points) if p["finite"] and p["curves"] is not None]
        ok = [i for i in plotted if points[i]["ok"] and points[i]["kind"] == "front"]
        initial = (
            knee
            if knee is not None
            else (
                chosen if chosen is not None else (ok[0] if ok else (plotted[0] if plotted else 0))
            )
        )
        for p in points:  # the plots read only finite points
            if not p["finite"]:
                p["ok"] = False
        parts = []
        n_front = sum(1 for p in points if p["kind"] == "front")
        solves = getattr(front, "n_solves", n_front)
        info = [
            f"{n_front} distinct points"
            + (
                f" from {solves} solves (a design that several weights reach is one point)"
                if solves != n_front
                else ""
            ),
            f"{len(ok)} verified (solver converged)",
        ]
        if hasattr(front, "hypervolume"):
            try:
                info.append(
                    f"hypervolume {num(float(front.hypervolume()))} (normalised objectives) [1]"
                )
            except Exception:  # noqa: BLE001
                pass
        if knee is not None:
            info.append(f"knee point: front point {knee}")
        if chosen is not None:
            info.append(f"chosen design: {points[chosen]['label']}")
        parts.append('<p class="intro">' + esc("; ".join(info)) + ".</p>")
        vis = [p if p["finite"] else dict(p, ok=False, kind="hidden") for p in points]
        obj = self.objectives
        front_figs = []
        if len(obj) == 3:
            parts.append(
                self.fig(
                    F.pareto_3d_figure(vis, self.free, obj, knee, chosen, initial), "fig-front-3d"
                )
            )
            front_figs.append("fig-front-3d")
        if len(obj) >= 2:
            parts.append(
                self.fig(
                    F.pareto_2d_figure(vis, self.free, obj, knee, chosen, initial), "fig-front-2d"
                )
            )
            front_figs.append("fig-front-2d")
        if ok:
            parts.append(self.fig(F.parallel_figure(vis, self.free, obj), "fig-front-parallel"))
        # the detail view of the selected point
        sel = points[initial]
        sel_c = dict(sel["curves"], stations=self.c0["stations"]) if sel["curves"] else self.c0
        designs = [("baseline", self.c0, F.BASE_STYLE), ("selected point", sel_c, SELECTED_STYLE)]
        detail = (
            '<div class="detail"><h3>Selected point: <span id="front-detail-label">'
            f"{esc(sel['label'])}</span></h3>"
            '<p class="intro">Click a point in the 3-D front or a projection: the tables and '
            "the figures below show that design against the baseline.</p>"
            '<div class="cols"><div>'
            + table(
                ["design variable / objective", "value", "unit"],
                [],
                "data",
                numeric=(1,),
                tbody_id="front-detail-design",
            )
            + "</div><div>"
            + table(
                ["active constraint or bound", "value", "limit", "unit", "slack", "state"],
                [],
                "data",
                numeric=(1, 2, 4),
                tbody_id="front-detail-constraints",
            )
            + "</div></div>"
            + self.fig(
                F.motion_figure(
                    designs, "selected point", "Motion of the selected point", height=560
                ),
                "fig-detail-motion",
            )
            + self.fig(
                F.torque_figure(
                    designs, "selected point", "Crank torque of the selected point", height=360
                ),
                "fig-detail-torque",
            )
            + self.fig(
                F.forces_figure(
                    designs, "selected point", "Forces of the selected point", height=680
                ),
                "fig-detail-forces",
            )
            + "</div>"
        )
        parts.append(detail)
        heads = [F.axis_title(k) for k in obj]
        var_heads = [f"{n} [{u}]" for n, _, u in self.free]
        rows = [
            [p["label"], p["status"]]
            + [num(p["objectives"][k]) for k in obj]
            + [num(p["design"].get(n)) for n, _, _ in self.free]
            for p in points
        ]
        extra = []
        if any("targets" in p for p in points):  # the weights behind each (merged) point
            extra = [front.target_label]
            for r, p in zip(rows, points, strict=True):
                r.append(p.get("targets", ""))
        parts.append(
            "<details><summary>All points of the front (table)</summary>"
            + table(
                ["point", "status", *heads, *var_heads, *extra],
                rows,
                "data",
                numeric=range(2, 2 + len(heads) + len(var_heads)),
            )
            + "</details>"
        )
        bad = [p for p in points if not p["ok"] and p["kind"] == "front"]
        if bad:
            parts.append(
                "<h3>Points the solver did not verify</h3>"
                + table(
                    ["point", "status", *heads, "note"],
                    [
                        [p["label"], p["status"]]
                        + [num(p["objectives"][k]) for k in obj]
                        + [
                            p.get(
                                "error",
                                "kept, not dropped; drawn as a grey x"
                                if p["finite"]
                                else "no objective values: not drawn",
                            )
                        ]
                        for p in bad
                    ],
                    "data",
                    numeric=range(2, 2 + len(obj)),
                )
            )
        self.blob = {
            "stations": self.c0["stations"],
            "variables": [
                {"name": n, "label": lab, "unit": u}
                for n, lab, u in [
                    (v.name, *F.variable_label(v.name, self.prob.base))
                    for v in self.prob.space.variables
                ]
            ],
            "objectives": [
                {"name": k, "label": F.METRICS.get(k, (k,))[0], "unit": F.objective_axis(k)[1]}
                for k in obj
            ],
            "units": {
                "angle": "deg",
                "s": "mm",
                "v": "m/s",
                "a": "m/s^2",
                "j": "m/s^3",
                "torque": "N*m",
                "bearing": "kN",
                "rod": "kN",
                "guide": "kN",
            },
            "points": points,
            "knee": knee,
            "chosen": chosen,
            "initial": initial,
            "front_figures": front_figs,
            "detail_figures": ["fig-detail-motion", "fig-detail-torque", "fig-detail-forces"],
        }
        return self.section(
            "pareto",
            "Pareto front",
            "".join(parts),
            "Each point is a local optimum of the three objectives; hover for "
            "its design. The knee point and the chosen design are marked.",
        )

    # ----- sensitivity
    def sensitivity(self) -> str:
        parts = []
        recs = _records(self.ctx.sensitivity)
        if recs:
            rows, cls = [], []
            for r in recs:
                pred, res = field(r, "predicted"), field(r, "resolved")
                agree = field(r, "agreement")
                if agree is None:
                    try:
                        agree = abs(float(pred) - float(res)) / abs(float(res))
                    except (TypeError, ValueError, ZeroDivisionError):
                        agree = None
                active = field(r, "active")
                if not active or max(abs(_float(pred)), abs(_float(res))) < 1e-10:
                    agree = None  # a difference of two roundings says nothing
                limit = field(r, "display_bound")
                limit = "—" if limit is None else f"{num(limit)} {field(r, 'display_unit', '')}"
                notes = []
                if field(r, "trust_region_bound"):
                    notes.append("trust region binds: not a KKT multiplier")
                if field(r, "kkt") is False:
                    notes.append("not a KKT point: approximate")
                if field(r, "resolved_success") is False:
                    notes.append("re-solve did not converge")
                if field(r, "first_order") == "curved":
                    notes.append("first order not reliable: the curve bends within the move")
                elif field(r, "first_order") == "active-set change":
                    notes.append(
                        "first order not reliable: the active set changes within "
                        "the move (" + ", ".join(field(r, "changes", ())) + ")"
                    )
                name = str(field(r, "name", "—"))
                name = F.CONSTRAINT_LABELS.get(name, (name,))[0].rstrip(" ≥≤")
                slope = field(r, "slope")  # df*/db, one sign convention for every limit
                if slope is None or not math.isfinite(_float(slope)):
                    slope = field(r, "multiplier")
                # an inactive limit's slope and changes of f are zero up to round-off
                f_scale = abs(self.m1["objective"]) if self.m1 is not None else 1.0
                slope, pred, res = (
                    slope if active else _zero(slope, 1.0),
                    _zero(pred, f_scale),
                    _zero(res, f_scale),
                )
                rows.append(
                    [
                        name,
                        limit.strip(),
                        num(active),
                        num(slope),
                        num(pred),
                        num(res),
                        "—" if agree is None else f"{100 * float(agree):.2f}",
                        "; ".join(notes) or "—",
                        str(field(r, "sentence", "") or ""),
                    ]
                )
                cls.append("active" if active else "")
            parts.append(
                "<h3>Constraints and bounds: multipliers</h3>"
                + table(
                    [
                        "constraint",
                        "limit [unit]",
                        "active",
                        "slope df*/db [f per SI unit of the limit]",
                        "predicted Δf [1]",
                        "re-solved Δf [1]",
                        "difference [%]",
                        "flags",
                        "meaning",
                    ],
                    rows,
                    "data",
                    numeric=(3, 4, 5, 6),
                    row_cls=cls,
                )
            )
        pars = _records(self.ctx.parameters)
        if pars:
            parts.append("<h3>Model parameters: post-optimal sensitivity</h3>")
            parts.append(self.fig(F.parameter_figure(pars), "fig-parameters"))
            rows = []
            for r in pars:
                agree = field(r, "agreement")
                unit, k = DISPLAY_OF_SI.get(
                    str(field(r, "unit", "") or "1"), (str(field(r, "unit", "") or "1"), 1.0)
                )
                der, res = _float(field(r, "derivative")), _float(field(r, "resolved"))
                if max(abs(der), abs(res)) < 1e-10:
                    agree = None
                rows.append(
                    [
                        str(field(r, "name")),
                        unit,
                        num(_float(field(r, "value")) * k),
                        num(der / k),
                        num(field(r, "elasticity")),
                        num(None if field(r, "resolved") is None else res / k),
                        "—" if agree is None else f"{100 * float(agree):.2f}",
                    ]
                )
            parts.append(
                table(
                    [
                        "parameter",
                        "unit",
                        "value [unit]",
                        "df*/dp [f per unit]",
                        "elasticity [1]",
                        "re-solved df*/dp [f per unit]",
                        "difference [%]",
                    ],
                    rows,
                    "data",
                    numeric=(2, 3, 4, 5, 6),
                )
            )
        el = _elasticity_matrices(self.ctx.elasticities)
        if el:
            parts.append("<h3>Local influence of the design variables (elasticities)</h3>")
        for k, (label, variables, metrics, Z) in enumerate(el):
            title = "Elasticities (x / m) ∂m/∂x" + (f" at the {label}" if label else "")
            parts.append(
                self.fig(F.elasticity_figure(Z, variables, metrics, title), f"fig-elasticity-{k}")
            )
        scr = _records(self.ctx.screening)
        if scr:
            top: dict[str, float] = {}  # each metric's largest mu*: the scale of its round-off
            for r in scr:
                m = str(field(r, "metric"))
                top[m] = max(top.get(m, 0.0), abs(_float(field(r, "mu_star"))))
            parts.append("<h3>Global screening (Morris)</h3>")
            parts.append(self.fig(F.screening_figure(scr), "fig-screening"))
            parts.append(
                table(
                    [
                        "metric",
                        "variable",
                        "μ* [metric unit per variable range]",
                        "σ [metric unit per variable range]",
                    ],
                    [
                        [
                            str(field(r, "metric")),
                            str(field(r, "variable")),
                            num(_zero(field(r, "mu_star"), top[str(field(r, "metric"))])),
                            num(_zero(field(r, "sigma"), top[str(field(r, "metric"))])),
                        ]
                        for r in scr
                    ],
                    "data",
                    numeric=(2, 3),
                )
            )
        return self.section(
            "sensitivity",
            "Sensitivity",
            "".join(parts),
            "Multipliers: the change of the optimal objective per unit change of "
            "a limit, checked by re-solving with the limit moved. Parameters: "
            "df*/dp by the envelope theorem. Elasticities: percent change of a "
            "metric per percent change of a variable. Morris screening: global "
            "influence over the design space.",
        )

    def paper(self) -> str:
        rows, cls = [], []
        for r in self.ctx.paper_figures:
            paper, comp = field(r, "paper"), field(r, "computed")
            has = isinstance(r, Mapping) and "reproduced" in r or hasattr(r, "reproduced")
            verdict = field(r, "reproduced")
            if not has:
                try:
                    verdict = abs(float(comp) - float(paper)) <= 0.02 * abs(float(paper))
                except (TypeError, ValueError):
                    verdict = None
            rows.append(
                [
                    str(field(r, "quantity", "")),
                    _as_reported(paper),
                    num(comp),
                    str(field(r, "unit", "") or "1"),
                    "—" if verdict is None else ("yes" if verdict else "no"),
                    str(field(r, "note", "") or ""),
                ]
            )
            cls.append("notrepro" if verdict is False else "")
        t = table(
            ["quantity", "paper", "computed", "unit", "reproduced (2 %)", "why"],
            rows,
            "data",
            numeric=(1, 2),
            row_cls=cls,
        )
        return self.section(
            "paper",
            "The source study's figures beside the computed ones",
            t,
            "The source study states its designs but several of its figures "
            "do not follow from them (its Eq. (2) lacks a square root, Eq. (3) "
            "is garbled, Eq. (4) is no energy, Tables 1 and 2 contradict the "
            "stated designs). Each row says whether pressopt reproduces the "
            "figure and why not.",
        )

    def validation(self) -> str:
        """The baseline against a bench recording (pressopt.validation)."""
        from ..validation.summary import PARAMETER_DISPLAY, SPECTRUM_DISPLAY
        from .validation import figure_list

        res = self.ctx.validation
        intro = (
            "The baseline drive against a bench recording: the crank motion recovered "
            "from the recording, each signal resampled to crank angle and compared cycle "
            "by cycle with the model at the measured speed, the harmonics and the "
            "spectrum, and the parameters calibrated by least squares with 95 % "
            "confidence intervals. Deviations are in % of the model's peak."
        )
        if "error" in res:
            return self.section(
                "validation",
                "Validation against measurements",
                f'<p class="error">The recording could not be used: {esc(res["error"])}</p>',
                intro,
            )
        rec, m = res["recording"], res["motion"]
        parts = []
        chans = ", ".join(f"{k} [{u}]" if u else k for k, u in rec["channels"].items())
        fl = m["speed_fluctuation"]
        rows = [
            ["recording", Path(rec["path"]).name, ""],
            ["samples", num(rec["samples"]), ""],
            ["sampling rate", num(rec["fs"]), "Hz"],
            ["duration", num(rec["duration"]), "s"],
            ["channels", chans, ""],
            ["crank motion from", m["source"], ""],
            ["complete cycles", num(m["cycles"]), ""],
            [
                "mean crank speed (model)",
                f"{num(m['mean_speed_rpm'])} ({num(m['model_speed_rpm'])})",
                "rpm",
            ],
            [
                "speed fluctuation (w_max − w_min) / w_mean",
                num(float(np.mean(fl)) if fl else None),
                "1",
            ],
            ["phase offset recording to model", num(m["offset_deg"]), "deg"],
        ]
        if m.get("sensor_gain") is not None:
            rows += [
                ["potentiometer gain (motion fit)", num(m["sensor_gain"]), "1"],
                ["potentiometer zero (motion fit)", num(m["sensor_zero_mm"]), "mm"],
            ]
        parts.append(
            "<h3>Recording and crank motion</h3>"
            + table(["", "value", "unit"], rows, "kv", numeric=(1,))
        )
        if res.get("notes"):  # lost samples re-timed, a calibration not done, ...
            parts.append("<ul>" + "".join(f"<li>{esc(n)}</li>" for n in res["notes"]) + "</ul>")
        crow = []
        for k, c in res["comparison"].items():
            crow.append(
                [
                    k,
                    num(c["cycles"]),
                    num(c["rms_pct"], 3),
                    num(c["peak_pct"], 3),
                    num(c["mean_rms_pct"], 3),
                    num(c["worst_angle_deg"], 3),
                    num(c["scatter_pct"], 3),
                ]
            )
        parts.append(
            "<h3>Deviation from the model</h3>"
            + table(
                [
                    "signal",
                    "cycles",
                    "RMS per cycle [%]",
                    "peak per cycle [%]",
                    "mean cycle RMS [%]",
                    "largest at [deg]",
                    "cycle-to-cycle scatter [%]",
                ],
                crow,
                "data",
                numeric=(1, 2, 3, 4, 5, 6),
            )
        )
        sp = res.get("spectrum")
        if sp:
            ch = sp.get("channel", "acceleration")
            u, k = SPECTRUM_DISPLAY[ch]
            u = u.replace("^2", "²")
            srow = [
                [str(o), num(k * a), num(k * b), pct(a, b)]
                for o, a, b in zip(
                    sp["orders"][:6], sp["measured"][:6], sp["model"][:6], strict=True
                )
            ]
            parts.append(
                f"<h3>Harmonics and spectrum of the {esc(ch)}</h3>"
                + table(
                    ["crank order", f"measured [{u}]", f"model [{u}]", "difference [%]"],
                    srow,
                    "data",
                    numeric=(1, 2, 3),
                )
                + f"<p>Crank frequency {num(sp['crank_frequency_hz'])} Hz; the model's "
                f"harmonics end at {num(sp['model_harmonics_end_hz'])} Hz; largest residual "
                f"peak above them at <b>{num(sp['residual_peak_hz'])} Hz</b> (residual RMS "
                f"{num(k * sp['residual_rms'])} {u}): vibration the rigid model does not "
                f"contain.</p>"
            )
        cal = {k: v for k, v in (res.get("calibration") or {}).items() if not k.startswith("_")}
        if cal:
            krow = []
            for k, v in cal.items():
                label, unit, f = PARAMETER_DISPLAY[k]
                ci = v.get("ci95")
                study = v.get("study")
                krow.append(
                    [
                        label,
                        unit,
                        num(f * v["value"], 6),
                        "—" if v.get("stderr") is None else num(f * v["stderr"], 2),
                        "—" if not ci else f"{num(f * ci[0], 6)} … {num(f * ci[1], 6)}",
                        "—" if study is None else num(f * study, 6),
                        "given" if not v.get("fitted", True) else v.get("derived", "fitted"),
                    ]
                )
            parts.append(
                "<h3>Calibrated parameters</h3>"
                + table(
                    [
                        "parameter",
                        "unit",
                        "estimate",
                        "standard error",
                        "95 % interval",
                        "study value",
                        "",
                    ],
                    krow,
                    "data",
                    numeric=(2, 3, 4, 5),
                )
            )
        for key, fig, caption in figure_list(res):
            parts.append(self.fig(fig, f"fig-validation-{key}", caption))
        parts.append(
            "<h3>The source study's claim of deviations below 5 %</h3><ul>"
            + "".join(f"<li>{esc(n)}</li>" for n in res.get("claim", []))
            + "</ul>"
        )
        return self.section("validation", "Validation against measurements", "".join(parts), intro)

    def provenance(self) -> str:
        ctx = self.ctx
        rows = [
            ["pressopt version", ctx.version],
            ["study", ctx.study_name],
            ["study file SHA-256", ctx.study_hash],
            [
                "crank-angle grid of the curves",
                "every {:g} deg, every {:g} deg where the dies "
                "work (front points: {:g} and {:g} deg)".format(
                    *F.STEP["figure"], *F.STEP["front"]
                ),
            ],
        ]
        text = ""
        if ctx.study_text:
            text = (
                "<details><summary>Study file</summary><pre>"
                + esc(ctx.study_text)
                + "</pre></details>"
            )
        return self.section("provenance", "Provenance", table(["", "value"], rows, "kv") + text)

    def scripts(self) -> str:
        if self.blob is None:
            return ""
        blob = json_for_script(_clean(self.blob))
        return (
            f'<script type="application/json" id="{FRONT_BLOB_ID}">{blob}</script>\n'
            f"<script>{FRONT_JS}</script>"
        )


#: SI unit of a record -> (display unit, factor from SI)
DISPLAY_OF_SI = {
    "m": ("mm", 1e3),
    "rad/s": ("rpm", 30 / math.pi),
    "rad": ("deg", 180 / math.pi),
    "N": ("kN", 1e-3),
    "N*m": ("N·m", 1.0),
    "N m": ("N·m", 1.0),
}


def _float(v: Any) -> float:
    """``float(v)``, 0 for None or text (for magnitude tests only)."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return 0.0


def _zero(v: Any, scale: float) -> Any:
    """``v``, or 0 when it is zero up to round-off: below 1e-12 of ``scale`` (None stays)."""
    if v is None or isinstance(v, str):
        return v
    return 0.0 if abs(_float(v)) <= 1e-12 * abs(scale) else v


def _as_reported(v: Any) -> str:
    """A figure as the source reports it: no padding zeros."""
    if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
        return f"{v:g}".replace("-", "−")
    return num(v)


def _records(obj: Any) -> list:
    if obj is None:
        return []
    recs = field(obj, "records") if not isinstance(obj, list | tuple) else obj
    return list(recs if recs is not None else obj)


def _elasticity_matrices(
    obj: Any, label: str = ""
) -> list[tuple[str, list[str], list[str], Array]]:
    """Normalise the accepted elasticity forms to ``(label, variables, metrics, Z)``.

    Accepted: ``{metric: {variable: value}}``; ``{label: {metric: {variable: value}}}``;
    ``{label: [records]}``; records ``metric, elasticity: {variable: value}`` (as
    :class:`pressopt.analysis.sensitivity.Elasticity`) or ``variable, metric, value`` with an
    optional ``at`` label.
    """
    if obj is None:
        return []
    if isinstance(obj, Mapping):
        vals = list(obj.values())
        if vals and all(isinstance(v, list | tuple) for v in vals):
            return [m for k, v in obj.items() for m in _elasticity_matrices(v, str(k))]
        if vals and all(
            isinstance(v, Mapping) and v and all(isinstance(w, Mapping) for w in v.values())
            for v in vals
        ):
            return [m for k, v in obj.items() for m in _elasticity_matrices(v, str(k))]
        metrics = [str(m) for m in obj]
        variables = list(dict.fromkeys(str(v) for row in obj.values() for v in row))
        Z = np.array([[float(row.get(v, np.nan)) for v in variables] for row in obj.values()])
        return [(label, variables, metrics, Z)] if metrics else []
    groups: dict[str, dict[str, dict[str, float]]] = {}
    for r in _records(obj):
        at = str(
            next(
                (field(r, k) for k in ("at", "point", "where", "label") if field(r, k) is not None),
                label,
            )
        )
        row = groups.setdefault(at, {}).setdefault(str(field(r, "metric")), {})
        el = field(r, "elasticity")
        if isinstance(el, Mapping):  # one record per metric
            row.update({str(k): float(v) for k, v in el.items()})
        else:
            val = field(r, "value", el)
            row[str(field(r, "variable"))] = float(np.nan if val is None else val)
    return [m for at, g in groups.items() for m in _elasticity_matrices(g, at)]


CSS = """
:root { --ink:#212529; --muted:#5c636a; --line:#dee2e6; --accent:#1f5fa8; }
* { box-sizing: border-box; }
body { margin: 0; font-family: Helvetica, Arial, sans-serif; color: var(--ink);
  background: #f8f9fa; line-height: 1.45; }
header, nav, main, footer { max-width: 1280px; margin: 0 auto; padding: 0 24px; }
header { padding-top: 20px; }
h1 { font-size: 24px; margin: 8px 0; }
h2 { font-size: 20px; border-bottom: 2px solid var(--accent); padding-bottom: 4px; }
h3 { font-size: 16px; margin: 18px 0 6px; }
.meta { color: var(--muted); margin: 2px 0; font-size: 13px; }
nav ol { display: flex; flex-wrap: wrap; gap: 4px 18px; padding: 8px 0; margin: 8px 0;
  font-size: 14px; list-style: none; counter-reset: toc; }
nav li { counter-increment: toc; }
nav li::before { content: counter(toc) ". "; color: var(--muted); }
nav a { color: var(--accent); text-decoration: none; }
section { background: white; border: 1px solid var(--line); border-radius: 6px;
  padding: 4px 20px 16px; margin: 16px 0; }
.intro { color: var(--muted); font-size: 14px; }
.lead { font-size: 16px; margin: 12px 0 4px; }
table { border-collapse: collapse; margin: 8px 0 12px; font-size: 13px; }
th, td { border-bottom: 1px solid var(--line); padding: 4px 10px; text-align: left;
  vertical-align: top; }
th { background: #f1f3f5; font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
tr.active td { background: #fff4e6; }
tr.violated td, tr.notrepro td:nth-child(5) { background: #ffe3e3; }
figure.plot { margin: 8px 0 16px; }
figcaption { color: var(--muted); font-size: 13px; }
.cols { display: flex; flex-wrap: wrap; gap: 24px; }
.detail { border-top: 1px dashed var(--line); margin-top: 12px; }
details { margin: 8px 0; }
summary { cursor: pointer; color: var(--accent); font-size: 14px; }
pre { background: #f1f3f5; padding: 10px; overflow-x: auto; font-size: 12px; }
code { font-size: 12px; }
footer { color: var(--muted); font-size: 12px; padding-bottom: 24px; }
"""

FRONT_JS = r"""
(function () {
  "use strict";
  var node = document.getElementById("pressopt-front-data");
  if (!node) { return; }
  function decode(v) {  // base64 float32 arrays (the curves) to Float32Array
    if (Array.isArray(v)) { return v.map(decode); }
    if (v === null || typeof v !== "object") { return v; }
    if (v.dtype === "f4" && typeof v.bdata === "string") {
      var b = atob(v.bdata), u = new Uint8Array(b.length);
      for (var i = 0; i < b.length; i++) { u[i] = b.charCodeAt(i); }
      return new Float32Array(u.buffer);
    }
    Object.keys(v).forEach(function (k) { v[k] = decode(v[k]); });
    return v;
  }
  var blob = decode(JSON.parse(node.textContent));
  function pick(curves, key) {
    var parts = key.split(":");
    var v = curves[parts[0]];
    return parts.length > 1 ? v[Number(parts[1])] : v;
  }
  function fmt(v) {
    if (v === null || v === undefined) { return "\u2014"; }
    if (typeof v !== "number") { return String(v); }
    var a = Math.abs(v);
    if (a !== 0 && (a >= 1e6 || a < 1e-3)) { return v.toExponential(3); }
    return String(Number(v.toPrecision(4)));
  }
  function row(body, cells, cls) {
    var tr = document.createElement("tr");
    if (cls) { tr.className = cls; }
    cells.forEach(function (c, k) {
      var td = document.createElement("td");
      td.textContent = c[0];
      if (c[1]) { td.className = "num"; }
      tr.appendChild(td);
    });
    body.appendChild(tr);
  }
  function fillTables(p) {
    var body = document.getElementById("front-detail-design");
    var cons = document.getElementById("front-detail-constraints");
    var label = document.getElementById("front-detail-label");
    if (!body || !cons || !p) { return; }
    body.textContent = "";
    blob.variables.forEach(function (v) {
      row(body, [[v.label], [fmt(p.design[v.name]), true], [v.unit]]);
    });
    blob.objectives.forEach(function (o) {
      row(body, [[o.label], [fmt(p.objectives[o.name]), true], [o.unit]]);
    });
    cons.textContent = "";
    if (!p.constraints.length) {
      row(cons, [["no constraint or bound is active"], [""], [""], [""], [""], [""]]);
    }
    p.constraints.forEach(function (c) {
      row(cons, [[c.name], [fmt(c.value), true], [fmt(c.bound), true], [c.unit],
                 [fmt(c.slack), true], [c.violated ? "violated" : "active"]],
          c.violated ? "violated" : "active");
    });
    label.textContent = p.label + " (" + p.status + ")";
  }
  function select(i) {
    var p = blob.points[i];
    if (!p || !p.curves) { return false; }
    blob.detail_figures.forEach(function (id) {
      var gd = document.getElementById(id);
      if (!gd || !gd.data) { return; }
      var data = gd.data.map(function (t) {
        if (typeof t.meta === "string" && t.meta.indexOf("sel:") === 0) {
          var c = Object.assign({}, t);
          c.x = p.curves.angle;
          c.y = pick(p.curves, t.meta.slice(4));
          return c;
        }
        return t;
      });
      Plotly.react(gd, data, gd.layout);
    });
    blob.front_figures.forEach(function (id) {
      var gd = document.getElementById(id);
      if (!gd || !gd.data) { return; }
      var o = p.objectives, todo = [];
      gd.data.forEach(function (t, k) {
        if (typeof t.meta === "string" && t.meta.indexOf("selected3d:") === 0) {
          var k3 = t.meta.split(":");
          todo.push([{x: [[o[k3[1]]]], y: [[o[k3[2]]]], z: [[o[k3[3]]]]}, k]);
        } else if (typeof t.meta === "string" && t.meta.indexOf("selected:") === 0) {
          var ks = t.meta.split(":");
          todo.push([{x: [[o[ks[1]]]], y: [[o[ks[2]]]]}, k]);
        }
      });
      todo.forEach(function (u) { Plotly.restyle(gd, u[0], [u[1]]); });
    });
    fillTables(p);
    document.body.setAttribute("data-selected-point", String(i));
    return true;
  }
  function init() {
    blob.front_figures.forEach(function (id) {
      var gd = document.getElementById(id);
      if (!gd || !gd.on) { return; }
      gd.on("plotly_click", function (ev) {
        if (!ev || !ev.points || !ev.points.length) { return; }
        var cd = ev.points[0].customdata;
        var i = Array.isArray(cd) ? cd[0] : cd;
        if (typeof i === "number") { select(i); }
      });
    });
    fillTables(blob.points[blob.initial]);
    document.body.setAttribute("data-selected-point", String(blob.initial));
  }
  window.pressoptSelect = select;
  if (document.readyState === "complete") { init(); }
  else { window.addEventListener("load", init); }
})();
"""
