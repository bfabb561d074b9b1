"""The report's constraint-explorer sections: price curves and what-if sliders; maps.

One figure per explored limit (``f*(b)`` over the limit, the optimum, the active-set
changes as labelled dashed lines, the infeasibility boundary), and one slider per limit
that scrubs along its curve. Moving a slider shows that point everywhere at once, from
numbers precomputed into the page (``<script type="application/json"
id="pressopt-explore-data">``): the marker on its curve, the design table (free
variables and the main measures, beside the optimum), the drive drawn to scale and the
slide's motion over the cycle. Nothing is fetched: the page works from a file on disk.
"""

from __future__ import annotations

import math

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from . import figures as F

__all__ = ["EXPLORE_BLOB_ID", "explore_section", "explore_data", "map_figure", "maps_section"]

EXPLORE_BLOB_ID = "pressopt-explore-data"
MOTION_STEP = 3.0  # deg: the crank-angle grid of the precomputed motion curves
DRIVE_ANGLES = (0.0, 90.0)  # deg: the drive is drawn at TDC and a quarter turn after
TABLE_METRICS = (
    "objective",
    "delta_a",
    "delta_v",
    "p_loss",
    "stroke",
    "peak_torque",
    "peak_bearing_force",
    "efficiency",
)
SIG = 6  # significant digits of the numbers in the page


def _r(v, sig: int = SIG):
    if v is None:
        return None
    v = float(v)
    if not math.isfinite(v):
        return None
    return float(f"{v:.{sig}g}")


def _motion(problem, x) -> dict:
    p = problem.press(np.asarray(x, dtype=float))
    th = np.radians(np.arange(0.0, 360.0 + MOTION_STEP / 2, MOTION_STEP))
    kin = p.kinematics(th)
    return {
        "s": [_r(v, 5) for v in np.real(kin.s) * 1e3],
        "v": [_r(v, 5) for v in np.real(kin.v)],
        "a": [_r(v, 5) for v in np.real(kin.a)],
    }


def _drive(problem, x) -> dict:
    """Polylines of the links at :data:`DRIVE_ANGLES` [mm] (``None`` separates them)."""
    p = problem.press(np.asarray(x, dtype=float))
    sk = p.skeleton(np.radians(np.array(DRIVE_ANGLES)))
    xs, ys = [], []
    for i in range(len(DRIVE_ANGLES)):
        for pts in sk["links"].values():
            xs += [_r(v, 5) for v in pts[0, :, i] * 1e3] + [None]
            ys += [_r(v, 5) for v in pts[1, :, i] * 1e3] + [None]
    return {
        "x": xs,
        "y": ys,
        "slide_x": [_r(v, 5) for v in sk["slide"][0] * 1e3],
        "slide_y": [_r(v, 5) for v in sk["slide"][1] * 1e3],
    }


def _design(problem, x, metrics: dict) -> list:
    """The table's values of one design: free variables, then measures (display units)."""
    out = [_r(v.display(xi)) for v, xi in zip(problem.space.free, x, strict=True)]
    for m in TABLE_METRICS:
        k = F.METRICS.get(m, (m, "1", 1.0))[2]
        out.append(_r(metrics[m] * k) if m in metrics else None)
    return out


