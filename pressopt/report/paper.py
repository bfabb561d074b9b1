"""The source study's reported figures beside the ones pressopt computes (MODEL.md).

The paper (shared/seed) states two designs, initial (r 50 mm, l 200 mm, e 6 mm,
250 rpm) and optimised (r 46 mm, l 230 mm, e 4.8 mm, 24.9 rad/s, phi 12 deg),
and reports figures for both (its Tables 1 and 2). :func:`paper_figures`
evaluates both designs with the study's masses, friction and stations (the
paper gives none: they are assumptions) and returns one row per figure with a
note saying why a figure is or is not reproduced.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pressopt.model.metrics import WORKING_WINDOW

__all__ = ["PAPER_DESIGNS", "paper_figures"]

RPM = math.pi / 30
#: the source study's two designs [SI]
PAPER_DESIGNS = {
    "initial": {"r": 0.050, "l": 0.200, "e": 0.006, "omega": 250 * RPM, "phi": 0.0},
    "optimised": {"r": 0.046, "l": 0.230, "e": 0.0048, "omega": 24.9, "phi": math.radians(12)},
}
#: Table 1: the paper's relative changes [%] (phi: absolute, deg)
PAPER_CHANGES = {"r": -8.0, "l": 15.0, "e": -20.0, "omega": -5.0}

ASSUMED = (
    "depends on masses, friction and process loads that the paper does not give; "
    "computed with this study's assumptions, so agreement is not expected"
)


def _measures(problem, press) -> dict[str, float]:
    """The figures of ``press`` as the report's tables give them: the problem's metrics
    (every peak refined as the constraints refine theirs) and the peak rod compression."""
    q = problem.with_(base=press, normalisation=dict(problem.normalisation))
    m = q.metrics(q.space.vector(press))
    rod = max(
        q.peak(press, lambda p, t, k=k: -p.response(t).stations[k].rod_force)[0]
        for k in range(len(press.stations))
    )
    return {
        "stroke": m["stroke"] * 1e3,
        "a_max": m["delta_a"],
        "K_a": m["K_a"],
        "K_v": m["delta_v"],
        "K_v_cycle": m["K_v_cycle"],
        "bearing": m["peak_bearing_force"] * 1e-3,
        "rod_compression": max(rod, 0.0) * 1e-3,
        "energy": m["input_work"],
        "efficiency": m["efficiency"],
    }


def _close(a: float, b: float, rtol: float = 0.02) -> bool:
    return abs(a - b) <= rtol * abs(b)


def paper_figures(problem, baseline_x=None, optimum_x=None) -> list[dict[str, Any]]:
    """Rows ``quantity, paper, computed, unit, reproduced, note`` for the report.

    Parameters
    ----------
    problem : DesignProblem
        Its base press supplies the masses, friction and stations; its working
        window the K_v window.
    baseline_x, optimum_x : ndarray, optional
        With ``optimum_x``, Table 1's changes are set beside pressopt's optimum.
    """
    base = problem.base
    window = getattr(problem, "window", WORKING_WINDOW)
    m = {k: _measures(problem, base.with_(**d)) for k, d in PAPER_DESIGNS.items()}
    i, o = m["initial"], m["optimised"]
    win = f"{math.degrees(window[0]):.0f}-{math.degrees(window[1]):.0f} deg"
    rows: list[dict[str, Any]] = []

    def add(quantity, paper, computed, unit, note, reproduced=...):
        if reproduced is ...:
            reproduced = None if computed is None else _close(computed, paper)
        rows.append(
            {
                "quantity": quantity,
                "paper": paper,
                "computed": computed,
                "unit": unit,
                "reproduced": reproduced,
                "note": note,
            }
        )

    add(
        "stroke, initial design (section 3)",
        96.0,
        i["stroke"],
        "mm",
        "the stated design (r 50 mm, e 6 mm) has a stroke of about 2r = 100 mm; 96 mm does "
        "not follow from it",
    )
    add(
        "stroke, optimised design (section 3: 'the same stroke')",
        96.0,
        o["stroke"],
        "mm",
        "r 46 mm gives about 92 mm: the optimised design breaks the paper's own 1 % stroke limit",
    )
    add(
        "max acceleration, initial (Table 2)",
        15.6,
        i["a_max"],
        "m/s²",
        "15.6 equals r n (1 + r/l) with n = 250 in rpm (0.05 · 250 · 1.25), a units slip, "
        "not an acceleration; the exact peak |a| is r ω² (1 + r/l) roughly",
    )
    add(
        "max acceleration, optimised (Table 2)",
        12.7,
        o["a_max"],
        "m/s²",
        "the same units slip; computed: the exact peak |a| of the stated optimised design",
    )
    add(
        "reduction of the max acceleration (Table 2)",
        -18.6,
        100 * (o["a_max"] - i["a_max"]) / i["a_max"],
        "%",
        "the exact peaks of the two stated designs differ by this much",
    )
    add(
        "velocity non-uniformity K_v, initial (Table 2)",
        0.48,
        i["K_v"],
        "1",
        f"the paper gives no window; computed over the working window {win}; over the whole "
        f"cycle K_v = {i['K_v_cycle']:.2f} (close to π for any crank–slider)",
    )
    add(
        "velocity non-uniformity K_v, optimised (Table 2)",
        0.35,
        o["K_v"],
        "1",
        f"as above; whole cycle K_v = {o['K_v_cycle']:.2f}",
    )
    add(
        "acceleration irregularity K_a, initial (section 3)",
        0.62,
        i["K_a"],
        "1",
        "K_a = (a_max − a_min) / mean|a| over the cycle exceeds 2 for every crank–slider; "
        "0.62 does not follow from the definition",
    )
    add("acceleration irregularity K_a, optimised (section 3)", 0.51, o["K_a"], "1", "as above")
    add("max main-bearing reaction, initial (Table 2)", 4.8, i["bearing"], "kN", ASSUMED)
    add("max main-bearing reaction, optimised (Table 2)", 3.9, o["bearing"], "kN", ASSUMED)
    add("peak rod compression, initial (section 4)", 3.6, i["rod_compression"], "kN", ASSUMED)
    add("peak rod compression, optimised (section 4)", 3.0, o["rod_compression"], "kN", ASSUMED)
    add("energy per cycle, initial (Table 2)", 230.0, i["energy"], "J", ASSUMED)
    add("energy per cycle, optimised (Table 2)", 206.0, o["energy"], "J", ASSUMED)
    add("mechanical efficiency, initial (Table 2)", 0.86, i["efficiency"], "1", ASSUMED)
    add("mechanical efficiency, optimised (Table 2)", 0.92, o["efficiency"], "1", ASSUMED)
    add(
        "stroke uniformity deviation, initial (Table 2)",
        1.42,
        None,
        "mm",
        "a deviation between 'theoretical and simulated' displacement of an unspecified "
        "simulation: not defined, not computed",
    )
    add("stroke uniformity deviation, optimised (Table 2)", 0.86, None, "mm", "as above")
    if optimum_x is not None and baseline_x is not None:
        p0 = problem.press(np.asarray(baseline_x, dtype=float))
        p1 = problem.press(np.asarray(optimum_x, dtype=float))
        names = {
            "r": "crank radius",
            "l": "rod length",
            "e": "eccentricity",
            "omega": "crank speed",
        }
        for k, paper in PAPER_CHANGES.items():
            a0, a1 = (float(np.real(getattr(p, k))) for p in (p0, p1))
            comp = 100 * (a1 - a0) / abs(a0) if a0 else None
            add(
                f"change of the {names[k]} (Table 1)",
                paper,
                comp,
                "%",
                "pressopt's optimum of this study's problem (its masses, loads, objectives "
                "and constraints); the paper's changes come from a model with the errors "
                "listed above",
                reproduced=None,
            )
        add(
            "phase angle between stations (Table 1)",
            12.0,
            math.degrees(float(np.real(p1.phi))),
            "deg",
            "pressopt's optimum; the paper's 12 deg is not derived",
            reproduced=None,
        )
    return rows
