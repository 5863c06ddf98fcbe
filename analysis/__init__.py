"""Analysis of runs: summaries, metrics (and, later, replay and reports)."""
