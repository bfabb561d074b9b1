"""Feasibility maps: the design space seen through two of its variables.

For a pair ``(u, v)`` of free variables, a grid over their ranges through the optimum
and, at each grid point, one of

* ``"projection"`` (the map a designer needs): the problem solved with ``u`` and ``v``
  fixed there (their bounds ``lb = ub = value``) and every other variable
  re-optimised: ``f*(u, v)``, whether any design with those two values meets every
  limit, and where none does the least violation (the solver's minimum-violation
  point); each limit's slack at the re-optimised design; and ``df*/du, df*/dv`` from
  the multipliers of the two fixed bounds;
* ``"slice"`` (cheaper): the model evaluated with the other variables kept at the
  optimum, the whole grid as one batch of designs
  (:meth:`~pressopt.design.problem.DesignProblem.objective_values_batch`).

A projection is solved in chains, each point warm-started from its neighbour (the
design and the curvature of its solve): first the column through the optimum (from the
optimum outwards), then each row from its point of that column outwards. The rows are
independent of each other, which is how the command line runs them (one task a row;
``pressopt explore --map``)::

    fm = projection_map(problem, result, ("l", "omega"), n=15)
    fm.fun          # (n_v, n_u) f*, NaN where infeasible
    fm.feasible     # (n_v, n_u) bool
    fm.boundary_field("feed_window_min")   # its zero level: the limit's boundary

The default pair (:func:`default_pair`) is the two free variables whose first-order
effect on the objective across their ranges, ``|df/dx_j| (ub_j - lb_j)`` at the optimum,
is largest. The default range of each axis (:func:`default_window`) is the variable's
feasible extent (its minimum and maximum subject to every limit), widened by
:data:`MAP_MARGIN` of it beyond each end that a limit sets, within the bounds: the map
holds the feasible region and its boundary instead of a sliver of the bounds.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from types import SimpleNamespace

import numpy as np
import numpy.typing as npt

from .._typing import Array
from ..design.problem import ACTIVE_TOL, DesignProblem, DesignSpace
from ..errors import PressoptError, StudyError
from .sensitivity import bound_derivative, limit_gaps

__all__ = [
    "MAP_POINTS",
    "MapRange",
    "MapGrid",
    "MapPoint",
    "FeasibilityMap",
    "default_pair",
    "feasible_extent",
    "default_window",
    "map_grid",
    "fix",
    "solve_point",
    "chain",
    "projection_map",
    "slice_map",
    "map_tasks",
    "run_line",
    "assemble",
]

MAP_POINTS = 15  # grid points along each variable
MAP_MARGIN = 0.25  # a default axis reaches this fraction of the variable's feasible extent
# beyond each end that a limit sets (so that the map shows the boundary and some of the
# infeasible side), clipped to the variable's bounds
MAP_MIN_EXTENT = 0.05  # ... the extent counted at least this fraction of the bounds' width
# (a variable that the limits pin to a point still gets a window)
MAP_ITER = 60  # iteration cap of a warm-started point (a cold retry gets the study's)
MODES = ("projection", "slice")


# ----- the pair and its grid ---------------------------------------------------------------
def default_pair(problem: DesignProblem, x) -> tuple[str, str]:
    """The two free variables with the largest ``|df/dx_j| (ub_j - lb_j)`` at ``x``.

    The first-order change of the objective across each variable's design range (the
    gradient of the weighted objective itself, not of the Lagrangian, which vanishes at
    an optimum but for the active bounds); ties keep the design-space order. A variable
    with ``lb == ub`` has no range and comes last.
    """
    if problem.n < 2:
        raise StudyError(
            f"a feasibility map needs two free variables; the problem has "
            f"{problem.n} ({', '.join(problem.space.names)})"
        )
    g = np.asarray(problem.objective_gradient(np.asarray(x, dtype=float)), dtype=float)
    effect = np.abs(g) * (problem.space.upper - problem.space.lower)
    order = sorted(range(problem.n), key=lambda j: -effect[j])
    a, b = sorted(order[:2])
    return problem.space.names[a], problem.space.names[b]


@dataclass(frozen=True)
class MapRange:
    """A map as a study or the command line names it: ``U[=LO:HI],V[=LO:HI][:N]``.

    ``names`` is ``None`` for :func:`default_pair`'s (``"auto"``, or ``":N"``); ``lo``,
    ``hi`` quantities with a unit (``"45 mm"``) or None for :func:`default_window`'s; ``n``
    the points along each variable (None: :data:`MAP_POINTS`).
    """

    names: tuple[str, str] | None = None
    ranges: tuple[tuple[str | None, str | None], ...] = ((None, None), (None, None))
    n: int | None = None

    @classmethod
    def parse(cls, text: str) -> MapRange:
        """``"r,omega"``, ``"l,omega:11"``, ``"r=48 mm:52 mm,omega:15"``, ``"auto:9"``."""
        if not isinstance(text, str):
            raise StudyError(f"a map must be a string U,V[:N], got {text!r}")
        s = text.strip()
        if s.endswith(".toml"):
            raise StudyError(
                f"map {text!r} is a study file: write --map U,V (or --map alone) "
                "after the study, e.g. pressopt explore STUDY.toml --map"
            )
        if s in ("", "auto") or (s.startswith(("auto:", ":")) and "," not in s):
            n = s.partition(":")[2]
            return cls(None, n=_count(text, n) if n else None)
        parts = [p.strip() for p in s.split(",")]
        if len(parts) != 2 or not all(parts):
            raise StudyError(
                f"map {text!r}: write two design variables U,V (each optionally "
                'U=LO:HI) and optionally :N, e.g. "r,omega:15" or '
                '"r=48 mm:52 mm,omega"'
            )
        names, ranges, n = [], [], None
        for k, p in enumerate(parts):
            name, sep, rng = p.partition("=")
            fields = [f.strip() for f in (rng if sep else name).split(":")]
            if sep:
                if len(fields) not in (2, 3) or (len(fields) == 3 and k == 0):
                    raise StudyError(f"map {text!r}: a range is {name.strip()}=LO:HI")
                lo, hi = fields[0] or None, fields[1] or None
                if len(fields) == 3:
                    n = _count(text, fields[2])
            else:
                if len(fields) > 2 or (len(fields) == 2 and k == 0):
                    raise StudyError(f'map {text!r}: N goes at the end, e.g. "r,omega:15"')
                name, lo, hi = fields[0], None, None
                if len(fields) == 2:
                    n = _count(text, fields[1])
            names.append(name.strip())
            ranges.append((lo, hi))
        if names[0] == names[1]:
            raise StudyError(f"map {text!r}: the two variables must differ")
        return cls((names[0], names[1]), tuple(ranges), n)

    def resolve(self, problem: DesignProblem, x) -> tuple[tuple[str, str], list]:
        """The pair and its ranges [SI] in ``problem`` (``x``: the optimum, for the
        default pair)."""
        from ..units import UNITS, to_si
        from .explore import spaced

        names = self.names or default_pair(problem, x)
        out = []
        for name, (lo, hi) in zip(names, self.ranges, strict=True):
            if name not in problem.space.names:
                raise StudyError(
                    f"map: {name!r} is not a free design variable of the study; "
                    f"the free ones are {list(problem.space.names)}"
                )
            v = problem.space.free[problem.space.names.index(name)]
            pair = []
            for text in (lo, hi):
                if text is None:
                    pair.append(None)
                    continue
                try:
                    pair.append(to_si(spaced(text), UNITS[v.unit][1]))
                except StudyError as exc:
                    raise StudyError(
                        f"map {name}: {exc} (e.g. {v.display(v.lower):.4g} {v.unit})"
                    ) from None
            out.append(tuple(pair))
        return tuple(names), out


def _count(text: str, s: str) -> int:
    try:
        n = int(s)
    except ValueError:
        raise StudyError(f"map {text!r}: N = {s!r} is not an integer") from None
    if not 3 <= n <= 201:
        raise StudyError(f"map {text!r}: N must be 3 to 201 points a variable, got {n}")
    return n


@dataclass(frozen=True)
class MapGrid:
    """The grid of a map: ``u`` (columns) and ``v`` (rows) [SI], and where the optimum is.

    ``index`` holds the two variables' positions in ``problem.space.free``; ``at`` the
    optimum's (row, column) when its values are grid nodes (they are, unless they lie
    outside the ranges), else None.
    """

    names: tuple[str, str]
    index: tuple[int, int]
    u: Array
    v: Array
    at: tuple[int, int] | None

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_v, n_u)``: rows by columns."""
        return (self.v.size, self.u.size)

    @property
    def tag(self) -> str:
        """The grid in a task key: a changed range or size is a new task on resume."""
        return (
            f"{self.u[0]:.12g}:{self.u[-1]:.12g}:{self.u.size}x"
            f"{self.v[0]:.12g}:{self.v[-1]:.12g}:{self.v.size}"
        )


