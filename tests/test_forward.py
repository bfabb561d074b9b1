"""Forward dynamics of the press drive (pressopt.model.forward).

References: the equation of motion is checked against its own invariants (energy
conservation in a free run, the work balance with a motor), two independent
integrators (time-domain RK4 at the study's 1e-4 s, scipy DOP853 in the angle
domain), and the classical flywheel formula J = dE_max / (delta w^2) (e.g.
Shigley's Mechanical Engineering Design, sec. 16-12), which the simulation must
approach as delta -> 0.

Measured here (kept as the tolerances' reasons): frictionless, RK4 vs DOP853
(rtol 1e-12) over the blanking stroke differ by 3e-9 in speed and 4e-10 in
angle; the study's plain RK4 (no stepping onto kinks) by 4e-7; with friction
2e-7 in speed. The classical flywheel is 0.2 % below the simulated one at
delta = 0.02.
"""

import numpy as np
import pytest
from helpers import BLANK, DRAW, FRICTION, MASSES

from pressopt.errors import ModelError
from pressopt.model.dynamics import Friction, Masses
from pressopt.model.forward import (
    MotorLine,
    SimulationStatus,
    fluctuation_curve,
    flywheel_for_fluctuation,
    operating_speed,
    simulate,
    speed_fluctuation,
    steady_state,
)
from pressopt.model.loads import BlankingLoad
from pressopt.model.press import Press, Station

OMEGA = 250 * np.pi / 30  # the study's 250 rpm
# a high-slip press motor (NEMA design D-like, 8 % slip) geared 1:1 for simplicity
MOTOR = MotorLine.from_rating(rated_torque=40.0, rated_speed=OMEGA, synchronous_speed=OMEGA / 0.92)
# the window of the tests in time: from theta = 2.3 rad, over station 1's BDC (2.46 rad,
# where the draw ends and Coulomb friction jumps) and station 0's blanking (2.50-2.58 rad)
THETA0 = 2.3


NO_FRICTION = Friction()


def two_station(friction=NO_FRICTION, **kw):
    args = (
        dict(
            r=0.05,
            l=0.2,
            e=0.006,
            omega=OMEGA,
            phi=np.radians(40),
            stations=[Station(BLANK, 0), Station(DRAW, 1)],
            masses=MASSES,
            friction=friction,
        )
        | kw
    )
    return Press(**args)


def one_station(**kw):
    args = (
        dict(r=0.05, l=0.2, e=0.006, omega=OMEGA, stations=[Station(BLANK, 0)], masses=MASSES) | kw
    )
    return Press(**args)


def rel(a, b, scale):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / scale)


def balance(res):
    """Motor work - (change of energy + process work + friction work), relative to the
    largest of the balanced terms."""
    dE = res.energy - res.energy[0]
    gap = res.motor_work - dE - res.process_work - res.friction_work
    scale = max(np.max(np.abs(x)) for x in (res.motor_work, dE, res.process_work))
    return float(np.max(np.abs(gap)) / scale)


# ----------------------------------------------------------------------------- motor line
def test_motor_line_from_rating():
    ws, wr, tr = 157.08, 150.0, 60.0
    m = MotorLine.from_rating(tr, wr, ws)
    assert float(m.torque(wr)) == pytest.approx(tr, rel=1e-14)
    assert float(m.torque(ws)) == 0.0
    assert m.stall_torque == pytest.approx(tr * ws / (ws - wr), rel=1e-14)
    assert float(m.torque(1.01 * ws)) < 0  # above synchronous speed it brakes
    p = MotorLine.from_power(tr * wr, wr, ws)
    assert p.stall_torque == pytest.approx(m.stall_torque, rel=1e-14)
    # a belt of ratio 5.8 and efficiency 0.95, rotor inertia seen at the crank
    g = MotorLine.from_rating(tr, wr, ws, ratio=5.8, efficiency=0.95, rotor_inertia=0.02)
    w = np.array([20.0, 25.0, 26.9, 27.5])
    assert np.allclose(g.speed_at(g.torque(w)), w, rtol=1e-13)
    assert float(g.torque(wr / 5.8)) == pytest.approx(5.8 * 0.95 * tr, rel=1e-13)
    assert float(g.torque(1.01 * ws / 5.8)) == pytest.approx(
        5.8 * float(m.torque(1.01 * ws)) / 0.95, rel=1e-12
    )
    assert g.reflected_inertia == pytest.approx(5.8**2 * 0.02)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(no_load_speed=-1.0, stall_torque=10.0), "no_load_speed"),
        (dict(no_load_speed=np.nan, stall_torque=10.0), "no_load_speed"),
        (dict(no_load_speed=100.0, stall_torque=0.0), "stall_torque"),
        (dict(no_load_speed=100.0, stall_torque=10.0, efficiency=1.2), "efficiency"),
        (dict(no_load_speed=100.0, stall_torque=10.0, ratio=0.0), "ratio"),
        (dict(no_load_speed=100.0, stall_torque=10.0, rotor_inertia=-1.0), "rotor_inertia"),
    ],
)
def test_motor_line_rejects_bad_parameters(kw, match):
    with pytest.raises(ModelError, match=match):
        MotorLine(**kw)


