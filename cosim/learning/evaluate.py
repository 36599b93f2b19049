"""How well a BehaviorNet head predicts on scenarios it never saw (``cosim predict ... --report DIR``).

- city head: accuracy per anchor and per log (the log's mean log-probability over its anchors), the confusion
  matrix of logs, and the accuracy among right-hand cities only (left-hand driving is an easy tell: the argmax is
  then taken over the right-hand cities' classes);
- log head: top-1 / top-3 against each log's true cluster (its log fit's nearest centroid, in the clusters'
  standardised space, or for a head trained on ``cosim cluster --assign least-cost`` labels the centroid of least
  Eq. 1 cost on the log's motion) and two baselines: always the training set's majority cluster, and the cluster
  nearest the log's city fit;
- agent head: mean absolute error per parameter against the agents' fits and, on synthetic logs, their truth.

Next to the city head, ``cosim.behavior.identify.motion_city_accuracy`` says how well any classifier could do from
the agents' motion where each city has one known IDM profile (the synthetic-cities world).

Synthetic logs carry their truth in the scenario (``metadata.truth``); real ones need the fit files.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cosim.core.params import PARAM_NAMES
from cosim.errors import CosimError
from cosim.learning.labels import read_json


def _row(record: dict) -> np.ndarray:
    return np.array([record[k] for k in PARAM_NAMES], dtype=np.float64)


def _log_probs(anchors: list[dict], names: list[str]) -> np.ndarray:
    """(anchors, classes) log-probabilities of a scenario's anchors."""
    p = np.array([[a["probs"][n] for n in names] for a in anchors], dtype=np.float64)
    return np.log(np.clip(p, 1e-12, 1.0))


def best_city_accuracy(mixtures: dict[str, dict[str, float]], lefthand: frozenset[str] = frozenset()) -> float:
    """The accuracy of a classifier that knows each log's true style and driving side and nothing else, every city
    equally likely: the sum over (side, style) of the max over cities of P(city) P(style | city). The driver-style
    world's bound: it ignores the layout's calming of styles, so a classifier that sees the layout can do slightly
    better."""
    styles = sorted({s for m in mixtures.values() for s in m})
    total = 0.0
    for side in (True, False):
        cities = sorted(c for c in mixtures if (c in lefthand) == side)
        if cities:
            joint = np.array([[mixtures[c].get(s, 0.0) / sum(mixtures[c].values()) for s in styles] for c in cities])
            total += float(joint.max(axis=0).sum())
    return total / len(mixtures)


def best_cluster_accuracy(train: list[tuple[object, int]], evaluated: list[tuple[object, int]],
                          fallback: int) -> float:
    """Top-1 of a log-cluster classifier that knows each log's key (e.g. its true style and layout) and nothing
    else: it names the cluster the training logs of that key fall in most often (the lowest id among equals; a key
    no training log has: ``fallback``, the majority cluster). train, evaluated: (key, cluster) per log. On the
    driver-style world it says how much of a log's cluster (its fit's nearest centroid) the style decides; the rest
    is the log's realisation (its agents' own draws and encounters), which 2-s windows see only in part."""
    counts: dict[object, dict[int, int]] = {}
    for key, cluster in train:
        counts.setdefault(key, {})
        counts[key][cluster] = counts[key].get(cluster, 0) + 1
    guess = {key: min(c, key=lambda k: (-c[k], k)) for key, c in counts.items()}
    hits = [guess.get(key, fallback) == cluster for key, cluster in evaluated]
    return float(np.mean(hits)) if hits else float("nan")


def city_report(pred: dict, lefthand: dict[str, bool], mixtures: dict[str, dict[str, float]] | None = None) -> dict:
    names = list(pred["labels"]["cities"])
    anchors_hit, logs_hit, right_hit, right_logs = [], [], [], 0
    confusion = {t: dict.fromkeys(names, 0) for t in sorted({s["city"] for s in pred["scenarios"].values()})}
    left_classes = {s["city"] for sid, s in pred["scenarios"].items() if lefthand.get(sid)}
    right_columns = [i for i, n in enumerate(names) if n not in left_classes]
    for sid, s in pred["scenarios"].items():
        lp = _log_probs(s["anchors"], names)
        anchors_hit.extend(np.array(names)[lp.argmax(axis=1)] == s["city"])
        guess = names[int(lp.mean(axis=0).argmax())]
        logs_hit.append(guess == s["city"])
        confusion[s["city"]][guess] += 1
        if not lefthand.get(sid) and s["city"] in names:
            right_logs += 1
            right_hit.append(names[right_columns[int(lp[:, right_columns].mean(axis=0).argmax())]] == s["city"])
    return {"anchor_accuracy": round(float(np.mean(anchors_hit)), 4),
            "log_accuracy": round(float(np.mean(logs_hit)), 4),
            "right_hand_log_accuracy": round(float(np.mean(right_hit)), 4) if right_hit else None,
            "right_hand_logs": right_logs, "logs": len(logs_hit), "anchors": len(anchors_hit),
            **({"best_accuracy_knowing_style_and_side": round(best_city_accuracy(mixtures, frozenset(
                pred["scenarios"][sid]["city"] for sid, left in lefthand.items() if left)), 4)} if mixtures else {}),
            "confusion": confusion}


