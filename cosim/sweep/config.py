"""Sweep configuration (TOML) and its expansion into jobs.

A job is one closed-loop run: one scenario folder under one :class:`~cosim.core.RunConfig` (planner,
agent mode, parameter source, overrides, seed). Its hash, over the run configuration and the content of every input
file (the scenario's files, a fit file the parameter source reads, a model a world reads) and the scenario
folder's name, is its identity in the results store: a rerun finds what is already done, and a changed input is a
new job. No path enters the hash (a configuration value naming an input file or folder counts by that content), so
a store and the files it was made from can be copied or moved together, to another folder or machine, and still
find every finished job.
"""

from __future__ import annotations

import glob
import hashlib
import itertools
import json
import math
import sys
from dataclasses import asdict, dataclass
from functools import cached_property
from pathlib import Path

from cosim.agents.sources import OVERRIDE_MODES, parse_source
from cosim.core.params import LIMITS
from cosim.core.run import RunConfig, results_revision
from cosim.errors import CosimError
from cosim.experiment.runner import check_config
from cosim.fileio import content_hash
from cosim.scenario import find_scenarios

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

EXAMPLE = """\
# cosim sweep example: PDM-Closed and log replay against reactive IDM traffic whose gaps (s0) and headways (T) are
# scaled, on the first intersection log of every synthetic city (40 jobs, ~40 s on 2 cores).
#   cosim sweep --example > sweep.toml && cosim sweep sweep.toml --out results.sqlite
#   cosim report results.sqlite --out report

name = "s0-T-sensitivity"

# scenario folders, or folders searched for them; globs allowed; relative to this file (or give absolute paths)
scenarios = ["{shipped}/*/*-intersection-00"]

planners = ["log-replay", "pdm-closed"]   # log-replay | idm | idm-pdm | pdm-closed | adaptive-driver
# worlds = ["default", "truth"]           # adaptive-driver's world models (one job each; see cosim run --help),
# fits = "city.json"                      # with the files they read: fits (city-/log-oracle), clusters (log-oracle),
# model = "shipped:log"                   # model (the *-net worlds and ensemble); ensemble = "weighted" | "worst";
# unroll = "coupled"                      # unroll = "coupled" | "fixed"; lane_change = "on" | "off" (planner default)
agents = ["idm"]                          # log (non-reactive replay) | idm (SUMO's IDM); the grid applies to idm
params = ["truth"]                        # default | truth | file:PARAMS.json | v0=..,s0=..,T=..,a=..,b=..
seeds = [0]                               # SUMO seeds
timeout_s = 120                           # a job running longer is stopped and recorded as failed

[grid]
mode = "scale"            # "scale": multiply the source's values; "absolute": set them
s0 = [0.5, 2.0]
T = [0.5, 1.0]
"""


#: The run-configuration fields every job key has held since the first sweep store.
BASE_FIELDS = ("planner", "agents", "params", "seed", "corrected_metrics", "overrides", "override_mode")
#: The fields whose value may name an input file or folder (``file:PATH`` parameters, fits, clusters, a model).
FILE_FIELDS = ("params", "fits", "clusters", "model")


@dataclass(frozen=True)
class Job:
    scenario: str  # absolute path of the scenario folder
    config: RunConfig
    inputs: tuple[tuple[str, str], ...] = ()  # (path, content hash) of every input file, the scenario's first

    @cached_property
    def key(self) -> str:
        """Stable identity: :func:`job_key` of the scenario folder's name, the run configuration and the inputs."""
        return job_key(Path(self.scenario).name, asdict(self.config), self.inputs)


