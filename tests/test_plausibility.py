"""Physical plausibility of a study (pressopt.design.plausibility): values no mechanical press has
are named with their plausible range, warned about, and with --strict a study error."""

from pathlib import Path

import pytest
from helpers import MINIMAL, STUDIES, replace_line

from pressopt.app.cli import main
from pressopt.design.plausibility import PLAUSIBLE, check, implausible
from pressopt.errors import StudyError
from pressopt.study import load_study, parse_study

ROOT = Path(__file__).resolve().parents[1]

#: issue item 5: a crank of 1000 m (the issue's "1000 km" run went to the end with an
#: efficiency of 1e-27); a consistent study otherwise: bounds around it, a rod to match
ABSURD = MINIMAL
for _old, _new in (
    ('r = "50 mm"', 'r = "1000 m"'),
    ('l = "200 mm"', 'l = "4000 m"'),
    ('bounds = ["45 mm", "55 mm"]', 'bounds = ["900 m", "1100 m"]'),
    ('bounds = ["150 mm", "300 mm"]', 'bounds = ["3500 m", "4500 m"]'),
):
    ABSURD = replace_line(ABSURD, _old, _new)


@pytest.mark.parametrize("path", STUDIES, ids=lambda p: p.name)
def test_the_shipped_studies_are_plausible(path):
    assert implausible(load_study(path)) == []


def test_an_absurd_crank_is_named_with_its_range():
    s = parse_study(ABSURD, "absurd.toml")  # the parser takes it: the model can compute it
    found = implausible(s)
    assert found[0] == (
        "absurd.toml: drive.r = 1e+06 mm: not a plausible crank radius for a "
        "mechanical press (1 mm to 2000 mm; a wrong unit?)"
    )
    keys = [line.split(" = ")[0].removeprefix("absurd.toml: ") for line in found]
    assert keys == [
        "drive.r",
        "drive.l",
        "design.r.bounds[0]",
        "design.r.bounds[1]",
        "design.l.bounds[0]",
        "design.l.bounds[1]",
    ]
    assert all("\n" not in line for line in found)
    with pytest.raises(
        StudyError,
        match=r"^absurd.toml: drive.r = 1e\+06 mm: .* \[and 5 more "
        r"implausible values, --strict\]$",
    ):
        check(s, strict=True)
    assert check(s) == found


A = (
    'load = { kind = "blanking", peak_force = "12 kN", thickness = "1.5 mm", '
    'contact_height = "4 mm" }'
)
CASES = [
    # (old, new, the start of the line after the file name)
    (
        'speed = "250 rpm"',
        'speed = "5000 rpm"',
        "drive.speed = 5000 rpm: not a plausible crank speed for a mechanical press (1 rpm to "
        "2000 rpm",
    ),
    ('speed = "250 rpm"', 'speed = "0.5 rpm"', "drive.speed = 0.5 rpm: not a plausible crank"),
    (
        'bounds = ["150 mm", "300 mm"]',
        'bounds = ["150 mm", "300 mm"]\n[design.speed]\nbounds = ["0.5 rpm", "300 rpm"]',
        "design.speed.bounds[0] = 0.5 rpm: not a plausible crank speed",
    ),
    (
        'slide = "12 kg"',
        'slide = "12 kg"\ncrank_ref_length = "0.1 mm"',
        "masses.crank_ref_length = 0.1 mm: not a plausible crank radius",
    ),
    (
        'slide = "12 kg"',
        'slide = "500 t"',
        "masses.slide = 500000 kg: not a plausible slide mass for a mechanical press (0 to "
        "200000 kg",
    ),
    (
        'slide = "12 kg"',
        'slide = "12 kg"\nrod = "150 t"',
        "masses.rod = 150000 kg: not a plausible link mass",
    ),
    (
        'slide = "12 kg"',
        'slide = "12 kg"\nflywheel = "1e6 kg*m^2"',
        "masses.flywheel = 1e+06 kg*m^2: not a plausible flywheel inertia",
    ),
    (
        "[masses]",
        "[friction]\nguide = 0.9\n[masses]",
        "friction.guide = 0.9: not a plausible friction coefficient for a mechanical press (0 to "
        "0.3",
    ),
    (
        "[masses]",
        '[friction]\ncrank_pin_radius = "2 m"\n[masses]',
        "friction.crank_pin_radius = 2000 mm: not a plausible pin radius",
    ),
    (
        A,
        A.replace('"12 kN"', '"500 MN"'),
        "stations[0].load: peak force 500000 kN is not a plausible process force for a "
        "mechanical press (0.001 kN to 200000 kN",
    ),
    (
        A,
        A.replace('"1.5 mm"', '"0.001 mm"').replace('"4 mm"', '"0.003 mm"'),
        "stations[0].load: contact height 0.003 mm is not a plausible contact height",
    ),
    (
        'bounds = ["150 mm", "300 mm"]',
        'bounds = ["150 mm", "30 m"]',
        "design.l.bounds[1] = 30000 mm: not a plausible rod length",
    ),
]