def explore_data(problem, curves) -> dict:
    """What the sliders show, precomputed: per curve and point the limit's value, f*, the
    slope, the active set, the design table's values, the motion and the drive."""
    from pressopt.units import UNITS

    rows = [(*F.variable_label(v.name, problem.base),) for v in problem.space.free]
    rows += [(F.METRICS.get(m, (m, "1"))[0], F.METRICS.get(m, (m, "1"))[1]) for m in TABLE_METRICS]
    out = {
        "rows": [{"label": a, "unit": b} for a, b in rows],
        "curves": [],
        "angles": list(np.arange(0.0, 360.0 + MOTION_STEP / 2, MOTION_STEP)),
    }
    opt = None
    for item in curves:
        curve = item[0] if isinstance(item, tuple | list) else item
        lim = curve.limit
        k = UNITS[lim.unit][0]
        pts = []
        for p in curve.points:
            if not (p.success or p.kind == "boundary") or not np.all(np.isfinite(p.x)):
                continue
            met = p.metrics or _metrics(problem, p.x)
            pts.append(
                {
                    "b": _r(p.bound / k),
                    "f": _r(p.fun, 8),
                    "slope": _r(p.slope * k) if np.isfinite(p.slope) else None,
                    "kind": p.kind,
                    "active": list(p.active),
                    "design": _design(problem, p.x, met),
                    "motion": _motion(problem, p.x),
                    "drive": _drive(problem, p.x),
                }
            )
            if p.kind == "optimum" and opt is None:
                opt = {
                    "design": pts[-1]["design"],
                    "motion": pts[-1]["motion"],
                    "drive": pts[-1]["drive"],
                }
        start = next((i for i, q in enumerate(pts) if q["kind"] == "optimum"), 0)
        out["curves"].append(
            {"limit": lim.name, "label": lim.label, "unit": lim.unit, "start": start, "points": pts}
        )
    out["optimum"] = opt
    return out


def _metrics(problem, x) -> dict:
    try:
        return problem.metrics(np.asarray(x, dtype=float))
    except Exception:  # noqa: BLE001 - a design the model cannot evaluate shows dashes
        return {}


def curve_figure(curve, data: dict, height: int = 380) -> go.Figure:
    """``f*(b)`` and the slope ``df*/db`` of one limit; the marker of the slider is trace 2."""
    from pressopt.units import UNITS

    lim = curve.limit
    k = UNITS[lim.unit][0]
    pts = data["points"]
    b = [p["b"] for p in pts]
    fig = make_subplots(
        rows=2, cols=1, shared_xaxes=True, row_heights=[0.68, 0.32], vertical_spacing=0.06
    )
    fig.add_trace(
        go.Scatter(
            x=b,
            y=[p["f"] for p in pts],
            mode="lines+markers",
            name="f*(b), optimum with the limit at b",
            line={"color": F.OPT_STYLE["color"], "width": 2.5},
            hovertemplate="%{x:.5g} " + lim.unit + ": f* = %{y:.6g}<extra></extra>",
        ),
        row=1,
        col=1,
    )
    o = next((p for p in pts if p["kind"] == "optimum"), None)
    fig.add_trace(
        go.Scatter(
            x=[o["b"]] if o else [],
            y=[o["f"]] if o else [],
            mode="markers",
            name="the study's optimum",
            marker={"symbol": "star", "size": 14, "color": F.KNEE_COLOR},
        ),
        row=1,
        col=1,
    )
    s = pts[data["start"]] if pts else None
    fig.add_trace(
        go.Scatter(
            x=[s["b"]] if s else [],
            y=[s["f"]] if s else [],
            mode="markers",
            name="slider",
            marker={"size": 13, "color": F.SELECTED_COLOR, "line": {"width": 2, "color": "#333"}},
        ),
        row=1,
        col=1,
    )
    fig.add_trace(
        go.Scatter(
            x=b,
            y=[p["slope"] for p in pts],
            mode="lines+markers",
            name="slope df*/db (multiplier)",
            line={"color": "#2b8a3e", "width": 2},
            hovertemplate="%{x:.5g} "
            + lim.unit
            + ": df*/db = %{y:.4g} per "
            + lim.unit
            + "<extra></extra>",
        ),
        row=2,
        col=1,
    )
    bnd = next((p for p in pts if p["kind"] == "boundary"), None)
    if bnd is not None:
        fig.add_trace(
            go.Scatter(
                x=[bnd["b"]],
                y=[bnd["f"]],
                mode="markers+text",
                name="boundary: infeasible beyond",
                text=["infeasible beyond"],
                textposition="top left",
                marker={"symbol": "x", "size": 13, "color": "#c92a2a"},
            ),
            row=1,
            col=1,
        )
    for c in curve.changes:
        fig.add_vline(x=c.at / k, line={"dash": "dash", "color": "#868e96", "width": 1})
        fig.add_annotation(
            x=c.at / k,
            y=1.0,
            yref="paper",
            text=_short(c.text),
            showarrow=False,
            textangle=-90,
            xanchor="right",
            yanchor="top",
            font={"size": 10, "color": "#495057"},
        )
    unit = "" if lim.unit == "1" else f" [{lim.unit}]"
    fig.update_xaxes(title_text=f"{lim.label}{unit}", row=2, col=1)
    fig.update_yaxes(title_text="f* [1]", row=1, col=1)
    fig.update_yaxes(title_text=f"df*/db [per {lim.unit}]", row=2, col=1)
    return F._layout(fig, height, f"Price curve of the {lim.label}")


