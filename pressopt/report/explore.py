"""The report's constraint-explorer section: price curves and what-if sliders.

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

__all__ = ["EXPLORE_BLOB_ID", "explore_section", "explore_data"]

EXPLORE_BLOB_ID = "pressopt-explore-data"
MOTION_STEP = 3.0  # deg: the crank-angle grid of the precomputed motion curves
DRIVE_ANGLES = (0.0, 90.0)  # deg: the drive is drawn at TDC and a quarter turn after
TABLE_METRICS = ("objective", "delta_a", "delta_v", "p_loss", "stroke", "peak_torque",
                 "peak_bearing_force", "efficiency")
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
    return {"s": [_r(v, 5) for v in np.real(kin.s) * 1e3],
            "v": [_r(v, 5) for v in np.real(kin.v)],
            "a": [_r(v, 5) for v in np.real(kin.a)]}


def _drive(problem, x) -> dict:
    """Polylines of the links at :data:`DRIVE_ANGLES` [mm] (``None`` separates them)."""
    p = problem.press(np.asarray(x, dtype=float))
    sk = p.skeleton(np.radians(np.array(DRIVE_ANGLES)))
    xs, ys = [], []
    for i in range(len(DRIVE_ANGLES)):
        for pts in sk["links"].values():
            xs += [_r(v, 5) for v in pts[0, :, i] * 1e3] + [None]
            ys += [_r(v, 5) for v in pts[1, :, i] * 1e3] + [None]
    return {"x": xs, "y": ys, "slide_x": [_r(v, 5) for v in sk["slide"][0] * 1e3],
            "slide_y": [_r(v, 5) for v in sk["slide"][1] * 1e3]}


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
    rows += [(F.METRICS.get(m, (m, "1"))[0], F.METRICS.get(m, (m, "1"))[1])
             for m in TABLE_METRICS]
    out = {"rows": [{"label": a, "unit": b} for a, b in rows], "curves": [],
           "angles": list(np.arange(0.0, 360.0 + MOTION_STEP / 2, MOTION_STEP))}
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
            pts.append({"b": _r(p.bound / k), "f": _r(p.fun, 8),
                        "slope": _r(p.slope * k) if np.isfinite(p.slope) else None,
                        "kind": p.kind, "active": list(p.active),
                        "design": _design(problem, p.x, met),
                        "motion": _motion(problem, p.x), "drive": _drive(problem, p.x)})
            if p.kind == "optimum" and opt is None:
                opt = {"design": pts[-1]["design"], "motion": pts[-1]["motion"],
                       "drive": pts[-1]["drive"]}
        start = next((i for i, q in enumerate(pts) if q["kind"] == "optimum"), 0)
        out["curves"].append({"limit": lim.name, "label": lim.label, "unit": lim.unit,
                              "start": start, "points": pts})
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
    fig = make_subplots(rows=2, cols=1, shared_xaxes=True, row_heights=[0.68, 0.32],
                        vertical_spacing=0.06)
    fig.add_trace(go.Scatter(x=b, y=[p["f"] for p in pts], mode="lines+markers",
                             name="f*(b), optimum with the limit at b",
                             line={"color": F.OPT_STYLE["color"], "width": 2.5},
                             hovertemplate="%{x:.5g} " + lim.unit + ": f* = %{y:.6g}"
                                           "<extra></extra>"), row=1, col=1)
    o = next((p for p in pts if p["kind"] == "optimum"), None)
    fig.add_trace(go.Scatter(x=[o["b"]] if o else [], y=[o["f"]] if o else [],
                             mode="markers", name="the study's optimum",
                             marker={"symbol": "star", "size": 14, "color": F.KNEE_COLOR}),
                  row=1, col=1)
    s = pts[data["start"]] if pts else None
    fig.add_trace(go.Scatter(x=[s["b"]] if s else [], y=[s["f"]] if s else [],
                             mode="markers", name="slider",
                             marker={"size": 13, "color": F.SELECTED_COLOR,
                                     "line": {"width": 2, "color": "#333"}}), row=1, col=1)
    fig.add_trace(go.Scatter(x=b, y=[p["slope"] for p in pts], mode="lines+markers",
                             name="slope df*/db (multiplier)",
                             line={"color": "#2b8a3e", "width": 2},
                             hovertemplate="%{x:.5g} " + lim.unit + ": df*/db = %{y:.4g} per "
                                           + lim.unit + "<extra></extra>"), row=2, col=1)
    bnd = next((p for p in pts if p["kind"] == "boundary"), None)
    if bnd is not None:
        fig.add_trace(go.Scatter(x=[bnd["b"]], y=[bnd["f"]], mode="markers+text",
                                 name="boundary: infeasible beyond", text=["infeasible beyond"],
                                 textposition="top left",
                                 marker={"symbol": "x", "size": 13, "color": "#c92a2a"}),
                      row=1, col=1)
    for c in curve.changes:
        fig.add_vline(x=c.at / k, line={"dash": "dash", "color": "#868e96", "width": 1})
        fig.add_annotation(x=c.at / k, y=1.0, yref="paper", text=_short(c.text),
                           showarrow=False, textangle=-90, xanchor="right", yanchor="top",
                           font={"size": 10, "color": "#495057"})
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
        fig.add_trace(go.Scatter(x=ang, y=opt["motion"][key] if opt else [], mode="lines",
                                 name="optimum", line=F.OPT_STYLE, showlegend=row == 1,
                                 legendgroup="opt"), row=row, col=1)
        fig.add_trace(go.Scatter(x=ang, y=opt["motion"][key] if opt else [], mode="lines",
                                 name="slider's design",
                                 line={"color": F.SELECTED_COLOR, "width": 2.5},
                                 showlegend=row == 1, legendgroup="sel"), row=row, col=1)
        fig.update_yaxes(title_text=unit, row=row, col=1)
    fig.update_xaxes(title_text="crank angle from TDC [deg]", row=3, col=1,
                     tickvals=list(range(0, 361, 60)))
    return F._layout(fig, height, "Slide motion: the slider's design against the optimum")


def drive_figure(data: dict, height: int = 460) -> go.Figure:
    """The drive to scale at TDC and a quarter turn: the optimum and the slider's design."""
    fig = go.Figure()
    opt = data["optimum"] or {"drive": {"x": [], "y": [], "slide_x": [], "slide_y": []}}
    d = opt["drive"]
    for name, style in (("optimum", {"color": F.OPT_STYLE["color"], "width": 3,
                                     "dash": "dash"}),
                        ("slider's design", {"color": F.SELECTED_COLOR, "width": 4})):
        fig.add_trace(go.Scatter(x=d["x"], y=d["y"], mode="lines+markers", name=name,
                                 line=style, marker={"size": 7, "color": style["color"]},
                                 hoverinfo="skip"))
    for name, color in (("optimum slide", F.OPT_STYLE["color"]),
                        ("slide", F.SELECTED_COLOR)):
        fig.add_trace(go.Scatter(x=d["slide_x"], y=d["slide_y"], mode="markers", name=name,
                                 showlegend=False, hoverinfo="skip",
                                 marker={"symbol": "square", "size": 16, "color": color,
                                         "opacity": 0.5}))
    fig.add_trace(go.Scatter(x=[0], y=[0], mode="markers", showlegend=False,
                             marker={"symbol": "triangle-up", "size": 14, "color": "#333"},
                             hovertemplate="crank pivot O<extra></extra>"))
    fig.update_xaxes(title_text="x [mm]", scaleanchor="y", scaleratio=1)
    fig.update_yaxes(title_text="y [mm]")
    angles = " and ".join(f"{a:g}" for a in DRIVE_ANGLES)
    return F._layout(fig, height, f"The drive at {angles} deg from TDC")