def test_motor_rating_needs_slip():
    with pytest.raises(ModelError, match="rated_speed .* below the synchronous speed"):
        MotorLine.from_rating(40.0, 30.0, 28.0)


# ----------------------------------------------------------------------------- integrators
@pytest.fixture(scope="module")
def frictionless_runs():
    p = two_station()
    kw = dict(t_end=0.04, theta0=THETA0, omega0=26.5)
    return dict(
        rk4=simulate(p, MOTOR, **kw),
        plain=simulate(p, MOTOR, kinks=False, **kw),
        adaptive=simulate(p, MOTOR, method="adaptive", rtol=1e-12, atol=1e-12, **kw),
        spline=simulate(p, MOTOR, model="spline", **kw),
    )


@pytest.fixture(scope="module")
def friction_runs():
    p = two_station(friction=FRICTION)
    kw = dict(t_end=0.008, theta0=2.44, omega0=26.5)
    return dict(
        rk4=simulate(p, MOTOR, **kw),
        adaptive=simulate(p, MOTOR, method="adaptive", rtol=1e-10, atol=1e-10, **kw),
    )


@pytest.mark.slow
def test_rk4_and_adaptive_agree_without_friction(frictionless_runs):
    rk, ad, plain = (frictionless_runs[k] for k in ("rk4", "adaptive", "plain"))
    assert rk.success and ad.success
    np.testing.assert_allclose(rk.t, ad.t, rtol=0, atol=1e-15)  # both sampled at t0 + k dt
    assert rk.theta[-1] - rk.theta[0] > 1.0  # the window holds both loads
    assert np.ptp(rk.omega) / rk.omega.mean() > 0.01  # and a real speed swing
    w = ad.omega.mean()
    angle = ad.theta[-1] - ad.theta[0]
    assert rel(rk.omega, ad.omega, w) < 1e-8  # measured 3e-9
    assert rel(rk.theta, ad.theta, angle) < 5e-9  # measured 1.3e-9 of the angle swept
    assert rel(rk.theta_ddot, ad.theta_ddot, np.ptp(ad.theta_ddot)) < 1e-6
    # the study's plain fixed-step RK4 loses its order at the load knots: still ~1e-6
    assert 1e-8 < rel(plain.omega, ad.omega, w) < 1e-6  # measured 4e-7


@pytest.mark.slow
def test_rk4_and_adaptive_agree_with_friction(friction_runs):
    rk, ad = friction_runs["rk4"], friction_runs["adaptive"]
    assert rk.success and ad.success
    assert rk.friction_work[-1] > 0
    w = ad.omega.mean()
    assert rel(rk.omega, ad.omega, w) < 1e-6  # measured 2e-7
    assert rel(rk.theta, ad.theta, ad.theta[-1] - ad.theta[0]) < 1e-6  # measured 2e-7


@pytest.mark.slow
def test_spline_model_agrees_with_exact(frictionless_runs):
    ex, sp = frictionless_runs["rk4"], frictionless_runs["spline"]
    assert sp.nfev == 4 * sp.steps + 2  # two grid evaluations build the cache
    assert rel(sp.omega, ex.omega, ex.omega.mean()) < 1e-6
    with pytest.raises(ModelError, match="only without friction"):
        simulate(two_station(friction=FRICTION), MOTOR, t_end=0.01, model="spline")


