"""The press model: mechanisms, loads, dynamics, energy (physics only: no cvxpy, no plotly)."""
