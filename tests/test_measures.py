"""The registry of measures and limits (pressopt.design.measures): every table is a view of it."""

import math

import numpy as np
import pytest

from pressopt import study
from pressopt.analysis import sensitivity
from pressopt.design import measures, problem
from pressopt.design.measures import (
    CRANK_SLIDER_VARIABLES,
    LIMITS,
    MEASURES,
    ConstraintKind,
    constraint_rows,
)
from pressopt.units import UNITS, to_si

# the tables as they were written out before the registry: the views must equal them, so
# that every label, unit and factor the terminal, the files and the report show is kept
CONSTRAINTS = {
    "rod_ratio_min": "1",
    "stroke_tolerance": "1",
    "assembly_margin_min": "m",
    "pressure_angle_max": "rad",
    "bearing_force_max": "N",
    "torque_max": "N*m",
    "strokes_per_minute_min": "rad/s",
    "impact_speed_max": "m/s",
    "feed_window_min": "rad",
    "rated_force_min": "N",
    "load_under_curve": "1",
}
SENTENCE_UNITS = {
    "rod_ratio_min": ("1", "rod ratio l/r"),
    "stroke_tolerance": ("%", "stroke tolerance"),
    "assembly_margin_min": ("mm", "assembly margin"),
    "pressure_angle_max": ("deg", "maximum pressure angle"),
    "bearing_force_max": ("kN", "maximum main-bearing force"),
    "torque_max": ("N*m", "maximum crank torque"),
    "strokes_per_minute_min": ("spm", "minimum stroke rate"),
    "impact_speed_max": ("m/s", "maximum die impact speed"),
    "feed_window_min": ("deg", "minimum feed window"),
    "rated_force_min": ("kN", "minimum rated force"),
    "load_under_curve": ("1", "process load / allowable force"),
}
REPORT_METRICS = {
    "delta_a": ("Δa, peak slide acceleration max|a|", "m/s²", 1.0),
    "delta_v": ("Δv, velocity non-uniformity K_v (working window)", "1", 1.0),
    "p_loss": ("P_loss, friction work + flywheel energy demand", "J", 1.0),
    "objective": ("weighted objective f", "1", 1.0),
    "stroke": ("stroke H", "mm", 1e3),
    "time_ratio": ("time ratio, down-stroke / up-stroke", "1", 1.0),
    "max_pressure_angle": ("max pressure angle", "deg", 180 / math.pi),
    "a_peak_to_peak": ("acceleration peak-to-peak", "m/s²", 1.0),
    "K_a": ("acceleration irregularity K_a", "1", 1.0),
    "K_v_cycle": ("K_v over the whole cycle", "1", 1.0),
    "peak_jerk": ("peak jerk max|j|", "m/s³", 1.0),
    "peak_torque": ("peak crank torque", "N·m", 1.0),
    "peak_bearing_force": ("peak main-bearing force", "kN", 1e-3),
    "input_work": ("input work per cycle", "J", 1.0),
    "motor_work": ("motor work without regeneration", "J", 1.0),
    "process_work": ("process work per cycle", "J", 1.0),
    "friction_work": ("friction work per cycle", "J", 1.0),
    "flywheel_energy": ("flywheel energy demand", "J", 1.0),
    "efficiency": ("mechanical efficiency", "1", 1.0),
    "strokes_per_minute": ("production rate", "spm", 1.0),
    "impact_speed": ("die impact speed", "m/s", 1.0),
}
CONSTRAINT_LABELS = {
    "rod_ratio_min": ("rod ratio l/r ≥", "1", 1.0),
    "stroke_tolerance": ("stroke deviation |H − H₀|/H₀ ≤", "%", 100.0),
    "assembly_margin_min": ("assembly margin l − r − |e| ≥", "mm", 1e3),
    "pressure_angle_max": ("max pressure angle ≤", "deg", 180 / math.pi),
    "bearing_force_max": ("peak main-bearing force ≤", "kN", 1e-3),
    "torque_max": ("peak crank torque ≤", "N·m", 1.0),
    "strokes_per_minute_min": ("production rate ≥", "spm", 30 / math.pi),
    "impact_speed_max": ("die impact speed ≤", "m/s", 1.0),
    "feed_window_min": ("feed window ≥", "deg", 180 / math.pi),
    "rated_force_min": ("rated force at the rating point ≥", "kN", 1e-3),
    "load_under_curve": ("process load / allowable force ≤", "1", 1.0),
}
VARIABLE_LABELS = {
    "r": ("crank radius r", "mm"),
    "l": ("connecting-rod length l", "mm"),
    "e": ("eccentricity e", "mm"),
    "omega": ("crank speed ω", "rpm"),
    "phi": ("phase angle φ between stations", "deg"),
}
METRIC_UNITS = {
    "delta_a": ("m/s^2", "m/s^2"),
    "delta_v": ("1", "1"),
    "p_loss": ("J", "J"),
    "objective": ("1", "1"),
    "stroke": ("m", "mm"),
    "time_ratio": ("1", "1"),
    "max_pressure_angle": ("rad", "deg"),
    "a_peak_to_peak": ("m/s^2", "m/s^2"),
    "K_a": ("1", "1"),
    "K_v_cycle": ("1", "1"),
    "peak_jerk": ("m/s^3", "m/s^3"),
    "peak_torque": ("N*m", "N*m"),
    "peak_bearing_force": ("N", "kN"),
    "input_work": ("J", "J"),
    "motor_work": ("J", "J"),
    "process_work": ("J", "J"),
    "friction_work": ("J", "J"),
    "flywheel_energy": ("J", "J"),
    "efficiency": ("1", "1"),
    "strokes_per_minute": ("1", "1"),
    "impact_speed": ("m/s", "m/s"),
}
CONSTRAINT_EXTRA = {
    "stroke_tolerance": {"target": "m"},
    "impact_speed_max": {"height": "m"},
    "feed_window_min": {"height": "m"},
    "rated_force_min": {"height": "m", "torque_capacity": "N*m"},
    "load_under_curve": {"torque_capacity": "N*m"},
}
CONSTRAINT_EXAMPLES = {
    "rod_ratio_min": "3.0",
    "stroke_tolerance": '"1 %"',
    "assembly_margin_min": '"20 mm"',
    "pressure_angle_max": '"20 deg"',
    "bearing_force_max": '"40 kN"',
    "torque_max": '"500 N*m"',
    "strokes_per_minute_min": '"240 spm"',
    "impact_speed_max": '"0.5 m/s"',
    "feed_window_min": '"230 deg"',
    "rated_force_min": '"20 kN"',
    "load_under_curve": "1.0",
}
SENSITIVITY_METRICS = {
    "objective": "1",
    "delta_a": "m/s^2",
    "delta_v": "1",
    "p_loss": "J",
    "stroke": "m",
    "time_ratio": "1",
    "max_pressure_angle": "rad",
    "peak_torque": "N*m",
    "peak_bearing_force": "N",
    "input_work": "J",
    "motor_work": "J",
    "friction_work": "J",
    "flywheel_energy": "J",
    "efficiency": "1",
    "impact_speed": "m/s",
}
#: the terminal's constraint table: SI unit of the bound -> unit ("%" for the stroke)
TABLE_UNITS = {
    "1": "1",
    "m": "mm",
    "rad": "deg",
    "N": "kN",
    "N*m": "N*m",
    "rad/s": "rpm",
    "m/s": "m/s",
}


