"""AdaptiveDriver against PDM-Closed in reactive closed loop (R-CLS), per layout and per city, with paired
per-scenario differences and their bootstrap 95 % intervals.

    python tools/eval_adaptive.py [--scenarios scenarios/synthetic-styles] [--worlds truth default ...]
        [--fits-city CITY.json] [--fits-log LOG.json] [--clusters CLUSTERS.json] [--model-log shipped:log]
        [--runs DIR] [--workers 2] [--interactive-only] [--unroll coupled|fixed]

World names: any --world source, ``log-oracle-cluster`` (log-oracle with --clusters: the log's cluster centroid)
and NAME-fixed (that world with --unroll fixed).

Every set-up runs with SUMO's IDM agents driven by their true parameters (``--agents idm --params truth``), so the
world the planner is scored in is the one ``truth`` models. Baselines: PDM-Closed as tuplan_garage's (no lane
changes) and PDM-Closed with the same lane-change proposals as adaptive-driver (``pdm-closed-lc``), so that a gain
of the reactive world is told apart from one of the lane changes. Runs are kept under --runs/NAME, one pool of
--workers processes for every set-up; a scenario's run there is reused where it finished with the same
configuration at its planner's current results revision (cosim.core.run.RESULTS_REVISION), and run again
otherwise (an interrupted evaluation resumes; a folder made with other options, or before a change of cosim that
moves results, is not handed back as current). Prints Markdown tables and writes DIR/adaptive.csv.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from cosim.core.run import RunConfig
from cosim.experiment.runner import check_config, run_batches
from cosim.metrics import paired_difference
from cosim.scenario import find_scenarios, load


def setups(args) -> dict[str, RunConfig]:
    base = dict(agents="idm", params="truth")
    out = {"pdm-closed": RunConfig(planner="pdm-closed", **base),
           "pdm-closed-lc": RunConfig(planner="pdm-closed", lane_change="on", **base)}
    for name in args.worlds:  # a world name, "log-oracle-cluster" (the log's cluster centroid), "-fixed" suffix
        world = name.removesuffix("-fixed").removesuffix("-cluster")
        extra = {"unroll": "fixed" if name.endswith("-fixed") else args.unroll}
        if world == "city-oracle":
            extra["fits"] = args.fits_city
        elif world == "log-oracle":
            extra["fits"] = args.fits_log
            if name.endswith("-cluster"):
                extra["clusters"] = args.clusters
        elif world == "city-net":
            extra["model"] = args.model_city
        elif world in ("log-net", "ensemble"):
            extra["model"] = args.model_log
        elif world == "agent-net":
            extra["model"] = args.model_agent
        out[name] = RunConfig(planner="adaptive-driver", world=world, lane_change=args.lane_change, **base, **extra)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", type=Path, default=Path("scenarios/synthetic-styles"))
    ap.add_argument("--worlds", nargs="+", default=["truth", "default"])
    ap.add_argument("--fits-city", default="")
    ap.add_argument("--fits-log", default="")
    ap.add_argument("--clusters", default="", help="a cosim cluster file for log-oracle-cluster")
    ap.add_argument("--model-city", default="shipped:city")
    ap.add_argument("--model-log", default="shipped:log")
    ap.add_argument("--model-agent", default="shipped:agent")
    ap.add_argument("--unroll", default="coupled", choices=("coupled", "fixed"))
    ap.add_argument("--lane-change", default="on", choices=("on", "off"), help="adaptive-driver's (default on)")
    ap.add_argument("--runs", type=Path, default=Path("runs/adaptive"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--interactive-only", action="store_true", help="only the logs ground truth marks interactive")
    args = ap.parse_args(argv)
    folders = find_scenarios([args.scenarios])
    if args.interactive_only:
        folders = [f for f in folders if load(f).metadata.get("interactive", False)]
    configs = setups(args)
    for config in configs.values():
        check_config(config)
    done = run_batches([(folders, config, args.runs / name) for name, config in configs.items()],
                       workers=args.workers, desc="evaluate", reuse=True)
    results = {name: {r.scenario_id: r for r in runs} for name, (runs, _) in zip(configs, done, strict=True)}
    ids = sorted(set.intersection(*(set(r) for r in results.values())))
    base = results["pdm-closed"]
    groups = [("all", ids)]
    for key in ("scenario_type", "city"):
        for value in sorted({getattr(base[i], key) for i in ids}):
            groups.append((value, [i for i in ids if getattr(base[i], key) == value]))
    tables = {"R-CLS (x100) per set-up": [], "paired difference vs pdm-closed-lc, mean [95 % bootstrap]": [],
              "paired difference vs pdm-closed, mean [95 % bootstrap]": []}
    for group, members in groups:
        scores = {name: np.array([results[name][i].score for i in members]) for name in configs}
        means, vs_lc, vs_pdm = ({"group": group, "n": len(members)} for _ in range(3))
        for name, values in scores.items():
            means[name] = round(100 * values.mean(), 2)
            compared = [(vs_pdm, "pdm-closed")] if name != "pdm-closed" else []
            if name not in ("pdm-closed", "pdm-closed-lc"):
                compared.append((vs_lc, "pdm-closed-lc"))
            for row, ref in compared:
                mean, lo, hi = paired_difference(values, scores[ref])
                row[name] = f"{100 * mean:+.2f} [{100 * lo:+.2f}, {100 * hi:+.2f}]"
        for title, row in zip(tables, (means, vs_lc, vs_pdm), strict=True):
            tables[title].append(row)
    for title, rows in tables.items():
        columns = list(rows[0])
        print(f"\n{title}\n")
        print("| " + " | ".join(columns) + " |")
        print("|" + "---|" * len(columns))
        for row in rows:
            print("| " + " | ".join(str(row.get(c, "")) for c in columns) + " |")
    rows = [{"group": m["group"], "n": m["n"], **{f"{k} R-CLS": v for k, v in m.items() if k not in ("group", "n")},
             **{f"{k} - pdm-closed-lc": v for k, v in lc.items() if k not in ("group", "n")}}
            for m, lc in zip(tables["R-CLS (x100) per set-up"],
                             tables["paired difference vs pdm-closed-lc, mean [95 % bootstrap]"], strict=True)]
    columns = list(rows[0])
    timing = {name: float(np.median([r.timing["planner_ms_median"] for r in results[name].values()]))
              for name in configs}
    print("\nmedian of the scenarios' median planning call (ms): " +
          ", ".join(f"{k} {v:.2f}" for k, v in timing.items()))
    args.runs.mkdir(parents=True, exist_ok=True)
    with open(args.runs / "adaptive.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