def nearest_centroid(rows: np.ndarray, centroids: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """(N,) index of the nearest centroid of each (N, 5) parameter row, in the clusters' standardised space."""
    z, c = (rows - mean) / std, (centroids - mean) / std
    return ((z[:, None] - c[None]) ** 2).sum(axis=2).argmin(axis=1)


def log_clusters(labels: dict, entries: list[dict]) -> np.ndarray:
    """(N,) the cluster of each fit entry (a log's parameters) in a log head's label space ``labels`` (model.json's
    or a prediction's): its nearest centroid, in the clusters' standardised space."""
    if not entries:
        return np.zeros(0, dtype=np.int64)
    centroids = np.stack([_row(c["params"]) for c in labels["clusters"]])
    return nearest_centroid(np.stack([_row(e) for e in entries]), centroids, np.array(labels["mean"]),
                            np.array(labels["std"]))


def majority_cluster(model_doc: dict) -> int:
    """A log head's most frequent training cluster (the lowest id among equals)."""
    counts = model_doc["training"]["class_counts"]
    return int(max(counts, key=lambda k: (counts[k], -int(k))))


def true_log_clusters(labels: dict, log_fits: dict, datas: dict | None = None) -> dict[str, int]:
    """Each fitted log's cluster in a log head's label space, assigned as its training labels were (model.json's
    ``labels.assignment``): the centroid nearest the log's fit, or the one of least Eq. 1 cost on its motion
    (``datas``: scenario id -> FollowingData of the logs to label; fitted logs without data are left out)."""
    fitted = {sid: e for sid, e in log_fits["params"].items() if e.get("fitted", True)}
    if labels.get("assignment", "nearest") != "least-cost":
        return dict(zip(fitted, (int(c) for c in log_clusters(labels, list(fitted.values()))), strict=True))
    from cosim.behavior.cluster import least_cost_labels

    centroids = np.stack([_row(c["params"]) for c in labels["clusters"]])
    return least_cost_labels(centroids, {sid: d for sid, d in (datas or {}).items() if sid in fitted},
                             float(labels.get("window_s", 0.0)))


def log_report(pred: dict, model_doc: dict, log_fits: dict, city_fits: dict | None, datas: dict | None = None
               ) -> dict:
    """Top-1 / top-3 of a log head against each evaluated log's true cluster (:func:`true_log_clusters`; ``datas``
    for a head whose clusters were assigned by least cost), per anchor and per log, beside the majority cluster and
    the cluster nearest the log's city fit."""
    names = [str(c["id"]) for c in pred["labels"]["clusters"]]
    majority = str(majority_cluster(model_doc))
    city_cluster = {}
    if city_fits is not None:
        cities = {c: e for c, e in city_fits["params"].items() if e.get("fitted", True)}
        city_cluster = dict(zip(cities, (str(i) for i in log_clusters(pred["labels"], list(cities.values()))),
                                strict=True))
    rows = {"top1": [], "top3": [], "log_top1": [], "log_top3": [], "majority": [], "city_fit": []}
    evaluated = {"params": {sid: e for sid in pred["scenarios"] if (e := log_fits["params"].get(sid)) is not None}}
    truths = {sid: str(c) for sid, c in true_log_clusters(pred["labels"], evaluated, datas).items()}
    missing = len(pred["scenarios"]) - len(truths)
    for sid, s in pred["scenarios"].items():
        if sid not in truths:
            continue
        truth = truths[sid]
        lp = _log_probs(s["anchors"], names)
        ranked = np.argsort(-lp, axis=1)
        rows["top1"].extend(np.array(names)[ranked[:, 0]] == truth)
        rows["top3"].extend((np.array(names)[ranked[:, :3]] == truth).any(axis=1))
        log_ranked = np.argsort(-lp.mean(axis=0))
        rows["log_top1"].append(names[log_ranked[0]] == truth)
        rows["log_top3"].append(truth in [names[i] for i in log_ranked[:3]])
        rows["majority"].append(majority == truth)
        if city_cluster:
            rows["city_fit"].append(city_cluster.get(s["city"]) == truth)
    if not rows["top1"]:
        raise CosimError("no scenario of the prediction has a fitted entry in the --fits file (a --level log fit of "
                         "the same scenarios is needed)")
    out = {k: round(float(np.mean(v)), 4) if v else None for k, v in rows.items()}
    return {"anchor_top1": out["top1"], "anchor_top3": out["top3"], "log_top1": out["log_top1"],
            "log_top3": out["log_top3"], "majority_baseline": out["majority"], "city_fit_baseline": out["city_fit"],
            "majority_cluster": int(majority), "logs": len(rows["log_top1"]), "unfitted_logs": missing}


def agent_report(pred: dict, truths: dict[str, dict], agent_fits: dict | None, median: dict | None) -> dict:
    """MAE per parameter of the agent head against the truth and the fits; beside it the same for the training
    labels' median (a constant guess) and, where both exist, for the fits against the truth (how good the labels
    the head learnt from are)."""
    errors: dict[str, list[np.ndarray]] = {k: [] for k in ("truth", "fit", "median_vs_truth", "median_vs_fit",
                                                            "fit_vs_truth")}
    constant = _row(median) if median else None
    for sid, s in pred["scenarios"].items():
        truth_agents = truths.get(sid, {})
        for anchor in s["anchors"]:
            for agent, params in anchor["agents"].items():
                guess = _row(params)
                entry = agent_fits["params"].get(f"{sid}/{agent}") if agent_fits else None
                fitted = _row(entry) if entry is not None and entry.get("fitted", True) else None
                if agent in truth_agents:
                    truth = _row(truth_agents[agent])
                    errors["truth"].append(np.abs(guess - truth))
                    if constant is not None:
                        errors["median_vs_truth"].append(np.abs(constant - truth))
                    if fitted is not None:
                        errors["fit_vs_truth"].append(np.abs(fitted - truth))
                if fitted is not None:
                    errors["fit"].append(np.abs(guess - fitted))
                    if constant is not None:
                        errors["median_vs_fit"].append(np.abs(constant - fitted))
    out = {f"mae_{k}" if k.startswith(("median", "fit_vs")) else f"mae_vs_{k}":
           ({n: round(float(x), 4) for n, x in zip(PARAM_NAMES, np.mean(v, axis=0), strict=True)} if v else None)
           for k, v in errors.items()}
    return {**out, "predictions_vs_truth": len(errors["truth"]), "predictions_vs_fit": len(errors["fit"])}


def prediction_digest(pred: dict) -> dict[str, object]:
    """Per scenario what the model concluded: the label of its mean log-probability over the anchors (city and log
    heads), or the mean predicted parameters over its anchors and agents (agent head). A shipped checkpoint keeps
    it in model.json, and tests reproduce it."""
    out: dict[str, object] = {}
    for sid, s in pred["scenarios"].items():
        if pred["head"] == "agent":
            rows = [_row(p) for a in s["anchors"] for p in a["agents"].values()]
            out[sid] = ({k: round(float(v), 3) for k, v in zip(PARAM_NAMES, np.mean(rows, axis=0), strict=True)}
                        if rows else None)
            continue
        names = list(s["anchors"][0]["probs"])
        out[sid] = names[int(_log_probs(s["anchors"], names).mean(axis=0).argmax())]
    return out


def evaluate_prediction(pred: dict, model_doc: dict, folders: list[Path], fits: Path | None = None,
                        city_fits: Path | None = None) -> dict:
    """The report of a PRED.json document on the scenario folders it was made from."""
    from cosim.scenario import load

    lefthand, truths, mixtures, datas = {}, {}, {}, {}
    from cosim.behavior.idm import following_data

    least_cost = pred["head"] == "log" and pred["labels"].get("assignment") == "least-cost"
    for folder in folders:
        scenario = load(folder)
        if least_cost:
            datas[scenario.id] = following_data(scenario)
        lefthand[scenario.id] = scenario.lefthand
        truth = scenario.metadata.get("truth", {})
        truths[scenario.id] = truth.get("agents", {})
        if "mixture" in truth:  # the driver-style world: each city's mixture of styles
            mixtures[scenario.city] = truth["mixture"]
    head = pred["head"]
    if head == "city":
        return city_report(pred, lefthand, {c: m for c, m in mixtures.items() if c in pred["labels"]["cities"]})
    if head == "log":
        if fits is None:
            raise CosimError("evaluating a log head needs --fits (a --level log fit of the evaluated scenarios)")
        return log_report(pred, model_doc, read_json(fits, "fits"),
                          read_json(city_fits, "fits") if city_fits else None, datas)
    return agent_report(pred, truths, read_json(fits, "fits") if fits else None,
                        model_doc["training"].get("label_median"))


def evaluate_model(model: str | Path, paths: list[Path], fits: Path | None = None, city_fits: Path | None = None,
                   progress: bool = False) -> dict:
    """Predict with ``model`` on the scenarios under ``paths`` and report (see the module docstring)."""
    from cosim.learning.predict import load_model, predict
    from cosim.scenario import find_scenarios

    folders = find_scenarios(paths)
    pred = predict(model, folders, progress=progress)
    return {**evaluate_prediction(pred, load_model(model).doc, folders, fits, city_fits),
            "predicted": prediction_digest(pred)}


def report_markdown(head: str, report: dict) -> str:
    """The evaluation as Markdown (the confusion matrix of a city head as a table)."""
    lines = [f"# BehaviorNet {head} head: evaluation", ""]
    for key, value in report.items():
        if key != "confusion":
            lines.append(f"- {key}: {value}")
    if "confusion" in report:
        names = list(next(iter(report["confusion"].values())))
        lines += ["", "Logs by true city (rows) and predicted city (columns):", "",
                  "| true \\ predicted | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
        for city, row in report["confusion"].items():
            lines.append(f"| {city} | " + " | ".join(str(row[n]) for n in names) + " |")
    return "\n".join(lines) + "\n"
