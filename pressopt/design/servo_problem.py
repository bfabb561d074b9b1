"""Servo motion-profile optimisation on the SCP solver, alone or with the linkage.

The vector of the solver is ``x = (design, values)``: the free design variables of a
:class:`~pressopt.design.problem.DesignSpace` (none for a profile-only problem) and the ``K``
knot values of the log crank speed (:class:`~pressopt.model.servo.SpeedProfile`). The problem::

    minimise    max |tau_m|  or  RMS tau_m  (or a weighted sum of both, each scaled)
    subject to  Tc(values) = cycle time        (fixed strokes per minute)
                max |tau_m| <= peak torque      (signal: refined peaks as epigraph rows)
                RMS tau_m <= RMS torque         (smooth)
                i max theta_dot <= max speed    (signal)
                |tau_m| <= envelope(i theta_dot) at every angle (two signals)
                theta_dot >= min speed at the knots (bounds of the values; rotary mode)

Exact derivatives: the complex step through the whole model (design and values in one
batch), with the motion's kink angles held at those of the real design (no boundary term,
:mod:`pressopt.model.servo`); crank-angle derivatives of the torque signal by the complex step
in the angle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._typing import Array
from ..errors import ModelError, StudyError, shown
from ..model.derivatives import COMPLEX_STEP
from ..model.press import TWO_PI, PressModel
from ..model.servo import (
    PendulumProfile,
    ReversalError,
    ServoMotor,
    SpeedProfile,
    dense_grid,
    kink_angles,
    mirror_press,
    motor_torque_at,
    pendulum_cycle,
    pendulum_grid,
    pendulum_kinks,
    pendulum_torque_at,
    servo_cycle,
)
from .problem import DesignSpace, nan_where

__all__ = ["ProfileProblem", "ProfileResult", "SERVO_OBJECTIVES", "SERVO_LIMITS", "active_limits"]

#: objectives of a profile optimisation: name -> (label, unit)
SERVO_OBJECTIVES = {
    "peak_torque": ("peak motor torque", "N*m"),
    "rms_torque": ("RMS motor torque", "N*m"),
}
#: limits from the motor: name -> its ServoMotor field
SERVO_LIMITS = {
    "peak_torque": "peak_torque",
    "rms_torque": "rms_torque",
    "max_speed": "max_speed",
    "envelope": "envelope",
}
N_GRID = 360  # crank-angle samples of the signals over the cycle ...
N_WINDOW = 60  # ... and across each load window
CACHE = 16
COEF_BOUNDS = (-1.0, 3.0)  # the basis coefficient (1: the feedforward shape itself)
#: the torque objective on its grid samples (the discretised minimax, as a collocation
#: method has it): near the optimum the torque is flat over much of the cycle, and new
#: hills rise where the signal had none, which rows at refined peaks only cannot see;
#: the reported peak is the refined one
REFINE_OBJECTIVE = False


@dataclass
class ProfileResult:
    """An optimised profile: the solver's result and the model at its optimum."""

    x: Array
    design: PressModel
    values: Array
    profile: SpeedProfile
    motor: ServoMotor
    scp: object  # SCPResult, or None: provably infeasible, not solved
    status: object  # pressopt.scp.Status
    message: str
    measures: dict = field(default_factory=dict)
    constant: dict = field(default_factory=dict)  # the same measures at constant speed
    seconds: float = 0.0

    @property
    def success(self) -> bool:
        """Converged (the solver's own test) with every limit met."""
        return self.scp is not None and bool(self.scp.success) and self.feasible

    @property
    def feasible(self) -> bool:
        """Every limit and the cycle time met (converged or not)."""
        from ..scp import Status

        return self.status is not Status.INFEASIBLE


