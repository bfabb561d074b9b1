"""QP back ends: a registry kept in preference order (STYLE.md §5).

Each back end names the cvxpy solver it maps to and writes its options out. Native
statuses are mapped with ``.get(native, QPStatus.ERROR)`` so that an unknown one fails
closed. Besides the cvxpy path, each back end has a *direct* path: it is set up once per
QP shape with a fixed sparsity pattern and then only receives new numbers through the
solver's own update API (``clarabel.DefaultSolver.update``, ``osqp.OSQP.update``).

The QP handed to a direct back end is in OSQP's form::

    minimise 1/2 z' P z + q' z   subject to  l <= A z <= u

with ``P`` upper triangular. Rows whose finiteness pattern of ``l``/``u`` is fixed at
setup; only the values change.
"""

from __future__ import annotations

import enum
import functools
import importlib.util
import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .._typing import Array

# QP accuracy. The SCP loop tests KKT residuals of 1e-8 (scaled), so the QP must be solved
# well below that; Clarabel reaches 1e-10 in a few more interior-point iterations, and
# OSQP reaches machine precision by polishing once ADMM has found the active set
# (Stellato et al. (2020), Math. Prog. Comp. 12, §5.2).
CLARABEL_TOL = 1e-12
OSQP_EPS = 1e-7
OSQP_EPS_POLISH = 1e-5  # ADMM accuracy of the first polishing attempt
OSQP_EPS_ADMM = 1e-10  # ADMM accuracy that counts as optimal where polishing fails twice
OSQP_MAX_ITER = 20000
OSQP_RHO = 1.0  # initial ADMM step: the scaled QP has multipliers of order one (OSQP's default
# 0.1 took five times the iterations on the 720-row crank-slider QP of the benchmark)


@functools.cache
def _importable(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


class QPStatus(enum.Enum):
    """Canonical status of a QP solve."""

    OPTIMAL = "optimal"
    INACCURATE = "optimal_inaccurate"
    INFEASIBLE = "infeasible"
    UNBOUNDED = "unbounded"
    MAX_ITER = "max_iter"
    ERROR = "error"

    @property
    def ok(self) -> bool:
        """True when the solution may be used as a step."""
        return self in (QPStatus.OPTIMAL, QPStatus.INACCURATE)


@dataclass
class QPSolution:
    """Primal-dual solution of ``l <= A z <= u``: ``y > 0`` at an active upper side."""

    status: QPStatus
    z: Array | None = None
    y: Array | None = None
    iterations: int = 0
    backend: str = ""
    polished: bool = False


class QPBackend:
    """Base class of a QP back end (direct path); subclasses fill the class attributes."""

    name: ClassVar[str]
    t_core: float = 0.0  # time in the solver's own set-up, update and solve calls [s]
    solver: ClassVar[str]  # cvxpy solver name
    module: ClassVar[str]  # python module imported on first use
    options: ClassVar[dict[str, object]]
    status_map: ClassVar[dict[object, QPStatus]]

    @classmethod
    def available(cls) -> bool:
        """True when the solver module can be imported (looked up once)."""
        return _importable(cls.module)

    @classmethod
    def cvxpy_options(cls) -> dict[str, object]:
        """Options passed to ``cvxpy.Problem.solve`` for this solver."""
        return dict(cls.options)

    def setup(self, P: Array, A: Array, lfin: Array, ufin: Array) -> None:
        """Fix the pattern: dense masks ``P`` (n, n) upper, ``A`` (m, n) and finite sides."""
        raise NotImplementedError

    def solve(self, P: Array, q: Array, A: Array, l: Array, u: Array) -> QPSolution:
        """Solve with new values (same pattern); dense ``P`` upper triangular, ``A``."""
        raise NotImplementedError


QP_BACKENDS: dict[str, type[QPBackend]] = {}  # insertion order = preference order


def register(cls: type[QPBackend]) -> type[QPBackend]:
    """Class decorator adding a back end to :data:`QP_BACKENDS`."""
    QP_BACKENDS[cls.name] = cls
    return cls


def _pattern(mask: Array) -> tuple[Array, Array, Array, Array]:
    """CSC pattern of a dense mask: (indices, indptr, row of each entry, column of each)."""
    cols, rows = np.nonzero(mask.T)  # column-major order
    indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=mask.shape[1]))])
    return rows.astype(np.int64), indptr.astype(np.int64), rows, cols


