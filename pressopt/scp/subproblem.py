"""The trust-region QP of one SCP iteration, modelled once per problem shape.

In scaled variables (see :mod:`pressopt.scp.model`) the QP at an iterate is::

    minimise    g'd + 1/2 d'Bd + w'e + mu * sum(s)
    subject to  G_r d - e_k(r) <= -c_r                 signal rows (epigraph families)
                A_j d + E_j e - s_j <= hi_j - v_j      upper sides of constraint components
               -A_j d - E_j e - s_j <= v_j - lo_j      lower sides
                dlo <= d <= dhi                        trust region and variable bounds
                s >= 0                                 elastic l1 slacks

``d`` is the scaled step, ``e`` the change of each epigraph variable from its current
value, ``s`` the elastic slack of each constraint component, so the QP is feasible for
every linearisation (Fletcher (1985), "An l1 penalty method for nonlinear constraints",
in *Numerical Optimization 1984*, SIAM). The model of the exact-penalty merit function is
``phi(x) + g'd + 1/2 d'Bd + w'e + mu (sum(s) - sum(viol(x)))``.

Two paths solve it and give the same solution: :class:`CvxpyQP`, a cvxpy problem with
Parameters that is DPP (canonicalised once, only ``.value``s change), and
:class:`DirectQP`, which assembles the same QP in OSQP's form with a fixed pattern and
hands the numbers to the back end's own update API.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from pressopt.scp.backends import QPSolution, QPStatus, fallback_order, get_backend

from .._typing import Array


@dataclass
class QPShape:
    """Structure of the QP: sizes and the constant coefficient patterns.

    Attributes
    ----------
    n, K, p : int
        Variables, epigraph families, constraint components.
    slot_family : ndarray of int, shape (M,)
        Family of each signal-row slot.
    E_soft : ndarray, shape (p, K)
        Scaled coefficients of the epigraph variables in the constraint components.
    iu, il : ndarray of int
        Components with a finite upper / lower bound.
    epi : ndarray of bool, shape (p,)
        Components that depend on epigraph variables only (no ``d`` entries).
    """

    n: int
    K: int
    p: int
    slot_family: Array
    E_soft: Array
    iu: Array
    il: Array
    epi: Array

    @property
    def M(self) -> int:
        """Number of signal-row slots."""
        return int(self.slot_family.size)


@dataclass
class QPData:
    """Numbers of one QP (scaled): see the module docstring for the meaning."""

    g: Array
    B: Array
    w: Array
    G: Array
    c: Array
    A: Array
    v: Array
    lo: Array
    hi: Array
    dlo: Array
    dhi: Array
    mu: float


@dataclass
class QPResult:
    """Solution of the SCP QP with its multipliers (scaled).

    ``lam`` (p,) is ``y_upper - y_lower`` of the constraint components, ``nu`` (n,) the same
    for the box ``dlo <= d <= dhi``, ``y_sig`` (M,) >= 0 the signal-row multipliers.
    """

    status: QPStatus
    d: Array | None = None
    e: Array | None = None
    s: Array | None = None
    y_sig: Array | None = None
    lam: Array | None = None
    nu: Array | None = None
    backend: str = ""
    iterations: int = 0

    def model(self, q: QPData) -> float:
        """QP objective ``g'd + 1/2 d'Bd + w'e + mu sum(s)`` at the solution."""
        return float(
            q.g @ self.d + 0.5 * self.d @ q.B @ self.d + q.w @ self.e + q.mu * self.s.sum()
        )


