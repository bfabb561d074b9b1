"""A press whose stations are driven by a linkage drive (knuckle joint, six-bar, ...).

:class:`LinkagePress` is to a :class:`~pressopt.model.mechanism.LinkageDrive` template
what :class:`~pressopt.model.press.Press` is to the closed-form crank–slider: stations
on one crankshaft (station ``k`` leads station 0 by ``k phi``), one process load
per station, the inverse dynamics of the whole drive, cycle energies by
Gauss–Legendre panels split at every kink, stroke angles, feed window, allowable
force. All of that is shared (:class:`~pressopt.model.press.PressModel`); this module
supplies the drive: the general linkage solver of
:mod:`pressopt.model.mechanism.linkage`.

The design is the template's variables (link lengths, ground points) plus the
crank speed ``omega`` and the phase ``phi``. A batch of designs is a batch of
mechanisms, each solved once over all crank angles and kept in a small cache
(an optimiser's next iterate starts from the last solution). Complex designs and
complex crank angles are solved by one Newton step from the solved real
mechanism, so complex-step derivatives of every output (torque, reactions,
energies, stroke angles) are exact: the implicit derivatives of the closure.

Each station is a copy of the linkage on its own crank throw; the frame pivot O
of each carries its own pin friction, and the ``flywheel`` of the press turns
once with the shaft (the templates' own ``flywheel`` option adds to each
station's crank).
"""

from __future__ import annotations

import weakref
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from .._typing import Array
from ..errors import ModelError, shown
from ..units import TWO_PI
from .derivatives import COMPLEX_STEP
from .dynamics import StationDynamics, norm2
from .mechanism.base import SlideRates
from .mechanism.linkage import GROUND, Mechanism, Prismatic, Revolute, load_function
from .mechanism.templates import LinkageDrive
from .press import DriveResponse, PressModel, Station

__all__ = ["LinkagePress", "LinkageMotion"]

CACHE_SIZE = 48  # solved mechanisms kept per drive template
N_PRESSURE = 720  # samples of the pressure angle over the cycle

_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


@dataclass
class LinkageMotion(SlideRates):
    """Slide motion of one station (``s, v, a, j``; shapes ``batch + (n,)``)."""

    ds: list[Array]
    omega: Array | float


def _mechanisms(drive: LinkageDrive) -> OrderedDict:
    try:
        return _CACHE[drive]
    except KeyError:
        _CACHE[drive] = OrderedDict()
        return _CACHE[drive]


def _stack(items: list, batch: tuple[int, ...]) -> Array:
    """Per-design arrays (each ``tail``) -> ``batch + tail`` (a new array)."""
    if len(items) == 1:  # one design, the optimiser's usual case: a copy, no stacking
        return np.array(items[0]).reshape(batch + np.shape(items[0]))
    return np.stack(items).reshape(batch + np.shape(items[0]))


def _stack_vec(items: list, batch: tuple[int, ...]) -> Array:
    """Per-design vectors ``(2, n)`` -> ``(2,) + batch + (n,)`` (the Press convention)."""
    return np.moveaxis(_stack(items, batch), len(batch), 0)


