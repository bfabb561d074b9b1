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
    def s(self) -> Array: ...  # [m]

    @property
    def v(self) -> Array: ...  # [m/s]

    @property
    def a(self) -> Array: ...  # [m/s^2]

    @property
    def j(self) -> Array: ...  # [m/s^3]


class SlideRates:
    """``s, v, a, j`` at constant crank speed from the geometric derivatives ``ds``.

    ``ds = [s, ds/dtheta, d2s/dtheta2, d3s/dtheta3]`` [m/rad^k] and ``omega``
    [rad/s]: shared by the kinematics results of every drive.
    """

    ds: list[Array]
    omega: Array | float

    @property
    def s(self) -> Array:
        return self.ds[0]

    @property
    def v(self) -> Array:
        return self.ds[1] * self.omega

    @property
    def a(self) -> Array:
        return self.ds[2] * self.omega**2

    @property
    def j(self) -> Array:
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
    def stroke(self) -> float: ...

    @property
    def psi_tdc(self) -> float: ...

    @property
    def psi_bdc(self) -> float: ...

    @property
    def theta_bdc(self) -> float: ...

    @property
    def time_ratio(self) -> float: ...

    def kinematics(self, theta, omega) -> SlideMotion: ...

    @property
    def names(self) -> list[str]: ...

    @property
    def bounds(self) -> tuple[Array, Array]: ...

    @property
    def units(self) -> list[str]: ...
