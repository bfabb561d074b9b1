"""A press drive: crank–slider stations on one crankshaft, their loads, the shaft.

``Press`` is the model the rest of pressopt evaluates: geometry ``(r, l, e)``,
crank speed ``omega``, phase ``phi`` between successive stations, masses,
friction and one process load per station (MODEL.md). Station ``k``'s throw
leads station 0 by ``k * phi``: at station-0 angle ``theta`` from TDC, station
``k`` is at ``theta + k * phi``. The crank torque and the main-bearing force are
the sums over the stations.

Cycle integrals (energies) use Gauss–Legendre quadrature on panels split at
every angle where an integrand has a kink or a jump (TDC, BDC, the reversal of
the rod's rotation, the knots of each load profile), so they are accurate to
about machine precision; the panel ends are analytic functions of the design,
so complex-step derivatives of the integrals are exact, boundary terms included.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property, lru_cache
from types import MappingProxyType

import numpy as np

from .._typing import Array
from ..errors import ModelError, shown
from ..units import TWO_PI
from .derivatives import COMPLEX_STEP, DESIGN_VARIABLES
from .dynamics import CompiledDrive, DriveForces, Friction, Masses, StationDynamics, norm2
from .loads import ProcessLoad
from .mechanism.crank_slider import CrankSlider, check_finite

__all__ = [
    "Press",
    "PressModel",
    "Station",
    "DriveResponse",
    "CycleEnergy",
    "CRANK_SLIDER_VARIABLES",
    "DesignQuantity",
]


@dataclass(frozen=True)
class DesignQuantity:
    """A design variable of the crank–slider (a field of :class:`~pressopt.model.press.Press`).

    ``key`` is its study-file name (``speed`` for ``omega``); ``unit`` SI, ``display``
    the unit of study files, tables and reports.
    """

    name: str
    key: str
    unit: str
    display: str
    label: str


#: the crank–slider's design variables, in the model's order
CRANK_SLIDER_VARIABLES: Mapping[str, DesignQuantity] = MappingProxyType(
    {
        "r": DesignQuantity("r", "r", "m", "mm", "crank radius r"),
        "l": DesignQuantity("l", "l", "m", "mm", "connecting-rod length l"),
        "e": DesignQuantity("e", "e", "m", "mm", "eccentricity e"),
        "omega": DesignQuantity("omega", "speed", "rad/s", "rpm", "crank speed ω"),
        "phi": DesignQuantity("phi", "phi", "rad", "deg", "phase angle φ between stations"),
    }
)

N_GAUSS = 20  # Gauss-Legendre nodes per panel
ROOT_TOL = 1e-12  # kink angles [rad]: a kink misplaced by d costs O(d^2) in a cycle integral
ROOT_ITERS = 60  # Illinois steps at most
KINK_CACHE_SIZE = 64
#: kink roots of the last real designs (:meth:`PressModel._kink_key`): the values of a
#: design and its complex-step gradient batch, which shares its real part, find them once
_KINK_CACHE: dict = {}


@lru_cache(maxsize=8)
def gauss_legendre(n_gauss: int) -> tuple[Array, Array]:
    """Gauss–Legendre nodes and weights on [-1, 1] (cached)."""
    return np.polynomial.legendre.leggauss(n_gauss)


@lru_cache(maxsize=8)
def _legendre_tables(n_gauss: int):
    """Gauss nodes, the map from nodal values to Legendre coefficients, and the map from
    coefficients to those of the antiderivative from -1 (cached)."""
    leg = np.polynomial.legendre
    x, _ = leg.leggauss(n_gauss)
    Vinv = np.linalg.inv(leg.legvander(x, n_gauss - 1))
    eye = np.eye(n_gauss)
    icoef = np.stack([leg.legint(eye[j], lbnd=-1) for j in range(n_gauss)], axis=1)
    return x, Vinv, icoef


@dataclass(frozen=True)
class Station:
    """One die station (punch unit): its process load and its phase index ``k``."""

    load: ProcessLoad | None = None
    index: int = 0
    name: str = ""


@dataclass
class DriveResponse:
    """The whole drive at station-0 crank angles ``theta`` (shapes ``batch + (n,)``).

    ``stations`` is a sequence of :class:`~pressopt.model.dynamics.StationDynamics`; a
    model may pass a callable that builds it on first use instead (the
    crank–slider press does: the shaft's sums come straight from its compiled
    kernel, and most callers never look at a station). ``total_friction_power``,
    if given, is :attr:`friction_power` without summing over the stations.
    """

    theta: Array
    omega: Array
    stations: Sequence[StationDynamics] | Callable[[], Sequence[StationDynamics]]
    torque: Array  # total crank torque incl. main-bearing friction and flywheel [N m]
    main_bearing_force: Array  # (2,) + shape, vector sum of the station loads [N]
    main_bearing_friction_power: Array  # [W]
    total_friction_power: Array | None = None

    def __post_init__(self):
        if callable(self.stations):
            self._build = self.stations
            del self.stations  # the class attribute below builds it on first access

    def __getattr__(self, name):
        if name == "stations" and "_build" in self.__dict__:
            self.stations = list(self.__dict__.pop("_build")())
            return self.stations
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    @property
    def power(self) -> Array:
        """Input power ``T * psi_dot`` [W]."""
        return self.torque * self.stations[0].psi_dot

    @property
    def main_bearing_load(self) -> Array:
        """Magnitude of the main-bearing force [N]."""
        return norm2(*self.main_bearing_force)

    @property
    def friction_power(self) -> Array:
        """All friction losses [W]."""
        if self.total_friction_power is not None:
            return self.total_friction_power
        return self.main_bearing_friction_power + sum(s.friction_power for s in self.stations)

    @property
    def process_power(self) -> Array:
        """Power absorbed by the processes, summed over the stations [W]."""
        return sum(s.process_power for s in self.stations)

    @property
    def kinetic_energy(self) -> Array:
        """Kinetic energy of the stations' links (crank without flywheel, rod, slide) [J]."""
        return sum(s.kinetic_energy for s in self.stations)

    @property
    def potential_energy(self) -> Array:
        """Gravitational potential energy of the stations' links, relative to O [J]."""
        return sum(s.potential_energy for s in self.stations)


