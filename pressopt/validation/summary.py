"""Everything for one recording (:func:`validate`), the source study's claim of deviations
below 5 %, the summary, and the study report's validation section."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import StudyError
from ..units import TWO_PI
from .calibrate import Calibration, calibrate, calibrate_torque, compare_current, stiffness_interval
from .compare import SIGNAL_UNITS, SignalComparison, compare, spectrum
from .motion import CrankMotion, crank_motion, slide_derivatives
from .recording import Recording, read_recording

# ----- the source study's claim, a summary, the command line -----------------------------------
CLAIM_PCT = 5.0  # the source study: "deviations below 5 % compared to simulation data"


def claim_notes(
    press, comparisons: dict[str, SignalComparison] | None = None, motion: CrankMotion | None = None
) -> list[str]:
    """What the source study's "deviations below 5 %" means on each signal of this drive.

    The study names neither the norm (RMS or peak) nor the reference (peak, stroke, local
    value); here deviations are in % of the model's peak over the cycle.
    """
    stroke = float(press.stroke)
    theta = np.linspace(0, TWO_PI, 3601)
    s, s1, s2 = slide_derivatives(press.geometry, theta, 2)
    w = float(press.omega)
    a_peak = float(np.max(np.abs(s2))) * w * w
    tol = CLAIM_PCT / 100
    phase = tol * float(np.max(s)) / float(np.max(np.abs(s1)))
    notes = [
        f"Displacement: 5 % of the model's peak is {1e3 * tol * float(np.max(s)):.2f} mm on a "
        f"{1e3 * stroke:.2f} mm stroke; a crank phase error of {math.degrees(phase):.1f} deg "
        f"alone stays below it (at the largest ds/dtheta), so a displacement within 5 % "
        f"says little about the model's acceleration.",
        f"Acceleration: 5 % of the model's peak |a| = {a_peak:.1f} m/s^2 at "
        f"{w * 30 / math.pi:.0f} rpm is {tol * a_peak:.2f} m/s^2; any frame or belt "
        f"vibration larger than that fails the claim although the rigid model (which has "
        f"none) is right about the rigid motion: compare the order harmonics for that.",
    ]
    if motion is not None and motion.source == "displacement":
        notes.append(
            "The crank motion was recovered from the displacement itself, so the "
            "displacement deviation is small by construction; an encoder is needed "
            "to test the displacement model independently."
        )
    for name, c in (comparisons or {}).items():
        ok = c.rms_pct.mean() < CLAIM_PCT
        okp = c.peak_pct.mean() < CLAIM_PCT
        notes.append(
            f"{name.capitalize()} of this recording: RMS deviation "
            f"{c.rms_pct.mean():.2f} % ({'below' if ok else 'above'} 5 %), peak "
            f"deviation {c.peak_pct.mean():.2f} % ({'below' if okp else 'above'} 5 %) "
            f"of the model's peak, largest at "
            f"{math.degrees(c.mean_worst_angle):.0f} deg after TDC."
        )
    return notes


#: channel of the spectrum -> (display unit, factor from SI) for the summary and the figures
SPECTRUM_DISPLAY: dict[str, tuple[str, float]] = {
    "acceleration": ("m/s^2", 1.0),
    "displacement": ("mm", 1e3),
}

#: calibrated parameter -> (label, display unit, factor from SI) for the report and summary
PARAMETER_DISPLAY: dict[str, tuple[str, str, float]] = {
    "e": ("offset e", "mm", 1e3),
    "l": ("rod length l", "mm", 1e3),
    "r": ("crank radius r", "mm", 1e3),
    "gain": ("potentiometer gain", "1", 1.0),
    "zero": ("potentiometer zero", "mm", 1e3),
    "phase": ("encoder phase to TDC", "deg", 180.0 / math.pi),
    "compliance": ("compliance of frame and drive 1/k", "µm/kN", 1e9),
    "stiffness": ("stiffness of frame and drive k", "kN/mm", 1e-6),
    "friction": ("friction factor on the study's coefficients", "1", 1.0),
    "flywheel": ("flywheel inertia", "kg·m²", 1.0),
    "torque_zero": ("torque sensor zero", "N·m", 1.0),
    "motor_constant": ("crank torque per motor current K", "N·m/A", 1.0),
    "current_zero": ("no-load current i₀", "A", 1.0),
}
#: SI unit of each calibrated parameter (validation.json)
PARAMETER_SI = {
    "e": "m",
    "l": "m",
    "r": "m",
    "gain": "1",
    "zero": "m",
    "phase": "rad",
    "compliance": "m/N",
    "stiffness": "N/m",
    "friction": "1",
    "flywheel": "kg*m^2",
    "torque_zero": "N*m",
    "motor_constant": "N*m/A",
    "current_zero": "A",
}


def _cal_json(cal: Calibration, study: dict[str, float] | None = None) -> dict:
    out = {
        k: {
            "value": cal.x[k],
            "stderr": cal.stderr[k],
            "ci95": list(cal.interval(k)),
            "unit": PARAMETER_SI[k],
            "fitted": True,
        }
        for k in cal.names
    }
    for k, v in cal.fixed.items():
        out[k] = {
            "value": v,
            "stderr": None,
            "ci95": None,
            "unit": PARAMETER_SI[k],
            "fitted": False,
        }
    for k, v in (study or {}).items():
        if k in out:
            out[k]["study"] = v
    return out


def validate(
    press,
    rec: Recording,
    knots_per_rev: int | str = "auto",
    calibration: bool = False,
    orders: int = 20,
    motor_constant: float | None = None,
) -> dict:
    """Everything at once: motion, comparison, spectrum, optional calibration (JSON-able).

    Keys starting with ``_`` hold the objects behind the figures (not JSON). With
    ``calibration`` and an encoder the displacement fit includes the compliance of the
    frame and drive when station 0 has a process load; a motor current channel is compared
    with the crank torque through ``motor_constant`` [N m/A] (fitted when ``None``).
    """
    motion = crank_motion(rec, press, knots_per_rev=knots_per_rev)
    comps = compare(rec, press, motion)
    current = None
    if rec.current is not None:
        comps["current"], current = compare_current(rec, press, motion, motor_constant)
    out: dict = {
        "recording": {
            "path": rec.path,
            "samples": len(rec),
            "fs": rec.fs,
            "duration": rec.duration,
            "channels": {k: rec.units.get(k, "") for k in rec.channels},
            "gaps": [{"sample": i, "line": ln, "lost": k} for i, k, ln in rec.gaps],
        },
        "motion": {
            "source": motion.source,
            "offset_deg": math.degrees(motion.offset),
            "mean_speed_rpm": motion.mean_speed * 30 / math.pi,
            "model_speed_rpm": float(press.omega) * 30 / math.pi,
            "cycles": len(motion.cycles),
            "knots_per_rev": motion.knots_per_rev,
            "speed_fluctuation": [float(x) for x in motion.speed_fluctuation()],
            "first_tdc_s": float(motion.tdc_times[0]) if len(motion.cycles) else None,
            "sensor_gain": motion.gain,
            "sensor_zero_mm": None if motion.zero is None else 1e3 * motion.zero,
            "fit_rms_mm": None if motion.residual is None else 1e3 * motion.residual,
        },
        "comparison": {
            k: {
                **c.summary(),
                "rms_pct_per_cycle": c.rms_pct.tolist(),
                "peak_pct_per_cycle": c.peak_pct.tolist(),
                "worst_angle_deg_per_cycle": np.degrees(c.worst_angle).tolist(),
            }
            for k, c in comps.items()
        },
        "claim": claim_notes(press, comps, motion),
        "notes": [
            f"{k} samples lost before sample index {i} (line {ln}): the file has no time "
            f"column; the samples after the gap are re-timed by the "
            f"{'encoder' if rec.encoder is not None else 'crank angle'}'s jump (the Welch "
            f"spectrum joins the samples across it)"
            for i, k, ln in rec.gaps
        ],
    }
    channel = (
        "acceleration"
        if rec.acceleration is not None
        else ("displacement" if rec.displacement is not None else None)
    )
    if channel == "displacement":
        out["notes"].append(
            "the harmonics and the residual spectrum are of the displacement: the recording "
            "has no acceleration channel (a vibration shows in it smaller by (2 pi f)^2)"
            + (
                f"; the crank motion was fitted to the same signal, so a residual below about "
                f"{motion.knots_per_rev / 2 * motion.mean_speed / TWO_PI:.3g} Hz "
                f"({motion.knots_per_rev // 2} crank orders) is partly taken up by the fitted "
                f"speed"
                if motion.source == "displacement"
                else ""
            )
        )
    if channel is not None:
        sp = spectrum(rec, press, motion, name=channel, orders=orders)
        out["spectrum"] = {
            "channel": channel,
            "unit": SIGNAL_UNITS[channel],
            "crank_frequency_hz": sp.crank_frequency,
            "orders": sp.orders.tolist(),
            "measured": sp.measured.tolist(),
            "model": sp.model.tolist(),
            "model_constant_speed": sp.model_constant.tolist(),
            "dominant_hz": sp.dominant.tolist(),
            "model_harmonics_end_hz": sp.f_min,
            "residual_peak_hz": sp.residual_peak,
            "beyond_peak_hz": sp.beyond_peak,
            "beyond_rms": sp.beyond_rms,
            "residual_rms": sp.residual_rms,
        }
        out["_spectrum"] = sp
    study_values = {
        "e": float(press.e),
        "l": float(press.l),
        "r": float(press.r),
        "flywheel": float(press.masses.flywheel),
        "friction": 1.0,
        "gain": 1.0,
        "zero": 0.0,
        "compliance": 0.0,
    }
    cals: dict[str, Calibration] = {}
    angle = rec.encoder is not None or rec.angle is not None
    if calibration and not (angle and rec.displacement is not None):
        why = (
            "the recording has no displacement channel"
            if rec.displacement is None
            else "the recording has no encoder or crank-angle channel, and the crank angle "
            "recovered from the displacement cannot test the displacement it was fitted to"
        )
        out["notes"].append(
            f"calibration: the displacement calibration (e, l, sensor gain and "
            f"zero, encoder phase, compliance) is not done: {why}"
            + ("; the torque calibration is" if rec.torque is not None else "")
        )
    if calibration and angle and rec.displacement is not None:
        params = ("e", "l", "gain", "zero", "phase")
        if press.stations[0].load is not None:
            params += ("compliance",)
        cal = calibrate(rec, press, motion, params=params)
        cals["displacement"] = cal
        out["calibration"] = _cal_json(cal, study_values)
        out["calibration"]["_sigma"] = cal.sigma
        if "compliance" in cal.names:
            k, lo, hi = stiffness_interval(cal)
            out["calibration"]["stiffness"] = {
                "value": k,
                "stderr": None,
                "ci95": [lo, hi],
                "unit": "N/m",
                "fitted": True,
                "derived": "1 / compliance",
            }
    if calibration and rec.torque is not None:
        cal = calibrate_torque(rec, press, motion)
        cals["torque"] = cal
        out.setdefault("calibration", {}).update(_cal_json(cal, study_values))
    if current is not None:
        cals["current"] = current
        out["current"] = {
            "model": "i = T / K + i0",
            "sigma_a": current.sigma,
            "motor_constant_given": motor_constant is not None,
        }
        out.setdefault("calibration", {}).update(_cal_json(current))
    out["_motion"], out["_comparisons"], out["_calibrations"] = motion, comps, cals
    out["_press"], out["_recording"] = press, rec
    return out


def format_summary(res: dict) -> str:
    """The text the ``pressopt validate`` command prints."""
    m, rec = res["motion"], res["recording"]
    lines = [
        f"{rec['path']}: {rec['samples']} samples at {rec['fs']:.6g} Hz, "
        f"{rec['duration']:.3f} s, channels {list(rec['channels'])}",
        f"crank motion from the {m['source']}: {m['cycles']} complete cycles, mean speed "
        f"{m['mean_speed_rpm']:.2f} rpm (model {m['model_speed_rpm']:.2f} rpm), speed "
        f"fluctuation {np.mean(m['speed_fluctuation'] or [np.nan]):.4f}, "
        f"phase offset {m['offset_deg']:.3f} deg",
    ]
    lines += [f"  note: {n}" for n in res.get("notes", [])]
    for k, c in res["comparison"].items():
        lines.append(
            f"{k:>13}: RMS {c['rms_pct']:.2f} %, peak {c['peak_pct']:.2f} % of the "
            f"model's peak per cycle; mean cycle RMS {c['mean_rms_pct']:.2f} %, "
            f"largest at {c['worst_angle_deg']:.0f} deg; scatter {c['scatter_pct']:.2f} %"
        )
    if "spectrum" in res:
        s = res["spectrum"]
        ch = s.get("channel", "acceleration")
        u, k = SPECTRUM_DISPLAY[ch]
        h = ", ".join(
            f"{k * a:.3g}/{k * b:.3g}"
            for a, b in zip(s["measured"][:4], s["model"][:4], strict=True)
        )
        lines.append(
            f"     spectrum of the {ch}: crank {s['crank_frequency_hz']:.3f} Hz; "
            f"orders 1-4 measured/model {h} {u}; dominant "
            f"{[round(f, 1) for f in s['dominant_hz']]} Hz; residual peak "
            f"{s['residual_peak_hz']:.1f} Hz (above {s['model_harmonics_end_hz']:.1f} "
            f"Hz, RMS {k * s['residual_rms']:.3g} {u})"
        )
    if "calibration" in res:
        for k, v in res["calibration"].items():
            if k.startswith("_"):
                continue
            label, u, f = PARAMETER_DISPLAY[k]
            if not v.get("fitted", True):
                lines.append(f"  calibration: {k} = {f * v['value']:.6g} {u} (given)")
                continue
            lo, hi = v["ci95"]
            se = f" +- {f * v['stderr']:.2g}" if v.get("stderr") is not None else ""
            lines.append(
                f"  calibration: {k} = {f * v['value']:.6g}{se} {u} "
                f"(95 %: {f * lo:.6g} .. {f * hi:.6g})"
            )
    lines += [f"  source study: {n}" for n in res["claim"]]
    return "\n".join(lines)


def study_validation(
    study,
    recording: str | Path | None = None,
    counts_per_rev: float | None = None,
    knots_per_rev: int | str | None = None,
    calibration: bool | None = None,
    motor_constant: float | None = None,
    segment: int | None = None,
    retime_gaps: bool | None = None,
) -> dict:
    """:func:`validate` of the study's baseline against its ``[validation]`` recording.

    Arguments given override the study's settings; a ``recording`` given stands in for the
    study's (or for its absence: a ``[validation]`` table may hold only the sensor's
    settings). Raises :class:`StudyError` when the study names no recording and none is
    given.
    """
    cfg = getattr(study, "validation", None)
    if recording is None:
        recording = cfg.recording if cfg is not None else None
        if recording is None:
            raise StudyError(
                f"{study.path or '<study>'}: no recording: give one "
                f"(pressopt validate STUDY.toml RECORDING), or name it in the "
                f'study ([validation] recording = "bench.csv")'
            )
    if cfg is not None:
        counts_per_rev = counts_per_rev if counts_per_rev is not None else cfg.counts_per_rev
        knots_per_rev = knots_per_rev if knots_per_rev is not None else cfg.knots_per_rev
        calibration = calibration if calibration is not None else cfg.calibrate
        motor_constant = motor_constant if motor_constant is not None else cfg.motor_constant
        retime_gaps = retime_gaps if retime_gaps is not None else cfg.retime_gaps
    kpr = knots_per_rev if knots_per_rev is not None else "auto"
    if kpr != "auto":
        try:
            kpr = int(kpr)
        except ValueError:
            raise StudyError(f"knots per revolution: {kpr!r} is not an integer or 'auto'") from None
    press = study.press()
    rec = read_recording(
        recording, counts_per_rev=counts_per_rev, segment=segment, retime_gaps=bool(retime_gaps)
    )
    return validate(
        press, rec, knots_per_rev=kpr, calibration=bool(calibration), motor_constant=motor_constant
    )


def json_ready(v):
    """A JSON-ready copy: numpy scalars to floats, a non-finite number to ``None`` (strict
    JSON; an unbounded stiffness interval ends in ``null``)."""
    if isinstance(v, dict):
        return {k: json_ready(x) for k, x in v.items()}
    if isinstance(v, list | tuple | np.ndarray):
        return [json_ready(x) for x in v]
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        return float(v) if math.isfinite(v) else None
    return v
