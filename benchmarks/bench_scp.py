# ruff: noqa: B023  (closures in the loops are called within their own iteration)
"""Benchmark: pressopt's SCP against scipy's SLSQP and trust-constr on one problem set.

Run ``python benchmarks/bench_scp.py [--quick]``. Prints

1. a table per problem and solver: solved or not, objective, iterations, evaluations of the
   model (value calls, Jacobian calls, and for SCP the calls of the t-derivatives used to
   refine peaks), wall time (best of at least ``--repeat`` runs and of 0.3 s of runs) and
   its ratio to SLSQP;
2. the per-iteration cost split of SCP (model evaluation, QP data update, QP solve);
3. the 720-row epigraph QP solved by each back end and path;
4. the cost of the QP numbers per iteration: the direct path's assembly against cvxpy's
   canonical data (Parameters, then ``apply_parameters`` of the DPP program);
5. OSQP on the 720-row crank-slider QP, raw and with pressopt's options, against Clarabel;
6. the floor of each sampled-signal problem: the time inside the signal's callbacks plus,
   for SCP, inside the QP back end's own calls, against the goal of half SLSQP's wall time.

Minimax problems are given to scipy in the epigraph form over the grid (min tau subject to
-tau <= s(x, t_i) <= tau), the natural way to pose them to SLSQP (trust-constr is left out
there: on 720 epigraph rows it needs about a second per iteration and does not finish in
300 iterations). Columns nfev/njev count calls of the signal on the whole grid; "pts" counts
the calls at a few refined points (values, Jacobians, dt, d2t at the peaks). "solved" means
success reported and the *continuous* objective (measured on a 200 000-point grid) within
1e-6 of the reference optimum, with the continuous constraints holding to 1e-6.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings
from dataclasses import dataclass

# one BLAS thread: idle BLAS threads would otherwise spin and count as CPU time
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
from scipy.optimize import NonlinearConstraint  # noqa: E402
from scipy.optimize import minimize as scipy_minimize  # noqa: E402

from pressopt.scp import AggregationConstraint, Problem, Signal, SmoothTerm, solve  # noqa: E402
from pressopt.scp import testing as T  # noqa: E402
from pressopt.scp.minimize import minimize  # noqa: E402

FINE = np.linspace(0.0, 2 * np.pi, 200_001)
SOLVED_TOL = 1e-6
TRUST_CONSTR_MAXITER = 300  # on the epigraph form it needs minutes for 3000 iterations


class Counted:
    """Counts calls of a signal's callbacks: on the whole grid, and at other points
    (refined peaks: values, Jacobians and the t-derivatives dt, d2t), and times them."""

    def __init__(self, sig: Signal) -> None:
        self.n = {"fun": 0, "jac": 0, "pts": 0}
        self.t = 0.0  # time inside the callbacks [s]
        self.sig = sig
        m = sig.grid.size

        def wrap(f, key):
            def g(x, t):
                self.n[key if (key != "pts" and t.size == m) else "pts"] += 1
                t0 = time.perf_counter()
                out = f(x, t)
                self.t += time.perf_counter() - t0
                return out

            return g

        self.counted = Signal(
            wrap(sig.fun, "fun"),
            wrap(sig.jac, "jac"),
            sig.grid,
            dt=wrap(sig.dt, "pts"),
            d2t=wrap(sig.d2t, "pts"),
            period=sig.period,
            name=sig.name,
        )

    def reset(self) -> None:
        for k in self.n:
            self.n[k] = 0
        self.t = 0.0


@dataclass
class Row:
    problem: str
    solver: str
    solved: bool
    fun: float
    nit: int
    nfev: int
    njev: int
    nref: int
    time: float
    split: dict | None = None
    cpu: float = 0.0
    t_callbacks: float = np.nan  # time in the signal callbacks in the fastest run [s]

    def __post_init__(self) -> None:
        self.cpu = CPU.get("last", np.nan)
        if np.isnan(self.t_callbacks):
            self.t_callbacks = CPU.get("callbacks", np.nan)


CPU = {}  # problem/solver -> best CPU time (process_time), less sensitive to a loaded machine
MIN_TIME = 0.3  # [s] a problem is run at least `repeat` times and until this much time passed
MAX_RUNS = 200


def _best_time(run, repeat, counted=None, exact=False):
    """Best wall and CPU time of the runs, and the result of the fastest run.

    Runs at least ``repeat`` times and until :data:`MIN_TIME` has passed (at most
    :data:`MAX_RUNS`): a millisecond problem is timed over a hundred runs, not three.
    ``counted`` (a :class:`Counted`): its callback time in the fastest run is kept.
    ``exact``: run exactly ``repeat`` times (``run`` consumes prepared objects).
    """
    best, cpu, out, spent, runs = np.inf, np.inf, None, 0.0, 0
    CPU["callbacks"] = np.nan
    while runs < repeat or (not exact and spent < MIN_TIME and runs < MAX_RUNS):
        t0, c0 = time.perf_counter(), time.process_time()
        res = run()
        wall = time.perf_counter() - t0
        cpu = min(cpu, time.process_time() - c0)
        spent += wall
        runs += 1
        if wall < best:
            best, out = wall, res
            if counted is not None:
                CPU["callbacks"] = counted.t
    CPU["last"] = cpu
    return best, out


# ----------------------------------------------------------------------- literature
def literature_rows(repeat: int) -> list[Row]:
    rows = []
    for make in (T.hs006, T.hs007, T.hs021, T.hs035, T.hs071, T.maratos, T.rosenbrock_disk):
        p = make()

        def ok(x, f, p=p):
            return np.abs(x - p.x_star).max() < 1e-5 and abs(f - p.f_star) < 1e-6 * max(
                1, abs(p.f_star)
            )

        for backend in ("clarabel", "osqp"):
            t, r = _best_time(
                lambda b=backend: minimize(
                    p.fun,
                    p.x0,
                    jac=p.jac,
                    constraints=p.constraints,
                    bounds=p.bounds,
                    options={"backend": b},
                ),
                repeat,
            )
            rows.append(
                Row(
                    p.name,
                    f"SCP/{backend}",
                    r.success and ok(r.x, r.fun),
                    r.fun,
                    r.nit,
                    r.nfev,
                    r.njev,
                    0,
                    t,
                    r.timing,
                )
            )
        for method in ("SLSQP", "trust-constr"):
            opts = (
                {"ftol": 1e-10, "maxiter": 500}
                if method == "SLSQP"
                else {"gtol": 1e-10, "xtol": 1e-12, "maxiter": 3000}
            )
            cons = (
                p.constraints
                if method == "SLSQP"
                else [
                    NonlinearConstraint(
                        c["fun"], 0.0, 0.0 if c["type"] == "eq" else np.inf, jac=c["jac"]
                    )
                    for c in p.constraints
                ]
            )
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                t, r = _best_time(
                    lambda m=method, o=opts, c=cons: scipy_minimize(
                        p.fun, p.x0, jac=p.jac, constraints=c, bounds=p.bounds, method=m, options=o
                    ),
                    repeat,
                )
            x = r.x
            pairs = p.bounds or [(None, None)] * x.size
            lb = np.array([-np.inf if b[0] is None else b[0] for b in pairs])
            ub = np.array([np.inf if b[1] is None else b[1] for b in pairs])
            viol = max(
                [float(np.max(np.maximum(lb - x, x - ub)))]
                + [
                    max(0.0, -float(np.min(c["fun"](x))))
                    if c["type"] == "ineq"
                    else float(np.abs(c["fun"](x)).max())
                    for c in p.constraints
                ]
            )
            rows.append(
                Row(
                    p.name,
                    method,
                    r.success and ok(r.x, r.fun) and viol < 1e-6,
                    r.fun,
                    r.nit,
                    r.nfev,
                    getattr(r, "njev", 0) or 0,
                    0,
                    t,
                )
            )
    return rows


# ----------------------------------------------------------------------- minimax
def _epigraph_scipy(sig: Signal, n: int, x0, method: str, smooth=None, cap=None):
    """min tau (+ smooth) s.t. -tau <= s(x, t_i) <= tau (and max|s| <= cap: tau <= cap)."""
    g = sig.grid
    m = g.size

    def cons(z):
        s = sig.fun(z[:n], g)
        return np.concatenate([z[n] - s, z[n] + s])

    def cjac(z):
        J = sig.jac(z[:n], g)
        o = np.ones((m, 1))
        return np.vstack([np.hstack([-J, o]), np.hstack([J, o])])

    if smooth is None:
        f = lambda z: z[n]  # noqa: E731
        fg = lambda z: np.eye(n + 1)[n]  # noqa: E731
    else:
        f = lambda z: smooth[0](z[:n]) + (0.0 if cap else 0.0)  # noqa: E731
        fg = lambda z: np.concatenate([smooth[1](z[:n]), [0.0]])  # noqa: E731
    z0 = np.concatenate([x0, [np.abs(sig.fun(x0, g)).max()]])
    bounds = [(None, None)] * n + [(None, cap)]
    if method == "SLSQP":
        c = [{"type": "ineq", "fun": cons, "jac": cjac}]
        opts = {"ftol": 1e-12, "maxiter": 500}
    else:
        c = [NonlinearConstraint(cons, 0.0, np.inf, jac=cjac)]
        opts = {"gtol": 1e-10, "xtol": 1e-12, "maxiter": TRUST_CONSTR_MAXITER}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return scipy_minimize(
            f, z0, jac=fg, constraints=c, bounds=bounds, method=method, options=opts
        )


def minimax_rows(repeat: int, sizes) -> list[Row]:
    rows = []
    x_star, f_star = T.chebyshev_optimum(4)
    c = np.array([0.3, -0.1, -0.4, 0.2])
    smooth = (lambda x: (x - c) @ (x - c), lambda x: 2 * (x - c))
    for m in sizes:
        base = T.chebyshev_signal(4, m)
        cs = Counted(base)
        sig = cs.counted
        # A: Chebyshev minimax, known optimum 1/8
        # B: min |x - c|^2 s.t. max|s| <= 0.25 (reference: SCP on 3600 samples, KKT 1e-10)
        ref_b = solve(
            Problem(4)
            .add_objective(SmoothTerm(*smooth))
            .add_constraint(AggregationConstraint(T.chebyshev_signal(4, 3600).maxabs(), ub=0.25)),
            np.zeros(4),
            tol=1e-10,
        ).fun
        for name, kind in ((f"Chebyshev-{m}", "A"), (f"capped-peak-{m}", "B")):

            def true_ok(x, f_reported):
                peak = np.abs(base.fun(x, FINE)).max()
                if kind == "A":
                    return abs(peak - f_star) < SOLVED_TOL, peak
                fx = smooth[0](x)
                return (abs(fx - ref_b) < SOLVED_TOL and peak <= 0.25 + SOLVED_TOL), fx

            for backend, path in (
                ("clarabel", "direct"),
                ("osqp", "direct"),
                ("clarabel", "cvxpy"),
            ):
                prob = Problem(4)
                if kind == "A":
                    prob.add_objective(sig.maxabs())
                else:
                    prob.add_objective(SmoothTerm(*smooth))
                    prob.add_constraint(AggregationConstraint(sig.maxabs(), ub=0.25))

                def run(b=backend, prob=prob, path=path):
                    cs.reset()
                    return solve(prob, np.zeros(4), backend=b, path=path)

                t, r = _best_time(run, repeat, cs)
                ok, fv = true_ok(r.x, r.fun)
                label = f"SCP/{backend}" + ("/cvxpy" if path == "cvxpy" else "")
                rows.append(
                    Row(
                        name,
                        label,
                        ok and r.success,
                        fv,
                        r.nit,
                        cs.n["fun"],
                        cs.n["jac"],
                        cs.n["pts"],
                        t,
                        r.timing,
                    )
                )
            for method in ("SLSQP",):

                def run(method=method):
                    cs.reset()
                    return _epigraph_scipy(
                        sig,
                        4,
                        np.zeros(4),
                        method,
                        None if kind == "A" else smooth,
                        None if kind == "A" else 0.25,
                    )

                t, r = _best_time(run, repeat, cs)
                ok, fv = true_ok(r.x[:4], r.fun)
                rows.append(
                    Row(
                        name,
                        method + "/epigraph",
                        ok and r.success,
                        fv,
                        r.nit,
                        cs.n["fun"],
                        cs.n["jac"],
                        0,
                        t,
                    )
                )
    return rows


def phase_signal(m: int) -> Signal:
    """s(x, t) = cos(t - x): the continuous maximum is 1 for every phase x."""
    grid = np.arange(m) * 2 * np.pi / m
    return Signal(
        lambda x, t: np.cos(t - x[0]),
        lambda x, t: np.sin(t - x[0])[:, None],
        grid,
        dt=lambda x, t: -np.sin(t - x[0]),
        d2t=lambda x, t: -np.cos(t - x[0]),
        period=2 * np.pi,
        name="phase",
    )


def phase_rows(repeat: int, sizes) -> list[Row]:
    """min_x max_t cos(t - x) + 0.1 x^2 from x0 = 0.013: optimum x = 0, f = 1. On the grid
    the largest sample has false local minima between grid points (about 4e-5 above)."""
    rows = []
    x0 = np.array([0.013])
    sm = (lambda x: 0.1 * x[0] ** 2, lambda x: np.array([0.2 * x[0]]))
    for m in sizes:
        cs = Counted(phase_signal(m))
        sig = cs.counted
        prob = Problem(1).add_objective(sig.max()).add_objective(SmoothTerm(*sm))
        name = f"phase-{m}"
        for backend in ("clarabel", "osqp"):

            def run(b=backend):
                cs.reset()
                return solve(prob, x0, backend=b)

            t, r = _best_time(run, repeat, cs)
            ok = abs(r.x[0]) < 1e-6 and abs(r.fun - 1.0) < SOLVED_TOL
            rows.append(
                Row(
                    name,
                    f"SCP/{backend}",
                    ok and r.success,
                    r.fun,
                    r.nit,
                    cs.n["fun"],
                    cs.n["jac"],
                    cs.n["pts"],
                    t,
                    r.timing,
                )
            )
        g = sig.grid

        def cons(z):
            return z[1] - sig.fun(z[:1], g)

        def cjac(z):
            return np.hstack([-sig.jac(z[:1], g), np.ones((m, 1))])

        for method in ("SLSQP",):

            def run(method=method):
                cs.reset()
                c = (
                    [{"type": "ineq", "fun": cons, "jac": cjac}]
                    if method == "SLSQP"
                    else [NonlinearConstraint(cons, 0.0, np.inf, jac=cjac)]
                )
                o = (
                    {"ftol": 1e-12, "maxiter": 500}
                    if method == "SLSQP"
                    else {"gtol": 1e-10, "xtol": 1e-12, "maxiter": TRUST_CONSTR_MAXITER}
                )
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    return scipy_minimize(
                        lambda z: z[1] + sm[0](z),
                        np.array([x0[0], 1.0]),
                        jac=lambda z: np.array([sm[1](z)[0], 1.0]),
                        constraints=c,
                        method=method,
                        options=o,
                    )

            t, r = _best_time(run, repeat, cs)
            fv = 1.0 + sm[0](r.x)  # continuous objective at the returned phase
            rows.append(
                Row(
                    name,
                    method + "/epigraph",
                    r.success and abs(r.x[0]) < 1e-6,
                    fv,
                    r.nit,
                    cs.n["fun"],
                    cs.n["jac"],
                    0,
                    t,
                )
            )
    return rows


def print_table(rows: list[Row]) -> None:
    ref = {r.problem: r.time for r in rows if r.solver.startswith("SLSQP")}
    ref_cpu = {r.problem: r.cpu for r in rows if r.solver.startswith("SLSQP")}
    print(
        f"{'problem':18s} {'solver':22s} {'solved':>6s} {'objective':>16s} {'nit':>5s} "
        f"{'nfev':>6s} {'njev':>5s} {'pts':>5s} {'wall ms':>9s} {'/SLSQP':>7s} {'cpu ms':>8s} "
        f"{'/SLSQP':>7s}"
    )
    for r in rows:
        ratio = r.time / ref[r.problem] if r.problem in ref else np.nan
        rcpu = r.cpu / ref_cpu[r.problem] if r.problem in ref_cpu else np.nan
        print(
            f"{r.problem:18s} {r.solver:22s} {'yes' if r.solved else 'NO':>6s} "
            f"{r.fun:16.10f} {r.nit:5d} {r.nfev:6d} {r.njev:5d} {r.nref:5d} "
            f"{r.time * 1e3:9.2f} {ratio:7.2f} {r.cpu * 1e3:8.2f} {rcpu:7.2f}"
        )
    by = {}
    for r in rows:
        by.setdefault(r.solver.split("/")[0] if "SCP" not in r.solver else r.solver, []).append(
            r.solved
        )
    print("solved:", {k: f"{sum(v)}/{len(v)}" for k, v in by.items()})


def print_split(rows: list[Row]) -> None:
    print(
        "\nSCP cost per iteration [ms] (model = values, Jacobians, peak refinement; update ="
        " row selection and QP data; param = setting the cvxpy Parameters (cvxpy path); qp ="
        " back-end solves incl. row generation, steering, SOC; other = the rest of the loop;"
        " loop/it = all of it per iteration without the one-off set-up (scaling at x0, QP"
        " model); all-in/it includes the set-up)"
    )
    print(
        f"{'problem':18s} {'solver':20s} {'nit':>4s} {'model':>7s} {'update':>7s} "
        f"{'param':>7s} {'qp':>7s} {'other':>7s} {'loop/it':>7s} {'all-in':>7s} "
        f"{'QPs/it':>6s}"
    )
    for r in rows:
        if r.split is None or r.nit == 0:
            continue
        s = r.split
        loop = s["total"] - s["setup"]
        model = s["model"] - s["model_setup"]  # the evaluation at x0 is set-up
        other = loop - model - s["update"] - s["qp"]
        qp = s["qp"] - s["qp_param"]
        print(
            f"{r.problem:18s} {r.solver:20s} {r.nit:4d} {model / r.nit * 1e3:7.3f} "
            f"{s['update'] / r.nit * 1e3:7.3f} {s['qp_param'] / r.nit * 1e3:7.3f} "
            f"{qp / r.nit * 1e3:7.3f} {other / r.nit * 1e3:7.3f} "
            f"{loop / r.nit * 1e3:7.3f} {s['total'] / r.nit * 1e3:7.3f} "
            f"{s['qp_solves'] / r.nit:6.2f}"
        )


def qp_bench(repeat: int) -> None:
    """The 720-row epigraph QP of the sampled Chebyshev problem (360 samples x 2 signs, no
    dt so that every grid row is a distinct row, nothing pruned). "first" is a solve on a
    fresh object (set-up, factorisation, for cvxpy the canonicalisation); "next" solves the
    QP at x1 on an object that solved the QP at x0 before (the SCP loop's case: data update,
    OSQP warm start, for cvxpy the DPP parameter path)."""
    import osqp
    import scipy.sparse as sp

    from pressopt.scp.model import Model
    from pressopt.scp.solver import Options, _Builder
    from pressopt.scp.subproblem import CvxpyQP, DirectQP

    base = T.chebyshev_signal(4, 360)
    sig = Signal(base.fun, base.jac, base.grid, period=2 * np.pi, name="samples")
    qs = []
    for x0 in (np.array([0.11, 0.04, -0.92, 0.01]), np.array([0.1, 0.05, -0.9, 0.02])):
        model = Model(Problem(4).add_objective(sig.maxabs()), x0)
        pt = model.calibrate(x0)
        b = _Builder(model, Options(max_rows=720), "clarabel", "direct")
        qs.append(b.data(pt, 1e-2 * np.eye(4), 1.0, -np.ones(4), np.ones(4))[0])
    q0, q1 = qs
    reps = max(3, repeat)
    print(
        f"\n720-row epigraph QP ({b.shape.M} distinct signal rows), best of at least {reps} "
        "runs [ms]:"
    )
    ref = DirectQP(b.shape).solve_with("clarabel", q1)
    for path in ("direct", "cvxpy"):
        make = (lambda: DirectQP(b.shape)) if path == "direct" else (lambda: CvxpyQP(b.shape))
        for backend in ("clarabel", "osqp"):
            t_first, r = _best_time(lambda mk=make, be=backend: mk().solve_with(be, q1), reps)
            objs = []
            for _ in range(reps):
                o = make()
                o.solve_with(backend, q0)
                objs.append(o)
            it = iter(objs)
            t_next, r2 = _best_time(
                lambda it=it, be=backend: next(it).solve_with(be, q1), reps, exact=True
            )
            err = np.abs(r2.d - ref.d).max() if r2.d is not None else np.nan
            print(
                f"  {path:7s} {backend:9s} first {t_first * 1e3:8.3f}  next {t_next * 1e3:8.3f}"
                f"   status {r2.status.value:18s} ({r2.iterations:5d} it) "
                f"|d - d_clarabel| = {err:.1e}"
            )
    # OSQP as it comes (no Ruiz scaling, no polish, tight tolerance)
    P, qq, A, lo, up = DirectQP(b.shape).assemble(q1)
    solver = osqp.OSQP()
    solver.setup(
        sp.csc_matrix(np.triu(P)),
        qq,
        sp.csc_matrix(A),
        np.maximum(lo, -1e30),
        np.minimum(up, 1e30),
        verbose=False,
        scaling=0,
        polishing=False,
        max_iter=20000,
        eps_abs=1e-8,
        eps_rel=1e-8,
    )
    t0 = time.perf_counter()
    res = solver.solve(raise_error=False)
    t = time.perf_counter() - t0
    n = b.shape.n
    print(
        f"  raw OSQP (scaling=0, no polish, eps 1e-8): {t * 1e3:8.3f} ms, "
        f"{res.info.iter} iterations, status {res.info.status!r}, "
        f"|d - d_clarabel| = {np.abs(res.x[:n] - ref.d).max():.1e}"
    )


def canonical_bench(repeat: int) -> None:
    """Per-iteration cost of the QP numbers on two routes to the same Clarabel update: the
    direct path (dense assembly, values read in the stored pattern order) and cvxpy's
    canonical data (set the Parameters, then ``apply_parameters`` of the DPP program that
    cvxpy built once). Both at the QP of the SCP loop (Chebyshev, 360 samples, 32 row
    slots) and at the 720-row epigraph QP."""
    import cvxpy as cp

    from pressopt.scp.model import Model
    from pressopt.scp.solver import Options, _Builder
    from pressopt.scp.subproblem import CvxpyQP, DirectQP

    reps = max(200, 100 * repeat)
    print(f"\nQP data per iteration: direct assembly vs cvxpy canonical data, best of {reps} [ms]:")
    base = T.chebyshev_signal(4, 360)
    x0 = np.array([0.1, 0.05, -0.9, 0.02])
    for label, sig, rows in (
        ("loop QP", base, 32),
        (
            "720-row QP",
            Signal(base.fun, base.jac, base.grid, period=2 * np.pi, name="samples"),
            720,
        ),
    ):
        model = Model(Problem(4).add_objective(sig.maxabs()), x0)
        pt = model.calibrate(x0)
        b = _Builder(model, Options(max_rows=rows), "clarabel", "direct")
        q = b.data(pt, 1e-2 * np.eye(4), 1.0, -np.ones(4), np.ones(4))[0]
        direct = DirectQP(b.shape)
        direct.solve_with("clarabel", q)
        be = direct.backends["clarabel"]

        def numbers(direct=direct, be=be, q=q):
            P, qq, A, lo, up = direct.assemble(q)
            return (
                P.ravel().take(be.P_flat),
                A.ravel().take(be.A_flat) * be.A_sgn,
                np.concatenate([up[be.iu], -lo[be.il]]),
            )

        via = CvxpyQP(b.shape)
        via.solve_with("clarabel", q)
        data, _, _ = via.problem.get_problem_data(cp.CLARABEL)
        prog = data["param_prob"]

        def canonical(via=via, q=q, prog=prog):
            via.G.value, via.c.value, via.g.value = q.G, q.c, q.g
            via.L.value = np.linalg.cholesky(q.B + 1e-300 * np.eye(q.B.shape[0])).T
            via.dlo.value, via.dhi.value, via.w.value = q.dlo, q.dhi, q.w
            return prog.apply_parameters()

        t_d, _ = _best_time(numbers, reps)
        t_c, _ = _best_time(canonical, reps)
        print(
            f"  {label:10s} ({b.shape.M:3d} signal rows): direct {t_d * 1e3:7.3f}   "
            f"cvxpy Parameters + apply_parameters {t_c * 1e3:7.3f}   ratio {t_c / t_d:5.1f}"
        )


def _slider(m: int = 360) -> Signal:
    """Slide acceleration a = -r w^2 (cos t + (r/l) cos 2t) [m/s^2], x = (r, l) [m], grid
    rows only (no dt: the 720-row epigraph of the sampled problem)."""
    w2 = 26.2**2
    return Signal(
        lambda x, t: -x[0] * w2 * (np.cos(t) + x[0] / x[1] * np.cos(2 * t)),
        lambda x, t: np.stack(
            [
                -w2 * (np.cos(t) + 2 * x[0] / x[1] * np.cos(2 * t)),
                w2 * (x[0] / x[1]) ** 2 * np.cos(2 * t),
            ],
            axis=1,
        ),
        np.arange(m) * 2 * np.pi / m,
        period=2 * np.pi,
        name="a",
    )


def osqp_scaling_bench() -> None:
    """What the scaling buys OSQP: the 720-row QP of min l s.t. max|a| <= 40 m/s^2 at
    x = (60 mm, 250 mm), in physical units and in pressopt's scaled units."""
    import osqp
    import scipy.sparse as sp

    from pressopt.scp.model import Model
    from pressopt.scp.solver import Options, _Builder
    from pressopt.scp.subproblem import DirectQP

    x0 = np.array([0.06, 0.25])
    print("\n720-row crank-slider QP (min l s.t. max|a| <= 40 m/s^2), OSQP vs Clarabel:")
    for label, scaled in (("physical units", False), ("pressopt scaling", True)):
        prob = Problem(2, lb=np.array([0.05, 0.15]), ub=np.array([0.08, 0.6]))
        prob.add_objective(SmoothTerm(lambda x: x[1], lambda x: np.array([0.0, 1.0])))
        prob.add_constraint(AggregationConstraint(_slider().maxabs(), ub=40.0))
        model = Model(prob, x0, None if scaled else np.ones(2))
        pt = model.calibrate(x0) if scaled else model.evaluate(x0)
        b = _Builder(model, Options(max_rows=720), "clarabel", "direct")
        dlo, dhi = (
            (np.array([-0.2, -0.2]), np.array([0.2, 0.2]))
            if scaled
            else (np.array([-0.01, -0.1]), np.array([0.02, 0.1]))
        )
        q, _ = b.data(pt, np.eye(2) * (1.0 if scaled else 1e-2), 10.0 if scaled else 1e3, dlo, dhi)
        direct = DirectQP(b.shape)
        ref = direct.solve_with("clarabel", q)
        t, ours = _best_time(lambda s=b.shape: DirectQP(s).solve_with("osqp", q), 3)  # cold
        P, qq, A, lo, up = direct.assemble(q)
        raw = osqp.OSQP()
        raw.setup(
            sp.csc_matrix(np.triu(P)),
            qq,
            sp.csc_matrix(A),
            np.maximum(lo, -1e30),
            np.minimum(up, 1e30),
            verbose=False,
            scaling=0,
            polishing=False,
            max_iter=20000,
            eps_abs=1e-8,
            eps_rel=1e-8,
        )
        t0 = time.perf_counter()
        rr = raw.solve(raise_error=False)
        traw = time.perf_counter() - t0
        n = b.shape.n
        dr = np.abs(rr.x[:n] - ref.d).max() if rr.x is not None else np.nan
        do = np.abs(ours.d - ref.d).max() if ours.d is not None else np.nan
        print(
            f"  {label:17s} raw OSQP: {rr.info.iter:5d} it, {rr.info.status!r:24s} "
            f"|d-d_ref| {dr:.1e}, {traw * 1e3:7.2f} ms | pressopt OSQP options: "
            f"{ours.status.value} ({ours.iterations} it), |d-d_ref| {do:.1e}, "
            f"{t * 1e3:6.2f} ms"
        )


