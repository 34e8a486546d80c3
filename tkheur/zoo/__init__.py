"""The shipped models under ``models/``: the registry that finds and loads them, shipping (export,
evaluation, the backend choice), the model cards, the CI gate and the README's tables."""
