"""The constraint explorer: price curves of the limits of a design problem.

A *price curve* is the optimal objective ``f*(b)`` of a
:class:`~pressopt.design.problem.DesignProblem` as one of its limits ``b`` moves (a
constraint's bound, or a free variable's bound), traced by warm-started continuation
from the optimum in both directions. Along it: the design ``x*(b)``, the measures,
the slope ``df*/db`` from the multipliers (:func:`pressopt.analysis.sensitivity.bound_derivative`,
one sign convention for every limit), the limits and cycle peaks that bind, and the
*active-set changes* between points (another limit becomes active, one leaves, a
peak of a maximum over the cycle moves to another angle), each named and located.
Where tightening makes the problem infeasible, the curve ends at the *boundary*: the
tightest feasible value of the limit, found by a minimum-violation solve (the limit's
own function minimised subject to the other limits), with the design there.

Every point is a solve of its own problem (:func:`pressopt.scp.solve`), kept only if
it is a KKT point within the solver's tolerance. :func:`check_branch` re-solves a point
cold from several starts (no lower objective: the continuation did not follow a worse
branch); :meth:`PriceCurve.fd_slopes` compares the curve's finite-difference slope
with the multipliers away from active-set changes.

The tracing of one direction is sequential (each point starts from the one before);
the directions and the limits are independent, which is how the command line splits
them into tasks (``pressopt explore``)::

    curve = price_curve(problem, result, limit(problem, "feed_window_min"), n=21)
    curve.changes        # [ActiveSetChange(at=..., enter=(...), leave=(...)), ...]
    curve.boundary       # Boundary(bound=..., x=..., fun=...) or None
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .._typing import Array
from ..design.problem import ACTIVE_TOL as ACTIVE_TOL
from ..design.problem import DesignProblem
from ..errors import PressoptError, StudyError
from ..units import UNITS
from .sensitivity import (
    LIMIT_DISPLAY,
    active_peaks,
    bound_derivative,
    limit_gaps,
    parameter,
    peak_changes,
    peak_label,
)

__all__ = [
    "Limit",
    "CurvePoint",
    "ActiveSetChange",
    "Boundary",
    "PriceCurve",
    "limit",
    "default_limits",
    "plan",
    "trace",
    "boundary",
    "price_curve",
    "check_branch",
    "slope_check",
    "merge",
]

N_POINTS = 21  # points of a curve, the optimum included
SPAN = 2.0  # default range: the limit divided and multiplied by this (half to twice)
CONTINUATION_ITER = 40  # iteration cap of a continuation step (a cold solve is retried)
BRANCH_TOL = 1e-7  # relative drop of f* that a cold start must beat to be a better branch
FD_AGREE = 0.02  # the curve's finite-difference slope against the multiplier (the issue)
PREDICT_TOL = 1e-4  # scaled error of the predictor at the last point below which it is
# the first start of the next (one step from it then reaches the tolerance, measured on the
# paper study: from 3e-5 in one step to 1e-10; from 1e-3 two or three steps, as from the
# previous design)


# ----- limits ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Limit:
    """One limit of a design problem whose value can move.

    Attributes
    ----------
    name : str
        The constraint kind, or ``<variable>_min`` / ``<variable>_max``.
    label : str
        For people: ``"minimum feed window"``, ``"lower bound of omega"``.
    kind : {"constraint", "lower", "upper"}
    index : int
        Index in ``problem.constraints``, or of the variable in ``problem.space.free``.
    bound : float
        Its value in the problem [SI].
    unit : str
        Display unit (a key of :data:`pressopt.units.UNITS`).
    tighten : float
        +1 when a larger value tightens the problem (``g >= b``, ``x >= lb``), -1 when a
        smaller one does (``g <= b``, ``x <= ub``, ``|dev| <= b``).
    domain : (float, float)
        The values the limit can take [SI] (a tolerance stays positive, a lower bound of
        r, l or omega too).
    scale : float
        Its typical magnitude [SI]: ``|bound|``, or the variable's scale for a zero bound.
    """

    name: str
    label: str
    kind: str
    index: int
    bound: float
    unit: str
    tighten: float
    domain: tuple[float, float]
    scale: float

    @property
    def parameter(self) -> str:
        """Its name as a :func:`pressopt.analysis.sensitivity.parameter`."""
        return f"bound.{self.name}" if self.kind == "constraint" else self.name

    def display(self, value: float) -> float:
        """``value`` [SI] in the display unit."""
        return float(value) / UNITS[self.unit][0]

    def set(self, problem: DesignProblem, value: float) -> DesignProblem:
        """The problem with this limit at ``value`` (normalisation kept)."""
        return parameter(problem, self.parameter).set(problem, float(value))

    def slope(self, problem: DesignProblem, result) -> float:
        """``df*/db`` from the multipliers of ``result`` (a solve of ``problem``)."""
        side = "constraint" if self.kind == "constraint" else self.kind
        return bound_derivative(problem, result, (self.index, side))

    def value_of(self, problem: DesignProblem, x) -> float:
        """The limit's function at ``x`` (the constraint's tightest component; the variable)."""
        x = np.asarray(x, dtype=float)
        if self.kind != "constraint":
            return float(x[self.index])
        spec = problem.constraints[self.index]
        g = np.real(np.atleast_1d(np.asarray(problem.constraint_values(x)[spec.kind])))
        if spec.kind == "stroke_tolerance":
            return float(np.max(np.abs(g)))
        return float(np.max(g) if spec.upper else np.min(g))


def limit(problem: DesignProblem, name: str) -> Limit:
    """The :class:`Limit` called ``name``: a constraint kind or ``<variable>_min|_max``."""
    kinds = [c.kind for c in problem.constraints]
    if name in kinds:
        i = kinds.index(name)
        spec = problem.constraints[i]
        unit, label = LIMIT_DISPLAY[spec.kind]
        unit = "1" if unit == "%" else unit
        upper = spec.upper
        b = float(spec.bound)
        lo, hi = -np.inf, np.inf
        if spec.kind == "stroke_tolerance" or spec.kind in (
            "rod_ratio_min",
            "load_under_curve",
            "bearing_force_max",
            "rated_force_min",
            "strokes_per_minute_min",
        ):
            lo = 0.0
        if spec.kind in ("feed_window_min", "pressure_angle_max"):
            lo, hi = 0.0, 2 * np.pi if spec.kind == "feed_window_min" else np.pi / 2
        unit = "%" if spec.kind == "stroke_tolerance" else unit
        return Limit(
            name,
            label,
            "constraint",
            i,
            b,
            unit,
            -1.0 if upper else 1.0,
            (lo, hi),
            abs(b) if b != 0 else 1.0,
        )
    for side, suffix in (("lower", "_min"), ("upper", "_max")):
        if name.endswith(suffix) and name[: -len(suffix)] in problem.space.names:
            j = problem.space.names.index(name[: -len(suffix)])
            v = problem.space.free[j]
            b = float(v.lower if side == "lower" else v.upper)
            positive = v.name in ("r", "l", "omega")
            if side == "lower":
                dom = (0.0 if positive else -np.inf, float(v.upper))
            else:
                dom = (float(v.lower), np.inf)
            return Limit(
                name,
                f"{side} bound of {v.name}",
                side,
                j,
                b,
                v.unit,
                1.0 if side == "lower" else -1.0,
                dom,
                abs(b) if b != 0 else v.ref,
            )
    free = [f"{n}_min, {n}_max" for n in problem.space.names]
    raise StudyError(
        f"unknown limit {name!r}; the problem's limits are its constraints "
        f"{kinds} and the bounds of its free variables ({', '.join(free)})"
    )


def default_limits(problem: DesignProblem, x, extra: Sequence[str] = ()) -> list[Limit]:
    """Every limit active at ``x`` (the optimum), then those of ``extra`` not among them."""
    gaps = limit_gaps(problem, x)
    names = [k for k, g in gaps.items() if g <= ACTIVE_TOL]
    names += [n for n in extra if n not in names]
    return [limit(problem, n) for n in names]


# ----- results -----------------------------------------------------------------------------
@dataclass(frozen=True)
class CurvePoint:
    """One point of a price curve: the optimum of the problem with the limit at ``bound``.

    Attributes
    ----------
    bound : float
        The limit's value [SI].
    x : ndarray, shape (n,)
        The optimal design there [SI].
    fun : float
        ``f*(bound)``.
    slope : float
        ``df*/db`` from the multipliers [units of f per SI unit of the limit]; NaN at a
        boundary point (the multiplier grows without bound there).
    status : str
        The solve's :class:`~pressopt.scp.Status` name (``"BOUNDARY"`` for the boundary).
    success : bool
        The solve converged to a feasible point.
    kkt : float
        Its largest KKT residual (scaled, as the solver's ``tol``).
    nit : int
        Iterations of the solve.
    wall : float
        Its wall time [s].
    active : tuple of str
        The limits active there (:func:`pressopt.analysis.sensitivity.active_limits`).
    peaks : tuple
        The binding cycle peaks ``(signal, sigma, t)``
        (:func:`~pressopt.analysis.sensitivity.active_peaks`).
    gaps : dict
        Relative slack of every limit.
    prices : dict
        ``df*/db`` of every limit with a non-zero multiplier.
    metrics : dict
        The measures of the design (:meth:`DesignProblem.metrics`) [SI].
    kind : str
        ``"optimum"`` (the start of the curve), ``"grid"``, or ``"boundary"``.
    message : str
    """

    bound: float
    x: Array
    fun: float
    slope: float
    status: str
    success: bool
    kkt: float
    nit: int
    wall: float
    active: tuple[str, ...] = ()
    peaks: tuple = ()
    gaps: dict[str, float] = field(default_factory=dict)
    prices: dict[str, float] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)
    kind: str = "grid"
    message: str = ""


@dataclass(frozen=True)
class ActiveSetChange:
    """The active set differs between two neighbouring points of a curve.

    ``lo, hi`` bracket the change [SI of the limit]; ``at`` is its estimate (where the
    slack of an entering limit, extrapolated from its side, reaches zero; else the
    middle). ``enter`` and ``leave`` name the limits and peaks.
    """

    lo: float
    hi: float
    at: float
    enter: tuple[str, ...]
    leave: tuple[str, ...]

    @property
    def text(self) -> str:
        """The change in words: which limits become active and which leave the set."""
        parts = []
        if self.enter:
            parts.append(
                ", ".join(self.enter)
                + (" becomes" if len(self.enter) == 1 else " become")
                + " active"
            )
        if self.leave:
            parts.append(
                ", ".join(self.leave)
                + (" leaves" if len(self.leave) == 1 else " leave")
                + " the active set"
            )
        return "; ".join(parts)


@dataclass(frozen=True)
class Boundary:
    """The tightest feasible value of a limit (the end of its curve on the tight side).

    ``bound`` [SI] is the extreme of the limit's function subject to every other limit,
    found from ``x`` (the design there, where ``fun`` is the objective). ``status`` and
    ``message`` are those of the minimum-violation solve; ``success`` that it converged.
    """

    bound: float
    x: Array
    fun: float
    success: bool
    status: str
    message: str
    nit: int
    wall: float


@dataclass
class PriceCurve:
    """The price curve of one limit: points sorted by the limit's value.

    Attributes
    ----------
    limit : Limit
    points : list of CurvePoint
        Sorted by ``bound``; the optimum is among them (``kind == "optimum"``) and the
        boundary, if reached, is the last point on the tight side (``kind == "boundary"``).
    boundary : Boundary or None
        Set when tightening reached infeasibility inside the requested range.
    changes : list of ActiveSetChange
    checks : dict
        ``{index of a point: branch check}`` (:func:`check_branch`).
    requested : (float, float)
        The range asked for [SI].
    timing : dict
        ``trace`` wall time of the continuation solves (both directions, boundary
        included) and ``nit`` their iterations [s].
    """

    limit: Limit
    points: list[CurvePoint]
    boundary: Boundary | None = None
    changes: list[ActiveSetChange] = field(default_factory=list)
    checks: dict[int, dict] = field(default_factory=dict)
    requested: tuple[float, float] = (np.nan, np.nan)
    timing: dict[str, float] = field(default_factory=dict)

    def __post_init__(self):
        self.points = sorted(self.points, key=lambda p: p.bound)
        if not self.changes:
            self.changes = find_changes(self.points, self.limit)

    @property
    def optimum(self) -> CurvePoint:
        """The point at the limit's own value, the given optimum (``kind == "optimum"``)."""
        return next(p for p in self.points if p.kind == "optimum")

    @property
    def bounds(self) -> Array:
        """The limit's value at each point, ascending [SI]."""
        return np.array([p.bound for p in self.points])

    @property
    def funs(self) -> Array:
        """``f*`` at each point."""
        return np.array([p.fun for p in self.points])

    @property
    def slopes(self) -> Array:
        """``df*/db`` at each point [units of f per SI unit of the limit]; NaN at a boundary."""
        return np.array([p.slope for p in self.points])

    def near_change(self, lo: float, hi: float) -> bool:
        """True if an active-set change lies in (or brackets into) ``[lo, hi]``."""
        a, b = min(lo, hi), max(lo, hi)
        return any(c.hi > a and c.lo < b for c in self.changes)

    def fd_slopes(self) -> list[dict]:
        """The curve's slope by finite differences against the multipliers.

        At each grid point with a solved neighbour on each side: the three-point
        derivative on the non-uniform grid (exact for a parabola), beside the slope
        from the multipliers; ``clean`` where no active-set change lies between the
        neighbours. ``rel = |fd - slope| / max(|slope|, floor)``, with the floor the
        change of f* that rounding at the solver's tolerance could make over the
        stencil.
        """
        pts = [p for p in self.points if p.success and p.kind != "boundary"]
        out = []
        fscale = max(abs(self.optimum.fun), 1.0)
        for a, p, c in zip(pts, pts[1:], pts[2:], strict=False):
            h1, h2 = p.bound - a.bound, c.bound - p.bound
            fd = (h1**2 * c.fun - h2**2 * a.fun + (h2**2 - h1**2) * p.fun) / (h1 * h2 * (h1 + h2))
            floor = 1e-8 * fscale / min(h1, h2)
            out.append(
                {
                    "bound": p.bound,
                    "fd": float(fd),
                    "slope": p.slope,
                    "rel": abs(fd - p.slope) / max(abs(p.slope), floor),
                    "clean": not self.near_change(a.bound, c.bound),
                }
            )
        return out

    def at(self, b: float) -> float:
        """``f*(b)`` between the points: the cubic Hermite interpolant on values and slopes."""
        pts = [p for p in self.points if p.success or p.kind == "boundary"]
        bs = np.array([p.bound for p in pts])
        if not bs[0] <= b <= bs[-1]:
            raise StudyError(
                f"{self.limit.name} = {b!r} is outside the curve [{bs[0]!r}, {bs[-1]!r}]"
            )
        k = int(np.clip(np.searchsorted(bs, b) - 1, 0, len(bs) - 2))
        p, q = pts[k], pts[k + 1]
        h = q.bound - p.bound
        t = (b - p.bound) / h
        if not (np.isfinite(p.slope) and np.isfinite(q.slope)):
            return float(p.fun + t * (q.fun - p.fun))
        h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
        h01, h11 = -2 * t**3 + 3 * t**2, t**3 - t**2
        return float(h00 * p.fun + h10 * h * p.slope + h01 * q.fun + h11 * h * q.slope)


def find_changes(points: Sequence[CurvePoint], lim: Limit | None = None) -> list[ActiveSetChange]:
    """Active-set changes between neighbouring successful points (sorted by bound) of the
    curve of ``lim``."""
    pts = [p for p in points if p.success or p.kind == "boundary"]
    out = []
    for k in range(len(pts) - 1):
        p, q = pts[k], pts[k + 1]
        if q.kind == "boundary" or p.kind == "boundary":
            continue  # the boundary is a single design: its set is not a branch's
        enter = [n for n in q.active if n not in p.active]
        leave = [n for n in p.active if n not in q.active]
        pl, pe = peak_changes(p.peaks, q.peaks)
        if not (enter or leave or pl or pe):
            continue
        at = _locate(pts, k, enter, leave, lim)
        ch = ActiveSetChange(
            p.bound,
            q.bound,
            at,
            tuple(enter) + tuple(peak_label(x) for x in pe),
            tuple(leave) + tuple(peak_label(x) for x in pl),
        )
        prior = out[-1] if out else None
        if (
            prior is not None
            and prior.hi == p.bound
            and prior.enter
            and ch.leave
            and not ch.enter
            and not prior.leave
            and k >= 1
            and set(pts[k - 1].active) | set(q.active) <= set(p.active)
        ):
            # p lies on the change (both sets bind there): one change, at p
            out[-1] = ActiveSetChange(prior.lo, q.bound, p.bound, prior.enter, ch.leave)
            continue
        out.append(ch)
    return out


def _locate(pts, k, enter, leave, lim: Limit | None = None) -> float:
    """Where in ``[pts[k].bound, pts[k+1].bound]`` the slack of a changing limit is zero:
    the secant through the two points on its inactive side, else the middle."""
    lo, hi = pts[k].bound, pts[k + 1].bound

    def slack(p, name):  # the explored constraint's gap is relative to its moving bound
        g = p.gaps.get(name)
        if g is not None and lim is not None and name == lim.name and lim.kind == "constraint":
            g *= abs(p.bound) if p.bound != 0 else 1.0
        return g

    for names, i, j in ((enter, k - 1, k), (leave, k + 2, k + 1)):
        if not names or not (0 <= i < len(pts)) or pts[i].kind == "boundary":
            continue
        a, b = pts[i], pts[j]
        ga, gb = slack(a, names[0]), slack(b, names[0])
        if ga is None or gb is None or ga == gb:
            continue
        at = b.bound - gb * (b.bound - a.bound) / (gb - ga)
        slack_b = 1e-9 * (hi - lo)  # rounding of a change at an end of the bracket
        if lo - slack_b <= at <= hi + slack_b:
            return float(min(max(at, lo), hi))
    return 0.5 * (lo + hi)


# ----- the range -----------------------------------------------------------------------------
def plan(
    lim: Limit, lo: float | None = None, hi: float | None = None, n: int = N_POINTS
) -> tuple[list[float], list[float]]:
    """The targets of the two directions of a curve: ``(relax, tighten)``, each ordered
    away from the limit's value, together ``n - 1`` points (the optimum is the n-th).

    Default range: the limit divided by :data:`SPAN` on its tight side and multiplied on
    its relaxed side (for a limit at zero: one scale either way), clipped to the limit's
    domain. The points of each side are spread in proportion to its length.
    """
    b0 = lim.bound
    if not (isinstance(n, int | np.integer) and n >= 3):
        raise StudyError(f"a price curve needs n >= 3 points, got {n!r}")
    if b0 != 0:
        near, far = b0 / SPAN, b0 * SPAN  # half and twice the limit
        small, large = (near, far) if b0 > 0 else (far, near)
    else:
        small, large = -lim.scale, lim.scale
    lo = small if lo is None else float(lo)
    hi = large if hi is None else float(hi)
    if not (np.isfinite(lo) and np.isfinite(hi) and lo <= b0 <= hi and lo < hi):
        raise StudyError(
            f"the range of {lim.name} must hold its value "
            f"{lim.display(b0):.6g} {lim.unit}: got [{lim.display(lo):.6g}, "
            f"{lim.display(hi):.6g}] {lim.unit}"
        )
    dlo, dhi = lim.domain
    lo, hi = max(lo, dlo), min(hi, dhi)
    below, above = b0 - lo, hi - b0
    m = n - 1
    n_below = int(round(m * below / (below + above))) if below + above > 0 else 0
    n_below = min(max(n_below, 1 if below > 0 else 0), m - (1 if above > 0 else 0))
    n_above = m - n_below
    down = list(np.linspace(b0, lo, n_below + 1)[1:]) if n_below else []
    up = list(np.linspace(b0, hi, n_above + 1)[1:]) if n_above else []
    # a larger value relaxes an upper limit (tighten = -1)
    return (up, down) if lim.tighten < 0 else (down, up)


# ----- one point -------------------------------------------------------------------------------
def _point(
    problem: DesignProblem,
    lim: Limit,
    b: float,
    res,
    wall: float,
    kind: str = "grid",
    metrics: bool = True,
) -> CurvePoint:
    x = np.asarray(res.x, dtype=float)
    ok = bool(res.success and res.kkt.max <= res.tol)
    gaps = limit_gaps(problem, x) if np.all(np.isfinite(x)) else {}
    prices = {}
    for i, spec in enumerate(problem.constraints):
        d = bound_derivative(problem, res, (i, "constraint"))
        if d:
            prices[spec.kind] = d
    for j, v in enumerate(problem.space.free):
        for side, suffix in (("lower", "_min"), ("upper", "_max")):
            d = bound_derivative(problem, res, (j, side))
            if d:
                prices[v.name + suffix] = d
    met = {}
    if metrics and ok:
        try:
            met = problem.metrics(x)
        except PressoptError:
            met = {}
    return CurvePoint(
        bound=float(b),
        x=x,
        fun=float(res.fun),
        slope=float(lim.slope(problem, res)),
        status=res.status.name,
        success=ok,
        kkt=float(res.kkt.max),
        nit=int(res.nit),
        wall=float(wall),
        active=tuple(k for k, g in gaps.items() if g <= ACTIVE_TOL),
        peaks=active_peaks(res),
        gaps=gaps,
        prices=prices,
        metrics=met,
        kind=kind,
        message=res.message,
    )


def _solve(problem: DesignProblem, x0, options: dict, warm=None):
    from ..scp import solve

    opts = dict(options)
    return solve(problem.to_scp(), np.asarray(x0, dtype=float), warm_start=warm, **opts)


def optimum_point(problem: DesignProblem, lim: Limit, result, metrics: bool = True) -> CurvePoint:
    """The curve's point at the limit's own value: the given optimum."""
    return _point(
        problem,
        lim,
        lim.bound,
        result,
        float(result.timing.get("total", 0.0)),
        kind="optimum",
        metrics=metrics,
    )


# ----- the boundary --------------------------------------------------------------------------
def _components_signal(fun, jac, m: int, name: str):
    """``max_k fun(x)[k]`` as an SCP aggregation: a signal over the component index."""
    from ..scp import Signal

    size = max(m, 3)  # a signal needs three samples; repeated components tie

    def idx(t):
        return np.minimum(np.rint(np.asarray(t)).astype(int), m - 1)

    return Signal(
        lambda x, t: np.asarray(fun(x), dtype=float)[idx(t)],
        lambda x, t: np.atleast_2d(np.asarray(jac(x), dtype=float))[idx(t)],
        np.arange(size, dtype=float),
        name=name,
    ).max()


def boundary_problem(problem: DesignProblem, lim: Limit):
    """``min max_k h_k(x)`` subject to the other limits: the limit's function ``h``, its
    sign chosen so that a smaller value is tighter."""
    from ..scp import AggregationConstraint, Constraint, SmoothTerm

    prob = problem.to_scp(weights={})
    n = problem.n
    if lim.kind != "constraint":
        j, s = lim.index, lim.tighten  # tighten +1: maximise x_j (a lower bound rises)
        e = np.zeros(n)
        e[j] = 1.0
        prob.add_objective(
            SmoothTerm(lambda x: -s * float(x[j]), lambda x: -s * e, name=f"{lim.name} boundary")
        )
        return prob
    con = prob.constraints.pop(lim.index)
    name = f"{lim.name} boundary"
    if isinstance(con, AggregationConstraint):  # a maximum over the cycle, bounded above
        if con.offset is not None:
            prob.add_objective(con.offset)
        prob.add_objective(con.agg)
        return prob
    assert isinstance(con, Constraint)
    x0 = problem.space.vector(problem.base)
    m = int(np.size(con.fun(x0)))
    if problem.constraints[lim.index].kind == "stroke_tolerance":  # |dev| <= b

        def fun(x):
            d = np.atleast_1d(con.fun(x))
            return np.concatenate([d, -d])

        def jac(x):
            J = np.atleast_2d(con.jac(x))
            return np.vstack([J, -J])

        prob.add_objective(_components_signal(fun, jac, 2 * m, name))
        return prob
    s = -lim.tighten  # upper (tighten -1): h = g; lower: h = -g
    if m == 1:
        prob.add_objective(
            SmoothTerm(
                lambda x: s * float(np.atleast_1d(con.fun(x))[0]),
                lambda x: s * np.atleast_2d(con.jac(x))[0],
                name=name,
            )
        )
    else:
        prob.add_objective(
            _components_signal(
                lambda x: s * np.atleast_1d(con.fun(x)),
                lambda x: s * np.atleast_2d(con.jac(x)),
                m,
                name,
            )
        )
    return prob


def boundary(problem: DesignProblem, lim: Limit, x0, options: dict | None = None) -> Boundary:
    """The tightest feasible value of ``lim``: its function driven as far as the other
    limits allow (a minimum-violation solve of the limit alone), from ``x0``.

    The objective is left out of that solve; then the problem with the limit at its
    boundary is solved from the design found (the variables the limit does not pin
    down take their best values), and that optimum is the boundary's design and ``fun``.
    """
    from ..scp import solve

    t0 = time.perf_counter()
    prob = boundary_problem(problem, lim)
    opts = {k: v for k, v in (options or {}).items() if k != "warm_start"}
    res = solve(prob, np.asarray(x0, dtype=float), **opts)
    x = np.asarray(res.x, dtype=float)
    b = lim.value_of(problem, x)
    fun = float(problem.objective(x))
    if res.success:  # the best design at the boundary (the rest of x may still be free)
        at = lim.set(problem, b)
        best = solve(at.to_scp(), np.clip(x, at.space.lower, at.space.upper), **opts)
        if best.success and best.fun <= fun:
            x, fun = np.asarray(best.x, dtype=float), float(best.fun)
            b = lim.value_of(at, x) if lim.kind == "constraint" else b
    return Boundary(
        bound=float(b),
        x=x,
        fun=fun,
        success=bool(res.success),
        status=res.status.name,
        message=res.message,
        nit=int(res.nit),
        wall=time.perf_counter() - t0,
    )


# ----- continuation ----------------------------------------------------------------------------
def _beyond(lim: Limit, b: float, ref: float) -> bool:
    """True if ``b`` is tighter than ``ref``."""
    return (b - ref) * lim.tighten > 0


def trace(
    problem: DesignProblem,
    result,
    lim: Limit,
    targets: Sequence[float],
    options: dict | None = None,
    *,
    metrics: bool = True,
    tighten: bool | None = None,
) -> tuple[list[CurvePoint], Boundary | None, dict]:
    """The curve from the optimum ``result`` through ``targets`` (ordered away from it).

    Each point starts from the previous design or from a polynomial predictor through
    the points before it, whichever :func:`_starts` expects to cost fewer model
    evaluations, with the curvature of the previous solve (``warm_start``), and stops at
    the first point whose KKT residual is within the tolerance (``stop="objective"`` of
    :func:`pressopt.scp.solve`). A point that does not converge is solved again from the
    other start, then cold. When tightening, a point that is infeasible (or fails each way)
    triggers the minimum-violation solve (:func:`boundary`); if the boundary lies before
    that point, the remaining targets are spread again between the last feasible point
    and the boundary, and the boundary ends the curve.

    Returns
    -------
    points : list of CurvePoint
        In the order solved (not including the optimum).
    boundary : Boundary or None
    timing : dict
        ``trace`` [s] and ``nit`` of every solve of this direction.
    """
    from ..scp import Status

    opts = dict(options or {})
    opts.setdefault("max_iter", CONTINUATION_ITER)
    opts["max_iter"] = min(int(opts["max_iter"]), CONTINUATION_ITER)
    # a violation within the tolerance does not ask for one more iteration (scp.solve)
    opts.setdefault("stop", "objective")
    t_start = time.perf_counter()
    targets = [float(b) for b in targets]
    if tighten is None:
        tighten = bool(targets) and _beyond(lim, targets[0], lim.bound)
    prev = [(lim.bound, np.asarray(result.x, dtype=float), result, np.inf)]
    points: list[CurvePoint] = []
    found: Boundary | None = None
    anchor = None  # the boundary's (bound, design) once found: the predictor interpolates
    nit = 0
    k = 0
    while k < len(targets):
        b = targets[k]
        moved = lim.set(problem, b)
        b1, x1 = prev[-1][0], prev[-1][1]
        t0 = time.perf_counter()
        tries, pred = _starts(moved, prev, b, anchor)
        res = None
        for start, warm in tries:
            res = _solve(moved, start, opts, warm)
            nit += res.nit
            if res.success or res.status is Status.INFEASIBLE or (tighten and found is None):
                break  # tightening: the boundary solve says first whether b is feasible
        wall = time.perf_counter() - t0
        if res.success:
            pt = _point(moved, lim, b, res, wall, metrics=metrics)
            points.append(pt)
            prev.append((b, pt.x, res, _predictor_error(moved, pred, pt.x)))
            k += 1
            continue
        if tighten and found is None:
            found = boundary(problem, lim, x1, opts)
            nit += found.nit
            at_end = found.success and abs(b1 - found.bound) <= 1e-9 * lim.scale
            if at_end and _beyond(lim, b, found.bound):
                break  # the last point is on the boundary already: nothing lies beyond
            if found.success and _beyond(lim, b, found.bound) and not _beyond(lim, b1, found.bound):
                # re-spread the remaining targets between the last point and the boundary
                rest = len(targets) - k
                new = list(np.linspace(b1, found.bound, rest + 1)[1:-1])
                targets = targets[:k] + new
                anchor = (found.bound, np.asarray(found.x, dtype=float))
                bp = CurvePoint(
                    bound=found.bound,
                    x=found.x,
                    fun=found.fun,
                    slope=np.nan,
                    status="BOUNDARY",
                    success=True,
                    kkt=np.nan,
                    nit=found.nit,
                    wall=found.wall,
                    active=tuple(
                        n
                        for n, g in limit_gaps(lim.set(problem, found.bound), found.x).items()
                        if g <= ACTIVE_TOL
                    ),
                    gaps=limit_gaps(lim.set(problem, found.bound), found.x),
                    metrics=(_metrics(problem, found.x) if metrics else {}),
                    kind="boundary",
                    message=found.message,
                )
                points.append(bp)
                continue
            if found.success and not _beyond(lim, b, found.bound):  # feasible: try again
                for start, warm in ((found.x, None), (x1, None)):
                    res = _solve(moved, start, opts, warm)
                    nit += res.nit
                    if res.success:
                        break
                wall = time.perf_counter() - t0
                if res.success:
                    pt = _point(moved, lim, b, res, wall, metrics=metrics)
                    points.append(pt)
                    prev.append((b, pt.x, res, _predictor_error(moved, pred, pt.x)))
                    k += 1
                    continue
        points.append(_point(moved, lim, b, res, wall, metrics=False))
        k += 1
    timing = {"trace": time.perf_counter() - t_start, "nit": nit}
    return points, found, timing


def _starts(
    moved: DesignProblem, prev: Sequence[tuple], b: float, anchor: tuple | None = None
) -> tuple[list, Array | None]:
    """The starts ``(x0, warm)`` of a continuation step to ``b`` in the order tried, and the
    predictor (None for the first step of a direction).

    ``prev`` holds ``(bound, design, result, error)`` of the points so far, ``error`` the
    scaled distance of the point's solution from its predictor (:func:`_predictor_error`).
    Two first starts, both with the previous solve's curvature (``warm_start``):

    * the *predictor*: the polynomial through the last two to four designs at ``b`` (from
      the secant to the cubic; once the boundary is found, through the last two and the
      boundary's design, an interpolation), clipped to the bounds. It costs one model
      evaluation; where it
      lies within :data:`PREDICT_TOL` of the curve the solve needs at most one step, and
      none where it lies within the tolerance;
    * the *previous design*: the problem's value cache holds its evaluation (values and
      derivatives, from the last iteration of the previous solve), so the first model
      costs nothing, and the first QP step, with the limit moved in the linearisation,
      is the tangent predictor (the Newton step of the KKT conditions from the previous
      point); a second step corrects it.

    The predictor goes first where it proved accurate at the last point (its error at
    most :data:`PREDICT_TOL`), where it interpolates, or where a moved variable bound cuts
    the previous design off (a start away from it needs an evaluation either way); else
    the previous design. Then the other one, and last the previous design without the
    curvature (a cold start).
    """
    x1, r1, err = prev[-1][1], prev[-1][2], prev[-1][3]
    lo, hi = moved.space.lower, moved.space.upper
    x1c = np.clip(x1, lo, hi)
    if len(prev) < 2:
        return [(x1c, r1), (x1c, None)], None
    bs, xs = [q[0] for q in prev[-4:]], [q[1] for q in prev[-4:]]
    if anchor is not None:  # between the last points and the boundary: interpolation
        bs, xs = [*bs[-2:], anchor[0]], [*xs[-2:], anchor[1]]
    pred = np.clip(_extrapolate(bs, xs, b), lo, hi)
    inside = bool(np.all((x1 >= lo) & (x1 <= hi)))
    if err <= PREDICT_TOL or not inside or anchor is not None:
        return [(pred, r1), (x1c, r1), (x1c, None)], pred
    return [(x1, r1), (pred, r1), (x1, None)], pred


def _predictor_error(moved: DesignProblem, pred: Array | None, x: Array) -> float:
    """``max |x - pred|`` in units of the variables' scales (inf without a predictor)."""
    if pred is None:
        return np.inf
    return float(np.max(np.abs(np.asarray(x) - pred) / moved.space.scale))


def _extrapolate(bs: Sequence[float], xs: Sequence[Array], b: float) -> Array:
    """The Lagrange polynomial through ``(bs[i], xs[i])`` at ``b`` (the predictor of a
    continuation step: the secant through two designs, the parabola through three, the
    cubic through four)."""
    out = np.zeros_like(np.asarray(xs[0], dtype=float))
    for i, (bi, xi) in enumerate(zip(bs, xs, strict=True)):
        w = 1.0
        for j, bj in enumerate(bs):
            if j != i:
                w *= (b - bj) / (bi - bj)
        out = out + w * np.asarray(xi, dtype=float)
    return out


def _metrics(problem, x) -> dict:
    try:
        return problem.metrics(np.asarray(x, dtype=float))
    except PressoptError:
        return {}


def merge(
    problem: DesignProblem,
    result,
    lim: Limit,
    parts,
    requested=(np.nan, np.nan),
    metrics: bool = True,
) -> PriceCurve:
    """One :class:`PriceCurve` from the optimum and the ``(points, boundary, timing)`` of
    its directions (:func:`trace`)."""
    points = [optimum_point(problem, lim, result, metrics=metrics)]
    found, wall, nit = None, 0.0, 0
    for pts, bnd, timing in parts:
        points += pts
        found = found or bnd
        wall += timing.get("trace", 0.0)
        nit += timing.get("nit", 0)
    # a boundary beyond the last point of its side was not reached: keep only a used one
    if found is not None and not any(p.kind == "boundary" for p in points):
        found = None
    return PriceCurve(
        lim, points, boundary=found, requested=tuple(requested), timing={"trace": wall, "nit": nit}
    )


def price_curve(
    problem: DesignProblem,
    result,
    lim: Limit | str,
    lo: float | None = None,
    hi: float | None = None,
    n: int = N_POINTS,
    options: dict | None = None,
    metrics: bool = True,
) -> PriceCurve:
    """The price curve of ``lim`` over ``[lo, hi]`` in ``n`` points (serially).

    Parameters
    ----------
    problem : DesignProblem
        The problem whose limit moves.
    result : pressopt.scp.SCPResult
        The optimum of ``problem`` (a solve of ``problem.to_scp()``).
    lim : Limit or str
        The limit, or its name (:func:`limit`).
    lo, hi : float, optional
        The range [SI]; default :func:`plan`'s.
    n : int
        Points, the optimum included.
    options : dict, optional
        Keyword arguments of :func:`pressopt.scp.solve` (default: the result's back end
        and tolerance).
    metrics : bool
        Compute the measures of each point.
    """
    if isinstance(lim, str):
        lim = limit(problem, lim)
    opts = {"backend": result.backend, "tol": result.tol} | dict(options or {})
    relax, tight = plan(lim, lo, hi, n)
    parts = [
        trace(problem, result, lim, relax, opts, metrics=metrics, tighten=False),
        trace(problem, result, lim, tight, opts, metrics=metrics, tighten=True),
    ]
    ends = sorted([relax[-1] if relax else lim.bound, tight[-1] if tight else lim.bound])
    return merge(problem, result, lim, parts, requested=tuple(ends), metrics=metrics)


# ----- branch checks ---------------------------------------------------------------------------
def check_branch(
    problem: DesignProblem,
    lim: Limit,
    point: CurvePoint,
    starts: Sequence,
    options: dict | None = None,
) -> dict:
    """Cold solves of the problem at ``point.bound`` from each of ``starts``.

    Returns ``{"bound", "fun" (the curve's), "best" (the lowest cold objective of a
    successful start), "lower" (a cold start found an objective lower by more than
    BRANCH_TOL relative: the curve follows a worse branch), "starts", "funs",
    "success", "nit", "wall"}``.
    """
    t0 = time.perf_counter()
    moved = lim.set(problem, point.bound)
    opts = {k: v for k, v in (options or {}).items() if k != "warm_start"}
    funs, ok, nit = [], [], 0
    for x0 in starts:
        x0 = np.clip(np.asarray(x0, dtype=float), moved.space.lower, moved.space.upper)
        res = _solve(moved, x0, opts)
        funs.append(float(res.fun))
        ok.append(bool(res.success))
        nit += res.nit
    good = [f for f, s in zip(funs, ok, strict=True) if s]
    best = min(good) if good else np.nan
    tol = BRANCH_TOL * max(abs(point.fun), 1.0)
    return {
        "bound": point.bound,
        "fun": point.fun,
        "best": best,
        "lower": bool(good and best < point.fun - tol),
        "funs": funs,
        "success": ok,
        "starts": [list(map(float, s)) for s in starts],
        "nit": nit,
        "wall": time.perf_counter() - t0,
    }


def slope_check(
    problem: DesignProblem,
    lim: Limit,
    point: CurvePoint,
    rel_step: float = 1e-3,
    options: dict | None = None,
    warm=None,
) -> dict:
    """The curve's slope at ``point`` by a central difference of two re-solves.

    The limit moves by ``+-rel_step * lim.scale`` from ``point.bound``; both solves
    start from ``point.x`` (with ``warm``'s curvature). Returns ``{"bound", "step",
    "fd", "slope" (the multiplier's), "rel" (their relative difference), "success",
    "same_set" (the active set is the same at both ends: the difference is a
    derivative, not a chord over a change)}``.
    """
    h = rel_step * lim.scale
    funs, ok, sets = [], [], []
    for sgn in (1.0, -1.0):
        moved = lim.set(problem, point.bound + sgn * h)
        res = _solve(
            moved, np.clip(point.x, moved.space.lower, moved.space.upper), dict(options or {}), warm
        )
        funs.append(float(res.fun))
        ok.append(bool(res.success))
        sets.append(
            (
                tuple(k for k, g in limit_gaps(moved, res.x).items() if g <= ACTIVE_TOL),
                active_peaks(res),
            )
        )
    fd = (funs[0] - funs[1]) / (2 * h)
    floor = 1e-8 * max(abs(point.fun), 1.0) / h
    pl, pe = peak_changes(sets[0][1], sets[1][1])
    same = sets[0][0] == sets[1][0] and not pl and not pe
    return {
        "bound": point.bound,
        "step": h,
        "fd": fd,
        "slope": point.slope,
        "rel": abs(fd - point.slope) / max(abs(point.slope), floor),
        "success": all(ok),
        "same_set": bool(same),
    }


def checked_points(curve: PriceCurve, every: int = 5) -> list[int]:
    """Indices (in ``curve.points``) of every ``every``-th solved point, from the first."""
    idx = [i for i, p in enumerate(curve.points) if p.kind != "boundary" and p.success]
    return idx[::every] if every > 0 else []


def verify(
    problem: DesignProblem,
    curve: PriceCurve,
    starts: Sequence,
    every: int = 5,
    options: dict | None = None,
    rel_step: float = 1e-3,
) -> dict:
    """The bars of a price curve, checked independently of the continuation.

    * every point a KKT point within the solver's tolerance (``kkt_max``, ``kkt_ok``);
    * at every ``every``-th point, cold solves from ``starts`` find no lower objective
      (:func:`check_branch`; ``branch_ok``), stored in ``curve.checks``;
    * at those points, where no active-set change lies within the step, the slope by a
      central difference of re-solves (:func:`slope_check`) against the multiplier
      (``fd_max`` the largest relative difference, ``fd_ok`` within :data:`FD_AGREE`).
    """
    tol = float((options or {}).get("tol", 1e-8))
    pts = [p for p in curve.points if p.kind != "boundary"]
    kkt = max((p.kkt for p in pts), default=np.nan)
    out = {
        "points": len(pts),
        "failed": sum(not p.success for p in pts),
        "kkt_max": float(kkt),
        "kkt_ok": bool(all(p.success and p.kkt <= tol for p in pts)),
        "checks": [],
        "slopes": [],
    }
    for i in checked_points(curve, every):
        p = curve.points[i]
        chk = check_branch(problem, curve.limit, p, starts, options)
        curve.checks[i] = chk
        out["checks"].append(chk)
        h = rel_step * curve.limit.scale
        if not curve.near_change(p.bound - h, p.bound + h):
            out["slopes"].append(slope_check(problem, curve.limit, p, rel_step, options))
    good = [s for s in out["slopes"] if s["success"] and s["same_set"]]
    out["fd_max"] = max((s["rel"] for s in good), default=np.nan)
    out["fd_ok"] = bool(good) and out["fd_max"] <= FD_AGREE
    out["branch_ok"] = not any(c["lower"] for c in out["checks"])
    return out


# ----- study settings, tasks and outputs (the ``explore`` command) ------------------------------
@dataclass(frozen=True)
class LimitRange:
    """A limit to explore as a study or the command line names it: ``NAME[=LO:HI[:N]]``.

    ``lo`` and ``hi`` are quantities with a unit (``"0.5 %"``, ``"200 deg"``) or None for
    :func:`plan`'s default; ``n`` the points (None: the study's).
    """

    name: str
    lo: str | None = None
    hi: str | None = None
    n: int | None = None

    @classmethod
    def parse(cls, text: str) -> LimitRange:
        """``"stroke_tolerance=0.5 %:3 %:21"``, ``"omega_min"``, ``"e_max=:20 mm"``."""
        if not isinstance(text, str) or not text.strip():
            raise StudyError(f"a limit must be NAME or NAME=LO:HI[:N], got {text!r}")
        name, sep, rng = text.partition("=")
        name = name.strip()
        if not sep:
            return cls(name)
        parts = [p.strip() for p in rng.split(":")]
        if len(parts) not in (2, 3):
            raise StudyError(
                f"limit {text!r}: write NAME=LO:HI or NAME=LO:HI:N (LO or HI "
                'empty for the default), e.g. "stroke_tolerance=0.5 %:3 %:21"'
            )
        n = None
        if len(parts) == 3 and parts[2]:
            try:
                n = int(parts[2])
            except ValueError:
                raise StudyError(f"limit {text!r}: N = {parts[2]!r} is not an integer") from None
            if n < 3:
                raise StudyError(f"limit {text!r}: a curve needs N >= 3 points, got {n}")
        return cls(name, parts[0] or None, parts[1] or None, n)

    def resolve(self, problem: DesignProblem) -> tuple[Limit, float | None, float | None]:
        """The limit and its range [SI] in ``problem``."""
        from ..design.problem import CONSTRAINTS
        from ..units import to_si

        lim = limit(problem, self.name)
        if lim.kind == "constraint":
            dim = CONSTRAINTS[problem.constraints[lim.index].kind]
        else:
            dim = UNITS[lim.unit][1]
        out = []
        for text in (self.lo, self.hi):
            if text is None:
                out.append(None)
                continue
            try:
                out.append(to_si(spaced(text), dim))
            except StudyError as exc:
                raise StudyError(
                    f"limit {self.name}: {exc} (the range is in units of "
                    f"{dim!r}, e.g. {lim.display(lim.bound):.4g} "
                    f"{lim.unit})"
                ) from None
        return lim, out[0], out[1]


def spaced(text: str) -> str:
    """``"0.5%"`` -> ``"0.5 %"``: a number glued to its unit gets its space (a quantity
    as people type it on a command line, for :func:`pressopt.units.to_si`)."""
    import re

    m = re.fullmatch(r"\s*([-+]?[0-9.]+(?:[eE][-+]?[0-9]+)?)\s*([^\s0-9].*)?", text)
    if m and m.group(2):
        return f"{m.group(1)} {m.group(2).strip()}"
    return text.strip()


def curve_tasks(problem: DesignProblem, lim: Limit, lo, hi, n: int) -> list[dict]:
    """The two continuation tasks of one curve (``kind = "explore_trace"``): their keys
    hold the range, so a changed range is a new task for a resumed run."""
    relax, tight = plan(lim, lo, hi, n)
    ends = [relax[-1] if relax else lim.bound, tight[-1] if tight else lim.bound]
    tag = f"{min(ends):.12g}:{max(ends):.12g}:{n}"
    return [
        dict(
            kind="explore_trace",
            key=f"explore/{lim.name}/{tag}/{d}",
            limit=lim.name,
            targets=[float(b) for b in t],
            tighten=d == "tighten",
            lo=lo,
            hi=hi,
            n=n,
        )
        for d, t in (("relax", relax), ("tighten", tight))
    ]


def run_trace(problem: DesignProblem, result, spec: dict, options: dict) -> tuple:
    """One ``explore_trace`` task: ``(points, boundary, timing)`` of :func:`trace`."""
    lim = limit(problem, spec["limit"])
    return trace(problem, result, lim, spec["targets"], options, tighten=spec["tighten"])


def run_check(problem: DesignProblem, spec: dict, options: dict) -> dict:
    """One ``explore_check`` task: :func:`check_branch` at a point, and :func:`slope_check`
    there unless an active-set change lies within its step (``spec["clean"]``)."""
    lim = limit(problem, spec["limit"])
    pt = spec["point"]
    out = {"branch": check_branch(problem, lim, pt, spec["starts"], options)}
    if spec.get("clean", True):
        out["slope"] = slope_check(problem, lim, pt, options=options)
    return out


def summarise(curve: PriceCurve, checks: Sequence[dict], tol: float) -> dict:
    """The bar figures of one curve from its points and its check tasks."""
    pts = [p for p in curve.points if p.kind != "boundary"]
    slopes = [c["slope"] for c in checks if "slope" in c]
    good = [s for s in slopes if s["success"] and s["same_set"]]
    fd_max = max((s["rel"] for s in good), default=np.nan)
    return {
        "points": len(curve.points),
        "failed": sum(not p.success for p in pts),
        "kkt_max": float(max((p.kkt for p in pts), default=np.nan)),
        "kkt_ok": bool(all(p.success and p.kkt <= tol for p in pts)),
        "checked": len(checks),
        "branch_ok": not any(c["branch"]["lower"] for c in checks),
        "fd_max": float(fd_max),
        "fd_ok": bool(good) and fd_max <= FD_AGREE,
        "nit": int(curve.timing.get("nit", 0)),
        "nit_grid": int(sum(p.nit for p in curve.points if p.kind == "grid")),
        "trace_wall": float(curve.timing.get("trace", 0.0)),
    }


def curve_rows(problem: DesignProblem, curve: PriceCurve) -> list[dict]:
    """One row per point (display units), for explore.csv."""
    lim = curve.limit
    rows = []
    for p in curve.points:
        row = {
            "limit": lim.name,
            f"bound [{lim.unit}]": lim.display(p.bound),
            "kind": p.kind,
            "status": p.status,
            "success": p.success,
            "f*": p.fun,
            f"slope [f per {lim.unit}]": p.slope * UNITS[lim.unit][0],
            "kkt": p.kkt,
            "nit": p.nit,
            "active": " ".join(p.active),
        }
        for v, xi in zip(problem.space.free, p.x, strict=True):
            row[f"{v.name} [{v.unit}]"] = v.display(xi)
        rows.append(row)
    return rows


def curve_json(problem: DesignProblem, curve: PriceCurve, summary: dict | None = None) -> dict:
    """The curve in display units, for explore.json."""
    lim = curve.limit
    k = UNITS[lim.unit][0]
    pts = []
    for p in curve.points:
        pts.append(
            {
                "bound": p.bound / k,
                "kind": p.kind,
                "status": p.status,
                "success": p.success,
                "fun": p.fun,
                "slope": None if not np.isfinite(p.slope) else p.slope * k,
                "kkt": None if not np.isfinite(p.kkt) else p.kkt,
                "nit": p.nit,
                "active": list(p.active),
                "peaks": [peak_label(q) for q in p.peaks if q[3] >= 1e-6],
                "design": {
                    v.name: v.display(xi) for v, xi in zip(problem.space.free, p.x, strict=True)
                },
                "metrics": {m: float(val) for m, val in p.metrics.items()},
            }
        )
    b = curve.boundary
    return {
        "limit": lim.name,
        "label": lim.label,
        "unit": lim.unit,
        "bound": lim.bound / k,
        "tighten": lim.tighten,
        "fstar": curve.optimum.fun,
        "points": pts,
        "changes": [
            {
                "lo": c.lo / k,
                "hi": c.hi / k,
                "at": c.at / k,
                "enter": list(c.enter),
                "leave": list(c.leave),
                "text": c.text,
            }
            for c in curve.changes
        ],
        "boundary": None
        if b is None
        else {"bound": b.bound / k, "fun": b.fun, "status": b.status, "message": b.message},
        "summary": summary,
    }


def summary_lines(curve: PriceCurve, summary: dict, cold_nit: int) -> list[str]:
    """What the command line prints for one curve."""
    lim = curve.limit
    u = "" if lim.unit == "1" else f" {lim.unit}"
    bs = curve.bounds
    head = (
        f"  {lim.name} ({lim.label}) from {lim.display(bs.min()):.5g} to "
        f"{lim.display(bs.max()):.5g}{u}: {summary['points']} points, f* from "
        f"{curve.funs.min():.6g} to {curve.funs.max():.6g}; slope at "
        f"{lim.display(lim.bound):.5g}{u} {curve.optimum.slope * UNITS[lim.unit][0]:+.4g} "
        f"per{u or ' unit'}"
    )
    out = [head]
    for c in curve.changes:
        out.append(
            f"    at about {lim.display(c.at):.5g}{u} (between {lim.display(c.lo):.5g} "
            f"and {lim.display(c.hi):.5g}): {c.text}"
        )
    if curve.boundary is not None:
        out.append(
            f"    infeasible beyond {lim.display(curve.boundary.bound):.6g}{u}: the "
            f"tightest feasible {lim.label} (f* = {curve.boundary.fun:.6g} there)"
        )
    fd = "-" if not np.isfinite(summary["fd_max"]) else f"{100 * summary['fd_max']:.2g} %"
    out.append(
        f"    checks: KKT residual <= {summary['kkt_max']:.1e} at every point"
        + ("" if summary["kkt_ok"] else " (NOT all within the tolerance)")
        + f"; {summary['checked']} points re-solved cold: "
        + ("no lower branch" if summary["branch_ok"] else "A LOWER BRANCH EXISTS")
        + f"; finite-difference slope against the multiplier within {fd}"
        + f"; {summary['nit']} iterations in all (boundary, retries) for "
        + f"{sum(p.kind == 'grid' for p in curve.points)} points (the optimum took "
        + f"{cold_nit})"
    )
    return out


def write_outputs(folder, problem: DesignProblem, curves: Sequence) -> list:
    """``explore.json`` (every curve in display units, with its checks' summary) and
    ``explore.csv`` (one row per point) in ``folder``; returns their paths."""
    doc = {"curves": [curve_json(problem, c, s) for c, s in curves]}
    rows = [r for c, _ in curves for r in curve_rows(problem, c)]
    return write_tables(folder, "explore", doc, rows)


def write_tables(folder, stem: str, doc: dict, rows: list[dict]) -> list:
    """``stem.json`` (``doc``, JSON-ready: non-finite numbers as null) and ``stem.csv``
    (``rows``, the union of their keys as columns) in ``folder``, each written aside and
    moved into place; returns their paths."""
    import csv
    import json
    from pathlib import Path

    from ..jsondata import jsonable

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path_json = folder / f"{stem}.json"
    tmp = path_json.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(jsonable(doc), indent=1, allow_nan=False))
    tmp.replace(path_json)
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    path_csv = folder / f"{stem}.csv"
    tmp = path_csv.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: "" if r.get(k) is None else r.get(k) for k in cols})
    tmp.replace(path_csv)
    return [path_json, path_csv]
