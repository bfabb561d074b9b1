"""The servo page of a study: the optimised crank motion against constant speed.

One self-contained HTML file (``servo.html`` beside the study's ``report.html``),
offline like the main report (plotly.js embedded, nothing fetched): the status of the
solve; the profile against constant speed; the motor torque over one cycle's time
against the motor's limits; the operating points on the motor's torque–speed envelope;
the RMS and energy figures; the multipliers of the active limits.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from pathlib import Path

import numpy as np
import plotly.graph_objects as go

from .html import CSS, PLOTLY_CONFIG, esc, num, table

__all__ = ["write_servo_report", "render_servo", "servo_curves", "servo_section", "MEASURE_ROWS"]

RPM = 30.0 / math.pi
#: measures of the table: (key, label, unit, scale from SI)
MEASURE_ROWS = (
    ("peak_torque", "peak motor torque", "N·m", 1.0),
    ("rms_torque", "RMS motor torque (time average)", "N·m", 1.0),
    ("torque_bound", "lower bound of the peak torque, net work / (2π i)", "N·m", 1.0),
    ("peak_speed", "peak motor speed", "rpm", RPM),
    ("peak_power", "peak motor power", "W", 1.0),
    ("drawn_energy", "energy drawn per cycle (no regeneration)", "J", 1.0),
    ("net_energy", "net energy per cycle (full regeneration)", "J", 1.0),
    ("process_work", "process work per cycle", "J", 1.0),
    ("friction_work", "friction work per cycle", "J", 1.0),
    ("strokes_per_minute", "strokes per minute", "1/min", 1.0),
    ("cycle_time", "cycle time", "s", 1.0),
    ("min_crank_speed", "lowest crank speed", "rpm", RPM),
    ("contact_speed_0", "slide speed at die contact, station 0", "m/s", 1.0),
    ("contact_speed_1", "slide speed at die contact, station 1", "m/s", 1.0),
    ("contact_speed_2", "slide speed at die contact, station 2", "m/s", 1.0),
    ("feed_time", "feed time (every punch above the feed height)", "s", 1.0),
    ("dwell_time", "dwell near BDC", "s", 1.0),
    ("pendulum_stroke", "pendulum stroke (slide above BDC at the reversals)", "mm", 1e3),
    ("swing", "swing of the crank (pendulum)", "deg", 180.0 / math.pi),
)


def servo_curves(job, n: int = 3601) -> dict:
    """Crank angle, time, crank speed and motor torque over one cycle of the optimum and
    of constant speed (SI)."""
    prob, res = job.problem, job.result
    th = np.linspace(0.0, 2 * np.pi, n)
    out = {}
    for key, x in (("optimum", res.x), ("constant", prob.constant())):
        press, y = prob.split(x)
        wd, _ = prob.profile.motion(th, y)
        out[key] = {
            # pendulum: th are the swing's phases; the crank angle follows from them
            "theta": prob.profile.angle(th) if prob.pendulum else th,
            "time": np.ravel(prob.profile.time(th, y)),
            "speed": np.ravel(wd),
            "torque": np.ravel(prob.torque(x, th)),
        }
    return out


def _fig_html(fig: go.Figure, fig_id: str, caption: str) -> str:
    spec = json.dumps(json.loads(fig.to_json()), allow_nan=False).replace("</", "<\\/")
    height = fig.layout.height or 420
    return (
        f'<figure class="plot"><div id="{fig_id}" class="plotly-graph-div" '
        f'style="height:{int(height)}px;width:100%"></div>'
        f"<figcaption>{esc(caption)}</figcaption></figure>\n"
        f"<script>(function(){{var s={spec};Plotly.newPlot({json.dumps(fig_id)},"
        f"s.data,s.layout,{json.dumps(PLOTLY_CONFIG)});}})();</script>\n"
    )


def _figures(job, curves) -> list[str]:
    m = job.study.servo.motor
    opt, const = curves["optimum"], curves["constant"]
    figs = []
    f = go.Figure()
    f.add_scatter(
        x=np.degrees(const["theta"]),
        y=const["speed"] * RPM,
        name="constant speed",
        line={"dash": "dash", "color": "#888"},
    )
    f.add_scatter(
        x=np.degrees(opt["theta"]),
        y=opt["speed"] * RPM,
        name="optimised profile",
        line={"color": "#1f5fa8"},
    )
    pr, knots = job.result.profile, job.result.profile.knots
    pendulum = job.problem.pendulum
    f.add_scatter(
        x=np.degrees(pr.angle(knots) if pendulum else knots),
        y=(pr.motion(knots, job.result.values)[0] if pendulum else pr.speed_of(job.result.values))
        * RPM,
        mode="markers",
        name="knots",
        marker={"size": 6, "color": "#1f5fa8"},
    )
    f.update_layout(
        height=380,
        xaxis_title="crank angle from TDC [deg]",
        yaxis_title="crank speed [rpm]",
        margin={"t": 30},
    )
    figs.append(
        _fig_html(
            f,
            "servo-profile",
            "The crank speed over the crank angle: the "
            "optimised profile (its knots marked) against constant speed at "
            "the same strokes per minute."
            + (
                " Pendulum mode: the crank swings forward (speed > 0) and back (< 0); "
                "'constant speed' is the harmonic swing, a constant phase speed."
                if pendulum
                else ""
            ),
        )
    )
    f = go.Figure()
    f.add_scatter(
        x=const["time"],
        y=const["torque"],
        name="constant speed",
        line={"dash": "dash", "color": "#888"},
    )
    f.add_scatter(
        x=opt["time"], y=opt["torque"], name="optimised profile", line={"color": "#1f5fa8"}
    )
    T = float(opt["time"][-1])
    for lim, name, dash in (
        (m.peak_torque, "peak torque limit", "dot"),
        (m.rms_torque, "RMS torque limit", "dashdot"),
    ):
        if math.isfinite(lim):
            for sgn in (1, -1):
                f.add_scatter(
                    x=[0, T],
                    y=[sgn * lim] * 2,
                    mode="lines",
                    name=name,
                    showlegend=sgn > 0,
                    line={"dash": dash, "color": "#c0392b"},
                )
    f.update_layout(
        height=400,
        xaxis_title="time from TDC [s]",
        yaxis_title="motor torque [N·m]",
        margin={"t": 30},
    )
    figs.append(
        _fig_html(
            f, "servo-torque", "Motor torque over one cycle's time against the motor's limits."
        )
    )
    f = go.Figure()
    for key, style, name in (
        ("constant", {"color": "#888", "size": 3}, "constant speed"),
        ("optimum", {"color": "#1f5fa8", "size": 3}, "optimised profile"),
    ):
        c = curves[key]
        f.add_scatter(
            x=c["speed"] * m.ratio * RPM,
            y=np.abs(c["torque"]),
            mode="markers",
            marker=style,
            name=name,
        )
    if m.envelope is not None:
        w, tq = m.envelope
        f.add_scatter(
            x=np.asarray(w) * RPM,
            y=tq,
            mode="lines",
            name="torque–speed envelope",
            line={"color": "#c0392b"},
        )
    elif math.isfinite(m.peak_torque):
        top = (
            m.max_speed
            if math.isfinite(m.max_speed)
            else float(np.max(curves["optimum"]["speed"]) * m.ratio * 1.1)
        )
        f.add_scatter(
            x=[0, top * RPM],
            y=[m.peak_torque] * 2,
            mode="lines",
            name="peak torque",
            line={"color": "#c0392b"},
        )
    if math.isfinite(m.max_speed):
        f.add_vline(x=m.max_speed * RPM, line_dash="dot", line_color="#c0392b")
    f.update_layout(
        height=400,
        xaxis_title="motor speed [rpm]",
        yaxis_title="|motor torque| [N·m]",
        margin={"t": 30},
    )
    figs.append(
        _fig_html(
            f,
            "servo-envelope",
            "The operating points of one cycle on the "
            "motor's torque–speed plane, with its envelope (or peak torque) "
            "and speed limit.",
        )
    )
    front = getattr(job, "front", None) or []
    if front:
        figs.append(_front_figure(front, m))
    return figs


def _front_figure(front: list, motor) -> str:
    """The least RMS motor torque over the strokes per minute (the servo front)."""
    f = go.Figure()
    ok = [p for p in front if p["feasible"] and p.get("rms_torque") is not None]
    bad = [p for p in front if not p["feasible"] and p.get("rms_torque") is not None]
    f.add_scatter(
        x=[p["strokes_per_minute"] for p in ok],
        y=[p["rms_torque"] for p in ok],
        mode="lines+markers",
        name="least RMS torque (limits met)",
        line={"color": "#1f5fa8"},
        text=[f"peak {p['peak_torque']:.4g} N·m" for p in ok],
    )
    if bad:
        f.add_scatter(
            x=[p["strokes_per_minute"] for p in bad],
            y=[p["rms_torque"] for p in bad],
            mode="markers",
            name="no profile meets the limits",
            marker={"symbol": "x", "size": 9, "color": "#c0392b"},
            text=[p["message"] for p in bad],
        )
    if math.isfinite(motor.rms_torque):
        xs = [p["strokes_per_minute"] for p in front]
        f.add_scatter(
            x=[min(xs), max(xs)],
            y=[motor.rms_torque] * 2,
            mode="lines",
            name="RMS torque limit",
            line={"dash": "dashdot", "color": "#c0392b"},
        )
    f.update_layout(
        height=380,
        xaxis_title="strokes per minute [1/min]",
        yaxis_title="least RMS motor torque [N·m]",
        margin={"t": 30},
    )
    return _fig_html(
        f,
        "servo-front",
        "The front of strokes per minute against the least RMS motor torque: each point "
        "an optimised profile at that cycle time under the motor's limits (RMS torque "
        "as the objective); the motor's continuous-torque limit shown.",
    )


def measures_table(m: dict, c: dict, keys=None, base: str = "constant speed", relabel=None) -> str:
    """The measures of :data:`MEASURE_ROWS` found in ``m`` (the optimum's, SI) beside
    ``c`` (those of ``base``, constant speed or the harmonic swing) in their display
    units; ``keys``: only these; ``relabel``: other labels by key."""
    rows = []
    for key, label, unit, sc in MEASURE_ROWS:
        if key not in m or (keys is not None and key not in keys):
            continue
        label = (relabel or {}).get(key, label)
        rows.append([label, unit, num(m[key] * sc), num(c.get(key, float("nan")) * sc)])
    return table(["measure", "unit", "optimised", base], rows, numeric=(2, 3))


def limits_table(act: list[dict], head: str = "limit") -> str:
    """The active limits (:func:`~pressopt.design.servo_problem.active_limits`): value,
    bound and multiplier."""
    return table(
        [head, "value", "bound", "multiplier"],
        [[a["limit"], num(a["value"]), num(a["bound"]), num(a["multiplier"])] for a in act],
        numeric=(1, 2, 3),
    )


def render_servo(job) -> str:
    """The servo page as a string."""
    import plotly.offline

    from ..design.servo_problem import active_limits

    res, prob, s = job.result, job.problem, job.study.servo
    m, c = res.measures, res.constant
    measures = measures_table(m, c)
    act = active_limits(prob, res)
    limits = limits_table(act) if act else "<p>No limit is active at the optimum.</p>"
    mot = s.motor
    motor_rows = [
        ["gear ratio", num(mot.ratio)],
        ["rotor inertia [kg·m²]", num(mot.rotor_inertia)],
        ["shaft and gear inertia [kg·m²]", num(mot.shaft_inertia)],
        [
            "gear efficiency (motoring / regenerating)",
            f"{num(mot.efficiency)} / {num(mot.eta_regen)}",
        ],
        ["peak torque [N·m]", num(mot.peak_torque)],
        ["RMS torque [N·m]", num(mot.rms_torque)],
        ["max speed [rpm]", num(mot.max_speed * RPM)],
    ]
    curves = servo_curves(job)
    figs = "".join(_figures(job, curves))
    ok = "ok" if res.feasible else "failed"
    generated = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>pressopt servo: {esc(job.study.name)}</title>
<style>{CSS}</style>
<script id="plotly-js">{plotly.offline.get_plotlyjs()}</script>
</head>
<body>
<header><h1>Servo drive: {esc(job.study.name)}</h1>
<p class="meta">generated {generated}; the main report of the study is report.html</p>
</header>
<main>
<section id="servo-status"><h2>Profile optimisation</h2>
<p class="{ok}">{esc(res.message)}</p>
<p>{prob.n} parameters ({res.profile.knots.size} knots placed by the process events
{"and the feedforward shape" if res.profile.basis is not None else ""}), objective
{esc(s.objective)}, {num(60.0 / prob.cycle_time)} strokes per minute, solved in
{num(res.seconds, 3)} s.</p></section>
<section id="servo-motor"><h2>Motor and gear</h2>
{table(["", "value"], motor_rows, numeric=(1,))}</section>
<section id="servo-figures"><h2>Motion and torque</h2>
{figs}</section>
<section id="servo-measures"><h2>RMS, energy and process figures</h2>
{measures}</section>
<section id="servo-limits"><h2>Active limits</h2>
<p>The multiplier of a limit is the rate at which the objective falls per unit of
relaxed limit.</p>
{limits}</section>
</main>
</body>
</html>
"""


def write_servo_report(path: Path, job) -> Path:
    """Write the servo page of a solved ``job`` to ``path`` (replaced whole, never half
    written); its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = render_servo(job)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    return path


#: the figures of the study report's servo section: measure key of MEASURE_ROWS
SECTION_ROWS = (
    "peak_torque",
    "rms_torque",
    "torque_bound",
    "peak_speed",
    "peak_power",
    "drawn_energy",
    "net_energy",
    "strokes_per_minute",
)


def servo_section(page) -> str:
    """The study report's section on the servo motion profile (``page.ctx.servo``: the
    summary of servo.json): the optimised profile's figures beside constant speed (or
    the harmonic swing), the active limits, the front, and links to its own page and cam
    table, which the same run writes beside the report."""
    sv = page.ctx.servo
    m, c = sv.get("optimum") or {}, sv.get("constant_speed") or {}
    pendulum = (sv.get("settings") or {}).get("mode") == "pendulum"
    base = "harmonic swing" if pendulum else "constant speed"
    relabel = (
        {"torque_bound": "lower bound of the peak torque, net work / (i × crank travel)"}
        if pendulum
        else None
    )
    parts = [measures_table(m, c, SECTION_ROWS, base, relabel)]
    act = sv.get("active_limits") or []
    if act:
        parts.append(limits_table(act, "active limit"))
    front = sv.get("front") or []
    if front:
        parts.append(
            table(
                ["strokes per minute", "least RMS motor torque [N·m]", "converged"],
                [
                    [
                        num(p["strokes_per_minute"]),
                        num(p.get("rms_torque")),
                        num(bool(p.get("converged"))),
                    ]
                    for p in front
                ],
                numeric=(0, 1),
            )
        )
    status = esc(str(sv.get("status", "")))
    state = "a feasible profile" if sv.get("feasible") else "no feasible profile"
    intro = (
        f"The crank's motion profile optimised under the motor's limits ({status}: "
        f"{state}, {int((sv.get('settings') or {}).get('parameters', 0))} parameters). "
        "The profile's curves, the torque–speed envelope and the motor torque over time "
        'are on <a href="servo.html">its own page</a>; the electronic cam table is '
        '<a href="servo_cam.csv">servo_cam.csv</a>.'
    )
    return page.section("servo", "Servo motion profile", "".join(parts), intro)
