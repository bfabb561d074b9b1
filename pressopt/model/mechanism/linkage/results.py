"""What a solved linkage gives: its configuration (poses and their derivatives), dead
centres, kinematics over the crank angle and dynamics."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ...._typing import Array
from ....errors import ModelError
from ..base import SlideRates
from .parts import as_point

if TYPE_CHECKING:
    from .mechanism import Mechanism


# ----- results -------------------------------------------------------------------------
@dataclass
class Configuration:
    """Positions and their crank-angle derivatives at ``n`` crank angles.

    Attributes
    ----------
    psi : ndarray, shape (n,)
        Crank angle from the upward vertical [rad].
    q, q1, q2 : ndarray, shape (n, n_bodies, 3)
        Poses ``(x, y, phi)`` [m, m, rad] of the moving bodies and ``dq/dpsi``,
        ``d2q/dpsi2``; ``q3`` the third derivative when asked for (else ``None``).
    jac : ndarray, shape (n, m, m)
        The constraint Jacobian ``Phi_q``.
    """

    psi: Array
    q: Array
    q1: Array
    q2: Array
    q3: Array | None
    jac: Array
    mechanism: Mechanism

    def point(self, body: str, at) -> list[Array]:
        """World position of a drawn point of ``body`` and its ``psi`` derivatives.

        ``at`` is the point's drawn position (x, y) [m] or the name of one of the
        body's ``points``.

        Returns
        -------
        list of ndarray, each shape (2, n)
            ``[w, dw/dpsi, d2w/dpsi2]`` (and the third if ``q3`` was computed) [m/rad^k].
        """
        memo = self.__dict__.setdefault("_points", {})  # the same point, asked again
        try:
            got = memo.get((body, at))
        except TypeError:  # an unhashable location
            got = None
        if got is not None:
            return list(got)
        m = self.mechanism
        b = m._body_index(body)
        key = (body, at)
        if isinstance(at, str):
            pts = m.bodies[b - 1].points if b > 0 else {}
            if at not in pts:
                raise ModelError(f"body {body!r} has no point {at!r}; points: {sorted(pts)}")
            at = pts[at]
        loc = np.asarray(as_point(at)) - m._origin[b]
        out = _point_derivatives(self, b, loc)
        try:
            memo[key] = out
        except TypeError:
            pass
        return list(out)

    def angle(self, body: str) -> list[Array]:
        """Rotation of ``body`` from the drawing (CCW) and its ``psi`` derivatives [rad/rad^k]."""
        b = self.mechanism._body_index(body)
        if b == 0:
            z = np.zeros(self.psi.shape)
            return [z, z, z] + ([z] if self.q3 is not None else [])
        out = [self.q[:, b - 1, 2], self.q1[:, b - 1, 2], self.q2[:, b - 1, 2]]
        return out + ([self.q3[:, b - 1, 2]] if self.q3 is not None else [])

    @property
    def residual(self) -> Array:
        """Largest closure residual at each angle [m], shape (n,)."""
        phi = self.mechanism._phi(self.q, self.psi)
        return np.max(np.abs(phi), axis=-1)


def _point_derivatives(c: Configuration, b: int, loc) -> list[Array]:
    n = c.psi.shape[0]
    if b == 0:
        w = np.broadcast_to(np.asarray(loc, dtype=c.q.dtype)[:, None] + 0 * c.psi, (2, n))
        z = np.zeros((2, n), dtype=c.q.dtype)
        return [w, z, z] + ([z] if c.q3 is not None else [])
    qb, q1, q2 = c.q[:, b - 1], c.q1[:, b - 1], c.q2[:, b - 1]
    x, y, ph = qb[:, 0], qb[:, 1], qb[:, 2]
    cs, sn = np.cos(ph), np.sin(ph)
    rx, ry = cs * loc[0] - sn * loc[1], sn * loc[0] + cs * loc[1]
    x1, y1, p1 = q1[:, 0], q1[:, 1], q1[:, 2]
    x2, y2, p2 = q2[:, 0], q2[:, 1], q2[:, 2]
    third = c.q3 is not None
    dt = np.result_type(rx, q1, q2, *((c.q3,) if third else ()))
    out = np.empty((4 if third else 3, 2, n), dtype=dt)  # one block, no stacking
    out[0, 0], out[0, 1] = x + rx, y + ry
    out[1, 0], out[1, 1] = x1 - p1 * ry, y1 + p1 * rx
    p11 = p1 * p1
    out[2, 0], out[2, 1] = x2 - p2 * ry - p11 * rx, y2 + p2 * rx - p11 * ry
    if third:
        q3 = c.q3[:, b - 1]
        x3, y3, p3 = q3[:, 0], q3[:, 1], q3[:, 2]
        # d/dpsi of (-p2 ry - p1^2 rx) with ry' = p1 rx, rx' = -p1 ry
        out[3, 0] = x3 - p3 * ry - 3 * p1 * p2 * rx + p1**3 * ry
        out[3, 1] = y3 + p3 * rx - 3 * p1 * p2 * ry - p1**3 * rx
    return list(out)


@dataclass(frozen=True)
class DeadCentres:
    """Top and bottom dead centres of the slide (extremes of its height).

    Attributes
    ----------
    psi_tdc, psi_bdc : float
        Crank angles from the upward vertical [rad]: ``psi_tdc`` in ``(-pi, pi]``,
        ``psi_bdc`` in ``(psi_tdc, psi_tdc + 2 pi)``.
    y_tdc, y_bdc : float
        Height of the slide point at TDC and BDC [m].
    """

    psi_tdc: float
    psi_bdc: float
    y_tdc: float
    y_bdc: float

    @property
    def stroke(self):
        """``H = y_TDC - y_BDC`` [m]."""
        return self.y_tdc - self.y_bdc

    @property
    def theta_bdc(self):
        """Crank angle from TDC to BDC, the down-stroke angle [rad]."""
        return self.psi_bdc - self.psi_tdc

    @property
    def time_ratio(self):
        """Down-stroke angle / up-stroke angle [1]."""
        return self.theta_bdc / (2 * np.pi - self.theta_bdc)


@dataclass
class LinkageKinematics(SlideRates):
    """Slide motion of a linkage drive at constant crank speed (as :class:`Kinematics`).

    Attributes
    ----------
    theta : ndarray, shape (n,)
        Crank angle from TDC [rad].
    psi : ndarray, shape (n,)
        Crank angle from the upward vertical [rad].
    omega : float
        Crank speed [rad/s].
    ds : list of ndarray, shape (n,)
        ``[s, ds/dtheta, d2s/dtheta2, d3s/dtheta3]`` [m/rad^k]; ``s`` from TDC, positive down.
    height : ndarray
        Slide height above BDC ``H - s`` [m].
    config : Configuration
        The full solution (poses of every body).
    dead : DeadCentres
        TDC and BDC of the drive.
    pressure_angle, crank_pin, wrist_pin : ndarray or None
        Filled in by the drive templates (:mod:`pressopt.model.mechanism.templates`):
        the slide link's angle to the guide [rad] (n,), the crank pin and the slide
        pin [m] (2, n).
    """

    theta: Array
    psi: Array
    omega: float
    ds: list[Array]
    height: Array
    config: Configuration
    dead: DeadCentres
    pressure_angle: Array | None = None
    crank_pin: Array | None = None
    wrist_pin: Array | None = None

    @property
    def slide_point(self) -> Array:
        """Position of the slide point [m], shape (2, n)."""
        m = self.config.mechanism
        return self.config.point(*m.slide)[0]

    def pin(self, body: str, at) -> Array:
        """Position of a drawn point (or named point) of ``body`` [m], shape (2, n)."""
        return self.config.point(body, at)[0]


@dataclass
class LinkageDynamics:
    """Inverse dynamics along the crank angle (arrays of shape (n,) unless stated).

    Attributes
    ----------
    torque : driving torque on the crank, positive in the direction of rotation [N m]
    reactions : dict joint name -> ndarray (2, n), force of body ``a`` on body ``b`` [N]
        (revolute joints)
    guide_normal : dict joint name -> ndarray (n,), normal force of the guide on the
        slider along ``n = -R(phi_a) E u`` [N] (prismatic joints; ``+x`` for a vertical guide)
    guide_moment : dict joint name -> ndarray (n,), constraint moment of the guide on
        the slider (CCW) [N m]
    guide_friction : dict joint name -> ndarray (n,), friction force on the slider along
        the guide axis [N]
    friction_moment : dict joint name -> ndarray (n,), friction moment on body ``b`` (CCW)
        [N m]
    process_force : force of the process on the slide (+y) [N]
    power : driving power ``T psi_dot`` [W]
    process_power, friction_power : power absorbed by the process and dissipated by
        friction [W]
    kinetic_energy, potential_energy : [J] (potential: gravity, springs, constant forces)
    energy_rate : d(kinetic + potential)/dt [W]
    effective_inertia : ``q'^T M q'`` [kg m^2]; its ``psi`` derivative ``effective_inertia_d``
    iterations : friction iterations used
    """

    theta: Array
    psi: Array
    psi_dot: Array
    psi_ddot: Array
    torque: Array
    reactions: dict[str, Array]
    guide_normal: dict[str, Array]
    guide_moment: dict[str, Array]
    guide_friction: dict[str, Array]
    friction_moment: dict[str, Array]
    process_force: Array
    power: Array
    process_power: Array
    friction_power: Array
    kinetic_energy: Array
    potential_energy: Array
    energy_rate: Array
    effective_inertia: Array
    effective_inertia_d: Array
    multipliers: Array
    kinematics: LinkageKinematics | None
    iterations: int = 0

    def reaction_magnitude(self, joint: str) -> Array:
        """``sqrt(Rx^2 + Ry^2)`` of a revolute joint [N]."""
        r = self.reactions[joint]
        return np.sqrt(r[0] * r[0] + r[1] * r[1])
