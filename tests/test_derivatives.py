"""Exact design derivatives (complex step) against central finite differences."""

import numpy as np
import pytest
from helpers import BLANK, DRAW, FRICTION, MASSES

from pressopt.model.derivatives import DESIGN_VARIABLES, complex_step_jacobian, design_jacobian
from pressopt.model.press import Press, Station

BASE = dict(r=0.05, l=0.2, e=0.006, omega=26.18, phi=np.radians(15))
STEPS = dict(r=1e-5, l=1e-5, e=1e-5, omega=1e-4, phi=1e-4)  # 4th order: truncation ~h^4


def make(friction=None, **kw):
    return Press(
        **(BASE | kw),
        stations=[Station(BLANK, 0), Station(DRAW, 1)],
        masses=MASSES,
        friction=friction or FRICTION,
    )


def fd_jacobian(p, fun):
    cols = []
    for name in DESIGN_VARIABLES:
        h = STEPS[name]
        x = getattr(p, name)
        # 4th-order central difference
        f = [np.asarray(fun(p.with_(**{name: x + k * h}))) for k in (-2, -1, 1, 2)]
        cols.append((f[0] - 8 * f[1] + 8 * f[2] - f[3]) / (12 * h))
    return np.stack(cols, axis=-1)


def check(J, Jfd, rtol=1e-6):
    scale = np.max(np.abs(Jfd), axis=tuple(range(Jfd.ndim - 1)), keepdims=True)
    assert np.all(np.abs(J - Jfd) <= rtol * scale + 1e-12), np.max(np.abs(J - Jfd) / scale)


@pytest.mark.parametrize("what", ["s", "v", "a", "j"])
def test_kinematic_derivatives_of_a_phased_station(what):
    p = make()
    th = np.linspace(0, 2 * np.pi, 41)
    fun = lambda q: getattr(q.kinematics(th, station=1), what)  # noqa: E731
    value, J = design_jacobian(p, fun)
    np.testing.assert_allclose(value, fun(p), rtol=1e-15)
    assert J.shape == (41, 5)
    check(J, fd_jacobian(p, fun))
    # d/dphi of station 1 is d/dtheta: nonzero; of station 0 it is zero
    assert np.max(np.abs(J[:, 4])) > 0
    _, J0 = design_jacobian(p, lambda q: getattr(q.kinematics(th, station=0), what))
    assert np.all(J0[:, 4] == 0)


def test_torque_and_reaction_derivatives_with_friction():
    p = make()
    # TDC (theta = 0 = 2 pi) is a kink of Coulomb friction (the slide reverses):
    # no derivative there, so the grid stays off it
    th = np.linspace(0.01, 2 * np.pi - 0.01, 61)
    for fun in (
        lambda q: q.response(th).torque,
        lambda q: q.response(th).main_bearing_load,
        lambda q: q.response(th).stations[1].rod_force,
    ):
        _, J = design_jacobian(p, fun)
        check(J, fd_jacobian(p, fun))


ENERGY_FIELDS = ["input_work", "friction_work", "motor_work", "flywheel_energy"]


@pytest.fixture(scope="module")
def energy_jacobians():
    p = make()
    fun = lambda q: np.stack([getattr(q.energy(), f) for f in ENERGY_FIELDS], axis=-1)  # noqa: E731
    value, J = design_jacobian(p, fun)
    return p, value, J, fd_jacobian(p, fun)


@pytest.mark.slow
@pytest.mark.parametrize("k, field", list(enumerate(ENERGY_FIELDS)))
def test_energy_derivatives(energy_jacobians, k, field):
    p, value, J, Jfd = energy_jacobians
    assert value[k] == pytest.approx(getattr(p.energy(), field), rel=1e-14)
    check(J[k], Jfd[k])


def test_masses_follow_the_lengths():
    """With fixed masses a longer rod costs nothing (MODEL.md); with scaling laws it does."""
    th = np.linspace(0, 2 * np.pi, 31)
    fixed = make(friction=FRICTION).with_(masses=MASSES.with_(rod_ref_length=None))
    scaled = make(friction=FRICTION)
    ke = lambda q: q.response(th).stations[0].kinetic_energy.max(axis=-1)  # noqa: E731
    _, J_fixed = design_jacobian(fixed, ke, variables=["l"])
    _, J_scaled = design_jacobian(scaled, ke, variables=["l"])
    assert J_scaled[..., 0] > J_fixed[..., 0]


def test_complex_step_jacobian_of_a_plain_function():
    f = lambda X: np.stack([np.sin(X[:, 0]) * X[:, 1], np.exp(X[:, 1])], axis=-1)  # noqa: E731
    x = np.array([0.3, 1.7])
    J = complex_step_jacobian(f, x)
    np.testing.assert_allclose(J, [[np.cos(0.3) * 1.7, np.sin(0.3)], [0, np.exp(1.7)]], rtol=1e-15)


@pytest.mark.parametrize("field", ["guide", "crank_pin", "wrist_pin", "main_bearing"])
def test_friction_coefficient_derivatives(field):
    """A complex step on a friction coefficient alone (the reactions' imaginary parts start
    at zero in the frictionless iterate) converges and matches differences."""
    from dataclasses import replace

    p = make()
    th = np.linspace(0.01, 2 * np.pi - 0.01, 41)
    mu = getattr(FRICTION, field)
    h = 1e-30
    cs = (
        np.imag(p.with_(friction=replace(FRICTION, **{field: mu + 1j * h})).response(th).torque) / h
    )
    d = 1e-6
    plus = p.with_(friction=replace(FRICTION, **{field: mu + d})).response(th).torque
    minus = p.with_(friction=replace(FRICTION, **{field: mu - d})).response(th).torque
    fd = (plus - minus) / (2 * d)
    np.testing.assert_allclose(cs, fd, rtol=1e-6, atol=1e-7 * np.max(np.abs(fd)))
