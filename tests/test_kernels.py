"""The compiled kernels (pressopt.model.kernels) against independent computations.

The Newton–Euler check of the reactions is in test_dynamics.py; here: the complex step
through the kernel (its tangent-form primitives and the friction fixed point's tangent by
implicit differentiation) against central differences, for design variables and for
parameters that enter only the friction or the masses; the kernel's kink roots against
the vectorised Illinois method of PressModel; the cumulative work's extremes against a
dense search.
"""

from dataclasses import replace

import numpy as np
import pytest
from helpers import BLANK, DRAW, FRICTION, MASSES

from pressopt.model.press import Press, PressModel, Station

OMEGA = 250 * np.pi / 30
STATIONS = [Station(BLANK, 0), Station(DRAW, 1)]
THETA = np.linspace(0.013, 2 * np.pi, 389)


def base(**kw):
    args = (
        dict(
            r=0.05,
            l=0.2,
            e=0.006,
            omega=OMEGA,
            phi=0.2,
            stations=STATIONS,
            masses=MASSES,
            friction=FRICTION,
        )
        | kw
    )
    return Press(**args)


def outputs(p):
    resp = p.response(THETA, psi_ddot=17.0)
    return np.stack(
        [
            resp.torque,
            resp.friction_power,
            *resp.main_bearing_force,
            *(f for s in resp.stations for f in (*s.crank_pin_force, s.guide_force)),
        ]
    )


def _check(make, v, rel_step):
    h = 1e-30
    cs = np.imag(outputs(make(v + 1j * h))) / h
    d = rel_step * abs(v)
    fd = (outputs(make(v + d)) - outputs(make(v - d))) / (2 * d)
    scale = np.max(np.abs(fd), axis=-1, keepdims=True) + 1e-300
    # central differences are O(d^2) accurate; the complex step is exact to rounding
    assert np.max(np.abs(cs - fd) / scale) < 1e-6


@pytest.mark.parametrize("name", ["r", "l", "e", "omega", "phi"])
def test_design_derivatives_through_the_kernel_equal_differences(name):
    v = float(getattr(base(), name))
    _check(lambda x: base(**{name: x}), v, 1e-6)


@pytest.mark.parametrize("field", ["crank_pin", "wrist_pin", "guide", "main_bearing"])
def test_friction_coefficient_derivatives_equal_differences(field):
    """A step that only friction carries: the frictionless reactions have no tangent, the
    fixed point's tangent comes from implicit differentiation alone."""
    v = getattr(FRICTION, field)
    _check(lambda x: base(friction=replace(FRICTION, **{field: x})), v, 1e-5)


@pytest.mark.parametrize("field", ["rod", "slide", "crank"])
def test_mass_derivatives_equal_differences(field):
    v = getattr(MASSES, field)
    _check(lambda x: base(masses=MASSES.with_(**{field: x})), v, 1e-6)


def test_kernel_kink_roots_equal_the_vectorised_illinois_method(monkeypatch):
    """Press finds its kinks bracket by bracket in the kernel; PressModel's vectorised
    Illinois method on the same signals must find the same roots, and they are zeros."""
    p = base()
    nodes, _ = p._gauss_panels(p.breakpoints(), 20)
    got = p._kink_angles(nodes, 20)
    monkeypatch.setattr(Press, "_bracket_roots", PressModel._bracket_roots)
    want = base()._kink_angles(nodes, 20)
    assert got.size >= 4  # torque zeros and guide-force zeros of both stations
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-11)
    sigs = p._kink_signals(got)
    scale = max(np.max(np.abs(s)) for s in p._kink_signals(nodes))
    zero = np.min(np.abs(np.stack([np.broadcast_to(s, got.shape) for s in sigs])), axis=0)
    assert np.max(zero) < 1e-9 * scale


def test_flywheel_energy_equals_a_dense_search():
    p = base(phi=0.37)
    E, W = p.cycle_work()
    t = np.linspace(0, 2 * np.pi, 200001)
    w = W.at(t)
    dense = w.max() - w.min()
    assert dense - 1e-9 <= E.flywheel_energy <= dense + 1e-6
    # and its derivative (Danskin) against differences in r
    h = 1e-7
    d = (
        base(phi=0.37, r=0.05 + h).energy().flywheel_energy
        - base(phi=0.37, r=0.05 - h).energy().flywheel_energy
    ) / (2 * h)
    cs = np.imag(base(phi=0.37, r=0.05 + 1e-30j).energy().flywheel_energy) / 1e-30
    assert cs == pytest.approx(d, rel=1e-5)
