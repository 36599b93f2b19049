"""nuPlan's closed-loop metrics (NR-CLS / R-CLS) computed from simulation histories, their aggregation, and the
realism of simulated agents."""

from cosim.metrics.aggregate import evaluate, format_table, paired_difference, score_kind
from cosim.metrics.closed_loop import METRIC_NAMES, MetricOptions, compute_metrics, scenario_score
from cosim.metrics.realism import realism

__all__ = ["METRIC_NAMES", "MetricOptions", "compute_metrics", "evaluate", "format_table", "paired_difference",
           "realism", "scenario_score", "score_kind"]
