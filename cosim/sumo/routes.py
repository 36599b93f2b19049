"""Logged paths to SUMO routes: map matching, departure states and the route file.

Map matching is a Viterbi search over the lanes near a track: the emission cost of a lane at a step is the distance
to its centerline plus a heading penalty, the transition cost is zero for staying, small for moving to a successor or
a lateral neighbour, and large otherwise. The matched lane sequence, with gaps bridged by the shortest path through
the lane graph, becomes the SUMO edge list.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from cosim.agents.params import IDMParams
from cosim.errors import CosimError
from cosim.fileio import atomic_write_text
from cosim.scenario.model import LaneGraph, Scenario, Tracks
from cosim.sumo.network import SumoNetwork

HEADING_WEIGHT_M_PER_RAD = 3.0
MAX_MATCH_DISTANCE_M = 4.0
ROUTE_EXTENSION_M = 150.0
_STAY, _NEXT, _SIDE = 0.0, 0.5, 1.5
MAX_TRANSITION = 25.0
MAX_CANDIDATES = 24


@dataclass(frozen=True)
class LaneIndex:
    """All lane segments of a lane graph as flat arrays (S segments, stored lane by lane) for vectorised projection.

    transitions: per lane index, the Viterbi cost of moving to each lane reachable in one step (sparse, so that maps
    with thousands of lanes stay small); staying costs 0 and every other move MAX_TRANSITION.
    """

    lane_ids: tuple[str, ...]
    seg_lane: np.ndarray  # (S,) int index into lane_ids
    seg_start: np.ndarray  # (S, 2)
    seg_vec: np.ndarray  # (S, 2)
    seg_s0: np.ndarray  # (S,) arc length of the segment start within its lane
    seg_heading: np.ndarray  # (S,)
    seg_lo: np.ndarray  # (S, 2) bounding-box corners of each segment
    seg_hi: np.ndarray  # (S, 2)
    transitions: tuple[dict[int, float], ...]

    @staticmethod
    def build(graph: LaneGraph) -> LaneIndex:
        lanes = graph.lanes
        ids = tuple(lane.id for lane in lanes)
        pos = {lane_id: i for i, lane_id in enumerate(ids)}
        starts, vecs, s0s, owner = [], [], [], []
        transitions = []
        for i, lane in enumerate(lanes):
            pts = lane.centerline
            vec = np.diff(pts, axis=0)
            seg_len = np.linalg.norm(vec, axis=1)
            starts.append(pts[:-1])
            vecs.append(vec)
            s0s.append(np.concatenate([[0.0], np.cumsum(seg_len)[:-1]]))
            owner.append(np.full(len(vec), i))
            moves: dict[int, float] = {}
            for succ in lane.successors:
                for succ2 in graph.by_id[succ].successors:  # a short connector may be crossed within one step
                    moves[pos[succ2]] = 2 * _NEXT
                moves[pos[succ]] = _NEXT
            for side in (lane.left, lane.right):
                if side is not None:
                    moves[pos[side]] = _SIDE
            moves[i] = _STAY
            transitions.append(moves)
        start, vec = np.concatenate(starts), np.concatenate(vecs)
        return LaneIndex(ids, np.concatenate(owner), start, vec, np.concatenate(s0s),
                         np.arctan2(vec[:, 1], vec[:, 0]), np.minimum(start, start + vec),
                         np.maximum(start, start + vec), tuple(transitions))

    def project(self, xy: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Lanes near the points and, per point and such lane, the match cost, distance and arc position.

        Returns lanes (L,) lane indices, cost, dist, arc (K, L). Only segments whose bounding box lies within
        MAX_MATCH_DISTANCE_M of the points' bounding box are considered.
        """
        margin = MAX_MATCH_DISTANCE_M + 1.0
        near = np.all((self.seg_hi >= xy.min(axis=0) - margin) & (self.seg_lo <= xy.max(axis=0) + margin), axis=1)
        seg = np.flatnonzero(near)
        if len(seg) == 0:
            empty = np.zeros((len(xy), 0))
            return np.zeros(0, dtype=np.int64), empty, empty, empty
        start, vec, owner = self.seg_start[seg], self.seg_vec[seg], self.seg_lane[seg]
        rel = xy[:, None, :] - start[None]
        sq = np.maximum((vec ** 2).sum(axis=1), 1e-12)
        t = np.clip((rel * vec[None]).sum(axis=2) / sq, 0.0, 1.0)
        dist = np.linalg.norm(rel - t[..., None] * vec[None], axis=2)
        dh = np.abs((yaw[:, None] - self.seg_heading[seg][None] + np.pi) % (2 * np.pi) - np.pi)
        cost = dist + HEADING_WEIGHT_M_PER_RAD * dh
        arc = self.seg_s0[seg][None] + t * np.sqrt(sq)[None]
        # segments are stored lane by lane, so per-lane minima are reductions over contiguous column blocks
        first = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
        best_cost = np.minimum.reduceat(cost, first, axis=1)
        column = np.cumsum(np.r_[True, owner[1:] != owner[:-1]]) - 1
        at_min = cost == best_cost[:, column]
        best_dist = np.minimum.reduceat(np.where(at_min, dist, np.inf), first, axis=1)
        best_arc = np.minimum.reduceat(np.where(at_min, arc, np.inf), first, axis=1)
        return owner[first], best_cost, best_dist, best_arc


