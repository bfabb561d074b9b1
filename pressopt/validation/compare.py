"""The model at the measured crank motion beside the recording, cycle by cycle, and the
order spectrum of both."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy  # its submodules load on first use (scipy's lazy loading)

from .._typing import Array
from ..units import TWO_PI
from .motion import CrankMotion, crank_motion, slide_derivatives
from .recording import Recording, RecordingError


# ----- model at the measured motion -------------------------------------------------------------
def model_signals(press, motion: CrankMotion, t, torque: bool = False) -> dict[str, Array]:
    """Slide displacement, velocity and acceleration of the model at the measured motion.

    ``v = s' theta_dot``, ``a = s'' theta_dot^2 + s' theta_ddot`` with the geometric
    derivatives of station 0 (MODEL.md), so a speed that varies is handled. With
    ``torque``, also the crank torque of the inverse dynamics at the measured
    ``theta``, ``theta_dot`` and ``theta_ddot`` (:meth:`Press.response`, flywheel included).
    """
    t = np.asarray(t, dtype=float)
    th, w, wd = motion.angle(t), motion.speed(t), motion.acceleration(t)
    s, s1, s2 = slide_derivatives(press.geometry, th, 2)
    out = {"theta": th, "displacement": s, "velocity": s1 * w, "acceleration": s2 * w**2 + s1 * wd}
    if torque:
        flat = press.response(th.ravel(), psi_dot=w.ravel(), psi_ddot=wd.ravel()).torque
        out["torque"] = np.reshape(flat, th.shape)
    return out


def slide_load_at(press, theta, omega, theta_ddot) -> Array:
    """:func:`slide_load` [N] at crank angles ``theta`` from TDC [rad], crank speeds
    ``omega`` [rad/s] and angular accelerations ``theta_ddot`` [rad/s^2]; shaped like
    ``theta``."""
    th = np.asarray(theta, dtype=float)
    st = press.response(th.ravel(), psi_dot=np.ravel(omega), psi_ddot=np.ravel(theta_ddot))
    return np.reshape(-np.asarray(st.stations[0].wrist_pin_force)[1], th.shape)


def slide_load(press, motion: CrankMotion, t) -> Array:
    """The drive's pull ``P`` on station 0's slide along its line at the measured motion [N].

    ``P = -R_B,y``, the vertical component of the rod's force at the wrist pin, positive when
    the rod pulls the slide toward the crank: against the process force near BDC (it then
    carries the die load, the slide's inertia and weight and the guide friction). Under
    ``P`` the frame, the rod, the pins and the crankshaft stretch, lumped into one spring
    of stiffness ``k``: the slide stops higher by ``P / k`` (:func:`calibrate`'s
    ``compliance = 1 / k``).
    """
    t = np.asarray(t, dtype=float)
    return slide_load_at(press, motion.angle(t), motion.speed(t), motion.acceleration(t))


SIGNAL_UNITS = {
    "displacement": "m",
    "acceleration": "m/s^2",
    "velocity": "m/s",
    "torque": "N*m",
    "current": "A",
}


@dataclass
class SignalComparison:
    """One signal, measured against the model, cycle by cycle on a crank-angle grid.

    ``measured`` and ``model`` have shape ``(n_cycles, n_angles)`` at angles ``theta`` from
    TDC; deviations are in % of the model's peak ``|x|`` (``peak``). ``zero`` is the sensor
    zero removed from the measurement before comparing (the mean deviation, when
    ``zero_offset``), in SI.
    """

    name: str
    unit: str
    theta: Array
    cycles: Array
    measured: Array
    model: Array
    peak: float
    zero: float

    @property
    def deviation(self) -> Array:
        """``measured - model``, shape ``(n_cycles, n_angles)`` [SI unit of the signal]."""
        return self.measured - self.model

    @property
    def rms_pct(self) -> Array:
        """RMS deviation of each cycle [% of the model's peak]."""
        return 100.0 * np.sqrt(np.mean(self.deviation**2, axis=1)) / self.peak

    @property
    def peak_pct(self) -> Array:
        """Largest deviation of each cycle [% of the model's peak]."""
        return 100.0 * np.max(np.abs(self.deviation), axis=1) / self.peak

    @property
    def worst_angle(self) -> Array:
        """Crank angle from TDC of each cycle's largest deviation [rad]."""
        return self.theta[np.argmax(np.abs(self.deviation), axis=1)]

    @property
    def mean_deviation(self) -> Array:
        """Deviation of the cycle-averaged measurement from the cycle-averaged model."""
        return self.measured.mean(axis=0) - self.model.mean(axis=0)

    @property
    def mean_rms_pct(self) -> float:
        """RMS deviation of the mean cycle [%]: noise and vibration not locked to the crank
        average out."""
        return float(100.0 * np.sqrt(np.mean(self.mean_deviation**2)) / self.peak)

    @property
    def mean_peak_pct(self) -> float:
        """Largest deviation of the mean cycle [% of the model's peak]."""
        return float(100.0 * np.max(np.abs(self.mean_deviation)) / self.peak)

    @property
    def mean_worst_angle(self) -> float:
        """Where the mean cycle departs most from the model [rad from TDC]."""
        return float(self.theta[np.argmax(np.abs(self.mean_deviation))])

    @property
    def scatter_pct(self) -> float:
        """Cycle-to-cycle scatter: RMS over the cycle of the standard deviation across cycles
        [% of the model's peak]."""
        if len(self.cycles) < 2:
            return float("nan")
        return float(100.0 * np.sqrt(np.mean(np.var(self.measured, axis=0, ddof=1))) / self.peak)

    def summary(self) -> dict[str, float]:
        """The comparison in a few numbers: cycles, per-cycle RMS and peak deviation
        (means over the cycles), those of the mean cycle, scatter [%] and the mean
        cycle's worst angle [deg]."""
        return {
            "cycles": len(self.cycles),
            "rms_pct": float(self.rms_pct.mean()),
            "peak_pct": float(self.peak_pct.mean()),
            "mean_rms_pct": self.mean_rms_pct,
            "mean_peak_pct": self.mean_peak_pct,
            "scatter_pct": self.scatter_pct,
            "worst_angle_deg": math.degrees(self.mean_worst_angle),
        }


def on_crank_angle(rec_t: Array, x: Array, motion: CrankMotion, ks: Array, n: int):
    """A recorded signal ``x(rec_t)`` on ``n`` crank angles a revolution of the revolutions
    ``ks``: the angle grid [rad], the times there [s] and the values."""
    grid = np.arange(n) / n * TWO_PI
    theta = TWO_PI * ks[:, None] + grid[None, :]
    tt = motion.time_at(theta.ravel()).reshape(theta.shape)
    return grid, tt, np.interp(tt, rec_t, x)


def compare(
    rec: Recording,
    press,
    motion: CrankMotion | None = None,
    n_angles: int = 360,
    signals: tuple[str, ...] = ("displacement", "acceleration", "torque"),
    zero_offset: bool = True,
) -> dict[str, SignalComparison]:
    """Measured signals against the model of the same drive at the measured speed.

    Each complete cycle (TDC to TDC of the recovered motion) is resampled to ``n_angles``
    crank angles; the model is evaluated at the same instants with the measured
    ``theta``, ``theta_dot`` and ``theta_ddot``. With ``zero_offset`` the mean
    deviation of a signal (a sensor zero: a potentiometer mounted anywhere, an
    accelerometer's bias) is removed first. When the motion was recovered from the
    displacement itself, the displacement comparison is not independent of the fit:
    use an encoder to judge the displacement model.
    """
    motion = motion or crank_motion(rec, press)
    ks = motion.cycles
    if len(ks) == 0:
        raise RecordingError(f"{rec.path}: no complete crank cycle (TDC to TDC) recorded")
    out = {}
    for name in signals:
        x = getattr(rec, name, None)
        if x is None:
            continue
        if name == "displacement" and motion.gain is not None and motion.gain < 0:
            x = -x  # a sensor reading the height: turned to the model's s (down)
        grid, tt, meas = on_crank_angle(rec.t, x, motion, ks, n_angles)
        mod = model_signals(press, motion, tt.ravel(), torque=name == "torque")[name]
        mod = mod.reshape(tt.shape)
        zero = float(np.mean(meas - mod)) if zero_offset else 0.0
        out[name] = SignalComparison(
            name, SIGNAL_UNITS[name], grid, ks, meas - zero, mod, float(np.max(np.abs(mod))), zero
        )
    return out


# ----- spectrum ---------------------------------------------------------------------------------
def model_harmonics(
    press,
    omega: float | None = None,
    orders: int = 20,
    n: int = 4096,
    quantity: str = "acceleration",
) -> Array:
    """Amplitudes of the crank orders 1..``orders`` of the model at constant speed.

    One revolution of the closed form ``a = s''(theta) omega^2`` (or ``s``) on ``n`` angles,
    FFT: exact to rounding for ``n`` above twice the highest order that matters.
    """
    w = float(press.omega if omega is None else omega)
    theta = np.arange(n) / n * TWO_PI
    s, s1, s2 = slide_derivatives(press.geometry, theta, 2)
    x = s2 * w**2 if quantity == "acceleration" else s
    X = np.fft.rfft(x) / n
    return 2.0 * np.abs(X[1 : orders + 1])


@dataclass
class Spectrum:
    """Order and frequency content of a measured signal against the rigid model.

    ``orders`` 1..n with ``measured`` and ``model`` harmonic amplitudes (order analysis: the
    signal resampled to crank angle over whole cycles, so a fluctuating speed does not smear
    the harmonics), ``model_constant`` the closed-form amplitudes at the mean speed.
    ``f``, ``psd`` and ``residual_psd`` are Welch spectra of the signal and of its
    deviation from the model at the measured motion ([unit^2/Hz]); ``dominant`` the largest
    peaks of the measured spectrum [Hz]. ``f_min`` is where the model's harmonics end (half
    an order above the last one larger than 0.1 % of the largest): ``residual_peak`` and
    ``beyond_peak`` are the largest peaks of the residual and of the measured spectrum above
    it [Hz], the vibration the rigid model does not contain.
    """

    name: str
    crank_frequency: float
    orders: Array
    measured: Array
    model: Array
    model_constant: Array
    f: Array
    psd: Array
    residual_psd: Array
    dominant: Array
    f_min: float  # the model's harmonics end here [Hz]
    residual_peak: float
    beyond_peak: float
    beyond_rms: float  # RMS of the measured signal above f_min [unit]
    residual_rms: float  # RMS of the residual measured - model [unit]

    @property
    def harmonic_error_pct(self) -> Array:
        """(measured - model) / model amplitude per order [%]."""
        return 100.0 * (self.measured - self.model) / self.model


def _order_amplitudes(x_theta: Array, n_cycles: int, orders: int) -> Array:
    X = np.fft.rfft(x_theta) / x_theta.size
    idx = n_cycles * np.arange(1, orders + 1)
    return 2.0 * np.abs(X[idx])


def spectrum(
    rec: Recording,
    press,
    motion: CrankMotion | None = None,
    name: str = "acceleration",
    orders: int = 20,
    nperseg: int | None = None,
    f_min: float | None = None,
    n_dominant: int = 5,
) -> Spectrum:
    """Harmonics of the crank frequency, measured and model, and what lies between them.

    Order analysis: the signal over the complete cycles is resampled to a uniform
    crank-angle grid (at least as many points a revolution as samples) and Fourier
    transformed; order ``k`` is bin ``k n_cycles``. Welch (``scipy.signal.welch``, Hann
    window, ``nperseg`` default about 8 revolutions) gives the frequency content of the
    signal and of its residual ``measured - model``; the residual's peak is what the rigid
    model does not contain (a structural resonance, the belt, the motor). ``name`` is
    ``"acceleration"`` or ``"displacement"`` (a potentiometer carries the same vibration,
    smaller by ``(2 pi f)^2``; a sensor reading the height is turned to ``s`` as in
    :func:`compare`).
    """
    motion = motion or crank_motion(rec, press)
    x = getattr(rec, name, None)
    if x is None:
        raise RecordingError(f"{rec.path}: no {name} channel")
    if name == "displacement" and motion.gain is not None and motion.gain < 0:
        x = -x
    ks = motion.cycles
    if len(ks) == 0:
        raise RecordingError(f"{rec.path}: no complete crank cycle (TDC to TDC) recorded")
    f_crank = motion.mean_speed / TWO_PI
    n_rev = 1 << int(np.ceil(np.log2(max(4 * orders, rec.fs / f_crank))))
    _, tt, meas = on_crank_angle(rec.t, x, motion, ks, n_rev)
    mod = model_signals(press, motion, tt.ravel())[name].reshape(tt.shape)
    nc = len(ks)
    h_meas = _order_amplitudes(meas.ravel(), nc, orders)
    h_mod = _order_amplitudes(mod.ravel(), nc, orders)
    h_const = model_harmonics(
        press, motion.mean_speed, orders, quantity="acceleration" if name == "acceleration" else "s"
    )
    # Welch over the span of the complete cycles
    t0, t1 = motion.tdc_times[0], motion.tdc_times[-1]
    sel = (rec.t >= t0) & (rec.t <= t1)
    ts, xs = rec.t[sel], x[sel]
    res = xs - model_signals(press, motion, ts)[name]
    res = res - res.mean()
    fs = rec.fs
    if nperseg is None:
        nperseg = min(len(xs), 1 << int(np.round(np.log2(8 * fs / f_crank))))
    f, P = scipy.signal.welch(xs - xs.mean(), fs=fs, window="hann", nperseg=nperseg)
    _, R = scipy.signal.welch(res, fs=fs, window="hann", nperseg=nperseg)
    df = f[1] - f[0]
    if f_min is None:  # above the model's last harmonic of note (0.1 % of the largest)
        k_last = int(np.nonzero(h_mod >= 1e-3 * h_mod.max())[0][-1]) + 1
        f_min = (k_last + 0.5) * f_crank
    pk, _ = scipy.signal.find_peaks(P)
    pk = pk[np.argsort(P[pk])[::-1]][:n_dominant]
    above = f >= f_min
    residual_peak = float(f[above][np.argmax(R[above])])
    beyond_peak = float(f[above][np.argmax(P[above])])
    return Spectrum(
        name,
        f_crank,
        np.arange(1, orders + 1),
        h_meas,
        h_mod,
        h_const,
        f,
        P,
        R,
        np.sort(f[pk]),
        float(f_min),
        residual_peak,
        beyond_peak,
        float(np.sqrt(np.sum(P[above]) * df)),
        float(np.sqrt(np.mean(res**2))),
    )
