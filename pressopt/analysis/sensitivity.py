"""Post-optimal sensitivity of the press design problem (MODEL.md, issue 5).

Four questions a designer asks of an optimum ``x*`` of a
:class:`~pressopt.design.problem.DesignProblem` solved by :func:`pressopt.scp.solve`:

* :func:`constraint_sensitivity` -- which constraints (and variable bounds) bind,
  their multipliers, and what relaxing each bound is worth ("relaxing the 1 %
  stroke tolerance to 1.1 % lowers f by ..."), checked by re-solving with the
  bound moved.
* :func:`parameter_sensitivity` -- how the optimal objective ``f*`` moves with a
  model parameter ``p`` (masses, friction coefficients, process force, target
  stroke, the crank-speed limits). Envelope theorem: at a KKT point
  ``(x*, lam*)``, ``df*/dp = dL/dp (x*, lam*) = df/dp + sum_i lam_i dc_i/dp``,
  partials at fixed ``x`` (for a maximum over the cycle: at its active peaks,
  weighted by their multipliers). The partials are exact, by the complex step
  in the parameter. Checked by central differences of re-solves.
* :func:`elasticities` -- the local influence ``(x_i / m) dm/dx_i`` of each
  design variable on each metric (the study's design-of-experiments question,
  answered exactly by the complex step in the design).
* :func:`morris_screening` -- a global screening over the design space (Morris
  elementary effects, as SALib computes them), with vectorised evaluation of the samples.

Multipliers follow :class:`pressopt.scp.Multipliers`: ``L = f + sum lam_i c_i +
sum nu_j x_j``, ``lam > 0`` at an active upper bound, ``lam < 0`` at an active
lower bound, so ``f*`` changes by ``-lam * delta`` when that bound moves out by
``delta``. Re-solves keep the problem's normalisation fixed (a new
normalisation would change ``f`` itself, not only its optimum).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, replace

import numpy as np
import numpy.typing as npt

from .._typing import Array
from ..design.measures import LIMITS, MEASURES
from ..design.problem import (
    ACTIVE_TOL,
    CONSTRAINTS,
    PEAK_POINTS,
    PEAK_XTOL,
    DesignProblem,
    DesignSpace,
)
from ..errors import StudyError, shown
from ..model.derivatives import COMPLEX_STEP
from ..model.dynamics import Friction
from ..model.loads import ProcessLoad
from ..model.press import Press, Station, gauss_legendre
from ..units import TWO_PI, UNITS

__all__ = [
    "ConstraintSensitivity",
    "ParameterSensitivity",
    "Elasticity",
    "MorrisIndex",
    "Parameter",
    "ScaledLoad",
    "constraint_sensitivity",
    "parameter_sensitivity",
    "parameter",
    "elasticities",
    "elasticity_records",
    "morris_screening",
    "trust_region_bound",
    "bound_derivative",
    "first_order_check",
    "FIRST_ORDER_TOL",
    "limit_gaps",
    "active_limits",
    "active_peaks",
    "peak_label",
    "peak_changes",
    "METRICS",
    "DEFAULT_PARAMETERS",
]

AT_RADIUS = 0.99  # a step of at least this fraction of the radius hit the trust region
RADIUS_COLLAPSED = 1e-8  # scaled trust radius below which the region binds any step
H = COMPLEX_STEP

#: text unit and label of each constraint kind (bounds are SI inside; a view of
#: :data:`pressopt.design.measures.LIMITS`)
#: limit kind -> (text unit, limit label) (a view of :data:`~pressopt.design.measures.LIMITS`)
LIMIT_DISPLAY = {k: (lim.text_unit, lim.limit_label) for k, lim in LIMITS.items()}
assert set(LIMIT_DISPLAY) == set(CONSTRAINTS)

#: signals of the constraints that the SCP form takes as maxima over the cycle (their SCP
#: signal's name and ``pick(press, theta)``: :attr:`pressopt.design.measures.ConstraintKind.signal`)
_SIGNALS: dict[str, tuple[str, Callable[[Press, Array], Array]]] = {
    k: lim.signal for k, lim in LIMITS.items() if lim.signal is not None
}


def _display(value: float, unit: str) -> float:
    return float(value) / UNITS[unit][0]


def _unit_text(unit: str) -> str:
    return "" if unit == "1" else (" %" if unit == "%" else f" {unit}")


# ----- the trust region ------------------------------------------------------------
def trust_region_bound(result) -> bool:
    """True if the solve ended with its last step on the trust region, not at a KKT point.

    The last step of a solve that stopped before its KKT test passed (iteration
    limit, collapsed radius) and filled the trust region was bounded by the
    region, not by the constraints: the QP's multipliers then carry the trust
    region's dual and are not KKT multipliers of the problem. Read from the
    history: the last logged step filled the radius it was taken with, or the
    radius collapsed (below ``RADIUS_COLLAPSED``, scaled). A converged solve (KKT
    residuals within ``result.tol``) has KKT multipliers whatever the radius.

    Parameters
    ----------
    result : pressopt.scp.SCPResult
        A finished solve: its status, KKT residuals, ``tol`` and iteration history.
    """
    from ..scp import Status

    h = result.history
    at_radius = False
    if len(h.radius) >= 2:  # entry i logs the step taken with the radius of entry i-1
        at_radius = bool(h.step[-1] >= AT_RADIUS * h.radius[-2] and h.step[-1] > 0)
    if len(h.radius) and h.radius[-1] < RADIUS_COLLAPSED:
        at_radius = True
    kkt_ok = result.status is Status.CONVERGED and result.kkt.stationarity <= result.tol
    return at_radius and not kkt_ok


def _kkt_point(result) -> bool:
    from ..scp import Status

    return result.status is Status.CONVERGED and result.kkt.max <= result.tol


def _check_result(problem: DesignProblem, result) -> None:
    """Raise unless ``result`` is a solve of ``problem.to_scp()`` (same f, same constraints)."""
    if np.shape(result.x) != (problem.n,):
        raise StudyError(
            f"result has {np.size(result.x)} design variables, the problem has "
            f"{problem.n} {problem.space.names}"
        )
    m = len(result.multipliers.constraints)
    if m != len(problem.constraints):
        raise StudyError(
            f"result has multipliers of {m} constraints, the problem has "
            f"{len(problem.constraints)} ({[c.kind for c in problem.constraints]}): solve "
            "problem.to_scp() without objective bounds"
        )
    f = problem.objective(np.asarray(result.x, dtype=float))
    if not abs(f - result.fun) <= 1e-9 * max(abs(f), 1.0):
        raise StudyError(
            f"result.fun = {result.fun:.10g} but the problem's objective at result.x is "
            f"{f:.10g}: the result is not a solve of problem.to_scp() (other weights or "
            "normalisation?)"
        )


def _resolve(problem: DesignProblem, x0, result, options: dict | None):
    """Re-solve a nearby problem from ``x0``, warm-started with the curvature of ``result``."""
    from ..scp import solve

    opts = {
        "backend": result.backend,
        "tol": result.tol,
        "warm_start": result if getattr(result, "hessian", None) is not None else None,
    }
    return solve(problem.to_scp(), np.asarray(x0, dtype=float), **(opts | dict(options or {})))


def _fixed(problem: DesignProblem, **changes) -> DesignProblem:
    """``problem.with_(...)`` with the normalisation of ``problem`` kept."""
    return problem.with_(normalisation=dict(problem.normalisation), **changes)


# ----- peaks of the cycle maxima ---------------------------------------------------------
def _signal(problem: DesignProblem, kind: str):
    name, pick = _SIGNALS[kind]
    return problem.response_signal(pick, name, problem.cycle_grid(), TWO_PI)


N_PEAK = 2880  # crank-angle grid that brackets the maximum of a cycle signal (1/8 deg)


def _refined_max(problem: DesignProblem, kind: str, x) -> tuple[float, float]:
    """Continuous maximum over the cycle of a signal constraint's signal, and its angle [rad].

    A 1/8-degree grid plus the press's kink angles (dead centres, load knots) as
    candidates, then the zoom search of :meth:`DesignProblem.peak` on the bracket of the
    best one (``PEAK_POINTS`` angles a round in one evaluation of the drive, until the
    bracket is below ``PEAK_XTOL``): process-load peaks are narrower than the problem's
    cycle grid.
    """
    x = np.asarray(x, dtype=float)
    pick = _SIGNALS[kind][1]
    p = problem.press(x)
    grid = np.linspace(0.0, TWO_PI, N_PEAK, endpoint=False)
    cand = np.concatenate([grid, np.atleast_1d(np.real(p.breakpoints()))])
    vals = np.real(pick(p, cand))
    k = int(np.argmax(vals))
    t0, best = float(cand[k]), float(vals[k])
    step = TWO_PI / N_PEAK
    lo, hi = t0 - step, t0 + step
    while hi - lo > PEAK_XTOL:
        ts = np.linspace(lo, hi, PEAK_POINTS)
        v = np.real(np.asarray(pick(p, ts), dtype=complex)).reshape(-1)
        v = np.where(np.isfinite(v), v, -np.inf)
        k = int(np.argmax(v))
        if v[k] > best:
            t0, best = float(ts[k]), float(v[k])
        lo, hi = ts[max(k - 1, 0)], ts[min(k + 1, PEAK_POINTS - 1)]

    # Newton on dT/dt = 0 (slope by the complex step in the angle, exact): the zoom's
    # point is only as good as a comparison of values, ~sqrt(rounding / curvature)
    # away from the peak, and Danskin's derivative needs the peak itself
    def slope(t):
        return float(np.imag(pick(p, np.array([t + 1j * H]))[0])) / H

    t, g = t0, slope(t0)
    for _ in range(8):
        d = 1e-7
        curv = (slope(t + d) - slope(t - d)) / (2 * d)
        if not curv < 0:
            break
        t_new = t - g / curv
        if abs(t_new - t0) > step:
            break
        g_new = slope(t_new)
        if abs(g_new) >= abs(g):
            break
        t, g = t_new, g_new
    v = float(np.real(pick(p, np.array([t]))[0]))
    if v >= best - 1e-12 * abs(best):
        t0, best = t, v
    return best, t0 % TWO_PI


def _batch_max(p: Press, pick, k: int) -> Array:
    """Maxima over the cycle of ``pick(p, theta)`` for a batch of ``k`` designs.

    The best of a 1/8-degree grid and the kink angles per design, then safeguarded
    Newton steps on the slope (complex step in the angle), all designs at once.
    """
    grid = np.linspace(0.0, TWO_PI, N_PEAK, endpoint=False)
    bp = np.real(np.broadcast_to(p.breakpoints(), (k, p.breakpoints().shape[-1])))
    cand = np.concatenate([np.broadcast_to(grid, (k, grid.size)), bp], axis=-1)
    vals = np.real(pick(p, cand))
    i = np.argmax(vals, axis=-1)
    t = np.take_along_axis(cand, i[:, None], -1)
    best = np.take_along_axis(vals, i[:, None], -1)
    t0, step, d = t.copy(), TWO_PI / N_PEAK, 1e-7

    def slope(tt):
        return np.imag(pick(p, tt + 1j * H)) / H

    for _ in range(8):
        g = slope(t)
        curv = (slope(t + d) - slope(t - d)) / (2 * d)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_new = np.where(curv < 0, t - g / curv, t)
        t_new = np.clip(t_new, t0 - step, t0 + step)
        v = np.real(pick(p, t_new))
        up = v > best
        t, best = np.where(up, t_new, t), np.where(up, v, best)
    return best[:, 0]


def _constraint_peaks(problem: DesignProblem, result) -> dict[int, tuple[Array, Array]]:
    """Active peaks ``(t, y)`` of each signal constraint (index in problem.constraints).

    Families of the SCP model come objective first, then the constraints in order;
    each signal constraint owns one family, found by its signal's name.
    """
    peaks = list(result.multipliers.peaks)
    out, start = {}, 0
    for i, spec in enumerate(problem.constraints):
        if spec.kind not in _SIGNALS:
            continue
        name = _SIGNALS[spec.kind][0]
        for j in range(start, len(peaks)):
            if peaks[j].signal == name:
                out[i] = (np.asarray(peaks[j].t), np.asarray(peaks[j].value))
                start = j + 1
                break
        else:
            out[i] = (np.zeros(0), np.zeros(0))
    return out


def _constraint_value(problem: DesignProblem, spec, x) -> Array:
    """Components of a constraint at ``x`` as the SCP form sees them (refined maxima)."""
    if spec.kind in _SIGNALS:
        return np.array([_refined_max(problem, spec.kind, x)[0]])
    fun = problem.constraint_function(spec)
    return np.atleast_1d(np.real(np.asarray(fun(problem.press(np.asarray(x, dtype=float))))))


# ----- which limits bind -----------------------------------------------------------------
def bound_derivative(problem: DesignProblem, result, bound: tuple[int, str]) -> float:
    """``df*/db`` of one limit from the multipliers of ``result``: the slope of its price curve.

    One sign convention for every limit: ``b`` is the limit's own value (a constraint's
    bound, a variable's bound), and the derivative is that of the optimal objective
    with respect to it. An active upper limit (``g <= b``, ``x <= ub``) has a slope
    ``<= 0`` (raising it relaxes), an active lower limit (``g >= b``, ``x >= lb``) a
    slope ``>= 0``; the two-sided stroke tolerance ``|dev| <= b`` a slope ``<= 0``
    whichever side binds. An inactive limit has slope 0.

    Parameters
    ----------
    problem : DesignProblem
        The problem that ``result`` solves.
    result : pressopt.scp.SCPResult
        A solve of ``problem.to_scp()``.
    bound : (int, str)
        ``(i, "constraint")`` for ``problem.constraints[i]``, or ``(j, "lower" | "upper")``
        for the bound of free variable ``j``.
    """
    k, side = bound
    if side == "constraint":
        lam = np.atleast_1d(np.asarray(result.multipliers.constraints[k], dtype=float))
        lp, ln = float(np.maximum(lam, 0.0).sum()), float(np.minimum(lam, 0.0).sum())
        if problem.constraints[k].kind == "stroke_tolerance":  # hi = +bound, lo = -bound
            return -lp + ln
        return -(lp if problem.constraints[k].upper else ln)
    nu = float(np.asarray(result.multipliers.bounds, dtype=float)[k])
    return -nu if (nu < 0) == (side == "lower") and nu != 0 else 0.0


def limit_gaps(problem: DesignProblem, x) -> dict[str, float]:
    """The slack of every limit at ``x`` relative to its scale [1] (< 0: violated).

    Names: the constraint kinds (their tightest component; maxima over the cycle as
    refined peaks), and ``<variable>_min`` / ``<variable>_max`` for the bounds of the
    free variables (relative to the variable's scale). A limit with a gap of at most
    :data:`ACTIVE_TOL` is active.
    """
    x = np.asarray(x, dtype=float)
    out = {}
    for spec in problem.constraints:
        g = _constraint_value(problem, spec, x)
        lo, hi = problem.constraint_bounds(spec)
        scale = abs(spec.bound) if spec.bound != 0 else max(float(np.max(np.abs(g))), 1e-300)
        out[spec.kind] = float(np.min(np.minimum(hi - g, g - lo))) / scale
    for xi, v in zip(x, problem.space.free, strict=True):
        out[f"{v.name}_min"] = float(xi - v.lower) / v.ref
        out[f"{v.name}_max"] = float(v.upper - xi) / v.ref
    return out


def active_limits(problem: DesignProblem, x) -> tuple[str, ...]:
    """Names of the limits active at ``x`` (:func:`limit_gaps` at most ``ACTIVE_TOL``)."""
    return tuple(k for k, g in limit_gaps(problem, x).items() if g <= ACTIVE_TOL)


PEAK_TOL = 1e-6  # a peak row carries at least this fraction of its family's multiplier sum
PEAK_MATCH = np.radians(10.0)  # peaks of one family closer than this are the same peak


def active_peaks(result) -> tuple[tuple[str, float, float, float], ...]:
    """The peak rows of the cycle maxima (objective and constraints) at ``result``.

    ``(signal, sigma, t, share)``: the signal's name, +1 for a maximum and -1 for a
    minimum of it, the crank angle [rad] and the row's share of its family's
    multipliers. A peak binds when its share is at least :data:`PEAK_TOL`; the rows
    that do not bind are candidates (other local extremes the solver watched). A new
    binding peak of a maximum over the cycle (the peak acceleration moving from TDC to
    BDC, the cumulative work's minimum jumping to another angle) changes the active set
    as a new constraint does.
    """
    out = []
    for pk in result.multipliers.peaks:
        v = np.asarray(pk.value, dtype=float)
        if not v.size:
            continue
        total = float(v.sum())
        for t, sg, vi in zip(np.asarray(pk.t), np.asarray(pk.sigma), v, strict=True):
            out.append(
                (pk.signal, float(sg), float(t) % TWO_PI, float(vi) / total if total > 0 else 0.0)
            )
    return tuple(sorted(out))


def peak_label(peak) -> str:
    """``"maximum of slide acceleration [m/s^2] at 359 deg"``."""
    signal, sigma, t = peak[:3]
    return f"{'maximum' if sigma > 0 else 'minimum'} of {signal} at {np.degrees(t):.0f} deg"


def _angle(a: float, b: float) -> float:
    return abs((a - b + np.pi) % TWO_PI - np.pi)


def peak_changes(before, after) -> tuple[list, list]:
    """Binding peaks that leave and that enter from ``before`` to ``after``
    (:func:`active_peaks` of two neighbouring solves).

    A binding peak of ``after`` is matched to the nearest row of the same signal and
    sign in ``before`` (within :data:`PEAK_MATCH`): it enters when that row did not bind
    (another local extreme took over) or when there is none; and the other way round
    for a peak that leaves. A peak that only moved is no change.
    """

    def binds(p):
        return p[3] >= PEAK_TOL

    def partner(p, rows):
        near = [
            q for q in rows if q[0] == p[0] and q[1] == p[1] and _angle(p[2], q[2]) <= PEAK_MATCH
        ]
        return min(near, key=lambda q: _angle(p[2], q[2])) if near else None

    def new(src, dst):
        out = []
        for p in filter(binds, dst):
            q = partner(p, src)
            if q is None or not binds(q):
                out.append(p)
        return out

    return new(after, before), new(before, after)


# ----- constraint sensitivity ----------------------------------------------------------
@dataclass(frozen=True)
class ConstraintSensitivity:
    """What one constraint or variable bound costs at an optimum.

    Attributes
    ----------
    name : str
        Constraint kind, or ``"<variable> lower|upper bound"``.
    kind : str
        Constraint kind, or ``"lower_bound"`` / ``"upper_bound"``.
    bound : float
        The limit [SI]; ``display_bound`` in ``display_unit``.
    value : float
        The constraint's value at ``x*`` nearest to the limit [SI] (the variable,
        for a bound).
    active : bool
        The value is within ``ACTIVE_TOL`` of the limit (relative to its scale).
    multiplier : float
        Sum of the multipliers of its components [units of f per SI unit of the
        bound]; ``multipliers`` holds them one by one.
    delta : float
        How far the limit is moved out for the prediction [SI]: ``relax`` times
        the limit's magnitude (the variable's scale for a zero bound).
    predicted : float
        First-order change of the optimal objective, ``-lam * delta`` [units of f].
    sentence : str
        The prediction in physical units.
    resolved : float or None
        The change of the optimal objective found by re-solving with the limit moved
        (``verify=True``); ``resolved_success`` is that solve's ``success`` and
        ``resolved_design`` the change of each free variable of the optimum [SI].
    agreement : float or None
        ``|predicted - resolved| / |resolved|``, with ``|resolved|`` at least
        ``NOISE * |f*|`` (a re-solve's noise: an inactive limit agrees).
    violated : bool
        The value is beyond the limit by more than ``ACTIVE_TOL`` of its scale (for a
        maximum over the cycle: the continuous peak, which a solver's sampled
        signal can miss).
    trust_region_bound : bool
        The solve ended on its trust region: the multipliers are not KKT multipliers.
    kkt : bool
        The result is a KKT point within its tolerance (the multipliers are exact).
    slope : float
        ``df*/db``, the slope of the limit's price curve at ``b`` (one sign convention for
        every limit, :func:`bound_derivative`): ``predicted = slope * (new - old)``.
    first_order : str or None
        With a re-solve: ``"reliable"``, ``"curved"`` (the re-solve differs from the
        first-order change by more than :data:`FIRST_ORDER_TOL` of it) or
        ``"active-set change"`` (a limit or a cycle peak enters or leaves the active set
        within the move: the multiplier holds only up to the change).
    second_order : float or None
        ``resolved - predicted``: what first order misses at the checked move.
    changes : tuple of str
        The limits and peaks that enter or leave within the move.
    check : str
        The prediction beside the re-solve, in words (empty without a re-solve).
    """

    name: str
    kind: str
    bound: float
    display_bound: float
    display_unit: str
    value: float
    active: bool
    multiplier: float
    multipliers: tuple[float, ...]
    delta: float
    predicted: float
    sentence: str
    resolved: float | None = None
    resolved_success: bool | None = None
    agreement: float | None = None
    resolved_design: dict[str, float] | None = None
    violated: bool = False
    trust_region_bound: bool = False
    kkt: bool = True
    slope: float = np.nan
    first_order: str | None = None
    second_order: float | None = None
    changes: tuple[str, ...] = ()
    check: str = ""


FIRST_ORDER_TOL = 0.05  # a re-solve more than 5 % off the first-order change: the curve bends


def first_order_check(
    problem: DesignProblem,
    result,
    moved: DesignProblem,
    resolved,
    rec: ConstraintSensitivity,
    success: bool | None = None,
) -> ConstraintSensitivity:
    """``rec`` with the re-solve ``resolved`` (of ``moved``, the problem with the limit at
    its checked move) and the context that says whether first order can be trusted.

    The multiplier is the slope at the limit; the re-solve is the curve's value at the
    move. First order is flagged ``"active-set change"`` when the active set of the
    re-solve (limits, :func:`active_limits`, and binding cycle peaks,
    :func:`active_peaks`) differs from that of the optimum, ``"curved"`` when the two
    changes differ by more than :data:`FIRST_ORDER_TOL`, else ``"reliable"``.
    """
    fstar = float(result.fun)
    d = float(resolved.fun) - fstar
    pred = float(rec.predicted)
    before = active_limits(problem, result.x)
    after = active_limits(moved, resolved.x)
    leave_p, enter_p = peak_changes(active_peaks(result), active_peaks(resolved))
    changes = tuple(
        [f"{n} enters" for n in after if n not in before]
        + [f"{n} leaves" for n in before if n not in after]
        + [f"{peak_label(p)} enters" for p in enter_p]
        + [f"{peak_label(p)} leaves" for p in leave_p]
    )
    agree = _relative_agreement(pred, d, NOISE * abs(fstar))
    if changes:
        flag = "active-set change"
    elif agree > FIRST_ORDER_TOL:
        flag = "curved"
    else:
        flag = "reliable"
    unit = rec.display_unit
    new = rec.bound + (rec.delta if _relaxes_up(problem, rec) else -rec.delta)
    where = f"{_display(new, unit):.6g}{_unit_text(unit)}" if unit in UNITS else f"{new:.6g}"
    per = f" per {unit}" if unit in UNITS and unit != "1" else ""
    slope = rec.slope * UNITS[unit][0] if unit in UNITS else rec.slope
    text = (
        f"slope df*/db = {slope:+.4g}{per}; at {where} first order gives {pred:+.4g}, "
        f"the re-solve {d:+.4g}"
    )
    if abs(d) <= NOISE * abs(fstar) and abs(pred) <= NOISE * abs(fstar):
        text += " (both nothing: the limit does not bind)"
    else:
        text += f" (first order off by {100 * agree:.2g} %"
        if flag == "reliable":
            text += ")"
        elif flag == "curved":
            text += ": NOT RELIABLE, the curve bends within the move)"
        else:
            text += (
                ": NOT RELIABLE, the active set changes within the move: "
                + "; ".join(changes)
                + ")"
            )
    if success is False or (success is None and not resolved.success):
        text += " (re-solve failed)"
    return replace(
        rec,
        resolved=d,
        resolved_success=bool(resolved.success if success is None else success),
        agreement=agree,
        first_order=flag,
        second_order=d - pred,
        changes=changes,
        check=text,
    )


def _relaxes_up(problem: DesignProblem, rec: ConstraintSensitivity) -> bool:
    """True if relaxing ``rec``'s limit raises its value (an upper limit)."""
    if rec.kind == "upper_bound":
        return True
    if rec.kind == "lower_bound":
        return False
    return next(c for c in problem.constraints if c.kind == rec.kind).upper


