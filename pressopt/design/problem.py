"""The press design problem: design space, objectives, constraints (MODEL.md).

``DesignSpace`` maps the solver's vector to a :class:`~pressopt.model.press.Press` and
back, in one place: each variable has bounds [SI], a display unit, a scale and a
flag to fix it. ``DesignProblem`` states the study's problem::

    minimise   f = w_a delta_a / n_a + w_v delta_v / n_v + w_p p_loss / n_p
    subject to the switchable constraints, in physical units

and hands it to the SCP solver (``to_scp``: maxima over the cycle as sampled
signals with exact aggregations) or to scipy (``to_scipy``: the same maxima as
scalar functions, refined and differentiated by Danskin's theorem). Every
derivative is exact: closed form in the crank angle, complex step in the design.

Objectives (MODEL.md): ``delta_a`` peak slide acceleration max|a| [m/s^2];
``delta_v`` velocity non-uniformity K_v over the working window [1];
``p_loss`` friction work plus flywheel energy demand per cycle [J].
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from .._typing import Array
from ..errors import AssemblyError, ModelError, StudyError, shown
from ..model.derivatives import COMPLEX_STEP, DESIGN_VARIABLES
from ..model.metrics import WORKING_WINDOW
from ..model.press import Press, PressModel, gauss_legendre
from ..units import TWO_PI, UNITS
from .measures import CRANK_SLIDER_VARIABLES, LIMITS

__all__ = [
    "nan_where",
    "Variable",
    "DesignSpace",
    "ConstraintSpec",
    "DesignProblem",
    "OBJECTIVES",
    "CONSTRAINTS",
    "default_space",
]

#: display units of the design variables (SI inside; a view of
#: :data:`pressopt.design.measures.CRANK_SLIDER_VARIABLES`)
VARIABLE_UNITS = {v.name: v.display for v in CRANK_SLIDER_VARIABLES.values()}
OBJECTIVES = ("delta_a", "delta_v", "p_loss")
N_CYCLE = 360  # crank-angle grid of cycle signals
N_WINDOW = 61  # grid of the working window
#: the signals ``signal(press, theta)`` of the peak constraints (:meth:`DesignProblem.peak`;
#: :attr:`pressopt.design.measures.ConstraintKind.signal`)
PEAK_SIGNALS = {k: lim.signal[1] for k, lim in LIMITS.items() if lim.signal is not None}
#: constraints written in the crank–slider's closed form (r, l, e)
CRANK_SLIDER_ONLY = ("rod_ratio_min", "assembly_margin_min")


@dataclass(frozen=True)
class Variable:
    """One design variable: a field of :class:`Press`, its bounds [SI] and display unit."""

    name: str
    lower: float
    upper: float
    fixed: bool = False
    scale: float | None = None
    display_unit: str | None = None

    def __post_init__(self):
        if self.display_unit is None and self.name not in DESIGN_VARIABLES:
            raise StudyError(
                f"unknown design variable {self.name!r}; known: {DESIGN_VARIABLES} "
                "(a linkage drive's own variables need their display_unit)"
            )
        if self.display_unit is not None and self.display_unit not in UNITS:
            raise StudyError(f"design variable {self.name}: unknown unit {self.display_unit!r}")
        if not (np.isfinite(self.lower) and np.isfinite(self.upper)):
            raise StudyError(f"design variable {self.name}: bounds must be finite")
        if not self.lower <= self.upper:
            u = self.unit
            raise StudyError(
                f"design variable {self.name}: lower bound {self.display(self.lower):.6g} {u} is "
                f"above the upper bound {self.display(self.upper):.6g} {u}"
            )
        if self.name in ("r", "l", "omega") and self.lower <= 0:
            raise StudyError(
                f"design variable {self.name}: lower bound must be > 0, got "
                f"{self.display(self.lower):.6g} {self.unit}"
            )

    @property
    def unit(self) -> str:
        """Display unit: ``display_unit``, else the variable's in :data:`VARIABLE_UNITS`."""
        return self.display_unit or VARIABLE_UNITS[self.name]

    def display(self, value: float) -> float:
        """Value in the display unit."""
        return float(value) / UNITS[self.unit][0]

    @property
    def ref(self) -> float:
        """Scale of the variable for the solver [SI]."""
        if self.scale is not None:
            return float(self.scale)
        return max(self.upper - self.lower, 1e-3 * max(abs(self.upper), abs(self.lower), 1e-9))


class DesignSpace:
    """The design variables of a study, mapped to and from the solver's vector.

    Fixed variables keep the base design's value and are not in the vector.
    """

    def __init__(self, variables: Sequence[Variable]):
        names = [v.name for v in variables]
        if len(set(names)) != len(names):
            raise StudyError(f"design variables must be unique, got {names}")
        self.variables = tuple(variables)
        self.free = tuple(v for v in self.variables if not v.fixed)
        if not self.free:
            raise StudyError("every design variable is fixed: nothing to optimise")

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the free variables, in the order of the vector."""
        return tuple(v.name for v in self.free)

    @property
    def lower(self) -> Array:
        """Lower bounds of the free variables [SI]."""
        return np.array([v.lower for v in self.free])

    @property
    def upper(self) -> Array:
        """Upper bounds of the free variables [SI]."""
        return np.array([v.upper for v in self.free])

    @property
    def scale(self) -> Array:
        """Scales of the free variables for the solver [SI] (:attr:`Variable.ref`)."""
        return np.array([v.ref for v in self.free])

    def vector(self, press: Press) -> Array:
        """The solver's vector of a (scalar-design) press [SI]."""
        return np.array([float(np.real(getattr(press, v.name))) for v in self.free])

    def press(self, base: Press, x) -> Press:
        """The press of the vector ``x`` (shape ``(n,)``, or ``(k, n)`` for a batch)."""
        x = np.asarray(x)
        if x.shape[-1] != len(self.free):
            raise ModelError(
                f"design vector has {x.shape[-1]} entries, the space has "
                f"{len(self.free)} free variables {self.names}"
            )
        return base.with_(**{v.name: x[..., i] for i, v in enumerate(self.free)})

    def check(self, x) -> None:
        """Raise if ``x`` is outside the bounds (names the variable, in its unit)."""
        for xi, v in zip(np.asarray(x), self.free, strict=True):
            if not v.lower - 1e-12 * v.ref <= xi <= v.upper + 1e-12 * v.ref:
                raise StudyError(
                    f"{v.name} = {v.display(xi):.6g} {v.unit} is outside its bounds "
                    f"[{v.display(v.lower):.6g}, {v.display(v.upper):.6g}] {v.unit}"
                )