def print_floor(rows: list[Row]) -> None:
    """What the sampled-signal problems cannot go below: the time inside the problem's
    callbacks (the same for any loop around them) plus, for SCP, the time inside the QP
    back end's own set-up, update and solve calls, set against the goal of half SLSQP's wall
    time."""
    ref = {r.problem: r.time for r in rows if r.solver.startswith("SLSQP")}
    print(
        "\nFloor of the sampled-signal problems [ms] (callbacks = time inside the signal's "
        "callbacks; backend = inside the QP solver's own calls; floor = their sum; goal = "
        "half of SLSQP's wall time; left = goal - floor, what the goal leaves for the loop's "
        "own work, all iterations together)"
    )
    print(
        f"{'problem':18s} {'solver':20s} {'wall':>8s} {'callbacks':>9s} {'backend':>8s} "
        f"{'floor':>8s} {'goal':>8s} {'left':>8s} {'nit':>4s} {'QPs':>4s}"
    )
    for r in rows:
        if r.problem not in ref or np.isnan(r.t_callbacks):
            continue
        core = r.split.get("qp_core", 0.0) if r.split else 0.0
        floor = r.t_callbacks + core
        goal = 0.5 * ref[r.problem]
        nqp = r.split["qp_solves"] if r.split else 0
        print(
            f"{r.problem:18s} {r.solver:20s} {r.time * 1e3:8.3f} {r.t_callbacks * 1e3:9.3f} "
            f"{core * 1e3:8.3f} {floor * 1e3:8.3f} {goal * 1e3:8.3f} "
            f"{(goal - floor) * 1e3:8.3f} {r.nit:4d} {nqp:4d}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="360 samples only, 1 repeat")
    ap.add_argument("--minimax", action="store_true", help="the sampled-signal problems only")
    args = ap.parse_args()
    repeat = 1 if args.quick else args.repeat
    sizes = (360,) if args.quick else (360, 3600)
    # warm up imports (cvxpy, clarabel, osqp) outside the timings
    minimize(
        T.hs035().fun,
        T.hs035().x0,
        jac=T.hs035().jac,
        constraints=T.hs035().constraints,
        options={"path": "cvxpy"},
    )
    rows = [] if args.minimax else literature_rows(repeat)
    rows += minimax_rows(repeat, sizes) + phase_rows(repeat, sizes)
    print_table(rows)
    print_split([r for r in rows if r.split is not None])
    qp_bench(repeat)
    canonical_bench(repeat)
    osqp_scaling_bench()
    print_floor([r for r in rows if r.problem.split("-")[-1].isdigit()])


if __name__ == "__main__":
    main()
