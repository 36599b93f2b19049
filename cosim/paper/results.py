"""The experiment's report: Tables I-VI in the paper's order, the K sweep, every paired comparison with its
bootstrap interval, a verdict per claim computed from those intervals, Figures 1 and 3.

Verdict rules (pre-declared; ``margin`` and ``resamples`` come from the config's [verdicts], nothing else):

* **beats** (a > b): the 95 % interval of the mean paired difference a - b lies above 0: holds; its upper end
  below ``margin`` (a gain that large is excluded, and none is shown): does not hold; otherwise cannot tell;
* **close to** (a ~ b, a not worse than b by more than ``margin`` R-CLS points): the interval's lower end above
  -margin: holds; its upper end below -margin: does not hold; otherwise cannot tell;
* **at most** (a <= b, for the ordering check): the interval of b - a entirely below 0: does not hold; its lower
  end above -margin: holds; otherwise cannot tell;
* **cities differ**: a Kruskal-Wallis test per IDM parameter of the per-log fits across cities, Bonferroni over the
  five parameters: significant for one parameter or more: holds; for none, with at least 20 fitted logs per city:
  does not hold; otherwise cannot tell.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from cosim.core.params import PARAM_NAMES
from cosim.fileio import atomic_write_text
from cosim.metrics import paired_difference

LABELS = {
    "log-replay": "log replay (the expert)", "idm": "IDM planner", "pdm-closed": "PDM-Closed",
    "pdm-closed-lc": "AdaptiveDriver, constant-velocity world (= PDM-Closed + lane changes)",
    "default": "AdaptiveDriver w/ nuPlan-default world", "city-oracle": "AdaptiveDriver w/ City-Oracle",
    "log-oracle": "AdaptiveDriver w/ Log-Oracle (the log's own fit)",
    "log-oracle-cluster": "AdaptiveDriver w/ Log-Oracle (its cluster centroid)",
    "truth": "AdaptiveDriver w/ true parameters", "city-net": "AdaptiveDriver w/ City-BehaviorNet",
    "log-net": "AdaptiveDriver w/ Log-BehaviorNet", "ensemble": "AdaptiveDriver w/ Log-BehaviorNet top-3 ensemble",
}
MODE_COLUMNS = {"NR": "NR-CLS", "R": "R-CLS", "R-default": "R-CLS (nuPlan default agents)"}
CLAIMS = ("cities_differ", "log_clusters_beat_cities", "reactive_world_beats_constant_velocity",
          "net_close_to_oracle", "generalises_to_unseen_city")
SIGNIFICANCE = 0.05
MIN_LOGS_FOR_NO_DIFFERENCE = 20
#: A log "decides" a paired comparison where its own difference exceeds this many points (x100 CLS).
DECISIVE_POINTS = 0.5
#: How many of the deciding logs a comparison names (the largest differences first).
DECISIVE_NAMED = 3


def _cls(values) -> float | None:
    return round(100.0 * float(np.mean(values)), 2) if len(values) else None


class Scores:
    """Per set-up (name, mode, part): per scenario id the score (mean over seeds), the city, the planning times,
    and the count of failed runs."""

    def __init__(self, setups, setup_keys: list[list[str]], rows: dict[str, dict]):
        self.by: dict[tuple[str, str, str], dict] = {}
        for setup, keys in zip(setups, setup_keys, strict=True):
            scores: dict[str, list[float]] = {}
            cities, timing, failed = {}, {}, 0
            for key in keys:
                row = rows.get(key)
                if row is None or row["status"] != "done":
                    failed += 1
                    continue
                scores.setdefault(row["scenario_id"], []).append(float(row["score"]))
                cities[row["scenario_id"]] = row["city"]
                timing.setdefault(row["scenario_id"], []).append(json.loads(row["timing"]))
            self.by[(setup.name, setup.mode, setup.part)] = {
                "scores": {k: float(np.mean(v)) for k, v in scores.items()}, "cities": cities, "timing": timing,
                "failed": failed}

    def get(self, name: str, mode: str, part: str = "main", city: str | None = None) -> dict[str, float]:
        block = self.by.get((name, mode, part))
        if block is None:
            return {}
        return {k: v for k, v in block["scores"].items() if city is None or block["cities"][k] == city}

    def failed(self, name: str, mode: str, part: str = "main") -> int:
        return self.by.get((name, mode, part), {}).get("failed", 0)

    def has(self, name: str, mode: str = "R", part: str = "main") -> bool:
        return (name, mode, part) in self.by


def paired(a: dict[str, float], b: dict[str, float], resamples: int) -> dict | None:
    """Mean paired difference a - b (x100) over the scenarios both scored, with its 95 % bootstrap interval."""
    common = sorted(set(a) & set(b))
    if len(common) < 2:
        return None
    mean, lo, hi = paired_difference(np.array([a[k] for k in common]), np.array([b[k] for k in common]), resamples)
    return {"n": len(common), "mean": round(100 * mean, 2), "lo": round(100 * lo, 2), "hi": round(100 * hi, 2)}


def decided_by(a: dict[str, float], b: dict[str, float]) -> str:
    """The logs a paired comparison a - b rests on: how many of the common logs differ by more than
    DECISIVE_POINTS, and the DECISIVE_NAMED largest, each with its difference (x100). Verdicts of these experiments
    are often decided by a collision on one or two logs; this says which."""
    common = sorted(set(a) & set(b))
    diffs = sorted(((100 * (a[k] - b[k]), k) for k in common), key=lambda item: (-abs(item[0]), item[1]))
    big = [(d, k) for d, k in diffs if abs(d) > DECISIVE_POINTS]
    if not big:
        return f"no log by more than {DECISIVE_POINTS:g}"
    named = ", ".join(f"{k} ({d:+.1f})" for d, k in big[:DECISIVE_NAMED])
    return f"{len(big)} of {len(common)}: {named}" + (", ..." if len(big) > DECISIVE_NAMED else "")


def _text(d: dict | None) -> str:
    return "-" if d is None else f"{d['mean']:+.2f} [{d['lo']:+.2f}, {d['hi']:+.2f}] (n={d['n']})"


def verdict(rule: str, d: dict | None, margin: float) -> str:
    if d is None:
        return "cannot tell"
    lo, hi = d["lo"], d["hi"]
    if rule == "beats":
        return "holds" if lo > 0 else "does not hold" if hi < margin else "cannot tell"
    if rule == "close":
        return "holds" if lo > -margin else "does not hold" if hi < -margin else "cannot tell"
    if rule == "at most":  # d = b - a for a <= b
        return "does not hold" if hi < 0 else "holds" if lo > -margin else "cannot tell"
    raise ValueError(rule)


def _md(rows: list[dict], columns: list[str] | None = None) -> str:
    if not rows:
        return "(no rows)"
    columns = columns or list(dict.fromkeys(c for r in rows for c in r))
    cell = lambda v: "-" if v is None else (f"{v:.2f}" if isinstance(v, float) else str(v))  # noqa: E731
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(r.get(c)) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def write_results(plan, out: Path, logs, setups, setup_keys, rows, fits, clusters, log_clusters, models, held_out,
                  notes, machine) -> Path:
    """results.md, results.json, rows.csv and the figures into ``out``; the path of results.md."""
    scores = Scores(setups, setup_keys, rows)
    test_ids = {s for setup in setups if setup.part == "main" for s in scores.get(setup.name, setup.mode)}
    own = ("the logs' true parameters" if all(log.has_truth for log in logs if log.id in test_ids)
           else "each log's own Eq. 1 fit (fits/log.json)")
    r_note = (f"NR: log-replay agents; R: SUMO IDM agents with {own}; R-default: IDM agents with nuPlan's defaults "
              "(nuPlan's own R-CLS). CLS x 100; n: test logs scored.")
    margin, resamples = plan.margin, plan.resamples
    modes = list(plan.modes)
    cities = sorted({log.city for log in logs if log.id in test_ids})
    tables: dict[str, list[dict]] = {}

    tables["I"] = _table_one(logs, fits)
    main = [n for n in plan.setups if scores.has(n, modes[0])]
    tables["II"] = [{"setup": n, "planner": LABELS[n], "n": len(scores.get(n, modes[0])),
                     **{MODE_COLUMNS[m]: _cls(list(scores.get(n, m).values())) for m in modes},
                     "failed runs": sum(scores.failed(n, m) for m in modes)} for n in main]
    tables["III"] = [{"setup": n, "city": c, "n": len(scores.get(n, modes[0], city=c)),
                      **{MODE_COLUMNS[m]: _cls(list(scores.get(n, m, city=c).values())) for m in modes}}
                     for n in main for c in cities]
    tables["IV"] = []
    for oracle, nets in (("city-oracle", ("city-net",)), ("log-oracle-cluster", ("log-net", "ensemble"))):
        for name in (oracle, *nets):
            if not scores.has(name, modes[0]):
                continue
            row = {"world": LABELS[name], "n": len(scores.get(name, modes[0])),
                   **{MODE_COLUMNS[m]: _cls(list(scores.get(name, m).values())) for m in modes}}
            if name != oracle:
                for m in modes:
                    row[f"{m} - oracle"] = _text(paired(scores.get(name, m), scores.get(oracle, m), resamples))
            tables["IV"].append(row)
    tables["V"] = []
    for city in held_out:
        part = f"hold-out:{city}"
        others = ", ".join(c for c in sorted({log.city for log in logs if log.split == "train"}) if c != city)
        held = {m: scores.get("log-net", m, part) for m in modes if scores.has("log-net", m, part)}
        every = {m: scores.get("log-net", m, city=city) for m in held}
        tables["V"].append({"train cities": others, "test city": city, "n": len(next(iter(held.values()), {})),
                            **{MODE_COLUMNS[m]: _cls(list(v.values())) for m, v in held.items()},
                            **{f"{m} - all cities": _text(paired(held[m], every[m], resamples)) for m in held}})
        tables["V"].append({"train cities": "all", "test city": city, "n": len(next(iter(every.values()), {})),
                            **{MODE_COLUMNS[m]: _cls(list(v.values())) for m, v in every.items()}})
    tables["VI"] = _latency(scores, main, "R" if "R" in modes else modes[0])
    k_rows = []
    for k in plan.k_sweep:
        s = scores.get("log-oracle-cluster", "R", f"k:{k}")
        doc = json.loads(Path(clusters[f"k{k}"]).read_text())
        row = {"K": k, "n": len(s), "R-CLS": _cls(list(s.values())), "inertia": round(doc["inertia"], 2),
               f"R - K={plan.k}": _text(paired(s, scores.get("log-oracle-cluster", "R", f"k:{plan.k}"), resamples))
               if plan.k in plan.k_sweep else "-"}
        if plan.k_sweep_heads:  # AdaptiveDriver w/ Log-BehaviorNet, the head trained for this K
            net = scores.get("log-net", "R", f"k:{k}")
            row["log-net R-CLS"] = _cls(list(net.values()))
            row[f"log-net R - K={plan.k}"] = (_text(paired(net, scores.get("log-net", "R", f"k:{plan.k}"),
                                                           resamples)) if plan.k in plan.k_sweep else "-")
        k_rows.append(row)
    comparisons, claims = _claims(plan, scores, logs, fits, held_out, margin, resamples)
    figures = _figures(plan, logs, fits, clusters, out)

    doc = {"name": plan.name, "config": str(plan.path), "machine": machine, "notes": notes, "r_agents": own,
           "sizes": {s: sum(log.split == s for log in logs) for s in ("train", "val", "test")},
           "models": models, "tables": tables, "k_sweep": k_rows, "comparisons": comparisons,
           "claims": {name: c["verdict"] for name, c in claims.items()}, "claim_details": claims,
           "figures": [p.name for p in figures]}
    atomic_write_text(out / "results.json", json.dumps(doc, indent=1))
    _rows_csv(out / "rows.csv", setups, setup_keys, rows)
    md = _markdown(plan, doc, r_note, figures)
    atomic_write_text(out / "results.md", md)
    return out / "results.md"


def _table_one(logs, fits) -> list[dict]:
    """The city-level fit beside the truth: synthetic cities' profile, or the median of the city's logs' true
    parameters (the driver-style world, where a city is a mixture of styles)."""
    doc = json.loads(Path(fits["city"]).read_text())
    fitted = [log for log in logs if log.split == "train"] or logs  # the logs the city fit was made from
    rows = []
    for city, p in sorted(doc["params"].items()):
        members = [log for log in fitted if log.city == city]
        profile = next((log.truth_city for log in members if log.truth_city), None)
        truths = [log.truth_log for log in members if log.truth_log]
        row = {"city": city, "logs": len(members), "agents": p.get("n_agents"),
               **{k: round(p[k], 2) if p.get("fitted", True) else None for k in PARAM_NAMES},
               "RMSE m": round(p["error"], 2) if p.get("error") is not None else None}
        if profile:
            row.update({f"true {k}": round(profile[k], 2) for k in PARAM_NAMES})
            row["truth"] = "city profile"
        elif truths:
            row.update({f"true {k}": round(float(np.median([t[k] for t in truths])), 2) for k in PARAM_NAMES})
            row["truth"] = f"median of {len(truths)} logs"
        rows.append(row)
    return rows


def _latency(scores: Scores, names: list[str], mode: str) -> list[dict]:
    """Per set-up the median over runs of each run's median planning call, and of its 95th percentile (ms)."""
    out = []
    base = None
    for name in names:
        block = scores.by.get((name, mode, "main"))
        if not block or not block["timing"]:
            continue
        medians = [t["planner_ms_median"] for ts in block["timing"].values() for t in ts]
        p95 = [t["planner_ms_p95"] for ts in block["timing"].values() for t in ts]
        row = {"setup": name, "planner": LABELS[name], "runs": len(medians),
               "median ms per call": round(float(np.median(medians)), 2),
               "p95 ms per call": round(float(np.median(p95)), 2)}
        if name == "pdm-closed":
            base = row["median ms per call"]
        out.append(row)
    for row in out:
        row["x PDM-Closed"] = round(row["median ms per call"] / base, 2) if base else None
    return out


