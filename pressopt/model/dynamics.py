"""Inverse dynamics of one crank–slider station: torque, pin reactions, friction.

Newton–Euler equations of the three moving links (MODEL.md), written for a
general motion state ``(psi, psi_dot, psi_ddot)`` so that the same code serves
the constant-speed analysis and the forward dynamics. Frame: ``x`` right, ``y``
up, gravity ``(0, -g)``; the crank turns clockwise in this frame (``psi``
increases), so its counter-clockwise angular velocity is ``-psi_dot``; the drive
torque ``T`` is positive in the direction of rotation.

Sign of the reactions: ``R_O`` is the force of the frame on the crank at the main
bearing O, ``R_A`` the force of the crank on the rod at the crank pin A, ``R_B``
the force of the rod on the slide at the wrist pin B, ``N`` the horizontal force
of the guide on the slide.

Coulomb friction: a pin of coefficient ``mu`` and radius ``rho`` carries the
friction moment ``mu rho |R|`` against the relative rotation of its two links;
the guide carries ``mu_g |N|`` against the sliding. The moments change the
reactions they depend on, so the equations are solved consistently by a
fixed-point iteration at each angle (the map contracts with a factor of order
``mu rho / l``), in the compiled kernel of :mod:`pressopt.model.kernels`. Main-bearing
friction changes no reaction, only the torque, and is added on the summed shaft load.

Equations (rod: mass ``m_r``, centre ``G`` at ``c_r`` from A, centroidal inertia
``J_r``; slide: mass ``m_s``; ``dA = A - G``, ``dB = B - G``)::

    slide  y:  m_s yB'' = By - m_s g + F_p + f_g,      x: 0 = Bx + N
    rod    F:  m_r aG = R_A - R_B + (0, -m_r g)
    rod    M:  J_r beta'' = dA x R_A - dB x R_B + M_A,rod + M_B,rod
             => Bx = [J_r beta'' - M_rod - dAx (m_r aGy + m_r g + By)
                      + dAy m_r aGx + dBx By] / (dBy - dAy),   dBy - dAy = w > 0
    crank  F:  m_c aC = R_O - R_A + (0, -m_c g)
    crank  M:  T = J_c psi'' - A x R_A - m_c g Cx + M_A,crank-side + M_O
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .._typing import Array
from ..errors import ConvergenceError, ModelError, shown
from ..units import G
from .loads import ProcessLoad
from .mechanism.crank_slider import CrankSlider, check_finite

__all__ = ["Masses", "Friction", "StationDynamics", "station_dynamics", "sign"]

FRICTION_TOL = 1e-14  # relative change of the reactions that ends the iteration
FRICTION_MAX_ITER = 100


def sign(x) -> Array:
    """``sign`` of the real part (complex-step safe)."""
    return np.sign(np.real(x))


def norm2(x, y):
    """``sqrt(x^2 + y^2)``, analytic for complex arguments (unlike ``abs``/``hypot``)."""
    return np.sqrt(x * x + y * y)


@dataclass(frozen=True)
class Masses:
    """Masses and inertias of one station's links, and the flywheel.

    Lengths may be design variables; the link masses then follow them by the
    scaling law ``m = m_ref (L / L_ref) ** exponent`` (``exponent = 1``: a link of
    constant cross-section, mass per unit length ``m_ref / L_ref``). With
    ``*_ref_length = None`` the mass is fixed. Centres of mass and inertias default
    to uniform bars (MODEL.md): crank centre at ``r/2`` with ``m_c r^2 / 3`` about
    O, rod centre at ``l/2`` with centroidal ``m_r l^2 / 12``.

    Parameters
    ----------
    crank, rod, slide : float
        Masses [kg] (slide: with punch and upper die), >= 0.
    flywheel : float
        Inertia of the flywheel and everything that turns with the crank
        shaft [kg m^2], >= 0 (shared by all stations).
    crank_ref_length, rod_ref_length : float or None
        Reference crank radius and rod length of the given masses [m].
    crank_exponent, rod_exponent : float
        Exponents of the scaling laws.
    crank_com, rod_com : float or None
        Centre of mass as a fraction of the link length (from O along OA; from A
        along AB). Default 0.5.
    crank_gyration, rod_gyration : float or None
        Radius of gyration as a fraction of the link length (crank: about O;
        rod: about its centre). Defaults: uniform bars, ``1/sqrt(3)`` and
        ``1/sqrt(12)``.
    """

    crank: float = 0.0
    rod: float = 0.0
    slide: float = 0.0
    flywheel: float = 0.0
    crank_ref_length: float | None = None
    rod_ref_length: float | None = None
    crank_exponent: float = 1.0
    rod_exponent: float = 1.0
    crank_com: float = 0.5
    rod_com: float = 0.5
    crank_gyration: float = 1.0 / np.sqrt(3.0)
    rod_gyration: float = 1.0 / np.sqrt(12.0)

    def __post_init__(self):
        # real parts: a complex-step perturbation of a parameter is allowed
        for name in ("crank", "rod", "slide", "flywheel"):
            v = np.real(getattr(self, name))
            if not (np.isfinite(v) and v >= 0):
                unit = "kg m^2" if name == "flywheel" else "kg"
                raise ModelError(
                    f"mass {name} must be a finite number >= 0 {unit}, got {shown(v)} {unit}"
                )
        for name in ("crank_ref_length", "rod_ref_length"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and np.real(v) > 0):
                raise ModelError(f"{name} must be a length > 0 m or None, got {shown(v)} m")
        for name in ("crank_com", "rod_com", "crank_gyration", "rod_gyration"):
            v = np.real(getattr(self, name))
            if not (np.isfinite(v) and 0 <= v <= 1.5):
                raise ModelError(
                    f"{name} must be a fraction of the link length in [0, 1.5], got {shown(v)}"
                )

    def crank_mass(self, r):
        """Crank mass at crank radius ``r`` [kg] (fixed, or by its scaling law)."""
        if self.crank_ref_length is None:
            return self.crank + 0 * r
        return self.crank * (r / self.crank_ref_length) ** self.crank_exponent

    def rod_mass(self, l):
        """Rod mass at rod length ``l`` [kg] (fixed, or by its scaling law)."""
        if self.rod_ref_length is None:
            return self.rod + 0 * l
        return self.rod * (l / self.rod_ref_length) ** self.rod_exponent

    def with_(self, **changes) -> Masses:
        """A copy with some fields replaced (``masses.with_(flywheel=2.0)``)."""
        return replace(self, **changes)


@dataclass(frozen=True)
class Friction:
    """Coulomb friction coefficients and pin radii of one station.

    Parameters
    ----------
    main_bearing, crank_pin, wrist_pin : float
        Coefficients at O, A and B [1], >= 0.
    main_bearing_radius, crank_pin_radius, wrist_pin_radius : float
        Pin (journal) radii [m], >= 0.
    guide : float
        Slide-guide coefficient [1], >= 0.
    """

    main_bearing: float = 0.0
    crank_pin: float = 0.0
    wrist_pin: float = 0.0
    guide: float = 0.0
    main_bearing_radius: float = 0.0
    crank_pin_radius: float = 0.0
    wrist_pin_radius: float = 0.0

    def __post_init__(self):
        for f in self.__dataclass_fields__:  # real parts: complex steps are allowed
            v = np.real(getattr(self, f))
            if not (np.isfinite(v) and v >= 0):
                raise ModelError(f"friction {f} must be a finite number >= 0, got {shown(v)}")
        for f in ("main_bearing", "crank_pin", "wrist_pin", "guide"):
            if np.real(getattr(self, f)) > 1:
                raise ModelError(
                    f"friction coefficient {f} must be <= 1, got {shown(getattr(self, f))}"
                )

    @property
    def is_zero(self) -> bool:
        """True if no friction acts: zero coefficient or radius at each pin, zero at the guide."""
        return (
            self.main_bearing * self.main_bearing_radius == 0
            and self.crank_pin * self.crank_pin_radius == 0
            and self.wrist_pin * self.wrist_pin_radius == 0
            and self.guide == 0
        )


@dataclass
class StationDynamics:
    """Motion, forces and powers of one station (arrays of shape ``batch + (n,)``).

    ``torque`` is the torque this station needs at the crank, without the
    main-bearing friction and the flywheel (added on the shaft).
    """

    theta: Array  # crank angle of this station from its TDC [rad]
    psi: Array
    psi_dot: Array
    psi_ddot: Array
    s: Array  # slide displacement from TDC [m]
    v: Array  # slide velocity, positive down [m/s]
    a: Array  # slide acceleration, positive down [m/s^2]
    height: Array  # slide height above BDC [m]
    process_force: Array  # F_p on the slide, + resists the down-stroke [N]
    torque: Array  # [N m]
    crank_pin_force: Array  # R_A, shape (2,) + shape [N]
    wrist_pin_force: Array  # R_B [N]
    main_bearing_force: Array  # R_O [N]
    guide_force: Array  # N [N]
    rod_force: Array  # axial rod force at B, + tension [N]
    friction_power: Array  # pins A, B and guide [W]
    process_power: Array  # power absorbed by the process, -F_p yB' [W]
    kinetic_energy: Array  # crank (without flywheel), rod, slide [J]
    potential_energy: Array  # gravity, relative to O [J]
    effective_inertia: Array  # d(KE)/d(psi_dot^2/2) [kg m^2]
    iterations: int = field(default=0)


def station_dynamics(
    cs: CrankSlider,
    masses: Masses,
    friction: Friction,
    load,
    theta,
    psi_dot,
    psi_ddot=0.0,
    gravity: float = G,
) -> StationDynamics:
    """Newton–Euler inverse dynamics of one crank–slider station.

    Parameters
    ----------
    cs : CrankSlider
        Geometry (a batch of designs allowed).
    masses, friction : Masses, Friction
        Masses and inertias of the links; Coulomb friction of the pins and the guide.
    load : ProcessLoad or None
        Process load of the station (force versus height above BDC).
    theta : array_like
        Crank angle of the station from its TDC [rad]; last axis = angle axis.
    psi_dot, psi_ddot : array_like
        Crank speed [rad/s] (> 0) and acceleration [rad/s^2], broadcast against
        ``batch + (n,)``.
    gravity : float
        Acceleration of gravity, acting downward [m/s^2] (default: standard gravity).

    Returns
    -------
    StationDynamics
    """
    drive = CompiledDrive(cs, masses, friction, [(0, load)], 0.0, gravity)
    return drive.forces(theta, psi_dot, psi_ddot).station(0)


@dataclass
class DriveForces:
    """The raw output of the compiled inverse dynamics of a crank–slider press.

    ``station_fields``: shape ``(N_STATION_FIELDS, n_stations) + shape``;
    ``shaft_fields``: ``(N_SHAFT_FIELDS,) + shape`` (names in
    :mod:`pressopt.model.kernels`). :meth:`station` builds one station's
    :class:`StationDynamics` (its energies and rod force) from them on demand.
    """

    cs: CrankSlider
    masses: Masses
    shape: tuple
    angles: Array  # station-0 angles, broadcast against ``shape``
    speed: Array
    acceleration: Array
    offsets: list  # each station's lead over station 0 [rad]
    station_fields: Array
    shaft_fields: Array
    iterations: Array
    gravity: float

    @property
    def theta(self) -> Array:
        return np.broadcast_to(self.angles, self.shape)

    @property
    def psi_dot(self) -> Array:
        return np.broadcast_to(self.speed, self.shape)

    @property
    def psi_ddot(self) -> Array:
        return np.broadcast_to(self.acceleration, self.shape)

    @property
    def torque(self) -> Array:
        """Crank torque of the shaft (stations, main bearing, flywheel) [N m]."""
        return self.shaft_fields[0]

    @property
    def main_bearing_force(self) -> Array:
        """``(2,) + shape``: the summed station loads on the main bearing [N]."""
        return self.shaft_fields[1:3]

    @property
    def friction_power(self) -> Array:
        """All friction losses, main bearing included [W]."""
        return self.shaft_fields[3]

    @property
    def main_bearing_friction_power(self) -> Array:
        return self.shaft_fields[4]

    def station(self, k: int) -> StationDynamics:
        """Station ``k``'s motion, forces and energies (:class:`StationDynamics`)."""
        (T, Rx, Ry, Bx, By, Ox, Oy, fpow, Fp, X, X1, X2, sp, cp, b1, b2) = self.station_fields[:, k]
        cs, masses, gravity = self.cs, self.masses, self.gravity
        r, l, e, x_tdc, x_bdc, p0 = (
            x[..., None] for x in (cs.r, cs.l, cs.e, cs.x_tdc, cs.x_bdc, cs.psi_tdc)
        )
        theta = self.theta + np.asarray(self.offsets[k])[..., None]
        wd, wdd = self.psi_dot, self.psi_ddot
        m_c, m_r, m_s = masses.crank_mass(r), masses.rod_mass(l), masses.slide
        c_c = masses.crank_com * r
        J_c = m_c * (masses.crank_gyration * r) ** 2
        f_r = masses.rod_com
        J_r = m_r * (masses.rod_gyration * l) ** 2
        vAx, vAy = r * cp * wd, -r * sp * wd
        vB = X1 * wd
        aB = X2 * wd**2 + X1 * wdd
        vGx = (1 - f_r) * vAx
        vGy = (1 - f_r) * vAy + f_r * vB
        bd = b1 * wd
        u = r * sp - e
        w = X - r * cp
        Ay = r * cp
        ke = 0.5 * (J_c * wd**2 + m_r * (vGx**2 + vGy**2) + J_r * bd**2 + m_s * vB**2)
        pe = gravity * (m_c * (c_c / r) * Ay + m_r * ((1 - f_r) * Ay + f_r * X) + m_s * X)
        # effective inertia: KE = J_eff psi_dot^2 / 2 with the velocities per unit psi_dot
        j_eff = (
            J_c
            + m_r * (((1 - f_r) * r * cp) ** 2 + ((1 - f_r) * (-r * sp) + f_r * X1) ** 2)
            + J_r * b1**2
            + m_s * X1**2
        )
        return StationDynamics(
            theta=theta,
            psi=theta + p0,
            psi_dot=wd,
            psi_ddot=wdd,
            s=x_tdc - X,
            v=-vB,
            a=-aB,
            height=X - x_bdc,
            process_force=Fp,
            torque=T,
            crank_pin_force=np.stack((Rx, Ry)),
            wrist_pin_force=np.stack((Bx, By)),
            main_bearing_force=np.stack((Ox, Oy)),
            guide_force=-Bx,
            rod_force=(Bx * u - By * w) / l,
            friction_power=fpow,
            process_power=-Fp * vB,
            kinetic_energy=ke,
            potential_energy=pe,
            effective_inertia=j_eff,
            iterations=int(self.iterations[k]),
        )


