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

__all__ = ["drive_forces", "kink_roots", "legendre_stationary", "N_STATION_FIELDS", "N_SHAFT_FIELDS", "STATION_FIELDS",
           "SHAFT_FIELDS"]

#: per station: ``out[k, s, b, j]`` with ``k`` one of these
STATION_FIELDS = ("torque", "Rx", "Ry", "Bx", "By", "Ox", "Oy", "friction_power",
                  "process_force", "X", "X1", "X2", "sin_psi", "cos_psi", "b1", "b2")
#: the shaft: sums over the stations plus the main bearing and the flywheel
SHAFT_FIELDS = ("torque", "Ox", "Oy", "friction_power", "main_bearing_friction_power")
N_STATION_FIELDS = len(STATION_FIELDS)
N_SHAFT_FIELDS = len(SHAFT_FIELDS)


@njit(cache=True)
def _sign(x):
    """Sign of the real part (the complex step never flips a sign)."""
    v = x.real
    if v > 0.0:
        return 1.0
    if v < 0.0:
        return -1.0
    return 0.0


@njit(cache=True)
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
def _station(design, par, psi, w_d, w_dd, knots, coef, n_knots, tol, max_iter):
    """One station at crank angle ``psi`` from the upward vertical: the fields of
    :data:`STATION_FIELDS` and the number of friction iterations (``max_iter + 1``: not
    converged).

    The fixed point ends once the change of the reaction magnitudes is below ``tol``
    times the sum of the reaction components' magnitudes (real parts; the imaginary
    parts of a complex step against their own sum), the scale of their rounding.
    """
    r, l, e, x_bdc = design[0], design[1], design[2], design[4]
    m_c, m_r, c_c, J_c, J_r = design[6], design[7], design[8], design[9], design[10]
    m_s, f_r = par[0], par[1]
    mu_A, rho_A, mu_B, rho_B, mu_g = par[2], par[3], par[4], par[5], par[6]
    g = par[10]
    sp, cp = np.sin(psi), np.cos(psi)
    # pin_height_derivatives(order=2) and CrankSlider.rod_angle, term by term
    rs, rc = r * sp, r * cp
    u = rs - e
    w0 = np.sqrt(l * l - u * u)
    inv_w = 1.0 / w0
    w1 = -(u * rc) * inv_w
    w2 = (-(u * -rs) - rc * rc - w1 * w1) * inv_w
    X, X1, X2 = w0 + rc, w1 + -rs, w2 + -rc
    b1 = rc / w0
    b2 = (-rs * w0 - rc * (-u * rc / w0)) / (w0 * w0)
    vB = X1 * w_d
    if _sign(vB) < 0:
        Fp = _load_force(X - x_bdc, knots, coef, n_knots)
    else:
        Fp = 0.0 * X
    # Newton–Euler (pressopt.dynamics): the reactions are affine in the friction
    # magnitudes (|R_A|, |R_B|, |N|) = (a, b_, n_): By = By0 + mu_g s_v n_ and
    # Bx = Bx0 + ca a + cb b_ + (dBx - dAx) / den (By - By0), R_A = R_B + (kx, ky)
    aAx = -rs * w_d**2 + r * cp * w_dd
    aAy = -rc * w_d**2 - r * sp * w_dd
    aB = X2 * w_d**2 + X1 * w_dd
    aGx = (1 - f_r) * aAx
    aGy = (1 - f_r) * aAy + f_r * aB
    bd = b1 * w_d
    bdd = b2 * w_d**2 + b1 * w_dd
    w = X - r * cp
    dAx, dAy = f_r * u, -f_r * w
    dBx, dBy = -(1 - f_r) * u, (1 - f_r) * w
    den = dBy - dAy
    s_A = _sign(-w_d - bd)
    s_B = _sign(bd)
    s_v = _sign(vB)
    By0 = m_s * (aB + g) - Fp
    Bx0 = (J_r * bdd - dAx * (m_r * aGy + m_r * g + By0) + dAy * m_r * aGx + dBx * By0) / den
    kx, ky = m_r * aGx, m_r * aGy + m_r * g
    Bx, By = Bx0, By0
    Rx, Ry = Bx + kx, By + ky
    it = 0
    if not (mu_A * rho_A == 0.0 and mu_B * rho_B == 0.0 and mu_g == 0.0):
        # with sigma the sign of Bx, n_ = sigma Bx puts Bx in closed form, so the fixed
        # point runs on (a, b_) alone: a contraction of order mu rho / l
        dn = mu_g * s_v  # dBy / dn_
        gam = (dBx - dAx) / den * dn  # dBx / dn_ through By
        ca = -(mu_A * rho_A * s_A) / den
        cb = (mu_B * rho_B * s_B) / den
        a_ = np.sqrt(Rx * Rx + Ry * Ry)
        b_ = np.sqrt(Bx * Bx + By * By)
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
            a_, b_ = nA, nB
            scale = abs(Rx.real) + abs(Ry.real) + abs(Bx.real) + abs(By.real)
            scale_im = abs(Rx.imag) + abs(Ry.imag) + abs(Bx.imag) + abs(By.imag)
            if (max(abs(dA.real), abs(dB.real)) <= tol * scale
                    and max(abs(dA.imag), abs(dB.imag)) <= tol * scale_im):
                break
            if it > max_iter:
                break
        q = Bx0 + ca * a_ + cb * b_  # the reactions of the converged magnitudes
        sig = _sign(q)
        Bx = q / (1.0 - sig * gam)
        By = By0 + dn * (sig * Bx)
        Rx, Ry = Bx + kx, By + ky
    absA = np.sqrt(Rx * Rx + Ry * Ry)
    absB = np.sqrt(Bx * Bx + By * By)
    absN = np.sqrt(Bx * Bx)
    aCx, aCy = (c_c / r) * aAx, (c_c / r) * aAy
    Ox = m_c * aCx + Rx
    Oy = m_c * aCy + Ry + m_c * g
    T = J_c * w_dd - (rs * Ry - rc * Rx) - m_c * g * (c_c / r) * rs - mu_A * rho_A * absA * s_A
    fpow = (mu_A * rho_A * absA * np.sqrt((-w_d - bd) ** 2) + mu_B * rho_B * absB
            * np.sqrt(bd * bd) + mu_g * absN * np.sqrt(vB * vB))
    return (T, Rx, Ry, Bx, By, Ox, Oy, fpow, Fp, X, X1, X2, sp, cp, b1, b2), it


