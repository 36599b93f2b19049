"""CLS over many scenarios: nuPlan's aggregation and the tables of ``cosim evaluate``."""

from __future__ import annotations

import csv
import io
import json

import numpy as np

from cosim.core.run import RunResult
from cosim.metrics.closed_loop import METRIC_NAMES


def _block(results: list[RunResult]) -> dict:
    """n, score and per-metric means, on the 0-100 scale (score = mean of the scenario scores, as nuPlan's final
    row; nuPlan's type rows sum the metric columns, here every column is a mean)."""
    out = {"n": len(results), "score": round(100 * float(np.mean([r.score for r in results])), 2)}
    for name in METRIC_NAMES:
        out[name] = round(100 * float(np.mean([r.metrics[name] for r in results])), 2)
    return out


def evaluate(results: list[RunResult], by: str | None = None) -> dict:
    """``{"overall": {...}, "groups": {NAME: {...}}}`` grouped by ``city`` or scenario ``type`` (or not at all)."""
    doc = {"overall": _block(results) if results else {"n": 0}, "groups": {}}
    if by:
        key = "city" if by == "city" else "scenario_type"
        for name in sorted({getattr(r, key) for r in results}):
            doc["groups"][name] = _block([r for r in results if getattr(r, key) == name])
    return doc


def score_kind(results: list[RunResult]) -> str:
    """What the score column is: NR-CLS (log agents), R-CLS (reactive IDM agents), or CLS where runs mix both."""
    modes = {r.config.agents for r in results}
    return "NR-CLS" if modes == {"log"} else "R-CLS" if modes == {"idm"} else "CLS"


def format_table(doc: dict, fmt: str, by: str | None, score_label: str = "score") -> str:
    """The evaluation as Markdown, CSV or JSON; ``score_label`` heads the score column (NR-CLS, R-CLS)."""
    columns = ["n", "score", *METRIC_NAMES]
    rows = [(name, block) for name, block in doc["groups"].items()] + [("overall", doc["overall"])]
    label = by or "group"
    if fmt == "json":
        return json.dumps({"score_kind": score_label, **doc}, indent=1)
    if fmt == "csv":
        buf = io.StringIO()
        writer = csv.writer(buf)
        writer.writerow([label, *(score_label if c == "score" else c for c in columns)])
        for name, block in rows:
            writer.writerow([name, *(block.get(c, "") for c in columns)])
        return buf.getvalue().rstrip("\n")
    head = "| " + " | ".join([label, *(score_label if c == "score" else c for c in columns)]) + " |"
    lines = [head, "|" + "---|" * (len(columns) + 1)]
    for name, block in rows:
        lines.append("| " + " | ".join([name, *(str(block.get(c, "")) for c in columns)]) + " |")
    return "\n".join(lines)


def paired_difference(a: np.ndarray, b: np.ndarray, resamples: int = 10000, seed: int = 0,
                      level: float = 0.95) -> tuple[float, float, float]:
    """Mean of the paired per-scenario differences a - b and its percentile-bootstrap interval (lo, hi): the
    scenarios are resampled with replacement, ``resamples`` times, from a fixed seed (so a report repeats itself).
    a, b: (N,) scores of the same N scenarios under two set-ups."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 1 or not len(a):
        raise ValueError(f"paired scores must be two equal non-empty vectors, got {a.shape} and {b.shape}")
    diff = a - b
    rng = np.random.default_rng(seed)
    means = diff[rng.integers(0, len(diff), size=(resamples, len(diff)))].mean(axis=1)
    tail = (1.0 - level) / 2.0
    return float(diff.mean()), float(np.quantile(means, tail)), float(np.quantile(means, 1.0 - tail))
