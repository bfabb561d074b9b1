"""Sequential convex programming: trust-region QPs through cvxpy, Clarabel and OSQP.

Importing this package is light: cvxpy and the QP solvers are imported on first use.

>>> from pressopt.scp import Problem, SmoothTerm, Constraint, Signal, solve  # doctest: +SKIP
"""

from __future__ import annotations

from pressopt.scp.backends import QP_BACKENDS, QPStatus, register
from pressopt.scp.problem import (
    AggregationConstraint,
    Constraint,
    EvaluationError,
    Problem,
    SmoothTerm,
)
from pressopt.scp.signals import Aggregation, Signal
from pressopt.scp.solver import KKT, IterationLog, Multipliers, SCPResult, Status, solve

__all__ = [
    "KKT",
    "QP_BACKENDS",
    "Aggregation",
    "AggregationConstraint",
    "Constraint",
    "EvaluationError",
    "IterationLog",
    "Multipliers",
    "Problem",
    "QPStatus",
    "SCPResult",
    "SmoothTerm",
    "Signal",
    "Status",
    "register",
    "solve",
]