def _short(text: str, n: int = 60) -> str:
    return text if len(text) <= n else text[: n - 1] + "…"


def motion_figure(data: dict, height: int = 520) -> go.Figure:
    """Slide displacement, speed and acceleration of the optimum and the slider's point."""
    fig = make_subplots(rows=3, cols=1, shared_xaxes=True, vertical_spacing=0.05)
    ang = data["angles"]
    opt = data["optimum"]
    for row, key, unit in ((1, "s", "s [mm]"), (2, "v", "v [m/s]"), (3, "a", "a [m/s²]")):
        fig.add_trace(
            go.Scatter(
                x=ang,
                y=opt["motion"][key] if opt else [],
                mode="lines",
                name="optimum",
                line=F.OPT_STYLE,
                showlegend=row == 1,
                legendgroup="opt",
            ),
            row=row,
            col=1,
        )
        fig.add_trace(
            go.Scatter(
                x=ang,
                y=opt["motion"][key] if opt else [],
                mode="lines",
                name="slider's design",
                line={"color": F.SELECTED_COLOR, "width": 2.5},
                showlegend=row == 1,
                legendgroup="sel",
            ),
            row=row,
            col=1,
        )
        fig.update_yaxes(title_text=unit, row=row, col=1)
    fig.update_xaxes(
        title_text="crank angle from TDC [deg]", row=3, col=1, tickvals=list(range(0, 361, 60))
    )
    return F._layout(fig, height, "Slide motion: the slider's design against the optimum")


def drive_figure(data: dict, height: int = 460) -> go.Figure:
    """The drive to scale at TDC and a quarter turn: the optimum and the slider's design."""
    fig = go.Figure()
    opt = data["optimum"] or {"drive": {"x": [], "y": [], "slide_x": [], "slide_y": []}}
    d = opt["drive"]
    for name, style in (
        ("optimum", {"color": F.OPT_STYLE["color"], "width": 3, "dash": "dash"}),
        ("slider's design", {"color": F.SELECTED_COLOR, "width": 4}),
    ):
        fig.add_trace(
            go.Scatter(
                x=d["x"],
                y=d["y"],
                mode="lines+markers",
                name=name,
                line=style,
                marker={"size": 7, "color": style["color"]},
                hoverinfo="skip",
            )
        )
    for name, color in (("optimum slide", F.OPT_STYLE["color"]), ("slide", F.SELECTED_COLOR)):
        fig.add_trace(
            go.Scatter(
                x=d["slide_x"],
                y=d["slide_y"],
                mode="markers",
                name=name,
                showlegend=False,
                hoverinfo="skip",
                marker={"symbol": "square", "size": 16, "color": color, "opacity": 0.5},
            )
        )
    fig.add_trace(
        go.Scatter(
            x=[0],
            y=[0],
            mode="markers",
            showlegend=False,
            marker={"symbol": "triangle-up", "size": 14, "color": "#333"},
            hovertemplate="crank pivot O<extra></extra>",
        )
    )
    fig.update_xaxes(title_text="x [mm]", scaleanchor="y", scaleratio=1)
    fig.update_yaxes(title_text="y [mm]")
    angles = " and ".join(f"{a:g}" for a in DRIVE_ANGLES)
    return F._layout(fig, height, f"The drive at {angles} deg from TDC")


