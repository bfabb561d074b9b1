"""Servo drive: motor and gear, the crank-speed profile, the cycle's measures (MODEL.md,
"Servo drive").

References: the constant-speed press (a constant profile must reproduce Press's torque
and energies), the energy balance over a periodic cycle (kinetic and potential energy
return), the time integral t(theta) against an independent quadrature (scipy.quad),
finite differences of the exact complex-step derivatives, and the lower bound on the
peak motor torque, net work / (2 pi i), that no profile can beat without friction.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import central_difference
from scipy.integrate import quad

from pressopt.errors import ModelError
from pressopt.model.dynamics import Friction, Masses
from pressopt.model.loads import BlankingLoad, DrawingLoad
from pressopt.model.press import Press, Station
from pressopt.model.servo import (
    ServoMotor,
    SpeedProfile,
    cam_table,
    contact_speed,
    dwell_time,
    event_knots,
    feed_time,
    kink_angles,
    motor_torque_at,
    servo_cycle,
)

RPM = np.pi / 30
# the paper study's press (studies/paper.toml)
MASSES = Masses(
    crank=2.5,
    rod=1.8,
    slide=12.0,
    flywheel=0.35,
    crank_ref_length=0.050,
    rod_ref_length=0.200,
    rod_exponent=2.0,
)
FRICTION = Friction(
    main_bearing=0.02,
    crank_pin=0.03,
    wrist_pin=0.03,
    guide=0.05,
    main_bearing_radius=0.025,
    crank_pin_radius=0.018,
    wrist_pin_radius=0.012,
)
STATIONS = (
    Station(BlankingLoad(8e3, 0.0015, 0.004), 0, "pierce"),
    Station(BlankingLoad(12e3, 0.0015, 0.004, reverse=0.1), 1, "blank"),
    Station(DrawingLoad(2.5e3, 0.012), 2, "form"),
)


def paper(**kw) -> Press:
    args = dict(
        r=0.050,
        l=0.200,
        e=0.006,
        omega=250 * RPM,
        phi=np.radians(5.0),
        stations=STATIONS,
        masses=MASSES,
        friction=FRICTION,
    )
    args.update(kw)
    return Press(**args)


def wavy(profile: SpeedProfile, mean=250 * RPM, amp=0.25):
    """Knot values of a smooth non-constant profile."""
    k = profile.knots
    return profile.values_of(mean * np.exp(amp * np.sin(k + 0.3) + 0.5 * amp * np.cos(2 * k)))


@pytest.fixture(scope="module")
def press():
    return paper()


@pytest.fixture(scope="module", params=["square", "log"])
def profile(press, request):
    return SpeedProfile(event_knots(press, 24, heights=[0.015]), form=request.param)


MOTOR = ServoMotor(ratio=8.0, rotor_inertia=0.012, shaft_inertia=0.05)


# ----- motor -------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kw, match",
    [
        ({"ratio": 0.0}, "gear ratio"),
        ({"ratio": np.nan}, "gear ratio"),
        ({"ratio": 5.0, "rotor_inertia": -1.0}, "rotor inertia"),
        ({"ratio": 5.0, "efficiency": 1.2}, "efficiency"),
        ({"ratio": 5.0, "regen_efficiency": 0.0}, "regen efficiency"),
        ({"ratio": 5.0, "peak_torque": -3.0}, "peak torque"),
        ({"ratio": 5.0, "envelope": ([0, 100], [10])}, "two columns"),
        ({"ratio": 5.0, "envelope": ([10, 100], [10, 8])}, "start at 0"),
    ],
)
def test_motor_rejects_bad_parameters(kw, match):
    with pytest.raises(ModelError, match=match):
        ServoMotor(**kw)


def test_motor_torque_divides_by_the_efficiency_when_motoring_only():
    m = ServoMotor(
        ratio=4.0, rotor_inertia=0.01, shaft_inertia=0.2, efficiency=0.9, regen_efficiency=0.8
    )
    T, wd, wdd = np.array([100.0, -100.0]), np.array([20.0, 20.0]), np.array([5.0, 5.0])
    Tc = T + 0.2 * 5.0
    want = np.array([Tc[0] / 4 / 0.9, Tc[1] / 4 * 0.8]) + 0.01 * 4 * 5.0
    np.testing.assert_allclose(m.torque(T, wd, wdd), want, rtol=1e-15)


def test_envelope_interpolates_linearly_and_is_complex_step_exact():
    m = ServoMotor(ratio=4.0, envelope=([0.0, 200.0, 400.0], [30.0, 30.0, 10.0]))
    np.testing.assert_allclose(
        m.envelope_torque(np.array([100.0, 300.0, 500.0, -300.0])), [30.0, 20.0, 10.0, 20.0]
    )
    assert np.imag(m.envelope_torque(300.0 + 1e-30j)) / 1e-30 == pytest.approx(-0.1)


# ----- profile -----------------------------------------------------------------------
def test_profile_rejects_bad_knots():
    with pytest.raises(ModelError, match="increasing"):
        SpeedProfile([0.0, 1.0, 1.0, 2.0])
    with pytest.raises(ModelError, match="one turn"):
        SpeedProfile([0.0, 1.0, 2 * np.pi])
    with pytest.raises(ModelError, match="unknown form"):
        SpeedProfile([0.0, 1.0, 2.0], form="cubic")


def test_a_profile_that_reverses_the_crank_is_refused():
    prof = SpeedProfile(np.radians([0.0, 10.0, 20.0, 180.0]))
    with pytest.raises(ModelError, match="crank speed must stay > 0"):
        prof.values_of([10.0, 10.0, 0.0, 10.0])
    # speed^2 knots all positive, the spline between them dips below zero
    u = np.array([400.0, 400.0, 1.0, 400.0])
    with pytest.raises(ModelError, match="reaches zero between the knots.*would reverse"):
        prof.motion(np.linspace(0, 2 * np.pi, 361), u)
    with pytest.raises(ModelError, match="would reverse"):
        prof.cycle_time(u)


def test_profile_interpolates_its_knot_values_periodically(profile):
    y = wavy(profile)
    np.testing.assert_allclose(profile.log_speed(profile.knots, y, 0)[0], y, rtol=1e-13)
    th = np.linspace(0.0, 1.0, 7)
    for k in range(3):
        a, b = profile.log_speed(th, y, 2)[k], profile.log_speed(th + 2 * np.pi, y, 2)[k]
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_profile_derivatives_match_finite_differences(profile):
    y = wavy(profile)
    th = np.linspace(0.1, 6.0, 13)  # away from knots: the third derivative jumps there
    d = profile.log_speed(th, y, 2)
    f = lambda t: profile.log_speed(t, y, 0)[0]  # noqa: E731
    np.testing.assert_allclose(central_difference(f, th, 1e-3), d[1], rtol=1e-7, atol=1e-9)
    wd, wdd = profile.motion(th, y)
    speed = lambda t: profile.motion(t, y)[0]  # noqa: E731
    # theta_ddot = d theta_dot / dt = theta_dot d theta_dot / d theta
    np.testing.assert_allclose(wd * central_difference(speed, th, 1e-3), wdd, rtol=1e-7)


def test_time_is_the_integral_of_dtheta_over_theta_dot(profile):
    y = wavy(profile)
    inv = lambda t: 1.0 / profile.motion(np.array([t]), y)[0][0]  # noqa: E731
    th = np.array([0.3, 2.0, 4.5, 2 * np.pi])
    want = [
        quad(
            inv,
            0.0,
            b,
            points=profile.knots[profile.knots < b],
            limit=200,
            epsabs=1e-14,
            epsrel=1e-13,
        )[0]
        for b in th
    ]
    np.testing.assert_allclose(profile.time(th, y), want, rtol=1e-12)
    assert profile.cycle_time(y) == pytest.approx(want[-1], rel=1e-13)
    t = np.linspace(0.0, float(profile.cycle_time(y)), 9)
    np.testing.assert_allclose(profile.time(profile.angle_at(t, y), y), t, atol=1e-14)


def test_cam_table_steps_evenly_and_closes_on_the_period(profile):
    y = wavy(profile)
    tab = cam_table(profile, y, ratio=8.0, step=1e-3)
    dt = np.diff(tab["time"])
    np.testing.assert_allclose(dt, dt[0], rtol=1e-12)
    assert dt[0] <= 1e-3
    assert tab["time"][-1] == pytest.approx(float(profile.cycle_time(y)), rel=1e-14)
    assert tab["crank_angle"][0] == pytest.approx(0.0, abs=1e-13)
    assert tab["crank_angle"][-1] == pytest.approx(2 * np.pi, rel=1e-13)
    np.testing.assert_allclose(tab["motor_angle"], 8.0 * tab["crank_angle"])
    # the angle column integrates the speed column (trapezoid, error O(dt^2))
    cum = np.concatenate(
        [[0.0], np.cumsum(0.5 * (tab["crank_speed"][1:] + tab["crank_speed"][:-1]) * dt)]
    )
    np.testing.assert_allclose(cum, tab["crank_angle"], atol=2e-4)
    with pytest.raises(ModelError, match="time step"):
        cam_table(profile, y, 8.0, step=-1.0)


def test_event_knots_hold_the_load_windows(press):
    k = event_knots(press, 32, heights=[0.015])
    assert k.size == 32 and np.all(np.diff(k) > 0) and 0 <= k[0] and k[-1] < 2 * np.pi
    # a knot at every station's contact and at its load's end (break-through + reverse)
    for st in press.stations:
        ang = press.downstroke_angle(np.array(st.load.knots[1:-1])) - st.index * press.phi
        gap = np.min(np.abs(np.mod(ang[:, None] - k[None, :] + np.pi, 2 * np.pi) - np.pi), axis=1)
        assert gap.min() < 1e-9


# ----- the cycle ---------------------------------------------------------------------
def test_constant_profile_reproduces_the_constant_speed_press(press, profile):
    om = 250 * RPM
    y = profile.values_of(om)
    motor = ServoMotor(ratio=1.0)
    cyc = servo_cycle(press, motor, profile, y)
    np.testing.assert_allclose(cyc.theta_dot, om, rtol=1e-15)
    np.testing.assert_allclose(cyc.theta_ddot, 0.0, atol=1e-9)
    # pointwise the same model: the same torque at the same angles
    np.testing.assert_allclose(
        cyc.motor_torque, press.response(cyc.nodes).torque, rtol=1e-13, atol=1e-12
    )
    e = press.energy()
    assert cyc.cycle_time == pytest.approx(2 * np.pi / om, rel=1e-14)
    assert cyc.strokes_per_minute == pytest.approx(250.0, rel=1e-14)
    # the integrals to the quadrature accuracy of both (panels differ: profile knots)
    assert cyc.net_energy == pytest.approx(e.input_work, rel=1e-7)
    assert cyc.drawn_energy == pytest.approx(e.motor_work, rel=1e-7)
    assert cyc.friction_work == pytest.approx(e.friction_work, rel=1e-6)
    nodes, w = press.cycle_nodes()
    rms = np.sqrt(np.sum(w * press.response(nodes).torque ** 2) / (2 * np.pi))
    assert cyc.rms_torque == pytest.approx(rms, rel=1e-7)


def test_geared_constant_profile_scales_the_torque_by_the_ratio(press, profile):
    y = profile.values_of(200 * RPM)
    a = servo_cycle(press, ServoMotor(ratio=1.0), profile, y)
    b = servo_cycle(press, ServoMotor(ratio=7.0, rotor_inertia=0.3), profile, y)
    np.testing.assert_allclose(b.motor_torque, a.motor_torque / 7.0, rtol=1e-12, atol=1e-12)
    assert b.net_energy == pytest.approx(a.net_energy, rel=1e-12)


@pytest.mark.parametrize("friction", [Friction(), FRICTION])
def test_energy_balance_over_a_periodic_profile(profile, friction):
    """Motor energy with full regeneration = process work + friction work: the kinetic
    energy of links, rotor and shaft and the potential energy return over the cycle."""
    p = paper(friction=friction)
    y = wavy(profile, amp=0.3)
    cyc = servo_cycle(p, MOTOR, profile, y)
    process = sum(st.load.work for st in p.stations)
    assert cyc.process_work == pytest.approx(process, rel=1e-9)
    assert cyc.net_energy == pytest.approx(process + cyc.friction_work, rel=1e-8)
    assert cyc.crank_work == pytest.approx(process + cyc.friction_work, rel=1e-8)
    if friction.is_zero:
        assert cyc.friction_work == 0.0
    else:
        assert cyc.friction_work > 1.0
    # the profile genuinely varies: the inertia torques are large
    assert np.ptp(cyc.theta_dot) > 10.0
    assert np.max(np.abs(MOTOR.reflected_inertia * cyc.theta_ddot)) > 50.0


def test_drawn_energy_counts_the_motoring_part_only(press, profile):
    y = wavy(profile, amp=0.3)
    cyc = servo_cycle(press, MOTOR, profile, y)
    tm = cyc.motor_torque
    assert cyc.drawn_energy == pytest.approx(
        MOTOR.ratio * np.sum(cyc.weights * np.clip(tm, 0, None)), rel=1e-14
    )
    assert cyc.drawn_energy > cyc.net_energy + 10.0  # braking returns energy


def test_kinks_are_zeros_of_the_torque_and_the_guide_forces(press, profile):
    y = wavy(profile, amp=0.3)
    k = kink_angles(press, MOTOR, profile, y)
    assert k.size >= 4
    tm, wd, wdd, resp = motor_torque_at(press, MOTOR, profile, y, k)
    T = resp.torque + MOTOR.shaft_inertia * wdd
    guide = np.stack([st.guide_force for st in resp.stations])
    small = np.min(np.abs(np.vstack([T, tm, guide])), axis=0)
    # a signal that jumps across zero at a breakpoint (a load ending) gives that breakpoint
    bp = np.real(press.breakpoints())
    at_break = (
        np.min(np.abs(np.mod(k[:, None] - bp[None, :] + np.pi, 2 * np.pi) - np.pi), axis=1) < 1e-9
    )
    assert np.all(small[~at_break] < 1e-9)
    assert np.sum(~at_break) >= 4


def test_quadrature_converges(press, profile):
    y = wavy(profile, amp=0.3)
    a = servo_cycle(press, MOTOR, profile, y, n_gauss=20)
    b = servo_cycle(press, MOTOR, profile, y, n_gauss=40)
    for name in ("rms_torque", "drawn_energy", "net_energy", "friction_work", "cycle_time"):
        assert getattr(a, name) == pytest.approx(getattr(b, name), rel=2e-7), name


def test_measures_gradients_match_finite_differences(profile):
    """Complex step through the whole model (knot values and the crank radius at once)
    against central differences (the kinks found anew for each difference).

    Guide friction only: the Coulomb moments of the pins follow |R|, which passes close to
    zero where a reaction turns, so their integrals converge slowly with the Gauss order
    (also at constant speed, Press.energy) and would blur the comparison.
    """
    press = paper(friction=Friction(guide=0.05))
    y = wavy(profile, amp=0.3)
    kinks = kink_angles(press, MOTOR, profile, y)
    names = ("rms_torque", "drawn_energy", "net_energy", "cycle_time", "friction_work")

    def measures(r, yy, kinks=kinks):
        c = servo_cycle(press.with_(r=r), MOTOR, profile, yy, kinks=kinks)
        return np.stack([np.asarray(getattr(c, n)) for n in names], axis=-1)

    n = profile.size
    pick = [0, 5, 11, 17]  # a few knots
    X = np.zeros((len(pick) + 1, n), complex) + y
    for j, k in enumerate(pick):
        X[j, k] += 1e-30j
    r = np.full(len(pick) + 1, 0.05, complex)
    r[-1] += 1e-30j
    cs = np.imag(measures(r, X)) / 1e-30  # (len(pick) + 1, n_measures)
    for j, k in enumerate(pick):

        def f(h, k=k):  # the kinks found anew for each profile
            return measures(0.05, y + h * np.eye(n)[k], None)

        h = 1e-6
        fdv = (f(h) - f(-h)) / (2 * h)
        # net energy: an integral of large inertia torques that cancel; FD noise ~1e-6 J
        np.testing.assert_allclose(cs[j], fdv, rtol=2e-5, atol=5e-6)
    h = 1e-6
    fdr = (measures(0.05 + h, y, None) - measures(0.05 - h, y, None)) / (2 * h)
    np.testing.assert_allclose(cs[-1], fdr, rtol=2e-5, atol=1e-6)


def test_peak_motor_torque_is_above_the_net_work_bound(profile):
    """Without friction, max |tau_m| >= net work / (2 pi i) for every profile (MODEL.md):
    int tau_m i d theta <= 2 pi i max |tau_m|."""
    p = paper(friction=Friction())
    rng = np.random.default_rng(3)
    for _ in range(5):
        a = 0.12 * rng.standard_normal((2, 4))  # a random smooth profile: four harmonics
        k = profile.knots[:, None] * np.arange(1, 5)
        y = profile.values_of(
            250 * RPM * np.exp(np.sum(a[0] * np.sin(k) + a[1] * np.cos(k), axis=1))
        )
        cyc = servo_cycle(p, MOTOR, profile, y)
        bound = cyc.net_energy / (2 * np.pi * MOTOR.ratio)
        assert bound == pytest.approx(
            sum(st.load.work for st in p.stations) / (2 * np.pi * MOTOR.ratio), rel=1e-6
        )
        assert np.max(np.abs(cyc.motor_torque)) > bound


def test_event_measures_at_constant_speed_follow_the_crank_angles(press, profile):
    """At constant speed every time is its crank angle over the speed (Press's angles)."""
    om = 180 * RPM
    y = profile.values_of(om)
    h = 0.004
    th_c = press.downstroke_angle(h)
    want = press.slide_derivatives(np.array([th_c]), 1)[1][0] * om
    assert contact_speed(press, profile, y, h) == pytest.approx(want, rel=1e-13)
    down, up = press.downstroke_angle(0.002), press.upstroke_angle(0.002)
    assert dwell_time(press, profile, y, 0.002) == pytest.approx((up - down) / om, rel=1e-12)
    assert feed_time(press, profile, y, 0.015) == pytest.approx(
        press.feed_window(0.015) / om, rel=1e-12
    )


def test_event_measures_of_a_varying_profile(press, profile):
    """The time between two crossings is the integral of 1/theta_dot between their angles
    (scipy.quad), and the contact speed scales with the local crank speed; their
    complex-step derivatives match central differences."""
    y = wavy(profile, amp=0.3)
    inv = lambda t: 1.0 / profile.motion(np.array([t]), y)[0][0]  # noqa: E731
    down, up = press.downstroke_angle(0.002), press.upstroke_angle(0.002)
    want = quad(inv, down, up, limit=200, epsabs=1e-14, epsrel=1e-13)[0]
    assert dwell_time(press, profile, y, 0.002) == pytest.approx(want, rel=1e-11)
    wd = profile.motion(np.array([press.downstroke_angle(0.004)]), y)[0][0]
    assert contact_speed(press, profile, y, 0.004) == pytest.approx(
        contact_speed(press, profile, profile.values_of(wd), 0.004), rel=1e-13
    )

    def measures(r, yy):
        p = press.with_(r=r)
        return np.stack(
            [
                contact_speed(p, profile, yy, 0.004),
                dwell_time(p, profile, yy, 0.002),
                feed_time(p, profile, yy, 0.015),
            ],
            axis=-1,
        )

    cs_r = np.imag(measures(0.05 + 1e-30j, y)) / 1e-30
    h = 1e-6
    np.testing.assert_allclose(
        cs_r, (measures(0.05 + h, y) - measures(0.05 - h, y)) / (2 * h), rtol=1e-6
    )
    e = np.eye(profile.size)[14]
    cs_y = np.imag(measures(0.05, y + 1e-30j * e)) / 1e-30
    h = 1e-6 * max(1.0, abs(y[14]))
    np.testing.assert_allclose(
        cs_y,
        (measures(0.05, y + h * e) - measures(0.05, y - h * e)) / (2 * h),
        rtol=1e-6,
        atol=1e-12,
    )


# ----- the profile problem -------------------------------------------------------------
SERVO = ServoMotor(
    ratio=8.0,
    rotor_inertia=0.0047,
    shaft_inertia=0.05,
    peak_torque=55.0,
    rms_torque=18.0,
    max_speed=4500 * RPM,
)


def servo_press(**kw):
    return paper(phi=0.0, masses=MASSES.with_(flywheel=0.0), **kw)


def test_a_motor_too_slow_for_the_cycle_time_is_refused():
    from pressopt.design.servo_problem import ProfileProblem

    p = servo_press()
    prof = SpeedProfile(event_knots(p, 12))
    slow = ServoMotor(ratio=8.0, max_speed=1500 * RPM)  # 187.5 rpm at the crank
    with pytest.raises(ModelError, match="cannot reach the cycle time.*250 strokes per min"):
        ProfileProblem(p, slow, prof, cycle_time=60 / 250)


def servo_profile(p, n_knots=31):
    """31 knots by the process events and the feedforward shape: 32 parameters."""
    from pressopt.model.servo import feedforward_basis

    return SpeedProfile(
        event_knots(p, n_knots, heights=[0.015], spacing=np.radians(0.3)),
        basis=feedforward_basis(p, SERVO, 60 / 250),
    )


@pytest.mark.parametrize("basis", [False, True])
def test_profile_problem_derivatives_match_finite_differences(basis):
    from pressopt.design.problem import DesignSpace, Variable
    from pressopt.design.servo_problem import ProfileProblem

    p = servo_press()
    prof = servo_profile(p, 16) if basis else SpeedProfile(event_knots(p, 16, heights=[0.015]))
    space = DesignSpace([Variable("r", 0.045, 0.055), Variable("l", 0.15, 0.4)])
    pp = ProfileProblem(p, SERVO, prof, 60 / 250, space=space)
    x = pp.start()
    x[2:18] *= np.exp(0.4 * np.sin(prof.knots))
    h = np.where(np.arange(x.size) < 2, 1e-7, 1e-6 * np.maximum(np.abs(x), 1.0))
    E = np.eye(x.size)

    def fd(f):
        return np.stack(
            [(f(x + h[j] * E[j]) - f(x - h[j] * E[j])) / (2 * h[j]) for j in range(x.size)], axis=-1
        )

    # the kinks held at x for the differences too: the integrand is continuous there
    kinks = pp.kinks(x)

    def rms(z):
        pr, y = pp.split(z)
        return servo_cycle(pr, SERVO, prof, y, kinks=kinks).rms_torque

    np.testing.assert_allclose(pp.rms_grad(x), fd(rms), rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(
        pp.cycle_time_jac(x)[0], fd(lambda z: pp.cycle_time_of(z)[0]), rtol=1e-6, atol=1e-12
    )
    sig = pp.torque_signal()
    t = np.radians([30.0, 154.6, 200.0])
    np.testing.assert_allclose(
        sig.jacobian(x, t), fd(lambda z: sig.values(z, t)), rtol=1e-5, atol=1e-7
    )
    d = central_difference(lambda tt: sig.values(x, tt), t, 1e-5)
    np.testing.assert_allclose(sig.dt(x, t), d, rtol=1e-6)


def test_feedforward_shape_holds_the_torque_at_the_bound_without_friction():
    """Without friction the basis itself (coefficient 1, no spline deviation) makes the
    motor torque constant at net work / (2 pi i), up to the basis's interpolation."""
    p = servo_press(friction=Friction())
    prof = servo_profile(p)
    y = prof.values_of(2 * np.pi / (60 / 250), 1.0)
    cyc = servo_cycle(p, SERVO, prof, y)
    bound = cyc.net_energy / (2 * np.pi * SERVO.ratio)
    th = np.linspace(0, 2 * np.pi, 20001)
    tm = motor_torque_at(p, SERVO, prof, y, th)[0]
    assert np.max(np.abs(tm)) < 1.03 * bound
    assert np.min(tm) > 0.95 * bound
    const = servo_cycle(p, SERVO, prof, prof.values_of(2 * np.pi / (60 / 250)))
    assert np.max(np.abs(const.motor_torque)) > 40 * bound


@pytest.mark.slow
def test_profile_optimisation_lowers_the_peak_torque_at_the_cycle_time():
    """Paper press with friction, 32 parameters: the peak motor torque within 5 % of its
    lower bound (net work / (2 pi i) of the optimised cycle), converged in a few seconds."""
    from pressopt.design.servo_problem import ProfileProblem

    p = servo_press()
    pp = ProfileProblem(p, SERVO, servo_profile(p), 60 / 250, objective="peak_torque", limits=())
    assert pp.n == 32
    res = pp.solve(max_iter=60, tol=1e-6)
    m, c = res.measures, res.constant
    # the solver's own convergence test, in a few steps (the curvature estimate of the
    # sampled minimax stays sane: the flat torque plateau does not stall it)
    assert res.success, res.message
    assert res.scp.nit <= 10
    assert m["cycle_time"] == pytest.approx(60 / 250, rel=1e-6)
    assert m["torque_bound"] < m["peak_torque"] < 1.05 * m["torque_bound"]
    assert m["peak_torque"] < 0.05 * c["peak_torque"]
    # the refined peak is the cycle maximum (a fine grid finds nothing higher)
    th = np.linspace(0, 2 * np.pi, 72001)
    assert np.max(np.abs(pp.torque(res.x, th))) <= m["peak_torque"] * (1 + 1e-9)
    assert m["rms_torque"] < 0.25 * c["rms_torque"]
    assert res.seconds < 10.0


def test_a_limit_no_profile_can_meet_is_named():
    from pressopt.design.servo_problem import ProfileProblem

    p = servo_press()
    motor = ServoMotor(
        ratio=8.0, rotor_inertia=0.0047, shaft_inertia=0.05, peak_torque=0.5, max_speed=4500 * RPM
    )  # below net work / (2 pi i)
    pp = ProfileProblem(p, motor, servo_profile(p), 60 / 250, objective="rms_torque")
    res = pp.solve(max_iter=30)
    assert not res.feasible and not res.success
    assert res.message.startswith("INFEASIBLE") and "peak_torque" in res.message
    assert "least peak torque of any profile" in res.message


# ----- study table, outputs ------------------------------------------------------------
def _servo_study(tmp_path, extra: str = "", servo: str | None = None):
    from pathlib import Path

    from pressopt.study import load_study

    text = Path(__file__).parents[1].joinpath("studies", "servo.toml").read_text()
    if servo is not None:
        text = text[: text.index("\n[servo]\n") + 1] + servo  # the table ends the file
    p = tmp_path / "s.toml"
    p.write_text(text + extra)
    return load_study(p)


def test_servo_study_table_is_parsed_in_si(tmp_path):
    st = _servo_study(tmp_path)
    s = st.servo
    assert s.motor.ratio == 8.0 and s.motor.peak_torque == 33.0
    assert s.motor.max_speed == pytest.approx(4500 * RPM)
    assert s.motor.envelope[0][1] == pytest.approx(3000 * RPM)
    assert s.strokes_per_minute == 250 and s.feed_height == pytest.approx(0.015)
    assert s.cam_step == pytest.approx(1e-3) and s.knots == 31 and s.basis
    assert s.front == (150.0, 350.0, 5) and s.mode == "rotary" and s.pendulum_stroke is None


@pytest.mark.parametrize(
    "servo, match",
    [
        ('[servo]\nratio = 8.0\ncolour = "red"\n', "unknown key 'servo.colour'"),
        ("[servo]\nratio = -2.0\n", "servo.ratio = -2.0: must be > 0"),
        ('[servo]\nratio = 8.0\nmode = "swing"\n', "servo.mode.*\\['rotary', 'pendulum'\\]"),
        ('[servo]\nratio = 8.0\nmode = "pendulum"\n', "servo.pendulum_stroke is needed"),
        ('[servo]\nratio = 8.0\npendulum_stroke = "40 mm"\n', "applies to mode"),
        (
            "[servo]\nratio = 8.0\n[servo.front]\nstrokes_per_minute = [300, 200]\n",
            r"servo.front.strokes_per_minute.*0 < low < high",
        ),
        (
            "[servo]\nratio = 8.0\n[servo.front]\nstrokes_per_minute = [100, 200]\npoints = 1\n",
            "servo.front.points = 1: must be >= 2",
        ),
        ("[servo]\nratio = 8.0\n[servo.front]\npoints = 3\n", "strokes_per_minute is missing"),
        (
            '[servo]\nratio = 8.0\nmode = "pendulum"\npendulum_stroke = "-4 mm"\n',
            "servo.pendulum_stroke.*must be > 0",
        ),
        (
            '[servo]\nratio = 8.0\nmode = "pendulum"\npendulum_stroke = "40 mm"\nbasis = true\n',
            "feedforward shape is a rotary",
        ),
        (
            '[servo]\nratio = 8.0\nmode = "pendulum"\npendulum_stroke = "40 mm"\ncodesign = true\n',
            "rotary mode only",
        ),
        ('[servo]\nratio = 8.0\nlimits = ["peak_torque", "noise"]\n', "unknown limit 'noise'"),
        ('[servo]\nratio = 8.0\nenvelope = { speed = ["0 rpm", "10 rpm"] }\n', "needs both"),
        ("[servo]\nratio = 8.0\nefficiency = 1.5\n", "servo.efficiency = 1.5: must be <= 1"),
    ],
)
def test_servo_study_mistakes_are_named(tmp_path, servo, match):
    from pressopt.errors import StudyError

    with pytest.raises(StudyError, match=match):
        _servo_study(tmp_path, servo=servo)


def test_servo_study_with_a_motor_too_slow_stops_before_solving(tmp_path):
    from pressopt.app.servo_run import prepare
    from pressopt.errors import StudyError

    st = _servo_study(tmp_path, servo='[servo]\nratio = 8.0\nmax_speed = "1500 rpm"\n')
    with pytest.raises(StudyError, match="servo: the motor cannot reach the cycle time"):
        prepare(st)


@pytest.mark.slow
def test_servo_outputs_cam_table_json_and_page(tmp_path):
    import csv
    import json

    from pressopt.app.servo_run import prepare, solve_job, write_outputs

    st = _servo_study(
        tmp_path,
        servo='[servo]\nratio = 8.0\nrotor_inertia = "0.0047 kg*m^2"\n'
        'shaft_inertia = "0.05 kg*m^2"\npeak_torque = "33 N*m"\n'
        'max_speed = "4500 rpm"\nknots = 15\nmax_iter = 6\n'
        'feed_height = "15 mm"\ncam_step = "2 ms"\n',
    )
    job = prepare(st)
    solve_job(job)
    files = write_outputs(job, tmp_path / "out")
    names = sorted(f.name for f in files)
    assert names == ["servo.html", "servo.json", "servo_cam.csv"]
    rows = list(csv.reader((tmp_path / "out" / "servo_cam.csv").open()))
    assert rows[0] == [
        "time [s]",
        "crank angle [deg]",
        "crank speed [rpm]",
        "crank acceleration [rad/s^2]",
        "motor angle [deg]",
    ]
    t = np.array([float(r[0]) for r in rows[1:]])
    np.testing.assert_allclose(np.diff(t), 0.24 / 120, rtol=1e-9)  # 2 ms fits 120 times
    ang = np.array([float(r[1]) for r in rows[1:]])
    assert ang[0] == pytest.approx(0, abs=1e-9) and ang[-1] == pytest.approx(360, rel=1e-9)
    np.testing.assert_allclose([float(r[4]) for r in rows[1:]], 8 * ang, rtol=1e-9)
    js = json.loads((tmp_path / "out" / "servo.json").read_text())
    assert js["feasible"] and js["settings"]["parameters"] == 16
    assert js["optimum"]["peak_torque"] < js["constant_speed"]["peak_torque"]
    page = (tmp_path / "out" / "servo.html").read_text()
    for sid in (
        "servo-status",
        "servo-profile",
        "servo-torque",
        "servo-envelope",
        "servo-measures",
        "servo-limits",
    ):
        assert f'id="{sid}"' in page
    assert "cdn" not in page.lower().split("plotly-js")[0]


def _assert_forward_dynamics_reproduce(p, motor, prof, y):
    """The motor torque of profile ``y``, fed into the equation of motion as a function of
    time and integrated from the profile's initial state (scipy DOP853), gives back the
    profile's crank angle: within 1e-6 rad over a cycle. Without friction the drive is
    affine in theta_ddot: i tau_m = T(theta, theta_dot, 0) + (J(theta) + J_s + J_m i^2)
    theta_ddot, J from the inverse dynamics at unit acceleration."""
    from scipy.integrate import solve_ivp
    from scipy.interpolate import CubicSpline

    t = np.linspace(0.0, float(prof.cycle_time(y)), 40001)
    th = prof.angle_at(t, y)
    drive = CubicSpline(t, motor_torque_at(p, motor, prof, y, th)[0])  # torque over time
    i, Jm = motor.ratio, motor.shaft_inertia + motor.reflected_inertia

    def rhs(_t, state):
        a, w = state
        T0 = p.response(np.array([a]), np.array([w]), 0.0).torque[0]
        J = p.response(np.array([a]), np.array([w]), 1.0).torque[0] - T0
        return [w, (i * drive(_t) - T0) / (J + Jm)]

    w0 = prof.motion(np.array([0.0]), y)[0][0]
    sol = solve_ivp(
        rhs, (0.0, t[-1]), [0.0, w0], method="DOP853", rtol=1e-12, atol=1e-12, t_eval=t[::400]
    )
    assert sol.success
    np.testing.assert_allclose(sol.y[0], th[::400], atol=1e-6)
    assert sol.y[0][-1] == pytest.approx(2 * np.pi, abs=1e-6)


@pytest.mark.slow
def test_forward_dynamics_under_the_motor_torque_reproduce_the_profile():
    """The crank–slider of the paper press, frictionless (the check of
    :func:`_assert_forward_dynamics_reproduce`)."""
    p = servo_press(friction=Friction())
    motor = ServoMotor(ratio=8.0, rotor_inertia=0.0047, shaft_inertia=0.05)
    prof = servo_profile(p)
    y = prof.values_of(2 * np.pi / (60 / 250), 1.0)
    y[:-1] *= 1.0 + 0.1 * np.cos(prof.knots)  # not only the feedforward shape
    _assert_forward_dynamics_reproduce(p, motor, prof, y)


@pytest.mark.slow
def test_forward_dynamics_reproduce_the_profile_of_a_link_drive():
    """The same check on the knuckle-joint press of studies/knuckle.toml (its linkage's
    inverse dynamics at variable speed, frictionless)."""
    from pathlib import Path

    from pressopt.study import load_study

    p = load_study(Path(__file__).parents[1] / "studies" / "knuckle.toml").press()
    p = p.with_(drive=p.drive.with_(pin_friction=None, guide_mu=0.0))
    motor = ServoMotor(ratio=8.0, rotor_inertia=0.0047, shaft_inertia=0.05)
    prof = SpeedProfile(event_knots(p, 15))
    y = prof.values_of(2 * np.pi / 1.0, 1.0) * (1.0 + 0.1 * np.cos(prof.knots))  # 60 spm
    _assert_forward_dynamics_reproduce(p, motor, prof, y)


def test_the_reports_servo_section_shows_a_front_point_that_could_not_be_set_up():
    """A front point whose study could not be prepared (a motor too slow for its rate)
    has no ``converged``: the report's section shows it as not converged."""
    from types import SimpleNamespace

    from pressopt.report.servo import servo_section

    sv = {
        "status": "CONVERGED",
        "feasible": True,
        "settings": {"mode": "rotary", "parameters": 12},
        "optimum": {"peak_torque": 1.5, "torque_bound": 1.2},
        "constant_speed": {"peak_torque": 40.0},
        "front": [
            {"strokes_per_minute": 200.0, "feasible": True, "converged": True, "rms_torque": 1.0},
            {"strokes_per_minute": 900.0, "feasible": False, "message": "too slow"},
        ],
    }
    page = SimpleNamespace(
        ctx=SimpleNamespace(servo=sv), section=lambda sid, title, body, intro: body
    )
    html = servo_section(page)
    assert "900" in html and "no" in html and "—" in html  # the constant speed's bound


@pytest.mark.slow
def test_a_resumed_servo_run_reuses_the_profile_and_the_front(tmp_path, capsys):
    """The profile's solver result and the front are records of the results store: with
    --resume nothing is solved again and servo.json is the same to the last digit (the
    measures evaluated anew at the stored design); without it both are computed."""
    import json

    from pressopt.app.cli import main

    small = (
        '[servo]\nratio = 8.0\nrotor_inertia = "0.0047 kg*m^2"\n'
        'shaft_inertia = "0.05 kg*m^2"\nrms_torque = "11 N*m"\nknots = 11\nmax_iter = 6\n'
        "[servo.front]\nstrokes_per_minute = [200, 300]\npoints = 2\n"
    )
    st = _servo_study(tmp_path, servo=small)
    out = tmp_path / "out"
    assert main(["run", str(st.path), "-q", "-o", str(out)]) == 0
    first = (out / "servo.json").read_text()
    assert len(json.loads(first)["front"]) == 2
    capsys.readouterr()
    assert main(["run", str(st.path), "-o", str(out), "--resume"]) == 0
    text = capsys.readouterr().out
    assert "0 computed" in text and (out / "servo.json").read_text() == first
    # the front's points are tasks: on two worker processes they are the same
    two = tmp_path / "two"
    assert main(["run", str(st.path), "-q", "-o", str(two), "--workers", "2"]) == 0

    def points(folder):
        return [
            {k: v for k, v in p.items() if k != "seconds"}
            for p in json.loads((folder / "servo.json").read_text())["front"]
        ]

    assert points(two) == points(out)


# ----- pendulum mode -------------------------------------------------------------------
def _pendulum(p, stroke=0.040, n_knots=16):
    from pressopt.model.servo import PendulumProfile, pendulum_knots, pendulum_swing

    swing = pendulum_swing(p, stroke)
    return PendulumProfile(swing, pendulum_knots(p, swing, n_knots, heights=[0.015]))


def _swaying(prof, mean, amp=0.3):
    k = prof.knots
    return prof.values_of(mean * np.exp(amp * np.sin(k + 0.4) + 0.3 * amp * np.cos(2 * k)))


def test_pendulum_swing_reverses_exactly_at_the_stroke_height():
    from pressopt.model.servo import pendulum_swing

    p = servo_press()
    a, b = pendulum_swing(p, 0.040)
    H = float(p.stroke)
    s = p.slide_derivatives(np.array([a, b, float(p.theta_bdc)]), 0)[0][..., :]
    np.testing.assert_allclose(s[2] - s[:2], 0.040, atol=1e-12)  # 40 mm above BDC
    assert a < float(p.theta_bdc) < b
    prof = _pendulum(p)
    y = _swaying(prof, 2 * np.pi / 0.4)
    phi = np.linspace(0, 2 * np.pi, 2001)
    th, wd, _ = prof.crank_motion(phi, y)
    assert th.min() == pytest.approx(a, abs=1e-12) and th.max() == pytest.approx(b, abs=1e-12)
    assert np.all(wd[(phi > 1e-9) & (phi < np.pi - 1e-9)] > 0)  # forward, then back
    assert np.all(wd[(phi > np.pi + 1e-9) & (phi < 2 * np.pi - 1e-9)] < 0)
    with pytest.raises(ModelError, match=r"pendulum stroke must be in \(0, 100.048\) mm"):
        pendulum_swing(p, 1.2 * H)


def test_pendulum_derivatives_match_finite_differences_in_time():
    """theta_dot and theta_ddot of the phase form against central differences of the crank
    angle over the time (angle_at inverts t(phi))."""
    p = servo_press()
    prof = _pendulum(p)
    y = _swaying(prof, 2 * np.pi / 0.4)
    t = np.linspace(0.01, 0.39, 9) * float(prof.cycle_time(y)) / 0.4
    h = 1e-5

    def theta(tt):
        return prof.crank_motion(prof.angle_at(np.atleast_1d(tt), y), y)[0]

    _, wd, wdd = prof.crank_motion(prof.angle_at(t, y), y)
    np.testing.assert_allclose(wd, (theta(t + h) - theta(t - h)) / (2 * h), rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(
        wdd, (theta(t + h) - 2 * theta(t) + theta(t - h)) / h**2, rtol=2e-4, atol=2e-2
    )


def test_backward_motion_without_friction_or_loads_depends_on_the_speed_squared():
    """Without friction and loads the drive's torque is J(theta) theta_ddot + J'(theta)
    theta_dot^2 / 2 + V'(theta): the same at -theta_dot as at +theta_dot. The mirror image
    that runs the swing back must give exactly that."""
    from pressopt.model.servo import mirror_press, signed_response

    p = servo_press(friction=Friction(), stations=(Station(),))
    th = np.linspace(0.2, 6.0, 11)
    w, a = np.full(11, 17.0), np.linspace(-300, 300, 11)
    back = signed_response(p, mirror_press(p), th, -w, a).torque
    np.testing.assert_allclose(back, p.response(th, w, a).torque, rtol=1e-12, atol=1e-10)


def test_backward_motion_with_friction_dissipates_and_mirrors_the_slide():
    from pressopt.model.servo import mirror_press, signed_response

    p = servo_press()
    m = mirror_press(p)
    th = np.linspace(0.2, 6.0, 13)
    s, ds = p.slide_derivatives(th, 1)[:2]
    s2, ds2 = m.slide_derivatives(2 * np.pi - th, 1)[:2]
    np.testing.assert_allclose(s2, s, atol=1e-15)
    np.testing.assert_allclose(ds2, -ds, atol=1e-15)
    r = signed_response(p, m, th, np.full(13, -20.0), np.zeros(13))
    assert np.all(r.friction_power > 0)
    # friction opposes the motion: it raises the torque needed going back (T theta_dot)
    free = signed_response(
        p.with_(friction=Friction()), mirror_press(p.with_(friction=Friction())), th, -20.0, 0.0
    )
    np.testing.assert_allclose(
        (r.torque - free.torque) * -20.0, r.friction_power, rtol=0.25, atol=5.0
    )


@pytest.mark.parametrize("friction", [Friction(), FRICTION])
def test_pendulum_energy_balance_and_two_strokes_of_process_work(friction):
    """Over a cycle (two swings) the crank's work is the friction work plus the process work
    (kinetic and potential energy return), the process work is each load's work twice (a
    stroke on each swing), and the motor's net energy is the crank work over the gear."""
    from pressopt.model.servo import mirror_press, pendulum_cycle

    p = servo_press(friction=friction)
    prof = _pendulum(p)
    motor = ServoMotor(ratio=8.0, rotor_inertia=0.0047, shaft_inertia=0.05)
    y = _swaying(prof, 2 * np.pi / 0.4)
    c = pendulum_cycle(p, mirror_press(p), motor, prof, y)
    loads = sum(st.load.work for st in p.stations)
    assert float(c.process_work) == pytest.approx(2 * loads, rel=1e-9)
    assert float(c.crank_work) == pytest.approx(float(c.friction_work + c.process_work), rel=1e-9)
    if friction.guide == 0:
        assert float(c.friction_work) == 0.0
        assert float(c.net_energy) == pytest.approx(float(c.crank_work), rel=1e-9)
    assert float(c.cycle_time) == pytest.approx(float(prof.cycle_time(y)), rel=1e-12)
    assert float(c.strokes_per_minute) == pytest.approx(120 / float(c.cycle_time))


def test_pendulum_feed_and_dwell_times_against_a_fine_sampling():
    from pressopt.model.servo import pendulum_dwell_time, pendulum_feed_time

    p = servo_press()
    prof = _pendulum(p)
    y = _swaying(prof, 2 * np.pi / 0.4)
    Tc = float(prof.cycle_time(y))
    t = (np.arange(400000) + 0.5) * Tc / 400000
    th = prof.crank_motion(prof.angle_at(t, y), y)[0]
    s = p.slide_derivatives(th, 0)[0]
    above = (float(p.stroke) - s) > 0.015  # station 0 (phi = 0: every station)
    near = (float(p.stroke) - s) < 0.002
    assert float(pendulum_feed_time(p, prof, y, 0.015)) == pytest.approx(
        0.5 * Tc * above.mean(), abs=2 * Tc / 400000
    )
    assert float(pendulum_dwell_time(p, prof, y, 0.002)) == pytest.approx(
        0.5 * Tc * near.mean(), abs=2 * Tc / 400000
    )


def test_pendulum_problem_derivatives_match_finite_differences():
    from pressopt.design.servo_problem import ProfileProblem
    from pressopt.model.servo import pendulum_breakpoints, pendulum_cycle

    p = servo_press()
    prof = _pendulum(p, n_knots=12)
    pp = ProfileProblem(p, SERVO, prof, 0.4, limits=())
    x = _swaying(prof, 2 * np.pi / 0.4)
    # phases off the kinks (load knots, reversals): a difference across one is no derivative
    bp = np.concatenate([pendulum_breakpoints(p, pp.mirror, prof), pp.kinks(x)])
    th = pp.grid[::37]
    th = th[np.min(np.abs(th[:, None] - bp[None, :]), axis=1) > 1e-3]
    h = 1e-6 * np.abs(x)
    E = np.eye(x.size)

    def fd(f):
        return np.stack(
            [(f(x + h[j] * E[j]) - f(x - h[j] * E[j])) / (2 * h[j]) for j in range(x.size)], axis=-1
        )

    # the kinks held at x for the differences too: the integrand is continuous there
    kinks = pp.kinks(x)

    def rms(z):
        return pendulum_cycle(p, pp.mirror, SERVO, prof, z, kinks=kinks).rms_torque

    np.testing.assert_allclose(pp.rms_grad(x), fd(rms), rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(
        pp.cycle_time_jac(x)[0], fd(lambda z: pp.cycle_time_of(z)[0]), rtol=1e-6, atol=1e-12
    )
    sig = pp.torque_signal()
    np.testing.assert_allclose(
        sig.jacobian(x, th), fd(lambda z: sig.values(z, th)), rtol=1e-5, atol=1e-7
    )
    d = central_difference(lambda tt: sig.values(x, tt), th, 1e-5)
    np.testing.assert_allclose(sig.dt(x, th), d, rtol=1e-6, atol=1e-6)


def test_a_pendulum_stroke_that_does_not_lift_the_punches_is_refused(tmp_path):
    from pressopt.app.servo_run import prepare
    from pressopt.errors import StudyError

    st = _servo_study(
        tmp_path,
        servo='[servo]\nratio = 8.0\nmode = "pendulum"\npendulum_stroke = "3 mm"\nbasis = false\n',
    )
    with pytest.raises(StudyError, match="not above the contact height 4 mm of station 0"):
        prepare(st)
    st = _servo_study(
        tmp_path,
        servo='[servo]\nratio = 8.0\nmode = "pendulum"\npendulum_stroke = "13 mm"\n'
        'feed_height = "15 mm"\n',
    )
    with pytest.raises(StudyError, match="not above the feed height 15 mm"):
        prepare(st)


def test_pendulum_mode_needs_a_crank_slider():
    from pressopt.model.servo import mirror_press

    class Other:
        pass

    with pytest.raises(ModelError, match="pendulum mode needs a crank-slider.*Other"):
        mirror_press(Other())


@pytest.mark.slow
def test_forward_dynamics_reproduce_the_pendulum_swing():
    """The motor torque of a pendulum profile, fed into the equation of motion as a function
    of time and integrated through both reversals (scipy DOP853), gives back the crank
    angle within 1e-6 rad over a cycle. The right-hand side is independent of the mirror
    image: without friction and loads the torque depends on theta_dot^2, so the drive at
    |theta_dot| gives it (J from its response at unit acceleration)."""
    from scipy.integrate import solve_ivp
    from scipy.interpolate import CubicSpline

    from pressopt.model.servo import mirror_press, pendulum_torque_at

    p = servo_press(friction=Friction(), stations=(Station(),))
    motor = ServoMotor(ratio=8.0, rotor_inertia=0.0047, shaft_inertia=0.05)
    prof = _pendulum(servo_press())
    y = _swaying(prof, 2 * np.pi / 0.4)
    Tc = float(prof.cycle_time(y))
    t = np.linspace(0.0, Tc, 40001)
    phi = prof.angle_at(t, y)
    tau = pendulum_torque_at(p, mirror_press(p), motor, prof, y, phi)[0]
    drive = CubicSpline(t, tau)
    i, Jm = motor.ratio, motor.shaft_inertia + motor.reflected_inertia

    def rhs(_t, state):
        a, w = state
        ww = np.array([max(abs(w), 1e-9)])
        T0 = p.response(np.array([a]), ww, 0.0).torque[0]
        J = p.response(np.array([a]), ww, 1.0).torque[0] - T0
        return [w, (i * drive(_t) - T0) / (J + Jm)]

    th0 = prof.crank_motion(np.array([0.0]), y)[0][0]
    sol = solve_ivp(
        rhs, (0.0, Tc), [th0, 0.0], method="DOP853", rtol=1e-12, atol=1e-12, t_eval=t[::400]
    )
    want = prof.crank_motion(phi[::400], y)[0]
    assert np.max(np.abs(sol.y[0] - want)) < 1e-6


@pytest.mark.slow
def test_pendulum_profile_optimisation_lowers_the_peak_torque():
    """The pendulum's peak motor torque falls below the harmonic swing's (constant phase
    speed), stays above the bound net work / (i x crank travel), at the cycle time."""
    from pressopt.design.servo_problem import ProfileProblem

    p = servo_press()
    prof = _pendulum(p, n_knots=24)
    motor = ServoMotor(ratio=8.0, rotor_inertia=0.0047, shaft_inertia=0.05)
    pp = ProfileProblem(p, motor, prof, 0.4, objective="peak_torque", limits=())
    res = pp.solve(max_iter=40, tol=1e-6)
    m, c = res.measures, res.constant
    assert res.feasible
    assert m["cycle_time"] == pytest.approx(0.4, rel=1e-6)
    assert m["strokes_per_minute"] == pytest.approx(300.0, rel=1e-6)
    assert m["torque_bound"] < m["peak_torque"] < 0.8 * c["peak_torque"]
    phi = np.linspace(1e-7, 2 * np.pi - 1e-7, 20001)
    assert np.max(np.abs(pp.torque(res.x, phi))) <= m["peak_torque"] * (1 + 1e-6)


def test_pendulum_study_sets_the_swing_and_two_strokes_a_cycle():
    from pathlib import Path

    from pressopt.app.servo_run import prepare
    from pressopt.model.servo import PendulumProfile
    from pressopt.study import load_study

    st = load_study(Path(__file__).parents[1] / "studies" / "servo_pendulum.toml")
    job = prepare(st)
    prob = job.problem
    assert prob.pendulum and isinstance(prob.profile, PendulumProfile)
    assert prob.n == 32 and prob.cycle_time == pytest.approx(2 * 60 / 300)
    p = st.press()
    a, b = prob.profile.swing
    s = p.slide_derivatives(np.array([a, b, float(p.theta_bdc)]), 0)[0]
    np.testing.assert_allclose(np.abs(s[2] - s[:2]), 0.020, atol=1e-12)
    m = prob.measures(prob.start(), feed_height=0.015, dwell_distance=0.002)
    assert m["strokes_per_minute"] == pytest.approx(300.0)
    assert m["pendulum_stroke"] == pytest.approx(0.020, abs=1e-12)
    assert 0 < m["feed_time"] < 0.5 * prob.cycle_time


@pytest.mark.slow
def test_pendulum_study_writes_a_cam_table_that_reverses_and_closes(tmp_path):
    import csv
    import json
    from pathlib import Path

    from pressopt.app.servo_run import prepare, solve_job, write_outputs
    from pressopt.study import load_study

    st = load_study(Path(__file__).parents[1] / "studies" / "servo_pendulum.toml")
    job = prepare(st)
    res = solve_job(job)
    assert res.success, res.message
    assert res.measures["peak_torque"] < 0.5 * res.constant["peak_torque"]
    assert res.measures["torque_bound"] < res.measures["peak_torque"]
    write_outputs(job, tmp_path)
    js = json.loads((tmp_path / "servo.json").read_text())
    assert js["settings"]["mode"] == "pendulum" and js["feasible"]
    rows = list(csv.reader((tmp_path / "servo_cam.csv").open()))
    v = np.array(rows[1:], float)
    a, b = np.degrees(res.profile.swing)
    assert v[0, 1] == pytest.approx(a, abs=1e-9) and v[-1, 1] == pytest.approx(a, abs=1e-9)
    assert v[:, 1].max() == pytest.approx(b, abs=1e-3) and abs(v[0, 2]) < 1e-9
    assert 'id="servo-profile"' in (tmp_path / "servo.html").read_text()


def test_rms_gauss_newton_hessian_is_exact_where_the_torque_is_affine():
    """Without friction the square form's torque is affine in the knot values, so with the
    time weights held the Gauss-Newton matrix is the Hessian of |r|: second differences
    along random directions agree; it is positive semidefinite."""
    from pressopt.design.servo_problem import ProfileProblem

    p = servo_press(friction=Friction())
    prof = servo_profile(p, 15)
    motor = ServoMotor(ratio=8.0, rotor_inertia=0.0047, shaft_inertia=0.05)
    pp = ProfileProblem(p, motor, prof, 60 / 250, objective="rms_torque", limits=())
    x = pp.start()
    x[:-1] *= np.exp(0.2 * np.sin(prof.knots))
    H = pp.rms_hessian(x)
    assert np.min(np.linalg.eigvalsh(H)) > -1e-9 * np.max(np.abs(H))
    c = pp.cycle(x)
    nodes, w = c.nodes, c.dt / c.cycle_time

    def f(z):
        return np.sqrt(np.sum(w * pp.torque(z, nodes) ** 2))

    rng = np.random.default_rng(3)
    for _ in range(3):
        v = rng.standard_normal(x.size) * pp.scale
        h = 1e-5  # small against |r| / |J v|: |r + h J v| is not quadratic in h
        d2 = (f(x + h * v) - 2 * f(x) + f(x - h * v)) / h**2
        assert v @ H @ v == pytest.approx(d2, rel=1e-4)


@pytest.mark.slow
def test_rms_profile_optimisation_converges_near_the_collocation_bound():
    """The RMS objective from the Gauss-Newton start converges in a few steps; the RMS is
    within 0.1 % of benchmarks/bench_servo.py's direct-collocation bound, 1.0575 N m (the
    solver alone: the limits of the study are inactive)."""
    from dataclasses import replace
    from pathlib import Path

    from pressopt.app.servo_run import prepare
    from pressopt.study import load_study

    st = load_study(Path(__file__).parents[1] / "studies" / "servo.toml")
    st.servo = replace(st.servo, objective="rms_torque", limits=())
    job = prepare(st)
    res = job.problem.solve(max_iter=20, tol=1e-6)
    assert res.success, res.message
    assert res.scp.nit <= 8
    assert res.measures["rms_torque"] == pytest.approx(1.0575, rel=1e-3)


@pytest.mark.slow
def test_servo_front_of_strokes_per_minute_against_rms_torque(tmp_path):
    """Each point of the front is a converged RMS optimum at its cycle time; the least RMS
    torque rises with the strokes per minute here (the inertia torques grow with the
    speed squared); the page shows the front."""
    import json

    from pressopt.app.servo_run import prepare, solve_front, solve_job, write_outputs

    st = _servo_study(
        tmp_path,
        servo='[servo]\nratio = 8.0\nrotor_inertia = "0.0047 kg*m^2"\n'
        'shaft_inertia = "0.05 kg*m^2"\nrms_torque = "11 N*m"\nknots = 31\n'
        "[servo.front]\nstrokes_per_minute = [200, 300]\npoints = 3\n",
    )
    job = prepare(st)
    solve_job(job)
    front = solve_front(job)
    assert [p["strokes_per_minute"] for p in front] == [200.0, 250.0, 300.0]
    assert all(p["feasible"] and p["converged"] for p in front)
    rms = [p["rms_torque"] for p in front]
    assert rms[0] < rms[1] < rms[2]
    # the front's point at the study's rate is the RMS optimum there: no worse than the
    # peak-torque optimum's RMS
    assert rms[1] <= job.result.measures["rms_torque"] * (1 + 1e-9)
    write_outputs(job, tmp_path / "out")
    js = json.loads((tmp_path / "out" / "servo.json").read_text())
    assert len(js["front"]) == 3
    assert 'id="servo-front"' in (tmp_path / "out" / "servo.html").read_text()


@pytest.mark.slow
def test_servo_files_are_part_of_the_commands_result_set(tmp_path):
    """``pressopt run`` of a servo study names servo.json, the cam table and servo.html
    in the set's manifest with the main job's files; a profile that cannot meet its
    limits makes the run fail (exit 1): its set goes into ``failed/``, with the servo
    files that say why, and the last complete set stays."""
    import json

    from pressopt.app.cli import main

    small = (
        '[servo]\nratio = 8.0\nrotor_inertia = "0.0047 kg*m^2"\n'
        'shaft_inertia = "0.05 kg*m^2"\npeak_torque = "33 N*m"\n'
        'max_speed = "4500 rpm"\nknots = 11\nmax_iter = 4\n'
    )
    st = _servo_study(tmp_path, servo=small)
    out = tmp_path / "out"
    assert main(["run", str(st.path), "-q", "-o", str(out)]) == 0
    doc = json.loads((out / "manifest.json").read_text())
    assert doc["complete"] and {"servo.json", "servo_cam.csv", "servo.html"} <= set(doc["files"])
    assert {"report.html", "results.json"} <= set(doc["files"])
    page = (out / "report.html").read_text(encoding="utf-8")  # the study report's section
    sec = page[page.index('<section id="servo">') :].split("</section>")[0]
    assert 'href="servo.html"' in sec and 'href="servo_cam.csv"' in sec
    js = json.loads((out / "servo.json").read_text())
    assert f"{js['optimum']['peak_torque']:.4g}" in sec and "constant speed" in sec
    (tmp_path / "s.toml").write_text(
        st.path.read_text().replace('peak_torque = "33 N*m"', 'peak_torque = "0.05 N*m"')
    )
    assert main(["run", str(st.path), "-q", "-o", str(out)]) == 1
    failed = json.loads((out / "failed" / "manifest.json").read_text())
    assert not failed["complete"] and "servo.json" in failed["files"]
    assert any(f.startswith("servo:") for f in failed["failures"])
    assert not json.loads((out / "failed" / "servo.json").read_text())["feasible"]
    assert json.loads((out / "manifest.json").read_text()) == doc  # the complete set stays
