"""Acceptance and conversion benchmark of the importers on the real data in ../shared/data (issue 3).

    python tools/bench_importers.py [--data ../shared/data] [--workers 2] [--out DIR] [--datasets NAME ...]

For every dataset: convert every source (timing the importer), build each scenario's SUMO network in a cold cache
(timing netconvert and the lane map), then run every scenario with ``--planner log-replay --agents log`` and with
``--agents idm --params default`` and count what ran, teleports, placement errors and realism; every failure is
listed with its reason; per dataset also the scenarios with an expert route, connectors, the connectors with logged
signal states, the lanes whose limit is not the importer's default (so came from the source; a source limit equal to
the default is counted as defaulted) and the lanes with the source's own outline. nuPlan's logs come without maps
(not public); they are converted here against a corridor map built from each log's own ego path
(tests/nuplan_fixture.py), which exercises the database side end to end but says nothing about real nuPlan maps. The
conversion target is <= 1 s per 20-s scenario including netconvert; the baseline beside it is the importer alone
(reading and building the Scenario), measured in the same process.
"""

from __future__ import annotations

import argparse
import os
import sqlite3
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

DATASETS = (("argoverse2", "av2"), ("commonroad_ngsim", "commonroad"),
            ("nuscenes_mini_scenarionet", "scenarionet"), ("nuplan_db", "nuplan"), ("waymo_open_motion", "waymo"))


def _nuplan_fixture_maps(db_folder: Path, root: Path) -> dict[str, Path]:
    """Per log, a MAP_ROOT holding a corridor map along its ego path (MAP_ROOT/<location>/<version>/map.gpkg)."""
    from nuplan_fixture import corridor_map

    from cosim.geometry import along_heading
    from cosim.io.nuplan import REAR_AXLE_TO_CENTER_M, read_log

    for db in sorted(db_folder.glob("*.db")):
        log = read_log(db)
        epsg = sqlite3.connect(db).execute("SELECT epsg FROM ego_pose LIMIT 1").fetchone()[0]
        e = log.ego[::2]
        route = np.column_stack(along_heading(e[:, 0], e[:, 1], e[:, 2], REAR_AXLE_TO_CENTER_M))
        route = route[np.r_[True, np.linalg.norm(np.diff(route, axis=0), axis=1) > 0.5]]
        corridor_map(root / db.stem / log.map_version / "fixture" / "map.gpkg", int(epsg), route)
    return {db.stem: root / db.stem for db in sorted(db_folder.glob("*.db"))}


def _run_one(job):
    folder, agents = job
    from cosim.experiment.runner import RunConfig, simulate
    from cosim.scenario import load

    scenario = load(folder)
    try:
        result, _ = simulate(scenario, RunConfig("log-replay", agents, "default"))
        result = result.to_dict()
    except Exception as err:  # every failure is reported with its reason
        return scenario.id, None, f"{type(err).__name__}: {err}"
    return scenario.id, result, None


def _default_limits(fmt: str) -> set[float]:
    """The limits an importer gives lanes its source has none for (a lane at one of them counts as defaulted)."""
    from cosim.io import argoverse2, commonroad, nuplan, scenarionet, waymo

    if fmt == "commonroad":
        return {v for pair in (*commonroad.DEFAULT_LIMITS.values(), commonroad.OTHER_LIMITS) for v in pair}
    module = {"av2": argoverse2, "nuplan": nuplan, "scenarionet": scenarionet, "waymo": waymo}[fmt]
    return {module.DEFAULT_SPEED_LIMIT}


def _dataset(name: str, fmt: str, data: Path, work: Path, workers: int) -> dict:
    from cosim.env.env import prepare_network
    from cosim.io.sources import ConvertOptions, convert_source, find_sources
    from cosim.scenario import save

    folder = data / name
    maps = _nuplan_fixture_maps(folder, work / "maps") if fmt == "nuplan" else {}
    sources, _skipped = find_sources([folder], fmt)
    defaults = {round(v, 2) for v in _default_limits(fmt)}
    rows, failures = [], []
    out = work / name
    for source in sources:
        t0 = time.perf_counter()
        try:
            scenarios = convert_source(source, ConvertOptions(map_root=maps.get(source.path.stem)))
        except Exception as err:
            failures.append((source.path.name, "convert", f"{type(err).__name__}: {err}"))
            continue
        importer_s = (time.perf_counter() - t0) / max(len(scenarios), 1)
        for scenario in scenarios:
            t1 = time.perf_counter()
            prepare_network(scenario)
            network_s = time.perf_counter() - t1
            save(scenario, out / scenario.id)
            lights, lanes = scenario.traffic_lights, scenario.lane_graph.lanes
            rows.append({"id": scenario.id, "steps": scenario.num_steps, "agents": scenario.agents.num,
                         "importer_s": importer_s, "network_s": network_s, "seconds": scenario.num_steps * 0.1,
                         "route": bool(scenario.route), "lanes": len(lanes),
                         "limited": sum(round(lane.speed_limit, 2) not in defaults for lane in lanes),
                         "outlined": sum(lane.polygon is not None for lane in lanes),
                         "connectors": sum(lane.is_connector for lane in lanes),
                         "signalised": 0 if lights is None else len(lights.lane_ids)})
    runs = {}
    seen = sorted({r["id"] for r in rows})
    for agents in ("log", "idm"):
        jobs = [(out / i, agents) for i in seen]
        with ProcessPoolExecutor(workers) as pool:
            results = list(pool.map(_run_one, jobs))
        ok = [r for _, r, e in results if e is None]
        for scenario_id, _, err in results:
            if err is not None:
                failures.append((scenario_id, agents, err))
        teleported = [r["scenario_id"] for r in ok if r["validity"]["teleports"]]
        for scenario_id in teleported:
            failures.append((scenario_id, agents, "teleports"))
        medians = [r["validity"]["median_placement_error_m"] for r in ok
                   if r["validity"]["median_placement_error_m"] is not None]
        ades = [r["realism"]["ade_m"] for r in ok if r["realism"]["ade_m"] is not None]
        runs[agents] = {"ran": len(ok), "clean": len(ok) - len(teleported), "total": len(jobs),
                        "teleports": sum(r["validity"]["teleports"] for r in ok),
                        "median_placement_m": float(np.median(medians)) if medians else None,
                        "max_placement_m": max((r["validity"]["max_placement_error_m"] for r in ok), default=None),
                        "ade_m": float(np.mean(ades)) if ades else None,
                        "unmatched": sum(len(r["validity"]["unmatched_agents"]) for r in ok)}
    return {"name": name, "format": fmt, "sources": len(sources), "rows": rows, "runs": runs, "failures": failures}


