"""The report's numbers and plotly figures, converted from SI once, here.

Everything this module returns is in the report's units: mm, rpm, deg, kN, N·m,
J, m/s, m/s^2 and m/s^3 (MODEL.md: SI inside, these units only at the edges).
:func:`design_curves` evaluates one design on a crank-angle grid; the figure
builders take those curves (plain dicts of arrays) and return
:class:`plotly.graph_objects.Figure` objects whose every axis names its quantity
and unit (a category axis, such as the designs of a bar chart, has neither).

Traces of the front's detail figures carry ``meta = "sel:<curve>"`` (for
example ``"sel:rod:1"``, station 1's rod force): the page's script swaps their
``y`` for the clicked front point's curves with ``Plotly.react``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from contextlib import contextmanager
from itertools import combinations
from typing import Any

import numpy as np
import plotly.graph_objects as go
import plotly.io as pio
from plotly.subplots import make_subplots

from pressopt.design import measures
from pressopt.design.measures import LIMITS, MEASURES, SNAP, VARIABLE_LABELS, constraint_rows
from pressopt.design.measures import variable_label as variable_label

from .._typing import Array

__all__ = [
    "STEP",
    "cycle_angles",
    "VARIABLE_LABELS",
    "METRICS",
    "CONSTRAINT_LABELS",
    "field",
    "design_curves",
    "design_values",
    "constraint_rows",
    "motion_figure",
    "torque_figure",
    "forces_figure",
    "allowable_figure",
    "energy_figure",
    "convergence_figure",
    "objective_axis",
    "axis_title",
    "pareto_3d_figure",
    "pareto_2d_figure",
    "parallel_figure",
    "parameter_figure",
    "elasticity_figure",
    "mechanism_figure",
    "screening_figure",
]

#: crank-angle grid of the curves [deg]: a uniform step, and a fine step where the dies work
#: (a blanking load acts over a few degrees before BDC)
STEP = {"figure": (1.0, 0.1), "front": (2.0, 0.5)}

BASE_STYLE = {"color": "#7f7f7f", "dash": "dash", "width": 2}
OPT_STYLE = {"color": "#1f5fa8", "dash": "solid", "width": 2.5}
STATION_COLORS = ("#0b7285", "#d9480f", "#2b8a3e", "#862e9c", "#c2255c", "#5c940d")
KNEE_COLOR, CHOSEN_COLOR, SELECTED_COLOR = "#e8590c", "#c92a2a", "#f59f00"

OBJECTIVES = ("delta_a", "delta_v", "p_loss")


#: metric -> (label, display unit, factor from SI)
METRICS: dict[str, tuple[str, str, float]] = {
    m.name: (m.label, m.display, m.factor) for m in MEASURES.values()
}

#: constraint kind -> (label, display unit, factor from SI)
CONSTRAINT_LABELS: dict[str, tuple[str, str, float]] = {
    k: (f"{lim.label} {lim.sign}", lim.display, lim.factor) for k, lim in LIMITS.items()
}


def field(obj: Any, name: str, default: Any = None) -> Any:
    """``obj[name]`` for a mapping, ``obj.name`` otherwise (duck-typed records)."""
    if obj is None:
        return default
    if isinstance(obj, Mapping):
        return obj.get(name, default)
    return getattr(obj, name, default)


def _real(x) -> float:
    return float(np.real(np.asarray(x)))


# ----- numbers of one design ------------------------------------------------------
def design_values(problem, x) -> dict[str, float]:
    """Every design variable of ``press(x)`` (free and fixed) in its display unit, a value
    within round-off of a bound shown as that bound
    (:func:`pressopt.design.measures.display_values`).
    """
    p = problem.press(np.asarray(x, dtype=float))
    return measures.display_values(p, problem.space.variables)


def station_names(press) -> list[str]:
    """A label for each station: its name, its load's name, or its index."""
    out = []
    for k, st in enumerate(press.stations):
        name = st.name or (st.load.name if st.load is not None else "idle")
        out.append(f"station {k} ({name})")
    return out


def cycle_angles(press, step: float = 2.0, fine: float = 0.5) -> Array:
    """Station-0 crank angles [deg] on [0, 360]: every ``step``, and every ``fine`` over
    each loaded station's contact range (from first contact to BDC, plus ``step``)."""
    pieces = [np.linspace(0.0, 360.0, int(round(360.0 / step)) + 1)]
    H = float(np.min(np.real(press.stroke)))
    bdc = math.degrees(_real(press.theta_bdc))
    for st in press.stations:
        if st.load is None or st.load.peak_force <= 0:
            continue
        hc = min(st.load.contact_height, 0.999 * H)
        top = math.degrees(_real(press.downstroke_angle(hc)))
        off = math.degrees(_real(press.station_offset(st)))
        pieces.append(np.mod(np.arange(top - step, bdc + step + fine / 2, fine) - off, 360.0))
    return np.unique(np.round(np.concatenate(pieces), 9))


