"""Independent numerical checks shared by the tests (finite differences, complex step)."""

from __future__ import annotations

import numpy as np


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