def feasible_extent(
    problem: DesignProblem, x, name: str, options: dict | None = None
) -> tuple[float, float, tuple[bool, bool]]:
    """The smallest and the largest value of the free variable ``name`` that a feasible
    design can have, and whether a limit (not the variable's bound) sets each end.

    Two solves from ``x`` (a feasible design, the optimum): the variable itself
    minimised, then maximised, subject to every limit (the minimum-violation problem of
    its bound, :func:`pressopt.analysis.explore.boundary`'s), each a local extreme of the
    feasible set's projection onto the variable. An end whose solve fails is the
    variable's bound (reported as not set by a limit).
    """
    from ..scp import solve
    from .explore import boundary_problem, limit

    j = problem.space.names.index(name)
    var = problem.space.free[j]
    opts = {"backend": "clarabel", "tol": 1e-8} | {
        k: v for k, v in (options or {}).items() if k in ("backend", "tol", "max_iter")
    }
    x = np.clip(np.asarray(x, dtype=float), problem.space.lower, problem.space.upper)
    ends, limited = [], []
    eps = 1e-9 * var.ref
    for side, bound in (("max", var.lower), ("min", var.upper)):
        # the upper bound's problem minimises x_j (its tightest value), the lower's maximises
        res = solve(boundary_problem(problem, limit(problem, f"{name}_{side}")), x, **opts)
        value = float(res.x[j]) if res.success else bound
        ends.append(value)
        limited.append(bool(res.success and abs(value - bound) > eps))
    return ends[0], ends[1], (limited[0], limited[1])


