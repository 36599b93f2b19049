"""Ego control, the IDM planner and PDM-Closed, against hand-computed expectations."""

import math
from dataclasses import replace

import numpy as np
import pytest
from builders import DT, scenario, straight_road, track_from_speeds

from cosim.experiment.runner import RunConfig, simulate
from cosim.geometry import VehicleGeometry
from cosim.planning import make_planner
from cosim.planning.base import Observation, PlannerInit
from cosim.planning.control import EgoController, TrackerParams
from cosim.planning.pdm import PDMClosedPlanner, PDMParams, _idm_unroll, make_forecast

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
    for k in range(1, 20):
        v, x = speed[0, k - 1], progress[0, k - 1]
        gap = max(arc[0, 0, k // 2] - 2.0 - (x + front), p.s0)  # the leader as seen at map k // 2
        s_star = p.s0 + v * p.headway + v * (v - lead_speed) / (2 * math.sqrt(p.accel * p.decel))
        expected = min(max(p.accel * (1 - (v / v0) ** 10 - (s_star / gap) ** 2), -p.decel), p.accel)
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
    scores, fault_step = planner._score(sim, forecast, planner.paths[0])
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
