"""What several test files share: independent numerical checks (finite differences,
complex step), the model data of the dynamics and design-problem tests, the reduced study
of the command and Pareto tests, and the parser of a report's Plotly figures.

Test files import from here (``from helpers import ...``; tests/conftest.py puts this
folder on ``sys.path``), never from one another.
"""

from __future__ import annotations

import json
import re
from functools import lru_cache
from pathlib import Path

import numpy as np

from pressopt.design.problem import ConstraintSpec
from pressopt.model.dynamics import Friction, Masses
from pressopt.model.loads import BlankingLoad, DrawingLoad
from pressopt.model.press import Press, Station

ROOT = Path(__file__).resolve().parents[1]
PAPER_STUDY = ROOT / "studies" / "paper.toml"


@lru_cache(maxsize=1)
def paper_study():
    """The source study, ``studies/paper.toml`` (its drive, assumed masses, friction and
    stations are written there only), loaded once."""
    from pressopt.study import load_study

    return load_study(PAPER_STUDY)


def fornberg_weights(order: int, offsets: np.ndarray) -> np.ndarray:
    """Finite-difference weights of derivative ``order`` at 0 on the stencil ``offsets``.

    Fornberg, B. (1988) "Generation of finite difference formulas on arbitrarily
    spaced grids", Math. Comp. 51, 699-706.
    """
    x = np.asarray(offsets, dtype=float)
    n = x.size
    c = np.zeros((n, order + 1))
    c1, c4 = 1.0, x[0]
    c[0, 0] = 1.0
    for i in range(1, n):
        mn = min(i, order)
        c2, c5, c4 = 1.0, c4, x[i]
        for j in range(i):
            c3 = x[i] - x[j]
            c2 *= c3
            if j == i - 1:
                for k in range(mn, 0, -1):
                    c[i, k] = c1 * (k * c[i - 1, k - 1] - c5 * c[i - 1, k]) / c2
                c[i, 0] = -c1 * c5 * c[i - 1, 0] / c2
            for k in range(mn, 0, -1):
                c[j, k] = (c4 * c[j, k] - k * c[j, k - 1]) / c3
            c[j, 0] = c4 * c[j, 0] / c3
        c1 = c2
    return c[:, order]


def central_difference(f, x, h, order: int = 1, points: int = 9):
    """High-order central difference of ``f`` at ``x`` (``f`` vectorised over ``x``)."""
    k = np.arange(points) - points // 2
    w = fornberg_weights(order, k)
    return sum(wi * f(x + ki * h) for wi, ki in zip(w, k, strict=True)) / h**order


def complex_step(f, x, h: float = 1e-30):
    """df/dx by the complex step (exact to rounding) for ``f`` analytic in ``x``."""
    return np.imag(f(x + 1j * h)) / h


def brute_max(fun, fine: float = 1e-6, coarse: float = 1e-4, keep: int = 4) -> float:
    """Largest value of a cycle signal ``fun(theta)`` by brute force, to ``fine`` [rad].

    Every ``coarse`` rad over the cycle, then every ``fine`` rad within ``coarse`` of each
    of the ``keep`` best local maxima of that grid (a peak narrower than ``coarse`` could
    hide from it: 1e-4 rad is 0.006 deg, far below the width of any process-load peak).
    """
    t = np.arange(0.0, 2 * np.pi, coarse)
    y = np.real(fun(t))
    loc = np.flatnonzero((y >= np.roll(y, 1)) & (y >= np.roll(y, -1)))
    best = float(np.max(y))
    for i in loc[np.argsort(y[loc])[-keep:]]:
        best = max(best, float(np.max(np.real(fun(np.arange(t[i] - coarse, t[i] + coarse, fine))))))
    return best


def assert_peak(reported, brute, what=""):
    """A reported peak is the continuous extreme: never below the brute-force search of
    :func:`brute_max`, and above it by no more than that search's step can hide."""
    assert -1e-12 <= (reported - brute) / abs(brute) <= 1e-8, (what, reported, brute)


def fd(f, x, scale, h=1e-6):
    """Central differences of ``f`` at ``x``, the step ``h`` times each variable's ``scale``."""
    cols = []
    for i in range(x.size):
        dx = np.zeros_like(x)
        dx[i] = h * scale[i]
        cols.append((np.asarray(f(x + dx)) - np.asarray(f(x - dx))) / (2 * dx[i]))
    return np.stack(cols, axis=-1)