def default_window(
    problem: DesignProblem, x, name: str, options: dict | None = None
) -> tuple[float, float]:
    """The default range of a map axis [SI]: the variable's feasible extent
    (:func:`feasible_extent`), widened by :data:`MAP_MARGIN` of it beyond each end a limit
    sets, within the variable's bounds.

    A map over a variable's whole bounds can hold its feasible region in a sliver: in
    the paper study, the 1 % stroke tolerance keeps r within 49.35 to 50.52 mm of
    its 45 to 55 mm, two grid columns of fifteen. An end the variable's bound sets stays
    that bound; the extent counts as at least :data:`MAP_MIN_EXTENT` of the bounds'
    width (a variable the limits pin to a point still gets a window around it).
    """
    var = problem.space.free[problem.space.names.index(name)]
    lo_f, hi_f, (lim_lo, lim_hi) = feasible_extent(problem, x, name, options)
    pad = MAP_MARGIN * max(hi_f - lo_f, MAP_MIN_EXTENT * (var.upper - var.lower))
    lo = max(var.lower, lo_f - pad) if lim_lo else var.lower
    hi = min(var.upper, hi_f + pad) if lim_hi else var.upper
    return float(lo), float(hi)


def map_grid(
    problem: DesignProblem,
    x,
    names: Sequence[str],
    ranges=None,
    n: int = MAP_POINTS,
    options: dict | None = None,
    window: bool = True,
) -> MapGrid:
    """The grid over ``names`` through ``x`` (the optimum).

    Each axis spans its range in ``n`` equal steps, and the node nearest the optimum's
    value moves onto it, so that the optimum is a grid node (its chains start there)
    unless it lies outside the range. An end of a range not given (None) is that of
    :func:`default_window` (two solves an axis, with ``options``' back end and
    tolerance), or with ``window=False`` the variable's bound.
    """
    x = np.asarray(x, dtype=float)
    names = tuple(names)
    if len(names) != 2 or names[0] == names[1]:
        raise StudyError(f"a map needs two different design variables, got {names}")
    idx = []
    for nm in names:
        if nm not in problem.space.names:
            raise StudyError(
                f"map: {nm!r} is not a free design variable of the study; the "
                f"free ones are {list(problem.space.names)}"
            )
        idx.append(problem.space.names.index(nm))
    ranges = ranges or [(None, None), (None, None)]
    axes, at = [], []
    for j, (lo, hi) in zip(idx, ranges, strict=True):
        var = problem.space.free[j]
        if window and (lo is None or hi is None):
            w_lo, w_hi = default_window(problem, x, var.name, options)
        else:
            w_lo, w_hi = var.lower, var.upper
        lo = w_lo if lo is None else float(lo)
        hi = w_hi if hi is None else float(hi)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise StudyError(
                f"map {var.name}: the range [{var.display(lo):.6g}, "
                f"{var.display(hi):.6g}] {var.unit} is empty"
            )
        ax = np.linspace(lo, hi, int(n))
        k = None
        if lo <= x[j] <= hi:
            k = int(np.argmin(np.abs(ax - x[j])))
            ax[k] = x[j]
            if np.any(np.diff(ax) <= 0):  # the optimum sits on a neighbour's place
                ax = np.sort(np.unique(ax))
                k = int(np.argmin(np.abs(ax - x[j])))
        axes.append(ax)
        at.append(k)
    where = (at[1], at[0]) if None not in at else None
    return MapGrid(names, (idx[0], idx[1]), axes[0], axes[1], where)


def fix(problem: DesignProblem, grid: MapGrid, u: float, w: float) -> DesignProblem:
    """``problem`` with the pair fixed at ``(u, w)`` by its bounds (``lb = ub``)."""
    vals = {grid.names[0]: float(u), grid.names[1]: float(w)}
    vs = [
        replace(v, lower=vals[v.name], upper=vals[v.name]) if v.name in vals and not v.fixed else v
        for v in problem.space.variables
    ]
    return problem.with_(space=DesignSpace(vs))


