"""Closed-form crank–slider kinematics (pressopt.model.mechanism.crank_slider)."""

import numpy as np
import pytest
from helpers import central_difference
from hypothesis import given, settings
from hypothesis import strategies as st

from pressopt.errors import AssemblyError, ModelError
from pressopt.model.mechanism import CrankSlider

BASE = dict(r=0.050, l=0.200, e=0.006)  # source study baseline (MODEL.md)
OMEGA = 250 * np.pi / 30  # 250 rpm


def test_paper_baseline_stroke_and_dead_centres():
    cs = CrankSlider(**BASE)
    # MODEL.md: X_TDC = sqrt((l+r)^2 - e^2), X_BDC = sqrt((l-r)^2 - e^2)
    expected = np.sqrt(0.25**2 - 0.006**2) - np.sqrt(0.15**2 - 0.006**2)
    assert cs.stroke == pytest.approx(expected, rel=1e-15)
    assert cs.stroke * 1e3 == pytest.approx(100.05, abs=0.005)  # MODEL.md figure
    assert cs.psi_tdc == pytest.approx(np.arcsin(0.006 / 0.25), rel=1e-15)
    assert cs.theta_bdc > np.pi  # e > 0: slower working stroke
    assert cs.time_ratio == pytest.approx(cs.theta_bdc / (2 * np.pi - cs.theta_bdc))
    th = np.linspace(0, 2 * np.pi, 100001)
    kin = cs.kinematics(th, OMEGA)
    assert np.max(np.abs(kin.a)) == pytest.approx(42.9, abs=0.05)  # MODEL.md: about 42.9 m/s^2
    # the paper's optimised design has a 92.0 mm stroke (MODEL.md)
    assert CrankSlider(0.046, 0.230, 0.0048).stroke * 1e3 == pytest.approx(92.0, abs=0.05)


def test_dead_centres_are_extremes_of_the_motion():
    cs = CrankSlider(**BASE)
    _, ds, _, _ = cs.geometry(np.array([0.0, cs.theta_bdc]), order=1)
    np.testing.assert_allclose(ds[0], [0.0, cs.stroke], atol=1e-16)
    np.testing.assert_allclose(ds[1], [0.0, 0.0], atol=1e-15)
    s = cs.geometry(np.linspace(0, 2 * np.pi, 20001), order=0)[1][0]
    assert s.min() >= -1e-16 and s.max() <= cs.stroke + 1e-16


@pytest.mark.parametrize("e", [0.0, 0.006, -0.02])
def test_velocity_acceleration_jerk_match_high_order_differences(e):
    cs = CrankSlider(0.05, 0.2, e)
    th = np.linspace(0.05, 2 * np.pi, 37)

    def s_of(t):
        return cs.kinematics(t, OMEGA).s

    kin = cs.kinematics(th, OMEGA)
    h = 1e-2  # round-off of the third difference ~ eps s / h^3 stays below 1e-9
    for order, value, pts in ((1, kin.v, 9), (2, kin.a, 11), (3, kin.j, 13)):
        fd = central_difference(s_of, th, h, order=order, points=pts) * OMEGA**order
        np.testing.assert_allclose(value, fd, rtol=1e-7, atol=1e-7 * np.max(np.abs(value)))


def test_pin_positions_close_the_loop():
    cs = CrankSlider(**BASE)
    kin = cs.kinematics(np.linspace(0, 2 * np.pi, 73), OMEGA)
    d = kin.wrist_pin - kin.crank_pin
    np.testing.assert_allclose(np.hypot(*d), 0.2, rtol=1e-14)
    np.testing.assert_allclose(kin.wrist_pin[0], 0.006)
    np.testing.assert_allclose(np.sin(kin.beta), (kin.crank_pin[0] - 0.006) / 0.2, atol=1e-15)


def test_rod_angular_rates_match_differences():
    cs = CrankSlider(**BASE)
    th = np.linspace(0, 2 * np.pi, 25)
    kin = cs.kinematics(th, OMEGA)
    beta = lambda t: cs.kinematics(t, OMEGA).beta  # noqa: E731
    np.testing.assert_allclose(
        kin.beta_dot, central_difference(beta, th, 1e-3) * OMEGA, rtol=1e-8, atol=1e-9
    )
    np.testing.assert_allclose(
        kin.beta_ddot,
        central_difference(beta, th, 2e-3, order=2, points=11) * OMEGA**2,
        rtol=1e-7,
        atol=1e-6,
    )


