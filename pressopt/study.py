"""Study files: TOML → :class:`Study` dataclasses → :class:`~pressopt.design.problem.DesignProblem`.

A study file states one press design study in the units people write (``"50 mm"``,
``"250 rpm"``, ``"12 deg"``): the drive, its masses and friction, the stations and
their process loads, the objectives, the constraints, the design variables and the
solver, Pareto and sensitivity settings (schema: ``studies/README.md``). Every key
is checked before any computation, python-control style: an unknown key raises
:class:`~pressopt.errors.StudyError` listing the allowed keys, and every message
names the file, the key path (``design.r.bounds``), the value and what is allowed.

>>> study = load_study("studies/paper.toml")          # doctest: +SKIP
>>> problem = study.problem()                          # doctest: +SKIP
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .design.measures import CRANK_SLIDER_VARIABLES, EXTRA_EXAMPLES, LIMITS, MEASURES
from .design.problem import (
    CONSTRAINTS,
    CRANK_SLIDER_ONLY,
    OBJECTIVES,
    ConstraintSpec,
    DesignProblem,
    DesignSpace,
    Variable,
)
from .errors import ModelError, PressoptError, StudyError
from .model.dynamics import Friction, Masses
from .model.loads import BlankingLoad, DrawingLoad, ProcessLoad, TabulatedLoad
from .model.mechanism.crank_slider import CrankSlider
from .model.press import Press, Station
from .units import UNITS, quantity_text, to_si, units_of

if TYPE_CHECKING:
    from .model.linkage_press import LinkagePress

__all__ = [
    "Study",
    "Drive",
    "DesignVariable",
    "SolverSettings",
    "ParetoSettings",
    "SensitivitySettings",
    "ReferenceFigure",
    "ValidationSettings",
    "load_study",
    "parse_study",
    "DRIVE_VARIABLES",
]

#: study-file name of each design variable → field of Press (views of
#: :data:`pressopt.design.measures.CRANK_SLIDER_VARIABLES`)
DRIVE_VARIABLES = {v.key: v.name for v in CRANK_SLIDER_VARIABLES.values()}
#: SI dimension and display unit of each drive key
DRIVE_UNITS = {v.key: (v.unit, v.display) for v in CRANK_SLIDER_VARIABLES.values()}
#: drive kinds: the closed-form crank–slider, or a linkage template (pressopt.model.mechanism)
DRIVE_KINDS = ("crank_slider", "knuckle_joint", "six_bar")
#: unit of a template variable -> its SI dimension
_TEMPLATE_DIMS = {"mm": "m", "deg": "rad"}


def _templates() -> dict:
    """The linkage templates (:data:`pressopt.model.mechanism.templates.TEMPLATES`), imported
    when a study names a link drive: a crank–slider study does without them."""
    from .model.mechanism.templates import TEMPLATES

    return TEMPLATES


def drive_variables(kind: str) -> dict[str, tuple[str, str, str]]:
    """Design variables of a drive kind: study-file name -> (model field, SI dimension,
    display unit). The crank–slider's are ``r, l, e, speed, phi``; a linkage template's
    are its own (link lengths, ground points, angles) and ``speed, phi``."""
    if kind == "crank_slider":
        return {k: (f, *DRIVE_UNITS[k]) for k, f in DRIVE_VARIABLES.items()}
    cls = _templates()[kind]
    out = {v.name: (v.name, _TEMPLATE_DIMS[v.unit], v.unit) for v in cls.VARIABLES}
    shared = (CRANK_SLIDER_VARIABLES["omega"], CRANK_SLIDER_VARIABLES["phi"])
    return out | {v.key: (v.name, v.unit, v.display) for v in shared}


PARETO_METHODS = ("weighted_sum", "epsilon")
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")

# keys of the constraint tables beside `bound` and `enabled`, per kind, with dimensions; a
# valid bound of each kind (for messages; the limits of studies/paper.toml): views of
# pressopt.design.measures.LIMITS
_CONSTRAINT_EXTRA: dict[str, dict[str, str]] = {
    k: dict(lim.extra) for k, lim in LIMITS.items() if lim.extra
}
_CONSTRAINT_EXAMPLES: dict[str, str] = {k: lim.example for k, lim in LIMITS.items()}
_EXTRA_EXAMPLES = EXTRA_EXAMPLES


# ----- the dataclasses --------------------------------------------------------------
@dataclass(frozen=True)
class Drive:
    """The base drive [SI]: an offset crank–slider (``r, l, e``) or a linkage template
    (``params``: every variable of the template; ``options``: its masses and friction)."""

    kind: str
    r: float | None
    l: float | None
    e: float | None
    omega: float
    phi: float
    params: tuple[tuple[str, float], ...] = ()
    options: tuple[tuple[str, Any], ...] = ()

    @property
    def variables(self) -> dict[str, tuple[str, str, str]]:
        """The drive kind's design variables: study-file name -> (model field, SI unit,
        display unit)."""
        return drive_variables(self.kind)

    def value(self, name: str) -> float:
        """The base value [SI] of a study-file design variable (``"speed"``, ``"r"``, ...)."""
        fieldname = self.variables[name][0]
        if fieldname in ("omega", "phi") or self.kind == "crank_slider":
            return getattr(self, fieldname)
        return dict(self.params)[fieldname]

    def template(self):
        """The linkage template of a link drive (its own variables at the base values)."""
        from .model.mechanism.templates import template

        return template(self.kind, **dict(self.params), **dict(self.options))


@dataclass(frozen=True)
class DesignVariable:
    """One design variable of the study [SI]: its bounds, start and fixed flag."""

    name: str  # study-file name (r, l, e, speed, phi; or a linkage template's)
    lower: float
    upper: float
    start: float
    fixed: bool = False
    scale: float | None = None
    kind: str = "crank_slider"  # the drive kind it belongs to

    @property
    def field(self) -> str:
        """The design field of the press model it sets."""
        return drive_variables(self.kind)[self.name][0]

    @property
    def unit(self) -> str:
        """The variable's display unit (``mm``, ``rpm``, ``deg``, ...)."""
        return drive_variables(self.kind)[self.name][2]


@dataclass(frozen=True)
class SolverSettings:
    """The ``[solver]`` table: the QP back end, the KKT tolerance and the iteration limit
    of the SCP solver."""

    backend: str = "clarabel"
    tol: float = 1e-8
    max_iter: int = 200


@dataclass(frozen=True)
class ParetoSettings:
    """The ``[pareto]`` table: whether a front is traced, by which method, with how many
    points, over which objectives."""

    enabled: bool = True
    method: str = "weighted_sum"
    points: int = 12
    objectives: tuple[str, ...] = OBJECTIVES


@dataclass(frozen=True)
class SensitivitySettings:
    """The ``[sensitivity]`` table: which multipliers, parameter sensitivities and
    screenings are computed after the optimum, and how far each limit is moved."""

    enabled: bool = True
    constraints: bool = True  # multipliers of the constraints and active variable bounds
    relax: float = 0.1  # relative move of each limit for the prediction and the re-solve
    verify: bool = True  # re-solve with each limit (parameter) moved
    parameters: tuple[str, ...] | None = None  # None: pressopt.analysis.sensitivity's defaults
    elasticities: bool = True
    screening: int = 0  # Morris trajectories (0: off)
    seed: int = 1


