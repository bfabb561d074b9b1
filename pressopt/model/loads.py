"""Process loads: the force of a die station on the slide versus height above BDC.

A process load is a force ``F(h) [N]`` on the slide, ``h`` the height of the slide
above BDC [m]. It resists the down-stroke: the force pushes the slide up
(``+y``) while the slide moves down, and it is zero on the up-stroke (MODEL.md).
A negative value is a reverse (snap-through) load after breakthrough.

Every profile is a C1 piecewise cubic (PCHIP: Fritsch & Carlson 1980), zero
outside its support, so the optimiser sees a smooth function of the design. The
evaluation is written by hand from the spline coefficients so that it accepts
complex heights (complex-step differentiation of the whole model).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .._typing import Array
from ..errors import ModelError

__all__ = ["ProcessLoad", "BlankingLoad", "DrawingLoad", "TabulatedLoad", "NoLoad"]


class ProcessLoad:
    """A C1 piecewise-cubic force–height profile, zero outside ``[h_min, h_max]``.

    Parameters
    ----------
    heights : sequence of float
        Heights above BDC [m], strictly increasing, ``>= 0``.
    forces : sequence of float
        Force on the slide at each height [N] (positive resists the down-stroke).
        The first and last force must be zero unless the profile reaches BDC
        (``heights[0] == 0``), where the force may end non-zero (a draw that lasts
        to BDC).
    name : str
        A label for reports.
    """

    kind = "table"

    def __init__(self, heights: Sequence[float], forces: Sequence[float], name: str = "load"):
        h = np.asarray(heights, dtype=float)
        f = np.asarray(forces, dtype=float)
        if h.ndim != 1 or h.shape != f.shape or h.size < 2:
            raise ModelError(
                f"{name}: heights and forces must be 1-D of equal length >= 2, "
                f"got shapes {h.shape} and {f.shape}"
            )
        if not (np.all(np.isfinite(h)) and np.all(np.isfinite(f))):
            raise ModelError(f"{name}: heights and forces must be finite")
        if h[0] < 0:
            raise ModelError(f"{name}: heights above BDC must be >= 0 m, got {h[0]!r} m")
        if np.any(np.diff(h) <= 0):
            i = int(np.argmax(np.diff(h) <= 0))
            raise ModelError(
                f"{name}: heights must be strictly increasing, got {h[i]!r} m then {h[i + 1]!r} m"
            )
        if f[-1] != 0.0:
            raise ModelError(
                f"{name}: the force must fall to 0 N at the top of the profile "
                f"(h = {h[-1]!r} m, where the punch first touches), got {f[-1]!r} N"
            )
        if h[0] > 0 and f[0] != 0.0:
            raise ModelError(
                f"{name}: the force must be 0 N at the lowest height {h[0]!r} m unless the "
                f"profile reaches BDC (h = 0), got {f[0]!r} N"
            )
        # pad with zero knots so the profile joins zero with zero slope (C1):
        # PCHIP sets the derivative to zero at a knot next to a flat interval
        pad = max(1e-3 * (h[-1] - h[0]), 1e-9)
        if f[0] == 0.0:
            h, f = np.r_[h[0] - pad, h], np.r_[0.0, f]
        h, f = np.r_[h, h[-1] + pad], np.r_[f, 0.0]
        self.name = name
        self.heights, self.forces = h, f
        self._c = _pchip_coefficients(h, f)  # (4, n-1), highest power first

    # ----- evaluation ---------------------------------------------------------
    @property
    def contact_height(self) -> float:
        """Height above BDC where the punch first touches and the force begins [m]."""
        return float(self.heights[-2])

    @property
    def knots(self) -> Array:
        """Heights where the cubic pieces join [m] (quadrature breakpoints)."""
        return self.heights[(self.heights >= 0)]

    @property
    def peak_force(self) -> float:
        """Largest force of the profile [N]."""
        hh = np.linspace(self.heights[0], self.heights[-1], 2001)
        return float(max(np.max(_pchip_values(self.heights, self._c, hh)), np.max(self.forces)))

    def _eval(self, h, nu: int):
        x = self.heights
        hr = np.real(h)
        idx = np.clip(np.searchsorted(x, hr, side="right") - 1, 0, x.size - 2)
        dx = h - x[idx]
        c = self._c[:, idx]
        if nu == 0:
            val = ((c[0] * dx + c[1]) * dx + c[2]) * dx + c[3]
        else:
            val = (3.0 * c[0] * dx + 2.0 * c[1]) * dx + c[2]
        # a profile that reaches BDC (h = 0) holds its value down to h = 0 exactly;
        # a rounding error of 1e-12 m below BDC must not switch it off
        inside = (hr >= x[0] - 1e-12) & (hr <= x[-1])
        return np.where(inside, val, 0.0)

    def profile(self) -> tuple[Array, Array]:
        """The knots [m] and the piecewise-cubic coefficients ``(4, n - 1)`` (highest power
        first, in powers of ``h - knot``) of :meth:`force`, for compiled evaluation. A
        subclass that changes :meth:`force` changes this to match."""
        return self.heights, self._c

    def force(self, h) -> Array:
        """Force on the slide at heights ``h`` above BDC [N] (zero outside the profile)."""
        return self._eval(np.asarray(h), 0)

    def dforce(self, h) -> Array:
        """dF/dh [N/m]."""
        return self._eval(np.asarray(h), 1)

    @property
    def work(self) -> float:
        """Process work of one down-stroke, ``int F dh`` over the profile [J].

        It does not depend on the drive: the slide passes every height once on the
        way down.
        """
        return _pchip_integral(self.heights, self._c, max(self.heights[0], 0.0))

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(name={self.name!r}, peak={self.peak_force:.6g} N, "
            f"contact_height={self.contact_height:.6g} m)"
        )


class NoLoad(ProcessLoad):
    """A station that does no work (idle station)."""

    kind = "none"

    def __init__(self, name: str = "idle"):
        super().__init__([0.0, 1e-6], [0.0, 0.0], name=name)


class BlankingLoad(ProcessLoad):
    """Blanking or piercing: rise to the peak, breakthrough drop, optional snap-through.

    The punch touches the strip at ``contact_height`` above BDC; the force rises
    to ``peak_force`` at penetration ``peak_at * thickness``, drops to zero at
    breakthrough (penetration ``breakthrough * thickness``) and, with
    ``reverse > 0``, swings negative to ``-reverse * peak_force`` (the snap-through
    load that presses tolerate up to about 10 % of rated force) before it dies out.

    Parameters
    ----------
    peak_force : float
        Peak blanking force [N], > 0 (e.g. shear length x thickness x shear strength).
    thickness : float
        Sheet thickness [m], > 0.
    contact_height : float
        Height above BDC at first contact [m]; must exceed the breakthrough depth.
    peak_at, breakthrough : float
        Penetration at peak and at breakthrough as fractions of ``thickness``
        (defaults 0.3 and 0.6, typical of mild steel).
    reverse : float
        Snap-through load as a fraction of the peak, ``0 <= reverse < 1``.
    name : str
        A label for reports and error messages.
    """

    kind = "blanking"

    def __init__(
        self,
        peak_force: float,
        thickness: float,
        contact_height: float,
        peak_at: float = 0.3,
        breakthrough: float = 0.6,
        reverse: float = 0.0,
        name: str = "blanking",
    ):
        _positive(name, "peak_force [N]", peak_force)
        _positive(name, "thickness [m]", thickness)
        if not 0.0 < peak_at < breakthrough <= 1.0:
            raise ModelError(
                f"{name}: need 0 < peak_at < breakthrough <= 1 (fractions of the thickness), "
                f"got peak_at = {peak_at!r}, breakthrough = {breakthrough!r}"
            )
        if not 0.0 <= reverse < 1.0:
            raise ModelError(f"{name}: reverse must be in [0, 1) of the peak, got {reverse!r}")
        depth = breakthrough * thickness * (1.5 if reverse > 0 else 1.0)
        if not contact_height > depth:
            raise ModelError(
                f"{name}: contact_height = {contact_height!r} m must exceed the working depth "
                f"{depth!r} m (breakthrough before BDC)"
            )
        p = [0.0, peak_at * thickness, breakthrough * thickness]
        f = [0.0, peak_force, 0.0]
        if reverse > 0:
            p += [1.25 * breakthrough * thickness, 1.5 * breakthrough * thickness]
            f += [-reverse * peak_force, 0.0]
        h = contact_height - np.asarray(p)
        super().__init__(h[::-1], np.asarray(f)[::-1], name=name)
        self.thickness, self.reverse = thickness, reverse


class DrawingLoad(ProcessLoad):
    """Drawing: a near-constant force over the draw depth, to BDC.

    The force ramps up over ``ramp`` after contact and holds ``force`` (rising by
    ``rise`` over the draw, as the blank-holder and forming forces grow) until BDC,
    where the draw ends.

    Parameters
    ----------
    force : float
        Drawing force after the ramp [N], > 0.
    depth : float
        Draw depth = contact height above BDC [m], > 0.
    ramp : float
        Fraction of the depth over which the force builds up (default 0.15).
    rise : float
        Relative increase of the force from the end of the ramp to BDC (default 0.1).
    name : str
        A label for reports and error messages.
    """

    kind = "drawing"

    def __init__(
        self,
        force: float,
        depth: float,
        ramp: float = 0.15,
        rise: float = 0.1,
        name: str = "drawing",
    ):
        _positive(name, "force [N]", force)
        _positive(name, "depth [m]", depth)
        if not 0.0 < ramp < 1.0:
            raise ModelError(f"{name}: ramp must be in (0, 1) of the depth, got {ramp!r}")
        if not -0.5 < rise < 1.0:
            raise ModelError(f"{name}: rise must be in (-0.5, 1), got {rise!r}")
        h = [0.0, 0.5 * (1 - ramp) * depth, (1 - ramp) * depth, depth]
        f = [force * (1 + rise), force * (1 + 0.5 * rise), force, 0.0]
        super().__init__(h, f, name=name)
        self.depth = depth


class TabulatedLoad(ProcessLoad):
    """A user's force–height table (e.g. a measured tonnage curve), PCHIP-interpolated (C1)."""

    kind = "table"


