"""Loop closure: the residuals, Jacobians and gammas of the constraint equations, Newton
and continuation over the crank angle, positions at any angle, dead centres and the
kinematics over the crank angle."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ...._typing import Array
from ....errors import AssemblyError, ConvergenceError, ModelError, shown
from .parts import BranchError, ClosureError, DOFError, SingularPositionError, StrokeError
from .results import Configuration, DeadCentres, LinkageKinematics

if TYPE_CHECKING:
    from .mechanism import Mechanism

NEWTON_TOL = 1e-14  # closure residual / characteristic length that ends Newton
NEWTON_MAX_ITER = 12
STEP_MAX = math.pi / 4  # largest continuation step [rad] (45 deg)
STEP_MIN = 1e-7  # smallest continuation step before the closure is declared lost [rad]
BRANCH_JUMP = 0.1  # |q - predictor| / (length x step) above which a step is refused
SINGULAR_RATIO = 1e-6  # |det J| / prod(column norms) below which a position is singular


def _hermite_matrix(order: int) -> Array:
    """Maps ``[f(0), f'(0), ..., f^(k)(0), f(1), ..., f^(k)(1)]`` to the coefficients of
    the two-point Hermite polynomial of degree ``2k + 1`` on ``[0, 1]``."""
    n = 2 * (order + 1)
    A = np.zeros((n, n))
    for j in range(order + 1):
        for i in range(j, n):
            c = math.factorial(i) / math.factorial(i - j)
            A[j, i] = c * (1.0 if i == j else 0.0)  # at t = 0 only t^j survives
            A[order + 1 + j, i] = c  # at t = 1
    return np.linalg.inv(A)


_HERMITE7 = _hermite_matrix(3)
STRUCTURES: dict[tuple, tuple | None] = {}  # translation elimination by joint structure


def _csolve(A, b):
    """``A^-1 b`` (batched); for complex-step data (imaginary parts ~1e-30 of the real
    ones) by two real solves, exact to first order in the step:
    ``(A_r + i A_i)^-1 (b_r + i b_i) = x_r + i A_r^-1 (b_i - A_i x_r)``."""
    if not (np.iscomplexobj(A) or np.iscomplexobj(b)):
        return np.linalg.solve(A, b)
    Ar, Ai = np.real(A), np.imag(A)
    r = b.shape[-1]
    x = np.linalg.solve(Ar, np.concatenate([np.real(b), np.imag(b)], axis=-1))
    xr = x[..., :r]
    return xr + 1j * (x[..., r:] - np.linalg.solve(Ar, Ai @ xr))


def _cinv(A):
    """``A^-1`` (batched); complex-step data as in :func:`_csolve`:
    ``(A_r + i A_i)^-1 = A_r^-1 - i A_r^-1 A_i A_r^-1``."""
    if not np.iscomplexobj(A):
        return np.linalg.inv(A)
    Ari = np.linalg.inv(np.real(A))
    return Ari - 1j * (Ari @ np.imag(A) @ Ari)


def kernel_array(v, dt) -> Array:
    """``v`` as a compiled kernel takes it: of type ``dt``, contiguous and writable (a
    read-only view would be another type, compiled anew)."""
    if isinstance(v, np.ndarray) and v.dtype == dt and v.flags.c_contiguous and v.flags.writeable:
        return v
    return np.array(v, dtype=dt)


class ReducedSolver:
    """Linear solves with the constraint Jacobian ``J`` at ``N`` poses (batched).

    The translations of the bodies enter the revolute equations through a constant
    incidence block ``A_t`` (entries +-1). When ``A_t`` has full column rank (every
    body reaches the frame through pins), they are eliminated exactly with the
    constant pseudo-inverse ``A_t^+`` and the left null space ``N`` of ``A_t`` (one
    pair of rows per independent pin loop), which leaves a system ``R`` in the body
    angles alone (``n_bodies`` square instead of ``3 n_bodies``)::

        x_t = A_t^+ (b_r - A_phi x_phi)
        R x_phi = [N b_r; b_p - B_t A_t^+ b_r; b_c],
        R = [N A_phi; B_phi - B_t A_t^+ A_phi; C_phi]

    (rows: revolute ``r``, prismatic normal ``p``, angle and driver ``c``). The
    transposed system ``J^T lambda = f`` reduces to ``R^T``. ``det J = const det R``.
    """

    def __init__(self, mech: Mechanism, J):
        self.mech, self.J = mech, J
        red = mech._red
        self._RiT = None
        if red is None:
            self.R = J
            return
        rr, rp, rc, T, P, Ap, Nl = red
        self.Aphi = J[:, rr[:, None], P]
        self.Bt = J[:, rp[:, None], T]
        self.M = Ap @ self.Aphi
        self.R = np.concatenate(
            [Nl @ self.Aphi, J[:, rp[:, None], P] - self.Bt @ self.M, J[:, rc[:, None], P]], axis=1
        )

    def solve(self, b):
        """``x`` with ``J x = b``; ``b`` of shape (N, m) or (N, m, k)."""
        vec = b.ndim == 2
        if vec:
            b = b[..., None]
        red = self.mech._red
        if red is None:
            x = _csolve(self.R, b)
        else:
            rr, rp, rc, T, P, Ap, Nl = red
            br = b[:, rr]
            u = Ap @ br
            c = np.concatenate([Nl @ br, b[:, rp] - self.Bt @ u, b[:, rc]], axis=1)
            xp = _csolve(self.R, c)
            x = np.empty((b.shape[0], self.mech.n, b.shape[2]), dtype=np.result_type(xp, u))
            x[:, T] = u - self.M @ xp
            x[:, P] = xp
        return x[..., 0] if vec else x

    def solve_t(self, f, reuse: bool = False):
        """``lambda`` with ``J^T lambda = f``; ``f`` of shape (N, n) or (N, n, k).

        ``reuse`` keeps the inverse of ``R^T`` for repeated solves (the friction
        iteration).
        """
        vec = f.ndim == 2
        F = f[..., None] if vec else f
        red = self.mech._red
        if reuse and self._RiT is None:
            self._RiT = _cinv(np.swapaxes(self.R, -1, -2))
        if red is None:
            lam = self._RiT @ F if reuse else _csolve(np.swapaxes(self.R, -1, -2), F)
            return lam[..., 0] if vec else lam
        rr, rp, rc, T, P, Ap, Nl = red
        ft = F[:, T]
        rhs = F[:, P] - np.swapaxes(self.M, -1, -2) @ ft
        z = self._RiT @ rhs if reuse else _csolve(np.swapaxes(self.R, -1, -2), rhs)
        k0, k1 = Nl.shape[0], Nl.shape[0] + rp.size
        mu, lp, lc = z[:, :k0], z[:, k0:k1], z[:, k1:]
        lam = np.empty((F.shape[0], self.mech.m, F.shape[2]), dtype=z.dtype)
        lam[:, rr] = Ap.T @ (ft - np.swapaxes(self.Bt, -1, -2) @ lp) + Nl.T @ mu
        lam[:, rp] = lp
        lam[:, rc] = lc
        return lam[..., 0] if vec else lam

    def hadamard(self):
        """``|det R| / prod(column norms)`` in [0, 1] and the sign of ``det R``."""
        R = np.real(self.R)
        sgn, logdet = np.linalg.slogdet(R)
        cn = np.sum(np.log(np.sqrt(np.sum(R * R, axis=-2))), axis=-1)
        return np.exp(logdet - cn), sgn


class LoopClosure:
    """The loop closure of a :class:`~.mechanism.Mechanism` (a base of it): residuals,
    Jacobians and gammas (complex-safe), Newton and continuation, positions at any crank
    angle, dead centres and the kinematics over the crank angle."""

    # ----- residual, Jacobian, gamma (complex-safe) -------------------------------------
    def _full(self, q):
        z = np.zeros(q.shape[:-2] + (1, 3), dtype=q.dtype)
        return np.concatenate([z, q], axis=-2)

    def _geom(self, qf):
        """Rotated local vectors of the joints and the guide normals, and body positions."""
        ph = qf[..., self._gidx, 2]
        c, s = np.cos(ph), np.sin(ph)
        lx, ly = self._gloc[:, 0], self._gloc[:, 1]
        rx, ry = c * lx - s * ly, s * lx + c * ly
        x, y = qf[..., self._gidx, 0], qf[..., self._gidx, 1]
        return {k: (rx[..., v], ry[..., v], x[..., v], y[..., v]) for k, v in self._gsl.items()}

    def _phi_jac(self, q, psi, want_jac=True):
        qf = self._full(q)
        g = self._geom(qf)
        ph = qf[..., 2]
        rxa, rya, xra, yra = g["ra"]
        rxb, ryb, xrb, yrb = g["rb"]
        pb, pa = self._pb, self._pa
        ex = xra + rxa - xrb - rxb
        ey = yra + rya - yrb - ryb
        pxa, pya, xpa, ypa = g["pa"]
        pxb, pyb, xpb, ypb = g["pb"]
        nx, ny = g["n"][:2]
        dx = xpb + pxb - xpa - pxa
        dy = ypb + pyb - ypa - pya
        h1 = nx * dx + ny * dy
        h2 = ph[..., pb] - ph[..., pa]
        drv = ph[..., self._ic] + (psi - self.psi_ref)
        N = q.shape[0]
        F = np.empty((N, self.m), dtype=np.result_type(q, psi, self._ra_loc))
        nr, npr = self._nr, self._np
        F[:, 0 : 2 * nr : 2] = ex
        F[:, 1 : 2 * nr : 2] = ey
        F[:, 2 * nr : 2 * nr + 2 * npr : 2] = h1
        F[:, 2 * nr + 1 : 2 * nr + 2 * npr : 2] = h2
        F[:, -1] = drv
        if not want_jac:
            return F, None
        vals = np.concatenate(
            [
                -rya,
                rxa,
                ryb,
                -rxb,
                nx,
                ny,
                -nx * pyb + ny * pxb,
                -nx,
                -ny,
                -ny * dx + nx * dy + nx * pya - ny * pxa,
            ],
            axis=-1,
        )
        J = np.empty((N,) + self._J0.shape, dtype=F.dtype)
        J[:] = self._J0
        J[:, self._jrows, self._jcols] = vals
        return F, J[:, :, : self.n]

    def _phi(self, q, psi):
        return self._phi_jac(q, psi, want_jac=False)[0]

    def _gathered(self, qf, *rates):
        """Rotated local vectors ``(rx, ry)`` of every joint point and guide normal, the
        positions of their bodies, and the bodies' rates ``(xd, yd, wd)`` gathered in the
        same layout (see ``_gsl``)."""
        idx = self._gidx
        ph = qf[..., idx, 2]
        c, s = np.cos(ph), np.sin(ph)
        lx, ly = self._gloc[:, 0], self._gloc[:, 1]
        out = [c * lx - s * ly, s * lx + c * ly, qf[..., idx, 0], qf[..., idx, 1]]
        for r in rates:
            out += [r[..., idx, 0], r[..., idx, 1], r[..., idx, 2]]
        return out

    def _gamma(self, q, q1):
        """``gamma`` with ``Phi_q q'' = -gamma``: the velocity-product terms of ``Phi''``.

        With ``w = phi'`` of the body of a rotated vector ``p``: ``(R p)'' = phi'' E R p -
        w^2 R p``. Revolute: ``gamma = -w_a^2 p_a + w_b^2 p_b``. Prismatic ``n . d``:
        ``-w_a^2 n . d + 2 w_a (E n) . d' + n . (w_a^2 p_a - w_b^2 p_b)``.
        """
        rx, ry, x, y, xd, yd, w = self._gathered(self._full(q), self._full(q1))
        sl = self._gsl
        ra, rb, pa, pb, nn = sl["ra"], sl["rb"], sl["pa"], sl["pb"], sl["n"]
        w2 = w * w
        tx, ty = -w2 * rx, -w2 * ry
        nx, ny, wa = rx[:, nn], ry[:, nn], w[:, nn]
        dx = x[:, pb] + rx[:, pb] - x[:, pa] - rx[:, pa]
        dy = y[:, pb] + ry[:, pb] - y[:, pa] - ry[:, pa]
        d1x = xd[:, pb] - w[:, pb] * ry[:, pb] - xd[:, pa] + w[:, pa] * ry[:, pa]
        d1y = yd[:, pb] + w[:, pb] * rx[:, pb] - yd[:, pa] - w[:, pa] * rx[:, pa]
        g1 = (
            -wa * wa * (nx * dx + ny * dy)
            + 2 * wa * (-ny * d1x + nx * d1y)
            + nx * (tx[:, pb] - tx[:, pa])
            + ny * (ty[:, pb] - ty[:, pa])
        )
        return self._rows(tx[:, ra] - tx[:, rb], ty[:, ra] - ty[:, rb], g1, q, q1)

    def _gamma3(self, q, q1, q2):
        """``gamma_3`` with ``Phi_q q''' = -gamma_3``: the lower-order terms of ``Phi'''``.

        With ``w = phi'``, ``a = phi''``: ``(R p)''' = (phi''' E - 3 w a - w^3 E) R p``.
        Revolute: ``gamma_3 = (-3 w_a a_a - w_a^3 E) p_a - (-3 w_b a_b - w_b^3 E) p_b``.
        Prismatic ``n . d``: ``n''' . d + 3 n'' . d' + 3 n' . d'' + n . d'''`` without
        the ``q'''`` terms, ``n' = w_a E n``, ``n'' = a_a E n - w_a^2 n``.
        """
        rx, ry, x, y, xd, yd, w, xdd, ydd, al = self._gathered(
            self._full(q), self._full(q1), self._full(q2)
        )
        sl = self._gsl
        ra, rb, pa, pb, nn = sl["ra"], sl["rb"], sl["pa"], sl["pb"], sl["n"]
        c1, w3 = -3 * w * al, w * w * w
        tx, ty = c1 * rx + w3 * ry, c1 * ry - w3 * rx
        nx, ny, wa, aa = rx[:, nn], ry[:, nn], w[:, nn], al[:, nn]
        dx = x[:, pb] + rx[:, pb] - x[:, pa] - rx[:, pa]
        dy = y[:, pb] + ry[:, pb] - y[:, pa] - ry[:, pa]
        d1x = xd[:, pb] - w[:, pb] * ry[:, pb] - xd[:, pa] + w[:, pa] * ry[:, pa]
        d1y = yd[:, pb] + w[:, pb] * rx[:, pb] - yd[:, pa] - w[:, pa] * rx[:, pa]
        w2 = w * w
        ax_ = xdd - al * ry - w2 * rx  # second derivative of the world points
        ay_ = ydd + al * rx - w2 * ry
        d2x, d2y = ax_[:, pb] - ax_[:, pa], ay_[:, pb] - ay_[:, pa]
        n1x, n1y = -wa * ny, wa * nx
        n2x, n2y = -aa * ny - wa * wa * nx, aa * nx - wa * wa * ny
        g1 = (
            tx[:, nn] * dx
            + ty[:, nn] * dy
            + 3 * (n2x * d1x + n2y * d1y)
            + 3 * (n1x * d2x + n1y * d2y)
            + nx * (tx[:, pb] - tx[:, pa])
            + ny * (ty[:, pb] - ty[:, pa])
        )
        return self._rows(tx[:, ra] - tx[:, rb], ty[:, ra] - ty[:, rb], g1, q, q1, q2)

    def _rows(self, gx, gy, g1, *like):
        """Assemble per-joint terms into the constraint-row layout (zero elsewhere)."""
        N = gx.shape[0]
        out = np.zeros((N, self.m), dtype=np.result_type(*like, self._ra_loc))
        nr, npr = self._nr, self._np
        out[:, 0 : 2 * nr : 2] = gx
        out[:, 1 : 2 * nr : 2] = gy
        out[:, 2 * nr : 2 * nr + 2 * npr : 2] = g1
        return out

    # ----- Newton and continuation --------------------------------------------------------
    def _newton(self, q, psi, maxit=NEWTON_MAX_ITER, chord: int = 0):
        """Batched Newton; returns q, F, J (at the returned q), converged mask, iterations.

        ``chord`` steps after the first reuse its Jacobian (the chord method: from a
        predictor within ``e`` of the solution the error after a full and a chord step
        is ``O(e^3)``); the residual alone is evaluated before them.
        """
        tol = NEWTON_TOL * self.length_scale
        lin0, nchord = None, 0
        for it in range(maxit + 1):
            use_chord = lin0 is not None and nchord < chord
            F, J = self._phi_jac(q, psi, want_jac=not use_chord)
            res = np.max(np.abs(F), axis=-1)
            ok = res <= tol
            if np.all(ok) or it == maxit:
                if J is None:
                    F, J = self._phi_jac(q, psi)
                return q, F, J, ok, it
            try:
                if use_chord:
                    nchord += 1
                else:
                    lin0 = ReducedSolver(self, J)
                dq = lin0.solve(F)
            except np.linalg.LinAlgError:  # an exactly singular matrix in the batch
                dq = np.full(F.shape, np.nan)
            q = q - dq.reshape(q.shape)
        raise AssertionError("unreachable")

    def _derivs(self, J, q, order=2, lin: ReducedSolver | None = None):
        """``q'``, ``q''`` (and ``q'''``) from the Jacobian at a closed pose; complex-safe.

        ``J q' = -Phi_psi``, ``J q'' = -gamma(q, q')``, ``J q''' = -gamma_3(q, q', q'')``.
        """
        lin = ReducedSolver(self, J) if lin is None else lin
        e = np.zeros(J.shape[:-1], dtype=J.dtype)
        e[:, -1] = -1.0
        q1 = lin.solve(e).reshape(q.shape)
        g = self._gamma(q, q1)
        q2 = -lin.solve(g).reshape(q.shape)
        q3 = None
        if order >= 3:
            q3 = -lin.solve(self._gamma3(q, q1, q2)).reshape(q.shape)
        return q1, q2, q3, lin

    def _check_rank(self, q) -> None:
        F, J = self._phi_jac(q[None], np.array([self.psi_ref]))
        sv = np.linalg.svd(np.real(J[0]), compute_uv=False)
        rank = int(np.sum(sv > 1e-9 * sv[0]))
        if rank < self.m:
            raise DOFError(
                f"mechanism {self.name!r}: the Gruebler count is 1 but the {self.m} constraint "
                f"equations (driver included) have rank {rank} at the drawing: "
                f"{self.m - rank} redundant constraint(s) and as many missing (or the "
                f"drawing is at a singular position: draw it at another crank angle)",
                self.dof + (self.m - rank),
            )

    def _fail(self, psi, q, F, why: str):
        row = int(np.argmax(np.abs(F[0]))) if F is not None and np.all(np.isfinite(F)) else 0
        loop = self._loop_of_row(row)
        deg = float(np.degrees(np.mod(psi, 2 * np.pi)))
        raise ClosureError(
            f"mechanism {self.name!r} cannot assemble at crank angle psi = {deg:.6g} deg "
            f"(from the upward vertical): {why}; the loop that fails to close is {loop}",
            float(psi),
            loop,
        )

    def _hadamard(self, J):
        """``|det R| / prod(column norms)`` and the sign of ``det R``
        (:class:`ReducedSolver`)."""
        return ReducedSolver(self, J).hadamard()

    def _continuation(self):
        """Nodes over one revolution, following the drawn branch from ``psi_ref``.

        Two fronts leave the drawing, one forward and one backward, each by steps of
        at most ``STEP_MAX`` (third-order Taylor predictor, step control), solved in
        the same batched Newton calls. They meet half a revolution away, where they
        must find the same assembly. Returns ``(psi, q, q', q'',
        q''', sign det)`` at the nodes, ``psi`` from ``psi_ref - pi`` to ``psi_ref + pi``.
        """
        if self._nodes is not None:
            return self._nodes
        if np.iscomplexobj(self._origin) or np.iscomplexobj(self._ra_loc):
            raise ModelError("a complex-perturbed mechanism is solved only from a real seed")
        if self._warm is not None:
            nodes = self._warm_nodes(self._warm)
            self._warm = None
            if nodes is not None:
                self._nodes = nodes
                return nodes
        q0 = self.reference_pose()
        self._check_rank(q0)
        psi0 = float(self.psi_ref)
        q, F, J, ok, _ = self._newton(q0[None], np.array([psi0]))
        if not ok[0]:
            self._fail(
                psi0, q, F, "Newton from the drawing does not converge (is the drawing assembled?)"
            )
        L = self.length_scale
        scale = np.tile([1 / L, 1 / L, 1.0], len(self.bodies))
        q1, q2, q3, lin = self._derivs(J, q, order=3)
        _, sgn0 = lin.hadamard()
        sgn0 = float(sgn0[0])
        direction = np.array([1.0, -1.0])
        psi_c = np.array([psi0, psi0])
        qc, q1c, q2c = np.repeat(q, 2, 0), np.repeat(q1, 2, 0), np.repeat(q2, 2, 0)
        q3c = np.repeat(q3, 2, 0)
        step = np.array([STEP_MAX, STEP_MAX])
        left = np.array([np.pi, np.pi])
        nodes = [[(psi0, q[0], q1[0], q2[0], q3[0])], []]
        while np.any(left > 1e-12):
            act = np.flatnonzero(left > 1e-12)
            h = np.minimum(step[act], left[act]) * direction[act]
            hh = h[:, None, None]
            pred = qc[act] + hh * (q1c[act] + hh / 2 * (q2c[act] + hh / 3 * q3c[act]))
            qn, F, J, ok, it = self._newton(pred, psi_c[act] + h)
            jump = np.max(np.abs((qn - pred).reshape(act.size, -1) * scale), axis=-1)
            lin = ReducedSolver(self, J)
            had, sgn = lin.hadamard()
            good = ok & (jump <= BRANCH_JUMP * np.abs(h)) & (sgn == sgn0) & (had >= SINGULAR_RATIO)
            if np.all(good):
                q1n, q2n, q3n, _ = self._derivs(J, qn, order=3, lin=lin)
            elif np.any(good):
                q1n, q2n, q3n, _ = self._derivs(J[good], qn[good], order=3)
            for j, (f, g) in enumerate(zip(act, good, strict=True)):
                if not g:
                    if abs(h[j]) > STEP_MIN:
                        step[f] = abs(h[j]) / 2
                        continue
                    self._diagnose(psi_c[f], h[j], qc[f], q1c[f], q2c[f], sgn0)
                k = int(np.sum(good[:j]))
                psi_c[f] += h[j]
                left[f] -= abs(h[j])
                qc[f], q1c[f], q2c[f], q3c[f] = qn[j], q1n[k], q2n[k], q3n[k]
                nodes[f].append((psi_c[f], qn[j], q1n[k], q2n[k], q3n[k]))
                step[f] = min(STEP_MAX, step[f] * (2.0 if it <= 4 else 1.0))
        # the fronts meet half a revolution away: the same assembly (angles modulo 2 pi)?
        d = (nodes[0][-1][1] - nodes[1][-1][1]).reshape(-1, 3)
        d[:, 2] = np.angle(np.exp(1j * d[:, 2]))
        if np.max(np.abs(d[:, :2])) > 1e-8 * L or np.max(np.abs(d[:, 2])) > 1e-8:
            raise BranchError(
                f"mechanism {self.name!r}: followed forward and backward from the drawing at "
                f"psi = {np.degrees(psi0):.6g} deg, the linkage arrives at psi = "
                f"{np.degrees(psi0 + np.pi):.6g} deg in two different assemblies (a body "
                f"differs by {np.max(np.abs(d[:, :2])) * 1e3:.3g} mm): the path crosses a "
                f"bifurcation"
            )
        allnodes = nodes[1][::-1] + nodes[0]
        self._nodes = tuple(np.array([n[i] for n in allnodes]) for i in range(5)) + (sgn0,)
        return self._nodes

    def _warm_nodes(self, other: Mechanism):
        """Nodes from those of a similar mechanism (one batched Newton), or None."""
        try:
            opsi, oq, _, _, _, osgn = other._continuation()
        except (AssemblyError, ModelError):
            return None
        if len(other.bodies) != len(self.bodies) or other.m != self.m:
            return None
        # re-express the poses in this mechanism's body frames (origins may differ)
        shift = self._origin[1:] - other._origin[1:]
        c, s = np.cos(oq[..., 2]), np.sin(oq[..., 2])
        pred = oq.copy()
        pred[..., 0] += c * shift[:, 0] - s * shift[:, 1]
        pred[..., 1] += s * shift[:, 0] + c * shift[:, 1]
        pred[:, self._ic - 1, 2] = self.psi_ref - opsi
        L = self.length_scale
        ka = self._karg(float)
        if ka is not None:
            from .compiled import closure

            tol = NEWTON_TOL * L
            q, q1, q2, q3, J, ok, _, had, sgn = closure(pred, opsi, *ka, tol, NEWTON_MAX_ITER, 0, 3)
        else:
            q, F, J, ok, _ = self._newton(pred, opsi)
        scale = np.tile([1 / L, 1 / L, 1.0], len(self.bodies))
        jump = np.max(np.abs((q - pred).reshape(len(opsi), -1) * scale))
        if not np.all(ok) or jump > BRANCH_JUMP * 0.1:
            return None
        if ka is None:
            lin = ReducedSolver(self, J)
            had, sgn = lin.hadamard()
        if np.any(sgn != osgn) or np.any(had < SINGULAR_RATIO):
            return None
        if ka is None:
            q1, q2, q3, _ = self._derivs(J, q, order=3, lin=lin)
        return opsi.copy(), q, q1, q2, q3, osgn

    def _diagnose(self, psi_c, h, qc, q1c, q2c, sgn0):
        """A continuation step failed at the smallest step: name the cause and raise.

        Beyond a limit position the closure has no solution (ClosureError); through
        a bifurcation it has, and the Jacobian is (nearly) singular where the
        continuation stalled (SingularPositionError); otherwise the solution jumped
        to another assembly (BranchError).
        """
        _, Jc = self._phi_jac(qc[None], np.array([psi_c]))
        had, _ = self._hadamard(Jc)
        beyond, last_F = False, None
        for off in np.sign(h) * np.array([1e-5, 1e-4, 1e-3, 1e-2]):
            for start in (qc + off * q1c + 0.5 * off * off * q2c, qc):
                _, F, _, ok, _ = self._newton(start[None], np.array([psi_c + off]))
                beyond = beyond or bool(ok[0])
                last_F = F if last_F is None else last_F
        if not beyond:
            why = "the loop closure has no solution beyond this angle"
            if had[0] < 1e-3:
                why += " (the linkage reaches a limit position: two links come into line)"
            self._fail(psi_c, qc[None], last_F, why)
        if had[0] < 1e-3:
            raise SingularPositionError(
                f"mechanism {self.name!r}: singular position (dead centre / toggle: the "
                f"constraint Jacobian loses rank, assembly branches cross) at crank angle "
                f"psi = {np.degrees(psi_c):.6g} deg inside the working range",
                float(psi_c),
            )
        raise BranchError(
            f"mechanism {self.name!r}: the solution jumps to another assembly branch at "
            f"crank angle psi = {np.degrees(psi_c):.6g} deg"
        )

    # ----- positions at arbitrary crank angles ------------------------------------------------
    def _seed(self, psi) -> Array:
        """Predictor at real crank angles: septic Hermite interpolation between the two
        continuation nodes around each angle (``q`` and three derivatives at both)."""
        nodes_psi, nq, nq1, nq2, nq3, _ = self._continuation()
        psi = np.asarray(psi, dtype=float)
        p0 = nodes_psi[0]
        wrapped = p0 + np.mod(psi - p0, 2 * np.pi)
        k = np.clip(np.searchsorted(nodes_psi, wrapped) - 1, 0, len(nodes_psi) - 2)
        dh = nodes_psi[k + 1] - nodes_psi[k]
        t = (wrapped - nodes_psi[k]) / dh
        w = (t[:, None] ** np.arange(8)) @ _HERMITE7  # (n, 8) weights of the data
        h = dh[:, None, None]
        data = (
            nq[k],
            h * nq1[k],
            h * h * nq2[k],
            h**3 * nq3[k],
            nq[k + 1],
            h * nq1[k + 1],
            h * h * nq2[k + 1],
            h**3 * nq3[k + 1],
        )
        pred = sum(w[:, j, None, None] * d for j, d in enumerate(data))
        pred[:, self._ic - 1, 2] -= psi - wrapped
        self._seed_step = np.minimum(t, 1 - t) * dh
        return pred

    def _solve_real(self, psi, order: int = 2) -> tuple:
        """Converged poses (n, n_bodies, 3), Jacobian, its solver (None when the compiled
        kernels solve) and the first three derivatives of the poses (None when the numpy
        path solves; up to the ``order``-th) at real angles (n,).

        The last few solutions are kept: kinematics, dynamics and derivatives on the
        same grid solve the closure once.
        """
        psi = np.array(np.atleast_1d(psi), dtype=float)  # a writable copy (one kernel type)
        key = psi.tobytes()
        got = self._cache.get(key)
        if got is not None and got[1] >= order:
            return got[0]
        out = self._solve_fresh(psi, order)
        if got is None and len(self._cache) >= 8:
            self._cache.pop(next(iter(self._cache)))
        self._cache[key] = (out, order)
        return out

    def _solve_fresh(self, psi, order: int = 3) -> tuple:
        ka = self._karg(float)
        L = self.length_scale
        derivs = lin = None
        why = "Newton from the continuation does not converge"
        if ka is not None:  # the compiled kernel: seed, Newton, checks' data, derivatives
            from .compiled import solve_fresh

            nodes = self._continuation()
            q, q1, q2, q3, J, ok, had, sgn, jump, hstep = solve_fresh(
                psi, *nodes[:5], _HERMITE7, *ka, NEWTON_TOL * L, NEWTON_MAX_ITER, 1, order,
                np.array([1 / L, 1 / L, 1.0]),
            )  # fmt: skip
            derivs = (q1, q2, q3)
            if not np.all(ok):
                i = int(np.flatnonzero(~ok)[0])
                self._fail(psi[i], q[i : i + 1], self._phi(q[i : i + 1], psi[i : i + 1]), why)
        else:
            pred = self._seed(psi)
            q, F, J, ok, _ = self._newton(pred, psi, chord=1)
            if not np.all(ok):
                i = int(np.flatnonzero(~ok)[0])
                self._fail(psi[i], q[i : i + 1], F[i : i + 1], why)
            scale = np.tile([1 / L, 1 / L, 1.0], len(self.bodies))
            jump = np.max(np.abs((q - pred).reshape(q.shape[0], -1) * scale), axis=-1)
            hstep = np.abs(self._seed_step)
            lin = ReducedSolver(self, J)
            had, sgn = lin.hadamard()
        sgn0 = self._nodes[5]
        bad = (jump > BRANCH_JUMP * np.maximum(hstep, 1e-3)) | (sgn != sgn0)
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise BranchError(
                f"mechanism {self.name!r}: at crank angle psi = {np.degrees(psi[i]):.6g} deg "
                f"the solution left the assembly branch of the continuation"
            )
        if np.any(had < SINGULAR_RATIO):
            i = int(np.argmin(had))
            raise SingularPositionError(
                f"mechanism {self.name!r}: singular position (constraint Jacobian loses rank) "
                f"at crank angle psi = {np.degrees(psi[i]):.6g} deg",
                float(psi[i]),
            )
        return q, J, lin, derivs

    def configuration(self, psi, order: int = 2, _seed: Mechanism | None = None) -> Configuration:
        """Solve the positions and their crank-angle derivatives at crank angles ``psi``.

        Parameters
        ----------
        psi : array_like, shape (n,)
            Crank angles from the upward vertical [rad] (any values; the solution is
            periodic).
        order : int, 2 or 3
            Highest ``psi`` derivative of the poses.

        Returns
        -------
        Configuration

        Raises
        ------
        ClosureError, SingularPositionError, BranchError
        """
        psi = np.atleast_1d(np.asarray(psi))
        if psi.ndim != 1 or not np.all(np.isfinite(psi)):
            raise ModelError(
                f"psi must be a 1-D array of finite crank angles [rad], got shape {psi.shape}"
            )
        if _seed is None:
            q, J, lin, derivs = self._solve_real(psi, order)
        else:
            q0 = _seed._solve_real(np.real(psi))[0]
            dt = np.result_type(q0, psi, self._gloc, self.psi_ref)
            ka = self._karg(dt)
            lin = derivs = None
            if ka is not None:  # one Newton step of the perturbed system, compiled
                from .compiled import closure

                q, q1, q2, q3, J, *_ = closure(
                    q0.astype(dt), psi.astype(dt), *ka, -1.0, 1, 0, order
                )
                derivs = (q1, q2, q3)
            else:
                F, J = self._phi_jac(q0, psi)
                q = q0 - ReducedSolver(self, J).solve(F).reshape(q0.shape)
                _, J = self._phi_jac(q, psi)
        if derivs is None:
            q1, q2, q3, lin = self._derivs(J, q, order, lin)
        else:
            q1, q2, q3 = derivs[0], derivs[1], derivs[2] if order >= 3 else None
        c = Configuration(psi, q, q1, q2, q3, J, self)
        c._lin = lin
        return c

    # ----- dead centres and kinematics over theta ----------------------------------------
    def _slide_y(self, c: Configuration) -> list[Array]:
        return [w[1] for w in c.point(*self.slide)]

    def dead_centres(self, _seed: Mechanism | None = None) -> DeadCentres:
        """TDC and BDC: the extremes of the slide height over one revolution.

        Raises
        ------
        StrokeError
            The slide does not make exactly one stroke per revolution.
        """
        if _seed is None and self._dead is not None:
            return self._dead
        if _seed is not None:
            if self._dead_seeded is not None and self._dead_seeded[0] is _seed:
                return self._dead_seeded[1]
            base = _seed.dead_centres()
            psi = np.array([base.psi_tdc, base.psi_bdc])
            c = self.configuration(psi, _seed=_seed)
            y = self._slide_y(c)
            psi_c = psi - y[1] / y[2]  # one Newton step: the implicit derivative of y' = 0
            dc = DeadCentres(psi_c[0], psi_c[1], y[0][0], y[0][1])
            self._dead_seeded = (_seed, dc)  # the seed's solution does not change
            return dc
        nodes_psi, nq, nq1, nq2, nq3, _ = self._continuation()
        y = self._slide_y(Configuration(nodes_psi, nq, nq1, nq2, nq3, None, self))
        y1 = y[1][:-1]  # the last node is the first one, a revolution on
        yn = np.roll(y1, -1)  # a reversal exactly on a node counts once
        flips = np.flatnonzero(((y1 > 0) & (yn <= 0)) | ((y1 < 0) & (yn >= 0)))
        if flips.size != 2:
            raise StrokeError(
                f"mechanism {self.name!r}: the slide reverses {flips.size} times per crank "
                f"revolution; a press drive must make exactly one stroke (2 reversals)",
                int(flips.size),
            )
        if self._warm_dead is not None:
            psi = np.array(self._warm_dead)
            psi = nodes_psi[0] + np.mod(psi - nodes_psi[0], 2 * np.pi)
            self._warm_dead = None
        else:
            # start: the extremum of the septic Hermite interpolant of y on the bracket
            p0, dh = nodes_psi[flips], nodes_psi[flips + 1] - nodes_psi[flips]
            data = np.stack([y[j][flips + e] * dh**j for e in (0, 1) for j in range(4)], axis=1)
            coef = data @ _HERMITE7.T  # (2, 8): coefficients of t^0 .. t^7
            d1c = coef[:, 1:] * np.arange(1, 8)
            d2c = d1c[:, 1:] * np.arange(1, 7)
            t = np.clip(y1[flips] / (y1[flips] - y[1][flips + 1]), 0.0, 1.0)
            for _ in range(10):  # Newton on the interpolant's derivative, in t
                d1 = np.sum(d1c * t[:, None] ** np.arange(7), axis=1)
                d2 = np.sum(d2c * t[:, None] ** np.arange(6), axis=1)
                t = np.clip(t - d1 / d2, 0.0, 1.0)
            psi = p0 + t * dh
        for _ in range(30):  # Halley on y'(psi) = 0
            c = self.configuration(psi, order=3)
            y = self._slide_y(c)
            step = y[1] / y[2] / (1 - 0.5 * y[1] * y[3] / (y[2] * y[2]))
            psi = psi - step
            if np.all(np.abs(step) < 1e-5):
                # cubic convergence: the error left is ~ step^3; the height at the new
                # angle from its Taylor series
                y = [y[0] - step * (y[1] - step / 2 * (y[2] - step / 3 * y[3]))]
                break
        else:
            raise ConvergenceError(f"dead centres of {self.name!r}: Halley did not converge")
        itdc = int(np.argmax(y[0]))
        # TDC in (-pi, pi], BDC after it within one revolution (as CrankSlider)
        ptdc = float(np.pi - np.mod(np.pi - psi[itdc], 2 * np.pi))
        pbdc = ptdc + float(np.mod(psi[1 - itdc] - ptdc, 2 * np.pi))
        self._dead = DeadCentres(float(ptdc), float(pbdc), float(y[0][itdc]), float(y[0][1 - itdc]))
        return self._dead

    @property
    def stroke(self) -> float:
        """Stroke of the slide [m]."""
        return self.dead_centres().stroke

    @property
    def theta_bdc(self) -> float:
        """Down-stroke crank angle [rad]."""
        return self.dead_centres().theta_bdc

    @property
    def psi_tdc(self) -> float:
        """Crank angle ``psi`` of the slide's top dead centre [rad] (from the upward
        vertical, MODEL.md)."""
        return self.dead_centres().psi_tdc

    @property
    def psi_bdc(self) -> float:
        """Crank angle ``psi`` of the slide's bottom dead centre [rad]."""
        return self.dead_centres().psi_bdc

    @property
    def time_ratio(self) -> float:
        """Time of the down-stroke over the up-stroke at constant crank speed [1]."""
        return self.dead_centres().time_ratio

    def kinematics(
        self, theta, omega=1.0, order: int = 3, _seed: Mechanism | None = None
    ) -> LinkageKinematics:
        """Slide motion at crank angles ``theta`` from TDC [rad] and crank speed ``omega``.

        Parameters
        ----------
        theta : array_like, shape (n,)
            Crank angle from TDC [rad].
        omega : float
            Constant crank speed [rad/s], > 0.
        order : int, 2 or 3
            Highest derivative (3 gives the jerk).

        Returns
        -------
        LinkageKinematics
        """
        theta = np.atleast_1d(np.asarray(theta))
        if _seed is None or not np.iscomplexobj(theta):
            # complex angles only from a solved real mechanism (complex step in the angle)
            theta = theta.astype(float)
        if theta.ndim != 1 or not np.all(np.isfinite(theta)):
            raise ModelError(
                f"theta must be a 1-D array of finite crank angles [rad], got shape {theta.shape}"
            )
        if not np.all(np.real(omega) > 0):
            raise ModelError(f"crank speed omega must be > 0 rad/s, got {shown(omega)} rad/s")
        dc = self.dead_centres(_seed=_seed)
        psi = theta + dc.psi_tdc
        c = self.configuration(psi, order=order, _seed=_seed)
        y = self._slide_y(c)
        ds = [dc.y_tdc - y[0]] + [-yk for yk in y[1:]]
        return LinkageKinematics(theta, psi, omega, ds, y[0] - dc.y_bdc, c, dc)
