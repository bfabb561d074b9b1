"""Link drives through the press model, the design problem and the optimiser."""

import numpy as np
import pytest

from pressopt.design.problem import ConstraintSpec, DesignProblem, DesignSpace, Variable
from pressopt.errors import ModelError, StudyError
from pressopt.model.derivatives import design_jacobian
from pressopt.model.dynamics import Friction, Masses
from pressopt.model.linkage_press import LinkagePress
from pressopt.model.loads import BlankingLoad
from pressopt.model.mechanism.templates import crank_slider, knuckle_joint, six_bar
from pressopt.model.press import Press, Station

OMEGA = 250 * np.pi / 30
LOAD = BlankingLoad(peak_force=20e3, thickness=0.002, contact_height=0.004)
# angles that avoid the dead centres, where Coulomb friction's sign is a convention
THETA = np.linspace(0.01, 2 * np.pi - 0.01, 97)


def pair(friction: bool):
    """The same two-station crank–slider press, closed form and through the linkage solver."""
    r, l, e = 0.05, 0.2, 0.006
    st = (Station(LOAD, 0), Station(LOAD, 1))
    fr = (
        Friction(
            crank_pin=0.05, wrist_pin=0.05, guide=0.1, crank_pin_radius=0.02, wrist_pin_radius=0.015
        )
        if friction
        else Friction()
    )
    opts = (
        dict(pin_friction={"A": (0.05, 0.02), "B": (0.05, 0.015)}, guide_mu=0.1) if friction else {}
    )
    drive = crank_slider(r=r, l=l, e=e, crank_mass=3.0, rod_mass=8.0, slide_mass=50.0, **opts)
    lp = LinkagePress(drive, omega=OMEGA, phi=0.3, stations=st, flywheel=2.0)
    p = Press(
        r=r,
        l=l,
        e=e,
        omega=OMEGA,
        phi=0.3,
        stations=st,
        friction=fr,
        masses=Masses(crank=3.0, rod=8.0, slide=50.0, flywheel=2.0),
    )
    return lp, p


def rel(a, b):
    return np.max(np.abs(np.asarray(a) - b)) / np.max(np.abs(b))


@pytest.mark.parametrize("friction", [False, True])
def test_crank_slider_through_the_linkage_solver_is_the_closed_form_press(friction):
    lp, p = pair(friction)
    for k in range(4):
        assert rel(lp.slide_derivatives(THETA, k)[k], p.slide_derivatives(THETA, k)[k]) < 1e-12
    ra, rb = lp.response(THETA), p.response(THETA)
    assert rel(ra.torque, rb.torque) < 1e-10
    assert rel(ra.main_bearing_load, rb.main_bearing_load) < 1e-10
    for a, b in zip(ra.stations, rb.stations, strict=True):
        for f in (
            "rod_force",
            "guide_force",
            "process_force",
            "kinetic_energy",
            "effective_inertia",
            "friction_power",
        ):
            if np.max(np.abs(getattr(b, f))) > 0:
                assert rel(getattr(a, f), getattr(b, f)) < 1e-9, f
        assert rel(a.crank_pin_force, b.crank_pin_force) < 1e-10
    Ea, Eb = lp.energy(), p.energy()
    for f in ("input_work", "motor_work", "process_work", "friction_work", "flywheel_energy"):
        assert abs(getattr(Ea, f) - getattr(Eb, f)) <= 1e-10 * abs(Eb.input_work) + 1e-12, f
    assert abs(lp.stroke - p.stroke) < 1e-14
    assert abs(lp.theta_bdc - p.theta_bdc) < 1e-12
    assert abs(lp.max_pressure_angle - p.max_pressure_angle) < 1e-7
    assert abs(lp.downstroke_angle(0.01) - p.downstroke_angle(0.01)) < 1e-12
    assert abs(lp.feed_window(0.02) - p.feed_window(0.02)) < 1e-12


