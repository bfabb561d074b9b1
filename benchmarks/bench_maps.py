"""Benchmark: feasibility maps of a study against cold solves at sampled grid points.

Run ``python benchmarks/bench_maps.py [STUDY.toml] [--map U,V[:N] ...] [--check 10]``
(default: the paper study, its default pair and l,phi, 15 x 15). For each map it prints the
projection's wall time (serial: the column through the optimum, then every row, each point
warm-started from its neighbour) and iterations per point, the slice's wall time (one batch
of designs), and the independent checks: at ``--check`` random grid points the problem with
the pair fixed is solved cold from three starts (the start design, the baseline, the middle
of the design box) and must give the same verdict (feasible or not) and no lower f*; on
three columns the boundary line of the first limit that cuts the map is compared with a
bisection of the second variable by the verdicts of cold solves.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pressopt.analysis import feasibility as M  # noqa: E402
from pressopt.scp import solve  # noqa: E402
from pressopt.study import load_study  # noqa: E402


def _cold(prob, grid, u, v, starts, opts):
    fixed = M.fix(prob, grid, u, v)
    return [
        solve(fixed.to_scp(), np.clip(s, fixed.space.lower, fixed.space.upper), **opts)
        for s in starts
    ], fixed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "study", nargs="?", default=str(Path(__file__).parents[1] / "studies" / "paper.toml")
    )
    ap.add_argument("--map", action="append", metavar="U,V[:N]")
    ap.add_argument("--check", type=int, default=10)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    study = load_study(args.study)
    prob = study.problem()
    opts = {
        "backend": study.solver.backend,
        "tol": study.solver.tol,
        "max_iter": study.solver.max_iter,
    }
    res = solve(prob.to_scp(), study.start(), **opts)
    starts = [
        study.start(),
        prob.space.vector(prob.base),
        0.5 * (prob.space.lower + prob.space.upper),
    ]
    rng = np.random.default_rng(args.seed)
    wanted = args.map or ["auto", "l,phi"]
    for text in wanted:
        mr = M.MapRange.parse(text)
        names, ranges = mr.resolve(prob, res.x)
        n = mr.n or M.MAP_POINTS
        t0 = time.perf_counter()
        fm = M.projection_map(prob, res, names, ranges, n, options=opts)
        wall = time.perf_counter() - t0
        pts = [p for row in fm.points for p in row]
        t0 = time.perf_counter()
        sl = M.slice_map(prob, res.x, grid=fm.grid, tol=opts["tol"])
        t_slice = time.perf_counter() - t0
        print(
            f"{names[0]} x {names[1]} ({fm.grid.u.size} x {fm.grid.v.size}): projection "
            f"{wall:.1f} s ({wall / len(pts):.3f} s a point, {fm.timing['nit'] / len(pts):.1f} "
            f"iterations a point, at most {max(p.nit for p in pts)}), "
            f"{int(fm.feasible.sum())} feasible, {int(fm.failed.sum())} failed; slice "
            f"{t_slice:.2f} s, {int(sl.feasible.sum())} feasible"
        )
        agree, worst, t_cold = 0, 0.0, 0.0
        picks = rng.choice(len(pts), min(args.check, len(pts)), replace=False)
        for k in picks:
            p = pts[k]
            t0 = time.perf_counter()
            cold, _ = _cold(prob, fm.grid, p.u, p.v, starts, opts)
            t_cold += time.perf_counter() - t0
            ok = [c for c in cold if c.success]
            agree += bool(ok) == p.feasible
            if ok and p.feasible:
                worst = max(worst, abs(min(c.fun for c in ok) - p.fun) / abs(p.fun))
        print(
            f"  cold solves at {len(picks)} points (3 starts each, {t_cold / len(picks):.2f} s "
            f"a point): verdicts agree at {agree}, largest relative f* difference "
            f"{worst:.1e}"
        )
        kind = next(
            (c for c in fm.constraints if np.any(np.diff(np.sign(fm.boundary_field(c)), axis=0))),
            None,
        )
        if kind is None:
            continue
        F, v = fm.boundary_field(kind), fm.grid.v
        for j in sorted({0, fm.grid.u.size // 2, fm.grid.u.size - 1}):
            col = F[:, j]
            hit = np.flatnonzero(col[:-1] * col[1:] < 0)
            if not hit.size:
                continue
            i = int(hit[0])
            at = v[i] - col[i] * (v[i + 1] - v[i]) / (col[i + 1] - col[i])
            lo, hi = v[i], v[i + 1]
            feasible_lo = fm.feasible[i, j]
            for _ in range(12):
                mid = 0.5 * (lo + hi)
                cold, _ = _cold(prob, fm.grid, fm.grid.u[j], mid, starts[:1], opts)
                if cold[0].success == feasible_lo:
                    lo = mid
                else:
                    hi = mid
            vv = prob.space.free[fm.grid.index[1]]
            print(
                f"  {kind} boundary at {names[0]} = "
                f"{prob.space.free[fm.grid.index[0]].display(fm.grid.u[j]):.5g}: map "
                f"{vv.display(at):.5g}, bisection {vv.display(0.5 * (lo + hi)):.5g} {vv.unit} "
                f"(grid step {vv.display(v[i + 1]) - vv.display(v[i]):.4g})"
            )


if __name__ == "__main__":
    main()
