"""nuPlan log databases (SQLite) and GeoPackage maps to canonical Scenarios.

Database (one ``.db`` per log; schema in ``shared/specs/nuplan_closed_loop.md`` section 4.1): lidar frames at 20 Hz
are sampled every second frame, giving 0.1-s steps. Scenarios are 15-s windows (151 steps, both ends included)
that start 3 s before a scenario tag (nuPlan's extraction offset) with 2 s of history before them (stored as the
scenario's :class:`~cosim.core.scenario.History`). A frame with several tags takes the greatest type (nuPlan's
MAX(type)); of the tagged frames of one type, a scenario is taken at most every ``min_gap_s`` seconds (15, so that
scenarios of one type do not overlap). A log without tags is cut on a fixed ``stride_s`` with type ``untagged``.
The scenario id is the tag's lidar_pc token (nuPlan's scenario token).

The ego: nuPlan logs the rear axle (``EgoState.build_from_rear_axle``), so the box centre is
:data:`REAR_AXLE_TO_CENTER_M` ahead of it, and the logged local-frame velocity is carried to the centre with the
yaw rate. Boxes: ``lidar_box`` joined with ``track`` and ``category``; vehicle, pedestrian and bicycle are agents,
every other category a static object; sizes are each track's median box. Traffic lights: per step and lane
connector, 'green' 0, 'yellow' 1, 'red' 2, absent or other 3.

Map (``map.gpkg`` of the log's ``map_version``, found under ``--map-root``; section 4.2): read with sqlite3 and
shapely's WKB reader from the GeoPackage blobs; every layer is reprojected (pyproj) from its own spatial reference
to the CRS named by the ``meta`` table's ``projectedCoordSystem``, the frame of the log's poses. Lanes come from
``lanes_polygons`` with their ``baseline_paths``, lane connectors from ``lane_connectors`` (predecessor
``exit_lane_fid``, successor ``entry_lane_fid``), neighbours from the lane group and ``lane_index`` (smaller is
further left), outlines and widths from the lane (connector) polygons (area over centerline length), speed limits
from ``speed_limit_mps`` (:data:`DEFAULT_SPEED_LIMIT` where NaN); crosswalks and the drivable layers are carried
over. Only the part of the map within :data:`~cosim.io.common.CROP_MARGIN_M` of the scenario's recorded positions is
kept.
"""

from __future__ import annotations

import itertools
import json
import math
import sqlite3
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.core.scenario import (
    TL_GREEN,
    TL_RED,
    TL_UNKNOWN,
    TL_YELLOW,
    History,
    Lane,
    LaneGraph,
    Scenario,
    Tracks,
    TrafficLights,
)
from cosim.errors import CosimError, warn
from cosim.geometry.frames import PACIFICA_LENGTH, PACIFICA_REAR_AXLE_TO_CENTER, PACIFICA_WIDTH, along_heading
from cosim.io.common import CROP_MARGIN_M, consistent_lanes, crop_lanes, dedupe, lanes_from_paths, quaternion_yaw

DT = 0.1
FRAME_STRIDE = 2  # 20-Hz lidar frames -> 0.1-s steps
SCENARIO_STEPS = 151  # 15 s, both ends included
HISTORY_STEPS = 20  # 2 s
TAG_OFFSET_STEPS = 30  # a scenario starts 3 s before its tag
#: The Chrysler Pacifica of nuPlan's fleet (its vehicle parameters).
EGO_LENGTH, EGO_WIDTH, REAR_AXLE_TO_CENTER_M = PACIFICA_LENGTH, PACIFICA_WIDTH, PACIFICA_REAR_AXLE_TO_CENTER
#: Lanes without a speed limit in the map (35 mph).
DEFAULT_SPEED_LIMIT = 15.65
DEFAULT_CONNECTOR_WIDTH = 3.5
LEFTHAND_LOCATIONS = ("sg-",)
_TABLES = ("log", "lidar_pc", "ego_pose", "lidar_box", "track", "category", "scenario_tag", "traffic_light_status")
_AGENT_KINDS = {"vehicle": "vehicle", "pedestrian": "pedestrian", "bicycle": "bicycle"}
_TL_CODES = {"green": TL_GREEN, "yellow": TL_YELLOW, "red": TL_RED}
_DRIVABLE_LAYERS = ("road_segments", "intersections", "generic_drivable_areas", "carpark_areas")