def _table(data: dict) -> str:
    from .html import esc

    opt = (data["optimum"] or {}).get("design") or [None] * len(data["rows"])
    body = []
    for i, (row, v) in enumerate(zip(data["rows"], opt, strict=True)):
        body.append(f'<tr><td>{esc(row["label"])}</td><td>{esc(row["unit"])}</td>'
                    f'<td class="num">{"—" if v is None else f"{v:.6g}"}</td>'
                    f'<td class="num" id="explore-sel-{i}">'
                    f'{"—" if v is None else f"{v:.6g}"}</td></tr>')
    return ('<table class="data" id="explore-design"><thead><tr><th>quantity</th>'
            "<th>unit</th><th>optimum</th><th>slider's design</th></tr></thead><tbody>"
            + "".join(body) + "</tbody></table>")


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
    from .html import _json_for_script, esc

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
        parts.append(f'<p><label for="explore-slider-{c}">what if: move the '
                     f"{esc(curve.limit.label)} along its curve</label><br>"
                     f'<input type="range" id="explore-slider-{c}" class="explore-slider" '
                     f'min="0" max="{n - 1}" step="1" value="{cd["start"]}" '
                     f'style="width:100%"></p><p class="meta" id="explore-value-{c}"></p>')
        notes = [esc(ch.text) + f" at about {curve.limit.display(ch.at):.5g} "
                 f"{esc(curve.limit.unit)}" for ch in curve.changes]
        if curve.boundary is not None:
            notes.append(f"infeasible beyond {curve.limit.display(curve.boundary.bound):.6g} "
                         f"{esc(curve.limit.unit)}: the tightest feasible "
                         f"{esc(curve.limit.label)}")
        if summary:
            fd = summary.get("fd_max")
            fd = "—" if fd is None or not math.isfinite(fd) else f"{100 * fd:.2g} %"
            notes.append(f"checks: every point a KKT point (largest residual "
                         f"{summary['kkt_max']:.1e}); {summary['checked']} points re-solved "
                         "cold from three starts: "
                         + ("no lower objective" if summary["branch_ok"]
                            else "<b>a lower objective exists</b>")
                         + f"; slope by central differences against the multiplier within "
                           f"{fd}")
        if notes:
            parts.append("<ul>" + "".join(f"<li>{t}</li>" for t in notes) + "</ul>")
    parts.append("<h3>The slider's design</h3>" + _table(data))
    parts.append(page.fig(drive_figure(data), "fig-explore-drive"))
    parts.append(page.fig(motion_figure(data), "fig-explore-motion"))
    blob = _json_for_script(data)
    parts.append(f'<script type="application/json" id="{EXPLORE_BLOB_ID}">{blob}</script>')
    parts.append(f"<script>{JS}</script>")
    return page.section(
        "explore", "Constraint explorer: price curves and what-if",
        "".join(parts),
        "Each curve is the optimal objective f* with one limit moved and everything else "
        "re-optimised (warm-started continuation from the optimum, each point a KKT point of "
        "its own problem). The slope is the limit's multiplier; dashed lines mark where "
        "another limit, or another peak of a maximum over the cycle, takes over. A slider "
        "scrubs along its curve and shows that design in the table, the drawing and the "
        "motion, from numbers computed in advance: nothing is fetched.")
