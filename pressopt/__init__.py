"""pressopt: design optimiser and constraint explorer for mechanical press drives.

The data flow is visible in the package: ``study`` (TOML) -> ``mechanism`` and
``press`` (the model: kinematics, loads, dynamics, energy) -> ``problem`` (the
design problem) -> ``scp`` (the solver) -> ``pareto`` and ``sensitivity`` ->
``report``. The model is imported eagerly and is light; the solver stack
(cvxpy, Clarabel, OSQP) and plotly are imported on first use.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

from .design.problem import ConstraintSpec, DesignProblem, DesignSpace, Variable
from .errors import AssemblyError, ConvergenceError, ModelError, PressoptError, StudyError
from .model.dynamics import Friction, Masses
from .model.loads import BlankingLoad, DrawingLoad, NoLoad, TabulatedLoad
from .model.mechanism import CrankSlider, Kinematics
from .model.press import Press, Station

#: names served lazily (PEP 562): their modules import cvxpy, plotly or SALib
_LAZY = {
    "minimize": "pressopt.scp.minimize",
    "scp": "pressopt.scp",
    "pareto": "pressopt.analysis.pareto",
    "sensitivity": "pressopt.analysis.sensitivity",
    "report": "pressopt.report",
}

__all__ = [
    "AssemblyError",
    "BlankingLoad",
    "ConstraintSpec",
    "ConvergenceError",
    "CrankSlider",
    "DesignProblem",
    "DesignSpace",
    "DrawingLoad",
    "Friction",
    "Kinematics",
    "Masses",
    "ModelError",
    "NoLoad",
    "Press",
    "PressoptError",
    "Station",
    "StudyError",
    "TabulatedLoad",
    "Variable",
    "__version__",
    *_LAZY,
]


def __getattr__(name: str):
    if name in _LAZY:
        module = importlib.import_module(_LAZY[name])
        value = getattr(module, name) if name == "minimize" else module
        globals()[name] = value
        return value
    raise AttributeError(f"module 'pressopt' has no attribute {name!r}")
