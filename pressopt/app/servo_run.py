"""The servo job of a study with a ``[servo]`` table: build, solve, write.

``pressopt run STUDY.toml`` calls :func:`prepare` before the main job (so that a servo
setup that cannot work stops the command before anything is computed) and
:func:`solve` after it, whose files (:func:`write_outputs`) are part of the command's
result set (named in its ``manifest.json``; a profile that fails puts the set into
``failed/``). The job optimises the crank motion profile of the study's
drive (and, with ``codesign = true``, the drive's free design variables with it) at the
study's strokes per minute under the motor's limits, and writes into the output folder:

* ``servo.json``: the settings, the optimum's and the constant-speed measures, the
  profile (knots and values), the solver's status, the multipliers of the active limits;
* ``servo_cam.csv``: the electronic cam table at a fixed time step (time, crank angle,
  crank speed and acceleration, motor angle);
* ``servo.html``: the report page of the profile (:mod:`pressopt.report.servo`).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..design.servo_problem import ProfileProblem, ProfileResult, active_limits
from ..errors import ModelError, StudyError
from ..model.press import TWO_PI
from ..model.servo import (
    PendulumProfile,
    SpeedProfile,
    cam_table,
    event_knots,
    feedforward_basis,
    pendulum_cam_table,
    pendulum_knots,
    pendulum_swing,
)
from .store import Record

__all__ = [
    "ServoJob",
    "prepare",
    "solve",
    "write_outputs",
    "print_summary",
    "run_servo",
    "write_cam_csv",
    "CAM_COLUMNS",
]

#: the cam table's columns: (key of servo.cam_table, header, scale from SI)
CAM_COLUMNS = (
    ("time", "time [s]", 1.0),
    ("crank_angle", "crank angle [deg]", 180.0 / math.pi),
    ("crank_speed", "crank speed [rpm]", 30.0 / math.pi),
    ("crank_acceleration", "crank acceleration [rad/s^2]", 1.0),
    ("motor_angle", "motor angle [deg]", 180.0 / math.pi),
)


@dataclass
class ServoJob:
    """A study's servo problem, ready to solve."""

    study: object
    problem: ProfileProblem
    result: ProfileResult | None = None
    front: list | None = None  # solve_front's points


def prepare(study) -> ServoJob:
    """The study's :class:`~pressopt.design.servo_problem.ProfileProblem` (raises StudyError on a
    setup that cannot work: a motor too slow for the cycle time, a speed profile that
    would reverse the crank)."""
    s = study.servo
    press = study.press()
    spm = s.strokes_per_minute
    if spm is None:
        spm = float(np.real(press.omega)) * 60.0 / TWO_PI
    cycle_time = 60.0 / spm
    file = study.path or "<study>"
    try:
        heights = [s.feed_height] if s.feed_height is not None else []
        if s.mode == "pendulum":
            cycle_time = 2.0 * cycle_time  # a cycle swings there and back: two strokes
            swing = pendulum_swing(press, s.pendulum_stroke)
            _check_pendulum(press, s, swing)
            knots = pendulum_knots(press, swing, s.knots, heights=heights, spacing=np.radians(0.3))
            profile = PendulumProfile(swing, knots, form=s.form)
        else:
            knots = event_knots(press, s.knots, heights=heights, spacing=np.radians(0.3))
            basis = feedforward_basis(press, s.motor, cycle_time, form=s.form) if s.basis else None
            profile = SpeedProfile(knots, form=s.form, basis=basis)
        problem = ProfileProblem(
            press,
            s.motor,
            profile,
            cycle_time,
            objective=s.objective,
            space=study.space() if s.codesign else None,
            min_speed=s.min_speed,
            limits=s.limits,
        )
    except ModelError as exc:
        raise StudyError(f"{file}: servo: {exc}") from None
    return ServoJob(study, problem)


def _check_pendulum(press, s, swing) -> None:
    """A pendulum stroke must lift every punch off the strip (above its contact height) and
    above the feed height at both ends of the swing, or a swing is no stroke."""
    from ..model.servo import mirror_press

    mirror_press(press)  # a crank-slider drive (the mirror image runs the swing back)
    h = s.pendulum_stroke
    for k, st in enumerate(press.stations):
        if st.load is not None and st.load.peak_force > 0 and st.load.contact_height >= h:
            raise ModelError(
                f"pendulum_stroke {h * 1e3:.6g} mm is not above the contact height "
                f"{st.load.contact_height * 1e3:.6g} mm of station {k} ({st.name}): its punch "
                "would not leave the strip between strokes; raise pendulum_stroke"
            )
    if s.feed_height is not None and s.feed_height >= h:
        raise ModelError(
            f"pendulum_stroke {h * 1e3:.6g} mm is not above the feed height "
            f"{s.feed_height * 1e3:.6g} mm: the strip could not be fed; raise pendulum_stroke"
        )


