"""Argoverse 2 to canonical Scenarios: motion-forecasting scenarios and sensor-dataset logs.

Forecasting (``scenario_<id>.parquet`` + ``log_map_archive_<id>.json``): tracks in the city frame at 10 Hz; the
recorded AV (track ``AV``) is the ego. The format carries no object sizes, so each type gets the documented
:data:`DEFAULT_SIZES` (length, width); the ``static``, ``background``, ``construction``, ``riderless_bicycle`` and
``unknown`` types become static objects.

Sensor logs (``annotations.feather`` + ``city_SE3_egovehicle.feather`` + ``map/log_map_archive_*.json``): cuboids
are annotated in the ego frame at each lidar sweep (~10 Hz) and are moved to the city frame with the ego pose at the
sweep's time (interpolated from the ~170 Hz poses); velocities are central differences. The ego-vehicle frame's
origin is the rear axle, so the ego's box centre is :data:`EGO_REAR_AXLE_TO_CENTER_M` ahead of it.

Maps: VEHICLE and BUS lane segments become lanes (BIKE lanes are left out), intersection segments become connectors,
centerlines are averaged from the two boundaries where missing (the sensor-log maps), the width is the median
boundary distance, the outline the two boundaries themselves. AV2 maps have no speed limits: every lane gets
:data:`DEFAULT_SPEED_LIMIT`. Neighbours are kept where they drive the same way; drivable areas and pedestrian
crossings are carried over.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from cosim.core.scenario import Lane, LaneGraph, Scenario, Tracks
from cosim.errors import CosimError
from cosim.geometry.frames import along_heading
from cosim.io.common import angle_diff, centerline_from_bounds, consistent_lanes, dedupe, velocity_from_positions

DT = 0.1
#: AV2 maps carry no speed limits; 35 mph, a common urban US limit, stands in for them.
DEFAULT_SPEED_LIMIT = 15.65
#: Box sizes (length, width) in metres per forecasting object type, which has none of its own.
DEFAULT_SIZES = {"vehicle": (4.7, 1.9), "bus": (12.0, 2.6), "motorcyclist": (2.2, 0.8), "cyclist": (1.8, 0.7),
                 "pedestrian": (0.6, 0.6), "static": (1.0, 1.0)}
#: The AV2 fleet's Ford Fusion Hybrid: length, width, and the distance from the rear axle to the box centre.
EGO_SIZE = (4.87, 1.85)
EGO_REAR_AXLE_TO_CENTER_M = 1.39
_FORECAST_KINDS = {"vehicle": "vehicle", "bus": "vehicle", "motorcyclist": "vehicle", "cyclist": "bicycle",
                   "pedestrian": "pedestrian"}
_SENSOR_KINDS = {
    **dict.fromkeys(("REGULAR_VEHICLE", "LARGE_VEHICLE", "BUS", "BOX_TRUCK", "TRUCK", "TRUCK_CAB", "VEHICULAR_TRAILER",
                     "SCHOOL_BUS", "ARTICULATED_BUS", "MOTORCYCLE", "MOTORCYCLIST", "RAILED_VEHICLE"), "vehicle"),
    **dict.fromkeys(("PEDESTRIAN", "STROLLER", "WHEELCHAIR", "OFFICIAL_SIGNALER"), "pedestrian"),
    **dict.fromkeys(("BICYCLIST", "WHEELED_RIDER"), "bicycle"),
}
_CITY_CODES = {"PIT": "pittsburgh", "ATX": "austin", "WDC": "washington-dc", "MIA": "miami", "PAO": "palo-alto",
               "DTW": "detroit"}
_FORECAST_COLUMNS = ("track_id", "object_type", "timestep", "position_x", "position_y", "heading", "velocity_x",
                     "velocity_y", "scenario_id", "city")


def is_forecasting(path: Path) -> bool:
    return path.is_dir() and any(path.glob("scenario_*.parquet"))


def is_sensor_log(path: Path) -> bool:
    return path.is_dir() and all((path / name).is_file() for name in ("annotations.feather",
                                                                        "city_SE3_egovehicle.feather"))


# --------------------------------------------------------------------------------------------------- tables
def _read_table(path: Path, columns, kind: str) -> dict[str, np.ndarray]:
    import pyarrow as pa
    import pyarrow.feather as feather
    import pyarrow.parquet as parquet

    try:
        table = parquet.read_table(path) if kind == "parquet" else feather.read_table(path)
    except FileNotFoundError:
        raise CosimError("no such file", path) from None
    except (pa.ArrowException, OSError) as err:
        raise CosimError(f"unreadable {kind} file: {str(err).splitlines()[0]}", path) from None
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        raise CosimError(f"missing columns {', '.join(missing)}", path)
    return {c: table.column(c).to_numpy(zero_copy_only=False) for c in columns}


def _map_json(path: Path) -> dict:
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise CosimError("no such file", path) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CosimError(f"corrupt map JSON: {err}", path) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("lane_segments"), dict):
        raise CosimError("not an Argoverse 2 map (no lane_segments)", path)
    return doc


def _xy(points) -> np.ndarray:
    return np.array([[float(p["x"]), float(p["y"])] for p in points], dtype=np.float64)


def load_map(path: Path) -> LaneGraph:
    """The lane graph of an AV2 ``log_map_archive_*.json``."""
    doc = _map_json(path)
    lanes: list[Lane] = []
    try:
        segments = {str(k): v for k, v in doc["lane_segments"].items() if v.get("lane_type") in ("VEHICLE", "BUS")}
        centerlines, widths, outlines = {}, {}, {}
        for seg_id, seg in segments.items():
            left, right = dedupe(_xy(seg["left_lane_boundary"])), dedupe(_xy(seg["right_lane_boundary"]))
            if len(left) < 2 or len(right) < 2:
                raise CosimError(f"lane segment {seg_id} has a boundary with fewer than two points", path)
            center, width = centerline_from_bounds(left, right)
            outlines[seg_id] = np.vstack([left, right[::-1]])
            if seg.get("centerline"):
                given = dedupe(_xy(seg["centerline"]))
                center = given if len(given) >= 2 else center
            centerlines[seg_id], widths[seg_id] = center, width
        direction = {k: math.atan2(*(c[-1] - c[0])[::-1]) for k, c in centerlines.items()}

        def same_way(other, seg_id: str) -> str | None:
            """The neighbour id where it is a vehicle lane driving the same way (AV2 links opposite lanes too)."""
            other = None if other is None else str(other)
            if other not in centerlines or angle_diff(direction[other], direction[seg_id]) >= math.pi / 3:
                return None
            return other

        for seg_id, seg in segments.items():
            lanes.append(Lane(seg_id, centerlines[seg_id], max(widths[seg_id], 1.5), DEFAULT_SPEED_LIMIT,
                              tuple(str(p) for p in seg.get("predecessors") or ()),
                              tuple(str(s) for s in seg.get("successors") or ()),
                              same_way(seg.get("left_neighbor_id"), seg_id),
                              same_way(seg.get("right_neighbor_id"), seg_id), bool(seg.get("is_intersection")),
                              outlines[seg_id]))
        drivable = tuple(dedupe(_xy(a["area_boundary"])) for a in doc.get("drivable_areas", {}).values())
        crossings = tuple(np.vstack([_xy(c["edge1"]), _xy(c["edge2"])[::-1]])
                          for c in doc.get("pedestrian_crossings", {}).values())
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise CosimError(f"malformed map: {type(err).__name__}: {err}", path) from None
    if not lanes:
        raise CosimError("the map has no vehicle lanes", path)
    return LaneGraph(consistent_lanes(lanes), crosswalks=crossings, drivable_areas=drivable)


def _one(folder: Path, pattern: str) -> Path:
    hits = sorted(folder.glob(pattern))
    if not hits:
        raise CosimError(f"no {pattern} in the folder", folder)
    return hits[0]


def _tracks(ids, kinds, sizes, x, y, yaw, vx, vy, valid) -> Tracks:
    return Tracks(tuple(ids), tuple(kinds), np.array([s[0] for s in sizes], dtype=np.float64),
                  np.array([s[1] for s in sizes], dtype=np.float64), x, y, yaw, vx, vy, valid)


def _check_finite(path: Path, *arrays) -> None:
    for arr in arrays:
        if not np.isfinite(arr).all():
            raise CosimError("non-finite values (NaN or inf) in the track data", path)


# --------------------------------------------------------------------------------------------------- forecasting
def convert_forecasting(folder: str | Path) -> Scenario:
    """One AV2 motion-forecasting scenario folder (parquet + map JSON) as a Scenario."""
    folder = Path(folder)
    parquet_path = _one(folder, "scenario_*.parquet")
    table = _read_table(parquet_path, _FORECAST_COLUMNS, "parquet")
    graph = load_map(_one(folder, "log_map_archive_*.json"))
    steps_all = table["timestep"].astype(np.int64)
    if not len(steps_all):
        raise CosimError("empty scenario: no track rows", parquet_path)
    _check_finite(parquet_path, table["position_x"], table["position_y"], table["heading"])
    track_ids = table["track_id"].astype(str)
    if "AV" not in set(track_ids):
        raise CosimError("no AV track to take as the ego", parquet_path)
    steps = int(steps_all.max()) + 1
    order = list(dict.fromkeys(track_ids))
    row_of = {t: i for i, t in enumerate(order)}
    rows = np.array([row_of[t] for t in track_ids])
    shape = (len(order), steps)
    arrays = {name: np.zeros(shape) for name in ("x", "y", "yaw", "vx", "vy")}
    valid = np.zeros(shape, dtype=bool)
    for name, column in (("x", "position_x"), ("y", "position_y"), ("yaw", "heading"), ("vx", "velocity_x"),
                         ("vy", "velocity_y")):
        arrays[name][rows, steps_all] = table[column]
    valid[rows, steps_all] = True
    types = {t: str(k) for t, k in zip(track_ids, table["object_type"], strict=True)}
    ego_row = row_of["AV"]
    if not valid[ego_row].all():
        present = np.flatnonzero(valid[ego_row])
        steps = int(present[-1]) + 1
        if not valid[ego_row, :steps].all():
            raise CosimError("the AV track has gaps", parquet_path)
    cols = slice(0, steps)
    ego = _tracks(["ego"], ["vehicle"], [EGO_SIZE], *(arrays[k][[ego_row], cols] for k in ("x", "y", "yaw", "vx",
                                                                                             "vy")),
                  valid[[ego_row], cols])
    others = [i for i, t in enumerate(order) if t != "AV" and valid[i, cols].any()]
    kinds = [_FORECAST_KINDS.get(types[order[i]], "static") for i in others]
    sizes = [DEFAULT_SIZES.get(types[order[i]], DEFAULT_SIZES["static"]) for i in others]
    agents = _tracks([order[i] for i in others], kinds, sizes,
                     *(arrays[k][others, cols] for k in ("x", "y", "yaw", "vx", "vy")), valid[others, cols])
    scenario_id = str(table["scenario_id"][0])
    return Scenario(id=scenario_id, dataset="argoverse2", city=str(table["city"][0]),
                    scenario_type="av2_forecasting", dt=DT, lane_graph=graph, ego=ego, agents=agents,
                    metadata={"source": str(folder.name), "split": folder.parent.name, "steps_in_file": int(
                        steps_all.max()) + 1, "sizes": "per-type defaults (the forecasting format has none)"})


# --------------------------------------------------------------------------------------------------- sensor logs
def _rotation(qw, qx, qy, qz) -> np.ndarray:
    """(..., 3, 3) rotation matrices of unit quaternions."""
    return np.stack([
        np.stack([1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)], -1),
        np.stack([2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)], -1),
        np.stack([2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)], -1),
    ], -2)


def convert_sensor_log(folder: str | Path) -> Scenario:
    """One AV2 sensor-dataset log folder as a Scenario (annotations moved from the ego frame to the city frame)."""
    folder = Path(folder)
    ann_path, pose_path = folder / "annotations.feather", folder / "city_SE3_egovehicle.feather"
    quat = ("qw", "qx", "qy", "qz")
    ann = _read_table(ann_path, ("timestamp_ns", "track_uuid", "category", "length_m", "width_m", *quat, "tx_m",
                                 "ty_m", "tz_m"), "feather")
    pose = _read_table(pose_path, ("timestamp_ns", *quat, "tx_m", "ty_m", "tz_m"), "feather")
    map_path = _one(folder / "map", "log_map_archive_*.json")
    graph = load_map(map_path)
    if not len(ann["timestamp_ns"]) or not len(pose["timestamp_ns"]):
        raise CosimError("empty log: no annotations or no ego poses", folder)
    _check_finite(ann_path, *(ann[k] for k in (*quat, "tx_m", "ty_m", "length_m", "width_m")))
    _check_finite(pose_path, *(pose[k] for k in (*quat, "tx_m", "ty_m", "tz_m")))
    sweeps = np.unique(ann["timestamp_ns"])
    t_pose = pose["timestamp_ns"]
    order = np.argsort(t_pose)
    t_pose = t_pose[order]
    if sweeps[0] < t_pose[0] or sweeps[-1] > t_pose[-1]:
        raise CosimError("annotation sweeps outside the ego-pose time range", folder)
    # ego pose at each sweep: the nearest pose sample (~6 ms apart) for the rotation, interpolated translation
    nearest = order[np.clip(np.searchsorted(t_pose, sweeps), 0, len(t_pose) - 1)]
    rot_ego = _rotation(*(pose[k][nearest] for k in quat))  # (T, 3, 3)
    trans_ego = np.stack([np.interp(sweeps, t_pose, pose[k][order]) for k in ("tx_m", "ty_m", "tz_m")], -1)
    ego_yaw = np.arctan2(rot_ego[:, 1, 0], rot_ego[:, 0, 0])
    ego_x, ego_y = along_heading(trans_ego[:, 0], trans_ego[:, 1], ego_yaw, EGO_REAR_AXLE_TO_CENTER_M)

    step = np.searchsorted(sweeps, ann["timestamp_ns"])
    uuids = ann["track_uuid"].astype(str)
    order_ids = list(dict.fromkeys(uuids))
    row_of = {t: i for i, t in enumerate(order_ids)}
    rows = np.array([row_of[t] for t in uuids])
    local = np.stack([ann["tx_m"], ann["ty_m"], ann["tz_m"]], -1)
    world = np.einsum("nij,nj->ni", rot_ego[step], local) + trans_ego[step]
    rot_box = np.einsum("nij,njk->nik", rot_ego[step], _rotation(*(ann[k] for k in quat)))
    shape = (len(order_ids), len(sweeps))
    x, y, yaw = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    valid = np.zeros(shape, dtype=bool)
    x[rows, step], y[rows, step] = world[:, 0], world[:, 1]
    yaw[rows, step] = np.arctan2(rot_box[:, 1, 0], rot_box[:, 0, 0])
    valid[rows, step] = True
    vx, vy = velocity_from_positions(x, y, valid, DT)
    category = {t: str(c) for t, c in zip(uuids, ann["category"], strict=True)}
    sizes = {}
    for t, length, width in zip(uuids, ann["length_m"], ann["width_m"], strict=True):
        sizes.setdefault(t, []).append((length, width))
    ego_vx, ego_vy = velocity_from_positions(ego_x[None], ego_y[None], np.ones((1, len(sweeps)), bool), DT)
    ego = _tracks(["ego"], ["vehicle"], [EGO_SIZE], ego_x[None], ego_y[None], ego_yaw[None], ego_vx, ego_vy,
                  np.ones((1, len(sweeps)), dtype=bool))
    kinds = [_SENSOR_KINDS.get(category[t], "static") for t in order_ids]
    agents = _tracks(order_ids, kinds, [tuple(np.median(np.array(sizes[t]), axis=0)) for t in order_ids],
                     x, y, yaw, vx, vy, valid)
    city_code = map_path.name.split("____")[-1].split("_")[0] if "____" in map_path.name else ""
    dt_real = float(np.median(np.diff(sweeps))) / 1e9
    return Scenario(id=folder.name, dataset="argoverse2", city=_CITY_CODES.get(city_code, city_code or "unknown"),
                    scenario_type="av2_sensor", dt=DT, lane_graph=graph, ego=ego, agents=agents,
                    metadata={"source": folder.name, "sweep_period_s": round(dt_real, 6),
                              "categories": sorted(set(category.values()))})
