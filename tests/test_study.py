"""Study files (pressopt.study): parsing, every validation error, the paper study's problem."""

import copy
import datetime
import hashlib
import json
import math
import re
import tomllib
from dataclasses import astuple
from pathlib import Path

import numpy as np
import pytest
from helpers import MINIMAL, STUDIES, replace_line
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pressopt.design.plausibility import check, implausible
from pressopt.errors import StudyError
from pressopt.model.dynamics import Friction, Masses
from pressopt.model.loads import BlankingLoad, DrawingLoad
from pressopt.study import check_parameters, load_study, parse_study
from pressopt.units import UNITS

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "studies" / "paper.toml"
RPM = np.pi / 30


def study(text: str = MINIMAL, name: str = "mini.toml"):
    return parse_study(text, name)


# ----- the paper study -------------------------------------------------------------------
def test_paper_study_builds_the_source_studys_problem():
    # the study's assumptions for the source study's press (the paper gives none), as
    # objects: the file must parse into exactly these
    masses = Masses(
        crank=2.5,
        rod=1.8,
        slide=12.0,
        flywheel=0.35,
        crank_ref_length=0.050,
        rod_ref_length=0.200,
        rod_exponent=2.0,
    )  # rod mass ~ l^2 (MODEL.md)
    friction = Friction(
        main_bearing=0.02,
        crank_pin=0.03,
        wrist_pin=0.03,
        guide=0.05,
        main_bearing_radius=0.025,
        crank_pin_radius=0.018,
        wrist_pin_radius=0.012,
    )
    loads = [
        BlankingLoad(8e3, 0.0015, 0.004),
        BlankingLoad(12e3, 0.0015, 0.004, reverse=0.1),
        DrawingLoad(2.5e3, 0.012),
    ]

    s = load_study(PAPER)
    assert s.name == "paper" and s.output == Path("reports/paper")
    assert s.hash == hashlib.sha256(PAPER.read_bytes()).hexdigest()
    d = s.drive
    assert (d.kind, d.r, d.l, d.e, d.phi) == ("crank_slider", 0.05, 0.2, 0.006, 0.0)
    assert d.omega == pytest.approx(250 * RPM, rel=1e-15)
    np.testing.assert_allclose(astuple(s.masses), astuple(masses), rtol=1e-15)
    np.testing.assert_allclose(astuple(s.friction), astuple(friction), rtol=1e-15)
    assert [st.name for st in s.stations] == ["pierce", "blank", "form"]
    assert [st.index for st in s.stations] == [0, 1, 2]
    h = np.linspace(0, 0.013, 501)
    for ours, theirs in zip(s.stations, loads, strict=True):
        assert type(ours.load) is type(theirs)
        np.testing.assert_allclose(ours.load.force(h), theirs.force(h), rtol=0, atol=1e-9)
    p = s.problem()
    assert p.space.names == ("r", "l", "e", "omega", "phi")
    np.testing.assert_allclose(p.space.lower, [0.045, 0.15, 0.0, 237.5 * RPM, 0.0])
    np.testing.assert_allclose(p.space.upper, [0.055, 0.40, 0.012, 262.5 * RPM, np.radians(30)])
    assert p.weights == {"delta_a": 1.0, "delta_v": 1.0, "p_loss": 1.0}
    np.testing.assert_allclose(p.window, np.radians([60.0, 120.0]))
    kinds = {c.kind: c for c in p.constraints}
    assert set(kinds) == {"rod_ratio_min", "stroke_tolerance", "feed_window_min"}  # enabled only
    assert kinds["rod_ratio_min"].bound == 3.0
    assert kinds["stroke_tolerance"].bound == pytest.approx(0.01)
    assert kinds["feed_window_min"].bound == pytest.approx(np.radians(230))
    assert kinds["feed_window_min"].height == pytest.approx(0.015)
    x0 = s.start()
    np.testing.assert_allclose(x0, [0.05, 0.2, 0.006, 250 * RPM, 0.0])
    assert p.objective(x0) == pytest.approx(3.0)  # normalised by the baseline
    assert p.base.stroke == pytest.approx(0.10005, abs=1e-5)  # MODEL.md: 100.05 mm
    assert p.violation(x0) == 0.0  # the baseline is feasible
    assert s.source_figures and s.pareto.enabled and s.sensitivity.enabled
    assert s.solver.backend == "clarabel"


