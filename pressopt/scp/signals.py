"""Sampled signals, their convex aggregations and the refinement of their extrema.

A :class:`Signal` is a smooth vector function ``s(x, t)`` of the design ``x`` sampled at
the points of a grid of a scalar coordinate ``t`` (for pressopt, the crank angle). It is
given by callbacks that accept *arbitrary* points ``t`` (not only the grid), so that a
maximum over the cycle is the continuous maximum of the smooth signal, found by refining
each candidate grid peak with a safeguarded Newton iteration on ``ds/dt = 0``, and its
derivative with respect to ``x`` is the Jacobian at the refined peak (Danskin's theorem;
Danskin (1967), *The theory of max-min*, Springer).

An :class:`Aggregation` is one of ``max``, ``min``, ``maxabs``, ``ptp`` (peak to peak),
``mean`` and ``weighted`` (a fixed linear functional of the samples, e.g. quadrature
weights). ``mean`` and ``weighted`` are smooth and enter the QP linearised; the others
are kept exact with epigraph variables (:class:`Family`), one per one-signed supremum::

    max s        = tau+                 rows   s(x, t) <= tau+
    min s        = -tau-                rows  -s(x, t) <= tau-
    max |s|      = tau                  rows  +-s(x, t) <= tau
    max s - min s = tau+ + tau-
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pressopt.errors import ModelError

from .._typing import Array

REFINE_MAXITER = 30  # safeguarded Newton-bisection steps; each at least halves the bracket
REFINE_XTOL = 1e-9  # relative Newton step at which to stop: quadratic convergence puts the
# point (already moved by that step) within ~1e-18 of the root
REFINE_BRACKET = 1e-8  # relative bracket at which bisection stops
REFINE_VTOL = 1e-15  # relative gain in value of a Newton step below which to stop
REFINE_FLAT = 1e-6  # ... or this one where Newton has no curvature (flat peak, s_tt >= 0):
# the value is then within |s'| (1e-6)^3 of the peak

_KINDS = ("max", "min", "maxabs", "ptp", "mean", "weighted")
# kind -> list of (channels, coefficient): the aggregation equals sum(coef * tau_family),
# tau_family = max over its channels sigma of max_t sigma * s(x, t).
_FAMILIES: dict[str, list[tuple[tuple[int, ...], float]]] = {
    "max": [((1,), 1.0)],
    "min": [((-1,), -1.0)],
    "maxabs": [((1, -1), 1.0)],
    "ptp": [((1,), 1.0), ((-1,), 1.0)],
}


class Signal:
    """A smooth signal ``s(x, t)`` sampled on a grid of the coordinate ``t``.

    Parameters
    ----------
    fun : callable ``fun(x, t) -> ndarray, shape (len(t),)``
        Signal values at the points ``t`` (any points, not only the grid).
    jac : callable ``jac(x, t) -> ndarray, shape (len(t), n)``
        Jacobian of the values with respect to the design ``x``.
    grid : array_like, shape (m,)
        Sorted sample points of ``t`` [unit of t, e.g. rad].
    dt, d2t : callable ``(x, t) -> ndarray, shape (len(t),)``, optional
        First and second derivative of ``s`` with respect to ``t``. With ``dt`` (and
        ``d2t``, else a secant on ``dt``) the extrema are refined to the continuous ones;
        without ``dt`` the grid extrema are used as they are (``refine=False``).
    dt2 : callable ``(x, t) -> (ndarray, ndarray)``, optional
        Both derivatives from one evaluation (equal to ``dt`` and ``d2t``), where that is
        cheaper than two: each Newton step of the refinement then costs one call.
    period : float, optional
        Period of the signal in ``t`` (e.g. ``2 * pi`` for a crank angle). The grid is then
        one period, and a point at ``grid[0] + period`` is dropped as a duplicate. Without a
        period the domain is ``[grid[0], grid[-1]]`` and its ends are candidates as well.
    name : str
        Used in messages and in the result.
    """

    def __init__(
        self,
        fun: Callable[[Array, Array], Array],
        jac: Callable[[Array, Array], Array],
        grid: npt.ArrayLike,
        *,
        dt: Callable[[Array, Array], Array] | None = None,
        d2t: Callable[[Array, Array], Array] | None = None,
        period: float | None = None,
        name: str = "signal",
        dt2: Callable[[Array, Array], tuple[Array, Array]] | None = None,
    ) -> None:
        t = np.asarray(grid, dtype=float).ravel()
        if t.size < 3 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise ModelError(f"signal {name!r}: grid must hold >= 3 finite increasing points")
        if period is not None:
            if not np.isfinite(period) or period <= 0 or t[-1] - t[0] > period * (1 + 1e-12):
                raise ModelError(f"signal {name!r}: grid spans more than the period {period}")
            if np.isclose(t[-1] - t[0], period, rtol=1e-12, atol=0.0):
                t = t[:-1]  # the closing point repeats the first sample
        if dt2 is not None and (dt is None or d2t is None):
            raise ModelError(f"signal {name!r}: dt2 needs dt and d2t (their values together)")
        self.fun, self.jac, self.dt, self.d2t, self.dt2 = fun, jac, dt, d2t, dt2
        self.grid, self.period, self.name = t, period, name
        self.refine = dt is not None
        gaps = np.diff(t) if period is None else np.diff(np.append(t, t[0] + period))
        self.h = float(gaps.max())  # largest grid step [unit of t]
        self._nb = self.neighbours()
        # the bracket of each grid point: its neighbours, unwrapped around it if periodic
        left, right = self._nb
        lo, hi = t[left], t[right]
        if period is not None:
            lo = np.where(lo > t, lo - period, lo)
            hi = np.where(hi < t, hi + period, hi)
        self._bracket = (lo, hi)
        span = max(1.0, float(t[-1] - t[0]))
        self._tols = (REFINE_XTOL * span, REFINE_BRACKET * span, REFINE_FLAT * span)

    # --- aggregations -------------------------------------------------------------------
    def max(self) -> Aggregation:
        """Continuous maximum over the domain."""
        return Aggregation(self, "max")

    def min(self) -> Aggregation:
        """Continuous minimum over the domain."""
        return Aggregation(self, "min")

    def maxabs(self) -> Aggregation:
        """Continuous maximum of ``|s|`` over the domain."""
        return Aggregation(self, "maxabs")

    def ptp(self) -> Aggregation:
        """Peak to peak, ``max s - min s``."""
        return Aggregation(self, "ptp")

    def mean(self) -> Aggregation:
        """Mean of the grid samples (smooth)."""
        return Aggregation(self, "mean")

    def weighted(self, weights: npt.ArrayLike) -> Aggregation:
        """Linear functional ``weights @ s(x, grid)`` (smooth), e.g. quadrature weights."""
        return Aggregation(self, "weighted", weights)

    # --- checked evaluation -------------------------------------------------------------
    def values(self, x: Array, t: Array) -> Array:
        """Signal values at ``t``, shape ``(len(t),)``; raises :class:`ModelError` on bad shape."""
        v = np.asarray(self.fun(x, t), dtype=float)
        if v.shape != t.shape:
            raise ModelError(f"signal {self.name!r}: fun returned shape {v.shape}, want {t.shape}")
        return v

    def jacobian(self, x: Array, t: Array) -> Array:
        """Jacobian at ``t``, shape ``(len(t), n)``; raises :class:`ModelError` on bad shape."""
        J = np.asarray(self.jac(x, t), dtype=float)
        if J.shape != (t.size, x.size):
            raise ModelError(
                f"signal {self.name!r}: jac returned shape {J.shape}, want {(t.size, x.size)}"
            )
        return J

    def neighbours(self) -> tuple[Array, Array]:
        """Indices of the left and right grid neighbours (wrapping if periodic), shape (m,)."""
        m = self.grid.size
        i = np.arange(m)
        left, right = i - 1, i + 1
        if self.period is not None:
            left[0], right[-1] = m - 1, 0
        else:
            left[0], right[-1] = 0, m - 1
        return left, right

    def refine_peaks(
        self,
        x: Array,
        idx: Array,
        sigma: float | Array,
        v0: Array | None = None,
        vnb: tuple[Array, Array] | None = None,
    ) -> tuple[Array, Array, int]:
        """Refine local maxima of ``sigma * s`` that lie at the grid indices ``idx``.

        ``sigma`` is a sign per candidate (or one for all); ``v0`` the grid values
        ``sigma * s`` at ``idx`` if known, ``vnb`` those at the left and right grid
        neighbours. With ``vnb`` the iteration starts at the vertex of the parabola through
        the three samples (error O(h^3) for a smooth peak, against O(h) at the grid point),
        which saves one or two Newton steps, and the secant variant (no ``d2t``) takes the
        parabola's curvature for its first step.

        A safeguarded Newton iteration on ``sigma * ds/dt = 0`` inside the bracket of the
        two neighbouring grid cells; a step that leaves the bracket or meets non-negative
        curvature is replaced by bisection on the sign of ``ds/dt`` (Press et al. (2007),
        *Numerical Recipes*, 3rd ed., §9.4, ``rtsafe``).

        Returns
        -------
        t : ndarray, shape (k,)
            Refined points (the grid point itself where refinement did not improve).
        value : ndarray, shape (k,)
            ``sigma * s(x, t)`` at those points.
        ncalls : int
            Number of calls of the derivative callbacks (for the evaluation count).
        """
        g = self.grid
        t0 = g[idx]
        lo, hi = self._bracket[0][idx], self._bracket[1][idx]
        sigma = np.asarray(sigma, dtype=float)
        if sigma.shape != t0.shape:
            sigma = np.broadcast_to(sigma, t0.shape)
        if v0 is None:
            v0 = sigma * self.values(x, t0)
        if not self.refine or idx.size == 0:
            return t0, v0, 0
        tol, btol, ftol = self._tols
        np_err = np.seterr(divide="ignore", invalid="ignore", over="ignore")
        try:
            return self._refine(x, t0, lo, hi, sigma, v0, vnb, tol, btol, ftol)
        finally:
            np.seterr(**np_err)

    def _refine(
        self,
        x: Array,
        t0: Array,
        lo: Array,
        hi: Array,
        sigma: Array,
        v0: Array,
        vnb: tuple[Array, Array] | None,
        tol: float,
        btol: float,
        ftol: float,
    ) -> tuple[Array, Array, int]:
        """The iteration of :meth:`refine_peaks` (floating-point warnings off)."""
        t = t0.copy()
        fp_first = None
        if vnb is not None:
            a, b = t0 - lo, hi - t0
            dl, dr = (v0 - vnb[0]) / a, (vnb[1] - v0) / b
            c2 = 2.0 * (dr - dl) / (a + b)  # curvature of the parabola
            vert = t0 - (dl * b + dr * a) / (a + b) / c2
            good = (a > 0) & (b > 0) & (c2 < 0) & (vert > lo) & (vert < hi)
            t = np.where(good, vert, t0)
            fp_first = np.where(good, c2, np.nan)
        # the live points only: (index into the candidates, t, bracket, sign, value tolerance)
        live = np.arange(t.size)
        tl, lol, hil, sgl = t, lo.copy(), hi.copy(), sigma
        vtol2 = -2.0 * REFINE_VTOL * (1.0 + np.abs(v0))  # Newton gain f^2/(2|fp|) <= vtol
        f_prev = t_prev = None
        ncalls = 0
        for it in range(REFINE_MAXITER):
            if self.dt2 is not None:  # both derivatives from one evaluation
                d1, d2 = self.dt2(x, tl)
                f = sgl * np.asarray(d1, dtype=float)
            else:
                f = sgl * np.asarray(self.dt(x, tl), dtype=float)
            ncalls += 1
            if self.dt2 is not None:
                fp = sgl * np.asarray(d2, dtype=float)
            elif self.d2t is not None:
                fp = sgl * np.asarray(self.d2t(x, tl), dtype=float)
            elif f_prev is not None:  # secant; NaN (bisection) where it has no base
                fp = np.where(tl != t_prev, (f - f_prev) / (tl - t_prev), np.nan)
            elif fp_first is not None:  # the parabola's curvature
                fp = fp_first[live]
            else:  # no curvature yet: the first step bisects towards the maximum
                fp = np.full_like(tl, np.nan)
            step = f / fp
            newton = tl - step
            # a Newton step at rounding level, or one whose predicted gain in value
            # f^2 / (2 |fp|) is at rounding level, ends the iteration (on a degenerate,
            # flat peak Newton converges only linearly but the value is already exact)
            concave = fp < 0
            small = concave & ((np.abs(step) <= tol) | (f * f <= fp * vtol2[live]))
            # keep the bracket around the maximum: f > 0: the maximum lies to the right
            lol = np.where(f > 0, tl, lol)
            hil = np.where(f < 0, tl, hil)
            stay = f == 0
            use = small | (concave & (newton > lol) & (newton < hil))
            t_new = np.where(use, newton, 0.5 * (lol + hil))
            t_new[stay] = tl[stay]
            width = hil - lol
            done = stay | small | (width <= btol) | ((width <= ftol) & ~concave)
            t[live] = t_new
            if done.all():
                break
            keep = ~done
            if it + 1 < REFINE_MAXITER and self.d2t is None:
                f_prev, t_prev = f[keep], tl[keep]
            live, tl, lol, hil, sgl = (live[keep], t_new[keep], lol[keep], hil[keep], sgl[keep])
        g = self.grid
        if self.period is not None:
            t = g[0] + np.mod(t - g[0], self.period)
        v = sigma * self.values(x, t)
        better = np.isfinite(v) & (v >= v0)
        return np.where(better, t, t0), np.where(better, v, v0), ncalls + 1


@dataclass(frozen=True)
class Aggregation:
    """A scalar aggregation of a sampled signal.

    Parameters
    ----------
    signal : Signal
    kind : {"max", "min", "maxabs", "ptp", "mean", "weighted"}
    weights : array_like, shape (m,), optional
        Sample weights, for ``kind="weighted"`` only.
    """

    signal: Signal
    kind: str
    weights: Array | None = None

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ModelError(f"unknown aggregation {self.kind!r}; known: {list(_KINDS)}")
        m = self.signal.grid.size
        if self.kind == "weighted":
            w = np.asarray(self.weights, dtype=float).ravel()
            if w.shape != (m,) or not np.all(np.isfinite(w)):
                raise ModelError(f"weighted aggregation needs {m} finite weights")
            object.__setattr__(self, "weights", w)
        elif self.kind == "mean":
            object.__setattr__(self, "weights", np.full(m, 1.0 / m))

    @property
    def smooth(self) -> bool:
        """True for the linear functionals of the samples (``mean``, ``weighted``)."""
        return self.kind in ("mean", "weighted")

    def families(self) -> list[tuple[tuple[int, ...], float]]:
        """``(channels, coefficient)`` of each epigraph family (empty when smooth)."""
        return _FAMILIES.get(self.kind, [])

    def __repr__(self) -> str:
        return f"{self.kind}({self.signal.name})"


@dataclass
class FamilyEval:
    """One epigraph family evaluated at a design.

    Attributes
    ----------
    value : float
        ``tau = max over channels sigma, over t, of sigma * s(x, t)`` (refined maximum).
    s : ndarray, shape (c, m)
        ``sigma * s(x, grid)`` per channel.
    pt, psig, ps : ndarray, shape (k,)
        Refined local maxima: coordinate, channel sign, ``sigma * s`` there.
    pgrid : ndarray of int, shape (k,)
        Grid index each peak was refined from.
    J : ndarray, shape (c, m, n) or None
        ``sigma * ds/dx`` on the grid per channel (at accepted points only).
    pJ : ndarray, shape (k, n) or None
        ``sigma * ds/dx`` at the refined peaks.
    """

    value: float
    s: Array
    pt: Array
    psig: Array
    ps: Array
    pgrid: Array
    channel_signs: Array | None = None
    J: Array | None = None
    pJ: Array | None = None

    def rows(self, grid: Array, lo: Array, hi: Array) -> tuple[Array, Array, Array, Array]:
        """Candidate QP rows that may be active for a step in the box ``[lo, hi]``.

        A row ``r`` is pruned when its largest linearised value over the box,
        ``s_r + sum_j max(J_rj lo_j, J_rj hi_j)``, is below the smallest linearised value of
        another row of the family: for every step in the box it is then dominated, so the QP
        answer does not change.

        With refinement (``dt`` given) the rows are the refined local maxima only, one per
        hill of the sampled signal: each is the Danskin linearisation of the hill's
        continuous maximum, and the grid samples of the same hill are lower bounds of it
        whose tangent planes would only cap the step (they ignore that the peak moves).
        Without refinement the rows are the grid samples (the discretised problem, exactly).
        The refined peaks come first, then the grid rows by decreasing value (the order of
        row generation).

        Returns
        -------
        s : ndarray, shape (r,)   ``sigma * s`` at the rows
        J : ndarray, shape (r, n) ``sigma * ds/dx``
        t, sigma : ndarray, shape (r,)  coordinate and channel sign of each row
        """
        if self.J is None:  # refined peaks only
            S, Jr, T, sg = self.ps, self.pJ, self.pt, self.psig
            npk = 0
        else:
            c, m, n = self.J.shape
            grid_s = self.s.reshape(-1)
            grid_J = self.J.reshape(c * m, n)
            # a peak that did not move stays as its grid row
            dup = np.zeros((c, m), bool)
            ch = (self.psig < 0).astype(int) if c == 2 else np.zeros(self.psig.size, int)
            dup[ch, self.pgrid] = True
            gmask = ~dup.reshape(-1)
            S = np.concatenate([self.ps, grid_s[gmask]])
            Jr = np.concatenate([self.pJ, grid_J[gmask]], axis=0)
            T = np.concatenate([self.pt, np.tile(grid, c)[gmask]])
            sg = np.concatenate([self.psig, np.repeat(self.channel_signs, m)[gmask]])
            npk = self.ps.size
        up = S + np.maximum(Jr * lo, Jr * hi).sum(axis=1)
        low = S + np.minimum(Jr * lo, Jr * hi).sum(axis=1)
        keep = up >= low.max()
        keep[:npk] = True  # with grid rows, the peaks stay first (they carry the multipliers)
        order = np.concatenate([np.arange(npk), npk + np.argsort(-S[npk:], kind="stable")])
        order = order[keep[order]]
        return S[order], Jr[order], T[order], sg[order]


class Family:
    """Epigraph family: one variable ``tau`` bounding ``sigma * s(x, t)`` for all ``t``."""

    def __init__(self, signal: Signal, channels: tuple[int, ...]) -> None:
        self.signal, self.channels = signal, channels

    def values(self, x: Array) -> FamilyEval:
        """Grid values and refined peaks at ``x`` (no Jacobians)."""
        return self.evaluate([self], x)[0]

    @staticmethod
    def evaluate(families: list[Family], x: Array) -> list[FamilyEval]:
        """:meth:`values` of families of one signal (the max and min families of a
        peak-to-peak) at ``x``: the grid values once, and every family's peaks refined
        in one :meth:`Signal.refine_peaks` (each candidate's iteration is its own, so the
        peaks are those of one family at a time)."""
        sig = families[0].signal
        s = sig.values(x, sig.grid)
        left, right = sig._nb
        parts = []
        for fam in families:
            signs = np.array(fam.channels, float)
            S = signs[:, None] * s[None, :]
            is_max = (S > S[:, left]) & (S >= S[:, right])
            if sig.period is None:
                is_max[:, 0] = S[:, 0] >= S[:, 1]
                is_max[:, -1] = S[:, -1] > S[:, -2]
            for c in range(signs.size):
                if not is_max[c].any():  # constant signal
                    is_max[c, int(np.argmax(S[c]))] = True
            if not np.isfinite(s).all():
                is_max[:] = False
            ch, pgrid = np.nonzero(is_max)  # channel by channel, increasing t
            parts.append((signs, S, pgrid, signs[ch]))
        pgrid = np.concatenate([p[2] for p in parts])
        psig = np.concatenate([p[3] for p in parts])
        v0 = psig * s[pgrid]
        vnb = (psig * s[left[pgrid]], psig * s[right[pgrid]])
        pt, ps, _ = sig.refine_peaks(x, pgrid, psig, v0, vnb)
        out, start = [], 0
        for signs, S, pg, sg in parts:
            sl = slice(start, start + pg.size)
            start += pg.size
            out.append(
                FamilyEval(
                    value=float(max(S.max(), ps[sl].max(initial=-np.inf))),
                    s=S,
                    pt=pt[sl],
                    psig=sg,
                    ps=ps[sl],
                    pgrid=pg,
                    channel_signs=signs,
                )
            )
        return out

    def jacobians(self, x: Array, ev: FamilyEval) -> None:
        """Fill ``ev.J`` (grid) and ``ev.pJ`` (peaks) at ``x``."""
        sig = self.signal
        if not sig.refine:  # grid rows are needed only for the discretised problem
            J = sig.jacobian(x, sig.grid)
            ev.J = np.array([sgn * J for sgn in self.channels])
        pJ = sig.jacobian(x, ev.pt) if ev.pt.size else np.zeros((0, x.size))
        ev.pJ = pJ * ev.psig[:, None]
