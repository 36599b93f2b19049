"""Waymo Open Motion (WOMD) ``.tfrecord`` files of ``Scenario`` protos to canonical Scenarios, without TensorFlow.

A TFRecord is a sequence of (length, masked CRC-32C of the length, payload, masked CRC-32C of the payload); both
checksums are verified, so a truncated or corrupt file is a one-line error naming the record. Each payload is one
serialized ``waymo.open_dataset.Scenario``, decoded by the ``protobuf`` package against a schema built here from the
public field numbers (``../shared/specs/waymo_open_motion.md``; fields this importer does not read, e.g. lidar and
camera data, are skipped by protobuf as unknown fields).

What is converted, and how:

- Time: the steps before ``current_time_index`` (1.0 s in the motion data) become the scenario's
  :class:`~cosim.core.scenario.History`; simulation starts at the present step and runs while the SDC (the ego) is
  valid (8.1 s in the motion data). Tracks valid only in the history are dropped.
- Tracks: box centres, headings and velocities as logged; the size is the median over valid steps; vehicles,
  pedestrians, cyclists (``bicycle``) and others (``static``).
- Lanes: every lane centre (bike lanes left out: no car drives them) with a point within
  :data:`~cosim.io.common.CROP_MARGIN_M` of the recorded positions. Predecessors and successors are WOMD's entry and
  exit lanes; the left / right neighbour is the one sharing the longest stretch of the lane (WOMD neighbours drive
  the same way). Connectors are the lanes inside intersections: WOMD's ``interpolating`` lanes, the lanes a signal
  controls (they start at its stop point and cross the intersection), the lanes that cross another lane away from
  both their ends, and short lanes at branching points (:func:`~cosim.io.common.branch_connectors`, as for
  ScenarioNet): real files leave ``interpolating`` unset. A connector has no neighbours (SUMO builds it as a
  connection). Widths are twice the median distance from the centerline to its boundary lines (both sides where both
  are recorded), else :data:`DEFAULT_WIDTH_M`. A lane's outline runs along its boundary lines (the nearest boundary
  point beside each centerline point, or that distance along the normal where the nearest point is ahead or behind, as
  past a line's end; the boundaries it shares with a neighbour included), where a boundary is recorded beside at least
  half of its points: beside a point with one side recorded the other side mirrors its distance, beside a point with
  neither the outline is half the width out. Lanes with less (e.g. inside intersections, where WOMD records no
  boundaries) are buffered by the map, as lanes without boundaries are. Speed limits are WOMD's (mph); a lane without
  one takes the limit of the lanes it joins, else :data:`DEFAULT_SPEED_LIMIT`.
- Signals: the per-step lane states (arrow and plain stop / caution / go; flashing stop as red, flashing caution as
  yellow) on the lanes they control (connectors, as nuPlan's), the scenario's steps only.
- Crosswalks as polygons. Not converted: stop signs, speed bumps, driveways, road-line types.
- The city is not published per scenario: ``unknown``.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from functools import lru_cache
from pathlib import Path

import numpy as np

from cosim.core.scenario import (
    TL_GREEN,
    TL_RED,
    TL_UNKNOWN,
    TL_YELLOW,
    History,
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
    lanes_from_records,
    outline_from_sides,
    unit_tangents,
)

MPH = 0.44704
#: Surface streets in WOMD's US cities are mostly posted at 25-35 mph; 30 mph stands in where no lane nearby has one.
DEFAULT_SPEED_LIMIT = 30 * MPH
DEFAULT_WIDTH_M = 3.7
_KINDS = {1: "vehicle", 2: "pedestrian", 3: "bicycle"}
_BIKE_LANE = 3
#: TrafficSignalLaneState.State -> cosim's TL_* codes.
_SIGNALS = {0: TL_UNKNOWN, 1: TL_RED, 2: TL_YELLOW, 3: TL_GREEN, 4: TL_RED, 5: TL_YELLOW, 6: TL_GREEN, 7: TL_RED,
            8: TL_YELLOW}

# message -> fields (name, number, type, repeated, message type); types as in scenario.proto and map.proto. Enums
# are read as int32 (the same varint on the wire), so an enum value newer than this schema stays readable.
_SCHEMA: dict[str, list[tuple[str, int, str, bool, str | None]]] = {
    "MapPoint": [("x", 1, "double", False, None), ("y", 2, "double", False, None), ("z", 3, "double", False, None)],
    "ObjectState": [("center_x", 2, "double", False, None), ("center_y", 3, "double", False, None),
                    ("center_z", 4, "double", False, None), ("length", 5, "float", False, None),
                    ("width", 6, "float", False, None), ("height", 7, "float", False, None),
                    ("heading", 8, "float", False, None), ("velocity_x", 9, "float", False, None),
                    ("velocity_y", 10, "float", False, None), ("valid", 11, "bool", False, None)],
    "Track": [("id", 1, "int32", False, None), ("object_type", 2, "int32", False, None),
              ("states", 3, "message", True, "ObjectState")],
    "TrafficSignalLaneState": [("lane", 1, "int64", False, None), ("state", 2, "int32", False, None),
                               ("stop_point", 3, "message", False, "MapPoint")],
    "DynamicMapState": [("lane_states", 1, "message", True, "TrafficSignalLaneState")],
    "BoundarySegment": [("lane_start_index", 1, "int32", False, None), ("lane_end_index", 2, "int32", False, None),
                        ("boundary_feature_id", 3, "int64", False, None), ("boundary_type", 4, "int32", False, None)],
    "LaneNeighbor": [("feature_id", 1, "int64", False, None), ("self_start_index", 2, "int32", False, None),
                     ("self_end_index", 3, "int32", False, None), ("neighbor_start_index", 4, "int32", False, None),
                     ("neighbor_end_index", 5, "int32", False, None),
                     ("boundaries", 6, "message", True, "BoundarySegment")],
    "LaneCenter": [("speed_limit_mph", 1, "double", False, None), ("type", 2, "int32", False, None),
                   ("interpolating", 3, "bool", False, None), ("polyline", 8, "message", True, "MapPoint"),
                   ("entry_lanes", 9, "int64", True, None), ("exit_lanes", 10, "int64", True, None),
                   ("left_neighbors", 11, "message", True, "LaneNeighbor"),
                   ("right_neighbors", 12, "message", True, "LaneNeighbor"),
                   ("left_boundaries", 13, "message", True, "BoundarySegment"),
                   ("right_boundaries", 14, "message", True, "BoundarySegment")],
    "RoadLine": [("type", 1, "int32", False, None), ("polyline", 2, "message", True, "MapPoint")],
    "RoadEdge": [("type", 1, "int32", False, None), ("polyline", 2, "message", True, "MapPoint")],
    "StopSign": [("lane", 1, "int64", True, None), ("position", 2, "message", False, "MapPoint")],
    "Polygon": [("polygon", 1, "message", True, "MapPoint")],  # Crosswalk, SpeedBump and Driveway alike
    "MapFeature": [("id", 1, "int64", False, None), ("lane", 3, "message", False, "LaneCenter"),
                   ("road_line", 4, "message", False, "RoadLine"), ("road_edge", 5, "message", False, "RoadEdge"),
                   ("stop_sign", 7, "message", False, "StopSign"), ("crosswalk", 8, "message", False, "Polygon"),
                   ("speed_bump", 9, "message", False, "Polygon"), ("driveway", 10, "message", False, "Polygon")],
    "RequiredPrediction": [("track_index", 1, "int32", False, None), ("difficulty", 2, "int32", False, None)],
    "Scenario": [("timestamps_seconds", 1, "double", True, None), ("tracks", 2, "message", True, "Track"),
                 ("objects_of_interest", 4, "int32", True, None), ("scenario_id", 5, "string", False, None),
                 ("sdc_track_index", 6, "int32", False, None),
                 ("dynamic_map_states", 7, "message", True, "DynamicMapState"),
                 ("map_features", 8, "message", True, "MapFeature"), ("current_time_index", 10, "int32", False, None),
                 ("tracks_to_predict", 11, "message", True, "RequiredPrediction")],
}


@lru_cache(maxsize=1)
def _scenario_class():
    """The Scenario message class, built once from :data:`_SCHEMA` (a private descriptor pool, proto2)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    kinds = descriptor_pb2.FieldDescriptorProto
    file = descriptor_pb2.FileDescriptorProto(name="cosim_womd.proto", package="cosim_womd", syntax="proto2")
    for name, fields in _SCHEMA.items():
        message = file.message_type.add(name=name)
        for field_name, number, kind, repeated, type_name in fields:
            field = message.field.add(name=field_name, number=number,
                                      label=kinds.LABEL_REPEATED if repeated else kinds.LABEL_OPTIONAL,
                                      type=getattr(kinds, f"TYPE_{kind.upper()}"))
            if type_name:
                field.type_name = f".cosim_womd.{type_name}"
    pool = descriptor_pool.DescriptorPool()
    pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("cosim_womd.Scenario"))


