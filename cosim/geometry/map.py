"""The map layers nuPlan's metrics query, built from a Scenario's lane graph.

nuPlan reads lanes, lane connectors, roadblocks (lane groups), roadblock connectors, intersections and the drivable
area from its GeoPackage. A lane graph has lanes with centerlines and widths, so:

* lane and connector polygons: the source's own outline where the lane has one (:attr:`Lane.polygon`: sources
  whose lanes tile the road), else the centerline buffered by half the width with flat ends;
* roadblock: a chain of lateral neighbours (one SUMO edge); roadblock connector: the connectors joining the same
  pair of roadblocks;
* intersections: the connected regions covered by connector polygons;
* drivable area: the union of all lane and connector polygons and the scenario's own drivable-area polygons.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon
from shapely.ops import unary_union

from cosim.core.scenario import Lane, LaneGraph
from cosim.geometry.boxes import point_bounds


@dataclass(frozen=True)
class MapLane:
    """A lane or lane connector as the metrics see it."""

    index: int
    id: str
    is_connector: bool
    polygon: Polygon
    baseline: LineString
    speed_limit: float
    roadblock: str
    incoming: tuple[int, ...]
    outgoing: tuple[int, ...]


#: Lanes whose direction differs from a vehicle's heading by this much or more are not taken for its lane where
#: lanes overlap (PDM-Closed's tolerance for its starting roadblock).
HEADING_MATCH_RAD = np.pi / 4


class MetricMap:
    """Lanes, roadblocks, intersections and drivable area of one lane graph, with vectorised point queries."""

    def __init__(self, graph: LaneGraph) -> None:
        lanes = graph.lanes
        pos = {lane.id: i for i, lane in enumerate(lanes)}
        roadblock = _roadblocks(graph)
        self.lanes: tuple[MapLane, ...] = tuple(
            MapLane(
                index=i, id=lane.id, is_connector=lane.is_connector,
                polygon=lane_polygon(lane),
                baseline=LineString(lane.centerline), speed_limit=lane.speed_limit, roadblock=roadblock[lane.id],
                incoming=tuple(pos[p] for p in lane.predecessors), outgoing=tuple(pos[s] for s in lane.successors))
            for i, lane in enumerate(lanes))
        self._polygons = np.array([lane.polygon for lane in self.lanes], dtype=object)
        shapely.prepare(self._polygons)
        self._tree = shapely.STRtree(self._polygons)
        self._bounds = shapely.bounds(self._polygons)  # (L, 4) xmin, ymin, xmax, ymax
        self._is_connector = np.array([lane.is_connector for lane in self.lanes], dtype=bool)
        groups: dict[str, list[Polygon]] = {}
        for lane in self.lanes:
            groups.setdefault(lane.roadblock, []).append(lane.polygon)
        self.roadblock_polygons = {rb: unary_union(polys) for rb, polys in groups.items()}
        for poly in self.roadblock_polygons.values():
            shapely.prepare(poly)
        connectors = [lane.polygon for lane in self.lanes if lane.is_connector]
        merged = unary_union(connectors) if connectors else Polygon()
        self.intersections = shapely.get_parts(merged) if not merged.is_empty else np.array([], dtype=object)
        self.drivable = unary_union([*self._polygons, *(Polygon(p) for p in graph.drivable_areas)])
        shapely.prepare(self.drivable)
        self._intersection_union = merged
        shapely.prepare(self._intersection_union)

    # ------------------------------------------------------------------------------------------- queries
    def hits(self, xy: np.ndarray) -> list[frozenset[int]]:
        """For each of the (K, 2) points, every lane or connector whose polygon contains it."""
        lanes, inside = self.hit_matrix(xy)
        return [frozenset(lanes[row].tolist()) for row in inside]

    def hit_matrix(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lanes (L,), inside (K, L) bool): the lanes near the (K, 2) points and which points each contains.

        Lanes are picked by their bounding boxes, then tested with prepared polygons (fast even for the long,
        finely sampled lanes of curved roads, where a tree query per point is slow).
        """
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if not len(xy):
            return np.zeros(0, dtype=np.int64), np.zeros((0, 0), dtype=bool)
        lo, hi = point_bounds(xy)
        lanes = np.sort(self._tree.query(shapely.box(lo[0], lo[1], hi[0], hi[1])))
        x, y = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])
        inside = np.zeros((len(lanes), len(xy)), dtype=bool)  # lane-major: each lane's row is written at once
        for c, lane in enumerate(lanes):  # only the points in the lane's bounding box can be inside it
            x0, y0, x1, y1 = self._bounds[lane]
            rows = np.flatnonzero((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1))
            inside[c, rows] = shapely.contains_xy(self._polygons[lane], x[rows], y[rows])
        keep = inside.any(axis=1)
        return lanes[keep], inside[keep].T

    def containing_lanes(self, point: np.ndarray, lanes) -> list[int]:
        """Which of ``lanes`` (indices) contain the (2,) point, in increasing order: ``hits`` of one point
        intersected with them, without the tree query (the same bounding-box and polygon tests)."""
        x, y = float(point[0]), float(point[1])
        out = []
        for lane in sorted(set(lanes)):
            x0, y0, x1, y1 = self._bounds[lane]
            if x0 <= x <= x1 and y0 <= y <= y1 and shapely.contains_xy(self._polygons[lane], x, y):
                out.append(int(lane))
        return out

    def containing(self, xy: np.ndarray, hits: list[frozenset[int]], yaw: np.ndarray | None = None
                   ) -> list[tuple[int, ...]]:
        """As nuPlan's ``get_current_route_objects``: one lane containing the point (the nearest centerline where
        lanes overlap), else every lane connector containing it, else nothing.

        yaw: (K,) headings of whatever is at the points; where given and several lanes (not connectors) contain a
        point, only those running within HEADING_MATCH_RAD of it are candidates (when any is), so that a lane
        crossing the one being driven (overlapping lanes of maps that do not mark intersections, e.g. CommonRoad
        2018b) is never taken for it. nuPlan's lanes overlap only as connectors, which this leaves alone.
        """
        out = []
        for p, found in enumerate(hits):
            lanes = [i for i in found if not self._is_connector[i]]
            if len(lanes) > 1:
                point = shapely.points(xy[p])
                if yaw is not None:
                    aligned = [i for i in lanes if self.heading_error(i, xy[p], float(yaw[p])) < HEADING_MATCH_RAD]
                    lanes = aligned or lanes
                lanes = [min(lanes, key=lambda i: self.lanes[i].baseline.distance(point))]
            out.append((lanes[0],) if lanes else tuple(sorted(found)))
        return out

    def heading_error(self, lane: int, point: np.ndarray, yaw: float) -> float:
        """|yaw - the lane's direction where the point projects onto its baseline| in [0, pi]."""
        baseline = self.lanes[lane].baseline
        s = float(shapely.line_locate_point(baseline, shapely.points(point)))
        a, b = (s, s + 0.5) if s + 0.5 <= baseline.length else (max(s - 0.5, 0.0), s)
        p, q = baseline.interpolate(a), baseline.interpolate(b)
        direction = np.arctan2(q.y - p.y, q.x - p.x)
        return float(abs((yaw - direction + np.pi) % (2 * np.pi) - np.pi))

    def roadblocks_containing(self, xy: np.ndarray) -> list[frozenset[str]]:
        """For each of the (K, 2) points, the roadblocks (and roadblock connectors) whose polygon contains it."""
        names = list(self.roadblock_polygons)
        inside = shapely.contains_xy(np.array([self.roadblock_polygons[n] for n in names], dtype=object)[:, None],
                                     xy[None, :, 0], xy[None, :, 1])
        return [frozenset(names[r] for r in np.flatnonzero(inside[:, k])) for k in range(len(xy))]

    def in_drivable_area(self, xy: np.ndarray) -> np.ndarray:
        """(K,) whether each point lies in the drivable area."""
        return shapely.contains_xy(self.drivable, xy[..., 0], xy[..., 1])

    def distance_to_drivable(self, xy: np.ndarray) -> np.ndarray:
        return shapely.distance(self.drivable, shapely.points(xy))

    def in_intersection(self, xy: np.ndarray) -> np.ndarray:
        """(K,) whether each point lies in an intersection (connector) polygon."""
        if self._intersection_union.is_empty:
            return np.zeros(len(xy), dtype=bool)
        return shapely.contains_xy(self._intersection_union, xy[..., 0], xy[..., 1])

    def arc_length(self, lane: int, xy: np.ndarray) -> np.ndarray:
        """Arc length of the projections of (K, 2) points onto a lane's baseline."""
        return shapely.line_locate_point(self.lanes[lane].baseline, shapely.points(xy))


