"""What the command shows: metric and design values in display units, the terminal's
output and progress bars."""

from __future__ import annotations

import math
import sys
from dataclasses import asdict, is_dataclass
from typing import Any

import numpy as np

from ..design.measures import (
    CRANK_SLIDER_VARIABLES,
    MEASURES,
    display_values,
)
from ..units import UNITS


# ----- display ------------------------------------------------------------------------
def text_unit_scale(unit: str) -> float:
    """SI value of one ``unit`` (:data:`~pressopt.units.UNITS`); 1 for a unit it does not know."""
    return UNITS[unit][0] if unit in UNITS else 1.0


def metric_display(name: str, value: float | None) -> tuple[float | None, str]:
    """A metric [SI] in its text unit (:data:`~pressopt.design.measures.MEASURES`; "1" if
    unknown)."""
    m = MEASURES.get(name)
    if m is None:
        return (None if value is None or not np.isfinite(value) else float(value)), "1"
    return m.text(value), m.text_unit


def _key(name: str) -> str:
    """The study-file name of a model field (``speed`` for ``omega``)."""
    return CRANK_SLIDER_VARIABLES[name].key if name in CRANK_SLIDER_VARIABLES else name


def design_units(press) -> dict[str, str]:
    """Study-file name -> display unit of each design value of a press (``r: mm``, ...).

    The crank–slider's ``r, l, e, speed, phi``; a link drive's own variables and
    ``speed, phi``.
    """
    units = press.variable_units
    return {_key(f): units[f] for f in press.design_variables}


def design_display(press) -> dict[str, float]:
    """The drive values of a press in their display units (``r [mm]``, ...), by study-file
    name (:func:`pressopt.design.measures.display_values`)."""
    return {_key(f): v for f, v in display_values(press).items()}


def format_value(v: float | None) -> str:
    """A number for the terminal's tables: 4 significant digits in exponent form below 1e-3
    or from 1e5 on, else 4, 2 or 1 decimals by size; ``-`` for none or non-finite."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    a = abs(v)
    if a != 0 and (a >= 1e5 or a < 1e-3):
        return f"{v:.4g}"
    return f"{v:.4f}" if a < 10 else f"{v:.2f}" if a < 1000 else f"{v:.1f}"


class Out:
    """Messages to stdout (results) and stderr (progress, warnings)."""

    def __init__(self, quiet: bool, verbose: bool = False):
        self.quiet = quiet
        self.verbose = verbose and not quiet

    def info(self, msg: str) -> None:
        """Progress to stderr, unless ``quiet``."""
        if not self.quiet:
            print(msg, file=sys.stderr, flush=True)

    def detail(self, msg: str) -> None:
        """Progress in detail (``--verbose``): printed above any progress bar."""
        if self.verbose:
            from tqdm.auto import tqdm

            tqdm.write(msg, file=sys.stderr)

    def warn(self, msg: str) -> None:
        """A warning to stderr (``pressopt: warning: ...``), even when ``quiet``."""
        print(f"pressopt: warning: {msg}", file=sys.stderr, flush=True)

    def result(self, msg: str) -> None:
        """A result to stdout, even when ``quiet``."""
        print(msg, flush=True)

    def bar(self, total: int, desc: str, unit: str = "task"):
        """A progress bar on stderr of ``total`` ``unit``s (tqdm), or one that shows nothing
        when ``quiet`` or ``total <= 0``; the caller closes it."""
        if self.quiet or total <= 0:
            return _NoBar()
        from tqdm.auto import tqdm

        return tqdm(
            total=total, desc=desc, unit=unit, leave=False, file=sys.stderr, dynamic_ncols=True
        )


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass

    def set_postfix_str(self, s: str) -> None:
        pass


# ----- outputs --------------------------------------------------------------------------------
def plain(v: Any) -> Any:
    """``v`` as plain JSON data: dataclasses and dicts to dicts (string keys), tuples and
    arrays to lists, numpy scalars to Python numbers, non-finite floats to ``None``."""
    if is_dataclass(v) and not isinstance(v, type):
        return plain(asdict(v))
    if isinstance(v, dict):
        return {str(k): plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return plain(v.tolist())
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