def _claims(plan, scores: Scores, logs, fits, held_out, margin: float, resamples: int) -> tuple[list[dict], dict]:
    """Every paired comparison the paper makes (R-CLS, and NR-CLS where run) and the five claims."""
    comparisons = []

    def compare(claim: str, a: str, b: str, rule: str, mode: str = "R", part_a: str = "main",
                city: str | None = None, only: set[str] | None = None) -> dict:
        def of(name: str, part: str = "main") -> dict[str, float]:
            got = scores.get(name, mode, part, city)
            return got if only is None else {k: v for k, v in got.items() if k in only}

        d, deciding = None, "-"
        if scores.has(a, mode, part_a) and scores.has(b, mode):
            scores_a, scores_b = of(a, part_a), of(b)
            d = paired(scores_a, scores_b, resamples)
            deciding = decided_by(scores_a, scores_b) if d is not None else "-"
        row = {"claim": claim, "a": a if part_a == "main" else f"{a} ({part_a})", "b": b, "mode": mode,
               "rule": rule, **(d or {"n": 0}), "verdict": verdict(rule, d, margin), "decided_by": deciding}
        comparisons.append(row)
        return row

    modes = [m for m in ("R", "NR", "R-default") if m in plan.modes]
    for mode in modes:
        compare("reactive world vs constant velocity (same proposals)", "log-net", "pdm-closed-lc", "beats", mode)
        compare("reactive world vs constant velocity (same proposals)", "city-net", "pdm-closed-lc", "beats", mode)
        compare("reactive world vs constant velocity (same proposals): the upper bound", "truth", "pdm-closed-lc",
                "beats", mode)
        compare("lane-change proposals alone", "pdm-closed-lc", "pdm-closed", "beats", mode)
        compare("AdaptiveDriver vs PDM-Closed (the paper's Tables II, III)", "log-net", "pdm-closed", "beats", mode)
        compare("AdaptiveDriver vs PDM-Closed (the paper's Tables II, III)", "city-net", "pdm-closed", "beats", mode)
        compare("log clusters vs city models", "log-oracle-cluster", "city-oracle", "beats", mode)
        compare("log clusters vs city models", "log-net", "city-net", "beats", mode)
        compare("net close to oracle (Table IV)", "log-net", "log-oracle-cluster", "close", mode)
        compare("net close to oracle (Table IV)", "city-net", "city-oracle", "close", mode)
    ordering = [("pdm-closed", "log-net", "beats"), ("log-net", "log-oracle-cluster", "at most"),
                ("log-oracle-cluster", "truth", "at most")]
    for low, high, rule in ordering:  # PDM-Closed < net <= oracle <= truth
        compare(f"ordering: {low} {'<' if rule == 'beats' else '<='} {high}", high, low, rule, "R")
    tested = {log.id for log in logs if log.split == "test"}
    interactive = {log.id for log in logs if log.split == "test" and log.interactive}
    if interactive and interactive != tested:  # the paper's ordering where the ego must interact
        for low, high, rule in [("pdm-closed", "truth", "beats"), ("pdm-closed-lc", "truth", "beats"), *ordering]:
            compare(f"ordering on the interactive logs: {low} {'<' if rule == 'beats' else '<='} {high}", high,
                    low, rule, "R", only=interactive)
    pooled = {"a": {}, "b": {}}
    for city in held_out:
        row = compare("unseen city (Table V): held out vs trained on all", "log-net", "log-net", "close", "R",
                      f"hold-out:{city}", city)
        row["b"] = "log-net (all cities)"
        pooled["a"].update({f"{city}/{k}": v for k, v in scores.get("log-net", "R", f"hold-out:{city}").items()})
        pooled["b"].update({f"{city}/{k}": v for k, v in scores.get("log-net", "R", city=city).items()})

    def pick(claim_a: str, claim_b: str, mode: str = "R") -> dict | None:
        return next((c for c in comparisons if c["a"] == claim_a and c["b"] == claim_b and c["mode"] == mode), None)

    def claim(row: dict | None, what: str, why_missing: str) -> dict:
        if row is None or not row.get("n"):
            return {"verdict": "cannot tell", "evidence": why_missing}
        return {"verdict": row["verdict"], "evidence": f"{what}: {_text(row)} R-CLS points, rule '{row['rule']}'; "
                                                       f"logs differing: {row['decided_by']}"}

    claims = {"cities_differ": _cities_differ(logs, fits)}
    claims["log_clusters_beat_cities"] = claim(
        pick("log-oracle-cluster", "city-oracle"), "log-oracle-cluster - city-oracle",
        "needs the log-oracle-cluster and city-oracle set-ups in R mode")
    claims["reactive_world_beats_constant_velocity"] = claim(
        pick("log-net", "pdm-closed-lc"), "log-net - pdm-closed-lc (both with lane changes)",
        "needs the log-net and pdm-closed-lc set-ups in R mode")
    claims["net_close_to_oracle"] = claim(
        pick("log-net", "log-oracle-cluster"), f"log-net - log-oracle-cluster (margin {margin:g})",
        "needs the log-net and log-oracle-cluster set-ups in R mode")
    d = paired(pooled["a"], pooled["b"], resamples) if held_out else None
    claims["generalises_to_unseen_city"] = (
        {"verdict": verdict("close", d, margin),
         "evidence": f"held-out log head - all-city log head on the held-out cities' test logs, pooled over "
                     f"{', '.join(held_out)}: {_text(d)} R-CLS points, rule 'close' (margin {margin:g}); logs "
                     f"differing: {decided_by(pooled['a'], pooled['b'])}"}
        if d is not None else {"verdict": "cannot tell", "evidence": (
            f"fewer than 2 test logs in the held-out cities ({', '.join(held_out)})" if held_out
            else "no leave-one-city-out heads ([behaviornet] train = true and hold_out)")})
    return comparisons, claims