class DirectQP:
    """The QP in OSQP form ``l <= A z <= u``, ``z = [d, e, s]``, with a fixed pattern."""

    def __init__(self, shape: QPShape) -> None:
        self.shape = sh = shape
        n, K, p, M = sh.n, sh.K, sh.p, sh.M
        self.nz = n + K + p
        nu_, nl_ = sh.iu.size, sh.il.size
        self.rows = M + nu_ + nl_ + n + p
        mask = np.zeros((self.rows, self.nz))
        E_sig = np.zeros((M, K))
        E_sig[np.arange(M), sh.slot_family.astype(int)] = 1.0
        self.E_sig = E_sig
        r = 0
        mask[r : r + M, :n] = 1.0
        mask[r : r + M, n : n + K] = E_sig
        r += M
        for idx in (sh.iu, sh.il):
            k = idx.size
            mask[r : r + k, :n] = (~sh.epi[idx])[:, None]
            mask[r : r + k, n : n + K] = sh.E_soft[idx] != 0
            mask[r + np.arange(k), n + K + idx] = 1.0
            r += k
        mask[r + np.arange(n), np.arange(n)] = 1.0
        r += n
        mask[r + np.arange(p), n + K + np.arange(p)] = 1.0
        self.mask = mask
        Pm = np.zeros((self.nz, self.nz))
        Pm[:n, :n] = 1.0
        self.Pmask = Pm
        self.lfin = np.zeros(self.rows, bool)
        self.ufin = np.zeros(self.rows, bool)
        self.ufin[: M + nu_ + nl_ + n] = True
        self.lfin[M + nu_ + nl_ :] = True
        self.backends: dict[str, object] = {}
        # constant part of A
        self.A0 = np.zeros((self.rows, self.nz))
        r = M
        self.A0[:M, n : n + K] = -E_sig
        self.A0[r : r + nu_, n : n + K] = sh.E_soft[sh.iu]
        self.A0[r + np.arange(nu_), n + K + sh.iu] = -1.0
        r += nu_
        self.A0[r : r + nl_, n : n + K] = -sh.E_soft[sh.il]
        self.A0[r + np.arange(nl_), n + K + sh.il] = -1.0
        r += nl_
        self.A0[r + np.arange(n), np.arange(n)] = 1.0
        r += n
        self.A0[r + np.arange(p), n + K + np.arange(p)] = 1.0

    def assemble(self, q: QPData) -> tuple[Array, Array, Array, Array, Array]:
        """Dense ``P`` (upper), ``q``, ``A``, ``l``, ``u`` of the QP."""
        sh = self.shape
        n, p, M = sh.n, sh.p, sh.M
        nu_, nl_ = sh.iu.size, sh.il.size
        A = self.A0.copy()
        A[:M, :n] = q.G
        A[M : M + nu_, :n] = q.A[sh.iu]
        A[M + nu_ : M + nu_ + nl_, :n] = -q.A[sh.il]
        P = np.zeros((self.nz, self.nz))
        P[:n, :n] = np.triu(q.B)
        qq = np.concatenate([q.g, q.w, np.full(p, q.mu)])
        u = np.concatenate(
            [-q.c, (q.hi - q.v)[sh.iu], (q.v - q.lo)[sh.il], q.dhi, np.full(p, np.inf)]
        )
        l = np.concatenate([np.full(M + nu_ + nl_, -np.inf), q.dlo, np.zeros(p)])
        return P, qq, A, l, u

    @property
    def t_core(self) -> float:
        """Time in the back ends' own set-up, update and solve calls [s]."""
        return sum(be.t_core for be in self.backends.values())

    def solve_with(self, name: str, q: QPData) -> QPResult:
        """Solve with one back end (no fall-back)."""
        if name not in self.backends:
            be = get_backend(name)()
            be.setup(self.Pmask, self.mask, self.lfin, self.ufin)
            self.backends[name] = be
        P, qq, A, l, u = self.assemble(q)
        sol: QPSolution = self.backends[name].solve(P, qq, A, l, u)
        return self._unpack(sol, name)

    def _unpack(self, sol: QPSolution, name: str) -> QPResult:
        if not sol.status.ok:
            return QPResult(sol.status, backend=name, iterations=sol.iterations)
        sh = self.shape
        n, K, p, M = sh.n, sh.K, sh.p, sh.M
        nu_, nl_ = sh.iu.size, sh.il.size
        z, y = sol.z, sol.y
        lam = np.zeros(p)
        lam[sh.iu] += y[M : M + nu_]
        lam[sh.il] -= y[M + nu_ : M + nu_ + nl_]
        r = M + nu_ + nl_
        return QPResult(
            sol.status,
            d=z[:n],
            e=z[n : n + K],
            s=np.maximum(z[n + K :], 0.0),
            y_sig=np.maximum(y[:M], 0.0),
            lam=lam,
            nu=y[r : r + n],
            backend=name,
            iterations=sol.iterations,
        )


