"""Speed-up of a Pareto sweep on local worker processes and on a local Dask cluster.

    python benchmarks/bench_workers.py [STUDY.toml] [--points N]

Solves the anchors once, then times the same front points (the tasks ``pressopt pareto``
sends to its executor) serially, on ``--workers 2`` processes and on a Dask LocalCluster
of two single-threaded worker processes, checks that all three give the same points, and
prints wall times and speed-ups. The machine's other load counts: run it on a quiet
machine.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from pressopt.cli import Executor, Runner
from pressopt.study import parse_study

ROOT = Path(__file__).resolve().parents[1]


def sweep_specs(runner: Runner) -> list[dict]:
    """The front-point tasks of the study (anchors solved here, once)."""
    captured: list[dict] = []

    def capture(specs, desc):
        captured.extend(specs)
        return {}

    runner.many = capture  # type: ignore[method-assign]  (collect, do not run)
    runner.pareto()
    return captured


def timed(executor: Executor, runner: Runner, specs: list[dict]) -> tuple[float, dict]:
    t0 = time.perf_counter()
    out = {r.key: r for r in executor.map(runner.text, runner.path, specs)}
    return time.perf_counter() - t0, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", nargs="?", default=str(ROOT / "studies" / "paper.toml"))
    ap.add_argument("--points", type=int, default=8)
    args = ap.parse_args()
    text = Path(args.study).read_text()
    text = "\n".join(f"points = {args.points}" if line.startswith("points =") else line
                     for line in text.splitlines()) + "\n"
    study = parse_study(text, args.study)
    with tempfile.TemporaryDirectory() as tmp:
        runner = Runner(study, Path(tmp), quiet=True)
        runner.optimum()
        specs = sweep_specs(runner)
        print(f"{study.name}: {len(specs)} front points, {os.cpu_count()} CPUs, "
              f"load average {os.getloadavg()[0]:.2f}")
        t1, serial = timed(Executor(1), runner, specs)
        print(f"serial            {t1:7.1f} s")
        ex = Executor(2)
        t2, procs = timed(ex, runner, specs)
        ex.close()
        print(f"--workers 2       {t2:7.1f} s   speed-up {t1 / t2:4.2f}")
        results = {"processes": procs}
        try:
            from distributed import LocalCluster
        except ImportError:
            print("--scheduler       (dask[distributed] not installed)")
        else:
            with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                              dashboard_address=None) as cluster:
                ex = Executor(scheduler=cluster.scheduler_address)
                timed(ex, runner, specs[:2])  # warm the workers (imports, study parse)
                t3, dask = timed(ex, runner, specs)
                ex.close()
            print(f"--scheduler (2)   {t3:7.1f} s   speed-up {t1 / t3:4.2f}")
            results["dask"] = dask
        for name, res in results.items():
            same = all(np.allclose(serial[k].x, res[k].x, rtol=1e-12, atol=0)
                       and serial[k].status == res[k].status for k in serial)
            print(f"{name}: same points as serial: {same}")
        runner.close()


if __name__ == "__main__":
    main()
