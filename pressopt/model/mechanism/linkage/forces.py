"""Inverse dynamics of a linkage: the Newton–Euler multipliers (the driving torque, the
joint reactions), applied forces, springs, the process load, and Coulomb friction solved
consistently with the reactions."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ....errors import ConvergenceError, ModelError
from .closure import ReducedSolver, kernel_array
from .parts import BodyTorque, PointForce, Spring, as_point
from .results import Configuration, LinkageDynamics

if TYPE_CHECKING:
    from .mechanism import Mechanism

FRICTION_TOL = 1e-13  # relative change of the multipliers that ends the friction iteration
FRICTION_MAX_ITER = 200


# ----- the mechanism ---------------------------------------------------------------------
_OWN = object()  # "the mechanism's own process load"


def load_function(load):
    """The process load as a function ``force(h)`` of the height above BDC [N]: ``load``
    itself if callable, its ``.force`` if it has one, None for no load; else a ModelError."""
    if load is None:
        return None
    if hasattr(load, "force"):
        return load.force
    if callable(load):
        return load
    raise ModelError(f"process load must be a callable force(h) or have .force(h), got {load!r}")


class LinkageForces:
    """The inverse dynamics of a :class:`~.mechanism.Mechanism` (a base of it): multipliers,
    applied forces and Coulomb friction."""

    # ----- inverse dynamics -------------------------------------------------------------------
    def inverse_dynamics(
        self,
        theta,
        omega,
        psi_ddot=0.0,
        friction: bool = True,
        _seed: Mechanism | None = None,
        process=_OWN,
    ) -> LinkageDynamics:
        """Driving torque, joint reactions and powers at crank angles ``theta`` from TDC.

        Parameters
        ----------
        theta : array_like, shape (n,)
            Crank angle from TDC [rad].
        omega : float
            Crank speed ``psi_dot`` [rad/s] (for a speed varying along the angles use
            :meth:`dynamics`).
        psi_ddot : float or array_like (n,)
            Crank angular acceleration [rad/s^2] (0: constant speed); the forces
            include it, the returned ``kinematics`` (``v``, ``a``) are those at
            constant speed.
        friction : bool
            Include the Coulomb friction of the joints.
        process : callable, object with ``.force(h)`` or None, optional
            The process load of this evaluation instead of the mechanism's own (one
            linkage serving several die stations with their own loads).

        Returns
        -------
        LinkageDynamics

        Raises
        ------
        ConvergenceError
            The friction iteration does not converge (friction too large).
        """
        kin = self.kinematics(theta, omega=omega, order=2, _seed=_seed)
        dyn = self._dynamics(
            kin.config,
            omega,
            psi_ddot,
            friction,
            kin.dead.y_bdc,
            process=self._process if process is _OWN else load_function(process),
        )
        dyn.theta = kin.theta
        dyn.kinematics = kin
        return dyn

    def dynamics(
        self, psi, psi_dot, psi_ddot=0.0, friction: bool = True, process=_OWN
    ) -> LinkageDynamics:
        """Inverse dynamics at a general motion state ``(psi, psi_dot, psi_ddot)``.

        ``psi`` from the upward vertical [rad], shape (n,); ``psi_dot`` [rad/s] and
        ``psi_ddot`` [rad/s^2] broadcast against it. See :meth:`inverse_dynamics`.
        """
        c = self.configuration(psi, order=2)
        dyn = self._dynamics(
            c,
            psi_dot,
            psi_ddot,
            friction,
            self.dead_centres().y_bdc,
            process=self._process if process is _OWN else load_function(process),
        )
        dyn.theta = c.psi - self.psi_tdc
        return dyn

    def _dynamics(
        self, c: Configuration, psi_dot, psi_ddot, friction, y_bdc, process=_OWN
    ) -> LinkageDynamics:
        process = self._process if process is _OWN else process
        N = c.psi.shape[0]
        if not self.loads and self._karg(np.result_type(self._gloc, float)) is not None:
            return self._dynamics_compiled(c, psi_dot, psi_ddot, friction, y_bdc, process)
        nb = len(self.bodies)
        wd = np.broadcast_to(np.asarray(psi_dot), (N,))[:, None, None]
        wdd = np.broadcast_to(np.asarray(psi_ddot), (N,))[:, None, None]
        qd = c.q1 * wd
        qdd = c.q2 * wd * wd + c.q1 * wdd
        dt = np.result_type(c.q, qdd, self._mass)
        g = self.gravity
        # applied generalised forces on all bodies (ground included at index 0)
        Q = np.zeros((N, nb + 1, 3), dtype=dt)
        Q[:, :, 1] -= self._mass[:, 0] * g
        qf = self._full(c.q)
        vf = self._full(qd)
        pe = np.sum(self._mass[1:, 0] * g * c.q[:, :, 1], axis=-1)
        pe_rate = np.sum(self._mass[1:, 0] * g * qd[:, :, 1], axis=-1)
        ke = 0.5 * np.sum(self._mdiag * (qd * qd).reshape(N, -1), axis=-1)
        ke_rate = np.sum(self._mdiag * (qd * qdd).reshape(N, -1), axis=-1)

        def at_point(body, at):
            b = self._index[body]
            loc = np.asarray(as_point(at)) - self._origin[b]
            cs, sn = np.cos(qf[:, b, 2]), np.sin(qf[:, b, 2])
            rx, ry = cs * loc[0] - sn * loc[1], sn * loc[0] + cs * loc[1]
            om = vf[:, b, 2]
            return (
                b,
                rx,
                ry,
                qf[:, b, 0] + rx,
                qf[:, b, 1] + ry,
                vf[:, b, 0] - om * ry,
                vf[:, b, 1] + om * rx,
            )

        def add_force(b, rx, ry, fx, fy):
            Q[:, b, 0] += fx
            Q[:, b, 1] += fy
            Q[:, b, 2] += rx * fy - ry * fx

        for ld in self.loads:
            if isinstance(ld, PointForce):
                b, rx, ry, wx, wy, vx, vy = at_point(ld.body, ld.at)
                fx, fy = ld.force
                add_force(b, rx, ry, fx + 0 * rx, fy + 0 * rx)
                pe = pe - (fx * wx + fy * wy)
                pe_rate = pe_rate - (fx * vx + fy * vy)
            elif isinstance(ld, BodyTorque):
                b = self._index[ld.body]
                Q[:, b, 2] += ld.torque
                pe = pe - ld.torque * qf[:, b, 2]
                pe_rate = pe_rate - ld.torque * vf[:, b, 2]
            elif isinstance(ld, Spring):
                ba, rxa, rya, wxa, wya, vxa, vya = at_point(ld.a, ld.at_a)
                bb, rxb, ryb, wxb, wyb, vxb, vyb = at_point(ld.b, ld.at_b)
                ux, uy = wxb - wxa, wyb - wya
                length = np.sqrt(ux * ux + uy * uy)
                ten = ld.stiffness * (length - ld.free_length)
                ex, ey = ux / length, uy / length
                add_force(ba, rxa, rya, ten * ex, ten * ey)
                add_force(bb, rxb, ryb, -ten * ex, -ten * ey)
                pe = pe + 0.5 * ld.stiffness * (length - ld.free_length) ** 2
                pe_rate = pe_rate + ten * (ex * (vxb - vxa) + ey * (vyb - vya))
            else:
                raise ModelError(f"unknown load {ld!r}")
        # process load on the slide point, +y while the slide moves down
        bsl, rxs, rys, _, ys, _, vys = at_point(*self.slide)
        if process is None:
            Fp = np.zeros(N, dtype=dt)
        else:
            h = ys - y_bdc
            Fp = np.where(np.real(c.point(*self.slide)[1][1]) < 0, np.asarray(process(h)), 0.0)
            if np.iscomplexobj(Fp) and not np.iscomplexobj(Q):  # a complex step in the load
                Q = Q.astype(complex)
            add_force(bsl, rxs, rys, 0 * Fp, Fp)
        rhs0 = Q[:, 1:, :].reshape(N, -1) - self._mdiag * qdd.reshape(N, -1)
        iterations = 0
        use_f = friction and self._friction
        nr, npr = self._nr, self._np
        dk = np.result_type(c.jac, rhs0, self._gloc, self._mu_r, self._mu_p)
        ka = self._karg(dk)
        if ka is not None:  # the compiled kernel: multipliers and friction per angle
            lam, fm, ff, fpow, iterations = self._multipliers(c, Q, wd, wdd, use_f, dk, ka)
        else:
            lin = c._lin if getattr(c, "_lin", None) is not None else ReducedSolver(self, c.jac)
            lam = lin.solve_t(rhs0, reuse=use_f)
            if use_f:
                lam, iterations, geo = self._friction_solve(c, qf, vf, rhs0, lam, lin)
        Rx, Ry = lam[:, 0 : 2 * nr : 2], lam[:, 1 : 2 * nr : 2]
        h1, h2 = lam[:, 2 * nr : 2 * nr + 2 * npr : 2], lam[:, 2 * nr + 1 : 2 * nr + 2 * npr : 2]
        torque = lam[:, -1]
        if use_f and ka is None:
            fm, ff, fpow = self._friction_terms(geo, Rx, Ry, -h1)
        elif not use_f:
            fm, ff, fpow = np.zeros((N, nr)), np.zeros((N, npr)), np.zeros(N)
        wdn = wd[:, 0, 0]
        power = torque * wdn
        process_power = -Fp * vys
        j_eff = np.sum(self._mdiag * (c.q1 * c.q1).reshape(N, -1), axis=-1)
        j_eff_d = 2 * np.sum(self._mdiag * (c.q1 * c.q2).reshape(N, -1), axis=-1)
        return LinkageDynamics(
            theta=c.psi,
            psi=c.psi,
            psi_dot=np.broadcast_to(wdn, (N,)),
            psi_ddot=np.broadcast_to(wdd[:, 0, 0], (N,)),
            torque=torque,
            reactions={n: np.stack([Rx[:, k], Ry[:, k]]) for k, n in enumerate(self.rev_names)},
            guide_normal={n: -h1[:, k] for k, n in enumerate(self.pri_names)},
            guide_moment={n: -h2[:, k] for k, n in enumerate(self.pri_names)},
            guide_friction={n: ff[:, k] for k, n in enumerate(self.pri_names)},
            friction_moment={n: -fm[:, k] for k, n in enumerate(self.rev_names)},
            process_force=Fp,
            power=power,
            process_power=process_power,
            friction_power=fpow,
            kinetic_energy=ke,
            potential_energy=pe,
            energy_rate=ke_rate + pe_rate,
            effective_inertia=j_eff,
            effective_inertia_d=j_eff_d,
            multipliers=lam,
            kinematics=None,
            iterations=iterations,
        )

    def _dynamics_compiled(self, c, psi_dot, psi_ddot, friction, y_bdc, process):
        """:meth:`_dynamics` by :func:`.compiled.dynamics` (gravity and the process load; a
        mechanism with other loads takes the numpy path)."""
        from .compiled import dynamics

        N = c.psi.shape[0]
        nr, npr = self._nr, self._np
        use_f = friction and self._friction
        wd = np.broadcast_to(np.asarray(psi_dot), (N,))
        wdd = np.broadcast_to(np.asarray(psi_ddot), (N,))
        slide = c.point(*self.slide)
        if process is None:
            Fp = np.zeros(N, dtype=np.result_type(c.q, c.q1, c.q2, wd, wdd, self._mass))
        else:  # +y while the slide moves down
            Fp = np.where(np.real(slide[1][1]) < 0, np.asarray(process(slide[0][1] - y_bdc)), 0.0)
        dt = np.result_type(c.jac, c.q1, c.q2, wd, wdd, Fp, self._mass, self._mu_r, self._mu_p)
        (_, gidx, gloc, ra, rb, pa, pb, _, _, _, *red) = self._karg(dt)
        bsl = self._index[self.slide[0]]
        ls = np.asarray(self.slide[1]) - self._origin[bsl]

        def a(v):  # contiguous and writable: one compiled version per number type
            return kernel_array(v, dt)

        lam, fm, ff, fpow, its, status, change, en = dynamics(
            a(c.jac), a(c.q), a(c.q1), a(c.q2), a(wd), a(wdd), a(Fp),
            np.zeros((N, len(self.bodies) + 1, 3), dtype=dt), a(self._mass), float(self.gravity),
            bsl, a(ls), gidx, gloc, ra, rb, pa, pb, nr, npr, *red,
            a(self._mu_r), a(self._mu_p), bool(use_f), FRICTION_TOL, FRICTION_MAX_ITER,
        )  # fmt: skip
        self._friction_failed(c, status, change, its)
        if not use_f:
            fm, ff, fpow = np.zeros((N, nr)), np.zeros((N, npr)), np.zeros(N)
        torque = lam[:, -1]
        h1, h2 = lam[:, 2 * nr : 2 * nr + 2 * npr : 2], lam[:, 2 * nr + 1 : 2 * nr + 2 * npr : 2]
        return LinkageDynamics(
            theta=c.psi,
            psi=c.psi,
            psi_dot=wd,
            psi_ddot=wdd,
            torque=torque,
            reactions={n: lam[:, 2 * k : 2 * k + 2].T for k, n in enumerate(self.rev_names)},
            guide_normal={n: -h1[:, k] for k, n in enumerate(self.pri_names)},
            guide_moment={n: -h2[:, k] for k, n in enumerate(self.pri_names)},
            guide_friction={n: ff[:, k] for k, n in enumerate(self.pri_names)},
            friction_moment={n: -fm[:, k] for k, n in enumerate(self.rev_names)},
            process_force=Fp,
            power=torque * wd,
            process_power=-Fp * en[6],
            friction_power=fpow,
            kinetic_energy=en[0],
            potential_energy=en[2],
            energy_rate=en[1] + en[3],
            effective_inertia=en[4],
            effective_inertia_d=en[5],
            multipliers=lam,
            kinematics=None,
            iterations=int(its.max(initial=0)) if use_f else 0,
        )

    def _friction_failed(self, c, status, change, its) -> None:
        """Raise if the friction iteration of the compiled kernel did not converge."""
        if np.any(status != 0):
            i = int(np.nanargmax(np.where(status != 0, change, -1.0)))
            raise ConvergenceError(
                f"mechanism {self.name!r}: the friction iteration did not converge in "
                f"{its[i]} steps (relative change {change[i]:.3g} at psi = "
                f"{np.degrees(np.real(c.psi[i])):.6g} deg); mu x pin radius is too large for "
                f"the link lengths"
            )

    def _multipliers(self, c, Q, wd, wdd, use_f, dt, ka):
        """Multipliers and friction terms (moments on the pins' ``a`` bodies, guide forces,
        power) and the friction iterations under the applied forces ``Q`` (N, n_bodies +
        1, 3), by :func:`pressopt.model.mechanism.linkage.compiled.dynamics` (per angle what
        :meth:`_friction_solve` does for all at once)."""
        from .compiled import dynamics

        (_, gidx, gloc, ra, rb, pa, pb, _, nr, npr, *red) = ka
        N = Q.shape[0]

        def a(v):  # contiguous and writable: one compiled version per number type
            return kernel_array(v, dt)

        lam, fm, ff, fpow, its, status, change, _ = dynamics(
            a(c.jac), a(c.q), a(c.q1), a(c.q2), a(np.broadcast_to(wd[:, 0, 0], (N,))),
            a(np.broadcast_to(wdd[:, 0, 0], (N,))), np.zeros(N, dtype=dt), a(Q),
            a(self._mass), 0.0, self._ic, np.zeros(2, dtype=dt), gidx, gloc, ra, rb, pa, pb,
            nr, npr, *red, a(self._mu_r), a(self._mu_p), bool(use_f), FRICTION_TOL,
            FRICTION_MAX_ITER,
        )  # fmt: skip
        self._friction_failed(c, status, change, its)
        return lam, fm, ff, fpow, int(its.max(initial=0))

    def _friction_geometry(self, qf, vf):
        """What the friction forces depend on besides the reactions (fixed per pose)."""
        w = vf[..., 2]
        rel = w[:, self._ra] - w[:, self._rb]
        g = self._geom(qf)
        pa, pb = self._pa, self._pb
        pxb, pyb = g["pb"][:2]
        nx, ny = g["n"][:2]
        ux, uy = -ny, nx  # u = E n
        wbx = qf[:, pb, 0] + pxb
        wby = qf[:, pb, 1] + pyb
        vbx = vf[:, pb, 0] - w[:, pb] * pyb
        vby = vf[:, pb, 1] + w[:, pb] * pxb
        vax = vf[:, pa, 0] - w[:, pa] * (wby - qf[:, pa, 1])
        vay = vf[:, pa, 1] + w[:, pa] * (wbx - qf[:, pa, 0])
        vrel = ux * (vbx - vax) + uy * (vby - vay)
        return rel, vrel, (ux, uy, wbx, wby, pxb, pyb)

    def _friction_terms(self, geo, Rx, Ry, Nn):
        """Friction moments on ``a`` (revolute), forces on the slider along ``u``, power."""
        rel, vrel, _ = geo
        mag = np.sqrt(Rx * Rx + Ry * Ry)
        nmag = np.sqrt(Nn * Nn)
        m_a = -self._mu_r * mag * np.sign(np.real(rel))
        f_b = -self._mu_p * nmag * np.sign(np.real(vrel))
        power = np.sum(self._mu_r * mag * np.sqrt(rel * rel), axis=-1) + np.sum(
            self._mu_p * nmag * np.sqrt(vrel * vrel), axis=-1
        )
        return m_a, f_b, power

    def _friction_solve(self, c, qf, vf, rhs0, lam, lin):
        """Friction consistent with the reactions it changes: fixed-point iteration.

        The friction forces are linear in the reaction magnitudes ``|R_k|``, ``|N_k|``
        at a given pose: ``Q_f = C |R|`` (``C`` from the signs of the relative motions
        and the geometry). With ``K = J^-T C``, ``lambda = lambda_0 + K |R(lambda)|``,
        iterated over all angles at once (the map contracts by about ``mu rho / l``).
        """
        N = qf.shape[0]
        nb = len(self.bodies)
        nr, npr = self._nr, self._np
        geo = self._friction_geometry(qf, vf)
        rel, vrel, (ux, uy, wbx, wby, pxb, pyb) = geo
        dt = np.result_type(qf, vf, lam)
        C = np.zeros((N, nb + 1, 3, nr + npr), dtype=dt)
        for k in range(nr):
            s = self._mu_r[k] * np.sign(np.real(rel[:, k]))
            C[:, self._ra[k], 2, k] -= s
            C[:, self._rb[k], 2, k] += s
        for k in range(npr):
            a, b = self._pa[k], self._pb[k]
            s = -self._mu_p[k] * np.sign(np.real(vrel[:, k]))
            fx, fy = s * ux[:, k], s * uy[:, k]
            C[:, b, 0, nr + k] += fx
            C[:, b, 1, nr + k] += fy
            C[:, b, 2, nr + k] += pxb[:, k] * fy - pyb[:, k] * fx
            C[:, a, 0, nr + k] -= fx
            C[:, a, 1, nr + k] -= fy
            C[:, a, 2, nr + k] -= (wbx[:, k] - qf[:, a, 0]) * fy - (wby[:, k] - qf[:, a, 1]) * fx
        C = C[:, 1:].reshape(N, -1, nr + npr)
        K = lin.solve_t(C, reuse=True)  # (N, m, nr + npr)
        lam0 = lam

        def mags(lam):
            Rx, Ry = lam[:, 0 : 2 * nr : 2], lam[:, 1 : 2 * nr : 2]
            Nn = lam[:, 2 * nr : 2 * nr + 2 * npr : 2]
            return np.concatenate([np.sqrt(Rx * Rx + Ry * Ry), np.sqrt(Nn * Nn)], axis=-1)

        def delta(a, b):
            return np.max(np.abs(a - b), axis=-1)

        scale = np.max(np.abs(np.real(lam)), axis=-1) + 1e-300
        scale_im = np.max(np.abs(np.imag(lam)), axis=-1) + 1e-300
        for it in range(1, FRICTION_MAX_ITER + 1):
            new = lam0 + (K @ mags(lam)[..., None])[..., 0]
            ch = delta(np.real(new), np.real(lam))
            ch_im = delta(np.imag(new), np.imag(lam)) if np.iscomplexobj(new) else 0 * ch
            lam = new
            if not np.all(ch <= 1e6 * scale):  # diverging (the map does not contract)
                break
            if np.all(ch <= FRICTION_TOL * scale) and np.all(ch_im <= FRICTION_TOL * scale_im):
                return lam, it, geo
        i = int(np.nanargmax(ch / scale))
        raise ConvergenceError(
            f"mechanism {self.name!r}: the friction iteration did not converge in "
            f"{it} steps (relative change {ch[i] / scale[i]:.3g} at psi = "
            f"{np.degrees(np.real(c.psi[i])):.6g} deg); mu x pin radius is too large for the "
            f"link lengths"
        )
