"""What is done with optima: Pareto fronts, sensitivities, price curves, feasibility maps."""
