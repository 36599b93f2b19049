"""Reference paths for planners: polylines with arc-length interpolation, and the route centerline search."""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np

from cosim.metrics.map import MetricMap
from cosim.scenario.model import LaneGraph

#: How far a centerline continues straight on past the end of the route (logs end; roads do not).
EXTENSION_M = 150.0


@dataclass(frozen=True)
class Path:
    """A polyline. points (P, 2), heading (P,) unwrapped segment headings, arc (P,) cumulative arc length."""

    points: np.ndarray
    heading: np.ndarray
    arc: np.ndarray

    @staticmethod
    def from_points(points: np.ndarray) -> Path:
        pts = np.asarray(points, dtype=np.float64)
        keep = np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6]
        pts = pts[keep]
        seg = np.diff(pts, axis=0)
        heading = np.unwrap(np.r_[np.arctan2(seg[:, 1], seg[:, 0]), np.arctan2(seg[-1, 1], seg[-1, 0])])
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(seg, axis=1))]
        return Path(pts, heading, arc)

    @property
    def length(self) -> float:
        return float(self.arc[-1])

    def interpolate(self, s: np.ndarray) -> np.ndarray:
        """(..., 3) x, y, heading at arc lengths s (clipped to the path, as PDM's path does)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 1e-5, self.length)
        x = np.interp(s, self.arc, self.points[:, 0])
        y = np.interp(s, self.arc, self.points[:, 1])
        idx = np.clip(np.searchsorted(self.arc, s, side="right") - 1, 0, len(self.arc) - 2)
        return np.stack([x, y, self.heading[idx]], axis=-1)

    def project(self, xy: np.ndarray, margin: float = 15.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc length, signed lateral offset (left positive) and path heading of the nearest points to (..., 2).

        Only segments within ``margin`` of the points' bounding box are searched: exact for every point closer
        than ``margin`` to the path (farther points get the nearest of those segments, at least ``margin`` away).
        """
        xy = np.asarray(xy, dtype=np.float64)
        flat = xy.reshape(-1, 2)
        a, seg = self.points[:-1], np.diff(self.points, axis=0)
        idx = np.arange(len(a))
        if len(flat):
            lo, hi = flat.min(axis=0) - margin, flat.max(axis=0) + margin
            near = np.flatnonzero(np.all((np.maximum(a, a + seg) >= lo) & (np.minimum(a, a + seg) <= hi), axis=1))
            if len(near):
                idx = near
        a, seg = a[idx], seg[idx]
        sq = np.maximum((seg ** 2).sum(axis=1), 1e-12)
        rel = flat[:, None] - a[None]
        t = np.clip((rel * seg[None]).sum(axis=2) / sq, 0.0, 1.0)
        d = np.linalg.norm(rel - t[..., None] * seg[None], axis=2)
        j = np.argmin(d, axis=1)
        rows = np.arange(len(flat))
        index = idx[j]
        s = self.arc[index] + t[rows, j] * np.sqrt(sq[j])
        cross = seg[j, 0] * rel[rows, j, 1] - seg[j, 1] * rel[rows, j, 0]
        lateral = np.sign(cross) * d[rows, j]
        shape = xy.shape[:-1]
        return s.reshape(shape), lateral.reshape(shape), self.heading[index].reshape(shape)

    def offset(self, distance: float) -> Path:
        """The path shifted sideways (left positive), vertex by vertex along heading + pi/2, headings kept."""
        shifted = self.points + distance * np.column_stack([-np.sin(self.heading), np.cos(self.heading)])
        return Path(shifted, self.heading, np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(shifted, axis=0), axis=1))])


def route_lanes(metric_map: MetricMap, route: tuple[str, ...]) -> tuple[list[str], set[int]]:
    """Route roadblocks in order and the lanes belonging to them (PDM plans on whole roadblocks, not lanes)."""
    index = {lane.id: lane.index for lane in metric_map.lanes}
    blocks: list[str] = []
    for lane_id in route:
        if lane_id in index:
            rb = metric_map.lanes[index[lane_id]].roadblock
            if not blocks or blocks[-1] != rb:
                blocks.append(rb)
    allowed = {lane.index for lane in metric_map.lanes if lane.roadblock in set(blocks)}
    return blocks, allowed


def starting_lane(metric_map: MetricMap, allowed: set[int], rear_axle: np.ndarray, heading: float) -> int:
    """The on-route lane holding the rear axle with the smallest heading error (else the nearest on-route lane)."""
    hits = metric_map.hits(rear_axle[None])[0] & allowed
    candidates = hits or allowed or set(range(len(metric_map.lanes)))

    def error(lane: int) -> tuple[float, float]:
        path = Path.from_points(np.asarray(metric_map.lanes[lane].baseline.coords))
        _, lateral, h = path.project(rear_axle)
        return (abs(float((heading - h + np.pi) % (2 * np.pi) - np.pi)) if hits else abs(float(lateral)),
                abs(float(lateral)))

    return min(sorted(candidates), key=error)


def centerline(graph: LaneGraph, metric_map: MetricMap, route: tuple[str, ...], rear_axle: np.ndarray,
               heading: float) -> tuple[Path, list[int]]:
    """PDM's centerline: Dijkstra over successor lanes within the route's roadblocks (cost = baseline length) from
    the starting lane to the last roadblock (or the deepest lane reached), continued straight on past the route."""
    blocks, allowed = route_lanes(metric_map, route)
    start = starting_lane(metric_map, allowed, rear_axle, heading)
    goal_block = blocks[-1] if blocks else metric_map.lanes[start].roadblock
    lanes = metric_map.lanes
    best = {start: 0.0}
    parent: dict[int, int | None] = {start: None}
    depth = {start: 0}
    heap = [(0.0, start)]
    reached = None
    while heap:
        cost, lane = heapq.heappop(heap)
        if cost > best[lane]:
            continue
        if lanes[lane].roadblock == goal_block:
            reached = lane
            break
        for nxt in lanes[lane].outgoing:
            if nxt not in allowed:
                continue
            c = cost + lanes[lane].baseline.length
            if c < best.get(nxt, np.inf):
                best[nxt], parent[nxt], depth[nxt] = c, lane, depth[lane] + 1
                heapq.heappush(heap, (c, nxt))
    if reached is None:  # the deepest lane expanded, cheapest among equals
        reached = max(parent, key=lambda n: (depth[n], -best[n]))
    path = [reached]
    while parent[path[-1]] is not None:
        path.append(parent[path[-1]])
    path.reverse()
    extra = 0.0
    while extra < EXTENSION_M and lanes[path[-1]].outgoing and len(path) < 200:
        nxt = _straightest(metric_map, path[-1])
        path.append(nxt)
        extra += lanes[nxt].baseline.length
    points = np.concatenate([np.asarray(lanes[i].baseline.coords) for i in path])
    return Path.from_points(points), path


def _straightest(metric_map: MetricMap, lane: int) -> int:
    lanes = metric_map.lanes
    end = np.asarray(lanes[lane].baseline.coords)[-2:]
    h0 = np.arctan2(*(end[1] - end[0])[::-1])

    def turn(nxt: int) -> float:
        c = np.asarray(lanes[nxt].baseline.coords)
        pts = c[[0, -1]] if len(c) > 1 else c
        h = np.arctan2(*(pts[-1] - pts[0])[::-1])
        return abs(float((h - h0 + np.pi) % (2 * np.pi) - np.pi))

    return min(lanes[lane].outgoing, key=lambda n: (turn(n), n))
