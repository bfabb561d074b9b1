"""General planar linkage solver: loop closure, kinematics, inverse dynamics, derivatives.

A planar mechanism of rigid bodies joined by revolute and prismatic joints, one
of them the crank, driven by its angle ``psi`` (MODEL.md: from the upward
vertical, increasing in the direction of rotation, clockwise in ``x``-``y``).

Description by data
-------------------
The mechanism is *drawn* once, assembled, at the crank angle ``psi_ref``: every
joint location, centre of mass and marker point is given in world coordinates
of that drawing [m]. The drawing fixes the link geometry (the distances between
the joints of each body) and chooses the assembly branch. ``"ground"`` is the
fixed body.

Coordinates and equations
-------------------------
Absolute coordinates: each moving body ``b`` has the pose ``q_b = (x, y, phi)``,
the world position of its frame origin ``o_b`` (its centre of mass, or the mean of
its joints if it has no mass) and its rotation from the drawing (counter-clockwise).
A point drawn at ``p`` sits at ``w = (x, y) + R(phi) (p - o_b)``. Constraints
``Phi(q, psi) = 0``:

* revolute ``a``–``b`` at ``p``: ``w_a - w_b = 0`` (2 equations);
* prismatic, slider ``b`` on guide ``a`` along ``u``: ``n . (w_b - w_a) = 0`` with
  ``n = -R(phi_a) E u`` (``E`` the rotation by +90°: ``n`` is ``u`` turned clockwise,
  ``+x`` for a vertical guide ``u = (0, 1)``), and ``phi_b - phi_a = 0``;
* driver: ``phi_crank + (psi - psi_ref) = 0`` (the crank turns clockwise).

Gruebler's count ``3 n_bodies - 2 n_joints`` must be 1 (and the equations must be
independent: the rank is checked at the drawing). Positions come from Newton on
``Phi = 0``: a coarse continuation (nodes every 45 deg at most, two fronts leaving
the drawing forward and backward, third-order Taylor predictor and step control)
follows the drawn branch over one revolution; then all requested angles are
solved at once by batched Newton (one full and one chord step) from the septic
Hermite interpolant of the nodes (values and three derivatives at both ends).
With ``q' = dq/dpsi``: ``Phi_q q' = -Phi_psi``, ``Phi_q q'' = -gamma(q, q')``,
``Phi_q q''' = -gamma_3(q, q', q'')``. The branch is watched by the sign of
``det Phi_q`` (it changes only through a singular position) and by the distance of
each solution from its predictor. The linear systems are solved in the body
angles alone: the body translations are eliminated exactly through the constant
incidence block of the pin equations (:class:`_Solver`). A mechanism built with
``warm=`` a solved one of a nearby design starts from its solution instead of
the continuation (an optimiser's iterates).

Dynamics
--------
``M q_tt + Phi_q^T lambda = Q`` with ``M = diag(m, m, J_G)`` per body, ``Q`` the
applied forces (gravity, point forces, torques, springs, the process load on
the slide, friction). The multiplier of the driver row is the driving torque
``T`` (positive in the direction of rotation); that of a revolute joint is the
force of body ``a`` on body ``b``; that of a prismatic joint's first row, with
sign reversed, is the normal force of the guide on the slider along ``n``.
Coulomb friction (pins ``mu rho |R|`` against the relative rotation, guides
``mu |N|`` against the sliding) is solved consistently with the reactions by a
fixed-point iteration over all angles at once.

Derivatives
-----------
:func:`sensitivities` differentiates every output with respect to the design
variables of a mechanism *builder* (``x -> Mechanism``). The derivative of the
closure solution is the implicit one, ``dq/dx = -Phi_q^{-1} dPhi/dx``, and
likewise at the velocity, acceleration and force levels, where the partial
derivatives of the residuals are taken by the complex step (the builder and
the residuals are analytic; Martins, Sturdza & Alonso 2003). In practice: one
Newton step of the complex-perturbed system from the real solution is exactly
that implicit step, followed by the (complex) linear solves of the velocity,
acceleration and force levels. Exact to the closure tolerance.

Everything evaluated from a solution is written to accept complex numbers:
``sqrt(x*x + y*y)`` for magnitudes, signs of real parts.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..._typing import Array
from ...errors import AssemblyError, ConvergenceError, ModelError, shown
from ...units import G
from ..derivatives import COMPLEX_STEP
from .base import SlideRates

__all__ = [
    "GROUND",
    "Body",
    "Revolute",
    "Prismatic",
    "PointForce",
    "BodyTorque",
    "Spring",
    "Mechanism",
    "Configuration",
    "DeadCentres",
    "LinkageKinematics",
    "LinkageDynamics",
    "DOFError",
    "ClosureError",
    "SingularPositionError",
    "BranchError",
    "StrokeError",
    "sensitivities",
    "joint_builder",
]

GROUND = "ground"

NEWTON_TOL = 1e-14  # closure residual / characteristic length that ends Newton
NEWTON_MAX_ITER = 12
STEP_MAX = math.pi / 4  # largest continuation step [rad] (45 deg)
STEP_MIN = 1e-7  # smallest continuation step before the closure is declared lost [rad]
BRANCH_JUMP = 0.1  # |q - predictor| / (length x step) above which a step is refused
SINGULAR_RATIO = 1e-6  # |det J| / prod(column norms) below which a position is singular
FRICTION_TOL = 1e-13  # relative change of the multipliers that ends the friction iteration
FRICTION_MAX_ITER = 200


def _hermite_matrix(order: int) -> Array:
    """Maps ``[f(0), f'(0), ..., f^(k)(0), f(1), ..., f^(k)(1)]`` to the coefficients of
    the two-point Hermite polynomial of degree ``2k + 1`` on ``[0, 1]``."""
    n = 2 * (order + 1)
    A = np.zeros((n, n))
    for j in range(order + 1):
        for i in range(j, n):
            c = math.factorial(i) / math.factorial(i - j)
            A[j, i] = c * (1.0 if i == j else 0.0)  # at t = 0 only t^j survives
            A[order + 1 + j, i] = c  # at t = 1
    return np.linalg.inv(A)


_HERMITE7 = _hermite_matrix(3)
_STRUCTURES: dict[tuple, tuple | None] = {}  # translation elimination by joint structure


# ----- errors ----------------------------------------------------------------------
class DOFError(ModelError):
    """Wrong number of degrees of freedom (Gruebler count) or dependent constraints.

    Attributes
    ----------
    count : int
        The Gruebler count ``3 n_bodies - 2 n_joints`` found (1 is required).
    """

    def __init__(self, message: str, count: int):
        super().__init__(message)
        self.count = count


class ClosureError(AssemblyError):
    """The loops cannot close at some crank angle.

    Attributes
    ----------
    psi : float
        Crank angle from the upward vertical where closure is lost [rad].
    loop : str
        The loop (bodies and joints) whose closure fails.
    """

    def __init__(self, message: str, psi: float, loop: str):
        super().__init__(message)
        self.psi, self.loop = psi, loop


class SingularPositionError(AssemblyError):
    """The constraint Jacobian loses rank (a dead centre / toggle of the drive).

    Attributes
    ----------
    psi : float
        Crank angle of the singular position [rad].
    """

    def __init__(self, message: str, psi: float):
        super().__init__(message)
        self.psi = psi


class BranchError(AssemblyError):
    """The solution left the drawn assembly branch."""


class StrokeError(AssemblyError):
    """The slide does not make exactly one stroke (two reversals) per crank revolution.

    Attributes
    ----------
    reversals : int
        The number of reversals found.
    """

    def __init__(self, message: str, reversals: int):
        super().__init__(message)
        self.reversals = reversals


# ----- the description ---------------------------------------------------------------
def _pt(p) -> tuple:
    if len(p) != 2:
        raise ModelError(f"a point must have 2 coordinates (x, y) [m], got {p!r}")
    return (p[0], p[1])


@dataclass(frozen=True)
class Body:
    """A rigid body of the mechanism.

    Parameters
    ----------
    name : str
        Unique name; ``"ground"`` is reserved for the frame.
    mass : float
        Mass [kg], >= 0.
    inertia : float
        Moment of inertia about the centre of mass [kg m^2], >= 0.
    com : (float, float), optional
        Centre of mass in the drawing [m]. Default: the mean of the body's joints.
    points : mapping of str to (float, float)
        Named marker points in the drawing [m] (outputs).
    """

    name: str
    mass: float = 0.0
    inertia: float = 0.0
    com: tuple | None = None
    points: Mapping[str, tuple] = field(default_factory=dict)


@dataclass(frozen=True)
class Revolute:
    """A pin joint between bodies ``a`` and ``b`` at the drawn location ``at`` [m].

    ``mu`` [1] and ``radius`` [m] give the Coulomb friction moment ``mu radius |R|``.
    The reaction reported is the force of ``a`` on ``b`` [N].
    """

    a: str
    b: str
    at: tuple
    name: str | None = None
    mu: float = 0.0
    radius: float = 0.0


@dataclass(frozen=True)
class Prismatic:
    """A slider ``b`` moving along a guide on body ``a``.

    The guide line passes through the drawn point ``at`` [m] with direction
    ``axis`` (fixed on ``a``); ``at`` is also the point of ``b`` where the guide
    forces act. ``mu`` [1] is the Coulomb coefficient of the guide.
    """

    a: str
    b: str
    at: tuple
    axis: tuple = (0.0, 1.0)
    name: str | None = None
    mu: float = 0.0


@dataclass(frozen=True)
class PointForce:
    """A constant force ``force`` [N] (world components) at the drawn point ``at`` of a body."""

    body: str
    at: tuple
    force: tuple


@dataclass(frozen=True)
class BodyTorque:
    """A constant counter-clockwise torque [N m] on a body."""

    body: str
    torque: float


@dataclass(frozen=True)
class Spring:
    """A linear spring between drawn points ``at_a`` of ``a`` and ``at_b`` of ``b``.

    ``stiffness`` [N/m] > 0, ``free_length`` [m] >= 0; tension ``k (L - L0)``.
    """

    a: str
    at_a: tuple
    b: str
    at_b: tuple
    stiffness: float
    free_length: float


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
        loc = np.asarray(_pt(at)) - m._origin[b]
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


def _csolve(A, b):
    """``A^-1 b`` (batched); for complex-step data (imaginary parts ~1e-30 of the real
    ones) by two real solves, exact to first order in the step:
    ``(A_r + i A_i)^-1 (b_r + i b_i) = x_r + i A_r^-1 (b_i - A_i x_r)``."""
    if not (np.iscomplexobj(A) or np.iscomplexobj(b)):
        return np.linalg.solve(A, b)
    Ar, Ai = np.real(A), np.imag(A)
    r = b.shape[-1]
    x = np.linalg.solve(Ar, np.concatenate([np.real(b), np.imag(b)], axis=-1))
    xr = x[..., :r]
    return xr + 1j * (x[..., r:] - np.linalg.solve(Ar, Ai @ xr))


def _cinv(A):
    """``A^-1`` (batched); complex-step data as in :func:`_csolve`:
    ``(A_r + i A_i)^-1 = A_r^-1 - i A_r^-1 A_i A_r^-1``."""
    if not np.iscomplexobj(A):
        return np.linalg.inv(A)
    Ari = np.linalg.inv(np.real(A))
    return Ari - 1j * (Ari @ np.imag(A) @ Ari)


def _kernel_array(v, dt) -> Array:
    """``v`` as a compiled kernel takes it: of type ``dt``, contiguous and writable (a
    read-only view would be another type, compiled anew)."""
    if isinstance(v, np.ndarray) and v.dtype == dt and v.flags.c_contiguous and v.flags.writeable:
        return v
    return np.array(v, dtype=dt)


class _Solver:
    """Linear solves with the constraint Jacobian ``J`` at ``N`` poses (batched).

    The translations of the bodies enter the revolute equations through a constant
    incidence block ``A_t`` (entries +-1). When ``A_t`` has full column rank (every
    body reaches the frame through pins), they are eliminated exactly with the
    constant pseudo-inverse ``A_t^+`` and the left null space ``N`` of ``A_t`` (one
    pair of rows per independent pin loop), which leaves a system ``R`` in the body
    angles alone (``n_bodies`` square instead of ``3 n_bodies``)::

        x_t = A_t^+ (b_r - A_phi x_phi)
        R x_phi = [N b_r; b_p - B_t A_t^+ b_r; b_c],
        R = [N A_phi; B_phi - B_t A_t^+ A_phi; C_phi]

    (rows: revolute ``r``, prismatic normal ``p``, angle and driver ``c``). The
    transposed system ``J^T lambda = f`` reduces to ``R^T``. ``det J = const det R``.
    """

    def __init__(self, mech: Mechanism, J):
        self.mech, self.J = mech, J
        red = mech._red
        self._RiT = None
        if red is None:
            self.R = J
            return
        rr, rp, rc, T, P, Ap, Nl = red
        self.Aphi = J[:, rr[:, None], P]
        self.Bt = J[:, rp[:, None], T]
        self.M = Ap @ self.Aphi
        self.R = np.concatenate(
            [Nl @ self.Aphi, J[:, rp[:, None], P] - self.Bt @ self.M, J[:, rc[:, None], P]], axis=1
        )

    def solve(self, b):
        """``x`` with ``J x = b``; ``b`` of shape (N, m) or (N, m, k)."""
        vec = b.ndim == 2
        if vec:
            b = b[..., None]
        red = self.mech._red
        if red is None:
            x = _csolve(self.R, b)
        else:
            rr, rp, rc, T, P, Ap, Nl = red
            br = b[:, rr]
            u = Ap @ br
            c = np.concatenate([Nl @ br, b[:, rp] - self.Bt @ u, b[:, rc]], axis=1)
            xp = _csolve(self.R, c)
            x = np.empty((b.shape[0], self.mech.n, b.shape[2]), dtype=np.result_type(xp, u))
            x[:, T] = u - self.M @ xp
            x[:, P] = xp
        return x[..., 0] if vec else x

    def solve_t(self, f, reuse: bool = False):
        """``lambda`` with ``J^T lambda = f``; ``f`` of shape (N, n) or (N, n, k).

        ``reuse`` keeps the inverse of ``R^T`` for repeated solves (the friction
        iteration).
        """
        vec = f.ndim == 2
        F = f[..., None] if vec else f
        red = self.mech._red
        if reuse and self._RiT is None:
            self._RiT = _cinv(np.swapaxes(self.R, -1, -2))
        if red is None:
            lam = self._RiT @ F if reuse else _csolve(np.swapaxes(self.R, -1, -2), F)
            return lam[..., 0] if vec else lam
        rr, rp, rc, T, P, Ap, Nl = red
        ft = F[:, T]
        rhs = F[:, P] - np.swapaxes(self.M, -1, -2) @ ft
        z = self._RiT @ rhs if reuse else _csolve(np.swapaxes(self.R, -1, -2), rhs)
        k0, k1 = Nl.shape[0], Nl.shape[0] + rp.size
        mu, lp, lc = z[:, :k0], z[:, k0:k1], z[:, k1:]
        lam = np.empty((F.shape[0], self.mech.m, F.shape[2]), dtype=z.dtype)
        lam[:, rr] = Ap.T @ (ft - np.swapaxes(self.Bt, -1, -2) @ lp) + Nl.T @ mu
        lam[:, rp] = lp
        lam[:, rc] = lc
        return lam[..., 0] if vec else lam

    def hadamard(self):
        """``|det R| / prod(column norms)`` in [0, 1] and the sign of ``det R``."""
        R = np.real(self.R)
        sgn, logdet = np.linalg.slogdet(R)
        cn = np.sum(np.log(np.sqrt(np.sum(R * R, axis=-2))), axis=-1)
        return np.exp(logdet - cn), sgn


# ----- the mechanism ---------------------------------------------------------------------
_OWN = object()  # "the mechanism's own process load"


def load_function(load):
    if load is None:
        return None
    if hasattr(load, "force"):
        return load.force
    if callable(load):
        return load
    raise ModelError(f"process load must be a callable force(h) or have .force(h), got {load!r}")


def _nonneg(what: str, v) -> None:
    if not (np.isfinite(np.real(v)) and np.real(v) >= 0):
        raise ModelError(f"{what} must be a finite number >= 0, got {shown(v)}")


class Mechanism:
    """A planar closed-loop mechanism driven by a crank, described by data.

    Parameters
    ----------
    bodies : sequence of Body
        The moving bodies.
    joints : sequence of Revolute or Prismatic
        Joints; ``"ground"`` names the frame.
    crank : str
        The driven body; it must have a revolute joint to the ground.
    slide : (str, (float, float) or str)
        The output: a body and a drawn point of it (or the name of one of its
        ``points``) whose height is the slide position (``s`` from TDC positive down).
    psi_ref : float
        Crank angle of the drawing, from the upward vertical [rad].
    loads : sequence of PointForce, BodyTorque or Spring
        Applied loads other than gravity and the process.
    process : callable or object with ``.force(h)``, optional
        Process force on the slide [N] (``+y``, resisting the down-stroke), a function
        of the height above BDC ``h`` [m], acting while the slide moves down. It must
        accept complex ``h`` for :func:`sensitivities`.
    gravity : float
        Gravitational acceleration [m/s^2], acting along ``-y``.
    name : str
        A label.
    warm : Mechanism, optional
        A solved mechanism of the same structure and a similar design (an optimiser's
        previous iterate): its solution seeds this one's (one batched Newton instead of
        the continuation; the continuation is the fallback).

    Raises
    ------
    ModelError
        Unknown or duplicate names, bad values.
    DOFError
        The Gruebler count is not 1 (redundant or missing constraints); the count
        found is in the message and in ``.count``.
    """

    def __init__(
        self,
        bodies: Sequence[Body],
        joints: Sequence[Revolute | Prismatic],
        crank: str,
        slide: tuple,
        psi_ref: float = 0.0,
        loads: Sequence = (),
        process=None,
        gravity: float = G,
        name: str = "linkage",
        warm: Mechanism | None = None,
    ):
        self.name = name
        self.bodies = tuple(bodies)
        self.joints = tuple(joints)
        self.loads = tuple(loads)
        self.gravity = gravity
        self.psi_ref = psi_ref
        self._process = load_function(process)
        names = [b.name for b in self.bodies]
        if GROUND in names:
            raise ModelError(f"{GROUND!r} is the frame; do not list it among the bodies")
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ModelError(f"duplicate body names: {dup}")
        self._names = [GROUND] + names
        self._index = {n: i for i, n in enumerate(self._names)}
        for b in self.bodies:
            _nonneg(f"mass of body {b.name!r} [kg]", b.mass)
            _nonneg(f"inertia of body {b.name!r} [kg m^2]", b.inertia)
        jn = []
        for k, j in enumerate(self.joints):
            if not isinstance(j, Revolute | Prismatic):
                raise ModelError(f"joint {k} must be a Revolute or a Prismatic, got {j!r}")
            for side in (j.a, j.b):
                if side not in self._index:
                    raise ModelError(
                        f"joint {k} ({j!r}) names the unknown body {side!r}; bodies: {self._names}"
                    )
            if j.a == j.b:
                raise ModelError(f"joint {k} joins body {j.a!r} to itself")
            _nonneg(f"friction coefficient of joint {k}", j.mu)
            if isinstance(j, Revolute):
                _nonneg(f"pin radius of joint {k} [m]", j.radius)
            jn.append(j.name or f"{'R' if isinstance(j, Revolute) else 'P'}{k}:{j.a}-{j.b}")
        if len(set(jn)) != len(jn):
            raise ModelError(f"duplicate joint names: {jn}")
        self.joint_names = tuple(jn)
        self.rev = [j for j in self.joints if isinstance(j, Revolute)]
        self.pri = [j for j in self.joints if isinstance(j, Prismatic)]
        pairs = list(zip(jn, self.joints, strict=True))
        self.rev_names = [n for n, j in pairs if isinstance(j, Revolute)]
        self.pri_names = [n for n, j in pairs if isinstance(j, Prismatic)]

        nb = len(self.bodies)
        count = 3 * nb - 2 * len(self.joints)
        if count != 1:
            kind = "a constraint is missing" if count > 1 else "a constraint is redundant"
            raise DOFError(
                f"mechanism {name!r}: Gruebler count 3 x {nb} bodies - 2 x {len(self.joints)} "
                f"joints = {count} degrees of freedom; a crank drive needs exactly 1 "
                f"({kind}: {abs(count - 1)} too {'few' if count > 1 else 'many'} joint equations)",
                count,
            )
        if crank not in self._index or crank == GROUND:
            raise ModelError(f"crank {crank!r} is not a moving body; bodies: {names}")
        if not any({j.a, j.b} == {GROUND, crank} for j in self.rev):
            raise ModelError(f"crank {crank!r} needs a revolute joint to {GROUND!r}")
        self.crank = crank
        if slide[0] not in self._index or slide[0] == GROUND:
            raise ModelError(f"slide body {slide[0]!r} is not a moving body; bodies: {names}")
        at = slide[1]
        if isinstance(at, str):
            pts = self.bodies[self._index[slide[0]] - 1].points
            if at not in pts:
                raise ModelError(f"body {slide[0]!r} has no point {at!r}; points: {sorted(pts)}")
            at = pts[at]
        self.slide = (slide[0], _pt(at))
        for ld in self.loads:
            if not isinstance(ld, PointForce | BodyTorque | Spring):
                raise ModelError(f"a load must be a PointForce, BodyTorque or Spring, got {ld!r}")
            for bn in [getattr(ld, "body", None), getattr(ld, "a", None), getattr(ld, "b", None)]:
                if bn is not None and bn not in self._index:
                    raise ModelError(f"load {ld!r} names the unknown body {bn!r}")
            if isinstance(ld, Spring) and not (
                np.real(ld.stiffness) > 0 and np.real(ld.free_length) >= 0
            ):
                raise ModelError(f"spring {ld!r}: stiffness must be > 0 N/m and free length >= 0 m")
        if not np.isfinite(np.real(psi_ref)):
            raise ModelError(f"psi_ref must be a finite crank angle [rad], got {shown(psi_ref)}")
        self._compile()
        self._nodes = None
        self._dead = None
        self._dead_seeded: tuple | None = None  # (seed, its dead centres on this design)
        self._warm = warm
        self._cache: dict = {}
        self._warm_dead = None
        if warm is not None and warm._dead is not None:
            self._warm_dead = (warm._dead.psi_tdc, warm._dead.psi_bdc)

    # ----- compilation --------------------------------------------------------------
    def _body_index(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise ModelError(f"unknown body {name!r}; bodies: {self._names}") from None

    def _compile(self) -> None:
        nb = len(self.bodies)
        pts: list[list] = [[] for _ in range(nb + 1)]
        for j in self.joints:
            p = _pt(j.at)
            pts[self._index[j.a]].append(p)
            pts[self._index[j.b]].append(p)
        allp = [p for ps in pts for p in ps]
        origin = [np.zeros(2)]
        for i, b in enumerate(self.bodies, start=1):
            if b.com is not None:
                origin.append(np.asarray(_pt(b.com)))
            elif pts[i]:
                origin.append(np.mean(np.asarray(pts[i]), axis=0))
            else:
                raise ModelError(f"body {b.name!r} has no joint")
        self._origin = np.stack(origin)  # (nb+1, 2)
        dt = self._origin.dtype
        arr = np.asarray(allp)
        ext = np.real(arr.max(axis=0) - arr.min(axis=0)) if arr.size else np.ones(2)
        self.length_scale = float(max(np.max(ext), 1e-3))

        n = 3 * nb
        self.n = n
        ncol = n + 1  # last column collects the ground's (discarded)

        def col(b, k):
            return 3 * (b - 1) + k if b > 0 else n

        nr, npr = len(self.rev), len(self.pri)
        self._nr, self._np = nr, npr
        ra = np.array([self._index[j.a] for j in self.rev], dtype=int)
        rb = np.array([self._index[j.b] for j in self.rev], dtype=int)
        pa = np.array([self._index[j.a] for j in self.pri], dtype=int)
        pb = np.array([self._index[j.b] for j in self.pri], dtype=int)
        rat = np.array([_pt(j.at) for j in self.rev]).reshape(nr, 2)
        pat = np.array([_pt(j.at) for j in self.pri]).reshape(npr, 2)
        self._ra, self._rb, self._pa, self._pb = ra, rb, pa, pb
        self._ra_loc = rat - self._origin[ra]
        self._rb_loc = rat - self._origin[rb]
        self._pa_loc = pat - self._origin[pa]
        self._pb_loc = pat - self._origin[pb]
        ax = np.array([_pt(j.axis) for j in self.pri]).reshape(npr, 2)
        axn = np.sqrt(ax[:, 0] * ax[:, 0] + ax[:, 1] * ax[:, 1]) if npr else np.zeros(0)
        if npr and np.any(np.real(axn) <= 0):
            raise ModelError("a prismatic joint has a zero axis")
        self._u0 = ax / axn[:, None] if npr else ax
        # guide normal: the axis turned clockwise by 90 deg (u = (0, 1) gives n = (1, 0))
        self._n0 = np.stack([self._u0[:, 1], -self._u0[:, 0]], axis=1) if npr else ax
        self._ic = self._index[self.crank]
        self.m = 2 * nr + 2 * npr + 1
        # one gather for every rotated local vector: ra, rb, pa, pb, guide normals
        self._gidx = np.concatenate([ra, rb, pa, pb, pa]).astype(int)
        self._gloc = np.concatenate(
            [self._ra_loc, self._rb_loc, self._pa_loc, self._pb_loc, self._n0]
        ).reshape(-1, 2)
        cuts = np.cumsum([0, nr, nr, npr, npr, npr])
        self._gsl = {
            k: slice(int(cuts[i]), int(cuts[i + 1]))
            for i, k in enumerate(["ra", "rb", "pa", "pb", "n"])
        }

        # constant entries and the positions of the variable ones
        J0 = np.zeros((self.m, ncol))
        for k in range(nr):
            a, b = ra[k], rb[k]
            J0[2 * k, col(a, 0)] = 1
            J0[2 * k + 1, col(a, 1)] = 1
            J0[2 * k, col(b, 0)] = -1
            J0[2 * k + 1, col(b, 1)] = -1
        for k in range(npr):
            r2 = 2 * nr + 2 * k + 1
            J0[r2, col(pb[k], 2)] = 1
            J0[r2, col(pa[k], 2)] = -1
        J0[self.m - 1, col(self._ic, 2)] = 1
        J0[:, n] = 0.0
        self._J0 = J0
        rows, cols = [], []
        rr = 2 * np.arange(nr)
        # revolute: d/dphi_a = (-ry_a, rx_a), d/dphi_b = (ry_b, -rx_b)
        rows += [rr, rr + 1, rr, rr + 1]
        cols += [
            [col(a, 2) for a in ra],
            [col(a, 2) for a in ra],
            [col(b, 2) for b in rb],
            [col(b, 2) for b in rb],
        ]
        pr = 2 * nr + 2 * np.arange(npr)
        rows += [pr] * 6
        cols += [
            [col(b, 0) for b in pb],
            [col(b, 1) for b in pb],
            [col(b, 2) for b in pb],
            [col(a, 0) for a in pa],
            [col(a, 1) for a in pa],
            [col(a, 2) for a in pa],
        ]
        self._jrows = np.concatenate([np.asarray(r, dtype=int) for r in rows])
        self._jcols = np.concatenate([np.asarray(c, dtype=int) for c in cols])

        # mass matrix (frame origins are the centres of mass of bodies with a com)
        mass = np.zeros(
            (nb + 1, 3),
            dtype=np.result_type(
                dt, *[b.mass for b in self.bodies], *[b.inertia for b in self.bodies]
            ),
        )
        for i, b in enumerate(self.bodies, start=1):
            mass[i] = (b.mass, b.mass, b.inertia)  # about the frame origin = the com
        self._mass = mass  # (nb+1, 3)
        self._mdiag = mass[1:].reshape(-1)
        # one-hot maps for scattering per-joint quantities to the bodies
        self._Ra = np.eye(nb + 1)[ra] if nr else np.zeros((0, nb + 1))
        self._Rb = np.eye(nb + 1)[rb] if nr else np.zeros((0, nb + 1))
        self._Pa = np.eye(nb + 1)[pa] if npr else np.zeros((0, nb + 1))
        self._Pb = np.eye(nb + 1)[pb] if npr else np.zeros((0, nb + 1))
        self._mu_r = np.array([j.mu * j.radius for j in self.rev])
        self._mu_p = np.array([j.mu for j in self.pri])
        self._friction = bool(np.any(np.real(self._mu_r) != 0) or np.any(np.real(self._mu_p) != 0))
        self._loops = self._find_loops()
        # elimination of the translations (see _Solver)
        rr = np.arange(2 * nr)
        rp = 2 * nr + 2 * np.arange(npr)
        rc = np.concatenate([2 * nr + 2 * np.arange(npr) + 1, [self.m - 1]]).astype(int)
        T = np.array([3 * i + k for i in range(nb) for k in (0, 1)], dtype=int)
        P = np.array([3 * i + 2 for i in range(nb)], dtype=int)
        # the elimination depends on the joint structure only: computed once per structure
        key = (nb, self._ic, tuple(ra), tuple(rb), tuple(pa), tuple(pb))
        if key not in _STRUCTURES:
            At = J0[rr][:, T]
            red = None
            U, S, _ = np.linalg.svd(At) if At.size else (None, np.zeros(0), None)
            if At.size and np.sum(S > 1e-10 * S[0]) == 2 * nb:
                red = (rr, rp, rc, T, P, np.linalg.pinv(At), U[:, 2 * nb :].T)
            _STRUCTURES[key] = red
        self._red = _STRUCTURES[key]
        self._kernel_args: dict = {}

    def _karg(self, dt) -> tuple | None:
        """This mechanism as the compiled kernels (:mod:`pressopt.model.linkage_kernels`) take
        it, for numbers of type ``dt``; None without the elimination of the translations
        (then the numpy path of :class:`_Solver` solves)."""
        if self._red is None:
            return None
        dt = np.dtype(dt)
        a = self._kernel_args.get(dt.char)
        if a is None:
            rr, rp, rc, T, P, Ap, Nl = self._red

            def i(v):
                return np.ascontiguousarray(v, dtype=np.int64)

            a = (
                dt.type(self.psi_ref),
                i(self._gidx),
                np.ascontiguousarray(self._gloc, dtype=dt),
                *(i(v) for v in (self._ra, self._rb, self._pa, self._pb)),
                int(self._ic),
                int(self._nr),
                int(self._np),
                *(i(v) for v in (rr, rp, rc, T, P)),
                np.ascontiguousarray(Ap, dtype=float),
                np.ascontiguousarray(Nl, dtype=float),
            )
            self._kernel_args[dt.char] = a
        return a

    def _find_loops(self) -> list[tuple[list[int], str]]:
        """Fundamental loops of the joint graph: (joint indices, description)."""
        nb1 = len(self._names)
        parent: dict[int, tuple[int, int]] = {0: (-1, -1)}
        order = [0]
        adj: list[list[tuple[int, int]]] = [[] for _ in range(nb1)]
        for k, j in enumerate(self.joints):
            a, b = self._index[j.a], self._index[j.b]
            adj[a].append((b, k))
            adj[b].append((a, k))
        tree = set()
        i = 0
        while i < len(order):
            u = order[i]
            i += 1
            for v, k in adj[u]:
                if v not in parent:
                    parent[v] = (u, k)
                    tree.add(k)
                    order.append(v)
        if len(parent) != nb1:
            loose = [self._names[b] for b in range(nb1) if b not in parent]
            raise ModelError(f"bodies {loose} are not connected to the ground by joints")

        def path(u):
            out = [u]
            while parent[out[-1]][0] >= 0:
                out.append(parent[out[-1]][0])
            return out

        loops = []
        for k, j in enumerate(self.joints):
            if k in tree:
                continue
            a, b = self._index[j.a], self._index[j.b]
            pa_, pb_ = path(a), path(b)
            common = next(x for x in pa_ if x in pb_)
            chain = pa_[: pa_.index(common) + 1] + pb_[: pb_.index(common)][::-1]
            if 0 in chain:  # start the description at the frame
                i0 = chain.index(0)
                chain = chain[i0:] + chain[:i0]
            bodies = chain + [chain[0]]
            js = [k]
            for x in pa_[: pa_.index(common)]:
                js.append(parent[x][1])
            for x in pb_[: pb_.index(common)]:
                js.append(parent[x][1])
            desc = (
                " - ".join(self._names[x] for x in bodies)
                + " (joints "
                + ", ".join(self.joint_names[x] for x in sorted(js))
                + ")"
            )
            loops.append((js, desc))
        return loops

    def _loop_of_row(self, row: int) -> str:
        nr = self._nr
        if row >= self.m - 1:
            return "the crank driver"
        if row < 2 * nr:
            jname = self.rev_names[row // 2]
        else:
            jname = self.pri_names[(row - 2 * nr) // 2]
        k = self.joint_names.index(jname)
        names = [d for js, d in self._loops if k in js]
        return "; ".join(names) if names else f"joint {jname}"

    @property
    def dof(self) -> int:
        """Gruebler count ``3 n_bodies - 2 n_joints`` (1 for a valid drive)."""
        return 3 * len(self.bodies) - 2 * len(self.joints)

    @property
    def body_names(self) -> list[str]:
        return self._names[1:]

    def reference_pose(self) -> Array:
        """Poses of the drawing, shape (n_bodies, 3)."""
        return np.concatenate([self._origin[1:], np.zeros((len(self.bodies), 1))], axis=1)

    # ----- residual, Jacobian, gamma (complex-safe) -------------------------------------
    def _full(self, q):
        z = np.zeros(q.shape[:-2] + (1, 3), dtype=q.dtype)
        return np.concatenate([z, q], axis=-2)

    def _geom(self, qf):
        """Rotated local vectors of the joints and the guide normals, and body positions."""
        ph = qf[..., self._gidx, 2]
        c, s = np.cos(ph), np.sin(ph)
        lx, ly = self._gloc[:, 0], self._gloc[:, 1]
        rx, ry = c * lx - s * ly, s * lx + c * ly
        x, y = qf[..., self._gidx, 0], qf[..., self._gidx, 1]
        return {k: (rx[..., v], ry[..., v], x[..., v], y[..., v]) for k, v in self._gsl.items()}

    def _phi_jac(self, q, psi, want_jac=True):
        qf = self._full(q)
        g = self._geom(qf)
        ph = qf[..., 2]
        rxa, rya, xra, yra = g["ra"]
        rxb, ryb, xrb, yrb = g["rb"]
        pb, pa = self._pb, self._pa
        ex = xra + rxa - xrb - rxb
        ey = yra + rya - yrb - ryb
        pxa, pya, xpa, ypa = g["pa"]
        pxb, pyb, xpb, ypb = g["pb"]
        nx, ny = g["n"][:2]
        dx = xpb + pxb - xpa - pxa
        dy = ypb + pyb - ypa - pya
        h1 = nx * dx + ny * dy
        h2 = ph[..., pb] - ph[..., pa]
        drv = ph[..., self._ic] + (psi - self.psi_ref)
        N = q.shape[0]
        F = np.empty((N, self.m), dtype=np.result_type(q, psi, self._ra_loc))
        nr, npr = self._nr, self._np
        F[:, 0 : 2 * nr : 2] = ex
        F[:, 1 : 2 * nr : 2] = ey
        F[:, 2 * nr : 2 * nr + 2 * npr : 2] = h1
        F[:, 2 * nr + 1 : 2 * nr + 2 * npr : 2] = h2
        F[:, -1] = drv
        if not want_jac:
            return F, None
        vals = np.concatenate(
            [
                -rya,
                rxa,
                ryb,
                -rxb,
                nx,
                ny,
                -nx * pyb + ny * pxb,
                -nx,
                -ny,
                -ny * dx + nx * dy + nx * pya - ny * pxa,
            ],
            axis=-1,
        )
        J = np.empty((N,) + self._J0.shape, dtype=F.dtype)
        J[:] = self._J0
        J[:, self._jrows, self._jcols] = vals
        return F, J[:, :, : self.n]

    def _phi(self, q, psi):
        return self._phi_jac(q, psi, want_jac=False)[0]

    def _gathered(self, qf, *rates):
        """Rotated local vectors ``(rx, ry)`` of every joint point and guide normal, the
        positions of their bodies, and the bodies' rates ``(xd, yd, wd)`` gathered in the
        same layout (see ``_gsl``)."""
        idx = self._gidx
        ph = qf[..., idx, 2]
        c, s = np.cos(ph), np.sin(ph)
        lx, ly = self._gloc[:, 0], self._gloc[:, 1]
        out = [c * lx - s * ly, s * lx + c * ly, qf[..., idx, 0], qf[..., idx, 1]]
        for r in rates:
            out += [r[..., idx, 0], r[..., idx, 1], r[..., idx, 2]]
        return out

    def _gamma(self, q, q1):
        """``gamma`` with ``Phi_q q'' = -gamma``: the velocity-product terms of ``Phi''``.

        With ``w = phi'`` of the body of a rotated vector ``p``: ``(R p)'' = phi'' E R p -
        w^2 R p``. Revolute: ``gamma = -w_a^2 p_a + w_b^2 p_b``. Prismatic ``n . d``:
        ``-w_a^2 n . d + 2 w_a (E n) . d' + n . (w_a^2 p_a - w_b^2 p_b)``.
        """
        rx, ry, x, y, xd, yd, w = self._gathered(self._full(q), self._full(q1))
        sl = self._gsl
        ra, rb, pa, pb, nn = sl["ra"], sl["rb"], sl["pa"], sl["pb"], sl["n"]
        w2 = w * w
        tx, ty = -w2 * rx, -w2 * ry
        nx, ny, wa = rx[:, nn], ry[:, nn], w[:, nn]
        dx = x[:, pb] + rx[:, pb] - x[:, pa] - rx[:, pa]
        dy = y[:, pb] + ry[:, pb] - y[:, pa] - ry[:, pa]
        d1x = xd[:, pb] - w[:, pb] * ry[:, pb] - xd[:, pa] + w[:, pa] * ry[:, pa]
        d1y = yd[:, pb] + w[:, pb] * rx[:, pb] - yd[:, pa] - w[:, pa] * rx[:, pa]
        g1 = (
            -wa * wa * (nx * dx + ny * dy)
            + 2 * wa * (-ny * d1x + nx * d1y)
            + nx * (tx[:, pb] - tx[:, pa])
            + ny * (ty[:, pb] - ty[:, pa])
        )
        return self._rows(tx[:, ra] - tx[:, rb], ty[:, ra] - ty[:, rb], g1, q, q1)

    def _gamma3(self, q, q1, q2):
        """``gamma_3`` with ``Phi_q q''' = -gamma_3``: the lower-order terms of ``Phi'''``.

        With ``w = phi'``, ``a = phi''``: ``(R p)''' = (phi''' E - 3 w a - w^3 E) R p``.
        Revolute: ``gamma_3 = (-3 w_a a_a - w_a^3 E) p_a - (-3 w_b a_b - w_b^3 E) p_b``.
        Prismatic ``n . d``: ``n''' . d + 3 n'' . d' + 3 n' . d'' + n . d'''`` without
        the ``q'''`` terms, ``n' = w_a E n``, ``n'' = a_a E n - w_a^2 n``.
        """
        rx, ry, x, y, xd, yd, w, xdd, ydd, al = self._gathered(
            self._full(q), self._full(q1), self._full(q2)
        )
        sl = self._gsl
        ra, rb, pa, pb, nn = sl["ra"], sl["rb"], sl["pa"], sl["pb"], sl["n"]
        c1, w3 = -3 * w * al, w * w * w
        tx, ty = c1 * rx + w3 * ry, c1 * ry - w3 * rx
        nx, ny, wa, aa = rx[:, nn], ry[:, nn], w[:, nn], al[:, nn]
        dx = x[:, pb] + rx[:, pb] - x[:, pa] - rx[:, pa]
        dy = y[:, pb] + ry[:, pb] - y[:, pa] - ry[:, pa]
        d1x = xd[:, pb] - w[:, pb] * ry[:, pb] - xd[:, pa] + w[:, pa] * ry[:, pa]
        d1y = yd[:, pb] + w[:, pb] * rx[:, pb] - yd[:, pa] - w[:, pa] * rx[:, pa]
        w2 = w * w
        ax_ = xdd - al * ry - w2 * rx  # second derivative of the world points
        ay_ = ydd + al * rx - w2 * ry
        d2x, d2y = ax_[:, pb] - ax_[:, pa], ay_[:, pb] - ay_[:, pa]
        n1x, n1y = -wa * ny, wa * nx
        n2x, n2y = -aa * ny - wa * wa * nx, aa * nx - wa * wa * ny
        g1 = (
            tx[:, nn] * dx
            + ty[:, nn] * dy
            + 3 * (n2x * d1x + n2y * d1y)
            + 3 * (n1x * d2x + n1y * d2y)
            + nx * (tx[:, pb] - tx[:, pa])
            + ny * (ty[:, pb] - ty[:, pa])
        )
        return self._rows(tx[:, ra] - tx[:, rb], ty[:, ra] - ty[:, rb], g1, q, q1, q2)

    def _rows(self, gx, gy, g1, *like):
        """Assemble per-joint terms into the constraint-row layout (zero elsewhere)."""
        N = gx.shape[0]
        out = np.zeros((N, self.m), dtype=np.result_type(*like, self._ra_loc))
        nr, npr = self._nr, self._np
        out[:, 0 : 2 * nr : 2] = gx
        out[:, 1 : 2 * nr : 2] = gy
        out[:, 2 * nr : 2 * nr + 2 * npr : 2] = g1
        return out

    # ----- Newton and continuation --------------------------------------------------------
    def _newton(self, q, psi, maxit=NEWTON_MAX_ITER, chord: int = 0):
        """Batched Newton; returns q, F, J (at the returned q), converged mask, iterations.

        ``chord`` steps after the first reuse its Jacobian (the chord method: from a
        predictor within ``e`` of the solution the error after a full and a chord step
        is ``O(e^3)``); the residual alone is evaluated before them.
        """
        tol = NEWTON_TOL * self.length_scale
        lin0, nchord = None, 0
        for it in range(maxit + 1):
            use_chord = lin0 is not None and nchord < chord
            F, J = self._phi_jac(q, psi, want_jac=not use_chord)
            res = np.max(np.abs(F), axis=-1)
            ok = res <= tol
            if np.all(ok) or it == maxit:
                if J is None:
                    F, J = self._phi_jac(q, psi)
                return q, F, J, ok, it
            try:
                if use_chord:
                    nchord += 1
                else:
                    lin0 = _Solver(self, J)
                dq = lin0.solve(F)
            except np.linalg.LinAlgError:  # an exactly singular matrix in the batch
                dq = np.full(F.shape, np.nan)
            q = q - dq.reshape(q.shape)
        raise AssertionError("unreachable")

    def _derivs(self, J, q, order=2, lin: _Solver | None = None):
        """``q'``, ``q''`` (and ``q'''``) from the Jacobian at a closed pose; complex-safe.

        ``J q' = -Phi_psi``, ``J q'' = -gamma(q, q')``, ``J q''' = -gamma_3(q, q', q'')``.
        """
        lin = _Solver(self, J) if lin is None else lin
        e = np.zeros(J.shape[:-1], dtype=J.dtype)
        e[:, -1] = -1.0
        q1 = lin.solve(e).reshape(q.shape)
        g = self._gamma(q, q1)
        q2 = -lin.solve(g).reshape(q.shape)
        q3 = None
        if order >= 3:
            q3 = -lin.solve(self._gamma3(q, q1, q2)).reshape(q.shape)
        return q1, q2, q3, lin

    def _check_rank(self, q) -> None:
        F, J = self._phi_jac(q[None], np.array([self.psi_ref]))
        sv = np.linalg.svd(np.real(J[0]), compute_uv=False)
        rank = int(np.sum(sv > 1e-9 * sv[0]))
        if rank < self.m:
            raise DOFError(
                f"mechanism {self.name!r}: the Gruebler count is 1 but the {self.m} constraint "
                f"equations (driver included) have rank {rank} at the drawing: "
                f"{self.m - rank} redundant constraint(s) and as many missing (or the "
                f"drawing is at a singular position: draw it at another crank angle)",
                self.dof + (self.m - rank),
            )

    def _fail(self, psi, q, F, why: str):
        row = int(np.argmax(np.abs(F[0]))) if F is not None and np.all(np.isfinite(F)) else 0
        loop = self._loop_of_row(row)
        deg = float(np.degrees(np.mod(psi, 2 * np.pi)))
        raise ClosureError(
            f"mechanism {self.name!r} cannot assemble at crank angle psi = {deg:.6g} deg "
            f"(from the upward vertical): {why}; the loop that fails to close is {loop}",
            float(psi),
            loop,
        )

    def _hadamard(self, J):
        """``|det R| / prod(column norms)`` and the sign of ``det R`` (see :class:`_Solver`)."""
        return _Solver(self, J).hadamard()

    def _continuation(self):
        """Nodes over one revolution, following the drawn branch from ``psi_ref``.

        Two fronts leave the drawing, one forward and one backward, each by steps of
        at most ``STEP_MAX`` (third-order Taylor predictor, step control), solved in
        the same batched Newton calls. They meet half a revolution away, where they
        must find the same assembly. Returns ``(psi, q, q', q'',
        q''', sign det)`` at the nodes, ``psi`` from ``psi_ref - pi`` to ``psi_ref + pi``.
        """
        if self._nodes is not None:
            return self._nodes
        if np.iscomplexobj(self._origin) or np.iscomplexobj(self._ra_loc):
            raise ModelError("a complex-perturbed mechanism is solved only from a real seed")
        if self._warm is not None:
            nodes = self._warm_nodes(self._warm)
            self._warm = None
            if nodes is not None:
                self._nodes = nodes
                return nodes
        q0 = self.reference_pose()
        self._check_rank(q0)
        psi0 = float(self.psi_ref)
        q, F, J, ok, _ = self._newton(q0[None], np.array([psi0]))
        if not ok[0]:
            self._fail(
                psi0, q, F, "Newton from the drawing does not converge (is the drawing assembled?)"
            )
        L = self.length_scale
        scale = np.tile([1 / L, 1 / L, 1.0], len(self.bodies))
        q1, q2, q3, lin = self._derivs(J, q, order=3)
        _, sgn0 = lin.hadamard()
        sgn0 = float(sgn0[0])
        direction = np.array([1.0, -1.0])
        psi_c = np.array([psi0, psi0])
        qc, q1c, q2c = np.repeat(q, 2, 0), np.repeat(q1, 2, 0), np.repeat(q2, 2, 0)
        q3c = np.repeat(q3, 2, 0)
        step = np.array([STEP_MAX, STEP_MAX])
        left = np.array([np.pi, np.pi])
        nodes = [[(psi0, q[0], q1[0], q2[0], q3[0])], []]
        while np.any(left > 1e-12):
            act = np.flatnonzero(left > 1e-12)
            h = np.minimum(step[act], left[act]) * direction[act]
            hh = h[:, None, None]
            pred = qc[act] + hh * (q1c[act] + hh / 2 * (q2c[act] + hh / 3 * q3c[act]))
            qn, F, J, ok, it = self._newton(pred, psi_c[act] + h)
            jump = np.max(np.abs((qn - pred).reshape(act.size, -1) * scale), axis=-1)
            lin = _Solver(self, J)
            had, sgn = lin.hadamard()
            good = ok & (jump <= BRANCH_JUMP * np.abs(h)) & (sgn == sgn0) & (had >= SINGULAR_RATIO)
            if np.all(good):
                q1n, q2n, q3n, _ = self._derivs(J, qn, order=3, lin=lin)
            elif np.any(good):
                q1n, q2n, q3n, _ = self._derivs(J[good], qn[good], order=3)
            for j, (f, g) in enumerate(zip(act, good, strict=True)):
                if not g:
                    if abs(h[j]) > STEP_MIN:
                        step[f] = abs(h[j]) / 2
                        continue
                    self._diagnose(psi_c[f], h[j], qc[f], q1c[f], q2c[f], sgn0)
                k = int(np.sum(good[:j]))
                psi_c[f] += h[j]
                left[f] -= abs(h[j])
                qc[f], q1c[f], q2c[f], q3c[f] = qn[j], q1n[k], q2n[k], q3n[k]
                nodes[f].append((psi_c[f], qn[j], q1n[k], q2n[k], q3n[k]))
                step[f] = min(STEP_MAX, step[f] * (2.0 if it <= 4 else 1.0))
        # the fronts meet half a revolution away: the same assembly (angles modulo 2 pi)?
        d = (nodes[0][-1][1] - nodes[1][-1][1]).reshape(-1, 3)
        d[:, 2] = np.angle(np.exp(1j * d[:, 2]))
        if np.max(np.abs(d[:, :2])) > 1e-8 * L or np.max(np.abs(d[:, 2])) > 1e-8:
            raise BranchError(
                f"mechanism {self.name!r}: followed forward and backward from the drawing at "
                f"psi = {np.degrees(psi0):.6g} deg, the linkage arrives at psi = "
                f"{np.degrees(psi0 + np.pi):.6g} deg in two different assemblies (a body "
                f"differs by {np.max(np.abs(d[:, :2])) * 1e3:.3g} mm): the path crosses a "
                f"bifurcation"
            )
        allnodes = nodes[1][::-1] + nodes[0]
        self._nodes = tuple(np.array([n[i] for n in allnodes]) for i in range(5)) + (sgn0,)
        return self._nodes

    def _warm_nodes(self, other: Mechanism):
        """Nodes from those of a similar mechanism (one batched Newton), or None."""
        try:
            opsi, oq, _, _, _, osgn = other._continuation()
        except (AssemblyError, ModelError):
            return None
        if len(other.bodies) != len(self.bodies) or other.m != self.m:
            return None
        # re-express the poses in this mechanism's body frames (origins may differ)
        shift = self._origin[1:] - other._origin[1:]
        c, s = np.cos(oq[..., 2]), np.sin(oq[..., 2])
        pred = oq.copy()
        pred[..., 0] += c * shift[:, 0] - s * shift[:, 1]
        pred[..., 1] += s * shift[:, 0] + c * shift[:, 1]
        pred[:, self._ic - 1, 2] = self.psi_ref - opsi
        L = self.length_scale
        ka = self._karg(float)
        if ka is not None:
            from ..linkage_kernels import closure

            tol = NEWTON_TOL * L
            q, q1, q2, q3, J, ok, _, had, sgn = closure(pred, opsi, *ka, tol, NEWTON_MAX_ITER, 0, 3)
        else:
            q, F, J, ok, _ = self._newton(pred, opsi)
        scale = np.tile([1 / L, 1 / L, 1.0], len(self.bodies))
        jump = np.max(np.abs((q - pred).reshape(len(opsi), -1) * scale))
        if not np.all(ok) or jump > BRANCH_JUMP * 0.1:
            return None
        if ka is None:
            lin = _Solver(self, J)
            had, sgn = lin.hadamard()
        if np.any(sgn != osgn) or np.any(had < SINGULAR_RATIO):
            return None
        if ka is None:
            q1, q2, q3, _ = self._derivs(J, q, order=3, lin=lin)
        return opsi.copy(), q, q1, q2, q3, osgn

    def _diagnose(self, psi_c, h, qc, q1c, q2c, sgn0):
        """A continuation step failed at the smallest step: name the cause and raise.

        Beyond a limit position the closure has no solution (ClosureError); through
        a bifurcation it has, and the Jacobian is (nearly) singular where the
        continuation stalled (SingularPositionError); otherwise the solution jumped
        to another assembly (BranchError).
        """
        _, Jc = self._phi_jac(qc[None], np.array([psi_c]))
        had, _ = self._hadamard(Jc)
        beyond, last_F = False, None
        for off in np.sign(h) * np.array([1e-5, 1e-4, 1e-3, 1e-2]):
            for start in (qc + off * q1c + 0.5 * off * off * q2c, qc):
                _, F, _, ok, _ = self._newton(start[None], np.array([psi_c + off]))
                beyond = beyond or bool(ok[0])
                last_F = F if last_F is None else last_F
        if not beyond:
            why = "the loop closure has no solution beyond this angle"
            if had[0] < 1e-3:
                why += " (the linkage reaches a limit position: two links come into line)"
            self._fail(psi_c, qc[None], last_F, why)
        if had[0] < 1e-3:
            raise SingularPositionError(
                f"mechanism {self.name!r}: singular position (dead centre / toggle: the "
                f"constraint Jacobian loses rank, assembly branches cross) at crank angle "
                f"psi = {np.degrees(psi_c):.6g} deg inside the working range",
                float(psi_c),
            )
        raise BranchError(
            f"mechanism {self.name!r}: the solution jumps to another assembly branch at "
            f"crank angle psi = {np.degrees(psi_c):.6g} deg"
        )

    # ----- positions at arbitrary crank angles ------------------------------------------------
    def _seed(self, psi) -> Array:
        """Predictor at real crank angles: septic Hermite interpolation between the two
        continuation nodes around each angle (``q`` and three derivatives at both)."""
        nodes_psi, nq, nq1, nq2, nq3, _ = self._continuation()
        psi = np.asarray(psi, dtype=float)
        p0 = nodes_psi[0]
        wrapped = p0 + np.mod(psi - p0, 2 * np.pi)
        k = np.clip(np.searchsorted(nodes_psi, wrapped) - 1, 0, len(nodes_psi) - 2)
        dh = nodes_psi[k + 1] - nodes_psi[k]
        t = (wrapped - nodes_psi[k]) / dh
        w = (t[:, None] ** np.arange(8)) @ _HERMITE7  # (n, 8) weights of the data
        h = dh[:, None, None]
        data = (
            nq[k],
            h * nq1[k],
            h * h * nq2[k],
            h**3 * nq3[k],
            nq[k + 1],
            h * nq1[k + 1],
            h * h * nq2[k + 1],
            h**3 * nq3[k + 1],
        )
        pred = sum(w[:, j, None, None] * d for j, d in enumerate(data))
        pred[:, self._ic - 1, 2] -= psi - wrapped
        self._seed_step = np.minimum(t, 1 - t) * dh
        return pred

    def _solve_real(self, psi, order: int = 2) -> tuple:
        """Converged poses (n, n_bodies, 3), Jacobian, its solver (None when the compiled
        kernels solve) and the first three derivatives of the poses (None when the numpy
        path solves; up to the ``order``-th) at real angles (n,).

        The last few solutions are kept: kinematics, dynamics and derivatives on the
        same grid solve the closure once.
        """
        psi = np.array(np.atleast_1d(psi), dtype=float)  # a writable copy (one kernel type)
        key = psi.tobytes()
        got = self._cache.get(key)
        if got is not None and got[1] >= order:
            return got[0]
        out = self._solve_fresh(psi, order)
        if got is None and len(self._cache) >= 8:
            self._cache.pop(next(iter(self._cache)))
        self._cache[key] = (out, order)
        return out

    def _solve_fresh(self, psi, order: int = 3) -> tuple:
        ka = self._karg(float)
        L = self.length_scale
        derivs = lin = None
        why = "Newton from the continuation does not converge"
        if ka is not None:  # the compiled kernel: seed, Newton, checks' data, derivatives
            from ..linkage_kernels import solve_fresh

            nodes = self._continuation()
            q, q1, q2, q3, J, ok, had, sgn, jump, hstep = solve_fresh(
                psi, *nodes[:5], _HERMITE7, *ka, NEWTON_TOL * L, NEWTON_MAX_ITER, 1, order,
                np.array([1 / L, 1 / L, 1.0]),
            )  # fmt: skip
            derivs = (q1, q2, q3)
            if not np.all(ok):
                i = int(np.flatnonzero(~ok)[0])
                self._fail(psi[i], q[i : i + 1], self._phi(q[i : i + 1], psi[i : i + 1]), why)
        else:
            pred = self._seed(psi)
            q, F, J, ok, _ = self._newton(pred, psi, chord=1)
            if not np.all(ok):
                i = int(np.flatnonzero(~ok)[0])
                self._fail(psi[i], q[i : i + 1], F[i : i + 1], why)
            scale = np.tile([1 / L, 1 / L, 1.0], len(self.bodies))
            jump = np.max(np.abs((q - pred).reshape(q.shape[0], -1) * scale), axis=-1)
            hstep = np.abs(self._seed_step)
            lin = _Solver(self, J)
            had, sgn = lin.hadamard()
        sgn0 = self._nodes[5]
        bad = (jump > BRANCH_JUMP * np.maximum(hstep, 1e-3)) | (sgn != sgn0)
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise BranchError(
                f"mechanism {self.name!r}: at crank angle psi = {np.degrees(psi[i]):.6g} deg "
                f"the solution left the assembly branch of the continuation"
            )
        if np.any(had < SINGULAR_RATIO):
            i = int(np.argmin(had))
            raise SingularPositionError(
                f"mechanism {self.name!r}: singular position (constraint Jacobian loses rank) "
                f"at crank angle psi = {np.degrees(psi[i]):.6g} deg",
                float(psi[i]),
            )
        return q, J, lin, derivs

    def configuration(self, psi, order: int = 2, _seed: Mechanism | None = None) -> Configuration:
        """Solve the positions and their crank-angle derivatives at crank angles ``psi``.

        Parameters
        ----------
        psi : array_like, shape (n,)
            Crank angles from the upward vertical [rad] (any values; the solution is
            periodic).
        order : int, 2 or 3
            Highest ``psi`` derivative of the poses.

        Returns
        -------
        Configuration

        Raises
        ------
        ClosureError, SingularPositionError, BranchError
        """
        psi = np.atleast_1d(np.asarray(psi))
        if psi.ndim != 1 or not np.all(np.isfinite(psi)):
            raise ModelError(
                f"psi must be a 1-D array of finite crank angles [rad], got shape {psi.shape}"
            )
        if _seed is None:
            q, J, lin, derivs = self._solve_real(psi, order)
        else:
            q0 = _seed._solve_real(np.real(psi))[0]
            dt = np.result_type(q0, psi, self._gloc, self.psi_ref)
            ka = self._karg(dt)
            lin = derivs = None
            if ka is not None:  # one Newton step of the perturbed system, compiled
                from ..linkage_kernels import closure

                q, q1, q2, q3, J, *_ = closure(
                    q0.astype(dt), psi.astype(dt), *ka, -1.0, 1, 0, order
                )
                derivs = (q1, q2, q3)
            else:
                F, J = self._phi_jac(q0, psi)
                q = q0 - _Solver(self, J).solve(F).reshape(q0.shape)
                _, J = self._phi_jac(q, psi)
        if derivs is None:
            q1, q2, q3, lin = self._derivs(J, q, order, lin)
        else:
            q1, q2, q3 = derivs[0], derivs[1], derivs[2] if order >= 3 else None
        c = Configuration(psi, q, q1, q2, q3, J, self)
        c._lin = lin
        return c

    # ----- dead centres and kinematics over theta ----------------------------------------
    def _slide_y(self, c: Configuration) -> list[Array]:
        return [w[1] for w in c.point(*self.slide)]

    def dead_centres(self, _seed: Mechanism | None = None) -> DeadCentres:
        """TDC and BDC: the extremes of the slide height over one revolution.

        Raises
        ------
        StrokeError
            The slide does not make exactly one stroke per revolution.
        """
        if _seed is None and self._dead is not None:
            return self._dead
        if _seed is not None:
            if self._dead_seeded is not None and self._dead_seeded[0] is _seed:
                return self._dead_seeded[1]
            base = _seed.dead_centres()
            psi = np.array([base.psi_tdc, base.psi_bdc])
            c = self.configuration(psi, _seed=_seed)
            y = self._slide_y(c)
            psi_c = psi - y[1] / y[2]  # one Newton step: the implicit derivative of y' = 0
            dc = DeadCentres(psi_c[0], psi_c[1], y[0][0], y[0][1])
            self._dead_seeded = (_seed, dc)  # the seed's solution does not change
            return dc
        nodes_psi, nq, nq1, nq2, nq3, _ = self._continuation()
        y = self._slide_y(Configuration(nodes_psi, nq, nq1, nq2, nq3, None, self))
        y1 = y[1][:-1]  # the last node is the first one, a revolution on
        yn = np.roll(y1, -1)  # a reversal exactly on a node counts once
        flips = np.flatnonzero(((y1 > 0) & (yn <= 0)) | ((y1 < 0) & (yn >= 0)))
        if flips.size != 2:
            raise StrokeError(
                f"mechanism {self.name!r}: the slide reverses {flips.size} times per crank "
                f"revolution; a press drive must make exactly one stroke (2 reversals)",
                int(flips.size),
            )
        if self._warm_dead is not None:
            psi = np.array(self._warm_dead)
            psi = nodes_psi[0] + np.mod(psi - nodes_psi[0], 2 * np.pi)
            self._warm_dead = None
        else:
            # start: the extremum of the septic Hermite interpolant of y on the bracket
            p0, dh = nodes_psi[flips], nodes_psi[flips + 1] - nodes_psi[flips]
            data = np.stack([y[j][flips + e] * dh**j for e in (0, 1) for j in range(4)], axis=1)
            coef = data @ _HERMITE7.T  # (2, 8): coefficients of t^0 .. t^7
            d1c = coef[:, 1:] * np.arange(1, 8)
            d2c = d1c[:, 1:] * np.arange(1, 7)
            t = np.clip(y1[flips] / (y1[flips] - y[1][flips + 1]), 0.0, 1.0)
            for _ in range(10):  # Newton on the interpolant's derivative, in t
                d1 = np.sum(d1c * t[:, None] ** np.arange(7), axis=1)
                d2 = np.sum(d2c * t[:, None] ** np.arange(6), axis=1)
                t = np.clip(t - d1 / d2, 0.0, 1.0)
            psi = p0 + t * dh
        for _ in range(30):  # Halley on y'(psi) = 0
            c = self.configuration(psi, order=3)
            y = self._slide_y(c)
            step = y[1] / y[2] / (1 - 0.5 * y[1] * y[3] / (y[2] * y[2]))
            psi = psi - step
            if np.all(np.abs(step) < 1e-5):
                # cubic convergence: the error left is ~ step^3; the height at the new
                # angle from its Taylor series
                y = [y[0] - step * (y[1] - step / 2 * (y[2] - step / 3 * y[3]))]
                break
        else:
            raise ConvergenceError(f"dead centres of {self.name!r}: Halley did not converge")
        itdc = int(np.argmax(y[0]))
        # TDC in (-pi, pi], BDC after it within one revolution (as CrankSlider)
        ptdc = float(np.pi - np.mod(np.pi - psi[itdc], 2 * np.pi))
        pbdc = ptdc + float(np.mod(psi[1 - itdc] - ptdc, 2 * np.pi))
        self._dead = DeadCentres(float(ptdc), float(pbdc), float(y[0][itdc]), float(y[0][1 - itdc]))
        return self._dead

    @property
    def stroke(self) -> float:
        """Stroke of the slide [m]."""
        return self.dead_centres().stroke

    @property
    def theta_bdc(self) -> float:
        """Down-stroke crank angle [rad]."""
        return self.dead_centres().theta_bdc

    @property
    def psi_tdc(self) -> float:
        return self.dead_centres().psi_tdc

    @property
    def psi_bdc(self) -> float:
        return self.dead_centres().psi_bdc

    @property
    def time_ratio(self) -> float:
        return self.dead_centres().time_ratio

    def kinematics(
        self, theta, omega=1.0, order: int = 3, _seed: Mechanism | None = None
    ) -> LinkageKinematics:
        """Slide motion at crank angles ``theta`` from TDC [rad] and crank speed ``omega``.

        Parameters
        ----------
        theta : array_like, shape (n,)
            Crank angle from TDC [rad].
        omega : float
            Constant crank speed [rad/s], > 0.
        order : int, 2 or 3
            Highest derivative (3 gives the jerk).

        Returns
        -------
        LinkageKinematics
        """
        theta = np.atleast_1d(np.asarray(theta))
        if _seed is None or not np.iscomplexobj(theta):
            # complex angles only from a solved real mechanism (complex step in the angle)
            theta = theta.astype(float)
        if theta.ndim != 1 or not np.all(np.isfinite(theta)):
            raise ModelError(
                f"theta must be a 1-D array of finite crank angles [rad], got shape {theta.shape}"
            )
        if not np.all(np.real(omega) > 0):
            raise ModelError(f"crank speed omega must be > 0 rad/s, got {shown(omega)} rad/s")
        dc = self.dead_centres(_seed=_seed)
        psi = theta + dc.psi_tdc
        c = self.configuration(psi, order=order, _seed=_seed)
        y = self._slide_y(c)
        ds = [dc.y_tdc - y[0]] + [-yk for yk in y[1:]]
        return LinkageKinematics(theta, psi, omega, ds, y[0] - dc.y_bdc, c, dc)

    # ----- inverse dynamics -------------------------------------------------------------------
    def inverse_dynamics(
        self,
        theta,
        omega,
        psi_ddot=0.0,
        friction: bool = True,
        _seed: Mechanism | None = None,
        process=_OWN,
    ) -> LinkageDynamics:
        """Driving torque, joint reactions and powers at crank angles ``theta`` from TDC.

        Parameters
        ----------
        theta : array_like, shape (n,)
            Crank angle from TDC [rad].
        omega : float
            Crank speed ``psi_dot`` [rad/s] (for a speed varying along the angles use
            :meth:`dynamics`).
        psi_ddot : float or array_like (n,)
            Crank angular acceleration [rad/s^2] (0: constant speed); the forces
            include it, the returned ``kinematics`` (``v``, ``a``) are those at
            constant speed.
        friction : bool
            Include the Coulomb friction of the joints.
        process : callable, object with ``.force(h)`` or None, optional
            The process load of this evaluation instead of the mechanism's own (one
            linkage serving several die stations with their own loads).

        Returns
        -------
        LinkageDynamics

        Raises
        ------
        ConvergenceError
            The friction iteration does not converge (friction too large).
        """
        kin = self.kinematics(theta, omega=omega, order=2, _seed=_seed)
        dyn = self._dynamics(
            kin.config,
            omega,
            psi_ddot,
            friction,
            kin.dead.y_bdc,
            process=self._process if process is _OWN else load_function(process),
        )
        dyn.theta = kin.theta
        dyn.kinematics = kin
        return dyn

    def dynamics(
        self, psi, psi_dot, psi_ddot=0.0, friction: bool = True, process=_OWN
    ) -> LinkageDynamics:
        """Inverse dynamics at a general motion state ``(psi, psi_dot, psi_ddot)``.

        ``psi`` from the upward vertical [rad], shape (n,); ``psi_dot`` [rad/s] and
        ``psi_ddot`` [rad/s^2] broadcast against it. See :meth:`inverse_dynamics`.
        """
        c = self.configuration(psi, order=2)
        dyn = self._dynamics(
            c,
            psi_dot,
            psi_ddot,
            friction,
            self.dead_centres().y_bdc,
            process=self._process if process is _OWN else load_function(process),
        )
        dyn.theta = c.psi - self.psi_tdc
        return dyn

    def _dynamics(
        self, c: Configuration, psi_dot, psi_ddot, friction, y_bdc, process=_OWN
    ) -> LinkageDynamics:
        process = self._process if process is _OWN else process
        N = c.psi.shape[0]
        if not self.loads and self._karg(np.result_type(self._gloc, float)) is not None:
            return self._dynamics_compiled(c, psi_dot, psi_ddot, friction, y_bdc, process)
        nb = len(self.bodies)
        wd = np.broadcast_to(np.asarray(psi_dot), (N,))[:, None, None]
        wdd = np.broadcast_to(np.asarray(psi_ddot), (N,))[:, None, None]
        qd = c.q1 * wd
        qdd = c.q2 * wd * wd + c.q1 * wdd
        dt = np.result_type(c.q, qdd, self._mass)
        g = self.gravity
        # applied generalised forces on all bodies (ground included at index 0)
        Q = np.zeros((N, nb + 1, 3), dtype=dt)
        Q[:, :, 1] -= self._mass[:, 0] * g
        qf = self._full(c.q)
        vf = self._full(qd)
        pe = np.sum(self._mass[1:, 0] * g * c.q[:, :, 1], axis=-1)
        pe_rate = np.sum(self._mass[1:, 0] * g * qd[:, :, 1], axis=-1)
        ke = 0.5 * np.sum(self._mdiag * (qd * qd).reshape(N, -1), axis=-1)
        ke_rate = np.sum(self._mdiag * (qd * qdd).reshape(N, -1), axis=-1)

        def at_point(body, at):
            b = self._index[body]
            loc = np.asarray(_pt(at)) - self._origin[b]
            cs, sn = np.cos(qf[:, b, 2]), np.sin(qf[:, b, 2])
            rx, ry = cs * loc[0] - sn * loc[1], sn * loc[0] + cs * loc[1]
            om = vf[:, b, 2]
            return (
                b,
                rx,
                ry,
                qf[:, b, 0] + rx,
                qf[:, b, 1] + ry,
                vf[:, b, 0] - om * ry,
                vf[:, b, 1] + om * rx,
            )

        def add_force(b, rx, ry, fx, fy):
            Q[:, b, 0] += fx
            Q[:, b, 1] += fy
            Q[:, b, 2] += rx * fy - ry * fx

        for ld in self.loads:
            if isinstance(ld, PointForce):
                b, rx, ry, wx, wy, vx, vy = at_point(ld.body, ld.at)
                fx, fy = ld.force
                add_force(b, rx, ry, fx + 0 * rx, fy + 0 * rx)
                pe = pe - (fx * wx + fy * wy)
                pe_rate = pe_rate - (fx * vx + fy * vy)
            elif isinstance(ld, BodyTorque):
                b = self._index[ld.body]
                Q[:, b, 2] += ld.torque
                pe = pe - ld.torque * qf[:, b, 2]
                pe_rate = pe_rate - ld.torque * vf[:, b, 2]
            elif isinstance(ld, Spring):
                ba, rxa, rya, wxa, wya, vxa, vya = at_point(ld.a, ld.at_a)
                bb, rxb, ryb, wxb, wyb, vxb, vyb = at_point(ld.b, ld.at_b)
                ux, uy = wxb - wxa, wyb - wya
                length = np.sqrt(ux * ux + uy * uy)
                ten = ld.stiffness * (length - ld.free_length)
                ex, ey = ux / length, uy / length
                add_force(ba, rxa, rya, ten * ex, ten * ey)
                add_force(bb, rxb, ryb, -ten * ex, -ten * ey)
                pe = pe + 0.5 * ld.stiffness * (length - ld.free_length) ** 2
                pe_rate = pe_rate + ten * (ex * (vxb - vxa) + ey * (vyb - vya))
            else:
                raise ModelError(f"unknown load {ld!r}")
        # process load on the slide point, +y while the slide moves down
        bsl, rxs, rys, _, ys, _, vys = at_point(*self.slide)
        if process is None:
            Fp = np.zeros(N, dtype=dt)
        else:
            h = ys - y_bdc
            Fp = np.where(np.real(c.point(*self.slide)[1][1]) < 0, np.asarray(process(h)), 0.0)
            if np.iscomplexobj(Fp) and not np.iscomplexobj(Q):  # a complex step in the load
                Q = Q.astype(complex)
            add_force(bsl, rxs, rys, 0 * Fp, Fp)
        rhs0 = Q[:, 1:, :].reshape(N, -1) - self._mdiag * qdd.reshape(N, -1)
        iterations = 0
        use_f = friction and self._friction
        nr, npr = self._nr, self._np
        dk = np.result_type(c.jac, rhs0, self._gloc, self._mu_r, self._mu_p)
        ka = self._karg(dk)
        if ka is not None:  # the compiled kernel: multipliers and friction per angle
            lam, fm, ff, fpow, iterations = self._multipliers(c, Q, wd, wdd, use_f, dk, ka)
        else:
            lin = c._lin if getattr(c, "_lin", None) is not None else _Solver(self, c.jac)
            lam = lin.solve_t(rhs0, reuse=use_f)
            if use_f:
                lam, iterations, geo = self._friction_solve(c, qf, vf, rhs0, lam, lin)
        Rx, Ry = lam[:, 0 : 2 * nr : 2], lam[:, 1 : 2 * nr : 2]
        h1, h2 = lam[:, 2 * nr : 2 * nr + 2 * npr : 2], lam[:, 2 * nr + 1 : 2 * nr + 2 * npr : 2]
        torque = lam[:, -1]
        if use_f and ka is None:
            fm, ff, fpow = self._friction_terms(geo, Rx, Ry, -h1)
        elif not use_f:
            fm, ff, fpow = np.zeros((N, nr)), np.zeros((N, npr)), np.zeros(N)
        wdn = wd[:, 0, 0]
        power = torque * wdn
        process_power = -Fp * vys
        j_eff = np.sum(self._mdiag * (c.q1 * c.q1).reshape(N, -1), axis=-1)
        j_eff_d = 2 * np.sum(self._mdiag * (c.q1 * c.q2).reshape(N, -1), axis=-1)
        return LinkageDynamics(
            theta=c.psi,
            psi=c.psi,
            psi_dot=np.broadcast_to(wdn, (N,)),
            psi_ddot=np.broadcast_to(wdd[:, 0, 0], (N,)),
            torque=torque,
            reactions={n: np.stack([Rx[:, k], Ry[:, k]]) for k, n in enumerate(self.rev_names)},
            guide_normal={n: -h1[:, k] for k, n in enumerate(self.pri_names)},
            guide_moment={n: -h2[:, k] for k, n in enumerate(self.pri_names)},
            guide_friction={n: ff[:, k] for k, n in enumerate(self.pri_names)},
            friction_moment={n: -fm[:, k] for k, n in enumerate(self.rev_names)},
            process_force=Fp,
            power=power,
            process_power=process_power,
            friction_power=fpow,
            kinetic_energy=ke,
            potential_energy=pe,
            energy_rate=ke_rate + pe_rate,
            effective_inertia=j_eff,
            effective_inertia_d=j_eff_d,
            multipliers=lam,
            kinematics=None,
            iterations=iterations,
        )

    def _dynamics_compiled(self, c, psi_dot, psi_ddot, friction, y_bdc, process):
        """:meth:`_dynamics` by :func:`pressopt.model.linkage_kernels.dynamics` (gravity and
        the process load; a mechanism with other loads takes the numpy path)."""
        from ..linkage_kernels import dynamics

        N = c.psi.shape[0]
        nr, npr = self._nr, self._np
        use_f = friction and self._friction
        wd = np.broadcast_to(np.asarray(psi_dot), (N,))
        wdd = np.broadcast_to(np.asarray(psi_ddot), (N,))
        slide = c.point(*self.slide)
        if process is None:
            Fp = np.zeros(N, dtype=np.result_type(c.q, c.q1, c.q2, wd, wdd, self._mass))
        else:  # +y while the slide moves down
            Fp = np.where(np.real(slide[1][1]) < 0, np.asarray(process(slide[0][1] - y_bdc)), 0.0)
        dt = np.result_type(c.jac, c.q1, c.q2, wd, wdd, Fp, self._mass, self._mu_r, self._mu_p)
        (_, gidx, gloc, ra, rb, pa, pb, _, _, _, *red) = self._karg(dt)
        bsl = self._index[self.slide[0]]
        ls = np.asarray(self.slide[1]) - self._origin[bsl]

        def a(v):  # contiguous and writable: one compiled version per number type
            return _kernel_array(v, dt)

        lam, fm, ff, fpow, its, status, change, en = dynamics(
            a(c.jac), a(c.q), a(c.q1), a(c.q2), a(wd), a(wdd), a(Fp),
            np.zeros((N, len(self.bodies) + 1, 3), dtype=dt), a(self._mass), float(self.gravity),
            bsl, a(ls), gidx, gloc, ra, rb, pa, pb, nr, npr, *red,
            a(self._mu_r), a(self._mu_p), bool(use_f), FRICTION_TOL, FRICTION_MAX_ITER,
        )  # fmt: skip
        self._friction_failed(c, status, change, its)
        if not use_f:
            fm, ff, fpow = np.zeros((N, nr)), np.zeros((N, npr)), np.zeros(N)
        torque = lam[:, -1]
        h1, h2 = lam[:, 2 * nr : 2 * nr + 2 * npr : 2], lam[:, 2 * nr + 1 : 2 * nr + 2 * npr : 2]
        return LinkageDynamics(
            theta=c.psi,
            psi=c.psi,
            psi_dot=wd,
            psi_ddot=wdd,
            torque=torque,
            reactions={n: lam[:, 2 * k : 2 * k + 2].T for k, n in enumerate(self.rev_names)},
            guide_normal={n: -h1[:, k] for k, n in enumerate(self.pri_names)},
            guide_moment={n: -h2[:, k] for k, n in enumerate(self.pri_names)},
            guide_friction={n: ff[:, k] for k, n in enumerate(self.pri_names)},
            friction_moment={n: -fm[:, k] for k, n in enumerate(self.rev_names)},
            process_force=Fp,
            power=torque * wd,
            process_power=-Fp * en[6],
            friction_power=fpow,
            kinetic_energy=en[0],
            potential_energy=en[2],
            energy_rate=en[1] + en[3],
            effective_inertia=en[4],
            effective_inertia_d=en[5],
            multipliers=lam,
            kinematics=None,
            iterations=int(its.max(initial=0)) if use_f else 0,
        )

    def _friction_failed(self, c, status, change, its) -> None:
        """Raise if the friction iteration of the compiled kernel did not converge."""
        if np.any(status != 0):
            i = int(np.nanargmax(np.where(status != 0, change, -1.0)))
            raise ConvergenceError(
                f"mechanism {self.name!r}: the friction iteration did not converge in "
                f"{its[i]} steps (relative change {change[i]:.3g} at psi = "
                f"{np.degrees(np.real(c.psi[i])):.6g} deg); mu x pin radius is too large for "
                f"the link lengths"
            )

    def _multipliers(self, c, Q, wd, wdd, use_f, dt, ka):
        """Multipliers and friction terms (moments on the pins' ``a`` bodies, guide forces,
        power) and the friction iterations under the applied forces ``Q`` (N, n_bodies +
        1, 3), by :func:`pressopt.model.linkage_kernels.dynamics` (per angle what
        :meth:`_friction_solve` does for all at once)."""
        from ..linkage_kernels import dynamics

        (_, gidx, gloc, ra, rb, pa, pb, _, nr, npr, *red) = ka
        N = Q.shape[0]

        def a(v):  # contiguous and writable: one compiled version per number type
            return _kernel_array(v, dt)

        lam, fm, ff, fpow, its, status, change, _ = dynamics(
            a(c.jac), a(c.q), a(c.q1), a(c.q2), a(np.broadcast_to(wd[:, 0, 0], (N,))),
            a(np.broadcast_to(wdd[:, 0, 0], (N,))), np.zeros(N, dtype=dt), a(Q),
            a(self._mass), 0.0, self._ic, np.zeros(2, dtype=dt), gidx, gloc, ra, rb, pa, pb,
            nr, npr, *red, a(self._mu_r), a(self._mu_p), bool(use_f), FRICTION_TOL,
            FRICTION_MAX_ITER,
        )  # fmt: skip
        self._friction_failed(c, status, change, its)
        return lam, fm, ff, fpow, int(its.max(initial=0))

    def _friction_geometry(self, qf, vf):
        """What the friction forces depend on besides the reactions (fixed per pose)."""
        w = vf[..., 2]
        rel = w[:, self._ra] - w[:, self._rb]
        g = self._geom(qf)
        pa, pb = self._pa, self._pb
        pxb, pyb = g["pb"][:2]
        nx, ny = g["n"][:2]
        ux, uy = -ny, nx  # u = E n
        wbx = qf[:, pb, 0] + pxb
        wby = qf[:, pb, 1] + pyb
        vbx = vf[:, pb, 0] - w[:, pb] * pyb
        vby = vf[:, pb, 1] + w[:, pb] * pxb
        vax = vf[:, pa, 0] - w[:, pa] * (wby - qf[:, pa, 1])
        vay = vf[:, pa, 1] + w[:, pa] * (wbx - qf[:, pa, 0])
        vrel = ux * (vbx - vax) + uy * (vby - vay)
        return rel, vrel, (ux, uy, wbx, wby, pxb, pyb)

    def _friction_terms(self, geo, Rx, Ry, Nn):
        """Friction moments on ``a`` (revolute), forces on the slider along ``u``, power."""
        rel, vrel, _ = geo
        mag = np.sqrt(Rx * Rx + Ry * Ry)
        nmag = np.sqrt(Nn * Nn)
        m_a = -self._mu_r * mag * np.sign(np.real(rel))
        f_b = -self._mu_p * nmag * np.sign(np.real(vrel))
        power = np.sum(self._mu_r * mag * np.sqrt(rel * rel), axis=-1) + np.sum(
            self._mu_p * nmag * np.sqrt(vrel * vrel), axis=-1
        )
        return m_a, f_b, power

    def _friction_solve(self, c, qf, vf, rhs0, lam, lin):
        """Friction consistent with the reactions it changes: fixed-point iteration.

        The friction forces are linear in the reaction magnitudes ``|R_k|``, ``|N_k|``
        at a given pose: ``Q_f = C |R|`` (``C`` from the signs of the relative motions
        and the geometry). With ``K = J^-T C``, ``lambda = lambda_0 + K |R(lambda)|``,
        iterated over all angles at once (the map contracts by about ``mu rho / l``).
        """
        N = qf.shape[0]
        nb = len(self.bodies)
        nr, npr = self._nr, self._np
        geo = self._friction_geometry(qf, vf)
        rel, vrel, (ux, uy, wbx, wby, pxb, pyb) = geo
        dt = np.result_type(qf, vf, lam)
        C = np.zeros((N, nb + 1, 3, nr + npr), dtype=dt)
        for k in range(nr):
            s = self._mu_r[k] * np.sign(np.real(rel[:, k]))
            C[:, self._ra[k], 2, k] -= s
            C[:, self._rb[k], 2, k] += s
        for k in range(npr):
            a, b = self._pa[k], self._pb[k]
            s = -self._mu_p[k] * np.sign(np.real(vrel[:, k]))
            fx, fy = s * ux[:, k], s * uy[:, k]
            C[:, b, 0, nr + k] += fx
            C[:, b, 1, nr + k] += fy
            C[:, b, 2, nr + k] += pxb[:, k] * fy - pyb[:, k] * fx
            C[:, a, 0, nr + k] -= fx
            C[:, a, 1, nr + k] -= fy
            C[:, a, 2, nr + k] -= (wbx[:, k] - qf[:, a, 0]) * fy - (wby[:, k] - qf[:, a, 1]) * fx
        C = C[:, 1:].reshape(N, -1, nr + npr)
        K = lin.solve_t(C, reuse=True)  # (N, m, nr + npr)
        lam0 = lam

        def mags(lam):
            Rx, Ry = lam[:, 0 : 2 * nr : 2], lam[:, 1 : 2 * nr : 2]
            Nn = lam[:, 2 * nr : 2 * nr + 2 * npr : 2]
            return np.concatenate([np.sqrt(Rx * Rx + Ry * Ry), np.sqrt(Nn * Nn)], axis=-1)

        def delta(a, b):
            return np.max(np.abs(a - b), axis=-1)

        scale = np.max(np.abs(np.real(lam)), axis=-1) + 1e-300
        scale_im = np.max(np.abs(np.imag(lam)), axis=-1) + 1e-300
        for it in range(1, FRICTION_MAX_ITER + 1):
            new = lam0 + (K @ mags(lam)[..., None])[..., 0]
            ch = delta(np.real(new), np.real(lam))
            ch_im = delta(np.imag(new), np.imag(lam)) if np.iscomplexobj(new) else 0 * ch
            lam = new
            if not np.all(ch <= 1e6 * scale):  # diverging (the map does not contract)
                break
            if np.all(ch <= FRICTION_TOL * scale) and np.all(ch_im <= FRICTION_TOL * scale_im):
                return lam, it, geo
        i = int(np.nanargmax(ch / scale))
        raise ConvergenceError(
            f"mechanism {self.name!r}: the friction iteration did not converge in "
            f"{it} steps (relative change {ch[i] / scale[i]:.3g} at psi = "
            f"{np.degrees(np.real(c.psi[i])):.6g} deg); mu x pin radius is too large for the "
            f"link lengths"
        )


# ----- derivatives --------------------------------------------------------------------------
def sensitivities(
    build: Callable[[Array], Mechanism],
    x,
    theta,
    omega: float,
    outputs: Callable[[Mechanism, LinkageKinematics, LinkageDynamics], dict] | None = None,
    friction: bool = True,
    h: float = COMPLEX_STEP,
    base: Mechanism | None = None,
) -> tuple[dict[str, Array], dict[str, Array]]:
    """Outputs of a linkage and their exact derivatives with respect to design variables.

    Parameters
    ----------
    build : callable
        ``build(x) -> Mechanism``; must be analytic in ``x`` (complex-safe).
    x : array_like, shape (n_x,)
        Design variables [SI].
    theta : array_like, shape (n,)
        Crank angles from TDC [rad].
    omega : float
        Crank speed [rad/s].
    outputs : callable, optional
        ``outputs(mechanism, kinematics, dynamics) -> dict of arrays``. Default:
        ``s, ds, d2s`` (per ``theta``), ``torque``, ``stroke``, ``theta_bdc``, ``psi_tdc``.
    friction : bool
        Include friction in the dynamics.
    base : Mechanism, optional
        ``build(x)`` if already built (and solved): it is reused.

    Returns
    -------
    values : dict of ndarray
    derivatives : dict of ndarray, each of shape ``(n_x,) + value.shape``
        ``d value / d x_k`` [SI per SI], implicit differentiation of the closure and
        the linear velocity, acceleration and force levels (partial derivatives by
        the complex step of the residuals), exact to the closure tolerance.
    """
    x = np.asarray(x, dtype=float)
    theta = np.atleast_1d(np.asarray(theta, dtype=float))
    if outputs is None:
        outputs = _default_outputs
    base = build(x) if base is None else base
    dyn = base.inverse_dynamics(theta, omega, friction=friction)
    values = {k: np.asarray(v) for k, v in outputs(base, dyn.kinematics, dyn).items()}
    derivs = {k: np.zeros((x.size,) + v.shape) for k, v in values.items()}
    for i in range(x.size):
        xc = x.astype(complex)
        xc[i] += 1j * h
        mc = build(xc)
        dc = mc.inverse_dynamics(theta, omega, friction=friction, _seed=base)
        for k, v in outputs(mc, dc.kinematics, dc).items():
            derivs[k][i] = np.imag(np.asarray(v)) / h
    return values, derivs


def joint_builder(mech: Mechanism) -> tuple[Callable[[Array], Mechanism], Array, list[str]]:
    """Parametrise any mechanism by the drawn locations of its joints.

    Moving a drawn joint changes the geometry of the two bodies it joins (their link
    lengths and angles); a ground joint's location is a frame point. With
    :func:`sensitivities` this differentiates any described mechanism.

    Returns
    -------
    build : callable
        ``x -> Mechanism`` (complex-safe), ``x = [x_0, y_0, x_1, y_1, ...]`` [m], the
        joints in their order.
    x : ndarray, shape (2 n_joints,)
        The drawn locations of ``mech`` [m].
    names : list of str
        ``"<joint>.x"``, ``"<joint>.y"``.
    """
    from dataclasses import replace

    x0 = np.array([c for j in mech.joints for c in _pt(j.at)], dtype=float)
    names = [f"{n}.{c}" for n in mech.joint_names for c in "xy"]

    def build(x) -> Mechanism:
        joints = [
            replace(j, at=(x[2 * k], x[2 * k + 1]), name=n)
            for k, (j, n) in enumerate(zip(mech.joints, mech.joint_names, strict=True))
        ]
        return Mechanism(
            mech.bodies,
            joints,
            mech.crank,
            mech.slide,
            psi_ref=mech.psi_ref,
            loads=mech.loads,
            process=mech._process,
            gravity=mech.gravity,
            name=mech.name,
        )

    return build, x0, names


def _default_outputs(m: Mechanism, kin: LinkageKinematics, dyn: LinkageDynamics) -> dict:
    dc = kin.dead
    return {
        "s": kin.ds[0],
        "ds": kin.ds[1],
        "d2s": kin.ds[2],
        "torque": dyn.torque,
        "stroke": dc.stroke,
        "theta_bdc": dc.theta_bdc,
        "psi_tdc": dc.psi_tdc,
    }