@pytest.mark.parametrize("old, new, line", CASES, ids=[c[2][:30] for c in CASES])
def test_each_quantity_outside_its_range_is_named(old, new, line):
    found = implausible(parse_study(replace_line(MINIMAL, old, new), "mini.toml"))
    assert len(found) >= 1 and found[0].startswith(f"mini.toml: {line}"), found


@pytest.mark.parametrize(
    "old, new",
    [
        ('speed = "250 rpm"', 'speed = "2000 rpm"'),
        ('speed = "250 rpm"', 'speed = "1 rpm"'),
        ("[masses]", '[friction]\nguide = 0.3\nmain_bearing_radius = "0 mm"\n[masses]'),
        ('slide = "12 kg"', 'slide = "0 kg"'),
    ],
)
def test_the_ends_of_the_ranges_are_plausible(old, new):
    assert implausible(parse_study(replace_line(MINIMAL, old, new), "mini.toml")) == []


def test_a_link_drive_is_checked_too():
    text = (ROOT / "studies" / "knuckle.toml").read_text()
    text = text.replace('slide = "120 kg"', 'slide = "120 t"').replace(
        'speed = "60 rpm"', 'speed = "6000 rpm"'
    )
    text = text.replace("pin = 0.03", "pin = 0.5").replace(
        "link_density = 40.0", "link_density = 40000.0"
    )
    found = implausible(parse_study(text, "knuckle.toml"))
    keys = [line.removeprefix("knuckle.toml: ").split(" = ")[0] for line in found]
    assert keys == ["drive.speed", "masses.link_density", "friction.pin"]
    assert "(0 to 5000 kg/m; a wrong unit?)" in found[1]


def test_the_table_has_a_range_for_every_quantity():
    for name, p in PLAUSIBLE.items():
        assert 0 <= p.lower < p.upper, name


# ----- the command -------------------------------------------------------------------------
def test_an_absurd_study_warns_and_strict_stops_it(tmp_path, capsys):
    f = tmp_path / "absurd.toml"
    f.write_text(ABSURD)
    assert main(["check", str(f)]) == 0
    err = capsys.readouterr().err
    assert err.startswith(
        f"pressopt: warning: {f}: drive.r = 1e+06 mm: not a plausible crank "
        "radius for a mechanical press (1 mm to 2000 mm; a wrong unit?) "
        "[--strict: an error]\n"
    )
    assert err.count("pressopt: warning: ") == 6
    for cmd in (
        ["check", str(f)],
        ["evaluate", str(f), "-o", str(tmp_path / "o")],
        ["run", str(f), "-o", str(tmp_path / "o")],
    ):
        assert main([*cmd, "--strict"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err
        assert err.startswith(f"pressopt: error: {f}: drive.r = 1e+06 mm: not a plausible")
    assert not (tmp_path / "o").exists()  # stopped before anything was computed or written