def is_nuplan_db(path: Path) -> bool:
    if not (path.is_file() and path.suffix == ".db"):
        return False
    with open(path, "rb") as fh:
        return fh.read(16) == b"SQLite format 3\x00"


# --------------------------------------------------------------------------------------------------- database
@dataclass(frozen=True)
class LogData:
    """One log at 20 Hz: F frames, B boxes (``box_*`` arrays of length B, ``box_frame`` indexing frames)."""

    path: Path
    name: str
    location: str
    map_version: str
    frame_token: tuple[str, ...]  # (F,) hex
    timestamp_us: np.ndarray  # (F,)
    ego: np.ndarray  # (F, 6): rear-axle x, y, yaw, local vx, vy, yaw rate
    box_frame: np.ndarray  # (B,) int
    box_track: tuple[str, ...]  # (B,) hex
    box_category: tuple[str, ...]
    box_state: np.ndarray  # (B, 7): x, y, yaw, vx, vy, length, width
    tags: dict[int, str]  # frame index -> scenario type (the greatest tag)
    lights: list[tuple[int, str, int]]  # (frame, lane connector id, TL code)


def _connect(path: Path) -> sqlite3.Connection:
    if not path.is_file():
        raise CosimError("no such file", path)
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        names = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    except sqlite3.DatabaseError as err:
        raise CosimError(f"not a nuPlan log database: {err}", path) from None
    missing = [t for t in _TABLES if t not in names]
    if missing:
        con.close()
        raise CosimError(f"not a nuPlan log database: missing tables {', '.join(missing)}", path)
    return con


def read_log(path: str | Path) -> LogData:
    """Every frame, box, tag and light status of one nuPlan log database."""
    path = Path(path)
    con = _connect(path)
    try:
        log = con.execute("SELECT location, map_version, logfile FROM log").fetchone()
        if log is None:
            raise CosimError("the log table is empty", path)
        frames = con.execute(
            "SELECT lp.token, lp.timestamp, ep.x, ep.y, ep.qw, ep.qx, ep.qy, ep.qz, ep.vx, ep.vy, ep.angular_rate_z "
            "FROM lidar_pc AS lp JOIN ego_pose AS ep ON ep.token = lp.ego_pose_token ORDER BY lp.timestamp").fetchall()
        if not frames:
            raise CosimError("empty log: no lidar frames with an ego pose", path)
        token = tuple(bytes(f[0]).hex() for f in frames)
        index = {t: i for i, t in enumerate(token)}
        raw = np.array([f[1:] for f in frames], dtype=np.float64)
        ego = np.column_stack([raw[:, 1], raw[:, 2], quaternion_yaw(*raw[:, 3:7].T), raw[:, 7], raw[:, 8],
                               np.nan_to_num(raw[:, 9])])
        boxes = con.execute(
            "SELECT lb.lidar_pc_token, lb.track_token, c.name, lb.x, lb.y, lb.yaw, lb.vx, lb.vy, lb.length, lb.width "
            "FROM lidar_box AS lb JOIN track AS t ON t.token = lb.track_token "
            "JOIN category AS c ON c.token = t.category_token").fetchall()
        frame_of = [index.get(bytes(b[0]).hex()) for b in boxes]
        kept = [b for b, f in zip(boxes, frame_of, strict=True) if f is not None]
        box_frame = np.array([f for f in frame_of if f is not None], dtype=np.int64)
        box_state = np.array([b[3:10] for b in kept], dtype=np.float64).reshape(-1, 7)
        tags: dict[int, str] = {}
        for lp, kind in con.execute("SELECT lidar_pc_token, type FROM scenario_tag"):
            i = index.get(bytes(lp).hex())
            if i is not None and kind:
                tags[i] = max(tags.get(i, ""), str(kind))
        lights = [(index[bytes(lp).hex()], str(cid), _TL_CODES.get(str(status).lower(), TL_UNKNOWN))
                  for lp, cid, status in con.execute(
                      "SELECT lidar_pc_token, lane_connector_id, status FROM traffic_light_status")
                  if bytes(lp).hex() in index]
    except sqlite3.DatabaseError as err:
        raise CosimError(f"corrupt nuPlan log database: {err}", path) from None
    finally:
        con.close()
    if not np.isfinite(ego[:, :5]).all():
        raise CosimError("non-finite ego poses (NaN or inf)", path)
    if len(box_state) and not np.isfinite(box_state[:, :3]).all():
        raise CosimError("non-finite box poses (NaN or inf)", path)
    return LogData(path, str(log[2] or path.stem), str(log[0]), str(log[1]), token, raw[:, 0].astype(np.int64),
                   ego, box_frame, tuple(bytes(b[1]).hex() for b in kept), tuple(str(b[2]) for b in kept),
                   box_state, tags, lights)


