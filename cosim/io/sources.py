"""Which importer reads which file: format detection and one entry point for ``cosim convert`` and the benchmarks.

A source is a file or a folder that one importer turns into scenarios: a nuPlan ``.db`` (several scenarios), a
CommonRoad XML (plain or gzipped), a ScenarioNet ``.pkl``, a Waymo Open Motion ``.tfrecord`` (several scenarios), an
Argoverse 2 forecasting scenario folder (``scenario_*.parquet`` + map) or sensor-log folder (``annotations.feather``
+ poses + ``map/``). Folders that are none of these are searched recursively.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from cosim.core.scenario import Scenario
from cosim.errors import CosimError
from cosim.io import FORMATS
from cosim.io.argoverse2 import is_forecasting, is_sensor_log
from cosim.io.commonroad import is_commonroad
from cosim.io.nuplan import is_nuplan_db
from cosim.io.scenarionet import is_scenarionet
from cosim.io.waymo import is_womd


@dataclass(frozen=True)
class ConvertOptions:
    """Importer settings: CommonRoad's ego choice; nuPlan's map root (or an inferred map) and scenario selection."""

    ego: str = "longest"
    map_root: Path | None = None
    min_gap_s: float = 15.0
    stride_s: float = 15.0
    infer_map: bool = False


@dataclass(frozen=True)
class Source:
    format: str
    path: Path


def _detect(path: Path) -> str | None:
    if path.is_dir():
        if is_forecasting(path) or is_sensor_log(path):
            return "av2"
        return None
    if is_nuplan_db(path):
        return "nuplan"
    if path.name.endswith((".xml", ".xml.gz")) and is_commonroad(path):
        return "commonroad"
    if is_scenarionet(path):
        return "scenarionet"
    if is_womd(path):
        return "waymo"
    return None


def find_sources(paths, fmt: str = "auto") -> tuple[list[Source], list[Path]]:
    """Sources named by ``paths`` (files, or folders searched recursively), and the files skipped inside folders.

    A file named explicitly must be of a known format (or of ``fmt``); inside folders, other files are skipped.
    """
    found: list[Source] = []
    skipped: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            raise CosimError("no such file or folder", path)
        if path.is_file() and path.name.startswith("scenario_") and path.suffix == ".parquet":
            path = path.parent  # an AV2 scenario is its folder
        kind = _detect(path)
        if kind is not None:
            if fmt not in ("auto", kind):
                raise CosimError(f"this is {kind}, not {fmt}", path)
            found.append(Source(kind, path))
            continue
        if path.is_file():
            if fmt == "scenarionet" and path.suffix == ".pkl":
                found.append(Source("scenarionet", path))
                continue
            raise CosimError(f"format not recognised (known: {', '.join(FORMATS)})", path)
        inside: list[Path] = []  # AV2 folders found so far: their files belong to them
        for child in sorted(path.rglob("*")):
            if any(part.startswith(".") for part in child.relative_to(path).parts):
                continue
            if any(child.is_relative_to(folder) for folder in inside):
                continue
            kind = _detect(child)
            if kind is None or fmt not in ("auto", kind):
                if child.is_file():
                    skipped.append(child)
                continue
            found.append(Source(kind, child))
            if child.is_dir():
                inside.append(child)
    return sorted(dict.fromkeys(found), key=lambda s: str(s.path)), skipped


def convert_source(source: Source, options: ConvertOptions) -> list[Scenario]:
    """The scenarios of one source, each with the ego's expert route and goal (``with_expert_route``)."""
    from cosim.io.common import with_expert_route

    return [with_expert_route(s) for s in _convert(source, options)]


def _convert(source: Source, options: ConvertOptions) -> list[Scenario]:
    if source.format == "commonroad":
        from cosim.io.commonroad import convert_commonroad

        return [convert_commonroad(source.path, options.ego)]
    if options.ego != "longest":
        raise CosimError(f"--ego applies to CommonRoad only ({source.format} logs have their recorded ego)",
                         source.path)
    if source.format == "nuplan":
        from cosim.io.nuplan import convert_nuplan

        return convert_nuplan(source.path, options.map_root, options.min_gap_s, options.stride_s, options.infer_map)
    if source.format == "scenarionet":
        from cosim.io.scenarionet import convert_scenarionet

        return [convert_scenarionet(source.path)]
    if source.format == "waymo":
        from cosim.io.waymo import convert_womd

        return convert_womd(source.path)
    if source.format == "av2":
        from cosim.io.argoverse2 import convert_forecasting, convert_sensor_log

        return [convert_sensor_log(source.path) if is_sensor_log(source.path) else convert_forecasting(source.path)]
    raise CosimError(f"unknown format {source.format!r}", source.path)
