"""The main job end to end, against an earlier pressopt in the same run.

    python benchmarks/bench_main.py --baseline ../base                 # studies/paper.toml
    python benchmarks/bench_main.py --baseline ../base studies/knuckle.toml

Runs ``pressopt run STUDY`` once per round for each tree (``--baseline DIR``: a
checkout of an earlier commit; ``PYTHONPATH`` set to the tree, from a neutral
folder), in alternation so that the machine's load drifts over both alike, each into
a fresh output folder. Prints the wall times and compares the two ``results.json``:
every number (optimum, front, sensitivities, measures) must agree to ``--rtol``
relative, timings and paths excepted. A first, unmeasured run of each tree warms the
disk cache and the compiled kernels' cache.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
SKIP = {
    "timing",
    "time",
    "wall",
    "elapsed",
    "seconds",
    "path",
    "folder",
    "created",
    "version",
    "hash",
}


def run(tree: Path, study: Path, out: Path) -> float:
    env = dict(os.environ, PYTHONPATH=str(tree))
    t = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "pressopt", "run", str(study), "-o", str(out)],
        env=env,
        cwd=tempfile.gettempdir(),
        check=True,
        capture_output=True,
        text=True,
    )
    (out / "stdout.txt").write_text(done.stdout.replace(str(out), "OUT"))
    return time.perf_counter() - t


def numbers(obj, path=""):
    """(path, number) for every number in a JSON document, skipping timings."""
    if isinstance(obj, dict):
        # an inactive limit's multiplier is at rounding level, and so is the "agreement" of
        # its prediction with a re-solve (a ratio of two rounding errors): not a result
        noise = all(abs(obj.get(k) or 0.0) < 1e-12 for k in ("predicted", "resolved"))
        for k, v in obj.items():
            if not any(s in k.lower() for s in SKIP) and not (noise and k == "agreement"):
                yield from numbers(v, f"{path}/{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from numbers(v, f"{path}[{i}]")
    elif isinstance(obj, bool) or obj is None:
        return
    elif isinstance(obj, int | float):
        yield path, float(obj)


def compare(a: Path, b: Path, rtol: float) -> tuple[int, float, str]:
    da = dict(numbers(json.loads(a.read_text())))
    db = dict(numbers(json.loads(b.read_text())))
    if set(da) != set(db):
        missing = sorted(set(da) ^ set(db))[:5]
        raise SystemExit(f"the results differ in structure: {missing}")
    worst, where = 0.0, ""
    for k, x in da.items():
        y = db[k]
        if math.isnan(x) and math.isnan(y) or x == y:
            continue
        d = abs(x - y) / max(abs(x), abs(y), 1e-300)
        # numbers at rounding level of their neighbours (a slack of 1e-17 m) compare absolutely
        if abs(x - y) < 1e-12:
            d = min(d, abs(x - y))
        if d > worst:
            worst, where = d, k
    return len(da), worst, where


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", nargs="?", type=Path, default=HERE / "studies" / "paper.toml")
    ap.add_argument("--baseline", type=Path, required=True, help="checkout of an earlier pressopt")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--rtol", type=float, default=1e-9)
    args = ap.parse_args()
    study = args.study.resolve()
    trees = {"baseline": args.baseline.resolve(), "this": HERE}
    tmp = Path(tempfile.mkdtemp(prefix="bench_main_"))
    for name, tree in trees.items():  # warm-up
        run(tree, study, tmp / f"warm-{name}")
    print(f"{study.name}: load average before {os.getloadavg()[0]:.2f}")
    times: dict[str, list[float]] = {k: [] for k in trees}
    for i in range(args.rounds):
        for name, tree in trees.items():
            times[name].append(run(tree, study, tmp / f"{name}-{i}"))
    print(f"load average after {os.getloadavg()[0]:.2f}")
    for name in trees:
        print(f"{name:9s} " + "  ".join(f"{t:7.2f} s" for t in times[name]))
    best = {k: min(v) for k, v in times.items()}
    print(f"speed-up (best of {args.rounds}): {best['baseline'] / best['this']:.2f}x")
    n, worst, where = compare(
        tmp / "this-0" / "results.json", tmp / "baseline-0" / "results.json", args.rtol
    )
    print(
        f"results.json: {n} numbers, largest relative difference {worst:.1e} ({where}); "
        f"{'identical' if worst <= args.rtol else 'DIFFERENT'} to {args.rtol:g}"
    )
    a, b = ((tmp / f"{k}-0" / "stdout.txt").read_text().splitlines() for k in ("this", "baseline"))
    diff = [(x, y) for x, y in zip(a, b, strict=False) if x != y]
    same = not diff and len(a) == len(b)
    print(f"printed output: {len(a)} lines, {'identical' if same else 'DIFFERENT'}")
    for x, y in diff[:5]:
        print(f"  this:     {x}\n  baseline: {y}")


if __name__ == "__main__":
    main()
