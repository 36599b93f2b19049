"""Ego control, the IDM planner and PDM-Closed, against hand-computed expectations."""

import math
from dataclasses import replace

import numpy as np
import pytest
from builders import DT, scenario, straight_road, track_from_speeds

from cosim.core import Lane, LaneGraph
from cosim.experiment.runner import RunConfig, simulate
from cosim.geometry import VehicleGeometry
from cosim.planning import make_planner
from cosim.planning.base import Observation, PlannerInit
from cosim.planning.control import EgoController, TrackerParams
from cosim.planning.pdm import Occupancy, PDMClosedPlanner, PDMParams, _idm_unroll, make_forecast, scored_steps

GEOMETRY = VehicleGeometry.scaled(5.176, 2.297)  # nuPlan's Pacifica exactly


def _lon_lat_error(controller: EgoController, ref_rear: np.ndarray) -> tuple[float, float]:
    x, y = controller.state[0, :2]
    dx, dy = x - ref_rear[0], y - ref_rear[1]
    return (dx * math.cos(ref_rear[2]) + dy * math.sin(ref_rear[2]),
            -dx * math.sin(ref_rear[2]) + dy * math.cos(ref_rear[2]))


def test_lqr_tracks_a_straight_path_from_a_lateral_offset():
    t = np.arange(300) * DT
    rear = np.column_stack([10 * t, np.zeros_like(t), np.zeros_like(t), np.full_like(t, 10.0)])
    center = GEOMETRY.rear_to_center(rear)
    start = center[0].copy()
    start[1] += 0.5
    controller = EgoController(GEOMETRY, start)
    lateral = []
    for k in range(200):
        controller.step(center[k:k + 81])
        lateral.append(_lon_lat_error(controller, rear[k + 1])[1])
    lateral = np.abs(lateral)
    assert lateral[0] > 0.4  # it starts off the path
    assert lateral[50:].max() < 0.1  # within 10 cm after 5 s
    assert lateral[150:].max() < 0.02


def test_lqr_tracks_a_circle():
    """Radius 50 m at 8 m/s, starting with the wheels straight (the circle needs atan(L / R) of steering)."""
    t = np.arange(420) * DT
    radius, speed = 50.0, 8.0
    angle = speed / radius * t
    rear = np.column_stack([radius * np.sin(angle), radius * (1 - np.cos(angle)), angle, np.full_like(t, speed)])
    controller = EgoController(GEOMETRY, GEOMETRY.rear_to_center(rear[0]))
    center = GEOMETRY.rear_to_center(rear)
    errors = []
    for k in range(300):
        controller.step(center[k:k + 81])
        errors.append(_lon_lat_error(controller, rear[k + 1]))
    lon, lat = np.abs(np.array(errors)).T
    assert lat[100:].max() < 0.06 and lat[-20:].max() < 0.02  # below 6 cm after 10 s, 2 cm after 30 s
    assert np.hypot(lon, lat).max() < 0.6  # nuPlan's tracker feeds back speed, not position: slow along-track drift
    assert controller.state[0, 5] == pytest.approx(math.atan(GEOMETRY.wheel_base / radius), abs=1e-3)