@dataclass(frozen=True)
class ExploreSettings:
    """``[explore]``: the price curves of ``pressopt explore`` (pressopt.analysis.explore)."""

    active: bool = True  # every limit active at the optimum
    limits: tuple = ()  # pressopt.analysis.explore.LimitRange: more limits, or ranges of the active
    points: int = 21  # points of each curve, the optimum included
    check_every: int = 5  # cold re-solves from several starts at every k-th point (0: none)
    #: feasibility maps of pairs of variables (pressopt.analysis.feasibility.MapRange)
    maps: tuple = ()
    map_mode: str = "projection"  # or "slice" (the others at the optimum, not re-optimised)


@dataclass(frozen=True)
class ReferenceFigure:
    """A figure a source reports, to be shown beside the computed one."""

    quantity: str
    metric: str
    design: str  # "baseline" or "optimum"
    value: float  # in `unit`
    unit: str
    note: str = ""


@dataclass(frozen=True)
class ValidationSettings:
    """A bench recording to compare the baseline with (``[validation]``, pressopt.validation)."""

    recording: Path | None = None  # resolved against the study file's folder; None: given
    # on the command line (pressopt validate STUDY RECORDING)
    counts_per_rev: float | None = None
    knots_per_rev: int | str = "auto"
    calibrate: bool = True
    motor_constant: float | None = None  # crank torque per motor current [N*m/A]; None: fitted
    optional: bool = False  # a recording that cannot be used is a warning, not a study error
    retime_gaps: bool = False  # lost samples without a time column: re-timed, not refused


@dataclass(frozen=True)
class ServoSettings:
    """The ``[servo]`` table: the drive turned by a servo motor through a gear, and its
    motion profile optimisation (:mod:`pressopt.app.servo_run`)."""

    motor: Any  # pressopt.model.servo.ServoMotor
    strokes_per_minute: float | None = None  # None: the drive's speed
    objective: str = "peak_torque"
    knots: int = 31
    basis: bool = True
    form: str = "square"
    limits: tuple[str, ...] = ("peak_torque", "rms_torque", "max_speed", "envelope")
    min_speed: float | None = None
    feed_height: float | None = None
    dwell_distance: float | None = None
    cam_step: float = 1e-3
    codesign: bool = False
    max_iter: int = 60
    mode: str = "rotary"  # or "pendulum": the crank swings to and fro through BDC
    pendulum_stroke: float | None = None  # pendulum: slide height above BDC at the reversals
    # a front of strokes per minute against the least RMS motor torque: (lo, hi, points)
    front: tuple[float, float, int] | None = None


@dataclass
class Study:
    """A validated study: everything needed to build and solve its problem (SI inside)."""

    name: str
    path: Path | None
    hash: str
    text: str
    description: str
    drive: Drive
    masses: Masses
    friction: Friction
    stations: tuple[Station, ...]
    weights: dict[str, float]
    window: tuple[float, float]
    normalisation: dict[str, float] | None
    constraints: tuple[ConstraintSpec, ...]
    variables: tuple[DesignVariable, ...]
    solver: SolverSettings = field(default_factory=SolverSettings)
    pareto: ParetoSettings = field(default_factory=ParetoSettings)
    sensitivity: SensitivitySettings = field(default_factory=SensitivitySettings)
    output: Path | None = None
    reference: tuple[ReferenceFigure, ...] = ()
    source_figures: bool = False  # the report shows the source study's figures (MODEL.md)
    validation: ValidationSettings | None = None  # a bench recording for the report
    explore: ExploreSettings = field(default_factory=ExploreSettings)
    servo: ServoSettings | None = None  # a servo drive's profile optimisation

    def press(self) -> Press | LinkagePress:
        """The baseline press (a :class:`~pressopt.model.linkage_press.LinkagePress` for a link
        drive)."""
        d = self.drive
        if d.kind != "crank_slider":
            from .model.linkage_press import LinkagePress

            return LinkagePress(
                d.template(),
                omega=d.omega,
                phi=d.phi,
                stations=self.stations,
                flywheel=self.masses.flywheel,
            )
        return Press(
            r=d.r,
            l=d.l,
            e=d.e,
            omega=d.omega,
            phi=d.phi,
            stations=self.stations,
            masses=self.masses,
            friction=self.friction,
        )

    def space(self) -> DesignSpace:
        """The study's design space: its free variables in the drive's order (a link drive's
        others listed too, fixed at the drive's values)."""
        order = {n: i for i, n in enumerate(self.drive.variables)}
        vs = sorted(self.variables, key=lambda v: order[v.name])
        link = self.drive.kind != "crank_slider"
        if link:  # a link drive's other variables are listed too, fixed at the drive's values
            given = {v.name: v for v in vs}
            vs = []
            for name in self.drive.variables:
                x = self.drive.value(name)
                vs.append(
                    given.get(name) or DesignVariable(name, x, x, x, True, None, self.drive.kind)
                )
        return DesignSpace(
            [
                Variable(
                    v.field,
                    v.lower,
                    v.upper,
                    fixed=v.fixed,
                    scale=v.scale,
                    display_unit=v.unit if link else None,
                )
                for v in vs
            ]
        )

    def problem(self) -> DesignProblem:
        """The study's :class:`~pressopt.design.problem.DesignProblem` (base = the drive)."""
        return DesignProblem(
            self.press(),
            self.space(),
            weights=dict(self.weights),
            constraints=self.constraints,
            window=self.window,
            normalisation=None if self.normalisation is None else dict(self.normalisation),
        )

    def start(self) -> np.ndarray:
        """The optimiser's start vector [SI] (free variables, in the space's order)."""
        by_field = {v.field: v for v in self.variables}
        return np.array([by_field[n].start for n in self.space().names])

    def output_dir(self, override: str | Path | None = None) -> Path:
        """The output folder: ``override`` (``-o``), else the study's ``[output] folder``,
        else ``reports/<study name>``."""
        if override is not None:
            return Path(override)
        return self.output if self.output is not None else Path("reports") / self.name


# ----- strict tables ------------------------------------------------------------------
class _Table:
    """A TOML table whose keys are taken one by one; ``done()`` rejects the rest."""

    def __init__(self, data: Any, path: str, file: str):
        self.file, self.path = file, path
        if not isinstance(data, dict):
            self.fail(data, f"must be a table ({{ key = value, ... }}), got a {_kind(data)}")
        self.data = data
        self.allowed: list[str] = []

    def key(self, k: str) -> str:
        return f"{self.path}.{k}" if self.path else k

    def fail(self, value: Any, what: str, key: str | None = None) -> None:
        where = self.key(key) if key is not None else (self.path or "(top level)")
        raise StudyError(f"{self.file}: {where} = {_show(value)}: {what}")

    def has(self, k: str) -> bool:
        return k in self.data

    def get(self, k: str, conv, default: Any = ..., **kw) -> Any:
        self.allowed.append(k)
        if k not in self.data:
            if default is ...:
                raise StudyError(
                    f"{self.file}: {self.key(k)} is missing (required)"
                    + (f"; {kw['hint']}" if "hint" in kw else "")
                )
            return default
        value = self.data[k]
        try:
            return conv(value)
        except (_Bad, ModelError) as exc:
            self.fail(value, str(exc), k)

    def table(self, k: str, required: bool = False) -> _Table:
        self.allowed.append(k)
        if k not in self.data:
            if required:
                raise StudyError(f"{self.file}: table [{self.key(k)}] is missing (required)")
            return _Table({}, self.key(k), self.file)
        return _Table(self.data[k], self.key(k), self.file)

    def done(self) -> None:
        extra = [k for k in self.data if k not in self.allowed]
        if extra:
            k = extra[0]
            where = f"[{self.path}]" if self.path else "the top level"
            raise StudyError(
                f"{self.file}: unknown key {self.key(k)!r} in {where}; allowed keys: "
                f"{sorted(set(self.allowed))}"
            )