def test_paper_rod_mass_follows_its_length():
    """Exponent 2 (a rod sized against buckling): doubling l quadruples the rod mass."""
    s = load_study(PAPER)
    assert s.masses.rod_mass(0.4) == pytest.approx(4 * s.masses.rod_mass(0.2))
    assert s.masses.crank_mass(0.1) == pytest.approx(2 * s.masses.crank_mass(0.05))


def test_minimal_study_defaults_and_units():
    s = study()
    assert s.name == "mini" and s.output_dir() == Path("reports/mini")
    assert s.output_dir("elsewhere") == Path("elsewhere")
    assert {v.name: v.fixed for v in s.variables} == {"r": False, "l": False}
    assert s.problem().space.names == ("r", "l")
    assert s.pareto.method == "weighted_sum" and s.pareto.points == 12
    assert s.sensitivity.relax == 0.1 and s.sensitivity.parameters is None
    assert s.masses.slide == 12.0 and s.friction.is_zero
    assert s.weights == {"delta_a": 1.0, "delta_v": 1.0, "p_loss": 1.0}


def test_units_are_converted_once():
    text = replace_line(MINIMAL, 'r = "50 mm"', 'r = "5 cm"')
    text = replace_line(text, 'speed = "250 rpm"', 'speed = "26.25 rad/s"')
    text += '[constraints.stroke_tolerance]\nbound = "1 %"\ntarget = "0.1 m"\n'
    text += '[constraints.rated_force_min]\nbound = "20 tonf"\ntorque_capacity = "1.2 kN*m"\n'
    s = study(text)
    assert s.drive.r == pytest.approx(0.05) and s.drive.omega == 26.25
    c = {c.kind: c for c in s.constraints}
    assert c["stroke_tolerance"].bound == pytest.approx(0.01)
    assert c["stroke_tolerance"].target == pytest.approx(0.1)
    assert c["rated_force_min"].bound == pytest.approx(20 * 9806.65)
    assert c["rated_force_min"].torque_capacity == pytest.approx(1200.0)


def test_start_fixed_and_tabulated_load():
    text = (
        MINIMAL + '[design.phi]\nfixed = true\n[design.e]\nbounds = ["0 mm", "10 mm"]\n'
        'start = "2 mm"\n'
    )
    text = replace_line(
        text,
        'load = { kind = "blanking", peak_force = "12 kN", thickness = "1.5 mm", '
        'contact_height = "4 mm" }',
        'load = { kind = "table", heights = ["0 mm", "2 mm", "4 mm"], '
        'forces = ["5 kN", "3 kN", "0 kN"] }',
    )
    s = study(text)
    assert s.problem().space.names == ("r", "l", "e")
    np.testing.assert_allclose(s.start(), [0.05, 0.2, 0.002])
    assert s.stations[0].load.force(np.array([0.002]))[0] == pytest.approx(3000.0)


def test_hash_is_of_the_file_bytes(tmp_path):
    f = tmp_path / "mini.toml"
    f.write_text(MINIMAL)
    a = load_study(f)
    f.write_text(MINIMAL + "# a comment\n")
    b = load_study(f)
    assert a.hash != b.hash and len(a.hash) == 64
    assert b.hash == hashlib.sha256(f.read_bytes()).hexdigest()