NOISE = 1e-9  # relative level of f* below which a re-solved change is solver noise


def _named(problem: DesignProblem, v) -> dict[str, float]:
    return dict(zip(problem.space.names, map(float, v), strict=True))


def _relative_agreement(pred: float, resolved: float, floor: float) -> float:
    """``|pred - resolved| / max(|resolved|, floor)``: ``floor`` is the noise of a re-solve,
    so that a zero sensitivity (inactive limit) re-solved as noise agrees."""
    return abs(pred - resolved) / max(abs(resolved), floor)


def constraint_sensitivity(
    problem: DesignProblem,
    result,
    relax: float = 0.1,
    verify: bool = True,
    *,
    kinds: Sequence[str] | None = None,
    bounds: bool = True,
    solve_options: dict | None = None,
) -> list[ConstraintSensitivity]:
    """Activity, multiplier and value of each constraint and active variable bound at ``x*``.

    Parameters
    ----------
    problem : DesignProblem
        The problem that ``result`` solves.
    result : pressopt.scp.SCPResult
        A solve of ``problem.to_scp()`` (multipliers in the order of
        ``problem.constraints``).
    relax : float
        Relative move of each limit for the prediction and the re-solve, > 0: the
        limit moves out by ``relax * |bound|`` (1 % -> 1.1 % for 0.1), or by
        ``relax`` times the variable's scale for a bound at zero.
    verify : bool
        Re-solve with each limit moved, from ``x*``, and record the change and the
        agreement.
    kinds : sequence of str, optional
        Report only these constraint kinds (default: every constraint).
    bounds : bool
        Also report the active variable bounds.
    solve_options : dict, optional
        Keyword arguments of :func:`pressopt.scp.solve` for the re-solves
        (default: the result's back end and tolerance).

    Returns
    -------
    list of ConstraintSensitivity
        One per constraint (problem order), then one per active variable bound.
    """
    if not (np.isfinite(relax) and relax > 0):
        raise StudyError(f"relax must be a finite number > 0, got {shown(relax)}")
    _check_result(problem, result)
    have = [c.kind for c in problem.constraints]
    unknown = sorted(set(kinds or ()) - set(have))
    if unknown:
        raise StudyError(f"kinds {unknown} are not constraints of the problem; it has {have}")
    x = np.asarray(result.x, dtype=float)
    tr = trust_region_bound(result)
    kkt = _kkt_point(result)
    fstar = float(result.fun)
    out = []
    for i, spec in enumerate(problem.constraints):
        if kinds is not None and spec.kind not in kinds:
            continue
        lam = np.atleast_1d(np.asarray(result.multipliers.constraints[i], dtype=float))
        g = _constraint_value(problem, spec, x)
        lo, hi = problem.constraint_bounds(spec)
        gap = np.minimum(hi - g, g - lo)
        j = int(np.argmin(gap))
        scale = abs(spec.bound) if spec.bound != 0 else max(float(np.max(np.abs(g))), 1e-300)
        active = bool(gap[j] <= ACTIVE_TOL * scale)
        violated = bool(gap[j] < -ACTIVE_TOL * scale)
        delta = relax * scale
        # the limit moves out: hi by +delta (if finite), lo by -delta (if finite)
        dhi = delta if np.isfinite(hi) else 0.0
        dlo = -delta if np.isfinite(lo) else 0.0
        pred = -float(np.sum(np.maximum(lam, 0.0) * dhi + np.minimum(lam, 0.0) * dlo))
        new_bound = spec.bound + delta if spec.upper else spec.bound - delta
        unit, label = LIMIT_DISPLAY[spec.kind]
        rec = dict(
            name=spec.kind,
            kind=spec.kind,
            bound=float(spec.bound),
            display_bound=_display(spec.bound, unit),
            display_unit=unit,
            value=float(g[j]),
            active=active,
            multiplier=float(lam.sum()),
            multipliers=tuple(map(float, lam)),
            delta=float(delta),
            predicted=pred,
            trust_region_bound=tr,
            kkt=kkt,
            violated=violated,
            slope=bound_derivative(problem, result, (i, "constraint")),
        )
        rec["sentence"] = _sentence(
            label, spec.bound, new_bound, unit, pred, fstar, active, g[j], tr, kkt
        )
        if violated:
            rec["sentence"] += (
                f" [at x* the {label} is {_display(g[j], unit):.6g}"
                f"{_unit_text(unit)}, beyond its limit]"
            )
        if verify:
            specs = list(problem.constraints)
            specs[i] = replace(spec, bound=new_bound)
            moved = _fixed(problem, constraints=specs)
            res = _resolve(moved, x, result, solve_options)
            rec["resolved_design"] = _named(problem, res.x - x)
            out.append(first_order_check(problem, result, moved, res, ConstraintSensitivity(**rec)))
            continue
        out.append(ConstraintSensitivity(**rec))
    if bounds:
        out += _bound_sensitivity(problem, result, relax, verify, solve_options, tr, kkt)
    return out


