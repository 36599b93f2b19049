"""ScenarioNet pickles (nuScenes, and the Waymo and nuPlan exports) to canonical Scenarios.

A pickle can run arbitrary code when loaded, so files are read only through :func:`cosim.io.safepickle.load_plain`,
which admits plain data and plain numpy arrays, within size and depth limits, and refuses everything else.

Lanes come in two kinds of export. Where they record their topology (Waymo's: ``entry_lanes``, ``exit_lanes``,
``left_neighbor`` / ``right_neighbor``, ``speed_limit_mph``, per-point ``width``, ``interpolating``) it is used as
recorded (:func:`cosim.io.common.lanes_from_records`, as the Waymo importer does; bike lanes left out; the
outline is the centerline offset by the per-point widths, where both sides are recorded). Otherwise
(nuScenes' ``LANE_SURFACE_STREET``: a centerline and a polygon, nothing else) the lane graph is inferred from
geometry (see :mod:`cosim.io.common`): a lane follows another where their ends meet within 1 m in a direction within
35 degrees; neighbours run beside each other at one lane width, the same way; a lane's polygon is its outline and
its area over the centerline length its width (clipped to 2.5-5 m, 3.5 m without a polygon); short lanes at
branching points are connectors. Lanes without a limit get :data:`DEFAULT_SPEED_LIMIT`. Logged traffic-light states
(``dynamic_map_states``: one entry per controlled lane with a state name per step, Waymo's ``LANE_STATE_*`` or
MetaDrive's ``TRAFFIC_LIGHT_*``) become the scenario's signals on their connectors. The city is the map name's first
part (``boston``, ``singapore``), a nuPlan map name whole (as the nuPlan importer has it), ``unknown`` without a map
(Waymo); maps in Singapore drive on the left. The ego's size is stored as (width, length) by ScenarioNet's nuScenes
converter and is put right (a car is never wider than long). Only lanes within
:data:`~cosim.io.common.CROP_MARGIN_M` of the recorded positions are kept (the exported maps reach far beyond).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cosim.core.scenario import (
    TL_GREEN,
    TL_RED,
    TL_UNKNOWN,
    TL_YELLOW,
    Lane,
    LaneGraph,
    Scenario,
    Tracks,
    TrafficLights,
)
from cosim.errors import CosimError
from cosim.io.common import (
    CROP_MARGIN_M,
    RecordedLane,
    beside,
    branch_connectors,
    consistent_lanes,
    dedupe,
    infer_neighbours,
    infer_successors,
    lanes_from_records,
    outline_from_sides,
    predecessors_of,
)
from cosim.io.safepickle import load_plain

#: nuScenes maps have no speed limits; 50 km/h, the urban default of both Boston's and Singapore's road networks
#: for unposted streets in practice (Boston's 25 mph is lower), stands in for them.
DEFAULT_SPEED_LIMIT = 13.89
DEFAULT_WIDTH_M = 3.5
MPH = 0.44704
_KINDS = {"VEHICLE": "vehicle", "PEDESTRIAN": "pedestrian", "CYCLIST": "bicycle"}
_LEFTHAND_LOCATIONS = ("singapore", "sg-")
#: nuPlan's map names: the city is the whole name, as the nuPlan importer writes it
_NUPLAN_LOCATIONS = ("sg-one-north", "us-ma-boston", "us-nv-las-vegas-strip", "us-pa-pittsburgh-hazelwood")
_BIKE_LANE = "LANE_BIKE_LANE"


def read_pickle(path: str | Path) -> dict:
    path = Path(path)
    doc = load_plain(path)
    if not isinstance(doc, dict) or not {"tracks", "map_features", "metadata"} <= set(doc):
        raise CosimError("not a ScenarioNet scenario (a dict with tracks, map_features and metadata)", path)
    return doc


def is_scenarionet(path: Path) -> bool:
    return path.is_file() and path.suffix == ".pkl" and path.name not in ("dataset_summary.pkl", "dataset_mapping.pkl")


def _signal_code(name) -> int:
    """A logged light state's name (Waymo's LANE_STATE_*, MetaDrive's TRAFFIC_LIGHT_*) as a TL_* code."""
    name = str(name).upper() if name is not None else ""
    if "FLASHING_CAUTION" in name or "CAUTION" in name or "YELLOW" in name:
        return TL_YELLOW
    if "STOP" in name or "RED" in name:
        return TL_RED
    if name.endswith("GO") or "GREEN" in name:
        return TL_GREEN
    return TL_UNKNOWN


