"""SI scales and unit parsing at the edges of pressopt.

Everything inside the package is SI (m, s, rad, kg, N, N·m, J, W). Study files
and reports use mm, rpm, degrees and kN; they are converted here, once.
"""

from __future__ import annotations

import difflib
import math
import re

from .errors import StudyError

G = 9.80665  # standard gravity [m/s^2] (CGPM 1901)
TWO_PI = 2.0 * math.pi  # one revolution [rad]

#: scale factor to SI and the SI dimension of each known unit
UNITS: dict[str, tuple[float, str]] = {
    "m": (1.0, "m"),
    "cm": (1e-2, "m"),
    "mm": (1e-3, "m"),
    "um": (1e-6, "m"),
    "in": (0.0254, "m"),
    "rad": (1.0, "rad"),
    "deg": (math.pi / 180.0, "rad"),
    "rad/s": (1.0, "rad/s"),
    "rpm": (math.pi / 30.0, "rad/s"),
    "spm": (math.pi / 30.0, "rad/s"),  # strokes per minute of a crank press = crank rpm
    "s": (1.0, "s"),
    "ms": (1e-3, "s"),
    "kg": (1.0, "kg"),
    "g": (1e-3, "kg"),
    "t": (1e3, "kg"),
    "kg*m^2": (1.0, "kg*m^2"),
    "N": (1.0, "N"),
    "kN": (1e3, "N"),
    "MN": (1e6, "N"),
    "tonf": (9.80665e3, "N"),  # metric tonne-force, the press "tonnage"
    "N*m": (1.0, "N*m"),
    "kN*m": (1e3, "N*m"),
    "J": (1.0, "J"),
    "kJ": (1e3, "J"),
    "W": (1.0, "W"),
    "kW": (1e3, "W"),
    "m/s": (1.0, "m/s"),
    "mm/s": (1e-3, "m/s"),
    "m/s^2": (1.0, "m/s^2"),
    "1": (1.0, "1"),
    "%": (1e-2, "1"),
}


def to_si(text: str | float | int, dimension: str | None = None) -> float:
    """Convert ``"180 mm"`` to ``0.18`` [SI].

    Parameters
    ----------
    text : str or float
        A number and a unit separated by a space. A bare number is accepted only
        when ``dimension`` is ``None`` or ``"1"`` (dimensionless).
    dimension : str, optional
        The SI dimension the value must have (``"m"``, ``"rad/s"``, ...).

    Raises
    ------
    StudyError
        Unknown unit, a unit of the wrong dimension, or a value that is not a
        finite number.
    """
    if isinstance(text, bool):
        raise StudyError(f"expected a quantity, got the boolean {text!r}")
    if isinstance(text, int | float):
        if dimension not in (None, "1"):
            raise StudyError(
                f"{text!r} has no unit; write it with a unit of {dimension}, "
                f"one of {units_of(dimension)}"
            )
        value = float(text)
        unit = "1"
    else:
        value_text, _, unit = str(text).strip().partition(" ")
        unit = unit.strip() or "1"
        try:
            value = float(value_text)
        except ValueError:
            raise StudyError(
                f"{text!r} does not start with a number" + _spacing_hint(str(text), dimension)
            ) from None
        if unit not in UNITS:
            raise StudyError(
                f"unknown unit {unit!r} in {text!r}; known: {sorted(UNITS)}"
                + _unit_hint(value_text, unit, dimension)
            )
    if not math.isfinite(value):
        raise StudyError(f"{text!r} is not a finite number")
    scale, dim = UNITS[unit]
    if dimension is not None and dim != dimension:
        raise StudyError(
            f"{text!r} has dimension {dim}, expected {dimension} (units: {units_of(dimension)})"
        )
    return value * scale


_GLUED = re.compile(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(\S+)\s*")


def _spacing_hint(text: str, dimension: str | None) -> str:
    """``"50mm"`` -> ``'; did you mean "50 mm"?'`` (a number and a known unit, unspaced)."""
    m = _GLUED.fullmatch(text)
    if m is None:
        return ""
    number, unit = m.groups()
    if unit not in UNITS:
        unit = _close_unit(unit, dimension)
    if unit is None or unit == "1":
        return ""
    return f'; did you mean "{number} {unit}"? (a space between the number and the unit)'


def _unit_hint(number: str, unit: str, dimension: str | None) -> str:
    """``"50 MM"`` -> ``'; did you mean "50 mm"?'`` (a known unit of the dimension)."""
    close = _close_unit(unit, dimension)
    return f'; did you mean "{number} {close}"?' if close is not None else ""


def _close_unit(unit: str, dimension: str | None) -> str | None:
    """The known unit (of ``dimension``, if given) that ``unit`` most likely means."""
    pool = [u for u, (_, d) in UNITS.items() if dimension is None or d == dimension]
    same = [u for u in pool if u.lower() == unit.lower()]
    if same:
        return same[0]
    close = difflib.get_close_matches(unit, pool, n=1, cutoff=0.75)
    return close[0] if close else None


def quantity_text(value: float, unit: str, fmt: str = ".6g") -> str:
    """A value in ``unit`` as text: ``"2"`` in unit ``"1"`` (no unit shown), ``"1 %"``,
    ``"50 mm"``."""
    number = format(value, fmt)
    return number if unit == "1" else f"{number} {unit}"


def units_of(dimension: str) -> list[str]:
    """The known units of one SI dimension."""
    return [u for u, (_, d) in UNITS.items() if d == dimension]


def from_si(value: float, unit: str) -> float:
    """Convert an SI value to ``unit`` (for reports)."""
    return value / UNITS[unit][0]
