"""Exact design derivatives of the model by the complex step.

Every model function of pressopt is analytic in the design parameters and is
written to accept complex inputs (``sqrt`` for magnitudes, signs of real parts),
so ``df/dp = Im f(p + i h) / h`` with ``h = 1e-30`` is exact to rounding: no
subtractive cancellation, unlike finite differences (Squire & Trapp 1998,
SIAM Rev. 40; Martins, Sturdza & Alonso 2003, ACM TOMS 29). All ``n``
perturbed designs are evaluated in one vectorised batch.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from .._typing import Array

__all__ = ["DESIGN_VARIABLES", "COMPLEX_STEP", "design_jacobian", "complex_step_jacobian"]

#: the design variables of the study (MODEL.md)
DESIGN_VARIABLES = ("r", "l", "e", "omega", "phi")
COMPLEX_STEP = 1e-30  # far below rounding of any real part; any h <~ 1e-20 gives the same


def complex_step_jacobian(fun: Callable[[np.ndarray], Array], x, h: float = COMPLEX_STEP):
    """Jacobian of a batch-aware ``fun`` at ``x`` (shape ``(n,)``).

    ``fun`` receives a complex array of shape ``(n, n)`` (row ``i`` is ``x`` with
    ``i h`` added to component ``i``) and returns an array whose first axis has
    length ``n``. The result has the output's remaining shape plus a last axis
    of length ``n``: ``J[..., i] = d out / d x_i``.
    """
    x = np.asarray(x, dtype=float)
    X = x[None, :] + 1j * h * np.eye(x.size)
    out = np.asarray(fun(X))
    return np.moveaxis(np.imag(out) / h, 0, -1)


def design_jacobian(
    model,
    fun: Callable[[object], Array],
    variables: Sequence[str] = DESIGN_VARIABLES,
    h: float = COMPLEX_STEP,
):
    """Exact derivatives of ``fun(model)`` with respect to fields of a scalar-design model.

    Parameters
    ----------
    model : Press or any frozen dataclass with ``with_(**changes)``
        The design point (scalar design fields).
    fun : callable
        Maps a model with a batch of designs (batch shape ``(n,)``) to an array
        whose first axis is that batch.
    variables : sequence of str
        Names of the fields to differentiate with respect to.
    h : float
        Complex step, in the units of each field (default ``1e-30``: any ``h`` below
        about ``1e-20`` gives the same, exact to rounding).

    Returns
    -------
    value : ndarray
        ``fun`` at the unperturbed design (the real part).
    jac : ndarray
        ``value.shape + (len(variables),)``, in SI units per SI unit.
    """
    n = len(variables)
    changes = {}
    for i, name in enumerate(variables):
        base = complex(np.asarray(getattr(model, name)))
        col = np.full(n, base, dtype=complex)
        col[i] += 1j * h
        changes[name] = col
    out = np.asarray(fun(model.with_(**changes)))
    return np.real(out[0]), np.moveaxis(np.imag(out) / h, 0, -1)