# ----- every validation error ---------------------------------------------------------
A = (
    'load = { kind = "blanking", peak_force = "12 kN", thickness = "1.5 mm", '
    'contact_height = "4 mm" }'
)
BAD = [
    # (old, new, words)
    (
        'name = "mini"',
        'name = "mini"\ncolour = "red"',
        r"mini.toml: unknown key 'colour' in the top level; allowed keys: \[.*'drive'.*\]",
    ),
    (
        'e = "6 mm"',
        'e = "6 mm"\nstroke = "100 mm"',
        r"unknown key 'drive.stroke' in \[drive\]; allowed keys: \['e', 'kind', 'l', 'phi', "
        r"'r', 'speed'\]",
    ),
    ('r = "50 mm"\n', "", r"mini.toml: drive.r is missing"),
    (
        'kind = "crank_slider"',
        'kind = "knuckle"',
        r"drive.kind = \"knuckle\": allowed: \['crank_slider', 'knuckle_joint', 'six_bar'\]",
    ),
    ('r = "50 mm"', 'r = "50 rpm"', r"drive.r = \"50 rpm\": .*dimension rad/s, expected m"),
    ('r = "50 mm"', "r = 50", r"drive.r = 50: needs a unit: .*\"50 mm\""),
    ('r = "50 mm"', 'r = "50 furlong"', r"drive.r = \"50 furlong\": unknown unit 'furlong'"),
    ('r = "50 mm"', 'r = "fifty mm"', r"drive.r = \"fifty mm\": .*does not start with a number"),
    ('r = "50 mm"', 'r = "-5 mm"', r"drive.r = \"-5 mm\": must be > 0 mm"),
    ('speed = "250 rpm"', 'speed = "0 rpm"', r"drive.speed = \"0 rpm\": must be > 0 rpm"),
    ('phi = "0 deg"', 'phi = "270 deg"', r"drive.phi = \"270 deg\": must be <= 180 deg"),
    (
        'l = "200 mm"',
        'l = "50 mm"',
        r"drive.l = \"50 mm\": the drive cannot assemble: needs l > r \+ \|e\| = 56 mm",
    ),
    ('[masses]\nslide = "12 kg"', '[masses]\nslide = "-1 kg"', r"masses.slide .*>= 0 kg"),
    (
        '[masses]\nslide = "12 kg"',
        '[masses]\nslide = "12 kg"\nrod_exponent = 9',
        r"masses.rod_exponent = 9: must be <= 4",
    ),
    (
        '[masses]\nslide = "12 kg"',
        '[masses]\nslide = "12 kg"\nflywheel = "2 kg"',
        r"masses.flywheel = \"2 kg\": .*expected kg\*m\^2",
    ),
    ("[masses]", "[friction]\nguide = 1.5\n[masses]", r"friction.guide = 1.5: must be <= 1"),
    (
        A,
        A.replace('"blanking"', '"punching"'),
        r"stations\[0\].load.kind = \"punching\": allowed: \['blanking', 'drawing', 'table'\]",
    ),
    (A, A.replace('thickness = "1.5 mm", ', ""), r"stations\[0\].load.thickness is missing"),
    (
        A,
        A.replace('"4 mm"', '"0.5 mm"'),
        r"stations\[0\].load = \{...\}: not a valid blanking load: blank: contact_height",
    ),
    (
        A,
        A.replace('"4 mm"', '"120 mm"'),
        r"stations\[0\].load: the load acts up to 120 mm above BDC, more than the smallest stroke",
    ),
    (A, A + "\nspeed = 3", r"unknown key 'stations\[0\].speed' in \[stations\[0\]\]"),
    (
        A,
        A + "\n[[stations]]\nindex = 0",
        r"stations\[1\].index = 0: stations 0 and 1 have the same phase index",
    ),
    ('name = "mini"', 'name = "my study"', r"name = \"my study\": use letters, digits"),
    (
        "bound = 3.0",
        'bound = "3 mm"',
        r"constraints.rod_ratio_min.bound = \"3 mm\": .*dimension m, expected 1",
    ),
    ("bound = 3.0", "bound = 0.0", r"constraints.rod_ratio_min.bound = 0.0: must be > 0"),
    (
        "bound = 3.0",
        'bound = 3.0\nheight = "4 mm"',
        r"unknown key 'constraints.rod_ratio_min.height' in \[constraints.rod_ratio_min\]; "
        r"allowed keys: \['bound', 'enabled'\]",
    ),
    (
        "bound = 3.0",
        'bound = 3.0\nenabled = "yes"',
        r"constraints.rod_ratio_min.enabled = \"yes\": must be true or false",
    ),
    (
        "[constraints.rod_ratio_min]",
        "[constraints.max_speed]",
        r"unknown constraint 'constraints.max_speed'; allowed: \[",
    ),
    (
        "[constraints.rod_ratio_min]\nbound = 3.0",
        '[constraints.rated_force_min]\nbound = "20 kN"',
        r"constraints.rated_force_min.torque_capacity is missing",
    ),
    (
        "[constraints.rod_ratio_min]\nbound = 3.0",
        '[constraints.feed_window_min]\nbound = "200 deg"\nheight = "95 mm"',
        r"constraints.feed_window_min.height = 95 mm is not inside the smallest stroke",
    ),
    (
        'bounds = ["45 mm", "55 mm"]',
        'bounds = ["60 mm", "40 mm"]',
        r"design.r.bounds = \['60 mm', '40 mm'\]: lower bound 60 mm must be below the upper "
        r"bound 40 mm",
    ),
    ('bounds = ["45 mm", "55 mm"]', 'bounds = ["50 mm", "50 mm"]', r"use fixed = true"),
    (
        'bounds = ["45 mm", "55 mm"]',
        'bounds = ["45 mm"]',
        r"design.r.bounds = \['45 mm'\]: must be a list of two quantities",
    ),
    (
        'bounds = ["45 mm", "55 mm"]',
        'bounds = ["52 mm", "55 mm"]',
        r"design.r.bounds = .*the drive's r = 50 mm \(drive.r\) is outside these bounds",
    ),
    (
        'bounds = ["45 mm", "55 mm"]',
        'bounds = ["45 mm", "55 mm"]\nstart = "58 mm"',
        r"design.r.start = \"58 mm\": the start is outside the bounds \[45, 55\] mm",
    ),
    (
        'bounds = ["45 mm", "55 mm"]',
        'bounds = ["45 mm", "55 mm"]\nfixed = true\nstart = "48 mm"',
        r"design.r.start = \"48 mm\": a fixed variable keeps the drive's value",
    ),
    (
        'bounds = ["45 mm", "55 mm"]',
        'bounds = ["45 mm", "55 mm"]\nstep = "1 mm"',
        r"unknown key 'design.r.step' in \[design.r\]; allowed keys: \['bounds', 'fixed', "
        r"'scale', 'start'\]",
    ),
    (
        "[design.r]",
        '[design.omega]\nbounds = ["200 rpm", "300 rpm"]\n[design.r]',
        r"unknown design variable 'design.omega'; allowed for a crank_slider drive: "
        r"\['r', 'l', 'e', 'speed', 'phi'\]",
    ),
    (
        'bounds = ["150 mm", "300 mm"]',
        'bounds = ["50 mm", "300 mm"]',
        r"the design box holds drives that cannot assemble: the shortest rod l = 50 mm must "
        r"exceed the largest r \+ \|e\| = 61 mm",
    ),
    (
        'bounds = ["150 mm", "300 mm"]',
        'bounds = ["150 mm", "300 mm"]\n[design.speed]\n'
        'bounds = ["200 rpm", "300 rpm"]\nfixed = "no"',
        r"design.speed.fixed = \"no\": must be true or false",
    ),
    (
        '[design.r]\nbounds = ["45 mm", "55 mm"]\n[design.l]\nbounds = ["150 mm", "300 mm"]',
        "[design.r]\nfixed = true",
        r"\[design\] has no free variable",
    ),
    (
        '[design.r]\nbounds = ["45 mm", "55 mm"]',
        "[design.r]",
        r"design.r.bounds is missing: a free design variable needs bounds",
    ),
    (
        'name = "mini"',
        'name = "mini"\n[objectives]\nweights = { delta_x = 1 }',
        r"unknown key 'objectives.weights.delta_x' in \[objectives.weights\]; allowed keys: "
        r"\['delta_a', 'delta_v', 'p_loss'\]",
    ),
    (
        'name = "mini"',
        'name = "mini"\n[objectives]\nweights = { delta_a = 0 }',
        r"at least one weight must be > 0",
    ),
    (
        'name = "mini"',
        'name = "mini"\n[objectives]\nweights = { delta_a = -1 }',
        r"objectives.weights.delta_a = -1: must be >= 0",
    ),
    (
        'name = "mini"',
        'name = "mini"\n[objectives]\nwindow = ["60 deg", "200 deg"]',
        r"objectives.window = \[60 deg, 200 deg\]: must lie in the baseline's down-stroke",
    ),
    (
        'name = "mini"',
        'name = "mini"\n[objectives]\nwindow = ["120 deg", "60 deg"]',
        r"objectives.window = .*needs 0 deg <= start < end",
    ),
    (
        'name = "mini"',
        'name = "mini"\n[objectives]\nnormalisation = "utopia"',
        r"objectives.normalisation = \"utopia\": must be \"baseline\" or a table",
    ),
    (
        'name = "mini"',
        'name = "mini"\n[solver]\nbackend = "gurobi"',
        r"solver.backend = \"gurobi\": allowed: \['clarabel', 'osqp'\]",
    ),
    ('name = "mini"', 'name = "mini"\n[solver]\ntol = -1e-8', r"solver.tol = -1e-08: must be > 0"),
    (
        'name = "mini"',
        'name = "mini"\n[solver]\nmax_iter = 20.5',
        r"solver.max_iter = 20.5: must be an integer",
    ),
    (
        'name = "mini"',
        'name = "mini"\n[pareto]\nmethod = "nsga2"',
        r"pareto.method = \"nsga2\": allowed: \['weighted_sum', 'epsilon'\]",
    ),
    ('name = "mini"', 'name = "mini"\n[pareto]\npoints = 1', r"pareto.points = 1: must be >= 2"),
    (
        'name = "mini"',
        'name = "mini"\n[pareto]\nobjectives = ["delta_a", "delta_a"]',
        r"pareto.objectives = .*needs two or three different objectives",
    ),
    (
        'name = "mini"',
        'name = "mini"\n[pareto]\nobjectives = ["delta_a", "torque"]',
        r"unknown objective 'torque'",
    ),
    (
        'name = "mini"',
        'name = "mini"\n[sensitivity]\nrelax = 2.0',
        r"sensitivity.relax = 2.0: must be <= 1",
    ),
    (
        'name = "mini"',
        'name = "mini"\n[sensitivity]\nscreening = 1',
        r"sensitivity.screening = 1: Morris screening needs >= 2 trajectories",
    ),
    (
        'name = "mini"',
        'name = "mini"\n[output]\ndir = "x"',
        r"unknown key 'output.dir' in \[output\]; allowed keys: \['folder'\]",
    ),
    (
        'name = "mini"',
        'name = "mini"\n[report]\nsource_figures = 1',
        r"report.source_figures = 1: must be true or false",
    ),
    (
        'name = "mini"',
        'name = "mini"\n[[reference]]\nquantity = "x"\nmetric = "stroke"\nvalue = "96 rpm"',
        r"reference\[0\].value = \"96 rpm\": .*expected m",
    ),
    ('name = "mini"', 'name = "mini"\npareto = 3', r"pareto = 3: must be a table"),
    ('name = "mini"', 'name = "mini" x', r"mini.toml: not valid TOML: "),
]


