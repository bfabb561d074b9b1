"""Benchmark: the price curves of a study's active limits against its cold optimisation.

Run ``python benchmarks/bench_explore.py [STUDY.toml] [--points 21] [--repeat 3]``. For each
limit active at the optimum it prints the curve's wall time (the continuation solves of both
directions, the boundary solve included, the measures of each point not) against one cold
optimisation from the study's start design (best of ``--repeat``, each on a fresh problem so
that no cached evaluation is reused), the iterations per point, the largest KKT residual,
and the independent checks of :func:`pressopt.analysis.explore.verify`: cold solves from
three starts
at every fifth point (no lower branch) and the slope by central differences of re-solves
against the multiplier.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from pressopt.analysis import explore as E  # noqa: E402
from pressopt.scp import solve  # noqa: E402
from pressopt.study import load_study  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "study", nargs="?", default=str(Path(__file__).parents[1] / "studies" / "paper.toml")
    )
    ap.add_argument("--points", type=int, default=21)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-verify", action="store_true")
    args = ap.parse_args()
    study = load_study(args.study)
    opts = {
        "backend": study.solver.backend,
        "tol": study.solver.tol,
        "max_iter": study.solver.max_iter,
    }
    solve(study.problem().to_scp(), study.start(), **opts)  # compiled kernels, imports
    cold, res = [], None
    for _ in range(args.repeat):
        prob = study.problem()
        t0 = time.perf_counter()
        res = solve(prob.to_scp(), study.start(), **opts)
        cold.append(time.perf_counter() - t0)
    t_cold = min(cold)
    print(
        f"{study.name}: one cold optimisation {t_cold:.3f} s ({res.nit} iterations, "
        f"best of {args.repeat}: {', '.join(f'{c:.3f}' for c in cold)})"
    )
    prob = study.problem()
    starts = [
        study.start(),
        prob.space.vector(prob.base),
        0.5 * (prob.space.lower + prob.space.upper),
    ]
    head = (
        f"{'limit':18s} {'pts':>3s} {'trace s':>8s} {'x cold':>7s} {'it/pt':>6s} "
        f"{'KKT max':>8s} {'changes':>7s} {'boundary':>9s} {'branch':>7s} {'FD max':>8s}"
    )
    print(head)
    print("-" * len(head))
    for lim in E.default_limits(prob, res.x):
        c = E.price_curve(study.problem(), res, lim, n=args.points, options=opts, metrics=False)
        solved = [p for p in c.points if p.kind == "grid"]
        it = np.mean([p.nit for p in solved]) if solved else np.nan
        kkt = max(p.kkt for p in c.points if p.kind != "boundary")
        bnd = f"{lim.display(c.boundary.bound):.4g}" if c.boundary else "-"
        branch, fd = "-", "-"
        if not args.no_verify:
            v = E.verify(study.problem(), c, starts, every=5, options=opts)
            branch = "ok" if v["branch_ok"] else "LOWER"
            fd = f"{100 * v['fd_max']:.3g} %"
        print(
            f"{lim.name:18s} {len(c.points):3d} {c.timing['trace']:8.2f} "
            f"{c.timing['trace'] / t_cold:7.2f} {it:6.2f} {kkt:8.1e} {len(c.changes):7d} "
            f"{bnd:>9s} {branch:>7s} {fd:>8s}"
        )


if __name__ == "__main__":
    main()
