"""The on-disk scenario format, version 1, and its validation.

A scenario is a folder holding two files:

* ``scenario.json``: ``{"format": "cosim-scenario", "version": 1, "id", "dataset", "city", "scenario_type", "dt",
  "lefthand", "route": [lane ids], "goal": [x, y, yaw] | null, "metadata": {...},
  "lanes": [{"id", "predecessors", "successors", "left", "right", "is_connector"}],
  "agents": {"ids": [...], "types": [...]}, "traffic_light_lanes": [lane ids] | null, "has_ego": bool,
  "history_steps": H | null}`` (the last two optional: absent means an ego and no history)
* ``arrays.npz`` (no pickles): ``lane_points`` (P, 2) with ``lane_offsets`` (n_lanes + 1,) delimiting each lane's
  centerline, ``lane_width``, ``lane_speed_limit`` (n_lanes,), ``crosswalk_points``/``crosswalk_offsets`` and
  ``drivable_points``/``drivable_offsets`` for polygons, ``ego_*`` and ``agent_*`` for the fields of
  :class:`~cosim.core.scenario.Tracks` (``*_length``/``*_width`` (N,), the rest (N, T)), ``tl_states`` (T, L), and
  ``history_ego_*``/``history_agent_*`` ((N, H)) where the scenario has a logged past.

Every array keeps its dtype, so a save/load round trip is exact. Saving writes to a temporary folder and renames it,
so a failed save never leaves a half-written scenario behind.
"""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import numpy as np

from cosim.core.scenario import (
    AGENT_TYPES,
    History,
    Lane,
    LaneGraph,
    Scenario,
    Tracks,
    TrafficLights,
)
from cosim.errors import CosimError
from cosim.fileio import atomic_folder

FORMAT_NAME = "cosim-scenario"
FORMAT_VERSION = 1
JSON_NAME = "scenario.json"
ARRAYS_NAME = "arrays.npz"
_TRACK_FIELDS = ("x", "y", "yaw", "vx", "vy", "valid")
#: Below these a road lane cannot be built in SUMO (and is no real lane).
MIN_LANE_LENGTH_M = 0.01
MIN_LANE_WIDTH_M = 0.5


