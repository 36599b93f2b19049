"""The results board (``cosim board``): a static site over run folders and sweep databases, opened from disk.

What nuPlan users know as nuBoard, without a server: ``SITE/index.html`` holds the runs' CLS tables (overall, per
city, per scenario type) and every scenario result, sortable and filterable; ``SITE/scenarios/<id>.html`` has one
scenario's metrics and validity flags in every run that drove it, a replay of each run drawn on a canvas (lanes,
agents, the ego, its plan and the proposals it weighed, a time slider, a legend and a scale bar) and, with
``gifs=True``, the ``cosim render`` GIF; ``SITE/compare.html?a=RUN&b=RUN`` sets two runs side by side on the
scenarios they share (per-scenario score differences, replays next to each other).

Everything the pages show is in ``data.js`` and ``replays/<run>/<scenario>.js`` (script files, since a page opened
from ``file://`` may not fetch JSON), so the site works offline and can be copied anywhere. Sweep rows keep no
history, so their scenarios have metrics but no replay. The site is built beside ``SITE`` and swapped in whole.
"""

from __future__ import annotations

import html
import json
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.core.run import RunResult, load_run_folder
from cosim.errors import CosimError
from cosim.fileio import atomic_folder, content_hash
from cosim.metrics import evaluate, score_kind
from cosim.metrics.closed_loop import METRIC_NAMES

ASSETS = Path(__file__).with_name("board_assets")
PLAN_POINT_STRIDE = 4  # every 4th point of a plan (0.4 s apart) and of PDM's 41-point proposals (every 5th,
PROPOSAL_POINT_STRIDE = 5  # 0.5 s apart, both ends kept) at 0.1 m: the shapes stay, a replay file stays small
VALIDITY_FLAGS = ("collisions", "teleports", "insertion_failures", "emergency_brakes")


@dataclass(frozen=True)
class BoardRun:
    """One run on the board: a ``cosim run`` folder, or one configuration of a sweep database.

    key: the run's short id in URLs (``r0``, ``r1``, ...); name: what tables show; source: the folder or database;
    config: planner, agents, params, overrides; results: one per scenario; folders: scenario id -> the run's
    scenario folder (history.npz) where one exists; problems: what says the run is incomplete.
    """

    key: str
    name: str
    source: str
    config: dict
    results: tuple[RunResult, ...]
    folders: dict[str, Path]
    problems: tuple[str, ...]


def _run_folders(path: Path) -> list[Path]:
    """``path`` itself when it holds ``*/result.json``, else every folder below it that does (a demo's folder)."""
    if any(path.glob("*/result.json")):
        return [path]
    return sorted({p.parent.parent for p in path.rglob("*/result.json")})


def _overrides_text(config: dict) -> str:
    """``s0=2 T=1.5 (scale)``: a sweep's values on top of the parameter source, or nothing."""
    overrides = " ".join(f"{k}={v:g}" for k, v in config.get("overrides", ()))
    return f"{overrides} ({config.get('override_mode', 'absolute')})" if overrides else ""


def _config_name(config: dict) -> str:
    return f"{config['planner']} / {config['agents']}:{config['params']} {_overrides_text(config)}".rstrip()


def _from_sweep(path: Path) -> list[tuple[str, dict, list[RunResult], list[str]]]:
    from cosim.sweep.store import read_rows

    groups: dict[str, tuple[dict, list[RunResult]]] = {}
    failed: dict[str, int] = {}
    for row in read_rows(path):
        config = json.loads(row["config"])
        config.pop("scenario", None)
        key = json.dumps(config, sort_keys=True)
        if row["status"] != "done":
            failed[key] = failed.get(key, 0) + 1
            continue
        metrics = {name: row[name] for name in METRIC_NAMES}
        result = RunResult.from_dict({
            "scenario_id": row["scenario_id"], "dataset": "", "city": row["city"],
            "scenario_type": row["scenario_type"], "config": config, "validity": json.loads(row["validity"] or "{}"),
            "timing": json.loads(row["timing"] or "{}"), "realism": json.loads(row["realism"] or "{}"),
            "metrics": {**metrics, "score": row["score"]}, "metric_details": {}}, path)
        groups.setdefault(key, (config, []))[1].append(result)
    runs = []
    for key, (config, results) in groups.items():
        problems = [f"{failed[key]} jobs of this configuration are not done"] if key in failed else []
        runs.append((f"{path.name}: {_config_name(config)}", config, results, problems))
    return runs