def scenario_windows(log: LogData, min_gap_s: float = 15.0, stride_s: float = 15.0) -> list[tuple[int, str, int]]:
    """(first history frame, scenario type, tag frame) of every scenario the log yields, in time order.

    Times come from the frames' timestamps (a dropped frame shifts no window): a window starts 5 s (history and
    lead-in) before its tag frame and must lie within the log.
    """
    t = log.timestamp_us / 1e6
    before_s = DT * (HISTORY_STEPS + TAG_OFFSET_STEPS)
    span_s = DT * (HISTORY_STEPS + SCENARIO_STEPS - 1)
    slack = MAX_FRAME_OFFSET_US / 1e6

    def nearest(time_s: float) -> int:
        right = int(np.clip(np.searchsorted(t, time_s), 1, len(t) - 1))
        return right - 1 if abs(t[right - 1] - time_s) <= abs(t[right] - time_s) else right

    def fits(tag_frame: int) -> bool:
        return t[tag_frame] - before_s >= t[0] - slack and t[tag_frame] - before_s + span_s <= t[-1] + slack

    out: list[tuple[int, str, int]] = []
    if log.tags:
        last_of_type: dict[str, float] = {}
        for frame in sorted(log.tags):
            kind = log.tags[frame]
            if fits(frame) and t[frame] - last_of_type.get(kind, -math.inf) >= min_gap_s:
                out.append((nearest(t[frame] - before_s), kind, frame))
                last_of_type[kind] = t[frame]
    else:
        tags = (nearest(time_s) for time_s in np.arange(t[0] + before_s, t[-1], max(stride_s, DT)))
        out = [(nearest(t[f] - before_s), "untagged", f) for f in dict.fromkeys(tags) if fits(f)]
    return out


#: A step takes the frame nearest its time; one farther than this from it (a dropped frame) voids the window.
MAX_FRAME_OFFSET_US = 25_000


def window_frames(log: LogData, first: int) -> np.ndarray | None:
    """Frame index of every step of the window (history first) starting at frame ``first``: the frame nearest each
    step's time t_first + k dt, by timestamp; None where a step has no frame within MAX_FRAME_OFFSET_US."""
    steps = HISTORY_STEPS + SCENARIO_STEPS
    target = log.timestamp_us[first] + np.round(np.arange(steps) * DT * 1e6).astype(np.int64)
    right = np.clip(np.searchsorted(log.timestamp_us, target), 1, len(log.timestamp_us) - 1)
    nearer_left = np.abs(log.timestamp_us[right - 1] - target) <= np.abs(log.timestamp_us[right] - target)
    frames = np.where(nearer_left, right - 1, right)
    if np.abs(log.timestamp_us[frames] - target).max() > MAX_FRAME_OFFSET_US:
        return None
    return frames


