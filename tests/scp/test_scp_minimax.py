"""Sampled-signal aggregations: exact minimax through epigraph rows at refined peaks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize as scipy_minimize

from pressopt.scp import AggregationConstraint, Problem, Signal, SmoothTerm, Status, solve
from pressopt.scp import testing as T
from pressopt.scp.signals import Family

FINE = np.linspace(0.0, 2 * np.pi, 400_001)


@pytest.mark.parametrize("backend", ["clarabel", "osqp"])
@pytest.mark.parametrize("m", [360, 3600])
def test_chebyshev_minimax_reaches_the_continuous_optimum(backend, m):
    """min_x max_t |s(x, t)| for a monic quartic in cos t: optimum 2^-3 at T_4 / 8
    (Chebyshev alternation theorem; Rivlin (1974), Thm. 2.1)."""
    x_star, f_star = T.chebyshev_optimum(4)
    sig = T.chebyshev_signal(4, m)
    res = solve(Problem(4).add_objective(sig.maxabs()), np.zeros(4), backend=backend)
    assert res.status is Status.CONVERGED, res.message
    assert res.kkt.max < 1e-8
    np.testing.assert_allclose(res.x, x_star, atol=1e-9)
    assert abs(res.fun - f_star) < 1e-12
    # the reported objective is the continuous maximum, not the largest sample
    assert abs(res.fun - np.abs(sig.fun(res.x, FINE)).max()) < 1e-12
    # the active rows sit at the alternation points t = k pi / 4 and carry weight 1 in all
    pk = res.multipliers.peaks[0]
    assert abs(pk.value.sum() - 1.0) < 1e-8
    big = pk.value > 1e-6
    np.testing.assert_allclose(np.mod(pk.t[big] * 4 / np.pi + 0.5, 1.0) - 0.5, 0.0, atol=1e-7)


def test_chebyshev_on_an_interval_uses_the_end_points():
    """Non-periodic domain [-1, 1]: the alternation set holds both end points."""
    x_star, f_star = T.chebyshev_optimum(5)
    sig = T.chebyshev_signal(5, 401, periodic=False)
    res = solve(Problem(5).add_objective(sig.maxabs()), np.zeros(5))
    assert res.success, res.message
    np.testing.assert_allclose(res.x, x_star, atol=1e-9)
    assert abs(res.fun - f_star) < 1e-12


def test_structured_form_needs_far_fewer_evaluations_than_slsqp_on_the_max():
    """SLSQP on the nonsmooth max (with its Danskin gradient) zig-zags between peaks."""
    sig = T.chebyshev_signal(4, 360)
    g = sig.grid
    x0 = np.zeros(4)

    def fmax(x):
        return np.abs(sig.fun(x, g)).max()

    def gmax(x):
        v = sig.fun(x, g)
        i = int(np.argmax(np.abs(v)))
        return np.sign(v[i]) * sig.jac(x, g[i : i + 1])[0]

    ref = scipy_minimize(
        fmax, x0, jac=gmax, method="SLSQP", options={"ftol": 1e-12, "maxiter": 500}
    )
    res = solve(Problem(4).add_objective(sig.maxabs()), x0)
    assert res.success
    assert res.nfev * 10 < ref.nfev
    assert res.fun <= np.abs(sig.fun(ref.x, FINE)).max() + 1e-14


def _phase_signal(m: int = 360) -> Signal:
    """s(x, t) = cos(t - x): its continuous maximum is 1 for every phase x."""
    grid = np.arange(m) * 2 * np.pi / m
    return Signal(
        lambda x, t: np.cos(t - x[0]),
        lambda x, t: np.sin(t - x[0])[:, None],
        grid,
        dt=lambda x, t: -np.sin(t - x[0]),
        d2t=lambda x, t: -np.cos(t - x[0]),
        period=2 * np.pi,
        name="phase",
    )


def test_grid_maxima_make_false_minima_that_refined_peaks_remove():
    """min_x max_t cos(t - x) + 0.1 x^2 has its optimum at x = 0 (the max is 1 for all x).
    The largest grid sample is cos(distance to the grid), so the grid objective has local
    minima between grid points about 4e-5 above the optimum, where SLSQP stops; with the
    refined peak the objective is smooth and SCP reaches x = 0 from every start."""
    sig = _phase_signal()
    g = sig.grid
    prob = (
        Problem(1)
        .add_objective(sig.max())
        .add_objective(SmoothTerm(lambda x: 0.1 * x[0] ** 2, lambda x: np.array([0.2 * x[0]])))
    )
    starts = np.linspace(-0.04, 0.04, 10)
    stuck = 0
    for x0 in starts:
        res = solve(prob, [x0])
        assert res.success, res.message
        assert abs(res.x[0]) < 1e-8
        ref = scipy_minimize(
            lambda x: np.cos(g - x[0]).max() + 0.1 * x[0] ** 2,
            [x0],
            jac=lambda x: np.array([np.sin(g - x[0])[np.argmax(np.cos(g - x[0]))] + 0.2 * x[0]]),
            method="SLSQP",
            options={"ftol": 1e-12},
        )
        stuck += abs(ref.x[0]) > 1e-3
    assert stuck >= 5


def test_aggregation_constraint_bounds_the_continuous_peak():
    """min |x - x_ref|^2 s.t. max|s| <= 0.2 ends on the bound, measured on a fine grid."""
    sig = T.chebyshev_signal(4, 360)
    prob = Problem(4)
    prob.add_objective(SmoothTerm(lambda x: x @ x, lambda x: 2 * x))
    prob.add_constraint(AggregationConstraint(sig.maxabs(), ub=0.2))
    for backend in ("clarabel", "osqp"):
        res = solve(prob, np.zeros(4), backend=backend)
        assert res.success, res.message
        peak = np.abs(sig.fun(res.x, FINE)).max()
        assert abs(peak - 0.2) < 1e-9
        assert res.multipliers.constraints[0][0] > 0  # active upper bound


def test_ptp_and_min_aggregations():
    """max s - min s of a quartic in cos t (grid misses the extrema) and a min >= bound."""
    sig = T.chebyshev_signal(4, 360)
    prob = (
        Problem(4)
        .add_objective(sig.ptp())
        .add_objective(SmoothTerm(lambda x: 0.01 * x @ x, lambda x: 0.02 * x))
    )
    prob.add_constraint(AggregationConstraint(sig.min(), lb=-0.3))
    res = solve(prob, np.array([0.2, 0.1, -0.5, 0.0]))
    assert res.success, res.message
    v = sig.fun(res.x, FINE)
    assert abs(res.fun - (v.max() - v.min() + 0.01 * res.x @ res.x)) < 1e-10
    assert v.min() >= -0.3 - 1e-9
    # the same optimum from SLSQP on the epigraph form over a very fine grid
    fine = np.linspace(0, 2 * np.pi, 20001)[:-1]

    def cons(z):
        x, a, b = z[:4], z[4], z[5]
        s = sig.fun(x, fine)
        return np.concatenate([a - s, s - b, s + 0.3])

    def cjac(z):
        J = sig.jac(z[:4], fine)
        o, zc = np.ones((fine.size, 1)), np.zeros((fine.size, 1))
        return np.vstack([np.hstack([-J, o, zc]), np.hstack([J, zc, -o]), np.hstack([J, zc, zc])])

    z0 = np.concatenate([res.x, [v.max(), v.min()]])
    ref = scipy_minimize(
        lambda z: z[4] - z[5] + 0.01 * z[:4] @ z[:4],
        z0,
        jac=lambda z: np.concatenate([0.02 * z[:4], [1.0, -1.0]]),
        constraints=[{"type": "ineq", "fun": cons, "jac": cjac}],
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 300},
    )
    assert abs(ref.fun - res.fun) < 1e-8


def test_refined_peak_and_danskin_gradient():
    """The refined maximum of a smooth signal is the continuous one, and its gradient in x
    (the Jacobian at the peak) matches central differences of the continuous maximum."""
    sig = T.chebyshev_signal(4, 90)  # coarse grid: 4 degrees
    fam = Family(sig, (1,))
    x = np.array([0.1, 0.05, -0.9, 0.02])

    def cont_max(x):
        return sig.fun(x, FINE).max()

    ev = fam.values(x)
    assert abs(ev.value - cont_max(x)) < 1e-12
    assert ev.value > ev.s.max() + 1e-6  # the grid misses the peak
    fam.jacobians(x, ev)
    top = int(np.argmax(ev.ps))
    h = 1e-6
    fd = np.array([(cont_max(x + h * e) - cont_max(x - h * e)) / (2 * h) for e in np.eye(4)])
    np.testing.assert_allclose(ev.pJ[top], fd, atol=1e-6)


def test_concave_uses_are_refused():
    sig = T.chebyshev_signal(4, 36)
    with pytest.raises(ValueError, match="concave"):
        solve(Problem(4).add_objective(sig.max(), weight=-1.0), np.zeros(4))
    with pytest.raises(ValueError, match="not convex"):
        solve(Problem(4).add_constraint(AggregationConstraint(sig.max(), lb=0.1)), np.zeros(4))


def test_refinement_by_secant_when_no_second_derivative_is_given():
    base = T.chebyshev_signal(4, 90)
    sig = Signal(base.fun, base.jac, base.grid, dt=base.dt, period=2 * np.pi, name="secant")
    x = np.array([0.1, 0.05, -0.9, 0.02])
    ev = Family(sig, (1, -1)).values(x)
    assert abs(ev.value - np.abs(base.fun(x, FINE)).max()) < 1e-12


def test_unrefined_signal_solves_the_sampled_problem_with_row_generation():
    """Without dt the rows are the grid samples (720 candidates for 32 slots, so row
    generation runs): the answer is the optimum of the sampled problem, as SLSQP finds it
    on the epigraph form over the same grid."""
    base = T.chebyshev_signal(4, 360)
    g = base.grid
    sig = Signal(base.fun, base.jac, g, period=2 * np.pi, name="samples")
    res = solve(Problem(4).add_objective(sig.maxabs()), np.zeros(4), max_rows=32)
    assert res.success, res.message
    m = g.size

    def cons(z):
        s = base.fun(z[:4], g)
        return np.concatenate([z[4] - s, z[4] + s])

    def cjac(z):
        J = base.jac(z[:4], g)
        return np.vstack([np.hstack([-J, np.ones((m, 1))]), np.hstack([J, np.ones((m, 1))])])

    ref = scipy_minimize(
        lambda z: z[4],
        np.concatenate([np.zeros(4), [1.0]]),
        jac=lambda z: np.eye(5)[4],
        method="SLSQP",
        constraints=[{"type": "ineq", "fun": cons, "jac": cjac}],
        options={"ftol": 1e-14, "maxiter": 200},
    )
    assert ref.success
    assert abs(res.fun - ref.fun) < 1e-10
    assert abs(res.fun - np.abs(base.fun(res.x, g)).max()) < 1e-14  # the sampled maximum


OMEGA = 26.2  # crank speed [rad/s] (250 rpm, the study's baseline; MODEL.md)


def _slide_acceleration(m: int = 360) -> Signal:
    """a(theta; r, l) = -r w^2 (cos theta + (r/l) cos 2 theta) [m/s^2], the usual
    two-harmonic approximation of the crank-slider acceleration (as quoted in issue 3),
    with x = (r, l) [m]."""
    w2 = OMEGA**2
    return Signal(
        lambda x, t: -x[0] * w2 * (np.cos(t) + x[0] / x[1] * np.cos(2 * t)),
        lambda x, t: np.stack(
            [
                -w2 * (np.cos(t) + 2 * x[0] / x[1] * np.cos(2 * t)),
                w2 * (x[0] / x[1]) ** 2 * np.cos(2 * t),
            ],
            axis=1,
        ),
        np.arange(m) * 2 * np.pi / m + 0.3 * np.pi / m,  # no sample at TDC
        dt=lambda x, t: x[0] * w2 * (np.sin(t) + 2 * x[0] / x[1] * np.sin(2 * t)),
        d2t=lambda x, t: x[0] * w2 * (np.cos(t) + 4 * x[0] / x[1] * np.cos(2 * t)),
        period=2 * np.pi,
        name="slide acceleration",
    )


@pytest.mark.parametrize("backend", ["clarabel", "osqp"])
def test_crank_slider_shortest_rod_under_an_acceleration_cap(backend):
    """min l s.t. max|a| <= a_max, 50 mm <= r <= 80 mm, 150 mm <= l <= 600 mm, in SI units.
    For r/l < 1/4 the peak is at TDC, |a(0)| = r w^2 (1 + r/l), so r sits on its lower bound
    and l* = r / (a_max / (r w^2) - 1); the cap's multiplier is l*^2 / (r^2 w^2) and the
    bound's -lam w^2 (1 + 2 r/l) (stationarity of the Lagrangian)."""
    r, a_max = 0.05, 40.0
    l_star = r / (a_max / (r * OMEGA**2) - 1)
    prob = Problem(2, lb=np.array([0.05, 0.15]), ub=np.array([0.08, 0.6]))
    prob.add_objective(SmoothTerm(lambda x: x[1], lambda x: np.array([0.0, 1.0])))
    prob.add_constraint(AggregationConstraint(_slide_acceleration().maxabs(), ub=a_max))
    res = solve(prob, np.array([0.06, 0.25]), backend=backend)
    assert res.success, res.message
    np.testing.assert_allclose(res.x, [r, l_star], rtol=1e-9)
    lam = res.multipliers.constraints[0][0]
    np.testing.assert_allclose(lam, l_star**2 / (r**2 * OMEGA**2), rtol=1e-7)
    np.testing.assert_allclose(
        res.multipliers.bounds[0], -lam * OMEGA**2 * (1 + 2 * r / l_star), rtol=1e-7
    )
    assert res.multipliers.bounds[1] == pytest.approx(0.0, abs=1e-9)


