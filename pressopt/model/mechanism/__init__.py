"""Drive mechanisms: geometry and kinematics over a crank-angle grid.

- :mod:`.crank_slider`: the offset crank–slider in closed form (exact, fastest);
- :mod:`.linkage`: any planar closed-loop mechanism of rigid links with revolute
  and prismatic joints, solved by loop closure, with implicit design derivatives;
- :mod:`.templates`: parameterised link drives (crank–slider, knuckle joint, six-bar).
"""

from .base import DriveMechanism, SlideMotion
from .crank_slider import CrankSlider, Kinematics
from .linkage import (
    Body,
    BranchError,
    ClosureError,
    DOFError,
    Mechanism,
    Prismatic,
    Revolute,
    SingularPositionError,
    StrokeError,
)
from .templates import (
    TEMPLATES,
    CrankSliderLinkage,
    KnuckleJointDrive,
    LinkageDrive,
    SixBarDrive,
    TemplateVariable,
    template,
)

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