# --------------------------------------------------------------------------------------------------- validation
def validate(scenario: Scenario, where: str | Path = "<scenario>") -> None:
    """Raise CosimError naming ``where`` and the first problem found."""

    def fail(problem: str) -> None:
        raise CosimError(problem, where)

    if not (isinstance(scenario.dt, float | int) and math.isfinite(scenario.dt) and scenario.dt > 0):
        fail(f"dt must be a positive number of seconds, got {scenario.dt!r}")
    if not scenario.id or "/" in scenario.id or scenario.id.startswith("."):
        fail(f"invalid scenario id {scenario.id!r}")
    lanes = scenario.lane_graph.lanes
    if not lanes:
        fail("empty scenario: the lane graph has no lanes")
    ids = [lane.id for lane in lanes]
    if len(set(ids)) != len(ids):
        fail("duplicate lane ids")
    known = set(ids)
    for lane in lanes:
        pts = lane.centerline
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
            fail(f"lane {lane.id!r}: centerline must have shape (P>=2, 2), got {pts.shape}")
        if not np.isfinite(pts).all():
            fail(f"lane {lane.id!r}: centerline has non-finite points")
        if lane.length < MIN_LANE_LENGTH_M and not lane.is_connector:  # connectors may be points (SUMO's own are)
            fail(f"lane {lane.id!r}: centerline shorter than {MIN_LANE_LENGTH_M} m")
        if not (math.isfinite(lane.width) and lane.width >= MIN_LANE_WIDTH_M):
            fail(f"lane {lane.id!r}: width must be at least {MIN_LANE_WIDTH_M} m, got {lane.width}")
        if not (math.isfinite(lane.speed_limit) and lane.speed_limit > 0):
            fail(f"lane {lane.id!r}: speed limit must be positive, got {lane.speed_limit}")
        poly = lane.polygon
        if poly is not None and (poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3 or not np.isfinite(poly).all()):
            fail(f"lane {lane.id!r}: polygon must be (K>=3, 2) finite points, got shape {poly.shape}")
        refs = [*lane.predecessors, *lane.successors, *(r for r in (lane.left, lane.right) if r is not None)]
        for ref in refs:
            if ref not in known:
                fail(f"lane {lane.id!r} refers to unknown lane {ref!r}")
    for poly in (*scenario.lane_graph.crosswalks, *scenario.lane_graph.drivable_areas):
        if poly.ndim != 2 or poly.shape[1] != 2 or not np.isfinite(poly).all():
            fail("map polygons must be finite (K, 2) arrays")

    steps = scenario.num_steps
    if steps < 1:
        fail("empty scenario: no time steps")
    _validate_tracks(scenario.ego, steps, "ego", fail)
    if scenario.ego.num > 1:
        fail(f"the ego track must have one row (or none), got {scenario.ego.num}")
    if scenario.has_ego and not scenario.ego.valid.all():
        fail("the ego must be valid at every step")
    _validate_tracks(scenario.agents, steps, "agents", fail)
    if "ego" in scenario.agents.ids:
        fail("agent id 'ego' is reserved for the ego")
    if not scenario.has_ego and not scenario.agents.num:
        fail("empty scenario: neither an ego nor agents")
    history = scenario.history
    if history is not None:
        past = history.num_steps
        _validate_tracks(history.ego, past, "history ego", fail)
        _validate_tracks(history.agents, past, "history agents", fail)
        if history.ego.num != scenario.ego.num or history.agents.ids != scenario.agents.ids:
            fail("the history must have the scenario's ego and agents, in the same order")
    for lane_id in scenario.route:
        if lane_id not in known:
            fail(f"route refers to unknown lane {lane_id!r}")
    if scenario.goal is not None and (scenario.goal.shape != (3,) or not np.isfinite(scenario.goal).all()):
        fail("goal must be three finite numbers (x, y, yaw)")
    lights = scenario.traffic_lights
    if lights is not None:
        for lane_id in lights.lane_ids:
            if lane_id not in known:
                fail(f"traffic light refers to unknown lane {lane_id!r}")
        if lights.states.shape != (steps, len(lights.lane_ids)):
            fail(f"traffic-light states must have shape ({steps}, {len(lights.lane_ids)}), got {lights.states.shape}")
        if lights.states.size and not ((lights.states >= 0) & (lights.states <= 3)).all():
            fail("traffic-light states must be 0 (green), 1 (yellow), 2 (red) or 3 (unknown)")
    try:
        json.dumps(scenario.metadata, allow_nan=False)
    except (TypeError, ValueError) as err:
        fail(f"metadata is not plain JSON: {err}")


def _validate_tracks(tracks: Tracks, steps: int, name: str, fail) -> None:
    n = len(tracks.ids)
    if len(set(tracks.ids)) != n:
        fail(f"{name}: duplicate track ids")
    if len(tracks.types) != n:
        fail(f"{name}: {len(tracks.types)} types for {n} tracks")
    for kind in tracks.types:
        if kind not in AGENT_TYPES:
            fail(f"{name}: unknown agent type {kind!r} (expected one of {', '.join(AGENT_TYPES)})")
    for size_name in ("length", "width"):
        size = getattr(tracks, size_name)
        if size.shape != (n,):
            fail(f"{name}: {size_name} must have shape ({n},), got {size.shape}")
        if not (np.isfinite(size).all() and (size > 0).all()):
            fail(f"{name}: {size_name} must be positive and finite")
    for field_name in _TRACK_FIELDS:
        arr = getattr(tracks, field_name)
        if arr.shape != (n, steps):
            fail(f"{name}: {field_name} must have shape ({n}, {steps}), got {arr.shape}")
    if tracks.valid.dtype != np.bool_:
        fail(f"{name}: valid must be boolean")
    for field_name in _TRACK_FIELDS[:-1]:
        values = getattr(tracks, field_name)[tracks.valid]
        if not np.isfinite(values).all():
            fail(f"{name}: non-finite {field_name} at a valid step (NaN or inf)")


# --------------------------------------------------------------------------------------------------- save
def _pack_polylines(polys) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.zeros(len(polys) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(p) for p in polys])
    points = np.concatenate(polys) if polys else np.zeros((0, 2))
    return points.astype(np.float64, copy=False), offsets


