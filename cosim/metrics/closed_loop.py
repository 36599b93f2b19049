"""nuPlan's closed-loop metrics (specs/nuplan_closed_loop.md section 1) computed from a SimulationHistory.

Everything is geometry on the history's boxes; SUMO's own collision reports are not used here. Where nuPlan's code
differs from what it evidently meant, ``MetricOptions(nuplan_quirks=True)`` (the default) reproduces the code for
parity with published scores, and ``nuplan_quirks=False`` computes the corrected value:

* comfort smoothing window: 8 (even, as nuPlan passes it to Savitzky-Golay) vs. 7;
* yaw rate and yaw acceleration window: 5 (the extractor's 15 is never forwarded) vs. 15;
* lateral acceleration: the motion model's 0 after the first sample vs. v * yaw rate;
* progress floor: 2 m (the configuration) vs. 0.1 m (the documentation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cosim.core.history import SimulationHistory
from cosim.core.scenario import Scenario
from cosim.geometry.boxes import box_corners, boxes_intersect, obb_intersect, segment_as_box
from cosim.geometry.comfort import COMFORT_BOUNDS, savgol_matrix
from cosim.geometry.frames import REAR_AXLE_FRACTION, along_heading
from cosim.geometry.map import MetricMap
from cosim.metrics.route import corners_route, get_route, get_route_simplified, in_common_or_connected

MULTIPLIERS = ("no_ego_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
               "ego_is_making_progress")
WEIGHTS = {"ego_progress_along_expert_route": 5.0, "time_to_collision_within_bound": 5.0,
           "speed_limit_compliance": 4.0, "ego_is_comfortable": 2.0}
METRIC_NAMES = (*MULTIPLIERS, *WEIGHTS)

STOPPED_SPEED = 0.05
DRIVABLE_TOLERANCE_M = 0.3
DIRECTION_COMPLIANT_M, DIRECTION_VIOLATION_M = 2.0, 6.0
TTC_BOUND_S, TTC_HORIZON_S, TTC_STEP_S = 0.95, 3.0, 0.1
OVERSPEED_REF = 2.23
COLLISION_THRESHOLDS = {"vru": 0, "vehicle": 0, "object": 1}
_AGENT_CLASS = {"pedestrian": "vru", "bicycle": "vru", "vehicle": "vehicle", "static": "object"}


@dataclass(frozen=True)
class MetricOptions:
    nuplan_quirks: bool = True


@dataclass(frozen=True)
class Observed:
    """What the metrics see of the agents: N tracks over T samples (box centre, heading, speed, presence)."""

    ids: tuple[str, ...]
    kinds: tuple[str, ...]
    length: np.ndarray  # (N,)
    width: np.ndarray  # (N,)
    x: np.ndarray  # (N, T)
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    present: np.ndarray  # (N, T) bool


def observed_agents(scenario: Scenario, history: SimulationHistory, agents_mode: str) -> Observed:
    """The simulated agents; with log agents, also the logged ones SUMO could not carry (nuPlan replays all)."""
    a = scenario.agents
    present = history.agent_present.copy()
    state = history.agent_states.copy()
    if agents_mode == "log":
        extra = a.valid & ~present
        log = np.stack([a.x, a.y, a.yaw, a.speed], axis=-1)
        state[extra] = log[extra]
        present |= extra
    return Observed(a.ids, a.types, a.length, a.width, state[..., 0], state[..., 1], state[..., 2], state[..., 3],
                    present)


def _angle_to(heading: np.ndarray, origin: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Angle (rad, in [0, pi]) between a heading and the vector origin -> target; broadcasts."""
    v = target - origin
    h = np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    cos = (v * h).sum(axis=-1) / np.maximum(np.linalg.norm(v, axis=-1), 1e-12)
    return np.arccos(np.clip(cos, -1.0, 1.0))