def collect_runs(sources: list[Path]) -> list[BoardRun]:
    """The runs named on the command line: run folders (or folders holding many) and ``.sqlite`` sweep stores."""
    found = []
    for source in sources:
        source = Path(source)
        if source.is_file() and source.suffix in (".sqlite", ".db"):
            found += [(name, str(source), config, results, {}, problems)
                      for name, config, results, problems in _from_sweep(source)]
        elif source.is_dir():
            folders = _run_folders(source)
            if not folders:
                raise CosimError("no run results here (no */result.json below it)", source)
            for folder in folders:
                results, problems = load_run_folder(folder)
                name = str(folder.relative_to(source.parent)) if folder != source else source.name
                found.append((name, str(folder), results[0].config.to_dict(), results,
                              {r.scenario_id: folder / r.scenario_id for r in results
                               if (folder / r.scenario_id / "history.npz").is_file()}, problems))
        elif source.exists():
            raise CosimError("neither a run folder nor a results database (.sqlite)", source)
        else:
            raise CosimError("no such run folder or results database", source)
    return [BoardRun(f"r{i}", name, src, config, tuple(results), folders, tuple(problems))
            for i, (name, src, config, results, folders, problems) in enumerate(found)]


def _slug(scenario_id: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "_", scenario_id)


def _rounded(a: np.ndarray, digits: int = 2) -> list:
    """Nested lists of ``a`` rounded in float64 (float32 values would print every binary digit)."""
    return np.round(np.asarray(a, dtype=np.float64), digits).tolist()


def _replay(folder: Path) -> dict:
    """What the canvas replay draws for one scenario folder of a run, rounded to centimetres."""
    from cosim.viz.render import _inputs

    _, history, lanes, sizes, ego_size = _inputs(folder)
    agents = []
    for k in range(len(history.agent_ids)):
        steps = np.flatnonzero(history.agent_present[k])
        if len(steps):
            first, last = int(steps[0]), int(steps[-1])
            states = history.agent_states[k, first:last + 1, :3].copy()
            states[~history.agent_present[k, first:last + 1]] = np.nan
            agents.append({"id": history.agent_ids[k], "size": _rounded(sizes[k]), "first": first,
                           "states": _rounded(states)})
    doc = {"dt": history.dt, "ego": _rounded(history.ego), "ego_size": list(ego_size),
           "lanes": [{"w": round(float(w), 2), "xy": _rounded(c[:, :2])} for c, w in lanes], "agents": agents}
    if len(history.plans):
        doc["plans"] = [_rounded(p[np.isfinite(p[:, 0]), :2][::PLAN_POINT_STRIDE], 1) for p in history.plans]
    if history.proposals is not None:
        doc["proposals"] = [[_rounded(c[np.isfinite(c[:, 0])][::PROPOSAL_POINT_STRIDE], 1) for c in step
                             if np.isfinite(c[:, 0]).any()] for step in history.proposals]
    return json.loads(json.dumps(doc).replace("NaN", "null"))


def _script(variable: str, key: str | None, doc) -> str:
    payload = json.dumps(doc, separators=(",", ":"))
    return (f"window.{variable} = {payload};\n" if key is None else
            f"(window.{variable} = window.{variable} || {{}})[{json.dumps(key)}] = {payload};\n")


def _result_row(run: BoardRun, r: RunResult, gif: str | None) -> dict:
    flags = [f"{r.validity[k]} {k.replace('_', ' ')}" for k in VALIDITY_FLAGS if r.validity.get(k)]
    return {"run": run.key, "id": r.scenario_id, "page": f"scenarios/{_slug(r.scenario_id)}.html", "city": r.city,
            "type": r.scenario_type, "score": round(100 * r.score, 2),
            "metrics": {name: round(100 * float(r.metrics[name]), 2) for name in METRIC_NAMES},
            "validity": {k: v for k, v in r.validity.items() if isinstance(v, int | float | str | bool)},
            "flags": ", ".join(flags), "warnings": list(r.warnings), "replay": r.scenario_id in run.folders,
            "gif": gif, "planner_ms": r.timing.get("planner_ms_median")}


def _run_row(run: BoardRun) -> dict:
    doc = evaluate(list(run.results), "city")
    types = evaluate(list(run.results), "type")
    return {"key": run.key, "name": run.name, "source": run.source, "planner": run.config["planner"],
            "agents": run.config["agents"], "params": run.config["params"],
            "overrides": _overrides_text(run.config), "kind": score_kind(list(run.results)), **doc["overall"],
            "cities": {c: b["score"] for c, b in doc["groups"].items()},
            "types": {t: b["score"] for t, b in types["groups"].items()}, "problems": list(run.problems)}


def _page(title: str, body: str, depth: int = 0, scripts: tuple[str, ...] = ()) -> str:
    up = "../" * depth
    tags = "".join(f'<script src="{html.escape(s)}"></script>\n' for s in (f"{up}data.js", *scripts,
                                                                          f"{up}board.js"))
    return (f'<!doctype html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>\n'
            f'<link rel="stylesheet" href="{up}board.css"></head>\n<body>\n<nav><a href="{up}index.html">cosim board'
            f'</a> <a href="{up}compare.html">compare</a></nav>\n<main>\n{body}\n</main>\n{tags}</body></html>\n')