@register
class Clarabel(QPBackend):
    """Clarabel interior-point solver (Goulart & Chen (2024), arXiv:2405.12762)."""

    name, solver, module = "clarabel", "CLARABEL", "clarabel"
    options = {
        "tol_gap_abs": CLARABEL_TOL,
        "tol_gap_rel": CLARABEL_TOL,
        "tol_feas": CLARABEL_TOL,
        "tol_ktratio": 1e-8,
        "max_iter": 200,
    }
    status_map: ClassVar[dict[object, QPStatus]] = {
        "Solved": QPStatus.OPTIMAL,
        "AlmostSolved": QPStatus.INACCURATE,
        "PrimalInfeasible": QPStatus.INFEASIBLE,
        "AlmostPrimalInfeasible": QPStatus.INFEASIBLE,
        "DualInfeasible": QPStatus.UNBOUNDED,
        "AlmostDualInfeasible": QPStatus.UNBOUNDED,
        "MaxIterations": QPStatus.MAX_ITER,
        "MaxTime": QPStatus.MAX_ITER,
        "NumericalError": QPStatus.ERROR,
        "InsufficientProgress": QPStatus.INACCURATE,
    }

    def setup(self, P: Array, A: Array, lfin: Array, ufin: Array) -> None:
        """Store the pattern; rows become ``A z <= u`` and ``-A z <= -l`` (nonnegative cone)."""
        import scipy.sparse as sp

        self.iu, self.il = np.flatnonzero(ufin), np.flatnonzero(lfin)
        Ac = np.vstack([A[self.iu], A[self.il]]) != 0
        self.sign = np.concatenate([np.ones(self.iu.size), -np.ones(self.il.size)])
        self.rowsel = np.concatenate([self.iu, self.il])
        self.P_ind, self.P_ptr, self.P_r, self.P_c = _pattern(np.triu(P != 0))
        self.A_ind, self.A_ptr, self.A_r, self.A_c = _pattern(Ac)
        self.shape_P, self.shape_A = P.shape, Ac.shape
        # flat positions (and signs) of the pattern entries in the dense P and A
        self.P_flat = self.P_r * P.shape[1] + self.P_c
        self.A_flat = self.rowsel[self.A_r] * A.shape[1] + self.A_c
        self.A_sgn = self.sign[self.A_r]
        self.sp = sp
        self.solver_obj = None

    def _mats(self, P: Array, A: Array) -> tuple[object, object]:
        sp = self.sp
        Pd = P[self.P_r, self.P_c]
        Ad = (A[self.rowsel[self.A_r], self.A_c]) * self.sign[self.A_r]
        Pm = sp.csc_matrix((Pd, self.P_ind, self.P_ptr), shape=self.shape_P)
        Am = sp.csc_matrix((Ad, self.A_ind, self.A_ptr), shape=self.shape_A)
        return Pm, Am

    def solve(self, P: Array, q: Array, A: Array, l: Array, u: Array) -> QPSolution:
        """Solve; the first call builds the solver, later calls update its data in place."""
        import clarabel

        b = np.concatenate([u[self.iu], -l[self.il]])
        try:
            if self.solver_obj is None:
                Pm, Am = self._mats(P, A)
                st = clarabel.DefaultSettings()
                for k, v in self.options.items():
                    setattr(st, k, v)
                st.verbose = False
                st.presolve_enable = False  # data updates need the full problem
                st.input_sparse_dropzeros = False  # keep the pattern fixed
                cones = [clarabel.NonnegativeConeT(b.size)]
                t0 = time.perf_counter()
                self.solver_obj = clarabel.DefaultSolver(Pm, q, Am, b, cones, st)
            else:  # values in the stored pattern order, no matrix objects
                Pd = P.ravel().take(self.P_flat)
                Ad = A.ravel().take(self.A_flat) * self.A_sgn
                t0 = time.perf_counter()
                self.solver_obj.update(P=Pd, q=q, A=Ad, b=b)
            sol = self.solver_obj.solve()
            self.t_core += time.perf_counter() - t0
        except BaseException as exc:  # the Rust side raises PanicException (a BaseException)
            if isinstance(exc, KeyboardInterrupt):
                raise
            self.solver_obj = None
            return QPSolution(QPStatus.ERROR, backend=self.name)
        status = self.status_map.get(str(sol.status), QPStatus.ERROR)
        if not status.ok:
            return QPSolution(status, iterations=int(sol.iterations), backend=self.name)
        zc = np.asarray(sol.z)
        y = np.zeros(A.shape[0])
        y[self.iu] += zc[: self.iu.size]  # each of iu, il holds distinct rows
        y[self.il] -= zc[self.iu.size :]
        return QPSolution(
            status, np.asarray(sol.x), y, iterations=int(sol.iterations), backend=self.name
        )


