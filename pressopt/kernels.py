"""Compiled kernel of the crank–slider press's inverse dynamics (numba).

The formulas are those of :mod:`pressopt.dynamics` (its module docstring
derives them), written per crank angle so that numba compiles them to one loop
over designs, angles and stations: the Coulomb friction fixed point runs per
point until that point has converged, and nothing is allocated per iteration.
The kernel is generic in the number type, so numba compiles one version for
real and one for complex designs and the complex step stays exact.

Imported lazily (the first inverse dynamics of a crank–slider press) so that
``import pressopt`` does not import numba; compiled versions are cached on disk.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["drive_forces", "N_STATION_FIELDS", "N_SHAFT_FIELDS", "STATION_FIELDS",
           "SHAFT_FIELDS"]

#: per station: ``out[k, s, b, j]`` with ``k`` one of these
STATION_FIELDS = ("torque", "Rx", "Ry", "Bx", "By", "Ox", "Oy", "friction_power",
                  "process_force", "X", "X1", "X2", "sin_psi", "cos_psi", "b1", "b2")
#: the shaft: sums over the stations plus the main bearing and the flywheel
SHAFT_FIELDS = ("torque", "Ox", "Oy", "friction_power", "main_bearing_friction_power")
N_STATION_FIELDS = len(STATION_FIELDS)
N_SHAFT_FIELDS = len(SHAFT_FIELDS)


@njit(cache=True, inline="always")
def _sign(x):
    """Sign of the real part (the complex step never flips a sign)."""
    v = x.real
    if v > 0.0:
        return 1.0
    if v < 0.0:
        return -1.0
    return 0.0


@njit(cache=True, inline="always")
def _load_force(h, knots, coef, n_knots):
    """A PCHIP load profile at height ``h``, as :meth:`ProcessLoad._eval` (``nu = 0``)."""
    hr = h.real
    if n_knots == 0:
        return 0.0 * h
    # idx = clip(searchsorted(knots, hr, "right") - 1, 0, n_knots - 2)
    idx = 0
    while idx < n_knots - 2 and knots[idx + 1] <= hr:
        idx += 1
    dx = h - knots[idx]
    val = ((coef[0, idx] * dx + coef[1, idx]) * dx + coef[2, idx]) * dx + coef[3, idx]
    if hr >= knots[0] - 1e-12 and hr <= knots[n_knots - 1]:
        return val
    return 0.0 * val


@njit(cache=True)
def drive_forces(theta, wd, wdd, design, par, index, knots, coef, n_knots, tol, max_iter,
                 out, shaft):
    """Inverse dynamics of every station of a crank–slider press, in place.

    Parameters
    ----------
    theta, wd, wdd : (B, n) arrays
        Station-0 crank angle from TDC [rad], crank speed [rad/s] and acceleration
        [rad/s^2] of ``B`` designs at ``n`` angles.
    design : (B, 11) array
        Per design ``r, l, e, psi_tdc, x_bdc, phi, m_c, m_r, c_c, J_c, J_r``.
    par : (11,) array
        ``m_s, f_r, mu_A, rho_A, mu_B, rho_B, mu_g, mu_O, rho_O, flywheel, g``.
    index : (S,) array
        Phase index of each station (its throw leads station 0 by ``index phi``).
    knots, coef, n_knots : (S, K), (S, 4, K - 1), (S,) arrays
        Each station's load profile (``n_knots = 0``: no load).
    tol, max_iter : float, int
        The friction fixed point ends at a point once the change of the reaction
        magnitudes is below ``tol`` times the station's largest frictionless
        reactions (real parts; imaginary parts against their own scale).
    out : (N_STATION_FIELDS, S, B, n) array
    shaft : (N_SHAFT_FIELDS, B, n) array

    Returns
    -------
    iterations : (S,) int array
        Most friction iterations at any point of each station; ``max_iter + 1``
        where a point did not converge.
    """
    nb, n = theta.shape
    ns = index.shape[0]
    m_s, f_r = par[0], par[1]
    mu_A, rho_A, mu_B, rho_B, mu_g = par[2], par[3], par[4], par[5], par[6]
    mu_O, rho_O, flywheel, g = par[7], par[8], par[9], par[10]
    frictionless = (mu_A * rho_A == 0.0 and mu_B * rho_B == 0.0 and mu_g == 0.0)
    iterations = np.zeros(ns, dtype=np.int64)
    # lever arms and signs of one point, reused by the fixed point
    for b in range(nb):
        r, l, e, psi_tdc, x_bdc, phi = (design[b, 0], design[b, 1], design[b, 2],
                                        design[b, 3], design[b, 4], design[b, 5])
        m_c, m_r, c_c, J_c, J_r = (design[b, 6], design[b, 7], design[b, 8], design[b, 9],
                                   design[b, 10])
        for s in range(ns):
            off = index[s] * phi
            # pass 1: kinematics, load, frictionless reactions; the station's scales
            scale = 1e-300
            scale_im = 1e-300
            big_A = 0.0
            big_B = 0.0
            big_A_im = 0.0
            big_B_im = 0.0
            for j in range(n):
                w_d, w_dd = wd[b, j], wdd[b, j]
                psi = theta[b, j] + off + psi_tdc
                sp, cp = np.sin(psi), np.cos(psi)
                # pin_height_derivatives(order=2), term by term
                rs, rc = r * sp, r * cp
                u0 = rs - e
                w0 = np.sqrt(l * l - u0 * u0)
                inv_w = 1.0 / w0
                w1 = -(u0 * rc) * inv_w
                w2 = (-(u0 * -rs) - rc * rc - w1 * w1) * inv_w
                X, X1, X2 = w0 + rc, w1 + -rs, w2 + -rc
                # CrankSlider.rod_angle
                ur = r * sp - e
                u1r, u2r = r * cp, -r * sp
                wr = np.sqrt(l * l - ur * ur)
                w1r = -ur * u1r / wr
                b1 = u1r / wr
                b2 = (u2r * wr - u1r * w1r) / (wr * wr)
                vB = X1 * w_d
                height = X - x_bdc
                if _sign(vB) < 0:
                    Fp = _load_force(height, knots[s], coef[s], n_knots[s])
                else:
                    Fp = 0.0 * height
                out[0, s, b, j] = 0.0 * X
                out[8, s, b, j] = Fp
                out[9, s, b, j] = X
                out[10, s, b, j] = X1
                out[11, s, b, j] = X2
                out[12, s, b, j] = sp
                out[13, s, b, j] = cp
                out[14, s, b, j] = b1
                out[15, s, b, j] = b2
                Rx, Ry, Bx, By = _reactions(r, e, m_c, m_r, c_c, J_r, m_s, f_r, mu_A, rho_A,
                                            mu_B, rho_B, mu_g, g, sp, cp, X, X1, X2, b1, b2,
                                            w_d, w_dd, Fp, 0.0 * X, 0.0 * X, 0.0 * X)
                out[1, s, b, j], out[2, s, b, j] = Rx, Ry
                out[3, s, b, j], out[4, s, b, j] = Bx, By
                nA = np.sqrt(Rx * Rx + Ry * Ry)
                nB = np.sqrt(Bx * Bx + By * By)
                big_A = max(big_A, abs(nA.real))
                big_B = max(big_B, abs(nB.real))
                big_A_im = max(big_A_im, abs(nA.imag))
                big_B_im = max(big_B_im, abs(nB.imag))
            scale += big_A + big_B
            scale_im += big_A_im + big_B_im
            # pass 2: the friction fixed point per point, then the crank
            for j in range(n):
                w_d, w_dd = wd[b, j], wdd[b, j]
                sp, cp = out[12, s, b, j], out[13, s, b, j]
                X, X1, X2 = out[9, s, b, j], out[10, s, b, j], out[11, s, b, j]
                b1, b2 = out[14, s, b, j], out[15, s, b, j]
                Rx, Ry = out[1, s, b, j], out[2, s, b, j]
                Bx, By = out[3, s, b, j], out[4, s, b, j]
                if not frictionless:
                    # The reactions are affine in the friction magnitudes (|R_A|, |R_B|,
                    # |N|) = (a, b_, n_): By = By0 + mu_g s_v n_ and Bx = Bx0 + ca a + cb b_
                    # + (dBx - dAx) / den (By - By0), R = B + (kx, ky). With sigma the sign
                    # of Bx, n_ = sigma Bx gives Bx in closed form, so the fixed point runs on
                    # (a, b_) alone (a contraction of order mu rho / l).
                    u = r * sp - e
                    w = X - r * cp
                    den = w  # dBy - dAy
                    bd = b1 * w_d
                    s_A = _sign(-w_d - bd)
                    s_B = _sign(bd)
                    s_v = _sign(X1 * w_d)
                    kx, ky = Rx - Bx, Ry - By  # m_r aG (+ m_r g): friction-free
                    dn = mu_g * s_v  # dBy / dn_
                    gam = -u / den * dn  # dBx / dn_ through By
                    ca = -(mu_A * rho_A * s_A) / den
                    cb = (mu_B * rho_B * s_B) / den
                    Bx0, By0 = Bx, By
                    a_ = np.sqrt(Rx * Rx + Ry * Ry)
                    b_ = np.sqrt(Bx * Bx + By * By)
                    it = 0
                    while True:
                        it += 1
                        q = Bx0 + ca * a_ + cb * b_
                        sig = _sign(q)
                        Bx = q / (1.0 - sig * gam)
                        By = By0 + dn * (sig * Bx)
                        Rx, Ry = Bx + kx, By + ky
                        nA = np.sqrt(Rx * Rx + Ry * Ry)
                        nB = np.sqrt(Bx * Bx + By * By)
                        dA, dB = nA - a_, nB - b_
                        change = max(abs(dA.real), abs(dB.real))
                        change_im = max(abs(dA.imag), abs(dB.imag))
                        a_, b_ = nA, nB
                        own_im = abs(nA.imag) + abs(nB.imag)
                        if change <= tol * scale and change_im <= tol * max(scale_im, own_im):
                            break
                        if it > max_iter:
                            break
                    # the reactions of the converged magnitudes
                    q = Bx0 + ca * a_ + cb * b_
                    sig = _sign(q)
                    Bx = q / (1.0 - sig * gam)
                    By = By0 + dn * (sig * Bx)
                    Rx, Ry = Bx + kx, By + ky
                    if it > iterations[s]:
                        iterations[s] = it
                rs, rc = r * sp, r * cp
                Ax, Ay = rs, rc
                aAx = -Ax * w_d**2 + r * cp * w_dd
                aAy = -Ay * w_d**2 - r * sp * w_dd
                aCx, aCy = (c_c / r) * aAx, (c_c / r) * aAy
                bd = b1 * w_d
                vB = X1 * w_d
                absA = np.sqrt(Rx * Rx + Ry * Ry)
                absB = np.sqrt(Bx * Bx + By * By)
                absN = np.sqrt(Bx * Bx)
                s_A = _sign(-w_d - bd)
                M_A_crank = -mu_A * rho_A * absA * s_A
                Ox = m_c * aCx + Rx
                Oy = m_c * aCy + Ry + m_c * g
                T = J_c * w_dd - (Ax * Ry - Ay * Rx) - m_c * g * (c_c / r) * Ax + M_A_crank
                rel_A = np.sqrt((-w_d - bd) ** 2)
                fpow = (mu_A * rho_A * absA * rel_A + mu_B * rho_B * absB * np.sqrt(bd * bd)
                        + mu_g * absN * np.sqrt(vB * vB))
                out[0, s, b, j] = T
                out[1, s, b, j], out[2, s, b, j] = Rx, Ry
                out[3, s, b, j], out[4, s, b, j] = Bx, By
                out[5, s, b, j], out[6, s, b, j] = Ox, Oy
                out[7, s, b, j] = fpow
        # the shaft: station sums, main-bearing friction, flywheel
        for j in range(n):
            w_d, w_dd = wd[b, j], wdd[b, j]
            T = 0.0 * out[0, 0, b, j]
            Ox = 0.0 * T
            Oy = 0.0 * T
            fpow = 0.0 * T
            for s in range(ns):
                T = T + out[0, s, b, j]
                Ox = Ox + out[5, s, b, j]
                Oy = Oy + out[6, s, b, j]
                fpow = fpow + out[7, s, b, j]
            load = np.sqrt(Ox * Ox + Oy * Oy)
            t_fric = mu_O * rho_O * load * _sign(w_d)
            mb = mu_O * rho_O * load * np.sqrt(w_d * w_d)
            shaft[0, b, j] = T + t_fric + flywheel * w_dd
            shaft[1, b, j] = Ox
            shaft[2, b, j] = Oy
            shaft[3, b, j] = mb + fpow
            shaft[4, b, j] = mb
    return iterations


@njit(cache=True, inline="always")
def _reactions(r, e, m_c, m_r, c_c, J_r, m_s, f_r, mu_A, rho_A, mu_B, rho_B, mu_g, g, sp, cp,
               X, X1, X2, b1, b2, w_d, w_dd, Fp, absA, absB, absN):
    """Pin reactions ``R_A, R_B`` for given friction-moment magnitudes (``solve`` of
    :func:`pressopt.dynamics.station_dynamics`)."""
    rs, rc = r * sp, r * cp
    aAx = -rs * w_d**2 + r * cp * w_dd
    aAy = -rc * w_d**2 - r * sp * w_dd
    aB = X2 * w_d**2 + X1 * w_dd
    aGx = (1 - f_r) * aAx
    aGy = (1 - f_r) * aAy + f_r * aB
    bd = b1 * w_d
    bdd = b2 * w_d**2 + b1 * w_dd
    u = r * sp - e
    w = X - r * cp
    dAx, dAy = f_r * u, -f_r * w
    dBx, dBy = -(1 - f_r) * u, (1 - f_r) * w
    s_A = _sign(-w_d - bd)
    s_B = _sign(bd)
    s_v = _sign(X1 * w_d)
    fg = -mu_g * absN * s_v
    M_rod = mu_A * rho_A * absA * s_A - mu_B * rho_B * absB * s_B
    By = m_s * (aB + g) - Fp - fg
    Bx = (J_r * bdd - M_rod - dAx * (m_r * aGy + m_r * g + By) + dAy * m_r * aGx
          + dBx * By) / (dBy - dAy)
    Rx = m_r * aGx + Bx
    Ry = m_r * aGy + m_r * g + By
    return Rx, Ry, Bx, By


@njit(cache=True)
def legendre_stationary(coef, t0, iters):
    """Newton on ``p'(t) = 0`` for Legendre series ``p`` (rows of ``coef``), from ``t0``.

    ``coef``: (m, g) real coefficients of the derivative ``p'`` (a series of degree
    ``g - 1``); each row's iterate stays in ``[-1, 1]`` and a zero second
    derivative stops its step. ``P_k`` by the three-term recurrence and
    ``P_k' = P_{k-2}' + (2k - 1) P_{k-1}``, so ``p'`` and ``p''`` cost one pass.
    """
    m, g = coef.shape
    out = t0.copy()
    for i in range(m):
        t = out[i]
        for _ in range(iters):
            p_prev, p = 1.0, t  # P_0, P_1
            dp_prev, dp = 0.0, 1.0  # P_0', P_1'
            d1 = coef[i, 0]
            d2 = 0.0
            if g > 1:
                d1 += coef[i, 1] * t
                d2 += coef[i, 1]
            for k in range(2, g):
                p_next = ((2 * k - 1) * t * p - (k - 1) * p_prev) / k
                dp_next = dp_prev + (2 * k - 1) * p
                d1 += coef[i, k] * p_next
                d2 += coef[i, k] * dp_next
                p_prev, p = p, p_next
                dp_prev, dp = dp, dp_next
            if d2 != 0.0:
                t = t - d1 / d2
            t = min(max(t, -1.0), 1.0)
        out[i] = t
    return out