def _cities_differ(logs, fits) -> dict:
    from scipy import stats

    doc = json.loads(Path(fits["log"]).read_text())
    city_of = {log.id: log.city for log in logs}
    per_city: dict[str, list[list[float]]] = {}
    for key, p in doc["params"].items():
        if p.get("fitted", True) and key in city_of:
            per_city.setdefault(city_of[key], []).append([p[k] for k in PARAM_NAMES])
    groups = {c: np.array(v) for c, v in per_city.items() if len(v) >= 3}
    if len(groups) < 2:
        return {"verdict": "cannot tell", "evidence": "fewer than 2 cities with 3 or more fitted logs"}
    tests = []
    for j, name in enumerate(PARAM_NAMES):
        columns = [g[:, j] for g in groups.values()]
        if np.ptp(np.concatenate(columns)) == 0:
            continue
        test = stats.kruskal(*columns)
        tests.append((name, float(test.statistic), min(1.0, float(test.pvalue) * len(PARAM_NAMES))))
    significant = [t for t in tests if t[2] < SIGNIFICANCE]
    shown = ", ".join(f"{n} H={h:.1f} p_adj={p:.2g}" for n, h, p in tests)
    sizes = ", ".join(f"{c} {len(g)}" for c, g in sorted(groups.items()))
    if significant:
        result = "holds"
    elif min(len(g) for g in groups.values()) >= MIN_LOGS_FOR_NO_DIFFERENCE:
        result = "does not hold"
    else:
        result = "cannot tell"
    return {"verdict": result, "evidence": f"Kruskal-Wallis of per-log fits across cities (logs: {sizes}), "
                                           f"Bonferroni x5: {shown}"}