@pytest.mark.parametrize("old, new, words", BAD, ids=[w[:40] for _, _, w in BAD])
def test_every_mistake_is_named(old, new, words):
    with pytest.raises(StudyError, match=words) as err:
        study(replace_line(MINIMAL, old, new))
    assert str(err.value).startswith("mini.toml: ")


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(StudyError, match=r"nothere.toml: no such study file"):
        load_study(tmp_path / "nothere.toml")
    with pytest.raises(StudyError, match=r"is a directory"):
        load_study(tmp_path)
    f = tmp_path / "bin.toml"
    f.write_bytes(b"\xff\xfe name")
    with pytest.raises(StudyError, match=r"bin.toml: not UTF-8"):
        load_study(f)


def test_sensitivity_bad_parameter_raises():
    s = study(MINIMAL + '[sensitivity]\nparameters = ["masses.slide", "masses.colour"]\n')
    with pytest.raises(
        StudyError,
        match=re.escape(
            'mini.toml: sensitivity.parameters[1] = "masses.colour": unknown parameter'
        ),
    ):
        check_parameters(s, s.problem())


# ----- messages -----------------------------------------------------------------------
@pytest.mark.parametrize(
    "old, new, message",
    [
        # a dimensionless limit has no unit: "must be >= 2", not "must be >= 2 1"
        ('name = "mini"', 'name = "mini"\n[pareto]\npoints = 1', "pareto.points = 1: must be >= 2"),
        ("[masses]", "[friction]\nguide = 1.5\n[masses]", "friction.guide = 1.5: must be <= 1"),
        (
            '[masses]\nslide = "12 kg"',
            '[masses]\nslide = "12 kg"\ncrank_com = 2',
            "masses.crank_com = 2: must be <= 1.5",
        ),
        ("bound = 3.0", "bound = -3.0", "constraints.rod_ratio_min.bound = -3.0: must be > 0"),
    ],
)
def test_a_number_without_a_unit_shows_none(old, new, message):
    with pytest.raises(StudyError) as err:
        study(replace_line(MINIMAL, old, new))
    assert str(err.value) == f"mini.toml: {message}"