def default_space(press: Press, rel: float = 0.25, phi_max: float = np.radians(30)) -> DesignSpace:
    """Bounds of +-``rel`` around a base design (phi in [0, ``phi_max``])."""
    vs = []
    for name in ("r", "l", "omega"):
        x = float(getattr(press, name))
        vs.append(Variable(name, (1 - rel) * x, (1 + rel) * x))
    e = float(press.e)
    vs.append(Variable("e", min(0.0, e) - rel * abs(e) - 1e-3, max(0.0, e) + rel * abs(e) + 1e-3))
    vs.append(Variable("phi", 0.0, phi_max))
    order = {n: i for i, n in enumerate(DESIGN_VARIABLES)}
    return DesignSpace(sorted(vs, key=lambda v: order[v.name]))


def nan_where(fun, errors: tuple[type[Exception], ...] = (AssemblyError,)):
    """``fun`` returning NaN where it raises one of ``errors``: by default where the design
    cannot assemble (a linkage's trial step), for a servo profile where a trial profile
    would reverse the crank.

    The SCP solver rejects a trial point whose model values are not finite and
    shrinks its trust region, so a step out of a link drive's assembly range is
    a rejected step, not a crash. The NaN array takes the shape of the last
    good result (rows per angle for a signal at other angles).
    """
    last: dict = {}

    def wrapped(x, *args):
        try:
            out = fun(x, *args)
        except errors:
            shape = last.get("shape", ())
            if args:
                shape = (np.size(args[0]),) + tuple(shape[1:])
            return np.full(shape, np.nan)
        last["shape"] = np.shape(out)
        return out

    return wrapped


# ----- constraints ---------------------------------------------------------------
#: the zoom search of :meth:`DesignProblem.peak`: angles a round, and the bracket [rad] at
#: which it stops (each round narrows the bracket 16-fold)
PEAK_POINTS = 33
PEAK_XTOL = 1e-10
#: a constraint or variable bound whose gap (slack) is at most this, relative to its scale
#: (the bound's magnitude, a variable's reference value), is active: the one test of the
#: solver's results, the sensitivities, the explorer and the report [1]
ACTIVE_TOL = 1e-6
#: constraint kinds and the SI unit of their bound (a view of
#: :data:`pressopt.design.measures.LIMITS`, where each kind's formula, sense, labels and
#: study keys are)
CONSTRAINTS = {k: lim.unit for k, lim in LIMITS.items()}


@dataclass(frozen=True)
class ConstraintSpec:
    """A switchable constraint with its bound in SI units and its parameters.

    Parameters
    ----------
    kind : str
        One of :data:`CONSTRAINTS`.
    bound : float
        The limit [SI unit of the kind].
    target : float, optional
        ``stroke_tolerance``: the target stroke [m] (default: the base stroke).
    height : float, optional
        ``impact_speed_max``: contact height above BDC [m] (default: the highest
        station contact); ``feed_window_min``: strip height plus clearance [m];
        ``rated_force_min``: the rating height [m] (default 12.7 mm).
    torque_capacity : float, optional
        ``rated_force_min``, ``load_under_curve``: the drive's torque capacity [N m].
    enabled : bool
    """

    kind: str
    bound: float
    target: float | None = None
    height: float | None = None
    torque_capacity: float | None = None
    enabled: bool = True

    def __post_init__(self):
        if self.kind not in CONSTRAINTS:
            raise StudyError(f"unknown constraint {self.kind!r}; known: {sorted(CONSTRAINTS)}")
        if not np.isfinite(self.bound):
            raise StudyError(f"constraint {self.kind}: bound must be finite, got {self.bound!r}")
        if "torque_capacity" in LIMITS[self.kind].requires and not (
            self.torque_capacity and self.torque_capacity > 0
        ):
            raise StudyError(f"constraint {self.kind} needs torque_capacity > 0 [N m]")

    @property
    def upper(self) -> bool:
        """True for ``g <= bound`` kinds, False for ``g >= bound``."""
        return LIMITS[self.kind].upper


