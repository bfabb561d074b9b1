"""Benchmark: the 3-objective front of the source study's problem, SCP sweeps vs NSGA-II.

    python benchmarks/bench_pareto.py [--divisions 9] [--seed 1] [--progress] [--quick]

The problem: the study's baseline press (studies/paper_baseline.py: r 50 mm, l 200 mm,
e 6 mm, 250 rpm, phi 0, with this project's assumed masses, friction and stations), the
variables r, l, e, omega, phi in the bounds of tests/test_problem.py, and the study's
constraints l/r >= 3 and stroke within 1 % of the base stroke; objectives delta_a,
delta_v, p_loss (MODEL.md).

Fronts: the anchors (shared), normal boundary intersection (NBI) and a weighted sum on
the same simplex lattice, and a coarser NBI front (7 divisions, 36 points) refined by 19
NBI subproblems in its widest gaps (pareto.refine); every subproblem a pressopt.scp
solve. NSGA-II (pymoo) gets at
least as many model evaluations as the larger SCP sweep used, counting a gradient as one
evaluation per design variable (n = 5); the constraints go to pymoo as inequality
constraints ``G <= 0``; objectives come from ``DesignProblem.objective_values``, the same
function the SCP fronts are measured with.

Hypervolumes share one normalisation and one reference point: the ideal and nadir of the
non-dominated union of all fronts, reference 1.1 in every normalised objective. Also
reported: additive epsilon indicators between the fronts (moocore), distinct designs,
and the worst KKT residual of the SCP points. Results: reports/bench_pareto.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from pressopt.analysis import pareto
from pressopt.design.problem import ConstraintSpec, DesignProblem, DesignSpace, Variable
from pressopt.model.press import Press
from pressopt.study import load_study

ROOT = Path(__file__).resolve().parents[1]
# the source study's assumed masses, friction and stations (written in studies/paper.toml)
_PAPER = load_study(ROOT / "studies" / "paper.toml").press()
MASSES, FRICTION, STATIONS = _PAPER.masses, _PAPER.friction, list(_PAPER.stations)
RPM = np.pi / 30

SPACE = DesignSpace(
    [
        Variable("r", 0.03, 0.07),
        Variable("l", 0.15, 0.35),
        Variable("e", -0.02, 0.02),
        Variable("omega", 0.95 * 250 * RPM, 1.05 * 250 * RPM),
        Variable("phi", 0, np.radians(40)),
    ]
)
CONSTRAINTS = [ConstraintSpec("rod_ratio_min", 3.0), ConstraintSpec("stroke_tolerance", 0.01)]


def paper_problem() -> DesignProblem:
    base = Press(
        r=0.050,
        l=0.200,
        e=0.006,
        omega=250 * RPM,
        phi=0.0,
        stations=STATIONS,
        masses=MASSES,
        friction=FRICTION,
    )
    return DesignProblem(base, SPACE, constraints=CONSTRAINTS)


def run_nsga2(problem: DesignProblem, n_eval: int, seed: int, pop_size: int):
    """NSGA-II on the same bounds, constraints and objective function; returns
    (F of the feasible non-dominated final points, X, evaluations used, wall and CPU
    seconds)."""
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.core.problem import ElementwiseProblem
    from pymoo.optimize import minimize

    names = ("delta_a", "delta_v", "p_loss")

    class Press3(ElementwiseProblem):
        def __init__(self):
            super().__init__(
                n_var=problem.n,
                n_obj=3,
                n_ieq_constr=3,
                xl=problem.space.lower,
                xu=problem.space.upper,
            )
            self.count = 0

        def _evaluate(self, x, out, *args, **kwargs):
            self.count += 1
            v = problem.objective_values(x)
            c = problem.constraint_values(x)
            dev = float(np.atleast_1d(c["stroke_tolerance"])[0])
            out["F"] = [v[k] for k in names]
            out["G"] = [3.0 - float(np.atleast_1d(c["rod_ratio_min"])[0]), dev - 0.01, -dev - 0.01]

    prob = Press3()
    t0, c0 = time.perf_counter(), time.process_time()
    res = minimize(prob, NSGA2(pop_size=pop_size), ("n_eval", n_eval), seed=seed, verbose=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    pop = res.pop
    F, X, CV = pop.get("F"), pop.get("X"), pop.get("CV").ravel()
    feas = CV <= 0
    nd = pareto.nondominated(F, feas)
    return F[nd], X[nd], prob.count, wall, cpu


def distinct(X: np.ndarray, scale: np.ndarray, rtol: float = 1e-5) -> int:
    if X.shape[0] == 0:
        return 0
    return int(np.unique(np.round(X / (rtol * scale)), axis=0).shape[0])


NAMES = ("delta_a", "delta_v", "p_loss")


def summary(f: pareto.ParetoFront, n: int) -> dict:
    """The measures of an SCP front for the table, and its non-dominated points."""
    nd = f.nondominated
    return {
        "points": len(f),
        "solves_failed": len(f.failed),
        "nondominated": int(nd.sum()),
        "distinct": distinct(f.X[nd], SPACE.scale),
        "evaluations_grad_n": f.evaluations(gradient_cost=n),
        "evaluations_grad_1": f.evaluations(gradient_cost=1),
        "nfev": int(f.nfev.sum()),
        "njev": int(f.njev.sum()),
        "wall_s": f.wall_time,
        "cpu_s": f.cpu_time,
        "worst_kkt": float(np.max(f.kkt)),
        "worst_kkt_ok": float(np.max(f.kkt[f.success], initial=0.0)),
        "failed_status": [f.status[i].name for i in f.failed],
        "spacing": f.spacing(),
        "plane": f.info.get("plane", ""),
        "F_nd": f.F[nd].tolist(),
        "X_nd": f.X[nd].tolist(),
    }


def from_records(out: dict) -> dict:
    """SCP summaries of a previous run's JSON (``--reuse``)."""
    res = {}
    rows = {r["method"]: r for r in out["rows"]}
    for k, recs in out["fronts"].items():
        nd = [r for r in recs if r["nondominated"]]
        res[k] = {kk: v for kk, v in rows[k].items() if kk not in ("method", "hypervolume")}
        res[k]["F_nd"] = [[r[f"f.{o}"] for o in NAMES] for r in nd]
        res[k]["X_nd"] = [[r[f"x.{v}"] for v in SPACE.names] for r in nd]
        res[k]["worst_kkt_ok"] = max((r["kkt"] for r in recs if r["success"]), default=0.0)
        res[k]["failed_status"] = [r["status"] for r in recs if not r["success"]]
    return res


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--divisions", type=int, default=9, help="simplex lattice divisions")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--pop-size", type=int, default=100)
    ap.add_argument(
        "--factor",
        type=float,
        default=1.0,
        help="NSGA-II evaluations as a multiple of the SCP sweep's (>= 1)",
    )
    ap.add_argument(
        "--refine-divisions",
        type=int,
        default=7,
        help="lattice of the NBI front that refine() then fills",
    )
    ap.add_argument("--refine-points", type=int, default=19, help="gap points added")
    ap.add_argument("--reuse", help="JSON of an earlier run: take its SCP fronts, run NSGA-II only")
    ap.add_argument("--progress", action="store_true")
    ap.add_argument("--quick", action="store_true", help="3 divisions, a smoke run")
    ap.add_argument("--out", default=str(ROOT / "reports" / "bench_pareto.json"))
    args = ap.parse_args(argv)
    if args.factor < 1:
        raise SystemExit("--factor must be >= 1: NSGA-II gets at least the SCP evaluations")
    H = 3 if args.quick else args.divisions
    problem = paper_problem()
    n = problem.n
    records = {}
    if args.reuse:
        old = json.loads(Path(args.reuse).read_text())
        scp, H, t_scp, records = (
            from_records(old),
            old["divisions"],
            old["scp_total_s"],
            old["fronts"],
        )
    else:
        t_start = time.perf_counter()
        anc = pareto.anchors(problem, metrics=False, progress=args.progress)
        fronts = {
            "SCP NBI": pareto.nbi(
                problem, H, anchor_front=anc, metrics=False, progress=args.progress
            ),
            "SCP weighted sum": pareto.weighted_sum(
                problem, H, anchor_front=anc, metrics=False, progress=args.progress
            ),
        }
        coarse = pareto.nbi(
            problem,
            2 if args.quick else args.refine_divisions,
            anchor_front=anc,
            metrics=False,
            progress=args.progress,
        )
        fronts["SCP NBI+refine"] = pareto.refine(
            problem,
            coarse,
            3 if args.quick else args.refine_points,
            metrics=False,
            progress=args.progress,
        )
        for f in fronts.values():
            f.wall_time += anc.wall_time  # each front pays for its anchors
            f.cpu_time += anc.cpu_time
        t_scp = time.perf_counter() - t_start
        scp = {k: summary(f, n) for k, f in fronts.items()}
        records = {k: f.to_records() for k, f in fronts.items()}
    budget = int(np.ceil(args.factor * max(r["evaluations_grad_n"] for r in scp.values())))
    F_ga, X_ga, n_ga, wall_ga, cpu_ga = run_nsga2(problem, budget, args.seed, args.pop_size)

    # one normalisation and reference point for every front
    sets = {k: np.array(r["F_nd"]) for k, r in scp.items()}
    sets["NSGA-II"] = F_ga
    union = np.concatenate(list(sets.values()))
    U = union[pareto.nondominated(union)]
    ideal, nadir = U.min(axis=0), U.max(axis=0)
    ref = np.full(3, 1.1)

    import moocore

    def norm(F):
        return (F - ideal) / (nadir - ideal)

    def hv(F):
        Z = norm(F)
        Z = Z[np.all(Z < ref, axis=1)]
        return float(moocore.hypervolume(Z, ref=ref)) if Z.shape[0] else 0.0

    rows = []
    for k, r in scp.items():
        rows.append(
            {
                "method": k,
                **{kk: v for kk, v in r.items() if kk not in ("F_nd", "X_nd")},
                "hypervolume": hv(sets[k]),
                "eps_to_nsga2": float(moocore.epsilon_additive(norm(sets[k]), norm(F_ga))),
                "eps_nsga2_to": float(moocore.epsilon_additive(norm(F_ga), norm(sets[k]))),
            }
        )
    rows.append(
        {
            "method": "NSGA-II",
            "points": len(F_ga),
            "solves_failed": 0,
            "nondominated": len(F_ga),
            "distinct": distinct(X_ga, SPACE.scale),
            "evaluations_grad_n": n_ga,
            "evaluations_grad_1": n_ga,
            "nfev": n_ga,
            "njev": 0,
            "wall_s": wall_ga,
            "cpu_s": cpu_ga,
            "hypervolume": hv(F_ga),
            "worst_kkt": float("nan"),
            "worst_kkt_ok": float("nan"),
            "failed_status": [],
            "spacing": float("nan"),
            "plane": "",
            "eps_to_nsga2": 0.0,
            "eps_nsga2_to": 0.0,
        }
    )
    print(
        f"pressopt bench_pareto: 3 objectives, lattice divisions {H}, NSGA-II pop "
        f"{args.pop_size} seed {args.seed}, budget {budget} evaluations "
        f"({args.factor:g} x SCP); SCP fronts took {t_scp:.1f} s in all"
    )
    print(f"normalisation: ideal {ideal}, nadir {nadir} (non-dominated union); ref 1.1")
    hdr = (
        f"{'method':18s} {'pts':>4s} {'fail':>4s} {'nd':>4s} {'dist':>4s} "
        f"{'evals(g=n)':>10s} {'evals(g=1)':>10s} {'wall s':>8s} {'CPU s':>8s} {'HV':>8s} "
        f"{'KKT ok':>8s} {'KKT all':>8s} {'eps+ ->GA':>9s} {'GA-> eps+':>9s}"
    )
    print(hdr)
    for r in rows:
        print(
            f"{r['method']:18s} {r['points']:4d} {r['solves_failed']:4d} "
            f"{r['nondominated']:4d} {r['distinct']:4d} {r['evaluations_grad_n']:10d} "
            f"{r['evaluations_grad_1']:10d} {r['wall_s']:8.1f} {r['cpu_s']:8.1f} "
            f"{r['hypervolume']:8.5f} "
            f"{r['worst_kkt_ok']:8.1e} {r['worst_kkt']:8.1e} {r['eps_to_nsga2']:9.2e} "
            f"{r['eps_nsga2_to']:9.2e}"
        )
    for r in rows:
        if r["failed_status"]:
            print(f"{r['method']}: failed points kept, statuses {r['failed_status']}")
    print(
        "KKT ok / all: worst scaled KKT residual of the converged points / of all points; "
        "evals(g=n): model evaluations with a gradient counted as n = 5 evaluations "
        "(one more per SCP point: its objectives at the answer); CPU s: process time "
        "(wall time depends on other load on the machine); "
        "eps+ ->GA: additive epsilon of the front against NSGA-II's (0: it weakly "
        "dominates NSGA-II's), GA-> eps+: the reverse"
    )
    out = {
        "rows": rows,
        "ideal": ideal.tolist(),
        "nadir": nadir.tolist(),
        "divisions": H,
        "seed": args.seed,
        "pop_size": args.pop_size,
        "factor": args.factor,
        "scp_total_s": t_scp,
        "fronts": records,
        "nsga2": {"F": F_ga.tolist(), "X": X_ga.tolist()},
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1, default=str))
    return out


if __name__ == "__main__":
    main()
