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

Then the link drives as press models (:class:`~pressopt.model.linkage_press.LinkagePress`):
the cycle energies (Gauss panels split at every kink) and their exact gradient, beside
the closed-form :class:`~pressopt.model.press.Press`; and a knuckle-joint design problem
solved by the SCP solver and by scipy's SLSQP from the same start (wall time, model
evaluations, optimum).
"""

from __future__ import annotations

import time

import numpy as np

from pressopt.model.mechanism.crank_slider import CrankSlider
from pressopt.model.mechanism.templates import crank_slider, knuckle_joint, six_bar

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
    print(
        f"{'drive':14s} {'cold':>9s} {'cycle':>9s} {'+jerk':>9s} {'dyn':>9s} "
        f"{'dyn+fric':>9s} {'warm':>9s} {'sens':>9s}   [ms, 360 angles, best of 20]"
    )
    for name, make in [
        ("crank-slider", crank_slider),
        ("knuckle-joint", knuckle_joint),
        ("six-bar", six_bar),
    ]:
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

        t = [
            best_of(cold),
            best_of(lambda m=m: m.kinematics(fresh(), OMEGA, order=2)),
            best_of(lambda m=m: m.kinematics(fresh(), OMEGA, order=3)),
            best_of(lambda m=m: m.inverse_dynamics(fresh(), OMEGA)),
            best_of(lambda mf=mf: mf.inverse_dynamics(fresh(), OMEGA)),
            best_of(warm),
            best_of(lambda d=d: d.sensitivities(THETA, OMEGA), repeat=3),
        ]
        print(f"{name:14s} " + " ".join(f"{1e3 * x:9.2f}" for x in t))
    cs = CrankSlider(0.05, 0.2, 0.006)
    t = best_of(lambda: cs.kinematics(THETA, OMEGA))
    print(
        f"{'closed form':14s} {'':9s} {'':9s} {1e3 * t:9.2f}   (CrankSlider.kinematics, "
        f"to the jerk, for scale)"
    )


def press_models() -> None:
    from pressopt.model.derivatives import design_jacobian
    from pressopt.model.dynamics import Friction, Masses
    from pressopt.model.linkage_press import LinkagePress
    from pressopt.model.loads import BlankingLoad
    from pressopt.model.press import Press, Station

    load = BlankingLoad(peak_force=20e3, thickness=0.002, contact_height=0.004)
    st = (Station(load, 0), Station(load, 1))
    fr = dict(pin_friction=(0.04, 0.02), guide_mu=0.08)
    print("\ncycle energies of a two-station press with friction [ms, best of 5]")
    print(f"{'model':28s} {'energy':>9s} {'gradient':>9s}  (complex step, all variables)")
    closed = Press(
        r=0.05,
        l=0.2,
        e=0.006,
        omega=OMEGA,
        phi=0.3,
        stations=st,
        masses=Masses(crank=3.0, rod=8.0, slide=50.0, flywheel=2.0),
        friction=Friction(
            crank_pin=0.04, wrist_pin=0.04, guide=0.08, crank_pin_radius=0.02, wrist_pin_radius=0.02
        ),
    )
    models = [("Press (closed form)", closed, ["r", "l", "e", "omega", "phi"])]
    for name, make in [
        ("crank_slider", crank_slider),
        ("knuckle_joint", knuckle_joint),
        ("six_bar", six_bar),
    ]:
        p = LinkagePress(make(**fr), omega=OMEGA, phi=0.3, stations=st, flywheel=2.0)
        models.append((f"LinkagePress {name}", p, list(p.design_variables)))
    for name, p, names in models:
        p.energy()
        te = best_of(lambda p=p: p.energy(), repeat=5)
        tg = best_of(
            lambda p=p, names=names: design_jacobian(p, lambda q: q.energy().input_work, names),
            repeat=2,
        )
        print(f"{name:28s} {1e3 * te:9.1f} {1e3 * tg:9.1f}  ({len(names)} variables)")


def knuckle_problem() -> None:
    from scipy.optimize import minimize

    from pressopt.design.problem import ConstraintSpec, DesignProblem, DesignSpace, Variable
    from pressopt.model.linkage_press import LinkagePress
    from pressopt.model.loads import BlankingLoad
    from pressopt.model.press import Station
    from pressopt.scp import solve

    drive = knuckle_joint(pin_friction=(0.03, 0.02), guide_mu=0.05)
    press = LinkagePress(
        drive,
        omega=60 * np.pi / 30,
        stations=(
            Station(BlankingLoad(peak_force=250e3, thickness=0.003, contact_height=0.006), 0),
        ),
        flywheel=6.0,
    )
    free = ("r", "a", "b", "y_g")
    vs = [
        Variable(n, 0.9 * x, 1.1 * x, display_unit="mm", fixed=n not in free)
        for n, x in zip(drive.names, drive.x, strict=True)
    ]
    prob = DesignProblem(
        press,
        DesignSpace(vs),
        constraints=[
            ConstraintSpec("stroke_tolerance", 0.02),
            ConstraintSpec("pressure_angle_max", np.radians(30)),
        ],
        window=(np.radians(60), np.radians(120)),
    )
    x0 = prob.space.vector(press)
    print("\nknuckle-joint press, 4 variables, 3 objectives, stroke and pressure-angle limits")
    t = time.perf_counter()
    res = solve(prob.to_scp(), x0, max_iter=100)
    t_scp = time.perf_counter() - t
    calls = {"n": 0}
    kw = prob.to_scipy()
    fun = kw.pop("fun")

    def counted(x):
        calls["n"] += 1
        return fun(x)

    t = time.perf_counter()
    ref = minimize(counted, x0, method="SLSQP", options={"ftol": 1e-10, "maxiter": 200}, **kw)
    t_sl = time.perf_counter() - t
    print(
        f"SCP   {t_scp:7.1f} s  {res.nit:3d} iterations {res.nfev:4d} model evaluations  "
        f"f* = {res.fun:.8f}  {res.message}"
    )
    print(
        f"SLSQP {t_sl:7.1f} s  {ref.nit:3d} iterations {calls['n']:4d} objective calls   "
        f"f* = {ref.fun:.8f}  {ref.message}"
    )
    print(
        f"SCP / SLSQP wall time {t_scp / t_sl:.2f}; |x_scp - x_slsqp| / |x| = "
        f"{np.linalg.norm(res.x - ref.x) / np.linalg.norm(ref.x):.1e}"
    )


if __name__ == "__main__":
    main()
    press_models()
    knuckle_problem()