def _load_table(loads) -> tuple[Array, Array, Array]:
    """The stations' PCHIP profiles padded into arrays for the kernel (knots, coefficients,
    knot counts; a station without a load has no knots, one whose load is any other
    object with a ``force(h)`` method a count of -1: its force is computed outside)."""
    profiles = []
    for ld in loads:
        own = ld is not None and not (
            isinstance(ld, ProcessLoad)
            and (type(ld).force is ProcessLoad.force or type(ld).profile is not ProcessLoad.profile)
        )
        profiles.append(None if ld is None or own else ld.profile())
    k = max([h.size for h, _ in filter(None, profiles)] + [2])
    dtype = np.result_type(float, *[c for _, c in filter(None, profiles)])
    knots = np.zeros((len(loads), k))
    coef = np.zeros((len(loads), 4, k - 1), dtype=dtype)
    count = np.array(
        [-1 if ld is not None and p is None else 0 for ld, p in zip(loads, profiles, strict=True)],
        dtype=np.int64,
    )
    for i, prof in enumerate(profiles):
        if prof is not None:
            h, c = prof
            knots[i, : h.size] = h
            coef[i, :, : h.size - 1] = c
            count[i] = h.size
    return knots, coef, count


class CompiledDrive:
    """Crank–slider stations on one shaft, packed for the compiled kernel once.

    ``stations``: ``(index, load)`` pairs (station ``k`` leads station 0 by
    ``index * phi``). The per-design constants (geometry, link masses and inertias)
    and the stations' load tables are arrays made here, so that each call of
    :meth:`forces` only lays out its angles. Complex designs (the complex step) are
    exact.
    """

    def __init__(
        self, cs: CrankSlider, masses: Masses, friction: Friction, stations, phi, gravity: float = G
    ):
        r, l = cs.r, cs.l
        self.cs, self.masses, self.gravity = cs, masses, gravity
        self.phi = np.asarray(phi)
        self.batch = np.broadcast_shapes(cs.batch_shape, self.phi.shape)
        m_c, m_r = masses.crank_mass(r), masses.rod_mass(l)
        design = [
            r,
            l,
            cs.e,
            cs.psi_tdc,
            cs.x_bdc,
            self.phi,
            m_c,
            m_r,
            masses.crank_com * r,
            m_c * (masses.crank_gyration * r) ** 2,
            m_r * (masses.rod_gyration * l) ** 2,
        ]
        fr = friction
        par = np.array(
            [
                masses.slide,
                masses.rod_com,
                fr.crank_pin,
                fr.crank_pin_radius,
                fr.wrist_pin,
                fr.wrist_pin_radius,
                fr.guide,
                fr.main_bearing,
                fr.main_bearing_radius,
                masses.flywheel,
                gravity,
            ]
        )
        self.loads = _load_table(tuple(ld for _, ld in stations))
        self.dtype = np.result_type(*design, par, self.loads[1], float)
        self.design = np.stack([np.broadcast_to(d, self.batch) for d in design], axis=-1).astype(
            self.dtype
        )
        self.par = par.astype(self.dtype)
        self.index = np.array([float(k) for k, _ in stations])
        self.offsets = [k * self.phi for k, _ in stations]
        # loads the kernel cannot evaluate (not a profile): their force comes from numpy
        self.own_loads = {s: ld for s, (_, ld) in enumerate(stations) if self.loads[2][s] < 0}

    def forces(self, theta, psi_dot, psi_ddot=0.0) -> DriveForces:
        """Inverse dynamics at station-0 crank angles ``theta`` from TDC [rad] (last axis
        the angle axis), crank speed ``psi_dot`` (> 0) and acceleration ``psi_ddot``,
        broadcast against ``batch + (n,)``."""
        theta = np.atleast_1d(check_finite("crank angle theta", theta))
        wd = check_finite("crank speed psi_dot", psi_dot)
        wdd = check_finite("crank acceleration psi_ddot", psi_ddot)
        shape = np.broadcast_shapes(self.batch + (1,), theta.shape, wd.shape, wdd.shape)
        out, shaft, iterations = self.run(theta, wd, wdd, shape)
        return DriveForces(
            cs=self.cs,
            masses=self.masses,
            shape=shape,
            angles=theta,
            speed=wd,
            acceleration=wdd,
            offsets=self.offsets,
            station_fields=out,
            shaft_fields=shaft,
            iterations=iterations,
            gravity=self.gravity,
        )

    def run(self, theta, wd, wdd, shape) -> tuple[Array, Array, Array]:
        """The kernel's station fields, shaft fields (shapes ``(k, n_stations) + shape``,
        ``(k,) + shape``) and friction iterations, for finite arrays ``theta``, ``wd``
        and ``wdd`` that broadcast to ``shape``."""
        from .kernels import N_SHAFT_FIELDS, N_STATION_FIELDS
        from .kernels import drive_forces as kernel

        dtype = np.result_type(self.dtype, theta, wd, wdd)
        nb, n = math.prod(shape[:-1]), shape[-1]
        knots, coef, count = self.loads
        if shape[:-1] == self.batch and dtype == self.dtype:
            des, par = self.design.reshape(nb, -1), self.par
        else:
            des = np.array(
                np.broadcast_to(self.design, shape[:-1] + self.design.shape[-1:]).reshape(nb, -1),
                dtype=dtype,
            )
            par = self.par.astype(dtype)
        coef = coef.astype(dtype, copy=False)

        def flat(a):  # writable copies: numba compiles readonly arrays as a type of their own
            k = n if np.shape(a)[-1:] == (n,) else 1
            return np.array(np.broadcast_to(a, shape[:-1] + (k,)).reshape(nb, k), dtype=dtype)

        ns = self.index.size
        given = np.zeros((ns, nb if self.own_loads else 1, n if self.own_loads else 1), dtype=dtype)
        for s, load in self.own_loads.items():
            given[s] = self._own_force(load, s, theta, wd, shape).reshape(nb, n)
        out = np.empty((N_STATION_FIELDS, ns, nb, n), dtype=dtype)
        shaft = np.empty((N_SHAFT_FIELDS, nb, n), dtype=dtype)
        iterations = kernel(
            flat(theta),
            flat(wd),
            flat(wdd),
            des,
            par,
            self.index,
            knots,
            coef,
            count,
            given,
            FRICTION_TOL,
            FRICTION_MAX_ITER,
            out,
            shaft,
        )
        if iterations.max() > FRICTION_MAX_ITER:
            raise ConvergenceError(
                f"friction iteration did not converge in {FRICTION_MAX_ITER} steps; friction "
                f"coefficients x pin radii are too large for this linkage"
            )
        return (
            out.reshape((N_STATION_FIELDS, ns) + shape),
            shaft.reshape((N_SHAFT_FIELDS,) + shape),
            iterations,
        )

    def _own_force(self, load, s: int, theta, wd, shape) -> Array:
        """Process force of station ``s`` whose load is a ``force(h)`` function: on the
        down-stroke at the slide's height above BDC."""
        cs = self.cs
        off = np.asarray(self.offsets[s])[..., None]
        _, ds, _, _ = cs.geometry(np.broadcast_to(theta, shape) + off, order=1)
        height = cs.stroke[..., None] - ds[0]
        down = np.real(ds[1] * np.broadcast_to(wd, shape)) > 0  # s rises: the slide goes down
        return np.where(down, load.force(height), 0.0)

    def kink_roots(self, lo, hi, which, omega, root_tol: float, iters: int) -> Array:
        """Zeros of the kink signals (0: shaft torque, ``k + 1``: station ``k``'s guide
        force) in the brackets ``[lo, hi]`` (``batch + (m,)``) at constant speed ``omega``
        (``batch``), by the compiled Illinois method (:func:`pressopt.model.kernels.kink_roots`).
        Real designs only."""
        from .kernels import kink_roots

        shape = lo.shape
        nb = math.prod(shape[:-1])
        flat = [
            np.array(np.broadcast_to(a, shape).reshape(nb, -1), dtype=t)
            for a, t in ((lo, float), (hi, float), (which, np.int64))
        ]
        des = np.array(
            np.real(np.broadcast_to(self.design, shape[:-1] + self.design.shape[-1:])).reshape(
                nb, -1
            )
        )
        wd = np.array(np.broadcast_to(np.real(omega), shape[:-1]).reshape(nb), dtype=float)
        knots, coef, count = self.loads
        if self.own_loads:
            raise ModelError("kink roots in the kernel need every load as a profile")
        roots, worst = kink_roots(
            *flat,
            wd,
            des,
            np.ascontiguousarray(np.real(self.par)),
            self.index,
            knots,
            np.ascontiguousarray(np.real(coef)),
            count,
            FRICTION_TOL,
            FRICTION_MAX_ITER,
            root_tol,
            iters,
        )
        if worst > FRICTION_MAX_ITER:
            raise ConvergenceError(
                f"friction iteration did not converge in {FRICTION_MAX_ITER} steps; friction "
                f"coefficients x pin radii are too large for this linkage"
            )
        return roots.reshape(shape)
