"""City statistics of a fit (``cosim fit ... --report DIR``): the paper's Fig. 1, Table I and clustering figure.

* ``min_gap.png``: per city, the distribution of each following vehicle's minimum net gap to its lead vehicle over
  the log (the paper's Fig. 1), with a two-sample Kolmogorov-Smirnov test between every pair of cities;
* the per-city parameter table in Table I's form: the city-level fit itself, or for log and agent fits the median
  (and interquartile range) of the per-log or per-agent parameters of each city, with agent counts;
* ``tsne.png`` (log and agent fits): a t-SNE embedding of the standardised per-log (per-agent) parameters,
  coloured by city and by the k-means++ clusters of ``cosim cluster`` (same k, written as ``clusters.json``),
  with a Kruskal-Wallis test per parameter across cities.
Everything lands in ``DIR/report.md`` beside the PNGs.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np

from cosim.behavior.cluster import DEFAULT_K, cluster_rows
from cosim.behavior.fit import ego_min_gap, vehicle_min_gaps
from cosim.behavior.idm import FollowingData
from cosim.core.params import PARAM_NAMES
from cosim.core.scenario import Scenario
from cosim.errors import CosimError
from cosim.fileio import atomic_write_text
from cosim.viz import pyplot

SIGNIFICANCE = 0.05


def min_gap_plot(gaps: dict[str, np.ndarray], out: Path, name: str, what: str) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    top = max((float(np.percentile(g, 98)) for g in gaps.values() if len(g)), default=10.0)
    bins = np.linspace(0.0, max(top, 1.0), 30)
    for city, g in gaps.items():
        if len(g):
            ax.hist(np.clip(g, 0, bins[-1]), bins=bins, density=True, histtype="step", lw=1.6,
                    label=f"{city} (n={len(g)}, median {np.median(g):.1f} m)")
    ax.set_xlabel(f"minimum gap of {what} to its lead vehicle over a log (m)")
    ax.set_ylabel("density")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = out / name
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def gap_table(gaps: dict[str, np.ndarray], counted: str, stats, group: str = "city") -> list[str]:
    """Per group (city or style) the count, median and 10/90 % of min gaps, then pairwise two-sample
    Kolmogorov-Smirnov tests."""
    lines = [f"| {group} | {counted} | median m | 10 % | 90 % |", "|---|---|---|---|---|"]
    for c, g in gaps.items():
        lines.append(f"| {c} | {len(g)} | " + (" | ".join(f"{np.percentile(g, q):.2f}" for q in (50, 10, 90))
                                               if len(g) else "- | - | -") + " |")
    pairs = [(a, b) for a, b in itertools.combinations(gaps, 2) if len(gaps[a]) >= 5 and len(gaps[b]) >= 5]
    if pairs:
        lines += ["", "Two-sample Kolmogorov-Smirnov tests of the min-gap distributions (significant at "
                  f"p < {SIGNIFICANCE}, no correction for multiple comparisons):", "", "| cities | KS D | p | |",
                  "|---|---|---|---|"]
        for a, b in pairs:
            test = stats.ks_2samp(gaps[a], gaps[b])
            lines.append(f"| {a} vs {b} | {test.statistic:.3f} | {test.pvalue:.3g} | "
                         f"{'significant' if test.pvalue < SIGNIFICANCE else 'not significant'} |")
    return lines


def tsne_plot(x: np.ndarray, cities: list[str], labels: np.ndarray | None, k: int, seed: int, out: Path,
              name: str = "tsne.png") -> Path:
    """t-SNE of the standardised rows, coloured by city and (where ``labels`` is given) by cluster."""
    from sklearn.manifold import TSNE

    plt = pyplot()
    z = (x - x.mean(axis=0)) / np.where(x.std(axis=0) > 0, x.std(axis=0), 1.0)
    perplexity = float(min(30.0, max(2.0, (len(z) - 1) / 3)))
    emb = TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed).fit_transform(z)
    fig, axes = plt.subplots(1, 2 if labels is not None else 1, figsize=(10 if labels is not None else 5.2, 4.4))
    axes = np.atleast_1d(axes)
    for city in sorted(set(cities)):
        mask = np.array([c == city for c in cities])
        axes[0].scatter(emb[mask, 0], emb[mask, 1], s=14, label=city)
    axes[0].legend(fontsize=7)
    axes[0].set_title("by city")
    if labels is not None:
        axes[1].scatter(emb[:, 0], emb[:, 1], s=14, c=labels, cmap="tab20", vmin=0, vmax=max(k - 1, 1))
        axes[1].set_title(f"by k-means++ cluster (k = {k}, as cosim cluster --k {k})")
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_xlabel("t-SNE 1 (no unit)")
        ax.set_ylabel("t-SNE 2 (no unit)")
    fig.tight_layout()
    path = out / name
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_fit_report(doc: dict, scenarios: list[Scenario], datas: list[FollowingData], out: Path,
                     seed: int = 0, k: int = DEFAULT_K) -> Path:
    """Write the report of one fit document (``cosim fit``'s PARAMS.json) on its scenarios. The t-SNE's clusters
    are ``cosim cluster --k k``'s (the same function, restarts and seed), written beside it as clusters.json."""
    from scipy import stats

    out.mkdir(parents=True, exist_ok=True)
    city_of = {s.id: s.city for s in scenarios}
    cities = sorted(set(city_of.values()))
    ego = {c: np.array([g for s in scenarios if s.city == c and (g := ego_min_gap(s)) is not None]) for c in cities}
    every = {c: np.concatenate([vehicle_min_gaps(d) for s, d in zip(scenarios, datas, strict=True) if s.city == c]
                               or [np.zeros(0)]) for c in cities}
    level = doc["level"]
    params = {k: v for k, v in doc["params"].items() if v.get("fitted", True)}
    unfitted = len(doc["params"]) - len(params)
    unreliable = sum(not v.get("reliable", True) for v in params.values())
    lines = [f"# Behaviour report: {level}-level fit of {len(scenarios)} scenarios", "",
             f"Grid: {', '.join(f'{k} {min(v)}..{max(v)} ({len(v)})' for k, v in doc['grid'].items())}; "
             f"{doc['refine_rounds']} refinement rounds; rollout window "
             f"{'the whole log' if not doc.get('window_s') else str(doc['window_s']) + ' s'}; "
             f"{doc['left_out_agents']} agents left out (stationary or never following); {unfitted} entries without "
             f"a fit (no identifiable agent), {unreliable} of the {len(params)} fitted ones unreliable "
             f"({doc.get('reliable_rule', 'no rule recorded')}).", "",
             "## Minimum gap of the ego to its lead vehicle (the paper's Fig. 1)", "",
             f"![ego min gap]({min_gap_plot(ego, out, 'min_gap.png', 'the ego').name})", "",
             *gap_table(ego, "logs with a lead vehicle", stats), "",
             "## Minimum gap of every following vehicle to its lead vehicle", "",
             f"![vehicle min gaps]({min_gap_plot(every, out, 'min_gap_all_vehicles.png', 'each vehicle').name})",
             "", *gap_table(every, "following vehicles", stats)]
    lines += ["", "## Parameters per city (Table I's form)", ""]
    if level == "city":
        lines += ["| city | v0 | s0 | T | a | b | RMSE m | agents |", "|---|---|---|---|---|---|---|---|"]
        for c in cities:
            p = params.get(c)
            if p is not None:
                lines.append(f"| {c} | " + " | ".join(f"{p[k]:.2f}" for k in PARAM_NAMES)
                             + f" | {p['error']:.2f} | {p['n_agents']} |")
        lines += ["", "A t-SNE of per-log parameters needs a log-level fit (cosim fit --level log --report DIR)."]
    else:
        key_city = {k: city_of.get(k.split("/")[0]) for k in params}
        keys = sorted(k for k in params if key_city[k] is not None)
        x = np.array([[params[k][n] for n in PARAM_NAMES] for k in keys])
        unit = "log" if level == "log" else "agent"
        lines += [f"Median (25-75 %) of the per-{unit} parameters.", "",
                  f"| city | {unit}s | " + " | ".join(PARAM_NAMES) + " |", "|---" * (len(PARAM_NAMES) + 2) + "|"]
        for c in cities:
            rows = x[[key_city[k] == c for k in keys]]
            if len(rows):
                cells = [f"{np.median(rows[:, j]):.2f} ({np.percentile(rows[:, j], 25):.2f}-"
                         f"{np.percentile(rows[:, j], 75):.2f})" for j in range(len(PARAM_NAMES))]
                lines.append(f"| {c} | {len(rows)} | " + " | ".join(cells) + " |")
        groups = [[x[[key_city[k] == c for k in keys], j] for c in cities] for j in range(len(PARAM_NAMES))]
        if len(cities) > 1 and all(len(g) >= 3 for g in groups[0]):
            lines += ["", f"Kruskal-Wallis test across cities per parameter (significant at p < {SIGNIFICANCE}):",
                      "", "| parameter | H | p | |", "|---|---|---|---|"]
            for name, g in zip(PARAM_NAMES, groups, strict=True):
                if np.ptp(np.concatenate(g)) == 0:
                    lines.append(f"| {name} | - | - | constant |")
                    continue
                test = stats.kruskal(*g)
                lines.append(f"| {name} | {test.statistic:.2f} | {test.pvalue:.3g} | "
                             f"{'significant' if test.pvalue < SIGNIFICANCE else 'not significant'} |")
        if len(keys) >= 5:
            try:
                clusters = cluster_rows(keys, x, k, seed=seed, unit=f"{unit}s")
            except CosimError as err:
                clusters, why = None, str(err)
            labels = None if clusters is None else np.array([clusters["labels"][key] for key in keys])
            path = tsne_plot(x, [key_city[key] for key in keys], labels, k, seed, out)
            lines += ["", f"## t-SNE of the per-{unit} parameters", "", f"![t-SNE]({path.name})", "",
                      f"Standardised (v0, s0, T, a, b) of {len(keys)} {unit}s, coloured by city"]
            if clusters is None:
                lines[-1] += f"; not clustered: {why.replace('--k', '--report-k')}."
            else:
                atomic_write_text(out / "clusters.json", json.dumps(clusters, indent=1))
                lines[-1] += (f" and by k-means++ cluster with k = {k}: the clusters `cosim cluster --k {k}` makes "
                              "of the same fit (clusters.json).")
    styles = {sc.id: sc.metadata.get("truth", {}).get("style") for sc in scenarios}
    if any(styles.values()):
        lines += _style_sections(doc, scenarios, datas, styles, out, stats)
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


#: Layouts of the driver-style world whose logs identify a style best (interaction or signals); the others (free
#: flow) are reported apart: steady following identifies little.
IDENTIFYING_LAYOUTS = ("intersection", "signal", "queue", "merge", "cutin", "stopgo", "exit-low", "exit-medium",
                       "exit-high")


def _style_sections(doc: dict, scenarios: list[Scenario], datas: list[FollowingData], styles: dict, out: Path,
                    stats) -> list[str]:
    """For logs with a true driver style (the style world): min gaps per style, and for log-level fits how often
    the prototype nearest to a log's fit is its true style (the confusion of the two), nearest in parameters and
    nearest by the fit's own objective (the prototype of least Eq. 1 cost on the log: the least rise of the cost
    above the fit's minimum)."""
    from cosim.behavior.fit import log_cost
    from cosim.io.styles import STYLES, nearest_style, prototype_profiles

    names = [n for n in STYLES if n in set(styles.values())]
    every = {n: np.concatenate([vehicle_min_gaps(d) for sc, d in zip(scenarios, datas, strict=True)
                                if styles[sc.id] == n] or [np.zeros(0)]) for n in names}
    lines = ["", "## Minimum gap of every following vehicle per true driver style", "",
             f"![min gaps per style]({min_gap_plot(every, out, 'min_gap_per_style.png', 'each vehicle').name})", "",
             *gap_table(every, "following vehicles", stats, group="style")]
    if doc["level"] != "log":
        return lines
    layout = {sc.id: sc.metadata.get("layout", "") for sc in scenarios}
    profiles = prototype_profiles()
    prototype_names, prototypes = list(profiles), np.stack(list(profiles.values()))
    data_of = {sc.id: d for sc, d in zip(scenarios, datas, strict=True)}
    window_s = float(doc.get("window_s", 0.0))

    def least_cost(sid: str) -> str:
        return prototype_names[int(np.argmin(log_cost(prototypes, data_of[sid], window_s)))]

    rows = [(sid, styles[sid], nearest_style(p), least_cost(sid))
            for sid, p in doc["params"].items() if p.get("fitted", True) and styles.get(sid) and sid in data_of]
    lines += ["", "## Recovering each log's driver style from its fit", "",
              "The prototype nearest to the log's fit against the log's true style, nearest in two senses: in "
              "parameters (v0 as a factor of the limit; distances in units of each parameter's spread over the "
              "prototypes), and by the fit's own objective (the prototype of least Eq. 1 cost on the log, "
              f"{window_s:g}-s windows as the fit: the least rise above the fit's minimum). A fit that wanders along "
              "a direction the log barely constrains (a, b where lanes change) moves far in parameters at almost "
              "no cost: the first misses the style where the second still finds it.", "",
              "| logs | n | nearest prototype in parameters = true style | least-cost prototype = true style |",
              "|---|---|---|---|"]
    for label, keep in (("interactive and signalised layouts", lambda sid: layout[sid] in IDENTIFYING_LAYOUTS),
                        ("free-flow layouts", lambda sid: layout[sid] not in IDENTIFYING_LAYOUTS),
                        ("all", lambda sid: True)):
        picked = [(t, f, c) for sid, t, f, c in rows if keep(sid)]
        if picked:
            near, least = sum(t == f for t, f, _ in picked), sum(t == c for t, _, c in picked)
            lines.append(f"| {label} | {len(picked)} | {near} ({100 * near / len(picked):.0f} %) | {least} "
                         f"({100 * least / len(picked):.0f} %) |")
    for title, column in (("nearest prototype of the fit in parameters", 2), ("least-cost prototype", 3)):
        lines += ["", f"Confusion (rows: true style, columns: {title}), all fitted logs:", "",
                  "| true \\ prototype | " + " | ".join(STYLES) + " |", "|---" * (len(STYLES) + 1) + "|"]
        for true in STYLES:
            counts = [sum(1 for row in rows if row[1] == true and row[column] == fitted) for fitted in STYLES]
            if sum(counts):
                lines.append(f"| {true} | " + " | ".join(str(c) for c in counts) + " |")
    atomic_write_text(out / "style_recovery.json", json.dumps(
        {"logs": {sid: {"true": t, "nearest": f, "least_cost": c, "layout": layout[sid]} for sid, t, f, c in rows}},
        indent=1))
    return lines
