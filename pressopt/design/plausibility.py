"""Physical plausibility of a press study: values that no mechanical press has.

The study parser (:mod:`pressopt.study`) takes every value the model can compute with; a
study can pass it and still describe no press: a crank radius of 1000 km runs to the end,
with an efficiency of 1e-27 and a main-bearing force of 1.7e21 kN. :data:`PLAUSIBLE` is the
range of each quantity over mechanical presses, from bench presses (a few mm of stroke, a
few kN) to the largest transfer and forging presses (about 1.5 m of stroke, 160 MN), with a
margin of a few times on either side: a value outside is almost surely a wrong unit or a
typing slip. :func:`implausible` names every such value of a study, one line each;
``pressopt`` warns about them, and with ``--strict`` they are a study error (exit 2).

Zero is plausible wherever it means "not modelled" (masses, offset, friction, pin radii).
The ranges are checked at the study's baseline drive and at both ends of every design
variable's bounds (the start lies between them).

=====================  ==================  =============================================
quantity               range               why
=====================  ==================  =============================================
crank radius           1 mm to 2 m         half the stroke: 2 mm to 4 m
rod length             5 mm to 10 m        the connecting rod (and a link drive's links)
offset                 0 to 1 m            ``|e|``, the slide line off the crank pivot
crank speed            1 to 2000 rpm       large forging presses run a few strokes a
                                           minute, high-speed blanking presses 1500
link mass              0 to 100 t          crank, rod (the crankshaft of the largest)
slide mass             0 to 200 t          slide with punch and upper die
link mass per length   0 to 5 t/m          a link drive's uniform bars (a 0.8 m square
                                           steel section)
flywheel inertia       0 to 1e5 kg*m^2     shaft, gears and flywheel
friction coefficient   0 to 0.3            lubricated pins and guides: 0.01 to 0.15
pin radius             0 to 1 m            journal radii (an eccentric shaft's are large)
process force          1 N to 200 MN       the peak of a station's load
contact height         0.01 mm to 1 m      height above BDC of first contact
sheet thickness        0.01 mm to 100 mm   the blank of a blanking load
=====================  ==================  =============================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import StudyError
from ..units import UNITS, quantity_text

__all__ = ["Plausible", "PLAUSIBLE", "implausible", "check"]


@dataclass(frozen=True)
class Plausible:
    """The plausible range of one quantity of a press [SI] and its display unit."""

    lower: float
    upper: float
    unit: str

    def __contains__(self, value: float) -> bool:
        return bool(self.lower <= abs(value) <= self.upper)

    def text(self, value: float) -> str:
        """``value`` [SI] in the display unit: ``"50 mm"``."""
        return quantity_text(
            value / (UNITS[self.unit][0] if self.unit in UNITS else 1.0), self.unit
        )


_RPM = math.pi / 30
#: the plausible range of each quantity of a mechanical press [SI] (table above)
PLAUSIBLE: dict[str, Plausible] = {
    "crank radius": Plausible(1e-3, 2.0, "mm"),
    "rod length": Plausible(5e-3, 10.0, "mm"),
    "offset": Plausible(0.0, 1.0, "mm"),
    "crank speed": Plausible(1 * _RPM, 2000 * _RPM, "rpm"),
    "link mass": Plausible(0.0, 1e5, "kg"),
    "slide mass": Plausible(0.0, 2e5, "kg"),
    "link mass per length": Plausible(0.0, 5e3, "kg/m"),  # a bare number in study files
    "flywheel inertia": Plausible(0.0, 1e5, "kg*m^2"),
    "friction coefficient": Plausible(0.0, 0.3, "1"),
    "pin radius": Plausible(0.0, 1.0, "mm"),
    "process force": Plausible(1.0, 2e8, "kN"),
    "contact height": Plausible(1e-5, 1.0, "mm"),
    "sheet thickness": Plausible(1e-5, 0.1, "mm"),
}

#: the quantity of each drive key (a link drive's positions, x_g ..., are not checked)
_DRIVE = {
    "r": "crank radius",
    "l": "rod length",
    "e": "offset",
    "speed": "crank speed",
    "a": "rod length",
    "b": "rod length",
    "g1": "rod length",
    "g2": "rod length",
    "L": "rod length",
}
_MASSES = {
    "crank": "link mass",
    "rod": "link mass",
    "slide": "slide mass",
    "flywheel": "flywheel inertia",
    "crank_ref_length": "crank radius",
    "rod_ref_length": "rod length",
}
_FRICTION = {
    "main_bearing": "friction coefficient",
    "crank_pin": "friction coefficient",
    "wrist_pin": "friction coefficient",
    "guide": "friction coefficient",
    "main_bearing_radius": "pin radius",
    "crank_pin_radius": "pin radius",
    "wrist_pin_radius": "pin radius",
}


def _values(study) -> list[tuple[str, str, float]]:
    """``(key, quantity, value [SI])`` of every checked value of a study; a key ``"k:
    what"`` names a value derived from ``k`` (a load's peak force)."""
    d = study.drive
    out = [(f"drive.{k}", _DRIVE[k], float(d.value(k))) for k in d.variables if k in _DRIVE]
    if d.kind == "crank_slider":
        m, f = study.masses, study.friction
        out += [
            (f"masses.{k}", q, getattr(m, k))
            for k, q in _MASSES.items()
            if getattr(m, k) is not None
        ]
        out += [(f"friction.{k}", q, getattr(f, k)) for k, q in _FRICTION.items()]
    else:  # a link drive's masses and friction are options of its template
        o = dict(d.options)
        out += [
            ("masses.slide", "slide mass", study.masses.slide),
            ("masses.flywheel", "flywheel inertia", study.masses.flywheel),
        ]
        out += [
            (f"masses.{k}", "link mass per length", o[k])
            for k in ("crank_density", "link_density")
            if k in o
        ]
        mu, radius = o.get("pin_friction") or (0.0, 0.0)
        out += [
            ("friction.pin", "friction coefficient", mu),
            ("friction.pin_radius", "pin radius", radius),
            ("friction.guide", "friction coefficient", o.get("guide_mu", 0.0)),
        ]
    for i, st in enumerate(study.stations):
        if st.load is None:
            continue
        key = f"stations[{i}].load"
        out.append((f"{key}: peak force", "process force", float(np.max(np.abs(st.load.forces)))))
        out.append((f"{key}: contact height", "contact height", float(st.load.contact_height)))
        if getattr(st.load, "thickness", None) is not None:
            out.append((f"{key}.thickness", "sheet thickness", float(st.load.thickness)))
    for v in study.variables:
        if v.name in _DRIVE and not v.fixed:
            out += [
                (f"design.{v.name}.bounds[{j}]", _DRIVE[v.name], x)
                for j, x in enumerate((v.lower, v.upper))
            ]
    return out


def implausible(study) -> list[str]:
    """One line for every value of ``study`` outside :data:`PLAUSIBLE`: the file, the key,
    the value and the plausible range (empty if every value is plausible)."""
    file = str(study.path) if study.path is not None else "<study>"
    out = []
    for key, quantity, value in _values(study):
        p = PLAUSIBLE[quantity]
        if value in p:
            continue
        lo = p.text(p.lower) if p.lower else "0"
        what = f"{key} {p.text(value)} is" if ": " in key else f"{key} = {p.text(value)}:"
        out.append(
            f"{file}: {what} not a plausible {quantity} for a mechanical press "
            f"({lo} to {p.text(p.upper)}; a wrong unit?)"
        )
    return out


def check(study, strict: bool = False) -> list[str]:
    """The implausible values of ``study`` (:func:`implausible`); with ``strict`` they are
    an error: :class:`~pressopt.errors.StudyError` naming the first and counting the rest."""
    found = implausible(study)
    if strict and found:
        more = f"and {len(found) - 1} more implausible values, " if len(found) > 1 else ""
        raise StudyError(f"{found[0]} [{more}--strict]")
    return found
