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
from helpers import plotly_specs

from pressopt.dynamics import Friction, Masses
from pressopt.loads import BlankingLoad, DrawingLoad
from pressopt.press import Press, Station
from pressopt.problem import ConstraintSpec, DesignProblem, DesignSpace, Variable
from pressopt.report import ReportContext, paper_figures, render, write_report
from pressopt.report.html import FRONT_BLOB_ID

RPM = np.pi / 30
# the source study's baseline with studies/paper_baseline.py's assumed masses and stations
MASSES = Masses(crank=2.5, rod=1.8, slide=12.0, flywheel=0.35, crank_ref_length=0.050,
                rod_ref_length=0.200)
FRICTION = Friction(main_bearing=0.02, crank_pin=0.03, wrist_pin=0.03, guide=0.05,
                    main_bearing_radius=0.025, crank_pin_radius=0.018, wrist_pin_radius=0.012)
STATIONS = [Station(BlankingLoad(8e3, 0.0015, 0.004), 0, "pierce"),
            Station(BlankingLoad(12e3, 0.0015, 0.004, reverse=0.1), 1, "blank"),
            Station(DrawingLoad(2.5e3, 0.012), 2, "form")]
TORQUE_CAPACITY = 600.0  # N m
SECTIONS = ("summary", "design", "motion", "torque", "forces", "loads", "energy",
            "convergence", "pareto", "sensitivity", "paper", "provenance")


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
        self.F = np.array([[problem.objective_values(x)[k] for k in
                            ("delta_a", "delta_v", "p_loss")] for x in self.X])
        self.status = ["failed" if i in failed else "converged" for i in range(len(X))]
        self.results = None
        for i in failed:
            self.F[i, 2] = np.nan if i == failed[-1] else self.F[i, 2]

    def knee(self):
        return 2

    def hypervolume(self):
        return 0.5


def _problem():
    base = Press(r=0.05, l=0.2, e=0.006, omega=250 * RPM, phi=np.radians(10),
                 stations=STATIONS, masses=MASSES, friction=FRICTION)
    space = DesignSpace([
        Variable("r", 0.045, 0.055), Variable("l", 0.16, 0.25),
        Variable("e", 0.0, 0.01, fixed=True), Variable("omega", 200 * RPM, 300 * RPM, fixed=True),
        Variable("phi", 0.0, np.radians(30), fixed=True),
    ])
    cons = [ConstraintSpec("rod_ratio_min", 3.0), ConstraintSpec("stroke_tolerance", 0.05),
            ConstraintSpec("load_under_curve", 1.0, torque_capacity=TORQUE_CAPACITY)]
    return DesignProblem(base, space, weights={"delta_a": 1.0, "delta_v": 0.5, "p_loss": 1.0},
                         constraints=cons)


@pytest.fixture(scope="module")
def context():
    from pressopt.scp import solve

    prob = _problem()
    x0 = prob.space.vector(prob.base)
    opt = solve(prob.to_scp(), x0, max_iter=30)
    rr, ll = np.meshgrid(np.linspace(0.046, 0.054, 3), np.linspace(0.17, 0.25, 3))
    X = np.column_stack([rr.ravel(), ll.ravel()])
    front = FakeFront(prob, X, failed=(7, 8))
    sens = [Sensitivity("stroke_tolerance", True, -1.5,
                        "relaxing the 5 % stroke limit to 5.5 % lowers f by 0.0075", -0.0075,
                        -0.0074),
            {"name": "rod_ratio_min", "active": False, "multiplier": 0.0,
             "sentence": "l/r >= 3 is not active", "predicted": 0.0, "resolved": None}]
    elast = [{"variable": v, "metric": m, "value": float(i - j), "at": at}
             for at in ("baseline", "optimum") for i, v in enumerate(("r", "l"))
             for j, m in enumerate(("delta_a", "p_loss", "peak_torque"))]
    screening = [{"variable": v, "metric": m, "mu_star": 1.0 + i, "sigma": 0.5 * i}
                 for i, v in enumerate(("r", "l")) for m in ("delta_a", "p_loss")]
    return ReportContext(
        study_name="reduced paper study", study_hash="ab" * 32, version="0.1.0",
        study_text='name = "reduced"\n[design]\nr = "50 mm"  # <not html>\n', problem=prob,
        baseline_x=x0, optimum=opt, front=front, sensitivity=sens, elasticities=elast,
        screening=screening, paper_figures=paper_figures(prob, x0, opt.x),
        torque_capacity=TORQUE_CAPACITY)