@pytest.mark.parametrize(
    "value, hint",
    [
        ('"50mm"', '"50mm": \'50mm\' does not start with a number; did you mean "50 mm"?'),
        ('"5.5cm"', 'did you mean "5.5 cm"?'),
        ('"50 MM"', "unknown unit 'MM' in '50 MM'; known: "),
        ('"50 MM"', 'did you mean "50 mm"?'),
    ],
)
def test_a_unit_glued_to_its_number_gets_a_hint(value, hint):
    with pytest.raises(StudyError) as err:
        study(replace_line(MINIMAL, 'r = "50 mm"', f"r = {value}"))
    assert hint in str(err.value) and "\n" not in str(err.value)


def test_messages_found_by_the_fuzzer_are_one_line_study_errors():
    """What the fuzz test below found: a newline in a name came out in the message (two
    lines), and a blanking force of 8e294 kN overflowed the load's interpolant (a
    RuntimeWarning, an error under the test suite's filter) instead of a study error."""
    with pytest.raises(StudyError) as err:
        study(replace_line(MINIMAL, 'name = "mini"', 'name = "a\\nb"'))
    assert str(err.value) == (
        "mini.toml: name = \"a\\nb\": use letters, digits, '_', '-' or "
        "'.' (it names the output folder)"
    )
    with pytest.raises(StudyError) as err:  # a name in a model error is escaped too
        study(
            replace_line(
                replace_line(MINIMAL, 'name = "blank"', 'name = "bl\\r\\nank"'),
                '"4 mm" }',
                '"0.5 mm" }',
            )
        )
    assert str(err.value).splitlines() == [str(err.value)] and "bl\\r\\nank" in str(err.value)
    with pytest.raises(
        StudyError,
        match=r'stations\[0\].load.peak_force = "8e294 kN": its size '
        r"must be 0 or from 1e-30 N to 1e\+30 N \(in SI units\)",
    ):
        study(replace_line(MINIMAL, '"12 kN"', '"8e294 kN"'))
    with pytest.raises(
        StudyError,
        match=r"objectives.weights.delta_a = 1e\+300: its size must "
        r"be 0 or from 1e-30 to 1e\+30",
    ):
        study(MINIMAL + "[objectives]\nweights = { delta_a = 1e300 }\n")