@pytest.mark.slow
@pytest.mark.parametrize("make", [knuckle_joint, six_bar])
def test_link_press_cycle_energy_balances(make):
    """Frictionless: input work = process work; with friction: = process + friction."""
    st = (Station(LOAD, 0), Station(LOAD, 1))
    free = LinkagePress(make(), omega=OMEGA, phi=0.4, stations=st, flywheel=1.0)
    E = free.energy()
    assert abs(E.input_work - E.process_work) < 1e-9 * E.motor_work
    assert E.friction_work == 0
    rough = LinkagePress(
        make(pin_friction=(0.04, 0.02), guide_mu=0.08),
        omega=OMEGA,
        phi=0.4,
        stations=st,
        flywheel=1.0,
    )
    E = rough.energy()
    assert E.friction_work > 0
    assert abs(E.input_work - E.process_work - E.friction_work) < 1e-8 * E.motor_work
    # the mean torque times a revolution is the input work (independent quadrature)
    th = np.linspace(0, 2 * np.pi, 20001)
    T = rough.response(th).torque
    trap = np.sum(0.5 * (T[1:] + T[:-1]) * np.diff(th))
    assert abs(trap - E.input_work) < 2e-3 * E.motor_work


@pytest.mark.slow
def test_link_press_design_derivatives_are_exact():
    """Complex-step Jacobians of energies, stroke, stroke angles, torque against differences."""
    drive = knuckle_joint(pin_friction=(0.05, 0.02), guide_mu=0.05)
    press = LinkagePress(
        drive, omega=OMEGA, phi=0.2, stations=(Station(LOAD, 0), Station(LOAD, 1)), flywheel=1.0
    )
    names = list(press.design_variables)
    th = np.array([0.7, 2.0, 4.0])

    def f(p):
        E = p.energy()
        return np.concatenate(
            [
                np.stack(
                    [
                        E.friction_work,
                        E.flywheel_energy,
                        E.motor_work,
                        p.stroke,
                        p.downstroke_angle(0.01),
                    ],
                    -1,
                ),
                p.response(th).torque,
            ],
            -1,
        )

    _, J = design_jacobian(press, f, names)
    for i, n in enumerate(names):
        x = float(getattr(press, n))
        h = 1e-6 * max(1.0, abs(x))
        fd = (f(press.with_(**{n: x + h})) - f(press.with_(**{n: x - h}))) / (2 * h)
        scale = np.maximum(np.abs(fd), 1e-3 * np.max(np.abs(fd)) + 1e-9)
        assert np.max(np.abs(J[:, i] - fd) / scale) < 2e-5, n


def test_fourth_slide_derivative_by_the_complex_step_in_the_angle():
    p = LinkagePress(six_bar(), omega=OMEGA)
    th = np.array([0.3, 1.5, 3.3, 5.0])
    d = p.slide_derivatives(th, 4)
    h = 1e-4
    fd = (p.slide_derivatives(th + h, 3)[3] - p.slide_derivatives(th - h, 3)[3]) / (2 * h)
    assert rel(d[4], fd) < 1e-6


def test_link_press_rejects_bad_input():
    with pytest.raises(ModelError, match="process load"):
        LinkagePress(knuckle_joint(process=LOAD), omega=OMEGA)
    with pytest.raises(ModelError, match="omega"):
        LinkagePress(knuckle_joint(), omega=-1.0)
    with pytest.raises(ModelError, match=r"x_s .*must lie in"):
        LinkagePress(knuckle_joint(), omega=OMEGA).with_(x_s=5.0)
    p = LinkagePress(knuckle_joint(), omega=OMEGA)
    space = DesignSpace([Variable("r", 0.04, 0.06, display_unit="mm")])
    with pytest.raises(StudyError, match="crank–slider formula"):
        DesignProblem(p, space, constraints=[ConstraintSpec("rod_ratio_min", 3.0)])
    with pytest.raises(StudyError, match="not one of this drive's"):
        DesignProblem(p, DesignSpace([Variable("e", 0.0, 0.01)]))
    with pytest.raises(StudyError, match="display_unit"):
        Variable("x_g", 0.0, 0.1)


