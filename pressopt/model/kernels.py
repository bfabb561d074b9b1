"""Compiled kernel of the crank–slider press's inverse dynamics (numba).

The formulas are those of :mod:`pressopt.model.dynamics` (its module docstring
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
from numba import njit, types
from numba.extending import overload

__all__ = [
    "drive_forces",
    "kink_roots",
    "legendre_stationary",
    "cumulative_extremes",
    "cumulative_at",
    "N_STATION_FIELDS",
    "N_SHAFT_FIELDS",
    "STATION_FIELDS",
    "SHAFT_FIELDS",
]

#: per station: ``out[k, s, b, j]`` with ``k`` one of these
STATION_FIELDS = (
    "torque",
    "Rx",
    "Ry",
    "Bx",
    "By",
    "Ox",
    "Oy",
    "friction_power",
    "process_force",
    "X",
    "X1",
    "X2",
    "sin_psi",
    "cos_psi",
    "b1",
    "b2",
)
#: the shaft: sums over the stations plus the main bearing and the flywheel
SHAFT_FIELDS = ("torque", "Ox", "Oy", "friction_power", "main_bearing_friction_power")
N_STATION_FIELDS = len(STATION_FIELDS)
N_SHAFT_FIELDS = len(SHAFT_FIELDS)


@njit(cache=True, error_model="numpy")
def cs_sign(x):
    """Sign of the real part (the complex step never flips a sign)."""
    v = x.real
    if v > 0.0:
        return 1.0
    if v < 0.0:
        return -1.0
    return 0.0


# ----- complex-step arithmetic ---------------------------------------------------------
# A complex step perturbs by i h with h = 1e-30, so the imaginary parts are tangents: for
# z = x + i y with |y| << |x| (and |y| < 1e-8 for sin and cos), f(z) = f(x) + i y f'(x)
# to rounding, the O(y^2) terms being far below it. These primitives compute that form
# (one real function and a product) instead of the general complex function; any other
# argument takes the general one. Real arguments are untouched.


def cs_sqrt(z):
    return np.sqrt(z)


def cs_sin(z):
    return np.sin(z)


def cs_cos(z):
    return np.cos(z)


def _inv(z):
    return 1.0 / z


def cs_abs(z):
    return np.sqrt(z * z)


@overload(cs_sqrt)
def _sqrt_impl(z):
    if isinstance(z, types.Complex):

        def impl(z):
            x, y = z.real, z.imag
            if x > 0.0 and abs(y) < 1e-8 * x:
                r = np.sqrt(x)
                return complex(r, 0.5 * y / r)
            return np.sqrt(z)

        return impl
    return lambda z: np.sqrt(z)


@overload(cs_sin)
def _sin_impl(z):
    if isinstance(z, types.Complex):

        def impl(z):
            if abs(z.imag) < 1e-8:
                return complex(np.sin(z.real), z.imag * np.cos(z.real))
            return np.sin(z)

        return impl
    return lambda z: np.sin(z)


@overload(cs_cos)
def _cos_impl(z):
    if isinstance(z, types.Complex):

        def impl(z):
            if abs(z.imag) < 1e-8:
                return complex(np.cos(z.real), -z.imag * np.sin(z.real))
            return np.cos(z)

        return impl
    return lambda z: np.cos(z)


@overload(cs_abs)
def _abs_impl(z):
    """``sqrt(z^2)``: ``|x|`` for real ``z``, ``z sign(Re z)`` (its analytic branch) for a
    complex step."""
    if isinstance(z, types.Complex):

        def impl(z):
            x = z.real
            if x > 0.0:
                return z
            if x < 0.0:
                return -z
            return np.sqrt(z * z)

        return impl
    return lambda z: abs(z)


@overload(_inv)
def _inv_impl(z):
    if isinstance(z, types.Complex):

        def impl(z):
            x, y = z.real, z.imag
            if x != 0.0 and abs(y) < 1e-8 * abs(x):
                r = 1.0 / x
                return complex(r, -y * r * r)
            return 1.0 / z

        return impl
    return lambda z: 1.0 / z


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy")
def _fixed_point(Bx0, By0, kx, ky, ca, cb, inv_p, inv_m, dn, tol, max_iter):
    """The friction magnitudes ``(|R_A|, |R_B|)`` of one point by the fixed point
    ``(a, b) = (|R_A(q)|, |R_B(q)|)``, ``q = Bx0 + ca a + cb b`` (see :func:`_station`),
    from the frictionless reactions; and the number of iterations (``max_iter + 1``: it
    did not converge). It ends once the change is below ``tol`` times the sum of the
    reaction components' magnitudes, the scale of their rounding."""
    Bx, By = Bx0, By0
    Rx, Ry = Bx + kx, By + ky
    a_ = np.sqrt(Rx * Rx + Ry * Ry)
    b_ = np.sqrt(Bx * Bx + By * By)
    it = 0
    while True:
        it += 1
        q = Bx0 + ca * a_ + cb * b_
        sig = cs_sign(q)
        Bx = q * (inv_p if sig > 0 else inv_m)
        By = By0 + dn * (sig * Bx)
        Rx, Ry = Bx + kx, By + ky
        nA = np.sqrt(Rx * Rx + Ry * Ry)
        nB = np.sqrt(Bx * Bx + By * By)
        change = max(abs(nA - a_), abs(nB - b_))
        a_, b_ = nA, nB
        if change <= tol * (abs(Rx) + abs(Ry) + abs(Bx) + abs(By)) or it > max_iter:
            return a_, b_, it


