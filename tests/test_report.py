"""The HTML report (pressopt.report): page structure, and the page in a real headless Chromium.

Structure tests parse the written page. The browser test drives Chromium through the
DevTools protocol over ``--remote-debugging-pipe`` (tests/browser.py): the page must load
from ``file://`` with no console error and no request other than itself, every plot
must render, a real mouse click on a front point must update the detail plots, and a
screenshot must not be blank. It is skipped, saying why, when Chromium is not installed
(Debian: ``apt-get install chromium``; or set ``PRESSOPT_CHROMIUM`` to the binary).
"""

from __future__ import annotations

import base64
import json
import re
import struct
import time
import zlib
from dataclasses import dataclass

import numpy as np
import pytest
from browser import DevTools, chromium, console_errors, needs_chromium, open_report
from helpers import assert_peak, brute_max, paper_study, plotly_specs

from pressopt.design.problem import ConstraintSpec, DesignProblem, DesignSpace, Variable
from pressopt.model.press import Press
from pressopt.report import ReportContext, paper_figures, render, write_report
from pressopt.report.html import FRONT_BLOB_ID

RPM = np.pi / 30
# the source study's assumed masses, friction and stations (studies/paper.toml)
_PAPER = paper_study().press()
MASSES, FRICTION, STATIONS = _PAPER.masses, _PAPER.friction, list(_PAPER.stations)
TORQUE_CAPACITY = 600.0  # N m
SECTIONS = (
    "summary",
    "design",
    "motion",
    "torque",
    "forces",
    "loads",
    "energy",
    "convergence",
    "pareto",
    "sensitivity",
    "paper",
    "provenance",
)


@dataclass
class Sensitivity:  # a record as an object: the report reads fields duck-typed
    name: str
    active: bool
    multiplier: float
    sentence: str
    predicted: float | None
    resolved: float | None


class FakeFront:
    """A ParetoFront-like object: X, F (SI), status, knee(), hypervolume()."""

    def __init__(self, problem, X, failed=()):
        self.X = np.asarray(X, dtype=float)
        self.F = np.array(
            [
                [problem.objective_values(x)[k] for k in ("delta_a", "delta_v", "p_loss")]
                for x in self.X
            ]
        )
        self.status = ["failed" if i in failed else "converged" for i in range(len(X))]
        self.results = None
        for i in failed:
            self.F[i, 2] = np.nan if i == failed[-1] else self.F[i, 2]

    def knee(self):
        return 2

    def hypervolume(self):
        return 0.5


def _problem():
    base = Press(
        r=0.05,
        l=0.2,
        e=0.006,
        omega=250 * RPM,
        phi=np.radians(10),
        stations=STATIONS,
        masses=MASSES,
        friction=FRICTION,
    )
    space = DesignSpace(
        [
            Variable("r", 0.045, 0.055),
            Variable("l", 0.16, 0.25),
            Variable("e", 0.0, 0.01, fixed=True),
            Variable("omega", 200 * RPM, 300 * RPM, fixed=True),
            Variable("phi", 0.0, np.radians(30), fixed=True),
        ]
    )
    cons = [
        ConstraintSpec("rod_ratio_min", 3.0),
        ConstraintSpec("stroke_tolerance", 0.05),
        ConstraintSpec("load_under_curve", 1.0, torque_capacity=TORQUE_CAPACITY),
    ]
    return DesignProblem(
        base, space, weights={"delta_a": 1.0, "delta_v": 0.5, "p_loss": 1.0}, constraints=cons
    )


@pytest.fixture(scope="module")
def context():
    from pressopt.scp import solve

    prob = _problem()
    x0 = prob.space.vector(prob.base)
    opt = solve(prob.to_scp(), x0, max_iter=30)
    rr, ll = np.meshgrid(np.linspace(0.046, 0.054, 3), np.linspace(0.17, 0.25, 3))
    X = np.column_stack([rr.ravel(), ll.ravel()])
    front = FakeFront(prob, X, failed=(7, 8))
    sens = [
        Sensitivity(
            "stroke_tolerance",
            True,
            -1.5,
            "relaxing the 5 % stroke limit to 5.5 % lowers f by 0.0075",
            -0.0075,
            -0.0074,
        ),
        {
            "name": "rod_ratio_min",
            "active": False,
            "multiplier": 0.0,
            "sentence": "l/r >= 3 is not active",
            "predicted": 0.0,
            "resolved": None,
        },
    ]
    elast = [
        {"variable": v, "metric": m, "value": float(i - j), "at": at}
        for at in ("baseline", "optimum")
        for i, v in enumerate(("r", "l"))
        for j, m in enumerate(("delta_a", "p_loss", "peak_torque"))
    ]
    screening = [
        {"variable": v, "metric": m, "mu_star": 1.0 + i, "sigma": 0.5 * i}
        for i, v in enumerate(("r", "l"))
        for m in ("delta_a", "p_loss")
    ]
    return ReportContext(
        study_name="reduced paper study",
        study_hash="ab" * 32,
        version="0.1.0",
        study_text='name = "reduced"\n[design]\nr = "50 mm"  # <not html>\n',
        problem=prob,
        baseline_x=x0,
        optimum=opt,
        front=front,
        sensitivity=sens,
        elasticities=elast,
        screening=screening,
        paper_figures=paper_figures(prob, x0, opt.x),
        torque_capacity=TORQUE_CAPACITY,
    )