# ----- points ------------------------------------------------------------------------------
@dataclass(frozen=True)
class MapPoint:
    """One grid point of a map.

    Attributes
    ----------
    i, j : int
        Row (``v``) and column (``u``) of the grid.
    u, v : float
        The pair's values there [SI].
    x : ndarray, shape (n,)
        The design: re-optimised (projection; the least-violation design where
        infeasible), or the optimum with the pair moved (slice) [SI].
    fun : float
        The objective at ``x`` (``f*`` where feasible).
    feasible : bool
        Every limit holds at ``x`` (projection: the solve converged feasibly).
    violation : float
        The largest relative violation at ``x`` (:meth:`DesignProblem.violation`), 0
        where feasible.
    gaps : dict
        Every constraint's relative slack at ``x`` (< 0: violated;
        :func:`pressopt.analysis.sensitivity.limit_gaps`).
    values : dict
        Every constraint's value at ``x`` [SI of its bound]: its tightest component (the
        largest for ``g <= b``, the smallest for ``g >= b``, the largest ``|dev|`` of the
        stroke tolerance; :meth:`pressopt.analysis.explore.Limit.value_of`).
    grad : (float, float)
        ``df*/du, df*/dv`` from the multipliers of the pair's bounds (projection, where
        feasible; NaN else).
    status : str
        The solve's status name (``"EVALUATED"`` in a slice).
    kkt, nit, wall
        The solve's largest KKT residual, iterations and wall time [s].
    active : tuple of str
        Limits active at ``x`` (the pair's own bounds left out).
    hessian : ndarray or None
        The solve's final curvature term (warm start of the next point of a chain).
    """

    i: int
    j: int
    u: float
    v: float
    x: Array
    fun: float
    feasible: bool
    violation: float
    gaps: dict[str, float] = field(default_factory=dict)
    values: dict[str, float] = field(default_factory=dict)
    grad: tuple[float, float] = (np.nan, np.nan)
    status: str = "EVALUATED"
    kkt: float = np.nan
    nit: int = 0
    wall: float = 0.0
    active: tuple[str, ...] = ()
    hessian: Array | None = None

    @property
    def failed(self) -> bool:
        """Neither a feasible optimum nor a verdict of infeasibility."""
        return not self.feasible and self.status != "INFEASIBLE" and self.status != "EVALUATED"


def _constraint_gaps(problem: DesignProblem, x) -> dict[str, float]:
    gaps = limit_gaps(problem, x)
    return {c.kind: gaps[c.kind] for c in problem.constraints}


def _constraint_values(problem: DesignProblem, x) -> dict[str, float]:
    from .explore import limit

    return {c.kind: limit(problem, c.kind).value_of(problem, x) for c in problem.constraints}


def _tightest(spec, g: Array) -> Array:
    """The tightest component of a constraint's values ``g`` (shape ``(k, m)``)."""
    if spec.kind == "stroke_tolerance":
        return np.max(np.abs(g), axis=1)
    return np.max(g, axis=1) if spec.upper else np.min(g, axis=1)


def solve_point(
    problem: DesignProblem, grid: MapGrid, i: int, j: int, starts: Sequence, options: dict
) -> MapPoint:
    """The projection at node ``(i, j)``: the problem with the pair fixed there, solved
    from each of ``starts`` (``(x0, warm)``: a design and a result whose ``hessian``
    starts BFGS, or None) until one converges. An infeasible verdict is tried once more
    from the last start (the optimum: the minimum-violation point is local); the design
    with the least violation is kept."""
    from ..scp import Status, solve

    t0 = time.perf_counter()
    u, w = float(grid.u[j]), float(grid.v[i])
    fixed = fix(problem, grid, u, w)
    prob = fixed.to_scp()
    nit, best = 0, None
    verdicts = 0
    k = 0
    while k < len(starts):
        x0, warm = starts[k]
        opts = dict(options)
        if warm is not None or k == 0:
            opts["max_iter"] = min(int(opts.get("max_iter", MAP_ITER)), MAP_ITER)
        x0 = np.clip(np.asarray(x0, dtype=float), fixed.space.lower, fixed.space.upper)
        res = solve(prob, x0, warm_start=warm, **opts)
        nit += res.nit
        ok = bool(res.success and res.kkt.max <= res.tol)
        if ok:
            best = (res, True)
            break
        if np.all(np.isfinite(res.x)):
            viol = fixed.violation(res.x)
            if best is None or (not best[1] and viol < best[2]):
                best = (res, False, viol)
        if res.status is Status.INFEASIBLE:
            verdicts += 1
            if verdicts >= 2 or k == len(starts) - 1:
                break
            k = len(starts) - 1  # a second opinion from the last start (the optimum)
            continue
        k += 1
    wall = time.perf_counter() - t0
    res = best[0] if best is not None else res
    x = np.asarray(res.x, dtype=float)
    feasible = best is not None and best[1]
    finite = bool(np.all(np.isfinite(x)))
    gaps = _constraint_gaps(fixed, x) if finite else {}
    values = _constraint_values(fixed, x) if finite else {}
    grad = (np.nan, np.nan)
    if feasible:
        grad = tuple(
            bound_derivative(fixed, res, (grid.index[a], "lower"))
            + bound_derivative(fixed, res, (grid.index[a], "upper"))
            for a in (0, 1)
        )
    pair = {f"{n}_{s}" for n in grid.names for s in ("min", "max")}
    active = (
        tuple(
            k
            for k, g in (limit_gaps(fixed, x).items() if finite else ())
            if g <= ACTIVE_TOL and k not in pair
        )
        if feasible
        else ()
    )
    viol = 0.0 if feasible else (fixed.violation(x) if finite else np.inf)
    status = res.status.name
    if not feasible and verdicts and res.status is not Status.INFEASIBLE:
        status = "INFEASIBLE"  # the least-violation design came from another start
    return MapPoint(
        i=i,
        j=j,
        u=u,
        v=w,
        x=x,
        fun=float(res.fun) if finite else np.nan,
        feasible=feasible,
        violation=float(viol),
        gaps=gaps,
        values=values,
        grad=(float(grad[0]), float(grad[1])),
        status=status,
        kkt=float(res.kkt.max),
        nit=int(nit),
        wall=float(wall),
        active=active,
        hessian=None if res.hessian is None else np.array(res.hessian),
    )