def _friction_magnitudes(Bx0, By0, kx, ky, ca, cb, inv_p, inv_m, dn, tol, max_iter):
    return _fixed_point(Bx0, By0, kx, ky, ca, cb, inv_p, inv_m, dn, tol, max_iter)


@overload(_friction_magnitudes)
def _friction_magnitudes_impl(Bx0, By0, kx, ky, ca, cb, inv_p, inv_m, dn, tol, max_iter):
    """Real points: the fixed point. Complex steps: the fixed point of the real parts,
    then the tangent (imaginary parts) ``t = g + J t`` in closed form, ``J`` the
    Jacobian of the map at the real fixed point and ``i g`` the imaginary part of the
    map there: implicit differentiation, equal to rounding to iterating in complex
    arithmetic (which converges to the same tangent at the same linear rate)."""
    if not isinstance(Bx0, types.Complex):

        def real(Bx0, By0, kx, ky, ca, cb, inv_p, inv_m, dn, tol, max_iter):
            return _fixed_point(Bx0, By0, kx, ky, ca, cb, inv_p, inv_m, dn, tol, max_iter)

        return real

    def impl(Bx0, By0, kx, ky, ca, cb, inv_p, inv_m, dn, tol, max_iter):
        a, b, it = _fixed_point(
            Bx0.real,
            By0.real,
            kx.real,
            ky.real,
            ca.real,
            cb.real,
            inv_p.real,
            inv_m.real,
            dn.real,
            tol,
            max_iter,
        )
        # the map at (a, b) in complex arithmetic (its imaginary part is g) ...
        q = Bx0 + ca * a + cb * b
        sig = cs_sign(q)
        inv = inv_p if sig > 0 else inv_m
        Bx = q * inv
        By = By0 + dn * (sig * Bx)
        Rx, Ry = Bx + kx, By + ky
        nA = cs_sqrt(Rx * Rx + Ry * Ry)
        nB = cs_sqrt(Bx * Bx + By * By)
        # ... and its Jacobian in (a, b) on the real parts
        bxa, bxb = (ca * inv).real, (cb * inv).real  # dBx/da, dBx/db (= dRx/d.)
        bya, byb = (dn * sig).real * bxa, (dn * sig).real * bxb  # dBy/d. (= dRy/d.)
        rxr, ryr, bxr, byr = Rx.real, Ry.real, Bx.real, By.real
        nar, nbr = nA.real, nB.real
        ia = 1.0 / nar if nar != 0.0 else 0.0
        ib = 1.0 / nbr if nbr != 0.0 else 0.0
        j11, j12 = (rxr * bxa + ryr * bya) * ia, (rxr * bxb + ryr * byb) * ia
        j21, j22 = (bxr * bxa + byr * bya) * ib, (bxr * bxb + byr * byb) * ib
        # (I - J) t = g
        m11, m12, m21, m22 = 1.0 - j11, -j12, -j21, 1.0 - j22
        det = m11 * m22 - m12 * m21
        ga, gb = nA.imag, nB.imag
        ta = (m22 * ga - m12 * gb) / det
        tb = (m11 * gb - m21 * ga) / det
        return complex(a, ta), complex(b, tb), it

    return impl


