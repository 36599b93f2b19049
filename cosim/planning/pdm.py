"""PDM-Closed (tuplan_garage) as array operations: proposals x time x agents.

Follows specs/nuplan_closed_loop.md section 3: a centerline from the route, 15 proposals (centerline and +-1 m
offsets x 5 IDM target speeds), IDM unrolling behind the lead agent found in each proposal's corridor, simulation of
every proposal through nuPlan's LQR tracker and bicycle model, PDM's scorer, the emergency brake, and the best
proposal's IDM unrolling extended to 8 s as the output. Agents are forecast at constant velocity; the forecast is
sampled every 0.2 s as PDM's occupancy maps are. Documented simplifications: agent boxes stand in for polygons
(exact for boxes), the corridor test and lead distance use the box's extent across and along the path, and a red
light is a stop-line box at the start of its connector (PDM uses the connector polygon, whose nearest point is the
same).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from cosim.core.scenario import TL_RED
from cosim.geometry.boxes import box_corners, boxes_intersect, segment_as_box
from cosim.geometry.comfort import COMFORT_BOUNDS, savgol_matrix
from cosim.geometry.frames import VehicleGeometry
from cosim.geometry.map import MetricMap
from cosim.geometry.paths import Path
from cosim.planning.base import Observation, PlannerInit, Trajectory
from cosim.planning.centerline import centerline, route_lanes, starting_lane
from cosim.planning.control import TrackerParams, simulate_batch

#: PDM's time-to-collision look-aheads (0.1-s steps): 0, 0.3, 0.6 and 0.9 s.
TTC_LOOKAHEAD_STEPS = (0, 3, 6, 9)


@dataclass(frozen=True)
class PDMParams:
    speed_fractions: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)
    lateral_offsets: tuple[float, ...] = (0.0, -1.0, 1.0)
    fallback_speed: float = 15.0
    s0: float = 1.0
    headway: float = 1.5
    accel: float = 1.5
    decel: float = 3.0
    exponent: float = 10.0
    proposal_steps: int = 40
    output_steps: int = 80
    dt: float = 0.1
    map_radius: float = 50.0
    max_vehicles: int = 50
    max_pedestrians: int = 25
    max_bicycles: int = 10
    max_static: int = 50
    brake_time: float = 2.0
    brake_max_speed: float = 5.0
    leader_every: int = 2  # PDM looks for the lead agent on even steps only (step 1 reads an empty leader)
    lane_change: bool = False  # beyond PDM-Closed: proposals along the neighbouring lanes (planning.lanechange)


@dataclass(frozen=True)
class Forecast:
    """Agents seen by the planner, forecast at constant velocity. x, y, yaw: (N, F) at t = 0.1 k, k < F."""

    ids: tuple[str, ...]
    kinds: tuple[str, ...]  # vehicle / pedestrian / bicycle / static / red_light
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray  # (N,)
    length: np.ndarray  # (N,)
    width: np.ndarray  # (N,)

    def subset(self, rows: np.ndarray) -> Forecast:
        """The forecast of the agents ``rows`` (indices, in order)."""
        return Forecast(tuple(self.ids[i] for i in rows), tuple(self.kinds[i] for i in rows), self.x[rows],
                        self.y[rows], self.yaw[rows], self.speed[rows], self.length[rows], self.width[rows])

    def occupancy(self, last_step: int) -> Occupancy:
        """The forecast as the scorer reads it, one world shared by every proposal: the maps up to the one that
        holds ``last_step`` (the last step the scorer reads, :func:`scored_steps`; the maps past it are never read)."""
        cols = map_steps(self.x.shape[1])[: last_step // 2 + 1]
        return Occupancy(self.x[None, :, cols], self.y[None, :, cols], self.yaw[None, :, cols],
                         self.speed[None, :, None])


def scored_steps(p: PDMParams) -> int:
    """The last 0.1-s step of the forecast the scorer reads: the proposal horizon plus the time-to-collision
    look-ahead."""
    return p.proposal_steps + TTC_LOOKAHEAD_STEPS[-1]


def map_steps(count: int) -> np.ndarray:
    """The 0.1-s steps (M,) of ``count`` that PDM's occupancy maps (every 0.2 s) hold: 0, 2, 4, ..., and the last
    step where ``count`` is even."""
    return np.unique(np.minimum(np.arange(0, count + 1, 2), count - 1))


@dataclass(frozen=True)
class Occupancy:
    """Where the scorer sees the agents: x, y, yaw (W, N, M) in PDM's occupancy maps (the steps ``map_steps``
    gives, every 0.2 s), and speed (W, N, M or 1), W = 1 (one world for every proposal: PDM's constant-velocity
    forecast) or J (each proposal's own reactive world).

    ttc_from_step: the time-to-collision look-aheads translate each agent from where the map puts it at the step
    along its heading at its speed, as nuPlan's metric projects the agents it sees (a reactive world's agents: its
    prediction at the look-ahead itself has them already braking for the ego, which the metric never credits); False:
    they read the map at the look-ahead (PDM's own, the same for a constant-velocity forecast)."""

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    ttc_from_step: bool = False

    def column(self, k: np.ndarray) -> np.ndarray:
        """Occupancy-map sampling: step k (0.1 s units) reads map k // 2, at 0.2 * (k // 2) s (the last one past
        the end)."""
        return np.minimum(np.asarray(k) // 2, self.x.shape[2] - 1)

    def trig(self) -> tuple[np.ndarray, np.ndarray]:
        """cos and sin of every yaw (W, N, M)."""
        return np.cos(self.yaw), np.sin(self.yaw)

    def speed_of(self, world: np.ndarray, agent: np.ndarray, k: np.ndarray) -> np.ndarray:
        """The speeds of (world, agent, step) triples, sampled as ``column`` samples positions."""
        return self.speed[world, agent, np.minimum(np.asarray(k) // 2, self.speed.shape[2] - 1)]

    def world_of(self, proposals: np.ndarray) -> np.ndarray:
        """The world row each proposal index reads."""
        return proposals if self.x.shape[0] > 1 else np.zeros_like(proposals)


def make_forecast(obs: Observation, ego_center: np.ndarray, p: PDMParams, ignore: set[str],
                  red_lights: list[tuple[str, np.ndarray, float, float]], steps: int) -> Forecast:
    """Nearest agents by class within the map radius, translated along their heading at their speed."""
    limits = {"vehicle": p.max_vehicles, "pedestrian": p.max_pedestrians, "bicycle": p.max_bicycles,
              "static": p.max_static}
    states = obs.agent_states
    dist = np.hypot(states[:, 0] - ego_center[0], states[:, 1] - ego_center[1]) if len(states) else np.zeros(0)
    keep, taken = [], dict.fromkeys(limits, 0)
    within = np.flatnonzero(dist <= p.map_radius)
    for i in within[np.argsort(dist[within], kind="stable")].tolist():  # nearest first, per class up to its limit
        kind = obs.agent_kinds[i]
        if kind in limits and taken[kind] < limits[kind] and obs.agent_ids[i] not in ignore:
            keep.append(i)
            taken[kind] += 1
    keep.sort()
    t = np.arange(steps) * p.dt
    speed = np.where([obs.agent_kinds[i] == "static" for i in keep], 0.0, states[keep, 3]) if keep else np.zeros(0)
    yaw = states[keep, 2] if keep else np.zeros(0)
    x = (states[keep, 0][:, None] if keep else np.zeros((0, 1))) + (speed * np.cos(yaw))[:, None] * t[None]
    y = (states[keep, 1][:, None] if keep else np.zeros((0, 1))) + (speed * np.sin(yaw))[:, None] * t[None]
    ids = [obs.agent_ids[i] for i in keep]
    kinds = [obs.agent_kinds[i] for i in keep]
    lengths = list(obs.agent_sizes[keep, 0]) if keep else []
    widths = list(obs.agent_sizes[keep, 1]) if keep else []
    yaws = [np.full(steps, h) for h in yaw]
    xs, ys = list(x), list(y)
    for token, pose, length, width in red_lights:
        ids.append(token)
        kinds.append("red_light")
        xs.append(np.full(steps, pose[0]))
        ys.append(np.full(steps, pose[1]))
        yaws.append(np.full(steps, pose[2]))
        lengths.append(length)
        widths.append(width)
    n = len(ids)
    return Forecast(tuple(ids), tuple(kinds), np.array(xs).reshape(n, steps), np.array(ys).reshape(n, steps),
                    np.array(yaws).reshape(n, steps), np.r_[speed, np.zeros(len(red_lights))],
                    np.array(lengths, dtype=float), np.array(widths, dtype=float))


@dataclass(frozen=True)
class LeaderInputs:
    """The forecast agents as each proposal's IDM unrolling sees them, at the occupancy-map times (every 0.2 s):
    arc (J, N, F2) of the agent centre on the proposal's path, along (J, N, F2) its half extent along the path,
    corridor (J, N, F2) whether it is in the proposal's corridor, v_along (J, N, F2) its speed along the path.
    lengths (J,) the paths' lengths; idm (10,) the unrolling's constants (see ``_idm_unroll``)."""

    arc: np.ndarray
    along: np.ndarray
    corridor: np.ndarray
    v_along: np.ndarray
    lengths: np.ndarray
    idm: np.ndarray


def unroll(paths: list[Path], path_of: np.ndarray, v0: np.ndarray, s_start: np.ndarray, v_start: float,
           forecast: Forecast, geometry: VehicleGeometry, steps: int, p: PDMParams,
           ego_lateral: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """IDM unrolling of every proposal along its path behind its lead agent: progress and speed (J, steps + 1)."""
    lead = leader_inputs(paths, path_of, v0, s_start, forecast, geometry, steps, p, ego_lateral)
    return unroll_behind(lead, s_start[path_of], v_start, v0, steps)


def unroll_behind(lead: LeaderInputs, start: np.ndarray, v_start: float, v0: np.ndarray, steps: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """PDM's IDM unrolling (J, steps + 1) from each proposal's start arc (J,) behind the agents ``lead`` holds."""
    return _idm_unroll(start.astype(np.float64), float(v_start), v0.astype(np.float64), lead.lengths, lead.arc,
                       lead.along, lead.corridor, lead.v_along, lead.idm, steps)


def leader_inputs(paths: list[Path], path_of: np.ndarray, v0: np.ndarray, s_start: np.ndarray, forecast: Forecast,
                  geometry: VehicleGeometry, steps: int, p: PDMParams,
                  ego_lateral: np.ndarray | None = None) -> LeaderInputs:
    """Every forecast agent projected on every proposal's path at the occupancy-map times (PDM's corridor).

    ego_lateral (P,) (lane changes on): the ego's signed lateral offset from each path along its lane (NaN for the
    others). On those paths an agent ahead is also in the corridor where it overlaps the strip the ego covers now:
    the tracker takes the ego to the lane's centre from where it is, so a car of the neighbouring lane that the
    ego's box overlaps (mid lane change, or straddling two lanes) is followed until the ego has left it (on a
    stop-and-go road the ego straddled two lanes and ran into a car of the lane beside it that no proposal's
    corridor held: ROM-stopgo-s2-00292)."""
    j_count = len(path_of)
    front = geometry.length / 2 + geometry.rear_axle_to_center  # rear axle -> front bumper
    horizon = min(steps, forecast.x.shape[1] - 1)
    # agent projections on each path at the occupancy-map times (every second step): arc, lateral offset, heading
    even = slice(0, None, 2)
    fx, fy, fyaw = forecast.x[:, even], forecast.y[:, even], forecast.yaw[:, even]
    proj = []
    for i, path in enumerate(paths):
        if forecast.x.size:
            s, d, h = path.project(np.stack([fx, fy], axis=-1))
        else:
            s = d = h = np.zeros((0, fx.shape[1]))
        rel = fyaw - h
        along = 0.5 * (np.abs(np.cos(rel)) * forecast.length[:, None] + np.abs(np.sin(rel)) * forecast.width[:, None])
        across = 0.5 * (np.abs(np.sin(rel)) * forecast.length[:, None] + np.abs(np.cos(rel)) * forecast.width[:, None])
        beside = np.abs(d) <= geometry.width / 2 + across
        if ego_lateral is not None and np.isfinite(ego_lateral[i]):
            beside |= np.abs(d - ego_lateral[i]) <= geometry.width / 2 + across
        corridor = beside & (s >= s_start[i] - along) & (s <= s_start[i] + v0.max() * 8.0 + along)
        proj.append((s, along, corridor, forecast.speed[:, None] * np.cos(rel)))
    lengths = np.array([path.length for path in paths])[path_of]
    moving = np.array([kind not in ("static", "red_light") for kind in forecast.kinds], dtype=bool)
    n_agents, f_count = fx.shape
    if n_agents:  # per proposal: (J, N, F) arc, half length along the path, corridor flag, speed along the path
        arc = np.stack([proj[i][0] for i in path_of])
        along = np.stack([proj[i][1] for i in path_of])
        corridor = np.stack([proj[i][2] for i in path_of])
        v_along = np.stack([np.where(moving[:, None], proj[i][3], 0.0) for i in path_of])
    else:
        arc = along = v_along = np.zeros((j_count, 0, f_count))
        corridor = np.zeros((j_count, 0, f_count), dtype=bool)
    # the path's end stands as a leader: PDM gives it half the ego's length as rear length, so with the gap taken
    # from the rear axle the front bumper stops rear_axle_to_center - s0 past the end (harmless on PDM's long
    # route paths); with lane changes the ego waits at the end of an acceleration lane for a gap, and there that
    # puts its front corners off the road (SIN-merge-00): its rear length is the rear axle to the front bumper,
    # so the front bumper stops s0 short of the end
    end_rear = front if p.lane_change else geometry.length / 2
    idm = np.array([p.s0, p.headway, p.accel, p.decel, p.exponent, p.dt, front, end_rear, p.leader_every, horizon])
    return LeaderInputs(arc, along, corridor, v_along, lengths, idm)


@njit(cache=True)
def _idm_unroll(progress0, v_start, v0, lengths, arc, along, corridor, v_along, idm, steps):
    """The IDM unrolling loop: (J, steps + 1) progress and speed.

    The leader is stored as PDM stores it (absolute progress, speed, rear length) and searched on every
    ``leader_every``-th step only: with PDM's 2, step 1 reads the zero-initialised entry (PDM's quirk: the gap
    clamps to s0 and the first step brakes). The leader is the nearest corridor agent ahead of the proposal; none
    means the end of the path, standing, with rear length ``end_rear`` (see ``leader_inputs``).
    """
    s0, headway, a_max, b_max, exponent, dt, front, end_rear, leader_every, horizon = idm
    j_count = arc.shape[0]
    progress = np.zeros((j_count, steps + 1))
    speed = np.zeros((j_count, steps + 1))
    root = 2.0 * np.sqrt(a_max * b_max)
    for j in range(j_count):
        progress[j, 0] = progress0[j]
        speed[j, 0] = v_start
        lead_progress, lead_v, lead_rear = 0.0, 0.0, 0.0
        for k in range(1, steps + 1):
            prev = progress[j, k - 1]
            if k % int(leader_every) == 0:
                fi = min(k, int(horizon)) // 2  # the occupancy map of step k (maps every 0.2 s)
                _, lead_progress, lead_v, lead_rear = corridor_leader(j, fi, prev, front, lengths[j], end_rear,
                                                                      arc, along, corridor, v_along)
            progress[j, k], speed[j, k] = idm_step(prev, speed[j, k - 1], v0[j], lead_progress, lead_v, lead_rear,
                                                   s0, headway, a_max, b_max, exponent, root, dt)
    return progress, speed


@njit(cache=True)
def corridor_leader(j, fi, prev, front, path_length, end_rear, arc, along, corridor, v_along):
    """PDM's lead agent of proposal j at occupancy map fi: (gap to it, its progress, speed along the path, rear
    length); the nearest corridor agent ahead of the front bumper, else the path's end (gap inf)."""
    best = np.inf
    lead_progress, lead_v, lead_rear = path_length, 0.0, end_rear
    for n in range(arc.shape[1]):
        if corridor[j, n, fi] and arc[j, n, fi] > prev:
            d = max(arc[j, n, fi] - along[j, n, fi] - (prev + front), 0.0)
            if d < best:
                best = d
                lead_progress, lead_v, lead_rear = prev + d, v_along[j, n, fi], 0.0
    return best, lead_progress, lead_v, lead_rear


@njit(cache=True)
def idm_step(prev, v, v0, lead_progress, lead_v, lead_rear, s0, headway, a_max, b_max, exponent, root, dt):
    """One step of PDM's IDM (exponent 10, acceleration clipped to [-b, a], explicit Euler): progress, speed."""
    gap = max(lead_progress - prev - lead_rear, s0)
    s_star = s0 + v * headway + v * (v - lead_v) / root
    a = a_max * (1.0 - (v / v0) ** exponent - (s_star / gap) ** 2)
    a = min(max(a, -b_max), a_max)
    return prev + dt * v, v + dt * a


def _pair_hits(geometry: VehicleGeometry, pairs: np.ndarray, steps: np.ndarray, ex: np.ndarray, ey: np.ndarray,
               eyaw: np.ndarray, occ: Occupancy, trig: tuple[np.ndarray, np.ndarray], columns: np.ndarray,
               length: np.ndarray, width: np.ndarray, lookahead: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """The first ego-box vs agent-box overlap (touching included), in step k and then look-ahead d, of every
    proposal j and agent a: k, d (J, N), -1 where none; among the pairs (J, N) and steps (J, n) allowed. Ego boxes
    ex, ey (J, n, D) with yaw eyaw (J, n); agent boxes where ``occ`` puts them in map columns[k, d] (n, D) of its
    (W, N, M) arrays (trig: the cos and sin of its yaws), W = 1 (one world) or J; sizes (N,). lookahead (D,):
    0.1-s steps each agent box is translated by along its heading at its map speed (None: not translated).

    A numba loop over the pairs instead of dense masks: only centres within reach of each other (the sum of half
    diagonals) get the exact separating-axis test, in the same arithmetic as ``geometry.boxes.obb_intersect``.
    The agents' boxes are read in place (no (W, N, n, D) copies).
    """
    reach = 0.5 * math.hypot(geometry.length, geometry.width) + 0.5 * np.hypot(length, width)
    if lookahead is None:
        advance, lookahead = np.zeros((1, 1, 1)), np.zeros(ex.shape[2])
    else:
        advance = occ.speed * 0.1  # m per 0.1 s of look-ahead
    return _hits(np.ascontiguousarray(pairs), np.ascontiguousarray(steps), ex, ey, np.cos(eyaw), np.sin(eyaw),
                 occ.x, occ.y, trig[0], trig[1], np.ascontiguousarray(columns, dtype=np.int64), reach * reach,
                 np.multiply(length, 0.5), np.multiply(width, 0.5), geometry.length * 0.5, geometry.width * 0.5,
                 np.ascontiguousarray(advance, dtype=np.float64), np.asarray(lookahead, dtype=np.float64))


@njit(cache=True)
def _hits(pairs, steps, ex, ey, ec, es, ax, ay, ac, asn, columns, reach2, hb_l, hb_w, ha_l, ha_w, advance,
          lookahead):
    j_count, n, depth = ex.shape
    w_count, a_count = ax.shape[0], ax.shape[1]
    v_world, v_last = advance.shape[0] > 1, advance.shape[2] - 1
    first_k = np.full((j_count, a_count), -1, dtype=np.int64)
    first_d = np.full((j_count, a_count), -1, dtype=np.int64)
    for j in range(j_count):
        w = j if w_count > 1 else 0
        for a in range(a_count):
            if not pairs[j, a]:
                continue
            for k in range(n):
                if not steps[j, k] or first_k[j, a] >= 0:
                    continue
                ca, sa = ec[j, k], es[j, k]
                for d in range(depth):
                    f = columns[k, d]
                    cb, sb = ac[w, a, f], asn[w, a, f]
                    px, py = ax[w, a, f], ay[w, a, f]
                    if lookahead[d] != 0.0:
                        shift = advance[w if v_world else 0, a, min(f, v_last)] * lookahead[d]
                        px, py = px + shift * cb, py + shift * sb
                    dx = ex[j, k, d] - px
                    dy = ey[j, k, d] - py
                    if not dx * dx + dy * dy <= reach2[a]:
                        continue
                    tx = px - ex[j, k, d]
                    ty = py - ey[j, k, d]
                    d_ll = abs(ca * cb + sa * sb)
                    d_lw = abs(-ca * sb + sa * cb)
                    if abs(tx * ca + ty * sa) > ha_l + hb_l[a] * d_ll + hb_w[a] * d_lw:
                        continue
                    if abs(-tx * sa + ty * ca) > ha_w + hb_l[a] * d_lw + hb_w[a] * d_ll:
                        continue
                    if abs(tx * cb + ty * sb) > hb_l[a] + ha_l * d_ll + ha_w * d_lw:
                        continue
                    if abs(-tx * sb + ty * cb) > hb_w[a] + ha_l * d_lw + ha_w * d_ll:
                        continue
                    first_k[j, a], first_d[j, a] = k, d
                    break
    return first_k, first_d


@dataclass(frozen=True)
class PlanContext:
    """One plan call's inputs to the unrolling: state (7,) rear-axle x, y, yaw, v, a, steering, rate; paths (P);
    the constant-velocity forecast; path_of, v0 (J,) each proposal's path and target speed; s_start (P,) the
    state's arc on each path; v_start. With lane changes, progress: each path's lane (progress is measured along
    it) and a factor on each path's scores (P,), and ego_lateral (P,): the rear axle's signed lateral offset from
    each path along the ego's lane (NaN for the lane changes' transitions; see ``leader_inputs``)."""

    state: np.ndarray
    paths: list[Path]
    forecast: Forecast
    path_of: np.ndarray
    v0: np.ndarray
    s_start: np.ndarray
    v_start: float
    progress: tuple[list[Path], np.ndarray] | None = None
    ego_lateral: np.ndarray | None = None


@dataclass(frozen=True)
class WorldPlan:
    """One world's unrolling of every proposal: its weight (probability), the rear-axle progress and speed
    (J, K + 1) along each proposal's path, and where the scorer sees the agents."""

    weight: float
    progress: np.ndarray
    speed: np.ndarray
    occupancy: Occupancy
    unsafe: np.ndarray | None = None  # (J,) proposals this world rules out beyond PDM's scorer (score 0)


class PDMClosedPlanner:
    """tuplan_garage's PDM-Closed on the cosim planner contract."""

    name = "pdm-closed"

    def __init__(self, init: PlannerInit, geometry: VehicleGeometry, params: PDMParams | None = None,
                 tracker: TrackerParams | None = None) -> None:
        self.init = init
        self.geometry = geometry
        self.params = params or PDMParams()
        self.tracker = tracker or TrackerParams()
        self.map = MetricMap(init.lane_graph)
        self.blocks, self.on_route = route_lanes(self.map, init.route)
        self._lane_index = {lane.id: lane.index for lane in self.map.lanes}
        self.paths: list[Path] | None = None
        self.centerline_lanes: list[int] = []
        self.collided: set[str] = set()
        self.last_scores: np.ndarray | None = None
        self.last_world = 0
        self.last_context: PlanContext | None = None
        self.last_best: int | None = None
        self._lane_options = None
        self._offset_paths: dict[int, list[Path]] = {}
        self._lane_of_path: list[tuple[int, bool]] = []  # per path: its lane, and whether a delayed lane change
        #: ((target lane, delayed), transition path) while a lane change is chosen
        self._lane_change: tuple[tuple[int, bool], Path] | None = None

    # ------------------------------------------------------------------------------------------- pieces
    def _rear_axle_state(self, obs: Observation) -> np.ndarray:
        center = obs.ego_history[-1]
        rear = self.geometry.center_to_rear(center[:3])
        accel = (obs.ego_history[-1, 3] - obs.ego_history[-2, 3]) / self.init.dt if len(obs.ego_history) > 1 else 0.
        return np.array([rear[0], rear[1], rear[2], center[3], accel, 0.0, 0.0])

    def _speed_limit(self, rear: np.ndarray) -> float:
        lanes = self.map.containing_lanes(rear[:2], self.centerline_lanes) or self.centerline_lanes[:1]
        limit = self.map.lanes[lanes[0]].speed_limit if lanes else 0.0
        return limit if limit > 0 else self.params.fallback_speed

    def _red_lights(self, obs: Observation) -> list[tuple[str, np.ndarray, float, float]]:
        out = []
        ids = self._lane_index
        for lane_id, state in obs.traffic_lights.items():
            if state != TL_RED or ids.get(lane_id) not in self.centerline_lanes:
                continue
            lane = self.map.lanes[ids[lane_id]]
            coords = np.asarray(lane.baseline.coords)
            heading = math.atan2(coords[1, 1] - coords[0, 1], coords[1, 0] - coords[0, 0])
            width = self.init.lane_graph.by_id[lane_id].width
            out.append((f"red_light_{lane_id}", np.array([coords[0, 0], coords[0, 1], heading]), 0.5, width))
        return out

    def proposal_targets(self, speed_limit: float) -> tuple[np.ndarray, np.ndarray]:
        """Path index and IDM target speed of each proposal: index = lateral * 5 + longitudinal, as in PDM."""
        p = self.params
        path_of = np.repeat(np.arange(len(p.lateral_offsets)), len(p.speed_fractions))
        return path_of, np.tile(np.array(p.speed_fractions) * speed_limit, len(p.lateral_offsets))

    def plan(self, obs: Observation) -> Trajectory:
        c = self._context(obs)
        progress, speed = unroll(c.paths, c.path_of, c.v0, c.s_start, c.v_start, c.forecast, self.geometry,
                                 self.params.output_steps, self.params, c.ego_lateral)
        occupancy = c.forecast.occupancy(scored_steps(self.params))
        return self._decide(obs, c, [WorldPlan(1.0, progress, speed, occupancy)])

    def _context(self, obs: Observation) -> PlanContext:
        """Everything a plan call derives before unrolling: the rear-axle state, the paths (built once), the
        constant-velocity forecast (and PDM's collided memory), the proposals' paths, target speeds, start arcs."""
        p, g = self.params, self.geometry
        state = self._rear_axle_state(obs)
        progress = None
        if p.lane_change:
            paths, progress = self._lane_paths(state)
        else:
            if self.paths is None:  # PDM-Closed builds its paths once
                center, self.centerline_lanes = centerline(self.init.lane_graph, self.map, self.init.route,
                                                           state[:2], state[2])
                self.paths = [center if off == 0 else center.offset(off) for off in p.lateral_offsets]
            paths = self.paths
        ego_center = obs.ego_history[-1]
        forecast = make_forecast(obs, ego_center, p, self.collided, self._red_lights(obs), p.output_steps + 1)
        if forecast.x.size:  # agents touching the ego now are ignored from here on (PDM's collided memory)
            # only boxes whose circumscribed circles meet can touch (1 mm to spare): the exact test for those alone
            reach = (math.hypot(g.length, g.width) + np.hypot(forecast.length, forecast.width)) / 2 + 1e-3
            near = np.flatnonzero(np.hypot(forecast.x[:, 0] - ego_center[0], forecast.y[:, 0] - ego_center[1])
                                  <= reach)
            if len(near):
                now = boxes_intersect(box_corners(*ego_center[:3], g.length, g.width)[None],
                                      box_corners(forecast.x[near, 0], forecast.y[near, 0], forecast.yaw[near, 0],
                                                  forecast.length[near], forecast.width[near]))
                self.collided |= {forecast.ids[i] for i in near[now] if forecast.kinds[i] != "red_light"}
        path_of, v0 = self.proposal_targets(self._speed_limit(state))
        if len(paths) > len(p.lateral_offsets):  # lane changes: PDM's speeds along each neighbour's path
            extra = np.arange(len(p.lateral_offsets), len(paths))
            path_of = np.r_[path_of, np.repeat(extra, len(p.speed_fractions))]
            v0 = np.r_[v0, np.tile(v0[: len(p.speed_fractions)], len(extra))]
        at = [path.project(state[:2]) for path in paths]
        s_start = np.array([float(arc) for arc, _, _ in at])
        ego_lateral = None
        if p.lane_change:  # where the ego is across its lane's paths (the transitions start where it is)
            ego_lateral = np.array([float(lateral) for _, lateral, _ in at])
            ego_lateral[len(p.lateral_offsets):] = np.nan
        return PlanContext(state, paths, forecast, path_of, v0, s_start, float(state[3]), progress, ego_lateral)

    def _lane_paths(self, state: np.ndarray) -> tuple[list[Path], tuple[list[Path], np.ndarray]]:
        """Lane changes on: PDM's three paths along the ego's current lane (rebuilt as the ego changes lanes) and
        a transition path into each neighbouring route lane that starts now and, where the route needs the lane
        change, one that starts a little ahead (``lanechange.delay_m``), with their progress lanes and score
        factors."""
        from cosim.planning.lanechange import (
            MIN_ROOM_TRANSITION_M,
            OVERTAKE_MARGIN,
            LaneOptions,
            delay_m,
            transition_path,
        )

        p = self.params
        if self._lane_options is None:
            self._lane_options = LaneOptions(self.init.lane_graph, self.map, self.blocks, self.on_route)
        current = starting_lane(self.map, self.on_route, state[:2], state[2])
        mine, neighbours = self._lane_options.around(current)
        if current not in self._offset_paths:
            center = mine.route.path
            self._offset_paths[current] = [center if off == 0 else center.offset(off) for off in p.lateral_offsets]
        self.centerline_lanes = mine.route.lanes
        paths = list(self._offset_paths[current])
        lanes, factors = [mine.route.path] * len(paths), [mine.factor(state)] * len(paths)
        self._lane_of_path = [(current, False)] * len(paths)
        room = np.inf  # where the ego's lane ends or leaves the route: how far the rear axle may drive before then
        if np.isfinite(mine.route.reach):
            to_front = self.geometry.rear_axle_to_center + self.geometry.length / 2
            room = mine.route.reach - float(mine.route.path.project(state[:2])[0]) - to_front
        speed = float(state[3])
        for option in neighbours:
            factor = option.factor(state) * (1.0 - OVERTAKE_MARGIN if option.hops >= mine.hops else 1.0)
            # a lane change that starts now and, where the route needs it, one that starts a little ahead (a gap
            # worth waiting for; an overtake without a gap now is not)
            for delay in (0.0, delay_m(speed)) if option.hops < mine.hops else (0.0,):
                if delay and room - delay < MIN_ROOM_TRANSITION_M:
                    continue
                # a lane change under way keeps its transition (re-planned from the ego's pose each step, a smooth
                # transition would barely move it sideways); a new one starts from where the ego is
                key = (option.lane, delay > 0)
                anchored = self._lane_change[1] if self._lane_change and self._lane_change[0] == key else None
                paths.append(anchored or transition_path(option.route.path, state, speed, room, delay))
                lanes.append(option.route.path)
                factors.append(factor)
                self._lane_of_path.append(key)
        return paths, (lanes, np.array(factors))

    def _decide(self, obs: Observation, c: PlanContext, worlds: list[WorldPlan], mode: str = "weighted"
                ) -> Trajectory:
        """Simulate and score every proposal in every world, pick the best by the probability-weighted score
        (``weighted``) or by its worst world's (``worst``), brake if it collides soon, output its unrolling.

        With one world of weight 1 this is PDM-Closed's own choice."""
        p, g = self.params, self.geometry
        self.last_context = c
        scored = []
        for world in worlds:
            poses = np.empty((*world.progress.shape, 3))
            for i in np.unique(c.path_of):  # every proposal of a path at once
                rows = np.flatnonzero(c.path_of == i)
                poses[rows] = c.paths[i].interpolate(world.progress[rows])
            sim = self._simulate(c.state, poses[:, : p.proposal_steps + 1])  # (J, 41, 7); poses: (J, 81, 3)
            scores, fault_step = self._score(sim, c.forecast, world.occupancy, c.paths[0],
                                             None if c.progress is None else (*c.progress, c.path_of))
            if world.unsafe is not None:
                scores = np.where(world.unsafe, 0.0, scores)
            scored.append((poses, sim, scores, fault_step))
        table = np.stack([entry[2] for entry in scored])  # (W, J)
        weights = np.array([world.weight for world in worlds])
        combined = table.min(axis=0) if mode == "worst" else weights @ table
        if p.lane_change:
            combined = self._delayed_as_fallback(combined, c.path_of)
        self.last_scores = combined
        best = int(np.argmax(combined))
        ref = int(np.argmin(table[:, best])) if mode == "worst" else int(np.argmax(weights))
        poses, sim, _, fault_step = scored[ref]
        self.last_world, self.last_best = ref, best
        if p.lane_change:  # the lane change chosen (if any) keeps its transition path while it is chosen
            i = int(c.path_of[best])
            self._lane_change = (self._lane_of_path[i], c.paths[i]) if i >= len(p.lateral_offsets) else None
        if fault_step[best] * p.dt <= p.brake_time and c.state[3] <= p.brake_max_speed:
            return self._emergency_brake(obs)
        centers = g.rear_to_center(np.column_stack([poses[best], worlds[ref].speed[best]]))
        proposals = sim[:, :, :2].astype(np.float32)
        if p.lane_change:  # a fixed count for the run's record: 15 + 2 x 5 per neighbouring lane, NaN where absent
            width = len(p.lateral_offsets) * len(p.speed_fractions) + 4 * len(p.speed_fractions)
            proposals = np.concatenate([proposals, np.full((width - len(proposals), *proposals.shape[1:]), np.nan,
                                                           np.float32)])
        return Trajectory(obs.time, p.dt, centers, proposals)

    def _delayed_as_fallback(self, scores: np.ndarray, path_of: np.ndarray) -> np.ndarray:
        """Scores (J,) with the delayed lane changes into a lane zeroed wherever one that starts now into it scores
        above 0: a delayed lane change is the fallback for a gap that is not there yet, not a way to put off one
        that is (offered beside it, the ego took a delayed one step after step and drove past an exit)."""
        keys = [self._lane_of_path[i] for i in path_of]
        out = scores.copy()
        for lane in {lane for lane, delayed in keys if delayed}:
            now = np.array([key == (lane, False) for key in keys])
            if (scores[now] > 0).any():
                out[np.array([key == (lane, True) for key in keys])] = 0.0
        return out

    def _simulate(self, state: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """(J, 41, 7) states of the tracker + bicycle model following each proposal from the real ego state."""
        return simulate_batch(state, poses, self.geometry, self.tracker)

    def _score(self, sim: np.ndarray, forecast: Forecast, occ: Occupancy, center_path: Path,
               lane_progress: tuple[list[Path], np.ndarray, np.ndarray] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """PDM's proposal scores (J,) and each proposal's earliest at-fault collision step (inf if none), against
        the agents as ``occ`` places them (the forecast's boxes, kinds and ids).

        lane_progress (lane changes on): progress lanes and score factors per path, and each proposal's path:
        progress is measured along each proposal's own lane (``planning.lanechange``)."""
        g = self.geometry
        j_count, n = sim.shape[:2]
        centers = g.rear_to_center(sim[..., :3])
        corners = box_corners(centers[..., 0], centers[..., 1], centers[..., 2], g.length, g.width)  # (J, n, 4, 2)
        lanes, inside = self.map.hit_matrix(np.concatenate([corners.reshape(-1, 2), centers[..., :2].reshape(-1, 2)]))
        corner_in = inside[: j_count * n * 4].reshape(j_count, n, 4, -1)  # (J, n, 4, L)
        center_in = inside[j_count * n * 4:].reshape(j_count, n, -1)
        non_drivable = ~corner_in.any(axis=3).all(axis=2)
        multiple = (corner_in.any(axis=2).sum(axis=2) > 1) & ~corner_in.all(axis=2).any(axis=2)
        on_route = np.array([lane in self.on_route for lane in lanes.tolist()], dtype=bool)
        oncoming = ~(center_in & on_route).any(axis=2)
        in_intersection = self.map.in_intersection(sim[..., :2].reshape(-1, 2)).reshape(j_count, n)
        relaxed = multiple | non_drivable | in_intersection
        speed, heading = sim[..., 3], sim[..., 2]
        column = occ.column(np.arange(n))  # (n,) the occupancy column of each step
        trig = occ.trig()
        real = np.array([kind != "red_light" for kind in forecast.kinds], dtype=bool)
        multiplier = np.ones(j_count)
        fault_step = np.full(j_count, np.inf)
        ignored = np.zeros((j_count, len(forecast.ids)), dtype=bool)
        if len(forecast.ids):
            hit = _pair_hits(g, np.broadcast_to(real, (j_count, len(real))), np.ones((j_count, n), dtype=bool),
                             centers[..., 0:1], centers[..., 1:2], centers[..., 2], occ, trig, column[:, None],
                             forecast.length, forecast.width)[0]
            # every (proposal, agent) pair that touches, classified at its first contact with nuPlan's rules
            jj, aa = np.nonzero(hit >= 0)
            kk = hit[jj, aa]
            static = np.array([kind == "static" for kind in forecast.kinds], dtype=bool)[aa]
            ww = occ.world_of(jj)
            cx, cy = occ.x[ww, aa, column[kk]], occ.y[ww, aa, column[kk]]
            ang = np.abs((np.arctan2(cy - sim[jj, kk, 1], cx - sim[jj, kk, 0]) - heading[jj, kk] + np.pi)
                         % (2 * np.pi) - np.pi)
            front = boxes_intersect(segment_as_box(corners[jj, kk, 0], corners[jj, kk, 3]),
                                    box_corners(cx, cy, occ.yaw[ww, aa, column[kk]], forecast.length[aa],
                                                forecast.width[aa]))
            stopped_track = static | (occ.speed_of(ww, aa, kk) <= 0.05)
            lateral_fault = multiple[jj, kk] | non_drivable[jj, kk]
            at_fault = (speed[jj, kk] > 0.05) & (stopped_track | ((ang <= math.radians(150)) & (front | lateral_fault)))
            np.minimum.at(multiplier, jj[at_fault], np.where(static[at_fault], 0.5, 0.0))
            np.minimum.at(fault_step, jj[at_fault], kk[at_fault].astype(float))
            ignored[jj[~at_fault], aa[~at_fault]] = True
        multiplier *= np.where(non_drivable.any(axis=1), 0.0, 1.0)
        # driving direction: distance travelled by the centre while against traffic, in runs of the flag
        travelled = np.concatenate([np.zeros((j_count, 1)), np.linalg.norm(np.diff(centers[..., :2], axis=1), axis=2)],
                                   axis=1)
        against = np.where(oncoming, travelled, 0.0)
        worst = np.zeros(j_count)
        for j in np.flatnonzero(oncoming.any(axis=1)):  # the others never drive against traffic
            change = np.flatnonzero(np.diff(oncoming[j].astype(int))) + 1
            worst[j] = max((run.sum() for run in np.split(against[j], change)), default=0.0)
        multiplier *= np.where(worst < 2.0, 1.0, np.where(worst < 6.0, 0.5, 0.0))
        # progress along the centerline, normalised by the best proposal
        if lane_progress is None:
            s_start, _, _ = center_path.project(centers[:, 0, :2])
            s_end, _, _ = center_path.project(centers[:, -1, :2])
        else:
            along, _, path_of = lane_progress
            s_start, s_end = np.zeros(j_count), np.zeros(j_count)
            for i in np.unique(path_of):
                rows = np.flatnonzero(path_of == i)
                s_start[rows] = along[i].project(centers[rows, 0, :2])[0]
                s_end[rows] = along[i].project(centers[rows, -1, :2])[0]
        raw = np.maximum(0.0, s_end - s_start) * multiplier
        progress = raw / raw.max() if raw.max() > 0.1 else np.where(multiplier > 0, 1.0, 0.0)
        ttc = self._ttc(sim, centers, forecast, occ, trig, relaxed, ignored, real)
        comfort = self._comfort(sim)
        scores = multiplier * (5 * progress + 5 * ttc + 2 * comfort) / 12
        if lane_progress is not None:
            scores = scores * lane_progress[1][lane_progress[2]]
        return scores, fault_step

    def _ttc(self, sim, centers, forecast: Forecast, occ: Occupancy, trig, relaxed, ignored, real
             ) -> np.ndarray:
        """1 unless a look-ahead of 0, 0.3, 0.6 or 0.9 s meets an agent ahead (or not behind, when off-lane)."""
        g = self.geometry
        j_count, n = sim.shape[:2]
        ok = np.ones(j_count)
        if not len(forecast.ids):
            return ok
        deltas = np.array(TTC_LOOKAHEAD_STEPS)
        if occ.ttc_from_step:  # the step's map, translated by each look-ahead
            columns = np.repeat(occ.column(np.arange(n))[:, None], len(deltas), axis=1)  # (n, 4)
            lookahead = deltas
        else:
            columns = occ.column(np.arange(n)[:, None] + deltas[None])  # (n, 4)
            lookahead = None
        shift = sim[..., 3:4] * deltas[None, None] * 0.1  # (J, n, 4)
        ex = centers[..., 0:1] + shift * np.cos(centers[..., 2:3])
        ey = centers[..., 1:2] + shift * np.sin(centers[..., 2:3])
        # per proposal and agent only the first hit (in time, then look-ahead) matters: a hit that does not count
        # puts the agent on the proposal's ignore list for the rest of the horizon
        first_k, first_d = _pair_hits(g, real[None] & ~ignored, sim[..., 3] >= 0.005, ex, ey, centers[..., 2], occ,
                                      trig, columns, forecast.length, forecast.width, lookahead)
        jj, aa = np.nonzero(first_k >= 0)
        if not len(jj):
            return ok
        kk, dd = first_k[jj, aa], first_d[jj, aa]
        ww = occ.world_of(jj)
        col = columns[kk, dd]
        ax, ay = occ.x[ww, aa, col], occ.y[ww, aa, col]
        if lookahead is not None:  # where the hit's box was: translated, as in _hits
            shift = occ.speed_of(ww, aa, kk) * 0.1 * lookahead[dd]
            ax, ay = ax + shift * trig[0][ww, aa, col], ay + shift * trig[1][ww, aa, col]
        vec_x, vec_y = ax - sim[jj, kk, 0], ay - sim[jj, kk, 1]
        ang = np.abs((np.arctan2(vec_y, vec_x) - sim[jj, kk, 2] + np.pi) % (2 * np.pi) - np.pi)
        counts = (ang < math.radians(30)) | (relaxed[jj, kk] & (ang <= math.radians(150)))
        ok[jj[counts]] = 0.0
        return ok

    def _comfort(self, sim: np.ndarray) -> np.ndarray:
        """nuPlan's six bounds on each proposal's simulated states with PDM's filter windows (lateral = 0)."""
        dt = self.params.dt
        n = sim.shape[1]
        accel = sim[..., 4]
        yaw = np.unwrap(sim[..., 2], axis=1)

        def filt(x, window, poly, deriv=0):
            return x @ savgol_matrix(n, min(window, n), poly, deriv, dt if deriv else 1.0).T

        lon = filt(accel, 41, 2)
        smooth = filt(accel, 8, 2)
        jerk = filt(np.abs(smooth), 41, 2, 1)
        lon_jerk = filt(smooth, 41, 2, 1)
        yaw_rate = filt(yaw, 5, 2, 1)
        yaw_acc = filt(yaw, 5, 3, 2)
        signals = {"lon_acceleration": lon, "lat_acceleration": np.zeros_like(lon), "jerk": jerk,
                   "lon_jerk": lon_jerk, "yaw_rate": yaw_rate, "yaw_acceleration": yaw_acc}
        ok = np.ones(sim.shape[0], dtype=bool)
        for name, x in signals.items():
            lo, hi = COMFORT_BOUNDS[name]
            ok &= np.all((x > lo) & (x < hi), axis=1)
        return ok.astype(float)

    def _emergency_brake(self, obs: Observation) -> Trajectory:
        """A straight line ahead of the centre whose speed forces hard braking (PDM's emergency brake)."""
        center = obs.ego_history[-1]
        v = center[3]
        a_x = (obs.ego_history[-1, 3] - obs.ego_history[-2, 3]) / self.init.dt if len(obs.ego_history) > 1 else 0.
        lo, hi = COMFORT_BOUNDS["lon_acceleration"]
        if v > 0.2:
            c = 1.1 * (v + float(np.clip(-10 * v, lo, hi)))
        else:
            c = float(np.clip(-4 * v - a_x, lo, hi))
        t = np.arange(self.params.output_steps + 1) * self.params.dt
        xy = center[:2] + np.outer(c * t, [math.cos(center[2]), math.sin(center[2])])
        return Trajectory(obs.time, self.params.dt,
                          np.column_stack([xy, np.full(len(t), center[2]), np.full(len(t), max(c, 0.0))]))
