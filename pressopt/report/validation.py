"""The figures and the page of a validation against a recording (plotly)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .._typing import Array
from ..units import TWO_PI
from ..validation.compare import slide_load
from ..validation.recording import Recording
from ..validation.summary import CLAIM_PCT, SPECTRUM_DISPLAY, format_summary


def _mean_by_angle(theta: Array, x: Array, n: int = 360) -> tuple[Array, Array]:
    """Mean of ``x`` in ``n`` crank-angle bins over [0, 2 pi) [deg, unit of x]."""
    k = np.floor(np.mod(theta, TWO_PI) / TWO_PI * n).astype(int) % n
    cnt = np.bincount(k, minlength=n)
    tot = np.bincount(k, weights=x, minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = tot / cnt
    deg = (np.arange(n) + 0.5) * 360.0 / n
    ok = cnt > 0
    return deg[ok], m[ok]


def figure_list(res: dict) -> list[tuple[str, object, str]]:
    """The figures of a validation as ``(key, plotly figure, caption)``: overlays with their
    residuals, the crank speed, the harmonics and the spectrum, the residuals of the
    calibrations."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    press = res["_press"]
    motion, comps = res["_motion"], res["_comparisons"]
    cals = res.get("_calibrations", {})
    rec = res["_recording"]
    figs: list[tuple[str, object, str]] = []
    scale = {
        "displacement": (1e3, "mm"),
        "acceleration": (1.0, "m/s^2"),
        "torque": (1.0, "N m"),
        "current": (1.0, "A"),
    }
    model_name = {"current": "model: crank torque / K + i0"}
    for name, c in comps.items():
        k, unit = scale[name]
        deg = np.degrees(c.theta)
        fig = make_subplots(rows=2, cols=1, row_heights=[0.68, 0.32], vertical_spacing=0.16)
        for j in range(len(c.cycles)):
            fig.add_trace(
                go.Scatter(
                    x=deg,
                    y=k * c.measured[j],
                    mode="lines",
                    line=dict(width=0.6, color="rgba(31,119,180,0.35)"),
                    name="measured, each cycle",
                    legendgroup="cyc",
                    showlegend=j == 0,
                ),
                1,
                1,
            )
        fig.add_trace(
            go.Scatter(
                x=deg,
                y=k * c.measured.mean(0),
                name="measured, mean cycle",
                line=dict(color="#1f77b4"),
            ),
            1,
            1,
        )
        fig.add_trace(
            go.Scatter(
                x=deg,
                y=k * c.model.mean(0),
                name=model_name.get(name, "model at the measured speed"),
                line=dict(color="#d62728", dash="dash"),
            ),
            1,
            1,
        )
        fig.add_trace(
            go.Scatter(
                x=deg,
                y=100 * c.mean_deviation / c.peak,
                name="residual, mean cycle",
                line=dict(color="#2ca02c"),
            ),
            2,
            1,
        )
        for y in (-CLAIM_PCT, CLAIM_PCT):
            fig.add_hline(y=y, line=dict(color="grey", dash="dot"), row=2, col=1)
        fig.update_yaxes(title_text=f"{name} [{unit}]", row=1, col=1)
        fig.update_yaxes(title_text="residual [% of peak]", row=2, col=1)
        for row in (1, 2):
            fig.update_xaxes(
                title_text="crank angle from TDC [deg]", range=[0, 360], row=row, col=1
            )
        fig.update_layout(
            title=f"{name.capitalize()}: {len(c.cycles)} cycles against the model "
            f"(RMS {c.rms_pct.mean():.2f} %, peak {c.peak_pct.mean():.2f} %)",
            height=560,
            template="plotly_white",
        )
        what = {
            "current": "The motor current against the model's crank torque through the "
            "motor constant K (calibrated or given), no-load current removed; "
            "below, the residual."
        }.get(
            name,
            f"The measured {name} of each cycle, resampled to crank angle, against the "
            f"model at the measured crank motion; below, the residual of the mean cycle "
            f"with the source study's 5 % band.",
        )
        figs.append((name, fig, what))
    fig = go.Figure()
    grid = np.arange(360)
    for k in motion.cycles:
        tt = motion.time_at(TWO_PI * k + np.radians(grid))
        fig.add_trace(
            go.Scatter(x=grid, y=motion.speed(tt) * 30 / math.pi, mode="lines", name=f"cycle {k}")
        )
    fig.add_hline(
        y=float(press.omega) * 30 / math.pi,
        line=dict(dash="dash", color="grey"),
        annotation_text="model speed",
    )
    fig.update_layout(
        title=f"Crank speed recovered from the {motion.source}",
        height=380,
        xaxis_title="crank angle from TDC [deg]",
        yaxis_title="crank speed [rpm]",
        template="plotly_white",
    )
    figs.append(
        (
            "speed",
            fig,
            "The crank speed of each cycle, the derivative of the recovered crank angle.",
        )
    )
    sp = res.get("_spectrum")
    if sp is not None:
        u, k = SPECTRUM_DISPLAY[sp.name]
        fig = go.Figure(
            [
                go.Bar(x=sp.orders, y=k * sp.measured, name="measured"),
                go.Bar(x=sp.orders, y=k * sp.model, name="model at the measured speed"),
                go.Bar(x=sp.orders, y=k * sp.model_constant, name="model at constant mean speed"),
            ]
        )
        fig.update_layout(
            title=f"{sp.name.capitalize()} harmonics of the crank frequency (order analysis)",
            barmode="group",
            height=380,
            xaxis_title="crank order [1]",
            yaxis=dict(title=f"amplitude [{u}]", type="log"),
            template="plotly_white",
        )
        figs.append(
            (
                "harmonics",
                fig,
                "Amplitudes of the crank orders: the signal resampled to "
                "crank angle over whole cycles.",
            )
        )
        fig = go.Figure(
            [
                go.Scatter(x=sp.f, y=k * k * sp.psd, name="measured"),
                go.Scatter(x=sp.f, y=k * k * sp.residual_psd, name="measured - model"),
            ]
        )
        fig.add_vline(
            x=sp.f_min, line=dict(dash="dot", color="grey"), annotation_text="model harmonics end"
        )
        fig.add_vline(
            x=sp.residual_peak,
            line=dict(dash="dash", color="#d62728"),
            annotation_text=f"residual peak {sp.residual_peak:.1f} Hz",
        )
        psd_unit = "(m/s^2)^2" if u == "m/s^2" else f"{u}^2"
        fig.update_layout(
            title=f"{sp.name.capitalize()} spectrum (Welch, Hann window)",
            height=420,
            xaxis_title="frequency [Hz]",
            yaxis=dict(title=f"PSD [{psd_unit}/Hz]", type="log"),
            template="plotly_white",
        )
        figs.append(
            (
                "spectrum",
                fig,
                f"Welch spectra of the {sp.name} and of its residual: "
                f"what lies above the model's harmonics is vibration the "
                f"rigid model does not contain.",
            )
        )
    cal = cals.get("displacement")
    if cal is not None and cal.residual is not None:
        th = motion.angle(rec.t)
        fig = go.Figure()
        if "compliance" in cal.names:
            load = slide_load(press, motion, rec.t)
            defl = -cal.x["compliance"] * cal.x["gain"] * load
            d0, r0 = _mean_by_angle(th, cal.residual + defl)
            fig.add_trace(
                go.Scatter(
                    x=d0,
                    y=1e6 * r0,
                    mode="markers",
                    marker=dict(size=4, color="#7f7f7f"),
                    name="measured - calibrated rigid model",
                )
            )
            dl, pl = _mean_by_angle(th, defl)
            fig.add_trace(
                go.Scatter(
                    x=dl,
                    y=1e6 * pl,
                    name="fitted deflection -P/k",
                    line=dict(color="#9467bd", width=2.5),
                )
            )
            title = (
                f"Displacement under load: the slide stops short by up to "
                f"{1e6 * float(np.max(-defl)):.0f} µm (k = "
                f"{1e-6 / cal.x['compliance']:.0f} kN/mm)"
                if cal.x["compliance"] > 0
                else "Displacement under load: no deflection the recording can tell"
            )
            caption = (
                "Mean displacement residual over the cycles (1 deg bins) of the "
                "calibrated drive without its deflection (dots), the fitted deflection "
                "of frame and drive under the slide load P (line), and the residual "
                "left after the calibration."
            )
        else:
            d0, r0 = _mean_by_angle(th, cal.start_residual)
            fig.add_trace(
                go.Scatter(x=d0, y=1e6 * r0, name="before calibration", line=dict(color="#7f7f7f"))
            )
            title = "Displacement residual before and after the calibration"
            caption = (
                "Mean displacement residual over the cycles (1 deg bins) before and "
                "after the least-squares calibration."
            )
        d1, r1 = _mean_by_angle(th, cal.residual)
        fig.add_trace(
            go.Scatter(
                x=d1, y=1e6 * r1, name="after calibration", line=dict(color="#2ca02c", width=1)
            )
        )
        fig.update_layout(
            title=title + f"; residual RMS {1e6 * cal.sigma:.1f} µm",
            height=420,
            xaxis=dict(title="crank angle from TDC [deg]", range=[0, 360]),
            yaxis_title="measured - model [µm]",
            template="plotly_white",
        )
        figs.append(("calibration", fig, caption))
    return figs


def validation_figures(press, rec: Recording, res: dict) -> list:
    """Plotly figures of a validation (:func:`figure_list` without keys and captions)."""
    res = {"_press": press, "_recording": rec, **res}
    return [f for _, f, _ in figure_list(res)]


def write_validation_page(path: str | Path, press, rec: Recording, res: dict) -> Path:
    """One self-contained HTML page of a validation (plotly.js embedded)."""
    from html import escape

    path = Path(path)
    figs = validation_figures(press, rec, res)
    parts = [
        f"<h1>Validation: {escape(Path(rec.path).name)}</h1>",
        "<pre>" + escape(format_summary(res)) + "</pre>",
        "<h2>The source study's claim</h2><ul>"
        + "".join(f"<li>{escape(n)}</li>" for n in res["claim"])
        + "</ul>",
    ]
    for j, fig in enumerate(figs):
        parts.append(fig.to_html(full_html=False, include_plotlyjs=(j == 0)))
    path.write_text(
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>pressopt "
        "validation</title><style>body{font-family:sans-serif;max-width:1100px;"
        "margin:auto}pre{white-space:pre-wrap}</style></head><body>"
        + "\n".join(parts)
        + "</body></html>"
    )
    return path