@dataclass
class CycleEnergy:
    """Energy per cycle at constant crank speed [J] (arrays of the batch shape).

    ``flywheel_energy`` may be given as a callable: it is then computed on first use
    (the SCP form takes the flywheel energy from :class:`CycleWork` instead).
    """

    input_work: Array  # cycle integral of T dpsi
    motor_work: Array  # integral of max(T, 0) dpsi: a motor that cannot regenerate
    process_work: Array  # the loads' work, exact from the profiles
    friction_work: Array
    flywheel_energy: Array | Callable[[], Array]  # peak-to-peak of int (T - T_mean) dpsi
    mean_torque: Array

    def __getattribute__(self, name):
        value = object.__getattribute__(self, name)
        if name == "flywheel_energy" and callable(value):
            value = value()
            object.__setattr__(self, name, value)
        return value

    @property
    def efficiency(self) -> Array:
        """Mechanical efficiency, process work / input work [1]."""
        return self.process_work / self.input_work


class PressModel:
    """What every press model shares: stations on one shaft, cycle integrals, ratings.

    A subclass (:class:`Press`, the closed-form crank–slider, or
    :class:`~pressopt.model.linkage_press.LinkagePress`, any linkage drive) provides the
    fields ``omega``, ``phi``, ``stations`` and

    * ``slide_derivatives(theta, order)``: ``[s, ds/dtheta, ...]`` of one station at
      its own crank angles from TDC [m/rad^k], shapes ``batch + (n,)``;
    * ``response(theta, psi_dot, psi_ddot)``: the inverse dynamics of the drive
      (:class:`DriveResponse`);
    * ``stroke``, ``theta_bdc``, ``time_ratio``, ``max_pressure_angle``,
      ``batch_shape``, ``dtype``, ``shaft_inertia``, ``design_variables``,
      ``variable_units`` and ``real_design()``;
    * ``_local_breakpoints()``, ``_kink_signals(theta)`` and ``_stroke_start(target, up)``
      (a real start for Newton's method on ``s = target``).

    Every method here is complex-step safe in the design.
    """

    STROKE_NEWTON_STEPS = 6

    def station_offset(self, station: Station) -> Array:
        """Angle by which a station leads station 0 [rad]."""
        return station.index * np.asarray(self.phi)

    def effective_inertia(self, theta) -> Array:
        """``J(psi)``: kinetic energy = ``J psi_dot^2 / 2`` [kg m^2] at station-0 angles."""
        resp = self.response(theta)
        return self.shaft_inertia + sum(s.effective_inertia for s in resp.stations)

    # ----- quadrature over one cycle -----------------------------------------
    def breakpoints(self) -> Array:
        """Station-0 angles in ``[0, 2 pi)`` where an integrand may kink [rad].

        Shape ``batch + (n_break,)``, unsorted, analytic in the design: the
        drive's own kinks (:meth:`_local_breakpoints`, at each station's angles)
        and the knots of each station's load profile.
        """
        H = np.real(self.stroke).min()
        knots = [
            [h for h in st.load.knots if 0.0 < h < H] if st.load is not None else []
            for st in self.stations
        ]
        heights = sorted({h for ks in knots for h in ks})
        shape = self.batch_shape
        local = np.stack(np.broadcast_arrays(*self._local_breakpoints(), np.zeros(shape)), axis=-1)[
            ..., :-1
        ]
        # every knot of every profile in one vectorised root solve
        ang = self.downstroke_angle(np.array(heights)) if heights else local[..., :0]
        pts = np.concatenate(
            [
                np.concatenate([local, ang[..., [heights.index(h) for h in ks]]], axis=-1)
                - np.asarray(self.station_offset(st))[..., None]
                for st, ks in zip(self.stations, knots, strict=True)
            ],
            axis=-1,
        )
        return pts - TWO_PI * np.floor(np.real(pts) / TWO_PI)

    def downstroke_angle(self, height) -> Array:
        """Crank angle from TDC on the down-stroke where the slide is ``height`` above BDC.

        ``height`` [m] is a scalar or a 1-D array (result ``batch`` or
        ``batch + (n,)``). Newton's method on ``s(theta) = H - height`` from a
        bisection start; the iteration runs in the dtype of the design, so
        complex-step derivatives of the root are exact (implicit function theorem).
        """
        return self._stroke_angle(height, up=False)

    def upstroke_angle(self, height) -> Array:
        """Crank angle from TDC on the up-stroke where the slide passes ``height`` above BDC."""
        return self._stroke_angle(height, up=True)

    def _stroke_angle(self, height, up: bool) -> Array:
        h = np.asarray(height)
        scalar = h.ndim == 0
        h = np.atleast_1d(h)
        target = self.stroke[..., None] - h
        if np.any(np.real(h) < 0) or np.any(np.real(target) < 0):
            raise ModelError(
                f"height {shown(height)} m is outside the stroke "
                f"[0, {shown(np.real(self.stroke).min())}] m"
            )
        th = self._stroke_start(np.real(target), up).astype(
            np.result_type(self.dtype, target, float)
        )
        for _ in range(self.STROKE_NEWTON_STEPS):  # quadratic from a close start
            ds = self.slide_derivatives(th, 1)
            th = th - (ds[0] - target) / ds[1]
        return th[..., 0] if scalar else th

    def feed_window(self, height) -> Array:
        """Crank-angle span in which every punch is more than ``height`` above BDC [rad].

        ``height`` is the strip height plus clearance above BDC. A station is below
        it from its down-stroke to its up-stroke crossing; station ``k`` is
        shifted by ``k phi``, so the stations together are below over that span
        plus the spread of their phases.
        """
        below = self.upstroke_angle(height) - self.downstroke_angle(height)
        k = np.array([st.index for st in self.stations])
        spread = (k.max() - k.min()) * np.sqrt(np.asarray(self.phi) ** 2)
        return TWO_PI - below - spread

    def cycle_nodes(self, n_gauss: int = N_GAUSS, refine: bool = True) -> tuple[Array, Array]:
        """Quadrature nodes and weights over one cycle, ``batch + (n_panels * n_gauss,)``.

        The panels end at the analytic breakpoints (:meth:`breakpoints`) and, with
        ``refine``, also at the kinks that only the solution reveals: the zeros of
        each station's guide force (Coulomb friction reverses) and of the crank
        torque (the motor work integrand ``max(T, 0)``).
        """
        bp = self.breakpoints()
        if refine:
            nodes, _ = self._gauss_panels(bp, n_gauss)
            bp = np.concatenate([bp, self._kink_angles(nodes, n_gauss)], axis=-1)
        return self._gauss_panels(bp, n_gauss)

    @staticmethod
    def _gauss_panels(bp, n_gauss):
        order = np.argsort(np.real(bp), axis=-1)
        bp = np.take_along_axis(bp, order, axis=-1)
        ends = np.concatenate([bp, bp[..., :1] + TWO_PI], axis=-1)
        a, b = ends[..., :-1], ends[..., 1:]
        x, wts = gauss_legendre(n_gauss)
        half = 0.5 * (b - a)
        nodes = (a + half)[..., None] + half[..., None] * x
        weights = half[..., None] * wts
        shape = nodes.shape[:-2] + (-1,)
        return nodes.reshape(shape), weights.reshape(shape)

    def _shared_real_design(self):
        """The one real design of a complex-step batch as a scalar design, or None (a
        model that does not know: every design is solved)."""
        return None

    def _kink_angles(self, nodes, n_gauss: int) -> Array:
        """Zeros of the kink signals between consecutive nodes, ``batch + (n_roots,)``.

        Brackets from sign changes between nodes of one panel (a sign change
        across a panel end is a jump at a breakpoint, already a panel end), safeguarded
        Newton on the real design, then one Newton step in the design's dtype so that a complex-step
        perturbation carries the implicit derivative of each root. Designs of a
        batch with fewer roots are padded with a copy of their first node (an
        empty panel).
        """
        real = self.real_design()
        th = np.real(nodes)
        full = th.shape[:-1]
        # a complex-step batch: every design has the same real part, so one solves for all
        one = self._shared_real_design()
        if one is not None and th.ndim > 1 and np.all(th == th.reshape(-1, th.shape[-1])[0]):
            real, th = one, th.reshape(-1, th.shape[-1])[0]
        key = real._kink_key(th, n_gauss)
        found = _KINK_CACHE.get(key) if key is not None else None
        if found is None:
            found = real._real_kinks(th, n_gauss)
            if key is not None:
                _KINK_CACHE[key] = found + (real,)  # holding the objects whose ids key it
                if len(_KINK_CACHE) > KINK_CACHE_SIZE:
                    _KINK_CACHE.pop(next(iter(_KINK_CACHE)))
        if found[0] is None:
            return np.zeros(full + (0,), dtype=self.dtype)
        root, lo, hi, which = found[:4]

        def pick(model, x):
            s = np.stack([np.broadcast_to(g, x.shape) for g in model._kink_signals(x)])
            return np.take_along_axis(s, which[None], 0)[0]

        if not np.issubdtype(self.dtype, np.complexfloating):
            return np.broadcast_to(root, full + root.shape[-1:])
        # one Newton step in the design's (complex) dtype from the exact real root:
        # Im(root) = -h (dg/dp) / (dg/dtheta), the implicit derivative of the root,
        # with dg/dtheta by the complex step in the angle on the real design
        h = COMPLEX_STEP
        slope = np.imag(np.broadcast_to(pick(real, root + 1j * h), root.shape)) / h
        if root.shape[:-1] != full:  # solved once for the batch
            root, lo, hi, which, slope = (
                np.broadcast_to(a, full + a.shape[-1:]).copy() for a in (root, lo, hi, which, slope)
            )
        empty = lo == hi
        g = np.broadcast_to(pick(self, root.astype(complex)), root.shape)
        return root - np.where(empty | (slope == 0), 0.0, g / np.where(slope == 0, 1.0, slope))

    def _real_kinks(self, th, n_gauss: int) -> tuple:
        """The kink roots of this real design between the nodes ``th`` (one panel of
        ``n_gauss`` after another): ``(root, lo, hi, which)``, the brackets and the signal
        of each; ``(None,)`` if no signal changes sign."""
        sigs = self._kink_signals(th)
        n = th.shape[-1]
        # every signal's sign changes in one pass: the signals side by side on one axis
        g = np.concatenate([np.broadcast_to(s, th.shape) for s in sigs], axis=-1)
        change = np.sign(g[..., :-1]) * np.sign(g[..., 1:]) < 0
        change[..., n_gauss - 1 :: n_gauss] = False  # across a panel end (n is a multiple)
        count = change.sum(axis=-1)
        k = int(count.max()) if count.size else 0
        if k == 0:
            return (None,)
        # indices of the first k sign changes per design, padded with a copy of the first
        # node (an empty panel)
        idx = np.argsort(~change, axis=-1, kind="stable")[..., :k]
        valid = np.take_along_axis(change, idx, -1)
        which, at = np.divmod(idx, n)  # the signal of each bracket, the node in it
        lo = np.where(valid, np.take_along_axis(th, at, -1), th[..., :1])
        hi = np.where(valid, np.take_along_axis(th, np.minimum(at + 1, n - 1), -1), th[..., :1])
        which = np.where(valid, which, 0)

        def pick(x):
            s = np.stack([np.broadcast_to(g, x.shape) for g in self._kink_signals(x)])
            return np.take_along_axis(s, which[None], 0)[0]

        return self._bracket_roots(pick, lo, hi, which), lo, hi, which

    def _kink_key(self, th, n_gauss: int):
        """A key under which this real design's kink roots between ``th`` may be kept
        (:data:`_KINK_CACHE`), or None: not kept (the default)."""
        return None

    def _bracket_roots(self, sig, lo, hi, which, iters: int = ROOT_ITERS) -> Array:
        """Roots of ``sig`` inside the brackets ``[lo, hi]`` by the Illinois method.

        Regula falsi with the Illinois modification (Dowell & Jarratt 1971, BIT 11)
        converges superlinearly also where the signal kinks at its own zero (the
        guide force, whose friction reverses there), where Newton's method stalls.
        ``which`` names each bracket's kink signal (for models that evaluate the
        signals one by one). Vectorised over the brackets; real designs.
        """
        empty = lo == hi
        flo = np.broadcast_to(sig(lo), lo.shape).copy()
        fhi = np.broadcast_to(sig(hi), hi.shape).copy()
        side = np.zeros(lo.shape)
        x = lo
        for _ in range(iters):
            d = np.where(empty | (fhi == flo), 1.0, fhi - flo)
            xn = np.where(empty, lo, np.clip(hi - fhi * (hi - lo) / d, lo, hi))
            done = np.all(np.abs(xn - x) <= ROOT_TOL) or np.all(hi - lo <= ROOT_TOL)
            x = xn
            if done:
                break
            fx = np.broadcast_to(sig(x), x.shape)
            left = np.sign(fx) == np.sign(flo)  # the root is in [x, hi]
            # Illinois: halve the retained end's value when the same end is kept twice
            fhi = np.where(left & (side > 0), 0.5 * fhi, fhi)
            flo = np.where(~left & (side < 0), 0.5 * flo, flo)
            lo, flo = np.where(left, x, lo), np.where(left, fx, flo)
            hi, fhi = np.where(left, hi, x), np.where(left, fhi, fx)
            side = np.where(left, 1.0, -1.0)
            zero = fx == 0
            lo, hi = np.where(zero, x, lo), np.where(zero, x, hi)
        return x

    def energy(self, n_gauss: int = N_GAUSS) -> CycleEnergy:
        """Energy per cycle at constant crank speed (see :class:`CycleEnergy`)."""
        return self.cycle_work(n_gauss)[0]

    def cycle_work(self, n_gauss: int = N_GAUSS) -> tuple[CycleEnergy, CycleWork]:
        """The cycle energies and the cumulative work ``E(theta)`` behind the flywheel
        energy, from one evaluation of the drive at the quadrature nodes."""
        nodes, weights = self.cycle_nodes(n_gauss)
        resp = self.response(nodes)
        T = resp.torque
        om = np.asarray(self.omega)[..., None]
        input_work = np.sum(weights * T, axis=-1)
        motor_work = np.sum(weights * np.where(np.real(T) > 0, T, 0.0), axis=-1)
        friction_work = np.sum(weights * resp.friction_power / om, axis=-1)
        process_work = (
            sum((st.load.work if st.load is not None else 0.0) for st in self.stations)
            + 0.0 * input_work
        )
        mean_torque = input_work / TWO_PI
        work = CycleWork.from_nodes(nodes, T - mean_torque[..., None], n_gauss)
        return CycleEnergy(
            input_work=input_work,
            motor_work=motor_work,
            process_work=process_work,
            friction_work=friction_work,
            flywheel_energy=work.peak_to_peak,
            mean_torque=mean_torque,
        ), work

    # ----- press ratings --------------------------------------------------------
    def allowable_force(self, theta, torque_capacity) -> Array:
        """Allowable slide force ``M / |ds/dpsi|`` at station crank angles from TDC [N].

        MODEL.md: the largest slide force the drive's torque capacity ``M``
        [N m] allows; it rises toward BDC (``inf`` at the dead centres).
        """
        ds = self.slide_derivatives(theta, 1)
        lever = np.sqrt(ds[1] * ds[1])
        with np.errstate(divide="ignore"):
            return np.where(np.real(lever) > 0, torque_capacity / lever, np.inf)

    def rated_force(self, torque_capacity, rating_height) -> Array:
        """Rated force at the rating point ``rating_height`` above BDC [N]."""
        th = self.downstroke_angle(np.atleast_1d(rating_height))
        return self.allowable_force(th, torque_capacity)[..., 0]

    def load_margin(self, torque_capacity, n: int = 721) -> Array:
        """Smallest ratio allowable force / process load over each station's contact range.

        ``>= 1`` means every station's load stays under the allowable force curve.
        Shape ``batch + (n_stations,)``; ``inf`` for an idle station.
        """
        out = []
        H = float(np.min(np.real(self.stroke)))
        for st in self.stations:
            if st.load is None or st.load.peak_force <= 0:
                out.append(np.full(self.batch_shape, np.inf))
                continue
            h = np.linspace(0.0, min(st.load.contact_height, H), n)[1:]  # BDC: infinite
            F = st.load.force(h)
            allow = np.real(self.allowable_force(self.downstroke_angle(h), torque_capacity))
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(F > 0, allow / np.where(F > 0, F, 1.0), np.inf)
            out.append(np.min(ratio, axis=-1))
        return np.stack(out, axis=-1)

    def check_loads(self, torque_capacity) -> list[str]:
        """Messages for each station whose load exceeds the allowable force curve."""
        margin = np.atleast_1d(self.load_margin(torque_capacity))
        msgs = []
        for k, st in enumerate(self.stations):
            m = float(np.min(margin[..., k]))
            if m < 1.0:
                msgs.append(
                    f"station {k} ({st.name or (st.load.name if st.load else 'idle')}): the "
                    f"process load exceeds the allowable force curve of {torque_capacity:.6g} N m "
                    f"(smallest allowable/load ratio {m:.3f})"
                )
        return msgs


