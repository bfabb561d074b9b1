"""Trust-region sequential convex programming (SCP) with an exact l1 penalty merit.

Each iteration linearises the model at ``x`` and solves the QP of
:mod:`pressopt.scp.subproblem` (convex aggregations kept exact through epigraph rows at the
refined signal peaks), then tests the step with the ratio of actual to predicted reduction
of the merit ``phi(x) = f(x) + sum_k w_k tau_k(x) + mu * ||viol(x)||_1`` (Fletcher's
Sl1QP; Fletcher (1987), *Practical Methods of Optimization*, 2nd ed., §14.5; Yuan (1985),
Math. Prog. 31). The penalty follows the steering rules of Byrd, Nocedal & Waltz (2008),
"Steering exact penalty methods", Optim. Methods Softw. 23. A second-order correction
(Nocedal & Wright (2006), §18.3, 15.6) avoids the Maratos effect. Curvature: damped BFGS
(Powell (1978); N&W Procedure 18.2) or the PSD part of an exact Hessian.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from pressopt.errors import ModelError
from pressopt.scp.model import EvaluationError, Model, Point, Problem
from pressopt.scp.subproblem import QPData, QPResult, QPShape, Subproblem

from .._typing import Array

RHO_ACCEPT = 1e-4  # accept a step when actual/predicted > eta; N&W (2006), Alg. 4.1
RHO_SHRINK, RHO_EXPAND = 0.25, 0.75  # Nocedal & Wright (2006), Alg. 4.1
GAMMA_SHRINK, GAMMA_EXPAND = 0.25, 2.0  # Nocedal & Wright (2006), Alg. 4.1
RADIUS_MAX = 1e3  # scaled units: a thousand typical magnitudes
RADIUS_MIN = 1e-13  # below this the step cannot change x in double precision
BFGS_DAMP = 0.2  # Powell's damping threshold; N&W (2006), Procedure 18.2
BFGS_MIN_STEP = 1e-9  # scaled steps below this carry QP and rounding noise: no update
STEER_EPS1, STEER_EPS2 = 0.1, 0.5  # Byrd, Nocedal & Waltz (2008), eqs. (3.5)-(3.6)
STEER_NOISE = 1e-9  # relative reduction of the violation below which the QP cannot tell
MU_INIT, MU_GROW, MU_MARGIN = 1.0, 10.0, 2.0  # penalty start, growth, margin over |lambda|
MU_MAX = 1e8  # beyond this the QP is ill-conditioned (objective/penalty ratio ~ 1e-8)
INFEAS_TOL = 1e-6  # stationarity of the l1 violation (scaled) that declares local infeasibility
INFEAS_STALL = 2  # ... after this many accepted steps without a decrease of the violation
ROWGEN_ROUNDS = 20  # rounds of row generation per QP
PRED_CONVERGED = 1e-2  # predicted merit decrease, relative to tol, allowed at convergence
PRED_TINY = 1e-11  # relative predicted reduction below which the ratio test is noise: ten
# times the QP back ends' objective accuracy (CLARABEL_TOL, scaled), where a ratio of two
# such numbers shrank the region at a KKT point and the barrier of the tiny region then
# polluted the multipliers
ROUNDING = 1e-13  # merit increase still taken as rounding when the prediction is that tiny
CHECK_RADIUS = 1e-4  # scaled radius of the QP that re-tests the KKT conditions when the
# trust region collapsed (its multipliers are then free of trust-region duals)
STEP_TINY = 1e-14  # scaled step below which x no longer changes
MAX_EVAL_FAILURES = 20  # consecutive NaN evaluations (radius shrinks each time)
STALL_ITERS = 10  # iterations with a radius below STALL_RADIUS that does not grow end the loop
STALL_RADIUS = 1e-8  # scaled
PROBE_STEPS = (1e-4, 1e-7)  # scaled probe steps that test a collapsed violated point: a
# violation with a slope above INFEAS_TOL and curvature of order one decreases at 1e-7
UNBOUNDED_ITERS = 10  # consecutive accepted steps of the largest trust region (RADIUS_MAX),
# at feasible points, with the model confirmed (ratio > RHO_EXPAND) and predicting a decrease
# without limit along the step (its curvature term below UNBOUNDED_CURVATURE of the predicted
# decrease: the model's minimum along the step lies over 1e6 radii away), that end a solve
# as UNBOUNDED. A bounded problem never takes such steps: its variable bounds, or the
# curvature of its objective near a minimum, keep the steps below RADIUS_MAX
UNBOUNDED_CURVATURE = 1e-6


class Status(enum.IntEnum):
    """Outcome of an SCP solve (``int`` values as scipy's ``status``)."""

    CONVERGED = 0
    MAX_ITER = 1
    STEP_TOO_SMALL = 2
    INFEASIBLE = 3
    SUBPROBLEM_FAILED = 4
    EVALUATION_FAILED = 5
    UNBOUNDED = 6  # the objective decreases without limit on the feasible set (UNBOUNDED_ITERS)


@dataclass(frozen=True)
class KKT:
    """First-order optimality residuals (scaled variables and rows, inf-norms)."""

    stationarity: float
    feasibility: float
    complementarity: float

    @property
    def max(self) -> float:
        """Largest of the three residuals."""
        return max(self.stationarity, self.feasibility, self.complementarity)


@dataclass(frozen=True)
class IterationLog:
    """One row per iteration (arrays of length ``nit + 1``; row 0 is the start point).

    ``fun`` physical objective, ``merit`` scaled l1 merit, ``radius`` trust radius after the
    iteration, ``rho`` actual/predicted reduction, ``max_violation`` largest scaled
    violation, ``kkt`` largest KKT residual at the start of the iteration, ``step`` scaled
    inf-norm of the step, ``mu`` penalty, ``rows`` signal rows in the QP, ``x`` (nit+1, n)
    iterates, ``accepted`` whether the step was taken.
    """

    fun: Array
    merit: Array
    radius: Array
    rho: Array
    max_violation: Array
    kkt: Array
    step: Array
    mu: Array
    rows: Array
    x: Array
    accepted: Array


@dataclass(frozen=True)
class PeakMultipliers:
    """Multipliers of the pointwise rows of one epigraph family at the solution.

    ``t`` (k,) are the signal coordinates, ``sigma`` the channel signs, ``value`` the
    multipliers (>= 0, physical units of the objective per unit of the signal).
    """

    signal: str
    t: Array
    sigma: Array
    value: Array


@dataclass(frozen=True)
class Multipliers:
    """Lagrange multipliers at the solution, in physical units.

    ``constraints[i]`` (m_i,) belongs to ``Problem.constraints[i]``; ``bounds`` (n,) to the
    variable bounds. Convention: ``L = f + sum lam_i c_i + sum nu_j x_j``, with ``lam > 0`` at
    an active upper bound and ``lam < 0`` at an active lower bound, so that the optimal
    objective changes by ``-lam * delta`` when that bound is relaxed by ``delta``.
    """

    constraints: list[Array]
    bounds: Array
    peaks: list[PeakMultipliers]


#: the entries of ``SCPResult.timing`` that count (the others are times [s])
TIMING_COUNTS = ("qp_solves", "fallbacks")


@dataclass(frozen=True)
class SCPResult:
    """Result of :func:`solve` (scipy's field names; ``success`` is a property).

    ``timing`` [s]: ``total``; ``setup`` (checks, scaling at x0, QP model) and within it
    ``model_setup``; ``model`` (values, Jacobians, peak refinement); ``update`` (row
    selection and QP data); ``qp`` (QP solves incl. row generation, steering, SOC), within
    it ``qp_param`` (cvxpy Parameters) and ``qp_core`` (the back ends' own set-up, update
    and solve calls); and the counts ``qp_solves`` and ``fallbacks``.
    """

    x: Array
    fun: float
    status: Status
    message: str
    nit: int
    nfev: int
    njev: int
    multipliers: Multipliers
    kkt: KKT
    max_violation: float
    history: IterationLog
    backend: str
    timing: dict[str, float] = field(default_factory=dict)
    tol: float = 1e-8
    hessian: Array | None = None  # the final curvature term, physical units (n, n)

    @property
    def success(self) -> bool:
        """True only when converged and every constraint holds to the tolerance."""
        return self.status is Status.CONVERGED and self.kkt.feasibility <= self.tol

    def __getitem__(self, key: str) -> object:
        """Dictionary access as on ``scipy.optimize.OptimizeResult``."""
        return getattr(self, key)

    def keys(self) -> list[str]:
        """Field names, as ``OptimizeResult.keys``."""
        return [*self.__dataclass_fields__, "success"]


@dataclass
class Options:
    """Options of :func:`solve` (see its docstring)."""

    tol: float = 1e-8
    max_iter: int = 200
    radius: float = 1.0
    hessian: str = "bfgs"
    max_rows: int = 32
    soc: bool = True
    stop: str = "merit"


class _State:
    """Per-solve bookkeeping."""

    def __init__(self) -> None:
        self.t_model = self.t_update = self.t_qp = 0.0
        self.nqp = 0
        self.hist: dict[str, list] = {k: [] for k in IterationLog.__dataclass_fields__}


def _box(model: Model, x: Array, radius: float) -> tuple[Array, Array, Array, Array]:
    """Scaled step box of trust region and bounds, and which side is a real bound."""
    with np.errstate(invalid="ignore"):
        blo, bhi = (model.lb - x) / model.D, (model.ub - x) / model.D
    dlo, dhi = np.maximum(-radius, blo), np.minimum(radius, bhi)
    return np.minimum(dlo, 0.0), np.maximum(dhi, 0.0), blo >= -radius, bhi <= radius


class _Builder:
    """Builds the QP data at a point: row selection, slots, row generation."""

    def __init__(self, model: Model, opts: Options, backend: str, path: str) -> None:
        self.model, self.backend, self.path = model, backend, path
        self.cap = [fam.signal.grid.size * len(fam.channels) for fam in model.families]
        self.nslots = [min(opts.max_rows, c) for c in self.cap]
        self.sub = None
        self.t_core_done = 0.0  # back-end time of the subproblems replaced by _grow
        self._build()

    def _build(self) -> None:
        """(Re)build the QP shape and its subproblem for the current slot counts."""
        model = self.model
        slots = [np.full(ns, k) for k, ns in enumerate(self.nslots)]
        slot_family = np.concatenate(slots) if slots else np.zeros(0, int)
        p = model.p
        finite_hi, finite_lo = np.isfinite(model.hi), np.isfinite(model.lo)
        epi = np.zeros(p, bool)
        for comp, _ in model.epi_rows:
            epi[comp] = True
        epi[model.offset_rows] = False  # linearised in x as well
        self.shape = QPShape(
            n=model.n,
            K=model.K,
            p=p,
            slot_family=slot_family,
            E_soft=model.E_scaled,
            iu=np.flatnonzero(finite_hi),
            il=np.flatnonzero(finite_lo),
            epi=epi,
        )
        self.slots = [np.flatnonzero(slot_family == k) for k in range(model.K)]
        self.slot_index = slot_family.astype(int)
        fallbacks = 0
        if self.sub is not None:
            fallbacks = self.sub.fallbacks
            self.t_core_done += self.sub.core_time()
        self.sub = Subproblem(self.shape, self.backend, self.path)
        self.sub.fallbacks = fallbacks

    def _grow(self, q: QPData, cands: list, k: int, chosen: Array) -> None:
        """Double the slots of family ``k`` (every slot held an active row) and refill."""
        picks = [np.unique(c[4]) for c in cands]
        picks[k] = chosen
        self.nslots[k] = min(2 * self.nslots[k], self.cap[k])
        self._build()
        q.G, q.c = np.zeros((self.shape.M, self.model.n)), np.zeros(self.shape.M)
        for j, cand in enumerate(cands):
            self._fill(q, j, cand, picks[j][: self.slots[j].size])

    def data(self, pt: Point, B: Array, mu: float, dlo: Array, dhi: Array) -> tuple[QPData, list]:
        """QP data at ``pt`` and the candidate rows of each family."""
        m, sh = self.model, self.shape
        G, c = np.zeros((sh.M, m.n)), np.zeros(sh.M)
        cands = []
        for k, ev in enumerate(pt.fam):
            S, J, T, Sg = ev.rows(m.families[k].signal.grid, dlo, dhi)
            cands.append([S - ev.value, J, T, Sg, None])
        q = QPData(
            g=pt.g,
            B=B,
            w=m.w_obj,
            G=G,
            c=c,
            A=pt.A,
            v=pt.v,
            lo=m.lo * m.r_scale,
            hi=m.hi * m.r_scale,
            dlo=dlo,
            dhi=dhi,
            mu=mu,
        )
        for k, cand in enumerate(cands):
            self._fill(q, k, cand, np.arange(min(self.slots[k].size, cand[0].size)))
        return q, cands

    def _fill(self, q: QPData, k: int, cand: list, chosen: Array) -> None:
        """Put the candidate rows ``chosen`` into the slots of family ``k`` (pad by repeats)."""
        sl = self.slots[k]
        pick = np.resize(chosen, sl.size)  # repeats the chosen rows into unused slots
        q.c[sl], q.G[sl] = cand[0][pick], cand[1][pick]
        cand[4] = pick

    def solve(self, q: QPData, cands: list, st: _State) -> QPResult:
        """Solve with row generation until no candidate row is violated."""
        for _ in range(ROWGEN_ROUNDS):
            t0 = time.perf_counter()
            res = self.sub.solve(q)
            st.t_qp += time.perf_counter() - t0
            st.nqp += 1
            if not res.status.ok:
                return res
            changed = False
            for k, cand in enumerate(cands):
                S, J, pick = cand[0], cand[1], cand[4]
                if S.size <= self.slots[k].size:
                    continue
                lin = S + J @ res.d - res.e[k]
                tol = 1e-10 * max(1.0, float(np.abs(res.e[k])))
                inset = np.zeros(S.size, bool)
                inset[pick] = True
                out = np.flatnonzero(~inset & (lin > tol))
                if out.size == 0:
                    continue
                uniq = np.unique(pick)
                free = uniq[lin[uniq] < -tol]  # strictly inactive rows of the set
                free = free[np.argsort(lin[free])]  # least active first
                if free.size == 0 and uniq.size == self.slots[k].size:
                    if self.nslots[k] < self.cap[k]:  # every slot holds an active row
                        add = out[np.argsort(-lin[out])][: self.nslots[k]]
                        self._grow(q, cands, k, np.concatenate([uniq, add]))
                        changed = True
                    continue
                room = self.slots[k].size - uniq.size + free.size
                add = out[np.argsort(-lin[out])][:room]
                n_out = max(0, add.size - (self.slots[k].size - uniq.size))
                keep = np.setdiff1d(uniq, free[:n_out])
                chosen = np.concatenate([keep, add])[: self.slots[k].size]
                self._fill(q, k, cand, chosen)
                changed = True
            if not changed:
                return res
        return res


def _kkt(
    model: Model,
    pt: Point,
    q: QPData,
    res: QPResult,
    bsides: tuple[Array, Array],
    builder: _Builder,
) -> KKT:
    """KKT residuals at ``pt`` with the QP multipliers; trust-region duals count as residual."""
    sh = builder.shape
    nu = res.nu
    # a box multiplier is a bound multiplier only where that side of the box is the bound
    nu_b = np.where(((nu < 0) & bsides[0]) | ((nu > 0) & bsides[1]), nu, 0.0)
    y, lam = res.y_sig, res.lam
    stat_d = q.g + q.G.T @ y + nu_b
    if lam.size:
        stat_d += q.A.T @ lam
    stat = float(np.abs(stat_d).max(initial=0.0))
    if sh.K:
        stat_e = q.w - np.bincount(builder.slot_index, y, sh.K) + sh.E_soft.T @ lam
        stat = max(stat, float(np.abs(stat_e).max()))
    feas = float(pt.viol.max(initial=0.0))
    # complementarity as products |multiplier * slack| (the measure of SNOPT and IPOPT)
    compl = float((y * np.abs(q.c)).max(initial=0.0))
    if lam.size:
        with np.errstate(invalid="ignore"):
            gap = np.where(lam > 0, q.hi - q.v, np.where(lam < 0, q.v - q.lo, 0.0))
        gap = np.where(np.isfinite(gap), np.abs(gap), 0.0)
        compl = max(compl, float((np.abs(lam) * gap).max()))
    if nu_b.any():
        with np.errstate(invalid="ignore"):
            dist = np.where(nu_b < 0, (pt.x - model.lb) / model.D, (model.ub - pt.x) / model.D)
        dist = np.where(np.isfinite(dist), dist, 0.0)
        compl = max(compl, float((np.abs(nu_b) * dist).max()))
    return KKT(stat, feas, compl)


def _bfgs(B: Array, s: Array, y: Array) -> Array:
    """Damped BFGS update (Powell); N&W (2006), Procedure 18.2."""
    Bs = B @ s
    sBs = float(s @ Bs)
    if sBs <= 0 or not np.isfinite(y).all():
        return B
    sy = float(s @ y)
    theta = 1.0 if sy >= BFGS_DAMP * sBs else (1 - BFGS_DAMP) * sBs / (sBs - sy)
    r = theta * y + (1 - theta) * Bs
    Bn = B - np.outer(Bs, Bs) / sBs + np.outer(r, r) / float(s @ r)
    return 0.5 * (Bn + Bn.T)


def _warm_hessian(model: Model, H: Array) -> Array | None:
    """The curvature term of a warm start in this solve's scaled variables.

    ``H`` (physical units) becomes ``D H D / f_scale``; it is made symmetric and positive
    definite (eigenvalues at least 1e-8 of the largest), as a BFGS matrix must be. None
    where it has no positive curvature at all (the solve then starts cold).
    """
    H = np.asarray(H, dtype=float)
    if H.shape != (model.n, model.n) or not np.all(np.isfinite(H)):
        raise ModelError(
            f"warm_start.hessian must be a finite ({model.n}, {model.n}) array, got shape {H.shape}"
        )
    Bs = _psd(H * np.outer(model.D, model.D) / model.f_scale, floor=1e-8)
    return Bs if np.any(Bs != 0) else None


def _psd(H: Array, floor: float = 0.0) -> Array:
    """Projection onto the PSD cone: the convex part of H (eigenvalues clipped at
    ``floor`` times the largest, at 0 by default)."""
    w, V = np.linalg.eigh(0.5 * (H + H.T))
    top = float(w.max(initial=0.0))
    return (V * np.maximum(w, floor * top if top > 0 else 0.0)) @ V.T


def _row_grad(model: Model, pt_new: Point, k: int, t: Array, sg: Array) -> Array:
    """``sigma * ds/dx`` (scaled) at the rows ``(t, sg)`` of family ``k`` at a new point.

    A row within one grid step of a refined peak of its channel follows that peak (Danskin),
    so the update sees the curvature of the peak function; other rows keep their point.
    """
    ev = pt_new.fam[k]
    fam = model.families[k]
    sig = fam.signal
    out = np.zeros((t.size, model.n))
    near = np.zeros(t.size, bool)
    if not sig.refine and ev.J is not None:
        # a discretised signal: each row is its own grid sample, whose gradient at the new
        # point is on the grid already; following a neighbouring sample that became the
        # local maximum would mix two rows' gradients into the curvature estimate
        j = np.searchsorted(sig.grid, t)
        on = (j < sig.grid.size) & (sig.grid[np.minimum(j, sig.grid.size - 1)] == t)
        c = np.argmax(np.asarray(fam.channels, float)[None, :] == sg[:, None], axis=1)
        out[on] = ev.J[c[on], j[on]]
        near = on
    elif ev.pt.size:
        dist = np.abs(ev.pt[None, :] - t[:, None])
        if sig.period is not None:
            dist = np.minimum(dist, sig.period - dist)
        dist = np.where(ev.psig[None, :] == sg[:, None], dist, np.inf)
        j = np.argmin(dist, axis=1)
        near = dist[np.arange(t.size), j] <= sig.h
        out[near] = ev.pJ[j[near]]
    if not near.all():
        far = ~near
        J = sig.jacobian(pt_new.x, t[far]) * (model.D / model.fam_scale[k])
        out[far] = J * sg[far][:, None]
    return out


@dataclass
class _Steered:
    """The QP step after steering, the penalty parameter, and a stop (a status and why)."""

    res: Any
    mu: float
    status: Status | None = None
    reason: str = ""


def _steer(model, pt, q, res, builder, cands, st, bounds_on, viol_x, viol_seen, mu, tol):
    """Steering of the penalty parameter (Byrd, Nocedal & Waltz (2008), Optim. Methods
    Softw. 23, 197-213): when the QP step leaves linearised violation, the best linearised
    violation within the region (a feasibility QP) says what a step can achieve, and ``mu``
    grows until the step achieves a fair share of it; the feasibility QP's stationarity
    also tells a locally infeasible problem. ``q.mu`` follows ``mu``."""
    lin = float(res.s.sum())
    if lin <= tol * 1e-2:
        return _Steered(res, mu)
    # steering (BNW 2008): the best linearised violation within the region
    qf = QPData(**{**q.__dict__, "g": 0 * q.g, "B": 0 * q.B, "w": 0 * q.w, "mu": 1.0})
    rf = builder.solve(qf, cands, st)
    if not rf.status.ok:
        return _Steered(res, mu)
    best_lin = float(rf.s.sum())
    # stationarity of the l1 violation: the KKT residual of the feasibility QP
    kf = _kkt(model, pt, qf, rf, bounds_on, builder)
    # locally infeasible: the linearisation cannot reduce the violation, not
    # for want of trust region, and the last steps did not reduce it either
    # (a first-order critical point of the violation may be a maximum of it)
    stalled = len(viol_seen) > INFEAS_STALL and (
        viol_seen[-INFEAS_STALL - 1] - viol_x <= INFEAS_TOL * max(1.0, viol_x)
    )
    if (
        best_lin > tol
        and stalled
        and viol_x - best_lin <= INFEAS_TOL * max(1.0, viol_x)
        and kf.stationarity <= max(tol, INFEAS_TOL)
    ):
        return _Steered(
            res,
            mu,
            Status.INFEASIBLE,
            f"the l1 violation is stationary (residual {kf.stationarity:.1e})",
        )
    achievable = viol_x - best_lin
    if achievable <= STEER_NOISE * max(1.0, viol_x):
        achievable = 0.0  # QP noise: no reduction to steer towards
    if mu >= MU_MAX and viol_x > tol and achievable > 0:
        return _Steered(res, mu, Status.INFEASIBLE, "the penalty parameter reached its limit")
    # with nothing to reduce (a feasible point, or no better linearisation),
    # the step must not add linearised violation beyond the best: BNW's
    # (3.5) with m(0) = m(d_inf). Else a penalty below the multipliers makes
    # the QP trade feasibility for objective, even at a KKT point.
    slack = max(tol * 1e-2, STEER_NOISE * max(1.0, viol_x))
    while mu < MU_MAX and (
        (
            achievable > 0
            and (
                viol_x - lin < STEER_EPS1 * achievable
                or mu * viol_x - res.model(q) < STEER_EPS2 * mu * achievable
            )
        )
        or (achievable == 0 and lin - best_lin > slack)
    ):
        mu *= MU_GROW
        q.mu = mu
        res = builder.solve(q, cands, st)
        if not res.status.ok:
            break
        lin = float(res.s.sum())
    if not res.status.ok:
        return _Steered(
            res,
            mu,
            Status.SUBPROBLEM_FAILED,
            f"QP solver failure ({res.status.value}) with every back end",
        )
    return _Steered(res, mu)


def solve(
    problem: Problem,
    x0: npt.ArrayLike,
    *,
    backend: str = "clarabel",
    path: str = "direct",
    tol: float = 1e-8,
    max_iter: int = 200,
    radius: float = 1.0,
    hessian: str = "bfgs",
    max_rows: int = 32,
    soc: bool = True,
    stop: str = "merit",
    x_scale: npt.ArrayLike | None = None,
    callback: Callable[[Array], object] | None = None,
    warm_start: SCPResult | None = None,
    initial_hessian: npt.ArrayLike | None = None,
) -> SCPResult:
    """Minimise a structured :class:`~pressopt.scp.model.Problem` by trust-region SCP.

    Parameters
    ----------
    problem : Problem
        Objective terms, constraints and variable bounds.
    x0 : array_like, shape (n,)
        Start point [SI]; moved into the bounds if outside.
    backend : {"clarabel", "osqp"}
        First QP back end; the others are the fall-back.
    path : {"direct", "cvxpy"}
        Solve the QP through cvxpy (DPP) or hand its data straight to the back end.
    tol : float
        Tolerance of the scaled KKT residuals (stationarity, feasibility, complementarity).
    max_iter : int
        Iteration limit, >= 0; reaching it ends the solve with ``Status.MAX_ITER``.
    radius : float
        Initial trust-region radius (inf-norm, scaled variables).
    hessian : {"bfgs", "exact"}
        Curvature term: damped BFGS, or the PSD part of the exact Hessian of the Lagrangian
        (every term and constraint must then supply ``hess``).
    max_rows : int
        Row slots per epigraph family in the QP (more candidates: row generation).
    soc : bool
        Try a second-order correction when a step is rejected, or when it increased the
        violation and its ratio is below the expansion threshold.
    stop : {"merit", "objective"}
        The second test of convergence, beside a KKT residual within ``tol``: the QP step
        from the point predicts a decrease of the merit (``"merit"``: objective and
        penalty times the violation) below a hundredth of ``tol`` (relative to the
        merit). With ``"objective"`` the penalty's part is left out: a violation already
        within ``tol`` (the KKT residual's feasibility) does not ask for another
        iteration, where the penalty times a violation of 1e-10 would (re-solves from a
        nearby solution, as a continuation's, end one iteration earlier).
    x_scale : array_like, shape (n,), optional
        Typical magnitudes of the variables.
    callback : callable ``callback(x)``, optional
        Called after each accepted step.
    warm_start : SCPResult, optional
        A result of a nearby problem with the same variables (e.g. one parameter or bound
        moved): its final curvature term (``result.hessian``, a quasi-Newton estimate of
        the Hessian of the Lagrangian) starts the BFGS matrix instead of the identity, so
        that a re-solve from ``result.x`` converges at the rate the first solve ended with.
        Ignored with ``hessian="exact"``.
    initial_hessian : array_like, shape (n, n), optional
        An estimate of the Hessian of the Lagrangian at ``x0`` [physical units], e.g. a
        Gauss–Newton matrix of a least-squares objective: it starts the BFGS matrix
        instead of the identity (made positive definite as a warm start's is). Ignored
        with ``hessian="exact"`` or a ``warm_start``.

    Returns
    -------
    SCPResult
    """
    t_start = time.perf_counter()
    x0 = np.array(x0, dtype=float).ravel()
    if x0.shape != (problem.n,):
        raise ModelError(f"x0 has shape {x0.shape}, the problem has n = {problem.n}")
    if not np.all(np.isfinite(x0)):
        bad = np.flatnonzero(~np.isfinite(x0)).tolist()
        raise ModelError(f"x0 holds NaN or inf at indices {bad}")
    if hessian not in ("bfgs", "exact"):
        raise ValueError(f"unknown hessian {hessian!r}; known: ['bfgs', 'exact']")
    if stop not in ("merit", "objective"):
        raise ValueError(f"unknown stop {stop!r}; known: ['merit', 'objective']")
    if not (tol > 0 and radius > 0 and max_iter >= 0 and max_rows >= 1):
        raise ValueError("tol and radius must be > 0, max_iter >= 0 and max_rows >= 1")
    xs = None if x_scale is None else np.asarray(x_scale, dtype=float)
    model = Model(problem, x0, xs)
    x = np.clip(x0, model.lb, model.ub)
    st = _State()
    opts = Options(
        tol=tol,
        max_iter=max_iter,
        radius=radius,
        hessian=hessian,
        max_rows=max_rows,
        soc=soc,
        stop=stop,
    )
    t0 = time.perf_counter()
    try:
        pt = model.calibrate(x)
    except EvaluationError as exc:
        raise ModelError(f"the model cannot be evaluated at x0: {exc}") from exc
    st.t_model += time.perf_counter() - t0
    if hessian == "exact" and model.hessian(x, np.zeros(model.p)) is None:
        raise ValueError("hessian='exact' needs hess on every objective term and constraint")
    builder = _Builder(model, opts, backend, path)
    n = model.n
    B = _psd(model.hessian(x, np.zeros(model.p))) if hessian == "exact" else np.eye(n)
    warm = False
    if hessian == "bfgs" and warm_start is not None and warm_start.hessian is not None:
        B_warm = _warm_hessian(model, warm_start.hessian)
        warm = B_warm is not None
        B = B_warm if warm else B
    elif hessian == "bfgs" and initial_hessian is not None:
        B_warm = _warm_hessian(model, initial_hessian)
        warm = B_warm is not None
        B = B_warm if warm else B
    mu = MU_INIT
    Delta = radius
    status, message = Status.MAX_ITER, f"iteration limit ({max_iter}) reached"
    res = None
    q = None
    cands: list = []
    kkt = KKT(np.inf, float(pt.viol.max(initial=0.0)), np.inf)
    best = (pt.viol.sum(), pt)  # least violation seen
    nit = 0
    eval_failures = 0
    infeas_reason = ""
    viol_seen = [float(pt.viol.sum())]  # l1 violation at the accepted points
    n_updates = 1 if warm else 0  # BFGS updates so far (a warm start counts as one)
    no_progress = 0  # consecutive iterations at a radius below STALL_RADIUS, not growing
    far = 0  # consecutive unlimited steps of the largest region (UNBOUNDED_ITERS)
    last_rho = np.nan
    last_step = 0.0

    def log(accepted: bool) -> None:
        h = st.hist
        h["fun"].append(_fun(model, pt))
        h["merit"].append(pt.phi_obj + mu * pt.viol.sum())
        h["radius"].append(Delta)
        h["rho"].append(last_rho)
        h["max_violation"].append(float(pt.viol.max(initial=0.0)))
        h["kkt"].append(kkt.max)
        h["step"].append(last_step)
        h["mu"].append(mu)
        h["rows"].append(sum(np.unique(c[4]).size for c in cands) if cands else 0)
        h["x"].append(pt.x.copy())
        h["accepted"].append(accepted)

    t_setup = time.perf_counter() - t_start  # checks, scaling at x0, QP model set-up
    t_model_setup = st.t_model
    while True:
        # ---------------------------------------------------------------- the QP at x
        dlo, dhi, blo_on, bhi_on = _box(model, pt.x, Delta)
        t0 = time.perf_counter()
        q, cands = builder.data(pt, B, mu, dlo, dhi)
        st.t_update += time.perf_counter() - t0
        res = builder.solve(q, cands, st)
        if not res.status.ok:
            status = Status.SUBPROBLEM_FAILED
            message = f"QP solver failure ({res.status.value}) with every back end"
            break
        viol_x = float(pt.viol.sum())
        if model.p:
            steered = _steer(
                model, pt, q, res, builder, cands, st, (blo_on, bhi_on), viol_x, viol_seen, mu, tol
            )
            res, mu = steered.res, steered.mu
            if steered.status is Status.INFEASIBLE:
                status, infeas_reason = steered.status, steered.reason
                break
            if steered.status is not None:
                status, message = steered.status, steered.reason
                break
            if res.s.sum() <= tol * 1e-2:
                mu = max(mu, MU_MARGIN * float(np.abs(res.lam).max(initial=0.0)))
                q.mu = mu
        kkt = _kkt(model, pt, q, res, (blo_on, bhi_on), builder)
        if nit == 0:
            log(True)
        phi_x = pt.phi_obj + mu * viol_x
        pred = mu * viol_x - res.model(q)
        # converged when the KKT residual is small and the QP step would not improve the
        # merit by more than a fraction of the tolerance (where the curvature term of the QP
        # is small, as at a vertex of a minimax problem, the residual alone under-reports);
        # with stop="objective" the penalty's share (mu times a violation within tol) is
        # left out of the prediction
        pred_stop = pred - mu * viol_x if opts.stop == "objective" else pred
        if kkt.max <= tol and pred_stop <= PRED_CONVERGED * tol * max(1.0, abs(phi_x)):
            status, message = Status.CONVERGED, f"converged: KKT residual {kkt.max:.2e} <= {tol:g}"
            break
        if nit >= max_iter:
            break
        # ---------------------------------------------------------------- the step
        tiny = pred <= PRED_TINY * max(1.0, abs(phi_x))
        if tiny and float(np.abs(res.d).max(initial=0.0)) <= STEP_TINY:
            status = Status.STEP_TOO_SMALL
            message = (
                f"step too small: the QP predicts no decrease of the merit "
                f"(KKT residual {kkt.max:.2e} > {tol:g})"
            )
            break
        nit += 1
        d = res.d
        x_t = np.clip(pt.x + model.D * d, model.lb, model.ub)
        t0 = time.perf_counter()
        try:
            pt_t = model.values(x_t)
            phi_t = pt_t.phi_obj + mu * float(pt_t.viol.sum())
            eval_failures = 0
        except EvaluationError:
            pt_t, phi_t = None, np.inf
            eval_failures += 1
        st.t_model += time.perf_counter() - t0
        if not tiny:
            rho = (phi_x - phi_t) / pred
        else:  # a prediction at the QP's accuracy: accept what is not worse beyond rounding,
            # or what keeps the objective and leaves an l1 violation below a hundredth of
            # the tolerance (rounding of an active constraint, times the penalty, would
            # else reject every step near a KKT point)
            same = phi_t <= phi_x + ROUNDING * max(1.0, abs(phi_x)) or (
                pt_t is not None
                and pt_t.phi_obj <= pt.phi_obj + ROUNDING * max(1.0, abs(pt.phi_obj))
                and float(pt_t.viol.sum()) <= max(viol_x, 1e-2 * tol)
            )
            rho = 1.0 if same else -1.0
        # second-order correction: after a rejected step, or after a step that loses to the
        # constraint curvature (violation grew; ratio below the expansion threshold)
        worse = pt_t is not None and (
            rho < RHO_ACCEPT or (rho < RHO_EXPAND and pt_t.viol.sum() > viol_x + tol)
        )
        if worse and opts.soc and model.p + model.K > 0 and not tiny:
            x_c, pt_c, phi_c = _soc(model, builder, pt, pt_t, q, res, cands, st)
            if pt_c is not None and phi_c < phi_t and (phi_x - phi_c) / pred >= RHO_ACCEPT:
                x_t, pt_t, phi_t = x_c, pt_c, phi_c
                rho = (phi_x - phi_t) / pred
        last_rho = float(rho)
        step = float(np.abs(d).max(initial=0.0))
        last_step = step
        accepted = rho >= RHO_ACCEPT
        if accepted:
            t0 = time.perf_counter()
            try:
                model.derivatives(pt_t)
            except EvaluationError:
                accepted = False
            st.t_model += time.perf_counter() - t0
        if accepted:
            s_step = (pt_t.x - pt.x) / model.D
            if hessian == "exact":
                H = model.hessian(pt_t.x, res.lam)
                B = _psd(H)
            elif float(np.abs(s_step).max(initial=0.0)) > BFGS_MIN_STEP:
                # at x the signal rows' gradients are the QP rows themselves
                g_old = pt.g + pt.A.T @ res.lam + q.G.T @ res.y_sig
                yv = _grad_L(model, pt_t, res, q, cands, builder) - g_old
                sy = float(s_step @ yv)
                if n_updates == 0 and sy > 0:  # scale B0 = (y'y / s'y) I: N&W (2006), (6.20)
                    B = (float(yv @ yv) / sy) * np.eye(n)
                B = _bfgs(B, s_step, yv)
                n_updates += 1
            pt = pt_t
            viol_seen.append(float(pt.viol.sum()))
            if pt.viol.sum() < best[0]:
                best = (pt.viol.sum(), pt)
            if callback is not None:
                callback(pt.x.copy())
        Delta_old = Delta
        if rho < RHO_SHRINK:
            Delta = GAMMA_SHRINK * min(Delta, step if step > 0 else Delta)
        elif rho > RHO_EXPAND and step >= 0.99 * Delta:
            Delta = min(GAMMA_EXPAND * Delta, RADIUS_MAX)
        # stuck: the region stays at rounding scale and never grows back (steps shorter
        # than the radius, or rejected), as where the model is not smooth
        no_progress = no_progress + 1 if Delta <= Delta_old and Delta < STALL_RADIUS else 0
        # unbounded: full steps of the largest region between feasible points, each as good
        # as the model predicted, and the model sees no minimum along the step
        unlimited = (
            accepted
            and step >= 0.99 * RADIUS_MAX
            and rho > RHO_EXPAND
            and float(pt.viol.sum()) <= tol
            and 0.5 * float(d @ q.B @ d) <= UNBOUNDED_CURVATURE * pred
        )
        far = far + 1 if unlimited else 0
        log(accepted)
        if far >= UNBOUNDED_ITERS:
            status = Status.UNBOUNDED
            message = (
                f"unbounded: the objective decreases without limit on the feasible set "
                f"(f = {_fun(model, pt):.6g} after {far} steps of the largest trust "
                f"region, {RADIUS_MAX:g} scaled units, each predicted by a model "
                f"without a minimum along it); bound the variables or check the "
                f"objective's sign and the x_scale"
            )
            break
        if eval_failures >= MAX_EVAL_FAILURES:
            status = Status.EVALUATION_FAILED
            message = "the model returned NaN or inf at every trial point near x"
            break
        if Delta < RADIUS_MIN:
            status = Status.STEP_TOO_SMALL
            message = f"step too small: trust radius {Delta:.1e} (KKT residual {kkt.max:.2e})"
            break
        if no_progress >= STALL_ITERS and Delta < STALL_RADIUS:
            status = Status.STEP_TOO_SMALL
            message = (
                f"step too small: trust radius below {STALL_RADIUS:g} for {no_progress} "
                f"iterations ({Delta:.1e}, KKT residual {kkt.max:.2e})"
            )
            break
    if status is Status.STEP_TOO_SMALL:
        stuck = _stuck_check(
            model, pt, B, mu, Delta, builder, st, tol, status, message, infeas_reason, kkt
        )
        status, message, infeas_reason, kkt = (
            stuck.status,
            stuck.message,
            stuck.infeas_reason,
            stuck.kkt,
        )
        q, res, cands, (blo_on, bhi_on) = stuck.q, stuck.res, stuck.cands, stuck.bounds_on
    if status is Status.INFEASIBLE:
        pt = best[1] if best[0] < pt.viol.sum() else pt
        vmax = float(pt.viol.max(initial=0.0))
        message = (
            f"locally infeasible: {infeas_reason}; least violation "
            f"{_phys_violation(model, pt):.3e} (largest constraint, physical units)"
        )
        kkt = KKT(kkt.stationarity, vmax, kkt.complementarity)
        res_ok = res if res is not None and res.status.ok else None
    else:
        res_ok = res if res is not None and res.status.ok else None
    if status is Status.CONVERGED and kkt.feasibility > tol:  # pragma: no cover - guarded
        status = Status.MAX_ITER
    mult = _multipliers(model, pt, q, res_ok, builder, cands if res_ok else None, (blo_on, bhi_on))
    hist = {k: np.array(v) for k, v in st.hist.items()}
    timing = {
        "model": st.t_model,
        "update": st.t_update,
        "qp": st.t_qp,
        "total": time.perf_counter() - t_start,
        "qp_solves": st.nqp,
        "fallbacks": builder.sub.fallbacks,
        "qp_param": getattr(builder.sub.qp, "t_param", 0.0),
        "qp_core": builder.t_core_done + builder.sub.core_time(),
        "setup": t_setup,
        "model_setup": t_model_setup,
    }
    return SCPResult(
        x=pt.x.copy(),
        fun=_fun(model, pt),
        status=status,
        message=message,
        nit=nit,
        nfev=model.nfev,
        njev=model.njev,
        multipliers=mult,
        kkt=kkt,
        max_violation=_phys_violation(model, pt),
        history=IterationLog(**hist),
        backend=backend,
        timing=timing,
        tol=tol,
        hessian=B * model.f_scale / np.outer(model.D, model.D),
    )


@dataclass
class _Stuck:
    """What the last check of a stuck solve found: the status, its message and reason, and
    the QP at the last point (its data, step, candidates and active bounds)."""

    status: Status
    message: str
    infeas_reason: str
    kkt: KKT
    q: Any
    res: Any
    cands: Any
    bounds_on: tuple


def _stuck_check(model, pt, B, mu, Delta, builder, st, tol, status, message, infeas_reason, kkt):
    """The last check of a solve whose trust region reached rounding level: the KKT
    residual of the QP in a region of ``CHECK_RADIUS`` (converged after all?), and, while
    violated, whether any step of the region or any nearby point reduces the violation
    (locally infeasible) or which probe step does (the model is not smooth there)."""
    dlo, dhi, blo_on, bhi_on = _box(model, pt.x, max(Delta, CHECK_RADIUS))
    q, cands = builder.data(pt, B, mu, dlo, dhi)
    res = builder.solve(q, cands, st)
    if res.status.ok:
        kkt = _kkt(model, pt, q, res, (blo_on, bhi_on), builder)
        viol_x = float(pt.viol.sum())
        if kkt.max <= tol:
            status = Status.CONVERGED
            message = (
                f"converged: KKT residual {kkt.max:.2e} <= {tol:g} (tested after the "
                "trust region reached rounding level)"
            )
        elif viol_x > tol and model.p:
            # stuck while violated: infeasible if no step of the region reduces the
            # linearised violation either (the feasibility QP)
            qf = QPData(**{**q.__dict__, "g": 0 * q.g, "B": 0 * q.B, "w": 0 * q.w, "mu": 1.0})
            rf = builder.solve(qf, cands, st)
            if (
                rf.status.ok
                and float(rf.s.sum()) > tol
                and (viol_x - float(rf.s.sum()) <= INFEAS_TOL * max(1.0, viol_x))
            ):
                status = Status.INFEASIBLE
                infeas_reason = "no step reduces the violation (trust region at rounding level)"
            elif rf.status.ok and (probe := _probe(model, pt, rf.d, st)) is None:
                # the linearisation promises a reduction that no nearby point delivers:
                # a local minimum of the violation as evaluated, where the model is not
                # smooth (a jump) or its derivatives disagree with its values
                status = Status.INFEASIBLE
                infeas_reason = (
                    "no nearby point reduces the violation (probe steps of "
                    f"{PROBE_STEPS[0]:g} to {PROBE_STEPS[-1]:g}, scaled, along every "
                    "coordinate and the feasibility step), although the linearisation "
                    f"predicts a reduction of {viol_x - float(rf.s.sum()):.2e}: the model "
                    "is not smooth here or its derivatives disagree with its values"
                )
            else:
                message += (
                    f"; violation {_phys_violation(model, pt):.3e} remains "
                    "(largest constraint, physical units)"
                )
                if rf.status.ok:
                    message += (
                        f"; a probe step of {probe[0]:g} (scaled) reduces the l1 "
                        f"violation from {viol_x:.6e} to {probe[1]:.6e}, which the QP "
                        "steps did not find: the model is not smooth here "
                        "or its derivatives disagree with its values"
                    )
    return _Stuck(status, message, infeas_reason, kkt, q, res, cands, (blo_on, bhi_on))


def _probe(model: Model, pt: Point, d: Array, st: _State) -> tuple[float, float] | None:
    """None when no probe point near ``pt`` has a smaller l1 violation, else the first
    probe step that reduces it and the (scaled) l1 violation there.

    A reduction counts when it is above rounding and above ``INFEAS_TOL * h / 2``: a slope of
    the violation below the stationarity tolerance is no reduction.

    The probes are ``x +- h D e_i`` for every coordinate and ``x + h D d / |d|_inf`` along the
    feasibility step ``d``, for each ``h`` of :data:`PROBE_STEPS` (clipped to the bounds); a
    point where the model cannot be evaluated does not count as a reduction.
    """
    viol = float(pt.viol.sum())
    dirs = [np.eye(model.n)[i] * sg for i in range(model.n) for sg in (1.0, -1.0)]
    dn = float(np.abs(d).max(initial=0.0))
    if dn > 0:
        dirs.append(d / dn)
    t0 = time.perf_counter()
    try:
        for h in PROBE_STEPS:
            for u in dirs:
                x = np.clip(pt.x + h * model.D * u, model.lb, model.ub)
                if np.array_equal(x, pt.x):
                    continue
                try:
                    v = float(model.values(x).viol.sum())
                except EvaluationError:
                    continue
                if viol - v > max(ROUNDING * max(1.0, viol), 0.5 * INFEAS_TOL * h):
                    return h, v
        return None
    finally:
        st.t_model += time.perf_counter() - t0


def _fun(model: Model, pt: Point) -> float:
    """Physical objective value at ``pt``."""
    return float(pt.phi_obj * model.f_scale)


def _phys_violation(model: Model, pt: Point) -> float:
    """Largest constraint violation in physical units."""
    return float((pt.viol / model.r_scale).max(initial=0.0))


def _grad_L(
    model: Model, pt: Point, res: QPResult, q: QPData, cands: list, builder: _Builder
) -> Array:
    """Scaled gradient of the Lagrangian at ``pt`` with the QP multipliers of ``res``."""
    gL = pt.g + pt.A.T @ res.lam
    for k, cand in enumerate(cands):
        sl = builder.slots[k]
        y = res.y_sig[sl]
        act = y > 0
        if not act.any():
            continue
        pick = cand[4][act]
        J = _row_grad(model, pt, k, cand[2][pick], cand[3][pick])
        gL = gL + J.T @ y[act]
    return gL


def _soc(
    model: Model,
    builder: _Builder,
    pt: Point,
    pt_t: Point,
    q: QPData,
    res: QPResult,
    cands: list,
    st: _State,
) -> tuple[Array, Point | None, float]:
    """Second-order correction: re-solve with constraint constants taken at the trial point.

    The constants become ``c(x + d) - A d`` (N&W (2006), eq. (18.37)), for the constraint
    components and for the signal rows, whose values at ``x + d`` are evaluated at the
    same coordinates.
    """
    d = res.d
    q2 = QPData(**q.__dict__)
    q2.v = pt_t.v - q.A @ d
    q2.c = q.c.copy()
    for k, cand in enumerate(cands):
        sl = builder.slots[k]
        pick = cand[4]
        fam = model.families[k]
        t, sg = cand[2][pick], cand[3][pick]
        s_new = fam.signal.values(pt_t.x, t) * sg / model.fam_scale[k]
        q2.c[sl] = s_new - pt.tau[k] - q.G[sl] @ d
    # epigraph components use tau at x: their linearisation is exact in e (an offset's
    # smooth part is corrected like any smooth row)
    if model.K:
        q2.v = q2.v - model.E_scaled @ (pt_t.tau - pt.tau)
    r2 = builder.solve(q2, [[c[0], c[1], c[2], c[3], c[4]] for c in cands], st)
    if not r2.status.ok:
        return pt.x, None, np.inf
    x_c = np.clip(pt.x + model.D * r2.d, model.lb, model.ub)
    try:
        pt_c = model.values(x_c)
    except EvaluationError:
        return pt.x, None, np.inf
    return x_c, pt_c, pt_c.phi_obj + q.mu * float(pt_c.viol.sum())


def _multipliers(
    model: Model,
    pt: Point,
    q: QPData | None,
    res: QPResult | None,
    builder: _Builder,
    cands: list | None,
    bsides: tuple[Array, Array],
) -> Multipliers:
    """Physical multipliers from the scaled QP duals."""
    lam = np.zeros(model.p) if res is None else res.lam * model.r_scale * model.f_scale
    cons, row = [], 0
    for _, _, m in model.blocks:
        cons.append(lam[row : row + m].copy())
        row += m
    nu = np.zeros(model.n)
    if res is not None:
        # a box multiplier belongs to a bound where that side of the box is the bound
        nu = np.where(((res.nu < 0) & bsides[0]) | ((res.nu > 0) & bsides[1]), res.nu, 0.0)
        nu = nu * model.f_scale / model.D
    peaks = []
    for k, fam in enumerate(model.families):
        if res is None or cands is None:
            peaks.append(PeakMultipliers(fam.signal.name, np.zeros(0), np.zeros(0), np.zeros(0)))
            continue
        sl, pick = builder.slots[k], cands[k][4]
        y = np.zeros(cands[k][0].size)
        np.add.at(y, pick, res.y_sig[sl])
        act = y > 0
        peaks.append(
            PeakMultipliers(
                fam.signal.name,
                cands[k][2][act],
                cands[k][3][act],
                y[act] * model.f_scale / model.fam_scale[k],
            )
        )
    return Multipliers(cons, nu, peaks)
