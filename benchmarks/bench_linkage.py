"""Timings of the general linkage solver: ``python benchmarks/bench_linkage.py`` (not a test).

Full cycle at 360 crank angles for the three templates:

* cold: a new mechanism (continuation over one revolution, dead centres, then
  positions, velocities and accelerations at all angles);
* cycle: positions, velocities and accelerations at 360 new angles on a mechanism
  already followed once (what another analysis of the same design costs);
* +jerk: the same with the third derivatives;
* dyn, dyn+fric: inverse dynamics at 360 new angles without and with friction
  (positions, velocities and accelerations included);
* warm: a new, slightly changed design solved from the previous one's solution
  (what an optimiser iteration costs);
* sensitivities: all design derivatives of s, ds, d2s and the torque.
"""

from __future__ import annotations

import time

import numpy as np

from pressopt.mechanism.crank_slider import CrankSlider
from pressopt.mechanism.templates import crank_slider, knuckle_joint, six_bar

THETA = np.linspace(0.0, 2 * np.pi, 360, endpoint=False)
OMEGA = 26.2


def best_of(fun, repeat=20):
    """Best wall time of ``repeat`` calls [s]."""
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fun()
        best = min(best, time.perf_counter() - t)
    return best


_shift = [0.0]


def fresh():
    """A 360-angle grid never solved before (the solver keeps recent solutions)."""
    _shift[0] += 1e-9
    return THETA + _shift[0]


def bump(h):
    z = (h - 0.005) / 0.004
    return np.where(np.abs(np.real(z)) < 1, 2e5 * (1 - z * z) ** 2, 0.0 * z)


def main() -> None:
    opts = dict(process=bump, slide_mass=60.0)
    friction = dict(pin_friction={"*": (0.05, 0.03)}, guide_mu=0.08)
    print(f"{'drive':14s} {'cold':>9s} {'cycle':>9s} {'+jerk':>9s} {'dyn':>9s} "
          f"{'dyn+fric':>9s} {'warm':>9s} {'sens':>9s}   [ms, 360 angles, best of 20]")
    for name, make in [("crank-slider", crank_slider), ("knuckle-joint", knuckle_joint),
                       ("six-bar", six_bar)]:
        d = make(**opts)
        df = make(**opts, **friction)

        def cold(make=make):
            make(**opts).mechanism.kinematics(fresh(), OMEGA, order=2)

        m = d.mechanism
        m.kinematics(THETA, OMEGA)
        mf = df.mechanism
        mf.kinematics(THETA, OMEGA)
        x2 = d.x * (1 + 1e-3)

        def warm(d=d, x2=x2):
            d.build(x2, warm=d.mechanism).kinematics(fresh(), OMEGA, order=2)

        t = [best_of(cold), best_of(lambda m=m: m.kinematics(fresh(), OMEGA, order=2)),
             best_of(lambda m=m: m.kinematics(fresh(), OMEGA, order=3)),
             best_of(lambda m=m: m.inverse_dynamics(fresh(), OMEGA)),
             best_of(lambda mf=mf: mf.inverse_dynamics(fresh(), OMEGA)),
             best_of(warm), best_of(lambda d=d: d.sensitivities(THETA, OMEGA), repeat=3)]
        print(f"{name:14s} " + " ".join(f"{1e3 * x:9.2f}" for x in t))
    cs = CrankSlider(0.05, 0.2, 0.006)
    t = best_of(lambda: cs.kinematics(THETA, OMEGA))
    print(f"{'closed form':14s} {'':9s} {'':9s} {1e3 * t:9.2f}   (CrankSlider.kinematics, "
          f"to the jerk, for scale)")


if __name__ == "__main__":
    main()
