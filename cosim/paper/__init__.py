"""``cosim experiment``: the paper's experiments from one config (plan.py), as cached steps (pipeline.py), reported
as tables, paired comparisons, verdicts and figures (results.py)."""
