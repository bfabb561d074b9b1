"""pressopt: design optimiser and constraint explorer for mechanical press drives.

The model (mechanism, loads, dynamics) is imported eagerly and is light; the
solver stack (cvxpy, Clarabel, OSQP) is imported on first use.
"""

from __future__ import annotations

__version__ = "0.1.0"
