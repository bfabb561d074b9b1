"""The structured problem of the SCP solver and its scaled evaluation.

A :class:`Problem` is::

    minimise    sum_i w_i f_i(x) + sum_j w_j agg_j(s_j(x, .))
    subject to  lo_k <= c_k(x) <= hi_k          (smooth vector constraints, linear ones)
                lo_l <= agg_l(s_l(x, .)) <= hi_l (aggregations of sampled signals)
                lb <= x <= ub                   (bounds, kept at every iterate)

The solver works on a scaled copy (:class:`Model`): ``x = x_ref + D d`` with ``D`` the
variable scales, every constraint component multiplied by a row scale fixed at the start,
and each epigraph family divided by a family scale. Multipliers are unscaled on return.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pressopt.errors import ModelError
from pressopt.scp.signals import Aggregation, Family, FamilyEval

from .._typing import Array


class EvaluationError(ModelError):
    """A model callback returned NaN or inf at a design the solver asked for."""


@dataclass(frozen=True)
class SmoothTerm:
    """A smooth scalar objective term.

    Parameters
    ----------
    fun : callable ``fun(x) -> float``
    grad : callable ``grad(x) -> ndarray, shape (n,)``
    hess : callable ``hess(x) -> ndarray, shape (n, n)``, optional
        Exact Hessian; used (its PSD part) when every term and constraint has one.
    name : str
    """

    fun: Callable[[Array], float]
    grad: Callable[[Array], Array]
    hess: Callable[[Array], Array] | None = None
    name: str = "f"


@dataclass(frozen=True)
class Constraint:
    """Smooth vector constraint ``lb <= fun(x) <= ub`` (``lb == ub`` for equalities).

    Parameters
    ----------
    fun : callable ``fun(x) -> ndarray, shape (m,)``
    jac : callable ``jac(x) -> ndarray, shape (m, n)``
    lb, ub : float or ndarray, shape (m,)
        Bounds, ``-inf``/``inf`` where absent.
    hess : callable ``hess(x, v) -> ndarray, shape (n, n)``, optional
        Hessian of ``v @ fun(x)``.
    name : str
    """

    fun: Callable[[Array], Array]
    jac: Callable[[Array], Array]
    lb: Array | float = -np.inf
    ub: Array | float = np.inf
    hess: Callable[[Array, Array], Array] | None = None
    name: str = "c"


@dataclass(frozen=True)
class AggregationConstraint:
    """``lb <= agg + offset <= ub`` for an aggregation of a sampled signal (``max|a| <= amax``).

    ``offset``, optional, is a smooth scalar term added to the aggregation in the same
    row (``friction(x) + max E - min E <= eps``): the row is linearised in its smooth
    part and kept exact in the epigraph variables of the aggregation.
    """

    agg: Aggregation
    lb: float = -np.inf
    ub: float = np.inf
    name: str = ""
    offset: SmoothTerm | None = None


@dataclass(frozen=True)
class OffsetAggregation:
    """``agg + smooth``: an exact aggregation of a signal plus a smooth scalar term.

    As an objective term it is both terms; bounded (``<= eps``) it is one
    :class:`AggregationConstraint` row with the smooth part as its ``offset``. For
    pressopt's ``p_loss``: friction work plus the peak-to-peak of the cumulative work.
    """

    agg: Aggregation
    smooth: SmoothTerm
    name: str = ""


@dataclass
class Problem:
    """Structured smooth/convex-composite NLP for :func:`pressopt.scp.solve`.

    Parameters
    ----------
    n : int
        Number of design variables.
    objective : list of (weight, SmoothTerm | Aggregation)
    constraints : list of Constraint | AggregationConstraint
    lb, ub : ndarray, shape (n,)
        Variable bounds (``-inf``/``inf`` where absent).
    x_scale : ndarray, shape (n,), optional
        Typical magnitudes of the variables (OpenMDAO's ``ref``); default from ``x0``.
    """

    n: int
    objective: list[tuple[float, SmoothTerm | Aggregation]] = field(default_factory=list)
    constraints: list[Constraint | AggregationConstraint] = field(default_factory=list)
    lb: Array | None = None
    ub: Array | None = None
    x_scale: Array | None = None

    def add_objective(
        self, term: SmoothTerm | Aggregation | OffsetAggregation, weight: float = 1.0
    ) -> Problem:
        """Append ``weight * term`` to the objective; returns ``self``."""
        if isinstance(term, OffsetAggregation):
            self.objective.append((float(weight), term.smooth))
            self.objective.append((float(weight), term.agg))
            return self
        self.objective.append((float(weight), term))
        return self

    def add_constraint(self, con: Constraint | AggregationConstraint) -> Problem:
        """Append a constraint; returns ``self``."""
        self.constraints.append(con)
        return self


def _vec(v: Array | float, m: int, what: str) -> Array:
    a = np.broadcast_to(np.asarray(v, dtype=float), (m,)).copy()
    if np.any(np.isnan(a)):
        raise ModelError(f"{what} holds NaN")
    return a


@dataclass
class Point:
    """Everything the solver knows at one design (scaled units).

    Attributes
    ----------
    x : ndarray, shape (n,)  physical design
    f : float                scaled smooth objective (smooth terms and linear aggregations)
    g : ndarray, shape (n,)  its gradient with respect to the scaled variables
    v : ndarray, shape (p,)  scaled constraint component values (epigraph ones included)
    A : ndarray, shape (p, n)  their Jacobians (scaled variables)
    fam : list of FamilyEval   scaled families (values divided by the family scale)
    phi_obj : float          full scaled objective ``f + w_fam @ tau``
    viol : ndarray, shape (p,)  scaled violation of each component
    """

    x: Array
    f: float
    v: Array
    tau: Array
    fam: list[FamilyEval]
    g: Array | None = None
    A: Array | None = None
    phi_obj: float = 0.0
    viol: Array | None = None


class Model:
    """A :class:`Problem` compiled into scaled arrays and counted evaluations."""

    def __init__(self, problem: Problem, x0: Array, x_scale: Array | None = None) -> None:
        n = int(problem.n)
        self.problem, self.n = problem, n
        self.lb = _vec(-np.inf if problem.lb is None else problem.lb, n, "lb")
        self.ub = _vec(np.inf if problem.ub is None else problem.ub, n, "ub")
        if np.any(self.lb > self.ub):
            bad = np.flatnonzero(self.lb > self.ub)
            raise ModelError(f"bounds with lb > ub at indices {bad.tolist()}")
        xs = problem.x_scale if x_scale is None else x_scale
        if xs is None:  # |x0| but at least 1, and at most the width of the bounds
            width = self.ub - self.lb
            xs = np.maximum(np.abs(np.nan_to_num(x0)), 1.0)
            xs = np.where((width > 0) & (width < xs), width, xs)
        self.D = _vec(xs, n, "x_scale")
        if np.any(~np.isfinite(self.D)) or np.any(self.D <= 0):
            raise ModelError("x_scale must be finite and positive")
        self.nfev = self.njev = self.nhev = 0
        # objective: smooth terms, linear aggregations; epigraph families
        self.terms: list[tuple[float, SmoothTerm | Aggregation]] = []
        self.families: list[Family] = []
        self.w_fam: list[float] = []
        fam_index: dict[tuple[int, tuple[int, ...]], int] = {}

        def family(agg: Aggregation, channels: tuple[int, ...]) -> int:
            key = (id(agg.signal), channels)
            if key not in fam_index:
                fam_index[key] = len(self.families)
                self.families.append(Family(agg.signal, channels))
                self.w_fam.append(0.0)
            return fam_index[key]

        for w, term in problem.objective:
            if not np.isfinite(w):
                raise ModelError(f"objective weight {w} of {term!r} is not finite")
            if isinstance(term, Aggregation) and not term.smooth:
                for channels, coef in term.families():
                    if w * coef < 0:
                        raise ModelError(
                            f"objective weight {w} makes {term!r} concave; minimise max-type "
                            "aggregations with weight >= 0 and min with weight <= 0"
                        )
                    self.w_fam[family(term, channels)] += w * coef
            elif isinstance(term, SmoothTerm | Aggregation):
                self.terms.append((w, term))
            else:
                raise ModelError(f"unknown objective term {term!r}")
        # constraint components: (kind, object, size, lo, hi)
        self.blocks: list[tuple[str, object, int]] = []
        lo, hi = [], []
        self.epi_rows: list[tuple[int, list[tuple[int, float]]]] = []  # component, (family, coef)
        self.offset_rows: list[int] = []  # epigraph components with a smooth offset
        p = 0
        for con in problem.constraints:
            if isinstance(con, Constraint):
                m = int(np.size(con.fun(np.clip(x0, self.lb, self.ub))))
                self.nfev += 1
                self.blocks.append(("smooth", con, m))
                lo.append(_vec(con.lb, m, f"{con.name}.lb"))
                hi.append(_vec(con.ub, m, f"{con.name}.ub"))
            elif isinstance(con, AggregationConstraint):
                agg = con.agg
                if agg.smooth and con.offset is not None:
                    raise ModelError(
                        f"constraint {con.name!r}: an offset needs a max-type "
                        "aggregation (add a smooth one to the offset term)"
                    )
                if agg.smooth:
                    self.blocks.append(("linagg", agg, 1))
                else:
                    fams = agg.families()
                    up_ok = all(c > 0 for _, c in fams)
                    if (np.isfinite(con.ub) and not up_ok) or (np.isfinite(con.lb) and up_ok):
                        raise ModelError(
                            f"constraint on {agg!r} is not convex: bound max-type aggregations "
                            "above and min below"
                        )
                    self.blocks.append(
                        ("epi", agg, 1) if con.offset is None else ("offset", con.offset, 1)
                    )
                    self.epi_rows.append((p, [(family(agg, ch), c) for ch, c in fams]))
                    if con.offset is not None:  # a row with x-coefficients too
                        self.offset_rows.append(p)
                lo.append(np.array([con.lb], float))
                hi.append(np.array([con.ub], float))
                m = 1
            else:
                raise ModelError(f"unknown constraint {con!r}")
            p += m
        self.p = p
        self.lo = np.concatenate(lo) if lo else np.zeros(0)
        self.hi = np.concatenate(hi) if hi else np.zeros(0)
        if np.any(self.lo > self.hi):
            raise ModelError("a constraint has lb > ub")
        self.K = len(self.families)
        groups: dict[int, list[int]] = {}  # families by signal, in order
        for k, fam in enumerate(self.families):
            groups.setdefault(id(fam.signal), []).append(k)
        self.signal_groups = list(groups.values())
        self.w_fam_raw = np.array(self.w_fam, float)
        # scales, set by calibrate()
        self.f_scale = 1.0
        self.r_scale = np.ones(p)
        self.fam_scale = np.ones(self.K)
        # structure of the epigraph components: E_soft (p, K) coefficients on tau
        self.E_soft = np.zeros((p, self.K))
        for comp, fl in self.epi_rows:
            for k, c in fl:
                self.E_soft[comp, k] += c

    # ------------------------------------------------------------------ evaluation
    def _check(self, a: Array, what: str) -> Array:
        if not np.isfinite(a).all():
            raise EvaluationError(f"{what} returned NaN or inf")
        return a

    def values(self, x: Array) -> Point:
        """Evaluate the scaled model values at the physical design ``x``.

        Raises :class:`EvaluationError` on NaN/inf and :class:`ModelError` on a callback
        that returns the wrong shape.
        """
        self.nfev += 1
        f = 0.0
        for w, term in self.terms:
            if isinstance(term, SmoothTerm):
                fv = np.asarray(term.fun(x), dtype=float)
                if fv.size != 1:
                    raise ModelError(f"objective term {term.name!r} returned shape {fv.shape}")
                f += w * float(fv.reshape(()))
            else:  # linear aggregation
                sig = term.signal
                f += w * float(term.weights @ sig.values(x, sig.grid))
        self._check(np.array(f), "the objective")
        v = np.zeros(self.p)
        row = 0
        for kind, obj, m in self.blocks:
            if kind == "smooth":
                cv = np.asarray(obj.fun(x), dtype=float).ravel()
                if cv.shape != (m,):
                    raise ModelError(
                        f"constraint {obj.name!r} returned shape {cv.shape}, want {(m,)}"
                    )
                v[row : row + m] = cv
            elif kind == "linagg":
                v[row] = obj.weights @ obj.signal.values(x, obj.signal.grid)
            elif kind == "offset":
                v[row] = float(np.asarray(obj.fun(x), dtype=float).reshape(()))
            row += m
        self._check(v, "a constraint")
        fams, tau = [], np.zeros(self.K)
        evs: dict[int, FamilyEval] = {}
        for group in self.signal_groups:  # the families of one signal together
            group_evs = Family.evaluate([self.families[k] for k in group], x)
            evs.update(zip(group, group_evs, strict=True))
        for k, fam in enumerate(self.families):
            ev = evs[k]
            self._check(ev.s, f"signal {fam.signal.name!r}")
            sc = self.fam_scale[k]
            ev.s, ev.ps, ev.value = ev.s / sc, ev.ps / sc, ev.value / sc
            tau[k] = ev.value
            fams.append(ev)
        v = v + self.E_soft @ (tau * self.fam_scale)  # epigraph components, physical units
        v_s = v * self.r_scale
        with np.errstate(invalid="ignore"):
            over = np.maximum(v_s - self.hi * self.r_scale, self.lo * self.r_scale - v_s)
            viol = np.maximum(0.0, over)
        pt = Point(x=x, f=f / self.f_scale, v=v_s, tau=tau, fam=fams, viol=viol)
        pt.phi_obj = pt.f + float(self.w_obj @ tau)
        return pt

    def derivatives(self, pt: Point) -> Point:
        """Fill the scaled gradient, constraint Jacobian and family Jacobians of ``pt``."""
        x, n, D = pt.x, self.n, self.D
        self.njev += 1
        g = np.zeros(n)
        for w, term in self.terms:
            if isinstance(term, SmoothTerm):
                gv = np.asarray(term.grad(x), dtype=float).ravel()
                if gv.shape != (n,):
                    raise ModelError(f"gradient of {term.name!r} has shape {gv.shape}, want {(n,)}")
                g += w * gv
            else:
                g += w * (term.weights @ term.signal.jacobian(x, term.signal.grid))
        A = np.zeros((self.p, n))
        row = 0
        for kind, obj, m in self.blocks:
            if kind == "smooth":
                Jc = np.asarray(obj.jac(x), dtype=float)
                if Jc.ndim == 1 and Jc.size == m * n:
                    Jc = Jc.reshape(m, n)
                if Jc.shape != (m, n):
                    raise ModelError(
                        f"jacobian of constraint {obj.name!r} has shape {Jc.shape}, want {(m, n)}"
                    )
                A[row : row + m] = Jc
            elif kind == "linagg":
                A[row] = obj.weights @ obj.signal.jacobian(x, obj.signal.grid)
            elif kind == "offset":
                A[row] = np.asarray(obj.grad(x), dtype=float).ravel()
            row += m
        pt.g = self._check(g * D / self.f_scale, "the objective gradient")
        pt.A = self._check(A * D * self.r_scale[:, None], "a constraint jacobian")
        for k, (fam, ev) in enumerate(zip(self.families, pt.fam, strict=True)):
            fam.jacobians(x, ev)
            sc = D / self.fam_scale[k]
            if ev.J is not None:
                ev.J = self._check(ev.J * sc, f"jacobian of signal {fam.signal.name!r}")
            ev.pJ = self._check(ev.pJ * sc, f"jacobian of signal {fam.signal.name!r}")
        return pt

    def evaluate(self, x: Array) -> Point:
        """Values and derivatives at ``x``."""
        return self.derivatives(self.values(x))

    @property
    def w_obj(self) -> Array:
        """Scaled objective coefficients of the epigraph variables, shape (K,)."""
        return self.w_fam_raw * self.fam_scale / self.f_scale

    @property
    def E_scaled(self) -> Array:
        """Scaled coefficients of the epigraph variables in the constraint rows, (p, K)."""
        return self.E_soft * self.fam_scale[None, :] * self.r_scale[:, None]

    def calibrate(self, x0: Array) -> Point:
        """Fix objective, row and family scales from derivatives at ``x0``; returns the point.

        Each scale divides by ``max(1, inf-norm of the gradient in scaled variables)``: the
        gradient-based scaling of IPOPT (Wächter & Biegler (2006), Math. Program. 106, §3.8),
        with threshold 1 instead of 100 because the QP tolerances are absolute.
        """
        pt = self.evaluate(x0)  # with unit scales
        fs = max(1.0, float(np.abs(pt.g).max(initial=0.0)))
        ks = np.array(
            [
                max(1.0, float(np.abs(ev.pJ if ev.J is None else ev.J).max(initial=0.0)))
                for ev in pt.fam
            ]
        ).reshape(self.K)
        # a row's gradient in the scaled variables: d (A) and the scaled epigraph variables
        # (E_soft * ks); an aggregation constraint thus gets a unit coefficient on its tau,
        # so that its multiplier, the elastic penalty and the multipliers of the signal
        # rows under it are of one scale (with the raw coefficient ks the signal rows'
        # multipliers were ks times the penalty, and OSQP's ADMM crawled)
        grad_e = (np.abs(self.E_soft) * ks[None, :]).max(axis=1, initial=0.0)
        rs = 1.0 / np.maximum(1.0, np.maximum(np.abs(pt.A).max(axis=1, initial=0.0), grad_e))
        self.f_scale, self.r_scale, self.fam_scale = fs, rs, ks
        # rescale the point instead of evaluating again
        pt.f, pt.g = pt.f / fs, pt.g / fs
        pt.v, pt.A, pt.viol = pt.v * rs, pt.A * rs[:, None], pt.viol * rs
        for k, ev in enumerate(pt.fam):
            ev.s, ev.ps, ev.value = ev.s / ks[k], ev.ps / ks[k], ev.value / ks[k]
            ev.pJ = ev.pJ / ks[k]
            ev.J = None if ev.J is None else ev.J / ks[k]
        pt.tau = pt.tau / ks if self.K else pt.tau
        pt.phi_obj = pt.f + float(self.w_obj @ pt.tau)
        return pt

    def hessian(self, x: Array, y_soft: Array) -> Array | None:
        """Exact scaled Hessian of the Lagrangian when every part supplies one, else None.

        ``y_soft`` holds the scaled multipliers of the constraint components (p,).
        """
        if self.K or any(not isinstance(t, SmoothTerm) or t.hess is None for _, t in self.terms):
            return None
        if any(kind != "smooth" or obj.hess is None for kind, obj, _ in self.blocks):
            return None
        H = np.zeros((self.n, self.n))
        for w, t in self.terms:
            H += w * np.asarray(t.hess(x), dtype=float)
        H /= self.f_scale
        row = 0
        for _, obj, m in self.blocks:
            yy = y_soft[row : row + m] * self.r_scale[row : row + m]
            if np.any(yy != 0):
                H += np.asarray(obj.hess(x, yy), dtype=float)
            row += m
        self.nhev += 1
        return self._check(H * np.outer(self.D, self.D), "a hessian")