def knuckle_problem():
    drive = knuckle_joint()
    press = LinkagePress(
        drive,
        omega=60 * np.pi / 30,
        stations=(
            Station(BlankingLoad(peak_force=200e3, thickness=0.002, contact_height=0.004), 0),
        ),
        flywheel=5.0,
    )
    free = ("r", "a", "x_g")
    vs = [
        Variable(n, 0.9 * x, 1.1 * x, display_unit="mm", fixed=n not in free)
        for n, x in zip(drive.names, drive.x, strict=True)
    ]
    return DesignProblem(
        press,
        DesignSpace(vs),
        weights={"delta_a": 1.0, "delta_v": 1.0},
        constraints=[
            ConstraintSpec("stroke_tolerance", 0.02),
            ConstraintSpec("pressure_angle_max", np.radians(25)),
        ],
        window=(np.radians(60), np.radians(120)),
    )


@pytest.mark.slow
def test_scp_optimises_a_knuckle_joint_drive_like_slsqp():
    from scipy.optimize import minimize

    from pressopt.scp import solve

    prob = knuckle_problem()
    x0 = prob.space.vector(prob.base)
    res = solve(prob.to_scp(), x0, max_iter=60)
    assert res.success, res.message
    assert res.fun < prob.objective(x0) - 0.05
    assert prob.violation(res.x) < 1e-6
    ref = minimize(
        method="SLSQP", x0=x0, options={"ftol": 1e-12, "maxiter": 200}, **prob.to_scipy()
    )
    assert abs(res.fun - ref.fun) < 1e-5 * abs(ref.fun) + 1e-7
    np.testing.assert_allclose(res.x, ref.x, rtol=1e-3, atol=1e-6 * np.max(res.x))


# ----- study files and the command --------------------------------------------------------
KNUCKLE = """
name = "toggle"
[drive]
kind = "knuckle_joint"
speed = "60 rpm"
a = "112.6 mm"
[masses]
slide = "120 kg"
flywheel = "6 kg*m^2"
[friction]
pin = 0.03
pin_radius = "20 mm"
guide = 0.05
[[stations]]
load = { kind = "blanking", peak_force = "250 kN", thickness = "3 mm", contact_height = "6 mm" }
[objectives]
weights = { delta_a = 1.0, delta_v = 1.0 }
window = ["60 deg", "120 deg"]
[constraints.stroke_tolerance]
bound = "2 %"
[constraints.pressure_angle_max]
bound = "30 deg"
[design.r]
bounds = ["48 mm", "58 mm"]
[design.y_g]
bounds = ["165 mm", "190 mm"]
[pareto]
enabled = false
[sensitivity]
verify = false
elasticities = false
"""


def test_a_knuckle_joint_study_builds_its_link_press():
    from pressopt.study import parse_study

    study = parse_study(KNUCKLE, "toggle.toml")
    press = study.press()
    assert isinstance(press, LinkagePress)
    assert press.drive.options["pin_friction"] == (0.03, 0.02)
    assert press.drive.options["slide_mass"] == 120.0 and press.flywheel == 6.0
    assert float(press.a) == pytest.approx(0.1126)
    space = study.space()
    assert space.names == ("r", "y_g") and space.free[1].unit == "mm"
    prob = study.problem()
    assert prob.objective(space.vector(press)) == pytest.approx(2.0)