@pytest.fixture(scope="module")
def page(context, tmp_path_factory):
    path = write_report(tmp_path_factory.mktemp("report"), context)
    return path, path.read_text(encoding="utf-8")


def _without_plotly_js(text):
    start = text.index('<script id="plotly-js">')
    end = text.index("</script>", start)
    return text[:start] + text[end:]


def _blob(text):
    m = re.search(rf'<script type="application/json" id="{FRONT_BLOB_ID}">(.*?)</script>',
                  text, re.S)
    assert m, "the front's JSON blob is missing"
    return json.loads(m.group(1))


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
    import plotly.offline

    _, text = page
    js = plotly.offline.get_plotlyjs()
    assert text.count(js[:200]) == 1
    assert text.count('<script id="plotly-js">') == 1
    rest = _without_plotly_js(text)
    assert "plotly.js v" not in rest  # no second copy
    # nothing that makes the browser fetch: no remote src/href, CSS imports, fonts or MathJax
    assert not re.search(r'(?:src|href)\s*=\s*["\']?\s*(?:https?:)?//', rest, re.I)
    assert not re.search(r"@import|url\(\s*['\"]?(?:https?:)?//|@font-face", rest, re.I)
    assert "mathjax" not in rest.lower()
    assert not re.search(r"<(?:link|iframe|img|object|embed)\b", rest, re.I)


def test_figures_have_units_on_every_axis(page):
    _, text = page
    specs = plotly_specs(text)
    ids = [s[0] for s in specs]
    assert len(ids) == len(set(ids)) == int(re.search(r'data-figures="(\d+)"', text).group(1))
    assert {"fig-motion", "fig-torque", "fig-forces", "fig-loads", "fig-energy",
            "fig-convergence", "fig-front-3d", "fig-front-2d", "fig-front-parallel",
            "fig-detail-motion", "fig-detail-torque", "fig-detail-forces", "fig-elasticity-0",
            "fig-elasticity-1", "fig-screening"} <= set(ids)
    unit = re.compile(r"\[[^\]]+\]")
    for fid, data, layout in specs:
        used = set()
        for t in data:
            if t.get("type") == "parcoords":
                assert all(unit.search(d["label"]) for d in t["dimensions"]), fid
            elif t.get("type") == "scatter3d":
                used |= {("scene", a) for a in ("xaxis", "yaxis", "zaxis")}
            else:
                used |= {("", "xaxis" + t.get("xaxis", "x")[1:]),
                         ("", "yaxis" + t.get("yaxis", "y")[1:])}
        for scene, axis in used:
            ax = (layout[scene] if scene else layout).get(axis, {})
            title = ax.get("title", {}).get("text") or ""
            assert unit.search(title), f"{fid} {scene}{axis} has no unit: {title!r}"


def test_tables_give_units_and_convert_from_si(page):
    _, text = page
    design = text[text.index('<section id="design">'):text.index('<section id="motion">')]
    assert "<th>unit</th>" in design and "<th>change [%]</th>" in design
    row = re.search(r"<td>crank radius r</td><td>mm</td><td class=\"num\">([^<]+)</td>", design)
    assert row and row.group(1) == "50.00"  # 0.05 m shown as 50.00 mm
    assert re.search(r"<td>crank speed ω</td><td>rpm</td><td class=\"num\">250.0</td>", design)
    assert re.search(r"<td>peak main-bearing force</td><td>kN</td>", design)
    for th in re.findall(r"<th>([^<]*)</th>", _without_plotly_js(text)):
        if any(w in th for w in ("μ*", "σ", "multiplier", "Δf")):
            assert "[" in th, th