@njit(cache=True)
def _shaft(par, w_d, w_dd, T, Ox, Oy, fpow):
    """Shaft torque, main-bearing friction power (of the summed station loads)."""
    mu_O, rho_O, flywheel = par[7], par[8], par[9]
    load = np.sqrt(Ox * Ox + Oy * Oy)
    return (T + mu_O * rho_O * load * _sign(w_d) + flywheel * w_dd,
            mu_O * rho_O * load * np.sqrt(w_d * w_d))


@njit(cache=True)
def drive_forces(theta, wd, wdd, design, par, index, knots, coef, n_knots, tol, max_iter,
                 out, shaft):
    """Inverse dynamics of every station of a crank–slider press, in place.

    Parameters
    ----------
    theta, wd, wdd : (B, n) arrays
        Station-0 crank angle from TDC [rad], crank speed [rad/s] and acceleration
        [rad/s^2] of ``B`` designs at ``n`` angles; ``wd`` and ``wdd`` may be (B, 1),
        one value per design.
    design : (B, 11) array
        Per design ``r, l, e, psi_tdc, x_bdc, phi, m_c, m_r, c_c, J_c, J_r``.
    par : (11,) array
        ``m_s, f_r, mu_A, rho_A, mu_B, rho_B, mu_g, mu_O, rho_O, flywheel, g``.
    index : (S,) array
        Phase index of each station (its throw leads station 0 by ``index phi``).
    knots, coef, n_knots : (S, K), (S, 4, K - 1), (S,) arrays
        Each station's load profile (``n_knots = 0``: no load).
    tol, max_iter : float, int
        Tolerance and iteration limit of the friction fixed point (:func:`_station`).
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
    per_angle_wd = wd.shape[1] > 1
    per_angle_wdd = wdd.shape[1] > 1
    iterations = np.zeros(ns, dtype=np.int64)
    for b in range(nb):
        psi_tdc, phi = design[b, 3], design[b, 5]
        for j in range(n):
            w_d = wd[b, j] if per_angle_wd else wd[b, 0]
            w_dd = wdd[b, j] if per_angle_wdd else wdd[b, 0]
            T = 0.0 * theta[b, j] * design[b, 0]
            Ox, Oy, fpow = T, T, T
            for s in range(ns):
                psi = theta[b, j] + index[s] * phi + psi_tdc
                fields, it = _station(design[b], par, psi, w_d, w_dd, knots[s], coef[s],
                                      n_knots[s], tol, max_iter)
                for k in range(16):
                    out[k, s, b, j] = fields[k]
                iterations[s] = max(iterations[s], it)
                T = T + fields[0]
                Ox = Ox + fields[5]
                Oy = Oy + fields[6]
                fpow = fpow + fields[7]
            torque, mb = _shaft(par, w_d, w_dd, T, Ox, Oy, fpow)
            shaft[0, b, j] = torque
            shaft[1, b, j] = Ox
            shaft[2, b, j] = Oy
            shaft[3, b, j] = mb + fpow
            shaft[4, b, j] = mb
    return iterations


@njit(cache=True)
def _kink_signal(which, x, w_d, design, par, index, knots, coef, n_knots, tol, max_iter):
    """Signal ``which`` at station-0 angle ``x``, constant speed ``w_d``: 0 the shaft
    torque, ``k + 1`` station ``k``'s guide force ``N = -Bx``; and an iteration flag."""
    ns = index.shape[0]
    T = 0.0 * x * design[0]
    Ox, Oy = T, T
    worst = 0
    for s in range(ns):
        if which > 0 and s != which - 1:
            continue
        psi = x + index[s] * design[5] + design[3]
        fields, it = _station(design, par, psi, w_d, 0.0 * w_d, knots[s], coef[s],
                              n_knots[s], tol, max_iter)
        worst = max(worst, it)
        if which > 0:
            return -fields[3], worst
        T = T + fields[0]
        Ox = Ox + fields[5]
        Oy = Oy + fields[6]
    return _shaft(par, w_d, 0.0 * w_d, T, Ox, Oy, T)[0], worst


