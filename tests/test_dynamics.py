"""Inverse dynamics and energy of the press drive (pressopt.model.dynamics and .press)."""

import numpy as np
import pytest
from helpers import BLANK, DRAW, FRICTION, MASSES

from pressopt.model.dynamics import Friction, Masses, station_dynamics
from pressopt.model.loads import BlankingLoad
from pressopt.model.mechanism import CrankSlider
from pressopt.model.press import Press, Station
from pressopt.units import G

OMEGA = 250 * np.pi / 30


def press(friction=None, phi=0.0, stations=None, **kw):
    stations = stations or [Station(BLANK, 0), Station(DRAW, 1)]
    args = (
        dict(
            r=0.05,
            l=0.2,
            e=0.006,
            omega=OMEGA,
            phi=phi,
            stations=stations,
            masses=MASSES,
            friction=friction or Friction(),
        )
        | kw
    )
    return Press(**args)


def energy_rate(p, theta, psi_dot, psi_ddot, h=1e-30):
    """d(KE + PE)/dt by the complex step in the crank angle (exact, independent of T).

    E(psi, psi_dot) = J(psi) psi_dot^2 / 2 + PE(psi); dE/dt = dE/dpsi psi_dot + J psi_dot psi_ddot.
    """

    def E(th):
        resp = p.response(th, psi_dot=psi_dot, psi_ddot=0.0)
        return resp.kinetic_energy + resp.potential_energy + 0.5 * p.masses.flywheel * psi_dot**2

    dE_dpsi = np.imag(E(theta + 1j * h)) / h
    return dE_dpsi * psi_dot + p.effective_inertia(theta) * psi_dot * psi_ddot


@pytest.mark.parametrize("psi_ddot", [0.0, 35.0, -60.0])
def test_power_balance_without_friction(psi_ddot):
    p = press(phi=np.radians(40))
    th = np.linspace(0, 2 * np.pi, 721)[:-1] + 1e-3
    wd = OMEGA * (1 + 0.1 * np.sin(th))  # a speed that varies, to test the general state
    resp = p.response(th, psi_dot=wd, psi_ddot=psi_ddot)
    lhs = resp.torque * wd
    rhs = energy_rate(p, th, wd, psi_ddot) + resp.process_power
    scale = np.max(np.abs(lhs))
    np.testing.assert_allclose(lhs, rhs, rtol=1e-9, atol=1e-9 * scale)


def test_power_balance_with_friction_and_friction_is_dissipative():
    p = press(friction=FRICTION, phi=np.radians(40))
    th = np.linspace(0, 2 * np.pi, 721)[:-1] + 1e-3
    resp = p.response(th)
    lhs = resp.torque * OMEGA
    rhs = energy_rate(p, th, OMEGA, 0.0) + resp.process_power + resp.friction_power
    np.testing.assert_allclose(lhs, rhs, rtol=1e-9, atol=1e-9 * np.max(np.abs(lhs)))
    assert np.all(resp.friction_power > 0)


def test_cycle_work_equals_process_work_without_friction():
    p = press(phi=np.radians(25))
    E = p.energy()
    assert E.process_work == pytest.approx(BLANK.work + DRAW.work, rel=1e-14)
    assert E.input_work == pytest.approx(E.process_work, rel=1e-9)
    assert E.friction_work == 0.0
    assert E.efficiency == pytest.approx(1.0, rel=1e-9)
    assert E.motor_work > E.input_work  # the inertia torque swings negative
    assert E.flywheel_energy > 0
    # without friction every kink is a panel end: spectral convergence
    assert p.energy(n_gauss=40).input_work == pytest.approx(E.input_work, rel=1e-12)


def test_cycle_work_with_friction():
    p = press(friction=FRICTION, phi=np.radians(25))
    E = p.energy()
    assert E.friction_work > 0
    assert E.input_work == pytest.approx(E.process_work + E.friction_work, rel=1e-6)
    assert 0 < E.efficiency < 1
    # Coulomb friction kinks where the guide force changes sign, between the panel ends:
    # the quadrature converges algebraically there, not spectrally (a known limit)
    assert p.energy(n_gauss=40).input_work == pytest.approx(E.input_work, rel=1e-4)