def _bound_sensitivity(problem, result, relax, verify, solve_options, tr, kkt):
    x = np.asarray(result.x, dtype=float)
    fstar = float(result.fun)
    nu = np.asarray(result.multipliers.bounds, dtype=float)
    out = []
    for j, v in enumerate(problem.space.free):
        for side, b in (("lower", v.lower), ("upper", v.upper)):
            if abs(x[j] - b) > ACTIVE_TOL * v.ref:
                continue
            lam = nu[j] if (nu[j] < 0) == (side == "lower") else 0.0
            delta = relax * (abs(b) if b != 0 else v.ref)
            new = b - delta if side == "lower" else b + delta
            if v.name in ("r", "l", "omega") and new <= 0:
                raise StudyError(
                    f"relax = {shown(relax)} moves the lower bound of {v.name} to "
                    f"{v.display(new):.6g} {v.unit}, which must stay > 0"
                )
            pred = -lam * (new - b)
            label = f"{side} bound of {v.name}"
            rec = dict(
                name=f"{v.name} {side} bound",
                kind=f"{side}_bound",
                bound=float(b),
                display_bound=v.display(b),
                display_unit=v.unit,
                value=float(x[j]),
                active=True,
                multiplier=float(lam),
                multipliers=(float(lam),),
                delta=float(delta),
                predicted=float(pred),
                trust_region_bound=tr,
                kkt=kkt,
                sentence=_sentence(label, b, new, v.unit, pred, fstar, True, x[j], tr, kkt),
                slope=bound_derivative(problem, result, (j, side)),
            )
            if verify:
                var = replace(v, **{side: new})
                space = DesignSpace(
                    [var if w.name == v.name else w for w in problem.space.variables]
                )
                moved = _fixed(problem, space=space)
                res = _resolve(moved, x, result, solve_options)
                rec["resolved_design"] = _named(problem, res.x - x)
                out.append(
                    first_order_check(problem, result, moved, res, ConstraintSensitivity(**rec))
                )
                continue
            out.append(ConstraintSensitivity(**rec))
    return out