def _unpack_polylines(points: np.ndarray, offsets: np.ndarray) -> list[np.ndarray]:
    return [points[offsets[i]:offsets[i + 1]] for i in range(len(offsets) - 1)]


def save(scenario: Scenario, folder: str | Path) -> Path:
    """Validate and write ``scenario`` to ``folder`` (created; an existing one is replaced atomically)."""
    folder = Path(folder)
    validate(scenario, folder)
    lanes = scenario.lane_graph.lanes
    doc = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "id": scenario.id,
        "dataset": scenario.dataset,
        "city": scenario.city,
        "scenario_type": scenario.scenario_type,
        "dt": scenario.dt,
        "lefthand": scenario.lefthand,
        "route": list(scenario.route),
        "goal": None if scenario.goal is None else [float(v) for v in scenario.goal],
        "metadata": scenario.metadata,
        "lanes": [
            {"id": lane.id, "predecessors": list(lane.predecessors), "successors": list(lane.successors),
             "left": lane.left, "right": lane.right, "is_connector": lane.is_connector}
            for lane in lanes
        ],
        "agents": {"ids": list(scenario.agents.ids), "types": list(scenario.agents.types)},
        "traffic_light_lanes": None if scenario.traffic_lights is None else list(scenario.traffic_lights.lane_ids),
        "has_ego": scenario.has_ego,
        "history_steps": None if scenario.history is None else scenario.history.num_steps,
    }
    arrays: dict[str, np.ndarray] = {}
    arrays["lane_points"], arrays["lane_offsets"] = _pack_polylines([lane.centerline for lane in lanes])
    if any(lane.polygon is not None for lane in lanes):  # only then: files of sources without them are unchanged
        arrays["lane_polygon_points"], arrays["lane_polygon_offsets"] = _pack_polylines(
            [np.zeros((0, 2)) if lane.polygon is None else lane.polygon for lane in lanes])
    arrays["lane_width"] = np.array([lane.width for lane in lanes], dtype=np.float64)
    arrays["lane_speed_limit"] = np.array([lane.speed_limit for lane in lanes], dtype=np.float64)
    arrays["crosswalk_points"], arrays["crosswalk_offsets"] = _pack_polylines(list(scenario.lane_graph.crosswalks))
    arrays["drivable_points"], arrays["drivable_offsets"] = _pack_polylines(list(scenario.lane_graph.drivable_areas))
    named = [("ego", scenario.ego), ("agent", scenario.agents)]
    if scenario.history is not None:
        named += [("history_ego", scenario.history.ego), ("history_agent", scenario.history.agents)]
    for prefix, tracks in named:
        for name in ("length", "width", *_TRACK_FIELDS):
            arrays[f"{prefix}_{name}"] = getattr(tracks, name)
    if scenario.traffic_lights is not None:
        arrays["tl_states"] = scenario.traffic_lights.states

    with atomic_folder(folder) as tmp:
        (tmp / JSON_NAME).write_text(json.dumps(doc, indent=1, allow_nan=False))
        np.savez_compressed(tmp / ARRAYS_NAME, **arrays)
    return folder