@register
class OSQP(QPBackend):
    """OSQP operator-splitting solver (Stellato et al. (2020), Math. Prog. Comp. 12).

    ADMM alone reaches ``eps_abs`` slowly on the epigraph rows of a minimax QP (they form
    an LP block with no curvature); polishing then solves the reduced KKT system of the
    active set exactly. So ADMM runs to :data:`OSQP_EPS_POLISH` and polishes; where the
    polish fails it goes on (warm) to :data:`OSQP_EPS` and polishes again, and where that
    fails too it runs alone to :data:`OSQP_EPS_ADMM`. The QP arrives scaled (variables and
    rows, see :mod:`pressopt.scp.model`; an aggregation constraint has a unit coefficient
    on its epigraph variable, so the multipliers are of order one and :data:`OSQP_RHO`
    starts there); OSQP's own Ruiz equilibration on top of that made ADMM stall at its
    iteration limit on the 720-row crank-slider epigraph QP (``benchmarks/bench_scp.py``),
    so it is off. There OSQP now needs about 1,400 iterations (18,500 before the row scale
    of aggregation constraints and the initial rho), where Clarabel needs about ten; the
    pruned QPs of the SCP loop (32 rows a family) take tens to hundreds.
    """

    name, solver, module = "osqp", "OSQP", "osqp"
    options = {
        "eps_abs": OSQP_EPS,
        "eps_rel": OSQP_EPS,
        "max_iter": OSQP_MAX_ITER,
        "polishing": True,
        "polish_refine_iter": 10,
        "scaling": 0,  # the QP arrives scaled; Ruiz on top stalls ADMM (benchmark)
        "adaptive_rho": True,
        "rho": OSQP_RHO,
        "check_termination": 10,
    }
    status_map: ClassVar[dict[object, QPStatus]] = {
        1: QPStatus.OPTIMAL,  # OSQP_SOLVED
        2: QPStatus.INACCURATE,  # OSQP_SOLVED_INACCURATE
        3: QPStatus.INFEASIBLE,  # OSQP_PRIMAL_INFEASIBLE
        4: QPStatus.INFEASIBLE,  # OSQP_PRIMAL_INFEASIBLE_INACCURATE
        5: QPStatus.UNBOUNDED,  # OSQP_DUAL_INFEASIBLE
        6: QPStatus.UNBOUNDED,  # OSQP_DUAL_INFEASIBLE_INACCURATE
        7: QPStatus.MAX_ITER,  # OSQP_MAX_ITER_REACHED
        8: QPStatus.MAX_ITER,  # OSQP_TIME_LIMIT_REACHED
        9: QPStatus.ERROR,  # OSQP_NON_CVX
    }

    @classmethod
    def cvxpy_options(cls) -> dict[str, object]:
        """cvxpy passes these to ``osqp.OSQP.setup``; it warm-starts by itself."""
        return dict(cls.options)

    def setup(self, P: Array, A: Array, lfin: Array, ufin: Array) -> None:
        """Store the pattern of ``P`` (upper) and ``A``."""
        import scipy.sparse as sp

        self.P_ind, self.P_ptr, self.P_r, self.P_c = _pattern(np.triu(P != 0))
        self.A_ind, self.A_ptr, self.A_r, self.A_c = _pattern(A != 0)
        self.shape_P, self.shape_A = P.shape, A.shape
        self.sp = sp
        self.solver_obj = None
        self.last: QPSolution | None = None

    def solve(self, P: Array, q: Array, A: Array, l: Array, u: Array) -> QPSolution:
        """Solve; later calls update values and warm-start from the previous solution."""
        import osqp

        sp = self.sp
        Pd, Ad = P[self.P_r, self.P_c], A[self.A_r, self.A_c]
        big = osqp.constant("OSQP_INFTY")
        lc, uc = np.maximum(l, -big), np.minimum(u, big)
        admm_only = False
        if self.solver_obj is None:
            Pm = sp.csc_matrix((Pd, self.P_ind, self.P_ptr), shape=self.shape_P)
            Am = sp.csc_matrix((Ad, self.A_ind, self.A_ptr), shape=self.shape_A)
        t0 = time.perf_counter()
        try:
            if self.solver_obj is None:
                self.solver_obj = osqp.OSQP()
                self.solver_obj.setup(Pm, q, Am, lc, uc, verbose=False, **self.options)
            else:
                self.solver_obj.update(q=q, l=lc, u=uc, Px=Pd, Ax=Ad)
                if self.last is not None and self.last.status.ok:
                    self.solver_obj.warm_start(x=self.last.z, y=self.last.y)
            # ADMM to OSQP_EPS_POLISH, where polishing mostly finds the active set; where it
            # does not, ADMM goes on from there to OSQP_EPS (warm) and polishes again
            self.solver_obj.update_settings(eps_abs=OSQP_EPS_POLISH, eps_rel=OSQP_EPS_POLISH)
            res = self.solver_obj.solve(raise_error=False)
            iters = int(res.info.iter)
            solved = (1, 2)  # OSQP_SOLVED, OSQP_SOLVED_INACCURATE: worth going on
            if int(res.info.status_polish) != 1 and int(res.info.status_val) in solved:
                self.solver_obj.update_settings(eps_abs=OSQP_EPS, eps_rel=OSQP_EPS)
                res = self.solver_obj.solve(raise_error=False)
                iters += int(res.info.iter)
            if int(res.info.status_polish) != 1 and int(res.info.status_val) in solved:
                # ADMM alone, to below the SCP tolerance
                self.solver_obj.update_settings(eps_abs=OSQP_EPS_ADMM, eps_rel=OSQP_EPS_ADMM)
                res = self.solver_obj.solve(raise_error=False)
                iters += int(res.info.iter)
                admm_only = True
            self.t_core += time.perf_counter() - t0
        except Exception:  # noqa: BLE001 - osqp raises ValueError/RuntimeError on bad data
            self.solver_obj = None
            return QPSolution(QPStatus.ERROR, backend=self.name)
        status = self.status_map.get(int(res.info.status_val), QPStatus.ERROR)
        polished = int(res.info.status_polish) == 1
        if status.ok and not polished and not (admm_only and status is QPStatus.OPTIMAL):
            status = QPStatus.INACCURATE
        out = QPSolution(status, backend=self.name, iterations=iters, polished=polished)
        if status.ok:
            out.z, out.y = np.array(res.x), np.array(res.y)
        self.last = out
        return out


def get_backend(name: str) -> type[QPBackend]:
    """The back-end class registered under ``name``; raises ValueError listing the known."""
    if name not in QP_BACKENDS:
        raise ValueError(f"unknown QP backend {name!r}; known: {list(QP_BACKENDS)}")
    return QP_BACKENDS[name]


def fallback_order(name: str) -> list[str]:
    """``name`` first, then the other available back ends in preference order."""
    get_backend(name)
    return [name] + [b for b, cls in QP_BACKENDS.items() if b != name and cls.available()]