@njit(cache=True, error_model="numpy")
def _station(design, par, sp, cp, w_d, w_dd, knots, coef, n_knots, tol, max_iter, given):
    """One station at crank angle ``psi`` from the upward vertical (``sp, cp`` its sine and
    cosine): the fields of
    :data:`STATION_FIELDS` and the number of friction iterations (``max_iter + 1``: not
    converged).

    ``n_knots < 0``: the load is not a profile and ``given`` is its force here (computed
    outside the kernel).

    The fixed point ends once the change of the reaction magnitudes is below ``tol``
    times the sum of the reaction components' magnitudes (real parts; the imaginary
    parts of a complex step against their own sum), the scale of their rounding.
    """
    r, l, e, x_bdc = design[0], design[1], design[2], design[4]
    m_c, m_r, c_c, J_c, J_r = design[6], design[7], design[8], design[9], design[10]
    m_s, f_r = par[0], par[1]
    mu_A, rho_A, mu_B, rho_B, mu_g = par[2], par[3], par[4], par[5], par[6]
    g = par[10]
    # pin_height_derivatives(order=2) and CrankSlider.rod_angle, term by term
    rs, rc = r * sp, r * cp
    u = rs - e
    w0 = cs_sqrt(l * l - u * u)
    inv_w = _inv(w0)
    w1 = -(u * rc) * inv_w
    w2 = (-(u * -rs) - rc * rc - w1 * w1) * inv_w
    X, X1, X2 = w0 + rc, w1 + -rs, w2 + -rc
    b1 = rc * inv_w
    b2 = (-rs * w0 - rc * (-u * rc * inv_w)) * (inv_w * inv_w)
    vB = X1 * w_d
    if cs_sign(vB) < 0:
        Fp = given if n_knots < 0 else _load_force(X - x_bdc, knots, coef, n_knots)
    else:
        Fp = 0.0 * X
    # Newton–Euler (pressopt.model.dynamics): the reactions are affine in the friction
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
    inv_den = _inv(den)
    s_A = cs_sign(-w_d - bd)
    s_B = cs_sign(bd)
    s_v = cs_sign(vB)
    By0 = m_s * (aB + g) - Fp
    Bx0 = (J_r * bdd - dAx * (m_r * aGy + m_r * g + By0) + dAy * m_r * aGx + dBx * By0) * inv_den
    kx, ky = m_r * aGx, m_r * aGy + m_r * g
    Bx, By = Bx0, By0
    Rx, Ry = Bx + kx, By + ky
    it = 0
    if not (mu_A * rho_A == 0.0 and mu_B * rho_B == 0.0 and mu_g == 0.0):
        # with sigma the sign of Bx, n_ = sigma Bx puts Bx in closed form, so the fixed
        # point runs on (a, b_) alone: a contraction of order mu rho / l
        dn = mu_g * s_v  # dBy / dn_
        gam = (dBx - dAx) * inv_den * dn  # dBx / dn_ through By
        ca = -(mu_A * rho_A * s_A) * inv_den
        cb = (mu_B * rho_B * s_B) * inv_den
        inv_p, inv_m = _inv(1.0 - gam), _inv(1.0 + gam)  # 1 / (1 - sigma gam)
        a_, b_, it = _friction_magnitudes(Bx0, By0, kx, ky, ca, cb, inv_p, inv_m, dn, tol, max_iter)
        q = Bx0 + ca * a_ + cb * b_  # the reactions of the converged magnitudes
        sig = cs_sign(q)
        Bx = q * (inv_p if sig > 0 else inv_m)
        By = By0 + dn * (sig * Bx)
        Rx, Ry = Bx + kx, By + ky
    absA = cs_sqrt(Rx * Rx + Ry * Ry)
    absB = cs_sqrt(Bx * Bx + By * By)
    absN = cs_abs(Bx)
    c_r = c_c * _inv(r)
    aCx, aCy = c_r * aAx, c_r * aAy
    Ox = m_c * aCx + Rx
    Oy = m_c * aCy + Ry + m_c * g
    T = J_c * w_dd - (rs * Ry - rc * Rx) - m_c * g * c_r * rs - mu_A * rho_A * absA * s_A
    fpow = (
        mu_A * rho_A * absA * cs_abs(-w_d - bd)
        + mu_B * rho_B * absB * cs_abs(bd)
        + mu_g * absN * cs_abs(vB)
    )
    return (T, Rx, Ry, Bx, By, Ox, Oy, fpow, Fp, X, X1, X2, sp, cp, b1, b2), it