def _light_states(doc: dict) -> dict[str, list]:
    """Controlled lane id -> its state name per step (None where not logged)."""
    out = {}
    for light_id, light in (doc.get("dynamic_map_states") or {}).items():
        states = (light.get("state") or {}).get("object_state")
        if states is None:
            continue
        lane = light.get("lane")
        out[str(lane if lane is not None else light_id)] = list(states)
    return out


def _neighbours(feature: dict, side: str) -> tuple[tuple[str, int], ...]:
    """(neighbour id, points shared) of one side of a lane with recorded neighbours."""
    return tuple((str(n["feature_id"]), int(n.get("self_end_index", 0)) - int(n.get("self_start_index", 0)))
                 for n in feature.get(side) or ())


def has_topology(features: dict) -> bool:
    """Whether the export records lane topology (Waymo's entry / exit lanes) rather than bare centerlines."""
    return any("exit_lanes" in f or "entry_lanes" in f for f in features.values()
               if str(f.get("type", "")).startswith("LANE_"))


def _recorded_lanes(features: dict, lo: np.ndarray, hi: np.ndarray, controlled: set[str]) -> tuple[Lane, ...]:
    """Lanes with recorded topology (Waymo exports) with a point inside [lo, hi]."""
    records = []
    for fid, feature in features.items():
        kind = str(feature.get("type", ""))
        if not kind.startswith("LANE_") or kind == _BIKE_LANE:
            continue
        pts = np.asarray(feature["polyline"], dtype=np.float64)[:, :2]
        if len(pts) < 2 or not np.isfinite(pts).all() or not ((pts >= lo) & (pts <= hi)).all(axis=1).any():
            continue
        mph, kmh = float(feature.get("speed_limit_mph") or 0.0), float(feature.get("speed_limit_kmh") or 0.0)
        limit = mph * MPH if mph > 0 else (kmh / 3.6 if kmh > 0 else None)
        width, outline = None, None
        if feature.get("width") is not None:  # per point: distance to the left and to the right boundary
            sides = np.asarray(feature["width"], dtype=np.float64).reshape(len(pts), -1)
            total = sides.sum(axis=1)
            total = total[np.isfinite(total) & (total > 0)]
            width = float(np.median(total)) if len(total) else None
            if sides.shape[1] == 2 and (sides > 0).all():
                outline = outline_from_sides(pts, beside(pts, sides[:, 0]), beside(pts, -sides[:, 1]))
        records.append(RecordedLane(str(fid), pts, limit, tuple(map(str, feature.get("entry_lanes") or ())),
                                    tuple(map(str, feature.get("exit_lanes") or ())),
                                    _neighbours(feature, "left_neighbor"), _neighbours(feature, "right_neighbor"),
                                    width, bool(feature.get("interpolating", False)), outline))
    if not records:
        return ()
    return lanes_from_records(records, controlled, DEFAULT_SPEED_LIMIT, DEFAULT_WIDTH_M)