def test_idm_acceleration_is_the_textbook_formula():
    """One proposal, leader updated every step: the first accelerations equal PDM's IDM by hand."""
    p = PDMParams(leader_every=1)
    v0, lead_speed, gap0 = 12.0, 4.0, 30.0
    front = GEOMETRY.length / 2 + GEOMETRY.rear_axle_to_center
    f = 50  # occupancy maps every 0.2 s, as PDM samples them
    t = np.arange(f) * 2 * DT
    arc = (gap0 + front + 2.0 + lead_speed * t)[None, None]  # leader's rear 2 m behind its centre
    along = np.full((1, 1, f), 2.0)
    idm = np.array([p.s0, p.headway, p.accel, p.decel, p.exponent, p.dt, front, GEOMETRY.length / 2, 1, 2 * f - 1])
    progress, speed = _idm_unroll(np.zeros(1), 10.0, np.array([v0]), np.array([1000.0]), arc, along,
                                  np.ones((1, 1, f), bool), np.full((1, 1, f), lead_speed), idm, 30)
    # PDM's batch IDM as tuplan_garage writes it (spec 3.5): s0 1 m, T 1.5 s, a 1.5, b 3.0, exponent 10
    s0, headway, a_max, b_max = 1.0, 1.5, 1.5, 3.0
    for k in range(1, 20):
        v, x = speed[0, k - 1], progress[0, k - 1]
        gap = max(arc[0, 0, k // 2] - 2.0 - (x + front), s0)  # the leader as seen at map k // 2
        s_star = s0 + v * headway + v * (v - lead_speed) / (2 * math.sqrt(a_max * b_max))
        expected = min(max(a_max * (1 - (v / v0) ** 10 - (s_star / gap) ** 2), -b_max), a_max)
        assert (speed[0, k] - v) / DT == pytest.approx(expected, abs=1e-9)
        assert progress[0, k] == pytest.approx(x + DT * v)


def _pdm(graph=None, route=("L0",), limit_lanes=None):
    graph = graph or straight_road(2, 800.0, speed=15.0)
    return PDMClosedPlanner(PlannerInit(graph, route, None, DT), GEOMETRY)


def _obs(ego_center, agents=(), step=0):
    """agents: (id, kind, x, y, yaw, speed, length, width)."""
    history = np.array([ego_center, ego_center], dtype=float)
    ids = tuple(a[0] for a in agents)
    kinds = tuple(a[1] for a in agents)
    states = np.array([a[2:6] for a in agents], dtype=float).reshape(len(agents), 4)
    sizes = np.array([a[6:8] for a in agents], dtype=float).reshape(len(agents), 2)
    past = np.full((len(ids), 20, 4), np.nan)  # only the present state known
    past[:, -1] = states
    return Observation(step, step * DT, history, ids, kinds, states, sizes, {}, past, ~np.isnan(past[..., 0]))


def test_proposal_geometry_offsets_and_speed_fractions():
    planner = _pdm()
    planner.plan(_obs([100.0, 0.0, 0.0, 10.0]))
    center, right, left = planner.paths
    s = np.linspace(5, 700, 50)
    c, r, l_ = center.interpolate(s), right.interpolate(s), left.interpolate(s)
    assert np.allclose(r[:, 1] - c[:, 1], -1.0) and np.allclose(l_[:, 1] - c[:, 1], 1.0)  # +-1 m, left positive
    path_of, v0 = planner.proposal_targets(15.0)
    assert list(path_of) == [0] * 5 + [1] * 5 + [2] * 5
    assert v0 == pytest.approx([3.0, 6.0, 9.0, 12.0, 15.0] * 3)


def test_scorer_picks_the_only_collision_free_proposal():
    """Hand-made simulated trajectories: 14 drive into a parked car 20 m ahead, one stops 10 m short of it."""
    planner = _pdm()
    obs = _obs([100.0, 0.0, 0.0, 8.0], [("parked", "vehicle", 130.0, 0.0, 0.0, 0.0, 4.5, 2.0)])
    planner.plan(obs)  # builds the paths
    forecast = make_forecast(obs, obs.ego_history[-1], planner.params, set(), [], 82)
    sim = np.zeros((15, 41, 7))
    t = np.arange(41) * DT
    for j in range(15):
        v = np.full(41, 8.0) if j != 9 else np.maximum(8.0 - 4.0 * t, 0.0)
        x = 100.0 - GEOMETRY.rear_axle_to_center + np.concatenate([[0.0], np.cumsum(v[:-1] * DT)])
        sim[j, :, 0], sim[j, :, 3] = x, v
        sim[j, 1:, 4] = np.diff(v) / DT
    occupancy = forecast.occupancy(scored_steps(planner.params))
    scores, fault_step = planner._score(sim, forecast, occupancy, planner.paths[0])
    assert int(np.argmax(scores)) == 9
    assert np.isfinite(fault_step[np.arange(15) != 9]).all() and not np.isfinite(fault_step[9])
    assert scores[np.arange(15) != 9].max() == 0.0


def test_emergency_brake_when_every_proposal_collides():
    """Slow ego (4 m/s) with a stopped car 1 m ahead of its bumper: nothing avoids it within 2 s."""
    planner = _pdm()
    ego = [100.0, 0.0, 0.0, 4.0]
    car_x = 100.0 + GEOMETRY.length / 2 + 1.0 + 2.25
    trajectory = planner.plan(_obs(ego, [("stopped", "vehicle", car_x, 0.0, 0.0, 0.0, 4.5, 2.0)]))
    v = 4.0
    c = 1.1 * (v + max(-10 * v, -4.05))  # PDM: u = clip(-10 v, -4.05, 2.4), c = 1.1 (v + u)
    expected_x = 100.0 + c * np.arange(81) * DT
    assert trajectory.states[:, 0] == pytest.approx(expected_x)
    assert np.all(trajectory.states[:, 1] == 0.0)


def test_plans_never_depend_on_future_log_states():
    steps = 60
    ego = track_from_speeds(100.0, 0.0, np.full(steps, 8.0))
    lead = track_from_speeds(140.0, 0.0, np.full(steps, 6.0))
    base = scenario(straight_road(2, 800.0, speed=15.0), ego, ["lead"], [lead], route=("L0",))
    future = replace(base, agents=replace(base.agents, x=base.agents.x.copy()), ego=replace(base.ego,
                                                                                          x=base.ego.x.copy()))
    cut = 30
    future.agents.x[:, cut:] += 25.0  # the lead car's future is different...
    future.ego.x[:, cut:] -= 10.0  # ...and so is the expert's
    for name in ("idm", "idm-pdm", "pdm-closed"):
        _, a = simulate(base, RunConfig(planner=name, agents="log"))
        _, b = simulate(future, RunConfig(planner=name, agents="log"))
        assert np.array_equal(a.plans[:cut - 1], b.plans[:cut - 1]), name  # plans up to the change are equal
        assert not np.array_equal(a.plans[cut:], b.plans[cut:])  # and the change is seen once it happens
        assert make_planner(name, base).name == name


def test_tracker_parameters_are_nuplans():
    p = TrackerParams()
    assert (p.q_longitudinal, p.r_longitudinal, p.q_lateral, p.r_lateral, p.horizon) == (10.0, 1.0, (1.0, 10.0, 0.0),
                                                                                          1.0, 10)
    assert (p.jerk_penalty, p.curvature_rate_penalty, p.stopping_gain, p.stopping_velocity) == (1e-4, 1e-2, 0.5, 0.2)


def _straight_sim(speeds, x0=100.0, y=0.0):
    """(J, 41, 7) rear-axle states at constant speeds along +x (what PDM's simulation of proposals returns)."""
    sim = np.zeros((len(speeds), 41, 7))
    t = np.arange(41) * DT
    for j, v in enumerate(speeds):
        sim[j, :, 0] = x0 - GEOMETRY.rear_axle_to_center + v * t
        sim[j, :, 1] = y
        sim[j, :, 3] = v
    return sim


def test_scorer_weighs_progress_ttc_and_comfort_as_pdm_does():
    """15 collision-free proposals at 2..9 m/s: one with a 3 m/s^2 acceleration (uncomfortable), the fastest
    closing 4 m/s on a car so that it ends 2 m behind it (TTC within 0.9 s fails). PDM's score:
    (5 progress / best progress + 5 TTC + 2 comfort) / 12 with every multiplier 1."""
    planner = _pdm()
    speeds = 2.0 + 0.5 * np.arange(15)
    ego_front_end = 100.0 + GEOMETRY.length / 2 + speeds[-1] * 4.0
    car = ("lead", "vehicle", ego_front_end + 2.0 + 2.25 - 5.0 * 4.0, 0.0, 0.0, 5.0, 4.5, 2.0)
    obs = _obs([100.0, 0.0, 0.0, 8.0], [car])
    planner.plan(obs)
    forecast = make_forecast(obs, obs.ego_history[-1], planner.params, set(), [], 82)
    sim = _straight_sim(speeds)
    sim[3, :, 4] = 3.0  # above nuPlan's 2.40 m/s^2 bound all along
    occupancy = forecast.occupancy(scored_steps(planner.params))
    scores, fault_step = planner._score(sim, forecast, occupancy, planner.paths[0])
    assert not np.isfinite(fault_step).any()
    progress = speeds / speeds.max()
    ttc = np.ones(15)
    ttc[14] = 0.0
    comfort = np.ones(15)
    comfort[3] = 0.0
    np.testing.assert_allclose(scores, (5 * progress + 5 * ttc + 2 * comfort) / 12, atol=1e-12)


def test_a_reactive_worlds_ttc_projects_each_agent_from_the_step_as_nuplans_metric_does():
    """The ego at 8 m/s 8.3 m behind a car standing now that the world predicts pulling away at 5 m/s^2 (x = 2.5 t^2,
    maps every 0.2 s). nuPlan's metric translates the car it sees at each step along its heading at its speed of that
    step: 0.3 s on, the car has moved 0.1 m at 1 m/s, and the ego, 2.3 m closer, closes 7.2 m more in 0.9 s while the
    car moves 0.9 m: the look-ahead meets it (TTC fails). Reading the prediction at the look-ahead instead (PDM's
    way, right for a constant-velocity forecast) credits the car's acceleration before it happens and passes; neither
    box ever touches the other (closest 1.1 m). Both expectations come from a 1-D calculation on the lane."""
    planner = _pdm()
    gap = 8.3
    ego_front = 100.0 + GEOMETRY.length / 2
    car_x = ego_front + gap + 2.25
    obs = _obs([100.0, 0.0, 0.0, 8.0], [("pulls away", "vehicle", car_x, 0.0, 0.0, 0.0, 4.5, 2.0)])
    planner.plan(obs)
    forecast = make_forecast(obs, obs.ego_history[-1], planner.params, set(), [], 82)
    t_maps = 0.2 * np.arange(scored_steps(planner.params) // 2 + 1)
    x = car_x + 2.5 * t_maps ** 2
    sim = _straight_sim([8.0])

    def metric_like(from_step: bool) -> float:
        for k in range(41):
            for d in (0, 3, 6, 9):
                rear = (x[k // 2] + 5.0 * t_maps[k // 2] * d * DT if from_step else x[min((k + d) // 2, len(x) - 1)])
                if ego_front + 8.0 * (k + d) * DT >= rear - 2.25:
                    return 0.0
        return 1.0

    assert (metric_like(True), metric_like(False)) == (0.0, 1.0)
    for from_step in (True, False):
        occupancy = Occupancy(x[None, None], np.zeros((1, 1, len(x))), np.zeros((1, 1, len(x))),
                              5.0 * t_maps[None, None], ttc_from_step=from_step)
        scores, fault_step = planner._score(sim, forecast, occupancy, planner.paths[0])
        assert not np.isfinite(fault_step).any()
        assert scores[0] == pytest.approx((5 + 5 * metric_like(from_step) + 2) / 12)


def test_scorer_zeroes_proposals_off_the_road_or_against_traffic():
    """PDM's multipliers on hand-made proposals: a corner beyond the road's edge -> 0; in the oncoming lane for
    20 m -> 0, for 4 m (2 to 6 m) -> 0.5, which also scales its progress before the normalisation."""
    road = Lane("L0", np.array([[0.0, 0.0], [800.0, 0.0]]), 3.2, 15.0)
    oncoming = Lane("O", np.array([[800.0, -3.2], [0.0, -3.2]]), 3.2, 15.0)
    planner = PDMClosedPlanner(PlannerInit(LaneGraph((road, oncoming)), ("L0",), None, DT), GEOMETRY)
    obs = _obs([100.0, 0.0, 0.0, 5.0])
    planner.plan(obs)
    forecast = make_forecast(obs, obs.ego_history[-1], planner.params, set(), [], 82)
    sim = _straight_sim([5.0, 5.0, 5.0, 1.0])
    sim[1, 20:, 1] = 3.0  # left of the road: the box reaches 4.1 m, 2.5 m beyond its edge at 1.6 m
    sim[2:, :, 1] = -3.2  # in the oncoming lane all along: 20 m and 4 m travelled there
    scores, _ = planner._score(sim, forecast, forecast.occupancy(scored_steps(planner.params)), planner.paths[0])
    assert scores[0] == pytest.approx(1.0) and scores[1] == 0.0 and scores[2] == 0.0
    progress = 4.0 * 0.5 / 20.0  # raw progress x multiplier, over the best raw progress (proposal 0's 20 m)
    assert scores[3] == pytest.approx(0.5 * (5 * progress + 5 + 2) / 12)


def test_no_emergency_brake_on_a_free_road():
    planner = _pdm()
    trajectory = planner.plan(_obs([100.0, 0.0, 0.0, 4.0]))
    assert trajectory.proposals is not None  # the chosen proposal, not the brake line (which has none)
    assert trajectory.states[-1, 3] > 4.0  # it speeds up towards the limit instead of braking


def test_centerline_follows_the_route_and_continues_past_it():
    from cosim.geometry.map import MetricMap
    from cosim.planning.centerline import EXTENSION_M, centerline

    a = Lane("A", np.array([[0.0, 0.0], [50.0, 0.0]]), 3.5, 10.0, successors=("B1", "B2"))
    b1 = Lane("B1", np.array([[50.0, 0.0], [100.0, 0.0]]), 3.5, 10.0, predecessors=("A",), successors=("C",))
    b2 = Lane("B2", np.array([[50.0, 0.0], [100.0, 30.0]]), 3.5, 10.0, predecessors=("A",), successors=("D",))
    c = Lane("C", np.array([[100.0, 0.0], [300.0, 0.0]]), 3.5, 10.0, predecessors=("B1",))
    d = Lane("D", np.array([[100.0, 30.0], [300.0, 30.0]]), 3.5, 10.0, predecessors=("B2",))
    graph = LaneGraph((a, b1, b2, c, d))
    m = MetricMap(graph)
    path, lanes = centerline(graph, m, ("A", "B2"), np.array([5.0, 0.0]), 0.0)
    assert [m.lanes[i].id for i in lanes] == ["A", "B2", "D"]  # the route's fork, then straight on past the route
    assert path.length == pytest.approx(50.0 + math.hypot(50.0, 30.0) + 200.0)
    assert EXTENSION_M <= 200.0
    # an empty route: the lane holding the rear axle, continued straight on (the straighter branch)
    path, lanes = centerline(graph, m, (), np.array([5.0, 0.0]), 0.0)
    assert [m.lanes[i].id for i in lanes][:3] == ["A", "B1", "C"]


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _nuplan_tracker_step(state, poses, wheel_base, dt=0.1):
    """One step of nuPlan's LQR tracker and kinematic bicycle written out from specs/nuplan_closed_loop.md 2.4 in
    plain matrix form (regularised least squares for the profiles, the 10-step lateral model as a product of its
    step matrices): the independent reference for EgoController. state: rear-axle (x, y, yaw, v, a, delta, rate);
    poses: (K, 3) rear-axle reference poses at 0.1 s from now."""
    x, y, yaw, v, a, delta, _ = state
    m = len(poses) - 1
    disp = np.diff(poses[:, :2], axis=0)
    heading = poses[:-1, 2]
    # velocity profile: disp_k = dir(heading_k) (v0 dt + dt^2 sum_{j<k} a_j), jerk penalty 1e-4 on a differences
    rows = []
    for k in range(m):
        coeff = np.r_[dt, dt ** 2 * (np.arange(m - 1) < k)]
        rows += [np.cos(heading[k]) * coeff, np.sin(heading[k]) * coeff]
    jerk = [np.r_[0.0, np.eye(m - 1)[j + 1] - np.eye(m - 1)[j]] * math.sqrt(1e-4) for j in range(m - 2)]
    sol = np.linalg.lstsq(np.array(rows + jerk), np.r_[disp.ravel(), np.zeros(len(jerk))], rcond=None)[0]
    velocity = sol[0] + dt * np.r_[0.0, np.cumsum(sol[1:])]
    # curvature profile: dyaw_k = v_k dt (kappa0 + dt sum_{j<k} kdot_j), penalties 1e-2 on kdot, 1e-10 on kappa0
    dyaw = _wrap(np.diff(poses[:, 2]))
    rows = [velocity[k] * dt * np.r_[1.0, dt * (np.arange(m - 1) < k)] for k in range(m)]
    reg = np.diag(np.r_[math.sqrt(1e-10), np.full(m - 1, math.sqrt(1e-2))])
    sol = np.linalg.lstsq(np.vstack([rows, reg]), np.r_[dyaw, np.zeros(m)], rcond=None)[0]
    curvature = sol[0] + dt * np.r_[0.0, np.cumsum(sol[1:])]
    v_ref = velocity[min(10, m - 1)]
    kappa = curvature[np.minimum(np.arange(10), m - 1)]
    rx, ry, ryaw = poses[0]
    lateral = -(x - rx) * math.sin(ryaw) + (y - ry) * math.cos(ryaw)
    if v_ref <= 0.2 and v <= 0.2:
        accel, rate_cmd = -0.5 * (v - v_ref), 0.0
    else:
        accel = -(1.0 * 10.0) / (1.0 * 10.0 * 1.0 + 1.0) * (v - v_ref)  # B = 10 x 0.1 s, Q 10, R 1
        big_a, big_b, big_g = np.eye(3), np.zeros(3), np.zeros(3)
        for k in range(10):
            vk = v + k * dt * accel
            step_a = np.array([[1.0, vk * dt, 0.0], [0.0, 1.0, vk * dt / wheel_base], [0.0, 0.0, 1.0]])
            big_a, big_b = step_a @ big_a, step_a @ big_b + np.array([0.0, 0.0, dt])
            big_g = step_a @ big_g + np.array([0.0, -vk * kappa[k] * dt, 0.0])
        err = big_a @ np.array([lateral, _wrap(yaw - ryaw), delta]) + big_g
        err[1], err[2] = _wrap(err[1]), _wrap(err[2])
        q = np.diag([1.0, 10.0, 0.0])
        rate_cmd = -float(big_b @ q @ err) / float(big_b @ q @ big_b + 1.0)
    a_new = a + dt / (dt + 0.2) * (accel - a)
    lagged = delta + dt / (dt + 0.05) * (dt * rate_cmd)
    rate = (lagged - delta) / dt
    return np.array([x + v * math.cos(yaw) * dt, y + v * math.sin(yaw) * dt,
                     _wrap(yaw + v * math.tan(delta) / wheel_base * dt), v + a_new * dt, a_new,
                     min(max(delta + rate * dt, -math.pi / 3), math.pi / 3), rate])


def test_tracker_steps_equal_nuplans_equations_written_out():
    """EgoController against the plain-matrix reference above, five steps on a 40-m circle from a state off it
    (0.4 m aside, heading 0.05 rad off, wheels at 0.02 rad, 7 m/s accelerating)."""
    t = np.arange(120) * DT
    radius, speed = 40.0, 8.0
    angle = speed / radius * t
    rear = np.column_stack([radius * np.sin(angle), radius * (1 - np.cos(angle)), angle, np.full_like(t, speed)])
    controller = EgoController(GEOMETRY, GEOMETRY.rear_to_center(rear[0]))
    controller.state = np.array([[0.0, -0.4, 0.05, 7.0, 0.3, 0.02, 0.0]])
    expected = controller.state[0].copy()
    for k in range(5):
        controller.step(GEOMETRY.rear_to_center(rear[k:k + 81]))
        expected = _nuplan_tracker_step(expected, rear[k:k + 81, :3], GEOMETRY.wheel_base)
        np.testing.assert_allclose(controller.state[0], expected, rtol=1e-6, atol=1e-7)