def chain(
    problem: DesignProblem,
    grid: MapGrid,
    nodes: Sequence[tuple[int, int]],
    seed: MapPoint | None,
    fallback,
    options: dict,
) -> list[MapPoint]:
    """Solve ``nodes`` in order, each from the point before it (from ``seed`` for the
    first): warm (its design and curvature), then its design cold, then ``fallback``
    (a design: the optimum) cold."""
    out = []
    prev = seed
    for i, j in nodes:
        starts = []
        if prev is not None and np.all(np.isfinite(prev.x)):
            warm = SimpleNamespace(hessian=prev.hessian) if prev.hessian is not None else None
            starts += [(prev.x, warm), (prev.x, None)]
        starts.append((np.asarray(fallback, dtype=float), None))
        pt = solve_point(problem, grid, i, j, starts, options)
        out.append(pt)
        prev = pt
    return out


def _outwards(n: int, k: int) -> tuple[list[int], list[int]]:
    """Indices from ``k`` up and from ``k`` down, ``k`` excluded."""
    return list(range(k + 1, n)), list(range(k - 1, -1, -1))


# ----- the map -----------------------------------------------------------------------------
@dataclass
class FeasibilityMap:
    """A map of two variables: its grid, mode and points ``points[i][j]`` (row ``i`` of
    ``v``, column ``j`` of ``u``); arrays over the grid, shape ``(n_v, n_u)``."""

    grid: MapGrid
    mode: str
    points: list[list[MapPoint]]
    constraints: tuple[str, ...] = ()
    timing: dict[str, float] = field(default_factory=dict)
    tol: float = 1e-8  # a slice's feasibility tolerance (relative violation)

    def _array(self, fun) -> Array:
        return np.array([[fun(p) for p in row] for row in self.points], dtype=float)

    @property
    def names(self) -> tuple[str, str]:
        """The two variables, ``u``'s then ``v``'s."""
        return self.grid.names

    @property
    def fun(self) -> Array:
        """The objective where feasible (``f*`` in a projection), NaN elsewhere."""
        return self._array(lambda p: p.fun if p.feasible else np.nan)

    @property
    def feasible(self) -> npt.NDArray[np.bool_]:
        """Where every limit holds (:attr:`MapPoint.feasible`)."""
        return self._array(lambda p: p.feasible).astype(bool)

    @property
    def failed(self) -> npt.NDArray[np.bool_]:
        """Where neither a feasible optimum nor infeasibility was found (see MapPoint.failed)."""
        return self._array(lambda p: p.failed).astype(bool)

    @property
    def violation(self) -> Array:
        """The largest relative violation at each point's design, 0 where feasible."""
        return self._array(lambda p: p.violation)

    def gaps(self, kind: str) -> Array:
        """The relative slack of constraint ``kind`` at each point's design."""
        return self._array(lambda p: p.gaps.get(kind, np.nan))

    def boundary_field(self, kind: str) -> Array:
        """A field whose zero level is the boundary of constraint ``kind`` on the map.

        In a slice, the slack itself (a slack within the tolerance of zero counts as
        satisfied, as the point's feasibility does). In a projection the slack is zero wherever the
        limit is active (a plateau, not a level line), so the field is the slack where
        it is violated, and on an active node next to violated ones the slack
        extrapolated linearly from the two violated nodes beyond it (exact for a
        violation linear across the boundary; the largest over the four directions),
        a small positive number where that gives none (the boundary at the node); on a
        satisfied node away from the violated ones the slack, or 1 where the limit is
        active (any positive value: no zero level runs between satisfied nodes).
        """
        g = self.gaps(kind)
        tiny = 1e-9
        if self.mode == "slice":
            return np.where((g >= -self.tol) & (g < tiny), tiny, g)
        out = np.where(g < -tiny, g, np.where(g > ACTIVE_TOL, g, 1.0))
        u, v = self.grid.u, self.grid.v
        ni, nj = g.shape
        for i in range(ni):
            for j in range(nj):
                if not -tiny <= g[i, j] <= ACTIVE_TOL:
                    continue  # violated, or inactive: its slack is the field's value
                best = None
                for di, dj in ((0, 1), (0, -1), (1, 0), (-1, 0)):
                    i1, j1, i2, j2 = i + di, j + dj, i + 2 * di, j + 2 * dj
                    if not (0 <= i1 < ni and 0 <= j1 < nj) or not g[i1, j1] < -tiny:
                        continue
                    e = tiny
                    if 0 <= i2 < ni and 0 <= j2 < nj and g[i2, j2] < g[i1, j1]:
                        # the secant through the nodes 2 and 1 at this node (the grid is not
                        # uniform where the optimum's node moved onto its value)
                        c0, c1, c2 = (v[i], v[i1], v[i2]) if di else (u[j], u[j1], u[j2])
                        slope = (g[i1, j1] - g[i2, j2]) / (c1 - c2)
                        e = max(g[i1, j1] + slope * (c0 - c1), tiny)
                    best = e if best is None else max(best, e)
                if best is not None:
                    out[i, j] = best
        return out

    def region_field(self) -> Array:
        """Negative where no design meets every limit: the smallest boundary field
        (NaN at a failed point)."""
        if not self.constraints:
            return np.where(self.failed, np.nan, 1.0)
        f = np.min([self.boundary_field(k) for k in self.constraints], axis=0)
        f = np.where(self.feasible, np.maximum(f, 1e-9), np.minimum(f, -1e-9))
        return np.where(self.failed, np.nan, f)