class _Bad(Exception):
    """A converter's complaint; the table adds the file, key and value."""


def _kind(v: Any) -> str:
    return {
        bool: "boolean",
        int: "integer",
        float: "number",
        str: "string",
        list: "list",
        dict: "table",
    }.get(type(v), type(v).__name__)


def _show(v: Any) -> str:
    """A value as messages show it, on one line (control characters escaped)."""
    if isinstance(v, dict):
        return "{...}"
    text = repr(v) if not isinstance(v, str) else json.dumps(v, ensure_ascii=False)
    text = _one_line(text)
    return text if len(text) <= 80 else text[:77] + "..."


# converters ------------------------------------------------------------------------
def _quantity(
    dim: str,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    unit: str | None = None,
    example: str | None = None,
):
    """A quantity of SI dimension ``dim`` (with a unit unless dimensionless), in a range;
    ``example`` (a TOML value valid for the key) is shown in the messages."""
    example = example or _example(dim)

    def conv(v):
        if isinstance(v, bool) or not isinstance(v, str | int | float):
            raise _Bad(f"must be a quantity such as {example}, got a {_kind(v)}")
        if dim != "1" and not isinstance(v, str):
            raise _Bad(
                f"needs a unit: write it as a string such as {example} "
                f"(units of {dim}: {units_of(dim)})"
            )
        try:
            x = to_si(v, dim)
        except StudyError as exc:
            raise _Bad(str(exc)) from None
        _magnitude(x, dim)
        _range(x, lo, hi, lo_open, unit or _display(dim))
        return x

    return conv


#: the largest and smallest non-zero size of a number in a study file [SI]: far beyond any
#: press (pressopt.design.plausibility), and far inside floating point, so that products and
#: powers of a few of them stay finite (1e308)
MAGNITUDE = (1e-30, 1e30)


def _magnitude(x: float, dim: str) -> None:
    if x != 0 and not MAGNITUDE[0] <= abs(x) <= MAGNITUDE[1]:
        unit = "" if dim == "1" else f" {dim}"
        raise _Bad(
            f"its size must be 0 or from {MAGNITUDE[0]:g}{unit} to "
            f"{MAGNITUDE[1]:g}{unit} (in SI units)"
        )


def _display(dim: str) -> str:
    return {
        "m": "mm",
        "rad": "deg",
        "rad/s": "rpm",
        "N": "N",
        "N*m": "N*m",
        "kg": "kg",
        "kg*m^2": "kg*m^2",
        "m/s": "m/s",
        "1": "1",
    }.get(dim, dim)


def _example(dim: str) -> str:
    return {
        "m": '"50 mm"',
        "rad": '"12 deg"',
        "rad/s": '"250 rpm"',
        "N": '"12 kN"',
        "N*m": '"800 N*m"',
        "kg": '"2.5 kg"',
        "kg*m^2": '"0.35 kg*m^2"',
        "m/s": '"0.5 m/s"',
        "1": '0.5 or "1 %"',
    }.get(dim, f'"1 {dim}"')


def _text(x: float, unit: str) -> str:
    """An SI value as a study-file quantity in ``unit``, without quotes: ``50 mm``, ``2``."""
    return quantity_text(x / (UNITS[unit][0] if unit in UNITS else 1.0), unit)


def _q(x: float, unit: str) -> str:
    """An SI value as a TOML value of a study file: ``"50 mm"``; a bare number in unit 1."""
    return _text(x, unit) if unit == "1" else f'"{_text(x, unit)}"'


def _range(x: float, lo, hi, lo_open: bool, unit: str) -> None:
    if lo is not None and (x < lo or (lo_open and x == lo)):
        op = ">" if lo_open else ">="
        raise _Bad(f"must be {op} {_text(lo, unit)}")
    if hi is not None and x > hi:
        raise _Bad(f"must be <= {_text(hi, unit)}")


def _number(lo=None, hi=None, lo_open=False, integer=False):
    def conv(v):
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise _Bad(f"must be {'an integer' if integer else 'a number'}, got a {_kind(v)}")
        if integer and not isinstance(v, int):
            raise _Bad("must be an integer")
        if not math.isfinite(v):
            raise _Bad("must be a finite number")
        _magnitude(float(v), "1")
        _range(float(v), lo, hi, lo_open, "1")
        return int(v) if integer else float(v)

    return conv


def _boolean(v):
    if not isinstance(v, bool):
        raise _Bad(f"must be true or false, got a {_kind(v)}")
    return v


def _string(choices=None, pattern=None, what=""):
    def conv(v):
        if not isinstance(v, str):
            raise _Bad(f"must be a string, got a {_kind(v)}")
        if choices is not None and v not in choices:
            raise _Bad(f"allowed: {list(choices)}")
        if pattern is not None and not pattern.match(v):
            raise _Bad(what)
        return v

    return conv


def _pair(dim: str, example: str):
    """Two quantities ``[lower, upper]``; ``example`` a valid pair for the key."""
    q = _quantity(dim, example=example.strip("[]").partition(", ")[0])

    def conv(v):
        if not (isinstance(v, list) and len(v) == 2):
            raise _Bad(f"must be a list of two quantities [lower, upper] such as {example}")
        return q(v[0]), q(v[1])

    return conv


def _quantities(dim: str, example: str, lo=None):
    """A list of at least two quantities; ``example`` a valid list for the key."""
    q = _quantity(dim, lo=lo, example=example.strip("[]").partition(", ")[0])

    def conv(v):
        if not isinstance(v, list) or len(v) < 2:
            raise _Bad(f"must be a list of at least two quantities such as {example}")
        return [q(x) for x in v]

    return conv