# ----------------------------------------------------------------------------- energy
@pytest.mark.parametrize("method, tol", [("rk4", 1e-12), ("adaptive", 1e-10)])
def test_free_run_conserves_energy(method, tol):
    """No friction, no load, no motor: J(theta) theta_dot^2 / 2 + V is constant."""
    p = two_station(stations=[Station(None, 0), Station(None, 1)])
    res = simulate(
        p, None, t_end=0.05, theta0=0.3, omega0=OMEGA, method=method, rtol=1e-12, atol=1e-12
    )
    assert res.success
    assert np.ptp(res.omega) / res.omega.mean() > 0.03  # J(theta) and gravity swing the speed
    assert np.all(res.motor_work == 0) and np.all(res.process_work == 0)
    drift = np.max(np.abs(res.energy - res.energy[0])) / res.energy[0]
    assert drift < tol  # measured 4e-15 (rk4), 2e-12 (adaptive)


@pytest.mark.slow
@pytest.mark.parametrize(
    "runs, key, tol",
    [
        ("frictionless_runs", "rk4", 1e-8),
        ("frictionless_runs", "adaptive", 1e-8),
        ("friction_runs", "rk4", 1e-8),
        ("friction_runs", "adaptive", 1e-8),
    ],
)
def test_motor_work_is_energy_plus_process_plus_friction(runs, key, tol, request):
    res = request.getfixturevalue(runs)[key]
    assert res.process_work[-1] > 0.5 * BLANK.work  # the blanking happened in the window
    assert balance(res) < tol  # measured 3e-9 (rk4), 6e-9 (adaptive, dense output)


@pytest.mark.slow
def test_motor_torque_follows_the_line(frictionless_runs):
    res = frictionless_runs["rk4"]
    np.testing.assert_allclose(res.motor_torque, MOTOR.torque(res.omega), rtol=1e-14)


# ----------------------------------------------------------------------------- steady state
def matched_motor(p):
    """A motor rated at 1.2 x the press's mean torque at 250 rpm, 8 % slip."""
    return MotorLine.from_rating(1.2 * float(p.energy().mean_torque), OMEGA, OMEGA / 0.92)


@pytest.mark.slow
def test_steady_state_shooting_matches_revolution_after_revolution():
    p = one_station()
    shot = steady_state(p, MOTOR, method="adaptive", tol=1e-10)
    assert shot.success and shot.periodic_residual <= 1e-10  # measured 2e-15
    assert shot.iterations <= 5
    plain = steady_state(p, MOTOR, method="adaptive", shooting=False, tol=1e-10, max_cycles=30)
    assert plain.success and plain.iterations > shot.iterations
    # the change per revolution is below 1e-10; its error is change / (1 - rho), with
    # rho = exp(-k T / J) ~ 0.07 for this motor line
    assert speed_fluctuation(plain) == pytest.approx(speed_fluctuation(shot), rel=1e-8)
    assert plain.cycles.omega_mean[-1] == pytest.approx(shot.cycles.omega_mean[-1], rel=1e-10)
    # over one steady cycle the motor work is the process work (no friction)
    cyc = shot.cycles
    assert cyc.motor_work[-1] == pytest.approx(cyc.process_work[-1], rel=5e-7)  # measured 5e-8
    assert shot.omega[-1] == pytest.approx(cyc.omega_start[0], rel=1e-10)


@pytest.mark.slow
def test_steady_state_rk4_spline_matches_adaptive_exact():
    p = one_station()
    m = matched_motor(p)
    exact = steady_state(p, m, method="adaptive", rtol=1e-12, atol=1e-12)
    rk4 = steady_state(p, m, model="spline")
    for r in (exact, rk4):
        assert r.success and r.cycles.count == 1
    assert speed_fluctuation(rk4) == pytest.approx(speed_fluctuation(exact), rel=1e-5)
    assert rk4.cycles.omega_mean[0] == pytest.approx(exact.cycles.omega_mean[0], rel=1e-6)


def test_operating_speed_is_where_the_motor_meets_the_mean_torque():
    p = two_station(friction=FRICTION)
    w = operating_speed(p, MOTOR)
    assert float(MOTOR.torque(w)) == pytest.approx(
        float(p.with_(omega=w).energy().mean_torque), rel=1e-10
    )
    assert w < MOTOR.crank_no_load_speed


# ----------------------------------------------------------------------------- flywheel
def classical(p, m, delta):
    w_op = operating_speed(p, m)
    dE = float(p.with_(omega=w_op).energy().flywheel_energy)
    rest = p.effective_inertia(np.linspace(0, 2 * np.pi, 720, endpoint=False)).mean()
    return dE / (delta * w_op**2) - (rest - p.masses.flywheel), w_op, dE


