"""nuPlan's rule-based IDM planner (``--planner idm``), as nuPlan's devkit runs it.

nuPlan's ``IDMPlanner`` (idm_planner.yaml: target velocity 10 m/s, min gap 1 m, headway 1.5 s, a 1.0 m/s^2,
b 3.0 m/s^2, 16 samples of 0.5 s, occupancy radius 40 m):

* path, built once: the starting lane is the first lane of the route's first two roadblocks that holds the ego's
  centre (else the one nearest its footprint); a breadth-first search over outgoing lanes of the route's
  roadblocks looks for a lane of the last roadblock at the depth of the route's length, else takes the longest
  route found; the path is those lanes' centerlines end to end, not extended past them;
* target velocity: the starting lane's speed limit (10 m/s where it has none), or the ego's speed if higher;
* each call: the agents (every kind) whose centre is within 40 m form a static occupancy map (no forecast), with
  the polygons of red-light connectors of the route; 16 times, the ego's path ahead (from its progress on,
  target velocity x 8 s long) is buffered by half its width and joined with its footprint; the nearest occupant
  that touches it (by polygon distance to the footprint) leads at that distance with its speed projected on the
  ego's heading (0 for static objects and red lights, rear length 0), and without one the path's end leads
  (rear length half the ego's length); one forward-Euler IDM step of 0.5 s (exponent 4, acceleration clamped to
  [-b, a], speed floored at 0) moves the ego along the path, where its footprint stands for the next sample.

Output: 17 centre states at 0.5 s (now and 16 samples). Where the route is empty (an importer that writes none),
every lane is a candidate and the search returns its longest route.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Point

from cosim.core.scenario import TL_RED
from cosim.geometry.boxes import box_corners
from cosim.geometry.frames import VehicleGeometry, wrap_angle
from cosim.geometry.map import MetricMap
from cosim.geometry.paths import Path
from cosim.planning.base import Observation, PlannerInit, Trajectory
from cosim.planning.centerline import route_lanes

#: Search depth where the route is empty (nuPlan always has a route).
NO_ROUTE_DEPTH = 30


@dataclass(frozen=True)
class NuPlanIDMParams:
    """nuPlan's idm_planner.yaml."""

    target_velocity: float = 10.0
    min_gap: float = 1.0
    headway: float = 1.5
    accel: float = 1.0
    decel: float = 3.0
    samples: int = 16
    interval: float = 0.5
    occupancy_radius: float = 40.0
    exponent: float = 4.0