def _table(data: dict) -> str:
    from .html import esc

    opt = (data["optimum"] or {}).get("design") or [None] * len(data["rows"])
    body = []
    for i, (row, v) in enumerate(zip(data["rows"], opt, strict=True)):
        body.append(
            f"<tr><td>{esc(row['label'])}</td><td>{esc(row['unit'])}</td>"
            f'<td class="num">{"—" if v is None else f"{v:.6g}"}</td>'
            f'<td class="num" id="explore-sel-{i}">'
            f"{'—' if v is None else f'{v:.6g}'}</td></tr>"
        )
    return (
        '<table class="data" id="explore-design"><thead><tr><th>quantity</th>'
        "<th>unit</th><th>optimum</th><th>slider's design</th></tr></thead><tbody>"
        + "".join(body)
        + "</tbody></table>"
    )


JS = r"""
(function(){
var D=JSON.parse(document.getElementById('pressopt-explore-data').textContent);
function fmt(v){return v===null||v===undefined?'\u2014':Number(v.toPrecision(6)).toString();}
function show(c,i){
  var cur=D.curves[c],p=cur.points[i];
  Plotly.restyle('fig-explore-curve-'+c,{x:[[p.b]],y:[[p.f]]},[2]);
  for(var r=0;r<p.design.length;r++){
    var td=document.getElementById('explore-sel-'+r); if(td){td.textContent=fmt(p.design[r]);}}
  Plotly.restyle('fig-explore-motion',{y:[p.motion.s,p.motion.v,p.motion.a]},[1,3,5]);
  Plotly.restyle('fig-explore-drive',{x:[p.drive.x,p.drive.slide_x],
                                      y:[p.drive.y,p.drive.slide_y]},[1,3]);
  var u=cur.unit==='1'?'':' '+cur.unit;
  document.getElementById('explore-value-'+c).textContent=
    cur.label+' = '+fmt(p.b)+u+': f* = '+fmt(p.f)+(p.slope===null?'':', df*/db = '+
    fmt(p.slope)+' per '+cur.unit)+(p.kind==='boundary'?' (the boundary: infeasible beyond)':
    '')+'; active: '+(p.active.join(', ')||'none');
  document.body.setAttribute('data-explore-selected',c+':'+i);
}
D.curves.forEach(function(cur,c){
  var s=document.getElementById('explore-slider-'+c);
  s.addEventListener('input',function(){show(c,parseInt(s.value,10));});
});
if(D.curves.length){show(0,D.curves[0].start);}
})();
"""


