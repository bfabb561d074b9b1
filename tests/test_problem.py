"""The press design problem (pressopt.design.problem): derivatives, constraints, optimum."""

import numpy as np
import pytest
from helpers import ALL, RPM, assert_peak, base, brute_max, fd

from pressopt.design.problem import ConstraintSpec, DesignProblem, DesignSpace, Variable
from pressopt.errors import StudyError

SPACE = DesignSpace(
    [
        Variable("r", 0.03, 0.07),
        Variable("l", 0.15, 0.35),
        Variable("e", -0.02, 0.02),
        Variable("omega", 0.95 * 250 * RPM, 1.05 * 250 * RPM),
        Variable("phi", 0, np.radians(40)),
    ]
)


def problem(**kw):
    return DesignProblem(base(), SPACE, constraints=ALL, **kw)


def test_objective_gradient_matches_differences():
    p = problem()
    x = SPACE.vector(p.base)
    g = p.objective_gradient(x)
    np.testing.assert_allclose(
        g, fd(p.objective, x, SPACE.scale), rtol=1e-6, atol=1e-7 * np.max(np.abs(g))
    )
    assert p.objective(x) == pytest.approx(3.0)  # each term normalised by the base


@pytest.mark.parametrize("spec", ALL, ids=lambda s: s.kind)
def test_constraint_jacobians_match_differences(spec):
    p = problem()
    x = SPACE.vector(p.base) * np.array([1.01, 0.98, 1.1, 1.0, 1.05])
    f, J = p._spec_value_jac(spec)
    Jx = J(x)
    Jfd = fd(f, x, SPACE.scale).reshape(Jx.shape)
    if p.is_signal(spec) and spec.kind != "load_under_curve":
        # theta = 0 is TDC, a kink of Coulomb friction: no derivative there
        Jx, Jfd = Jx[1:], Jfd[1:]
    np.testing.assert_allclose(Jx, Jfd, rtol=1e-6, atol=1e-7 * np.max(np.abs(Jx)))


def test_constraint_values_have_physical_meaning():
    p = problem()
    x = SPACE.vector(p.base)
    v = p.constraint_values(x)
    assert v["rod_ratio_min"] == pytest.approx(4.0)
    assert v["stroke_tolerance"] == pytest.approx(0.0, abs=1e-15)
    assert np.min(v["assembly_margin_min"]) == pytest.approx(0.2 - 0.05 - 0.006)
    cs = p.base.geometry
    assert np.max(v["pressure_angle_max"]) == pytest.approx(cs.max_pressure_angle)
    th = p.base.downstroke_angle(0.012)  # highest contact of the stations: the draw
    kin = p.base.kinematics(np.atleast_1d(th))
    assert float(v["impact_speed_max"]) == pytest.approx(kin.v[0], rel=1e-12)
    # the torque maximum is taken on the grid that is dense over the contact windows,
    # and comes within 1e-4 of the maximum on a 0.005 deg grid
    fine = np.max(p.base.response(np.linspace(0, 2 * np.pi, 72001)).torque)
    assert v["torque_max"] == pytest.approx(fine, rel=1e-4)
    assert v["torque_max"] > np.max(p.base.response(p.cycle_grid()).torque)


@pytest.mark.parametrize(
    "factor", [(1.0,) * 5, (1.01, 0.98, 1.1, 1.0, 1.05)], ids=["base", "moved"]
)
def test_every_reported_peak_is_the_refined_extreme(factor):
    """metrics() (the report's tables, designs.csv, front.csv, results.json) takes each
    maximum and minimum where the constraints take theirs: refined, not on the 1 deg grid
    (the peak torque and bearing force read 0.5-1.4 % low there)."""
    p = problem()
    x = SPACE.vector(p.base) * np.array(factor)
    m, q = p.metrics(x), p.press(x)
    cv = p.constraint_values(x)
    assert (
        m["peak_torque"] == cv["torque_max"] and m["peak_bearing_force"] == cv["bearing_force_max"]
    )

    def both(name):  # max and min of a motion signal by brute force
        return (
            brute_max(lambda t: getattr(q.kinematics(t), name)),
            -brute_max(lambda t: -getattr(q.kinematics(t), name)),
        )

    assert_peak(m["peak_torque"], brute_max(lambda t: q.response(t).torque), "torque")
    assert_peak(
        m["peak_bearing_force"], brute_max(lambda t: q.response(t).main_bearing_load), "bearing"
    )
    (a_hi, a_lo), (v_hi, v_lo), (j_hi, j_lo) = both("a"), both("v"), both("j")
    assert_peak(m["a_peak_to_peak"], a_hi - a_lo, "a peak-to-peak")
    assert_peak(m["delta_a"], max(a_hi, -a_lo), "max |a|")
    assert_peak(m["peak_jerk"], max(j_hi, -j_lo), "max |j|")
    th = p.cycle_grid()
    kin = q.kinematics(th)
    assert_peak(m["K_a"] * np.mean(np.abs(kin.a)), a_hi - a_lo, "K_a")
    assert_peak(m["K_v_cycle"] * np.mean(np.abs(kin.v)), v_hi - v_lo, "K_v over the cycle")


def test_feed_window_counts_the_phase_spread():
    one = base(phi=0.0)
    two = base(phi=0.1)
    assert one.feed_window(0.01) - two.feed_window(0.01) == pytest.approx(0.2, rel=1e-12)
    # by brute force on a fine grid: every station above 10 mm
    th = np.linspace(0, 2 * np.pi, 200001)[:-1]
    clear = np.ones_like(th, bool)
    for k in range(3):
        clear &= (two.stroke - two.kinematics(th, station=k).s) > 0.01
    assert clear.mean() * 2 * np.pi == pytest.approx(two.feed_window(0.01), abs=1e-4)