def _sentence(label, old, new, unit, pred, fstar, active, value, tr, kkt) -> str:
    u = _unit_text(unit)
    move = f"relaxing the {label} from {_display(old, unit):.6g} to {_display(new, unit):.6g}{u}"
    if not active:
        text = (
            f"{label} is inactive ({_display(value, unit):.6g}{u} against the limit "
            f"{_display(old, unit):.6g}{u}): {move} changes the optimum by nothing to "
            "first order"
        )
    elif pred == 0:
        text = f"{move} leaves f unchanged to first order (weakly active)"
    else:
        verb = "lowers" if pred < 0 else "raises"
        rel = abs(pred) / abs(fstar) * 100 if fstar else np.inf
        text = f"{move} {verb} f by {abs(pred):.4g} ({rel:.3g} % of f* = {fstar:.6g})"
    if tr:
        text += (
            " [the trust region, not a constraint, bound the last step: this is not a KKT "
            "multiplier]"
        )
    elif not kkt:
        text += " [the solve did not reach a KKT point: the multiplier is approximate]"
    return text


# ----- parameters of the model ---------------------------------------------------------
class ScaledLoad(ProcessLoad):
    """A process load scaled by a factor (real or complex, for the complex step).

    Parameters
    ----------
    load : ProcessLoad
        The load to scale.
    factor : float or complex
        Multiplies the force at every height [1], real part > 0.
    """

    def __init__(self, load: ProcessLoad, factor):
        if not np.real(factor) > 0:
            raise StudyError(f"load scale factor must be > 0, got {shown(factor)}")
        base = load._load if isinstance(load, ScaledLoad) else load
        factor = factor * (load._factor if isinstance(load, ScaledLoad) else 1.0)
        self._load, self._factor = base, factor
        self.name, self.kind = base.name, base.kind
        self.heights, self.forces = base.heights, base.forces
        self._c = base._c

    def profile(self) -> tuple[Array, Array]:
        """The knots [m] and the piecewise-cubic coefficients of the load, times the factor."""
        heights, coef = self._load.profile()
        return heights, self._factor * coef

    def force(self, h) -> Array:
        """Force on the slide at heights ``h`` above BDC, times the factor [N]."""
        return self._factor * self._load.force(h)

    def dforce(self, h) -> Array:
        """dF/dh, times the factor [N/m]."""
        return self._factor * self._load.dforce(h)

    @property
    def work(self):
        """Process work of one down-stroke, times the factor [J]."""
        return self._factor * self._load.work

    @property
    def peak_force(self) -> float:
        """Largest force of the profile, times the factor's real part [N]."""
        return float(np.real(self._factor)) * self._load.peak_force


