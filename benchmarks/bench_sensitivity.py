"""Benchmark: post-optimal sensitivity of the source study's problem, checked by re-solves.

Run ``python benchmarks/bench_sensitivity.py [--quick]``. On the study's baseline press
(``studies/paper_baseline.py``: r 50 mm, l 200 mm, e 6 mm, 250 rpm, three stations) with
its five variables, l/r >= 3 and the 1 % stroke limit, it solves from the baseline and
prints

1. each constraint and active variable bound: activity, multiplier, the predicted change
   of f for a 10 % and a 1 % move of the limit, the re-solved change and their
   difference (the 10 % move shows the curvature of f*, the 1 % move the multiplier);
2. df*/dp of the model parameters by the envelope theorem beside central differences of
   re-solves (relative step 1e-3), with their elasticities;
3. the elasticities of every metric to every design variable at the baseline and at the
   optimum (the study's design-of-experiments question, exact);
4. a Morris screening of the metrics over the design space, and the wall time of each part.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from pressopt.analysis.sensitivity import (
    DEFAULT_PARAMETERS,
    METRICS,
    constraint_sensitivity,
    elasticities,
    morris_screening,
    parameter_sensitivity,
)
from pressopt.design.problem import ConstraintSpec, DesignProblem, DesignSpace, Variable
from pressopt.model.press import Press
from pressopt.scp import solve
from pressopt.study import load_study

ROOT = Path(__file__).resolve().parents[1]
# the source study's assumed masses, friction and stations (written in studies/paper.toml)
_PAPER = load_study(ROOT / "studies" / "paper.toml").press()
MASSES, FRICTION, STATIONS = _PAPER.masses, _PAPER.friction, list(_PAPER.stations)

RPM = np.pi / 30


def paper_problem() -> DesignProblem:
    press = Press(
        r=0.050,
        l=0.200,
        e=0.006,
        omega=250 * RPM,
        phi=0.0,
        stations=STATIONS,
        masses=MASSES,
        friction=FRICTION,
    )
    space = DesignSpace(
        [
            Variable("r", 0.03, 0.07),
            Variable("l", 0.15, 0.35),
            Variable("e", -0.02, 0.02),
            Variable("omega", 0.95 * 250 * RPM, 1.05 * 250 * RPM),
            Variable("phi", 0.0, np.radians(40)),
        ]
    )
    return DesignProblem(
        press,
        space,
        constraints=[
            ConstraintSpec("rod_ratio_min", 3.0),
            ConstraintSpec("stroke_tolerance", 0.01),
        ],
    )


def pct(v) -> str:
    return "-" if v is None else f"{100 * v:.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer parameters and trajectories")
    args = ap.parse_args()
    prob = paper_problem()
    x0 = prob.space.vector(prob.base)
    t0 = time.perf_counter()
    res = solve(prob.to_scp(), x0)
    t_solve = time.perf_counter() - t0
    print(
        f"optimum: {res.status.name}, f* = {res.fun:.8g} (baseline 3), {res.nit} iterations, "
        f"{t_solve:.2f} s"
    )
    for v, xi in zip(prob.space.free, res.x, strict=True):
        print(f"  {v.name:6s} = {v.display(xi):10.5g} {v.unit}")

    print("\n1. constraints and active bounds (predicted and re-solved change of f)")
    head = (
        f"{'limit':22s} {'active':6s} {'multiplier':>12s} {'relax':>6s} {'predicted':>12s} "
        f"{'re-solved':>12s} {'diff %':>8s}"
    )
    print(head)
    timings = {}
    for relax in (0.1, 0.01):
        t0 = time.perf_counter()
        recs = constraint_sensitivity(prob, res, relax=relax)
        timings[f"constraints, relax {relax}"] = time.perf_counter() - t0
        for r in recs:
            print(
                f"{r.name:22s} {r.active!s:6s} {r.multiplier:12.5g} {relax:6g} "
                f"{r.predicted:12.5g} {r.resolved:12.5g} {pct(r.agreement):>8s}"
            )
    for r in constraint_sensitivity(prob, res, relax=0.1, verify=False):
        print("  " + r.sentence)

    print("\n2. model parameters: envelope theorem against re-solves")
    names = list(DEFAULT_PARAMETERS) + [
        "masses.crank",
        "masses.flywheel",
        "friction.main_bearing",
        "friction.wrist_pin",
        "peak_force[0]",
        "peak_force[1]",
        "peak_force[2]",
        "e_max",
        "l_max",
        "phi_max",
        "bound.stroke_tolerance",
    ]
    if args.quick:
        names = ["masses.slide", "friction.guide", "target_stroke", "omega_min"]
    t0 = time.perf_counter()
    pars = parameter_sensitivity(prob, res, names)
    timings["parameters"] = time.perf_counter() - t0
    print(
        f"{'parameter':24s} {'unit':7s} {'value':>11s} {'df*/dp':>12s} {'re-solved':>12s} "
        f"{'diff %':>9s} {'elasticity':>11s}"
    )
    for r in pars:
        print(
            f"{r.name:24s} {r.unit:7s} {r.value:11.5g} {r.derivative:12.5g} "
            f"{r.resolved:12.5g} {pct(r.agreement):>9s} {r.elasticity:11.4g}"
        )

    print("\n3. elasticities (x / m) dm/dx of the metrics")
    t0 = time.perf_counter()
    for label, x in (("baseline", x0), ("optimum", res.x)):
        rows = elasticities(prob, x, metrics=list(METRICS))
        print(f"  at the {label}:")
        print(f"  {'metric':20s} {'value':>11s} " + " ".join(f"{n:>8s}" for n in prob.space.names))
        for row in rows:
            print(
                f"  {row.metric:20s} {row.value:11.5g} "
                + " ".join(f"{row.elasticity[n]:8.3f}" for n in prob.space.names)
            )
        if label == "baseline":  # phi = 0 there: its elasticities vanish, its range effect not
            print("  range effects (Delta_x / m) dm/dx, Delta_x the width of the bounds:")
            for row in rows:
                print(
                    f"  {row.metric:20s} {row.value:11.5g} "
                    + " ".join(f"{row.range_effect[n]:8.3f}" for n in prob.space.names)
                )
    timings["elasticities (2 designs)"] = time.perf_counter() - t0

    print("\n4. Morris screening: mu* / mean|m| per variable")
    metrics = [
        "objective",
        "delta_a",
        "delta_v",
        "p_loss",
        "peak_torque",
        "peak_bearing_force",
        "input_work",
        "efficiency",
    ]
    n_traj = 10 if args.quick else 40
    t0 = time.perf_counter()
    scr = morris_screening(prob, metrics, n_trajectories=n_traj, seed=1)
    timings[f"Morris ({n_traj} trajectories, {n_traj * (prob.n + 1)} designs)"] = (
        time.perf_counter() - t0
    )
    print(f"  {'metric':20s} " + " ".join(f"{n:>8s}" for n in prob.space.names))
    for m in metrics:
        by = {i.variable: i for i in scr if i.metric == m}
        print(f"  {m:20s} " + " ".join(f"{by[n].mu_star_rel:8.4f}" for n in prob.space.names))

    print("\nwall time")
    print(f"  {'solve':48s} {t_solve:7.2f} s")
    for k, v in timings.items():
        print(f"  {k:48s} {v:7.2f} s")


if __name__ == "__main__":
    main()
