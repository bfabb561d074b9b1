"""The press model's hot paths, against an earlier pressopt in the same run.

    python benchmarks/bench_model.py                       # this tree only
    python benchmarks/bench_model.py --baseline ../base    # and a checkout beside it

``--baseline DIR`` is a checkout of an earlier commit (``git worktree add ../base
c566293``); each figure is measured for both trees in alternation, in subprocesses
with ``PYTHONPATH`` set to the tree, so that the machine's load drifts over both alike.
Figures (best of repeats, paper study ``studies/paper.toml``):

* ``cycle_work``: the cycle energies and ``E(theta)`` of the baseline press with friction;
* ``cycle_nodes``: of which the quadrature nodes (the kinks found by root refinement);
* ``response 360``: the inverse dynamics at 360 crank angles;
* ``objective + gradient``: the weighted objective and its exact gradient at a new design;
* the same two for the complex-step batch (five designs).

The values of both trees are compared too: every energy and the objective and its
gradient must agree to 1e-9 relative.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
import numpy as np
import pressopt
from pressopt.study import load_study
try:
    from pressopt.model import press as press_module
except ImportError:  # a tree from before the subpackages
    from pressopt import press as press_module
print(pressopt.__file__, file=sys.stderr)

study = load_study(sys.argv[1])
press = study.press()
prob = study.problem()
x0 = study.start()
th = np.linspace(0.0, 2 * np.pi, 360, endpoint=False)
rng = np.random.default_rng(int(sys.argv[2]))


def best(f, budget=1.0, least=5):
    f()
    ts = []
    t_end = time.perf_counter() + budget
    while len(ts) < least or time.perf_counter() < t_end:
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def cold(f):  # the kink roots found anew each time (pressopt.model.press keeps the last ones)
    def g():
        getattr(press_module, "_KINK_CACHE", {}).clear()
        return f()
    return g


def fresh():  # a design the problem has not seen (no cache hit)
    return x0 + 1e-3 * prob.space.scale * rng.uniform(-1, 1, x0.size)


X = x0[None, :] + 1j * 1e-30 * np.eye(x0.size)
cplx = prob.press(X)
E = press.energy()
x1 = x0 + 2e-2 * prob.space.scale * np.array([1, -1, 1, -1, 1][: x0.size])
out = {
    "cycle_work": best(cold(lambda: press.cycle_work()[0].flywheel_energy)),
    "cycle_nodes": best(cold(lambda: press.cycle_nodes())),
    "response 360": best(lambda: press.response(th)),
    "objective + gradient": best(lambda: (lambda x: (prob.objective(x),
                                                     prob.objective_gradient(x)))(fresh())),
    "cycle_work, complex batch": best(cold(lambda: cplx.cycle_work()[0].flywheel_energy)),
    "values": {
        **{f: float(getattr(E, f)) for f in ("input_work", "motor_work", "process_work",
                                            "friction_work", "flywheel_energy")},
        "objective": prob.objective(x1),
        "gradient": [float(g) for g in prob.objective_gradient(x1)],
        "torque 360": [float(v) for v in np.real(press.response(th).torque)],
        "E(theta) 360": [float(v) for v in press.cycle_work()[1].at(th, 0).ravel()],
        "dE/dtheta 360": [float(v) for v in press.cycle_work()[1].at(th, 1).ravel()],
        "d2E/dtheta2 360": [float(v) for v in press.cycle_work()[1].at(th, 2).ravel()],
        "dE/dx 360": [float(v) for v in np.ravel(prob.flywheel_signal().jac(x1, th))],
    },
}
print(json.dumps(out))
"""


def measure(tree: Path, study: Path, seed: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    # from a neutral folder: ``python -c`` puts the working directory first on the path
    run = subprocess.run(
        [sys.executable, "-c", CHILD, str(study), str(seed)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd=tempfile.gettempdir(),
    )
    out = json.loads(run.stdout.strip().splitlines()[-1])
    out["tree"] = run.stderr.strip().splitlines()[-1] if run.stderr.strip() else ""
    return out


def rel(a, b) -> float:
    import numpy as np

    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", type=Path, help="checkout of an earlier pressopt")
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds per tree")
    ap.add_argument("--study", type=Path, default=HERE / "studies" / "paper.toml")
    args = ap.parse_args()
    trees = {"this": HERE}
    if args.baseline is not None:
        trees = {"baseline": args.baseline.resolve(), "this": HERE}
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    runs: dict[str, list[dict]] = {k: [] for k in trees}
    for i in range(args.rounds):
        for name, tree in trees.items():
            runs[name].append(measure(tree, args.study, i))
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    for name in trees:
        print(f"{name}: {runs[name][0]['tree']}")
    keys = [k for k in runs["this"][0] if k not in ("values", "tree")]
    head = f"{'figure':28s}" + "".join(f"{n:>14s}" for n in trees)
    print(head + ("      speed-up" if len(trees) > 1 else ""))
    for k in keys:
        t = {n: min(r[k] for r in runs[n]) for n in trees}
        row = f"{k:28s}" + "".join(f"{1e3 * t[n]:11.3f} ms" for n in trees)
        if len(trees) > 1:
            row += f"{t['baseline'] / t['this']:13.1f}x"
        print(row)
    if len(trees) > 1:
        a, b = runs["this"][0]["values"], runs["baseline"][0]["values"]
        print("\nvalues, largest relative difference to the baseline:")
        worst = 0.0
        for k in b:
            d = rel(a[k], b[k])
            worst = max(worst, d)
            print(f"  {k:20s} {d:9.1e}")
        print(f"agree to 1e-9: {'yes' if worst <= 1e-9 else 'NO'}")


if __name__ == "__main__":
    main()
