"""Compiled kernels of the general linkage solver (numba).

The formulas are those of :mod:`pressopt.model.mechanism.linkage` (its module docstring
derives them: the constraint residual and Jacobian, the batched Newton solve with
the translations eliminated through the constant incidence block of the pin
equations, ``gamma`` and ``gamma_3`` of the velocity and acceleration levels, the
Lagrange multipliers and the Coulomb friction fixed point), written per crank angle
so that numba compiles them to one loop over the angles: each angle runs its own
Newton and friction iterations until it has converged, and nothing is allocated per
iteration. The solver calls these kernels with a handful of angles at a time (a
root refinement, a dead centre), where the interpreter's work on small arrays was
most of the cost.

The kernels are generic in the number type: numba compiles one version for real
and one for complex designs and angles, so the complex step stays exact. Linear
solves pivot on the real parts, so a complex-step system is factorised along the
same pivots as its real part. Imported lazily (the first solve of a linkage) so
that ``import pressopt`` does not import numba; compiled versions are cached on
disk.

Layout (as :meth:`Mechanism._compile <pressopt.model.mechanism.linkage.Mechanism>`):
poses ``q`` of shape ``(n_bodies, 3)`` per angle; the gathered rotated vectors
``gidx``/``gloc`` in the order revolute ``a`` sides, revolute ``b`` sides,
prismatic ``a`` points, prismatic ``b`` points, guide normals; body index 0 is the
ground (never a column). Rows: revolute ``2k, 2k+1``, prismatic ``2 nr + 2k``
(normal) and ``2 nr + 2k + 1`` (angle), the driver last.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ...kernels import cs_abs, cs_cos, cs_sign, cs_sin, cs_sqrt

__all__ = ["solve_fresh", "closure", "dynamics"]

_OPT = dict(cache=True, error_model="numpy")


@njit(**_OPT)
def _gather(q, gidx, gloc, rx, ry, X, Y, cs, sn):
    """Rotated local vectors of every gathered point and the positions of their bodies
    (``cs``, ``sn``: work space for the cosine and sine of each body's angle, ground
    first)."""
    cs[0] = 1.0
    sn[0] = 0.0
    for b in range(q.shape[0]):
        cs[b + 1] = cs_cos(q[b, 2])
        sn[b + 1] = cs_sin(q[b, 2])
    for g in range(gidx.size):
        b = gidx[g]
        lx, ly = gloc[g, 0], gloc[g, 1]
        c, s = cs[b], sn[b]
        rx[g] = c * lx - s * ly
        ry[g] = s * lx + c * ly
        if b == 0:
            X[g] = 0.0 * lx
            Y[g] = 0.0 * lx
        else:
            X[g] = q[b - 1, 0]
            Y[g] = q[b - 1, 1]


@njit(**_OPT)
def _rates(r, gidx, xd, yd, w):
    """Rates ``(x, y, phi)`` of the bodies of the gathered points (zero on the ground)."""
    for g in range(gidx.size):
        b = gidx[g]
        if b == 0:
            xd[g] = 0.0
            yd[g] = 0.0
            w[g] = 0.0
        else:
            xd[g] = r[b - 1, 0]
            yd[g] = r[b - 1, 1]
            w[g] = r[b - 1, 2]


@njit(**_OPT)
def _phi_jac(q, psi, psi_ref, gidx, gloc, ra, rb, pa, pb, ic, nr, npr, F, J, want_jac, w):
    """Residual ``F`` (m,) and, with ``want_jac``, the Jacobian ``J`` (m, n) at one pose."""
    rx, ry, X, Y = w[0], w[1], w[2], w[3]
    _gather(q, gidx, gloc, rx, ry, X, Y, w[12], w[13])
    m = F.size
    for k in range(nr):
        ia, ib = k, nr + k
        F[2 * k] = X[ia] + rx[ia] - X[ib] - rx[ib]
        F[2 * k + 1] = Y[ia] + ry[ia] - Y[ib] - ry[ib]
    for k in range(npr):
        ia, ib, il = 2 * nr + k, 2 * nr + npr + k, 2 * nr + 2 * npr + k
        nx, ny = rx[il], ry[il]
        dx = X[ib] + rx[ib] - X[ia] - rx[ia]
        dy = Y[ib] + ry[ib] - Y[ia] - ry[ia]
        F[2 * nr + 2 * k] = nx * dx + ny * dy
        a, b = pa[k], pb[k]
        phb = q[b - 1, 2] if b > 0 else 0.0 * nx
        pha = q[a - 1, 2] if a > 0 else 0.0 * nx
        F[2 * nr + 2 * k + 1] = phb - pha
    F[m - 1] = q[ic - 1, 2] + (psi - psi_ref)
    if not want_jac:
        return
    J[:, :] = 0.0
    for k in range(nr):
        a, b = ra[k], rb[k]
        ia, ib = k, nr + k
        if a > 0:
            c = 3 * (a - 1)
            J[2 * k, c] = 1.0
            J[2 * k + 1, c + 1] = 1.0
            J[2 * k, c + 2] = -ry[ia]
            J[2 * k + 1, c + 2] = rx[ia]
        if b > 0:
            c = 3 * (b - 1)
            J[2 * k, c] = -1.0
            J[2 * k + 1, c + 1] = -1.0
            J[2 * k, c + 2] = ry[ib]
            J[2 * k + 1, c + 2] = -rx[ib]
    for k in range(npr):
        a, b = pa[k], pb[k]
        ia, ib, il = 2 * nr + k, 2 * nr + npr + k, 2 * nr + 2 * npr + k
        nx, ny = rx[il], ry[il]
        dx = X[ib] + rx[ib] - X[ia] - rx[ia]
        dy = Y[ib] + ry[ib] - Y[ia] - ry[ia]
        r = 2 * nr + 2 * k
        if b > 0:
            c = 3 * (b - 1)
            J[r, c] = nx
            J[r, c + 1] = ny
            J[r, c + 2] = -nx * ry[ib] + ny * rx[ib]
            J[r + 1, c + 2] = 1.0
        if a > 0:
            c = 3 * (a - 1)
            J[r, c] = -nx
            J[r, c + 1] = -ny
            J[r, c + 2] = -ny * dx + nx * dy + nx * ry[ia] - ny * rx[ia]
            J[r + 1, c + 2] = -1.0
    J[m - 1, 3 * (ic - 1) + 2] = 1.0


@njit(**_OPT)
def _factor(J, rr, rp, rc, T, P, Ap, Nl, R, M, Bt, piv, ratio):
    """The reduced system ``R`` of :class:`~.closure.ReducedSolver` and its LU
    factors in place (partial pivoting on the real parts). Returns ``(|det R| / prod of
    column norms, sign det R)`` from the real parts (the ratio only with ``ratio``, else
    1); ``(0, 0)`` if a pivot vanishes."""
    nb = P.size
    k0 = Nl.shape[0]
    npr = rp.size
    # M = Ap @ J[rr][:, P], Bt = J[rp][:, T]
    for i in range(T.size):
        for j in range(nb):
            s = 0.0 * J[0, 0]
            for k in range(rr.size):
                a = Ap[i, k]
                if a != 0.0:  # Ap and Nl are sparse (pin incidences)
                    s += a * J[rr[k], P[j]]
            M[i, j] = s
    for i in range(npr):
        for j in range(T.size):
            Bt[i, j] = J[rp[i], T[j]]
    for j in range(nb):
        for i in range(k0):
            s = 0.0 * J[0, 0]
            for k in range(rr.size):
                a = Nl[i, k]
                if a != 0.0:
                    s += a * J[rr[k], P[j]]
            R[i, j] = s
        for i in range(npr):
            s = J[rp[i], P[j]]
            for k in range(T.size):
                s -= Bt[i, k] * M[k, j]
            R[k0 + i, j] = s
        for i in range(rc.size):
            R[k0 + npr + i, j] = J[rc[i], P[j]]
    logcn = 0.0
    if ratio:
        for j in range(nb):
            s = 0.0
            for i in range(nb):
                v = R[i, j].real
                s += v * v
            logcn += 0.5 * np.log(s)
    sgn = 1.0
    logdet = 0.0
    for j in range(nb):
        p = j
        big = abs(R[j, j].real)
        for i in range(j + 1, nb):
            v = abs(R[i, j].real)
            if v > big:
                big, p = v, i
        piv[j] = p
        if big == 0.0 or not np.isfinite(big):
            return 0.0, 0.0
        if p != j:
            sgn = -sgn
            for k in range(nb):
                t = R[j, k]
                R[j, k] = R[p, k]
                R[p, k] = t
        d = R[j, j]
        if d.real < 0.0:
            sgn = -sgn
        if ratio:
            logdet += np.log(abs(d.real))
        for i in range(j + 1, nb):
            f = R[i, j] / d
            R[i, j] = f
            for k in range(j + 1, nb):
                R[i, k] -= f * R[j, k]
    return np.exp(logdet - logcn), sgn


@njit(**_OPT)
def _lu_solve(R, piv, c):
    """``c <- R^-1 c`` with the LU factors of :func:`_factor`."""
    nb = c.size
    for j in range(nb):
        p = piv[j]
        if p != j:
            t = c[j]
            c[j] = c[p]
            c[p] = t
    for i in range(nb):
        s = c[i]
        for k in range(i):
            s -= R[i, k] * c[k]
        c[i] = s
    for i in range(nb - 1, -1, -1):
        s = c[i]
        for k in range(i + 1, nb):
            s -= R[i, k] * c[k]
        c[i] = s / R[i, i]


@njit(**_OPT)
def _lu_solve_t(R, piv, c):
    """``c <- R^-T c`` with the LU factors of :func:`_factor` (``P R = L U``)."""
    nb = c.size
    for i in range(nb):  # U^T y = c
        s = c[i]
        for k in range(i):
            s -= R[k, i] * c[k]
        c[i] = s / R[i, i]
    for i in range(nb - 1, -1, -1):  # L^T z = y
        s = c[i]
        for k in range(i + 1, nb):
            s -= R[k, i] * c[k]
        c[i] = s
    for j in range(nb - 1, -1, -1):  # x = P^T z
        p = piv[j]
        if p != j:
            t = c[j]
            c[j] = c[p]
            c[p] = t


@njit(**_OPT)
def _solve(b, x, rr, rp, rc, T, P, Ap, Nl, R, M, Bt, piv, u, c):
    """``x`` (n,) with ``J x = b`` (m,): translations eliminated as in ``ReducedSolver.solve``."""
    k0, npr = Nl.shape[0], rp.size
    for i in range(T.size):
        s = 0.0 * b[0]
        for k in range(rr.size):
            a = Ap[i, k]
            if a != 0.0:
                s += a * b[rr[k]]
        u[i] = s
    for i in range(k0):
        s = 0.0 * b[0]
        for k in range(rr.size):
            a = Nl[i, k]
            if a != 0.0:
                s += a * b[rr[k]]
        c[i] = s
    for i in range(npr):
        s = b[rp[i]]
        for k in range(T.size):
            s -= Bt[i, k] * u[k]
        c[k0 + i] = s
    for i in range(rc.size):
        c[k0 + npr + i] = b[rc[i]]
    _lu_solve(R, piv, c)
    for i in range(T.size):
        s = u[i]
        for k in range(P.size):
            s -= M[i, k] * c[k]
        x[T[i]] = s
    for j in range(P.size):
        x[P[j]] = c[j]


@njit(**_OPT)
def _solve_t(f, lam, rr, rp, rc, T, P, Ap, Nl, R, M, Bt, piv, z, v):
    """``lam`` (m,) with ``J^T lam = f`` (n,), as ``ReducedSolver.solve_t``."""
    k0, npr = Nl.shape[0], rp.size
    for j in range(P.size):
        s = f[P[j]]
        for i in range(T.size):
            s -= M[i, j] * f[T[i]]
        z[j] = s
    _lu_solve_t(R, piv, z)
    for i in range(T.size):
        t = f[T[i]]
        for j in range(npr):
            t -= Bt[j, i] * z[k0 + j]
        v[i] = t
    for k in range(rr.size):
        s = 0.0 * z[0]
        for i in range(T.size):
            a = Ap[i, k]
            if a != 0.0:
                s += a * v[i]
        for i in range(k0):
            a = Nl[i, k]
            if a != 0.0:
                s += a * z[i]
        lam[rr[k]] = s
    for j in range(npr):
        lam[rp[j]] = z[k0 + j]
    for j in range(rc.size):
        lam[rc[j]] = z[k0 + npr + j]


@njit(**_OPT)
def _gamma(q, q1, gidx, gloc, nr, npr, out, w):
    """``gamma`` (m,) with ``Phi_q q'' = -gamma`` (see ``Mechanism._gamma``)."""
    rx, ry, X, Y, xd, yd, om = w[0], w[1], w[2], w[3], w[4], w[5], w[6]
    _gather(q, gidx, gloc, rx, ry, X, Y, w[12], w[13])
    _rates(q1, gidx, xd, yd, om)
    out[:] = 0.0
    for k in range(nr):
        ia, ib = k, nr + k
        wa2, wb2 = om[ia] * om[ia], om[ib] * om[ib]
        out[2 * k] = -wa2 * rx[ia] + wb2 * rx[ib]
        out[2 * k + 1] = -wa2 * ry[ia] + wb2 * ry[ib]
    for k in range(npr):
        ia, ib, il = 2 * nr + k, 2 * nr + npr + k, 2 * nr + 2 * npr + k
        nx, ny, wa = rx[il], ry[il], om[il]
        dx = X[ib] + rx[ib] - X[ia] - rx[ia]
        dy = Y[ib] + ry[ib] - Y[ia] - ry[ia]
        d1x = xd[ib] - om[ib] * ry[ib] - xd[ia] + om[ia] * ry[ia]
        d1y = yd[ib] + om[ib] * rx[ib] - yd[ia] - om[ia] * rx[ia]
        wpa2, wpb2 = om[ia] * om[ia], om[ib] * om[ib]
        out[2 * nr + 2 * k] = (
            -wa * wa * (nx * dx + ny * dy)
            + 2 * wa * (-ny * d1x + nx * d1y)
            + nx * (-wpb2 * rx[ib] + wpa2 * rx[ia])
            + ny * (-wpb2 * ry[ib] + wpa2 * ry[ia])
        )


@njit(**_OPT)
def _gamma3(q, q1, q2, gidx, gloc, nr, npr, out, w):
    """``gamma_3`` (m,) with ``Phi_q q''' = -gamma_3`` (see ``Mechanism._gamma3``), right
    after :func:`_gamma` at the same pose (whose gathered vectors and rates it reuses)."""
    rx, ry, X, Y, xd, yd, om = w[0], w[1], w[2], w[3], w[4], w[5], w[6]
    xdd, ydd, al, tx, ty = w[7], w[8], w[9], w[10], w[11]
    _rates(q2, gidx, xdd, ydd, al)
    for g in range(gidx.size):
        c1, w3 = -3 * om[g] * al[g], om[g] * om[g] * om[g]
        tx[g] = c1 * rx[g] + w3 * ry[g]
        ty[g] = c1 * ry[g] - w3 * rx[g]
    out[:] = 0.0
    for k in range(nr):
        ia, ib = k, nr + k
        out[2 * k] = tx[ia] - tx[ib]
        out[2 * k + 1] = ty[ia] - ty[ib]
    for k in range(npr):
        ia, ib, il = 2 * nr + k, 2 * nr + npr + k, 2 * nr + 2 * npr + k
        nx, ny, wa, aa = rx[il], ry[il], om[il], al[il]
        dx = X[ib] + rx[ib] - X[ia] - rx[ia]
        dy = Y[ib] + ry[ib] - Y[ia] - ry[ia]
        d1x = xd[ib] - om[ib] * ry[ib] - xd[ia] + om[ia] * ry[ia]
        d1y = yd[ib] + om[ib] * rx[ib] - yd[ia] - om[ia] * rx[ia]
        axb = xdd[ib] - al[ib] * ry[ib] - om[ib] * om[ib] * rx[ib]
        axa = xdd[ia] - al[ia] * ry[ia] - om[ia] * om[ia] * rx[ia]
        ayb = ydd[ib] + al[ib] * rx[ib] - om[ib] * om[ib] * ry[ib]
        aya = ydd[ia] + al[ia] * rx[ia] - om[ia] * om[ia] * ry[ia]
        d2x, d2y = axb - axa, ayb - aya
        n1x, n1y = -wa * ny, wa * nx
        n2x, n2y = -aa * ny - wa * wa * nx, aa * nx - wa * wa * ny
        out[2 * nr + 2 * k] = (
            tx[il] * dx
            + ty[il] * dy
            + 3 * (n2x * d1x + n2y * d1y)
            + 3 * (n1x * d2x + n1y * d2y)
            + nx * (tx[ib] - tx[ia])
            + ny * (ty[ib] - ty[ia])
        )


@njit(**_OPT)
def _derivatives(
    q, gidx, gloc, nr, npr, rr, rp, rc, T, P, Ap, Nl, order,
    q1, q2, q3, R, M, Bt, piv, u, c, x, g, w,
):  # fmt: skip
    """The first ``order`` derivatives of the poses at a closed pose from the factors of
    its Jacobian (``Mechanism._derivs``)."""
    nb, m = P.size, g.size
    g[:] = 0.0
    g[m - 1] = -1.0
    _solve(g, x, rr, rp, rc, T, P, Ap, Nl, R, M, Bt, piv, u, c)
    for b in range(nb):
        for k in range(3):
            q1[b, k] = x[3 * b + k]
    if order < 2:
        return
    _gamma(q, q1, gidx, gloc, nr, npr, g, w)
    _solve(g, x, rr, rp, rc, T, P, Ap, Nl, R, M, Bt, piv, u, c)
    for b in range(nb):
        for k in range(3):
            q2[b, k] = -x[3 * b + k]
    if order < 3:
        return
    _gamma3(q, q1, q2, gidx, gloc, nr, npr, g, w)
    _solve(g, x, rr, rp, rc, T, P, Ap, Nl, R, M, Bt, piv, u, c)
    for b in range(nb):
        for k in range(3):
            q3[b, k] = -x[3 * b + k]


@njit(**_OPT)
def closure(
    q, psi, psi_ref, gidx, gloc, ra, rb, pa, pb, ic, nr, npr,
    rr, rp, rc, T, P, Ap, Nl, tol, maxit, chord, order,
):  # fmt: skip
    """Batched Newton from the poses ``q`` (N, n_bodies, 3) at the angles ``psi`` (N,) as
    ``Mechanism._newton``: a full step, ``chord`` steps with its factors, then full
    steps, all angles together until all have converged (at most ``maxit`` steps);
    then the first ``order`` (0 to 3) derivatives of the poses at the solution.
    ``tol < 0``: exactly ``maxit`` full steps (a complex step from the real solution).

    Returns ``(q, q1, q2, q3, J, converged, iterations, hadamard, sign)``.
    """
    N, nb = q.shape[0], q.shape[1]
    n, m = 3 * nb, 2 * nr + 2 * npr + 1
    dt = q.dtype
    nt = T.size
    qo = q.copy()
    q1 = np.zeros_like(q)
    q2 = np.zeros_like(q)
    q3 = np.zeros_like(q)
    Jo = np.zeros((N, m, n), dtype=dt)
    F = np.zeros((N, m), dtype=dt)
    ok = np.zeros(N, dtype=np.bool_)
    bad = np.zeros(N, dtype=np.bool_)
    had = np.zeros(N)
    sgn = np.zeros(N)
    R = np.zeros((N, nb, nb), dtype=dt)
    M = np.zeros((N, nt, nb), dtype=dt)
    Bt = np.zeros((N, rp.size, nt), dtype=dt)
    piv = np.zeros((N, nb), dtype=np.int64)
    u = np.zeros(nt, dtype=dt)
    c = np.zeros(nb, dtype=dt)
    x = np.zeros(n, dtype=dt)
    g = np.zeros(m, dtype=dt)
    w = np.zeros((14, max(gidx.size, nb + 1)), dtype=dt)
    have = False
    nchord = 0
    it = 0
    while True:
        use_chord = have and nchord < chord
        every = True
        for i in range(N):
            Fi = F[i]
            _phi_jac(
                qo[i], psi[i], psi_ref, gidx, gloc, ra, rb, pa, pb, ic, nr, npr,
                Fi, Jo[i], not use_chord, w,
            )  # fmt: skip
            res = 0.0
            for r in range(m):
                v = abs(Fi[r])
                if not v <= res:  # NaN propagates
                    res = v
            ok[i] = res <= tol
            every = every and ok[i]
        if every or it == maxit:
            if use_chord:
                for i in range(N):
                    _phi_jac(
                        qo[i], psi[i], psi_ref, gidx, gloc, ra, rb, pa, pb, ic, nr, npr,
                        F[i], Jo[i], True, w,
                    )  # fmt: skip
            break
        if use_chord:
            nchord += 1
        else:
            for i in range(N):
                _, sg = _factor(Jo[i], rr, rp, rc, T, P, Ap, Nl, R[i], M[i], Bt[i], piv[i], False)
                bad[i] = sg == 0.0
            have = True
        for i in range(N):
            if bad[i]:  # an exactly singular matrix: no step
                qo[i, :, :] = np.nan
                continue
            _solve(F[i], x, rr, rp, rc, T, P, Ap, Nl, R[i], M[i], Bt[i], piv[i], u, c)
            for b in range(nb):
                for k in range(3):
                    qo[i, b, k] -= x[3 * b + k]
        it += 1
    for i in range(N):
        h, sg = _factor(Jo[i], rr, rp, rc, T, P, Ap, Nl, R[i], M[i], Bt[i], piv[i], True)
        had[i], sgn[i] = h, sg
        if sg == 0.0:
            ok[i] = False
            continue
        if order >= 1:
            _derivatives(
                qo[i], gidx, gloc, nr, npr, rr, rp, rc, T, P, Ap, Nl, order,
                q1[i], q2[i], q3[i], R[i], M[i], Bt[i], piv[i], u, c, x, g, w,
            )  # fmt: skip
    its = np.full(N, it, dtype=np.int64)
    return qo, q1, q2, q3, Jo, ok, its, had, sgn


@njit(**_OPT)
def _hermite_seed(psi, nodes, nq, nq1, nq2, nq3, H, ic, pred):
    """The septic Hermite predictor at one real angle (``Mechanism._seed``); returns
    ``min(t, 1 - t) dh``, the distance to the nearer node."""
    two_pi = 2 * np.pi
    p0 = nodes[0]
    wrapped = p0 + (psi - p0) % two_pi
    nn = nodes.size
    k = np.searchsorted(nodes, wrapped) - 1
    k = min(max(k, 0), nn - 2)
    dh = nodes[k + 1] - nodes[k]
    t = (wrapped - nodes[k]) / dh
    wt = np.zeros(8)
    tp = 1.0
    for j in range(8):
        for i in range(8):
            wt[i] += tp * H[j, i]
        tp *= t
    h1, h2 = dh, dh * dh
    h3 = h2 * dh
    for b in range(pred.shape[0]):
        for c in range(3):
            pred[b, c] = (
                wt[0] * nq[k, b, c]
                + wt[1] * (h1 * nq1[k, b, c])
                + wt[2] * (h2 * nq2[k, b, c])
                + wt[3] * (h3 * nq3[k, b, c])
                + wt[4] * nq[k + 1, b, c]
                + wt[5] * (h1 * nq1[k + 1, b, c])
                + wt[6] * (h2 * nq2[k + 1, b, c])
                + wt[7] * (h3 * nq3[k + 1, b, c])
            )
    pred[ic - 1, 2] -= psi - wrapped
    return min(t, 1 - t) * dh


@njit(**_OPT)
def solve_fresh(
    psi, nodes, nq, nq1, nq2, nq3, H, psi_ref, gidx, gloc, ra, rb, pa, pb, ic, nr, npr,
    rr, rp, rc, T, P, Ap, Nl, tol, maxit, chord, order, scale,
):  # fmt: skip
    """Real angles ``psi`` (N,) solved from the continuation nodes: the Hermite predictor,
    Newton (one full and ``chord`` chord steps, then full steps) and the derivatives to
    ``order``. Returns ``(q, q1, q2, q3, J, converged, hadamard, sign, jump, step)``
    with ``jump`` the largest scaled distance of the solution from its predictor and
    ``step`` the distance of the predictor's angle from the nearer node."""
    N = psi.size
    nb = nq.shape[1]
    pred = np.zeros((N, nb, 3))
    step = np.zeros(N)
    for i in range(N):
        step[i] = _hermite_seed(psi[i], nodes, nq, nq1, nq2, nq3, H, ic, pred[i])
    q, q1, q2, q3, J, ok, _, had, sgn = closure(
        pred, psi, psi_ref, gidx, gloc, ra, rb, pa, pb, ic, nr, npr,
        rr, rp, rc, T, P, Ap, Nl, tol, maxit, chord, order,
    )  # fmt: skip
    jump = np.zeros(N)
    for i in range(N):
        big = 0.0
        for b in range(nb):
            for c in range(3):
                v = abs(q[i, b, c] - pred[i, b, c]) * scale[c]
                if not v <= big:
                    big = v
        jump[i] = big
    return q, q1, q2, q3, J, ok, had, sgn, jump, step


@njit(**_OPT)
def dynamics(
    J, q, q1, q2, wd, wdd, Fp, Qx, mass, grav, bsl, ls, gidx, gloc, ra, rb, pa, pb, nr, npr,
    rr, rp, rc, T, P, Ap, Nl, mu_r, mu_p, friction, tol, maxit,
):  # fmt: skip
    """Inverse dynamics at each angle (``Mechanism._dynamics``): the applied forces
    (gravity ``grav`` along ``-y``, the process force ``Fp`` along ``+y`` at the point
    ``ls`` of body ``bsl``, the other loads ``Qx`` (N, n_bodies + 1, 3)), the Lagrange
    multipliers ``J^T lam = Q - M q_tt + Q_f(lam)`` with the Coulomb friction
    ``Q_f = C |R(lam)|`` of ``Mechanism._friction_solve`` found by its fixed point
    ``lam = lam_0 + K |R(lam)|`` (``friction``), iterated over all angles together
    until all have converged, and the friction terms.

    Returns ``(lam, m_a, f_b, power, iterations, status, change, energies)``: ``m_a``
    the friction moments on the pins' ``a`` bodies (N, nr), ``f_b`` the guide friction
    forces on the sliders along the axis (N, npr), ``power`` the friction power (N,);
    ``status`` 0 converged, 1 diverging, 2 not converged in ``maxit`` steps; ``change``
    the last relative change per angle; ``energies`` (7, N): kinetic energy and its
    rate, gravity's potential energy and its rate, ``q'^T M q'`` and its ``psi``
    derivative, the slide point's vertical velocity.
    """
    N, nb = q.shape[0], q.shape[1]
    n, m = 3 * nb, 2 * nr + 2 * npr + 1
    nk = nr + npr
    dt = J.dtype
    rhs0 = np.zeros((N, n), dtype=dt)
    en = np.zeros((7, N), dtype=dt)
    qd = np.zeros((N, nb, 3), dtype=dt)
    for i in range(N):
        w1, w2 = wd[i], wdd[i]
        ke = 0.0 * w1
        ker = 0.0 * w1
        pe = 0.0 * w1
        per = 0.0 * w1
        je = 0.0 * w1
        jd = 0.0 * w1
        ph = q[i, bsl - 1, 2]
        cs, sn = cs_cos(ph), cs_sin(ph)
        rxs, rys = cs * ls[0] - sn * ls[1], sn * ls[0] + cs * ls[1]
        fp = Fp[i]
        for b in range(nb):
            mgb = mass[b + 1, 0] * grav
            for k in range(3):
                vel = q1[i, b, k] * w1
                acc = q2[i, b, k] * w1 * w1 + q1[i, b, k] * w2
                qd[i, b, k] = vel
                md = mass[b + 1, k]
                f = Qx[i, b + 1, k] - mgb if k == 1 else Qx[i, b + 1, k]
                if b == bsl - 1:  # the process force at the slide point
                    if k == 0:
                        f += 0.0 * fp
                    elif k == 1:
                        f += fp
                    else:
                        f += rxs * fp - rys * (0.0 * fp)
                rhs0[i, 3 * b + k] = f - md * acc
                ke += md * (vel * vel)
                ker += md * (vel * acc)
                je += md * (q1[i, b, k] * q1[i, b, k])
                jd += md * (q1[i, b, k] * q2[i, b, k])
            pe += mgb * q[i, b, 1]
            per += mgb * qd[i, b, 1]
        en[0, i] = 0.5 * ke
        en[1, i] = ker
        en[2, i] = pe
        en[3, i] = per
        en[4, i] = je
        en[5, i] = 2 * jd
        en[6, i] = qd[i, bsl - 1, 1] + qd[i, bsl - 1, 2] * rxs
    lam = np.zeros((N, m), dtype=dt)
    lam0 = np.zeros((N, m), dtype=dt)
    fm = np.zeros((N, nr), dtype=dt)
    ff = np.zeros((N, npr), dtype=dt)
    fpow = np.zeros(N, dtype=dt)
    change = np.zeros(N)
    G = gidx.size
    R = np.zeros((nb, nb), dtype=dt)
    M = np.zeros((T.size, nb), dtype=dt)
    Bt = np.zeros((rp.size, T.size), dtype=dt)
    piv = np.zeros(nb, dtype=np.int64)
    z = np.zeros(nb, dtype=dt)
    v = np.zeros(T.size, dtype=dt)
    w = np.zeros((14, max(G, nb + 1)), dtype=dt)
    C = np.zeros((nk, n), dtype=dt)
    K = np.zeros((N, nk, m), dtype=dt)
    new = np.zeros(m, dtype=dt)
    mg = np.zeros(nk, dtype=dt)
    rel = np.zeros((N, nr), dtype=dt)
    vrel = np.zeros((N, npr), dtype=dt)
    scale = np.zeros(N)
    scale_im = np.zeros(N)
    for i in range(N):
        _factor(J[i], rr, rp, rc, T, P, Ap, Nl, R, M, Bt, piv, False)
        _solve_t(rhs0[i], lam0[i], rr, rp, rc, T, P, Ap, Nl, R, M, Bt, piv, z, v)
        lam[i, :] = lam0[i]
        if not friction:
            continue
        rx, ry, X, Y, xd, yd, om = w[0], w[1], w[2], w[3], w[4], w[5], w[6]
        _gather(q[i], gidx, gloc, rx, ry, X, Y, w[12], w[13])
        _rates(qd[i], gidx, xd, yd, om)
        C[:, :] = 0.0
        for k in range(nr):
            a, b = ra[k], rb[k]
            rel[i, k] = om[k] - om[nr + k]
            s = mu_r[k] * cs_sign(rel[i, k])
            if a > 0:
                C[k, 3 * (a - 1) + 2] -= s
            if b > 0:
                C[k, 3 * (b - 1) + 2] += s
        for k in range(npr):
            a, b = pa[k], pb[k]
            ia, ib, il = 2 * nr + k, 2 * nr + npr + k, 2 * nr + 2 * npr + k
            pxb, pyb = rx[ib], ry[ib]
            ux, uy = -ry[il], rx[il]
            wbx, wby = X[ib] + pxb, Y[ib] + pyb
            vbx = xd[ib] - om[ib] * pyb
            vby = yd[ib] + om[ib] * pxb
            vax = xd[ia] - om[ia] * (wby - Y[ia])
            vay = yd[ia] + om[ia] * (wbx - X[ia])
            vrel[i, k] = ux * (vbx - vax) + uy * (vby - vay)
            s = -mu_p[k] * cs_sign(vrel[i, k])
            fx, fy = s * ux, s * uy
            j = nr + k
            if b > 0:
                c = 3 * (b - 1)
                C[j, c] += fx
                C[j, c + 1] += fy
                C[j, c + 2] += pxb * fy - pyb * fx
            if a > 0:
                c = 3 * (a - 1)
                C[j, c] -= fx
                C[j, c + 1] -= fy
                C[j, c + 2] -= (wbx - X[ia]) * fy - (wby - Y[ia]) * fx
        for j in range(nk):
            _solve_t(C[j], K[i, j], rr, rp, rc, T, P, Ap, Nl, R, M, Bt, piv, z, v)
        sr = 0.0
        si = 0.0
        for r in range(m):
            sr = max(sr, abs(lam0[i, r].real))
            si = max(si, abs(lam0[i, r].imag))
        scale[i] = sr + 1e-300
        scale_im[i] = si + 1e-300
    status = np.zeros(N, dtype=np.int64)
    it = 0
    if friction:
        status[:] = 2
        while it < maxit:
            it += 1
            every = True
            diverging = False
            for i in range(N):
                cur = lam[i]
                for k in range(nr):
                    Rx, Ry = cur[2 * k], cur[2 * k + 1]
                    mg[k] = cs_sqrt(Rx * Rx + Ry * Ry)
                for k in range(npr):
                    mg[nr + k] = cs_abs(cur[2 * nr + 2 * k])
                ch = 0.0
                ch_im = 0.0
                for r in range(m):
                    s = lam0[i, r]
                    for j in range(nk):
                        s += K[i, j, r] * mg[j]
                    d = s - cur[r]
                    ch = max(ch, abs(d.real))
                    ch_im = max(ch_im, abs(d.imag))
                    new[r] = s
                cur[:] = new
                change[i] = ch / scale[i]
                conv = ch <= tol * scale[i] and ch_im <= tol * scale_im[i]
                if not ch <= 1e6 * scale[i]:
                    diverging = True
                    status[i] = 1
                else:
                    status[i] = 0 if conv else 2
                every = every and conv
            if diverging or every:
                break
        for i in range(N):
            cur = lam[i]
            p = 0.0 * cur[0]
            for k in range(nr):
                Rx, Ry = cur[2 * k], cur[2 * k + 1]
                mag = cs_sqrt(Rx * Rx + Ry * Ry)
                fm[i, k] = -mu_r[k] * mag * cs_sign(rel[i, k])
                p += mu_r[k] * mag * cs_abs(rel[i, k])
            for k in range(npr):
                nmag = cs_abs(cur[2 * nr + 2 * k])
                ff[i, k] = -mu_p[k] * nmag * cs_sign(vrel[i, k])
                p += mu_p[k] * nmag * cs_abs(vrel[i, k])
            fpow[i] = p
    its = np.full(N, it, dtype=np.int64)
    return lam, fm, ff, fpow, its, status, change, en