def test_front_blob_parses_and_holds_each_points_curves(page, context):
    _, text = page
    blob = _blob(text)
    n = len(context.front.X)
    front_pts = [p for p in blob["points"] if p["kind"] == "front"]
    assert len(front_pts) == n
    assert blob["knee"] == 2 and blob["initial"] == 2
    assert blob["chosen"] is not None and blob["points"][blob["chosen"]]["kind"] in (
        "front", "chosen")
    p = blob["points"][4]
    angle = np.array(p["curves"]["angle"])
    assert angle[0] == 0 and angle[-1] == 360 and np.all(np.diff(angle) > 0)
    assert np.max(np.diff(angle)) <= 2 + 1e-9 and np.min(np.diff(angle)) < 0.6  # fine at BDC
    for key in ("s", "v", "a", "j", "torque", "bearing"):
        assert len(p["curves"][key]) == angle.size, key
    assert len(p["curves"]["rod"]) == len(STATIONS)
    # the design in display units: mm
    np.testing.assert_allclose([p["design"]["r"], p["design"]["l"]],
                               context.front.X[4] * 1e3, rtol=1e-6)
    # a failed point is kept and reported, not dropped
    assert [q["ok"] for q in front_pts].count(False) == 2
    assert "Points the solver did not verify" in text
    # the curves are the model's, in mm
    prob = context.problem
    s = prob.press(context.front.X[4]).kinematics(np.radians(angle)).s * 1e3
    np.testing.assert_allclose(p["curves"]["s"], s, rtol=1e-5, atol=1e-6)


def test_sensitivity_and_paper_tables(page):
    _, text = page
    sens = text[text.index('<section id="sensitivity">'):text.index('<section id="paper">')]
    assert "relaxing the 5 % stroke limit to 5.5 % lowers f by 0.0075" in sens  # object record
    assert "l/r &gt;= 3 is not active" in sens  # dict record
    paper = text[text.index('<section id="paper">'):text.index('<section id="provenance">')]
    row = re.search(r"<td>stroke, initial design \(section 3\)</td><td class=\"num\">96"
                    r"</td><td class=\"num\">(100\.\d+)</td><td>mm</td><td>no</td>", paper)
    assert row, "the paper's 96 mm stroke must be shown as not reproduced"
    assert "units slip" in paper


def test_absent_parts_leave_their_sections_out(context, tmp_path):
    ctx = ReportContext(study_name="baseline only", study_hash="0" * 64, version="0.1.0",
                        problem=context.problem, baseline_x=context.baseline_x)
    text = write_report(tmp_path / "only.html", ctx).read_text(encoding="utf-8")
    for sid in ("summary", "design", "motion", "torque", "forces", "loads", "energy",
                "provenance"):
        assert f'<section id="{sid}">' in text
    for sid in ("convergence", "pareto", "sensitivity", "paper"):
        assert f'<section id="{sid}">' not in text
    assert FRONT_BLOB_ID not in text
    # the torque capacity of the load_under_curve constraint draws the allowable force
    assert "allowable force M/|ds/dψ|, baseline" in text
    with pytest.raises(ValueError, match="path or a context.output_dir"):
        write_report(None, ctx)


def test_render_is_plain_html_text(context):
    text = render(ReportContext(study_name="x<y", study_hash="1", version="0.1.0",
                                problem=context.problem, baseline_x=context.baseline_x))
    assert text.startswith("<!DOCTYPE html>") and "x&lt;y" in text