def _window_tracks(log: LogData, frames: np.ndarray) -> tuple[Tracks, Tracks, Tracks, Tracks]:
    """Ego and agents of the window of ``frames`` (history steps first): (ego, agents) x (past, now)."""
    steps = HISTORY_STEPS + SCENARIO_STEPS
    x, y, yaw, vx_l, vy_l, rate = (log.ego[frames, k] for k in range(6))
    cx, cy = along_heading(x, y, yaw, REAR_AXLE_TO_CENTER_M)
    vy_c = vy_l + rate * REAR_AXLE_TO_CENTER_M  # v_centre = v_rear + omega x r
    vx, vy = vx_l * np.cos(yaw) - vy_c * np.sin(yaw), vx_l * np.sin(yaw) + vy_c * np.cos(yaw)
    ego = Tracks(("ego",), ("vehicle",), np.array([EGO_LENGTH]), np.array([EGO_WIDTH]), cx[None], cy[None],
                 yaw[None], vx[None], vy[None], np.ones((1, steps), dtype=bool))
    step_of = np.full(len(log.frame_token), -1)
    step_of[frames] = np.arange(steps)
    sel = np.flatnonzero(step_of[log.box_frame] >= 0)
    in_scenario = sel[step_of[log.box_frame[sel]] >= HISTORY_STEPS]
    ids = list(dict.fromkeys(log.box_track[i] for i in in_scenario))  # agents seen within the 15 s
    row = {t: r for r, t in enumerate(ids)}
    sel = np.array([i for i in sel if log.box_track[i] in row], dtype=np.int64)
    shape = (len(ids), steps)
    arrays = np.zeros((5, *shape))
    valid = np.zeros(shape, dtype=bool)
    sizes: dict[str, list] = {t: [] for t in ids}
    kinds = {}
    for i in sel:
        r, k = row[log.box_track[i]], step_of[log.box_frame[i]]
        arrays[:, r, k] = log.box_state[i, :5]
        valid[r, k] = True
        sizes[log.box_track[i]].append(log.box_state[i, 5:7])
        kinds[log.box_track[i]] = _AGENT_KINDS.get(log.box_category[i], "static")
    arrays[3:] = np.nan_to_num(arrays[3:])  # a network velocity may be missing
    size = np.array([np.median(np.array(sizes[t]), axis=0) for t in ids]).reshape(-1, 2)
    size = np.where(np.isfinite(size) & (size > 0.05), size, 0.5)
    agents = Tracks(tuple(ids), tuple(kinds[t] for t in ids), size[:, 0].copy(), size[:, 1].copy(), *arrays, valid)

    def part(tracks: Tracks, cols: slice) -> Tracks:
        return Tracks(tracks.ids, tracks.types, tracks.length, tracks.width, tracks.x[:, cols], tracks.y[:, cols],
                      tracks.yaw[:, cols], tracks.vx[:, cols], tracks.vy[:, cols], tracks.valid[:, cols])

    past, now = slice(0, HISTORY_STEPS), slice(HISTORY_STEPS, steps)
    return part(ego, past), part(agents, past), part(ego, now), part(agents, now)


# --------------------------------------------------------------------------------------------------- map
def _gpkg_geometry(blob: bytes):
    """The shapely geometry of a GeoPackage geometry blob (header + envelope + WKB)."""
    import shapely

    blob = bytes(blob)
    if blob[:2] != b"GP":
        raise ValueError("not a GeoPackage geometry")
    flags = blob[3]
    envelope = {0: 0, 1: 32, 2: 48, 3: 48, 4: 64}[(flags >> 1) & 0b111]
    return shapely.from_wkb(blob[8 + envelope:])


