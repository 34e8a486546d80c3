"""``python -m train``: train the heuristic CNN (see README)."""
