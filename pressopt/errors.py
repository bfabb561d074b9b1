"""The exception family of pressopt.

Exceptions mean mistakes in what was asked (a bad parameter, a drive that cannot
assemble, an unknown study key). A numerical method that fails returns a result
with a status instead of raising (see :mod:`pressopt.scp`).
"""

from __future__ import annotations


class PressoptError(Exception):
    """Base class of every error raised by pressopt."""


class ModelError(PressoptError, ValueError):
    """A model parameter is invalid (negative length, NaN, out of range)."""


class AssemblyError(ModelError):
    """A drive cannot assemble (e.g. ``l <= r + |e|`` for a crank–slider)."""


class StudyError(PressoptError, ValueError):
    """A study file or study definition is invalid."""


class ConvergenceError(PressoptError, RuntimeError):
    """An inner iteration of the model (friction, loop closure) did not converge."""


def shown(value) -> str:
    """A value as a message shows it: a number (Python or numpy, a 0-d array too) plainly,
    ``2.49`` rather than ``np.float64(2.49)`` or ``array(2.49)`` (the real part of a complex
    step), an array as a list of such numbers, anything else by ``repr``."""
    import numbers

    import numpy as np

    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    if isinstance(value, np.ndarray) and value.dtype.kind in "biufc":
        return np.array2string(np.real(value), precision=6, separator=", ", sign="-", threshold=12)
    if isinstance(value, bool | np.bool_):
        return str(bool(value))
    if isinstance(value, numbers.Number):
        return f"{float(np.real(value)):.6g}"
    return repr(value)


class StoreError(PressoptError):
    """The results store of an output folder cannot be used: damaged, not a store, or
    written by another version of pressopt (the message says what to do)."""


class FolderBusy(PressoptError):
    """Another pressopt process holds the output folder (its lock file)."""