# --------------------------------------------------------------------------------------------------- collisions
def collisions(ego, ego_length, ego_width, ego_corners, rear_axle, agents: Observed, common) -> list[dict]:
    """Every first contact between the ego box and a track, classified and with nuPlan's at-fault verdict."""
    ego_speed, ego_yaw = ego[:, 3], ego[:, 2]
    hit = obb_intersect(ego[None, :, 0], ego[None, :, 1], ego_yaw[None], ego_length, ego_width, agents.x, agents.y,
                        agents.yaw, agents.length[:, None], agents.width[:, None]) & agents.present  # (N, T)
    found = []
    for n in np.flatnonzero(hit.any(axis=1)):
        k = int(np.argmax(hit[n]))
        kind = agents.kinds[n]
        centre = np.array([agents.x[n, k], agents.y[n, k]])
        if ego_speed[k] <= STOPPED_SPEED:
            ctype = "STOPPED_EGO"
        elif kind == "static" or agents.speed[n, k] <= STOPPED_SPEED:
            ctype = "STOPPED_TRACK"
        elif _angle_to(ego_yaw[k], rear_axle[k], centre) > math.radians(150):
            ctype = "ACTIVE_REAR"
        elif boxes_intersect(segment_as_box(ego_corners[k, 0], ego_corners[k, 3]),
                             box_corners(agents.x[n, k], agents.y[n, k], agents.yaw[n, k], agents.length[n],
                                         agents.width[n])):
            ctype = "ACTIVE_FRONT"
        else:
            ctype = "ACTIVE_LATERAL"
        at_fault = ctype in ("ACTIVE_FRONT", "STOPPED_TRACK") or (ctype == "ACTIVE_LATERAL" and not common[k])
        v_a = 0.0 if kind == "static" else float(agents.speed[n, k])
        v_e = float(ego_speed[k])
        delta_v = 0.5 * math.sqrt(max(v_e ** 2 + v_a ** 2 - 2 * v_e * v_a * math.cos(ego_yaw[k] - agents.yaw[n, k]),
                                      0.0))
        found.append({"step": k, "id": agents.ids[n], "agent_type": kind, "type": ctype, "at_fault": at_fault,
                      "delta_v": round(delta_v, 4)})
    return sorted(found, key=lambda c: (c["step"], c["id"]))


def collision_score(found: list[dict]) -> float:
    counts = dict.fromkeys(COLLISION_THRESHOLDS, 0)
    for c in found:
        if c["at_fault"]:
            counts[_AGENT_CLASS.get(c["agent_type"], "object")] += 1
    return float(np.prod([max(0.0, 1.0 - counts[c] / (t + 1)) for c, t in COLLISION_THRESHOLDS.items()]))


# --------------------------------------------------------------------------------------------------- map metrics
def drivable_area_compliance(m: MetricMap, ego_corners, corner_routes, ego_route) -> float:
    """0 if any corner was ever more than 0.3 m outside both the lanes and the drivable area, else 1."""
    flat = ego_corners.reshape(-1, 2)
    inside = m.in_drivable_area(flat).reshape(-1, 4)
    dist_drivable = m.distance_to_drivable(flat).reshape(-1, 4)
    for k in range(len(ego_corners)):
        for c in range(4):
            if corner_routes[k][c] or inside[k, c]:
                continue
            near_lane = any(m.lanes[lane].polygon.distance(_point(ego_corners[k, c])) < DRIVABLE_TOLERANCE_M
                            for lane in ego_route[k])
            if not near_lane and not dist_drivable[k, c] < DRIVABLE_TOLERANCE_M:
                return 0.0
    return 1.0


def _point(xy):
    from shapely.geometry import Point

    return Point(float(xy[0]), float(xy[1]))


def driving_direction(m: MetricMap, centre: np.ndarray, ego_route, dt: float) -> tuple[float, float]:
    """(score, worst backwards progress in metres over any 1-s window)."""
    steps = len(centre)
    first = np.array([entry[0] if entry else -1 for entry in ego_route])
    s = np.zeros(steps)
    for lane in set(first.tolist()) - {-1}:
        at = first == lane
        s[at] = m.arc_length(lane, centre[at])
    same = np.r_[False, (first[1:] == first[:-1]) & (first[1:] >= 0)]
    progress = np.where(same & (s != 0.0), s - np.r_[0.0, s[:-1]], 0.0)
    n = round(1.0 / dt)
    csum = np.concatenate([[0.0], np.cumsum(progress)])
    idx = np.arange(steps)
    window = csum[idx + 1] - csum[np.maximum(0, idx - n)]
    worst = abs(float(window.min()))
    score = 1.0 if worst < DIRECTION_COMPLIANT_M else 0.5 if worst < DIRECTION_VIOLATION_M else 0.0
    return score, worst


def _route_pairs(m: MetricMap, expert_route) -> list[tuple[str, int]]:
    """(roadblock id, lane index of its baseline) for each change of roadblock along the simplified route."""
    pairs: list[tuple[str, int]] = []
    for entry in get_route_simplified(expert_route):
        rb = m.lanes[entry[0]].roadblock
        if not pairs or pairs[-1][0] != rb:
            pairs.append((rb, entry[0]))
    return pairs


