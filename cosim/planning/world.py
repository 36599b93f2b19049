"""AdaptiveDriver's reactive world model: the other vehicles rolled out with IDM along their lanes, reacting to each
proposal of the ego and to each other.

PDM-Closed scores its proposals against a world on rails (every agent at constant velocity). Here each vehicle the
planner sees is matched to a lane (position and heading), keeps its lateral offset from it (as SUMO does), follows that
lane and then, at every fork, the straightest successor (continued straight on past the map's end), and drives SUMO's
IDM (desired speed min(v0, the lane's limit), exponent 4, s* = s0 + max(0, v T + v dv / (2 sqrt(a b))), braking capped
at SUMO's emergency deceleration, speeds never negative, positions advanced with the new speed) with its own parameters.
Its leader is the nearest of: another rolled-out vehicle ahead on the lanes both share; the ego once its front bumper is
on the vehicle's path (on a lane of it that the front matches by distance and heading, as SUMO maps the ego; not a
lane the ego crosses) and its rear is ahead of the vehicle's front (as SUMO's followers see a vehicle moved onto their
lane: an ego that moves in beside or overlapping a vehicle is not braked for, so the scorer sees the collision, and one
that moves in with its rear less than :data:`CUT_IN_MARGIN_M` (more where the vehicle is faster) ahead of the
vehicle's front is unsafe); an agent kept at constant velocity on the path (pedestrians, statics, vehicles on no
lane); and the stop line of a red connector on its
path (a standing obstacle at the line, where the vehicle can still stop at max(3 m/s^2, b); its s0 holds it short of the
line), or the end of a lane that ends beside a road that goes on (an acceleration lane: its vehicles would have to
change lanes). Vehicles do not change lanes in the rollout. A vehicle that stands now stays standing for
:data:`START_DELAY_S` before its IDM may move it (see there).

The ego's IDM unrolling of each proposal (PDM's own, behind the nearest agent in the proposal's corridor) and the
agents' rollouts advance together, step by step, each seeing the other's previous state (``coupled``); or the ego's
unrolling is PDM's behind the constant-velocity forecast and only the agents react to it (``fixed``).

Geometry is precomputed once per call as 1-D lookup tables (the ego's centre along each proposal path projected on
every agent path, every agent's centre along its path projected on every proposal path, at 1-m spacing), so the
rollout itself is a numba loop over proposals x steps x agents on arc lengths only. An agent that the ego's front cannot
reach along a proposal's path (nor any agent that may lead it) drives there as it would without the ego: it is rolled
out once and copied into the other proposals of such paths (:func:`_influenced`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from cosim.core.params import SUMO_EMERGENCY_DECEL
from cosim.core.scenario import LaneGraph
from cosim.geometry.frames import VehicleGeometry
from cosim.geometry.lanes import HEADING_WEIGHT_M_PER_RAD, LaneIndex
from cosim.geometry.paths import Path
from cosim.planning.pdm import corridor_leader, idm_step

#: Spacing of the geometry tables (m).
TABLE_STEP_M = 1.0
#: How far past the end of its first lane an agent path reaches (m): 8 s at 30 m/s, with room.
PATH_AHEAD_M = 300.0
#: Matching an agent to a lane: the farthest its centre may lie from the centerline, the largest heading error.
MATCH_DISTANCE_M = 2.5
MATCH_HEADING_RAD = math.radians(45.0)
#: SUMO's drivers stop for a red or yellow light only if they can at max(this, b) (m/s^2).
STOP_DECEL = 3.0
#: A lane change whose front bumper enters a vehicle's lane beside or ahead of it with the ego's rear less than
#: CUT_IN_MARGIN_M + CUT_IN_TTC_S x (how much faster the vehicle is) ahead of the vehicle's front, within the forecast
#: horizon, is unsafe (the planner's scorer then gives the proposal 0, as for an at-fault collision). The rollout puts
#: the ego on the proposal's ideal path at its unrolled speed, which the tracked ego trails by about a metre two
#: seconds on (LAS-exit-low-00), and SUMO's follower brakes for a leader that appears only a step later: so the
#: margin is that metre and half a metre more, and a follower that closes in needs the gap nuPlan's time-to-collision
#: bound (0.95 s) asks at its closing speed. (A fixed 2 m ruled out merging at the main line's speed 1.9 m ahead of a
#: car, which SUMO's follower absorbs: BOS-merge-s7-00097, where the ego then waited and ran out of ramp.)
CUT_IN_MARGIN_M = 1.5
CUT_IN_TTC_S = 0.95
#: A vehicle slower than STANDING_MPS now (SUMO's halting speed) is held standing for the first START_DELAY_S of the
#: rollout, a driver's reaction time, before IDM may accelerate it. Without it the world had a car pull away at once
#: that stood in a free lane waiting for a gap to change lanes (which the rollout does not model): planning for the
#: gap it would open, the ego crept up to 0.2 m behind it and the tracker's slow stop from creeping speed ran into it
#: (OSL-cutin-s8-00107). Each call starts the delay anew, so a car that keeps standing is kept standing.
STANDING_MPS = 0.1
START_DELAY_S = 1.0


@dataclass(frozen=True)
class LanePath:
    """The way an agent on a lane most likely drives: the lane, then the straightest successor at every fork, and
    a straight continuation past the map's end. path: the polyline (arc 0 = the lane's start); lanes (L,) lane
    indices in order (the continuation as -1 - last lane); lane_start (L,) their start arcs; lane_limit (L,).
    A lane that ends beside one that goes on (an acceleration lane, a lane drop) is a dead end: its vehicles must
    change lanes there, which the rollout does not model, so they stop at its end instead of driving on."""

    path: Path
    lanes: tuple[int, ...]
    lane_start: np.ndarray
    lane_limit: np.ndarray
    dead_end: float = np.inf  # arc where the lane ends beside a road that goes on (an acceleration lane): a stop


class WorldMap:
    """The lane graph as the world model uses it: lane matching and each lane's most likely path (built once per
    scenario, paths cached per lane)."""

    def __init__(self, graph: LaneGraph) -> None:
        self.graph = graph
        self.index = LaneIndex.build(graph)
        self._pos = {lane.id: i for i, lane in enumerate(graph.lanes)}
        self._paths: dict[int, LanePath] = {}

    def match(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lane (N,) index or -1, arc (N,) of the centre on it) for (N, 4) x, y, yaw, speed: the lane of least
        distance + heading cost within MATCH_DISTANCE_M and MATCH_HEADING_RAD."""
        lane = np.full(len(states), -1)
        arc = np.zeros(len(states))
        if not len(states):
            return lane, arc
        lanes, cost, dist, at = self.index.project(states[:, :2], states[:, 2])
        if not len(lanes):
            return lane, arc
        heading_error = (cost - dist) / HEADING_WEIGHT_M_PER_RAD
        ok = (dist <= MATCH_DISTANCE_M) & (heading_error <= MATCH_HEADING_RAD)
        cost = np.where(ok, cost, np.inf)
        best = np.argmin(cost, axis=1)
        rows = np.arange(len(states))
        found = np.isfinite(cost[rows, best])
        lane[found] = lanes[best[found]]
        arc[found] = at[rows, best][found]
        return lane, arc

    def path(self, lane: int) -> LanePath:
        if lane not in self._paths:
            self._paths[lane] = self._build(lane)
        return self._paths[lane]

    def _build(self, first: int) -> LanePath:
        lanes = self.graph.lanes
        order, starts, limits, pieces = [], [], [], []
        total = 0.0
        current = first
        needed = lanes[first].length + PATH_AHEAD_M  # an agent may be anywhere on its first lane
        while True:
            lane = lanes[current]
            order.append(current)
            starts.append(total)
            limits.append(lane.speed_limit if lane.speed_limit > 0 else 70.0)
            pieces.append(lane.centerline if not pieces else lane.centerline[1:])
            total += lane.length
            nxt = [self._pos[s] for s in lane.successors if s in self._pos]
            if total >= needed or not nxt or len(order) >= 200:
                break
            current = min(nxt, key=lambda n: (_turn(lanes[current].centerline, lanes[n].centerline), n))
        points = np.concatenate(pieces)
        dead_end = np.inf
        if total < needed and self._ends_beside_a_road(lanes[current]):
            dead_end = total
        if total < needed:  # the map ends (or the lane does): straight on
            end, before = points[-1], points[-2]
            direction = (end - before) / max(np.linalg.norm(end - before), 1e-9)
            points = np.vstack([points, end + direction * (needed - total + 10.0)])
            order.append(-1 - current)
            starts.append(total)
            limits.append(limits[-1])
        return LanePath(Path.from_points(points), tuple(order), np.array(starts), np.array(limits), dead_end)

    def _ends_beside_a_road(self, lane) -> bool:
        """Whether a lane without successors has a lateral neighbour (either side, however far) that goes on."""
        for side in ("left", "right"):
            other = getattr(lane, side)
            seen = set()
            while other is not None and other in self.graph.by_id and other not in seen:
                seen.add(other)
                neighbour = self.graph.by_id[other]
                if neighbour.successors:
                    return True
                other = getattr(neighbour, side)
        return False