@dataclass(frozen=True)
class LaneMatch:
    """Matched lane per valid step of one track (K steps): lane index, arc position, distance to the centerline."""

    steps: np.ndarray  # (K,) step indices
    lane: np.ndarray  # (K,) index into LaneIndex.lane_ids
    arc: np.ndarray  # (K,)
    dist: np.ndarray  # (K,)


def match_tracks(index: LaneIndex, tracks: Tracks, fronts: bool = True) -> list[LaneMatch | None]:
    """Viterbi lane matching of every track at once; None for a track whose points are mostly far from every lane.

    fronts: match the front-bumper points (SUMO's reference point) rather than the box centres. The Viterbi
    recursion runs over steps with all tracks batched, each over its own MAX_CANDIDATES nearest lanes.
    """
    n = tracks.num
    per_track = []
    for row in range(n):
        steps = np.flatnonzero(tracks.valid[row])
        if len(steps) == 0:
            per_track.append(None)
            continue
        yaw = tracks.yaw[row, steps]
        half = 0.5 * tracks.length[row] if fronts else 0.0
        xy = np.column_stack([tracks.x[row, steps] + half * np.cos(yaw), tracks.y[row, steps] + half * np.sin(yaw)])
        lanes, cost, dist, arc = index.project(xy, yaw)
        if len(lanes) == 0 or np.mean(dist.min(axis=1) > MAX_MATCH_DISTANCE_M) > 0.5:
            per_track.append(None)
            continue
        keep = np.argsort(cost.min(axis=0), kind="stable")[:MAX_CANDIDATES]
        per_track.append((steps, lanes[keep], cost[:, keep], dist[:, keep], arc[:, keep]))
    live = [i for i, item in enumerate(per_track) if item is not None]
    results: list[LaneMatch | None] = [None] * n
    if not live:
        return results
    k_max = max(len(per_track[i][0]) for i in live)
    m = max(len(per_track[i][1]) for i in live)
    emission = np.zeros((len(live), k_max, m))
    trans = np.full((len(live), m, m), MAX_TRANSITION)
    length = np.array([len(per_track[i][0]) for i in live])
    for j, i in enumerate(live):
        steps, lanes, cost, _, _ = per_track[i]
        emission[j, :len(steps), :len(lanes)] = cost
        emission[j, :, len(lanes):] = np.inf  # padding lanes are never chosen
        local = {lane: c for c, lane in enumerate(lanes.tolist())}
        for a, lane in enumerate(lanes.tolist()):
            for target, value in index.transitions[lane].items():
                if target in local:
                    trans[j, a, local[target]] = value
    stay = np.full((m, m), np.inf)
    np.fill_diagonal(stay, 0.0)
    acc = emission[:, 0].copy()
    back = np.zeros((k_max, len(live), m), dtype=np.int64)
    for k in range(1, k_max):
        total = acc[:, :, None] + np.where((k < length)[:, None, None], trans, stay)  # tracks past their end stay
        back[k] = np.argmin(total, axis=1)
        acc = np.take_along_axis(total, back[k][:, None, :], axis=1)[:, 0] + emission[:, k]
    path = np.zeros((len(live), k_max), dtype=np.int64)
    path[:, -1] = np.argmin(acc, axis=1)
    for k in range(k_max - 1, 0, -1):
        path[:, k - 1] = np.take_along_axis(back[k], path[:, k][:, None], axis=1)[:, 0]
    for j, i in enumerate(live):
        steps, lanes, _, dist, arc = per_track[i]
        chosen = path[j, :len(steps)]
        rows = np.arange(len(steps))
        results[i] = LaneMatch(steps, lanes[chosen], arc[rows, chosen], dist[rows, chosen])
    return results