def _figures(plan, logs, fits, clusters, out: Path) -> list[Path]:
    """Fig. 1 (min gaps per city), Fig. 3 (t-SNE of every log's fit by city and by its cluster of K, the training
    logs' clusters with every other log in its nearest; min gaps of the most and least aggressive cluster)."""
    from cosim.behavior.cluster import fitted_rows
    from cosim.behavior.fit import following_datas, vehicle_min_gaps
    from cosim.paper.pipeline import cached_step, log_digests
    from cosim.scenario import load
    from cosim.viz.fit_report import min_gap_plot, tsne_plot

    def make(path: Path) -> None:  # per log, the min gap of every following vehicle (metres)
        gaps = {}
        for log in logs:
            data = following_datas([load(log.folder)], progress=False)[0]
            gaps[log.id] = [round(float(g), 3) for g in vehicle_min_gaps(data)]
        atomic_write_text(path, json.dumps(gaps))

    gaps = json.loads(cached_step(out / "figures" / "min_gaps.json", {"logs": log_digests(logs)}, make).read_text())
    by_city = {c: np.array([g for log in logs if log.city == c for g in gaps.get(log.id, [])])
               for c in sorted({log.city for log in logs})}
    paths = [min_gap_plot(by_city, out / "figures", "fig1_min_gap.png", "each vehicle")]
    doc = json.loads(Path(fits["log"]).read_text())
    cl = json.loads(Path(clusters[f"k{plan.k}"]).read_text())
    city_of = {log.id: log.city for log in logs}
    keys, x = fitted_rows(doc)
    chosen = [i for i, k in enumerate(keys) if k in city_of and k in cl["labels"]]
    if len(chosen) >= 5:
        labels = np.array([cl["labels"][keys[i]] for i in chosen])
        paths.append(tsne_plot(x[chosen], [city_of[keys[i]] for i in chosen], labels, cl["k"], plan.seed,
                               out / "figures", "fig3_tsne.png"))
    desired = [c["s0"] + 10.0 * c["T"] for c in cl["centroids"]]  # desired gap at 10 m/s: small = aggressive
    used = sorted({int(v) for v in cl["labels"].values()})
    if len(used) >= 2:
        most = min(used, key=lambda i: desired[i])
        least = max(used, key=lambda i: desired[i])
        groups = {f"cluster {i} ({'most' if i == most else 'least'} aggressive: s0 {cl['centroids'][i]['s0']:.1f} m,"
                  f" T {cl['centroids'][i]['T']:.1f} s)":
                  np.array([g for k, label in cl["labels"].items() if label == i for g in gaps.get(k, [])])
                  for i in (most, least)}
        paths.append(min_gap_plot(groups, out / "figures", "fig3_cluster_min_gap.png", "each vehicle"))
    return paths