@pytest.mark.parametrize(
    "change, message",
    [
        ('a = "112.6 mm"', 'a = "112.6 mm"\ne = "5 mm"'),
        ("[design.y_g]", '[design.e]\nbounds = ["0 mm", "5 mm"]\n[design.y_g]'),
        ('bounds = ["48 mm", "58 mm"]', 'bounds = ["10 mm", "58 mm"]'),
        (
            "[constraints.stroke_tolerance]",
            "[constraints.rod_ratio_min]\nbound = 3.0\n[constraints.stroke_tolerance]",
        ),
        ("pin = 0.03", "crank_pin = 0.03"),
        ('a = "112.6 mm"', 'a = "20 mm"'),
    ],
)
def test_link_study_mistakes_are_named(change, message):
    from pressopt.study import parse_study

    expected = {
        'a = "112.6 mm"\ne = "5 mm"': r"unknown key 'drive.e'",
        '[design.e]\nbounds = ["0 mm", "5 mm"]\n[design.y_g]': (
            r"unknown design variable 'design.e'; allowed for a knuckle_joint drive: \['r', "
            r"'l', 'a', 'b', 'x_g', 'y_g', 'x_s', 'speed', 'phi'\]"
        ),
        'bounds = ["10 mm", "58 mm"]': r"must lie in the template's range \[20, 200\] mm",
        "[constraints.rod_ratio_min]\nbound = 3.0\n[constraints.stroke_tolerance]": (
            r"constraints.rod_ratio_min: the constraint is a crank–slider formula"
        ),
        "crank_pin = 0.03": r"unknown key 'friction.crank_pin'",
        'a = "20 mm"': r"drive.a = \"20 mm\"",
    }[message]
    with pytest.raises(StudyError, match=expected):
        parse_study(KNUCKLE.replace(change, message), "toggle.toml")


@pytest.mark.slow
def test_pressopt_run_on_a_knuckle_joint_study_writes_the_report(tmp_path):
    """The command, the optimiser, the store and the report take a link drive."""
    import json
    import subprocess
    import sys

    study = tmp_path / "toggle.toml"
    study.write_text(KNUCKLE)
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "pressopt", "run", str(study), "-q", "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    res = json.loads((out / "results.json").read_text())
    opt = res["optimum"]
    assert opt["success"] and opt["design"]["y_g"]["unit"] == "mm"
    assert opt["metrics"]["objective"]["si"] < 2.0 - 0.05
    html = (out / "report.html").read_text()
    assert "frame pivot G of the toggle, y y_g" in html
    assert "upper toggle link" in html  # the fixed variables of the template are listed too


# ----- forward dynamics ----------------------------------------------------------------
@pytest.mark.slow
def test_forward_dynamics_of_a_six_bar_press():
    """Free run: energy conserved; with a motor, friction and a load: motor work =
    change of energy + process work + friction work."""
    from pressopt.model.forward import MotorLine, simulate

    free = LinkagePress(six_bar(), omega=OMEGA, flywheel=0.5)
    res = simulate(
        free, None, t_end=0.05, theta0=0.3, omega0=OMEGA, method="adaptive", rtol=1e-12, atol=1e-12
    )
    assert res.success
    assert np.ptp(res.omega) / res.omega.mean() > 1e-3  # J(theta) and gravity swing the speed
    assert np.max(np.abs(res.energy - res.energy[0])) / res.energy[0] < 1e-9

    load = BlankingLoad(peak_force=30e3, thickness=0.002, contact_height=0.008)
    press = LinkagePress(
        six_bar(pin_friction=(0.04, 0.02), guide_mu=0.08),
        omega=OMEGA,
        stations=(Station(load, 0),),
        flywheel=1.5,
    )
    start = float(press.downstroke_angle(load.contact_height)) - 0.2
    motor = MotorLine.from_rating(
        rated_torque=60.0, rated_speed=OMEGA, synchronous_speed=OMEGA / 0.92
    )
    res = simulate(
        press,
        motor,
        t_end=0.06,
        theta0=start,
        omega0=OMEGA,
        method="adaptive",
        rtol=1e-11,
        atol=1e-11,
    )
    assert res.success and res.process_work[-1] > 0.5 * load.work
    dE = res.energy - res.energy[0]
    gap = res.motor_work - dE - res.process_work - res.friction_work
    scale = max(np.max(np.abs(x)) for x in (res.motor_work, dE, res.process_work))
    assert np.max(np.abs(gap)) / scale < 1e-7
