"""The compiled linkage kernels (pressopt.model.mechanism.linkage.compiled) against the numpy path.

The numpy path of :class:`~pressopt.model.mechanism.linkage.Mechanism` (batched Newton with
numpy's linear solves, the friction fixed point over all angles at once) is what
the kernels replace; the two must agree to rounding: poses and their derivatives,
torque, reactions, friction, energies, and the complex-step design derivatives.
Angles keep clear of the dead centres, where the guide's sliding speed is zero and
the sign of its friction (a Coulomb jump) is decided by rounding.
"""

from __future__ import annotations

import numpy as np
import pytest

from pressopt.errors import ConvergenceError
from pressopt.model.mechanism import linkage
from pressopt.model.mechanism.templates import crank_slider, knuckle_joint, six_bar

THETA = np.linspace(0.05, 2 * np.pi - 0.05, 29)
OMEGA = 26.2
FRICTION = dict(pin_friction={"*": (0.05, 0.03)}, guide_mu=0.08)


def bump(h):
    z = (h - 0.005) / 0.004
    return np.where(np.abs(np.real(z)) < 1, 2e5 * (1 - z * z) ** 2, 0.0 * z)


def rel(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def evaluate(drive) -> dict:
    m = drive.mechanism
    kin = m.kinematics(THETA, OMEGA, order=3)
    dyn = m.inverse_dynamics(THETA, OMEGA, psi_ddot=0.7)
    slow = m.dynamics(kin.psi, OMEGA * (1 + 0.1 * np.sin(THETA)), 2.0, friction=False)
    warm = drive.build(drive.x * (1 + 1e-3), warm=m).inverse_dynamics(THETA + 0.01, OMEGA)
    _, der = drive.sensitivities(THETA[::4], OMEGA)
    out = {f"ds{k}": kin.ds[k] for k in range(4)}
    out |= {"q": kin.config.q, "q3": kin.config.q3, "lam": dyn.multipliers}
    out |= {k: getattr(dyn, k) for k in ("torque", "friction_power", "kinetic_energy")}
    out |= {k: getattr(dyn, k) for k in ("potential_energy", "energy_rate", "process_power")}
    out |= {"effective_inertia_d": dyn.effective_inertia_d, "slow": slow.torque}
    out |= {"warm": warm.torque} | {f"d_{k}": v for k, v in der.items()}
    return out


@pytest.mark.parametrize("make", [crank_slider, knuckle_joint, six_bar])
def test_kernels_equal_numpy_path(make, monkeypatch):
    opts = dict(process=bump, slide_mass=60.0, **FRICTION)
    got = evaluate(make(**opts))
    monkeypatch.setattr(linkage.Mechanism, "_karg", lambda self, dt: None)
    want = evaluate(make(**opts))
    for k, v in want.items():
        assert rel(got[k], v) < 1e-10, k


def test_kernel_friction_divergence_is_reported():
    d = knuckle_joint(pin_friction={"*": (3.0, 0.2)}, guide_mu=3.0, process=bump)
    with pytest.raises(ConvergenceError, match="friction iteration did not converge"):
        d.mechanism.inverse_dynamics(THETA, OMEGA)
