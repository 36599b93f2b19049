"""The route centerline search of PDM-Closed and the idm-pdm planner (the polyline itself: cosim.geometry.Path)."""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np

from cosim.core.scenario import LaneGraph
from cosim.geometry.map import MetricMap
from cosim.geometry.paths import Path

#: How far a centerline continues straight on past the end of the route (logs end; roads do not).
EXTENSION_M = 150.0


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
    found = route_path(metric_map, blocks, allowed, start)
    return found.path, found.lanes


@dataclass(frozen=True)
class RoutePath:
    """A centerline from one lane: path, its lanes, whether it reaches the route's last roadblock (``completes``),
    and how far along it a vehicle can drive on the route: ``reach`` is the arc where it leaves the route (its last
    route lane's end) where it does not complete, the path's end where it completes but runs into a dead end
    within EXTENSION_M (an acceleration lane at the end of a log's route), inf otherwise."""

    path: Path
    lanes: list[int]
    completes: bool
    reach: float


def route_path(metric_map: MetricMap, blocks: list[str], allowed: set[int], start: int) -> RoutePath:
    """PDM's centerline search from lane ``start`` (see ``centerline``)."""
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
    route_end = float(sum(lanes[i].baseline.length for i in path))
    extra = 0.0
    while extra < EXTENSION_M and lanes[path[-1]].outgoing and len(path) < 200:
        nxt = _straightest(metric_map, path[-1])
        path.append(nxt)
        extra += lanes[nxt].baseline.length
    points = np.concatenate([np.asarray(lanes[i].baseline.coords) for i in path])
    completes = reached is not None and lanes[reached].roadblock == goal_block
    line = Path.from_points(points)
    dead_end = not lanes[path[-1]].outgoing and extra < EXTENSION_M
    reach = (line.length if dead_end else np.inf) if completes else route_end
    return RoutePath(line, path, completes, reach)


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