class GeoPackage:
    """Layers of a GeoPackage read with sqlite3, each geometry reprojected to the map's projected CRS."""

    def __init__(self, path: Path):
        import pyproj

        self.path = path
        if not path.is_file():
            raise CosimError("no such map file", path)
        try:
            self.con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
            self.columns = {r[0]: (r[1], r[2]) for r in self.con.execute(
                "SELECT table_name, column_name, srs_id FROM gpkg_geometry_columns")}
            srs = {r[0]: r[1:] for r in self.con.execute(
                "SELECT srs_id, organization, organization_coordsys_id, definition FROM gpkg_spatial_ref_sys")}
            meta = dict(self.con.execute("SELECT key, value FROM meta").fetchall())
        except sqlite3.DatabaseError as err:
            raise CosimError(f"not a nuPlan GeoPackage map: {err}", path) from None
        if "projectedCoordSystem" not in meta:
            raise CosimError("the meta table has no projectedCoordSystem", path)
        try:
            self.crs = pyproj.CRS.from_user_input(meta["projectedCoordSystem"])
            self._transformers = {}
            for srs_id, (org, code, definition) in srs.items():
                if srs_id <= 0:
                    continue
                source = pyproj.CRS.from_epsg(int(code)) if str(org).upper() == "EPSG" else \
                    pyproj.CRS.from_user_input(definition)
                if source != self.crs:
                    self._transformers[srs_id] = pyproj.Transformer.from_crs(source, self.crs, always_xy=True)
        except pyproj.exceptions.CRSError as err:
            raise CosimError(f"unknown coordinate reference system: {err}", path) from None

    def layer(self, name: str, fields: tuple[str, ...]) -> list[tuple]:
        """Rows (fid, *fields, geometry) of a layer; a missing layer is an error."""
        import shapely

        if name not in self.columns:
            raise CosimError(f"missing layer {name}", self.path)
        geom_column, srs_id = self.columns[name]
        try:
            rows = self.con.execute(f'SELECT fid, {"".join(f"{f}, " for f in fields)}"{geom_column}" '
                                    f'FROM "{name}"').fetchall()
            geoms = [_gpkg_geometry(r[-1]) for r in rows]
        except (sqlite3.DatabaseError, ValueError, KeyError, shapely.errors.GEOSException) as err:
            raise CosimError(f"corrupt layer {name}: {err}", self.path) from None
        transformer = self._transformers.get(srs_id)
        if transformer is not None:
            geoms = [shapely.transform(g, lambda xy, t=transformer: np.column_stack(t.transform(xy[:, 0], xy[:, 1])))
                     for g in geoms]
        return [(*r[:-1], g) for r, g in zip(rows, geoms, strict=True)]

    def close(self) -> None:
        self.con.close()


def find_map(map_root: Path, map_version: str) -> Path:
    """``<map_root>/<location>/<version>/map.gpkg`` as nuPlan lays maps out (version from nuplan-maps-v1.0.json)."""
    version_file = map_root / "nuplan-maps-v1.0.json"
    if version_file.is_file():
        try:
            versions = json.loads(version_file.read_text())
            version = versions.get(map_version, versions).get("version") if isinstance(versions, dict) else None
        except (json.JSONDecodeError, AttributeError):
            version = None
        if version and (map_root / map_version / str(version) / "map.gpkg").is_file():
            return map_root / map_version / str(version) / "map.gpkg"
    hits = sorted((map_root / map_version).glob("**/map.gpkg")) if (map_root / map_version).is_dir() else []
    if not hits:
        raise CosimError(f"no map.gpkg for {map_version} below it", map_root)
    return hits[-1]


def _polygons(geom) -> list[np.ndarray]:
    parts = getattr(geom, "geoms", [geom])
    return [np.asarray(p.exterior.coords)[:, :2] for p in parts if not p.is_empty and p.geom_type == "Polygon"]


def _outline(geom) -> np.ndarray | None:
    """A lane (connector) polygon's exterior (the largest part of a multipolygon), or None."""
    parts = _polygons(geom) if geom is not None else []
    return max(parts, key=len) if parts else None


