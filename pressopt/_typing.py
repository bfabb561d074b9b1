"""Type aliases shared by the package's annotations."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["Array"]

#: a numpy array of the model's numbers: float64, or complex128 under a complex step
Array = npt.NDArray[np.float64]