def _render_gifs(jobs: list[tuple[Path, Path]], workers: int, progress: bool) -> None:
    from concurrent.futures import ProcessPoolExecutor

    from tqdm import tqdm

    from cosim.viz.render import render_run

    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(render_run, folder, out, plans=True, frame="fixed", stride=2) for folder, out in jobs]
        for future in tqdm(futures, desc="board gifs", unit="gif", disable=not progress, leave=False):
            future.result()


def write_board(sources: list[Path], out: Path, gifs: bool = False, workers: int = 1, progress: bool = True
                ) -> Path:
    """Build the site of ``sources`` in ``out`` (replacing an older one whole; its GIFs are reused where the run
    they show is unchanged) and return ``out / "index.html"``."""
    from tqdm import tqdm

    runs = collect_runs(sources)
    if not any(run.results for run in runs):
        raise CosimError("no finished results to show in " + ", ".join(str(s) for s in sources))
    out = Path(out)
    old_manifest = {}
    if (out / "gifs" / "manifest.json").is_file():
        try:
            old_manifest = json.loads((out / "gifs" / "manifest.json").read_text())
        except (OSError, json.JSONDecodeError):
            old_manifest = {}
    with atomic_folder(out) as site:
        for name in ("board.js", "board.css"):
            shutil.copyfile(ASSETS / name, site / name)
        gif_of: dict[tuple[str, str], str] = {}
        manifest: dict[str, str] = {}  # GIF path -> content hash of the run folder it shows
        todo = []
        jobs = [(run, sid, folder) for run in runs for sid, folder in run.folders.items()]
        for run, scenario_id, folder in tqdm(jobs, desc="board replays", unit="scn", disable=not progress,
                                             leave=False):
            (site / "replays" / run.key).mkdir(parents=True, exist_ok=True)
            (site / "replays" / run.key / f"{_slug(scenario_id)}.js").write_text(
                _script("BOARD_REPLAY", f"{run.key}/{scenario_id}", _replay(folder)))
            if gifs:
                rel = f"gifs/{run.key}/{_slug(scenario_id)}.gif"
                manifest[rel] = content_hash(folder / "history.npz") + content_hash(folder / "result.json")
                gif_of[run.key, scenario_id] = rel
                (site / rel).parent.mkdir(parents=True, exist_ok=True)
                if old_manifest.get(rel) == manifest[rel] and (out / rel).is_file():
                    shutil.copyfile(out / rel, site / rel)
                else:
                    todo.append((folder, site / rel))
        if todo:
            _render_gifs(todo, workers, progress)
        if manifest:
            (site / "gifs" / "manifest.json").write_text(json.dumps(manifest, indent=1))
        rows = [_result_row(run, r, gif_of.get((run.key, r.scenario_id))) for run in runs for r in run.results]
        data = {"metrics": list(METRIC_NAMES), "runs": [_run_row(run) for run in runs if run.results],
                "results": rows}
        (site / "data.js").write_text(_script("BOARD", None, data))
        (site / "index.html").write_text(_page("cosim board", _INDEX_BODY))
        (site / "compare.html").write_text(_page("cosim board: compare", _COMPARE_BODY))
        (site / "scenarios").mkdir()
        for scenario_id in sorted({r["id"] for r in rows}):
            replays = tuple(f"../replays/{run.key}/{_slug(scenario_id)}.js" for run in runs
                            if scenario_id in run.folders)
            body = (f'<h1>{html.escape(scenario_id)}</h1>\n<div id="scenario" data-id="{html.escape(scenario_id)}">'
                    "</div>")
            (site / "scenarios" / f"{_slug(scenario_id)}.html").write_text(
                _page(f"cosim board: {scenario_id}", body, depth=1, scripts=replays))
    return out / "index.html"


_INDEX_BODY = """<h1>cosim results board</h1>
<p class="note">Scores are nuPlan's closed-loop score on a 0-100 scale: NR-CLS where the run's agents replay the log,
R-CLS where SUMO's IDM drives them (a column says which). Click a column heading to sort; type in a box to filter.</p>
<h2>Runs</h2><div id="runs"></div>
<h2>Per city</h2><div id="cities"></div>
<h2>Per scenario type</h2><div id="types"></div>
<h2>Compare two runs</h2><div id="compare-form"></div>
<h2>Scenario results</h2><div id="results"></div>"""

_COMPARE_BODY = """<h1>Compare two runs</h1><div id="compare-form"></div><div id="compare"></div>"""
