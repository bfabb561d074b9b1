"""The registry of measures and limits: one entry per quantity, every table a view of it.

A *measure* is a number reported of a design (``DesignProblem.metrics``): the
objectives, the stroke, the peak torque, the energies. A *limit* is a switchable
constraint kind of a study (``[constraints.<kind>]``): its bound's SI unit, its
sense, its labels and units for people, a valid bound for messages and the keys
its table takes beside ``bound``. A crank–slider *design variable* has its
study-file key, SI unit, display unit and label.

Everything that names, converts or lists these reads this module; the old tables
are views of it under their old names:

* ``problem.CONSTRAINTS`` (kind -> SI unit), ``problem.PEAK_SIGNALS`` and
  ``sensitivity._SIGNALS`` (:attr:`ConstraintKind.signal`), ``ConstraintSpec.upper``;
* ``sensitivity.LIMIT_DISPLAY`` (kind -> text unit and limit label: the sentences, the
  explorer) and ``sensitivity.METRICS`` (:attr:`Measure.exact`);
* ``report.figures.METRICS``, ``CONSTRAINT_LABELS`` and ``VARIABLE_LABELS`` (labels,
  display units, factors);
* ``study.METRIC_UNITS``, the constraint tables' examples and extra keys
  (``_CONSTRAINT_EXAMPLES``, ``_CONSTRAINT_EXTRA``), ``DRIVE_VARIABLES`` and
  ``DRIVE_UNITS``;
* the command line's ``metric_display``, ``design_units`` and ``design_display``;

and the constraint and design tables of the terminal and of the report are written
once, here (:func:`constraint_rows`, :func:`display_values`).

To add a measure, add a :class:`Measure` to :data:`MEASURES` (and its value to
``DesignProblem.metrics``); to add a constraint kind, a :class:`ConstraintKind` to
:data:`LIMITS` (and its function to ``DesignProblem.constraint_function``). Two
spellings of a unit are kept apart: the *display* unit of the report (``N·m``,
``m/s²``) with its factor from SI, and the plain *text* unit of the terminal, the
CSV files and the sentences (``N*m``, ``m/s^2``; a key of
:data:`~pressopt.units.UNITS`, or a unit without a scale there, shown as it is).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from ..model.press import CRANK_SLIDER_VARIABLES, DesignQuantity
from ..units import UNITS

__all__ = [
    "Measure",
    "ConstraintKind",
    "DesignQuantity",
    "MEASURES",
    "LIMITS",
    "CRANK_SLIDER_VARIABLES",
    "EXTRA_EXAMPLES",
    "VARIABLE_LABELS",
    "variable_label",
    "display_values",
    "constraint_rows",
]

DEG = 180 / math.pi  # factor from rad to deg, as the report has always written it
SNAP = 1e-9  # relative size below which a value is zero (or its bound) up to round-off


def _text_scale(unit: str) -> float:
    """Scale to SI of a text unit (1 for a unit :data:`~pressopt.units.UNITS` lacks)."""
    return UNITS[unit][0] if unit in UNITS else 1.0


@dataclass(frozen=True)
class Measure:
    """A reported measure of a design.

    Parameters
    ----------
    name : str
        Key of ``DesignProblem.metrics``.
    unit : str
        The unit of its value there (SI; ``strokes_per_minute`` is a rate in spm, "1").
    label : str
        Name for people (the report's tables and axes).
    display, factor : str, float
        The report's unit and the factor from ``unit`` to it.
    text_unit : str
        The unit of the terminal, the CSV files and ``results.json``.
    exact : (str, str), optional
        How :mod:`pressopt.analysis.sensitivity` takes its exact value and gradient:
        ``("objective", "")`` the weighted objective, ``("term", key)`` an objective
        term, ``("press", attr)`` an attribute of the press, ``("energy", field)`` a
        field of ``press.energy()``, ``("peak", kind)`` the refined cycle maximum of
        the signal of a peak limit, ``("impact", "")`` the slide speed at first
        contact. None: no gradient (not a metric of the sensitivities).
    """

    name: str
    unit: str
    label: str
    display: str
    factor: float
    text_unit: str
    exact: tuple[str, str] | None = None

    def text(self, value: float | None) -> float | None:
        """A value [``unit``] in the text unit (None for a missing or non-finite one)."""
        if value is None or not np.isfinite(value):
            return None
        return float(value) / _text_scale(self.text_unit)


@dataclass(frozen=True)
class ConstraintKind:
    """A constraint kind: ``g(design) <= bound`` or ``>= bound``.

    Parameters
    ----------
    name : str
        The kind (``[constraints.<name>]`` of a study, ``ConstraintSpec.kind``).
    unit : str
        SI unit of the bound.
    sense : {"<=", ">="}
        ``stroke_tolerance`` bounds ``|g|`` (``g`` is the signed deviation).
    label : str
        The constrained quantity for people (the report's tables), without the sense.
    display, factor : str, float
        The report's unit and the factor from SI to it.
    text_unit : str
        Plain-text unit of the sensitivity sentences and the explorer.
    limit_label : str
        The limit for people in sentences ("maximum crank torque").
    example : str
        A valid bound as a study file writes it (the limits of ``studies/paper.toml``).
    formula : str
        What is bounded (documentation).
    extra : mapping
        Keys of the study's table beside ``bound`` and ``enabled`` -> their SI unit.
    requires : tuple of str
        Keys of ``extra`` that must be given.
    positive : bool
        The bound must be > 0 (the study parser).
    table_unit : str, optional
        Unit of the terminal's constraint table (default ``text_unit``).
    signal : (str, callable), optional
        A peak limit's signal over the cycle: the SCP signal's name and
        ``pick(press, theta)``.
    """

    name: str
    unit: str
    sense: str
    label: str
    display: str
    factor: float
    text_unit: str
    limit_label: str
    example: str
    formula: str = ""
    extra: Mapping[str, str] = field(default_factory=dict, hash=False)
    requires: tuple[str, ...] = ()
    positive: bool = False
    table_unit: str | None = None
    signal: tuple[str, Callable[[Any, Any], Any]] | None = None

    def __post_init__(self):
        if self.sense not in ("<=", ">="):
            raise ValueError(f"limit {self.name}: sense must be '<=' or '>=', got {self.sense!r}")
        object.__setattr__(self, "extra", MappingProxyType(dict(self.extra)))

    @property
    def upper(self) -> bool:
        """True for ``g <= bound``."""
        return self.sense == "<="

    @property
    def sign(self) -> str:
        """The sense as the report writes it (``≤``, ``≥``)."""
        return "≤" if self.upper else "≥"

    def to_display(self, value: float, text: bool = False) -> float:
        """A value [SI] in the report's unit, or (``text``) in the terminal table's."""
        if text:
            return value / _text_scale(self.table_unit or self.text_unit)
        return value * self.factor


def _registry(*entries) -> Mapping[str, Any]:
    return MappingProxyType({e.name: e for e in entries})


#: every reported measure, in the order of the report's table:
#: Measure(name, unit, label, display, factor, text_unit, exact)
MEASURES: Mapping[str, Measure] = _registry(
    Measure(
        "delta_a",
        "m/s^2",
        "Δa, peak slide acceleration max|a|",
        "m/s²",
        1.0,
        "m/s^2",
        ("term", "delta_a"),
    ),
    Measure(
        "delta_v",
        "1",
        "Δv, velocity non-uniformity K_v (working window)",
        "1",
        1.0,
        "1",
        ("term", "delta_v"),
    ),
    Measure(
        "p_loss",
        "J",
        "P_loss, friction work + flywheel energy demand",
        "J",
        1.0,
        "J",
        ("term", "p_loss"),
    ),
    Measure("objective", "1", "weighted objective f", "1", 1.0, "1", ("objective", "")),
    Measure("stroke", "m", "stroke H", "mm", 1e3, "mm", ("press", "stroke")),
    Measure(
        "time_ratio",
        "1",
        "time ratio, down-stroke / up-stroke",
        "1",
        1.0,
        "1",
        ("press", "time_ratio"),
    ),
    Measure(
        "max_pressure_angle",
        "rad",
        "max pressure angle",
        "deg",
        DEG,
        "deg",
        ("press", "max_pressure_angle"),
    ),
    Measure("a_peak_to_peak", "m/s^2", "acceleration peak-to-peak", "m/s²", 1.0, "m/s^2"),
    Measure("K_a", "1", "acceleration irregularity K_a", "1", 1.0, "1"),
    Measure("K_v_cycle", "1", "K_v over the whole cycle", "1", 1.0, "1"),
    Measure("peak_jerk", "m/s^3", "peak jerk max|j|", "m/s³", 1.0, "m/s^3"),
    Measure("peak_torque", "N*m", "peak crank torque", "N·m", 1.0, "N*m", ("peak", "torque_max")),
    Measure(
        "peak_bearing_force",
        "N",
        "peak main-bearing force",
        "kN",
        1e-3,
        "kN",
        ("peak", "bearing_force_max"),
    ),
    Measure("input_work", "J", "input work per cycle", "J", 1.0, "J", ("energy", "input_work")),
    Measure(
        "motor_work",
        "J",
        "motor work without regeneration",
        "J",
        1.0,
        "J",
        ("energy", "motor_work"),
    ),
    Measure("process_work", "J", "process work per cycle", "J", 1.0, "J"),
    Measure(
        "friction_work", "J", "friction work per cycle", "J", 1.0, "J", ("energy", "friction_work")
    ),
    Measure(
        "flywheel_energy",
        "J",
        "flywheel energy demand",
        "J",
        1.0,
        "J",
        ("energy", "flywheel_energy"),
    ),
    Measure("efficiency", "1", "mechanical efficiency", "1", 1.0, "1", ("energy", "efficiency")),
    Measure("strokes_per_minute", "1", "production rate", "spm", 1.0, "1"),
    Measure("impact_speed", "m/s", "die impact speed", "m/s", 1.0, "m/s", ("impact", "")),
)

#: every constraint kind of a study
LIMITS: Mapping[str, ConstraintKind] = _registry(
    ConstraintKind(
        "rod_ratio_min",
        "1",
        ">=",
        label="rod ratio l/r",
        display="1",
        factor=1.0,
        text_unit="1",
        limit_label="rod ratio l/r",
        example="3.0",
        formula="l / r >= bound (paper: 3)",
        positive=True,
    ),
    ConstraintKind(
        "stroke_tolerance",
        "1",
        "<=",
        label="stroke deviation |H − H₀|/H₀",
        display="%",
        factor=100.0,
        text_unit="%",
        limit_label="stroke tolerance",
        example='"1 %"',
        formula="|H - H_target| / H_target <= bound (paper: 1 %)",
        extra={"target": "m"},
        positive=True,
    ),
    ConstraintKind(
        "assembly_margin_min",
        "m",
        ">=",
        label="assembly margin l − r − |e|",
        display="mm",
        factor=1e3,
        text_unit="mm",
        limit_label="assembly margin",
        example='"20 mm"',
        formula="l - r - |e| >= bound",
    ),
    ConstraintKind(
        "pressure_angle_max",
        "rad",
        "<=",
        label="max pressure angle",
        display="deg",
        factor=DEG,
        text_unit="deg",
        limit_label="maximum pressure angle",
        example='"20 deg"',
        formula="max |beta| <= bound",
        positive=True,
    ),
    ConstraintKind(
        "bearing_force_max",
        "N",
        "<=",
        label="peak main-bearing force",
        display="kN",
        factor=1e-3,
        text_unit="kN",
        limit_label="maximum main-bearing force",
        example='"40 kN"',
        formula="max |R_O| over the cycle <= bound",
        signal=("main-bearing load [N]", lambda p, t: p.response(t).main_bearing_load),
    ),
    ConstraintKind(
        "torque_max",
        "N*m",
        "<=",
        label="peak crank torque",
        display="N·m",
        factor=1.0,
        text_unit="N*m",
        limit_label="maximum crank torque",
        example='"500 N*m"',
        formula="max T over the cycle <= bound",
        signal=("crank torque [N m]", lambda p, t: p.response(t).torque),
    ),
    ConstraintKind(
        "strokes_per_minute_min",
        "rad/s",
        ">=",
        label="production rate",
        display="spm",
        factor=30 / math.pi,
        text_unit="spm",
        limit_label="minimum stroke rate",
        example='"240 spm"',
        formula="omega >= bound",
        table_unit="rpm",
    ),  # the terminal's table has said rpm (the same scale) all along
    ConstraintKind(
        "impact_speed_max",
        "m/s",
        "<=",
        label="die impact speed",
        display="m/s",
        factor=1.0,
        text_unit="m/s",
        limit_label="maximum die impact speed",
        example='"0.5 m/s"',
        formula="slide speed at first contact <= bound",
        extra={"height": "m"},
    ),
    ConstraintKind(
        "feed_window_min",
        "rad",
        ">=",
        label="feed window",
        display="deg",
        factor=DEG,
        text_unit="deg",
        limit_label="minimum feed window",
        example='"230 deg"',
        formula="crank-angle span with all punches clear of the strip >= bound",
        extra={"height": "m"},
    ),
    ConstraintKind(
        "rated_force_min",
        "N",
        ">=",
        label="rated force at the rating point",
        display="kN",
        factor=1e-3,
        text_unit="kN",
        limit_label="minimum rated force",
        example='"20 kN"',
        formula="M / |ds/dpsi| at the rating height >= bound",
        extra={"height": "m", "torque_capacity": "N*m"},
        requires=("torque_capacity",),
    ),
    ConstraintKind(
        "load_under_curve",
        "1",
        "<=",
        label="process load / allowable force",
        display="1",
        factor=1.0,
        text_unit="1",
        limit_label="process load / allowable force",
        example="1.0",
        formula="F_k(h) |ds/dpsi| / M <= bound (1) at every contact height",
        extra={"torque_capacity": "N*m"},
        requires=("torque_capacity",),
        positive=True,
    ),
)

#: a valid value of each extra key of a constraint's table (for messages)
EXTRA_EXAMPLES = {"target": '"100 mm"', "height": '"15 mm"', "torque_capacity": '"800 N*m"'}

#: design variable -> (label, display unit) (a view of :data:`CRANK_SLIDER_VARIABLES`)
VARIABLE_LABELS = {v.name: (v.label, v.display) for v in CRANK_SLIDER_VARIABLES.values()}


# ----- the tables of one design ---------------------------------------------------------
def variable_label(name: str, base=None) -> tuple[str, str]:
    """Label and display unit of a design variable of the press model ``base``.

    The crank–slider's from :data:`CRANK_SLIDER_VARIABLES`; a link drive's own variables
    from its template (description and unit).
    """
    drive = getattr(base, "drive", None)
    if drive is not None and name in drive.names:
        v = drive.VARIABLES[drive.names.index(name)]
        return f"{v.description} {name}", v.unit
    return VARIABLE_LABELS.get(
        name, (name, base.variable_units.get(name, "") if base is not None else "")
    )


def display_values(press, variables=None) -> dict[str, float]:
    """The design variables of ``press`` (model field -> value in its display unit).

    Parameters
    ----------
    press : PressModel
        A design (scalar).
    variables : sequence of Variable, optional
        The variables to show (a study's design space, free and fixed), each value
        within round-off of a bound (``SNAP`` of the variable's scale) shown as that
        bound: the solver's 1e-13 mm above an eccentricity bound of 0 is 0 on every
        axis and table. Default: every design variable of the drive, as they are.
    """
    out = {}
    if variables is None:
        units = press.variable_units
        for name in press.design_variables:
            out[name] = float(np.real(getattr(press, name))) / _text_scale(units[name])
        return out
    for v in variables:
        val = snapped(v, float(np.real(np.asarray(getattr(press, v.name)))))
        out[v.name] = val / UNITS[variable_label(v.name, press)[1]][0]
    return out


def snapped(variable, value: float) -> float:
    """``value`` [SI] of a design variable, or its bound when within round-off of it
    (``SNAP`` of the variable's reference value)."""
    for b in (variable.lower, variable.upper):
        if abs(value - b) <= SNAP * variable.ref:
            return b
    return value


def constraint_rows(problem, x, text: bool = False) -> list[dict[str, Any]]:
    """Each constraint and each active variable bound at ``x``: value, bound, unit, state.

    The one table of a design's limits: the report's (``text=False``: its labels and
    units) and the terminal's (``text=True``: named by kind, in the table units).
    ``active`` when the slack is below :data:`~pressopt.design.problem.ACTIVE_TOL` relative to
    the bound's scale; ``violated`` below minus that; a slack within 1e-9 of the scale
    is rounding, zero. Two-sided and vector constraints report their tightest side.

    Returns
    -------
    list of dict
        ``name, kind, value, bound, unit, slack, active, violated``; a variable bound's
        ``kind`` is ``bound:<variable>``.
    """
    from .problem import ACTIVE_TOL

    x = np.asarray(x, dtype=float)
    rows = []
    values = problem.constraint_values(x)
    for spec in problem.constraints:
        lim = LIMITS[spec.kind]
        g = np.atleast_1d(np.real(np.asarray(values[spec.kind], dtype=float)))
        lo, hi = problem.constraint_bounds(spec)
        if spec.kind == "stroke_tolerance":
            value, bound = float(np.max(np.abs(g))), spec.bound
            slack = bound - value
        elif np.isfinite(hi):
            value, bound = float(np.max(g)), hi
            slack = bound - value
        else:
            value, bound = float(np.min(g)), lo
            slack = value - bound
        scale = max(abs(bound), 1e-12)
        if abs(slack) <= SNAP * scale:  # rounding of an active constraint
            slack = 0.0
        show = lim.to_display
        rows.append(
            {
                "name": spec.kind if text else f"{lim.label} {lim.sign}",
                "kind": spec.kind,
                "value": show(value, text),
                "bound": show(bound, text),
                "unit": (lim.table_unit or lim.text_unit) if text else lim.display,
                "slack": show(slack, text),
                "active": bool(slack <= ACTIVE_TOL * scale),
                "violated": bool(slack < -ACTIVE_TOL * scale),
            }
        )
    for xi, v in zip(x, problem.space.free, strict=True):
        label, unit = variable_label(v.name, problem.base)
        for side, b in (("lower", v.lower), ("upper", v.upper)):
            if abs(xi - b) <= ACTIVE_TOL * v.ref:
                rows.append(
                    {
                        "name": f"{label} at its {side} bound",
                        "kind": f"bound:{v.name}",
                        "value": v.display(xi),
                        "bound": v.display(b),
                        "unit": unit,
                        "slack": 0.0,
                        "active": True,
                        "violated": False,
                    }
                )
    return rows