def _turn(a: np.ndarray, b: np.ndarray) -> float:
    h0 = math.atan2(a[-1, 1] - a[-2, 1], a[-1, 0] - a[-2, 0])
    h1 = math.atan2(b[-1, 1] - b[0, 1], b[-1, 0] - b[0, 0])
    return abs((h1 - h0 + math.pi) % (2 * math.pi) - math.pi)


@dataclass(frozen=True)
class Reactive:
    """The agents the world model rolls out (R of the forecast's N rows).

    rows (R,) their forecast rows; paths: their LanePaths; s (R,) arc of the centre on the path, v (R,) speed;
    params (R, 5) v0 (inf: the lane's limit), s0, T, a, b; length, width (R,); lane_width (R,); offset (R,) the
    centre's signed lateral offset from the path now (left positive), kept over the rollout: SUMO keeps the lateral
    position a vehicle was put at (moveToXY with keepRoute 2) until it changes lanes, and recorded drivers are
    often a metre or more off a converted centerline (a US-101 driver 1.3 m off hers, 2.4 m from the ego beside
    her: on the centerline she would have been 3.7 m away, and the scorer missed the collision).
    """

    rows: np.ndarray
    paths: tuple[LanePath, ...]
    s: np.ndarray
    v: np.ndarray
    params: np.ndarray
    length: np.ndarray
    width: np.ndarray
    lane_width: np.ndarray  # (R,) of the lane each is on now
    offset: np.ndarray  # (R,) lateral offset from the path (m, left positive)


def select_reactive(world_map: WorldMap, ids: tuple[str, ...], kinds: tuple[str, ...], states: np.ndarray,
                    lengths: np.ndarray, widths: np.ndarray, params: np.ndarray) -> Reactive:
    """The vehicles among the forecast agents that have parameters (finite s0) and match a lane.

    states (N, 4) x, y, yaw, speed now; params (N, 5) (NaN v0: the lane's limit; NaN s0: no parameters, the agent
    stays at constant velocity)."""
    vehicle = np.array([k == "vehicle" for k in kinds], dtype=bool) & np.isfinite(params[:, 1])
    candidates = np.flatnonzero(vehicle)
    lane, arc = world_map.match(states[candidates])
    keep = lane >= 0
    rows = candidates[keep]
    paths = tuple(world_map.path(int(i)) for i in lane[keep])
    p = params[rows].copy()
    p[:, 0] = np.where(np.isfinite(p[:, 0]), p[:, 0], np.inf)
    lane_width = np.array([world_map.graph.lanes[int(i)].width for i in lane[keep]], dtype=float)
    offset = np.zeros(len(rows))
    groups: dict[int, list[int]] = {}
    for i, lane_path in enumerate(paths):
        groups.setdefault(id(lane_path), []).append(i)
    for members in groups.values():  # the agents of a path at once
        pose = paths[members[0]].path.interpolate(arc[keep][members])
        dx, dy = states[rows[members], 0] - pose[:, 0], states[rows[members], 1] - pose[:, 1]
        offset[members] = dy * np.cos(pose[:, 2]) - dx * np.sin(pose[:, 2])
    return Reactive(rows, paths, arc[keep], states[rows, 3].astype(np.float64), p, lengths[rows].astype(float),
                    widths[rows].astype(float), lane_width, offset)


