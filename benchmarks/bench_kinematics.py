"""Kinematics of 10,000 designs x 360 angles against the memory-bound floor.

    python benchmarks/bench_kinematics.py

The floor is a plain numpy pass that writes the same output (four float64
arrays of 10,000 x 360) with one broadcast multiply each: no model can be
faster than writing its result. Reported: ns per (design, angle) point and the
ratio to that floor, for the blocked in-place path (`CrankSlider.motion`) and
the general path (`CrankSlider.kinematics`, which also returns rod angles and
pin positions and accepts complex steps).
"""

from __future__ import annotations

import time

import numpy as np

from pressopt.model.mechanism import CrankSlider

N_DESIGNS, N_ANGLES, REPEAT = 10_000, 360, 7


def best(f, repeat=REPEAT):
    f()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    rng = np.random.default_rng(0)
    r = rng.uniform(0.03, 0.06, N_DESIGNS)
    l = rng.uniform(0.2, 0.3, N_DESIGNS)
    e = rng.uniform(-0.01, 0.01, N_DESIGNS)
    om = rng.uniform(10, 30, N_DESIGNS)
    th = np.linspace(0, 2 * np.pi, N_ANGLES, endpoint=False)
    cs = CrankSlider(r, l, e)
    out = np.empty((4, N_DESIGNS, N_ANGLES))

    def floor():
        for i in range(4):
            np.multiply(r[:, None], th, out=out[i])

    def fast():
        cs.motion(th, om, out=out)

    def general():
        k = cs.kinematics(th, om)
        return k.s, k.v, k.a, k.j

    points = N_DESIGNS * N_ANGLES
    t_floor = best(floor)
    rows = [("floor: write s, v, a, j", t_floor)]
    for b in (16, 32, 64, 128):
        rows.append(
            (
                f"CrankSlider.motion, block {b}",
                best(lambda b=b: cs.motion(th, om, out=out, block=b)),
            )
        )
    rows.append(("CrankSlider.kinematics (general)", best(general, 3)))
    print(f"kinematics of {N_DESIGNS} designs x {N_ANGLES} angles (s, v, a, j)")
    print(f"{'path':36s} {'ns/point':>9s} {'x floor':>8s}")
    for name, t in rows:
        print(f"{name:36s} {t / points * 1e9:9.2f} {t / t_floor:8.2f}")


if __name__ == "__main__":
    main()
