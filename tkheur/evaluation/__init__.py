"""The evaluation layer: the protocol (methods run on maps, per-map rows, summaries), the tables,
the report and the size crossover."""
