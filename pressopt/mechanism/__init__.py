"""Drive mechanisms: geometry and kinematics over a crank-angle grid."""

from .crank_slider import CrankSlider, Kinematics

__all__ = ["CrankSlider", "Kinematics"]
