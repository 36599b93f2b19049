"""Sweep and run reports: Markdown tables plus PNG sensitivity curves and heatmaps (matplotlib, headless).

Scores are the closed-loop score x 100 (NR-CLS for log agents, R-CLS for IDM agents). A sensitivity curve shows,
per planner and city, the mean score over scenarios at each value of one swept parameter (the other swept
parameters averaged out) with the 25-75 % band over scenarios; a heatmap shows the mean score over two parameters.
"""

from __future__ import annotations

import itertools
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from cosim.core.run import RunResult
from cosim.errors import CosimError
from cosim.viz import pyplot


def _rows(source: Path) -> tuple[list[dict], int]:
    """Finished rows with parsed overrides, and the number of failed jobs."""
    if source.is_dir():
        rows = []
        for path in sorted(source.glob("*/result.json")):
            r = RunResult.load(path)
            c = r.config
            rows.append({"status": "done", "scenario_id": r.scenario_id, "city": r.city, "planner": c.planner,
                         "agents": c.agents, "params": c.params, "overrides": dict(c.overrides),
                         "override_mode": c.override_mode, "score": r.score})
        if not rows:
            raise CosimError("no results found (no */result.json)", source)
        return rows, 0
    from cosim.sweep.store import read_rows

    raw = read_rows(source)
    if not raw:
        raise CosimError("the results database has no rows yet", source)
    failed = sum(r["status"] != "done" for r in raw)
    rows = [{**r, "overrides": json.loads(r["overrides"] or "{}")} for r in raw if r["status"] == "done"]
    return rows, failed


def _setup(row: dict) -> str:
    """Planner, agents and source; with overrides, whether they set values or scale the source's (a factor 2 and
    a value 2 are different experiments)."""
    mode = f" ({row['override_mode']})" if row["overrides"] else ""
    return f"{row['planner']} / {row['agents']}:{row['params']}{mode}"


def _table(rows: list[dict], by: str) -> list[str]:
    setups = sorted({_setup(r) for r in rows})
    groups = sorted({r[by] for r in rows})
    lines = [f"| setup | {' | '.join(groups)} | all |", "|---" * (len(groups) + 2) + "|"]
    for setup in setups:
        cells = []
        for g in [*groups, None]:
            scores = [r["score"] for r in rows if _setup(r) == setup and (g is None or r[by] == g)]
            cells.append(f"{100 * np.mean(scores):.2f} ({len(scores)})" if scores else "-")
        lines.append(f"| {setup} | {' | '.join(cells)} |")
    return lines


UNITS = {"v0": "m/s", "s0": "m", "T": "s", "a": "m/s^2", "b": "m/s^2"}


def _axis_label(rows: list[dict], name: str) -> str:
    """What a swept axis holds: values in their unit, or factors of the source's values."""
    modes = {r["override_mode"] for r in rows if name in r["overrides"]}
    if modes == {"scale"}:
        return f"{name}: factor of the source's value"
    if modes == {"absolute"}:
        return f"{name} ({UNITS.get(name, '')})"
    return f"{name}: value ({UNITS.get(name, '')}) or factor (see legend)"


def _sensitivity(rows: list[dict], name: str, out: Path) -> Path:
    plt = pyplot()
    cities = ["all", *sorted({r["city"] for r in rows})]
    setups = sorted({_setup(r) for r in rows if name in r["overrides"]})
    fig, axes = plt.subplots(1, len(cities), figsize=(3.2 * len(cities), 3.2), sharey=True, squeeze=False)
    for ax, city in zip(axes[0], cities, strict=True):
        for setup in setups:
            per_value = defaultdict(lambda: defaultdict(list))  # value -> scenario -> scores
            for r in rows:
                if _setup(r) == setup and name in r["overrides"] and city in ("all", r["city"]):
                    per_value[r["overrides"][name]][r["scenario_id"]].append(r["score"])
            xs = sorted(per_value)
            by_scenario = [[100 * np.mean(v) for v in per_value[x].values()] for x in xs]
            mean = [np.mean(s) for s in by_scenario]
            lo = [np.percentile(s, 25) for s in by_scenario]
            hi = [np.percentile(s, 75) for s in by_scenario]
            line, = ax.plot(xs, mean, marker="o", label=setup)
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2)
        ax.set_title(city)
        ax.set_xlabel(_axis_label(rows, name))
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("score x 100")
    axes[0][-1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    path = out / f"sensitivity_{name}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _heatmaps(rows: list[dict], a: str, b: str, out: Path) -> Path:
    plt = pyplot()
    setups = sorted({_setup(r) for r in rows if a in r["overrides"] and b in r["overrides"]})
    xs = sorted({r["overrides"][a] for r in rows if a in r["overrides"]})
    ys = sorted({r["overrides"][b] for r in rows if b in r["overrides"]})
    fig, axes = plt.subplots(1, len(setups), figsize=(3.6 * len(setups), 3.2), squeeze=False)
    for ax, setup in zip(axes[0], setups, strict=True):
        grid = np.full((len(ys), len(xs)), np.nan)
        for i, y in enumerate(ys):
            for j, x in enumerate(xs):
                scores = [r["score"] for r in rows if _setup(r) == setup and r["overrides"].get(a) == x
                          and r["overrides"].get(b) == y]
                if scores:
                    grid[i, j] = 100 * np.mean(scores)
        image = ax.imshow(grid, origin="lower", cmap="viridis", aspect="auto")
        for i, j in itertools.product(range(len(ys)), range(len(xs))):
            if np.isfinite(grid[i, j]):
                ax.text(j, i, f"{grid[i, j]:.1f}", ha="center", va="center", color="white", fontsize=8)
        ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
        ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
        ax.set_xlabel(_axis_label(rows, a))
        ax.set_ylabel(_axis_label(rows, b))
        ax.set_title(setup, fontsize=8)
        fig.colorbar(image, ax=ax, shrink=0.8, label="score x 100")
    fig.tight_layout()
    path = out / f"heatmap_{a}_{b}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(source: str | Path, out: str | Path) -> Path:
    """Write ``out/report.md`` and its PNGs for a results database or a run folder; returns the Markdown path."""
    source, out = Path(source), Path(out)
    if not source.exists():
        raise CosimError("no such results database or run folder", source)
    rows, failed = _rows(source)
    out.mkdir(parents=True, exist_ok=True)
    swept = sorted({k for r in rows for k in r["overrides"]})
    lines = [f"# Report: {source.name}", "", f"{len(rows)} finished jobs, {failed} failed. Scores are the closed-loop "
             "score x 100 (NR-CLS with log agents, R-CLS with IDM agents); cells give the mean and (the number of "
             "jobs).", "", "## Per city", "", *_table(rows, "city"), ""]
    for name in swept:
        values = sorted({r["overrides"][name] for r in rows if name in r["overrides"]})
        lines += [f"## Sensitivity to {name}", "", f"Values: {', '.join(f'{v:g}' for v in values)}.", "",
                  f"![{name}]({_sensitivity(rows, name, out).name})", ""]
        table_rows = [{**r, "value": f"{name}={r['overrides'][name]:g}"} for r in rows if name in r["overrides"]]
        lines += [*_table(table_rows, "value"), ""]
    for a, b in itertools.combinations(swept, 2):
        lines += [f"## {a} x {b}", "", f"![{a} x {b}]({_heatmaps(rows, a, b, out).name})", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