@njit(cache=True, error_model="numpy")
def _shaft(par, w_d, w_dd, T, Ox, Oy, fpow):
    """Shaft torque, main-bearing friction power (of the summed station loads)."""
    mu_O, rho_O, flywheel = par[7], par[8], par[9]
    load = cs_sqrt(Ox * Ox + Oy * Oy)
    return (
        T + mu_O * rho_O * load * cs_sign(w_d) + flywheel * w_dd,
        mu_O * rho_O * load * cs_abs(w_d),
    )


@njit(cache=True, error_model="numpy")
def drive_forces(
    theta, wd, wdd, design, par, index, knots, coef, n_knots, given, tol, max_iter, out, shaft
):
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
        Each station's load profile (``n_knots = 0``: no load; ``-1``: the force is given).
    given : (S, B, n) array
        The process force of the stations whose ``n_knots`` is -1 (down-stroke only).
    tol, max_iter : float, int
        Tolerance and iteration limit of the friction fixed point (:func:`_station`).
    out : (N_STATION_FIELDS, S, B, n) array
        Filled with each station's fields (:data:`STATION_FIELDS`) at every design and
        angle.
    shaft : (N_SHAFT_FIELDS, B, n) array
        Filled with the shaft's (:data:`SHAFT_FIELDS`): torque with main-bearing friction
        and flywheel [N m], main-bearing force ``Ox, Oy`` [N], all friction power and the
        main bearing's [W].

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
    lead_s = np.empty(ns, dtype=design.dtype)  # sin and cos of each station's psi - theta
    lead_c = np.empty(ns, dtype=design.dtype)
    for b in range(nb):
        psi_tdc, phi = design[b, 3], design[b, 5]
        for s in range(ns):
            lead = index[s] * phi + psi_tdc
            lead_s[s], lead_c[s] = cs_sin(lead), cs_cos(lead)
        for j in range(n):
            w_d = wd[b, j] if per_angle_wd else wd[b, 0]
            w_dd = wdd[b, j] if per_angle_wdd else wdd[b, 0]
            st, ct = cs_sin(theta[b, j]), cs_cos(theta[b, j])
            T = 0.0 * theta[b, j] * design[b, 0]
            Ox, Oy, fpow = T, T, T
            for s in range(ns):
                sp = st * lead_c[s] + ct * lead_s[s]  # sin(theta + lead)
                cp = ct * lead_c[s] - st * lead_s[s]
                fields, it = _station(
                    design[b],
                    par,
                    sp,
                    cp,
                    w_d,
                    w_dd,
                    knots[s],
                    coef[s],
                    n_knots[s],
                    tol,
                    max_iter,
                    given[s, b, j] if n_knots[s] < 0 else 0.0 * sp,
                )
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