@dataclass(frozen=True)
class Parameter:
    """A model parameter of a design problem: how to read it and how to set it.

    Attributes
    ----------
    name : str
    unit : str
        Its SI unit.
    value : float
        Its nominal value in the problem [SI].
    scale : float
        Typical magnitude (for a relative step when the value is zero) [SI].
    set : callable ``set(problem, value) -> DesignProblem``
        The problem with the parameter set to ``value`` (real or complex); the
        normalisation is kept.
    bound : (int, str) or None
        For a variable bound: the variable's index and ``"lower"``/``"upper"``
        (``df*/dp = -nu``); for a constraint bound: ``(index, "constraint")``.
    companion : str or None
        Parameter perturbed along with a friction coefficient in the complex step
        (see :func:`parameter_sensitivity`).
    """

    name: str
    unit: str
    value: float
    scale: float
    set: Callable[[DesignProblem, object], DesignProblem]
    bound: tuple[int, str] | None = None
    companion: str | None = None


_MASS_UNITS = {
    "crank": "kg",
    "rod": "kg",
    "slide": "kg",
    "flywheel": "kg*m^2",
    "crank_ref_length": "m",
    "rod_ref_length": "m",
}
_FRICTION_UNITS = {f.name: ("m" if f.name.endswith("radius") else "1") for f in fields(Friction)}
DEFAULT_PARAMETERS = (
    "masses.slide",
    "masses.rod",
    "friction.guide",
    "friction.crank_pin",
    "load_scale",
    "target_stroke",
    "omega_min",
    "omega_max",
)
_PARAMETER_HELP = (
    "masses.<crank|rod|slide|flywheel|...>, friction.<field>, "
    "peak_force[k] (station k's peak process force), load_scale (every "
    "station's load), target_stroke, <variable>_min, <variable>_max, "
    "bound.<constraint kind>"
)


def _set_field(problem, group: str, name: str, value):
    obj = getattr(problem.base, group)
    return _fixed(problem, base=problem.base.with_(**{group: replace(obj, **{name: value})}))


def _scale_stations(problem, which, factor):
    stations = tuple(
        Station(ScaledLoad(st.load, factor), st.index, st.name)
        if (k in which and st.load is not None)
        else st
        for k, st in enumerate(problem.base.stations)
    )
    return _fixed(problem, base=problem.base.with_(stations=stations))


def parameter(problem: DesignProblem, name: str) -> Parameter:
    """The :class:`Parameter` called ``name`` in ``problem`` (names: DEFAULT_PARAMETERS and
    ``masses.<field>``, ``friction.<field>``, ``peak_force[k]``, ``bound.<kind>``)."""
    base = problem.base
    if name.startswith(("masses.", "friction.")) and not isinstance(base, Press):
        raise StudyError(
            f"parameter {name!r} is a field of the crank–slider press; a link "
            "drive's masses and friction are options of its template"
        )
    if name.startswith("masses."):
        f = name.split(".", 1)[1]
        if f not in _MASS_UNITS:
            raise StudyError(f"unknown parameter {name!r}: masses fields are {sorted(_MASS_UNITS)}")
        v = getattr(base.masses, f)
        if v is None:
            raise StudyError(f"parameter {name!r} is None in the base press (a fixed mass)")
        return Parameter(
            name,
            _MASS_UNITS[f],
            float(np.real(v)),
            abs(float(np.real(v))) or 1.0,
            lambda pr, val, f=f: _set_field(pr, "masses", f, val),
        )
    if name.startswith("friction."):
        f = name.split(".", 1)[1]
        if f not in _FRICTION_UNITS:
            raise StudyError(
                f"unknown parameter {name!r}: friction fields are {sorted(_FRICTION_UNITS)}"
            )
        v = float(np.real(getattr(base.friction, f)))
        return Parameter(
            name,
            _FRICTION_UNITS[f],
            v,
            abs(v) or 1.0,
            lambda pr, val, f=f: _set_field(pr, "friction", f, val),
            companion=_companion(base),
        )
    if name.startswith("peak_force[") and name.endswith("]"):
        try:
            k = int(name[len("peak_force[") : -1])
        except ValueError:
            raise StudyError(
                f"parameter {name!r}: write peak_force[k] with a station index k"
            ) from None
        if not 0 <= k < len(base.stations) or base.stations[k].load is None:
            raise StudyError(
                f"parameter {name!r}: station index must be in "
                f"[0, {len(base.stations) - 1}] and the station must carry a load"
            )
        F0 = base.stations[k].load.peak_force
        return Parameter(
            name, "N", F0, F0, lambda pr, val, k=k, F0=F0: _scale_stations(pr, {k}, val / F0)
        )
    if name == "load_scale":
        ks = set(range(len(base.stations)))
        return Parameter(name, "1", 1.0, 1.0, lambda pr, val: _scale_stations(pr, ks, val))
    if name == "target_stroke":
        idx = [i for i, c in enumerate(problem.constraints) if c.kind == "stroke_tolerance"]
        if not idx:
            raise StudyError("parameter 'target_stroke' needs a stroke_tolerance constraint")
        i = idx[0]
        spec = problem.constraints[i]
        T0 = spec.target if spec.target is not None else float(np.real(base.stroke))

        def set_target(pr, val, i=i):
            specs = list(pr.constraints)
            specs[i] = replace(specs[i], target=val)
            return _fixed(pr, constraints=specs)

        return Parameter(name, "m", float(T0), float(T0), set_target)
    if name.startswith("bound."):
        kind = name.split(".", 1)[1]
        idx = [i for i, c in enumerate(problem.constraints) if c.kind == kind]
        if not idx:
            raise StudyError(
                f"parameter {name!r}: the problem has no constraint {kind!r}; it "
                f"has {[c.kind for c in problem.constraints]}"
            )
        i = idx[0]

        def set_bound(pr, val, i=i):
            specs = list(pr.constraints)
            specs[i] = replace(specs[i], bound=float(np.real(val)))
            return _fixed(pr, constraints=specs)

        b = float(problem.constraints[i].bound)
        return Parameter(name, CONSTRAINTS[kind], b, abs(b) or 1.0, set_bound, (i, "constraint"))
    for side, suffix in (("lower", "_min"), ("upper", "_max")):
        if name.endswith(suffix):
            var = name[: -len(suffix)]
            names = problem.space.names
            if var not in names:
                break
            j = names.index(var)
            v = problem.space.free[j]

            def set_var(pr, val, var=var, side=side):
                vs = [
                    replace(w, **{side: float(np.real(val))}) if w.name == var else w
                    for w in pr.space.variables
                ]
                return _fixed(pr, space=DesignSpace(vs))

            b = v.lower if side == "lower" else v.upper
            return Parameter(name, UNITS[v.unit][1], float(b), v.ref, set_var, (j, side))
    raise StudyError(
        f"unknown parameter {name!r}; known: {_PARAMETER_HELP} (free variables: "
        f"{problem.space.names})"
    )