def design_curves(problem, x, step: float = 1.0, fine: float = 0.1) -> dict[str, Any]:
    """Motion, torque and forces of design ``x`` over one cycle, in report units.

    The angles are :func:`cycle_angles` (``step`` and ``fine`` [deg]).

    Returns
    -------
    dict
        ``angle`` [deg] (station 0 from TDC, on [0, 360]); ``s`` [mm],
        ``v`` [m/s], ``a`` [m/s^2], ``j`` [m/s^3] of station 0; ``torque`` [N·m];
        ``bearing`` main-bearing load [kN]; per station lists ``rod`` (axial rod
        force, + tension), ``guide`` (guide normal force) and ``process`` [kN].
    """
    p = problem.press(np.asarray(x, dtype=float))
    th = np.radians(cycle_angles(p, step, fine))
    kin = p.kinematics(th)
    resp = p.response(th)
    kn = 1e-3
    return {
        "angle": np.degrees(th),
        "s": np.real(kin.s) * 1e3,
        "v": np.real(kin.v),
        "a": np.real(kin.a),
        "j": np.real(kin.j),
        "torque": np.real(resp.torque),
        "bearing": np.real(resp.main_bearing_load) * kn,
        "rod": [np.real(s.rod_force) * kn for s in resp.stations],
        "guide": [np.real(s.guide_force) * kn for s in resp.stations],
        "process": [np.real(s.process_force) * kn for s in resp.stations],
        "stations": station_names(p),
    }


# ----- helpers -----------------------------------------------------------------------
TEMPLATE = "plotly_white"


@contextmanager
def report_template():
    """Figures made inside start from :data:`TEMPLATE` (plotly's default template, for the
    time being): plotly copies and validates a template each time one is set on a figure
    (about 90 ms), but keeps its default ready, and the figures are the same."""
    old = pio.templates.default
    pio.templates.default = TEMPLATE
    try:
        yield
    finally:
        pio.templates.default = old


def _layout(fig: go.Figure, height: int, title: str | None = None, **kw) -> go.Figure:
    """Common layout: the title on top, the legend in a row between title and plots.

    The legend sits above the subplot titles (``paper`` y of 1.0) so nothing overlaps.
    """
    has_subtitles = bool(fig.layout.annotations)
    n_legend = sum(
        1
        for t in fig.data
        if getattr(t, "showlegend", False) is not False and getattr(t, "name", None)
    )
    rows = max(1, math.ceil(n_legend / 4))
    legend_y = 1.0 + (0.04 if has_subtitles else 0.01) * (620 / max(height, 300))
    top = 40 + (30 if title else 0) + 22 * rows
    if pio.templates.default != TEMPLATE:
        kw["template"] = TEMPLATE
    fig.update_layout(
        height=height + top,
        margin={"l": 75, "r": 30, "t": top, "b": 55},
        title={
            "text": title,
            "x": 0.01,
            "y": 1.0,
            "yref": "container",
            "yanchor": "top",
            "pad": {"t": 10},
            "font": {"size": 15},
        }
        if title
        else None,
        legend={"orientation": "h", "yanchor": "bottom", "y": legend_y, "x": 0.0},
        hovermode="closest",
        font={"family": "Helvetica, Arial, sans-serif", "size": 12},
        **kw,
    )
    return fig


def _angle_axes(fig: go.Figure, rows: int, cols: int = 1) -> None:
    if rows == cols == 1:
        fig.update_xaxes(
            title_text="crank angle from TDC [deg]",
            range=[0, 360],
            tickvals=list(range(0, 361, 60)),
        )
        return
    for r in range(1, rows + 1):
        for c in range(1, cols + 1):
            fig.update_xaxes(
                title_text="crank angle from TDC [deg]",
                range=[0, 360],
                tickvals=list(range(0, 361, 60)),
                row=r,
                col=c,
            )


def _line(x, y, name, style, *, meta=None, legendgroup=None, showlegend=True, hover_unit=""):
    return go.Scatter(
        x=np.asarray(x),
        y=np.asarray(y),
        mode="lines",
        name=name,
        meta=meta,
        line=dict(style),
        legendgroup=legendgroup or name,
        showlegend=showlegend,
        hovertemplate=f"%{{x:.0f}} deg: %{{y:.4g}} {hover_unit}<extra>{name}</extra>",
    )


MOTION = (
    ("s", "slide displacement s [mm]", "mm"),
    ("v", "slide velocity v [m/s]", "m/s"),
    ("a", "slide acceleration a [m/s²]", "m/s²"),
    ("j", "slide jerk j [m/s³]", "m/s³"),
)


def _series(designs: Sequence[tuple[str, Mapping, dict]], selected: str | None):
    """(label, curves, style, meta-prefix) for each design; ``selected`` tags one."""
    for label, curves, style in designs:
        yield label, curves, style, ("sel:" if label == selected else None)