# ----- the dynamics tests' drive (test_dynamics, test_derivatives, test_problem) -----------
MASSES = Masses(
    crank=6.0,
    rod=3.5,
    slide=40.0,
    flywheel=1.5,
    crank_com=0.3,
    rod_com=0.45,
    rod_ref_length=0.2,
    crank_ref_length=0.05,
)
FRICTION = Friction(
    main_bearing=0.03,
    crank_pin=0.04,
    wrist_pin=0.05,
    guide=0.08,
    main_bearing_radius=0.04,
    crank_pin_radius=0.03,
    wrist_pin_radius=0.02,
)
BLANK = BlankingLoad(30e3, 0.002, 0.008, reverse=0.1)
DRAW = DrawingLoad(8e3, 0.025)

# ----- the design problem's press (test_problem, test_sensitivity, test_pareto) -----------
RPM = np.pi / 30
STATIONS = [
    Station(BlankingLoad(8e3, 0.0015, 0.004), 0),
    Station(BlankingLoad(12e3, 0.0015, 0.004, reverse=0.1), 1),
    Station(DrawingLoad(2.5e3, 0.012), 2),
]
ALL = [
    ConstraintSpec("rod_ratio_min", 3.0),
    ConstraintSpec("stroke_tolerance", 0.01),
    ConstraintSpec("assembly_margin_min", 0.05),
    ConstraintSpec("pressure_angle_max", np.radians(20)),
    ConstraintSpec("impact_speed_max", 0.5),
    ConstraintSpec("feed_window_min", np.radians(180), height=0.01),
    ConstraintSpec("rated_force_min", 10e3, torque_capacity=800.0),
    ConstraintSpec("load_under_curve", 1.0, torque_capacity=800.0),
    ConstraintSpec("torque_max", 500.0),
    ConstraintSpec("bearing_force_max", 40e3),
]


def base(**kw):
    """The three-station press of the design-problem tests (keywords override the design)."""
    return Press(
        **(dict(r=0.05, l=0.2, e=0.006, omega=250 * RPM, phi=0.2) | kw),
        stations=STATIONS,
        masses=MASSES,
        friction=FRICTION,
    )


# ----- a reduced study (test_cli, test_pareto) --------------------------------------------
# two free variables, one station, a 2-objective epsilon front of 3 points
TINY = """\
name = "tiny"
[drive]
r = "50 mm"
l = "200 mm"
e = "6 mm"
speed = "250 rpm"
[masses]
crank = "2.5 kg"
rod = "1.8 kg"
slide = "12 kg"
flywheel = "0.35 kg*m^2"
crank_ref_length = "50 mm"
rod_ref_length = "200 mm"
rod_exponent = 2.0
[friction]
crank_pin = 0.03
guide = 0.05
crank_pin_radius = "18 mm"
[[stations]]
name = "blank"
load = { kind = "blanking", peak_force = "12 kN", thickness = "1.5 mm", contact_height = "4 mm" }
[objectives]
weights = { delta_a = 1.0, p_loss = 1.0 }
[constraints.rod_ratio_min]
bound = 3.0
[design.l]
bounds = ["150 mm", "400 mm"]
[design.e]
bounds = ["0 mm", "10 mm"]
[pareto]
method = "epsilon"
points = 3
objectives = ["delta_a", "p_loss"]
[sensitivity]
parameters = ["masses.slide"]
"""


# ----- a minimal study and the shipped ones (test_study, test_plausibility) ---------------
MINIMAL = """\
name = "mini"
[drive]
kind = "crank_slider"
r = "50 mm"
l = "200 mm"
e = "6 mm"
speed = "250 rpm"
phi = "0 deg"
[masses]
slide = "12 kg"
[[stations]]
name = "blank"
load = { kind = "blanking", peak_force = "12 kN", thickness = "1.5 mm", contact_height = "4 mm" }
[constraints.rod_ratio_min]
bound = 3.0
[design.r]
bounds = ["45 mm", "55 mm"]
[design.l]
bounds = ["150 mm", "300 mm"]
"""

#: the study files that ship with pressopt
STUDIES = sorted((ROOT / "studies").glob("*.toml")) + [
    ROOT / "studies" / "recordings" / "bench_study.toml"
]


def replace_line(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


# ----- report pages (test_report, test_validation) ----------------------------------------
def plotly_specs(text):
    """The (id, data, layout) of every Plotly.newPlot call of a report page."""
    out = []
    for m in re.finditer(
        r'<script>\(function\(\)\{var s=(.*?);Plotly\.newPlot\("([^"]+)"', text, re.S
    ):
        spec = json.loads(m.group(1).replace("<\\/", "</"))
        out.append((m.group(2), spec["data"], spec["layout"]))
    return out
