"""The ``cosim`` command."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from cosim.errors import CosimError, warn


def _shipped_scenarios() -> Path:
    return Path(__file__).resolve().parents[1] / "scenarios" / "synthetic-cities"


def _add_convert(sub) -> None:
    from cosim.io import FORMATS

    p = sub.add_parser("convert", help="turn recorded logs into canonical scenarios",
                       description="Convert recorded logs (files, or folders searched recursively) into scenario "
                                   "folders DIR/<scenario_id>/: nuPlan log databases (with their GeoPackage map), "
                                   "Argoverse 2 forecasting scenarios and sensor logs, CommonRoad XML (2018b, "
                                   "2020a, plain or gzipped), ScenarioNet pickles and Waymo Open Motion "
                                   "tfrecords. Nothing is written unless every source converts.")
    p.add_argument("sources", nargs="+", metavar="SRC", type=Path, help="files or folders")
    p.add_argument("--format", choices=("auto", *FORMATS), default="auto", help="input format (default: detect)")
    p.add_argument("--ego", default="longest",
                   help="CommonRoad has no recorded ego: 'longest' (the vehicle present longest, default), an "
                        "obstacle id, or 'none' (an ego-less scenario: for cosim fit, not for cosim run)")
    p.add_argument("--map-root", type=Path, default=None,
                   help="nuPlan: the maps folder (MAP_ROOT/<location>/<version>/map.gpkg)")
    p.add_argument("--infer-map", action="store_true",
                   help="nuPlan without a map: an approximate lane graph from the recorded paths (no neighbours, no "
                        "intersections, no signals; see the README)")
    p.add_argument("--min-gap-s", type=float, default=15.0,
                   help="nuPlan: at most one scenario of a type per so many seconds of log (default 15)")
    p.add_argument("--stride-s", type=float, default=15.0,
                   help="nuPlan logs without scenario tags: a scenario every so many seconds (default 15)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _cmd_convert(args) -> int:
    import time

    from tqdm import tqdm

    from cosim.io.sources import ConvertOptions, convert_source, find_sources
    from cosim.scenario import save

    if args.infer_map and args.map_root is not None:
        raise CosimError("--infer-map and --map-root exclude each other: a log uses its map or an inferred one")
    for name in ("min_gap_s", "stride_s"):
        if not getattr(args, name) > 0:
            raise CosimError(f"--{name.replace('_', '-')} must be positive, got {getattr(args, name)}")
    sources, skipped = find_sources(args.sources, args.format)
    if not sources:
        raise CosimError("no convertible files found", args.sources[0])
    options = ConvertOptions(args.ego, args.map_root, args.min_gap_s, args.stride_s, args.infer_map)
    converted = []  # convert everything first: a bad source stops the command before anything is written
    stats: dict[str, list] = {}
    for source in tqdm(sources, desc="convert", unit="source", disable=args.quiet, leave=False):
        t0 = time.perf_counter()
        scenarios = convert_source(source, options)
        entry = stats.setdefault(source.format, [0, 0, 0.0, 0])
        entry[0] += len(scenarios)
        entry[1] += sum(s.agents.num for s in scenarios)
        entry[2] += time.perf_counter() - t0
        entry[3] += 1
        converted.extend((str(source.path), s) for s in scenarios)
    seen: dict[str, str] = {}  # scenario id -> the source it came from
    duplicates = []
    for source, scenario in converted:
        if scenario.id in seen:
            duplicates.append((scenario.id, source, seen[scenario.id]))
            continue
        seen[scenario.id] = source
        save(scenario, args.out / scenario.id)
    for fmt, (count, agents, seconds, files) in sorted(stats.items()):
        print(f"{fmt}: {files} sources -> {count} scenarios, {agents} agents, "
              f"{1e3 * seconds / max(count, 1):.0f} ms per scenario")
    print(f"{len(seen)} scenarios -> {args.out}  ({len(duplicates)} duplicate ids kept once; {len(skipped)} other "
          "files skipped)")
    for scenario_id, source, first in duplicates:
        print(f"  duplicate id {scenario_id}: {source} (kept the one from {first})")
    for path in skipped:
        print(f"  skipped (not a known format): {path}")
    return 0


def _add_run(sub) -> None:
    from cosim.planning import PLANNERS

    p = sub.add_parser("run", help="run scenarios closed-loop in SUMO",
                       description="Run scenarios closed-loop in SUMO and write DIR/<scenario_id>/result.json, "
                                   "the history and the SUMO bundle beside it, and DIR/summary.json.")
    p.add_argument("scenarios", nargs="+", metavar="SCENARIO",
                   help="a scenario folder, or a folder searched recursively for scenarios")
    p.add_argument("--planner", default="log-replay", help=f"ego planner (available: {', '.join(PLANNERS)})")
    p.add_argument("--agents", default="log", choices=("log", "idm"),
                   help="log: non-reactive replay; idm: SUMO's IDM along each agent's logged route")
    p.add_argument("--params", default="default",
                   help="IDM parameter source: default | truth | file:PARAMS.json (from cosim fit) | "
                        "v0=..,s0=..,T=..,a=..,b=.. (default: default)")
    p.add_argument("--world", default="", metavar="SOURCE",
                   help="adaptive-driver's world model: constant-velocity (PDM-Closed exactly, with --lane-change "
                        "off) | default (nuPlan's reactive-agent parameters; the default) | city-oracle | log-oracle "
                        "(need --fits) | truth (synthetic logs) | city-net | log-net | agent-net | ensemble (need "
                        "--model)")
    p.add_argument("--fits", default="", metavar="FITS.json",
                   help="city-oracle: a cosim fit --level city file; log-oracle: a --level log file")
    p.add_argument("--clusters", default="", metavar="CLUSTERS.json",
                   help="log-oracle: use the centroid of the log's cluster (cosim cluster) instead of its own fit")
    p.add_argument("--model", default="", metavar="MODEL",
                   help="the *-net and ensemble worlds: a BehaviorNet MODEL_DIR or shipped:city|log|agent")
    p.add_argument("--ensemble", default="weighted", choices=("weighted", "worst"),
                   help="ensemble: choose by the probability-weighted score over the top-3 clusters, or the worst")
    p.add_argument("--unroll", default="coupled", choices=("coupled", "fixed"),
                   help="adaptive-driver: the ego's unrolling and the world's reaction advance together (coupled), "
                        "or the world reacts to PDM's constant-velocity unrolling (fixed)")
    p.add_argument("--lane-change", default="", choices=("on", "off"),
                   help="proposals along the neighbouring route lanes (default: on for adaptive-driver, off for "
                        "pdm-closed, as tuplan_garage's)")
    p.add_argument("--seed", type=int, default=0, help="SUMO random seed (default 0)")
    p.add_argument("--workers", type=int, default=1, help="processes, one libsumo simulation each (default 1)")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--corrected-metrics", action="store_true",
                   help="score with nuPlan's quirks fixed (default: reproduce nuPlan exactly, for parity)")
    p.add_argument("--fcd", action="store_true",
                   help="also write floating-car data (fcd.xml, SUMO's format) and a sumo-gui replay config")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_evaluate(sub) -> None:
    p = sub.add_parser("evaluate", help="the closed-loop score table of a run folder",
                       description="nuPlan-style table of a run folder: CLS (NR-CLS for --agents log runs, R-CLS "
                                   "for --agents idm) and every metric, x100, with the number of scenarios per row.")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a folder written by cosim run")
    p.add_argument("--by", choices=("city", "type"), default=None, help="one row per city or scenario type")
    p.add_argument("--format", choices=("md", "csv", "json"), default="md", help="output format (default md)")


def _add_fit(sub) -> None:
    from cosim.behavior import DEFAULT_WINDOW_S

    p = sub.add_parser("fit", help="fit IDM parameters to logs (the paper's Eq. 1)",
                       description="Fit IDM parameters (v0, s0, T, a, b) minimising the squared position error of "
                                   "IDM rollouts along the logged paths, per agent, per log or per city, and write "
                                   "PARAMS.json (usable as --params file:PARAMS.json).")
    p.add_argument("scenarios", nargs="+", metavar="SCENARIO", help="scenario folders, or folders holding many")
    p.add_argument("--level", choices=("agent", "log", "city"), required=True, help="what shares one parameter set")
    p.add_argument("--out", type=Path, required=True, help="the PARAMS.json to write")
    p.add_argument("--report", type=Path, default=None, metavar="DIR",
                   help="also write city statistics: min-gap distributions (Fig. 1), the per-city table (Table I), "
                        "a t-SNE of per-log parameters (log/agent fits), as DIR/report.md + PNGs; on driver-style "
                        "logs also min gaps per true style and (log fits) how often the prototype nearest the fit "
                        "in parameters, and the one of least Eq. 1 cost, is the true style (style_recovery.json)")
    p.add_argument("--report-k", type=int, default=16, metavar="K",
                   help="clusters in the report's t-SNE (default 16, as cosim cluster): the ones cosim cluster --k K "
                        "makes of the same fit")
    p.add_argument("--window-s", type=float, default=DEFAULT_WINDOW_S,
                   help=f"restart rollouts from the logged states every so many seconds (default {DEFAULT_WINDOW_S:g}; "
                        "0: one rollout over the whole log)")
    p.add_argument("--workers", type=int, default=1,
                   help="processes fitting logs or cities side by side (default 1; the result does not depend on it)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _cmd_fit(args) -> int:
    import json

    from cosim.behavior.fit import fit, following_datas
    from cosim.fileio import atomic_write_text
    from cosim.scenario import find_scenarios, load

    if args.window_s < 0:
        raise CosimError(f"--window-s must not be negative, got {args.window_s}")
    if args.report_k < 1:
        raise CosimError(f"--report-k must be at least 1, got {args.report_k}")
    if args.workers < 1:
        raise CosimError(f"--workers must be at least 1, got {args.workers}")
    scenarios = [load(f) for f in find_scenarios(args.scenarios)]
    datas = following_datas(scenarios, progress=not args.quiet)
    doc = fit(scenarios, args.level, progress=not args.quiet, window_s=args.window_s, datas=datas,
              workers=args.workers)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(doc, indent=1))
    if args.report is not None:
        from cosim.viz.fit_report import write_fit_report

        print(f"report -> {write_fit_report(doc, scenarios, datas, args.report, k=args.report_k)}")
    print(f"{len(doc['params'])} {args.level} entries of {len(scenarios)} scenarios -> {args.out} "
          f"({doc['left_out_agents']} agents left out: stationary or never following)")
    if doc["unfitted"] or doc["unreliable"]:
        print(f"{doc['unfitted']} entries without a fit (no identifiable agent; --params file: uses nuPlan's "
              f"defaults for them), {doc['unreliable']} unreliable ({doc['reliable_rule']})")
    return 0


def _add_cluster(sub) -> None:
    p = sub.add_parser("cluster", help="k-means++ clusters of per-log IDM parameters",
                       description="Cluster the per-log parameters of a --level log fit (standardised, k-means++ "
                                   "with restarts) and write the centroids in physical units and a label per log.")
    p.add_argument("params", type=Path, metavar="PARAMS.json", help="a cosim fit --level log result")
    p.add_argument("--k", type=int, default=16, help="number of clusters (default 16, as the paper)")
    p.add_argument("--restarts", type=int, default=10, help="k-means++ restarts (default 10)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--assign", choices=("nearest", "least-cost"), default="nearest",
                   help="a log's cluster: the centroid nearest its fit (default, the paper's k-means), or the one of "
                        "least Eq. 1 cost on the log's motion (with the fit's window; needs --scenarios): the one its "
                        "driving picks, where the fit barely pins some parameters down")
    p.add_argument("--scenarios", nargs="+", type=Path, default=None, metavar="SCENARIO",
                   help="--assign least-cost: the fitted scenarios (folders, or folders holding many)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", type=Path, required=True, help="the CLUSTERS.json to write")


def _cmd_cluster(args) -> int:
    import json

    import numpy as np

    from cosim.behavior.cluster import cluster_fit_file
    from cosim.fileio import atomic_write_text

    try:
        doc = json.loads(args.params.read_text())
    except FileNotFoundError:
        raise CosimError("no such file", args.params) from None
    except (OSError, json.JSONDecodeError) as err:
        raise CosimError(f"not a cosim fit file: {err}", args.params) from None
    if not isinstance(doc, dict) or "params" not in doc:
        raise CosimError("not a cosim fit file (no params)", args.params)
    if args.assign == "least-cost" and not args.scenarios:
        raise CosimError("--assign least-cost needs --scenarios (the fitted logs' scenario folders)")
    result = cluster_fit_file(doc, args.k, args.restarts, args.seed)
    if args.assign == "least-cost":
        from cosim.behavior.cluster import assign_least_cost
        from cosim.behavior.fit import following_datas
        from cosim.scenario import find_scenarios, load

        wanted = set(result["labels"])
        scenarios = [s for s in (load(f) for f in find_scenarios(args.scenarios)) if s.id in wanted]
        datas = dict(zip((s.id for s in scenarios), following_datas(scenarios, progress=not args.quiet),
                         strict=True))
        result = assign_least_cost(result, datas, float(doc.get("window_s", 0.0)))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(result, indent=1))
    sizes = np.bincount(list(result["labels"].values()), minlength=args.k)
    print(f"{len(result['labels'])} logs in {args.k} clusters (sizes {sizes.tolist()}, {args.assign} assignment) "
          f"-> {args.out}")
    return 0


def _add_demo(sub) -> None:
    p = sub.add_parser("demo", help="the main job: the shipped synthetic cities and a slice of the paper's "
                                    "experiments in five stages, about 2 min",
                       description="Run the shipped synthetic cities in five stages, printing each table as its stage "
                                   "ends: (1) the log-replay ego under log agents and IDM agents with true and default "
                                   "parameters; (2) log replay, nuPlan's IDM planner and PDM-Closed in NR-CLS and "
                                   "R-CLS; (3) the city-level IDM fit beside the true parameters; (4) the example "
                                   "sweep and its report; (5) a slice of cosim experiment on the driver-style world "
                                   "(PDM-Closed vs AdaptiveDriver, paired comparisons and verdicts). Everything stays "
                                   "in --out, and a rerun reuses what is finished. By default a representative "
                                   "subset; --full runs every log in stages 1-4.")
    p.add_argument("--out", type=Path, default=Path("cosim-demo"), help="where everything goes (default ./cosim-demo)")
    p.add_argument("--full", action="store_true", help="every shipped log in every stage (about twice as long)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), help="processes (default 2)")
    p.add_argument("--scenarios", type=Path, default=None, help="scenario folder (default: the shipped set)")


def _cmd_run(args) -> int:
    if args.workers < 1:  # before anything heavy loads
        raise CosimError(f"--workers must be at least 1, got {args.workers}")
    from cosim.core.run import RunConfig
    from cosim.env import prepare_network
    from cosim.experiment.runner import check_config, run_many
    from cosim.scenario import find_scenarios, load

    world = args.world or ("default" if args.planner == "adaptive-driver" else "")
    config = RunConfig(planner=args.planner, agents=args.agents, params=args.params, seed=args.seed,
                       corrected_metrics=args.corrected_metrics, world=world, fits=args.fits,
                       clusters=args.clusters, model=args.model, ensemble=args.ensemble, unroll=args.unroll,
                       lane_change=args.lane_change)
    check_config(config)
    folders = find_scenarios(args.scenarios)
    ids = {}
    for folder in folders:  # load, validate and convert everything before writing anything
        scenario = load(folder)
        if scenario.id in ids:
            raise CosimError(f"scenario id {scenario.id!r} also in {ids[scenario.id]}", folder)
        ids[scenario.id] = folder
        prepare_network(scenario)
    _, summary = run_many(folders, config, args.out, workers=args.workers, progress=not args.quiet, fcd=args.fcd)
    overall = summary["overall"]
    kind = "NR-CLS" if args.agents == "log" else "R-CLS"
    print(f"{overall['n']} scenarios -> {args.out}  {kind} {overall['cls']}  ADE {overall['ade_m']} m  "
          f"FDE {overall['fde_m']} m  collisions {overall['collisions']}  teleports {overall['teleports']}")
    return 0


def _cmd_evaluate(args) -> int:
    from cosim.core.run import load_run_folder
    from cosim.metrics import evaluate, format_table, score_kind

    results, problems = load_run_folder(args.run_dir)
    if not results:
        raise CosimError("no results found (no */result.json)", args.run_dir)
    for problem in problems:
        warn(problem, args.run_dir)
    kind = score_kind(results)
    if kind == "CLS":
        log = sum(r.config.agents == "log" for r in results)
        warn(f"mixes {log} runs with log agents (NR-CLS) and {len(results) - log} with IDM agents (R-CLS): the CLS "
             "column averages both", args.run_dir)
    print(format_table(evaluate(results, args.by), args.format, args.by, kind))
    return 0


def _cmd_demo(args) -> int:
    if args.workers < 1:
        raise CosimError(f"--workers must be at least 1, got {args.workers}")
    from cosim.demo import main as demo
    from cosim.scenario import find_scenarios

    return demo(find_scenarios([args.scenarios or _shipped_scenarios()]), args.out, args.workers, args.full)


def _print_warnings() -> None:
    """CosimWarnings as one line each on stderr (every one, not once per place as Python's default)."""
    import warnings

    from cosim.errors import CosimWarning

    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, CosimWarning):
            print(f"cosim: warning: {message}", file=sys.stderr)
        else:
            shown(message, category, filename, lineno, file, line)

    warnings.showwarning = show
    warnings.simplefilter("always", CosimWarning)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cosim", description="SUMO-backed co-simulation testbed for closed-loop "
                                                               "motion planning with adaptive world models.")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_convert(sub)
    _add_run(sub)
    _add_evaluate(sub)
    _add_fit(sub)
    _add_cluster(sub)
    _add_demo(sub)
    from cosim.learning import commands as learning_commands
    from cosim.paper import commands as experiment_commands
    from cosim.sweep import commands as sweep_commands
    from cosim.viz import commands as viz_commands

    extra = {**learning_commands.add_parsers(sub), **sweep_commands.add_parsers(sub), **viz_commands.add_parsers(sub),
             **experiment_commands.add_parsers(sub)}
    args = parser.parse_args(argv)
    _print_warnings()
    try:
        commands = {"convert": _cmd_convert, "run": _cmd_run, "evaluate": _cmd_evaluate, "fit": _cmd_fit,
                    "cluster": _cmd_cluster, "demo": _cmd_demo, **extra}
        return commands[args.command](args)
    except CosimError as err:
        print(f"cosim: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cosim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