def _optimum_point(problem: DesignProblem, grid: MapGrid, result, i: int, j: int) -> MapPoint:
    """The optimum as the map's node ``(i, j)`` (its own values there: no solve)."""
    fixed = fix(problem, grid, grid.u[j], grid.v[i])
    x = np.asarray(result.x, dtype=float)
    grad = tuple(
        bound_derivative(problem, result, (grid.index[a], "lower"))
        + bound_derivative(problem, result, (grid.index[a], "upper"))
        for a in (0, 1)
    )
    pair = {f"{n}_{s}" for n in grid.names for s in ("min", "max")}
    return MapPoint(
        i=i,
        j=j,
        u=float(grid.u[j]),
        v=float(grid.v[i]),
        x=x,
        fun=float(result.fun),
        feasible=bool(result.success),
        violation=0.0,
        gaps=_constraint_gaps(fixed, x),
        values=_constraint_values(fixed, x),
        grad=(float(grad[0]), float(grad[1])),
        status="OPTIMUM",
        kkt=float(result.kkt.max),
        nit=0,
        wall=0.0,
        active=tuple(
            k for k, g in limit_gaps(problem, x).items() if g <= ACTIVE_TOL and k not in pair
        ),
        hessian=None if result.hessian is None else np.array(result.hessian),
    )


def map_tasks(
    problem: DesignProblem, result, grid: MapGrid, mode: str = "projection"
) -> list[dict]:
    """The tasks of a map: ``[slice]`` (``kind = "map_slice"``), or the column through
    the optimum then one task a row (``kind = "map_line"``; a row's ``seed`` is filled
    in from the column's points: :func:`row_seed`)."""
    if mode not in MODES:
        raise StudyError(f"map mode must be one of {MODES}, got {mode!r}")
    base = f"map/{grid.names[0]},{grid.names[1]}/{mode}/{grid.tag}"
    common = dict(names=list(grid.names), u=grid.u.tolist(), v=grid.v.tolist())
    if mode == "slice":
        return [dict(kind="map_slice", key=f"{base}/slice", x=list(map(float, result.x)), **common)]
    j0 = _column(grid, result)
    out = [dict(kind="map_line", key=f"{base}/column", line="column", k=j0, **common)]
    out += [
        dict(kind="map_line", key=f"{base}/row/{i}", line="row", k=i, **common)
        for i in range(grid.v.size)
    ]
    return out


def _column(grid: MapGrid, result) -> int:
    """The column the chains start from: the optimum's, else the nearest to it."""
    if grid.at is not None:
        return grid.at[1]
    return int(np.argmin(np.abs(grid.u - np.asarray(result.x)[grid.index[0]])))


def grid_of(problem: DesignProblem, spec: dict) -> MapGrid:
    names = tuple(spec["names"])
    u, v = np.asarray(spec["u"], dtype=float), np.asarray(spec["v"], dtype=float)
    idx = tuple(problem.space.names.index(n) for n in names)
    return MapGrid(names, idx, u, v, None)