def test_friction_reactions_satisfy_newton_euler():
    """Assemble the 7x7 Newton–Euler system of one station per angle, with the friction
    moments of the returned reaction magnitudes, and solve it independently."""
    cs = CrankSlider(0.05, 0.2, 0.006)
    m = MASSES
    fr = FRICTION
    th = np.linspace(0, 2 * np.pi, 97) + 0.01
    wd, wdd = OMEGA, 12.0
    d = station_dynamics(cs, m, fr, BLANK, th, wd, wdd)
    kin = cs.kinematics(th, 1.0)
    A, B = kin.crank_pin, kin.wrist_pin
    mc, mr, ms = m.crank_mass(0.05), m.rod_mass(0.2), m.slide
    Gc = m.crank_com * A
    Gr = A + m.rod_com * (B - A)

    # accelerations by differences of positions along psi(t) = psi0 + wd t + wdd t^2/2
    def pos(dt):
        psi_t = wd * dt + 0.5 * wdd * dt**2
        k = cs.kinematics(th + psi_t, 1.0)
        return k.crank_pin, k.wrist_pin, k.beta

    h = 1e-4
    (Ap, Bp, bp), (Am, Bm, bm) = pos(h), pos(-h)
    acc = lambda xp, x0, xm: (xp - 2 * x0 + xm) / h**2  # noqa: E731
    aA, aB, bdd = acc(Ap, A, Am), acc(Bp, B, Bm), acc(bp, kin.beta, bm)
    aGc = m.crank_com * aA
    aGr = aA + m.rod_com * (aB - aA)
    Jc = mc * (m.crank_gyration * 0.05) ** 2
    Jr = mr * (m.rod_gyration * 0.2) ** 2
    RA, RB, RO = d.crank_pin_force, d.wrist_pin_force, d.main_bearing_force
    nA, nB, nN = np.hypot(*RA), np.hypot(*RB), np.abs(d.guide_force)
    bd = kin.beta_dot * wd
    sA = np.sign(-wd - bd)
    sB = np.sign(bd)
    sv = np.sign(B[1] * 0 - d.v)  # slide velocity up = -v
    MArod = fr.crank_pin * fr.crank_pin_radius * nA * sA
    MBrod = -fr.wrist_pin * fr.wrist_pin_radius * nB * sB
    fg = -fr.guide * nN * sv
    # unknowns: Ox Oy Ax Ay Bx By N T ; eqs: crank Fx Fy M, rod Fx Fy M, slide Fx Fy
    n = th.size
    M = np.zeros((n, 8, 8))
    rhs = np.zeros((n, 8))
    dA, dB = A - Gr, B - Gr
    eqs = [  # (row, {column: coefficient}, right-hand side)
        ({0: 1, 2: -1}, mc * aGc[0]),  # crank x
        ({1: 1, 3: -1}, mc * aGc[1] + mc * G),  # crank y
        # crank moment about O: -Jc wdd = A x (-R_A) + Gc x (0, -mc g) - T + M_A,crank
        ({2: A[1], 3: -A[0], 7: -1}, -Jc * wdd + mc * G * Gc[0] + MArod),
        ({2: 1, 4: -1}, mr * aGr[0]),  # rod x
        ({3: 1, 5: -1}, mr * aGr[1] + mr * G),  # rod y
        ({2: -dA[1], 3: dA[0], 4: dB[1], 5: -dB[0]}, Jr * bdd - MArod - MBrod),  # rod moment
        ({4: 1, 6: 1}, 0.0 * th),  # slide x
        ({5: 1}, ms * aB[1] + ms * G - d.process_force - fg),  # slide y
    ]
    for row, (coeffs, value) in enumerate(eqs):
        for col, c in coeffs.items():
            M[:, row, col] = c
        rhs[:, row] = value
    sol = np.linalg.solve(M, rhs[..., None])[..., 0]
    ref = np.stack([RO[0], RO[1], RA[0], RA[1], RB[0], RB[1], d.guide_force, d.torque], axis=-1)
    np.testing.assert_allclose(sol, ref, rtol=1e-6, atol=1e-6 * np.max(np.abs(ref)))


def test_massless_frictionless_torque_is_virtual_work():
    p = Press(
        0.05,
        0.2,
        0.006,
        omega=OMEGA,
        stations=[Station(BLANK)],
        masses=Masses(),
        friction=Friction(),
    )
    th = np.linspace(0, 2 * np.pi, 3601)
    resp = p.response(th)
    _, ds, _, _ = p.geometry.geometry(th, order=1)
    np.testing.assert_allclose(
        resp.torque, resp.stations[0].process_force * ds[1], atol=1e-9 * BLANK.peak_force * 0.05
    )