def _offset_poses(pose: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Path poses (..., 3) moved sideways, in place, by ``offset`` (broadcast against pose[..., 0], left
    positive)."""
    if np.any(offset):
        pose[..., 0] -= offset * np.sin(pose[..., 2])
        pose[..., 1] += offset * np.cos(pose[..., 2])
    return pose


@dataclass(frozen=True)
class Rollout:
    """One world's rollout for every proposal: the ego's rear-axle progress and speed along its path (J, K + 1),
    every reactive agent's arc and speed along its own path (J, R, K + 1), at 0.1-s steps, which proposals
    move in on a vehicle closer than :data:`CUT_IN_MARGIN_M` (J,), and which agents no proposal can influence
    (R,) (theirs is the same rollout in every proposal's world)."""

    ego_progress: np.ndarray
    ego_speed: np.ndarray
    agent_s: np.ndarray
    agent_v: np.ndarray
    close_cut_in: np.ndarray
    shared: np.ndarray


@dataclass(frozen=True)
class EgoInputs:
    """What the rollout needs of the ego: the proposal paths and which each proposal follows, its start arcs,
    speed now, IDM target speeds, and PDM's leader inputs (pdm.LeaderInputs) for the agents kept at constant
    velocity; ``fixed`` (progress, speed) (J, K + 1) where the ego's unrolling is not coupled to the world;
    ``lateral`` (P,) the ego's lateral offset from each path along its lane (NaN elsewhere; pdm.leader_inputs)."""

    paths: list[Path]
    path_of: np.ndarray
    s_start: np.ndarray  # (J,) start arc of each proposal
    v_start: float
    v0: np.ndarray  # (J,)
    lead: object  # pdm.LeaderInputs, the reactive rows' corridor cleared
    fixed: tuple[np.ndarray, np.ndarray] | None = None
    lateral: np.ndarray | None = None  # (P,) as PlanContext.ego_lateral: the ego's strip is a corridor too


def speed_bound(reactive: Reactive) -> float:
    """The fastest any of the reactive agents can drive in its rollout (m/s): max(speed now, min(v0, the fastest
    limit on its path))."""
    if not len(reactive.rows):
        return 0.0
    limits = np.array([lp.lane_limit.max() for lp in reactive.paths])
    return float(np.maximum(reactive.v, np.minimum(reactive.params[:, 0], limits)).max())


def rollout(world_map: WorldMap, reactive: Reactive, ego: EgoInputs, geometry: VehicleGeometry,
            cv_x: np.ndarray, cv_y: np.ndarray, cv_yaw: np.ndarray, cv_speed: np.ndarray, cv_length: np.ndarray,
            cv_width: np.ndarray, red_lanes: set[int], steps: int, speed: float | None = None,
            tables: dict | None = None) -> Rollout:
    """Roll the reactive agents (and, coupled, the ego) forward ``steps`` steps for every proposal.

    cv_* are the agents kept at constant velocity (C of them, x, y, yaw (C, F) at 0.1-s steps, speed, length,
    width (C,)): obstacles for the reactive agents. red_lanes: lanes whose light is red now (held over the horizon,
    as PDM holds them). The geometry tables depend on the agents, not on their parameters: worlds of the same
    reactive agents (an ensemble's) share them through ``tables`` (a dict, filled by the first rollout), made long
    enough for ``speed`` (default: :func:`speed_bound` of these agents; give the largest over the worlds).
    """
    if tables is None or not tables:
        made = _tables(world_map, reactive, ego, geometry, cv_x, cv_y, cv_yaw, cv_speed, cv_length, cv_width,
                       red_lanes, steps, speed_bound(reactive) if speed is None else speed)
        if tables is None:
            tables = made
        else:
            tables.update(made)
    t = tables
    lead = ego.lead
    idm = lead.idm
    fixed_p, fixed_v = ego.fixed if ego.fixed is not None else (np.zeros((0, 0)), np.zeros((0, 0)))
    ego_consts = np.array([*idm[:8], idm[8], int(idm[9]), geometry.length, geometry.width,
                           float(ego.v0.max()) * 8.0 if len(ego.v0) else 0.0])
    agent_consts = np.array([SUMO_EMERGENCY_DECEL, STOP_DECEL, TABLE_STEP_M, CUT_IN_MARGIN_M, CUT_IN_TTC_S,
                             STANDING_MPS, START_DELAY_S])
    ego_lateral = _lateral(ego)
    out = _rollout(steps, ego.fixed is None, ego.path_of.astype(np.int64), ego.s_start.astype(np.float64),
                   float(ego.v_start), ego.v0.astype(np.float64), ego_lateral, fixed_p, fixed_v, ego_consts,
                   lead.lengths, lead.arc, lead.along, lead.corridor, lead.v_along,
                   reactive.s.astype(np.float64), reactive.v, reactive.params, reactive.length, reactive.width,
                   reactive.lane_width / 2, t["lane_start"], t["lane_limit"], t["lane_n"], t["stop_arc"],
                   t["path_id"], t["shares"], t["relation"], t["acv_arc"], t["acv_along"], t["acv_corr"],
                   t["acv_v"], t["e2a_arc"], t["e2a_lat"], t["e2a_rel"], t["e2a_on"], t["e_start"],
                   t["a2e_arc"], t["a2e_lat"], t["a2e_cos"], t["a2e_sin"], t["a_start"], t["ego_leads"],
                   t["ego_lead_n"], agent_consts, t["source"])
    return Rollout(*out, t["shared"])


def _lateral(ego: EgoInputs) -> np.ndarray:
    """(P,) the ego's lateral offset from each proposal path, NaN where it has none (or none was given)."""
    return np.full(len(ego.paths), np.nan) if ego.lateral is None else ego.lateral.astype(np.float64)


def _tables(world_map: WorldMap, reactive: Reactive, ego: EgoInputs, geometry: VehicleGeometry, cv_x, cv_y,
            cv_yaw, cv_speed, cv_length, cv_width, red_lanes: set[int], steps: int, speed: float) -> dict:
    """The rollout's geometry (see :func:`rollout`): arrays by name."""
    r_count = len(reactive.rows)
    dt = float(ego.lead.idm[5])
    # the ego's front bumper along each proposal path, projected on every agent path
    reach_e = (max(float(ego.v_start), float(ego.v0.max()) if len(ego.v0) else 0.0) * (steps + 5) * dt) + 10.0
    m_e = math.ceil(reach_e / TABLE_STEP_M) + 1
    e_start = np.array([float(ego.s_start[np.flatnonzero(ego.path_of == p)[0]]) - 5.0 if (ego.path_of == p).any()
                        else 0.0 for p in range(len(ego.paths))])
    samples = e_start[:, None] + np.arange(m_e)[None] * TABLE_STEP_M  # (P, M)
    fronts, front_h = [], []  # the front bumper is what puts SUMO's ego on a lane
    to_front = geometry.rear_axle_to_center + geometry.length / 2
    for p, path in enumerate(ego.paths):
        pose = path.interpolate(samples[p])
        fronts.append(pose[:, :2] + to_front * np.column_stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])]))
        front_h.append(pose[:, 2])
    front_xy = np.concatenate(fronts)  # (P * M, 2)
    front_heading = np.concatenate(front_h)
    unique: dict[int, int] = {}
    path_id = np.array([unique.setdefault(id(path), len(unique)) for path in reactive.paths], dtype=np.int64)
    ordered = list({id(path): path for path in reactive.paths}.values())
    vx, vy, varc, first = _stack([lp.path for lp in ordered])
    arc, lat, head = _project(front_xy[:, 0], front_xy[:, 1], vx, vy, varc, first, 15.0)  # (U, P * M)
    n_paths = len(ego.paths)
    e2a_arc = arc.reshape(len(ordered), n_paths, m_e)[path_id].transpose(1, 0, 2).copy()  # (P, R, M)
    e2a_lat = lat.reshape(len(ordered), n_paths, m_e)[path_id].transpose(1, 0, 2).copy()
    e2a_rel = (front_heading.reshape(n_paths, m_e)[None] - head.reshape(len(ordered), n_paths, m_e))[path_id]
    e2a_rel = e2a_rel.transpose(1, 0, 2).copy()
    # the lane SUMO puts the ego on is the one its front matches (distance and heading, as moveToXY maps it), not
    # any lane within half a width of it: on overlapping lanes (a junction's approaches, 1.5 m apart on Lankershim)
    # and across a crossing lane an agent does not brake for the ego; NaN where the front matches no lane
    matched, _ = world_map.match(np.column_stack([front_xy, front_heading, np.zeros(len(front_xy))]))
    on = np.zeros((len(ordered), len(matched)))
    for u, lp in enumerate(ordered):
        on[u] = np.isin(matched, [lane for lane in lp.lanes if lane >= 0])
    on[:, matched < 0] = np.nan
    e2a_on = on.reshape(len(ordered), n_paths, m_e)[path_id].transpose(1, 0, 2).copy()  # (P, R, M)
    # every agent's centre along its path, projected on every proposal path
    reach_a = speed * (steps + 5) * dt + 10.0 if r_count else 0.0
    m_a = math.ceil(reach_a / TABLE_STEP_M) + 2
    a_start = reactive.s - 2.0
    a_samples = a_start[:, None] + np.arange(m_a)[None] * TABLE_STEP_M  # (R, M2)
    a_xy = np.zeros((r_count, m_a, 2))
    a_h = np.zeros((r_count, m_a))
    for u, lp in enumerate(ordered):  # the agents of a path at once
        rows = np.flatnonzero(path_id == u)
        pose = _offset_poses(lp.path.interpolate(a_samples[rows]), reactive.offset[rows, None])
        a_xy[rows], a_h[rows] = pose[..., :2], pose[..., 2]
    ex, ey, earc, efirst = _stack(ego.paths)
    arc2, lat2, head2 = _project(a_xy[..., 0].ravel(), a_xy[..., 1].ravel(), ex, ey, earc, efirst, 15.0)
    a2e_arc = arc2.reshape(n_paths, r_count, m_a)
    a2e_lat = lat2.reshape(n_paths, r_count, m_a)
    a2e_cos, a2e_sin, ego_leads, ego_lead_n = _trig_and_ego_leads(a_h, head2.reshape(n_paths, r_count, m_a), a2e_lat,
                                                                  reactive.length, reactive.width,
                                                                  geometry.width / 2, _lateral(ego))
    # pairs of agents sharing lanes, constant-velocity obstacles on each agent path, red stop lines
    shares, relation = _pairs(ordered)
    acv_arc, acv_along, acv_corr, acv_v = _obstacles(reactive, path_id, len(ordered), (vx, vy, varc, first), cv_x,
                                                     cv_y, cv_yaw, cv_speed, cv_length, cv_width)
    stop_arc = np.array([lp.dead_end for lp in reactive.paths], dtype=float)
    lane_n = np.array([len(lp.lanes) for lp in reactive.paths], dtype=np.int64)
    width = int(lane_n.max()) if r_count else 1
    lane_start = np.full((r_count, width), np.inf)
    lane_limit = np.full((r_count, width), 70.0)
    for i, lp in enumerate(reactive.paths):
        lane_start[i, :len(lp.lanes)] = lp.lane_start
        lane_limit[i, :len(lp.lanes)] = lp.lane_limit
        for lane, start in zip(lp.lanes, lp.lane_start, strict=True):
            if lane in red_lanes and start > reactive.s[i] + reactive.length[i] / 2 - 0.5:
                stop_arc[i] = min(stop_arc[i], start)
                break
    influenced = _influenced(e2a_arc, e2a_lat, e2a_on, reactive, shares[path_id[:, None], path_id[None, :]])
    # the proposal whose rollout of an agent each proposal copies: the first on a path that cannot influence it
    # (its rollout there is the one without the ego); -1: the proposal rolls the agent out itself
    free = ~influenced[ego.path_of]  # (J, R)
    first = np.argmax(free, axis=0)
    later = free & (np.arange(len(ego.path_of))[:, None] > first[None, :])
    source = np.where(later, first[None, :], -1).astype(np.int64)
    shared = free.all(axis=0)  # no proposal can influence it
    return {"lane_start": lane_start, "lane_limit": lane_limit, "lane_n": lane_n, "stop_arc": stop_arc,
            "path_id": path_id, "shares": shares, "relation": relation, "acv_arc": acv_arc, "acv_along": acv_along,
            "acv_corr": acv_corr, "acv_v": acv_v, "e2a_arc": e2a_arc, "e2a_lat": e2a_lat, "e2a_rel": e2a_rel,
            "e2a_on": e2a_on,
            "e_start": e_start, "a2e_arc": a2e_arc, "a2e_lat": a2e_lat, "a2e_cos": a2e_cos, "a2e_sin": a2e_sin,
            "a_start": a_start, "ego_leads": ego_leads, "ego_lead_n": ego_lead_n,
            "source": source, "shared": shared}


