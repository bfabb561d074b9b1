"""Speed-up of a Pareto sweep on local worker processes and on a local Dask cluster.

    python benchmarks/bench_workers.py [STUDY.toml] [--points N]

Solves the anchors once, then times the same front points (the tasks ``pressopt pareto``
sends to its executor) serially, on ``--workers 2`` processes (pool start included) and on
a Dask LocalCluster of two single-threaded worker processes (started and warmed before),
in interleaved rounds, checks that all give the same points, and prints the best wall
time of each and the speed-ups. Other load on the machine counts: the load average is
printed beside each round.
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
    ap.add_argument("--repeat", type=int, default=2)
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
        configs = [("serial", lambda: Executor(1)), ("--workers 2", lambda: Executor(2))]
        cluster = None
        try:
            from distributed import LocalCluster
        except ImportError:
            print("--scheduler: dask[distributed] not installed")
        else:
            cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            warm = Executor(scheduler=cluster.scheduler_address)
            timed(warm, runner, specs[:2])  # the workers import pressopt and parse the study
            warm.close()
            configs.append(("--scheduler (2 workers)",
                            lambda: Executor(scheduler=cluster.scheduler_address)))
        best: dict[str, float] = {}
        results: dict[str, dict] = {}
        for rep in range(args.repeat):  # interleaved, so that a change of load hits all
            for name, make in configs:
                ex = make()
                load = os.getloadavg()[0]
                t, res = timed(ex, runner, specs)
                ex.close()
                print(f"  round {rep + 1}: {name:24s} {t:7.1f} s  (load average {load:.2f})")
                best[name] = min(best.get(name, np.inf), t)
                results[name] = res
        if cluster is not None:
            cluster.close()
        t1 = best["serial"]
        for name, t in best.items():
            print(f"{name:24s} best {t:7.1f} s   speed-up {t1 / t:4.2f}")
        serial = results.pop("serial")
        for name, res in results.items():
            diff = max(float(np.max(np.abs(np.subtract(serial[k].x, res[k].x))
                                    / np.maximum(np.abs(serial[k].x), 1e-300))) for k in serial)
            status = [k for k in serial if serial[k].status != res[k].status]
            print(f"{name}: largest relative difference of a design from serial {diff:.1e}; "
                  f"points with another status: {status or 'none'}")
        runner.close()


if __name__ == "__main__":
    main()
