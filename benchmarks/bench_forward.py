"""Cost of the forward dynamics: one model evaluation, one revolution of each integrator.

    python benchmarks/bench_forward.py

The press is the two-station drive of the tests (blanking + drawing, 40 deg
phase) at 250 rpm, with and without Coulomb friction. Reported: the cost of one
evaluation of ``press.response`` at 1 and at 8 angles (the batch is almost
free), model evaluations per right-hand side (1 without friction, ~3 with:
the secant steps on theta_ddot), and wall time and evaluations for one
revolution by RK4 at 1e-4 s (exact and spline model) and by DOP853.
"""

from __future__ import annotations

import time

import numpy as np

from pressopt.model.dynamics import Friction, Masses
from pressopt.model.forward import MotorLine, simulate
from pressopt.model.loads import BlankingLoad, DrawingLoad
from pressopt.model.press import Press, Station

OMEGA = 250 * np.pi / 30
MASSES = Masses(
    crank=6.0,
    rod=3.5,
    slide=40.0,
    flywheel=1.5,
    crank_com=0.3,
    rod_com=0.45,
    rod_ref_length=0.2,
    crank_ref_length=0.05,
)
FRICTION = Friction(
    main_bearing=0.03,
    crank_pin=0.04,
    wrist_pin=0.05,
    guide=0.08,
    main_bearing_radius=0.04,
    crank_pin_radius=0.03,
    wrist_pin_radius=0.02,
)
MOTOR = MotorLine.from_rating(40.0, OMEGA, OMEGA / 0.92)


def press(friction):
    return Press(
        0.05,
        0.2,
        0.006,
        omega=OMEGA,
        phi=np.radians(40),
        stations=[
            Station(BlankingLoad(30e3, 0.002, 0.008, reverse=0.1), 0),
            Station(DrawingLoad(8e3, 0.025), 1),
        ],
        masses=MASSES,
        friction=friction,
    )


def per_call(p, n, repeat=300):
    th, w, a = np.full(n, 1.0), np.full(n, OMEGA), np.zeros(n)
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
    for label, fr in (("frictionless", Friction()), ("with friction", FRICTION)):
        p = press(fr)
        for n in (1, 8):
            print(
                f"{label + f': press.response at {n} angle(s)':44s} {per_call(p, n) * 1e6:8.0f} us"
            )
        runs = [
            ("rk4 exact", dict(method="rk4")),
            ("adaptive DOP853 rtol 1e-10", dict(method="adaptive")),
        ]
        if fr.is_zero:
            runs.insert(1, ("rk4 spline", dict(method="rk4", model="spline")))
        for name, kw in runs:
            dt, r = timed(lambda kw=kw, p=p: simulate(p, MOTOR, n_cycles=1, omega0=26.5, **kw))
            print(
                f"{label + ': one revolution, ' + name:44s} {dt:8.2f} s  {r.nfev:8d}"
                f"  (delta {r.delta:.6f}, {r.steps} steps)"
            )


if __name__ == "__main__":
    main()