@pytest.fixture(scope="module")
def page(context, tmp_path_factory):
    path = write_report(tmp_path_factory.mktemp("report"), context)
    return path, path.read_text(encoding="utf-8")


def _without_plotly_js(text):
    start = text.index('<script id="plotly-js">')
    end = text.index("</script>", start)
    return text[:start] + text[end:]


def _decoded(v):
    """JSON with plotly's base64 typed arrays (``{"dtype": "f4", "bdata": ...}``) as lists."""
    if isinstance(v, list):
        return [_decoded(x) for x in v]
    if isinstance(v, dict):
        if "bdata" in v and "dtype" in v:
            a = np.frombuffer(base64.b64decode(v["bdata"]), dtype="<" + v["dtype"])
            return (
                a.reshape([int(n) for n in str(v["shape"]).split(",")]).tolist()
                if "shape" in v
                else a.tolist()
            )
        return {k: _decoded(x) for k, x in v.items()}
    return v


def _blob(text):
    m = re.search(
        rf'<script type="application/json" id="{FRONT_BLOB_ID}">(.*?)</script>', text, re.S
    )
    assert m, "the front's JSON blob is missing"
    return _decoded(json.loads(m.group(1)))


# ----- structure ------------------------------------------------------------------------
def test_report_has_every_section_and_is_one_file(page):
    path, text = page
    assert path.name == "report.html"
    for sid in SECTIONS:
        assert f'<section id="{sid}">' in text, sid
        assert f'href="#{sid}"' in text, f"table of contents lacks {sid}"
    assert "pressopt 0.1.0" in text and "ab" * 32 in text  # version and study hash
    assert "&lt;not html&gt;" in text  # the study text is escaped


def test_plotly_is_embedded_once_and_nothing_is_fetched(page):
    from pressopt.report.html import plotly_js

    _, text = page
    js = plotly_js()
    assert text.count(js[:200]) == 1 and js in text
    assert text.count('<script id="plotly-js">') == 1
    rest = _without_plotly_js(text)
    assert "plotly.js v" not in rest  # no second copy
    # nothing that makes the browser fetch: no remote src/href, CSS imports, fonts or MathJax
    assert not re.search(r'(?:src|href)\s*=\s*["\']?\s*(?:https?:)?//', rest, re.I)
    assert not re.search(r"@import|url\(\s*['\"]?(?:https?:)?//|@font-face", rest, re.I)
    assert "mathjax" not in rest.lower()
    assert not re.search(r"<(?:link|iframe|img|object|embed)\b", rest, re.I)


def test_report_embeds_a_small_plotly_with_every_trace_type_it_draws(page):
    """The bundle of static/ (scatter, bar, heatmap, scatter3d, parcoords: 1.9 of the full
    4.8 MB), curves as float32 typed arrays, the template once: the paper study's report
    went from 7.0 MB to about 3 MB."""
    import fnmatch
    import tomllib
    from pathlib import Path

    import plotly.offline

    from pressopt.report.html import BUNDLED_TRACES, PLOTLY_BUNDLE, plotly_js

    _, text = page
    js = plotly_js()
    assert js == PLOTLY_BUNDLE.read_text(encoding="utf-8")
    major = plotly.offline.get_plotlyjs_version().split(".")[0]
    assert re.search(rf"\* plotly\.js \(pressopt bundle[^)]*\) v{major}\.\d+\.\d+", js[:300])
    assert len(js) < 0.45 * len(plotly.offline.get_plotlyjs())
    root = Path(__file__).resolve().parents[1]
    entry = (root / "tools" / "plotly-bundle" / "entry.js").read_text()
    built = {"scatter", *re.findall(r"require\('plotly\.js/lib/(\w+)'\)", entry)} - {"core"}
    assert built == set(BUNDLED_TRACES)
    specs = plotly_specs(text)
    drawn = {t.get("type", "scatter") for _, data, _ in specs for t in data}
    assert drawn <= set(BUNDLED_TRACES), drawn - set(BUNDLED_TRACES)
    # the wheel carries the bundle, its licence and its README
    pyproject = tomllib.loads((root / "pyproject.toml").read_text())
    patterns = pyproject["tool"]["setuptools"]["package-data"]["pressopt.report"]
    shipped = {f.name for f in PLOTLY_BUNDLE.parent.iterdir()}
    assert {PLOTLY_BUNDLE.name, "README.md", "LICENSE-plotly.js.txt"} <= shipped
    for name in shipped:
        assert any(fnmatch.fnmatch(f"static/{name}", p) for p in patterns), name
    # the data: float32 curves, no template in the figures (written once in the head)
    rest = _without_plotly_js(text)
    assert '"dtype":"f8"' not in rest and '"dtype":"f4"' in rest
    assert all("template" not in layout for _, _, layout in specs)
    assert rest.count("var PRESSOPT_TEMPLATE=") == 1
    assert len(rest.encode()) < 1.2e6, len(rest.encode())  # 0.94 MB (1.8 MB with f8, templates)
    assert len(text.encode()) < 3.5e6, len(text.encode())  # 2.8 MB (6.6 MB)