def _share(rows: list[dict], key: str) -> str:
    lanes = sum(x["lanes"] for x in rows)
    return f"{100 * sum(x[key] for x in rows) / lanes:.0f} %" if lanes else "-"


def _ms(values) -> str:
    return f"{1e3 * statistics.median(values):.0f}" if values else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=Path(os.environ.get("COSIM_SHARED_DATA",
                                                                          ROOT.parent / "shared" / "data")))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=None, help="also write the report as Markdown here")
    parser.add_argument("--datasets", nargs="+", choices=[name for name, _ in DATASETS], default=None,
                        help="only these folders of --data (default: every one present)")
    args = parser.parse_args()
    if not args.data.is_dir():
        raise SystemExit(f"no data at {args.data} (set COSIM_SHARED_DATA or pass --data)")
    with tempfile.TemporaryDirectory(prefix="cosim-bench-importers-") as tmp:
        os.environ["COSIM_CACHE"] = str(Path(tmp) / "cache")  # cold network cache: netconvert is timed
        reports = [_dataset(name, fmt, args.data, Path(tmp), args.workers) for name, fmt in DATASETS
                   if (args.data / name).is_dir() and (args.datasets is None or name in args.datasets)]
    lines = ["| dataset | sources | scenarios | agents | importer ms/scen. | +network ms/scen. | total ms, median / "
             "max (20-s scen.) | log runs clean | idm runs clean | teleports | median / max placement m | IDM ADE m "
             "| unmatched agents | with route | connectors / scen. | signalised connectors (scen.) "
             "| lanes with a limit from the source | lanes with the source's outline |", "|" + "---|" * 18]
    for r in reports:
        rows = r["rows"]
        long = [x["importer_s"] + x["network_s"] for x in rows if x["seconds"] >= 19.0]
        total = f"{_ms(long)} / {1e3 * max(long):.0f} ({len(long)})" if long else "- (0)"
        log, idm = r["runs"]["log"], r["runs"]["idm"]
        place = (f"{log['median_placement_m']:.3f} / {log['max_placement_m']:.3f}"
                 if log["median_placement_m"] is not None else "-")
        ade = f"{idm['ade_m']:.2f}" if idm["ade_m"] is not None else "-"
        lines.append(f"| {r['name']} | {r['sources']} | {len(rows)} | {sum(x['agents'] for x in rows)} | "
                     f"{_ms([x['importer_s'] for x in rows])} | {_ms([x['network_s'] for x in rows])} | {total} | "
                     f"{log['clean']}/{log['total']} | {idm['clean']}/{idm['total']} | "
                     f"{log['teleports']} + {idm['teleports']} | {place} | {ade} | {log['unmatched']} | "
                     f"{sum(x['route'] for x in rows)}/{len(rows)} | "
                     f"{statistics.mean(x['connectors'] for x in rows) if rows else 0:.1f} | "
                     f"{sum(x['signalised'] for x in rows)} ({sum(x['signalised'] > 0 for x in rows)}) | "
                     f"{_share(rows, 'limited')} | {_share(rows, 'outlined')} |")
    all_runs = sum(r["runs"][a]["total"] for r in reports for a in ("log", "idm"))
    clean = sum(r["runs"][a]["clean"] for r in reports for a in ("log", "idm"))
    lines.append("")
    lines.append(f"clean runs (0 teleports): {clean}/{all_runs} = {100 * clean / max(all_runs, 1):.1f} %")
    failures = [(r["name"], *f) for r in reports for f in r["failures"]]
    lines.append(f"failures: {len(failures)}")
    lines += [f"- {name}: {sid} ({stage}): {reason}" for name, sid, stage, reason in failures]
    text = "\n".join(lines)
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "importers.md").write_text(text + "\n")


if __name__ == "__main__":
    main()