class NuPlanIDMPlanner:
    """nuPlan's IDMPlanner on the cosim planner contract (see the module docstring)."""

    name = "idm"

    def __init__(self, init: PlannerInit, geometry: VehicleGeometry, params: NuPlanIDMParams | None = None) -> None:
        self.init = init
        self.geometry = geometry
        self.params = params or NuPlanIDMParams()
        self.map = MetricMap(init.lane_graph)
        self.blocks, allowed = route_lanes(self.map, init.route)
        self.candidates = allowed if self.blocks else set(range(len(self.map.lanes)))
        self._lane_index = {lane.id: lane.index for lane in self.map.lanes}
        self.path: Path | None = None
        self.line: LineString | None = None
        self.lanes: list[int] = []
        self.target_velocity = self.params.target_velocity

    # ------------------------------------------------------------------------------------------- path
    def _footprint(self, x: float, y: float, yaw: float):
        return shapely.Polygon(box_corners(x, y, yaw, self.geometry.length, self.geometry.width))

    def _starting_lane(self, center: np.ndarray) -> int:
        lanes = self.map.lanes
        first_two = [i for block in self.blocks[:2] for i in sorted(self.candidates) if lanes[i].roadblock == block]
        options = first_two or sorted(self.candidates)
        point, footprint = Point(center[0], center[1]), self._footprint(*center[:3])
        best, closest = None, math.inf
        for i in options:
            if lanes[i].polygon.contains(point):
                return i
            distance = lanes[i].polygon.distance(footprint)
            if distance < closest:
                best, closest = i, distance
        return best

    def _breadth_first(self, start: int) -> list[int]:
        """nuPlan's BreadthFirstSearch: the lanes to a lane of the last roadblock at the route's depth, or the
        longest route found."""
        lanes = self.map.lanes
        if self.blocks:
            offset = 1 if len(self.blocks) > 1 and lanes[start].roadblock == self.blocks[1] else 0
            target, target_depth = self.blocks[-1], len(self.blocks[offset:])
        else:
            target, target_depth = None, NO_ROUTE_DEPTH
        queue: deque[int | None] = deque([start, None])
        parent: dict[tuple[int, int], int | None] = {(start, 1): None}
        end, end_depth, depth = start, 1, 1
        while queue:
            current = queue.popleft()
            if depth > target_depth:
                break
            if current is None:
                depth += 1
                queue.append(None)
                if queue[0] is None:
                    break
                continue
            if target is not None and lanes[current].roadblock == target and depth == target_depth:
                end, end_depth = current, depth
                break
            for nxt in lanes[current].outgoing:
                if nxt in self.candidates:
                    queue.append(nxt)
                    parent[(nxt, depth + 1)] = current
                    end, end_depth = nxt, depth + 1
        path = [end]
        while parent[(path[-1], end_depth)] is not None:
            path.append(parent[(path[-1], end_depth)])
            end_depth -= 1
        return path[::-1]

    def _initialize(self, center: np.ndarray) -> None:
        self.lanes = self._breadth_first(self._starting_lane(center))
        points = np.concatenate([np.asarray(self.map.lanes[i].baseline.coords) for i in self.lanes])
        self.path = Path.from_points(points)
        self.line = LineString(self.path.points)
        limit = self.map.lanes[self.lanes[0]].speed_limit or self.params.target_velocity
        self.target_velocity = limit if limit > center[3] else float(center[3])

    # ------------------------------------------------------------------------------------------- planning
    def _occupants(self, obs: Observation, center: np.ndarray) -> tuple[list, np.ndarray, np.ndarray]:
        """(polygons, speeds, headings) of the agents within the occupancy radius and the route's red lights
        (speed 0: static objects and lights do not move)."""
        polygons, speeds, headings = [], [], []
        for k, kind in enumerate(obs.agent_kinds):
            x, y, yaw, speed = obs.agent_states[k]
            if math.hypot(x - center[0], y - center[1]) < self.params.occupancy_radius:
                length, width = obs.agent_sizes[k]
                polygons.append(shapely.Polygon(box_corners(x, y, yaw, length, width)))
                speeds.append(0.0 if kind == "static" else float(speed))
                headings.append(float(yaw))
        for lane_id, state in obs.traffic_lights.items():
            i = self._lane_index.get(lane_id)
            if state == TL_RED and i is not None and i in self.candidates and self.map.lanes[i].is_connector:
                polygons.append(self.map.lanes[i].polygon)
                speeds.append(0.0)
                headings.append(0.0)
        return polygons, np.array(speeds), np.array(headings)

    def _leader(self, progress: float, pose: np.ndarray, polygons, tree, speeds, headings
                ) -> tuple[float, float, float]:
        """(distance, speed along the ego's heading, rear length) of what leads the ego at ``progress``."""
        p, path = self.params, self.path
        end = path.length
        ahead = max(0.0, min(progress, end))
        stop = max(0.0, min(progress + abs(self.target_velocity) * p.samples * p.interval, end))
        piece = None
        if stop > ahead:
            inner = path.points[(path.arc > ahead) & (path.arc < stop)]
            piece = np.vstack([path.interpolate(ahead)[:2], inner, path.interpolate(stop)[:2]])
        footprint = self._footprint(*pose)
        corridor = footprint if piece is None else shapely.union(
            LineString(piece).buffer(self.geometry.width / 2, cap_style="square"), footprint)
        hits = tree.query(corridor, predicate="intersects") if tree is not None else np.zeros(0, dtype=np.int64)
        if len(hits):
            distances = [footprint.distance(polygons[i]) for i in hits]
            nearest = int(hits[int(np.argmin(distances))])
            along = speeds[nearest] * math.cos(wrap_angle(headings[nearest] - pose[2]))
            return float(min(distances)), float(along), 0.0
        return end - progress, 0.0, self.geometry.length / 2

    def plan(self, obs: Observation) -> Trajectory:
        p = self.params
        center = obs.ego_history[-1]
        if self.path is None:
            self._initialize(center)
        polygons, speeds, headings = self._occupants(obs, center)
        tree = shapely.STRtree(polygons) if polygons else None
        progress = float(self.line.project(Point(center[0], center[1])))
        speed = float(center[3])
        pose = np.array(center[:3], dtype=np.float64)
        root = 2.0 * math.sqrt(p.accel * p.decel)
        states = [self._state(progress, speed)]
        for _ in range(p.samples):
            gap_raw, lead_v, lead_rear = self._leader(progress, pose, polygons, tree, speeds, headings)
            s_star = p.min_gap + speed * p.headway + speed * (speed - lead_v) / root
            gap = max(gap_raw - lead_rear, p.min_gap)
            accel = p.accel * (1.0 - (speed / self.target_velocity) ** p.exponent - (s_star / gap) ** 2)
            progress += p.interval * speed
            speed = max(speed + p.interval * min(max(-p.decel, accel), p.accel), 0.0)
            states.append(self._state(progress, speed))
            pose = states[-1][:3]
        return Trajectory(obs.time, p.interval, np.array(states))

    def _state(self, progress: float, speed: float) -> np.ndarray:
        x, y, heading = self.path.interpolate(max(0.0, min(progress, self.path.length)))
        return np.array([x, y, heading, speed])