def test_another_major_plotly_js_gets_its_own_full_bundle(monkeypatch):
    """Figures written for another major version of plotly.js embed the plotly package's
    own bundle: the small one could lack attributes of that version."""
    import plotly.offline

    from pressopt.report import html

    monkeypatch.setattr(plotly.offline, "get_plotlyjs_version", lambda: "99.0.0")
    html.plotly_js.cache_clear()
    try:
        assert html.plotly_js() == plotly.offline.get_plotlyjs()
    finally:
        html.plotly_js.cache_clear()


def test_figures_have_units_on_every_axis(page):
    _, text = page
    specs = plotly_specs(text)
    ids = [s[0] for s in specs]
    assert len(ids) == len(set(ids)) == int(re.search(r'data-figures="(\d+)"', text).group(1))
    assert {
        "fig-motion",
        "fig-torque",
        "fig-forces",
        "fig-loads",
        "fig-energy",
        "fig-convergence",
        "fig-front-3d",
        "fig-front-2d",
        "fig-front-parallel",
        "fig-detail-motion",
        "fig-detail-torque",
        "fig-detail-forces",
        "fig-elasticity-0",
        "fig-elasticity-1",
        "fig-screening",
    } <= set(ids)
    unit = re.compile(r"\[[^\]]+\]")
    for fid, data, layout in specs:
        used, names = set(), set()
        for t in data:
            if t.get("type") == "parcoords":
                assert all(unit.search(d["label"]) for d in t["dimensions"]), fid
            elif t.get("type") == "scatter3d":
                used |= {("scene", a) for a in ("xaxis", "yaxis", "zaxis")}
            else:
                axes = {
                    "x": "xaxis" + t.get("xaxis", "x")[1:],
                    "y": "yaxis" + t.get("yaxis", "y")[1:],
                }
                used |= {("", a) for a in axes.values()}
                # an axis whose ticks are names (designs, quantities) is a category axis
                names |= {
                    a
                    for k, a in axes.items()
                    if t.get("type") in ("bar", "heatmap")
                    and isinstance(t.get(k), list)
                    and all(isinstance(v, str) for v in t[k])
                }
        for scene, axis in used:
            ax = (layout[scene] if scene else layout).get(axis, {})
            title = ax.get("title", {}).get("text") or ""
            if axis in names:  # no quantity: no made-up unit such as "design [1]"
                assert "[1]" not in title, f"{fid} {axis} is a category axis: {title!r}"
            else:
                assert unit.search(title), f"{fid} {scene}{axis} has no unit: {title!r}"


def test_tables_give_units_and_convert_from_si(page):
    _, text = page
    design = text[text.index('<section id="design">') : text.index('<section id="motion">')]
    assert "<th>unit</th>" in design and "<th>change [%]</th>" in design
    row = re.search(r"<td>crank radius r</td><td>mm</td><td class=\"num\">([^<]+)</td>", design)
    assert row and row.group(1) == "50.00"  # 0.05 m shown as 50.00 mm
    assert re.search(r"<td>crank speed ω</td><td>rpm</td><td class=\"num\">250.0</td>", design)
    assert re.search(r"<td>peak main-bearing force</td><td>kN</td>", design)
    for th in re.findall(r"<th>([^<]*)</th>", _without_plotly_js(text)):
        if any(w in th for w in ("μ*", "σ", "multiplier", "Δf")):
            assert "[" in th, th


def test_round_off_is_not_plotted(context):
    """A value within round-off of a bound is the bound, and zero among larger values is
    zero: the parallel coordinates' e axis ran from 1.0155e-13 mm (the solver's e = 0)."""
    from pressopt.report import figures as F

    prob = context.problem
    x = context.baseline_x.copy()
    x[1] = prob.space.free[1].upper * (1 - 1e-15)  # l at its upper bound, up to round-off
    assert F.design_values(prob, x)["l"] == 250.0
    free = [("r", "crank radius r", "mm"), ("e", "eccentricity e", "mm")]
    points = [
        {
            "ok": True,
            "kind": "front",
            "design": {"r": 49.5 + 0.01 * i, "e": e},
            "objectives": {"delta_a": 35.0 + i, "delta_v": 0.2, "p_loss": 60.0 + i},
        }
        for i, e in enumerate((12.0, 1.0155e-13, 0.0, 12.0, 3.0))
    ]
    fig = F.parallel_figure(points, free)
    dims = {d.label: np.asarray(d.values) for d in fig.data[0].dimensions}
    np.testing.assert_array_equal(dims["e [mm]"], [12.0, 0.0, 0.0, 12.0, 3.0])
    np.testing.assert_array_equal(dims["r [mm]"], [49.5, 49.51, 49.52, 49.53, 49.54])
    # a column of one value (the speed at its bound) gets an axis with round ends
    for p in points:
        p["design"]["omega"] = 237.5 * (1 + 1e-12)
    fig = F.parallel_figure(points, [("omega", "crank speed ω", "rpm")])
    assert list(fig.data[0].dimensions[0].range) == [220.0, 250.0]