def _measure_args(study) -> dict:
    s = study.servo
    return {"feed_height": s.feed_height, "dwell_distance": s.dwell_distance}


def solve_job(job: ServoJob) -> ProfileResult:
    s = job.study.servo
    job.result = job.problem.solve(max_iter=s.max_iter, tol=1e-6, **_measure_args(job.study))
    return job.result


def front_rates(job: ServoJob) -> list[float]:
    """The strokes per minute of the front's points (``[servo.front]``; none without)."""
    s = job.study.servo
    if s.front is None:
        return []
    lo, hi, n = s.front
    return [float(v) for v in np.linspace(lo, hi, n)]


def front_point(study, spm: float) -> dict:
    """One point of the front: the least RMS motor torque at ``spm`` strokes per minute
    under the motor's limits (a plain dict: it is a record of the results store)."""
    import copy
    from dataclasses import replace

    s = study.servo
    sub_study = copy.copy(study)
    sub_study.servo = replace(s, strokes_per_minute=float(spm), objective="rms_torque")
    try:
        sub = prepare(sub_study)
    except StudyError as exc:  # e.g. a motor too slow for this cycle time
        return {"strokes_per_minute": float(spm), "feasible": False, "message": str(exc)}
    res = sub.problem.solve(max_iter=s.max_iter, tol=1e-6, **_measure_args(sub_study))
    return {
        "strokes_per_minute": float(spm),
        "feasible": bool(res.feasible),
        "converged": bool(res.success),
        "message": res.message,
        "rms_torque": res.measures["rms_torque"],
        "peak_torque": res.measures["peak_torque"],
        "drawn_energy": res.measures["drawn_energy"],
        "seconds": res.seconds,
    }


def solve_front(job: ServoJob) -> list[dict]:
    """The front of strokes per minute against the least RMS motor torque (``[servo.front]``).

    Each point fixes the cycle time (an equality of the problem) and minimises the RMS
    motor torque under the motor's limits: the epsilon-constraint method with the
    strokes per minute as the constraint, solved point by point from each problem's own
    start (:func:`front_point`). A point where no profile meets the limits stays on the
    list as infeasible, with the violated limit named. Empty without a front.
    """
    job.front = [front_point(job.study, spm) for spm in front_rates(job)]
    return job.front


def write_cam_csv(path: Path, table: dict) -> Path:
    """The cam table as CSV, one row per time step, the units in the header."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow([h for _, h, _ in CAM_COLUMNS])
        cols = [np.asarray(table[k]) * sc for k, _, sc in CAM_COLUMNS]
        for row in zip(*cols, strict=True):
            w.writerow([f"{v:.12g}" for v in row])
    tmp.replace(path)
    return path


def summary(job: ServoJob) -> dict:
    """Everything servo.json holds."""
    res, prob, s = job.result, job.problem, job.study.servo
    m = s.motor
    return {
        "status": res.status.name,
        "message": res.message,
        "feasible": res.feasible,
        "seconds": res.seconds,
        "settings": {
            "strokes_per_minute": (120.0 if prob.pendulum else 60.0) / prob.cycle_time,
            "cycle_time": prob.cycle_time,
            "pendulum_stroke": s.pendulum_stroke if s.mode == "pendulum" else None,
            "objective": s.objective,
            "knots": s.knots,
            "basis": s.basis,
            "form": s.form,
            "codesign": s.codesign,
            "limits": list(prob.limits),
            "mode": s.mode,
            "parameters": prob.n,
        },
        "motor": {
            "name": m.name,
            "ratio": m.ratio,
            "rotor_inertia": m.rotor_inertia,
            "shaft_inertia": m.shaft_inertia,
            "efficiency": m.efficiency,
            "regen_efficiency": m.eta_regen,
            "peak_torque": m.peak_torque,
            "rms_torque": m.rms_torque,
            "max_speed": m.max_speed,
            "envelope": None if m.envelope is None else [list(map(float, a)) for a in m.envelope],
        },
        "optimum": res.measures,
        "constant_speed": res.constant,
        "profile": {
            "knots": res.profile.knots,
            "values": res.values,
            "design": None
            if prob.space is None
            else dict(zip(prob.space.names, res.x[: prob.nd].tolist(), strict=True)),
        },
        "active_limits": active_limits(job.problem, job.result),
        "front": job.front or [],
    }


def _plain(v):
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple | np.ndarray):
        return [_plain(x) for x in (v.tolist() if isinstance(v, np.ndarray) else v)]
    if isinstance(v, float | np.floating):
        v = float(v)
        return v if math.isfinite(v) else None
    if isinstance(v, np.integer | np.bool_):
        return v.item()
    return v


def write_outputs(job: ServoJob, folder: Path) -> list[Path]:
    """servo.json, servo_cam.csv and servo.html in ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    res, s = job.result, job.study.servo
    files = []
    path = folder / "servo.json"
    path.write_text(
        json.dumps(_plain(summary(job)), indent=2, allow_nan=False) + "\n", encoding="utf-8"
    )
    files.append(path)
    if res.feasible:
        make = pendulum_cam_table if isinstance(res.profile, PendulumProfile) else cam_table
        tab = make(res.profile, res.values, s.motor.ratio, s.cam_step)
        files.append(write_cam_csv(folder / "servo_cam.csv", tab))
    from ..report.servo import write_servo_report

    files.append(write_servo_report(folder / "servo.html", job))
    return files