def _rows_csv(path: Path, setups, setup_keys, rows) -> None:
    columns = ["setup", "mode", "part", "scenario_id", "city", "seed", "status", "score",
               "no_ego_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
               "ego_is_making_progress", "ego_progress_along_expert_route", "time_to_collision_within_bound",
               "speed_limit_compliance", "ego_is_comfortable", "planner_ms_median", "wall_s", "error", "job"]
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for setup, keys in zip(setups, setup_keys, strict=True):
            for key in keys:
                row = rows.get(key, {"job": key, "status": "missing"})
                timing = json.loads(row["timing"]) if row.get("timing") else {}
                writer.writerow({**row, "setup": setup.name, "mode": setup.mode, "part": setup.part,
                                 "planner_ms_median": timing.get("planner_ms_median")})
    tmp.replace(path)


def _markdown(plan, doc: dict, r_note: str, figures: list[Path]) -> str:
    t = doc["tables"]
    sizes = ", ".join(f"{n} {s}" for s, n in doc["sizes"].items())
    m = doc["machine"]
    lines = [f"# {plan.name}: the paper's experiments on cosim", "",
             f"Config `{doc['config']}`; logs: {sizes}; machine: {m['platform']}, Python {m['python']}, "
             f"{m['cpus']} CPUs, {m['workers']} workers ({m['backend']}). Models: "
             + ", ".join(f"{k} `{v}`" for k, v in doc["models"].items()) + ".", ""]
    lines += [f"- {note}" for note in doc["notes"]] + ([""] if doc["notes"] else [])
    lines += ["## Verdicts", "", "| claim | verdict | evidence |", "|---|---|---|"]
    lines += [f"| {name} | **{c['verdict']}** | {c['evidence']} |" for name, c in doc["claim_details"].items()]
    lines += ["", "Rules, from the 95 % bootstrap interval of the mean paired per-scenario difference: 'beats' "
              f"holds when it is above 0 and does not hold when its upper end is below the margin ({plan.margin:g} "
              f"R-CLS points); 'close' holds when its lower end is above -{plan.margin:g} and does not hold when its "
              f"upper end is below -{plan.margin:g}; otherwise cannot tell (cosim/paper/results.py).", ""]
    sections = [
        ("Table I: city-level IDM fit (Eq. 1, training logs) beside the truth", "I", ""),
        ("Table II: closed-loop scores per planner", "II", r_note),
        ("Table III: per city", "III", r_note),
        ("Table IV: oracle vs BehaviorNet worlds", "IV", r_note + " Differences: mean paired difference "
         "[95 % bootstrap interval] against the oracle."),
        ("Table V: leave-one-city-out (log head trained without the test city vs on all cities)", "V", r_note),
        ("Table VI: planning latency in closed loop", "VI", "Per-call wall time on this machine's CPU (one "
         "process per run), not the paper's RTX 3090."),
    ]
    for title, key, note in sections:
        lines += [f"## {title}", "", _md(t[key]) if t[key] else "(not run in this configuration)", ""]
        if note:
            lines += [note, ""]
    sweep_worlds = "log-oracle-cluster world" + (" and log-net with a log head trained per K" if plan.k_sweep_heads
                                                 else "")
    lines += [f"## K sweep ({sweep_worlds}, R-CLS on val; this config's K = {plan.k}, the paper's 16)", "",
              _md(doc["k_sweep"]), "", "## Paired comparisons (x100 R-CLS points unless the mode says NR)", "",
              _md([{**c, "difference": _text(c) if c.get("n") else "-"} for c in doc["comparisons"]],
                  ["claim", "a", "b", "mode", "difference", "rule", "verdict", "decided_by"]), "",
              f"decided_by: the logs whose own difference exceeds {DECISIVE_POINTS:g} points, of those both "
              f"scored, the {DECISIVE_NAMED} largest named.", "", "## Figures", ""]
    lines += [f"![{p.stem}](figures/{p.name})" for p in figures]
    return "\n".join(lines) + "\n"
