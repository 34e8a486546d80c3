"""``python -m eval``: evaluate planners and heuristics under the protocol (see README)."""
