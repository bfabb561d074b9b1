"""The source study's optimum: SCP against SLSQP, ``python benchmarks/bench_paper.py``.

The problem of ``studies/paper.toml`` (five variables, l/r >= 3, stroke within 1 %, the
feed window; equal weights of the three normalised objectives), solved from the
baseline by the SCP solver (exact max|a| and peak-to-peak of the cumulative work as
aggregations) and by scipy's SLSQP on ``DesignProblem.to_scipy()`` (refined maxima as
smooth functions with Danskin gradients) at three tolerances. Reported: iterations,
model evaluations (values and gradients), f*, the distance to the SCP optimum, the
largest constraint violation and the wall time, in the same run.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from pressopt.scp import solve
from pressopt.study import load_study


def main() -> None:
    study = load_study(Path(__file__).parents[1] / "studies" / "paper.toml")
    x0 = study.start()
    study.problem().objective_gradient(x0)  # imports and compiled kernels, outside the timing
    solve(study.problem().to_scp(), x0, max_iter=0)  # the QP back end's imports (scipy.sparse)
    prob = study.problem()  # each solver gets a fresh problem: no values cached by another
    t = time.perf_counter()
    res = solve(prob.to_scp(), x0)
    wall = time.perf_counter() - t
    print(
        f"{'solver':16s} {'iter':>5s} {'f evals':>8s} {'grads':>6s} {'f*':>20s} "
        f"{'|x - x_scp|/|x|':>16s} {'violation':>10s} {'wall [s]':>9s}"
    )
    print(
        f"{'SCP':16s} {res.nit:5d} {res.nfev:8d} {res.njev:6d} {res.fun:20.15f} "
        f"{0.0:16.1e} {prob.violation(res.x):10.1e} {wall:9.2f}   KKT "
        f"{max(res.kkt.stationarity, res.kkt.complementarity):.1e}"
    )
    for ftol in (1e-8, 1e-10, 1e-12):
        kw = study.problem().to_scipy()
        t = time.perf_counter()
        ref = minimize(x0=x0, method="SLSQP", options={"ftol": ftol, "maxiter": 300}, **kw)
        wall = time.perf_counter() - t
        dx = np.linalg.norm((ref.x - res.x) / prob.space.scale) / np.linalg.norm(
            res.x / prob.space.scale
        )
        print(
            f"{'SLSQP ' + format(ftol, '.0e'):16s} {ref.nit:5d} {ref.nfev:8d} "
            f"{ref.njev:6d} {ref.fun:20.15f} {dx:16.1e} {prob.violation(ref.x):10.1e} "
            f"{wall:9.2f}   {ref.message}"
        )
    names = prob.space.names
    print(
        "optimum: "
        + ", ".join(
            f"{n} = {v.display(x):.6g} {v.unit}"
            for n, v, x in zip(names, prob.space.free, res.x, strict=True)
        )
    )


if __name__ == "__main__":
    main()