# ----- parsing --------------------------------------------------------------------------
def load_study(path: str | Path) -> Study:
    """Read and validate a study file (raises :class:`StudyError` on any mistake)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise StudyError(f"{path}: no such study file") from None
    except IsADirectoryError:
        raise StudyError(f"{path}: is a directory, not a study file") from None
    except OSError as exc:
        raise StudyError(f"{path}: cannot read the study file ({exc.strerror})") from None
    return parse_study(raw, path)


def parse_study(raw: bytes | str, path: str | Path | None = None) -> Study:
    """Validate the bytes (or text) of a study file; ``path`` names it in messages.

    Raises
    ------
    StudyError
        For any mistake, with a one-line message (control characters of the file's
        strings, such as a newline in a station name, are shown escaped).
    """
    try:
        return _parse(raw, path)
    except StudyError as exc:
        msg = str(exc)
        if msg.splitlines() == [msg]:
            raise
        raise StudyError(_one_line(msg)) from None


def _one_line(text: str) -> str:
    return "".join(c if c.isprintable() or c == " " else repr(c)[1:-1] for c in text)


def _parse(raw: bytes | str, path: str | Path | None) -> Study:
    raw_bytes = raw.encode() if isinstance(raw, str) else raw
    file = str(path) if path is not None else "<study>"
    try:
        text = raw_bytes.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise StudyError(f"{file}: not UTF-8 text ({exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{file}: not valid TOML: {exc}") from None
    digest = hashlib.sha256(raw_bytes).hexdigest()
    top = _Table(data, "", file)
    stem = Path(path).stem if path is not None else "study"
    name = top.get(
        "name",
        _string(
            pattern=NAME_PATTERN,
            what="use letters, digits, '_', '-' or '.' (it names the output folder)",
        ),
        default=None,
    )
    if name is None:
        if not NAME_PATTERN.match(stem):
            top.fail(stem, "the file name cannot name the output folder: give `name`", "name")
        name = stem
    description = top.get("description", _string(), default="")

    drive = _drive(top.table("drive", required=True))
    if drive.kind == "crank_slider":
        masses = _masses(top.table("masses"))
        friction = _friction(top.table("friction"))
    else:  # a link drive's masses and friction are options of its template
        masses, mass_opts = _link_masses(top.table("masses"))
        friction, fric_opts = Friction(), _link_friction(top.table("friction"))
        try:
            drive = replace(drive, options=tuple((mass_opts | fric_opts).items()))
            drive.template()
        except PressoptError as exc:
            raise StudyError(f"{file}: drive: {exc}") from None
    stations = _stations(top, file)
    weights, window, normalisation = _objectives(top.table("objectives"))
    constraints = _constraints(top.table("constraints"))
    variables = _design(top.table("design", required=True), drive, file)
    solver = _solver(top.table("solver"))
    pareto = _pareto(top.table("pareto"), weights)
    sens = _sensitivity(top.table("sensitivity"))
    out = top.table("output")
    folder = out.get("folder", _string(), default=None)
    out.done()
    reference = _reference(top, file)
    rep = top.table("report")
    source_figures = rep.get("source_figures", _boolean, default=False)
    rep.done()
    validation = _validation(top.table("validation"), path, drive.kind)
    explore = _explore(top.table("explore"))
    servo = _servo(top.table("servo"), file) if top.has("servo") else None
    top.done()

    study = Study(
        name=name,
        path=Path(path) if path is not None else None,
        hash=digest,
        text=text,
        description=description,
        drive=drive,
        masses=masses,
        friction=friction,
        stations=stations,
        weights=weights,
        window=window,
        normalisation=normalisation,
        constraints=constraints,
        variables=variables,
        solver=solver,
        pareto=pareto,
        sensitivity=sens,
        output=Path(folder) if folder else None,
        reference=reference,
        source_figures=source_figures,
        validation=validation,
        explore=explore,
        servo=servo,
    )
    _check_whole(study, file)
    return study


def _servo(t: _Table, file: str) -> ServoSettings:
    """The ``[servo]`` table (motor, gear, profile, limits; MODEL.md "Servo drive")."""
    from .design.servo_problem import SERVO_LIMITS, SERVO_OBJECTIVES
    from .model.servo import PROFILE_FORMS, ServoMotor

    def names(v):
        if not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
            raise _Bad(f"must be a list of limit names from {list(SERVO_LIMITS)}")
        bad = [x for x in v if x not in SERVO_LIMITS]
        if bad:
            raise _Bad(f"unknown limit {bad[0]!r}; allowed: {list(SERVO_LIMITS)}")
        return tuple(v)

    env = t.table("envelope")
    speeds = env.get("speed", _quantities("rad/s", '["0 rpm", "2000 rpm"]', lo=0.0), default=None)
    torques = env.get("torque", _quantities("N*m", '["40 N*m", "20 N*m"]', lo=0.0), default=None)
    env.done()
    if (speeds is None) != (torques is None):
        raise StudyError(
            f"{file}: servo.envelope needs both speed and torque (two lists of equal length)"
        )
    inf = math.inf
    kw = dict(
        ratio=t.get(
            "ratio",
            _number(lo=0.0, lo_open=True),
            hint="the gear ratio, motor turns per crank turn, e.g. 8.0",
        ),
        rotor_inertia=t.get("rotor_inertia", _quantity("kg*m^2", lo=0.0), default=0.0),
        shaft_inertia=t.get("shaft_inertia", _quantity("kg*m^2", lo=0.0), default=0.0),
        efficiency=t.get("efficiency", _number(lo=0.0, hi=1.0, lo_open=True), default=1.0),
        regen_efficiency=t.get(
            "regen_efficiency", _number(lo=0.0, hi=1.0, lo_open=True), default=None
        ),
        peak_torque=t.get("peak_torque", _quantity("N*m", lo=0.0, lo_open=True), default=inf),
        rms_torque=t.get("rms_torque", _quantity("N*m", lo=0.0, lo_open=True), default=inf),
        max_speed=t.get("max_speed", _quantity("rad/s", lo=0.0, lo_open=True), default=inf),
        name=t.get("motor", _string(), default="motor"),
    )
    if speeds is not None:
        kw["envelope"] = (speeds, torques)
    try:
        motor = ServoMotor(**kw)
    except ModelError as exc:
        raise StudyError(f"{file}: servo: {exc}") from None
    spm = t.get("strokes_per_minute", _number(lo=0.0, lo_open=True), default=None)
    mode = t.get("mode", _string(("rotary", "pendulum")), default="rotary")
    pendulum = mode == "pendulum"
    stroke = t.get(
        "pendulum_stroke",
        _quantity("m", lo=0.0, lo_open=True, example='"40 mm"'),
        default=None,
        hint='the slide height above BDC at both reversals of the swing, e.g. "40 mm"',
    )
    if pendulum and stroke is None:
        raise StudyError(
            f"{file}: servo.pendulum_stroke is needed in pendulum mode: the slide height "
            'above BDC at both reversals of the swing, e.g. pendulum_stroke = "40 mm"'
        )
    if not pendulum and stroke is not None:
        raise StudyError(
            f'{file}: servo.pendulum_stroke applies to mode = "pendulum" only '
            '(the mode is "rotary")'
        )
    basis = t.get("basis", _boolean, default=not pendulum)
    if pendulum and basis:
        raise StudyError(
            f"{file}: servo.basis: the feedforward shape is a rotary profile's; set "
            "basis = false in pendulum mode"
        )
    codesign = t.get("codesign", _boolean, default=False)
    if pendulum and codesign:
        raise StudyError(
            f"{file}: servo.codesign: co-design of the linkage is supported in rotary mode "
            "only; set codesign = false in pendulum mode"
        )
    front = None
    ft = t.table("front")
    if ft.data:
        spm_range = ft.get(
            "strokes_per_minute",
            _front_range,
            hint="the range of the front, e.g. strokes_per_minute = [150, 350]",
        )
        points = ft.get("points", _number(lo=2, hi=50, integer=True), default=6)
        front = (spm_range[0], spm_range[1], points)
    ft.done()
    out = ServoSettings(
        motor=motor,
        strokes_per_minute=spm,
        objective=t.get("objective", _string(tuple(SERVO_OBJECTIVES)), default="peak_torque"),
        knots=t.get("knots", _number(lo=3, hi=200, integer=True), default=31),
        basis=basis,
        form=t.get("form", _string(PROFILE_FORMS), default="square"),
        limits=t.get("limits", names, default=tuple(SERVO_LIMITS)),
        min_speed=t.get("min_speed", _quantity("rad/s", lo=0.0, lo_open=True), default=None),
        feed_height=t.get("feed_height", _quantity("m", lo=0.0, lo_open=True), default=None),
        dwell_distance=t.get("dwell_distance", _quantity("m", lo=0.0, lo_open=True), default=None),
        cam_step=t.get("cam_step", _quantity("s", lo=0.0, lo_open=True), default=1e-3),
        codesign=codesign,
        max_iter=t.get("max_iter", _number(lo=1, integer=True), default=60),
        mode=mode,
        pendulum_stroke=stroke,
        front=front,
    )
    t.done()
    return out


def _front_range(v) -> tuple[float, float]:
    """``[lo, hi]`` strokes per minute of a servo front, 0 < lo < hi."""
    ok = (
        isinstance(v, list)
        and len(v) == 2
        and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
    )
    if not ok or not (math.isfinite(v[0]) and math.isfinite(v[1]) and 0 < v[0] < v[1]):
        raise _Bad("must be two numbers of strokes per minute, 0 < low < high, e.g. [150, 350]")
    return float(v[0]), float(v[1])


def _drive(t: _Table) -> Drive:
    kind = t.get("kind", _string(DRIVE_KINDS), default="crank_slider")
    if kind != "crank_slider":
        return _link_drive(t, kind)
    r = t.get("r", _quantity("m", lo=0.0, lo_open=True))
    l_ = t.get("l", _quantity("m", lo=0.0, lo_open=True, example='"200 mm"'))
    e = t.get("e", _quantity("m", example='"6 mm"'), default=0.0)
    omega = t.get("speed", _quantity("rad/s", lo=0.0, lo_open=True, unit="rpm"))
    phi = t.get(
        "phi", _quantity("rad", lo=-math.pi, hi=math.pi, unit="deg", example='"0 deg"'), default=0.0
    )
    t.done()
    if not l_ > r + abs(e):
        t.fail(
            t.data["l"],
            f"the drive cannot assemble: needs l > r + |e| = {(r + abs(e)) * 1e3:.6g} mm",
            "l",
        )
    return Drive(kind, r, l_, e, omega, phi)


def _link_drive(t: _Table, kind: str) -> Drive:
    """A linkage template's variables (defaults: the template's), speed and phase."""
    params = []
    for v in _templates()[kind].VARIABLES:
        dim = _TEMPLATE_DIMS[v.unit]
        params.append(
            (
                v.name,
                t.get(
                    v.name,
                    _quantity(
                        dim, lo=v.lower, hi=v.upper, unit=v.unit, example=_q(v.value, v.unit)
                    ),
                    default=v.value,
                ),
            )
        )
    omega = t.get("speed", _quantity("rad/s", lo=0.0, lo_open=True, unit="rpm", example='"60 rpm"'))
    phi = t.get(
        "phi", _quantity("rad", lo=-math.pi, hi=math.pi, unit="deg", example='"0 deg"'), default=0.0
    )
    t.done()
    drive = Drive(kind, None, None, None, omega, phi, tuple(params))
    try:
        drive.template().mechanism.dead_centres()
    except PressoptError as exc:
        raise StudyError(f"{t.file}: [drive] ({kind}): {exc}") from None
    return drive


def _link_masses(t: _Table) -> tuple[Masses, dict]:
    """Masses of a link drive: the slide, the flywheel, and the links' mass per length."""
    slide = t.get("slide", _quantity("kg", lo=0.0), default=50.0)
    flywheel = t.get("flywheel", _quantity("kg*m^2", lo=0.0), default=0.0)
    opts = {"slide_mass": slide}
    for k in ("crank_density", "link_density"):
        v = t.get(k, _number(lo=0.0), default=None)
        if v is not None:
            opts[k] = v
    t.done()
    return Masses(slide=slide, flywheel=flywheel), opts


