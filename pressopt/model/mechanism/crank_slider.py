"""Offset crank–slider: exact closed-form kinematics (MODEL.md).

Conventions (MODEL.md): crank pivot O at the origin, ``y`` up, slide on the
vertical line ``x = e``. ``psi`` is the crank angle from the upward vertical,
increasing in the direction of rotation; crank pin ``A = (r sin psi, r cos psi)``,
wrist pin ``B = (e, X)`` with ``X = r cos psi + sqrt(l^2 - (r sin psi - e)^2)``.
``theta = psi - psi_TDC`` is the crank angle from top dead centre and
``s = X_TDC - X`` the slide displacement from TDC, positive downward.

Every function here is written so that it also accepts complex arguments with a
tiny imaginary part: the model is differentiated by the complex step (Squire &
Trapp 1998; Martins, Sturdza & Alonso 2003), which is exact to machine precision.
So: ``sqrt`` instead of ``abs``, comparisons on real parts only.

Derivatives of ``X`` with respect to ``psi`` to any order come from one recursion.
With ``u = r sin psi - e`` and ``w = sqrt(l^2 - u^2)`` (so ``X = r cos psi + w``),
``P = w^2 = l^2 - u^2`` has the derivatives ``P_n = -sum_k C(n,k) u_k u_{n-k}``
and Leibniz' rule on ``w * w = P`` gives

    w_n = (P_n / 2 - 1/2 sum_{k=1}^{n-1} C(n,k) w_k w_{n-k}) / w,

with ``u_k = r sin(psi + k pi/2)`` for ``k >= 1``.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numpy as np

from ..._typing import Array
from ...errors import AssemblyError, ModelError, shown
from .base import SlideRates

__all__ = ["CrankSlider", "Kinematics", "pin_height_derivatives"]


def check_finite(name: str, value) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.kind in "fc" and np.isfinite(arr).all():  # the common case, fast
        return arr
    if arr.dtype.kind not in "fciu":
        raise ModelError(f"{name} must be a number or an array of numbers, got {value!r}")
    bad = ~np.isfinite(arr)
    if np.any(bad):
        idx = np.argwhere(bad)[0] if arr.ndim else ()
        raise ModelError(
            f"{name} must be finite, got {shown(arr[tuple(idx)])} at index {tuple(idx)}"
        )
    return arr


def _first_bad(mask: np.ndarray) -> tuple:
    return tuple(int(i) for i in np.argwhere(mask)[0]) if mask.ndim else ()


def pin_height_derivatives(
    sin_psi: Array, cos_psi: Array, r: Array, l: Array, e: Array, order: int
) -> list[Array]:
    """Wrist-pin height ``X`` and its derivatives ``d^n X / dpsi^n`` for ``n <= order`` [m].

    Parameters
    ----------
    sin_psi, cos_psi : ndarray
        Sine and cosine of the crank angle from the upward vertical (broadcast
        against ``r``, ``l``, ``e``).
    r, l, e : ndarray or float
        Crank radius, rod length, offset [m]. The caller guarantees assembly.
    order : int
        Highest derivative wanted (0 gives ``[X]``).

    Returns
    -------
    list of ndarray
        ``[X, X', X'', ...]``, each of the broadcast shape.
    """
    # u_k: derivatives of u = r sin psi - e; u_k = r sin(psi + k pi/2) for k >= 1
    rs, rc = r * sin_psi, r * cos_psi
    u = [rs - e] + [(rc, -rs, -rc, rs)[(k - 1) % 4] for k in range(1, order + 1)]
    w0 = np.sqrt(l * l - u[0] * u[0])
    inv_w = 1.0 / w0
    w = [w0]
    for n in range(1, order + 1):
        # P_n / 2 = -1/2 sum_{k=0}^{n} C(n,k) u_k u_{n-k}; symmetric sum halves
        half_p = -sum(comb(n, k) * u[k] * u[n - k] for k in range(n // 2 + 1) if 2 * k != n)
        if n % 2 == 0:
            half_p = half_p - 0.5 * comb(n, n // 2) * u[n // 2] * u[n // 2]
        cross = sum(comb(n, k) * w[k] * w[n - k] for k in range(1, n // 2 + 1) if 2 * k != n)
        if n % 2 == 0 and n >= 2:
            cross = cross + 0.5 * comb(n, n // 2) * w[n // 2] * w[n // 2]
        w.append((half_p - cross) * inv_w)
    # X_n = r cos(psi + n pi/2) + w_n
    return [w[n] + (rc, -rs, -rc, rs)[n % 4] for n in range(order + 1)]


@dataclass(frozen=True)
class Kinematics(SlideRates):
    """Slide and linkage motion of a crank–slider at constant crank speed.

    Shapes are ``batch_shape + theta.shape``, where ``batch_shape`` is the
    broadcast shape of the design parameters. All values SI.

    Attributes
    ----------
    theta : crank angle from TDC [rad]
    psi : crank angle from the upward vertical [rad]
    s, v, a, j : slide displacement from TDC (positive down) [m], velocity [m/s],
        acceleration [m/s^2], jerk [m/s^3]
    ds : list of ndarray
        ``[s, ds/dtheta, d2s/dtheta2, ...]`` [m/rad^n], the geometric derivatives.
    beta : rod angle from the slide axis [rad], ``sin beta = (r sin psi - e) / l``
    beta_dot, beta_ddot : rod angular velocity [rad/s] and acceleration [rad/s^2]
        (positive counter-clockwise in the x-y plane)
    crank_pin, wrist_pin : ndarray, shape ``(2,) + shape``
        Positions of A and B [m].
    """

    theta: Array
    psi: Array
    omega: Array
    ds: list[Array]
    beta: Array
    beta_dot: Array
    beta_ddot: Array
    crank_pin: Array
    wrist_pin: Array

    @property
    def pressure_angle(self) -> Array:
        """|beta|, the angle between the rod and the slide axis [rad]."""
        return np.abs(np.real(self.beta))


class CrankSlider:
    """Offset crank–slider geometry with closed-form kinematics.

    Parameters
    ----------
    r : float or array_like
        Crank radius [m], > 0.
    l : float or array_like
        Connecting-rod length [m]; assembly needs ``l > r + |e|``.
    e : float or array_like, default 0
        Offset (eccentricity) of the slide line from the crank pivot [m].

    Arrays broadcast to a batch of designs (``batch_shape``); every output has
    shape ``batch_shape + theta.shape``. Complex parameters with a tiny
    imaginary part are accepted (complex-step differentiation).

    Raises
    ------
    ModelError
        A non-finite or non-positive length.
    AssemblyError
        ``l <= r + |e|``: the rod cannot reach the slide line at every angle.

    Examples
    --------
    >>> cs = CrankSlider(r=0.05, l=0.2, e=0.006)
    >>> round(cs.stroke * 1e3, 2)
    100.05
    """

    def __init__(self, r, l, e=0.0):
        r = check_finite("crank radius r", r)
        l = check_finite("rod length l", l)
        e = check_finite("offset e", e)
        r, l, e = np.broadcast_arrays(r, l, e)
        if np.any(bad := np.real(r) <= 0):
            i = _first_bad(bad)
            raise ModelError(f"crank radius r must be > 0 m, got r = {shown(r[i])} m at {i}")
        if np.any(bad := np.real(l) <= 0):
            i = _first_bad(bad)
            raise ModelError(f"rod length l must be > 0 m, got l = {shown(l[i])} m at {i}")
        if np.any(bad := np.real(l) <= np.real(r) + np.abs(np.real(e))):
            i = _first_bad(bad)
            rr, ll, ee = (float(np.real(x[i])) for x in (r, l, e))
            raise AssemblyError(
                f"the crank-slider cannot assemble: rod length l = {ll * 1e3:.6g} mm must exceed "
                f"r + |e| = {(rr + abs(ee)) * 1e3:.6g} mm (r = {rr * 1e3:.6g} mm, "
                f"e = {ee * 1e3:.6g} mm)" + (f" at design {i}" if i else "")
            )
        self.r, self.l, self.e = r, l, e

    # ----- dead centres and characteristic values --------------------------------
    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Shape of the design batch: ``r``, ``l`` and ``e`` broadcast (``()`` for one design)."""
        return self.r.shape

    @property
    def psi_tdc(self) -> Array:
        """Crank angle of TDC from the upward vertical, ``asin(e / (l + r))`` [rad]."""
        return np.arcsin(self.e / (self.l + self.r))

    @property
    def psi_bdc(self) -> Array:
        """Crank angle of BDC from the upward vertical, ``pi + asin(e / (l - r))`` [rad]."""
        return np.pi + np.arcsin(self.e / (self.l - self.r))

    @property
    def x_tdc(self) -> Array:
        """Wrist-pin height at TDC, ``sqrt((l + r)^2 - e^2)`` [m]."""
        return np.sqrt((self.l + self.r) ** 2 - self.e**2)

    @property
    def x_bdc(self) -> Array:
        """Wrist-pin height at BDC, ``sqrt((l - r)^2 - e^2)`` [m]."""
        return np.sqrt((self.l - self.r) ** 2 - self.e**2)

    @property
    def stroke(self) -> Array:
        """Stroke ``H = X_TDC - X_BDC`` [m]."""
        return self.x_tdc - self.x_bdc

    @property
    def theta_bdc(self) -> Array:
        """Crank angle from TDC to BDC, the down-stroke angle [rad] (> pi for e > 0)."""
        return self.psi_bdc - self.psi_tdc

    @property
    def time_ratio(self) -> Array:
        """Down-stroke angle / up-stroke angle [1]."""
        return self.theta_bdc / (2.0 * np.pi - self.theta_bdc)

    @property
    def max_pressure_angle(self) -> Array:
        """Largest rod angle to the slide axis over the cycle, ``asin((r + |e|) / l)`` [rad].

        ``|sin beta| = |r sin psi - e| / l`` is largest at ``sin psi = -sign(e)``.
        """
        return np.arcsin((self.r + np.sqrt(self.e * self.e)) / self.l)

    @property
    def assembly_margin(self) -> Array:
        """``l - r - |e|`` [m]: how far the design is from losing assembly."""
        return self.l - self.r - np.sqrt(self.e * self.e)

    # ----- design variables (the DriveMechanism protocol) -----------------------------------
    @property
    def names(self) -> list[str]:
        """The geometric design variables of the crank–slider."""
        return ["r", "l", "e"]

    @property
    def units(self) -> list[str]:
        """Display units of ``r``, ``l`` and ``e`` (all mm)."""
        return ["mm", "mm", "mm"]

    @property
    def bounds(self) -> tuple[Array, Array]:
        """Default exploration bounds [m]: r and l within a factor 2, |e| below l - r.

        Every design in the box assembles when ``l_min > r_max + |e|_max``; a study
        sets its own bounds (:class:`pressopt.design.problem.DesignSpace`).
        """
        r, l, e = (float(np.real(np.max(x))) for x in (self.r, self.l, self.e))
        e_max = max(abs(e), 0.25 * (l - r))
        return (
            np.array([0.5 * r, max(0.75 * l, 1.5 * r + e_max + 1e-6), -e_max]),
            np.array([1.5 * r, 2.0 * l, e_max]),
        )

    # ----- kinematics -------------------------------------------------------------
    def geometry(self, theta, order: int = 3) -> tuple[Array, list[Array], Array, Array]:
        """Crank angle ``psi`` and ``[s, s', ..., s^(order)]`` with respect to ``theta``.

        ``theta``'s last axis is the angle axis; leading axes, if any, broadcast
        against ``batch_shape`` (a grid per design). Returns
        ``psi, ds, sin_psi, cos_psi``, each of shape ``batch_shape + (n_angles,)``.
        """
        theta = np.atleast_1d(check_finite("crank angle theta", theta))
        r, l, e, p0, x_tdc = (
            x[..., None] for x in (self.r, self.l, self.e, self.psi_tdc, self.x_tdc)
        )
        psi = theta + p0
        # sin(theta + p0) from the angle grid and the per-design phase: one
        # transcendental pair per angle and per design instead of per point
        st, ct = np.sin(theta), np.cos(theta)
        sp0, cp0 = np.sin(p0), np.cos(p0)
        sin_psi = st * cp0 + ct * sp0
        cos_psi = ct * cp0 - st * sp0
        X = pin_height_derivatives(sin_psi, cos_psi, r, l, e, order)
        ds = [x_tdc - X[0]] + [-x for x in X[1:]]
        return psi, ds, sin_psi, cos_psi

    def kinematics(self, theta, omega) -> Kinematics:
        """Motion at constant crank speed ``omega`` [rad/s] at crank angles ``theta`` from TDC.

        ``omega`` broadcasts against the design batch; ``theta`` adds trailing axes.
        """
        theta = np.atleast_1d(theta)
        omega = check_finite("crank speed omega", omega)
        if np.any(bad := np.real(omega) <= 0):
            raise ModelError(
                f"crank speed omega must be > 0 rad/s, got {shown(omega[_first_bad(bad)])} rad/s"
            )
        omega = np.broadcast_to(omega, np.broadcast_shapes(omega.shape, self.batch_shape))
        om = omega[..., None]
        psi, ds, sin_psi, cos_psi = self.geometry(theta, order=3)
        r, l, e, x_tdc = (x[..., None] for x in (self.r, self.l, self.e, self.x_tdc))
        beta, b1, b2 = self.rod_angle(sin_psi, cos_psi, r, l, e)
        x_b = x_tdc - ds[0]
        shape = np.broadcast_shapes(ds[0].shape, om.shape)
        crank_pin = np.stack(np.broadcast_arrays(r * sin_psi, r * cos_psi))
        wrist_pin = np.stack(np.broadcast_arrays(e + 0 * x_b, x_b))
        return Kinematics(
            theta=np.broadcast_to(theta, shape),
            psi=psi,
            omega=om,
            ds=ds,
            beta=beta,
            beta_dot=b1 * om,
            beta_ddot=b2 * om**2,
            crank_pin=crank_pin,
            wrist_pin=wrist_pin,
        )

    def motion(self, theta, omega, out: Array | None = None, block: int = 32) -> Array:
        """``s, v, a, j`` stacked, shape ``(4,) + batch_shape + (n,)``: the fast path.

        The same closed forms as :meth:`kinematics`, evaluated in place on blocks
        of ``block`` designs so that every temporary stays in cache; this is what
        brings a batch to about 3x the cost of merely writing the output
        (``benchmarks/bench_kinematics.py``). ``theta`` is one shared 1-D grid;
        real designs only (use :meth:`kinematics` for complex steps).
        """
        theta = np.asarray(theta, dtype=float)
        if theta.ndim != 1:
            raise ModelError(f"motion() takes a 1-D angle grid, got shape {theta.shape}")
        if any(np.iscomplexobj(x) for x in (self.r, self.l, self.e, omega)):
            raise ModelError("motion() is real-only; use kinematics() for complex designs")
        omega = check_finite("crank speed omega", omega)
        if np.any(omega <= 0):
            raise ModelError(f"crank speed omega must be > 0 rad/s, got {shown(omega)} rad/s")
        shape = np.broadcast_shapes(self.batch_shape, omega.shape)
        r, l, e, om = (
            np.broadcast_to(x, shape).reshape(-1) for x in (self.r, self.l, self.e, omega)
        )
        n, m = r.size, theta.size
        if out is None:
            out = np.empty((4, n, m))
        flat = out.reshape(4, n, m)
        st, ct = np.sin(theta), np.cos(theta)
        p0 = np.arcsin(e / (l + r))
        a1, a2 = r * np.cos(p0), r * np.sin(p0)  # r sin(theta + p0) = st a1 + ct a2
        xt = np.sqrt((l + r) ** 2 - e * e)
        l2, om2 = l * l, om * om
        om3 = om2 * om
        buf = np.empty((9, min(block, n), m))
        for b0 in range(0, n, block):
            sl = slice(b0, min(n, b0 + block))
            k = sl.stop - b0
            rs, rc, u, w, iw, w1, w2, t1, t2 = buf[:, :k]
            A1, A2 = a1[sl, None], a2[sl, None]
            np.multiply(st, A1, out=rs)
            rs += np.multiply(ct, A2, out=t1)  # r sin psi
            np.multiply(ct, A1, out=rc)
            rc -= np.multiply(st, A2, out=t1)  # r cos psi
            np.subtract(rs, e[sl, None], out=u)  # u = r sin psi - e
            np.multiply(u, u, out=w)
            np.sqrt(np.subtract(l2[sl, None], w, out=w), out=w)  # w = sqrt(l^2 - u^2)
            np.divide(1.0, w, out=iw)
            np.multiply(u, rc, out=w1)
            w1 *= iw
            np.negative(w1, out=w1)  # w_1 = -u u_1 / w
            np.multiply(u, rs, out=w2)
            w2 -= np.multiply(rc, rc, out=t1)
            w2 -= np.multiply(w1, w1, out=t1)
            w2 *= iw  # w_2 = (u rs - rc^2 - w_1^2) / w
            s, v, a, j = flat[0, sl], flat[1, sl], flat[2, sl], flat[3, sl]
            np.subtract(xt[sl, None], np.add(rc, w, out=s), out=s)  # s = X_TDC - X
            np.subtract(rs, w1, out=v)
            v *= om[sl, None]  # v = omega (r sin psi - w_1)
            np.subtract(rc, w2, out=a)
            a *= om2[sl, None]  # a = omega^2 (r cos psi - w_2)
            np.multiply(rs, 3.0, out=t1)
            t1 += u
            t1 *= rc
            np.multiply(w1, w2, out=t2)
            t2 *= 3.0
            t1 -= t2
            t1 *= iw  # w_3 = (rc (u + 3 rs) - 3 w_1 w_2) / w
            np.add(rs, t1, out=j)
            j *= -om3[sl, None]  # j = -omega^3 (r sin psi + w_3)
        return out.reshape((4,) + shape + (m,))

    @staticmethod
    def rod_angle(sin_psi, cos_psi, r, l, e) -> tuple[Array, Array, Array]:
        """Rod angle ``beta`` and ``dbeta/dpsi``, ``d2beta/dpsi2``.

        ``l sin beta = u = r sin psi - e`` and ``l cos beta = w``, so
        ``beta' = u'/w`` and ``beta'' = (u'' w - u' w') / w^2`` with ``w' = -u u'/w``.
        """
        u = r * sin_psi - e
        u1, u2 = r * cos_psi, -r * sin_psi
        w = np.sqrt(l * l - u * u)
        w1 = -u * u1 / w
        b1 = u1 / w
        b2 = (u2 * w - u1 * w1) / (w * w)
        return np.arcsin(u / l), b1, b2

    def __repr__(self) -> str:
        if self.r.ndim == 0:
            return (
                f"CrankSlider(r={float(np.real(self.r)):.6g}, l={float(np.real(self.l)):.6g}, "
                f"e={float(np.real(self.e)):.6g})"
            )
        return f"CrankSlider(batch_shape={self.batch_shape})"