def _shortest_lane_path(graph: LaneGraph, start: str, goal: str, limit: int = 12) -> list[str] | None:
    """BFS over successors and lateral neighbours; the path excludes ``start`` and includes ``goal``."""
    prev: dict[str, str | None] = {start: None}
    queue = deque([start])
    while queue:
        cur = queue.popleft()
        if cur == goal:
            path = []
            while cur != start:
                path.append(cur)
                cur = prev[cur]
            return path[::-1]
        lane = graph.by_id[cur]
        for nxt in (*lane.successors, lane.left, lane.right):
            if nxt is not None and nxt not in prev:
                prev[nxt] = cur
                queue.append(nxt)
        if len(prev) > limit * 50:
            break
    return None


def lane_sequence(graph: LaneGraph, index: LaneIndex, match: LaneMatch) -> list[str]:
    """Distinct matched lanes in driving order, gaps bridged through the lane graph.

    The sequence ends where a gap cannot be bridged (a map hole, a U-turn the map does not have): the vehicle
    still follows its log there, since replayed vehicles are placed freely, but its SUMO route stops.
    """
    raw = [index.lane_ids[i] for i in match.lane]
    seq = [raw[0]]
    for lane_id in raw[1:]:
        if lane_id == seq[-1]:
            continue
        bridge = _shortest_lane_path(graph, seq[-1], lane_id)
        if bridge is None:
            break
        seq.extend(bridge)
    return seq


# --------------------------------------------------------------------------------------------------- routes
@dataclass(frozen=True)
class VehiclePlan:
    """How one vehicle enters SUMO: route edges, departure step and state (SUMO's front-bumper lane position)."""

    id: str
    edges: tuple[str, ...]
    depart_step: int
    depart_lane: int
    depart_pos: float
    depart_speed: float
    length: float
    width: float
    kind: str  # "ego", "vehicle", "pedestrian", "bicycle", "static"
    lane_hints: tuple[str, ...] = ()  # per scenario step: SUMO lane of the logged front bumper ("" if unknown)


def _sumo_edges(network: SumoNetwork, graph: LaneGraph, lanes: list[str]) -> list[str]:
    """SUMO edges of a source lane sequence; a sequence starting on a connector starts at its predecessor."""
    by_id = graph.by_id
    entry = _entry_lane(graph, lanes[0])
    if entry is not None and entry != lanes[0]:
        lanes = [entry, *lanes]
    edges: list[str] = []
    net = network.net
    for lane_id in lanes:
        if by_id[lane_id].is_connector:
            continue
        edge = SumoNetwork.edge_of(network.source_to_sumo[lane_id][0])
        if edges and edges[-1] != edge and net.getEdge(edge) not in net.getEdge(edges[-1]).getOutgoing():
            break  # a link the network left out (see plan_plain_xml): the route ends before it
        if not edges or edges[-1] != edge:
            edges.append(edge)
    return edges


def _entry_lane(graph: LaneGraph, lane_id: str, limit: int = 8) -> str | None:
    """The normal lane a connector chain starts from (the lane itself if normal; None if there is none)."""
    for _ in range(limit):
        lane = graph.by_id[lane_id]
        if not lane.is_connector:
            return lane_id
        if not lane.predecessors:
            return None
        lane_id = lane.predecessors[0]
    return None


