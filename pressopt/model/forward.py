"""Forward dynamics of the press drive: motor line, flywheel, speed fluctuation.

One degree of freedom, the crank angle ``psi`` (MODEL.md, "Dynamics"). The
drive torque the press needs at a motion state ``(theta, theta_dot, theta_ddot)``
is :meth:`pressopt.model.press.Press.response` (inverse dynamics with friction); the
motor delivers ``T_m(theta_dot)`` from its linearised torque-speed line
(:class:`MotorLine`). The equation of motion is the balance

    T_m(theta_dot) = T_req(theta, theta_dot, theta_ddot),

solved for ``theta_ddot`` at every evaluation of the right-hand side. Without
friction ``T_req`` is exactly affine in ``theta_ddot`` with slope ``J(theta)``
(the Lagrange equation ``J theta'' + J'/2 theta'^2 + dV/dtheta + Q_p = T_m``),
so one evaluation of the model gives the acceleration. With Coulomb friction it
is only nearly affine (the reaction magnitudes depend on ``theta_ddot``): secant
steps from the affine estimate, converged to ``NEWTON_RTOL`` of the torque.

The state carries the motor, process and friction work as three extra
components, so the energy balance ``W_motor = dE + W_process + W_friction`` is
integrated at the integrator's order, not by a quadrature of samples.

Integrators: fixed-step classical RK4 in time (the study's ``1e-4 s``) and any
of scipy's adaptive ``solve_ivp`` methods (DOP853 by default) in the angle
domain. Coulomb friction switches sign, and the loads start and end, at known
crank angles (:meth:`Press.breakpoints`); both integrators step onto these kinks
and cross each by one Euler step of ``2 KINK_GAP`` (RK4 sub-steps inside its
fixed step, so the output stays on the ``dt`` grid), which keeps RK4 at fourth
order and spares the adaptive method its step rejections at the jumps. Both
integrate a batch of independent trajectories at once (different flywheels or
starting speeds), because one model evaluation costs about as much for 8 angles
as for one; the batch is how :func:`fluctuation_curve` and
:func:`flywheel_for_fluctuation` stay fast.

Model paths: ``model="exact"`` (default) evaluates ``press.response`` at each
stage (about 0.5 ms per station without friction, 1 ms with it: a cycle of RK4
at 250 rpm is about 9600 evaluations); ``model="spline"`` (frictionless presses
only) caches ``J(theta)``, the part of ``T_req`` proportional to
``theta_dot^2`` and the part constant in ``theta_dot`` on a periodic cubic
spline over one revolution: about 10 times faster, accurate to about 1e-7 in
speed (see ``benchmarks/bench_forward.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline
from scipy.optimize import brentq

from .._typing import Array
from ..errors import ConvergenceError, ModelError
from ..units import TWO_PI
from .press import Press, PressModel

__all__ = [
    "MotorLine",
    "SimulationStatus",
    "CycleStats",
    "ForwardResult",
    "FlywheelSizing",
    "simulate",
    "steady_state",
    "speed_fluctuation",
    "operating_speed",
    "flywheel_for_fluctuation",
    "fluctuation_curve",
    "DT_PAPER",
]

DT_PAPER = 1e-4  # RK4 step of the source study [s]
NEWTON_RTOL = 1e-12  # torque residual / torque scale that ends the acceleration solve
NEWTON_MAX_ITER = 30
STALL_FRACTION = 0.05  # default stall speed: this fraction of the motor's no-load crank speed
SPLINE_POINTS = 8192  # grid of the cached (spline) model over one revolution
KINK_GAP = 1e-11  # the integrators stop this far before a kink, cross it by one Euler step [rad]
ADAPTIVE_METHODS = ("DOP853", "RK45", "Radau", "BDF", "LSODA")


# ----------------------------------------------------------------------------- motor
def _positive(name: str, value, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ModelError(f"{name} must be a number, got {value!r}") from None
    ok = math.isfinite(v) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        raise ModelError(
            f"{name} must be a finite number {'>=' if allow_zero else '>'} 0, got {value!r}"
        )
    return v


@dataclass(frozen=True)
class MotorLine:
    """Linear torque-speed line of the drive motor, ``T_m = T_stall (1 - w / w_0)``.

    The usual linearisation of an induction motor about its operating point
    (valid between no load and somewhat above rated torque; the "stall torque"
    is the line's intercept, not the motor's breakdown torque). Above the
    no-load (synchronous) speed the torque turns negative: the motor brakes
    (generates).

    Parameters
    ----------
    no_load_speed : float
        Motor speed at zero torque, ``w_0`` [rad/s] (motor shaft), > 0.
    stall_torque : float
        Torque of the line at zero speed [N m] (motor shaft), > 0.
    ratio : float
        Speed ratio motor / crank of the belt and gears, > 0 (default 1).
    efficiency : float
        Efficiency of the belt and gears, in (0, 1]. Driving, the crank gets
        ``ratio * efficiency * T_m``; braking, ``ratio * T_m / efficiency``.
    rotor_inertia : float
        Inertia of the rotor and everything on the motor shaft [kg m^2], >= 0;
        it acts at the crank as ``ratio**2 * rotor_inertia``.
    """

    no_load_speed: float
    stall_torque: float
    ratio: float = 1.0
    efficiency: float = 1.0
    rotor_inertia: float = 0.0

    def __post_init__(self):
        for name in ("no_load_speed", "stall_torque", "ratio"):
            object.__setattr__(self, name, _positive(f"motor {name}", getattr(self, name)))
        object.__setattr__(
            self,
            "rotor_inertia",
            _positive("motor rotor_inertia [kg m^2]", self.rotor_inertia, True),
        )
        eta = _positive("motor efficiency", self.efficiency)
        if eta > 1.0:
            raise ModelError(f"motor efficiency must be in (0, 1], got {self.efficiency!r}")
        object.__setattr__(self, "efficiency", eta)

    @classmethod
    def from_rating(
        cls, rated_torque: float, rated_speed: float, synchronous_speed: float, **kw
    ) -> MotorLine:
        """The line through the rated point and the synchronous (no-load) speed.

        ``T_stall = T_rated w_s / (w_s - w_rated)``; the rated slip is
        ``(w_s - w_rated) / w_s``. Speeds and torque at the motor shaft.
        """
        tr = _positive("motor rated_torque [N m]", rated_torque)
        wr = _positive("motor rated_speed [rad/s]", rated_speed)
        ws = _positive("motor synchronous_speed [rad/s]", synchronous_speed)
        if not wr < ws:
            raise ModelError(
                f"motor rated_speed = {wr!r} rad/s must be below the synchronous speed "
                f"{ws!r} rad/s (an induction motor runs with slip > 0)"
            )
        return cls(no_load_speed=ws, stall_torque=tr * ws / (ws - wr), **kw)

    @classmethod
    def from_power(
        cls, rated_power: float, rated_speed: float, synchronous_speed: float, **kw
    ) -> MotorLine:
        """As :meth:`from_rating`, from the rated shaft power [W]."""
        p = _positive("motor rated_power [W]", rated_power)
        wr = _positive("motor rated_speed [rad/s]", rated_speed)
        return cls.from_rating(p / wr, wr, synchronous_speed, **kw)

    # ----- at the crank ------------------------------------------------------
    @property
    def crank_no_load_speed(self) -> float:
        """Crank speed at zero motor torque [rad/s]."""
        return self.no_load_speed / self.ratio

    @property
    def crank_stall_torque(self) -> float:
        """Crank torque of the line at zero speed [N m]."""
        return self.ratio * self.efficiency * self.stall_torque

    @property
    def slope(self) -> float:
        """``-dT/dtheta_dot`` at the crank while driving [N m s/rad]."""
        return self.crank_stall_torque / self.crank_no_load_speed

    @property
    def reflected_inertia(self) -> float:
        """Rotor inertia seen at the crank, ``ratio**2 * rotor_inertia`` [kg m^2]."""
        return self.ratio**2 * self.rotor_inertia

    def torque(self, crank_speed) -> Array:
        """Torque delivered to the crank at crank speed ``crank_speed`` [N m]."""
        tm = self.stall_torque * (1.0 - self.ratio * np.asarray(crank_speed) / self.no_load_speed)
        i, eta = self.ratio, self.efficiency
        return np.where(tm >= 0, i * eta * tm, i * tm / eta)

    def speed_at(self, crank_torque) -> Array:
        """Crank speed at which the motor delivers ``crank_torque`` to the crank [rad/s]."""
        t = np.asarray(crank_torque, dtype=float)
        tm = np.where(t >= 0, t / (self.ratio * self.efficiency), t * self.efficiency / self.ratio)
        return self.crank_no_load_speed * (1.0 - tm / self.stall_torque)


# ----------------------------------------------------------------------------- results
class SimulationStatus(Enum):
    """Outcome of a forward simulation."""

    SUCCESS = "success"
    STALLED = "stalled"  # the crank speed fell below the stall speed
    NOT_PERIODIC = "not_periodic"  # no periodic steady state within max_cycles
    FAILED = "failed"  # the adaptive integrator gave up


@dataclass(frozen=True)
class CycleStats:
    """Statistics of each complete cycle (arrays of shape ``(n_cycles,)``).

    A cycle runs from ``theta = theta0 + 2 pi k`` to ``theta0 + 2 pi (k + 1)``;
    its ends are found by cubic Hermite interpolation between the samples.
    ``omega_mean`` is the time mean of the crank speed, ``2 pi / duration``;
    ``omega_max``/``omega_min`` are refined between samples by cubic Hermite
    interpolation (values and accelerations of the samples).
    """

    t_start: Array
    duration: Array
    omega_start: Array
    omega_mean: Array
    omega_max: Array
    omega_min: Array
    motor_work: Array  # [J] per cycle
    process_work: Array
    friction_work: Array

    @property
    def delta(self) -> Array:
        """Coefficient of speed fluctuation ``(w_max - w_min) / w_mean`` per cycle."""
        return (self.omega_max - self.omega_min) / self.omega_mean

    @property
    def count(self) -> int:
        """Number of complete cycles."""
        return int(self.t_start.size)


@dataclass
class ForwardResult:
    """History of a forward simulation (arrays of shape ``(n_samples,)``).

    ``motor_work``, ``process_work`` and ``friction_work`` are cumulative from
    ``t[0]`` [J], integrated with the motion; ``energy`` is kinetic plus
    potential energy of the drive (flywheel and motor rotor included) [J].
    """

    t: Array
    theta: Array  # station-0 crank angle from TDC, unwrapped [rad]
    omega: Array  # theta_dot [rad/s]
    theta_ddot: Array  # [rad/s^2]
    motor_torque: Array  # delivered to the crank [N m]
    energy: Array
    motor_work: Array
    process_work: Array
    friction_work: Array
    cycles: CycleStats
    status: SimulationStatus
    message: str
    method: str
    model: str
    nfev: int  # model evaluations (calls of press.response, or of the spline)
    steps: int  # integrator steps
    periodic_residual: float | None = None  # |w_end - w_start| / w_start of a steady cycle
    iterations: int = 0  # cycles simulated to find the steady state

    @property
    def success(self) -> bool:
        """Whether the simulation ran to its end (``status`` is ``SUCCESS``)."""
        return self.status is SimulationStatus.SUCCESS

    @property
    def delta(self) -> float:
        """Coefficient of speed fluctuation of the last complete cycle."""
        return speed_fluctuation(self)


@dataclass(frozen=True)
class FlywheelSizing:
    """Flywheel inertia for a speed-fluctuation limit, classical and simulated.

    ``classical = dE_max / (delta_max w_mean^2) - rest_inertia`` with
    ``dE_max`` the press's flywheel energy at the operating speed
    (:attr:`pressopt.model.press.CycleEnergy.flywheel_energy`) and ``rest_inertia`` the
    cycle-mean inertia of the links plus the motor rotor at the crank.
    ``exact`` is the flywheel for which the simulated steady cycle has
    ``delta = delta_max``.
    """

    delta_max: float
    omega_mean: float  # operating speed: motor torque = mean required torque [rad/s]
    energy_fluctuation: float  # dE_max [J]
    rest_inertia: float  # [kg m^2]
    classical: float  # [kg m^2]
    exact: float  # [kg m^2]
    delta_classical: float  # simulated delta with the classical flywheel
    status: SimulationStatus
    message: str
    history: tuple[tuple[float, float], ...] = ()  # (flywheel, delta) of each evaluation

    @property
    def success(self) -> bool:
        """Whether the search for ``exact`` converged (``status`` is ``SUCCESS``)."""
        return self.status is SimulationStatus.SUCCESS

    @property
    def relative_difference(self) -> float:
        """``(classical - exact) / exact``."""
        return (self.classical - self.exact) / self.exact


# ----------------------------------------------------------------------------- the model
class _Drive:
    """Right-hand side of the equation of motion for a batch of trajectories.

    ``extra`` (broadcast against ``theta``) is inertia added at the crank on top
    of ``press.masses.flywheel``: the motor rotor and, for sizing, a trial
    flywheel. It enters exactly as the flywheel does (``J_f theta_ddot`` in the
    torque, ``J_f theta_dot^2 / 2`` in the energy).
    """

    def __init__(
        self,
        press: Press,
        motor: MotorLine | None,
        model: str = "exact",
        spline_points: int = SPLINE_POINTS,
        split: bool = True,
    ):
        if not isinstance(press, PressModel):
            raise ModelError(
                f"press must be a pressopt Press or LinkagePress, got {type(press).__name__}"
            )
        if press.batch_shape != ():
            raise ModelError(
                f"forward dynamics simulates one design at a time; the press has batch shape "
                f"{press.batch_shape}"
            )
        if np.issubdtype(press.dtype, np.complexfloating):
            raise ModelError("forward dynamics needs a real design (no complex step)")
        if motor is not None and not isinstance(motor, MotorLine):
            raise ModelError(f"motor must be a MotorLine or None (free run), got {motor!r}")
        if model not in ("exact", "spline"):
            raise ModelError(f"model must be 'exact' or 'spline', got {model!r}")
        self.press, self.motor, self.model = press, motor, model
        self.flywheel = float(press.shaft_inertia)
        self.rotor = motor.reflected_inertia if motor is not None else 0.0
        self.frictionless = press.frictionless
        self.calls = 0
        self.split = bool(split) and model == "exact"
        bp = np.sort(np.real(np.atleast_1d(press.breakpoints())).ravel())
        self.kinks = bp[np.r_[True, np.diff(bp) > 1e-12]] if self.split else np.zeros(0)
        if model == "spline":
            self._build_spline(int(spline_points))

    def next_kink(self, theta) -> Array:
        """The first kink angle of the model beyond ``theta + KINK_GAP / 2``, per trajectory.

        Kinks are :meth:`Press.breakpoints` repeated every revolution: the dead
        centres, the reversals of the rod's rotation and the knots of the loads,
        where Coulomb friction switches sign and the process load starts or ends.
        """
        if self.kinks.size == 0:
            return np.full(np.shape(theta), np.inf)
        x = np.asarray(theta)[..., None] + 0.5 * KINK_GAP
        c = self.kinks + TWO_PI * np.ceil((x - self.kinks) / TWO_PI)
        return np.min(c, axis=-1)

    def floor(self, theta) -> Array:
        """Lowest angle to evaluate the model at for a step from ``theta``.

        ``kink + KINK_GAP`` if ``theta`` sits on a kink (within ``KINK_GAP / 2``),
        so that a step starting there sees the right side of the jump; else
        ``-inf``.
        """
        if self.kinks.size == 0:
            return np.full(np.shape(theta), -np.inf)
        x = np.asarray(theta)[..., None]
        d = (x - self.kinks) - TWO_PI * np.round((x - self.kinks) / TWO_PI)
        on = np.abs(d) <= 0.5 * KINK_GAP
        f = np.where(on, x - d + KINK_GAP, -np.inf)
        return np.max(f, axis=-1)

    # ----- motor ---------------------------------------------------------------
    def motor_torque(self, w) -> Array:
        if self.motor is None:
            return np.zeros_like(w)
        return self.motor.torque(w)

    # ----- exact path ------------------------------------------------------------
    def accel(self, theta, w, extra, guess=None):
        """``theta_ddot``, motor torque, process power and friction power at the states."""
        if self.model == "spline":
            return self._accel_spline(theta, w, extra)
        J_add = extra + self.rotor
        Tm = self.motor_torque(w)
        a = np.zeros_like(w) if guess is None else np.broadcast_to(guess, w.shape)
        resp = self.press.response(theta, psi_dot=w, psi_ddot=a)
        self.calls += 1
        J = self.flywheel + J_add + sum(st.effective_inertia for st in resp.stations)
        r = resp.torque + J_add * a - Tm
        a_new = a - r / J  # exact without friction
        if self.frictionless:
            return a_new, Tm, resp.process_power, np.zeros_like(w)
        a_prev, r_prev, a = a, r, a_new
        for _ in range(NEWTON_MAX_ITER):
            resp = self.press.response(theta, psi_dot=w, psi_ddot=a)
            self.calls += 1
            T = resp.torque + J_add * a
            r = T - Tm
            scale = np.abs(Tm) + np.abs(T) + J * np.abs(a) + 1e-300
            da = a - a_prev
            if np.all(
                (np.abs(r) <= NEWTON_RTOL * scale) | (np.abs(da) <= 4e-16 * (np.abs(a) + scale / J))
            ):
                return a, Tm, resp.process_power, resp.friction_power
            moved = da != 0
            slope = np.where(moved, (r - r_prev) / np.where(moved, da, 1.0), J)
            slope = np.where(slope > 0.5 * J, slope, J)  # dT/da = J + a small friction term
            a_prev, r_prev = a, r
            a = a - r / slope
        raise ConvergenceError(
            f"the acceleration solve T_motor = T_required did not converge in {NEWTON_MAX_ITER} "
            f"secant steps (largest torque residual {np.max(np.abs(r)):.3g} N m)"
        )

    def energy(self, theta, w, extra) -> Array:
        """Kinetic plus potential energy of the drive [J]."""
        J_add = extra + self.rotor + self.flywheel
        if self.model == "spline":
            c = self._spline_eval(theta)
            return 0.5 * (c[2] + J_add) * w * w + c[4]
        resp = self.press.response(theta, psi_dot=w)
        return resp.kinetic_energy + resp.potential_energy + 0.5 * J_add * w * w

    def inertia(self, theta, extra=0.0) -> Array:
        """``J(theta)`` of the whole drive incl. flywheel, rotor and ``extra`` [kg m^2]."""
        return self.press.effective_inertia(theta) + self.rotor + extra

    # ----- spline path -------------------------------------------------------------
    def _build_spline(self, n: int) -> None:
        if not self.frictionless:
            raise ModelError(
                "model='spline' caches T_req = A(theta) + B(theta) theta_dot^2 + J(theta) "
                "theta_ddot, which holds only without friction; use model='exact'"
            )
        if n < 64:
            raise ModelError(f"spline_points must be >= 64, got {n}")
        p = self.press
        th = TWO_PI * np.arange(n) / n
        w1 = float(p.omega)
        w2 = 2.0 * w1
        r1 = p.response(th, psi_dot=w1)
        r2 = p.response(th, psi_dot=w2)
        B = (r2.torque - r1.torque) / (w2 * w2 - w1 * w1)
        A = r1.torque - B * w1 * w1
        J_links = sum(st.effective_inertia for st in r1.stations)
        Q = r1.process_power / w1  # process torque
        V = r1.potential_energy
        vals = np.stack([A, B, J_links, Q, V], axis=-1)
        cs = CubicSpline(np.r_[th, TWO_PI], np.r_[vals, vals[:1]], bc_type="periodic", axis=0)
        self._h = TWO_PI / n
        self._n = n
        self._c = np.ascontiguousarray(cs.c)  # (4, n, 5), highest power first
        self.calls += 2

    def _spline_eval(self, theta) -> Array:
        x = np.asarray(theta) / self._h
        k = np.floor(x)
        dx = (x - k) * self._h
        i = k.astype(np.int64) % self._n
        c = self._c[:, i]  # (4,) + shape + (5,)
        dx = dx[..., None]
        v = ((c[0] * dx + c[1]) * dx + c[2]) * dx + c[3]
        return np.moveaxis(v, -1, 0)

    def _accel_spline(self, theta, w, extra):
        self.calls += 1
        A, B, J, Q, _ = self._spline_eval(theta)
        Tm = self.motor_torque(w)
        a = (Tm - A - B * w * w) / (J + self.flywheel + self.rotor + extra)
        return a, Tm, Q * w, np.zeros_like(w)


# ----------------------------------------------------------------------------- integrators
@dataclass
class _Run:
    """Raw output of an integrator for a batch of ``n`` trajectories."""

    ts: list  # per trajectory: sample times (m_j,)
    ys: list  # per trajectory: states (m_j, 5): theta, omega, W_motor, W_process, W_friction
    stalled: Array  # (n,) bool
    stall_time: Array  # (n,)
    steps: int
    status: SimulationStatus
    message: str


def _theta_crossing(th0, th1, w0, w1, h, target):
    """Time in ``[0, h]`` where the cubic Hermite of ``theta`` over a step reaches ``target``."""
    tc = (target - th0) / (th1 - th0) * h
    for _ in range(20):
        f = _hermite(0.0, h, th0, th1, w0, w1, tc) - target
        fp = _hermite(0.0, h, w0, w1, *_hermite_slopes(th0, th1, w0, w1, h), tc)
        step = f / fp
        tc = min(max(tc - step, 0.0), h)
        if abs(step) <= 1e-15 * h:
            break
    return tc


def _hermite_slopes(th0, th1, w0, w1, h):
    """End slopes of the derivative of the Hermite cubic of theta (its own second derivative)."""
    d = (th1 - th0) / h
    return (6 * d - 4 * w0 - 2 * w1) / h, (-6 * d + 2 * w0 + 4 * w1) / h


def _rk4(
    drive: _Drive, extra, t0, y0, dt, t_end, target, stall_speed, max_steps, split: bool
) -> _Run:
    n = y0.shape[1]
    alive = np.ones(n, dtype=bool)
    stall_time = np.full(n, np.nan)
    guess = [None]

    def f(y, limit=None, floor=None):
        th = y[0] if limit is None else np.minimum(y[0], limit)
        if floor is not None:
            th = np.maximum(th, floor)
        w = np.maximum(y[1], stall_speed)  # never ask the model for theta_dot <= 0
        a, Tm, Pp, Pf = drive.accel(th, w, extra, guess[0])
        guess[0] = a
        return np.stack([y[1], a, Tm * y[1], Pp, Pf]) * alive

    def rk4(y, h, limit=None):
        floor = drive.floor(y[0]) if split else None
        k1 = f(y, limit, floor)
        k2 = f(y + 0.5 * h * k1, limit, floor)
        k3 = f(y + 0.5 * h * k2, limit, floor)
        k4 = f(y + h * k3, limit, floor)
        return y + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)

    def step(y, h):
        """One RK4 step of length ``h``; with ``split``, sub-steps onto each kink inside it.

        The model is evaluated at ``min(theta, kink - KINK_GAP)`` (its continuation
        from the left), a sub-step ends at ``kink - KINK_GAP`` and one Euler step of
        ``2 KINK_GAP`` crosses the jump.
        """
        if not split:
            return rk4(y, h), 0
        done, subs = 0.0, 0
        while True:
            rest = h - done
            limit = drive.next_kink(y[0]) - KINK_GAP
            y1 = rk4(y, rest, limit)
            cross = alive & (y1[0] > limit)
            if not np.any(cross):
                return y1, subs
            tc = min(
                _theta_crossing(y[0, j], y1[0, j], y[1, j], y1[1, j], rest, limit[j])
                for j in np.flatnonzero(cross)
            )
            if tc > 0:
                y = rk4(y, tc, limit)
            subs += 1
            done += tc
            at = alive & (y[0] >= limit - 0.25 * KINK_GAP)
            if np.any(at):  # landed just before the kink: cross it
                tau = min(2.0 * KINK_GAP / float(np.min(y[1, at])), h - done)
                y = y + tau * f(y, limit)
                done += tau
            elif subs > 20:
                raise ConvergenceError(
                    f"RK4 could not step onto the kink at theta = {float(np.min(limit)):.15g} rad"
                )
            if done >= h * (1 - 1e-12):
                return y, subs

    ys = [y0]
    ts = [t0]
    y = y0
    k = 0
    subs = 0
    status, message = SimulationStatus.SUCCESS, ""
    while True:
        t = t0 + k * dt
        if t_end is not None:
            h = min(dt, t_end - t)
            if h <= 1e-9 * dt:
                break
        else:
            if not np.any(alive & (y[0] < target)):
                break
            h = dt
        if k >= max_steps:
            status = SimulationStatus.NOT_PERIODIC
            message = f"stopped after max_steps = {max_steps} RK4 steps"
            break
        y, s = step(y, h)
        subs += s
        k += 1
        ts.append(t + h)
        ys.append(y)
        low = alive & (y[1] < stall_speed)
        if np.any(low):
            stall_time[low] = t + h
            alive &= ~low
            if not np.any(alive):
                break
    t_all, y_all = np.array(ts), np.stack(ys)
    return _Run(
        [t_all] * n,
        [y_all[:, :, j] for j in range(n)],
        ~alive,
        stall_time,
        k + subs,
        status,
        message,
    )


def _adaptive(
    drive: _Drive,
    extra,
    t0,
    y0,
    dt,
    t_end,
    target,
    stall_speed,
    integrator,
    rtol,
    atol,
    max_time,
    split: bool,
) -> _Run:
    """scipy ``solve_ivp`` in the angle domain, segment by segment between the kinks.

    With ``theta`` as the independent variable the state of trajectory ``j`` is
    ``(t, omega, W_motor, W_process, W_friction)`` and
    ``d/dtheta = (1, theta_ddot, P_motor, P_process, P_friction) / omega``. The
    kinks of the model sit at known angles, so each segment ends ``KINK_GAP``
    before one and one Euler step of ``2 KINK_GAP`` crosses it: no stage of the
    integrator ever straddles a jump. A revolution ends exactly at its angle.
    The history is sampled at the times ``t0 + k dt`` from the dense output.
    """
    n = y0.shape[1]
    if np.ptp(y0[0]) != 0:
        raise ModelError("the adaptive integrator needs one starting angle for the batch")
    th = float(y0[0, 0])
    extra = np.broadcast_to(np.asarray(extra, dtype=float), (n,))
    w_ref = float(np.max(y0[1]))
    e_ref = float(np.max(drive.inertia(np.atleast_1d(th), 0.0))) * w_ref**2
    t_ref = 1.0 / w_ref
    state = np.stack([np.full(n, float(t0)), y0[1], y0[2], y0[3], y0[4]])  # (5, n)
    active = np.arange(n)
    stalled = np.zeros(n, dtype=bool)
    stall_time = np.full(n, np.nan)
    guess = [None]
    # a run to t_end ends on the time event (at t_end, or at max_time if that comes
    # first), never on an angle: the crank may turn faster than omega0. The angle a
    # segment without kinks may span is bounded by a guess (twice omega0 for max_time),
    # after which the next segment continues from its end.
    theta_end = target if target is not None else np.inf
    span = max_time * 2.0 * w_ref
    t_stop = t0 + max_time if t_end is None else min(t_end, t0 + max_time)
    segments = []  # (theta_a, theta_b, active indices, dense output)
    steps = 0
    status, message = SimulationStatus.SUCCESS, ""

    def make_rhs(idx, floor=-np.inf):
        ex = extra[idx]
        m = idx.size

        def rhs(theta, sf):
            S = sf.reshape(5, m)
            w = np.maximum(S[1], stall_speed)
            a, Tm, Pp, Pf = drive.accel(np.full(m, max(theta, floor)), w, ex, guess[0])
            guess[0] = a
            return (np.stack([np.ones(m), a, Tm * w, Pp, Pf]) / w).ravel()

        return rhs

    while active.size and th < theta_end:
        m = active.size
        rhs = make_rhs(active, float(drive.floor(np.array([th]))[0]) if split else -np.inf)
        nb = float(drive.next_kink(np.array([th]))[0]) if split else np.inf
        seg_end = min(nb - KINK_GAP, theta_end, th + span)
        scale = np.repeat([t_ref, w_ref, e_ref, e_ref, e_ref], m)

        def ev_stall(_th, sf, m=m):
            return float(np.min(sf[m : 2 * m]) - stall_speed)

        ev_stall.terminal, ev_stall.direction = True, -1
        events = [ev_stall]
        if t_end is not None:

            def ev_time(_th, sf, m=m):
                return float(np.min(sf[:m]) - t_stop)

            ev_time.terminal, ev_time.direction = True, 1
            events.append(ev_time)
        if seg_end > th:
            sol = solve_ivp(
                rhs,
                (th, seg_end),
                state[:, active].ravel(),
                method=integrator,
                rtol=rtol,
                atol=atol * scale,
                dense_output=True,
                events=events,
            )
            steps += sol.t.size - 1
            if sol.t[-1] > th:
                segments.append((th, float(sol.t[-1]), active.copy(), sol.sol))
            if sol.status == -1:
                status, message = SimulationStatus.FAILED, f"{integrator}: {sol.message}"
                break
            th = float(sol.t[-1])
            state[:, active] = sol.y[:, -1].reshape(5, m)
            if sol.status == 1 and sol.t_events[0].size:  # the slowest trajectory stalls
                S = state[:, active]
                low = S[1] <= np.min(S[1]) * (1 + 1e-12)
                stalled[active[low]] = True
                stall_time[active[low]] = S[0, low]
                active = active[~low]
                continue
            if sol.status == 1:  # every trajectory reached t_stop
                if t_stop < t_end:
                    status = SimulationStatus.NOT_PERIODIC
                    message = f"stopped at max_time = {max_time} s, before t_end = {t_end} s"
                break
            if th < seg_end:
                continue
        if th >= theta_end:
            break
        if np.max(state[0, active]) > t0 + max_time:
            status = SimulationStatus.NOT_PERIODIC
            message = f"the simulation passed max_time = {max_time} s"
            break
        if th < nb - KINK_GAP:  # the segment ended on its span, not at a kink
            continue
        # cross the kink with one Euler step of 2 KINK_GAP from its left side
        h = min(2.0 * KINK_GAP, theta_end - th)
        state[:, active] += h * rhs(th, state[:, active].ravel()).reshape(5, m)
        th += h

    # ---- sample each trajectory at t0 + k dt from the dense output -------------
    ts, ys = [], []
    for j in range(n):
        segs = [
            (a_, b_, list(idx).index(j), idx.size, d_) for a_, b_, idx, d_ in segments if j in idx
        ]
        if not segs:
            ts.append(np.array([t0]))
            ys.append(y0[:, j][None].copy())
            continue
        t_last = min(float(state[0, j]) if not stalled[j] else float(stall_time[j]), t_stop)
        mm = int(np.floor((t_last - t0) / dt + 1e-9))
        grid = t0 + dt * np.arange(mm + 1)
        if t_last - grid[-1] > 1e-9 * dt:
            grid = np.r_[grid, t_last]
        grid = np.minimum(grid, t_last)
        out = np.empty((grid.size, 5))
        filled = np.zeros(grid.size, dtype=bool)
        for a_, b_, k, mk, dense in segs:
            ta, tb = dense(a_)[k], dense(b_)[k]
            sel = ~filled & (grid <= tb + 1e-12 * dt)
            if not np.any(sel):
                continue
            tg = grid[sel]
            x = a_ + (b_ - a_) * np.clip((tg - ta) / (tb - ta), 0.0, 1.0)
            for _ in range(30):  # Newton on t(theta) = tg, dt/dtheta = 1 / omega
                v = dense(x)
                dx = (tg - v[k]) * v[mk + k]
                x = np.clip(x + dx, a_, b_)
                if np.max(np.abs(dx)) <= 1e-15 * max(1.0, abs(b_)):
                    break
            v = dense(x)
            out[sel, 0] = x
            out[sel, 1] = v[mk + k]
            for c in range(3):
                out[sel, 2 + c] = v[(2 + c) * mk + k]
            filled |= sel
        if not np.all(filled):  # after the last segment (an Euler crossing): its end state
            out[~filled] = [th, *state[1:, j]]
        ts.append(grid)
        ys.append(out)
    return _Run(ts, ys, stalled, stall_time, steps, status, message)


# ----------------------------------------------------------------------------- post-processing
def _hermite(t0, t1, y0, y1, d0, d1, t):
    h = t1 - t0
    s = (t - t0) / h
    h00 = (1 + 2 * s) * (1 - s) ** 2
    h10 = s * (1 - s) ** 2
    h01 = s * s * (3 - 2 * s)
    h11 = s * s * (s - 1)
    return h00 * y0 + h10 * h * d0 + h01 * y1 + h11 * h * d1


def _crossing(t, th, w, a, target):
    """Time, speed and index of the step where ``theta`` crosses ``target`` (cubic Hermite)."""
    i = int(np.searchsorted(th, target, side="right")) - 1
    i = min(max(i, 0), th.size - 2)
    t0, t1 = t[i], t[i + 1]
    # Newton on the Hermite cubic of theta from the linear estimate
    tc = t0 + (target - th[i]) / (th[i + 1] - th[i]) * (t1 - t0)
    for _ in range(20):
        f = _hermite(t0, t1, th[i], th[i + 1], w[i], w[i + 1], tc) - target
        fp = _hermite(t0, t1, w[i], w[i + 1], a[i], a[i + 1], tc)
        step = f / fp
        tc -= step
        if abs(step) <= 1e-15 * max(1.0, abs(tc)):
            break
    wc = _hermite(t0, t1, w[i], w[i + 1], a[i], a[i + 1], tc)
    return tc, wc, i


def _extreme(t, w, a, i, sign):
    """Refine the sampled extreme ``w[i]`` (``sign`` +1 max, -1 min) between the samples.

    On each step next to sample ``i``, the cubic Hermite of ``w`` through the
    samples' values and slopes ``a``; its stationary points are the roots of a
    quadratic. Error O(dt^4), like the crossing times.
    """
    best = w[i]
    for lo in (i - 1, i):
        if lo < 0 or lo + 1 >= w.size:
            continue
        h = t[lo + 1] - t[lo]
        y0, y1, d0, d1 = w[lo], w[lo + 1], a[lo] * h, a[lo + 1] * h
        # p(s) = h00 y0 + h10 d0 + h01 y1 + h11 d1; p'(s) = A s^2 + B s + C
        A = 6 * y0 + 3 * d0 - 6 * y1 + 3 * d1
        B = -6 * y0 - 4 * d0 + 6 * y1 - 2 * d1
        C = d0
        roots = np.roots([A, B, C]) if (A != 0 or B != 0) else np.zeros(0)
        for s in roots:
            if np.isreal(s) and 0.0 < np.real(s) < 1.0:
                v = _hermite(0.0, 1.0, y0, y1, d0, d1, float(np.real(s)))
                if sign * (v - best) > 0:
                    best = v
    return best


def _cycle_stats(t, th, w, a, works, rates, theta0) -> CycleStats:
    n_cyc = int(np.floor((th[-1] - theta0) / TWO_PI * (1 + 1e-14) + 1e-12))
    rows = []
    prev = None
    for k in range(n_cyc + 1):
        target = theta0 + TWO_PI * k
        if target > th[-1] + 1e-12:
            break
        if k == 0 and abs(th[0] - target) <= 1e-14 * max(1.0, abs(target)):
            tc, wc, i = t[0], w[0], -1
            wk = works[0]
        else:
            tc, wc, i = _crossing(t, th, w, a, target)
            wk = np.array(
                [
                    _hermite(
                        t[i],
                        t[i + 1],
                        works[i, j],
                        works[i + 1, j],
                        rates[i, j],
                        rates[i + 1, j],
                        tc,
                    )
                    for j in range(3)
                ]
            )
        cur = (tc, wc, i, wk)
        if prev is not None:
            tp, wp, ip, wkp = prev
            lo, hi = ip + 1, i + 1  # samples strictly inside the cycle: lo..i
            seg = w[lo:hi]
            wmax, wmin = max(wp, wc), min(wp, wc)
            if seg.size:
                jmax = lo + int(np.argmax(seg))
                jmin = lo + int(np.argmin(seg))
                wmax = max(wmax, _extreme(t, w, a, jmax, 1))
                wmin = min(wmin, _extreme(t, w, a, jmin, -1))
            dur = tc - tp
            rows.append((tp, dur, wp, TWO_PI / dur, wmax, wmin, *(wk - wkp)))
        prev = cur
    cols = np.array(rows, dtype=float).reshape(-1, 9).T
    return CycleStats(*cols)


def _evaluate(drive: _Drive, run: _Run, extra, j: int):
    """Acceleration, motor torque, energy and work rates along trajectory ``j``."""
    th, w = run.ys[j][:, 0], run.ys[j][:, 1]
    ex = np.broadcast_to(extra, (len(run.ys),))[j]
    live = np.ones(th.size, dtype=bool)
    if run.stalled[j]:
        live = run.ts[j] <= run.stall_time[j] + 1e-12
    th, w = th[live], w[live]
    wc = np.maximum(w, 1e-300)
    a, Tm, Pp, Pf = drive.accel(th, wc, ex)
    E = drive.energy(th, wc, ex)
    rates = np.stack([Tm * w, Pp, Pf], axis=-1)
    return live, a, Tm, E, rates


def _result(drive, run, extra, j, theta0, method, model, nfev, msg_prefix="") -> ForwardResult:
    live, a, Tm, E, rates = _evaluate(drive, run, extra, j)
    t = run.ts[j][live]
    th, w = run.ys[j][live, 0], run.ys[j][live, 1]
    works = run.ys[j][live, 2:]
    cycles = _cycle_stats(t, th, w, a, works, rates, theta0)
    status, message = run.status, run.message
    if run.stalled[j]:
        status = SimulationStatus.STALLED
        message = _stall_message(drive, run.stall_time[j], th[-1], w[-1])
    return ForwardResult(
        t=t,
        theta=th,
        omega=w,
        theta_ddot=a,
        motor_torque=Tm,
        energy=E,
        motor_work=works[:, 0],
        process_work=works[:, 1],
        friction_work=works[:, 2],
        cycles=cycles,
        status=status,
        message=msg_prefix + (message or "ok"),
        method=method,
        model=model,
        nfev=nfev,
        steps=run.steps,
    )


def _stall_message(drive, t, th, w) -> str:
    m = drive.motor
    what = (
        "free run: no motor torque"
        if m is None
        else f"the motor (crank stall torque {m.crank_stall_torque:.6g} N m, no-load speed "
        f"{m.crank_no_load_speed:.6g} rad/s) cannot drive the press"
    )
    return (
        f"the press stalled at t = {t:.6g} s, theta = {np.degrees(th) % 360:.4g} deg: the "
        f"crank speed fell to {w:.4g} rad/s, below the stall speed ({what}; flywheel "
        f"{drive.flywheel:.6g} kg m^2)"
    )


# ----------------------------------------------------------------------------- public API
def _check_common(dt, method, rtol, atol, integrator):
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        raise ModelError(f"time step dt must be a number of seconds, got {dt!r}") from None
    if not (math.isfinite(dt) and dt > 0):
        raise ModelError(f"time step dt must be a finite number > 0 s, got {dt!r}")
    if method not in ("rk4", "adaptive"):
        raise ModelError(f"method must be 'rk4' or 'adaptive', got {method!r}")
    if integrator not in ADAPTIVE_METHODS:
        raise ModelError(f"integrator must be one of {ADAPTIVE_METHODS}, got {integrator!r}")
    for name, v in (("rtol", rtol), ("atol", atol)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 < v < 1):
            raise ModelError(f"{name} must be a number in (0, 1), got {v!r}")
    return dt


def _stall_speed(motor, omega0, stall_speed):
    if stall_speed is None:
        ref = motor.crank_no_load_speed if motor is not None else omega0
        return STALL_FRACTION * ref
    return _positive("stall_speed [rad/s]", stall_speed)


def _integrate(
    drive, extra, t0, y0, dt, t_end, target, method, stall_speed, integrator, rtol, atol, max_time
):
    split = drive.split
    if method == "rk4":
        max_steps = int(np.ceil(max_time / dt))
        return _rk4(drive, extra, t0, y0, dt, t_end, target, stall_speed, max_steps, split)
    return _adaptive(
        drive,
        extra,
        t0,
        y0,
        dt,
        t_end,
        target,
        stall_speed,
        integrator,
        rtol,
        atol,
        max_time,
        split,
    )


def _initial(theta0, omega0, n):
    y0 = np.zeros((5, n))
    y0[0] = theta0
    y0[1] = omega0
    return y0


def simulate(
    press: Press,
    motor: MotorLine | None,
    t_end: float | None = None,
    n_cycles: int | None = None,
    dt: float = DT_PAPER,
    method: str = "rk4",
    theta0: float = 0.0,
    omega0: float | None = None,
    rtol: float = 1e-10,
    atol: float = 1e-10,
    integrator: str = "DOP853",
    model: str = "exact",
    stall_speed: float | None = None,
    max_time: float = 600.0,
    kinks: bool = True,
) -> ForwardResult:
    """Run the press drive forward in time from ``(theta0, omega0)``.

    Parameters
    ----------
    press : Press
        One design (batch shape ``()``); ``press.omega`` is not used except as
        the spline model's reference speed.
    motor : MotorLine or None
        The drive motor; ``None`` is a free run (no motor torque).
    t_end, n_cycles : float or int
        Give one: the end time [s], or a number of crank revolutions from
        ``theta0``.
    dt : float
        RK4 step [s] (default the study's ``1e-4``); for ``method="adaptive"``
        the output sampling step (the integrator picks its own steps).
    method : {"rk4", "adaptive"}
        Fixed-step classical RK4, or scipy ``solve_ivp(integrator)`` with
        ``rtol`` and ``atol`` (``atol`` relative to the state's scale: 1 rad,
        ``omega0``, ``J omega0^2``).
    rtol : float
        Relative tolerance of the adaptive integrator, in (0, 1); unused by RK4.
    atol : float
        Absolute tolerance of the adaptive integrator, in (0, 1), as a fraction of
        each state's scale (see ``method``); unused by RK4.
    integrator : {"DOP853", "RK45", "Radau", "BDF", "LSODA"}
        The ``solve_ivp`` method of ``method="adaptive"``.
    theta0 : float
        Initial station-0 crank angle from TDC [rad].
    omega0 : float, optional
        Initial crank speed [rad/s]; default the operating speed
        (:func:`operating_speed`) with a motor, ``press.omega`` in a free run.
    model : {"exact", "spline"}
        Exact inverse dynamics at each stage, or the cached spline model
        (frictionless presses only).
    stall_speed : float, optional
        Crank speed below which the press counts as stalled [rad/s] (default 5 %
        of the motor's no-load crank speed, or of ``omega0`` in a free run). The
        simulation then stops with ``status = SimulationStatus.STALLED``.
    max_time : float
        Longest simulated time [s]. A run that reaches it before ``t_end`` or
        ``n_cycles`` stops there with ``status = SimulationStatus.NOT_PERIODIC`` and a
        message saying so.
    kinks : bool
        Step exactly onto the model's kinks (:meth:`Press.breakpoints`: dead
        centres, rod reversals, load knots), where Coulomb friction switches
        sign: RK4 splits the step that holds one (the output stays on the
        ``dt`` grid), the adaptive integrator restarts there. ``False`` is the
        plain fixed-step RK4 of the study, which loses its order at the jumps.

    Returns
    -------
    ForwardResult
    """
    dt = _check_common(dt, method, rtol, atol, integrator)
    if (t_end is None) == (n_cycles is None):
        raise ModelError("give exactly one of t_end [s] and n_cycles")
    drive = _Drive(press, motor, model, split=kinks)
    theta0 = float(theta0)
    if not math.isfinite(theta0):
        raise ModelError(f"theta0 must be finite, got {theta0!r}")
    if omega0 is None:
        if motor is None:
            omega0 = float(press.omega)
        else:  # a motor that cannot drive the press starts at no load, and stalls
            omega0 = operating_speed(press, motor, strict=False) or motor.crank_no_load_speed
    omega0 = _positive("initial crank speed omega0 [rad/s]", omega0)
    ws = _stall_speed(motor, omega0, stall_speed)
    if omega0 <= ws:
        raise ModelError(f"omega0 = {omega0!r} rad/s must exceed the stall speed {ws!r} rad/s")
    target = None
    if t_end is not None:
        t_end = _positive("t_end [s]", t_end)
    else:
        if int(n_cycles) != n_cycles or n_cycles < 1:
            raise ModelError(f"n_cycles must be a whole number >= 1, got {n_cycles!r}")
        target = theta0 + TWO_PI * int(n_cycles)
    run = _integrate(
        drive,
        0.0,
        0.0,
        _initial(theta0, omega0, 1),
        dt,
        t_end,
        target,
        method,
        ws,
        integrator,
        rtol,
        atol,
        max_time,
    )
    nfev = drive.calls
    return _result(drive, run, 0.0, 0, theta0, method, model, nfev)


def operating_speed(press: Press, motor: MotorLine, strict: bool = True) -> float | None:
    """Crank speed where the motor torque equals the mean torque the press needs [rad/s].

    The mean torque at constant speed ``w`` is ``press.with_(omega=w).energy()``'s
    ``mean_torque`` (process and friction work per cycle over ``2 pi``); the
    steady periodic motion of a drive with a large flywheel runs at this speed.

    Raises
    ------
    ModelError
        With ``strict``, if the motor cannot supply the mean torque at any speed
        above the stall speed. Without, ``None`` is returned then.
    """
    if not isinstance(motor, MotorLine):
        raise ModelError(f"motor must be a MotorLine, got {motor!r}")
    w0 = motor.crank_no_load_speed
    lo = STALL_FRACTION * w0

    def mean_torque(w):
        return float(press.with_(omega=w).energy().mean_torque)

    def g(w):
        return float(motor.torque(w)) - mean_torque(w)

    g_hi = g(w0)
    if g_hi >= 0:  # no net load at no-load speed (free of load and friction)
        return w0 if g_hi == 0 else float(brentq(g, w0, 2 * w0, xtol=1e-14, rtol=1e-15))
    g_lo = g(lo)
    if g_lo <= 0:
        if strict:
            raise ModelError(
                f"the motor cannot drive the press: at {lo:.4g} rad/s (the stall speed) it "
                f"gives {float(motor.torque(lo)):.6g} N m at the crank but the press needs a mean "
                f"torque of {mean_torque(lo):.6g} N m (crank stall torque of the motor line "
                f"{motor.crank_stall_torque:.6g} N m)"
            )
        return None
    return float(brentq(g, lo, w0, xtol=1e-13, rtol=1e-15))


def _one_cycle(drive, extra, theta0, w0, method, dt, ws, integrator, rtol, atol, max_time):
    """Run each trajectory of the batch one revolution; end speeds and the run."""
    n = w0.size
    run = _integrate(
        drive,
        extra,
        0.0,
        _initial(theta0, w0, n),
        dt,
        None,
        theta0 + TWO_PI,
        method,
        ws,
        integrator,
        rtol,
        atol,
        max_time,
    )
    w_end = np.full(n, np.nan)
    for j in range(n):
        if run.stalled[j]:
            continue
        th, w = run.ys[j][:, 0], run.ys[j][:, 1]
        i = int(np.searchsorted(th, theta0 + TWO_PI, side="right")) - 1
        i = min(max(i, 0), th.size - 2)
        sl = slice(i, i + 2)
        ex = np.broadcast_to(extra, (n,))[j]
        a, *_ = drive.accel(th[sl], w[sl], ex)
        a_full = np.zeros_like(th)
        a_full[sl] = a
        _, w_end[j], _ = _crossing(run.ts[j], th, w, a_full, theta0 + TWO_PI)
    return w_end, run


def _periodic(
    drive, extra, theta0, w0, method, dt, ws, integrator, rtol, atol, tol, max_cycles, max_time
):
    """Shooting for the periodic steady state of each trajectory (secant on w_end - w0).

    Returns the periodic start speeds, the runs of the converged cycles (list
    of ``(run, index)`` per trajectory), the residuals and the cycle count.
    """
    n = w0.size
    extra = np.broadcast_to(np.asarray(extra, dtype=float), (n,)).copy()
    w = np.asarray(w0, dtype=float).copy()
    w_prev = np.full(n, np.nan)
    g_prev = np.full(n, np.nan)
    done = np.zeros(n, dtype=bool)
    stalled = np.zeros(n, dtype=bool)
    final: list = [None] * n
    resid = np.full(n, np.nan)
    cycles = 0
    k_motor = drive.motor.slope if drive.motor is not None else 0.0
    th_grid = np.linspace(0.0, TWO_PI, 64, endpoint=False)
    J_mean = float(np.mean(drive.inertia(th_grid))) + extra
    rho = np.exp(-k_motor * TWO_PI / w / J_mean)
    while cycles < max_cycles and not np.all(done | stalled):
        idx = np.flatnonzero(~(done | stalled))
        w_end, run = _one_cycle(
            drive, extra[idx], theta0, w[idx], method, dt, ws, integrator, rtol, atol, max_time
        )
        cycles += 1
        for k, j in enumerate(idx):
            final[j] = (run, k, extra[idx])
            if run.stalled[k]:
                stalled[j] = True
                continue
            g = w_end[k] - w[j]
            resid[j] = abs(g) / w[j]
            if resid[j] <= tol:
                done[j] = True
                continue
            if np.isnan(g_prev[j]) or g == g_prev[j]:
                # first step: Newton with the linearised decay of a speed error over one
                # revolution, rho = exp(-k T / J) (k: slope of the motor line)
                w_new = w[j] - g / (rho[j] - 1.0)
                if not (ws < w_new < 10 * w[j]):
                    w_new = w_end[k]
            else:
                w_new = w[j] - g * (w[j] - w_prev[j]) / (g - g_prev[j])
                if not (ws < w_new < 10 * w[j]):
                    w_new = w_end[k]
            w_prev[j], g_prev[j], w[j] = w[j], g, w_new
    return w, final, resid, done, stalled, cycles


def steady_state(
    press: Press,
    motor: MotorLine,
    method: str = "rk4",
    dt: float = DT_PAPER,
    tol: float = 1e-9,
    max_cycles: int = 40,
    theta0: float = 0.0,
    omega0: float | None = None,
    shooting: bool = True,
    rtol: float = 1e-10,
    atol: float = 1e-10,
    integrator: str = "DOP853",
    model: str = "exact",
    stall_speed: float | None = None,
    max_time: float = 60.0,
    kinks: bool = True,
) -> ForwardResult:
    """The periodic steady cycle of the drive, from ``theta0`` to ``theta0 + 2 pi``.

    With ``shooting`` (default), the speed at ``theta0`` is found by secant
    steps on ``w_end(w_start) - w_start`` (each a one-revolution simulation from
    ``theta0``), starting from the operating speed; without, the drive runs
    revolution after revolution until the speed at ``theta0`` changes by less
    than ``tol`` (relative) from one revolution to the next. ``max_cycles``
    bounds the revolutions simulated. The returned history is the steady cycle
    (``t`` from 0); ``periodic_residual`` is ``|w_end - w_start| / w_start``
    of that cycle, ``iterations`` the revolutions simulated.

    A motor that cannot supply the mean torque, or a press that stalls within a
    revolution, gives ``status = SimulationStatus.STALLED`` with a message.
    """
    dt = _check_common(dt, method, rtol, atol, integrator)
    drive = _Drive(press, motor, model, split=kinks)
    if motor is None:
        raise ModelError("steady_state needs a motor (a free run has no steady state)")
    tol = _positive("tol", tol)
    if int(max_cycles) != max_cycles or max_cycles < 1:
        raise ModelError(f"max_cycles must be a whole number >= 1, got {max_cycles!r}")
    theta0 = float(theta0)
    ws = _stall_speed(motor, None, stall_speed)
    if omega0 is None:
        try:
            omega0 = operating_speed(press, motor)
        except ModelError as err:
            return _empty(SimulationStatus.STALLED, str(err), method, model)
    omega0 = _positive("initial crank speed omega0 [rad/s]", omega0)
    if shooting:
        w, final, resid, done, stalled, cycles = _periodic(
            drive,
            0.0,
            theta0,
            np.array([omega0]),
            method,
            dt,
            ws,
            integrator,
            rtol,
            atol,
            tol,
            max_cycles,
            max_time,
        )
        run, k, ex = final[0]
        res = _result(drive, run, ex, k, theta0, method, model, drive.calls)
        res.periodic_residual = float(resid[0])
        res.iterations = cycles
        if not (done[0] or stalled[0]):
            res.status = SimulationStatus.NOT_PERIODIC
            res.message = (
                f"no periodic steady state in {cycles} revolutions (residual "
                f"{resid[0]:.3g} > tol {tol:.3g})"
            )
        return res
    # plain revolutions, continuing from the end state of the previous one
    y = _initial(theta0, omega0, 1)
    t = 0.0
    w_start = omega0
    tail = None  # last sample before the previous revolution's end, so each run holds it
    change = np.inf
    for cycles in range(1, max_cycles + 1):
        target = theta0 + TWO_PI * cycles
        run = _integrate(
            drive, 0.0, t, y, dt, None, target, method, ws, integrator, rtol, atol, max_time
        )
        t, y = float(run.ts[0][-1]), run.ys[0][-1][:, None]
        if tail is not None:
            run.ts[0] = np.r_[tail[0], run.ts[0]]
            run.ys[0] = np.concatenate([tail[1][None], run.ys[0]])
        tail = (run.ts[0][-2], run.ys[0][-2])
        res = _result(drive, run, 0.0, 0, target - TWO_PI, method, model, drive.calls)
        res.iterations = cycles
        if not res.success:
            return res
        _, w_end, _ = _crossing(res.t, res.theta, res.omega, res.theta_ddot, target)
        change = abs(w_end - w_start) / w_start
        res.periodic_residual = change
        if change <= tol:
            return res
        w_start = w_end
    res.status = SimulationStatus.NOT_PERIODIC
    res.message = f"speed at theta0 still changing by {change:.3g} after {max_cycles} revolutions"
    return res


def _empty(status, message, method, model) -> ForwardResult:
    z = np.zeros(0)
    cyc = CycleStats(*([z] * 9))
    return ForwardResult(
        t=z,
        theta=z,
        omega=z,
        theta_ddot=z,
        motor_torque=z,
        energy=z,
        motor_work=z,
        process_work=z,
        friction_work=z,
        cycles=cyc,
        status=status,
        message=message,
        method=method,
        model=model,
        nfev=0,
        steps=0,
    )


def speed_fluctuation(result: ForwardResult) -> float:
    """Coefficient of speed fluctuation ``(w_max - w_min) / w_mean`` of the last full cycle.

    For a :func:`steady_state` result this is the steady cycle (MODEL.md).
    """
    if result.cycles.count == 0:
        raise ModelError(
            f"no complete revolution to measure the speed fluctuation on (status "
            f"{result.status.value}: {result.message})"
        )
    return float(result.cycles.delta[-1])


def _steady_batch(
    drive, J, w_start, method, dt, ws, integrator, rtol, atol, tol, max_cycles, model
):
    """Steady ``delta`` and mean speed for each added flywheel inertia ``J`` (one batch)."""
    J = np.atleast_1d(np.asarray(J, dtype=float))
    w_start = np.broadcast_to(w_start, J.shape).astype(float)
    w, final, resid, done, stalled, _ = _periodic(
        drive, J, 0.0, w_start, method, dt, ws, integrator, rtol, atol, tol, max_cycles, 60.0
    )
    delta = np.full(J.size, np.inf)
    w_mean = np.full(J.size, 0.0)
    for j in range(J.size):
        if stalled[j]:
            continue
        if not done[j]:
            raise ConvergenceError(
                f"no periodic steady state with flywheel {J[j]:.6g} kg m^2 in {max_cycles} "
                f"revolutions (residual {resid[j]:.3g})"
            )
        run, k, ex = final[j]
        res = _result(drive, run, ex, k, 0.0, method, model, 0)
        delta[j] = speed_fluctuation(res)
        w_mean[j] = res.cycles.omega_mean[-1]
    return delta, w_mean, w


def fluctuation_curve(
    press: Press,
    motor: MotorLine,
    flywheels,
    method: str = "adaptive",
    dt: float = DT_PAPER,
    tol: float = 1e-10,
    max_cycles: int = 40,
    rtol: float = 1e-10,
    atol: float = 1e-10,
    integrator: str = "DOP853",
    model: str = "exact",
) -> tuple[Array, Array]:
    """Steady speed fluctuation and mean speed for each flywheel inertia.

    One batched periodic-steady-state solve: trajectory ``j`` runs the press
    with ``press.masses.flywheel`` replaced by ``flywheels[j]`` [kg m^2].
    Returns ``(delta, omega_mean)``, arrays like ``flywheels``; a drive that
    stalls has ``delta = inf`` and ``omega_mean = 0``.
    """
    J = np.asarray(flywheels, dtype=float)
    if J.ndim != 1 or J.size == 0 or not np.all(np.isfinite(J)) or np.any(J < 0):
        raise ModelError(
            f"flywheels must be a 1-D array of inertias >= 0 kg m^2, got {flywheels!r}"
        )
    dt = _check_common(dt, method, rtol, atol, integrator)
    w_op = operating_speed(press, motor)
    base = press.with_flywheel(0.0)
    drive = _Drive(base, motor, model)
    delta, w_mean, _ = _steady_batch(
        drive,
        J,
        w_op,
        method,
        dt,
        _stall_speed(motor, None, None),
        integrator,
        rtol,
        atol,
        _positive("tol", tol),
        max_cycles,
        model,
    )
    return delta, w_mean


def flywheel_for_fluctuation(
    press: Press,
    motor: MotorLine,
    delta_max: float,
    method: str = "adaptive",
    dt: float = DT_PAPER,
    tol: float = 1e-6,
    max_iter: int = 12,
    periodic_tol: float = 1e-10,
    max_cycles: int = 40,
    rtol: float = 1e-10,
    atol: float = 1e-10,
    integrator: str = "DOP853",
    model: str = "exact",
) -> FlywheelSizing:
    """Flywheel inertia so that the steady speed fluctuation is ``delta_max``.

    The classical estimate ``J = dE_max / (delta_max w_mean^2)`` less the rest
    of the drive's inertia, and the exact answer: secant steps on
    ``1 / delta(J_f)`` (nearly affine in the flywheel inertia ``J_f``) from the
    classical estimate, each ``delta`` from the simulated periodic steady state
    with ``press.masses.with_(flywheel=J_f)``, until ``|delta / delta_max - 1| <=
    tol``. ``press.masses.flywheel`` is replaced, not added to.
    """
    d = _positive("delta_max", delta_max)
    if d >= 1:
        raise ModelError(f"delta_max must be in (0, 1), got {delta_max!r}")
    dt = _check_common(dt, method, rtol, atol, integrator)
    w_op = operating_speed(press, motor)
    E = press.with_(omega=w_op).energy()
    dE = float(E.flywheel_energy)
    th = np.linspace(0.0, TWO_PI, 720, endpoint=False)
    j_links = float(np.mean(press.effective_inertia(th))) - float(press.shaft_inertia)
    rest = j_links + motor.reflected_inertia
    J_total = dE / (d * w_op**2)
    classical = J_total - rest
    base = press.with_flywheel(0.0)
    drive = _Drive(base, motor, model)
    ws = _stall_speed(motor, None, None)
    history: list[tuple[float, float]] = []
    opts = (method, dt, ws, integrator, rtol, atol, periodic_tol, max_cycles, model)

    def deltas(J, w_start):
        out, _, w = _steady_batch(drive, J, w_start, *opts)
        history.extend(zip(np.atleast_1d(J).tolist(), out.tolist(), strict=True))
        return out, w

    J_a = max(classical, 0.05 * J_total)
    J_b = 1.05 * J_a
    (d_a, d_b), w = deltas([J_a, J_b], w_op)
    delta_classical = float(d_a) if classical == J_a else float(deltas(classical, w[0])[0][0])
    status, message = SimulationStatus.NOT_PERIODIC, f"not converged in {max_iter} steps"
    for _ in range(max_iter):
        g_a, g_b = 1.0 / d_a - 1.0 / d, 1.0 / d_b - 1.0 / d
        if g_b == g_a:
            break
        J_c = J_b - g_b * (J_b - J_a) / (g_b - g_a)
        if J_c <= 0:
            J_c = 0.5 * min(J_a, J_b)
        d_c, w = deltas(J_c, w[-1])
        J_a, d_a, J_b, d_b = J_b, d_b, J_c, float(d_c[0])
        if abs(d_b / d - 1.0) <= tol:
            status, message = SimulationStatus.SUCCESS, "ok"
            break
    return FlywheelSizing(
        delta_max=d,
        omega_mean=w_op,
        energy_fluctuation=dE,
        rest_inertia=rest,
        classical=float(classical),
        exact=float(J_b),
        delta_classical=delta_classical,
        status=status,
        message=message,
        history=tuple(history),
    )