def job_key(folder_name: str, config: dict, inputs) -> str:
    """A hash of the scenario folder's name (two copies of a scenario under other names stay two jobs), a run
    configuration (RunConfig fields; those at their defaults left out, so that a field added later keeps the keys
    of the jobs that do not use it) and the inputs' content hashes, ``inputs`` being (resolved path, content hash)
    pairs, the scenario's first. A configuration value that names an input, or a folder holding inputs
    (``file:PATH``, a fits file, a model directory), enters as ``<input>``: its content is already in the hash, and
    the key stays the same wherever the files lie. The planner's results revision (``cosim.core.run``) enters where
    it is not 0: a change of cosim that moves a planner's results gives its jobs new keys, so they run again."""
    defaults = asdict(RunConfig())
    paths = [Path(path) for path, _ in inputs]
    kept = {}
    for name, value in config.items():
        if name in BASE_FIELDS or (name in defaults and value != defaults[name]):
            kept[name] = _without_input_path(value, paths) if name in FILE_FIELDS and value else value
    doc = {"scenario": folder_name, "config": kept, "inputs": [digest for _, digest in inputs]}
    revision = results_revision(str(config.get("planner", defaults["planner"])),
                                str(config.get("lane_change", defaults["lane_change"])))
    if revision:
        doc["revision"] = revision
    doc = json.dumps(doc, sort_keys=True)
    return hashlib.sha256(doc.encode()).hexdigest()[:20]


def _without_input_path(value: str, inputs: list[Path]) -> str:
    """``value``, or ``NAME:ARGUMENT``'s argument, as ``<input>`` where it is an input's path or a folder of one
    (a shipped checkpoint's name is kept as it is: it names no path)."""
    name, colon, argument = value.partition(":")
    if value.startswith("shipped:") or argument.startswith("shipped:"):
        return value
    for text, prefix in ((value, ""), *([(argument, f"{name}:")] if colon else [])):
        path = Path(text).resolve() if text else None
        if path is not None and any(path == p or path in p.parents for p in inputs):
            return f"{prefix}<input>"
    return value


@dataclass(frozen=True)
class SweepConfig:
    name: str
    scenarios: tuple[str, ...]
    planners: tuple[str, ...]
    agents: tuple[str, ...]
    params: tuple[str, ...]
    seeds: tuple[int, ...]
    grid: tuple[tuple[str, tuple[float, ...]], ...]  # swept IDM parameters and their values
    grid_mode: str
    timeout_s: float
    corrected_metrics: bool = False
    worlds: tuple[str, ...] = ("default",)  # adaptive-driver's world models; the other planners have none
    #: (RunConfig field, value) of the planner options: fits, clusters, model, ensemble, unroll, lane_change
    planner_options: tuple[tuple[str, str], ...] = ()

    def option(self, name: str) -> str:
        return dict(self.planner_options).get(name, getattr(RunConfig(), name))

    def jobs(self) -> list[Job]:
        """Every job, in a stable order; runs with log agents ignore the grid (nothing to sweep there)."""
        names = [name for name, _ in self.grid]
        points = [tuple(zip(names, values, strict=True))
                  for values in itertools.product(*(v for _, v in self.grid))] if self.grid else [()]
        hashes: dict[str, str] = {}

        def hashed(path) -> tuple[str, str]:
            path = str(Path(path).resolve())
            if path not in hashes:
                try:
                    hashes[path] = content_hash(path)
                except OSError as err:
                    raise CosimError(f"unreadable input: {err}", path) from None
            return path, hashes[path]

        source_files = {params: tuple(hashed(p) for p in parse_source(params).input_files())
                        for params in self.params}
        world_files = {world: tuple(hashed(p) for p in self._world_files(world)) for world in self.worlds}
        out = []
        for scenario, planner, agents, params, seed in itertools.product(self.scenarios, self.planners, self.agents,
                                                                       self.params, self.seeds):
            for world in (self.worlds if planner == "adaptive-driver" else ("",)):
                inputs = (hashed(scenario), *(source_files[params] if agents == "idm" else ()),
                          *world_files.get(world, ()))
                adaptive = {"world": world, **{k: v for k, v in self.planner_options if k != "lane_change"}} \
                    if world else {}
                lane_change = self.option("lane_change") if planner in ("pdm-closed", "adaptive-driver") else ""
                for point in (points if agents == "idm" else [()]):
                    config = RunConfig(planner, agents, params, seed, self.corrected_metrics, point,
                                       self.grid_mode if point else "absolute", lane_change=lane_change, **adaptive)
                    out.append(Job(scenario, config, inputs))
        return out

    def _world_files(self, world: str) -> list[str]:
        """The files a world reads (their content keys its jobs)."""
        from cosim.experiment.runner import world_input_files

        return [str(p) for p in world_input_files(world, self.option("fits"), self.option("clusters"),
                                                  self.option("model"))]