def test_round_off_in_the_sensitivity_tables_is_zero(context):
    """An inactive limit's multiplier (-3.7e-16) and a screening mu* of 1.1e-16 among
    mu* of order 0.1 are zero up to round-off: the tables say 0."""
    sens = [
        {
            "name": "rod_ratio_min",
            "active": False,
            "multiplier": -3.714e-16,
            "sentence": "inactive",
            "predicted": -2.228e-17,
            "resolved": -4.441e-16,
        },
        {
            "name": "stroke_tolerance",
            "active": True,
            "multiplier": -2.583,
            "sentence": "active",
            "predicted": -5.166e-4,
            "resolved": -5.166e-4,
        },
    ]
    scr = [
        {"variable": v, "metric": "delta_v", "mu_star": m, "sigma": sg}
        for v, m, sg in (("l", 0.1263, 0.05109), ("omega", 1.145e-16, 1.271e-16))
    ]
    text = render(
        ReportContext(
            study_name="s",
            study_hash="5" * 64,
            version="0.1.0",
            problem=context.problem,
            baseline_x=context.baseline_x,
            optimum=context.optimum,
            sensitivity=sens,
            screening=scr,
        )
    )
    sec = text[text.index('<section id="sensitivity">') : text.index('<section id="provenance">')]
    cells = re.findall(r'<td class="num">([^<]*)</td>', sec)
    assert not [c for c in cells if re.search(r"e−1[2-9]", c)], cells
    row = re.search(
        r"<td>rod ratio l/r</td><td>[^<]*</td><td>no</td>((?:<td[^>]*>[^<]*</td>){3})", sec
    )
    assert row and re.findall(r">([^<]*)<", row.group(1))[::2] == ["0", "0", "0"], row
    assert "−5.166e−04" in sec and "0.1263" in sec  # real values stay


def test_convergence_lists_times_and_counts_apart(page):
    """The solver's counts (QP solves, fallbacks) are not listed under time [s]."""
    from pressopt.scp.solver import TIMING_COUNTS

    _, text = page
    sec = text[text.index('<section id="convergence">') : text.index('<section id="pareto">')]
    times = re.search(r"<td>time \[s\]</td><td>([^<]*)</td>", sec).group(1)
    counts = re.search(r"<td>counts</td><td>([^<]*)</td>", sec).group(1)
    assert "total" in times and "model" in times
    for key in TIMING_COUNTS:
        assert key not in times and re.search(rf"{key} \d+(,|$)", counts), key


def test_front_blob_parses_and_holds_each_points_curves(page, context):
    _, text = page
    blob = _blob(text)
    n = len(context.front.X)
    front_pts = [p for p in blob["points"] if p["kind"] == "front"]
    assert len(front_pts) == n
    assert blob["knee"] == 2 and blob["initial"] == 2
    assert blob["chosen"] is not None and blob["points"][blob["chosen"]]["kind"] in (
        "front",
        "chosen",
    )
    p = blob["points"][4]
    angle = np.array(p["curves"]["angle"])
    assert angle[0] == 0 and angle[-1] == 360 and np.all(np.diff(angle) > 0)
    assert np.max(np.diff(angle)) <= 2 + 1e-9 and np.min(np.diff(angle)) < 0.6  # fine at BDC
    for key in ("s", "v", "a", "j", "torque", "bearing"):
        assert len(p["curves"][key]) == angle.size, key
    assert len(p["curves"]["rod"]) == len(STATIONS)
    # the design in display units: mm
    np.testing.assert_allclose(
        [p["design"]["r"], p["design"]["l"]], context.front.X[4] * 1e3, rtol=1e-6
    )
    # a failed point is kept and reported, not dropped
    assert [q["ok"] for q in front_pts].count(False) == 2
    assert "Points the solver did not verify" in text
    # the curves are the model's, in mm
    prob = context.problem
    s = prob.press(context.front.X[4]).kinematics(np.radians(angle)).s * 1e3
    np.testing.assert_allclose(p["curves"]["s"], s, rtol=1e-5, atol=1e-6)


def test_sensitivity_and_paper_tables(page):
    _, text = page
    sens = text[text.index('<section id="sensitivity">') : text.index('<section id="paper">')]
    assert "relaxing the 5 % stroke limit to 5.5 % lowers f by 0.0075" in sens  # object record
    assert "l/r &gt;= 3 is not active" in sens  # dict record
    paper = text[text.index('<section id="paper">') : text.index('<section id="provenance">')]
    row = re.search(
        r"<td>stroke, initial design \(section 3\)</td><td class=\"num\">96"
        r"</td><td class=\"num\">(100\.\d+)</td><td>mm</td><td>no</td>",
        paper,
    )
    assert row, "the paper's 96 mm stroke must be shown as not reproduced"
    assert "units slip" in paper


def test_reported_peaks_are_refined_not_sampled(page, context):
    """The tables' peaks are the continuous ones (a 1e-6 rad brute-force search), and the
    source-figures table gives the numbers of the design tables for the same design."""
    from pressopt.report.html import num
    from pressopt.report.paper import PAPER_DESIGNS

    _, text = page
    prob = context.problem
    p = prob.press(context.baseline_x)
    design = text[text.index('<section id="design">') : text.index('<section id="motion">')]
    for label, fun, k in (
        ("peak crank torque", lambda t: p.response(t).torque, 1.0),
        ("peak main-bearing force", lambda t: p.response(t).main_bearing_load, 1e-3),
    ):
        cell = re.search(
            rf"<td>{label}</td><td>[^<]*</td><td class=\"num\">([^<]+)</td>", design
        ).group(1)
        assert cell == num(brute_max(fun) * k), label
    rows = {r["quantity"]: r for r in paper_figures(prob)}
    for name, d in PAPER_DESIGNS.items():
        q = prob.base.with_(**d)
        bearing = brute_max(lambda t, q=q: q.response(t).main_bearing_load) * 1e-3
        assert_peak(rows[f"max main-bearing reaction, {name} (Table 2)"]["computed"], bearing)
        rod = (
            max(
                brute_max(lambda t, q=q, k=k: -q.response(t).stations[k].rod_force)
                for k in range(len(q.stations))
            )
            * 1e-3
        )
        key = f"peak rod compression, {name} (section 4)"
        assert_peak(rows[key]["computed"], rod, key)
        # the same numbers as the design tables: the problem's metrics of that design
        sub = prob.with_(base=q, normalisation=prob.normalisation)
        m = sub.metrics(sub.space.vector(q))
        assert rows[f"velocity non-uniformity K_v, {name} (Table 2)"]["computed"] == m["delta_v"]
        assert rows[f"acceleration irregularity K_a, {name} (section 3)"]["computed"] == m["K_a"]