def _companion(base: Press) -> str | None:
    """A mass that makes the frictionless reactions complex in a friction complex step.

    The friction fixed point measures its convergence of imaginary parts against
    the imaginary part of the frictionless reactions; with only a friction
    coefficient perturbed that is zero, so a mass is perturbed along with it and
    its own derivative subtracted (both are exact complex steps).
    """
    for f in ("slide", "rod", "crank"):
        if getattr(base.masses, f) > 0:
            return f"masses.{f}"
    return None


class _Complex(DesignProblem):
    """A design problem whose objective keeps the imaginary part of a complex parameter."""

    def _value_grad(self, fun, x, grad):
        return complex(np.asarray(fun(self.press(x)))), None


def _as_complex(problem: DesignProblem) -> _Complex:
    return _Complex(**{f.name: getattr(problem, f.name) for f in fields(DesignProblem)})


def _lagrangian_value(problem: DesignProblem, x, lam, peaks) -> complex:
    """``f(x) + sum lam_i c_i(x)`` at fixed ``x``, keeping complex parts of parameters.

    Signal constraints contribute their active peaks ``sum y_k s(x, t_k)``.
    """
    pc = _as_complex(problem)
    val = complex(pc.objective(x))
    press = problem.press(x)
    for i, spec in enumerate(problem.constraints):
        if spec.kind in _SIGNALS:
            t, y = peaks.get(i, (np.zeros(0), np.zeros(0)))
            if t.size:
                val += complex(np.sum(y * np.asarray(_SIGNALS[spec.kind][1](press, t))))
            continue
        c = np.atleast_1d(np.asarray(problem.constraint_function(spec)(press)))
        val += complex(np.sum(lam[i] * c))
    return val


def _partial(problem, par: Parameter, x, lam, peaks) -> float:
    """``dL/dp`` at fixed ``(x, lam)`` by the complex step in ``p``."""
    c = np.complex128
    if par.companion is None:
        v = _lagrangian_value(par.set(problem, c(par.value + 1j * H)), x, lam, peaks)
        return float(np.imag(v)) / H
    comp = parameter(problem, par.companion)
    both = comp.set(par.set(problem, c(par.value + 1j * H)), c(comp.value + 1j * H))
    only = comp.set(problem, c(comp.value + 1j * H))
    return (
        float(
            np.imag(_lagrangian_value(both, x, lam, peaks))
            - np.imag(_lagrangian_value(only, x, lam, peaks))
        )
        / H
    )


@dataclass(frozen=True)
class ParameterSensitivity:
    """Sensitivity of the optimal objective to one model parameter.

    Attributes
    ----------
    name, unit : str
        The parameter and its SI unit.
    value : float
        Its nominal value [SI].
    derivative : float
        ``df*/dp`` by the envelope theorem [units of f per SI unit of p].
    elasticity : float
        ``(p / f*) df*/dp`` [1]: the relative change of ``f*`` per relative change
        of ``p``.
    step : float or None
        Parameter step of the verifying central difference [SI].
    resolved : float or None
        ``(f*(p + step) - f*(p - step)) / (2 step)`` from two re-solves.
    resolved_success : bool or None
    agreement : float or None
        ``|derivative - resolved| / |resolved|``, with ``|resolved|`` at least
        ``NOISE * |f*| / step`` (a re-solve's noise).
    design_derivative : dict or None
        ``dx*/dp`` of each free variable from the same re-solves (central
        differences) [SI unit of x per SI unit of p].
    """

    name: str
    unit: str
    value: float
    derivative: float
    elasticity: float
    step: float | None = None
    resolved: float | None = None
    resolved_success: bool | None = None
    agreement: float | None = None
    design_derivative: dict[str, float] | None = None


def parameter_sensitivity(
    problem: DesignProblem,
    result,
    parameters: Sequence[str | Parameter] = DEFAULT_PARAMETERS,
    verify: bool = True,
    rel_step: float = 1e-3,
    *,
    solve_options: dict | None = None,
) -> list[ParameterSensitivity]:
    """Post-optimal sensitivities ``df*/dp`` by the envelope theorem, checked by re-solves.

    At a KKT point ``(x*, lam*)`` with the active set unchanged for small
    changes of ``p``, ``df*/dp = dL/dp = df/dp + sum_i lam_i dc_i/dp`` with the
    partials at fixed ``x*`` (no re-solve). The partials are exact: the complex
    step ``Im L(x*, p + i h) / h`` through the whole model. For a friction
    coefficient a mass is stepped along with it and its own partial subtracted
    (the friction iteration's convergence test needs the frictionless reactions
    to carry an imaginary part). Variable and constraint bounds enter through
    their multipliers, ``df*/db = -nu`` (``-lam``).

    Parameters
    ----------
    problem : DesignProblem
        The problem that ``result`` solves.
    result : pressopt.scp.SCPResult
        A solve of ``problem.to_scp()``.
    parameters : sequence of str or Parameter
        See :func:`parameter` for the names; default :data:`DEFAULT_PARAMETERS`
        (those the problem does not have are skipped).
    verify : bool
        Check each derivative against central differences of re-solves from ``x*``,
        step ``rel_step * |p|`` (``rel_step`` times the parameter's scale when p = 0).
    rel_step : float
        Relative step of the verification, in (0, 0.1].
    solve_options : dict, optional
        Keyword arguments of :func:`pressopt.scp.solve` for the re-solves.

    Returns
    -------
    list of ParameterSensitivity
    """
    if not (np.isfinite(rel_step) and 0 < rel_step <= 0.1):
        raise StudyError(f"rel_step must be in (0, 0.1], got {rel_step!r}")
    _check_result(problem, result)
    x = np.asarray(result.x, dtype=float)
    fstar = float(result.fun)
    lam = [np.atleast_1d(np.asarray(v, dtype=float)) for v in result.multipliers.constraints]
    peaks = _constraint_peaks(problem, result)
    pars = []
    for p in parameters:
        if isinstance(p, Parameter):
            pars.append(p)
            continue
        try:
            pars.append(parameter(problem, p))
        except StudyError:
            if p in DEFAULT_PARAMETERS and parameters is DEFAULT_PARAMETERS:
                continue  # a default the problem does not have
            raise
    out = []
    for par in pars:
        if par.bound is None:
            d = _partial(problem, par, x, lam, peaks)
        else:
            d = bound_derivative(problem, result, par.bound)
        rec = dict(
            name=par.name,
            unit=par.unit,
            value=par.value,
            derivative=float(d),
            elasticity=float(par.value / fstar * d) if fstar else np.nan,
        )
        if verify:
            step = rel_step * (abs(par.value) or par.scale)
            up = _resolve(par.set(problem, par.value + step), x, result, solve_options)
            dn = _resolve(par.set(problem, par.value - step), x, result, solve_options)
            rec["step"] = float(step)
            rec["resolved"] = float((up.fun - dn.fun) / (2 * step))
            rec["resolved_success"] = bool(up.success and dn.success)
            rec["design_derivative"] = _named(problem, (up.x - dn.x) / (2 * step))
            rec["agreement"] = _relative_agreement(
                rec["derivative"], rec["resolved"], NOISE * abs(fstar) / step
            )
        out.append(ParameterSensitivity(**rec))
    return out


# ----- local influence of the design variables --------------------------------------------
def _energy_fun(field: str):
    def fun(p):
        E = p.energy()
        return E.efficiency if field == "efficiency" else getattr(E, field)

    return fun


def _geometry_fun(field: str):
    return lambda p: getattr(p, field)


