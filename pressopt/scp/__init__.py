"""Sequential convex programming: trust-region QPs through cvxpy, Clarabel and OSQP.

Importing this package is light: cvxpy and the QP solvers are imported on first use.

The structured form (what the press-design layer uses)::

    from pressopt.scp import Problem, SmoothTerm, Constraint, AggregationConstraint, Signal
    from pressopt.scp import solve

    acc = Signal(fun, jac, theta, dt=fun_t, d2t=fun_tt, period=2 * np.pi, name="a")
    prob = Problem(n, lb=lb, ub=ub, x_scale=ref)
    prob.add_objective(acc.maxabs(), weight=1.0)              # max_t |a(x, t)|, exact
    prob.add_objective(SmoothTerm(f, grad), weight=0.1)       # + 0.1 f(x)
    prob.add_constraint(Constraint(c, jac_c, lb=0.0))         # c(x) >= 0
    prob.add_constraint(AggregationConstraint(torque.max(), ub=t_max))
    res = solve(prob, x0, backend="clarabel")                 # or "osqp"; path="cvxpy"

``res`` is an :class:`SCPResult`: ``x, fun, status, message, success, nit, nfev, njev``,
``multipliers`` (per constraint, per bound, and the peak rows of each signal family, in
physical units with ``df*/d(bound) = -multiplier``), ``kkt`` (scaled residuals) and
``history``. The scipy-compatible front is :func:`pressopt.scp.minimize.minimize`.
"""

from __future__ import annotations

from pressopt.scp.backends import QP_BACKENDS, QPStatus, register
from pressopt.scp.model import (
    AggregationConstraint,
    Constraint,
    EvaluationError,
    OffsetAggregation,
    Problem,
    SmoothTerm,
)
from pressopt.scp.signals import Aggregation, Signal
from pressopt.scp.solver import (
    KKT,
    IterationLog,
    Multipliers,
    PeakMultipliers,
    SCPResult,
    Status,
    solve,
)

__all__ = [
    "KKT",
    "QP_BACKENDS",
    "Aggregation",
    "AggregationConstraint",
    "Constraint",
    "EvaluationError",
    "IterationLog",
    "Multipliers",
    "OffsetAggregation",
    "PeakMultipliers",
    "Problem",
    "QPStatus",
    "SCPResult",
    "SmoothTerm",
    "Signal",
    "Status",
    "register",
    "solve",
]
