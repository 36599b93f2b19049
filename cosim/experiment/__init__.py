"""Closed-loop runs: a planner through the environment, scored by the metrics; many runs over processes."""