# ----- PCHIP (scipy.interpolate.PchipInterpolator's arithmetic, without its import) --------
def _pchip_coefficients(x: Array, y: Array) -> Array:
    """Piecewise-cubic coefficients ``(4, n - 1)`` (highest power first, in powers of
    ``h - x[i]``) of the monotone PCHIP interpolant of ``y(x)``: Fritsch & Carlson (1980),
    SIAM J. Numer. Anal. 17, the derivatives by the weighted harmonic mean of the slopes
    and the one-sided three-point end rule of Moler, *Numerical Computing with MATLAB*,
    §3.6 (``pchiptx``). The operations of ``scipy.interpolate.PchipInterpolator`` one by
    one, so the coefficients are equal to the last bit (tests/test_loads.py), while a run
    need not import scipy.interpolate (with scipy.optimize, scipy.linalg and
    scipy.special behind it, about 0.4 s)."""
    hk = x[1:] - x[:-1]
    mk = (y[1:] - y[:-1]) / hk
    if y.size == 2:  # two points: the line
        dk = np.array([mk[0], mk[0]])
    else:
        smk = np.sign(mk)
        condition = (smk[1:] != smk[:-1]) | (mk[1:] == 0) | (mk[:-1] == 0)
        w1 = 2 * hk[1:] + hk[:-1]
        w2 = hk[1:] + 2 * hk[:-1]
        with np.errstate(divide="ignore", invalid="ignore"):
            whmean = (w1 / mk[:-1] + w2 / mk[1:]) / (w1 + w2)
        dk = np.zeros_like(y)
        dk[1:-1][~condition] = 1.0 / whmean[~condition]
        dk[0] = _pchip_end(hk[0], hk[1], mk[0], mk[1])
        dk[-1] = _pchip_end(hk[-1], hk[-2], mk[-1], mk[-2])
    slope = np.diff(y) / hk  # scipy's CubicHermiteSpline
    t = (dk[:-1] + dk[1:] - 2 * slope) / hk
    return np.stack((t / hk, (slope - dk[:-1]) / hk - t, dk[:-1], y[:-1]))