def run_servo(job: ServoJob, folder: Path, out) -> int:
    """Solve the servo job, write its files, print its summary; the exit code (1 when no
    feasible profile was found)."""
    solve(job)
    return print_summary(job, out, write_outputs(job, folder))


#: the results-store key of the servo profile (its front's points: servo/front/<spm>)
PROFILE_KEY = "servo/profile"


def solve(job: ServoJob, runner=None) -> ProfileResult:
    """The profile and, when the study asks for it, the strokes-per-minute front.

    With a ``runner`` (:class:`~pressopt.app.runner.Runner`) each is a record of its
    results store: ``--resume`` reuses the profile's solver result (the measures are
    evaluated anew at its design, exactly) and the front's points, instead of solving;
    the points are tasks of the runner's executor (``--workers``, Dask)."""
    margs = _measure_args(job.study)
    rec = runner.reuse(PROFILE_KEY) if runner is not None else None
    if rec is not None and rec.payload is not None:
        job.result = job.problem.result_of(rec.payload, rec.timing.get("wall", 0.0), **margs)
    else:
        res = solve_job(job)
        if runner is not None and res.scp is not None:
            runner.keep(
                Record(
                    PROFILE_KEY,
                    "servo",
                    status=res.status.name,
                    success=bool(res.success),
                    message=res.message,
                    x=[float(v) for v in res.x],
                    nit=int(res.scp.nit),
                    timing={"wall": float(res.seconds)},
                    payload=res.scp,
                )
            )
    if runner is None:
        solve_front(job)
    else:  # each point a task: reused on --resume, run on the workers of --workers
        specs = [
            {"kind": "servo_point", "key": f"servo/front/{spm:.9g}", "strokes_per_minute": spm}
            for spm in front_rates(job)
        ]
        recs = runner.many(specs, "servo front") if specs else {}
        job.front = [recs[s["key"]].data for s in specs if s["key"] in recs]
    return job.result


def print_summary(job: ServoJob, out, files: list[Path] | None = None) -> int:
    """What the terminal shows of a solved job (``files``: where its outputs went, when
    not named with the command's result set); the exit code (1 when no feasible profile
    was found)."""
    res, front = job.result, job.front
    m, c = res.measures, res.constant
    pendulum = job.problem.pendulum
    base = "harmonic swing" if pendulum else "constant speed"
    bound = "net work / (i x crank travel)" if pendulum else "net work / (2 pi i)"
    out.result("")
    out.result(f"servo profile ({job.problem.n} parameters, {res.seconds:.1f} s): {res.message}")
    out.result(
        f"  peak motor torque {m['peak_torque']:.4g} N m ({base} "
        f"{c['peak_torque']:.4g}; bound {bound} {m['torque_bound']:.4g})"
    )
    out.result(
        f"  RMS motor torque {m['rms_torque']:.4g} N m ({base} "
        f"{c['rms_torque']:.4g}); energy drawn {m['drawn_energy']:.4g} J per cycle "
        f"({c['drawn_energy']:.4g}), with regeneration {m['net_energy']:.4g} J"
    )
    for a in active_limits(job.problem, job.result):
        out.result(f"  active limit {a['limit']}: multiplier {a['multiplier']:.4g}")
    if front:
        out.result("  front, strokes per minute -> least RMS motor torque [N m]:")
        for pt in front:
            rms = f"{pt['rms_torque']:.4g}" if pt.get("rms_torque") is not None else "-"
            tag = "" if pt["feasible"] else "  (infeasible)"
            out.result(f"    {pt['strokes_per_minute']:.6g} -> {rms}{tag}")
    if files:
        out.result("wrote " + ", ".join(str(p) for p in files))
    if not res.feasible:
        out.warn(f"servo: {res.message}")
        return 1
    return 0