def _influenced(e2a_arc: np.ndarray, e2a_lat: np.ndarray, e2a_on: np.ndarray, reactive: Reactive,
                may_lead: np.ndarray) -> np.ndarray:
    """(P, R) the agents a proposal along each path may influence: those whose lane the ego's front may get into
    ahead of their rear (:func:`_reached`), so that the ego may lead them or move in beside them, and every agent
    one of those may lead (may_lead (R, R): agent j's path shares lanes with agent i's). An agent no proposal of a
    path influences drives there as it would without the ego."""
    influenced = _reached(e2a_arc, e2a_lat, e2a_on, reactive.lane_width / 2, reactive.s - reactive.length / 2)
    may_lead = may_lead & ~np.eye(influenced.shape[1], dtype=bool)
    while True:  # a follower of an influenced agent is influenced
        grown = influenced | (may_lead[None] & influenced[:, None, :]).any(axis=2)
        if np.array_equal(grown, influenced):
            return influenced
        influenced = grown


@njit(cache=True)
def _reached(arc, lat, on, half_lane, rear):
    """(P, R) whether the ego's front along path p may get into agent i's lane ahead of its rear now: a bound over
    the table (P, R, M) as the rollout reads it (linear between entries, ``on`` the nearest entry's): a segment
    between two entries that may come within half a lane (or crosses the centerline), or whose entries match the
    agent's lane, with an arc ahead of ``rear`` (R,) (agents never drive backwards)."""
    p_count, r_count, m_count = arc.shape
    out = np.zeros((p_count, r_count), dtype=np.bool_)
    for p in range(p_count):
        for i in range(r_count):
            for m in range(1, m_count):
                if not max(arc[p, i, m - 1], arc[p, i, m]) > rear[i]:  # NaN: off the table
                    continue
                a, b = lat[p, i, m - 1], lat[p, i, m]
                near = a == a and b == b and (min(abs(a), abs(b)) <= half_lane[i] or a * b <= 0)
                if near or on[p, i, m - 1] > 0.5 or on[p, i, m] > 0.5:
                    out[p, i] = True
                    break
    return out


