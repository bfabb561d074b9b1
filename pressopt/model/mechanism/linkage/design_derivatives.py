"""Design derivatives of any output of a linkage: implicit differentiation of the closure,
the partial derivatives by the complex step, and a builder of mechanisms from joint
positions."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ...._typing import Array
from ...derivatives import COMPLEX_STEP
from .mechanism import Mechanism
from .parts import as_point
from .results import LinkageDynamics, LinkageKinematics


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
    h : float
        The complex step of the residuals' partial derivatives (default
        :data:`~pressopt.model.derivatives.COMPLEX_STEP`).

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

    x0 = np.array([c for j in mech.joints for c in as_point(j.at)], dtype=float)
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
