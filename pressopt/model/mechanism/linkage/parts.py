"""The description of a linkage: bodies, joints, applied forces, and the errors of an
assembly that fails."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from ....errors import AssemblyError, ModelError

GROUND = "ground"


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
def as_point(p) -> tuple:
    """A drawn point as ``(x, y)`` [m]; anything but two coordinates is a ModelError."""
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
