"""General planar linkage solver: loop closure, kinematics, inverse dynamics, derivatives.

The package: :mod:`.parts` (the description), :mod:`.closure` (positions and
kinematics), :mod:`.forces` (inverse dynamics), :mod:`.mechanism` (the mechanism that
compiles a description and has both), :mod:`.results`, :mod:`.design_derivatives` and
:mod:`.compiled` (the numba kernels of the closure and the dynamics).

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
incidence block of the pin equations (:class:`ReducedSolver`). A mechanism built with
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

from .closure import BRANCH_JUMP, NEWTON_MAX_ITER, NEWTON_TOL, SINGULAR_RATIO, STEP_MAX, STEP_MIN
from .design_derivatives import joint_builder, sensitivities
from .forces import FRICTION_MAX_ITER, FRICTION_TOL
from .mechanism import Mechanism, load_function
from .parts import (
    GROUND,
    Body,
    BodyTorque,
    BranchError,
    ClosureError,
    DOFError,
    PointForce,
    Prismatic,
    Revolute,
    SingularPositionError,
    Spring,
    StrokeError,
)
from .results import Configuration, DeadCentres, LinkageDynamics, LinkageKinematics

__all__ = [
    "DOFError",
    "ClosureError",
    "SingularPositionError",
    "BranchError",
    "StrokeError",
    "Body",
    "Revolute",
    "Prismatic",
    "PointForce",
    "BodyTorque",
    "Spring",
    "Configuration",
    "DeadCentres",
    "LinkageKinematics",
    "LinkageDynamics",
    "load_function",
    "Mechanism",
    "sensitivities",
    "joint_builder",
    "GROUND",
    "NEWTON_TOL",
    "NEWTON_MAX_ITER",
    "STEP_MAX",
    "STEP_MIN",
    "BRANCH_JUMP",
    "SINGULAR_RATIO",
    "FRICTION_TOL",
    "FRICTION_MAX_ITER",
]