def test_every_constraint_kind_has_a_full_registry_entry():
    assert list(problem.CONSTRAINTS) == list(LIMITS)
    for kind, dim in problem.CONSTRAINTS.items():
        lim = LIMITS[kind]
        assert lim.name == kind and lim.unit == dim
        assert lim.label and lim.limit_label and lim.formula
        assert lim.display and lim.factor > 0 and lim.text_unit
        assert lim.sense in ("<=", ">=")
        assert lim.upper == (
            kind.endswith("_max") or kind in ("stroke_tolerance", "load_under_curve")
        )
        # the example is a valid bound of the kind's unit, > 0 where a bound must be
        text = lim.example.strip('"')
        assert to_si(text if '"' in lim.example else float(text), dim) > 0
        assert set(lim.requires) <= set(lim.extra)
        for key, d in lim.extra.items():
            assert to_si(measures.EXTRA_EXAMPLES[key].strip('"'), d) > 0
        # the text units are units pressopt knows, of the bound's dimension
        for u in (lim.text_unit, lim.table_unit or lim.text_unit):
            assert UNITS[u][1] == dim, (kind, u)
        assert math.isclose(lim.factor, 1 / UNITS[lim.text_unit][0], rel_tol=1e-12)


def test_every_measure_has_labels_and_units():
    for name, m in MEASURES.items():
        assert m.name == name and m.label and m.display and m.factor > 0
        if m.text_unit in UNITS:
            assert UNITS[m.text_unit][1] == m.unit, name
            assert math.isclose(m.factor, 1 / UNITS[m.text_unit][0], rel_tol=1e-12), name