def _lead(text):
    sec = text[text.index('<section id="summary">') : text.index('<section id="design">')]
    lead = re.search(r'<p class="lead">(.*?)</p>', sec, re.S)
    assert lead and sec.index(lead.group(0)) < sec.index("<ul>"), "the summary's first line"
    return re.sub(r"<[^>]+>", "", lead.group(1)), sec


def test_summary_first_says_what_the_design_achieves(page, context):
    """The first line in a designer's words: the objectives and peaks against the baseline;
    the solver's status and KKT residuals below it."""
    from pressopt.report.html import num

    _, text = page
    lead, sec = _lead(text)
    m0, m1 = (context.problem.metrics(x) for x in (context.baseline_x, context.optimum.x))
    assert lead.startswith("The optimised design lowers the peak slide acceleration by ")
    assert f"({num(m0['delta_a'])} to {num(m1['delta_a'])} m/s²)" in lead
    assert f"({num(m0['p_loss'])} to {num(m1['p_loss'])} J)" in lead
    assert "keeps to every limit" in lead and "peak crank torque" in lead
    assert "KKT" not in lead and "objective f" not in lead
    assert "Solver: status <b>CONVERGED</b> (success)" in sec


def test_an_infeasible_result_is_the_best_found_and_names_its_violations(context):
    from types import SimpleNamespace

    from pressopt.report import figures as F
    from pressopt.report.html import num
    from pressopt.scp import Status

    prob = context.problem
    x = np.array([0.055, 0.16])  # l/r = 2.91 < 3, the stroke 10 % over the baseline's
    bad = SimpleNamespace(
        x=x, fun=2.0, status=Status.MAX_ITER, success=False, message="iteration limit", nit=30
    )
    text = render(
        ReportContext(
            study_name="infeasible",
            study_hash="3" * 64,
            version="0.1.0",
            problem=prob,
            baseline_x=context.baseline_x,
            optimum=bad,
        )
    )
    lead, _ = _lead(text)
    assert lead.startswith("No design found that keeps to every limit: the best found violates")
    violated = [r for r in F.constraint_rows(prob, x) if r["violated"]]
    assert {r["kind"] for r in violated} == {"rod_ratio_min", "stroke_tolerance"}
    for r in violated:
        unit = "" if r["unit"] == "1" else " " + r["unit"]
        assert f"{r['name']} {num(r['bound'])}{unit} by {num(-r['slack'])}{unit}" in lead, r
    body = _without_plotly_js(text)
    assert "<h2>Design: baseline and best found (infeasible)</h2>" in body
    assert "<th>best found (infeasible)</th>" in body and "<th>optimum</th>" not in body
    names = {t.get("name") for _, data, _ in plotly_specs(text) for t in data}
    assert "best found (infeasible)" in names and "optimum" not in names
    # failed but within every limit: not an optimum either
    near = context.baseline_x * (1 + 1e-3)
    text = render(
        ReportContext(
            study_name="failed",
            study_hash="4" * 64,
            version="0.1.0",
            problem=prob,
            baseline_x=context.baseline_x,
            optimum=SimpleNamespace(
                x=near, status=Status.STEP_TOO_SMALL, success=False, message="step"
            ),
        )
    )
    assert _lead(text)[0].startswith("The solver could not verify an optimum. The best found")
    assert "<th>best found (not converged)</th>" in text and "<th>optimum</th>" not in text


def test_absent_parts_leave_their_sections_out(context, tmp_path):
    ctx = ReportContext(
        study_name="baseline only",
        study_hash="0" * 64,
        version="0.1.0",
        problem=context.problem,
        baseline_x=context.baseline_x,
    )
    text = write_report(tmp_path / "only.html", ctx).read_text(encoding="utf-8")
    for sid in ("summary", "design", "motion", "torque", "forces", "loads", "energy", "provenance"):
        assert f'<section id="{sid}">' in text
    for sid in ("convergence", "pareto", "sensitivity", "paper"):
        assert f'<section id="{sid}">' not in text
    assert FRONT_BLOB_ID not in text
    # the torque capacity of the load_under_curve constraint draws the allowable force
    assert "allowable force M/|ds/dψ|, baseline" in text
    with pytest.raises(ValueError, match="path or a context.output_dir"):
        write_report(None, ctx)


def test_render_is_plain_html_text(context):
    text = render(
        ReportContext(
            study_name="x<y",
            study_hash="1",
            version="0.1.0",
            problem=context.problem,
            baseline_x=context.baseline_x,
        )
    )
    assert text.startswith("<!DOCTYPE html>") and "x&lt;y" in text