def test_row_slots_grow_when_every_slot_holds_an_active_row():
    """With one slot per family to start, row generation doubles the slots until the five
    alternation rows of the Chebyshev optimum fit (they are all active there)."""
    x_star, f_star = T.chebyshev_optimum(4)
    sig = T.chebyshev_signal(4, 360)
    res = solve(Problem(4).add_objective(sig.maxabs()), np.zeros(4), max_rows=1)
    assert res.success, res.message
    np.testing.assert_allclose(res.x, x_star, atol=1e-9)
    assert res.history.rows[-1] >= 5


def test_cvxpy_and_direct_paths_agree_on_a_signal_problem():
    """Epigraph rows, an aggregation constraint with its elastic slack and a smooth term:
    the DPP cvxpy model and the direct path take the same iterates."""
    sig = T.chebyshev_signal(4, 360)
    c = np.array([0.3, -0.1, -0.4, 0.2])
    prob = Problem(4).add_objective(SmoothTerm(lambda x: (x - c) @ (x - c), lambda x: 2 * (x - c)))
    prob.add_constraint(AggregationConstraint(sig.maxabs(), ub=0.25))
    runs = [solve(prob, np.zeros(4), path=path) for path in ("direct", "cvxpy")]
    assert runs[0].success and runs[1].success
    assert runs[0].nit == runs[1].nit
    np.testing.assert_allclose(runs[0].history.x, runs[1].history.x, atol=1e-8)


