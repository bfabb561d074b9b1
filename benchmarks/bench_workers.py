"""Speed-up of a whole Pareto front on local worker processes and on a local Dask cluster.

    python benchmarks/bench_workers.py [STUDY.toml] [--points N] [--repeat K]

Times what ``pressopt pareto STUDY.toml`` does after the optimum, serially, with
``--workers 2`` and with ``--scheduler`` on a Dask LocalCluster of two single-threaded
worker processes, in interleaved rounds (other load on the machine hits all alike; the
load average is printed beside each round). Each round is a fresh command: a new runner
and results store, new worker processes (started with the runner, so they start and
parse the study while this process solves the optimum, as the command does) and no
solver or evaluation caches left from an earlier round (the Dask cluster's workers are
started once, before the rounds, as a cluster is).

The front has two parallel sections with a barrier between them: the anchors (one task
per objective; the anchors from the start design, needed when one from the optimum
fails, start on the free workers as soon as one fails) and the sweep (one task per
front point, the next one started as soon as a worker is free). Printed: the best wall
time of each section and of the whole front (anchors + sweep + merging), the speed-up
of each over serial, and the largest difference of any configuration's front from the
serial one.

Wall times need an otherwise idle machine: Linux shares the CPUs between sessions
(autogroups), so while one other session keeps a core busy, two workers share the
other one and show no speed-up at all. So the same schedule is also simulated on an
idle machine, each task as long as its CPU time in the serial rounds (a figure that
other load hardly changes): the speed-up the executor's schedule allows.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from pressopt.app import cli
from pressopt.app.runner import Runner
from pressopt.study import parse_study

ROOT = Path(__file__).resolve().parents[1]
SECTIONS = ("anchors", "pareto")  # the descriptions Runner.pareto gives Runner.many


def simulate(
    calls: list[tuple[list[str], list[str]]],
    cost: dict[str, float],
    slots: int,
    failed: set[str] | None = None,
) -> tuple[float, list[float]]:
    """Makespan of the executor's schedule on ``slots`` otherwise idle workers.

    ``calls``: the (task keys, spare keys) of each sweep in order, as Runner.pareto
    makes them; ``cost``: each task's duration. The schedule is :class:`Executor`'s: at
    most ``slots`` tasks in flight, tasks in order, spares when no task is left to
    start (given ``failed``: once one of those has failed), a sweep ends when its last
    task does, a spare still running is adopted by the next sweep if that asks for it,
    else abandoned (its worker free at once). Returns the makespan and the end time of
    each sweep.
    """
    t, running, done, ends = 0.0, {}, set(), []
    for i, (keys, spare) in enumerate(calls):
        want = {k for k in keys if k not in done}
        queue = [k for k in keys if k not in done]
        later = [k for k in spare if k not in done]
        armed = failed is None
        while want - done:
            while len(running) < slots and (queue or (armed and later)):
                k = queue.pop(0) if queue else later.pop(0)
                if k not in running:
                    running[k] = t + cost[k]
            k = min(running, key=running.get)
            t = running.pop(k)
            done.add(k)
            armed = armed or (k in want and k in failed)  # type: ignore[operator]
        later = set(calls[i + 1][0]) if i + 1 < len(calls) else set()
        for k in [k for k in running if k in spare and k not in later]:
            del running[k]
        ends.append(t)
    return t, ends


def one_round(study, workers: int = 1, scheduler: str | None = None) -> dict:
    """One `pressopt pareto` after the optimum: section and front wall times [s]; for a
    serial round also each task's CPU time and the sweeps, for :func:`simulate`."""
    cli._CONTEXT.clear()  # no evaluation cache from an earlier round in this process
    times: dict[str, float] = {}
    calls: list[tuple[str, list[str], list[str]]] = []
    spares: dict[str, dict] = {}
    cpu: dict[str, float] = {}
    failed: set[str] = set()
    run_task = cli.run_task

    def timed_task(text, path, spec):  # the serial executor runs tasks here
        c = time.process_time()
        rec = run_task(text, path, spec)
        cpu[spec["key"]] = time.process_time() - c
        if not rec.success:
            failed.add(spec["key"])
        return rec

    if workers == 1 and scheduler is None:
        cli.run_task = timed_task
    with tempfile.TemporaryDirectory() as tmp:
        t_start = time.perf_counter()
        runner = Runner(study, Path(tmp), quiet=True, workers=workers, scheduler=scheduler)
        many = runner.many

        def timed_many(specs, desc, spare=(), **kw):
            spare = list(spare)
            calls.append((desc, [s["key"] for s in specs], [s["key"] for s in spare]))
            spares.update({s["key"]: s for s in spare})
            t = time.perf_counter()
            try:
                return many(specs, desc, spare, **kw)
            finally:
                times[desc] = times.get(desc, 0.0) + time.perf_counter() - t

        runner.many = timed_many  # type: ignore[method-assign]
        try:
            t = time.perf_counter()
            runner.optimum()
            times["optimum"] = time.perf_counter() - t
            t = time.perf_counter()
            front = runner.pareto()
            times["front"] = time.perf_counter() - t
            times["command"] = time.perf_counter() - t_start
            n_anchor_tasks = runner.computed - 1 - len(front) + len(front.objectives)
        finally:
            runner.close()
            cli.run_task = run_task
    if workers == 1 and scheduler is None:  # the spares a serial run does not need
        for key, spec in spares.items():
            if key not in cpu:
                c = time.process_time()
                run_task(study.text, runner.path, spec)
                cpu[key] = time.process_time() - c
    return {
        "times": times,
        "front": front,
        "anchor_tasks": n_anchor_tasks,
        "calls": calls,
        "cpu": cpu,
        "failed": failed,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", nargs="?", default=str(ROOT / "studies" / "paper.toml"))
    ap.add_argument("--points", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--no-dask", action="store_true", help="leave out the Dask cluster")
    args = ap.parse_args()
    text = Path(args.study).read_text()
    text = (
        "\n".join(
            f"points = {args.points}" if line.startswith("points =") else line
            for line in text.splitlines()
        )
        + "\n"
    )
    study = parse_study(text, args.study)
    configs = [("serial", {}), ("--workers 2", {"workers": 2})]
    cluster = client = None
    if not args.no_dask:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            print("--scheduler: dask[distributed] not installed")
        else:
            cluster = LocalCluster(
                n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
            )
            client = Client(cluster)
            configs.append(("--scheduler (2 workers)", {"scheduler": cluster.scheduler_address}))
    print(f"{study.name}: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")
    best: dict[str, dict[str, float]] = {}
    fronts: dict[str, object] = {}
    cost: dict[str, float] = {}  # CPU seconds of each task in the serial rounds (least)
    calls: list = []
    failed: set[str] = set()
    try:
        for rep in range(args.repeat):  # interleaved, so that a change of load hits all
            for name, kw in configs:
                if client is not None:
                    client.run(cli._CONTEXT.clear)  # no evaluation cache from a round
                load = os.getloadavg()[0]
                r = one_round(study, **kw)
                t = r["times"]
                f = r["front"]
                if rep == 0 and name == "serial":
                    print(
                        f"  {len(f.objectives)} anchors ({r['anchor_tasks']} anchor tasks), "
                        f"{len(f) - len(f.objectives)} front points"
                    )
                print(
                    f"  round {rep + 1}: {name:24s} anchors {t['anchors']:6.1f} s  sweep "
                    f"{t['pareto']:6.1f} s  front {t['front']:6.1f} s  (optimum "
                    f"{t['optimum']:4.1f} s; load average {load:.2f})",
                    flush=True,
                )
                b = best.setdefault(name, {})
                for k, v in t.items():
                    b[k] = min(b.get(k, np.inf), v)
                fronts[name] = f
                if name == "serial":
                    for k, v in r["cpu"].items():
                        cost[k] = min(cost.get(k, np.inf), v)
                    calls, failed = r["calls"], r["failed"]
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    s = best["serial"]
    print(f"best of {args.repeat} rounds [s] (speed-up over serial)")
    print(f"{'':24s} {'anchors':>14s} {'sweep':>14s} {'whole front':>14s} {'command':>14s}")
    for name, b in best.items():
        cells = [
            f"{b[k]:6.1f} ({s[k] / b[k]:4.2f}x)" for k in ("anchors", "pareto", "front", "command")
        ]
        print(f"{name:24s} " + " ".join(f"{c:>14s}" for c in cells))
    print(
        "  anchors, sweep: the two parallel sections; whole front: both, from the start "
        "of the Pareto step; command: with the optimum and the worker start"
    )
    # the same schedule on an otherwise idle machine, from each task's CPU time
    ran = [(keys, spare) for _, keys, spare in calls]
    serial_cost = {}
    for desc, keys, _ in calls:  # serially, a sweep runs its own tasks only
        serial_cost[desc] = serial_cost.get(desc, 0.0) + sum(cost.get(k, 0.0) for k in keys)
    total = sum(serial_cost.values())
    print(
        "on an otherwise idle machine (simulated: this schedule, each task as long as "
        "its least CPU time in the serial rounds) [s]:"
    )
    for slots in (1, 2):
        span, ends = simulate(ran, cost, slots, failed)  # spares once one fails
        i_last = max(i for i, (d, _, _) in enumerate(calls) if d == "anchors")
        a = ends[i_last]
        cells = [
            f"{a:6.1f} ({serial_cost['anchors'] / a:4.2f}x)",
            f"{span - a:6.1f} ({serial_cost['pareto'] / (span - a):4.2f}x)",
            f"{span:6.1f} ({total / span:4.2f}x)",
        ]
        print(
            f"{slots} worker{'s' if slots > 1 else ' '}{'':15s} "
            + " ".join(f"{c:>14s}" for c in cells)
        )
    ref = fronts.pop("serial")
    for name, f in fronts.items():
        with np.errstate(all="ignore"):
            dx = np.nanmax(np.abs(f.X - ref.X) / np.maximum(np.abs(ref.X), 1e-300))
            df = np.nanmax(np.abs(f.F - ref.F) / np.maximum(np.abs(ref.F), 1e-300))
        status = [i for i in range(len(ref)) if ref.status[i] != f.status[i]]
        print(
            f"{name}: largest relative difference from serial: designs {dx:.1e}, "
            f"objectives {df:.1e}; points with another status: {status or 'none'}"
        )


if __name__ == "__main__":
    main()
