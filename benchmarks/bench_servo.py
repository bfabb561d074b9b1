"""Servo profile: the SCP profile (32 parameters) against direct collocation on a fine grid.

    PYTHONPATH=. python benchmarks/bench_servo.py [--nodes 7200] [--study studies/servo.toml]

The collocation benchmark solves the same problem as :class:`pressopt.design.servo_problem.
ProfileProblem` with no profile form at all: the unknowns are the squared crank speeds
``u_j = theta_dot^2`` at ``N`` even crank angles over the cycle (0.05 deg at N = 7200:
about 0.03 ms of the 240 ms cycle), the acceleration is the central difference
``theta_ddot_j = (u_{j+1} - u_{j-1}) / (4 d theta)``, the cycle time the periodic
rectangle sum ``sum d theta / sqrt(u_j)``, and the motor torque at each node comes from
the same inverse dynamics (``Press.response`` and ``ServoMotor.torque``). It is solved
by sequential linear programming (peak torque: ``min z, -z <= tau_j <= z``; scipy's
HiGHS, a trust region on ``u``) and sequential linear least squares (RMS torque:
``scipy.optimize.lsq_linear``), the partial derivatives of the torque in speed and
acceleration by the complex step. Nothing of the spline, the feedforward basis, the
Gauss quadrature or the SCP solver is used, so it bounds (to its discretisation) what
any profile can reach.

Printed: peak and RMS motor torque of constant speed, of the SCP profile and of the
collocation solution, the SCP's excess over the collocation bound (the bar: within 5 %),
and the wall times.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog, lsq_linear

from pressopt.app.servo_run import prepare, solve_job
from pressopt.study import load_study

H = 1e-30


def _torque_parts(press, motor, theta, u, du):
    """Motor torque at the nodes and its partials in u_j (own node) and in theta_ddot."""
    wd = np.sqrt(u)
    acc = du
    resp = press.response(theta, wd, acc)
    tau = np.real(motor.torque(resp.torque, wd, acc))
    r1 = press.response(theta, wd + 1j * H, acc)
    d_speed = np.imag(motor.torque(r1.torque, wd + 1j * H, acc)) / H
    r2 = press.response(theta, wd, acc + 1j * H)
    d_acc = np.imag(motor.torque(r2.torque, wd, acc + 1j * H)) / H
    return tau, d_speed / (2 * wd), d_acc


class Collocation:
    """The discretised profile problem (see the module doc)."""

    def __init__(self, press, motor, cycle_time, n):
        self.press, self.motor, self.Tc, self.n = press, motor, cycle_time, n
        self.theta = 2 * np.pi * np.arange(n) / n
        self.dth = 2 * np.pi / n
        e = np.ones(n)
        # D: (u_{j+1} - u_{j-1}) / (4 d theta), periodic
        self.D = sp.diags([e[:-1], -e[:-1]], [1, -1], shape=(n, n), format="lil")
        self.D[0, n - 1] = -1.0
        self.D[n - 1, 0] = 1.0
        self.D = self.D.tocsr() / (4 * self.dth)

    def acc(self, u):
        return self.D @ u

    def cycle_time(self, u):
        return float(np.sum(self.dth / np.sqrt(u)))

    def torque(self, u):
        return _torque_parts(self.press, self.motor, self.theta, u, self.acc(u))

    def jac(self, u):
        tau, a, b = self.torque(u)
        return tau, sp.diags(a) + sp.diags(b) @ self.D

    def peak(self, u0, iters=80, radius=None):
        """Sequential LP on max |tau_j| with the cycle time held (an l1 penalty merit)."""
        u = u0.copy()
        rho = 0.05 * float(np.mean(u)) if radius is None else radius
        n = self.n
        mu = 10.0 * float(np.max(np.abs(self.torque(u)[0])))

        def merit(uu):
            if np.min(uu) <= 0:
                return np.inf
            return (
                np.max(np.abs(self.torque(uu)[0]))
                + mu * abs(self.cycle_time(uu) - self.Tc) / self.Tc
            )

        phi = merit(u)
        for _ in range(iters):
            tau, J = self.jac(u)
            g = -0.5 * self.dth * u**-1.5  # d Tc / d u
            # variables: du (n), z, s (the cycle-time slack, |.| as s >= +-)
            c = np.concatenate([np.zeros(n), [1.0, mu / self.Tc]])
            ones = sp.csr_matrix(np.ones((n, 1)))
            zero = sp.csr_matrix((n, 1))
            A = sp.vstack(
                [
                    sp.hstack([J, -ones, zero]),
                    sp.hstack([-J, -ones, zero]),
                    sp.csr_matrix(np.concatenate([g, [0.0, -1.0]])[None, :]),
                    sp.csr_matrix(np.concatenate([-g, [0.0, -1.0]])[None, :]),
                ]
            )
            err = self.cycle_time(u) - self.Tc
            b = np.concatenate([-tau, tau, [-err], [err]])
            lo = np.maximum(-rho, 0.05 * np.min(u) - u)
            bounds = [(float(a_), float(rho)) for a_ in lo] + [(0, None), (0, None)]
            lp = linprog(c, A_ub=A.tocsr(), b_ub=b, bounds=bounds, method="highs")
            if lp.status != 0:
                rho *= 0.5
                continue
            un = u + lp.x[:n]
            pred = phi - lp.fun
            phn = merit(un)
            if phn < phi:
                ratio = (phi - phn) / max(pred, 1e-300)
                u, phi = un, phn
                if ratio > 0.75:
                    rho *= 2.0
                elif ratio < 0.25:
                    rho *= 0.5
            else:
                rho *= 0.5
            if rho < 1e-9 * float(np.mean(u)):
                break
        return u

    def rms(self, u0, iters=40, radius=None):
        """Sequential linear least squares on the time-weighted RMS torque."""
        u = u0.copy()
        rho = 0.05 * float(np.mean(u)) if radius is None else radius

        def value(uu):
            tau = self.torque(uu)[0]
            w = self.dth / np.sqrt(uu)
            return float(np.sqrt(np.sum(w * tau**2) / np.sum(w)))

        best = value(u)
        for _ in range(iters):
            tau, J = self.jac(u)
            w = np.sqrt(self.dth / np.sqrt(u) / self.Tc)
            g = -0.5 * self.dth * u**-1.5
            big = 1e3 * float(np.max(np.abs(tau))) / self.Tc
            A = sp.vstack([sp.diags(w) @ J, sp.csr_matrix(big * g[None, :])]).tocsr()
            b = np.concatenate([-w * tau, [-big * (self.cycle_time(u) - self.Tc)]])
            lo = np.maximum(-rho, 0.05 * np.min(u) - u)
            ls = lsq_linear(A, b, bounds=(lo, np.full(self.n, rho)), lsmr_tol="auto", max_iter=200)
            un = u + ls.x
            if (
                np.min(un) > 0
                and value(un) < best
                and abs(self.cycle_time(un) - self.Tc)
                < 1e-6 * self.Tc + abs(self.cycle_time(u) - self.Tc)
            ):
                u, best = un, value(un)
                rho *= 1.5
            else:
                rho *= 0.5
            if rho < 1e-9 * float(np.mean(u)):
                break
        return u

    def measures(self, u):
        tau = self.torque(u)[0]
        w = self.dth / np.sqrt(u)
        return {
            "peak_torque": float(np.max(np.abs(tau))),
            "rms_torque": float(np.sqrt(np.sum(w * tau**2) / np.sum(w))),
            "cycle_time": self.cycle_time(u),
        }


def main() -> None:
    from dataclasses import replace

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", default="studies/servo.toml")
    ap.add_argument("--nodes", type=int, default=7200)
    args = ap.parse_args()
    study = load_study(args.study)
    for objective in ("peak_torque", "rms_torque"):
        study.servo = replace(study.servo, objective=objective, limits=())
        job = prepare(study)
        t0 = time.perf_counter()
        res = solve_job(job)
        t_scp = time.perf_counter() - t0
        prob = job.problem
        col = Collocation(prob.press, prob.motor, prob.cycle_time, args.nodes)
        solve = col.peak if objective == "peak_torque" else col.rms
        # two starts: constant speed (independent of the SCP) and the SCP optimum sampled
        starts = {
            "constant speed": np.full(args.nodes, (2 * np.pi / prob.cycle_time) ** 2),
            "SCP profile": prob.profile.motion(col.theta, res.values)[0] ** 2,
        }
        best = None
        for label, u0 in starts.items():
            t0 = time.perf_counter()
            m = col.measures(solve(u0))
            dt = time.perf_counter() - t0
            print(
                f"  collocation from {label}: {objective} {m[objective]:.5g} N m "
                f"({dt:.1f} s, cycle time {m['cycle_time']:.6g} s)"
            )
            if best is None or m[objective] < best[objective]:
                best = m
        ms, mc = res.measures, res.constant
        print(
            f"{objective}: constant speed {mc[objective]:.5g} N m; SCP {ms[objective]:.5g} "
            f"N m ({prob.n} parameters, {t_scp:.1f} s); collocation {best[objective]:.5g} "
            f"N m (N = {args.nodes}); SCP excess "
            f"{100 * (ms[objective] / best[objective] - 1):+.2f} %; "
            f"net work / (2 pi i) {ms['torque_bound']:.5g} N m"
        )


if __name__ == "__main__":
    main()