@pytest.mark.parametrize("backend", ["clarabel", "osqp"])
def test_aggregation_constraint_with_a_smooth_offset(backend):
    """x1 + (max_t s - min_t s) <= 2 with s = x0 cos t + x1 sin t, whose peak-to-peak is
    2 |x|: the row is linearised in x1 and exact in the epigraph of the peak-to-peak.
    Against SLSQP on the closed form x1 + 2 |x| <= 2, optimum and multiplier."""
    grid = np.arange(360) * 2 * np.pi / 360
    sig = Signal(
        lambda x, t: x[0] * np.cos(t) + x[1] * np.sin(t),
        lambda x, t: np.stack([np.cos(t), np.sin(t)], axis=-1),
        grid,
        dt=lambda x, t: -x[0] * np.sin(t) + x[1] * np.cos(t),
        d2t=lambda x, t: -x[0] * np.cos(t) - x[1] * np.sin(t),
        period=2 * np.pi,
        name="circle",
    )
    obj = SmoothTerm(
        lambda x: (x[0] - 2) ** 2 + (x[1] - 2) ** 2,
        lambda x: np.array([2 * (x[0] - 2), 2 * (x[1] - 2)]),
    )
    off = SmoothTerm(lambda x: x[1], lambda x: np.array([0.0, 1.0]))
    prob = (
        Problem(2)
        .add_objective(obj)
        .add_constraint(AggregationConstraint(sig.ptp(), ub=2.0, offset=off, name="x1 + ptp"))
    )
    res = solve(prob, np.array([0.1, 0.1]), backend=backend)
    assert res.status is Status.CONVERGED, res.message
    ref = scipy_minimize(
        obj.fun,
        [0.1, 0.1],
        jac=obj.grad,
        method="SLSQP",
        constraints=[{"type": "ineq", "fun": lambda x: 2 - x[1] - 2 * np.hypot(*x)}],
        options={"ftol": 1e-14, "maxiter": 200},
    )
    np.testing.assert_allclose(res.x, ref.x, atol=1e-8)
    assert abs(res.x[1] + 2 * np.hypot(*res.x) - 2) < 1e-10  # active
    # KKT of the closed form: grad f = -lam grad g, g = x1 + 2|x|
    gg = np.array([0.0, 1.0]) + 2 * res.x / np.hypot(*res.x)
    lam = -obj.grad(res.x) @ gg / (gg @ gg)
    assert abs(res.multipliers.constraints[0][0] - lam) < 1e-6 * abs(lam)