def _progress_along(m: MetricMap, pairs, xy: np.ndarray) -> float:
    """nuPlan's per-frame progress along a roadblock/baseline list, summed."""
    if not pairs:
        return 0.0
    inside = m.roadblocks_containing(xy)
    arc = {lane: m.arc_length(lane, xy) for lane in {lane for _, lane in pairs}}  # (K,) per route baseline

    def locate(lane: int, point) -> float:
        return float(m.arc_length(lane, np.asarray(point, dtype=np.float64)[None])[0])

    cur = 0
    s_prev = float(arc[pairs[0][1]][0])
    total = 0.0
    for k in range(1, len(xy)):
        rb, lane = pairs[cur]
        if rb in inside[k]:
            total += arc[lane][k] - s_prev
            s_prev = float(arc[lane][k])
            continue
        nxt = next((j for j in range(cur + 1, len(pairs)) if pairs[j][0] in inside[k]), None)
        if nxt is None:
            continue
        step = m.lanes[lane].baseline.length - s_prev
        prev_end = m.lanes[lane].baseline.coords[-1]
        for skipped in range(cur + 1, nxt):
            skipped_lane = pairs[skipped][1]
            next_start = m.lanes[pairs[skipped + 1][1]].baseline.coords[0]
            step += locate(skipped_lane, next_start) - locate(skipped_lane, prev_end)
            prev_end = m.lanes[skipped_lane].baseline.coords[-1]
        new_lane = pairs[nxt][1]
        step += float(arc[new_lane][k]) - locate(new_lane, prev_end)
        total += step
        cur, s_prev = nxt, float(arc[new_lane][k])
    return total


def progress_ratio(m: MetricMap, expert_xy, ego_xy, threshold_m: float, expert_yaw=None
                   ) -> tuple[float, float, float]:
    """(ratio, ego progress, expert progress) along the expert's route (expert_yaw: its headings, see get_route)."""
    expert_route = get_route(m, expert_xy, expert_yaw)
    pairs = _route_pairs(m, expert_route)
    if not pairs:
        return 1.0, 0.0, 0.0
    p_ego = _progress_along(m, pairs, ego_xy)
    p_exp = _progress_along(m, pairs, expert_xy)
    if p_ego < -threshold_m:
        return 0.0, p_ego, p_exp
    return min(1.0, max(p_ego, threshold_m) / max(p_exp, threshold_m)), p_ego, p_exp


def speed_limit_compliance(m: MetricMap, ego_route, speed: np.ndarray, dt: float) -> float:
    overspeed = np.zeros(len(speed))
    for k, entry in enumerate(ego_route):
        if not entry:
            continue
        if not m.lanes[entry[0]].is_connector:
            limits = [m.lanes[entry[0]].speed_limit]
        else:
            limits = [m.lanes[o].speed_limit for c in entry for o in (*m.lanes[c].incoming, *m.lanes[c].outgoing)]
        if not limits or any(not lim for lim in limits):
            continue
        overspeed[k] = max(0.0, speed[k] - max(limits))
    if not overspeed.any():
        return 1.0
    duration = (len(speed) - 1) * dt
    if duration <= 0:
        return 1.0
    return max(0.0, 1.0 - overspeed.sum() * dt / (OVERSPEED_REF * duration))