def run_line(
    problem: DesignProblem, result, spec: dict, options: dict, seed: MapPoint | None = None
) -> list[MapPoint]:
    """One ``map_line`` task: the column through the optimum (its points, the optimum's
    own included), or row ``spec["k"]`` from ``seed`` (its point of that column, not
    solved again) outwards both ways."""
    grid = grid_of(problem, spec)
    x_opt = np.asarray(result.x, dtype=float)
    if spec["line"] == "column":
        j0 = int(spec["k"])
        vi = x_opt[grid.index[1]]
        hit = np.flatnonzero(np.isclose(grid.v, vi, rtol=0, atol=1e-12 * max(abs(vi), 1.0)))
        on = abs(grid.u[j0] - x_opt[grid.index[0]]) <= 1e-12 * max(abs(grid.u[j0]), 1.0)
        if hit.size and on:  # the optimum is a node: the column starts there, unsolved
            i0 = int(hit[0])
            first = _optimum_point(problem, grid, result, i0, j0)
            pts = [first]
        else:
            i0 = int(np.argmin(np.abs(grid.v - vi)))
            first = chain(problem, grid, [(i0, j0)], None, x_opt, options)[0]
            pts = [first]
        up, down = _outwards(grid.v.size, i0)
        pts += chain(problem, grid, [(i, j0) for i in up], first, x_opt, options)
        pts += chain(problem, grid, [(i, j0) for i in down], first, x_opt, options)
        return sorted(pts, key=lambda p: p.i)
    i = int(spec["k"])
    if seed is None:
        raise StudyError("a map row needs its seed: the column's point in that row")
    right, left = _outwards(grid.u.size, seed.j)
    pts = chain(problem, grid, [(i, j) for j in right], seed, x_opt, options)
    pts += chain(problem, grid, [(i, j) for j in left], seed, x_opt, options)
    return sorted(pts, key=lambda p: p.j)


def assemble(
    problem: DesignProblem,
    grid: MapGrid,
    column: Sequence[MapPoint],
    rows: Sequence[Sequence[MapPoint]],
    timing: dict | None = None,
) -> FeasibilityMap:
    """The projection from its column and its rows (each without the column's point)."""
    points = []
    for i, row in enumerate(rows):
        full = sorted([*row, column[i]], key=lambda p: p.j)
        if [p.j for p in full] != list(range(grid.u.size)):
            raise PressoptError(f"map row {i}: columns {[p.j for p in full]}")
        points.append(full)
    return FeasibilityMap(
        grid, "projection", points, tuple(c.kind for c in problem.constraints), dict(timing or {})
    )


def projection_map(
    problem: DesignProblem,
    result,
    names: Sequence[str] | None = None,
    ranges=None,
    n: int = MAP_POINTS,
    options: dict | None = None,
) -> FeasibilityMap:
    """The projection map of ``names`` (default :func:`default_pair`) serially: the
    column through the optimum, then every row."""
    t0 = time.perf_counter()
    opts = {"backend": result.backend, "tol": result.tol} | dict(options or {})
    names = tuple(names) if names else default_pair(problem, result.x)
    grid = map_grid(problem, result.x, names, ranges, n, options=opts)
    tasks = map_tasks(problem, result, grid)
    column = run_line(problem, result, tasks[0], opts)
    rows = [run_line(problem, result, t, opts, seed=column[t["k"]]) for t in tasks[1:]]
    nit = sum(p.nit for p in column) + sum(p.nit for r in rows for p in r)
    return assemble(problem, grid, column, rows, {"wall": time.perf_counter() - t0, "nit": nit})


def slice_map(
    problem: DesignProblem,
    x,
    names: Sequence[str] | None = None,
    ranges=None,
    n: int = MAP_POINTS,
    grid: MapGrid | None = None,
    tol: float = 1e-8,
) -> FeasibilityMap:
    """The slice through ``x``: the model at every grid point with the other variables
    at ``x``, the grid evaluated as one batch of designs. A point is feasible where no
    limit is violated by more than ``tol`` relative (the solver's tolerance: a design on
    a limit stays feasible despite rounding)."""
    t0 = time.perf_counter()
    x = np.asarray(x, dtype=float)
    if grid is None:
        names = tuple(names) if names else default_pair(problem, x)
        grid = map_grid(problem, x, names, ranges, n, options={"tol": tol})
    U, V = np.meshgrid(grid.u, grid.v)  # (n_v, n_u)
    X = np.tile(x, (U.size, 1))
    X[:, grid.index[0]] = U.ravel()
    X[:, grid.index[1]] = V.ravel()
    fun = problem.objective_batch(X)
    gaps, values = _gaps_batch(problem, X)
    kinds = tuple(c.kind for c in problem.constraints)
    points = []
    for i in range(grid.v.size):
        row = []
        for j in range(grid.u.size):
            k = i * grid.u.size + j
            gk = {kind: float(gaps[kind][k]) for kind in kinds}
            vk = {kind: float(values[kind][k]) for kind in kinds}
            worst = max([-g for g in gk.values()] + [0.0])
            row.append(
                MapPoint(
                    i=i,
                    j=j,
                    u=float(grid.u[j]),
                    v=float(grid.v[i]),
                    x=X[k],
                    fun=float(fun[k]),
                    feasible=bool(worst <= tol),
                    violation=float(worst),
                    gaps=gk,
                    values=vk,
                    active=tuple(kd for kd, g in gk.items() if abs(g) <= ACTIVE_TOL),
                )
            )
        points.append(row)
    return FeasibilityMap(
        grid, "slice", points, kinds, {"wall": time.perf_counter() - t0, "nit": 0}, tol=tol
    )