def _link_friction(t: _Table) -> dict:
    """Friction of a link drive: one coefficient and pin radius for every pin, the guide."""
    mu = t.get("pin", _number(lo=0.0, hi=1.0), default=0.0)
    radius = t.get("pin_radius", _quantity("m", lo=0.0, example='"20 mm"'), default=0.0)
    guide = t.get("guide", _number(lo=0.0, hi=1.0), default=0.0)
    t.done()
    return {"pin_friction": (mu, radius), "guide_mu": guide}


def _masses(t: _Table) -> Masses:
    kw = {}
    for k in ("crank", "rod", "slide"):
        kw[k] = t.get(k, _quantity("kg", lo=0.0), default=0.0)
    kw["flywheel"] = t.get("flywheel", _quantity("kg*m^2", lo=0.0), default=0.0)
    for k in ("crank_ref_length", "rod_ref_length"):
        kw[k] = t.get(k, _quantity("m", lo=0.0, lo_open=True), default=None)
    for k in ("crank_exponent", "rod_exponent"):
        kw[k] = t.get(k, _number(lo=0.0, hi=4.0), default=1.0)
    for k in ("crank_com", "rod_com"):
        kw[k] = t.get(k, _number(lo=0.0, hi=1.5), default=0.5)
    kw["crank_gyration"] = t.get(
        "crank_gyration", _number(lo=0.0, hi=1.5), default=1.0 / math.sqrt(3.0)
    )
    kw["rod_gyration"] = t.get(
        "rod_gyration", _number(lo=0.0, hi=1.5), default=1.0 / math.sqrt(12.0)
    )
    t.done()
    return Masses(**kw)


def _friction(t: _Table) -> Friction:
    kw = {}
    for k in ("main_bearing", "crank_pin", "wrist_pin", "guide"):
        kw[k] = t.get(k, _number(lo=0.0, hi=1.0), default=0.0)
    for k in ("main_bearing_radius", "crank_pin_radius", "wrist_pin_radius"):
        kw[k] = t.get(k, _quantity("m", lo=0.0, example='"20 mm"'), default=0.0)
    t.done()
    return Friction(**kw)


def _stations(top: _Table, file: str) -> tuple[Station, ...]:
    top.allowed.append("stations")
    raw = top.data.get("stations", [])
    if not isinstance(raw, list) or not all(isinstance(s, dict) for s in raw):
        top.fail(raw, "must be an array of tables ([[stations]] ...)", "stations")
    if not raw:
        return (Station(None, 0, "idle"),)
    out, seen = [], {}
    for i, s in enumerate(raw):
        t = _Table(s, f"stations[{i}]", file)
        name = t.get("name", _string(), default=f"station {i}")
        index = t.get("index", _number(lo=0, hi=100, integer=True), default=i)
        if index in seen:
            t.fail(
                index,
                f"stations {seen[index]} and {i} have the same phase index; each "
                "station needs its own",
                "index",
            )
        seen[index] = i
        load = None
        if t.has("load"):
            t.allowed.append("load")
            load = _load(_Table(t.data["load"], t.key("load"), file), name)
        t.done()
        out.append(Station(load, index, name))
    return tuple(out)