def test_rows_of_an_unrefined_signal_keep_their_own_gradient_in_the_curvature_update():
    """The curvature update takes each signal row's gradient at the new point. A refined
    row follows its hill's peak (Danskin); a row of an unrefined signal is one grid sample
    of the discretised problem, so its gradient is the sample's own, even where a
    neighbouring sample became the local maximum. Borrowing the neighbour's gradient there
    (the old rule) put differences between two rows into the BFGS pair: on the servo
    profile's flat torque plateau the matrix grew to 1e9 and the steps to 1e-6."""
    from pressopt.scp.model import Model
    from pressopt.scp.solver import _row_grad

    m = 24
    grid = np.arange(m) * 2 * np.pi / m

    def fun(x, t):  # a signal whose x-gradient varies quickly with t
        return np.cos(t - x[0]) + x[1] * np.sin(5 * t)

    def jac(x, t):
        return np.stack([np.sin(t - x[0]), np.sin(5 * t)], axis=-1)

    sig = Signal(fun, jac, grid, period=2 * np.pi, name="samples")
    assert not sig.refine
    x = np.array([0.3, 0.05])
    model = Model(Problem(2).add_objective(sig.maxabs()), x, None)
    pt = model.calibrate(x)
    sg = np.concatenate([np.ones(m), -np.ones(m)])
    t = np.concatenate([grid, grid])
    got = _row_grad(model, pt, 0, t, sg)
    want = sg[:, None] * jac(x, t) * (model.D / model.fam_scale[0])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)