def _gaps_batch(problem: DesignProblem, X: Array) -> tuple[dict[str, Array], dict[str, Array]]:
    """:func:`limit_gaps` and the values of the constraints at every row of ``X``: one
    batch press for the closed-form ones; the refined cycle maxima and sampled signals
    point by point."""
    p = problem.space.press(problem.base, X)
    out, vals = {}, {}
    for spec in problem.constraints:
        lo, hi = problem.constraint_bounds(spec)
        if problem.is_signal(spec) or spec.kind in ("torque_max", "bearing_force_max"):
            out[spec.kind] = np.array([limit_gaps(problem, x)[spec.kind] for x in X])
            vals[spec.kind] = np.array([_constraint_values(problem, x)[spec.kind] for x in X])
            continue
        g = np.real(np.asarray(problem.constraint_function(spec)(p)))
        g = g.reshape(X.shape[0], -1)
        scale = (
            abs(spec.bound) if spec.bound != 0 else np.maximum(np.max(np.abs(g), axis=1), 1e-300)
        )
        out[spec.kind] = np.min(np.minimum(hi - g, g - lo), axis=1) / scale
        vals[spec.kind] = _tightest(spec, g)
    return out, vals


# ----- outputs ---------------------------------------------------------------------------------
def map_json(problem: DesignProblem, fm: FeasibilityMap) -> dict:
    """The map in display units, for maps.json (``grad``: df*/du, df*/dv per display
    unit)."""
    from ..units import UNITS

    vu, vv = (problem.space.free[j] for j in fm.grid.index)
    ku, kv = UNITS[vu.unit][0], UNITS[vv.unit][0]
    pts = []
    for row in fm.points:
        for p in row:
            pts.append(
                {
                    "i": p.i,
                    "j": p.j,
                    "u": vu.display(p.u),
                    "v": vv.display(p.v),
                    "feasible": p.feasible,
                    "status": p.status,
                    "fun": p.fun,
                    "violation": p.violation,
                    "gaps": dict(p.gaps),
                    "values": dict(p.values),
                    "grad": [p.grad[0] * ku, p.grad[1] * kv],
                    "kkt": p.kkt,
                    "nit": p.nit,
                    "active": list(p.active),
                    "design": {
                        v.name: v.display(xi) for v, xi in zip(problem.space.free, p.x, strict=True)
                    },
                }
            )
    return {
        "names": list(fm.names),
        "mode": fm.mode,
        "units": [vu.unit, vv.unit],
        "u": [vu.display(a) for a in fm.grid.u],
        "v": [vv.display(a) for a in fm.grid.v],
        "constraints": list(fm.constraints),
        "timing": dict(fm.timing),
        "feasible": int(fm.feasible.sum()),
        "failed": int(fm.failed.sum()),
        "points": pts,
    }


def map_rows(problem: DesignProblem, fm: FeasibilityMap) -> list[dict]:
    """One row per grid point (display units), for maps.csv."""
    rows = []
    for row in fm.points:
        for p in row:
            r = {
                "map": ",".join(fm.names),
                "mode": fm.mode,
                "i": p.i,
                "j": p.j,
                "feasible": p.feasible,
                "status": p.status,
                "f": p.fun,
                "violation": p.violation,
                "nit": p.nit,
                "active": " ".join(p.active),
            }
            for v, xi in zip(problem.space.free, p.x, strict=True):
                r[f"{v.name} [{v.unit}]"] = v.display(xi)
            for k, g in p.gaps.items():
                r[f"slack {k}"] = g
            for k, g in p.values.items():
                r[f"{k} [SI]"] = g
            rows.append(r)
    return rows


def summary_lines(problem: DesignProblem, fm: FeasibilityMap) -> list[str]:
    """What the command line prints for one map."""
    from ..design.measures import snapped

    vu, vv = (problem.space.free[j] for j in fm.grid.index)
    u0, u1, v0, v1 = (
        snapped(var, float(ax[k]))
        for var, ax in ((vu, fm.grid.u), (vv, fm.grid.v))
        for k in (0, -1)
    )
    n = fm.feasible.size
    f = fm.fun
    fin = np.isfinite(f)
    head = (
        f"  {fm.names[0]} x {fm.names[1]} ({fm.mode}, {fm.grid.u.size} x "
        f"{fm.grid.v.size}: {vu.display(u0):.5g} to {vu.display(u1):.5g} {vu.unit}, "
        f"{vv.display(v0):.5g} to {vv.display(v1):.5g} {vv.unit}): {int(fm.feasible.sum())} of {n} "
        "points feasible"
    )
    if fin.any():
        head += f", f from {np.nanmin(f):.6g} to {np.nanmax(f):.6g}"
    out = [head]
    if fm.failed.any():
        out.append(f"    {int(fm.failed.sum())} points did not converge (left blank)")
    out.append(
        f"    {fm.timing.get('nit', 0)} iterations, {fm.timing.get('wall', 0.0):.1f} s of solves"
    )
    return out


def write_outputs(folder, problem: DesignProblem, maps: Sequence[FeasibilityMap]) -> list:
    """``maps.json`` and ``maps.csv`` in ``folder``; returns their paths."""
    from .explore import write_tables

    doc = {"maps": [map_json(problem, m) for m in maps]}
    return write_tables(folder, "maps", doc, [r for m in maps for r in map_rows(problem, m)])