class ProfileProblem:
    """The profile (and co-design) problem of a servo press at a fixed cycle time.

    Parameters
    ----------
    press : PressModel
        The drive (its ``omega`` is not used: the profile sets the speed).
    motor : ServoMotor
    profile : SpeedProfile
        The knots of the profile.
    cycle_time : float
        Cycle time [s] (60 / strokes per minute).
    objective : str or dict
        ``"peak_torque"``, ``"rms_torque"`` or weights ``{name: w}`` (each term divided
        by its value at constant speed).
    space : DesignSpace, optional
        Free design variables of the drive (co-design); none: the profile only.
    min_speed : float, optional
        Smallest crank speed at the knots [rad/s]; default a fifth of the mean speed.
    limits : sequence of str
        The motor's limits to impose (``SERVO_LIMITS``); those the motor does not set
        (``inf`` or no envelope) are skipped.
    """

    def __init__(
        self,
        press: PressModel,
        motor: ServoMotor,
        profile: SpeedProfile,
        cycle_time: float,
        objective="peak_torque",
        space: DesignSpace | None = None,
        min_speed: float | None = None,
        limits=tuple(SERVO_LIMITS),
        n_grid: int = N_GRID,
    ):
        if not (np.isfinite(cycle_time) and cycle_time > 0):
            raise ModelError(
                f"servo profile: the cycle time must be > 0 s, got {shown(cycle_time)} s"
            )
        self.press, self.motor, self.profile = press, motor, profile
        self.cycle_time = float(cycle_time)
        self.space = space
        self.pendulum = isinstance(profile, PendulumProfile)
        self.mirror = None
        if self.pendulum:
            if space is not None:
                raise ModelError(
                    "servo profile (pendulum): co-design of the linkage is supported in "
                    "rotary mode only; set codesign = false"
                )
            self.mirror = mirror_press(press)
        weights = {objective: 1.0} if isinstance(objective, str) else dict(objective)
        bad = set(weights) - set(SERVO_OBJECTIVES)
        if bad or not weights:
            raise StudyError(
                f"unknown servo objectives {sorted(bad)}; known: {sorted(SERVO_OBJECTIVES)}"
            )
        self.weights = weights
        bad = set(limits) - set(SERVO_LIMITS)
        if bad:
            raise StudyError(f"unknown servo limits {sorted(bad)}; known: {sorted(SERVO_LIMITS)}")
        self.limits = tuple(k for k in limits if _sets(motor, k))
        mean = TWO_PI / self.cycle_time
        self.min_speed = 0.2 * mean if min_speed is None else float(min_speed)
        if not self.min_speed > 0:
            raise ModelError(
                "servo profile (rotary): the minimum crank speed must be > 0 "
                f"rad/s, got {shown(self.min_speed)} rad/s"
            )
        top = motor.max_speed / motor.ratio
        # the mean crank speed: a turn (rotary) or the swing's travel (pendulum) per cycle
        crank_mean = (profile.travel if self.pendulum else TWO_PI) / self.cycle_time
        if crank_mean >= top:
            spm = (120.0 if self.pendulum else 60.0) / self.cycle_time
            raise ModelError(
                f"the motor cannot reach the cycle time: {spm:.6g} strokes "
                f"per minute need a mean crank speed of {crank_mean:.6g} rad/s, the motor's "
                f"{motor.max_speed:.6g} rad/s through the gear ratio {motor.ratio:.6g} give "
                f"{top:.6g} rad/s at most"
            )
        # bounds of the profile's speed values (pendulum: of the swing's phase speed)
        self.max_speed = 20.0 * mean if self.pendulum else min(top, 20.0 * mean)
        if self.pendulum:
            self.grid = pendulum_grid(press, self.mirror, profile, n=n_grid, per_window=N_WINDOW)
        else:
            self.grid = dense_grid(press, step=TWO_PI / n_grid, per_window=N_WINDOW)
        self.nd = 0 if space is None else len(space.free)
        self.n = self.nd + profile.size
        self._cache: dict = {}
        self._norm = None

    # ----- mapping ------------------------------------------------------------------
    def split(self, x) -> tuple[PressModel, Array]:
        """The drive and the knot values of ``x`` (shape ``(n,)`` or a batch ``(k, n)``)."""
        x = np.asarray(x)
        if x.shape[-1] != self.n:
            raise ModelError(f"servo vector has {x.shape[-1]} entries, want {self.n}")
        press = (
            self.press if self.space is None else self.space.press(self.press, x[..., : self.nd])
        )
        return press, x[..., self.nd :]

    def constant(self) -> Array:
        """Constant speed at the cycle time, the drive's design as given."""
        y = self.profile.values_of(TWO_PI / self.cycle_time)
        d = [] if self.space is None else self.space.vector(self.press)
        return np.concatenate([d, y])

    def start(self) -> Array:
        """The start of the optimisation: with a basis its shape itself (coefficient 1),
        the spline's level set for the cycle time (Newton on the level); else
        :meth:`constant`."""
        x = self.constant()
        pr = self.profile
        if pr.basis is None:
            return x
        x[-1] = 1.0
        K = pr.knots.size
        if pr.form == "log":
            return x
        for _ in range(20):  # Tc(level) = cycle time; dTc/dlevel by the complex step
            y = x[self.nd :].astype(complex)
            y[:K] += 1j * COMPLEX_STEP
            try:
                tc = pr.cycle_time(y)
            except ReversalError:
                x[self.nd : self.nd + K] *= 1.5
                continue
            err = float(np.real(tc)) - self.cycle_time
            step = err / (float(np.imag(tc)) / COMPLEX_STEP)
            x[self.nd : self.nd + K] -= step
            if abs(err) < 1e-13 * self.cycle_time:
                break
        return x

    @property
    def lower(self) -> Array:
        """Lower bounds of ``x`` [SI]: the drive's free variables, then the profile's values
        (the least crank speed or its coefficient bound)."""
        d = [] if self.space is None else self.space.lower
        return np.concatenate([d, self.profile.values_of(self.min_speed, COEF_BOUNDS[0])])

    @property
    def upper(self) -> Array:
        """Upper bounds of ``x`` [SI]: the drive's free variables, then the profile's values
        (the motor's speed over the gear ratio or its coefficient bound)."""
        d = [] if self.space is None else self.space.upper
        return np.concatenate([d, self.profile.values_of(self.max_speed, COEF_BOUNDS[1])])

    @property
    def scale(self) -> Array:
        """Typical magnitudes of ``x`` [SI] for the trust region: the design space's scales,
        then the profile's values at constant speed."""
        d = [] if self.space is None else self.space.scale
        ref = self.profile.values_of(TWO_PI / self.cycle_time, 1.0)
        ref = np.abs(ref) if self.profile.form == "square" else np.ones(self.profile.size)
        if self.profile.basis is not None:
            ref[-1] = 1.0  # the basis coefficient
        return np.concatenate([d, ref])

    def _cached(self, key, make):
        hit = self._cache.get(key)
        if hit is None:
            hit = self._cache[key] = make()
            if len(self._cache) > CACHE:
                self._cache.pop(next(iter(self._cache)))
        return hit

    def kinks(self, x) -> Array:
        """The crank angles [rad] where the cycle's integrands have a kink at the real design
        ``x`` (the gear efficiency switching with the torque's sign, the guide friction
        reversing), cached: the cycle's quadrature panels end there."""
        x = np.asarray(x, dtype=float)

        def make():
            press, y = self.split(x)
            if self.pendulum:
                return pendulum_kinks(press, self.mirror, self.motor, self.profile, y)
            return kink_angles(press, self.motor, self.profile, y)

        return self._cached(("kinks", x.tobytes()), make)

    def cycle(self, x):
        """The :class:`~pressopt.model.servo.ServoCycle` of a real ``x``."""
        x = np.asarray(x, dtype=float)

        def make():
            press, y = self.split(x)
            return self._cycle_of(press, y, self.kinks(x))

        return self._cached(("cycle", x.tobytes()), make)

    def cycle_batch(self, x):
        """The cycle of the complex-step batch of ``x``: row ``j`` perturbs ``x_j``."""
        x = np.asarray(x, dtype=float)

        def make():
            X = x[None, :] + 1j * COMPLEX_STEP * np.eye(self.n)
            press, y = self.split(X)
            return self._cycle_of(press, y, self.kinks(x))

        return self._cached(("batch", x.tobytes()), make)

    def _cycle_of(self, press, y, kinks):
        if self.pendulum:
            return pendulum_cycle(press, self.mirror, self.motor, self.profile, y, kinks=kinks)
        return servo_cycle(press, self.motor, self.profile, y, kinks=kinks)

    def torque_at(self, press, y, t):
        """``(tau_m, theta_dot, theta_ddot)`` at the profile's coordinates ``t`` (crank
        angles; pendulum: phases of the swing)."""
        if self.pendulum:
            return pendulum_torque_at(press, self.mirror, self.motor, self.profile, y, t)[:3]
        return motor_torque_at(press, self.motor, self.profile, y, t)[:3]

    # ----- terms --------------------------------------------------------------------
    def rms(self, x) -> float:
        """The RMS motor torque over the cycle [N*m], time-weighted (MODEL.md, Servo drive)."""
        return float(self.cycle(x).rms_torque)

    def rms_grad(self, x) -> Array:
        """The gradient of :meth:`rms` by the complex step [N*m per unit of x]."""
        return np.imag(self.cycle_batch(x).rms_torque) / COMPLEX_STEP

    def rms_hessian(self, x) -> Array:
        """Gauss–Newton Hessian of the RMS motor torque [physical units], PSD.

        ``RMS = |r|`` with ``r_j = sqrt(dt_j / Tc) tau_j`` at the quadrature nodes; with
        the Jacobian ``J`` of ``r`` (the time weights held) the Hessian of ``|r|`` is
        ``J^T (I - rhat rhat^T) J / |r|`` (exact where ``tau`` is affine in ``x``, as the
        square form without friction makes it). It starts the curvature estimate of the
        SCP solver: the identity it has otherwise is far off in the 32 correlated knot
        values, and the quasi-Newton updates learn the rest.
        """
        c, cb = self.cycle(x), self.cycle_batch(x)
        w = np.sqrt(c.dt / c.cycle_time)
        r = w * c.motor_torque
        J = (w * np.imag(cb.motor_torque) / COMPLEX_STEP).T  # (N, n)
        norm = float(np.linalg.norm(r))
        rh = r / norm
        Jr = rh @ J
        return (J.T @ J - np.outer(Jr, Jr)) / norm

    def cycle_time_of(self, x) -> Array:
        """The cycle time of the profile of ``x`` [s], as a one-element array (the equality
        of the problem)."""
        return np.atleast_1d(self.profile.cycle_time(self.split(x)[1]))

    def cycle_time_jac(self, x) -> Array:
        """The Jacobian of :meth:`cycle_time_of`, shape ``(1, n)`` [s per unit of x], by the
        complex step."""
        x = np.asarray(x, dtype=float)
        X = x[None, :] + 1j * COMPLEX_STEP * np.eye(self.n)
        return (np.imag(self.profile.cycle_time(self.split(X)[1])) / COMPLEX_STEP)[None, :]

    def torque(self, x, theta) -> Array:
        """Motor torque at the angles ``theta`` (any dtype of ``x``)."""
        press, y = self.split(x)
        return self.torque_at(press, y, np.asarray(theta))[0]

    def _signal(self, pick, name, refine: bool = True):
        """A signal over the crank angle of ``pick(press, values, theta)``; with ``refine``
        its peaks are refined between the grid points (complex step in the angle)."""
        from ..scp import Signal

        def fun(x, t):
            press, y = self.split(np.asarray(x, dtype=float))
            return np.real(pick(press, y, np.asarray(t)))

        def jac(x, t):
            x = np.asarray(x, dtype=float)
            X = x[None, :] + 1j * COMPLEX_STEP * np.eye(self.n)
            press, y = self.split(X)
            return (np.imag(pick(press, y, np.asarray(t))) / COMPLEX_STEP).T

        def dt(x, t):
            press, y = self.split(np.asarray(x, dtype=float))
            return np.imag(pick(press, y, np.asarray(t) + 1j * COMPLEX_STEP)) / COMPLEX_STEP

        return Signal(
            _guarded(fun),
            _guarded(jac),
            self.grid,
            dt=_guarded(dt) if refine else None,
            period=TWO_PI,
            name=name,
        )

    def torque_signal(self, refine: bool = True):
        """The motor torque over the cycle as an SCP signal [N*m] (``refine``: its extremes
        refined between grid points)."""
        return self._signal(
            lambda p, y, t: self.torque_at(p, y, t)[0], "motor torque [N m]", refine
        )

    def speed_signal(self):
        """The motor speed over the cycle as an SCP signal [rad/s]: the gear ratio times the
        crank speed."""
        i, pr = self.motor.ratio, self.profile
        return self._signal(lambda p, y, t: i * pr.motion(t, y)[0], "motor speed [rad/s]")

    def speed_peak(self):
        """The aggregation of the motor speed's peak: its largest value (rotary), its
        largest magnitude (pendulum: the crank reverses)."""
        sig = self.speed_signal()
        return sig.maxabs() if self.pendulum else sig.max()

    def envelope_signals(self):
        """The torque above the motor's torque–speed envelope [N*m], driving and braking (two
        signals, each at most zero for a profile inside the envelope)."""
        m = self.motor

        def excess(sign):
            def pick(p, y, t):
                tm, wd, _ = self.torque_at(p, y, t)
                return sign * tm - m.envelope_torque(m.ratio * wd)

            return pick

        return (
            self._signal(excess(1.0), "motor torque above the envelope [N m]"),
            self._signal(excess(-1.0), "braking torque above the envelope [N m]"),
        )

    def normalisation(self) -> dict[str, float]:
        """Each objective at constant speed (the start): the scale of a weighted sum."""
        if self._norm is None:
            x0 = self.constant()
            self._norm = {"peak_torque": self.peak_torque(x0), "rms_torque": self.rms(x0)}
        return self._norm

    def peak_torque(self, x) -> float:
        """``max |tau_m|`` over the cycle, refined (the signal's exact aggregation)."""
        sig = self.torque_signal()
        return float(_aggregate(sig.maxabs(), np.asarray(x, dtype=float)))

    def to_scp(self):
        """The problem in the structured form of :mod:`pressopt.scp`."""
        from ..scp import AggregationConstraint, Constraint, Problem, SmoothTerm

        prob = Problem(n=self.n, lb=self.lower, ub=self.upper, x_scale=self.scale)
        tsig = self.torque_signal(REFINE_OBJECTIVE)
        norm = self.normalisation() if len(self.weights) > 1 else {k: 1.0 for k in self.weights}
        for key, w in self.weights.items():
            if w <= 0:
                continue
            if key == "peak_torque":
                prob.add_objective(tsig.maxabs(), w / norm[key])
            else:
                prob.add_objective(
                    SmoothTerm(_guarded(self.rms), _guarded(self.rms_grad), name="rms_torque"),
                    w / norm[key],
                )
        prob.add_constraint(
            Constraint(
                _guarded(self.cycle_time_of),
                _guarded(self.cycle_time_jac),
                lb=self.cycle_time,
                ub=self.cycle_time,
                name="cycle_time",
            )
        )
        m = self.motor
        for key in self.limits:
            if key == "peak_torque":
                prob.add_constraint(
                    AggregationConstraint(tsig.maxabs(), ub=m.peak_torque, name="peak_torque")
                )
            elif key == "rms_torque":
                prob.add_constraint(
                    Constraint(
                        _guarded(lambda x: np.array([self.rms(x)])),
                        _guarded(lambda x: self.rms_grad(x)[None, :]),
                        ub=m.rms_torque,
                        name="rms_torque",
                    )
                )
            elif key == "max_speed":
                prob.add_constraint(
                    AggregationConstraint(self.speed_peak(), ub=m.max_speed, name="max_speed")
                )
            elif key == "envelope":
                up, down = self.envelope_signals()
                prob.add_constraint(
                    AggregationConstraint(up.max(), ub=0.0, name="envelope (motoring)")
                )
                prob.add_constraint(
                    AggregationConstraint(down.max(), ub=0.0, name="envelope (braking)")
                )
        return prob

    def power_signal(self):
        """The motor's mechanical power over the cycle as an SCP signal [W] (torque times
        motor speed; negative while regenerating)."""
        m = self.motor

        def pick(p, y, t):
            tm, wd, _ = self.torque_at(p, y, t)
            return tm * m.ratio * wd

        return self._signal(pick, "motor power [W]")

    def limit_values(self, x) -> dict[str, tuple[float, float]]:
        """Each imposed limit: ``(value, bound)`` at ``x`` (the envelope as the largest
        excess of |tau_m| over the envelope torque, bound 0)."""
        x = np.asarray(x, dtype=float)
        m, out = self.motor, {}
        for key in self.limits:
            if key == "peak_torque":
                out[key] = (self.peak_torque(x), m.peak_torque)
            elif key == "rms_torque":
                out[key] = (self.rms(x), m.rms_torque)
            elif key == "max_speed":
                out[key] = (float(_aggregate(self.speed_peak(), x)), m.max_speed)
            elif key == "envelope":
                up, down = self.envelope_signals()
                out[key] = (
                    max(float(_aggregate(up.max(), x)), float(_aggregate(down.max(), x))),
                    0.0,
                )
        return out

    def measures(
        self, x, feed_height: float | None = None, dwell_distance: float | None = None
    ) -> dict[str, float]:
        """Every reported measure of the profile ``x`` [SI]."""
        from ..model.servo import contact_speed, dwell_time, feed_time

        x = np.asarray(x, dtype=float)
        press, y = self.split(x)
        c = self.cycle(x)
        m = self.motor
        if self.pendulum:
            return self._pendulum_measures(x, feed_height, dwell_distance)
        out = {
            "peak_torque": self.peak_torque(x),
            "rms_torque": float(c.rms_torque),
            "peak_speed": float(_aggregate(self.speed_peak(), x)),
            "peak_power": float(_aggregate(self.power_signal().maxabs(), x)),
            "drawn_energy": float(c.drawn_energy),
            "net_energy": float(c.net_energy),
            "friction_work": float(c.friction_work),
            "process_work": float(c.process_work),
            "cycle_time": float(c.cycle_time),
            "strokes_per_minute": float(c.strokes_per_minute),
            "torque_bound": float(c.net_energy) / (TWO_PI * m.ratio),
            "min_crank_speed": -float(
                _aggregate(
                    self._signal(lambda p, yy, t: -self.profile.motion(t, yy)[0], "speed").max(), x
                )
            ),
        }
        H = float(np.min(np.real(press.stroke)))
        for k, st in enumerate(press.stations):
            if st.load is not None and 0 < st.load.contact_height < H:
                out[f"contact_speed_{k}"] = float(
                    np.real(contact_speed(press, self.profile, y, st.load.contact_height, k))
                )
        if feed_height is not None:
            out["feed_time"] = float(np.real(feed_time(press, self.profile, y, feed_height)))
        if dwell_distance is not None:
            out["dwell_time"] = float(np.real(dwell_time(press, self.profile, y, dwell_distance)))
        return out

    def _pendulum_measures(self, x, feed_height, dwell_distance) -> dict[str, float]:
        """The measures of a pendulum profile (per stroke where a cycle holds two)."""
        from ..model.servo import pendulum_contact_speed, pendulum_dwell_time, pendulum_feed_time

        press, y = self.split(x)
        c = self.cycle(x)
        m, pr = self.motor, self.profile
        a, b = pr.swing
        bdc = float(np.real(press.theta_bdc))
        s_a, s_b, s_bdc = np.real(press.slide_derivatives(np.array([a, b, bdc]), 0)[0])
        H = float(np.min(np.real(press.stroke)))
        out = {
            "peak_torque": self.peak_torque(x),
            "rms_torque": float(c.rms_torque),
            "peak_speed": float(_aggregate(self.speed_peak(), x)),
            "peak_power": float(_aggregate(self.power_signal().maxabs(), x)),
            "drawn_energy": float(c.drawn_energy),
            "net_energy": float(c.net_energy),
            "friction_work": float(c.friction_work),
            "process_work": float(c.process_work),
            "cycle_time": float(c.cycle_time),
            "strokes_per_minute": float(c.strokes_per_minute),
            # the motor's work per cycle over its travel: |net| <= i max|tau_m| 2 (b - a)
            "torque_bound": float(c.net_energy) / (pr.travel * m.ratio),
            "swing": b - a,
            "pendulum_stroke": float(min(abs(s_bdc - s_a), abs(s_bdc - s_b))),
        }
        for k, st in enumerate(press.stations):
            if st.load is not None and 0 < st.load.contact_height < H:
                out[f"contact_speed_{k}"] = float(
                    np.real(
                        pendulum_contact_speed(press, self.mirror, pr, y, st.load.contact_height, k)
                    )
                )
        if feed_height is not None:
            out["feed_time"] = float(np.real(pendulum_feed_time(press, pr, y, feed_height)))
        if dwell_distance is not None:
            out["dwell_time"] = float(np.real(pendulum_dwell_time(press, pr, y, dwell_distance)))
        return out

    def solve(
        self,
        x0=None,
        backend: str = "clarabel",
        tol: float = 1e-7,
        max_iter: int = 300,
        radius: float = 0.05,
        max_rows: int = 64,
        **measure_args,
    ) -> ProfileResult:
        """Optimise the profile (and the free design variables) with the SCP solver.

        A limit that the solver cannot meet leaves the status INFEASIBLE and the limit
        named in the message with its value and bound.
        """
        import time

        from ..scp import Status, solve

        x0 = self.start() if x0 is None else np.asarray(x0, dtype=float)
        t0 = time.perf_counter()
        proof = self.infeasible_limits()
        if proof:  # no profile can meet these: nothing to solve
            press, y = self.split(x0)
            return ProfileResult(
                x=x0,
                design=press,
                values=np.asarray(y),
                profile=self.profile,
                motor=self.motor,
                scp=None,
                status=Status.INFEASIBLE,
                message="INFEASIBLE: no profile can meet the limits: " + "; ".join(proof),
                measures=self.measures(x0, **measure_args),
                constant=self.measures(self.constant(), **measure_args),
            )
        # a pure RMS objective: its Gauss-Newton matrix starts the curvature estimate
        h0 = None
        if set(self.weights) == {"rms_torque"}:
            try:
                h0 = self.rms_hessian(x0) * self.weights["rms_torque"]
            except ReversalError:
                h0 = None
        res = solve(
            self.to_scp(),
            x0,
            backend=backend,
            tol=tol,
            max_iter=max_iter,
            radius=radius,
            max_rows=max_rows,
            initial_hessian=h0,
        )
        return self.result_of(res, time.perf_counter() - t0, **measure_args)

    def result_of(self, res, seconds: float = 0.0, **measure_args) -> ProfileResult:
        """The :class:`ProfileResult` of a solver result ``res`` (an SCPResult of
        :meth:`to_scp`, computed now or read from a results store): the model and its
        measures at ``res.x``, INFEASIBLE where a limit or the cycle time is missed;
        ``seconds`` is the solve's wall time [s]."""
        from ..scp import Status

        press, y = self.split(res.x)
        measures = self.measures(res.x, **measure_args)
        violated = [
            f"{k} {v:.6g} > {b:.6g}"
            for k, (v, b) in self.limit_values(res.x).items()
            if v > b + 1e-6 * max(1.0, abs(b))
        ]
        tc = abs(measures["cycle_time"] - self.cycle_time)
        if tc > 1e-6 * self.cycle_time:
            violated.append(f"cycle_time {measures['cycle_time']:.9g} s != {self.cycle_time:.9g} s")
        status, message = res.status, res.message
        if violated:
            status = Status.INFEASIBLE
            message = (
                f"INFEASIBLE: no profile found that meets the limits: "
                f"{'; '.join(violated)} ({res.message})"
            )
        constant = self.measures(self.constant(), **measure_args)
        return ProfileResult(
            x=res.x,
            design=press,
            values=np.asarray(y),
            profile=self.profile,
            motor=self.motor,
            scp=res,
            status=status,
            message=message,
            measures=measures,
            constant=constant,
            seconds=seconds,
        )

    def infeasible_limits(self) -> list[str]:
        """The limits that no profile can meet, each with its proof.

        The motor's net energy per cycle is at least the process work ``W_p``: the crank
        work is ``W_p`` plus friction (>= 0), and the gear's losses only add. So
        ``2 pi i max |tau_m| >= int tau_m i d theta >= W_p`` (rotary mode): a peak torque
        limit below ``W_p / (2 pi i)`` cannot be met. Only the drive's fixed design is
        checked (in co-design the loads' work does not depend on the linkage).
        """
        out = []
        m = self.motor
        if "peak_torque" in self.limits:
            work = sum(st.load.work for st in self.press.stations if st.load is not None)
            travel = TWO_PI
            if self.pendulum:  # two strokes a cycle, the crank's travel 2 (b - a)
                work, travel = 2.0 * work, self.profile.travel
            bound = work / (travel * m.ratio)
            if m.peak_torque < bound:
                out.append(
                    f"peak_torque: the limit {m.peak_torque:.6g} N m is below the "
                    f"process work per cycle over the crank's travel times the gear ratio, "
                    f"{work:.6g} J / ({travel:.6g} rad x {m.ratio:.6g}) = {bound:.6g} N m, the "
                    "least peak torque of any profile"
                )
        return out


