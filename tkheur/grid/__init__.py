"""The grid layer: maps and datasets, seeded generators, exact distance and cost-to-go fields, and
the searches of Algorithm 1 and A* (with their plain-Python references)."""