def test_families_of_one_signal_evaluated_together_equal_each_alone():
    """Family.evaluate (the max and min families of a peak to peak, one grid evaluation and
    one refinement) gives each family's peaks exactly as its own values() does."""
    sig = T.chebyshev_signal(4, 90)
    x = np.array([0.1, 0.05, -0.9, 0.02])
    fams = [Family(sig, (1,)), Family(sig, (-1,)), Family(sig, (1, -1))]
    together = Family.evaluate(fams, x)
    for fam, ev in zip(fams, together, strict=True):
        alone = fam.values(x)
        assert ev.value == alone.value
        for name in ("s", "pt", "psig", "ps", "pgrid"):
            np.testing.assert_array_equal(getattr(ev, name), getattr(alone, name))


def test_refinement_with_both_derivatives_from_one_call():
    """A signal's dt2 (both angle derivatives at once) refines to the same peaks as dt and
    d2t called one by one, with one callback call a Newton step; dt2 alone is refused."""
    base = T.chebyshev_signal(4, 90)
    calls = []

    def dt2(x, t):
        calls.append(t.size)
        return base.dt(x, t), base.d2t(x, t)

    sig = Signal(base.fun, base.jac, base.grid, dt=base.dt, d2t=base.d2t, dt2=dt2, period=2 * np.pi)
    x = np.array([0.1, 0.05, -0.9, 0.02])
    ev, ref = Family(sig, (1, -1)).values(x), Family(base, (1, -1)).values(x)
    np.testing.assert_array_equal(ev.pt, ref.pt)
    np.testing.assert_array_equal(ev.ps, ref.ps)
    assert calls
    with pytest.raises(ValueError, match="dt2 needs dt and d2t"):
        Signal(base.fun, base.jac, base.grid, dt2=dt2, period=2 * np.pi)


def test_acceleration_signal_dt2_is_its_dt_and_d2t():
    from pressopt.design.problem import DesignProblem, default_space
    from pressopt.model.press import Press

    prob = DesignProblem(
        Press(r=0.05, l=0.2, e=0.006, omega=26.0),
        default_space(Press(r=0.05, l=0.2, e=0.006, omega=26.0)),
    )
    sig = prob.acceleration_signal()
    x, t = prob.space.vector(prob.base), np.linspace(0.1, 6.0, 17)
    d1, d2 = sig.dt2(x, t)
    np.testing.assert_array_equal(d1, sig.dt(x, t))
    np.testing.assert_array_equal(d2, sig.d2t(x, t))
