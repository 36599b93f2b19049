"""``cosim demo``: the main job on the shipped synthetic cities, in five stages, each table printed as it finishes.

1. background traffic: the log-replay ego under log agents, IDM agents with the true parameters and with nuPlan's
   defaults (validity, realism, CLS per city);
2. planners: log replay, nuPlan's IDM planner and PDM-Closed, NR-CLS and R-CLS;
3. the city-level IDM fit (Eq. 1) beside the true city parameters, and the shipped City-BehaviorNet's prediction of
   every log's city from 2 s of its traffic (``cosim predict shipped:city``) beside the truth;
4. the example sweep (s0 and T of the true parameters scaled) and its report;
5. a slice of ``cosim experiment`` on the driver-style world: PDM-Closed, PDM-Closed with lane changes and
   AdaptiveDriver with the shipped Log-BehaviorNet and with the true parameters on one interactive log per city,
   with the paired comparisons and the verdicts the full experiment computes (``experiment.toml``, rerunnable);
then the results board over all of it (``cosim board``: open ``board/index.html`` in a browser).

Everything lands in the output folder and stays there; a rerun reuses every finished run, fit and sweep job. The
default is a representative subset (the first log of every city and layout; the planners on two layouts per city,
the sweep on the intersection); ``full`` runs every log in stages 1-3.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from cosim.fileio import atomic_write_text

AGENT_SETUPS = (("log", "default"), ("idm", "truth"), ("idm", "default"))
PLANNERS = ("log-replay", "idm", "pdm-closed")
#: The default subset: the first log of every city and layout; the planners and the sweep on these layouts of it.
SUBSET_SUFFIX = "-00"
SUBSET_LAYOUTS = ("straight3", "intersection")


def _say(text: str = "") -> None:
    print(text, flush=True)


def run_demo(folders: list[Path], out: Path, workers: int, full: bool = False) -> list[Path]:
    """Run the five stages on ``folders`` into ``out``; the paths written, for the closing list."""
    from cosim.core.run import RunConfig
    from cosim.experiment.runner import run_batches
    from cosim.experiment.tables import demo_table, planner_table

    logs = folders if full else [f for f in folders if f.name.endswith(SUBSET_SUFFIX)]
    planner_logs = logs if full else [f for f in logs if f.name.split("-")[-2] in SUBSET_LAYOUTS]
    scope = "every shipped log" if full else "the first log of every city and layout (--full: every log)"
    _say(f"stage 1/5: background traffic, {len(logs)} logs ({scope}) x {len(AGENT_SETUPS)} agent set-ups")
    batches = [(logs, RunConfig(agents=a, params=p), out / f"{a}-{p}") for a, p in AGENT_SETUPS]
    done = run_batches(batches, workers=workers, desc="stage 1/5", reuse=True)
    _say(demo_table({setup: summary for setup, (_, summary) in zip(AGENT_SETUPS, done, strict=True)}))

    _say(f"\nstage 2/5: planners on {len(planner_logs)} logs (NR-CLS: log agents; R-CLS: IDM agents with the true "
         "parameters)")
    keys = [(pl, a, p) for pl in PLANNERS[::-1] for a, p in (("log", "default"), ("idm", "truth"))]
    batches = [(planner_logs, RunConfig(planner=pl, agents=a, params=p), out / f"{pl}-{a}-{p}") for pl, a, p in keys]
    done = run_batches(batches, workers=workers, desc="stage 2/5", reuse=True)
    summaries = {(pl, a): summary for (pl, a, _), (_, summary) in zip(keys, done, strict=True)}
    _say(planner_table({(pl, a): summaries[(pl, a)] for pl in PLANNERS for a in ("log", "idm")}))

    _say(f"\nstage 3/5: city-level IDM fit of {len(folders)} logs")
    fit_path = _fit(folders, out / "city_fit.json", workers)
    predictions = _predict_cities(folders, out / "city_predictions.json")

    _say("\nstage 4/5: the example sweep")
    report = _sweep(out, workers)

    _say("\nstage 5/5: a slice of the paper's experiments (cosim experiment) on the driver-style world")
    results = _experiment_slice(out, workers)

    from cosim.viz.board import write_board

    board = write_board([out, out / "sweep.sqlite"], out / "board", progress=sys.stdout.isatty())
    return [out, fit_path, predictions, out / "sweep.sqlite", report, results, board]


def _fit(folders: list[Path], path: Path, workers: int) -> Path:
    """The city-level fit (Eq. 1) beside the true city parameters, where the logs have them; kept in ``path``."""
    from cosim.behavior.fit import RECOVERY_TOLERANCE, fit, recovered
    from cosim.core.params import PARAM_NAMES
    from cosim.scenario import load

    scenarios = [load(f) for f in folders]
    if path.is_file():
        doc = json.loads(path.read_text())
    else:
        doc = fit(scenarios, "city", workers=workers)
        atomic_write_text(path, json.dumps(doc, indent=1))
    truth = {s.city: s.metadata.get("truth", {}).get("city") for s in scenarios}
    _say("fitted / true (* outside the tolerance)\n")
    _say("| city | " + " | ".join(PARAM_NAMES) + " | RMSE m | agents | reliable |")
    _say("|---" * (len(PARAM_NAMES) + 4) + "|")
    within = []
    for city, p in sorted(doc["params"].items()):
        if not p["fitted"]:
            _say(f"| {city} | " + " | ".join("-" for _ in PARAM_NAMES) + " | no fit | 0 | no |")
            continue
        t = truth.get(city) or {}
        ok = recovered(p, t) if t else {}
        within += [all(ok.values())] if t else []
        cells = [f"{p[k]:.2f} / {t[k]:.2f}{'' if ok[k] else ' *'}" if t else f"{p[k]:.2f}" for k in PARAM_NAMES]
        reliable = "yes" if p["reliable"] else "no" + (f" (at the grid's edge: {', '.join(p['at_bound'])})"
                                                       if p["at_bound"] else "")
        _say(f"| {city} | " + " | ".join(cells) + f" | {p['error']:.2f} | {p['n_agents']} | {reliable} |")
    if within:
        units = {"s0": " m", "T": " s"}
        bounds = ", ".join(f"{k} +-{v * 100:g} %" if kind == "relative" else f"{k} +-{v:g}{units[k]}"
                           for k, (kind, v) in RECOVERY_TOLERANCE.items())
        _say(f"\n{sum(within)} of {len(within)} cities recovered within {bounds}; {doc['reliable_rule']}")
    return path


def _predict_cities(folders: list[Path], path: Path) -> Path:
    """The shipped city head on every log (trained on synthetic cities of another seed: these logs are unseen):
    per true city, the logs whose mean prediction over their anchors names each city; kept in ``path``."""
    from cosim.learning.evaluate import city_report
    from cosim.learning.predict import predict

    if path.is_file():
        doc = json.loads(path.read_text())
    else:
        doc = predict("shipped:city", folders, progress=sys.stdout.isatty())
        atomic_write_text(path, json.dumps(doc, indent=1))
    names = list(doc["labels"]["cities"])
    report = city_report(doc, {})
    rows = report["confusion"]
    right = sum(r.get(c, 0) for c, r in rows.items())
    _say(f"\nCity-BehaviorNet (shipped:city) on the same {report['logs']} logs: {right} of {report['logs']} logs "
         f"named right from their mean prediction, {report['anchor_accuracy']:.0%} of {report['anchors']} single "
         "2-s anchors\n")
    _say("| true city | " + " | ".join(f"predicted {n}" for n in names) + " |")
    _say("|---" * (len(names) + 1) + "|")
    for city, row in sorted(rows.items()):
        _say(f"| {city} | " + " | ".join(str(row[n]) for n in names) + " |")
    return path


def _sweep(out: Path, workers: int) -> Path:
    """``cosim sweep --example`` (s0 and T of the true IDM parameters scaled, on the intersection logs), reported
    into ``out/report``."""
    from cosim.sweep.config import example_text, load_config
    from cosim.sweep.execute import run_sweep
    from cosim.viz.sweep_report import write_report

    text = example_text()
    config_path = out / "sweep.toml"
    atomic_write_text(config_path, text)
    counts = run_sweep(load_config(config_path), out / "sweep.sqlite", workers=workers)
    report = write_report(out / "sweep.sqlite", out / "report")
    lines = report.read_text().splitlines()
    start = lines.index("## Per city")
    _say(f"{counts['jobs']} jobs ({counts['skipped']} reused), score x 100 per city:\n")
    table = lines[start + 2:]
    _say("\n".join(table[:table.index("")] if "" in table else table))
    return report


#: The slice's set-ups: the paper's baseline, the same proposals with lane changes, the learned and the true world.
SLICE_SETUPS = ("pdm-closed", "pdm-closed-lc", "log-net", "truth")


def _experiment_slice(out: Path, workers: int) -> Path:
    """One interactive driver-style log per city (city i takes the i-th interactive layout, so the slice covers six
    layouts), R-CLS of SLICE_SETUPS, through ``cosim experiment`` with a config written beside the results."""
    from cosim.paper.pipeline import run_experiment
    from cosim.paper.plan import load_plan
    from cosim.scenario import find_scenarios, load

    styles = Path(_shipped()).parent / "synthetic-styles"
    folders = find_scenarios([styles])
    cities = sorted({f.parent.name for f in folders})
    layouts = sorted({load(f).metadata["layout"] for f in folders if load(f).metadata.get("interactive")})
    chosen = [styles / city / f"{city}-{layouts[i % len(layouts)]}-00" for i, city in enumerate(cities)]
    config = out / "experiment.toml"
    atomic_write_text(config, "\n".join([
        "# the demo's slice of the paper's experiments: cosim experiment --example paper has the whole of them",
        'name = "demo slice"', "[data]", f"scenarios = {json.dumps([str(c) for c in chosen])}",
        "split = [0.0, 0.0, 1.0]", "[clusters]", "k = 2", "k_sweep = []", "[behaviornet]", "train = false",
        "[closed_loop]", f"setups = {json.dumps(list(SLICE_SETUPS))}", 'modes = ["R"]', ""]))
    path = run_experiment(load_plan(config), out / "experiment", workers, progress=sys.stdout.isatty())
    text = path.read_text()
    _say(text[text.index("## Verdicts"):text.index("## Table I:")].rstrip())
    table = text[text.index("## Table II"):text.index("## Table III")]
    _say("\n" + table.rstrip())
    return path


def _shipped() -> str:
    return str(Path(__file__).resolve().parents[1] / "scenarios" / "synthetic-cities")


def main(folders: list[Path], out: Path, workers: int, full: bool) -> int:
    import time

    t0 = time.perf_counter()
    paths = run_demo(folders, out, workers, full)
    _say(f"\ndone in {time.perf_counter() - t0:.0f} s; written (and reused by a rerun):")
    descriptions = ("runs: one folder per set-up, <scenario>/result.json and history.npz each "
                    "(cosim evaluate DIR/<set-up>, cosim render DIR/<set-up>/<scenario>)",
                    "the city-level fit (--params file:...)",
                    "City-BehaviorNet's predictions (PRED.json: every anchor's city probabilities)",
                    "the sweep's results (cosim export, cosim report)",
                    "the sweep's report (Markdown + PNGs)",
                    "the experiment slice's results (tables, paired comparisons, verdicts, figures; "
                    "cosim experiment DIR/experiment.toml --out DIR/experiment reruns it)",
                    "the results board: every table sortable, a replay per scenario (open it in a browser)")
    for path, what in zip(paths, descriptions, strict=True):
        _say(f"  {path}  {what}")
    sys.stdout.flush()
    return 0