@dataclass(frozen=True, eq=False)
class LinkagePress(PressModel):
    """A press with one or more stations driven by a linkage drive template.

    Parameters
    ----------
    drive : LinkageDrive
        The template (its ``x`` is the base design; its options give the link
        densities, the slide mass, pin and guide friction, gravity). Its own
        ``process`` option must be unset: the loads belong to the stations.
    omega : float or array_like
        Crank speed [rad/s], > 0.
    phi : float or array_like
        Phase lead between successive stations [rad].
    stations : sequence of Station
    flywheel : float
        Flywheel and shaft inertia about the crank axis [kg m^2], >= 0 (once for the
        shaft).
    x : array_like, optional
        The drive's design variables [SI], shape ``(n_x,)`` or ``batch + (n_x,)``
        (default: ``drive.x``); each is also an attribute (``press.r``).
    """

    drive: LinkageDrive
    omega: Array | float = 1.0
    phi: Array | float = 0.0
    stations: Sequence[Station] = field(default_factory=lambda: (Station(),))
    flywheel: float = 0.0
    x: Array | None = None

    STROKE_NEWTON_STEPS = 2  # from a converged real root: one step carries the derivative

    def __post_init__(self):
        if not isinstance(self.drive, LinkageDrive):
            raise ModelError(f"drive must be a LinkageDrive template, got {self.drive!r}")
        if self.drive.options.get("process") is not None:
            raise ModelError(
                "the drive template's own process load must be unset: give each "
                "station its load (Station(load=...))"
            )
        om = np.asarray(self.omega)
        if not np.all(np.isfinite(om)) or np.any(np.real(om) <= 0):
            raise ModelError(
                f"crank speed omega must be a finite number > 0 rad/s, got "
                f"{shown(self.omega)} rad/s"
            )
        if not np.all(np.isfinite(np.asarray(self.phi))):
            raise ModelError(f"phase angle phi must be finite, got {shown(self.phi)} rad")
        if not (np.isfinite(self.flywheel) and np.real(self.flywheel) >= 0):
            raise ModelError(
                f"flywheel inertia must be a finite number >= 0 kg m^2, got "
                f"{shown(self.flywheel)} kg m^2"
            )
        if len(self.stations) == 0:
            raise ModelError("a press needs at least one station")
        object.__setattr__(self, "stations", tuple(self.stations))
        x = self.drive.x if self.x is None else np.asarray(self.x)
        names = self.drive.names
        if x.shape[-1:] != (len(names),):
            raise ModelError(
                f"design vector x has shape {x.shape}; the last axis must hold "
                f"the {len(names)} variables {names}"
            )
        if not np.all(np.isfinite(x)):
            raise ModelError(f"design vector x must be finite, got {shown(x)}")
        lo, hi = self.drive.bounds
        xr = np.real(x)
        bad = (xr < lo - 1e-12 * np.abs(lo)) | (xr > hi + 1e-12 * np.abs(hi))
        if np.any(bad):
            k = int(np.flatnonzero(np.any(bad.reshape(-1, len(names)), axis=0))[0])
            v = self.drive.VARIABLES[k]
            raise ModelError(
                f"{type(self.drive).__name__}: {v.name} ({v.description}) must lie "
                f"in [{v.lower:.6g}, {v.upper:.6g}] (SI), got "
                f"{shown(xr.reshape(-1, len(names))[:, k])}"
            )
        object.__setattr__(self, "x", x)
        for d in self._designs:  # every design assembles and strokes once per revolution
            d[1].dead_centres()

    def __getattr__(self, name):
        if name.startswith("_") or name in ("drive", "x"):
            raise AttributeError(name)
        names = self.drive.names
        if name in names:
            return self.x[..., names.index(name)]
        raise AttributeError(f"{type(self).__name__} has no attribute {name!r}")

    # ----- the design ------------------------------------------------------------
    @property
    def design_variables(self) -> tuple[str, ...]:
        """The drive's variables (:attr:`LinkageDrive.names`), then ``omega`` and ``phi``."""
        return tuple(self.drive.names) + ("omega", "phi")

    @property
    def variable_units(self) -> dict[str, str]:
        """Display unit of each design variable: the drive's, ``rpm`` and ``deg``."""
        return dict(zip(self.drive.names, self.drive.units, strict=True)) | {
            "omega": "rpm",
            "phi": "deg",
        }

    def with_(self, **changes) -> LinkagePress:
        """A copy with design variables (``r=...``) or fields (``omega=...``) replaced."""
        names = self.drive.names
        cols = {k: changes.pop(k) for k in list(changes) if k in names}
        if cols:
            x = np.asarray(changes.get("x", self.x))
            shape = np.broadcast_shapes(x.shape[:-1], *(np.shape(v) for v in cols.values()))
            dt = np.result_type(x, *cols.values(), float)
            x = np.array(np.broadcast_to(x, shape + x.shape[-1:]), dtype=dt)
            for k, v in cols.items():
                x[..., names.index(k)] = v
            changes["x"] = x
        return replace(self, **changes)

    def real_design(self) -> LinkagePress:
        """A copy with the real parts of ``x``, ``omega`` and ``phi`` (no complex step)."""
        return replace(self, x=np.real(self.x), omega=np.real(self.omega), phi=np.real(self.phi))

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Shape of the design batch: ``x`` less its last axis, ``omega``, ``phi`` broadcast."""
        return np.broadcast_shapes(self.x.shape[:-1], np.shape(self.omega), np.shape(self.phi))

    @property
    def dtype(self):
        """Dtype of the design: float, or complex under a complex step."""
        return np.result_type(self.x, self.omega, self.phi, float)

    @property
    def shaft_inertia(self) -> float:
        """Inertia turning with the crankshaft besides the links (flywheel) [kg m^2]."""
        return self.flywheel

    @property
    def frictionless(self) -> bool:
        """True if no joint of the drive has friction (zero ``mu`` or pin radius)."""
        m = self.drive.mechanism
        return all(np.real(j.mu) == 0 or np.real(getattr(j, "radius", 1.0)) == 0 for j in m.joints)

    def with_flywheel(self, inertia: float) -> LinkagePress:
        """A copy with the flywheel inertia [kg m^2] replaced."""
        return replace(self, flywheel=inertia)

    def _mechanism(self, x) -> Mechanism:
        """The solved mechanism of one design vector (cached; warm from the last one)."""
        cache = _mechanisms(self.drive)
        key = (np.iscomplexobj(x), np.asarray(x).tobytes())
        m = cache.get(key)
        if m is None:
            warm = None
            if not np.iscomplexobj(x):
                warm = next(
                    (v for k, v in reversed(cache.items()) if not k[0] and v._nodes is not None),
                    None,
                )
            m = self.drive.build(x, warm=warm)
            if len(cache) >= CACHE_SIZE:
                cache.popitem(last=False)
            cache[key] = m
        else:
            cache.move_to_end(key)
        return m

    @cached_property
    def _designs(self) -> list:
        """``(index, real mechanism, mechanism of the design, omega, phi)`` per design."""
        batch = self.batch_shape
        x = np.broadcast_to(self.x, batch + self.x.shape[-1:])
        om = np.broadcast_to(self.omega, batch)
        ph = np.broadcast_to(self.phi, batch)
        out = []
        for idx in np.ndindex(*batch):
            xi = x[idx]
            m0 = self._mechanism(np.real(xi))
            mc = self._mechanism(xi) if np.iscomplexobj(xi) else m0
            out.append((idx, m0, mc, om[idx], ph[idx]))
        return out

    @staticmethod
    def _per_design(theta, batch, idx):
        theta = np.asarray(theta)
        if theta.ndim <= 1:
            return np.atleast_1d(theta)
        return np.broadcast_to(theta, batch + theta.shape[-1:])[idx]

    # ----- kinematics ------------------------------------------------------------
    @staticmethod
    def _kinematics(m0, mc, th, order):
        """Kinematics of ``mc`` at ``th``; a complex design or angle from the solved ``m0``."""
        complex_ = mc is not m0 or np.iscomplexobj(th)
        return mc.kinematics(th, 1.0, order=min(max(order, 2), 3), _seed=m0 if complex_ else None)

    def slide_derivatives(self, theta, order: int) -> list[Array]:
        """``d^k s / d theta^k``, ``k <= order <= 4``, at station crank angles from TDC.

        Order 4 (the refinement of acceleration peaks) takes the complex step of the
        third derivative in the angle, so it needs a real design and real angles.
        """
        if not 0 <= order <= 4:
            raise ModelError(f"slide derivatives of order 0 to 4, got {order}")
        batch = self.batch_shape
        rows, memo = [], {}
        for idx, m0, mc, _, _ in self._designs:
            th = self._per_design(theta, batch, idx)
            key = (id(m0), id(mc), th.dtype.str, th.tobytes())
            if key not in memo:  # the designs of a batch that share a real part
                kin = self._kinematics(m0, mc, th, order)
                ds = list(kin.ds[: min(order, 3) + 1])
                if order == 4:
                    if mc is not m0 or np.iscomplexobj(th):
                        raise ModelError("the fourth slide derivative needs a real design")
                    h = COMPLEX_STEP
                    kc = m0.kinematics(th + 1j * h, 1.0, order=3, _seed=m0)
                    ds.append(np.imag(kc.ds[3]) / h)
                memo[key] = ds
            rows.append(memo[key])
        return [_stack([r[k] for r in rows], batch) for k in range(order + 1)]

    def kinematics(self, theta, station: int = 0) -> LinkageMotion:
        """Slide motion of station ``station`` at station-0 angles ``theta`` from TDC."""
        off = np.asarray(self.station_offset(self.stations[station]))[..., None]
        ds = self.slide_derivatives(np.atleast_1d(theta) + off, 3)
        return LinkageMotion(ds, np.asarray(self.omega)[..., None])

    def _dead(self, name):
        vals = []
        for _, m0, mc, _, _ in self._designs:
            dc = mc.dead_centres(_seed=m0) if mc is not m0 else m0.dead_centres()
            vals.append(getattr(dc, name))
        return _stack(vals, self.batch_shape)

    @property
    def stroke(self) -> Array:
        """Slide stroke, TDC to BDC [m], an array of :attr:`batch_shape`."""
        return self._dead("stroke")

    @property
    def theta_bdc(self) -> Array:
        """Crank angle from TDC to BDC, the down-stroke angle [rad]."""
        return self._dead("theta_bdc")

    @property
    def time_ratio(self) -> Array:
        """Down-stroke angle / up-stroke angle [1]."""
        return self._dead("time_ratio")

    @property
    def max_pressure_angle(self) -> Array:
        """Largest angle of the slide link to the guide over the cycle [rad].

        The best of ``N_PRESSURE`` samples, refined by parabolas through three close
        points (real design); the value at the refined angle is evaluated on the
        design itself, so its complex step is the derivative of the maximum (Danskin).
        """
        th = np.linspace(0.0, TWO_PI, N_PRESSURE, endpoint=False)
        vals = []
        for _, m0, mc, _, _ in self._designs:
            pa = np.real(self.drive.pressure_angle(m0.kinematics(th, 1.0, order=2)))
            i = int(np.argmax(pa))
            t, d = th[i], th[1] - th[0]
            for _ in range(4):
                g = np.array([t - d, t, t + d])
                a, b, c = np.real(self.drive.pressure_angle(m0.kinematics(g, 1.0, order=2)))
                den = a - 2 * b + c
                if not den < 0:
                    break
                t = t + float(np.clip(0.5 * d * (a - c) / den, -d, d))
                d = max(d * 1e-2, 1e-6)
            kin = self._kinematics(m0, mc, np.array([t]), 2)
            vals.append(self.drive.pressure_angle(kin)[0])
        return _stack(vals, self.batch_shape)

    def pressure_angle(self, theta) -> Array:
        """Angle of the slide link to the guide at station angles ``theta`` [rad]."""
        batch = self.batch_shape
        vals = []
        for idx, m0, mc, _, _ in self._designs:
            th = self._per_design(theta, batch, idx)
            vals.append(self.drive.pressure_angle(self._kinematics(m0, mc, th, 2)))
        return _stack(vals, batch)

    def skeleton(self, theta) -> dict:
        """The drive drawn at station-0 angles ``theta`` (one scalar design) [m].

        ``links``: body name -> array (2, k, n) of its joints' positions (a ternary
        lever closes into a triangle); ``ground``: (2, g) frame pivots; ``slide``:
        (2, n) the slide point; ``guide``: a segment of the slide line.
        """
        _, m0, _, _, _ = self._designs[0]
        kin = m0.kinematics(np.atleast_1d(np.asarray(theta, dtype=float)), 1.0, order=2)
        c = kin.config
        pins: dict[str, list] = {}
        ground = []
        for j in m0.joints:
            if not isinstance(j, Revolute):
                continue
            body = j.b if j.a == GROUND else j.a
            w = np.real(c.point(body, j.at)[0])
            for side in (j.a, j.b):
                if side != GROUND:
                    pins.setdefault(side, []).append(w)
            if GROUND in (j.a, j.b):
                ground.append(w[:, 0])
        slide_body = m0.slide[0]
        links = {}
        for body, pts in pins.items():
            if body == slide_body or len(pts) < 2:
                continue
            if len(pts) > 2:
                pts = pts + [pts[0]]
            links[body] = np.stack(pts, axis=1)
        S = np.real(c.point(*m0.slide)[0])
        y = S[1]
        pad = 0.05 * float(np.ptp(y) + 0.01)
        g = next((j for j in m0.joints if isinstance(j, Prismatic)), None)
        ux, uy = (0.0, 1.0) if g is None else np.real(g.axis)
        x0 = float(S[0][0])
        guide = (
            (x0 + ux * (y.min() - pad - S[1][0]) / max(uy, 1e-9), float(y.min()) - pad),
            (x0 + ux * (y.max() + pad - S[1][0]) / max(uy, 1e-9), float(y.max()) + pad),
        )
        return {"links": links, "ground": np.stack(ground, axis=1), "slide": S, "guide": guide}

    # ----- inverse dynamics ------------------------------------------------------
    @cached_property
    def _joints(self) -> dict[str, str]:
        """Names of the main bearing, the crank pin and the slide pin of the drive."""
        m = self.drive.mechanism
        crank, slide = m.crank, m.slide[0]
        named = list(zip(m.joint_names, m.joints, strict=True))
        rev = [(n, j) for n, j in named if isinstance(j, Revolute)]
        main = next(n for n, j in rev if {j.a, j.b} == {GROUND, crank})
        pin = next((n for n, j in rev if crank in (j.a, j.b) and GROUND not in (j.a, j.b)), main)
        wrist = next((n for n, j in rev if slide in (j.a, j.b) and GROUND not in (j.a, j.b)), None)
        guide = next(
            (n for n, j in named if isinstance(j, Prismatic) and slide in (j.a, j.b)), None
        )
        return {"main": main, "pin": pin, "wrist": wrist, "guide": guide}

    def response(self, theta, psi_dot=None, psi_ddot=0.0) -> DriveResponse:
        """Inverse dynamics of the whole drive at station-0 angles ``theta`` from TDC.

        ``psi_dot`` defaults to the constant speed ``omega``.
        """
        return self._response(theta, psi_dot, psi_ddot)[0]

    def _response(self, theta, psi_dot=None, psi_ddot=0.0):
        theta = np.atleast_1d(theta)
        batch = self.batch_shape
        names = self._joints
        per_station = [[] for _ in self.stations]
        extras = [[] for _ in self.stations]
        memo = {}
        for idx, m0, mc, om, ph in self._designs:
            th = self._per_design(theta, batch, idx)
            wd = om if psi_dot is None else self._per_design(psi_dot, batch, idx)
            wdd = self._per_design(psi_ddot, batch, idx) if np.ndim(psi_ddot) else psi_ddot
            if np.any(np.real(wd) <= 0):
                raise ModelError("the crank speed psi_dot must stay > 0 rad/s")
            key = (
                id(m0),
                id(mc),
                complex(om),
                complex(ph),
                th.dtype.str,
                th.tobytes(),
                np.asarray(wd).tobytes(),
                np.asarray(wdd).tobytes(),
            )
            if key not in memo:  # the designs of a batch that share a real part
                res = []
                for st in self.stations:
                    u = th + st.index * ph
                    kin = self._kinematics(m0, mc, u, 2)
                    dyn = mc._dynamics(
                        kin.config, wd, wdd, True, kin.dead.y_bdc, process=load_function(st.load)
                    )
                    res.append(
                        (self._station(kin, dyn, wd, wdd, names), self._kink_parts(kin, dyn))
                    )
                memo[key] = res
            for k, (sd, kp) in enumerate(memo[key]):
                per_station[k].append(sd)
                extras[k].append(kp)
        stations = [self._merge(parts, batch) for parts in per_station]
        R_O = sum(s.main_bearing_force for s in stations)
        torque = sum(s.torque for s in stations) + self.flywheel * np.asarray(psi_ddot)
        zero = 0.0 * torque.real
        resp = DriveResponse(
            theta=np.broadcast_to(theta, torque.shape),
            omega=np.asarray(self.omega),
            stations=stations,
            torque=torque,
            main_bearing_force=R_O,
            main_bearing_friction_power=zero,
        )
        kinks = [[_stack([e[j] for e in ex], batch) for j in range(len(ex[0]))] for ex in extras]
        return resp, kinks

    def _station(self, kin, dyn, wd, wdd, names) -> dict:
        ds = kin.ds
        rx = dyn.reactions
        wrist = rx[names["wrist"]] if names["wrist"] else np.zeros((2, ds[0].size))
        # axial force of the slide link at the slide pin, + tension (pulls the slide
        # toward the link's other pin)
        body, j_from, j_to = self.drive.SLIDE_LINK
        m = kin.config.mechanism
        at = {n: j.at for n, j in zip(m.joint_names, m.joints, strict=True)}
        p = kin.config.point(body, at[j_from])[0]
        q = kin.config.point(body, at[j_to])[0]
        ex, ey = p[0] - q[0], p[1] - q[1]
        length = norm2(ex, ey)
        rod = (wrist[0] * ex + wrist[1] * ey) / length
        guide = dyn.guide_normal[names["guide"]] if names["guide"] else np.zeros(ds[0].shape)
        return {
            "theta": kin.theta,
            "psi": dyn.psi,
            "psi_dot": dyn.psi_dot,
            "psi_ddot": dyn.psi_ddot,
            "s": ds[0],
            "v": ds[1] * wd,
            "a": ds[2] * wd * wd + ds[1] * wdd,
            "height": kin.height,
            "process_force": dyn.process_force,
            "torque": dyn.torque,
            "crank_pin_force": rx[names["pin"]],
            "wrist_pin_force": wrist,
            "main_bearing_force": rx[names["main"]],
            "guide_force": guide,
            "rod_force": rod,
            "friction_power": dyn.friction_power,
            "process_power": dyn.process_power,
            "kinetic_energy": dyn.kinetic_energy,
            "potential_energy": dyn.potential_energy,
            "effective_inertia": dyn.effective_inertia,
            "iterations": dyn.iterations,
        }

    @staticmethod
    def _merge(parts: list[dict], batch) -> StationDynamics:
        vec = ("crank_pin_force", "wrist_pin_force", "main_bearing_force")
        out = {}
        for key in parts[0]:
            items = [
                np.broadcast_to(p[key], np.shape(p["s"]))
                if key in ("psi_dot", "psi_ddot")
                else p[key]
                for p in parts
            ]
            if key == "iterations":
                out[key] = max(items)
            elif key in vec:
                out[key] = _stack_vec(items, batch)
            else:
                out[key] = _stack(items, batch)
        return StationDynamics(**out)

    def _kink_parts(self, kin, dyn) -> list[Array]:
        """Signals whose zeros are kinks or jumps of the torque: the guide force of a
        guide with friction, the relative rotation rate of each pin with friction."""
        m = kin.config.mechanism
        out = []
        for n, j in zip(m.joint_names, m.joints, strict=True):
            if isinstance(j, Prismatic) and np.real(j.mu) > 0:
                out.append(dyn.guide_normal[n])
            elif (
                isinstance(j, Revolute)
                and np.real(j.mu * j.radius) > 0
                and GROUND not in (j.a, j.b)
            ):  # a frame pin turns one way only
                out.append(kin.config.angle(j.b)[1] - kin.config.angle(j.a)[1])
        return out

    # ----- hooks of the shared cycle machinery --------------------------------------
    def _local_breakpoints(self) -> list:
        tb = self.theta_bdc
        return [0.0 * tb, tb]

    def _kink_signals(self, theta) -> list[Array]:
        resp, kinks = self._response(theta)
        return [resp.torque] + [g for ks in kinks for g in ks]

    def _stroke_start(self, target, up: bool) -> Array:
        """Crossings of ``s = target`` on one half of the stroke, converged on the real
        design: linear interpolation on a grid, then Newton's method."""
        batch = self.batch_shape
        target = np.broadcast_to(target, batch + np.shape(target)[-1:])
        out, memo = [], {}
        for idx, m0, _, _, _ in self._designs:
            key = (id(m0), np.asarray(target[idx]).tobytes())
            if key in memo:
                out.append(memo[key])
                continue
            tb = m0.theta_bdc
            g = np.linspace(tb, TWO_PI, 121) if up else np.linspace(0.0, tb, 121)
            s = m0.kinematics(g, 1.0, order=2).ds[0]
            tgt = target[idx]
            if up:
                th = np.interp(tgt, s[::-1], g[::-1])
            else:
                th = np.interp(tgt, s, g)
            for _ in range(8):
                ds = m0.kinematics(th, 1.0, order=2).ds
                step = (ds[0] - tgt) / np.where(ds[1] == 0, 1.0, ds[1])
                th = np.clip(th - step, g[0], g[-1])
                if np.max(np.abs(step)) < 1e-14:
                    break
            memo[key] = th
            out.append(th)
        return _stack(out, batch)
