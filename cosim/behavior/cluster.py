"""K-means++ clusters of per-log IDM parameters (the paper's Log-BehaviorNet uses K = 16), and the two ways a log
is given its cluster: the centroid nearest its fit (the paper's k-means assignment) or the centroid that explains
its motion best (least Eq. 1 cost)."""

from __future__ import annotations

import numpy as np

from cosim.behavior.fit import log_cost
from cosim.behavior.idm import FollowingData
from cosim.core.params import PARAM_NAMES
from cosim.errors import CosimError

DEFAULT_K = 16  # the paper's number of log clusters (Log-BehaviorNet's K)


def kmeans(x: np.ndarray, k: int, restarts: int = 10, seed: int = 0, iterations: int = 100
           ) -> tuple[np.ndarray, np.ndarray, float]:
    """(labels (N,), centroids (k, D), inertia) of the best of ``restarts`` k-means++ runs on (N, D) rows."""
    if not 1 <= k <= len(x):
        raise CosimError(f"cannot make {k} clusters of {len(x)} points")
    rng = np.random.default_rng(seed)
    best = None
    for _ in range(restarts):
        centroids = x[[rng.integers(len(x))]]
        while len(centroids) < k:  # k-means++ seeding: next centre drawn with probability ~ squared distance
            d2 = ((x[:, None] - centroids[None]) ** 2).sum(axis=2).min(axis=1)
            p = d2 / d2.sum() if d2.sum() > 0 else np.full(len(x), 1.0 / len(x))
            centroids = np.vstack([centroids, x[rng.choice(len(x), p=p)]])
        for _ in range(iterations):
            labels = ((x[:, None] - centroids[None]) ** 2).sum(axis=2).argmin(axis=1)
            moved = np.array([x[labels == c].mean(axis=0) if (labels == c).any() else centroids[c]
                              for c in range(k)])
            if np.allclose(moved, centroids):
                break
            centroids = moved
        labels = ((x[:, None] - centroids[None]) ** 2).sum(axis=2).argmin(axis=1)
        inertia = float(((x - centroids[labels]) ** 2).sum())
        if best is None or inertia < best[2]:
            best = (labels, centroids, inertia)
    return best


def cluster_rows(keys: list[str], x: np.ndarray, k: int, restarts: int = 10, seed: int = 0, unit: str = "logs"
                 ) -> dict:
    """Standardised k-means++ of (N, 5) parameter rows named by ``keys``: the CLUSTERS.json fields (centroids in
    physical units, a label per key). ``cosim cluster`` and the fit report's t-SNE both use it, so they agree."""
    if len(keys) < k:
        raise CosimError(f"{len(keys)} fitted {unit} cannot make {k} clusters (choose --k {max(len(keys), 1)} or less)")
    mean, std = x.mean(axis=0), x.std(axis=0)
    std = np.where(std > 0, std, 1.0)
    labels, centroids, inertia = kmeans((x - mean) / std, k, restarts, seed)
    physical = centroids * std + mean
    return {
        "k": k, "features": list(PARAM_NAMES), "mean": mean.round(6).tolist(), "std": std.round(6).tolist(),
        "inertia": round(inertia, 6),
        "centroids": [dict(zip(PARAM_NAMES, (round(float(v), 4) for v in c), strict=True)) for c in physical],
        "labels": {key: int(label) for key, label in zip(keys, labels, strict=True)},
    }


def fitted_rows(doc: dict) -> tuple[list[str], np.ndarray]:
    """The fitted entries of a PARAMS.json: sorted keys and their (N, 5) parameter rows."""
    keys = sorted(k for k, entry in doc["params"].items() if entry.get("fitted", True))
    x = np.array([[doc["params"][key][name] for name in PARAM_NAMES] for key in keys], dtype=np.float64)
    return keys, x.reshape(len(keys), len(PARAM_NAMES))


def centroid_rows(clusters: dict) -> np.ndarray:
    """The (K, 5) centroids of a CLUSTERS.json document (or one shaped like it) in PARAM_NAMES order."""
    return np.array([[c[k] for k in PARAM_NAMES] for c in clusters["centroids"]], dtype=np.float64)


def cluster_fit_file(doc: dict, k: int, restarts: int = 10, seed: int = 0) -> dict:
    """The CLUSTERS.json document of a log-level PARAMS.json: standardised k-means++, centroids in physical units,
    each fitted log labelled with its nearest centroid (``assignment`` "nearest")."""
    if doc.get("level") != "log":
        raise CosimError(f"clusters need per-log parameters (a --level log fit), not {doc.get('level')!r}")
    keys, x = fitted_rows(doc)
    return {**cluster_rows(keys, x, k, restarts, seed), "assignment": "nearest",
            "unfitted": sorted(set(doc["params"]) - set(keys))}


def least_cost_labels(centroids: np.ndarray, datas: dict[str, FollowingData], window_s: float) -> dict[str, int]:
    """Each log's cluster as the centroid (K, 5) of least Eq. 1 cost on it (``fit.log_cost``: the cost its log-level
    fit minimised, with the fit's ``window_s``), the lowest id among equal costs.

    Why beside the nearest centroid: a log pins down only some of its parameters (steady following shows T and s0,
    barely a and b), so its fit's point estimate wanders along the flat directions of the cost and the centroid
    nearest to it in parameters is often not the one whose driving looks like the log's. The least-cost centroid is
    the one the log's motion picks, so it is what a model that sees the motion can learn, and the centroid that
    reproduces the log best when it drives the world."""
    rows = np.asarray(centroids, dtype=np.float64)
    return {key: int(np.argmin(log_cost(rows, data, window_s))) for key, data in datas.items()}


def assign_least_cost(clusters: dict, datas: dict[str, FollowingData], window_s: float) -> dict:
    """A CLUSTERS.json document with every labelled log reassigned to its least-cost centroid
    (:func:`least_cost_labels`; ``datas`` must hold every labelled log), marked ``assignment`` "least-cost" with
    the fit's window."""
    missing = sorted(set(clusters["labels"]) - set(datas))
    if missing:
        raise CosimError(f"{len(missing)} fitted logs are not among the scenarios given (e.g. {missing[0]}): the "
                         "least-cost assignment needs every log of the fit")
    labels = least_cost_labels(centroid_rows(clusters), {key: datas[key] for key in clusters["labels"]}, window_s)
    return {**clusters, "labels": labels, "assignment": "least-cost", "window_s": window_s}