def read_map(path: str | Path, bounds: tuple[float, float, float, float] | None = None) -> LaneGraph:
    """The lane graph of a nuPlan GeoPackage, limited to lanes within ``bounds`` (xmin, ymin, xmax, ymax)."""
    import shapely

    path = Path(path)
    gpkg = GeoPackage(path)
    try:
        baselines = gpkg.layer("baseline_paths", ("lane_fid", "lane_connector_fid"))
        lane_rows = gpkg.layer("lanes_polygons", ("lane_group_fid", "lane_index", "speed_limit_mps"))
        conn_rows = gpkg.layer("lane_connectors", ("exit_lane_fid", "entry_lane_fid", "speed_limit_mps"))
        conn_polys = {str(r[1]): r[2] for r in gpkg.layer("gen_lane_connectors_scaled_width_polygons",
                                                          ("lane_connector_fid",))}
        crossings = [g for r in gpkg.layer("crosswalks", ()) for g in _polygons(r[-1])]
        drivable = [g for layer in _DRIVABLE_LAYERS for r in gpkg.layer(layer, ()) for g in _polygons(r[-1])]
    finally:
        gpkg.close()
    lane_path = {str(r[1]): r[3] for r in baselines if r[1] is not None}
    conn_path = {str(r[2]): r[3] for r in baselines if r[2] is not None}

    def centerline(geom, what: str) -> np.ndarray:
        if geom is None or geom.geom_type != "LineString":
            raise CosimError(f"{what} has no baseline path", path)
        return dedupe(np.asarray(geom.coords)[:, :2])

    def limit(value) -> float:
        return float(value) if value is not None and math.isfinite(float(value)) and float(value) > 0 \
            else DEFAULT_SPEED_LIMIT

    groups: dict[str, list[tuple[int, str]]] = {}
    for fid, group, lane_index, _, _ in lane_rows:
        groups.setdefault(str(group), []).append((int(lane_index), str(fid)))
    left_of, right_of = {}, {}
    for members in groups.values():
        members.sort()
        for (_, a), (_, b) in itertools.pairwise(members):  # smaller lane_index is further left
            right_of[a], left_of[b] = b, a
    out_of, into = {}, {}
    for fid, exit_lane, entry_lane, _, _ in conn_rows:
        out_of.setdefault(str(exit_lane), []).append(str(fid))
        into.setdefault(str(entry_lane), []).append(str(fid))
    lanes = []
    for fid, _, _, speed, polygon in lane_rows:
        fid = str(fid)
        pts = centerline(lane_path.get(fid), f"lane {fid}")
        length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        width = float(np.clip(polygon.area / max(length, 1e-6), 2.0, 6.0))
        lanes.append(Lane(fid, pts, width, limit(speed), tuple(into.get(fid, ())), tuple(out_of.get(fid, ())),
                          left_of.get(fid), right_of.get(fid), polygon=_outline(polygon)))
    known = {lane.id for lane in lanes}
    for fid, exit_lane, entry_lane, speed, _ in conn_rows:
        fid = str(fid)
        if fid in known:
            raise CosimError(f"lane and lane connector share the id {fid}", path)
        pts = centerline(conn_path.get(fid), f"lane connector {fid}")
        length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        poly = conn_polys.get(fid)
        width = float(np.clip(poly.area / max(length, 1e-6), 2.0, 6.0)) if poly is not None else \
            DEFAULT_CONNECTOR_WIDTH
        lanes.append(Lane(fid, pts, width, limit(speed), (str(exit_lane),), (str(entry_lane),), is_connector=True,
                          polygon=_outline(poly)))
    if bounds is not None:
        box = shapely.box(*bounds)
        lanes = [lane for lane in lanes if shapely.intersects(shapely.LineString(lane.centerline), box)]
        crossings = [c for c in crossings if shapely.intersects(shapely.Polygon(c), box)]
        drivable = [d for d in drivable if shapely.intersects(shapely.Polygon(d), box)]
    if not lanes:
        raise CosimError("no lanes near the log's recorded positions", path)
    return LaneGraph(consistent_lanes(lanes), crosswalks=tuple(crossings), drivable_areas=tuple(drivable))


# --------------------------------------------------------------------------------------------------- convert
def inferred_map(log: LogData) -> LaneGraph:
    """An approximate lane graph from the log's own recorded paths (ego and moving vehicles; see
    :func:`~cosim.io.common.lanes_from_paths` for its limits), for logs whose map is not at hand."""
    e = log.ego[::FRAME_STRIDE]
    paths = [np.column_stack(along_heading(e[:, 0], e[:, 1], e[:, 2], REAR_AXLE_TO_CENTER_M))]
    rows: dict[str, list[int]] = {}
    for i, (track, category) in enumerate(zip(log.box_track, log.box_category, strict=True)):
        if category == "vehicle":
            rows.setdefault(track, []).append(i)
    for idx in rows.values():
        idx = sorted(idx, key=lambda i: log.box_frame[i])
        xy = log.box_state[idx, :2]
        if len(xy) > 1 and np.linalg.norm(np.diff(xy, axis=0), axis=1).sum() > 20.0:
            paths.append(xy)
    return LaneGraph(tuple(lanes_from_paths(paths, DEFAULT_CONNECTOR_WIDTH, DEFAULT_SPEED_LIMIT)))