def motion_figure(
    designs, selected: str | None = None, title: str | None = None, height: int = 620
) -> go.Figure:
    """s, v, a, j of station 0 over the crank angle (the study's Figures 1-3).

    ``designs`` is a sequence of ``(label, curves, line style)``.
    """
    fig = make_subplots(
        rows=2,
        cols=2,
        subplot_titles=[m[1] for m in MOTION],
        vertical_spacing=0.14,
        horizontal_spacing=0.09,
    )
    for label, c, style, tag in _series(designs, selected):
        for i, (key, _, unit) in enumerate(MOTION):
            fig.add_trace(
                _line(
                    c["angle"],
                    c[key],
                    label,
                    style,
                    meta=tag and tag + key,
                    showlegend=i == 0,
                    hover_unit=unit,
                ),
                row=i // 2 + 1,
                col=i % 2 + 1,
            )
    for i, (_, axis, _) in enumerate(MOTION):
        fig.update_yaxes(title_text=axis, row=i // 2 + 1, col=i % 2 + 1)
    _angle_axes(fig, 2, 2)
    return _layout(fig, height, title)


def torque_figure(
    designs, selected: str | None = None, title: str | None = None, height: int = 400
) -> go.Figure:
    """Crank torque over the crank angle (the study's Figure 4)."""
    fig = go.Figure()
    for label, c, style, tag in _series(designs, selected):
        fig.add_trace(
            _line(
                c["angle"], c["torque"], label, style, meta=tag and tag + "torque", hover_unit="N·m"
            )
        )
    fig.add_hline(y=0, line={"color": "#adb5bd", "width": 1})
    fig.update_yaxes(title_text="crank torque T [N·m]")
    _angle_axes(fig, 1)
    return _layout(fig, height, title)


def forces_figure(
    designs, selected: str | None = None, title: str | None = None, height: int = 760
) -> go.Figure:
    """Main-bearing load, rod forces and guide forces over the crank angle [kN]."""
    fig = make_subplots(
        rows=3,
        cols=1,
        shared_xaxes=True,
        vertical_spacing=0.1,
        subplot_titles=[
            "main-bearing load |R_O| [kN]",
            "connecting-rod axial force (+ tension) [kN]",
            "slide guide normal force [kN]",
        ],
    )
    for label, c, style, tag in _series(designs, selected):
        fig.add_trace(
            _line(
                c["angle"],
                c["bearing"],
                label,
                style,
                meta=tag and tag + "bearing",
                hover_unit="kN",
            ),
            row=1,
            col=1,
        )
        for key, row in (("rod", 2), ("guide", 3)):
            for k, y in enumerate(c[key]):
                st = dict(style, color=STATION_COLORS[k % len(STATION_COLORS)])
                fig.add_trace(
                    _line(
                        c["angle"],
                        y,
                        f"{label}: {c['stations'][k]}",
                        st,
                        meta=tag and f"{tag}{key}:{k}",
                        hover_unit="kN",
                        showlegend=row == 2,
                    ),
                    row=row,
                    col=1,
                )
    fig.update_yaxes(title_text="force [kN]")
    fig.update_xaxes(
        title_text="crank angle from TDC [deg]",
        range=[0, 360],
        tickvals=list(range(0, 361, 60)),
        showticklabels=True,
    )
    return _layout(fig, height, title)


def mechanism_figure(
    problem,
    designs: Sequence[tuple[str, Any, dict]],
    step: float = 10.0,
    title: str | None = None,
    height: int = 560,
) -> go.Figure:
    """The drive drawn to scale, baseline against optimum, turned by a crank-angle slider.

    ``designs`` is ``(label, x, style)``; the links are drawn through their joints
    [mm], the frame pivots as triangles, the slide as a square on its guide line.
    """
    angles = np.arange(0.0, 360.0, step)
    th = np.radians(angles)
    shapes = []
    for label, x, style in designs:
        sk = problem.press(np.asarray(x, dtype=float)).skeleton(th)
        shapes.append((label, style, sk))

    def coordinates(i):
        """The moving traces' coordinates at angle ``i``: the links, the slide [mm]."""
        out = []
        for _, _, sk in shapes:
            xs, ys = [], []
            for pts in sk["links"].values():
                xs += list(pts[0, :, i] * 1e3) + [None]
                ys += list(pts[1, :, i] * 1e3) + [None]
            out += [(xs, ys), ([sk["slide"][0, i] * 1e3], [sk["slide"][1, i] * 1e3])]
        return out

    def traces(i):
        out = []
        for label, style, sk in shapes:
            xs, ys = [], []
            for pts in sk["links"].values():
                xs += list(pts[0, :, i] * 1e3) + [None]
                ys += list(pts[1, :, i] * 1e3) + [None]
            line = {
                "color": style["color"],
                "width": 4 if style["dash"] == "solid" else 3,
                "dash": style["dash"],
            }
            out.append(
                go.Scatter(
                    x=xs,
                    y=ys,
                    mode="lines+markers",
                    name=label,
                    line=line,
                    marker={"size": 7, "color": style["color"]},
                    hoverinfo="skip",
                )
            )
            out.append(
                go.Scatter(
                    x=[sk["slide"][0, i] * 1e3],
                    y=[sk["slide"][1, i] * 1e3],
                    mode="markers",
                    showlegend=False,
                    hoverinfo="skip",
                    marker={
                        "symbol": "square",
                        "size": 18,
                        "color": style["color"],
                        "opacity": 0.5,
                    },
                )
            )
        return out

    fig = go.Figure(data=traces(0))
    for _, style, sk in shapes:  # static: frame pivots, guide line
        (gx0, gy0), (gx1, gy1) = sk["guide"]
        fig.add_trace(
            go.Scatter(
                x=[gx0 * 1e3, gx1 * 1e3],
                y=[gy0 * 1e3, gy1 * 1e3],
                mode="lines",
                showlegend=False,
                hoverinfo="skip",
                line={"color": "#adb5bd", "width": 6},
                opacity=0.5,
            )
        )
        fig.add_trace(
            go.Scatter(
                x=sk["ground"][0] * 1e3,
                y=sk["ground"][1] * 1e3,
                mode="markers",
                showlegend=False,
                marker={"symbol": "triangle-up", "size": 14, "color": style["color"]},
                hovertemplate="frame pivot (%{x:.1f}, %{y:.1f}) mm<extra></extra>",
            )
        )
    n_moving = 2 * len(shapes)
    # a frame carries only what moves (plotly.js merges it into the traces, which keep
    # their styles): a tenth of the figure's objects to build and validate
    fig.frames = [
        go.Frame(
            data=[go.Scatter(x=xs, y=ys) for xs, ys in coordinates(i)],
            traces=list(range(n_moving)),
            name=f"{a:g}",
        )
        for i, a in enumerate(angles)
    ]
    fig.update_layout(
        sliders=[
            {
                "active": 0,
                "currentvalue": {"prefix": "crank angle from TDC: ", "suffix": " deg"},
                "pad": {"t": 40},
                "x": 0.1,
                "len": 0.9,
                "steps": [
                    {
                        "label": f"{a:g}",
                        "method": "animate",
                        "args": [
                            [f"{a:g}"],
                            {
                                "mode": "immediate",
                                "frame": {"duration": 0, "redraw": False},
                                "transition": {"duration": 0},
                            },
                        ],
                    }
                    for a in angles
                ],
            }
        ],
        updatemenus=[
            {
                "type": "buttons",
                "showactive": False,
                "x": 0.0,
                "y": -0.12,
                "xanchor": "left",
                "yanchor": "top",
                "pad": {"t": 40},
                "buttons": [
                    {
                        "label": "turn",
                        "method": "animate",
                        "args": [
                            None,
                            {
                                "frame": {"duration": 80, "redraw": False},
                                "fromcurrent": True,
                                "transition": {"duration": 0},
                            },
                        ],
                    }
                ],
            }
        ],
    )
    fig.update_xaxes(title_text="x [mm]", scaleanchor="y", scaleratio=1)
    fig.update_yaxes(title_text="y [mm]")
    return _layout(fig, height, title)


def allowable_figure(
    problem,
    designs: Sequence[tuple[str, Any, dict]],
    torque_capacity: float | None,
    rating_height: float = 0.0127,
    height: int = 460,
) -> go.Figure:
    """Each station's process load against the allowable force curve, over height above BDC.

    ``designs`` is ``(label, x, style)``. The allowable force ``M / |ds/dpsi|``
    (MODEL.md) depends on the design; the process loads (force against height
    above BDC) do not. Without a torque capacity only the loads are drawn.
    """
    fig = go.Figure()
    base = problem.press(np.asarray(designs[0][1], dtype=float))
    loads = [
        (name, st.load)
        for name, st in zip(station_names(base), base.stations, strict=True)
        if st.load is not None
    ]
    top = max([ld.contact_height for _, ld in loads] + [rating_height]) * 1.6
    top = min(
        top,
        0.98 * min(_real(problem.press(np.asarray(x, dtype=float)).stroke) for _, x, _ in designs),
    )
    h = np.linspace(0.0, top, 400)
    peak = 0.0
    for k, (name, load) in enumerate(loads):
        F = np.real(load.force(h)) * 1e-3
        peak = max(peak, float(np.max(F)))
        fig.add_trace(
            go.Scatter(
                x=h * 1e3,
                y=F,
                mode="lines",
                name=f"process load, {name}",
                line={"color": STATION_COLORS[k % len(STATION_COLORS)], "width": 2},
                fill="tozeroy",
                opacity=0.8,
                hovertemplate="%{x:.2f} mm above BDC: %{y:.3g} kN<extra>" + name + "</extra>",
            )
        )
    if torque_capacity:
        hh = h[1:]
        ymax = 0.0
        for label, x, style in designs:
            p = problem.press(np.asarray(x, dtype=float))
            allow = np.real(p.allowable_force(p.downstroke_angle(hh), torque_capacity)) * 1e-3
            rated = float(np.real(p.rated_force(torque_capacity, rating_height))) * 1e-3
            ymax = max(ymax, rated)
            fig.add_trace(
                go.Scatter(
                    x=hh * 1e3,
                    y=allow,
                    mode="lines",
                    line=style,
                    name=f"allowable force M/|ds/dψ|, {label}",
                    hovertemplate="%{x:.2f} mm above BDC: %{y:.4g} kN<extra>" + label + "</extra>",
                )
            )
            fig.add_trace(
                go.Scatter(
                    x=[rating_height * 1e3],
                    y=[rated],
                    mode="markers",
                    marker={"color": style["color"], "size": 9, "symbol": "diamond"},
                    name=f"rated force at {rating_height * 1e3:.1f} mm, {label}",
                    hovertemplate="rating point %{x:.1f} mm: %{y:.4g} kN<extra>"
                    + label
                    + "</extra>",
                )
            )
        fig.update_yaxes(range=[0, 1.3 * max(ymax, peak, 1e-9) * 2.0])
        title = (
            f"Process loads under the allowable force curve (torque capacity "
            f"{torque_capacity:.4g} N·m)"
        )
    else:
        title = "Process loads (no torque capacity given: no allowable force curve)"
    fig.update_xaxes(title_text="slide height above BDC [mm]", range=[0, top * 1e3])
    fig.update_yaxes(title_text="slide force [kN]")
    return _layout(fig, height, title)


ENERGY = (
    ("input_work", "input work"),
    ("motor_work", "motor work, no regeneration"),
    ("process_work", "process work"),
    ("friction_work", "friction work"),
    ("flywheel_energy", "flywheel energy demand"),
)


def energy_figure(
    metrics: Sequence[tuple[str, Mapping[str, float], dict]], height: int = 420
) -> go.Figure:
    """Energy per cycle [J] and mechanical efficiency [1] of each design (grouped bars)."""
    fig = make_subplots(
        rows=1,
        cols=2,
        column_widths=[0.78, 0.22],
        horizontal_spacing=0.1,
        subplot_titles=["energy per cycle [J]", "mechanical efficiency [1]"],
    )
    names = [n for _, n in ENERGY]
    for label, m, style in metrics:
        y = [m.get(k, np.nan) for k, _ in ENERGY]
        fig.add_trace(
            go.Bar(
                x=names,
                y=y,
                name=label,
                marker_color=style["color"],
                text=[f"{v:.1f} J" for v in y],
                textposition="outside",
                hovertemplate="%{x}: %{y:.4g} J<extra>" + label + "</extra>",
            ),
            row=1,
            col=1,
        )
        eff = m.get("efficiency", np.nan)
        fig.add_trace(
            go.Bar(
                x=[label],
                y=[eff],
                name=label,
                marker_color=style["color"],
                showlegend=False,
                text=[f"{eff:.3f}"],
                textposition="outside",
                hovertemplate="efficiency %{y:.4f}<extra>" + label + "</extra>",
            ),
            row=1,
            col=2,
        )
    fig.update_yaxes(title_text="energy per cycle [J]", row=1, col=1)
    fig.update_yaxes(
        title_text="efficiency η = process / input work [1]", range=[0, 1.1], row=1, col=2
    )
    fig.update_xaxes(title_text="quantity [J per cycle]", row=1, col=1)
    # the designs' names are the ticks: a category axis, no quantity, no unit
    fig.update_layout(barmode="group")
    return _layout(fig, height)


def _log_safe(y) -> list:
    y = np.asarray(y, dtype=float)
    return [float(v) if np.isfinite(v) and v > 0 else None for v in y]


def convergence_figure(history, height: int = 600) -> go.Figure:
    """Objective and merit, trust radius, violation and KKT residual per iteration."""
    fun = np.asarray(field(history, "fun", []), dtype=float)
    it = np.arange(fun.size)
    accepted = field(history, "accepted")
    acc = np.asarray(accepted, dtype=bool) if accepted is not None else np.ones(it.size, bool)
    fig = make_subplots(
        rows=2,
        cols=2,
        vertical_spacing=0.16,
        horizontal_spacing=0.1,
        subplot_titles=[
            "objective f and l1 merit [1]",
            "trust-region radius [1]",
            "max constraint violation [1]",
            "KKT residual [1]",
        ],
    )
    sym = ["circle" if a else "x" for a in acc]
    fig.add_trace(
        go.Scatter(
            x=it,
            y=fun,
            mode="lines+markers",
            name="objective f",
            marker={"symbol": sym, "size": 7},
            line={"color": "#1f5fa8"},
        ),
        row=1,
        col=1,
    )
    merit = field(history, "merit")
    if merit is not None:
        fig.add_trace(
            go.Scatter(
                x=it,
                y=np.asarray(merit, float),
                mode="lines",
                name="merit",
                line={"color": "#d9480f", "dash": "dot"},
            ),
            row=1,
            col=1,
        )
    for key, name, row, col in (
        ("radius", "trust radius", 1, 2),
        ("max_violation", "max violation", 2, 1),
        ("kkt", "KKT residual", 2, 2),
    ):
        y = field(history, key)
        if y is None:
            continue
        fig.add_trace(
            go.Scatter(
                x=it,
                y=_log_safe(y),
                mode="lines+markers",
                name=name,
                connectgaps=False,
                marker={"symbol": sym, "size": 6},
            ),
            row=row,
            col=col,
        )
        fig.update_yaxes(type="log", exponentformat="power", row=row, col=col)
    labels = {
        (1, 1): "f, merit [1]",
        (1, 2): "radius, scaled variables [1]",
        (2, 1): "violation, scaled [1]",
        (2, 2): "residual, scaled [1]",
    }
    for (r, c), t in labels.items():
        fig.update_yaxes(title_text=t, row=r, col=c)
        fig.update_xaxes(title_text="iteration [1]", row=r, col=c)
    return _layout(fig, height, "Solver convergence (x: rejected step; a gap: zero)")


# ----- the Pareto front ---------------------------------------------------------------
def objective_axis(key: str) -> tuple[str, str, float]:
    """(short label, display unit, factor from SI) of an objective of a front."""
    short = {"delta_a": "Δa", "delta_v": "Δv", "p_loss": "P_loss"}
    label, unit, k = METRICS.get(key, (key, "SI", 1.0))
    return short.get(key, label), unit, k


def axis_title(key: str) -> str:
    """Axis title of an objective of a front: ``"label [unit]"`` (:func:`objective_axis`)."""
    label, unit, _ = objective_axis(key)
    return f"{label} [{unit}]"


def _hover(objectives: Sequence[str], variables: Sequence[tuple[str, str, str]]) -> str:
    """Hover text of a front point: objectives and the design in display units."""
    lines = ["<b>%{text}</b>"]
    for i, key in enumerate(objectives):
        label, unit, _ = objective_axis(key)
        lines.append(f"{label} %{{customdata[{1 + i}]:.4g}} {'' if unit == '1' else unit}")
    for i, (_, label, unit) in enumerate(variables):
        lines.append(f"{label} %{{customdata[{1 + len(objectives) + i}]:.4g}} {unit}")
    return "<br>".join(lines) + "<extra></extra>"


def _front_groups(points):
    """Split the front's points (dicts) into ok / failed index lists."""
    ok = [i for i, p in enumerate(points) if p["ok"] and p["kind"] == "front"]
    bad = [i for i, p in enumerate(points) if not p["ok"] and p["kind"] == "front"]
    return ok, bad


def _customdata(points, idx, objectives, names):
    return [
        [i]
        + [points[i]["objectives"][k] for k in objectives]
        + [points[i]["design"].get(n) for n in names]
        for i in idx
    ]


def _marks(points, knee, chosen):
    out = []
    if knee is not None:
        out.append(("knee point", [knee], KNEE_COLOR, "diamond", 13))
    if chosen is not None:
        out.append(("chosen design", [chosen], CHOSEN_COLOR, "square", 13))
    return out


def pareto_3d_figure(
    points,
    variables,
    objectives=OBJECTIVES,
    knee=None,
    chosen=None,
    initial=None,
    height: int = 600,
) -> go.Figure:
    """The front in three objectives; ``customdata[0]`` is the point's index.

    ``points`` are dicts with ``objectives`` (display units), ``design``, ``label``,
    ``ok`` and ``kind``; ``objectives`` names the three axes.
    """
    names = [v[0] for v in variables]
    kx, ky, kz = objectives
    ok, bad = _front_groups(points)
    hover = _hover(objectives, variables)
    fig = go.Figure()

    def add(idx, name, marker):
        fig.add_trace(
            go.Scatter3d(
                x=[points[i]["objectives"][kx] for i in idx],
                y=[points[i]["objectives"][ky] for i in idx],
                z=[points[i]["objectives"][kz] for i in idx],
                mode="markers",
                name=name,
                marker=marker,
                text=[points[i]["label"] for i in idx],
                customdata=_customdata(points, idx, objectives, names),
                hovertemplate=hover,
            )
        )

    if ok:
        add(
            ok,
            "front point",
            {
                "size": 5,
                "color": [points[i]["objectives"][kz] for i in ok],
                "colorscale": "Viridis",
                "opacity": 0.9,
                "colorbar": {"title": {"text": axis_title(kz)}},
            },
        )
    if bad:
        add(bad, "failed solve", {"size": 5, "color": "#868e96", "symbol": "x"})
    for name, idx, color, symbol, size in _marks(points, knee, chosen):
        add(idx, name, {"size": size * 0.6, "color": color, "symbol": symbol})
    sel = initial if initial is not None else (ok[0] if ok else 0)
    fig.add_trace(
        go.Scatter3d(
            x=[points[sel]["objectives"][kx]],
            y=[points[sel]["objectives"][ky]],
            z=[points[sel]["objectives"][kz]],
            mode="markers",
            name="selected",
            meta=f"selected3d:{kx}:{ky}:{kz}",
            hoverinfo="skip",
            marker={
                "size": 12,
                "color": SELECTED_COLOR,
                "symbol": "circle-open",
                "line": {"color": SELECTED_COLOR, "width": 4},
            },
        )
    )
    fig.update_layout(
        scene={
            "camera": {"eye": {"x": 1.6, "y": 0.75, "z": 0.85}},  # off the box diagonal
            "xaxis": {"title": {"text": axis_title(kx)}},
            "yaxis": {"title": {"text": axis_title(ky)}},
            "zaxis": {"title": {"text": axis_title(kz)}},
        }
    )
    return _layout(fig, height, "Pareto front in three objectives (click a point)")


def pareto_2d_figure(
    points,
    variables,
    objectives=OBJECTIVES,
    knee=None,
    chosen=None,
    initial=None,
    height: int = 430,
) -> go.Figure:
    """The 2-D projections of the front, one panel per pair of objectives (click a point)."""
    names = [v[0] for v in variables]
    pairs = list(combinations(objectives, 2))
    ok, bad = _front_groups(points)
    hover = _hover(objectives, variables)
    fig = make_subplots(rows=1, cols=len(pairs), horizontal_spacing=0.08)
    sel = initial if initial is not None else (ok[0] if ok else 0)
    groups = [
        (ok, "front point", {"size": 8, "color": "#1f5fa8", "opacity": 0.85}),
        (bad, "failed solve", {"size": 8, "color": "#868e96", "symbol": "x"}),
    ]
    groups += [
        (
            idx,
            name,
            {
                "size": size,
                "color": color,
                "symbol": symbol,
                "line": {"color": "white", "width": 1},
            },
        )
        for name, idx, color, symbol, size in _marks(points, knee, chosen)
    ]
    for c, (kx, ky) in enumerate(pairs, start=1):
        for idx, name, marker in groups:
            if not idx:
                continue
            fig.add_trace(
                go.Scatter(
                    x=[points[i]["objectives"][kx] for i in idx],
                    y=[points[i]["objectives"][ky] for i in idx],
                    mode="markers",
                    name=name,
                    legendgroup=name,
                    showlegend=c == 1,
                    marker=marker,
                    text=[points[i]["label"] for i in idx],
                    customdata=_customdata(points, idx, objectives, names),
                    hovertemplate=hover,
                ),
                row=1,
                col=c,
            )
        fig.add_trace(
            go.Scatter(
                x=[points[sel]["objectives"][kx]],
                y=[points[sel]["objectives"][ky]],
                mode="markers",
                name="selected",
                legendgroup="selected",
                showlegend=c == 1,
                meta=f"selected:{kx}:{ky}",
                hoverinfo="skip",
                marker={
                    "size": 17,
                    "symbol": "circle-open",
                    "color": SELECTED_COLOR,
                    "line": {"width": 3, "color": SELECTED_COLOR},
                },
            ),
            row=1,
            col=c,
        )
        fig.update_xaxes(title_text=axis_title(kx), row=1, col=c)
        fig.update_yaxes(title_text=axis_title(ky), row=1, col=c)
    return _layout(fig, height, "Two-objective projections (click a point)")


def parallel_figure(points, variables, objectives=OBJECTIVES, height: int = 440) -> go.Figure:
    """Parallel coordinates of the front: the free design variables and the objectives."""
    ok, _ = _front_groups(points)

    def dim(label, values):
        v = np.array([np.nan if x is None else float(f"{x:.6g}") for x in values])
        # zero up to round-off among larger values: zero, not a 1e-13 tick at the axis end
        v[np.abs(v) <= SNAP * np.nanmax(np.abs(v), initial=0.0)] = 0.0
        d = {"label": label, "values": v, "tickformat": ".5~g"}
        lo, hi = np.nanmin(v), np.nanmax(v)
        if hi - lo <= 1e-6 * max(abs(hi), abs(lo), 1e-12):  # one value: a readable axis
            step = 10.0 ** math.floor(math.log10(0.05 * abs(hi))) if hi else 1.0
            d["range"] = [math.floor(lo / step - 1) * step, math.ceil(hi / step + 1) * step]
        return d

    dims = [dim(f"{n} [{u}]", [points[i]["design"].get(n) for i in ok]) for n, _, u in variables]
    dims += [dim(axis_title(k), [points[i]["objectives"][k] for i in ok]) for k in objectives]
    last = objectives[-1]
    fig = go.Figure(
        go.Parcoords(
            dimensions=dims,
            line={
                "color": [points[i]["objectives"][last] for i in ok],
                "colorscale": "Viridis",
                "showscale": True,
                "colorbar": {"title": {"text": axis_title(last)}},
            },
        )
    )
    fig = _layout(fig, height, "Parallel coordinates of the front (drag along an axis to filter)")
    fig.update_layout(
        margin={"l": 80, "r": 80, "t": fig.layout.margin.t + 30}, height=fig.layout.height + 30
    )
    return fig


def parameter_figure(records: Sequence[Any], height: int | None = None) -> go.Figure:
    """Elasticity of the optimal objective to each model parameter [1] (horizontal bars)."""
    names = [str(field(r, "name")) for r in records]
    el = [float(field(r, "elasticity", np.nan)) for r in records]
    fig = go.Figure(
        go.Bar(
            x=el,
            y=names,
            orientation="h",
            marker_color=["#c92a2a" if v > 0 else "#1f5fa8" for v in el],
            text=[f"{v:+.3g}" for v in el],
            textposition="outside",
            hovertemplate="%{y}: (p / f*) df*/dp = %{x:.4g}<extra></extra>",
        )
    )
    fig.update_xaxes(title_text="elasticity of the optimal objective (p / f*) df*/dp [1]")
    fig.update_yaxes(title_text="model parameter [unit in the table]", autorange="reversed")
    fig = _layout(
        fig,
        height or max(300, 80 + 30 * len(names)),
        "Post-optimal sensitivity to the model parameters (envelope theorem)",
    )
    fig.update_layout(margin={"l": 260})
    return fig


# ----- sensitivity ------------------------------------------------------------------
def elasticity_figure(
    matrix: Array,
    variables: Sequence[str],
    metrics: Sequence[str],
    title: str,
    height: int | None = None,
) -> go.Figure:
    """Heat map of normalised elasticities (p / f) df/dp [1]: rows metrics, columns variables."""
    z = np.asarray(matrix, dtype=float)
    zmax = float(np.nanmax(np.abs(z))) if np.isfinite(z).any() else 1.0
    text = [
        [("" if not np.isfinite(v) else f"{0.0 if abs(v) < 5e-3 else v:.2f}") for v in row]
        for row in z
    ]
    mlabels = [f"{METRICS[m][0]} [{METRICS[m][1]}]" if m in METRICS else m for m in metrics]
    vlabels = [
        f"{VARIABLE_LABELS[v][0]} [{VARIABLE_LABELS[v][1]}]" if v in VARIABLE_LABELS else v
        for v in variables
    ]
    fig = go.Figure(
        go.Heatmap(
            z=z,
            x=vlabels,
            y=mlabels,
            text=text,
            texttemplate="%{text}",
            colorscale="RdBu",
            reversescale=True,
            zmid=0.0,
            zmin=-zmax,
            zmax=zmax,
            colorbar={"title": {"text": "elasticity [1]"}},
            hovertemplate="%{y}<br>w.r.t. %{x}<br>elasticity %{z:.4g} (% per %)<extra></extra>",
        )
    )
    fig.update_xaxes(title_text="design variable [unit as labelled]")
    fig.update_yaxes(title_text="metric [unit as labelled]", autorange="reversed")
    fig = _layout(fig, height or max(320, 60 + 34 * len(metrics)), title)
    fig.update_layout(margin={"l": 330})
    return fig


def screening_figure(records: Sequence[Any]) -> go.Figure:
    """Morris screening: sigma against mu* of each variable, one panel per metric."""
    metrics = list(dict.fromkeys(str(field(r, "metric")) for r in records))
    cols = min(3, len(metrics))
    rows = math.ceil(len(metrics) / cols)
    titles = [f"{METRICS[m][0]} [{METRICS[m][1]}]" if m in METRICS else m for m in metrics]
    fig = make_subplots(
        rows=rows, cols=cols, subplot_titles=titles, vertical_spacing=0.2, horizontal_spacing=0.08
    )
    for i, m in enumerate(metrics):
        recs = [r for r in records if str(field(r, "metric")) == m]
        unit = METRICS[m][1] if m in METRICS else "metric unit"
        r, c = i // cols + 1, i % cols + 1
        fig.add_trace(
            go.Scatter(
                x=[float(field(q, "mu_star")) for q in recs],
                y=[float(field(q, "sigma")) for q in recs],
                text=[str(field(q, "variable")) for q in recs],
                mode="markers+text",
                textposition="top center",
                marker={"size": 10, "color": "#1f5fa8"},
                name=m,
                showlegend=False,
                hovertemplate="%{text}: μ* %{x:.4g}, σ %{y:.4g} " + unit + "<extra></extra>",
            ),
            row=r,
            col=c,
        )
        fig.update_xaxes(
            title_text=f"μ* [{unit} per variable range]", rangemode="tozero", row=r, col=c
        )
        fig.update_yaxes(
            title_text=f"σ [{unit} per variable range]", rangemode="tozero", row=r, col=c
        )
    return _layout(
        fig,
        360 * rows,
        "Morris screening over the design space (μ*: mean |elementary effect|, σ: its spread)",
    )
