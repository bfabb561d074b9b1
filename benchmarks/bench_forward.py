"""Cost of the forward dynamics: one model evaluation, one revolution of each integrator.

    python benchmarks/bench_forward.py

The press is the paper study's baseline (studies/paper.toml: three stations at
250 rpm), with and without its Coulomb friction. Reported: the cost of one
evaluation of ``press.response`` at 1 and at 8 angles (the batch is almost
free), model evaluations per right-hand side (1 without friction, ~3 with:
the secant steps on theta_ddot), and wall time and evaluations for one
revolution by RK4 at 1e-4 s (exact and spline model) and by DOP853.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from pressopt.model.dynamics import Friction
from pressopt.model.forward import MotorLine, simulate
from pressopt.study import load_study

STUDY = Path(__file__).resolve().parents[1] / "studies" / "paper.toml"


def press(friction: bool):
    """The paper study's baseline press (its three stations, assumed masses and friction,
    studies/paper.toml), with its friction or without."""
    p = load_study(STUDY).press()
    return p if friction else p.with_(friction=Friction())


def per_call(p, n, repeat=300):
    th, w, a = np.full(n, 1.0), np.full(n, p.omega), np.zeros(n)
    p.response(th, psi_dot=w, psi_ddot=a)
    t = time.perf_counter()
    for _ in range(repeat):
        p.response(th, psi_dot=w, psi_ddot=a)
    return (time.perf_counter() - t) / repeat


def timed(f):
    t = time.perf_counter()
    r = f()
    return time.perf_counter() - t, r


def main():
    print(f"{'case':44s} {'time':>10s} {'evals':>8s}")
    for label, fr in (("frictionless", False), ("with friction", True)):
        p = press(fr)
        motor = MotorLine.from_rating(40.0, p.omega, p.omega / 0.92)
        for n in (1, 8):
            print(
                f"{label + f': press.response at {n} angle(s)':44s} {per_call(p, n) * 1e6:8.0f} us"
            )
        runs = [
            ("rk4 exact", dict(method="rk4")),
            ("adaptive DOP853 rtol 1e-10", dict(method="adaptive")),
        ]
        if not fr:
            runs.insert(1, ("rk4 spline", dict(method="rk4", model="spline")))
        for name, kw in runs:
            dt, r = timed(
                lambda kw=kw, p=p, m=motor: simulate(p, m, n_cycles=1, omega0=p.omega, **kw)
            )
            print(
                f"{label + ': one revolution, ' + name:44s} {dt:8.2f} s  {r.nfev:8d}"
                f"  (delta {r.delta:.6f}, {r.steps} steps)"
            )


if __name__ == "__main__":
    main()
