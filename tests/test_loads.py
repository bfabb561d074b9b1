"""Process load profiles (pressopt.model.loads)."""

import numpy as np
import pytest
from helpers import complex_step
from scipy.integrate import quad

from pressopt.errors import ModelError
from pressopt.model.loads import BlankingLoad, DrawingLoad, NoLoad, TabulatedLoad

LOADS = [
    BlankingLoad(60e3, 0.002, 0.005),
    BlankingLoad(60e3, 0.002, 0.005, reverse=0.1),
    DrawingLoad(20e3, 0.03),
    TabulatedLoad([0.0, 0.002, 0.004, 0.008, 0.01], [0.0, 5e3, 9e3, 2e3, 0.0]),
]


@pytest.mark.parametrize("load", LOADS, ids=lambda x: x.kind)
def test_profile_is_c1_and_zero_outside(load):
    x = load.heights
    eps = 1e-9 * (x[-1] - x[0])
    for knot in x[x - eps >= 0]:  # a draw to BDC ends at h = 0: no left side there
        lo, hi = load.force(knot - eps), load.force(knot + eps)
        assert lo == pytest.approx(hi, abs=1e-6 * load.peak_force)
        dlo, dhi = load.dforce(knot - eps), load.dforce(knot + eps)
        assert dlo == pytest.approx(dhi, abs=1e-5 * load.peak_force / (x[-1] - x[0]))
    assert load.force(x[-1] + 1e-3) == 0.0
    assert load.force(load.contact_height + 1e-9) == pytest.approx(0.0, abs=1e-3)


@pytest.mark.parametrize("load", LOADS, ids=lambda x: x.kind)
def test_work_is_the_integral_of_the_profile(load):
    ref, _ = quad(
        lambda h: float(load.force(h)),
        0.0,
        load.heights[-1],
        points=list(load.heights),
        limit=200,
        epsabs=1e-10,
    )
    assert load.work == pytest.approx(ref, rel=1e-9)


@pytest.mark.parametrize("load", LOADS, ids=lambda x: x.kind)
def test_force_accepts_complex_heights(load):
    h = np.linspace(0.0005, load.contact_height - 1e-4, 13)
    np.testing.assert_allclose(complex_step(load.force, h), load.dforce(h), rtol=1e-12, atol=1e-6)


def test_blanking_profile_shape():
    ld = BlankingLoad(60e3, 0.002, 0.005, peak_at=0.3, breakthrough=0.6, reverse=0.1)
    assert ld.force(0.005 - 0.0006) == pytest.approx(60e3)  # peak at 0.3 t penetration
    assert ld.force(0.005 - 0.0012) == pytest.approx(0.0, abs=1e-9)  # breakthrough
    assert ld.force(0.005 - 0.0015) == pytest.approx(-6e3)  # snap-through, 10 %
    assert ld.peak_force == pytest.approx(60e3)


def test_drawing_holds_to_bdc():
    ld = DrawingLoad(20e3, 0.03, rise=0.1)
    assert ld.force(0.0) == pytest.approx(22e3)
    assert ld.force(-1e-13) == pytest.approx(22e3)  # rounding below BDC
    assert ld.force(0.015) > 19e3
    assert NoLoad().work == 0.0


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda: BlankingLoad(-1.0, 0.002, 0.005), "peak_force"),
        (lambda: BlankingLoad(1e3, 0.002, 0.001), "must exceed the working depth"),
        (lambda: BlankingLoad(1e3, 0.002, 0.005, peak_at=0.7), "peak_at < breakthrough"),
        (lambda: DrawingLoad(1e3, 0.0), "depth"),
        (lambda: TabulatedLoad([0.0, 0.01, 0.005], [0, 1, 0]), "strictly increasing"),
        (lambda: TabulatedLoad([0.0, 0.01], [0, 5.0]), "must fall to 0 N"),
        (lambda: TabulatedLoad([0.001, 0.01], [3.0, 0.0]), "unless the profile reaches BDC"),
        (lambda: TabulatedLoad([-0.001, 0.01], [0.0, 0.0]), ">= 0 m"),
        (lambda: TabulatedLoad([0.0, 0.01], [np.nan, 0.0]), "finite"),
    ],
)
def test_bad_profiles_are_rejected(make, words):
    with pytest.raises(ModelError, match=words):
        make()


@pytest.mark.parametrize("seed", range(6))
def test_pchip_coefficients_values_and_work_are_scipys(seed):
    """The load profile's own PCHIP (pressopt.model.loads) equals scipy's PchipInterpolator:
    coefficients, values and the integral to the last bit."""
    from scipy.interpolate import PchipInterpolator

    from pressopt.model.loads import _pchip_coefficients, _pchip_integral, _pchip_values

    rng = np.random.default_rng(seed)
    for _ in range(40):
        n = int(rng.integers(2, 12))
        x = np.cumsum(rng.random(n) + 0.01) - 0.3
        y = rng.normal(size=n) * rng.choice([0, 1], n)  # flat pieces and sign changes
        pp = PchipInterpolator(x, y, extrapolate=False)
        c = _pchip_coefficients(x, y)
        assert np.array_equal(c, pp.c)
        h = np.linspace(x[0], x[-1], 301)
        assert np.array_equal(_pchip_values(x, c, h), pp(h))
        a = max(x[0], 0.0)
        if a < x[-1]:
            assert _pchip_integral(x, c, a) == pp.integrate(a, x[-1])


def test_profile_work_is_the_integral_of_the_force():
    """The work of a profile against a fine trapezoidal integral of its force."""
    ld = BlankingLoad(12e3, 0.0015, 0.004, reverse=0.1)
    h = np.linspace(0.0, ld.heights[-1], 200001)
    assert ld.work == pytest.approx(np.trapezoid(ld.force(h), h), rel=1e-8)