def lane_polygon(lane: Lane) -> Polygon:
    """The lane's own outline where it has a valid one (self-intersections repaired), else its centerline buffered
    by half its width."""
    if lane.polygon is not None:
        outline = Polygon(lane.polygon)
        if not outline.is_valid:
            outline = outline.buffer(0)
        if outline.geom_type == "Polygon" and not outline.is_empty and outline.area > 0:
            return outline
    return LineString(lane.centerline).buffer(lane.width / 2, cap_style="flat")


def _roadblocks(graph: LaneGraph) -> dict[str, str]:
    """Roadblock id per lane: lateral-neighbour chains for lanes; (from, to) roadblock pairs for connectors."""
    parent: dict[str, str] = {}

    def find(a: str) -> str:
        parent.setdefault(a, a)
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for lane in graph.lanes:
        find(lane.id)
        if not lane.is_connector:
            for nb in (lane.left, lane.right):
                if nb is not None and not graph.by_id[nb].is_connector:
                    parent[find(lane.id)] = find(nb)
    out = {lane.id: f"rb:{find(lane.id)}" for lane in graph.lanes if not lane.is_connector}
    for lane in graph.lanes:
        if lane.is_connector:
            src = sorted({out.get(p, p) for p in lane.predecessors})
            dst = sorted({out.get(s, s) for s in lane.successors})
            out[lane.id] = f"rbc:{','.join(src)}>{','.join(dst)}"
    return out