def extend_route(network: SumoNetwork, edges: list[str], min_extra_m: float = ROUTE_EXTENSION_M) -> list[str]:
    """Continue a route past the logged path, straight on where possible (as nuPlan's IDM agents do).

    A log ends wherever the recording stopped; a vehicle whose SUMO route ended there would drive to the end of that
    edge and vanish, blind to the signal or queue ahead that the logged driver was reacting to.
    """
    net = network.net
    out, extra = list(edges), 0.0
    while extra < min_extra_m and len(out) < len(edges) + 8:
        outgoing = net.getEdge(out[-1]).getOutgoing()
        if not outgoing:
            break
        rank = {"s": 0, "r": 1, "l": 1, "R": 2, "L": 2}
        nxt = min(outgoing, key=lambda e: (min(rank.get(c.getDirection(), 3) for c in outgoing[e]), e.getID()))
        out.append(nxt.getID())
        extra += nxt.getLength()
    return out


def _sumo_lane_at(network: SumoNetwork, graph: LaneGraph, lane_id: str, arc: float) -> str:
    """The SUMO lane holding arc position ``arc`` of source lane ``lane_id`` (connectors may span several).

    "" for a connector SUMO has no lane for (an alternative to a shorter connector chain between the same lanes).
    """
    lanes = network.source_to_sumo.get(lane_id, ())
    if not lanes:
        return ""
    if len(lanes) == 1:
        return lanes[0]
    bounds = np.cumsum([network.lane_length[v] for v in lanes])
    frac = arc / max(graph.by_id[lane_id].length, 1e-9) * bounds[-1]
    return lanes[min(int(np.searchsorted(bounds, frac)), len(lanes) - 1)]


def plan_vehicle(network: SumoNetwork, graph: LaneGraph, index: LaneIndex, tracks: Tracks, row: int,
                 match: LaneMatch | None, kind: str, lanes_hint: list[str] | None = None) -> VehiclePlan | None:
    """Route and departure of track ``row`` from its front-bumper lane match; None if it has no usable match.

    Departure positions and per-step lane hints refer to the lane SUMO will put the vehicle's front bumper on.
    """
    if match is None:
        return None
    lanes = lanes_hint or lane_sequence(graph, index, match)
    if not lanes:
        return None
    edges = _sumo_edges(network, graph, lanes)
    if not edges:
        return None
    edges = extend_route(network, edges)
    hints = [""] * tracks.valid.shape[1]
    for step, lane, arc in zip(match.steps, match.lane, match.arc, strict=True):
        hints[step] = _sumo_lane_at(network, graph, index.lane_ids[lane], arc)
    first = int(match.steps[0])
    lane_id = index.lane_ids[match.lane[0]]
    if not graph.by_id[lane_id].is_connector:
        sumo_lane = network.source_to_sumo[lane_id][0]
        pos = match.arc[0] * network.lane_length[sumo_lane] / max(graph.by_id[lane_id].length, 1e-9)
    else:  # departs inside a junction: inserted at the end of the lane before it (or its route's first lane),
        entry = _entry_lane(graph, lane_id)  # then placed where it was logged by moveToXY
        sumo_lane = network.source_to_sumo[entry][0] if entry is not None else f"{edges[0]}_0"
        pos = network.lane_length[sumo_lane]
    pos = float(min(max(pos, 0.0), network.lane_length[sumo_lane]))
    speed = float(np.hypot(tracks.vx[row, first], tracks.vy[row, first]))
    return VehiclePlan(tracks.ids[row], tuple(edges), first, SumoNetwork.index_of(sumo_lane), pos, speed,
                       float(tracks.length[row]), float(tracks.width[row]), kind, tuple(hints))


@dataclass(frozen=True)
class RoutePlan:
    """Every vehicle SUMO will carry for one scenario; ``unmatched`` agents could not be put on the network."""

    ego: VehiclePlan
    agents: dict[str, VehiclePlan]
    unmatched: tuple[str, ...]


