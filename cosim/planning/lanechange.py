"""Lane-change proposals (``--lane-change on``): besides PDM-Closed's 15 proposals along the current lane's
centerline, 5 more (PDM's target speeds) along each neighbouring lane of the route, joined by a smooth lateral
transition that starts now, and, where the route needs the lane change, 5 whose transition starts a little ahead
(``delay_m``: the fallback for a gap that is not there yet), so that the scorer, and with AdaptiveDriver the
reactive world, decides when a gap is safe.

Progress is measured along each proposal's own lane (the neighbour's centerline for a lane change). Where a lane
beside reaches farther along the route than the ego's (the route leaves the ego's lane at an exit, or the ego's
lane is an acceleration lane that ends), the proposals staying in the ego's lane have their scores scaled down
from 1 to MIN_STAY_FACTOR over the last URGENCY_M metres before LANE_CHANGE_M per lane change still needed ahead
of the point where the lane's reach ends: the route's lane change wins as the lane's end nears whenever its own
score (collisions, TTC, drivable area: the world model's verdict on the gap) is more than that factor of
staying's, and staying keeps PDM's ordering of its proposals (no ties that would pick the slowest). A lane change
the route does not need (overtaking) must beat staying by OVERTAKE_MARGIN of the score, so that the planner does
not weave between equal lanes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cosim.core.scenario import LaneGraph
from cosim.geometry.map import MetricMap
from cosim.geometry.paths import Path
from cosim.planning.centerline import RoutePath, route_path

LANE_CHANGE_M = 30.0
URGENCY_M = 100.0
MIN_STAY_FACTOR = 0.5
#: The lateral transition takes max(MIN_TRANSITION_M, TRANSITION_S x the current speed): long enough for nuPlan's
#: LQR tracker to follow without overshooting into the next lane (3 s overshot by 0.6 m at 12 m/s).
TRANSITION_S = 4.0
MIN_TRANSITION_M = 20.0
#: Where the ego's lane ends or leaves the route (an acceleration lane, an exit), the transition is also no longer
#: than the room left: it ends where the ego's front bumper reaches the lane's end (a transition past it puts the
#: ego's box beside the lane's end, off the road, so every lane change scores 0 there and the ego stops at the end of
#: an on-ramp: BOS-merge-s7-00157), but at least this long (m).
MIN_ROOM_TRANSITION_M = 5.0
#: Besides the lane change that starts now, where the route needs it, one that first drives on in the ego's lane for
#: DELAY_S of driving at the current speed (at least MIN_DELAY_M), at the same target speeds: its slower proposals
#: let a vehicle beside the ego pass and move in behind it, which none that starts now can (on a dense on-ramp they
#: all enter beside the same car, and the ego kept pace with the main line until the ramp ran out:
#: OSL-merge-s2-00101). Only the fallback: scored 0 wherever a lane change into the same lane that starts now scores.
DELAY_S = 2.0
MIN_DELAY_M = 10.0
OVERTAKE_MARGIN = 0.05


@dataclass(frozen=True)
class LaneOption:
    """A lane the ego may drive in now: its route path and how many lane changes from it the route still needs
    (to the nearest lane beside it that reaches farthest along the route: ``RoutePath.reach``)."""

    lane: int
    route: RoutePath
    hops: int

    def factor(self, rear_axle: np.ndarray) -> float:
        """The score factor of driving on in this lane from ``rear_axle`` (see the module docstring): 1 where no
        lane change would help (hops 0: this lane reaches as far along the route as any beside it)."""
        if not self.hops:
            return 1.0
        arc = float(self.route.path.project(rear_axle[:2])[0])
        left = (self.route.reach - LANE_CHANGE_M * self.hops - arc) / URGENCY_M
        return MIN_STAY_FACTOR + (1.0 - MIN_STAY_FACTOR) * float(np.clip(left, 0.0, 1.0))


class LaneOptions:
    """The lanes beside the ego's, per roadblock, with their route paths (cached per lane)."""

    def __init__(self, graph: LaneGraph, metric_map: MetricMap, blocks: list[str], allowed: set[int]) -> None:
        self.graph, self.map, self.blocks, self.allowed = graph, metric_map, blocks, allowed
        self._index = {lane.id: lane.index for lane in metric_map.lanes}
        self._paths: dict[int, RoutePath] = {}

    def route(self, lane: int) -> RoutePath:
        if lane not in self._paths:
            self._paths[lane] = route_path(self.map, self.blocks, self.allowed, lane)
        return self._paths[lane]

    def around(self, current: int) -> tuple[LaneOption, list[LaneOption]]:
        """The current lane's option and its left and right neighbours' (those on the route)."""
        chain = [current]
        for side in ("left", "right"):
            lane = current
            while True:
                nxt = getattr(self.graph.by_id[self.map.lanes[lane].id], side)
                if nxt is None or self._index.get(nxt) not in self.allowed or self._index[nxt] in chain:
                    break
                lane = self._index[nxt]
                chain.insert(0, lane) if side == "left" else chain.append(lane)
        reach = [self.route(lane).reach for lane in chain]
        best = max(reach)
        completing = [k for k, r in enumerate(reach) if r >= best - 1.0] if best > 0 else []
        me = chain.index(current)

        def option(k: int) -> LaneOption:
            hops = min((abs(k - c) for c in completing), default=0)
            return LaneOption(chain[k], self.route(chain[k]), hops)

        return option(me), [option(k) for k in (me - 1, me + 1) if 0 <= k < len(chain)]


def delay_m(speed: float) -> float:
    """How far ahead of the ego a delayed lane change begins its transition (m): DELAY_S of driving at ``speed``,
    at least MIN_DELAY_M."""
    return max(MIN_DELAY_M, DELAY_S * speed)


def transition_path(target: Path, rear_axle: np.ndarray, speed: float, room: float = np.inf,
                    delay: float = 0.0) -> Path:
    """The target lane's centerline at the ego's lateral offset from it for ``delay`` m (driving on in the ego's
    lane), then blending the offset to 0 over the transition (a quintic smootherstep in arc length: no curvature
    jump at either end), then the centerline.

    The transition takes max(MIN_TRANSITION_M, TRANSITION_S x speed), or what ``room`` (the distance the rear axle
    can drive before the front bumper reaches the end of the ego's lane, where it ends) leaves after the delay where
    that is shorter, but at least MIN_ROOM_TRANSITION_M."""
    s0, d0, _ = target.project(rear_axle[:2])
    s0, d0 = float(s0), float(d0)
    length = max(min(max(MIN_TRANSITION_M, TRANSITION_S * speed), room - delay), MIN_ROOM_TRANSITION_M)
    start = s0 + delay
    s = np.arange(max(s0 - 5.0, 1e-5), min(start + length, target.length), 1.0)
    u = np.clip((s - start) / length, 0.0, 1.0)
    offset = d0 * (1.0 - u ** 3 * (10 - 15 * u + 6 * u ** 2))
    pose = target.interpolate(s)
    blended = pose[:, :2] + offset[:, None] * np.column_stack([-np.sin(pose[:, 2]), np.cos(pose[:, 2])])
    rest = target.points[target.arc > start + length]
    return Path.from_points(np.vstack([blended, rest]) if len(rest) else blended)
