"""What BehaviorNet learns to predict, read from the files cosim already writes.

- ``city``: a ``cosim fit --level city`` file; the classes are its fitted cities, each with its parameters.
- ``log``: a ``cosim cluster`` file; the classes are its clusters (centroids in physical units), a log's label is the
  cluster the file assigned it to (its fit's nearest centroid, or with ``--assign least-cost`` the centroid of least
  Eq. 1 cost on its motion; the label space keeps which, so an evaluation labels new logs the same way).
- ``agent``: a ``cosim fit --level agent`` file; each fitted agent's parameters, weighted by its fit error
  (1 / (1 + (error / ERROR_SCALE_M)^2)), mapped into the fitting grid's range per parameter. Agents without a fit
  (and the ego, which is never fitted) are masked.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.core.params import PARAM_NAMES
from cosim.errors import CosimError

ERROR_SCALE_M = 1.0


@dataclass(frozen=True)
class LabelSpace:
    """The classes of a city/log head (names, each with its (5,) parameters) or the agent head's ranges.

    names: city names or cluster ids as strings; params: (K, 5) in PARAM_NAMES order (K = 0 for the agent head);
    ranges: (5, 2) low/high per parameter that the agent head's (0, 1) outputs map onto.
    mean, std: (5,) the standardisation the clusters were made in (log head; None otherwise), which also decides
    the nearest centroid of a new log's fit. assignment, window_s (log head): how the clusters file labelled its
    logs, "nearest" or "least-cost" (with the fit's window, s), so that new logs are labelled alike.
    """

    head: str
    names: tuple[str, ...]
    params: np.ndarray
    ranges: np.ndarray
    mean: np.ndarray | None = None
    std: np.ndarray | None = None
    assignment: str = "nearest"
    window_s: float = 0.0

    def to_dict(self) -> dict:
        def record(row) -> dict:
            return {k: round(float(v), 4) for k, v in zip(PARAM_NAMES, row, strict=True)}

        out: dict = {"ranges": {k: [float(lo), float(hi)] for k, (lo, hi) in zip(PARAM_NAMES, self.ranges,
                                                                                 strict=True)}}
        if self.head == "city":
            out["cities"] = {name: record(row) for name, row in zip(self.names, self.params, strict=True)}
        elif self.head == "log":
            out["clusters"] = [{"id": int(name), "params": record(row)}
                               for name, row in zip(self.names, self.params, strict=True)]
            out["mean"], out["std"] = self.mean.tolist(), self.std.tolist()
            if self.assignment != "nearest":  # model.json files from before the choice existed are nearest
                out["assignment"], out["window_s"] = self.assignment, self.window_s
        return out

    @staticmethod
    def from_dict(head: str, doc: dict) -> LabelSpace:
        ranges = np.array([doc["ranges"][k] for k in PARAM_NAMES], dtype=np.float64)
        if head == "city":
            names = tuple(doc["cities"])
            rows = [[doc["cities"][c][k] for k in PARAM_NAMES] for c in names]
        elif head == "log":
            names = tuple(str(c["id"]) for c in doc["clusters"])
            rows = [[c["params"][k] for k in PARAM_NAMES] for c in doc["clusters"]]
            return LabelSpace(head, names, np.array(rows, dtype=np.float64), ranges, np.array(doc["mean"]),
                              np.array(doc["std"]), doc.get("assignment", "nearest"), float(doc.get("window_s", 0.0)))
        else:
            names, rows = (), []
        return LabelSpace(head, names, np.array(rows, dtype=np.float64).reshape(len(names), 5), ranges)


@dataclass(frozen=True)
class Labels:
    """A label space and the targets it gives: per log (city/log heads) or per (log, agent) with a weight."""

    space: LabelSpace
    by_log: dict[str, int]  # scenario id -> class (log head); city head: unused, the class is the log's city
    by_agent: dict[str, tuple[np.ndarray, float]]  # "scenario/agent" -> ((5,) parameters, weight)

    def scene_class(self, scenario_id: str, city: str) -> int | None:
        if self.space.head == "city":
            return self.space.names.index(city) if city in self.space.names else None
        return self.by_log.get(scenario_id)

    def unit(self, params: np.ndarray) -> np.ndarray:
        """Parameters (..., 5) mapped into [0, 1] over the ranges (the agent head's output space)."""
        lo, hi = self.space.ranges[:, 0], self.space.ranges[:, 1]
        return np.clip((params - lo) / (hi - lo), 0.0, 1.0)


def read_json(path: Path, what: str) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise CosimError(f"no such {what} file", path) from None
    except (OSError, ValueError) as err:
        raise CosimError(f"not a readable {what} file: {err}", path) from None


def _ranges(fits: dict, path: Path) -> np.ndarray:
    try:
        return np.array([[min(fits["grid"][k]), max(fits["grid"][k])] for k in PARAM_NAMES], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        raise CosimError("a fit file without its search grid (is it a cosim fit output?)", path) from None


def _row(entry: dict) -> np.ndarray:
    return np.array([entry[k] for k in PARAM_NAMES], dtype=np.float64)


def read_labels(head: str, fits_path: Path, clusters_path: Path | None = None,
                hold_out_city: str | None = None) -> Labels:
    """The labels of ``head`` from a fit file (and a clusters file for the log head); see the module docstring."""
    fits = read_json(fits_path, "fits")
    level = {"city": "city", "log": "log", "agent": "agent"}[head]
    if fits.get("level") != level or not isinstance(fits.get("params"), dict):
        raise CosimError(f"the {head} head needs a cosim fit --level {level} file, this one is level "
                         f"{fits.get('level')!r}", fits_path)
    ranges = _ranges(fits, fits_path)
    fitted = {key: entry for key, entry in fits["params"].items() if entry.get("fitted", True)}
    if head == "city":
        names = tuple(sorted(c for c in fitted if c != hold_out_city))
        if len(names) < 2:
            raise CosimError(f"a city head needs at least 2 fitted cities, the file has {len(names)}", fits_path)
        params = np.stack([_row(fitted[c]) for c in names])
        return Labels(LabelSpace("city", names, params, ranges), {}, {})
    if head == "log":
        from cosim.behavior.cluster import centroid_rows

        if clusters_path is None:
            raise CosimError("the log head needs --clusters CLUSTERS.json (from cosim cluster)")
        clusters = read_json(clusters_path, "clusters")
        try:
            centroids = centroid_rows(clusters)
            by_log = {str(key): int(label) for key, label in clusters["labels"].items()}
            mean, std = np.array(clusters["mean"], dtype=np.float64), np.array(clusters["std"], dtype=np.float64)
            assignment, window_s = str(clusters.get("assignment", "nearest")), float(clusters.get("window_s", 0.0))
        except (KeyError, TypeError, ValueError):
            raise CosimError("not a cosim cluster file (centroids and labels expected)", clusters_path) from None
        if assignment not in ("nearest", "least-cost"):
            raise CosimError(f"unknown cluster assignment {assignment!r} (nearest or least-cost)", clusters_path)
        names = tuple(str(i) for i in range(len(centroids)))
        return Labels(LabelSpace("log", names, centroids, ranges, mean, std, assignment, window_s), by_log, {})
    by_agent = {}
    for key, entry in fitted.items():
        weight = 1.0 / (1.0 + (float(entry.get("error") or 0.0) / ERROR_SCALE_M) ** 2)
        by_agent[key] = (_row(entry), weight)
    if not by_agent:
        raise CosimError("the agent fit file has no fitted agent", fits_path)
    return Labels(LabelSpace("agent", (), np.zeros((0, 5)), ranges), {}, by_agent)