def _peak_metric(kind: str):
    def value_grad(problem, x):
        val, t = _refined_max(problem, kind, x)
        pick = _SIGNALS[kind][1]
        v, g = problem.jacobian(lambda p: pick(p, np.array([t]))[..., 0], x)
        return float(v), g

    return value_grad


def _jac_metric(fun):
    def value_grad(problem, x):
        v, g = problem.jacobian(fun, x)
        return float(v), g

    return value_grad


def _term_metric(key):
    def value_grad(problem, x):
        v, g = problem.objective_terms(x)[key]
        return float(v), np.asarray(g)

    return value_grad


def _objective_metric(problem, x):
    return float(problem.objective(x)), np.asarray(problem.objective_gradient(x))


def _impact_speed(problem, x):
    h = problem.contact_height()

    def fun(p):
        th = p.downstroke_angle(np.array([h]))
        return (p.slide_derivatives(th, 1)[1] * np.asarray(p.omega)[..., None])[..., 0]

    return _jac_metric(fun)(problem, x)


def _exact_metric(how: str, arg: str) -> Callable:
    """The exact value and gradient ``(problem, x) -> (m, dm/dx)`` of
    :attr:`pressopt.design.measures.Measure.exact`."""
    if how == "objective":
        return _objective_metric
    if how == "term":
        return _term_metric(arg)
    if how == "press":
        return _jac_metric(_geometry_fun(arg))
    if how == "energy":
        return _jac_metric(_energy_fun(arg))
    if how == "peak":
        return _peak_metric(arg)
    if how == "impact":
        return _impact_speed
    raise ValueError(f"unknown way {how!r} of an exact metric")  # pragma: no cover


#: metric name -> (SI unit, exact value and gradient ``(problem, x) -> (m, dm/dx)``): the
#: measures of :data:`pressopt.design.measures.MEASURES` with an exact gradient, the objective first
METRICS: dict[str, tuple[str, Callable]] = {
    m.name: (m.unit, _exact_metric(*m.exact))
    for m in sorted(MEASURES.values(), key=lambda m: m.name != "objective")
    if m.exact is not None
}
DEFAULT_METRICS = (
    "objective",
    "delta_a",
    "delta_v",
    "p_loss",
    "stroke",
    "peak_torque",
    "peak_bearing_force",
    "input_work",
    "efficiency",
)


@dataclass(frozen=True)
class Elasticity:
    """Local influence of the design variables on one metric at a design.

    Attributes
    ----------
    metric, unit : str
        The metric and its SI unit.
    value : float
        The metric at the design [SI].
    gradient : dict
        ``dm/dx_i`` per free variable [SI unit of m per SI unit of x_i].
    elasticity : dict
        ``(x_i / m) dm/dx_i`` [1]: relative change of the metric per relative
        change of the variable (zero for a variable at zero, e.g. phi = 0).
    range_effect : dict
        ``(Delta_i / m) dm/dx_i`` [1] with ``Delta_i`` the variable's scale (the
        width of its bounds): the relative change over the design space, to first
        order, comparable between variables whatever their values.
    """

    metric: str
    unit: str
    value: float
    gradient: dict[str, float]
    elasticity: dict[str, float]
    range_effect: dict[str, float]


def elasticities(
    problem: DesignProblem, x=None, metrics: Sequence[str] = DEFAULT_METRICS
) -> list[Elasticity]:
    """Normalised local influence of each free design variable on each metric.

    Exact: objectives by their Danskin gradients, maxima over the cycle at their
    refined peaks, everything else by the complex step in the design.

    Parameters
    ----------
    problem : DesignProblem
        The problem: its free variables, base design and model.
    x : array_like, shape (n,), optional
        The design [SI]; default the base design.
    metrics : sequence of str
        Names in :data:`METRICS`.

    Returns
    -------
    list of Elasticity
        One per metric.
    """
    x = problem.space.vector(problem.base) if x is None else np.asarray(x, dtype=float)
    if x.shape != (problem.n,):
        raise StudyError(
            f"x has shape {x.shape}, the problem has {problem.n} free variables "
            f"{problem.space.names}"
        )
    bad = [m for m in metrics if m not in METRICS]
    if bad:
        raise StudyError(f"unknown metrics {bad}; known: {sorted(METRICS)}")
    names = problem.space.names
    ref = problem.space.scale
    out = []
    for m in metrics:
        unit, value_grad = METRICS[m]
        v, g = value_grad(problem, x)
        g = np.asarray(g, dtype=float).reshape(problem.n)
        with np.errstate(divide="ignore", invalid="ignore"):
            el = x * g / v
            rng = ref * g / v
        out.append(
            Elasticity(
                m,
                unit,
                float(v),
                dict(zip(names, map(float, g), strict=True)),
                dict(zip(names, map(float, el), strict=True)),
                dict(zip(names, map(float, rng), strict=True)),
            )
        )
    return out


def elasticity_records(
    problem: DesignProblem,
    designs: dict[str, npt.ArrayLike],
    metrics: Sequence[str] = DEFAULT_METRICS,
) -> list[dict]:
    """Flat table of :func:`elasticities` at several designs (e.g. baseline and optimum).

    Parameters
    ----------
    problem : DesignProblem
        The problem: its free variables and model.
    designs : dict
        ``{label: x}``, each ``x`` of shape ``(n,)`` [SI].
    metrics : sequence of str
        Names in :data:`METRICS`.

    Returns
    -------
    list of dict
        One row per design, metric and variable: ``at, metric, unit, variable,
        metric_value, derivative, value`` (the elasticity) and ``range_effect``.
    """
    rows = []
    for label, x in designs.items():
        for e in elasticities(problem, x, metrics):
            for v in problem.space.names:
                rows.append(
                    {
                        "at": label,
                        "metric": e.metric,
                        "unit": e.unit,
                        "variable": v,
                        "metric_value": e.value,
                        "derivative": e.gradient[v],
                        "value": e.elasticity[v],
                        "range_effect": e.range_effect[v],
                    }
                )
    return rows


# ----- global screening ---------------------------------------------------------------
N_SCREEN = 1440  # crank-angle grid of the batch metrics of the screening


def _batch_metrics(problem: DesignProblem, X: Array, metrics: Sequence[str]) -> dict[str, Array]:
    """Metrics of a batch of designs ``X`` (k, n), vectorised over the batch.

    ``delta_a`` and ``delta_v`` on grids (relative error of order
    ``(2 pi / N_SCREEN)^2``: smooth kinematics); peak torque and bearing force
    refined by :func:`_batch_max` (their process-load peaks are narrow); energies
    exact (``Press.energy``).
    """
    p = problem.press(X)
    th = np.linspace(0.0, TWO_PI, N_SCREEN, endpoint=False)
    out: dict[str, Array] = {}
    need = set(metrics)
    terms = {}
    if need & {"delta_a", "objective"}:
        terms["delta_a"] = np.max(np.abs(p.kinematics(th).a), axis=-1)
    if need & {"delta_v", "objective"}:
        lo, hi = problem.window
        tw = np.linspace(lo, hi, 241)
        v = p.kinematics(tw).v
        gx, gw = gauss_legendre(24)
        vq = p.kinematics(0.5 * (lo + hi) + 0.5 * (hi - lo) * gx).v
        terms["delta_v"] = (v.max(axis=-1) - v.min(axis=-1)) / np.sum(
            0.5 * gw * np.abs(vq), axis=-1
        )
    energy_keys = {
        "p_loss",
        "objective",
        "input_work",
        "motor_work",
        "friction_work",
        "flywheel_energy",
        "efficiency",
    }
    if need & energy_keys:
        E = p.energy()
        terms["p_loss"] = E.friction_work + E.flywheel_energy
        for k in ("input_work", "motor_work", "friction_work", "flywheel_energy"):
            out[k] = np.real(getattr(E, k))
        out["efficiency"] = np.real(E.efficiency)
    for key, kind in (("peak_torque", "torque_max"), ("peak_bearing_force", "bearing_force_max")):
        if key in need:
            out[key] = _batch_max(p, _SIGNALS[kind][1], X.shape[0])
    out |= terms
    if "objective" in need:
        out["objective"] = sum(
            w * terms[k] / problem.normalisation[k] for k, w in problem.weights.items()
        )
    if "stroke" in need:
        out["stroke"] = p.stroke
    if "time_ratio" in need:
        out["time_ratio"] = p.time_ratio
    if "max_pressure_angle" in need:
        out["max_pressure_angle"] = p.max_pressure_angle
    if "impact_speed" in need:
        thc = p.downstroke_angle(np.array([problem.contact_height()]))
        out["impact_speed"] = (p.slide_derivatives(thc, 1)[1] * np.asarray(p.omega)[..., None])[
            ..., 0
        ]
    k = X.shape[0]
    return {
        m: np.broadcast_to(np.real(np.asarray(out[m], dtype=complex)), (k,)).astype(float)
        for m in metrics
    }