def test_stations_sum_and_phase():
    one = press(stations=[Station(BLANK, 0)], masses=MASSES.with_(flywheel=0.0))
    two = press(
        stations=[Station(BLANK, 0), Station(BLANK, 1)],
        masses=MASSES.with_(flywheel=0.0),
        phi=np.radians(30),
    )
    th = np.linspace(0, 2 * np.pi, 181)
    t1 = one.response(th).torque
    t2 = two.response(th).torque
    np.testing.assert_allclose(
        t2, t1 + one.response(th + np.radians(30)).torque, rtol=1e-12, atol=1e-9
    )
    same = press(
        stations=[Station(BLANK, 0), Station(BLANK, 1)], masses=MASSES.with_(flywheel=0.0), phi=0.0
    )
    np.testing.assert_allclose(same.response(th).torque, 2 * t1, rtol=1e-12, atol=1e-9)
    assert two.energy().process_work == pytest.approx(2 * BLANK.work)


def test_staggering_lowers_peak_torque():
    load = BlankingLoad(60e3, 0.002, 0.006)
    th = np.linspace(0, 2 * np.pi, 7201)

    def peak(phi):
        p = press(stations=[Station(load, k) for k in range(3)], phi=phi)
        return np.max(p.response(th).torque)

    assert peak(np.radians(12)) < 0.7 * peak(0.0)


def test_allowable_force_curve():
    p = press()
    M = 2000.0
    th = np.linspace(0.5, p.geometry.theta_bdc - 1e-3, 200)
    allow = p.allowable_force(th, M)
    assert np.all(np.diff(allow[th > 1.6]) > 0)  # rises toward BDC
    F = p.rated_force(M, 0.0127)
    th_r = p.downstroke_angle(0.0127)
    s, ds1 = (x[0] for x in p.geometry.geometry(np.atleast_1d(th_r), order=1)[1])
    assert p.stroke - s == pytest.approx(0.0127, rel=1e-12)
    assert F == pytest.approx(M / ds1, rel=1e-12)
    weak = press(stations=[Station(BlankingLoad(200e3, 0.003, 0.008))])
    assert weak.load_margin(M)[0] < 1
    assert "exceeds the allowable force curve" in weak.check_loads(M)[0]
    assert press().check_loads(1e5) == []


def test_friction_that_cannot_converge_is_an_error():
    from pressopt.errors import ConvergenceError

    bad = Friction(crank_pin=1.0, crank_pin_radius=0.25, wrist_pin=1.0, wrist_pin_radius=0.25)
    with pytest.raises(ConvergenceError, match="did not converge"):
        press(friction=bad).response(np.linspace(0, 6, 50))


@pytest.mark.parametrize(
    "kw, words",
    [
        (dict(theta=np.array([0.1, np.nan])), "crank angle theta must be finite"),
        (dict(psi_dot=np.inf), "crank speed psi_dot must be finite"),
        (dict(psi_dot=-1.0), "must stay > 0"),
        (dict(psi_ddot=np.nan), "psi_ddot must be finite"),
    ],
)
def test_no_nan_enters_or_leaves_the_model(kw, words):
    from pressopt.errors import ModelError

    p = press(friction=FRICTION)
    args = dict(theta=np.linspace(0, 1, 4), psi_dot=None, psi_ddot=0.0) | kw
    with pytest.raises(ModelError, match=words):
        p.response(args["theta"], psi_dot=args["psi_dot"], psi_ddot=args["psi_ddot"])


def test_a_valid_design_gives_finite_outputs_everywhere():
    p = press(friction=FRICTION, phi=0.3)
    th = np.linspace(0, 2 * np.pi, 1441)
    resp = p.response(th)
    for arr in (resp.torque, resp.main_bearing_load, resp.friction_power):
        assert np.all(np.isfinite(arr))
    for st in resp.stations:
        assert np.all(np.isfinite(st.rod_force)) and np.all(np.isfinite(st.guide_force))
    E = p.energy()
    assert all(np.isfinite(getattr(E, f)) for f in ("input_work", "flywheel_energy"))