def agent_poses(reactive: Reactive, roll: Rollout, which: np.ndarray | None = None,
                steps: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x, y, yaw (J, A, S) of the box centres of the reactive agents ``which`` (A indices into the R, default all) along
    their paths (at their lateral offsets) at the rollout's steps ``steps`` (S, default all): the agents of a path at
    once, those no proposal influences once for every proposal."""
    which = np.arange(len(reactive.rows)) if which is None else np.asarray(which, dtype=np.int64)
    j_count, _, k_count = roll.agent_s.shape
    steps = np.arange(k_count) if steps is None else np.asarray(steps, dtype=np.int64)
    x, y, yaw = (np.zeros((j_count, len(which), len(steps))) for _ in range(3))
    groups: dict[tuple[int, bool], list[int]] = {}
    for n, i in enumerate(which):
        groups.setdefault((id(reactive.paths[i]), bool(roll.shared[i])), []).append(n)
    for (_, shared), cols in groups.items():
        rows = which[cols]
        arcs = roll.agent_s[:1 if shared else j_count][:, rows][..., steps]
        pose = _offset_poses(reactive.paths[rows[0]].path.interpolate(arcs), reactive.offset[rows][None, :, None])
        x[:, cols], y[:, cols], yaw[:, cols] = pose[..., 0], pose[..., 1], pose[..., 2]
    return x, y, yaw


def _stack(paths: list[Path]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The vertices of many polylines as flat arrays: x, y, arc (V,) and first (P + 1,) offsets."""
    if not paths:
        return np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(1, dtype=np.int64)
    first = np.r_[0, np.cumsum([len(p.points) for p in paths])].astype(np.int64)
    pts = np.concatenate([p.points for p in paths])
    return pts[:, 0].copy(), pts[:, 1].copy(), np.concatenate([p.arc for p in paths]), first


@njit(cache=True)
def _project(qx, qy, vx, vy, varc, first, margin):
    """Projection of Q points on P polylines: arc, signed lateral offset (left positive), segment heading (P, Q);
    NaN where the polyline passes no closer than ``margin``; the first nearest segment where several are. Segments
    are scanned in chunks of 4 whose bounding boxes are skipped when farther than the best distance so far, which
    starts at the previous query's segment (the queries come in runs along a path, so it is near the nearest)."""
    chunk = 4
    n_paths = len(first) - 1
    q_count = len(qx)
    arc = np.full((n_paths, q_count), np.nan)
    lat = np.full((n_paths, q_count), np.nan)
    head = np.full((n_paths, q_count), np.nan)
    for p in range(n_paths):
        a, b = first[p], first[p + 1] - 1  # segments a .. b - 1
        n_seg = b - a
        if n_seg <= 0:
            continue
        # per segment: its vector, squared length (floored), length and heading, as the scan reads them
        seg_x = np.empty(n_seg)
        seg_y = np.empty(n_seg)
        seg_sq = np.empty(n_seg)
        seg_len = np.empty(n_seg)
        seg_h = np.empty(n_seg)
        for s in range(n_seg):
            sx, sy = vx[a + s + 1] - vx[a + s], vy[a + s + 1] - vy[a + s]
            seg_x[s], seg_y[s] = sx, sy
            seg_sq[s] = max(sx * sx + sy * sy, 1e-12)
            seg_len[s] = math.sqrt(sx * sx + sy * sy)
            seg_h[s] = math.atan2(sy, sx)
        n_chunk = (n_seg + chunk - 1) // chunk
        lo_x = np.empty(n_chunk)
        lo_y = np.empty(n_chunk)
        hi_x = np.empty(n_chunk)
        hi_y = np.empty(n_chunk)
        for c in range(n_chunk):
            s0 = a + c * chunk
            s1 = min(s0 + chunk, b)
            lo_x[c] = vx[s0:s1 + 1].min()
            hi_x[c] = vx[s0:s1 + 1].max()
            lo_y[c] = vy[s0:s1 + 1].min()
            hi_y[c] = vy[s0:s1 + 1].max()
        warm = -1  # the previous query's segment: its distance bounds this one's (queries come in runs along a path)
        for q in range(q_count):
            px, py = qx[q], qy[q]
            best = margin * margin
            best_seg = -1
            best_t = 0.0
            if warm >= 0:
                s = warm
                sx, sy = seg_x[s], seg_y[s]
                t = min(max(((px - vx[a + s]) * sx + (py - vy[a + s]) * sy) / seg_sq[s], 0.0), 1.0)
                ddx, ddy = px - vx[a + s] - t * sx, py - vy[a + s] - t * sy
                d2 = ddx * ddx + ddy * ddy
                if d2 < best:
                    best, best_seg, best_t = d2, s, t
            for c in range(n_chunk):
                dx = max(lo_x[c] - px, 0.0, px - hi_x[c])
                dy = max(lo_y[c] - py, 0.0, py - hi_y[c])
                if dx * dx + dy * dy > best:
                    continue
                s0 = c * chunk
                s1 = min(s0 + chunk, n_seg)
                for s in range(s0, s1):
                    sx, sy = seg_x[s], seg_y[s]
                    t = min(max(((px - vx[a + s]) * sx + (py - vy[a + s]) * sy) / seg_sq[s], 0.0), 1.0)
                    ddx, ddy = px - vx[a + s] - t * sx, py - vy[a + s] - t * sy
                    d2 = ddx * ddx + ddy * ddy
                    if d2 < best or (d2 == best and s < best_seg):  # the first nearest, as a plain scan finds it
                        best, best_seg, best_t = d2, s, t
            warm = best_seg
            if best_seg >= 0:
                s = best_seg
                arc[p, q] = varc[a + s] + best_t * seg_len[s]
                cross = seg_x[s] * (py - vy[a + s]) - seg_y[s] * (px - vx[a + s])
                lat[p, q] = math.copysign(math.sqrt(best), cross)
                head[p, q] = seg_h[s]
    return arc, lat, head


def _pairs(ordered: list[LanePath]) -> tuple[np.ndarray, np.ndarray]:
    """Which of the U paths' agents can lead which (shares (U, U), relation (3, U, U)): whether path w's agents can
    lead path u's and, while such an agent's centre arc lies in [lo, hi] (the shared lanes, in w's frame), that it
    sits at arc s + offset on path u (relation[:, u, w] = offset, lo, hi)."""
    n_paths = len(ordered)
    shares = np.zeros((n_paths, n_paths), dtype=bool)
    relation = np.zeros((3, n_paths, n_paths))  # offset, lo, hi of path w's agents on path u
    for u, pu in enumerate(ordered):
        where = {lane: k for k, lane in enumerate(pu.lanes)}
        for w, pw in enumerate(ordered):
            for k, lane in enumerate(pw.lanes):
                if lane in where:
                    ku = where[lane]
                    end = k
                    while end + 1 < len(pw.lanes) and ku + end + 1 - k < len(pu.lanes) and \
                            pu.lanes[ku + end + 1 - k] == pw.lanes[end + 1]:
                        end += 1
                    hi = pw.lane_start[end + 1] if end + 1 < len(pw.lanes) else pw.path.length
                    shares[u, w] = True
                    relation[:, u, w] = pu.lane_start[ku] - pw.lane_start[k], pw.lane_start[k], hi
                    break
    return shares, relation


def _obstacles(reactive: Reactive, path_id: np.ndarray, n_paths: int, stacked, cv_x, cv_y, cv_yaw, cv_speed,
               cv_length, cv_width):
    """The constant-velocity agents on each reactive agent's path at the occupancy times (every 0.2 s): arc,
    half extent along the path, whether they cover the path, speed along it; (R, C, F2) each. stacked: the
    agents' n_paths distinct paths as ``_stack`` gives them."""
    r_count, c_count = len(reactive.rows), len(cv_speed)
    f2 = (cv_x.shape[1] + 1) // 2 if c_count else 1
    shape = (r_count, c_count, f2)
    if not c_count or not r_count:
        return np.zeros(shape), np.zeros(shape), np.zeros(shape, dtype=np.bool_), np.zeros(shape)
    px, py, pyaw = cv_x[:, ::2], cv_y[:, ::2], cv_yaw[:, ::2]
    arc, lat, head = _project(px.ravel(), py.ravel(), *stacked, 10.0)
    arc = arc.reshape(n_paths, c_count, f2)[path_id]
    lat = lat.reshape(n_paths, c_count, f2)[path_id]
    rel = pyaw[None] - head.reshape(n_paths, c_count, f2)[path_id]
    along = 0.5 * (np.abs(np.cos(rel)) * cv_length[None, :, None] + np.abs(np.sin(rel)) * cv_width[None, :, None])
    across = 0.5 * (np.abs(np.sin(rel)) * cv_length[None, :, None] + np.abs(np.cos(rel)) * cv_width[None, :, None])
    corridor = np.isfinite(arc) & (np.abs(np.nan_to_num(lat, nan=np.inf)) <= reactive.width[:, None, None] / 2 + across)
    v_along = np.nan_to_num(cv_speed[None, :, None] * np.cos(rel))
    return np.nan_to_num(arc), np.nan_to_num(along), corridor, v_along


@njit(cache=True)
def _lookup(arc_t, lat_t, rel_t, p, i, x, start, step):
    """The table row (p, i) read at arc x: linear in arc and lateral offset, nearest in heading; NaNs outside."""
    m_count = arc_t.shape[2]
    m = (x - start) / step
    if m < 0.0 or m > m_count - 1:
        return np.nan, np.nan, np.nan
    m0 = min(int(m), m_count - 2)
    f = m - m0
    a = arc_t[p, i, m0] * (1.0 - f) + arc_t[p, i, m0 + 1] * f
    d = lat_t[p, i, m0] * (1.0 - f) + lat_t[p, i, m0 + 1] * f
    h = rel_t[p, i, m0] if f < 0.5 else rel_t[p, i, m0 + 1]
    return a, d, h


@njit(cache=True)
def _lookup_cos_sin(arc_t, lat_t, cos_t, sin_t, p, i, x, start, step):
    """As :func:`_lookup`, with the heading's cosine and sine (tables of them) in place of the heading."""
    m_count = arc_t.shape[2]
    m = (x - start) / step
    if m < 0.0 or m > m_count - 1:
        return np.nan, np.nan, np.nan, np.nan
    m0 = min(int(m), m_count - 2)
    f = m - m0
    a = arc_t[p, i, m0] * (1.0 - f) + arc_t[p, i, m0 + 1] * f
    d = lat_t[p, i, m0] * (1.0 - f) + lat_t[p, i, m0 + 1] * f
    near = m0 if f < 0.5 else m0 + 1
    return a, d, cos_t[p, i, near], sin_t[p, i, near]


@njit(cache=True)
def _trig_and_ego_leads(a_heading, head, lat, a_len, a_wid, half_width, lateral):
    """The cosine and sine (P, R, M) of every agent table entry's heading a_heading (R, M) relative to proposal
    path p's there (head (P, R, M)), by the same functions as the rollout's own (a table of them spares the rollout
    two of each per leader search); and the agents that may lead the ego along each path, (P, R) indices in order,
    the first counts (P,) of each row: those with a table segment (linear between entries, the nearest entry's
    heading) whose box may come beside the ego's strip, within half_width plus its extent across the path, at the
    path or at the ego's lateral offset (P,) from it (NaN: none), as the rollout's leader search tests (a superset,
    with 1e-9 m to spare), so that search need not look at the others."""
    p_count, r_count, m_count = head.shape
    c = np.empty(head.shape)
    sn = np.empty(head.shape)
    leads = np.zeros((p_count, r_count), dtype=np.int64)
    counts = np.zeros(p_count, dtype=np.int64)
    for p in range(p_count):
        for i in range(r_count):
            found = False
            for m in range(m_count):
                angle = a_heading[i, m] - head[p, i, m]
                c[p, i, m] = math.cos(angle)
                sn[p, i, m] = math.sin(angle)
                if m == 0 or found:
                    continue
                a, b = lat[p, i, m - 1], lat[p, i, m]
                if a != a or b != b:
                    continue
                across = 0.5 * max(abs(sn[p, i, m - 1]) * a_len[i] + abs(c[p, i, m - 1]) * a_wid[i],
                                   abs(sn[p, i, m]) * a_len[i] + abs(c[p, i, m]) * a_wid[i])
                reach = half_width + across + 1e-9
                if min(abs(a), abs(b)) <= reach or a * b <= 0:
                    found = True
                elif lateral[p] == lateral[p]:
                    a2, b2 = a - lateral[p], b - lateral[p]
                    found = min(abs(a2), abs(b2)) <= reach or a2 * b2 <= 0
            if found:
                leads[p, counts[p]] = i
                counts[p] += 1
    return c, sn, leads, counts


@njit(cache=True)
def _nearest(table, p, i, x, start, step):
    """The table row (p, i) read at arc x, nearest sample; NaN outside."""
    m = (x - start) / step
    if m < 0.0 or m > table.shape[2] - 1:
        return np.nan
    return table[p, i, int(m + 0.5)]


@njit(cache=True)
def cut_in_unsafe(gap, closing, margin, ttc):
    """Whether an ego that moves in with its rear ``gap`` m ahead of a vehicle's front, the vehicle ``closing`` m/s
    faster (negative: slower), is too close: gap < margin + ttc x max(closing, 0) (CUT_IN_MARGIN_M, CUT_IN_TTC_S)."""
    return gap < margin + ttc * max(closing, 0.0)


@njit(cache=True)
def _idm_accel(v, desired, a_max, b, s0, headway, gap, lead_v, max_brake):
    """SUMO's IDM acceleration (exponent 4), braking capped at max_brake; gap inf on a free road."""
    free = 1.0 - (v / desired) ** 4 if desired > 0 else -1.0
    if gap < np.inf:
        s_star = s0 + max(0.0, v * headway + v * (v - lead_v) / (2.0 * math.sqrt(a_max * b)))
        acc = a_max * (free - (s_star / max(gap, 1e-3)) ** 2)
    else:
        acc = a_max * free
    return max(acc, -max_brake)


@njit(cache=True)
def _sort_by(order, count, key):
    """Insertion sort of each row's first count[u] indices of ``order`` by key[index], in place."""
    for u in range(order.shape[0]):
        for a in range(1, count[u]):
            x = order[u, a]
            b = a - 1
            while b >= 0 and key[order[u, b]] > key[x]:
                order[u, b + 1] = order[u, b]
                b -= 1
            order[u, b + 1] = x


@njit(cache=True)
def _rollout(steps, coupled, path_of, s_start, v_start, v0_e, ego_lat, fixed_p, fixed_v, ego_c, lengths_e,
             cv_arc, cv_along, cv_corr, cv_v, s_init, v_init, par, a_len, a_wid, a_half_lane, lane_start, lane_limit,
             lane_n, stop_arc, path_id, shares, relation, acv_arc, acv_along, acv_corr, acv_v,
             e2a_arc, e2a_lat, e2a_rel, e2a_on, e_start, a2e_arc, a2e_lat, a2e_cos, a2e_sin, a_start, ego_leads,
             ego_lead_n, agent_c, source):
    """The coupled (or ego-fixed) rollout: see the module docstring. Returns ego progress, ego speed (J, K + 1),
    agent arcs and speeds (J, R, K + 1). source (J, R): the earlier proposal whose rollout of the agent is this
    one's (neither can influence it), or -1. ego_leads, ego_lead_n: the agents that may lead the ego on each path
    (:func:`_trig_and_ego_leads`).

    An agent's leader among the others is searched in the agents of each path that shares lanes with its own,
    kept sorted by arc step by step: from the first that may be ahead of it, until none farther can be nearer
    (the bound uses the same floating-point operations as the gap, so the leader is the one the full scan of
    every pair finds: the nearest, the lowest index among equals)."""
    s0, headway, a_max, b_max, exponent, dt, front, end_rear, leader_every, horizon, ego_len, ego_wid, reach = \
        ego_c[0], ego_c[1], ego_c[2], ego_c[3], ego_c[4], ego_c[5], ego_c[6], ego_c[7], ego_c[8], ego_c[9], \
        ego_c[10], ego_c[11], ego_c[12]
    max_brake, stop_decel, step, cut_in_margin, cut_in_ttc, standing, start_delay = agent_c[0], agent_c[1], \
        agent_c[2], agent_c[3], agent_c[4], agent_c[5], agent_c[6]
    j_count = len(path_of)
    r_count = len(s_init)
    o_count = acv_arc.shape[1]
    f2 = acv_arc.shape[2]
    progress = np.zeros((j_count, steps + 1))
    speed = np.zeros((j_count, steps + 1))
    agent_s = np.zeros((j_count, steps + 1, r_count))  # (J, K + 1, R): a step's agents side by side in memory
    agent_v = np.zeros((j_count, steps + 1, r_count))
    close_cut_in = np.zeros(j_count, dtype=np.bool_)
    root = 2.0 * math.sqrt(a_max * b_max)
    # the agents of each path, sorted by arc (insertion sort each step: they rarely change order)
    u_count = shares.shape[0]
    count = np.zeros(u_count, dtype=np.int64)
    start_order = np.zeros((u_count, max(r_count, 1)), dtype=np.int64)
    longest_half = np.full(u_count, -np.inf)  # the largest half length on each path
    for i in range(r_count):
        u = path_id[i]
        start_order[u, count[u]] = i
        count[u] += 1
        longest_half[u] = max(longest_half[u], a_len[i] / 2)
    _sort_by(start_order, count, s_init)
    order = start_order.copy()
    sorted_s = np.zeros(start_order.shape)
    for j in range(j_count):
        p = path_of[j]
        progress[j, 0] = s_start[j]
        speed[j, 0] = v_start
        agent_s[j, 0] = s_init
        agent_v[j, 0] = v_init
        lead_progress, lead_v, lead_rear = 0.0, 0.0, 0.0
        in_lane = np.zeros(r_count, dtype=np.bool_)  # the ego's front in the agent's lane at the step before
        order[:] = start_order
        for k in range(1, steps + 1):
            prev = progress[j, k - 1]
            if coupled:
                if k % int(leader_every) == 0:  # PDM's leader search, with the reactive agents as they were at k - 1
                    fi = min(k, int(horizon)) // 2
                    best, lead_progress, lead_v, lead_rear = corridor_leader(j, fi, prev, front, lengths_e[j],
                                                                             end_rear, cv_arc, cv_along, cv_corr,
                                                                             cv_v)
                    for n in range(ego_lead_n[p]):
                        i = ego_leads[p, n]
                        arc, lat, c, sn = _lookup_cos_sin(a2e_arc, a2e_lat, a2e_cos, a2e_sin, p, i,
                                                          agent_s[j, k - 1, i], a_start[i], step)
                        if arc != arc or lat != lat:
                            continue
                        along = 0.5 * (abs(c) * a_len[i] + abs(sn) * a_wid[i])
                        across = 0.5 * (abs(sn) * a_len[i] + abs(c) * a_wid[i])
                        beside = abs(lat) <= ego_wid / 2 + across or abs(lat - ego_lat[p]) <= ego_wid / 2 + across
                        if beside and arc >= s_start[j] - along and arc <= s_start[j] + reach + along and arc > prev:
                            d = max(arc - along - (prev + front), 0.0)
                            if d < best:
                                best = d
                                lead_progress = prev + d
                                lead_v = agent_v[j, k - 1, i] * c
                                lead_rear = 0.0
                progress[j, k], speed[j, k] = idm_step(prev, speed[j, k - 1], v0_e[j], lead_progress, lead_v,
                                                       lead_rear, s0, headway, a_max, b_max, exponent, root, dt)
            else:
                progress[j, k] = fixed_p[j, k]
                speed[j, k] = fixed_v[j, k]
            # the agents, from everyone's state at k - 1
            ego_arc_prev = progress[j, k - 1]
            ego_v_prev = speed[j, k - 1]
            fo = min(min(k - 1, int(horizon)) // 2, f2 - 1)
            pos = agent_s[j, k - 1]
            _sort_by(order, count, pos)
            for u in range(u_count):
                for n in range(count[u]):
                    sorted_s[u, n] = pos[order[u, n]]
            for i in range(r_count):
                src = source[j, i]
                if src >= 0:  # neither this proposal nor an earlier one can reach it: the same in both worlds
                    agent_s[j, k, i] = agent_s[src, k, i]
                    agent_v[j, k, i] = agent_v[src, k, i]
                    continue
                s = agent_s[j, k - 1, i]
                v = agent_v[j, k - 1, i]
                front_i = s + a_len[i] / 2
                limit = lane_limit[i, 0]
                for m in range(lane_n[i]):
                    if lane_start[i, m] <= s:
                        limit = lane_limit[i, m]
                desired = min(par[i, 0], limit)
                gap = np.inf
                lv = 0.0
                lead = r_count
                u = path_id[i]
                for w in range(u_count):
                    if not shares[u, w]:
                        continue
                    off, lo, hi = relation[0, u, w], relation[1, u, w], relation[2, u, w]
                    # from the first agent at or past max(lo, s - off) less a margin (the exact tests follow)
                    lower = max(lo, s - off - 1e-6 * (1.0 + abs(s) + abs(off)))
                    a, b = 0, count[w]
                    while a < b:
                        mid = (a + b) // 2
                        if sorted_s[w, mid] < lower:
                            a = mid + 1
                        else:
                            b = mid
                    for n in range(a, count[w]):
                        so = sorted_s[w, n]
                        if so > hi:
                            break
                        arc = so + off
                        if arc - longest_half[w] - front_i > gap:  # no agent farther on can be nearer
                            break
                        o = order[w, n]
                        if o == i or so < lo or arc <= s:
                            continue
                        g = arc - a_len[o] / 2 - front_i
                        if g < gap or (g == gap and o < lead):
                            gap, lv, lead = g, agent_v[j, k - 1, o], o
                arc, lat, rel = _lookup(e2a_arc, e2a_lat, e2a_rel, p, i, ego_arc_prev, e_start[p], step)
                on = _nearest(e2a_on, p, i, ego_arc_prev, e_start[p], step)
                if on != on:  # the ego's front on no lane: on this one where within half its width
                    on = 1.0 if lat == lat and abs(lat) <= a_half_lane[i] else 0.0
                if arc == arc and lat == lat and on > 0.5:  # the ego's front is in its lane
                    g = arc - abs(math.cos(rel)) * ego_len - front_i
                    if 0.0 < g < gap:
                        gap, lv = g, ego_v_prev * math.cos(rel)
                    if k > 1 and not in_lane[i] and k <= horizon and arc > s - a_len[i] / 2 and \
                            cut_in_unsafe(g, v - ego_v_prev * math.cos(rel), cut_in_margin, cut_in_ttc):
                        close_cut_in[j] = True  # moving in beside it, or just ahead of it
                    in_lane[i] = True
                else:
                    in_lane[i] = False
                for c in range(o_count):
                    if acv_corr[i, c, fo] and acv_arc[i, c, fo] > s:
                        g = acv_arc[i, c, fo] - acv_along[i, c, fo] - front_i
                        if g < gap:
                            gap, lv = g, acv_v[i, c, fo]
                if stop_arc[i] < np.inf:
                    g = stop_arc[i] - front_i
                    decel = max(stop_decel, par[i, 4])
                    if g < gap and g >= v * v / (2.0 * decel) - v * dt:
                        gap, lv = g, 0.0
                acc = _idm_accel(v, desired, par[i, 3], par[i, 4], par[i, 1], par[i, 2], gap, lv, max_brake)
                if v_init[i] < standing and (k - 1) * dt < start_delay - 1e-9:
                    acc = min(acc, 0.0)
                nv = max(0.0, v + acc * dt)
                agent_v[j, k, i] = nv
                agent_s[j, k, i] = s + nv * dt
    return (progress, speed, np.ascontiguousarray(agent_s.transpose(0, 2, 1)),
            np.ascontiguousarray(agent_v.transpose(0, 2, 1)), close_cut_in)