def explore_section(page) -> str:
    """The section's HTML (figures through the page's registry, the data, the script)."""
    from .html import esc, json_for_script

    ctx = page.ctx
    data = explore_data(page.prob, ctx.explore)
    if not data["curves"]:
        return ""
    parts = []
    for c, (item, cd) in enumerate(zip(ctx.explore, data["curves"], strict=True)):
        curve = item[0] if isinstance(item, tuple | list) else item
        summary = item[1] if isinstance(item, tuple | list) and len(item) > 1 else None
        n = len(cd["points"])
        parts.append(f"<h3>{esc(curve.limit.label[0].upper() + curve.limit.label[1:])}</h3>")
        parts.append(page.fig(curve_figure(curve, cd), f"fig-explore-curve-{c}"))
        parts.append(
            f'<p><label for="explore-slider-{c}">what if: move the '
            f"{esc(curve.limit.label)} along its curve</label><br>"
            f'<input type="range" id="explore-slider-{c}" class="explore-slider" '
            f'min="0" max="{n - 1}" step="1" value="{cd["start"]}" '
            f'style="width:100%"></p><p class="meta" id="explore-value-{c}"></p>'
        )
        notes = [
            esc(ch.text) + f" at about {curve.limit.display(ch.at):.5g} {esc(curve.limit.unit)}"
            for ch in curve.changes
        ]
        if curve.boundary is not None:
            notes.append(
                f"infeasible beyond {curve.limit.display(curve.boundary.bound):.6g} "
                f"{esc(curve.limit.unit)}: the tightest feasible "
                f"{esc(curve.limit.label)}"
            )
        if summary:
            fd = summary.get("fd_max")
            fd = "—" if fd is None or not math.isfinite(fd) else f"{100 * fd:.2g} %"
            notes.append(
                f"checks: every point a KKT point (largest residual "
                f"{summary['kkt_max']:.1e}); {summary['checked']} points re-solved "
                "cold from three starts: "
                + (
                    "no lower objective"
                    if summary["branch_ok"]
                    else "<b>a lower objective exists</b>"
                )
                + f"; slope by central differences against the multiplier within "
                f"{fd}"
            )
        if notes:
            parts.append("<ul>" + "".join(f"<li>{t}</li>" for t in notes) + "</ul>")
    parts.append("<h3>The slider's design</h3>" + _table(data))
    parts.append(page.fig(drive_figure(data), "fig-explore-drive"))
    parts.append(page.fig(motion_figure(data), "fig-explore-motion"))
    blob = json_for_script(data)
    parts.append(f'<script type="application/json" id="{EXPLORE_BLOB_ID}">{blob}</script>')
    parts.append(f"<script>{JS}</script>")
    return page.section(
        "explore",
        "Constraint explorer: price curves and what-if",
        "".join(parts),
        "Each curve is the optimal objective f* with one limit moved and everything else "
        "re-optimised (warm-started continuation from the optimum, each point a KKT point of "
        "its own problem). The slope is the limit's multiplier; dashed lines mark where "
        "another limit, or another peak of a maximum over the cycle, takes over. A slider "
        "scrubs along its curve and shows that design in the table, the drawing and the "
        "motion, from numbers computed in advance: nothing is fetched.",
    )


# ----- feasibility maps (pressopt.analysis.feasibility) -------------------------------------
INFEASIBLE_FILL = "rgba(134, 142, 150, 0.45)"
BOUNDARY_COLORS = (
    "#c92a2a",
    "#2b8a3e",
    "#862e9c",
    "#0b7285",
    "#d9480f",
    "#5c940d",
    "#c2255c",
    "#1864ab",
)


def _crossing(u, v, z):
    """A point on the zero level of ``z`` (shape ``(len(v), len(u))``): the sign change
    nearest the middle of the map, along a row or a column, by linear interpolation; None
    if ``z`` keeps its sign."""
    best = None
    ni, nj = z.shape
    mid = (0.5 * (ni - 1), 0.5 * (nj - 1))
    for i in range(ni):
        for j in range(nj):
            for di, dj in ((0, 1), (1, 0)):
                i2, j2 = i + di, j + dj
                if i2 >= ni or j2 >= nj:
                    continue
                a, b = z[i, j], z[i2, j2]
                if not (np.isfinite(a) and np.isfinite(b)) or a * b >= 0:
                    continue
                t = a / (a - b)
                d = (i + t * di - mid[0]) ** 2 + (j + t * dj - mid[1]) ** 2
                if best is None or d < best[0]:
                    best = (d, u[j] + t * (u[j2] - u[j]), v[i] + t * (v[i2] - v[i]))
    return None if best is None else (float(best[1]), float(best[2]))