def test_max_pressure_angle_is_the_largest_rod_angle():
    cs = CrankSlider(**BASE)
    kin = cs.kinematics(np.linspace(0, 2 * np.pi, 200001), OMEGA)
    assert np.max(kin.pressure_angle) == pytest.approx(cs.max_pressure_angle, rel=1e-9)


@settings(max_examples=40, deadline=None)
@given(r=st.floats(0.02, 0.2), ratio=st.floats(2.5, 8.0))
def test_inline_stroke_is_twice_crank_radius(r, ratio):
    cs = CrankSlider(r, ratio * r)
    assert np.isclose(cs.stroke, 2 * r, rtol=1e-12)
    assert np.isclose(cs.time_ratio, 1.0, rtol=1e-12)


@settings(max_examples=40, deadline=None)
@given(r=st.floats(0.02, 0.2), ratio=st.floats(2.5, 8.0), ecc=st.floats(-0.9, 0.9))
def test_offset_stroke_exceeds_twice_radius_and_grid_agrees(r, ratio, ecc):
    l = ratio * r
    e = ecc * (l - r)
    cs = CrankSlider(r, l, e)
    assert cs.stroke >= 2 * r * (1 - 1e-12)
    s = cs.geometry(np.linspace(0, 2 * np.pi, 4001), order=0)[1][0]
    assert s.max() == pytest.approx(cs.stroke, rel=1e-5)


def test_batch_of_designs_equals_loop():
    rng = np.random.default_rng(1)
    r = rng.uniform(0.03, 0.06, 6)
    l = rng.uniform(0.2, 0.3, 6)
    e = rng.uniform(-0.01, 0.01, 6)
    om = rng.uniform(10, 30, 6)
    th = np.linspace(0, 2 * np.pi, 19)
    batch = CrankSlider(r, l, e).kinematics(th, om)
    assert batch.a.shape == (6, 19)
    for i in range(6):
        one = CrankSlider(r[i], l[i], e[i]).kinematics(th, om[i])
        for name in ("s", "v", "a", "j", "beta"):
            np.testing.assert_allclose(
                getattr(batch, name)[i], getattr(one, name), rtol=1e-14, atol=1e-15
            )


@pytest.mark.parametrize(
    "kwargs, error, words",
    [
        (dict(r=0.05, l=0.05, e=0.0), AssemblyError, "cannot assemble"),
        (dict(r=0.05, l=0.2, e=0.16), AssemblyError, "must exceed"),
        (dict(r=-0.05, l=0.2), ModelError, "crank radius r must be > 0"),
        (dict(r=0.05, l=0.0), ModelError, "rod length l must be > 0"),
        (dict(r=np.nan, l=0.2), ModelError, "crank radius r must be finite"),
        (dict(r=0.05, l=np.inf), ModelError, "rod length l must be finite"),
        (dict(r=0.05, l=0.2, e="6 mm"), ModelError, "offset e must be a number"),
        (dict(r=[0.05, 0.1], l=[0.2, 0.09]), AssemblyError, "at design (1,)"),
    ],
)
def test_bad_geometry_is_rejected_with_a_clear_error(kwargs, error, words):
    with pytest.raises(error, match=words.replace("(", r"\(").replace(")", r"\)")):
        CrankSlider(**kwargs)


@pytest.mark.parametrize("omega", [0.0, -1.0, np.nan])
def test_bad_speed_is_rejected(omega):
    with pytest.raises(ModelError, match="crank speed omega"):
        CrankSlider(**BASE).kinematics(np.linspace(0, 1, 3), omega)


def test_fast_motion_equals_kinematics():
    rng = np.random.default_rng(3)
    r = rng.uniform(0.03, 0.06, 77)  # not a multiple of the block size
    l = rng.uniform(0.2, 0.3, 77)
    e = rng.uniform(-0.01, 0.01, 77)
    om = rng.uniform(10, 30, 77)
    th = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    cs = CrankSlider(r, l, e)
    fast = cs.motion(th, om)
    kin = cs.kinematics(th, om)
    for i, name in enumerate("svaj"):
        ref = getattr(kin, name)
        np.testing.assert_allclose(fast[i], ref, rtol=0, atol=1e-13 * np.max(np.abs(ref)))
    one = CrankSlider(0.05, 0.2, 0.006).motion(th, OMEGA)
    assert one.shape == (4, 90)
    with pytest.raises(ModelError, match="real-only"):
        CrankSlider(0.05 + 1e-30j, 0.2).motion(th, OMEGA)
