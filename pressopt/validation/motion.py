"""The crank motion of a recording: the crank angle from TDC and the crank speed over time,
from an encoder channel or from the displacement signal itself."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy  # its submodules load on first use (scipy's lazy loading)

from .._typing import Array
from ..units import TWO_PI
from .recording import Recording, RecordingError


# ----- crank motion ---------------------------------------------------------------------------
@dataclass
class CrankMotion:
    """Crank angle from TDC over time, a cubic least-squares spline ``theta(t)`` [rad].

    ``source`` is ``"encoder"``, ``"angle"`` or ``"displacement"``; ``offset`` is the phase
    between recording and model [rad]: the model angle from TDC is ``theta_recorded -
    offset`` for an encoder or angle channel, and for a motion recovered from the
    displacement it is the crank angle from TDC at the first sample. ``gain`` and
    ``zero`` are the displacement sensor's gain [1] and zero [m] found on the way
    (``measured = gain * s + zero``), ``None`` when the displacement was not used.
    """

    spline: scipy.interpolate.BSpline
    t0: float
    t1: float
    source: str
    offset: float
    gain: float | None = None
    zero: float | None = None
    residual: float | None = None  # RMS of the displacement fit [m]
    angle_residual: float | None = None  # RMS of the spline fit to the recorded angle [rad]
    knots_per_rev: int = 12

    @property
    def fit_rms(self) -> float:
        """RMS residual of the fit that made ``theta(t)`` (angle [rad] or displacement [m])."""
        return self.angle_residual if self.source != "displacement" else self.residual

    def angle(self, t) -> Array:
        """Crank angle ``theta`` from TDC, unwrapped, at times ``t`` [rad]."""
        return self.spline(np.asarray(t, dtype=float))

    def speed(self, t) -> Array:
        """Crank speed ``theta_dot`` [rad/s]."""
        return self.spline.derivative(1)(np.asarray(t, dtype=float))

    def acceleration(self, t) -> Array:
        """Crank angular acceleration ``theta_ddot`` [rad/s^2]."""
        return self.spline.derivative(2)(np.asarray(t, dtype=float))

    def _dense(self) -> tuple[Array, Array]:
        t = np.linspace(self.t0, self.t1, max(2000, int(200 * self.revolutions) + 1))
        return t, self.angle(t)

    @property
    def revolutions(self) -> float:
        """Crank revolutions over the recording, ``|theta(t1) - theta(t0)| / 2 pi`` [1]."""
        return float(abs(self.spline(self.t1) - self.spline(self.t0)) / TWO_PI)

    def time_at(self, theta) -> Array:
        """Times at which the crank reaches ``theta`` (from TDC, unwrapped) [s]."""
        t, th = self._dense()
        tt = np.interp(theta, th, t)
        for _ in range(3):  # Newton polish on the spline itself
            tt = tt - (self.angle(tt) - theta) / self.speed(tt)
        return np.clip(tt, self.t0, self.t1)

    @property
    def cycles(self) -> Array:
        """Indices ``k`` of the complete cycles, TDC ``2 pi k`` to TDC ``2 pi (k + 1)``."""
        a0, a1 = sorted((float(self.spline(self.t0)), float(self.spline(self.t1))))
        return np.arange(math.ceil(a0 / TWO_PI - 1e-9), math.floor(a1 / TWO_PI + 1e-9))

    @property
    def tdc_times(self) -> Array:
        """Times of the TDCs that bound the complete cycles [s]: ``len(cycles) + 1`` of
        them, none without a complete cycle."""
        ks = self.cycles
        return self.time_at(TWO_PI * np.r_[ks, ks[-1] + 1]) if len(ks) else np.empty(0)

    @property
    def mean_speed(self) -> float:
        """Mean crank speed over the recording, ``(theta(t1) - theta(t0)) / (t1 - t0)``
        [rad/s]."""
        return float((self.spline(self.t1) - self.spline(self.t0)) / (self.t1 - self.t0))

    def speed_fluctuation(self, n: int = 720) -> Array:
        """Coefficient ``(w_max - w_min) / w_mean`` of each complete cycle [1]."""
        out = []
        for k in self.cycles:
            w = self.speed(self.time_at(TWO_PI * (k + np.arange(n) / n)))
            out.append((w.max() - w.min()) / w.mean())
        return np.array(out)


def _knots(t0: float, t1: float, period: float, per_rev: int) -> Array:
    n = max(1, math.ceil((t1 - t0) / period * per_rev))
    inner = np.linspace(t0, t1, n + 1)
    return np.r_[[t0] * 3, inner, [t1] * 3]


def _lsq(t: Array, y: Array, knots: Array, w: Array | None = None) -> scipy.interpolate.BSpline:
    return scipy.interpolate.make_lsq_spline(t, y, knots, k=3, w=w)


def _period(t: Array, x: Array) -> float:
    """The dominant period of ``x`` (zero-padded FFT peak, refined by a parabola) [s]."""
    x = x - x.mean()
    n = 1 << (int(np.ceil(np.log2(len(x)))) + 3)
    X = np.abs(np.fft.rfft(x * np.hanning(len(x)), n))
    X[0] = 0.0
    k = int(np.argmax(X[1:-1])) + 1
    a, b, c = X[k - 1], X[k], X[k + 1]
    k = k + 0.5 * (a - c) / (a - 2 * b + c)
    dt = (t[-1] - t[0]) / (len(t) - 1)
    return n * dt / k


def slide_derivatives(geom, theta, order=1):
    """``[s, ds/dtheta, ..., d^order s/dtheta^order]`` of a drive geometry at crank angles
    ``theta`` from TDC [m/rad^k], each shaped like ``theta``."""
    _, ds, _, _ = geom.geometry(theta, order=order)
    return [np.reshape(d, np.shape(theta)) for d in ds]


KNOTS_PER_REV = (4, 6, 8, 12, 16)  # the candidates of knots_per_rev="auto"
#: samples per spline knot interval at least: the least-squares spline of the crank motion
#: stays well overdetermined (one new coefficient per interval)
MIN_SAMPLES_PER_KNOT = 4


def _samples_per_rev(rec: Recording, press) -> float:
    """Samples per crank revolution: from the angle channel's span where there is one,
    else from the model's speed (before the motion is known)."""
    t = rec.t
    if len(t) < 2 or t[-1] <= t[0]:
        return float(len(t))
    if rec.encoder is not None and rec.counts_per_rev:
        revs = abs(float(np.ptp(np.unwrap(rec.encoder, period=float(rec.counts_per_rev)))))
        revs /= float(rec.counts_per_rev)
    elif rec.angle is not None:
        revs = abs(float(np.ptp(np.unwrap(rec.angle)))) / TWO_PI
    else:
        revs = (t[-1] - t[0]) * float(np.real(press.omega)) / TWO_PI
    return len(t) / revs if revs > 0 else float(len(t))


