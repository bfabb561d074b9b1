"""Pareto fronts of the press design problem: anchors, sweeps, front quality.

Three ways to trace a front, each a sweep of SCP subproblems (:func:`pressopt.scp.solve`)
warm-started from the nearest point already solved, in the objectives normalised by the
utopia ``u`` and nadir ``N`` of the anchors' payoff table, ``fbar = (f - u) / (N - u)``:

* :func:`weighted_sum`: ``min sum_k w_k fbar_k`` over a simplex lattice of weights. It
  finds only the convex part of a front, and spreads its points unevenly.
* :func:`epsilon_constraint`: ``min fbar_p  s.t.  f_j <= eps_j`` over a grid of bounds.
* :func:`nbi`: normal boundary intersection (Das & Dennis (1998), SIAM J. Optim. 8,
  631-657) in its inequality form (Pascoletti & Serafini (1984), J. Optim. Theory Appl.
  42, 499-524)::

      min  s   s.t.  fbar(x) - s d <= Phi beta,

  ``Phi beta`` evenly spread on the convex hull of the individual minima (CHIM), ``d`` the
  quasi-normal ``Phi e``. Each objective enters with a positive coefficient, so max-type
  objectives such as delta_a = max|a| stay convex epigraph constraints (a normalised
  normal constraint would bound them from below, which the SCP cannot take exactly). The
  step ``s`` is one auxiliary variable appended to the design vector.

:func:`refine` then adds NBI points in the widest gaps of any front (midpoints of
neighbouring points, farthest from the front first): on a front whose anchors coincide
(a degenerate CHIM) many lattice targets of plain NBI land on the same boundary point.

All of them add ``augment * sum_k fbar_k`` to the scalarised objective, so that points of
a flat part of the front (a zero weight, an inactive bound) are Pareto optimal and not
only weakly so.

The anchors (:func:`anchors`) are the corners of every sweep and give the utopia and
nadir. They are independent solves, one per objective (:func:`anchor`, merged by
:func:`anchor_front`), which ``pressopt pareto --workers N`` runs in parallel. Each
subproblem of a sweep here starts from the solved point nearest to it in the sweep's
parameter space, and a failed one is tried again from the next-nearest (``pressopt
pareto`` starts each point from its nearest anchor instead, so that its points are
independent tasks). Every point
keeps its design, objectives [SI], metrics and the :class:`SCPResult` behind it; failed
solves are kept with their status and left out of the non-dominated set.

>>> from pressopt import pareto                                  # doctest: +SKIP
>>> front = pareto.nbi(problem, divisions=9, progress=True)      # 55 points, 3 objectives
>>> front.hypervolume(), front.spacing(), front.X[front.knee()]
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from .._typing import Array
from ..errors import ModelError, StudyError
from ..scp import (
    Aggregation,
    AggregationConstraint,
    Constraint,
    OffsetAggregation,
    Problem,
    SCPResult,
    Signal,
    SmoothTerm,
    Status,
    solve,
)
from ..scp.signals import Family

__all__ = [
    "Objectives",
    "ParetoFront",
    "nondominated",
    "simplex_lattice",
    "anchors",
    "anchor",
    "anchor_front",
    "weighted_sum",
    "epsilon_constraint",
    "nbi",
    "gap_coverage",
    "refine",
    "coincident",
    "MERGE_TOL",
]

AUGMENT = 1e-4  # weight of sum(fbar) added to every scalarisation (proper Pareto points)
RANGE_TINY = 1e-12  # relative utopia-nadir range below which an objective does not conflict
HV_REF = 1.1  # default hypervolume reference point in normalised objectives
#: designs within this fraction of every variable's range are one design
#: (:meth:`ParetoFront.merged`). Repeated solves of one point agree to about 1e-7 of the
#: range (KKT tolerance 1e-8); distinct points of the paper study's front differ by 1e-2
#: or more: 1e-5 sits between, two decades from each (0.1 um on a 10 mm range of r).
MERGE_TOL = 1e-5


# ----------------------------------------------------------------- the problem
@dataclass
class Objectives:
    """A multi-objective problem in SCP terms: objective terms and a problem builder.

    Parameters
    ----------
    names : tuple of str
        Objective names.
    terms : tuple of SmoothTerm or Aggregation
        Each objective as an SCP term [SI].
    build : callable ``build(weights, bounds) -> Problem``
        The SCP problem minimising ``sum_k weights[k] * f_k`` subject to the constraints
        of the design problem and ``f_k <= bounds[k]`` (weights and bounds keyed by name,
        as coefficients of the SI objectives).
    x0 : ndarray, shape (n,)
        Default start point [SI].
    values : callable ``values(x) -> ndarray, shape (m,)``, optional
        Objective values [SI] (default: the terms evaluated with continuous extremes).
    metrics : callable ``metrics(x) -> dict``, optional
        Every reported measure of a design.
    variables : tuple of str, optional
        Names of the design variables (for records).
    x_scale : ndarray, shape (n,), optional
        Typical magnitudes of the design variables (distinct-design test, lifting).
    scales : ndarray, shape (m,), optional
        Typical magnitudes of the objectives [SI], used before the anchors are known
        (default: ``|f(x0)|``, 1 where that is 0).
    x_range : ndarray, shape (n,), optional
        Width of each variable's bounds [SI] (the tolerance of coincident designs).
    """

    names: tuple[str, ...]
    terms: tuple[SmoothTerm | Aggregation, ...]
    build: Callable[[dict[str, float], dict[str, float]], Problem]
    x0: Array
    values: Callable[[Array], Array] | None = None
    metrics: Callable[[Array], dict] | None = None
    variables: tuple[str, ...] | None = None
    x_scale: Array | None = None
    scales: Array | None = None
    x_range: Array | None = None

    def __post_init__(self):
        if len(self.names) < 2:
            raise StudyError(f"a Pareto front needs >= 2 objectives, got {list(self.names)}")
        if len(set(self.names)) != len(self.names):
            raise StudyError(f"objectives must be unique, got {list(self.names)}")
        if len(self.terms) != len(self.names):
            raise StudyError("objectives: one term per name")
        self.x0 = np.asarray(self.x0, dtype=float)
        if self.values is None:
            terms = self.terms
            self.values = lambda x: np.array([term_value(t, x) for t in terms])
        if self.variables is None:
            self.variables = tuple(f"x{i}" for i in range(self.x0.size))
        if self.scales is None:
            f0 = np.abs(np.asarray(self.values(self.x0), dtype=float))
            self.scales = np.where(np.isfinite(f0) & (f0 > 0), f0, 1.0)
        self.scales = np.asarray(self.scales, dtype=float)
        if self.scales.shape != (self.m,) or not np.all(self.scales > 0):
            raise StudyError(
                f"objective scales must be {self.m} positive numbers, got {self.scales}"
            )

    @property
    def m(self) -> int:
        """The number of objectives."""
        return len(self.names)

    @classmethod
    def from_terms(
        cls, base: Problem, terms: dict[str, SmoothTerm | Aggregation], x0, **kw
    ) -> Objectives:
        """From a constraint-only SCP problem ``base`` and named objective terms."""

        def build(weights, bounds):
            prob = Problem(
                n=base.n,
                objective=list(base.objective),
                constraints=list(base.constraints),
                lb=base.lb,
                ub=base.ub,
                x_scale=base.x_scale,
            )
            for k, w in weights.items():
                if w > 0:
                    prob.add_objective(terms[k], w)
            for k, ub in bounds.items():
                prob.add_constraint(_bound_constraint(terms[k], ub, k))
            return prob

        xs = kw.pop("x_scale", base.x_scale)
        if "x_range" not in kw and base.lb is not None and base.ub is not None:
            width = np.asarray(base.ub, float) - np.asarray(base.lb, float)
            kw["x_range"] = width if np.all(np.isfinite(width) & (width > 0)) else None
        return cls(tuple(terms), tuple(terms.values()), build, x0, x_scale=xs, **kw)

    @classmethod
    def from_design(cls, problem, objectives: Sequence[str] | None = None) -> Objectives:
        """From a :class:`~pressopt.design.problem.DesignProblem` (its ``to_scp`` builds each QP).

        The objectives are evaluated with ``problem.objective_values`` and each point's
        metrics with ``problem.metrics``.
        """
        from ..design.problem import OBJECTIVES

        names = tuple(OBJECTIVES if objectives is None else objectives)
        bad = [k for k in names if k not in OBJECTIVES]
        if bad:
            raise StudyError(f"unknown objectives {bad}; known: {OBJECTIVES}")
        norm = problem.normalisation

        def build(weights, bounds):
            # to_scp divides each weight by the problem's normalisation: undo it
            return problem.to_scp(
                weights={k: w * norm[k] for k, w in weights.items()}, objective_bounds=dict(bounds)
            )

        def values(x):
            v = problem.objective_values(x)
            return np.array([v[k] for k in names])

        return cls(
            names,
            tuple(problem.objective_term(k) for k in names),
            build,
            problem.space.vector(problem.base),
            values=values,
            metrics=problem.metrics,
            variables=problem.space.names,
            x_scale=problem.space.scale,
            scales=np.array([norm[k] for k in names], float),
            x_range=problem.space.upper - problem.space.lower,
        )


def _as_objectives(problem, objectives) -> Objectives:
    if isinstance(problem, Objectives):
        if objectives is not None and tuple(objectives) != problem.names:
            raise StudyError(
                f"objectives {list(objectives)} differ from the problem's {list(problem.names)}"
            )
        return problem
    return Objectives.from_design(problem, objectives)


def term_value(term: SmoothTerm | Aggregation, x) -> float:
    """Value of an SCP objective term at ``x``: continuous extremes for max-type kinds."""
    x = np.asarray(x, dtype=float)
    if isinstance(term, SmoothTerm):
        return float(np.asarray(term.fun(x)).reshape(()))
    if isinstance(term, OffsetAggregation):
        return term_value(term.smooth, x) + term_value(term.agg, x)
    sig = term.signal
    if term.smooth:
        return float(term.weights @ sig.values(x, sig.grid))
    return float(sum(c * Family(sig, ch).values(x).value for ch, c in term.families()))


def _bound_constraint(term, ub: float, name: str):
    if isinstance(term, OffsetAggregation):
        return AggregationConstraint(term.agg, ub=ub, name=f"{name} <= eps", offset=term.smooth)
    if isinstance(term, SmoothTerm):
        return Constraint(
            lambda x: np.array([term.fun(x)]),
            lambda x: term.grad(x)[None, :],
            ub=ub,
            name=f"{name} <= eps",
        )
    return AggregationConstraint(term, ub=ub, name=f"{name} <= eps")


# ----------------------------------------------------------------- dominance
def nondominated(F: npt.ArrayLike, valid: npt.ArrayLike | None = None) -> Array:
    """Mask of the non-dominated rows of ``F`` (minimisation), one broadcast comparison.

    Row ``i`` is dominated when some row ``j`` is no worse in every objective and better
    in one. Equal rows do not dominate each other (both stay). Rows with ``valid`` False
    or a non-finite entry are neither kept nor allowed to dominate.

    Parameters
    ----------
    F : array_like, shape (n, m)
        Objective values, one row per point.
    valid : array_like of bool, shape (n,), optional
        Rows that take part (default: all).

    Returns
    -------
    ndarray of bool, shape (n,)
    """
    F = np.asarray(F, dtype=float)
    if F.ndim != 2:
        raise ModelError(f"F must have shape (n, m), got {F.shape}")
    ok = np.all(np.isfinite(F), axis=1)
    if valid is not None:
        ok &= np.asarray(valid, bool)
    A, B = F[:, None, :], F[None, :, :]  # (i, j, m): does j dominate i?
    dom = np.all(B <= A, axis=2) & np.any(B < A, axis=2) & ok[None, :]
    return ok & ~np.any(dom, axis=1)


def coincident(
    X: npt.ArrayLike,
    scale: npt.ArrayLike,
    tol: float = MERGE_TOL,
    valid: npt.ArrayLike | None = None,
) -> Array:
    """Group the rows of ``X`` that are one design: each row's group is its first row.

    Rows ``i`` and ``j`` coincide when ``|X_i - X_j| <= tol * scale`` in every variable;
    a group holds the rows linked by a chain of coinciding pairs (single linkage, so the
    grouping does not depend on the order of the rows). Rows with ``valid`` False or a
    non-finite entry are a group of their own.

    Parameters
    ----------
    X : array_like, shape (n, n_var)
        Designs [SI].
    scale : array_like, shape (n_var,)
        Positive width of each variable's range [SI].
    tol : float
        Tolerance, a fraction of ``scale`` [1] (:data:`MERGE_TOL`).
    valid : array_like of bool, shape (n,), optional
        Rows that take part (default: all).

    Returns
    -------
    ndarray of int, shape (n,)
        Index of the first row of each row's group.
    """
    X = np.asarray(X, dtype=float)
    if X.ndim != 2:
        raise ModelError(f"X must have shape (n, n_var), got {X.shape}")
    n = X.shape[0]
    ok = np.all(np.isfinite(X), axis=1)
    if valid is not None:
        ok &= np.asarray(valid, bool)
    Z = X / np.asarray(scale, dtype=float)
    with np.errstate(invalid="ignore"):
        near = np.all(np.abs(Z[:, None, :] - Z[None, :, :]) <= tol, axis=2)
    near &= ok[:, None] & ok[None, :]
    label = np.arange(n)
    for i in range(n):  # in index order: the first row of a group labels it
        if label[i] != i:
            continue
        todo = [i]
        while todo:
            j = todo.pop()
            new = np.flatnonzero(near[j] & (label > i))
            new = new[label[new] == new]  # not yet in a group
            label[new] = i
            todo.extend(new.tolist())
    return label


def simplex_lattice(m: int, divisions: int) -> Array:
    """The simplex lattice of Das & Dennis (1998): all ``w >= 0``, ``sum w = 1``, in steps
    of ``1/divisions``; shape ``(C(divisions + m - 1, m - 1), m)``."""
    if m < 2 or divisions < 1:
        raise StudyError(
            f"simplex lattice needs m >= 2 objectives and divisions >= 1, got "
            f"m = {m}, divisions = {divisions}"
        )
    rows = [c for c in itertools.product(range(divisions + 1), repeat=m - 1) if sum(c) <= divisions]
    W = np.array([[*c, divisions - sum(c)] for c in rows], float) / divisions
    return W[np.lexsort(W.T[::-1])]


def _divisions_for(m: int, n_points: int) -> int:
    """Smallest lattice with at least ``n_points`` points."""
    h = 1
    while math.comb(h + m - 1, m - 1) < n_points:
        h += 1
    return h


# ----------------------------------------------------------------- the front
@dataclass
class ParetoFront:
    """Points of a Pareto front with the solves behind them (pymoo naming).

    Attributes
    ----------
    X : ndarray, shape (n, n_var)
        Designs [SI] (NaN where a solve raised before it had a design).
    F : ndarray, shape (n, n_obj)
        Objective values [SI].
    objectives : tuple of str
    method : str
        ``"anchors"``, ``"weighted_sum"``, ``"epsilon_constraint"`` or ``"nbi"``.
    results : list of SCPResult or None
        The final solve of each point (None when the solve raised).
    status : list of Status
    messages : list of str
    metrics : list of dict
        Every reported measure of each design (empty for failed points).
    targets : ndarray, shape (n, k)
        The sweep parameter of each point: weights, bounds [SI] or CHIM coordinates beta.
    kinds : list of str
        ``"anchor"`` for the anchor points a sweep starts from, else the method.
    utopia, nadir : ndarray, shape (n_obj,)
        From the anchors' payoff table [SI].
    payoff : ndarray, shape (n_obj, n_obj)
        Row ``k``: the objectives at anchor ``k`` [SI].
    nfev, njev : ndarray of int, shape (n,)
        Model evaluations (the solver's, plus one for the objectives at the answer) and
        gradient evaluations of each point (all its solves).
    wall_time : float
        Seconds for the whole front (anchors included when the sweep computed them,
        not when they were given).
    cpu_time : float
        Process CPU seconds for the same (robust to other load on the machine).
    variables : tuple of str
    x_scale : ndarray, shape (n_var,), optional
    x_range : ndarray, shape (n_var,), optional
        Width of each variable's bounds [SI]: the scale of :data:`MERGE_TOL`.
    members : list of tuple of int
        The solves behind each point, as indices of the points of the sweep before
        :meth:`merged` (default: each point its own solve, ``(i,)``).
    member_targets : list of ndarray, shape (k_i, n_target)
        The sweep parameter (``targets``) of every solve behind each point, in the order
        of ``members``: all the weights (bounds, beta) that led to the design.
    """

    X: Array
    F: Array
    objectives: tuple[str, ...]
    method: str
    results: list[SCPResult | None]
    status: list[Status]
    messages: list[str]
    metrics: list[dict]
    targets: Array
    kinds: list[str]
    utopia: Array
    nadir: Array
    payoff: Array
    nfev: Array
    njev: Array
    wall_time: float = 0.0
    cpu_time: float = 0.0
    variables: tuple[str, ...] = ()
    x_scale: Array | None = None
    info: dict = field(default_factory=dict)
    x_range: Array | None = None
    members: list[tuple[int, ...]] | None = None
    member_targets: list[Array] | None = None

    def __post_init__(self):
        self.X = np.asarray(self.X, dtype=float)
        self.F = np.asarray(self.F, dtype=float)
        T = np.asarray(self.targets, dtype=float)
        if T.ndim != 2:
            T = T.reshape(len(self), -1) if T.size else np.zeros((len(self), 0))
        self.targets = T
        if self.members is None:
            self.members = [(i,) for i in range(len(self))]
        if self.member_targets is None:
            self.member_targets = [self.targets[i : i + 1].copy() for i in range(len(self))]

    def __len__(self) -> int:
        return self.F.shape[0]

    @property
    def n_solves(self) -> int:
        """Number of solves behind the points (more than ``len`` after :meth:`merged`)."""
        return int(sum(len(m) for m in self.members))

    @property
    def target_label(self) -> str:
        """Title of the sweep targets in tables: ``"weights (delta_a, delta_v, p_loss)"``
        for a weighted sum, else ``"targets"`` (bounds [SI] or CHIM coordinates)."""
        if self.method == "weighted_sum":
            return f"weights ({', '.join(self.objectives)})"
        return "targets"

    def target_text(self, i: int) -> str:
        """Every target that led to point ``i``: ``"(1, 0, 0); (0.5, 0.5, 0)"`` (``-`` for
        a target the point has not, such as the bounds of an anchor)."""
        return "; ".join(
            "(" + ", ".join(f"{t:.6g}" if np.isfinite(t) else "-" for t in row) + ")"
            for row in self.member_targets[i]
        )

    def design_scale(self) -> Array:
        """Scale of each variable for the coincidence test [SI]: the width of its bounds
        (``x_range``), else ``x_scale``, else the largest magnitude in ``X`` (at least 1)."""
        for s in (self.x_range, self.x_scale):
            if s is not None:
                s = np.asarray(s, dtype=float)
                if s.shape == (self.X.shape[1],) and np.all(np.isfinite(s) & (s > 0)):
                    return s
        with np.errstate(invalid="ignore"):
            big = np.nanmax(np.abs(self.X), axis=0) if len(self) else np.ones(self.X.shape[1])
        return np.where(np.isfinite(big) & (big > 1.0), big, 1.0)

    def merged(self, tol: float = MERGE_TOL) -> ParetoFront:
        """The front with one point per distinct design (:func:`coincident`).

        Sweeps reach one design from several targets (a weighted sum from several
        weights, a bound that is not active). The merged point keeps the first solve's
        design, objectives, result, status and metrics, its ``kind`` is ``"anchor"`` if
        any of its solves was an anchor, and it lists every solve in ``members`` and
        every target in ``member_targets``; ``nfev`` and ``njev`` add up its solves.
        Failed points are never merged. ``info["merge_tol"]`` records ``tol``.
        """
        label = coincident(self.X, self.design_scale(), tol, self.success)
        groups: dict[int, list[int]] = {}
        for i, g in enumerate(label):
            groups.setdefault(int(g), []).append(i)
        rows = list(groups.values())  # in the order of their first point
        first = [g[0] for g in rows]

        def take(seq):
            return [seq[i] for i in first]

        return ParetoFront(
            X=self.X[first],
            F=self.F[first],
            objectives=self.objectives,
            method=self.method,
            results=take(self.results),
            status=take(self.status),
            messages=take(self.messages),
            metrics=take(self.metrics),
            targets=self.targets[first],
            kinds=[
                "anchor" if any(self.kinds[i] == "anchor" for i in g) else self.kinds[g[0]]
                for g in rows
            ],
            utopia=self.utopia,
            nadir=self.nadir,
            payoff=self.payoff,
            nfev=np.array([int(self.nfev[g].sum()) for g in rows], int),
            njev=np.array([int(self.njev[g].sum()) for g in rows], int),
            wall_time=self.wall_time,
            cpu_time=self.cpu_time,
            variables=self.variables,
            x_scale=self.x_scale,
            x_range=self.x_range,
            info={**self.info, "merge_tol": tol},
            members=[tuple(sorted(k for i in g for k in self.members[i])) for g in rows],
            member_targets=[np.vstack([self.member_targets[i] for i in g]) for g in rows],
        )

    # ----- masks and counts -----------------------------------------------------
    @property
    def success(self) -> Array:
        """Mask of points whose solve converged feasibly (``SCPResult.success``)."""
        return np.array([r is not None and r.success for r in self.results], bool)

    @property
    def nondominated(self) -> Array:
        """Mask of successful points that no other successful point dominates."""
        return nondominated(self.F, self.success)

    @property
    def failed(self) -> list[int]:
        """Indices of the points whose solve failed (kept, with their status)."""
        return [int(i) for i in np.flatnonzero(~self.success)]

    @property
    def kkt(self) -> Array:
        """Largest scaled KKT residual of each point's final solve (inf if none)."""
        return np.array([r.kkt.max if r is not None else np.inf for r in self.results])

    def evaluations(self, gradient_cost: float = 1.0) -> int:
        """Model evaluations of the front, a gradient counted as ``gradient_cost`` of them."""
        return int(round(self.nfev.sum() + gradient_cost * self.njev.sum()))

    def distinct(self, tol: float = MERGE_TOL, mask: Array | None = None) -> int:
        """Number of distinct designs among ``mask`` (default: non-dominated points).

        Two designs are one when they differ by at most ``tol`` times the variable's
        range in every variable (:func:`coincident`, as :meth:`merged` groups them).
        """
        mask = self.nondominated if mask is None else np.asarray(mask, bool)
        if not np.any(mask):
            return 0
        return int(np.unique(coincident(self.X[mask], self.design_scale(), tol)).size)

    # ----- quality --------------------------------------------------------------
    def normalise(self, F: npt.ArrayLike | None = None) -> Array:
        """``(F - utopia) / (nadir - utopia)`` [1]."""
        F = self.F if F is None else np.asarray(F, dtype=float)
        return (F - self.utopia) / (self.nadir - self.utopia)

    def hypervolume(self, ref: npt.ArrayLike | None = None, normalise: bool = True) -> float:
        """Hypervolume of the non-dominated points (moocore, minimisation).

        Parameters
        ----------
        ref : array_like, shape (n_obj,), optional
            Reference point, in normalised objectives if ``normalise`` else [SI].
            Default: 1.1 in every normalised objective (its SI image if not normalising).
        normalise : bool
            Compute in ``(F - utopia) / (nadir - utopia)`` (unit box from utopia to nadir).
        """
        import moocore

        F = self.F[self.nondominated]
        if ref is None:
            ref = np.full(len(self.objectives), HV_REF)
            if not normalise:
                ref = self.utopia + ref * (self.nadir - self.utopia)
        ref = np.broadcast_to(np.asarray(ref, dtype=float), (len(self.objectives),))
        if normalise:
            F = self.normalise(F)
        F = F[np.all(F < ref, axis=1)]
        return float(moocore.hypervolume(F, ref=ref)) if F.shape[0] else 0.0

    def spacing(self) -> float:
        """Schott's spacing of the non-dominated points in normalised objectives [1].

        ``sqrt(sum (d_i - mean d)^2 / (n - 1))`` with ``d_i`` the L1 distance to the
        nearest other point (Schott (1995), MSc thesis, MIT); 0 for evenly spread points.
        """
        Z = self._unique_normalised()
        if Z.shape[0] < 2:
            return 0.0
        d = _nearest(Z, ord=1)
        return float(np.sqrt(np.sum((d - d.mean()) ** 2) / (d.size - 1)))

    def max_gap(self) -> float:
        """Largest Euclidean distance from a non-dominated point to its nearest neighbour
        (normalised objectives) [1]; the widest hole of the front as sampled."""
        Z = self._unique_normalised()
        return float(_nearest(Z).max()) if Z.shape[0] > 1 else np.inf

    def _unique_normalised(self) -> Array:
        Z = self.normalise(self.F[self.nondominated])
        _, first = np.unique(np.round(Z, 12), axis=0, return_index=True)  # drop repeats
        return Z[np.sort(first)]

    def knee(self) -> int:
        """Index of the knee point: the non-dominated point farthest below the hyperplane
        through the normalised anchors (Das (1999), Struct. Optim. 18, 107-115; the
        "maximum distance to the CHIM" knee of Branke et al. (2004), PPSN VIII).

        If the anchors are affinely dependent (coincident anchors) the plane
        ``sum fbar = 1`` through the unit points is used.
        """
        idx = np.flatnonzero(self.nondominated)
        if idx.size == 0:
            raise StudyError("the front has no successful non-dominated point: no knee")
        nrm = _plane_normal(self.normalise(self.payoff))
        Z = self.normalise(self.F[idx])
        dist = (1.0 - Z @ nrm) / np.linalg.norm(nrm)
        return int(idx[int(np.argmax(dist))])

    # ----- output -------------------------------------------------------------------
    def to_records(self) -> list[dict]:
        """One JSON- and CSV-ready dict per point (plain floats, ints, strings, bools, and
        the lists ``members`` and ``member_targets``; the CSV writes them as JSON)."""
        nd, ok = self.nondominated, self.success
        out = []
        for i in range(len(self)):
            r = self.results[i]
            rec = {
                "index": i,
                "method": self.method,
                "kind": self.kinds[i],
                "status": self.status[i].name,
                "success": bool(ok[i]),
                "nondominated": bool(nd[i]),
                "message": self.messages[i],
                **{f"x.{v}": _num(self.X[i, j]) for j, v in enumerate(self.variables)},
                **{f"f.{k}": _num(self.F[i, j]) for j, k in enumerate(self.objectives)},
                **{f"target.{j}": _num(t) for j, t in enumerate(self.targets[i])},
                "kkt": _num(r.kkt.max) if r is not None else None,
                "kkt.stationarity": _num(r.kkt.stationarity) if r is not None else None,
                "kkt.feasibility": _num(r.kkt.feasibility) if r is not None else None,
                "kkt.complementarity": _num(r.kkt.complementarity) if r is not None else None,
                "nit": int(r.nit) if r is not None else 0,
                "nfev": int(self.nfev[i]),
                "njev": int(self.njev[i]),
                "solves": len(self.members[i]),
                "members": [int(k) for k in self.members[i]],
                "member_targets": [[_num(t) for t in row] for row in self.member_targets[i]],
                **{f"metric.{k}": _num(v) for k, v in self.metrics[i].items()},
            }
            out.append(rec)
        return out

    def to_csv(self, path) -> None:
        """Write :meth:`to_records` as CSV (the union of the records' keys; empty cells
        where a record lacks one, e.g. the metrics of a failed point)."""
        import csv
        import json

        recs = self.to_records()
        keys = list(dict.fromkeys(k for r in recs for k in r))
        with open(path, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=keys, restval="")
            w.writeheader()
            w.writerows(
                {
                    k: ("" if v is None else json.dumps(v) if isinstance(v, list) else v)
                    for k, v in r.items()
                }
                for r in recs
            )


def _num(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


def _nearest(Z: Array, ord: int = 2) -> Array:
    D = np.linalg.norm(Z[:, None, :] - Z[None, :, :], ord=ord, axis=2)
    np.fill_diagonal(D, np.inf)
    return D.min(axis=1)


def _plane_normal(A: Array) -> Array:
    """``n`` with ``A n = 1`` (the hyperplane ``n . z = 1`` through the rows of ``A``), or
    the normal of ``sum z = 1`` when the rows are affinely dependent."""
    m = A.shape[0]
    if np.all(np.isfinite(A)) and np.linalg.matrix_rank(A[:-1] - A[-1], tol=1e-9) == m - 1:
        try:
            return np.linalg.solve(A, np.ones(m))
        except np.linalg.LinAlgError:  # pragma: no cover - rank test above
            pass
    return np.ones(m)


def gap_coverage(sparse: ParetoFront, dense: ParetoFront, radius: float) -> int:
    """Number of non-dominated points of ``dense`` in the gaps of ``sparse``: farther than
    ``radius`` (normalised by ``sparse``'s utopia and nadir) from every point of ``sparse``.
    """
    A = sparse.normalise(sparse.F[sparse.nondominated])
    B = sparse.normalise(dense.F[dense.nondominated])
    if A.shape[0] == 0:
        return int(B.shape[0])
    d = np.linalg.norm(B[:, None, :] - A[None, :, :], axis=2).min(axis=1)
    return int(np.sum(d > radius))


# ----------------------------------------------------------------- solving
@dataclass
class _Point:
    x: Array
    f: Array
    result: SCPResult | None
    status: Status
    message: str
    nfev: int
    njev: int
    kind: str
    target: Array

    @property
    def ok(self) -> bool:
        return self.result is not None and self.result.success


def _solve(
    obj: Objectives, prob: Problem, x0: Array, opts: dict, n: int, kind: str, target: Array
) -> _Point:
    """One SCP solve; failures (a status or an exception) become a kept, failed point."""
    try:
        res = solve(prob, x0, **opts)
    except (ModelError, FloatingPointError, ValueError) as exc:
        nan = np.full(n, np.nan)
        return _Point(
            nan,
            np.full(obj.m, np.nan),
            None,
            Status.EVALUATION_FAILED,
            f"{type(exc).__name__}: {exc}",
            0,
            0,
            kind,
            target,
        )
    x = res.x[:n].copy()
    try:
        f = np.asarray(obj.values(x), dtype=float)
    except (ModelError, FloatingPointError, ValueError) as exc:  # pragma: no cover
        f = np.full(obj.m, np.nan)
        return _Point(
            x,
            f,
            res,
            res.status,
            f"{res.message}; objectives: {exc}",
            res.nfev,
            res.njev,
            kind,
            target,
        )
    # nfev + 1: the objectives evaluated once more at the answer
    return _Point(x, f, res, res.status, res.message, res.nfev + 1, res.njev, kind, target)


def _progress(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, leave=False)


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _front(
    obj: Objectives,
    pts: list[_Point],
    method: str,
    utopia,
    nadir,
    payoff,
    t0: tuple[float, float],
    metrics: bool,
    info: dict | None = None,
) -> ParetoFront:
    mets = []
    for p in pts:
        mets.append(obj.metrics(p.x) if (metrics and obj.metrics is not None and p.ok) else {})
    k = max((p.target.size for p in pts), default=0)
    T = np.full((len(pts), k), np.nan)
    for i, p in enumerate(pts):
        T[i, : p.target.size] = p.target
    return ParetoFront(
        X=np.array([p.x for p in pts]).reshape(len(pts), obj.x0.size),
        F=np.array([p.f for p in pts]).reshape(len(pts), obj.m),
        objectives=obj.names,
        method=method,
        results=[p.result for p in pts],
        status=[p.status for p in pts],
        messages=[p.message for p in pts],
        metrics=mets,
        targets=T,
        kinds=[p.kind for p in pts],
        utopia=np.asarray(utopia, float),
        nadir=np.asarray(nadir, float),
        payoff=np.asarray(payoff, float),
        nfev=np.array([p.nfev for p in pts], int),
        njev=np.array([p.njev for p in pts], int),
        wall_time=time.perf_counter() - t0[0],
        cpu_time=time.process_time() - t0[1],
        variables=tuple(obj.variables),
        x_scale=obj.x_scale,
        info=info or {},
    )


def anchors(
    problem,
    objectives: Sequence[str] | None = None,
    *,
    x0=None,
    augment: float = AUGMENT,
    metrics: bool = True,
    progress: bool = False,
    **solve_options,
) -> ParetoFront:
    """The anchor points: each objective's minimum, with a tie-break that makes it Pareto.

    Anchor ``k`` minimises ``f_k / c_k + augment * sum_(j != k) f_j / c_j`` with the a
    priori scales ``c`` (:attr:`Objectives.scales`; a DesignProblem's normalisation).
    ``f_k`` alone often ignores a variable (delta_v the crank speed, delta_a the phase
    angle): its minimisers form a set of weakly Pareto points on which the solver
    wanders. The augmented objective picks the Pareto point of that set (the
    lexicographic optimum where the active set is non-degenerate, within ``O(augment)``
    of it otherwise). A second-stage bound ``f_k <= f_k*`` would fail the constraint
    qualification at an interior minimum, where the gradient of ``f_k`` vanishes.

    The utopia is the column minimum, the nadir the column maximum of the payoff table
    (row ``k``: the objectives at anchor ``k``).

    Parameters
    ----------
    problem : DesignProblem or Objectives
        The problem: a design problem (its objectives, constraints and normalisation) or
        its :class:`Objectives`.
    objectives : sequence of str, optional
        Names of the objectives (a DesignProblem: default all three).
    x0 : array_like, shape (n,), optional
        Start of every solve [SI] (default: the base design).
    augment : float
        Weight of the other objectives [1].
    metrics : bool
        Compute each anchor's metrics.
    progress : bool
        Show a tqdm bar.
    **solve_options
        Passed to :func:`pressopt.scp.solve` (``backend``, ``tol``, ``max_iter``, ...).

    Returns
    -------
    ParetoFront
        ``method="anchors"``: point ``k`` is the anchor of objective ``k``.
    """
    t0 = _clock()
    obj = _as_objectives(problem, objectives)
    bar = _progress(obj.m, "anchors", progress)
    pts = []
    for k in range(obj.m):
        pts.append(anchor(obj, k, x0=x0, augment=augment, **solve_options))
        if bar:
            bar.update()
    if bar:
        bar.close()
    return anchor_front(obj, pts, t0=t0, metrics=metrics)


def anchor(
    problem,
    k: int,
    objectives: Sequence[str] | None = None,
    *,
    x0=None,
    augment: float = AUGMENT,
    **solve_options,
) -> _Point:
    """The anchor of objective ``k`` alone: one task of :func:`anchors`.

    The anchors are independent solves, so they may run in any order or in parallel
    (``pressopt pareto --workers N`` sends one task per objective);
    :func:`anchor_front` puts them together into the front :func:`anchors` returns.

    Parameters
    ----------
    problem : DesignProblem or Objectives
        The problem: a design problem (its objectives, constraints and normalisation) or
        its :class:`Objectives`.
    k : int
        Index of the objective.
    objectives, x0, augment, **solve_options
        See :func:`anchors`.

    Returns
    -------
    _Point
        The solve: design ``x``, objectives ``f`` [SI], result, status, evaluations.
    """
    obj = _as_objectives(problem, objectives)
    m = obj.m
    if not 0 <= k < m:
        raise StudyError(f"anchor index {k} out of range for {m} objectives")
    x0 = obj.x0 if x0 is None else np.asarray(x0, dtype=float)
    c = obj.scales
    w = {o: (1.0 if j == k else augment) / c[j] for j, o in enumerate(obj.names)}
    return _solve(obj, obj.build(w, {}), x0, solve_options, obj.x0.size, "anchor", np.eye(m)[k])


def anchor_front(
    problem,
    points: Sequence[_Point],
    objectives: Sequence[str] | None = None,
    *,
    t0: tuple[float, float] | None = None,
    metrics: bool = True,
) -> ParetoFront:
    """The front of the anchors from one :func:`anchor` solve per objective (in order).

    Parameters
    ----------
    problem : DesignProblem or Objectives
        The problem: a design problem (its objectives, constraints and normalisation) or
        its :class:`Objectives`.
    points : sequence of _Point
        Point ``k`` is the anchor of objective ``k``.
    objectives : sequence of str, optional
        Names of the objectives (see :func:`anchors`).
    t0 : (float, float), optional
        Wall and CPU clocks at the start (:attr:`ParetoFront.wall_time`; default: now).
    metrics : bool
        Compute each anchor's metrics.
    """
    obj = _as_objectives(problem, objectives)
    m = obj.m
    if len(points) != m:
        raise StudyError(f"anchor_front needs {m} anchors (one per objective), got {len(points)}")
    pts = list(points)
    P = np.array([p.f for p in pts]).reshape(m, m)
    okm = np.array([p.ok for p in pts])
    with np.errstate(all="ignore"):
        Pok = np.where(okm[:, None], P, np.nan)
        utopia = np.nanmin(Pok, axis=0) if okm.any() else np.full(m, np.nan)
        nadir = np.nanmax(Pok, axis=0) if okm.any() else np.full(m, np.nan)
    return _front(obj, pts, "anchors", utopia, nadir, P, _clock() if t0 is None else t0, metrics)


def _check_anchors(anc: ParetoFront) -> tuple[Array, Array]:
    if not np.all(anc.success):
        bad = [f"{anc.objectives[i]}: {anc.status[i].name} ({anc.messages[i]})" for i in anc.failed]
        raise StudyError("the anchor solves failed, so there is no utopia/nadir: " + "; ".join(bad))
    u, N = anc.utopia, anc.nadir
    rng = N - u
    flat = rng <= RANGE_TINY * np.maximum(1.0, np.abs(u))
    if np.any(flat):
        names = [anc.objectives[i] for i in np.flatnonzero(flat)]
        raise StudyError(
            f"objectives {names} take one value at every anchor (range "
            f"{rng[flat]}): they do not conflict with the others; drop them"
        )
    return u, rng


def _get_anchors(obj, anc, x0, augment, progress, opts):
    if anc is None:
        anc = anchors(obj, x0=x0, augment=augment, metrics=False, progress=progress, **opts)
    elif tuple(anc.objectives) != obj.names:
        raise StudyError(f"anchors are of {list(anc.objectives)}, not {list(obj.names)}")
    return anc


def _anchor_points(anc: ParetoFront, keys: Array) -> list[_Point]:
    out = []
    for k in range(len(anc)):
        out.append(
            _Point(
                anc.X[k].copy(),
                anc.F[k].copy(),
                anc.results[k],
                anc.status[k],
                anc.messages[k],
                int(anc.nfev[k]),
                int(anc.njev[k]),
                "anchor",
                keys[k],
            )
        )
    return out


def _sweep(
    obj: Objectives,
    keys: Array,
    start_keys: Array,
    starts: list[Array],
    task: Callable[[int, Array, Array], _Point],
    desc: str,
    progress: bool,
    retries: int = 1,
) -> list[_Point]:
    """Solve the subproblems ``task(i, x0, f0)`` in nearest-neighbour order of ``keys``,
    each started from the successful point with the nearest key (anchors first).

    A failed solve is tried again from the next-nearest solved points, at most
    ``retries`` times; the point keeps the evaluations and statuses of every attempt."""
    K = np.asarray(keys, float)
    solved_keys = [np.asarray(k, float) for k in start_keys]
    solved = [(np.asarray(x, float), f) for x, f in starts]
    todo = list(range(K.shape[0]))
    out: list[_Point | None] = [None] * K.shape[0]
    bar = _progress(len(todo), desc, progress)
    while todo:
        S = np.array(solved_keys)
        D = np.linalg.norm(K[todo][:, None, :] - S[None, :, :], axis=2)
        r, c = np.unravel_index(int(np.argmin(D)), D.shape)
        i = todo.pop(int(r))
        order = np.argsort(D[r], kind="stable")
        tried: list[str] = []
        nfev = njev = 0
        for c in order[: retries + 1]:
            x0, f0 = solved[int(c)]
            p = task(i, x0, f0)
            nfev, njev = nfev + p.nfev, njev + p.njev
            if p.ok:
                break
            tried.append(p.status.name)
        p.nfev, p.njev = nfev, njev
        if tried:
            what = "succeeded" if p.ok else "failed"
            p.message = (
                f"{p.message} [{len(tried) + p.ok} attempts from the nearest solved "
                f"points, {what} after {', '.join(tried)}]"
            )
        out[i] = p
        if p.ok:
            solved_keys.append(K[i])
            solved.append((p.x, p.f))
        if bar:
            bar.update()
    if bar:
        bar.close()
    return out


def weighted_sum(
    problem,
    divisions: int | None = None,
    objectives: Sequence[str] | None = None,
    *,
    n_points: int | None = None,
    anchor_front: ParetoFront | None = None,
    x0=None,
    augment: float = AUGMENT,
    retries: int = 1,
    metrics: bool = True,
    progress: bool = False,
    **solve_options,
) -> ParetoFront:
    """Weighted-sum front over a simplex lattice of weights on the normalised objectives.

    Each subproblem is ``min sum_k (w_k + augment) fbar_k``; the lattice corners are the
    anchors (computed here unless ``anchor_front`` is given).

    Parameters
    ----------
    problem : DesignProblem or Objectives
        The problem: a design problem (its objectives, constraints and normalisation) or
        its :class:`Objectives`.
    divisions : int, optional
        Lattice divisions ``H`` (``C(H + m - 1, m - 1)`` points).
    objectives : sequence of str, optional
        Names of the objectives (see :func:`anchors`).
    n_points : int, optional
        Instead of ``divisions``: the smallest lattice with at least this many points.
    anchor_front : ParetoFront, optional
        Anchors from :func:`anchors` (reused, not recomputed).
    x0, augment, metrics, progress, **solve_options
        See :func:`anchors`; ``augment`` [1] is the weight added to every objective.
    retries : int
        Further attempts of a failed subproblem, from the next-nearest solved points.

    Returns
    -------
    ParetoFront
        ``targets`` holds the lattice weights.
    """
    t0 = _clock()
    obj = _as_objectives(problem, objectives)
    H = _lattice_size(obj.m, divisions, n_points)
    anc = _get_anchors(obj, anchor_front, x0, augment, progress, solve_options)
    u, rng = _check_anchors(anc)
    W = simplex_lattice(obj.m, H)
    inner = W[~np.any(W == 1.0, axis=1)]
    n = obj.x0.size

    def task(i, xs, fs):
        w = inner[i]
        coef = {k: (w[j] + augment) / rng[j] for j, k in enumerate(obj.names)}
        return _solve(obj, obj.build(coef, {}), xs, solve_options, n, "weighted_sum", w)

    starts = [(anc.X[k], anc.F[k]) for k in range(obj.m)]
    pts = _anchor_points(anc, np.eye(obj.m))
    pts += _sweep(obj, inner, np.eye(obj.m), starts, task, "weighted sum", progress, retries)
    return _front(obj, pts, "weighted_sum", anc.utopia, anc.nadir, anc.payoff, t0, metrics)


def _lattice_size(m, divisions, n_points):
    if (divisions is None) == (n_points is None):
        raise StudyError("give exactly one of divisions (lattice divisions) and n_points")
    if divisions is None:
        if n_points < m:
            raise StudyError(f"n_points must be >= {m} (the anchors), got {n_points}")
        return _divisions_for(m, n_points)
    if divisions < 1:
        raise StudyError(f"divisions must be >= 1, got {divisions}")
    return int(divisions)


def epsilon_constraint(
    problem,
    levels: int = 5,
    objectives: Sequence[str] | None = None,
    *,
    primary: str | None = None,
    anchor_front: ParetoFront | None = None,
    x0=None,
    augment: float = AUGMENT,
    retries: int = 1,
    metrics: bool = True,
    progress: bool = False,
    **solve_options,
) -> ParetoFront:
    """Epsilon-constraint front: ``min fbar_p + augment * sum_j fbar_j  s.t.  f_j <= eps_j``.

    The bounds of each objective other than the primary one run over ``levels`` values
    evenly inside ``(utopia_j, nadir_j)`` (ends excluded: they are the anchors); with
    three or more objectives the grid of bounds holds combinations no design attains,
    whose solves end ``INFEASIBLE`` and are kept as failed points.

    Parameters
    ----------
    problem : DesignProblem or Objectives
        The problem: a design problem (its objectives, constraints and normalisation) or
        its :class:`Objectives`.
    levels : int
        Bound levels per constrained objective (``levels ** (m - 1)`` subproblems).
    objectives : sequence of str, optional
        Names of the objectives (see :func:`anchors`).
    primary : str, optional
        The minimised objective (default: the first).
    anchor_front, x0, augment, retries, metrics, progress, **solve_options
        See :func:`weighted_sum`.

    Returns
    -------
    ParetoFront
        ``targets`` holds the bounds [SI] of the constrained objectives (NaN for anchors).
    """
    t0 = _clock()
    obj = _as_objectives(problem, objectives)
    if levels < 1:
        raise StudyError(f"levels must be >= 1, got {levels}")
    p = 0 if primary is None else _index(obj, primary)
    anc = _get_anchors(obj, anchor_front, x0, augment, progress, solve_options)
    u, rng = _check_anchors(anc)
    others = [j for j in range(obj.m) if j != p]
    frac = np.arange(1, levels + 1) / (levels + 1)
    grid = np.array(list(itertools.product(frac, repeat=len(others))))  # normalised bounds
    n = obj.x0.size

    def task(i, xs, fs):
        eps = u[others] + grid[i] * rng[others]
        coef = {k: ((1.0 if j == p else 0.0) + augment) / rng[j] for j, k in enumerate(obj.names)}
        bounds = {obj.names[j]: float(e) for j, e in zip(others, eps, strict=True)}
        return _solve(obj, obj.build(coef, bounds), xs, solve_options, n, "epsilon_constraint", eps)

    akeys = (anc.F[:, others] - u[others]) / rng[others]
    pts = _anchor_points(anc, np.full((obj.m, len(others)), np.nan))
    starts = [(anc.X[k], anc.F[k]) for k in range(obj.m)]
    pts += _sweep(obj, grid, akeys, starts, task, "epsilon constraint", progress, retries)
    return _front(
        obj,
        pts,
        "epsilon_constraint",
        anc.utopia,
        anc.nadir,
        anc.payoff,
        t0,
        metrics,
        {"primary": obj.names[p]},
    )


def _index(obj, name):
    if name not in obj.names:
        raise StudyError(f"unknown objective {name!r}; known: {list(obj.names)}")
    return obj.names.index(name)


# ----------------------------------------------------------------- NBI
def nbi(
    problem,
    divisions: int | None = None,
    objectives: Sequence[str] | None = None,
    *,
    n_points: int | None = None,
    anchor_front: ParetoFront | None = None,
    x0=None,
    plane: str = "auto",
    augment: float = AUGMENT,
    retries: int = 1,
    metrics: bool = True,
    progress: bool = False,
    **solve_options,
) -> ParetoFront:
    """Normal boundary intersection, inequality form: an evenly spread front.

    For each ``beta`` of a simplex lattice::

        min  s + augment * sum_k fbar_k   s.t.  fbar_k(x) - s d_k <= (Phi beta)_k,

    ``Phi`` the normalised payoff table (column ``i``: anchor ``i``), ``d = Phi e /
    ||Phi e||`` the quasi-normal of the CHIM (Das & Dennis 1998), pointing away from the
    utopia. ``s`` is an extra variable (the design vector gets one more entry; the
    results' ``x`` keep it, the front's ``X`` does not). Max-type objectives enter as
    epigraph rows of shifted signals, exact like the others. The points reach nonconvex
    parts of the front, which a weighted sum cannot.

    Parameters
    ----------
    problem : DesignProblem or Objectives
        The problem: a design problem (its objectives, constraints and normalisation) or
        its :class:`Objectives`.
    divisions, n_points : int, optional
        Lattice of ``beta`` (see :func:`weighted_sum`); its corners are the anchors.
    objectives : sequence of str, optional
        Names of the objectives (see :func:`anchors`).
    plane : {"auto", "chim", "simplex"}
        ``"chim"``: the hull of the anchors; ``"simplex"``: the unit simplex of the
        normalised objectives (``Phi = I``, for coincident anchors, whose CHIM is
        degenerate); ``"auto"``: the CHIM unless it is degenerate.
    anchor_front, x0, augment, retries, metrics, progress, **solve_options
        See :func:`weighted_sum`.

    Returns
    -------
    ParetoFront
        ``targets`` holds ``beta``; ``info["plane"]`` the plane used, ``info["d"]`` the
        direction.
    """
    t0 = _clock()
    obj = _as_objectives(problem, objectives)
    H = _lattice_size(obj.m, divisions, n_points)
    anc = _get_anchors(obj, anchor_front, x0, augment, progress, solve_options)
    u, rng = _check_anchors(anc)
    m, n = obj.m, obj.x0.size
    Phi = ((anc.F - u) / rng).T  # column i: normalised anchor i
    degenerate = np.linalg.matrix_rank((Phi[:, :-1] - Phi[:, -1:]), tol=1e-6) < m - 1
    if plane not in ("auto", "chim", "simplex"):
        raise StudyError(f"unknown plane {plane!r}; known: ['auto', 'chim', 'simplex']")
    if plane == "chim" and degenerate:
        raise StudyError(
            "the anchors are affinely dependent (coincident anchors): the CHIM "
            "is degenerate; use plane='simplex'"
        )
    use = "simplex" if plane == "simplex" or (plane == "auto" and degenerate) else "chim"
    if use == "simplex":
        Phi = np.eye(m)
    d = Phi @ np.ones(m)
    d = d / np.linalg.norm(d)
    B = simplex_lattice(m, H)
    inner = B[~np.any(B == 1.0, axis=1)]
    base = obj.build({k: augment / rng[j] for j, k in enumerate(obj.names)}, {})
    lifted = _lift_problem(base, obj.x0)

    def task(i, xs, fs):
        target = Phi @ inner[i]
        fbar = (fs - u) / rng
        s0 = float(np.max((fbar - target) / d))
        prob = _nbi_problem(lifted, obj, u, rng, d, target)
        return _solve(obj, prob, np.append(xs, s0), solve_options, n, "nbi", inner[i])

    # anchors sit at the lattice corners when the plane is the CHIM
    akeys = (
        np.eye(m) if use == "chim" else np.linalg.lstsq(Phi, ((anc.F - u) / rng).T, rcond=None)[0].T
    )
    pts = _anchor_points(anc, np.eye(m))
    starts = [(anc.X[k], anc.F[k]) for k in range(m)]
    pts += _sweep(obj, inner, akeys, starts, task, "nbi", progress, retries)
    return _front(
        obj, pts, "nbi", anc.utopia, anc.nadir, anc.payoff, t0, metrics, {"plane": use, "d": d}
    )


def refine(
    problem,
    front: ParetoFront,
    n_new: int,
    objectives: Sequence[str] | None = None,
    *,
    neighbours: int = 6,
    augment: float = AUGMENT,
    retries: int = 1,
    metrics: bool = True,
    progress: bool = False,
    **solve_options,
) -> ParetoFront:
    """Fill the widest gaps of a front, one NBI subproblem per gap.

    Greedy: among the midpoints ``(z_i + z_j) / 2`` of each non-dominated point and its
    ``neighbours`` nearest others (normalised objectives), take the one farthest from
    every point of the front, and solve ``min s  s.t.  fbar(x) - s d <= midpoint``
    (the ray from the midpoint along the front's NBI direction ``d``; any point of that
    ray is the same target) from the design of ``z_i``. Repeat ``n_new`` times. A pair
    is used once, so a gap that is a hole of the front (its solve returns a point
    already there) is not tried again; a target whose subproblem failed counts as a
    point of the front for the gaps that follow (another pair with the same midpoint
    would fail there again).

    Parameters
    ----------
    problem : DesignProblem or Objectives
        The problem: a design problem (its objectives, constraints and normalisation) or
        its :class:`Objectives`.
    front : ParetoFront
        A front of ``problem`` with its utopia and nadir (any method).
    n_new : int
        Number of gap subproblems.
    neighbours : int
        Nearest neighbours of each point whose midpoints are candidates.
    objectives, augment, retries, metrics, progress, **solve_options
        See :func:`nbi`.

    Returns
    -------
    ParetoFront
        The points of ``front`` followed by the new ones (``kinds`` ``"refine"``,
        ``targets`` the midpoints in normalised objectives); ``method`` is
        ``front.method + "+refine"``.
    """
    t0 = _clock()
    obj = _as_objectives(problem, objectives)
    if tuple(front.objectives) != obj.names:
        raise StudyError(f"the front is of {list(front.objectives)}, not {list(obj.names)}")
    if n_new < 1:
        raise StudyError(f"n_new must be >= 1, got {n_new}")
    u, N = front.utopia, front.nadir
    rng = N - u
    if not np.all(np.isfinite(rng) & (rng > RANGE_TINY * np.maximum(1.0, np.abs(u)))):
        raise StudyError(f"the front's utopia {u} and nadir {N} do not span every objective")
    m, n = obj.m, obj.x0.size
    Phi = ((front.payoff - u) / rng).T
    if np.linalg.matrix_rank(Phi[:, :-1] - Phi[:, -1:], tol=1e-6) < m - 1:
        Phi = np.eye(m)
    d = Phi @ np.ones(m)
    d = d / np.linalg.norm(d)
    lifted = _lift_problem(
        obj.build({k: augment / rng[j] for j, k in enumerate(obj.names)}, {}), obj.x0
    )
    pts = [
        _Point(
            front.X[i].copy(),
            front.F[i].copy(),
            front.results[i],
            front.status[i],
            front.messages[i],
            int(front.nfev[i]),
            int(front.njev[i]),
            front.kinds[i],
            front.targets[i],
        )
        for i in range(len(front))
    ]
    used: set[tuple[int, int]] = set()
    failed: list[Array] = []  # targets whose subproblem failed: no gap is sought there again
    bar = _progress(n_new, "refine", progress)
    for _ in range(n_new):
        ok = np.array([p.ok for p in pts])
        F = np.array([p.f for p in pts])
        idx = np.flatnonzero(nondominated(F, ok))
        Z = (F[idx] - u) / rng
        D = np.linalg.norm(Z[:, None, :] - Z[None, :, :], axis=2)
        np.fill_diagonal(D, np.inf)
        best, pair = -1.0, None
        for a in range(len(idx)):
            for b in np.argsort(D[a])[:neighbours]:
                key = (int(min(idx[a], idx[b])), int(max(idx[a], idx[b])))
                if key in used or not np.isfinite(D[a, b]):
                    continue
                mid = 0.5 * (Z[a] + Z[b])
                gap = float(np.min(np.linalg.norm(np.vstack([Z, *failed]) - mid, axis=1)))
                if gap > best:
                    best, pair = gap, (a, int(b), key, mid)
        if pair is None:
            break
        a, b, key, mid = pair
        used.add(key)
        attempts, nfev, njev, tried = (a, b)[: retries + 1], 0, 0, []
        for c in attempts:
            p = _solve(
                obj,
                _nbi_problem(lifted, obj, u, rng, d, mid),
                np.append(pts[idx[c]].x, float(np.max((Z[c] - mid) / d))),
                solve_options,
                n,
                "refine",
                mid,
            )
            nfev, njev = nfev + p.nfev, njev + p.njev
            if p.ok:
                break
            tried.append(p.status.name)
        p.nfev, p.njev = nfev, njev
        if not p.ok:
            failed.append(mid[None, :])
        if tried:
            p.message += f" [{len(tried) + p.ok} attempts, failed ones: {', '.join(tried)}]"
        pts.append(p)
        if bar:
            bar.update()
    if bar:
        bar.close()
    out = _front(
        obj,
        pts,
        front.method + "+refine",
        u,
        N,
        front.payoff,
        t0,
        False,
        {**front.info, "refine_d": d},
    )
    out.metrics = list(front.metrics) + [
        obj.metrics(p.x) if (metrics and obj.metrics is not None and p.ok) else {}
        for p in pts[len(front) :]
    ]
    out.wall_time += front.wall_time
    out.cpu_time += front.cpu_time
    return out


def _nbi_problem(lifted: Problem, obj: Objectives, u, rng, d, target) -> Problem:
    n = lifted.n - 1
    prob = Problem(
        n=lifted.n,
        objective=list(lifted.objective),
        constraints=list(lifted.constraints),
        lb=lifted.lb,
        ub=lifted.ub,
        x_scale=lifted.x_scale,
    )
    e_s = np.zeros(lifted.n)
    e_s[n] = 1.0
    prob.add_objective(SmoothTerm(lambda z: float(z[n]), lambda z: e_s.copy(), name="s"), 1.0)
    for j, (name, term) in enumerate(zip(obj.names, obj.terms, strict=True)):
        c = float(rng[j] * d[j])  # SI shift of f_j per unit s
        rhs = float(u[j] + rng[j] * target[j])
        if isinstance(term, OffsetAggregation):  # one row: smooth - c s + aggregation <= rhs
            sm = term.smooth
            off = SmoothTerm(
                lambda z, t=sm, c=c: float(t.fun(z[:n])) - c * z[n],
                lambda z, t=sm, c=c: np.append(t.grad(z[:n]), -c),
                name=f"nbi {name} (smooth part)",
            )
            lifted_agg = Aggregation(
                _lift_signal(term.agg.signal, n),
                term.agg.kind,
                term.agg.weights if term.agg.kind == "weighted" else None,
            )
            prob.add_constraint(
                AggregationConstraint(lifted_agg, ub=rhs, name=f"nbi {name}", offset=off)
            )
            continue
        if isinstance(term, SmoothTerm):
            prob.add_constraint(
                Constraint(
                    lambda z, t=term, c=c: np.array([t.fun(z[:n]) - c * z[n]]),
                    lambda z, t=term, c=c: np.append(t.grad(z[:n]), -c)[None, :],
                    ub=rhs,
                    name=f"nbi {name}",
                )
            )
            continue
        if term.smooth:
            w = term.weights
            sig = term.signal
            prob.add_constraint(
                Constraint(
                    lambda z, w=w, sig=sig, c=c: np.array(
                        [w @ sig.values(z[:n], sig.grid) - c * z[n]]
                    ),
                    lambda z, w=w, sig=sig, c=c: np.append(w @ sig.jacobian(z[:n], sig.grid), -c)[
                        None, :
                    ],
                    ub=rhs,
                    name=f"nbi {name}",
                )
            )
            continue
        fams = term.families()
        if len(fams) != 1 or fams[0][1] != 1.0:
            raise StudyError(
                f"nbi: objective {name} is a {term.kind} aggregation; only max "
                "and maxabs of a signal can be bounded through an epigraph"
            )
        for sgn in fams[0][0]:
            prob.add_constraint(
                AggregationConstraint(
                    _shifted_signal(term.signal, n, float(sgn), c).max(),
                    ub=rhs,
                    name=f"nbi {name} ({'+' if sgn > 0 else '-'})",
                )
            )
    return prob


def _shifted_signal(sig: Signal, n: int, sgn: float, c: float) -> Signal:
    """``sgn * s(x, t) - c * z_n`` as a signal of the lifted vector ``z = (x, s)``."""

    def fun(z, t):
        return sgn * np.asarray(sig.fun(z[:n], t), float) - c * z[n]

    def jac(z, t):
        J = sgn * np.asarray(sig.jac(z[:n], t), float)
        return np.hstack([J, np.full((J.shape[0], 1), -c)])

    dt = None if sig.dt is None else (lambda z, t: sgn * np.asarray(sig.dt(z[:n], t), float))
    d2t = None if sig.d2t is None else (lambda z, t: sgn * np.asarray(sig.d2t(z[:n], t), float))
    return Signal(
        fun,
        jac,
        sig.grid,
        dt=dt,
        d2t=d2t,
        period=sig.period,
        name=f"{'' if sgn > 0 else '-'}{sig.name} - s",
    )


def _lift_signal(sig: Signal, n: int) -> Signal:
    def jac(z, t):
        J = np.asarray(sig.jac(z[:n], t), float)
        return np.hstack([J, np.zeros((J.shape[0], 1))])

    dt = None if sig.dt is None else (lambda z, t: sig.dt(z[:n], t))
    d2t = None if sig.d2t is None else (lambda z, t: sig.d2t(z[:n], t))
    return Signal(
        lambda z, t: sig.fun(z[:n], t),
        jac,
        sig.grid,
        dt=dt,
        d2t=d2t,
        period=sig.period,
        name=sig.name,
    )


def _lift_problem(prob: Problem, x0: Array) -> Problem:
    """The problem in ``z = (x, s)``: every term and constraint ignores ``s``."""
    n = prob.n
    sigs: dict[int, Signal] = {}

    def lift_agg(a: Aggregation) -> Aggregation:
        key = id(a.signal)
        if key not in sigs:
            sigs[key] = _lift_signal(a.signal, n)
        return Aggregation(sigs[key], a.kind, a.weights if a.kind == "weighted" else None)

    def lift_term(t):
        if isinstance(t, Aggregation):
            return lift_agg(t)
        hess = (
            None
            if t.hess is None
            else (lambda z, t=t: np.pad(np.asarray(t.hess(z[:n]), float), ((0, 1), (0, 1))))
        )
        return SmoothTerm(
            lambda z, t=t: t.fun(z[:n]),
            lambda z, t=t: np.append(np.asarray(t.grad(z[:n]), float), 0.0),
            hess,
            t.name,
        )

    cons = []
    for c in prob.constraints:
        if isinstance(c, AggregationConstraint):
            cons.append(
                AggregationConstraint(
                    lift_agg(c.agg),
                    c.lb,
                    c.ub,
                    c.name,
                    None if c.offset is None else lift_term(c.offset),
                )
            )
            continue
        hess = (
            None
            if c.hess is None
            else (lambda z, v, c=c: np.pad(np.asarray(c.hess(z[:n], v), float), ((0, 1), (0, 1))))
        )

        def jac(z, c=c):
            J = np.atleast_2d(np.asarray(c.jac(z[:n]), float))
            return np.hstack([J, np.zeros((J.shape[0], 1))])

        cons.append(Constraint(lambda z, c=c: c.fun(z[:n]), jac, c.lb, c.ub, hess, c.name))
    lb = np.full(n, -np.inf) if prob.lb is None else np.asarray(prob.lb, float)
    ub = np.full(n, np.inf) if prob.ub is None else np.asarray(prob.ub, float)
    xs = prob.x_scale
    if xs is not None:
        xs = np.append(np.asarray(xs, float), 1.0)
    elif np.all(np.isfinite(lb)) and np.all(np.isfinite(ub)):
        # the solver's default scale from x0 and the bounds, made explicit for x
        width = ub - lb
        base = np.maximum(np.abs(np.asarray(x0, float)), 1.0)
        xs = np.append(np.where((width > 0) & (width < base), width, base), 1.0)
    return Problem(
        n=n + 1,
        objective=[(w, lift_term(t)) for w, t in prob.objective],
        constraints=cons,
        lb=np.append(lb, -np.inf),
        ub=np.append(ub, np.inf),
        x_scale=xs,
    )