#: a valid value of each load key (for messages): a 1.5 mm sheet, first contact 4 mm above BDC
_LOAD_EXAMPLES = {
    "peak_force": '"12 kN"',
    "force": '"2.5 kN"',
    "thickness": '"1.5 mm"',
    "contact_height": '"4 mm"',
    "depth": '"12 mm"',
}
_LOAD_KEYS = {
    "blanking": {
        "peak_force": ("N", True),
        "thickness": ("m", True),
        "contact_height": ("m", True),
        "peak_at": ("1", False),
        "breakthrough": ("1", False),
        "reverse": ("1", False),
    },
    "drawing": {
        "force": ("N", True),
        "depth": ("m", True),
        "ramp": ("1", False),
        "rise": ("1", False),
    },
}


def _load(t: _Table, name: str) -> ProcessLoad:
    kind = t.get(
        "kind",
        _string(("blanking", "drawing", "table")),
        hint="one of 'blanking', 'drawing', 'table'",
    )
    try:
        if kind == "table":
            h = t.get("heights", _quantities("m", '["0 mm", "2 mm", "4 mm"]', lo=0.0))
            f = t.get("forces", _quantities("N", '["5 kN", "3 kN", "0 kN"]'))
            t.done()
            if len(h) != len(f):
                t.fail(t.data["forces"], f"needs as many forces as heights ({len(h)})", "forces")
            return TabulatedLoad(h, f, name=name)
        kw = {}
        for k, (dim, required) in _LOAD_KEYS[kind].items():
            conv = (
                _quantity(dim, lo=0.0, lo_open=True, example=_LOAD_EXAMPLES.get(k))
                if dim != "1"
                else _number()
            )
            v = t.get(k, conv, default=... if required else None)
            if v is not None:
                kw[k] = v
        t.done()
        cls = BlankingLoad if kind == "blanking" else DrawingLoad
        return cls(**kw, name=name)
    except ModelError as exc:
        t.fail(t.data, f"not a valid {kind} load: {exc}")
    raise AssertionError  # pragma: no cover


def _objectives(t: _Table):
    def weights_conv(v):
        if not isinstance(v, dict):
            raise _Bad("must be a table { delta_a = 1, delta_v = 1, p_loss = 1 }")
        wt = _Table(v, t.key("weights"), t.file)
        out = {k: wt.get(k, _number(lo=0.0), default=0.0) for k in OBJECTIVES}
        wt.done()
        if not any(out.values()):
            raise _Bad(f"at least one weight must be > 0 (objectives: {list(OBJECTIVES)})")
        return out

    weights = t.get("weights", weights_conv, default=dict.fromkeys(OBJECTIVES, 1.0))
    window = t.get(
        "window",
        _pair("rad", '["60 deg", "120 deg"]'),
        default=(math.radians(60), math.radians(120)),
    )
    if not 0 <= window[0] < window[1] <= 2 * math.pi:
        t.fail(t.data["window"], "needs 0 deg <= start < end (a part of the down-stroke)", "window")

    def norm_conv(v):
        if v == "baseline":
            return None
        if not isinstance(v, dict):
            raise _Bad(
                'must be "baseline" or a table { delta_a = "40 m/s^2", delta_v = '
                '0.3, p_loss = "80 J" }'
            )
        nt = _Table(v, t.key("normalisation"), t.file)
        dims = {"delta_a": "m/s^2", "delta_v": "1", "p_loss": "J"}
        out = {k: nt.get(k, _quantity(d, lo=0.0, lo_open=True)) for k, d in dims.items()}
        nt.done()
        return out

    normalisation = t.get("normalisation", norm_conv, default=None)
    t.done()
    return weights, window, normalisation


def _constraints(t: _Table) -> tuple[ConstraintSpec, ...]:
    out = []
    for kind in t.data:
        if kind not in CONSTRAINTS:
            raise StudyError(
                f"{t.file}: unknown constraint {t.key(kind)!r}; allowed: {sorted(CONSTRAINTS)}"
            )
        c = t.table(kind)
        dim = CONSTRAINTS[kind]
        bound = c.get(
            "bound",
            _quantity(dim, unit=_display(dim), example=_CONSTRAINT_EXAMPLES[kind]),
            hint=f"the limit, e.g. bound = {_CONSTRAINT_EXAMPLES[kind]}",
        )
        enabled = c.get("enabled", _boolean, default=True)
        extra = {
            k: c.get(
                k, _quantity(d, lo=0.0, lo_open=True, example=_EXTRA_EXAMPLES[k]), default=None
            )
            for k, d in _CONSTRAINT_EXTRA.get(kind, {}).items()
        }
        c.done()
        if "torque_capacity" in LIMITS[kind].requires and extra["torque_capacity"] is None:
            raise StudyError(
                f"{t.file}: {c.key('torque_capacity')} is missing: {kind} needs "
                f'the drive\'s torque capacity, e.g. torque_capacity = "800 N*m"'
            )
        if LIMITS[kind].positive and not bound > 0:
            c.fail(c.data["bound"], "must be > 0", "bound")
        try:
            out.append(ConstraintSpec(kind, bound, enabled=enabled, **extra))
        except StudyError as exc:
            c.fail(c.data, str(exc))
    t.done()
    return tuple(out)


def _design(t: _Table, drive: Drive, file: str) -> tuple[DesignVariable, ...]:
    out = []
    known = drive.variables
    for name in t.data:
        if name not in known:
            raise StudyError(
                f"{file}: unknown design variable {t.key(name)!r}; allowed for "
                f"a {drive.kind} drive: {list(known)}"
            )
        v = t.table(name)
        _, dim, unit = known[name]
        s = UNITS[unit][0]
        base = drive.value(name)
        tv = (
            {u.name: u for u in _templates()[drive.kind].VARIABLES}
            if drive.kind != "crank_slider"
            else {}
        )
        lo_ex, hi_ex = _bounds_example(base, unit, tv.get(name))
        pair = f"[{_q(lo_ex, unit)}, {_q(hi_ex, unit)}]"
        fixed = v.get("fixed", _boolean, default=False)
        bounds = v.get("bounds", _pair(dim, pair), default=None)
        start = v.get("start", _quantity(dim, example=_q(base, unit)), default=None)
        scale = v.get(
            "scale",
            _quantity(dim, lo=0.0, lo_open=True, example=_q(hi_ex - lo_ex, unit)),
            default=None,
        )
        v.done()
        if bounds is None:
            if not fixed:
                raise StudyError(
                    f"{file}: {v.key('bounds')} is missing: a free design variable "
                    f"needs bounds such as {pair} (or fixed = true)"
                )
            bounds = (base, base)
        lo, hi = bounds
        if fixed:
            if start is not None:
                v.fail(
                    v.data["start"],
                    "a fixed variable keeps the drive's value; remove `start` or set fixed = false",
                    "start",
                )
            lo = hi = start = base
        else:
            if not lo < hi:
                v.fail(
                    v.data["bounds"],
                    f"lower bound {lo / s:.6g} {unit} must be below the "
                    f"upper bound {hi / s:.6g} {unit} (equal bounds: use "
                    "fixed = true)",
                    "bounds",
                )
            if name in ("r", "l", "speed") and lo <= 0:
                v.fail(v.data["bounds"], f"the lower bound must be > 0 {unit}", "bounds")
            if name in tv and not tv[name].lower <= lo < hi <= tv[name].upper:
                v.fail(
                    v.data["bounds"],
                    f"must lie in the template's range "
                    f"[{tv[name].lower / s:.6g}, {tv[name].upper / s:.6g}]"
                    f" {unit}",
                    "bounds",
                )
            if not lo <= base <= hi:
                v.fail(
                    v.data["bounds"],
                    f"the drive's {name} = {base / s:.6g} {unit} "
                    f"(drive.{name}) is outside these bounds",
                    "bounds",
                )
            if start is None:
                start = base
            elif not lo <= start <= hi:
                v.fail(
                    v.data["start"],
                    f"the start is outside the bounds [{lo / s:.6g}, {hi / s:.6g}] {unit}",
                    "start",
                )
        out.append(DesignVariable(name, lo, hi, start, fixed, scale, drive.kind))
    t.done()
    if not any(not v.fixed for v in out):
        raise StudyError(
            f"{file}: [design] has no free variable: give at least one of {list(known)} with bounds"
        )
    return tuple(out)