def _bic(n: int, k: int, rms: float) -> float:
    """Bayesian information criterion of a least-squares fit (Schwarz 1978)."""
    return n * math.log(max(rms, 1e-300) ** 2) + k * math.log(n)


def crank_motion(
    rec: Recording,
    press,
    knots_per_rev: int | str = "auto",
    offset: float | None = None,
    fit_offset: bool = True,
) -> CrankMotion:
    """Crank angle from TDC and crank speed over the recording.

    With an encoder (or crank-angle) channel the recorded angle is smoothed by a cubic
    least-squares spline (``knots_per_rev`` knots a revolution), its zero placed at TDC by
    ``offset`` or, with ``fit_offset`` and a displacement channel, by fitting the model's
    ``s(theta_recorded - offset)`` to the displacement. Without one, the dead centres of the
    displacement give a first angle (TDC at ``2 pi k``, BDC at ``2 pi k + theta_BDC``), then
    the spline ``theta(t)`` and the sensor's gain and zero are fitted to the displacement by
    nonlinear least squares, ``d(t) = gain * s(theta(t)) + zero``: the smooth phase follows
    a speed that fluctuates within the cycle.

    Parameters
    ----------
    rec : Recording
        The bench recording: an encoder, crank-angle or displacement channel at least.
    press : Press
        The model of the drive (station 0's geometry is used).
    knots_per_rev : int or "auto"
        Spline knots per revolution: the finest speed variation followed. ``"auto"`` picks
        the one of ``KNOTS_PER_REV`` with the smallest Bayesian information criterion, so a
        noisy sensor gets a stiffer spline and a fast fluctuation a finer one.
    offset : float, optional
        Phase of the recorded angle [rad]: the model angle from TDC is ``theta_recorded -
        offset``, taken as given (no fit). Unused without an encoder or crank-angle channel.
    fit_offset : bool
        Without ``offset``: fit the phase (and the sensor's gain and zero) to the
        displacement channel, if there is one; else the phase is 0.
    """
    per_rev = _samples_per_rev(rec, press)
    if knots_per_rev == "auto":
        fits = [k for k in KNOTS_PER_REV if per_rev >= MIN_SAMPLES_PER_KNOT * k]
        if not fits:
            raise RecordingError(
                f"{rec.path}: {per_rev:.1f} samples a revolution are too few to follow the "
                f"crank motion (at least {MIN_SAMPLES_PER_KNOT * KNOTS_PER_REV[0]} needed: "
                f"{MIN_SAMPLES_PER_KNOT} per spline knot, {KNOTS_PER_REV[0]} knots a "
                "revolution); record at a higher sampling rate"
            )
        best = None
        for kpr in fits:
            m = crank_motion(rec, press, kpr, offset, fit_offset)
            bic = _bic(len(rec.t), len(m.spline.c), m.fit_rms)
            if best is None or bic < best[0]:
                best = (bic, m)
        return best[1]
    knots_per_rev = int(knots_per_rev)
    if per_rev < MIN_SAMPLES_PER_KNOT * knots_per_rev:
        most = int(per_rev // MIN_SAMPLES_PER_KNOT)
        raise RecordingError(
            f"{rec.path}: {per_rev:.1f} samples a revolution are too few for {knots_per_rev} "
            f"spline knots a revolution (at least {MIN_SAMPLES_PER_KNOT} samples a knot); "
            + (
                f"use knots_per_rev <= {most} or record at a higher sampling rate"
                if most
                else "record at a higher sampling rate"
            )
        )
    geom = press.geometry
    t = rec.t
    if rec.encoder is not None or rec.angle is not None:
        if rec.encoder is not None:
            cpr = float(rec.counts_per_rev)
            raw = (np.unwrap(rec.encoder, period=cpr) + 0.5) * TWO_PI / cpr  # count centres
            source = "encoder"
        else:
            raw, source = rec.angle, "angle"
        if raw[-1] < raw[0]:
            raw = -raw
        period = TWO_PI * (t[-1] - t[0]) / (raw[-1] - raw[0])
        spl = _lsq(t, raw, _knots(t[0], t[-1], period, knots_per_rev))
        angle_rms = float(np.sqrt(np.mean((spl(t) - raw) ** 2)))
        off = 0.0 if offset is None else float(offset)
        gain = zero = res = None
        if offset is None and fit_offset and rec.displacement is not None:
            th = spl(t)
            off, gain, zero, res = _fit_offset(geom, th, rec.displacement)
        c = spl.c.copy()
        c -= off  # a B-spline's coefficients sum to the function: shifting them shifts theta
        return CrankMotion(
            scipy.interpolate.BSpline(spl.t, c, 3),
            t[0],
            t[-1],
            source,
            off,
            gain,
            zero,
            res,
            angle_rms,
            knots_per_rev,
        )
    if rec.displacement is None:
        raise RecordingError(
            f"{rec.path}: the crank motion needs an encoder, a crank-angle or a "
            f"displacement channel"
        )
    return _motion_from_displacement(rec, geom, knots_per_rev)


def _fit_offset(geom, th, d):
    """Phase ``off`` and sensor gain/zero so that ``d ~ gain s(th - off) + zero``."""
    grid = np.linspace(0.0, TWO_PI, 73)[:-1]
    best = None
    for g0 in grid:
        s = slide_derivatives(geom, th - g0, 0)[0]
        A = np.column_stack([s, np.ones_like(s)])
        coef, *_ = np.linalg.lstsq(A, d, rcond=None)
        r = float(np.sum((A @ coef - d) ** 2))
        if best is None or r < best[0]:
            best = (r, g0, coef)

    def fun(x):
        return x[1] * slide_derivatives(geom, th - x[0], 0)[0] + x[2] - d

    def jac(x):
        s, s1 = slide_derivatives(geom, th - x[0], 1)
        return np.column_stack([-x[1] * s1, s, np.ones_like(s)])

    sol = scipy.optimize.least_squares(fun, [best[1], *best[2]], jac=jac, method="lm")
    off = float(np.mod(sol.x[0] + np.pi, TWO_PI) - np.pi)
    return off, float(sol.x[1]), float(sol.x[2]), float(np.sqrt(np.mean(sol.fun**2)))


def _motion_from_displacement(rec: Recording, geom, knots_per_rev: int) -> CrankMotion:
    t, d = rec.t, rec.displacement
    period = _period(t, d)
    n_per = period / rec.dt
    if (t[-1] - t[0]) < 1.5 * period:
        raise RecordingError(
            f"{rec.path}: {(t[-1] - t[0]) / period:.2f} revolutions recorded; "
            f"recovering the crank motion from the displacement needs at least "
            f"1.5"
        )
    starts = []
    for sign in (1.0, -1.0):  # a sensor may read the height (up) instead of s (down)
        try:
            starts.append(
                _fit_displacement(rec, geom, knots_per_rev, period, n_per, sign, refine=False)
            )
        except RecordingError:
            if sign > 0:
                raise
    # refine the orientation whose dead centres explain the signal better
    sign = min(starts, key=lambda f: f[0])[1]
    return _fit_displacement(rec, geom, knots_per_rev, period, n_per, sign)


def _fit_displacement(rec, geom, knots_per_rev, period, n_per, sign, refine=True):
    t, d = rec.t, rec.displacement
    win = max(5, int(n_per / 25) | 1)
    ds = sign * (scipy.signal.savgol_filter(d, win, 2) if win < len(d) else d)
    span = float(ds.max() - ds.min())
    kw = dict(distance=max(1, int(0.6 * n_per)), prominence=0.5 * span)
    tdc, _ = scipy.signal.find_peaks(-ds, **kw)
    bdc, _ = scipy.signal.find_peaks(ds, **kw)
    if len(tdc) + len(bdc) < 2:
        raise RecordingError(f"{rec.path}: no dead centres found in the displacement")
    theta_bdc = float(geom.theta_bdc)
    events = sorted([(t[i], 0) for i in tdc] + [(t[i], 1) for i in bdc])
    # number the events: each TDC -> BDC or BDC -> TDC step is one half-cycle
    ang = []
    if events[0][1] == 0:
        a = 0.0
    else:
        a = theta_bdc
    ang.append(a)
    for (tp, kp), (tn, kn) in zip(events[:-1], events[1:], strict=True):
        gapcyc = (tn - tp) / period
        if kp == 0 and kn == 1:
            a += theta_bdc + TWO_PI * round(gapcyc - theta_bdc / TWO_PI)
        elif kp == 1 and kn == 0:
            a += (TWO_PI - theta_bdc) + TWO_PI * round(gapcyc - (1 - theta_bdc / TWO_PI))
        else:
            a += TWO_PI * max(1, round(gapcyc))
        ang.append(a)
    te = np.array([e[0] for e in events])
    ang = np.array(ang)
    w0 = TWO_PI / period
    te = np.r_[t[0], te, t[-1]]
    ang = np.r_[ang[0] - w0 * (te[1] - t[0]), ang, ang[-1] + w0 * (t[-1] - te[-2])]
    if te[1] == te[0]:
        te, ang = te[1:], ang[1:]
    if te[-1] == te[-2]:
        te, ang = te[:-1], ang[:-1]
    th0 = scipy.interpolate.PchipInterpolator(te, ang)(t)
    knots = _knots(t[0], t[-1], period, knots_per_rev)
    spl = _lsq(t, th0, knots)
    B = scipy.interpolate.BSpline.design_matrix(t, knots, 3).toarray()
    s_ = slide_derivatives(geom, th0, 0)[0]
    (g0, z0), *_ = np.linalg.lstsq(np.column_stack([s_, np.ones_like(s_)]), d, rcond=None)
    m = B.shape[1]

    def fun(x):
        return x[m] * slide_derivatives(geom, B @ x[:m], 0)[0] + x[m + 1] - d

    def jac(x):
        s, s1 = slide_derivatives(geom, B @ x[:m], 1)
        return np.column_stack([(x[m] * s1)[:, None] * B, s, np.ones_like(s)])

    if not refine:  # the cost of the start, for choosing the orientation
        return float(np.sum(fun(np.r_[spl.c, g0, z0]) ** 2)), sign
    x, r = _gauss_newton(fun, jac, np.r_[spl.c, g0, z0])
    # number the cycles from the first TDC in the recording
    shift = TWO_PI * math.floor(float(scipy.interpolate.BSpline(knots, x[:m], 3)(t[0])) / TWO_PI)
    spl = scipy.interpolate.BSpline(knots, x[:m] - shift, 3)
    rms = float(np.sqrt(np.mean(r**2)))
    return CrankMotion(
        spl,
        t[0],
        t[-1],
        "displacement",
        float(spl(t[0])),
        float(x[m]),
        float(x[m + 1]),
        rms,
        None,
        knots_per_rev,
    )


def _gauss_newton(fun, jac, x, max_iter: int = 50, tol: float = 1e-10):
    """Levenberg-Marquardt on the normal equations (few parameters, many samples)."""
    r = fun(x)
    cost = float(r @ r)
    mu = 1e-6
    for _ in range(max_iter):
        J = jac(x)
        A = J.T @ J
        g = J.T @ r
        D = np.diag(np.diag(A)) + 1e-300
        while True:
            step = np.linalg.solve(A + mu * D, -g)
            xn = x + step
            rn = fun(xn)
            cn = float(rn @ rn)
            if cn <= cost:
                mu = max(mu / 10, 1e-12)
                break
            mu *= 10
            if mu > 1e8:
                return x, r
        done = cost - cn <= tol * cost
        x, r, cost = xn, rn, cn
        if done:
            break
    return x, r