class CvxpyQP:
    """The same QP as a cvxpy problem with Parameters (DPP; STYLE.md §5)."""

    def __init__(self, shape: QPShape) -> None:
        import cvxpy as cp

        self.shape = sh = shape
        n, K, p, M = sh.n, sh.K, sh.p, sh.M
        self.d = cp.Variable(n)
        self.e = cp.Variable(K) if K else None
        self.s = cp.Variable(p, nonneg=True) if p else None
        self.g = cp.Parameter(n)
        self.L = cp.Parameter((n, n))
        self.dlo, self.dhi = cp.Parameter(n), cp.Parameter(n)
        obj = self.g @ self.d + 0.5 * cp.sum_squares(self.L @ self.d)
        self.cons: dict[str, object] = {}
        if K:
            self.w = cp.Parameter(K)
            obj = obj + self.w @ self.e
        if p:
            self.mu = cp.Parameter(nonneg=True)
            obj = obj + self.mu * cp.sum(self.s)
        cons = []
        if M:
            E_sig = np.zeros((M, K))
            E_sig[np.arange(M), sh.slot_family.astype(int)] = 1.0
            self.G, self.c = cp.Parameter((M, n)), cp.Parameter(M)
            self.cons["sig"] = self.G @ self.d - E_sig @ self.e <= -self.c
            cons.append(self.cons["sig"])
        for key, idx, sgn in (("up", sh.iu, 1.0), ("lo", sh.il, -1.0)):
            if idx.size:
                Ap, bp = cp.Parameter((idx.size, n)), cp.Parameter(idx.size)
                expr = sgn * (Ap @ self.d) - self.s[idx]
                if K and np.any(sh.E_soft[idx] != 0):
                    expr = expr + (sgn * sh.E_soft[idx]) @ self.e
                self.cons[key] = expr <= bp
                setattr(self, "A_" + key, Ap)
                setattr(self, "b_" + key, bp)
                cons.append(self.cons[key])
        self.cons["dlo"] = self.d >= self.dlo
        self.cons["dhi"] = self.d <= self.dhi
        cons += [self.cons["dlo"], self.cons["dhi"]]
        self.problem = cp.Problem(cp.Minimize(obj), cons)
        if not self.problem.is_dpp():  # pragma: no cover - a modelling mistake
            raise RuntimeError("the SCP QP is not DPP")
        self.cp = cp
        self.t_param = 0.0  # time spent setting Parameter values [s]
        self.t_core = 0.0  # the solvers' own solve times as cvxpy reports them [s]

    def solve_with(self, name: str, q: QPData) -> QPResult:
        """Set the Parameters and solve with one back end (no fall-back)."""
        t0 = time.perf_counter()
        sh = self.shape
        self.g.value = q.g
        wv, V = np.linalg.eigh(0.5 * (q.B + q.B.T))
        self.L.value = np.sqrt(np.maximum(wv, 0.0))[:, None] * V.T
        self.dlo.value, self.dhi.value = q.dlo, q.dhi
        if sh.K:
            self.w.value = q.w
        if sh.p:
            self.mu.value = q.mu
        if sh.M:
            self.G.value, self.c.value = q.G, q.c
        if sh.iu.size:
            self.A_up.value, self.b_up.value = q.A[sh.iu], (q.hi - q.v)[sh.iu]
        if sh.il.size:
            self.A_lo.value, self.b_lo.value = q.A[sh.il], (q.v - q.lo)[sh.il]
        be = get_backend(name)
        self.t_param += time.perf_counter() - t0
        try:
            self.problem.solve(
                solver=be.solver, warm_start=True, ignore_dpp=False, **be.cvxpy_options()
            )
        except self.cp.error.SolverError:
            return QPResult(QPStatus.ERROR, backend=name)
        stats = self.problem.solver_stats
        if stats is not None and stats.solve_time:
            self.t_core += float(stats.solve_time)
        status = {
            "optimal": QPStatus.OPTIMAL,
            "optimal_inaccurate": QPStatus.INACCURATE,
            "infeasible": QPStatus.INFEASIBLE,
            "unbounded": QPStatus.UNBOUNDED,
        }.get(self.problem.status, QPStatus.ERROR)
        if not status.ok:
            return QPResult(status, backend=name)
        K, p = sh.K, sh.p
        lam = np.zeros(p)
        iters = int(stats.num_iters) if stats is not None and stats.num_iters else 0
        if sh.iu.size:
            lam[sh.iu] += self.cons["up"].dual_value
        if sh.il.size:
            lam[sh.il] -= self.cons["lo"].dual_value
        return QPResult(
            status,
            d=np.array(self.d.value),
            e=np.array(self.e.value) if K else np.zeros(0),
            s=np.maximum(np.array(self.s.value), 0.0) if p else np.zeros(0),
            y_sig=np.maximum(self.cons["sig"].dual_value, 0.0) if sh.M else np.zeros(0),
            lam=lam,
            nu=self.cons["dhi"].dual_value - self.cons["dlo"].dual_value,
            backend=name,
            iterations=iters,
        )


class Subproblem:
    """The QP of one problem shape on one path, with fall-back across back ends."""

    def __init__(self, shape: QPShape, backend: str = "clarabel", path: str = "direct") -> None:
        if path not in ("direct", "cvxpy"):
            raise ValueError(f"unknown QP path {path!r}; known: ['direct', 'cvxpy']")
        self.order = fallback_order(backend)
        self.qp = DirectQP(shape) if path == "direct" else CvxpyQP(shape)
        self.shape, self.path = shape, path
        self.fallbacks = 0
        self.log: list[tuple[str, QPStatus]] = []

    def core_time(self) -> float:
        """Time spent in the back ends' own set-up, update and solve calls [s]."""
        return self.qp.t_core

    def solve(self, q: QPData) -> QPResult:
        """Solve with the chosen back end, then the others if it fails."""
        first = None
        for k, name in enumerate(self.order):
            res = self.qp.solve_with(name, q)
            self.log.append((name, res.status))
            if res.status.ok and np.isfinite(res.d).all():
                if res.status is QPStatus.OPTIMAL:
                    self.fallbacks += k > 0
                    return res
                first = first or res
            elif res.status.ok:
                res.status = QPStatus.ERROR
        return first or res