@dataclass(frozen=True)
class MorrisIndex:
    """Morris elementary-effect statistics of one design variable on one metric.

    Attributes
    ----------
    metric, variable : str
    mu, mu_star, sigma, mu_star_conf : float
        The statistics of the elementary effects (:func:`morris_analyze`), in units of
        the metric per unit fraction of the variable's range (the sampling is on the unit
        cube).
    mu_star_rel : float
        ``mu_star`` over the mean ``|m|`` of the samples [1].
    """

    metric: str
    variable: str
    mu: float
    mu_star: float
    sigma: float
    mu_star_conf: float
    mu_star_rel: float


#: the standard normal quantile of a two-sided 95 % interval, scipy.stats.norm.ppf(0.975)
Z_95 = 1.959963984540054
MORRIS_RESAMPLES = 100  # bootstrap resamples of mu_star_conf (SALib's default)


def morris_sample(lower: Array, upper: Array, n_trajectories: int, num_levels: int, seed) -> Array:
    """Morris' one-at-a-time trajectories on a ``num_levels`` grid of the box
    ``[lower, upper]``, shape ``(n_trajectories * (n + 1), n)``.

    Morris (1991), Technometrics 33, 161-174: each trajectory starts at a random grid
    point ``x*`` (levels ``0 .. 1 - delta`` in steps of ``1 / (num_levels - 1)``,
    ``delta = num_levels / (2 (num_levels - 1))``) and moves each variable once by
    ``+-delta``, in a random order. The draws are SALib's (``SALib.sample.morris.sample``
    without groups or optimised trajectories, SALib 1.6): one ``numpy`` generator from
    ``seed``, and per trajectory the order (a shuffled identity), the directions and the
    start, in that sequence; so the samples are SALib's to the last bit
    (tests/test_sensitivity.py) without importing SALib, which brings pandas and
    scipy.stats (about 1 s) to a run.
    """
    rng = np.random.default_rng(seed)
    k = lower.size
    delta = num_levels / (2.0 * (num_levels - 1))
    grid = np.linspace(0, 1 - delta, int(num_levels / 2))
    B = np.tril(np.ones([k + 1, k], dtype=int), -1)
    J = np.ones((k + 1, k))
    out = np.empty((n_trajectories, k + 1, k))
    for i in range(n_trajectories):
        P = np.eye(k, k)
        rng.shuffle(P)
        D = np.diag(rng.choice([-1, 1], k))
        x_star = rng.choice(grid, k)
        out[i] = x_star + (delta / 2.0) * (np.matmul(np.matmul(2.0 * B, P.T) - J, D) + J)
    X = out.reshape(n_trajectories * (k + 1), k)
    return X * (upper - lower) + lower


def morris_analyze(X: Array, y: Array, num_levels: int, seed) -> dict[str, Array]:
    """``mu``, ``mu_star``, ``sigma`` and ``mu_star_conf`` of the elementary effects of
    the trajectories ``X`` (:func:`morris_sample`) with outputs ``y``, per variable.

    The elementary effect of variable ``j`` in a trajectory is ``(y(x_j + delta) -
    y(x_j)) / delta`` (on the unit cube); ``mu`` and ``mu_star`` are the mean effect and
    mean absolute effect over the trajectories (Campolongo, Cariboni & Saltelli (2007),
    Environ. Model. Softw. 22, 1509), ``sigma`` the standard deviation (``ddof = 1``) and
    ``mu_star_conf`` the half-width of the 95 % bootstrap interval of ``mu_star``. As
    ``SALib.analyze.morris.analyze`` (SALib 1.6, unscaled, ungrouped, 100 resamples from
    a generator seeded by ``seed``), operation for operation.
    """
    rng = np.random.default_rng(seed)
    k = X.shape[1]
    delta = num_levels / (2.0 * (num_levels - 1))
    r = y.size // (k + 1)
    Xt, yt = X.reshape(r, k + 1, k), y.reshape(r, k + 1)
    dX = Xt[:, 1:, :] - Xt[:, :-1, :]  # (r, k steps, k variables): one moves per step
    var = np.argmax(dX != 0, axis=2)
    up = np.take_along_axis(dX, var[..., None], 2)[..., 0] > 0
    hi = np.where(up, yt[:, 1:], yt[:, :-1])  # y where the variable is high, and low
    lo = np.where(up, yt[:, :-1], yt[:, 1:])
    rows = np.arange(r)[:, None]
    y_hi, y_lo = np.empty((r, k)), np.empty((r, k))
    y_hi[rows, var], y_lo[rows, var] = hi, lo
    ee = (y_hi.T - y_lo.T) / delta  # (k, r), laid out as SALib's
    conf = np.empty(k)
    for j in range(k):
        idx = rng.integers(r, size=(MORRIS_RESAMPLES, r))
        conf[j] = Z_95 * np.average(np.abs(ee[j][idx]), axis=1).std(ddof=1)
    return {
        "mu": np.average(ee, 1),
        "mu_star": np.average(np.abs(ee), 1),
        "sigma": np.std(ee, axis=1, ddof=1),
        "mu_star_conf": conf,
    }


def morris_screening(
    problem: DesignProblem,
    metrics: Sequence[str] = ("delta_a",),
    n_trajectories: int = 20,
    num_levels: int = 4,
    seed: int | None = None,
) -> list[MorrisIndex]:
    """Global screening of the free design variables by the Morris method.

    Samples ``n_trajectories * (n + 1)`` designs on a ``num_levels`` grid of the
    design space and evaluates them in one vectorised batch.

    Parameters
    ----------
    problem : DesignProblem
        The problem: its free variables, whose bounds span the sampled space, and model.
    metrics : sequence of str
        Names in :data:`METRICS` (``impact_speed`` needs a loaded station).
    n_trajectories : int
        Number of Morris trajectories, >= 2.
    num_levels : int
        Grid levels per variable, even and >= 2.
    seed : int, optional
        Seed of the sampling and of the bootstrap of ``mu_star_conf``.

    Returns
    -------
    list of MorrisIndex
        Per metric, per free variable.
    """
    if not (isinstance(n_trajectories, int | np.integer) and n_trajectories >= 2):
        raise StudyError(f"n_trajectories must be an integer >= 2, got {n_trajectories!r}")
    if not (isinstance(num_levels, int | np.integer) and num_levels >= 2 and num_levels % 2 == 0):
        raise StudyError(f"num_levels must be an even integer >= 2, got {num_levels!r}")
    bad = [m for m in metrics if m not in METRICS]
    if bad:
        raise StudyError(f"unknown metrics {bad}; known: {sorted(METRICS)}")
    space = problem.space
    fixed_width = [v.name for v in space.free if not v.upper > v.lower]
    if fixed_width:
        raise StudyError(f"variables {fixed_width} have equal bounds: fix them for screening")
    X = morris_sample(space.lower, space.upper, n_trajectories, num_levels, seed)
    Y = _batch_metrics(problem, X, metrics)
    out = []
    for m in metrics:
        y = Y[m]
        Si = morris_analyze(X, y, num_levels, seed)
        scale = float(np.mean(np.abs(y)))
        for i, name in enumerate(space.names):
            out.append(
                MorrisIndex(
                    m,
                    name,
                    float(Si["mu"][i]),
                    float(Si["mu_star"][i]),
                    float(Si["sigma"][i]),
                    float(Si["mu_star_conf"][i]),
                    float(Si["mu_star"][i]) / scale if scale else np.nan,
                )
            )
    return out