def test_the_old_tables_are_views_of_the_registry():
    """Each table the problem, sensitivities, report, study parser and command line read
    is the registry's view and holds what it held when it was written out."""
    from pressopt.report import figures as F

    assert problem.CONSTRAINTS == CONSTRAINTS
    assert problem.VARIABLE_UNITS == {k: u for k, (_, u) in VARIABLE_LABELS.items()}
    assert set(problem.PEAK_SIGNALS) == {"torque_max", "bearing_force_max"}
    assert sensitivity.LIMIT_DISPLAY == SENTENCE_UNITS
    assert {k: v[0] for k, v in sensitivity.METRICS.items()} == SENSITIVITY_METRICS
    assert list(sensitivity.METRICS) == list(SENSITIVITY_METRICS)
    assert {k: name for k, (name, _) in sensitivity._SIGNALS.items()} == {
        "torque_max": "crank torque [N m]",
        "bearing_force_max": "main-bearing load [N]",
    }
    assert F.METRICS == REPORT_METRICS and list(F.METRICS) == list(REPORT_METRICS)
    assert F.CONSTRAINT_LABELS == CONSTRAINT_LABELS
    assert F.VARIABLE_LABELS == VARIABLE_LABELS
    assert study.METRIC_UNITS == METRIC_UNITS and list(study.METRIC_UNITS) == list(METRIC_UNITS)
    assert study._CONSTRAINT_EXTRA == CONSTRAINT_EXTRA
    assert study._CONSTRAINT_EXAMPLES == CONSTRAINT_EXAMPLES
    assert study.DRIVE_VARIABLES == {"r": "r", "l": "l", "e": "e", "speed": "omega", "phi": "phi"}
    assert study.DRIVE_UNITS == {
        "r": ("m", "mm"),
        "l": ("m", "mm"),
        "e": ("m", "mm"),
        "speed": ("rad/s", "rpm"),
        "phi": ("rad", "deg"),
    }
    for kind, lim in LIMITS.items():  # the terminal table's units
        want = "%" if kind == "stroke_tolerance" else TABLE_UNITS[lim.unit]
        assert (lim.table_unit or lim.text_unit) == want, kind


def test_a_limit_needs_a_sense():
    with pytest.raises(ValueError, match="sense"):
        ConstraintKind("x_max", "1", "<", "x", "1", 1.0, "1", "maximum x", "1.0")


