"""Realism audit: ADE/FDE of SUMO-simulated agents against their log for default, city, log and agent parameters.

    python tools/audit_realism.py [SCENARIOS ...] [--workers 2] [--window-s 5]
    python tools/audit_realism.py scenarios/synthetic-styles --model shipped:log --clusters CLUSTERS.json

Fits IDM parameters at the city, log and agent level (``cosim fit``), then runs every scenario with the log-replay
ego and SUMO's IDM agents under each parameter source (``--params default`` and ``file:PARAMS.json`` per level), and
prints mean ADE and FDE per source, overall and per city, with the ranking the issue expects: agent <= log <= city
<= default. Default scenarios: the shipped synthetic cities (also with their true parameters as a reference row).

BehaviorNet's world-model error (issue 16): ``--model SPEC`` (repeatable) adds a row per model (``--params
model:SPEC``, the prediction at each log's first anchor) and ``--clusters CLUSTERS.json`` the log-cluster oracle
(every log's fit replaced by its cluster's centroid, the log assigned as the clusters file assigns: nearest centroid or
least cost, as the log head's label); a model is then compared against the
log-fit oracle, the cluster oracle, the city fit, nuPlan's default and the truth.
"""

from __future__ import annotations

import argparse
import itertools
import json
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def centroid_fit(log_fit: dict, clusters: dict, datas: dict) -> dict:
    """A log-level fit document whose every fitted entry is its cluster's centroid, the log assigned as the clusters
    file assigned its own logs (nearest centroid, standardised as the clusters were made, or least Eq. 1 cost on the
    log's motion: ``datas``, scenario id -> FollowingData)."""
    from cosim.learning.evaluate import true_log_clusters

    space = {"clusters": [{"id": i, "params": c} for i, c in enumerate(clusters["centroids"])],
             "mean": clusters["mean"], "std": clusters["std"],
             "assignment": clusters.get("assignment", "nearest"), "window_s": clusters.get("window_s", 0.0)}
    label = true_log_clusters(space, log_fit, datas)
    params = {key: ({**entry, **clusters["centroids"][label[key]]} if key in label else entry)
              for key, entry in log_fit["params"].items()}
    return {**log_fit, "params": params}


def main() -> None:
    from cosim.behavior import DEFAULT_WINDOW_S
    from cosim.behavior.fit import fit, following_datas
    from cosim.experiment.runner import RunConfig, run_batches
    from cosim.scenario import find_scenarios, load

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenarios", nargs="*", type=Path, default=[ROOT / "scenarios" / "synthetic-cities"])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--model", action="append", default=[], metavar="MODEL_DIR|shipped:HEAD",
                        help="also run SUMO's agents with this BehaviorNet's predictions (repeatable)")
    parser.add_argument("--clusters", type=Path, metavar="CLUSTERS.json",
                        help="also the cluster oracle: each log's fit replaced by its cluster's centroid")
    parser.add_argument("--window-s", type=float, default=DEFAULT_WINDOW_S,
                        help=f"fit rollout window in seconds (default {DEFAULT_WINDOW_S:g}; 0: the whole log)")
    args = parser.parse_args()
    folders = find_scenarios(args.scenarios)
    scenarios = [load(f) for f in folders]
    datas = following_datas(scenarios)
    has_truth = all("truth" in s.metadata for s in scenarios)
    with tempfile.TemporaryDirectory(prefix="cosim-audit-") as tmp:
        tmp = Path(tmp)
        sources = [("default", "default")] + ([("truth", "truth")] if has_truth else [])
        for level in ("city", "log", "agent"):
            doc = fit(scenarios, level, window_s=args.window_s, datas=datas, workers=args.workers)
            path = tmp / f"{level}.json"
            path.write_text(json.dumps(doc))
            sources.append((level, f"file:{path}"))
            if level == "log" and args.clusters is not None:
                path = tmp / "cluster.json"
                by_id = dict(zip((sc.id for sc in scenarios), datas, strict=True))
                path.write_text(json.dumps(centroid_fit(doc, json.loads(args.clusters.read_text()), by_id)))
                sources.append(("log cluster", f"file:{path}"))
        sources += [(f"model {spec}", f"model:{spec}") for spec in args.model]
        batches = [(folders, RunConfig("log-replay", "idm", params), tmp / name) for name, params in sources]
        done = run_batches(batches, workers=args.workers, desc="audit")
    cities = sorted({s.city for s in scenarios})
    print(f"Realism of SUMO's IDM agents on {len(folders)} scenarios (log-replay ego): mean ADE / FDE in metres\n")
    print("| parameters | " + " | ".join(cities) + " | all ADE | all FDE |")
    print("|---" * (len(cities) + 3) + "|")
    overall = {}
    for (name, _), (_, summary) in zip(sources, done, strict=True):
        cells = [f"{summary['cities'][c]['ade_m']:.2f} / {summary['cities'][c]['fde_m']:.2f}" for c in cities]
        overall[name] = summary["overall"]["ade_m"]
        print(f"| {name} | " + " | ".join(cells) + f" | {summary['overall']['ade_m']:.3f} | "
              f"{summary['overall']['fde_m']:.3f} |")
    order = ["agent", "log", "city", "default"]
    ranked = all(overall[a] <= overall[b] for a, b in itertools.pairwise(order))
    print(f"\nagent <= log <= city <= default in mean ADE: {'yes' if ranked else 'no'} "
          f"({' / '.join(f'{k} {overall[k]:.3f}' for k in order)})")
    if has_truth:
        print(f"truth (reference): {overall['truth']:.3f}")


if __name__ == "__main__":
    main()