# ----- the page in headless Chromium -----------------------------------------------------
def png_colours(data: bytes) -> int:
    """Distinct colours of an 8-bit RGB(A) PNG (stdlib decoder: zlib and the 5 filters)."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, w = 8, b"", 0
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos : pos + 8])
        chunk = data[pos + 8 : pos + 8 + n]
        if kind == b"IHDR":
            w, h, depth, ctype = struct.unpack(">IIBB", chunk[:10])
            assert depth == 8 and ctype in (2, 6), (depth, ctype)
            bpp = 3 if ctype == 2 else 4
        elif kind == b"IDAT":
            idat += chunk
        pos += 12 + n
    raw = zlib.decompress(idat)
    stride = w * bpp
    prev = bytearray(stride)
    colours = set()
    for y in range(h):
        f, line = (
            raw[y * (stride + 1)],
            bytearray(raw[y * (stride + 1) + 1 : (y + 1) * (stride + 1)]),
        )
        for i in range(stride):
            a = line[i - bpp] if i >= bpp else 0
            b, c = prev[i], (prev[i - bpp] if i >= bpp else 0)
            if f == 1:
                line[i] = (line[i] + a) & 255
            elif f == 2:
                line[i] = (line[i] + b) & 255
            elif f == 3:
                line[i] = (line[i] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        if y % 4 == 0:
            colours.update(bytes(line[i : i + 3]) for i in range(0, stride, bpp * 2))
        prev = line
    return len(colours)


NAV_PROBLEMS = """(() => {
  const lis = Array.from(document.querySelectorAll('nav li'));
  const box = lis.map(li => li.getBoundingClientRect());
  const nav = document.querySelector('nav ol').getBoundingClientRect();
  const bad = [];
  const hit = (a, b) => a.left < b.right - 0.5 && b.left < a.right - 0.5
    && a.top < b.bottom - 0.5 && b.top < a.bottom - 0.5;
  lis.forEach((li, i) => {
    const s = getComputedStyle(li);
    // a list marker outside the item's box runs into the item before it
    if (s.listStyleType !== 'none' && s.listStylePosition !== 'inside') bad.push('marker ' + i);
    const a = li.querySelector('a').getBoundingClientRect();
    if (a.left < box[i].left - 0.5 || a.right > box[i].right + 0.5) bad.push('link ' + i);
    if (box[i].left < nav.left - 0.5 || box[i].right > nav.right + 0.5) bad.push('nav ' + i);
    for (let j = i + 1; j < lis.length; j++) if (hit(box[i], box[j])) bad.push(i + '/' + j);
  });
  return {n: lis.length, bad: bad,
          numbers: lis.map(li => getComputedStyle(li, '::before').content)};
})()"""


CLICK_TARGET = """(() => {
  const gd = document.getElementById('fig-front-2d');
  gd.scrollIntoView({block: 'center'});
  const xa = gd._fullLayout.xaxis, ya = gd._fullLayout.yaxis;
  const box = gd.getBoundingClientRect();
  const pts = [];
  gd._fullData.forEach((t, k) => {
    if (t.xaxis !== 'x') return;
    for (let i = 0; i < t.x.length; i++) pts.push({k, i, name: t.name,
      px: box.left + xa._offset + xa.l2p(t.x[i]), py: box.top + ya._offset + ya.l2p(t.y[i]),
      index: t.customdata ? t.customdata[i][0] : null});
  });
  const others = pts.filter(p => p.name !== 'front point');
  const cands = pts.filter(p => p.name === 'front point' && p.index !== %d);
  cands.forEach(p => {
    p.gap = Math.min(...others.map(o => Math.hypot(o.px - p.px, o.py - p.py)));
  });
  cands.sort((a, b) => b.gap - a.gap);
  return cands[0];
})()"""


@pytest.mark.slow
@needs_chromium
def test_report_in_headless_chromium(page):
    path, text = page
    n_figures = int(re.search(r'data-figures="(\d+)"', text).group(1))
    blob = _blob(text)
    url = path.resolve().as_uri()
    dt = DevTools(chromium())
    try:
        open_report(dt, url, n_figures)
        assert dt.js("document.querySelectorAll('.pressopt-figure').length") == n_figures
        # every trace drew something: SVG paths for 2-D plots, a canvas for WebGL ones
        assert dt.js("document.querySelectorAll('#fig-front-3d canvas').length") > 0
        assert dt.js("document.querySelectorAll('#fig-motion .scatterlayer .trace').length") == 8
        # the drive's animation: a frame moves the slide and keeps the traces' styles
        dt.js(
            "(() => { window.__turned = false; Plotly.animate('fig-drive', ['90'], {mode: "
            "'immediate', frame: {duration: 0, redraw: false}, transition: {duration: 0}})"
            ".then(() => { window.__turned = true; }); return 1; })()"
        )
        dt.wait("window.__turned === true", timeout=10)
        drive = dt.js(
            "(() => { const g = document.getElementById('fig-drive'); return {y: g.data[1].y[0],"
            " frame: g._transitionData._frameHash['90'].data[1].y[0], symbol: "
            "g.data[1].marker.symbol, mode: g.data[0].mode}; })()"
        )
        assert drive["y"] == pytest.approx(drive["frame"])
        assert drive["symbol"] == "square" and drive["mode"] == "lines+markers"
        # a real click on a front point in the first projection
        initial = blob["initial"]
        assert dt.js("document.body.getAttribute('data-selected-point')") == str(initial)
        target = dt.js(CLICK_TARGET % initial)
        assert target and target["gap"] > 12, target
        time.sleep(0.3)  # let scrolling settle, then read the position again
        target = dt.js(CLICK_TARGET % initial)
        dt.send(
            "Input.dispatchMouseEvent", {"type": "mouseMoved", "x": target["px"], "y": target["py"]}
        )
        hover = dt.wait(
            "Array.from(document.querySelectorAll('#fig-front-2d .hovertext'))"
            ".map(e => e.textContent).join(' ')",
            timeout=10,
        )
        assert f"front point {target['index']}" in hover  # the point's design, with units
        assert all(u in hover for u in ("crank radius r", "rod length l", " mm", " J")), hover
        chosen = target["index"]
        selected = f"document.body.getAttribute('data-selected-point') === '{chosen}'"
        # a click is press and release in one place; on a loaded machine (the suite on every
        # core) plotly may take the pair for a drag once: the same click again, at most 3
        for _ in range(3):
            for kind in ("mouseMoved", "mousePressed", "mouseReleased"):
                dt.send(
                    "Input.dispatchMouseEvent",
                    {
                        "type": kind,
                        "x": target["px"],
                        "y": target["py"],
                        "button": "left",
                        "clickCount": 1,
                    },
                )
                time.sleep(0.05)
            try:
                dt.wait(selected, timeout=5)
                break
            except TimeoutError:
                continue
        dt.wait(selected, timeout=5)
        got = dt.js("""(() => {
          const pick = (id, meta) => Array.from(document.getElementById(id).data
            .find(t => t.meta === meta).y);
          return {a: pick('fig-detail-motion', 'sel:a'),
                  x: Array.from(document.getElementById('fig-detail-motion').data
                    .find(t => t.meta === 'sel:a').x),
                  torque: pick('fig-detail-torque', 'sel:torque'),
                  rod: pick('fig-detail-forces', 'sel:rod:1'),
                  label: document.getElementById('front-detail-label').textContent,
                  rows: document.getElementById('front-detail-design').rows.length};
        })()""")
        want = blob["points"][chosen]["curves"]
        np.testing.assert_allclose(got["a"], want["a"])
        np.testing.assert_allclose(got["torque"], want["torque"])
        np.testing.assert_allclose(got["rod"], want["rod"][1])
        assert blob["points"][chosen]["design"] != blob["points"][initial]["design"]
        np.testing.assert_allclose(got["x"], want["angle"])
        assert got["label"].startswith(f"front point {chosen} ")
        assert got["rows"] == len(blob["variables"]) + 3
        # a screenshot that is not blank
        dt.js("window.scrollTo(0, 0)")
        shot = base64.b64decode(dt.send("Page.captureScreenshot", {"format": "png"})["data"])
        assert png_colours(shot) > 32
        # the table of contents: numbered links that never overlap, wide and narrow
        for width in (1280, 800):
            dt.send(
                "Emulation.setDeviceMetricsOverride",
                {"width": width, "height": 900, "deviceScaleFactor": 1, "mobile": False},
            )
            nav = dt.js(NAV_PROBLEMS)
            assert nav["n"] == len(SECTIONS) and not nav["bad"], (width, nav)
            assert all("counter" in c for c in nav["numbers"]), nav  # numbered in the box
        time.sleep(0.2)
        dt.send("Runtime.evaluate", {"expression": "1"})  # collect the last events
    finally:
        dt.close()
    errors = console_errors(dt.events)
    assert not errors, errors
    requests = [
        e["params"]["request"]["url"]
        for e in dt.events
        if e.get("method") == "Network.requestWillBeSent"
    ]
    assert url in requests
    fetched = [u for u in requests if u != url and not u.startswith("data:")]
    assert not fetched, f"the page fetched {fetched}"


def test_renders_the_records_of_pareto_and_sensitivity(context, tmp_path):
    """The real result classes (pressopt.analysis.pareto and .sensitivity) render, duck-typed."""
    pareto = pytest.importorskip("pressopt.analysis.pareto")
    sensitivity = pytest.importorskip("pressopt.analysis.sensitivity")
    from pressopt.scp import Status

    prob, X = context.problem, context.front.X[:4]
    F = context.front.F[:4]
    n = len(X)
    front = pareto.ParetoFront(
        X=X,
        F=F,
        objectives=("delta_a", "delta_v", "p_loss"),
        method="weighted_sum",
        results=[None] * n,
        status=[Status.CONVERGED] * (n - 1) + [Status.MAX_ITER],
        messages=[""] * n,
        metrics=[{}] * n,
        targets=np.zeros((n, 3)),
        kinds=["anchor"] + ["weighted_sum"] * (n - 1),
        utopia=F.min(axis=0),
        nadir=F.max(axis=0),
        payoff=np.diag(F.min(axis=0)),
        nfev=np.ones(n, int),
        njev=np.ones(n, int),
        variables=prob.space.names,
        # a merged front: point 0 is the design of two solves (two weights)
        members=[(0, 4), (1,), (2,), (3,)],
        member_targets=[np.array([[1.0, 0, 0], [0.5, 0.5, 0]])] + [np.eye(3)[1:2]] * 3,
    )
    cons = sensitivity.ConstraintSensitivity(
        name="stroke_tolerance",
        kind="stroke_tolerance",
        bound=0.05,
        display_bound=5.0,
        display_unit="%",
        value=0.05,
        active=True,
        multiplier=-1.5,
        multipliers=(-1.5,),
        delta=0.005,
        predicted=-0.0075,
        sentence="relaxing the stroke tolerance lowers f",
        resolved=-0.0074,
        resolved_success=True,
        agreement=0.013,
        trust_region_bound=True,
    )
    par = sensitivity.ParameterSensitivity(
        name="masses.slide",
        unit="kg",
        value=12.0,
        derivative=0.05,
        elasticity=0.27,
        resolved=0.05,
        agreement=0.0,
    )
    speed = sensitivity.ParameterSensitivity(
        name="omega_min", unit="rad/s", value=25.0, derivative=0.1, elasticity=1.06
    )
    el = sensitivity.Elasticity(
        metric="delta_a",
        unit="m/s^2",
        value=40.0,
        gradient={"r": 1.0, "l": -1.0},
        elasticity={"r": 1.2, "l": -0.2},
        range_effect={"r": 0.1, "l": -0.1},
    )
    mi = sensitivity.MorrisIndex(
        metric="delta_a",
        variable="r",
        mu=1.0,
        mu_star=1.0,
        sigma=0.1,
        mu_star_conf=0.05,
        mu_star_rel=0.02,
    )
    ctx = ReportContext(
        study_name="records",
        study_hash="2" * 64,
        version="0.1.0",
        problem=prob,
        baseline_x=context.baseline_x,
        optimum=context.optimum,
        front=front,
        sensitivity=[cons],
        parameters=[par, speed],
        elasticities={"optimum": [el]},
        screening=[mi],
    )
    text = write_report(tmp_path, ctx).read_text(encoding="utf-8")
    blob = _blob(text)
    pts = [p for p in blob["points"] if p["kind"] == "front"]
    assert [p["status"] for p in pts] == ["CONVERGED"] * (n - 1) + ["MAX_ITER"]
    assert pts[0]["label"] == "front point 0 (anchor)" and not pts[-1]["ok"]
    assert blob["knee"] is None  # no successful result: no knee, and no error
    # the merged front: distinct points, each with every weight that led to it
    assert "4 distinct points from 5 solves" in text
    assert "<th>weights (delta_a, delta_v, p_loss)</th>" in text
    assert "<td>(1, 0, 0); (0.5, 0.5, 0)</td>" in text
    sens = text[text.index('<section id="sensitivity">') : text.index('<section id="provenance">')]
    assert "trust region binds: not a KKT multiplier" in sens
    assert "<td>stroke deviation |H − H₀|/H₀</td><td>5.000 %</td>" in sens
    assert re.search(r"<td>omega_min</td><td>rpm</td><td class=\"num\">238\.7</td>", sens)
    assert "fig-parameters" in sens and "fig-elasticity-0" in sens and "fig-screening" in sens
    assert "Elasticities (x / m) ∂m/∂x at the optimum" in sens


def test_a_trace_type_outside_the_bundle_gets_plotlys_full_bundle():
    """The feasibility maps' contour traces were drawn by none of the bundled types: the
    map figures stayed blank. Contour is bundled now, and a page with a type the bundle
    lacks embeds the full plotly.js of the plotly package instead of a broken figure."""
    import plotly.offline

    from pressopt.report.html import BUNDLED_TRACES, plotly_js

    ours = plotly_js(frozenset({"scatter", "contour"}))
    assert "contour" in BUNDLED_TRACES and "pressopt bundle" in ours[:200]
    full = plotly_js(frozenset({"scatter", "sankey"}))
    assert full == plotly.offline.get_plotlyjs() and len(full) > len(ours)


def test_mechanism_frames_carry_only_the_moving_coordinates():
    """Each frame of the mechanism animation holds the x and y of the moving traces (links
    and slide of each design; plotly.js keeps the traces' styles), and the first frame is
    the drawing the figure starts with."""
    from pressopt.report import figures as F

    prob = DesignProblem(
        Press(r=0.05, l=0.2, e=0.006, omega=26.0),
        DesignSpace([Variable("r", 0.045, 0.055), Variable("l", 0.15, 0.4)]),
    )
    x = prob.space.vector(prob.base)
    styles = ({"color": "#333", "dash": "dash"}, {"color": "#c00", "dash": "solid"})
    fig = F.mechanism_figure(
        prob, [("baseline", x, styles[0]), ("optimum", x * [1.02, 1.5], styles[1])], step=30.0
    )
    d = json.loads(fig.to_json())
    assert len(d["frames"]) == 12
    for fr in d["frames"]:
        assert fr["traces"] == [0, 1, 2, 3]
        assert all(set(t) == {"type", "x", "y"} for t in fr["data"])
    for k in range(4):
        for axis in ("x", "y"):
            assert d["frames"][0]["data"][k][axis] == d["data"][k][axis]
    # the slide of the first design sits on its guide line (x = e) at the rod's lower end,
    # 90 deg after TDC [mm]
    links, slide = d["frames"][3]["data"][0], d["frames"][3]["data"][1]
    assert slide["x"][0] == pytest.approx(6.0, abs=1e-9)
    rod_end = [v for v in links["y"] if v is not None][-1]
    assert slide["y"][0] == pytest.approx(rod_end, abs=1e-9)