# ----- the problem ---------------------------------------------------------------
@dataclass
class DesignProblem:
    """The study's optimisation problem on a base press.

    Parameters
    ----------
    base : Press or LinkagePress
        Any :class:`~pressopt.model.press.PressModel`: the closed-form crank–slider or a
        linkage drive.
        The base design (its fields outside the design space stay fixed).
    space : DesignSpace
    weights : dict
        Objective weights ``{"delta_a": w1, "delta_v": w2, "p_loss": w3}``.
    constraints : sequence of ConstraintSpec
    window : (float, float)
        Working window of delta_v, crank angle after TDC [rad].
    normalisation : dict, optional
        Divisors of the objective terms; default: their values at the base design.
    """

    base: PressModel
    space: DesignSpace
    weights: dict[str, float] = field(default_factory=lambda: dict.fromkeys(OBJECTIVES, 1.0))
    constraints: Sequence[ConstraintSpec] = ()
    window: tuple[float, float] = WORKING_WINDOW
    normalisation: dict[str, float] | None = None
    n_cycle: int = N_CYCLE

    def __post_init__(self):
        bad = set(self.weights) - set(OBJECTIVES)
        if bad:
            raise StudyError(f"unknown objectives {sorted(bad)}; known: {OBJECTIVES}")
        for k, w in self.weights.items():
            if not (np.isfinite(w) and w >= 0):
                raise StudyError(f"objective weight {k} must be >= 0, got {shown(w)}")
        known = tuple(self.base.design_variables)
        for v in self.space.variables:
            if v.name not in known:
                raise StudyError(f"design variable {v.name!r} is not one of this drive's: {known}")
        for c in self.constraints:
            if c.kind in CRANK_SLIDER_ONLY and not isinstance(self.base, Press):
                raise StudyError(
                    f"constraint {c.kind} is a crank–slider formula; this drive is "
                    f"a {type(self.base).__name__} (use pressure_angle_max, "
                    "stroke_tolerance and the force and energy constraints)"
                )
        lo, hi = self.window
        if not 0 <= lo < hi <= np.real(self.base.theta_bdc):
            raise StudyError(
                "the working window must lie in the down-stroke "
                f"(0 to {np.degrees(np.real(self.base.theta_bdc)):.2f} "
                f"deg), got ({np.degrees(lo):.6g}, {np.degrees(hi):.6g}) deg"
            )
        self._cache: dict = {}
        self._presses: dict = {}
        self._slides: dict = {}  # slide derivatives per design and angles (their own room)
        self._grid: Array | None = None
        if self.normalisation is None:
            x0 = self.space.vector(self.base)
            self.normalisation = {k: float(self.objective_values(x0)[k]) for k in OBJECTIVES}
        self.constraints = tuple(c for c in self.constraints if c.enabled)

    # ----- mapping -------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of free variables: the length of the solver's vector."""
        return len(self.space.free)

    def press(self, x) -> Press:
        """The press of the vector ``x`` (a batch: ``(k, n)``), the last few cached: the
        solver asks for the same design's value, derivatives and peaks in turn."""
        x = np.asarray(x)
        key = (x.dtype.str, x.shape, x.tobytes())
        hit = self._presses.get(key)
        if hit is None:
            hit = self._presses[key] = self.space.press(self.base, x.copy())
            if len(self._presses) > 32:
                self._presses.pop(next(iter(self._presses)))
        return hit

    def jacobian(self, fun: Callable[[Press], Array], x) -> tuple[Array, Array]:
        """Value and exact Jacobian (last axis: free variables) of ``fun(press(x))``."""
        x = np.asarray(x, dtype=float)
        X = x[None, :] + 1j * COMPLEX_STEP * np.eye(x.size)
        out = np.asarray(fun(self.press(X)))
        return np.real(out[0]), np.moveaxis(np.imag(out) / COMPLEX_STEP, 0, -1)

    # ----- signals over the crank angle ----------------------------------------
    def slide_derivatives(self, x, theta, order: int) -> list[Array]:
        """``d^k s / d theta^k`` for ``k <= order`` at angles ``theta`` [m/rad^k], cached
        per design and angles: a re-solve from a design the solver evaluated before (a
        continuation step from the previous point) refines the same signal peaks at the
        same angles again."""
        x = np.asarray(x)
        t = np.atleast_1d(np.asarray(theta))
        ck = ("slide", x.dtype.str, x.shape, x.tobytes(), t.dtype.str, t.tobytes(), order)
        hit = self._slides.get(ck)
        if hit is None:
            hit = self._slides[ck] = self.press(x).slide_derivatives(t, order)
            if len(self._slides) > 256:
                self._slides.pop(next(iter(self._slides)))
        return hit

    def acceleration(self, x, theta) -> Array:
        """Slide acceleration ``omega^2 d^2s/dtheta^2`` at angles ``theta`` [m/s^2]."""
        p = self.press(x)
        om = np.asarray(p.omega)[..., None]
        return self.slide_derivatives(x, theta, 2)[2] * om**2

    def velocity(self, x, theta) -> Array:
        """Slide velocity ``omega ds/dtheta`` at angles ``theta`` [m/s]."""
        p = self.press(x)
        om = np.asarray(p.omega)[..., None]
        return self.slide_derivatives(x, theta, 1)[1] * om

    def _extreme(self, x, grid, order_of_signal: int, kind: str, periodic: bool):
        """Continuous extreme of ``omega^p d^k s/dtheta^k`` over ``grid``: sign, angle.

        Newton on the next derivative from the best grid point, kept inside the
        grid's span (an extreme at an end of a window stays there). Cached per design
        (an objective's value and its gradient share it).
        """
        x = np.asarray(x, dtype=float)
        ck = ("extreme", x.tobytes(), grid.tobytes(), order_of_signal, kind, periodic)
        if ck not in self._cache:
            self._cache[ck] = self._find_extreme(x, grid, order_of_signal, kind, periodic)
            if len(self._cache) > 192:
                self._cache.pop(next(iter(self._cache)))
        return self._cache[ck]

    def _find_extreme(self, x, grid, order_of_signal: int, kind: str, periodic: bool):
        d = self.slide_derivatives(x, grid, order_of_signal)[order_of_signal]
        sgn = {"max": 1.0, "min": -1.0}[kind] if kind != "maxabs" else None
        vals = np.real(d)
        if kind == "maxabs":
            i = int(np.argmax(np.abs(vals)))
            sgn = float(np.sign(vals[i])) or 1.0
        else:
            i = int(np.argmax(sgn * vals))
        t = float(grid[i])
        lo, hi = float(grid[0]), float(grid[-1])
        if 0 < i < len(grid) - 1 or periodic:
            for _ in range(8):
                dd = self.slide_derivatives(x, np.array([t]), order_of_signal + 2)
                d1, d2 = (
                    float(np.real(dd[order_of_signal + 1][0])),
                    float(np.real(dd[order_of_signal + 2][0])),
                )
                if d2 == 0:
                    break
                step = d1 / d2
                t_new = t - step if periodic else min(max(t - step, lo), hi)
                if abs(t_new - t) < 1e-15:
                    t = t_new
                    break
                t = t_new
        return sgn, t

    # ----- objective values and gradients --------------------------------------
    def objective_values(self, x) -> dict[str, float]:
        """delta_a [m/s^2], delta_v [1], p_loss [J] at ``x`` (continuous extremes)."""
        return {k: v for k, (v, _) in self.objective_terms(x, grad=False).items()}

    def objective_values_batch(self, X) -> dict[str, Array]:
        """:meth:`objective_values` of every row of ``X`` (shape ``(k, n)``) at once.

        The same grids, continuous extremes (Newton from the best grid point, as
        :meth:`_find_extreme`) and quadrature, vectorised over the designs: one batch
        press instead of ``k`` (a feasibility map's slice evaluates its whole grid so).
        Returns arrays of shape ``(k,)``.
        """
        X = np.atleast_2d(np.asarray(X, dtype=float))
        p = self.space.press(self.base, X)
        k = X.shape[0]
        om = np.broadcast_to(np.real(np.asarray(p.omega, dtype=float)), (k,))

        def extreme(grid, order, kind, periodic):
            d = np.real(p.slide_derivatives(grid, order)[order])
            d = np.broadcast_to(d, (k, grid.size))
            if kind == "maxabs":
                i = np.argmax(np.abs(d), axis=1)
                sgn = np.sign(d[np.arange(k), i])
                sgn = np.where(sgn == 0, 1.0, sgn)
            else:
                sgn = np.full(k, {"max": 1.0, "min": -1.0}[kind])
                i = np.argmax(sgn[:, None] * d, axis=1)
            t = grid[i].astype(float)
            lo, hi = float(grid[0]), float(grid[-1])
            move = ((i > 0) & (i < grid.size - 1)) | periodic
            for _ in range(8):
                if not move.any():
                    break
                dd = p.slide_derivatives(t[:, None], order + 2)
                d1 = np.real(dd[order + 1][..., 0]).reshape(k)
                d2 = np.real(dd[order + 2][..., 0]).reshape(k)
                move &= d2 != 0
                step = np.divide(d1, d2, out=np.zeros(k), where=move)
                t_new = t - step if periodic else np.clip(t - step, lo, hi)
                done = np.abs(t_new - t) < 1e-15
                t = np.where(move, t_new, t)
                move &= ~done
            return sgn, t

        sgn, t = extreme(self.cycle_grid(), 2, "maxabs", True)
        a2 = np.real(p.slide_derivatives(t[:, None], 2)[2][..., 0]).reshape(k)
        out = {"delta_a": sgn * a2 * om**2}
        w = self._window_grid()
        t_max = extreme(w, 1, "max", False)[1]
        t_min = extreme(w, 1, "min", False)[1]
        gx, gw = gauss_legendre(24)
        lo, hi = self.window
        tq = 0.5 * (lo + hi) + 0.5 * (hi - lo) * gx
        th = np.concatenate(
            [np.stack([t_max, t_min], axis=1), np.broadcast_to(tq, (k, tq.size))], axis=1
        )
        v = np.real(p.slide_derivatives(th, 1)[1]) * om[:, None]
        mean = np.sum(0.5 * gw * np.sqrt(v[:, 2:] ** 2), axis=-1)
        out["delta_v"] = (v[:, 0] - v[:, 1]) / mean
        E = p.energy()
        out["p_loss"] = np.broadcast_to(np.real(E.friction_work + E.flywheel_energy), (k,))
        return {key: np.array(out[key], dtype=float) for key in OBJECTIVES}

    def objective_batch(self, X) -> Array:
        """The weighted, normalised objective of every row of ``X`` (shape ``(k,)``)."""
        vals = self.objective_values_batch(X)
        k = np.atleast_2d(np.asarray(X)).shape[0]
        return sum(
            (w * vals[key] / self.normalisation[key] for key, w in self.weights.items()),
            np.zeros(k),
        )

    def cycle_grid(self) -> Array:
        """The uniform crank-angle grid of one cycle, ``n_cycle`` points [rad]."""
        return np.linspace(0.0, TWO_PI, self.n_cycle, endpoint=False)

    def _response_grid(
        self, spacing: float = np.radians(0.1), margin: float = np.radians(4.0)
    ) -> Array:
        """Crank-angle grid of the torque and bearing-load signals [rad].

        A process load acts over a few degrees before BDC, so its torque peak is
        narrow: the uniform cycle grid is joined by a dense grid (``spacing``)
        over each station's contact window, for every phase in the design space
        (station ``k`` shifts by ``k phi``) and with a ``margin`` for the
        geometry's moves. Grid maxima then sit next to the true peaks, which the
        solver refines.
        """
        if self._grid is not None:
            return self._grid
        pts = [np.linspace(0.0, TWO_PI, 2 * self.n_cycle, endpoint=False)]
        phi_lo = phi_hi = float(np.real(self.base.phi))
        for v in self.space.free:
            if v.name == "phi":
                phi_lo, phi_hi = v.lower, v.upper
        for st in self.base.stations:
            if st.load is None or st.load.peak_force <= 0:
                continue
            h = min(st.load.contact_height, 0.999 * float(np.real(self.base.stroke)))
            start = float(np.real(self.base.downstroke_angle(h)))
            end = float(np.real(self.base.theta_bdc))
            shifts = (st.index * phi_lo, st.index * phi_hi)
            lo, hi = start - max(shifts) - margin, end - min(shifts) + margin
            pts.append(np.arange(lo, hi, spacing))
        grid = np.unique(np.round(np.mod(np.concatenate(pts), TWO_PI), 12))
        self._grid = grid
        return grid

    def _window_grid(self) -> Array:
        return np.linspace(*self.window, N_WINDOW)

    def objective_terms(self, x, grad: bool = True) -> dict[str, tuple[float, Array | None]]:
        """``{objective: (value, gradient or None)}`` at ``x`` [SI]."""
        return {k: self._term(x, k, grad) for k in OBJECTIVES}

    def _term(self, x, key: str, grad: bool = True) -> tuple[float, Array | None]:
        """One objective's value and (with ``grad``) exact gradient, cached per design."""
        x = np.asarray(x, dtype=float)
        ck = (x.tobytes(), key)
        hit = self._cache.get(ck + (True,)) or (None if grad else self._cache.get(ck + (False,)))
        if hit is not None:
            return hit
        if key == "delta_a":  # max |a| at the refined peak (Danskin)
            sgn, t = self._extreme(x, self.cycle_grid(), 2, "maxabs", periodic=True)

            def fun(p):
                return (
                    sgn
                    * p.slide_derivatives(np.array([t]), 2)[2][..., 0]
                    * (np.asarray(p.omega) ** 2)
                )
        elif key == "delta_v":  # (v_max - v_min) / mean v over the window
            th_max = self._extreme(x, self._window_grid(), 1, "max", periodic=False)[1]
            th_min = self._extreme(x, self._window_grid(), 1, "min", periodic=False)[1]
            gx, gw = gauss_legendre(24)
            lo, hi = self.window
            tq = 0.5 * (lo + hi) + 0.5 * (hi - lo) * gx

            def fun(p):
                d = p.slide_derivatives(np.concatenate([[th_max, th_min], tq]), 1)[1]
                v = d * np.asarray(p.omega)[..., None]
                mean = np.sum(0.5 * gw * np.sqrt(v[..., 2:] ** 2), axis=-1)  # (1/2) sum w |v|
                return (v[..., 0] - v[..., 1]) / mean
        else:

            def fun(p):
                E = p.energy()
                return E.friction_work + E.flywheel_energy

        out = self._value_grad(fun, x, grad)
        self._cache[ck + (grad,)] = out
        if len(self._cache) > 192:
            self._cache.pop(next(iter(self._cache)))
        return out

    def _work(self, x, grad: bool):
        """Cycle energies and cumulative work at ``x``; with ``grad`` of the complex-step
        batch (row ``i``: ``x`` with ``i h`` on variable ``i``). Cached per design."""
        x = np.asarray(x, dtype=float)
        ck = ("work", x.tobytes(), grad)
        if ck not in self._cache:
            X = x[None, :] + 1j * COMPLEX_STEP * np.eye(x.size) if grad else x
            self._cache[ck] = self.press(X).cycle_work()
            if len(self._cache) > 192:
                self._cache.pop(next(iter(self._cache)))
        return self._cache[ck]

    def friction_term(self):
        """Friction work per cycle [J] as a smooth SCP term."""
        from ..scp import SmoothTerm

        def fun(x):
            return float(np.real(self._work(x, False)[0].friction_work))

        def grad(x):
            return np.imag(self._work(x, True)[0].friction_work) / COMPLEX_STEP

        return SmoothTerm(fun=nan_where(fun), grad=nan_where(grad), name="friction work")

    def flywheel_signal(self):
        """``E(theta)``, the cumulative work of ``T - T_mean`` [J], as an SCP signal: its
        peak-to-peak aggregation is the flywheel energy demand, kept exact (epigraph rows
        for its maximum and minimum) instead of a smooth term that kinks where the
        extremes move from one crank angle to another."""
        from ..scp import Signal

        def fun(x, t):
            return np.real(self._work(x, False)[1].at(t))

        def jac(x, t):
            return (np.imag(self._work(x, True)[1].at(t)) / COMPLEX_STEP).T

        def dt(x, t):
            return np.real(self._work(x, False)[1].at(t, 1))

        def d2t(x, t):
            return np.real(self._work(x, False)[1].at(t, 2))

        return Signal(
            nan_where(fun),
            nan_where(jac),
            self.cycle_grid(),
            dt=nan_where(dt),
            d2t=nan_where(d2t),
            period=TWO_PI,
            name="cumulative work E [J]",
        )

    def _value_grad(self, fun, x, grad):
        if not grad:
            return float(np.real(np.asarray(fun(self.press(x))))), None
        v, J = self.jacobian(fun, x)
        return float(v), J

    def objective(self, x) -> float:
        """The weighted, normalised objective f(x) [1]."""
        vals = self.objective_values(x)
        return sum(w * vals[k] / self.normalisation[k] for k, w in self.weights.items())

    def objective_gradient(self, x) -> Array:
        """Exact gradient of :meth:`objective` in the free variables [1/SI]."""
        terms = self.objective_terms(x)
        return sum(w * terms[k][1] / self.normalisation[k] for k, w in self.weights.items())

    # ----- constraints ------------------------------------------------------------
    def constraint_function(self, spec: ConstraintSpec) -> Callable[[Press], Array]:
        """``g(press)`` of a constraint, batch-aware; the constraint is g <= or >= bound."""
        k = spec.kind
        if k == "rod_ratio_min":
            return lambda p: np.asarray(p.l) / np.asarray(p.r)
        if k == "stroke_tolerance":
            target = spec.target if spec.target is not None else float(np.real(self.base.stroke))
            # two-sided |H - H0| / H0 <= tol: returned as the signed deviation, bounded both ways
            return lambda p: (p.stroke - target) / target
        if k == "assembly_margin_min":
            return lambda p: np.stack([p.l - p.r - p.e, p.l - p.r + p.e], axis=-1)
        if k == "pressure_angle_max":
            if not isinstance(self.base, Press):  # sampled over the cycle
                return lambda p: p.pressure_angle(self.cycle_grid())
            return lambda p: np.arcsin(np.stack([(p.r + p.e) / p.l, (p.r - p.e) / p.l], axis=-1))
        if k == "strokes_per_minute_min":
            return lambda p: np.asarray(p.omega) + 0.0
        if k == "impact_speed_max":
            h = spec.height if spec.height is not None else self.contact_height()

            def impact(p):
                th = p.downstroke_angle(np.array([h]))
                return (p.slide_derivatives(th, 1)[1] * np.asarray(p.omega)[..., None])[..., 0]

            return impact
        if k == "feed_window_min":
            h = spec.height if spec.height is not None else self.contact_height()
            return lambda p: p.feed_window(h)
        if k == "rated_force_min":
            h = spec.height if spec.height is not None else 0.0127
            return lambda p: p.rated_force(spec.torque_capacity, h)
        if k == "load_under_curve":
            return self._load_ratio(spec.torque_capacity)
        if k == "bearing_force_max":
            return lambda p: p.response(self._response_grid()).main_bearing_load
        if k == "torque_max":
            return lambda p: p.response(self._response_grid()).torque
        raise StudyError(f"constraint {k!r} has no function")  # pragma: no cover

    def contact_height(self) -> float:
        """The largest contact height of the stations' process loads above BDC [m]."""
        hs = [st.load.contact_height for st in self.base.stations if st.load is not None]
        if not hs:
            raise StudyError("no station has a process load: give the contact height")
        return max(hs)

    def _load_ratio(self, M: float):
        """Process force times lever |ds/dpsi| over M at each station's contact heights."""
        hs = []
        for st in self.base.stations:
            if st.load is None or st.load.peak_force <= 0:
                continue
            top = min(st.load.contact_height, 0.999 * float(np.real(self.base.stroke)))
            h = np.linspace(0.0, top, 41)[1:]
            hs.append((st.load, h[st.load.force(h) > 0]))

        def ratio(p):
            out = []
            for load, h in hs:
                th = p.downstroke_angle(h)
                lever = p.slide_derivatives(th, 1)[1]
                out.append(load.force(h) * lever / M)
            return np.concatenate(out, axis=-1)

        return ratio

    def is_signal(self, spec: ConstraintSpec) -> bool:
        """Constraints over the cycle: a maximum of a sampled signal."""
        return spec.kind in ("bearing_force_max", "torque_max", "load_under_curve") or (
            spec.kind == "pressure_angle_max" and not isinstance(self.base, Press)
        )

    def constraint_bounds(self, spec: ConstraintSpec) -> tuple[float, float]:
        """Bounds ``(lo, hi)`` on ``g`` of a constraint (one infinite; ``±b`` for the stroke)."""
        if spec.kind == "stroke_tolerance":
            return -spec.bound, spec.bound
        return (-np.inf, spec.bound) if spec.upper else (spec.bound, np.inf)

    def constraint_values(self, x) -> dict[str, Array]:
        """Each constraint's function value(s) at ``x`` (maxima for signal constraints)."""
        p = self.press(np.asarray(x, dtype=float))
        out = {}
        for spec in self.constraints:
            g = np.real(np.asarray(self.constraint_function(spec)(p)))
            if spec.kind in ("torque_max", "bearing_force_max"):
                out[spec.kind] = self.peak(p, PEAK_SIGNALS[spec.kind], values=g)[0]
            elif spec.kind == "pressure_angle_max" and self.is_signal(spec):
                out[spec.kind] = max(float(np.real(p.max_pressure_angle)), float(np.max(g)))
            else:
                out[spec.kind] = np.max(g, axis=-1) if self.is_signal(spec) else g
        return out

    def peak(
        self,
        p: PressModel,
        signal: Callable[[PressModel, Array], Array],
        values: Array | None = None,
    ) -> tuple[float, float]:
        """Continuous maximum of ``signal(p, theta)`` over the cycle, and its angle [rad].

        The best point of the response grid (dense where the dies work), refined between
        its neighbours by a zoom search: each round evaluates ``PEAK_POINTS`` angles across
        the bracket in one call of ``signal`` (one drive evaluation, not one per angle as a
        scalar search needs) and keeps the best one's neighbours, until the bracket is
        below ``PEAK_XTOL``; a kinked peak (a load's knot) is found as well as a smooth one.
        This is the peak that the torque and bearing constraints take, and every reported
        peak (:meth:`metrics`, the report). A minimum is the peak of ``-signal``;
        ``values`` is the signal on that grid, when known.
        """
        grid = self._response_grid()
        g = np.real(np.asarray(signal(p, grid) if values is None else values))
        i = int(np.argmax(g))
        lo = grid[i - 1] if i > 0 else grid[-1] - TWO_PI
        hi = grid[i + 1] if i + 1 < grid.size else grid[0] + TWO_PI
        best, at = float(g[i]), float(grid[i])
        while hi - lo > PEAK_XTOL:
            t = np.linspace(lo, hi, PEAK_POINTS)
            v = np.real(np.asarray(signal(p, t), dtype=complex)).reshape(-1)
            v = np.where(np.isfinite(v), v, -np.inf)
            k = int(np.argmax(v))
            if v[k] > best:
                best, at = float(v[k]), float(t[k])
            lo, hi = t[max(k - 1, 0)], t[min(k + 1, PEAK_POINTS - 1)]
        return best, at % TWO_PI

    def violation(self, x) -> float:
        """Largest violation of any constraint, relative to its bound's scale [1]."""
        worst = 0.0
        for spec, g in zip(self.constraints, self.constraint_values(x).values(), strict=True):
            lo, hi = self.constraint_bounds(spec)
            scale = max(abs(spec.bound), 1e-12)
            worst = max(worst, float(np.max(np.maximum(lo - g, g - hi) / scale)))
        return max(worst, 0.0)

    def with_(self, **changes) -> DesignProblem:
        """A copy with some fields replaced. A copy with the same model (the same base
        drive, free variables, working window and cycle grid: only the weights, the
        constraints, the normalisation or variable bounds differ) shares the caches of
        the model's values, so that a re-solve of a moved limit starts from the
        evaluations already made."""
        new = replace(self, **changes)
        if (
            new.base is self.base
            and new.space.names == self.space.names
            and tuple(new.window) == tuple(self.window)
            and new.n_cycle == self.n_cycle
        ):
            new._cache, new._presses, new._slides = self._cache, self._presses, self._slides
        return new

    # ----- solver forms -----------------------------------------------------------
    def _spec_value_jac(self, spec):
        fun = self.constraint_function(spec)
        return (
            lambda x: np.atleast_1d(np.real(np.asarray(fun(self.press(np.asarray(x)))))),
            lambda x: np.atleast_2d(self.jacobian(fun, x)[1]),
        )

    def to_scipy(self) -> dict:
        """Keyword arguments of ``scipy.optimize.minimize`` for SLSQP (or trust-constr).

        Signal constraints are sampled on the cycle grid (one row per sample), the
        usual way an SQP code takes them; maxima in the objective are refined
        scalar functions with Danskin gradients.
        """
        from scipy.optimize import Bounds

        cons = []
        for spec in self.constraints:
            f, J = self._spec_value_jac(spec)
            lo, hi = self.constraint_bounds(spec)
            if np.isfinite(hi):
                cons.append(
                    {
                        "type": "ineq",
                        "fun": lambda x, f=f, hi=hi: hi - f(x),
                        "jac": lambda x, J=J: -J(x),
                    }
                )
            if np.isfinite(lo):
                cons.append(
                    {
                        "type": "ineq",
                        "fun": lambda x, f=f, lo=lo: f(x) - lo,
                        "jac": lambda x, J=J: J(x),
                    }
                )
        return {
            "fun": self.objective,
            "jac": self.objective_gradient,
            "bounds": Bounds(self.space.lower, self.space.upper),
            "constraints": cons,
        }

    def acceleration_signal(self):
        """Slide acceleration over the cycle as an SCP signal, exact in angle and design."""
        from ..scp import Signal

        def fun(x, t):
            return np.real(self.acceleration(x, t))

        def jac(x, t):
            return self.jacobian(
                lambda p: (
                    p.slide_derivatives(np.asarray(t), 2)[2] * np.asarray(p.omega)[..., None] ** 2
                ),
                x,
            )[1]

        def deriv(k):
            def d(x, t):
                om = float(np.real(self.press(x).omega))
                return np.real(self.slide_derivatives(x, t, k)[k]) * om**2

            return d

        def d34(x, t):  # jerk and its rate from one evaluation of the geometry
            try:
                om = float(np.real(self.press(x).omega))
                d = self.slide_derivatives(x, t, 4)
            except AssemblyError:
                return np.full(np.shape(t), np.nan), np.full(np.shape(t), np.nan)
            return np.real(d[3]) * om**2, np.real(d[4]) * om**2

        return Signal(
            nan_where(fun),
            nan_where(jac),
            self.cycle_grid(),
            dt=nan_where(deriv(3)),
            d2t=nan_where(deriv(4)),
            dt2=d34,
            period=TWO_PI,
            name="slide acceleration [m/s^2]",
        )

    def response_signal(self, pick, name, grid, period):
        """``pick(press, theta)`` (a response of the drive at crank angles) as an SCP
        :class:`~pressopt.scp.Signal` on ``grid``: values, exact design Jacobian and angle
        derivatives."""
        from ..scp import Signal

        def fun(x, t):
            return np.real(pick(self.press(np.asarray(x, dtype=float)), np.asarray(t)))

        def jac(x, t):
            return self.jacobian(lambda p: pick(p, np.asarray(t)), x)[1]

        def dt(x, t):
            p = self.press(np.asarray(x, dtype=float))
            return np.imag(pick(p, np.asarray(t) + 1j * COMPLEX_STEP)) / COMPLEX_STEP

        return Signal(
            nan_where(fun), nan_where(jac), grid, dt=nan_where(dt), period=period, name=name
        )

    def objective_term(self, key: str):
        """One objective as an SCP term (unnormalised, SI): an Aggregation or a SmoothTerm."""
        from ..scp import SmoothTerm

        if key not in OBJECTIVES:
            raise StudyError(f"unknown objective {key!r}; known: {OBJECTIVES}")
        if key == "delta_a":
            return self.acceleration_signal().maxabs()
        if key == "p_loss":  # friction work + the exact peak-to-peak of E(theta)
            from ..scp import OffsetAggregation

            return OffsetAggregation(
                self.flywheel_signal().ptp(), self.friction_term(), name="p_loss"
            )
        return SmoothTerm(
            fun=nan_where(lambda x: self._term(x, key, grad=False)[0]),
            grad=nan_where(lambda x: self._term(x, key)[1]),
            name=key,
        )

    def to_scp(
        self,
        weights: dict[str, float] | None = None,
        objective_bounds: dict[str, float] | None = None,
    ):
        """The problem in the structured form of :mod:`pressopt.scp`.

        delta_a enters as the exact max|a| aggregation of the acceleration signal;
        delta_v and p_loss as smooth terms; cycle maxima of torque and bearing load
        as aggregation constraints.

        Parameters
        ----------
        weights : dict, optional
            Objective weights (default: the problem's); each term is divided by its
            normalisation.
        objective_bounds : dict, optional
            ``{objective: upper bound [SI]}``: objectives bounded as constraints
            (epsilon-constraint sweeps).
        """
        from ..scp import AggregationConstraint, Constraint, OffsetAggregation, Problem, SmoothTerm

        prob = Problem(n=self.n, lb=self.space.lower, ub=self.space.upper, x_scale=self.space.scale)
        w = self.weights if weights is None else weights
        bad = set(w) - set(OBJECTIVES)
        if bad:
            raise StudyError(f"unknown objectives {sorted(bad)}; known: {OBJECTIVES}")
        for key in OBJECTIVES:
            if w.get(key, 0) <= 0:
                continue
            prob.add_objective(self.objective_term(key), w[key] / self.normalisation[key])
        for key, ub in (objective_bounds or {}).items():
            term = self.objective_term(key)
            if isinstance(term, SmoothTerm):
                prob.add_constraint(
                    Constraint(
                        lambda x, term=term: np.array([term.fun(x)]),
                        lambda x, term=term: term.grad(x)[None, :],
                        ub=ub,
                        name=f"{key} <= eps",
                    )
                )
            elif isinstance(term, OffsetAggregation):
                prob.add_constraint(
                    AggregationConstraint(term.agg, ub=ub, name=f"{key} <= eps", offset=term.smooth)
                )
            else:
                prob.add_constraint(AggregationConstraint(term, ub=ub, name=f"{key} <= eps"))
        for spec in self.constraints:
            lo, hi = self.constraint_bounds(spec)
            if LIMITS[spec.kind].signal is not None:  # torque_max, bearing_force_max
                name, pick = LIMITS[spec.kind].signal
                sig = self.response_signal(pick, name, self._response_grid(), TWO_PI)
                prob.add_constraint(AggregationConstraint(sig.max(), ub=hi, name=spec.kind))
            elif spec.kind == "pressure_angle_max" and self.is_signal(spec):
                sig = self.response_signal(
                    lambda p, t: p.pressure_angle(t),
                    "pressure angle [rad]",
                    self.cycle_grid(),
                    TWO_PI,
                )
                prob.add_constraint(AggregationConstraint(sig.max(), ub=hi, name=spec.kind))
            else:
                f, J = self._spec_value_jac(spec)
                prob.add_constraint(
                    Constraint(nan_where(f), nan_where(J), lb=lo, ub=hi, name=spec.kind)
                )
        return prob

    def metrics(self, x) -> dict[str, float]:
        """Every reported measure of the design ``x`` [SI] (for tables, fronts, reports)."""
        x = np.asarray(x, dtype=float)
        p = self.press(x)
        th = self.cycle_grid()
        kin = p.kinematics(th)
        E = p.energy()
        obj = self.objective_values(x)
        a, v = np.real(kin.a), np.real(kin.v)
        grid = self._response_grid()  # every peak refined as the constraints refine theirs
        k = p.kinematics(grid)
        resp = p.response(grid)

        def peak(signal, values, sign=1.0):
            return (
                sign
                * self.peak(p, lambda q, t: sign * np.real(signal(q, t)), sign * np.real(values))[0]
            )

        def motion(name):
            if isinstance(p, Press):  # kin.v, kin.a, kin.j of the crank–slider, term by term,
                # without the rest of its kinematics (rod angle, pins): bit for bit the same
                k = {"v": 1, "a": 2, "j": 3}[name]
                om = np.asarray(p.omega)[..., None]
                return lambda q, t: q.slide_derivatives(np.atleast_1d(t), k)[k] * om**k
            return lambda q, t: getattr(q.kinematics(t), name)

        a_ptp = peak(motion("a"), k.a) - peak(motion("a"), k.a, -1.0)
        v_ptp = peak(motion("v"), k.v) - peak(motion("v"), k.v, -1.0)
        out = {
            **obj,
            "objective": self.objective(x),
            "stroke": float(np.real(p.stroke)),
            "time_ratio": float(np.real(p.time_ratio)),
            "max_pressure_angle": float(np.real(p.max_pressure_angle)),
            "a_peak_to_peak": a_ptp,
            "K_a": a_ptp / float(np.mean(np.abs(a))),
            "K_v_cycle": v_ptp / float(np.mean(np.abs(v))),
            "peak_jerk": max(peak(motion("j"), k.j), -peak(motion("j"), k.j, -1.0)),
            "peak_torque": peak(PEAK_SIGNALS["torque_max"], resp.torque),
            "peak_bearing_force": peak(PEAK_SIGNALS["bearing_force_max"], resp.main_bearing_load),
            "input_work": float(E.input_work),
            "motor_work": float(E.motor_work),
            "process_work": float(E.process_work),
            "friction_work": float(E.friction_work),
            "flywheel_energy": float(E.flywheel_energy),
            "efficiency": float(E.efficiency),
            "strokes_per_minute": float(np.real(p.omega)) * 30 / np.pi,
        }
        try:
            h = self.contact_height()
            th_c = p.downstroke_angle(np.array([h]))
            out["impact_speed"] = float(p.slide_derivatives(th_c, 1)[1][0] * p.omega)
        except StudyError:
            pass
        return out
