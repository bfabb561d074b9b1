"""Drive mechanisms: geometry and kinematics over a crank-angle grid.

- :mod:`.crank_slider`: the offset crank–slider in closed form (exact, fastest);
- :mod:`.linkage`: any planar closed-loop mechanism of rigid links with revolute
  and prismatic joints, solved by loop closure, with implicit design derivatives;
- :mod:`.templates`: parameterised link drives (crank–slider, knuckle joint, six-bar).
"""

import importlib

from .base import DriveMechanism, SlideMotion
from .crank_slider import CrankSlider, Kinematics

#: names served lazily (PEP 562): the general linkage solver and its templates are some
#: 2600 lines that a crank–slider study never runs
_LAZY = {
    **dict.fromkeys(
        (
            "Body",
            "BranchError",
            "ClosureError",
            "DOFError",
            "Mechanism",
            "Prismatic",
            "Revolute",
            "SingularPositionError",
            "StrokeError",
        ),
        "pressopt.model.mechanism.linkage",
    ),
    **dict.fromkeys(
        (
            "TEMPLATES",
            "CrankSliderLinkage",
            "KnuckleJointDrive",
            "LinkageDrive",
            "SixBarDrive",
            "TemplateVariable",
            "template",
        ),
        "pressopt.model.mechanism.templates",
    ),
}


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'pressopt.model.mechanism' has no attribute {name!r}")


__all__ = [
    "TEMPLATES",
    "Body",
    "BranchError",
    "ClosureError",
    "CrankSlider",
    "CrankSliderLinkage",
    "DOFError",
    "TemplateVariable",
    "DriveMechanism",
    "Kinematics",
    "KnuckleJointDrive",
    "LinkageDrive",
    "Mechanism",
    "Prismatic",
    "Revolute",
    "SingularPositionError",
    "SixBarDrive",
    "SlideMotion",
    "StrokeError",
    "template",
]