@pytest.mark.slow
def test_large_flywheel_limit():
    """delta -> 0 like 1/J, the mean speed tends to the operating speed, and the
    classical estimate becomes exact: its error falls like delta (measured 0.9 %
    at delta = 0.08 to 0.06 % at 0.005), the mean speed's like delta^2."""
    p = one_station()
    m = matched_motor(p)
    targets = np.array([0.08, 0.02, 0.005])
    J, w_op, dE = classical(p, m, targets)
    delta, w_mean = fluctuation_curve(p, m, J)
    err = delta / targets - 1
    assert np.all(err > 0) and np.all(np.diff(err) < 0)
    np.testing.assert_allclose(err[1:] / err[:-1], 0.25, rtol=0.05)  # ~ delta
    assert err[-1] < 1e-3
    gap = 1 - w_mean / w_op
    assert np.all(gap > 0)
    np.testing.assert_allclose(gap[1:] / gap[:-1], 1 / 16, rtol=0.05)  # ~ delta^2
    # delta * J_total -> dE / w^2
    total = J + p.effective_inertia(np.linspace(0, 2 * np.pi, 90)).mean() - p.masses.flywheel
    assert delta[-1] * total[-1] == pytest.approx(dE / w_op**2, rel=1e-3)


@pytest.mark.slow
def test_flywheel_sizing_classical_and_simulated_agree():
    p = one_station()
    m = matched_motor(p)
    s = flywheel_for_fluctuation(p, m, 0.02)
    assert s.success
    assert s.classical == pytest.approx(classical(p, m, 0.02)[0], rel=1e-12)
    assert -0.01 < s.relative_difference < 0  # measured -0.22 %: the motor line helps
    assert s.delta_classical == pytest.approx(0.02, rel=0.01)
    assert len(s.history) <= 5
    # the simulated answer, checked with the flywheel in the press's own masses
    check = steady_state(p.with_(masses=p.masses.with_(flywheel=s.exact)), m, method="adaptive")
    assert speed_fluctuation(check) == pytest.approx(0.02, rel=1e-5)


# ----------------------------------------------------------------------------- stalls, input
def test_motor_too_weak_for_the_mean_torque():
    p = two_station(friction=FRICTION)
    weak = MotorLine(no_load_speed=OMEGA / 0.92, stall_torque=5.0)
    res = steady_state(p, weak)
    assert res.status is SimulationStatus.STALLED and not res.success
    assert "cannot drive the press" in res.message
    with pytest.raises(ModelError, match="no complete revolution"):
        speed_fluctuation(res)
    with pytest.raises(ModelError, match="cannot drive the press"):
        operating_speed(p, weak)


@pytest.mark.parametrize("method", ["rk4", "adaptive"])
def test_press_that_stalls_in_the_stroke(method):
    """Enough mean torque, but no flywheel and a heavy blank: the crank stops in the stroke."""
    heavy = BlankingLoad(400e3, 0.004, 0.012)
    p = one_station(stations=[Station(heavy, 0)], masses=MASSES.with_(flywheel=0.0))
    motor = MotorLine.from_rating(1.5 * heavy.work / (2 * np.pi), OMEGA, OMEGA / 0.92)
    res = simulate(p, motor, t_end=0.1, theta0=2.3, omega0=OMEGA, method=method)
    assert res.status is SimulationStatus.STALLED
    assert "stalled" in res.message and "cannot drive the press" in res.message
    assert res.t[-1] < 0.1
    for x in (res.t, res.theta, res.omega, res.theta_ddot, res.energy, res.motor_work):
        assert np.all(np.isfinite(x))
    assert res.omega[-1] < 0.1 * OMEGA


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(t_end=0.01, dt=0.0), "dt must be a finite number > 0"),
        (dict(t_end=0.01, dt=-1e-4), "dt must be a finite number > 0"),
        (dict(t_end=0.01, dt=np.nan), "dt must be a finite number > 0"),
        (dict(), "exactly one of t_end"),
        (dict(t_end=0.01, n_cycles=1), "exactly one of t_end"),
        (dict(n_cycles=0), "n_cycles"),
        (dict(t_end=-1.0), "t_end"),
        (dict(t_end=0.01, method="euler"), "method"),
        (dict(t_end=0.01, method="adaptive", integrator="Euler"), "integrator"),
        (dict(t_end=0.01, omega0=-3.0), "omega0"),
        (dict(t_end=0.01, omega0=0.5), "stall speed"),
        (dict(t_end=0.01, rtol=0.0), "rtol"),
        (dict(t_end=0.01, model="table"), "model"),
    ],
)
def test_simulate_rejects_bad_input(kw, match):
    with pytest.raises(ModelError, match=match):
        simulate(one_station(), MOTOR, **kw)