def _lane_graph(features: dict, path: Path, lo: np.ndarray, hi: np.ndarray, controlled: set[str], recorded: bool
                ) -> LaneGraph:
    """Lanes with a point inside the box [lo, hi] (the recorded positions plus CROP_MARGIN_M): the export's recorded
    topology where it has one (``recorded``, see has_topology), else inferred."""
    centerlines, widths, polygons, crosswalks, outlines = {}, {}, [], [], {}
    for fid, feature in features.items():
        kind = str(feature.get("type", ""))
        if kind.startswith("LANE_") and not recorded:
            pts = dedupe(np.asarray(feature["polyline"], dtype=np.float64)[:, :2])
            if len(pts) < 2 or not np.isfinite(pts).all() or not ((pts >= lo) & (pts <= hi)).all(axis=1).any():
                continue
            length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
            width = DEFAULT_WIDTH_M
            poly = feature.get("polygon")
            if poly is not None and len(poly) >= 3:
                poly = np.asarray(poly, dtype=np.float64)[:, :2]
                area = 0.5 * abs(float(np.dot(poly[:, 0], np.roll(poly[:, 1], 1))
                                       - np.dot(poly[:, 1], np.roll(poly[:, 0], 1))))
                width = float(np.clip(area / max(length, 1e-6), 2.5, 5.0))
                polygons.append(poly)
                outlines[str(fid)] = poly
            centerlines[str(fid)] = pts
            widths[str(fid)] = width
        elif kind == "CROSSWALK" and feature.get("polygon") is not None:
            poly = np.asarray(feature["polygon"], dtype=np.float64)[:, :2]
            if ((poly >= lo) & (poly <= hi)).all(axis=1).any():
                crosswalks.append(poly)
    if recorded:
        lanes = _recorded_lanes(features, lo, hi, controlled)
        if not lanes:
            raise CosimError("the map has no lanes", path)
        return LaneGraph(lanes, crosswalks=tuple(crosswalks))
    if not centerlines:
        raise CosimError("the map has no lanes", path)
    successors = infer_successors(centerlines)
    predecessors = predecessors_of(successors)
    neighbours = infer_neighbours(centerlines, widths)
    connector = branch_connectors(centerlines, predecessors, successors, neighbours)
    lanes = [Lane(i, centerlines[i], widths[i], DEFAULT_SPEED_LIMIT, tuple(predecessors[i]), tuple(successors[i]),
                  *neighbours[i], is_connector=i in connector, polygon=outlines.get(i)) for i in centerlines]
    return LaneGraph(consistent_lanes(lanes), crosswalks=tuple(crosswalks), drivable_areas=tuple(polygons))