@njit(cache=True)
def kink_roots(lo, hi, which, wd, design, par, index, knots, coef, n_knots, tol, max_iter,
               root_tol, iters):
    """Roots of the kink signals in brackets ``[lo, hi]`` (B, m) by the Illinois method.

    Regula falsi with the Illinois modification (Dowell & Jarratt 1971, BIT 11), each
    bracket until its step or its width is below ``root_tol`` (at most ``iters``
    steps); ``which`` (B, m) names each bracket's signal (:func:`_kink_signal`) and
    ``wd`` (B,) the crank speed. An empty bracket (``lo == hi``) returns ``lo``.
    Returns the roots and the most friction iterations of any evaluation.
    """
    nb, m = lo.shape
    roots = lo.copy()
    worst = 0
    for b in range(nb):
        for i in range(m):
            a, c = lo[b, i], hi[b, i]
            if a == c:
                continue
            k = which[b, i]
            fa, it = _kink_signal(k, a, wd[b], design[b], par, index, knots, coef, n_knots,
                                  tol, max_iter)
            worst = max(worst, it)
            fc, it = _kink_signal(k, c, wd[b], design[b], par, index, knots, coef, n_knots,
                                  tol, max_iter)
            worst = max(worst, it)
            side = 0.0
            x = a
            for _ in range(iters):
                d = 1.0 if fc == fa else fc - fa
                xn = min(max(c - fc * (c - a) / d, a), c)
                done = abs(xn - x) <= root_tol or c - a <= root_tol
                x = xn
                if done:
                    break
                fx, it = _kink_signal(k, x, wd[b], design[b], par, index, knots, coef,
                                      n_knots, tol, max_iter)
                worst = max(worst, it)
                left = _sign(fx) == _sign(fa)  # the root is in [x, c]
                # Illinois: halve the retained end's value when the same end is kept twice
                if left:
                    if side > 0:
                        fc = 0.5 * fc
                    a, fa = x, fx
                    side = 1.0
                else:
                    if side < 0:
                        fa = 0.5 * fa
                    c, fc = x, fx
                    side = -1.0
                if fx == 0:
                    a, c = x, x
            roots[b, i] = x
    return roots, worst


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