def test_other_bad_input():
    with pytest.raises(ModelError, match="one design at a time"):
        simulate(one_station(r=np.array([0.05, 0.04])), MOTOR, t_end=0.01)
    with pytest.raises(ModelError, match="MotorLine"):
        simulate(one_station(), 40.0, t_end=0.01)
    for d in (0.0, 1.5, np.nan):
        with pytest.raises(ModelError, match="delta_max"):
            flywheel_for_fluctuation(one_station(), MOTOR, d)
    with pytest.raises(ModelError, match="flywheels"):
        fluctuation_curve(one_station(), MOTOR, [-1.0, 2.0])
    with pytest.raises(ModelError, match="needs a motor"):
        steady_state(one_station(), None)


def test_a_start_on_a_kink_sees_the_right_side():
    """Starting exactly at station 1's BDC, where the draw ends and the friction torque
    jumps by ~10 N m: the first stage must use the right side of the jump (else RK4 is off
    by h/6 x the jump, 4e-6 here)."""
    p = two_station(friction=FRICTION)
    b = float(p.geometry.theta_bdc - p.phi)  # station 1 at BDC
    kw = dict(t_end=0.0015, theta0=b, omega0=26.5)
    rk = simulate(p, MOTOR, **kw)
    ad = simulate(p, MOTOR, method="adaptive", **kw)
    assert rel(rk.omega, ad.omega, ad.omega.mean()) < 1e-8


@pytest.mark.slow
def test_cycle_statistics_of_a_run():
    p = one_station()
    res = simulate(p, matched_motor(p), n_cycles=2, model="spline")
    cyc = res.cycles
    assert res.success and cyc.count == 2
    assert res.theta[-1] >= 4 * np.pi > res.theta[-2]
    assert cyc.t_start[0] == 0.0 and cyc.t_start[1] == pytest.approx(cyc.duration[0], rel=1e-14)
    assert res.t[-1] - dt_sum(cyc) < 1e-4
    # extremes refined between samples bound the samples of each cycle
    for k in range(2):
        inside = (res.t >= cyc.t_start[k]) & (res.t <= cyc.t_start[k] + cyc.duration[k])
        assert cyc.omega_max[k] >= res.omega[inside].max()
        assert cyc.omega_min[k] <= res.omega[inside].min()
        # ... by less than a step's worth of acceleration (measured 6e-5 rad/s at the
        # blanking contact, where theta_ddot turns from + to - within a step)
        assert cyc.omega_max[k] - res.omega[inside].max() < 1e-4 * np.abs(res.theta_ddot).max()
    np.testing.assert_allclose(cyc.omega_mean, 2 * np.pi / cyc.duration, rtol=1e-15)
    assert speed_fluctuation(res) == cyc.delta[-1]


def dt_sum(cyc):
    return float(cyc.t_start[-1] + cyc.duration[-1])


@pytest.mark.parametrize("method", ["rk4", "adaptive"])
@pytest.mark.parametrize("max_time", [1.0, 3.0])
def test_a_run_to_t_end_reaches_it_or_says_why_not(method, max_time):
    """Issue 15, item 6: a light drive that spins up from omega0 = 1 rad/s to ~30 rad/s.
    The adaptive integrator bounded the angle by 2 max_time omega0 and ended there with
    "success" (t = 0.097 s for max_time = 1, 0.23 s for max_time = 3)."""
    p = Press(
        r=0.05,
        l=0.2,
        e=0.006,
        omega=26.2,
        masses=Masses(crank=2.0, rod=1.5, slide=5.0, flywheel=0.05),
    )
    res = simulate(
        p,
        MotorLine(30, 50),
        method=method,
        t_end=2.0,
        omega0=1.0,
        max_time=max_time,
        stall_speed=0.5,
        model="spline",
        dt=1e-3,
    )
    if max_time < 2.0:
        assert res.status is SimulationStatus.NOT_PERIODIC and not res.success
        assert "max_time" in res.message or "max_steps" in res.message
        assert res.t[-1] == pytest.approx(max_time, rel=1e-12)
    else:
        assert res.success
        assert res.t[-1] == pytest.approx(2.0, rel=1e-12)
    assert res.omega[-1] > 25.0 and res.cycles.count >= 4