def map_figure(
    problem, fm, baseline_x=None, optimum_x=None, front_X=None, height: int = 560
) -> go.Figure:
    """One feasibility map: contours of the objective where feasible, the infeasible
    region shaded, each constraint's boundary as a labelled line (its zero level,
    :meth:`~pressopt.analysis.feasibility.FeasibilityMap.boundary_field`), markers for the
    optimum, the baseline and the Pareto front's designs (their values of the pair).

    Trace order: 0 the objective, 1 the infeasible region, then one per boundary drawn,
    then the grid points, the front, the baseline and the optimum."""
    from pressopt.analysis.sensitivity import LIMIT_DISPLAY

    vu, vv = (problem.space.free[j] for j in fm.grid.index)
    ku, kv = (_unit_factor(x) for x in (vu, vv))
    u = [_r(a / ku) for a in fm.grid.u]
    v = [_r(a / kv) for a in fm.grid.v]
    (lu, uu), (lv, uv) = (F.variable_label(x.name, problem.base) for x in (vu, vv))
    # a projection's objective only where feasible; a slice's everywhere (its design's)
    fun = (
        fm.fun
        if fm.mode == "projection"
        else np.array([[p.fun for p in row] for row in fm.points], dtype=float)
    )
    fig = go.Figure()
    what = "f*" if fm.mode == "projection" else "f"
    fig.add_trace(
        go.Contour(
            x=u,
            y=v,
            z=_grid_list(fun),
            name=f"{what}, objective",
            colorscale="Viridis",
            reversescale=True,
            connectgaps=False,
            ncontours=14,
            contours={"showlabels": True, "labelfont": {"size": 10, "color": "white"}},
            colorbar={"title": {"text": what}, "len": 0.75},
            hovertemplate=f"{vu.name} %{{x:.5g}} {uu}, {vv.name} %{{y:.5g}} {uv}: "
            f"{what} = %{{z:.6g}}<extra></extra>",
        )
    )
    reg = fm.region_field()
    fig.add_trace(
        go.Contour(
            x=u,
            y=v,
            z=_grid_list(reg),
            name="infeasible: no design meets every limit",
            contours={"type": "constraint", "operation": ">", "value": 0},  # fills where it fails
            fillcolor=INFEASIBLE_FILL,
            line={"width": 0},
            showlegend=True,
            showscale=False,
            hoverinfo="skip",
        )
    )
    for k, kind in enumerate(fm.constraints):
        z = fm.boundary_field(kind)
        label = LIMIT_DISPLAY.get(kind, ("", kind))[1]
        at = _crossing(u, v, z)
        if at is None:
            continue  # no boundary of this limit on the map
        color = BOUNDARY_COLORS[k % len(BOUNDARY_COLORS)]
        fig.add_trace(
            go.Contour(
                x=u,
                y=v,
                z=_grid_list(z),
                name=f"boundary: {label} ({kind})",
                contours={"start": 0.0, "end": 0.0, "size": 1.0, "coloring": "none"},
                line={"color": color, "width": 2.5},
                showlegend=True,
                showscale=False,
                hoverinfo="skip",
            )
        )
        fig.add_annotation(
            x=at[0],
            y=at[1],
            text=label,
            showarrow=True,
            arrowhead=0,
            ax=18,
            ay=-22,
            font={"size": 11, "color": color},
            bgcolor="rgba(255,255,255,0.8)",
        )
    text, xs, ys = [], [], []
    for row in fm.points:
        for p in row:
            xs.append(_r(p.u / ku))
            ys.append(_r(p.v / kv))
            if p.feasible:
                text.append(f"{what} = {p.fun:.6g}; active: {', '.join(p.active) or 'none'}")
            elif p.failed:
                text.append(f"no verdict ({p.status})")
            else:
                worst = min(p.gaps, key=p.gaps.get) if p.gaps else ""
                text.append(f"infeasible: least violation {100 * p.violation:.3g} % ({worst})")
    fig.add_trace(
        go.Scatter(
            x=xs,
            y=ys,
            mode="markers",
            name="grid points",
            marker={"size": 3, "color": "#495057", "opacity": 0.5},
            text=text,
            hovertemplate="%{x:.5g}, %{y:.5g}: %{text}<extra></extra>",
        )
    )
    i, j = fm.grid.index
    if front_X is not None and len(front_X):
        X = np.atleast_2d(np.asarray(front_X, dtype=float))
        fig.add_trace(
            go.Scatter(
                x=[_r(a / ku) for a in X[:, i]],
                y=[_r(a / kv) for a in X[:, j]],
                mode="markers",
                name="Pareto front designs",
                marker={
                    "size": 8,
                    "color": F.SELECTED_COLOR,
                    "symbol": "circle-open",
                    "line": {"width": 2},
                },
            )
        )
    for name, x, style in (
        ("baseline", baseline_x, {"symbol": "x", "size": 12, "color": F.BASE_STYLE["color"]}),
        (
            "optimum",
            optimum_x,
            {
                "symbol": "star",
                "size": 16,
                "color": F.KNEE_COLOR,
                "line": {"width": 1, "color": "#333"},
            },
        ),
    ):
        if x is None:
            continue
        x = np.asarray(x, dtype=float)
        fig.add_trace(
            go.Scatter(
                x=[_r(x[i] / ku)], y=[_r(x[j] / kv)], mode="markers", name=name, marker=style
            )
        )
    fig.update_xaxes(title_text=f"{lu} [{uu}]", range=[u[0], u[-1]])
    fig.update_yaxes(title_text=f"{lv} [{uv}]", range=[v[0], v[-1]])
    mode = (
        "the other variables re-optimised at each point"
        if fm.mode == "projection"
        else "a slice: the other variables at the optimum"
    )
    fig.update_layout(legend={"orientation": "h", "y": -0.18})
    return F._layout(fig, height, f"Feasibility map of {vu.name} and {vv.name} ({mode})")