def _bounds_example(base: float, unit: str, limits=None) -> tuple[float, float]:
    """Valid bounds [SI] of a design variable for messages: 10 % either side of the
    drive's value (inside a template's range), or from 0 when the value is 0."""
    if base != 0:
        lo, hi = sorted((0.9 * base, 1.1 * base))
    else:
        lo, hi = 0.0, {"mm": 0.01, "deg": math.radians(30)}.get(unit, 1.0)
    if limits is not None:
        lo, hi = max(lo, limits.lower), min(hi, limits.upper)
    return lo, hi


def _solver(t: _Table) -> SolverSettings:
    from .scp.backends import QP_BACKENDS

    backend = t.get("backend", _string(tuple(QP_BACKENDS)), default="clarabel")
    tol = t.get("tol", _number(lo=0.0, hi=1e-2, lo_open=True), default=1e-8)
    max_iter = t.get("max_iter", _number(lo=1, hi=10000, integer=True), default=200)
    t.done()
    return SolverSettings(backend, tol, max_iter)


def _pareto(t: _Table, weights: dict[str, float]) -> ParetoSettings:
    enabled = t.get("enabled", _boolean, default=True)
    method = t.get("method", _string(PARETO_METHODS), default="weighted_sum")
    points = t.get("points", _number(lo=2, hi=1000, integer=True), default=12)

    def objs(v):
        if not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
            raise _Bad(f"must be a list of objective names from {list(OBJECTIVES)}")
        bad = [x for x in v if x not in OBJECTIVES]
        if bad:
            raise _Bad(f"unknown objective {bad[0]!r}; allowed: {list(OBJECTIVES)}")
        if len(set(v)) != len(v) or not 2 <= len(v) <= 3:
            raise _Bad("needs two or three different objectives")
        return tuple(v)

    objectives = t.get("objectives", objs, default=OBJECTIVES)
    t.done()
    return ParetoSettings(enabled, method, points, objectives)


def _sensitivity(t: _Table) -> SensitivitySettings:
    def names(v):
        if not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
            raise _Bad(
                'must be a list of parameter names such as ["masses.slide", '
                '"friction.guide", "load_scale"]'
            )
        return tuple(v)

    def screening(v):
        n = _number(lo=0, hi=1000, integer=True)(v)
        if n == 1:
            raise _Bad("Morris screening needs >= 2 trajectories (0 switches it off)")
        return n

    s = SensitivitySettings(
        enabled=t.get("enabled", _boolean, default=True),
        constraints=t.get("constraints", _boolean, default=True),
        relax=t.get("relax", _number(lo=0.0, hi=1.0, lo_open=True), default=0.1),
        verify=t.get("verify", _boolean, default=True),
        parameters=t.get("parameters", names, default=None),
        elasticities=t.get("elasticities", _boolean, default=True),
        screening=t.get("screening", screening, default=0),
        seed=t.get("seed", _number(lo=0, integer=True), default=1),
    )
    t.done()
    return s


def _explore(t: _Table) -> ExploreSettings:
    from .analysis.explore import LimitRange

    def limits(v):
        if not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
            raise _Bad(
                "must be a list of limits NAME or NAME=LO:HI[:N], e.g. "
                '["omega_max", "stroke_tolerance=0.5 %:3 %"]'
            )
        try:
            return tuple(LimitRange.parse(x) for x in v)
        except StudyError as exc:
            raise _Bad(str(exc)) from None

    def maps(v):
        from .analysis.feasibility import MapRange

        if not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
            raise _Bad(
                "must be a list of maps U,V[:N] (each variable optionally U=LO:HI; "
                '"auto" for the two with the largest effect), e.g. '
                '["r,omega:15", "l=200 mm:400 mm,phi"]'
            )
        try:
            return tuple(MapRange.parse(x) for x in v)
        except StudyError as exc:
            raise _Bad(str(exc)) from None

    def map_mode(v):
        if v not in ("projection", "slice"):
            raise _Bad(
                'must be "projection" (the other variables re-optimised at each '
                'point) or "slice" (kept at the optimum)'
            )
        return v

    s = ExploreSettings(
        active=t.get("active", _boolean, default=True),
        limits=t.get("limits", limits, default=()),
        points=t.get("points", _number(lo=3, hi=1001, integer=True), default=21),
        check_every=t.get("check_every", _number(lo=0, hi=1000, integer=True), default=5),
        maps=t.get("maps", maps, default=()),
        map_mode=t.get("map_mode", map_mode, default="projection"),
    )
    t.done()
    return s


def _reference(top: _Table, file: str) -> tuple[ReferenceFigure, ...]:
    top.allowed.append("reference")
    raw = top.data.get("reference", [])
    if not isinstance(raw, list) or not all(isinstance(s, dict) for s in raw):
        top.fail(raw, "must be an array of tables ([[reference]] ...)", "reference")
    out = []
    for i, r in enumerate(raw):
        t = _Table(r, f"reference[{i}]", file)
        quantity = t.get("quantity", _string())
        metric = t.get("metric", _string(tuple(METRIC_UNITS)))
        design = t.get("design", _string(("baseline", "optimum")), default="baseline")
        dim, unit = METRIC_UNITS[metric]

        def value_conv(v, dim=dim):
            x = _quantity(dim)(v)
            u = v.partition(" ")[2].strip() if isinstance(v, str) else "1"
            return x, u or "1"

        (value, unit) = t.get("value", value_conv)
        note = t.get("note", _string(), default="")
        t.done()
        out.append(ReferenceFigure(quantity, metric, design, value / UNITS[unit][0], unit, note))
    return tuple(out)


#: units of a motor constant (crank torque per motor current) -> factor to N*m/A
MOTOR_CONSTANT_UNITS = {"N*m/A": 1.0, "kN*m/A": 1e3}