@pytest.mark.slow
def test_scp_and_slsqp_agree_on_the_paper_problem():
    """The source study's problem: its variables, l/r >= 3 and the 1 % stroke limit.

    From phi = 0.05 rad: at phi = 0 the three stations are in phase, their kinks coincide
    and the energy loss is not differentiable in phi (from the right, finite differences
    give +0.344 J/rad, the complex step +0.326), so where SLSQP goes from there hinges on
    rounding (its first step landed on phi = 3e-16, or on 0, a local optimum).
    """
    from scipy.optimize import minimize

    from pressopt.scp import Status, solve

    paper = DesignProblem(base(phi=0.05), SPACE, constraints=ALL[:2])
    x0 = SPACE.vector(paper.base)
    scp = solve(paper.to_scp(), x0)
    assert scp.status is Status.CONVERGED and scp.success
    assert scp.kkt.stationarity <= 1e-8
    ref = minimize(x0=x0, method="SLSQP", options=dict(maxiter=300, ftol=1e-10), **paper.to_scipy())
    assert ref.success
    assert paper.violation(scp.x) <= 1e-9
    assert scp.fun <= ref.fun + 1e-6 * abs(ref.fun)
    assert abs(scp.fun - ref.fun) <= 1e-6 * abs(ref.fun)
    np.testing.assert_allclose(scp.x, ref.x, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda: Variable("x", 0, 1), "unknown design variable"),
        (lambda: Variable("r", 0.05, 0.04), "lower bound 50 mm is above the upper bound 40 mm"),
        (lambda: Variable("l", 0.0, 0.3), "lower bound must be > 0"),
        (lambda: DesignSpace([Variable("r", 0.04, 0.05), Variable("r", 0.04, 0.05)]), "unique"),
        (lambda: DesignSpace([Variable("r", 0.04, 0.05, fixed=True)]), "nothing to optimise"),
        (lambda: ConstraintSpec("max_speed", 1.0), "unknown constraint"),
        (lambda: ConstraintSpec("rated_force_min", 1e4), "needs torque_capacity"),
        (lambda: DesignProblem(base(), SPACE, weights={"delta_x": 1.0}), "unknown objectives"),
        (lambda: DesignProblem(base(), SPACE, window=(0.0, 4.0)), "working window"),
    ],
)
def test_bad_problem_definitions(make, words):
    with pytest.raises(StudyError, match=words):
        make()


def test_out_of_bounds_design_is_named():
    with pytest.raises(StudyError, match=r"r = 80 mm is outside its bounds \[30, 70\] mm"):
        SPACE.check(np.array([0.08, 0.2, 0.0, 26.0, 0.0]))


def test_cumulative_work_is_the_flywheel_energy_signal():
    """E(theta) = int_0^theta (T - T_mean): its interpolant is exact at the quadrature nodes,
    closes over the cycle, has the torque as its angle derivative, and its peak-to-peak is
    the flywheel energy of Press.energy."""
    from pressopt.analysis.pareto import term_value

    p = base()
    E, W = p.cycle_work()
    nodes, _ = p.cycle_nodes()
    T = p.response(nodes).torque - E.mean_torque
    assert np.max(np.abs(W.at(nodes, 1) - T)) < 1e-9 * np.max(np.abs(T))
    assert abs(W.at(np.array([2 * np.pi - 1e-13]))[0]) < 1e-9 * E.flywheel_energy
    t = np.array([0.4, 1.9, 2.7, 3.3, 5.6])
    h = 1e-6
    assert np.allclose((W.at(t + h) - W.at(t - h)) / (2 * h), W.at(t, 1), rtol=1e-7, atol=1e-6)
    assert np.allclose(
        (W.at(t + h, 1) - W.at(t - h, 1)) / (2 * h), W.at(t, 2), rtol=1e-6, atol=1e-4
    )
    prob = problem()
    x = SPACE.vector(prob.base)
    sig = prob.flywheel_signal()
    assert term_value(sig.ptp(), x) == pytest.approx(float(E.flywheel_energy), rel=1e-11)
    # its design Jacobian at any angles against differences
    J = sig.jac(x, t)
    Jd = fd(lambda z: sig.fun(z, t), x, SPACE.scale)
    np.testing.assert_allclose(J, Jd, rtol=1e-5, atol=1e-6 * np.max(np.abs(Jd)))
    # the SCP form of the weighted objective is the problem's objective
    scp = prob.to_scp()
    f = sum(w * term_value(term, x) for w, term in scp.objective)
    assert f == pytest.approx(prob.objective(x), rel=1e-11)


@pytest.mark.parametrize(
    "x",
    [(0.04951635, 0.35, 0.006, 24.87094184), (0.05, 0.2, 0.006, 26.18), (0.045, 0.3, 0.0, 25.0)],
)
def test_flywheel_energy_extreme_next_to_coincident_breakpoints(x):
    """Stations in phase (phi = 0) share their BDC: coincident breakpoints make empty
    panels; an extreme of E just past them is still found (it was missed by 0.0036 J)."""
    r, l, e, om = x
    p = base(r=r, l=l, e=e, omega=om, phi=0.0)
    E, W = p.cycle_work()
    t = np.linspace(0, 2 * np.pi, 400001)
    w = W.at(t)
    dense = w.max() - w.min()
    assert dense - 1e-9 <= E.flywheel_energy <= dense + 1e-5