def _guarded(fun):
    """``fun`` returning NaN where a trial profile would reverse the crank: the SCP solver
    rejects such a step and shrinks its trust region (as for a linkage that cannot
    assemble, :func:`pressopt.design.problem.nan_where`)."""
    return nan_where(fun, (ReversalError,))


def _sets(motor: ServoMotor, key: str) -> bool:
    v = getattr(motor, SERVO_LIMITS[key])
    return v is not None and (key == "envelope" or np.isfinite(v))


def _aggregate(agg, x) -> float:
    """The exact value of an aggregation at ``x`` (its families' refined suprema)."""
    from ..scp.signals import Family

    total = 0.0
    for channels, coef in agg.families():
        total += coef * Family(agg.signal, channels).values(x).value
    return total


def active_limits(problem: ProfileProblem, result: ProfileResult | None) -> list[dict]:
    """The limits at their bound at the optimum, each with its multiplier (the rate at
    which the objective would fall per unit of relaxed limit)."""
    if result is None or result.scp is None:
        return []
    names = ["cycle_time"] + [
        k for k in problem.limits for _ in ((0, 1) if k == "envelope" else (0,))
    ]
    out = []
    values = problem.limit_values(result.x)
    for name, lam in zip(names, result.scp.multipliers.constraints, strict=False):
        lam = float(np.sum(np.abs(np.asarray(lam))))
        if lam <= 1e-9:
            continue
        value, bound = values.get(name, (result.measures.get("cycle_time"), problem.cycle_time))
        out.append({"limit": name, "value": value, "bound": bound, "multiplier": lam})
    return out