def _validation(t: _Table, path: str | Path | None, kind: str) -> ValidationSettings | None:
    if not t.data:
        t.done()
        return None
    if kind != "crank_slider":
        raise StudyError(
            f"{t.file}: [validation]: a bench recording is compared with a "
            f"crank_slider drive only (pressopt.validation uses its closed "
            f"form); this drive is {kind!r}"
        )
    rec = t.get("recording", _string(), default=None)
    file = None
    if rec is not None:
        base = Path(path).parent if path is not None else Path(".")
        file = Path(rec) if Path(rec).is_absolute() else base / rec
        if not file.is_file():
            t.fail(
                rec,
                f"no such recording file {str(file)!r} (the path is relative to the "
                "study file's folder)",
                "recording",
            )

    def knots(v):
        if v == "auto":
            return v
        return _number(lo=2, integer=True)(v)

    def motor_constant(v):
        value, _, unit = str(v).strip().partition(" ") if isinstance(v, str) else ("", "", "")
        unit = unit.strip()
        if unit not in MOTOR_CONSTANT_UNITS:
            raise _Bad(
                f'must be a crank torque per motor current such as "2.4 N*m/A" '
                f"(units: {list(MOTOR_CONSTANT_UNITS)})"
            )
        try:
            x = float(value) * MOTOR_CONSTANT_UNITS[unit]
        except ValueError:
            raise _Bad(f"{value!r} is not a number") from None
        if not (math.isfinite(x) and x > 0):
            raise _Bad("must be > 0 N*m/A")
        return x

    v = ValidationSettings(
        recording=file,
        counts_per_rev=t.get("counts_per_rev", _number(lo=0, lo_open=True), default=None),
        knots_per_rev=t.get("knots_per_rev", knots, default="auto"),
        calibrate=t.get("calibrate", _boolean, default=True),
        motor_constant=t.get("motor_constant", motor_constant, default=None),
        optional=t.get("optional", _boolean, default=False),
        retime_gaps=t.get("retime_gaps", _boolean, default=False),
    )
    t.done()
    return v


#: SI dimension and display unit of each metric of DesignProblem.metrics (a view of
#: :data:`pressopt.design.measures.MEASURES`)
METRIC_UNITS: dict[str, tuple[str, str]] = {
    m.name: (m.unit, m.text_unit) for m in MEASURES.values()
}


def _check_whole(study: Study, file: str) -> None:
    """Checks across tables: the design box assembles, loads fit the stroke, the problem builds."""
    if study.drive.kind != "crank_slider":
        return _check_link(study, file)
    by = {v.name: v for v in study.variables}
    d = study.drive

    def rng(name, value):
        v = by.get(name)
        return (v.lower, v.upper) if v is not None else (value, value)

    r_lo, r_hi = rng("r", d.r)
    l_lo, l_hi = rng("l", d.l)
    e_lo, e_hi = rng("e", d.e)
    e_abs = max(abs(e_lo), abs(e_hi))
    if not l_lo > r_hi + e_abs:
        raise StudyError(
            f"{file}: design bounds: the design box holds drives that cannot assemble: the "
            f"shortest rod l = {l_lo * 1e3:.6g} mm must exceed the largest r + |e| = "
            f"{(r_hi + e_abs) * 1e3:.6g} mm (raise design.l.bounds or lower design.r.bounds "
            f"/ design.e.bounds)"
        )
    # the smallest stroke of the box: the loads must act inside it
    e_min = 0.0 if e_lo <= 0 <= e_hi else min(abs(e_lo), abs(e_hi))
    stroke_min = float(CrankSlider(r_lo, l_hi, e_min).stroke)
    for i, st in enumerate(study.stations):
        if st.load is None:
            continue
        h = float(st.load.contact_height)
        if not h < stroke_min:
            raise StudyError(
                f"{file}: stations[{i}].load: the load acts up to {h * 1e3:.6g} mm above BDC, "
                f"more than the smallest stroke of the design box ({stroke_min * 1e3:.6g} mm)"
            )
    for c in study.constraints:
        if c.height is not None and not c.height < stroke_min:
            raise StudyError(
                f"{file}: constraints.{c.kind}.height = {c.height * 1e3:.6g} mm is not inside "
                f"the smallest stroke of the design box ({stroke_min * 1e3:.6g} mm)"
            )
        if (
            c.kind in ("impact_speed_max", "feed_window_min")
            and c.height is None
            and all(st.load is None for st in study.stations)
        ):
            raise StudyError(
                f"{file}: constraints.{c.kind}.height is missing: no station has "
                "a process load to take the contact height from"
            )
    _check_window(study, file)
    try:
        study.space()
        study.press()
    except PressoptError as exc:
        raise StudyError(f"{file}: {exc}") from None


def _check_window(study: Study, file: str) -> None:
    bdc = float(study.press().theta_bdc)
    if not study.window[1] <= bdc:
        raise StudyError(
            f"{file}: objectives.window = [{math.degrees(study.window[0]):.6g} deg, "
            f"{math.degrees(study.window[1]):.6g} deg]: must lie in the baseline's down-stroke "
            f"(0 to {math.degrees(bdc):.6g} deg)"
        )


def _check_link(study: Study, file: str) -> None:
    """A link drive: the base design assembles (checked when the drive was read), the
    loads and heights fit its stroke, the window lies in its down-stroke, the problem
    builds. The design box is not proven to assemble everywhere (no closed form); the
    optimiser treats a design that cannot assemble as a rejected step."""
    try:
        press = study.press()
        study.space()
    except PressoptError as exc:
        raise StudyError(f"{file}: {exc}") from None
    for c in study.constraints:
        if c.kind in CRANK_SLIDER_ONLY and c.enabled:
            raise StudyError(
                f"{file}: constraints.{c.kind}: the constraint is a crank–slider "
                f"formula; this drive is a {study.drive.kind} (use "
                "pressure_angle_max, stroke_tolerance and the force and energy "
                "constraints)"
            )
    stroke = float(np.real(press.stroke))
    for i, st in enumerate(study.stations):
        if st.load is not None and not st.load.contact_height < stroke:
            raise StudyError(
                f"{file}: stations[{i}].load: the load acts up to "
                f"{st.load.contact_height * 1e3:.6g} mm above BDC, more than the drive's "
                f"stroke ({stroke * 1e3:.6g} mm)"
            )
    for c in study.constraints:
        if c.height is not None and not c.height < stroke:
            raise StudyError(
                f"{file}: constraints.{c.kind}.height = {c.height * 1e3:.6g} mm "
                f"is not inside the drive's stroke ({stroke * 1e3:.6g} mm)"
            )
    _check_window(study, file)


def check_parameters(study: Study, problem: DesignProblem) -> None:
    """Check the names of ``sensitivity.parameters`` against the problem."""
    if not study.sensitivity.parameters:
        return
    try:
        from .analysis.sensitivity import parameter
    except ImportError:  # pragma: no cover - the module ships with pressopt
        return
    for i, name in enumerate(study.sensitivity.parameters):
        try:
            parameter(problem, name)
        except StudyError as exc:
            raise StudyError(
                f'{study.path or "<study>"}: sensitivity.parameters[{i}] = "{name}": {exc}'
            ) from None
