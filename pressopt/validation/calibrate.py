"""Calibration: offset, rod length, sensor gain and offset, encoder phase and compliance
fitted by least squares with confidence intervals; friction, flywheel and torque zero
fitted to a crank torque channel."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy  # its submodules load on first use (scipy's lazy loading)

from .._typing import Array
from ..errors import StudyError
from .compare import SignalComparison, model_signals, on_crank_angle, slide_load
from .motion import CrankMotion, crank_motion, slide_derivatives
from .recording import Recording, RecordingError

# ----- calibration ------------------------------------------------------------------------------
CALIBRATION_PARAMETERS = ("e", "l", "r", "gain", "zero", "phase", "compliance")


@dataclass
class Calibration:
    """Least-squares estimates with standard errors and confidence intervals.

    ``x`` maps a parameter to its estimate [SI], ``stderr`` to its standard error from
    ``cov = (J^T J)^-1 sigma^2`` with ``sigma^2 = SSR / (n - p)``; ``interval(level)`` gives
    the normal-approximation confidence interval.
    """

    names: tuple[str, ...]
    x: dict[str, float]
    stderr: dict[str, float]
    cov: Array
    sigma: float
    n: int
    success: bool
    message: str
    residual: Array | None = None  # measured - calibrated model at the samples [SI]
    start_residual: Array | None = None  # measured - model with the starting values [SI]
    fixed: dict[str, float] = field(default_factory=dict)  # given, not fitted [SI]

    def interval(self, name: str, level: float = 0.95) -> tuple[float, float]:
        """Two-sided normal-approximation confidence interval of ``name`` at ``level``:
        estimate -/+ ``z stderr`` [SI]."""
        from scipy.stats import norm

        z = float(norm.ppf(0.5 + level / 2))
        return self.x[name] - z * self.stderr[name], self.x[name] + z * self.stderr[name]

    @property
    def correlation(self) -> Array:
        """Correlation matrix of the estimates (``cov`` over the standard errors), in the
        order of ``names``."""
        d = np.sqrt(np.diag(self.cov))
        return self.cov / np.outer(d, d)


def calibrate(
    rec: Recording,
    press,
    motion: CrankMotion | None = None,
    params: tuple[str, ...] = ("e", "l", "gain", "zero", "phase"),
) -> Calibration:
    """Fit drive and sensor parameters to the displacement by least squares.

    Model: ``d(t) = gain * (s(theta_enc(t) - phase; r, l, e) - compliance * P(t)) + zero``
    with ``theta_enc`` the recorded crank angle (encoder or angle channel, smoothed), so the
    angle is independent of the displacement it is fitted to, and ``P`` the drive's pull on
    the slide (:func:`slide_load`, the inverse dynamics at the measured motion, the process
    loads included): ``compliance`` [m/N] is the inverse of the stiffness of the frame and
    drive under load, seen as the slide stopping short near BDC. Parameters not fitted keep
    the press's values (``gain = 1``, ``zero = 0``, ``phase`` = the motion's offset,
    ``compliance = 0``, rigid). ``scipy.optimize.least_squares``; confidence intervals from
    the Jacobian at the solution, ``(J^T J)^-1 sigma^2``.
    """
    from ..model.mechanism.crank_slider import CrankSlider

    bad = [p for p in params if p not in CALIBRATION_PARAMETERS]
    if bad:
        raise StudyError(f"unknown calibration parameters {bad}; known: {CALIBRATION_PARAMETERS}")
    if rec.displacement is None:
        raise RecordingError(f"{rec.path}: calibration needs a displacement channel")
    if rec.encoder is None and rec.angle is None:
        raise RecordingError(
            f"{rec.path}: calibration needs an encoder or crank-angle channel "
            f"(an angle independent of the displacement)"
        )
    motion = motion or crank_motion(rec, press)
    th_rec = motion.angle(rec.t) + motion.offset  # the recorded angle, smoothed
    base = {
        "r": float(press.r),
        "l": float(press.l),
        "e": float(press.e),
        "gain": motion.gain if motion.gain is not None else 1.0,
        "zero": motion.zero if motion.zero is not None else 0.0,
        "phase": motion.offset,
        "compliance": 0.0,
    }
    d = rec.displacement
    load = slide_load(press, motion, rec.t) if "compliance" in params else 0.0
    if "compliance" in params and np.ptp(load) <= 0:
        raise StudyError(
            "compliance calibration needs a load on the slide that varies over "
            "the cycle (a process load or the slide's mass); the press has none"
        )

    def values(x):
        v = dict(base)
        v.update(zip(params, x, strict=True))
        return v

    # the compliance is solved for in um/kN (1e-9 m/N), so that finite differences see it
    unit = np.array([1e-9 if p == "compliance" else 1.0 for p in params])

    def fun(xu):
        v = values(xu * unit)
        geom = CrankSlider(v["r"], v["l"], v["e"])
        s_ = slide_derivatives(geom, th_rec - v["phase"], 0)[0] - v["compliance"] * load
        return v["gain"] * s_ + v["zero"] - d

    x0 = np.array([base[p] for p in params]) / unit
    scale = np.array(
        [
            {
                "r": 1e-3,
                "l": 1e-3,
                "e": 1e-3,
                "gain": 1e-2,
                "zero": 1e-4,
                "phase": 1e-2,
                "compliance": 1.0,
            }[p]
            for p in params
        ]
    )
    sol = scipy.optimize.least_squares(fun, x0, x_scale=scale, method="trf", diff_step=1e-7)
    n, p = len(d), len(params)
    J = sol.jac / unit[None, :]
    sigma2 = float(np.sum(sol.fun**2) / (n - p))
    cov = np.linalg.pinv(J.T @ J) * sigma2
    se = np.sqrt(np.diag(cov))
    sol.x = sol.x * unit
    return Calibration(
        tuple(params),
        dict(zip(params, map(float, sol.x), strict=True)),
        dict(zip(params, map(float, se), strict=True)),
        cov,
        math.sqrt(sigma2),
        n,
        bool(sol.success),
        str(sol.message),
        sol.fun.copy(),
        fun(x0),
    )


def stiffness_interval(cal: Calibration, level: float = 0.95) -> tuple[float, float, float]:
    """Stiffness ``k = 1 / compliance`` [N/m] and its interval from the compliance's.

    The interval of ``k`` is the image of the compliance's, ``(1/hi, 1/lo)``: ``inf`` as
    the upper end when the compliance's interval reaches 0 (a drive as stiff as the
    measurement can tell), and ``k`` itself ``inf`` for a compliance <= 0.
    """
    c = cal.x["compliance"]
    lo, hi = cal.interval("compliance", level)
    k = 1.0 / c if c > 0 else math.inf
    return k, (1.0 / hi if hi > 0 else math.inf), (1.0 / lo if lo > 0 else math.inf)


TORQUE_PARAMETERS = ("friction", "flywheel", "torque_zero")


def calibrate_torque(
    rec: Recording,
    press,
    motion: CrankMotion | None = None,
    params: tuple[str, ...] = TORQUE_PARAMETERS,
) -> Calibration:
    """Fit friction, flywheel inertia and the torque sensor's zero to a crank torque channel.

    Model: ``T(t) = T_model(theta, theta_dot, theta_ddot; k_f friction, J_f) + zero`` with
    the inverse dynamics of :meth:`Press.response` at the measured motion. ``friction`` is
    ``k_f``, one factor on all the friction coefficients of the press (1 = as in the study),
    ``flywheel`` the flywheel inertia [kg m^2] (it shows only where the speed fluctuates),
    ``torque_zero`` [N m]. Confidence intervals as :func:`calibrate`.
    """
    from dataclasses import fields, replace

    bad = [p for p in params if p not in TORQUE_PARAMETERS]
    if bad:
        raise StudyError(f"unknown torque calibration parameters {bad}; known: {TORQUE_PARAMETERS}")
    if rec.torque is None:
        raise RecordingError(f"{rec.path}: torque calibration needs a crank torque channel")
    motion = motion or crank_motion(rec, press)
    th, w, wd = motion.angle(rec.t), motion.speed(rec.t), motion.acceleration(rec.t)
    fr = press.friction
    coef = ("main_bearing", "crank_pin", "wrist_pin", "guide")
    top = max(float(getattr(fr, c)) for c in coef)
    base = {"friction": 1.0, "flywheel": float(press.masses.flywheel), "torque_zero": 0.0}
    assert {f.name for f in fields(fr)} >= set(coef)

    def model(x):
        v = dict(base)
        v.update(zip(params, x, strict=True))
        f = replace(fr, **{c: v["friction"] * float(getattr(fr, c)) for c in coef})
        p = press.with_(friction=f, masses=replace(press.masses, flywheel=v["flywheel"]))
        return (
            np.reshape(p.response(th, psi_dot=w, psi_ddot=wd).torque, th.shape) + v["torque_zero"]
        )

    def fun(x):
        return model(x) - rec.torque

    x0 = np.array([base[p] for p in params])
    hi = {"friction": 1.0 / top if top > 0 else np.inf, "flywheel": np.inf, "torque_zero": np.inf}
    lo = {"friction": 0.0, "flywheel": 0.0, "torque_zero": -np.inf}
    scale = np.array(
        [
            {"friction": 0.1, "flywheel": 0.01 + 0.1 * base["flywheel"], "torque_zero": 1.0}[p]
            for p in params
        ]
    )
    sol = scipy.optimize.least_squares(
        fun,
        x0,
        x_scale=scale,
        method="trf",
        diff_step=1e-6,
        bounds=([lo[p] for p in params], [hi[p] for p in params]),
    )
    n, k = len(rec.t), len(params)
    sigma2 = float(np.sum(sol.fun**2) / (n - k))
    cov = np.linalg.pinv(sol.jac.T @ sol.jac) * sigma2
    se = np.sqrt(np.diag(cov))
    return Calibration(
        tuple(params),
        dict(zip(params, map(float, sol.x), strict=True)),
        dict(zip(params, map(float, se), strict=True)),
        cov,
        math.sqrt(sigma2),
        n,
        bool(sol.success),
        str(sol.message),
    )


CURRENT_PARAMETERS = ("motor_constant", "current_zero")


def compare_current(
    rec: Recording,
    press,
    motion: CrankMotion | None = None,
    motor_constant: float | None = None,
    n_angles: int = 360,
) -> tuple[SignalComparison, Calibration]:
    """The motor current against the model's crank torque through a motor constant.

    Model: ``i(t) = T(t) / K + i_0``, ``T`` the crank torque of the inverse dynamics at the
    measured motion (:meth:`Press.response`: loads, friction, flywheel), ``K`` [N m/A] the
    crank torque per ampere (the motor's torque constant times the transmission ratio and
    efficiency; the rotor's inertia belongs to the flywheel) and ``i_0`` [A] the no-load
    current and the sensor's zero. With ``motor_constant`` given only ``i_0`` is fitted;
    else both, by linear least squares on all samples (``1 / K`` is linear; ``K``'s
    standard error by the delta method, ``se(1/K) K^2``). Returns the cycle-by-cycle
    comparison of the current (``zero`` = ``i_0``) and the fit.
    """
    if rec.current is None:
        raise RecordingError(f"{rec.path}: no motor current channel")
    motion = motion or crank_motion(rec, press)
    ks = motion.cycles
    if len(ks) == 0:
        raise RecordingError(f"{rec.path}: no complete crank cycle (TDC to TDC) recorded")
    torque = model_signals(press, motion, rec.t, torque=True)["torque"]
    i = rec.current
    n = len(i)
    if motor_constant is None:
        A = np.column_stack([torque, np.ones(n)])
        coef, *_ = np.linalg.lstsq(A, i, rcond=None)
        res = i - A @ coef
        sigma2 = float(res @ res / (n - 2))
        cov_c = np.linalg.inv(A.T @ A) * sigma2
        if not coef[0] > 0:
            raise RecordingError(
                f"{rec.path}: the motor current does not rise with the model's "
                f"crank torque (slope {coef[0]:.3g} A/(N m)): no motor constant "
                f"can be fitted; give one ([validation] motor_constant)"
            )
        K = 1.0 / coef[0]
        # (K, i0) = (1 / c0, c1): Jacobian diag(-K^2, 1)
        Jd = np.array([[-K * K, 0.0], [0.0, 1.0]])
        cov = Jd @ cov_c @ Jd.T
        names, x = CURRENT_PARAMETERS, {"motor_constant": K, "current_zero": float(coef[1])}
        fixed: dict[str, float] = {}
    else:
        K = float(motor_constant)
        i0 = float(np.mean(i - torque / K))
        res = i - torque / K - i0
        sigma2 = float(res @ res / (n - 1))
        cov = np.array([[sigma2 / n]])
        names, x = ("current_zero",), {"current_zero": i0}
        fixed = {"motor_constant": K}
    se = dict(zip(names, map(float, np.sqrt(np.diag(cov))), strict=True))
    cal = Calibration(
        names,
        x,
        se,
        cov,
        math.sqrt(sigma2),
        n,
        True,
        "linear least squares",
        res,
        i - torque / K,
        fixed,
    )
    i0 = x["current_zero"]
    grid, tt, meas = on_crank_angle(rec.t, i, motion, ks, n_angles)
    # the model at the samples, resampled as the measurement is: a torque peak narrower than
    # a few samples (blanking) is cut the same way in both
    mod = np.interp(tt, rec.t, torque / K)
    comp = SignalComparison(
        "current", "A", grid, ks, meas - i0, mod, float(np.max(np.abs(mod))), i0
    )
    return comp, cal
