"""Servo drive: a motor on the crankshaft through a gear, and a variable crank-speed profile.

MODEL.md, "Servo drive". The crank follows a motion profile instead of turning at
constant speed. In rotary mode the profile is the crank speed as a function of the crank
angle from TDC: a periodic cubic spline through ``K`` knots of ``theta_dot^2`` (or of
``log theta_dot``), smooth (C2) and linear in its ``K`` knot values, the profile's
parameters (:class:`SpeedProfile`). Everything else follows
exactly from it:

* ``theta_ddot = d theta_dot / dt = theta_dot d theta_dot / d theta = theta_dot^2 y'``;
* the time ``t(theta) = int_0^theta d theta / theta_dot`` (Gauss–Legendre on each knot
  interval, where the integrand ``exp(-y)`` is analytic), the cycle time
  ``Tc = t(2 pi)``;
* the crank torque ``T`` of the drive's Newton–Euler inverse dynamics at
  ``(theta, theta_dot, theta_ddot)`` (``PressModel.response``), friction and process
  loads included, plus the shaft and gear inertia ``J_s theta_ddot``;
* the motor torque ``tau_m = T / (i eta) + J_m i theta_ddot`` when motoring
  (``T theta_dot > 0``), ``T eta_r / i + J_m i theta_ddot`` when regenerating
  (:class:`ServoMotor`).

Cycle integrals are taken in the crank angle (``dt = d theta / theta_dot``) by
Gauss–Legendre quadrature on panels split at every kink of an integrand: the drive's
analytic breakpoints (TDC, BDC, the rod's reversals, the load knots:
``PressModel.breakpoints``), the knots of the profile, and the kinks that only the motion
reveals (zeros of the motor torque, where the gear efficiency and the no-regeneration
energy switch; zeros of each guide force, where its Coulomb friction reverses). Those
last are found on the real design and kept real: an integrand that is continuous across
a kink has no boundary term in its derivative, so the complex-step derivatives of the
integrals stay exact. Every function here is complex-step safe in the drive's design and
in the profile's knot values.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .._typing import Array
from ..errors import ModelError, shown
from .press import TWO_PI, PressModel, gauss_legendre

__all__ = [
    "ServoMotor",
    "SpeedProfile",
    "ReversalError",
    "PROFILE_FORMS",
    "ServoCycle",
    "servo_cycle",
    "kink_angles",
    "event_knots",
    "dense_grid",
    "feedforward_basis",
    "motor_torque_at",
    "cam_table",
    "contact_speed",
    "event_times",
    "dwell_time",
    "feed_time",
]

N_GAUSS = 20  # Gauss–Legendre nodes per panel
N_GAUSS_DENSE = 4  # ... per panel of a profile with a dense basis (panels of <= 2 deg)
KINK_TOL = 1e-13  # kink angles [rad]: a kink misplaced by d costs O(d^2) in an integral
KINK_ITERS = 80


def _finite(name: str, value, unit: str, lower: float | None = None, strict=False) -> float:
    v = np.real(value)
    if np.ndim(v) != 0 or not np.isfinite(v):
        raise ModelError(f"servo motor: {name} must be a finite number, got {shown(value)}")
    if lower is not None and (v <= lower if strict else v < lower):
        rel = ">" if strict else ">="
        raise ModelError(
            f"servo motor: {name} must be {rel} {lower:g} {unit}, got "
            f"{shown(value)} {unit}".replace("  ", " ")
        )
    return value


@dataclass(frozen=True)
class ServoMotor:
    """A servo motor on the crankshaft through a gear (MODEL.md, "Servo drive").

    Parameters
    ----------
    ratio : float
        Gear ratio ``i`` = motor angle / crank angle [1], > 0.
    rotor_inertia : float
        Rotor inertia ``J_m`` [kg m^2], >= 0; reflected to the crank as ``J_m i^2``.
    shaft_inertia : float
        Shaft and gear inertia on the crank side ``J_s`` [kg m^2], >= 0 (besides the
        drive's own flywheel, which its inverse dynamics already holds).
    efficiency : float
        Gear efficiency when motoring, in (0, 1].
    regen_efficiency : float or None
        Gear efficiency when the crank drives the motor (regenerating), in (0, 1];
        default ``efficiency``.
    peak_torque, rms_torque : float
        Motor limits: peak and continuous (RMS) torque [N m], > 0 (``inf``: none).
    max_speed : float
        Largest motor speed [rad/s], > 0 (``inf``: none).
    envelope : (speeds, torques) or None
        Torque–speed envelope of the motor: the largest torque [N m] at each motor speed
        [rad/s], speeds increasing from 0, linear between the points.
    name : str
    """

    ratio: float
    rotor_inertia: float = 0.0
    shaft_inertia: float = 0.0
    efficiency: float = 1.0
    regen_efficiency: float | None = None
    peak_torque: float = np.inf
    rms_torque: float = np.inf
    max_speed: float = np.inf
    envelope: tuple[Sequence[float], Sequence[float]] | None = None
    name: str = "motor"

    def __post_init__(self):
        _finite("gear ratio", self.ratio, "", 0.0, strict=True)
        _finite("rotor inertia", self.rotor_inertia, "kg m^2", 0.0)
        _finite("shaft and gear inertia", self.shaft_inertia, "kg m^2", 0.0)
        for name in ("efficiency", "regen_efficiency"):
            v = getattr(self, name)
            if v is None:
                continue
            if not (np.isfinite(np.real(v)) and 0 < np.real(v) <= 1):
                raise ModelError(
                    f"servo motor: gear {name.replace('_', ' ')} must be in (0, 1], got {shown(v)}"
                )
        for name, unit in (("peak_torque", "N m"), ("rms_torque", "N m"), ("max_speed", "rad/s")):
            v = np.real(getattr(self, name))
            if np.ndim(v) != 0 or np.isnan(v) or v <= 0:
                raise ModelError(
                    f"servo motor: {name.replace('_', ' ')} must be > 0 {unit}, "
                    f"got {shown(getattr(self, name))} {unit}"
                )
        if self.envelope is not None:
            w, tq = (np.asarray(a, dtype=float) for a in self.envelope)
            if w.ndim != 1 or w.shape != tq.shape or w.size < 2:
                raise ModelError(
                    "servo motor: the torque-speed envelope needs two columns of "
                    "equal length >= 2 (speeds, torques)"
                )
            if not (np.all(np.isfinite(w)) and np.all(np.isfinite(tq))):
                raise ModelError("servo motor: the torque-speed envelope must be finite")
            if w[0] != 0 or np.any(np.diff(w) <= 0):
                raise ModelError(
                    "servo motor: the envelope's speeds must start at 0 and "
                    f"increase, got {shown(w)} rad/s"
                )
            if np.any(tq <= 0):
                raise ModelError(
                    f"servo motor: the envelope's torques must be > 0 N m, got {shown(tq)} N m"
                )
            object.__setattr__(self, "envelope", (w, tq))

    @property
    def eta_regen(self) -> float:
        """The gear efficiency while regenerating [1]: its own, else the forward one."""
        return self.efficiency if self.regen_efficiency is None else self.regen_efficiency

    @property
    def reflected_inertia(self) -> float:
        """Rotor inertia seen at the crank, ``J_m i^2`` [kg m^2]."""
        return self.rotor_inertia * self.ratio**2

    def torque(self, crank_torque, theta_dot, theta_ddot) -> Array:
        """Motor torque ``tau_m`` [N m] for the drive's crank torque ``T`` [N m] (without
        the shaft and gear inertia, added here) at crank speed and acceleration."""
        i = self.ratio
        Tc = crank_torque + self.shaft_inertia * theta_ddot
        g = Tc / i
        motoring = np.real(Tc * theta_dot) > 0
        return (
            np.where(motoring, g / self.efficiency, g * self.eta_regen)
            + self.rotor_inertia * i * theta_ddot
        )

    def envelope_torque(self, motor_speed) -> Array:
        """Largest motor torque at motor speed ``|motor_speed|`` [N m] (``peak_torque``
        without an envelope); linear between the table's points, its last value beyond
        (the speed limit bounds the speed); complex-step safe."""
        w = np.sqrt(motor_speed * motor_speed)
        if self.envelope is None:
            return self.peak_torque + 0.0 * w
        ws, tq = self.envelope
        k = np.clip(np.searchsorted(ws, np.real(w), side="right") - 1, 0, ws.size - 2)
        slope = (tq[k + 1] - tq[k]) / (ws[k + 1] - ws[k])
        out = tq[k] + slope * (w - ws[k])
        return np.where(np.real(w) >= ws[-1], tq[-1] + 0.0 * w, out)


class ReversalError(ModelError):
    """A rotary profile whose crank speed reaches zero (the crank would reverse)."""


#: forms of a rotary profile: the spline interpolates log theta_dot or theta_dot^2
PROFILE_FORMS = ("square", "log")


class SpeedProfile:
    """Crank speed over the crank angle from TDC (rotary mode), a periodic cubic spline.

    ``form="square"`` (default): the spline ``u(theta)`` interpolates ``theta_dot^2``, so
    ``theta_dot = sqrt(u)`` and ``theta_ddot = u' / 2``: the inverse dynamics without
    friction are then affine in the knot values (``T = J u'/2 + J' u/2 + Q``) and the
    cycle time ``int u^(-1/2) d theta`` is convex in them, which makes a minimax of the
    torque nearly convex. A ``u`` that reaches zero between the knots raises
    :class:`ReversalError`. ``form="log"``: the spline ``y`` interpolates ``log theta_dot``,
    ``theta_dot = exp(y) > 0`` by construction and ``theta_ddot = theta_dot^2 y'``.

    The spline goes through the knots ``(knots[k], values[k])``; it is linear in the values,
    so its piecewise polynomial coefficients are a fixed matrix times the values (any
    batch of values, complex ones included). Evaluation takes any angles, complex ones
    too (the complex step in the angle gives exact angle derivatives).

    With a ``basis`` (a fixed periodic function ``phi(theta)``, given by its values at its
    own dense knots and interpolated by a periodic cubic spline) the profile is
    ``spline(theta) + c phi(theta)`` with the coefficient ``c`` as one more value after
    the knot values (:func:`feedforward_basis`: the shape that keeps the motor torque
    constant).

    Parameters
    ----------
    knots : array_like, shape (K,)
        Crank angles from TDC [rad], strictly increasing, within one turn
        (``knots[-1] - knots[0] < 2 pi``), K >= 3.
    form : {"square", "log"}
    basis : (angles, values), optional
        The fixed function ``phi`` at its knots [rad], in the form's unit.
    """

    def __init__(self, knots, form: str = "square", basis=None):
        from scipy.interpolate import CubicSpline

        if form not in PROFILE_FORMS:
            raise ModelError(f"speed profile: unknown form {form!r}; known: {PROFILE_FORMS}")
        self.form = form
        k = np.asarray(knots, dtype=float).ravel()
        if k.size < 3 or not np.all(np.isfinite(k)) or np.any(np.diff(k) <= 0):
            raise ModelError(
                f"speed profile: the knots must be >= 3 finite increasing angles, "
                f"got {shown(k)} rad"
            )
        if k[-1] - k[0] >= TWO_PI:
            raise ModelError("speed profile: the knots must lie within one turn (2 pi)")
        self.knots = k
        K = k.size
        self.ends = np.append(k, k[0] + TWO_PI)  # interval ends, (K + 1,)
        eye = np.eye(K)
        cs = CubicSpline(self.ends, np.vstack([eye, eye[:1]]), bc_type="periodic")
        self.matrix = cs.c  # (4, K, K): coefficient j of interval p per unit value k
        self.basis = None
        panel = k
        if basis is not None:
            bk, bv = (np.asarray(a, dtype=float).ravel() for a in basis)
            if bk.shape != bv.shape or not np.all(np.isfinite(bv)):
                raise ModelError("speed profile: the basis needs finite values at its knots")
            self.basis = (SpeedProfile(bk, form=form), bv)
            panel = np.union1d(k, np.mod(bk - k[0], TWO_PI) + k[0])
        # the time integral's panels: every knot of the spline and of the basis
        self.panel_ends = np.append(panel, panel[0] + TWO_PI)
        # the basis's knots are dense: a few Gauss nodes per (short) panel suffice
        self.n_gauss = N_GAUSS if basis is None else N_GAUSS_DENSE

    @property
    def size(self) -> int:
        """Number of parameters: the knot values (and the basis coefficient)."""
        return self.knots.size + (self.basis is not None)

    @property
    def breakpoints(self) -> Array:
        """Angles where the profile's third derivative may jump [rad] (its and its basis's
        knots)."""
        return self.panel_ends[:-1]

    def values_of(self, speed, coefficient: float = 0.0) -> Array:
        """Parameters of a crank speed [rad/s] (> 0) at the knots (a scalar: constant),
        with the basis coefficient ``coefficient`` (the basis then adds to it)."""
        w = np.broadcast_to(np.asarray(speed, dtype=float), self.knots.shape)
        if np.any(~np.isfinite(w)) or np.any(w <= 0):
            raise ReversalError(
                f"speed profile (rotary): the crank speed must stay > 0 rad/s, got {shown(w)} rad/s"
            )
        v = w * w if self.form == "square" else np.log(w)
        return v if self.basis is None else np.append(v, coefficient)

    def speed_of(self, values) -> Array:
        """Crank speed at the knots [rad/s] of the parameters."""
        v = self.log_speed(self.knots, values, 0)[0]
        return np.sqrt(v) if self.form == "square" else np.exp(v)

    def inverse_speed(self, theta, values) -> Array:
        """``1 / theta_dot`` at ``theta`` (the integrand of the time)."""
        u = self.log_speed(theta, values, 0)[0]
        if self.form == "log":
            return np.exp(-u)
        self._check(u, theta)
        return 1.0 / np.sqrt(u)

    def _check(self, u, theta):
        bad = np.real(u) <= 0
        if np.any(bad):
            at = np.real(np.broadcast_to(theta, np.shape(u)))[bad]
            raise ReversalError(
                "speed profile (rotary): the crank speed reaches zero between the knots "
                f"(speed^2 = {float(np.min(np.real(u))):.6g} rad^2/s^2 at "
                f"{np.degrees(at.ravel()[0]):.6g} deg): the crank would reverse; raise the "
                "knot values near it or use more knots"
            )

    def coefficients(self, values) -> Array:
        """Polynomial coefficients ``batch + (4, K)`` of the knot values ``batch + (K,)``."""
        v = np.asarray(values)[..., : self.knots.size]
        if v.shape[-1:] != (self.knots.size,):
            raise ModelError(
                f"speed profile: {self.size} values expected, got shape {np.shape(values)}"
            )
        # the spline of the deviations from the mean, plus the mean: a constant profile is
        # exactly constant (the basis sums to one only to rounding)
        mean = np.mean(v, axis=-1, keepdims=True)
        c = np.einsum("jpk,...k->...jp", self.matrix, v - mean)
        return np.concatenate([c[..., :3, :], c[..., 3:, :] + mean[..., None]], axis=-2)

    def _local(self, theta, ends=None):
        """Interval index and local coordinate of ``theta`` (any shape, complex allowed)."""
        ends = self.ends if ends is None else ends
        th = np.asarray(theta)
        turns = np.floor((np.real(th) - ends[0]) / TWO_PI)
        w = th - TWO_PI * turns  # in [k0, k0 + 2 pi)
        idx = np.clip(np.searchsorted(ends, np.real(w), side="right") - 1, 0, ends.size - 2)
        return idx, w - ends[idx], turns

    def log_speed(self, theta, values, order: int = 1) -> list[Array]:
        """The profile and its angle derivatives ``[y, y', ...]`` up to ``order`` (<= 3) at
        ``theta`` (``y`` is log theta_dot or theta_dot^2, by the form).

        Shapes broadcast ``values``' batch against ``theta``: ``batch + theta's last axis``.
        """
        v = np.asarray(values)
        if v.shape[-1:] != (self.size,):
            raise ModelError(f"speed profile: {self.size} values expected, got shape {v.shape}")
        c = self.coefficients(v)
        idx, u, _ = self._local(theta)
        batch = np.broadcast_shapes(c.shape[:-2], idx.shape[:-1])
        idx = np.broadcast_to(idx, batch + idx.shape[-1:])
        cc = np.broadcast_to(c, batch + c.shape[-2:])
        c3, c2, c1, c0 = (np.take_along_axis(cc[..., j, :], idx, axis=-1) for j in range(4))
        out = [((c3 * u + c2) * u + c1) * u + c0]
        if order >= 1:
            out.append((3 * c3 * u + 2 * c2) * u + c1)
        if order >= 2:
            out.append(6 * c3 * u + 2 * c2)
        if order >= 3:
            out.append(6 * c3 + 0 * u)
        if self.basis is not None:
            spline, bv = self.basis
            coef = v[..., -1:]
            out = [
                o + coef * b for o, b in zip(out, spline.log_speed(theta, bv, order), strict=True)
            ]
        return out

    def motion(self, theta, values) -> tuple[Array, Array]:
        """Crank speed ``theta_dot`` [rad/s] and acceleration ``theta_ddot`` [rad/s^2] at
        ``theta``."""
        y, y1 = self.log_speed(theta, values, 1)
        if self.form == "square":
            self._check(y, theta)
            return np.sqrt(y), 0.5 * y1
        wd = np.exp(y)
        return wd, wd * wd * y1

    def interval_times(self, values) -> Array:
        """Time spent in each panel (between consecutive :attr:`breakpoints`),
        ``batch + (P,)`` [s]."""
        v = np.asarray(values)
        e = self.panel_ends
        a, b = e[:-1], e[1:]
        x, wts = gauss_legendre(self.n_gauss)
        half = 0.5 * (b - a)
        nodes = ((0.5 * (a + b))[:, None] + half[:, None] * x).ravel()
        y = self.inverse_speed(nodes, v)
        y = y.reshape(y.shape[:-1] + (a.size, self.n_gauss))
        return half * np.sum(wts * y, axis=-1)

    def cycle_time(self, values) -> Array:
        """Cycle time ``Tc = int_0^{2 pi} d theta / theta_dot`` [s], shape ``batch``."""
        return np.sum(self.interval_times(values), axis=-1)

    def time(self, theta, values) -> Array:
        """Time from TDC ``t(theta)`` [s] at angles ``theta`` (shape ``(n,)`` or ``batch +
        (n,)``; complex ones too), ``batch + (n,)``; ``t(2 pi k + theta) = k Tc + t(theta)``."""
        v = np.asarray(values)
        dt = self.interval_times(v)
        start = np.concatenate([np.zeros_like(dt[..., :1]), np.cumsum(dt, axis=-1)], axis=-1)
        Tc = start[..., -1:]
        x, wts = gauss_legendre(self.n_gauss)
        ends = self.panel_ends

        def from_k0(angles):  # time from the first panel end, whole turns counted
            angles = np.atleast_1d(angles)
            idx, u, turns = self._local(angles, ends)
            a = ends[idx]
            nodes = (a + 0.5 * u)[..., None] + (0.5 * u)[..., None] * x  # (..., n, g)
            y = self.inverse_speed(nodes.reshape(nodes.shape[:-2] + (-1,)), v)
            y = y.reshape(y.shape[:-1] + nodes.shape[-2:])
            part = 0.5 * u * np.sum(wts * y, axis=-1)
            st = np.broadcast_to(start, part.shape[:-1] + start.shape[-1:])
            return np.take_along_axis(st, np.broadcast_to(idx, part.shape), -1) + part + turns * Tc

        return from_k0(np.asarray(theta)) - from_k0(np.zeros(1))

    def angle_at(self, t, values, iters: int = 30) -> Array:
        """Crank angle at the times ``t`` from TDC [s] (shape (n,)) of one real profile: Newton
        on ``t(theta) = t`` (``dt/dtheta = 1 / theta_dot``) from the mean-speed guess."""
        v = np.asarray(values, dtype=float)
        t = np.asarray(t, dtype=float)
        Tc = float(self.cycle_time(v))
        th = TWO_PI * t / Tc
        for _ in range(iters):
            err = self.time(th, v) - t
            wd, _ = self.motion(th, v)
            step = err * wd
            th = th - step
            if np.max(np.abs(step)) < 1e-14:
                break
        return th


def event_knots(
    press: PressModel, n_knots: int, heights: Sequence[float] = (), spacing: float = np.radians(1.0)
) -> Array:
    """Knots of a speed profile placed by the process events [rad].

    The events: TDC, BDC, the rod's reversals and every knot of every station's load
    (contact, break-through, the end of the load: :meth:`PressModel.breakpoints`), and the
    down- and up-stroke crossings of each height in ``heights`` (e.g. the feed height),
    at every station. Events closer than ``spacing`` merge (the first is kept); each load
    window gets a knot a ``spacing`` before it starts and after it ends. The remaining knots
    split the largest gaps in halves, one at a time, so that the free part of the cycle is
    covered evenly. With more events than ``n_knots`` the closest pairs merge first.
    """
    real = press.real_design()
    ev = list(np.real(np.ravel(real.breakpoints())))
    offsets = [float(np.real(np.ravel(real.station_offset(st))[0])) for st in real.stations]
    for h in heights:
        for off in offsets:
            ev.append(float(np.real(np.ravel(real.downstroke_angle(h))[0])) - off)
            ev.append(float(np.real(np.ravel(real.upstroke_angle(h))[0])) - off)
    for st, off in zip(real.stations, offsets, strict=True):
        if st.load is None or st.load.peak_force <= 0:
            continue
        H = float(np.min(np.real(real.stroke)))
        hs = [h for h in st.load.knots if 0 < h < H]
        if hs:
            ang = np.real(np.ravel(real.downstroke_angle(np.array(hs))))
            ev += [float(ang.min()) - off - spacing, float(ang.max()) - off + spacing]
    return _spread_knots(ev, n_knots, spacing)


def _spread_knots(ev, n_knots: int, spacing: float) -> Array:
    """``n_knots`` knots from the event angles ``ev`` (see :func:`event_knots`)."""
    ev = np.sort(np.mod(np.array(ev), TWO_PI))
    keep = [ev[0]]
    for a in ev[1:]:
        if a - keep[-1] >= spacing and (keep[0] + TWO_PI) - a >= spacing:
            keep.append(a)
    k = list(keep)
    while len(k) > n_knots:  # merge the closest pair
        g = np.diff(np.append(k, k[0] + TWO_PI))
        j = int(np.argmin(g))
        del k[(j + 1) % len(k)]
    while len(k) < n_knots:
        g = np.diff(np.append(k, k[0] + TWO_PI))
        j = int(np.argmax(g))
        k.insert(j + 1, k[j] + 0.5 * g[j])
    k = np.sort(np.mod(np.array(k), TWO_PI))
    return k


def contact_speed(
    press: PressModel, profile: SpeedProfile, values, height, station: int = 0
) -> Array:
    """Slide speed ``ds/dt = ds/dtheta theta_dot`` [m/s] where station ``station`` passes
    ``height`` above BDC on the down-stroke (its die contact), shape ``batch``."""
    st = press.stations[station]
    th = press.downstroke_angle(height)  # the station's own angle
    ds = press.slide_derivatives(np.asarray(th)[..., None], 1)[1][..., 0]
    wd, _ = profile.motion(np.asarray(th - press.station_offset(st))[..., None], values)
    return ds * wd[..., 0]


def event_times(press: PressModel, profile: SpeedProfile, values, heights) -> tuple[Array, Array]:
    """Times from TDC [s] at which station 0's slide passes each of ``heights`` above BDC on
    the down-stroke and on the up-stroke, each ``batch + (len(heights),)``."""
    h = np.atleast_1d(np.asarray(heights, dtype=float))
    down, up = press.downstroke_angle(h), press.upstroke_angle(h)
    return profile.time(down, values), profile.time(up, values)


def dwell_time(press: PressModel, profile: SpeedProfile, values, distance) -> Array:
    """Time in which station 0's slide is within ``distance`` of BDC [s]."""
    down, up = event_times(press, profile, values, [distance])
    return (up - down)[..., 0]


def feed_time(press: PressModel, profile: SpeedProfile, values, height) -> Array:
    """Time per cycle in which every punch is more than ``height`` above BDC [s].

    Station ``k`` is below from its down-stroke to its up-stroke crossing, at station-0
    angles shifted back by its lead ``k phi``; all together they are below from the
    earliest down-stroke crossing to the latest up-stroke crossing (overlapping windows:
    leads smaller than the window), the feed has the rest of the cycle.
    """
    down = press.downstroke_angle(height)
    up = press.upstroke_angle(height)
    offs = [np.asarray(press.station_offset(st)) for st in press.stations]
    k_first = int(np.argmax([float(np.max(np.real(o))) for o in offs]))
    k_last = int(np.argmin([float(np.min(np.real(o))) for o in offs]))
    a = np.asarray(down - offs[k_first])[..., None]
    b = np.asarray(up - offs[k_last])[..., None]
    t_below = profile.time(b, values) - profile.time(a, values)
    return profile.cycle_time(values) - t_below[..., 0]


def dense_grid(
    press: PressModel,
    step: float = np.radians(2.0),
    per_window: int = 60,
    margin: float = np.radians(1.0),
) -> Array:
    """Crank angles (station 0, in ``[0, 2 pi)``) even at ``step`` over the cycle, with
    ``per_window`` even points across each station's load window (from ``margin`` before
    its first load knot to ``margin`` after its last), where the torque changes within a
    degree or two, and the drive's breakpoints."""
    real = press.real_design()
    pts = [np.arange(0.0, TWO_PI, step), np.real(np.ravel(real.breakpoints()))]
    H = float(np.min(np.real(real.stroke)))
    for st in real.stations:
        if st.load is None or st.load.peak_force <= 0:
            continue
        hs = np.array([h for h in st.load.knots if 0 < h < H])
        if hs.size == 0:
            continue
        ang = np.real(np.ravel(real.downstroke_angle(hs))) - float(
            np.real(np.ravel(real.station_offset(st))[0])
        )
        pts.append(np.linspace(ang.min() - margin, ang.max() + margin, per_window))
    g = np.unique(np.mod(np.concatenate(pts), TWO_PI))
    keep = np.diff(np.append(g, g[0] + TWO_PI)) > 1e-7  # merge points closer than 1e-7 rad
    return g[keep]


def feedforward_basis(
    press: PressModel,
    motor: ServoMotor,
    cycle_time: float,
    form: str = "square",
    grid: Array | None = None,
) -> tuple[Array, Array]:
    """The profile shape that holds the motor torque constant, as a basis of a profile.

    At constant speed ``w`` the crank torque is ``T0(theta)``; its cumulative deviation
    from the mean, ``E(theta) = int_0^theta (T0 - mean T0)`` (the energy a flywheel
    buffers: :class:`~pressopt.model.press.CycleWork`), is the work the drive's kinetic energy
    must give and take back for the motor torque to stay at the mean. Without friction
    ``T = d/dtheta (J u / 2) + V' + Q`` with ``u = theta_dot^2`` and ``J(theta)`` the
    drive's effective inertia plus ``J_s + J_m i^2``; at constant speed
    ``E = (J - J(0)) w^2 / 2 + V - V(0) + W`` (``V`` potential energy, ``W`` the loads'
    cumulative work), so ``u = w^2 - 2 E / J`` gives ``J u / 2 = J(0) w^2 / 2 - (V - V(0))
    - W`` and a constant ``i tau_m`` equal to the cycle's mean torque: the lower bound of
    the peak torque, reached exactly. The basis is ``phi = -2 E / J`` (form "square"; its
    first-order image ``-E / (J w^2)`` in log speed for form "log"), at the angles ``grid``
    (default :func:`dense_grid`) of the real design; friction and the change of the
    friction with the motion are left to the spline and the coefficient.
    """
    real = press.real_design()
    w = TWO_PI / float(cycle_time)
    p0 = real.with_(omega=w)
    th = dense_grid(real) if grid is None else np.asarray(grid, dtype=float)
    _, work = p0.cycle_work()
    E = np.real(np.ravel(work.at(th, 0)))
    J = np.real(np.ravel(p0.effective_inertia(th))) + motor.shaft_inertia + motor.reflected_inertia
    phi = -2.0 * E / J
    return th, (phi if form == "square" else phi / (2.0 * w * w))


def _panels(bp, n_gauss: int) -> tuple[Array, Array]:
    """Gauss nodes and weights over one cycle on panels between the sorted breakpoints."""
    order = np.argsort(np.real(bp), axis=-1)
    bp = np.take_along_axis(bp, order, axis=-1)
    ends = np.concatenate([bp, bp[..., :1] + TWO_PI], axis=-1)
    a, b = ends[..., :-1], ends[..., 1:]
    x, wts = gauss_legendre(n_gauss)
    half = 0.5 * (b - a)
    nodes = (a + half)[..., None] + half[..., None] * x
    weights = half[..., None] * wts
    shape = nodes.shape[:-2] + (-1,)
    return nodes.reshape(shape), weights.reshape(shape)


def motor_torque_at(
    press: PressModel, motor: ServoMotor, profile: SpeedProfile, values, theta
) -> tuple[Array, Array, Array, object]:
    """Motor torque at station-0 crank angles ``theta``: ``(tau_m, theta_dot, theta_ddot,
    response)``; complex-step safe in the design, the knot values and the angle."""
    wd, wdd = profile.motion(theta, values)
    resp = press.response(theta, wd, wdd)
    return motor.torque(resp.torque, wd, wdd), wd, wdd, resp


def _kink_signals(press, motor, profile, values, theta) -> Array:
    """Signals whose zeros are kinks of the cycle integrands: the crank-side torque (the
    gear efficiency switches), the motor torque (the energy drawn without regeneration)
    and each station's guide force (friction)."""
    wd, wdd = profile.motion(theta, values)
    resp = press.response(theta, wd, wdd)
    sig = [resp.torque + motor.shaft_inertia * wdd, motor.torque(resp.torque, wd, wdd)]
    if getattr(press.friction, "guide", 0) > 0:
        sig += [np.broadcast_to(st.guide_force, sig[0].shape) for st in resp.stations]
    return np.stack([np.broadcast_to(s, np.shape(sig[0])) for s in sig])


def kink_angles(
    press: PressModel, motor: ServoMotor, profile: SpeedProfile, values, n_gauss: int | None = None
) -> Array:
    """Kinks that the motion reveals, on one real design and profile [rad], shape (m,).

    Sign changes of :func:`_kink_signals` between consecutive Gauss nodes and ends of the
    analytic panels, each bracket closed by the Illinois method (Dowell & Jarratt (1971),
    BIT 11). A jump of a signal across its sign at a breakpoint gives a root at the
    breakpoint: an empty panel.
    """
    values = np.asarray(np.real(values), dtype=float)
    n_gauss = profile.n_gauss if n_gauss is None else n_gauss
    bp = np.concatenate([np.real(np.ravel(press.breakpoints())), profile.breakpoints])
    return _sign_roots(lambda th: _kink_signals(press, motor, profile, values, th), bp, n_gauss)


def _sign_roots(signals, bp: Array, n_gauss: int) -> Array:
    """Zeros of the rows of ``signals(nodes)`` over one period [rad]: sign changes between
    consecutive Gauss nodes and panel ends of the breakpoints ``bp``, closed by Illinois."""
    nodes, _ = _panels(bp, n_gauss)
    # the panel ends too: a zero between a panel's end and its last node is no jump
    nodes = np.sort(np.concatenate([nodes, np.mod(bp, TWO_PI)]))
    nodes = np.append(nodes, nodes[0] + TWO_PI)
    sig = signals(nodes)  # (k, n)
    sig = sig.reshape(sig.shape[0], -1)
    change = np.sign(sig[:, :-1]) * np.sign(sig[:, 1:]) < 0
    which, at = np.nonzero(change)
    if at.size == 0:
        return np.zeros(0)
    lo, hi = nodes[at].copy(), nodes[at + 1].copy()
    flo, fhi = sig[which, at].copy(), sig[which, at + 1].copy()
    x = lo
    side = np.zeros(lo.shape)
    cols = np.arange(which.size)
    for _ in range(KINK_ITERS):
        x_new = np.clip(hi - fhi * (hi - lo) / np.where(fhi == flo, 1.0, fhi - flo), lo, hi)
        done = np.max(np.abs(x_new - x)) <= KINK_TOL
        x = x_new
        if done:
            break
        fx = signals(x)[which, cols]
        left = np.sign(fx) == np.sign(flo)
        fhi = np.where(left & (side > 0), 0.5 * fhi, fhi)
        flo = np.where(~left & (side < 0), 0.5 * flo, flo)
        lo, flo = np.where(left, x, lo), np.where(left, fx, flo)
        hi, fhi = np.where(left, hi, x), np.where(left, fhi, fx)
        side = np.where(left, 1.0, -1.0)
        zero = fx == 0
        lo, hi = np.where(zero, x, lo), np.where(zero, x, hi)
    return x


@dataclass
class ServoCycle:
    """One cycle of a servo drive at the quadrature nodes (arrays ``batch + (N,)``) and its
    integral measures (arrays ``batch``).

    Rotary mode: the nodes are crank angles and ``dt = d theta / theta_dot``. Pendulum mode
    (``phase_speed`` given): the nodes are phases of the swing (:class:`PendulumProfile`),
    ``dt = d phi / phi_dot``, and the crank speed ``theta_dot`` changes sign.
    """

    nodes: Array  # crank angles from TDC [rad] (pendulum: phases)
    weights: Array  # Gauss weights in the angle [rad] (pendulum: in the phase)
    theta_dot: Array  # [rad/s]
    theta_ddot: Array  # [rad/s^2]
    crank_torque: Array  # drive torque, the shaft and gear inertia excluded [N m]
    motor_torque: Array  # [N m]
    friction_power: Array  # [W]
    process_power: Array  # [W]
    ratio: float = field(default=1.0)
    phase_speed: Array | None = None  # pendulum: d phi / dt [rad/s]

    @cached_property
    def dt(self) -> Array:
        """Time weights ``d theta / theta_dot`` (pendulum ``d phi / phi_dot``) [s]."""
        return self.weights / (self.theta_dot if self.phase_speed is None else self.phase_speed)

    @cached_property
    def cycle_time(self) -> Array:
        """The time of one cycle [s]: the sum of the time steps."""
        return np.sum(self.dt, axis=-1)

    @property
    def strokes_per_minute(self) -> Array:
        """Strokes per minute: one per cycle (rotary), one per swing, two per cycle
        (pendulum)."""
        return (60.0 if self.phase_speed is None else 120.0) / self.cycle_time

    @cached_property
    def rms_torque(self) -> Array:
        """``sqrt((1/Tc) int tau_m^2 dt)`` [N m] (a time average)."""
        return np.sqrt(np.sum(self.dt * self.motor_torque**2, axis=-1) / self.cycle_time)

    @property
    def net_energy(self) -> Array:
        """``int tau_m i theta_dot dt = int tau_m i d theta`` [J] (full regeneration)."""
        if self.phase_speed is not None:
            return self.ratio * np.sum(self.dt * self.motor_torque * self.theta_dot, axis=-1)
        return self.ratio * np.sum(self.weights * self.motor_torque, axis=-1)

    @property
    def drawn_energy(self) -> Array:
        """``int max(tau_m i theta_dot, 0) dt`` [J] (no regeneration)."""
        tm = self.motor_torque
        if self.phase_speed is not None:
            pw = tm * self.theta_dot
            return self.ratio * np.sum(self.dt * np.where(np.real(pw) > 0, pw, 0.0), axis=-1)
        return self.ratio * np.sum(self.weights * np.where(np.real(tm) > 0, tm, 0.0), axis=-1)

    @property
    def friction_work(self) -> Array:
        """The work of friction over the cycle [J] (time integral of the friction power)."""
        return np.sum(self.dt * self.friction_power, axis=-1)

    @property
    def process_work(self) -> Array:
        """The work of the process loads over the cycle [J] (time integral of their power)."""
        return np.sum(self.dt * self.process_power, axis=-1)

    @property
    def crank_work(self) -> Array:
        """``int T d theta`` [J]."""
        if self.phase_speed is not None:
            return np.sum(self.dt * self.crank_torque * self.theta_dot, axis=-1)
        return np.sum(self.weights * self.crank_torque, axis=-1)


def servo_cycle(
    press: PressModel,
    motor: ServoMotor,
    profile: SpeedProfile,
    values,
    kinks: Array | None = None,
    n_gauss: int | None = None,
) -> ServoCycle:
    """The cycle of a servo drive following the profile ``values`` (see the module doc).

    ``kinks``: the motion's kink angles (:func:`kink_angles`, on the real design and
    profile); found here if None (the design and values must then be real, or equal in
    their real parts across the batch).
    """
    values = np.asarray(values)
    n_gauss = profile.n_gauss if n_gauss is None else n_gauss
    if kinks is None:
        real = press.real_design()
        if real.batch_shape:
            raise ModelError("servo cycle of a batch of designs: pass the kink angles")
        kinks = kink_angles(
            real, motor, profile, np.real(values).reshape(-1, profile.size)[0], n_gauss
        )
    bp = press.breakpoints()
    shape = np.broadcast_shapes(np.shape(bp)[:-1], values.shape[:-1])
    extra = np.concatenate([profile.breakpoints, np.asarray(kinks, dtype=float)])
    bp = np.concatenate(
        [np.broadcast_to(bp, shape + bp.shape[-1:]), np.broadcast_to(extra, shape + extra.shape)],
        axis=-1,
    )
    nodes, weights = _panels(bp, n_gauss)
    tm, wd, wdd, resp = motor_torque_at(press, motor, profile, values, nodes)
    return ServoCycle(
        nodes=nodes,
        weights=weights,
        theta_dot=wd,
        theta_ddot=wdd,
        crank_torque=resp.torque,
        motor_torque=tm,
        friction_power=resp.friction_power,
        process_power=resp.process_power,
        ratio=motor.ratio,
    )


def cam_table(profile: SpeedProfile, values, ratio: float, step: float) -> dict[str, Array]:
    """The motion as an electronic cam table at a fixed time step: time [s], crank angle
    from TDC [rad], crank speed [rad/s] and acceleration [rad/s^2], motor angle [rad]
    (``i theta``) over one cycle.

    The step is ``Tc / n`` with ``n = ceil(Tc / step)`` rows per cycle (the step asked for
    or just below it), so that the table closes on the period: row ``n`` (included) is row
    0 one cycle later.
    """
    v = np.asarray(values, dtype=float)
    Tc = float(profile.cycle_time(v))
    if not (np.isfinite(step) and 0 < step <= Tc):
        raise ModelError(
            f"cam table: the time step must be in (0, {Tc:.6g}] s, got {shown(step)} s"
        )
    n = int(np.ceil(Tc / step - 1e-9))
    t = Tc * np.arange(n + 1) / n
    th = profile.angle_at(t, v)
    wd, wdd = profile.motion(th, v)
    return {
        "time": t,
        "crank_angle": th,
        "crank_speed": wd,
        "crank_acceleration": wdd,
        "motor_angle": ratio * th,
    }


# ----- pendulum mode --------------------------------------------------------------------
class PendulumProfile:
    """Pendulum mode: the crank swings between two angles on either side of BDC.

    The crank angle is ``theta(phi) = c - d cos(phi)`` (``c = (a + b) / 2``, ``d = (b - a) / 2``
    for the swing ``(a, b)``, angles from TDC) of the swing's phase ``phi``, and the phase
    is a rotary profile (:class:`SpeedProfile`: ``phi_dot`` a periodic spline of ``phi``,
    the time ``t(phi) = int d phi / phi_dot``). Over one cycle the phase turns once: on
    ``(0, pi)`` the crank swings forward from ``a`` through BDC to ``b``, on ``(pi, 2 pi)``
    back; each swing is one stroke (two strokes a cycle). The reversals are exact:
    ``theta_dot = d sin(phi) phi_dot`` is zero at ``phi = 0, pi`` and nowhere else, so the
    swing reaches both ends and never overshoots, whatever the phase's profile::

        theta_dot  = d sin(phi) phi_dot
        theta_ddot = d cos(phi) phi_dot^2 + d sin(phi) phi_ddot

    Parameters
    ----------
    swing : (a, b)
        The crank angles of the reversals from TDC [rad], ``0 < a < b < 2 pi``.
    knots, form, basis
        Of the phase's profile (:class:`SpeedProfile`).
    """

    def __init__(self, swing, knots, form: str = "square", basis=None):
        a, b = (float(np.real(v)) for v in swing)
        if not (np.isfinite(a) and np.isfinite(b) and 0.0 < a < b < TWO_PI):
            raise ModelError(
                "pendulum profile: the swing must be two crank angles 0 < a < b < 360 deg "
                f"from TDC, got {np.degrees(a):.6g} deg and {np.degrees(b):.6g} deg"
            )
        self.swing = (a, b)
        self.centre, self.half = 0.5 * (a + b), 0.5 * (b - a)
        self.phase = SpeedProfile(knots, form=form, basis=basis)
        self.form, self.knots, self.basis = form, self.phase.knots, self.phase.basis
        self.n_gauss = self.phase.n_gauss

    @property
    def size(self) -> int:
        return self.phase.size

    @property
    def travel(self) -> float:
        """Crank travel per cycle, ``2 (b - a)`` [rad]."""
        return 4.0 * self.half

    @property
    def breakpoints(self) -> Array:
        """The phase profile's breakpoints and the reversals ``0, pi`` [rad] (Coulomb
        friction reverses there)."""
        return np.union1d(np.mod(self.phase.breakpoints, TWO_PI), [0.0, np.pi])

    def values_of(self, speed, coefficient: float = 0.0) -> Array:
        """Parameters of a phase speed [rad/s] (see :meth:`SpeedProfile.values_of`)."""
        return self.phase.values_of(speed, coefficient)

    def angle(self, phi) -> Array:
        """Crank angle from TDC [rad] at the phases ``phi``."""
        return self.centre - self.half * np.cos(phi)

    def phases(self, theta) -> tuple[Array, Array]:
        """The phases at which the crank passes ``theta`` forward (in ``[0, pi]``) and back
        (in ``[pi, 2 pi]``); NaN outside the swing."""
        c = (self.centre - np.asarray(theta, dtype=float)) / self.half
        with np.errstate(invalid="ignore"):
            f = np.where(np.abs(c) <= 1.0, np.arccos(np.clip(c, -1.0, 1.0)), np.nan)
        return f, TWO_PI - f

    def crank_motion(self, phi, values) -> tuple[Array, Array, Array]:
        """Crank angle, speed and acceleration ``(theta, theta_dot, theta_ddot)`` at the
        phases ``phi`` (complex-step safe in the values and the phase)."""
        wd, wdd = self.phase.motion(phi, values)
        sn, cs = self.half * np.sin(phi), self.half * np.cos(phi)
        return self.angle(phi) + 0.0 * wd, sn * wd, cs * wd * wd + sn * wdd

    def motion(self, phi, values) -> tuple[Array, Array]:
        """Crank speed and acceleration at the phases (as :meth:`SpeedProfile.motion`)."""
        return self.crank_motion(phi, values)[1:]

    def cycle_time(self, values) -> Array:
        """Duration of a cycle, two swings [s]."""
        return self.phase.cycle_time(values)

    def time(self, phi, values) -> Array:
        """Time from the reversal at ``a`` [s] at the phases ``phi``."""
        return self.phase.time(phi, values)

    def interval_times(self, values) -> Array:
        return self.phase.interval_times(values)

    def angle_at(self, t, values, iters: int = 30) -> Array:
        """The phase at the times ``t`` [s] (:meth:`SpeedProfile.angle_at`)."""
        return self.phase.angle_at(t, values, iters)


def mirror_press(press: PressModel) -> PressModel:
    """The drive's mirror image across the vertical through the crank centre: offset and
    station phase negated. A crank turning backward at ``theta`` in ``press`` moves as the
    mirror's crank turning forward at ``2 pi - theta``: every position, velocity and force
    mirrors, the slide's height and speed stay, the torque changes sign. Only the
    crank–slider (:class:`~pressopt.model.press.Press`) has this closed form here."""
    from .press import Press

    if not isinstance(press, Press):
        raise ModelError(
            f"pendulum mode needs a crank-slider drive (its mirror image runs the swing "
            f"back); {type(press).__name__} drives are supported in rotary mode only"
        )
    return press.with_(e=-press.e, phi=-press.phi)


@dataclass
class SignedResponse:
    """Inverse dynamics at crank speeds of either sign (:func:`signed_response`)."""

    torque: Array
    friction_power: Array
    process_power: Array
    guide_forces: list


def signed_response(press, mirror, theta, theta_dot, theta_ddot) -> SignedResponse:
    """Inverse dynamics of the drive at crank speeds of either sign.

    Forward motion (``theta_dot > 0``) on the drive itself; backward motion on its mirror
    image (:func:`mirror_press`) at ``(2 pi - theta, -theta_dot, -theta_ddot)``, the torque
    negated. Coulomb friction then opposes the backward motion, and the loads act where
    the slide moves down on the way back (the mirror's down-stroke). A speed of exactly
    zero (a reversal) is taken as the limit from its side of the swing.
    """
    th, wd, wdd = np.broadcast_arrays(theta, theta_dot, theta_ddot)
    back = np.real(wd) < 0
    tiny = 1e-12
    rows = back.reshape(-1, back.shape[-1]) if back.ndim else back.reshape(1, 1)
    if back.ndim and np.all(rows == rows[:1]):
        # the same nodes forward and back in every row of the batch (the usual case, the
        # phases shared): each side of the swing evaluated once, on its own nodes
        f, b = np.flatnonzero(~rows[0]), np.flatnonzero(rows[0])
        parts = []
        if f.size:
            wf = wd[..., f]
            wf = np.where(np.real(wf) < tiny, tiny + 0.0 * wf, wf)
            parts.append((f, press.response(th[..., f], wf, wdd[..., f]), 1.0))
        if b.size:
            parts.append((b, mirror.response(TWO_PI - th[..., b], -wd[..., b], -wdd[..., b]), -1.0))

        def gather(get, flip):
            vals = [(i, np.broadcast_to(get(r), th[..., i].shape), sg) for i, r, sg in parts]
            out = np.zeros(th.shape, dtype=np.result_type(*[v for _, v, _ in vals]))
            for i, v, sg in vals:
                out[..., i] = sg * v if flip else v
            return out

        guide = []
        if getattr(press.friction, "guide", 0) > 0:
            guide = [
                gather(lambda r, k=k: r.stations[k].guide_force, True)
                for k in range(len(press.stations))
            ]
        return SignedResponse(
            torque=gather(lambda r: r.torque, True),
            friction_power=gather(lambda r: r.friction_power, False),
            process_power=gather(lambda r: r.process_power, False),
            guide_forces=guide,
        )
    wf = np.where(back | (np.real(wd) < tiny), tiny + 0.0 * wd, wd)
    wb = np.where(~back, tiny + 0.0 * wd, -wd)
    rf = press.response(th, wf, wdd)
    rb = mirror.response(TWO_PI - th, wb, -wdd)

    def pick(f, b):
        return np.where(back, b, f)

    guide = []
    if getattr(press.friction, "guide", 0) > 0:
        guide = [
            pick(
                np.broadcast_to(sf.guide_force, th.shape),
                -np.broadcast_to(sb.guide_force, th.shape),
            )
            for sf, sb in zip(rf.stations, rb.stations, strict=True)
        ]
    return SignedResponse(
        torque=pick(rf.torque, -rb.torque),
        friction_power=pick(rf.friction_power, rb.friction_power),
        process_power=pick(rf.process_power, rb.process_power),
        guide_forces=guide,
    )


def pendulum_torque_at(press, mirror, motor: ServoMotor, profile: PendulumProfile, values, phi):
    """Motor torque at the phases ``phi``: ``(tau_m, theta_dot, theta_ddot, response)``."""
    th, wd, wdd = profile.crank_motion(phi, values)
    resp = signed_response(press, mirror, th, wd, wdd)
    return motor.torque(resp.torque, wd, wdd), wd, wdd, resp


def pendulum_breakpoints(press, mirror, profile: PendulumProfile) -> Array:
    """Phases where a pendulum cycle's integrands may kink [rad]: the profile's, and the
    drive's analytic breakpoints inside the swing, forward on the drive, back on its
    mirror."""
    a, b = profile.swing
    fwd = np.real(np.ravel(press.real_design().breakpoints()))
    bwd = TWO_PI - np.real(np.ravel(mirror.real_design().breakpoints()))
    fwd, bwd = fwd[(fwd > a) & (fwd < b)], bwd[(bwd > a) & (bwd < b)]
    return np.concatenate([profile.breakpoints, profile.phases(fwd)[0], profile.phases(bwd)[1]])


def pendulum_kinks(press, mirror, motor, profile: PendulumProfile, values) -> Array:
    """Kinks that the motion reveals (zeros of the crank-side and motor torque and of the
    guide forces), as phases [rad], on one real profile."""
    values = np.asarray(np.real(values), dtype=float)

    def signals(phi):
        tm, wd, wdd, resp = pendulum_torque_at(press, mirror, motor, profile, values, phi)
        sig = [resp.torque + motor.shaft_inertia * wdd, tm] + list(resp.guide_forces)
        return np.stack([np.broadcast_to(s, np.shape(tm)) for s in sig])

    return _sign_roots(signals, pendulum_breakpoints(press, mirror, profile), profile.n_gauss)


def pendulum_cycle(press, mirror, motor, profile: PendulumProfile, values, kinks=None):
    """One pendulum cycle (two swings) of the profile ``values``: a :class:`ServoCycle` on
    phase nodes (``phase_speed`` set)."""
    values = np.asarray(values)
    if kinks is None:
        kinks = pendulum_kinks(
            press, mirror, motor, profile, np.real(values).reshape(-1, profile.size)[0]
        )
    bp = np.concatenate([pendulum_breakpoints(press, mirror, profile), np.asarray(kinks, float)])
    bp = np.broadcast_to(bp, values.shape[:-1] + bp.shape)
    nodes, weights = _panels(bp, profile.n_gauss)
    tm, wd, wdd, resp = pendulum_torque_at(press, mirror, motor, profile, values, nodes)
    phase_speed = profile.phase.motion(nodes, values)[0]
    return ServoCycle(
        nodes=nodes,
        weights=weights,
        theta_dot=wd,
        theta_ddot=wdd,
        crank_torque=resp.torque,
        motor_torque=tm,
        friction_power=resp.friction_power,
        process_power=resp.process_power,
        ratio=motor.ratio,
        phase_speed=phase_speed,
    )


def pendulum_swing(press: PressModel, stroke: float) -> tuple[float, float]:
    """The swing of a pendulum stroke: the crank angles on either side of BDC where the
    slide is ``stroke`` above BDC (down-stroke and up-stroke crossings) [rad]."""
    real = press.real_design()
    H = float(np.min(np.real(real.stroke)))
    if not (np.isfinite(stroke) and 0.0 < stroke < H):
        raise ModelError(
            f"pendulum stroke must be in (0, {H * 1e3:.6g}) mm (the drive's full stroke), "
            f"got {shown(stroke * 1e3)} mm"
        )
    a = float(np.real(np.ravel(real.downstroke_angle(stroke))[0]))
    b = float(np.real(np.ravel(real.upstroke_angle(stroke))[0]))
    return a, b


def pendulum_grid(press, mirror, profile: PendulumProfile, n: int = 360, per_window: int = 60):
    """Phases of the signals: even over the cycle (half a step off the reversals), dense
    across each station's load window on both swings, and the breakpoints off the
    reversals."""
    step = TWO_PI / n
    pts = [(np.arange(n) + 0.5) * step]
    a, b = profile.swing
    for drive, side in ((press, 0), (mirror, 1)):
        real = drive.real_design()
        H = float(np.min(np.real(real.stroke)))
        for st in real.stations:
            if st.load is None or st.load.peak_force <= 0:
                continue
            hs = np.array([h for h in st.load.knots if 0 < h < H])
            if hs.size == 0:
                continue
            ang = np.real(np.ravel(real.downstroke_angle(hs))) - float(
                np.real(np.ravel(real.station_offset(st))[0])
            )
            if side:
                ang = TWO_PI - ang
            lo, hi = np.radians(1.0), np.radians(1.0)
            th = np.clip(np.linspace(ang.min() - lo, ang.max() + hi, per_window), a, b)
            ph = profile.phases(th)[side]
            pts.append(ph[np.isfinite(ph)])
    bp = pendulum_breakpoints(press, mirror, profile)
    pts.append(bp)
    g = np.unique(np.mod(np.concatenate(pts), TWO_PI))
    off = np.minimum(np.abs(g), np.minimum(np.abs(g - np.pi), np.abs(TWO_PI - g)))
    g = g[off > 1e-6]  # the reversals themselves: the torque jumps there (friction)
    keep = np.diff(np.append(g, g[0] + TWO_PI)) > 1e-7
    return g[keep]


def pendulum_cam_table(profile: PendulumProfile, values, ratio: float, step: float):
    """The pendulum motion as a cam table (columns as :func:`cam_table`): over one cycle,
    two swings, from the reversal at the swing's first end."""
    v = np.asarray(values, dtype=float)
    Tc = float(profile.cycle_time(v))
    if not (np.isfinite(step) and 0 < step <= Tc):
        raise ModelError(
            f"cam table: the time step must be in (0, {Tc:.6g}] s, got {shown(step)} s"
        )
    n = int(np.ceil(Tc / step - 1e-9))
    t = Tc * np.arange(n + 1) / n
    phi = profile.angle_at(t, v)
    th, wd, wdd = profile.crank_motion(phi, v)
    return {
        "time": t,
        "crank_angle": th,
        "crank_speed": wd,
        "crank_acceleration": wdd,
        "motor_angle": ratio * th,
    }


def _window_time(profile: PendulumProfile, values, lo, hi) -> Array:
    """Time per cycle in which the crank is within ``[lo, hi]`` (station-0 angles inside the
    swing) [s]: once on the forward swing, once on the way back."""
    f_lo, b_lo = profile.phases(lo)
    f_hi, b_hi = profile.phases(hi)
    t = profile.time(np.array([f_lo, f_hi, b_hi, b_lo], dtype=float), values)
    return (t[..., 1] - t[..., 0]) + (t[..., 3] - t[..., 2])


def pendulum_contact_speed(press, mirror, profile: PendulumProfile, values, height, station=0):
    """Slide speed [m/s] where station ``station`` passes ``height`` above BDC moving down:
    the larger in magnitude of the forward swing's and the backward swing's."""
    out = []
    for drive, side in ((press, 0), (mirror, 1)):
        st = drive.stations[station]
        th = float(np.real(np.ravel(drive.downstroke_angle(height))[0]))  # the station's own
        th0 = th - float(np.real(np.ravel(drive.station_offset(st))[0]))
        ds = drive.slide_derivatives(np.array([th]), 1)[1][..., 0]
        phi = profile.phases(np.array([th0 if side == 0 else TWO_PI - th0]))[side]
        wd = profile.motion(phi, values)[0][..., 0]
        out.append(ds * (wd if side == 0 else -wd))  # the mirror's crank turns at -theta_dot
    return out[0] if abs(float(np.real(out[0]))) >= abs(float(np.real(out[1]))) else out[1]


def pendulum_dwell_time(press, profile: PendulumProfile, values, distance) -> Array:
    """Time per stroke within ``distance`` of BDC [s] (station 0; the mean of the two
    swings)."""
    lo = float(np.real(np.ravel(press.downstroke_angle(distance))[0]))
    hi = float(np.real(np.ravel(press.upstroke_angle(distance))[0]))
    return 0.5 * _window_time(profile, values, lo, hi)


def pendulum_feed_time(press, profile: PendulumProfile, values, height) -> Array:
    """Time per stroke in which every punch is more than ``height`` above BDC [s] (the mean
    of the two swings; the feed windows lie around the reversals). The stations are below
    from the earliest down-stroke crossing to the latest up-stroke crossing (as
    :func:`feed_time`); zero when a punch stays below over the whole swing."""
    down = np.real(np.ravel(press.downstroke_angle(height)))[0]
    up = np.real(np.ravel(press.upstroke_angle(height)))[0]
    offs = [float(np.real(np.ravel(press.station_offset(st))[0])) for st in press.stations]
    lo, hi = float(down - max(offs)), float(up - min(offs))
    a, b = profile.swing
    Tc = profile.cycle_time(values)
    if lo <= a or hi >= b:
        return 0.0 * Tc
    return 0.5 * (Tc - _window_time(profile, values, lo, hi))


def pendulum_knots(
    press,
    profile_swing: tuple[float, float],
    n_knots: int,
    heights: Sequence[float] = (),
    spacing: float = np.radians(1.0),
) -> Array:
    """Knots of a pendulum's phase profile placed by the process events [rad]: the
    reversals, the drive's breakpoints inside the swing (load knots, BDC) on both swings,
    and the crossings of ``heights``; spread as :func:`event_knots` spreads them."""
    mirror = mirror_press(press)
    shape = PendulumProfile(profile_swing, np.linspace(0.0, TWO_PI, 4, endpoint=False))
    ev = list(pendulum_breakpoints(press, mirror, shape))
    real = press.real_design()
    for h in heights:
        for ang in (real.downstroke_angle(h), real.upstroke_angle(h)):
            f, b = shape.phases(np.real(np.ravel(ang)))
            ev += [float(v) for v in np.concatenate([f, b]) if np.isfinite(v)]
    return _spread_knots(ev, n_knots, spacing)
