"""Every drive conforms to the common interface (pressopt.model.mechanism.DriveMechanism)."""

import numpy as np
import pytest

from pressopt.model.mechanism import (
    CrankSlider,
    CrankSliderLinkage,
    DriveMechanism,
    KnuckleJointDrive,
    SixBarDrive,
    SlideMotion,
)

DRIVES = [
    lambda: CrankSlider(0.05, 0.2, 0.006),
    lambda: CrankSliderLinkage(),
    lambda: KnuckleJointDrive(),
    lambda: SixBarDrive(),
]


@pytest.mark.parametrize(
    "make", DRIVES, ids=["closed form", "crank-slider linkage", "knuckle joint", "six-bar"]
)
def test_drive_protocol(make):
    drive = make()
    assert isinstance(drive, DriveMechanism)
    th = np.linspace(0, 2 * np.pi, 73)
    kin = drive.kinematics(th, 26.2)
    assert isinstance(kin, SlideMotion)
    s = np.asarray(kin.s)
    assert s.shape == (73,)
    # displacement from TDC: zero at TDC, the stroke at BDC, never outside
    assert s[0] == pytest.approx(0.0, abs=1e-12)
    assert np.min(s) >= -1e-12 and np.max(s) <= float(drive.stroke) * (1 + 1e-12)
    kb = drive.kinematics(np.array([float(drive.theta_bdc)]), 26.2)
    assert float(np.asarray(kb.s)[0]) == pytest.approx(float(drive.stroke), rel=1e-10)
    lo, hi = drive.bounds
    assert len(drive.names) == len(drive.units) == len(lo) == len(hi)
    assert np.all(lo < hi)


def test_crank_slider_default_bounds_assemble_everywhere():
    cs = CrankSlider(0.05, 0.2, 0.006)
    lo, hi = cs.bounds
    assert lo[1] > hi[0] + max(abs(lo[2]), abs(hi[2]))  # shortest rod > largest r + |e|