# ----- the page in headless Chromium -----------------------------------------------------
def png_colours(data: bytes) -> int:
    """Distinct colours of an 8-bit RGB(A) PNG (stdlib decoder: zlib and the 5 filters)."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, w = 8, b"", 0
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        chunk = data[pos + 8:pos + 8 + n]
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
        f, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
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
            colours.update(bytes(line[i:i + 3]) for i in range(0, stride, bpp * 2))
        prev = line
    return len(colours)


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
        assert dt.js("document.querySelectorAll('#fig-motion .scatterlayer .trace').length") \
            == 8
        # a real click on a front point in the first projection
        initial = blob["initial"]
        assert dt.js("document.body.getAttribute('data-selected-point')") == str(initial)
        target = dt.js(CLICK_TARGET % initial)
        assert target and target["gap"] > 12, target
        time.sleep(0.3)  # let scrolling settle, then read the position again
        target = dt.js(CLICK_TARGET % initial)
        dt.send("Input.dispatchMouseEvent", {"type": "mouseMoved", "x": target["px"],
                                             "y": target["py"]})
        hover = dt.wait("Array.from(document.querySelectorAll('#fig-front-2d .hovertext'))"
                        ".map(e => e.textContent).join(' ')", timeout=10)
        assert f"front point {target['index']}" in hover  # the point's design, with units
        assert all(u in hover for u in ("crank radius r", "rod length l", " mm", " J")), hover
        chosen = target["index"]
        selected = f"document.body.getAttribute('data-selected-point') === '{chosen}'"
        # a click is press and release in one place; on a loaded machine (the suite on every
        # core) plotly may take the pair for a drag once: the same click again, at most 3
        for _ in range(3):
            for kind in ("mouseMoved", "mousePressed", "mouseReleased"):
                dt.send("Input.dispatchMouseEvent", {"type": kind, "x": target["px"],
                                                     "y": target["py"], "button": "left",
                                                     "clickCount": 1})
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
        time.sleep(0.2)
        dt.send("Runtime.evaluate", {"expression": "1"})  # collect the last events
    finally:
        dt.close()
    errors = console_errors(dt.events)
    assert not errors, errors
    requests = [e["params"]["request"]["url"] for e in dt.events
                if e.get("method") == "Network.requestWillBeSent"]
    assert url in requests
    fetched = [u for u in requests if u != url and not u.startswith("data:")]
    assert not fetched, f"the page fetched {fetched}"


def test_renders_the_records_of_pareto_and_sensitivity(context, tmp_path):
    """The real result classes (pressopt.pareto, pressopt.sensitivity) render, duck-typed."""
    pareto = pytest.importorskip("pressopt.pareto")
    sensitivity = pytest.importorskip("pressopt.sensitivity")
    from pressopt.scp import Status

    prob, X = context.problem, context.front.X[:4]
    F = context.front.F[:4]
    n = len(X)
    front = pareto.ParetoFront(
        X=X, F=F, objectives=("delta_a", "delta_v", "p_loss"), method="weighted_sum",
        results=[None] * n, status=[Status.CONVERGED] * (n - 1) + [Status.MAX_ITER],
        messages=[""] * n, metrics=[{}] * n, targets=np.zeros((n, 3)),
        kinds=["anchor"] + ["weighted_sum"] * (n - 1), utopia=F.min(axis=0),
        nadir=F.max(axis=0), payoff=np.diag(F.min(axis=0)), nfev=np.ones(n, int),
        njev=np.ones(n, int), variables=prob.space.names,
        # a merged front: point 0 is the design of two solves (two weights)
        members=[(0, 4), (1,), (2,), (3,)],
        member_targets=[np.array([[1.0, 0, 0], [0.5, 0.5, 0]])] + [np.eye(3)[1:2]] * 3)
    cons = sensitivity.ConstraintSensitivity(
        name="stroke_tolerance", kind="stroke_tolerance", bound=0.05, display_bound=5.0,
        display_unit="%", value=0.05, active=True, multiplier=-1.5, multipliers=(-1.5,),
        delta=0.005, predicted=-0.0075, sentence="relaxing the stroke tolerance lowers f",
        resolved=-0.0074, resolved_success=True, agreement=0.013, trust_region_bound=True)
    par = sensitivity.ParameterSensitivity(name="masses.slide", unit="kg", value=12.0,
                                           derivative=0.05, elasticity=0.27, resolved=0.05,
                                           agreement=0.0)
    speed = sensitivity.ParameterSensitivity(name="omega_min", unit="rad/s", value=25.0,
                                             derivative=0.1, elasticity=1.06)
    el = sensitivity.Elasticity(metric="delta_a", unit="m/s^2", value=40.0,
                                gradient={"r": 1.0, "l": -1.0},
                                elasticity={"r": 1.2, "l": -0.2},
                                range_effect={"r": 0.1, "l": -0.1})
    mi = sensitivity.MorrisIndex(metric="delta_a", variable="r", mu=1.0, mu_star=1.0,
                                 sigma=0.1, mu_star_conf=0.05, mu_star_rel=0.02)
    ctx = ReportContext(study_name="records", study_hash="2" * 64, version="0.1.0",
                        problem=prob, baseline_x=context.baseline_x, optimum=context.optimum,
                        front=front, sensitivity=[cons], parameters=[par, speed],
                        elasticities={"optimum": [el]}, screening=[mi])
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
    sens = text[text.index('<section id="sensitivity">'):text.index('<section id="provenance">')]
    assert "trust region binds: not a KKT multiplier" in sens
    assert "<td>stroke deviation |H − H₀|/H₀</td><td>5.000 %</td>" in sens
    assert re.search(r"<td>omega_min</td><td>rpm</td><td class=\"num\">238\.7</td>", sens)
    assert "fig-parameters" in sens and "fig-elasticity-0" in sens and "fig-screening" in sens
    assert "Elasticities (x / m) ∂m/∂x at the optimum" in sens
