"""Benchmark: the price curves of a study's active limits against its cold optimisation.

Run ``python benchmarks/bench_explore.py [STUDY.toml] [--points 21] [--repeat 3]
[--baseline DIR] [--rounds 2] [--no-verify]``. For each limit active at the optimum it
prints the curve's wall time (the continuation solves of both directions, the boundary
solve included, the measures of each point not) against one cold optimisation from the
study's start design (best of ``--repeat``, each on a fresh problem and without the kink
roots the press module keeps per design, so that no cached evaluation is reused; the
curves start without them too), the same ratio in model evaluations (cycle-work evaluations of
the press, values and complex-step derivative batches: a count the machine's load does
not change), the iterations per point, the largest KKT residual, and the independent
checks of :func:`pressopt.analysis.explore.verify`: cold solves from three starts at every fifth
point (no lower branch) and the slope by central differences of re-solves against the
multiplier.

``--baseline DIR`` is a checkout of an earlier commit (``git worktree add DIR <commit>``):
each tree runs in its own process, alternating for ``--rounds`` rounds, and the table
shows both (best wall time of the rounds). The checks run on this tree only.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

HERE = Path(__file__).resolve().parents[1]


def measure(study_path: str, points: int, repeat: int, verify: bool) -> dict:
    """The figures of one tree (the pressopt on the path), as a JSON-ready dict."""
    import numpy as np

    try:
        from pressopt.analysis import explore as E
        from pressopt.design import problem as P
        from pressopt.model import press
    except ImportError:  # a baseline tree from before the subpackages
        from pressopt import explore as E
        from pressopt import press
        from pressopt import problem as P
    from pressopt.scp import solve
    from pressopt.study import load_study

    count = {"values": 0, "derivatives": 0}
    work = P.DesignProblem._work

    def counted(self, x, grad):  # a cycle-work evaluation not served by the cache
        if ("work", np.asarray(x, dtype=float).tobytes(), grad) not in self._cache:
            count["derivatives" if grad else "values"] += 1
        return work(self, x, grad)

    P.DesignProblem._work = counted

    def fresh() -> None:  # the kink roots kept per design between problems: none
        getattr(press, "_KINK_CACHE", {}).clear()

    study = load_study(study_path)
    opts = {
        "backend": study.solver.backend,
        "tol": study.solver.tol,
        "max_iter": study.solver.max_iter,
    }
    solve(study.problem().to_scp(), study.start(), **opts)  # compiled kernels, imports
    cold, res = [], None
    for _ in range(repeat):
        prob = study.problem()
        count.update(values=0, derivatives=0)
        fresh()
        t0 = time.perf_counter()
        res = solve(prob.to_scp(), study.start(), **opts)
        cold.append(time.perf_counter() - t0)
    cold_evals = count["values"] + count["derivatives"]
    out = {"cold": cold, "cold_nit": res.nit, "cold_evals": cold_evals, "limits": []}
    prob = study.problem()
    starts = [
        study.start(),
        prob.space.vector(prob.base),
        0.5 * (prob.space.lower + prob.space.upper),
    ]
    for lim in E.default_limits(prob, res.x):
        count.update(values=0, derivatives=0)
        fresh()
        c = E.price_curve(study.problem(), res, lim, n=points, options=opts, metrics=False)
        evals = count["values"] + count["derivatives"]
        solved = [p for p in c.points if p.kind == "grid"]
        row = {
            "name": lim.name,
            "points": len(c.points),
            "trace": c.timing["trace"],
            "evals": evals,
            "nit_pt": float(np.mean([p.nit for p in solved])) if solved else float("nan"),
            "kkt": float(max(p.kkt for p in c.points if p.kind != "boundary")),
            "changes": len(c.changes),
            "boundary": f"{lim.display(c.boundary.bound):.4g}" if c.boundary else "-",
            "branch": "-",
            "fd": "-",
        }
        if verify:
            v = E.verify(study.problem(), c, starts, every=5, options=opts)
            row["branch"] = "ok" if v["branch_ok"] else "LOWER"
            row["fd"] = f"{100 * v['fd_max']:.3g} %"
        out["limits"].append(row)
    return out


def run_tree(tree: Path, args, verify: bool) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, str(Path(__file__).resolve()), args.study, "--child"]
    cmd += ["--points", str(args.points), "--repeat", str(args.repeat)]
    if not verify:
        cmd.append("--no-verify")
    # from a neutral folder, so that the tree on PYTHONPATH is the pressopt imported
    run = subprocess.run(
        cmd, env=env, capture_output=True, text=True, check=True, cwd=tempfile.gettempdir()
    )
    return json.loads(run.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", nargs="?", default=str(HERE / "studies" / "paper.toml"))
    ap.add_argument("--points", type=int, default=21)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-verify", action="store_true")
    ap.add_argument("--baseline", type=Path, help="checkout of an earlier pressopt")
    ap.add_argument("--rounds", type=int, default=1, help="alternating rounds per tree")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(measure(args.study, args.points, args.repeat, not args.no_verify)))
        return
    trees = {"this": HERE}
    if args.baseline is not None:
        trees = {"baseline": args.baseline.resolve(), "this": HERE}
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    runs: dict[str, list[dict]] = {k: [] for k in trees}
    for i in range(args.rounds):
        for name, tree in trees.items():
            last = i == args.rounds - 1
            runs[name].append(run_tree(tree, args, not args.no_verify and name == "this" and last))
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    for name, rs in runs.items():
        t_cold = min(min(r["cold"]) for r in rs)
        print(
            f"{name} ({trees[name]}): one cold optimisation {t_cold:.3f} s "
            f"({rs[0]['cold_nit']} iterations, {rs[0]['cold_evals']} model evaluations; "
            f"best of {args.repeat} x {len(rs)})"
        )
        head = (
            f"{'limit':18s} {'pts':>3s} {'trace s':>8s} {'x cold':>7s} {'evals':>6s} "
            f"{'x cold':>7s} {'it/pt':>6s} {'KKT max':>8s} {'changes':>7s} {'boundary':>9s} "
            f"{'branch':>7s} {'FD max':>8s}"
        )
        print(head)
        print("-" * len(head))
        for k, row in enumerate(rs[-1]["limits"]):
            trace = min(r["limits"][k]["trace"] for r in rs)
            print(
                f"{row['name']:18s} {row['points']:3d} {trace:8.2f} {trace / t_cold:7.2f} "
                f"{row['evals']:6d} {row['evals'] / rs[0]['cold_evals']:7.2f} "
                f"{row['nit_pt']:6.2f} {row['kkt']:8.1e} {row['changes']:7d} "
                f"{row['boundary']:>9s} {row['branch']:>7s} {row['fd']:>8s}"
            )


if __name__ == "__main__":
    main()