# ----- study files as data: a TOML writer and key paths (the example and fuzz tests) -------
_BARE = re.compile(r"[A-Za-z0-9_-]+")


def toml_key(k: str) -> str:
    return k if _BARE.fullmatch(k) else toml_string(k)


def toml_string(v: str) -> str:
    return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")


def toml_value(v) -> str:
    """A TOML value (inline tables for tables) of what tomllib gives."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return (
            "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        )
    if isinstance(v, str):
        return toml_string(v)
    if isinstance(v, datetime.date | datetime.time):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def toml_dumps(data: dict) -> str:
    """TOML text of a dict: its tables as [headers], arrays of tables as [[headers]]."""
    lines: list[str] = []

    def aot(v):
        return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)

    def table(d, path):
        for k, v in d.items():
            if not (isinstance(v, dict) or aot(v)):
                lines.append(f"{toml_key(k)} = {toml_value(v)}")
        for k, v in d.items():
            head = ".".join(toml_key(p) for p in (*path, k))
            if isinstance(v, dict):
                lines.append(f"[{head}]")
                table(v, (*path, k))
            elif aot(v):
                for item in v:
                    lines.append(f"[[{head}]]")
                    table(item, (*path, k))

    table(data, ())
    return "\n".join(lines) + "\n"


def key_paths(d, path=()):
    """Every key path of a TOML document: tables, values and list items."""
    items = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, list) else ()
    for k, v in items:
        yield (*path, k)
        yield from key_paths(v, (*path, k))


def key_name(path) -> str:
    """``("stations", 0, "load")`` -> ``"stations[0].load"`` (as messages name keys)."""
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else p)
    return out


def with_value(data, path, value=...):
    """A deep copy of ``data`` with the value at ``path`` set (``...``: deleted)."""
    data = copy.deepcopy(data)
    node = data
    for p in path[:-1]:
        node = node[p]
    if value is ...:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


@pytest.mark.parametrize("path", STUDIES, ids=lambda p: p.name)
def test_the_writer_gives_back_each_shipped_study(path):
    data = tomllib.loads(path.read_text())
    assert tomllib.loads(toml_dumps(data)) == data
    parse_study(toml_dumps(data), path)  # and it is a valid study


# ----- every example a message shows is valid ----------------------------------------
_EXAMPLE = re.compile(r"(?:such as|e\.g\.) (?:[a-z_]+ = )?(.*)")


def examples(message: str) -> list:
    """The TOML values a message shows after "such as" or "e.g." (each alternative of
    "0.5 or \\"1 %\\""): the longest text from there that is a TOML value."""
    out = []
    for m in _EXAMPLE.finditer(message):
        for alt in re.split(r" or (?=[\"\[\d-])", m.group(1)):
            for end in range(len(alt), 0, -1):
                try:
                    out.append(tomllib.loads("v = " + alt[:end])["v"])
                    break
                except tomllib.TOMLDecodeError:
                    continue
    return out


#: the tables of each shipped study whose keys the example test changes: all of the paper
#: study's, and what the others have of their own (a link drive; a bench recording)
_OWN = {
    "paper.toml": None,
    "knuckle.toml": ("drive", "masses", "friction", "design"),
    "bench_study.toml": ("validation",),
}


def _example_cases():
    """Each key of the shipped studies deleted or given a value of the wrong type."""
    for path in STUDIES:
        data = tomllib.loads(path.read_text())
        own = _OWN.get(path.name, ())
        for keys in key_paths(data):
            if own is None or keys[0] in own:  # missing; the wrong type; no unit
                for value in (..., True, 7) if own is None else (..., True):
                    yield path, data, keys, value


def test_every_example_in_a_message_is_valid():
    """An error's example must itself be valid: a message that says "such as X" or
    "e.g. X" about a key, with X put there, gives a study the parser takes past that key
    (every example of every such message of the shipped studies' keys)."""
    checked = 0
    for path, data, keys, value in _example_cases():
        try:
            parse_study(toml_dumps(with_value(data, keys, value)), path)
            continue
        except StudyError as exc:
            message = str(exc)
        where = key_name(keys)
        if not message.startswith(f"{path}: {where} "):
            continue  # the complaint is about another key
        for ex in examples(message):
            fixed = with_value(data, keys, ex)
            try:
                s = parse_study(toml_dumps(fixed), path)
                if keys[-1] == "parameters":
                    check_parameters(s, s.problem())
            except StudyError as again:
                assert not str(again).startswith(f"{path}: {where} "), (message, str(again))
            checked += 1
    assert checked >= 90  # 95 examples in 60 messages of 456 mistakes (measured)


# ----- fuzzing the parser ------------------------------------------------------------------
_DATA = {p: tomllib.loads(p.read_text()) for p in STUDIES}
_QUANTITY = re.compile(r"^\s*([-+]?[\d.eE+-]+)\s+(\S+)\s*$")
_NUMBERS = [
    0,
    -1,
    0.0,
    -0.0,
    -7.5,
    1e-300,
    1e300,
    1.7e308,
    2**63 - 1,
    -(2**63),
    math.nan,
    math.inf,
    -math.inf,
    3,
    1e6,
]
_OTHER = [
    True,
    False,
    "",
    "x",
    "50 mm",
    [],
    [1, 2],
    ["50 mm"],
    {},
    {"x": 1},
    datetime.date(2024, 1, 1),
    datetime.datetime(2024, 1, 1, 12, 0),
    datetime.time(12, 0),
]


def _mangled(text: str) -> st.SearchStrategy:
    """Strings a user might write instead of ``text`` (a quantity such as "50 mm")."""
    m = _QUANTITY.match(text)
    if m is None:
        return st.sampled_from(["", text.upper(), text + "x", text[::-1], " " + text + " "])
    number, unit = m.groups()
    other_units = sorted(UNITS)
    return st.one_of(
        st.sampled_from(
            [
                f"{number}{unit}",
                f"{number} {unit.upper()}",
                number,
                unit,
                f"{unit} {number}",
                f"{number} {unit} {unit}",
                f"{number}  {unit}",
                f"{number},5 {unit}",
                f"{number}\t{unit}",
                f"nan {unit}",
                f"inf {unit}",
                f"-inf {unit}",
                f"1e999 {unit}",
                f"-{number} {unit}",
                f"0 {unit}",
                f"1e300 {unit}",
                f"1e-300 {unit}",
                f"0x10 {unit}",
                f"1_000 {unit}",
                f"５０ {unit}",
                f"{number} {unit}\n",
                f'{number} "{unit}"',
            ]
        ),
        st.sampled_from(other_units).map(lambda u: f"{number} {u}"),
        st.floats(allow_nan=True, allow_infinity=True).map(lambda x: f"{x!r} {unit}"),
        st.text(max_size=12).map(lambda t: f"{number} {t}"),
    )


def _replacement(value) -> st.SearchStrategy:
    """A value that replaces ``value``: of another type, a bad number, a mangled unit."""
    options = [
        st.sampled_from(_OTHER + _NUMBERS),
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(),
        st.text(max_size=20),
    ]
    if isinstance(value, int | float) and not isinstance(value, bool):
        options += [
            st.sampled_from(
                [
                    -value,
                    10 * value,
                    value * 1e12,
                    value / 1e12,
                    value + 1,
                    int(value) if math.isfinite(value) else 0,
                ]
            )
        ]
    if isinstance(value, str):
        options += [_mangled(value)] * 3
    if isinstance(value, list):
        options += [
            st.just(value[:1]),
            st.just(value + value),
            st.just(value[::-1]),
            st.just([value]),
            st.just([]),
            st.just(value[0] if value else 0),
        ]
    if isinstance(value, dict):
        options += [
            st.just([value]),
            st.just({**value, "bogus": 1}),
            st.just({k: value[k] for k in list(value)[:-1]}),
        ]
    return st.one_of(options)


@st.composite
def _mutation(draw, data):
    """One change of a study's data: a key deleted, replaced, added, or a table copied."""
    keys = draw(st.sampled_from(list(key_paths(data))))
    op = draw(st.sampled_from(["delete", "replace", "replace", "replace", "add", "copy"]))
    node = data
    for p in keys[:-1]:
        node = node[p]
    value = node[keys[-1]]
    if op == "delete":
        return with_value(data, keys)
    if op == "replace":
        return with_value(data, keys, draw(_replacement(value)))
    if op == "add" and isinstance(value, dict):
        extra = draw(
            st.sampled_from(
                ["bogus", "r", "speed", "kind", "bounds", "load", "enabled", "name", "x"]
            )
        )
        return with_value(data, (*keys, extra), draw(_replacement(value.get(extra, 1.0))))
    if isinstance(node, list):  # copy an item of an array (a station twice)
        return with_value(data, keys[:-1], [*node, copy.deepcopy(value)])
    return with_value(data, keys, copy.deepcopy(data))  # a whole study as a value


@st.composite
def _text_mutation(draw, text: str) -> str:
    """A change of a study's text: a table or line twice, a line gone, the text cut."""
    lines = text.splitlines(keepends=True)
    op = draw(st.sampled_from(["table twice", "line twice", "line gone", "cut", "insert"]))
    i = draw(st.integers(0, len(lines) - 1))
    if op == "table twice":
        heads = [j for j, line in enumerate(lines) if line.startswith("[")]
        j = draw(st.sampled_from(heads))
        end = next((k for k in range(j + 1, len(lines)) if lines[k].startswith("[")), len(lines))
        return "".join(lines + ["\n"] + lines[j:end])
    if op == "line twice":
        return "".join(lines[: i + 1] + lines[i:])
    if op == "line gone":
        return "".join(lines[:i] + lines[i + 1 :])
    if op == "cut":
        return text[: draw(st.integers(0, len(text)))]
    k = draw(st.integers(0, len(text)))
    return text[:k] + draw(st.text(max_size=8)) + text[k:]


@st.composite
def mutated_studies(draw):
    """A shipped study with one to three mutations of its data, or one of its text."""
    path = draw(st.sampled_from(STUDIES))
    if draw(st.integers(0, 4)) == 0:
        return path, draw(_text_mutation(path.read_text()))
    data = _DATA[path]
    for _ in range(draw(st.integers(1, 3))):
        data = draw(_mutation(data))
    return path, toml_dumps(data)


def _fuzz(examples: int, derandomize: bool = True) -> int:
    """Parse ``examples`` mutated studies; only a one-line StudyError naming the file may
    escape the parser and the plausibility check. Returns the number of inputs tried."""
    tried = []

    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        derandomize=derandomize,
        suppress_health_check=list(HealthCheck),
    )
    @given(mutated_studies())
    def one(case):
        path, text = case
        tried.append(text)
        try:
            s = parse_study(text, path)
            found = implausible(s)
            check(s, strict=True)
        except StudyError as exc:
            msg = str(exc)
            assert msg.startswith(f"{path}: ") and msg.splitlines() == [msg], msg
            return
        assert found == []  # check() passed

    one()
    return len(tried)


def test_fuzzed_studies_give_only_study_errors():
    """Random mutations of the shipped studies (keys deleted, values of another type, NaN,
    inf, negative, huge and zero numbers, mangled units, tables and stations twice, cut
    text): the parser and the plausibility check raise nothing but a one-line StudyError.
    The same 200 inputs every run (derandomised); the slow set tries 2000 new ones."""
    assert _fuzz(200) >= 200


@pytest.mark.slow
def test_many_more_fuzzed_studies_give_only_study_errors():
    assert _fuzz(2000, derandomize=False) >= 2000
