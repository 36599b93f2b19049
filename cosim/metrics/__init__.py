"""nuPlan's closed-loop metrics (NR-CLS / R-CLS) computed from simulation histories."""

from cosim.metrics.aggregate import evaluate, format_table
from cosim.metrics.closed_loop import METRIC_NAMES, MetricOptions, compute_metrics, scenario_score
from cosim.metrics.map import MetricMap

__all__ = ["METRIC_NAMES", "MetricMap", "MetricOptions", "compute_metrics", "evaluate", "format_table",
           "scenario_score"]
