"""The design problem: measures, variables, limits and objectives of a drive."""