def _old_terminal_rows(prob, x):
    """The terminal's constraint rows as the command line wrote them before the registry."""
    vals = prob.constraint_values(np.asarray(x, dtype=float))
    out = []
    for spec in prob.constraints:
        g = np.atleast_1d(np.asarray(vals[spec.kind], dtype=float))
        unit = "%" if spec.kind == "stroke_tolerance" else TABLE_UNITS[CONSTRAINTS[spec.kind]]
        if spec.kind == "stroke_tolerance":
            worst, sense = float(np.max(np.abs(g))), "<="
            ok = worst <= spec.bound * (1 + 1e-9)
        elif spec.upper:
            worst, sense = float(np.max(g)), "<="
            ok = worst <= spec.bound + 1e-9 * max(abs(spec.bound), 1e-12)
        else:
            worst, sense = float(np.min(g)), ">="
            ok = worst >= spec.bound - 1e-9 * max(abs(spec.bound), 1e-12)
        s = UNITS[unit][0]
        out.append((spec.kind, sense, unit, worst / s, spec.bound / s, bool(ok)))
    return out


def _loaded_problem(paper_study):
    from pressopt.design.problem import ConstraintSpec

    prob = paper_study.problem()
    extra = [
        ConstraintSpec("torque_max", 400.0),
        ConstraintSpec("bearing_force_max", 3e4),
        ConstraintSpec("strokes_per_minute_min", 25.0),
        ConstraintSpec("impact_speed_max", 0.4),
        ConstraintSpec("rated_force_min", 2e4, torque_capacity=800.0),
        ConstraintSpec("load_under_curve", 1.0, torque_capacity=800.0),
        ConstraintSpec("pressure_angle_max", 0.3),
        ConstraintSpec("assembly_margin_min", 0.02),
    ]
    return prob.with_(constraints=(*prob.constraints, *extra))


def test_the_terminal_rows_are_the_report_rows_in_text_units(paper_study):
    """One table writer: the terminal's rows (text units, ok within rounding) are what the
    command line printed before, and the report's are the same rows in its units."""
    prob = _loaded_problem(paper_study)
    x0 = prob.space.vector(prob.base)
    for x in (x0, x0 * np.linspace(0.9, 1.1, x0.size)):
        old = _old_terminal_rows(prob, x)
        text = [r for r in constraint_rows(prob, x, text=True) if r["kind"] in LIMITS]
        assert [
            (r["kind"], LIMITS[r["kind"]].sense, r["unit"], r["value"], r["bound"], r["slack"] >= 0)
            for r in text
        ] == old
        report = [r for r in constraint_rows(prob, x) if r["kind"] in LIMITS]
        for t, r in zip(text, report, strict=True):
            lim = LIMITS[t["kind"]]
            assert r["name"] == CONSTRAINT_LABELS[t["kind"]][0] and r["unit"] == lim.display
            assert (r["active"], r["violated"]) == (t["active"], t["violated"])
            assert math.isclose(
                r["value"],
                t["value"] * UNITS[t["unit"]][0] * lim.factor,
                rel_tol=1e-12,
                abs_tol=1e-300,
            )


def test_a_design_is_shown_once(paper_study):
    """The terminal's and the report's design values are one function's."""
    from pressopt.app.console import design_display, design_units
    from pressopt.report import figures as F

    prob = paper_study.problem()
    x = prob.space.vector(prob.base)
    p = prob.press(x)
    shown = design_display(p)
    assert list(shown) == [CRANK_SLIDER_VARIABLES[f].key for f in p.design_variables]
    assert design_units(p) == {v.key: v.display for v in CRANK_SLIDER_VARIABLES.values()}
    assert shown["r"] == pytest.approx(float(p.r) * 1e3, rel=1e-15)
    assert shown["speed"] == float(p.omega) / UNITS["rpm"][0]
    report = F.design_values(prob, x)
    keys = {v.name: v.key for v in CRANK_SLIDER_VARIABLES.values()}
    assert report == {v.name: shown[keys[v.name]] for v in prob.space.variables}