# --------------------------------------------------------------------------------------------------- TTC
def time_to_collision(ego, ego_length, ego_width, rear_axle, agents: Observed, found, common, in_intersection,
                      dt_proj: float = TTC_STEP_S) -> np.ndarray:
    """(T,) nuPlan's TTC per sample: constant-velocity projection along each body's heading for 3 s."""
    steps = ego.shape[0]
    ttc = np.full(steps, np.inf)
    collided_at = {c["id"]: c["step"] for c in found}
    fault_steps = {c["step"] for c in found if c["at_fault"]}
    row_of = {agent_id: i for i, agent_id in enumerate(agents.ids)}
    not_collided = np.ones(agents.present.shape, dtype=bool)
    for agent_id, k in collided_at.items():
        not_collided[row_of[agent_id], k:] = False
    centres = np.stack([agents.x, agents.y], axis=-1)  # (N, T, 2)
    angle = _angle_to(ego[None, :, 2], rear_axle[None], centres)
    relaxed = (~common | in_intersection)[None]
    candidate = agents.present & not_collided & ((angle < math.radians(30)) | (relaxed & (angle <= math.radians(150))))
    moving = ego[:, 3] > 0.005
    candidate &= moving[None]
    times = np.arange(TTC_STEP_S, TTC_HORIZON_S, TTC_STEP_S)  # 29 look-aheads
    n_idx, k_idx = np.nonzero(candidate)
    if len(k_idx):
        e_disp = ego[k_idx, 3:4] * np.column_stack([np.cos(ego[k_idx, 2]), np.sin(ego[k_idx, 2])]) * dt_proj
        a_yaw, a_speed = agents.yaw[n_idx, k_idx], agents.speed[n_idx, k_idx]
        a_disp = a_speed[:, None] * np.column_stack([np.cos(a_yaw), np.sin(a_yaw)]) * dt_proj
        half = TTC_HORIZON_S / dt_proj / 2
        # elongated boxes over the whole horizon: pairs that cannot meet are dropped first
        keep = obb_intersect(ego[k_idx, 0] + half * e_disp[:, 0], ego[k_idx, 1] + half * e_disp[:, 1], ego[k_idx, 2],
                             ego_length + np.linalg.norm(2 * half * e_disp, axis=1), ego_width,
                             agents.x[n_idx, k_idx] + half * a_disp[:, 0], agents.y[n_idx, k_idx] + half * a_disp[:, 1],
                             a_yaw, agents.length[n_idx] + np.linalg.norm(2 * half * a_disp, axis=1),
                             agents.width[n_idx])
        n_idx, k_idx, e_disp, a_disp, a_yaw = n_idx[keep], k_idx[keep], e_disp[keep], a_disp[keep], a_yaw[keep]
        if len(k_idx):
            j = (times / dt_proj).round()[None, :]  # (1, H)
            hit = obb_intersect(ego[k_idx, 0, None] + j * e_disp[:, :1], ego[k_idx, 1, None] + j * e_disp[:, 1:],
                                ego[k_idx, 2, None], ego_length, ego_width,
                                agents.x[n_idx, k_idx, None] + j * a_disp[:, :1],
                                agents.y[n_idx, k_idx, None] + j * a_disp[:, 1:], a_yaw[:, None],
                                agents.length[n_idx, None], agents.width[n_idx, None])  # (P, H)
            first = np.where(hit.any(axis=1), times[np.argmax(hit, axis=1)], np.inf)
            np.minimum.at(ttc, k_idx, first)
    for k in fault_steps:
        ttc[k] = 0.0
    return ttc