def convert_scenarionet(path: str | Path) -> Scenario:
    """One ScenarioNet pickle as a Scenario (the ``sdc_id`` track is the ego).

    The city is the map name's first part (``boston``, ``singapore``); the full map name is ``metadata["location"]``.
    """
    path = Path(path)
    doc = read_pickle(path)
    try:
        meta = doc["metadata"]
        tracks = doc["tracks"]
        ego_id = str(meta["sdc_id"])
        dt = float(meta.get("sample_rate", 0.1))
        location = str(meta.get("map", "unknown"))
        if ego_id not in tracks:
            raise CosimError(f"the sdc_id track {ego_id!r} is missing", path)
        rows = []
        for track_id, track in tracks.items():
            state = track["state"]
            pos = np.asarray(state["position"], dtype=np.float64)
            valid = np.asarray(state["valid"]).astype(bool)
            steps = len(valid)
            length = np.asarray(state["length"], dtype=np.float64).reshape(steps, -1)[:, 0]
            width = np.asarray(state["width"], dtype=np.float64).reshape(steps, -1)[:, 0]
            velocity = np.asarray(state["velocity"], dtype=np.float64).reshape(steps, 2)
            heading = np.asarray(state["heading"], dtype=np.float64).reshape(steps)
            rows.append((str(track_id), _KINDS.get(str(track["type"]), "static"), pos[:, 0], pos[:, 1], heading,
                         velocity[:, 0], velocity[:, 1], valid, length, width))
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as err:
        raise CosimError(f"malformed ScenarioNet scenario: {type(err).__name__}: {err}", path) from None
    seen = np.concatenate([np.column_stack([r[2][r[7]], r[3][r[7]]]) for r in rows] + [np.zeros((0, 2))])
    seen = seen[np.isfinite(seen).all(axis=1)]
    if not len(seen):
        raise CosimError("no valid track positions", path)
    try:
        lights = _light_states(doc)
        recorded = has_topology(doc["map_features"])
        graph = _lane_graph(doc["map_features"], path, seen.min(axis=0) - CROP_MARGIN_M,
                            seen.max(axis=0) + CROP_MARGIN_M, set(lights), recorded)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as err:
        raise CosimError(f"malformed ScenarioNet map: {type(err).__name__}: {err}", path) from None
    steps = {len(r[7]) for r in rows}
    if len(steps) != 1:
        raise CosimError(f"tracks of different lengths {sorted(steps)}", path)
    for r in rows:
        good = r[7]
        if not all(np.isfinite(arr[good]).all() for arr in r[2:7]):
            raise CosimError(f"track {r[0]}: non-finite values at valid steps", path)
    ego_row = next(r for r in rows if r[0] == ego_id)
    if not ego_row[7].any():
        raise CosimError("the ego is never valid", path)
    present = np.flatnonzero(ego_row[7])
    first, last = int(present[0]), int(present[-1])
    if not ego_row[7][first:last + 1].all():
        raise CosimError("the ego track has gaps", path)
    window = slice(first, last + 1)

    def tracks_of(selected, ids=None) -> Tracks:
        sizes = [(float(np.median(r[8][r[7]])) if r[7].any() else 1.0,
                  float(np.median(r[9][r[7]])) if r[7].any() else 1.0) for r in selected]
        return Tracks(tuple(ids or (r[0] for r in selected)), tuple(r[1] for r in selected),
                      np.array([max(s[0], 0.1) for s in sizes]), np.array([max(s[1], 0.1) for s in sizes]),
                      *(np.array([r[k][window] for r in selected]).reshape(len(selected), -1) for k in range(2, 7)),
                      np.array([r[7][window] for r in selected], dtype=bool).reshape(len(selected), -1))

    ego = tracks_of([ego_row], ["ego"])
    # ScenarioNet's nuScenes converter stores the ego's size as (width, length): a car is never wider than long
    length, width = max(ego.length[0], ego.width[0]), min(ego.length[0], ego.width[0])
    ego = Tracks(ego.ids, ("vehicle",), np.array([length]), np.array([width]), ego.x, ego.y, ego.yaw, ego.vx,
                 ego.vy, ego.valid)
    others = [r for r in rows if r[0] != ego_id and r[7][window].any() and r[0] != "ego"]
    agents = tracks_of(others) if others else Tracks.empty(last - first + 1)
    scenario_id = str(doc.get("id") or meta.get("scenario_id") or path.stem)
    signals = _signals(lights, graph, window, path)
    inferred = ["connectors"] + ([] if recorded else ["successors", "neighbours", "widths"])
    if all(lane.speed_limit == DEFAULT_SPEED_LIMIT for lane in graph.lanes):
        inferred.append("speed limits")
    city = location if location in _NUPLAN_LOCATIONS else location.split("-")[0]
    return Scenario(id=scenario_id, dataset=str(meta.get("dataset", "scenarionet")), city=city,
                    scenario_type="scenarionet", dt=dt, lane_graph=graph, ego=ego, agents=agents,
                    traffic_lights=signals, lefthand=location.startswith(_LEFTHAND_LOCATIONS),
                    metadata={"source_file": path.name, "location": location, "first_step": first,
                              "inferred": inferred})


def _signals(lights: dict[str, list], graph: LaneGraph, window: slice, path: Path) -> TrafficLights | None:
    """The logged light states of the scenario's steps on the connectors they control."""
    by_id = graph.by_id
    lanes = sorted(lane for lane in lights if lane in by_id and by_id[lane].is_connector)
    if not lanes:
        return None
    steps = window.stop - window.start
    states = np.full((steps, len(lanes)), TL_UNKNOWN, dtype=np.int8)
    for column, lane in enumerate(lanes):
        logged = lights[lane][window]
        if len(logged) != steps:
            raise CosimError(f"traffic light on lane {lane}: {len(lights[lane])} states, shorter than the tracks",
                             path)
        states[:, column] = [_signal_code(name) for name in logged]
    return TrafficLights(tuple(lanes), states)