@dataclass
class CycleWork:
    """``E(theta) = int_0^theta (T - T_mean) dpsi`` over one cycle at constant speed [J].

    On each quadrature panel ``T - T_mean`` is its Legendre interpolant through the
    panel's Gauss nodes, integrated exactly: the same interpolant as
    :meth:`PressModel.energy`'s flywheel energy (``max E - min E``). Analytic in
    the design (complex-step safe); ``at(theta, k)`` gives ``E`` (k = 0) and its
    first two angle derivatives, so the flywheel energy can be the peak-to-peak
    aggregation of a signal whose extremes are refined exactly.
    """

    lower: Array  # panel start angles, batch + (P,) [rad]
    centre: Array  # batch + (P,)
    half: Array  # batch + (P,)
    start: Array  # E at each panel start, batch + (P,) [J]
    coef: Array  # Legendre coefficients of T - T_mean on each panel, batch + (P, n)

    @classmethod
    def from_nodes(cls, nodes, dT, n_gauss: int) -> CycleWork:
        x, Vinv, icoef = _legendre_tables(n_gauss)
        shape = dT.shape[:-1] + (-1, n_gauss)
        th = nodes.reshape(shape)
        half = (th[..., -1] - th[..., 0]) / (x[-1] - x[0])
        centre = th[..., 0] - half * x[0]
        d = dT.reshape(shape)
        if np.iscomplexobj(d):  # two real products: a real matrix times a complex one
            coef = np.real(d) @ Vinv.T + 1j * (np.imag(d) @ Vinv.T)
        else:
            coef = d @ Vinv.T
        ic = coef @ icoef.T  # antiderivative from z = -1
        total = half * np.sum(ic, axis=-1)  # P_k(1) = 1
        start = np.concatenate(
            [np.zeros_like(total[..., :1]), np.cumsum(total, axis=-1)[..., :-1]], axis=-1
        )
        return cls(centre - half, centre, half, start, coef)

    def peak_to_peak(self, n_fine: int = 64) -> Array:
        """``max E - min E`` over the cycle [J], the flywheel energy demand.

        The extremes are found on the real parts
        (:func:`pressopt.model.kernels.cumulative_extremes`: the best of ``n_fine`` points
        per panel, then Newton on ``E' = 0``); ``E`` is evaluated there in the design's
        dtype, so its complex-step derivative is ``dE/dp`` at the extremum (Danskin).
        """
        from .kernels import cumulative_extremes

        leg = np.polynomial.legendre
        g = self.coef.shape[-1]
        ic = self.antiderivative
        batch = self.half.shape[:-1]
        P = self.half.shape[-1]

        def flat(a, *tail):
            return np.ascontiguousarray(np.real(a)).reshape((-1, P) + tail)

        panel, z = cumulative_extremes(
            flat(self.coef, g),
            flat(ic, g + 1),
            flat(self.half),
            flat(self.start),
            np.linspace(-1.0, 1.0, n_fine),
            6,
        )
        panel, z = panel.reshape(batch + (2,)), z.reshape(batch + (2,))
        take = lambda a: np.take_along_axis(a, panel, -1)  # noqa: E731
        c = np.take_along_axis(ic, panel[..., None], -2)
        E = take(self.start) + take(self.half) * np.einsum("...k,...k->...", leg.legvander(z, g), c)
        return E[..., 0] - E[..., 1]

    def at(self, theta, order: int = 0) -> Array:
        """``d^k E / d theta^k`` at station-0 angles ``theta`` (shape (n,)), ``batch + (n,)``."""
        from .kernels import cumulative_at

        if order not in (0, 1, 2):
            raise ModelError(f"cumulative work: derivative order 0 to 2, got {order}")
        t = np.atleast_1d(np.asarray(theta))
        if np.iscomplexobj(t):
            if np.any(np.imag(t) != 0):
                raise ModelError("cumulative work: the angles must be real")
            t = np.real(t)
        t = np.ascontiguousarray(t, dtype=float).reshape(-1)
        t = t - TWO_PI * np.floor(t / TWO_PI)
        tables = self._kernel_tables
        out = np.empty((tables[0].shape[0], t.size), dtype=tables[1].dtype)
        cumulative_at(*tables, t, order, out)
        return out.reshape(self.half.shape[:-1] + (t.size,))

    @cached_property
    def _kernel_tables(self) -> tuple[Array, ...]:
        """The panels as :func:`pressopt.model.kernels.cumulative_at` takes them (contiguous, one
        row a design): made once, for every :meth:`at` of this cycle."""
        batch, P = self.half.shape[:-1], self.half.shape[-1]
        g = self.coef.shape[-1]
        dtype = np.result_type(self.coef, self.half, self.centre, self.start)

        def flat(a, *tail):
            return np.ascontiguousarray(
                np.broadcast_to(a, batch + (P,) + tail), dtype=dtype
            ).reshape((-1, P) + tail)

        up = np.ascontiguousarray(np.real(self.lower + 2 * self.half)).reshape(-1, P)
        return (
            up,
            flat(self.centre),
            flat(self.half),
            flat(self.start),
            flat(self.coef, g),
            flat(self.antiderivative, g + 1),
        )

    @cached_property
    def antiderivative(self) -> Array:
        """Legendre coefficients of ``E``'s part within each panel, batch + (P, g + 1)."""
        _, _, icoef = _legendre_tables(self.coef.shape[-1])
        return self.coef @ icoef.T