@njit(cache=True, error_model="numpy")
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
        fields, it = _station(
            design,
            par,
            cs_sin(psi),
            cs_cos(psi),
            w_d,
            0.0 * w_d,
            knots[s],
            coef[s],
            n_knots[s],
            tol,
            max_iter,
            0.0 * psi,
        )
        worst = max(worst, it)
        if which > 0:
            return -fields[3], worst
        T = T + fields[0]
        Ox = Ox + fields[5]
        Oy = Oy + fields[6]
    return _shaft(par, w_d, 0.0 * w_d, T, Ox, Oy, T)[0], worst


@njit(cache=True, error_model="numpy")
def kink_roots(
    lo, hi, which, wd, design, par, index, knots, coef, n_knots, tol, max_iter, root_tol, iters
):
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
            fa, it = _kink_signal(
                k, a, wd[b], design[b], par, index, knots, coef, n_knots, tol, max_iter
            )
            worst = max(worst, it)
            fc, it = _kink_signal(
                k, c, wd[b], design[b], par, index, knots, coef, n_knots, tol, max_iter
            )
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
                fx, it = _kink_signal(
                    k, x, wd[b], design[b], par, index, knots, coef, n_knots, tol, max_iter
                )
                worst = max(worst, it)
                left = cs_sign(fx) == cs_sign(fa)  # the root is in [x, c]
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


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy")
def _legendre_series(t, c, n):
    """``sum_k c[k] P_k(t)`` for ``k < n`` by the three-term recurrence."""
    p_prev, p = 1.0 + 0.0 * t, t
    val = c[0] + 0.0 * t
    if n > 1:
        val += c[1] * t
    for k in range(2, n):
        p_next = ((2 * k - 1) * t * p - (k - 1) * p_prev) / k
        val += c[k] * p_next
        p_prev, p = p, p_next
    return val