# --------------------------------------------------------------------------------------------------- comfort
def _savgol(x: np.ndarray, window: int, poly: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    window = min(window, len(x))
    if window <= poly:
        return np.round(np.gradient(x, delta) if deriv else x, 8)
    return np.round(savgol_matrix(len(x), window, poly, deriv, float(delta)) @ x, 8)


def _backward_difference(x: np.ndarray, dt: float) -> np.ndarray:
    """(x_k - x_{k-1}) / dt, the first sample taking the second's value."""
    out = np.zeros_like(x)
    out[1:] = np.diff(x) / dt
    if len(x) > 1:
        out[0] = out[1]
    return out


def _forward_difference(x: np.ndarray, dt: float) -> np.ndarray:
    """(x_{k+1} - x_k) / dt, the last sample taking the one before's value."""
    out = np.zeros_like(x)
    out[:-1] = np.diff(x) / dt
    if len(x) > 1:
        out[-1] = out[-2]
    return out


def comfort_signals(ego: np.ndarray, ego_length: float, dt: float, first_lat_accel: float,
                    options: MetricOptions) -> dict[str, np.ndarray]:
    """The six comfort signals of nuPlan from (T, 4) ego centre states, with the ego's dynamic state as nuPlan's
    kinematic bicycle model stores it (specs/nuplan_closed_loop.md 2.4): the acceleration is the one that brought
    the state's speed (a backward difference: v_k = v_{k-1} + a_k dt); the yaw rate is the state's own,
    v_k tan(delta_k) / L, the rate that turns the ego over the *next* step (a forward difference: yaw_{k+1} = yaw_k +
    omega_k dt), held at the last sample; the yaw acceleration is the change of that yaw rate from the previous
    state (a backward difference of it)."""
    quirks = options.nuplan_quirks
    speed, yaw = ego[:, 3], np.unwrap(ego[:, 2])
    accel = _backward_difference(speed, dt)
    omega = _forward_difference(yaw, dt)
    alpha = _backward_difference(omega, dt)
    d = REAR_AXLE_FRACTION * ego_length
    if quirks:  # the kinematic bicycle model sets lateral acceleration to 0 after the first (logged) sample
        lat = np.zeros_like(speed)
        lat[0] = first_lat_accel
    else:
        lat = speed * omega
    centre_lon = accel + d * omega ** 2 + d * alpha
    smooth_window = 8 if quirks else 7
    yaw_window = 5 if quirks else 15
    lon_s = _savgol(centre_lon, smooth_window, 2)
    lat_s = _savgol(lat, smooth_window, 2)
    magnitude = _savgol(np.hypot(accel, lat), smooth_window, 2)
    return {
        "lon_acceleration": lon_s,
        "lat_acceleration": lat_s,
        "jerk": _savgol(magnitude, 15, 2, deriv=1, delta=dt),
        "lon_jerk": _savgol(lon_s, 15, 2, deriv=1, delta=dt),
        "yaw_rate": _savgol(yaw, yaw_window, 2, deriv=1, delta=dt),
        "yaw_acceleration": _savgol(yaw, yaw_window, 3, deriv=2, delta=dt),
    }


def comfort_score(signals: dict[str, np.ndarray]) -> tuple[float, list[str]]:
    failed = [name for name, x in signals.items()
              if not np.all((x > COMFORT_BOUNDS[name][0]) & (x < COMFORT_BOUNDS[name][1]))]
    return (0.0 if failed else 1.0), failed


# --------------------------------------------------------------------------------------------------- all
def scenario_score(values: dict[str, float]) -> float:
    """nuPlan's CLS of one scenario: product of the multipliers times the weighted mean of the others."""
    multiplier = float(np.prod([values[name] for name in MULTIPLIERS]))
    weighted = sum(w * values[name] for name, w in WEIGHTS.items()) / sum(WEIGHTS.values())
    return multiplier * weighted


def compute_metrics(scenario: Scenario, history: SimulationHistory, agents_mode: str,
                    options: MetricOptions = MetricOptions(), metric_map: MetricMap | None = None) -> dict:
    """All closed-loop metrics of one run under nuPlan's names, ``score`` and the details behind them."""
    m = metric_map or MetricMap(scenario.lane_graph)
    dt = history.dt
    ego = history.ego
    length, width = float(scenario.ego.length[0]), float(scenario.ego.width[0])
    centre = ego[:, :2]
    rear_axle = np.column_stack(along_heading(ego[:, 0], ego[:, 1], ego[:, 2], -(REAR_AXLE_FRACTION * length)))
    corners = box_corners(ego[:, 0], ego[:, 1], ego[:, 2], length, width)
    ego_route = get_route(m, centre, ego[:, 2])
    corner_routes = corners_route(m, corners, ego[:, 2])
    common = in_common_or_connected(m, corner_routes)
    agents = observed_agents(scenario, history, agents_mode)

    found = collisions(ego, length, width, corners, rear_axle, agents, common)
    ttc = time_to_collision(ego, length, width, rear_axle, agents, found, common, m.in_intersection(rear_axle))
    direction, backwards = driving_direction(m, centre, ego_route, dt)
    log_ego = scenario.ego
    expert = np.column_stack([log_ego.x[0], log_ego.y[0]])
    threshold = 2.0 if options.nuplan_quirks else 0.1
    ratio, p_ego, p_exp = progress_ratio(m, expert, centre, threshold, log_ego.yaw[0])
    first_lat = float(log_ego.speed[0, 0] * (np.unwrap(log_ego.yaw[0])[1] - log_ego.yaw[0, 0]) / dt) \
        if scenario.num_steps > 1 else 0.0
    signals = comfort_signals(ego, length, dt, first_lat, options)
    comfortable, failed = comfort_score(signals)
    values = {
        "no_ego_at_fault_collisions": collision_score(found),
        "drivable_area_compliance": drivable_area_compliance(m, corners, corner_routes, ego_route),
        "driving_direction_compliance": direction,
        "ego_is_making_progress": 1.0 if ratio >= 0.2 else 0.0,
        "ego_progress_along_expert_route": ratio,
        "time_to_collision_within_bound": 1.0 if np.all(ttc > TTC_BOUND_S) else 0.0,
        "speed_limit_compliance": speed_limit_compliance(m, ego_route, ego[:, 3], dt),
        "ego_is_comfortable": comfortable,
    }
    values["score"] = scenario_score(values)
    details = {
        "variant": "nuplan" if options.nuplan_quirks else "corrected",
        "collisions": found, "min_ttc_s": float(ttc.min()) if np.isfinite(ttc.min()) else None,
        "worst_backwards_m": round(backwards, 4), "ego_progress_m": round(p_ego, 3),
        "expert_progress_m": round(p_exp, 3), "comfort_failed": failed,
        "steps_off_single_lane": int((~common).sum()),
    }
    return {**{k: round(v, 6) for k, v in values.items()}, "details": details}