def _pchip_end(h0: float, h1: float, m0: float, m1: float) -> float:
    """One-sided three-point derivative at an end, kept shape-preserving."""
    d = ((2 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
    if np.sign(d) != np.sign(m0):
        return 0.0
    if np.sign(m0) != np.sign(m1) and abs(d) > 3.0 * abs(m0):
        return 3.0 * m0
    return d


def _pchip_values(x: Array, c: Array, h: Array) -> Array:
    """The piecewise cubic at ``h`` inside ``[x[0], x[-1]]``, summed from the lowest power
    up as scipy's ``PPoly`` evaluates it."""
    i = np.clip(np.searchsorted(x, h, side="right") - 1, 0, x.size - 2)
    s = h - x[i]
    s2 = s * s
    return c[3, i] + c[2, i] * s + c[1, i] * s2 + c[0, i] * (s2 * s)


def _pchip_integral(x: Array, c: Array, a: float) -> float:
    """``int_a^x[-1]`` of the piecewise cubic, ``x[0] <= a``: each piece's antiderivative
    summed from the lowest power up, piece after piece, as scipy's ``PPoly.integrate``
    does (equal to the last bit)."""
    i0 = int(np.clip(np.searchsorted(x, a, side="right") - 1, 0, x.size - 2))

    def anti(s: float, i: int) -> float:
        res, z = 0.0, s
        for kp in range(4):
            res = res + c[3 - kp, i] * z * (1.0 / (kp + 1))
            z = z * s
        return res

    total = 0.0
    for i in range(i0, x.size - 1):
        va = anti(a - x[i], i) if i == i0 else 0.0
        total = total + (anti(x[i + 1] - x[i], i) - va)
    return float(total)


def _positive(name: str, what: str, value: float) -> None:
    if not (np.isfinite(value) and value > 0):
        raise ModelError(f"{name}: {what} must be a finite number > 0, got {value!r}")