def convert_nuplan(db_path: str | Path, map_root: str | Path | None, min_gap_s: float = 15.0,
                   stride_s: float = 15.0, infer_map: bool = False) -> list[Scenario]:
    """Every scenario of one nuPlan log (see the module docstring), with the map part around each.

    Without ``map_root``, ``infer_map`` builds an approximate lane graph from the log's recorded paths instead
    (no traffic lights then: they refer to the map's lane connectors).
    """
    db_path = Path(db_path)
    log = read_log(db_path)
    if map_root is None and not infer_map:
        raise CosimError(f"needs the {log.map_version} map: pass --map-root (nuPlan's maps are not bundled with the "
                         "logs), or --infer-map for an approximate lane graph from the recorded paths", db_path)
    windows = scenario_windows(log, min_gap_s, stride_s)
    if not windows:
        raise CosimError(f"the log is too short for one {SCENARIO_STEPS - 1} s scenario with history", db_path)
    cut = []
    for first, kind, tag in windows:
        frames = window_frames(log, first)
        if frames is None:
            t = (log.timestamp_us[first] - log.timestamp_us[0]) / 1e6
            warn(f"the {kind} scenario starting {t:.1f} s into the log is left out: a frame is missing (more than "
                 f"{MAX_FRAME_OFFSET_US / 1e3:g} ms between a step's time and the nearest frame)", db_path)
            continue
        cut.append((frames, kind, tag, *_window_tracks(log, frames)))
    if not cut:
        raise CosimError("every scenario window of the log has missing frames", db_path)
    margin = CROP_MARGIN_M
    xs = np.concatenate([np.r_[c[5].x.ravel(), c[6].x[c[6].valid]] for c in cut])
    ys = np.concatenate([np.r_[c[5].y.ravel(), c[6].y[c[6].valid]] for c in cut])
    if map_root is not None:
        whole = read_map(find_map(Path(map_root), log.map_version),
                         (xs.min() - margin, ys.min() - margin, xs.max() + margin, ys.max() + margin))
    else:
        whole = inferred_map(log)
    scenarios = []
    for window, kind, tag, past_ego, past_agents, ego, agents in cut:
        lanes = crop_lanes(list(whole.lanes), [ego, agents])
        graph = LaneGraph(lanes, whole.crosswalks, whole.drivable_areas)
        frames = window[HISTORY_STEPS:]
        step_of = {int(f): k for k, f in enumerate(frames)}
        lane_ids = {lane.id for lane in lanes}
        seen = sorted({cid for f, cid, _ in log.lights if f in step_of and cid in lane_ids})
        lights = None
        if seen:
            column = {cid: j for j, cid in enumerate(seen)}
            states = np.full((SCENARIO_STEPS, len(seen)), TL_UNKNOWN, dtype=np.int8)
            for f, cid, code in log.lights:
                if f in step_of and cid in column:
                    states[step_of[f], column[cid]] = code
            lights = TrafficLights(tuple(seen), states)
        scenarios.append(Scenario(
            id=log.frame_token[tag], dataset="nuplan", city=log.location, scenario_type=kind, dt=DT,
            lane_graph=graph, ego=ego, agents=agents, traffic_lights=lights,
            lefthand=log.location.startswith(LEFTHAND_LOCATIONS), history=History(past_ego, past_agents),
            metadata={"log": log.name, "map_version": log.map_version, "source_file": db_path.name,
                      "map": "GeoPackage" if map_root is not None else "inferred from the recorded paths",
                      "start_timestamp_us": int(log.timestamp_us[frames[0]]), "tag_lidar_pc": log.frame_token[tag]}))
    return scenarios