def _unit_factor(var) -> float:
    """The SI value of one display unit of a design variable."""
    from pressopt.units import UNITS

    return UNITS[var.unit][0]


def _grid_list(z) -> list:
    return [[_r(a) for a in row] for row in np.asarray(z, dtype=float)]


def maps_section(page) -> str:
    """The feasibility maps' section: one figure per map, with what it shows."""
    from .html import esc, field

    ctx = page.ctx
    front = None
    if ctx.front is not None and field(ctx.front, "X") is not None:
        front = np.atleast_2d(np.asarray(field(ctx.front, "X"), dtype=float))
    parts = []
    for k, fm in enumerate(ctx.maps):
        fig = map_figure(page.prob, fm, ctx.baseline_x, page.x1, front)
        vu, vv = (page.prob.space.free[j] for j in fm.grid.index)
        parts.append(f"<h3>{esc(vu.name)} and {esc(vv.name)} ({esc(fm.mode)})</h3>")
        parts.append(page.fig(fig, f"fig-map-{k}"))
        n = fm.feasible.size
        notes = [
            f"{fm.grid.u.size} x {fm.grid.v.size} grid: {int(fm.feasible.sum())} of {n} "
            "points feasible"
        ]
        if fm.failed.any():
            notes.append(f"{int(fm.failed.sum())} points did not converge (left blank)")
        none = [
            c
            for c in fm.constraints
            if _crossing(fm.grid.u, fm.grid.v, fm.boundary_field(c)) is None
        ]
        if none:
            notes.append("no boundary on the map: " + ", ".join(esc(c) for c in none))
        if fm.mode == "projection":
            notes.append(
                f"{fm.timing.get('nit', 0)} solver iterations, "
                f"{fm.timing.get('wall', 0.0):.1f} s of solves"
            )
        parts.append("<ul>" + "".join(f"<li>{t}</li>" for t in notes) + "</ul>")
    return page.section(
        "maps",
        "Feasibility maps",
        "".join(parts),
        "Each map spans two design variables through the optimum. In a projection every "
        "point is the problem solved with those two fixed and the other variables "
        "re-optimised (warm-started from its neighbour): the contours are f* there, the "
        "shaded region is where no design with those two values meets every limit, and "
        "each limit's boundary is a labelled line (where its least violation reaches "
        "zero). A slice keeps the other variables at the optimum. Markers: the optimum, "
        "the baseline and the Pareto front's designs, by their values of the two.",
    )