@njit(cache=True, error_model="numpy")
def cumulative_extremes(coef, ic, half, start, t_fine, iters):
    """Where ``E(theta)`` of :class:`pressopt.model.press.CycleWork` is largest and smallest.

    ``coef`` (B, P, g): Legendre coefficients of ``E' = T - T_mean`` on each panel;
    ``ic`` (B, P, g + 1): of ``E``'s antiderivative part, so that on panel ``p``
    ``E = start[p] + half[p] sum_k ic[p, k] P_k(z)``, ``z`` in [-1, 1]. For the maximum
    and the minimum: the best of the fine points ``t_fine`` of every panel, then Newton on
    ``E' = 0`` from it (:func:`legendre_stationary`) on its panel and, from a panel end, on
    the neighbouring panel too (over empty panels, where breakpoints coincide), keeping the
    fine point when Newton does not improve on it (an extreme at a panel end, where
    ``E'`` jumps, is no zero of ``E'``). Returns panel indices and local coordinates,
    (B, 2) each: column 0 the maximum, column 1 the minimum.
    """
    nb, P, g = coef.shape
    nf = t_fine.shape[0]
    panel = np.zeros((nb, 2), dtype=np.int64)
    local = np.zeros((nb, 2))
    leg = np.zeros((nf, g + 1))  # P_k at the fine points
    for f in range(nf):
        leg[f, 0] = 1.0
        leg[f, 1] = t_fine[f]
        for k in range(2, g + 1):
            leg[f, k] = ((2 * k - 1) * t_fine[f] * leg[f, k - 1] - (k - 1) * leg[f, k - 2]) / k
    for b in range(nb):
        hi, lo = -np.inf, np.inf
        kp_hi = kf_hi = kp_lo = kf_lo = 0
        for p in range(P):
            for f in range(nf):
                v = 0.0
                for k in range(g + 1):
                    v += ic[b, p, k] * leg[f, k]
                v = start[b, p] + half[b, p] * v
                if v > hi:
                    hi, kp_hi, kf_hi = v, p, f
                if v < lo:
                    lo, kp_lo, kf_lo = v, p, f
        for col in range(2):
            sgn = 1.0 if col == 0 else -1.0
            best, kp, kf = (hi, kp_hi, kf_hi) if col == 0 else (-lo, kp_lo, kf_lo)
            t = legendre_stationary(coef[b, kp : kp + 1], t_fine[kf : kf + 1], iters)[0]
            val = sgn * (start[b, kp] + half[b, kp] * _legendre_series(t, ic[b, kp], g + 1))
            p_out, t_out = kp, t
            q, step, f0 = kp, 0, kf
            if kf == nf - 1:
                q, step, f0 = (kp + 1) % P, 1, 0
            elif kf == 0:
                q, step, f0 = (kp - 1) % P, -1, nf - 1
            if step != 0:
                for _ in range(P):  # over empty panels (coincident breakpoints)
                    if half[b, q] != 0.0:
                        break
                    q = (q + step) % P
            ta = legendre_stationary(coef[b, q : q + 1], t_fine[f0 : f0 + 1], iters)[0]
            alt = sgn * (start[b, q] + half[b, q] * _legendre_series(ta, ic[b, q], g + 1))
            if alt > val:
                val, p_out, t_out = alt, q, ta
            if val < best:  # Newton went to another stationary point
                p_out, t_out = kp, t_fine[kf]
            panel[b, col], local[b, col] = p_out, t_out
    return panel, local


@njit(cache=True, error_model="numpy")
def cumulative_at(up, centre, half, start, coef, ic, t, order, out):
    """``d^k E / d theta^k`` of :class:`pressopt.model.press.CycleWork` at angles ``t`` (n,) in
    [0, 2 pi), into ``out`` (B, n).

    ``up`` (B, P): real panel ends; a point is on the first panel that ends after it
    (never an empty panel at coincident breakpoints); ``coef`` (B, P, g) and ``ic``
    (B, P, g + 1) as in :func:`cumulative_extremes`. ``order`` 0 gives ``E``, 1 its
    derivative ``T - T_mean``, 2 the next.
    """
    nb, P, g = coef.shape
    for b in range(nb):
        for i in range(t.shape[0]):
            p = np.searchsorted(up[b], t[i], side="right")
            p = min(p, P - 1)
            h = half[b, p]
            if h == 0.0:
                h = 1.0 + 0.0 * h
            z = (t[i] - centre[b, p]) / h
            if order == 0:
                out[b, i] = start[b, p] + h * _legendre_series(z, ic[b, p], g + 1)
            elif order == 1:
                out[b, i] = _legendre_series(z, coef[b, p], g)
            else:  # sum c_k P_k'(z) / h, with P_k' = P_{k-2}' + (2k - 1) P_{k-1}
                p_prev, pk = 1.0 + 0.0 * z, z
                dp_prev, dp = 0.0 * z, 1.0 + 0.0 * z
                d = coef[b, p, 1] * dp if g > 1 else 0.0 * z
                for k in range(2, g):
                    p_next = ((2 * k - 1) * z * pk - (k - 1) * p_prev) / k
                    dp_next = dp_prev + (2 * k - 1) * pk
                    d += coef[b, p, k] * dp_next
                    p_prev, pk = pk, p_next
                    dp_prev, dp = dp, dp_next
                out[b, i] = d / h
