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
fixed-point iteration over all angles at once (the map contracts with a factor
of order ``mu rho / l``). Main-bearing friction changes no reaction, only the
torque, and is added by the caller on the summed shaft load.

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

from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from .errors import ConvergenceError, ModelError
from .mechanism.crank_slider import CrankSlider, _check_finite, pin_height_derivatives
from .units import G

Array = npt.NDArray[np.float64]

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
                raise ModelError(f"mass {name} must be a finite number >= 0, got {v!r}")
        for name in ("crank_ref_length", "rod_ref_length"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and np.real(v) > 0):
                raise ModelError(f"{name} must be a length > 0 m or None, got {v!r}")
        for name in ("crank_com", "rod_com", "crank_gyration", "rod_gyration"):
            v = np.real(getattr(self, name))
            if not (np.isfinite(v) and 0 <= v <= 1.5):
                raise ModelError(f"{name} must be a fraction of the link length in [0, 1.5], "
                                 f"got {v!r}")

    def crank_mass(self, r):
        if self.crank_ref_length is None:
            return self.crank + 0 * r
        return self.crank * (r / self.crank_ref_length) ** self.crank_exponent

    def rod_mass(self, l):
        if self.rod_ref_length is None:
            return self.rod + 0 * l
        return self.rod * (l / self.rod_ref_length) ** self.rod_exponent

    def with_(self, **changes) -> Masses:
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
                raise ModelError(f"friction {f} must be a finite number >= 0, got {v!r}")
        for f in ("main_bearing", "crank_pin", "wrist_pin", "guide"):
            if np.real(getattr(self, f)) > 1:
                raise ModelError(f"friction coefficient {f} must be <= 1, got {getattr(self, f)!r}")

    @property
    def is_zero(self) -> bool:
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
    load : ProcessLoad or None
        Process load of the station (force versus height above BDC).
    theta : array_like
        Crank angle of the station from its TDC [rad]; last axis = angle axis.
    psi_dot, psi_ddot : array_like
        Crank speed [rad/s] (> 0) and acceleration [rad/s^2], broadcast against
        ``batch + (n,)``.

    Returns
    -------
    StationDynamics
    """
    r, l, e, x_tdc, x_bdc = (x[..., None] for x in (cs.r, cs.l, cs.e, cs.x_tdc, cs.x_bdc))
    theta = np.atleast_1d(_check_finite("crank angle theta", theta))
    _check_finite("crank speed psi_dot", psi_dot)
    _check_finite("crank acceleration psi_ddot", psi_ddot)
    psi = theta + cs.psi_tdc[..., None]
    sp, cp = np.sin(psi), np.cos(psi)
    X, X1, X2 = pin_height_derivatives(sp, cp, r, l, e, 2)
    u = r * sp - e
    w = X - r * cp
    _, b1, b2 = CrankSlider.rod_angle(sp, cp, r, l, e)
    wd = np.asarray(psi_dot)
    wdd = np.asarray(psi_ddot)

    m_c = masses.crank_mass(r)
    m_r = masses.rod_mass(l)
    m_s = masses.slide
    c_c = masses.crank_com * r  # crank centre of mass from O along OA
    J_c = m_c * (masses.crank_gyration * r) ** 2  # about O
    f_r = masses.rod_com  # rod centre G = A + f_r (B - A)
    J_r = m_r * (masses.rod_gyration * l) ** 2  # about G

    # kinematics in time
    Ax, Ay = r * sp, r * cp
    vAx, vAy = r * cp * wd, -r * sp * wd
    aAx = -Ax * wd**2 + r * cp * wdd
    aAy = -Ay * wd**2 - r * sp * wdd
    vB = X1 * wd
    aB = X2 * wd**2 + X1 * wdd
    aGx = (1 - f_r) * aAx
    aGy = (1 - f_r) * aAy + f_r * aB
    vGx = (1 - f_r) * vAx
    vGy = (1 - f_r) * vAy + f_r * vB
    bd = b1 * wd
    bdd = b2 * wd**2 + b1 * wdd
    aCx, aCy = (c_c / r) * aAx, (c_c / r) * aAy
    # lever arms about G (dA = A - G = -f_r (B - A), dB = B - G = (1 - f_r)(B - A));
    # B - A = (-u, w)
    dAx, dAy = f_r * u, -f_r * w
    dBx, dBy = -(1 - f_r) * u, (1 - f_r) * w

    # process load: resists the down-stroke only (vB < 0)
    height = X - x_bdc
    if load is None:
        Fp = 0.0 * height
    else:
        Fp = np.where(sign(vB) < 0, load.force(height), 0.0)

    mu_A, rho_A = friction.crank_pin, friction.crank_pin_radius
    mu_B, rho_B = friction.wrist_pin, friction.wrist_pin_radius
    mu_g = friction.guide
    s_A = sign(-wd - bd)  # relative rotation crank - rod (CCW frame)
    s_B = sign(bd)  # rod - slide
    s_v = sign(vB)

    def solve(absA, absB, absN):
        fg = -mu_g * absN * s_v
        M_rod = mu_A * rho_A * absA * s_A - mu_B * rho_B * absB * s_B
        By = m_s * (aB + gravity) - Fp - fg
        Bx = (
            J_r * bdd - M_rod - dAx * (m_r * aGy + m_r * gravity + By) + dAy * m_r * aGx + dBx * By
        ) / (dBy - dAy)
        Rx = m_r * aGx + Bx
        Ry = m_r * aGy + m_r * gravity + By
        return Rx, Ry, Bx, By, fg

    zero = 0.0 * height
    Rx, Ry, Bx, By, fg = solve(zero, zero, zero)
    iterations = 0
    if not friction.is_zero:
        absA, absB, absN = norm2(Rx, Ry), norm2(Bx, By), np.sqrt(Bx * Bx)
        scale = np.max(np.abs(np.real(absA))) + np.max(np.abs(np.real(absB))) + 1e-300
        for iterations in range(1, FRICTION_MAX_ITER + 1):  # noqa: B007
            Rx, Ry, Bx, By, fg = solve(absA, absB, absN)
            nA, nB, nN = norm2(Rx, Ry), norm2(Bx, By), np.sqrt(Bx * Bx)
            change = max(np.max(np.abs(nA - absA)), np.max(np.abs(nB - absB)),
                         np.max(np.abs(nN - absN)))
            change_im = max(np.max(np.abs(np.imag(nA - absA))),
                            np.max(np.abs(np.imag(nB - absB))))
            absA, absB, absN = nA, nB, nN
            # the imaginary parts (complex step) converge at the same rate; their scale
            # is that of the current iterate (the frictionless one has none when only
            # a friction coefficient carries the step)
            scale_im = np.max(np.abs(np.imag(nA))) + np.max(np.abs(np.imag(nB))) + 1e-300
            if change <= FRICTION_TOL * scale and change_im <= FRICTION_TOL * scale_im:
                break
        else:
            raise ConvergenceError(
                f"friction iteration did not converge in {FRICTION_MAX_ITER} steps "
                f"(last change {change:.3g} N); friction coefficients x pin radii are too large "
                f"for this linkage"
            )

    absA, absB, absN = norm2(Rx, Ry), norm2(Bx, By), np.sqrt(Bx * Bx)
    M_A_crank = -mu_A * rho_A * absA * s_A
    Ox = m_c * aCx + Rx
    Oy = m_c * aCy + Ry + m_c * gravity
    torque = J_c * wdd - (Ax * Ry - Ay * Rx) - m_c * gravity * (c_c / r) * Ax + M_A_crank
    # wrist-pin force on the slide along B -> A is the rod tension
    rod_force = (Bx * u - By * w) / l
    rel_A = np.sqrt((-wd - bd) ** 2)
    friction_power = (
        mu_A * rho_A * absA * rel_A
        + mu_B * rho_B * absB * np.sqrt(bd * bd)
        + mu_g * absN * np.sqrt(vB * vB)
    )
    ke = 0.5 * (J_c * wd**2 + m_r * (vGx**2 + vGy**2) + J_r * bd**2 + m_s * vB**2)
    pe = gravity * (m_c * (c_c / r) * Ay + m_r * ((1 - f_r) * Ay + f_r * X) + m_s * X)
    # effective inertia: KE = J_eff psi_dot^2 / 2 with the velocities per unit psi_dot
    j_eff = (
        J_c
        + m_r * (((1 - f_r) * r * cp) ** 2 + ((1 - f_r) * (-r * sp) + f_r * X1) ** 2)
        + J_r * b1**2
        + m_s * X1**2
    )
    shape = np.broadcast_shapes(torque.shape, height.shape)
    return StationDynamics(
        theta=np.broadcast_to(theta, shape),
        psi=psi,
        psi_dot=np.broadcast_to(wd, shape),
        psi_ddot=np.broadcast_to(wdd, shape),
        s=x_tdc - X,
        v=-vB,
        a=-aB,
        height=height,
        process_force=Fp,
        torque=torque,
        crank_pin_force=np.stack(np.broadcast_arrays(Rx, Ry)),
        wrist_pin_force=np.stack(np.broadcast_arrays(Bx, By)),
        main_bearing_force=np.stack(np.broadcast_arrays(Ox, Oy)),
        guide_force=-Bx,
        rod_force=rod_force,
        friction_power=friction_power,
        process_power=-Fp * vB,
        kinetic_energy=ke,
        potential_energy=pe,
        effective_inertia=j_eff,
        iterations=iterations,
    )
