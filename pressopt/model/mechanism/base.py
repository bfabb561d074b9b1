"""The common interface of every press drive (crank–slider, knuckle joint, six-bar).

The optimiser, the Pareto tools and the report need the same few things of any
drive; :class:`DriveMechanism` states them as a protocol (structural typing: a class
conforms by having the members, no inheritance needed). Both the closed-form
:class:`~pressopt.model.mechanism.CrankSlider` and every
:class:`~pressopt.model.mechanism.LinkageDrive` template conform.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from ..._typing import Array

__all__ = ["DriveMechanism", "SlideMotion", "SlideRates"]


@runtime_checkable
class SlideMotion(Protocol):
    """Slide motion over crank angle: displacement from TDC (positive down) and rates."""

    @property
    def s(self) -> Array:
        """Slide displacement from TDC, positive downward [m], one value per crank angle.

        Shape ``(n,)`` for ``n`` crank angles, ``batch_shape + (n,)`` for a batch of
        designs; ``v``, ``a`` and ``j`` have the same shape.
        """

    @property
    def v(self) -> Array:
        """Slide velocity ``ds/dt``, positive downward [m/s], shaped like ``s``."""

    @property
    def a(self) -> Array:
        """Slide acceleration ``d2s/dt2``, positive downward [m/s^2], shaped like ``s``."""

    @property
    def j(self) -> Array:
        """Slide jerk ``d3s/dt3``, positive downward [m/s^3], shaped like ``s``."""


class SlideRates:
    """``s, v, a, j`` at constant crank speed from the geometric derivatives ``ds``.

    ``ds = [s, ds/dtheta, d2s/dtheta2, d3s/dtheta3]`` [m/rad^k] and ``omega``
    [rad/s]: shared by the kinematics results of every drive.
    """

    ds: list[Array]
    omega: Array | float

    @property
    def s(self) -> Array:
        """Slide displacement from TDC, positive downward, ``ds[0]`` [m]."""
        return self.ds[0]

    @property
    def v(self) -> Array:
        """Slide velocity ``ds/dtheta * omega`` [m/s]."""
        return self.ds[1] * self.omega

    @property
    def a(self) -> Array:
        """Slide acceleration ``d2s/dtheta2 * omega^2`` at constant speed [m/s^2]."""
        return self.ds[2] * self.omega**2

    @property
    def j(self) -> Array:
        """Slide jerk ``d3s/dtheta3 * omega^3`` at constant speed [m/s^3].

        Raises :class:`~pressopt.errors.ModelError` when ``ds`` stops at the second
        derivative.
        """
        if len(self.ds) < 4:
            from ...errors import ModelError

            raise ModelError("the jerk needs the third derivative (kinematics order=3)")
        return self.ds[3] * self.omega**3


@runtime_checkable
class DriveMechanism(Protocol):
    """A one-degree-of-freedom press drive turned by a crank.

    Members
    -------
    stroke : slide stroke [m]
    psi_tdc, psi_bdc : crank angles of the dead centres from the crank's reference [rad]
    theta_bdc : crank angle from TDC to BDC, the down-stroke angle [rad]
    time_ratio : down-stroke angle / up-stroke angle [1]
    kinematics(theta, omega) : slide motion at crank angles from TDC at constant speed
    names, bounds, units : the drive's own design variables, their bounds [SI] and
        display units
    """

    @property
    def stroke(self) -> float:
        """Slide stroke ``H``, TDC to BDC [m], > 0.

        A float for one design, an array of the batch shape for a batch of designs;
        likewise the other characteristic values below.
        """

    @property
    def psi_tdc(self) -> float:
        """Crank angle of TDC from the crank's reference (the upward vertical) [rad]."""

    @property
    def psi_bdc(self) -> float:
        """Crank angle of BDC from the crank's reference [rad], beyond ``psi_tdc``."""

    @property
    def theta_bdc(self) -> float:
        """Crank angle from TDC to BDC, ``psi_bdc - psi_tdc``: the down-stroke angle [rad]."""

    @property
    def time_ratio(self) -> float:
        """Down-stroke angle / up-stroke angle, ``theta_bdc / (2 pi - theta_bdc)`` [1]."""

    def kinematics(self, theta, omega) -> SlideMotion:
        """Slide motion at crank angles from TDC at constant crank speed.

        Parameters
        ----------
        theta : array_like, shape (n,)
            Crank angle from TDC [rad].
        omega : float
            Constant crank speed [rad/s], > 0.

        Returns
        -------
        SlideMotion
            ``s, v, a, j`` [m, m/s, m/s^2, m/s^3], each of shape ``(n,)`` for one
            design (``batch_shape + (n,)`` for a batch).
        """

    @property
    def names(self) -> list[str]:
        """Names of the drive's own geometric design variables, in vector order."""

    @property
    def bounds(self) -> tuple[Array, Array]:
        """Lower and upper bounds of the design variables [SI], two arrays of ``len(names)``."""

    @property
    def units(self) -> list[str]:
        """Display unit of each design variable (``"mm"``, ``"deg"``), as ``names``."""
