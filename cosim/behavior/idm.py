"""Vectorised IDM rollouts along logged paths, equal to SUMO's IDM, over parameter grids.

Every agent moves along its own logged path (a 1-D arc position). Its leader at each step is taken from the log;
in the rollout the gap to it is the logged gap corrected by how far both have drifted from their logs, so a leader
that is itself simulated pushes back on its follower. SUMO's IDM (specs/sumo_notes.md section 3): one Euler step of
dt, exponent 4, s* = s0 + max(0, v T + v dv / (2 sqrt(a b))), desired speed min(v0, lane limit), speeds never
negative, and positions advanced with the new speed (SUMO's semi-implicit Euler).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numba import njit

from cosim.core.params import SUMO_EMERGENCY_DECEL
from cosim.core.scenario import TL_RED, TL_YELLOW, Scenario, Tracks
from cosim.geometry.lanes import LaneIndex, match_tracks
from cosim.geometry.paths import Path

LEADER_RANGE_M = 100.0
EXTENSION_M = 100.0


@dataclass(frozen=True)
class FollowingData:
    """What the rollout needs of one log, N agents over T steps.

    s_log (N, T): arc position along each agent's own path; v_log (N, T) speed; valid (N, T).
    leader (N, T) int: row of the leader (-1: none, -2: the ego), gap_log (N, T): logged net gap to it (m);
    stop_gap (N, T): distance from the front bumper at step k to the stop line of the nearest signal ahead that is
    red or yellow during the move from k to k+1 (inf: none); next_limit, next_dist (N, T): the next lower speed
    limit on the agent's path and the distance to where it starts (inf: none), which SUMO's drivers brake for ahead;
    ego_v (T,) the ego's speed; limit (N, T): the speed limit of the lane the agent is on.
    start (N,) first valid step of each agent (it is placed there at its logged state).
    counted (N, T): the valid steps whose position error counts in a fit (None: every valid step); steps around
    the agent's own lane changes and around cut-ins ahead of it are left out (see ``lane_change_mask``).
    scripted (N,): agents a test device drove at times (the driver-style world's wave maker stops them, its
    ``metadata.scripted_agents``): they are leaders as logged and never fitted (None: none).
    """

    ids: tuple[str, ...]
    s_log: np.ndarray
    v_log: np.ndarray
    valid: np.ndarray
    leader: np.ndarray
    gap_log: np.ndarray
    ego_v: np.ndarray
    limit: np.ndarray
    start: np.ndarray
    dt: float
    stop_gap: np.ndarray | None = None  # None: no signals (all inf)
    next_limit: np.ndarray | None = None  # None: no lower limit ahead (all inf)
    next_dist: np.ndarray | None = None
    counted: np.ndarray | None = None
    scripted: np.ndarray | None = None

    def counted_steps(self) -> np.ndarray:
        """counted as an array, also where every valid step counts."""
        return self.valid if self.counted is None else self.counted

    def limit_drops(self) -> tuple[np.ndarray, np.ndarray]:
        """(next_limit, next_dist) as arrays, also where none were computed."""
        if self.next_limit is None:
            return np.full(self.s_log.shape, np.inf), np.full(self.s_log.shape, np.inf)
        return self.next_limit, self.next_dist

    def stops(self) -> np.ndarray:
        """stop_gap as an array, also where the log has no signals."""
        return np.full(self.s_log.shape, np.inf) if self.stop_gap is None else self.stop_gap

    def identifiable(self) -> np.ndarray:
        """(N,) agents that move and follow someone (or stop for a signal) at some valid step (the others cannot
        inform s0, T, b), and that no test device drove (``scripted``)."""
        moving = np.where(self.valid, self.v_log, 0.0).max(axis=1) > 0.5
        following = (((self.leader != -1) | np.isfinite(self.stops())) & self.valid).any(axis=1)
        return moving & following & (True if self.scripted is None else ~self.scripted)


def following_data(scenario: Scenario) -> FollowingData:
    """Paths, leaders and gaps of the vehicle agents of a scenario, from its log."""
    a = scenario.agents
    rows = [i for i, kind in enumerate(a.types) if kind == "vehicle"]
    n, steps = len(rows), scenario.num_steps
    x, y, yaw = a.x[rows], a.y[rows], a.yaw[rows]
    valid, speed, length = a.valid[rows], a.speed[rows], a.length[rows]
    s_log = np.zeros((n, steps))
    paths = []
    for i in range(n):
        path, s = _logged_path(x[i], y[i], yaw[i], valid[i])
        if path is not None:
            s_log[i, valid[i]] = s
        paths.append(path)
    leader = np.full((n, steps), -1, dtype=np.int64)
    gap = np.zeros((n, steps))
    others = (np.vstack([x, scenario.ego.x]), np.vstack([y, scenario.ego.y]), np.vstack([valid, scenario.ego.valid]),
              np.r_[length, scenario.ego.length])
    for i in range(n):
        if paths[i] is not None:
            row_leader, gap[i] = _leaders(paths[i], s_log[i], valid[i], length[i], others, i)
            leader[i] = np.where(row_leader == n, -2, row_leader)
    stop_gap = _stop_lines(scenario, paths, s_log, valid, length)
    # speed limits of the matched lanes
    index = LaneIndex.build(scenario.lane_graph)
    limit = np.full((n, steps), np.inf)
    tracks_rows = Tracks(tuple(a.ids[r] for r in rows), tuple(a.types[r] for r in rows), a.length[rows],
                         a.width[rows], x, y, yaw, a.vx[rows], a.vy[rows], valid)
    speed_limits = np.array([lane.speed_limit for lane in scenario.lane_graph.lanes])
    for i, match in enumerate(matches := match_tracks(index, tracks_rows)):
        if match is not None:
            limit[i, match.steps] = speed_limits[match.lane]
    next_limit, next_dist = _limit_drops(limit, valid, s_log)
    start = np.where(valid.any(axis=1), np.argmax(valid, axis=1), steps)
    ego_v = scenario.ego.speed[0] if scenario.has_ego else np.zeros(steps)
    counted = valid & ~lane_change_mask(scenario.lane_graph, index, matches, leader, gap, valid, scenario.dt)
    ids = tuple(a.ids[r] for r in rows)
    listed = scenario.scripted_agents
    scripted = np.array([agent in listed for agent in ids], dtype=bool) if listed else None
    return FollowingData(ids, s_log, speed, valid, leader, gap, ego_v, limit, start, scenario.dt, stop_gap,
                         next_limit, next_dist, counted, scripted)


#: Seconds before and after an agent's own lane change, and before and after a cut-in ahead of it, whose position
#: errors a fit leaves out: around them drivers adapt their speed to gaps in another lane (SUMO's strategic and
#: cooperative lane-change speeds, real drivers likewise), which car following does not model.
LANE_CHANGE_MASK_S = (3.0, 3.0)
CUT_IN_MASK_S = (3.0, 1.0)
#: A new leader counts as cutting in when it appears at least this much closer than the one before (m).
CUT_IN_GAP_DROP_M = 3.0


def lane_change_mask(graph, index: LaneIndex, matches, leader: np.ndarray, gap: np.ndarray, valid: np.ndarray,
                     dt: float) -> np.ndarray:
    """(N, T) steps around each agent's lane changes (its matched lane becomes the left or right neighbour of the
    one before), on lanes that end beside a lane that goes on (a lane drop, an acceleration lane: drivers there slow
    for the lane's end and for a gap beside them), and around cut-ins (a new leader appears CUT_IN_GAP_DROP_M
    closer than the previous one, or where there was none)."""
    n, steps = valid.shape
    mask = np.zeros((n, steps), dtype=bool)
    lanes = index.lane_ids
    by_id = graph.by_id

    def cover(i: int, k: int, before_s: float, after_s: float) -> None:
        mask[i, max(0, k - round(before_s / dt)):min(steps, k + round(after_s / dt) + 1)] = True

    def continues(lane_id: str | None) -> bool:
        return lane_id is not None and lane_id in by_id and bool(by_id[lane_id].successors)

    dead_end = np.array([not by_id[lane_id].successors and (continues(by_id[lane_id].left)
                                                           or continues(by_id[lane_id].right)) for lane_id in lanes])
    for i, match in enumerate(matches):
        if match is None:
            continue
        mask[i, match.steps[dead_end[match.lane]]] = True
        for k_prev, k, a, b in zip(match.steps, match.steps[1:], match.lane, match.lane[1:], strict=False):
            if a != b and k - k_prev == 1:
                before = by_id[lanes[a]]
                if lanes[b] in (before.left, before.right):
                    cover(i, int(k), *LANE_CHANGE_MASK_S)
    new, previous = leader[:, 1:], leader[:, :-1]
    cut_in = (valid[:, 1:] & valid[:, :-1] & (new != -1) & (new != previous)
              & ((previous == -1) | (gap[:, 1:] < gap[:, :-1] - CUT_IN_GAP_DROP_M)))
    for i, k in zip(*np.nonzero(cut_in), strict=True):
        cover(int(i), int(k) + 1, *CUT_IN_MASK_S)
    return mask


#: SUMO's --tls.yellow.min-decel (default 3 m/s^2): whether a driver can still stop at a yellow or red light is
#: judged with max(this, its decel b), so a gentle-braking driver (small b) still stops where 3 m/s^2 suffice.
YELLOW_MIN_DECEL = 3.0
#: SUMO's jmStoplineGap (default 1 m): drivers halt this far before a red light's line, or as near to that as
#: they can still brake.
STOPLINE_GAP = 1.0


PATH_SPACING_M = 0.5
#: A vehicle counts as the leader when its centre is within this distance of the follower's path (m).
LEADER_LATERAL_M = 1.6
#: Steps per projection in the leader search (1 s: the vehicles then span little of the path).
STEP_BLOCK = 10


def _logged_path(x: np.ndarray, y: np.ndarray, yaw: np.ndarray, valid: np.ndarray
                 ) -> tuple[Path | None, np.ndarray]:
    """A track's own path (extended straight on past its end) and its (K,) arc positions at the K valid steps.

    The path keeps a point every PATH_SPACING_M and positions are measured along it by projection: the arc length
    through every raw point would add the measurement noise up (a queued car's 5-cm noise "travels" ~1 m/s).
    """
    pts = np.column_stack([x[valid], y[valid]])
    if len(pts) == 0:
        return None, np.zeros(0)
    h = yaw[valid][-1]
    keep = _decimated(pts)
    ext = keep[-1] + EXTENSION_M * np.array([np.cos(h), np.sin(h)])
    path = Path.from_points(np.vstack([keep, ext]))
    return path, path.project(pts)[0]


def _leaders(path: Path, s: np.ndarray, valid: np.ndarray, length: float, others, me: int
             ) -> tuple[np.ndarray, np.ndarray]:
    """(T,) row of the leader in ``others`` (-1: none) and the net gap to it, per step of a track on ``path``.

    others: (x (M, T), y (M, T), valid (M, T), length (M,)) of every vehicle that can lead; row ``me`` is the track
    itself (-1: none of them). The leader is the nearest vehicle ahead whose centre is within LEADER_LATERAL_M of the
    path (ties: the lower row). Vehicles farther than the leader range from the track's own position cannot lead
    (arc length ahead is at least the straight distance) and are dropped first; the rest are projected a block of
    steps at a time, so each projection searches only the stretch of path near those steps.
    """
    ox, oy, ovalid, olen = others
    leader = np.full(len(valid), -1, dtype=np.int64)
    gap = np.zeros(len(valid))
    mask = ovalid & valid[None, :]
    if me >= 0:
        mask[me] = False
    here = path.interpolate(s)
    near = np.hypot(ox - here[None, :, 0], oy - here[None, :, 1]) < LEADER_RANGE_M + LEADER_LATERAL_M + 1.0
    steps, rows = np.nonzero((mask & near).T)  # step-major order: consecutive entries are close in time
    if not len(rows):
        return leader, gap
    xy = np.column_stack([ox[rows, steps], oy[rows, steps]])
    s_other = np.empty(len(xy))
    lateral = np.empty(len(xy))
    bounds = np.r_[np.flatnonzero(np.diff(steps // STEP_BLOCK)) + 1, len(steps)]
    start = 0
    for end in bounds:
        s_other[start:end], lateral[start:end], _ = path.project(xy[start:end])
        start = end
    ahead = s_other - s[steps]
    ok = (np.abs(lateral) < LEADER_LATERAL_M) & (ahead > 0.0) & (ahead < LEADER_RANGE_M)
    rows, steps, ahead = rows[ok], steps[ok], ahead[ok]
    order = np.lexsort((rows, ahead, steps))  # by step, then nearest ahead, then row
    rows, steps, ahead = rows[order], steps[order], ahead[order]
    first = np.r_[True, steps[1:] != steps[:-1]] if len(steps) else np.zeros(0, dtype=bool)
    leader[steps[first]] = rows[first]
    gap[steps[first]] = ahead[first] - (length + olen[rows[first]]) / 2
    return leader, gap


def ego_gaps(scenario: Scenario) -> np.ndarray:
    """(T,) the ego's logged net gap to its lead vehicle (the nearest vehicle agent ahead on its path; NaN: none)."""
    if not scenario.has_ego:
        return np.full(scenario.num_steps, np.nan)
    a, e = scenario.agents, scenario.ego
    rows = [i for i, kind in enumerate(a.types) if kind == "vehicle"]
    path, s_valid = _logged_path(e.x[0], e.y[0], e.yaw[0], e.valid[0])
    s = np.zeros(scenario.num_steps)
    s[e.valid[0]] = s_valid
    others = (a.x[rows], a.y[rows], a.valid[rows], a.length[rows])
    leader, gap = _leaders(path, s, e.valid[0], float(e.length[0]), others, -1)
    return np.where(leader >= 0, gap, np.nan)


def _decimated(points: np.ndarray) -> np.ndarray:
    """The track's first point, then each point at least PATH_SPACING_M from the last one kept."""
    keep = [points[0]]
    for p in points[1:]:
        if np.hypot(p[0] - keep[-1][0], p[1] - keep[-1][1]) >= PATH_SPACING_M:
            keep.append(p)
    return np.array(keep)


def _limit_drops(limit: np.ndarray, valid: np.ndarray, s_log: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per agent and step, the next lower lane speed limit along its logged path and the distance to it."""
    next_limit = np.full(limit.shape, np.inf)
    next_dist = np.full(limit.shape, np.inf)
    for i in range(limit.shape[0]):
        ks = np.flatnonzero(valid[i] & np.isfinite(limit[i]))
        if len(ks) < 2:
            continue
        lim = limit[i, ks]
        bounds = np.r_[0, np.flatnonzero(np.diff(lim) != 0) + 1, len(ks)]
        for a, b in itertools.pairwise(bounds):
            if b < len(ks) and lim[b] < lim[a]:
                next_limit[i, ks[a:b]] = lim[b]
                next_dist[i, ks[a:b]] = s_log[i, ks[b]] - s_log[i, ks[a:b]]
    return next_limit, next_dist


def _midpoint(points: np.ndarray) -> np.ndarray:
    """The point halfway along a polyline by arc length (its start where it has no length: SUMO's point-like
    internal lanes)."""
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
    half = s[-1] / 2
    return np.array([np.interp(half, s, points[:, 0]), np.interp(half, s, points[:, 1])])


def _stop_lines(scenario: Scenario, paths, s_log, valid, length) -> np.ndarray:
    """Per agent and step k, the distance to the stop line (the connector's start) of the nearest signal ahead on
    its path that is red or yellow during the move from k to k+1 (the state recorded at k+1: SUMO switches its
    signals before the vehicles move). SUMO's drivers heed it besides their leader (the smaller of the two
    accelerations), so the rollout does too."""
    stop_gap = np.full(s_log.shape, np.inf)
    lights = scenario.traffic_lights
    if lights is None:
        return stop_gap
    by_id = scenario.lane_graph.by_id
    starts = np.array([by_id[c].centerline[0] for c in lights.lane_ids])
    # a connector's middle tells the movements apart that share a stop line (straight on, turning)
    middles = np.array([_midpoint(by_id[c].centerline) for c in lights.lane_ids])
    stopping = (lights.states == TL_RED) | (lights.states == TL_YELLOW)  # (T, L)
    stopping = np.vstack([stopping[1:], stopping[-1:]])  # row k: the state the move from k to k+1 sees
    for i, path in enumerate(paths):
        if path is None:
            continue
        line, lateral, _ = path.project(starts)  # stop lines along this path
        _, lateral_mid, _ = path.project(middles)
        at_line = np.abs(lateral) < 1.0
        movement = at_line & (np.abs(lateral_mid) < 1.5)
        known = movement.any()  # else the log ends before the agent crosses: its movement is unknown
        for k in np.flatnonzero(valid[i]):
            ahead = line - (s_log[i, k] + length[i] / 2)
            cand = (movement if known else at_line) & stopping[k] & (ahead > -0.5)
            if not cand.any():
                continue
            nearest = float(ahead[cand].min())
            if not known and (at_line & ~stopping[k] & (np.abs(ahead - nearest) < 0.5)).any():
                continue  # some movement from that line has green: which one the agent takes is unknown
            stop_gap[i, k] = max(nearest, 0.0)
    return stop_gap


@njit(cache=True)
def _idm_speed(speed, a_max, free, s_star, gap, dt):
    """Speed after one Euler step of IDM: a (free - (s*/gap)^2), braking capped at emergencyDecel, never negative
    (s_star 0 on a free road)."""
    return max(0.0, speed + max(a_max * (free - (s_star / gap) ** 2), -SUMO_EMERGENCY_DECEL) * dt)


@njit(cache=True)
def _brake_gap(speed, decel, dt):
    """SUMO's brakeGap (Euler steps, no headway): the distance covered while braking at ``decel`` to a halt."""
    reduction = decel * dt
    steps = np.floor(speed / reduction)
    return dt * (steps * speed - reduction * steps * (steps + 1.0) / 2.0)


@njit(cache=True)
def _safe_stop_speed(gap, decel, dt):
    """SUMO's maximumSafeStopSpeedEuler with a headway of one step: the speed that still stops within gap."""
    gap -= 1e-6
    if gap <= 0.0:
        return 0.0
    b = decel * dt
    n = np.floor(0.5 - ((dt - 0.5 * np.sqrt(dt * dt + 4.0 * (dt * (2.0 * gap / b - dt) + dt * dt))) / dt))
    h = 0.5 * n * (n - 1.0) * b * dt + n * b * dt
    r = (gap - h) / (n * dt + dt)
    return n * b + r


@njit(cache=True)
def _rollout_errors(params, s_log, v_log, valid, leader, gap_log, ego_v, limit, start, simulated, leaders_log, dt,
                    trace, window, stop_gap, next_limit, next_dist, counted):
    """(G, N) summed squared position errors of every agent for every parameter row (v0, s0, T, a, b).

    simulated (N,) bool: agents driven by IDM; the others (and the ego) replay their log and act only as leaders.
    leaders_log: leaders always follow their log (so that every agent's error depends on its own row only).
    trace: (N, T) array that receives the speeds of the first parameter row, or a (0, 0) array for none.
    window: every ``window`` steps the agents restart from their logged state (0: never), so that the error
    measures car following over windows rather than the drift of a whole log. counted (N, T): the steps whose error
    is summed (the others are simulated all the same).
    """
    g_count, n = params.shape[0], s_log.shape[0]
    steps = s_log.shape[1]
    errors = np.zeros((g_count, n))
    for g in range(g_count):
        v0, s0, headway, a_max, b = params[g, 0], params[g, 1], params[g, 2], params[g, 3], params[g, 4]
        root = 2.0 * np.sqrt(a_max * b)
        stop_decel = max(min(YELLOW_MIN_DECEL, SUMO_EMERGENCY_DECEL), b)  # SUMO judges stopping at a light with it
        s = s_log[:, 0].copy()
        v = v_log[:, 0].copy()
        new_s = s.copy()
        new_v = v.copy()
        active = np.zeros(n, dtype=np.bool_)
        for k in range(steps):
            restart = window > 0 and k % window == 0
            for i in range(n):
                if k == start[i] or (restart and active[i] and valid[i, k]):
                    s[i], v[i], active[i] = s_log[i, k], v_log[i, k], True
            for i in range(n):
                if not active[i] or k == start[i] or (restart and valid[i, k]):
                    new_s[i], new_v[i] = s[i], v[i]
                    continue
                if not simulated[i]:
                    new_s[i], new_v[i] = s_log[i, k], v_log[i, k]
                    continue
                # leader as logged at the previous step, corrected by both agents' drift from their logs
                j = leader[i, k - 1]
                vi = v[i]
                desired = min(v0, limit[i, k - 1])
                free = 1.0 - (vi / desired) ** 4
                if j == -1:
                    new_v[i] = _idm_speed(vi, a_max, free, 0.0, 1.0, dt)
                else:
                    if j == -2:
                        lead_v, lead_drift = ego_v[k - 1], 0.0
                    elif leaders_log:
                        lead_v, lead_drift = v_log[j, k - 1], 0.0
                    else:
                        lead_v, lead_drift = v[j], s[j] - s_log[j, k - 1]
                    gap = gap_log[i, k - 1] + lead_drift - (s[i] - s_log[i, k - 1])
                    gap = max(gap, 1e-3)
                    s_star = s0 + max(0.0, vi * headway + vi * (vi - lead_v) / root)
                    new_v[i] = _idm_speed(vi, a_max, free, s_star, gap, dt)
                stop = stop_gap[i, k - 1]
                if stop < np.inf:  # a red or yellow signal ahead: SUMO's IDM stopSpeed
                    gap = stop - (s[i] - s_log[i, k - 1])
                    # SUMO's drivers stop for it only if they can at max(3 m/s^2, b), else drive on through
                    brake_gap = _brake_gap(vi, stop_decel, dt)
                    if gap >= brake_gap:
                        gap = max(gap - STOPLINE_GAP, brake_gap)
                        if gap < 0.01:
                            v_stop = 0.0
                        else:
                            s_star = vi * headway + vi * vi / root  # stopSpeed leaves the minimum gap out
                            v_stop = _idm_speed(vi, a_max, free, s_star, gap, dt)
                            if vi < 1e-6 and v_stop < 1e-6:  # SUMO creeps up to the line (Krauss' safe stop speed)
                                v_stop = _safe_stop_speed(gap, b, dt)
                        new_v[i] = min(new_v[i], v_stop)
                slower = next_limit[i, k - 1]
                if slower < desired and vi > slower:  # SUMO's freeSpeed: brake ahead of a lower limit
                    seen = next_dist[i, k - 1] - (s[i] - s_log[i, k - 1])
                    secure = slower * headway + slower * slower / root
                    gap = max(seen, secure)
                    v_free = _idm_speed(vi, a_max, free, vi * headway + vi * vi / root, gap, dt)
                    if seen < secure:
                        v_free = min(v_free, slower)
                    new_v[i] = min(new_v[i], v_free)
                new_s[i] = s[i] + new_v[i] * dt
            for i in range(n):
                s[i], v[i] = new_s[i], new_v[i]
                if g == 0 and trace.shape[0] > 0:
                    trace[i, k] = v[i]
                if active[i] and counted[i, k] and simulated[i]:
                    e = s[i] - s_log[i, k]
                    errors[g, i] += e * e
    return errors


def rollout_errors(params: np.ndarray, data: FollowingData, simulated: np.ndarray,
                   leaders_from_log: bool = False, window: int = 0) -> np.ndarray:
    """(G, N) squared position errors summed over valid steps, for (G, 5) parameter rows."""
    return _run(params, data, simulated, leaders_from_log, np.zeros((0, 0)), window)


def rollout_speeds(params: np.ndarray, data: FollowingData, simulated: np.ndarray,
                   leaders_from_log: bool = False) -> np.ndarray:
    """(N, T) simulated speeds for one (5,) parameter row."""
    trace = np.zeros(data.s_log.shape)
    _run(np.asarray(params, dtype=np.float64)[None], data, simulated, leaders_from_log, trace, 0)
    return trace


def _run(params, data: FollowingData, simulated, leaders_from_log: bool, trace, window: int) -> np.ndarray:
    return _rollout_errors(np.ascontiguousarray(params, dtype=np.float64), data.s_log, data.v_log, data.valid,
                           data.leader, data.gap_log, data.ego_v, data.limit, data.start,
                           np.ascontiguousarray(simulated, dtype=np.bool_), leaders_from_log, data.dt, trace,
                           int(window), data.stops(), *data.limit_drops(),
                           np.ascontiguousarray(data.counted_steps(), dtype=np.bool_))
