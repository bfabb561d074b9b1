"""The package's layers: the folder listing is the data flow, and nothing imports upward.

Every import inside ``pressopt`` (at module level or inside a function) goes to a layer at or
below the importer's, the model imports neither cvxpy nor plotly, and only ``report/``
imports plotly (README, "Data flow")."""

import ast
from pathlib import Path

import pressopt

PACKAGE = Path(pressopt.__file__).parent
#: the layers, lowest first; a module may import its own layer and those below
LAYERS = (
    ("pressopt.errors", "pressopt.units", "pressopt._typing", "pressopt.jsondata"),
    ("pressopt.model", "pressopt.scp"),
    ("pressopt.design",),
    ("pressopt.analysis",),
    ("pressopt.study", "pressopt.validation"),
    ("pressopt.report",),
    ("pressopt.app", "pressopt.__main__", "pressopt"),
)
#: within a layer, these never import one another
SEPARATE = (("pressopt.model", "pressopt.scp"), ("pressopt.validation", "pressopt.study"))


def _module(path: Path, package: Path = PACKAGE) -> str:
    parts = ["pressopt", *path.relative_to(package).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, package: Path = PACKAGE):
    me = _module(path, package)
    pkg = me if path.name == "__init__.py" else me.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            yield mod
            for a in node.names:  # from pressopt import analysis -> pressopt.analysis
                yield f"{mod}.{a.name}"


def _layer(name: str) -> tuple[int, str] | None:
    best = None
    for i, layer in enumerate(LAYERS):
        for prefix in layer:
            if (name == prefix or name.startswith(prefix + ".")) and (
                best is None or len(prefix) > len(best[1])
            ):
                best = (i, prefix)
    return best


def _edges(package: Path = PACKAGE):
    for path in sorted(package.rglob("*.py")):
        me = _module(path, package)
        for target in _imports(path, package):
            yield path, me, target


def test_nothing_imports_upward():
    wrong = []
    for path, me, target in _edges():
        if not target.startswith("pressopt"):
            continue
        src, dst = _layer(me), _layer(target)
        if dst is None or dst[1] == "pressopt":
            continue
        if dst[0] > src[0] or any(
            {src[1], dst[1]} == set(pair) for pair in SEPARATE if src[1] != dst[1]
        ):
            wrong.append(f"{path.relative_to(PACKAGE)} imports {target}")
    assert not wrong, "\n".join(sorted(set(wrong)))


def test_the_model_is_physics_only_and_only_the_report_draws():
    wrong = []
    for _, me, target in _edges():
        top = target.split(".")[0]
        if me.startswith("pressopt.model") and top in ("cvxpy", "plotly", "clarabel", "osqp"):
            wrong.append(f"{me} imports {target}")
        if top == "plotly" and not me.startswith("pressopt.report"):
            wrong.append(f"{me} imports {target}")
    assert not wrong, "\n".join(sorted(set(wrong)))


def test_the_checks_see_a_wrong_import(tmp_path):
    """The walker finds an upward import inside a function, relative or absolute."""
    (tmp_path / "model").mkdir()
    (tmp_path / "model" / "probe.py").write_text(
        "def f():\n    from ..analysis import pareto\n    import plotly\n"
        "    from pressopt.app.cli import main\n"
    )
    edges = {(me, t) for _, me, t in _edges(tmp_path)}
    assert ("pressopt.model.probe", "pressopt.analysis.pareto") in edges
    assert ("pressopt.model.probe", "plotly") in edges
    assert ("pressopt.model.probe", "pressopt.app.cli") in edges
    assert _layer("pressopt.analysis.pareto")[0] > _layer("pressopt.model.probe")[0]


def test_every_import_of_the_package_resolves():
    """Lazy imports inside functions run only on their path: each names a module, or a
    name of a module, that exists (a moved module leaves no stale relative import)."""
    import importlib
    import importlib.util

    def resolves(target: str) -> bool:
        try:
            if importlib.util.find_spec(target) is not None:
                return True
        except ModuleNotFoundError:
            pass
        parent, _, name = target.rpartition(".")
        try:
            return hasattr(importlib.import_module(parent), name)
        except ModuleNotFoundError:
            return False

    missing = sorted(
        {
            f"{path.relative_to(PACKAGE)} imports {target}"
            for path, _, target in _edges()
            if target.startswith("pressopt") and not resolves(target)
        }
    )
    assert not missing, "\n".join(missing)