def example_text() -> str:
    shipped = Path(__file__).resolve().parents[2] / "scenarios" / "synthetic-cities"
    return EXAMPLE.replace("{shipped}", str(shipped))


def _strings(doc: dict, key: str, path: Path, default=None) -> tuple[str, ...]:
    value = doc.get(key, default)
    if value is None:
        raise CosimError(f"missing key {key!r}", path)
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise CosimError(f"{key!r} must be a non-empty list of strings", path)
    return tuple(value)


def read_toml(path: Path, what: str) -> dict:
    """A TOML file's document; a missing or corrupt file is a one-line error naming it (``what``: "sweep config")."""
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise CosimError(f"no such {what}", path) from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise CosimError(f"corrupt {what}: {err}", path) from None


def load_config(path: str | Path) -> SweepConfig:
    """Read and check a sweep config; every problem is a one-line error naming the file."""
    path = Path(path)
    doc = read_toml(path, "sweep config")
    known = {"name", "scenarios", "planners", "agents", "params", "seeds", "timeout_s", "grid", "corrected_metrics",
             "worlds", "fits", "clusters", "model", "ensemble", "unroll", "lane_change"}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise CosimError(f"unknown keys {', '.join(unknown)}", path)
    patterns = _strings(doc, "scenarios", path)
    folders: list[str] = []
    for pattern in patterns:
        full = pattern if Path(pattern).is_absolute() else str(path.parent / pattern)
        hits = sorted(glob.glob(full)) or [full]
        try:
            folders += [str(p.resolve()) for p in find_scenarios(hits)]
        except CosimError as err:
            raise CosimError(f"scenarios {pattern!r}: {err}", path) from None
    seeds = doc.get("seeds", [0])
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) and not isinstance(s, bool)
                                                           for s in seeds):
        raise CosimError("'seeds' must be a non-empty list of integers", path)
    timeout = doc.get("timeout_s", 600)
    if not isinstance(timeout, int | float) or isinstance(timeout, bool) or not math.isfinite(timeout) \
            or timeout <= 0:
        raise CosimError(f"'timeout_s' must be a positive number of seconds, got {timeout!r}", path)
    grid_doc = dict(doc.get("grid", {}))
    mode = grid_doc.pop("mode", "absolute")
    if mode not in OVERRIDE_MODES:
        raise CosimError(f"grid mode must be absolute or scale, got {mode!r}", path)
    grid = []
    for name, values in grid_doc.items():
        if name not in LIMITS:
            raise CosimError(f"unknown grid parameter {name!r} (expected v0, s0, T, a, b)", path)
        if not isinstance(values, list) or not values or not all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in values):
            raise CosimError(f"grid {name!r} must be a non-empty list of numbers", path)
        grid.append((name, tuple(float(v) for v in values)))
    options = {}
    for key in ("fits", "clusters", "model", "ensemble", "unroll", "lane_change"):
        if key in doc:
            if not isinstance(doc[key], str):
                raise CosimError(f"{key!r} must be a string", path)
            value = doc[key]
            if key in ("fits", "clusters") and value and not Path(value).is_absolute():
                value = str((path.parent / value).resolve())
            if key == "model" and value and not value.startswith("shipped:") and not Path(value).is_absolute():
                value = str((path.parent / value).resolve())
            options[key] = value
    config = SweepConfig(str(doc.get("name", path.stem)), tuple(dict.fromkeys(folders)),
                         _strings(doc, "planners", path, ["log-replay"]), _strings(doc, "agents", path, ["idm"]),
                         _strings(doc, "params", path, ["default"]), tuple(seeds), tuple(grid), mode, float(timeout),
                         bool(doc.get("corrected_metrics", False)), _strings(doc, "worlds", path, ["default"]),
                         tuple(options.items()))
    try:
        for run_config in {job.config for job in config.jobs()}:
            check_config(run_config)
    except CosimError as err:
        raise CosimError(str(err), path) from None
    return config