def plan_routes(scenario: Scenario, network: SumoNetwork) -> RoutePlan:
    """Routes and departures of the ego and every agent; agents that cannot be matched are listed as unmatched."""
    graph = scenario.lane_graph
    index = LaneIndex.build(graph)
    route_hint = list(scenario.route) if scenario.route else None
    (ego_match,) = match_tracks(index, scenario.ego)
    ego = plan_vehicle(network, graph, index, scenario.ego, 0, ego_match, "ego", route_hint)
    if ego is None:
        raise CosimError("the ego's path does not match the lane graph", scenario.id)
    agents, unmatched = {}, []
    matches = match_tracks(index, scenario.agents)
    for row, (agent_id, kind) in enumerate(zip(scenario.agents.ids, scenario.agents.types, strict=True)):
        plan = plan_vehicle(network, graph, index, scenario.agents, row, matches[row], kind)
        if plan is None:
            unmatched.append(agent_id)
        else:
            agents[agent_id] = plan
    return RoutePlan(ego, agents, tuple(unmatched))


#: Desired-speed cap of an IDM vehicle whose v0 follows the lane limit (SUMO: v0 = min(maxSpeed, factor * limit)).
NO_SPEED_CAP = 70.0


def idm_vtype_xml(type_id: str, p: IDMParams, length: float, width: float) -> str:
    """A vType element for one IDM vehicle.

    Per-vehicle IDM parameters must be set in XML: SUMO 1.28's IDM caches 2*sqrt(a*b) from its vType when built, so
    run-time setAccel/setDecel leave the interaction term at the type's old values (measured: -0.21 instead of
    -0.08 m/s^2 in a following case). Lane changes are strategic only (no speed-gain or keep-right changes).
    """
    max_speed = NO_SPEED_CAP if p.v0 is None else p.v0
    return (f'<vType id={quoteattr(type_id)} carFollowModel="IDM" delta="4" speedDev="0" speedFactor="1" '
            f'accel="{p.a!r}" decel="{p.b!r}" tau="{p.T!r}" minGap="{p.s0!r}" maxSpeed="{max_speed!r}" '
            f'emergencyDecel="9" length="{length!r}" width="{width!r}" lcSpeedGain="0" lcKeepRight="0"/>')


def vtype_id(veh: VehiclePlan) -> str:
    return "ego" if veh.kind == "ego" else f"t_{veh.id}"


def vtypes_xml(plan: RoutePlan, params: dict[str, IDMParams]) -> list[str]:
    """One vType per vehicle: IDM where ``params`` has the vehicle, an externally moved box otherwise."""
    out = []
    for veh in (plan.ego, *plan.agents.values()):
        p = params.get(veh.id)
        if p is not None:
            out.append(idm_vtype_xml(vtype_id(veh), p, veh.length, veh.width))
        else:
            color = "1,1,0" if veh.kind == "ego" else "0.6,0.6,0.6"
            out.append(f'<vType id={quoteattr(vtype_id(veh))} speedDev="0" maxSpeed="{NO_SPEED_CAP}" '
                       f'emergencyDecel="9" color="{color}" length="{veh.length!r}" width="{veh.width!r}"/>')
    return out


def write_types_file(path: Path, plan: RoutePlan, params: dict[str, IDMParams]) -> None:
    """The vTypes of a run as a SUMO additional file (what the session loads)."""
    atomic_write_text(path, "\n".join(['<?xml version="1.0" encoding="UTF-8"?>', "<additional>",
                                        *("  " + v for v in vtypes_xml(plan, params)), "</additional>\n"]))


def write_route_file(path: Path, plan: RoutePlan, params: dict[str, IDMParams], dt: float) -> None:
    """A self-contained .rou.xml (vTypes, routes, vehicles) that sumo-gui opens beside the network."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>", *("  " + v for v in vtypes_xml(plan, params))]
    for veh in sorted([plan.ego, *plan.agents.values()], key=lambda v: (v.depart_step, v.id)):
        lines.append(
            f'  <vehicle id={quoteattr(veh.id)} type={quoteattr(vtype_id(veh))} depart="{veh.depart_step * dt:.2f}" '
            f'departLane="{veh.depart_lane}" departPos="{veh.depart_pos:.3f}" '
            f'departSpeed="{veh.depart_speed:.3f}"><route edges="{" ".join(veh.edges)}"/></vehicle>')
    lines.append("</routes>\n")
    atomic_write_text(path, "\n".join(lines))


def heading_to_sumo_angle(yaw: float) -> float:
    """Math heading (rad, CCW from +x) to SUMO's navigation angle (deg, 0 = north, clockwise)."""
    return (90.0 - math.degrees(yaw)) % 360.0