# --------------------------------------------------------------------------------------------------- load
def load(folder: str | Path) -> Scenario:
    """Read and validate a scenario folder; any problem raises CosimError naming the file."""
    folder = Path(folder)
    json_path, npz_path = folder / JSON_NAME, folder / ARRAYS_NAME
    if not json_path.is_file():
        raise CosimError(f"not a scenario folder (no {JSON_NAME})", folder)
    try:
        doc = json.loads(json_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CosimError(f"corrupt scenario file: {err}", json_path) from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT_NAME:
        raise CosimError(f"not a {FORMAT_NAME} file", json_path)
    if doc.get("version") != FORMAT_VERSION:
        raise CosimError(f"unsupported format version {doc.get('version')!r} (this cosim reads {FORMAT_VERSION})",
                         json_path)
    if not npz_path.is_file():
        raise CosimError(f"missing {ARRAYS_NAME}", folder)
    try:
        with np.load(npz_path, allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise CosimError(f"corrupt array file: {err}", npz_path) from None
    try:
        scenario = _from_parts(doc, arrays)
    except (KeyError, TypeError, ValueError, IndexError) as err:
        raise CosimError(f"malformed scenario: {type(err).__name__}: {err}", json_path) from None
    validate(scenario, json_path)
    return scenario


def _tracks(prefix: str, ids, types, arrays) -> Tracks:
    return Tracks(tuple(str(i) for i in ids), tuple(str(t) for t in types),
                  *(arrays[f"{prefix}_{name}"] for name in ("length", "width", *_TRACK_FIELDS)))


def _from_parts(doc: dict, arrays: dict[str, np.ndarray]) -> Scenario:
    centerlines = _unpack_polylines(arrays["lane_points"], arrays["lane_offsets"])
    lane_docs = doc["lanes"]
    if len(centerlines) != len(lane_docs) or len(arrays["lane_width"]) != len(lane_docs):
        raise ValueError(f"{len(lane_docs)} lanes in the JSON but {len(centerlines)} centerlines in the arrays")
    polygons: list = [None] * len(lane_docs)
    if "lane_polygon_points" in arrays:
        polygons = [p if len(p) else None
                    for p in _unpack_polylines(arrays["lane_polygon_points"], arrays["lane_polygon_offsets"])]
        if len(polygons) != len(lane_docs):
            raise ValueError(f"{len(lane_docs)} lanes in the JSON but {len(polygons)} lane polygons in the arrays")
    lanes = tuple(
        Lane(id=str(d["id"]), centerline=pts, width=float(w), speed_limit=float(v),
             predecessors=tuple(d["predecessors"]), successors=tuple(d["successors"]),
             left=d["left"], right=d["right"], is_connector=bool(d["is_connector"]), polygon=poly)
        for d, pts, w, v, poly in zip(lane_docs, centerlines, arrays["lane_width"], arrays["lane_speed_limit"],
                                      polygons, strict=True)
    )
    graph = LaneGraph(
        lanes=lanes,
        crosswalks=tuple(_unpack_polylines(arrays["crosswalk_points"], arrays["crosswalk_offsets"])),
        drivable_areas=tuple(_unpack_polylines(arrays["drivable_points"], arrays["drivable_offsets"])),
    )
    lights = None
    if doc["traffic_light_lanes"] is not None:
        lights = TrafficLights(tuple(doc["traffic_light_lanes"]), arrays["tl_states"])
    goal = None if doc["goal"] is None else np.asarray(doc["goal"], dtype=np.float64)
    dt = doc["dt"]
    if not isinstance(dt, int | float) or isinstance(dt, bool):
        raise ValueError(f"dt must be a number, got {dt!r}")
    ego_ids = ["ego"] if doc.get("has_ego", True) else []
    agent_ids, agent_types = doc["agents"]["ids"], doc["agents"]["types"]
    history = None
    if doc.get("history_steps") is not None:
        history = History(_tracks("history_ego", ego_ids, ["vehicle"] * len(ego_ids), arrays),
                          _tracks("history_agent", agent_ids, agent_types, arrays))
    return Scenario(
        id=str(doc["id"]), dataset=str(doc["dataset"]), city=str(doc["city"]),
        scenario_type=str(doc["scenario_type"]), dt=float(dt), lane_graph=graph,
        ego=_tracks("ego", ego_ids, ["vehicle"] * len(ego_ids), arrays),
        agents=_tracks("agent", agent_ids, agent_types, arrays),
        route=tuple(doc["route"]), goal=goal, traffic_lights=lights, lefthand=bool(doc["lefthand"]),
        metadata=dict(doc["metadata"]), history=history,
    )


def find_scenarios(paths) -> list[Path]:
    """Scenario folders named by ``paths``: each a scenario folder or a folder searched recursively; sorted."""
    found: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            raise CosimError("no such file or folder", path)
        if (path / JSON_NAME).is_file():
            found.append(path)
            continue
        hits = sorted(p.parent for p in path.rglob(JSON_NAME) if not any(s.startswith(".") for s in p.parts[-3:-1]))
        if not hits:
            raise CosimError(f"no scenarios found (no {JSON_NAME} below it)", path)
        found.extend(hits)
    return sorted(dict.fromkeys(found))