def _masked_crc(data: bytes) -> int:
    import crc32c

    crc = crc32c.crc32c(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def read_records(path: Path) -> Iterator[bytes]:
    """Every record's payload, both checksums verified (a one-line error naming the record otherwise)."""
    with path.open("rb") as f:
        index = 0
        while True:
            head = f.read(12)
            if not head:
                return
            if len(head) < 12:
                raise CosimError(f"record {index}: truncated header ({len(head)} of 12 bytes)", path)
            length, crc = struct.unpack("<QI", head)
            if _masked_crc(head[:8]) != crc:
                raise CosimError(f"record {index}: length checksum mismatch (not a TFRecord, or corrupt)", path)
            payload = f.read(length)
            tail = f.read(4)
            if len(payload) < length or len(tail) < 4:
                raise CosimError(f"record {index}: truncated ({len(payload)} of {length} bytes)", path)
            if _masked_crc(payload) != struct.unpack("<I", tail)[0]:
                raise CosimError(f"record {index}: payload checksum mismatch (corrupt)", path)
            yield payload
            index += 1


def is_womd(path: Path) -> bool:
    """A file whose first 12 bytes are a TFRecord header with a valid checksum, named like WOMD's shards."""
    if not path.is_file() or ".tfrecord" not in path.name:
        return False
    with path.open("rb") as f:
        head = f.read(12)
    return len(head) == 12 and _masked_crc(head[:8]) == struct.unpack("<I", head[8:])[0]


def convert_womd(path: str | Path) -> list[Scenario]:
    """Every Scenario record of a WOMD ``.tfrecord`` file (the SDC track is the ego)."""
    from google.protobuf.message import DecodeError

    path = Path(path)
    message_class = _scenario_class()
    scenarios = []
    for index, payload in enumerate(read_records(path)):
        proto = message_class()
        try:
            proto.ParseFromString(payload)
        except DecodeError as err:
            raise CosimError(f"record {index}: not a Scenario proto ({err})", path) from None
        scenarios.append(_scenario(proto, path, index))
    if not scenarios:
        raise CosimError("no records", path)
    return scenarios


def _track_arrays(track) -> dict[str, np.ndarray]:
    states = track.states
    return {"x": np.array([s.center_x for s in states]), "y": np.array([s.center_y for s in states]),
            "yaw": np.array([s.heading for s in states]), "vx": np.array([s.velocity_x for s in states]),
            "vy": np.array([s.velocity_y for s in states]), "valid": np.array([s.valid for s in states], dtype=bool),
            "length": np.array([s.length for s in states]), "width": np.array([s.width for s in states])}


def _tracks(ids: list[str], kinds: list[str], rows: list[dict], steps: slice) -> Tracks:
    sizes = [(float(np.median(r["length"][r["valid"]])), float(np.median(r["width"][r["valid"]]))) for r in rows]
    n = len(rows)
    return Tracks(tuple(ids), tuple(kinds), np.array([max(s[0], 0.1) for s in sizes]),
                  np.array([max(s[1], 0.1) for s in sizes]),
                  *(np.array([r[k][steps] for r in rows], dtype=np.float64).reshape(n, -1)
                    for k in ("x", "y", "yaw", "vx", "vy")),
                  np.array([r["valid"][steps] for r in rows], dtype=bool).reshape(n, -1))


def _scenario(proto, path: Path, index: int) -> Scenario:
    where = f"record {index} ({proto.scenario_id or 'no id'})"
    steps = len(proto.timestamps_seconds)
    if not proto.tracks or steps < 2:
        raise CosimError(f"{where}: no tracks or fewer than 2 timestamps", path)
    if not 0 <= proto.sdc_track_index < len(proto.tracks):
        raise CosimError(f"{where}: sdc_track_index {proto.sdc_track_index} is not one of its "
                         f"{len(proto.tracks)} tracks", path)
    dt = float(np.round(np.median(np.diff(np.asarray(proto.timestamps_seconds))), 3))
    if not dt > 0:
        raise CosimError(f"{where}: timestamps do not increase", path)
    rows = []
    for track in proto.tracks:
        arrays = _track_arrays(track)
        if len(arrays["valid"]) != steps:
            raise CosimError(f"{where}: track {track.id} has {len(arrays['valid'])} states for {steps} timestamps",
                             path)
        good = arrays["valid"]
        if not all(np.isfinite(a[good]).all() for a in arrays.values()):
            raise CosimError(f"{where}: track {track.id} has non-finite values at valid steps", path)
        rows.append((str(track.id), _KINDS.get(track.object_type, "static"), arrays))
    now = int(proto.current_time_index)
    ego_row = rows[proto.sdc_track_index]
    valid = ego_row[2]["valid"]
    if not 0 <= now < steps or not valid[now]:
        raise CosimError(f"{where}: the SDC is not valid at the present step {now}", path)
    end = now + int(np.argmin(np.r_[valid[now:], False]))  # the present step up to the SDC's first gap
    future, past = slice(now, end), slice(0, now)
    others = [r for i, r in enumerate(rows) if i != proto.sdc_track_index and r[2]["valid"][future].any()]

    def agent_tracks(steps: slice) -> Tracks:
        if not others:
            return Tracks.empty(steps.stop - steps.start)
        return _tracks([r[0] for r in others], [r[1] for r in others], [r[2] for r in others], steps)

    ego, agents = _tracks(["ego"], ["vehicle"], [ego_row[2]], future), agent_tracks(future)
    history = History(_tracks(["ego"], ["vehicle"], [ego_row[2]], past), agent_tracks(past)) if now > 0 else None
    seen = np.concatenate([np.column_stack([r[2]["x"][future][r[2]["valid"][future]],
                                            r[2]["y"][future][r[2]["valid"][future]]])
                           for r in [ego_row, *others]])
    controlled = {state.lane for step in proto.dynamic_map_states for state in step.lane_states}
    graph = _lane_graph(proto, seen.min(axis=0) - CROP_MARGIN_M, seen.max(axis=0) + CROP_MARGIN_M, controlled,
                        where, path)
    lights = _signals(proto, graph, future, end - now)
    return Scenario(id=proto.scenario_id or f"{path.stem}-{index}", dataset="womd", city="unknown",
                    scenario_type="womd", dt=dt, lane_graph=graph, ego=ego, agents=agents, traffic_lights=lights,
                    history=history,
                    metadata={"source_file": path.name, "record": index, "present_step": now,
                              "objects_of_interest": [int(i) for i in proto.objects_of_interest],
                              "inferred": ["widths (from boundary lines)", "speed limits where missing"]})


def _boundary_sides(centerline: np.ndarray, lane, lines: dict[int, np.ndarray]) -> tuple[np.ndarray, ...]:
    """(left, right): for each centerline point, the nearest point (P, 2) of the boundary line WOMD records beside
    it on that side (the lane's own boundaries, and those it shares with a neighbour, which WOMD stores with the
    neighbour), NaN where no boundary segment covers the point."""
    import shapely

    sides = []
    for boundaries, neighbours in ((lane.left_boundaries, lane.left_neighbors),
                                   (lane.right_boundaries, lane.right_neighbors)):
        nearest = np.full((len(centerline), 2), np.nan)
        for segment in [*(b for n in neighbours for b in n.boundaries), *boundaries]:  # its own boundaries win
            line = lines.get(segment.boundary_feature_id)
            lo, hi = max(segment.lane_start_index, 0), min(segment.lane_end_index, len(centerline) - 1)
            if line is not None and len(line) >= 2 and hi >= lo:
                geometry = shapely.linestrings(line)
                at = shapely.line_locate_point(geometry, shapely.points(centerline[lo:hi + 1]))
                nearest[lo:hi + 1] = shapely.get_coordinates(shapely.line_interpolate_point(geometry, at))
        sides.append(nearest)
    return tuple(sides)


def _width(centerline: np.ndarray, sides: tuple[np.ndarray, ...]) -> float | None:
    """Twice the median distance from the centerline to its boundary lines (each side's median, summed where both
    sides are recorded); None without any."""
    medians = []
    for nearest in sides:
        known = np.isfinite(nearest[:, 0])
        if known.any():
            medians.append(float(np.median(np.linalg.norm(nearest[known] - centerline[known], axis=1))))
    if not medians:
        return None
    return sum(medians) if len(medians) == 2 else 2 * medians[0]


def _outline(centerline: np.ndarray, sides: tuple[np.ndarray, ...]) -> np.ndarray | None:
    """The lane's outline from its boundary lines where a boundary is recorded beside at least half of its points:
    the recorded boundary points; beside a point without one side, the other side's distance mirrored (as
    ScenarioNet does), without either, the lane's half width. None otherwise (the map buffers the centerline)."""
    left, right = sides
    has_left, has_right = np.isfinite(left[:, 0]), np.isfinite(right[:, 0])
    if (has_left | has_right).mean() < 0.5:
        return None
    to_left = np.where(has_left, np.linalg.norm(left - centerline, axis=1), np.nan)
    to_right = np.where(has_right, np.linalg.norm(right - centerline, axis=1), np.nan)
    half = 0.5 * (_width(centerline, sides) or DEFAULT_WIDTH_M)
    to_left, to_right = (np.where(np.isfinite(d), d, np.where(np.isfinite(o), o, half))
                         for d, o in ((to_left, to_right), (to_right, to_left)))
    tangent = unit_tangents(centerline)

    def across(points: np.ndarray, known: np.ndarray) -> np.ndarray:  # a boundary point beside, not ahead / behind
        offset = points - centerline
        cosine = np.abs((offset * tangent).sum(axis=1)) / np.maximum(np.linalg.norm(offset, axis=1), 1e-9)
        return known & (cosine < 0.5)

    return outline_from_sides(
        centerline, np.where(across(left, has_left)[:, None], left, beside(centerline, to_left)),
        np.where(across(right, has_right)[:, None], right, beside(centerline, -to_right)))


def _lane_graph(proto, lo: np.ndarray, hi: np.ndarray, controlled: set[int], where: str, path: Path) -> LaneGraph:
    """Lanes with a point inside [lo, hi] (the recorded positions plus CROP_MARGIN_M), from WOMD's own topology;
    ``controlled``: the lanes signals control (connectors)."""
    lines, lanes, crosswalks = {}, {}, []
    for feature in proto.map_features:
        if feature.HasField("road_line") or feature.HasField("road_edge"):
            line = feature.road_line if feature.HasField("road_line") else feature.road_edge
            lines[feature.id] = np.array([(p.x, p.y) for p in line.polyline]).reshape(-1, 2)
        elif feature.HasField("lane") and feature.lane.type != _BIKE_LANE:
            lanes[feature.id] = feature.lane
        elif feature.HasField("crosswalk"):
            polygon = np.array([(p.x, p.y) for p in feature.crosswalk.polygon]).reshape(-1, 2)
            if len(polygon) >= 3 and ((polygon >= lo) & (polygon <= hi)).all(axis=1).any():
                crosswalks.append(polygon)
    records = []
    for fid, lane in lanes.items():
        raw = np.array([(p.x, p.y) for p in lane.polyline]).reshape(-1, 2)
        if len(raw) < 2 or not np.isfinite(raw).all() or not ((raw >= lo) & (raw <= hi)).all(axis=1).any():
            continue
        records.append(RecordedLane(
            str(fid), raw, lane.speed_limit_mph * MPH if lane.speed_limit_mph > 0 else None,
            tuple(map(str, lane.entry_lanes)), tuple(map(str, lane.exit_lanes)),
            tuple((str(n.feature_id), n.self_end_index - n.self_start_index) for n in lane.left_neighbors),
            tuple((str(n.feature_id), n.self_end_index - n.self_start_index) for n in lane.right_neighbors),
            _width(raw, sides := _boundary_sides(raw, lane, lines)), bool(lane.interpolating),
            _outline(raw, sides)))
    if not records:
        raise CosimError(f"{where}: the map has no lanes near the recorded positions", path)
    return LaneGraph(lanes_from_records(records, {str(c) for c in controlled}, DEFAULT_SPEED_LIMIT, DEFAULT_WIDTH_M),
                     crosswalks=tuple(crosswalks))


def _signals(proto, graph: LaneGraph, future: slice, steps: int) -> TrafficLights | None:
    """The logged signal states of the scenario's steps on connectors (TL_UNKNOWN where a step has none)."""
    by_id = graph.by_id
    per_step: list[dict[str, int]] = []
    for state in list(proto.dynamic_map_states)[future]:
        codes: dict[str, int] = {}
        for lane_state in state.lane_states:
            lane = by_id.get(str(lane_state.lane))
            if lane is not None and lane.is_connector:
                codes[lane.id] = _SIGNALS.get(lane_state.state, TL_UNKNOWN)
        per_step.append(codes)
    lanes = sorted({lane for codes in per_step for lane in codes})
    if not lanes:
        return None
    states = np.full((steps, len(lanes)), TL_UNKNOWN, dtype=np.int8)
    for step, codes in enumerate(per_step[:steps]):
        for column, lane in enumerate(lanes):
            states[step, column] = codes.get(lane, TL_UNKNOWN)
    return TrafficLights(tuple(lanes), states)
