"""General planar linkage solver and the link-drive templates.

References: the closed-form crank–slider (pressopt.model.mechanism.CrankSlider and the
Newton–Euler model pressopt.model.dynamics.station_dynamics); finite differences of
positions and energies (helpers.central_difference, Fornberg 1988); the power
balance T psi_dot = dE/dt + P_process + P_friction (MODEL.md).
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import central_difference
from scipy.optimize import brentq

from pressopt.errors import AssemblyError, ConvergenceError, ModelError
from pressopt.model.mechanism.crank_slider import CrankSlider
from pressopt.model.mechanism.linkage import (
    GROUND,
    Body,
    BodyTorque,
    BranchError,
    ClosureError,
    DOFError,
    Mechanism,
    PointForce,
    Prismatic,
    Revolute,
    SingularPositionError,
    Spring,
    StrokeError,
)
from pressopt.model.mechanism.templates import crank_slider, knuckle_joint, six_bar

OMEGA = 26.2  # crank speed of the study [rad/s]
# crank angles from TDC; the half-degree offset keeps the dead centres (where a
# Coulomb force changes sign on a zero velocity) off the grid
THETA = np.radians(np.arange(360) + 0.5)


def bump(f0=2.0e5, hc=0.005, w=0.004):
    """A C1 process-load bump [N] centred at height hc above BDC [m] (complex-safe)."""

    def force(h):
        z = (h - hc) / w
        return np.where(np.abs(np.real(z)) < 1, f0 * (1 - z * z) ** 2, 0.0 * z)

    return force


PINS = {"*": (0.05, 0.03), "O": (0.0, 0.0)}


def drives(friction: bool):
    opts = dict(process=bump(), slide_mass=60.0, flywheel=0.3)
    if friction:
        opts |= dict(pin_friction=PINS, guide_mu=0.08)
    return {
        "crank_slider": crank_slider(crank_density=40.0, rod_density=30.0, **opts),
        "knuckle": knuckle_joint(**opts),
        "six_bar": six_bar(**opts),
    }


DRIVES = drives(friction=False)
FRICTION_DRIVES = drives(friction=True)


@pytest.fixture(params=sorted(DRIVES))
def name(request):
    return request.param


# ----- crank-slider through the general solver ------------------------------------------
def rel_err(a, b):
    return np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(np.asarray(b)))


@pytest.mark.parametrize(
    "r, l, e", [(0.05, 0.2, 0.006), (0.046, 0.23, 0.0048), (0.08, 0.25, -0.03), (0.05, 0.2, 0.0)]
)
def test_crank_slider_kinematics_equal_closed_form(r, l, e):
    d = crank_slider(r=r, l=l, e=e)
    cs = CrankSlider(r, l, e)
    theta = np.linspace(0, 2 * np.pi, 361)
    k, kc = d.kinematics(theta, OMEGA), cs.kinematics(theta, OMEGA)
    assert abs(d.psi_tdc - cs.psi_tdc) < 1e-12
    assert abs(d.psi_bdc - cs.psi_bdc) < 1e-12
    assert abs(d.stroke - cs.stroke) / cs.stroke < 1e-12
    assert abs(d.time_ratio - cs.time_ratio) < 1e-12
    for n in range(4):  # s, ds/dtheta, d2s/dtheta2, d3s/dtheta3
        assert rel_err(k.ds[n], kc.ds[n]) < 1e-10, n
    for got, want in [(k.v, kc.v), (k.a, kc.a), (k.j, kc.j)]:
        assert rel_err(got, want) < 1e-10
    c = k.config
    assert rel_err(c.point("crank", (0.0, r))[0], kc.crank_pin) < 1e-12
    assert rel_err(c.point("slide", d.mechanism.slide[1])[0], kc.wrist_pin) < 1e-12
    # rod angle: the rod turns from the drawing (beta at psi = 0) by phi_rod
    beta0 = np.arcsin(-e / l)
    assert rel_err(beta0 + c.angle("rod")[0], kc.beta) < 1e-10
    assert rel_err(c.angle("rod")[1] * OMEGA, kc.beta_dot) < 1e-10
    assert rel_err(c.angle("rod")[2] * OMEGA**2, kc.beta_ddot) < 1e-10


@pytest.mark.parametrize("friction", [False, True])
def test_crank_slider_dynamics_equal_newton_euler(friction):
    dyn_mod = pytest.importorskip("pressopt.model.dynamics")
    r, l, e, mc, mr, ms = 0.05, 0.2, 0.006, 2.0, 6.0, 50.0
    opts = dict(r=r, l=l, e=e, crank_mass=mc, rod_mass=mr, slide_mass=ms, process=bump())
    fric = dyn_mod.Friction()
    if friction:
        opts |= dict(pin_friction={"A": (0.08, 0.03), "B": (0.1, 0.02)}, guide_mu=0.1)
        fric = dyn_mod.Friction(
            crank_pin=0.08, crank_pin_radius=0.03, wrist_pin=0.1, wrist_pin_radius=0.02, guide=0.1
        )
    d = crank_slider(**opts)

    class Load:
        force = staticmethod(bump())

    for wdd in (0.0, -40.0):
        got = d.inverse_dynamics(THETA, OMEGA, psi_ddot=wdd)
        want = dyn_mod.station_dynamics(
            CrankSlider(r, l, e), dyn_mod.Masses(mc, mr, ms), fric, Load(), THETA, OMEGA, wdd
        )
        assert rel_err(got.torque, want.torque) < 1e-10
        assert rel_err(got.reactions["O"], want.main_bearing_force) < 1e-10
        assert rel_err(got.reactions["A"], want.crank_pin_force) < 1e-10
        assert rel_err(got.reactions["B"], want.wrist_pin_force) < 1e-10
        assert rel_err(got.guide_normal["guide"], want.guide_force) < 1e-10
        assert rel_err(got.kinetic_energy, want.kinetic_energy) < 1e-10
        assert rel_err(got.effective_inertia, want.effective_inertia) < 1e-10
        assert rel_err(got.process_force, want.process_force) < 1e-10
        if friction:
            assert rel_err(got.friction_power, want.friction_power) < 1e-10


# ----- closure, velocities, accelerations -------------------------------------------------
def test_closure_residual_along_the_cycle(name):
    m = DRIVES[name].mechanism
    c = m.configuration(np.linspace(0, 2 * np.pi, 720, endpoint=False))
    assert np.max(c.residual) < 1e-12
    assert np.max(c.residual) / m.length_scale < 1e-12


def test_velocities_and_accelerations_match_finite_differences(name):
    m = DRIVES[name].mechanism
    psi = np.linspace(0.1, 2 * np.pi + 0.1, 48, endpoint=False)
    c = m.configuration(psi, order=3)

    def q(p):  # central_difference shifts its argument, shaped to broadcast with q
        return m.configuration(p[:, 0, 0]).q

    h = 2e-3
    for n, got in [(1, c.q1), (2, c.q2)]:
        fd = central_difference(q, psi[:, None, None], h, order=n)
        assert rel_err(fd, got) < 1e-7, n
    # jerk: the first derivative of the accelerations
    fd3 = central_difference(lambda p: m.configuration(p[:, 0, 0]).q2, psi[:, None, None], h)
    assert rel_err(fd3, c.q3) < 1e-7
    # slide: v and a against finite differences of s(theta)
    k = m.kinematics(THETA, OMEGA)

    def s(th):
        return m.kinematics(th, OMEGA).s

    assert rel_err(central_difference(s, THETA, h) * OMEGA, k.v) < 1e-7
    assert rel_err(central_difference(s, THETA, h, order=2) * OMEGA**2, k.a) < 1e-7


# ----- power balance ------------------------------------------------------------------------
def test_power_balance_without_friction(name):
    d = DRIVES[name]
    dyn = d.inverse_dynamics(THETA, OMEGA)

    def energy(th):
        e = d.inverse_dynamics(th, OMEGA)
        return e.kinetic_energy + e.potential_energy

    rate = central_difference(energy, THETA, 1e-3) * OMEGA  # dE/dt at constant speed
    scale = np.max(np.abs(dyn.power))
    assert np.max(np.abs(dyn.power - rate - dyn.process_power)) < 1e-7 * scale
    assert np.max(np.abs(dyn.energy_rate - rate)) < 1e-7 * scale
    assert np.max(dyn.process_power) > 0.1 * scale  # the load does act
    # cycle: input work = process work (trapezoid on a periodic grid)
    w_in = np.mean(dyn.torque) * 2 * np.pi
    w_p = np.mean(dyn.process_power / OMEGA) * 2 * np.pi
    assert abs(w_in - w_p) < 1e-9 * w_p


def test_power_balance_at_a_general_motion_state(name):
    m = DRIVES[name].mechanism
    psi = np.linspace(0, 2 * np.pi, 64, endpoint=False) + 0.01
    wd, wdd = 20.0 + 5 * np.sin(psi), -300.0 * np.cos(psi)
    dyn = m.dynamics(psi, wd, wdd)
    # kinetic energy 1/2 J(psi) psi_dot^2: dKE/dt = J psi_dot psi_ddot + 1/2 J' psi_dot^3
    j_d = central_difference(lambda p: m.dynamics(p, 1.0).effective_inertia, psi, 1e-3)
    pe_d = central_difference(lambda p: m.dynamics(p, 1.0).potential_energy, psi, 1e-3)
    assert rel_err(dyn.effective_inertia_d, j_d) < 1e-7
    rate = dyn.effective_inertia * wd * wdd + 0.5 * j_d * wd**3 + pe_d * wd
    assert rel_err(dyn.power - dyn.process_power, rate) < 1e-7


def test_power_and_work_balance_with_friction(name):
    d = FRICTION_DRIVES[name]
    dyn = d.inverse_dynamics(THETA, OMEGA)
    ref = DRIVES[name].inverse_dynamics(THETA, OMEGA, friction=False)
    assert dyn.iterations > 1
    scale = np.max(np.abs(dyn.power))
    bal = dyn.power - dyn.energy_rate - dyn.process_power - dyn.friction_power
    assert np.max(np.abs(bal)) < 1e-9 * scale
    assert np.all(dyn.friction_power >= 0)
    w_in = np.mean(dyn.torque) * 2 * np.pi
    w_p = np.mean(dyn.process_power / OMEGA) * 2 * np.pi
    w_f = np.mean(dyn.friction_power / OMEGA) * 2 * np.pi
    assert w_f > 0.01 * w_in
    assert abs(w_in - w_p - w_f) < 1e-9 * w_in
    # friction does change the reactions it depends on
    assert rel_err(dyn.reactions["A"], ref.reactions["A"]) > 1e-3


def test_friction_is_consistent_with_the_reactions_it_changes(name):
    d = FRICTION_DRIVES[name]
    m = d.mechanism
    dyn = d.inverse_dynamics(THETA, OMEGA)
    c = dyn.kinematics.config
    # moment on b: mu rho |R| against the rotation of b relative to a
    for j, jn in zip(m.rev, m.rev_names, strict=True):
        wa = c.angle(j.a)[1] * OMEGA
        wb = c.angle(j.b)[1] * OMEGA
        want = j.mu * j.radius * dyn.reaction_magnitude(jn) * np.sign(wa - wb)
        np.testing.assert_allclose(
            dyn.friction_moment[jn], want, rtol=0, atol=1e-12 * np.max(np.abs(want)) + 1e-300
        )
    v = dyn.kinematics.v  # slide down-velocity; the guide is on the frame, axis +y
    n = dyn.guide_normal["guide"]
    want = 0.08 * np.abs(n) * np.sign(v)  # friction on the slide opposes the motion: +y when down
    np.testing.assert_allclose(
        dyn.guide_friction["guide"], want, rtol=0, atol=1e-12 * np.max(np.abs(want))
    )


def test_excessive_friction_raises_convergence_error():
    d = crank_slider(
        crank_density=40.0, rod_density=30.0, pin_friction=(1.0, 0.4), guide_mu=1.0, process=bump()
    )
    with pytest.raises(ConvergenceError, match="friction iteration"):
        d.inverse_dynamics(THETA, OMEGA)


# ----- the link drives approach BDC more slowly than a crank-slider ------------------------
def approach(height, speed, theta_bdc):
    """Slide speed 10 mm above BDC on the down-stroke [m/s] and time below 10 mm [s].

    ``height(theta)`` [m] and ``speed(theta)`` [m/s] at one crank angle from TDC.
    """
    th_in = brentq(lambda t: height(t) - 0.01, 0.0, theta_bdc, xtol=1e-14)
    th_out = brentq(lambda t: height(t) - 0.01, theta_bdc, 2 * np.pi, xtol=1e-14)
    return speed(th_in), (th_out - th_in) / OMEGA


@pytest.mark.parametrize("drive", ["knuckle", "six_bar"])
def test_link_drive_approaches_bdc_more_slowly(drive):
    d = DRIVES[drive]
    H = d.stroke
    assert abs(H - 0.1) < 1e-3  # the templates' defaults are 100 mm presses
    cs = CrankSlider(H / 2, 2 * H, 0.0)  # same stroke, l / r = 4

    def cs_kin(t):
        return cs.kinematics(np.atleast_1d(t), OMEGA)

    def ld_kin(t):
        return d.kinematics(np.atleast_1d(t), OMEGA)

    v_cs, t_cs = approach(
        lambda t: float(cs.stroke - cs_kin(t).s[0]),
        lambda t: float(cs_kin(t).v[0]),
        float(cs.theta_bdc),
    )
    v_ld, t_ld = approach(
        lambda t: float(ld_kin(t).height[0]), lambda t: float(ld_kin(t).v[0]), d.theta_bdc
    )
    assert v_ld > 0 and v_cs > 0
    assert v_ld < {"knuckle": 0.9, "six_bar": 0.8}[drive] * v_cs
    assert t_ld > {"knuckle": 1.3, "six_bar": 1.25}[drive] * t_cs


# ----- errors ---------------------------------------------------------------------------------
def crank_slider_parts(r=0.05, l=0.2, e=0.006):
    A, B = (0.0, r), (e, r + np.sqrt(l * l - e * e))
    bodies = [
        Body("crank", 1.0, 1e-3, (0.0, r / 2)),
        Body("rod", 2.0, 5e-3),
        Body("slide", 10.0, 0.0, B),
    ]
    joints = [
        Revolute(GROUND, "crank", (0.0, 0.0), "O"),
        Revolute("crank", "rod", A, "A"),
        Revolute("rod", "slide", B, "B"),
        Prismatic(GROUND, "slide", B, (0, 1), "guide"),
    ]
    return bodies, joints, B


def test_redundant_constraint_is_rejected_with_its_count():
    bodies, joints, B = crank_slider_parts()
    # an extra link pinned to the frame and to the rod: 3 x 4 - 2 x 6 = 0
    extra = joints + [Revolute(GROUND, "link", (0.1, 0.1)), Revolute("link", "rod", (0.0, 0.1))]
    with pytest.raises(DOFError, match=r"= 0 degrees of freedom") as err:
        Mechanism(bodies + [Body("link")], extra, "crank", ("slide", B))
    assert err.value.count == 0
    # a second guide on the slide: 3 x 3 - 2 x 5 = -1
    extra = joints + [Prismatic(GROUND, "slide", B, (0, 1), "guide2")]
    with pytest.raises(DOFError, match=r"= -1 degrees of freedom") as err:
        Mechanism(bodies, extra, "crank", ("slide", B))
    assert err.value.count == -1


def test_missing_constraint_is_rejected_with_its_count():
    bodies, joints, B = crank_slider_parts()
    with pytest.raises(DOFError, match=r"= 3 degrees of freedom") as err:
        Mechanism(bodies, joints[:2] + joints[3:], "crank", ("slide", B))  # no wrist pin
    assert err.value.count == 3
    with pytest.raises(DOFError, match=r"= 2 degrees of freedom") as err:
        Mechanism(bodies[:2], joints[:2], "crank", ("rod", B))  # a rod hanging from the crank
    assert err.value.count == 2


def test_dependent_constraints_with_a_count_of_one_are_rejected():
    # a duplicated guide (two dependent equations too many) and two pendulums pinned
    # at their centres (two rotations left free): Gruebler count 1, rank 2 short
    bodies, joints, B = crank_slider_parts()
    bodies = bodies + [Body("p1", 1.0, 1e-3), Body("p2", 1.0, 1e-3)]
    joints = joints + [
        Prismatic(GROUND, "slide", B, (0, 1), "guide2"),
        Revolute("rod", "p1", (0.0, 0.15)),
        Revolute("crank", "p2", (0.0, 0.03)),
    ]
    m = Mechanism(bodies, joints, "crank", ("slide", B))
    assert m.dof == 1
    with pytest.raises(DOFError, match="have rank 13") as err:
        m.configuration([0.0])
    assert "2 redundant" in str(err.value)


def test_unassemblable_angle_is_named_with_its_loop():
    # offset larger than l - r: the rod cannot reach the slide line at sin(psi) < (e - l) / r
    r, l, e = 0.05, 0.2, 0.17
    bodies, joints, B = crank_slider_parts(r, l, e)
    m = Mechanism(bodies, joints, "crank", ("slide", B))
    with pytest.raises(ClosureError) as err:
        m.configuration(np.linspace(0, 2 * np.pi, 10))
    # the assembly is lost where |r sin psi - e| = l: psi = pi + asin((l - e) / r) going
    # forward from the drawing at psi = 0, 2 pi - asin((l - e) / r) going backward
    limits = np.array([np.pi + np.arcsin((l - e) / r), 2 * np.pi - np.arcsin((l - e) / r)])
    psi = np.mod(err.value.psi, 2 * np.pi)
    i = int(np.argmin(np.abs(limits - psi)))
    assert abs(psi - limits[i]) < 1e-3
    assert any(
        loop in err.value.loop
        for loop in (
            "ground - crank - rod - slide - ground",
            "ground - slide - rod - crank - ground",
        )
    )
    assert f"psi = {np.degrees(limits[i]):.2f} deg" in str(err.value)
    assert isinstance(err.value, AssemblyError)


def test_singular_position_inside_the_working_range_is_reported():
    # parallelogram four-bar: every link comes into line at psi = 90 and 270 deg,
    # where the constraint Jacobian loses rank (a change point)
    r, d = 0.05, 0.2
    bodies = [Body("crank", 1.0, 1e-3), Body("coupler", 1.0, 1e-3), Body("rocker", 1.0, 1e-3)]
    joints = [
        Revolute(GROUND, "crank", (0, 0)),
        Revolute("crank", "coupler", (0, r)),
        Revolute("coupler", "rocker", (d, r)),
        Revolute(GROUND, "rocker", (d, 0)),
    ]
    m = Mechanism(bodies, joints, "crank", ("rocker", (d, r)))
    with pytest.raises(SingularPositionError) as err:
        m.configuration(np.linspace(0, 2 * np.pi, 10))
    assert abs(err.value.psi - np.pi / 2) < 1e-3


def test_bad_descriptions_are_rejected():
    bodies, joints, B = crank_slider_parts()
    with pytest.raises(ModelError, match="unknown body"):
        Mechanism(bodies, joints[:3] + [Prismatic(GROUND, "slid", B)], "crank", ("slide", B))
    with pytest.raises(ModelError, match="revolute joint to 'ground'"):
        Mechanism(bodies, joints, "rod", ("slide", B))
    with pytest.raises(ModelError, match="l .* must lie in"):
        six_bar(l=5.0)
    with pytest.raises(ModelError, match="unknown parameters"):
        knuckle_joint(stroke=0.1)


# ----- applied loads through the general description -----------------------------------------
def test_springs_forces_and_torques_enter_the_power_balance():
    bodies, joints, B = crank_slider_parts()
    loads = [
        Spring(GROUND, (0.1, 0.5), "slide", B, 2e4, 0.2),
        PointForce("rod", (0.0, 0.1), (300.0, -500.0)),
        BodyTorque("rod", 40.0),
    ]
    m = Mechanism(bodies, joints, "crank", ("slide", B), loads=loads)
    dyn = m.inverse_dynamics(THETA, OMEGA)
    bare = Mechanism(bodies, joints, "crank", ("slide", B)).inverse_dynamics(THETA, OMEGA)
    assert rel_err(dyn.torque, bare.torque) > 0.1

    def energy(th):
        e = m.inverse_dynamics(th, OMEGA)
        return e.kinetic_energy + e.potential_energy

    rate = central_difference(energy, THETA, 1e-3) * OMEGA
    assert np.max(np.abs(dyn.power - rate)) < 1e-7 * np.max(np.abs(dyn.power))


# ----- exact design derivatives -----------------------------------------------------------------
def outputs_of(d, theta):
    m = d.mechanism
    dyn = m.inverse_dynamics(theta, OMEGA)
    k = dyn.kinematics
    return {
        "s": k.ds[0],
        "ds": k.ds[1],
        "d2s": k.ds[2],
        "torque": dyn.torque,
        "stroke": k.dead.stroke,
        "theta_bdc": k.dead.theta_bdc,
        "psi_tdc": k.dead.psi_tdc,
    }


@pytest.mark.parametrize(
    "name, friction", [("crank_slider", True), ("knuckle", False), ("six_bar", True)]
)
def test_design_derivatives_match_finite_differences(name, friction):
    d = (FRICTION_DRIVES if friction else DRIVES)[name]
    theta = THETA[::12]
    values, derivs = d.sensitivities(theta, OMEGA)
    base = outputs_of(d, theta)
    for k, v in base.items():
        np.testing.assert_allclose(values[k], v, rtol=1e-14, atol=1e-14)
    h = 1e-5  # [m] or [rad]; 4th-order central differences, error ~ h^4 + 1e-16 / h
    w = np.array([1.0, -8.0, 8.0, -1.0]) / (12 * h)
    for i, var in enumerate(d.names):
        pts = [outputs_of(d.with_(**{var: d.x[i] + j * h}), theta) for j in (-2, -1, 1, 2)]
        for k in base:
            fd = sum(wj * p[k] for wj, p in zip(w, pts, strict=True))
            scale = np.max(np.abs(derivs[k])) + 1e-300
            assert np.max(np.abs(fd - derivs[k][i])) < 1e-8 * scale, (var, k)
    assert np.all(np.isfinite(derivs["torque"]))
    assert np.max(np.abs(derivs["stroke"])) > 0.1  # the stroke does depend on the geometry


@pytest.mark.parametrize("change", [1e-3, 0.2])
def test_warm_start_from_a_nearby_design_gives_the_cold_solution(change):
    d = six_bar()
    d.kinematics(THETA, OMEGA)  # solve once
    x = dict(zip(d.names, d.x, strict=True))
    new = {"l": x["l"] * (1 + change), "x_g": x["x_g"] + 0.01 * change}
    warm = d.with_(**new)
    assert warm.mechanism._warm is not None  # seeded by the solved design
    cold = six_bar(**new)
    kw, kc = warm.kinematics(THETA, OMEGA), cold.kinematics(THETA, OMEGA)
    assert abs(warm.stroke - cold.stroke) < 1e-13
    for n in range(3):
        assert rel_err(kw.ds[n], kc.ds[n]) < 1e-11


# ----- a guide on a moving body: the slotted-lever (crank-shaper) drive -----------------------
def slotted_lever(friction: bool):
    """Crank O-A, a block pinned at A sliding in the slot of a lever pivoted at C."""
    r, c, length = 0.1, 0.3, 0.6
    A, C = (0.0, r), (0.0, -c)
    tip = (-length * np.sin(np.pi / 3), -c + length * np.cos(np.pi / 3))  # off the slot line
    mu = dict(mu=0.1, radius=0.02) if friction else {}
    bodies = [
        Body("crank", 3.0, 0.01, (0.0, r / 2)),
        Body("block", 2.0, 1e-3, A),
        Body("lever", 5.0, 0.15, (0.0, 0.0), points={"tip": tip}),
    ]
    joints = [
        Revolute(GROUND, "crank", (0.0, 0.0), "O", **mu),
        Revolute("crank", "block", A, "A", **mu),
        Prismatic("lever", "block", A, (0.0, 1.0), "slot", mu=0.1 if friction else 0.0),
        Revolute(GROUND, "lever", C, "C", **mu),
    ]
    loads = [Spring(GROUND, (0.3, 0.2), "lever", tip, 5e3, 0.25), BodyTorque("lever", -30.0)]
    return Mechanism(bodies, joints, "crank", ("lever", tip), loads=loads, process=bump(5e3))


@pytest.mark.parametrize("friction", [False, True])
def test_guide_on_a_moving_body(friction):
    m = slotted_lever(friction)
    psi = np.linspace(0.05, 2 * np.pi + 0.05, 40, endpoint=False)
    c = m.configuration(psi, order=3)
    assert np.max(c.residual) < 1e-12
    for n, got, src in [(1, c.q1, "q"), (2, c.q2, "q"), (1, c.q3, "q2")]:
        fd = central_difference(
            lambda p, src=src: getattr(m.configuration(p[:, 0, 0]), src),
            psi[:, None, None],
            2e-3,
            order=n,
        )
        assert rel_err(fd, got) < 1e-7
    dyn = m.inverse_dynamics(THETA, OMEGA)
    bal = dyn.power - dyn.energy_rate - dyn.process_power - dyn.friction_power
    assert np.max(np.abs(bal)) < 1e-9 * np.max(np.abs(dyn.power))
    rate = (
        central_difference(
            lambda th: (lambda e: e.kinetic_energy + e.potential_energy)(
                m.inverse_dynamics(th, OMEGA)
            ),
            THETA,
            1e-3,
        )
        * OMEGA
    )
    assert np.max(np.abs(dyn.energy_rate - rate)) < 1e-7 * np.max(np.abs(dyn.power))
    if friction:
        assert np.mean(dyn.friction_power) > 0.01 * np.mean(np.abs(dyn.power))
        # the slot friction opposes the sliding of the block along the lever
        cfg = dyn.kinematics.config
        u_dot = cfg.point("block", (0.0, 0.1))[1] - cfg.point("lever", (0.0, 0.1))[1]
        phi = cfg.angle("lever")[0]
        along = -np.sin(phi) * u_dot[0] + np.cos(phi) * u_dot[1]
        f = dyn.guide_friction["slot"]
        assert np.all(f * np.sign(along) <= 0)
        np.testing.assert_allclose(np.abs(f), 0.1 * np.abs(dyn.guide_normal["slot"]), rtol=1e-12)


def test_a_solution_on_the_other_assembly_branch_is_rejected():
    # the continuation nodes of the mirrored assembly (slide below the crank) make the
    # batched Newton converge on the other branch: det J changes sign -> BranchError
    def drawn(side):
        r, l, e = 0.05, 0.2, 0.006
        A, B = (0.0, r), (e, r + side * np.sqrt(l * l - e * e))
        bodies = [
            Body("crank", 1.0, 1e-3, (0.0, r / 2)),
            Body("rod", 2.0, 5e-3),
            Body("slide", 10.0, 0.0, B),
        ]
        joints = [
            Revolute(GROUND, "crank", (0.0, 0.0), "O"),
            Revolute("crank", "rod", A, "A"),
            Revolute("rod", "slide", B, "B"),
            Prismatic(GROUND, "slide", B, (0, 1)),
        ]
        return Mechanism(bodies, joints, "crank", ("slide", B))

    up, down = drawn(1.0), drawn(-1.0)
    assert up.configuration([0.3]).point("slide", up.slide[1])[0][1] > 0
    assert down.configuration([0.3]).point("slide", down.slide[1])[0][1] < 0
    up._nodes = down._continuation()[:5] + (up._continuation()[5],)
    with pytest.raises(BranchError, match="left the assembly branch"):
        up.configuration(np.linspace(0.1, 6.0, 7))


def test_pressure_angle_of_the_crank_slider_is_the_rod_angle():
    r, l, e = 0.05, 0.2, 0.006
    d = crank_slider(r=r, l=l, e=e)
    theta = np.linspace(0, 2 * np.pi, 361)
    got = d.pressure_angle(d.kinematics(theta, OMEGA))
    want = CrankSlider(r, l, e).kinematics(theta, OMEGA).pressure_angle
    assert rel_err(got, want) < 1e-12
    assert abs(np.max(got) - CrankSlider(r, l, e).max_pressure_angle) < 1e-4
    for name in ("knuckle", "six_bar"):  # the defaults keep the slide link near the axis
        ang = DRIVES[name].pressure_angle(DRIVES[name].kinematics(THETA, OMEGA))
        assert 0 <= np.min(ang) and np.max(ang) < np.radians(30)


def test_scotch_yoke_a_body_held_by_guides_only():
    # crank O-A, a block pinned at A sliding in a horizontal slot of the yoke, the yoke
    # sliding vertically on the frame: y_yoke = r cos(psi) exactly (closed form), and the
    # yoke's translation is not reached through pins (the unreduced solver path)
    r, m_y = 0.05, 20.0
    A = (0.0, r)
    bodies = [
        Body("crank", 2.0, 2e-3, (0.0, r / 2)),
        Body("block", 1.0, 1e-4, A),
        Body("yoke", m_y, 0.5, (0.0, r + 0.1), points={"pin": (0.0, r + 0.1)}),
    ]
    joints = [
        Revolute(GROUND, "crank", (0.0, 0.0), "O"),
        Revolute("crank", "block", A, "A"),
        Prismatic("yoke", "block", A, (1.0, 0.0), "slot"),
        Prismatic(GROUND, "yoke", (0.0, r + 0.1), (0.0, 1.0), "guide"),
    ]
    m = Mechanism(bodies, joints, "crank", ("yoke", "pin"))
    assert m._red is None
    assert abs(m.stroke - 2 * r) < 1e-14 and abs(m.psi_tdc) < 1e-12
    k = m.kinematics(THETA, OMEGA)
    np.testing.assert_allclose(k.s, r * (1 - np.cos(THETA)), rtol=0, atol=1e-15)
    np.testing.assert_allclose(k.v, r * OMEGA * np.sin(THETA), rtol=0, atol=1e-14)
    np.testing.assert_allclose(k.a, r * OMEGA**2 * np.cos(THETA), rtol=0, atol=1e-13)
    np.testing.assert_allclose(k.j, -r * OMEGA**3 * np.sin(THETA), rtol=0, atol=1e-11)
    # torque: the yoke (and the block, which moves with it vertically) are lifted and
    # accelerated by the crank: T = -(m_y + m_b) (g + y'') y'  with y = r cos psi,
    # plus the crank's own weight and the block's horizontal inertia
    dyn = m.inverse_dynamics(THETA, OMEGA)
    psi = THETA
    y1, y2 = -r * np.sin(psi), -r * np.cos(psi) * OMEGA**2
    x1, x2 = r * np.cos(psi), -r * np.sin(psi) * OMEGA**2
    g = 9.80665
    want = (
        (m_y + 1.0) * (y2 + g) * y1 + 1.0 * x2 * x1 + 2.0 * g * 0.5 * y1
    )  # crank centre at r/2: its height is (r/2) cos psi
    assert rel_err(dyn.torque, want) < 1e-12


def test_drawing_at_another_crank_angle_gives_the_same_drive():
    r, l, e, p = 0.05, 0.2, 0.006, 2.0  # drawn at psi = 2 rad
    A = (r * np.sin(p), r * np.cos(p))
    B = (e, r * np.cos(p) + np.sqrt(l * l - (r * np.sin(p) - e) ** 2))
    bodies = [Body("crank", 1.0, 1e-3), Body("rod", 2.0, 5e-3), Body("slide", 10.0, 0.0, B)]
    joints = [
        Revolute(GROUND, "crank", (0.0, 0.0)),
        Revolute("crank", "rod", A),
        Revolute("rod", "slide", B),
        Prismatic(GROUND, "slide", B, (0, 1)),
    ]
    m = Mechanism(bodies, joints, "crank", ("slide", B), psi_ref=p)
    cs = CrankSlider(r, l, e)
    k, kc = m.kinematics(THETA, OMEGA), cs.kinematics(THETA, OMEGA)
    assert abs(m.psi_tdc - cs.psi_tdc) < 1e-12
    for n in range(4):
        assert rel_err(k.ds[n], kc.ds[n]) < 1e-10


def test_a_slide_with_two_strokes_per_revolution_is_rejected():
    # a centred crank-rocker output point whose height peaks twice per revolution
    r, c, length = 0.1, 0.3, 0.6
    A, C, tip = (0.0, r), (0.0, -c), (0.0, -c + length)  # tip on the slot line
    bodies = [
        Body("crank", 3.0, 0.01),
        Body("block", 2.0, 1e-3, A),
        Body("lever", 5.0, 0.15, (0.0, 0.0)),
    ]
    joints = [
        Revolute(GROUND, "crank", (0.0, 0.0)),
        Revolute("crank", "block", A),
        Prismatic("lever", "block", A, (0.0, 1.0)),
        Revolute(GROUND, "lever", C),
    ]
    m = Mechanism(bodies, joints, "crank", ("lever", tip))
    with pytest.raises(StrokeError, match="reverses 4 times") as err:
        m.kinematics(THETA, OMEGA)
    assert err.value.reversals == 4 and isinstance(err.value, AssemblyError)


def test_template_kinematics_carry_the_pins_as_the_closed_form():
    r, l, e = 0.05, 0.2, 0.006
    k = crank_slider(r=r, l=l, e=e).kinematics(THETA, OMEGA)
    kc = CrankSlider(r, l, e).kinematics(THETA, OMEGA)
    assert rel_err(k.crank_pin, kc.crank_pin) < 1e-12
    assert rel_err(k.wrist_pin, kc.wrist_pin) < 1e-12
    assert rel_err(k.pressure_angle, kc.pressure_angle) < 1e-12


def test_templates_by_kind_with_design_variables_bounds_and_units():
    from pressopt.model.mechanism.templates import TEMPLATES, template

    for kind, cls in TEMPLATES.items():
        d = template(kind)
        assert type(d) is cls
        lo, hi = d.bounds
        assert np.all(lo < d.x) and np.all(d.x < hi)
        assert len(d.names) == len(set(d.names)) == len(d.units) == d.x.size
        assert set(d.units) <= {"mm", "deg"}
    with pytest.raises(ModelError, match="unknown linkage template"):
        template("cam")


def test_derivatives_with_respect_to_the_drawn_joints_of_any_mechanism():
    from pressopt.model.mechanism.linkage import joint_builder, sensitivities

    bodies, joints, B = crank_slider_parts()
    m = Mechanism(bodies, joints, "crank", ("slide", B), process=bump(2e4))
    build, x0, names = joint_builder(m)
    assert names[:4] == ["O.x", "O.y", "A.x", "A.y"]
    theta = THETA[::20]
    values, derivs = sensitivities(build, x0, theta, OMEGA)
    h = 1e-6
    for i in range(x0.size):
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        kp = build(xp).inverse_dynamics(theta, OMEGA)
        km = build(xm).inverse_dynamics(theta, OMEGA)
        for key, fp, fm in [
            ("stroke", kp.kinematics.dead.stroke, km.kinematics.dead.stroke),
            ("s", kp.kinematics.s, km.kinematics.s),
            ("torque", kp.torque, km.torque),
        ]:
            fd = (np.asarray(fp) - np.asarray(fm)) / (2 * h)
            scale = np.max(np.abs(derivs[key])) + 1e-300
            assert np.max(np.abs(fd - derivs[key][i])) < 1e-6 * scale, (names[i], key)
    # the stroke of a crank-slider is 2 r for a centred slide; here r = |A - O|:
    # moving the crank pin up lengthens the crank and shortens the rod
    r, l, e = 0.05, 0.2, 0.006
    dH_dr = (l + r) / np.sqrt((l + r) ** 2 - e**2) + (l - r) / np.sqrt((l - r) ** 2 - e**2)
    dH_dl = (l + r) / np.sqrt((l + r) ** 2 - e**2) - (l - r) / np.sqrt((l - r) ** 2 - e**2)
    Bx, By = B
    dl_dAy = -(By - r) / l  # l = |B - A|, A = (0, r)
    assert abs(derivs["stroke"][names.index("A.y")] - (dH_dr + dH_dl * dl_dAy)) < 1e-10