@dataclass(frozen=True)
class Press(PressModel):
    """A crank press drive with one or more crank–slider stations.

    Parameters
    ----------
    r, l, e : float or array_like
        Crank radius, rod length, offset [m] (batch of designs allowed).
    omega : float or array_like
        Crank speed [rad/s], > 0.
    phi : float or array_like
        Phase lead between successive stations [rad].
    stations : sequence of Station
        The die stations; default one idle station.
    masses, friction : Masses, Friction
        Per station (the flywheel inertia in ``masses`` once for the shaft).
    """

    r: Array | float
    l: Array | float
    e: Array | float = 0.0
    omega: Array | float = 1.0
    phi: Array | float = 0.0
    stations: Sequence[Station] = field(default_factory=lambda: (Station(),))
    masses: Masses = field(default_factory=Masses)
    friction: Friction = field(default_factory=Friction)

    def __post_init__(self):
        omega = check_finite("crank speed omega", self.omega)
        if np.any(np.real(omega) <= 0):
            raise ModelError(f"crank speed omega must be > 0 rad/s, got {shown(omega)} rad/s")
        check_finite("phase angle phi", self.phi)
        if len(self.stations) == 0:
            raise ModelError("a press needs at least one station")
        object.__setattr__(self, "stations", tuple(self.stations))
        self.geometry  # noqa: B018  (validates r, l, e now)

    @cached_property
    def geometry(self) -> CrankSlider:
        """The closed-form crank–slider of ``r``, ``l``, ``e``."""
        return CrankSlider(self.r, self.l, self.e)

    def with_(self, **changes) -> Press:
        """A copy with some fields replaced (``press.with_(r=0.046)``)."""
        return replace(self, **changes)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Shape of the design batch: ``r, l, e, omega, phi`` broadcast (``()`` for one)."""
        return np.broadcast_shapes(
            self.geometry.batch_shape, np.shape(self.omega), np.shape(self.phi)
        )

    @property
    def stroke(self) -> Array:
        """Stroke ``H = X_TDC - X_BDC`` [m]."""
        return self.geometry.stroke

    def kinematics(self, theta, station: int = 0):
        """Slide motion of station ``station`` at station-0 angles ``theta`` from TDC.

        Station ``k`` is at ``theta + k phi``; returns a
        :class:`~pressopt.model.mechanism.Kinematics` (``s, v, a, j`` ...).
        """
        off = np.asarray(self.station_offset(self.stations[station]))[..., None]
        return self.geometry.kinematics(np.atleast_1d(theta) + off, self.omega)

    @property
    def theta_bdc(self) -> Array:
        """Crank angle from TDC to BDC, the down-stroke angle [rad] (> pi for e > 0)."""
        return self.geometry.theta_bdc

    @property
    def time_ratio(self) -> Array:
        """Down-stroke angle / up-stroke angle [1]."""
        return self.geometry.time_ratio

    @property
    def max_pressure_angle(self) -> Array:
        """Largest rod angle to the slide axis over the cycle, ``asin((r + |e|) / l)`` [rad]."""
        return self.geometry.max_pressure_angle

    @property
    def shaft_inertia(self) -> float:
        """Inertia turning with the crankshaft besides the links (flywheel) [kg m^2]."""
        return self.masses.flywheel

    @property
    def dtype(self):
        """Dtype of the design: float, or complex under a complex step."""
        return np.result_type(self.r, self.l, self.e, self.omega, self.phi, float)

    @property
    def frictionless(self) -> bool:
        """True if no pin and no guide has friction (:attr:`Friction.is_zero`)."""
        return self.friction.is_zero

    def with_flywheel(self, inertia: float) -> Press:
        """A copy with the flywheel inertia [kg m^2] replaced."""
        return self.with_(masses=self.masses.with_(flywheel=inertia))

    #: the design variables of a crank–slider press and their display units
    design_variables = DESIGN_VARIABLES
    variable_units = {v.name: v.display for v in CRANK_SLIDER_VARIABLES.values()}

    def real_design(self) -> Press:
        """This press with the real parts of its design (no complex step): itself if it
        is real."""
        if not np.issubdtype(self.dtype, np.complexfloating):
            return self
        return self.with_(**{n: np.real(getattr(self, n)) for n in DESIGN_VARIABLES})

    def _kink_key(self, th, n_gauss: int):
        """The design's values, the ids of its stations, masses and friction (the cache
        entry holds them), ``n_gauss`` and the nodes."""
        vals = tuple(np.asarray(getattr(self, n), dtype=float).tobytes() for n in DESIGN_VARIABLES)
        return (
            type(self),
            vals,
            id(self.stations),
            id(self.masses),
            id(self.friction),
            n_gauss,
            np.shape(th),
            np.asarray(th).tobytes(),
        )

    def _shared_real_design(self) -> Press | None:
        """The one real design of a batch whose designs differ only in their imaginary
        parts (a complex-step batch), as a scalar design; else None."""
        vals = [np.real(np.asarray(getattr(self, n))) for n in DESIGN_VARIABLES]
        if not any(v.ndim for v in vals) or any(v.size and np.any(v != v.flat[0]) for v in vals):
            return None
        return self.with_(**{n: v.flat[0] for n, v in zip(DESIGN_VARIABLES, vals, strict=True)})

    def slide_derivatives(self, theta, order: int) -> list[Array]:
        """``d^k s / d theta^k``, ``k <= order``, at station crank angles from TDC [m/rad^k]."""
        return self.geometry.geometry(theta, order=order)[1]

    # ----- inverse dynamics ---------------------------------------------------
    def response(self, theta, psi_dot=None, psi_ddot=0.0) -> DriveResponse:
        """Inverse dynamics of the whole drive at station-0 angles ``theta`` from TDC.

        ``psi_dot`` defaults to the constant speed ``omega``.
        """
        forces = self._forces(theta, psi_dot, psi_ddot)
        n = len(self.stations)
        return DriveResponse(
            theta=forces.theta,
            omega=np.asarray(self.omega),
            stations=lambda: [forces.station(k) for k in range(n)],
            torque=forces.torque,
            main_bearing_force=forces.main_bearing_force,
            main_bearing_friction_power=forces.main_bearing_friction_power,
            total_friction_power=forces.friction_power,
        )

    @cached_property
    def _compiled(self) -> CompiledDrive:
        return CompiledDrive(
            self.geometry,
            self.masses,
            self.friction,
            [(st.index, st.load) for st in self.stations],
            self.phi,
        )

    def _forces(self, theta, psi_dot=None, psi_ddot=0.0) -> DriveForces:
        """The compiled inverse dynamics of every station (:class:`CompiledDrive`)."""
        theta = np.atleast_1d(theta)
        wd = np.asarray(self.omega)[..., None] if psi_dot is None else np.asarray(psi_dot)
        if np.real(wd).min() <= 0:
            raise ModelError("the crank speed psi_dot must stay > 0 rad/s")
        return self._compiled.forces(theta, wd, psi_ddot)

    def skeleton(self, theta) -> dict:
        """The drive drawn at station-0 angles ``theta`` (one scalar design) [m].

        ``links``: name -> array (2, k, n) of the joint positions along each link;
        ``ground``: (2, g) frame pivots; ``slide``: (2, n) the slide point; ``guide``:
        ((x0, y0), (x1, y1)) a segment of the slide line.
        """
        kin = self.geometry.kinematics(np.atleast_1d(theta), self.omega)
        O = np.zeros_like(kin.crank_pin)
        A, B = np.real(kin.crank_pin), np.real(kin.wrist_pin)
        e, y = float(np.real(self.e)), np.real(B[1])
        return {
            "links": {"crank": np.stack([O, A], axis=1), "rod": np.stack([A, B], axis=1)},
            "ground": np.zeros((2, 1)),
            "slide": B,
            "guide": (
                (e, float(y.min()) - 0.05 * float(np.ptp(y) + 0.01)),
                (e, float(y.max()) + 0.05 * float(np.ptp(y) + 0.01)),
            ),
        }

    def _local_breakpoints(self) -> list:
        """TDC, BDC and the two reversals of the rod's rotation (station angles)."""
        cs = self.geometry
        return [0.0 * cs.psi_tdc, cs.theta_bdc, np.pi / 2 - cs.psi_tdc, 1.5 * np.pi - cs.psi_tdc]

    def _bracket_roots(self, sig, lo, hi, which, iters: int = ROOT_ITERS) -> Array:
        """The Illinois method of :meth:`PressModel._bracket_roots`, bracket by bracket in
        the compiled kernel (each bracket stops on its own), where every load is a
        profile."""
        if self._compiled.own_loads:
            return super()._bracket_roots(sig, lo, hi, which, iters)
        return self._compiled.kink_roots(lo, hi, which, self.omega, ROOT_TOL, iters)

    def _kink_signals(self, theta) -> list[Array]:
        shape = np.broadcast_shapes(self.batch_shape + (1,), np.shape(theta))
        out, shaft, _ = self._compiled.run(theta, np.asarray(self.omega)[..., None], 0.0, shape)
        sigs = [shaft[0]]
        if self.friction.guide > 0:
            sigs += list(-out[3])  # the guide force N = -Bx of each station
        return sigs

    #: the start below is the root itself: one step carries the complex step, one polishes
    STROKE_NEWTON_STEPS = 2

    def _stroke_start(self, target, up: bool) -> Array:
        """The crank angle where ``s = target``, in closed form on the real geometry.

        ``X = r cos psi + sqrt(l^2 - (r sin psi - e)^2) = X_t`` squared is
        ``A sin psi + B cos psi = C`` with ``A = 2 r e``, ``B = 2 r X_t`` and
        ``C = r^2 + e^2 + X_t^2 - l^2``, so ``psi = atan2(A, B) +- acos(C / hypot(A, B))``.
        ``X`` falls monotonically on the down-stroke and rises on the up-stroke, so each
        has one root of ``X = X_t``; the squared equation has two per turn, hence no
        spurious one: ``+`` is the down-stroke, ``-`` the up-stroke.
        """
        cs = self.geometry
        r, l, e = (np.real(x)[..., None] for x in (cs.r, cs.l, cs.e))
        x_t = np.real(cs.x_tdc)[..., None] - np.asarray(target)
        A, B = 2.0 * r * e, 2.0 * r * x_t
        C = r * r + e * e + x_t * x_t - l * l
        half = np.arccos(np.clip(C / np.hypot(A, B), -1.0, 1.0))
        psi = np.arctan2(A, B) + (TWO_PI - half if up else half)
        return psi - np.real(cs.psi_tdc)[..., None]
