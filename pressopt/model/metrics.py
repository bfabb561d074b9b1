"""Named performance measures of a drive (MODEL.md, "Objectives of the study").

These are the reporting forms, evaluated on a crank-angle grid. The optimiser
takes the same measures as sampled signals with exact aggregations
(:mod:`pressopt.scp`), where a maximum is the refined continuous extremum.
"""

from __future__ import annotations

import numpy as np

from .._typing import Array
from ..errors import ModelError

__all__ = [
    "WORKING_WINDOW",
    "peak_acceleration",
    "acceleration_irregularity",
    "velocity_nonuniformity",
    "working_window_grid",
]

#: default working window of the down-stroke, crank angle after TDC [rad] (MODEL.md)
WORKING_WINDOW = (np.radians(60.0), np.radians(120.0))


def peak_acceleration(a: Array) -> Array:
    """``delta_a = max |a|`` over the last axis [m/s^2]."""
    return np.max(np.abs(a), axis=-1)


def acceleration_irregularity(a: Array) -> Array:
    """``K_a = (a_max - a_min) / mean |a|`` over the last axis [1] (uniform grid)."""
    return (np.max(a, axis=-1) - np.min(a, axis=-1)) / np.mean(np.abs(a), axis=-1)


def velocity_nonuniformity(v: Array) -> Array:
    """``K_v = (v_max - v_min) / mean |v|`` over the last axis [1] (uniform grid).

    Pass the velocity on a grid of the working window (``working_window_grid``)
    for the study's objective ``delta_v``; over a whole cycle ``K_v`` is close to
    pi for every crank–slider (MODEL.md) and useless as an objective.
    """
    return (np.max(v, axis=-1) - np.min(v, axis=-1)) / np.mean(np.abs(v), axis=-1)


def working_window_grid(window=WORKING_WINDOW, n: int = 241) -> Array:
    """Uniform crank-angle grid over a working window ``(start, end)`` after TDC [rad]."""
    lo, hi = (float(x) for x in window)
    if not (0.0 <= lo < hi <= 2 * np.pi):
        raise ModelError(
            f"working window must satisfy 0 <= start < end <= 360 deg, got "
            f"({np.degrees(lo):.6g} deg, {np.degrees(hi):.6g} deg)"
        )
    return np.linspace(lo, hi, n)
